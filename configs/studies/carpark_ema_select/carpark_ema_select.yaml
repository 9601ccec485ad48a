# Car park, trained through the filter: validating and keeping a running average of the
# parameters (train.ema_decay) instead of the raw parameters of one epoch. The validation loss
# of configs/carpark_learned.yaml (as it was then) jumps 2-3x between neighbouring epochs late in training
# (its results/carpark_learned/train_log.csv: val_pose 0.009-0.065 over epochs 16-33 at a small
# learning rate), so early stopping picks one epoch of a noisy curve. Each point is a training
# run of configs/carpark_learned.yaml (GPS-only supervision, train on 0-55 % of the log,
# validate on 55-70 %; the last 30 % and the surveyed beacons are never used), x 3 seeds.
# Ranked like every car-park sweep, by the best validation loss (train_best_loss) averaged over
# the seeds, never by the map or ATE columns (computed on the whole log, test part included).
# Decided before the run: the config takes the average only if a decay beats decay 0 (the
# config's own group, rerun: its seeds must reproduce carpark_filter_select's hetero group).
#   DSLAM_DATA=... dslam sweep configs/studies/carpark_ema_select/carpark_ema_select.yaml --out results/studies/carpark_ema_select/carpark_ema_select
#   python scripts/studies/sweep_select.py results/studies/carpark_ema_select/carpark_ema_select --out results/studies/carpark_ema_select/carpark_ema_select.md
name: carpark_ema_select
base: ../../carpark_learned.yaml
set:
  - output.plots=false
  - net.clip_inputs=false     # the nets saw the raw inputs when this ran (before net.clip_inputs)
  - loss.innovation_nll=0.0   # as the base config was when this ran (results/studies/carpark_ema_select/carpark_ema_select/base_config.yaml)
method: grid
params:
  train.ema_decay: [0.0, 0.5, 0.8, 0.9]
  train.seed: [0, 1, 2]
metrics: [train_best_loss]
