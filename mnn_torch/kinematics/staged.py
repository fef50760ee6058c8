"""The staged extended residual and Jacobian of a URDF chain: what Newton evaluates.

:func:`extended_residual_staged` splits a Newton evaluation in two: the residual (one forward
pass, J, the null-space LU, g = N^T grad phi) and, on request and for chosen rows only, J_F
from the same tensors, so a solver forms J_F only where it goes on iterating. Without autograd
the hot loops write into preallocated tensors (forward pass, cross products, J_F) and the LU
input is built column-major; under autograd the same arithmetic runs through torch.stack /
torch.cat.

dg/dq is analytic: for revolute joints dJ_v[:, i]/dq_k = z_min(i,k) x J_v[:, max(i,k)] and
dz_i/dq_k = z_k x z_i (k < i), so with lam = J_a^-T grad(phi)_a: dg_c/dq_k = -lam^T (dJ/dq_k)
N_c + (H N)_kc, H phi's Hessian (a_k N_kc for the displacement), (+ g tr(J_a^-1 dJ_a/dq_k) for
the cofactor, from d det = det tr(A^-1 dA)). The lam term is two small batched matmuls (an
n x n table per sample), the trace term prefix/suffix sums over the joints
(:func:`contract_hessian`); dJ/dq (m x n x n) is never formed and nothing loops over the
batch. Where J is exactly rank deficient (a zero LU pivot, e.g. a stretched arm at q = 0) every
cofactor is 0, N = 0 and those rows of dg/dq take a slow exact path (multilinearity of det, no
inverse). Baillieul's basis (r > 1) is undefined where J_a is singular (non-finite there), as
its formula says. Each function takes the chain (a
:class:`~mnn_torch.kinematics.chain.SerialChain`) first.
"""

from __future__ import annotations

from typing import Optional

import torch

from .rotations import cross3

__all__ = ["contract_hessian", "extended_jacobian", "extended_residual_staged"]


