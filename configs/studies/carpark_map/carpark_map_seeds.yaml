# The map protocol's spread over seeds (configs/carpark_map.yaml; its rule is written there,
# before any run). Every seed is reported; none is chosen by the map.
#   DSLAM_DATA=... dslam sweep configs/studies/carpark_map/carpark_map_seeds.yaml --out results/studies/carpark_map/carpark_map_seeds
name: carpark_map_seeds
base: ../../carpark_map.yaml
set:
  - output.plots=false
method: grid
params:
  train.seed: [0, 1, 2, 3, 4, 5, 6, 7, 8]
metrics: [train_best_loss]
