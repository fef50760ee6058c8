"""Training and test sets of paper section 4 (E1): regions, paths, the build,
and the file format.

The targets are solved, not sampled: task-space points (x1, x2) are laid out
along ordered paths that span the chosen region evenly, each sequence gets a
value of z (0, the optimum, or a value from ``z_range``), and the constrained
IK solver (:func:`mnn_torch.solve.newton.solve_sequences`) finds q with
F(q; q0) = (x, z). Points that do not converge, or that would flip the IK
branch, are dropped and counted, never kept.

Spatial (URDF) arms (paper.md section 5) use a box region: the tip position
within ``half_size`` of ``center`` and, for pose tasks, the orientation within
``max_angle_deg`` of the home orientation. Their paths are smooth random
walks: the position moves ``data.step`` per point along a heading turned by
about ``turn_deg`` per step, the orientation (pose) rotates ``angle_step_deg``
per point about an axis that turns the same way; a step that would leave the
region is retried with fresh directions (else the point stays). Points whose
solution would lie beyond a joint limit are dropped and counted.

File format (``train.npz`` / ``test.npz``, loaded with ``allow_pickle=False``):

    inputs    (K, x_dim + r)   network inputs: task coordinates (planar x1, x2;
                               position x, y, z; pose x, y, z, R[:, 0], R[:, 1])
                               then z_1..z_r
    targets   (K, n) float64   joint solution q (rad)
    q0        (K, n) float64   reference posture of phi used for that point
    sequence  (K,)   int64     path id; points of a path are contiguous, in order
    meta      ()     str       JSON: arm, weights, q0 mode, region, seed,
                               solver tolerance, max residual, counts, ...
"""

from __future__ import annotations

import json
import math
import os
import shutil
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Optional

import numpy as np
import torch

from .config import Config, config_to_dict, content_hash, region_radii, resolve_urdf
from .io import atomic_write
from .kinematics.arms import make_arm
from .kinematics.base import Kinematics
from .kinematics.planar import PlanarArm
from .kinematics.rotations import pose_code
from .solve import fast
from .solve.newton import solve_sequences

__all__ = [
    "FORMAT_VERSION",
    "DatasetError",
    "Dataset",
    "Sector",
    "OutsideBand",
    "Box",
    "default_home",
    "home_posture",
    "box_paths",
    "raster_path",
    "random_paths",
    "build_split",
    "build_datasets",
    "load_dataset",
    "save_dataset",
]

FORMAT_VERSION = 1


class DatasetError(ValueError):
    """A missing, corrupt or inconsistent dataset file."""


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


def _so3_exp(w: np.ndarray) -> np.ndarray:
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


