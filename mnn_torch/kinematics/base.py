"""The arm interface every consumer uses: task map, extended model F = (f, g) and its
Jacobian (paper section 2, ``docs/paper.md`` sections 1 and 5).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any, Sequence

import torch

from .rotations import code_rotation, rotation_angle

#: Below this ratio s_min / s_max (or of the smallest to the largest LU pivot)
#: a matrix counts as singular. An exactly singular Jacobian (axes that meet in
#: a point, a stretched arm) comes out of an SVD or an LU as an exact 0 on some
#: CPUs and as 1e-17 of the largest value on others; both read as singular, so
#: no choice, status or stop depends on which kernel ran.
SINGULAR_RCOND = 1e-12

__all__ = ["SINGULAR_RCOND", "Kinematics"]



def check_positive_finite(name: str, values: Sequence, error: type[ValueError] = ValueError) -> tuple[float, ...]:
    """``values`` as floats, each positive and finite, else ``error`` naming ``name[i]`` (link lengths, weights a_i)."""
    out = []
    for i, v in enumerate(values):
        try:
            f = float(v)
        except (TypeError, ValueError):
            raise error(f"{name}[{i}] must be a number, got {v!r}") from None
        if not math.isfinite(f) or f <= 0.0:
            raise error(f"{name}[{i}] must be a positive finite number, got {v!r}")
        out.append(f)
    return tuple(out)


class Kinematics:
    """The interface every consumer of an arm uses (solvers, data, evaluation,
    control, network queries, export). Implemented by :class:`PlanarArm` and by
    :class:`mnn_torch.kinematics.chain.SerialChain` (URDF arms).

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

    if TYPE_CHECKING:
        # The interface above, for the type checker only: declaring these at run time would
        # change what hasattr / getattr see on an arm (both subclasses define every one).
        def fk(self, q: torch.Tensor) -> torch.Tensor: ...
        def jacobian(self, q: torch.Tensor) -> torch.Tensor: ...
        def null_space(self, q: torch.Tensor) -> torch.Tensor: ...
        def criterion(self, q: torch.Tensor, q0: torch.Tensor) -> torch.Tensor: ...
        def criterion_grad(self, q: torch.Tensor, q0: torch.Tensor) -> torch.Tensor: ...
        def constraint(self, q: torch.Tensor, q0: torch.Tensor) -> torch.Tensor: ...
        def extended(self, q: torch.Tensor, q0: torch.Tensor) -> torch.Tensor: ...
        def task_error(self, q: torch.Tensor, x: torch.Tensor) -> torch.Tensor: ...
        def extended_jacobian(self, q: torch.Tensor, q0: torch.Tensor) -> torch.Tensor: ...
        def extended_residual_and_jacobian(self, q: torch.Tensor, q0: torch.Tensor, x: torch.Tensor,
                                           z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]: ...
        def joint_limits(self, dtype: Any = torch.float64, device: Any = "cpu") -> tuple[torch.Tensor, torch.Tensor]: ...
        def to_dict(self) -> dict: ...

    @property
    def r(self) -> int:
        return self.n - self.m

    def extended_residual(self, q: torch.Tensor, q0: torch.Tensor, x: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """(task_error(q, x), g(q; q0) - z): the n-vector Newton drives to 0. Returns: (..., n)."""
        return torch.cat([self.task_error(q, x), self.constraint(q, q0) - z.to(q)], dim=-1)

    def joint_limits_np(self) -> tuple:
        """(lower (n,), upper (n,)) float64 numpy arrays, read-only, computed once per arm (the
        limits of an arm do not change)."""
        hit = self.__dict__.get("_limits_np")
        if hit is None:
            hit = tuple(t.numpy() for t in self.joint_limits(torch.float64, "cpu"))
            for a in hit:
                a.setflags(write=False)
            self.__dict__["_limits_np"] = hit
        return hit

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
