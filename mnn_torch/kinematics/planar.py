"""Planar redundant arm with the paper's null-space optimality constraint.

Implements section 2 of Daachi et al. (ICAR 2003), summarised in
``docs/paper.md`` section 1:

    th_i = q_1 + ... + q_i
    f(q) = (sum l_i cos th_i, sum l_i sin th_i)                       (7)
    N    = [adj(Ja) Jb ; -det(Ja) I_r]                                 (4)
    phi  = 1/2 sum a_i l_i (q_i - q0_i)^2                              (5)
    g    = N^T dphi/dq                                                 (6)
    F    = (f, g)                                                      (2)

Everything is batch-first: ``q`` and ``q0`` are ``(..., n)`` tensors, any
floating dtype, any device, differentiable. All formulas are closed form in
the suffix sums ``C_j = sum_{i>=j} l_i cos th_i`` and ``S_j = sum_{i>=j}
l_i sin th_i``: ``J[:, j] = (-S_j, C_j)``, ``dC_j/dq_k = -S_max(j,k)`` and
``dS_j/dq_k = C_max(j,k)``, so the extended Jacobian is analytic too.

The adjugate form (4) has no division: N is defined at every q, including
where Ja is singular (there N loses rank, which is what makes F singular).
"""

from __future__ import annotations

import math
from typing import Sequence

import torch

from .base import Kinematics, check_positive_finite

__all__ = ["PlanarArm"]


