"""Layer 2, the model of the task as plain data: goals and their motion (``goals``), operator
trajectories and their CSV (``operators``), the Kalman reference model (``reference``), UDP pose
datagrams (``pose_stream``), the robot models (``robot``), the episode log (``episode``), its metrics
(``metrics``) and figures (``episode_figures``). Imports ``base`` and ``solver``; no systems."""
