"""Seeded inverse kinematics anywhere in the workspace, from where the arm is.

Each target comes with a seed posture (the arm's current one); phi is measured from it
(q0 = seed, the paper's "minimum joint displacement between two successive points", eq. 5),
and the answer is the constrained optimum F(q; seed) = (x, z) reached continuously from the
seed. :func:`solve_seeded` does it for a batch (the torch route; :func:`solve_compiled` the
same routes compiled), by one route per target (``NetworkIKResult.route`` indexes
:data:`ROUTES`): ``direct`` (the network's answer within its reach, refined by Newton),
``proposal`` (the learned starts, :mod:`mnn_torch.runtime.starts`), ``steps`` (the segment
from the seed's pose cut into steps within the reach, each predicted and corrected, no joint
moving more than :data:`MAX_JUMP`) and ``restart`` (the fixed table of postures, nearest pose
first). Statuses stay honest (:data:`mnn_torch.solve.newton.STATUS`): ``reachable`` only where
F holds to ``tol`` inside the limits, ``z_not_attained`` where only the pose does. Each route
and why: docs/workspace.md, "What the answer is".
"""

from __future__ import annotations

import math
from typing import Callable, Optional

import numpy as np
import torch
from torch import Tensor, nn

from ..data.regions import Reach, uniform_postures
from ..kinematics.base import Kinematics
from ..nn.coding import SEEDED, Coding
from ..solve import route
from ..solve.newton import REFINE_STALL, RETRY_STALL, solve_extended
from ..solve.pose import pose_near

__all__ = ["ROUTES", "STEP_TOL", "MAX_STEPS", "MAX_JUMP", "RESTARTS", "BOX_REACH", "restart_postures",
           "SOLUTION_STARTS", "SOLUTION_TOL", "check_seeds", "restart_table", "route_options", "solve_seeded", "solve_compiled", "solution_set"]

#: How each target was solved (``NetworkIKResult.route``); ``none``: no route solved it.
ROUTES = ("direct", "steps", "restart", "none", "proposal")
#: Residual the intermediate steps are corrected to (the last one goes to ``tol``).
STEP_TOL = 1e-6
#: Most steps along one segment.
MAX_STEPS = 64
#: Largest joint move between successive steps (rad): beyond it the step left the branch.
MAX_JUMP = 0.75
#: Restart postures tried per target, in order, after the steps failed.
RESTARTS = 256
#: Postures in the restart table (their poses are computed once per arm).
TABLE_SIZE = 1024
#: Restart postures tried at once (the rows a block solves do not try the next block).
RESTART_BLOCK = 8
#: The generator seed of the restart table (numpy's PCG64: the same draws on every machine).
RESTART_SEED = 2003
#: Table postures (nearest pose first) Newton starts from for every solution of a target
#: (``solutions=K``), beside the route's own answer.
SOLUTION_STARTS = 32
#: Two solutions closer than this (rad, the largest joint difference) are one.
SOLUTION_TOL = 1e-6
#: The learned starts' order: their pose keys (the table's) plus this weight (rad^-2) times
#: |start - seed|^2, so of two starts as near the pose the one nearer the seed comes first.
PROPOSAL_NEAR = 0.5
#: The most learned starts a route tries (the first in that order; ``solutions=K`` takes them all).
ROUTE_PROPOSALS = 8
#: The steps of a box network (no seeded reach): position metres, orientation radians.
BOX_REACH = Reach(0.1, math.radians(20.0))



def restart_postures(arm: Kinematics, count: int = TABLE_SIZE) -> Tensor:
    """The restart table: ``count`` postures uniform inside the joint limits, (count, n) float64."""
    return torch.as_tensor(uniform_postures(arm, np.random.default_rng(RESTART_SEED), count))


def check_seeds(arm: Kinematics, seed: Tensor, name: str = "seed") -> None:
    """ValueError naming the first row of ``seed`` (B, n) outside the joint limits."""
    lo, hi = arm.joint_limits_np()
    s = seed.detach().cpu().numpy()
    bad = ((s < lo) | (s > hi)).any(-1)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        j = int(np.flatnonzero((s[i] < lo) | (s[i] > hi))[0])
        raise ValueError(f"{name} row {i} is outside the joint limits: joint {j} = {float(s[i, j]):.6g} "
                         f"not in [{float(lo[j]):.6g}, {float(hi[j]):.6g}]")


