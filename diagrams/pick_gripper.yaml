# The pick task with a Robotiq 2F-85 gripper on the UR5 and free blocks on the table
# (docs/pick_and_place.md). Units: metres, seconds, radians, newtons. Every field is documented
# in maples_drake/assembly/schema.py; omitted fields take the defaults written there.
name: pick_gripper
goals: []                 # empty + gripper: the four block centres (grasp points)
weights:
  Q: [100.0, 100.0, 100.0]
  R: [1.0, 1.0, 1.0]
  P: [200.0, 200.0, 200.0]
  alpha: 60.0
  beta: 6.0
mpc:
  horizon: 20
  dt: 0.02
constraints:
  table: true             # with the gripper: keeps the fingertips (0.019 m below the TCP) off it
  table_clearance: 0.0
  u_max: 0.5
control_period: 0.02
controller: mpc
operator:
  synthetic:
    goal: -1
    mean_speed: 0.25
    stop_distance: [0.01, 0.04]
    curvature: [0.0, 0.25]
    hold_time: 1.5
    tremor_std: 0.001
  noise_std: 0.0
seed: 0
robot:
  plant_time_step: 0.02   # holds a grasped block to 0.02 mm over 2 s (kLagged contact)
  free_blocks: true
gripper:
  max_width: 0.085
  max_force: 100.0
  speed: 0.1
