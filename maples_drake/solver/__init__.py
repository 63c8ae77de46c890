"""Layer 1, the solver: the optimal control problem (``ocp``, its yaw half ``ocp_yaw``), the
AL-iLQR solver (``al_ilqr`` over its compiled kernels ``al_ilqr_kernels``), the exact yaw solver
(``yaw_lq``), the MPC's warm start (``warm_start``), PROBLEM.json (``problem_io``), the same
problems as Drake ``MathematicalProgram``s for independent answers (``drake_ocp``,
``drake_ocp_yaw``) and the example problems (``examples``).

Imports only :mod:`maples_drake.base`, so that it could stand alone as a library."""
