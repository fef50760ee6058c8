# Tiny spatial preset for tests and smoke runs: the Panda pose task, seconds.
name: debug-spatial
arm:
  urdf: package://mnn_torch/robots/panda.urdf
  tip_link: panda_link8
  task: pose
data:
  region:
    kind: box
    half_size: [0.1, 0.1, 0.1]
    max_angle_deg: 15
  home: [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]
  q0_mode: fixed
  train_points: 120
  test_points: 40
  sequence_length: 10
  paths: random
  step: 0.02
  z_range: [-0.01, 0.01]
model:
  kind: mlp
  hidden: [16]
train:
  optimizer: goldstein
  goldstein:
    direction: lbfgs
  max_iter: 20
  checkpoint_every: 5
eval:
  line: null
  # the Cartesian circle (eval.circle), short and coarse so tests stay fast
  circle:
    period: 1.0
    hold: 0.2
    dt: 0.004
