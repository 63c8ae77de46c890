"""The one list of controllers, and the contract a controller block keeps.

Every part of the package that names a controller reads it from here: the scenario's
``controller:`` check, the command line's ``--controller`` (its help and its check), the diagram
builder, the evaluation (which controllers run, in what order, their labels and colours in the
report) and ``bench`` and ``soak``. Adding a controller to the package is one
:class:`ControllerEntry` in :data:`CONTROLLERS`.

A user's controller needs no entry: wherever a controller name is accepted, so is
``MODULE:CALLABLE`` (a *plug-in*), where ``CALLABLE(scenario)`` returns the block. ``MODULE`` is a
dotted module name, imported with the current directory first on ``sys.path`` (as
``python -m`` does, so ``examples.goal_belief:make`` works from the repository root), or the path
of a ``.py`` file (in a scenario file, relative to the scenario file). The callable may carry a
``label`` (the report's and figures' name for it) and a ``colour`` (a matplotlib colour)
attribute; otherwise the report names it by its ``MODULE:CALLABLE`` string. Python users can also
hand :func:`maples_drake.assembly.diagram.build_diagram` a ready block (``controller=block``).

The contract (:data:`INPUT_PORTS`, :data:`OUTPUT_PORTS`, :data:`LOGGED_PORTS`, and in yaw mode
:data:`YAW_INPUT_PORTS`, :data:`YAW_OUTPUT_PORTS`; sizes for the scenario's horizon N). A block
is any pydrake ``System`` (normally a ``LeafSystem``; a ``Diagram`` works too). Its input ports
must each be one of the common inputs, by name and size; it declares only those it uses, and the
builder connects each by name. It must have the output ``tool_velocity_command``; the outputs of
:data:`LOGGED_PORTS` are logged when present. Other outputs are allowed and left unconnected. All ports are vector-valued. A block that breaks the
contract gets one :class:`~maples_drake.base.errors.InputError` naming the port and its expected size
(:func:`check_block`).

Timing is optional: a block with a ``step_timer`` attribute (a
:class:`~maples_drake.systems.controllers.base.StepTimer` in which its update records its wall
time, beside the Context, not in it) has its compute time logged as ``controller_ms``; without
one the log holds NaN there and the evaluation reports no step time for it.

======================== ========= ===== ============================================================
input port               size      unit  what
======================== ========= ===== ============================================================
tool_position            3         m     measured tool (tool0) position ``x`` in W
reference_positions      (N+1)·3   m     the operator reference ``x_{d,0..N}`` (Kalman estimate
                                         propagated over the horizon), row-major (knot, axis)
reference_velocities     N·3       m/s   ``u_{d,0..N−1}``, the reference's velocities
weight                   N+1       –     goal weight ``w_i`` (eq. 2): 1 far from every goal
nearest_goal             (N+1)·3   m     ``g*_i``, the goal nearest ``x_{d,i}``
nearest_goal_rotation    (N+1)·9   –     its rotation ``R*_i = ᵍR_b``, row-major
tool_yaw                 1         rad   yaw mode only: measured tool yaw ψ (:mod:`maples_drake.base.yaw`)
reference_yaws           N+1       rad   yaw mode only: operator yaw reference ``ψ_{d,0..N}``
                                         (unwrapped)
reference_yaw_rates      N         rad/s yaw mode only: ``ω_{d,0..N−1}``
nearest_goal_yaw         N+1       rad   yaw mode only: grasp yaw ψ_g of ``g*_i``
nearest_goal_symmetry    N+1       –     yaw mode only: n-fold symmetry n of ``g*_i`` (a float)
======================== ========= ===== ============================================================

========================== ===== ===== ============================================================
output port                size  unit  what
========================== ===== ===== ============================================================
tool_velocity_command      3     m/s   the command (required); the safety stage and the velocity
                                       stage follow it
solver_status              7     –     status code (0 = ok), outer and inner iterations, violation,
                                       failures, invalid inputs and deadline steps so far
                                       (optional; logged, as the MPC's)
tool_yaw_rate_command      1     rad/s yaw mode, optional: the yaw-rate command ω about W z (the
                                       safety stage and the velocity stage follow it); a block
                                       without it leaves ω = 0 (the tool keeps its yaw)
guard_status               6     –     fallback (0/1), out of distribution, unseen constraint near,
                                       d / d_max, clearance (m), fallback steps so far (optional;
                                       logged, as the guarded policy's)
========================== ===== ===== ============================================================

Yaw mode (the scenario's ``yaw.enabled``): the builder also provides the inputs marked "yaw mode
only" (a block declares those it uses) and connects ``tool_yaw_rate_command`` when the block has
it. In a position-only scenario a block that declares a yaw input breaks the contract (the
diagram has no yaw to give it); a ``tool_yaw_rate_command`` output is then left unconnected.

The package's controllers update every ``scenario.control_period`` seconds at offset 0 and hold
their command in their state (so the command does not depend on the inputs at the same instant);
a plug-in should do the same, keeping whatever it remembers in its Context (its state), never in
``self``.
"""

