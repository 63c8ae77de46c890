"""The worked plug-in example ``examples/goal_belief.py`` (goal-belief assistance).

- Its belief, driven through its ports along hand-made and generated operator paths, equals the
  closed form of the maximum-entropy posterior written out here,
  ``b_K(g) ∝ p(g) exp(η (‖x_0 − g‖ − ‖x_K − g‖))``, and its command the assistance law of its
  docstring evaluated on that closed-form belief.
- The belief lives in the Context: two contexts of one block, driven in turn along different
  paths, each follow their own closed form.
- Plugged into the full diagram (``--controller examples.goal_belief:make`` from the repository
  root, as docs/controllers.md shows, and by file path), it ends at the operator's goal; the evaluation
  accepts it (``--controller``, replay selectors, spawned workers).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

REPO = Path(__file__).resolve().parents[2]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from examples import goal_belief  # noqa: E402  (the example lives outside the package)
from maples_drake.apps.cli import main  # noqa: E402
from maples_drake.assembly import arguments  # noqa: E402
from maples_drake.assembly.diagram import build_diagram, intended_goal_index, simulate  # noqa: E402
from maples_drake.assembly.scenario import load_scenario  # noqa: E402
from maples_drake.evaluation import experiments  # noqa: E402
from maples_drake.evaluation.replays import select  # noqa: E402
from maples_drake.evaluation.runner import run_episodes  # noqa: E402

PICK = REPO / "diagrams" / "pick_four_blocks.yaml"
PACKED = REPO / "diagrams" / "packed_goals.yaml"
BY_FILE = f"{REPO / 'examples' / 'goal_belief.py'}:make"
N = 4  # horizon of the reference ports in the unit tests
PERIOD = 0.02


def closed_form_belief(prior, goals, x0, xK, eta):
    """``b_K(g) = p(g) exp(η (‖x_0 − g‖ − ‖x_K − g‖)) / Z``."""
    log_odds = np.log(prior / prior.sum()) + eta * (
        np.linalg.norm(goals - x0, axis=1) - np.linalg.norm(goals - xK, axis=1)
    )
    weights = np.exp(log_odds - log_odds.max())
    return weights / weights.sum()


def expected_command(belief, goals, x, x_ref, u_ref, k, k_goal, a_max, u_max):
    """The docstring's law: ``u = u_teleop + Σ a_g (u_g − u_teleop)``, clipped."""
    G = len(goals)
    u_teleop = u_ref + k * (x_ref - x)
    u = u_teleop.copy()
    for g in range(G):
        a = a_max if G == 1 else a_max * min(max((belief[g] - 1 / G) / (1 - 1 / G), 0.0), 1.0)
        u_goal = np.clip(k_goal * (goals[g] - x), -u_max, u_max)
        u += a * (u_goal - u_teleop)
    return np.clip(u, -u_max, u_max)


def make_dut(goals, prior, eta, a_max=1.0):
    return goal_belief.GoalBeliefAssistance(
        goals=goals,
        horizon=N,
        rationality=eta,
        teleop_gain=10.0,
        goal_gain=4.0,
        max_assistance=a_max,
        prior=prior,
        period=PERIOD,
        u_max=0.5,
    )


def step(dut, context, x_ref, x, u_ref):
    """One periodic update with these inputs, through the ports."""
    dut.GetInputPort("reference_positions").FixValue(context, np.tile(x_ref, N + 1))
    dut.GetInputPort("reference_velocities").FixValue(context, np.tile(u_ref, N))
    dut.GetInputPort("tool_position").FixValue(context, x)
    context.SetDiscreteState(dut.EvalUniquePeriodicDiscreteUpdate(context))


GOALS = np.array([[0.40, -0.20, 0.05], [0.55, 0.0, 0.05], [0.40, 0.20, 0.05]])
PATH = np.array(  # an operator from home towards goal 2, hand-made
    [
        [0.45, 0.0, 0.30],
        [0.44, 0.04, 0.26],
        [0.43, 0.09, 0.20],
        [0.42, 0.14, 0.12],
        [0.41, 0.18, 0.07],
    ]
)


def test_belief_is_the_closed_form_posterior_on_a_hand_made_path():
    prior, eta = np.array([1.0, 2.0, 1.0]), 30.0
    dut = make_dut(GOALS, prior, eta)
    context = dut.CreateDefaultContext()
    np.testing.assert_allclose(
        dut.GetOutputPort("goal_belief").Eval(context), prior / 4, rtol=1e-12
    )
    x, u_ref = np.array([0.45, 0.0, 0.30]), np.array([0.0, 0.1, -0.1])
    for k, x_ref in enumerate(PATH):
        step(dut, context, x_ref, x, u_ref)
        belief = dut.GetOutputPort("goal_belief").Eval(context)
        expected = closed_form_belief(prior, GOALS, PATH[0], x_ref, eta)
        np.testing.assert_allclose(belief, expected, rtol=1e-10, atol=1e-15)
        u = dut.GetOutputPort("tool_velocity_command").Eval(context)
        np.testing.assert_allclose(
            u, expected_command(expected, GOALS, x, x_ref, u_ref, 10.0, 4.0, 1.0, 0.5), atol=1e-12
        )
        if k == 0:  # no motion yet: the prior, so no assistance (uniform would be plain teleop)
            np.testing.assert_allclose(belief, prior / 4, rtol=1e-12)
    # By the end the operator has come 0.25 m closer to goal 2 than to goal 0.
    assert belief[2] > 0.99


