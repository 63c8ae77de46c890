"""The guarded policy (issue 15 item 4): the monitor's statistic against the Mahalanobis distance
written out by hand, the hysteresis on hand-made flag sequences through the block's ports, the
MPC's command when it drives, a closed-loop episode that falls back near the obstacle, the card
field and the command that writes it."""

import hashlib
import json
import math
import shutil
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydrake.systems.analysis import Simulator

from maples_drake.assembly import controller_registry
from maples_drake.assembly.diagram import build_diagram, simulate
from maples_drake.assembly.scenario import load_scenario
from maples_drake.assembly.schema import Scenario
from maples_drake.base.errors import InputError
from maples_drake.evaluation.experiments import guard_metrics, obstacle_depths
from maples_drake.policy.monitor import (
    CARD_FIELD,
    InputMonitor,
    fit_monitor,
    unseen_constraint_clearance,
    write_to_card,
)
from maples_drake.policy.network import NumpyPolicy, load_policy, read_card, shipped_policy_path
from maples_drake.systems.controllers.guarded_policy import GuardedPolicy, hysteresis
from tests.support import REPO

N = 5
PERIOD = 0.02
SCALE = np.array([0.1, 0.1, 0.1, 0.25, 0.25, 0.25, 0.1, 0.1, 0.1])
OBSTACLE_CENTER = np.array([0.5, 0.0, 0.2])
OBSTACLE_RADII = np.array([0.05, 0.05, 0.05])


# ---------------------------------------------------------------------------------------------
# The statistic
# ---------------------------------------------------------------------------------------------


def by_hand(train, queries, scale):
    """sqrt((f/s − μ)ᵀ Σ⁻¹ (f/s − μ)) with μ, Σ the sample mean and covariance, written out."""
    scaled = train / scale
    mean = scaled.sum(axis=0) / len(scaled)
    centred = scaled - mean
    covariance = centred.T @ centred / (len(scaled) - 1)
    inverse = np.linalg.inv(covariance)
    q = queries / scale - mean
    return np.sqrt(np.einsum("ij,jk,ik->i", q, inverse, q))


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    samples=st.integers(20, 400),
    quantile=st.floats(0.5, 1.0),
    margin=st.floats(1.0, 3.0),
)
def test_the_distance_is_the_mahalanobis_distance_by_hand(seed, samples, quantile, margin):
    rng = np.random.default_rng(seed)
    mixing = rng.normal(size=(9, 9)) + 3.0 * np.eye(9)
    train = rng.normal(size=(samples, 9)) @ mixing.T * SCALE + rng.normal(size=9) * SCALE
    queries = rng.normal(scale=3.0, size=(50, 9)) * SCALE
    dut = fit_monitor(train, SCALE, quantile=quantile, margin=margin)
    np.testing.assert_allclose(dut.distance(queries), by_hand(train, queries, SCALE), rtol=1e-8)
    own = by_hand(train, train, SCALE)
    assert dut.threshold == pytest.approx(margin * np.quantile(own, quantile), rel=1e-8)
    np.testing.assert_array_equal(dut.flags(queries), dut.distance(queries) > dut.threshold)


def test_the_distance_of_the_mean_is_zero_and_grows_along_a_principal_axis():
    rng = np.random.default_rng(0)
    train = rng.normal(size=(5000, 9)) * SCALE * np.arange(1, 10)  # independent, std k·s_k
    dut = fit_monitor(train, SCALE)
    assert dut.distance(train.mean(axis=0)) == pytest.approx(0.0, abs=1e-12)
    step = np.zeros(9)
    step[4] = 5.0 * 5 * SCALE[4]  # five standard deviations along input 4
    assert dut.distance(train.mean(axis=0) + step) == pytest.approx(5.0, rel=0.05)


def test_the_card_field_round_trips_and_bad_entries_name_the_field():
    rng = np.random.default_rng(1)
    dut = fit_monitor(rng.normal(size=(100, 9)) * SCALE, SCALE, source="test")
    card = {CARD_FIELD: json.loads(json.dumps(dut.to_card()))}
    back = InputMonitor.from_card(card)
    queries = rng.normal(size=(10, 9)) * SCALE
    np.testing.assert_array_equal(back.distance(queries), dut.distance(queries))
    assert (back.threshold, back.quantile, back.samples, back.source) == (
        dut.threshold,
        dut.quantile,
        100,
        "test",
    )
    with pytest.raises(InputError, match="no 'input_monitor'.*input-monitor"):
        InputMonitor.from_card({})
    bad = json.loads(json.dumps(card))
    del bad[CARD_FIELD]["threshold"]
    with pytest.raises(InputError, match="input_monitor.threshold"):
        InputMonitor.from_card(bad)
    with pytest.raises(ValueError, match="singular"):
        fit_monitor(np.ones((50, 9)), SCALE)


