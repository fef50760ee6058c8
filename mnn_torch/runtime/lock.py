"""Locked joints: some joints held at given values while the others solve the task.

A lock ``{joint: value}`` (the URDF joint name or its 0-based index in the chain) makes those
joints fixed transforms: :func:`locked_chain` is the chain of the free joints, each locked
joint's rotation folded into the next joint's constant transform (or the tip's). The free
joints then solve the task with phi = the joint displacement over the free joints measured
from the seed, and its optimality condition N_f^T grad phi_f = 0 (N_f the null space of the
free joints' Jacobian: eq. 4 of the paper on the smaller chain). With as many free joints as
the task has rows there is no redundancy: phi is not used, only the pose, and the solutions
of a pose are discrete.

The network's answer is the start (with its locked joints set to their values): Newton over
the free joints from it. Where that does not converge, starts from the restart table's free
joints, nearest the seed's first, in rounds (:data:`LOCK_ROUNDS`): the pose alone from each
(:func:`~mnn_torch.solve.pose.pose_near`), then F(q; seed) = (x, 0) from it. The locked joints
come back exactly at the values given.
"""

from __future__ import annotations

import math
from typing import Any

import torch
from torch import Tensor

from ..kinematics.chain import SerialChain
from ..kinematics.urdf import ChainModel, compose
from .seeded import SOLUTION_TOL
from ..solve.newton import solve_extended
from ..solve.pose import pose_near

__all__ = ["LOCK_ROUNDS", "parse_lock", "locked_model", "locked_chain", "solve_locked"]

#: Restart-table postures tried in rounds (nearest the seed first) where Newton from the network's
#: answer fails: the first LOCK_ROUNDS[0], then up to LOCK_ROUNDS[1] for the rows still unsolved, ...
#: (the first round also gives ``solutions``).
LOCK_ROUNDS = (32, 128, 512)
#: Pose-alone iterations from a start (a locked chain's square or redundant pose search).
POSE_ITER = 100


def parse_lock(arm, lock: Any) -> dict:
    """``lock`` {name or index: value} as {index: float}, sorted. ValueError naming the entry for
    an unknown joint, a joint named twice, a value that is not finite or outside the joint's
    limits, or a lock that leaves fewer free joints than the task has rows."""
    if not isinstance(lock, dict) or not lock:
        raise ValueError(f"lock must be a non-empty {{joint: value}} mapping, got {lock!r}")
    names = list(arm.joint_names)
    lo, hi = (t.tolist() for t in arm.joint_limits(torch.float64, "cpu"))
    out: dict = {}
    for key, value in lock.items():
        if isinstance(key, bool):
            raise ValueError(f"lock: {key!r} is not a joint (give its URDF name or index 0..{arm.n - 1})")
        if isinstance(key, int) or (isinstance(key, str) and key.isdigit() and key not in names):
            i = int(key)
            if not 0 <= i < arm.n:
                raise ValueError(f"lock: joint index {i} is not in 0..{arm.n - 1}")
        elif key in names:
            i = names.index(key)
        else:
            raise ValueError(f"lock: unknown joint {key!r}; the chain's joints are {', '.join(names)}")
        if i in out:
            raise ValueError(f"lock: joint {names[i]!r} is locked twice")
        try:
            v = float(value)
        except (TypeError, ValueError):
            raise ValueError(f"lock: {names[i]} = {value!r} is not a number") from None
        if not math.isfinite(v) or not lo[i] <= v <= hi[i]:
            raise ValueError(f"lock: {names[i]} = {v:.6g} is outside its limits [{lo[i]:.6g}, {hi[i]:.6g}]"
                             if math.isfinite(v) else f"lock: {names[i]} = {v} is not finite")
        out[i] = v
    if arm.n - len(out) < arm.m:
        raise ValueError(f"lock: {len(out)} locked joints leave {arm.n - len(out)} free, fewer than the {arm.task} task's "
                         f"{arm.m} rows need")
    return dict(sorted(out.items()))


def _rotation(axis, v: float) -> list:
    """Rodrigues: the rotation by v about the unit ``axis`` (row lists)."""
    x, y, z = axis
    c, s = math.cos(v), math.sin(v)
    C = 1.0 - c
    return [[c + x * x * C, x * y * C - z * s, x * z * C + y * s],
            [y * x * C + z * s, c + y * y * C, y * z * C - x * s],
            [z * x * C - y * s, z * y * C + x * s, c + z * z * C]]


