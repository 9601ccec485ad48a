# Car park, trained through the filter: the innovation NLL (loss.innovation_nll, the laser
# observations' likelihood under the filter; no ground truth) beside the GPS pose loss. On the
# simulator it was what made the learned speed gain and steering bias come out right over 24
# random injected errors (results/studies/sim_recovery/sim_recovery.md); the car park had never been trained with it.
# Each point is a training run of configs/carpark_learned.yaml (GPS-only supervision, train on
# 0-55 % of the log, validate on 55-70 %; the last 30 % and the surveyed beacons are never used),
# x 3 seeds. The runs' own validation losses include the innovation term with their own weight,
# so they are not comparable: the ranking recomputes every run's validation loss with the
# config's weights (pose 1, nll 0.05) at the epoch it keeps, mean over seeds
# (scripts/studies/sweep_select.py --terms). Decided before the run: the config takes the innovation NLL
# only if a weight beats weight 0 (the config's own group, rerun).
#   DSLAM_DATA=... dslam sweep configs/studies/carpark_innov_select/carpark_innov_select.yaml --out results/studies/carpark_innov_select/carpark_innov_select
#   python scripts/studies/sweep_select.py results/studies/carpark_innov_select/carpark_innov_select --terms pose=1,nll=0.05 \
#       --out results/studies/carpark_innov_select/carpark_innov_select.md
name: carpark_innov_select
base: ../../carpark_learned.yaml
set:
  - output.plots=false
  - net.clip_inputs=false     # the nets saw the raw inputs when this ran (before net.clip_inputs)
method: grid
params:
  loss.innovation_nll: [0.0, 0.1, 1.0]
  train.seed: [0, 1, 2]
metrics: [train_best_loss]
