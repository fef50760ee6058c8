"""The paper lab's configuration: the ``eval`` section of a config file.

The library's :class:`mnn_torch.config.Config` keeps ``eval`` as the mapping it
was given; :func:`eval_config` builds it into :class:`EvalConfig` (E2's line,
E3's control cases, the circle of URDF arms) and validates it, every error a
:class:`~mnn_torch.config.ConfigError` naming the key (``eval.control.kp``).
:func:`config_from_dict` and :func:`load_config` check both the library's
sections and this one: what the CLI and the lab's entry points load with.

The YAML is flat: ``eval.control.kp`` and ``eval.circle.kp`` are the shared
fields of :class:`PlantGains`, which both sections inherit.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Optional, Union

from .. import config as core
from ..config import Config, build_section, choice, need

__all__ = [
    "LineConfig",
    "CaseConfig",
    "PlantGains",
    "ControlConfig",
    "CircleConfig",
    "TrackConfig",
    "EvalConfig",
    "eval_config",
    "config_from_dict",
    "load_config",
    "CONTROLLERS",
    "CIRCLE_CONTROLLERS",
    "TRACK_CONTROLLERS",
    "COMPENSATIONS",
    "GAIN_SCALINGS",
    "PLANTS",
]

# The choice lists the lab's config validates against, stated here so that
# validating a config does not import the control lab; the modules that
# implement each choice (paper.control.controllers / plant) import them.

#: The controllers :func:`mnn_torch.paper.control.experiment.make_controllers` builds
#: (eq. 11 RMRC, damped least squares, pseudo-inverse eq. 1, the neural
#: controller): eval.control.controllers.
CONTROLLERS = ("rmrc", "neural", "dls", "pinv")
#: The controllers of the Cartesian circle of URDF arms (eval.circle.controllers,
#: :mod:`mnn_torch.paper.control.circle`): network IK + PD, exact IK + PD, task-space DLS.
CIRCLE_CONTROLLERS = ("neural", "exact", "dls")
#: The controllers of the tracking across the workspace (eval.track.controllers,
#: :mod:`mnn_torch.paper.control.track`): the seeded network, the exact seeded IK, DLS.
TRACK_CONTROLLERS = ("neural", "exact", "dls")
#: How a law's output u becomes the motor torque (see :mod:`mnn_torch.paper.control.controllers`).
COMPENSATIONS = ("none", "gravity", "computed_torque")
#: How the law's joint-space gains meet the plant's inertia (see :mod:`mnn_torch.paper.control.controllers`).
GAIN_SCALINGS = ("none", "inertia")
#: The plants E3 and the circle can run on (eval.control.plant, eval.circle.plant): the ideal plant
#: (:mod:`mnn_torch.paper.control.plant`) or the arm in MuJoCo (:mod:`mnn_torch.paper.control.sim_mujoco`).
PLANTS = ("ideal", "mujoco")


@dataclass
class LineConfig:
    # E2 / Fig. 5: the line x2 = -x1 + 2, z = 0, from this point [x1, x2] (m).
    start: list[float] = field(default_factory=lambda: [0.0, 2.0])
    # The line's end point [x1, x2] (m).
    end: list[float] = field(default_factory=lambda: [2.0, 0.0])
    # Points at which the network is queried along the line (one memory step
    # each). null = at the training step data.step (a memory network depends
    # on its input history, so it is queried as it was trained; 30 points on the
    # default line); the paper's Fig. 5 has 60 (every 0.047 m), which
    # configs/paper.yaml keeps.
    samples: Optional[int] = None

    def check(self) -> None:
        """eval.line.*"""
        need(len(self.start) == 2, "eval.line.start", f"must be [x1, x2], got {self.start}")
        need(len(self.end) == 2, "eval.line.end", f"must be [x1, x2], got {self.end}")
        if self.samples is not None:
            need(self.samples >= 2, "eval.line.samples", f"must be >= 2 or null (the training step), got {self.samples}")


@dataclass
class CaseConfig:
    # The case's name in the report and the figures.
    name: str = "X1"
    # The straight segment's start point [x1, x2] (m).
    start: list[float] = field(default_factory=lambda: [0.71, 0.71])
    # Its end point [x1, x2] (m).
    end: list[float] = field(default_factory=lambda: [0.9, 0.9])


def _default_cases() -> list:
    # E3 / Figs. 6-8 (paper.md section 4) for the arm l = (2, 0.5, 0.5).
    return [
        CaseConfig("X1", [0.71, 0.71], [0.9, 0.9]),
        CaseConfig("X2", [2.0, 2.0], [2.12, 2.12]),
        CaseConfig("X3", [2.0, 2.0], [2.14, 2.14]),
    ]


@dataclass
class PlantGains:
    """The plant, gains and stability limits that E3 (eval.control) and the
    circle (eval.circle) share; the defaults are E3's, the circle overrides
    armature, dls_damping and controllers."""

    # "ideal": decoupled unit-inertia joints, q_ddot = tau, semi-implicit Euler
    # with step dt (the paper gives no dynamics, gains or step; this isolates
    # the control laws). "mujoco": the arm in MuJoCo (planar: uniform-rod links
    # of arm.masses; URDF: its inertials, gravity along -z), same step
    # (mnn_torch/paper/control/sim_mujoco.py). eval.track leaves it out: it runs on
    # every plant of eval.track.plants.
    plant: str = "ideal"
    # Gravity on the MuJoCo plant (a planar arm in a vertical plane: along -x2,
    # x2 up; a URDF arm: along -z); null = the plant's own: off for ideal (it has
    # no gravity, true is an error), on for mujoco.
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
    # added to the diagonal of M(q). E3's 1 = the ideal plant's unit inertia, so
    # the MuJoCo arm is the ideal plant plus the links' inertia, coupling and
    # gravity. With 0 (bare links) every law, tuned for unit inertia, is
    # unstable at dt = 1 ms: the last link's inertia about its joint is
    # 0.04 kg m^2, and kd dt / I > 1.
    armature: float = 1.0
    # Control and integration step (s): the laws run and the plant steps every dt.
    dt: float = 0.001
    # Extra time holding the path's last point (s; the circle's and the track's is
    # their start point), to see settling or drift.
    hold: float = 0.5
    # Position-loop gain (scalar diagonal) of the rate laws: eq. (11) tau = Kv
    # (J^-1 Kp (X_d - X) - q_dot) of E3's rmrc, the same with E3's dls and pinv and
    # the circle's dls; eval.track: every law's feedback (docs/control.md).
    kp: float = 20.0
    # Velocity-loop gain Kv of the same laws (eq. 11).
    kv: float = 40.0
    # Joint PD of the neural controller (and the circle's exact-IK one): tau =
    # kp_joint (q_d - q) - kd_joint q_dot; eval.track does not use it.
    kp_joint: float = 400.0
    # The joint PD's damping kd_joint (kp_joint above); eval.track does not use it.
    kd_joint: float = 40.0
    # lam of damped least squares q_dot = J^T (J J^T + lam^2 I)^-1 x_dot (the dls
    # controller), in the units of J.
    dls_damping: float = 0.05
    # The controllers run, in this order: E3's rmrc (eq. 11), neural (the network's
    # answers + joint PD), dls (damped least squares) and pinv (the pseudo-inverse,
    # eq. 1); the circle's and track's: neural, exact, dls (their sections).
    controllers: list[str] = field(default_factory=lambda: ["rmrc", "neural", "dls", "pinv"])
    # Points of the desired path at which the neural controller queries the
    # network (one memory step each, in path order); q_d is interpolated
    # linearly in time between them. null = at the training step data.step
    # along the path (the circle: along the arc); configs/singular.yaml keeps 20
    # per path. eval.track does not use it (its controllers answer every tick).
    samples: Optional[int] = None
    # Joint speed (rad/s) above which a run counts as unstable (blow-up).
    speed_limit: float = 50.0
    # Oscillation detector: a joint-velocity reversal counts only when qd
    # swings from above +osc_amplitude to below -osc_amplitude (rad/s) or
    # back, so sensor-level jitter around zero is ignored.
    osc_amplitude: float = 0.05
    # Reversal rate (full cycles per second of run, worst joint) above which a
    # run is flagged unstable with reason "oscillation". Tracking one straight
    # line needs at most a few reversals per joint (about 1 Hz over 2.5 s).
    osc_max_hz: float = 2.0

    def check_plant_gains(self, prefix: str, controllers: tuple) -> None:
        """The shared keys, named ``prefix.key``; ``controllers``: the valid names."""
        choice(self.plant, f"{prefix}.plant", PLANTS)
        need(not (self.plant == "ideal" and self.gravity), f"{prefix}.gravity",
             "the ideal plant has no gravity: use plant: mujoco, or gravity: false / null")
        choice(self.compensation, f"{prefix}.compensation", COMPENSATIONS)
        choice(self.gain_scaling, f"{prefix}.gain_scaling", GAIN_SCALINGS)
        need(self.armature >= 0, f"{prefix}.armature", f"must be >= 0 (kg m^2), got {self.armature}")
        for key in ("dt", "kp", "kv", "kp_joint", "kd_joint", "dls_damping", "speed_limit", "osc_amplitude", "osc_max_hz"):
            need(getattr(self, key) > 0, f"{prefix}.{key}", f"must be positive, got {getattr(self, key)}")
        need(self.hold >= 0, f"{prefix}.hold", f"must be >= 0, got {self.hold}")
        for i, ctl in enumerate(self.controllers):
            choice(ctl, f"{prefix}.controllers[{i}]", controllers)
        if self.samples is not None:
            need(self.samples >= 2, f"{prefix}.samples", f"must be >= 2 or null (the training step), got {self.samples}")


@dataclass
class ControlConfig(PlantGains):
    """E3 (paper Figs. 6-8): the controllers on straight-line cases of a planar arm."""

    # Time to traverse a case's path (s); the desired point moves linearly.
    duration: float = 2.0
    # The straight-line cases [{name, start, end}]; the default is the paper's X1,
    # X2 and X3 (Figs. 6-8) for the arm l = (2, 0.5, 0.5) of configs/singular.yaml.
    cases: list[CaseConfig] = field(default_factory=_default_cases)

    def check(self) -> None:
        """eval.control.*"""
        self.check_plant_gains("eval.control", CONTROLLERS)
        need(self.duration > 0, "eval.control.duration", f"must be positive, got {self.duration}")
        need(self.duration / self.dt <= 1e6, "eval.control.dt", "too many steps (duration / dt > 1e6)")
        need(len(self.cases) >= 1, "eval.control.cases", "needs at least one case")
        for i, case in enumerate(self.cases):
            need(len(case.start) == 2 and len(case.end) == 2, f"eval.control.cases[{i}]", "start and end must be [x1, x2]")


@dataclass
class CircleConfig(PlantGains):
    """Beyond the paper: a URDF arm's tip follows a circle under the learned IK
    + joint PD, the exact IK + the same PD, and DLS rate control
    (mnn_torch/paper/control/circle.py). On by default for URDF arms
    (eval.circle: null turns it off); planar arms have E2/E3 instead and must
    leave it at its defaults. The plant and gains are E3's (PlantGains)."""

    # Centre (m, base frame); null = the tip at data.home, which is the centre
    # of the default training box, so the circle stays within `radius` of it.
    center: Optional[list[float]] = None
    # 0.1 m: inside the Panda presets' boxes (+-0.25 m, pose +-0.2 m) with
    # room to spare, where the network is trained.
    radius: float = 0.1
    # Normal of the circle's plane; [0, 0, 1] = horizontal (URDF z up).
    normal: list[float] = field(default_factory=lambda: [0.0, 0.0, 1.0])
    # Seconds per revolution (constant speed, 0.16 m/s for r = 0.1 m, well
    # below the Panda's joint speed limits).
    period: float = 4.0
    # The number of revolutions (may be fractional).
    revolutions: float = 1.0
    # Reflected rotor inertia per joint (kg m^2, MuJoCo): 0.1, the order of
    # the Panda's drives (MuJoCo Menagerie's Panda model uses 0.1); docs/control.md
    # gives the circle with 0 and 1 too.
    armature: float = 0.1
    # lam of DLS (units of J: m per rad); small, the circle stays far from
    # singular postures.
    dls_damping: float = 0.01
    # The controllers run, in this order: neural (the network's IK + joint PD),
    # exact (the exact IK + the same PD) and dls (task-space DLS rate control).
    controllers: list[str] = field(default_factory=lambda: ["neural", "exact", "dls"])

    def check(self, urdf: Optional[bool]) -> None:
        """eval.circle.*: URDF arms only (a planar arm keeps the defaults;
        ``urdf`` None: the arm is not known, that rule is not checked)."""
        if urdf is False:
            need(self == CircleConfig(), "eval.circle",
                 "is for URDF arms (the planar arm has E2/E3: eval.line, eval.control); leave it out or null")
            return
        if self.center is not None:
            need(len(self.center) == 3, "eval.circle.center", f"must be [x, y, z] or null (the tip at data.home), got {self.center}")
        need(len(self.normal) == 3, "eval.circle.normal", f"must be [nx, ny, nz], got {self.normal}")
        need(math.sqrt(sum(v * v for v in self.normal)) > 1e-9, "eval.circle.normal", f"must be a non-zero vector, got {self.normal}")
        for key in ("radius", "period", "revolutions"):
            need(getattr(self, key) > 0, f"eval.circle.{key}", f"must be positive, got {getattr(self, key)}")
        need(len(self.controllers) >= 1, "eval.circle.controllers", "needs at least one controller")
        self.check_plant_gains("eval.circle", CIRCLE_CONTROLLERS)
        need((self.period * self.revolutions + self.hold) / self.dt <= 1e6, "eval.circle.dt",
             "too many steps ((period x revolutions + hold) / dt > 1e6)")


