# dslam config, config_hash: 5be84ff9705a
name: victoria_park_learned
data:
  spec: victoria_park/full
  max_time_s: null
  initial_heading_deg: null
  heading_from_gps_s: 1.0
  heading_method: odometry
  pole_radius_m: 0.0
  min_intensity: 1
  laser_time_offset_s: 0.0
  camera_time_offset_s: 0.0
  drop_repeats_s: null
  odom_scale: [1.0, 1.02]
  odom_shift_s: 0.0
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
  clutter_per_frame: 0.0
  twin_beacons_m: null
motion:
  model: se2
  wheelbase_m: 2.83
  encoder_offset_m: 0.76
  laser_forward_m: 3.78
  laser_side_m: 0.5
sensor:
  offset_x_m: 0.0
  offset_y_m: 0.0
  bearing_offset_deg: 0.0
  range_min_m: 0.0
  range_max_m: 100.0
noise:
  control_std: [0.02, 0.01, 1.0]
  pose_std: [0.0, 0.0, 0.0]
  range_std_m: 0.3
  bearing_std_deg: 1.5
  init_std: [0.0, 0.0, 0.0]
  use_stream_cov: false
assoc:
  mode: known
  gate: 27.63
  new_gate: 100.0
  outlier_gate: null
  defer_new: null
  gate_inflation_range_m: 0.0
  gate_inflation_bearing_deg: 0.0
  defer_new_known: true
  jcbb_candidates: 4
  jcbb_max_nodes: 2000
filter:
  capacity: 200
  max_obs: null
  dtype: float64
  chunk: null
  full_cov: false
  fej: true
  iterations: 1
  iterate_when: null
net:
  motion: false
  measurement: false
  hetero: true
  width: 32
  depth: 2
  learn_noise: true
  affine: both
  residual: true
  clip_inputs: false
  lag: false
  lag_init_s: 0.1
  range_bearing: 0
loss:
  pose: 0.0
  heading: 0.0
  landmark: 0.0
  nll: 0.0
  innovation_nll: 1.0
  innovation_outlier_nll: 9.438
train:
  seed: 0
  epochs: 30
  lr: 0.03
  lr_schedule: cosine
  lr_decay: 0.1
  warmup_steps: 0
  clip_norm: 1.0
  window: 1000
  carry_state: true
  batch_size: 1
  patience: 8
  train_data: [victoria_park/full]
  val_data: []
  val_windows: false
  train_fraction: 0.7
  val_fraction: 0.3
  test_fraction: 0.0
  ema_decay: 0.0
  freeze_association: false
  group: true
  init_checkpoint: null
  freeze: []
output:
  root: results
  plots: true
recover:
  enable: false
  frames: 10
  min_rejected: 1
  reject_frac: 1.0
  pose_std: [1.0, 1.0, 20.0]
