"""Torch operations that export to ONNX as plain arithmetic: no data-dependent branch, no
linear-algebra operator ONNX lacks (atan2 from Cephes' rational form, so3_log with its three
regimes computed for every row and selected, a Householder QR unrolled over the columns). The
seeded export's coding (:mod:`mnn_torch.export.seeded`) is built from them."""

from __future__ import annotations

import math

import torch
from torch import Tensor

__all__ = ["cross", "norm", "atan2", "so3_log", "householder"]


def cross(a: Tensor, b: Tensor) -> Tensor:
    a0, a1, a2 = a.unbind(-1)
    b0, b1, b2 = b.unbind(-1)
    return torch.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], -1)


def norm(v: Tensor) -> Tensor:
    return torch.sqrt((v * v).sum(-1, keepdim=True))


# Cephes atan (double): atan(t) = t + t^3 P(t^2) / Q(t^2) on |t| <= 0.66, and
# pi/4 + atan((t - 1) / (t + 1)) above; MOREBITS the low bits of pi/4.
ATAN_P = (-8.750608600031904122785e-1, -1.615753718733365076637e1, -7.500855792314704667340e1,
           -1.228866684490136173410e2, -6.485021904942025371773e1)
ATAN_Q = (2.485846490142306297962e1, 1.650270098316988542046e2, 4.328810604912902668951e2,
           4.853903996359136964868e2, 1.945506571482613964425e2)
MOREBITS = 6.123233995736765886130e-17


def atan01(t: Tensor) -> Tensor:
    """atan(t) for t in [0, 1] (Cephes' rational form)."""
    big = t > 0.66
    x = torch.where(big, (t - 1.0) / (t + 1.0), t)
    zz = x * x
    p = zz * ATAN_P[0] + ATAN_P[1]
    for c in ATAN_P[2:]:
        p = p * zz + c
    q = zz + ATAN_Q[0]
    for c in ATAN_Q[1:]:
        q = q * zz + c
    w = x * (zz * p / q) + x
    return torch.where(big, (math.pi / 4) + (w + 0.5 * MOREBITS), w)


def atan2(y: Tensor, x: Tensor) -> Tensor:
    """atan2(y, x) for y >= 0 (the angle in [0, pi]) from :func:`atan01` of min / max."""
    ax = x.abs()
    lo, hi = torch.minimum(y, ax), torch.maximum(y, ax)
    a = atan01(lo / torch.where(hi > 0, hi, torch.ones_like(hi)))
    a = torch.where(y > ax, (math.pi / 2) - a, a)
    return torch.where(x < 0, math.pi - a, a)


def so3_log(E: Tensor) -> Tensor:
    """:func:`~mnn_torch.kinematics.rotations.so3_log` without data-dependent branches: its
    three regimes (small angle, middle, near pi) computed for every row and selected."""
    v = 0.5 * torch.stack([E[..., 2, 1] - E[..., 1, 2], E[..., 0, 2] - E[..., 2, 0], E[..., 1, 0] - E[..., 0, 1]], -1)
    c = 0.5 * (E[..., 0, 0] + E[..., 1, 1] + E[..., 2, 2] - 1.0)
    s2 = (v * v).sum(-1)
    one = torch.ones_like(s2)
    small = (s2 < 1e-6) & (c > 0)
    near_pi = c < -0.5
    mid = ~small & ~near_pi
    f_small = 1.0 + s2 / 6.0 + 3.0 * s2 * s2 / 40.0
    s_mid = torch.sqrt(torch.where(mid, s2, one))
    f_mid = atan2(s_mid, torch.where(mid, c, torch.zeros_like(c))) / s_mid
    w = torch.where(small[..., None], f_small[..., None] * v, f_mid[..., None] * v)
    # near pi: the axis is the largest column of (E + E^T)/2 - c I = (1 - c) u u^T, its sign v's
    eye = torch.eye(3, dtype=E.dtype)
    S = 0.5 * (E + E.transpose(-1, -2)) - c[..., None, None] * eye
    k = torch.stack([S[..., 0, 0], S[..., 1, 1], S[..., 2, 2]], -1).argmax(-1)
    pick = (k[..., None] == torch.arange(3)).to(E.dtype)  # one-hot column k
    col = (S * pick[..., None, :]).sum(-1)
    col_n = norm(col)
    u = col / torch.where(near_pi[..., None], col_n, torch.ones_like(col_n))
    sign = torch.where((u * v).sum(-1, keepdim=True) < 0, -one[..., None], one[..., None])
    s_pi = torch.sqrt(torch.where(near_pi, s2, one))
    theta_pi = atan2(s_pi, torch.where(near_pi, c, -one))
    return torch.where(near_pi[..., None], sign * u * theta_pi[..., None], w)


def householder(M: Tensor, k: int):
    """Householder QR of the first k columns of M (B, d, c), every column reflected along.
    Returns (the reflected M: R in its first k columns, Q^T times the rest; R_jj (B,) each;
    the reflectors (v (B, d), beta (B,)), H_j = I - beta v v^T)."""
    d = M.shape[-2]
    diag, refl = [], []
    for j in range(k):
        below = torch.tensor([0.0] * j + [1.0] * (d - j), dtype=M.dtype)
        ej = torch.tensor([1.0 if i == j else 0.0 for i in range(d)], dtype=M.dtype)
        x = M[..., :, j] * below
        one = torch.ones_like(x[..., 0])
        alpha = -torch.where(M[..., j, j] >= 0, one, -one) * norm(x)[..., 0]
        v = x - alpha[..., None] * ej
        vv = (v * v).sum(-1)
        # v = 0 only where the column is 0 below the diagonal (rank lost): no reflection
        beta = torch.where(vv > 0, 2.0 / torch.where(vv > 0, vv, torch.ones_like(vv)), torch.zeros_like(vv))
        M = M - (beta[..., None] * v)[..., :, None] * (v[..., None, :] @ M)
        diag.append(alpha)
        refl.append((v, beta))
    return M, diag, refl
