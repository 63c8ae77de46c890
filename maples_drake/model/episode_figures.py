"""Episode figures: paths in the plane and in space, coordinates and goal distances against time.

Every function takes one :class:`~maples_drake.model.episode.EpisodeLog` or several (e.g. the same
operator run under different controllers, drawn side by side in one figure) and writes one PNG,
atomically, returning its path. Figures are drawn with matplotlib's object interface on the Agg
canvas: nothing opens a window and no pyplot state is touched, so this is safe in tests, on
headless machines and from several threads.

Conventions in every figure: the operator is black and dashed, each robot trajectory has its own
colour and is labelled by its controller, goals are red crosses labelled ``g0 … g(G−1)``; positions
in metres (world frame W), time in seconds.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import mpl_toolkits.mplot3d  # noqa: F401  (registers the "3d" projection)
import numpy as np
from matplotlib.figure import Figure

from maples_drake.base.files import atomic_write
from maples_drake.model.episode import EpisodeLog

SUCCESS_RADIUS_M = 0.01
"""Default radius drawn around each goal, metres (the metric's success radius)."""

FIGURE_NAMES = ("xy.png", "3d.png", "xyz_time.png", "goal_distances.png")
"""File names written by :func:`save_episode_figures`, in order."""
YAW_FIGURE_NAME = "yaw_time.png"
"""The figure :func:`save_episode_figures` adds for a yaw-mode episode."""

_OPERATOR_STYLE = dict(color="black", linestyle="--", linewidth=1.5)
_REFERENCE_STYLE = dict(color="0.5", linestyle=":", linewidth=1.2)
_GOAL_STYLE = dict(color="tab:red", marker="X", s=90, zorder=5)
_ROBOT_COLOURS = ("tab:blue", "tab:orange", "tab:green", "tab:purple", "tab:brown", "tab:cyan")
_GOAL_COLOURS = ("tab:red", "tab:blue", "tab:green", "tab:orange", "tab:purple", "tab:olive")
_LINESTYLES = ("-", "--", "-.", ":")
_DPI = 120


def _as_logs(logs: EpisodeLog | Sequence[EpisodeLog]) -> list[EpisodeLog]:
    logs = [logs] if isinstance(logs, EpisodeLog) else list(logs)
    if not logs:
        raise ValueError("no episode to plot")
    return logs


def _robot_label(log: EpisodeLog) -> str:
    return f"robot ({log.controller})"


def _operators(logs: list[EpisodeLog]) -> list[tuple[str, EpisodeLog]]:
    """The distinct operator trajectories among ``logs``, each with its legend label."""
    distinct: list[EpisodeLog] = []
    for log in logs:
        same = any(
            other.operator.shape == log.operator.shape and np.allclose(other.operator, log.operator)
            for other in distinct
        )
        if not same:
            distinct.append(log)
    if len(distinct) == 1:
        return [("operator", distinct[0])]
    return [(f"operator ({log.controller})", log) for log in distinct]


def _save(figure: Figure, path: str | Path) -> Path:
    """Save ``figure`` as PNG at ``path`` atomically (:func:`maples_drake.base.files.atomic_write`)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return atomic_write(
        path, lambda file: figure.savefig(file, format="png", dpi=_DPI), binary=True
    )


def _title(logs: list[EpisodeLog], what: str, title: str | None) -> str:
    if title is not None:
        return title
    return f"{what}: " + ", ".join(log.controller for log in logs)


def plot_xy(
    logs: EpisodeLog | Sequence[EpisodeLog],
    path: str | Path,
    *,
    success_radius: float = SUCCESS_RADIUS_M,
    title: str | None = None,
) -> Path:
    """Top view: operator and robot paths in the x–y plane, goals with their success circles.

    Args:
        logs: one episode or several to overlay.
        path: PNG file to write (its directory is created).
        success_radius: radius of the circle drawn around each goal, metres.
        title: figure title; default names the controllers.

    Returns:
        ``path``.
    """
    logs = _as_logs(logs)
    figure = Figure(figsize=(6.5, 6.0), layout="constrained")
    axes = figure.add_subplot()
    for label, log in _operators(logs):
        axes.plot(log.operator[:, 0], log.operator[:, 1], label=label, **_OPERATOR_STYLE)
    for index, log in enumerate(logs):
        colour = _ROBOT_COLOURS[index % len(_ROBOT_COLOURS)]
        axes.plot(log.robot[:, 0], log.robot[:, 1], color=colour, label=_robot_label(log))
        axes.plot(*log.robot[0, :2], marker="o", color=colour, markersize=6)
        axes.plot(*log.robot[-1, :2], marker="s", color=colour, markersize=6)
    goals = logs[0].goals
    axes.scatter(goals[:, 0], goals[:, 1], label="goals", **_GOAL_STYLE)
    angle = np.linspace(0.0, 2.0 * np.pi, 64)
    for j, goal in enumerate(goals):
        axes.plot(
            goal[0] + success_radius * np.cos(angle),
            goal[1] + success_radius * np.sin(angle),
            color="tab:red",
            linewidth=0.8,
            label=f"success radius ({1000 * success_radius:g} mm)" if j == 0 else None,
        )
        axes.annotate(f"g{j}", goal[:2], textcoords="offset points", xytext=(6, 6))
    axes.plot([], [], marker="o", color="0.3", linestyle="none", label="start")
    axes.plot([], [], marker="s", color="0.3", linestyle="none", label="end")
    axes.set_aspect("equal", adjustable="datalim")
    axes.set_xlabel("x [m]")
    axes.set_ylabel("y [m]")
    axes.set_title(_title(logs, "x–y path", title))
    axes.grid(True, alpha=0.3)
    axes.legend(loc="best", fontsize="small")
    return _save(figure, path)


def plot_3d(
    logs: EpisodeLog | Sequence[EpisodeLog],
    path: str | Path,
    *,
    title: str | None = None,
) -> Path:
    """Operator and robot paths in space with the goals. ``logs``: one episode or several.
    Writes the PNG ``path`` and returns it."""
    logs = _as_logs(logs)
    figure = Figure(figsize=(7.0, 6.0), layout="constrained")
    axes = figure.add_subplot(projection="3d")
    for label, log in _operators(logs):
        axes.plot(*log.operator.T, label=label, **_OPERATOR_STYLE)
    for index, log in enumerate(logs):
        colour = _ROBOT_COLOURS[index % len(_ROBOT_COLOURS)]
        axes.plot(*log.robot.T, color=colour, label=_robot_label(log))
        axes.scatter(*log.robot[0], marker="o", color=colour, s=30)
        axes.scatter(*log.robot[-1], marker="s", color=colour, s=30)
    goals = logs[0].goals
    axes.scatter(*goals.T, label="goals", **_GOAL_STYLE)
    for j, goal in enumerate(goals):
        axes.text(*goal, f"  g{j}")
    axes.set_xlabel("x [m]")
    axes.set_ylabel("y [m]")
    axes.set_zlabel("z [m]")
    axes.set_title(_title(logs, "path in space", title))
    axes.legend(loc="upper left", fontsize="small")
    return _save(figure, path)


def plot_xyz_time(
    logs: EpisodeLog | Sequence[EpisodeLog],
    path: str | Path,
    *,
    weight_threshold: float = 0.9,
    title: str | None = None,
) -> Path:
    """x, y and z of operator, operator reference and robot against time, goal coordinates as
    faint horizontal lines, and the goal weight ``w_0`` in a fourth panel (with the tracking
    threshold ``weight_threshold``). Writes the PNG ``path`` and returns it."""
    logs = _as_logs(logs)
    figure = Figure(figsize=(8.0, 8.5), layout="constrained")
    panels = figure.subplots(4, 1, sharex=True)
    for axis, axes in enumerate(panels[:3]):
        for label, log in _operators(logs):
            axes.plot(log.t, log.operator[:, axis], label=label, **_OPERATOR_STYLE)
        axes.plot(
            logs[0].t, logs[0].reference[:, axis], label="operator reference", **_REFERENCE_STYLE
        )
        for index, log in enumerate(logs):
            colour = _ROBOT_COLOURS[index % len(_ROBOT_COLOURS)]
            axes.plot(log.t, log.robot[:, axis], color=colour, label=_robot_label(log))
        for j, goal in enumerate(logs[0].goals):
            axes.axhline(
                goal[axis],
                color="tab:red",
                linewidth=0.7,
                alpha=0.5,
                label="goal coordinates" if j == 0 else None,
            )
        axes.set_ylabel(f"{'xyz'[axis]} [m]")
        axes.grid(True, alpha=0.3)
    panels[0].legend(loc="best", fontsize="small")
    weight_axes = panels[3]
    for index, log in enumerate(logs):
        colour = _ROBOT_COLOURS[index % len(_ROBOT_COLOURS)]
        weight_axes.plot(log.t, log.weight, color=colour, label=f"w₀ ({log.controller})")
    weight_axes.axhline(
        weight_threshold, color="0.4", linestyle=":", label=f"tracking threshold {weight_threshold}"
    )
    weight_axes.set_ylim(-0.05, 1.05)
    weight_axes.set_ylabel("goal weight w₀ [–]")
    weight_axes.set_xlabel("time [s]")
    weight_axes.grid(True, alpha=0.3)
    weight_axes.legend(loc="best", fontsize="small")
    figure.suptitle(_title(logs, "position against time", title))
    return _save(figure, path)


def plot_goal_distances(
    logs: EpisodeLog | Sequence[EpisodeLog],
    path: str | Path,
    *,
    success_radius: float = SUCCESS_RADIUS_M,
    title: str | None = None,
) -> Path:
    """Distance from the robot to each goal against time (one colour per goal, one line style per
    episode), with the success radius; for a single episode also the operator's distances
    (dotted). Writes the PNG ``path`` and returns it."""
    logs = _as_logs(logs)
    figure = Figure(figsize=(8.0, 5.0), layout="constrained")
    axes = figure.add_subplot()
    for index, log in enumerate(logs):
        distances = log.robot_goal_distances()  # (T, G)
        linestyle = _LINESTYLES[index % len(_LINESTYLES)]
        for j in range(log.num_goals):
            axes.plot(
                log.t,
                distances[:, j],
                color=_GOAL_COLOURS[j % len(_GOAL_COLOURS)],
                linestyle=linestyle,
                label=f"robot ({log.controller}) → g{j}",
            )
    if len(logs) == 1:
        operator_distances = logs[0].operator_goal_distances()  # (T, G)
        for j in range(logs[0].num_goals):
            axes.plot(
                logs[0].t,
                operator_distances[:, j],
                color=_GOAL_COLOURS[j % len(_GOAL_COLOURS)],
                linestyle=":",
                linewidth=1.0,
                alpha=0.8,
                label=f"operator → g{j}",
            )
    axes.axhline(
        success_radius,
        color="black",
        linewidth=0.8,
        linestyle="-.",
        label=f"success radius ({1000 * success_radius:g} mm)",
    )
    axes.set_ylim(bottom=0.0)
    axes.set_xlabel("time [s]")
    axes.set_ylabel("distance to goal [m]")
    axes.set_title(_title(logs, "distance to each goal", title))
    axes.grid(True, alpha=0.3)
    axes.legend(loc="best", fontsize="small", ncols=2)
    return _save(figure, path)


def plot_yaw_time(
    logs: EpisodeLog | Sequence[EpisodeLog],
    path: str | Path,
    *,
    align_tolerance_deg: float = 5.0,
    title: str | None = None,
) -> Path:
    """Yaw mode: the operator's, the reference's and the robot's yaw against time (degrees,
    unwrapped so that a turn past ±180° stays continuous; the operator's is missing where there
    was no yaw input), the intended goal's grasp yaws near the robot's final yaw with the align
    tolerance, and the yaw-rate command sent (rad/s) below. Writes the PNG ``path``."""
    from maples_drake.base.yaw import unwrap
    from maples_drake.model.metrics import intended_goal

    logs = [log for log in _as_logs(logs) if log.has_yaw]
    if not logs:
        raise ValueError("no yaw-mode episode to plot")
    figure = Figure(figsize=(8.0, 6.0), layout="constrained")
    yaw_axes, rate_axes = figure.subplots(2, 1, sharex=True)
    first = logs[0]
    for label, log in _operators(logs):
        yaw_axes.plot(log.t, np.degrees(unwrap(log.operator_yaw)), label=label, **_OPERATOR_STYLE)
    yaw_axes.plot(
        first.t, np.degrees(unwrap(first.reference_yaw)), label="operator reference",
        **_REFERENCE_STYLE,
    )  # fmt: skip
    for index, log in enumerate(logs):
        colour = _ROBOT_COLOURS[index % len(_ROBOT_COLOURS)]
        robot = np.degrees(unwrap(log.robot_yaw))
        yaw_axes.plot(log.t, robot, color=colour, label=_robot_label(log))
        rate_axes.plot(log.t, log.yaw_rate_command, color=colour, label=f"ω ({log.controller})")
    if first.goal_yaws is not None:
        goal = intended_goal(first)
        n = int(first.goal_symmetry[goal])
        end = np.degrees(unwrap(first.robot_yaw))[-1]
        base = np.degrees(first.goal_yaws[goal])
        for k in range(n):  # each grasp yaw once, on the branch within ±180° of the final yaw
            grasp = end + ((base + 360.0 * k / n - end + 180.0) % 360.0) - 180.0
            yaw_axes.axhspan(
                grasp - align_tolerance_deg, grasp + align_tolerance_deg, color="tab:red",
                alpha=0.15, label=f"grasp yaw of g{goal} ± {align_tolerance_deg:g}°"
                if k == 0 else None,
            )  # fmt: skip
    yaw_axes.set_ylabel("yaw [deg]")
    yaw_axes.grid(True, alpha=0.3)
    yaw_axes.legend(loc="best", fontsize="small")
    rate_axes.set_ylabel("yaw rate sent [rad/s]")
    rate_axes.set_xlabel("time [s]")
    rate_axes.grid(True, alpha=0.3)
    rate_axes.legend(loc="best", fontsize="small")
    figure.suptitle(_title(logs, "yaw against time", title))
    return _save(figure, path)


def save_episode_figures(
    log: EpisodeLog | Sequence[EpisodeLog],
    out_dir: str | Path,
    *,
    success_radius: float = SUCCESS_RADIUS_M,
    align_tolerance_deg: float = 5.0,
) -> list[Path]:
    """Write the four figures of :data:`FIGURE_NAMES` for one episode (or several overlaid) into
    ``out_dir`` (created if missing) and return their paths in that order; for a yaw-mode
    episode also :data:`YAW_FIGURE_NAME` (:func:`plot_yaw_time`), last."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    xy, space, xyz, distances = (out_dir / name for name in FIGURE_NAMES)
    paths = [
        plot_xy(log, xy, success_radius=success_radius),
        plot_3d(log, space),
        plot_xyz_time(log, xyz),
        plot_goal_distances(log, distances, success_radius=success_radius),
    ]
    if any(episode.has_yaw for episode in _as_logs(log)):
        paths.append(
            plot_yaw_time(log, out_dir / YAW_FIGURE_NAME, align_tolerance_deg=align_tolerance_deg)
        )
    return paths
