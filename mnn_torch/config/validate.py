"""Validation: the ranges of each section's keys and the rules between sections.

Every error is a :class:`ConfigError` whose message names the key
(``data.train_points``) and what would fix it, so the CLI can print it as one
line. :func:`validate` runs once, on the config built from a mapping
(:func:`mnn_torch.config.config_from_dict`).
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import cast

from ..io import first_line
from ..kinematics.urdf import resolve_urdf
from .sections import (
    DIRECTIONS,
    ArmConfig,
    CollisionConfig,
    Config,
    DataConfig,
    ModelConfig,
    RegionConfig,
    StartsConfig,
    TrainConfig,
)

__all__ = ["ConfigError", "need", "choice", "validate", "region_radii", "check_arm", "check_collision",
           "check_region", "check_data", "check_starts", "check_model", "check_train"]


class ConfigError(ValueError):
    """A bad configuration value; the message names the key."""


def need(cond: bool, key: str, msg: str) -> None:
    """Raise ConfigError ``key: msg`` unless ``cond``."""
    if not cond:
        raise ConfigError(f"{key}: {msg}")


def choice(value: str, key: str, options: tuple) -> None:
    """Raise ConfigError naming ``key`` unless ``value`` is one of ``options``."""
    need(value in options, key, f"must be one of {', '.join(options)}, got {value!r}")


def check_collision(c: CollisionConfig) -> None:
    """arm.collision.*: a margin >= 0, pairs of two names, a scene file that reads."""
    need(c.margin >= 0, "arm.collision.margin", f"must be >= 0 (m), got {c.margin}")
    for i, pair in enumerate(c.ignore_pairs):
        need(len(pair) == 2, f"arm.collision.ignore_pairs[{i}]", f"expected two link names, got {pair}")
    if c.scene is not None:
        from ..collision.scene import SceneError, load_scene

        try:
            load_scene(resolve_urdf(c.scene))
        except SceneError as e:
            raise ConfigError(f"arm.collision.scene: {e}") from None


def _check_criterion(a: ArmConfig) -> None:
    from ..kinematics.criteria import CRITERIA  # the criteria the chain implements

    if a.criterion is None:
        need(a.criterion_weights is None, "arm.criterion_weights", "goes with arm.criterion")
        return
    names = [a.criterion] if isinstance(a.criterion, str) else list(a.criterion)
    need(len(names) > 0, "arm.criterion", "needs at least one criterion")
    for i, c in enumerate(names):
        need(c in CRITERIA, "arm.criterion", f"must be one of {', '.join(CRITERIA)} (or a list of them), got {c!r}")
    need(len(set(names)) == len(names), "arm.criterion", f"lists a criterion twice: {names}")
    if a.criterion_weights is not None:
        need(len(a.criterion_weights) == len(names), "arm.criterion_weights",
             f"needs one weight per criterion ({len(names)}), got {len(a.criterion_weights)}")
        for i, v in enumerate(a.criterion_weights):
            need(v > 0 and math.isfinite(v), f"arm.criterion_weights[{i}]", f"must be positive, got {v}")


def check_arm(a: ArmConfig) -> int:
    """arm.*: a planar arm's links or a URDF arm's keys (the chain is built
    once); the weights. Returns the joint count n."""
    if a.urdf is None:
        need(a.lengths is not None, "arm.lengths", "a value is required (got null): give arm.lengths (planar) or arm.urdf (spatial)")
        assert a.lengths is not None  # need() above raised otherwise
        for key in ("tip_link", "base_link", "task", "primary_joints", "criterion", "criterion_weights"):
            need(getattr(a, key) is None, f"arm.{key}", "is for URDF arms (arm.urdf); a planar arm has only lengths and weights")
        need(a.collision == CollisionConfig(), "arm.collision", "is for URDF arms (arm.urdf), whose links have collision geometry")
        need(len(a.lengths) >= 3, "arm.lengths", f"a redundant planar arm needs at least 3 links, got {len(a.lengths)}")
        for i, v in enumerate(a.lengths):
            need(v > 0, f"arm.lengths[{i}]", f"must be positive, got {v}")
        n = len(a.lengths)
        if a.masses is not None:
            need(len(a.masses) == n, "arm.masses", f"needs one mass per link ({n}), got {len(a.masses)}")
            for i, v in enumerate(a.masses):
                need(v > 0, f"arm.masses[{i}]", f"must be positive (kg), got {v}")
    else:
        need(a.masses is None, "arm.masses", "is for planar arms; a URDF arm's masses come from its <inertial> elements")
        _check_criterion(a)
        n = _check_urdf_arm(a)
        check_collision(a.collision)
        if a.collision.active():
            _check_collision(a)
    if a.weights is not None:
        what = "link" if a.urdf is None else "movable joint"
        need(len(a.weights) == n, "arm.weights", f"needs one weight per {what} ({n}), got {len(a.weights)}")
        for i, v in enumerate(a.weights):
            need(v > 0, f"arm.weights[{i}]", f"must be positive, got {v}")
    return n


def check_region(r: RegionConfig, arm: ArmConfig) -> None:
    """data.region.*: a sector of a planar arm's annulus, a URDF arm's box or its seeded reach."""
    choice(r.kind, "data.region.kind", ("sector", "box", "seeded"))
    if arm.urdf is None:
        _check_sector(r, arm)
    elif r.kind == "seeded":
        _check_seeded(r, arm)
    else:
        _check_box(r, arm)
    if r.kind != "seeded":
        for key in ("reach_m", "reach_deg"):
            need(getattr(r, key) is None, f"data.region.{key}", "is for seeded regions (data.region.kind: seeded)")


def _check_seeded(r: RegionConfig, arm: ArmConfig) -> None:
    for key in ("center", "half_size", "max_angle_deg"):
        need(getattr(r, key) is None, f"data.region.{key}", "is for box regions (data.region.kind: box)")
    need(r.reach_m is not None, "data.region.reach_m", "a seeded region needs the reach from the seed (metres)")
    assert r.reach_m is not None  # need() above raised otherwise
    need(r.reach_m > 0, "data.region.reach_m", f"must be positive, got {r.reach_m}")
    if (arm.task or "position") == "pose":
        need(r.reach_deg is not None, "data.region.reach_deg", "a pose task needs the orientation reach (degrees)")
        assert r.reach_deg is not None  # need() above raised otherwise
        need(0 < r.reach_deg <= 90, "data.region.reach_deg", f"must be in (0, 90], got {r.reach_deg}")
    else:
        need(r.reach_deg is None, "data.region.reach_deg", "is for pose tasks (arm.task: pose)")


def _check_sector(r: RegionConfig, arm: ArmConfig) -> None:
    need(r.kind == "sector", "data.region.kind", "a planar arm's region is a sector of its workspace annulus")
    for key in ("center", "half_size", "max_angle_deg"):
        need(getattr(r, key) is None, f"data.region.{key}", "is for box regions of URDF arms")
    r_lo, total = _arm(arm).reach()
    need(r.margin >= 0, "data.region.margin", f"must be >= 0, got {r.margin}")
    rmin, rmax = r.radii(arm)
    if r.r_min is not None:
        need(r.r_min >= r_lo, "data.region.r_min", f"must be >= the arm's inner reach {r_lo:g}, got {r.r_min}")
    if r.r_max is not None:
        need(r.r_max <= total, "data.region.r_max", f"must be <= the arm's reach {total:g}, got {r.r_max}")
    need(rmax > rmin, "data.region", f"empty region: r_min={rmin:g} >= r_max={rmax:g}")
    need(r.angle_max_deg > r.angle_min_deg, "data.region",
         f"empty region: angle_min_deg={r.angle_min_deg:g} >= angle_max_deg={r.angle_max_deg:g}")
    need(r.angle_max_deg - r.angle_min_deg <= 360, "data.region.angle_max_deg", "angle span must be <= 360 degrees")


def _check_box(r: RegionConfig, arm: ArmConfig) -> None:
    need(r.kind == "box", "data.region.kind", "a URDF arm's region must be a box or seeded (data.region.kind: box)")
    need(r.half_size is not None, "data.region.half_size", "a box needs half_size [hx, hy, hz] (metres)")
    assert r.half_size is not None  # need() above raised otherwise
    need(len(r.half_size) == 3, "data.region.half_size", f"must be [hx, hy, hz], got {r.half_size}")
    for i, v in enumerate(r.half_size):
        need(v >= 0, f"data.region.half_size[{i}]", f"must be >= 0, got {v}")
    need(max(r.half_size) > 0, "data.region.half_size", "empty box: every half size is 0")
    if r.center is not None:
        need(len(r.center) == 3, "data.region.center", f"must be [x, y, z] or null, got {r.center}")
    if (arm.task or "position") == "pose":
        need(r.max_angle_deg is not None, "data.region.max_angle_deg", "a pose task needs the orientation range (degrees)")
        assert r.max_angle_deg is not None  # need() above raised otherwise
        need(0 <= r.max_angle_deg <= 180, "data.region.max_angle_deg", f"must be in [0, 180], got {r.max_angle_deg}")
    else:
        need(r.max_angle_deg is None, "data.region.max_angle_deg", "is for pose tasks (arm.task: pose)")


def check_data(d: DataConfig, arm: ArmConfig, n: int) -> None:
    """data.*: the region, counts, path kind and the solver's settings."""
    from ..solve.newton import Q0_MODES  # the q0 modes the solver implements

    check_region(d.region, arm)
    _check_angle_step(d, arm)
    if arm.urdf is not None:
        need(d.paths == "random", "data.paths", f"box regions use smooth random paths: set data.paths: random, got {d.paths!r}")
    need(d.train_points > 0, "data.train_points", f"must be a positive count, got {d.train_points}")
    need(d.test_points > 0, "data.test_points", f"must be a positive count, got {d.test_points}")
    need(d.sequence_length > 0, "data.sequence_length", f"must be a positive count, got {d.sequence_length}")
    most = max(d.train_points, d.test_points)
    need(d.sequence_length <= most, "data.sequence_length", f"must be <= the number of points ({most}), got {d.sequence_length}")
    need(d.train_points + d.test_points <= 10_000_000, "data.train_points", "train_points + test_points must be <= 10 million")
    choice(d.paths, "data.paths", ("raster", "random", "mixed"))
    choice(d.test_region, "data.test_region", ("inside", "outside"))
    if d.test_region == "outside":
        need(d.region.angle_max_deg - d.region.angle_min_deg <= 340, "data.test_region",
             "outside needs an angle span <= 340 degrees (the band adds 10 degrees on each side)")
    need(d.step > 0, "data.step", f"must be positive, got {d.step}")
    need(d.turn_deg >= 0, "data.turn_deg", f"must be >= 0, got {d.turn_deg}")
    z = d.z_range
    need(len(z) == 2 and z[0] <= z[1], "data.z_range", f"must be [low, high] with low <= high, got {z}")
    need(z[0] <= 0 <= z[1], "data.z_range", f"must include z = 0, got {z}")
    need(0 <= d.z_zero_fraction <= 1, "data.z_zero_fraction", f"must be in [0, 1], got {d.z_zero_fraction}")
    choice(d.q0_mode, "data.q0_mode", Q0_MODES)
    if d.home is not None:
        need(len(d.home) == n, "data.home", f"needs one angle per joint ({n}), got {len(d.home)}")
    need(d.tol > 0, "data.tol", f"must be positive, got {d.tol}")
    need(d.max_iter > 0, "data.max_iter", f"must be a positive count, got {d.max_iter}")
    need(d.max_joint_step > 0, "data.max_joint_step", f"must be positive, got {d.max_joint_step}")