class _Solver:
    """The pieces the routes share: the predictors, the Newton corrector and the bookkeeping."""

    def __init__(self, model: nn.Module, arm: Kinematics, coding: Coding, reach: Reach, static: str, tol: float,
                 max_iter: int, backend: str, net_pass: Callable):
        self.model, self.arm, self.coding, self.reach = model, arm, coding, reach
        self.static, self.tol, self.max_iter, self.backend = static, tol, max_iter, backend
        self.net_pass = net_pass

    def network(self, q_from: Tensor, x: Tensor, z: Tensor) -> Tensor:
        """The network's answer (R, n) for targets (x, z) near q_from (a box network ignores q_from)."""
        u, base = self.coding.encode(self.arm, x, z, q_from)
        return self.coding.decode(self.net_pass(self.model, u, self.static), base, fallback=q_from)

    def step_prediction(self, q_from: Tensor, x: Tensor) -> Tensor:
        """Where the next step starts: a seeded network's answer, else the last posture."""
        if self.coding.takes_seed:
            return self.network(q_from, x, torch.zeros(len(x), self.arm.r, dtype=x.dtype, device=x.device))
        return q_from

    def newton(self, x: Tensor, q_start: Tensor, q0: Tensor, z: Tensor, tol: Optional[float] = None,
               damped: bool = False):
        return solve_extended(self.arm, x, q_start, q0=q0, z=z, tol=self.tol if tol is None else tol,
                              max_iter=self.max_iter, newton=not damped,
                              stall_patience=RETRY_STALL if damped else REFINE_STALL, backend=self.backend)

    def march(self, q_start: Tensor, q0: Tensor, x: Tensor, z: Tensor, min_steps: int = 1):
        """Steps from q_start to the targets (rows), phi measured from q0. Returns (q, converged,
        iterations, steps): q the last posture reached (the target's where converged)."""
        arm = self.arm
        x_s = arm.fk(q_start)
        K = torch.clamp(self.reach.steps(x_s, x), min=min_steps, max=MAX_STEPS)
        q = q_start.clone()
        ok = torch.ones(len(x), dtype=torch.bool, device=x.device)
        done = torch.zeros_like(ok)
        its = torch.zeros(len(x), dtype=torch.int64, device=x.device)
        for k in range(1, int(K.max()) + 1 if len(x) else 1):
            idx = torch.nonzero(ok & (k <= K))[:, 0]
            if not len(idx):
                break
            t = k / K[idx].to(torch.float64)
            xk = Reach.along(x_s[idx], x[idx], t)
            zk = t[:, None] * z[idx]
            qp = self.step_prediction(q[idx], xk)
            last = K[idx] == k
            q_new = q[idx].clone()
            conv = torch.zeros(len(idx), dtype=torch.bool, device=x.device)
            for rows, tol in ((last, self.tol), (~last, max(STEP_TOL, self.tol))):
                if bool(rows.any()):
                    sol = self.newton(xk[rows], qp[rows], q0[idx][rows], zk[rows], tol=tol)
                    q_new[rows], conv[rows] = sol.q, sol.converged
                    its[idx[rows]] += sol.iterations
            conv = conv & ((q_new - q[idx]).abs().amax(-1) <= MAX_JUMP)
            q[idx] = torch.where(conv[:, None], q_new, q[idx])
            ok[idx] = conv
            done[idx] = conv & last
        return q, done, its, K


