"""The final safety stage: the scenario's constraints hold whatever the controller commands.

It sits between the controller block and the velocity stage, so it applies to every controller
(MPC, policy, teleop, blending, a live operator). Per control period it sends, instead of the
commanded tool velocity ``u_cmd``, the **closest command to it** (Euclidean) that satisfies
together

- the **speed box** ``|u_k| ≤ u_max`` on each axis (m/s, the scenario's ``constraints.u_max``);
- a **barrier condition** ``∇h(x)ᵀu ≥ −max(h(x), 0) / τ`` for each constraint ``h(x) ≥ 0`` of the
  scenario, at the measured tool position ``x``:

  - every plane ``nᵀx ≥ d`` (the table and ``constraints.planes``, any normal):
    ``h = nᵀx − d``, the clearance in metres;
  - every ellipsoid obstacle ``(o, r)`` of ``constraints.ellipsoids``:
    ``h = ‖diag(1/r̃)(x − o)‖² − 1`` with the semi-axes grown by the margin, ``r̃ = r + m``
    (``safety.obstacle_margin``);

- the **acceleration limit** ``|u_k − u_prev,k| ≤ a_max · period`` on each axis (the command sent
  last period; ``safety.max_acceleration``), *unless* it conflicts with the two above.

That is the quadratic program ``min ‖u − u_cmd‖²`` over ``u ∈ R³`` with those linear constraints.

**Why these barriers.** Outside a constraint (``h > 0``) the tool may approach it only
exponentially, with time constant ``τ`` (``safety.approach_time``); inside (``h < 0``: below the
table, in an obstacle) it may only move out or along. A constant scale of ``h`` changes nothing
(both sides scale), but its shape does: for a sphere of radius ``r`` at distance ``ρ`` from its
centre the quadratic ``h`` allows a radial approach speed of ``(ρ − r)(ρ + r) / (2ρτ)``: exactly the
plane's ``clearance / τ`` at the surface, and up to half that further out (time constant between τ
and 2τ), so the tool slows down a little earlier than with ``h = ρ/r − 1``. We keep the quadratic
(the MPC's constraint, docs/solver.md) because it is **convex**: its linearisation underestimates it, so
for a tool that moves exactly as commanded over one period ``Δt < τ`` (the point-mass model),
``h(x + uΔt) ≥ h(x) + ∇hᵀu Δt ≥ (1 − Δt/τ) h(x) ≥ 0``: the discrete-time closed loop never enters
an obstacle or crosses a plane (a plane's ``h`` is linear: equality). The measured arm lags and
overshoots its command a little; ``obstacle_margin`` covers that (docs/safety.md, 'Margin').

**Acceleration and feasibility.** ``u = 0`` meets the speed box and every barrier (their right
sides are ``≤ 0``), so those constraints can always hold together; only the acceleration limit can
make the program infeasible (a barrier that tightens faster than ``a_max`` allows, or a tool that
slid along an obstacle so that its normal turned). Then the acceleration limit is **dropped** for
that step (counted as ``acceleration_dropped``) and the closest command meeting the speed box and
the barriers is sent: smoothness is never bought with a constraint. Per axis like the speed box,
the acceleration limit keeps the program a QP with a box, so it is solved exactly. Should the
exact solve still find nothing (non-finite tool position or previous command, or a degenerate
set of constraints within rounding), the stage **stops** (``u = 0``, which is safe wherever the
tool is) and counts an ``infeasible_stop``.

**Solve.** Exact, by Goldfarb and Idnani's dual active-set method in a numba-compiled kernel
(:func:`_dual_active_set`). With the identity Hessian the answer is the projection of ``u_cmd``
onto a polyhedron in R³, so at most 3 constraints are active and each step is a closed-form
3-D computation. The kernel first tries the box projection (``clip``: most steps end there, in
about 1.5 µs per call); otherwise the dual method starts from ``u_cmd`` and adds the most violated
constraint (box face, plane or obstacle, rows normalised to unit length) one at a time, dropping
one whose multiplier would turn negative. It ends in a handful of steps at the unique KKT point,
or proves the constraints incompatible (then the acceleration limit is dropped, as above).
Rounding is kept out by a QR factorisation of the active rows (Gram–Schmidt twice) and a final
equality-constrained projection onto the active set (exact there to ~1e-15). Typically 2–5 µs
with constraints active. Why this and not the alternatives: on plain Python floats the old
three-rule function (clip, plane correction, acceleration) already cost ~10 µs per call, and an
active step of this solve has several times its arithmetic; enumerating the
active sets (≤ 3 of 8 rows: up to 92 candidates, all of them to prove infeasibility) measured
50–80 µs compiled; Drake's ``MathematicalProgram`` (Clarabel) costs ~50 µs per solve plus ~250 µs
to build the program each step. The tests check the kernel against OSQP and Clarabel.

**Extras.** A non-finite command (NaN/inf from a failed solve or a broken policy) is replaced by
``u_cmd = 0``: the acceleration limit then makes it a smooth stop (counted). A command beyond
:data:`OUT_OF_RANGE_FACTOR` times the speed limit is counted as out of range (a controller fault
rather than an ordinary saturation) and limited like any other.

Joint speed and position limits are enforced after this stage by the differential-IK velocity
stage. Counters of each kind of intervention are on the ``safety_counts`` port (indices
:data:`COUNT_NAMES`); a constraint counts as having acted when it moved the command by more than
:data:`ACTED_TOLERANCE` (its KKT multiplier, in m/s). A log line (logger ``maples_drake.safety``)
reports each fault as it starts and ends.

**Yaw mode** (``omega_max`` given; :mod:`maples_drake.base.yaw`). The yaw-rate command ω about W z
has its own rule, beside the QP above and independent of it (:func:`safe_yaw_rate`): it is
clipped to the box ``|ω| ≤ ω_max`` (the scenario's ``yaw.omega_max``) and to its acceleration
limit ``|ω − ω_prev| ≤ a_ψ · period`` (``yaw.max_angular_acceleration``; ω_prev the yaw rate sent
last period, always within the box, so the two never conflict); a non-finite ω is replaced by 0,
which the acceleration limit makes a smooth stop. Counters on ``yaw_safety_counts``
(:data:`YAW_COUNT_NAMES`); a non-finite yaw rate is logged when it starts and ends.

.. pydrake_system::
    name: SafetyStage
    input_ports:
    - tool_velocity_command
    - tool_position
    - tool_yaw_rate_command (yaw mode)
    output_ports:
    - safe_velocity_command
    - sent_velocity_command
    - safety_counts
    - safe_yaw_rate_command (yaw mode)
    - sent_yaw_rate_command (yaw mode)
    - yaw_safety_counts (yaw mode)

``safe_velocity_command`` is direct feedthrough (the velocity stage reads it at its update, no
added delay); ``sent_velocity_command`` holds what was sent at the last update, for logs. The rule
runs once per step and Context: both the output and the update read one cache entry, whose
prerequisites are the two inputs and the last sent command. The yaw outputs work the same way
(``safe_yaw_rate_command`` direct feedthrough, ``sent_yaw_rate_command`` the logged value); the
yaw rule is a handful of float operations, evaluated where it is needed.
"""

