"""The guarded policy's run-time monitor: is the policy's input like what it was trained on, and
is a constraint it never saw near? (issue 15, the ``guarded`` controller).

Notation as in :mod:`maples_drake.policy.network`: the policy's input ``f = [x − x_{d,0},
u_{d,0}, x − g*_0]`` (9,), in m and m/s (the conditioned policy's 18 inputs, the horizon's goal,
the goal velocity and the tuning too: the monitor has the size of its policy's input, ``input_size``). Training divides it by a fixed per-input scale ``s``
(``TrainConfig.input_scale``: 0.1 m, 0.25 m/s, 0.1 m), so the *scaled input* is ``f̃ = f / s``
(elementwise, dimensionless); the monitor works there, as the network's first layer does.

**Out of distribution.** From the training inputs ``f̃_1..f̃_S``: their mean ``μ`` and
covariance ``Σ = L Lᵀ`` (``L`` its lower Cholesky factor). At run time the Mahalanobis distance

    ``d(f) = ‖L⁻¹ (f̃ − μ)‖``  (one 9×9 triangular solve)

flags the input when ``d > d_max``, with ``d_max`` the ``quantile`` (e.g. 0.9999) of ``d`` over the
training inputs themselves times a ``margin`` (≥ 1). The statistics, the threshold and how they
were made are stored in the policy card under :data:`CARD_FIELD` (:meth:`InputMonitor.to_card`).
The distance is one number per step and needs nothing but the card; it is blind to holes inside
the training inputs' ellipsoid (a nearest-neighbour distance would see them, at the price of the
training set at run time).

**Unseen constraints.** The policy was trained with the table plane and the speed box only (the
Hamiltonian (docs/solver.md, 'The Hamiltonian') carries their multipliers). Any ellipsoid obstacle and any plane other than
the table is a constraint it never saw: :func:`unseen_constraint_clearance` is the smallest
clearance of a point from them (a plane's ``nᵀx − d``; an ellipsoid's
``(‖diag(1/r)(x − o)‖ − 1) · min(r)``, a lower bound of the distance to its surface, exact for a
sphere), and the guard flags a step when the tool or the operator's reference is within a
distance of one. Nothing here imports Drake.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import scipy.linalg

from maples_drake.base.errors import InputError
from maples_drake.policy.network import FORMATS, INPUT_SIZE

#: The policy card's field holding the monitor (:meth:`InputMonitor.to_card`).
CARD_FIELD = "input_monitor"
#: Format of that field.
MONITOR_FORMAT = "maples-input-monitor-1"
#: Default quantile of the training inputs' distance that sets the threshold.
DEFAULT_QUANTILE = 0.9999
#: Default factor on that quantile.
DEFAULT_MARGIN = 1.0


@dataclass(frozen=True)
class InputMonitor:
    """The out-of-distribution test of the policy's input (module docstring).

    Attributes:
        input_scale: (9,) ``s``, the training's input scale (m, m/s).
        mean: (9,) ``μ`` of the scaled training inputs.
        cholesky: (9, 9) lower-triangular ``L`` with ``L Lᵀ = Σ``, their covariance.
        threshold: ``d_max`` (dimensionless): the input is flagged when ``d > d_max``.
        quantile: the quantile of the training distances ``d_max`` was taken at.
        margin: the factor applied to that quantile.
        samples: how many training inputs the statistics come from.
        source: how they were made (a command line, a dataset, a training run).
    """

    input_scale: np.ndarray
    mean: np.ndarray
    cholesky: np.ndarray
    threshold: float
    quantile: float
    margin: float
    samples: int
    source: str = ""

    def __post_init__(self) -> None:
        size = int(np.size(self.input_scale))
        if size not in {inputs for inputs, _ in FORMATS.values()}:
            raise ValueError(f"InputMonitor: {size} inputs is no policy format's input")
        for name, shape in (
            ("input_scale", (size,)),
            ("mean", (size,)),
            ("cholesky", (size, size)),
        ):
            value = np.array(getattr(self, name), dtype=float)
            if value.shape != shape or not np.all(np.isfinite(value)):
                raise ValueError(f"InputMonitor: {name} must be finite {shape}, got {value.shape}")
            value.setflags(write=False)
            object.__setattr__(self, name, value)
        if not np.all(self.input_scale > 0.0):
            raise ValueError("InputMonitor: input_scale must be positive")
        diagonal = np.diag(self.cholesky)
        if not (np.all(diagonal > 0.0) and np.allclose(self.cholesky, np.tril(self.cholesky))):
            raise ValueError("InputMonitor: cholesky must be lower triangular, positive diagonal")
        if not (self.threshold > 0.0 and math.isfinite(self.threshold)):
            raise ValueError(f"InputMonitor: threshold must be positive, got {self.threshold}")

    @property
    def input_size(self) -> int:
        """The size of the policy input it tests (9, or 15 for the conditioned policy)."""
        return len(self.input_scale)

    def distance(self, features: np.ndarray) -> np.ndarray:
        """``d(f)`` (...,) for policy inputs ``f`` (..., 9) in SI units (m, m/s)."""
        centred = np.asarray(features, dtype=float) / self.input_scale - self.mean  # (..., 9)
        flat = centred.reshape(-1, self.input_size).T  # (9, M)
        whitened = scipy.linalg.solve_triangular(self.cholesky, flat, lower=True)
        return np.linalg.norm(whitened, axis=0).reshape(centred.shape[:-1])

    def flags(self, features: np.ndarray) -> np.ndarray:
        """(...,) whether each input is out of distribution (``d > d_max``)."""
        return self.distance(features) > self.threshold

    def to_card(self) -> dict[str, Any]:
        """The card field's value: plain lists and numbers (JSON)."""
        return {
            "format": MONITOR_FORMAT,
            "statistic": "Mahalanobis distance d = |L^-1 (f / input_scale - mean)| of the policy"
            + (
                " input f = [x - x_d0, u_d0, x - g*_0] (m, m/s); flagged when d > threshold"
                if self.input_size == INPUT_SIZE
                else " input f = [x - x_d0, u_d0, x - g*_0, v_g*0, beta/alpha, alpha, P/Q]"
                " (m, m/s, m/s, m, 1/m, 1); flagged when d > threshold"
            ),
            "input_scale": self.input_scale.tolist(),
            "mean": self.mean.tolist(),
            "cholesky": self.cholesky.tolist(),
            "threshold": float(self.threshold),
            "quantile": float(self.quantile),
            "margin": float(self.margin),
            "samples": int(self.samples),
            "source": self.source,
        }

    @classmethod
    def from_card(cls, card: dict[str, Any], *, source: object = None) -> InputMonitor:
        """The monitor stored in a policy card (its :data:`CARD_FIELD`).

        Raises:
            InputError: no such field, another format, or a malformed entry (naming it).
        """
        entry = card.get(CARD_FIELD)
        if entry is None:
            raise InputError(
                f"the policy card has no '{CARD_FIELD}' (make it with `maples-drake"
                " input-monitor POLICY.npz --dataset DATA.npz`, see docs/deployment.md, 'The guarded policy')",
                source=source,
            )
        if not isinstance(entry, dict) or entry.get("format") != MONITOR_FORMAT:
            raise InputError(
                f"unknown input monitor format (expected {MONITOR_FORMAT!r})",
                source=source,
                field=f"{CARD_FIELD}.format",
            )
        try:
            return cls(
                input_scale=np.asarray(entry["input_scale"], dtype=float),
                mean=np.asarray(entry["mean"], dtype=float),
                cholesky=np.asarray(entry["cholesky"], dtype=float),
                threshold=float(entry["threshold"]),
                quantile=float(entry["quantile"]),
                margin=float(entry["margin"]),
                samples=int(entry["samples"]),
                source=str(entry.get("source", "")),
            )
        except KeyError as error:
            raise InputError(
                "missing entry", source=source, field=f"{CARD_FIELD}.{error.args[0]}"
            ) from None
        except (TypeError, ValueError) as error:
            raise InputError(str(error), source=source, field=CARD_FIELD) from None