def solve_seeded(
    model: nn.Module,
    arm: Kinematics,
    x: Tensor,
    z: Tensor,
    seed: Tensor,
    *,
    coding: Coding,
    reach: Optional[Reach],
    refine: bool,
    tol: float,
    max_iter: int,
    static: str,
    backend: str,
    restarts: int,
    net_pass: Callable,
    proposals: Optional[Tensor] = None,
    place: str = "before_steps",
) -> dict:
    """The routes of the module docstring for rows x (B, x_dim), z (B, r), seed (B, n) (float64,
    seeds inside the limits). Returns a dict of (B, ...) tensors: q, iterations, route, steps,
    restarts, status (0 reachable, 2 z_not_attained, 3 not_converged) and within_reach.

    Without ``refine`` the network alone: its answer where the target lies within the reach, else
    its answers chained along the steps (no Newton); statuses then say only whether q is inside
    the limits (0) or not (3)."""
    s = _Solver(model, arm, coding, reach or BOX_REACH, static, tol, max_iter, backend, net_pass)
    B, dev = len(x), x.device
    out = {
        "q": seed.clone(),
        "iterations": torch.zeros(B, dtype=torch.int64, device=dev),
        "route": torch.full((B,), ROUTES.index("none"), dtype=torch.int64, device=dev),
        "steps": torch.zeros(B, dtype=torch.int64, device=dev),
        "restarts": torch.zeros(B, dtype=torch.int64, device=dev),
        "status": torch.full((B,), 3, dtype=torch.int64, device=dev),
        "proposals": torch.zeros(B, dtype=torch.int64, device=dev),
    }
    within = s.reach.contains(arm.fk(seed), x) if coding.takes_seed else torch.ones(B, dtype=torch.bool, device=dev)
    out["within_reach"] = within
    if not refine:
        _network_only(s, out, seed, x, z, within)
        return out
    done = _direct(s, out, seed, x, z, within)
    last = out["q"].clone()  # where each row's routes got to (the start of the last resorts)
    pose_found = torch.zeros_like(done)
    order = None if proposals is None or not proposals.shape[1] else _proposal_order(s, x, seed, proposals)
    if order is not None and place == "before_steps":
        _proposals(s, out, done, pose_found, seed, x, z, proposals, order, ~within)
    _steps(s, out, done, torch.nonzero(~done & ~pose_found)[:, 0], last, seed, x, z, within)
    # near the seed a failure is mostly a joint limit in the way: the pose with that joint pinned
    pose_found = _pose_then_optimum(s, out, done, within & ~done, last, seed, x, z, "direct", pose_found)
    if order is not None:
        _proposals(s, out, done, pose_found, seed, x, z, proposals, order,
                   within if place == "before_steps" else torch.ones_like(done))
    if restarts > 0:
        _restarts(s, out, done, pose_found, seed, x, z, restarts)
    _pose_then_optimum(s, out, done, ~done & ~pose_found, last, seed, x, z, "steps", pose_found)
    out["status"] = torch.where(done, 0, out["status"])
    return out


def solve_compiled(model: nn.Module, arm: Kinematics, x: Tensor, z: Tensor, seed: Tensor, *, reach: Reach, tol: float,
                   max_iter: int, restarts: int, static: str, net_pass: Callable, solutions: int = 0,
                   starts: Optional[nn.Module] = None, place: str = "before_steps") -> Optional[dict]:
    """The routes of a seeded network with refinement in one compiled call (:mod:`mnn_torch.solve.route`),
    where it applies (else None): as :func:`solve_seeded`'s for rows x, z, seed (float64 CPU), as
    numpy arrays (q, status, route, iterations, steps, restarts, within_reach) with ``F`` (B, n), the
    residual F(q; seed) - (x, z), and ``fk`` (B, x_dim) at the answers; with ``solutions`` K > 0
    also :func:`solution_set`'s arrays (solutions, phi, optimum, count); ``starts``: a starts
    network, whose postures the kernel computes for the rows that need them, tried at ``place``
    (:func:`solve_seeded`'s). A row whose null space needs the exact formula (rank J < m exactly)
    is solved by the torch route."""
    compiled = route.compiled_route(model, arm, lambda: restart_table(arm)) if x.device.type == "cpu" else None
    if compiled is None:
        return None
    rows = compiled.solve(*(np.ascontiguousarray(t.detach().numpy()) for t in (x, z, seed)), solutions=solutions,
                          starts=SOLUTION_STARTS, learned=starts, **route_options(tol, max_iter, restarts, reach, place))
    keys = ("status", "route", "iterations", "steps", "restarts", "proposals")
    out = {k: rows.field(k) for k in keys}
    out.update(q=rows.arrays["q"], F=rows.arrays["F"], fk=rows.arrays["fk"], within_reach=rows.field("within") != 0)
    sets = ("solutions", "phi", "optimum", "count")
    out.update({k: rows.arrays[k] for k in sets if k in rows.arrays})
    slow = np.nonzero(rows.slow())[0]
    if len(slow):
        ids = torch.from_numpy(slow)
        sub = None
        if starts is not None:
            from .starts import propose

            sub = propose(starts, arm, x[ids])
        o = solve_seeded(model, arm, x[ids], z[ids], seed[ids], coding=SEEDED, reach=reach, refine=True, tol=tol,
                         max_iter=max_iter, static=static, backend="torch", restarts=restarts, net_pass=net_pass,
                         proposals=sub, place=place)
        for k in ("q", "within_reach", *keys):
            out[k][slow] = o[k].numpy()
        out["F"][slow] = arm.extended_residual(o["q"], seed[ids], x[ids], z[ids]).numpy()
        out["fk"][slow] = arm.fk(o["q"]).numpy()
        if solutions > 0:
            sol = solution_set(arm, x[ids], z[ids], seed[ids], o["q"], o["status"] == 0, solutions, reach=reach, tol=tol,
                               max_iter=max_iter, backend="torch", proposals=sub)
            for k in sets:
                out[k][slow] = sol[k].numpy()
    return out


