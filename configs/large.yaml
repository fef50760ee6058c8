# Beyond the paper: the E1 task (arm (2, 1, 0.5), first quadrant, q0 fixed,
# the same 500-point test set size, so SSET compares with Table 1) with 3x
# the training points, a larger network and a long Goldstein/L-BFGS run.
# With 1000 training points a 30-30 network overfits (SSE 0.0018, SSET 0.009).
name: large
arm:
  lengths: [2.0, 1.0, 0.5]
data:
  train_points: 3000
  test_points: 500
  sequence_length: 20
  paths: mixed
  step: 0.06               # denser paths for the denser set
  z_range: [-0.1, 0.1]
  z_zero_fraction: 0.5
  q0_mode: fixed
  seed: 0
model:
  kind: mnn
  hidden: [30, 30]         # NBCC = 2
  memory_delay: 1
  direct_input: true       # best of the ablation for q0 fixed
train:
  optimizer: goldstein
  goldstein:
    direction: lbfgs
  lbfgs:
    history_size: 20
  max_iter: 25000
  patience: 3000
  checkpoint_every: 500
eval:
  line:
    start: [0.0, 2.0]
    end: [2.0, 0.0]
    samples: 60
