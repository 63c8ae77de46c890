# Pick and place in the rotated scene (yaw mode; docs/pick_and_place.md): the four free blocks
# are turned on the table as in diagrams/pick_rotated_blocks.yaml, so the gripper's fingers must
# line up with a block's faces (symmetry 4: four grasp yaws 90 degrees apart) as well as reach it.
# The MPC is the 4-D one, the policy the yaw policy, teleop and blending their yaw versions. The
# operator picks one block (drawn from the seed) and lowers it into the drop box; this synthetic
# operator gives no yaw input (`maples-drake evaluate --experiment pick_and_place` runs
# operators with an imprecise yaw on it).
# Units: metres, seconds, radians unless a name ends in _deg. Every field is documented in
# maples_drake/assembly/schema.py; omitted fields take the defaults written there.
name: pick_and_place_rotated
goals:                        # the block centres of models/scene/pick_scene.sdf (grasp points), turned
  - {position: [0.40, -0.20, 0.025], yaw_deg: 25.0, symmetry: 4}
  - {position: [0.55, -0.08, 0.025], yaw_deg: -35.0, symmetry: 4}
  - {position: [0.55, 0.08, 0.025], yaw_deg: 40.0, symmetry: 4}
  - {position: [0.40, 0.20, 0.025], yaw_deg: -20.0, symmetry: 4}
yaw:
  enabled: true
  q: 1.0
  p: 2.0
  r: 0.01
  omega_max: 2.0
  max_angular_acceleration: 20.0
  align_tolerance_deg: 5.0
  teleop_gain: 10.0
place_goals:              # inside the drop box (opening at z = 0.12, floor 0.01): the block is
  - [0.10, -0.45, 0.09]   # let go 5.5 cm above the floor (from 13 cm, 7 % of 80 drops sank
                          # through the floor at the 20 ms plant step; from 5-8 cm none did)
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
    goal: -1              # the block picked, drawn from the seed
    blocks: []            # empty: the goal alone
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