@torch.no_grad()
def solution_set(arm: Kinematics, x: Tensor, z: Tensor, seed: Tensor, q: Tensor, reachable: Tensor, k: int, *,
                 reach: Reach, tol: float, max_iter: int, backend: str = "auto", starts: int = SOLUTION_STARTS,
                 proposals: Optional[Tensor] = None) -> dict:
    """Up to ``k`` distinct solutions of F(q; seed) = (x, z) per row inside the limits (the torch
    reference of the compiled route's, :func:`mnn_torch.solve._route_kernel.solution_rows`): the
    route's answer q (R, n) where ``reachable``, then from every finite learned start (``proposals``
    (R, K, n), in its order) damped Newton on F(q; seed) = (x, z), then the pose first and F from
    it, and the latter from the ``starts`` restart-table
    postures whose poses lie nearest the target (the pose, phi measured from the start, then
    F(q; seed) = (x, z) from it), each kept where it converges inside the limits and lies more than
    :data:`SOLUTION_TOL` from every one kept before. With z = 0 each is classified along the
    self-motion manifold (:func:`~mnn_torch.solve.pose.optimum_kind`) and those that are no minimum
    are dropped. In order of phi measured from the seed (integer keys rint(phi 1e12), ties in the
    order found). Returns tensors solutions (R, k, n) and phi (R, k) (NaN past the count), optimum
    (R, k) int64 (1 minimum, 0 undecided), count (R,) int64."""
    R, n = seed.shape
    s = _Solver(None, arm, SEEDED, reach, "auto", tol, max_iter, backend, None)
    table = restart_postures(arm).to(seed)
    C = min(starts, len(table))
    dev = seed.device
    out = {"solutions": torch.full((R, k, n), math.nan, dtype=seed.dtype, device=dev),
           "phi": torch.full((R, k), math.nan, dtype=seed.dtype, device=dev),
           "optimum": torch.zeros(R, k, dtype=torch.int64, device=dev), "count": torch.zeros(R, dtype=torch.int64, device=dev)}
    if not R:
        return out
    ok, qf = _solution_starts(s, x, z, seed, table, C, proposals)
    found, rows = [], []
    for b in range(R):
        cands = [q[b]] if bool(reachable[b]) else []
        for c in torch.nonzero(ok[b])[:, 0].tolist():
            if all(float((qf[b, c] - e).abs().max()) > SOLUTION_TOL for e in cands):
                cands.append(qf[b, c])
        found += cands
        rows += [b] * len(cands)
    if found:
        _keep_in_phi_order(arm, out, torch.stack(found), torch.tensor(rows, device=dev), x, z, seed, k)
    return out


def _solution_starts(s: _Solver, x: Tensor, z: Tensor, seed: Tensor, table: Tensor, C: int,
                     proposals: Optional[Tensor]) -> tuple[Tensor, Tensor]:
    """:func:`solution_set`'s Newton from every start: (converged inside the limits (R, C'), the
    answers (R, C', n)), the learned starts first (F directly, then the pose first and F from it),
    then the ``C`` table postures nearest the target (the pose, then F)."""
    R, n = seed.shape
    order = (_restart_order(s, x, C) if C else torch.zeros(R, 0, dtype=torch.int64)).to(seed.device)
    start = table[order]  # (R, C, n): the pose first, then F, from each
    K = 0 if proposals is None else proposals.shape[1]
    if proposals is not None and K:
        start = torch.cat([proposals.to(start), start], 1)
        C = start.shape[1]
    finite = torch.isfinite(start).all(-1)
    flat = torch.where(finite[..., None], start, torch.zeros_like(start)).reshape(R * C, n)
    xs, zs, ss = (t.repeat_interleave(C, 0) for t in (x, z, seed))
    pose = s.newton(xs, flat, flat, torch.zeros_like(zs), damped=True)
    fin = s.newton(xs, pose.q, ss, zs, damped=True)
    ok = (pose.converged & fin.converged).reshape(R, C) & finite
    qf = fin.q.reshape(R, C, n)
    if K:  # before them, Newton on F directly from each learned start (the kernel's order)
        first = lambda t: t.reshape(R, C, -1)[:, :K].reshape(R * K, -1)  # noqa: E731
        direct = s.newton(first(xs), first(flat), first(ss), first(zs), damped=True)
        ok = torch.cat([direct.converged.reshape(R, K) & finite[:, :K], ok], 1)
        qf = torch.cat([direct.q.reshape(R, K, n), qf], 1)
    return ok, qf


