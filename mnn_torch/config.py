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
from typing import Any, Optional, Union, cast

import yaml

from .io import first_line, input_file
from .kinematics.urdf import PACKAGE_PREFIX, resolve_urdf

__all__ = [
    "ConfigError",
    "ArmConfig",
    "RegionConfig",
    "DataConfig",
    "ModelConfig",
    "StartsConfig",
    "TrainConfig",
    "Config",
    "load_config",
    "load_config_dict",
    "config_from_dict",
    "config_to_dict",
    "apply_overrides",
    "build_section",
    "need",
    "choice",
    "content_hash",
    "resolve_urdf",
    "DIRECTIONS",
]

#: The search directions of the Goldstein optimizer (train.direction, :mod:`mnn_torch.train.optim`),
#: stated here so that validating a config does not import the trainer.
DIRECTIONS = ("sd", "cg", "lbfgs")


class ConfigError(ValueError):
    """A bad configuration value; the message names the key."""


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

    def check(self) -> None:
        """arm.collision.*: a margin >= 0, pairs of two names, a scene file that reads."""
        need(self.margin >= 0, "arm.collision.margin", f"must be >= 0 (m), got {self.margin}")
        for i, pair in enumerate(self.ignore_pairs):
            need(len(pair) == 2, f"arm.collision.ignore_pairs[{i}]", f"expected two link names, got {pair}")
        if self.scene is not None:
            from .collision.scene import SceneError, load_scene

            try:
                load_scene(resolve_urdf(self.scene))
            except SceneError as e:
                raise ConfigError(f"arm.collision.scene: {e}") from None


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


    def _check_criterion(self) -> None:
        from .kinematics.criteria import CRITERIA  # the criteria the chain implements

        if self.criterion is None:
            need(self.criterion_weights is None, "arm.criterion_weights", "goes with arm.criterion")
            return
        names = [self.criterion] if isinstance(self.criterion, str) else list(self.criterion)
        need(len(names) > 0, "arm.criterion", "needs at least one criterion")
        for i, c in enumerate(names):
            need(c in CRITERIA, "arm.criterion", f"must be one of {', '.join(CRITERIA)} (or a list of them), got {c!r}")
        need(len(set(names)) == len(names), "arm.criterion", f"lists a criterion twice: {names}")
        if self.criterion_weights is not None:
            need(len(self.criterion_weights) == len(names), "arm.criterion_weights",
                 f"needs one weight per criterion ({len(names)}), got {len(self.criterion_weights)}")
            for i, v in enumerate(self.criterion_weights):
                need(v > 0 and math.isfinite(v), f"arm.criterion_weights[{i}]", f"must be positive, got {v}")

    def check(self) -> int:
        """arm.*: a planar arm's links or a URDF arm's keys (the chain is built
        once); the weights. Returns the joint count n."""
        if self.urdf is None:
            need(self.lengths is not None, "arm.lengths", "a value is required (got null): give arm.lengths (planar) or arm.urdf (spatial)")
            assert self.lengths is not None  # need() above raised otherwise
            for key in ("tip_link", "base_link", "task", "primary_joints", "criterion", "criterion_weights"):
                need(getattr(self, key) is None, f"arm.{key}", "is for URDF arms (arm.urdf); a planar arm has only lengths and weights")
            need(self.collision == CollisionConfig(), "arm.collision", "is for URDF arms (arm.urdf), whose links have collision geometry")
            need(len(self.lengths) >= 3, "arm.lengths", f"a redundant planar arm needs at least 3 links, got {len(self.lengths)}")
            for i, v in enumerate(self.lengths):
                need(v > 0, f"arm.lengths[{i}]", f"must be positive, got {v}")
            n = len(self.lengths)
            if self.masses is not None:
                need(len(self.masses) == n, "arm.masses", f"needs one mass per link ({n}), got {len(self.masses)}")
                for i, v in enumerate(self.masses):
                    need(v > 0, f"arm.masses[{i}]", f"must be positive (kg), got {v}")
        else:
            need(self.masses is None, "arm.masses", "is for planar arms; a URDF arm's masses come from its <inertial> elements")
            self._check_criterion()
            n = _check_urdf_arm(self)
            self.collision.check()
            if self.collision.active():
                _check_collision(self)
        if self.weights is not None:
            what = "link" if self.urdf is None else "movable joint"
            need(len(self.weights) == n, "arm.weights", f"needs one weight per {what} ({n}), got {len(self.weights)}")
            for i, v in enumerate(self.weights):
                need(v > 0, f"arm.weights[{i}]", f"must be positive, got {v}")
        return n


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


    def check(self, arm: ArmConfig) -> None:
        """data.region.*: a sector of a planar arm's annulus, a URDF arm's box or its seeded reach."""
        choice(self.kind, "data.region.kind", ("sector", "box", "seeded"))
        if arm.urdf is None:
            self._check_sector(arm)
        elif self.kind == "seeded":
            self._check_seeded(arm)
        else:
            self._check_box(arm)
        if self.kind != "seeded":
            for key in ("reach_m", "reach_deg"):
                need(getattr(self, key) is None, f"data.region.{key}", "is for seeded regions (data.region.kind: seeded)")

    def _check_seeded(self, arm: ArmConfig) -> None:
        for key in ("center", "half_size", "max_angle_deg"):
            need(getattr(self, key) is None, f"data.region.{key}", "is for box regions (data.region.kind: box)")
        need(self.reach_m is not None, "data.region.reach_m", "a seeded region needs the reach from the seed (metres)")
        assert self.reach_m is not None  # need() above raised otherwise
        need(self.reach_m > 0, "data.region.reach_m", f"must be positive, got {self.reach_m}")
        if (arm.task or "position") == "pose":
            need(self.reach_deg is not None, "data.region.reach_deg", "a pose task needs the orientation reach (degrees)")
            assert self.reach_deg is not None  # need() above raised otherwise
            need(0 < self.reach_deg <= 90, "data.region.reach_deg", f"must be in (0, 90], got {self.reach_deg}")
        else:
            need(self.reach_deg is None, "data.region.reach_deg", "is for pose tasks (arm.task: pose)")

    def _check_sector(self, arm: ArmConfig) -> None:
        need(self.kind == "sector", "data.region.kind", "a planar arm's region is a sector of its workspace annulus")
        for key in ("center", "half_size", "max_angle_deg"):
            need(getattr(self, key) is None, f"data.region.{key}", "is for box regions of URDF arms")
        r_lo, total = _arm(arm).reach()
        need(self.margin >= 0, "data.region.margin", f"must be >= 0, got {self.margin}")
        rmin, rmax = self.radii(arm)
        if self.r_min is not None:
            need(self.r_min >= r_lo, "data.region.r_min", f"must be >= the arm's inner reach {r_lo:g}, got {self.r_min}")
        if self.r_max is not None:
            need(self.r_max <= total, "data.region.r_max", f"must be <= the arm's reach {total:g}, got {self.r_max}")
        need(rmax > rmin, "data.region", f"empty region: r_min={rmin:g} >= r_max={rmax:g}")
        need(self.angle_max_deg > self.angle_min_deg, "data.region",
             f"empty region: angle_min_deg={self.angle_min_deg:g} >= angle_max_deg={self.angle_max_deg:g}")
        need(self.angle_max_deg - self.angle_min_deg <= 360, "data.region.angle_max_deg", "angle span must be <= 360 degrees")

    def _check_box(self, arm: ArmConfig) -> None:
        need(self.kind == "box", "data.region.kind", "a URDF arm's region must be a box or seeded (data.region.kind: box)")
        need(self.half_size is not None, "data.region.half_size", "a box needs half_size [hx, hy, hz] (metres)")
        assert self.half_size is not None  # need() above raised otherwise
        need(len(self.half_size) == 3, "data.region.half_size", f"must be [hx, hy, hz], got {self.half_size}")
        for i, v in enumerate(self.half_size):
            need(v >= 0, f"data.region.half_size[{i}]", f"must be >= 0, got {v}")
        need(max(self.half_size) > 0, "data.region.half_size", "empty box: every half size is 0")
        if self.center is not None:
            need(len(self.center) == 3, "data.region.center", f"must be [x, y, z] or null, got {self.center}")
        if (arm.task or "position") == "pose":
            need(self.max_angle_deg is not None, "data.region.max_angle_deg", "a pose task needs the orientation range (degrees)")
            assert self.max_angle_deg is not None  # need() above raised otherwise
            need(0 <= self.max_angle_deg <= 180, "data.region.max_angle_deg", f"must be in [0, 180], got {self.max_angle_deg}")
        else:
            need(self.max_angle_deg is None, "data.region.max_angle_deg", "is for pose tasks (arm.task: pose)")

    def radii(self, arm: ArmConfig) -> tuple[float, float]:
        """A sector's (r_min, r_max) after applying the defaults (planar arms)."""
        r_lo, total = _arm(arm).reach()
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
    # the whole path and no network reaches Table 1 (README ablation: SSET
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


    def check(self, arm: ArmConfig, n: int) -> None:
        """data.*: the region, counts, path kind and the solver's settings."""
        from .solve.newton import Q0_MODES  # the q0 modes the solver implements

        self.region.check(arm)
        self._check_angle_step(arm)
        if arm.urdf is not None:
            need(self.paths == "random", "data.paths", f"box regions use smooth random paths: set data.paths: random, got {self.paths!r}")
        need(self.train_points > 0, "data.train_points", f"must be a positive count, got {self.train_points}")
        need(self.test_points > 0, "data.test_points", f"must be a positive count, got {self.test_points}")
        need(self.sequence_length > 0, "data.sequence_length", f"must be a positive count, got {self.sequence_length}")
        most = max(self.train_points, self.test_points)
        need(self.sequence_length <= most, "data.sequence_length", f"must be <= the number of points ({most}), got {self.sequence_length}")
        need(self.train_points + self.test_points <= 10_000_000, "data.train_points", "train_points + test_points must be <= 10 million")
        choice(self.paths, "data.paths", ("raster", "random", "mixed"))
        choice(self.test_region, "data.test_region", ("inside", "outside"))
        if self.test_region == "outside":
            need(self.region.angle_max_deg - self.region.angle_min_deg <= 340, "data.test_region",
                 "outside needs an angle span <= 340 degrees (the band adds 10 degrees on each side)")
        need(self.step > 0, "data.step", f"must be positive, got {self.step}")
        need(self.turn_deg >= 0, "data.turn_deg", f"must be >= 0, got {self.turn_deg}")
        z = self.z_range
        need(len(z) == 2 and z[0] <= z[1], "data.z_range", f"must be [low, high] with low <= high, got {z}")
        need(z[0] <= 0 <= z[1], "data.z_range", f"must include z = 0, got {z}")
        need(0 <= self.z_zero_fraction <= 1, "data.z_zero_fraction", f"must be in [0, 1], got {self.z_zero_fraction}")
        choice(self.q0_mode, "data.q0_mode", Q0_MODES)
        if self.home is not None:
            need(len(self.home) == n, "data.home", f"needs one angle per joint ({n}), got {len(self.home)}")
        need(self.tol > 0, "data.tol", f"must be positive, got {self.tol}")
        need(self.max_iter > 0, "data.max_iter", f"must be a positive count, got {self.max_iter}")
        need(self.max_joint_step > 0, "data.max_joint_step", f"must be positive, got {self.max_joint_step}")

    def _check_angle_step(self, arm: ArmConfig) -> None:
        if arm.urdf is None:
            need(self.angle_step_deg is None, "data.angle_step_deg", "is for pose tasks of URDF arms")
        elif (arm.task or "position") != "pose":
            need(self.angle_step_deg is None, "data.angle_step_deg", "is for pose tasks (arm.task: pose)")
        elif self.angle_step_deg is not None:
            need(self.angle_step_deg >= 0, "data.angle_step_deg", f"must be >= 0, got {self.angle_step_deg}")


