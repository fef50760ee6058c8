"""Building the training and test sets of paper section 4 (E1): the layout of the paths,
the constrained IK of every point, the build of a split and the cached datasets.

Training and test sets of paper section 4 (E1): regions, paths, the build,
and the file format.

The targets are solved, not sampled: task-space points (x1, x2) are laid out
along ordered paths that span the chosen region evenly, each sequence gets a
value of z (0, the optimum, or a value from ``z_range``), and the constrained
IK solver (:func:`mnn_torch.solve.newton.solve_sequences`) finds q with
F(q; q0) = (x, z). Points that do not converge, or that would flip the IK
branch, are dropped and counted, never kept.
"""

from __future__ import annotations

import math
import shutil
import time
from pathlib import Path
from typing import TYPE_CHECKING, Callable, Optional, cast

import numpy as np
import torch

from ..config import Config, config_to_dict, content_hash, resolve_urdf
from ..io import atomic_write
from ..kinematics.arms import make_arm
from ..kinematics.base import Kinematics
from ..kinematics.criteria import DEFAULT_CRITERIA, criterion_names, criterion_record
from ..kinematics.rotations import pose_code
from ..solve import fast
from ..solve.newton import PathSolution, solve_extended, solve_sequences
from ..solve.selfmotion import trace_best

from .paths import box_paths, random_paths, raster_path
from .regions import Box, OutsideBand, Reach, Sector, default_home, home_posture, uniform_postures
from .store import FORMAT_VERSION, Dataset, DatasetError, default_cache_dir, load_dataset, save_dataset

if TYPE_CHECKING:
    from ..kinematics.chain import SerialChain
    from ..kinematics.planar import PlanarArm

__all__ = ["build_split", "build_datasets", "data_hash"]


def _sequence_z(rng: np.random.Generator, sequences: int, r: int, cfg: Config) -> np.ndarray:
    d = cfg.data
    zero = rng.uniform(size=sequences) < d.z_zero_fraction
    z = rng.uniform(d.z_range[0], d.z_range[1], (sequences, r))
    z[zero] = 0.0
    return z


def _layout(cfg: Config, split: str, rng: np.random.Generator) -> list:
    """List of (K_s, 2) point arrays, one per sequence."""
    d = cfg.data
    sector: Sector | OutsideBand = Sector.from_config(cfg)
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
        path = raster_path(cast(Sector, sector), n_raster)  # rasters are train-only, the band test-only
        seqs += [path[i : i + L] for i in range(0, n_raster, L)]
    if n_random:
        S = math.ceil(n_random / L)
        walks = random_paths(sector, rng, S, L, d.step, turn)
        flat = walks.reshape(-1, 2)[:n_random]
        seqs += [flat[i : i + L] for i in range(0, n_random, L)]
    return seqs


def _angle_step(cfg: Config) -> float:
    """Rotation per point of the pose paths (rad): data.angle_step_deg, else
    max_angle_deg * step / max(half_size)."""
    d, r = cfg.data, cfg.data.region
    if d.angle_step_deg is not None:
        return math.radians(d.angle_step_deg)
    # a pose box: both set (RegionConfig.check)
    return math.radians(cast(float, r.max_angle_deg)) * d.step / max(cast("list[float]", r.half_size))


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
        if cfg.data.region.kind == "seeded":
            return _build_seeded(cfg, split, progress, arm, comm)
        return _build_spatial(cfg, split, progress, arm, comm)
    return _build_planar(cfg, split, progress, arm, comm)


def _padded_paths(seqs: list) -> tuple[np.ndarray, np.ndarray]:
    """The sequences of (K_s, 2) points as x (S, K, 2), each padded with its last point to the
    longest K, and the (S, K) mask of the points given."""
    S = len(seqs)
    K = max(len(s) for s in seqs)
    x = np.zeros((S, K, 2))
    valid = np.zeros((S, K), dtype=bool)
    for i, s in enumerate(seqs):
        x[i, : len(s)] = s
        x[i, len(s) :] = s[-1]
        valid[i, : len(s)] = True
    return x, valid


