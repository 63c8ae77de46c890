"""Helpers shared by several test modules (not a test module): headless-Chromium replays, Meshcat
messages, UR5 and Panda closed-form kinematics, the per-episode metric keys (docs/evaluation.md),
the first-stage Hamiltonian, tiny training runs, yaw-mode controller blocks' inputs and episode
logs, and ROS bags."""

import re
import shutil
import struct
import subprocess
from collections.abc import Callable, Sequence
from pathlib import Path

import matplotlib.image
import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from maples_drake.model.episode import (
    EpisodeLog,
)
from maples_drake.solver import ocp

REPO = Path(__file__).resolve().parents[1]
PICK = REPO / "diagrams" / "pick_four_blocks.yaml"

# ---------------------------------------------------------------------------------------------
# Replays in headless Chromium
# ---------------------------------------------------------------------------------------------

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
needs_chromium = pytest.mark.skipif(
    CHROMIUM is None,
    reason="headless Chromium is not installed (Debian: apt-get install chromium; .ci/setup "
    "installs it when run as root)",
)
FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--enable-unsafe-swiftshader",  # WebGL in software
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--host-resolver-rules=MAP * ~NOTFOUND",  # no network at all
    "--virtual-time-budget=5000",
]
SEEK_SCRIPT = """
<script>
(function () {
  function seek() {
    if (typeof viewer === "undefined" || viewer.animator.actions.length === 0) {
      setTimeout(seek, 50);
      return;
    }
    viewer.animator.pause();
    viewer.animator.seek(%(time)s);
    for (const path of %(hide)s) {
      viewer.handle_command({type: "set_property", path: path, property: "visible", value: false});
    }
    viewer.set_dirty();
    document.title = "seeked";
  }
  window.addEventListener("load", function () { setTimeout(seek, 100); });
})();
</script>
"""


def external_references(page: str) -> list[str]:
    """The tags of an HTML page that would fetch a script or style sheet from elsewhere."""
    return re.findall(r"<script[^>]*\ssrc=[^>]*>|<link[^>]*\shref=[^>]*>", page, re.IGNORECASE)


def seeked_copy(
    html: Path, workdir: Path, *, time_s: float = 0.0, hide: Sequence[str] = ()
) -> Path:
    """A copy of the replay ``html`` in ``workdir`` that pauses its animation at ``time_s`` with
    the scene paths ``hide`` hidden, once loaded."""
    page = html.read_text()
    script = SEEK_SCRIPT % {"time": float(time_s), "hide": list(hide)}
    end = page.rfind("</body>")
    copy = workdir / f"{html.stem}_{time_s:g}_{len(hide)}.html"
    copy.write_text(page[:end] + script.replace("'", '"') + page[end:])
    return copy


def chromium_screenshot(page: Path, png: Path, *, width: int, height: int) -> np.ndarray:
    """(H, W, 3) RGB in [0, 1]: ``page`` rendered by one headless Chromium run, no network."""
    profile = png.parent / f"profile_{png.stem}"
    subprocess.run(
        [CHROMIUM, *FLAGS, f"--window-size={width},{height}", f"--user-data-dir={profile}"]
        + [f"--screenshot={png}", page.as_uri()],
        check=True,
        capture_output=True,
        timeout=120,
    )
    return matplotlib.image.imread(png)[..., :3]


def screenshot(html: Path, workdir: Path, *, time_s: float = 0.0, hide=()) -> np.ndarray:
    """(600, 800, 3) RGB in [0, 1] of ``html`` seeked to ``time_s`` with the paths ``hide``
    hidden."""
    copy = seeked_copy(html, workdir, time_s=time_s, hide=hide)
    return chromium_screenshot(copy, copy.with_suffix(".png"), width=800, height=600)


def screenshot_panels(
    panels: Sequence[tuple[Path, float, Sequence[str]]],
    workdir: Path,
    *,
    width: int = 640,
    height: int = 480,
) -> list[np.ndarray]:
    """Several replays, each ``(html, time_s, hide)`` as in :func:`screenshot`, side by side in
    iframes of one page, rendered by one Chromium run; returns each panel's (H, W, 3) pixels."""
    frames = []
    for k, (html, time_s, hide) in enumerate(panels):
        copy = seeked_copy(html, workdir, time_s=time_s, hide=hide)
        frames.append(
            f'<iframe src="{copy.name}" style="position:absolute; left:{k * width}px; top:0;'
            f' width:{width}px; height:{height}px; border:0"></iframe>'
        )
    page = workdir / "panels.html"
    page.write_text(
        '<!DOCTYPE html><html><body style="margin:0; overflow:hidden">'
        + "".join(frames)
        + "</body></html>"
    )
    image = chromium_screenshot(
        page, workdir / "panels.png", width=width * len(panels), height=height
    )
    return [image[:height, k * width : (k + 1) * width] for k in range(len(panels))]


