"""The scenario: every number a user may tune, with its unit, loaded from YAML (docs/architecture.md, 'The diagram').

A scenario is a typed dataclass tree read with pydrake's ``yaml_load_typed`` (unknown keys are
rejected). :func:`load_scenario` adds the checks that the schema cannot express — goal inside the
arm's reach and above the table, positive-definite weights, a horizon ≥ 1 — and raises
:class:`maples_drake.base.errors.InputError` naming the file and the field.

Goals default to the four blocks of the shipped pick scene; the table plane is the scene's table
top. Matrices that are diagonal in practice (Q, R, P) are given as their diagonals.

Every settings section is a plain dataclass here, the robot (:class:`RobotConfig`) and the live
operator (:class:`LiveInput`) included: the systems take their numbers as plain arguments and the
diagram builder (:mod:`maples_drake.assembly.diagram`) hands them over, so no system imports the scenario.
What a scenario derives for the solver and the policy block is made here once:
:meth:`Scenario.mpc_constraints`, :meth:`Scenario.solver_options`, :meth:`Policy.load` (the policy
file read and checked, its errors naming ``policy.path``).
"""

import dataclasses
import math
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml
from pydrake.common.yaml import yaml_load_typed
from pydrake.math import RollPitchYaw

from maples_drake.assembly import controller_registry
from maples_drake.base.errors import InputError
from maples_drake.model.goals import ConstantVelocityGoals, GoalMotion, GoalPaths, read_goals_csv
from maples_drake.model.pose_stream import PoseStream
from maples_drake.model.robot import Arm, load_arm, models_directory, pick_goals, table_plane
from maples_drake.policy.network import PolicyWeights, load_policy
from maples_drake.solver import al_ilqr
from maples_drake.solver.ocp import Constraints
from maples_drake.solver.ocp_yaw import YawWeights

REFERENCE_MODELS = ("constant_acceleration", "constant_velocity", "constant_position")


@dataclass
class Goal:
    """One goal of the goal set."""

    position: list[float] = field(default_factory=list)
    """(3) goal position g in W at time 0 (m); left out when ``goals_csv`` gives the paths."""

    velocity: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    """(3) constant velocity of the goal in W (m/s): ``g(t) = position + t · velocity``, e.g. a
    block on a conveyor; zeros = a static goal."""

    rpy_deg: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    """Roll, pitch, yaw (degrees) of the goal frame in W; the goal-tracking weight P acts in it."""

    yaw_deg: float = 0.0
    """Grasp yaw ψ_g (degrees): the tool yaw (about W z, from the arm's home tool orientation;
    :mod:`maples_drake.base.yaw`) at which the gripper is lined up with the block. Used in yaw mode
    (``yaw.enabled``); independent of ``rpy_deg``, which only orients P's frame."""

    symmetry: int = 1
    """n-fold symmetry of the grasp (≥ 1): the grasp yaws are ψ_g + k·360°/n (a cube: 4)."""

    def rotation(self) -> np.ndarray:
        """``R_j = ᵍR_b`` (3, 3): base → goal frame, the transpose of the goal frame's R_WG."""
        R_WG = RollPitchYaw(np.radians(self.rpy_deg)).ToRotationMatrix().matrix()
        return R_WG.T


@dataclass
class Weights:
    """Cost weights of eq. 1 and the goal weight of eq. 2."""

    Q: list[float] = field(default_factory=lambda: [100.0, 100.0, 100.0])
    """Diagonal of Q, operator-tracking weight (1/m² in cost units)."""
    R: list[float] = field(default_factory=lambda: [1.0, 1.0, 1.0])
    """Diagonal of R, operator-velocity weight (s²/m²)."""
    P: list[float] = field(default_factory=lambda: [200.0, 200.0, 200.0])
    """Diagonal of P in the goal frame, goal-tracking weight (1/m²)."""
    alpha: float = 60.0
    """Goal-weight slope α (1/m)."""
    beta: float = 6.0
    """Goal-weight offset β; the switch is centred at β/α from a goal (m)."""


