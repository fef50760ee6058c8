"""The peer the benches run beside ours: TRAC-IK through ``pytracik`` (the ``peers`` extra) with its
defaults, its chain checked against ours (:func:`tracik_chain`), and one call of it per target
(:func:`tracik_run`)."""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np
import torch

from .common import fractions, median, seed_rows, workspace_solved

#: TRAC-IK's settings: its defaults (5 ms timeout, epsilon 1e-5).
TRACIK_TIMEOUT_S = 0.005
TRACIK_EPSILON = 1e-5
TRACIK_SKIPPED = "pytracik is not installed (pip install 'mnn-torch[peers]')"


class FdToStderr:
    """fd 1 to fd 2 while inside (pytracik's KDL parser prints a warning on C stdout, which
    would break `mnn bench --json`); C stdio is flushed on both edges."""

    def __enter__(self):
        import ctypes
        import sys

        try:
            self._libc = ctypes.CDLL(None)
        except OSError:
            self._libc = None
        sys.stdout.flush()
        self._flush()
        try:
            self._saved = os.dup(1)
            os.dup2(2, 1)
        except OSError:
            self._saved = None
        return self

    def _flush(self):
        if self._libc is not None:
            self._libc.fflush(None)

    def __exit__(self, *exc):
        self._flush()
        if self._saved is not None:
            os.dup2(self._saved, 1)
            os.close(self._saved)
        return False


def tracik_available() -> bool:
    """Whether TRAC-IK's Python bindings (the optional ``pytracik`` package and its ``trac_ik``) import."""
    try:
        import pytracik  # noqa: F401
        import trac_ik  # noqa: F401
    except ImportError:
        return False
    return True


def tracik_solver(mode: str, urdf: Path, base: str, tip: str):
    from trac_ik import TracIK

    with FdToStderr():
        return TracIK(base, tip, str(urdf), TRACIK_TIMEOUT_S, TRACIK_EPSILON, mode)


def tracik_chain(tk, arm, postures: np.ndarray) -> dict:
    """TRAC-IK's chain against ours: joint count, limits and FK on ``postures``."""
    lo, hi = (t.numpy() for t in arm.joint_limits())
    out = {"joints": int(tk.dof), "our_joints": int(arm.n)}
    if tk.dof != arm.n:
        out.update(same_joints=False, fk_agrees=False, note=f"TRAC-IK's chain has {tk.dof} joints, ours {arm.n}")
        return out
    tlo, thi = tk.joint_limits
    with np.errstate(invalid="ignore"):  # (an unlimited joint: inf on both sides is the same limit)
        gap = [np.where(np.asarray(a) == np.asarray(c), 0.0, np.abs(np.asarray(a) - np.asarray(c))) for a, c in ((tlo, lo), (thi, hi))]
    lim = float(max(np.nan_to_num(g, nan=np.inf).max() for g in gap))
    fk = 0.0
    for q in postures:
        p, R = tk.fk(np.ascontiguousarray(q))
        x = arm.fk(torch.as_tensor(q)).numpy()
        fk = max(fk, float(np.abs(p - x[:3]).max()), float(np.abs(R[:, 0] - x[3:6]).max()), float(np.abs(R[:, 1] - x[6:9]).max()))
    # KDL keeps the URDF's limits in single precision (1.7628 -> 1.76279998): equal to 1e-6
    out.update(same_joints=True, limits_max_diff=lim, same_limits=lim <= 1e-6, fk_postures=int(len(postures)),
               fk_max_diff=fk, fk_agrees=fk <= 1e-9)
    if not out["fk_agrees"]:
        out["note"] = f"TRAC-IK's FK differs from ours by {fk:.3g} (> 1e-9): its answers are checked with our FK"
    return out


def tracik_run(tk, arm, x: np.ndarray, seed: np.ndarray) -> tuple[dict, np.ndarray]:
    """One TRAC-IK call per target (q or None); NaN rows where it found nothing."""
    from mnn_torch.kinematics.rotations import code_rotation

    N = len(x)
    seeds = np.ascontiguousarray(seed_rows(seed, N))
    P = np.ascontiguousarray(x[:, :3])
    R = code_rotation(torch.as_tensor(x)).numpy()
    q = np.full((N, arm.n), np.nan)
    tk.ik(P[0], R[0], seeds[0])  # warm-up
    ms = np.empty(N)
    for i in range(N):
        t0 = time.perf_counter()
        r = tk.ik(P[i], R[i], seeds[i])
        ms[i] = 1e3 * (time.perf_counter() - t0)
        if r is not None:
            q[i] = r
    dt = float(ms.sum()) / 1e3
    found = np.isfinite(q).all(-1)
    ok5 = workspace_solved(arm, q, x, TRACIK_EPSILON)
    return {
        "targets": N,
        "found": float(found.mean()),
        "solved": float(workspace_solved(arm, q, x).mean()),
        "solved_at": fractions(arm, q, x),
        "loop_s": dt,
        "solves_per_s": N / dt,
        "one_call": {"calls": N, "p50_ms": float(np.percentile(ms, 50)), "p99_ms": float(np.percentile(ms, 99)),
                     "mean_ms": float(ms.mean())},
        "displacement_median": median(np.linalg.norm(q - seeds, axis=-1)[ok5]),
    }, q
