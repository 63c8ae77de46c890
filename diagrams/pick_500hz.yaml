# The paper's pick task at 500 Hz (issue 15): a UR e-series takes a velocity command every 2 ms
# over RTDE. The estimator, the controller, the safety and velocity stages and the plant all step
# every 2 ms; the MPC's own model keeps its step and horizon independent of that period
# (N = 50 knots of δt = 0.02 s: a 1 s look-ahead), and each update moves its warm start on by one
# period (a tenth of a knot). See the README's "Deployment". Units: metres, seconds.
name: pick_500hz
goals: []                 # empty: the four block tops of models/scene/pick_scene.sdf
weights:
  Q: [100.0, 100.0, 100.0]
  R: [1.0, 1.0, 1.0]
  P: [200.0, 200.0, 200.0]
  alpha: 60.0
  beta: 6.0
mpc:
  horizon: 50
  dt: 0.02
constraints:
  table: true
  table_clearance: 0.0
  u_max: 0.5
control_period: 0.002
controller: mpc
robot:
  plant_time_step: 0.002     # one plant step per control step, as at 50 Hz
estimator:
  jerk_psd: 10.0
  # The 50 Hz filter's 1 mm per sample at ten times the rate: the same noise density
  # (σ² · period), so the filter keeps the bandwidth it has at 50 Hz (0.001 · √10 m).
  measurement_std: 0.00316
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
