"""Rotations and the pose code of spatial tasks: pose code <-> R, rotation angle,
quaternions, so3_log, Gram-Schmidt (paper.md section 5, pose task).
"""

from __future__ import annotations

import math
from typing import Optional

import torch

__all__ = ["pose", "pose_code", "code_rotation", "rotation_angle", "quat_to_rotation", "rotation_to_quat", "cross3",
           "rotation_from_code", "so3_log", "so3_exp", "rpy_matrix"]


# ------------------------------------------------------------ pose helpers
def pose_code(p: torch.Tensor, R: torch.Tensor) -> torch.Tensor:
    """The pose code the network and files use: (p, R[:, 0], R[:, 1]).
    p: (..., 3), R: (..., 3, 3). Returns: (..., 9)."""
    return torch.cat([p, R[..., :, 0], R[..., :, 1]], dim=-1)


def rpy_matrix(roll: float, pitch: float, yaw: float) -> list[list[float]]:
    """URDF fixed-axis roll-pitch-yaw: R = Rz(yaw) Ry(pitch) Rx(roll), rows of floats."""
    cr, sr, cp, sp, cy, sy = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch), math.cos(yaw), math.sin(yaw)
    return [
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ]


def pose(position, rotation=None, *, quaternion=None, rpy=None) -> torch.Tensor:
    """The 9-value pose code a pose-task network and ``solve`` take, from a position and one
    orientation form: ``rotation`` (..., 3, 3) matrices, ``quaternion`` (..., 4) as (w, x, y, z)
    (normalised here), or ``rpy`` (..., 3) URDF roll-pitch-yaw (rad); none of them: the identity.
    position: (..., 3) (m). Returns (..., 9) float64: (p, R[:, 0], R[:, 1]). ValueError for more
    than one orientation form, a wrong shape or a value that is not finite."""
    p = torch.as_tensor(position, dtype=torch.float64)
    given = [(k, v) for k, v in (("rotation", rotation), ("quaternion", quaternion), ("rpy", rpy)) if v is not None]
    if len(given) > 1:
        raise ValueError(f"give one orientation form, not {' and '.join(k for k, _ in given)}")
    if p.shape[-1:] != (3,):
        raise ValueError(f"position must have 3 values per row, got shape {tuple(p.shape)}")
    if not given:
        R = torch.eye(3, dtype=torch.float64).expand(*p.shape[:-1], 3, 3)
    else:
        kind, v = given[0]
        v = torch.as_tensor(v, dtype=torch.float64)
        width = {"rotation": (3, 3), "quaternion": (4,), "rpy": (3,)}[kind]
        if tuple(v.shape[v.dim() - len(width):]) != width:
            raise ValueError(f"{kind} must have shape (..., {', '.join(map(str, width))}), got {tuple(v.shape)}")
        if kind == "rotation":
            R = v
        elif kind == "quaternion":
            R = quat_to_rotation(v)
        else:
            flat = v.reshape(-1, 3).tolist()
            R = torch.tensor([rpy_matrix(*row) for row in flat], dtype=torch.float64).reshape(*v.shape[:-1], 3, 3)
    if not (torch.isfinite(p).all() and torch.isfinite(R).all()):
        raise ValueError("the pose is not finite")
    p, R = torch.broadcast_tensors(p[..., None], R)
    return pose_code(p[..., 0], R)


def code_rotation(x: torch.Tensor) -> torch.Tensor:
    """R from a pose code (..., 9): Gram-Schmidt on the two stored columns (an
    exact code gives R back to rounding), third column their cross product.
    Returns: (..., 3, 3)."""
    c0, c1 = _orthonormal_pair(x[..., 3:6], x[..., 6:9])
    return torch.stack([c0, c1, torch.linalg.cross(c0, c1, dim=-1)], dim=-1)


