"""Exports of a seeded network: q from (x, z, seed), the input coding inside the file.

A seeded network (:mod:`mnn_torch.nn.seeded`) answers a target near a seed
posture as q = seed + dq + network(u), u = (seed, dq, sin seed, cos seed, r),
dq the damped Newton step from the seed and r the extended residual there.
The bare MLP would leave that coding (forward kinematics, Jacobian, null
space, a damped solve) to every caller; these exports carry it, so for a
target within the reach of the seed's pose a file answers what
:meth:`NetworkIK.solve` answers without refinement:

    inputs   x     (B, x_dim)  target: position (x, y, z); pose (x, y, z, R[:, 0], R[:, 1])
             z     (B, r)      optimality values z_1..z_r (0: phi optimal)
             seed  (B, n)      where the arm is, rad (phi is measured from it)
    outputs  q     (B, n)      rad

as ONNX (:func:`export_seeded`, ``onnxruntime`` runs it), TorchScript
(``forward(x, z, seed) -> q``) or ``.npz`` (:class:`NumpySeededStep`, numpy
alone). B is a dynamic axis; the metadata (``meta["inputs"]`` = x, z, seed and
the ``seeded`` block of :func:`seeded_constants`) sits where
:mod:`mnn_torch.export` puts it for every export.

Why the coding needs only kinematics (the displacement criterion), why it is written in these
operations, and its precision in float32: docs/decisions.md, "Seeded exports".
"""

from __future__ import annotations

import io
import json
import math
import warnings
from pathlib import Path
from typing import Optional

import numpy as np
import torch
from torch import Tensor, nn

from ..io import atomic_write
from ..nn.coding import SEEDED
from ..nn.model import StaticMLP
from ..nn.seeded import LAMBDA, MAX_STEP
from .ops import cross, householder, norm, so3_log
from .step import DTYPES, ExportError, ExportInfo, NumpyStep, cpu_copy, export_metadata, onnx_session

__all__ = [
    "SEEDED_INPUTS",
    "SEEDED_OUTPUTS",
    "SeededCoding",
    "SeededStepModule",
    "NumpySeededStep",
    "seeded_constants",
    "seeded_metadata",
    "seeded_reference",
    "export_seeded",
    "run_seeded_export",
    "seeded_check_inputs",
    "check_seeded_export",
]

#: The graph's inputs and output, in order.
SEEDED_INPUTS = ("x", "z", "seed")
SEEDED_OUTPUTS = ("q",)
F64 = torch.float64


# ------------------------------------------------------------ constants
def seeded_constants(arm) -> dict:
    """What the coding needs of ``arm`` (a :class:`~mnn_torch.kinematics.chain.SerialChain`), as
    JSON-able data: the metadata's ``seeded`` block, from which every format's coding is built.

    ``A`` (n, 3, 3), ``t`` (n, 3), ``Rtip``, ``ttip``: the chain's constant transforms
    (:meth:`SerialChain.constants`); ``weights``: w a_i, the diagonal of phi's Hessian;
    ``primary_joints``: J_a of Baillieul's basis (r > 1, else None); ``LAMBDA``, ``MAX_STEP``:
    the coding's damping and step bound; ``limits``: the joint range the seeds belong in.
    ExportError for a planar arm or a criterion other than displacement (module docstring)."""
    if getattr(arm, "task", None) not in ("position", "pose") or not hasattr(arm, "constants"):
        raise ExportError(f"a seeded export needs a URDF arm (position or pose task), not {type(arm).__name__}")
    names = [c for c, _ in arm.criteria]
    if names != ["displacement"]:
        raise ExportError(f"a seeded export codes the displacement criterion only (grad phi = 0 at the seed); "
                          f"this arm's criterion is {' + '.join(names)}")
    c = arm.constants(F64, "cpu")
    f = lambda v: v.tolist()  # noqa: E731 - float64 to JSON and back is exact
    lo, hi = arm.joint_limits()
    return {
        "coding": "u = (seed, dq, sin seed, cos seed, r), q = seed + dq + network(u) (mnn_torch.nn.seeded)",
        "criterion": "displacement",
        "LAMBDA": float(LAMBDA),
        "MAX_STEP": float(MAX_STEP),
        "task": arm.task,
        "n": int(arm.n),
        "m": int(arm.m),
        "r": int(arm.r),
        "x_dim": int(arm.x_dim),
        "primary_joints": None if arm.primary_joints is None else list(arm.primary_joints),
        "joint_names": list(arm.joint_names),
        "limits": [[None if math.isinf(a) else a, None if math.isinf(b) else b] for a, b in zip(f(lo), f(hi))],
        "weights": f(c["a"] * float(arm.criteria[0][1])),
        "A": f(c["A"]),
        "t": f(c["t"]),
        "Rtip": f(c["Rtip"]),
        "ttip": f(c["ttip"]),
    }


