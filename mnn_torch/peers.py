"""The peers the benches run beside ours: TRAC-IK through ``pytracik`` (the ``peers`` extra)
with its defaults, the one check of an answer, whoever gave it (:func:`workspace_solved`), and
the one-call timing of ours (:func:`one_call_latency`)."""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np
import torch

__all__ = ["TRACIK_TIMEOUT_S", "TRACIK_EPSILON", "TRACIK_SKIPPED", "workspace_solved", "FdToStderr", "tracik_available",
           "tracik_solver", "one_call_latency"]

#: TRAC-IK's settings: its defaults (5 ms timeout, epsilon 1e-5).
TRACIK_TIMEOUT_S = 0.005
TRACIK_EPSILON = 1e-5
TRACIK_SKIPPED = "pytracik is not installed (pip install 'mnn-torch[peers]')"


def workspace_solved(arm, q, x, tol: float = 1e-10) -> np.ndarray:
    """(B,) bool: q (B, n) reaches the pose x (B, 9) to ``tol`` in position (m) and orientation (rad)
    inside the joint limits, by the arm's FK (:meth:`task_errors`), whatever the solver said.
    A row of NaN (no answer) is not solved."""
    q = torch.as_tensor(np.asarray(q, dtype=np.float64))
    x = torch.as_tensor(np.asarray(x, dtype=np.float64))
    e = arm.task_errors(q, x)
    ok = (e["position"] <= tol) & arm.within_limits(q)
    if "orientation" in e:
        ok = ok & (e["orientation"] <= tol)
    return ok.numpy()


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


def one_call_latency(ik, x: np.ndarray, seeds: np.ndarray, tol: float = 1e-10, **kw) -> dict:
    """``ik.solve(x[i], seed=seeds[i], refine=True, **kw)`` one target per call on one thread (torch
    and numba), after one untimed call: p50, p99 and mean milliseconds per call, and the calls."""
    from .solve.fast import one_thread

    ms = np.empty(len(x))
    with one_thread():
        if len(x):
            ik.solve(x[0], seed=seeds[0], refine=True, tol=tol, **kw)
        for i in range(len(x)):
            t0 = time.perf_counter()
            ik.solve(x[i], seed=seeds[i], refine=True, tol=tol, **kw)
            ms[i] = 1e3 * (time.perf_counter() - t0)
    if not len(x):
        return {"calls": 0, "p50_ms": None, "p99_ms": None, "mean_ms": None}
    return {"calls": int(len(x)), "p50_ms": float(np.percentile(ms, 50)), "p99_ms": float(np.percentile(ms, 99)),
            "mean_ms": float(ms.mean())}
