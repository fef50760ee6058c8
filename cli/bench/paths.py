"""`mnn bench --paths`: smooth pose paths across the workspace solved as joint trajectories,
ours (:meth:`mnn_torch.runtime.network_ik.NetworkIK.solve_path`) beside TRAC-IK Distance seeded with
the answer at the point before (the classic way), on the same paths in one run.

Each path is the FK of a joint-space cubic spline through random knots inside the limits
(:data:`MARGIN` rad away), resampled so that no joint moves more than :data:`STEP` rad
between points: a continuous solution from its first posture exists by construction (the
spline itself, the reference). A flip is a point where a joint moves more than the path's
bound (:func:`mnn_torch.runtime.path.step_bound`, the same for both) or where no answer came.
"""

from __future__ import annotations

import time
from typing import Callable, Optional

import numpy as np
import torch
from scipy.interpolate import CubicSpline

from mnn_torch.runtime.path import joint_motion

from .common import workspace_solved
from .peers import TRACIK_EPSILON, TRACIK_SKIPPED, tracik_available, tracik_solver


#: Paths per run and knots per path (full, quick).
SIZES = {"full": {"paths": 200, "knots": 3}, "quick": {"paths": 2, "knots": 2}}
#: Largest joint move between successive points of the generating spline (rad).
STEP = 0.02
#: The splines' distance from the joint limits (rad).
MARGIN = 0.15


def random_paths(arm, rng: np.random.Generator, count: int, knots: int = 3, step: float = STEP) -> list:
    """``count`` joint-space paths (T, n), each a spline through ``knots`` postures uniform inside
    the limits less :data:`MARGIN`, resampled to ``step`` rad per point (the largest joint move)."""
    lo, hi = (t.numpy() for t in arm.joint_limits())
    a, b = lo + MARGIN, hi - MARGIN
    out = []
    for _ in range(count):
        K = a + (b - a) * rng.random((knots, arm.n))
        dense = np.clip(CubicSpline(np.arange(knots), K)(np.linspace(0, knots - 1, 5000 * knots)), a, b)
        s = np.concatenate([[0.0], np.cumsum(np.abs(np.diff(dense, axis=0)).max(1))])
        # (linear in the max-norm arc length: no step longer than its share of the arc)
        at = np.linspace(0, s[-1], int(np.ceil(s[-1] / step)) + 1)
        out.append(np.stack([np.interp(at, s, dense[:, j]) for j in range(arm.n)], axis=1))
    return out


def _tracik_path(tk, arm, x: np.ndarray, seed: np.ndarray, bound: float) -> dict:
    """TRAC-IK point by point, each seeded by the last answer (the seed before a point without
    one): the flips are the steps over the bound and the points without an answer; ``inexact``
    counts the answers off by more than TRAC-IK's own epsilon (1e-5, kept in the trajectory)."""
    from mnn_torch.kinematics.rotations import code_rotation

    P, R = np.ascontiguousarray(x[:, :3]), code_rotation(torch.as_tensor(x)).numpy()
    q = np.full((len(x), arm.n), np.nan)
    last = np.ascontiguousarray(seed)
    t0 = time.perf_counter()
    for t in range(len(x)):
        r = tk.ik(P[t], R[t], last)
        if r is not None:
            q[t] = r
            last = np.ascontiguousarray(r)
    dt = time.perf_counter() - t0
    found = np.isfinite(q).all(-1)
    held = q.copy()
    prev = seed
    for t in range(len(x)):  # (a point without an answer holds the posture before)
        if not found[t]:
            held[t] = prev
        prev = held[t]
    steps = np.abs(np.diff(np.concatenate([seed[None], held]), axis=0)).max(-1)
    flips = int((steps[1:] > bound).sum() + (~found[1:]).sum())
    inexact = int((found & ~workspace_solved(arm, q, x, TRACIK_EPSILON)).sum())
    return {"s": dt, "flips": flips, "misses": int((~found).sum()), "inexact": inexact, "motion": joint_motion(held, seed)}


