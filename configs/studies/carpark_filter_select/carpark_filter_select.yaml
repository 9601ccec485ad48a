# Car park, trained through the filter: the filter and noise variants that the UTIAS
# selection tried and the car park had not, each a training run of configs/carpark_learned.yaml
# (GPS-only supervision, train on 0-55 % of the log, validate on 55-70 %; the last 30 % and
# the surveyed beacons are never used): the iterated EKF (filter.iterations 3) and the
# heteroscedastic noise net (net.hetero), x 3 seeds. Ranked like carpark_learned_select, by the
# best validation loss (train_best_loss) averaged over the seeds, never by the map or ATE
# columns (computed on the whole log, test part included). The group (1, false) is the
# config's own, rerun (its seeds must reproduce carpark_learned_select's lr 0.003 / width 16).
#   DSLAM_DATA=... dslam sweep configs/studies/carpark_filter_select/carpark_filter_select.yaml --out results/studies/carpark_filter_select/carpark_filter_select
#   python scripts/studies/sweep_select.py results/studies/carpark_filter_select/carpark_filter_select --out results/studies/carpark_filter_select/carpark_filter_select.md
name: carpark_filter_select
base: ../../carpark_learned.yaml
set:
  - output.plots=false
  - net.clip_inputs=false     # the nets saw the raw inputs when this ran (before net.clip_inputs)
  - loss.innovation_nll=0.0   # as the base config was when this ran (results/studies/carpark_filter_select/carpark_filter_select/base_config.yaml)
method: grid
params:
  filter.iterations: [1, 3]
  net.hetero: [false, true]
  train.seed: [0, 1, 2]
metrics: [train_best_loss]
