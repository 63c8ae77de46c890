# The pick task in yaw mode (README "Orientation (yaw)"): the four blocks with grasp yaws, the
# tool turning about the vertical as well as moving. Units: metres, seconds, radians unless a
# name ends in _deg. Every field is documented in maples_drake/assembly/scenario.py.
# The synthetic operator here gives no yaw input (the robot's yaw is the operator's yaw
# reference); drive the yaw with a recording (--operator-csv FILE with t,x,y,z,yaw) or live
# (maples-drake teleop, keys Z/C).
name: pick_yaw
goals:
  - {position: [0.40, -0.20, 0.05], yaw_deg: 20.0, symmetry: 4}   # cubes: 4-fold grasps
  - {position: [0.55, -0.08, 0.05], yaw_deg: -35.0, symmetry: 4}
  - {position: [0.55, 0.08, 0.05], yaw_deg: 10.0, symmetry: 2}    # a bar: 2-fold
  - {position: [0.40, 0.20, 0.05], yaw_deg: 60.0, symmetry: 1}    # one grasp yaw only
controller: blend
yaw:
  enabled: true
  omega_max: 2.0                 # rad/s
  max_angular_acceleration: 20.0 # rad/s²
  align_tolerance_deg: 5.0
  teleop_gain: 10.0              # 1/s
operator:
  synthetic:
    goal: -1                     # drawn from the seed
    hold_time: 1.5
seed: 0
