"""The MAPLES policy (paper III-D; docs/learning.md, 'The policy'): ``u = π_θ([x̃, u_d, g̃])``, 9 → 128 → 3.

Notation: ``x`` the measured tool position, ``x_{d,0}`` and ``u_{d,0}`` the operator reference at
the first knot, ``g*_0`` the goal nearest to ``x_{d,0}`` (metres, m/s, world frame W). The inputs
are the errors

    ``f = [x̃, u_d, g̃] = [x − x_{d,0}, u_{d,0}, x − g*_0]``  (9,)

so the policy is translation invariant by construction: shifting x, the operator and the goals by
one constant leaves ``f`` unchanged. The network is fully connected with one hidden layer,
``u = W2 tanh(W1 f + b1) + b2`` (W1 (128, 9), b1 (128,), W2 (3, 128), b2 (3,)).

Activation: **tanh** (``relu`` is available). The MPC's command is a smooth function of the errors
(the goal weight is a logistic of the operator's distance to the goal), so a smooth hidden layer
fits it with few units and gives a command without kinks at the goal, where the robot spends the
end of every episode; ReLU's piecewise-linear pieces would put small kinks there.

Training normalises the inputs by a fixed scale; that scale is folded into ``W1`` when the weights
are saved, so the stored network takes the raw errors in SI units.

**The yaw policy** (yaw mode, issue 14): the same network with three more inputs and one more
output, 12 → 128 → 4, ``(u, ω) = π_θ(f_ψ)`` with

    ``f_ψ = [x − x_{d,0}, u_{d,0}, x − g*_0, wrap(ψ − ψ_{d,0}), ω_{d,0}, ψ ⊖ ψ_{g*,0}]``  (12,)

(ψ the measured tool yaw, ``ψ_{d,0}``, ``ω_{d,0}`` the operator's yaw reference and rate,
``ψ ⊖ ψ_{g*,0}`` the n-fold difference to the nearest grasp yaw of ``g*_0``; rad, rad/s;
conventions of :mod:`maples_drake.base.yaw`): invariant under turning the yaw, the operator and the
grasp yaws by one angle, as the position part is under translation. Its file has the format
``maples-policy-yaw-1`` (W1 (128, 12), W2 (4, 128)); :func:`load_policy` reads both kinds and
:attr:`PolicyWeights.yaw` says which it is.

**The moving frame.** A goal moving at a constant velocity ``v`` changes nothing in the
problem seen from the goal: with ``x' = x − v t`` the point mass is ``x'_{i+1} = x'_i + δt
(u_i − v)``, the operator reference moves at ``u_d − v``, and every cost term and goal weight is
the same function of the primed quantities (the speed box and a plane the goal moves across are
the exceptions). So the optimal command is ``u* = v + u*_static(x − x_{d,0}, u_{d,0} − v, x −
g*_0)``, and every position policy is evaluated in the selected goal's frame:

    ``u = v̂ + π_θ([x − x_{d,0}, u_{d,0} − v̂, x − g*_0, …])``

with ``v̂`` the velocity of the selected goal (:func:`goal_velocity_feature`: from its positions at
knots 0, 1 and 2 of the ``nearest_goal`` input, 0 where the selection changes between them). For
goals at rest ``v̂ = 0`` and this is the paper's ``π_θ(f)`` bit for bit; for moving goals the
paper's policy follows them without being trained on them.

**The conditioned policy** (issues 24 and 25): the paper's nine inputs (in the moving frame), the
goal the reference is nearest to at the end of the horizon, the goal's velocity and the
scenario's tuning, 18 → 128 → 3, ``u = v̂ + π_θ(f_c)`` with

    ``f_c = [x − x_{d,0}, u_{d,0} − v̂, x − g*_0, x − ĝ_N, v̂, β/α, α, ρ]``  (18,)

``ĝ_N = g*_N − N δt v̂`` the goal selected at the last knot N, where it is now in the goal's frame
(``x − g*_0`` again when the selection does not change over the horizon): the paper's nine
inputs see only the goal nearest the reference now, so where the reference passes between two
goals the policy cannot tell which one the MPC is already steering to; a large takeover distance
makes those stretches long (docs/policy_formats.md, '4. Measurements'). The tuning: ``β/α``
(the takeover distance, m), ``α`` (the sharpness of the goal weight, 1/m) and ``ρ = P/Q`` (the
goal pull, one ratio for the three axes). ``v̂`` is an input too, for what the frame does not
carry over (the speed box, a goal moving off the table). Still translation invariant. Format
``maples-policy-conditioned-2`` (W1 (128, 18)); the tuning is constant for a scenario and given
to the block once. (``maples-policy-conditioned-1``, 15 inputs without the frame and the
horizon's goal, is retired: its files are refused with a message to train again.)

Files: the weights are plain arrays in an ``.npz`` (``W1, b1, W2, b2, activation, format``), read
with ``allow_pickle=False`` and every shape checked; beside it a JSON card (same stem, ``.json``)
records the training config, data, training time and evaluation figures. Nothing here imports
torch: simulating with a trained policy needs numpy only.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

from maples_drake.base.arrays import load_npz, save_npz
from maples_drake.base.errors import InputError
from maples_drake.base.rowwise import row_products
from maples_drake.model.robot import models_directory

INPUT_SIZE = 9
HIDDEN_SIZE = 128
OUTPUT_SIZE = 3
ACTIVATIONS = ("tanh", "relu")
#: Value of the ``format`` array of a policy file.
POLICY_FORMAT = "maples-policy-1"
#: Names of the nine inputs, in order.
INPUT_NAMES = (
    "x_err_x", "x_err_y", "x_err_z",  # x − x_{d,0}, m
    "u_ref_x", "u_ref_y", "u_ref_z",  # u_{d,0}, m/s
    "goal_err_x", "goal_err_y", "goal_err_z",  # x − g*_0, m
)  # fmt: skip

#: The yaw policy (module docstring): 12 inputs, 4 outputs ``(u, ω)``.
YAW_INPUT_SIZE = 12
YAW_OUTPUT_SIZE = 4
#: Value of the ``format`` array of a yaw policy file.
YAW_POLICY_FORMAT = "maples-policy-yaw-1"
#: Names of the yaw policy's twelve inputs, in order.
YAW_INPUT_NAMES = (
    *INPUT_NAMES,
    "yaw_err",  # wrap(ψ − ψ_{d,0}), rad
    "yaw_rate_ref",  # ω_{d,0}, rad/s
    "grasp_yaw_err",  # ψ ⊖ ψ_{g*,0}, rad
)


#: The conditioned policy (module docstring): 18 inputs, 3 outputs.
CONDITIONED_INPUT_SIZE = 18
#: Value of the ``format`` array of a conditioned policy file.
CONDITIONED_POLICY_FORMAT = "maples-policy-conditioned-2"
#: Formats no longer read, each with why (a file of one is refused with the reason).
RETIRED_FORMATS = {
    "maples-policy-conditioned-1": (
        "the conditioned policy before the moving frame (its inputs scaled so that alpha"
        " saturated it); train it again with --format maples-policy-conditioned-2"
    ),
}
#: Names of the conditioned policy's inputs ``x − ĝ_N`` (the goal selected at the horizon's end), m.
HORIZON_GOAL_NAMES = ("horizon_goal_err_x", "horizon_goal_err_y", "horizon_goal_err_z")
#: Names of the goal-velocity inputs of the conditioned policy, m/s.
GOAL_VELOCITY_NAMES = ("goal_vel_x", "goal_vel_y", "goal_vel_z")
#: Names of its tuning inputs: β/α (m), α (1/m), ρ = P/Q.
TUNING_NAMES = ("takeover_distance", "sharpness", "goal_pull")
#: Names of the conditioned policy's eighteen inputs, in order.
CONDITIONED_INPUT_NAMES = (*INPUT_NAMES, *HORIZON_GOAL_NAMES, *GOAL_VELOCITY_NAMES, *TUNING_NAMES)
#: The goal velocity is clipped to ±this per axis (m/s), the fastest goal the policies know.
V_CLIP = 0.5
#: Knots of ``nearest_goal`` that :func:`goal_velocity_feature` reads (0, 1 and 2).
VELOCITY_KNOTS = 3
#: Every format: its name → (inputs, outputs).
FORMATS = {
    POLICY_FORMAT: (INPUT_SIZE, OUTPUT_SIZE),
    YAW_POLICY_FORMAT: (YAW_INPUT_SIZE, YAW_OUTPUT_SIZE),
    CONDITIONED_POLICY_FORMAT: (CONDITIONED_INPUT_SIZE, OUTPUT_SIZE),
}
#: The input names of each format.
FORMAT_INPUT_NAMES = {
    POLICY_FORMAT: INPUT_NAMES,
    YAW_POLICY_FORMAT: YAW_INPUT_NAMES,
    CONDITIONED_POLICY_FORMAT: CONDITIONED_INPUT_NAMES,
}


def _spec(inputs: int, outputs: int) -> dict[str, tuple[tuple[int, ...], str]]:
    return {
        "W1": ((HIDDEN_SIZE, inputs), "f"),
        "b1": ((HIDDEN_SIZE,), "f"),
        "W2": ((outputs, HIDDEN_SIZE), "f"),
        "b2": ((outputs,), "f"),
        "activation": ((), "U"),
        "format": ((), "U"),
    }


_SPEC = _spec(INPUT_SIZE, OUTPUT_SIZE)
_YAW_SPEC = _spec(YAW_INPUT_SIZE, YAW_OUTPUT_SIZE)
_SPECS = {name: _spec(*sizes) for name, sizes in FORMATS.items()}


def format_of_size(inputs: int, outputs: int) -> str | None:
    """The format whose network has these input and output sizes (None: no format)."""
    for name, sizes in FORMATS.items():
        if sizes == (inputs, outputs):
            return name
    return None


def policy_features(
    x: Any, x_ref0: Any, u_ref0: Any, goal0: Any, xp: ModuleType = np, goal_velocity: Any = None
) -> Any:
    """``[x − x_{d,0}, u_{d,0} − v̂, x − g*_0]`` (..., 9) from (..., 3) arrays (numpy or torch):
    the inputs in the selected goal's moving frame (module docstring); ``goal_velocity`` None is
    ``v̂ = 0``, the paper's ``[x − x_{d,0}, u_{d,0}, x − g*_0]``."""
    reference = u_ref0 if goal_velocity is None else u_ref0 - goal_velocity
    return xp.concatenate([x - x_ref0, reference, x - goal0], -1)


