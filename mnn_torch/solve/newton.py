"""Numerical inverse kinematics: the constrained (extended) Newton solver (paper section 2, eq. 2).

The paper (section 2, paper.md section 1) makes the redundant problem square by
appending the optimality condition g(q) = N^T dphi/dq = 0 to the task: solve
F(q; q0) = (x, z), F = (f, g), eq. (2). :func:`solve_extended` does this for a
batch of targets with a damped (Levenberg-Marquardt) Newton iteration on J_F,
warm-started, and reports per target whether it converged; it never hides a
target it could not solve (out of reach, at a singularity, beyond a joint
limit).

Any :class:`~mnn_torch.kinematics.base.Kinematics` works (paper.md section 5): the
residual is ``arm.extended_residual(q, q0, x, z)`` (n values: the task error,
for a pose (p - p_d, log(R_d^T R)), then g - z) and the Newton matrix
``arm.extended_jacobian`` (for the planar arm ``extended_residual`` is
``extended(q, q0) - (x, z)``, one suffix-sum pass); an arm with
``extended_residual_staged`` (SerialChain) gives both from one forward pass,
J_F only for the rows that need it.
Joint limits are enforced by projection: every iterate is clamped into
[lower, upper], so a target whose solution lies beyond a limit stalls on the
limit and is reported not converged (``NewtonResult.at_limit`` says which).

Cost of :func:`solve_extended`: only the rows still iterating are carried
(solved rows drop out of the batch), each iteration runs over them in blocks
of ``chunk`` rows (the intermediates of a block stay in the CPU cache), and
where the arm offers ``extended_residual_staged`` (SerialChain) J_F is formed
only at the accepted iterates that have not converged, from the forward pass
and factorisation of their residual. Every row's arithmetic is the same
whatever ``chunk`` is.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Optional, cast

import torch

from . import fast
from ..kinematics.base import Kinematics
from ..kinematics.planar import PlanarArm

__all__ = [
    "NewtonResult",
    "solve_extended",
    "solve_sequences",
    "nearest_reachable",
    "residual_figures",
    "STATUS",
    "REFINE_STALL",
    "RETRY_STALL",
]


@dataclass
class NewtonResult:
    """Per-target result of a batched solve.

    q: (..., n) joint solution (the last iterate where not converged), inside
        the joint limits when they are enforced;
    residual: (...) Euclidean norm of the extended residual (task error, g - z);
    iterations: (...) Newton iterations used;
    converged: (...) bool, residual <= tol and q within the joint limits;
    within_limits: (...) bool, every joint of q inside [lower, upper];
    at_limit: (...) bool, some joint of q on a limit (within 1e-9 rad): where
        not converged, the solution lies beyond that limit (or the start did);
    F: (..., n) the extended residual vector at q (task error, g - z), whose
        norm is ``residual``;
    fk: (..., x_dim) the task coordinates arm.fk(q) that q reaches.
    """

    q: torch.Tensor
    residual: torch.Tensor
    iterations: torch.Tensor
    converged: torch.Tensor
    within_limits: torch.Tensor
    at_limit: torch.Tensor
    F: Optional[torch.Tensor] = None
    fk: Optional[torch.Tensor] = None


def _targets(arm: Kinematics, x: torch.Tensor, z: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor]:
    if x.shape[-1] != arm.x_dim:
        raise ValueError(f"x must have shape (..., {arm.x_dim}) for this {arm.task} arm, got {tuple(x.shape)}")
    if z is None:
        z = torch.zeros(*x.shape[:-1], arm.r, dtype=x.dtype, device=x.device)
    if z.shape[-1] != arm.r:
        raise ValueError(f"z must have shape (..., {arm.r}) for this arm, got {tuple(z.shape)}")
    z = z.to(x)
    # (torch.broadcast_shapes imports torch._refs on first use, 0.7 s: only where the shapes differ)
    batch = x.shape[:-1] if x.shape[:-1] == z.shape[:-1] else torch.broadcast_shapes(x.shape[:-1], z.shape[:-1])
    return x.expand(*batch, x.shape[-1]), z.expand(*batch, arm.r)


#: Per-target outcome (``NetworkIKResult.status`` indexes it):
#: ``reachable``: the position lies in the workspace annulus (with refine: and
#: F(q) = (x, z) to tol); ``unreachable``: the position lies outside the
#: annulus; ``z_not_attained`` (refine): Newton, from the network's answer and
#: from q0, does not reach the requested z, but the same position with z = 0
#: solves: the position is reachable, the z value is the problem (g is bounded
#: near q0 on the self-motion manifold; far windings of unlimited joints are
#: not searched); on a URDF arm also where no solve reached the optimum but the
#: pose alone is reached inside the limits: q is then that pose solution
#: (:func:`~mnn_torch.solve.pose.pose_near` from the network's answer);
#: ``not_converged`` (refine): neither converged; ``in_collision`` (collision checking on,
#: :mod:`mnn_torch.collision`): the pose and the condition are met, but every solution found
#: collides (q is the solver's answer).
STATUS = ("reachable", "unreachable", "z_not_attained", "not_converged", "in_collision")

#: ``solve_extended(stall_patience=...)`` of the refinement: from the network's
#: answer (Newton steps) a row is given up after 4 accepted steps in a row that
#: neither halved its residual nor were clipped to max_step, in the cold retry
#: and the z = 0 check (damped steps from q0) after 8. Measured on 100k Panda
#: pose targets (`mnn bench`'s): the converged rows converge in 2-5 iterations,
#: the same statuses and solutions as without the rule, and the 1.4% that cannot
#: be solved stop after at most 51 (cold retry 34) iterations instead of creeping
#: on to max_iter: 69.7k solves/s with the rule, 57.9k without.
REFINE_STALL = 4
RETRY_STALL = 8

#: Rows per block of work in :func:`solve_extended`: the intermediates of a
#: block of 8192 (7 x 7 Jacobians, 7 x 6 factors) stay in a CPU's L2/L3 cache
#: (measured on the Panda pose task, 100k rows, 1 thread: one residual +
#: J_F evaluation 1.7x faster in blocks of 2k-8k rows than in one batch).
CHUNK = 8192


def _damped_step(J: torch.Tensor, r: torch.Tensor, lam: torch.Tensor, eye: torch.Tensor) -> torch.Tensor:
    """The Levenberg-Marquardt step -(J^T J + lam (I + diag J^T J))^-1 J^T r. J: (R, n, n), r: (R, n),
    lam: (R,). Returns: (R, n); NaN on a row whose matrix is singular to rounding (a J_F whose
    optimality row dwarfs the damping's identity, at an iterate clamped onto a joint limit
    under a barrier-like criterion): the step is rejected there and lam grows."""
    Jt = J.transpose(-1, -2)
    JtJ = Jt @ J
    M = JtJ + lam[:, None, None] * (eye + torch.diag_embed(torch.diagonal(JtJ, dim1=-2, dim2=-1)))
    dq, info = torch.linalg.solve_ex(M, (Jt @ r[:, :, None])[:, :, 0])
    return torch.where((info == 0)[:, None], -dq, torch.nan)


def limit_flags(arm: Kinematics, q: torch.Tensor, eps: float = 1e-9) -> tuple[torch.Tensor, torch.Tensor]:
    """(within_limits, at_limit) of q (..., n): every joint in [lower, upper];
    some joint within ``eps`` of a finite limit. Each (...) bool."""
    lo, hi = arm.joint_limits(q.dtype, q.device)
    within = ((q >= lo) & (q <= hi)).all(-1)
    at = (((q - lo).abs() <= eps) | ((hi - q).abs() <= eps)).any(-1)
    return within, at


@torch.no_grad()
def solve_extended(
    arm: Kinematics, x: torch.Tensor, q_init: torch.Tensor, q0: torch.Tensor | None = None, z: torch.Tensor | None = None,
    tol: float = 1e-10, max_iter: int = 100, max_step: float = 0.5, damping: float = 1e-9, enforce_limits: bool = True,
    limit_patience: int = 8, chunk: Optional[int] = None, newton: bool = False, stall_patience: Optional[int] = None,
    backend: str = "auto",
) -> NewtonResult:
    """Solve F(q; q0) = (x, z) for a batch of targets.

    Levenberg-Marquardt on the square system: dq = -(J_F^T J_F + lam D)^-1 J_F^T r
    with D = I + diag(J_F^T J_F), lam adapted per target (shrunk on success,
    grown on failure), and each step clipped to ``max_step`` rad (inf-norm) so
    the iterate stays on the branch of the warm start. Near a regular solution
    lam -> 0 and the step is Newton's, so convergence is quadratic.

    Joint limits (``arm.joint_limits``, ``enforce_limits``): the start and
    every iterate are clamped into [lower, upper]; the planar arm has none.
    A target pinned on a limit whose residual has not halved for
    ``limit_patience`` successive iterations is given up (its solution lies
    beyond the limit): this keeps such rows from running to ``max_iter``.
    With ``stall_patience`` a row anywhere is given up after that many
    successive accepted steps that did not halve its residual (rejected steps,
    which only grow the damping, and steps clipped to ``max_step``, a row still
    travelling towards its target from far away, do not count): Newton converges
    quadratically near a regular solution, so such a row is creeping towards a
    target it cannot reach (a singular or out-of-reach one).

    Args:
        x: (..., x_dim) task targets (planar (x1, x2); position (x, y, z);
            pose: position, R[:, 0], R[:, 1]).
        q_init: (..., n) warm start (also selects the IK branch).
        q0: (..., n) reference posture of phi (eq. 5); default ``q_init``.
        z: (..., r) constraint values; default 0 (phi optimal).
        tol: residual norm for convergence (1e-10 suits float64).
        enforce_limits: clamp iterates into the joint limits (else a solution
            beyond a limit converges and is only flagged ``within_limits=False``).
        chunk: rows per block of work (memory and cache; not the result);
            default :data:`CHUNK` on the CPU, the whole batch on a GPU.
        stall_patience: see above; None (default) gives up only rows pinned on a limit.
        newton: take plain Newton steps dq = -J_F^-1 r (one LU of the square
            J_F, no J_F^T J_F) while they reduce the residual; a row whose
            Newton step is rejected (or singular) goes on with the damped
            steps above. Off by default (the datasets are built with the
            damped steps); ``query.query(refine=True)`` turns it on.
        backend: ``auto`` (default) runs the compiled per-row loop of
            :mod:`mnn_torch.solve.fast` where it applies (a URDF chain, float64
            on the CPU, numba installed) and this torch loop elsewhere;
            ``torch`` always this loop (the reference); ``numba`` requires
            the compiled one (ValueError saying why where it cannot run).
            Both give the same solutions to rounding.
    Returns:
        :class:`NewtonResult` with per-target q, residual, iterations, converged,
        within_limits, at_limit.
    """
    _check_options(chunk, max_iter, limit_patience, stall_patience, backend, damping)
    x, z, q, q0, batch, clamp = _flat_rows(arm, x, q_init, q0, z, enforce_limits)
    opts = dict(tol=tol, max_iter=max_iter, max_step=max_step, damping=damping, clamp=clamp,
                limit_patience=limit_patience, newton=newton, stall_patience=stall_patience)
    q, r, fk, res, iters = _solve_rows(arm, q, q0, x, z, backend, chunk, opts)
    return _newton_result(arm, batch, q, r, fk, res, iters, tol)


def _check_options(chunk, max_iter, limit_patience, stall_patience, backend, damping) -> None:
    """ValueError for a count, backend or damping :func:`solve_extended` cannot take."""
    # (the two loops must read the counts alike: the torch loop compares, the kernel takes ints)
    for name, value, least, optional in (("chunk", chunk, 1, True), ("max_iter", max_iter, 0, False),
                                         ("limit_patience", limit_patience, 0, False),
                                         ("stall_patience", stall_patience, 0, True)):
        if value is None and optional:
            continue
        if isinstance(value, bool) or not isinstance(value, int) or value < least:
            raise ValueError(f"{name} must be an int >= {least}, got {value!r}")
    if backend not in fast.BACKENDS:
        raise ValueError(f"backend must be one of {', '.join(fast.BACKENDS)}, got {backend!r}")
    if not damping > 0:  # (lam grows from it by x8 per rejected step: 0 would never grow)
        raise ValueError(f"damping must be > 0, got {damping!r}")


def _flat_rows(arm: Kinematics, x, q_init, q0, z, enforce_limits: bool):
    """The targets and starts as flat rows: x (B, x_dim), z (B, r), q (B, n) clamped into the
    limits where they are enforced, q0 (B, n); with the batch shape (...) and whether to clamp."""
    x, z = _targets(arm, x, z)
    batch = x.shape[:-1]
    n = arm.n
    q = q_init.to(x).expand(*batch, n).reshape(-1, n).clone()
    lo, hi = arm.joint_limits(x.dtype, x.device)
    clamp = enforce_limits and bool(torch.isfinite(lo).any() or torch.isfinite(hi).any())
    if clamp:
        q = torch.clamp(q, lo, hi)
    q0 = q.clone() if q0 is None else q0.to(x).expand(*batch, n).reshape(-1, n)
    return x.reshape(-1, x.shape[-1]), z.reshape(-1, arm.r), q, q0, batch, clamp


def _solve_rows(arm: Kinematics, q, q0, x, z, backend: str, chunk: Optional[int], opts: dict):
    """The flat rows solved by the compiled loop where ``backend`` allows it, else by the torch loop.
    Returns q (B, n), the residual vector (B, n), fk(q) (B, x_dim), its norm (B,), iterations (B,)."""
    why_not = None if backend == "torch" else fast.why_unsupported(arm, x)
    if backend == "numba" and why_not:
        raise ValueError(f"backend='numba': {why_not}")
    if backend == "torch" or why_not is not None:
        q, r, res, iters = _solve_rows_torch(arm, q, q0, x, z, chunk=chunk, **opts)
        return q, r, arm.fk(q), res, iters
    # fk(q) comes from the compiled loop's last forward pass
    qs, r, fk, res, iters, slow = fast.solve_rows(arm, q, q0, x, z, **opts)
    if bool(slow.any()):  # J_F not finite somewhere on the way: the torch loop's exact formula
        rows = torch.nonzero(slow).flatten()
        qs[rows], r[rows], res[rows], iters[rows] = _solve_rows_torch(arm, q[rows], q0[rows], x[rows], z[rows],
                                                                      chunk=chunk, **opts)
        fk[rows] = arm.fk(qs[rows])
    return qs, r, fk, res, iters


def _newton_result(arm: Kinematics, batch, q, r, fk, res, iters, tol: float) -> NewtonResult:
    """The flat rows' outcome in the batch shape (...), with the limit flags and convergence."""
    n = arm.n
    q, res, iters = q.reshape(*batch, n), res.reshape(batch), iters.reshape(batch)
    within, at = limit_flags(arm, q)
    converged = (res <= tol) & within
    return NewtonResult(q=q, residual=res, iterations=iters, converged=converged, within_limits=within, at_limit=at,
                        F=r.reshape(*batch, n), fk=fk.reshape(*batch, arm.x_dim))


