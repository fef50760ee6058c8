"""Numerical inverse kinematics: the constrained (extended) Newton solver and
the classical rate-control laws it is compared with.

The paper (section 2, paper.md section 1) makes the redundant problem square by
appending the optimality condition g(q) = N^T dphi/dq = 0 to the task: solve
F(q; q0) = (x, z), F = (f, g), eq. (2). :func:`solve_extended` does this for a
batch of targets with a damped (Levenberg-Marquardt) Newton iteration on J_F,
warm-started, and reports per target whether it converged; it never hides a
target it could not solve (out of reach, at a singularity).

:func:`pinv_rate` and :func:`dls_rate` are the resolved-rate laws of eq. (1)
and its damped least-squares variant, used as baselines by the control
experiments.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from .kinematics import PlanarArm

__all__ = [
    "SolveResult",
    "solve_extended",
    "solve_sequences",
    "pinv_rate",
    "dls_rate",
    "nearest_reachable",
]


@dataclass
class SolveResult:
    """Per-target result of a batched solve.

    q: (..., n) joint solution (the last iterate where not converged);
    residual: (...) Euclidean norm of F(q) - (x, z);
    iterations: (...) Newton iterations used;
    converged: (...) bool, residual <= tol.
    """

    q: torch.Tensor
    residual: torch.Tensor
    iterations: torch.Tensor
    converged: torch.Tensor


def _targets(arm: PlanarArm, x: torch.Tensor, z: torch.Tensor | None) -> torch.Tensor:
    if x.shape[-1] != 2:
        raise ValueError(f"x must have shape (..., 2), got {tuple(x.shape)}")
    if z is None:
        z = torch.zeros(*x.shape[:-1], arm.r, dtype=x.dtype, device=x.device)
    if z.shape[-1] != arm.r:
        raise ValueError(f"z must have shape (..., {arm.r}) for this arm, got {tuple(z.shape)}")
    return torch.cat([x, z.to(x)], dim=-1)


@torch.no_grad()
def solve_extended(
    arm: PlanarArm,
    x: torch.Tensor,
    q_init: torch.Tensor,
    q0: torch.Tensor | None = None,
    z: torch.Tensor | None = None,
    tol: float = 1e-10,
    max_iter: int = 100,
    max_step: float = 0.5,
    damping: float = 1e-9,
) -> SolveResult:
    """Solve F(q; q0) = (x, z) for a batch of targets.

    Levenberg-Marquardt on the square system: dq = -(J_F^T J_F + lam D)^-1 J_F^T r
    with D = I + diag(J_F^T J_F), lam adapted per target (shrunk on success,
    grown on failure), and each step clipped to ``max_step`` rad (inf-norm) so
    the iterate stays on the branch of the warm start. Near a regular solution
    lam -> 0 and the step is Newton's, so convergence is quadratic.

    Args:
        x: (..., 2) end-effector targets.
        q_init: (..., n) warm start (also selects the IK branch).
        q0: (..., n) reference posture of phi (eq. 5); default ``q_init``.
        z: (..., n-2) constraint values; default 0 (phi optimal).
        tol: residual norm for convergence (1e-10 suits float64).
    Returns:
        :class:`SolveResult` with per-target q, residual, iterations, converged.
    """
    target = _targets(arm, x, z)
    batch = target.shape[:-1]
    n = arm.n
    q = q_init.to(x).expand(*batch, n).reshape(-1, n).clone()
    q0 = q.clone() if q0 is None else q0.to(x).expand(*batch, n).reshape(-1, n)
    target = target.reshape(-1, n)
    eye = torch.eye(n, dtype=x.dtype, device=x.device)
    lam = torch.full(q.shape[:-1], float(damping), dtype=x.dtype, device=x.device)
    r = arm.extended(q, q0) - target
    res = torch.linalg.vector_norm(r, dim=-1)
    iters = torch.zeros(q.shape[:-1], dtype=torch.long, device=x.device)
    # Work only on the rows still iterating: solved rows drop out of the batch.
    idx = torch.nonzero((res > tol) & torch.isfinite(res)).flatten()
    for _ in range(max_iter):
        if idx.numel() == 0:
            break
        qa, q0a, ra, resa, lama = q[idx], q0[idx], r[idx], res[idx], lam[idx]
        JF = arm.extended_jacobian(qa, q0a)
        JFt = JF.transpose(-1, -2)
        JtJ = JFt @ JF
        A = JtJ + lama[:, None, None] * (eye + torch.diag_embed(torch.diagonal(JtJ, dim1=-2, dim2=-1)))
        dq = -torch.linalg.solve(A, (JFt @ ra[:, :, None])[:, :, 0])
        big = dq.abs().amax(-1, keepdim=True)
        dq = dq * torch.clamp(max_step / big.clamp_min(1e-300), max=1.0)
        q_new = qa + dq
        r_new = arm.extended(q_new, q0a) - target[idx]
        res_new = torch.linalg.vector_norm(r_new, dim=-1)
        better = (res_new < resa) & torch.isfinite(res_new)
        q[idx] = torch.where(better[:, None], q_new, qa)
        r[idx] = torch.where(better[:, None], r_new, ra)
        res[idx] = torch.where(better, res_new, resa)
        lama = torch.where(better, (lama / 4).clamp_min(1e-15), lama * 8)
        lam[idx] = lama
        iters[idx] += 1
        keep = (res[idx] > tol) & (lama < 1e12) & torch.isfinite(res[idx])
        idx = idx[keep]
    q, res, iters = q.reshape(*batch, n), res.reshape(batch), iters.reshape(batch)
    converged = res <= tol
    return SolveResult(q=q, residual=res, iterations=iters, converged=converged)


@dataclass
class SequenceSolve:
    """Solutions along sequences. Shapes (S, K, ...) for S sequences of K points."""

    q: torch.Tensor
    q0: torch.Tensor
    residual: torch.Tensor
    iterations: torch.Tensor
    converged_mask: torch.Tensor  # (S, K) bool: the solver converged
    kept: torch.Tensor  # (S, K) bool: converged and on the branch of the sequence


#: The reference posture q0 of phi (eq. 5) along a path: the previous
#: solution (the paper's "joint displacement between two successive points")
#: or the fixed home posture. The one list; config validation uses it.
Q0_MODES = ("previous", "fixed")


@torch.no_grad()
def solve_sequences(
    arm: PlanarArm,
    x: torch.Tensor,
    z: torch.Tensor,
    home: torch.Tensor,
    q0_mode: str = "previous",
    tol: float = 1e-10,
    max_iter: int = 100,
    max_joint_step: float = 0.75,
    progress=None,
) -> SequenceSolve:
    """Solve ordered paths point by point, all sequences in one batch.

    x: (S, K, 2), z: (S, K, n-2), home: (n,) start posture (and the fixed q0).
    q0_mode ``previous``: q0 of point k is the solution at the last kept point
    (the home posture for the first), the paper's "joint displacement between
    two successive points"; ``fixed``: q0 = home everywhere.
    Each point is warm-started from the last kept solution, which keeps one IK
    branch; a point that does not converge, or whose solution jumps more than
    ``max_joint_step`` rad (any joint) from the last kept point (a switch to
    another branch of the self-motion manifold), is not kept. The first point
    of a sequence is exempt from the jump rule: it starts from ``home``.
    ``progress(k, K)`` is called after each of the K sequential steps.
    """
    if q0_mode not in Q0_MODES:
        raise ValueError(f"q0_mode must be one of {', '.join(Q0_MODES)}, got {q0_mode!r}")
    S, K = x.shape[:2]
    home = home.to(x).expand(S, arm.n).clone()
    last = home.clone()
    started = torch.zeros(S, dtype=torch.bool, device=x.device)
    qs, q0s, res, its, conv, kept = [], [], [], [], [], []
    for k in range(K):
        q0 = last if q0_mode == "previous" else home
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
        if progress is not None:
            progress(k + 1, K)
        last = torch.where(ok[:, None], sol.q, last)
        started = started | ok
    return SequenceSolve(
        q=torch.stack(qs, 1),
        q0=torch.stack(q0s, 1),
        residual=torch.stack(res, 1),
        iterations=torch.stack(its, 1),
        converged_mask=torch.stack(conv, 1),
        kept=torch.stack(kept, 1),
    )


def pinv_rate(J: torch.Tensor, xdot: torch.Tensor, v: torch.Tensor | None = None) -> torch.Tensor:
    """q_dot = J^+ x_dot + (I - J^+ J) v, eq. (1). J: (..., 2, n), xdot: (..., 2), v: (..., n)."""
    Jp = torch.linalg.pinv(J)
    qd = (Jp @ xdot[..., None])[..., 0]
    if v is not None:
        eye = torch.eye(J.shape[-1], dtype=J.dtype, device=J.device)
        qd = qd + ((eye - Jp @ J) @ v[..., None])[..., 0]
    return qd


def dls_rate(J: torch.Tensor, xdot: torch.Tensor, damping: float = 0.05) -> torch.Tensor:
    """Damped least squares q_dot = J^T (J J^T + lam^2 I)^-1 x_dot. Shapes as :func:`pinv_rate`."""
    eye = torch.eye(J.shape[-2], dtype=J.dtype, device=J.device)
    A = J @ J.transpose(-1, -2) + (damping**2) * eye
    return (J.transpose(-1, -2) @ torch.linalg.solve(A, xdot[..., None]))[..., 0]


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