def _check_angle_step(d: DataConfig, arm: ArmConfig) -> None:
    if arm.urdf is None:
        need(d.angle_step_deg is None, "data.angle_step_deg", "is for pose tasks of URDF arms")
    elif (arm.task or "position") != "pose":
        need(d.angle_step_deg is None, "data.angle_step_deg", "is for pose tasks (arm.task: pose)")
    elif d.angle_step_deg is not None:
        need(d.angle_step_deg >= 0, "data.angle_step_deg", f"must be >= 0, got {d.angle_step_deg}")


def check_starts(s: StartsConfig) -> None:
    """model.starts.*: a time >= 0, positive counts."""
    need(s.time_s >= 0, "model.starts.time_s", f"must be >= 0 (0: no starts network), got {s.time_s}")
    need(s.heads >= 1, "model.starts.heads", f"must be a positive count, got {s.heads}")
    need(s.points >= 2, "model.starts.points", f"must be at least 2, got {s.points}")
    need(len(s.hidden) >= 1, "model.starts.hidden", "needs at least one hidden layer")
    for i, h in enumerate(s.hidden):
        need(h > 0, f"model.starts.hidden[{i}]", f"must be a positive count, got {h}")


def check_model(m: ModelConfig) -> None:
    """model.*: kind, layer sizes, memory delay, initial range, activation."""
    from ..nn.model import ACTIVATIONS, MODEL_KINDS  # the choices the model implements

    choice(m.kind, "model.kind", MODEL_KINDS)
    need(len(m.hidden) >= 1, "model.hidden", "needs at least one hidden layer (NBCC >= 1)")
    for i, h in enumerate(m.hidden):
        need(h > 0, f"model.hidden[{i}]", f"must be a positive count, got {h}")
    need(m.memory_delay in (0, 1), "model.memory_delay", f"must be 0 or 1, got {m.memory_delay}")
    if m.init_range is None:
        need(m.kind == "mlp", "model.init_range", "null (fan-in scaled) is for model.kind mlp; the mnn takes a positive range")
    else:
        need(m.init_range > 0, "model.init_range", f"must be positive or null, got {m.init_range}")
    choice(m.activation, "model.activation", ACTIVATIONS)
    need(m.activation == "sigmoid" or m.kind == "mlp", "model.activation",
         f"{m.activation!r} is for model.kind mlp; the mnn's neurons are the paper's sigmoid")
    need(not m.seed_input or m.kind == "mlp", "model.seed_input",
         "a network that takes the seed is a static map of (seed, x, z): use model.kind mlp")
    need(isinstance(m.heads, int) and not isinstance(m.heads, bool) and m.heads >= 1, "model.heads",
         f"must be a positive count, got {m.heads!r}")
    need(m.heads == 1 or m.kind == "mlp", "model.heads", "several heads are for model.kind mlp")
    check_starts(m.starts)