from __future__ import annotations

import hashlib
import importlib
import importlib.util
import os
import re
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from maples_drake.assembly import arguments
from maples_drake.base.errors import InputError

if TYPE_CHECKING:
    from pydrake.systems.framework import System

    from maples_drake.assembly.schema import Scenario

# ---------------------------------------------------------------------------------------------
# The contract
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class PortSpec:
    """One port of the controller contract (module docstring)."""

    name: str
    size: Callable[[int], int]
    """The port's size for horizon N."""
    size_text: str
    """The size as a formula in N (for messages and documentation)."""
    unit: str
    meaning: str
    yaw: bool = False
    """Provided (or connected) only in yaw mode (the scenario's ``yaw.enabled``)."""


INPUT_PORTS: tuple[PortSpec, ...] = (
    PortSpec("tool_position", lambda N: 3, "3", "m", "measured tool position x"),
    PortSpec(
        "reference_positions", lambda N: (N + 1) * 3, "(N+1)·3", "m", "operator reference x_d"
    ),
    PortSpec("reference_velocities", lambda N: N * 3, "N·3", "m/s", "reference velocities u_d"),
    PortSpec("weight", lambda N: N + 1, "N+1", "–", "goal weight w (eq. 2)"),
    PortSpec("nearest_goal", lambda N: (N + 1) * 3, "(N+1)·3", "m", "nearest goal g*"),
    PortSpec(
        "nearest_goal_rotation", lambda N: (N + 1) * 9, "(N+1)·9", "–", "its rotation R*, row-major"
    ),
)
"""The common inputs a controller block may declare; the builder connects each by name."""

YAW_INPUT_PORTS: tuple[PortSpec, ...] = (
    PortSpec("tool_yaw", lambda N: 1, "1", "rad", "measured tool yaw ψ", yaw=True),
    PortSpec(
        "reference_yaws", lambda N: N + 1, "N+1", "rad", "operator yaw reference ψ_d", yaw=True
    ),
    PortSpec("reference_yaw_rates", lambda N: N, "N", "rad/s", "reference yaw rates ω_d", yaw=True),
    PortSpec("nearest_goal_yaw", lambda N: N + 1, "N+1", "rad", "grasp yaw ψ_g of g*", yaw=True),
    PortSpec(
        "nearest_goal_symmetry", lambda N: N + 1, "N+1", "–", "n-fold symmetry of g*", yaw=True
    ),
)
"""The further inputs of yaw mode (the scenario's ``yaw.enabled``), connected by name likewise."""

OUTPUT_PORTS: tuple[PortSpec, ...] = (
    PortSpec("tool_velocity_command", lambda N: 3, "3", "m/s", "tool velocity command u"),
)
"""The outputs every controller block must have."""

LOGGED_PORTS: tuple[PortSpec, ...] = (
    PortSpec(
        "solver_status", lambda N: 7, "7", "–", "solver status, iterations, violation, counts"
    ),
    PortSpec(
        "guard_status",
        lambda N: 6,
        "6",
        "–",
        "fallback, out of distribution, constraint near, d/d_max, clearance, fallback steps",
    ),
)
"""Optional outputs, logged when the block has them."""

YAW_OUTPUT_PORTS: tuple[PortSpec, ...] = (
    PortSpec("tool_yaw_rate_command", lambda N: 1, "1", "rad/s", "yaw-rate command ω", yaw=True),
)
"""Optional outputs of yaw mode, connected (and logged after the safety stage) when present."""


