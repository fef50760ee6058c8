"""The redundancy criteria phi of a URDF chain (``arm.criterion``; docs/criteria.md).

A redundant arm (r = n - m > 0) reaches a pose on a whole self-motion manifold; the extended
model picks one posture on it as a stationary point of phi there: g = N^T grad phi = 0 (eq. 6)
closes F = (f, g) (eq. 2) into n equations. phi = sum_k w_k phi_k over:
- displacement, 1/2 sum a_i (q_i - q0_i)^2 (eq. 5): the posture nearest q0, the paper's;
- joint_limits, (1/p) log sum m^-p over the 2 n margins m to the limits, p =
  :data:`JOINT_LIMITS_POWER`: a soft minimum, -log of the smallest margin to within log(2 n) / p;
- manipulability, -log sqrt(det(J J^T)) of the task Jacobian: its minima are the
  manipulability's maxima.
Newton on F needs J_F, whose optimality rows take phi's Hessian along N: analytic for the first
two (diagonal plus rank one), central differences of the analytic gradient for manipulability.
Each function takes the chain (a :class:`~mnn_torch.kinematics.chain.SerialChain`) first;
the chain's methods of the same names call them.
"""

from __future__ import annotations

import math
from typing import Optional

import torch

from .base import check_positive_finite
from .staged import contract_hessian
from .urdf import URDFError

__all__ = ["CRITERIA", "DEFAULT_CRITERIA", "HESSIAN_STEP", "JOINT_LIMITS_POWER", "criterion", "criterion_grad",
           "criterion_hessian", "criterion_hessian_along", "criterion_names", "criterion_record", "parse_criteria"]

#: The joint step (rad) of the manipulability Hessian's central differences of its analytic gradient.
HESSIAN_STEP = 1e-5

#: p of the joint-limit criterion's soft minimum of the margins, (1/p) log sum m^-p: within
#: log(2 n) / p of -log of the smallest margin. Measured on the Panda box preset's pose targets
#: (docs/criteria.md): the smallest margin at least TRAC-IK Distance's on 67 / 91 / 95 / 97.5 / 99%
#: of them at p = 1 / 8 / 16 / 32 / 64, with Newton's convergence slower the larger p (the
#: curvature of the soft minimum grows with p where the nearest limit changes joint).
JOINT_LIMITS_POWER = 32.0

#: The redundancy criteria phi of a URDF chain (``arm.criterion``): see :func:`criterion`.
CRITERIA = ("displacement", "joint_limits", "manipulability")
DEFAULT_CRITERIA = (("displacement", 1.0),)


def criterion_names(names) -> list:
    """``arm.criterion`` (None, a name or a list of names) as a list (None: [])."""
    return [] if names is None else [names] if isinstance(names, str) else list(names)


def criterion_record(names) -> dict:
    """What a set or checkpoint records of the criteria ``names`` (:func:`criterion_names`) beyond
    their names: the joint-limit soft minimum's p (``joint_limits_power``), as one made with
    another p resolves the redundancy by another phi; {} without joint_limits."""
    return {"joint_limits_power": JOINT_LIMITS_POWER} if "joint_limits" in criterion_names(names) else {}


def parse_criteria(names, weights) -> tuple:
    """((name, weight), ...) from ``arm.criterion`` (a name or a list) and ``criterion_weights``."""
    if names is None:
        if weights is not None:
            raise URDFError("criterion_weights goes with criterion (a list of names)")
        return DEFAULT_CRITERIA
    names = criterion_names(names)
    if not names or any(c not in CRITERIA for c in names) or len(set(names)) != len(names):
        raise URDFError(f"criterion must be one or more distinct of {', '.join(CRITERIA)}, got {names}")
    weights = [1.0] * len(names) if weights is None else list(weights)
    if len(weights) != len(names):
        raise URDFError(f"criterion_weights needs one weight per criterion ({len(names)}), got {len(weights)}")
    weights = check_positive_finite("criterion_weights", weights, URDFError)
    return tuple((c, float(w)) for c, w in zip(names, weights))


