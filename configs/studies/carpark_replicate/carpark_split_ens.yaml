# Car park, the split protocol (configs/carpark_learned.yaml: trained on the GPS of the first 70 %
# of the log) on fresh seeds 18-26, to test two things prospectively. Both were written down here
# before any of these seeds ran (fuse_maps and the map protocol's ensemble report already existed;
# the report of this sweep's ensembles was written after it ran).
# 1. The config's selection procedure ("train three seeds, keep the lowest validation loss"), as in
#    configs/studies/carpark_replicate/carpark_split_replicate.yaml, on three more groups, 18-20, 21-23, 24-26: the
#    repeated-procedure study of scripts/studies/carpark_replicate.py then reads nine groups instead of six
#    (its map under 0.12 m in 3 of 6 so far, its held-out tail under 0.15 m in 5 of 6).
# 2. Seed ensembles on this protocol: each group's three final maps fused
#    (dslam.experiments.ensemble.fuse_maps, radius 1.0 m; the beacons take no part), as tested on
#    the map protocol (configs/studies/carpark_map/carpark_map_seeds_ens.yaml, 3 of 3 groups there). Each fused
#    map meets the target (map RMSE <= 0.12 m, 15/15 matched, <= 4 spurious) or not, every group
#    reported beside the map of the run the procedure of 1 keeps. A map, not a trajectory: the
#    held-out ATE stays the kept run's.
# A study: whatever it shows, configs/carpark_learned.yaml and its checkpoint stay as they are.
#   DSLAM_DATA=... dslam sweep configs/studies/carpark_replicate/carpark_split_ens.yaml --out results/studies/carpark_replicate/carpark_split_ens
#   python scripts/studies/carpark_replicate.py
name: carpark_split_ens
base: ../../carpark_learned.yaml
set:
  - output.plots=false
method: grid
params:
  train.seed: [18, 19, 20, 21, 22, 23, 24, 25, 26]
metrics: [train_best_loss]
