"""Layer 0, the foundation: the one error for bad input (``errors``), atomic file writes
(``files``), checked pickle-free ``.npz`` files (``arrays``), the garbage-collector pause for
timed sections (``gc_pause``) and yaw mode's angle conventions (``yaw``: wrapping, unwrapping,
grasp-yaw symmetry) and batch-independent matrix products (``rowwise``). numpy only; imports nothing else of the package."""
