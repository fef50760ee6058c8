"""The config's sections: one dataclass per section, each field's comment its documentation.

The comment block directly above a field is what it means (docs/config.md's key
table is generated from these comments: ``python -m mnn_cli.config_doc``). The
defaults are the paper's E1 setup (paper.md section 4) unless a comment says
otherwise; where the paper is silent, the comment gives the reason. The checks
of each section's values are in :mod:`mnn_torch.config.validate`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional, Union, cast

__all__ = [
    "CollisionConfig",
    "ArmConfig",
    "RegionConfig",
    "DataConfig",
    "StartsConfig",
    "ModelConfig",
    "GoldsteinConfig",
    "LbfgsConfig",
    "AdamConfig",
    "TaskLossConfig",
    "TrainConfig",
    "Config",
    "DIRECTIONS",
]

#: The search directions of the Goldstein optimizer (train.goldstein.direction, :mod:`mnn_torch.train.optim`),
#: stated here so that validating a config does not import the trainer.
DIRECTIONS = ("sd", "cg", "lbfgs")


@dataclass
class CollisionConfig:
    # URDF arms: check every answer against the arm itself, the bodies of the URDF's
    # <collision> elements of every two links not joined by a joint (mnn_torch/collision,
    # docs/collision.md). An answer that collides is replaced by a free solution of its
    # target, else marked `in_collision`. With neither this nor `scene` on, nothing is
    # checked and answers are as without it. Not part of the dataset hash.
    self_collision: bool = False
    # Link-name pairs never checked, e.g. [[panda_link5, panda_link7]]: `mnn collision-pairs
    # CONFIG` lists the pairs in collision in none or all of 10^5 postures (docs/collision.md
    # gives how the Panda presets' list was made).
    ignore_pairs: list[list[str]] = field(default_factory=list)
    # A YAML scene of obstacles in the base frame, checked with every answer (docs/collision.md):
    # a path relative to the config file, absolute, or package://mnn_torch/... (e.g.
    # package://mnn_torch/robots/panda-cell.yaml, shipped); null: none.
    scene: Optional[str] = None
    # An answer is collision-free when every checked pair is at least this far apart (m).
    margin: float = 0.0

    def active(self) -> bool:
        return self.self_collision or self.scene is not None


@dataclass
class ArmConfig:
    # A planar arm: link lengths (m), at least 3 links (redundant). The paper's E1 arm
    # (paper.md section 4): l = (2, 1, 0.5). Mutually exclusive with `urdf` (then null;
    # giving both is an error).
    lengths: Optional[list[float]] = field(default_factory=lambda: [2.0, 1.0, 0.5])
    # The a_i of phi, one per joint: planar arms phi = 1/2 sum a_i l_i (q_i - q0_i)^2
    # (eq. 5), URDF arms phi = 1/2 sum a_i (q_i - q0_i)^2 (the displacement criterion);
    # null = all ones (the paper gives no values).
    weights: Optional[list[float]] = None
    # Planar arms: link masses (kg) for the MuJoCo plant (eval.control.plant: mujoco),
    # each link a uniform rod; null = 1 kg per metre of link (a light aluminium
    # tube; mnn_torch.paper.control.sim_mujoco.LINEAR_DENSITY). Kinematics and the
    # datasets do not depend on it (not part of the dataset hash); a URDF arm's masses
    # come from its <inertial> elements.
    masses: Optional[list[float]] = None
    # A spatial serial arm from a URDF file (paper.md section 5), instead of `lengths`;
    # null: a planar arm. A path relative to the config file, absolute, or
    # `package://mnn_torch/...` for a file shipped with the package (e.g.
    # package://mnn_torch/robots/panda.urdf).
    urdf: Optional[str] = None
    # The link whose frame is the end effector (URDF arms; required).
    tip_link: Optional[str] = None
    # The link the task coordinates are expressed in (URDF arms); null = the URDF's root.
    base_link: Optional[str] = None
    # "position" (m = 3) or "pose" (m = 6); null = position. URDF arms only
    # (a planar arm's task is its position, m = 2).
    task: Optional[str] = None
    # URDF arms: m joint indices (0-based) of the Baillieul basis N = [-J_a^-1 J_b; I]
    # when n - m > 1; null = the chain's documented default.
    primary_joints: Optional[list[int]] = None
    # The redundancy criterion phi of g = N^T grad phi (URDF arms; paper.md section 2,
    # docs/criteria.md): "displacement" (null, the default: 1/2 sum a_i (q_i - q0_i)^2,
    # eq. 5); "joint_limits" ((1/p) log sum m^-p over the 2 n margins m to the limits,
    # p = 32: a soft minimum, -log of the smallest margin to within log(2 n)/p, growing
    # without bound towards either limit; checkpoints record p and one trained with
    # another is refused); "manipulability" (-log sqrt(det(J J^T)) of the task Jacobian:
    # its minima are the manipulability's maxima; datasets start Newton from the best
    # sample along each target's self-motion manifold, r = 1, solve.selfmotion.trace_best,
    # and drop the points where its answer is not a minimum of phi: dropped_not_minimum);
    # or a list of them summed with `criterion_weights`. Anything but the displacement
    # runs the torch Newton loop, and data.z_range wants the criterion's scale.
    criterion: Optional[Union[str, list[str]]] = None
    # One positive weight per criterion of a list `criterion`; null: ones.
    criterion_weights: Optional[list[float]] = None
    # Collision checking of the answers (CollisionConfig above; URDF arms): the bodies of
    # the URDF's <collision> elements against each other and a scene's obstacles.
    collision: CollisionConfig = field(default_factory=CollisionConfig)


@dataclass
class RegionConfig:
    # Where the targets lie: "sector" (planar arms: the part of the workspace annulus
    # between two radii and two polar angles; the paper's region is "the first quadrant
    # of the workspace"), "box" or "seeded" (URDF arms; the keys below). A box needs
    # data.paths random; a seeded region needs model.kind mlp and data.sequence_length 1
    # (docs/workspace.md).
    kind: str = "sector"
    # Sector: inner radius (m); null = the arm's inner reach plus `margin`.
    r_min: Optional[float] = None
    # Sector: outer radius (m); null = the arm's reach minus `margin`.
    r_max: Optional[float] = None
    # Sector: the smallest polar angle (degrees); the paper's first quadrant is 0 to 90.
    angle_min_deg: float = 0.0
    # Sector: the largest polar angle (degrees), at most 360 above angle_min_deg.
    angle_max_deg: float = 90.0
    # Sector: distance kept clear of the annulus boundary (m), where Ja and J_F are
    # singular and the IK targets stop being a smooth function of x.
    margin: float = 0.05
    # Box (URDF arms): the tip position within `half_size` of this centre [x, y, z]
    # (m, base frame); null = the tip position at data.home.
    center: Optional[list[float]] = None
    # Box: the half sizes [hx, hy, hz] (m) of the box around `center` (required).
    half_size: Optional[list[float]] = None
    # Box, pose tasks: the orientation within this angle of the home orientation
    # (degrees, at most 180; required for pose, not allowed for position).
    max_angle_deg: Optional[float] = None
    # Seeded (URDF arms): a seed posture per target, drawn uniformly inside
    # the joint limits, the target within this many metres (required) and (pose tasks)
    # `reach_deg` degrees of the seed's own pose, phi measured from the seed
    # (q0 = seed; data.home is then the default seed). The network takes the seed as an
    # input and answers anywhere in the workspace; farther targets are reached in steps
    # (docs/workspace.md).
    reach_m: Optional[float] = None
    # Seeded, pose tasks: the orientation reach from the seed's own (degrees, in
    # (0, 90]; required for pose, not allowed for position).
    reach_deg: Optional[float] = None

    def radii(self, arm: ArmConfig) -> tuple[float, float]:
        """A sector's (r_min, r_max) after applying the defaults (planar arms)."""
        from ..kinematics.planar import PlanarArm

        r_lo, total = PlanarArm(cast("list[float]", arm.lengths), arm.weights).reach()  # a planar arm's config
        rmin = self.r_min if self.r_min is not None else r_lo + self.margin
        rmax = self.r_max if self.r_max is not None else total - self.margin
        return rmin, rmax