@dataclass
class Mpc:
    """The receding-horizon problem and its solver."""

    horizon: int = 20
    """Number of steps N."""
    dt: float = 0.02
    """Step δt of the point-mass model and of the reference (s)."""
    violation_tolerance: float = 1e-6
    """AL-iLQR stops when every constraint violation is below this."""
    max_outer_iterations: int = 30
    """AL-iLQR dual/penalty updates at most."""
    time_budget_ms: float | None = None
    """Wall-clock time per solve (ms) after which AL-iLQR returns its best iterate, made
    feasible for the planes and the speed box (status ``deadline``, counted in
    ``solver_status[6]``); null = no budget. A run with a budget is not bit-reproducible (what
    the solver reaches in time depends on the machine), so it is off by default."""


@dataclass
class Plane:
    """A half-space constraint ``nᵀx ≥ d``."""

    normal: list[float] = field(default_factory=lambda: [0.0, 0.0, 1.0])
    """(3) normal n pointing into the free side (normalised on load)."""
    offset: float = 0.0
    """d (m)."""


@dataclass
class Ellipsoid:
    """An ellipsoidal obstacle ``‖diag(1/r)(x − o)‖ ≥ 1``."""

    center: list[float] = field(default_factory=list)
    """(3) centre o in W (m)."""
    radii: list[float] = field(default_factory=list)
    """(3) semi-axes r (m)."""


@dataclass
class ConstraintSet:
    """Constraints of the MPC (docs/solver.md, 'The problem')."""

    table: bool = True
    """Keep the tool above the table top (plus ``table_clearance``)."""
    table_clearance: float = 0.0
    """Height above the table top that the tool0 frame must keep (m)."""
    planes: list[Plane] = field(default_factory=list)
    """Further half-spaces."""
    ellipsoids: list[Ellipsoid] = field(default_factory=list)
    """Obstacles."""
    u_max: float | None = 0.5
    """Per-axis tool speed limit (m/s), or null for none."""


@dataclass
class Safety:
    """The final safety stage (:mod:`maples_drake.systems.safety`), after every controller."""

    approach_time: float = 0.1
    """Time constant τ of the tool's exponential approach to a plane or obstacle (s); larger than
    ``control_period``."""
    max_acceleration: float = 5.0
    """Largest change of each axis of the commanded tool velocity per second (m/s²); given way
    for a step where it conflicts with the speed limit and the constraints (and counted)."""
    obstacle_margin: float = 0.0
    """Added to every obstacle semi-axis in the safety stage's barrier, for the arm's lag behind
    its command (m); the MPC and the violation check use the true ellipsoids."""


@dataclass
class SyntheticOperator:
    """A seeded human-like reach (see :func:`maples_drake.model.operators.synthetic_reach`)."""

    goal: int = -1
    """Index of the intended goal; -1 draws it from ``seed``."""
    start: list[float] = field(default_factory=list)
    """(3) start of the reach in W (m); empty = the robot's home tool position."""
    mean_speed: float = 0.25
    """Mean hand speed of the reach (m/s)."""
    stop_distance: list[float] = field(default_factory=lambda: [0.01, 0.04])
    """[min, max] distance (m) short of the goal where the hand stops, as people in VR do."""
    curvature: list[float] = field(default_factory=lambda: [0.0, 0.25])
    """[min, max] lateral bump of the path as a fraction of its length."""
    pauses: int = 0
    """Number of pauses during the reach."""
    lead_time: float = 0.3
    """Rest before moving (s)."""
    hold_time: float = 1.5
    """Rest at the end (s)."""
    tremor_std: float = 0.001
    """Standard deviation of the coloured tremor noise (m)."""


@dataclass
class Operator:
    """Where the operator's positions come from."""

    csv: str = ""
    """Operator CSV (``t,x,y,z``); relative paths are relative to the scenario file. Empty = use
    ``synthetic``."""
    synthetic: SyntheticOperator = field(default_factory=SyntheticOperator)
    """The synthetic operator, used when ``csv`` is empty."""
    noise_std: float = 0.0
    """Additive white measurement noise per axis (m)."""