@dataclass
class StartsConfig:
    # Learned starts (mnn_torch/starts.py): after a seeded network has trained, a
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

    def check(self) -> None:
        """model.starts.*: a time >= 0, positive counts."""
        need(self.time_s >= 0, "model.starts.time_s", f"must be >= 0 (0: no starts network), got {self.time_s}")
        need(self.heads >= 1, "model.starts.heads", f"must be a positive count, got {self.heads}")
        need(self.points >= 2, "model.starts.points", f"must be at least 2, got {self.points}")
        need(len(self.hidden) >= 1, "model.starts.hidden", "needs at least one hidden layer")
        for i, h in enumerate(self.hidden):
            need(h > 0, f"model.starts.hidden[{i}]", f"must be a positive count, got {h}")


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
    # equations, whose output layer is memoryless (see README, docs/readings.md).
    output_memory: bool = False
    # The network takes the seed as an input: the seeded coding of
    # mnn_torch/nn/seeded.py with the seed = each point's q0 (data.q0_mode
    # previous: the previous configuration, the paper's "minimum displacement
    # between two successive points"), so the target map is a plain function of
    # (seed, x, z); configs/paper-seeded.yaml. mlp only, train.gradient autograd.
    # A seeded region (data.region.kind: seeded) implies it.
    seed_input: bool = False
    # Answers per target (mlp only): 1, or k heads trained winner-takes-all with a gate
    # that picks one (mnn_torch.nn.model.heads_loss), for maps with jumps such as the
    # best point of a criterion other than the displacement (docs/criteria.md; the
    # criterion presets: 8). train.gradient autograd; not with a seeded region or
    # model.seed_input.
    heads: int = 1
    # A seeded network's learned starts (StartsConfig above).
    starts: StartsConfig = field(default_factory=StartsConfig)

    def check(self) -> None:
        """model.*: kind, layer sizes, memory delay, initial range, activation."""
        from .nn.model import ACTIVATIONS, MODEL_KINDS  # the choices the model implements

        choice(self.kind, "model.kind", MODEL_KINDS)
        need(len(self.hidden) >= 1, "model.hidden", "needs at least one hidden layer (NBCC >= 1)")
        for i, h in enumerate(self.hidden):
            need(h > 0, f"model.hidden[{i}]", f"must be a positive count, got {h}")
        need(self.memory_delay in (0, 1), "model.memory_delay", f"must be 0 or 1, got {self.memory_delay}")
        if self.init_range is None:
            need(self.kind == "mlp", "model.init_range", "null (fan-in scaled) is for model.kind mlp; the mnn takes a positive range")
        else:
            need(self.init_range > 0, "model.init_range", f"must be positive or null, got {self.init_range}")
        choice(self.activation, "model.activation", ACTIVATIONS)
        need(self.activation == "sigmoid" or self.kind == "mlp", "model.activation",
             f"{self.activation!r} is for model.kind mlp; the mnn's neurons are the paper's sigmoid")
        need(not self.seed_input or self.kind == "mlp", "model.seed_input",
             "a network that takes the seed is a static map of (seed, x, z): use model.kind mlp")
        need(isinstance(self.heads, int) and not isinstance(self.heads, bool) and self.heads >= 1, "model.heads",
             f"must be a positive count, got {self.heads!r}")
        need(self.heads == 1 or self.kind == "mlp", "model.heads", "several heads are for model.kind mlp")
        self.starts.check()