@given(seed=st.integers(0, 2**32 - 1))
def test_the_clearance_from_unseen_constraints(seed):
    """A plane's clearance nᵀx − d; a sphere's distance to its surface (exact); the smallest."""
    rng = np.random.default_rng(seed)
    points = rng.uniform(-0.5, 0.5, size=(20, 3))
    normal = rng.normal(size=3)
    normal /= np.linalg.norm(normal)
    centre, radius = rng.uniform(-0.3, 0.3, size=3), rng.uniform(0.02, 0.2)
    clearance = unseen_constraint_clearance(
        points,
        plane_normals=normal[None],
        plane_offsets=np.array([0.1]),
        ellipsoid_centers=centre[None],
        ellipsoid_radii=np.full((1, 3), radius),
    )
    expected = np.minimum(points @ normal - 0.1, np.linalg.norm(points - centre, axis=1) - radius)
    np.testing.assert_allclose(clearance, expected, atol=1e-12)
    none = unseen_constraint_clearance(
        points,
        plane_normals=np.zeros((0, 3)),
        plane_offsets=np.zeros(0),
        ellipsoid_centers=np.zeros((0, 3)),
        ellipsoid_radii=np.zeros((0, 3)),
    )
    assert np.all(np.isinf(none))


# ---------------------------------------------------------------------------------------------
# The block through its ports
# ---------------------------------------------------------------------------------------------


def shipped_weights():
    return load_policy(shipped_policy_path())


def make_dut(*, threshold=1e6, clear_time=3 * PERIOD, constraint_distance=0.05):
    """A guarded policy with a monitor of the given threshold (identity statistics: d = |f/s|)
    and one spherical obstacle; the MPC is the registry's, for this horizon."""
    monitor = InputMonitor(SCALE, np.zeros(9), np.eye(9), threshold, 1.0, 1.0, 100)
    scenario = Scenario(control_period=PERIOD)
    scenario.mpc.horizon = N
    mpc = controller_registry.build_controller(scenario, "mpc")
    return GuardedPolicy(
        weights=shipped_weights(),
        monitor=monitor,
        mpc=mpc,
        constraint_distance=constraint_distance,
        clear_time=clear_time,
        plane_normals=np.zeros((0, 3)),
        plane_offsets=np.zeros(0),
        ellipsoid_centers=OBSTACLE_CENTER[None],
        ellipsoid_radii=OBSTACLE_RADII[None],
        horizon=N,
        period=PERIOD,
    ), mpc


def inputs_at(x, speed=0.05):
    """Port values: the operator at x moving along +y at ``speed``, far from any goal."""
    x = np.asarray(x, dtype=float)
    x_ref = x + np.outer(np.arange(N + 1), [0.0, speed * 0.02, 0.0])
    return {
        "tool_position": x,
        "reference_positions": x_ref.ravel(),
        "reference_velocities": np.tile([0.0, speed, 0.0], N),
        "weight": np.ones(N + 1),
        "nearest_goal": np.tile([0.4, -0.2, 0.05], N + 1),
        "nearest_goal_rotation": np.tile(np.eye(3).ravel(), N + 1),
    }


FAR = OBSTACLE_CENTER + [0.0, 0.0, 0.05 + 0.20]  # 20 cm above the sphere: clear
NEAR = OBSTACLE_CENTER + [0.0, 0.01, 0.05 + 0.02]  # 2 cm above it: within 5 cm


def run(dut, sequence):
    """Steps the block once per entry of ``sequence`` (its port values), returning per step
    the guard status and the command."""
    simulator = Simulator(dut)
    context = simulator.get_mutable_context()
    statuses, commands = [], []
    for k, values in enumerate(sequence):
        for name, value in values.items():
            dut.GetInputPort(name).FixValue(context, value)
        simulator.AdvanceTo((k + 0.5) * PERIOD)  # the update at k·period
        statuses.append(dut.GetOutputPort("guard_status").Eval(context).copy())
        commands.append(dut.GetOutputPort("tool_velocity_command").Eval(context).copy())
    return np.array(statuses), np.array(commands)


