"""Collision-free answers: a solve's answers checked, and the colliding ones replaced by
another solution of the same target where one is free.

An answer is ``reachable`` only when it is also collision-free (every checked pair at
least the margin apart). A reachable answer that collides is replaced by the free solution
of F(q; seed) = (x, z) nearest the seed (least phi) among those damped Newton reaches from
the learned starts' postures (:mod:`mnn_torch.runtime.starts`, where the network has them) and the
restart table's postures whose poses lie nearest the target, so the answer stays exact and
meets the optimality condition (the learned starts first; the table's only for the targets
they left without a free one); where none is free, the free solution of the pose alone
nearest the seed from the same starts (status ``z_not_attained``); where none either, the
status is ``in_collision``, q stays the solver's answer and the pair that collides is named.
docs/decisions.md gives the alternatives measured.
"""

from __future__ import annotations

from typing import Callable, Optional

import numpy as np
import torch

from ..solve.newton import STATUS, residual_figures, solve_extended
from .model import CollisionModel

__all__ = ["TABLE_STARTS", "avoid", "flag"]

#: restart-table postures (nearest poses first) a colliding answer's search starts from,
#: after the learned starts
TABLE_STARTS = 32
#: Newton's iterations per start of the search, and its stall patience (a start creeping
#: towards no solution is given up: :func:`~mnn_torch.solve.newton.solve_extended`)
SEARCH_ITER, SEARCH_STALL = 20, 3
#: position scale (m) of the pose key that orders the table: 1 rad of rotation code weighs as much
POSE_KEY_M = 0.1


def avoid(out, checker: CollisionModel, x: torch.Tensor, z: torch.Tensor, search: bool = True,
          proposals: Optional[Callable] = None, tol: float = 1e-10) -> None:
    """Check ``out`` (a NetworkIKResult of targets x (B, x_dim), z (B, r)) against ``checker`` in
    place: its ``clearance`` (B,) and ``contact`` (B,) pair names ("" where free) filled; with
    ``search``, a colliding reachable answer replaced by a free one (see the module's text;
    ``proposals(x_rows)``: the learned starts' postures (R, H, n), or None), else marked
    ``in_collision``."""
    q = out.q.detach().to("cpu", torch.float64).numpy()
    clear, pair = checker.clearance(q)
    rows = np.nonzero(out.reachable.cpu().numpy() & ~(clear >= checker.margin))[0]
    still = rows
    if search and len(rows):
        seed = out.q0[torch.from_numpy(rows)].to("cpu", torch.float64)
        xr, zr = x[torch.from_numpy(rows)], z[torch.from_numpy(rows)]
        starts = _starts(checker.arm, xr, proposals)
        H = starts.shape[1] - min(TABLE_STARTS, starts.shape[1])  # the learned ones first, then the table's
        left = np.arange(len(rows))
        for part in ((slice(0, H), slice(H, None)) if H else (slice(None),)):
            sub = torch.from_numpy(left)
            got, qf, c, a = _nearest_free(checker, xr[sub], zr[sub], seed[sub], starts[sub][:, part], tol, pose_only=False)
            _place(out, checker, rows[left[got]], qf, c, a, clear, pair, x, z, None)
            left = left[np.setdiff1d(np.arange(len(left)), got)]
            if not len(left):
                break
        if len(left):
            sub = torch.from_numpy(left)
            got2, qp, c, a = _nearest_free(checker, xr[sub], zr[sub], seed[sub], starts[sub], tol, pose_only=True)
            _place(out, checker, rows[left[got2]], qp, c, a, clear, pair, x, z, "z_not_attained")
            left = left[np.setdiff1d(np.arange(len(left)), got2)]
        still = rows[left]
    _mark(out, checker, still, clear, pair)


def flag(out, checker: CollisionModel) -> None:
    """Check ``out`` (anything with q (B, n), status (B,) STATUS indices) in place, without a
    search: its ``clearance`` and ``contact`` filled, a reachable answer that collides marked
    ``in_collision``."""
    clear, pair = checker.clearance(out.q.detach().to("cpu", torch.float64).numpy())
    hit = np.nonzero((out.status.cpu().numpy() == STATUS.index("reachable")) & ~(clear >= checker.margin))[0]
    _mark(out, checker, hit, clear, pair)


def _mark(out, checker: CollisionModel, hit: np.ndarray, clear: np.ndarray, pair: np.ndarray) -> None:
    """Rows ``hit`` of ``out`` become ``in_collision`` (not reachable); every row gets its
    ``clearance`` and ``contact``."""
    idx = torch.from_numpy(hit)
    out.status[idx.to(out.status.device)] = STATUS.index("in_collision")
    if hasattr(out, "reachable"):  # (a PathResult has none)
        out.reachable[idx.to(out.reachable.device)] = False
    out.clearance = torch.from_numpy(clear).to(out.q.device)
    out.contact = [checker.pair_name(int(p)) if not c >= checker.margin else "" for c, p in zip(clear, pair)]


