# Car park, trained through the filter: learning rate x network width x seed, every point a
# training run of configs/carpark_learned.yaml (GPS-only supervision, train on 0-55 % of the
# log, validate on 55-70 %; the last 30 % and the surveyed beacons are never used). Rank by
# the best validation loss (train_best_loss) averaged over the seeds; never by the map or
# the ATE columns, which the evaluation computes on the whole log, test part included.
#   DSLAM_DATA=... dslam sweep configs/studies/carpark_learned_select/carpark_learned_select.yaml
name: carpark_learned_select
base: ../carpark_learned.yaml
set:
  - output.plots=false
method: grid
params:
  train.lr: [0.001, 0.003, 0.01]
  net.width: [8, 16, 32]
  train.seed: [0, 1, 2]
metrics: [train_best_loss]
