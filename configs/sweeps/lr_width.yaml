# Learning rate x network width: learning keys (train.*, net.*, loss.*) make every
# point a separate training run through dslam.learn.train (no batching across
# points; each run writes its own folder under results/lr_width/runs/pNNNNN/).
#   dslam sweep configs/sweeps/lr_width.yaml [--set train.epochs=5]
name: lr_width
base: ../sim_learn.yaml
set:
  - net.residual=true              # the MLP whose width is swept
  - train.epochs=20
method: grid
params:
  train.lr: [0.003, 0.01, 0.03]
  net.width: [8, 16, 32]
metrics: [ate_rmse_m, landmark_rmse_m]
