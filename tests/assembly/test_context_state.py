"""All simulation state lives in the Context (issue 12 item 5), for every controller.

The properties a user relies on when cloning contexts, running several simulators of one diagram
or rerunning a scenario:

- two contexts of one diagram advanced interleaved give the same logs as each advanced alone,
  also when two threads advance them at once (no block shares working memory between contexts:
  :mod:`maples_drake.systems.scratch`);
- a cloned context continues exactly as the original (its working memory a copy that works:
  the policy's forward, whose buffers are views of one another, is rebuilt, not copied);
- two runs of the same scenario write bit-identical ``trajectory.csv`` files and end in identical
  Context state (timing is a log beside the Context, not state).

The reference for each is a separate, uninterrupted simulation of a freshly built diagram.
"""

import copy
import sys
import threading
from dataclasses import replace

import numpy as np
import pytest
from pydrake.systems.analysis import InitializeParams, Simulator

from maples_drake.assembly import controller_registry
from maples_drake.assembly.diagram import build_diagram, simulate
from maples_drake.assembly.scenario import load_scenario
from maples_drake.model.episode import write_trajectory_csv
from tests.support import PICK, REPO, scripted_pick

CONTROLLERS = controller_registry.names()  # every controller of the package
DURATION = 1.6  # s: the robot is well on its way (the reach starts after a 0.3 s rest)
CHUNK = 0.1  # s between switches of the interleaved runs


@pytest.fixture(scope="module")
def scenario():
    # Measurement noise on: the noise of every sample must come from the seed, not from history.
    base = load_scenario(PICK)
    return replace(base, seed=3, operator=replace(base.operator, noise_std=0.001))


def state_of(context) -> list[np.ndarray]:
    """Every number of the Context's state: continuous, discrete groups and abstract values
    (the MPC's remembered solution as its arrays)."""
    parts = [context.get_continuous_state_vector().CopyToVector()]
    discrete = context.get_discrete_state()
    parts += [discrete.get_vector(i).CopyToVector() for i in range(discrete.num_groups())]
    abstract = context.get_abstract_state()
    for i in range(abstract.size()):
        try:
            value = abstract.get_value(i).get_value()
        except RuntimeError:  # a C++-only value: the plant's last-step memory (sampled ports),
            continue  # a function of the discrete state compared above
        if value is None:
            continue
        if hasattr(value, "__dataclass_fields__"):
            arrays = [v for v in vars(value).values() if isinstance(v, np.ndarray)]
            parts += [np.asarray(v, dtype=float).ravel() for v in arrays if v.dtype.kind in "fi"]
        else:
            parts.append(np.asarray(value, dtype=float).ravel())
    return parts


def assert_same_state(a, b) -> None:
    sa, sb = state_of(a), state_of(b)
    assert len(sa) == len(sb)
    for x, y in zip(sa, sb, strict=True):
        np.testing.assert_array_equal(x, y)


def logged(maples, context) -> dict[str, np.ndarray]:
    data = maples.logs.data(context)
    data.pop("controller_ms")  # wall time: a log beside the Context, different every run
    return {"t": maples.logs.times(context), **data}


def assert_same_logs(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for key in a:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)


def alone(scenario, controller: str, duration: float = DURATION):
    """A fresh diagram simulated without interruption: the reference answer."""
    maples = build_diagram(scenario, controller=controller)
    simulator = Simulator(maples.diagram)
    simulator.Initialize()
    simulator.AdvanceTo(duration)
    return maples, simulator.get_context()


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_two_contexts_interleaved_match_each_alone(scenario, controller):
    maples = build_diagram(scenario, controller=controller)
    first = Simulator(maples.diagram)
    second = Simulator(maples.diagram)
    # The second context runs the same diagram from another start: the robot's joints differ.
    plant = maples.robot.plant
    plant_context = plant.GetMyMutableContextFromRoot(second.get_mutable_context())
    q = plant.GetPositions(plant_context)
    plant.SetPositions(plant_context, q + 0.02)
    first.Initialize()
    second.Initialize()
    t = 0.0
    while t < DURATION - 1e-9:
        t = min(DURATION, t + CHUNK)
        first.AdvanceTo(t)
        second.AdvanceTo(t)
    reference, reference_context = alone(scenario, controller)
    assert_same_logs(logged(maples, first.get_context()), logged(reference, reference_context))
    assert_same_state(first.get_context(), reference_context)

    # The second context alone: the same diagram built again, the same joint offset.
    again = build_diagram(scenario, controller=controller)
    solo = Simulator(again.diagram)
    solo_plant_context = again.robot.plant.GetMyMutableContextFromRoot(solo.get_mutable_context())
    again.robot.plant.SetPositions(solo_plant_context, q + 0.02)
    solo.Initialize()
    solo.AdvanceTo(DURATION)
    assert_same_logs(logged(maples, second.get_context()), logged(again, solo.get_context()))
    assert_same_state(second.get_context(), solo.get_context())


