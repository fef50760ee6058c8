"""What the sections of `mnn bench` share: where the repository's presets are, the problem sizes
of the planar and spatial sections, the machine a run is on, timing, the paper config and its
in-process training, and the one check of an answer whoever gave it (:func:`workspace_solved`)
with the summaries of the figures built on it."""

from __future__ import annotations

import os
import platform
import tempfile
import time
from pathlib import Path
from typing import Callable, Optional

import numpy as np
import torch

from mnn_torch.config import Config, config_from_dict, load_config

#: Problem sizes of a full run and of ``quick``.
SIZES = {
    "full": {"recurrence_k": (1000, 10000), "targets": 100_000, "latency_calls": 20_000, "train_iter": 300,
             "train_points": None, "test_points": None, "ddp_points": 200_000, "ddp_iter": 3, "ddp_repeats": 200,
             "spatial_train_points": 4000, "spatial_train_iter": 300},
    "quick": {"recurrence_k": (100, 1000), "targets": 2_000, "latency_calls": 2_000, "train_iter": 10,
              "train_points": 60, "test_points": 30, "ddp_points": 200, "ddp_iter": 2, "ddp_repeats": 20,
              "spatial_train_points": 200, "spatial_train_iter": 10},
}

#: The repository's presets (this file is cli/bench/common.py in the checkout).
REPO_PAPER = Path(__file__).resolve().parents[2] / "configs" / "paper.yaml"
REPO_PANDA_POSE = Path(__file__).resolve().parents[2] / "configs" / "panda-pose.yaml"
REPO_PANDA_WORKSPACE = REPO_PAPER.parent / "panda-workspace.yaml"


def machine_info() -> dict:
    """Cores, CPU model, torch/numpy/python versions and torch's thread count."""
    cpu = platform.processor() or ""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    try:
        usable = len(os.sched_getaffinity(0))
    except AttributeError:
        usable = os.cpu_count()
    try:  # other load on the machine makes every timing here slower
        load = round(os.getloadavg()[0], 2)
    except (AttributeError, OSError):
        load = None
    return {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "cores_usable": usable,
        "torch_threads": torch.get_num_threads(),
        "torch_interop_threads": torch.get_num_interop_threads(),
        "torch": torch.__version__,
        "numpy": np.__version__,
        "python": platform.python_version(),
        "platform": platform.platform(),
        "load_average_1m": load,
    }


def paper_config() -> tuple[Config, str]:
    """The repository's configs/paper.yaml when present, else the config defaults
    (which are the paper's E1 setup). Returns (config, where it came from)."""
    if REPO_PAPER.exists():
        return load_config(REPO_PAPER), str(REPO_PAPER)
    return config_from_dict({"name": "paper"}), "mnn_torch.config defaults (paper E1)"


def timeit(fn: Callable[[], object], repeats: int) -> float:
    """Median wall time of ``repeats`` calls (seconds), after one warm-up call."""
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def train_model(cfg: Config, train_ds, test_ds, iterations: int):
    from mnn_torch.config import config_to_dict
    from mnn_torch.train.trainer import train

    d = config_to_dict(cfg)
    d["train"].update(optimizer="goldstein", max_iter=iterations, dtype="float64",
                      checkpoint_every=max(iterations, 1), patience=max(iterations, 1), time_limit_s=None)
    d["train"]["goldstein"]["direction"] = "lbfgs"
    d["train"]["adam"].update(batch_points=None, epochs_per_iteration=1)
    tcfg = config_from_dict(d)
    with tempfile.TemporaryDirectory() as tmp:
        result = train(tcfg, train_ds, test_ds, tmp, make_plot=False)
    return result.model.eval(), {"source": f"trained in-process: {iterations} Goldstein (L-BFGS direction) iterations",
                                 "sse": result.summary["sse"], "sset": result.summary["sset"],
                                 "train_s": result.summary["wall_s"]}


# ------------------------------------------ the check of an answer, the summaries of the figures
#: The pose tolerances every solved fraction of the workspace section is given at (position m and
#: orientation rad both, inside the joint limits): 1e-10 is the exact solve; TRAC-IK stops at its
#: epsilon (1e-5 by default), so 1e-6 and 1e-5 are reported for everyone too.
WORKSPACE_TOLS = (1e-10, 1e-6, 1e-5)


def tol_key(tol: float) -> str:
    return f"{tol:.0e}"  # "1e-10", "1e-06", "1e-05"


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


def fractions(arm, q, x) -> dict:
    """{tol key: solved fraction} at every :data:`WORKSPACE_TOLS`."""
    return {tol_key(t): float(workspace_solved(arm, q, x, t).mean()) if len(x) else None for t in WORKSPACE_TOLS}


def median(v) -> Optional[float]:
    v = np.asarray(v, dtype=np.float64)
    return float(np.median(v)) if v.size else None


def p95(v) -> Optional[float]:
    v = np.asarray(v, dtype=np.float64)
    return float(np.percentile(v, 95)) if v.size else None


def ratio(a, b) -> Optional[float]:
    return a / b if a is not None and b not in (None, 0) else None


def seed_rows(seed: np.ndarray, n: int) -> np.ndarray:
    """(n, joints): one seed per target (a single seed repeated)."""
    return np.ascontiguousarray(np.broadcast_to(seed, (n, seed.shape[-1])) if seed.ndim == 1 else seed)


def one_call_latency(ik, x: np.ndarray, seeds: np.ndarray, tol: float = 1e-10, **kw) -> dict:
    """``ik.solve(x[i], seed=seeds[i], refine=True, **kw)`` one target per call on one thread (torch
    and numba), after one untimed call: p50, p99 and mean milliseconds per call, and the calls."""
    from mnn_torch.solve.fast import one_thread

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