def bench_paths(ik, quick: bool = False, seed: int = 0, tracik: bool = True,
                say: Optional[Callable[[str], None]] = None) -> dict:
    """Ours and TRAC-IK Distance on :data:`SIZES`' random paths (module docstring), collision
    checking off whatever the checkpoint's config says (TRAC-IK checks none)."""
    say = say or (lambda name: None)
    size = SIZES["quick" if quick else "full"]
    ik = ik.unchecked()
    arm = ik.arm
    paths = random_paths(arm, np.random.default_rng(seed), size["paths"], size["knots"])
    xs = [arm.fk(torch.as_tensor(P)).numpy() for P in paths]
    say(f"paths: ours on {len(paths)} paths")
    ik.solve_path(xs[0][:3], seed=paths[0][0], max_joint_step=1e-6)  # (the kernels, alternatives too, compiled first)
    ours, t_ours = [], 0.0
    for P, x in zip(paths, xs):
        t0 = time.perf_counter()
        r = ik.solve_path(x, seed=P[0])
        t_ours += time.perf_counter() - t0
        ours.append(r)
    points = int(sum(len(x) for x in xs))
    exact = int(sum(workspace_solved(arm, r.q.numpy(), x, 1e-10).sum() for r, x in zip(ours, xs)))
    reasons: dict = {}
    for r in ours:
        for b in r.breaks:
            reasons[b.reason] = reasons.get(b.reason, 0) + 1
    out = {
        "paths": len(paths), "points": points, "step_rad": STEP, "margin_rad": MARGIN, "knots": size["knots"],
        "points_per_path_median": float(np.median([len(x) for x in xs])),
        "bound_median_rad": float(np.median([r.max_joint_step for r in ours])),
        "reference_motion_median": float(np.median([joint_motion(P, P[0]) for P in paths])),
        "ours": {
            "continuous": int(sum(r.continuous for r in ours)),
            "continuous_or_alternative": int(sum(r.continuous or bool(r.alternatives) for r in ours)),
            "breaks": int(sum(len(r.breaks) for r in ours)), "break_reasons": reasons,
            "paths_with_breaks": int(sum(not r.continuous for r in ours)),
            "motion_median": float(np.median([r.motion for r in ours])),
            "exact_points": exact,
            "us_per_point": 1e6 * t_ours / points,
        },
    }
    if not tracik or not tracik_available():
        out["trac_ik"] = {"skipped": TRACIK_SKIPPED if tracik else "not requested"}
        return out
    say("paths: TRAC-IK Distance")
    tk = tracik_solver("Distance", arm.model.urdf, arm.model.base_link, arm.model.tip_link)
    runs = [_tracik_path(tk, arm, x, P[0], r.max_joint_step) for P, x, r in zip(paths, xs, ours)]
    t_tk = sum(t["s"] for t in runs)
    out["trac_ik"] = {
        "mode": "Distance", "continuous": int(sum(t["flips"] == 0 for t in runs)),
        "flips": int(sum(t["flips"] for t in runs)), "misses": int(sum(t["misses"] for t in runs)),
        "inexact": int(sum(t["inexact"] for t in runs)),
        "motion_median": float(np.median([t["motion"] for t in runs])), "us_per_point": 1e6 * t_tk / points,
    }
    out["ours_vs_tracik_rate"] = (t_tk / t_ours) if t_ours > 0 else None
    return out


def paths_figures(p: dict) -> dict:
    """The headline figures of a :func:`bench_paths` result, flat (``paths_*``)."""
    o, t = p["ours"], p.get("trac_ik", {})
    out = {"paths_count": p["paths"], "paths_continuous": o["continuous"],
           "paths_continuous_or_alternative": o["continuous_or_alternative"], "paths_breaks": o["breaks"],
           "paths_us_per_point": o["us_per_point"]}
    if "skipped" not in t:
        out.update(paths_tracik_distance_continuous=t["continuous"], paths_tracik_distance_flips=t["flips"],
                   paths_tracik_distance_us_per_point=t["us_per_point"], paths_vs_tracik_rate=p["ours_vs_tracik_rate"])
    return out