@dataclass
class DataConfig:
    region: RegionConfig = field(default_factory=RegionConfig)
    # Training points (Table 1: 1000).
    train_points: int = 1000
    # Test points, none in the training set (Table 1: 500).
    test_points: int = 500
    # Points per ordered path. The MNN is dynamic, so points come as sequences
    # (a seeded region: 1, each target with its own seed).
    sequence_length: int = 20
    # Path kind for the training set: "raster" (serpentine over the region),
    # "random" (smooth random walks) or "mixed" (half each); URDF arms: random. The
    # test set is always random paths from another seed, so no point is shared.
    paths: str = "mixed"
    # Distance between successive points (m); ~ the mean spacing of 1000
    # points over the paper's region (9.4 m^2 -> ~0.1 m).
    step: float = 0.1
    # Heading change per step of the random paths (std, degrees).
    turn_deg: float = 25.0
    # Pose tasks: rotation between successive points (degrees); null = the
    # same fraction of max_angle_deg that `step` is of the largest half_size
    # (max_angle_deg * step / max(half_size)), so orientation and position sweep
    # their ranges at the same pace.
    angle_step_deg: Optional[float] = None
    # z = N^T dphi/dq values [low, high], including 0: each sequence either keeps
    # z = 0 (the optimum, with probability z_zero_fraction) or one z drawn uniformly in
    # this range. z has the criterion's scale (docs/criteria.md).
    z_range: list[float] = field(default_factory=lambda: [-0.1, 0.1])
    # The probability that a sequence keeps z = 0 (in [0, 1]).
    z_zero_fraction: float = 0.5
    # "previous": q0 = the previous configuration of the sequence (the paper's
    # "joint displacement between two successive points"); "fixed": q0 = home.
    # Default fixed, as every preset: with "previous" the target q depends on
    # the whole path and no network reaches Table 1 (docs/results.md, "Ablation": SSET
    # >= 19.5 vs 0.042). configs/paper-literal.yaml keeps the paper's reading.
    q0_mode: str = "fixed"
    # "inside": the test paths lie in the training region (interpolation);
    # "outside": in a band just beyond it (the paper's test points "out of the
    # range of the learning set interval"): the sector widened by 10 degrees
    # on each side and by margin/2 in radius, minus the training sector
    # (mnn_torch.data.regions.OutsideBand), within reach. `mnn eval` reports both
    # (sset, sset_outside) either way.
    test_region: str = "inside"
    # Start posture of every sequence (and the fixed q0; a seeded region's default
    # seed), rad; null = an elbow-up posture of a planar arm (q = 0.3, 1.2, 0.8, 0,
    # ... rad), the centre of the joint ranges of a URDF arm.
    home: Optional[list[float]] = None
    # Seed of the dataset build's generators (paths, z, seeded postures).
    seed: int = 0
    # Residual norm at which the Newton solver that computes the IK targets has
    # converged (1e-10 suits float64).
    tol: float = 1e-10
    # Newton iterations per target at most (the target solver).
    max_iter: int = 100
    # A solution that moves any joint more than this from the previous point
    # (rad) has left the sequence's branch of the self-motion manifold and is
    # dropped. Successive points are ~0.1 m apart; 99% of joint steps < 0.25 rad.
    max_joint_step: float = 0.75


