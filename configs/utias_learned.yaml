# UTIAS MRCLAM, trained through the filter: Dataset1 robots 1-3 train, robot 4 selects
# (early stopping, and the choice below), robot 5 is the test. The correction learns what
# the datasets README describes: commanded velocities that lead the truth (a first-order
# lag) with gains below one, per-sensor range / bearing biases and the noise levels; and
# the cameras' range error that grows towards the image edge (net.range_bearing; see
# results/studies/utias_range_error/utias_range_error.md). Stale repeated readings are dropped (data.drop_repeats_s).
# The filter is the first-estimates Jacobian EKF (filter.fej): it does not gain spurious
# information on the global heading, which a standard EKF does after long blind stretches.
# New landmarks wait while the heading is poorly known against the map (assoc.defer_new:
# after a blind stretch they would be placed in the drifted frame).
# The process and measurement noise get per-step scales from a small net (net.hetero).
# The start pose covariance is learned from 1 cm / 0.5 deg (noise.init_std; from 0, a log-std at
# its 1e-12 floor, it had a zero gradient and never moved, and the first second's NEES was in the
# hundreds to 5e5).
# Chosen by scripts/studies/utias_select.py (results/studies/utias_select/utias_select.md): of 22 candidates x 3 seeds (and two start candidates),
# the lowest mean robot-4 ATE (FEJ, deferred initialisation, heteroscedastic noise, pose NLL
# weight 0.05, whole-run validation); then, by a rule fixed before they ran, the start candidate
# '+init' in its place (robot-4 ATE 0.165 against 0.158 m, within 10 %, and robot-4 NEES 1.82
# against 26.8, inside the bounds); then the seed with the lowest robot-4 ATE (seed 1).
# Robot 5 played no part in the choice. A challenger written later, the camera stamps read 0.28 s earlier
# (data.camera_time_offset_s, chosen on robots 1-3 by scripts/studies/utias_latency_scan.py), lost on robot 4
# (0.205 against 0.165 m) and is not adopted.
# The divergence recovery (recover.enable, from utias.yaml; docs/recovery.md) was added after training; it
# never fires on Dataset1 robots 1-5, so those runs and the committed numbers are unchanged to the bit.
#   DSLAM_DATA=... dslam train configs/utias_learned.yaml
#   DSLAM_DATA=... dslam eval --config configs/utias_learned.yaml \
#       --checkpoint results/utias_learned/checkpoint.eqx --data utias/MRCLAM_Dataset1/Robot5
base: utias.yaml
name: utias_learned
filter:
  fej: true                    # first-estimates Jacobian EKF (selected on robot 4)
assoc:
  defer_new: 1.0               # deferred landmark initialisation (factor fixed a priori; selected on robot 4)
noise:
  init_std: [0.01, 0.01, 0.5]  # start pose std [m, m, deg]: where learning starts (learned over seeds 0-2: 3.7-4.8 / 8.1-8.8 mm, 0.56-0.58 deg)
data:
  drop_repeats_s: 2.0          # stale camera readings (exact repeats of an earlier reading)
net:
  motion: true
  affine: both                 # gain and offset on v and omega
  residual: false
  measurement: true            # range / bearing bias
  hetero: true                 # per-step noise scales (selected on robot 4)
  clip_inputs: false           # raw net inputs (clipped: robot 4 0.174 +- 0.010 m, lost; results/studies/utias_select/utias_select.md)
  lag: true                    # commanded -> achieved velocity lag
  lag_init_s: 0.1
  range_bearing: 4             # range scale polynomial in the bearing (the camera's range error)
  width: 16
  depth: 2
  learn_noise: true
loss:
  pose: 1.0                    # Vicon positions
  heading: 1.0                 # Vicon heading [rad^2]
  landmark: 0.0
  nll: 0.05                    # keep the covariances honest (held-out NEES)
  innovation_nll: 0.0
train:
  seed: 1                      # selected on robot 4 (results/studies/utias_select/utias_select.md)
  epochs: 20
  lr: 0.01
  lr_schedule: cosine
  lr_decay: 0.1
  clip_norm: 1.0
  window: 3000
  carry_state: false           # windows restart at the Vicon pose with an empty map
  batch_size: 4
  patience: 8
  train_data: [utias/MRCLAM_Dataset1/Robot1, utias/MRCLAM_Dataset1/Robot2, utias/MRCLAM_Dataset1/Robot3]
  val_data: [utias/MRCLAM_Dataset1/Robot4]
  val_windows: false           # robot 4 as one whole run (windowed validation: worse on robot 4)
