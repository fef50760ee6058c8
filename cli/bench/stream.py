"""One control-tick call on one thread: the seeded network + Newton along a path of poses, the
network alone, and TRAC-IK Speed from the previous answer (the workspace section's ``stream``)."""

from __future__ import annotations

import time

import numpy as np
import torch

from .common import ratio
from .peers import TRACIK_EPSILON, TRACIK_TIMEOUT_S, tracik_available, tracik_solver


def bench_stream(ik, calls: int = 5000, seed: int = 0) -> dict:
    """One control-tick call on one thread (:func:`~mnn_torch.runtime.stream.stream_latency`): the
    compiled network + Newton to 1e-10, the network alone, and TRAC-IK Speed on the same path
    from the previous answer (one call per target, when pytracik imports; Speed returns at its
    first solution, Distance always runs to its timeout)."""
    from mnn_torch.runtime.stream import stream_latency, stream_path

    out = {"refined": stream_latency(ik, calls, seed, refine=True), "network": stream_latency(ik, calls, seed, refine=False)}
    if not tracik_available() or getattr(ik.arm, "model", None) is None:
        out["trac_ik"] = {"skipped": "pytracik is not installed (pip install 'mnn-torch[peers]')"}
        return out
    from mnn_torch.kinematics.rotations import code_rotation

    arm = ik.arm
    tk = tracik_solver("Speed", arm.model.urdf, arm.model.base_link, arm.model.tip_link)
    x = stream_path(ik, ik.home.numpy(), calls, 0.003, seed)
    P, R = np.ascontiguousarray(x[:, :3]), code_rotation(torch.as_tensor(x)).numpy()
    q = ik.home.numpy().astype(np.float64)
    us, found = np.empty(calls), np.zeros(calls, dtype=bool)
    for k in range(calls):
        t0 = time.perf_counter_ns()
        r = tk.ik(P[k], R[k], q)
        us[k] = (time.perf_counter_ns() - t0) / 1e3
        if r is not None:
            q, found[k] = np.asarray(r, dtype=np.float64), True
    out["trac_ik"] = {"solver": "Speed", "timeout_s": TRACIK_TIMEOUT_S, "epsilon": TRACIK_EPSILON, "calls": calls,
                      "p50_us": float(np.percentile(us, 50)), "p99_us": float(np.percentile(us, 99)),
                      "found": float(found.mean())}
    out["refined_vs_trac_ik_p99"] = ratio(out["trac_ik"]["p99_us"], out["refined"]["p99_us"])
    return out
