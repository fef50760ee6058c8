# Franka Panda, pose task (m = 6, r = 1), the redundancy resolved by the
# manipulability instead of the displacement from home (docs/criteria.md):
# configs/panda-pose.yaml with the keys commented below changed (tests/test_config.py
# holds it to that). Keys left out take the defaults documented in mnn_torch/config/sections.py.
name: panda-pose-manipulability
arm:
  # The Panda URDF shipped with the package (Franka's published kinematic
  # parameters and joint limits). `package://mnn_torch/...` resolves inside
  # the installed package; any other relative path is relative to this file.
  urdf: package://mnn_torch/robots/panda.urdf
  tip_link: panda_link8      # the flange
  task: pose
  # phi = -log sqrt(det(J J^T)) of the task Jacobian: each answer the posture of largest
  # manipulability along its self-motion manifold (docs/criteria.md).
  criterion: manipulability
  weights: null              # the displacement's a_i, which this phi does not use
  # Self-collision on (docs/collision.md): an answer is reachable only when its links keep
  # clear of each other (the URDF's capsules). The pairs never in collision in 10^5 postures
  # uniform inside the limits are not checked (`mnn collision-pairs configs/panda-pose-manipulability.yaml`,
  # seed 0; none was in collision in all of them); links joined by a joint never are.
  collision:
    self_collision: true
    ignore_pairs:
      - [panda_link0, panda_link2]
      - [panda_link0, panda_link3]
      - [panda_link0, panda_link4]
      - [panda_link1, panda_link3]
      - [panda_link1, panda_link4]
      - [panda_link2, panda_link4]
      - [panda_link3, panda_link5]
      - [panda_link3, panda_link6]
      - [panda_link3, panda_link7]
      - [panda_link3, panda_hand]
      - [panda_link4, panda_link6]
      - [panda_link4, panda_link7]
      - [panda_link4, panda_hand]
      - [panda_link6, panda_hand]
data:
  region:
    kind: box
    center: null             # the flange position at data.home
    half_size: [0.2, 0.2, 0.2]
    max_angle_deg: 30        # orientation within 30 degrees of the home orientation
  home: [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]
  q0_mode: fixed             # q0 = home: the target map (x, z) -> q is static; each point
                             # solved from the best sample along its own self-motion manifold
  train_points: 100000
  test_points: 5000
  sequence_length: 20
  paths: random              # smooth random walks inside the box
  step: 0.02                 # metres between successive points
  # z = N^T grad phi per path: 0 on half the paths, else uniform in the range. z has
  # phi's scale: +-0.005, half the displacement preset's, since z = 0.01 moves the
  # answer a median 0.21 rad for this phi and leaves 57% solvable (docs/criteria.md).
  z_range: [-0.005, 0.005]
  z_zero_fraction: 0.5
  seed: 0
model:
  # q0 fixed makes the map static: the static MLP is as good as the MNN
  # (docs/results.md, "Ablation") and cheaper. SiLU, fan-in scaled initial weights.
  kind: mlp
  # 4 hidden layers, not 2: the map from target to best point bends faster than the
  # displacement's (dq*/dx changes 2.2 per task unit between path points, median, against
  # 1.2); on the test split 2 x 256 flatten out near 0.82 mm where 4 x 256 reach 0.276 mm
  # (docs/criteria.md, "A deeper network").
  hidden: [256, 256, 256, 256]
  activation: silu
  init_range: null
  # 8 answers per target and a gate, trained winner-takes-all: the map jumps between
  # branches (two optima swap rank), which one head averages across (docs/criteria.md,
  # "Several heads": 1.02 mm against one head's 15.3 mm).
  heads: 8
train:
  # Minibatch Adam with a cosine learning rate that reaches lr_end when the
  # time budget ends: 43x more accurate (position) than the paper's full-batch Goldstein
  # rule on the same net and budget (docs/decisions.md, "Training the Panda presets"); the Goldstein trainer
  # stays available (--set train.optimizer=goldstein --set train.adam.batch_points=null
  # --set train.adam.epochs_per_iteration=1).
  optimizer: adam
  adam:
    lr: 0.006
    lr_schedule: cosine
    lr_end: 1.0e-5
    batch_points: 512
    epochs_per_iteration: 5  # the full-set SSE (a quarter of an epoch's time) every 5 epochs
  # The loss on the tip's error (W(q*) (q - q*): position / task_loss.length, orientation in
  # radians, the self-motion in radians) instead of the joint angles' (docs/decisions.md, "Training the Panda presets").
  loss: task
  task_loss:
    length: 0.3
    null_weight: 0.25        # the self-motion error weighs a quarter
  # A pseudo-Huber of each point's term, squares below 0.002 (0.6 mm at task_loss.length 0.3),
  # linear above: the few points beside a jump pull with a bounded force and do not steer
  # the fit (docs/criteria.md, "A robust loss": 0.81 mm against the squares' 1.02 mm).
  loss_robust: 0.002
  max_iter: 100000           # iterations; the time budget ends the run first
  patience: 100000
  time_limit_s: 1080         # twice the displacement preset's: 4 x 256 reach 0.276 mm in
                             # 1080 s against 0.383 mm in 540 s (manipulability test split)
  dtype: float32             # 2x faster than float64 and far below the error floor
  checkpoint_every: 4        # iterations (20 epochs)
eval:
  line: null                 # E2/E3 are the paper's planar experiments