@pytest.fixture
def thread_switches_often():
    """The interpreter hands the GIL between threads every microsecond (default 5 ms), so that
    two simulations in two threads switch inside the blocks' calculations."""
    before = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)
    yield
    sys.setswitchinterval(before)


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_two_contexts_in_two_threads_match_each_alone(scenario, controller, thread_switches_often):
    maples = build_diagram(scenario, controller=controller)
    simulators = [Simulator(maples.diagram) for _ in range(2)]
    plant = maples.robot.plant  # the second starts from other joints, as above
    plant_context = plant.GetMyMutableContextFromRoot(simulators[1].get_mutable_context())
    q = plant.GetPositions(plant_context)
    plant.SetPositions(plant_context, q + 0.02)
    errors = []

    def run(simulator):
        try:
            simulator.Initialize()
            simulator.AdvanceTo(DURATION)
        except Exception as error:  # pragma: no cover - reported below
            errors.append(error)

    threads = [threading.Thread(target=run, args=(s,)) for s in simulators]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert not errors, errors
    reference, reference_context = alone(scenario, controller)
    assert_same_logs(
        logged(maples, simulators[0].get_context()), logged(reference, reference_context)
    )
    again = build_diagram(scenario, controller=controller)
    solo = Simulator(again.diagram)
    solo_plant_context = again.robot.plant.GetMyMutableContextFromRoot(solo.get_mutable_context())
    again.robot.plant.SetPositions(solo_plant_context, q + 0.02)
    solo.Initialize()
    solo.AdvanceTo(DURATION)
    assert_same_logs(logged(maples, simulators[1].get_context()), logged(again, solo.get_context()))


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_a_cloned_context_continues_identically(scenario, controller):
    maples = build_diagram(scenario, controller=controller)
    simulator = Simulator(maples.diagram)
    simulator.Initialize()
    simulator.AdvanceTo(0.5 * DURATION)
    clone = simulator.get_context().Clone()
    copied = copy.deepcopy(simulator.get_context())
    simulator.AdvanceTo(DURATION)
    for start in (clone, copied):
        continued = Simulator(maples.diagram, start)
        # A continuation: the initialization events (filter and velocity stage resets) ran once.
        continued.Initialize(InitializeParams(suppress_initialization_events=True))
        continued.AdvanceTo(DURATION)
        # The continuation publishes once more at its start time (Drake publishes at
        # initialization): the log repeats that sample, with the same values.
        resumed = logged(maples, continued.get_context())
        _, first = np.unique(resumed["t"], return_index=True)
        assert len(first) == len(resumed["t"]) - 1
        assert_same_logs(
            {k: v[first] for k, v in resumed.items()}, logged(maples, simulator.get_context())
        )
        assert_same_state(continued.get_context(), simulator.get_context())


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_two_runs_are_bit_identical(scenario, controller, tmp_path):
    paths, contexts = [], []
    for run in range(2):
        maples = build_diagram(scenario, controller=controller)
        result = simulate(maples, duration=DURATION)
        path = tmp_path / f"trajectory_{run}.csv"
        write_trajectory_csv(result.log, path)
        paths.append(path)
        _, context = alone(scenario, controller)
        contexts.append(context)
    assert paths[0].read_bytes() == paths[1].read_bytes()
    assert_same_state(contexts[0], contexts[1])


