"""Reading a scenario file: :func:`load_scenario` and every check the schema cannot express.

:func:`load_scenario` reads the YAML, walks it against the schema of
:mod:`maples_drake.assembly.schema` (an unknown key or a wrong type names the field), makes
relative paths relative to the file, and :func:`validate_scenario` checks what types cannot say —
goals inside the arm's reach and above the table, positive-definite weights, a horizon ≥ 1, a
known controller — raising :class:`maples_drake.base.errors.InputError` naming the file and the
field. The checks that need the arm or the goal motion take them from
:mod:`maples_drake.assembly.arguments`, the same door the diagram uses, and the ``controller:``
check asks :mod:`maples_drake.assembly.controller_registry`, so this module sits above both.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from pathlib import Path

import numpy as np
import yaml
from pydrake.common.yaml import yaml_load_typed

from maples_drake.assembly import arguments, controller_registry
from maples_drake.assembly.schema import (
    REFERENCE_MODELS,
    SYNTHETIC_TASKS,
    LiveInput,
    Operator,
    RobotConfig,
    Scenario,
)
from maples_drake.base.errors import InputError
from maples_drake.model.goals import GoalMotion, GoalPaths
from maples_drake.policy.network import FORMATS


def resolve_robot_paths(robot: RobotConfig, folder: Path) -> None:
    """Makes a relative ``model`` path and relative ``packages`` folders of a ``robot:`` section
    relative to ``folder`` (the scenario file's), in place."""
    if robot.model and "://" not in robot.model and not Path(robot.model).is_absolute():
        robot.model = str((folder / robot.model).resolve())
    robot.packages = {
        name: str(Path(d) if Path(d).is_absolute() else (folder / d).resolve())
        for name, d in robot.packages.items()
    }


def live_input_problems(live: LiveInput) -> list[tuple[str, str]]:
    """Problems of a ``live_input:`` section as ``(field, message)`` pairs; empty when usable (the
    live source's own checks, :func:`maples_drake.systems.meshcat_operator.settings_problems`)."""
    from maples_drake.systems.meshcat_operator import settings_problems

    return settings_problems(**dataclasses.asdict(live))


# ---------------------------------------------------------------------------------------------
# Loading and validation
# ---------------------------------------------------------------------------------------------


def load_scenario(path: str | Path) -> Scenario:
    """Reads and validates a scenario YAML file; raises :class:`InputError` on any problem."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as error:
        raise InputError(f"cannot read scenario: {error.strerror}", source=path) from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as error:
        raise InputError(f"malformed YAML: {error}".splitlines()[0], source=path) from None
    if data is None:
        raise InputError("empty scenario file", source=path)
    if not isinstance(data, dict):
        raise InputError("a scenario must be a mapping of fields", source=path)
    _check_schema(data, Scenario, "", path)
    try:
        scenario = yaml_load_typed(schema=Scenario, data=text)
    except (RuntimeError, ValueError, TypeError) as error:  # anything the walk above missed
        raise InputError(str(error).splitlines()[0], source=path) from None
    if scenario.operator.csv and not Path(scenario.operator.csv).is_absolute():
        scenario.operator.csv = str((path.parent / scenario.operator.csv).resolve())
    if scenario.operator.bag and not Path(scenario.operator.bag).is_absolute():
        scenario.operator.bag = str((path.parent / scenario.operator.bag).resolve())
    if scenario.goals_csv and not Path(scenario.goals_csv).is_absolute():
        scenario.goals_csv = str((path.parent / scenario.goals_csv).resolve())
    resolve_robot_paths(scenario.robot, path.parent)
    if scenario.gripper is not None:  # the same path rules as robot.model
        resolve_robot_paths(scenario.gripper, path.parent)
    if ":" in scenario.controller:  # a plug-in's .py file is relative to the scenario file
        try:
            scenario.controller = controller_registry.relative_to(scenario.controller, path.parent)
        except InputError as error:
            raise InputError(str(error), source=path, field="controller") from None
    validate_scenario(scenario, source=path)
    return scenario


def _check_schema(data: object, schema: type, prefix: str, source: Path) -> None:
    """Walks YAML data against the dataclass schema; unknown keys and wrong types name the field."""
    hints = typing.get_type_hints(schema)
    names = {f.name for f in dataclasses.fields(schema)}
    if not isinstance(data, dict):
        raise InputError("expected a mapping", source=source, field=prefix.rstrip(".") or "<root>")
    for key, value in data.items():
        name = f"{prefix}{key}"
        if key not in names:
            raise InputError(
                f"unknown key (allowed: {', '.join(sorted(names))})", source=source, field=name
            )
        _check_value(value, hints[key], name, source)


def _check_value(value: object, hint: object, name: str, source: Path) -> None:
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return
        hint = next(a for a in args if a is not type(None))
        origin, args = typing.get_origin(hint), typing.get_args(hint)
    if dataclasses.is_dataclass(hint):
        _check_schema(value, hint, f"{name}.", source)
    elif origin is dict:
        if not isinstance(value, dict):
            raise InputError(f"expected a mapping, got {value!r}", source=source, field=name)
        for key, item in value.items():
            if not isinstance(key, str):
                raise InputError(f"expected a string key, got {key!r}", source=source, field=name)
            _check_value(item, args[1], f"{name}.{key}", source)
    elif origin is list:
        if not isinstance(value, list):
            raise InputError(f"expected a list, got {value!r}", source=source, field=name)
        for i, item in enumerate(value):
            _check_value(item, args[0], f"{name}[{i}]", source)
    elif hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise InputError(f"expected a number, got {value!r}", source=source, field=name)
        if not math.isfinite(value):
            raise InputError(f"must be finite, got {value!r}", source=source, field=name)
    elif hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise InputError(f"expected an integer, got {value!r}", source=source, field=name)
    elif hint is str:
        if not isinstance(value, str):
            raise InputError(f"expected a string, got {value!r}", source=source, field=name)
    elif hint is bool:
        if not isinstance(value, bool):
            raise InputError(f"expected true or false, got {value!r}", source=source, field=name)


def validate_scenario(scenario: Scenario, *, source: str | Path | None = None) -> None:
    """Checks what the schema cannot: shapes, signs, definiteness, goals reachable and above the
    table. Raises :class:`InputError` naming the field."""

    def fail(field_name: str, message: str) -> typing.NoReturn:
        raise InputError(message, source=source, field=field_name)

    arm = _validate_robot(scenario, fail)
    _validate_recording(scenario.operator, fail)
    for i, goal in enumerate(scenario.goals):
        if scenario.goals_csv:
            if goal.position or any(goal.velocity):
                fail(
                    f"goals[{i}]",
                    "with goals_csv the paths come from the CSV: give only rpy_deg, yaw_deg and"
                    " symmetry here",
                )
        elif len(goal.position) != 3:
            fail(f"goals[{i}].position", f"expected 3 numbers, got {len(goal.position)}")
        if len(goal.velocity) != 3:
            fail(f"goals[{i}].velocity", f"expected 3 numbers, got {len(goal.velocity)}")
        if len(goal.rpy_deg) != 3:
            fail(f"goals[{i}].rpy_deg", f"expected 3 numbers, got {len(goal.rpy_deg)}")
        if goal.symmetry < 1:
            fail(f"goals[{i}].symmetry", f"must be an integer ≥ 1, got {goal.symmetry}")
    motion = arguments.goal_motion(scenario)  # a bad goals_csv raises InputError naming its line
    goals = arguments.goal_positions(scenario)
    if len(goals) == 0:
        fail("goals", "at least one goal is needed")
    for field_name, when, g in _goal_samples(scenario, motion):
        if scenario.constraints.table and g[2] < scenario.constraints.table_clearance:
            fail(field_name, f"{list(g)}{when} is below the table top (z = 0)")
        if arm.solve_ik(g) is None:
            fail(
                field_name,
                f"{[round(float(v), 6) for v in g]}{when} is out of the arm's reach: no joint"
                " positions within the joint limits put the tool there at its home orientation"
                f" (the goal is {np.linalg.norm(g):.3f} m from the base)",
            )
    w = scenario.weights
    for name in ("Q", "R", "P"):
        diagonal = getattr(w, name)
        if len(diagonal) != 3:
            fail(f"weights.{name}", f"expected the 3 diagonal entries, got {len(diagonal)}")
        if name == "R" and min(diagonal) <= 0.0:
            fail("weights.R", f"must be positive definite (all entries > 0), got {diagonal}")
        if min(diagonal) < 0.0:
            fail(f"weights.{name}", f"must be positive semi-definite (entries ≥ 0), got {diagonal}")
    if not w.alpha > 0.0:
        fail("weights.alpha", f"must be positive, got {w.alpha}")
    if scenario.mpc.horizon < 1:
        fail("mpc.horizon", f"must be at least 1, got {scenario.mpc.horizon}")
    if scenario.policy.format and scenario.policy.format not in FORMATS:
        fail(
            "policy.format",
            f"unknown policy format {scenario.policy.format!r}; use one of"
            f" {', '.join(FORMATS)} (or leave it empty)",
        )
    for name in ("dt", "violation_tolerance"):
        if not getattr(scenario.mpc, name) > 0.0:
            fail(f"mpc.{name}", f"must be positive, got {getattr(scenario.mpc, name)}")
    scaling = scenario.mpc.penalty_scaling
    if not (scaling > 1.0 and math.isfinite(scaling)):
        fail("mpc.penalty_scaling", f"must be a finite number above 1, got {scaling}")
    budget = scenario.mpc.time_budget_ms
    if budget is not None and not budget > 0.0:
        fail("mpc.time_budget_ms", f"must be positive or null (no budget), got {budget}")
    if not scenario.control_period > 0.0:
        fail("control_period", f"must be positive, got {scenario.control_period}")
    try:
        controller_registry.check_spec(scenario.controller)
    except InputError as error:
        fail("controller", str(error))
    c = scenario.constraints
    if c.u_max is not None and not c.u_max > 0.0:
        fail("constraints.u_max", f"must be positive or null, got {c.u_max}")
    for i, plane in enumerate(c.planes):
        if len(plane.normal) != 3 or np.linalg.norm(plane.normal) == 0.0:
            fail(f"constraints.planes[{i}].normal", "must be 3 numbers, not all zero")
    for i, e in enumerate(c.ellipsoids):
        if len(e.center) != 3:
            fail(f"constraints.ellipsoids[{i}].center", "expected 3 numbers")
        if len(e.radii) != 3 or min(e.radii) <= 0.0:
            fail(f"constraints.ellipsoids[{i}].radii", "expected 3 positive numbers")
    s = scenario.operator.synthetic
    if s.goal >= len(goals) or s.goal < -1:
        fail("operator.synthetic.goal", f"must be -1 or a goal index < {len(goals)}, got {s.goal}")
    if s.start and len(s.start) != 3:
        fail("operator.synthetic.start", f"expected 3 numbers or empty, got {len(s.start)}")
    if len(s.stop_distance) != 2 or not 0.0 <= s.stop_distance[0] <= s.stop_distance[1]:
        fail("operator.synthetic.stop_distance", "expected [min, max] with 0 ≤ min ≤ max")
    if len(s.curvature) != 2 or not 0.0 <= s.curvature[0] <= s.curvature[1]:
        fail("operator.synthetic.curvature", "expected [min, max] with 0 ≤ min ≤ max")
    if not s.mean_speed > 0.0:
        fail("operator.synthetic.mean_speed", f"must be positive, got {s.mean_speed}")
    if s.task not in SYNTHETIC_TASKS:
        fail(
            "operator.synthetic.task",
            f"must be one of {', '.join(SYNTHETIC_TASKS)}, got {s.task!r}",
        )
    if s.task == "pick_and_place" and scenario.gripper is None:
        fail("operator.synthetic.task", "pick_and_place needs a gripper: section")
    for k, index in enumerate(s.blocks):
        if not 0 <= index < len(goals):
            fail(
                f"operator.synthetic.blocks[{k}]",
                f"must be a goal index < {len(goals)}, got {index}",
            )
    if not s.carry_height >= 0.0:
        fail("operator.synthetic.carry_height", f"must be ≥ 0, got {s.carry_height}")
    if not s.grip_ramp >= 0.0:
        fail("operator.synthetic.grip_ramp", f"must be ≥ 0, got {s.grip_ramp}")
    if scenario.operator.noise_std < 0.0:
        fail("operator.noise_std", f"must be ≥ 0, got {scenario.operator.noise_std}")
    if scenario.estimator.reference_model not in REFERENCE_MODELS:
        fail("estimator.reference_model", f"use one of {REFERENCE_MODELS}")
    if not scenario.estimator.lost_time_constant > 0.0:
        fail("estimator.lost_time_constant", "must be positive")
    for name in ("approach_time", "max_acceleration"):
        if not getattr(scenario.safety, name) > 0.0:
            fail(f"safety.{name}", f"must be positive, got {getattr(scenario.safety, name)}")
    if not scenario.safety.approach_time > scenario.control_period:
        fail(
            "safety.approach_time",
            f"must exceed control_period ({scenario.control_period} s), got "
            f"{scenario.safety.approach_time}: a barrier could be crossed within one step",
        )
    if not 0.0 <= scenario.safety.obstacle_margin < math.inf:
        fail("safety.obstacle_margin", f"must be ≥ 0, got {scenario.safety.obstacle_margin}")
    for name in ("constraint_distance", "clear_time"):
        if not getattr(scenario.guard, name) >= 0.0:
            fail(f"guard.{name}", f"must be ≥ 0, got {getattr(scenario.guard, name)}")
    if scenario.duration < 0.0:
        fail("duration", f"must be ≥ 0, got {scenario.duration}")
    if not scenario.success_radius > 0.0:
        fail("success_radius", f"must be positive, got {scenario.success_radius}")
    _validate_yaw(scenario, fail)
    _validate_pick_and_place(scenario, fail)
    for name, message in scenario.pose_stream.validate():
        fail(f"pose_stream.{name}", message)
    for name, message in live_input_problems(scenario.live_input):
        fail(f"live_input.{name}", message)


def _validate_yaw(scenario: Scenario, fail: typing.Callable[[str, str], typing.NoReturn]) -> None:
    """The ``yaw:`` section (checked whether or not yaw mode is on, so a file is valid or not
    regardless of the switch)."""
    y = scenario.yaw
    for name in ("q", "p"):
        if not getattr(y, name) >= 0.0:
            fail(f"yaw.{name}", f"must be ≥ 0, got {getattr(y, name)}")
    for name in ("r", "omega_max", "max_angular_acceleration", "measurement_std_deg"):
        if not getattr(y, name) > 0.0:
            fail(f"yaw.{name}", f"must be positive, got {getattr(y, name)}")
    if not y.jerk_psd >= 0.0:
        fail("yaw.jerk_psd", f"must be ≥ 0, got {y.jerk_psd}")
    if not 0.0 < y.align_tolerance_deg < 180.0:
        fail("yaw.align_tolerance_deg", f"must be in (0, 180), got {y.align_tolerance_deg}")
    if not 0.0 <= y.teleop_gain * scenario.control_period < 2.0:
        fail(
            "yaw.teleop_gain",
            f"must be ≥ 0 with teleop_gain × control_period < 2 (a stable discrete feedback),"
            f" got {y.teleop_gain}",
        )


def _goal_samples(scenario: Scenario, motion: GoalMotion):
    """(field, " at t = …", position) of every goal position the reach and table checks look
    at: each sample of a goal-path CSV; each goal at time 0 and, for moving goals and a
    ``duration`` > 0, at the end of the episode."""
    if isinstance(motion, GoalPaths):
        for j, (times, positions) in enumerate(zip(motion.times, motion.positions, strict=True)):
            for t, p in zip(times.tolist(), positions, strict=True):
                yield "goals_csv", f" (goal {j} at t = {t:g} s)", p
        return
    for i, g in enumerate(motion.positions):
        yield f"goals[{i}].position", "", g
    if arguments.goals_move(scenario) and scenario.duration > 0.0:
        end, _, _ = motion.at(scenario.duration)
        for i, g in enumerate(end):
            yield f"goals[{i}].velocity", f" (at t = {scenario.duration:g} s)", g


def _validate_recording(
    operator: Operator, fail: typing.Callable[[str, str], typing.NoReturn]
) -> None:
    """``operator.bag``'s companions: a topic, one recording only, a frame transform."""
    if operator.bag and operator.csv:
        fail("operator.bag", "give operator.csv or operator.bag, not both")
    if operator.bag and not operator.topic:
        fail("operator.topic", "operator.bag needs the topic of the operator pose")
    frame = operator.frame
    for name, value in (("translation", frame.translation), ("rpy_deg", frame.rpy_deg)):
        if len(value) != 3 or not all(math.isfinite(v) for v in value):
            fail(f"operator.frame.{name}", f"expected 3 finite numbers, got {value}")
    q = frame.quaternion_xyzw
    if q:
        if len(q) != 4 or not all(math.isfinite(v) for v in q) or math.hypot(*q) < 1e-9:
            fail("operator.frame.quaternion_xyzw", f"expected a non-zero (x, y, z, w), got {q}")
        if any(frame.rpy_deg):
            fail("operator.frame", "give rpy_deg or quaternion_xyzw, not both")


def _validate_robot(scenario: Scenario, fail: typing.Callable[[str, str], typing.NoReturn]):
    """The ``robot:`` section: the model loads as a usable arm, one gain per joint, positive
    times and gains. Returns the :class:`~maples_drake.model.robot.Arm`."""
    r = scenario.robot
    try:
        arm = arguments.arm(r)
    except InputError as error:
        fail(error.field or "robot", str(error).split(": ", 1)[1] if error.field else str(error))
    try:
        arguments.gripper(scenario.gripper)
    except InputError as error:
        fail(error.field or "gripper", str(error).split(": ", 1)[1] if error.field else str(error))
    n, names = arm.num_joints, ", ".join(arm.joint_names)
    for name in ("stiffness", "damping"):
        gains = getattr(r, name)
        if gains and len(gains) != n:
            fail(
                f"robot.{name}",
                f"needs {n} gains, one per joint ({names}), or none; got {len(gains)}",
            )
        if gains and min(gains) <= 0.0:
            fail(f"robot.{name}", f"gains must be positive, got {gains}")
    for name in ("plant_time_step", "servo_frequency", "max_tracking_error"):
        if not getattr(r, name) > 0.0:
            fail(f"robot.{name}", f"must be positive, got {getattr(r, name)}")
    if not r.joint_centering_gain >= 0.0:
        fail("robot.joint_centering_gain", f"must be ≥ 0, got {r.joint_centering_gain}")
    if not 0.0 <= r.orientation_gain * scenario.control_period < 1.0:
        fail(
            "robot.orientation_gain",
            f"must be ≥ 0 with orientation_gain × control_period < 1, got {r.orientation_gain}",
        )
    return arm


def _validate_pick_and_place(
    scenario: Scenario, fail: typing.Callable[[str, str], typing.NoReturn]
) -> None:
    """``place_goals`` (three numbers each, above the table, within the tool's reach) and the
    ``pick_and_place:`` section."""
    tool_arm = None
    for i, goal in enumerate(scenario.place_goals):
        name = f"place_goals[{i}]"
        if len(goal) != 3:
            fail(name, f"expected 3 numbers (x, y, z in m), got {len(goal)}")
        if goal[2] <= 0.0:
            fail(name, f"{list(goal)} is inside the table (z must be above the table top, z = 0)")
        tool_arm = tool_arm or arguments.tool_arm(scenario)
        if tool_arm.solve_ik(np.asarray(goal, dtype=float)) is None:
            fail(
                name,
                f"{list(goal)} is out of the arm's reach: no joint positions within the joint"
                " limits put the tool there at its home orientation",
            )
    p = scenario.pick_and_place
    for name in ("width_margin", "settle_time", "perception_noise_std"):
        if not getattr(p, name) >= 0.0:
            fail(f"pick_and_place.{name}", f"must be ≥ 0, got {getattr(p, name)}")
    if not p.grasp_radius > 0.0:
        fail("pick_and_place.grasp_radius", f"must be positive, got {p.grasp_radius}")
    if p.perception_latency_steps < 0:
        fail("pick_and_place.perception_latency_steps", "must be ≥ 0")
