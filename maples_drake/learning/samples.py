"""Hamiltonian samples: what one MPC solve leaves for training, and their dataset files.

Notation as in :mod:`maples_drake.solver.ocp`. A *sample* is one MPC solve at a state ``x``: everything
the first-stage Hamiltonian

    ``H(x, u) = ℓ_0(x, u) + λ_0ᵀ c_0(u) + V_{x,1}ᵀ (x + δt u)``

needs, so training evaluates ``H(x, π_θ(·))`` in torch without calling the solver. The state
constraints contribute nothing at knot 0 (the solver's ``x_0`` is given, its multipliers there are
zero), so ``λ_0`` is the speed box's six multipliers. ``argmin_u H = u*_0`` at every stored sample
(the key identity, to solver tolerance). Samples also carry ``V_{xx,1}`` and ``x*_1`` for the
optional re-centred costate ``V_{x,1} + V_{xx,1} (x⁺ − x*_1)``, ``x⁺ = x + δt u*_0`` at a state
``x`` perturbed off the MPC path (docs/solver.md, 'The Hamiltonian').

Both data drivers (:mod:`~maples_drake.learning.point_mass_driver`,
:mod:`~maples_drake.learning.diagram_driver`) turn a solved MPC problem into samples with
:func:`samples_from_solution`, the one code path for it, and report what they did as a
:class:`Rollout`. A sample whose solve did not converge (after a cold retry) is not stored; nor is
one whose problem holds a NaN or infinity (``invalid_input``, e.g. a behaviour policy that
diverged): the drivers count both (``Rollout.unconverged``, ``Rollout.invalid_input``).

**Yaw mode** (issue 14): a sample of the 4-D MPC also carries the yaw arrays of
:data:`YAW_SAMPLE_SHAPES` — the yaw ψ where it was solved and the first knot's yaw reference,
rate reference and grasp-yaw branch γ_0, all in the solver's coordinate
(:mod:`maples_drake.solver.ocp_yaw`), the yaw costate ``V_{ψ,1}``, the yaw-rate multipliers, ``ω*_0``,
``V_{ψψ,1}`` and ``ψ*_1`` — and the yaw weights; the Hamiltonian is then the 4-D one,
``H_x(x, u) + ℓ^ψ_0(ψ, ω) + λ_{ω,0}ᵀ c_ω(ω) + V_{ψ,1} (ψ + δt ω)`` of a control ``(u, ω)``, and
the features are the yaw policy's twelve. Position-only samples and datasets are as before (the
yaw fields are None; a yaw dataset has its own format name and arrays).

**Moving goals** (issue 24): samples of goals that move carry the selected goal's velocity
``v̂`` (``goal_velocity0``), and their policy runs in the goal's moving frame, as the blocks run
it: :meth:`HamiltonianSamples.features` takes ``u_{d,0} − v̂`` and
:meth:`HamiltonianSamples.command` adds ``v̂`` to the network's output, for the paper's policy
(dataset format ``maples-hamiltonian-samples-moving-1``) as for the conditioned one
(``maples-hamiltonian-samples-conditioned-2``, also ``tuning0``); :data:`DATASET_FORMATS`.

Datasets are ``.npz`` files of the sample arrays (:meth:`HamiltonianSamples.save`), written
atomically and read with ``allow_pickle=False`` and every shape checked; the ``format`` array
says which arrays there are and which policy they train. Nothing here imports torch.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

from maples_drake.base.arrays import load_npz, save_npz
from maples_drake.base.errors import InputError
from maples_drake.policy.network import (
    CONDITIONED_POLICY_FORMAT,
    POLICY_FORMAT,
    YAW_POLICY_FORMAT,
    conditioned_features,
    policy_features,
    yaw_features,
)
from maples_drake.solver import al_ilqr, ocp, ocp_yaw, yaw_lq
from maples_drake.solver.ocp_yaw import YawWeights

#: Per-sample arrays and their shapes (after the leading sample axis).
SAMPLE_SHAPES: dict[str, tuple[int, ...]] = {
    "x": (3,),  # state where the MPC was solved, m
    "x_ref0": (3,),  # x_{d,0}, m
    "u_ref0": (3,),  # u_{d,0}, m/s
    "weight0": (),  # w_0
    "goal0": (3,),  # g*_0, m
    "goal_metric0": (3, 3),  # P̃_0 = R*ᵀ P R*
    "value_gradient1": (3,),  # V_{x,1}
    "speed_multipliers0": (6,),  # λ_0 of [u − u_max, −u − u_max]
    "u_star0": (3,),  # the MPC's u*_0, m/s
    "value_hessian1": (3, 3),  # V_{xx,1}
    "x_star1": (3,),  # x*_1, m
}
#: Yaw mode's further per-sample arrays (scalars unless said), in the solver's coordinate.
YAW_SAMPLE_SHAPES: dict[str, tuple[int, ...]] = {
    "psi": (),  # yaw ψ where the MPC was solved (the measured yaw), rad
    "psi_ref0": (),  # ψ_{d,0} moved by whole turns to within π of ψ, rad
    "omega_ref0": (),  # ω_{d,0}, rad/s
    "grasp_yaw0": (),  # γ_0, the grasp yaw of g*_0 nearest ψ, rad
    "yaw_value_gradient1": (),  # V_{ψ,1}
    "rate_multipliers0": (2,),  # λ_{ω,0} of [ω − ω_max, −ω − ω_max]
    "omega_star0": (),  # the MPC's ω*_0, rad/s
    "yaw_value_hessian1": (),  # V_{ψψ,1}
    "psi_star1": (),  # ψ*_1, rad
}
#: The conditioned policy's further per-sample inputs (issues 24 and 25): constant within a
#: demonstration but for the goal velocity's switches.
CONDITIONED_SAMPLE_SHAPES: dict[str, tuple[int, ...]] = {
    "horizon_goal0": (3,),  # ĝ_N = g*_N − N δt v̂, the goal selected at the last knot, m
    "goal_velocity0": (3,),  # v̂ of the selected goal (goal_velocity_feature), m/s
    "tuning0": (3,),  # [β/α (m), α (1/m), ρ = P/Q] of the sample's MPC
}
#: The paper's policy's samples of moving goals: the goal velocity alone (no tuning).
MOVING_SAMPLE_SHAPES: dict[str, tuple[int, ...]] = {
    "goal_velocity0": CONDITIONED_SAMPLE_SHAPES["goal_velocity0"],
}
#: Per-sample integer labels: which demonstration (within the dataset) and which time step.
LABELS = ("demo", "step")
#: The paper's policy's samples, goals at rest.
DATASET_FORMAT = "maples-hamiltonian-samples-1"
#: The paper's policy's samples in the goal's moving frame (with ``goal_velocity0``).
MOVING_DATASET_FORMAT = "maples-hamiltonian-samples-moving-1"
#: The conditioned policy's samples (``goal_velocity0`` and ``tuning0``).
CONDITIONED_DATASET_FORMAT = "maples-hamiltonian-samples-conditioned-2"
#: The format name of a yaw-mode dataset.
YAW_DATASET_FORMAT = "maples-hamiltonian-samples-yaw-1"
#: Each dataset format: the arrays it holds beyond :data:`SAMPLE_SHAPES` and the policy format
#: its samples train (whose inputs :meth:`HamiltonianSamples.features` gives).
DATASET_FORMATS: dict[str, tuple[dict[str, tuple[int, ...]], str]] = {
    DATASET_FORMAT: ({}, POLICY_FORMAT),
    MOVING_DATASET_FORMAT: (MOVING_SAMPLE_SHAPES, POLICY_FORMAT),
    CONDITIONED_DATASET_FORMAT: (CONDITIONED_SAMPLE_SHAPES, CONDITIONED_POLICY_FORMAT),
    YAW_DATASET_FORMAT: (YAW_SAMPLE_SHAPES, YAW_POLICY_FORMAT),
}


# ---------------------------------------------------------------------------------------------
# Samples
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class HamiltonianSamples:
    """S Hamiltonian samples as a structure of arrays (numpy, or torch after :meth:`map`).

    Attributes:
        x, x_ref0, u_ref0, weight0, goal0, goal_metric0, value_gradient1, speed_multipliers0,
        u_star0, value_hessian1, x_star1: see :data:`SAMPLE_SHAPES`, each with a leading (S,).
        demo, step: (S,) integer labels.
        dt: MPC step δt (s). Q, R: (3, 3) weights. u_max: speed limit (m/s) or None.
        psi, psi_ref0, omega_ref0, grasp_yaw0, yaw_value_gradient1, rate_multipliers0,
        omega_star0, yaw_value_hessian1, psi_star1: yaw mode only (None otherwise), see
        :data:`YAW_SAMPLE_SHAPES`. yaw_weights: yaw mode's q, p, r and ω_max (None otherwise).
    """

    x: Any
    x_ref0: Any
    u_ref0: Any
    weight0: Any
    goal0: Any
    goal_metric0: Any
    value_gradient1: Any
    speed_multipliers0: Any
    u_star0: Any
    value_hessian1: Any
    x_star1: Any
    demo: Any
    step: Any
    dt: float
    Q: Any
    R: Any
    u_max: float | None
    psi: Any = None
    psi_ref0: Any = None
    omega_ref0: Any = None
    grasp_yaw0: Any = None
    yaw_value_gradient1: Any = None
    rate_multipliers0: Any = None
    omega_star0: Any = None
    yaw_value_hessian1: Any = None
    psi_star1: Any = None
    yaw_weights: YawWeights | None = None
    goal_velocity0: Any = None
    """(S, 3) the selected goal's velocity v̂*_0 (m/s) of conditioned samples and of the paper's
    policy's samples of moving goals (the moving frame); None: goals at rest."""
    horizon_goal0: Any = None
    """Conditioned samples: (S, 3) ``ĝ_N``, the goal the sample's MPC selected at its last knot,
    where it is now in the goal's frame (m); None otherwise."""
    tuning0: Any = None
    """Conditioned samples: (S, 3) the tuning input ``[β/α, α, P/Q]`` of the sample's MPC (its
    weight0 and goal_metric0 are that MPC's); None otherwise."""

    def __len__(self) -> int:
        return len(self.x)

    @property
    def conditioned(self) -> bool:
        """Whether these samples carry the conditioned policy's inputs (18)."""
        return self.tuning0 is not None

    @property
    def moving_frame(self) -> bool:
        """Whether these samples carry the selected goal's velocity (the policy runs in its
        moving frame): the conditioned policy's, and the paper's of moving goals."""
        return self.goal_velocity0 is not None

    @property
    def has_yaw(self) -> bool:
        """Whether these are yaw-mode samples (the 4-D MPC's)."""
        return self.yaw_weights is not None

    @property
    def format(self) -> str:
        """The dataset format of these samples (:data:`DATASET_FORMATS`)."""
        if self.has_yaw:
            return YAW_DATASET_FORMAT
        if self.conditioned:
            return CONDITIONED_DATASET_FORMAT
        return MOVING_DATASET_FORMAT if self.moving_frame else DATASET_FORMAT

    @property
    def policy_format(self) -> str:
        """The policy format these samples train (whose inputs :meth:`features` are)."""
        return DATASET_FORMATS[self.format][1]

    # -- the loss's ingredients ---------------------------------------------------------------

    def command(self, network_output: Any) -> Any:
        """The policy's command from its network's output at :meth:`features`: samples with a
        goal velocity ``v̂`` add it (the policy runs in the goal's moving frame,
        :mod:`maples_drake.policy.network`, as the block does at run time); samples of goals at
        rest are the network's output itself."""
        if self.moving_frame:
            return network_output + self.goal_velocity0
        return network_output

    def features(self, xp: ModuleType = np, psi: Any = None, x: Any = None) -> Any:
        """Policy inputs ``[x − x_{d,0}, u_{d,0}, x − g*_0]`` (S, 9) (the conditioned policy's
        (S, 18) in the goal's moving frame, ``u_{d,0} − v̂``, then ``x − ĝ_N``, ``v̂`` and the
        tuning), at states ``x`` (S, 3) instead of the stored ones if given; yaw mode: the yaw
        policy's (S, 12), ``… , ψ − ψ_{d,0}, ω_{d,0}, ψ − γ_0`` (the wrapped differences, in
        the solver's coordinate), at yaws ``psi`` (S,) instead of the stored ones if given."""
        x = self.x if x is None else x
        if self.conditioned:  # [x − x_{d,0}, u_{d,0} − v̂, x − g*_0, x − ĝ_N, v̂, β/α, α, ρ]
            return conditioned_features(
                x,
                self.x_ref0,
                self.u_ref0,
                self.goal0,
                self.horizon_goal0,
                self.goal_velocity0,
                self.tuning0,
                xp,
            )
        position = policy_features(x, self.x_ref0, self.u_ref0, self.goal0, xp, self.goal_velocity0)
        if not self.has_yaw:
            return position
        psi = self.psi if psi is None else psi
        yaw = yaw_features(psi - self.psi_ref0, self.omega_ref0, psi - self.grasp_yaw0, xp)
        return xp.concatenate([position, yaw], -1)

    def recentred_value_gradient(self, x: Any) -> Any:
        """``V_{x,1} + V_{xx,1} (x + δt u*_0 − x*_1)`` (S, 3) at states x (S, 3) (docs/solver.md, 'The Hamiltonian');
        at the stored states it is ``V_{x,1}`` itself."""
        offset = x + self.dt * self.u_star0 - self.x_star1  # (S, 3)
        return self.value_gradient1 + (self.value_hessian1 @ offset[..., None])[..., 0]

    def recentred_yaw_value_gradient(self, psi: Any) -> Any:
        """Yaw mode: ``V_{ψ,1} + V_{ψψ,1} (ψ + δt ω*_0 − ψ*_1)`` (S,) at yaws ψ (S,)."""
        offset = psi + self.dt * self.omega_star0 - self.psi_star1
        return self.yaw_value_gradient1 + self.yaw_value_hessian1 * offset

    def hamiltonian(self, u: Any, *, xp: ModuleType = np, x: Any = None, psi: Any = None) -> Any:
        """``H(x, u)`` (S,) for controls u (S, 3), via :func:`maples_drake.solver.ocp.hamiltonian`; yaw
        mode: the 4-D ``H(x, ψ, u, ω)`` for controls (S, 4), the yaw part by
        :func:`maples_drake.solver.ocp_yaw.yaw_hamiltonian`.

        Args:
            u: (S, 3) controls (numpy or torch, like the samples); (S, 4) ``(u, ω)`` in yaw mode.
            xp: numpy or torch.
            x: (S, 3) states to evaluate at instead of the stored ones; the costate is then
                re-centred (:meth:`recentred_value_gradient`).
            psi: yaw mode: (S,) yaws to evaluate at instead of the stored ones (the yaw costate
                re-centred likewise).
        """
        value_gradient = self.value_gradient1 if x is None else self.recentred_value_gradient(x)
        position = self._position_hamiltonian(
            u[..., :3] if self.has_yaw else u, xp, x, value_gradient
        )
        if not self.has_yaw:
            return position
        w = self.yaw_weights
        yaw_gradient = (
            self.yaw_value_gradient1 if psi is None else self.recentred_yaw_value_gradient(psi)
        )
        return position + ocp_yaw.yaw_hamiltonian(
            u[..., 3],
            psi=self.psi if psi is None else psi,
            psi_ref=self.psi_ref0,
            omega_ref=self.omega_ref0,
            weight=self.weight0,
            goal=self.grasp_yaw0,
            value_gradient_next=yaw_gradient,
            rate_multipliers=self.rate_multipliers0,
            q=w.q,
            p=w.p,
            r=w.r,
            dt=self.dt,
            omega_max=w.omega_max,
            xp=xp,
        )

    def _position_hamiltonian(self, u: Any, xp: ModuleType, x: Any, value_gradient: Any) -> Any:
        return ocp.hamiltonian(
            u,
            x=self.x if x is None else x,
            x_ref=self.x_ref0,
            u_ref=self.u_ref0,
            weight=self.weight0,
            goal=self.goal0,
            goal_metric=self.goal_metric0,
            value_gradient_next=value_gradient,
            speed_multipliers=self.speed_multipliers0,
            state_constraint_term=0.0,
            Q=self.Q,
            R=self.R,
            dt=self.dt,
            u_max=self.u_max,
            xp=xp,
        )

    # -- arrays -------------------------------------------------------------------------------

    @staticmethod
    def array_names() -> tuple[str, ...]:
        """The per-sample arrays of position-only samples (:meth:`names` also in yaw mode)."""
        return (*SAMPLE_SHAPES, *LABELS)

    def names(self) -> tuple[str, ...]:
        """The per-sample arrays these samples hold (the yaw ones too in yaw mode, the
        conditioned inputs for the conditioned policy)."""
        if self.has_yaw:
            return (*SAMPLE_SHAPES, *YAW_SAMPLE_SHAPES, *LABELS)
        return (*SAMPLE_SHAPES, *DATASET_FORMATS[self.format][0], *LABELS)

    def map(self, convert: Callable[[Any], Any]) -> HamiltonianSamples:
        """The samples with every array (Q and R included) passed through ``convert``, e.g.
        ``torch.from_numpy``."""
        arrays = {name: convert(getattr(self, name)) for name in (*self.names(), "Q", "R")}
        return dataclasses.replace(self, **arrays)

    def take(self, index: Any) -> HamiltonianSamples:
        """The samples at ``index`` (an index array, mask or slice along S)."""
        return dataclasses.replace(
            self, **{name: getattr(self, name)[index] for name in self.names()}
        )

    @staticmethod
    def concatenate(parts: Sequence[HamiltonianSamples]) -> HamiltonianSamples:
        """Samples of several parts that share δt, Q, R, u_max (and the yaw weights), in order."""
        first = parts[0]
        for part in parts[1:]:
            same = (
                part.dt == first.dt
                and part.u_max == first.u_max
                and np.array_equal(part.Q, first.Q)
                and np.array_equal(part.R, first.R)
                and part.yaw_weights == first.yaw_weights
            )
            if not same:
                raise ValueError(
                    "HamiltonianSamples.concatenate: dt, Q, R, u_max and the yaw weights must agree"
                )
        arrays = {name: np.concatenate([getattr(p, name) for p in parts]) for name in first.names()}
        return dataclasses.replace(first, **arrays)

    # -- files --------------------------------------------------------------------------------

    def save(self, path: str | Path) -> Path:
        """Write the samples as an ``.npz`` atomically (:func:`~maples_drake.base.arrays.save_npz`)."""
        arrays = {name: np.asarray(getattr(self, name)) for name in self.names()}
        arrays.update(
            dt=np.array(self.dt),
            Q=np.asarray(self.Q),
            R=np.asarray(self.R),
            u_max=np.array(np.nan if self.u_max is None else self.u_max),
            format=np.array(self.format),
        )
        if self.has_yaw:
            w = self.yaw_weights
            arrays.update(
                yaw_q=np.array(w.q),
                yaw_p=np.array(w.p),
                yaw_r=np.array(w.r),
                omega_max=np.array(np.nan if w.omega_max is None else w.omega_max),
            )
        return save_npz(path, arrays)

    @classmethod
    def load(cls, path: str | Path) -> HamiltonianSamples:
        """Read a dataset written by :meth:`save`; raises :class:`InputError` naming the file
        and array on a missing, corrupt, truncated or mismatched file."""
        written = _dataset_format(path)
        yaw = written == YAW_DATASET_FORMAT
        shapes = {**SAMPLE_SHAPES, **DATASET_FORMATS.get(written, ({}, ""))[0]}
        spec: dict[str, tuple[tuple, str]] = {
            name: (("S", *shape), "f") for name, shape in shapes.items()
        }
        spec.update({name: (("S",), "iu") for name in LABELS})
        spec.update(
            dt=((), "f"), Q=((3, 3), "f"), R=((3, 3), "f"), u_max=((), "f"), format=((), "U")
        )
        if yaw:
            spec.update(yaw_q=((), "f"), yaw_p=((), "f"), yaw_r=((), "f"), omega_max=((), "f"))
        arrays = load_npz(path, spec, what="dataset", allow_nan=("u_max", "omega_max"))
        if str(arrays["format"]) not in DATASET_FORMATS:
            known = ", ".join(repr(name) for name in DATASET_FORMATS)
            raise InputError(
                f"unknown dataset format {str(arrays['format'])!r} (expected one of {known})",
                source=path,
                field="format",
            )
        dt = float(arrays["dt"])
        if not dt > 0.0:
            raise InputError(f"must be positive, got {dt}", source=path, field="dt")
        u_max = float(arrays["u_max"])
        if not (math.isnan(u_max) or u_max > 0.0):
            raise InputError(
                f"must be positive or NaN (none), got {u_max}", source=path, field="u_max"
            )
        yaw_weights = None
        if yaw:
            omega_max = float(arrays["omega_max"])
            if not (math.isnan(omega_max) or omega_max > 0.0):
                raise InputError(
                    f"must be positive or NaN (none), got {omega_max}",
                    source=path,
                    field="omega_max",
                )
            yaw_weights = YawWeights(
                q=float(arrays["yaw_q"]),
                p=float(arrays["yaw_p"]),
                r=float(arrays["yaw_r"]),
                omega_max=None if math.isnan(omega_max) else omega_max,
            )
        names = (*shapes, *LABELS)
        return cls(
            **{name: arrays[name] for name in names},
            dt=dt,
            Q=arrays["Q"],
            R=arrays["R"],
            u_max=None if math.isnan(u_max) else u_max,
            yaw_weights=yaw_weights,
        )