@settings(max_examples=60, deadline=None)
@given(
    G=st.integers(1, 5),
    K=st.integers(1, 15),
    eta=st.floats(0.0, 100.0),
    seed=st.integers(0, 2**32 - 1),
)
def test_belief_and_command_match_the_closed_form_on_generated_paths(G, K, eta, seed):
    rng = np.random.default_rng(seed)
    goals = rng.uniform([0.3, -0.3, 0.0], [0.7, 0.3, 0.3], size=(G, 3))
    prior = rng.uniform(0.1, 3.0, size=G)
    path = np.cumsum(rng.normal(0.0, 0.01, size=(K + 1, 3)), axis=0) + [0.45, 0.0, 0.3]
    dut = make_dut(goals, prior, eta, a_max=0.8)
    context = dut.CreateDefaultContext()
    x = rng.uniform([0.3, -0.3, 0.0], [0.7, 0.3, 0.3])
    u_ref = rng.normal(0.0, 0.2, 3)
    for x_ref in path:
        step(dut, context, x_ref, x, u_ref)
    expected = closed_form_belief(prior, goals, path[0], path[-1], eta)
    belief = dut.GetOutputPort("goal_belief").Eval(context)
    np.testing.assert_allclose(belief, expected, rtol=1e-9, atol=1e-14)
    np.testing.assert_allclose(
        dut.GetOutputPort("tool_velocity_command").Eval(context),
        expected_command(expected, goals, x, path[-1], u_ref, 10.0, 4.0, 0.8, 0.5),
        atol=1e-9,
    )


def test_the_belief_lives_in_the_context():
    prior, eta = np.ones(3), 40.0
    dut = make_dut(GOALS, prior, eta)
    a, b = dut.CreateDefaultContext(), dut.CreateDefaultContext()
    other = PATH * [1.0, -1.0, 1.0]  # the mirror image: towards goal 0
    x, u_ref = np.zeros(3) + [0.45, 0.0, 0.3], np.zeros(3)
    for p, q in zip(PATH, other, strict=True):
        step(dut, a, p, x, u_ref)
        step(dut, b, q, x, u_ref)
    np.testing.assert_allclose(
        dut.GetOutputPort("goal_belief").Eval(a),
        closed_form_belief(prior, GOALS, PATH[0], PATH[-1], eta),
        rtol=1e-10,
    )
    np.testing.assert_allclose(
        dut.GetOutputPort("goal_belief").Eval(b),
        closed_form_belief(prior, GOALS, other[0], other[-1], eta),
        rtol=1e-10,
    )
    fresh = dut.CreateDefaultContext()  # and a new context starts from the prior again
    np.testing.assert_allclose(dut.GetOutputPort("goal_belief").Eval(fresh), prior / 3)


# ---------------------------------------------------------------------------------------------
# In the diagram and in the evaluation
# ---------------------------------------------------------------------------------------------


def test_simulate_with_the_example_from_the_repository_root(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(REPO)  # docs/controllers.md's command, run where it runs
    out = tmp_path / "out"
    spec = "examples.goal_belief:make"
    assert main(["simulate", str(PICK), "--controller", spec, "--out", str(out)]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    scenario = load_scenario(PICK)
    assert metrics["controller"] == spec
    assert metrics["intended_goal"] == intended_goal_index(scenario)  # the synthetic operator's
    assert metrics["reached_goal"] == metrics["intended_goal"]
    assert metrics["final_goal_error_m"] < scenario.success_radius


def test_the_example_reaches_the_operators_goal_among_packed_goals():
    scenario = load_scenario(PACKED)
    maples = build_diagram(scenario, controller=BY_FILE)
    result = simulate(maples)
    goal = arguments.goal_positions(scenario)[
        scenario.operator.synthetic.goal
    ]  # the operator's, by design
    assert np.linalg.norm(result.log.robot[-1] - goal) < scenario.success_radius


def test_the_evaluation_takes_the_example_as_a_controller(tmp_path, capsys, monkeypatch):
    names, unavailable = experiments.available_controllers(requested=[BY_FILE, "teleop"])
    assert names == (BY_FILE, "teleop") and unavailable == {}
    planned = experiments.plan(names, sizes=experiments.QUICK)
    (chosen,) = select([f"packed/{BY_FILE}/1"], planned, controllers=names)
    assert (chosen.controller, chosen.operator_index) == (BY_FILE, 1)
    # Spawned workers import the plug-in themselves. (The runner sets the workers' thread
    # counts in this process's environment; restore it after, for numba's sake here.)
    for name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
        monkeypatch.setenv(name, "1")
    specs = [s for s in planned["packed"] if s.controller == BY_FILE]
    results = run_episodes(specs, workers=2, progress=False)
    for result in results:
        assert not result.metrics["wrong_goal"]
        assert result.metrics["final_goal_error_m"] < 0.01
    code = main(
        ["evaluate", "--quick", "--controller", "no_such_module:make", "--out", str(tmp_path / "e")]
    )
    assert code == 2
    assert "no_such_module" in capsys.readouterr().err
    assert not (tmp_path / "e").exists()