@dataclass
class TrackConfig(PlantGains):
    """Beyond the paper: a URDF arm's flange follows a long closed pose path,
    a seeded network queried every control tick from the measured posture,
    beside the exact seeded IK and DLS (mnn_torch/paper/control/track.py).
    Runs for seeded networks (a box network's box does not hold the path);
    eval.track: null turns it off. Planar arms must leave it at its defaults."""

    # Both plants, one run each per controller (the plant key of PlantGains is
    # not used here: list the plants).
    plants: list[str] = field(default_factory=lambda: ["ideal", "mujoco"])
    # Centre of the ellipse (m, base frame); null = the tip at data.home.
    # The Panda preset sets [0.45, 0, 0.45]: the loop then spans 0.64 m.
    center: Optional[list[float]] = None
    # Semi-axes (m): along the plane's first axis (base x projected) and the second.
    semi_axes: list[float] = field(default_factory=lambda: [0.15, 0.32])
    # Normal of the ellipse's plane (base frame); [0, 0, 1] = horizontal (URDF z up).
    normal: list[float] = field(default_factory=lambda: [0.0, 0.0, 1.0])
    # The flange turns about this base-frame axis, to tilt_deg halfway and back.
    tilt_axis: list[float] = field(default_factory=lambda: [0.0, 1.0, 0.0])
    # The flange's turn halfway round (degrees; the pose task's orientation path).
    tilt_deg: float = 90.0
    # Seconds once round (at rest at both ends; the peak speed is twice the mean).
    period: float = 6.0
    # Central-difference step of the feed-forward (s): targets x_d(t -+ lookahead);
    # one tick (the network's share of an answer vanishes with the step squared:
    # 0.043 mm max deviation at 1 ms, 0.047 at 2 ms, 0.088 at 10 ms on the Panda preset).
    lookahead: float = 0.001
    # Reflected rotor inertia per joint (kg m^2, MuJoCo): the circle's 0.1, the
    # order of the Panda's drives.
    armature: float = 0.1
    # lam of DLS (units of J), the circle's 0.01.
    dls_damping: float = 0.01
    # The controllers run on each plant, in this order: neural (the seeded network
    # queried every tick from the measured posture), exact (the exact seeded IK:
    # Newton from the measured posture) and dls (task-space DLS with the path's
    # feed-forward).
    controllers: list[str] = field(default_factory=lambda: ["neural", "exact", "dls"])

    def check(self, urdf: Optional[bool]) -> None:
        """eval.track.*: URDF arms only (``urdf`` None: the arm is not known, that rule is not checked)."""
        if urdf is False:
            need(self == TrackConfig(), "eval.track",
                 "is for URDF arms (the planar arm has E2/E3: eval.line, eval.control); leave it out or null")
            return
        need(self.plant == PlantGains.plant, "eval.track.plant", "the tracking runs on every plant of eval.track.plants: list them there")
        need(len(self.plants) >= 1, "eval.track.plants", "needs at least one plant")
        for i, p in enumerate(self.plants):
            choice(p, f"eval.track.plants[{i}]", PLANTS)
        if self.center is not None:
            need(len(self.center) == 3, "eval.track.center", f"must be [x, y, z] or null (the tip at data.home), got {self.center}")
        need(len(self.semi_axes) == 2 and all(v > 0 for v in self.semi_axes), "eval.track.semi_axes",
             f"must be two positive lengths [a, b] (m), got {self.semi_axes}")
        for key in ("normal", "tilt_axis"):
            v = getattr(self, key)
            need(len(v) == 3, f"eval.track.{key}", f"must be [x, y, z], got {v}")
            need(math.sqrt(sum(c * c for c in v)) > 1e-9, f"eval.track.{key}", f"must be a non-zero vector, got {v}")
        need(math.isfinite(self.tilt_deg), "eval.track.tilt_deg", f"must be a finite angle, got {self.tilt_deg}")
        for key in ("period", "lookahead"):
            need(getattr(self, key) > 0, f"eval.track.{key}", f"must be positive, got {getattr(self, key)}")
        need(len(self.controllers) >= 1, "eval.track.controllers", "needs at least one controller")
        for p in self.plants:  # the shared keys, for each plant
            dataclasses.replace(self, plant=p).check_plant_gains("eval.track", TRACK_CONTROLLERS)
        need((self.period + self.hold) / self.dt <= 1e6, "eval.track.dt", "too many steps ((period + hold) / dt > 1e6)")


