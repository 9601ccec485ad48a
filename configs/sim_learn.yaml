# Train through the filter on the simulator: the odometry has an injected steering
# bias (+2 deg) and speed scale error (+5 %); a learned affine control correction
# (net.affine: physical = a speed gain and a steering offset; the simulator drives at a
# constant speed, where a speed gain and a speed offset cannot be told apart) recovers
# them from pose supervision and the innovation likelihood. Chosen over 8 random injected
# errors (python scripts/studies/sim_recovery.py, --rng-seed 0) and confirmed on 8 others (--rng-seed 1).
# For the neural variant set net.residual=true (and
# net.hetero / net.measurement / net.learn_noise for the ablations).
#   dslam train configs/sim_learn.yaml
#   dslam eval --config configs/sim_learn.yaml --checkpoint results/sim_learn/checkpoint.eqx --data sim:1
base: sim.yaml
name: sim_learn
sim:
  seed: 0
  duration_s: 180.0            # a longer drive: with 60 s, 7 of 8 draws were within 10 % (a 2 % speed error read 1.68 %)
  steer_bias_deg: 2.0
  speed_scale_error: 0.05
assoc:
  mode: known                  # no discrete association flips while learning
filter:
  capacity: 16
  dtype: float64
net:
  motion: true                 # learned control correction
  affine: physical             # speed gain (scale error) + steering offset (bias): identifiable at constant speed
  residual: false              # no MLP residual: the affine terms are the whole correction
  measurement: false
  hetero: false
  lag: false
  width: 16
  depth: 2
  learn_noise: false
loss:
  pose: 1.0
  heading: 10.0
  landmark: 0.0
  nll: 0.0
  innovation_nll: 1.0          # the observations' likelihood: with it all 8 selection draws of scripts/studies/sim_recovery.py
                               # were within 5 % (pose loss alone: 6 of 8 within 10 %; see README)
train:
  seed: 0
  epochs: 30
  lr: 0.01
  lr_schedule: cosine
  lr_decay: 0.05
  warmup_steps: 0
  clip_norm: 1.0
  window: 200
  carry_state: true
  batch_size: 4
  patience: 30                 # the whole cosine schedule: the parameters settle only as the rate decays
  train_data: [sim]
  val_data: []                 # no validation drive: its loss picked mid-oscillation epochs (the training loss is monitored)