def _dataset_format(path: str | Path) -> str:
    """The ``format`` array of the dataset at ``path``; empty when it cannot tell (the reader
    then names what is wrong with the file)."""
    try:
        with np.load(path, allow_pickle=False) as archive:
            return str(archive["format"])
    except Exception:  # any unreadable file: load_npz reports it
        return ""


def samples_from_solution(
    batch: al_ilqr.ProblemBatch,
    solution: al_ilqr.BatchSolution,
    *,
    u_max: float | None,
    demo: np.ndarray | int = 0,
    step: np.ndarray | int = 0,
    with_hessian: bool = True,
    yaw_batch: yaw_lq.YawBatch | None = None,
    yaw_solution: yaw_lq.YawBatchSolution | None = None,
    conditioning: dict[str, np.ndarray] | None = None,
) -> HamiltonianSamples:
    """The samples of B solved MPC problems: their first knot (the one code path of both drivers).

    Args:
        batch: the B problems as solved (``x0`` is where each sample's state ``x`` is).
        solution: their solution.
        u_max: the problems' speed limit (m/s) or None.
        demo, step: labels, (B,) or one for all.
        with_hessian: also store ``V_{xx,1}`` (else zeros).
        yaw_batch, yaw_solution: yaw mode: the B problems' yaw halves and their solution (a
            sample is kept only where both halves converged).
        conditioning: the conditioned policy's inputs of the B problems,
            ``{"horizon_goal0": (B, 3), "goal_velocity0": (B, 3), "tuning0": (B, 3)}``
            (:data:`CONDITIONED_SAMPLE_SHAPES`; the moving paper policy's only the goal velocity).

    Returns:
        One sample per converged problem, in batch order.
    """
    B = batch.size
    if np.any(solution.state_multipliers[:, 0] != 0.0):  # the solver's convention, relied on
        raise ValueError("samples_from_solution: state multipliers at knot 0 must be zero")
    keep = solution.status == al_ilqr.SolverStatus.CONVERGED.value  # (B,)
    yaw: dict[str, Any] = {}
    if yaw_batch is not None:
        keep = keep & (yaw_solution.status == al_ilqr.SolverStatus.CONVERGED.value)
        yaw = dict(
            psi=yaw_batch.psi0,
            psi_ref0=yaw_batch.psi_ref[:, 0],
            omega_ref0=yaw_batch.omega_ref[:, 0],
            grasp_yaw0=yaw_batch.goal[:, 0],
            yaw_value_gradient1=yaw_solution.value_gradient[:, 1],
            rate_multipliers0=yaw_solution.rate_multipliers[:, 0],
            omega_star0=yaw_solution.omega[:, 0],
            yaw_value_hessian1=yaw_solution.value_hessian[:, 1] if with_hessian else np.zeros(B),
            psi_star1=yaw_solution.psi[:, 1],
            yaw_weights=yaw_batch.weights,
        )
    hessian = solution.value_hessian[:, 1] if with_hessian else np.zeros((B, 3, 3))
    samples = HamiltonianSamples(
        x=batch.x0,
        x_ref0=batch.x_ref[:, 0],
        u_ref0=batch.u_ref[:, 0],
        weight0=batch.weight[:, 0],
        goal0=batch.goal[:, 0],
        goal_metric0=batch.goal_metric[:, 0],
        value_gradient1=solution.value_gradient[:, 1],
        speed_multipliers0=solution.speed_multipliers[:, 0],
        u_star0=solution.u[:, 0],
        value_hessian1=hessian,
        x_star1=solution.x[:, 1],
        demo=np.broadcast_to(np.asarray(demo, dtype=np.int64), (B,)),
        step=np.broadcast_to(np.asarray(step, dtype=np.int64), (B,)),
        dt=float(batch.dt),
        Q=np.asarray(batch.Q, dtype=float),
        R=np.asarray(batch.R, dtype=float),
        u_max=u_max,
        **yaw,
        **(conditioning or {}),
    )
    picked = samples.take(keep)
    return picked.map(np.array)  # own, contiguous copies (not views of the batch)