def seeded_metadata(model: nn.Module, arm, info: Optional[dict] = None) -> dict:
    """:func:`~mnn_torch.export.export_metadata` of a seeded export: the inputs x, z, seed, the
    output q and the ``seeded`` block (:func:`seeded_constants`)."""
    meta = export_metadata(model, info)
    meta.update(inputs=list(SEEDED_INPUTS), outputs=list(SEEDED_OUTPUTS), seeded=seeded_constants(arm))
    return meta


# ------------------------------------------------------------ torch coding
class SeededCoding(nn.Module):
    """``forward(x, z, seed) -> (u (B, 5 n), base (B, n))``: :func:`~mnn_torch.nn.seeded.seeded_inputs`
    in operations torch.jit and torch.onnx export (module docstring), float64.

    x (B, x_dim), z (B, r), seed (B, n). Built from :func:`seeded_constants`' dict. The pieces are
    methods: :meth:`forward_kinematics`, :meth:`null_space`, :meth:`residual_and_jacobian`."""

    def __init__(self, constants: dict) -> None:
        super().__init__()
        k = constants
        self.n, self.m, self.r, self.task = int(k["n"]), int(k["m"]), int(k["r"]), k["task"]
        self.lam, self.max_step = float(k["LAMBDA"]), float(k["MAX_STEP"])
        self.primary = None if k["primary_joints"] is None else [int(i) for i in k["primary_joints"]]
        self.secondary = None if self.primary is None else [i for i in range(self.n) if i not in self.primary]
        for name in ("A", "t", "Rtip", "ttip", "weights"):
            self.register_buffer(name, torch.tensor(k[name], dtype=F64))

    def forward_kinematics(self, q: Tensor):
        """(joint origins [(B, 3)] * n, joint axes [(B, 3)] * n, tip p (B, 3), tip R (B, 3, 3)):
        SerialChain's forward pass, the same products in the same order."""
        sn, cs = torch.sin(q), torch.cos(q)
        zero = torch.zeros_like(q[..., :1])  # broadcasts the constants to the batch
        p, R = self.t[0] + zero, self.A[0] + zero[..., None]
        ps, zs = [], []
        for i in range(self.n):
            if i > 0:
                p = p + R @ self.t[i]
                R = R @ self.A[i]
            cx, cy, cz = R.unbind(-1)
            s, c = sn[..., i, None], cs[..., i, None]
            ps.append(p)
            zs.append(cz)
            R = torch.stack([c * cx + s * cy, c * cy - s * cx, cz], -1)  # R Rz(q_i)
        return ps, zs, p + R @ self.ttip, R @ self.Rtip

    def null_space(self, J: Tensor) -> Tensor:
        """N (B, n, r) of the task Jacobian J (B, m, n): SerialChain's basis (module docstring)."""
        n, m = self.n, self.m
        if self.r == 1:
            _, diag, refl = householder(J.transpose(-1, -2), m)
            qn = torch.zeros_like(J[..., 0, :]) + torch.tensor([0.0] * (n - 1) + [1.0], dtype=J.dtype)
            for v, beta in reversed(refl):  # q_n = H_0 H_1 ... H_(m-1) e_n
                qn = qn - (beta * (v * qn).sum(-1))[..., None] * v
            scale = diag[0]
            for d in diag[1:]:
                scale = scale * d
            return (scale[..., None] * qn)[..., None]
        # [J_a, J_b], the columns picked one by one (a fixed gather in the graph)
        M, diag, _ = householder(torch.stack([J[..., i] for i in self.primary + self.secondary], -1), m)
        Rm, Y = M[..., :m], M[..., m:]  # R, Q^T J_b
        X = [None] * m  # rows of J_a^-1 J_b, by back substitution
        for i in reversed(range(m)):
            acc = Y[..., i, :]
            for j in range(i + 1, m):
                acc = acc - Rm[..., i, j, None] * X[j]
            X[i] = acc / diag[i][..., None]
        rows = [None] * n
        eye = torch.eye(self.r, dtype=J.dtype)
        for b, i in enumerate(self.primary):
            rows[i] = -X[b]
        for b, i in enumerate(self.secondary):
            rows[i] = torch.zeros_like(X[0]) + eye[b]
        return torch.stack(rows, -2)

    def residual_and_jacobian(self, x: Tensor, z: Tensor, seed: Tensor) -> tuple[Tensor, Tensor]:
        """(r (B, n), J_F (B, n, n)) at q = q0 = seed: ``SerialChain.extended_residual_and_jacobian``
        for the displacement criterion (module docstring)."""
        ps, zs, p, R = self.forward_kinematics(seed)
        Jv = [cross(zi, p - pi) for zi, pi in zip(zs, ps)]
        if self.task == "position":
            J = torch.stack(Jv, -1)
            err = p - x
        else:
            J = torch.stack([torch.cat([jv, zi], -1) for jv, zi in zip(Jv, zs)], -1)
            b1 = x[..., 3:6] / norm(x[..., 3:6])
            u2 = x[..., 6:9] - (b1 * x[..., 6:9]).sum(-1, keepdim=True) * b1
            b2 = u2 / norm(u2)
            Rd = torch.stack([b1, b2, cross(b1, b2)], -1)
            err = torch.cat([p - x[..., :3], so3_log(Rd.transpose(-1, -2) @ R)], -1)
        N = self.null_space(J)
        # g(seed; seed) = N^T 0: 0, or NaN where N is not finite, as the chain computes it
        g = (N * 0.0).sum(-2)
        task = J if self.task == "position" else torch.cat([J[..., :3, :], R.transpose(-1, -2) @ J[..., 3:, :]], -2)
        JF = torch.cat([task, N.transpose(-1, -2) * self.weights], -2)
        return torch.cat([err, g - z], -1), JF

    def _damped_step(self, JF: Tensor, r: Tensor) -> Tensor:
        """-J_F^T (J_F J_F^T + LAMBDA^2 I)^-1 r by an unrolled Cholesky factorisation. Returns (B, n)."""
        n = self.n
        A = JF @ JF.transpose(-1, -2) + (self.lam**2) * torch.eye(n, dtype=JF.dtype)
        L = [[None] * n for _ in range(n)]
        for j in range(n):
            s = A[..., j, j]
            for k in range(j):
                s = s - L[j][k] * L[j][k]
            L[j][j] = torch.sqrt(s)
            for i in range(j + 1, n):
                s = A[..., i, j]
                for k in range(j):
                    s = s - L[i][k] * L[j][k]
                L[i][j] = s / L[j][j]
        y = [None] * n
        for i in range(n):
            s = r[..., i]
            for k in range(i):
                s = s - L[i][k] * y[k]
            y[i] = s / L[i][i]
        w = [None] * n
        for i in reversed(range(n)):
            s = y[i]
            for k in range(i + 1, n):
                s = s - L[k][i] * w[k]
            w[i] = s / L[i][i]
        return -(JF.transpose(-1, -2) @ torch.stack(w, -1)[..., None])[..., 0]

    def forward(self, x: Tensor, z: Tensor, seed: Tensor) -> tuple[Tensor, Tensor]:
        r, JF = self.residual_and_jacobian(x, z, seed)
        dq = self._damped_step(JF, r)
        dq = torch.where(torch.isfinite(dq), dq, torch.zeros_like(dq))
        big = dq.abs().amax(-1, keepdim=True)
        dq = dq * torch.clamp(self.max_step / torch.clamp(big, min=1e-300), max=1.0)
        r = torch.where(torch.isfinite(r), r, torch.zeros_like(r))
        return torch.cat([seed, dq, torch.sin(seed), torch.cos(seed), r], -1), seed + dq