# ------------------------------------------------------------ joint limits
def _margin_parts(chain, q: torch.Tensor):
    """(m, w, lse) of the joint-limit criterion: the margins m (..., n, 2) to the lower and the
    upper limit (q held a hair inside, 1e-9 of the range, so a clamped iterate on a limit stays
    finite; dm/dq is +1 and -1), the weights w (..., n, 2) = softmax of -p log m over the finite
    margins (0 for a joint without finite limits), and lse (...) = log sum m^-p (phi = lse / p).
    An arm with no finite limit has w = 0 and lse = 0."""
    lo, hi = chain.joint_limits(q.dtype, q.device)
    finite = torch.isfinite(lo) & torch.isfinite(hi)
    lo_f, hi_f = torch.where(finite, lo, -1.0), torch.where(finite, hi, 1.0)
    span = hi_f - lo_f
    qc = torch.minimum(torch.maximum(q, lo_f + 1e-9 * span), hi_f - 1e-9 * span)
    m = torch.stack([qc - lo_f, hi_f - qc], -1)
    if not bool(finite.any()):
        return m, torch.zeros_like(m), torch.zeros(q.shape[:-1], dtype=q.dtype, device=q.device)
    s = torch.where(finite[:, None], -JOINT_LIMITS_POWER * torch.log(m), -math.inf)
    lse = torch.logsumexp(s.flatten(-2), -1)
    return m, torch.exp(s - lse[..., None, None]), lse