def count_invalid(
    solution: al_ilqr.BatchSolution, yaw_solution: yaw_lq.YawBatchSolution | None = None
) -> int:
    """How many problems of a solved batch were not solved because their input is not finite
    (in yaw mode: either half's)."""
    invalid = solution.status == al_ilqr.SolverStatus.INVALID_INPUT.value
    if yaw_solution is not None:
        invalid = invalid | (yaw_solution.status == al_ilqr.SolverStatus.INVALID_INPUT.value)
    return int(np.count_nonzero(invalid))


# ---------------------------------------------------------------------------------------------
# What a driver produced
# ---------------------------------------------------------------------------------------------


@dataclass
class Rollout:
    """What a driver produced.

    Attributes:
        states: (M, T+1, 3) robot (point-mass or tool) positions; ``states[:, 0]`` the starts.
        commands: (M, T, 3) commands applied.
        yaws: yaw mode: (M, T+1) the robot's yaws (rad); None otherwise.
        yaw_rates: yaw mode: (M, T) the yaw rates applied (rad/s); None otherwise.
        samples: the Hamiltonian samples (None when not recorded).
        solves: MPC problems solved (cold retries included). unconverged: samples dropped because
        the solve did not converge. invalid_input: samples dropped because the problem held a NaN
        or infinity (not solved). solve_seconds: time in the solver. seconds: the driver's whole
        wall time.
    """

    states: np.ndarray
    commands: np.ndarray
    samples: HamiltonianSamples | None
    solves: int = 0
    unconverged: int = 0
    invalid_input: int = 0
    solve_seconds: float = 0.0
    seconds: float = 0.0
    yaws: np.ndarray | None = None
    yaw_rates: np.ndarray | None = None