@dataclass
class Estimator:
    """The constant-acceleration Kalman filter of the operator reference (docs/solver.md, 'The operator reference')."""

    jerk_psd: float = 10.0
    """Process noise: spectral density of the operator's jerk (m²/s⁵)."""
    measurement_std: float = 0.001
    """Measurement noise per axis (m)."""
    reference_model: str = "constant_acceleration"
    """How the horizon is propagated: constant_acceleration (spec), constant_velocity or
    constant_position."""
    lost_time_constant: float = 0.05
    """While the operator's measurement is lost (NaN), the estimated velocity decays to zero with
    this time constant (s): the reference stops where the operator was last seen."""


@dataclass
class Teleop:
    """Direct teleoperation: ``u = u_d + k (x_d − x)``, no assistance."""

    gain: float = 10.0
    """Position feedback gain k (1/s)."""


@dataclass
class Blend:
    """Linear policy blending (Dragan & Srinivasa 2013): ``u = (1 − c) u_teleop + c u_goal``."""

    goal_gain: float = 4.0
    """Gain of the goal-directed command ``u_goal = k (g* − x)`` (1/s)."""
    confidence_distance: float = 0.15
    """Distance (m) of the operator to the nearest goal below which the confidence rises from 0."""
    max_confidence: float = 0.9
    """Confidence when the operator is at the goal (0..1)."""


SHIPPED_POLICY = Path("policy") / "maples_policy.npz"
"""The shipped policy, relative to :func:`maples_drake.model.robot.models_directory`."""
SHIPPED_YAW_POLICY = Path("policy") / "maples_policy_yaw.npz"
"""The shipped yaw policy (yaw mode), likewise."""


def shipped_policy_path(yaw: bool = False) -> Path:
    """``models/policy/maples_policy.npz`` (found by :func:`maples_drake.model.robot.models_directory`);
    with ``yaw``, the yaw policy ``models/policy/maples_policy_yaw.npz``."""
    return models_directory() / (SHIPPED_YAW_POLICY if yaw else SHIPPED_POLICY)


@dataclass
class Yaw:
    """Orientation-aware assistance: position plus yaw ψ about W z (:mod:`maples_drake.base.yaw` fixes
    the conventions). Off by default: the position-only diagram, unchanged."""

    enabled: bool = False
    """Yaw mode: the estimator, goal weight, controllers that support it, safety and velocity
    stages and the logs carry the yaw too (docs/orientation.md)."""
    q: float = 1.0
    """Operator yaw-tracking weight on ψ − ψ_d (1/rad²); Q's counterpart."""
    p: float = 2.0
    """Grasp-yaw weight on ψ ⊖ ψ_g, the difference to the nearest grasp yaw (1/rad²); P's."""
    r: float = 0.01
    """Yaw-rate weight on ω − ω_d (s²/rad²); R's."""
    omega_max: float = 2.0
    """Yaw-rate box |ω| ≤ omega_max (rad/s): the MPC's constraint and the safety stage's clip."""
    max_angular_acceleration: float = 20.0
    """Safety stage: largest change of the commanded yaw rate per second (rad/s²)."""
    align_tolerance_deg: float = 5.0
    """A tool within this yaw (degrees) of a grasp yaw is aligned: grasp success (with
    ``success_radius``) and the Meshcat "aligned" colour."""
    teleop_gain: float = 10.0
    """Yaw feedback gain k of direct teleop, ω = ω_d + k wrap(ψ_d − ψ) (1/s); also blending's
    teleop part."""
    jerk_psd: float = 3000.0
    """Estimator: spectral density of the operator's yaw jerk (rad²/s⁵). With the default
    ``measurement_std_deg`` the yaw filter has about the position filter's bandwidth (about
    the same q/σ²)."""
    measurement_std_deg: float = 1.0
    """Estimator: noise of the operator's measured yaw (degrees)."""