from __future__ import annotations

import functools
import logging
import math
from typing import NamedTuple

import numba
import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import (
    BasicVector,
    Context,
    DiscreteValues,
    LeafSystem,
    ValueProducer,
)

LOG = logging.getLogger("maples_drake.safety")

#: Indices of ``safety_counts``: steps with a non-finite command, the speed box active, a plane
#: barrier active, the acceleration limit active, a command out of range (beyond
#: OUT_OF_RANGE_FACTOR times the speed limit), an obstacle barrier active, the acceleration
#: limit dropped because it conflicted with the speed box and barriers, and a stop because no
#: command could be found (non-finite position).
(
    NONFINITE,
    SPEED,
    PLANE,
    ACCELERATION,
    OUT_OF_RANGE,
    OBSTACLE,
    ACCELERATION_DROPPED,
    INFEASIBLE,
) = range(8)
OUT_OF_RANGE_FACTOR = 4.0
COUNT_NAMES = (
    "nonfinite_command",
    "speed_limited",
    "plane_limited",
    "acceleration_limited",
    "out_of_range_command",
    "obstacle_limited",
    "acceleration_dropped",
    "infeasible_stop",
)
#: Indices of ``yaw_safety_counts`` (yaw mode): steps with a non-finite yaw-rate command, the
#: yaw-rate box active, the yaw acceleration limit active.
YAW_NONFINITE, YAW_RATE, YAW_ACCELERATION = range(3)
YAW_COUNT_NAMES = ("nonfinite_yaw_rate", "yaw_rate_limited", "yaw_acceleration_limited")
TOLERANCE = 1e-11
"""Largest violation of a (unit-row) constraint counted as met, and most negative multiplier the
final polish may leave, m/s."""
ACTED_TOLERANCE = 1e-6
"""A constraint counts as having acted when its multiplier exceeds this, m/s: an MPC that meets
the speed box to its solver tolerance does not count as limited."""
_MIN_PIVOT = 1e-7
"""A constraint whose unit row has less than this outside the span of the active rows counts as
dependent on them (no primal step towards it)."""
_MAX_STEPS = 100
"""Steps of the dual active-set method before giving up (it terminates in a handful: each full
step adds a constraint, each partial step drops one, at most 3 are active)."""


class SafetyLimits(NamedTuple):
    """The constant data of the rule, prepared once (:func:`safety_limits`)."""

    plane_normals: np.ndarray
    """(K, 3) unit normals n of the planes ``nᵀx ≥ d``."""
    plane_offsets: np.ndarray
    """(K,) offsets d of the unit normals, m."""
    ellipsoid_centers: np.ndarray
    """(E, 3) obstacle centres o, m."""
    inverse_radii_squared: np.ndarray
    """(E, 3) ``1 / (r + margin)²`` per semi-axis, 1/m²."""
    u_max: float
    """Per-axis speed limit, m/s (``inf``: none)."""
    approach_time: float
    """τ, s."""
    step_limit: float
    """``a_max · period``: largest change of each axis per step, m/s (``inf``: none)."""