def changed_fraction(a: np.ndarray, b: np.ndarray, threshold: float = 0.1) -> float:
    """Fraction of pixels whose colour differs by more than ``threshold`` in some channel."""
    return float(np.mean(np.max(np.abs(a - b), axis=-1) > threshold))


# ---------------------------------------------------------------------------------------------
# Meshcat messages
# ---------------------------------------------------------------------------------------------


def packb(value: object) -> bytes:
    """The MessagePack encoding of ``value`` (None, bool, int, float, str, list, dict): the wire
    format of the messages a Meshcat page sends to its server. Enough for test messages."""
    if value is None:
        return b"\xc0"
    if value is True or value is False:
        return b"\xc3" if value else b"\xc2"
    if isinstance(value, int):
        return bytes([value]) if 0 <= value < 128 else b"\xd3" + struct.pack(">q", value)
    if isinstance(value, float):
        return b"\xcb" + struct.pack(">d", value)
    if isinstance(value, str):
        data = value.encode()
        if len(data) < 32:
            return bytes([0xA0 | len(data)]) + data
        return b"\xda" + struct.pack(">H", len(data)) + data
    if isinstance(value, list | tuple):
        head = (
            bytes([0x90 | len(value)])
            if len(value) < 16
            else b"\xdc" + struct.pack(">H", len(value))
        )
        return head + b"".join(packb(v) for v in value)
    if isinstance(value, dict):
        head = (
            bytes([0x80 | len(value)])
            if len(value) < 16
            else b"\xde" + struct.pack(">H", len(value))
        )
        return head + b"".join(packb(k) + packb(v) for k, v in value.items())
    raise TypeError(f"cannot pack {type(value).__name__}")


def packed_floats(packed: bytes, key: str) -> list[float]:
    """The array of doubles stored under ``key`` in a packed Meshcat message (MessagePack)."""
    i = packed.index(bytes([0xA0 | len(key)]) + key.encode()) + 1 + len(key)
    if packed[i] == 0xDC:
        n, i = struct.unpack(">H", packed[i + 1 : i + 3])[0], i + 3
    else:
        n, i = packed[i] & 0x0F, i + 1
    values = []
    for _ in range(n):
        assert packed[i] == 0xCB, "expected float64 elements"
        values.append(struct.unpack(">d", packed[i + 1 : i + 9])[0])
        i += 9
    return values


def position_in_scene(meshcat, path: str) -> list[float]:
    """Translation of ``path`` as the Meshcat scene has it (4×4 column-major "matrix")."""
    return packed_floats(meshcat._GetPackedTransform(path), "matrix")[12:15]


def cursor_in_scene(meshcat) -> list[float]:
    """Where the MAPLES overlay's operator cursor is in the Meshcat scene."""
    return position_in_scene(meshcat, "/maples/cursor")


# ---------------------------------------------------------------------------------------------
# UR5 closed-form kinematics
# ---------------------------------------------------------------------------------------------

# Universal Robots' published UR5 (CB3) standard DH table: d_i (m), a_i (m), α_i (rad). Written
# from the table, independently of the URDF's link frames and of maples_drake: the answer the
# Drake model is checked against.
UR5_DH_D = np.array([0.089159, 0.0, 0.0, 0.10915, 0.09465, 0.0823])
UR5_DH_A = np.array([0.0, -0.425, -0.39225, 0.0, 0.0, 0.0])
UR5_DH_ALPHA = np.array([np.pi / 2, 0.0, 0.0, np.pi / 2, -np.pi / 2, 0.0])


