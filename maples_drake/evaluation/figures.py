"""The evaluation's figures: one PNG per figure of the paper's section IV, and a few more.

Drawn with matplotlib's object interface on the Agg canvas (no pyplot state); the per-episode
ones (paths, coordinates against time) by :mod:`maples_drake.model.episode_figures`. Every figure is a palette
PNG written atomically (:func:`maples_drake.base.files.atomic_write`).
"""

from __future__ import annotations

import io
from collections import defaultdict
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure
from PIL import Image

from maples_drake.assembly import controller_registry
from maples_drake.base.files import atomic_write
from maples_drake.evaluation.experiments import EpisodeResult, obstacle_depths
from maples_drake.evaluation.numbers import by_controller, recorded_steps
from maples_drake.model import episode_figures

FIGURE_DPI = 100
FIGURE_COLOURS = 128


def _save(figure: Figure, path: Path) -> Path:
    """Save ``figure`` as a palette PNG (:data:`FIGURE_COLOURS` colours, a third of the size of a
    true-colour one for these line plots) at ``path`` atomically
    (:func:`maples_drake.base.files.atomic_write`)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=FIGURE_DPI)
    image = _palette(Image.open(buffer))
    return atomic_write(
        path, lambda file: image.save(file, format="PNG", optimize=True), binary=True
    )


def _palette(image: Image.Image) -> Image.Image:
    return image.convert("RGB").quantize(
        FIGURE_COLOURS, Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE
    )


def _compress(path: Path) -> Path:
    """Rewrite a PNG of :mod:`maples_drake.model.episode_figures` as a palette PNG, atomically."""
    with Image.open(path) as image:
        palette = _palette(image)
    return atomic_write(
        path, lambda file: palette.save(file, format="PNG", optimize=True), binary=True
    )


def _panels(count: int, *, width: float = 4.2, height: float = 4.0, **kwargs):
    figure = Figure(figsize=(width * count, height), layout="constrained")
    axes = figure.subplots(1, count, squeeze=False, **kwargs)[0]
    return figure, axes


def _goals(axes, goals: np.ndarray, radius: float) -> None:
    angle = np.linspace(0.0, 2.0 * np.pi, 48)
    axes.scatter(goals[:, 0], goals[:, 1], color="tab:red", marker="X", s=50, zorder=5)
    for goal in goals:
        axes.plot(goal[0] + radius * np.cos(angle), goal[1] + radius * np.sin(angle), "r-", lw=0.6)


def _first(results: Sequence[EpisodeResult], controllers: Sequence[str]) -> list[EpisodeResult]:
    """The episode of operator 0 of each controller, in table order."""
    first = {r.spec.controller: r for r in results if r.spec.operator_index == 0}
    return [first[c] for c in controllers if c in first]


def _bundle_xy(
    results: Sequence[EpisodeResult], controllers: Sequence[str], path: Path, title: str
) -> Path:
    """x–y paths of many episodes, one panel per controller: operators grey, robots coloured."""
    grouped = by_controller(results)
    present = [c for c in controllers if c in grouped]
    figure, panels = _panels(len(present), width=3.0, height=4.6, sharex=True, sharey=True)
    for axes, c in zip(panels, present, strict=True):
        for result in grouped[c]:
            log = result.log
            axes.plot(*log.operator[:, :2].T, color="0.6", lw=0.6, ls="--")
            axes.plot(*log.robot[:, :2].T, color=controller_registry.colour(c), lw=0.8)
            _goals(axes, log.goals, result.spec.scenario.success_radius)
        axes.set_title(controller_registry.label(c))
        axes.set_xlabel("x [m]")
        axes.set_aspect("equal", adjustable="box")
        axes.grid(True, alpha=0.3)
    panels[0].set_ylabel("y [m]")
    panels[0].plot([], [], color="0.6", ls="--", label="operator")
    panels[0].plot([], [], color="k", label="robot")
    panels[0].legend(loc="best", fontsize="small")
    figure.suptitle(title)
    return _save(figure, path)


def _goal_distance_bundle(
    results: Sequence[EpisodeResult], controllers: Sequence[str], path: Path, title: str
) -> Path:
    """Distance from the robot to the intended goal against time, every episode, per controller."""
    grouped = by_controller(results)
    present = [c for c in controllers if c in grouped]
    figure, panels = _panels(len(present), height=3.6, sharey=True)
    for axes, c in zip(panels, present, strict=True):
        for result in grouped[c]:
            log = result.log
            distance = log.robot_goal_distances()[:, result.metrics["intended_goal"]]
            axes.plot(log.t, distance, color=controller_registry.colour(c), lw=0.6, alpha=0.6)
        radius = grouped[c][0].spec.scenario.success_radius
        axes.axhline(radius, color="k", ls="-.", lw=0.8, label=f"{1e3 * radius:g} mm")
        axes.set_yscale("log")
        axes.set_title(controller_registry.label(c))
        axes.set_xlabel("time [s]")
        axes.grid(True, alpha=0.3, which="both")
    panels[0].set_ylabel("distance to the intended goal [m]")
    panels[0].legend(loc="lower left", fontsize="small")
    figure.suptitle(title)
    return _save(figure, path)


def _novel_xy(results: Sequence[EpisodeResult], controllers: Sequence[str], path: Path) -> Path:
    """Fig. 7: one novel trajectory (and its original, faint) with every controller's robot."""
    episodes = _first(results, controllers)
    figure = Figure(figsize=(6.0, 5.5), layout="constrained")
    axes = figure.add_subplot()
    spec = episodes[0].spec
    if spec.original is not None:
        axes.plot(*spec.original.positions[:, :2].T, color="0.75", lw=1.5, label="original")
    axes.plot(*episodes[0].log.operator[:, :2].T, "k--", lw=1.2, label="novel operator")
    for result in episodes:
        c = result.spec.controller
        axes.plot(
            *result.log.robot[:, :2].T,
            color=controller_registry.colour(c),
            label=controller_registry.label(c),
        )
    _goals(axes, episodes[0].log.goals, spec.scenario.success_radius)
    axes.set_aspect("equal", adjustable="datalim")
    axes.set_xlabel("x [m]")
    axes.set_ylabel("y [m]")
    axes.grid(True, alpha=0.3)
    axes.legend(loc="best", fontsize="small")
    axes.set_title("Novel trajectory: scaled by 1.2 about the goal, biased")
    return _save(figure, path)


