# Car park: configs/carpark_learned.yaml with net.clip_inputs (every net sees its inputs clipped
# to the training data's range), seeds 0-8, for scripts/studies/carpark_replicate.py: the
# config's procedure (keep the lowest validation loss of 3 seeds) on 3 groups of seeds, beside
# the same seeds trained before the clip (carpark_innov_select, carpark_seed_replicate).
# Why the clip: the held-out last 30 % of the log steers up to +34.5 deg, the training part
# (0-55 %) only to +21.5 deg, and one seed of nine (7) diverges there (last-30 % ATE 1.81 m).
# Decided before this run: the clip is kept on principle (a net fitted on one range of inputs
# should not extrapolate beyond it) whatever the test columns show, provided the mean validation
# loss over the seeds is no worse; the config's seed is again the lowest validation loss of 0-2.
#   DSLAM_DATA=... dslam sweep configs/studies/carpark_replicate/carpark_clip_replicate.yaml --out results/studies/carpark_replicate/carpark_clip_replicate
#   python scripts/studies/carpark_replicate.py
# Result (results/studies/carpark_replicate/carpark_replicate.md): mean validation loss -0.0602 +- 0.0086 with the clip against
# -0.0603 +- 0.0086 without, worse by 1e-4, so by the rule the config keeps the raw inputs. (The test
# columns, read afterwards: the clip did not stop seed 7's divergence, seed 8 diverged with it too,
# and the config's seed 2 got worse: map 0.130 -> 0.140 m, last 30 % 0.144 -> 0.167 m.)
name: carpark_clip_replicate
base: ../../carpark_learned.yaml
set:
  - output.plots=false
  - net.clip_inputs=true
method: grid
params:
  train.seed: [0, 1, 2, 3, 4, 5, 6, 7, 8]
metrics: [train_best_loss]