def _size(spec: PortSpec, N: int) -> str:
    """``3``, or ``(N+1)·3 = 63``."""
    size = str(spec.size(N))
    return size if spec.size_text == size else f"{spec.size_text} = {size}"


def check_block(
    block: object, horizon: int, *, origin: str | None = None, yaw: bool = False
) -> None:
    """Checks that ``block`` keeps the controller contract (module docstring) for ``horizon``.

    Args:
        block: the controller block.
        horizon: the scenario's horizon N (the ports' sizes depend on it).
        origin: where the block came from, for the message (default: its type's name).
        yaw: whether the diagram is in yaw mode (provides the yaw inputs).

    Raises:
        InputError: naming the first port that breaks the contract and its expected size.
    """
    from pydrake.systems.framework import PortDataType, System

    origin = origin or f"controller block {type(block).__name__}"
    if not isinstance(block, System):
        raise InputError(
            f"expected a pydrake LeafSystem (the controller block), got {type(block).__name__}",
            source=origin,
        )
    N = int(horizon)
    inputs = {spec.name: spec for spec in (*INPUT_PORTS, *YAW_INPUT_PORTS)}

    def wanted(spec: PortSpec) -> str:
        return f"a vector of size {_size(spec, N)} ({spec.unit}, {spec.meaning})"

    def check_port(port, spec: PortSpec, kind: str) -> None:
        expected = spec.size(N)
        if port.get_data_type() != PortDataType.kVectorValued:
            raise InputError(f"{kind} port '{spec.name}' must be {wanted(spec)}", source=origin)
        if port.size() != expected:
            raise InputError(
                f"{kind} port '{spec.name}' has size {port.size()}; expected {wanted(spec)}"
                f" for horizon N = {N}",
                source=origin,
            )

    for i in range(block.num_input_ports()):
        port = block.get_input_port(i)
        spec = inputs.get(port.get_name())
        if spec is None:
            common = ", ".join(
                f"{s.name} ({_size(s, N)}{', yaw mode' if s.yaw else ''})"
                for s in (*INPUT_PORTS, *YAW_INPUT_PORTS)
            )
            raise InputError(
                f"input port '{port.get_name()}' is not one the diagram provides;"
                f" a controller block may declare only these inputs (N = {N}): {common}",
                source=origin,
            )
        if spec.yaw and not yaw:
            raise InputError(
                f"input port '{spec.name}' is provided only in yaw mode (yaw.enabled: true);"
                " this scenario is position-only",
                source=origin,
            )
        check_port(port, spec, "input")
    for spec in OUTPUT_PORTS:
        if not block.HasOutputPort(spec.name):
            raise InputError(
                f"no output port '{spec.name}'; a controller block must have it: {wanted(spec)}",
                source=origin,
            )
        check_port(block.GetOutputPort(spec.name), spec, "output")
    for spec in (*LOGGED_PORTS, *YAW_OUTPUT_PORTS):
        if block.HasOutputPort(spec.name):
            check_port(block.GetOutputPort(spec.name), spec, "output")
    timer = getattr(block, "step_timer", None)
    if timer is not None and not (callable(getattr(timer, "at", None)) and hasattr(timer, "clear")):
        raise InputError(
            f"attribute 'step_timer' is a {type(timer).__name__}; expected a"
            " maples_drake.systems.controllers.base.StepTimer (or none: timing is optional)",
            source=origin,
        )


# ---------------------------------------------------------------------------------------------
# The package's controllers
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ControllerEntry:
    """One controller: how to build it from a scenario and how the evaluation shows it."""

    name: str
    """How a scenario and ``--controller`` name it."""
    label: str
    """How the report and the figures name it."""
    colour: str
    """Its colour in the evaluation's figures (a matplotlib colour)."""
    build: Callable[[Scenario], System]
    """``build(scenario)`` -> the block, configured from the scenario."""
    description: str = ""
    """One line for ``--help``."""
    cost_rank: int = 0
    """The evaluation submits episodes in this order (lowest first): slowest controllers first,
    so that no worker is left with a long tail."""
    paper_step_ms: float | None = None
    """Time per control step the paper reports for it (Fig. 10: i7 laptop, Python 3.10), ms."""
    compared_with: tuple[str, ...] = ()
    """Controllers the report sets beside it in its own section (the guarded policy: the MPC it
    falls back to and the plain policy)."""
    yaw_mode: bool = True
    """Whether it builds in a yaw-mode scenario (the yaw experiment runs only those that do)."""