def _evaluate(arm: Kinematics, staged: bool, q, q0, x, z):
    """The residual (R, n) at q and, for a staged arm, J_F's builder (else None)."""
    if staged:
        return cast(Any, arm).extended_residual_staged(q, q0, x, z)  # staged: the arm has it (hasattr)
    return arm.extended_residual(q, q0, x, z), None


def _unfinished(res: torch.Tensor, tol: float) -> torch.Tensor:
    """(R,) bool: residual above tol and finite (the rows that iterate)."""
    return (res > tol) & torch.isfinite(res)


def _first_residuals(arm: Kinematics, q, q0, x, z, tol: float, chunk: int, staged: bool):
    """The residual vector (B, n) and norm (B,) at the starts, in blocks of chunk rows; for a staged
    arm also J_F of the unfinished rows, one part per block (else an empty list)."""
    B, n = q.shape[0], arm.n
    r = torch.empty(B, n, dtype=x.dtype, device=x.device)
    res = torch.empty(B, dtype=x.dtype, device=x.device)
    JF_parts = []
    for s in range(0, B, chunk):
        sl = slice(s, s + chunk)
        rc, jac = _evaluate(arm, staged, q[sl], q0[sl], x[sl], z[sl])
        r[sl] = rc
        res[sl] = torch.linalg.vector_norm(rc, dim=-1)
        if staged:
            act = torch.nonzero(_unfinished(res[sl], tol)).flatten()
            JF_parts.append(jac() if act.numel() == rc.shape[0] else jac(act))
    return r, res, JF_parts


