"""The pick-and-place phase block through its ports: the goal set before and after a grasp and a
release, decided from the measured finger width alone; and the perception stand-in."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.systems.analysis import Simulator

from maples_drake.model.goals import split_goals_vector
from maples_drake.systems.task_phase import (
    HOLD,
    PHASE_NAMES,
    REACH,
    ObjectPositionSource,
    PickPlacePhase,
)

PERIOD = 0.02
CLOSED = 0.0  # finger width when closed on nothing (m)
MARGIN = 0.004
BLOCKS = np.array([[0.4, -0.2, 0.025], [0.55, -0.08, 0.025], [0.55, 0.08, 0.025]])
BOX = np.array([[0.3, 0.4, 0.1]])
REGION = (np.array([0.2, 0.3, 0.0]), np.array([0.4, 0.5, 0.12]))


class Bench:
    """A phase block with fixed inputs, advanced one control period at a time."""

    def __init__(self, settle_time: float = 0.1):
        self.dut = PickPlacePhase(
            num_objects=len(BLOCKS),
            place_goals=BOX,
            period=PERIOD,
            closed_width=CLOSED,
            width_margin=MARGIN,
            settle_time=settle_time,
            place_region=REGION,
        )
        self.sim = Simulator(self.dut)
        self.context = self.sim.get_mutable_context()
        self.objects = BLOCKS.copy()
        self.set(tool=BLOCKS[0] + [0, 0, 0.3], width=0.085, grip=0.0)
        self.sim.Initialize()

    def set(self, *, tool=None, width=None, grip=None) -> None:
        dut, c = self.dut, self.context
        dut.GetInputPort("object_positions").FixValue(c, self.objects.reshape(-1))
        if tool is not None:
            dut.GetInputPort("tool_position").FixValue(c, np.asarray(tool, float))
        if width is not None:
            dut.GetInputPort("gripper_width").FixValue(c, [width])
        if grip is not None:
            dut.GetInputPort("grip_command").FixValue(c, [grip])

    def run(self, steps: int) -> None:
        self.sim.AdvanceTo(self.context.get_time() + steps * PERIOD)

    def phase(self) -> dict[str, float]:
        values = self.dut.GetOutputPort("phase").Eval(self.context)
        return dict(zip(PHASE_NAMES, values, strict=True))

    def valid(self) -> np.ndarray:
        _, _, valid = split_goals_vector(self.dut.GetOutputPort("goals").Eval(self.context))
        return valid


def test_the_goal_set_switches_at_a_grasp_and_back_at_a_release():
    b = Bench()
    assert b.valid().tolist() == [True, True, True, False]  # reach: the blocks
    b.set(tool=BLOCKS[1], grip=1.0, width=0.050)  # closing on block 1: fingers stop at 5 cm
    b.run(3)  # not settled yet (0.1 s)
    assert b.phase()["phase"] == REACH
    b.run(5)
    p = b.phase()
    assert p["phase"] == HOLD and p["held"] == 1 and p["grasps"] == 1
    assert b.valid().tolist() == [False, False, False, True]  # carry: the box only
    positions, _, _ = split_goals_vector(b.dut.GetOutputPort("goals").Eval(b.context))
    np.testing.assert_array_equal(positions[3], BOX[0])
    # Carry block 1 into the box and open.
    b.objects[1] = [0.3, 0.4, 0.05]
    b.set(tool=b.objects[1], grip=0.0, width=0.050)
    b.run(1)
    p = b.phase()
    assert p["phase"] == REACH and p["held"] == -1 and p["releases"] == 1 and p["placed"] == 1
    assert b.valid().tolist() == [True, False, True, False]  # the placed block is out of the set
    # Knocked out of the box: a goal again, where it now lies.
    b.objects[1] = [0.5, 0.2, 0.025]
    b.set()
    b.run(1)
    assert b.valid().tolist() == [True, True, True, False] and b.phase()["placed"] == 0
    positions, _, _ = split_goals_vector(b.dut.GetOutputPort("goals").Eval(b.context))
    np.testing.assert_array_equal(positions[1], [0.5, 0.2, 0.025])


def test_a_slip_is_a_drop_and_a_close_on_nothing_is_counted_not_held():
    b = Bench()
    b.set(tool=BLOCKS[2], grip=1.0, width=0.05)
    b.run(8)
    assert b.phase()["phase"] == HOLD
    b.set(width=CLOSED)  # the block slipped out: the fingers close fully
    b.run(1)
    p = b.phase()
    assert p["phase"] == REACH and p["drops"] == 1 and p["held"] == -1
    assert b.valid().tolist() == [True, True, True, False]
    b.run(20)  # still closed on nothing: counted once, never held
    assert b.phase()["empty_closes"] == 0 and b.phase()["phase"] == REACH
    b.set(grip=0.0, width=0.085)
    b.run(1)
    b.set(grip=1.0, width=CLOSED + 0.5 * MARGIN)  # a close on nothing (within the margin)
    b.run(20)
    p = b.phase()
    assert p["empty_closes"] == 1 and p["phase"] == REACH and p["grasps"] == 1


def test_the_phase_state_is_in_the_context():
    b = Bench()
    b.set(tool=BLOCKS[0], grip=1.0, width=0.05)
    b.run(8)
    clone = b.context.Clone()
    fresh = b.dut.CreateDefaultContext()
    assert b.dut.GetOutputPort("phase").Eval(clone)[0] == HOLD
    b.dut.GetInputPort("object_positions").FixValue(fresh, BLOCKS.reshape(-1))
    assert b.dut.GetOutputPort("phase").Eval(fresh)[0] == REACH


@settings(max_examples=40, deadline=None)
@given(
    st.lists(
        st.tuples(st.sampled_from([0.0, 1.0]), st.floats(0.0, 0.09), st.integers(0, 2)),
        min_size=1,
        max_size=12,
    )
)
def test_the_goal_set_always_matches_the_phase_and_a_hold_needs_a_width(script):
    """Whatever the command and width sequence: objects are goals exactly in the reach phase
    (unless placed), the box exactly while holding; a hold starts only when the fingers stopped
    above the closed width; counters never decrease."""
    b = Bench(settle_time=0.04)
    before = b.phase()
    for grip, width, near in script:
        b.set(tool=BLOCKS[near], grip=grip, width=width)
        b.run(3)
        p = b.phase()
        valid = b.valid()
        holding = p["phase"] == HOLD
        assert valid[3] == holding
        assert not holding or not valid[:3].any()
        if not holding:
            assert p["held"] == -1
        if holding and p["grasps"] > before["grasps"]:
            assert width > CLOSED + MARGIN and grip == 1.0
        for name in PHASE_NAMES[2:6]:
            assert p[name] >= before[name]
        before = p


def test_object_positions_come_from_the_body_poses_with_latency_and_seeded_noise():
    dut = ObjectPositionSource(body_indices=[1, 2], period=PERIOD, latency_steps=2)
    context = dut.CreateDefaultContext()
    poses = [RigidTransform()] * 3

    def at(step: int) -> list[RigidTransform]:
        return [
            RigidTransform(),
            RigidTransform(RollPitchYaw(0, 0, 0.3), [0.1 * step, 0.0, 0.025]),
            RigidTransform(RollPitchYaw(0, 0, -0.2), [0.5, 0.01 * step, 0.025]),
        ]

    port = dut.GetInputPort("body_poses")
    port.FixValue(context, at(0))
    sim = Simulator(dut, context)
    sim.Initialize()
    for step in range(1, 6):
        port.FixValue(context, at(step))
        sim.AdvanceTo(step * PERIOD - 1e-9)  # the update at step·period has not run yet
        seen = dut.GetOutputPort("object_positions").Eval(context).reshape(2, 3)
        # Updates ran at 0 .. (step-1)·period, the last one seeing at(step); the output is
        # the sample 2 periods older (the initial one until then).
        expected = max(step - 2, 0)
        np.testing.assert_allclose(seen[0], [0.1 * expected, 0, 0.025], atol=1e-15)
        np.testing.assert_allclose(seen[1], [0.5, 0.01 * expected, 0.025], atol=1e-15)
    np.testing.assert_allclose(dut.GetOutputPort("object_yaws").Eval(context), [0.3, -0.2])
    del poses
    noisy = ObjectPositionSource(body_indices=[1], period=PERIOD, noise_std=0.002, seed=3)
    samples = []
    for _ in range(2):
        c = noisy.CreateDefaultContext()
        noisy.GetInputPort("body_poses").FixValue(c, at(0))
        s = Simulator(noisy, c)
        s.AdvanceTo(0.2)
        samples.append(noisy.GetOutputPort("object_positions").Eval(c).copy())
    np.testing.assert_array_equal(samples[0], samples[1])  # the noise comes from the seed
    assert 0 < np.linalg.norm(samples[0] - [0.0, 0.0, 0.025]) < 0.02


@pytest.mark.parametrize("bad", [dict(num_objects=0), dict(place_goals=np.zeros((0, 3)))])
def test_bad_arguments_are_refused(bad):
    args = dict(num_objects=2, place_goals=BOX, period=PERIOD, closed_width=0.0) | bad
    with pytest.raises(ValueError):
        PickPlacePhase(**args)


def test_the_width_is_read_only_once_the_fingers_have_stopped():
    b = Bench(settle_time=0.04)
    b.set(tool=BLOCKS[0], grip=1.0)

    def step(width: float) -> float:  # exactly one update of the block, a period later
        b.set(width=width)
        b.context.SetDiscreteState(b.dut.EvalUniquePeriodicDiscreteUpdate(b.context))
        b.context.SetTime(b.context.get_time() + PERIOD)
        return b.phase()["phase"]

    assert step(0.085) == REACH
    for width in (0.083, 0.081, 0.079, 0.077):  # closing at 0.1 m/s: 2 mm per period
        assert step(width) == REACH  # still moving: not read, however wide
    assert step(0.0505) == REACH  # met the block: 26.5 mm in the last period
    assert step(0.0505) == HOLD  # stopped: read
    assert b.phase()["held"] == 0  # block 0, under the tool


@settings(max_examples=40, deadline=None)
@given(
    st.lists(st.floats(-3.1, 3.1), min_size=3, max_size=3),
    st.lists(st.floats(-3.1, 3.1), min_size=3, max_size=3),
    st.lists(st.floats(-3.1, 3.1), min_size=3, max_size=3),
    st.floats(-3.1, 3.1),
)
def test_a_blocks_grasp_yaw_turns_as_far_as_the_block_has_turned(grasp, start, now, place):
    """``goal_yaws``: each object's grasp yaw plus how far it has turned about W z since the
    start (a rotation's composition about one axis, compared on the circle), the place target's
    unchanged; without ``grasp_yaws`` the block has neither yaw port."""
    dut = PickPlacePhase(
        num_objects=len(BLOCKS),
        place_goals=BOX,
        period=PERIOD,
        closed_width=CLOSED,
        grasp_yaws=[*grasp, place],
        start_yaws=start,
    )
    context = dut.CreateDefaultContext()
    dut.GetInputPort("object_positions").FixValue(context, BLOCKS.reshape(-1))
    dut.GetInputPort("object_yaws").FixValue(context, now)
    yaws = dut.GetOutputPort("goal_yaws").Eval(context)
    for i in range(len(BLOCKS)):
        turned = (
            RollPitchYaw(0, 0, now[i]).ToRotationMatrix()
            @ RollPitchYaw(0, 0, -start[i]).ToRotationMatrix()
        )
        expected = (turned @ RollPitchYaw(0, 0, grasp[i]).ToRotationMatrix()).matrix()
        got = RollPitchYaw(0, 0, yaws[i]).ToRotationMatrix().matrix()
        np.testing.assert_allclose(got, expected, atol=1e-9)
        assert -np.pi < yaws[i] <= np.pi
    assert yaws[-1] == place
    plain = PickPlacePhase(num_objects=1, place_goals=BOX, period=PERIOD, closed_width=CLOSED)
    assert not plain.HasInputPort("object_yaws") and not plain.HasOutputPort("goal_yaws")