def dh_pose(q: np.ndarray) -> np.ndarray:
    """4×4 ``X_0,6`` of the UR5 at joint positions ``q`` (6,) rad: the standard DH product
    Π Rz(q_i) Tz(d_i) Tx(a_i) Rx(α_i); frame 0 is the base, frame 6 the tool flange (tool0)."""
    X = np.eye(4)
    for qi, d, a, alpha in zip(q, UR5_DH_D, UR5_DH_A, UR5_DH_ALPHA, strict=True):
        ct, st, ca, sa = np.cos(qi), np.sin(qi), np.cos(alpha), np.sin(alpha)
        X = X @ np.array(
            [
                [ct, -st * ca, st * sa, a * ct],
                [st, ct * ca, -ct * sa, a * st],
                [0.0, sa, ca, d],
                [0.0, 0.0, 0.0, 1.0],
            ]
        )
    return X


def dh_tool_position(q: np.ndarray) -> np.ndarray:
    """Tool position (3,) m in the base frame at joint positions ``q``: :func:`dh_pose`'s
    translation."""
    return dh_pose(q)[:3, 3]


def dh_tool_velocity(q: np.ndarray, v: np.ndarray, eps: float = 1e-6) -> np.ndarray:
    """Tool linear velocity (3,) m/s for joint velocities ``v`` at ``q``: a central difference
    of :func:`dh_tool_position` along ``v``."""
    return (dh_tool_position(q + eps * v) - dh_tool_position(q - eps * v)) / (2 * eps)


# ---------------------------------------------------------------------------------------------
# Panda closed-form kinematics
# ---------------------------------------------------------------------------------------------

# Franka's published Craig (modified) DH table of the Panda (FCI documentation, "Robot and
# interface specifications"): a_{i-1} (m), d_i (m), alpha_{i-1} (rad) for joints 1..7 and the
# flange F. Written from the table, independently of the URDF and of maples_drake.
PANDA_DH_A = [0.0, 0.0, 0.0, 0.0825, -0.0825, 0.0, 0.088, 0.0]
PANDA_DH_D = [0.333, 0.0, 0.316, 0.0, 0.384, 0.0, 0.0, 0.107]
PANDA_DH_ALPHA = [0.0, -np.pi / 2, np.pi / 2, np.pi / 2, -np.pi / 2, np.pi / 2, np.pi / 2, 0.0]
PANDA_PICK = REPO / "diagrams" / "panda_pick.yaml"


def panda_dh_pose(q: np.ndarray) -> np.ndarray:
    """4×4 ``X_0,F`` of the Panda's flange at joint positions ``q`` (7,) rad: the Craig DH product
    Π Rx(α_{i−1}) Tx(a_{i−1}) Rz(q_i) Tz(d_i), then the flange's Tz(0.107)."""
    X = np.eye(4)
    for i, (a, d, alpha) in enumerate(zip(PANDA_DH_A, PANDA_DH_D, PANDA_DH_ALPHA, strict=True)):
        theta = q[i] if i < 7 else 0.0
        ct, st, ca, sa = np.cos(theta), np.sin(theta), np.cos(alpha), np.sin(alpha)
        X = X @ np.array(
            [
                [ct, -st, 0.0, a],
                [st * ca, ct * ca, -sa, -d * sa],
                [st * sa, ct * sa, ca, d * ca],
                [0.0, 0.0, 0.0, 1.0],
            ]
        )
    return X


# ---------------------------------------------------------------------------------------------
# Metrics
# ---------------------------------------------------------------------------------------------

#: The per-episode metric keys (docs/evaluation.md, 'Metrics').
SPEC_METRIC_KEYS = (
    "intended_goal",
    "reached_goal",
    "success",
    "final_goal_error_m",
    "time_to_goal_s",
    "tracking_rmse_m",
    "operator_agreement",
    "control_effort",
    "max_constraint_violation",
    "controller_ms",
)


# ---------------------------------------------------------------------------------------------
# Optimal control and training
# ---------------------------------------------------------------------------------------------


def first_stage_hamiltonian(problem: ocp.Problem, solution) -> Callable[[np.ndarray], float]:
    """``u ↦ H(x*_0, u)`` (numpy) built from a solution's first knot (docs/solver.md, 'The Hamiltonian');
    ``solution`` is an AL-iLQR ``Solution`` or a Drake ``ReferenceSolution``."""
    terms = problem.stage_terms()

    def H(u: np.ndarray) -> float:
        return float(
            ocp.hamiltonian(
                u,
                x=problem.x0,
                x_ref=problem.x_ref[0],
                u_ref=problem.u_ref[0],
                weight=terms.weight[0],
                goal=terms.goal[0],
                goal_metric=terms.goal_metric[0],
                value_gradient_next=solution.value_gradient[1],
                speed_multipliers=solution.speed_multipliers[0],
                state_constraint_term=0.0,
                Q=problem.Q,
                R=problem.R,
                dt=problem.dt,
                u_max=problem.constraints.u_max,
            )
        )

    return H