def check_train(t: TrainConfig) -> None:
    """train.*: optimizer and its settings, schedule, minibatches, loss, device."""
    from ..nn.loss import LOSSES  # the choices the model implements
    from ..nn.model import DTYPES

    g, a = t.goldstein, t.adam
    choice(t.optimizer, "train.optimizer", ("goldstein", "lbfgs", "adam"))
    choice(g.direction, "train.goldstein.direction", DIRECTIONS)
    choice(t.gradient, "train.gradient", ("autograd", "adjoint"))
    choice(t.dtype, "train.dtype", tuple(DTYPES))
    counts = (("max_iter", t.max_iter), ("patience", t.patience), ("goldstein.max_evals", g.max_evals),
              ("lbfgs.history_size", t.lbfgs.history_size), ("adam.epochs_per_iteration", a.epochs_per_iteration),
              ("checkpoint_every", t.checkpoint_every))
    for key, count in counts:
        need(count > 0, f"train.{key}", f"must be a positive count, got {count}")
    if t.target_sse is not None:
        need(t.target_sse >= 0, "train.target_sse", f"must be >= 0, got {t.target_sse}")
    if t.time_limit_s is not None:
        need(t.time_limit_s > 0, "train.time_limit_s", f"must be positive, got {t.time_limit_s}")
    need(0 < g.xi1 < g.xi2 < 1, "train.goldstein.xi1", f"must satisfy 0 < xi1 < xi2 < 1, got xi1={g.xi1}, xi2={g.xi2}")
    need(0 <= g.eta_min < g.eta_max, "train.goldstein.eta_max",
         f"must satisfy 0 <= eta_min < eta_max, got eta_min={g.eta_min}, eta_max={g.eta_max}")
    need(g.eta_min < g.eta_init <= g.eta_max, "train.goldstein.eta_init", f"must be in (eta_min, eta_max], got {g.eta_init}")
    for key, rate in (("lr", a.lr), ("lr_end", a.lr_end)):
        need(rate > 0, f"train.adam.{key}", f"must be positive, got {rate}")
    choice(a.lr_schedule, "train.adam.lr_schedule", ("constant", "cosine"))
    if a.lr_schedule == "cosine":
        need(a.lr_end <= a.lr, "train.adam.lr_end", f"must be <= train.adam.lr ({a.lr}) for the cosine schedule, got {a.lr_end}")
    if a.batch_points is not None:
        need(a.batch_points > 0, "train.adam.batch_points", f"must be a positive count or null (full batch), got {a.batch_points}")
        need(t.optimizer == "adam", "train.adam.batch_points",
             f"minibatches are for train.optimizer adam; {t.optimizer} takes the full batch (null)")
    if a.epochs_per_iteration > 1:
        need(a.batch_points is not None, "train.adam.epochs_per_iteration",
             "more than one epoch per iteration needs minibatches (train.adam.batch_points)")
    choice(t.loss, "train.loss", LOSSES)
    need(t.task_loss.length > 0, "train.task_loss.length", f"must be positive (metres), got {t.task_loss.length}")
    need(t.task_loss.null_weight > 0, "train.task_loss.null_weight", f"must be positive, got {t.task_loss.null_weight}")
    if t.loss_robust is not None:
        need(t.loss_robust > 0, "train.loss_robust",
             f"must be a positive error size or null (the squares), got {t.loss_robust}")
    need(t.device == "cpu" or t.device.startswith("cuda"), "train.device", f"must be cpu or cuda[:N], got {t.device!r}")


