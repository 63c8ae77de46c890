"""Yaw about the vertical: the conventions, wrapping, and the difference to a goal's grasp yaws.

Pure math (numpy and Python floats; nothing here imports Drake). The conventions, fixed once for
the whole package, as docs/solver.md, 'Symbols and conventions', fixes those of position:

- **Yaw** ``ψ`` (rad) is a rotation about W's z axis (up), right-handed: positive is
  counter-clockwise seen from above. The robot's yaw is that of its tool frame T *relative to the
  arm's home tool orientation* ``R_WT,home`` (pointing down for the shipped arms): a tool turned
  by ψ about W z from home has ``R_WT = R_z(ψ) R_WT,home``, and ψ = 0 is the home orientation.
  For any orientation ψ is the *twist* about W z of ``R = R_WT R_WT,homeᵀ`` (its swing-twist
  decomposition): ``ψ = atan2(R₁₀ − R₀₁, R₀₀ + R₁₁)`` (= ``2 atan2(q_z, q_w)`` of R's
  quaternion), in (−π, π] (:func:`tool_yaw`). For a tool pointing down, as the velocity stage
  keeps it, ``R`` *is* ``R_z(ψ)``: ψ is the angle by which the tool's x axis has turned about W z
  from where it points at home.
- ``wrap(a)`` ∈ (−π, π] is ``a − 2πk`` for the integer k that puts it there (:func:`wrap`).
- A goal has a **grasp yaw** ``ψ_g`` (the tool yaw, in the convention above, at which the gripper
  is lined up with the block) and an **n-fold symmetry** ``n ≥ 1``: its grasp yaws are
  ``ψ_g + k·2π/n``, k ∈ Z (n = 4 for a cube grasped from the top, 2 for a parallel gripper on a
  rectangular block, 1 when only one yaw will do).
- ``ψ ⊖ ψ_g`` (n-fold) is the signed difference from the *nearest* grasp yaw:
  ``ψ − (ψ_g + 2πk*/n)`` for the k* that minimises its magnitude, in (−π/n, π/n]
  (:func:`grasp_yaw_error`); for n = 1 it is ``wrap(ψ − ψ_g)``.
- **Unwrapping** a sequence of wrapped measurements ``z_k`` gives ``z_k + 2π m_k`` with the integer
  turn count ``m_k`` chosen so that consecutive unwrapped values differ by at most π (as numpy's
  ``unwrap``; :func:`unwrap`): a yaw that turns past ±π keeps growing instead of jumping by 2π.
- Angles in scenario files are in degrees (names end in ``_deg``); everything inside the package
  is in radians (rad, rad/s).
"""

from __future__ import annotations

import math

import numpy as np

TWO_PI = 2.0 * math.pi


def wrap(angle: float | np.ndarray) -> float | np.ndarray:
    """``angle`` (rad, scalar or array) wrapped to (−π, π]: ``angle − 2πk`` for an integer k."""
    return _wrap_to(angle, math.pi, TWO_PI)


def grasp_yaw_error(
    yaw: float | np.ndarray, grasp_yaw: float | np.ndarray, symmetry: int | float | np.ndarray
) -> float | np.ndarray:
    """``ψ ⊖ ψ_g``: the signed difference (rad) from ``yaw`` to the nearest grasp yaw
    ``grasp_yaw + k·2π/symmetry``, in (−π/n, π/n] (module docstring). Broadcasts like numpy.

    Args:
        yaw: ψ (rad). grasp_yaw: ψ_g (rad). symmetry: n ≥ 1 (an integer; a float holding one).
    """
    if np.ndim(yaw) == 0 and np.ndim(grasp_yaw) == 0 and np.ndim(symmetry) == 0:
        n = float(symmetry)
        return _wrap_to(float(yaw) - float(grasp_yaw), math.pi / n, TWO_PI / n)
    n = np.asarray(symmetry, dtype=float)
    difference = np.asarray(yaw, dtype=float) - np.asarray(grasp_yaw, dtype=float)
    return _wrap_to(difference, math.pi / n, TWO_PI / n)


