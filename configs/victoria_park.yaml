# Victoria Park as a pose-landmark graph (victoriaPark-full.g2o): SE(2) odometry
# increments with the file's information matrices as per-step noise, landmark
# observations converted to range-bearing with propagated noise, known association.
# Use --data victoria_park/noassoc --set assoc.mode=nn for nearest-neighbour association.
name: victoria_park
data:
  spec: victoria_park/full
motion:
  model: se2
sensor:
  bearing_offset_deg: 0.0      # g2o observations are in the robot frame, x forward
  range_min_m: 0.0
  range_max_m: 100.0
noise:
  control_std: [0.1, 0.1, 2.6] # used only without stream covariances [m, m, deg]
  range_std_m: 0.8
  bearing_std_deg: 4.0
  init_std: [0.0, 0.0, 0.0]    # the graph's first pose fixes the frame
  use_stream_cov: true         # the g2o information matrices (scaled by 1.0)
assoc:
  mode: known
  gate: 5.99
  new_gate: 40.0
filter:
  capacity: 160
  dtype: float64