def _build_planar(cfg: Config, split: str, progress, arm: Kinematics, comm=None) -> Dataset:
    """:func:`build_split` for the planar arm: sector region, raster and random paths."""
    d = cfg.data
    sector = Sector.from_config(cfg)
    # Independent streams per split so the test set never reuses training draws.
    rng = np.random.default_rng([d.seed, 0 if split == "train" else 1])
    x, valid = _padded_paths(_layout(cfg, split, rng))
    S, K = valid.shape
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
        {"arm": {"lengths": list(cast("PlanarArm", arm).lengths), "weights": list(cast("PlanarArm", arm).weights)}},  # task planar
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
    traced = _traces_starts(arm)
    xt, zt = torch.as_tensor(x), torch.as_tensor(zk)
    sol = _solve_box_paths(arm, xt, zt, home, d, progress, comm, traced)
    build_s = time.perf_counter() - t0
    conv, kept_all, at_lim = sol.converged_mask.numpy(), sol.kept.numpy(), sol.at_limit.numpy()
    not_min = _not_minimum(arm, sol.q.reshape(-1, arm.n), sol.q0.reshape(-1, arm.n), xt.reshape(-1, arm.x_dim),
                           (kept_all & valid).reshape(-1)).reshape(S, K)
    kept_all = kept_all & ~not_min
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
            **({"starts": "self_motion_best_" + ("point" if d.q0_mode == "fixed" else "path")} if traced else {}),
        },
        {
            "requested": int(valid.sum()),
            "kept": int(kept.sum()),
            "dropped_not_converged": int(not_conv.sum()),
            "dropped_joint_limits": int(limit.sum()),
            "dropped_branch_jump": int((flips & ~not_min).sum()),
            **({"dropped_not_minimum": int((not_min & valid).sum())} if cast("SerialChain", arm).criteria != DEFAULT_CRITERIA else {}),  # a URDF arm
            "sequences": int(S),
        },
    )
    seq_id = np.broadcast_to(np.arange(S)[:, None], (S, K))[kept].astype(np.int64)
    return Dataset(inputs, sol.q.numpy()[kept], sol.q0.numpy()[kept], seq_id, meta)


def _solve_box_paths(arm: Kinematics, xt: torch.Tensor, zt: torch.Tensor, home: torch.Tensor, d, progress, comm,
                     traced: bool) -> PathSolution:
    """The paths xt (S, K, x_dim), zt (S, K, r) of a box set solved (the rows shared by ``comm``'s
    ranks): by continuation along each path from home, or with ``traced`` from the best point of phi
    on the self-motion manifold (q0 fixed: every point its own, :func:`_solve_traced_points`)."""
    def solve(xs, zs):
        starts = None
        if traced and d.q0_mode == "fixed":
            return _solve_traced_points(arm, xs, zs, home, d, progress)
        if traced:  # each path from the best point of phi on its first target's self-motion manifold
            h = home.to(xs).expand(len(xs), arm.n)
            starts = trace_best(arm, xs[:, 0], h, h).q
        return solve_sequences(
            arm, xs, zs, home, q0_mode=d.q0_mode, tol=d.tol,
            max_iter=d.max_iter, max_joint_step=d.max_joint_step, progress=progress, starts=starts,
        )

    return solve(xt, zt) if comm is None else comm.map_rows(solve, xt, zt)


def _traces_starts(arm: Kinematics) -> bool:
    """Whether a box set starts Newton from :func:`~mnn_torch.solve.selfmotion.trace_best` (the
    best point of phi along the target's self-motion manifold) instead of from home: for a
    criterion other than the displacement (whose stationary point nearest home need not be its
    best: manipulability has several along a manifold) on an arm with one redundant degree.
    With q0 fixed the map is static and every point is solved from its own trace (continuation
    along a path kept a third of the Panda preset's points off their best stationary point);
    with q0 = previous only each path's first point is, the rest by continuation."""
    return _beyond_displacement([c for c, _ in getattr(arm, "criteria", ())]) and arm.r == 1


def _beyond_displacement(names) -> bool:
    """Whether ``arm.criterion`` (None, a name or a list of names) holds a criterion other than
    the displacement: the one test of :func:`_traces_starts` and of the cache key's mark."""
    return any(c != "displacement" for c in criterion_names(names))


def _solve_traced_points(arm: Kinematics, x: torch.Tensor, z: torch.Tensor, home: torch.Tensor, d, progress) -> PathSolution:
    """Every point of the paths x (S, K, x_dim), z (S, K, r) on its own: Newton on F (q0 = home)
    from the best sample of phi along its self-motion manifold. A point is kept where it converged
    (no jump rule: the points do not depend on each other)."""
    S, K = x.shape[:2]
    flat = x.reshape(S * K, -1)
    h = home.to(x).expand(S * K, arm.n)
    starts = trace_best(arm, flat, h, h).q
    sol = solve_extended(arm, flat, starts, q0=h, z=z.reshape(S * K, -1), tol=d.tol, max_iter=d.max_iter)
    if progress is not None:
        progress(K, K)
    shape = (S, K)
    return PathSolution(q=sol.q.reshape(*shape, arm.n), q0=h.reshape(*shape, arm.n), residual=sol.residual.reshape(shape),
                        iterations=sol.iterations.reshape(shape), converged_mask=sol.converged.reshape(shape),
                        kept=sol.converged.reshape(shape), at_limit=sol.at_limit.reshape(shape))