def _orthonormal_pair(c1: torch.Tensor, c2: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Gram-Schmidt of two columns (..., 3): c1 normalised, then c2 less its part along it, normalised."""
    b1 = c1 / torch.linalg.vector_norm(c1, dim=-1, keepdim=True)
    u2 = c2 - (b1 * c2).sum(-1, keepdim=True) * b1
    return b1, u2 / torch.linalg.vector_norm(u2, dim=-1, keepdim=True)


def rotation_angle(Ra: torch.Tensor, Rb: torch.Tensor) -> torch.Tensor:
    """Angle (rad) of Ra^T Rb, accurate at small angles: |Ra - Rb|_F = 2 sqrt(2) sin(theta / 2).
    Ra, Rb: (..., 3, 3). Returns: (...)."""
    d = torch.linalg.matrix_norm(Ra - Rb)
    return 2.0 * torch.asin(torch.clamp(d / (2.0 * math.sqrt(2.0)), max=1.0))


def quat_to_rotation(qwxyz: torch.Tensor) -> torch.Tensor:
    """Unit quaternions (w, x, y, z) (..., 4) (normalised here) -> R (..., 3, 3)."""
    q = qwxyz / torch.linalg.vector_norm(qwxyz, dim=-1, keepdim=True)
    w, x, y, z = q.unbind(-1)
    rows = [
        torch.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        torch.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        torch.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ]
    return torch.stack(rows, -2)


def rotation_to_quat(R: torch.Tensor) -> torch.Tensor:
    """R (..., 3, 3) -> unit quaternions (w, x, y, z) (..., 4) with w >= 0
    (Shepperd's method: the largest of the four diagonal combinations)."""
    m00, m11, m22 = R[..., 0, 0], R[..., 1, 1], R[..., 2, 2]
    cand = torch.stack([1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22], -1)
    k = cand.argmax(-1, keepdim=True)
    s = torch.sqrt(cand.gather(-1, k).clamp_min(1e-300))[..., 0] * 2  # 4 |component k|
    r21, r12 = R[..., 2, 1], R[..., 1, 2]
    r02, r20 = R[..., 0, 2], R[..., 2, 0]
    r10, r01 = R[..., 1, 0], R[..., 0, 1]
    qs = [
        torch.stack([s / 4, (r21 - r12) / s, (r02 - r20) / s, (r10 - r01) / s], -1),
        torch.stack([(r21 - r12) / s, s / 4, (r01 + r10) / s, (r02 + r20) / s], -1),
        torch.stack([(r02 - r20) / s, (r01 + r10) / s, s / 4, (r12 + r21) / s], -1),
        torch.stack([(r10 - r01) / s, (r02 + r20) / s, (r12 + r21) / s, s / 4], -1),
    ]
    q = torch.stack(qs, -2).gather(-2, k[..., None].expand(*k.shape[:-1], 1, 4))[..., 0, :]
    return q * torch.where(q[..., :1] < 0, -1.0, 1.0).to(q)


def cross3(a: torch.Tensor, b: torch.Tensor, out: Optional[torch.Tensor] = None) -> torch.Tensor:
    """Cross product over the last dim (broadcasting). Without autograd the three components are
    written into one preallocated output (measured 3x faster than torch.stack or torch.linalg.cross
    on (100k, 7, 3)), or into ``out``; the same products and differences, so the same bits either way."""
    a0, a1, a2 = a.unbind(-1)
    b0, b1, b2 = b.unbind(-1)
    if (a.requires_grad or b.requires_grad) and torch.is_grad_enabled():
        return torch.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], dim=-1)
    if out is None:  # (torch.broadcast_shapes costs about 0.1 ms of Python: only where the shapes differ)
        shape = a.shape if a.shape == b.shape else torch.broadcast_shapes(a.shape, b.shape)
        out = torch.empty(shape, dtype=torch.result_type(a, b), device=a.device)
    o0, o1, o2 = out.unbind(-1)
    torch.sub(torch.mul(a1, b2, out=o0), a2 * b1, out=o0)
    torch.sub(torch.mul(a2, b0, out=o1), a0 * b2, out=o1)
    torch.sub(torch.mul(a0, b1, out=o2), a1 * b0, out=o2)
    return out


def rotation_from_code(c1: torch.Tensor, c2: torch.Tensor) -> torch.Tensor:
    """Gram-Schmidt: the rotation whose first two columns are c1, c2 made orthonormal. (..., 3) x2 -> (..., 3, 3).

    The residual's (and the compiled kernel's) R_d: the third column by :func:`cross3`, which
    rounds differently from :func:`code_rotation`'s ``torch.linalg.cross`` (up to 2e-15)."""
    b1, b2 = _orthonormal_pair(c1, c2)
    return torch.stack([b1, b2, cross3(b1, b2)], dim=-1)