def _packed_distances(
    results: Sequence[EpisodeResult], controllers: Sequence[str], path: Path
) -> Path:
    """Fig. 9: the robot's distance to each packed goal against time, per controller."""
    episodes = _first(results, controllers)
    figure, panels = _panels(len(episodes), height=3.6, sharey=True)
    goal_colours = ("tab:red", "tab:blue", "tab:green", "tab:orange", "tab:purple")
    for axes, result in zip(panels, episodes, strict=True):
        log = result.log
        for j, distance in enumerate(log.robot_goal_distances().T):
            axes.plot(log.t, distance, color=goal_colours[j % 5], label=f"g{j}")
        for j, distance in enumerate(log.operator_goal_distances().T):
            axes.plot(log.t, distance, color=goal_colours[j % 5], ls=":", lw=0.8)
        axes.axhline(result.spec.scenario.success_radius, color="k", ls="-.", lw=0.8)
        axes.set_title(f"{controller_registry.label(result.spec.controller)}")
        axes.set_xlabel("time [s]")
        axes.set_ylim(bottom=0.0)
        axes.grid(True, alpha=0.3)
    panels[0].set_ylabel("robot (solid) / operator (dotted) to goal [m]")
    panels[0].legend(loc="upper right", fontsize="small")
    figure.suptitle(f"Closely packed goals: the operator means g{episodes[0].spec.target_goal}")
    return _save(figure, path)


def _obstacle_clearance(
    results: Sequence[EpisodeResult], controllers: Sequence[str], path: Path
) -> Path:
    """Clearance of the robot (solid) and the operator (dotted) from the obstacle surface against
    time, every episode, one panel per controller."""
    grouped = by_controller(results)
    present = [c for c in controllers if c in grouped]
    figure, panels = _panels(len(present), height=3.6, sharey=True)
    for axes, c in zip(panels, present, strict=True):
        for result in grouped[c]:
            log, scenario = result.log, result.spec.scenario
            axes.plot(log.t, -obstacle_depths(scenario, log.operator), color="0.6", ls=":", lw=0.8)
            axes.plot(
                log.t, -obstacle_depths(scenario, log.robot), color=controller_registry.colour(c)
            )
        axes.axhline(0.0, color="k", lw=0.8)
        axes.set_title(controller_registry.label(c))
        axes.set_xlabel("time [s]")
        axes.grid(True, alpha=0.3)
    panels[0].set_ylabel("clearance from the surface [m]")
    figure.suptitle(
        "Obstacle on the operator's path: robot (solid) and operator (dotted) clearance, "
        "below 0 inside"
    )
    return _save(figure, path)


