"""Layer 8, the ``maples-drake`` command line (``cli``) and what only it runs: ``simulate`` to a
directory (``runs``), live teleoperation (``teleop``), ``send-poses`` (``send_poses``) and the
timing figures (``bench``). May import every layer."""