class _Active:
    """The rows :func:`_solve_rows_torch` still iterates (``ids`` into the batch) and their state:
    q, q0, x, z, r (the residual vector), res (its norm), lam, lm (on damped steps), stall
    (limit_patience counter), creep (stall_patience counter), iters; JF (staged arms, else None)."""

    PER_ROW = ("ids", "q", "q0", "x", "z", "r", "res", "lam", "lm", "stall", "creep", "iters")

    def __init__(self, ids, q, q0, x, z, r, res, damping: float, newton: bool, JF):
        dev = x.device
        self.ids, self.q, self.q0, self.x, self.z, self.r, self.res = ids, q[ids], q0[ids], x[ids], z[ids], r[ids], res[ids]
        self.lam = torch.full(ids.shape, float(damping), dtype=x.dtype, device=dev)
        self.lm = torch.full(ids.shape, not newton, dtype=torch.bool, device=dev)
        self.stall = torch.zeros(ids.shape, dtype=torch.long, device=dev)
        self.creep = torch.zeros(ids.shape, dtype=torch.long, device=dev)
        self.iters = torch.zeros(ids.shape, dtype=torch.long, device=dev)
        self.JF = JF

    def store(self, q, r, res, iters, rows=None) -> None:
        """Write the state of ``rows`` (default all) into the batch's q, r, res, iters."""
        if rows is None:
            q[self.ids], r[self.ids], res[self.ids], iters[self.ids] = self.q, self.r, self.res, self.iters
            return
        at = self.ids[rows]
        q[at], r[at], res[at], iters[at] = self.q[rows], self.r[rows], self.res[rows], self.iters[rows]

    def keep_only(self, kept) -> None:
        """Drop every row but ``kept`` (indices)."""
        for name in self.PER_ROW:
            setattr(self, name, getattr(self, name)[kept])
        if self.JF is not None:
            self.JF = self.JF[kept]


