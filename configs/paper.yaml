# E1 / Table 1 and E2 / Fig. 5 of Daachi et al. (ICAR 2003).
# Arm l = (2, 1, 0.5) m, MNN 3-15-3 (inputs x1, x2, z; outputs q1, q2, q3),
# 1000 training points over the first quadrant of the workspace, 500 test
# points not in the training set, Goldstein step size. Keys left out take the
# defaults documented in mnn_torch/config/sections.py.
name: paper
arm:
  lengths: [2.0, 1.0, 0.5]
  weights: null            # a_i of phi (eq. 5): all ones; the paper gives none
data:
  region:
    kind: sector           # the first quadrant of the workspace annulus
    angle_min_deg: 0.0
    angle_max_deg: 90.0
    margin: 0.05           # metres kept clear of the singular boundary
  train_points: 1000
  test_points: 500
  sequence_length: 20
  paths: mixed             # half serpentine raster, half smooth random paths
  step: 0.1                # metres between successive points
  z_range: [-0.1, 0.1]
  z_zero_fraction: 0.5
  # q0 = the fixed home posture. The paper's wording suggests q0 = previous
  # configuration, but that makes q path-dependent (the minimal-displacement
  # rule is not integrable): no network we trained gets near Table 1 with it
  # (see the ablation in README.md). `mnn ablation` measures both readings.
  q0_mode: fixed
  seed: 0
model:
  kind: mnn
  hidden: [15]             # NBCC = 1, 15 cells (I^2 < 15 < 2 O^2)
  # d = 0: the memory at k holds V up to k. The literal d = 1 with W^0 = 0
  # never lets the output at k see the input at k (measured in the ablation).
  memory_delay: 0
  direct_input: false      # the paper's W^0 = 0 (clear in the paper: kept)
  carry_state: false
train:
  optimizer: goldstein     # the paper's step-size rule, eqs. (9)-(10)
  goldstein:
    # The paper's steepest descent stalls near SSE 0.36 after 150 s (optimizer
    # table); the same Goldstein step along L-BFGS directions reaches Table 1.
    direction: lbfgs
  max_iter: 15000
  patience: 2000
  dtype: float64
  seed: 0
eval:
  line:                    # E2 / Fig. 5: x2 = -x1 + 2, 60 samples, z = 0
    start: [0.0, 2.0]
    end: [2.0, 0.0]
    samples: 60