def _unit(rng: np.random.Generator, size: int) -> np.ndarray:
    v = rng.normal(size=(size, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def _turn(rng: np.random.Generator, d: np.ndarray, turn: float) -> np.ndarray:
    """Unit directions d (S, 3) turned by about ``turn`` rad in a random perpendicular direction."""
    g = rng.normal(0.0, turn, d.shape)
    g -= (g * d).sum(1, keepdims=True) * d
    out = d + g
    return out / np.linalg.norm(out, axis=1, keepdims=True)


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
            max_angle = math.radians(r.max_angle_deg)
        return cls(center, np.asarray(r.half_size, dtype=np.float64), R_home, max_angle)

    def contains(self, p: np.ndarray) -> np.ndarray:
        """p: (..., 3). Returns (...) bool."""
        return (np.abs(p - self.center) <= self.half + 1e-12).all(-1)

    def contains_rotation(self, R: np.ndarray) -> np.ndarray:
        """R: (..., 3, 3). Returns (...) bool (always True for position tasks)."""
        if self.R_home is None:
            return np.ones(R.shape[:-2], dtype=bool)
        return _rot_angle(np.swapaxes(self.R_home, -1, -2) @ R) <= self.max_angle + 1e-12

    def sample(self, rng: np.random.Generator, size: int) -> np.ndarray:
        """Uniform positions in the box. Returns (size, 3)."""
        return self.center + rng.uniform(-1.0, 1.0, (size, 3)) * self.half

    def sample_rotation(self, rng: np.random.Generator, size: int) -> np.ndarray:
        """R_home exp(w), w uniform in the ball |w| <= max_angle. Returns (size, 3, 3)."""
        w = _unit(rng, size) * (self.max_angle * rng.uniform(size=size) ** (1 / 3))[:, None]
        return self.R_home @ _so3_exp(w)


def box_paths(
    box: Box, rng: np.random.Generator, sequences: int, length: int, step: float, turn: float, angle_step: float = 0.0
) -> tuple[np.ndarray, Optional[np.ndarray]]:
    """Smooth random walks in the box (see the module docstring).

    Returns (p (sequences, length, 3), R (sequences, length, 3, 3) or None for
    position tasks)."""
    p = box.sample(rng, sequences)
    heading = _unit(rng, sequences)
    P = np.empty((sequences, length, 3))
    P[:, 0] = p
    pose = box.R_home is not None
    if pose:
        R = box.sample_rotation(rng, sequences)
        axis = _unit(rng, sequences)
        Rs = np.empty((sequences, length, 3, 3))
        Rs[:, 0] = R
    for k in range(1, length):
        new_h = _turn(rng, heading, turn)
        cand = p + step * new_h
        bad = ~box.contains(cand)
        for _ in range(32):
            if not bad.any():
                break
            new_h[bad] = _unit(rng, int(bad.sum()))
            cand[bad] = p[bad] + step * new_h[bad]
            bad = ~box.contains(cand)
        cand[bad] = p[bad]  # box thinner than a step: stay in place
        p, heading = cand, new_h
        P[:, k] = p
        if pose:
            new_a = _turn(rng, axis, turn)
            candR = R @ _so3_exp(angle_step * new_a)
            bad = ~box.contains_rotation(candR)
            for _ in range(32):
                if not bad.any():
                    break
                new_a[bad] = _unit(rng, int(bad.sum()))
                candR[bad] = R[bad] @ _so3_exp(angle_step * new_a[bad])
                bad = ~box.contains_rotation(candR)
            candR[bad] = R[bad]
            R, axis = candR, new_a
            Rs[:, k] = R
    return P, (Rs if pose else None)


def raster_path(sector: Sector, count: int) -> np.ndarray:
    """A serpentine raster through the sector: rows of constant radius swept
    alternately in +angle and -angle, joined by radial moves, with ``count``
    points equally spaced along it (spacing ~ sqrt(area / count)).

    Returns: (count, 2) ordered points.
    """
    h = math.sqrt(sector.area / count)
    rows = max(1, int(round((sector.r_max - sector.r_min) / h)))
    radii = sector.r_min + (np.arange(rows) + 0.5) * (sector.r_max - sector.r_min) / rows
    poly = []
    for i, rad in enumerate(radii):
        m = max(2, int(math.ceil(rad * (sector.a1 - sector.a0) / (h / 4))))
        ang = np.linspace(sector.a0, sector.a1, m)
        if i % 2:
            ang = ang[::-1]
        poly.append(np.stack([rad * np.cos(ang), rad * np.sin(ang)], -1))
    poly = np.concatenate(poly, 0)
    seg = np.linalg.norm(np.diff(poly, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    # half a spacing in from each end, so points do not sit on the region edge.
    t = (np.arange(count) + 0.5) * s[-1] / count
    return np.stack([np.interp(t, s, poly[:, 0]), np.interp(t, s, poly[:, 1])], -1)


def random_paths(
    sector: Sector, rng: np.random.Generator, sequences: int, length: int, step: float, turn: float
) -> np.ndarray:
    """Smooth random walks inside the sector: constant step, heading perturbed by
    N(0, turn) each step; a step that would leave the region is retried with
    fresh headings (then reversed). Returns: (sequences, length, 2)."""
    p = sector.sample(rng, sequences)
    heading = rng.uniform(0, 2 * np.pi, sequences)
    out = np.empty((sequences, length, 2))
    out[:, 0] = p
    for k in range(1, length):
        new_h = heading + rng.normal(0.0, turn, sequences)
        cand = p + step * np.stack([np.cos(new_h), np.sin(new_h)], -1)
        bad = ~sector.contains(cand)
        for _ in range(32):
            if not bad.any():
                break
            retry = rng.uniform(0, 2 * np.pi, bad.sum())
            new_h[bad] = retry
            cand[bad] = p[bad] + step * np.stack([np.cos(retry), np.sin(retry)], -1)
            bad = ~sector.contains(cand)
        # still outside (region thinner than a step): stay in place.
        cand[bad] = p[bad]
        p, heading = cand, new_h
        out[:, k] = p
    return out


def _sequence_z(rng: np.random.Generator, sequences: int, r: int, cfg: Config) -> np.ndarray:
    d = cfg.data
    zero = rng.uniform(size=sequences) < d.z_zero_fraction
    z = rng.uniform(d.z_range[0], d.z_range[1], (sequences, r))
    z[zero] = 0.0
    return z


def _layout(cfg: Config, split: str, rng: np.random.Generator) -> list:
    """List of (K_s, 2) point arrays, one per sequence."""
    d = cfg.data
    sector = Sector.from_config(cfg)
    count = d.train_points if split == "train" else d.test_points
    L = d.sequence_length
    turn = math.radians(d.turn_deg)
    kind = d.paths if split == "train" else "random"
    if split == "test" and d.test_region == "outside":
        sector = OutsideBand.from_config(cfg)
    n_raster = count if kind == "raster" else (count // 2 if kind == "mixed" else 0)
    n_random = count - n_raster
    seqs = []
    if n_raster:
        path = raster_path(sector, n_raster)
        seqs += [path[i : i + L] for i in range(0, n_raster, L)]
    if n_random:
        S = math.ceil(n_random / L)
        walks = random_paths(sector, rng, S, L, d.step, turn)
        flat = walks.reshape(-1, 2)[:n_random]
        seqs += [flat[i : i + L] for i in range(0, n_random, L)]
    return seqs


@dataclass
class Dataset:
    """One split. Arrays as in the module docstring; ``meta`` a dict."""

    inputs: np.ndarray
    targets: np.ndarray
    q0: np.ndarray
    sequence: np.ndarray
    meta: dict

    def __len__(self) -> int:
        return int(self.inputs.shape[0])

    def sequence_slices(self) -> list:
        """Index ranges of the contiguous sequences, in file order."""
        if len(self) == 0:
            return []
        cut = np.flatnonzero(np.diff(self.sequence) != 0) + 1
        bounds = np.concatenate([[0], cut, [len(self)]])
        return [slice(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:])]

    def padded(self, dtype=torch.float64, device="cpu", single_sequence: bool = False):
        """(u, y, mask): (B, T, n_in), (B, T, n_out), (B, T) with sequences padded at the end.

        ``single_sequence`` concatenates every sequence into one (B = 1): the
        layout used when the memory state is carried across sequences.
        """
        if len(self) == 0:
            raise DatasetError("the dataset has no points (every point was dropped?)")
        if single_sequence:
            sl = [slice(0, len(self))]
        else:
            sl = self.sequence_slices()
        T = max(s.stop - s.start for s in sl)
        B, n_in, n_out = len(sl), self.inputs.shape[1], self.targets.shape[1]
        u = np.zeros((B, T, n_in))
        y = np.zeros((B, T, n_out))
        mask = np.zeros((B, T))
        for b, s in enumerate(sl):
            k = s.stop - s.start
            u[b, :k] = self.inputs[s]
            y[b, :k] = self.targets[s]
            mask[b, :k] = 1.0
            # pad with the last point (finite values; masked out of the loss).
            u[b, k:] = self.inputs[s.stop - 1]
            y[b, k:] = self.targets[s.stop - 1]
        t = lambda a: torch.as_tensor(a, dtype=dtype, device=device)  # noqa: E731
        return t(u), t(y), t(mask)

    def unpad(self, values: torch.Tensor, single_sequence: bool = False) -> np.ndarray:
        """Inverse of :meth:`padded` for a (B, T, c) tensor: (K, c) in file order."""
        v = values.detach().cpu().numpy()
        if single_sequence:
            return v[0, : len(self)]
        return np.concatenate([v[b, : s.stop - s.start] for b, s in enumerate(self.sequence_slices())], 0)


def _angle_step(cfg: Config) -> float:
    """Rotation per point of the pose paths (rad): data.angle_step_deg, else
    max_angle_deg * step / max(half_size)."""
    d, r = cfg.data, cfg.data.region
    if d.angle_step_deg is not None:
        return math.radians(d.angle_step_deg)
    return math.radians(r.max_angle_deg) * d.step / max(r.half_size)


def _layout_box(cfg: Config, split: str, rng: np.random.Generator, box: Box) -> np.ndarray:
    """(S, L, x_dim) task codes of the random walks of a spatial split."""
    d = cfg.data
    count = d.train_points if split == "train" else d.test_points
    L = d.sequence_length
    S = math.ceil(count / L)
    angle_step = _angle_step(cfg) if box.R_home is not None else 0.0
    P, R = box_paths(box, rng, S, L, d.step, math.radians(d.turn_deg), angle_step)
    if R is None:
        return P
    return pose_code(torch.as_tensor(P), torch.as_tensor(R)).numpy()


def build_split(
    cfg: Config,
    split: str,
    progress: Optional[Callable[[int, int], None]] = None,
    comm=None,
    arm: Optional[Kinematics] = None,
) -> Dataset:
    """Lay out the paths of one split and solve them. Deterministic for the seed.

    ``comm`` (:class:`mnn_torch.train.distributed.Comm`): the ranks share the paths
    and gather the solutions; the same bits whatever the number of ranks.
    ``arm`` overrides the config's arm (default :func:`make_arm`); tests use
    it for arms with other joint limits."""
    arm = make_arm(cfg.arm) if arm is None else arm
    if arm.task != "planar":
        return _build_spatial(cfg, split, progress, arm, comm)
    d = cfg.data
    sector = Sector.from_config(cfg)
    # Independent streams per split so the test set never reuses training draws.
    rng = np.random.default_rng([d.seed, 0 if split == "train" else 1])
    seqs = _layout(cfg, split, rng)
    S = len(seqs)
    K = max(len(s) for s in seqs)
    x = np.zeros((S, K, 2))
    valid = np.zeros((S, K), dtype=bool)
    for i, s in enumerate(seqs):
        x[i, : len(s)] = s
        x[i, len(s) :] = s[-1]
        valid[i, : len(s)] = True
    z = _sequence_z(rng, S, arm.r, cfg)
    zk = np.repeat(z[:, None, :], K, axis=1)
    home = torch.tensor(d.home if d.home is not None else default_home(arm.n), dtype=torch.float64)
    t0 = time.perf_counter()
    def solve(xs, zs):
        return solve_sequences(
            arm, xs, zs, home, q0_mode=d.q0_mode, tol=d.tol, max_iter=d.max_iter, max_joint_step=d.max_joint_step,
            progress=progress,
        )

    xt, zt = torch.as_tensor(x), torch.as_tensor(zk)
    sol = solve(xt, zt) if comm is None else comm.map_rows(solve, xt, zt)
    build_s = time.perf_counter() - t0
    kept = sol.kept.numpy() & valid
    not_conv = valid & ~sol.converged_mask.numpy()
    flips = valid & sol.converged_mask.numpy() & ~sol.kept.numpy()
    inputs = np.concatenate([x, zk], -1)[kept]
    targets = sol.q.numpy()[kept]
    q0 = sol.q0.numpy()[kept]
    seq_id = np.broadcast_to(np.arange(S)[:, None], (S, K))[kept].astype(np.int64)
    res = sol.residual.numpy()[kept]
    meta = _meta(
        cfg, split, home, res, build_s,
        {"arm": {"lengths": list(arm.lengths), "weights": list(arm.weights)}},
        {
            "region": {**config_to_dict(cfg)["data"]["region"], "r_min": sector.r_min, "r_max": sector.r_max},
            "paths": d.paths if split == "train" else "random",
            "test_region": d.test_region if split == "test" else "inside",
            "sequence_length": d.sequence_length,
        },
        {
            "requested": int(valid.sum()),
            "kept": int(kept.sum()),
            "dropped_not_converged": int(not_conv.sum()),
            "dropped_branch_jump": int(flips.sum()),
            "sequences": int(S),
        },
    )
    return Dataset(inputs, targets, q0, seq_id, meta)


def _meta(cfg: Config, split: str, home: torch.Tensor, res: np.ndarray, build_s: float,
          arm_part: dict, layout: dict, counts: dict) -> dict:
    """A split's metadata: the keys every build records around its arm, layout and counts."""
    d = cfg.data
    return {
        "format_version": FORMAT_VERSION,
        "split": split,
        **arm_part,
        "q0_mode": d.q0_mode,
        "home": home.tolist(),
        **layout,
        "z_range": list(d.z_range),
        "z_zero_fraction": d.z_zero_fraction,
        "seed": d.seed,
        "solver_tol": d.tol,
        "max_joint_step": d.max_joint_step,
        "max_residual": float(res.max()) if res.size else None,
        "counts": counts,
        "solve_s": round(build_s, 4),
        "data_hash": data_hash(cfg),
    }


def _build_spatial(cfg: Config, split: str, progress, arm: Kinematics, comm=None) -> Dataset:
    """:func:`build_split` for a URDF arm: box region, random walks, joint limits."""
    d = cfg.data
    home_list = home_posture(cfg, arm)
    box = Box.from_config(cfg, arm, home_list)
    rng = np.random.default_rng([d.seed, 0 if split == "train" else 1])
    x = _layout_box(cfg, split, rng, box)
    S, K = x.shape[:2]
    count = d.train_points if split == "train" else d.test_points
    valid = (np.arange(S * K) < count).reshape(S, K)
    z = _sequence_z(rng, S, arm.r, cfg)
    zk = np.repeat(z[:, None, :], K, axis=1)
    home = torch.tensor(home_list, dtype=torch.float64)
    t0 = time.perf_counter()
    def solve(xs, zs):
        return solve_sequences(
            arm, xs, zs, home, q0_mode=d.q0_mode, tol=d.tol,
            max_iter=d.max_iter, max_joint_step=d.max_joint_step, progress=progress,
        )

    xt, zt = torch.as_tensor(x), torch.as_tensor(zk)
    sol = solve(xt, zt) if comm is None else comm.map_rows(solve, xt, zt)
    build_s = time.perf_counter() - t0
    conv, kept_all, at_lim = sol.converged_mask.numpy(), sol.kept.numpy(), sol.at_limit.numpy()
    kept = kept_all & valid
    limit = valid & ~conv & at_lim
    not_conv = valid & ~conv & ~at_lim
    flips = valid & conv & ~kept_all
    inputs = np.concatenate([x, zk], -1)[kept]
    res = sol.residual.numpy()[kept]
    region = {**config_to_dict(cfg)["data"]["region"], "center": box.center.tolist()}
    meta = _meta(
        cfg, split, home, res, build_s,
        # (newton_loop: the solver loop that built it; the two agree to rounding, so not in data_hash)
        {"arm": arm.to_dict(), "task": arm.task, "n": arm.n, "x_dim": arm.x_dim,
         "newton_loop": fast.loop_for(arm)},
        {
            "region": region,
            "paths": "random",
            "sequence_length": d.sequence_length,
            "step": d.step,
            "angle_step_deg": math.degrees(_angle_step(cfg)) if arm.task == "pose" else None,
        },
        {
            "requested": int(valid.sum()),
            "kept": int(kept.sum()),
            "dropped_not_converged": int(not_conv.sum()),
            "dropped_joint_limits": int(limit.sum()),
            "dropped_branch_jump": int(flips.sum()),
            "sequences": int(S),
        },
    )
    seq_id = np.broadcast_to(np.arange(S)[:, None], (S, K))[kept].astype(np.int64)
    return Dataset(inputs, sol.q.numpy()[kept], sol.q0.numpy()[kept], seq_id, meta)


# Keys a planar config leaves null: left out of the cache key when null, so
# planar keys (and caches) stay what they were before URDF arms existed.
_SPATIAL_KEYS = {"arm": ("urdf", "tip_link", "base_link", "task", "primary_joints"),
                 "region": ("center", "half_size", "max_angle_deg"), "data": ("angle_step_deg",)}


def data_hash(cfg: Config) -> str:
    """Cache key: everything that determines the built sets (for a URDF arm
    also the file's content, so an edited URDF rebuilds)."""
    full = config_to_dict(cfg)
    arm, data = dict(full["arm"]), dict(full["data"])
    arm.pop("masses", None)  # dynamics only, not in the sets
    if data.get("test_region") == "inside":
        del data["test_region"]  # the default keeps the key of sets (and checkpoints) made before it existed
    data["region"] = dict(data["region"])
    for section, keys in ((arm, _SPATIAL_KEYS["arm"]), (data["region"], _SPATIAL_KEYS["region"]), (data, _SPATIAL_KEYS["data"])):
        for k in keys:
            if section.get(k) is None:
                section.pop(k, None)
    if cfg.arm.urdf is not None:
        import hashlib

        arm["urdf_sha256"] = hashlib.sha256(Path(resolve_urdf(cfg.arm.urdf)).read_bytes()).hexdigest()
    return content_hash({"v": FORMAT_VERSION, "arm": arm, "data": data})


def save_dataset(ds: Dataset, path: Path) -> None:
    """Atomic write of one split (temp file + rename)."""
    arrays = dict(inputs=ds.inputs, targets=ds.targets, q0=ds.q0, sequence=ds.sequence, meta=np.array(json.dumps(ds.meta)))
    atomic_write(path, lambda f: np.savez(f, **arrays))


def load_dataset(path: Path) -> Dataset:
    """Load and check one split; raise DatasetError with one clear line.

    Any file that is not a dataset of this format gets the one message
    ``FILE: not a readable mnn-torch dataset (REASON)``, whatever numpy or
    zipfile raised; nothing in the file is unpickled.
    """
    path = Path(path)
    if not path.exists():
        raise DatasetError(f"{path}: dataset file not found")
    if path.is_dir():
        raise DatasetError(f"{path}: is a directory, expected a dataset file (e.g. {path}/train.npz)")

    def bad(reason: str) -> DatasetError:
        return DatasetError(f"{path}: not a readable mnn-torch dataset ({reason})")

    names = ("inputs", "targets", "q0", "sequence", "meta")
    try:
        loaded = np.load(path, allow_pickle=False)
    except Exception as e:  # noqa: BLE001 - numpy and zipfile raise many kinds on foreign files
        raise bad(f"not an .npz archive, or a corrupt one: {e.__class__.__name__}") from None
    if not isinstance(loaded, np.lib.npyio.NpzFile):
        raise bad("a numpy array file, not an .npz archive")
    try:
        with loaded as f:
            missing = [k for k in names if k not in f.files]
            if missing:
                raise bad(f"missing array {', '.join(missing)}")
            arrays = {k: f[k] for k in names}
    except DatasetError:
        raise
    except Exception as e:  # noqa: BLE001 - a damaged member, an object array (pickle refused), ...
        raise bad(f"corrupt archive member: {e.__class__.__name__}") from None
    try:
        meta = json.loads(str(arrays["meta"])) if arrays["meta"].shape == () else None
    except (ValueError, RecursionError):
        meta = None
    if not isinstance(meta, dict):
        raise bad("corrupt metadata")
    if meta.get("format_version") != FORMAT_VERSION:
        raise bad(f"format version {meta.get('format_version')!r} is not supported, expected {FORMAT_VERSION}")
    arm = meta.get("arm")
    if "x_dim" in meta:  # a spatial arm: sizes recorded in the metadata
        n, x_dim = meta.get("n"), meta.get("x_dim")
        if not isinstance(arm, dict) or not isinstance(n, int) or not isinstance(x_dim, int) or meta.get("task") not in ("position", "pose"):
            raise bad("corrupt metadata: arm")
        n_in = x_dim + n - (3 if meta["task"] == "position" else 6)
    else:
        lengths = arm.get("lengths") if isinstance(arm, dict) else None
        if not isinstance(lengths, list) or not lengths or not all(_is_number(v) for v in lengths):
            raise bad("corrupt metadata: arm")
        n = n_in = len(lengths)
    home = meta.get("home")
    if not isinstance(home, list) or len(home) != n or not all(_is_number(v) for v in home):
        raise bad("corrupt metadata: home")
    inp, tgt, q0, seq = arrays["inputs"], arrays["targets"], arrays["q0"], arrays["sequence"]
    for k in ("inputs", "targets", "q0"):
        if arrays[k].dtype.kind not in "fi":
            raise bad(f"'{k}' must hold numbers, got dtype {arrays[k].dtype}")
    if seq.dtype.kind not in "iu":
        raise bad(f"'sequence' must hold integer path ids, got dtype {seq.dtype}")
    K = inp.shape[0] if inp.ndim >= 1 else -1
    ok = inp.ndim == 2 and inp.shape == (K, n_in) and tgt.shape == (K, n) and q0.shape == (K, n) and seq.shape == (K,)
    if not ok:
        raise bad("inconsistent array shapes")
    for k in ("inputs", "targets", "q0"):
        if not np.isfinite(arrays[k]).all():
            raise bad(f"non-finite values in '{k}'")
    return Dataset(
        arrays["inputs"].astype(np.float64),
        arrays["targets"].astype(np.float64),
        arrays["q0"].astype(np.float64),
        arrays["sequence"].astype(np.int64),
        meta,
    )


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def default_cache_dir() -> Path:
    env = os.environ.get("MNN_CACHE")
    if env:
        return Path(env)
    return Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "mnn-torch"


def build_datasets(
    cfg: Config,
    out_dir: Optional[Path] = None,
    cache_dir: Optional[Path] = None,
    use_cache: bool = True,
    progress: Optional[Callable[[int, int], None]] = None,
    comm=None,
) -> tuple[Dataset, Dataset, bool]:
    """Build (or fetch from the cache) the train and test splits.

    Returns (train, test, from_cache). Writes ``out_dir/train.npz`` and
    ``out_dir/test.npz`` when ``out_dir`` is given. The cache is keyed by the
    content of the arm and data sections, so any change rebuilds.

    ``comm`` (:class:`mnn_torch.train.distributed.Comm`): every rank calls this; a
    build is shared by the ranks (all build unless every one finds the
    cache), local rank 0 of each machine writes the cache, rank 0 ``out_dir``.
    """
    key = data_hash(cfg)
    cdir = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    entry = cdir / "datasets" / key
    from_cache = False
    train = test = None
    if use_cache and (entry / "train.npz").exists() and (entry / "test.npz").exists():
        try:
            train, test = load_dataset(entry / "train.npz"), load_dataset(entry / "test.npz")
            from_cache = True
        except DatasetError:
            train = test = None  # a damaged cache entry is rebuilt
    if comm is not None and not comm.all(train is not None):
        train = test = None
        from_cache = False
    if train is None:
        train = build_split(cfg, "train", progress, comm)
        test = build_split(cfg, "test", progress, comm)
        _check_disjoint(train, test)
        if use_cache and (comm is None or comm.local_rank == 0):
            try:
                save_dataset(train, entry / "train.npz")
                save_dataset(test, entry / "test.npz")
            except OSError:
                pass  # a read-only cache is not an error
    if out_dir is not None and (comm is None or comm.rank == 0):
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        if from_cache:
            for name in ("train.npz", "test.npz"):
                with open(entry / name, "rb") as src:
                    atomic_write(out / name, lambda f: shutil.copyfileobj(src, f))
        else:
            save_dataset(train, out / "train.npz")
            save_dataset(test, out / "test.npz")
    return train, test, from_cache


def _check_disjoint(train: Dataset, test: Dataset) -> None:
    """Record the smallest train-test distance in (x, z); a shared point is removed from test."""
    a = train.inputs
    b = test.inputs
    if len(a) * len(b) > 10**8:  # large sets: exact nearest neighbours by k-d tree
        from scipy.spatial import cKDTree

        dmin = cKDTree(a).query(b, k=1)[0] if len(b) else np.zeros(0)
    else:
        dmin = np.full(len(b), np.inf)
        for i in range(0, len(b), 256):
            d = np.linalg.norm(b[i : i + 256, None, :] - a[None, :, :], axis=-1)
            dmin[i : i + 256] = d.min(1) if len(a) else np.inf
    shared = dmin == 0
    if shared.any():
        keep = ~shared
        test.inputs, test.targets, test.q0, test.sequence = (
            test.inputs[keep], test.targets[keep], test.q0[keep], test.sequence[keep]
        )
        test.meta["counts"]["dropped_shared_with_train"] = int(shared.sum())
        test.meta["counts"]["kept"] = int(keep.sum())
    test.meta["min_distance_to_train"] = float(dmin[~shared].min()) if (~shared).any() else None
