# All four blocks into the box, one after another, with a Robotiq 2F-85 gripper on the UR5
# (docs/pick_and_place.md): the operator picks block 1, carries it over the drop box and opens
# the gripper, then blocks 2, 3 and 4 in turn (block k to place goal k). The assistance follows
# the task's phase: the blocks left are the goals while the operator reaches, the place goals
# while the gripper's own width measurement says a block is held.
# Units: metres, seconds, radians, newtons. Every field is documented in
# maples_drake/assembly/schema.py; omitted fields take the defaults written there.
name: pick_and_place_all
goals: []                 # empty + gripper: the four block centres (grasp points)
place_goals:              # four spots in the drop box (its inside: 0.18 m square, centre
  - [0.07, -0.42, 0.09]   # x 0.10, y -0.45, opening at z = 0.12), 3 cm from the centre each way,
  - [0.13, -0.42, 0.09]   # so that the blocks land side by side rather than on one another
  - [0.13, -0.48, 0.09]
  - [0.07, -0.48, 0.09]
pick_and_place:
  phases: true
  width_margin: 0.004     # m: stopped wider than closed by this = holding
  settle_time: 0.2        # s; then the width is read once the fingers have stopped
  grasp_radius: 0.05      # m
  perception_noise_std: 0.0
  perception_latency_steps: 0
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
  table: true             # keeps the fingertips (0.019 m below the TCP) off the table
  table_clearance: 0.0
  u_max: 0.5
control_period: 0.02
controller: mpc
operator:
  synthetic:
    task: pick_and_place  # approach, descend, dwell, close, lift, carry, open, retreat
    goal: -1              # unused: blocks is given
    blocks: [0, 1, 2, 3]  # every block, in this order
    grip_ramp: 0.0        # s: the grip closes and opens as a step (a button)
    carry_height: 0.20    # m: over the box's wall (0.12 m), then down to the place goal
    mean_speed: 0.25
    stop_distance: [0.01, 0.04]   # off the block and off the place goal, as people stop
    curvature: [0.0, 0.25]
    hold_time: 1.0
    tremor_std: 0.001
  noise_std: 0.0
seed: 0
robot:
  plant_time_step: 0.02   # holds a grasped block to 0.02 mm over 2 s (kLagged contact)
  free_blocks: true
  max_tracking_error: 0.02  # rad: a blocked arm (a fingertip on a block) restarts its reference
                            # at 0.02 rad of lag instead of lurching after 0.2 rad when freed
gripper:
  max_width: 0.085
  max_force: 100.0
  speed: 0.1
