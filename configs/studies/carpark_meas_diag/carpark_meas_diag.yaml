# Car park, the split protocol (configs/carpark_learned.yaml) with the measurement correction on
# (net.measurement: a learned range gain and offset and bearing offset, with an MLP residual), seeds
# 0-2: a diagnosis, conceived after the test maps had been seen. Every split-protocol map is turned
# about the start against its own track (results/studies/carpark_replicate/carpark_replicate.md: +0.41 +- 0.14 deg more than
# the track, 27 of 27 seeds), and a constant bearing bias of the laser is one candidate cause; a
# learned bearing offset could take it up from the GPS alone.
# Rule, written before any run: adopted only if the mean validation score over seeds 0-2
# (scripts/studies/sweep_select.py --terms pose=1,nll=0.05,innovation_nll=0.1, as the config's) is below the
# config's arm's over the same seeds (carpark_latency_select at -25 ms). Its maps, rotations and
# learned bearing offsets are read after that and reported; a map gain would not be claimed either
# way, since the idea came from the test maps.
#   DSLAM_DATA=... dslam sweep configs/studies/carpark_meas_diag/carpark_meas_diag.yaml --out results/studies/carpark_meas_diag/carpark_meas_diag
#   python scripts/studies/sweep_select.py results/studies/carpark_meas_diag/carpark_meas_diag --terms pose=1,nll=0.05,innovation_nll=0.1
name: carpark_meas_diag
base: ../../carpark_learned.yaml
set:
  - output.plots=false
  - net.measurement=true
method: grid
params:
  train.seed: [0, 1, 2]
metrics: [train_best_loss]