def _keep_in_phi_order(arm: Kinematics, out: dict, Q: Tensor, rows: Tensor, x: Tensor, z: Tensor, seed: Tensor,
                       k: int) -> None:
    """Fill :func:`solution_set`'s ``out`` from the distinct solutions Q (S, n) of the rows ``rows``
    (S,): those that are no minimum (z = 0) dropped, the rest in order of phi, at most ``k`` a row."""
    from ..solve.pose import optimum_kind

    kind = torch.zeros(len(Q), dtype=torch.int64, device=Q.device)
    flat = (z[rows] == 0).all(-1)
    if bool(flat.any()):
        kind[flat] = optimum_kind(arm, Q[flat], seed[rows][flat], x[rows][flat])
    phi = arm.criterion(Q, seed[rows])
    key = torch.round(torch.clamp(phi, max=1e6) * 1e12).to(torch.int64)
    for b in range(len(seed)):
        idx = torch.nonzero((rows == b) & (kind != -1))[:, 0]
        idx = idx[torch.sort(key[idx], stable=True).indices][:k]
        m = len(idx)
        out["solutions"][b, :m], out["phi"][b, :m], out["optimum"][b, :m] = Q[idx], phi[idx], kind[idx]
        out["count"][b] = m


def route_options(tol: float, max_iter: int, restarts: int, reach: Reach, place: str = "before_steps") -> dict:
    """The compiled route's options (:meth:`mnn_torch.solve.route.CompiledRoute.options`) for these
    settings and this module's constants."""
    return dict(tol=tol, max_iter=max_iter, restarts=restarts, reach=reach, step_tol=max(STEP_TOL, tol), max_jump=MAX_JUMP,
                max_steps=MAX_STEPS, refine_stall=REFINE_STALL, retry_stall=RETRY_STALL, proposals=place,
                near=PROPOSAL_NEAR, route_proposals=ROUTE_PROPOSALS)


def restart_table(arm: Kinematics) -> tuple[Tensor, Tensor]:
    """The restart table and its poses (:func:`restart_postures`, :func:`_table_codes`)."""
    table = restart_postures(arm)
    return table, _table_codes(arm, table)


def _steps(s: _Solver, out: dict, done: Tensor, todo: Tensor, last: Tensor, seed: Tensor, x: Tensor, z: Tensor,
           within: Tensor) -> None:
    """The steps route for the rows ``todo``: the segment from the seed's pose marched in steps
    within the reach (updates ``out``, ``done`` and, beyond the reach, ``last`` in place)."""
    if not len(todo):
        return
    q, conv, its, K = s.march(seed[todo], seed[todo], x[todo], z[todo], min_steps=2)
    out["iterations"][todo] += its
    out["q"][todo] = torch.where(conv[:, None], q, out["q"][todo])
    last[todo] = torch.where(within[todo, None], last[todo], q)
    out["steps"][todo] = torch.where(conv, K, out["steps"][todo])
    out["route"][todo[conv]] = ROUTES.index("steps")
    done[todo] = conv


def _network_only(s: _Solver, out: dict, seed: Tensor, x: Tensor, z: Tensor, within: Tensor) -> None:
    """Without refine: the network's answer (chained along the steps for targets beyond the reach)."""
    q = s.network(seed, x, z)
    far = torch.nonzero(~within)[:, 0]
    if len(far) and s.coding.takes_seed:
        x_s = s.arm.fk(seed[far])
        K = torch.clamp(s.reach.steps(x_s, x[far]), max=MAX_STEPS)
        qf = seed[far].clone()
        for k in range(1, int(K.max()) + 1):
            rows = torch.nonzero(k <= K)[:, 0]
            t = k / K[rows].to(torch.float64)
            zk = torch.where((k == K[rows])[:, None], z[far][rows], torch.zeros_like(z[far][rows]))
            qf[rows] = s.network(qf[rows], Reach.along(x_s[rows], x[far][rows], t), zk)
        q[far] = qf
        out["steps"][far] = K
    out["steps"][within] = 1
    out["q"] = q
    out["status"] = torch.where(s.arm.within_limits(q), 0, 3)