def nearest_grasp_yaw(
    yaw: float | np.ndarray, grasp_yaw: float | np.ndarray, symmetry: int | float | np.ndarray
) -> float | np.ndarray:
    """The grasp yaw ``ψ_g + k*·2π/n`` nearest ``yaw`` (rad): ``yaw − grasp_yaw_error(...)``."""
    return yaw - grasp_yaw_error(yaw, grasp_yaw, symmetry)


def grasp_yaws(grasp_yaw: float, symmetry: int) -> np.ndarray:
    """(n,) the distinct grasp yaws ``wrap(ψ_g + k·2π/n)``, k = 0..n−1 (rad)."""
    n = int(symmetry)
    return np.asarray(wrap(grasp_yaw + TWO_PI * np.arange(n) / n), dtype=float)


def yaw_of_rotation(R: np.ndarray) -> float:
    """The twist about z of the rotation matrix ``R`` (3, 3), in (−π, π] (rad):
    ``atan2(R₁₀ − R₀₁, R₀₀ + R₁₁)``; ψ for ``R = R_z(ψ)``. (Undefined only for a half turn
    about a horizontal axis, where both arguments vanish; 0 is returned there.)"""
    yaw = math.atan2(float(R[1][0]) - float(R[0][1]), float(R[0][0]) + float(R[1][1]))
    return math.pi if yaw == -math.pi else yaw


def tool_yaw(R_WT: np.ndarray, R_WT_home: np.ndarray) -> float:
    """The robot's yaw ψ (rad, in (−π, π]) of tool orientation ``R_WT`` (3, 3) relative to the
    home orientation ``R_WT_home`` (3, 3): the twist about W z of ``R_WT R_WT_homeᵀ``."""
    R_WT = np.asarray(R_WT, dtype=float)
    R_home = np.asarray(R_WT_home, dtype=float)
    return yaw_of_rotation(R_WT @ R_home.T)


def yaw_rotation(yaw: float) -> np.ndarray:
    """(3, 3) ``R_z(ψ)``, the rotation by ``yaw`` (rad) about z."""
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def unwrap_turns(measurement: float, previous: float) -> float:
    """The turn count ``m`` (an integer, as a float) that puts ``measurement + 2π m`` within π of
    ``previous`` (the last unwrapped value), so that the unwrapped yaw is
    ``measurement + TWO_PI * m`` (rad)."""
    return float(round((previous - measurement) / TWO_PI))


def unwrap(measurements: np.ndarray) -> np.ndarray:
    """(T,) the unwrapped sequence of the wrapped ``measurements`` (T,) (rad): the first as it is,
    each next one ``z_k + 2π m_k`` with :func:`unwrap_turns` against the one before. Non-finite
    entries stay NaN and are skipped (the next finite one is unwrapped against the last finite)."""
    z = np.asarray(measurements, dtype=float)
    out = np.full(z.shape, np.nan)
    previous = None
    for k, value in enumerate(z.tolist()):
        if not math.isfinite(value):
            continue
        if previous is None:
            out[k] = value
        else:
            out[k] = value + TWO_PI * unwrap_turns(value, previous)
        previous = out[k]
    return out


def _wrap_to(value, half: float | np.ndarray, period: float | np.ndarray):
    """``value`` shifted by a multiple of ``period`` into (−half, half] (``half = period / 2``)."""
    if np.ndim(value) == 0 and np.ndim(half) == 0:
        value, half, period = float(value), float(half), float(period)
        wrapped = half - ((half - value) % period)
        return half if wrapped <= -half else wrapped  # (half − v) % period may round to period
    wrapped = half - np.mod(half - np.asarray(value, dtype=float), period)
    return np.where(wrapped <= -np.asarray(half), half, wrapped)
