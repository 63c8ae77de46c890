"""The scenario's schema: every number a user may tune, with its unit, as plain dataclasses.

A scenario file is YAML read into :class:`Scenario` with pydrake's ``yaml_load_typed``
(:func:`maples_drake.assembly.scenario.load_scenario` reads and checks it; unknown keys are
rejected). Nothing here loads a file or builds a solver object: the sections are plain data.
What a scenario becomes on its way into the diagram — the arm, the goal motion, the cost
matrices, the constraints, the solver's options, the policy weights — is made in
:mod:`maples_drake.assembly.arguments`, the one door.

Goals default to the four blocks of the shipped pick scene; the table plane is the scene's table
top. Matrices that are diagonal in practice (Q, R, P) are given as their diagonals.
"""

from dataclasses import dataclass, field

import numpy as np
from pydrake.math import RollPitchYaw

from maples_drake.model.pose_stream import PoseStream

# No `from __future__ import annotations` here: pydrake's yaml_load_typed reads the fields' real types.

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
    penalty_scaling: float = 10.0
    """φ of AL-iLQR's penalty update ``μ ← φ μ`` after each outer iteration that has not
    converged (> 1). 10 is the method's; 2 grows the penalty in smaller steps, which flattens the
    step-time tail next to a curved obstacle at 500 Hz (docs/deployment.md, 'Step times')."""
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
    task: str = "reach"
    """``reach``: a reach for ``goal``. ``pick_and_place`` (with a ``gripper:``): the hand picks
    the goal block, carries it to a place goal and opens
    (:func:`maples_drake.model.operators.synthetic_pick_and_place`), with the grip channel."""
    blocks: list[int] = field(default_factory=list)
    """``pick_and_place``: the goals picked, in this order, block k put at ``place_goals[k mod
    P]``; empty = ``goal`` alone."""
    grip_ramp: float = 0.0
    """``pick_and_place``: how long the grip takes to close or open (s); 0 = a step."""
    carry_height: float = 0.0
    """``pick_and_place``: the height (W z, m) the hand carries a block at; above a place goal
    the hand goes over it at this height, then lowers the block to it. 0 = carried at the place
    goal's height (or 10 cm above the grasp, if higher)."""


#: The synthetic operator's tasks (``operator.synthetic.task``).
SYNTHETIC_TASKS = ("reach", "pick_and_place")


@dataclass
class RecordingFrame:
    """Where a recording's frame F (a bag's ``frame_id``) sits in W: the fixed transform ``X_WF``,
    ``p_W = R_WF p_F + t_WF`` (see :mod:`maples_drake.model.bags`)."""

    frame_id: str = ""
    """The recording frame's name; every sample must be in it. Empty = whatever one frame the
    recording uses."""
    translation: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    """(3) ``t_WF``, F's origin in W (m)."""
    rpy_deg: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    """Roll, pitch, yaw (degrees) of F in W, ``R_WF = R_z(yaw) R_y(pitch) R_x(roll)``."""
    quaternion_xyzw: list[float] = field(default_factory=list)
    """``R_WF`` as a quaternion (x, y, z, w), ROS order, instead of ``rpy_deg``; empty = use
    ``rpy_deg``."""


@dataclass
class Operator:
    """Where the operator's positions come from."""

    csv: str = ""
    """Operator CSV (``t,x,y,z``); relative paths are relative to the scenario file. Empty = use
    ``bag``, else ``synthetic``."""
    bag: str = ""
    """Operator recording as a ROS bag (ROS 1 ``.bag``, ROS 2 folder, ``.db3`` or ``.mcap``),
    relative to the scenario file; needs ``topic``. Not with ``csv``."""
    topic: str = ""
    """The bag's topic of the operator pose (PoseStamped, TransformStamped, TFMessage or
    Odometry)."""
    child_frame: str = ""
    """The operator's child frame on a TFMessage topic (checked on a TransformStamped one)."""
    frame: RecordingFrame = field(default_factory=RecordingFrame)
    """The bag's recording frame in W."""
    synthetic: SyntheticOperator = field(default_factory=SyntheticOperator)
    """The synthetic operator, used when ``csv`` is empty."""
    noise_std: float = 0.0
    """Additive white measurement noise per axis (m)."""


