# Franka Panda, pose task, the whole workspace: a seeded network. Every target
# comes with a seed posture (where the arm is), phi is measured from the seed
# (q0 = seed, the paper's "minimum joint displacement between two successive
# points") and the network takes the seed as an input, so it answers anywhere
# inside the joint limits. Targets farther than the reach are reached in
# steps (docs/workspace.md). Keys left out take the defaults documented in
# mnn_torch/config/sections.py.
name: panda-workspace
arm:
  urdf: package://mnn_torch/robots/panda.urdf
  tip_link: panda_link8      # the flange
  task: pose
  weights: null              # phi = 1/2 sum (q_i - seed_i)^2
  # Self-collision on (docs/collision.md): an answer is reachable only when its links keep
  # clear of each other (the URDF's capsules). The pairs never in collision in 10^5 postures
  # uniform inside the limits are not checked (`mnn collision-pairs configs/panda-workspace.yaml`,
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
    kind: seeded
    reach_m: 0.1             # targets within 0.1 m ...
    reach_deg: 20            # ... and 20 degrees of the seed's own pose
  home: [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]   # the default seed
  train_points: 400000
  test_points: 10000
  sequence_length: 1         # each target its own seed
  paths: random
  # z = N^T grad phi: 0 on 80% of the targets, else uniform in the range
  z_range: [-0.01, 0.01]
  z_zero_fraction: 0.8
  seed: 0
model:
  # the map (seed, x, z) -> q is static: an MLP on the seeded coding
  # (mnn_torch/nn/seeded.py: the seed, its damped Newton step, sin/cos, the residual)
  kind: mlp
  hidden: [256, 256]
  activation: silu
  init_range: null
  # learned starts for the targets beyond the reach (mnn_torch/runtime/starts.py): a network on the
  # target alone, 16 heads, trained for 5 more minutes after the seeded one, into best.ckpt
  starts:
    time_s: 300
train:
  optimizer: adam
  adam:
    lr: 0.003
    lr_schedule: cosine
    lr_end: 1.0e-5
    batch_points: 1024
    epochs_per_iteration: 2
  loss: task                 # the tip's error, as the box presets
  task_loss:
    length: 0.3
    null_weight: 0.25
  max_iter: 100000
  patience: 100000
  time_limit_s: 480          # with the data build and the starts: within 15 minutes on 2 cores
  dtype: float32
  checkpoint_every: 4
eval:
  line: null
  # the flange once round an ellipse 0.3 m x 0.64 m (horizontal, z = 0.45 m), turned by
  # 90 degrees about the base y axis halfway and back, in 6 s; the seeded network
  # queried every 1 ms tick from the measured posture (mnn_torch/paper/control/track.py)
  track:
    center: [0.45, 0.0, 0.45]