def _place(out, checker, idx: np.ndarray, q: np.ndarray, c, a, clear, pair, x, z, status: Optional[str]) -> None:
    """Rows idx of ``out`` take the free postures q, their clearances c and pairs a (and ``status``)."""
    if not len(idx):
        return
    _take(out, checker.arm, torch.from_numpy(idx), torch.from_numpy(q), x, z)
    clear[idx], pair[idx] = c, a
    if status is not None:  # (the pose alone: not reachable, the condition not met)
        out.status[torch.from_numpy(idx).to(out.status.device)] = STATUS.index(status)
        out.reachable[torch.from_numpy(idx).to(out.reachable.device)] = False


def _starts(arm, x: torch.Tensor, proposals: Optional[Callable]) -> torch.Tensor:
    """(R, S, n): the learned starts' postures of each target (non-finite ones dropped to the
    table's), then the :data:`TABLE_STARTS` table postures whose poses lie nearest."""
    from ..runtime.seeded import restart_table

    codes: torch.Tensor | np.ndarray
    table, codes = restart_table(arm)
    codes = codes.numpy()
    xs = x.numpy()
    scale = np.ones(codes.shape[1])
    scale[:3] = 1.0 / POSE_KEY_M
    keys = np.rint(((((codes[None, :, :] - xs[:, None, :]) * scale) ** 2).sum(-1)) * 1e6).astype(np.int64)
    order = np.argsort(keys, axis=-1, kind="stable")  # (integer keys: ties by the table index)
    near = table[torch.from_numpy(order[:, :TABLE_STARTS])]
    if proposals is None:
        return near
    learned = proposals(x).to("cpu", torch.float64)
    spare = table[torch.from_numpy(order[:, TABLE_STARTS:TABLE_STARTS + learned.shape[1]])]
    learned = torch.where(torch.isfinite(learned).all(-1, keepdim=True), learned, spare)
    return torch.cat([learned, near], 1)


def _nearest_free(checker: CollisionModel, x, z, seed, starts, tol: float, pose_only: bool):
    """Per target the free solution nearest its seed (least phi, integer keys) of those reached
    from ``starts`` (R, S, n) by damped Newton (compiled where it can): of F(q; seed) = (x, z), or of
    the pose alone. Returns (rows found, their q, clearance, pair)."""
    arm = checker.arm
    R, S, n = starts.shape
    flat = starts.reshape(R * S, n)
    xs, seeds = x.repeat_interleave(S, 0), seed.repeat_interleave(S, 0)
    # the pose alone: F(q; seed) = (x, g(start; seed)), the start's own g fixing the point of the
    # self-motion manifold, so the compiled square Newton solve serves it too
    zs = arm.constraint(flat, seeds) if pose_only else z.repeat_interleave(S, 0)
    res = solve_extended(arm, xs, flat, q0=seeds, z=zs, tol=tol, max_iter=SEARCH_ITER, stall_patience=SEARCH_STALL)
    q, conv = res.q, res.converged
    qn = q.detach().numpy()
    ok = conv.numpy() & np.isfinite(qn).all(-1)
    c = np.full(R * S, -np.inf)
    a = np.full(R * S, -1, dtype=np.int64)
    if ok.any():
        c[ok], a[ok] = checker.clearance(qn[ok])
    free = (ok & (c >= checker.margin)).reshape(R, S)
    w = np.asarray(getattr(arm, "weights", np.ones(n)), dtype=np.float64)
    phi = (0.5 * w * (qn.reshape(R, S, n) - seed.numpy()[:, None, :]) ** 2).sum(-1)
    phi_key = np.where(free, np.rint(phi * 1e12), np.inf)
    pick = np.argmin(phi_key, axis=-1)  # the first of equal keys
    got = np.nonzero(free.any(-1))[0]
    at = got * S + pick[got]
    return got, qn[at], c[at], a[at]


def _take(out, arm, idx: torch.Tensor, q: torch.Tensor, x: torch.Tensor, z: torch.Tensor) -> None:
    """Rows idx of ``out`` take the postures q (R, n), their residual figures and poses measured there."""
    idx = idx.to(out.q.device)
    q = q.to(out.q)
    out.q[idx] = q
    F = arm.extended_residual(q, out.q0[idx].to(q), x[idx].to(q), z[idx].to(q))
    out.residual[idx], out.position_error[idx], out.z_error[idx] = (v.to(out.residual) for v in residual_figures(arm, F))
    out.nearest[idx] = arm.fk(q).to(out.nearest)
