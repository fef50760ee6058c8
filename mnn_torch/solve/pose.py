"""The pose alone, and the kind of a criterion's stationary point on the self-motion manifold.

:func:`pose_near` solves f(q) = x without the optimality rows, near a start, inside the joint
limits (the seeded solver's answer where the optimum lies beyond a limit). :func:`optimum_kind`
tells a minimum of phi on the self-motion manifold from a maximum or a saddle: g = N^T grad phi = 0
holds at all three (for manipulability, phi = -log sqrt(det(J J^T)), its maxima are the postures
of least manipulability), so an answer of Newton on F is checked by the second difference of phi
along the manifold.
"""

from __future__ import annotations

import torch
from torch import Tensor

from ..kinematics.base import Kinematics

__all__ = ["pose_near", "optimum_kind", "task_error_and_jacobian", "KIND_STEP"]

#: The step along the self-motion manifold of :func:`optimum_kind` (rad).
KIND_STEP = 1e-3


def task_error_and_jacobian(arm: Kinematics, q: Tensor, x: Tensor) -> tuple[Tensor, Tensor]:
    """The task rows alone: error e (R, m) and its Jacobian (R, m, n), J dq = -e the Newton step;
    one forward pass where the arm has them (URDF chains), else the first m rows of F's."""
    if hasattr(arm, "task_error_and_jacobian"):
        return arm.task_error_and_jacobian(q, x)
    z = torch.zeros(len(x), arm.r, dtype=x.dtype, device=x.device)
    r, J = arm.extended_residual_and_jacobian(q, q, x, z)
    return r[:, :arm.m], J[:, :arm.m]


@torch.no_grad()
def pose_near(arm: Kinematics, x: Tensor, q_start: Tensor, tol: float, max_iter: int = 30,
              max_step: float = 0.5) -> tuple[Tensor, Tensor, Tensor]:
    """The pose alone (f(q) = x, no optimality row), from q_start, inside the joint limits:
    damped least-squares steps dq = -J^T (J J^T + lam^2 I)^-1 e, each clipped to ``max_step``
    rad, where a joint on a limit whose step points out of the range loses its column (it stays
    pinned; the others make up for it). Small steps from a near start move little, so the
    answer lies near q_start. lam shrinks x0.1 per accepted step, grows x10 per rejected one.
    Returns (q (R, n), converged (R,) |e| <= tol inside the limits, iterations (R,))."""
    lo, hi = arm.joint_limits(x.dtype, x.device)
    q = torch.clamp(q_start.clone(), lo, hi)
    m = arm.m

    def task(qq, rows):
        return task_error_and_jacobian(arm, qq, x[rows])

    e, J = task(q, slice(None))
    err = torch.linalg.vector_norm(e, dim=-1)
    lam = torch.full((len(x),), 1e-3, dtype=x.dtype, device=x.device)
    its = torch.zeros(len(x), dtype=torch.int64, device=x.device)
    eye = torch.eye(m, dtype=x.dtype, device=x.device)
    active = torch.isfinite(err) & (err > tol)
    for _ in range(max_iter):
        idx = torch.nonzero(active)[:, 0]
        if not len(idx):
            break
        qa, ea, Ja, la = q[idx], e[idx], J[idx], lam[idx]
        for _pass in range(2):  # the second pass without the columns pushing out of a limit
            A = Ja @ Ja.transpose(-1, -2) + (la**2)[:, None, None] * eye
            sol = torch.linalg.solve_ex(A, ea.unsqueeze(-1))[0]
            dq = -(Ja.transpose(-1, -2) @ sol).squeeze(-1)
            dq = torch.where(torch.isfinite(dq), dq, torch.zeros_like(dq))
            out = ((qa <= lo) & (dq < 0)) | ((qa >= hi) & (dq > 0))
            if not bool(out.any()):
                break
            Ja = Ja * (~out)[:, None, :].to(Ja.dtype)
        big = dq.abs().amax(-1, keepdim=True)
        dq = dq * torch.clamp(max_step / torch.clamp(big, min=1e-300), max=1.0)
        qn = torch.clamp(qa + dq, lo, hi)
        en, Jn = task(qn, idx)
        errn = torch.linalg.vector_norm(en, dim=-1)
        better = torch.isfinite(errn) & (errn < err[idx])
        q[idx] = torch.where(better[:, None], qn, qa)
        e[idx] = torch.where(better[:, None], en, ea)
        J[idx] = torch.where(better[:, None, None], Jn, J[idx])
        err[idx] = torch.where(better, errn, err[idx])
        lam[idx] = torch.where(better, torch.clamp(la * 0.1, min=1e-6), la * 10.0)
        its[idx] += 1
        active[idx] = (err[idx] > tol) & (lam[idx] < 1e3)
    return q, (err <= tol) & arm.within_limits(q), its


@torch.no_grad()
def optimum_kind(arm: Kinematics, q: Tensor, q0: Tensor, x: Tensor, step: float = KIND_STEP) -> Tensor:
    """+1 where q (R, n), a stationary point of phi(.; q0) on the self-motion manifold of the
    targets x (R, x_dim), is a minimum along every direction of the manifold tried, -1 where phi
    decreases along one of them (a maximum or a saddle), 0 where it could not be told (the
    projection back onto the manifold failed, or phi is flat to rounding).

    Along each column t of an orthonormal basis of the null space of J: the points q +- step t
    are projected back onto f(q) = x (:func:`pose_near` to 1e-12), and the second difference
    phi(q+) + phi(q-) - 2 phi(q) is the curvature of phi along the manifold times step^2 (the
    projection keeps the points on the manifold, so the constraint's own curvature is in it).
    A relative threshold of 1e-9 of |phi| (at least 1e-12) keeps a flat direction from deciding
    by its last bits."""
    Q = torch.linalg.qr(arm.null_space(q))[0]  # (R, n, r)
    phi0 = arm.criterion(q, q0)
    kind = torch.ones(len(q), dtype=torch.int64, device=q.device)
    for c in range(Q.shape[-1]):
        t = Q[..., c]
        ends = []
        ok = torch.ones(len(q), dtype=torch.bool, device=q.device)
        for sgn in (1.0, -1.0):
            qs, conv, _ = pose_near(arm, x, q + sgn * step * t, 1e-12)
            ends.append(qs)
            ok = ok & conv
        d2 = arm.criterion(ends[0], q0) + arm.criterion(ends[1], q0) - 2.0 * phi0
        flat = d2.abs() <= torch.clamp(1e-9 * phi0.abs(), min=1e-12)
        kind = torch.where(~ok | flat, torch.zeros_like(kind), torch.where(d2 < 0, -torch.ones_like(kind), kind))
    return kind