def _build_mpc(scenario: Scenario) -> System:
    from maples_drake.systems.controllers.mpc import AlIlqrMpc

    if scenario.yaw.enabled:  # the 4-D MPC: position and yaw
        from maples_drake.systems.controllers.yaw_mpc import AlIlqrYawMpc

        return AlIlqrYawMpc(
            yaw=arguments.yaw_weights(scenario), **arguments.mpc_arguments(scenario)
        )
    return AlIlqrMpc(**arguments.mpc_arguments(scenario))


def _build_teleop(scenario: Scenario) -> System:
    from maples_drake.systems.controllers.direct_teleop import DirectTeleop

    yaw = scenario.yaw
    return DirectTeleop(
        horizon=scenario.mpc.horizon,
        gain=scenario.teleop.gain,
        period=scenario.control_period,
        u_max=arguments.command_limit(scenario),
        yaw_gain=yaw.teleop_gain if yaw.enabled else None,
        omega_max=yaw.omega_max if yaw.enabled else None,
    )


def _build_blend(scenario: Scenario) -> System:
    from maples_drake.systems.controllers.linear_blending import LinearBlending

    b = scenario.blend
    return LinearBlending(
        horizon=scenario.mpc.horizon,
        teleop_gain=scenario.teleop.gain,
        goal_gain=b.goal_gain,
        confidence_distance=b.confidence_distance,
        max_confidence=b.max_confidence,
        period=scenario.control_period,
        u_max=arguments.command_limit(scenario),
        yaw_teleop_gain=scenario.yaw.teleop_gain if scenario.yaw.enabled else None,
        omega_max=scenario.yaw.omega_max if scenario.yaw.enabled else None,
    )


def _build_policy(scenario: Scenario) -> System:
    from maples_drake.systems.controllers.maples_policy import MaplesPolicy, MaplesYawPolicy

    weights = arguments.policy_weights(
        scenario.policy, yaw=scenario.yaw.enabled
    )  # InputError while no file is there
    # A policy trained for another problem: a warning naming each field (policy.require_match:
    # an InputError).
    arguments.check_policy_match(
        scenario, arguments.policy_file(scenario.policy, scenario.yaw.enabled)
    )
    if (
        weights.yaw
    ):  # yaw mode (arguments.policy_weights refuses a yaw policy in a position-only scenario)
        return MaplesYawPolicy(
            weights=weights,
            horizon=scenario.mpc.horizon,
            period=scenario.control_period,
            u_max=None,  # the diagram's safety stage limits (and counts) out-of-range outputs
            dt=scenario.mpc.dt,  # the goals' knot spacing: the policy runs in a moving goal's frame
        )
    return MaplesPolicy(
        weights=weights,
        horizon=scenario.mpc.horizon,
        period=scenario.control_period,
        u_max=None,  # the diagram's safety stage limits (and counts) out-of-range outputs
        **_conditioning(scenario, weights),
    )


def _conditioning(scenario: Scenario, weights) -> dict[str, Any]:
    """A position policy's block arguments beyond the network: the goals' knot spacing (the
    policy runs in a moving goal's frame) and the conditioned policy's tuning."""
    if not weights.conditioned:
        return {"dt": scenario.mpc.dt}
    return {"tuning": arguments.policy_tuning(scenario), "dt": scenario.mpc.dt}


#: The policy format of the ``conditioned`` controller.
CONDITIONED_FORMAT = "maples-policy-conditioned-2"


def _conditioned_scenario(scenario: Scenario) -> Scenario:
    """``scenario`` with its policy the shipped conditioned one (its own ``policy.path`` when that
    is a conditioned policy's file, named by ``policy.format``)."""
    import dataclasses

    policy = policy_section("conditioned", scenario)
    return dataclasses.replace(scenario, policy=policy)


def policy_section(name: str, scenario: Scenario):
    """The ``policy:`` section the learned-policy controller ``name`` builds from (None for a
    controller without a learned policy): the scenario's own for ``policy`` and ``guarded``;
    for ``conditioned`` the shipped conditioned policy unless the scenario names that format."""
    import dataclasses

    if name in ("policy", "guarded"):
        return scenario.policy
    if name == "conditioned":
        if scenario.policy.format == CONDITIONED_FORMAT:
            return scenario.policy
        return dataclasses.replace(scenario.policy, path="", format=CONDITIONED_FORMAT)
    return None