class SeededStepModule(nn.Module):
    """``forward(x, z, seed) -> q``: the coding in float64, the network in its own dtype, q in the
    inputs' dtype (what the ONNX and TorchScript files hold)."""

    def __init__(self, model: nn.Module, constants: dict) -> None:
        super().__init__()
        self.coding = SeededCoding(constants)
        self.model = model
        self.dtype = next(model.parameters()).dtype

    def forward(self, x: Tensor, z: Tensor, seed: Tensor) -> Tensor:
        u, base = self.coding(x.to(F64), z.to(F64), seed.to(F64))
        y, _ = self.model.step(u.to(self.dtype), ())
        return (base + y.to(F64)).to(x.dtype)


# ------------------------------------------------------------ numpy coding
def _np_so3_log(E: np.ndarray) -> np.ndarray:
    """so3_log in numpy (the same three regimes)."""
    v = 0.5 * np.stack([E[..., 2, 1] - E[..., 1, 2], E[..., 0, 2] - E[..., 2, 0], E[..., 1, 0] - E[..., 0, 1]], -1)
    c = 0.5 * (np.trace(E, axis1=-2, axis2=-1) - 1.0)
    s2 = (v * v).sum(-1)
    small = (s2 < 1e-6) & (c > 0)
    near_pi = c < -0.5
    mid = ~small & ~near_pi
    s_mid = np.sqrt(np.where(mid, s2, 1.0))
    f = np.where(small, 1.0 + s2 / 6.0 + 3.0 * s2 * s2 / 40.0, np.arctan2(s_mid, np.where(mid, c, 0.0)) / s_mid)
    w = f[..., None] * v
    if not near_pi.any():
        return w
    S = 0.5 * (E + np.swapaxes(E, -1, -2)) - c[..., None, None] * np.eye(3)
    k = np.diagonal(S, axis1=-2, axis2=-1).argmax(-1)
    col = np.take_along_axis(S, k[..., None, None].repeat(3, -2), -1)[..., 0]
    u = col / np.where(near_pi, np.linalg.norm(col, axis=-1), 1.0)[..., None]
    sign = np.where((u * v).sum(-1, keepdims=True) < 0, -1.0, 1.0)
    theta = np.arctan2(np.sqrt(np.where(near_pi, s2, 1.0)), np.where(near_pi, c, -1.0))
    return np.where(near_pi[..., None], sign * u * theta[..., None], w)