@dataclass
class TrainConfig:
    # "goldstein" (the paper's Goldstein step, paper section 3.1), "lbfgs"
    # (torch.optim.LBFGS) or "adam" (the URDF presets).
    optimizer: str = "goldstein"
    # Goldstein search direction: "sd" (paper), "cg" or "lbfgs". Default
    # lbfgs, as the presets: the paper's steepest descent stalls near SSE 0.4
    # (README optimizer table); the same Goldstein step along L-BFGS
    # directions reaches Table 1.
    direction: str = "lbfgs"
    # Stop after this many trainer iterations.
    max_iter: int = 2000
    # Stop once the training SSE is at or below this (null = never).
    target_sse: Optional[float] = None
    # Stop after this many iterations without a relative SSE gain of 1e-9.
    patience: int = 300
    # Wall-clock budget in seconds (null = none).
    time_limit_s: Optional[float] = None
    # Goldstein rule (paper section 3.1): the first trial step eta, inside the
    # bracket (eta_min, eta_max].
    eta_init: float = 1.0
    # Goldstein bracket's lower end (the paper's [0, 10]).
    eta_min: float = 0.0
    # Goldstein bracket's upper end (the paper's [0, 10]).
    eta_max: float = 10.0
    # Goldstein condition (9): the sufficient decrease, 0 < xi1 < xi2 < 1.
    xi1: float = 1e-4
    # Goldstein condition (10): the step is not too short, xi1 < xi2 < 1.
    xi2: float = 0.9
    # Loss evaluations per Goldstein line search at most.
    max_evals: int = 20
    # L-BFGS memory: the past steps its directions are built from (the Goldstein
    # lbfgs direction and the lbfgs optimizer).
    history_size: int = 10
    # Adam learning rate (the start of the schedule).
    lr: float = 0.01
    # Adam's learning-rate schedule: "constant" (lr throughout) or "cosine"
    # (lr -> lr_end along a half cosine over the run: the progress is the larger
    # of iteration / max_iter and wall time / time_limit_s, so a run stopped by
    # its time budget ends at lr_end). The URDF presets use cosine.
    lr_schedule: str = "constant"
    # The cosine schedule's final learning rate (at most lr).
    lr_end: float = 1.0e-5
    # Adam minibatch size in points (null = the full batch). An iteration is
    # then train.epochs_per_iteration epochs, each one pass over the training
    # set in a random order (seeded by train.seed and the epoch, so a resumed
    # run draws the same batches).
    # The mnn takes whole sequences (batch_points // data.sequence_length of
    # them, at least one); the mlp takes single points. With ranks (mnn train
    # --nproc, torchrun; docs/distributed.md), per rank.
    batch_points: Optional[int] = None
    # Minibatch epochs per trainer iteration (with batch_points). The SSE on the
    # whole training set, the metrics row, the best/patience bookkeeping and
    # checkpoint_every count iterations; the full-set SSE costs as much as a
    # quarter of an epoch of the Panda presets, so they take several epochs per
    # iteration. The epochs are seeded in order (epoch e of iteration i draws
    # the batches of epoch i * k + e), so k epochs per iteration with a constant
    # rate train exactly as k iterations of one epoch (the Panda pose preset: 5).
    epochs_per_iteration: int = 1
    # Training loss: "joint" (the paper's SSE, 1/2 sum (q - q*)^2 over the joint
    # angles) or "task" (the same sum over W(q*) (q - q*): the tip's position
    # error over task_length, its orientation error in radians and the error
    # along the self-motion, mnn_torch.train.trainer.task_space_weights). With "task" the SSE in
    # the metrics and the summary is that loss; `mnn eval`'s sse stays the joint one.
    # The Panda pose presets use "task".
    loss: str = "joint"
    # Metres of position error that weigh as one radian of orientation error
    # (the task loss): 0.3 m makes the Panda goals 0.2 mm and 0.04 deg alike.
    task_length: float = 0.3
    # Weight of the squared self-motion error (rad^2) in the task loss: below 1
    # the network spends less of its accuracy on the posture along the
    # self-motion (the z it is asked for) and more on the tip.
    task_null_weight: float = 1.0
    # null: the squares. Else the size of a point's error (the norm of what the loss
    # squares: W(q*) (q - q*) for "task", q - q* in radians for "joint") above which
    # its loss grows linearly, not quadratically (pseudo-Huber,
    # mnn_torch.nn.model.robust_terms), so the few points far off (beside a jump of
    # the map) do not steer the fit of the rest (docs/criteria.md: 0.002, i.e. 0.6 mm
    # at task_length 0.3). The run's SSE stays the squares; train.gradient autograd.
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


    def check(self) -> None:
        """train.*: optimizer and its settings, schedule, minibatches, loss, device."""
        from .nn.model import DTYPES, LOSSES  # the choices the model implements

        choice(self.optimizer, "train.optimizer", ("goldstein", "lbfgs", "adam"))
        choice(self.direction, "train.direction", DIRECTIONS)
        choice(self.gradient, "train.gradient", ("autograd", "adjoint"))
        choice(self.dtype, "train.dtype", tuple(DTYPES))
        for key in ("max_iter", "patience", "max_evals", "history_size", "epochs_per_iteration", "checkpoint_every"):
            need(getattr(self, key) > 0, f"train.{key}", f"must be a positive count, got {getattr(self, key)}")
        if self.target_sse is not None:
            need(self.target_sse >= 0, "train.target_sse", f"must be >= 0, got {self.target_sse}")
        if self.time_limit_s is not None:
            need(self.time_limit_s > 0, "train.time_limit_s", f"must be positive, got {self.time_limit_s}")
        need(0 < self.xi1 < self.xi2 < 1, "train.xi1", f"must satisfy 0 < xi1 < xi2 < 1, got xi1={self.xi1}, xi2={self.xi2}")
        need(0 <= self.eta_min < self.eta_max, "train.eta_max",
             f"must satisfy 0 <= eta_min < eta_max, got eta_min={self.eta_min}, eta_max={self.eta_max}")
        need(self.eta_min < self.eta_init <= self.eta_max, "train.eta_init", f"must be in (eta_min, eta_max], got {self.eta_init}")
        for key in ("lr", "lr_end"):
            need(getattr(self, key) > 0, f"train.{key}", f"must be positive, got {getattr(self, key)}")
        choice(self.lr_schedule, "train.lr_schedule", ("constant", "cosine"))
        if self.lr_schedule == "cosine":
            need(self.lr_end <= self.lr, "train.lr_end", f"must be <= train.lr ({self.lr}) for the cosine schedule, got {self.lr_end}")
        if self.batch_points is not None:
            need(self.batch_points > 0, "train.batch_points", f"must be a positive count or null (full batch), got {self.batch_points}")
            need(self.optimizer == "adam", "train.batch_points",
                 f"minibatches are for train.optimizer adam; {self.optimizer} takes the full batch (null)")
        if self.epochs_per_iteration > 1:
            need(self.batch_points is not None, "train.epochs_per_iteration",
                 "more than one epoch per iteration needs minibatches (train.batch_points)")
        choice(self.loss, "train.loss", LOSSES)
        need(self.task_length > 0, "train.task_length", f"must be positive (metres), got {self.task_length}")
        need(self.task_null_weight > 0, "train.task_null_weight", f"must be positive, got {self.task_null_weight}")
        if self.loss_robust is not None:
            need(self.loss_robust > 0, "train.loss_robust",
                 f"must be a positive error size or null (the squares), got {self.loss_robust}")
        need(self.device == "cpu" or self.device.startswith("cuda"), "train.device", f"must be cpu or cuda[:N], got {self.device!r}")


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