def _margin_grad(m: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """dphi/dq of the joint-limit criterion from :func:`_margin_parts`: sum over the two
    margins of w (-dm/dq) / m. Returns: (..., n)."""
    return w[..., 1] / m[..., 1] - w[..., 0] / m[..., 0]


# ------------------------------------------------------------ manipulability
def _manipulability_phi(chain, q: torch.Tensor) -> torch.Tensor:
    """-log sqrt(det(J J^T)) of the task Jacobian (J_v, and J_w for a pose): small where the
    arm is far from singular; +inf where J J^T is singular. Returns: (...)."""
    J = chain.jacobian(q)
    L, info = torch.linalg.cholesky_ex(J @ J.transpose(-1, -2))
    d = torch.diagonal(L, dim1=-2, dim2=-1)
    phi = -torch.log(torch.clamp(d, min=1e-300)).sum(-1)
    return torch.where(info == 0, phi, torch.full_like(phi, math.inf))


def _manipulability_grad(chain, q: torch.Tensor, axes_jv: Optional[tuple] = None) -> torch.Tensor:
    """d phi / dq of :func:`_manipulability_phi`, analytic: d log det(A) = tr(A^-1 dA), A = J J^T,
    so dphi/dq_k = -sum_i M_i . dJ[:, i]/dq_k with M = (A^-1 J)^T (n, m), contracted with the
    chain's first derivatives of J (:func:`~mnn_torch.kinematics.staged.contract_hessian`; no
    autograd). NaN where J J^T is singular. ``axes_jv``: the axes z and J_v (..., n, 3) of q's
    forward pass where the caller has them (Newton's stage), else computed. Returns: (..., n)."""
    if axes_jv is None:
        pj, z, p_tip, _ = chain._forward(q)
        Jv = chain._jv(pj, z, p_tip)
    else:
        z, Jv = axes_jv
    J = Jv.transpose(-1, -2) if chain.task == "position" else torch.cat([Jv, z], -1).transpose(-1, -2)
    L, info = torch.linalg.cholesky_ex(J @ J.transpose(-1, -2))
    M = torch.cholesky_solve(J, L).transpose(-1, -2)
    grad = -contract_hessian(chain, M, z, Jv)[..., 0, :]
    return torch.where((info == 0)[..., None] & torch.isfinite(grad), grad, torch.full_like(grad, math.nan))


def _manipulability_grad_change(chain, q: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
    """d grad phi / ds along each direction (rows of u (..., k, n)) of :func:`_manipulability_phi`,
    by central differences of the analytic gradient (step :data:`HESSIAN_STEP`, all 2k points
    in one batched call): truncation ~ step^2 |phi'''| and rounding ~ 1e-16 |grad| / step, both
    near 1e-10 of the entries; Newton on F then still converges to 1e-10 (the residual F
    itself is exact). (The analytic form would need the chain's second derivatives of J.)
    Returns: (..., k, n)."""
    k = u.shape[-2]
    g = _manipulability_grad(chain, torch.cat([q[..., None, :] + HESSIAN_STEP * u, q[..., None, :] - HESSIAN_STEP * u], -2))
    return (g[..., :k, :] - g[..., k:, :]) / (2.0 * HESSIAN_STEP)


def _manipulability_hessian(chain, q: torch.Tensor) -> torch.Tensor:
    """d^2 phi / dq^2 of :func:`_manipulability_phi`: the gradient's change along each joint
    (:func:`_manipulability_grad_change`), symmetrised. Returns: (..., n, n)."""
    H = _manipulability_grad_change(chain, q, torch.eye(chain.n, dtype=q.dtype, device=q.device))  # row l: d grad / dq_l
    return 0.5 * (H + H.transpose(-1, -2))


# ------------------------------------------------------------ phi, its gradient and Hessian
def criterion(chain, q: torch.Tensor, q0: torch.Tensor) -> torch.Tensor:
    """phi = sum_k w_k phi_k over ``chain.criteria`` (:data:`CRITERIA`): displacement
    1/2 sum a_i (q_i - q0_i)^2; joint_limits (1/p) log sum m^-p over the 2 n margins m to the
    joints' limits, p = :data:`JOINT_LIMITS_POWER` (a soft minimum: -log of the smallest margin
    to within log(2 n) / p, +inf on a limit; its minimum keeps the arm as far from its nearest
    limit as the pose allows); manipulability -log sqrt(det(J J^T)) (its minimum is the
    manipulability's maximum). q, q0: (..., n). Returns: (...)."""
    chain._check(q)
    chain._check(q0, "q0")
    out = torch.zeros(q.shape[:-1], dtype=q.dtype, device=q.device)
    for name, w in chain.criteria:
        if name == "displacement":
            out = out + w * 0.5 * (chain.constants(q.dtype, q.device)["a"] * (q - q0) ** 2).sum(-1)
        elif name == "joint_limits":
            out = out + w * _margin_parts(chain, q)[2] / JOINT_LIMITS_POWER
        else:
            out = out + w * _manipulability_phi(chain, q)
    return out


def criterion_grad(chain, q: torch.Tensor, q0: torch.Tensor, axes_jv: Optional[tuple] = None) -> torch.Tensor:
    """dphi/dq: displacement a_i (q_i - q0_i), joint_limits (:func:`_margin_grad`), manipulability
    (:func:`_manipulability_grad`, given ``axes_jv`` from the caller's forward pass). Returns: (..., n)."""
    chain._check(q)
    chain._check(q0, "q0")
    out = torch.zeros_like(q)
    for name, w in chain.criteria:
        if name == "displacement":
            out = out + w * chain.constants(q.dtype, q.device)["a"] * (q - q0.to(q))
        elif name == "joint_limits":
            m, wt, _ = _margin_parts(chain, q)
            out = out + w * _margin_grad(m, wt)
        else:
            out = out + w * _manipulability_grad(chain, q, axes_jv)
    return out


def _hessian_parts(chain, q: torch.Tensor):
    """phi's Hessian as diag(d) - sum_k c_k v_k v_k^T + manipulability's weight times its own:
    (d (..., n), [(c_k, v_k (..., n)), ...], that weight or None where it is not a criterion).
    Displacement: d = a. joint_limits: d = (1 + p) sum w / m^2, one rank-one term c = p with
    v its gradient (the soft minimum's p (diag w - w w^T) on -log m)."""
    diag, outer, manip = torch.zeros_like(q), [], None
    for name, w in chain.criteria:
        if name == "displacement":
            diag = diag + w * chain.constants(q.dtype, q.device)["a"]
        elif name == "joint_limits":
            m, wt, _ = _margin_parts(chain, q)
            diag = diag + w * (1.0 + JOINT_LIMITS_POWER) * (wt / m**2).sum(-1)
            outer.append((w * JOINT_LIMITS_POWER, _margin_grad(m, wt)))
        else:
            manip = w
    return diag, outer, manip


def criterion_hessian(chain, q: torch.Tensor) -> torch.Tensor:
    """d^2 phi / dq^2 (..., n, n) (:func:`_hessian_parts`; manipulability's by differences of
    its analytic gradient)."""
    diag, outer, manip = _hessian_parts(chain, q)
    H = torch.diag_embed(diag)
    for c, v in outer:
        H = H - c * v[..., :, None] * v[..., None, :]
    return H if manip is None else H + manip * _manipulability_hessian(chain, q)


def criterion_hessian_along(chain, q: torch.Tensor, N: torch.Tensor) -> torch.Tensor:
    """H N, phi's Hessian at q times the columns of N (..., n, r): what J_F's optimality rows
    need (N^T H = (H N)^T, H symmetric). The diagonal and rank-one parts multiply;
    manipulability takes the directional central difference of its analytic gradient along
    each unit column, 2 r gradients instead of the full Hessian's 2 n. Returns: (..., n, r)."""
    diag, outer, manip = _hessian_parts(chain, q)
    out = diag[..., :, None] * N
    for c, v in outer:
        out = out - c * v[..., :, None] * (v[..., :, None] * N).sum(-2, keepdim=True)
    if manip is not None:
        size = torch.linalg.vector_norm(N, dim=-2, keepdim=True)  # (..., 1, r)
        u = (N / torch.clamp(size, min=1e-300)).transpose(-1, -2)  # (..., r, n) unit directions
        Hu = _manipulability_grad_change(chain, q, u).transpose(-1, -2)  # (..., n, r)
        out = out + manip * Hu * size
    return out
