# Blocks on a conveyor: three goals 15 cm apart moving at 5 cm/s along +y (g(t) = position +
# t · velocity). The synthetic operator reaches for the middle block and then follows it (its
# reach is carried along with the block, maples_drake.model.operators.carry_with_goal); the goal weight
# and the MPC predict every block over the horizon at its constant velocity.
# Units: metres, seconds, radians unless a name ends in _deg; every field is documented in
# maples_drake/assembly/scenario.py.
name: conveyor
goals:
  - position: [0.62, -0.30, 0.05]
    velocity: [0.0, 0.05, 0.0]     # m/s
  - position: [0.62, -0.15, 0.05]
    velocity: [0.0, 0.05, 0.0]
  - position: [0.62, 0.00, 0.05]
    velocity: [0.0, 0.05, 0.0]
weights:
  Q: [100.0, 100.0, 100.0]
  R: [1.0, 1.0, 1.0]
  P: [200.0, 200.0, 200.0]
  alpha: 60.0                # 1/m
  beta: 6.0
mpc:
  horizon: 20
  dt: 0.02                   # s; goals are predicted 0.4 s ahead
constraints:
  table: true
  u_max: 0.5                 # m/s per axis
controller: mpc
operator:
  synthetic:
    goal: 1                  # the middle block
    mean_speed: 0.25         # m/s
    stop_distance: [0.01, 0.04]
    curvature: [0.0, 0.25]
    lead_time: 0.3           # s
    hold_time: 3.0           # s of following the block after reaching it
    tremor_std: 0.001        # m
seed: 0
success_radius: 0.01