@dataclass
class Policy:
    """The learned MAPLES policy."""

    path: str = ""
    """Policy ``.npz``; empty = the shipped policy in ``models/`` (in yaw mode the shipped yaw
    policy, ``models/policy/maples_policy_yaw.npz``). In yaw mode a position-only policy file
    runs too (the tool then keeps its yaw); a yaw policy needs yaw mode."""

    def file(self, yaw: bool = False) -> Path:
        """``path``, or the shipped policy (:func:`shipped_policy_path`; the yaw policy with
        ``yaw``)."""
        return Path(self.path) if self.path else shipped_policy_path(yaw)

    def load(self, yaw: bool = False) -> PolicyWeights:
        """The weights of :meth:`file` (:func:`maples_drake.policy.network.load_policy`).

        Args:
            yaw: the scenario is in yaw mode (``yaw.enabled``).

        Raises:
            InputError: the file is missing (naming ``policy.path`` when it was given) or invalid
                (naming the file and array), or a yaw policy is given for a position-only
                scenario.
        """
        path = self.file(yaw)
        field_name = "policy.path" if self.path else None
        if not path.is_file():
            raise InputError(
                "policy file not found; train one with `maples-drake train` (see docs/learning.md)",
                source=path,
                field=field_name,
            )
        weights = load_policy(path)
        if weights.yaw and not yaw:
            raise InputError(
                "a yaw policy (12 inputs, 4 outputs) needs yaw mode (yaw.enabled: true); this"
                " scenario is position-only",
                source=path,
                field=field_name,
            )
        return weights


@dataclass
class RobotConfig:
    """The simulated arm and its joint servos (the scenario's ``robot:`` section). Every field has
    its unit in its docstring; see docs/robots.md."""

    model: str = ""
    """The arm's model: a URDF, SDF or MJCF file (absolute, or relative to the scenario file) or a
    ``package://NAME/...`` URL. Empty = the shipped UR5
    (``package://maples_drake_models/ur5/ur5.urdf``). The arm must be one fixed-base chain of
    ≥ 6 revolute or prismatic joints; joints without an actuator in the file get one."""

    packages: dict[str, str] = field(default_factory=dict)
    """``package://`` folders: package name → folder (absolute, or relative to the scenario file),
    for ``model`` and the files it refers to. ``maples_drake_models`` (the shipped models) is
    always known; nothing is downloaded."""

    base_frame: str = ""
    """The model's frame welded to the world origin: W is the robot base frame, the table top its
    z = 0 plane. Empty = the model's root link."""

    tool_frame: str = ""
    """The tool frame T whose origin the controllers move (the goals are for it). Empty = the
    model's only end link (``tool0`` for the UR5)."""

    home_positions: list[float] = field(default_factory=list)
    """Home joint positions (rad), one per joint in the model's joint order (base to tool): where
    the arm starts. The tool's home position (forward kinematics) is where the synthetic operator
    starts, and its home orientation the one the velocity stage holds. Empty = the UR5's documented
    home (tool0 pointing down 0.30 m above (0.45, 0)); required for any other model."""

    plant_time_step: float = 0.02
    """Time step of the discrete MultibodyPlant (s). 0.02 s (one SAP step per 50 Hz control step)
    runs plant + velocity stage about twice as fast as 0.01 s, which tracks ~1 mm closer at
    0.1 m/s. Both are stable (implicit PD); 0.005 s and below are slow."""

    stiffness: list[float] = field(default_factory=list)
    """PD proportional gains of the joint actuators (N m/rad), one per joint. Empty = ``M_ii ω²``
    with ``M_ii`` the diagonal of the mass matrix at the home pose (reflected rotor inertia
    included) and ω = ``servo_frequency``; for the shipped UR5 its tuned
    [4000, 4000, 2000, 300, 250, 250] (:data:`maples_drake.model.robot.UR5_STIFFNESS`)."""

    damping: list[float] = field(default_factory=list)
    """PD derivative gains of the joint actuators (N m s/rad), one per joint. Empty = ``2 M_ii ω``,
    critical damping; for the shipped UR5 [160, 160, 80, 12, 10, 10]."""

    servo_frequency: float = 50.0
    """ω, the natural frequency of each joint servo that the default gains give (rad/s)."""

    gravity_compensation: bool = True
    """Whether the servos add the arm's gravity torques (computed from the measured state)."""

    include_scene: bool = True
    """Whether to add the pick scene (table, blocks, drop box) to the plant, as visual geometry
    fixed to the world (see :func:`add_scene_visuals`)."""

    orientation_gain: float = 5.0
    """Velocity stage: gain of the feedback that holds the tool at its home orientation (1/s)."""

    joint_centering_gain: float = 1.0
    """Velocity stage, arms with more than 6 joints: gain K (1/s) of the nullspace motion towards
    the start pose (the home pose, unless the episode starts elsewhere); Drake's
    ``joint_centering_gain``. It has no effect on a 6-joint arm (no nullspace)."""

    max_tracking_error: float = 0.2
    """Velocity stage: joint tracking error (rad) past which q_d restarts from the measurement."""

    def arm(self) -> Arm:
        """The loaded and checked arm (cached per model settings).

        Raises:
            InputError: naming the ``robot.*`` field (see :func:`maples_drake.model.robot.load_arm`).
        """
        return load_arm(
            self.model,
            packages=self.packages,
            base_frame=self.base_frame,
            tool_frame=self.tool_frame,
            home_positions=self.home_positions,
        )

    def home_tool_position(self) -> np.ndarray:
        """(3,) the tool position at the home pose in W (m)."""
        return self.arm().p_WT_home.copy()

    def gains(self) -> tuple[np.ndarray, np.ndarray]:
        """(stiffness (n,) N m/rad, damping (n,) N m s/rad): the given ones or the defaults."""
        default_kp, default_kd = self.arm().default_gains(self.servo_frequency)
        kp = np.array(self.stiffness, dtype=float) if self.stiffness else default_kp
        kd = np.array(self.damping, dtype=float) if self.damping else default_kd
        return kp, kd

    def resolve_paths(self, folder: Path) -> None:
        """Makes a relative ``model`` path and relative ``packages`` folders relative to ``folder``
        (the scenario file's), in place."""
        if self.model and "://" not in self.model and not Path(self.model).is_absolute():
            self.model = str((folder / self.model).resolve())
        self.packages = {
            name: str(Path(d) if Path(d).is_absolute() else (folder / d).resolve())
            for name, d in self.packages.items()
        }


