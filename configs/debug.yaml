# Tiny preset for tests and smoke runs: seconds, not minutes.
name: debug
arm:
  lengths: [2.0, 1.0, 0.5]
data:
  train_points: 60
  test_points: 30
  sequence_length: 10
  paths: mixed
model:
  hidden: [6]
train:
  max_iter: 20
  checkpoint_every: 5
eval:
  line:
    start: [0.0, 2.0]
    end: [2.0, 0.0]
    samples: 12