def _build_conditioned(scenario: Scenario) -> System:
    if scenario.yaw.enabled:
        raise InputError(
            "the conditioned policy is position-only (goal velocity and tuning, no yaw); use it"
            " in a scenario without yaw mode",
            field="yaw.enabled",
        )
    return _build_policy(_conditioned_scenario(scenario))


def _build_guarded(scenario: Scenario) -> System:
    from maples_drake.policy.monitor import InputMonitor
    from maples_drake.policy.network import card_path, read_card
    from maples_drake.systems.controllers.guarded_policy import GuardedPolicy

    if scenario.yaw.enabled:
        raise InputError(
            "the guarded policy is position-only (its monitor and fallback are the position"
            " policy's and MPC's); use it in a scenario without yaw mode",
            field="yaw.enabled",
        )
    weights = arguments.policy_weights(scenario.policy)  # InputError while no policy file is there
    path = arguments.policy_file(scenario.policy)
    # Planes and obstacles the policy never saw are the guard's: only the rest must match.
    arguments.check_policy_match(scenario, path, unseen_constraints_guarded=True)
    monitor = InputMonitor.from_card(read_card(path), source=card_path(path))
    if monitor.input_size != weights.input_size:
        raise InputError(
            f"the card's input monitor is of {monitor.input_size} inputs, the policy has"
            f" {weights.input_size} ({weights.format})",
            source=card_path(path),
            field="input_monitor",
        )
    constraints = arguments.mpc_constraints(scenario)
    first = 1 if scenario.constraints.table else 0  # the table comes first; the policy saw it
    return GuardedPolicy(
        weights=weights,
        monitor=monitor,
        mpc=_build_mpc(scenario),
        constraint_distance=scenario.guard.constraint_distance,
        clear_time=scenario.guard.clear_time,
        plane_normals=constraints.plane_normals[first:],
        plane_offsets=constraints.plane_offsets[first:],
        ellipsoid_centers=constraints.ellipsoid_centers,
        ellipsoid_radii=constraints.ellipsoid_radii,
        horizon=scenario.mpc.horizon,
        period=scenario.control_period,
        **_conditioning(scenario, weights),
    )


CONTROLLERS: dict[str, ControllerEntry] = {
    entry.name: entry
    for entry in (
        ControllerEntry(
            "policy",
            "MAPLES policy",
            "tab:green",
            _build_policy,
            "the learned MAPLES policy (policy.path, default the shipped one)",
            cost_rank=1,
            paper_step_ms=0.6,
        ),
        ControllerEntry(
            "conditioned",
            "conditioned policy",
            "olive",
            _build_conditioned,
            "the learned policy with goal-velocity and tuning inputs"
            " (models/policy/maples_policy_conditioned.npz)",
            cost_rank=1,
            yaw_mode=False,
        ),
        ControllerEntry(
            "mpc",
            "AL-iLQR MPC",
            "tab:blue",
            _build_mpc,
            "the MAPLES optimal control problem solved by AL-iLQR every step",
            cost_rank=0,
            paper_step_ms=43.0,
        ),
        ControllerEntry(
            "guarded",
            "guarded policy",
            "darkgreen",
            _build_guarded,
            "the MAPLES policy with a run-time monitor and the MPC as fallback (guard.*)",
            cost_rank=1,
            compared_with=("mpc", "policy"),
            yaw_mode=False,  # its monitor and fallback are the position-only policy's and MPC's
        ),
        ControllerEntry(
            "teleop",
            "direct teleop",
            "tab:orange",
            _build_teleop,
            "direct teleoperation, no assistance (yaw too in yaw mode)",
            cost_rank=3,
        ),
        ControllerEntry(
            "blend",
            "linear blending",
            "tab:purple",
            _build_blend,
            "linear policy blending (Dragan & Srinivasa 2013; yaw too in yaw mode)",
            cost_rank=2,
        ),
    )
}
"""Every controller of the package, in table order (the report's columns, the evaluation's and
bench's order)."""

COST_REFERENCE = "mpc"
"""The controller whose closed-loop cost the report divides the others' by (the MPC minimises the
very cost the evaluation scores)."""

