# Beyond the paper: the E1 task (arm (2, 1, 0.5), first quadrant, 1000/500
# points, q0 fixed) with a larger network and a long Goldstein/L-BFGS run,
# to see how far below the paper's SSET = 0.08 the method goes.
name: large
arm:
  lengths: [2.0, 1.0, 0.5]
data:
  train_points: 1000
  test_points: 500
  sequence_length: 20
  paths: mixed
  step: 0.1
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
  direction: lbfgs
  history_size: 20
  max_iter: 40000
  patience: 3000
  checkpoint_every: 500
eval:
  line:
    start: [0.0, 2.0]
    end: [2.0, 0.0]
    samples: 60
