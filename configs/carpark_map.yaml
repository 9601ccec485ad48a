# Car park, the MAP protocol of issue 4 (section 7): "train with the GPS trajectory as the
# only supervision; the surveyed beacons never enter training or model selection; evaluate
# the landmark map against estbeac". The held-out ATE ("when training only on the first
# 70 %") is a separate protocol: configs/carpark_learned.yaml. This config is that one with
# the whole log's GPS as the training data: same model, loss, optimiser, epochs and seed
# (seed 2, the one the split protocol's validation chose then; its seed is now 0, and this one stays 2,
# pinned below). There is no validation part, so
# the checkpoint is the epoch with the lowest training loss (dslam.learn.train).
# The trajectory is in-sample here: this run's ATE (whole log or last 30 %) is NOT a claim.
# The beacons are still untouched by training and selection, so the map is.
#
# Written, with its rule, BEFORE any run of it (commit history): this config and its
# checkpoint are committed whatever they give; the reported map number is seed 2's, with
# seeds 0-8 (configs/studies/carpark_map/carpark_map_seeds.yaml) beside it as the procedure's spread;
# the 0.12 m target counts as met only if seed 2 has map RMSE <= 0.12 m, 15/15 beacons and
# <= 4 spurious landmarks, and the note says too whether the 9-seed mean is under 0.12 m.
#   DSLAM_DATA=... dslam train configs/carpark_map.yaml
#   DSLAM_DATA=... dslam eval --config configs/carpark_map.yaml \
#       --checkpoint results/carpark_map/checkpoint.eqx --data carpark
#
# Recipe: train.patience 40 (every epoch runs, the lowest training loss is kept), chosen by the
# pre-registered sweep configs/studies/carpark_map/carpark_map_recipe.yaml (mean training loss over seeds 0-8:
# -0.5435 against -0.4886 with the split config's patience 10, which stopped 4 of 9 seeds after a
# one-epoch jump; lr 0.001 lost, -0.4467); results/studies/carpark_map/carpark_map_recipe.md. Seed 2 ran all 40
# epochs either way, so its run and map are unchanged.
base: carpark_learned.yaml
name: carpark_map
# The laser latency (data.laser_time_offset_s, -25 ms) comes with the base config, as every other choice of it does;
# the seed stays 2, fixed by this protocol's rule before its first run (the base config's seed is now 0).
train:
  seed: 2                      # fixed by this protocol's rule (above), whatever the base config's seed
  patience: 40                 # = train.epochs: no early stop on the training loss (carpark_map_recipe)
  train_fraction: 1.0          # the whole log's GPS (the map protocol)
  val_fraction: 0.0
  test_fraction: 0.0