def test_hysteresis_on_a_hand_made_flag_sequence_through_the_ports():
    """Flagged (near the obstacle) steps put the MPC in charge at once; it stays for clear_time
    (3 periods) of clear steps after the last flag, then the policy drives again."""
    dut, _ = make_dut(clear_time=3 * PERIOD)
    flags = [0, 0, 1, 0, 0, 0, 0, 1, 1, 0, 0, 1, 0, 0, 0, 0, 0]
    expected = [0, 0, 1, 1, 1, 1, 0, 1, 1, 1, 1, 1, 1, 1, 1, 0, 0]  # by hand
    status, commands = run(dut, [inputs_at(NEAR if f else FAR) for f in flags])
    np.testing.assert_array_equal(status[:, 2], flags)  # the constraint flag
    np.testing.assert_array_equal(status[:, 1], 0)  # never out of distribution here
    np.testing.assert_array_equal(status[:, 0], expected)
    np.testing.assert_array_equal(status[:, 5], np.cumsum(expected))
    radius = OBSTACLE_RADII[0]
    near, far = (np.linalg.norm(p - OBSTACLE_CENTER) - radius for p in (NEAR, FAR))
    clearance = np.where(np.array(flags) == 1, near, far)
    np.testing.assert_allclose(status[:, 4], clearance, atol=1e-12)
    policy = NumpyPolicy(shipped_weights())
    for k, driving in enumerate(expected):
        values = inputs_at(NEAR if flags[k] else FAR)
        u_policy = policy.command(
            values["tool_position"],
            values["reference_positions"][:3],
            values["reference_velocities"][:3],
            values["nearest_goal"][:3],
        )
        if driving:
            assert np.abs(commands[k] - u_policy).max() > 1e-3, k
        else:
            np.testing.assert_array_equal(commands[k], u_policy)


def test_out_of_distribution_inputs_hand_over_to_the_mpc_and_back():
    """The other flag: with d = |f/s| (identity statistics) and d_max = 6, an operator at 1.5 m/s
    (d = |(0, 0, 0, 0, 6, 0, 1, 2, 4)| = 7.5) is out of distribution, at 0.05 m/s (4.6) not."""
    dut, _ = make_dut(threshold=6.0, clear_time=2 * PERIOD)
    speeds = [0.05, 1.5, 0.05, 0.05, 0.05]
    status, _ = run(dut, [inputs_at(FAR, speed) for speed in speeds])
    np.testing.assert_array_equal(status[:, 1], [0, 1, 0, 0, 0])
    np.testing.assert_array_equal(status[:, 0], [0, 1, 1, 1, 0])
    # d / d_max on the port: the policy input is [0, (0, v, 0), x − g]
    for k, speed in enumerate(speeds):
        f = np.concatenate([[0.0, 0.0, 0.0], [0.0, speed, 0.0], FAR - [0.4, -0.2, 0.05]])
        assert status[k, 3] == pytest.approx(np.linalg.norm(f / SCALE) / 6.0, rel=1e-12)


def test_while_it_drives_the_command_is_the_mpcs():
    """In fallback the command is the MPC block's on the same inputs (a warm-started solve
    equals a cold one to the solver's tolerance), and the MPC starts cold at each takeover."""
    dut, mpc = make_dut()
    sequence = [inputs_at(NEAR + [0.0, 0.002 * k, 0.0]) for k in range(4)]
    _, commands = run(dut, sequence)
    for k, values in enumerate(sequence):
        context = mpc.CreateDefaultContext()
        for name, value in values.items():
            mpc.GetInputPort(name).FixValue(context, value)
        Simulator(mpc, context).AdvanceTo(0.5 * PERIOD)
        expected = mpc.GetOutputPort("tool_velocity_command").Eval(context)
        np.testing.assert_allclose(commands[k], expected, atol=1e-8)


def test_hysteresis_as_a_function():
    out, since = hysteresis(False, math.nan, False, 1.0, 0.1)
    assert out is False and math.isnan(since)
    assert hysteresis(False, math.nan, True, 1.0, 0.1)[0] is True
    fallback, since = hysteresis(True, math.nan, False, 1.0, 0.1)
    assert fallback and since == 1.0
    assert hysteresis(True, 1.0, False, 1.05, 0.1) == (True, 1.0)
    assert hysteresis(True, 1.0, False, 1.1, 0.1)[0] is False
    assert math.isnan(hysteresis(True, 1.0, True, 1.05, 0.1)[1])


# ---------------------------------------------------------------------------------------------
# In the diagram
# ---------------------------------------------------------------------------------------------


