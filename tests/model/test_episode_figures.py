"""Episode figures are written as real, non-blank PNG files."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from matplotlib.figure import Figure
from matplotlib.image import imread

from maples_drake.model import episode_figures as figures
from maples_drake.model.episode import EpisodeLog

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
MIN_PIXEL_VARIANCE = 1e-3  # a blank canvas has 0 (checked below); a plot is well above


def reaching_log(controller: str = "mpc", lag: float = 0.0) -> EpisodeLog:
    """An operator and a robot moving from a start to goal 0 in 2 s, then resting."""
    dt = 0.01
    t = dt * np.arange(250)
    goals = np.array([[0.5, 0.2, 0.1], [0.4, -0.2, 0.1]])
    start = np.array([0.3, 0.0, 0.4])
    progress = np.clip(t / 2.0, 0.0, 1.0)[:, None]  # (T, 1)
    operator = start + progress * (goals[0] + [0.004, 0.0, 0.0] - start)
    robot = start + np.clip(progress - lag, 0.0, 1.0) * (goals[0] - start)
    distance = np.linalg.norm(operator - goals[0], axis=1)
    return EpisodeLog(
        t=t,
        operator=operator,
        reference=operator,
        robot=robot,
        command=np.gradient(robot, dt, axis=0),
        reference_velocity=np.gradient(operator, dt, axis=0),
        weight=1.0 / (1.0 + np.exp(6.0 - 60.0 * distance)),
        goals=goals,
        dt=dt,
        controller=controller,
    )


def assert_nonblank_png(path):
    assert path.is_file()
    assert path.read_bytes()[:8] == PNG_SIGNATURE
    pixels = imread(path)  # (H, W, 4) floats in [0, 1]
    assert pixels.ndim == 3 and min(pixels.shape[:2]) > 100
    rgb = pixels[..., :3]
    assert rgb.var() > MIN_PIXEL_VARIANCE
    # Data was drawn, not only black-and-white axes: some pixels carry a saturated colour.
    saturation = rgb.max(axis=-1) - rgb.min(axis=-1)
    assert np.mean(saturation > 0.3) > 1e-3


def test_a_blank_canvas_is_below_the_threshold(tmp_path):
    path = tmp_path / "blank.png"
    Figure(figsize=(3, 3)).savefig(path, format="png")
    assert imread(path)[..., :3].var() < MIN_PIXEL_VARIANCE


def test_empty_axes_have_no_colour(tmp_path):
    figure = Figure(figsize=(4, 4))
    figure.add_subplot().set_xlabel("x [m]")
    path = tmp_path / "empty.png"
    figure.savefig(path, format="png")
    rgb = imread(path)[..., :3]
    assert np.mean(rgb.max(axis=-1) - rgb.min(axis=-1) > 0.3) == 0.0


def test_save_episode_figures_writes_four_nonblank_pngs(tmp_path):
    out_dir = tmp_path / "figures"  # created on demand
    paths = figures.save_episode_figures(reaching_log(), out_dir)
    assert [p.name for p in paths] == list(figures.FIGURE_NAMES)
    for path in paths:
        assert_nonblank_png(path)
    assert sorted(p.name for p in out_dir.iterdir()) == sorted(figures.FIGURE_NAMES)


@pytest.mark.parametrize(
    "plot", [figures.plot_xy, figures.plot_3d, figures.plot_xyz_time, figures.plot_goal_distances]
)
def test_each_plot_compares_several_controllers(tmp_path, plot):
    logs = [reaching_log("mpc"), reaching_log("policy", lag=0.1)]
    logs.append(replace(reaching_log("teleop"), operator=logs[0].operator + 0.01))
    path = plot(logs, tmp_path / f"{plot.__name__}.png")
    assert path == tmp_path / f"{plot.__name__}.png"
    assert_nonblank_png(path)
    assert [p.name for p in tmp_path.iterdir()] == [path.name]  # no temporary left behind


def test_plotting_nothing_is_an_error(tmp_path):
    with pytest.raises(ValueError):
        figures.plot_xy([], tmp_path / "xy.png")
