# Car park: how much of the config's test result is the seed, after the laser latency was adopted
# (configs/studies/carpark_latency_select/carpark_latency_select.yaml chose data.laser_time_offset_s = -0.025 and seed 0 by the
# validation loss). The config's procedure is "train seeds 0, 1, 2 and keep the lowest validation loss";
# this sweep runs it twice more, on seeds 3-5 and 6-8, so that the note can say what the procedure gives,
# not what one draw gives (scripts/studies/carpark_replicate.py). Decided before the run: a study only; whatever it
# shows, the config and its checkpoint stay as they are.
#   DSLAM_DATA=... dslam sweep configs/studies/carpark_replicate/carpark_latency_replicate.yaml
#   python scripts/studies/carpark_replicate.py
name: carpark_latency_replicate
base: ../carpark_learned.yaml
set:
  - output.plots=false
method: grid
params:
  train.seed: [3, 4, 5, 6, 7, 8]
metrics: [train_best_loss]
