"""Layer 7, the paper's section IV as one command: experiments, surrogate operators, runner and report.

- :mod:`~maples_drake.evaluation.surrogates`: seeded surrogate operators (smooth, noisy, laggy,
  hesitant, overshooting, tremor), built on :func:`maples_drake.model.operators.synthetic_reach`.
- :mod:`~maples_drake.evaluation.experiments`: which episodes each experiment runs (every
  controller on the same operators) and the per-episode safety check.
- :mod:`~maples_drake.evaluation.runner`: episodes in parallel over processes, or on Ray.
- :mod:`~maples_drake.evaluation.numbers`: the numbers (``metrics.json``, ``episodes.json``).
- :mod:`~maples_drake.evaluation.markdown`: ``report.md`` and the one-screen summary.
- :mod:`~maples_drake.evaluation.figures`: one PNG per figure.
- :mod:`~maples_drake.evaluation.replays`: Meshcat replays of chosen episodes.
- :mod:`~maples_drake.evaluation.pipeline`: ``maples-drake evaluate``, all of the above in order.
- :mod:`~maples_drake.evaluation.soak`: an hour of simulated teleoperation (``maples-drake soak``).

Pure orchestration: the math is in :mod:`maples_drake.model.metrics`, :mod:`maples_drake.solver.ocp`
and the diagram; nothing here computes anything new about the controllers. Imports ``base``
through ``learning``.
"""