@dataclass
class LiveInput:
    """The live operator of ``maples-drake teleop`` (scenario section ``live_input``)."""

    speed: float = 0.25
    """Top cursor speed (m/s); a full gamepad stick deflection moves the target at this speed."""
    key_step: float = 0.01
    """How far one key press (or one key auto-repeat) moves the target (m)."""
    gamepad_deadzone: float = 0.1
    """Stick deflections below this fraction are ignored."""
    workspace_min: list[float] = field(default_factory=lambda: [0.1, -0.6, 0.0])
    """(3) lower corner of the box the cursor is kept in (m, W); also the slider minima."""
    workspace_max: list[float] = field(default_factory=lambda: [0.8, 0.6, 0.6])
    """(3) upper corner of that box (m, W); also the slider maxima."""
    slider_step: float = 0.005
    """Resolution of the position sliders (m)."""
    yaw_speed: float = 1.5
    """Yaw mode: top cursor yaw rate (rad/s); a full deflection of the right stick's horizontal
    axis turns the target yaw at this rate."""
    key_yaw_step_deg: float = 5.0
    """Yaw mode: how far one press of Z or C (or one auto-repeat) turns the target (degrees)."""

    def validate(self) -> list[tuple[str, str]]:
        """Problems as ``(field, message)`` pairs; empty when the configuration is usable (the
        live source's own checks, :func:`maples_drake.systems.meshcat_operator.settings_problems`)."""
        from maples_drake.systems.meshcat_operator import settings_problems

        return settings_problems(**dataclasses.asdict(self))


@dataclass
class Guard:
    """The guarded policy (controller ``guarded``, :mod:`maples_drake.systems.controllers.guarded_policy`):
    when the AL-iLQR MPC takes over from the MAPLES policy. The out-of-distribution threshold is
    the policy card's (``input_monitor``)."""

    constraint_distance: float = 0.10
    """The MPC drives while the tool or the operator reference is within this distance (m) of a
    constraint the policy was not trained with: an ellipsoid obstacle, a plane other than the
    table. 0.1 m is 0.2 s at the 0.5 m/s speed limit."""
    clear_time: float = 0.25
    """The policy drives again only once the monitor has been clear for this long (s)."""


