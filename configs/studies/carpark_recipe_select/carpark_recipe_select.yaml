# Car park, trained through the filter: the training recipe again, now that the model has the
# heteroscedastic noise net (carpark_filter_select). In carpark_heading_select seed 1 diverged
# at epochs 7-8 in five of six groups (validation pose loss 0.1 -> 2.5 m^2; early stopping
# then keeps epoch 1), so this grid asks whether a smaller learning rate or no MLP residual
# on the motion correction trains more reliably: train.lr x net.residual x 3 seeds. Each
# point is a training run of configs/carpark_learned.yaml (GPS-only supervision, train on
# 0-55 %, validate on 55-70 %; the last 30 % and the surveyed beacons are never used),
# ranked by the best validation loss (train_best_loss) averaged over the seeds, never by the
# map or ATE columns (computed on the whole log, test part included).
#   DSLAM_DATA=... dslam sweep configs/studies/carpark_recipe_select/carpark_recipe_select.yaml --out results/studies/carpark_recipe_select/carpark_recipe_select
#   python scripts/studies/sweep_select.py results/studies/carpark_recipe_select/carpark_recipe_select --out results/studies/carpark_recipe_select/carpark_recipe_select.md
name: carpark_recipe_select
base: ../../carpark_learned.yaml
set:
  - output.plots=false
  - net.clip_inputs=false     # the nets saw the raw inputs when this ran (before net.clip_inputs)
  - loss.innovation_nll=0.0   # as the base config was when this ran (results/studies/carpark_recipe_select/carpark_recipe_select/base_config.yaml)
method: grid
params:
  train.lr: [0.001, 0.003]
  net.residual: [true, false]
  train.seed: [0, 1, 2]
metrics: [train_best_loss]
