# UTIAS MRCLAM, hand-tuned baseline EKF-SLAM (known association by barcode).
# How it was tuned: measurement noise from the datasets README (range sigma
# 0.08-0.18 m, bearing 0.006-0.024 rad -> 0.15 m, 1.5 deg); odometry noise, additive
# pose noise and the outlier gate chosen by a 45-point grid on Dataset1 robots 1-3
# only (scripts/studies/tune_utias.py -> results/studies/utias_baseline/utias_tuning.csv, best mean ATE); robots 4
# and 5 were never looked at while tuning.
name: utias
data:
  spec: utias/MRCLAM_Dataset1/Robot1
motion:
  model: unicycle
sensor:
  bearing_offset_deg: 0.0
  range_min_m: 0.0
  range_max_m: 10.0
noise:
  control_std: [0.1, 10.0]     # v [m/s], omega [deg/s]
  pose_std: [0.0, 0.0, 0.0]    # additive [m/sqrt(s), m/sqrt(s), deg/sqrt(s)]
  range_std_m: 0.15
  bearing_std_deg: 1.5
  init_std: [0.0, 0.0, 0.0]    # the first ground-truth pose fixes the frame
assoc:
  mode: known
  outlier_gate: 36.0           # reject updates with NIS > 36 (gross range outliers)
filter:
  capacity: 20
  dtype: float64
recover:
  enable: true                 # re-localise against the map when it is lost (docs/recovery.md); it never
                               # fires on Dataset1 robots 1-5 (these runs are the filter without it, to the bit)