def fit_monitor(
    features: np.ndarray,
    input_scale: np.ndarray,
    *,
    quantile: float = DEFAULT_QUANTILE,
    margin: float = DEFAULT_MARGIN,
    source: str = "",
) -> InputMonitor:
    """The :class:`InputMonitor` of training inputs ``features`` (S, 9) (SI units), scaled by
    ``input_scale`` (9,): their mean and covariance, and the threshold ``margin ·`` (the
    ``quantile`` of their own distances).

    Raises:
        ValueError: fewer than 10 samples, a non-finite one, a quantile outside (0, 1], a margin
            below 1, or a singular covariance.
    """
    features = np.asarray(features, dtype=float)
    if features.ndim != 2 or features.shape[1] != np.size(input_scale) or len(features) < 10:
        raise ValueError(
            f"fit_monitor: features must be (S >= 10, {np.size(input_scale)}), got {features.shape}"
        )
    if not np.all(np.isfinite(features)):
        raise ValueError("fit_monitor: features must be finite")
    if not 0.0 < quantile <= 1.0:
        raise ValueError(f"fit_monitor: quantile must be in (0, 1], got {quantile}")
    if not margin >= 1.0:
        raise ValueError(f"fit_monitor: margin must be >= 1, got {margin}")
    scale = np.asarray(input_scale, dtype=float)
    scaled = features / scale
    mean = scaled.mean(axis=0)
    covariance = np.cov(scaled, rowvar=False)
    try:
        cholesky = np.linalg.cholesky(covariance)
    except np.linalg.LinAlgError:
        raise ValueError("fit_monitor: the inputs' covariance is singular") from None
    unit = InputMonitor(scale, mean, cholesky, 1.0, quantile, margin, len(features), source)
    distances = unit.distance(features)
    threshold = margin * float(np.quantile(distances, quantile))
    return InputMonitor(scale, mean, cholesky, threshold, quantile, margin, len(features), source)


