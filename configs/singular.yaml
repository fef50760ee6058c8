# E3 / Figs. 6-8: the arm l = (2, 0.5, 0.5) near its singularities, RMRC
# (eq. 11) against the neural controller. The region covers the neighbourhoods
# of A = (0.71, 0.71) (inner boundary |x| = 1, q2 = pi) and of C = (2, 2),
# D = (2.12, 2.12) (outer boundary |x| = 3, q2 = 0).
name: singular
arm:
  lengths: [2.0, 0.5, 0.5]
data:
  region:
    kind: sector
    angle_min_deg: 15.0
    angle_max_deg: 75.0
    margin: 0.002          # reach A and D: the experiment is about the boundary
  train_points: 1000
  test_points: 500
  sequence_length: 20
  paths: mixed
  step: 0.1
  z_range: [-0.05, 0.05]
  z_zero_fraction: 0.5
  q0_mode: fixed           # as configs/paper.yaml, for the same reason
  seed: 0
model:
  kind: mnn
  hidden: [15]
  memory_delay: 0
  direct_input: false
train:
  optimizer: goldstein
  goldstein:
    direction: lbfgs
  max_iter: 10000
  patience: 2000
  dtype: float64
eval:
  line: null
  control:
    plant: ideal           # q_ddot = tau; mujoco (mnn eval --plant mujoco): the arm in MuJoCo
    gravity: null          # null: off for ideal, on (along -x2, vertical plane) for mujoco
    compensation: gravity  # mujoco motor torque: law + g(q); none; computed_torque
    gain_scaling: inertia  # mujoco: joint gains x M_jj(q_start) (independent-joint tuning); none
    armature: 1.0          # kg m^2 per joint drive (mujoco): the ideal plant's unit inertia
    dt: 0.001              # s; the step of either plant (semi-implicit Euler)
    duration: 2.0          # s to traverse each path
    hold: 0.5              # s holding the end point
    kp: 20.0               # eq. (11) gains Kp, Kv (scalar diagonal)
    kv: 40.0
    kp_joint: 400.0        # joint PD of the neural controller
    kd_joint: 40.0
    dls_damping: 0.05
    controllers: [rmrc, neural, dls, pinv]
    speed_limit: 50.0      # rad/s: above this a run counts as blown up
    samples: 20            # network queries per path (null: at the training step, data.step)
    cases:
      - {name: X1, start: [0.71, 0.71], end: [0.9, 0.9]}
      - {name: X2, start: [2.0, 2.0], end: [2.12, 2.12]}
      - {name: X3, start: [2.0, 2.0], end: [2.14, 2.14]}
