"""The classical resolved-rate laws the control experiments compare with: the
pseudo-inverse rate of eq. (1) and its damped least-squares variant (paper section 2, E3)."""

from __future__ import annotations

import torch

__all__ = ["pinv_rate", "dls_rate"]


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