def _dot(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Dot product over a last dim of size 3 (broadcasting), as three products and two sums
    (a reduction over a dimension of 3 is measured 3x slower). Returns: (...)."""
    a0, a1, a2 = a.unbind(-1)
    b0, b1, b2 = b.unbind(-1)
    return a0 * b0 + a1 * b1 + a2 * b2


def extended_jacobian(chain, q: torch.Tensor, q0: torch.Tensor) -> torch.Tensor:
    """d(task_error, g)/dq, analytic. q, q0: (..., n). Returns: (..., n, n).

    Task rows: J_v (position) or [J_v; R^T J_w] (pose; exact at zero
    orientation error). Constraint rows: dg/dq exactly (module docstring).
    """
    return _jacobian_stage(chain, _stage(chain, q, q0)[3])


def extended_residual_staged(chain, q: torch.Tensor, q0: torch.Tensor, x: torch.Tensor, z: torch.Tensor):
    """The extended residual (..., n) and ``jacobian(rows=None)``, a function that returns
    extended_jacobian at q[rows] ((R, n, n); rows: an index tensor into the first batch
    dimension, None for every row) from this evaluation's forward pass and factorisation.
    For a solver that needs J_F only at the rows that go on iterating."""
    p, R, g, parts = _stage(chain, q, q0)
    r = torch.cat([chain._task_error_from(p, R, x), g - z.to(g)], dim=-1)

    def jacobian(rows: Optional[torch.Tensor] = None) -> torch.Tensor:
        return _jacobian_stage(chain, parts if rows is None else tuple(t[rows] for t in parts))

    return r, jacobian


def _stage(chain, q: torch.Tensor, q0: torch.Tensor):
    """One forward pass and one null-space factorisation. Returns tip p, R, g and the
    tuple of tensors _jacobian_stage reads (each batch-first)."""
    chain._check(q0, "q0")
    pj, z, p_tip, R = chain._forward(q)
    Jv = chain._jv(pj, z, p_tip)  # (..., n, 3)
    padded = None
    if torch.is_grad_enabled() and q.requires_grad:
        J = Jv.transpose(-1, -2) if chain.task == "position" else torch.cat([Jv, z], -1).transpose(-1, -2)
    else:
        # J (..., m, n) as the first m rows of one buffer; for r = 1 its last row is the LU's
        # padding column, so the buffer's transpose is [J^T, (1..n)], column-major.
        n, m = chain.n, chain.m
        buf = torch.empty(*q.shape[:-1], m + 1 if chain.r == 1 else m, n, dtype=q.dtype, device=q.device)
        buf[..., :3, :] = Jv.transpose(-1, -2)
        if chain.task == "pose":
            buf[..., 3:6, :] = z.transpose(-1, -2)
        J = buf[..., :m, :]
        if chain.r == 1:
            buf[..., m, :] = chain._pad_column(q.dtype, q.device)
            padded = buf.transpose(-1, -2)
    N, fac = chain._null(J, padded)
    gphi = chain.criterion_grad(q, q0, (z, Jv))
    g = (N * gphi[..., :, None]).sum(-2)  # (..., r)
    # q last: phi's Hessian term is formed in _jacobian_stage, only at the rows that need J_F
    return p_tip, R, g, (z, Jv, J, R, N, g, gphi) + fac + (q,)


def _jacobian_stage(chain, parts) -> torch.Tensor:
    """J_F (..., n, n) from the tensors of _stage. See extended_jacobian."""
    z, Jv, J, R, N, g, gphi, LU, piv, q = parts
    n, m = chain.n, chain.m
    NtH = chain.criterion_hessian_along(q, N).transpose(-1, -2)
    if chain.r == 1:
        # dg_k = sum_i M_i . dJ[:, i]/dq_k + a_k N_k with M_i = -N_i lam + g mu_i, mu_i the row of
        # J_P^-1 that belongs to joint i (0 for s): the g mu term is g tr(J_P^-1 dJ_P/dq_k).
        eye = torch.eye(n, dtype=z.dtype, device=z.device).expand(*LU.shape[:-2], n, n)
        mu = torch.linalg.lu_solve(LU, piv, eye)[..., :m, :].transpose(-1, -2)  # (..., n, m)
        lam = (mu * gphi[..., :, None]).sum(-2)  # J_P^-T gphi_P
        M = -N * lam[..., None, :] + g[..., None] * mu
        dg = contract_hessian(chain, M, z, Jv) + NtH
        singular = ~torch.isfinite(dg).all(-1).all(-1)
        if bool(singular.any()):  # rank J < m exactly (e.g. a stretched arm): the slow exact path
            dg = dg.clone()
            dg[singular] = _dg_cofactor_by_minors(chain, z[singular], Jv[singular], gphi[singular])
    else:
        lam = torch.linalg.lu_solve(LU, piv, gphi[..., chain._prim, None], adjoint=True)[..., 0]  # (..., m)
        # G[i, k] = lam . dJ[:, i]/dq_k = w_i . Jv_k (i <= k), u_i . z_k (i > k), with
        # w_i = lam_v x z_i and u_i = Jv_i x lam_v (+ z_i x lam_w): two small batched matmuls.
        lam_v = lam[..., None, :3]
        u = cross3(Jv, lam_v)
        if chain.task == "pose":
            u = u + cross3(z, lam[..., None, 3:])
        up, low = _masks(chain, z.dtype, z.device)
        G = (cross3(lam_v, z) @ Jv.transpose(-1, -2)) * up + (u @ z.transpose(-1, -2)) * low
        dg = NtH - N.transpose(-1, -2) @ G
    JF = torch.empty(*Jv.shape[:-2], n, n, dtype=Jv.dtype, device=Jv.device)
    JF[..., :3, :] = J[..., :3, :]
    if chain.task == "pose":
        JF[..., 3:6, :] = R.transpose(-1, -2) @ J[..., 3:6, :]
    JF[..., m:, :] = dg
    return JF


def _dg_cofactor_by_minors(chain, z: torch.Tensor, Jv: torch.Tensor, gphi: torch.Tensor) -> torch.Tensor:
    """dg/dq for r = 1 where N = 0 (rank J < m): sum_i gphi_i dN_i/dq_k with d det(A)/dq_k =
    sum_c det(A, column c replaced by dA[:, c]/dq_k) (multilinearity; no inverse). Rows: (R, n, 3).
    Returns: (R, 1, n). O(n^2 m) determinants per row: only for the rare exactly singular rows."""
    n, m = chain.n, chain.m
    up = _masks(chain, z.dtype, z.device)[0].bool()
    zi, Ji = z[:, :, None, :], Jv[:, :, None, :]  # index i
    zk, Jk = z[:, None, :, :], Jv[:, None, :, :]  # index k
    Hv = torch.where(up[..., None], cross3(zi, Jk), cross3(zk, Ji))  # (R, i, k, 3)
    if chain.task == "pose":
        Hw = torch.where(up[..., None], torch.zeros_like(Hv), cross3(zk, zi))
        H = torch.cat([Hv, Hw], -1)
    else:
        H = Hv
    J = torch.cat([Jv, z], -1).transpose(-1, -2)[:, :m] if chain.task == "pose" else Jv.transpose(-1, -2)
    out = torch.zeros(z.shape[0], 1, n, dtype=z.dtype, device=z.device)
    for i in range(n):
        cols = [j for j in range(n) if j != i]
        A = J[:, :, cols]  # (R, m, m)
        dA = H[:, cols].permute(0, 2, 3, 1)  # (R, k, m rows, m cols)
        total = torch.zeros(z.shape[0], n, dtype=z.dtype, device=z.device)
        for c in range(m):
            Ac = A[:, None].expand(-1, n, -1, -1).clone()
            Ac[..., c] = dA[..., c]
            total = total + torch.linalg.det(Ac)
        out[:, 0] += (-1) ** i * gphi[:, i, None] * total
    return out


def _masks(chain, dtype, device):
    """(i <= k) and (i > k) as (n, n) 0/1 tensors, cached on the chain."""
    key = ("masks", dtype, torch.device(device))
    if key not in chain._cache:
        up = torch.triu(torch.ones(chain.n, chain.n, dtype=dtype, device=device))
        chain._cache[key] = (up, 1.0 - up)
    return chain._cache[key]


def contract_hessian(chain, M: torch.Tensor, z: torch.Tensor, Jv: torch.Tensor) -> torch.Tensor:
    """T[k] = sum_i M_i . dJ[:, i]/dq_k without forming dJ/dq. M: (..., n, m). Returns: (..., 1, n).

    dJ_v[:, i]/dq_k = z_i x Jv_k (i <= k), z_k x Jv_i (i > k); dJ_w[:, i]/dq_k = z_k x z_i (k < i), so
    T[k] = Jv_k . sum_{i<=k} (Mv_i x z_i) + z_k . sum_{i>k} (Jv_i x Mv_i + z_i x Mw_i).
    """
    Mv = M[..., :3]
    pre = torch.cumsum(cross3(Mv, z), dim=-2)
    u = cross3(Jv, Mv)
    if chain.task == "pose":
        u = u + cross3(z, M[..., 3:])
    suf = u.sum(-2, keepdim=True) - torch.cumsum(u, dim=-2)  # sum over i > k
    return (_dot(Jv, pre) + _dot(z, suf))[..., None, :]