@dataclass
class Scenario:
    """Everything one simulated episode needs. Units are SI (m, s, rad unless named _deg)."""

    name: str = "scenario"
    """A label for logs and figures."""
    goals: list[Goal] = field(default_factory=list)
    """The goal set; empty = the four blocks of the pick scene (or the goals of ``goals_csv``)."""
    goals_csv: str = ""
    """Goal-path CSV (``t,goal,x,y,z``: s, goal index, m; linear interpolation, see
    :mod:`maples_drake.model.goals`); relative paths are relative to the scenario file. When given, it
    is the goal set: ``goals`` is then empty or lists one entry per goal index with only its
    ``rpy_deg`` (and in yaw mode ``yaw_deg``, ``symmetry``). Empty = the goals of ``goals``."""
    weights: Weights = field(default_factory=Weights)
    mpc: Mpc = field(default_factory=Mpc)
    constraints: ConstraintSet = field(default_factory=ConstraintSet)
    safety: Safety = field(default_factory=Safety)
    control_period: float = 0.02
    """Period of the estimator, the controller and the velocity stage (s)."""
    controller: str = "mpc"
    """A controller of :mod:`maples_drake.assembly.controller_registry` (policy, mpc, teleop, blend) or a
    plug-in ``MODULE:CALLABLE`` (a ``.py`` file relative to the scenario file)."""
    operator: Operator = field(default_factory=Operator)
    estimator: Estimator = field(default_factory=Estimator)
    teleop: Teleop = field(default_factory=Teleop)
    blend: Blend = field(default_factory=Blend)
    policy: Policy = field(default_factory=Policy)
    yaw: Yaw = field(default_factory=Yaw)
    """Yaw mode (off by default)."""
    guard: Guard = field(default_factory=Guard)
    robot: RobotConfig = field(default_factory=RobotConfig)
    pose_stream: PoseStream = field(default_factory=PoseStream)
    """The UDP operator pose stream of ``teleop --input udp`` (see maples_drake.model.pose_stream)."""
    live_input: LiveInput = field(default_factory=LiveInput)
    """The browser-driven operator of ``teleop`` (keyboard, gamepad, sliders)."""
    duration: float = 0.0
    """Simulated time (s); 0 = until the operator trajectory ends."""
    seed: int = 0
    """Seed of the synthetic operator and of the measurement noise."""
    success_radius: float = 0.01
    """Radius (m) within which a goal counts as reached (docs/evaluation.md, 'Metrics')."""

    # -- derived quantities ----------------------------------------------------------------

    def goal_positions(self) -> np.ndarray:
        """(G, 3) goal positions (m) at time 0 (a ``goals_csv`` goal: its first sample)."""
        if self.goals_csv:
            return self.goal_motion().first_positions()
        if not self.goals:
            return pick_goals(self.robot.arm().scene_offset)
        return np.array([g.position for g in self.goals], dtype=float)

    def goal_rotations(self) -> np.ndarray:
        """(G, 3, 3) ``ᵍR_b`` per goal."""
        if not self.goals:
            return np.broadcast_to(np.eye(3), (len(self.goal_positions()), 3, 3)).copy()
        return np.array([g.rotation() for g in self.goals])

    def goal_yaws(self) -> np.ndarray:
        """(G,) grasp yaw ψ_g per goal (rad); 0 for the default goals."""
        if not self.goals:
            return np.zeros(len(self.goal_positions()))
        return np.radians([float(g.yaw_deg) for g in self.goals])

    def goal_symmetries(self) -> np.ndarray:
        """(G,) n-fold grasp symmetry per goal (int); 1 for the default goals."""
        if not self.goals:
            return np.ones(len(self.goal_positions()), dtype=int)
        return np.array([int(g.symmetry) for g in self.goals], dtype=int)

    def goal_motion(self) -> GoalMotion:
        """How the goals move: the paths of ``goals_csv``, else the goals' constant velocities
        (static goals when every velocity is zero). See :mod:`maples_drake.model.goals`."""
        if self.goals_csv:
            return read_goals_csv(self.goals_csv, num_goals=len(self.goals) or None)
        positions = self.goal_positions()
        if not self.goals:
            return ConstantVelocityGoals.static(positions)
        return ConstantVelocityGoals(positions, np.array([g.velocity for g in self.goals], float))

    def goals_move(self) -> bool:
        """Whether the goal set changes over time (moving goals or a goal-path CSV)."""
        return bool(self.goals_csv) or any(any(g.velocity) for g in self.goals)

    def Q(self) -> np.ndarray:
        return np.diag(self.weights.Q)

    def R(self) -> np.ndarray:
        return np.diag(self.weights.R)

    def P(self) -> np.ndarray:
        return np.diag(self.weights.P)

    def solver_options(self) -> al_ilqr.SolverOptions:
        """The MPC's AL-iLQR settings (``mpc.violation_tolerance``, ``mpc.max_outer_iterations``,
        ``mpc.time_budget_ms``; the solver's defaults otherwise): the one place a scenario's
        solver options are made."""
        return al_ilqr.SolverOptions(
            violation_tolerance=self.mpc.violation_tolerance,
            max_outer_iterations=self.mpc.max_outer_iterations,
            time_budget_ms=self.mpc.time_budget_ms,
        )

    def yaw_weights(self) -> YawWeights:
        """The yaw half of the MPC problem (``yaw.q``, ``yaw.p``, ``yaw.r`` and the yaw-rate box
        ``yaw.omega_max``) in the solver's form (:mod:`maples_drake.solver.ocp_yaw`)."""
        y = self.yaw
        return YawWeights(q=y.q, p=y.p, r=y.r, omega_max=y.omega_max)

    def mpc_constraints(self) -> Constraints:
        """The MPC's constraints in the solver's form."""
        normals, offsets = [], []
        if self.constraints.table:
            n, d = table_plane()
            normals.append(n)
            offsets.append(d + self.constraints.table_clearance)
        for plane in self.constraints.planes:
            n = np.asarray(plane.normal, dtype=float)
            norm = np.linalg.norm(n)
            normals.append(n / norm)
            offsets.append(plane.offset / norm)
        ellipsoids = self.constraints.ellipsoids
        return Constraints(
            plane_normals=np.array(normals, dtype=float).reshape(-1, 3),
            plane_offsets=np.array(offsets, dtype=float),
            ellipsoid_centers=np.array([e.center for e in ellipsoids], dtype=float).reshape(-1, 3),
            ellipsoid_radii=np.array([e.radii for e in ellipsoids], dtype=float).reshape(-1, 3),
            u_max=self.constraints.u_max,
        )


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
    if scenario.goals_csv and not Path(scenario.goals_csv).is_absolute():
        scenario.goals_csv = str((path.parent / scenario.goals_csv).resolve())
    scenario.robot.resolve_paths(path.parent)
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
    motion = scenario.goal_motion()  # a bad goals_csv raises InputError naming its line
    goals = scenario.goal_positions()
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
    for name in ("dt", "violation_tolerance"):
        if not getattr(scenario.mpc, name) > 0.0:
            fail(f"mpc.{name}", f"must be positive, got {getattr(scenario.mpc, name)}")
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
    for section in ("pose_stream", "live_input"):
        for name, message in getattr(scenario, section).validate():
            fail(f"{section}.{name}", message)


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
    if scenario.goals_move() and scenario.duration > 0.0:
        end, _, _ = motion.at(scenario.duration)
        for i, g in enumerate(end):
            yield f"goals[{i}].velocity", f" (at t = {scenario.duration:g} s)", g


def _validate_robot(scenario: Scenario, fail: typing.Callable[[str, str], typing.NoReturn]):
    """The ``robot:`` section: the model loads as a usable arm, one gain per joint, positive
    times and gains. Returns the :class:`~maples_drake.model.robot.Arm`."""
    r = scenario.robot
    try:
        arm = r.arm()
    except InputError as error:
        fail(error.field or "robot", str(error).split(": ", 1)[1] if error.field else str(error))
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
