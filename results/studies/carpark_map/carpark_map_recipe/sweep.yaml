# Car park, the map protocol (configs/carpark_map.yaml: the whole log's GPS, no validation part):
# the training recipe. Why: with no validation part, early stopping watches the TRAINING loss,
# and it ended 4 of the 9 seeds at epochs 14-18 (keeping epochs 4-8) after a one-epoch jump;
# early stopping on the training loss does not regularise, it only gives up on epochs. So:
# train.patience 10 (the config) or 40 (= train.epochs: every epoch runs, the lowest training
# loss is kept), crossed with train.lr 0.003 (the config) or 0.001 (smaller steps, against the jumps).
# Rule, written before any run of this sweep (commit history):
# - score: the mean over seeds 0-8 of train_best_loss (the protocol's own objective: GPS only),
#   ranked by scripts/studies/sweep_select.py; the lowest arm becomes configs/carpark_map.yaml's recipe;
# - with the same lr, patience 40 cannot score worse than 10 (the same first epochs; the best is
#   kept), so this choice is really between the two learning rates, both with every epoch run;
# - the reported map number stays seed 2's (fixed in configs/carpark_map.yaml before its first
#   run); met only if seed 2 of the chosen arm maps <= 0.12 m with 15/15 matched and <= 4 spurious;
#   the 9-seed spread is reported beside it;
# - the maps of all 36 runs are read only after the choice, and reported.
# Not clean: this follows the 9-seed map table of the config, where the runs that stopped early
# were the ones with bad maps.
#   DSLAM_DATA=... dslam sweep configs/studies/carpark_map/carpark_map_recipe.yaml
#   python scripts/studies/sweep_select.py results/studies/carpark_map/carpark_map_recipe --out results/studies/carpark_map/carpark_map_recipe.md
name: carpark_map_recipe
base: ../carpark_map.yaml
set:
  - output.plots=false
method: grid
params:
  train.lr: [0.003, 0.001]
  train.patience: [10, 40]
  train.seed: [0, 1, 2, 3, 4, 5, 6, 7, 8]
metrics: [train_best_loss]