def _direct(s: _Solver, out: dict, seed: Tensor, x: Tensor, z: Tensor, within: Tensor) -> Tensor:
    """The direct route for the rows within the reach. Returns done (B,) bool."""
    done = torch.zeros(len(x), dtype=torch.bool, device=x.device)
    idx = torch.nonzero(within)[:, 0]
    if not len(idx):
        return done
    qp = s.network(seed[idx], x[idx], z[idx])
    sol = s.newton(x[idx], qp, seed[idx], z[idx])
    out["q"][idx] = sol.q
    out["iterations"][idx] += sol.iterations
    conv = sol.converged
    out["route"][idx[conv]] = ROUTES.index("direct")
    out["steps"][idx[conv]] = 1
    done[idx] = conv
    return done


def _pose_then_optimum(s: _Solver, out: dict, done: Tensor, rows: Tensor, start: Tensor, seed: Tensor, x: Tensor,
                       z: Tensor, route: str, pose_found: Optional[Tensor] = None) -> Tensor:
    """For the rows (B,) bool: the pose alone from ``start`` (:func:`pose_near`: joints a limit
    stops stay pinned there), then Newton on F(q; seed) = (x, z) from that pose: where it
    converges the row is done, else the pose solution is the answer (z_not_attained: the optimum
    measured from the seed lies beyond a limit). Updates ``out``, ``done`` and returns
    ``pose_found`` (B,) bool (the rows left at z_not_attained)."""
    pose_found = torch.zeros_like(done) if pose_found is None else pose_found
    todo = torch.nonzero(rows)[:, 0]
    if not len(todo):
        return pose_found
    qp, conv, its = pose_near(s.arm, x[todo], start[todo], s.tol)
    out["iterations"][todo] += its
    ids = todo[conv]
    if not len(ids):
        return pose_found
    qp = qp[conv]
    sol = s.newton(x[ids], qp, seed[ids], z[ids], damped=True)
    out["iterations"][ids] += sol.iterations
    ok = sol.converged & ((sol.q - qp).abs().amax(-1) <= MAX_JUMP)
    out["q"][ids] = torch.where(ok[:, None], sol.q, qp)
    out["route"][ids] = ROUTES.index(route)
    out["steps"][ids] = torch.clamp(out["steps"][ids], min=1)
    out["status"][ids[~ok]] = 2
    done[ids[ok]] = True
    pose_found[ids[~ok]] = True
    return pose_found


def _proposal_order(s: _Solver, x: Tensor, seed: Tensor, prop: Tensor) -> Tensor:
    """(B, K) the learned starts prop (B, K, n) of each target x (B, x_dim) in the order of
    :func:`_restart_order`'s keys on their own poses plus :data:`PROPOSAL_NEAR` |start - seed|^2
    (the kernel's ``_proposal_keys``): a start that is not finite sorts last."""
    B, K, n = prop.shape
    fin = torch.isfinite(prop).all(-1)
    codes = s.arm.fk(torch.where(fin[..., None], prop, torch.zeros_like(prop)).reshape(B * K, n)).reshape(B, K, -1)
    codes = torch.where((fin & torch.isfinite(codes).all(-1))[..., None], codes, torch.full_like(codes, 1e9))
    w_p = 1.0 / s.reach.reach_m
    w_r = 1.0 / (s.reach.reach_rad or 1.0)
    d = (((x[:, None, :3] - codes[..., :3]) * w_p) ** 2).sum(-1)
    if x.shape[-1] >= 9:
        d = d + (((x[:, None, 3:9] - codes[..., 3:9]) * w_r) ** 2).sum(-1)
    d = d + torch.where(codes[..., 0] != 1e9, PROPOSAL_NEAR * ((prop - seed[:, None]) ** 2).sum(-1), 0.0)
    key = torch.round(torch.clamp(d, max=1e9) * 1e6).to(torch.int64) * K + torch.arange(K, device=x.device)
    return torch.sort(key, dim=1).indices


