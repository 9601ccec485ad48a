# Random search over the filter noise and the known-association outlier gate on
# UTIAS MRCLAM Dataset1 / Robot1 (needs $DSLAM_DATA/utias/MRCLAM_Dataset1/).
# All keys numeric: one group, batched.
#   dslam sweep configs/sweeps/utias_noise.yaml [--data utias/MRCLAM_Dataset1/Robot3]
name: utias_noise
data: utias/MRCLAM_Dataset1/Robot1
set:
  - motion.model=unicycle          # the odometry is (v [m/s], omega [rad/s])
  - sensor.bearing_offset_deg=0.0
  - sensor.range_min_m=0.0
  - sensor.range_max_m=10.0
  - assoc.mode=known               # barcodes identify the landmarks
  - filter.capacity=16
  - noise.control_std=[0.1, 10.0]
  - noise.init_std=[0.01, 0.01, 1.0]
method: random
num_points: 64
seed: 0
params:
  noise.control_std[0]: {loguniform: [0.01, 0.5]}   # v std [m/s]
  noise.control_std[1]: {loguniform: [1.0, 60.0]}   # omega std [deg/s]
  noise.range_std_m: {loguniform: [0.03, 0.5]}
  noise.bearing_std_deg: {loguniform: [0.3, 5.0]}
  assoc.outlier_gate: {uniform: [9.0, 100.0]}       # reject updates with NIS above this
metrics: [ate_aligned_rmse_m, ate_rmse_m, landmark_rmse_m]