@dataclass
class Estimator:
    """The constant-acceleration Kalman filter of the operator reference.

    See docs/solver.md, 'The operator reference'."""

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

    format: str = ""
    """The policy format the scenario expects: ``maples-policy-1`` (the paper's 9 inputs),
    ``maples-policy-conditioned-2`` (also the goal's velocity and the tuning) or
    ``maples-policy-yaw-1``; empty = whatever ``path`` holds. With ``path`` empty it selects the
    shipped policy of that format; a ``path`` of another format is an error."""

    require_match: bool = False
    """Whether a policy trained for another problem than this scenario's (the weights, ``alpha``,
    ``beta``, the horizon, ``dt``, ``u_max``, the constraint set; a tuning-conditioned policy:
    outside its trained ranges) is an error instead of a warning."""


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
    included; with the scenario's ``gripper:`` on the flange, open) and ω = ``servo_frequency``;
    for the shipped UR5 its tuned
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

    free_blocks: bool = False
    """The pick scene for grasping: the table and drop box as static collision geometry and the
    four blocks as free bodies (0.05 m cubes, 0.1 kg, friction 0.5) that a gripper can pick up,
    instead of the visual-only scene (``include_scene``). See docs/pick_and_place.md."""

    orientation_gain: float = 5.0
    """Velocity stage: gain of the feedback that holds the tool at its home orientation (1/s)."""

    joint_centering_gain: float = 1.0
    """Velocity stage, arms with more than 6 joints: gain K (1/s) of the nullspace motion towards
    the start pose (the home pose, unless the episode starts elsewhere); Drake's
    ``joint_centering_gain``. It has no effect on a 6-joint arm (no nullspace)."""

    max_tracking_error: float = 0.2
    """Velocity stage: joint tracking error (rad) past which q_d restarts from the measurement."""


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
class GripperConfig:
    """A parallel-jaw gripper welded to the arm's tool frame (the scenario's ``gripper:``
    section; absent = no gripper). With a gripper the controllers move its TCP: the goals are
    grasp points (the blocks' centres, for the default goals) and the table plane keeps the
    fingertips off the table. See docs/pick_and_place.md."""

    model: str = ""
    """The gripper's model: a URDF, SDF or MJCF file (absolute, or relative to the scenario file)
    or a ``package://NAME/...`` URL, with exactly two prismatic finger joints whose positions
    are each finger's travel from closed (m). Empty = the shipped Robotiq 2F-85
    (``package://maples_drake_models/gripper/robotiq_2f85.sdf``)."""

    packages: dict[str, str] = field(default_factory=dict)
    """``package://`` folders for ``model``: package name → folder (as ``robot.packages``)."""

    attach_frame: str = ""
    """The gripper's frame welded to the arm's tool frame. Empty = ``gripper_base`` (the shipped
    model only)."""

    tcp_frame: str = ""
    """The tool centre point between the fingertips. Empty = ``tcp`` (the shipped model only)."""

    max_width: float = 0.085
    """Width between the fingertips fully open (m); the 2F-85's stroke is 0.085 m."""

    max_force: float = 100.0
    """Grip force limit of each finger (N); the 2F-85 grips with 20-235 N."""

    speed: float = 0.1
    """Rate at which the fingers' width set point moves (m/s); the 2F-85: 0.02-0.15 m/s."""


@dataclass
class PickAndPlace:
    """Assistance through a pick-and-place task's phases (the scenario's ``pick_and_place:``
    section; it acts only with a ``gripper:`` and ``robot.free_blocks``). While the operator
    reaches, the goals are the blocks left to pick, where they lie now; once the gripper's own
    width measurement says a block is held, the goals are ``place_goals`` and the held block is
    out of the set; after the release the blocks left are the goals again. See
    docs/pick_and_place.md."""

    phases: bool = True
    """Switch the goal set with the task's phase (false: the blocks are the goals throughout,
    as in a reach)."""
    width_margin: float = 0.004
    """A measured finger width above fully closed plus this (m), once the fingers have had
    ``settle_time`` to close, means something is held."""
    settle_time: float = 0.2
    """How long the grip command must have been closing before the width is read (s); then the
    width is read once the fingers have stopped moving."""
    grasp_radius: float = 0.05
    """The held block is the one nearest the TCP within this distance (m)."""
    perception_noise_std: float = 0.0
    """Standard deviation (m) of the noise on each block position the assistance sees (a stand-in
    for perception; seeded by ``seed``)."""
    perception_latency_steps: int = 0
    """The block positions the assistance sees are this many control periods old."""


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
    place_goals: list[list[float]] = field(default_factory=list)
    """Pick and place: where a held block is to go, (x, y, z) of the TCP in W (m), each reachable
    and above the table; empty = 5 cm above the centre of the drop box's opening (the block then
    clears the box's walls). Used with ``pick_and_place.phases``."""
    pick_and_place: PickAndPlace = field(default_factory=PickAndPlace)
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
    gripper: GripperConfig | None = None
    """A gripper on the arm's tool frame (its section's fields); absent (None) = no gripper."""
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
