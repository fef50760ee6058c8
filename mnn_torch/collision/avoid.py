"""Collision-free answers: a solve's answers checked, and the colliding ones replaced by
another solution of the same target where one is free.

An answer is ``reachable`` only when it is also collision-free (every checked pair at
least the margin apart). A reachable answer that collides is replaced by the first
collision-free one of its target's solution set (``solve(..., solutions=K)``: the
distinct solutions of F(q; seed) = (x, z) inside the limits, in order of phi from the
seed), so the answer stays exact and optimal among the free ones; where none is free the
status is ``z_not_attained`` with a collision-free solution of the pose alone (damped Newton on
the pose from the restart table's nearest postures, the one nearest the seed kept) where
one is found, and ``in_collision`` otherwise: q stays the solver's answer and the pair that
collides is named.
docs/decisions.md gives the alternatives measured.
"""

from __future__ import annotations

import math
from typing import Callable, Optional

import numpy as np
import torch

from ..solve.newton import STATUS
from .model import CollisionModel

__all__ = ["SOLUTIONS", "avoid"]

#: the solutions of a colliding answer's target searched for a free one
SOLUTIONS = 16
#: restart-table postures (nearest poses first) the pose-only search starts from
POSE_STARTS = 32
#: position scale (m) of the pose key that orders the table: 1 rad of rotation code weighs as much
POSE_KEY_M = 0.1


def avoid(out, checker: CollisionModel, x: torch.Tensor, z: torch.Tensor, solve_set: Optional[Callable] = None,
          solutions: int = SOLUTIONS, tol: float = 1e-10) -> None:
    """Check ``out`` (a NetworkIKResult of targets x (B, x_dim), z (B, r)) against ``checker`` in
    place: its ``clearance`` (B,) and ``contact`` (B,) pair names ("" where free) filled, colliding
    reachable answers replaced by a free solution of their target (``solve_set(rows, k)``: the
    result of those rows solved with ``solutions=k``; None: check and mark only), then a free
    pose-only solution (``z_not_attained``), the others marked ``in_collision``."""
    q = out.q.detach().to("cpu", torch.float64).numpy()
    clear, pair = checker.clearance(q)
    hit = out.reachable.cpu().numpy() & ~(clear >= checker.margin)
    rows = np.nonzero(hit)[0]
    if solve_set is not None and len(rows):
        S = solve_set(torch.from_numpy(rows), solutions).solutions
        R, K, n = S.q.shape
        cand = S.q.detach().to("cpu", torch.float64).numpy().reshape(R * K, n)
        valid = np.isfinite(cand).all(-1)
        cc = np.full(R * K, -np.inf)
        ca = np.full(R * K, -1, dtype=np.int64)
        if valid.any():
            cc[valid], ca[valid] = checker.clearance(cand[valid])
        free = (cc >= checker.margin).reshape(R, K)
        pick = np.argmax(free, axis=-1)  # the first free one, in order of phi
        got = np.nonzero(free.any(-1))[0]
        if len(got):
            idx = rows[got]
            _take(out, checker.arm, torch.from_numpy(idx), S.q[torch.from_numpy(got), torch.from_numpy(pick[got])], x, z)
            clear[idx], pair[idx] = cc[got * K + pick[got]], ca[got * K + pick[got]]
    still = np.nonzero(out.reachable.cpu().numpy() & ~(clear >= checker.margin))[0]
    out.status[torch.from_numpy(still).to(out.status.device)] = STATUS.index("in_collision")
    out.reachable[torch.from_numpy(still).to(out.reachable.device)] = False
    if solve_set is not None and len(still):
        got, q, c, a = _free_pose(checker, x[still], out.q0[still].to("cpu", torch.float64), tol)
        idx = still[got]
        if len(idx):
            _take(out, checker.arm, torch.from_numpy(idx), torch.from_numpy(q), x, z)
            out.status[torch.from_numpy(idx).to(out.status.device)] = STATUS.index("z_not_attained")
            clear[idx], pair[idx] = c, a
    out.clearance = torch.from_numpy(clear).to(out.q.device)
    out.contact = [checker.pair_name(int(p)) if not c >= checker.margin else "" for c, p in zip(clear, pair)]


def _take(out, arm, idx: torch.Tensor, q: torch.Tensor, x: torch.Tensor, z: torch.Tensor) -> None:
    """Rows idx of ``out`` take the postures q (R, n), their residual figures and poses measured there."""
    dev = out.q.device
    idx = idx.to(dev)
    q = q.to(out.q)
    out.q[idx] = q
    q0 = out.q0[idx].to(q)
    F = arm.extended_residual(q, q0, x[idx].to(q), z[idx].to(q))
    F = torch.where(torch.isfinite(F), F, torch.full_like(F, math.inf))
    out.residual[idx] = torch.linalg.vector_norm(F, dim=-1).to(out.residual)
    out.position_error[idx] = torch.linalg.vector_norm(F[:, :min(arm.m, 3)], dim=-1).to(out.residual)
    out.z_error[idx] = (F[:, arm.m:].abs().amax(-1) if arm.r else torch.zeros(len(q))).to(out.residual)
    out.nearest[idx] = arm.fk(q).to(out.nearest)


_TABLES: dict = {}


def _table(arm) -> tuple[torch.Tensor, np.ndarray]:
    """The restart table and its pose codes (cached per arm)."""
    from ..seeded import restart_postures

    got = _TABLES.get(id(arm))
    if got is None or got[0] is not arm:
        table = restart_postures(arm)
        got = _TABLES[id(arm)] = (arm, table, arm.fk(table).numpy())
    return got[1], got[2]


def _free_pose(checker: CollisionModel, x: torch.Tensor, seed: torch.Tensor, tol: float):
    """For each target x (R, x_dim): a collision-free solution of the pose alone inside the limits,
    the one nearest its seed (phi's weights) of those found from the :data:`POSE_STARTS` table
    postures whose poses lie nearest. Returns (rows found, their q, clearance, pair)."""
    from ..solve.pose import pose_near

    arm = checker.arm
    table, codes = _table(arm)
    R, S = len(x), min(POSE_STARTS, len(table))
    xs = x.numpy()
    scale = np.ones(codes.shape[1])
    scale[:3] = 1.0 / POSE_KEY_M
    keys = np.rint(((((codes[None, :, :] - xs[:, None, :]) * scale) ** 2).sum(-1)) * 1e6).astype(np.int64)
    order = np.argsort(keys, axis=-1, kind="stable")[:, :S]  # (integer keys: ties by the table index)
    starts = table[torch.from_numpy(order.reshape(-1))]
    q, conv, _ = pose_near(arm, x.repeat_interleave(S, 0), starts, tol)
    qn = q.numpy()
    c, a = checker.clearance(qn)
    free = (conv.numpy() & (c >= checker.margin)).reshape(R, S)
    w = np.asarray(getattr(arm, "weights", np.ones(arm.n)), dtype=np.float64)
    phi = (0.5 * w * (qn.reshape(R, S, -1) - seed.numpy()[:, None, :]) ** 2).sum(-1)
    phi_key = np.where(free, np.rint(phi * 1e12), np.inf)
    pick = np.argmin(phi_key, axis=-1)  # the first of equal keys
    got = np.nonzero(free.any(-1))[0]
    flat = got * S + pick[got]
    return got, qn[flat], c[flat], a[flat]
