"""Layer 3, the learned policy at run time: its network, features, numpy forward, files and
card (``network``), and the guarded policy's input monitor (``monitor``). No torch: training lives
in :mod:`maples_drake.learning`. Imports ``base``, ``solver`` and ``model``."""