class PlanarArm(Kinematics):
    """An n-joint revolute planar arm, task space m = 2, redundancy r = n - 2.

    Args:
        lengths: link lengths l_1..l_n (n >= 3, each positive and finite), metres.
        weights: the a_i of the criterion phi (eq. 5), default all ones.
    """

    def __init__(self, lengths: Sequence[float], weights: Sequence[float] | None = None):
        if isinstance(lengths, (str, bytes)) or not hasattr(lengths, "__len__"):
            raise ValueError(f"lengths must be a list of numbers, got {lengths!r}")
        if len(lengths) < 3:
            raise ValueError(
                f"a redundant planar arm needs n >= 3 links, got n={len(lengths)} (lengths={list(lengths)})"
            )
        self.lengths = check_positive_finite("lengths", lengths)
        if weights is None:
            weights = [1.0] * len(self.lengths)
        if isinstance(weights, (str, bytes)) or not hasattr(weights, "__len__"):
            raise ValueError(f"weights must be a list of numbers, got {weights!r}")
        if len(weights) != len(self.lengths):
            raise ValueError(
                f"weights must have one entry per link ({len(self.lengths)}), got {len(weights)}"
            )
        self.weights = check_positive_finite("weights", weights)
        self.n = len(self.lengths)
        self.m = 2
        self.task = "planar"
        self.x_dim = 2
        # max(j, k) index table for the derivatives of the suffix sums.
        idx = torch.arange(self.n)
        self._maxjk = torch.maximum(idx[:, None], idx[None, :])

    @classmethod
    def from_config(cls, arm_cfg) -> "PlanarArm":
        """From an ``ArmConfig`` (anything with ``lengths`` and ``weights``)."""
        return cls(arm_cfg.lengths, arm_cfg.weights)

    def __repr__(self) -> str:
        return f"PlanarArm(lengths={list(self.lengths)}, weights={list(self.weights)})"

    def to_dict(self) -> dict:
        return {"lengths": list(self.lengths), "weights": list(self.weights)}

    # ------------------------------------------------------------------ helpers
    def _check(self, q: torch.Tensor, name: str = "q") -> None:
        if not isinstance(q, torch.Tensor):
            raise ValueError(f"{name} must be a torch.Tensor, got {type(q).__name__}")
        if q.dim() < 1 or q.shape[-1] != self.n:
            raise ValueError(
                f"{name} must have shape (..., {self.n}) for this {self.n}-link arm, got {tuple(q.shape)}"
            )
        if not q.is_floating_point():
            raise ValueError(f"{name} must be a floating tensor, got dtype {q.dtype}")

    def _l(self, q: torch.Tensor) -> torch.Tensor:
        return torch.as_tensor(self.lengths, dtype=q.dtype, device=q.device)

    def _w(self, q: torch.Tensor) -> torch.Tensor:
        """a_i l_i: the diagonal of the Hessian of phi."""
        return torch.as_tensor(
            [a * l for a, l in zip(self.weights, self.lengths)], dtype=q.dtype, device=q.device
        )

    def _suffix(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """C_j = sum_{i>=j} l_i cos th_i, S_j = sum_{i>=j} l_i sin th_i; each (..., n)."""
        th = torch.cumsum(q, dim=-1)
        lc = self._l(q) * torch.cos(th)
        ls = self._l(q) * torch.sin(th)
        C = torch.flip(torch.cumsum(torch.flip(lc, [-1]), -1), [-1])
        S = torch.flip(torch.cumsum(torch.flip(ls, [-1]), -1), [-1])
        return C, S

    # --------------------------------------------------------------- kinematics
    def fk(self, q: torch.Tensor) -> torch.Tensor:
        """End-effector position f(q), eq. (7). q: (..., n). Returns: (..., 2)."""
        self._check(q)
        C, S = self._suffix(q)
        return torch.stack([C[..., 0], S[..., 0]], dim=-1)

    def joint_positions(self, q: torch.Tensor) -> torch.Tensor:
        """Base, every joint and the end effector. q: (..., n). Returns: (..., n + 1, 2)."""
        self._check(q)
        th = torch.cumsum(q, dim=-1)
        steps = torch.stack([self._l(q) * torch.cos(th), self._l(q) * torch.sin(th)], dim=-1)
        pts = torch.cumsum(steps, dim=-2)
        return torch.cat([torch.zeros_like(pts[..., :1, :]), pts], dim=-2)

    def jacobian(self, q: torch.Tensor) -> torch.Tensor:
        """Analytic J = df/dq, J[:, j] = (-S_j, C_j). q: (..., n). Returns: (..., 2, n)."""
        self._check(q)
        C, S = self._suffix(q)
        return torch.stack([-S, C], dim=-2)

    @staticmethod
    def _null_from_suffix(C: torch.Tensor, S: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """N and det(Ja) from the suffix sums.

        With Ja = [[-S0, -S1], [C0, C1]], adj(Ja) = [[C1, S1], [-C0, -S0]] and
        Jb[:, j] = (-S_j, C_j):  adj(Ja) Jb[:, j] = (S1 C_j - C1 S_j, C0 S_j - S0 C_j),
        det(Ja) = C0 S1 - S0 C1.
        """
        Cb, Sb = C[..., 2:], S[..., 2:]
        top0 = S[..., 1:2] * Cb - C[..., 1:2] * Sb
        top1 = C[..., 0:1] * Sb - S[..., 0:1] * Cb
        det = C[..., 0] * S[..., 1] - S[..., 0] * C[..., 1]
        r = Cb.shape[-1]
        eye = torch.eye(r, dtype=C.dtype, device=C.device)
        bottom = -det[..., None, None] * eye
        N = torch.cat([top0[..., None, :], top1[..., None, :], bottom], dim=-2)
        return N, det

    def det_ja(self, q: torch.Tensor) -> torch.Tensor:
        """det(Ja) of the first two Jacobian columns. q: (..., n). Returns: (...)."""
        self._check(q)
        C, S = self._suffix(q)
        return C[..., 0] * S[..., 1] - S[..., 0] * C[..., 1]

    def null_space(self, q: torch.Tensor) -> torch.Tensor:
        """N = [adj(Ja) Jb ; -det(Ja) I_r], eq. (4), with J N = 0.

        q: (..., n). Returns: (..., n, n-2) null-space basis (rank-deficient
        only where Ja is singular).
        """
        self._check(q)
        C, S = self._suffix(q)
        return self._null_from_suffix(C, S)[0]

    # --------------------------------------------------------------- criterion
    def criterion(self, q: torch.Tensor, q0: torch.Tensor) -> torch.Tensor:
        """phi(q) = 1/2 sum a_i l_i (q_i - q0_i)^2, eq. (5). q, q0: (..., n). Returns: (...)."""
        self._check(q)
        self._check(q0, "q0")
        return 0.5 * (self._w(q) * (q - q0) ** 2).sum(-1)

    def criterion_grad(self, q: torch.Tensor, q0: torch.Tensor) -> torch.Tensor:
        """dphi/dq_i = a_i l_i (q_i - q0_i). Returns: (..., n)."""
        self._check(q)
        self._check(q0, "q0")
        return self._w(q) * (q - q0)

    def constraint(self, q: torch.Tensor, q0: torch.Tensor) -> torch.Tensor:
        """g(q) = N(q)^T dphi/dq, eq. (6). q, q0: (..., n). Returns: (..., n-2)."""
        N = self.null_space(q)
        return (N * self.criterion_grad(q, q0)[..., :, None]).sum(-2)

    def extended(self, q: torch.Tensor, q0: torch.Tensor) -> torch.Tensor:
        """The extended direct model F(q) = (f(q), g(q)), eq. (2). Returns: (..., n)."""
        self._check(q)
        C, S = self._suffix(q)  # once for both f and N (the solver's hot path)
        N, _ = self._null_from_suffix(C, S)
        g = (N * self.criterion_grad(q, q0)[..., :, None]).sum(-2)
        return torch.cat([C[..., :1], S[..., :1], g], dim=-1)

    def extended_jacobian(self, q: torch.Tensor, q0: torch.Tensor) -> torch.Tensor:
        """J_F = dF/dq, analytic. q, q0: (..., n). Returns: (..., n, n).

        Rows 0-1 are J; row 2 + c is dg_c/dq = sum_i dN[i,c]/dq gphi_i + N[:, c] * (a l).
        """
        self._check(q)
        self._check(q0, "q0")
        C, S = self._suffix(q)
        N, _ = self._null_from_suffix(C, S)
        gphi = self.criterion_grad(q, q0)
        M = self._maxjk.to(q.device)
        # dC[..., j, k] = dC_j/dq_k = -S_max(j,k);  dS[..., j, k] = C_max(j,k)
        dC = -S[..., M]
        dS = C[..., M]
        # d/dq of (S1 C_j - C1 S_j) and (C0 S_j - S0 C_j), j >= 2, and of det = C0 S1 - S0 C1.
        Cj, Sj = C[..., 2:, None], S[..., 2:, None]
        dCj, dSj = dC[..., 2:, :], dS[..., 2:, :]
        C0, S0, C1, S1 = (t[..., None, None] for t in (C[..., 0], S[..., 0], C[..., 1], S[..., 1]))
        dC0, dS0, dC1, dS1 = dC[..., 0:1, :], dS[..., 0:1, :], dC[..., 1:2, :], dS[..., 1:2, :]
        dtop0 = dS1 * Cj + S1 * dCj - dC1 * Sj - C1 * dSj  # (..., r, n)
        dtop1 = dC0 * Sj + C0 * dSj - dS0 * Cj - S0 * dCj  # (..., r, n)
        ddet = (dC0 * S1 + C0 * dS1 - dS0 * C1 - S0 * dC1)[..., 0, :]  # (..., n)
        dg = (
            dtop0 * gphi[..., 0, None, None]
            + dtop1 * gphi[..., 1, None, None]
            - ddet[..., None, :] * gphi[..., 2:, None]
        )
        dg = dg + N.transpose(-1, -2) * self._w(q)
        return torch.cat([torch.stack([-S, C], dim=-2), dg], dim=-2)  # rows 0-1: J

    def extended_residual_and_jacobian(self, q: torch.Tensor, q0: torch.Tensor, x: torch.Tensor,
                                       z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(extended_residual (..., n), extended_jacobian (..., n, n)), as SerialChain's."""
        return self.extended_residual(q, q0, x, z), self.extended_jacobian(q, q0)

    def extended_residual(self, q: torch.Tensor, q0: torch.Tensor, x: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """F(q; q0) - (x, z): the base class's (task_error, g - z) in one
        suffix-sum pass (the solver's hot path). Returns: (..., n)."""
        return self.extended(q, q0) - torch.cat([x.to(q), z.to(q)], dim=-1)

    def task_error(self, q: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        """f(q) - x. q: (..., n), x: (..., 2). Returns: (..., 2)."""
        return self.fk(q) - x.to(q)

    def joint_limits(self, dtype=torch.float64, device="cpu") -> tuple[torch.Tensor, torch.Tensor]:
        """The paper's planar arm has unlimited joints: (-inf, inf) each."""
        inf = torch.full((self.n,), math.inf, dtype=dtype, device=device)
        return -inf, inf

    # --------------------------------------------------------------- workspace
    def reach(self) -> tuple[float, float]:
        """(r_min, r_max) of the workspace annulus (joints unlimited)."""
        total = sum(self.lengths)
        longest = max(self.lengths)
        return max(0.0, 2.0 * longest - total), total

    def boundary_distance(self, x: torch.Tensor) -> torch.Tensor:
        """Signed distance of points (..., 2) to the annulus boundary (>0 inside)."""
        r_min, r_max = self.reach()
        rad = torch.linalg.vector_norm(x, dim=-1)
        return torch.minimum(rad - r_min, r_max - rad)
