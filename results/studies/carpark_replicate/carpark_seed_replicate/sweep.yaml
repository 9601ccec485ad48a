# Car park: how much of the config's test result is the seed? The config's procedure is
# "train seeds 0, 1, 2 and keep the lowest validation loss" (results/studies/carpark_innov_select/carpark_innov_select.md:
# seed 2, map 0.130 m, last 30 % 0.144 m). This sweep runs the same procedure twice more, on
# seeds 3-5 and 6-8 (configs/carpark_learned.yaml unchanged otherwise), so that the note can say
# what the procedure gives, not what one lucky draw gives. Decided before the run: this is a
# study only; whatever it shows, the config and its checkpoint stay as they are.
#   DSLAM_DATA=... dslam sweep configs/studies/carpark_replicate/carpark_seed_replicate.yaml
#   python scripts/studies/carpark_replicate.py
name: carpark_seed_replicate
base: ../carpark_learned.yaml
set:
  - output.plots=false
method: grid
params:
  train.seed: [3, 4, 5, 6, 7, 8]
metrics: [train_best_loss]