def _solve_or_nan(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """A^-1 B over a batch, NaN for a singular A (undefined there, as Baillieul's basis is)."""
    try:
        return np.linalg.solve(A, B)
    except np.linalg.LinAlgError:
        out = np.full(np.broadcast_shapes(A.shape[:-2], B.shape[:-2]) + B.shape[-2:], np.nan)
        for i in np.ndindex(out.shape[:-2]):
            try:
                out[i] = np.linalg.solve(A[i], B[i])
            except np.linalg.LinAlgError:
                pass
        return out


class NumpySeededStep:
    """A seeded export in plain numpy: ``q = step(x, z, seed)`` (also ``step(x, seed=seed)``, z = 0).

    x (B, x_dim) or (x_dim,), z (B, r), (r,) or None, seed (B, n) or (n,); returns q (B, n) or
    (n,), float64. The coding is :func:`~mnn_torch.nn.seeded.seeded_inputs` written with numpy's
    determinants and solves (:meth:`coding`, :meth:`null_space`, :meth:`residual_and_jacobian`),
    the network a :class:`~mnn_torch.export.NumpyStep`. ``save``/``load`` use one ``.npz``: the
    network's arrays and ``meta`` (:attr:`meta`, its ``seeded`` block the coding's constants)."""

    def __init__(self, net: NumpyStep, meta: dict) -> None:
        #: the export metadata (:func:`seeded_metadata`)
        self.meta = meta
        self.net = net
        k = meta["seeded"]
        self.n, self.m, self.r, self.task = int(k["n"]), int(k["m"]), int(k["r"]), k["task"]
        self.lam, self.max_step = float(k["LAMBDA"]), float(k["MAX_STEP"])
        self.primary = None if k["primary_joints"] is None else [int(i) for i in k["primary_joints"]]
        self.secondary = None if self.primary is None else [i for i in range(self.n) if i not in self.primary]
        self.A, self.t, self.Rtip, self.ttip, self.weights = (np.asarray(k[name], dtype=np.float64)
                                                              for name in ("A", "t", "Rtip", "ttip", "weights"))
        self.x_dim = int(k["x_dim"])

    @classmethod
    def from_model(cls, model: nn.Module, arm, meta: Optional[dict] = None) -> "NumpySeededStep":
        """From a trained seeded MLP and its arm (``meta`` default: :func:`seeded_metadata`)."""
        meta = seeded_metadata(model, arm) if meta is None else meta
        return cls(NumpyStep.from_model(model), {**meta, "seeded": seeded_constants(arm)})

    def save(self, path: str | Path) -> None:
        self.net.meta = self.meta
        self.net.save(path)

    @classmethod
    def load(cls, path: str | Path) -> "NumpySeededStep":
        with np.load(path, allow_pickle=False) as f:
            meta = json.loads(str(f["meta"])) if "meta" in f.files else {}
            if "seeded" not in meta:
                raise ExportError(f"{path}: not a seeded export (its inputs are u and the state): load it with NumpyStep")
            arrays = {k: f[k] for k in f.files if k != "meta"}
        return cls(NumpyStep(arrays), meta)

    def forward_kinematics(self, q: np.ndarray):
        """(joint origins (B, n, 3), joint axes (B, n, 3), tip p (B, 3), tip R (B, 3, 3))."""
        sn, cs = np.sin(q), np.cos(q)
        p = np.broadcast_to(self.t[0], q.shape[:-1] + (3,))
        R = np.broadcast_to(self.A[0], q.shape[:-1] + (3, 3))
        ps, zs = [], []
        for i in range(self.n):
            if i > 0:
                p = p + R @ self.t[i]
                R = R @ self.A[i]
            s, c = sn[..., i, None], cs[..., i, None]
            ps.append(p)
            zs.append(R[..., 2])
            R = np.stack([c * R[..., 0] + s * R[..., 1], c * R[..., 1] - s * R[..., 0], R[..., 2]], -1)
        return np.stack(ps, -2), np.stack(zs, -2), p + R @ self.ttip, R @ self.Rtip

    def null_space(self, J: np.ndarray) -> np.ndarray:
        """N (B, n, r) of J (B, m, n): the cofactor vector (r = 1), Baillieul's basis (r > 1)."""
        n = self.n
        if self.r == 1:
            minors = np.stack([J[..., [j for j in range(n) if j != i]] for i in range(n)], -3)
            return (np.linalg.det(minors) * (-1.0) ** np.arange(n))[..., None]
        N = np.empty(J.shape[:-2] + (n, self.r))
        N[..., self.primary, :] = -_solve_or_nan(J[..., self.primary], J[..., self.secondary])
        N[..., self.secondary, :] = np.eye(self.r)
        return N

    def residual_and_jacobian(self, x: np.ndarray, z: np.ndarray, seed: np.ndarray):
        """(r (B, n), J_F (B, n, n)) at q = q0 = seed (module docstring)."""
        pj, zj, p, R = self.forward_kinematics(seed)
        Jv = np.cross(zj, p[..., None, :] - pj)  # (B, n, 3)
        if self.task == "position":
            J, task_rows = np.swapaxes(Jv, -1, -2), None
            err = p - x
        else:
            J = np.swapaxes(np.concatenate([Jv, zj], -1), -1, -2)
            b1 = x[..., 3:6] / np.linalg.norm(x[..., 3:6], axis=-1, keepdims=True)
            u2 = x[..., 6:9] - (b1 * x[..., 6:9]).sum(-1, keepdims=True) * b1
            b2 = u2 / np.linalg.norm(u2, axis=-1, keepdims=True)
            Rd = np.stack([b1, b2, np.cross(b1, b2)], -1)
            err = np.concatenate([p - x[..., :3], _np_so3_log(np.swapaxes(Rd, -1, -2) @ R)], -1)
            task_rows = np.concatenate([J[..., :3, :], np.swapaxes(R, -1, -2) @ J[..., 3:, :]], -2)
        N = self.null_space(J)
        with np.errstate(invalid="ignore"):
            g = (N * 0.0).sum(-2)  # 0 where N is finite (grad phi = 0 at the seed)
        JF = np.concatenate([J if task_rows is None else task_rows, np.swapaxes(N, -1, -2) * self.weights], -2)
        return np.concatenate([err, g - z], -1), JF

    def coding(self, x: np.ndarray, z: np.ndarray, seed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(u (B, 5 n), base (B, n)), as :func:`~mnn_torch.nn.seeded.seeded_inputs`."""
        r, JF = self.residual_and_jacobian(x, z, seed)
        A = JF @ np.swapaxes(JF, -1, -2) + self.lam**2 * np.eye(self.n)
        with np.errstate(all="ignore"):
            ok = np.isfinite(A).all((-1, -2))
            sol = np.zeros_like(r)
            if ok.any():
                sol[ok] = np.linalg.solve(A[ok], r[ok][..., None])[..., 0]
            dq = np.where(ok[..., None], -(np.swapaxes(JF, -1, -2) @ sol[..., None])[..., 0], np.nan)
            dq = np.where(np.isfinite(dq), dq, 0.0)
            big = np.abs(dq).max(-1, keepdims=True)
            dq = dq * np.minimum(self.max_step / np.maximum(big, 1e-300), 1.0)
        r = np.where(np.isfinite(r), r, 0.0)
        return np.concatenate([seed, dq, np.sin(seed), np.cos(seed), r], -1), seed + dq

    def step(self, x, z=None, seed=None) -> np.ndarray:
        """q for targets x near seeds (shapes in the class docstring); one seed or z row broadcasts."""
        if seed is None:
            raise ValueError("a seeded step needs the seed posture (where the arm is)")
        x = np.asarray(x, dtype=np.float64)
        one = x.ndim == 1
        x = np.atleast_2d(x)
        if x.ndim != 2 or x.shape[1] != self.x_dim:
            raise ValueError(f"x must have shape (B, {self.x_dim}) or ({self.x_dim},), got {x.shape}")
        seed = np.broadcast_to(np.asarray(seed, dtype=np.float64), (len(x), self.n))
        z = np.zeros((len(x), self.r)) if z is None else np.broadcast_to(np.asarray(z, dtype=np.float64), (len(x), self.r))
        u, base = self.coding(x, z, seed)
        q = base + self.net.step(u)[0]
        return q[0] if one else q

    __call__ = step


# ------------------------------------------------------------ writing and checking
def _check_seeded_model(model: nn.Module, constants: dict) -> None:
    if not isinstance(model, StaticMLP):
        raise ExportError(f"a seeded network is a StaticMLP (a static map of the coding), not {type(model).__name__}")
    if model.n_in != 5 * constants["n"] or model.n_out != constants["n"]:
        raise ExportError(f"a seeded network for {constants['n']} joints maps {5 * constants['n']} inputs to "
                          f"{constants['n']}; this one {model.n_in} to {model.n_out}")


def _shapes(c: dict) -> dict:
    return {"x": ["B", c["x_dim"]], "z": ["B", c["r"]], "seed": ["B", c["n"]], "q": ["B", c["n"]]}


def _doc(c: dict) -> str:
    return (f"mnn-torch seeded network (Daachi et al., ICAR 2003): inputs x (B, {c['x_dim']}) the target, "
            f"z (B, {c['r']}), seed (B, {c['n']}) rad; output q (B, {c['n']}) rad. "
            "The input coding (mnn_torch.nn.seeded) is inside the graph.")


def _example(module: SeededStepModule, arm, dtype: torch.dtype, batch: int = 2):
    seed = arm.home_default().expand(batch, arm.n)
    return (arm.fk(seed).to(dtype), torch.zeros(batch, arm.r, dtype=dtype), seed.to(dtype))


def export_seeded(model: nn.Module, arm, fmt: str, path: str | Path, dtype: str = "float32",
                  meta: Optional[dict] = None) -> ExportInfo:
    """Write a seeded network as ``forward(x, z, seed) -> q`` (``fmt``: onnx, torchscript, numpy;
    numpy is always float64). ``meta`` default :func:`seeded_metadata` (its ``inputs``,
    ``outputs`` and ``seeded`` are set here either way). ExportError for what
    :func:`seeded_constants` refuses, before anything is written."""
    constants = seeded_constants(arm)
    _check_seeded_model(model, constants)
    meta = dict(seeded_metadata(model, arm) if meta is None else meta)
    meta.update(inputs=list(SEEDED_INPUTS), outputs=list(SEEDED_OUTPUTS), seeded=constants)
    ins, outs = list(SEEDED_INPUTS), list(SEEDED_OUTPUTS)
    path = Path(path)
    if fmt == "numpy":
        path.parent.mkdir(parents=True, exist_ok=True)
        NumpySeededStep(NumpyStep.from_model(model), meta).save(path)
        return ExportInfo(str(path), "numpy", "float64", ins, outs, _shapes(constants), meta=meta)
    if fmt not in ("onnx", "torchscript"):
        raise ExportError(f"unknown export format {fmt!r}; choose one of onnx, torchscript, numpy")
    module = SeededStepModule(cpu_copy(model, dtype), constants).eval()
    example = _example(module, arm, DTYPES[dtype])
    io_meta = {"inputs": ins, "outputs": outs, "model": model.config(), "doc": _doc(constants)}
    path.parent.mkdir(parents=True, exist_ok=True)
    with torch.no_grad(), warnings.catch_warnings():
        # torch >= 2.9 calls torch.jit and this ONNX exporter legacy; both are still the portable formats
        warnings.simplefilter("ignore", category=DeprecationWarning)
        warnings.simplefilter("ignore", category=FutureWarning)
        warnings.simplefilter("ignore", category=torch.jit.TracerWarning)
        if fmt == "torchscript":
            traced = torch.jit.trace(module, example, check_trace=False)
            extra = {"mnn_io.json": json.dumps(io_meta), "mnn_meta.json": json.dumps(meta)}
            atomic_write(path, lambda f: torch.jit.save(traced, f, _extra_files=extra))
        else:
            _write_onnx(module, example, path, io_meta, meta)
    return ExportInfo(str(path), fmt, dtype, ins, outs, _shapes(constants), meta=meta)


def _write_onnx(module: nn.Module, example: tuple, path: Path, io_meta: dict, meta: dict, opset: int = 17) -> None:
    try:
        import onnx
    except ImportError:
        raise ExportError("ONNX export needs the optional extra: pip install 'mnn-torch[onnx]' (onnx is not installed)") from None
    names = list(SEEDED_INPUTS) + list(SEEDED_OUTPUTS)
    buffer = io.BytesIO()
    torch.onnx.export(module, example, buffer, input_names=list(SEEDED_INPUTS), output_names=list(SEEDED_OUTPUTS),
                      dynamic_axes={name: {0: "B"} for name in names}, opset_version=opset, dynamo=False)
    proto = onnx.load_model_from_string(buffer.getvalue())
    proto.doc_string = io_meta["doc"]
    for key, value in (("mnn_io", {k: v for k, v in io_meta.items() if k != "doc"}), ("mnn_meta", meta)):
        entry = proto.metadata_props.add()
        entry.key, entry.value = key, json.dumps(value)
    onnx.checker.check_model(proto)
    atomic_write(path, lambda f: f.write(proto.SerializeToString()))


@torch.no_grad()
def seeded_reference(model: nn.Module, arm, x, z, seed, dtype: str = "float64") -> np.ndarray:
    """The torch path the exports copy: :func:`~mnn_torch.nn.seeded.seeded_inputs` (float64), then
    the model in ``dtype``: q = base + model(u). x (B, x_dim), z (B, r), seed (B, n). Returns (B, n)."""
    m = cpu_copy(model, dtype)
    t = lambda a: torch.as_tensor(np.asarray(a), dtype=F64)  # noqa: E731
    u, base = SEEDED.encode(arm, t(x), t(z), t(seed))
    y, _ = m.step(u.to(DTYPES[dtype]), ())
    return SEEDED.decode(y, base).numpy()


def run_seeded_export(info: ExportInfo, x, z, seed) -> np.ndarray:
    """q (B, n) of a written seeded export for x, z, seed (cast to its dtype), float64."""
    dt = np.float32 if info.dtype == "float32" else np.float64
    x, z, seed = (np.ascontiguousarray(np.asarray(a), dtype=dt) for a in (x, z, seed))
    if info.format == "onnx":
        q = onnx_session(info.path).run(["q"], {"x": x, "z": z, "seed": seed})[0]
    elif info.format == "torchscript":
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", category=DeprecationWarning)
            warnings.simplefilter("ignore", category=FutureWarning)
            mod = torch.jit.load(info.path)
        with torch.no_grad():
            q = mod(*(torch.as_tensor(a) for a in (x, z, seed))).numpy()
    else:
        q = NumpySeededStep.load(info.path)(x, z, seed)
    return np.asarray(q, dtype=np.float64)


def seeded_check_inputs(arm, count: int = 64, seed: int = 0, reach=None, z_range=(-0.01, 0.01)):
    """(x (count, x_dim), z (count, r), seeds (count, n)): seeds uniform inside the joint limits,
    targets within ``reach`` (a :class:`~mnn_torch.data.regions.Reach`, default 0.1 m and
    20 degrees) of their poses, z uniform in ``z_range``."""
    from ..data.regions import Reach, uniform_postures

    rng = np.random.default_rng(seed)
    reach = Reach(0.1, math.radians(20.0)) if reach is None else reach
    seeds = uniform_postures(arm, rng, count)
    x = reach.sample(rng, arm.fk(torch.as_tensor(seeds)).numpy())
    z = rng.uniform(z_range[0], z_range[1], size=(count, arm.r))
    return x, z, seeds


def check_seeded_export(model: nn.Module, arm, info: ExportInfo, count: int = 64, seed: int = 0, reach=None,
                        z_range=(-0.01, 0.01)) -> float:
    """Max |q_exported - q_torch| over ``count`` seeds and targets near them
    (:func:`seeded_check_inputs`), both from the same inputs in the export's dtype
    (:func:`seeded_reference`); sets ``info.check_max_abs_diff`` and ``info.check_targets``."""
    x, z, seeds = seeded_check_inputs(arm, count, seed, reach, tuple(z_range))
    dt = np.float32 if info.dtype == "float32" else np.float64
    x, z, seeds = (a.astype(dt).astype(np.float64) for a in (x, z, seeds))
    ref = seeded_reference(model, arm, x, z, seeds, info.dtype)
    got = run_seeded_export(info, x, z, seeds)
    diff = float(np.abs(got - ref).max())
    info.check_max_abs_diff, info.check_targets = diff, count
    return diff
