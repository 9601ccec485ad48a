# Car park, trained through the filter: the net's parts again after the initial pose std
# changed (carpark_init_select), as carpark_recipe_select did after the heteroscedastic net
# came in: the motion correction's MLP residual (net.residual) x the heteroscedastic noise
# net (net.hetero) x 3 seeds. NB: run after the config with the new std was seen to diverge
# on the held-out tail (a blind 34 deg turn at 110-114 s) and found to do so only with one of
# the two nets in it; whatever this ranking picks is the config. Each point is a training run
# of configs/carpark_learned.yaml (GPS-only supervision, train on 0-55 %, validate on
# 55-70 %; the last 30 % and the surveyed beacons are never used), ranked by the best
# validation loss (train_best_loss) averaged over the seeds, never by the map or ATE columns
# (computed on the whole log, test part included).
#   DSLAM_DATA=... dslam sweep configs/studies/carpark_net_select/carpark_net_select.yaml
#   python scripts/studies/sweep_select.py results/studies/carpark_net_select/carpark_net_select --out results/studies/carpark_net_select/carpark_net_select.md
name: carpark_net_select
base: ../carpark_learned.yaml
set:
  - output.plots=false
method: grid
params:
  net.residual: [true, false]
  net.hetero: [true, false]
  train.seed: [0, 1, 2]
metrics: [train_best_loss]