#: The tiny training run of the resume tests, which check that runs end with equal weights, not
#: what they learn; each test adds its own ``rounds`` and ``checkpoint_every``.
TINY_TRAINING = dict(
    demos_per_round=4,
    steps_per_round=5,
    batch_size=64,
    heldout_demos=4,
    eval_every=100,
    evaluate_diagram=False,
)


def random_policy_weights(
    seed: int = 0, inputs: int = 9, scale: float = 2.0, activation: str = "tanh"
):
    """A random policy network of ``inputs`` inputs (128 hidden units, 3 outputs): first-layer
    weights of standard deviation ``scale`` (large enough that the tanh bends), small outputs."""
    from maples_drake.policy.network import PolicyWeights

    rng = np.random.default_rng(seed)
    return PolicyWeights(
        W1=rng.standard_normal((128, inputs)) * scale,
        b1=rng.standard_normal(128),
        W2=rng.standard_normal((3, 128)) * 0.1,
        b2=rng.standard_normal(3) * 0.1,
        activation=activation,
    )


def hand_policy_command(weights, f) -> np.ndarray:
    """``u = W2 tanh(W1 f + b1) + b2`` one sum at a time, in Python (an independent forward)."""
    n = len(f)
    hidden = [
        np.tanh(sum(weights.W1[j, i] * f[i] for i in range(n)) + weights.b1[j]) for j in range(128)
    ]
    return np.array(
        [sum(weights.W2[k, j] * hidden[j] for j in range(128)) + weights.b2[k] for k in range(3)]
    )


