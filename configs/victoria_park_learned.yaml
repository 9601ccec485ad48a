# Victoria Park (victoriaPark-full.g2o), the noise learned through the filter from the
# innovation likelihood alone (loss.innovation_nll; every truth / reference loss 0): there is
# no ground truth, and the batch reference (batch_reference_*.csv) is for evaluation only; it
# enters neither training nor the choice of this config. Trained on the first 70 % of the
# log (carried state, windows of 1000 poses), validated (early stopping, and the choice among
# the candidates of docs/victoria_park.md) by the innovation likelihood on the last 30 %, the
# filter run from the start. This was candidate B2, picked by Rule 2 of docs/victoria_park.md
# (a revision written after the first rule, the plain innovation NLL per update, failed: it
# was decided by the few largest innovations): the lowest held-out contaminated-Gaussian
# innovation NLL (loss.innovation_outlier_nll 9.438), which B2 is also trained and
# early-stopped with: FEJ, heteroscedastic noise (per-step scales from the control and the
# observation). Since round 3 it is B3: B2 trained longer (30 epochs, patience 8), which
# Rule 2 scores a little better (-4.155 against B2's -4.140). results/victoria_park.md,
# written by scripts/studies/victoria_park_report.py,
# has every candidate against the reference.
# The odometry is read with dtheta x1.02 (data.odom_scale below): the scale Rule 7 of
# docs/victoria_park.md chose for B3 by the innovation score (results/victoria_park_scale.md),
# and since Rule 8 the model is B3's recipe retrained on data read at that scale (candidate
# B3s; Rule 2 on the validation part, -4.2027 against -4.2022 for B3 with the scale:
# results/victoria_park_rule8.md), so dslam train of this config makes it.
# Starting point (issue 26): the file's loose constant information matrices not used
# (noise.use_stream_cov false), control std [0.02 m, 0.01 m, 1.0 deg] per step, range 0.3 m,
# bearing 1.5 deg.
#   DSLAM_DATA=... dslam train configs/victoria_park_learned.yaml
#   DSLAM_DATA=... dslam eval --config configs/victoria_park_learned.yaml \
#       --checkpoint results/victoria_park_learned/checkpoint.eqx --data victoria_park/full
# Without association: --data victoria_park/noassoc --set assoc.mode=nn (or =jcbb); the gates
# for that were chosen by Rule 3 (truth-free): scripts/studies/victoria_park_assoc_select.py.
base: victoria_park.yaml
name: victoria_park_learned
data:
  odom_scale: [1.0, 1.02]      # Rules 7 and 8 of docs/victoria_park.md (dx, dy x1; dtheta x1.02)
filter:
  fej: true                    # candidates B2 / B3 (Rule 2, docs/victoria_park.md)
  iterations: 1
  capacity: 200                # 151 landmarks + a margin for spurious ones without association
noise:
  use_stream_cov: false
  control_std: [0.02, 0.01, 1.0]
  range_std_m: 0.3
  bearing_std_deg: 1.5
  init_std: [0.0, 0.0, 0.0]
assoc:
  mode: known
  gate: 27.63                  # noassoc only (known association: only for observations without an id): Rule 4 of
  new_gate: 100.0              # docs/victoria_park.md (Rule 3: 13.82 / 100), results/victoria_park_assoc4.md
  # assoc.defer_new: not set. Round 3's extension of Rule 3 scored defer_new 1.0 best on noassoc,
  # but this config is also the training config, and training with it stops on a NaN in the
  # validation run after epoch 1 (docs/victoria_park.md, round 3): left off.
net:
  motion: false
  measurement: false
  hetero: true                 # per-step noise scales from the control and the observation
  width: 32
  depth: 2
  affine: both
  residual: true
  learn_noise: true
loss:
  pose: 0.0
  heading: 0.0
  landmark: 0.0
  nll: 0.0
  innovation_nll: 1.0
  innovation_outlier_nll: 9.438  # Rule 2's contaminated Gaussian: C0 = gate/2 + log(100 m * 2 pi)
train:
  seed: 0
  epochs: 30                   # candidate B3 (round 3 of docs/victoria_park.md): B2 trained longer
  lr: 0.03
  lr_schedule: cosine
  lr_decay: 0.1
  clip_norm: 1.0
  window: 1000
  carry_state: true
  batch_size: 1
  patience: 8
  train_data: [victoria_park/full]
  val_data: []
  train_fraction: 0.7
  val_fraction: 0.3
  test_fraction: 0.0
