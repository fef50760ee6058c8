# The paper's literal reading of every ambiguous point (Daachi et al., ICAR
# 2003), kept as a preset so nothing is lost: q0 of phi (eq. 5) = the previous
# configuration ("joint displacement between two successive points"), the
# memory equation as printed (memory_delay 1: Vm(k) holds V up to k-1) with
# W^0 = 0, and the paper's steepest-descent direction with the Goldstein step.
# It does not reach Table 1: with W^0 = 0 and delay 1 the output at k never
# sees the input at k, and with q0 = previous the target q depends on the
# whole path. Measured at 3000 iterations (--set train.max_iter=3000):
# SSE 18.3, SSET 23.7, against 0.102 / 0.0722 for configs/paper.yaml, the same
# experiment with the readings that work (the ablation's literal row, same
# q0 and memory readings with L-BFGS directions: 12.5 / 30.5).
name: paper-literal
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
  kind: mnn
  hidden: [15]
  memory_delay: 1          # the memory equation as printed
  direct_input: false      # W^0 = 0
  carry_state: false
train:
  optimizer: goldstein
  goldstein:
    direction: sd          # the paper's steepest descent
  max_iter: 15000
  patience: 2000
  dtype: float64
  seed: 0
eval:
  line:
    start: [0.0, 2.0]
    end: [2.0, 0.0]
    samples: 60
