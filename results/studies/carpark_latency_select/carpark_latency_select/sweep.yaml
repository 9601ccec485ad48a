# Car park, trained through the filter: the laser's time stamps against the odometry and GPS
# clocks (data.laser_time_offset_s). A SICK scan is stamped when it has been read out, after the
# sweep itself and the serial transfer, so a scan is likely older than its stamp by tens of ms;
# at the car park's speeds (3 m/s, turns of ~0.3 rad/s) 50 ms is 15 cm and ~1 deg, and a turn that
# always goes the same way turns that into a bias of the map against the trajectory.
#
# What was looked at before this file (commit history): the UNTRAINED filter (configs/carpark_thesis.yaml,
# whole log) at offsets -0.2 .. +0.2 s: its laser NIS mean (no ground truth) is lowest near -0.05 s
# (0.205 against 0.226 at 0), and its GPS ATE over the whole log is 0.35-0.41 m at -0.025 .. -0.0625 s
# against 0.48 m at 0. That ATE includes the held-out last 30 %'s GPS, so this grid's range was chosen
# having seen it (an untrained filter, no learned model, but the held-out part was not kept blind).
# No beacon metric (map RMSE, matches) was computed at any offset.
#
# Rule, written before any run of this sweep:
# - every point is a training run of configs/carpark_learned.yaml (GPS-only supervision, train on
#   0-55 %, validate on 55-70 %); score: the mean over seeds 0-2 of train_best_loss (the best
#   validation loss), ranked by scripts/studies/sweep_select.py; the map and ATE columns take no part;
# - the offset with the lowest mean replaces the config's 0 if it is not 0; its seed is the one with
#   the lowest validation loss; its checkpoint is retrained and committed whatever the map gives;
# - configs/carpark_map.yaml inherits the offset (it is carpark_learned.yaml on the whole log; its
#   seed 2 stays fixed); its seeds 0-8 are re-run and reported; configs/carpark_thesis.yaml (the
#   thesis's experiment) keeps the stamps as logged;
# - the maps and held-out ATEs of all 12 runs are read only after the choice, and reported.
#   DSLAM_DATA=... dslam sweep configs/studies/carpark_latency_select/carpark_latency_select.yaml
#   python scripts/studies/sweep_select.py results/studies/carpark_latency_select/carpark_latency_select --out results/studies/carpark_latency_select/carpark_latency_select.md
name: carpark_latency_select
base: ../carpark_learned.yaml
set:
  - output.plots=false
method: grid
params:
  data.laser_time_offset_s: [0.0, -0.025, -0.05, -0.075]
  train.seed: [0, 1, 2]
metrics: [train_best_loss]
