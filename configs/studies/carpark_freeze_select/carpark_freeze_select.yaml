# Car park: train with the associations frozen (train.freeze_association: the untrained
# filter's nearest-neighbour decisions as known ids, so that the loss is smooth in the
# parameters) against the config (nearest neighbour inside training). Why: trained on the
# whole log (configs/carpark_map.yaml) every run's TRAINING loss jumps by +0.4 to +20 in one
# epoch and 4 of 9 runs never recover; association flips are the suspected cause.
# Rule, written before any run of this sweep (commit history):
# - every run (these 9 and the config's 9: seeds 0-2 in carpark_innov_select, 3-8 in
#   carpark_seed_replicate) is scored by the SAME validation loss (pose 1, nll 0.05, GPS,
#   55-70 % of the log) with the kept checkpoint run as dslam eval runs it, i.e. with
#   nearest-neighbour association (scripts/studies/nn_val_rescore.py): a frozen run's own
#   validation loss is computed on frozen associations and so is not comparable;
# - adopt freeze_association into configs/carpark_learned.yaml if its mean over seeds 0-8
#   is lower than the config's; then the config's seed is the lowest of seeds 0-2 and the
#   note reports the procedure (best of 3) over seeds 0-2, 3-5, 6-8 as for the config;
# - either way, the test numbers (map, last 30 %) of all 18 runs are read only after the
#   decision, and reported.
#   DSLAM_DATA=... dslam sweep configs/studies/carpark_freeze_select/carpark_freeze_select.yaml --out results/studies/carpark_freeze_select/carpark_freeze_select
#   python scripts/studies/nn_val_rescore.py   (after the sweeps carpark_innov_select and carpark_seed_replicate)
name: carpark_freeze_select
base: ../../carpark_learned.yaml
set:
  - output.plots=false
  - train.freeze_association=true
method: grid
params:
  train.seed: [0, 1, 2, 3, 4, 5, 6, 7, 8]
metrics: [train_best_loss]