@dataclass
class StartsConfig:
    # Learned starts (mnn_torch/runtime/starts.py): after a seeded network has trained, a
    # network on the target alone with `heads` heads, trained winner-takes-all for
    # `time_s` seconds on `points` postures uniform inside the joint limits, goes into
    # best.ckpt and proposes where Newton starts for targets beyond the reach
    # (docs/workspace.md; the sizes are docs/decisions.md's). 0 s: none (`mnn starts
    # CKPT` adds one to any seeded checkpoint later; configs/panda-workspace.yaml:
    # 300). Seeded regions only.
    time_s: float = 0.0
    # Postures the starts network proposes per target (its winner-takes-all heads);
    # a route tries the first 8 in its order, `solutions=K` all.
    heads: int = 16
    # The starts network's hidden layer sizes.
    hidden: list[int] = field(default_factory=lambda: [256, 256, 256])
    # Its training postures, uniform inside the joint limits (the generator seed data.seed).
    points: int = 400000


@dataclass
class ModelConfig:
    # "mnn" (the paper's memory network) or "mlp" (static baseline of the same sizes).
    kind: str = "mnn"
    # Hidden layer sizes (NBCC = their count): [15] is the paper's 3-15-3 with NBCC = 1.
    hidden: list[int] = field(default_factory=lambda: [15])
    # 1: literal paper equation, memory at k holds V up to k-1; 0: up to k
    # (docs/readings.md).
    # Default 0, as the presets: with W^0 = 0 the literal 1 never lets the
    # output at k see the input at k (ablation: SSE 7.1 vs 0.10).
    memory_delay: int = 0
    # false: the paper's W^0 = 0 (input reaches the net only through memory).
    direct_input: bool = False
    # Carry the memory state from one sequence into the next (one long
    # sequence) instead of resetting it to zero at each sequence start.
    carry_state: bool = False
    # Initial weights uniform in [-init_range, init_range] (paper: 1); null =
    # U[-1/sqrt(fan_in), 1/sqrt(fan_in)] per layer (mlp only: keeps the wide
    # layers of the URDF presets out of saturation; the URDF presets set null).
    init_range: Optional[float] = 1.0
    # Hidden activation of the static mlp: "sigmoid" (the paper's neuron),
    # "tanh" or "silu" (x sigmoid(x); the URDF presets: median position error
    # 0.12 vs 0.18 mm for tanh at the same budget). The MNN is always sigmoid.
    activation: str = "sigmoid"
    # A memory neuron on each output neuron too, fed back with a learnable
    # coefficient (the paper's prose, Sastry et al. 1994); false: the paper's
    # equations, whose output layer is memoryless (docs/readings.md).
    output_memory: bool = False
    # The network takes the seed as an input: the seeded coding of
    # mnn_torch/nn/seeded.py with the seed = each point's q0 (data.q0_mode
    # previous: the previous configuration, the paper's "minimum displacement
    # between two successive points"), so the target map is a plain function of
    # (seed, x, z); configs/paper-seeded.yaml. mlp only, train.gradient autograd.
    # A seeded region (data.region.kind: seeded) implies it.
    seed_input: bool = False
    # Answers per target (mlp only): 1, or k heads trained winner-takes-all with a gate
    # that picks one (mnn_torch.nn.loss.heads_loss), for maps with jumps such as the
    # best point of a criterion other than the displacement (docs/criteria.md; the
    # criterion presets: 8). train.gradient autograd; not with a seeded region or
    # model.seed_input.
    heads: int = 1
    # A seeded network's learned starts (StartsConfig above).
    starts: StartsConfig = field(default_factory=StartsConfig)