def _solve_rows_torch(arm: Kinematics, q: torch.Tensor, q0: torch.Tensor, x: torch.Tensor, z: torch.Tensor, *,
                      tol: float, max_iter: int, max_step: float, damping: float, clamp: bool, limit_patience: int,
                      newton: bool, stall_patience: Optional[int], chunk: Optional[int]):
    """solve_extended's torch loop on flat rows (q clamped, q0: (B, n); x: (B, x_dim); z: (B, r)).
    Returns q (B, n), the residual vector (B, n), its norm (B,) and the iterations (B,)."""
    staged = hasattr(arm, "extended_residual_staged")
    B = q.shape[0]
    if chunk is None:
        chunk = CHUNK if x.device.type == "cpu" else max(B, 1)
    lo, hi = arm.joint_limits(x.dtype, x.device)
    eye = torch.eye(arm.n, dtype=x.dtype, device=x.device)
    r, res, JF_parts = _first_residuals(arm, q, q0, x, z, tol, chunk, staged)
    iters = torch.zeros(B, dtype=torch.long, device=x.device)
    # Work only on the rows still iterating: solved rows drop out of the batch.
    ids = torch.nonzero(_unfinished(res, tol)).flatten()
    a = _Active(ids, q, q0, x, z, r, res, damping, newton, torch.cat(JF_parts) if staged and JF_parts else None)
    step = dict(tol=tol, max_step=max_step, clamp=clamp, lo=lo, hi=hi, limit_patience=limit_patience,
                newton=newton, stall_patience=stall_patience, staged=staged, eye=eye)
    for _ in range(max_iter):
        A = a.ids.numel()
        if A == 0:
            break
        keep = torch.empty(A, dtype=torch.bool, device=x.device)
        for s in range(0, A, chunk):
            keep[s:s + chunk] = _block_step(arm, a, s, slice(s, s + chunk), **step)
        if not bool(keep.all()):
            a.store(q, r, res, iters, torch.nonzero(~keep).flatten())
            a.keep_only(torch.nonzero(keep).flatten())
    a.store(q, r, res, iters)
    return q, r, res, iters


