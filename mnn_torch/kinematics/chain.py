"""Serial chains read from a URDF: the paper's extended model for spatial arms.

Implements ``docs/paper.md`` section 5 (the paper's section 2
construction for any serial arm): task map f (position, m = 3, or pose,
m = 6), geometric Jacobian J, a smooth null-space basis N (n x r, r = n - m),
phi = 1/2 sum a_i (q_i - q0_i)^2, g = N^T grad phi (eq. 6) and the extended
model F = (f, g) (eq. 2) with its analytic Jacobian.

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
  around :meth:`SerialChain.home_default` (see :func:`choose_primary_joints`).
- dg/dq is analytic: for revolute joints dJ_v[:, i]/dq_k = z_min(i,k) x
  J_v[:, max(i,k)] and dz_i/dq_k = z_k x z_i (k < i), so with
  lam = J_a^-T grad(phi)_a: dg_c/dq_k = -lam^T (dJ/dq_k) N_c + a_k N_kc
  (+ g tr(J_a^-1 dJ_a/dq_k) for the cofactor, from d det = det tr(A^-1 dA)).
  The lam term is two small batched matmuls (an n x n table per sample),
  the trace term prefix/suffix sums over the joints; dJ/dq (m x n x n) is
  never formed and nothing loops over the batch. Where J is exactly rank
  deficient (a zero LU pivot, e.g. a stretched arm at q = 0) every cofactor
  is 0, N = 0 is returned and those rows of dg/dq take a slow exact path
  (multilinearity of det, no inverse). Baillieul's basis (r > 1) is
  undefined where J_a is singular (non-finite there), as its formula says.
- Speed: :meth:`SerialChain.extended_residual_staged` splits a
  Newton evaluation in two: the residual (one forward pass, J, the LU, g)
  and, on request and for chosen rows only, J_F from the same tensors, so a
  solver forms J_F only where it goes on iterating. Without autograd the
  hot loops write into preallocated tensors (forward pass, cross products,
  J_F) and the LU input is built column-major; under autograd the same
  arithmetic runs through torch.stack / torch.cat.
"""

from __future__ import annotations

import itertools
import math
from pathlib import Path
from typing import Optional, Sequence

import torch

from .base import SINGULAR_RCOND, Kinematics, check_positive_finite
from .urdf import ChainModel, URDFError, parse_urdf
from .rotations import cross3, rotation_from_code, so3_log

__all__ = ["CRITERIA", "DEFAULT_CRITERIA", "SerialChain", "choose_primary_joints", "criterion_names", "criterion_record", "rank_by_keys", "rcond_summary", "TIE_REL"]

# the task's dimension m and its code's size x_dim


_TASK_M = {"position": 3, "pose": 6}


_TASK_XDIM = {"position": 3, "pose": 9}


#: The joint step (rad) of the manipulability Hessian's central differences of its analytic gradient.
HESSIAN_STEP = 1e-5

#: p of the joint-limit criterion's soft minimum of the margins, (1/p) log sum m^-p: within
#: log(2 n) / p of -log of the smallest margin. Measured on the Panda box preset's pose targets
#: (docs/criteria.md): the smallest margin at least TRAC-IK Distance's on 67 / 91 / 95 / 97.5 / 99%
#: of them at p = 1 / 8 / 16 / 32 / 64, with Newton's convergence slower the larger p (the
#: curvature of the soft minimum grows with p where the nearest limit changes joint).
JOINT_LIMITS_POWER = 32.0

#: The redundancy criteria phi of a URDF chain (``arm.criterion``): see :meth:`SerialChain.criterion`.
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


def _criteria(names, weights) -> tuple:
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