def assert_same_weights(a, b) -> None:
    """Two policies' weights (``W1, b1, W2, b2``) are equal to the bit."""
    for name in ("W1", "b1", "W2", "b2"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


# ---------------------------------------------------------------------------------------------
# Yaw-mode controller blocks
# ---------------------------------------------------------------------------------------------

#: The horizon (knots) of the yaw-mode block tests (teleop, blending).
YAW_BLOCK_HORIZON = 4


def yaw_block_update(dut, values: dict) -> tuple[np.ndarray, float | None]:
    """Fixes ``values`` (port name -> array) on the ports ``dut`` has, runs the update at t = 0 in
    a Simulator; returns the (u, ω) held after it (ω None for a position-only block)."""
    context = dut.CreateDefaultContext()
    for name, value in values.items():
        if dut.HasInputPort(name):
            dut.GetInputPort(name).FixValue(context, np.atleast_1d(np.asarray(value, float)))
    Simulator(dut, context).AdvanceTo(0.01)  # the update at t = 0 (period 0.02 s)
    u = dut.GetOutputPort("tool_velocity_command").Eval(context)
    if not dut.HasOutputPort("tool_yaw_rate_command"):
        return u, None
    return u, dut.GetOutputPort("tool_yaw_rate_command").Eval(context)[0]


def yaw_block_inputs(rng, psi, psi_ref0, omega_ref0, goal_yaw, symmetry, goal_distance=0.05):
    """Every port value of a yaw-mode block over :data:`YAW_BLOCK_HORIZON`: the tool's yaw
    ``psi``, a constant operator reference yaw and rate, and the nearest goal ``goal_distance``
    ahead along x with its grasp yaw and symmetry."""
    N = YAW_BLOCK_HORIZON
    x = np.array([0.45, 0.0, 0.2])
    x_ref = np.tile(x + rng.normal(0, 0.01, 3), (N + 1, 1))
    goal = x_ref[0] + np.array([goal_distance, 0.0, 0.0])
    return {
        "tool_position": x,
        "reference_positions": x_ref.ravel(),
        "reference_velocities": rng.normal(0, 0.05, 3 * N),
        "weight": np.full(N + 1, 0.5),
        "nearest_goal": np.tile(goal, N + 1),
        "nearest_goal_rotation": np.tile(np.eye(3).ravel(), N + 1),
        "tool_yaw": [psi],
        "reference_yaws": np.full(N + 1, psi_ref0),
        "reference_yaw_rates": np.full(N, omega_ref0),
        "nearest_goal_yaw": np.full(N + 1, goal_yaw),
        "nearest_goal_symmetry": np.full(N + 1, float(symmetry)),
    }


# ---------------------------------------------------------------------------------------------
# Yaw-mode episode logs
# ---------------------------------------------------------------------------------------------


#: The goals (2, 3) m of :func:`yaw_log`: grasp yaws 30° (four-fold) and 0° (one-fold).
YAW_LOG_GOALS = np.array([[0.5, 0.0, 0.05], [0.4, 0.2, 0.05]])


def yaw_log(robot_yaw, *, operator_yaw=None, final=(0.5, 0.0, 0.05)):
    """A yaw-mode teleop episode at 50 Hz: the tool moving straight to ``final`` while its yaw
    (and the reference's) follows ``robot_yaw`` (T,) rad; the operator gives ``operator_yaw`` or
    no yaw input."""
    H = 0.02
    T = len(robot_yaw)
    t = H * np.arange(T)
    robot = np.linspace([0.45, 0.0, 0.3], final, T)
    return EpisodeLog(
        t=t,
        operator=robot + 0.002,
        reference=robot,
        robot=robot,
        command=np.zeros((T, 3)),
        weight=np.ones(T),
        goals=YAW_LOG_GOALS,
        dt=H,
        controller="teleop",
        operator_yaw=np.full(T, np.nan) if operator_yaw is None else operator_yaw,
        reference_yaw=np.asarray(robot_yaw),
        robot_yaw=np.asarray(robot_yaw),
        yaw_rate_command=np.gradient(robot_yaw, H),
        goal_yaws=np.radians([30.0, 0.0]),
        goal_symmetry=np.array([4, 1]),
    )


# ---------------------------------------------------------------------------------------------
# ROS bags written with rosbags' own writers (tests of maples_drake.model.bags and the commands)
# ---------------------------------------------------------------------------------------------

#: The bag kinds :func:`write_pose_bag` writes: ROS 1, ROS 2 with sqlite3 storage, ROS 2 with MCAP.
BAG_KINDS = ("ros1", "sqlite3", "mcap")
#: A VR controller's topic name, as a lab's bridge publishes it.
VR_TOPIC = "/vr/right_controller/pose"
#: Header stamps of the test bags start here (a wall-clock time in 2023, ns).
STAMP0_NS = 1_700_000_000_123_456_789


def write_pose_bag(
    path: Path,
    t: np.ndarray,
    positions: np.ndarray,
    *,
    kind: str,
    msgtype: str = "geometry_msgs/msg/PoseStamped",
    topic: str = VR_TOPIC,
    quaternions: np.ndarray | None = None,
    frame_id: str = "vr_world",
    child_frame: str = "right_controller",
    stamped: bool = True,
    extra_topics: Sequence[tuple[str, str]] = (),
) -> Path:
    """A bag at ``path`` (ROS 1: the ``.bag`` file; ROS 2: the bag folder) holding one message per
    sample on ``topic``: times ``t`` (T,) s after :data:`STAMP0_NS` as header stamps (zero stamps
    when not ``stamped``, the times then only as receive times), ``positions`` (T, 3) and
    ``quaternions`` (T, 4) x, y, z, w (default identity) in ``frame_id``. ``extra_topics``:
    (topic, std_msgs/msg/String or similar type) pairs with one message each, to be listed."""
    from rosbags.rosbag1 import Writer as Writer1
    from rosbags.rosbag2 import StoragePlugin
    from rosbags.rosbag2 import Writer as Writer2
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    if kind == "ros1":
        store = get_typestore(Stores.ROS1_NOETIC)
        store.register(
            get_types_from_msg(
                "geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"
            )
        )
        serialize = store.serialize_ros1
    else:
        store = get_typestore(Stores.ROS2_HUMBLE)
        serialize = store.serialize_cdr
    types = store.types
    Time, Header = types["builtin_interfaces/msg/Time"], types["std_msgs/msg/Header"]
    Point, Vector3 = types["geometry_msgs/msg/Point"], types["geometry_msgs/msg/Vector3"]
    Quaternion, Pose = types["geometry_msgs/msg/Quaternion"], types["geometry_msgs/msg/Pose"]
    quaternions = np.tile([0.0, 0.0, 0.0, 1.0], (len(t), 1)) if quaternions is None else quaternions

    def header(stamp_ns: int, frame: str):
        stamp = Time(sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000)
        fields = dict(stamp=stamp, frame_id=frame)
        return Header(seq=0, **fields) if kind == "ros1" else Header(**fields)

    def transform(stamp_ns: int, p, q):
        Transform = types["geometry_msgs/msg/Transform"]
        return types["geometry_msgs/msg/TransformStamped"](
            header=header(stamp_ns, frame_id),
            child_frame_id=child_frame,
            transform=Transform(
                translation=Vector3(x=p[0], y=p[1], z=p[2]), rotation=Quaternion(*q)
            ),
        )

    def message(stamp_ns: int, p, q):
        pose = Pose(position=Point(x=p[0], y=p[1], z=p[2]), orientation=Quaternion(*q))
        if msgtype == "geometry_msgs/msg/PoseStamped":
            return types[msgtype](header=header(stamp_ns, frame_id), pose=pose)
        if msgtype == "nav_msgs/msg/Odometry":
            Covariance = types["geometry_msgs/msg/PoseWithCovariance"]
            Twist = types["geometry_msgs/msg/TwistWithCovariance"]
            zero = Vector3(x=0.0, y=0.0, z=0.0)
            return types[msgtype](
                header=header(stamp_ns, frame_id),
                child_frame_id=child_frame,
                pose=Covariance(pose=pose, covariance=np.zeros(36)),
                twist=Twist(
                    twist=types["geometry_msgs/msg/Twist"](linear=zero, angular=zero),
                    covariance=np.zeros(36),
                ),
            )
        if msgtype == "geometry_msgs/msg/TransformStamped":
            return transform(stamp_ns, p, q)
        if msgtype == "tf2_msgs/msg/TFMessage":  # the operator's frame beside another one
            other = transform(stamp_ns, [0.0, 0.0, 1.0], [0.0, 0.0, 0.0, 1.0])
            other.child_frame_id = "head"
            return types[msgtype](transforms=[other, transform(stamp_ns, p, q)])
        return types[msgtype](data="x")  # a message not a pose (the tests' wrong type)

    receive = [STAMP0_NS + round(float(s) * 1e9) for s in t]
    writer = (
        Writer1(path)
        if kind == "ros1"
        else Writer2(
            path,
            version=9,
            storage_plugin=StoragePlugin.SQLITE3 if kind == "sqlite3" else StoragePlugin.MCAP,
        )
    )
    with writer:
        connection = writer.add_connection(topic, msgtype, typestore=store)
        for k, stamp_ns in enumerate(receive):
            q = [float(v) for v in quaternions[k]]
            p = [float(v) for v in positions[k]]
            msg = message(stamp_ns if stamped else 0, p, q)
            writer.write(connection, stamp_ns, serialize(msg, msgtype))
        for name, other_type in extra_topics:
            extra = writer.add_connection(name, other_type, typestore=store)
            writer.write(extra, receive[0], serialize(types[other_type](data="x"), other_type))
    return path


# Pick and place: a scripted operator that picks block 1 and places it above the drop box.
CLOSE, OPEN = 3.3, 7.9  # when the scripted operator closes and opens the gripper (s)


def scripted_pick(scenario, carry_height: float | None = None):
    """An OperatorTrajectory: home → above block 1 → down to its centre → close → lift 15 cm →
    over the place goal → open → up, as waypoints at 100 Hz (the grip held between samples).

    With ``carry_height`` (m, W z) the block is lifted to that height, carried level to a point
    over the place goal at it, and lowered: a place goal inside the drop box
    (``diagrams/pick_and_place.yaml``'s) is then reached over the box's 0.12 m wall, not through
    it, as the straight line from the lift to the place goal would go."""
    from maples_drake.assembly import arguments
    from maples_drake.model.operators import OperatorTrajectory

    block = arguments.goal_positions(scenario)[0]
    place = arguments.place_goals(scenario)[0]
    home = arguments.tool_arm(scenario).p_WT_home
    low = block + [0.0, 0.0, 0.005]
    way = [
        (0.0, home, 0.0),
        (1.5, block + [0.0, 0.0, 0.10], 0.0),
        (2.5, low, 0.0),
        (CLOSE, low, 1.0),
        (4.5, low, 1.0),
        (5.5, block + [0.0, 0.0, 0.15], 1.0),
        (7.0, place + [0.0, 0.0, 0.01], 1.0),
    ]
    if carry_height is not None:
        way[5:7] = [
            (5.0, np.array([*block[:2], carry_height]), 1.0),
            (6.3, np.array([*place[:2], carry_height]), 1.0),
            (7.0, place + [0.0, 0.0, 0.01], 1.0),
        ]
    way += [
        (OPEN, place, 0.0),
        (9.0, place + [0.0, 0.0, 0.05], 0.0),
    ]
    t = np.arange(0.0, 9.0, 0.01)
    times = [w[0] for w in way]
    positions = np.stack([np.interp(t, times, [w[1][i] for w in way]) for i in range(3)], axis=1)
    grip = np.where((t >= CLOSE) & (t < OPEN), 1.0, 0.0)
    return OperatorTrajectory(t=t, positions=positions, grip=grip)


class DevTools:
    """A headless Chromium driven over the DevTools protocol on a pipe (``--remote-debugging-pipe``:
    JSON messages ended by a NUL byte on file descriptors 3 and 4), with one page open: a live page
    (a Meshcat server's) can be read, typed into with real key events and photographed while the
    test's own process keeps simulating. Standard library only; close it when done."""

    def __init__(self, url: str, profile: Path, *, width: int = 1000, height: int = 700):
        import os

        to_child, self._tx = os.pipe()
        self._rx, from_child = os.pipe()

        def descriptors() -> None:  # in the child: the protocol's fds 3 (in) and 4 (out)
            read, write = os.dup(to_child), os.dup(from_child)  # neither is 3 nor 4 now
            os.dup2(read, 3)
            os.dup2(write, 4)

        flags = [f for f in FLAGS if not f.startswith(("--virtual-time", "--host-resolver"))]
        self._process = subprocess.Popen(
            [CHROMIUM, *flags, "--remote-debugging-pipe", f"--window-size={width},{height}"]
            + [f"--user-data-dir={profile}", "about:blank"],
            pass_fds=(3, 4),  # kept open after preexec_fn's dup2
            preexec_fn=descriptors,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        os.close(to_child)
        os.close(from_child)
        self._buffer, self._next_id, self._session = b"", 0, None
        target = self.send("Target.createTarget", url=url)["targetId"]
        self._session = self.send("Target.attachToTarget", targetId=target, flatten=True)[
            "sessionId"
        ]

    def send(self, method: str, timeout: float = 30.0, **params) -> dict:
        """The result of one protocol command (in the page's session once attached)."""
        import json
        import os
        import select
        import time

        self._next_id += 1
        message = {"id": self._next_id, "method": method, "params": params}
        if self._session is not None:
            message["sessionId"] = self._session
        os.write(self._tx, json.dumps(message).encode() + b"\0")
        deadline = time.monotonic() + timeout
        while True:
            while b"\0" in self._buffer:
                raw, self._buffer = self._buffer.split(b"\0", 1)
                reply = json.loads(raw)
                if reply.get("id") == self._next_id:
                    if "error" in reply:
                        raise RuntimeError(f"{method}: {reply['error']}")
                    return reply["result"]
            left = deadline - time.monotonic()
            if left <= 0 or not select.select([self._rx], [], [], left)[0]:
                raise TimeoutError(f"{method}: no reply from Chromium")
            chunk = os.read(self._rx, 1 << 20)
            if not chunk:
                raise RuntimeError(f"{method}: Chromium exited")
            self._buffer += chunk

    def evaluate(self, expression: str):
        """The value of a JavaScript expression in the page (JSON-able)."""
        result = self.send("Runtime.evaluate", expression=expression, returnByValue=True)
        if "exceptionDetails" in result:
            return None
        return result["result"].get("value")

    def press(self, code: str) -> None:
        """A real key press (down and up) of the key with this ``KeyboardEvent.code``."""
        key = " " if code == "Space" else code.removeprefix("Key").lower()
        virtual = 32 if code == "Space" else ord(key.upper())
        for kind in ("keyDown", "keyUp"):
            self.send(
                "Input.dispatchKeyEvent",
                type=kind,
                code=code,
                key=key,
                windowsVirtualKeyCode=virtual,
                text=key if kind == "keyDown" else "",
            )

    def screenshot(self, png: Path) -> np.ndarray:
        """(H, W, 3) RGB in [0, 1] of the page now, also written to ``png``."""
        import base64

        png.write_bytes(base64.b64decode(self.send("Page.captureScreenshot")["data"]))
        return matplotlib.image.imread(png)[..., :3]

    def close(self) -> None:
        import os

        self._process.kill()
        self._process.wait()
        os.close(self._tx)
        os.close(self._rx)