def _block_step(arm: Kinematics, a: _Active, s: int, sl: slice, *, tol, max_step, clamp, lo, hi, limit_patience,
                newton, stall_patience, staged, eye) -> torch.Tensor:
    """One step of the active rows ``sl`` (starting at row s), in place. Returns (R,) bool: the rows that go on."""
    Jc = a.JF[sl] if staged else arm.extended_jacobian(a.q[sl], a.q0[sl])
    lam = a.lam[sl]
    dq = _direction(a, sl, Jc, lam, newton, eye)
    big = dq.abs().amax(-1, keepdim=True)
    dq = dq * torch.clamp(max_step / big.clamp_min(1e-300), max=1.0)
    q_new = a.q[sl] + dq
    if clamp:
        q_new = torch.clamp(q_new, lo, hi)
    r_new, jac = _evaluate(arm, staged, q_new, a.q0[sl], a.x[sl], a.z[sl])
    better, res_old, res_c, lam = _accept(a, sl, q_new, r_new, lam, newton)
    kc = (res_c > tol) & (lam < 1e12) & torch.isfinite(res_c)
    kc = _patience(arm, a, sl, kc, better, res_c <= 0.5 * res_old, big, max_step, clamp, limit_patience, stall_patience)
    a.res[sl] = res_c
    if staged:  # J_F at the accepted iterates that go on; a rejected row keeps its J_F
        go = better & kc
        if bool(go.all()):
            a.JF[sl] = jac()
        elif bool(go.any()):
            need = torch.nonzero(go).flatten()
            a.JF[s + need] = jac(need)
    return kc


