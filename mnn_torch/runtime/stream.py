"""One seeded inverse-kinematics answer per control tick: the network and the exact refinement
for ONE target, in microseconds.

A control loop holds the arm's encoder posture (the seed) and wants the posture for the next
tick's target pose, a few millimetres away: the seeded network's answer
(:mod:`mnn_torch.nn.seeded`: q = base + network(u)) refined by Newton on
F(q; seed) = (x, z) with q0 = seed (paper section 2, eq. 2; :func:`solve_extended` with its
default options). Through torch that one row costs milliseconds (tensor set-up and some fifty
kernel launches per Newton iteration); :class:`SeededStream` runs the coding, the MLP and the
Newton loop as one numba-compiled function on preallocated scratch
(:class:`mnn_torch.solve.tick.Tick`), with the torch path as its fallback where numba is
missing, so a call always works and says whether it converged. On the Panda pose network
(35-256-256-7, SiLU, anchored: two passes) most of a call is the MLP; the torch path with the
compiled Newton loop takes milliseconds (figures: ``mnn bench --workspace``, its ``stream``
part, and the README).

:func:`stream_latency` measures a call's latency along a smooth path of poses, the seed
following the answers, on one thread.
"""

from __future__ import annotations

import math
import os
import threading
import time
from dataclasses import dataclass
from typing import Optional

import numpy as np
import torch

from ..nn.coding import SEEDED
from ..solve import fast, route, tick
from ..solve.newton import limit_flags, solve_extended
from .network_ik import NetworkIK
from .query import static_map

__all__ = ["StreamInfo", "SeededStream", "stream_path", "stream_latency", "STREAM_BACKENDS"]

#: SeededStream's ``backend`` values: ``auto`` the compiled call where it applies, else torch.
STREAM_BACKENDS = ("auto", "numba", "torch")

#: solve_extended's defaults, which both paths refine with.
_REFINE = route.REFINE_DEFAULTS


@dataclass
class StreamInfo:
    """How one :class:`SeededStream` call went.

    converged: residual <= tol with q inside the joint limits (False also for an answer
        that was not refined and misses the target);
    residual: |F(q; seed) - (x, z)|, the extended residual's norm at the returned q;
    iterations: Newton iterations (0 without refinement);
    within_limits / at_limit: every joint of q inside its limits / some joint on a limit
        (within 1e-9 rad; where not converged the solution lies beyond it);
    backend: "numba" (the compiled call) or "torch" (the fallback ran this call);
    clearance / collision_free: with a stream's collision model, q's least signed distance (m)
        over the checked pairs and whether it keeps the margin; else None.
    """

    converged: bool
    residual: float
    iterations: int
    within_limits: bool
    at_limit: bool
    backend: str
    clearance: Optional[float] = None
    collision_free: Optional[bool] = None