def validate(cfg: Config) -> None:
    """Check ranges and cross-field rules; raise ConfigError naming the key.

    Each section's own keys are checked by its function (:func:`check_arm` ...
    :func:`check_train`, in this order); the rules between sections are here. The
    ``eval`` section is the paper lab's (:func:`mnn_torch.paper.config.eval_config`)."""
    n = check_arm(cfg.arm)
    check_data(cfg.data, cfg.arm, n)
    if cfg.arm.urdf is not None and cfg.data.home is not None and len(cfg.data.home) == n:
        lo, hi = _urdf_limits(cfg)
        for i, v in enumerate(cfg.data.home):
            need(lo[i] <= v <= hi[i], f"data.home[{i}]", f"{v} is outside the joint limits [{lo[i]:g}, {hi[i]:g}]")
    check_model(cfg.model)
    check_train(cfg.train)
    need(cfg.model.starts.time_s == 0 or cfg.data.region.kind == "seeded", "model.starts.time_s",
         "learned starts are for a seeded network (data.region.kind: seeded), whose routes take them")
    if cfg.data.region.kind == "seeded":
        need(cfg.model.kind == "mlp", "model.kind", "a seeded network is a static map of (seed, x, z): use mlp")
        need(cfg.data.sequence_length == 1, "data.sequence_length", "a seeded set draws each target with its own seed: set 1")
    if cfg.model.heads > 1:
        need(cfg.train.gradient == "autograd", "train.gradient", "several heads train by autograd (winner-takes-all loss)")
    from ..nn.coding import coding_for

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
    from ..kinematics.planar import PlanarArm

    return PlanarArm(cast("list[float]", a.lengths), a.weights)  # a planar arm's config (arm.urdf null)