# ---------------------------------------------------------------- conversion
def _unwrap_optional(tp):
    origin = typing.get_origin(tp)
    if origin is Union or (hasattr(types, "UnionType") and origin is getattr(types, "UnionType")):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(args) > 1:  # e.g. Optional[Union[str, list[str]]]: the union of the rest
            return Union[tuple(args)], type(None) in typing.get_args(tp)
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


def build_section(cls, data: Any, prefix: str):
    """The dataclass ``cls`` from a mapping, each value converted to its
    field's type (``list[float]``, a nested dataclass, ``Optional[...]``);
    ConfigError naming ``prefix.key`` on an unknown key or a wrong type."""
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
        kwargs[f.name] = _value(hints[f.name], data[f.name], key)
    return cls(**kwargs)


def _value(tp, value: Any, key: str):
    tp, optional = _unwrap_optional(tp)
    if value is None:
        if optional:
            return None
        raise ConfigError(f"{key}: a value is required (got null)")
    if typing.get_origin(tp) is Union:  # the first member the value converts to
        for member in typing.get_args(tp):
            try:
                return _value(member, value, key)
            except ConfigError:
                pass
        raise ConfigError(f"{key}: expected a name or a list of names, got {value!r}")
    if dataclasses.is_dataclass(tp):
        return build_section(tp, value, key)
    if tp is dict:  # a section kept as given (Config.eval)
        if not isinstance(value, dict):
            raise ConfigError(f"{key}: expected a mapping of keys, got {value!r}")
        return copy.deepcopy(value)
    if typing.get_origin(tp) is list:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{key}: expected a list, got {value!r}")
        (elem,) = typing.get_args(tp)
        if dataclasses.is_dataclass(elem):
            return [build_section(elem, v, f"{key}[{i}]") for i, v in enumerate(value)]
        if typing.get_origin(elem) is list:
            return [_value(elem, v, f"{key}[{i}]") for i, v in enumerate(value)]
        return [_convert_scalar(v, elem, f"{key}[{i}]") for i, v in enumerate(value)]
    return _convert_scalar(value, tp, key)


