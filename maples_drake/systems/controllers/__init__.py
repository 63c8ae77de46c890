"""The controller blocks, one per file over one set of ports (as Drake's ``systems/controllers``).

- :mod:`~maples_drake.systems.controllers.base`: the ports every controller has,
  :class:`~maples_drake.systems.controllers.base.ControllerInputs`, the
  :class:`~maples_drake.systems.controllers.base.Controller` base class and ``StepTimer``;
- :mod:`~maples_drake.systems.controllers.direct_teleop` and
  :mod:`~maples_drake.systems.controllers.linear_blending`: the two baselines;
- :mod:`~maples_drake.systems.controllers.mpc`: the AL-iLQR MPC;
- :mod:`~maples_drake.systems.controllers.yaw_mpc`: the 4-D (position and yaw) MPC;
- :mod:`~maples_drake.systems.controllers.maples_policy`: the learned policy;
- :mod:`~maples_drake.systems.controllers.guarded_policy`: the policy with a run-time monitor and
  the MPC as fallback.
"""
