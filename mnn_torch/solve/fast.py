"""The compiled fast path of :func:`mnn_torch.solve.newton.solve_extended` for URDF
chains (exact redundancy-resolved solves at hundreds of thousands per second).

The torch solver runs each Newton iteration as some fifty batched kernels
over 100k-row tensors of 7 x 7 and 7 x 6 matrices; the time goes to memory
traffic and kernel launches, not to arithmetic (measured: residual + J_F
346k rows/s on 2 threads, about 1.0 s of the 1.4 s that 100k exact pose
solves took). Here the same loop runs one row at a time, every intermediate
in registers, compiled by numba (the standard JIT for numeric Python loops:
no C toolchain or build step for the user, and the kernel is plain Python
that reads like the torch path) and parallel over blocks of rows.

Used by ``solve_extended(..., backend="auto")`` (the default) when the arm is
a :class:`~mnn_torch.kinematics.chain.SerialChain`, the tensors are float64 on the CPU
and numba imports (the ``fast`` extra; ``make install`` installs it);
otherwise the torch path runs. ``backend="torch"`` forces the reference path,
``"numba"`` requires this one. The two agree to rounding (tests/test_fast.py):
the same rows converge, with the same iteration counts where no step
decision sits within rounding of its threshold. A row where J_F is not
finite (rank J < m exactly, a measure-zero set) is handed back to the torch
path, which has the slow exact formula for it.

numba compiles the kernel once per machine (about 20 s) and caches it next
to this module (``__pycache__``), or in NUMBA_CACHE_DIR when that is set.
"""

from __future__ import annotations

import contextlib
import functools

import numpy as np
import torch

__all__ = ["available", "why_unsupported", "loop_for", "solve_rows", "chain_constants", "one_thread", "set_threads", "BACKENDS",
           "model_cached"]

#: solve_extended's ``backend`` values.
BACKENDS = ("auto", "torch", "numba")


@functools.lru_cache(maxsize=None)
def available() -> bool:
    """True when numba imports (the ``fast`` extra). Tried once per process: a numba that is
    installed but does not import (say, built for another numpy) leaves the torch loop."""
    try:
        import numba  # noqa: F401
    except Exception:  # not installed, or any import failure: not usable here
        return False
    return True


def why_unsupported(arm, x: torch.Tensor) -> str | None:
    """None when the fast path can solve for ``arm`` on ``x``'s dtype and device, else why not."""
    from ..kinematics.chain import SerialChain
    from ..kinematics.criteria import DEFAULT_CRITERIA

    if not isinstance(arm, SerialChain):
        return f"the compiled solver covers URDF chains only, not {type(arm).__name__}"
    if arm.criteria != DEFAULT_CRITERIA:
        return "the compiled solver implements the displacement criterion only (arm.criterion)"
    if x.device.type != "cpu":
        return f"the compiled solver runs on the CPU, not {x.device.type}"
    if x.dtype != torch.float64:
        return f"the compiled solver is float64 only, not {x.dtype}"
    if not available():
        return "numba is not installed or does not import (pip install 'mnn-torch[fast]')"
    return None


def loop_for(arm, dtype=torch.float64, device="cpu") -> str:
    """The Newton loop ``solve_extended(backend="auto")`` runs for ``arm`` at that dtype and device:
    "numba" (this module's) or "torch" (the reference). Datasets record it."""
    return "numba" if why_unsupported(arm, torch.empty(0, dtype=dtype, device=device)) is None else "torch"


@contextlib.contextmanager
def one_thread():
    """torch and numba (where it imports) on one thread inside, their thread counts restored after
    (a one-call latency: what a control loop's single thread sees)."""
    torch_threads, numba_threads = torch.get_num_threads(), None
    if available():
        import numba

        numba_threads = numba.get_num_threads()
        numba.set_num_threads(1)
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(torch_threads)
        if numba_threads is not None:
            numba.set_num_threads(numba_threads)


def model_cached(cache, model, arm, build):
    """``build()`` for ``model`` (on ``arm``, any object compared by identity), kept in ``cache`` (a
    WeakKeyDictionary) while the model's parameters and buffers are neither changed in place nor
    given new data: their version counters and data pointers are the key."""
    hit = cache.get(model)
    if hit is None or hit[0] is not arm:
        hit = [arm, list(model.parameters()) + list(model.buffers()), None, None]
        cache[model] = hit
    versions = tuple((t._version, t.data_ptr()) for t in hit[1])
    if hit[2] != versions:
        hit[2], hit[3] = versions, build()
    return hit[3]


def set_threads():
    import numba

    numba.set_num_threads(max(1, min(torch.get_num_threads(), numba.config.NUMBA_NUM_THREADS)))


def chain_constants(arm) -> tuple:
    """The kernel's view of a SerialChain: (A (n, 3, 3), t (n, 3), Rtip (3, 3), ttip (3,), a (n,),
    lower (n,), upper (n,), primary joints, secondary joints) as float64 / int64 numpy arrays
    (the axis-aligned constants of :meth:`SerialChain.constants`; the joint lists empty for r = 1)."""
    c = arm.constants(torch.float64, "cpu")
    lo, hi = arm.joint_limits(torch.float64, "cpu")
    baillieul = arm.primary_joints is not None
    prim = np.asarray(arm.primary_joints if baillieul else (), dtype=np.int64)
    sec = np.asarray([i for i in range(arm.n) if i not in arm.primary_joints] if baillieul else (), dtype=np.int64)
    return (*(np.ascontiguousarray(c[key].numpy()) for key in ("A", "t", "Rtip", "ttip", "a")),
            lo.numpy(), hi.numpy(), prim, sec)


def solve_rows(arm, q: torch.Tensor, q0: torch.Tensor, x: torch.Tensor, z: torch.Tensor, *, tol: float, max_iter: int,
               max_step: float, damping: float, clamp: bool, limit_patience: int, newton: bool,
               stall_patience: int | None):
    """The per-row solve of solve_extended on flat rows (q, q0: (B, n) with q already clamped,
    x: (B, x_dim), z: (B, r), all float64 CPU). Returns q (B, n), the residual vector F (B, n),
    fk(q) (B, x_dim), its norm (B,), iterations (B,) and ``slow`` (B,) bool: the rows left for the torch path
    (their q, F, fk are meaningless: solve them again from their start)."""
    from . import _kernel  # (imports numba: only when a solve needs it)

    B, n = q.shape
    Q = q.detach().contiguous().clone().numpy()
    F = np.zeros((B, n))
    Xo = np.zeros((B, arm.x_dim))
    res = np.zeros(B)
    iters = np.zeros(B, dtype=np.int64)
    slow = np.zeros(B, dtype=np.bool_)
    set_threads()
    rows = (np.ascontiguousarray(t.detach().numpy()) for t in (q0, x, z))
    _kernel.solve_rows(Q, *rows, arm.task == "pose", arm.m, *chain_constants(arm),
                       float(tol), int(max_iter), float(max_step), float(damping), bool(clamp),
                       int(limit_patience), bool(newton), -1 if stall_patience is None else int(stall_patience),
                       F, Xo, res, iters, slow)
    return (torch.from_numpy(Q), torch.from_numpy(F), torch.from_numpy(Xo), torch.from_numpy(res),
            torch.from_numpy(iters), torch.from_numpy(slow))