PLUGIN_COLOURS = ("tab:red", "tab:brown", "tab:pink", "tab:olive", "tab:cyan", "tab:gray")
"""Colours of plug-in controllers without a ``colour`` attribute, in the order they are named."""


def names() -> tuple[str, ...]:
    """The package's controller names, in table order."""
    return tuple(CONTROLLERS)


def runs_in_yaw_mode(name: str) -> bool:
    """Whether controller ``name`` builds in a yaw-mode scenario: a package controller as its
    entry says, a plug-in (``MODULE:CALLABLE``) always (its builder decides)."""
    entry = CONTROLLERS.get(name)
    return entry is None or entry.yaw_mode


def choices_text() -> str:
    """The accepted values of ``--controller`` / ``controller:``, for messages and help."""
    return f"{', '.join(names())}, or MODULE:CALLABLE (a plug-in)"


def help_text() -> str:
    """One line per controller, for ``--help``."""
    return "; ".join(f"{e.name}: {e.description}" for e in CONTROLLERS.values())


# ---------------------------------------------------------------------------------------------
# Names and plug-ins
# ---------------------------------------------------------------------------------------------

_PLUGIN = re.compile(r"(?P<module>.+):(?P<attribute>[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_]\w*)*)")
_DOTTED = re.compile(r"[A-Za-z_]\w*(\.[A-Za-z_]\w*)*")


def is_plugin(spec: str) -> bool:
    """Whether ``spec`` names a plug-in (``MODULE:CALLABLE``) rather than a package controller."""
    return ":" in spec and spec not in CONTROLLERS


def _split(spec: str) -> tuple[str, str]:
    match = _PLUGIN.fullmatch(spec.strip())
    if match is None:
        raise InputError(
            f"controller {spec!r} is not of the form MODULE:CALLABLE"
            " (MODULE a dotted module name or a .py file, CALLABLE a name in it)"
        )
    module, attribute = match.group("module"), match.group("attribute")
    if not _is_path(module) and not _DOTTED.fullmatch(module):
        raise InputError(
            f"controller {spec!r}: {module!r} is neither a dotted module name nor a .py file"
        )
    return module, attribute


def _is_path(module: str) -> bool:
    return module.endswith(".py") or "/" in module or os.sep in module


def check_spec(spec: str) -> str:
    """Checks the form of a controller name (without importing a plug-in); returns it.

    Raises:
        InputError: neither a package controller nor ``MODULE:CALLABLE``.
    """
    if spec in CONTROLLERS:
        return spec
    if ":" not in spec:
        raise InputError(f"unknown controller {spec!r}; use one of {choices_text()}")
    _split(spec)
    return spec


def relative_to(spec: str, folder: Path) -> str:
    """``spec`` with a relative ``.py`` file of a plug-in made absolute against ``folder`` (a
    scenario file's folder); any other spec unchanged."""
    if not is_plugin(spec):
        return spec
    module, attribute = _split(spec)
    if _is_path(module) and not Path(module).is_absolute():
        return f"{(folder / module).resolve()}:{attribute}"
    return spec


def load_callable(spec: str) -> Callable[[Scenario], System]:
    """The CALLABLE of a plug-in ``MODULE:CALLABLE``, importing MODULE (module docstring).

    Raises:
        InputError: malformed, the module cannot be imported (or raised while importing), the
            callable is not in it, or is not callable.
    """
    module_name, attribute = _split(spec)
    try:
        module = _import(module_name)
    except InputError:
        raise
    except Exception as error:  # a user's module: anything it raises while importing
        where = ""
        if isinstance(error, SyntaxError) and error.filename:
            where = f" ({error.filename}, line {error.lineno})"
        raise InputError(
            f"cannot import module {module_name!r}: {type(error).__name__}: {error}{where}",
            source=spec,
        ) from error
    target: object = module
    for part in attribute.split("."):
        if not hasattr(target, part):
            raise InputError(
                f"module {module_name!r} has no attribute {attribute!r}", source=spec
            ) from None
        target = getattr(target, part)
    if not callable(target):
        raise InputError(
            f"{attribute!r} is a {type(target).__name__}, not a callable"
            " (CALLABLE(scenario) must return the controller block)",
            source=spec,
        )
    return target


