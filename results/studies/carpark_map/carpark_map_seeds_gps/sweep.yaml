# The map protocol (configs/carpark_map.yaml) on NEW seeds, to test one rule prospectively.
#
# The rule (scripts/studies/carpark_map.py: gps_pick), written down after seeds 0-8
# (configs/studies/carpark_map/carpark_map_seeds.yaml) had been seen, before any of these ran: in each group of
# three consecutive seeds, the run with the lowest whole-log GPS ATE (ate_rmse_m; in-sample, the
# GPS that trained it; the beacons take no part) is the pick. Why this rule: on seeds 0-8 the
# maps' error was almost all one rotation about the start (results/studies/carpark_map/carpark_map.md), and the GPS
# track is turned by that same rotation. On seeds 0-8 the rule picks 2, 4 and 8 (maps 0.163 /
# 0.084 / 0.038 m): that is where it was conceived, not a test.
# The test: groups 9-11, 12-14, 15-17; the pick meets the target (map RMSE <= 0.12 m, 15/15,
# <= 4 spurious) or not, every group reported. It changes neither configs/carpark_map.yaml
# (seed 2) nor the map protocol's verdict, whatever it gives.
#   DSLAM_DATA=... dslam sweep configs/studies/carpark_map/carpark_map_seeds_gps.yaml
#   python scripts/studies/carpark_map.py
name: carpark_map_seeds_gps
base: ../carpark_map.yaml
set:
  - output.plots=false
method: grid
params:
  train.seed: [9, 10, 11, 12, 13, 14, 15, 16, 17]
metrics: [train_best_loss]
