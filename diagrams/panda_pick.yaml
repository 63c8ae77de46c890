# The paper's pick task (section IV-A) on a second arm: a Franka Emika Panda (7 joints, no hand)
# written from published parameters (models/panda/panda.urdf). Everything but the robot: section
# is pick_four_blocks.yaml's; the goals are the four blocks of the pick scene, which lies under the
# arm's home tool position as it does for the UR5 (here 0.10 m further out: see home_positions).
# Units: metres, seconds, radians unless a name ends in _deg.
name: panda_pick
robot:
  model: package://maples_drake_models/panda/panda.urdf
  base_frame: panda_link0     # welded to the world origin, on the table top (z = 0)
  tool_frame: panda_link8     # the flange frame F (Franka's documentation), z out of the flange
  # The flange pointing down 0.30 m above (0.55, 0, 0), its x axis at -45 deg as in Franka's
  # "ready" pose [0, -pi/4, 0, -3pi/4, 0, pi/2, pi/4]: q1 = q3 = q5 = 0, q6 = q2 - q4 (down),
  # q7 = pi/4, and (q2, q4) solved by Newton's method on the flange position (elbow up).
  # 0.55 m, not the UR5's 0.45 m: the pick scene follows the home (shifted by +0.10 m in x), and
  # laid under a 0.45 m home the carry from block 4 to the drop box passed 0.25-0.28 m from the
  # base axis, where the Panda's elbow (joint 4, -3.07 rad limit) is at its limit with the tool
  # down 0.20 m above the table: the tool stopped dead there (docs/pick_and_place.md, "On the
  # Panda"). From 0.55 m every straight carry keeps 0.33 rad from every limit.
  home_positions: [0.0, 0.18087444571993036, 0.0, -2.202270153212548, 0.0, 2.3831445989324784,
                   0.7853981633974483]
  # stiffness, damping: empty = M_ii(home) w^2 and 2 M_ii(home) w with w = servo_frequency
  # (M_ii with a gripper: section's gripper on the flange when the scenario has one).
  # Faster servos than the UR5's 50 rad/s: the model has no reflected rotor inertia, so the
  # Panda's joints are strongly coupled and at 50 rad/s the tool overshoots a speed step by ~11 %
  # (the evaluation then allowed 10 %, now 15 %); at 100 rad/s by ~6 %, as the UR5 does at 50
  # (both measured at the earlier 0.45 m home, without the gripper).
  servo_frequency: 100.0     # rad/s
  joint_centering_gain: 1.0  # 1/s, nullspace motion towards the start pose (7 joints > 6)
goals: []                 # empty: the four block tops of models/scene/pick_scene.sdf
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