def _check_urdf_arm(a: ArmConfig) -> int:
    """Checks of a URDF arm's keys; builds the chain once (errors name arm.urdf). Returns n."""
    need(a.urdf != "", "arm.urdf", "must be a file path, got ''")
    need(a.tip_link is not None and a.tip_link != "", "arm.tip_link", "a URDF arm needs the end-effector link name")
    if a.task is not None:
        choice(a.task, "arm.task", ("position", "pose"))
    assert a.urdf is not None  # called for URDF arms only (check_arm)
    path = Path(resolve_urdf(a.urdf))
    need(path.is_file(), "arm.urdf", f"file not found: {path}")
    from ..kinematics.arms import make_arm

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
    from ..collision.model import CollisionError, CollisionModel
    from ..kinematics.arms import make_arm

    try:
        CollisionModel(make_arm(a), self_collision=a.collision.self_collision, ignore_pairs=a.collision.ignore_pairs)
    except CollisionError as e:
        raise ConfigError(f"arm.collision: {first_line(e)}") from None


def _urdf_limits(cfg: Config) -> tuple[list, list]:
    from ..kinematics.arms import make_arm

    lo, hi = make_arm(dataclasses.replace(cfg.arm, weights=None, primary_joints=None, criterion=None,
                                          criterion_weights=None)).joint_limits()
    return lo.tolist(), hi.tolist()


def region_radii(cfg: Config) -> tuple[float, float]:
    """The region's (r_min, r_max) after applying the defaults."""
    return cfg.data.region.radii(cfg.arm)