def config_from_dict(data: Any) -> Config:
    """Build and validate a :class:`Config` from a plain mapping (the ``eval``
    section is kept as given: :func:`mnn_torch.paper.config.config_from_dict`
    validates it too)."""
    cfg = build_section(Config, data, "")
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
    """arm.urdf and arm.collision.scene made absolute against base_dir (package:// kept)."""
    arm = data.get("arm")
    if not isinstance(arm, dict):
        return
    for sec, key in ((arm, "urdf"), (arm.get("collision"), "scene")):
        if isinstance(sec, dict) and isinstance(sec.get(key), str) and sec[key] and not sec[key].startswith(PACKAGE_PREFIX):
            sec[key] = resolve_urdf(sec[key], base_dir)


def load_config_dict(path: str | Path, overrides: list[str] | None = None) -> dict:
    """The YAML file as a plain mapping with the overrides applied (not yet
    validated: :func:`config_from_dict` does that). ConfigError on a missing,
    unreadable or non-mapping file.

    A relative ``arm.urdf`` or ``arm.collision.scene`` in the file is made absolute
    against the file's folder; one given as an override, against the working directory.
    ``package://mnn_torch/...`` is kept as written (portable; resolved when
    the arm is built)."""
    p = input_file(path, "config", ConfigError, "a YAML config file")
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
    data = apply_overrides(data, overrides or [])
    _resolve_urdf_in(data, None)  # an override's relative path, against the working directory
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
def need(cond: bool, key: str, msg: str) -> None:
    """Raise ConfigError ``key: msg`` unless ``cond``."""
    if not cond:
        raise ConfigError(f"{key}: {msg}")


