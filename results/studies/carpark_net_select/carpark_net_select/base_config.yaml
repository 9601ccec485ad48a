# dslam config, config_hash: 26bdc8acbf2d
name: carpark_learned
data:
  spec: carpark
  max_time_s: null
  initial_heading_deg: null
  heading_from_gps_s: 1.0
  heading_method: odometry
  pole_radius_m: 0.0
  min_intensity: 1
  drop_repeats_s: null
sim:
  seed: 0
  duration_s: 120.0
  speed_mps: 2.5
  odom_rate_hz: 40.0
  laser_rate_hz: 5.0
  range_min_m: 1.0
  range_max_m: 30.0
  fov_deg: 180.0
  control_std: [0.1, 1.0]
  range_std_m: 0.1
  bearing_std_deg: 1.0
  init_std: [0.0, 0.0, 0.0]
  steer_bias_deg: 0.0
  speed_scale_error: 0.0
  range_bias_m: 0.0
motion:
  model: ackermann
  wheelbase_m: 2.83
  encoder_offset_m: 0.76
  laser_forward_m: 3.78
  laser_side_m: 0.5
sensor:
  offset_x_m: 0.0
  offset_y_m: 0.0
  bearing_offset_deg: 90.0
  range_min_m: 1.0
  range_max_m: 30.0
noise:
  control_std: [0.7, 7.0]
  pose_std: [0.0, 0.0, 0.0]
  range_std_m: 0.1
  bearing_std_deg: 1.0
  init_std: [0.05, 0.05, 0.5]
  use_stream_cov: true
assoc:
  mode: nn
  gate: 5.99
  new_gate: 40.0
  outlier_gate: null
  defer_new: null
filter:
  capacity: 32
  max_obs: null
  dtype: float64
  chunk: null
  full_cov: false
  fej: false
  iterations: 1
  iterate_when: null
net:
  motion: true
  measurement: false
  hetero: true
  width: 16
  depth: 2
  learn_noise: false
  affine: physical
  residual: true
  lag: false
  lag_init_s: 0.1
  range_bearing: 0
loss:
  pose: 1.0
  heading: 0.0
  landmark: 0.0
  nll: 0.05
  innovation_nll: 0.0
train:
  seed: 0
  epochs: 40
  lr: 0.003
  lr_schedule: cosine
  lr_decay: 0.1
  warmup_steps: 0
  clip_norm: 1.0
  window: 4000
  carry_state: true
  batch_size: 1
  patience: 10
  train_data: [carpark]
  val_data: []
  val_windows: false
  train_fraction: 0.55
  val_fraction: 0.15
  test_fraction: 0.3
  freeze_association: false
  group: true
  init_checkpoint: null
  freeze: []
output:
  root: results
  plots: false
