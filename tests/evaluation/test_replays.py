"""``evaluate --replay ... --mcap`` (maples_drake.evaluation.replays): each replayed episode is
also written as an MCAP beside its page, and it is the sweep's episode."""

import numpy as np

from maples_drake.apps.cli import main
from maples_drake.assembly.scenario import load_scenario
from maples_drake.evaluation import replays
from maples_drake.evaluation.experiments import EpisodeSpec, run_episode
from maples_drake.model.operators import OperatorTrajectory, minimum_jerk
from tests.model.test_episode_mcap import read_mcap
from tests.support import PICK


def test_a_replay_with_mcap_is_the_sweeps_episode(tmp_path):
    t = np.arange(21) / 50.0
    start, end = np.array([0.45, 0.0, 0.3]), np.array([0.55, -0.08, 0.1])
    reach = OperatorTrajectory(
        t=t, positions=start + minimum_jerk(t / 0.4)[:, None] * (end - start)
    )
    spec = EpisodeSpec(
        experiment="tracking",
        controller="mpc",
        operator_index=0,
        scenario=load_scenario(PICK),
        operator=reach,
        target_goal=1,
    )
    swept = run_episode(spec)  # as a worker of the sweep runs it: no counts kept
    assert swept.safety_counts is None
    (entry,) = replays.record([spec], [swept], tmp_path, progress=False, mcap=True)
    assert entry["file"] == "replays/tracking_mpc_0.html"
    assert entry["mcap"] == "replays/tracking_mpc_0.mcap"
    assert sorted(p.name for p in (tmp_path / "replays").iterdir()) == [
        "tracking_mpc_0.html",
        "tracking_mpc_0.mcap",
    ]
    messages, schemas = read_mcap(tmp_path / entry["mcap"])
    assert schemas["/tool/pose"][0] == "foxglove.PoseInFrame"
    tool = [[m["pose"]["position"][k] for k in "xyz"] for _, m in messages["/tool/pose"]]
    np.testing.assert_allclose(tool, swept.log.robot, rtol=0.0, atol=1e-12)
    np.testing.assert_allclose(
        [ns for ns, _ in messages["/tool/pose"]], swept.log.t * 1e9, atol=0.5
    )
    assert messages["/safety"][-1][1]["counts"] == swept.safety["safety_stage"]
    tool0 = [m for _, m in messages["/tf"] if m["child_frame_id"] == "tool0"]
    np.testing.assert_allclose(
        [[m["translation"][k] for k in "xyz"] for m in tool0], swept.log.robot, atol=1e-12
    )


def test_mcap_without_replay_is_refused(tmp_path, capsys):
    out = tmp_path / "evaluation"
    assert main(["evaluate", "--quick", "--mcap", "--out", str(out)]) == 2
    assert "--mcap goes with --replay" in capsys.readouterr().err
    assert not out.exists()
