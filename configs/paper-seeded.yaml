# The paper's own reading of eq. 5, learnable: q0 of phi = the previous
# configuration ("minimum joint displacement between two successive points",
# Daachi et al., ICAR 2003) and the previous posture given to the network as
# an input. With q0 = previous the target q depends on the whole path, which a
# network fed (x, z) alone cannot learn (configs/paper-literal.yaml, the
# ablation's q0 = previous rows: SSE about 20); given the seed it is a plain
# map of (seed, x, z). The network is the paper's size, 15 hidden cells, on
# the seeded coding of mnn_torch/nn/seeded.py (the seed, the first-order step
# from it, sin/cos, the residual) instead of (x, z): a static map, so an MLP.
# Everything else is configs/paper.yaml. The previous posture is the true one
# in training and in Table 1; the E2 line (Fig. 5) feeds back the network's
# own previous answer.
name: paper-seeded
arm:
  lengths: [2.0, 1.0, 0.5]
  weights: null
data:
  region:
    kind: sector
    angle_min_deg: 0.0
    angle_max_deg: 90.0
    margin: 0.05
  train_points: 1000
  test_points: 500
  sequence_length: 20
  paths: mixed
  step: 0.1
  z_range: [-0.1, 0.1]
  z_zero_fraction: 0.5
  q0_mode: previous        # the paper's wording
  seed: 0
model:
  kind: mlp
  hidden: [15]             # the paper's 15 cells
  activation: sigmoid      # the paper's neuron
  seed_input: true         # the previous posture is an input
train:
  optimizer: goldstein
  goldstein:
    direction: lbfgs
  max_iter: 15000
  patience: 2000
  dtype: float64
  seed: 0
eval:
  line:
    start: [0.0, 2.0]
    end: [2.0, 0.0]
    samples: 60