def so3_log(E: torch.Tensor) -> torch.Tensor:
    """Rotation vector w (angle in [0, pi]) with exp([w]x) = E. E: (..., 3, 3). Returns: (..., 3).

    Three regimes, each well conditioned and differentiable: small angles
    (sin^2 < 1e-6, cos > 0) use theta/sin(theta) = 1 + s^2/6 + 3 s^4/40 in s^2 = sin^2
    (no square root, so the gradient at E = I is exact); middle angles
    theta/sin(theta) v with theta = atan2(|v|, c); near pi (c < -0.5) the axis
    is read from the symmetric part (E + E^T)/2 - c I = (1 - c) u u^T (its
    largest column), its sign from v; that branch is evaluated only when some
    row needs it.
    """
    v = 0.5 * torch.stack([E[..., 2, 1] - E[..., 1, 2], E[..., 0, 2] - E[..., 2, 0], E[..., 1, 0] - E[..., 0, 1]], -1)
    c = 0.5 * (E[..., 0, 0] + E[..., 1, 1] + E[..., 2, 2] - 1.0)
    s2 = (v * v).sum(-1)
    small = (s2 < 1e-6) & (c > 0)  # sin^2 is small near pi too
    near_pi = c < -0.5
    mid = ~small & ~near_pi
    # small
    f_small = 1.0 + s2 / 6.0 + 3.0 * s2 * s2 / 40.0
    # middle (safe inputs where not used so no nan gradients leak)
    s_safe = torch.sqrt(torch.where(mid, s2, torch.ones_like(s2)))
    c_mid = torch.where(mid, c, torch.zeros_like(c))
    f_mid = torch.atan2(s_safe, c_mid) / s_safe
    w = torch.where(small[..., None], f_small[..., None] * v, f_mid[..., None] * v)
    if not bool(near_pi.any()):  # the usual case (a Newton solve near its target): w as it stands
        return w
    # near pi
    eye = torch.eye(3, dtype=E.dtype, device=E.device)
    S = 0.5 * (E + E.transpose(-1, -2)) - c[..., None, None] * eye
    diag = torch.diagonal(S, dim1=-2, dim2=-1)
    k = diag.argmax(-1)
    col = torch.gather(S, -1, k[..., None, None].expand(*S.shape[:-1], 1))[..., 0]
    col_n = torch.linalg.vector_norm(col, dim=-1, keepdim=True)
    u = col / torch.where(near_pi[..., None], col_n, torch.ones_like(col_n))
    sign = torch.where((u * v).sum(-1, keepdim=True) < 0, -1.0, 1.0).to(E.dtype)
    s_pi = torch.sqrt(torch.where(near_pi, s2, torch.ones_like(s2)))
    theta_pi = torch.atan2(s_pi, torch.where(near_pi, c, -torch.ones_like(c)))
    w_pi = sign * u * theta_pi[..., None]
    return torch.where(near_pi[..., None], w_pi, w)


def so3_exp(w: torch.Tensor) -> torch.Tensor:
    """Rodrigues: rotation vectors w (..., 3) -> exp([w]x) (..., 3, 3) (the inverse of :func:`so3_log`
    for angles below pi); the series near 0 keeps it exact at w = 0."""
    th2 = (w * w).sum(-1)[..., None, None]
    small = th2 < 1e-12
    th = torch.sqrt(torch.where(small, torch.ones_like(th2), th2))
    a = torch.where(small, 1.0 - th2 / 6.0, torch.sin(th) / th)
    b = torch.where(small, 0.5 - th2 / 24.0, (1.0 - torch.cos(th)) / torch.where(small, torch.ones_like(th2), th2))
    zero = torch.zeros_like(w[..., 0])
    K = torch.stack([torch.stack([zero, -w[..., 2], w[..., 1]], -1),
                     torch.stack([w[..., 2], zero, -w[..., 0]], -1),
                     torch.stack([-w[..., 1], w[..., 0], zero], -1)], -2)
    eye = torch.eye(3, dtype=w.dtype, device=w.device)
    return eye + a * K + b * (K @ K)