@dataclass
class GoldsteinConfig:
    # Search direction: "sd" (paper), "cg" or "lbfgs" (its memory is
    # train.lbfgs.history_size). Default lbfgs, as the presets: the paper's steepest
    # descent stalls near SSE 0.4 (docs/results.md, "Optimizers"); the same Goldstein step
    # along L-BFGS directions reaches Table 1.
    direction: str = "lbfgs"
    # The Goldstein rule (paper section 3.1): the first trial step eta, inside the
    # bracket (eta_min, eta_max].
    eta_init: float = 1.0
    # The bracket's lower end (the paper's [0, 10]).
    eta_min: float = 0.0
    # The bracket's upper end (the paper's [0, 10]).
    eta_max: float = 10.0
    # Goldstein condition (9): the sufficient decrease, 0 < xi1 < xi2 < 1.
    xi1: float = 1e-4
    # Goldstein condition (10): the step is not too short, xi1 < xi2 < 1.
    xi2: float = 0.9
    # Loss evaluations per line search at most.
    max_evals: int = 20


@dataclass
class LbfgsConfig:
    # L-BFGS memory: the past steps its directions are built from (the Goldstein
    # lbfgs direction and the lbfgs optimizer).
    history_size: int = 10


@dataclass
class AdamConfig:
    # Adam learning rate (the start of the schedule).
    lr: float = 0.01
    # The learning-rate schedule: "constant" (lr throughout) or "cosine"
    # (lr -> lr_end along a half cosine over the run: the progress is the larger
    # of iteration / train.max_iter and wall time / train.time_limit_s, so a run
    # stopped by its time budget ends at lr_end). The URDF presets use cosine.
    lr_schedule: str = "constant"
    # The cosine schedule's final learning rate (at most lr).
    lr_end: float = 1.0e-5
    # Minibatch size in points (null = the full batch). An iteration is then
    # epochs_per_iteration epochs, each one pass over the training set in a random
    # order (seeded by train.seed and the epoch, so a resumed run draws the same
    # batches). The mnn takes whole sequences (batch_points // data.sequence_length
    # of them, at least one); the mlp takes single points. With ranks (mnn train
    # --nproc, torchrun; docs/distributed.md), per rank.
    batch_points: Optional[int] = None
    # Minibatch epochs per trainer iteration (with batch_points). The SSE on the
    # whole training set, the metrics row, the best/patience bookkeeping and
    # train.checkpoint_every count iterations; the full-set SSE costs as much as a
    # quarter of an epoch of the Panda presets, so they take several epochs per
    # iteration. The epochs are seeded in order (epoch e of iteration i draws
    # the batches of epoch i * k + e), so k epochs per iteration with a constant
    # rate train exactly as k iterations of one epoch (the Panda pose preset: 5).
    epochs_per_iteration: int = 1