def unseen_constraint_clearance(
    points: np.ndarray,
    *,
    plane_normals: np.ndarray,
    plane_offsets: np.ndarray,
    ellipsoid_centers: np.ndarray,
    ellipsoid_radii: np.ndarray,
) -> np.ndarray:
    """(...,) the smallest clearance (m) of points (..., 3) from the planes ``nᵀx ≥ d`` (unit
    normals (K, 3), offsets (K,)) and ellipsoids (centres, semi-axes (E, 3)) given — the ones
    the policy never saw (module docstring); ``inf`` with none. Negative inside one."""
    points = np.asarray(points, dtype=float)
    clearance = np.full(points.shape[:-1], np.inf)
    normals = np.asarray(plane_normals, dtype=float).reshape(-1, 3)
    offsets = np.asarray(plane_offsets, dtype=float).reshape(-1)
    for n, d in zip(normals, offsets, strict=True):
        clearance = np.minimum(clearance, points @ n - d)
    centers = np.asarray(ellipsoid_centers, dtype=float).reshape(-1, 3)
    radii = np.asarray(ellipsoid_radii, dtype=float).reshape(-1, 3)
    for o, r in zip(centers, radii, strict=True):
        scaled = np.linalg.norm((points - o) / r, axis=-1)
        clearance = np.minimum(clearance, (scaled - 1.0) * r.min())
    return clearance


def write_to_card(policy_path: str | Path, monitor: InputMonitor) -> Path:
    """Store ``monitor`` in the card of the policy at ``policy_path`` (its :data:`CARD_FIELD`,
    replacing any), atomically; the weights file is not touched. Returns the card's path.

    Raises:
        InputError: the policy file or its card is missing or unreadable, or the card's
            ``weights_sha256`` is not that of the weights file (the card is another policy's).
    """
    from maples_drake.base.files import atomic_write_text
    from maples_drake.policy.network import card_path, read_card

    policy_path = Path(policy_path)
    try:
        digest = hashlib.sha256(policy_path.read_bytes()).hexdigest()
    except OSError as error:
        raise InputError(f"cannot read the policy: {error.strerror}", source=policy_path) from None
    path = card_path(policy_path)
    card = read_card(policy_path)
    if not card:
        raise InputError("no policy card beside the policy file", source=path)
    recorded = card.get("weights_sha256")
    if recorded is not None and recorded != digest:
        raise InputError(
            f"the card's weights_sha256 {recorded[:12]}… is not the policy file's {digest[:12]}…",
            source=path,
            field="weights_sha256",
        )
    card[CARD_FIELD] = monitor.to_card()
    return atomic_write_text(path, json.dumps(card, indent=2, allow_nan=False) + "\n")
