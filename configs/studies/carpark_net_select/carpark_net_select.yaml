# A RECORD ONLY: this followed carpark_init_select, whose winner is not adopted (see there), so
# its base was configs/carpark_learned.yaml with noise.init_std [0.05, 0.05, 0.5] (in that file
# at the time; no longer: `set:` below now carries it, so the points resolve as they ran).
#
# Car park, trained through the filter: the net's parts again after the initial pose std
# changed (carpark_init_select), as carpark_recipe_select did after the heteroscedastic net
# came in: the motion correction's MLP residual (net.residual) x the heteroscedastic noise
# net (net.hetero) x 3 seeds. NB: run after the config with the new std was seen to diverge
# on the held-out tail (a blind 34 deg turn at 110-114 s), with either of the two nets in it
# (with both zeroed it does not); it was to decide the config, and kept residual and
# heteroscedastic net (-0.0893 against -0.0824 and worse). Each point is a training run
# of configs/carpark_learned.yaml (GPS-only supervision, train on 0-55 %, validate on
# 55-70 %; the last 30 % and the surveyed beacons are never used), ranked by the best
# validation loss (train_best_loss) averaged over the seeds, never by the map or ATE columns
# (computed on the whole log, test part included).
#   DSLAM_DATA=... dslam sweep configs/studies/carpark_net_select/carpark_net_select.yaml --out results/studies/carpark_net_select/carpark_net_select
#   python scripts/studies/sweep_select.py results/studies/carpark_net_select/carpark_net_select --out results/studies/carpark_net_select/carpark_net_select.md
name: carpark_net_select
base: ../../carpark_learned.yaml
set:
  - output.plots=false
  - net.clip_inputs=false     # the nets saw the raw inputs when this ran (before net.clip_inputs)
  - loss.innovation_nll=0.0   # as the base config was when this ran (results/studies/carpark_net_select/carpark_net_select/base_config.yaml)
  - noise.init_std=[0.05, 0.05, 0.5]
method: grid
params:
  net.residual: [true, false]
  net.hetero: [true, false]
  train.seed: [0, 1, 2]
metrics: [train_best_loss]
