# The map protocol (configs/carpark_map.yaml) on NEW seeds, to test one procedure prospectively.
#
# The procedure, seed ensembles: train three seeds and fuse their final maps into one
# (dslam.experiments.ensemble.fuse_maps, radius 1.0 m: landmarks associated across the runs by
# their estimated positions, averaged, kept where more than half of the runs have them). The
# beacons take no part. Why: on seeds 0-17 each map's error was almost all one rotation about
# the start, of either sign (-0.27 to +1.43 deg; results/studies/carpark_map/carpark_map.md), and rotations of
# opposite sign cancel in a mean. It was conceived after seeds 0-17 had been seen: fused there
# post hoc, groups 0-2, 3-5, ..., 15-17 give 0.287 / 0.047 / 0.039 / 0.050 / 0.056 / 0.069 m
# (each 15/15, at most 1 spurious), 5 of 6 under 0.12 m (group 0-2's three rotations are all
# positive); single seeds: 12 of 18. That is where it was conceived, not a test.
# The test, written down before any of these ran: groups 18-20, 21-23 and 24-26; each group's
# fused map meets the target (map RMSE <= 0.12 m, 15/15 matched, <= 4 spurious) or not, every
# group reported, beside how many of seeds 18-26 meet it alone (what one seed per group would
# meet at random). Reported as well, not the test: the nine fused together. It changes neither
# configs/carpark_map.yaml (seed 2) nor the map protocol's verdict, whatever it gives.
#   DSLAM_DATA=... dslam sweep configs/studies/carpark_map/carpark_map_seeds_ens.yaml --out results/studies/carpark_map/carpark_map_seeds_ens
#   python scripts/studies/carpark_map.py
name: carpark_map_seeds_ens
base: ../../carpark_map.yaml
set:
  - output.plots=false
method: grid
params:
  train.seed: [18, 19, 20, 21, 22, 23, 24, 25, 26]
metrics: [train_best_loss]