def safety_limits(
    *,
    u_max: float | None,
    plane_normals: np.ndarray,
    plane_offsets: np.ndarray,
    approach_time: float,
    max_acceleration: float | None,
    period: float,
    ellipsoid_centers: np.ndarray | None = None,
    ellipsoid_radii: np.ndarray | None = None,
    obstacle_margin: float = 0.0,
) -> SafetyLimits:
    """Checks and prepares the rule's data.

    Args:
        u_max: per-axis speed limit (m/s) or None. plane_normals: (K, 3) normals (any length,
            not zero) of the half-spaces ``nᵀx ≥ d``; plane_offsets: (K,) d (m).
        approach_time: τ (s), larger than ``period``. max_acceleration: a_max (m/s²) or None.
        period: control period (s). ellipsoid_centers: (E, 3) m; ellipsoid_radii: (E, 3)
            positive semi-axes, m. obstacle_margin: added to every semi-axis in the barrier, m.

    Raises:
        ValueError: naming the argument that is out of range.
    """
    normals = np.array(plane_normals, dtype=float).reshape(-1, 3)
    offsets = np.array(plane_offsets, dtype=float).reshape(-1)
    if len(offsets) != len(normals):
        raise ValueError(f"safety: {len(normals)} plane normals but {len(offsets)} offsets")
    lengths = np.linalg.norm(normals, axis=1)
    if not np.all(lengths > 0.0) or not np.all(np.isfinite(normals)):
        raise ValueError("safety: plane normals must be finite and not zero")
    centers = np.zeros((0, 3)) if ellipsoid_centers is None else ellipsoid_centers
    centers = np.array(centers, dtype=float).reshape(-1, 3)
    radii = np.zeros((0, 3)) if ellipsoid_radii is None else ellipsoid_radii
    radii = np.array(radii, dtype=float).reshape(-1, 3)
    if radii.shape != centers.shape:
        raise ValueError(f"safety: {len(centers)} ellipsoid centres but {len(radii)} radii")
    if not np.all(radii > 0.0) or not np.all(np.isfinite(centers)):
        raise ValueError("safety: ellipsoid radii must be positive and centres finite")
    if not (math.isfinite(obstacle_margin) and obstacle_margin >= 0.0):
        raise ValueError(f"safety: obstacle_margin must be >= 0, got {obstacle_margin}")
    if u_max is not None and not u_max > 0.0:
        raise ValueError(f"safety: u_max must be positive or None, got {u_max}")
    if not period > 0.0:
        raise ValueError(f"safety: period must be positive, got {period}")
    if not approach_time > period:
        raise ValueError(
            f"safety: approach_time ({approach_time} s) must exceed the period ({period} s), "
            "or a barrier can be crossed within one step"
        )
    if max_acceleration is not None and not max_acceleration > 0.0:
        raise ValueError(f"safety: max_acceleration must be positive, got {max_acceleration}")
    return SafetyLimits(
        plane_normals=np.ascontiguousarray(normals / lengths[:, None]),
        plane_offsets=np.ascontiguousarray(offsets / lengths),
        ellipsoid_centers=np.ascontiguousarray(centers),
        inverse_radii_squared=np.ascontiguousarray(1.0 / (radii + float(obstacle_margin)) ** 2),
        u_max=math.inf if u_max is None else float(u_max),
        approach_time=float(approach_time),
        step_limit=math.inf if max_acceleration is None else float(max_acceleration * period),
    )


