"""Layer 4, the Drake ``LeafSystem`` blocks of the diagram, each built from plain arguments
(arrays, numbers, an ``Arm``, a ``GoalMotion``), never from a scenario: the operator sources, the
Kalman estimator, the goal source and goal weight, the controllers (``systems.controllers``, one
block per file over one set of ports), the safety stage, the differential-IK velocity stage, the
robot plant and the Meshcat overlay. Every block keeps its simulation state in its Context.
Imports ``base`` through ``policy``."""
