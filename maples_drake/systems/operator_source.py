"""The operator: replays an :class:`~maples_drake.model.operators.OperatorTrajectory` as measurements."""

from __future__ import annotations

import math

import numpy as np
from pydrake.systems.framework import BasicVector, Context, LeafSystem

from maples_drake.model.operators import OperatorTrajectory

#: Noise is drawn in blocks of this many samples, each from its own (seed, block) generator; the
#: output samples are computed in blocks of the same size.
_NOISE_BLOCK = 1024


class OperatorSource(LeafSystem):
    """The operator's measured hand position, sampled every ``period`` seconds.

    At simulation time ``t`` the output is the trajectory at the latest sample time
    ``t_k = k·period ≤ t`` (a zero-order hold, as a tracker delivers it), replayed so that
    simulation time 0 is the trajectory's first sample: ``position_at(start_time + t_k)``, plus
    optional Gaussian measurement noise. Before the first and after the last sample the end
    positions are held.

    The noise of sample ``k`` is a pure function of ``(noise_seed, k)``, so the output depends on
    time only: contexts are independent and every simulation is repeatable. The system has no
    state and no events; the output is cached per time. Being a function of the sample index only,
    the samples up to ``duration`` are computed once when the system is built (vectorised, a
    block of 1024 at a time) into a read-only table, so an output evaluation is a table look-up;
    a sample past it is computed when asked for (nothing is remembered: the system holds no
    mutable data).

    With ``yaw=True`` (yaw mode) it also outputs ``operator_yaw`` (1, rad, in (−π, π]): the
    trajectory's yaw at the same sample times (:meth:`OperatorTrajectory.yaw_at
    <maples_drake.model.operators.OperatorTrajectory.yaw_at>`, the short way round between samples; no
    noise is added), NaN when the trajectory has no yaw (a 4-column CSV: no yaw input).

    A trajectory with a grip channel (the operator CSV's ``grip`` column) also gives
    ``grip_command`` (1, 0 open … 1 closed): the latest grip sample at the same sample times
    (:meth:`OperatorTrajectory.grip_at <maples_drake.model.operators.OperatorTrajectory.grip_at>`,
    held, never blended), for the arm's gripper and the pick-and-place phase.

    .. pydrake_system::
        name: OperatorSource
        output_ports:
        - operator_position
        - operator_yaw (yaw mode)
        - grip_command (with a grip channel)
    """

    def __init__(
        self,
        *,
        trajectory: OperatorTrajectory,
        period: float = 0.02,
        noise_std: float = 0.0,
        noise_seed: int = 0,
        duration: float | None = None,
        yaw: bool = False,
    ):
        """
        Args:
            trajectory: the operator trajectory to replay (from a CSV or a synthetic generator).
            period: measurement sample period in seconds (the control period by default).
            noise_std: standard deviation of the additive white measurement noise per axis, m.
            noise_seed: seed of that noise.
            duration: simulated time (s) whose samples are tabulated when the system is built
                (default: the trajectory's length); later samples are computed on demand.
            yaw: declare the ``operator_yaw`` output (yaw mode).
        """
        super().__init__()
        if not period > 0.0:
            raise ValueError(f"OperatorSource: period must be positive, got {period}")
        if not noise_std >= 0.0:
            raise ValueError(f"OperatorSource: noise_std must be >= 0, got {noise_std}")
        self._trajectory = trajectory
        self._period = float(period)
        self._noise_std = float(noise_std)
        self._noise_seed = int(noise_seed)
        if duration is None:
            duration = trajectory.duration
        blocks = self.sample_index(max(duration, 0.0)) // _NOISE_BLOCK + 1
        self._table = np.concatenate([self._compute_block(b) for b in range(blocks)])
        self._table.setflags(write=False)
        self.DeclareVectorOutputPort(
            name="operator_position",
            size=3,
            calc=self._calc_position,
            prerequisites_of_calc={self.time_ticket()},
        )
        if yaw:
            self._yaw_table = self._yaw_block(0, len(self._table))
            self._yaw_table.setflags(write=False)
            self.DeclareVectorOutputPort(
                name="operator_yaw",
                size=1,
                calc=self._calc_yaw,
                prerequisites_of_calc={self.time_ticket()},
            )

        if trajectory.has_grip:
            self.DeclareVectorOutputPort(
                name="grip_command",
                size=1,
                calc=self._calc_grip,
                prerequisites_of_calc={self.time_ticket()},
            )

    @property
    def trajectory(self) -> OperatorTrajectory:
        return self._trajectory

    @property
    def period(self) -> float:
        return self._period

    def sample_index(self, time: float) -> int:
        """Index ``k`` of the sample held at simulation time ``time`` (tolerant to rounding)."""
        return max(0, math.floor(time / self._period + 1e-9))

    def noise(self, k: int) -> np.ndarray:
        """(3,) measurement noise of sample ``k``, m (zeros when ``noise_std`` is 0)."""
        if self._noise_std == 0.0:
            return np.zeros(3)
        block, offset = divmod(k, _NOISE_BLOCK)
        return self._noise_block(block)[offset]

    def _noise_block(self, block: int) -> np.ndarray:
        rng = np.random.default_rng([self._noise_seed, block])
        return self._noise_std * rng.standard_normal((_NOISE_BLOCK, 3))

    def sample(self, k: int) -> np.ndarray:
        """(3,) the output held from sample time ``k·period`` on, m (read-only)."""
        if k < len(self._table):
            return self._table[k]
        block, offset = divmod(k, _NOISE_BLOCK)
        return self._compute_block(block)[offset]

    def _compute_block(self, block: int) -> np.ndarray:
        # position_at's array path does, element by element, the arithmetic of its scalar path,
        # so a block holds exactly what sample-by-sample evaluation gives.
        k = block * _NOISE_BLOCK + np.arange(_NOISE_BLOCK)
        values = self._trajectory.position_at(self._trajectory.start_time + k * self._period)
        if self._noise_std > 0.0:
            values = values + self._noise_block(block)
        return values

    def _calc_position(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(self.sample(self.sample_index(context.get_time())))

    def yaw_sample(self, k: int) -> float:
        """The ``operator_yaw`` held from sample time ``k·period`` on (rad; NaN: no yaw input)."""
        if k < len(self._yaw_table):
            return float(self._yaw_table[k])
        return float(self._yaw_block(k, 1)[0])

    def _yaw_block(self, first: int, count: int) -> np.ndarray:
        k = first + np.arange(count)
        return np.asarray(
            self._trajectory.yaw_at(self._trajectory.start_time + k * self._period), dtype=float
        )

    def _calc_yaw(self, context: Context, output: BasicVector) -> None:
        output.SetAtIndex(0, self.yaw_sample(self.sample_index(context.get_time())))

    def _calc_grip(self, context: Context, output: BasicVector) -> None:
        k = self.sample_index(context.get_time())
        output.SetAtIndex(
            0, float(self._trajectory.grip_at(self._trajectory.start_time + k * self._period))
        )
