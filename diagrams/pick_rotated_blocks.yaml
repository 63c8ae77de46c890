# The pick task with the four blocks turned on the table (issue 14): the gripper must line up
# with a block's sides as well as reach it. The blocks are cubes, so each has four grasp yaws,
# 90 degrees apart (symmetry 4); none is at a multiple of 90 degrees, so the home yaw (0) lines up
# with no block. Yaw mode is on: the MPC is the 4-D one (position and yaw), the policy the yaw
# policy (models/policy/maples_policy_yaw.npz), teleop and blending their yaw versions.
# Units: metres, seconds, radians unless a name ends in _deg. Every field is documented in
# maples_drake/assembly/scenario.py; omitted fields take the defaults written there.
# The synthetic operator here gives no yaw input (the robot's yaw is then the operator's yaw
# reference); `maples-drake evaluate` runs operators whose yaw is imprecise or absent on it.
name: pick_rotated_blocks
goals:                        # the block tops of models/scene/pick_scene.sdf, turned
  - {position: [0.40, -0.20, 0.05], yaw_deg: 25.0, symmetry: 4}
  - {position: [0.55, -0.08, 0.05], yaw_deg: -35.0, symmetry: 4}
  - {position: [0.55, 0.08, 0.05], yaw_deg: 40.0, symmetry: 4}
  - {position: [0.40, 0.20, 0.05], yaw_deg: -20.0, symmetry: 4}
weights:
  Q: [100.0, 100.0, 100.0]   # operator tracking
  R: [1.0, 1.0, 1.0]         # operator velocity tracking
  P: [200.0, 200.0, 200.0]   # goal tracking, goal frame
  alpha: 60.0                # 1/m
  beta: 6.0                  # switch centred 0.10 m from a goal
mpc:
  horizon: 20
  dt: 0.02
constraints:
  table: true
  table_clearance: 0.0
  u_max: 0.5                 # m/s per axis
yaw:
  enabled: true
  q: 1.0                     # 1/rad², on ψ − ψ_d (Q's counterpart: the same 0.1 s time constant)
  p: 2.0                     # 1/rad², on ψ ⊖ ψ_g (P's counterpart)
  r: 0.01                    # s²/rad², on ω − ω_d
  omega_max: 2.0             # rad/s
  max_angular_acceleration: 20.0  # rad/s²
  align_tolerance_deg: 5.0   # a grasp: within 1 cm and 5°
  teleop_gain: 10.0          # 1/s
control_period: 0.02
controller: mpc
operator:
  synthetic:
    goal: -1                 # drawn from the seed
    mean_speed: 0.25
    stop_distance: [0.01, 0.04]
    curvature: [0.0, 0.25]
    hold_time: 1.5
    tremor_std: 0.001
  noise_std: 0.0
seed: 0
success_radius: 0.01