@dataclass
class EvalConfig:
    # E2 (Fig. 5, planar arms): the network along a line (LineConfig); null skips E2.
    line: Optional[LineConfig] = field(default_factory=LineConfig)
    # E3 (Figs. 6-8, planar arms): the controllers on straight-line cases on the
    # ideal or MuJoCo plant (ControlConfig; see configs/singular.yaml); null: off.
    control: Optional[ControlConfig] = None
    # URDF arms: the tip around a Cartesian circle under the learned IK + joint PD,
    # the exact IK + PD and DLS (CircleConfig; mnn_torch/paper/control/circle.py); on
    # by default, null: off; planar arms must leave it out. A seeded network skips it
    # (its controller queries a box network with (x, z) alone).
    circle: Optional[CircleConfig] = field(default_factory=CircleConfig)
    # URDF arms: the flange along a long closed pose path across the workspace
    # (TrackConfig; mnn_torch/paper/control/track.py, docs/control.md); on by default,
    # null: off; planar arms must leave it out. Runs for seeded networks; a box
    # network skips it (its box does not hold the path).
    track: Optional[TrackConfig] = field(default_factory=TrackConfig)

    def check(self, urdf: Optional[bool]) -> None:
        """eval.*: each experiment's section that is on."""
        if self.line is not None:
            self.line.check()
        if self.control is not None:
            self.control.check()
        if self.circle is not None:
            self.circle.check(urdf)
        if self.track is not None:
            self.track.check(urdf)


def eval_config(cfg: Union[Config, dict, None]) -> EvalConfig:
    """The ``eval`` section of ``cfg`` built and validated; ``cfg`` is a
    :class:`~mnn_torch.config.Config` or the eval mapping itself (then the
    rule that a planar arm leaves eval.circle at its defaults is not checked).
    ConfigError naming the key (``eval.control.kp``) on an unknown key, a
    wrong type or a value out of range."""
    if isinstance(cfg, Config):
        data, urdf = cfg.eval, cfg.arm.urdf is not None
    else:
        data, urdf = cfg, None
    ev = build_section(EvalConfig, data, "eval")
    ev.check(urdf)
    return ev


def config_from_dict(data: Any) -> Config:
    """:func:`mnn_torch.config.config_from_dict`, with the eval section checked too."""
    cfg = core.config_from_dict(data)
    eval_config(cfg)
    return cfg


def load_config(path: str | Path, overrides: list[str] | None = None) -> Config:
    """:func:`mnn_torch.config.load_config`, with the eval section checked too."""
    cfg = core.load_config(path, overrides)
    eval_config(cfg)
    return cfg