def _not_minimum(arm: Kinematics, q: torch.Tensor, q0: torch.Tensor, x: torch.Tensor, rows: np.ndarray) -> np.ndarray:
    """(R,) bool: the rows (a mask) whose solution is a stationary point of phi on the self-motion
    manifold but not a minimum of it (:func:`mnn_torch.solve.pose.optimum_kind` -1), for a criterion
    other than the displacement (g = 0 holds at maxima too: for manipulability, the postures of
    least manipulability); all False for the displacement (its sets keep what they were)."""
    out = np.zeros(len(rows), dtype=bool)
    if getattr(arm, "criteria", DEFAULT_CRITERIA) == DEFAULT_CRITERIA or not rows.any():
        return out
    from ..solve.pose import optimum_kind

    idx = np.nonzero(rows)[0]
    t = torch.as_tensor(idx)
    out[idx] = (optimum_kind(arm, q[t], q0[t], x[t]) == -1).numpy()
    return out


def _build_seeded(cfg: Config, split: str, progress, arm: Kinematics, comm=None) -> Dataset:
    """:func:`build_split` for a seeded region: a seed uniform inside the joint limits per point,
    the target within the reach of the seed's pose, q the constrained optimum with q0 = seed
    reached from the seed (damped Newton, each step clipped to 0.5 rad). Every point is its own
    sequence (inputs (x, z), q0 the seed). A point whose solution does not converge inside
    the limits, or moves a joint more than ``data.max_joint_step`` from the seed (another
    branch of the self-motion manifold), is dropped and counted."""
    d = cfg.data
    reach = Reach.from_config(cfg)
    count = d.train_points if split == "train" else d.test_points
    rng = np.random.default_rng([d.seed, 0 if split == "train" else 1])
    seeds = uniform_postures(arm, rng, count)
    x = reach.sample(rng, arm.fk(torch.as_tensor(seeds)).numpy())
    z = _sequence_z(rng, count, arm.r, cfg)
    home = torch.tensor(home_posture(cfg, arm), dtype=torch.float64)
    t0 = time.perf_counter()

    def solve(xs, zs, ss):
        sol = solve_extended(arm, xs, ss, q0=ss, z=zs, tol=d.tol, max_iter=d.max_iter)
        if progress is not None:
            progress(1, 1)
        return sol

    xt, zt, st = torch.as_tensor(x), torch.as_tensor(z), torch.as_tensor(seeds)
    sol = solve(xt, zt, st) if comm is None else comm.map_rows(solve, xt, zt, st)
    build_s = time.perf_counter() - t0
    conv, at_lim = sol.converged.numpy(), sol.at_limit.numpy()
    jump = np.abs(sol.q.numpy() - seeds).max(1) > d.max_joint_step
    not_min = _not_minimum(arm, sol.q, st, xt, conv & ~jump)
    kept = conv & ~jump & ~not_min
    res = sol.residual.numpy()[kept]
    meta = _meta(
        cfg, split, home, res, build_s,
        {"arm": arm.to_dict(), "task": arm.task, "n": arm.n, "x_dim": arm.x_dim, "newton_loop": fast.loop_for(arm)},
        {"region": dict(config_to_dict(cfg)["data"]["region"]), "paths": "seeded", "sequence_length": 1},
        {
            "requested": int(count),
            "kept": int(kept.sum()),
            "dropped_not_converged": int((~conv & ~at_lim).sum()),
            "dropped_joint_limits": int((~conv & at_lim).sum()),
            "dropped_branch_jump": int((conv & jump).sum()),
            **({"dropped_not_minimum": int(not_min.sum())} if cast("SerialChain", arm).criteria != DEFAULT_CRITERIA else {}),  # a URDF arm
            "sequences": int(kept.sum()),
        },
    )
    meta["q0_mode"] = "seed"
    inputs = np.concatenate([x, z], -1)[kept]
    return Dataset(inputs, sol.q.numpy()[kept], seeds[kept], np.arange(int(kept.sum()), dtype=np.int64), meta)


# Keys a planar config leaves null: left out of the cache key when null, so
# planar keys (and caches) stay what they were before URDF arms existed.
_SPATIAL_KEYS = {"arm": ("urdf", "tip_link", "base_link", "task", "primary_joints", "criterion", "criterion_weights"),
                 "region": ("center", "half_size", "max_angle_deg", "reach_m", "reach_deg"), "data": ("angle_step_deg",)}


def data_hash(cfg: Config) -> str:
    """Cache key: everything that determines the built sets (for a URDF arm
    also the file's content, so an edited URDF rebuilds)."""
    full = config_to_dict(cfg)
    arm, data = dict(full["arm"]), dict(full["data"])
    arm.pop("masses", None)  # dynamics only, not in the sets
    arm.pop("collision", None)  # checked on the answers, not in the sets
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
    if _beyond_displacement(arm.get("criterion")):
        data["starts"] = "self_motion_best"  # the sets of such criteria start there (r = 1; _traces_starts)
    data.update(criterion_record(arm.get("criterion")))  # e.g. the joint-limit soft minimum's p
    return content_hash({"v": FORMAT_VERSION, "arm": arm, "data": data})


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
    assert test is not None  # loaded, reset and built together with train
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