def locked_model(model: ChainModel, lock: dict) -> ChainModel:
    """The :class:`ChainModel` of the free joints: each locked joint's (pre-transform, rotation by
    its value) folded into the next free joint's pre-transform, or into the tip."""
    keep: dict[str, list] = {k: [] for k in ("joint_names", "joint_types", "pre_rot", "pre_trans", "axes", "lower", "upper")}
    acc = ([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], [0.0, 0.0, 0.0])
    for i in range(model.n):
        pre = compose(acc, ([list(r) for r in model.pre_rot[i]], list(model.pre_trans[i])))
        if i in lock:
            acc = compose(pre, (_rotation(model.axes[i], lock[i]), [0.0, 0.0, 0.0]))
            continue
        for k, v in (("joint_names", model.joint_names[i]), ("joint_types", model.joint_types[i]),
                     ("pre_rot", tuple(tuple(r) for r in pre[0])), ("pre_trans", tuple(pre[1])), ("axes", model.axes[i]),
                     ("lower", model.lower[i]), ("upper", model.upper[i])):
            keep[k].append(v)
        acc = ([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], [0.0, 0.0, 0.0])
    tip = compose(acc, ([list(r) for r in model.tip_rot], list(model.tip_trans)))
    return ChainModel(urdf=model.urdf, urdf_sha256=model.urdf_sha256, robot_name=model.robot_name,
                      base_link=model.base_link, tip_link=model.tip_link, **{k: tuple(v) for k, v in keep.items()},
                      tip_rot=tuple(tuple(r) for r in tip[0]), tip_trans=tuple(tip[1]))


def locked_chain(arm: SerialChain, lock: dict) -> SerialChain:
    """The :class:`SerialChain` of ``arm``'s free joints under ``lock`` ({index: value}, as
    :func:`parse_lock` gives), its weights and criteria those of the free joints; cached on the arm."""
    key = ("lock", tuple(lock.items()))
    hit = arm._cache.get(key)
    if hit is None:
        free = _free(arm, lock)
        names = [c for c, _ in arm.criteria]
        hit = SerialChain.from_model(locked_model(arm.model, lock), arm.task, [arm.weights[i] for i in free],
                                     criterion=names, criterion_weights=[w for _, w in arm.criteria],
                                     square=len(free) == arm.m)
        arm._cache[key] = hit
    return hit


def _free(arm, lock: dict) -> list:
    """The indices of the joints ``lock`` leaves free, in chain order."""
    return [i for i in range(arm.n) if i not in lock]


def _full(arm, lock: dict, q_free: Tensor) -> Tensor:
    free = _free(arm, lock)
    q = torch.empty(*q_free.shape[:-1], arm.n, dtype=q_free.dtype, device=q_free.device)
    q[..., free] = q_free
    for i, v in lock.items():
        q[..., i] = v
    return q


def _solve_free(chain: SerialChain, x: Tensor, start: Tensor, seed: Tensor, tol: float, max_iter: int):
    """(q, converged, iterations) of the free joints from ``start`` (R, n_f): F = (x, 0), or the
    pose alone without redundancy."""
    if chain.r == 0:
        return pose_near(chain, x, start, tol, max_iter=POSE_ITER)
    sol = solve_extended(chain, x, start, q0=seed, z=torch.zeros(len(x), chain.r, dtype=x.dtype, device=x.device), tol=tol,
                         max_iter=max_iter)
    return sol.q, sol.converged, sol.iterations


def _table_order(table: Tensor, seed: Tensor) -> Tensor:
    """(R, T) the table's rows in order of their distance to each seed (R, n_f): integer keys of
    the squared distance, then the index."""
    d2 = ((table[None] - seed[:, None]) ** 2).sum(-1)
    keys = torch.round(torch.clamp(d2, max=1e6) * 1e9).to(torch.int64) * len(table) + torch.arange(len(table))
    return torch.argsort(keys, dim=-1)


def _from_table(chain: SerialChain, x: Tensor, seed: Tensor, table: Tensor, order: Tensor, tol: float, max_iter: int):
    """Starts from the table's rows ``order`` (R, C): the pose alone, then F = (x, 0). Returns per
    start (R, C): q (R, C, n_f), found, pose_found (R, C), the poses (R, C, n_f), iterations (R,)."""
    R, C = order.shape
    start = table[order].reshape(R * C, -1)
    xs, ss = x.repeat_interleave(C, 0), seed.repeat_interleave(C, 0)
    pose, pose_ok, its = pose_near(chain, xs, start, tol, max_iter=POSE_ITER)
    if chain.r == 0:
        q, ok = pose, pose_ok
    else:
        q, ok, it2 = _solve_free(chain, xs, pose, ss, tol, max_iter)
        its = its + it2
        ok = ok & pose_ok
    return q.reshape(R, C, -1), ok.reshape(R, C), pose_ok.reshape(R, C), pose.reshape(R, C, -1), its.reshape(R, C).sum(-1)