def _dot(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Dot product over a last dim of size 3 (broadcasting), as three products and two sums
    (a reduction over a dimension of 3 is measured 3x slower). Returns: (...)."""
    a0, a1, a2 = a.unbind(-1)
    b0, b1, b2 = b.unbind(-1)
    return a0 * b0 + a1 * b1 + a2 * b2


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
        :func:`mnn_torch.lock.locked_chain`). ``square``: n = m is allowed (no redundancy: the task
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
        self.criteria = _criteria(criterion, criterion_weights)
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
        column of joint P_b and 0 at s: what dg/dq needs (_jacobian_stage).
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

    # ------------------------------------------------------------ criterion
    def _margin_parts(self, q: torch.Tensor):
        """(m, w, lse) of the joint-limit criterion: the margins m (..., n, 2) to the lower and the
        upper limit (q held a hair inside, 1e-9 of the range, so a clamped iterate on a limit stays
        finite; dm/dq is +1 and -1), the weights w (..., n, 2) = softmax of -p log m over the finite
        margins (0 for a joint without finite limits), and lse (...) = log sum m^-p (phi = lse / p).
        An arm with no finite limit has w = 0 and lse = 0."""
        lo, hi = self.joint_limits(q.dtype, q.device)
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

    def _margin_grad(self, m: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
        """dphi/dq of the joint-limit criterion from :meth:`_margin_parts`: sum over the two
        margins of w (-dm/dq) / m. Returns: (..., n)."""
        return w[..., 1] / m[..., 1] - w[..., 0] / m[..., 0]

    def _manipulability_phi(self, q: torch.Tensor) -> torch.Tensor:
        """-log sqrt(det(J J^T)) of the task Jacobian (J_v, and J_w for a pose): small where the
        arm is far from singular; +inf where J J^T is singular. Returns: (...)."""
        J = self.jacobian(q)
        L, info = torch.linalg.cholesky_ex(J @ J.transpose(-1, -2))
        d = torch.diagonal(L, dim1=-2, dim2=-1)
        phi = -torch.log(torch.clamp(d, min=1e-300)).sum(-1)
        return torch.where(info == 0, phi, torch.full_like(phi, math.inf))

    def _manipulability_grad(self, q: torch.Tensor, axes_jv: Optional[tuple] = None) -> torch.Tensor:
        """d phi / dq of :meth:`_manipulability_phi`, analytic: d log det(A) = tr(A^-1 dA), A = J J^T,
        so dphi/dq_k = -sum_i M_i . dJ[:, i]/dq_k with M = (A^-1 J)^T (n, m), contracted with the
        chain's first derivatives of J (:meth:`_contract_hessian`; no autograd). NaN where J J^T
        is singular. ``axes_jv``: the axes z and J_v (..., n, 3) of q's forward pass where the
        caller has them (Newton's stage), else computed. Returns: (..., n)."""
        if axes_jv is None:
            pj, z, p_tip, _ = self._forward(q)
            Jv = self._jv(pj, z, p_tip)
        else:
            z, Jv = axes_jv
        J = Jv.transpose(-1, -2) if self.task == "position" else torch.cat([Jv, z], -1).transpose(-1, -2)
        L, info = torch.linalg.cholesky_ex(J @ J.transpose(-1, -2))
        M = torch.cholesky_solve(J, L).transpose(-1, -2)
        grad = -self._contract_hessian(M, z, Jv)[..., 0, :]
        return torch.where((info == 0)[..., None] & torch.isfinite(grad), grad, torch.full_like(grad, math.nan))

    def _manipulability_grad_change(self, q: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """d grad phi / ds along each direction (rows of u (..., k, n)) of :meth:`_manipulability_phi`,
        by central differences of the analytic gradient (step :data:`HESSIAN_STEP`, all 2k points
        in one batched call): truncation ~ step^2 |phi'''| and rounding ~ 1e-16 |grad| / step, both
        near 1e-10 of the entries; Newton on F then still converges to 1e-10 (the residual F
        itself is exact). (The analytic form would need the chain's second derivatives of J.)
        Returns: (..., k, n)."""
        k = u.shape[-2]
        g = self._manipulability_grad(torch.cat([q[..., None, :] + HESSIAN_STEP * u, q[..., None, :] - HESSIAN_STEP * u], -2))
        return (g[..., :k, :] - g[..., k:, :]) / (2.0 * HESSIAN_STEP)

    def _manipulability_hessian(self, q: torch.Tensor) -> torch.Tensor:
        """d^2 phi / dq^2 of :meth:`_manipulability_phi`: the gradient's change along each joint
        (:meth:`_manipulability_grad_change`), symmetrised. Returns: (..., n, n)."""
        H = self._manipulability_grad_change(q, torch.eye(self.n, dtype=q.dtype, device=q.device))  # row l: d grad / dq_l
        return 0.5 * (H + H.transpose(-1, -2))

    def criterion(self, q: torch.Tensor, q0: torch.Tensor) -> torch.Tensor:
        """phi = sum_k w_k phi_k over ``arm.criterion`` (:data:`CRITERIA`): displacement
        1/2 sum a_i (q_i - q0_i)^2; joint_limits (1/p) log sum m^-p over the 2 n margins m to the
        joints' limits, p = :data:`JOINT_LIMITS_POWER` (a soft minimum: -log of the smallest margin
        to within log(2 n) / p, +inf on a limit; its minimum keeps the arm as far from its nearest
        limit as the pose allows); manipulability -log sqrt(det(J J^T)) (its minimum is the
        manipulability's maximum). q, q0: (..., n). Returns: (...)."""
        self._check(q)
        self._check(q0, "q0")
        out = torch.zeros(q.shape[:-1], dtype=q.dtype, device=q.device)
        for name, w in self.criteria:
            if name == "displacement":
                out = out + w * 0.5 * (self.constants(q.dtype, q.device)["a"] * (q - q0) ** 2).sum(-1)
            elif name == "joint_limits":
                out = out + w * self._margin_parts(q)[2] / JOINT_LIMITS_POWER
            else:
                out = out + w * self._manipulability_phi(q)
        return out

    def criterion_grad(self, q: torch.Tensor, q0: torch.Tensor, axes_jv: Optional[tuple] = None) -> torch.Tensor:
        """dphi/dq: displacement a_i (q_i - q0_i), joint_limits (:meth:`_margin_grad`), manipulability
        (:meth:`_manipulability_grad`, given ``axes_jv`` from the caller's forward pass). Returns: (..., n)."""
        self._check(q)
        self._check(q0, "q0")
        out = torch.zeros_like(q)
        for name, w in self.criteria:
            if name == "displacement":
                out = out + w * self.constants(q.dtype, q.device)["a"] * (q - q0.to(q))
            elif name == "joint_limits":
                m, wt, _ = self._margin_parts(q)
                out = out + w * self._margin_grad(m, wt)
            else:
                out = out + w * self._manipulability_grad(q, axes_jv)
        return out

    def _hessian_parts(self, q: torch.Tensor):
        """phi's Hessian as diag(d) - sum_k c_k v_k v_k^T + manipulability's weight times its own:
        (d (..., n), [(c_k, v_k (..., n)), ...], that weight or None where it is not a criterion).
        Displacement: d = a. joint_limits: d = (1 + p) sum w / m^2, one rank-one term c = p with
        v its gradient (the soft minimum's p (diag w - w w^T) on -log m)."""
        diag, outer, manip = torch.zeros_like(q), [], None
        for name, w in self.criteria:
            if name == "displacement":
                diag = diag + w * self.constants(q.dtype, q.device)["a"]
            elif name == "joint_limits":
                m, wt, _ = self._margin_parts(q)
                diag = diag + w * (1.0 + JOINT_LIMITS_POWER) * (wt / m**2).sum(-1)
                outer.append((w * JOINT_LIMITS_POWER, self._margin_grad(m, wt)))
            else:
                manip = w
        return diag, outer, manip

    def criterion_hessian(self, q: torch.Tensor) -> torch.Tensor:
        """d^2 phi / dq^2 (..., n, n) (:meth:`_hessian_parts`; manipulability's by differences of
        its analytic gradient)."""
        diag, outer, manip = self._hessian_parts(q)
        H = torch.diag_embed(diag)
        for c, v in outer:
            H = H - c * v[..., :, None] * v[..., None, :]
        return H if manip is None else H + manip * self._manipulability_hessian(q)

    def criterion_hessian_along(self, q: torch.Tensor, N: torch.Tensor) -> torch.Tensor:
        """H N, phi's Hessian at q times the columns of N (..., n, r): what J_F's optimality rows
        need (N^T H = (H N)^T, H symmetric). The diagonal and rank-one parts multiply;
        manipulability takes the directional central difference of its analytic gradient along
        each unit column, 2 r gradients instead of the full Hessian's 2 n. Returns: (..., n, r)."""
        diag, outer, manip = self._hessian_parts(q)
        out = diag[..., :, None] * N
        for c, v in outer:
            out = out - c * v[..., :, None] * (v[..., :, None] * N).sum(-2, keepdim=True)
        if manip is not None:
            size = torch.linalg.vector_norm(N, dim=-2, keepdim=True)  # (..., 1, r)
            u = (N / torch.clamp(size, min=1e-300)).transpose(-1, -2)  # (..., r, n) unit directions
            Hu = self._manipulability_grad_change(q, u).transpose(-1, -2)  # (..., n, r)
            out = out + manip * Hu * size
        return out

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
        """d(task_error, g)/dq, analytic. q, q0: (..., n). Returns: (..., n, n).

        Task rows: J_v (position) or [J_v; R^T J_w] (pose; exact at zero
        orientation error). Constraint rows: dg/dq exactly (module docstring).
        """
        return self._jacobian_stage(self._stage(q, q0)[3])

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
        """The extended residual (..., n) and ``jacobian(rows=None)``, a function that returns
        extended_jacobian at q[rows] ((R, n, n); rows: an index tensor into the first batch
        dimension, None for every row) from this evaluation's forward pass and factorisation.
        For a solver that needs J_F only at the rows that go on iterating."""
        p, R, g, parts = self._stage(q, q0)
        r = torch.cat([self._task_error_from(p, R, x), g - z.to(g)], dim=-1)

        def jacobian(rows: Optional[torch.Tensor] = None) -> torch.Tensor:
            return self._jacobian_stage(parts if rows is None else tuple(t[rows] for t in parts))

        return r, jacobian

    def _stage(self, q: torch.Tensor, q0: torch.Tensor):
        """One forward pass and one null-space factorisation. Returns tip p, R, g and the
        tuple of tensors _jacobian_stage reads (each batch-first)."""
        self._check(q0, "q0")
        pj, z, p_tip, R = self._forward(q)
        Jv = self._jv(pj, z, p_tip)  # (..., n, 3)
        padded = None
        if torch.is_grad_enabled() and q.requires_grad:
            J = Jv.transpose(-1, -2) if self.task == "position" else torch.cat([Jv, z], -1).transpose(-1, -2)
        else:
            # J (..., m, n) as the first m rows of one buffer; for r = 1 its last row is the LU's
            # padding column, so the buffer's transpose is [J^T, (1..n)], column-major.
            n, m = self.n, self.m
            buf = torch.empty(*q.shape[:-1], m + 1 if self.r == 1 else m, n, dtype=q.dtype, device=q.device)
            buf[..., :3, :] = Jv.transpose(-1, -2)
            if self.task == "pose":
                buf[..., 3:6, :] = z.transpose(-1, -2)
            J = buf[..., :m, :]
            if self.r == 1:
                buf[..., m, :] = self._pad_column(q.dtype, q.device)
                padded = buf.transpose(-1, -2)
        N, fac = self._null(J, padded)
        gphi = self.criterion_grad(q, q0, (z, Jv))
        g = (N * gphi[..., :, None]).sum(-2)  # (..., r)
        # q last: phi's Hessian term is formed in _jacobian_stage, only at the rows that need J_F
        return p_tip, R, g, (z, Jv, J, R, N, g, gphi) + fac + (q,)

    def _jacobian_stage(self, parts) -> torch.Tensor:
        """J_F (..., n, n) from the tensors of _stage. See extended_jacobian."""
        z, Jv, J, R, N, g, gphi, LU, piv, q = parts
        n, m = self.n, self.m
        NtH = self.criterion_hessian_along(q, N).transpose(-1, -2)
        if self.r == 1:
            # dg_k = sum_i M_i . dJ[:, i]/dq_k + a_k N_k with M_i = -N_i lam + g mu_i, mu_i the row of
            # J_P^-1 that belongs to joint i (0 for s): the g mu term is g tr(J_P^-1 dJ_P/dq_k).
            eye = torch.eye(n, dtype=z.dtype, device=z.device).expand(*LU.shape[:-2], n, n)
            mu = torch.linalg.lu_solve(LU, piv, eye)[..., :m, :].transpose(-1, -2)  # (..., n, m)
            lam = (mu * gphi[..., :, None]).sum(-2)  # J_P^-T gphi_P
            M = -N * lam[..., None, :] + g[..., None] * mu
            dg = self._contract_hessian(M, z, Jv) + NtH
            singular = ~torch.isfinite(dg).all(-1).all(-1)
            if bool(singular.any()):  # rank J < m exactly (e.g. a stretched arm): the slow exact path
                dg = dg.clone()
                dg[singular] = self._dg_cofactor_by_minors(z[singular], Jv[singular], gphi[singular])
        else:
            lam = torch.linalg.lu_solve(LU, piv, gphi[..., self._prim, None], adjoint=True)[..., 0]  # (..., m)
            # G[i, k] = lam . dJ[:, i]/dq_k = w_i . Jv_k (i <= k), u_i . z_k (i > k), with
            # w_i = lam_v x z_i and u_i = Jv_i x lam_v (+ z_i x lam_w): two small batched matmuls.
            lam_v = lam[..., None, :3]
            u = cross3(Jv, lam_v)
            if self.task == "pose":
                u = u + cross3(z, lam[..., None, 3:])
            up, low = self._masks(z.dtype, z.device)
            G = (cross3(lam_v, z) @ Jv.transpose(-1, -2)) * up + (u @ z.transpose(-1, -2)) * low
            dg = NtH - N.transpose(-1, -2) @ G
        JF = torch.empty(*Jv.shape[:-2], n, n, dtype=Jv.dtype, device=Jv.device)
        JF[..., :3, :] = J[..., :3, :]
        if self.task == "pose":
            JF[..., 3:6, :] = R.transpose(-1, -2) @ J[..., 3:6, :]
        JF[..., m:, :] = dg
        return JF

    def _dg_cofactor_by_minors(self, z: torch.Tensor, Jv: torch.Tensor, gphi: torch.Tensor) -> torch.Tensor:
        """dg/dq for r = 1 where N = 0 (rank J < m): sum_i gphi_i dN_i/dq_k with d det(A)/dq_k =
        sum_c det(A, column c replaced by dA[:, c]/dq_k) (multilinearity; no inverse). Rows: (R, n, 3).
        Returns: (R, 1, n). O(n^2 m) determinants per row: only for the rare exactly singular rows."""
        n, m = self.n, self.m
        up = self._masks(z.dtype, z.device)[0].bool()
        zi, Ji = z[:, :, None, :], Jv[:, :, None, :]  # index i
        zk, Jk = z[:, None, :, :], Jv[:, None, :, :]  # index k
        Hv = torch.where(up[..., None], cross3(zi, Jk), cross3(zk, Ji))  # (R, i, k, 3)
        if self.task == "pose":
            Hw = torch.where(up[..., None], torch.zeros_like(Hv), cross3(zk, zi))
            H = torch.cat([Hv, Hw], -1)
        else:
            H = Hv
        J = torch.cat([Jv, z], -1).transpose(-1, -2)[:, :m] if self.task == "pose" else Jv.transpose(-1, -2)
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

    def _masks(self, dtype, device):
        """(i <= k) and (i > k) as (n, n) 0/1 tensors."""
        key = ("masks", dtype, torch.device(device))
        if key not in self._cache:
            up = torch.triu(torch.ones(self.n, self.n, dtype=dtype, device=device))
            self._cache[key] = (up, 1.0 - up)
        return self._cache[key]

    def _contract_hessian(self, M: torch.Tensor, z: torch.Tensor, Jv: torch.Tensor) -> torch.Tensor:
        """T[k] = sum_i M_i . dJ[:, i]/dq_k without forming dJ/dq. M: (..., n, m). Returns: (..., 1, n).

        dJ_v[:, i]/dq_k = z_i x Jv_k (i <= k), z_k x Jv_i (i > k); dJ_w[:, i]/dq_k = z_k x z_i (k < i), so
        T[k] = Jv_k . sum_{i<=k} (Mv_i x z_i) + z_k . sum_{i>k} (Jv_i x Mv_i + z_i x Mw_i).
        """
        Mv = M[..., :3]
        pre = torch.cumsum(cross3(Mv, z), dim=-2)
        u = cross3(Jv, Mv)
        if self.task == "pose":
            u = u + cross3(z, M[..., 3:])
        suf = u.sum(-2, keepdim=True) - torch.cumsum(u, dim=-2)  # sum over i > k
        return (_dot(Jv, pre) + _dot(z, suf))[..., None, :]


#: Figures within this relative distance are a tie (broken by the next key,
#: then by the joint indices): a last-bit difference between CPUs never flips an order.
TIE_REL = 1e-9


def rank_by_keys(rows: list, keys: Sequence[str], rel: float = TIE_REL) -> list:
    """``rows`` (dicts) sorted best first by the finite, larger-is-better
    figures ``keys`` in turn, figures within ``rel`` (relative) of the row
    ahead counting as equal, the remaining ties by ``row["joints"]``.

    NaN counts as the worst value (never a winner). The order is the same
    for any input order and for perturbations far below ``rel``: the values
    of a key, sorted, are grouped into runs that lie within ``rel`` of the
    run's largest value, and every row takes its run's largest value."""
    def clean(v):
        v = float(v)
        return -math.inf if math.isnan(v) else v

    def snapped(key):
        vals = sorted({clean(r[key]) for r in rows}, reverse=True)
        head, out = None, {}
        for v in vals:
            if head is None or not (head == v or (math.isfinite(head) and math.isfinite(v)
                                                  and abs(head - v) <= rel * max(abs(head), abs(v)))):
                head = v
            out[v] = head
        return {id(r): out[clean(r[key])] for r in rows}

    snaps = [snapped(k) for k in keys]
    return sorted(rows, key=lambda r: tuple(-s[id(r)] for s in snaps) + (tuple(r["joints"]),))


def choose_primary_joints(chain: SerialChain, home: Optional[Sequence[float]] = None, spread: float = 0.6,
                          samples: int = 1024, seed: int = 0) -> tuple[tuple[int, ...], list[dict]]:
    """Pick the m primary joints of Baillieul's basis (r > 1) by the conditioning of J_a.

    Postures: home (default: chain.home_default()) plus uniform noise of
    +-spread rad per joint, clipped to the limits, ``samples`` of them from a
    seeded generator (deterministic). For every m-subset, the reciprocal
    condition number rcond = s_min / s_max of J_a (in [0, 1], 0 where J_a is
    singular: below :data:`SINGULAR_RCOND`, or not finite) over the postures:
    the subset with the largest 5th percentile of rcond wins, ties (within
    :data:`TIE_REL`) by the median, then by the joint indices
    (:func:`rank_by_keys`). The table also gives cond = 1 / rcond (median,
    95th percentile, max; inf where singular).
    Returns: (subset, table sorted best first).

    Panda, position task (measured with 1024 postures): around the preset
    home (0, -0.785, 0, -2.356, 0, 1.571, 0.785) +-0.3 rad the best subset is
    joints (1, 2, 3) (0-based; Franka's joints 2-4): cond median 2.67, p95
    2.91, max 3.01; next (0, 1, 3) 2.72 / 3.05 / 4.22. Around the limits'
    mid-range +-0.6 rad (this default) it is also (1, 2, 3): 4.34 / 8.13 /
    10.88, ahead of (0, 1, 3) 4.37 / 8.65 / 38.75. Joints (0, 1, 2) are
    singular everywhere (the shoulder axes meet in one point).
    """
    gen = torch.Generator().manual_seed(seed)
    h = chain.home_default() if home is None else torch.as_tensor(home, dtype=torch.float64)
    lo, hi = chain.joint_limits()
    q = h + spread * (2 * torch.rand(samples, chain.n, generator=gen, dtype=torch.float64) - 1)
    q = torch.maximum(torch.minimum(q, hi), lo)
    pj, z, p_tip, _ = chain._forward(q)
    J = chain._jac_from(pj, z, p_tip)
    rows = []
    for sub in itertools.combinations(range(chain.n), chain.m):
        rows.append({"joints": sub, **rcond_summary(torch.linalg.svdvals(J[..., list(sub)]))})
    rows = rank_by_keys(rows, ("rcond_p05", "rcond_median"))
    return rows[0]["joints"], rows


def rcond_summary(s: torch.Tensor) -> dict:
    """Singular values s (samples, m), descending -> the figures
    :func:`choose_primary_joints` ranks by: rcond 5th percentile and median,
    cond median / 95th percentile / max. rcond is s_min / s_max, set to 0
    where it is below :data:`SINGULAR_RCOND` or not finite (a NaN or inf
    singular value, an all-zero J_a), so every figure is well defined."""
    rcond = s[..., -1] / s[..., 0]
    rcond = torch.where(torch.isfinite(rcond) & (rcond >= SINGULAR_RCOND), rcond, torch.zeros_like(rcond))
    cond = torch.where(rcond > 0, 1.0 / rcond, torch.full_like(rcond, math.inf))
    # the 95th percentile of cond is 1 / the 5th of rcond (lower interpolation keeps inf as inf)
    return {"rcond_p05": float(torch.quantile(rcond, 0.05, interpolation="lower")),
            "rcond_median": float(rcond.median()),
            "cond_median": float(cond.median()),
            "cond_p95": float(torch.quantile(cond, 0.95, interpolation="higher")),
            "cond_max": float(cond.max())}
