# Car park, trained through the filter: how the initial heading is taken from the GPS track.
# The reference protocol uses the GPS during the first second; the heading is fixed once, at
# the start, and nothing in a SLAM run can observe it later (the beacons are unsurveyed), so
# the global frame of the whole map rests on it. Candidates: the last fix of the window
# against the dead-reckoned track (data.heading_method odometry, the config's) or the
# least-squares rotation of the dead-reckoned track onto every fix in the window (fit), over
# 1, 3 or 5 s of GPS (all of it within the training part of the log) x 3 seeds. Each point
# is a training run of configs/carpark_learned.yaml (GPS-only supervision, train on 0-55 %,
# validate on 55-70 %; the last 30 % and the surveyed beacons are never used), ranked by the
# best validation loss (train_best_loss) averaged over the seeds, never by the map or ATE
# columns (computed on the whole log, test part included).
#   DSLAM_DATA=... dslam sweep configs/studies/carpark_heading_select/carpark_heading_select.yaml --out results/studies/carpark_heading_select/carpark_heading_select
#   python scripts/studies/sweep_select.py results/studies/carpark_heading_select/carpark_heading_select --out results/studies/carpark_heading_select/carpark_heading_select.md
name: carpark_heading_select
base: ../../carpark_learned.yaml
set:
  - output.plots=false
  - net.clip_inputs=false     # the nets saw the raw inputs when this ran (before net.clip_inputs)
  - loss.innovation_nll=0.0   # as the base config was when this ran (results/studies/carpark_heading_select/carpark_heading_select/base_config.yaml)
method: grid
params:
  data.heading_method: [odometry, fit]
  data.heading_from_gps_s: [1.0, 3.0, 5.0]
  train.seed: [0, 1, 2]
metrics: [train_best_loss]