def _direction(a: _Active, sl: slice, Jc, lam, newton: bool, eye) -> torch.Tensor:
    """The unclipped step (R, n): Newton's where it applies (``newton``), else the damped one."""
    if not newton:
        return _damped_step(Jc, a.r[sl], lam, eye)
    dq, info = torch.linalg.solve_ex(Jc, -a.r[sl])
    damped = a.lm[sl] | (info != 0) | ~torch.isfinite(dq).all(-1)
    a.lm[sl] = damped
    if bool(damped.any()):
        rows = torch.nonzero(damped).flatten()
        dq[rows] = _damped_step(Jc[rows], a.r[sl][rows], lam[rows], eye)
    return dq


def _accept(a: _Active, sl: slice, q_new, r_new, lam, newton: bool):
    """Take q_new where it lowers the residual, adapt lam, count the iteration (in place).
    Returns (better, the old residual norm, the new one, lam), each (R,)."""
    res_new = torch.linalg.vector_norm(r_new, dim=-1)
    res_old = a.res[sl]
    better = (res_new < res_old) & torch.isfinite(res_new)
    res_c = torch.where(better, res_new, res_old)
    a.q[sl] = torch.where(better[:, None], q_new, a.q[sl])
    a.r[sl] = torch.where(better[:, None], r_new, a.r[sl])
    lam = torch.where(better, (lam / 4).clamp_min(1e-15), lam * 8)
    a.lam[sl] = lam
    if newton:
        a.lm[sl] = a.lm[sl] | ~better
    a.iters[sl] += 1
    return better, res_old, res_c, lam


def _patience(arm: Kinematics, a: _Active, sl: slice, kc, better, halved, big, max_step, clamp, limit_patience,
              stall_patience) -> torch.Tensor:
    """kc (R,) less the rows given up: pinned on a limit, or creeping, for too many steps (counters updated)."""
    if clamp:
        pinned = limit_flags(arm, a.q[sl])[1] & ~halved
        st = torch.where(pinned, a.stall[sl] + 1, torch.zeros_like(a.stall[sl]))
        a.stall[sl] = st
        kc = kc & (st < limit_patience)
    if stall_patience is not None:
        clipped = big[:, 0] > max_step
        cr = torch.where(halved, torch.zeros_like(a.creep[sl]), a.creep[sl] + (better & ~halved & ~clipped).long())
        a.creep[sl] = cr
        kc = kc & (cr < stall_patience)
    return kc


@dataclass
class PathSolution:
    """Solutions along sequences. Shapes (S, K, ...) for S sequences of K points."""

    q: torch.Tensor
    q0: torch.Tensor
    residual: torch.Tensor
    iterations: torch.Tensor
    converged_mask: torch.Tensor  # (S, K) bool: the solver converged (inside the joint limits)
    kept: torch.Tensor  # (S, K) bool: converged and on the branch of the sequence
    at_limit: torch.Tensor  # (S, K) bool: the last iterate is on a joint limit


#: The reference posture q0 of phi (eq. 5) along a path: the previous
#: solution (the paper's "joint displacement between two successive points")
#: or the fixed home posture. The one list; config validation uses it.
Q0_MODES = ("previous", "fixed")


