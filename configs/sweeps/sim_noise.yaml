# Small filter-noise sweep on the built-in simulator (for tests and the docs).
# 3 x 2 numeric values x 2 simulator seeds = 12 points in 2 groups (one per seed):
# each group is one data load and one vmap-batched call.
#   dslam sweep configs/sweeps/sim_noise.yaml --set sim.duration_s=15
name: sim_noise
base: ../sim.yaml
method: grid
params:
  noise.range_std_m: [0.05, 0.1, 0.2]
  noise.control_std[1]: [0.5, 2.0]      # steering std [deg]; element 0 (speed) stays at the base value
seeds: [0, 1]
metrics: [landmark_rmse_m, ate_rmse_m]
