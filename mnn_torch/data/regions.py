"""The regions of task space the datasets span (paper section 4, E1): the planar sector,
the band just outside it, the spatial box (paper.md section 5), and the home posture."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional, cast

import numpy as np
import torch

from ..config import Config, region_radii
from ..kinematics.base import Kinematics
from ..kinematics.planar import PlanarArm

__all__ = ["Sector", "OutsideBand", "Box", "Reach", "uniform_postures", "default_home", "home_posture", "rodrigues", "random_unit_vectors"]


@dataclass
class Sector:
    """Polar sector of the workspace annulus: r in [r_min, r_max], angle in [a0, a1] (rad)."""

    r_min: float
    r_max: float
    a0: float
    a1: float

    @classmethod
    def from_config(cls, cfg: Config) -> "Sector":
        rmin, rmax = region_radii(cfg)
        r = cfg.data.region
        return cls(rmin, rmax, math.radians(r.angle_min_deg), math.radians(r.angle_max_deg))

    @property
    def area(self) -> float:
        return 0.5 * (self.a1 - self.a0) * (self.r_max**2 - self.r_min**2)

    def contains(self, p: np.ndarray) -> np.ndarray:
        """p: (..., 2). Returns (...) bool."""
        rad = np.hypot(p[..., 0], p[..., 1])
        ang = np.mod(np.arctan2(p[..., 1], p[..., 0]) - self.a0, 2 * np.pi)
        # a point just below a0 wraps to ~2 pi: treat it as outside unless the span is full.
        return (rad >= self.r_min) & (rad <= self.r_max) & (ang <= (self.a1 - self.a0) + 1e-12)

    def sample(self, rng: np.random.Generator, size: int) -> np.ndarray:
        """Area-uniform points. Returns (size, 2)."""
        rad = np.sqrt(rng.uniform(self.r_min**2, self.r_max**2, size))
        ang = rng.uniform(self.a0, self.a1, size)
        return np.stack([rad * np.cos(ang), rad * np.sin(ang)], -1)


@dataclass
class OutsideBand:
    """The test band of ``data.test_region: outside``: just beyond the training sector.

    The sector widened by ``ANGLE_DEG`` (10 degrees) on each side in angle
    and by half the region margin in radius on each side (never past the
    arm's reach), minus the training sector itself. For the paper preset:
    angles [-10, 100] degrees, radii [0.525, 3.475] m (reach [0.5, 3.5]),
    without the training quadrant [0, 90] x [0.55, 3.45]. Has the
    ``sample`` / ``contains`` interface of :class:`Sector` that
    :func:`random_paths` uses.
    """

    ANGLE_DEG = 10.0
    inner: Sector
    outer: Sector

    @classmethod
    def from_config(cls, cfg: Config) -> "OutsideBand":
        inner = Sector.from_config(cfg)
        r_lo, total = PlanarArm.from_config(cfg.arm).reach()
        dr = 0.5 * cfg.data.region.margin
        da = math.radians(cls.ANGLE_DEG)
        outer = Sector(max(r_lo, inner.r_min - dr), min(total, inner.r_max + dr), inner.a0 - da, inner.a1 + da)
        return cls(inner, outer)

    def contains(self, p: np.ndarray) -> np.ndarray:
        """p: (..., 2). Returns (...) bool: in the widened sector, not in the training one."""
        return self.outer.contains(p) & ~self.inner.contains(p)

    def sample(self, rng: np.random.Generator, size: int) -> np.ndarray:
        """Area-uniform points of the band (rejection from the widened sector). Returns (size, 2)."""
        out = np.empty((0, 2))
        while len(out) < size:
            p = self.outer.sample(rng, 4 * size)
            out = np.concatenate([out, p[self.contains(p)]])
        return out[:size]


def default_home(n: int) -> list:
    """An elbow-up start posture away from singularities (rad)."""
    return ([0.3, 1.2, 0.8] + [0.0] * n)[:n]


def home_posture(cfg: Config, arm: Kinematics) -> list:
    """``data.home``, else the planar :func:`default_home` or, for a URDF arm,
    the centre of every joint's range (:meth:`Kinematics.home_default`)."""
    if cfg.data.home is not None:
        return list(cfg.data.home)
    return default_home(arm.n) if arm.task == "planar" else [float(v) for v in arm.home_default()]


def rodrigues(w: np.ndarray) -> np.ndarray:
    """Rodrigues: rotation vectors (..., 3) -> (..., 3, 3)."""
    th = np.linalg.norm(w, axis=-1)[..., None, None]
    K = np.zeros(w.shape[:-1] + (3, 3))
    K[..., 0, 1], K[..., 0, 2], K[..., 1, 2] = -w[..., 2], w[..., 1], -w[..., 0]
    K[..., 1, 0], K[..., 2, 0], K[..., 2, 1] = w[..., 2], -w[..., 1], w[..., 0]
    with np.errstate(invalid="ignore", divide="ignore"):
        a = np.where(th > 1e-12, np.sin(th) / th, 1.0)
        b = np.where(th > 1e-12, (1 - np.cos(th)) / th**2, 0.5)
    return np.eye(3) + a * K + b * (K @ K)


def _rot_angle(R: np.ndarray) -> np.ndarray:
    """Rotation angle of R (..., 3, 3), accurate at small angles (|R - I|_F = 2 sqrt2 sin(th/2))."""
    d = np.linalg.norm(R - np.eye(3), axis=(-2, -1))
    return 2 * np.arcsin(np.clip(d / (2 * np.sqrt(2)), 0, 1))


def random_unit_vectors(rng: np.random.Generator, size: int) -> np.ndarray:
    """``size`` directions drawn uniformly on the unit sphere. Returns (size, 3)."""
    v = rng.normal(size=(size, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


@dataclass
class Box:
    """The spatial region: tip position in ``center +- half`` (m, base frame);
    for pose tasks the orientation R with angle(R_home^T R) <= ``max_angle`` (rad)."""

    center: np.ndarray  # (3,)
    half: np.ndarray  # (3,)
    R_home: Optional[np.ndarray] = None  # (3, 3), pose tasks
    max_angle: Optional[float] = None

    @classmethod
    def from_config(cls, cfg: Config, arm: Kinematics, home: list) -> "Box":
        r = cfg.data.region
        y = arm.fk(torch.as_tensor(home, dtype=torch.float64)).numpy()
        center = np.asarray(r.center if r.center is not None else y[:3], dtype=np.float64)
        R_home = max_angle = None
        if arm.task == "pose":
            R_home = np.stack([y[3:6], y[6:9], np.cross(y[3:6], y[6:9])], -1)
            max_angle = math.radians(cast(float, r.max_angle_deg))  # set for pose tasks (RegionConfig.check)
        return cls(center, np.asarray(r.half_size, dtype=np.float64), R_home, max_angle)

    def contains(self, p: np.ndarray) -> np.ndarray:
        """p: (..., 3). Returns (...) bool."""
        return (np.abs(p - self.center) <= self.half + 1e-12).all(-1)

    def contains_rotation(self, R: np.ndarray) -> np.ndarray:
        """R: (..., 3, 3). Returns (...) bool (always True for position tasks)."""
        if self.R_home is None:
            return np.ones(R.shape[:-2], dtype=bool)
        return _rot_angle(np.swapaxes(self.R_home, -1, -2) @ R) <= cast(float, self.max_angle) + 1e-12  # set with R_home

    def sample(self, rng: np.random.Generator, size: int) -> np.ndarray:
        """Uniform positions in the box. Returns (size, 3)."""
        return self.center + rng.uniform(-1.0, 1.0, (size, 3)) * self.half

    def sample_rotation(self, rng: np.random.Generator, size: int) -> np.ndarray:
        """R_home exp(w), w uniform in the ball |w| <= max_angle. Returns (size, 3, 3)."""
        w = random_unit_vectors(rng, size) * (cast(float, self.max_angle) * rng.uniform(size=size) ** (1 / 3))[:, None]  # pose box
        return self.R_home @ rodrigues(w)


@dataclass
class Reach:
    """The seeded region (``data.region.kind: seeded``): targets within ``reach_m`` metres and
    (pose tasks) ``reach_rad`` of the seed's own pose, seeds anywhere inside the joint limits.

    Also the geometry of the segments that cut a farther target into steps within the reach:
    the position along the straight line, the orientation along the geodesic
    R(t) = R_s exp(t log(R_s^T R_d)). Task codes (torch, float64) as everywhere: position
    (x, y, z), pose (x, y, z, R[:, 0], R[:, 1])."""

    reach_m: float
    reach_rad: Optional[float] = None  # pose tasks

    @classmethod
    def from_config(cls, cfg: Config) -> "Reach":
        r = cfg.data.region
        # reach_m: set for seeded regions (RegionConfig.check)
        return cls(float(cast(float, r.reach_m)), None if r.reach_deg is None else math.radians(r.reach_deg))

    @classmethod
    def from_meta(cls, region: dict) -> "Reach":
        """From a dataset's recorded ``region`` (kind seeded)."""
        deg = region.get("reach_deg")
        return cls(float(region["reach_m"]), None if deg is None else math.radians(deg))

    @staticmethod
    def distance(x_from: torch.Tensor, x_to: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(position distance (B,) m, rotation angle (B,) rad; 0 for position codes)."""
        from ..kinematics.rotations import code_rotation, rotation_angle

        dp = torch.linalg.vector_norm(x_to[..., :3] - x_from[..., :3], dim=-1)
        if x_from.shape[-1] < 9:
            return dp, torch.zeros_like(dp)
        return dp, rotation_angle(code_rotation(x_from), code_rotation(x_to))

    def steps(self, x_from: torch.Tensor, x_to: torch.Tensor) -> torch.Tensor:
        """(B,) int64 >= 1: the fewest equal steps along the segment that each stay within the reach
        (a non-finite distance counts as one step)."""
        dp, ang = self.distance(x_from, x_to)
        k = dp / self.reach_m
        if self.reach_rad is not None:
            k = torch.maximum(k, ang / self.reach_rad)
        k = torch.where(torch.isfinite(k), k, torch.ones_like(k))
        # (1e-9: a target exactly on the reach is one step, whatever the last bit of its distance)
        return torch.clamp(torch.ceil(k - 1e-9), min=1).to(torch.int64)

    def contains(self, x_from: torch.Tensor, x_to: torch.Tensor) -> torch.Tensor:
        """(B,) bool: x_to within the reach of x_from."""
        dp, ang = self.distance(x_from, x_to)
        ok = dp <= self.reach_m * (1 + 1e-9)
        if self.reach_rad is not None:
            ok = ok & (ang <= self.reach_rad * (1 + 1e-9))
        return ok

    @staticmethod
    def along(x_from: torch.Tensor, x_to: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """The point at fraction t (B,) of the segment from x_from to x_to (B, x_dim); t = 1 gives x_to."""
        from ..kinematics.rotations import code_rotation, pose_code, so3_exp, so3_log

        tt = t.to(x_from)[:, None]
        p = x_from[:, :3] + tt * (x_to[:, :3] - x_from[:, :3])
        if x_from.shape[-1] < 9:
            return torch.where(tt >= 1, x_to, p)
        Rs, Rd = code_rotation(x_from), code_rotation(x_to)
        R = Rs @ so3_exp(tt * so3_log(Rs.transpose(-1, -2) @ Rd))
        return torch.where(tt >= 1, x_to, pose_code(p, R))

    def sample(self, rng: np.random.Generator, x_seed: np.ndarray) -> np.ndarray:
        """A target per seed pose x_seed (B, x_dim): the position moved a distance uniform in
        [0, reach_m] along a uniform direction, the orientation (pose) rotated by an angle
        uniform in [0, reach_rad] about a uniform axis (every size of step equally often).
        Returns (B, x_dim)."""
        B = len(x_seed)
        p = x_seed[:, :3] + random_unit_vectors(rng, B) * (self.reach_m * rng.uniform(size=B))[:, None]
        if x_seed.shape[1] < 9:
            return p
        c0 = x_seed[:, 3:6]
        c1 = x_seed[:, 6:9]
        Rs = np.stack([c0, c1, np.cross(c0, c1)], -1)
        w = random_unit_vectors(rng, B) * (cast(float, self.reach_rad) * rng.uniform(size=B))[:, None]  # pose: set
        R = Rs @ rodrigues(w)
        return np.concatenate([p, R[:, :, 0], R[:, :, 1]], 1)


def uniform_postures(arm: Kinematics, rng: np.random.Generator, size: int) -> np.ndarray:
    """Joint angles drawn uniformly inside the joint limits (an unlimited joint in [-pi, pi]).
    Returns (size, n) float64."""
    lo, hi = (t.numpy() for t in arm.joint_limits())
    lo = np.where(np.isfinite(lo), lo, -math.pi)
    hi = np.where(np.isfinite(hi), hi, math.pi)
    return lo + rng.uniform(size=(size, arm.n)) * (hi - lo)