def _import(module_name: str):
    if _is_path(module_name):
        path = Path(module_name).resolve()
        if not path.is_file():
            raise InputError(f"no such file {str(path)!r}", source=module_name)
        key = f"maples_drake_plugin_{path.stem}_{hashlib.sha1(str(path).encode()).hexdigest()[:8]}"
        if key in sys.modules:
            return sys.modules[key]
        spec = importlib.util.spec_from_file_location(key, path)
        module = importlib.util.module_from_spec(spec)
        sys.modules[key] = module
        try:
            spec.loader.exec_module(module)
        except BaseException:
            del sys.modules[key]
            raise
        return module
    here = os.getcwd()
    if here not in sys.path and "" not in sys.path:
        sys.path.insert(0, here)  # as `python -m` does; kept, so the module's own imports work
    return importlib.import_module(module_name)


def entry(spec: str) -> ControllerEntry:
    """The :class:`ControllerEntry` of a package controller or of a plug-in.

    A plug-in's entry takes its label and colour from the callable's ``label`` and ``colour``
    attributes (default: the spec itself, and a colour of :data:`PLUGIN_COLOURS`), and comes
    first in the evaluation's submission order (its cost is unknown).

    Raises:
        InputError: an unknown name, or a plug-in that cannot be loaded.
    """
    found = CONTROLLERS.get(spec)
    if found is not None:
        return found
    check_spec(spec)
    target = load_callable(spec)
    label = getattr(target, "label", None)
    colour = getattr(target, "colour", None)
    if colour is None:
        digest = int(hashlib.sha1(spec.encode()).hexdigest(), 16)
        colour = PLUGIN_COLOURS[digest % len(PLUGIN_COLOURS)]
    return ControllerEntry(
        name=spec,
        label=str(label) if label else spec,
        colour=str(colour),
        build=target,
        description=(target.__doc__ or "").strip().split("\n")[0],
        cost_rank=-1,
    )


def label(spec: str) -> str:
    """How the report names a controller (its spec when it cannot be loaded)."""
    try:
        return entry(spec).label
    except InputError:
        return spec


def colour(spec: str) -> str:
    """A controller's colour in the figures (black when it cannot be loaded)."""
    try:
        return entry(spec).colour
    except InputError:
        return "k"


def cost_rank(spec: str) -> int:
    """The evaluation's submission rank of a controller (:attr:`ControllerEntry.cost_rank`)."""
    found = CONTROLLERS.get(spec)
    return found.cost_rank if found is not None else -1


def compared_with(spec: str) -> tuple[str, ...]:
    """The controllers the report compares a controller with (:attr:`ControllerEntry.
    compared_with`; none for a plug-in)."""
    found = CONTROLLERS.get(spec)
    return found.compared_with if found is not None else ()


def paper_step_ms(spec: str) -> float | None:
    """The paper's time per control step for a controller, ms, or None."""
    found = CONTROLLERS.get(spec)
    return found.paper_step_ms if found is not None else None


def slug(spec: str) -> str:
    """A controller name made safe as part of a file name (``a.b:make`` -> ``a.b-make``)."""
    if spec in CONTROLLERS:
        return spec
    if is_plugin(spec):
        module, attribute = spec.rsplit(":", 1)
        if _is_path(module):
            module = Path(module).stem
        spec = f"{module}-{attribute}"
    return re.sub(r"[^A-Za-z0-9._-]+", "_", spec)


def build_controller(scenario: Scenario, spec: str | None = None) -> System:
    """The controller block ``spec`` (default: the scenario's), configured from the scenario and
    checked against the contract (:func:`check_block`).

    Raises:
        InputError: an unknown name, a plug-in that cannot be loaded, whose callable raises or
            returns something that is not a block keeping the contract; or a package controller
            that cannot be built (the policy without a policy file).
    """
    spec = spec or scenario.controller
    found = entry(spec)
    if spec in CONTROLLERS:
        block = found.build(scenario)
    else:
        try:
            block = found.build(scenario)
        except InputError:
            raise
        except Exception as error:  # the user's callable: report it as this controller's error
            raise InputError(
                f"CALLABLE(scenario) raised {type(error).__name__}: {error}", source=spec
            ) from error
    check_block(block, scenario.mpc.horizon, origin=spec, yaw=scenario.yaw.enabled)
    return block
