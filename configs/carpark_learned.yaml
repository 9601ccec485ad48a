# Car park, trained through the filter with the GPS trajectory as the ONLY supervision.
# The surveyed beacons never enter training or model selection. The log is split in
# time: train on the first 55 %, select (early stopping) on 55-70 %, and the last 30 %
# is held out entirely; the map is scored against estbeac afterwards.
# Model choice: of the ablation variants (scripts/ablation.py: learned noise, motion
# correction, measurement correction, all; 3 seeds each) the motion correction had the
# lowest mean validation loss on 55-70 % of the log, so that is this config. A 3 x 3 sweep of
# train.lr x net.width (3 seeds each; configs/studies/carpark_learned_select/carpark_learned_select.yaml, ranked by
# scripts/studies/sweep_select.py -> results/studies/carpark_learned_select/carpark_learned_select.md) keeps lr 0.003 and width 16;
# the seed is the one with the lowest validation loss of the three (as on UTIAS). A 2 x 2 sweep of
# filter.iterations x net.hetero (configs/studies/carpark_filter_select/carpark_filter_select.yaml -> results/studies/carpark_filter_select/carpark_filter_select.md)
# adds the heteroscedastic noise net (the iterated EKF lost). The innovation NLL beside the pose loss
# (configs/studies/carpark_innov_select/carpark_innov_select.yaml -> results/studies/carpark_innov_select/carpark_innov_select.md: weights 0 / 0.1 / 1, every
# run scored with the weights pose 1, nll 0.05) adds loss.innovation_nll 0.1 (-0.0597 +- 0.0075 against
# -0.0583 +- 0.0023 without: inside the seeds' spread; the rule fixed before the run was "a weight that
# beats 0"). The laser's time stamps shifted by -25 ms (data.laser_time_offset_s: the hypothesis that a scan is
# older than its stamp, which the dataset does not document; configs/studies/carpark_latency_select/carpark_latency_select.yaml ->
# results/studies/carpark_latency_select/carpark_latency_select.md: offsets 0 / -25 / -50 / -75 ms x seeds 0-2 by the mean validation loss,
# -0.4788 +- 0.0331 against -0.4682 +- 0.0050 at 0, inside the seeds' spread; the rule fixed before the runs was
# "the lowest mean, if not 0"), and its seed 0 (the lowest validation loss of its three).
#   DSLAM_DATA=... dslam train configs/carpark_learned.yaml
#   DSLAM_DATA=... dslam eval --config configs/carpark_learned.yaml \
#       --checkpoint results/carpark_learned/checkpoint.eqx --data carpark
base: carpark_thesis.yaml
name: carpark_learned
data:
  spec: carpark
  max_time_s: null             # the whole log (125 s)
  laser_time_offset_s: -0.025  # laser latency (results/studies/carpark_latency_select/carpark_latency_select.md)
net:
  motion: true                 # speed gain + steering offset (+ a small MLP residual)
  affine: physical
  residual: true
  measurement: false           # (range / bearing bias: worse on validation)
  hetero: true                 # per-step noise scales (chosen by validation: results/studies/carpark_filter_select/carpark_filter_select.md)
  clip_inputs: false           # raw net inputs (the clip lost on validation by 1e-4: results/studies/carpark_replicate/carpark_replicate.md)
  lag: false
  width: 16
  depth: 2
  learn_noise: false           # the reference noise settings
loss:
  pose: 1.0                    # GPS positions (no heading truth)
  heading: 0.0
  landmark: 0.0                # the beacons are evaluation only
  nll: 0.05
  innovation_nll: 0.1          # the laser observations' likelihood (no ground truth; see above)
train:
  seed: 0                      # lowest validation loss of seeds 0-2 (results/studies/carpark_latency_select/carpark_latency_select.md)
  epochs: 40
  lr: 0.003
  lr_schedule: cosine
  lr_decay: 0.1
  clip_norm: 1.0
  window: 4000
  carry_state: true
  batch_size: 1
  patience: 10
  train_data: [carpark]
  val_data: []
  train_fraction: 0.55
  val_fraction: 0.15
  test_fraction: 0.30
