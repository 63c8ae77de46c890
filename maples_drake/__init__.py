"""MAPLES shared autonomy (model-based assistive policy learning) as a Drake systems diagram.

The package is nine layers, one sub-package each. A module imports only modules of its own
package or of the packages before it in :data:`LAYERS`, and no two modules import each other,
even through others (``tests/test_layers.py`` reads this tuple and walks every import):

- ``base``: the one error for bad input, atomic file writes, checked ``.npz`` files, the
  garbage-collector pause and the pure yaw-angle conventions. Imports nothing of the package.
- ``solver``: the optimal control problem and its solvers (AL-iLQR, the exact yaw solver, the
  same problem as a Drake ``MathematicalProgram``), PROBLEM.json and the example problems.
  Imports only ``base``: it stands alone as a library.
- ``model``: the world the controllers act in, as plain data: goals and their motion, operator
  trajectories, the Kalman reference model, the robot models, the episode log, metrics and figures.
- ``policy``: the learned policy at run time: weights, features, numpy forward, files, the input
  monitor. No torch.
- ``systems``: Drake ``LeafSystem`` blocks, built from plain arguments (never a scenario).
- ``assembly``: a scenario (the typed YAML schema and its checks), its translation into block
  arguments, the controller registry, the diagram builder and recordings.
- ``learning``: training data from the diagram or the point-mass driver, and training (torch).
- ``evaluation``: the paper's experiments, surrogate operators, the report, the soak.
- ``apps``: the ``maples-drake`` command line and what only it runs (bench, live teleop, ...).
"""

__version__ = "0.1.0"

#: The layer order, lowest first: a package may import only itself and the packages before it.
LAYERS = (
    "base",
    "solver",
    "model",
    "policy",
    "systems",
    "assembly",
    "learning",
    "evaluation",
    "apps",
)
