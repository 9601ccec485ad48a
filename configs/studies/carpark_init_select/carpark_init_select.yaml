# NOT A CLEAN SELECTION, AND NOT ADOPTED. A small start-heading std was already a candidate in an
# earlier stop (1 deg, standard EKF, without the heteroscedastic net), conceived after the FEJ
# filter's map had been looked at on the test beacons, and rejected for that reason (README,
# Results). This sweep repeats it on the current config; it was run before that was
# remembered. It is kept as a record: the validation loss prefers the small std on every seed
# (-0.0893 +- 0.0012 against -0.0583 +- 0.0023), the map gets better on all six runs and the
# held-out tail diverges in five (README, Results).
#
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
#   DSLAM_DATA=... dslam sweep configs/studies/carpark_init_select/carpark_init_select.yaml --out results/studies/carpark_init_select/carpark_init_select
#   python scripts/studies/sweep_select.py results/studies/carpark_init_select/carpark_init_select --out results/studies/carpark_init_select/carpark_init_select.md
name: carpark_init_select
base: ../../carpark_learned.yaml
set:
  - output.plots=false
  - net.clip_inputs=false     # the nets saw the raw inputs when this ran (before net.clip_inputs)
  - loss.innovation_nll=0.0   # as the base config was when this ran (results/studies/carpark_init_select/carpark_init_select/base_config.yaml)
method: grid
params:
  noise.init_std: [[0.1, 0.1, 15.0], [0.05, 0.05, 2.0], [0.05, 0.05, 0.5]]
  train.seed: [0, 1, 2]
metrics: [train_best_loss]