def choice(value: str, key: str, options: tuple) -> None:
    """Raise ConfigError naming ``key`` unless ``value`` is one of ``options``."""
    need(value in options, key, f"must be one of {', '.join(options)}, got {value!r}")


def validate(cfg: Config) -> None:
    """Check ranges and cross-field rules; raise ConfigError naming the key.

    Each section checks its own keys (``ArmConfig.check`` ... ``TrainConfig.check``,
    in this order); the rules between sections are here. The ``eval`` section
    is the paper lab's (:func:`mnn_torch.paper.config.eval_config`)."""
    n = cfg.arm.check()
    cfg.data.check(cfg.arm, n)
    if cfg.arm.urdf is not None and cfg.data.home is not None and len(cfg.data.home) == n:
        lo, hi = _urdf_limits(cfg)
        for i, v in enumerate(cfg.data.home):
            need(lo[i] <= v <= hi[i], f"data.home[{i}]", f"{v} is outside the joint limits [{lo[i]:g}, {hi[i]:g}]")
    cfg.model.check()
    cfg.train.check()
    need(cfg.model.starts.time_s == 0 or cfg.data.region.kind == "seeded", "model.starts.time_s",
         "learned starts are for a seeded network (data.region.kind: seeded), whose routes take them")
    if cfg.data.region.kind == "seeded":
        need(cfg.model.kind == "mlp", "model.kind", "a seeded network is a static map of (seed, x, z): use mlp")
        need(cfg.data.sequence_length == 1, "data.sequence_length", "a seeded set draws each target with its own seed: set 1")
    if cfg.model.heads > 1:
        need(cfg.train.gradient == "autograd", "train.gradient", "several heads train by autograd (winner-takes-all loss)")
    from .nn.coding import coding_for

    if coding_for(cfg).takes_seed:
        need(cfg.model.heads == 1, "model.heads", "a seeded network (one that takes the seed) has one head")
        need(cfg.train.gradient == "autograd", "train.gradient",
             "a seeded network is anchored (its output is 0 at the seed's own pose): use autograd")
    if cfg.train.gradient == "adjoint":
        need(cfg.train.loss == "joint", "train.loss", "the adjoint gradient is the joint SSE's; the task loss takes train.gradient autograd")
        need(cfg.train.loss_robust is None, "train.loss_robust",
             "the adjoint gradient is the SSE's (the squares); train.loss_robust takes train.gradient autograd")
        need(cfg.model.activation in ("sigmoid", "tanh"), "train.gradient",
             f"adjoint supports the sigmoid and tanh activations, not {cfg.model.activation!r} (use autograd)")
    need(isinstance(cfg.eval, dict), "eval", f"expected a mapping of keys, got {cfg.eval!r}")