def _surrogate_bars(numbers: Mapping[str, Any], controllers: Sequence[str], path: Path) -> Path:
    entry = numbers["experiments"]["surrogates"]
    present = [c for c in controllers if c in entry["groups"]]
    kinds = list(entry["groups"][present[0]])
    figure, panels = _panels(2, width=5.5, height=3.6)
    width = 0.8 / len(present)
    for k, c in enumerate(present):
        x = np.arange(len(kinds)) + (k - (len(present) - 1) / 2) * width
        groups = entry["groups"][c]
        panels[0].bar(
            x,
            [100 * groups[g]["success"] for g in kinds],
            width,
            color=controller_registry.colour(c),
        )
        panels[1].bar(
            x,
            [1e3 * (groups[g]["final_goal_error_median_m"] or 0.0) for g in kinds],
            width,
            color=controller_registry.colour(c),
            label=controller_registry.label(c),
        )
    for axes, label in zip(
        panels, ("success rate [%]", "final goal error, median [mm]"), strict=True
    ):
        axes.set_xticks(np.arange(len(kinds)), kinds, rotation=30)
        axes.set_ylabel(label)
        axes.grid(True, axis="y", alpha=0.3)
    panels[1].set_yscale("log")
    figure.legend(loc="outside lower center", ncols=len(present), fontsize="small")
    figure.suptitle("Surrogate operators")
    return _save(figure, path)


def _computation_histogram(
    results: Sequence[EpisodeResult], controllers: Sequence[str], path: Path
) -> Path:
    """Fig. 10: per-step controller time, histogram on a log axis, medians as lines."""
    grouped = by_controller(results)
    steps = {c: recorded_steps(grouped[c]) for c in controllers if c in grouped}
    present = [c for c in controllers if c in steps and steps[c].size]
    steps = {c: steps[c] for c in present}
    figure = Figure(figsize=(7.0, 4.0), layout="constrained")
    axes = figure.add_subplot()
    positive = np.concatenate(list(steps.values()))
    low = max(float(positive[positive > 0].min()), 1e-3)
    bins = np.geomspace(low, max(float(positive.max()), low * 10), 60)
    for c in present:
        values = np.maximum(steps[c], low)
        median = float(np.median(steps[c]))
        axes.hist(
            values,
            bins=bins,
            alpha=0.5,
            color=controller_registry.colour(c),
            label=controller_registry.label(c),
        )
        axes.axvline(median, color=controller_registry.colour(c), ls="--", lw=1.2)
        axes.text(
            median,
            0.95,
            f" {median:.2g} ms",
            color=controller_registry.colour(c),
            transform=axes.get_xaxis_transform(),
            va="top",
        )
    axes.set_xscale("log")
    axes.set_xlabel("controller time per control step [ms]")
    axes.set_ylabel("control steps")
    axes.legend(loc="upper right", fontsize="small")
    axes.set_title("Computation time per control step (dashed: medians)")
    return _save(figure, path)


def _block_heights(
    results: Sequence[EpisodeResult], controllers: Sequence[str], path: Path
) -> Path:
    """Pick and place: the picked block's height over time in every episode, a panel per
    controller; green where it ended placed, red where not; the box's opening for scale."""
    from maples_drake.model.robot import drop_box_position

    grouped = by_controller(results)
    present = [c for c in controllers if c in grouped]
    figure, axes = _panels(len(present), width=3.6, height=3.2, sharey=True)
    opening = float(drop_box_position()[2])
    for ax, name in zip(axes, present, strict=True):
        for result in grouped[name]:
            log = result.log
            colour = "tab:green" if result.metrics.get("placed") else "tab:red"
            ax.plot(log.t, log.objects[:, result.spec.target_goal, 2], color=colour, lw=0.8)
        ax.axhline(opening, color="0.4", ls="--", lw=0.7)
        ax.set_title(controller_registry.label(name))
        ax.set_xlabel("time [s]")
    axes[0].set_ylabel("block height [m]; dashed: box opening")
    return _save(figure, path)


