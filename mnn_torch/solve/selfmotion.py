"""The best point of a criterion along the self-motion manifold (one redundant degree, r = 1).

Newton on F = (f, g) ends on the stationary point of phi nearest its start; for manipulability
(or the joint limits' soft minimum) the self-motion manifold of a pose can hold several, and the one
nearest home need not be the best. :func:`trace_best` walks the manifold through the pose's
answer near a start, both ways, in steps of ``step`` rad along its unit tangent (the null
vector of J), each step projected back onto f(q) = x (Gauss-Newton, minimum norm), until a
joint limit, a failed projection, the walk's length or a closed loop ends it, and keeps the
sample of least phi. Newton on F from that sample then gives the best stationary point of the
manifold's component (to within a step of its basin). A choice between samples whose phi
agree to :data:`~mnn_torch.kinematics.primary.TIE_REL` keeps the earlier one: the pick does not
flip with the last bits of a CPU.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from ..kinematics.base import Kinematics
from ..kinematics.primary import TIE_REL
from .pose import pose_near, task_error_and_jacobian

__all__ = ["TraceResult", "trace_best", "TRACE_STEP", "TRACE_LENGTH"]

#: Step along the self-motion manifold (rad, joint space).
TRACE_STEP = 0.1
#: Longest walk each way (rad): a Panda joint spans at most 5.8 rad.
TRACE_LENGTH = 6.0
#: Largest task error of a projected sample.
TRACE_TOL = 1e-9


@dataclass
class TraceResult:
    """q (R, n) the sample of least phi (the start's projection where nothing beat it); phi (R,);
    on_manifold (R,) the start was projected onto f(q) = x inside the limits (else q is that
    failed projection and phi inf); samples (R,) how many samples were compared."""

    q: Tensor
    phi: Tensor
    on_manifold: Tensor
    samples: Tensor


def _tangent(arm: Kinematics, q: Tensor, ref: Tensor | None) -> Tensor:
    """The unit null vector of J at q (R, n), turned to point along ``ref`` (R, n) if given."""
    N = arm.null_space(q)[..., 0]
    t = N / torch.clamp(torch.linalg.vector_norm(N, dim=-1, keepdim=True), min=1e-300)
    if ref is not None:
        t = torch.where(((t * ref).sum(-1) < 0)[:, None], -t, t)
    return t


def _lower(a: Tensor, b: Tensor) -> Tensor:
    """a < b beyond the tie tolerance :data:`TIE_REL` (relative to b); any finite a is below b = inf."""
    return a < torch.where(torch.isfinite(b), b - TIE_REL * b.abs(), torch.full_like(b, torch.inf))


def _project(arm: Kinematics, x: Tensor, q: Tensor, iters: int = 4) -> tuple[Tensor, Tensor]:
    """Gauss-Newton, minimum-norm steps dq = -J^T (J J^T)^-1 e onto f(q) = x, at most ``iters``
    (fewer once every row is within :data:`TRACE_TOL`). Returns (q, |e|)."""
    e, J = task_error_and_jacobian(arm, q, x)
    err = torch.linalg.vector_norm(e, dim=-1)
    for _ in range(iters):
        if not bool((err > TRACE_TOL).any()):
            break
        sol = torch.linalg.solve_ex(J @ J.transpose(-1, -2), e[..., None])[0]
        q = q - (J.transpose(-1, -2) @ sol)[..., 0]
        e, J = task_error_and_jacobian(arm, q, x)
        err = torch.linalg.vector_norm(e, dim=-1)
    return q, err


@torch.no_grad()
def trace_best(arm: Kinematics, x: Tensor, q_start: Tensor, q0: Tensor, step: float = TRACE_STEP,
               length: float = TRACE_LENGTH, downhill: bool = False) -> TraceResult:
    """The sample of least phi(.; q0) along the self-motion manifold of each target x (R, x_dim)
    through the answer of the pose alone near q_start (R, n) (:func:`pose_near`). Only arms with
    one redundant degree (r = 1): the manifold is a curve. See the module docstring.

    ``downhill``: each way's walk also ends at the first sample where phi rises (beyond the
    tie tolerance): from a maximum of phi, the two walks end just past the minima on either
    side, at a fraction of the full length's cost."""
    if arm.r != 1:
        raise ValueError(f"trace_best walks a one-dimensional self-motion manifold (r = 1), this arm has r = {arm.r}")
    lo, hi = arm.joint_limits(x.dtype, x.device)
    q, on, _ = pose_near(arm, x, q_start, TRACE_TOL)
    R = len(x)
    phi0 = arm.criterion(q, q0)
    # both ways walk in one batch: rows [0, R) along +t, rows [R, 2 R) along -t
    x2, q2, q02, on2 = x.repeat(2, 1), q.repeat(2, 1), q0.repeat(2, 1), on.repeat(2)
    phi2, inf = phi0.repeat(2), torch.full((2 * R,), torch.inf, dtype=x.dtype, device=x.device)
    best_q, best_phi = q2.clone(), torch.where(on2 & torch.isfinite(phi2), phi2, inf)
    samples = torch.zeros(2 * R, dtype=torch.int64, device=x.device)
    cur, alive, prev = q2.clone(), on2.clone(), phi2
    t = _tangent(arm, q, None)
    t = torch.cat([t, -t])
    for k in range(int(round(length / step))):
        idx = torch.nonzero(alive)[:, 0]
        if not len(idx):
            break
        qa, err = _project(arm, x2[idx], cur[idx] + step * t[idx])
        ok = torch.isfinite(err) & (err <= TRACE_TOL) & ((qa >= lo) & (qa <= hi)).all(-1)
        closed = torch.linalg.vector_norm(qa - q2[idx], dim=-1) < 0.5 * step if k >= 2 else torch.zeros_like(ok)
        ok = ok & ~closed
        phi = torch.where(ok, arm.criterion(qa, q02[idx]), inf[idx])  # inf where the sample is not kept
        better = _lower(phi, best_phi[idx])
        best_q[idx] = torch.where(better[:, None], qa, best_q[idx])
        best_phi[idx] = torch.where(better, phi, best_phi[idx])
        samples[idx] += ok.to(torch.int64)
        if downhill:
            p = prev[idx]
            ok = ok & ~(phi > p + TIE_REL * p.abs())
            prev[idx] = torch.where(ok, phi, p)
        keep = idx[ok]
        cur[keep] = qa[ok]
        t[keep] = _tangent(arm, qa[ok], t[keep])
        alive[idx] = ok
    # the -t way's best replaces the +t way's only where it is lower beyond the tie tolerance
    bp, bm = best_phi[:R], best_phi[R:]
    minus = _lower(bm, bp)
    return TraceResult(torch.where(minus[:, None], best_q[R:], best_q[:R]), torch.where(minus, bm, bp), on,
                       on.to(torch.int64) + samples[:R] + samples[R:])
