# Closely packed goals (paper Fig. 8-9): three goals 5 cm apart; the operator's path passes the
# first goal on its way to the third and stops near the third.
name: packed_goals
goals:
  - position: [0.50, -0.05, 0.05]
  - position: [0.50, 0.00, 0.05]
  - position: [0.50, 0.05, 0.05]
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
  table: true
  u_max: 0.5
controller: mpc
operator:
  synthetic:
    goal: 2
    start: [0.42, -0.12, 0.20]
    mean_speed: 0.2
    stop_distance: [0.005, 0.01]
    curvature: [0.0, 0.05]
    hold_time: 1.5
seed: 3
