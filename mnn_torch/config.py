"""Typed configuration: YAML -> dataclasses -> validated once -> passed down.

No other module reads YAML or the command line. Every error is a
:class:`ConfigError` whose message names the key (``data.train_points``) and
what would fix it, so the CLI can print it as one line.

The defaults are the paper's E1 setup (paper.md section 4) unless a comment
says otherwise; where the paper is silent, the comment gives the reason.
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import json
import math
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Optional, Union

import yaml

from .kinematics.urdf import PACKAGE_PREFIX, resolve_urdf

__all__ = [
    "ConfigError",
    "ArmConfig",
    "RegionConfig",
    "DataConfig",
    "ModelConfig",
    "TrainConfig",
    "LineConfig",
    "CaseConfig",
    "ControlConfig",
    "CircleConfig",
    "EvalConfig",
    "Config",
    "load_config",
    "load_config_dict",
    "config_from_dict",
    "config_to_dict",
    "apply_overrides",
    "content_hash",
    "resolve_urdf",
    "CONTROLLERS",
    "CIRCLE_CONTROLLERS",
    "COMPENSATIONS",
    "GAIN_SCALINGS",
    "PLANTS",
    "DIRECTIONS",
]

# The choice lists the config validates against. They live here, in the
# library, so that validating a config imports neither the paper's control
# lab nor the trainer; the modules that implement each choice import them
# from here (control: paper.control.controllers / plant, directions:
# train.optim).

#: The controllers :func:`mnn_torch.paper.control.experiment.make_controllers` builds
#: (eq. 11 RMRC, damped least squares, pseudo-inverse eq. 1, the neural
#: controller): eval.control.cases[].controllers.
CONTROLLERS = ("rmrc", "neural", "dls", "pinv")
#: The controllers of the Cartesian circle of URDF arms (eval.circle.controllers,
#: :mod:`mnn_torch.paper.control.circle`): network IK + PD, exact IK + PD, task-space DLS.
CIRCLE_CONTROLLERS = ("neural", "exact", "dls")
#: How a law's output u becomes the motor torque (see :mod:`mnn_torch.paper.control.controllers`).
COMPENSATIONS = ("none", "gravity", "computed_torque")
#: How the law's joint-space gains meet the plant's inertia (see :mod:`mnn_torch.paper.control.controllers`).
GAIN_SCALINGS = ("none", "inertia")
#: The plants E3 can run on (eval.control.plant): the ideal plant
#: (:mod:`mnn_torch.paper.control.plant`) or the arm in MuJoCo (:mod:`mnn_torch.paper.control.sim_mujoco`).
PLANTS = ("ideal", "mujoco")
#: The search directions of the Goldstein optimizer (train.direction, :mod:`mnn_torch.train.optim`).
DIRECTIONS = ("sd", "cg", "lbfgs")


class ConfigError(ValueError):
    """A bad configuration value; the message names the key."""


@dataclass
class ArmConfig:
    # A planar arm: link lengths (m). The paper's E1 arm (section 4):
    # l = (2, 1, 0.5). Mutually exclusive with `urdf` (then null).
    lengths: Optional[list] = field(default_factory=lambda: [2.0, 1.0, 0.5])
    # a_i of phi (eq. 5; spatial arms: phi = 1/2 sum a_i (q_i - q0_i)^2);
    # null = all ones (the paper gives no values).
    weights: Optional[list] = None
    # Link masses (kg) for the MuJoCo plant (eval.control.plant: mujoco), each
    # link a uniform rod; null = 1 kg per metre of link (a light aluminium
    # tube; mnn_torch.paper.control.sim_mujoco.LINEAR_DENSITY). Kinematics and the
    # datasets do not depend on it.
    masses: Optional[list] = None
    # A spatial serial arm from a URDF file (paper.md section 5). A path
    # relative to the config file, absolute, or `package://mnn_torch/...` for
    # a file shipped with the package (e.g. package://mnn_torch/robots/panda.urdf).
    urdf: Optional[str] = None
    # The link whose frame is the end effector (URDF arms; required).
    tip_link: Optional[str] = None
    # The link the task coordinates are expressed in; null = the URDF's root.
    base_link: Optional[str] = None
    # "position" (m = 3) or "pose" (m = 6); null = position. URDF arms only
    # (a planar arm's task is its position, m = 2).
    task: Optional[str] = None
    # m joint indices (0-based) of the Baillieul basis N = [-J_a^-1 J_b; I]
    # when n - m > 1; null = the chain's documented default.
    primary_joints: Optional[list] = None


@dataclass
class RegionConfig:
    # "sector": the part of the workspace annulus between two radii and two
    # polar angles. The paper's region is "the first quadrant of the workspace".
    kind: str = "sector"
    # Radii in metres; null = the arm's reach shrunk by `margin`.
    r_min: Optional[float] = None
    r_max: Optional[float] = None
    angle_min_deg: float = 0.0
    angle_max_deg: float = 90.0
    # Kept clear of the annulus boundary, where Ja and J_F are singular and the
    # IK targets stop being a smooth function of x (metres).
    margin: float = 0.05
    # "box" (spatial arms): the tip position within `half_size` of `center`
    # (metres, base frame); center null = the tip position at data.home.
    center: Optional[list] = None
    half_size: Optional[list] = None
    # Pose tasks: the orientation within this angle of the home orientation
    # (degrees; required for pose, not allowed for position).
    max_angle_deg: Optional[float] = None


@dataclass
class DataConfig:
    region: RegionConfig = field(default_factory=RegionConfig)
    # Table 1: 1000 training points, 500 test points not in the training set.
    train_points: int = 1000
    test_points: int = 500
    # Points per ordered path. The MNN is dynamic, so points come as sequences.
    sequence_length: int = 20
    # Path kind for the training set: "raster" (serpentine over the region),
    # "random" (smooth random walks) or "mixed" (half each). The test set is
    # always random paths from another seed, so no point is shared.
    paths: str = "mixed"
    # Distance between successive points (m); ~ the mean spacing of 1000
    # points over the paper's region (9.4 m^2 -> ~0.1 m).
    step: float = 0.1
    # Heading change per step of the random paths (std, degrees).
    turn_deg: float = 25.0
    # Pose tasks: rotation between successive points (degrees); null = the
    # same fraction of max_angle_deg that `step` is of the largest half_size,
    # so orientation and position sweep their ranges at the same pace.
    angle_step_deg: Optional[float] = None
    # z = N^T dphi/dq values: each sequence either keeps z = 0 (the optimum,
    # with probability z_zero_fraction) or one z drawn uniformly in z_range.
    z_range: list = field(default_factory=lambda: [-0.1, 0.1])
    z_zero_fraction: float = 0.5
    # "previous": q0 = the previous configuration of the sequence (the paper's
    # "joint displacement between two successive points"); "fixed": q0 = home.
    # Default fixed, as every preset: with "previous" the target q depends on
    # the whole path and no network reaches Table 1 (README ablation: SSET
    # >= 19.5 vs 0.042). configs/paper-literal.yaml keeps the paper's reading.
    q0_mode: str = "fixed"
    # "inside": the test paths lie in the training region (interpolation);
    # "outside": in a band just beyond it (the paper's test points "out of the
    # range of the learning set interval"): the sector widened by 10 degrees
    # on each side and by margin/2 in radius, minus the training sector
    # (mnn_torch.data.regions.OutsideBand). `mnn eval` reports both SSETs either way.
    test_region: str = "inside"
    # Start posture of every sequence (and the fixed q0); null = an elbow-up
    # posture of the arm (q = 0.3, 1.2, 0.8, 0, ... rad).
    home: Optional[list] = None
    seed: int = 0
    tol: float = 1e-10
    max_iter: int = 100
    # A solution that moves any joint more than this from the previous point
    # (rad) has left the sequence's branch of the self-motion manifold and is
    # dropped. Successive points are ~0.1 m apart; 99% of joint steps < 0.25 rad.
    max_joint_step: float = 0.75


@dataclass
class ModelConfig:
    # "mnn" (the paper) or "mlp" (static baseline of the same sizes).
    kind: str = "mnn"
    # Hidden layer sizes: [15] is the paper's 3-15-3 with NBCC = 1.
    hidden: list = field(default_factory=lambda: [15])
    # 1: literal paper equation, memory at k holds V up to k-1; 0: up to k.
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
    # layers of the URDF presets out of saturation).
    init_range: Optional[float] = 1.0
    # Hidden activation of the static mlp: "sigmoid" (the paper's neuron),
    # "tanh" or "silu" (x sigmoid(x); the URDF presets: median position error
    # 0.12 vs 0.18 mm for tanh at the same budget). The MNN is always sigmoid.
    activation: str = "sigmoid"
    # A memory neuron on each output neuron too, fed back with a learnable
    # coefficient (the paper's prose, Sastry et al. 1994); false: the paper's
    # equations, whose output layer is memoryless (see README, readings).
    output_memory: bool = False


@dataclass
class TrainConfig:
    # "goldstein" (the paper), "lbfgs" (torch.optim.LBFGS) or "adam".
    optimizer: str = "goldstein"
    # Goldstein search direction: "sd" (paper), "cg" or "lbfgs". Default
    # lbfgs, as the presets: the paper's steepest descent stalls near SSE 0.4
    # (README optimizer table); the same Goldstein step along L-BFGS
    # directions reaches Table 1.
    direction: str = "lbfgs"
    max_iter: int = 2000
    # Stop once the training SSE is at or below this (null = never).
    target_sse: Optional[float] = None
    # Stop after this many iterations without a relative SSE gain of 1e-9.
    patience: int = 300
    # Wall-clock budget in seconds (null = none).
    time_limit_s: Optional[float] = None
    # Goldstein rule (paper section 3.1): bracket [eta_min, eta_max] = [0, 10].
    eta_init: float = 1.0
    eta_min: float = 0.0
    eta_max: float = 10.0
    xi1: float = 1e-4
    xi2: float = 0.9
    max_evals: int = 20
    history_size: int = 10
    # Adam learning rate (the start of the schedule).
    lr: float = 0.01
    # Adam's learning-rate schedule: "constant" (lr throughout) or "cosine"
    # (lr -> lr_end along a half cosine over the run: the progress is the larger
    # of iteration / max_iter and wall time / time_limit_s, so a run stopped by
    # its time budget ends at lr_end). The URDF presets use cosine.
    lr_schedule: str = "constant"
    lr_end: float = 1.0e-5
    # Adam minibatch size in points (null = the full batch). An iteration is
    # then train.epochs_per_iteration epochs, each one pass over the training
    # set in a random order (seeded by train.seed and the epoch, so a resumed
    # run draws the same batches).
    # The mnn takes whole sequences (batch_points // data.sequence_length of
    # them, at least one); the mlp takes single points. With ranks, per rank.
    batch_points: Optional[int] = None
    # Minibatch epochs per trainer iteration (with batch_points). The SSE on the
    # whole training set, the metrics row, the best/patience bookkeeping and
    # checkpoint_every count iterations; the full-set SSE costs as much as a
    # quarter of an epoch of the Panda presets, so they take several epochs per
    # iteration. The epochs are seeded in order (epoch e of iteration i draws
    # the batches of epoch i * k + e), so k epochs per iteration with a constant
    # rate train exactly as k iterations of one epoch.
    epochs_per_iteration: int = 1
    # Training loss: "joint" (the paper's SSE, 1/2 sum (q - q*)^2 over the joint
    # angles) or "task" (the same sum over W(q*) (q - q*): the tip's position
    # error over task_length, its orientation error in radians and the error
    # along the self-motion, train.task_space_weights). With "task" the SSE in
    # the metrics and the summary is that loss; `mnn eval`'s sse stays the joint one.
    loss: str = "joint"
    # Metres of position error that weigh as one radian of orientation error
    # (the task loss): 0.3 m makes the Panda goals 0.2 mm and 0.04 deg alike.
    task_length: float = 0.3
    # Weight of the squared self-motion error (rad^2) in the task loss: below 1
    # the network spends less of its accuracy on the posture along the
    # self-motion (the z it is asked for) and more on the tip.
    task_null_weight: float = 1.0
    # Gradient path: "autograd" or "adjoint" (the paper's double back-propagation).
    gradient: str = "autograd"
    # float64 makes runs reproducible to the last bit and lets SSE go low.
    dtype: str = "float64"
    device: str = "cpu"
    seed: int = 0
    checkpoint_every: int = 50


@dataclass
class LineConfig:
    # E2 / Fig. 5: the line x2 = -x1 + 2, z = 0.
    start: list = field(default_factory=lambda: [0.0, 2.0])
    end: list = field(default_factory=lambda: [2.0, 0.0])
    # Points at which the network is queried along the line (one memory step
    # each). null = at the training step data.step (a memory network depends
    # on its input history, so it is queried as it was trained); the paper's
    # Fig. 5 has 60 (every 0.047 m), which configs/paper.yaml keeps.
    samples: Optional[int] = None


@dataclass
class CaseConfig:
    name: str = "X1"
    start: list = field(default_factory=lambda: [0.71, 0.71])
    end: list = field(default_factory=lambda: [0.9, 0.9])


def _default_cases() -> list:
    # E3 / Figs. 6-8 (paper.md section 4) for the arm l = (2, 0.5, 0.5).
    return [
        CaseConfig("X1", [0.71, 0.71], [0.9, 0.9]),
        CaseConfig("X2", [2.0, 2.0], [2.12, 2.12]),
        CaseConfig("X3", [2.0, 2.0], [2.14, 2.14]),
    ]


@dataclass
class ControlConfig:
    # "ideal": decoupled unit-inertia joints, q_ddot = tau, semi-implicit Euler
    # with step dt (the paper gives no dynamics, gains or step; this isolates
    # the control laws). "mujoco": the arm in MuJoCo, uniform-rod links of
    # arm.masses, same step (mnn_torch/paper/control/sim_mujoco.py).
    plant: str = "ideal"
    # Gravity along -x2 (the arm in a vertical plane, x2 up); null = the
    # plant's own: off for ideal (it has no gravity), on for mujoco.
    gravity: Optional[bool] = None
    # How a law's output u reaches the motors: "none" (tau = u), "gravity"
    # (tau = u + g(q)) or "computed_torque" (tau = M(q) u + c + g, which turns
    # the real arm into the ideal plant). Every mode is tau = u on the ideal plant.
    compensation: str = "gravity"
    # Joint-space gains (kp_joint, kd_joint, kv) on a plant with inertia:
    # "inertia" scales them per joint by M_jj at the start posture (the
    # standard independent-joint tuning: each joint then responds like the
    # unit-inertia joint the gains were tuned for; with "none", joint 1 of the
    # singular arm in MuJoCo, M_11 = 8.3 kg m^2, lags: the neural max
    # deviation on X2 was 2.5x its ideal figure, 1.0x with "inertia").
    # computed_torque multiplies by the full M(q) and ignores it; on the ideal
    # plant M = I, so both give the same run.
    gain_scaling: str = "inertia"
    # MuJoCo plant: reflected rotor inertia of each joint's drive (kg m^2),
    # added to the diagonal of M(q). 1 = the ideal plant's unit inertia, so the
    # MuJoCo arm is today's plant plus the links' inertia, coupling and
    # gravity. With 0 (bare links) every law, tuned for unit inertia, is
    # unstable at dt = 1 ms: the last link's inertia about its joint is
    # 0.04 kg m^2, and kd dt / I > 1.
    armature: float = 1.0
    dt: float = 0.001
    # Time to traverse a case's path (s); the desired point moves linearly.
    duration: float = 2.0
    # Extra time holding the end point, to see settling or drift (s).
    hold: float = 0.5
    # Eq. (11): tau = Kv (J^-1 Kp (X_d - X) - q_dot); scalar diagonal gains.
    kp: float = 20.0
    kv: float = 40.0
    # Joint PD of the neural controller: tau = kp_joint (q_d - q) - kd_joint q_dot.
    kp_joint: float = 400.0
    kd_joint: float = 40.0
    dls_damping: float = 0.05
    controllers: list = field(default_factory=lambda: ["rmrc", "neural", "dls", "pinv"])
    # Joint speed (rad/s) above which a run counts as unstable (blow-up).
    speed_limit: float = 50.0
    cases: list = field(default_factory=_default_cases)
    # Points of the desired path at which the neural controller queries the
    # network (one memory step each, in path order); q_d is interpolated
    # linearly in time between them. null = at the training step data.step
    # along each case's path; configs/singular.yaml keeps 20 per path.
    samples: Optional[int] = None
    # Oscillation detector: a joint-velocity reversal counts only when qd
    # swings from above +osc_amplitude to below -osc_amplitude (rad/s) or
    # back, so sensor-level jitter around zero is ignored.
    osc_amplitude: float = 0.05
    # Reversal rate (full cycles per second of run, worst joint) above which a
    # run is flagged unstable with reason "oscillation". Tracking one straight
    # line needs at most a few reversals per joint (about 1 Hz over 2.5 s).
    osc_max_hz: float = 2.0


@dataclass
class CircleConfig:
    # Beyond the paper (issue 11 item 4): a URDF arm's tip follows a circle
    # under the learned IK + joint PD, the exact IK + the same PD, and DLS rate
    # control (mnn_torch/paper/control/circle.py). On by default for URDF arms
    # (eval.circle: null turns it off); planar arms have E2/E3 instead and
    # must leave it at its defaults.
    # Centre (m, base frame); null = the tip at data.home, which is the centre
    # of the default training box, so the circle stays within `radius` of it.
    center: Optional[list] = None
    # 0.1 m: inside the Panda presets' boxes (+-0.25 m, pose +-0.2 m) with
    # room to spare, where the network is trained.
    radius: float = 0.1
    # Normal of the circle's plane; [0, 0, 1] = horizontal (URDF z up).
    normal: list = field(default_factory=lambda: [0.0, 0.0, 1.0])
    # Seconds per revolution (constant speed, 0.16 m/s for r = 0.1 m, well
    # below the Panda's joint speed limits) and the number of revolutions.
    period: float = 4.0
    revolutions: float = 1.0
    # Extra time holding the start point at the end, to see settling (s).
    hold: float = 0.5
    # The plant, as eval.control: "ideal" (n unit-inertia joints) or
    # "mujoco" (the URDF in MuJoCo, its inertials, gravity along -z).
    plant: str = "ideal"
    gravity: Optional[bool] = None
    compensation: str = "gravity"
    gain_scaling: str = "inertia"
    # Reflected rotor inertia per joint (kg m^2, MuJoCo): 0.1, the order of
    # the Panda's drives (MuJoCo Menagerie's Panda model uses 0.1); the
    # README gives the circle with 0 and 1 too.
    armature: float = 0.1
    dt: float = 0.001
    # The E3 defaults: DLS kp, kv, the joint PD of neural/exact.
    kp: float = 20.0
    kv: float = 40.0
    kp_joint: float = 400.0
    kd_joint: float = 40.0
    # lam of DLS (units of J: m per rad); small, the circle stays far from
    # singular postures.
    dls_damping: float = 0.01
    controllers: list = field(default_factory=lambda: ["neural", "exact", "dls"])
    # Network / exact-IK queries around the circle; null = spaced at the
    # training step data.step along the arc (one memory step each).
    samples: Optional[int] = None
    speed_limit: float = 50.0
    osc_amplitude: float = 0.05
    osc_max_hz: float = 2.0


@dataclass
class EvalConfig:
    line: Optional[LineConfig] = field(default_factory=LineConfig)
    control: Optional[ControlConfig] = None
    circle: Optional[CircleConfig] = field(default_factory=CircleConfig)


@dataclass
class Config:
    name: str = "paper"
    arm: ArmConfig = field(default_factory=ArmConfig)
    data: DataConfig = field(default_factory=DataConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)


# ---------------------------------------------------------------- conversion
_LIST_ELEM = {
    ("ArmConfig", "lengths"): float,
    ("ArmConfig", "weights"): float,
    ("ArmConfig", "masses"): float,
    ("ArmConfig", "primary_joints"): int,
    ("RegionConfig", "center"): float,
    ("RegionConfig", "half_size"): float,
    ("DataConfig", "z_range"): float,
    ("DataConfig", "home"): float,
    ("ModelConfig", "hidden"): int,
    ("LineConfig", "start"): float,
    ("LineConfig", "end"): float,
    ("CaseConfig", "start"): float,
    ("CaseConfig", "end"): float,
    ("ControlConfig", "controllers"): str,
    ("ControlConfig", "cases"): "CaseConfig",
    ("CircleConfig", "center"): float,
    ("CircleConfig", "normal"): float,
    ("CircleConfig", "controllers"): str,
}


def _unwrap_optional(tp):
    origin = typing.get_origin(tp)
    if origin is Union or (hasattr(types, "UnionType") and origin is getattr(types, "UnionType")):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        return args[0], True
    return tp, False


def _convert_scalar(value: Any, tp, key: str):
    if tp is bool:
        if isinstance(value, bool):
            return value
        raise ConfigError(f"{key}: expected true or false, got {value!r}")
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            if isinstance(value, float) and value.is_integer():
                return int(value)
            raise ConfigError(f"{key}: expected an integer, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, str):
            # YAML 1.1 reads 1e-11 (no dot) as a string; accept numeric strings.
            try:
                value = float(value)
            except ValueError:
                raise ConfigError(f"{key}: expected a number, got {value!r}") from None
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{key}: expected a number, got {value!r}")
        try:
            f = float(value)
        except OverflowError:
            raise ConfigError(f"{key}: number too large, got {value!r}") from None
        if not math.isfinite(f):
            raise ConfigError(f"{key}: expected a finite number, got {value!r}")
        return f
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{key}: expected a string, got {value!r}")
        return value
    raise ConfigError(f"{key}: unsupported type {tp}")  # pragma: no cover


def _build(cls, data: Any, prefix: str):
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"{prefix or 'config'}: expected a mapping of keys, got {data!r}")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    for k in data:
        if k not in names:
            where = f"{prefix}.{k}" if prefix else str(k)
            raise ConfigError(f"{where}: unknown key (valid keys: {', '.join(sorted(names))})")
    kwargs = {}
    for f in dataclasses.fields(cls):
        if f.name not in data:
            continue
        key = f"{prefix}.{f.name}" if prefix else f.name
        kwargs[f.name] = _value(cls, f.name, hints[f.name], data[f.name], key)
    return cls(**kwargs)


def _value(cls, name: str, tp, value: Any, key: str):
    tp, optional = _unwrap_optional(tp)
    if value is None:
        if optional:
            return None
        raise ConfigError(f"{key}: a value is required (got null)")
    if dataclasses.is_dataclass(tp):
        return _build(tp, value, key)
    if tp is list:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{key}: expected a list, got {value!r}")
        elem = _LIST_ELEM[(cls.__name__, name)]
        if elem == "CaseConfig":
            return [_build(CaseConfig, v, f"{key}[{i}]") for i, v in enumerate(value)]
        return [_convert_scalar(v, elem, f"{key}[{i}]") for i, v in enumerate(value)]
    return _convert_scalar(value, tp, key)


def config_from_dict(data: Any) -> Config:
    """Build and validate a :class:`Config` from a plain mapping."""
    cfg = _build(Config, data, "")
    arm = data.get("arm") if isinstance(data, dict) else None
    if cfg.arm.urdf is not None:
        if isinstance(arm, dict) and arm.get("lengths") is not None:
            raise ConfigError("arm.lengths, arm.urdf: give one of them (lengths for a planar arm, urdf for a spatial one), not both")
        cfg.arm.lengths = None
    validate(cfg)
    return cfg


def config_to_dict(cfg: Config) -> dict:
    return dataclasses.asdict(cfg)


def load_config(path: str | Path, overrides: list[str] | None = None) -> Config:
    """Read a YAML file, apply ``key=value`` overrides, validate."""
    return config_from_dict(load_config_dict(path, overrides))


def _resolve_urdf_in(data: dict, base_dir) -> None:
    arm = data.get("arm")
    if isinstance(arm, dict) and isinstance(arm.get("urdf"), str) and arm["urdf"] and not arm["urdf"].startswith(PACKAGE_PREFIX):
        arm["urdf"] = resolve_urdf(arm["urdf"], base_dir)


def load_config_dict(path: str | Path, overrides: list[str] | None = None) -> dict:
    """The YAML file as a plain mapping with the overrides applied (not yet
    validated: :func:`config_from_dict` does that). ConfigError on a missing,
    unreadable or non-mapping file.

    A relative ``arm.urdf`` in the file is made absolute against the file's
    folder; one given as an override, against the working directory.
    ``package://mnn_torch/...`` is kept as written (portable; resolved when
    the arm is built)."""
    p = Path(path)
    if not p.exists():
        raise ConfigError(f"{p}: config file not found")
    if p.is_dir():
        raise ConfigError(f"{p}: is a directory, expected a YAML config file")
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise ConfigError(f"{p}: cannot read config file ({e.__class__.__name__})") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        raise ConfigError(f"{p}: not valid YAML{where}") from None
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"{p}: expected a mapping of config keys at the top level")
    _resolve_urdf_in(data, p.resolve().parent)
    urdf_before = (data.get("arm") or {}).get("urdf") if isinstance(data.get("arm"), dict) else None
    data = apply_overrides(data, overrides or [])
    if isinstance(data.get("arm"), dict) and data["arm"].get("urdf") != urdf_before:
        _resolve_urdf_in(data, None)
    return data


def apply_overrides(data: dict, overrides: list[str]) -> dict:
    """Apply ``a.b.c=value`` strings (value parsed as YAML) to a nested mapping."""
    data = copy.deepcopy(data)
    for item in overrides:
        if "=" not in item:
            raise ConfigError(f"--set {item!r}: expected key=value, e.g. --set train.max_iter=500")
        key, raw = item.split("=", 1)
        key = key.strip()
        if not key:
            raise ConfigError(f"--set {item!r}: empty key")
        try:
            val = yaml.safe_load(raw)
        except yaml.YAMLError:
            raise ConfigError(f"--set {key}: value {raw!r} is not valid YAML") from None
        node = data
        parts = key.split(".")
        for part in parts[:-1]:
            nxt = node.get(part)
            if nxt is None:
                nxt = {}
                node[part] = nxt
            if not isinstance(nxt, dict):
                raise ConfigError(f"--set {key}: {part} is not a section")
            node = nxt
        node[parts[-1]] = val
    return data


# ---------------------------------------------------------------- validation
def _need(cond: bool, key: str, msg: str) -> None:
    if not cond:
        raise ConfigError(f"{key}: {msg}")


def _choice(value: str, key: str, options: tuple) -> None:
    _need(value in options, key, f"must be one of {', '.join(options)}, got {value!r}")


def validate(cfg: Config) -> None:
    """Check ranges and cross-field rules; raise ConfigError naming the key.

    Each choice list is stated once: the library's own (q0 modes: solve.newton,
    model kinds: nn.model) come from the module that implements the choice;
    those of the paper's control lab and the optimizer directions are this
    module's constants above, which those modules import (so validating a
    config imports neither the lab nor the trainer).
    """
    from .nn.model import ACTIVATIONS, DTYPES, LOSSES, MODEL_KINDS
    from .solve.newton import Q0_MODES

    a = cfg.arm
    d = cfg.data
    r = d.region
    if a.urdf is None:
        _need(a.lengths is not None, "arm.lengths", "a value is required (got null): give arm.lengths (planar) or arm.urdf (spatial)")
        for key in ("tip_link", "base_link", "task", "primary_joints"):
            _need(getattr(a, key) is None, f"arm.{key}", "is for URDF arms (arm.urdf); a planar arm has only lengths and weights")
        _need(len(a.lengths) >= 3, "arm.lengths", f"a redundant planar arm needs at least 3 links, got {len(a.lengths)}")
        for i, v in enumerate(a.lengths):
            _need(v > 0, f"arm.lengths[{i}]", f"must be positive, got {v}")
        n = len(a.lengths)
        if a.masses is not None:
            _need(len(a.masses) == n, "arm.masses", f"needs one mass per link ({n}), got {len(a.masses)}")
            for i, v in enumerate(a.masses):
                _need(v > 0, f"arm.masses[{i}]", f"must be positive (kg), got {v}")
    else:
        _need(a.masses is None, "arm.masses", "is for planar arms; a URDF arm's masses come from its <inertial> elements")
        n = _validate_urdf_arm(cfg)
        if d.home is not None and len(d.home) == n:
            lo, hi = _urdf_limits(cfg)
            for i, v in enumerate(d.home):
                _need(lo[i] <= v <= hi[i], f"data.home[{i}]", f"{v} is outside the joint limits [{lo[i]:g}, {hi[i]:g}]")
    if a.weights is not None:
        what = "link" if a.urdf is None else "movable joint"
        _need(len(a.weights) == n, "arm.weights", f"needs one weight per {what} ({n}), got {len(a.weights)}")
        for i, v in enumerate(a.weights):
            _need(v > 0, f"arm.weights[{i}]", f"must be positive, got {v}")

    _choice(r.kind, "data.region.kind", ("sector", "box"))
    if a.urdf is None:
        _need(r.kind == "sector", "data.region.kind", "a planar arm's region is a sector of its workspace annulus")
        for key in ("center", "half_size", "max_angle_deg"):
            _need(getattr(r, key) is None, f"data.region.{key}", "is for box regions of URDF arms")
        _need(d.angle_step_deg is None, "data.angle_step_deg", "is for pose tasks of URDF arms")
        r_lo, total = _arm(a).reach()
        _need(r.margin >= 0, "data.region.margin", f"must be >= 0, got {r.margin}")
        rmin, rmax = region_radii(cfg)
        if r.r_min is not None:
            _need(r.r_min >= r_lo, "data.region.r_min", f"must be >= the arm's inner reach {r_lo:g}, got {r.r_min}")
        if r.r_max is not None:
            _need(r.r_max <= total, "data.region.r_max", f"must be <= the arm's reach {total:g}, got {r.r_max}")
        _need(rmax > rmin, "data.region", f"empty region: r_min={rmin:g} >= r_max={rmax:g}")
        _need(r.angle_max_deg > r.angle_min_deg, "data.region", f"empty region: angle_min_deg={r.angle_min_deg:g} >= angle_max_deg={r.angle_max_deg:g}")
        _need(r.angle_max_deg - r.angle_min_deg <= 360, "data.region.angle_max_deg", "angle span must be <= 360 degrees")
    else:
        _need(r.kind == "box", "data.region.kind", "a URDF arm's region must be a box (data.region.kind: box)")
        _need(r.half_size is not None, "data.region.half_size", "a box needs half_size [hx, hy, hz] (metres)")
        _need(len(r.half_size) == 3, "data.region.half_size", f"must be [hx, hy, hz], got {r.half_size}")
        for i, v in enumerate(r.half_size):
            _need(v >= 0, f"data.region.half_size[{i}]", f"must be >= 0, got {v}")
        _need(max(r.half_size) > 0, "data.region.half_size", "empty box: every half size is 0")
        if r.center is not None:
            _need(len(r.center) == 3, "data.region.center", f"must be [x, y, z] or null, got {r.center}")
        if (a.task or "position") == "pose":
            _need(r.max_angle_deg is not None, "data.region.max_angle_deg", "a pose task needs the orientation range (degrees)")
            _need(0 <= r.max_angle_deg <= 180, "data.region.max_angle_deg", f"must be in [0, 180], got {r.max_angle_deg}")
            if d.angle_step_deg is not None:
                _need(d.angle_step_deg >= 0, "data.angle_step_deg", f"must be >= 0, got {d.angle_step_deg}")
        else:
            _need(r.max_angle_deg is None, "data.region.max_angle_deg", "is for pose tasks (arm.task: pose)")
            _need(d.angle_step_deg is None, "data.angle_step_deg", "is for pose tasks (arm.task: pose)")
        _need(d.paths == "random", "data.paths", f"box regions use smooth random paths: set data.paths: random, got {d.paths!r}")
    _need(d.train_points > 0, "data.train_points", f"must be a positive count, got {d.train_points}")
    _need(d.test_points > 0, "data.test_points", f"must be a positive count, got {d.test_points}")
    _need(d.sequence_length > 0, "data.sequence_length", f"must be a positive count, got {d.sequence_length}")
    _need(d.sequence_length <= max(d.train_points, d.test_points), "data.sequence_length",
          f"must be <= the number of points ({max(d.train_points, d.test_points)}), got {d.sequence_length}")
    _need(d.train_points + d.test_points <= 10_000_000, "data.train_points", "train_points + test_points must be <= 10 million")
    _choice(d.paths, "data.paths", ("raster", "random", "mixed"))
    _choice(d.test_region, "data.test_region", ("inside", "outside"))
    if d.test_region == "outside":
        _need(r.angle_max_deg - r.angle_min_deg <= 340, "data.test_region",
              "outside needs an angle span <= 340 degrees (the band adds 10 degrees on each side)")
    _need(d.step > 0, "data.step", f"must be positive, got {d.step}")
    _need(d.turn_deg >= 0, "data.turn_deg", f"must be >= 0, got {d.turn_deg}")
    _need(len(d.z_range) == 2 and d.z_range[0] <= d.z_range[1], "data.z_range", f"must be [low, high] with low <= high, got {d.z_range}")
    _need(d.z_range[0] <= 0 <= d.z_range[1], "data.z_range", f"must include z = 0, got {d.z_range}")
    _need(0 <= d.z_zero_fraction <= 1, "data.z_zero_fraction", f"must be in [0, 1], got {d.z_zero_fraction}")
    _choice(d.q0_mode, "data.q0_mode", Q0_MODES)
    if d.home is not None:
        _need(len(d.home) == n, "data.home", f"needs one angle per joint ({n}), got {len(d.home)}")
    _need(d.tol > 0, "data.tol", f"must be positive, got {d.tol}")
    _need(d.max_iter > 0, "data.max_iter", f"must be a positive count, got {d.max_iter}")
    _need(d.max_joint_step > 0, "data.max_joint_step", f"must be positive, got {d.max_joint_step}")

    m = cfg.model
    _choice(m.kind, "model.kind", MODEL_KINDS)
    _need(len(m.hidden) >= 1, "model.hidden", "needs at least one hidden layer (NBCC >= 1)")
    for i, h in enumerate(m.hidden):
        _need(h > 0, f"model.hidden[{i}]", f"must be a positive count, got {h}")
    _need(m.memory_delay in (0, 1), "model.memory_delay", f"must be 0 or 1, got {m.memory_delay}")
    if m.init_range is None:
        _need(m.kind == "mlp", "model.init_range", "null (fan-in scaled) is for model.kind mlp; the mnn takes a positive range")
    else:
        _need(m.init_range > 0, "model.init_range", f"must be positive or null, got {m.init_range}")
    _choice(m.activation, "model.activation", ACTIVATIONS)
    _need(m.activation == "sigmoid" or m.kind == "mlp", "model.activation",
          f"{m.activation!r} is for model.kind mlp; the mnn's neurons are the paper's sigmoid")

    t = cfg.train
    _choice(t.optimizer, "train.optimizer", ("goldstein", "lbfgs", "adam"))
    _choice(t.direction, "train.direction", DIRECTIONS)
    _choice(t.gradient, "train.gradient", ("autograd", "adjoint"))
    _choice(t.dtype, "train.dtype", tuple(DTYPES))
    _need(t.max_iter > 0, "train.max_iter", f"must be a positive count, got {t.max_iter}")
    _need(t.patience > 0, "train.patience", f"must be a positive count, got {t.patience}")
    if t.target_sse is not None:
        _need(t.target_sse >= 0, "train.target_sse", f"must be >= 0, got {t.target_sse}")
    if t.time_limit_s is not None:
        _need(t.time_limit_s > 0, "train.time_limit_s", f"must be positive, got {t.time_limit_s}")
    _need(0 < t.xi1 < t.xi2 < 1, "train.xi1", f"must satisfy 0 < xi1 < xi2 < 1, got xi1={t.xi1}, xi2={t.xi2}")
    _need(0 <= t.eta_min < t.eta_max, "train.eta_max", f"must satisfy 0 <= eta_min < eta_max, got eta_min={t.eta_min}, eta_max={t.eta_max}")
    _need(t.eta_min < t.eta_init <= t.eta_max, "train.eta_init", f"must be in (eta_min, eta_max], got {t.eta_init}")
    _need(t.max_evals > 0, "train.max_evals", f"must be a positive count, got {t.max_evals}")
    _need(t.history_size > 0, "train.history_size", f"must be a positive count, got {t.history_size}")
    _need(t.lr > 0, "train.lr", f"must be positive, got {t.lr}")
    _choice(t.lr_schedule, "train.lr_schedule", ("constant", "cosine"))
    _need(t.lr_end > 0, "train.lr_end", f"must be positive, got {t.lr_end}")
    if t.lr_schedule == "cosine":
        _need(t.lr_end <= t.lr, "train.lr_end", f"must be <= train.lr ({t.lr}) for the cosine schedule, got {t.lr_end}")
    if t.batch_points is not None:
        _need(t.batch_points > 0, "train.batch_points", f"must be a positive count or null (full batch), got {t.batch_points}")
        _need(t.optimizer == "adam", "train.batch_points",
              f"minibatches are for train.optimizer adam; {t.optimizer} takes the full batch (null)")
    _need(t.epochs_per_iteration > 0, "train.epochs_per_iteration", f"must be a positive count, got {t.epochs_per_iteration}")
    if t.epochs_per_iteration > 1:
        _need(t.batch_points is not None, "train.epochs_per_iteration",
              "more than one epoch per iteration needs minibatches (train.batch_points)")
    _choice(t.loss, "train.loss", LOSSES)
    _need(t.task_length > 0, "train.task_length", f"must be positive (metres), got {t.task_length}")
    _need(t.task_null_weight > 0, "train.task_null_weight", f"must be positive, got {t.task_null_weight}")
    if t.gradient == "adjoint":
        _need(t.loss == "joint", "train.loss", "the adjoint gradient is the joint SSE's; the task loss takes train.gradient autograd")
        _need(m.activation in ("sigmoid", "tanh"), "train.gradient",
              f"adjoint supports the sigmoid and tanh activations, not {m.activation!r} (use autograd)")
    _need(t.checkpoint_every > 0, "train.checkpoint_every", f"must be a positive count, got {t.checkpoint_every}")
    _need(t.device == "cpu" or t.device.startswith("cuda"), "train.device", f"must be cpu or cuda[:N], got {t.device!r}")

    e = cfg.eval
    if e.line is not None:
        _need(len(e.line.start) == 2, "eval.line.start", f"must be [x1, x2], got {e.line.start}")
        _need(len(e.line.end) == 2, "eval.line.end", f"must be [x1, x2], got {e.line.end}")
        if e.line.samples is not None:
            _need(e.line.samples >= 2, "eval.line.samples", f"must be >= 2 or null (the training step), got {e.line.samples}")
    c = e.control
    if c is not None:
        _choice(c.plant, "eval.control.plant", PLANTS)
        _need(not (c.plant == "ideal" and c.gravity), "eval.control.gravity",
              "the ideal plant has no gravity: use plant: mujoco, or gravity: false / null")
        _choice(c.compensation, "eval.control.compensation", COMPENSATIONS)
        _choice(c.gain_scaling, "eval.control.gain_scaling", GAIN_SCALINGS)
        _need(c.armature >= 0, "eval.control.armature", f"must be >= 0 (kg m^2), got {c.armature}")
        for key in ("dt", "duration", "kp", "kv", "kp_joint", "kd_joint", "speed_limit"):
            _need(getattr(c, key) > 0, f"eval.control.{key}", f"must be positive, got {getattr(c, key)}")
        _need(c.hold >= 0, "eval.control.hold", f"must be >= 0, got {c.hold}")
        _need(c.dls_damping > 0, "eval.control.dls_damping", f"must be positive, got {c.dls_damping}")
        _need(c.duration / c.dt <= 1e6, "eval.control.dt", "too many steps (duration / dt > 1e6)")
        for i, ctl in enumerate(c.controllers):
            _choice(ctl, f"eval.control.controllers[{i}]", CONTROLLERS)
        _need(len(c.cases) >= 1, "eval.control.cases", "needs at least one case")
        for i, case in enumerate(c.cases):
            _need(len(case.start) == 2 and len(case.end) == 2, f"eval.control.cases[{i}]", "start and end must be [x1, x2]")
        if c.samples is not None:
            _need(c.samples >= 2, "eval.control.samples", f"must be >= 2 or null (the training step), got {c.samples}")
        _need(c.osc_amplitude > 0, "eval.control.osc_amplitude", f"must be positive, got {c.osc_amplitude}")
        _need(c.osc_max_hz > 0, "eval.control.osc_max_hz", f"must be positive, got {c.osc_max_hz}")
    _validate_circle(cfg)


def _validate_circle(cfg: Config) -> None:
    """eval.circle: URDF arms only (a planar arm keeps the defaults); ranges and choices."""
    c = cfg.eval.circle
    if c is None:
        return
    if cfg.arm.urdf is None:
        _need(c == CircleConfig(), "eval.circle", "is for URDF arms (the planar arm has E2/E3: eval.line, eval.control); leave it out or null")
        return
    if c.center is not None:
        _need(len(c.center) == 3, "eval.circle.center", f"must be [x, y, z] or null (the tip at data.home), got {c.center}")
    _need(len(c.normal) == 3, "eval.circle.normal", f"must be [nx, ny, nz], got {c.normal}")
    _need(math.sqrt(sum(v * v for v in c.normal)) > 1e-9, "eval.circle.normal", f"must be a non-zero vector, got {c.normal}")
    for key in ("radius", "period", "revolutions", "dt", "kp", "kv", "kp_joint", "kd_joint", "dls_damping", "speed_limit",
                "osc_amplitude", "osc_max_hz"):
        _need(getattr(c, key) > 0, f"eval.circle.{key}", f"must be positive, got {getattr(c, key)}")
    _need(c.hold >= 0, "eval.circle.hold", f"must be >= 0, got {c.hold}")
    _need(c.armature >= 0, "eval.circle.armature", f"must be >= 0 (kg m^2), got {c.armature}")
    _need((c.period * c.revolutions + c.hold) / c.dt <= 1e6, "eval.circle.dt", "too many steps ((period x revolutions + hold) / dt > 1e6)")
    _choice(c.plant, "eval.circle.plant", PLANTS)
    _need(not (c.plant == "ideal" and c.gravity), "eval.circle.gravity",
          "the ideal plant has no gravity: use plant: mujoco, or gravity: false / null")
    _choice(c.compensation, "eval.circle.compensation", COMPENSATIONS)
    _choice(c.gain_scaling, "eval.circle.gain_scaling", GAIN_SCALINGS)
    _need(len(c.controllers) >= 1, "eval.circle.controllers", "needs at least one controller")
    for i, ctl in enumerate(c.controllers):
        _choice(ctl, f"eval.circle.controllers[{i}]", CIRCLE_CONTROLLERS)
    if c.samples is not None:
        _need(c.samples >= 2, "eval.circle.samples", f"must be >= 2 or null (the training step), got {c.samples}")


def _arm(a: ArmConfig):
    from .kinematics.planar import PlanarArm

    return PlanarArm(a.lengths, a.weights)


def _validate_urdf_arm(cfg: Config) -> int:
    """Checks of a URDF arm's keys; builds the chain once (errors name arm.urdf). Returns n."""
    a = cfg.arm
    _need(a.urdf != "", "arm.urdf", "must be a file path, got ''")
    _need(a.tip_link is not None and a.tip_link != "", "arm.tip_link", "a URDF arm needs the end-effector link name")
    if a.task is not None:
        _choice(a.task, "arm.task", ("position", "pose"))
    path = Path(resolve_urdf(a.urdf))
    _need(path.is_file(), "arm.urdf", f"file not found: {path}")
    from .kinematics.arms import make_arm

    # weights and primary_joints are checked on their own keys: build the bare chain first.
    bare = dataclasses.replace(a, weights=None, primary_joints=None)
    try:
        arm = make_arm(bare)
    except (ValueError, OSError, KeyError) as e:
        raise ConfigError(f"arm.urdf: {_first_line(e)}") from None
    if a.primary_joints is not None:
        try:
            make_arm(dataclasses.replace(a, weights=None))
        except ValueError as e:
            raise ConfigError(f"arm.primary_joints: {_first_line(e)}") from None
    return arm.n


def _first_line(e: BaseException) -> str:
    return str(e).strip().splitlines()[0] if str(e).strip() else e.__class__.__name__


def _urdf_limits(cfg: Config) -> tuple[list, list]:
    from .kinematics.arms import make_arm

    lo, hi = make_arm(dataclasses.replace(cfg.arm, weights=None, primary_joints=None)).joint_limits()
    return lo.tolist(), hi.tolist()


def region_radii(cfg: Config) -> tuple[float, float]:
    """The region's (r_min, r_max) after applying the defaults."""
    r_lo, total = _arm(cfg.arm).reach()
    r = cfg.data.region
    rmin = r.r_min if r.r_min is not None else r_lo + r.margin
    rmax = r.r_max if r.r_max is not None else total - r.margin
    return rmin, rmax


def content_hash(obj: Any) -> str:
    """Stable short hash of a JSON-able object (dataset cache key)."""
    blob = json.dumps(obj, sort_keys=True, default=str).encode()
    return hashlib.sha256(blob).hexdigest()[:16]