def _arm(a: ArmConfig):
    from .kinematics.planar import PlanarArm

    return PlanarArm(cast("list[float]", a.lengths), a.weights)  # a planar arm's config (arm.urdf null)


def _check_urdf_arm(a: ArmConfig) -> int:
    """Checks of a URDF arm's keys; builds the chain once (errors name arm.urdf). Returns n."""
    need(a.urdf != "", "arm.urdf", "must be a file path, got ''")
    need(a.tip_link is not None and a.tip_link != "", "arm.tip_link", "a URDF arm needs the end-effector link name")
    if a.task is not None:
        choice(a.task, "arm.task", ("position", "pose"))
    assert a.urdf is not None  # called for URDF arms only (ArmConfig.check)
    path = Path(resolve_urdf(a.urdf))
    need(path.is_file(), "arm.urdf", f"file not found: {path}")
    from .kinematics.arms import make_arm

    # weights and primary_joints are checked on their own keys: build the bare chain first.
    bare = dataclasses.replace(a, weights=None, primary_joints=None, criterion=None, criterion_weights=None)
    try:
        arm = make_arm(bare)
    except (ValueError, OSError, KeyError) as e:
        raise ConfigError(f"arm.urdf: {first_line(e)}") from None
    if a.primary_joints is not None:
        try:
            make_arm(dataclasses.replace(a, weights=None, criterion=None, criterion_weights=None))
        except ValueError as e:
            raise ConfigError(f"arm.primary_joints: {first_line(e)}") from None
    return arm.n


def _check_collision(a: ArmConfig) -> None:
    """The arm's collision bodies build with the ignore list (errors name arm.collision)."""
    from .collision.model import CollisionError, CollisionModel
    from .kinematics.arms import make_arm

    try:
        CollisionModel(make_arm(a), self_collision=a.collision.self_collision, ignore_pairs=a.collision.ignore_pairs)
    except CollisionError as e:
        raise ConfigError(f"arm.collision: {first_line(e)}") from None


def _urdf_limits(cfg: Config) -> tuple[list, list]:
    from .kinematics.arms import make_arm

    lo, hi = make_arm(dataclasses.replace(cfg.arm, weights=None, primary_joints=None, criterion=None,
                                          criterion_weights=None)).joint_limits()
    return lo.tolist(), hi.tolist()


def region_radii(cfg: Config) -> tuple[float, float]:
    """The region's (r_min, r_max) after applying the defaults."""
    return cfg.data.region.radii(cfg.arm)


def content_hash(obj: Any) -> str:
    """Stable short hash of a JSON-able object (dataset cache key)."""
    blob = json.dumps(obj, sort_keys=True, default=str).encode()
    return hashlib.sha256(blob).hexdigest()[:16]