@torch.no_grad()
def solve_locked(arm: SerialChain, lock: dict, x: Tensor, q_start: Tensor, seed: Tensor, table: Tensor, *, tol: float,
                 max_iter: int, solutions: int = 0) -> dict:
    """Rows x (B, x_dim) from the network's answers q_start (B, n) and seeds (B, n) (float64) with
    ``lock`` ({index: value}); ``table`` (T, n) the restart postures. Returns tensors q (B, n)
    (the locked joints exactly their values), status (B,) (STATUS indices), iterations (B,),
    F (B, n_f) = F_f(q_f; seed_f) - (x, 0) (the pose error alone without redundancy) and its norm
    ``residual`` (B,), and with
    ``solutions`` K the distinct solutions (B, K, n), phi (B, K) over the free joints, count (B,)."""
    chain = locked_chain(arm, lock)
    free = _free(arm, lock)
    lo, hi = chain.joint_limits(x.dtype, x.device)
    s_f = seed[:, free]
    q, ok, its = _solve_free(chain, x, torch.clamp(q_start[:, free], lo, hi), s_f, tol, max_iter)
    status = torch.where(ok, 0, 3)
    out = {"iterations": its.clone()}
    tab = table[:, free].to(x)
    order = _table_order(tab, s_f) if not bool(ok.all()) or solutions else None
    begin = 0
    for end in LOCK_ROUNDS:  # (rounds of starts, each for the rows the last left unsolved)
        need = torch.nonzero(status != 0 if not (solutions and begin == 0) else torch.ones_like(ok))[:, 0]
        end = min(end, len(tab))
        if not len(need) or begin >= end:
            break
        # order is None only when every row is solved and no solutions are asked for: need is then empty
        assert order is not None
        qt, found, pfound, poses, tits = _from_table(chain, x[need], s_f[need], tab, order[need, begin:end], tol, max_iter)
        out["iterations"][need] += tits
        for j, b in enumerate(need.tolist()):
            if int(status[b]) == 0:
                continue
            hit = torch.nonzero(found[j])[:, 0]
            if len(hit):
                q[b], status[b] = qt[j, hit[0]], 0
                continue
            hit = torch.nonzero(pfound[j])[:, 0]
            if int(status[b]) == 3 and len(hit):
                q[b], status[b] = poses[j, hit[0]], 2
        if solutions and begin == 0:
            out.update(_sets(chain, arm, lock, q, status == 0, s_f, need, qt, found, solutions))
        begin = end
    out["q"], out["status"] = _full(arm, lock, q), status
    F = _residual(chain, q, s_f, x)
    out["F"] = F
    out["residual"] = torch.linalg.vector_norm(torch.where(torch.isfinite(F), F, math.inf), dim=-1)
    return out


def _residual(chain: SerialChain, q: Tensor, seed: Tensor, x: Tensor) -> Tensor:
    if chain.r == 0:
        return chain.task_error(q, x)
    return chain.extended_residual(q, seed, x, torch.zeros(len(x), chain.r, dtype=x.dtype, device=x.device))


def _sets(chain, arm, lock, q, reachable, seed, rows, qt, found, k: int) -> dict:
    """Up to k distinct solutions per row (SOLUTION_TOL apart), the answer first where reachable, then the
    table's, in order of phi over the free joints (integer keys rint(phi 1e12), ties as found)."""
    B, n = len(q), arm.n
    out = {"solutions": torch.full((B, k, n), math.nan, dtype=q.dtype), "phi": torch.full((B, k), math.nan, dtype=q.dtype),
           "optimum": torch.zeros(B, k, dtype=torch.int64), "count": torch.zeros(B, dtype=torch.int64)}
    for j, b in enumerate(rows.tolist()):
        cands = [q[b]] if bool(reachable[b]) else []
        for c in torch.nonzero(found[j])[:, 0].tolist():
            if all(float((qt[j, c] - e).abs().max()) > SOLUTION_TOL for e in cands):
                cands.append(qt[j, c])
        if not cands:
            continue
        Q = torch.stack(cands)
        phi = chain.criterion(Q, seed[b].expand_as(Q))
        key = torch.round(torch.clamp(phi, max=1e6) * 1e12).to(torch.int64)
        idx = torch.sort(key, stable=True).indices[:k]
        m = len(idx)
        out["solutions"][b, :m], out["phi"][b, :m], out["count"][b] = _full(arm, lock, Q[idx]), phi[idx], m
    return out