@dataclass
class TaskLossConfig:
    # Metres of position error that weigh as one radian of orientation error:
    # 0.3 m makes the Panda goals 0.2 mm and 0.04 deg alike.
    length: float = 0.3
    # Weight of the squared self-motion error (rad^2): below 1 the network spends
    # less of its accuracy on the posture along the self-motion (the z it is asked
    # for) and more on the tip.
    null_weight: float = 1.0


@dataclass
class TrainConfig:
    # "goldstein" (the paper's Goldstein step, paper section 3.1; its settings
    # train.goldstein.*), "lbfgs" (torch.optim.LBFGS; train.lbfgs.*) or "adam"
    # (the URDF presets; train.adam.*).
    optimizer: str = "goldstein"
    # The Goldstein line search and its search direction (GoldsteinConfig above),
    # read with train.optimizer goldstein.
    goldstein: GoldsteinConfig = field(default_factory=GoldsteinConfig)
    # The L-BFGS memory (LbfgsConfig above), read by train.optimizer lbfgs and by
    # the Goldstein lbfgs direction.
    lbfgs: LbfgsConfig = field(default_factory=LbfgsConfig)
    # Adam's learning rate, its schedule and the minibatches (AdamConfig above),
    # read with train.optimizer adam (minibatches are Adam's only).
    adam: AdamConfig = field(default_factory=AdamConfig)
    # Stop after this many trainer iterations.
    max_iter: int = 2000
    # Stop once the training SSE is at or below this (null = never).
    target_sse: Optional[float] = None
    # Stop after this many iterations without a relative SSE gain of 1e-9.
    patience: int = 300
    # Wall-clock budget in seconds (null = none).
    time_limit_s: Optional[float] = None
    # Training loss: "joint" (the paper's SSE, 1/2 sum (q - q*)^2 over the joint
    # angles) or "task" (the same sum over W(q*) (q - q*): the tip's position
    # error over task_loss.length, its orientation error in radians and the error
    # along the self-motion, mnn_torch.train.trainer.task_space_weights). With "task" the SSE in
    # the metrics and the summary is that loss; `mnn eval`'s sse stays the joint one.
    # The Panda pose presets use "task".
    loss: str = "joint"
    # The task loss's weights W (TaskLossConfig above), read with train.loss task.
    task_loss: TaskLossConfig = field(default_factory=TaskLossConfig)
    # null: the squares. Else the size of a point's error (the norm of what the loss
    # squares: W(q*) (q - q*) for "task", q - q* in radians for "joint") above which
    # its loss grows linearly, not quadratically (pseudo-Huber,
    # mnn_torch.nn.loss.robust_terms), so the few points far off (beside a jump of
    # the map) do not steer the fit of the rest (docs/criteria.md: 0.002, i.e. 0.6 mm
    # at task_loss.length 0.3). The run's SSE stays the squares; train.gradient autograd.
    loss_robust: Optional[float] = None
    # Gradient path: "autograd" or "adjoint" (the paper's double back-propagation:
    # the joint loss without loss_robust, one head, sigmoid or tanh neurons, not a
    # seeded network).
    gradient: str = "autograd"
    # float64 makes runs reproducible to the last bit and lets SSE go low
    # (the URDF presets: float32, faster and far below their error floor).
    dtype: str = "float64"
    # "cpu" or "cuda[:N]".
    device: str = "cpu"
    # Seed of the initial weights and the minibatch order.
    seed: int = 0
    # Write last.ckpt (the resumable state of the run) every this many iterations
    # and at the end.
    checkpoint_every: int = 50


@dataclass
class Config:
    # The run's name, in its training summary, eval report and plot titles.
    name: str = "paper"
    arm: ArmConfig = field(default_factory=ArmConfig)
    data: DataConfig = field(default_factory=DataConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    # The paper lab's section (eval.line, eval.control, eval.circle): kept as
    # the mapping it was given; the library does not interpret it.
    # mnn_torch.paper.config.eval_config builds and validates it.
    eval: dict = field(default_factory=dict)