def safe_command(
    u_cmd: np.ndarray,
    u_prev: np.ndarray,
    x: np.ndarray,
    *,
    u_max: float | None,
    plane_normals: np.ndarray,
    plane_offsets: np.ndarray,
    approach_time: float,
    max_acceleration: float | None,
    period: float,
    ellipsoid_centers: np.ndarray | None = None,
    ellipsoid_radii: np.ndarray | None = None,
    obstacle_margin: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """The rule of the module docstring as a pure function.

    Args:
        u_cmd: (3,) commanded tool velocity (m/s). u_prev: (3,) command sent last period.
        x: (3,) measured tool position (m). The rest: as :func:`safety_limits`.

    Returns:
        The safe command (3,) and which rules acted, an array of 0/1 in ``COUNT_NAMES`` order.
    """
    limits = safety_limits(
        u_max=u_max,
        plane_normals=plane_normals,
        plane_offsets=plane_offsets,
        approach_time=approach_time,
        max_acceleration=max_acceleration,
        period=period,
        ellipsoid_centers=ellipsoid_centers,
        ellipsoid_radii=ellipsoid_radii,
        obstacle_margin=obstacle_margin,
    )
    result = apply_limits(limits, u_cmd, u_prev, x)
    return result[:3].copy(), result[3:].copy()


def safe_yaw_rate(
    omega_cmd: float, omega_prev: float, *, omega_max: float, step_limit: float
) -> tuple[float, tuple[float, float, float]]:
    """The yaw rule of the module docstring as a pure function (Python floats).

    Args:
        omega_cmd: commanded yaw rate ω (rad/s). omega_prev: the yaw rate sent last period.
        omega_max: the box ω_max > 0 (rad/s). step_limit: ``a_ψ · period``, the largest change
            per step (rad/s; ``inf`` for none).

    Returns:
        The safe yaw rate and which rules acted, 0/1 in :data:`YAW_COUNT_NAMES` order.
    """
    nonfinite = 0.0
    if not math.isfinite(omega_cmd):
        omega_cmd, nonfinite = 0.0, 1.0
    if not math.isfinite(omega_prev):
        omega_prev = 0.0
    lower, lower_kind = -omega_max, YAW_RATE
    upper, upper_kind = omega_max, YAW_RATE
    if omega_prev - step_limit > lower:
        lower, lower_kind = omega_prev - step_limit, YAW_ACCELERATION
    if omega_prev + step_limit < upper:
        upper, upper_kind = omega_prev + step_limit, YAW_ACCELERATION
    if lower > upper:  # only a previous rate outside the box: the box alone
        lower, lower_kind, upper, upper_kind = -omega_max, YAW_RATE, omega_max, YAW_RATE
    acted = [nonfinite, 0.0, 0.0]
    omega = omega_cmd
    if omega_cmd < lower:
        omega = lower
        if lower - omega_cmd > ACTED_TOLERANCE:
            acted[lower_kind] = 1.0
    elif omega_cmd > upper:
        omega = upper
        if omega_cmd - upper > ACTED_TOLERANCE:
            acted[upper_kind] = 1.0
    return omega, (acted[0], acted[1], acted[2])


def apply_limits(
    limits: SafetyLimits, u_cmd: np.ndarray, u_prev: np.ndarray, x: np.ndarray
) -> np.ndarray:
    """:func:`safe_command` with prepared limits: ``(3 + C,)``, the command then the flags."""
    result = np.empty(3 + len(COUNT_NAMES))
    _load_kernel()
    _safe_command_kernel(
        np.asarray(u_cmd, dtype=float),
        np.asarray(u_prev, dtype=float),
        np.asarray(x, dtype=float),
        *limits,
        result,
    )
    return result


@functools.cache
def _load_kernel() -> None:
    """Compiles (or loads from numba's cache) the kernel for the argument types of the system
    (the last sent command is read-only Context state) and of :func:`safe_command`, once per
    process, when the first stage is built rather than inside the first simulated step."""
    limits = safety_limits(
        u_max=0.5, plane_normals=np.eye(3)[2:], plane_offsets=[0.0], approach_time=0.1,
        max_acceleration=5.0, period=0.02,
    )  # fmt: skip
    state = np.zeros(3)
    state.setflags(write=False)
    for previous in (np.zeros(3), state):
        _safe_command_kernel(
            np.zeros(3), previous, np.ones(3), *limits, np.empty(3 + len(COUNT_NAMES))
        )


# ---------------------------------------------------------------------------------------------
# The compiled rule
# ---------------------------------------------------------------------------------------------

#: numpy's error model: a division by zero gives inf/nan (caught below) instead of raising.
_jit = numba.njit(cache=True, nogil=True, error_model="numpy")


@_jit
def _safe_command_kernel(
    u_cmd,
    u_prev,
    x,
    plane_normals,
    plane_offsets,
    ellipsoid_centers,
    inverse_radii_squared,
    u_max,
    approach_time,
    step_limit,
    result,
):  # pragma: no cover - compiled
    """Writes ``[u (3); acted flags (C)]`` into ``result``: the module docstring's rule."""
    acted = result[3:]
    acted[:] = 0.0
    u = result[:3]
    c = np.empty(3)  # the target of the projection
    finite = True
    for k in range(3):
        finite = finite and math.isfinite(u_cmd[k])
    if finite:
        largest = 0.0
        for k in range(3):
            c[k] = u_cmd[k]
            largest = max(largest, abs(c[k]))
        if largest > OUT_OF_RANGE_FACTOR * u_max:
            acted[OUT_OF_RANGE] = 1.0
    else:
        c[:] = 0.0  # stop; the acceleration limit makes it smooth
        acted[NONFINITE] = 1.0
    data_ok = True
    for k in range(3):
        data_ok = data_ok and math.isfinite(x[k]) and math.isfinite(u_prev[k])
    if not data_ok:  # no constraint can be evaluated: stop, which is safe anywhere
        u[:] = 0.0
        acted[INFEASIBLE] = 1.0
        return

    # Halfspace rows aᵀu ≥ b (unit a): the barriers, after up to 6 rows of the box.
    K, E = plane_normals.shape[0], ellipsoid_centers.shape[0]
    rows = np.empty((6 + K + E, 3))
    bounds = np.empty(6 + K + E)
    kinds = np.empty(6 + K + E, dtype=np.int64)
    barriers = 0
    for i in range(K):
        n = plane_normals[i]
        clearance = n[0] * x[0] + n[1] * x[1] + n[2] * x[2] - plane_offsets[i]
        rows[6 + barriers] = n
        bounds[6 + barriers] = -max(clearance, 0.0) / approach_time
        kinds[6 + barriers] = PLANE
        barriers += 1
    for i in range(E):
        h = -1.0
        g = np.empty(3)  # ∇h
        for k in range(3):
            delta = x[k] - ellipsoid_centers[i, k]
            h += delta * delta * inverse_radii_squared[i, k]
            g[k] = 2.0 * delta * inverse_radii_squared[i, k]
        norm = math.sqrt(g[0] * g[0] + g[1] * g[1] + g[2] * g[2])
        if norm == 0.0:  # at the centre: ∇hᵀu ≥ 0 holds for every u
            continue
        rows[6 + barriers] = g / norm
        bounds[6 + barriers] = -max(h, 0.0) / approach_time / norm
        kinds[6 + barriers] = OBSTACLE
        barriers += 1

    lower, upper = np.empty(3), np.empty(3)
    lower_kind = np.empty(3, dtype=np.int64)
    upper_kind = np.empty(3, dtype=np.int64)
    box_ok = True
    for k in range(3):
        lower[k], lower_kind[k] = -u_max, SPEED
        upper[k], upper_kind[k] = u_max, SPEED
        if u_prev[k] - step_limit > lower[k]:
            lower[k], lower_kind[k] = u_prev[k] - step_limit, ACCELERATION
        if u_prev[k] + step_limit < upper[k]:
            upper[k], upper_kind[k] = u_prev[k] + step_limit, ACCELERATION
        box_ok = box_ok and lower[k] <= upper[k]
    if box_ok and _project(c, lower, upper, lower_kind, upper_kind, rows, bounds, kinds,
                           barriers, u, acted):  # fmt: skip
        return
    # The acceleration limit conflicts with the speed box and barriers: drop it (_project left
    # ``acted`` as it was).
    acted[ACCELERATION_DROPPED] = 1.0
    for k in range(3):
        lower[k], lower_kind[k] = -u_max, SPEED
        upper[k], upper_kind[k] = u_max, SPEED
    if _project(c, lower, upper, lower_kind, upper_kind, rows, bounds, kinds, barriers, u, acted):
        return
    u[:] = 0.0  # safe wherever the tool is
    acted[INFEASIBLE] = 1.0


@_jit
def _project(
    c, lower, upper, lower_kind, upper_kind, rows, bounds, kinds, barriers, u, acted
):  # pragma: no cover - compiled
    """Projects ``c`` onto ``{lower ≤ u ≤ upper, rows[6 + i]ᵀu ≥ bounds[6 + i] (i < barriers)}``.

    Writes the solution into ``u`` and sets ``acted[kind] = 1`` for every constraint whose
    multiplier exceeds ACTED_TOLERANCE; returns False (``u``, ``acted`` untouched) when the
    constraints cannot all hold (to TOLERANCE).
    """
    # 1. The box projection: the solution whenever it meets the barriers too.
    p = np.empty(3)
    for k in range(3):
        p[k] = min(max(c[k], lower[k]), upper[k])
    if _feasible(p, lower, upper, rows, bounds, barriers):
        for k in range(3):
            if lower[k] - c[k] > ACTED_TOLERANCE:
                acted[lower_kind[k]] = 1.0
            if c[k] - upper[k] > ACTED_TOLERANCE:
                acted[upper_kind[k]] = 1.0
        u[:] = p
        return True

    # 2. The finite box faces and the barriers, by the dual active-set method.
    count = 0
    index = np.empty(6 + barriers, dtype=np.int64)  # row of each candidate in rows/bounds
    for k in range(3):
        if math.isfinite(lower[k]):
            rows[count] = 0.0
            rows[count, k] = 1.0
            bounds[count] = lower[k]
            kinds[count] = lower_kind[k]
            index[count] = count
            count += 1
        if math.isfinite(upper[k]):
            rows[count] = 0.0
            rows[count, k] = -1.0
            bounds[count] = -upper[k]
            kinds[count] = upper_kind[k]
            index[count] = count
            count += 1
    for i in range(barriers):
        index[count] = 6 + i
        count += 1
    active = np.zeros(3, dtype=np.int64)
    lam = np.empty(3)
    size = _dual_active_set(c, rows, bounds, index, count, p, active, lam)
    if size < 0:
        return False
    # Polish: the equality-constrained projection onto the final active set (exact there).
    Q, R = np.empty((3, 3)), np.empty((3, 3))
    q, mu = np.empty(3), np.zeros(3)
    if _qr(rows, active, size, Q, R) and _project_onto(c, rows, bounds, active, size, Q, R, q, mu):
        if min(mu[0], mu[1], mu[2]) >= -TOLERANCE and _feasible_rows(q, rows, bounds, index, count):
            p[:] = q
            lam[:size] = mu[:size]
    if not (math.isfinite(p[0]) and math.isfinite(p[1]) and math.isfinite(p[2])):
        return False  # (a NaN compares as feasible)
    u[:] = p
    for j in range(size):
        if lam[j] > ACTED_TOLERANCE:
            acted[kinds[active[j]]] = 1.0
    return True


@_jit
def _dual_active_set(c, rows, bounds, index, count, x, active, lam):  # pragma: no cover
    """Goldfarb & Idnani's dual active-set method (Math. Programming 27, 1983) for
    ``min ½‖x − c‖²`` subject to ``rows[j]ᵀx ≥ bounds[j]`` for the unit rows ``j = index[:count]``.

    From the unconstrained minimum ``x = c`` it adds the most violated constraint ``n``, moving
    ``x`` along ``z``, the part of ``n`` orthogonal to the active rows ``N``, while their
    multipliers move by ``−r`` (``Nᵀr`` = the rest of ``n``), and drops an active constraint
    whose multiplier would turn negative (a partial step). Every iterate is dual feasible, so the
    first primal-feasible one is the solution; a violated constraint that can be neither reached
    (``z = 0``) nor freed by dropping one (no ``r_i > 0``) proves the set empty. ``z`` and ``r``
    come from a QR factorisation of the (at most 3) active rows, recomputed at each step (Gram–
    Schmidt twice, so that nearly parallel rows, e.g. a barrier almost opposite a box face, keep
    ``z`` accurate).

    Writes ``x`` and the active rows and their multipliers into ``active[:size]``,
    ``lam[:size]``; returns ``size``, or -1 when the constraints cannot all hold (to TOLERANCE).
    """
    for k in range(3):
        x[k] = c[k]
    size = 0
    Q, R = np.empty((3, 3)), np.empty((3, 3))
    d, r, z = np.empty(3), np.empty(3), np.empty(3)
    steps = 0
    while True:
        # The most violated constraint that is not active.
        p, worst = -1, -TOLERANCE
        for j in range(count):
            row = index[j]
            if (
                (size > 0 and active[0] == row)
                or (size > 1 and active[1] == row)
                or (size > 2 and active[2] == row)
            ):
                continue
            a = rows[row]
            s = a[0] * x[0] + a[1] * x[1] + a[2] * x[2] - bounds[row]
            if s < worst:
                p, worst = row, s
        if p < 0:
            return size
        lam_p = 0.0
        n = rows[p]
        while True:
            steps += 1
            if steps > _MAX_STEPS or not _qr(rows, active, size, Q, R):
                return -1  # neither happens in exact arithmetic: finite, independent rows
            # d = Qᵀn, z = n − Q d (twice), r = R⁻¹ d: n = z + Nᵀr.
            for k in range(3):
                z[k] = n[k]
            for i in range(size):
                d[i] = 0.0
            for _ in range(2):
                for i in range(size):
                    e = Q[0, i] * z[0] + Q[1, i] * z[1] + Q[2, i] * z[2]
                    d[i] += e
                    for k in range(3):
                        z[k] -= e * Q[k, i]
            for i in range(size - 1, -1, -1):
                total = d[i]
                for j in range(i + 1, size):
                    total -= R[i, j] * r[j]
                r[i] = total / R[i, i]
            zz = z[0] * z[0] + z[1] * z[1] + z[2] * z[2]
            # Partial step: the largest before an active multiplier reaches 0.
            t1, drop = math.inf, -1
            for i in range(size):
                if r[i] > 0.0 and lam[i] / r[i] < t1:
                    t1, drop = lam[i] / r[i], i
            # Full step: to the constraint (none when n is in the span of the active rows).
            t2 = math.inf
            if zz > _MIN_PIVOT * _MIN_PIVOT:
                t2 = -(n[0] * x[0] + n[1] * x[1] + n[2] * x[2] - bounds[p]) / zz
            if t1 == math.inf and t2 == math.inf:
                return -1  # infeasible
            t = min(t1, t2)
            if t2 < math.inf:
                for k in range(3):
                    x[k] += t * z[k]
            for i in range(size):
                lam[i] -= t * r[i]
            lam_p += t
            if t2 <= t1:  # the constraint is reached: add it
                active[size] = p
                lam[size] = lam_p
                size += 1
                break
            for i in range(drop, size - 1):  # a multiplier reached 0: drop its constraint
                active[i] = active[i + 1]
                lam[i] = lam[i + 1]
            size -= 1


@_jit
def _qr(rows, active, size, Q, R):  # pragma: no cover - compiled
    """``[rows[active[0]], …]ᵀ = Q R`` for the first ``size`` active rows (columns of ``Q``
    orthonormal, ``R`` upper triangular), by Gram–Schmidt applied twice; False when a row has
    less than _MIN_PIVOT outside the span of the ones before it."""
    for j in range(size):
        a = rows[active[j]]
        v0, v1, v2 = a[0], a[1], a[2]
        for i in range(j):
            R[i, j] = 0.0
        for _ in range(2):
            for i in range(j):
                e = Q[0, i] * v0 + Q[1, i] * v1 + Q[2, i] * v2
                R[i, j] += e
                v0 -= e * Q[0, i]
                v1 -= e * Q[1, i]
                v2 -= e * Q[2, i]
        norm = math.sqrt(v0 * v0 + v1 * v1 + v2 * v2)
        if norm < _MIN_PIVOT:
            return False
        R[j, j] = norm
        for i in range(j + 1, 3):
            R[i, j] = 0.0
        Q[0, j], Q[1, j], Q[2, j] = v0 / norm, v1 / norm, v2 / norm
    return True


@_jit
def _project_onto(c, rows, bounds, active, size, Q, R, p, lam):  # pragma: no cover - compiled
    """The projection ``p`` of ``c`` onto ``{Np = b}`` for the active rows ``N = (QR)ᵀ`` and its
    multipliers ``lam`` (``p = c + Nᵀlam``): with ``w = R⁻ᵀb``, ``p = c − QQᵀc + Qw`` and
    ``R lam = w − Qᵀc``. Returns True."""
    w = np.empty(3)
    for i in range(size):  # forward substitution: Rᵀw = b
        total = bounds[active[i]]
        for j in range(i):
            total -= R[j, i] * w[j]
        w[i] = total / R[i, i]
    for k in range(3):
        p[k] = c[k]
    for i in range(size):
        e = Q[0, i] * c[0] + Q[1, i] * c[1] + Q[2, i] * c[2]
        w[i] -= e  # now w − Qᵀc
        for k in range(3):
            p[k] += w[i] * Q[k, i]
    for i in range(size - 1, -1, -1):  # back substitution: R lam = w − Qᵀc
        total = w[i]
        for j in range(i + 1, size):
            total -= R[i, j] * lam[j]
        lam[i] = total / R[i, i]
    return True


@_jit
def _feasible(p, lower, upper, rows, bounds, barriers):  # pragma: no cover - compiled
    """Whether ``p`` meets the box and the barrier rows ``6 .. 6 + barriers`` (to TOLERANCE)."""
    for k in range(3):
        if p[k] < lower[k] - TOLERANCE or p[k] > upper[k] + TOLERANCE:
            return False
    for i in range(6, 6 + barriers):
        a = rows[i]
        if a[0] * p[0] + a[1] * p[1] + a[2] * p[2] < bounds[i] - TOLERANCE:
            return False
    return True


@_jit
def _feasible_rows(p, rows, bounds, index, count):  # pragma: no cover - compiled
    """Whether ``p`` meets the rows ``index[:count]`` (to TOLERANCE)."""
    for j in range(count):
        a = rows[index[j]]
        if a[0] * p[0] + a[1] * p[1] + a[2] * p[2] < bounds[index[j]] - TOLERANCE:
            return False
    return True


# ---------------------------------------------------------------------------------------------
# The system
# ---------------------------------------------------------------------------------------------


class SafetyStage(LeafSystem):
    """See the module docstring. Direct feedthrough from the command (no added delay); the last
    sent command lives in the discrete state for the acceleration limit."""

    def __init__(
        self,
        *,
        period: float,
        u_max: float | None,
        plane_normals: np.ndarray,
        plane_offsets: np.ndarray,
        ellipsoid_centers: np.ndarray | None = None,
        ellipsoid_radii: np.ndarray | None = None,
        approach_time: float = 0.1,
        max_acceleration: float = 5.0,
        obstacle_margin: float = 0.0,
        omega_max: float | None = None,
        max_angular_acceleration: float | None = None,
    ):
        """
        Args:
            period: control period (s). u_max: per-axis tool speed limit (m/s) or None.
            plane_normals: (K, 3) normals of the half-spaces ``nᵀx ≥ d``; plane_offsets: (K,), m.
            ellipsoid_centers: (E, 3) obstacle centres o, m; ellipsoid_radii: (E, 3) semi-axes r,
                m (none when None).
            approach_time: τ of the exponential approach to a constraint (s), > period.
            max_acceleration: a_max of each axis of the commanded tool velocity (m/s²).
            obstacle_margin: grows every obstacle's semi-axes in the barrier, m.
            omega_max: the yaw-rate box ω_max (rad/s); given, the stage is in yaw mode (module
                docstring). None: position only, no yaw ports.
            max_angular_acceleration: a_ψ of the yaw-rate command (rad/s²), or None for none.
        """
        super().__init__()
        self._limits = safety_limits(
            u_max=u_max,
            plane_normals=plane_normals,
            plane_offsets=plane_offsets,
            approach_time=approach_time,
            max_acceleration=max_acceleration,
            period=period,
            ellipsoid_centers=ellipsoid_centers,
            ellipsoid_radii=ellipsoid_radii,
            obstacle_margin=obstacle_margin,
        )
        self._command = self.DeclareVectorInputPort("tool_velocity_command", 3)
        self._position = self.DeclareVectorInputPort("tool_position", 3)
        C = len(COUNT_NAMES)
        self._sent = self.DeclareDiscreteState(3)  # the command sent this period
        self._counts = self.DeclareDiscreteState(C)
        self._flags = self.DeclareDiscreteState(2)  # a fault going on: [non-finite, out of range]
        # [u (3); acted (C)] of this Context's inputs and last sent command.
        self._rule = self.DeclareCacheEntry(
            "safe command and the rules that acted",
            ValueProducer(
                allocate=lambda: AbstractValue.Make(np.zeros(3 + C)), calc=self._calc_rule
            ),
            {
                self._command.ticket(),
                self._position.ticket(),
                self.discrete_state_ticket(self._sent),
            },
        )
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._update)
        self.DeclareVectorOutputPort(
            "safe_velocity_command",
            3,
            self._calc_command,
            prerequisites_of_calc={self._rule.ticket()},
        )
        self.DeclareStateOutputPort("sent_velocity_command", self._sent)
        self.DeclareStateOutputPort("safety_counts", self._counts)
        _load_kernel()
        self._yaw_rate = None
        if omega_max is not None:
            self._declare_yaw(period, omega_max, max_angular_acceleration)

    def _declare_yaw(
        self, period: float, omega_max: float, max_angular_acceleration: float | None
    ) -> None:
        """The yaw mode's ports and state (module docstring)."""
        if not omega_max > 0.0:
            raise ValueError(f"safety: omega_max must be positive, got {omega_max}")
        if max_angular_acceleration is not None and not max_angular_acceleration > 0.0:
            raise ValueError(
                f"safety: max_angular_acceleration must be positive, got {max_angular_acceleration}"
            )
        self._omega_max = float(omega_max)
        self._yaw_step_limit = (
            math.inf if max_angular_acceleration is None else max_angular_acceleration * period
        )
        self._yaw_rate = self.DeclareVectorInputPort("tool_yaw_rate_command", 1)
        self._sent_yaw = self.DeclareDiscreteState(1)
        self._yaw_counts = self.DeclareDiscreteState(len(YAW_COUNT_NAMES))
        self._yaw_fault = self.DeclareDiscreteState(1)  # a non-finite yaw rate going on
        self.DeclareVectorOutputPort(
            "safe_yaw_rate_command",
            1,
            self._calc_yaw_rate,
            prerequisites_of_calc={
                self._yaw_rate.ticket(),
                self.discrete_state_ticket(self._sent_yaw),
            },
        )
        self.DeclareStateOutputPort("sent_yaw_rate_command", self._sent_yaw)
        self.DeclareStateOutputPort("yaw_safety_counts", self._yaw_counts)

    def _yaw_rule(self, context: Context) -> tuple[float, tuple[float, float, float]]:
        return safe_yaw_rate(
            float(self._yaw_rate.Eval(context)[0]),
            float(context.get_discrete_state(self._sent_yaw).get_value()[0]),
            omega_max=self._omega_max,
            step_limit=self._yaw_step_limit,
        )

    def _calc_yaw_rate(self, context: Context, output: BasicVector) -> None:
        output.SetAtIndex(0, self._yaw_rule(context)[0])

    def _update_yaw(self, context: Context, discrete_state: DiscreteValues) -> None:
        omega, acted = self._yaw_rule(context)
        was = context.get_discrete_state(self._yaw_fault).get_value()[0]
        if acted[YAW_NONFINITE] != was:
            t = context.get_time()
            if acted[YAW_NONFINITE]:
                LOG.warning("t = %.2f s: non-finite yaw-rate command; stopping the turn", t)
            else:
                LOG.warning("t = %.2f s: non-finite yaw-rate command ended; resuming", t)
            discrete_state.set_value(self._yaw_fault, [acted[YAW_NONFINITE]])
        discrete_state.set_value(self._sent_yaw, [omega])
        if any(acted):
            counts = context.get_discrete_state(self._yaw_counts).get_value()
            discrete_state.set_value(self._yaw_counts, counts + np.array(acted))

    @property
    def limits(self) -> SafetyLimits:
        """The prepared constant data of the rule."""
        return self._limits

    def _calc_rule(self, context: Context, value: AbstractValue) -> None:
        _safe_command_kernel(
            self._command.Eval(context),
            context.get_discrete_state(self._sent).get_value(),
            self._position.Eval(context),
            *self._limits,
            value.get_mutable_value(),
        )

    def _calc_command(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(self._rule.Eval(context)[:3])

    def _update(self, context: Context, discrete_state: DiscreteValues) -> None:
        """Records the command that the velocity stage takes at this same instant (both see the
        pre-update state), with the interventions it needed."""
        result = self._rule.Eval(context)
        acted = result[3:]
        faults = (acted[NONFINITE], acted[OUT_OF_RANGE])
        was = context.get_discrete_state(self._flags).get_value()
        if faults[0] != was[0] or faults[1] != was[1]:
            t = context.get_time()
            for kind, now, before in zip(("non-finite", "out-of-range"), faults, was, strict=True):
                if now and not before:
                    LOG.warning("t = %.2f s: %s command; limiting it", t, kind)
                elif before and not now:
                    LOG.warning("t = %.2f s: %s command ended; resuming", t, kind)
            discrete_state.set_value(self._flags, faults)
        discrete_state.set_value(self._sent, result[:3])
        if acted.any():
            counts = context.get_discrete_state(self._counts).get_value()
            discrete_state.set_value(self._counts, counts + acted)
        if self._yaw_rate is not None:
            self._update_yaw(context, discrete_state)