class SeededStream:
    """The seeded answer for one target at a time, from the arm's posture (a control loop's call).

    Built from a :class:`~mnn_torch.runtime.network_ik.NetworkIK` of a seeded network
    (``ik.seeded``); ValueError for any other. ``stream(x, z=None, *, seed, refine=True)``
    returns ``(q (n,) float64, StreamInfo)`` for x (x_dim,) the target's task code, seed (n,)
    the posture the arm is in (phi measured from it, q0 = seed; inside the joint limits),
    z (r,) the constraint values (default 0). With ``refine`` q solves F(q; seed) = (x, z) to
    tol inside the joint limits where ``info.converged``; without, q is the network's answer.

    ``backend``: ``auto`` runs the compiled call (a URDF chain with the displacement criterion,
    a StaticMLP, numba installed) and the torch path (seeded_inputs, the model,
    solve_extended) elsewhere; ``numba`` requires the compiled call (ValueError saying why
    not); ``torch`` always runs the torch path. The compiled call evaluates the network in
    float64 (the weights cast once), the torch path in the model's own dtype. The first
    compiled call compiles (once per machine: numba caches it beside the module); each call
    then reuses its thread's scratch (made on the thread's first call) and allocates only the
    returned q and its StreamInfo, so one stream may be shared by several threads.
    """

    def __init__(self, ik: NetworkIK, backend: str = "auto", collision=None) -> None:
        if not isinstance(ik, NetworkIK) or not ik.seeded:
            what = type(ik).__name__ if not isinstance(ik, NetworkIK) else "a network not trained on a seeded region"
            raise ValueError(f"SeededStream needs the NetworkIK of a seeded network (data.region.kind: seeded), "
                             f"got {what}; use NetworkIK.solve for other networks")
        if backend not in STREAM_BACKENDS:
            raise ValueError(f"backend must be one of {', '.join(STREAM_BACKENDS)}, got {backend!r}")
        self.ik = ik
        #: a :class:`~mnn_torch.collision.CollisionModel` each answer is checked with (a flag per
        #: call: the stream does not search for another answer), or None
        self.collision = collision if collision is not None and collision.active else None
        arm = ik.arm
        self._n, self._x_dim, self._r = arm.n, arm.x_dim, arm.r
        self._z0 = np.zeros(arm.r)  # (writable: numba compiles read-only arrays as another type)
        why_not = None if backend == "torch" else self._why_not_compiled()
        if backend == "numba" and why_not:
            raise ValueError(f"backend='numba': {why_not}")
        self.backend = "torch" if backend == "torch" or why_not else "numba"
        if self.backend == "numba":
            self._build_kernel()

    def _why_not_compiled(self) -> str | None:
        return route.why_unsupported(self.ik.model, self.ik.arm)

    def _build_kernel(self) -> None:
        self._tick = tick.Tick(self.ik.model, self.ik.arm)
        self._local = threading.local()

    def _scratch(self) -> tuple:
        """(F, I, q, info): this thread's working memory of the compiled call, made on its first call."""
        mem = getattr(self._local, "mem", None)
        if mem is None:
            mem = self._local.mem = self._tick.scratch()
        return mem

    def _vector(self, name: str, value, size: int) -> np.ndarray:
        v = np.ascontiguousarray(value, dtype=np.float64)
        if v.shape != (size,):
            raise ValueError(f"{name} must be a 1-D array of {size} values, got shape {v.shape}")
        if not v.flags.writeable:  # (numba types a read-only array apart: it would compile the call again)
            v = v.copy()
        return v

    def __call__(self, x, z=None, *, seed, refine: bool = True) -> tuple[np.ndarray, StreamInfo]:
        """(q (n,), StreamInfo) for one target x (x_dim,), z (r,) or None (0), from the posture seed (n,).
        ValueError for a wrong shape, a non-finite value or a seed outside the joint limits."""
        q, info = self._answer(x, seed, z, refine)
        if self.collision is not None:
            c = float(self.collision.clearance(q[None])[0][0])
            info.clearance, info.collision_free = c, c >= self.collision.margin
        return q, info

    def _answer(self, x, seed, z, refine: bool) -> tuple[np.ndarray, StreamInfo]:
        x = self._vector("x", x, self._x_dim)
        seed = self._vector("seed", seed, self._n)
        z = self._z0 if z is None else self._vector("z", z, self._r)
        if self.backend == "torch":
            return self._torch_call(x, seed, z, refine)
        F, I, q, info = self._scratch()
        self._tick(x, seed, z, F, I, q, info, tick.REFINE if refine else tick.NETWORK)
        res, iterations, converged, within, at, status = info.tolist()  # (the INFO_* order)
        if status != tick.OK:
            return self._unusual(int(status), x, seed, z, refine, F, I)
        return q.copy(), StreamInfo(converged != 0.0, res, int(iterations), within != 0.0, at != 0.0, "numba")

    def coding(self, x, z=None, *, seed) -> tuple[np.ndarray, np.ndarray]:
        """(u (5 n,), base (n,)): the seeded coding of one target (:func:`seeded_inputs`'s row)."""
        x, seed = self._vector("x", x, self._x_dim), self._vector("seed", seed, self._n)
        z = self._z0 if z is None else self._vector("z", z, self._r)
        if self.backend == "numba":
            F, I, q, info = self._scratch()
            self._tick(x, seed, z, F, I, q, info, tick.CODING)
            status = int(info[tick.INFO_STATUS])
            if status == tick.OK:
                u, base = self._tick.coding(F, I)
                return u.copy(), base.copy()
        self._check(x, seed, z)
        seed_t, x_t, z_t = (torch.from_numpy(v)[None] for v in (seed, x, z))
        u, base = SEEDED.encode(self.ik.arm, x_t, z_t, seed_t)
        return u[0].numpy(), base[0].numpy()

    def _check(self, x: np.ndarray, seed: np.ndarray, z: np.ndarray) -> None:
        """ValueError naming a non-finite input, or the first joint of a seed outside the limits."""
        for name, v in (("x", x), ("seed", seed), ("z", z)):
            if not np.isfinite(v).all():
                raise ValueError(f"{name} is not finite: {v.tolist()}")
        lo, hi = (t.numpy() for t in self.ik.arm.joint_limits(torch.float64, "cpu"))
        bad = np.nonzero((seed < lo) | (seed > hi))[0]
        if len(bad):
            j = int(bad[0])
            raise ValueError(f"seed is outside the joint limits: joint {j} = {seed[j]:.6g} not in "
                             f"[{lo[j]:.6g}, {hi[j]:.6g}]")

    def _unusual(self, status: int, x, seed, z, refine: bool, F: np.ndarray, I: np.ndarray):
        """A compiled call that did not finish: an input error, or a null space that needs the torch
        path's exact formula (rank J < m exactly), which then answers this call."""
        if status == tick.SLOW:
            return self._torch_call(x, seed, z, refine)
        if status == tick.SLOW_REFINE:
            start = self._tick.start(F, I)
            return self._torch_refine(torch.from_numpy(start.copy())[None], x, seed, z)
        self._check(x, seed, z)  # (NONFINITE, SEED_OUTSIDE: raises)
        raise RuntimeError(f"unknown status {status} of the compiled stream call")

    def _torch_call(self, x, seed, z, refine: bool):
        """The seeded coding, the model and (refine) solve_extended, as NetworkIK.solve's direct route runs them."""
        self._check(x, seed, z)
        arm = self.ik.arm
        seed_t, x_t, z_t = (torch.from_numpy(v)[None] for v in (seed, x, z))
        u, base = SEEDED.encode(arm, x_t, z_t, seed_t)
        q = SEEDED.decode(static_map(self.ik.model, u), base, fallback=seed_t)
        if refine:
            return self._torch_refine(q, x, seed, z)
        res = float(torch.linalg.vector_norm(arm.extended_residual(q, seed_t, x_t, z_t)))
        within, at = (bool(f[0]) for f in limit_flags(arm, q))
        return q[0].numpy().copy(), StreamInfo(res <= _REFINE["tol"] and within, res, 0, within, at, "torch")

    def _torch_refine(self, q_start: torch.Tensor, x, seed, z):
        """solve_extended's torch loop (which has the exact J_F where rank J < m) from q_start (1, n)."""
        out = solve_extended(self.ik.arm, torch.from_numpy(x)[None], q_start, q0=torch.from_numpy(seed)[None],
                             z=torch.from_numpy(z)[None], backend="torch", **_REFINE)
        return out.q[0].numpy().copy(), StreamInfo(bool(out.converged[0]), float(out.residual[0]),
                                                   int(out.iterations[0]), bool(out.within_limits[0]),
                                                   bool(out.at_limit[0]), "torch")