def yaw_features(
    yaw_error: Any, yaw_rate_ref: Any, grasp_yaw_error: Any, xp: ModuleType = np
) -> Any:
    """The yaw policy's last three inputs ``[wrap(ψ − ψ_{d,0}), ω_{d,0}, ψ ⊖ ψ_{g*,0}]`` (..., 3)
    from (...,) arrays (numpy or torch); append them to :func:`policy_features`."""
    return xp.stack([yaw_error, yaw_rate_ref, grasp_yaw_error], -1)


def goal_velocity_feature(goals: Any, dt: float, xp: ModuleType = np) -> Any:
    """``v̂``, the velocity of the selected goal (..., 3), m/s, from its positions at the first
    knots ``goals`` (..., K, 3) (``nearest_goal``, K ≥ 2; knots 0..2 are read) spaced ``dt`` (s);
    numpy or torch.

    ``d_1 = g*_1 − g*_0``, ``d_2 = g*_2 − g*_1``: the same goal moving at a constant velocity gives
    ``d_1 = d_2``; a change of the selected goal between the knots gives a jump (the distance
    between two goals) in one of them. So ``v̂ = clip(d_1 / dt, ±V_CLIP)`` where
    ``max|d_2 − d_1| ≤ max|d_1| / 2`` and 0 where not; with only two knots (horizon 1), ``v̂ =
    d_1 / dt`` where ``max|d_1 / dt| ≤ V_CLIP`` and 0 where not."""
    d1 = goals[..., 1, :] - goals[..., 0, :]
    speed = xp.amax(xp.abs(d1), -1)[..., None]
    if goals.shape[-2] >= VELOCITY_KNOTS:
        d2 = goals[..., 2, :] - goals[..., 1, :]
        same = xp.amax(xp.abs(d2 - d1), -1)[..., None] <= 0.5 * speed
    else:
        same = speed <= V_CLIP * dt
    return xp.where(same, xp.clip(d1 / dt, -V_CLIP, V_CLIP), 0.0 * d1)