def test_a_closed_loop_episode_falls_back_near_the_obstacle():
    """diagrams/obstacle.yaml: the MPC drives exactly while the tool or the reference is within
    guard.constraint_distance of the sphere (and clear_time after); the tool never enters it and
    reaches the goal. On the plain pick task the policy drives throughout."""
    scenario = load_scenario(REPO / "diagrams" / "obstacle.yaml")
    result = simulate(build_diagram(scenario, controller="guarded"))
    guard = result.controller_logs["guard_status"][1:]  # one row per update
    log = result.log
    radius = scenario.constraints.ellipsoids[0].radii[0]
    centre = np.array(scenario.constraints.ellipsoids[0].center)
    # the row after update k shows the inputs of update k: the tool and reference logged at k
    tool = np.linalg.norm(log.robot[:-1] - centre, axis=1) - radius
    reference = np.linalg.norm(log.reference[:-1] - centre, axis=1) - radius
    near = np.minimum(tool, reference) <= scenario.guard.constraint_distance
    np.testing.assert_array_equal(guard[:, 2] > 0.5, near)
    assert near.any() and (guard[:, 0] > 0.5).any()
    fallback = guard[:, 0] > 0.5
    assert np.all(fallback[near])  # every flagged step is a fallback step
    steps = round(scenario.guard.clear_time / scenario.control_period)
    last_near = np.flatnonzero(near)[-1]
    if last_near + steps + 1 < len(fallback):
        assert not fallback[last_near + steps + 1]  # back to the policy after clear_time
    assert np.all(obstacle_depths(scenario, log.robot) <= 0.0)
    metrics = guard_metrics(result.controller_logs["guard_status"])
    assert metrics["fallback_steps"] == int(fallback.sum()) and metrics["fallback_entries"] >= 1
    pick = simulate(
        build_diagram(load_scenario(REPO / "diagrams/pick_four_blocks.yaml"), controller="guarded")
    )
    assert guard_metrics(pick.controller_logs["guard_status"])["fallback_steps"] == 0


# ---------------------------------------------------------------------------------------------
# The card and the command that writes it
# ---------------------------------------------------------------------------------------------


def test_the_shipped_card_has_a_monitor_and_the_weights_are_the_trained_ones():
    path = shipped_policy_path()
    card = read_card(path)
    monitor = InputMonitor.from_card(card)
    assert card["weights_sha256"] == hashlib.sha256(path.read_bytes()).hexdigest()
    assert card["weights_sha256"].startswith("b92dd741c665")  # the trained policy's weights
    assert monitor.samples > 100_000 and "maples-drake generate" in monitor.source
    np.testing.assert_array_equal(monitor.input_scale, card["config"]["input_scale"])


def test_a_card_without_a_monitor_makes_guarded_an_input_error(tmp_path):
    policy = tmp_path / "p.npz"
    shutil.copy(shipped_policy_path(), policy)
    card = read_card(shipped_policy_path())
    del card[CARD_FIELD]
    policy.with_suffix(".json").write_text(json.dumps(card))
    scenario = Scenario()
    scenario.policy.path = str(policy)
    with pytest.raises(InputError, match="input_monitor"):
        controller_registry.build_controller(scenario, "guarded")


def test_input_monitor_writes_the_card_field_and_leaves_the_weights(tmp_path):
    from maples_drake.learning.samples import SAMPLE_SHAPES, HamiltonianSamples

    policy = tmp_path / "p.npz"
    shutil.copy(shipped_policy_path(), policy)
    card = read_card(shipped_policy_path())
    del card[CARD_FIELD]
    policy.with_suffix(".json").write_text(json.dumps(card))
    weights = policy.read_bytes()
    rng = np.random.default_rng(0)
    S = 200
    data = {name: rng.normal(size=(S, *shape)) * 0.05 for name, shape in SAMPLE_SHAPES.items()}
    samples = HamiltonianSamples(
        **data,
        demo=np.zeros(S, dtype=np.int64),
        step=np.arange(S),
        dt=0.02,
        Q=np.eye(3),
        R=np.eye(3),
        u_max=0.5,
    )
    dataset = samples.save(tmp_path / "d.npz")
    command = [sys.executable, "-m", "maples_drake.apps.cli", "input-monitor", str(policy)]
    done = subprocess.run([*command, "--dataset", str(dataset)], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert policy.read_bytes() == weights
    written = InputMonitor.from_card(read_card(policy))
    expected = fit_monitor(samples.features(), SCALE)
    assert written.threshold == pytest.approx(expected.threshold, rel=1e-12)
    assert "d.npz" in written.source and written.samples == S
    before = policy.with_suffix(".json").read_bytes()
    bad = subprocess.run(
        [*command, "--dataset", str(dataset), "--quantile", "2"], capture_output=True, text=True
    )
    assert bad.returncode == 2 and "--quantile" in bad.stderr
    other = tmp_path / "other.npz"
    other.write_bytes(policy.read_bytes() + b"\x00")  # other weights beside a copy of the card
    shutil.copy(policy.with_suffix(".json"), other.with_suffix(".json"))
    with pytest.raises(InputError, match="weights_sha256"):
        write_to_card(other, written)
    assert policy.with_suffix(".json").read_bytes() == before
