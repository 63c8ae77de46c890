"""Layer 6, learning the MAPLES policy from the MPC's control Hamiltonian (the paper's Algorithm 1).

- :mod:`~maples_drake.learning.samples`: Hamiltonian samples, what a driver produced, and their
  dataset files.
- :mod:`~maples_drake.learning.demonstrations`: Algorithm 1's demonstrations, synthetic reaches and
  recordings, and their augmentation.
- :mod:`~maples_drake.learning.point_mass_driver`: the fast driver, many demonstrations in
  lock-step on the point mass with one batched solve per step.
- :mod:`~maples_drake.learning.diagram_driver`: the full diagram with the MPC in Algorithm 1's
  mixing block (:class:`~maples_drake.learning.diagram_driver.BehaviourController`).
- :mod:`~maples_drake.learning.generate`: a dataset from either driver (``maples-drake generate``).
- :mod:`~maples_drake.learning.evaluate`: a policy in the full diagram (the training's quality gate).
- :mod:`~maples_drake.learning.train`: torch training by Algorithm 1 (imports torch).
- :mod:`~maples_drake.learning.onnx_export`: the policy as an ONNX graph (torch, onnx; the
  ``onnx`` extra).

The run-time policy (weights, forward, files, monitor) is :mod:`maples_drake.policy`. Imports
``base`` through ``assembly``.
"""