def _restart_order(s: _Solver, x: Tensor, count: int) -> Tensor:
    """(R, count) indices into the restart table, nearest pose to each target first: the key
    |p - p_t|^2 / reach_m^2 + |c - c_t|^2 / reach_rad^2 (c the two stored rotation columns)
    rounded to 1e-6 and made unique by the table index, compared as integers (a tie cannot
    flip with the last bits of a distance: equal keys are ordered by the index)."""
    table = restart_postures(s.arm)
    codes = _table_codes(s.arm, table).to(x)
    w_p = 1.0 / s.reach.reach_m
    w_r = 1.0 / (s.reach.reach_rad or 1.0)
    order = []
    for c in range(0, len(x), 4096):
        xc = x[c:c + 4096]
        d = torch.cdist(xc[:, :3] * w_p, codes[:, :3] * w_p) ** 2
        if x.shape[-1] >= 9:
            d = d + torch.cdist(xc[:, 3:9] * w_r, codes[:, 3:9] * w_r) ** 2
        key = torch.round(torch.clamp(d, max=1e9) * 1e6).to(torch.int64) * len(table) + torch.arange(len(table))
        order.append(torch.topk(key, count, dim=1, largest=False, sorted=True).indices)
    return torch.cat(order)


_CODES: dict = {}


def _table_codes(arm: Kinematics, table: Tensor) -> Tensor:
    """fk of the restart table, computed once per arm (keyed by the arm's description)."""
    key = repr(arm)
    if key not in _CODES:
        _CODES[key] = arm.fk(table)
    return _CODES[key]


def _proposals(s: _Solver, out: dict, done: Tensor, pose_found: Tensor, seed: Tensor, x: Tensor, z: Tensor,
               prop: Tensor, order: Tensor, eligible: Tensor) -> None:
    """The proposal route for the ``eligible`` rows neither done nor with a pose solution (updates
    ``out``, ``done`` and ``pose_found`` in place), with every finite learned start (prop (B, K, n)
    in ``order`` (B, K)): damped Newton on F(q; seed) = (x, z) from each, the first in that order
    that converges wins; for the rows where none does, each again as a restart posture (the
    pose, phi measured from the start, then F(q; seed) = (x, z)): the first that reaches the
    optimum wins, else the first pose solution (z_not_attained); the first
    :data:`ROUTE_PROPOSALS` in that order. Iterations and Newton starts are counted as made in
    that order, up to the winner (the compiled route makes them one at a time)."""
    rows = torch.nonzero(eligible & ~done & ~pose_found)[:, 0]
    if not len(rows):
        return
    order = order[:, :ROUTE_PROPOSALS]  # (the first in that order)
    st = prop[rows[:, None], order[rows]]  # (R, K, n)
    fin = torch.isfinite(st).all(-1)
    keep = _proposals_direct(s, out, done, rows, st, fin, seed, x, z)
    if bool(keep.any()):
        _proposals_via_pose(s, out, done, pose_found, rows[keep], st[keep], fin[keep], seed, x, z)


def _proposals_direct(s: _Solver, out: dict, done: Tensor, rows: Tensor, st: Tensor, fin: Tensor, seed: Tensor,
                      x: Tensor, z: Tensor) -> Tensor:
    """:func:`_proposals`' first pass: the optimum directly from each start st (R, K, n) of the
    rows ``rows``; returns the rows (R,) bool that no start solved."""
    R, K, n = st.shape
    flat = torch.where(fin[..., None], st, torch.zeros_like(st)).reshape(R * K, n)
    xs, ss, zs = (t[rows].repeat_interleave(K, 0) for t in (x, seed, z))
    # the optimum directly from each start
    direct = s.newton(xs, flat, ss, zs, damped=True)
    found = direct.converged.reshape(R, K) & fin
    return ~_take_first(out, done, rows, found, fin, direct.iterations.reshape(R, K), direct.q.reshape(R, K, n))


def _take_first(out: dict, done: Tensor, rows: Tensor, found: Tensor, fin: Tensor, its: Tensor, Q: Tensor) -> Tensor:
    """The proposal route's winner per row: the first start in order that ``found`` (R, K) marks,
    its answer Q (R, K, n) taken; the finite starts up to it counted as made, with their
    iterations ``its`` (R, K). Returns the rows (R,) bool that have one."""
    R, K = found.shape
    hit = found.any(1)
    first = torch.where(hit, found.to(torch.int64).argmax(1), torch.full((R,), K, device=found.device))
    upto = (torch.arange(K, device=found.device)[None] <= first[:, None]) & fin
    out["proposals"][rows] += upto.sum(1)
    out["iterations"][rows] += (its * upto).sum(1)
    ids = rows[hit]
    out["q"][ids] = Q[torch.arange(R, device=found.device)[hit], first[hit]]
    out["route"][ids], out["steps"][ids] = ROUTES.index("proposal"), 1
    done[ids] = True
    return hit


