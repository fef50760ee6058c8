"""Serial chains read from a URDF: the paper's extended model for spatial arms.

Implements ``docs/paper.md`` section 5 (the paper's section 2
construction for any serial arm): task map f (position, m = 3, or pose,
m = 6), geometric Jacobian J, a smooth null-space basis N (n x r, r = n - m),
g = N^T grad phi (eq. 6) for the redundancy criteria phi of
:mod:`mnn_torch.kinematics.criteria` (default 1/2 sum a_i (q_i - q0_i)^2, eq. 5) and the
extended model F = (f, g) (eq. 2) with its analytic Jacobian
(:mod:`mnn_torch.kinematics.staged`, which Newton evaluates).

Conventions.
- Each movable joint i has a constant transform (R0_i, t_i) from the previous
  movable joint's moving frame (or the base) to its joint frame, then the
  rotation Rot(a_i, q_i) about its unit axis a_i (joint frame).
- Jacobian in the base frame: J_v[:, i] = z_i x (p_tip - p_i), J_w[:, i] = z_i
  (z_i the joint axis and p_i the joint origin, in base coordinates).
- Pose code (x_dim = 9): (p, R[:, 0], R[:, 1]). A target code is turned back
  into R_d by Gram-Schmidt: b1 = c1/|c1|, b2 = (c2 - (b1.c2) b1)/|..|,
  b3 = b1 x b2, so any code near a rotation maps to the nearest-by-GS rotation.
- Pose task error: (p - p_d, log(R_d^T R)), the rotation error in the tip
  frame. Its derivative is R^T J_w exactly where R = R_d, so the task rows of
  :meth:`SerialChain.extended_jacobian` are [J_v; R^T J_w]: exact at the
  solution, which keeps Newton quadratic.
- Null space, r = 1: the cofactor vector (generalised cross product of the
  rows of J) N_i = (-1)^(i+1) det(J without column i), i = 1..n. It is
  polynomial in J, never needs a choice of joints, and vanishes only where J
  loses rank. For a planar 3-link arm this is -1 times the paper's eq. (4)
  (which PlanarArm keeps). It is computed without n determinants: with s the
  joint left out by partial pivoting of J^T (so J_P is nonsingular wherever
  rank J = m) and P the others, N = N_s [-J_P^-1 J_s ; 1] (rows in joint
  order), which is the same vector. The square C = [J^T, e_s] has the LU of
  J^T with the last column e_n: N / N_s is the last row of C^-1 (one solve),
  N_s = +-det U, and J_P^-1 (the first m rows of C^-1), which dg/dq needs,
  comes from the same LU (see SerialChain._cofactor).
  Measured on 200k uniform Panda postures: max |N_i / N_s| = 2.97, so J_P is
  within a factor 3 of the best choice (the largest cofactor).
- Null space, r > 1: Baillieul's N = [-J_a^-1 J_b ; I_r] for m fixed primary
  joints a (``primary_joints``), rows placed in joint order (N[a] =
  -J_a^-1 J_b, N[b] = I). Smooth wherever J_a is invertible. Default: the
  m-subset with the best 5th-percentile s_min / s_max of J_a over 1024 seeded postures
  around :meth:`SerialChain.home_default` (see :func:`~mnn_torch.kinematics.primary.choose_primary_joints`).
- dg/dq (analytic, from the same forward pass and factorisation) and the staged
  evaluation Newton uses: :mod:`mnn_torch.kinematics.staged`.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Optional, Sequence

import torch

from . import criteria, staged
from .base import Kinematics, check_positive_finite
from .criteria import DEFAULT_CRITERIA, criterion_record, parse_criteria
from .primary import choose_primary_joints
from .urdf import ChainModel, URDFError, parse_urdf
from .rotations import cross3, rotation_from_code, so3_log

__all__ = ["SerialChain"]

# the task's dimension m and its code's size x_dim


_TASK_M = {"position": 3, "pose": 6}


_TASK_XDIM = {"position": 3, "pose": 9}


def _frame_with_z(a: Sequence[float]) -> torch.Tensor:
    """A rotation (float64) whose third column is the unit vector a; the identity for a = e_z."""
    a = torch.tensor(a, dtype=torch.float64)
    if float(a[2]) == 1.0:
        return torch.eye(3, dtype=torch.float64)
    e = torch.tensor([1.0, 0.0, 0.0] if abs(float(a[0])) < 0.9 else [0.0, 1.0, 0.0], dtype=torch.float64)
    x = e - (e @ a) * a
    x = x / torch.linalg.vector_norm(x)
    return torch.stack([x, torch.linalg.cross(a, x), a], dim=-1)


class SerialChain(Kinematics):
    """A URDF serial chain implementing :class:`~mnn_torch.kinematics.base.Kinematics`.

    Args:
        urdf: path of the URDF file.
        tip_link: the end-effector link.
        base_link: the link whose frame is the base frame (default: the root
            of the tree the tip hangs from).
        task: "position" (m = 3, x = p) or "pose" (m = 6, x = (p, R[:,0], R[:,1])).
        weights: the a_i of phi = 1/2 sum a_i (q_i - q0_i)^2, default all ones.
        primary_joints: r > 1 only: the m joint indices (chain order, 0-based)
            of J_a in Baillieul's basis; default :func:`choose_primary_joints`.
    Raises:
        URDFError (a ValueError) for every bad URDF / chain / option.

    Beyond the Kinematics interface: ``fk_pose`` (p, R), ``frames`` (joint
    origins for plotting), ``fk_jacobian`` and ``extended_residual_and_jacobian``
    (one forward pass each, for solvers), ``home_default``, ``joint_names``,
    ``model`` (the parsed :class:`ChainModel`) and ``from_dict`` (rebuild from
    ``to_dict``, refusing a URDF whose sha256 changed).
    """

    def __init__(
        self,
        urdf: str | Path,
        tip_link: str,
        base_link: Optional[str] = None,
        task: str = "position",
        weights: Optional[Sequence[float]] = None,
        primary_joints: Optional[Sequence[int]] = None,
        criterion: Optional[Sequence[str] | str] = None,
        criterion_weights: Optional[Sequence[float]] = None,
    ):
        self._setup(parse_urdf(urdf, tip_link, base_link), task, weights, primary_joints, criterion, criterion_weights)

    @classmethod
    def from_model(cls, model: ChainModel, task: str = "position", weights: Optional[Sequence[float]] = None,
                   criterion: Optional[Sequence[str] | str] = None, criterion_weights: Optional[Sequence[float]] = None,
                   square: bool = False) -> "SerialChain":
        """A chain over a parsed :class:`ChainModel` (e.g. one with joints held fixed,
        :func:`mnn_torch.runtime.lock.locked_chain`). ``square``: n = m is allowed (no redundancy: the task
        functions work, the null space and phi's condition do not apply)."""
        chain = cls.__new__(cls)
        chain._setup(model, task, weights, None, criterion, criterion_weights, square=square)
        return chain

    def _setup(self, model: ChainModel, task: str, weights, primary_joints, criterion, criterion_weights,
               square: bool = False) -> None:
        if task not in _TASK_M:
            raise URDFError(f"task must be 'position' or 'pose', got {task!r}")
        self.model = model
        self.task = task
        self.n = model.n
        self.m = _TASK_M[task]
        self.x_dim = _TASK_XDIM[task]
        if self.n < self.m or (self.n == self.m and not square):
            raise URDFError(
                f"{model.urdf}: the chain {model.base_link!r} -> {model.tip_link!r} has n={self.n} movable joints; "
                f"the {task!r} task (m={self.m}) needs n > m to be redundant"
            )
        if weights is None:
            weights = [1.0] * self.n
        if isinstance(weights, (str, bytes)) or not hasattr(weights, "__len__"):
            raise URDFError(f"weights must be a list of numbers, got {weights!r}")
        if len(weights) != self.n:
            raise URDFError(f"weights must have one entry per movable joint ({self.n}: {', '.join(model.joint_names)}), got {len(weights)}")
        self.weights = check_positive_finite("weights", weights, URDFError)
        self.criteria = parse_criteria(criterion, criterion_weights)
        self._cache: dict = {}
        if self.r == 0:
            self.primary_joints = None
        elif self.r == 1:
            if primary_joints is not None:
                raise URDFError("primary_joints applies only when n - m > 1 (for n - m = 1 the cofactor basis needs no choice)")
            self.primary_joints: Optional[tuple[int, ...]] = None
        else:
            if primary_joints is None:
                primary_joints = choose_primary_joints(self)[0]
            pj = tuple(int(i) for i in primary_joints)
            if len(pj) != self.m or len(set(pj)) != self.m or not all(0 <= i < self.n for i in pj):
                raise URDFError(f"primary_joints must be {self.m} distinct joint indices in 0..{self.n - 1}, got {list(primary_joints)}")
            self.primary_joints = tuple(sorted(pj))
        if self.primary_joints is not None:
            self._prim = list(self.primary_joints)
            self._sec = [i for i in range(self.n) if i not in self.primary_joints]

    @classmethod
    def from_dict(cls, d: dict, check_sha256: bool = True) -> "SerialChain":
        """Rebuild from :meth:`to_dict`; raises URDFError if the URDF file changed since."""
        chain = cls(d["urdf"], d["tip_link"], d.get("base_link"), d.get("task", "position"), d.get("weights"),
                    d.get("primary_joints"), d.get("criterion"), d.get("criterion_weights"))
        if check_sha256 and d.get("urdf_sha256") and d["urdf_sha256"] != chain.model.urdf_sha256:
            raise URDFError(f"{d['urdf']} changed since this was saved (sha256 {chain.model.urdf_sha256[:12]} != {d['urdf_sha256'][:12]})")
        return chain

    def __repr__(self) -> str:
        return (f"SerialChain({self.model.urdf!r}, tip_link={self.model.tip_link!r}, base_link={self.model.base_link!r}, "
                f"task={self.task!r}, n={self.n})")

    @property
    def joint_names(self) -> tuple[str, ...]:
        return self.model.joint_names

    def to_dict(self) -> dict:
        lim = [[None if math.isinf(lo) else lo, None if math.isinf(hi) else hi] for lo, hi in zip(self.model.lower, self.model.upper)]
        return {
            "urdf": self.model.urdf,
            "urdf_sha256": self.model.urdf_sha256,
            "tip_link": self.model.tip_link,
            "base_link": self.model.base_link,
            "task": self.task,
            "weights": list(self.weights),
            "joint_names": list(self.model.joint_names),
            "limits": lim,
            "primary_joints": None if self.primary_joints is None else list(self.primary_joints),
            # (the default, displacement alone, is left out: the records made before criteria existed)
            **({} if self.criteria == DEFAULT_CRITERIA else {"criterion": [c for c, _ in self.criteria],
                                                              "criterion_weights": [w for _, w in self.criteria]}),
            **criterion_record([c for c, _ in self.criteria]),
        }

    def joint_limits(self, dtype=torch.float64, device="cpu") -> tuple[torch.Tensor, torch.Tensor]:
        """(lower (n,), upper (n,)) from the URDF; -inf/inf for continuous joints."""
        return (torch.tensor(self.model.lower, dtype=dtype, device=device),
                torch.tensor(self.model.upper, dtype=dtype, device=device))

    def axis_frames(self) -> torch.Tensor:
        """U_i (n, 3, 3) float64 of :meth:`constants`: the rotation turning joint i's frame so
        that its axis is z (the moving frame of the constants is the URDF's times U_i)."""
        return torch.stack([_frame_with_z(a) for a in self.model.axes])

    def home_default(self, dtype=torch.float64, device="cpu") -> torch.Tensor:
        """Mid-range of the joint limits (0 for continuous joints). Returns: (n,)."""
        mid = [0.0 if math.isinf(lo) or math.isinf(hi) else 0.5 * (lo + hi) for lo, hi in zip(self.model.lower, self.model.upper)]
        return torch.tensor(mid, dtype=dtype, device=device)

    # ------------------------------------------------------------ constants
    def constants(self, dtype, device) -> dict:
        """The chain's constants in axis-aligned joint frames, cached per (dtype, device):
        ``A`` (n, 3, 3), ``t`` (n, 3), ``Rtip`` (3, 3), ``ttip`` (3,) and the weights ``a`` (n,).
        The forward pass and the compiled Newton loop (:mod:`mnn_torch.solve.fast`) read them.

        Each joint frame is turned by a constant U_i with U_i e_z = a_i, so that
        R0_i Rot(a_i, q) = (R0_i U_i) Rz(q) U_i^T; U_i^T is folded into the next
        constant transform (or the tip). The moving frame then costs one
        batch-times-constant matmul and a 2-column rotation per joint, and the
        joint axis z_i is its third column.
        """
        key = (dtype, torch.device(device))
        c = self._cache.get(key)
        if c is None:
            md = self.model
            f64 = dict(dtype=torch.float64)
            R0 = torch.tensor(md.pre_rot, **f64)  # (n, 3, 3)
            t = torch.tensor(md.pre_trans, **f64)  # (n, 3)
            U = self.axis_frames()
            Rtip, ttip = torch.tensor(md.tip_rot, **f64), torch.tensor(md.tip_trans, **f64)
            A, T = [], []
            prev = torch.eye(3, **f64)  # U_{i-1}^T
            for i in range(self.n):
                A.append(prev @ R0[i] @ U[i])
                T.append(prev @ t[i])
                prev = U[i].T
            c = {"A": torch.stack(A), "t": torch.stack(T), "Rtip": prev @ Rtip, "ttip": prev @ ttip,
                 "a": torch.tensor(self.weights, **f64)}
            c = {k: v.to(dtype=dtype, device=device) for k, v in c.items()}
            self._cache[key] = c
        return c

    def _check(self, q: torch.Tensor, name: str = "q") -> None:
        if not isinstance(q, torch.Tensor):
            raise ValueError(f"{name} must be a torch.Tensor, got {type(q).__name__}")
        if q.dim() < 1 or q.shape[-1] != self.n:
            raise ValueError(f"{name} must have shape (..., {self.n}) for this {self.n}-joint chain, got {tuple(q.shape)}")
        if not q.is_floating_point():
            raise ValueError(f"{name} must be a floating tensor, got dtype {q.dtype}")

    # ------------------------------------------------------------ kinematics
    def _forward(self, q: torch.Tensor):
        """Joint origins p (..., n, 3), axes z (..., n, 3), tip position (..., 3), tip rotation (..., 3, 3).

        Without autograd the outputs are written into preallocated tensors (no
        torch.stack: measured 3.6 -> 2.3 ms at 8192 rows); the same
        arithmetic either way, so the same bits."""
        self._check(q)
        c = self.constants(q.dtype, q.device)
        sn, cs = torch.sin(q), torch.cos(q)
        batch = q.shape[:-1]
        graph = torch.is_grad_enabled() and q.requires_grad
        if not graph:
            ps = torch.empty(*batch, self.n, 3, dtype=q.dtype, device=q.device)
            zs = torch.empty_like(ps)
        else:
            ps, zs = [], []
        for i in range(self.n):
            if i == 0:
                p = c["t"][0].expand(*batch, 3)
                R = c["A"][0].expand(*batch, 3, 3)
            else:
                p = p + R @ c["t"][i]
                R = R @ c["A"][i]
            x, y, z = R.unbind(-1)
            si, ci = sn[..., i, None], cs[..., i, None]
            if graph:
                ps.append(p)
                zs.append(z)
                R = torch.stack([ci * x + si * y, ci * y - si * x, z], dim=-1)  # R Rz(q_i)
            else:
                ps[..., i, :] = p
                zs[..., i, :] = z
                Rn = torch.empty(*batch, 3, 3, dtype=q.dtype, device=q.device)
                c0, c1, c2 = Rn.unbind(-1)
                torch.add(ci * x, si * y, out=c0)
                torch.sub(ci * y, si * x, out=c1)
                c2.copy_(z)
                R = Rn
        p_tip = p + R @ c["ttip"]
        R_tip = R @ c["Rtip"]
        if graph:
            ps, zs = torch.stack(ps, -2), torch.stack(zs, -2)
        return ps, zs, p_tip, R_tip

    def fk_pose(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Tip pose in the base frame. q: (..., n). Returns: p (..., 3), R (..., 3, 3)."""
        _, _, p, R = self._forward(q)
        return p, R

    def fk(self, q: torch.Tensor) -> torch.Tensor:
        """Task coordinates. q: (..., n). Returns: (..., 3) position or (..., 9) (p, R[:,0], R[:,1])."""
        p, R = self.fk_pose(q)
        if self.task == "position":
            return p
        return torch.cat([p, R[..., :, 0], R[..., :, 1]], dim=-1)

    def frames(self, q: torch.Tensor) -> torch.Tensor:
        """Base origin, every joint origin and the tip (for plotting). q: (..., n). Returns: (..., n + 2, 3)."""
        pj, _, p_tip, _ = self._forward(q)
        return torch.cat([torch.zeros_like(pj[..., :1, :]), pj, p_tip[..., None, :]], dim=-2)

    @staticmethod
    def _jv(pj, z, p_tip):
        return cross3(z, p_tip[..., None, :] - pj)  # (..., n, 3): column i of J_v

    def _jac_from(self, pj, z, p_tip) -> torch.Tensor:
        Jv = self._jv(pj, z, p_tip)
        if self.task == "position":
            return Jv.transpose(-1, -2)
        return torch.cat([Jv, z], dim=-1).transpose(-1, -2)

    def jacobian(self, q: torch.Tensor) -> torch.Tensor:
        """Geometric Jacobian in the base frame. q: (..., n). Returns: (..., 3, n) J_v or (..., 6, n) [J_v; J_w]."""
        pj, z, p_tip, _ = self._forward(q)
        return self._jac_from(pj, z, p_tip)

    # ------------------------------------------------------------ null space
    def _null(self, J: torch.Tensor, padded: Optional[torch.Tensor] = None):
        """N (..., n, r) and the factorisation dg/dq reuses, a tuple of batch-first tensors:
        r > 1 the LU (LU, piv) of J_a; r = 1 the LU of C = [J^T, e_s] (see _cofactor, and
        _stage for ``padded``)."""
        if self.r > 1:
            Ja, Jb = J[..., self._prim], J[..., self._sec]
            LU, piv, _ = torch.linalg.lu_factor_ex(Ja)
            Na = -torch.linalg.lu_solve(LU, piv, Jb)
            N = J.new_zeros(*J.shape[:-2], self.n, self.r)
            N[..., self._prim, :] = Na
            N[..., self._sec, :] = torch.eye(self.r, dtype=J.dtype, device=J.device)
            return N, (LU, piv)
        return self._cofactor(J, padded)

    def _pad_column(self, dtype, device) -> torch.Tensor:
        """The constant column (1, ..., n) that makes J^T square for the LU (see _cofactor)."""
        return torch.arange(1, self.n + 1, dtype=dtype, device=device)

    def _cofactor(self, J: torch.Tensor, padded: Optional[torch.Tensor] = None):
        """r = 1 from one partially pivoted LU of J^T (n x m): P^T J^T = [L1; l2^T] U.

        The pivot rows P (in pivot order) give J_P = U^T L1^T and the left-out joint s
        gives J_s = U^T l2. Completed by the column e_s, C = [J^T, e_s] is square and,
        as P^T e_s = e_n, factorises as P^T C = [L1 0; l2^T 1] [U 0; 0 1]: the same LU
        with the last column e_n. The last row of C^-1 is orthogonal to the columns of
        J^T and equals 1 at s, so it is N / N_s (one solve with C^T); expanding det C
        along its last column gives N_s = (-1)^s det(J without column s) =
        (-1)^(n-1+swaps) det U. The first m rows of C^-1 are J_P^-1 with row b at the
        column of joint P_b and 0 at s: what dg/dq needs (kinematics.staged's _jacobian_stage).
        ``padded``: [J^T, (1..n)] when the caller has it (column-major, so the LU needs
        no transposing copy). Returns: N (..., n, 1) and (LU, pivots) of C.
        """
        n, m = self.n, self.m
        en = torch.zeros(n, 1, dtype=J.dtype, device=J.device)
        en[-1] = 1.0
        if J.requires_grad and torch.is_grad_enabled():
            LU, piv, _ = torch.linalg.lu_factor_ex(J.transpose(-1, -2))  # (..., n, m), differentiable
            LUc = torch.cat([LU, en.expand(*LU.shape[:-1], 1)], dim=-1)
            pivc = torch.cat([piv, torch.full_like(piv[..., :1], n)], dim=-1)
        else:
            # Padded to n x n with a constant column: batched GPU LU kernels take square matrices
            # only (a tall batch is factorised one matrix at a time), and the first m columns of
            # the factorisation, all that is used below, do not depend on the extra column; its
            # last pivot is n (one row is left).
            if padded is None:
                w = self._pad_column(J.dtype, J.device).expand(*J.shape[:-2], 1, n)
                padded = torch.cat([J, w], dim=-2).transpose(-1, -2)
            LUc, pivc, _ = torch.linalg.lu_factor_ex(padded)
            LUc[..., :, m] = en[:, 0]
            LU, piv = LUc[..., :m], pivc[..., :m]
        swaps = (piv != torch.arange(1, m + 1, device=J.device, dtype=piv.dtype)).sum(-1)
        detU = torch.diagonal(LU[..., :m, :], dim1=-2, dim2=-1).prod(-1)
        Ns = detU * (1 - 2 * ((n - 1 + swaps) % 2)).to(J.dtype)
        y = torch.linalg.lu_solve(LUc, pivc, en.expand(*LU.shape[:-2], n, 1), adjoint=True)  # N / N_s
        N = Ns[..., None, None] * y
        # A zero pivot means rank J < m exactly, where every cofactor is 0.
        singular = detU == 0
        if bool(singular.any()):
            N = torch.where(singular[..., None, None], torch.zeros_like(N), N)
        return N, (LUc, pivc)

    def null_space(self, q: torch.Tensor) -> torch.Tensor:
        """Smooth null-space basis (cofactor for r = 1, Baillieul for r > 1), J N = 0. Returns: (..., n, r)."""
        return self._null(self.jacobian(q))[0]

    # ------------------------------------------------------------ criterion (mnn_torch.kinematics.criteria)
    def criterion(self, q: torch.Tensor, q0: torch.Tensor) -> torch.Tensor:
        """phi = sum_k w_k phi_k over ``arm.criterion``: :func:`mnn_torch.kinematics.criteria.criterion`. Returns: (...)."""
        return criteria.criterion(self, q, q0)

    def criterion_grad(self, q: torch.Tensor, q0: torch.Tensor, axes_jv: Optional[tuple] = None) -> torch.Tensor:
        """dphi/dq (``axes_jv``: z, J_v of q's forward pass where the caller has them):
        :func:`mnn_torch.kinematics.criteria.criterion_grad`. Returns: (..., n)."""
        return criteria.criterion_grad(self, q, q0, axes_jv)

    def criterion_hessian(self, q: torch.Tensor) -> torch.Tensor:
        """d^2 phi / dq^2: :func:`mnn_torch.kinematics.criteria.criterion_hessian`. Returns: (..., n, n)."""
        return criteria.criterion_hessian(self, q)

    def criterion_hessian_along(self, q: torch.Tensor, N: torch.Tensor) -> torch.Tensor:
        """H N, phi's Hessian times the columns of N (..., n, r):
        :func:`mnn_torch.kinematics.criteria.criterion_hessian_along`. Returns: (..., n, r)."""
        return criteria.criterion_hessian_along(self, q, N)

    def constraint(self, q: torch.Tensor, q0: torch.Tensor) -> torch.Tensor:
        """g = N^T grad phi (eq. 6). Returns: (..., r)."""
        N = self.null_space(q)
        return (N * self.criterion_grad(q, q0)[..., :, None]).sum(-2)

    def extended(self, q: torch.Tensor, q0: torch.Tensor) -> torch.Tensor:
        """F = (fk(q), g(q)) (eq. 2). Returns: (..., x_dim + r)."""
        pj, z, p_tip, R = self._forward(q)
        N = self._null(self._jac_from(pj, z, p_tip))[0]
        g = (N * self.criterion_grad(q, q0)[..., :, None]).sum(-2)
        x = p_tip if self.task == "position" else torch.cat([p_tip, R[..., :, 0], R[..., :, 1]], -1)
        return torch.cat([x, g], dim=-1)

    def _task_error_from(self, p: torch.Tensor, R: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        x = x.to(p)
        if x.shape[-1] != self.x_dim:
            raise ValueError(f"x must have shape (..., {self.x_dim}) for the {self.task!r} task, got {tuple(x.shape)}")
        if self.task == "position":
            return p - x
        Rd = rotation_from_code(x[..., 3:6], x[..., 6:9])
        return torch.cat([p - x[..., :3], so3_log(Rd.transpose(-1, -2) @ R)], dim=-1)

    def task_error(self, q: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        """Position: p - x (..., 3). Pose: (p - p_d, log(R_d^T R)) (..., 6), R_d = Gram-Schmidt of x[3:9]."""
        p, R = self.fk_pose(q)
        return self._task_error_from(p, R, x)

    def task_error_and_jacobian(self, q: torch.Tensor, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(task_error(q, x) (..., m), its Jacobian rows of J_F (..., m, n): J_v, and for a pose
        R^T J_w) from one forward pass: the pose alone, without the optimality rows."""
        pj, z, p_tip, R = self._forward(q)
        J = self._jac_from(pj, z, p_tip)
        if self.task == "pose":
            J = torch.cat([J[..., :3, :], R.transpose(-1, -2) @ J[..., 3:6, :]], -2)
        return self._task_error_from(p_tip, R, x), J

    def fk_jacobian(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """fk(q) and jacobian(q) from one forward pass. Returns: (..., x_dim), (..., m, n)."""
        pj, z, p_tip, R = self._forward(q)
        x = p_tip if self.task == "position" else torch.cat([p_tip, R[..., :, 0], R[..., :, 1]], -1)
        return x, self._jac_from(pj, z, p_tip)

    def extended_jacobian(self, q: torch.Tensor, q0: torch.Tensor) -> torch.Tensor:
        """d(task_error, g)/dq, analytic (:func:`mnn_torch.kinematics.staged.extended_jacobian`).
        q, q0: (..., n). Returns: (..., n, n)."""
        return staged.extended_jacobian(self, q, q0)

    def extended_residual(self, q: torch.Tensor, q0: torch.Tensor, x: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """(task_error(q, x), g(q; q0) - z) from one forward pass. Returns: (..., n)."""
        return self.extended_residual_staged(q, q0, x, z)[0]

    def extended_residual_and_jacobian(self, q: torch.Tensor, q0: torch.Tensor, x: torch.Tensor,
                                       z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(extended_residual(q, q0, x, z), extended_jacobian(q, q0)) from one forward pass and one
        null-space factorisation (a Newton step's two inputs). Returns: (..., n), (..., n, n)."""
        r, jacobian = self.extended_residual_staged(q, q0, x, z)
        return r, jacobian()

    def extended_residual_staged(self, q: torch.Tensor, q0: torch.Tensor, x: torch.Tensor, z: torch.Tensor):
        """The extended residual (..., n) and ``jacobian(rows=None)`` (J_F at q[rows]) from one
        forward pass and factorisation: :func:`mnn_torch.kinematics.staged.extended_residual_staged`."""
        return staged.extended_residual_staged(self, q, q0, x, z)
