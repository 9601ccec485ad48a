# Filter-noise grid on the ACFR car park (needs $DSLAM_DATA/carpark/).
# 4 x 4 x 4 x 4 = 256 points, all numeric: ONE group -> one data load, one compile,
# chunks of points_per_chunk evaluated as single vmap-batched calls.
#   dslam sweep configs/sweeps/carpark_noise.yaml
# No base file: the schema defaults are the car park's published reference EKF
# settings (sigma_v 0.7 m/s, sigma_steer 7 deg, 0.10 m, 1 deg, init (0.1, 0.1, 15 deg),
# chi2 gate 5.99, Ackermann with L/H/a/b of the utility car, bearing offset +90 deg).
name: carpark_noise
data: carpark
method: grid
points_per_chunk: 64
params:
  noise.control_std[0]: {logspace: [0.2, 2.0, 4]}   # speed std [m/s]
  noise.control_std[1]: {logspace: [2.0, 20.0, 4]}  # steering std [deg]
  noise.range_std_m: [0.05, 0.1, 0.2, 0.4]
  noise.bearing_std_deg: [0.5, 1.0, 2.0, 4.0]
metrics: [landmark_rmse_m, ate_rmse_m, landmark_aligned_rmse_m, {nees_inside: max}]