def stream_path(ik: NetworkIK, start: np.ndarray, calls: int, step_m: float, seed: int) -> np.ndarray:
    """(calls, x_dim) task codes of a smooth closed-form path from start's pose: the position on a
    Lissajous curve of 5 cm amplitude (frequencies 1, 2, 3 at random phases), the orientation
    (pose tasks) turning up to 10 degrees about a random axis and back, sampled so that successive
    positions lie ``step_m`` apart on average."""
    from ..kinematics.rotations import so3_exp

    arm = ik.arm
    rng = np.random.default_rng(seed)
    phase = rng.uniform(0, 2 * math.pi, 3)
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    x0 = arm.fk(torch.as_tensor(start, dtype=torch.float64)[None])[0].numpy()

    def positions(t):
        k = np.arange(1, 4)
        return x0[:3] + 0.05 * (np.sin(np.outer(t, k) + phase) - np.sin(phase))

    probe = positions(np.arange(calls + 1) * 1e-3)
    dt = 1e-3 * step_m / np.linalg.norm(np.diff(probe, axis=0), axis=1).mean()
    t = np.arange(calls) * dt
    x = np.empty((calls, arm.x_dim))
    x[:, :3] = positions(t)
    if arm.task == "pose":
        R0 = np.stack([x0[3:6], x0[6:9], np.cross(x0[3:6], x0[6:9])], -1)
        w = math.radians(10.0) * np.sin(t)[:, None] * axis
        R = R0 @ so3_exp(torch.as_tensor(w)).numpy()
        x[:, 3:6], x[:, 6:9] = R[:, :, 0], R[:, :, 1]
    return x


