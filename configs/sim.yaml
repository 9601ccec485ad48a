# The built-in simulator (no data needed): a car-park-like loop through the
# 15 beacons of the thesis's Table 5.1, Ackermann car, 40 Hz odometry, 5 Hz laser.
name: sim
data:
  spec: sim
sim:
  seed: 0
  duration_s: 120.0
  control_std: [0.1, 1.0]      # true odometry noise [m/s, deg]
  range_std_m: 0.1
  bearing_std_deg: 1.0
  steer_bias_deg: 0.0
  speed_scale_error: 0.0
  range_bias_m: 0.0
motion:
  model: ackermann
sensor:
  bearing_offset_deg: 90.0     # the scan's 90-degree beam looks forward
noise:                         # the filter's noise = the simulator's truth
  control_std: [0.1, 1.0]
  range_std_m: 0.1
  bearing_std_deg: 1.0
  init_std: [0.0, 0.0, 0.0]
assoc:
  mode: nn
  gate: 5.99
  new_gate: 40.0
filter:
  capacity: 32
  dtype: float64