def test_behaviour_noise_is_a_function_of_the_update_time_in_any_context(scenario):
    # Algorithm 1's command noise: rng(seed, round(t / period)), whichever context updates.
    from maples_drake.learning.diagram_driver import make_behaviour_controller

    std, seed = 0.002, 5
    maples = build_diagram(
        scenario,
        controller=make_behaviour_controller(
            scenario, policy=None, alpha=1.0, noise_std=std, noise_seed=seed
        ),
    )
    block, period = maples.controller, scenario.control_period
    simulators = [Simulator(maples.diagram) for _ in range(2)]
    for simulator in simulators:
        simulator.Initialize()
    for k in (1, 2, 5, 9):  # the two contexts in turn, the second one step behind
        for lag, simulator in enumerate(simulators):
            simulator.AdvanceTo((k - lag + 0.5) * period)
            context = block.GetMyContextFromRoot(simulator.get_context())
            noise = block.GetOutputPort("tool_velocity_command").Eval(context) - (
                block.GetOutputPort("mpc_command").Eval(context)
            )
            draw = np.random.default_rng([seed, k - lag]).standard_normal(3)
            np.testing.assert_allclose(noise, std / period * draw, rtol=0, atol=1e-12)


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_step_times_are_logged_beside_the_context(scenario, controller):
    # One record per control update, at k·period; the whole step (inputs evaluated through the
    # diagram) takes at least the controller's own work; the episode log shows the compute time.
    maples = build_diagram(scenario, controller=controller)
    result = simulate(maples, duration=0.5)
    timer = maples.controller.step_timer
    period = scenario.control_period
    updates = np.arange(len(timer)) * period
    np.testing.assert_allclose(timer.times, updates, rtol=0, atol=1e-9)
    assert 0.5 - 1.5 * period < updates[-1] <= 0.5
    assert np.all(timer.step_ms >= timer.compute_ms) and np.all(timer.compute_ms >= 0.0)
    # The row logged at t_k (the end of a step) shows the update at t_{k-1}; row 0 none.
    k = np.round(result.log.t / period).astype(int)
    assert k[0] == 0 and np.isnan(result.log.controller_ms[0])
    np.testing.assert_array_equal(result.log.controller_ms[1:], timer.compute_ms[k[1:] - 1])


@pytest.mark.parametrize("controller", ["mpc", "policy"])
def test_the_pick_and_place_scene_keeps_all_its_state_in_the_context(controller):
    """The gripper, the free blocks, the phase block and perception: a context advanced
    interleaved with another, and a clone taken mid-grasp, continue exactly as a run alone."""
    scenario = load_scenario(REPO / "diagrams" / "pick_gripper.yaml")
    scenario = replace(
        scenario,
        pick_and_place=replace(scenario.pick_and_place, perception_noise_std=0.001),
    )
    operator = scripted_pick(scenario)
    duration, chunk = 4.8, 0.4  # past the grasp (the command closes at 3.3 s)
    maples = build_diagram(scenario, controller=controller, operator=operator)
    first, second = Simulator(maples.diagram), Simulator(maples.diagram)
    first.Initialize()
    second.Initialize()
    t = 0.0
    while t < duration - 1e-9:
        t = min(duration, t + chunk)
        first.AdvanceTo(t)
        second.AdvanceTo(min(duration, t + 0.13))  # the other context a little ahead
        if abs(t - 3.6) < 1e-9:
            clone = first.get_context().Clone()
    reference = build_diagram(scenario, controller=controller, operator=operator)
    solo = Simulator(reference.diagram)
    solo.Initialize()
    solo.AdvanceTo(duration)
    assert_same_logs(logged(maples, first.get_context()), logged(reference, solo.get_context()))
    assert_same_state(first.get_context(), solo.get_context())
    assert maples.logs.data(first.get_context())["phase"][-1][0] == 1.0  # holding the block
    continued = Simulator(maples.diagram, clone)
    continued.Initialize(InitializeParams(suppress_initialization_events=True))
    continued.AdvanceTo(duration)
    assert_same_state(continued.get_context(), solo.get_context())
