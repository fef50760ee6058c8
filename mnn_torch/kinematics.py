"""Planar redundant arm with the paper's null-space optimality constraint.

Implements section 2 of Daachi et al. (ICAR 2003), summarised in
``shared/docs/paper.md`` section 1:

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

#: Below this ratio s_min / s_max (or of the smallest to the largest LU pivot)
#: a matrix counts as singular. An exactly singular Jacobian (axes that meet in
#: a point, a stretched arm) comes out of an SVD or an LU as an exact 0 on some
#: CPUs and as 1e-17 of the largest value on others; both read as singular, so
#: no choice, status or stop depends on which kernel ran.
SINGULAR_RCOND = 1e-12

__all__ = [
    "SINGULAR_RCOND",
    "Kinematics",
    "PlanarArm",
    "pose_code",
    "code_rotation",
    "rotation_angle",
    "quat_to_rotation",
    "rotation_to_quat",
]


class Kinematics:
    """The interface every consumer of an arm uses (solvers, data, evaluation,
    control, network queries, export). Implemented by :class:`PlanarArm` and by
    :class:`mnn_torch.robot.SerialChain` (URDF arms).

    Sizes:
        n: joints;  m: task dimension (2 planar position, 3 spatial position,
        6 pose);  r = n - m: redundancy, the number of constraint values z.
        task: "planar" | "position" | "pose".
        x_dim: size of the task coordinates x that files and the network use:
        2 (planar), 3 (position), 9 (pose: position, then the first two
        columns of R, a continuous orientation code).

    Every method is batch-first and differentiable, any floating dtype/device:
        fk(q) (..., n) -> (..., x_dim) task coordinates
        jacobian(q) -> (..., m, n) (pose: geometric [J_v; J_w], base frame)
        null_space(q) -> (..., n, r) smooth basis of null(J)
        criterion(q, q0) -> (...) phi;  criterion_grad(q, q0) -> (..., n)
        constraint(q, q0) -> (..., r) g = N^T grad phi
        extended(q, q0) -> (..., x_dim + r) F = (fk, g)
        task_error(q, x) -> (..., m) Newton residual of the task: fk(q) - x
            (pose: (p - p_d, log(R_d^T R)))
        extended_jacobian(q, q0) -> (..., n, n): d(task_error, g)/dq
            (the pose rows are exact at zero orientation error)
        joint_limits(dtype, device) -> (lower (n,), upper (n,)) tensors
            (-inf / inf where unlimited)
        to_dict() -> JSON-able description (stored in datasets/checkpoints)
    """

    n: int
    m: int
    task: str
    x_dim: int

    @property
    def r(self) -> int:
        return self.n - self.m

    def extended_residual(self, q: torch.Tensor, q0: torch.Tensor, x: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """(task_error(q, x), g(q; q0) - z): the n-vector Newton drives to 0. Returns: (..., n)."""
        return torch.cat([self.task_error(q, x), self.constraint(q, q0) - z.to(q)], dim=-1)

    def within_limits(self, q: torch.Tensor, tol: float = 0.0) -> torch.Tensor:
        """(...) bool: every joint inside [lower - tol, upper + tol]."""
        lo, hi = self.joint_limits(q.dtype, q.device)
        return ((q >= lo - tol) & (q <= hi + tol)).all(-1)

    def task_errors(self, q: torch.Tensor, x: torch.Tensor) -> dict:
        """Distances of fk(q) to task targets x (..., x_dim), computed from the
        codes alone (independent of ``task_error``): ``position`` (...) metres
        (the first 2 or 3 coordinates) and, for pose tasks, ``orientation``
        (...) radians, the rotation angle between R(q) and the target's R
        (:func:`rotation_angle`)."""
        y = self.fk(q)
        x = x.to(y)
        k = 2 if self.task == "planar" else 3
        out = {"position": torch.linalg.vector_norm(y[..., :k] - x[..., :k], dim=-1)}
        if self.task == "pose":
            out["orientation"] = rotation_angle(code_rotation(y), code_rotation(x))
        return out

    def home_default(self, dtype=torch.float64, device="cpu") -> torch.Tensor:
        """Default start posture: the centre of each joint's range (0 where unlimited). Returns: (n,)."""
        lo, hi = self.joint_limits(dtype, device)
        return torch.where(torch.isfinite(lo) & torch.isfinite(hi), (lo + hi) / 2, torch.zeros_like(lo))


# ------------------------------------------------------------ pose helpers
def pose_code(p: torch.Tensor, R: torch.Tensor) -> torch.Tensor:
    """The pose code the network and files use: (p, R[:, 0], R[:, 1]).
    p: (..., 3), R: (..., 3, 3). Returns: (..., 9)."""
    return torch.cat([p, R[..., :, 0], R[..., :, 1]], dim=-1)


def code_rotation(x: torch.Tensor) -> torch.Tensor:
    """R from a pose code (..., 9): Gram-Schmidt on the two stored columns (an
    exact code gives R back to rounding), third column their cross product.
    Returns: (..., 3, 3)."""
    a, b = x[..., 3:6], x[..., 6:9]
    c0 = a / torch.linalg.vector_norm(a, dim=-1, keepdim=True)
    b = b - (c0 * b).sum(-1, keepdim=True) * c0
    c1 = b / torch.linalg.vector_norm(b, dim=-1, keepdim=True)
    return torch.stack([c0, c1, torch.linalg.cross(c0, c1, dim=-1)], dim=-1)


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




def _check_positive_finite(name: str, values: Sequence[float]) -> tuple[float, ...]:
    out = []
    for i, v in enumerate(values):
        try:
            f = float(v)
        except (TypeError, ValueError):
            raise ValueError(f"{name}[{i}] must be a number, got {v!r}") from None
        if not math.isfinite(f) or f <= 0.0:
            raise ValueError(f"{name}[{i}] must be a positive finite number, got {v!r}")
        out.append(f)
    return tuple(out)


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
        self.lengths = _check_positive_finite("lengths", lengths)
        if weights is None:
            weights = [1.0] * len(self.lengths)
        if isinstance(weights, (str, bytes)) or not hasattr(weights, "__len__"):
            raise ValueError(f"weights must be a list of numbers, got {weights!r}")
        if len(weights) != len(self.lengths):
            raise ValueError(
                f"weights must have one entry per link ({len(self.lengths)}), got {len(weights)}"
            )
        self.weights = _check_positive_finite("weights", weights)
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