def _block_ends(results: Sequence[EpisodeResult], controllers: Sequence[str], path: Path) -> Path:
    """Pick and place: where the picked block ended (top view), a panel per controller, with
    the drop box's inside and where the blocks started; green placed, red not."""
    from maples_drake.model.robot import drop_box_inside

    grouped = by_controller(results)
    present = [c for c in controllers if c in grouped]
    figure, axes = _panels(len(present), width=3.4, height=3.6, sharey=True)
    lower, upper = drop_box_inside()
    for ax, name in zip(axes, present, strict=True):
        first = grouped[name][0].log.objects[0]
        ax.scatter(first[:, 0], first[:, 1], marker="s", s=60, facecolors="none", color="0.5")
        ax.plot(
            [lower[0], upper[0], upper[0], lower[0], lower[0]],
            [lower[1], lower[1], upper[1], upper[1], lower[1]],
            color="0.3",
            lw=1.0,
        )
        for result in grouped[name]:
            end = result.log.objects[-1, result.spec.target_goal]
            placed = bool(result.metrics.get("placed"))
            ax.scatter(end[0], end[1], s=14, color="tab:green" if placed else "tab:red")
        ax.set_title(controller_registry.label(name))
        ax.set_xlabel("x [m]")
        ax.set_aspect("equal")
    axes[0].set_ylabel("y [m]; squares: start, outline: box")
    return _save(figure, path)


def write_figures(
    results: Sequence[EpisodeResult],
    numbers: Mapping[str, Any],
    out: Path,
) -> dict[str, list[str]]:
    """Every figure into ``out``; returns ``{experiment: [file names]}`` (relative to ``out``)."""
    controllers = numbers["evaluation"]["controllers"]
    by_experiment: dict[str, list[EpisodeResult]] = defaultdict(list)
    for result in results:
        by_experiment[result.spec.experiment].append(result)
    made: dict[str, list[Path]] = defaultdict(list)

    tracking = [r.log for r in _first(by_experiment["tracking"], controllers)]
    if tracking:
        made["tracking"] += [
            episode_figures.plot_xy(tracking, out / "fig2_tracking_xy.png", title="Tracking: x–y"),
            episode_figures.plot_3d(
                tracking, out / "fig3_tracking_3d.png", title="Tracking: space"
            ),
            episode_figures.plot_xyz_time(
                tracking, out / "fig4_tracking_xyz_time.png", title="Tracking: x, y, z"
            ),
        ]
    if by_experiment["noise"]:
        made["noise"] += [
            _bundle_xy(
                by_experiment["noise"],
                controllers,
                out / "fig5_noise_xy.png",
                "Noisy operators, scaled and rotated about the goal",
            ),
            _goal_distance_bundle(
                by_experiment["noise"],
                controllers,
                out / "fig6_noise_goal_distance.png",
                "Distance to the intended goal",
            ),
        ]
    if by_experiment["novel"]:
        made["novel"].append(
            _novel_xy(by_experiment["novel"], controllers, out / "fig7_novel_xy.png")
        )
    if by_experiment["rotated"]:
        made["rotated"].append(
            _bundle_xy(
                by_experiment["rotated"],
                controllers,
                out / "rotated_xy.png",
                "Scene rotated about the base axis",
            )
        )
    if by_experiment["surrogates"]:
        made["surrogates"] += [
            _bundle_xy(
                by_experiment["surrogates"],
                controllers,
                out / "surrogates_xy.png",
                "Surrogate operators",
            ),
            _surrogate_bars(numbers, controllers, out / "surrogates.png"),
        ]
    packed = [r.log for r in _first(by_experiment["packed"], controllers)]
    if packed:
        made["packed"] += [
            episode_figures.plot_xy(
                packed, out / "fig8_packed_xy.png", title="Closely packed goals"
            ),
            _packed_distances(
                by_experiment["packed"], controllers, out / "fig9_packed_goal_distances.png"
            ),
        ]
    if by_experiment["obstacle"]:
        made["obstacle"].append(
            _obstacle_clearance(by_experiment["obstacle"], controllers, out / "obstacle.png")
        )
    for name in ("pick_and_place", "pick_and_place_yaw"):
        if by_experiment[name]:
            made[name] += [
                _block_heights(by_experiment[name], controllers, out / f"{name}_heights.png"),
                _block_ends(by_experiment[name], controllers, out / f"{name}_ends.png"),
            ]
    if any(recorded_steps(mine).size for mine in by_controller(results).values()):
        made["computation"].append(
            _computation_histogram(results, controllers, out / "fig10_computation_time.png")
        )
    for path in (p for name in ("tracking", "packed") for p in made[name]):
        if path.name.startswith(
            ("fig2", "fig3", "fig4", "fig8")
        ):  # drawn by maples_drake.model.episode_figures
            _compress(path)
    return {name: [p.name for p in paths] for name, paths in made.items()}
