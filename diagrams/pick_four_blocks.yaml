# The paper's task (section IV-A): a teleoperator reaches for one of four blocks on the table.
# Units: metres, seconds, radians unless a name ends in _deg. Every field is documented in
# maples_drake/assembly/scenario.py; omitted fields take the defaults written there.
name: pick_four_blocks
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