@torch.no_grad()
def solve_sequences(
    arm: Kinematics,
    x: torch.Tensor,
    z: torch.Tensor,
    home: torch.Tensor,
    q0_mode: str = "previous",
    tol: float = 1e-10,
    max_iter: int = 100,
    max_joint_step: float = 0.75,
    progress=None,
    starts: Optional[torch.Tensor] = None,
) -> PathSolution:
    """Solve ordered paths point by point, all sequences in one batch.

    x: (S, K, x_dim), z: (S, K, r), home: (n,) start posture (and the fixed q0).
    q0_mode ``previous``: q0 of point k is the solution at the last kept point
    (the home posture for the first), the paper's "joint displacement between
    two successive points"; ``fixed``: q0 = home everywhere.
    Each point is warm-started from the last kept solution, which keeps one IK
    branch; a point that does not converge, or whose solution jumps more than
    ``max_joint_step`` rad (any joint) from the last kept point (a switch to
    another branch of the self-motion manifold), is not kept. The first point
    of a sequence is exempt from the jump rule: it starts from ``home``, or from
    ``starts`` (S, n) where given (q0 stays home).
    ``progress(k, K)`` is called after each of the K sequential steps.
    """
    if q0_mode not in Q0_MODES:
        raise ValueError(f"q0_mode must be one of {', '.join(Q0_MODES)}, got {q0_mode!r}")
    S, K = x.shape[:2]
    home = home.to(x).expand(S, arm.n).clone()
    last = home.clone() if starts is None else starts.to(x).clone()
    started = torch.zeros(S, dtype=torch.bool, device=x.device)
    qs, q0s, res, its, conv, kept, lim = [], [], [], [], [], [], []
    for k in range(K):
        q0 = torch.where(started[:, None], last, home) if q0_mode == "previous" else home
        sol = solve_extended(arm, x[:, k], last, q0=q0, z=z[:, k], tol=tol, max_iter=max_iter)
        jump = (sol.q - last).abs().amax(-1)
        same_branch = ~started | (jump <= max_joint_step)
        ok = sol.converged & same_branch
        qs.append(sol.q)
        q0s.append(q0.clone())
        res.append(sol.residual)
        its.append(sol.iterations)
        conv.append(sol.converged)
        kept.append(ok)
        lim.append(sol.at_limit)
        if progress is not None:
            progress(k + 1, K)
        last = torch.where(ok[:, None], sol.q, last)
        started = started | ok
    return PathSolution(
        q=torch.stack(qs, 1),
        q0=torch.stack(q0s, 1),
        residual=torch.stack(res, 1),
        iterations=torch.stack(its, 1),
        converged_mask=torch.stack(conv, 1),
        kept=torch.stack(kept, 1),
        at_limit=torch.stack(lim, 1),
    )


def nearest_reachable(arm: PlanarArm, x: torch.Tensor, margin: float = 0.0) -> torch.Tensor:
    """Project points (..., 2) onto the workspace annulus (shrunk by ``margin``)."""
    r_min, r_max = arm.reach()
    rad = torch.linalg.vector_norm(x, dim=-1, keepdim=True)
    lo, hi = r_min + margin, r_max - margin
    scale = torch.clamp(rad, min=lo, max=hi) / rad.clamp_min(1e-300)
    out = x * scale
    # the origin of an annulus with r_min > 0 has no unique projection: take +x1.
    at0 = rad[..., 0] == 0
    if bool(at0.any()):
        e = torch.zeros_like(x)
        e[..., 0] = lo
        out = torch.where(at0[..., None], e, out)
    return out


def residual_figures(arm: Kinematics, F: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(|F|, the position error |F[:min(m, 3)]|, the z error max |F[m:]|) of rows F (R, n), non-finite
    entries counted as inf (a result's ``residual``, ``position_error`` and ``z_error``)."""
    F = torch.where(torch.isfinite(F), F, torch.full_like(F, math.inf))
    z_error = F[:, arm.m :].abs().amax(-1) if arm.r else torch.zeros(len(F), dtype=F.dtype, device=F.device)
    return torch.linalg.vector_norm(F, dim=-1), torch.linalg.vector_norm(F[:, : min(arm.m, 3)], dim=-1), z_error
