# Car park, the split protocol (configs/carpark_learned.yaml): its selection procedure ("train three
# seeds, keep the lowest validation loss") on three more groups of fresh seeds, 9-11, 12-14, 15-17, so
# that the procedure's rate is read over six groups instead of three (scripts/studies/carpark_replicate.py).
# Decided before the run: a study only; whatever it shows, the config and its checkpoint stay as they
# are, and every group is reported.
#   DSLAM_DATA=... dslam sweep configs/studies/carpark_replicate/carpark_split_replicate.yaml
#   python scripts/studies/carpark_replicate.py
name: carpark_split_replicate
base: ../carpark_learned.yaml
set:
  - output.plots=false
method: grid
params:
  train.seed: [9, 10, 11, 12, 13, 14, 15, 16, 17]
metrics: [train_best_loss]