def knot_horizon_goal(goals: np.ndarray, dt: float, goal_velocity: Any) -> list[float]:
    """:func:`horizon_goal_feature` of one flat ``nearest_goal`` vector ((N+1)·3,) and v̂ (None:
    0), in plain floats for the run-time blocks (the same arithmetic, so the same bits)."""
    g = goals[-3:].tolist()
    if goal_velocity is None:
        return g
    t = (len(goals) // 3 - 1) * dt
    return [g[0] - t * goal_velocity[0], g[1] - t * goal_velocity[1], g[2] - t * goal_velocity[2]]


def knot_goal_velocity(goals: np.ndarray, dt: float) -> list[float] | None:
    """:func:`goal_velocity_feature` of one flat ``nearest_goal`` vector (≥ 6,) (knots 0, 1 and,
    where there, 2), in plain floats for the run-time blocks (a few numpy calls on 3-vectors
    cost more than the network): the same arithmetic, so the same bits. None where v̂ = 0."""
    g = goals[: 3 * VELOCITY_KNOTS].tolist()
    if g[3] == g[0] and g[4] == g[1] and g[5] == g[2]:  # at rest over the first knot: d_1 = 0
        return None
    d1 = [g[3] - g[0], g[4] - g[1], g[5] - g[2]]
    speed = max(abs(d1[0]), abs(d1[1]), abs(d1[2]))
    if len(g) >= 3 * VELOCITY_KNOTS:
        d2 = [g[6] - g[3], g[7] - g[4], g[8] - g[5]]
        same = max(abs(d2[0] - d1[0]), abs(d2[1] - d1[1]), abs(d2[2] - d1[2])) <= 0.5 * speed
    else:
        same = speed <= V_CLIP * dt
    if not same:
        return None
    return [min(max(d / dt, -V_CLIP), V_CLIP) for d in d1]


def tuning_features(alpha: float, beta: float, P: Any, Q: Any) -> np.ndarray:
    """The conditioned policy's tuning inputs ``[β/α, α, ρ]`` (3,): the takeover distance (m), the
    sharpness (1/m) and the goal pull ``ρ`` = the mean of ``P_i / Q_i`` over the three axes (of the
    diagonals, or of 3 × 3 diagonal matrices)."""
    P, Q = np.asarray(P, dtype=float), np.asarray(Q, dtype=float)
    if P.ndim == 2:
        P, Q = np.diag(P), np.diag(Q)
    return np.array([beta / alpha, alpha, float(np.mean(P / Q))])


def horizon_goal_feature(goals: Any, dt: float, goal_velocity: Any) -> Any:
    """``ĝ_N = g*_N − N δt v̂`` (..., 3): the goal selected at the last of the knots ``goals``
    (..., N+1, 3), spaced ``dt`` (s), where it is now in the frame of the selected goal moving at
    ``goal_velocity`` (..., 3) (numpy or torch)."""
    knots = goals.shape[-2] - 1
    return goals[..., -1, :] - (knots * dt) * goal_velocity


def conditioned_features(
    x: Any,
    x_ref0: Any,
    u_ref0: Any,
    goal0: Any,
    horizon_goal: Any,
    goal_velocity: Any,
    tuning: Any,
    xp: ModuleType = np,
) -> Any:
    """The conditioned policy's inputs ``[x − x_{d,0}, u_{d,0} − v̂, x − g*_0, x − ĝ_N, v̂, β/α,
    α, ρ]`` (..., 18) from (..., 3) arrays, ``ĝ_N`` (:func:`horizon_goal_feature`), ``v̂``
    (:func:`goal_velocity_feature`) and the tuning (..., 3) or (3,) (numpy or torch)."""
    position = policy_features(x, x_ref0, u_ref0, goal0, xp, goal_velocity)
    tuning = xp.broadcast_to(xp.asarray(tuning, dtype=position.dtype), goal_velocity.shape)
    return xp.concatenate([position, x - horizon_goal, goal_velocity, tuning], -1)


@dataclass(frozen=True)
class PolicyWeights:
    """The network's parameters, in SI input units.

    Attributes:
        W1: (128, 9). b1: (128,). W2: (3, 128). b2: (3,). activation: "tanh" or "relu".
        For the yaw policy (module docstring): W1 (128, 12), W2 (4, 128), b2 (4,).
    """

    W1: np.ndarray
    b1: np.ndarray
    W2: np.ndarray
    b2: np.ndarray
    activation: str = "tanh"

    def __post_init__(self) -> None:
        inputs = np.shape(self.W1)[1] if np.ndim(self.W1) == 2 else INPUT_SIZE
        spec = _YAW_SPEC if inputs == YAW_INPUT_SIZE else _SPEC
        if inputs == CONDITIONED_INPUT_SIZE:
            spec = _SPECS[CONDITIONED_POLICY_FORMAT]
        for name, (shape, _) in spec.items():
            if name in ("activation", "format"):
                continue
            value = np.array(getattr(self, name), dtype=float)
            if value.shape != shape:
                raise ValueError(f"PolicyWeights: {name} must be {shape}, got {value.shape}")
            value.setflags(write=False)
            object.__setattr__(self, name, value)
        if self.activation not in ACTIVATIONS:
            raise ValueError(f"PolicyWeights: activation must be one of {ACTIVATIONS}")

    @property
    def yaw(self) -> bool:
        """Whether this is the yaw policy (12 → 128 → 4)."""
        return self.W1.shape[1] == YAW_INPUT_SIZE

    @property
    def conditioned(self) -> bool:
        """Whether this is the conditioned policy (18 → 128 → 3: the horizon's goal, goal
        velocity and tuning)."""
        return self.W1.shape[1] == CONDITIONED_INPUT_SIZE

    @property
    def format(self) -> str:
        """The file format of these weights (:data:`FORMATS`)."""
        return format_of_size(self.input_size, self.output_size)

    @property
    def input_names(self) -> tuple[str, ...]:
        return FORMAT_INPUT_NAMES[self.format]

    @property
    def input_size(self) -> int:
        return self.W1.shape[1]

    @property
    def output_size(self) -> int:
        return self.W2.shape[0]

    def forward(self, features: np.ndarray) -> np.ndarray:
        """Commands (..., 3) for features (..., 9), vectorised over leading axes (the yaw
        policy: (..., 4) ``(u, ω)`` for (..., 12)).

        Each row on its own (:func:`~maples_drake.base.rowwise.row_products`, not BLAS): a row's
        command does not depend on the other rows, so a demonstration of the lock-step drivers
        runs bit for bit the same in any batch."""
        hidden = row_products(features, self.W1) + self.b1  # (..., 128)
        hidden = np.tanh(hidden) if self.activation == "tanh" else np.maximum(hidden, 0.0)
        return row_products(hidden, self.W2) + self.b2  # (..., 3)

    def arrays(self) -> dict[str, np.ndarray]:
        """The file's arrays."""
        return {
            "W1": self.W1,
            "b1": self.b1,
            "W2": self.W2,
            "b2": self.b2,
            "activation": np.array(self.activation),
            "format": np.array(self.format),
        }


class NumpyPolicy:
    """The lean single-step forward used at run time: preallocated buffers, three numpy calls.

    The biases ride in the products: ``[W1 b1] [f; 1]`` and ``[W2 b2] [h; 1]`` (buffers whose last
    entry stays 1), which equals ``W1 f + b1`` and ``W2 h + b2`` up to rounding.
    ``policy(features)`` returns the command (3,) for features (9,); the returned array is a
    buffer that the next call overwrites (copy it to keep it). For the yaw policy: (4,) for (12,)
    (and :meth:`command_yaw`).

    The buffers are working memory: one object must not be used by two threads at once, and a
    block keeps one per Context (:mod:`maples_drake.systems.scratch`). A copy (``copy.deepcopy``,
    as Drake clones a context) is a new forward of the same weights with buffers of its own.
    """

    def __init__(self, weights: PolicyWeights, tuning: Any = None):
        """tuning: the conditioned policy's ``[β/α, α, ρ]`` (3,) (:func:`tuning_features`),
        required for it and refused for the other formats."""
        if weights.conditioned != (tuning is not None):
            raise ValueError(
                "NumpyPolicy: a conditioned policy needs its tuning [beta/alpha, alpha, P/Q],"
                " the other formats take none"
            )
        self.weights = weights
        self.tuning = None if tuning is None else np.array(tuning, dtype=float).reshape(3)
        inputs, outputs = weights.input_size, weights.output_size
        self._W1b = np.ascontiguousarray(np.column_stack([weights.W1, weights.b1]))  # (128, 10)
        self._W2b = np.ascontiguousarray(np.column_stack([weights.W2, weights.b2]))  # (3, 129)
        self._f1 = np.ones(inputs + 1)  # [f; 1]
        self._h1 = np.ones(HIDDEN_SIZE + 1)  # [h; 1]
        self._features = self._f1[:inputs]  # views, made once
        self._hidden = self._h1[:HIDDEN_SIZE]
        self._f_tracking, self._f_reference, self._f_goal = (self._f1[k : k + 3] for k in (0, 3, 6))
        self._f_horizon_goal = self._f1[9:12]  # the conditioned policy's x − ĝ_N
        self._f_goal_velocity = self._f1[12:15]  # and its v̂
        self._velocity = np.zeros(3)  # v̂ of the last fill: added to the command
        self._moving = False  # whether the last fill had a v̂ (else nothing is added)
        if self.tuning is not None:
            self._f1[15:18] = self.tuning  # constant: written once
        self._u = np.empty(outputs)  # (3,), the yaw policy's (4,)
        self._layer1, self._layer2 = self._W1b.dot, self._W2b.dot
        self._activate = np.tanh if weights.activation == "tanh" else _relu

    def __deepcopy__(self, memo: dict) -> NumpyPolicy:
        # The buffers are views of one another, which a member-wise deep copy would not keep.
        return NumpyPolicy(self.weights, self.tuning)

    @property
    def features(self) -> np.ndarray:
        """The input of the last forward (a view of the buffer; the next call overwrites it)."""
        return self._features

    def __call__(self, features: np.ndarray) -> np.ndarray:
        np.copyto(self._features, features)
        return self._forward()

    def _forward(self) -> np.ndarray:
        h, u = self._hidden, self._u
        self._layer1(self._f1, out=h)  # bound ndarray.dot: no module lookup per call
        self._activate(h, out=h)
        self._layer2(self._h1, out=u)
        return u

    def command(
        self,
        x: np.ndarray,
        x_ref0: np.ndarray,
        u_ref0: np.ndarray,
        goal0: np.ndarray,
        goal_velocity: Any = None,
        horizon_goal: Any = None,
    ) -> np.ndarray:
        """The command (3,) at tool position x (3,) for the reference and goal at knot 0 and the
        selected goal's velocity ``v̂`` (3,) (None: at rest): ``v̂ + π_θ(f)`` in the goal's moving
        frame (module docstring); the conditioned policy also takes ``ĝ_N`` (3,) (None:
        ``goal0``)."""
        self.fill(x, x_ref0, u_ref0, goal0, goal_velocity, horizon_goal)
        return self.forward_filled()

    def fill(
        self,
        x: np.ndarray,
        x_ref0: np.ndarray,
        u_ref0: np.ndarray,
        goal0: np.ndarray,
        goal_velocity: Any = None,
        horizon_goal: Any = None,
    ) -> np.ndarray:
        """Write the network's input at these (3,) vectors, the goal velocity ``v̂`` (3,) (None:
        0) and, for the conditioned policy, the horizon's goal ``ĝ_N`` (3,) (None: ``goal0``)
        into the buffer and return it (a view, see :attr:`features`); :meth:`forward_filled`
        then evaluates the command."""
        np.subtract(x, x_ref0, out=self._f_tracking)
        np.subtract(x, goal0, out=self._f_goal)
        self._moving = goal_velocity is not None
        if self._moving:
            self._velocity[:] = goal_velocity
            np.subtract(u_ref0, self._velocity, out=self._f_reference)
        else:
            self._f_reference[:] = u_ref0
        if self.tuning is not None:
            self._f_goal_velocity[:] = self._velocity if self._moving else 0.0
            if horizon_goal is None:
                self._f_horizon_goal[:] = self._f_goal
            else:
                np.subtract(x, horizon_goal, out=self._f_horizon_goal)
        return self._features

    def fill_knots(
        self,
        x: np.ndarray,
        x_ref0: np.ndarray,
        u_ref0: np.ndarray,
        goals: np.ndarray,
        dt: float | None,
    ) -> np.ndarray:
        """:meth:`fill` from the flat ``nearest_goal`` vector ``goals`` ((N+1)·3,) of knots
        ``dt`` (s) apart, as the run-time blocks read it: ``v̂`` (:func:`knot_goal_velocity`) and,
        for the conditioned policy, ``ĝ_N`` (:func:`knot_horizon_goal`); ``dt`` None takes the
        goals to be at rest."""
        return self.fill(x, x_ref0, u_ref0, goals[:3], *self._knot_frame(goals, dt))

    def command_knots(
        self,
        x: np.ndarray,
        x_ref0: np.ndarray,
        u_ref0: np.ndarray,
        goals: np.ndarray,
        dt: float | None,
    ) -> np.ndarray:
        """:meth:`command` with ``v̂`` and ``ĝ_N`` read as :meth:`fill_knots` reads them (the
        buffer; copy it to keep it)."""
        return self.command(x, x_ref0, u_ref0, goals[:3], *self._knot_frame(goals, dt))

    def _knot_frame(self, goals: np.ndarray, dt: float | None) -> tuple[Any, Any]:
        """``(v̂, ĝ_N)`` of the flat ``nearest_goal`` vector (None for either where not used)."""
        if dt is None:
            return None, None
        v = knot_goal_velocity(goals, dt)
        return v, None if self.tuning is None else knot_horizon_goal(goals, dt, v)

    def forward_filled(self) -> np.ndarray:
        """The command of the input :meth:`fill` wrote, ``v̂ + π_θ(f)`` (the buffer; copy it to
        keep it)."""
        u = self._forward()
        if self._moving:
            u[:3] += self._velocity
        return u

    def command_yaw(
        self,
        x: np.ndarray,
        x_ref0: np.ndarray,
        u_ref0: np.ndarray,
        goal0: np.ndarray,
        yaw_error: float,
        yaw_rate_ref: float,
        grasp_yaw_error: float,
        goal_velocity: Any = None,
    ) -> np.ndarray:
        """The yaw policy's control ``(u, ω)`` (4,): the position errors as :meth:`command` (in
        the goal's moving frame, ``v̂`` added to ``u``), and ``wrap(ψ − ψ_{d,0})``, ``ω_{d,0}``,
        ``ψ ⊖ ψ_{g*,0}`` (rad, rad/s)."""
        self.fill(x, x_ref0, u_ref0, goal0, goal_velocity)
        f = self._f1
        f[9], f[10], f[11] = yaw_error, yaw_rate_ref, grasp_yaw_error
        return self.forward_filled()


def _relu(h: np.ndarray, out: np.ndarray) -> np.ndarray:
    return np.maximum(h, 0.0, out=out)


# ---------------------------------------------------------------------------------------------
# Files
# ---------------------------------------------------------------------------------------------


SHIPPED_POLICY = Path("policy") / "maples_policy.npz"
"""The shipped policy, relative to :func:`maples_drake.model.robot.models_directory`."""
SHIPPED_YAW_POLICY = Path("policy") / "maples_policy_yaw.npz"
"""The shipped yaw policy (yaw mode), likewise."""
SHIPPED_CONDITIONED_POLICY = Path("policy") / "maples_policy_conditioned.npz"
"""The shipped conditioned policy (goal velocity and tuning inputs), likewise."""


def shipped_policy_path(yaw: bool = False, format: str | None = None) -> Path:
    """``models/policy/maples_policy.npz`` (found by
    :func:`maples_drake.model.robot.models_directory`); with ``yaw``, the yaw policy
    ``models/policy/maples_policy_yaw.npz``; with ``format`` the shipped policy of that format
    (``maples-policy-conditioned-2``: ``models/policy/maples_policy_conditioned.npz``)."""
    if format == CONDITIONED_POLICY_FORMAT:
        return models_directory() / SHIPPED_CONDITIONED_POLICY
    if format == YAW_POLICY_FORMAT:
        yaw = True
    return models_directory() / (SHIPPED_YAW_POLICY if yaw else SHIPPED_POLICY)


def card_path(path: str | Path) -> Path:
    """The JSON card beside a policy file: same stem, ``.json``."""
    return Path(path).with_suffix(".json")


def save_policy(
    path: str | Path, weights: PolicyWeights, card: dict[str, Any] | None = None
) -> Path:
    """Write the weights (``.npz``) and, if given, the card (``.json``) atomically.

    The card gets ``weights_sha256``, the SHA-256 of the written ``.npz``."""
    from maples_drake.base.files import atomic_write_text

    path = save_npz(path, weights.arrays())
    if card is not None:
        card = dict(card, weights_sha256=hashlib.sha256(path.read_bytes()).hexdigest())
        atomic_write_text(card_path(path), json.dumps(card, indent=2, allow_nan=False) + "\n")
    return path


def load_policy(path: str | Path, expected_format: str | None = None) -> PolicyWeights:
    """Read a policy ``.npz`` of any format of :data:`FORMATS` (or of ``expected_format`` only).

    Raises:
        InputError: naming the file and the array when the file is missing, corrupt, truncated,
            not pickle-free, of another format (or not of ``expected_format``), or an array has
            the wrong shape or a non-finite value.
    """
    stated = _file_format(path)
    if stated in RETIRED_FORMATS:
        raise InputError(
            f"policy format {stated!r} is no longer read: {RETIRED_FORMATS[stated]}",
            source=path,
            field="format",
        )
    spec = _SPECS.get(stated, _SPEC)
    arrays = load_npz(path, spec, what="policy")
    name = str(arrays["format"])
    if name not in FORMATS:
        raise InputError(
            f"unknown policy format {name!r} (expected one of {', '.join(map(repr, FORMATS))})",
            source=path,
            field="format",
        )
    expected = format_of_size(np.shape(arrays["W1"])[1], np.shape(arrays["W2"])[0])
    if name != expected:
        raise InputError(
            f"format {name!r} but the arrays of a {expected!r} policy",
            source=path,
            field="format",
        )
    if expected_format is not None and name != expected_format:
        raise InputError(
            f"a {name!r} policy ({FORMATS[name][0]} inputs) where a {expected_format!r} policy"
            f" ({FORMATS[expected_format][0]} inputs) is expected",
            source=path,
            field="format",
        )
    activation = str(arrays["activation"])
    if activation not in ACTIVATIONS:
        raise InputError(
            f"unknown activation {activation!r}; use one of {ACTIVATIONS}",
            source=path,
            field="activation",
        )
    return PolicyWeights(
        W1=arrays["W1"], b1=arrays["b1"], W2=arrays["W2"], b2=arrays["b2"], activation=activation
    )


def _file_format(path: str | Path) -> str | None:
    """The ``format`` array of a policy file (None when it cannot tell: ``load_npz`` then names
    what is wrong with the file)."""
    try:
        with np.load(path, allow_pickle=False) as archive:
            return str(archive["format"])
    except Exception:  # any unreadable file: the position spec's reading reports it
        return None


def _is_yaw_file(path: str | Path) -> bool:
    """Whether ``path`` holds a yaw policy (its ``format`` array says so)."""
    return _file_format(path) == YAW_POLICY_FORMAT


def read_card(path: str | Path) -> dict[str, Any]:
    """The JSON card of a policy file (``{}`` when there is none)."""
    card = card_path(path)
    if not card.is_file():
        return {}
    try:
        return json.loads(card.read_text())
    except (OSError, ValueError) as error:
        raise InputError(f"cannot read the policy card: {error}", source=card) from None


# ---------------------------------------------------------------------------------------------
# Drake's native MultilayerPerceptron
# ---------------------------------------------------------------------------------------------


def to_multilayer_perceptron(weights: PolicyWeights):
    """The same network as Drake's ``MultilayerPerceptron`` system (9 inputs, 3 outputs; the yaw
    policy's 12 and 4, the conditioned policy's 15 and 3).

    A ``MultilayerPerceptron`` keeps its weights in the context's parameters, so this returns the
    system and its parameter vector: ``mlp.SetParameters(context, parameters)`` loads them into
    a context of it (``mlp.GetMyMutableContextFromRoot(root)`` inside a diagram).

    Returns:
        ``(mlp, parameters)``.
    """
    from pydrake.systems.primitives import MultilayerPerceptron, PerceptronActivationType

    kind = {
        "tanh": PerceptronActivationType.kTanh,
        "relu": PerceptronActivationType.kReLU,
    }[weights.activation]
    layers = [weights.input_size, HIDDEN_SIZE, weights.output_size]
    mlp = MultilayerPerceptron(layers=layers, activation_type=kind)
    parameters = np.zeros(mlp.num_parameters())
    mlp.SetWeights(parameters, 0, np.asfortranarray(weights.W1))
    mlp.SetBiases(parameters, 0, weights.b1)
    mlp.SetWeights(parameters, 1, np.asfortranarray(weights.W2))
    mlp.SetBiases(parameters, 1, weights.b2)
    return mlp, parameters