def _proposals_via_pose(s: _Solver, out: dict, done: Tensor, pose_found: Tensor, rows: Tensor, st: Tensor,
                        fin: Tensor, seed: Tensor, x: Tensor, z: Tensor) -> None:
    """:func:`_proposals`' second pass for the rows no start solved directly: the pose from each
    start, then the optimum from the pose; else the first pose solution (z_not_attained)."""
    R, K, n = st.shape
    r = torch.arange(R, device=x.device)
    flat = torch.where(fin[..., None], st, torch.zeros_like(st)).reshape(R * K, n)
    xs, ss, zs = (t[rows].repeat_interleave(K, 0) for t in (x, seed, z))
    pose = s.newton(xs, flat, flat, torch.zeros_like(zs), damped=True)
    fine = s.newton(xs, pose.q, ss, zs, damped=True)
    pconv = pose.converged.reshape(R, K) & fin
    found = pconv & fine.converged.reshape(R, K)
    its = torch.where(fin, pose.iterations.reshape(R, K) + torch.where(pconv, fine.iterations.reshape(R, K), 0), 0)
    hit = _take_first(out, done, rows, found, fin, its, fine.q.reshape(R, K, n))
    po = ~hit & pconv.any(1)
    if bool(po.any()):
        ids = rows[po]
        out["q"][ids] = pose.q.reshape(R, K, n)[r[po], pconv[po].to(torch.int64).argmax(1)]
        out["route"][ids], out["steps"][ids] = ROUTES.index("proposal"), 1
        out["status"][ids] = 2
        pose_found[ids] = True


def _restarts(s: _Solver, out: dict, done: Tensor, pose_found: Tensor, seed: Tensor, x: Tensor, z: Tensor,
              count: int) -> None:
    """The restart route for the rows neither done nor with a pose solution (updates ``out``,
    ``done`` and ``pose_found`` in place): the postures of the restart table whose poses lie
    nearest the target first (:func:`_restart_order`), in blocks of 1, 2, 4 ... up to
    :data:`RESTART_BLOCK` at a time: steps from each to the target with phi measured from it (a pose solution), the first
    in that order that reaches the pose taken (an order, not a comparison of residuals), then
    Newton on F(q; seed) = (x, z) from it; where that does not converge the pose solution is
    the answer (z_not_attained)."""
    todo = torch.nonzero(~done & ~pose_found)[:, 0]
    if not len(todo):
        return
    table = restart_postures(s.arm).to(seed)
    count = min(count, len(table))
    order = torch.full((len(x), count), -1, dtype=torch.int64, device=x.device)
    order[todo] = _restart_order(s, x[todo], count).to(x.device)
    b, size = 0, 1
    while b < count:  # blocks of 1, 2, 4, ... RESTART_BLOCK starts: most rows need only the nearest
        todo = torch.nonzero(~done & ~pose_found)[:, 0]
        if not len(todo):
            break
        idx = order[todo, b:b + size]
        b, size = b + size, min(2 * size, RESTART_BLOCK)
        R, C, n = idx.shape[0], idx.shape[1], s.arm.n
        starts = table[idx.reshape(-1)]
        xs = x[todo][:, None].expand(R, C, x.shape[-1]).reshape(R * C, -1)
        # the pose, phi measured from the start: Newton's pose solution nearest the start
        sol = s.newton(xs, starts, starts, torch.zeros(R * C, s.arm.r, dtype=x.dtype, device=x.device), damped=True)
        conv, its, qp = sol.converged.reshape(R, C), sol.iterations.reshape(R, C), sol.q.reshape(R, C, n)
        hit = conv.any(1)
        first = torch.where(hit, conv.to(torch.int64).argmax(1), torch.full((R,), C - 1, device=conv.device))
        # the starts tried: up to the first that reached the pose
        out["restarts"][todo] += first + 1
        out["iterations"][todo] += (its * (torch.arange(C, device=its.device)[None] <= first[:, None])).sum(1)
        if not bool(hit.any()):
            continue
        ids = todo[hit]
        q_pose = qp[hit, first[hit]]
        fin = s.newton(x[ids], q_pose, seed[ids], z[ids], damped=True)
        out["iterations"][ids] += fin.iterations
        ok = fin.converged
        out["q"][ids] = torch.where(ok[:, None], fin.q, q_pose)
        out["route"][ids] = ROUTES.index("restart")
        out["steps"][ids] = 1
        out["status"][ids[~ok]] = 2
        done[ids[ok]] = True
        pose_found[ids[~ok]] = True
