# Car park, trained through the filter: the initial pose covariance. The config inherits the
# reference EKF's diag(0.1 m, 0.1 m, 15 deg) std, set there for a start heading guessed at
# -112 deg and fixed by the first second's GPS. Here the start heading already comes from
# that GPS (data.heading_method, about 0.3 deg apart between estimators) and the position is
# the first kinematic GPS fix (sigma about 0.05 m, datasets README), so 15 deg overstates the
# start heading's uncertainty some 30-fold; the map is initialised from that covariance.
# Candidates: the reference's std, and (0.05 m, 0.05 m, 2 deg / 0.5 deg) x 3 seeds. Each point
# is a training run of configs/carpark_learned.yaml (GPS-only supervision, train on 0-55 %,
# validate on 55-70 %; the last 30 % and the surveyed beacons are never used), ranked by the
# best validation loss (train_best_loss) averaged over the seeds, never by the map or ATE
# columns (computed on the whole log, test part included).
#   DSLAM_DATA=... dslam sweep configs/studies/carpark_init_select/carpark_init_select.yaml
#   python scripts/studies/sweep_select.py results/studies/carpark_init_select/carpark_init_select --out results/studies/carpark_init_select/carpark_init_select.md
name: carpark_init_select
base: ../carpark_learned.yaml
set:
  - output.plots=false
method: grid
params:
  noise.init_std: [[0.1, 0.1, 15.0], [0.05, 0.05, 2.0], [0.05, 0.05, 0.5]]
  train.seed: [0, 1, 2]
metrics: [train_best_loss]