def stream_latency(ik: NetworkIK, calls: int = 2000, seed: int = 0, backend: str = "auto", refine: bool = True,
                   step_m: float = 0.003, warmup: int = 20) -> dict:
    """Latency of one :class:`SeededStream` call in a control loop, on one thread.

    The targets: a smooth path of poses about ``step_m`` apart from the home posture's pose
    (:func:`stream_path`, its phases drawn from ``seed``); each call's seed is the last answer (the
    encoder following the commands). ``warmup`` calls (the compilation among them) run first,
    untimed. numba and torch run on one thread for the duration (restored after).

    Returns a dict: backend, calls, p50_us, p99_us, max_us, mean_us (the wall-clock time of each
    call), converged (the fraction of calls that did), iterations_mean, step_mm (the mean
    distance between successive target positions), threads (1) and load_average (the 1-minute
    load of the machine while it ran, which makes the figures comparable or not).
    """
    if calls < 1:
        raise ValueError(f"calls must be >= 1, got {calls!r}")
    stream = SeededStream(ik, backend=backend)
    start = ik.home.numpy().astype(np.float64)
    x = stream_path(ik, start, calls, step_m, seed)
    with fast.one_thread():
        q = start.copy()
        for k in range(min(warmup, calls)):
            q, _ = stream(x[k], seed=q, refine=refine)
        q = start.copy()
        times = np.empty(calls)
        ok = np.zeros(calls, dtype=bool)
        iters = np.zeros(calls)
        clock = time.perf_counter_ns
        for k in range(calls):
            target = x[k]
            t0 = clock()
            q, info = stream(target, seed=q, refine=refine)
            times[k] = clock() - t0
            ok[k], iters[k] = info.converged, info.iterations
    us = times / 1e3
    return {"backend": stream.backend, "calls": calls, "p50_us": float(np.percentile(us, 50)),
            "p99_us": float(np.percentile(us, 99)), "max_us": float(us.max()), "mean_us": float(us.mean()),
            "converged": float(ok.mean()), "iterations_mean": float(iters.mean()),
            "step_mm": float(1e3 * np.linalg.norm(np.diff(x[:, :3], axis=0), axis=1).mean()) if calls > 1 else 0.0,
            "threads": 1, "load_average": float(os.getloadavg()[0])}
