"""The seeded routes of :func:`mnn_torch.runtime.seeded.solve_seeded` for a batch of targets, compiled
with numba (imported only by :mod:`mnn_torch.solve.route`).

One target at a time, parallel over blocks of targets, every stage in compiled code: the
direct answer (the seeded coding, the MLP, Newton), the steps along the task-space segment
(each step the network's answer from the last posture, corrected by Newton), and the restarts
from the fixed table (nearest poses first, Newton on the pose, then on F(q; seed) = (x, z)).
The arithmetic is the torch route's, stage by stage, built from the stream's and the Newton
kernel's functions (:mod:`~mnn_torch.solve._stream_kernel`, :mod:`~mnn_torch.solve._kernel`);
the network runs in float64.

Where the routes fail, the pose with a joint pinned on its limit (:func:`_pose_near`, the
arithmetic of :func:`~mnn_torch.solve.pose.pose_near`) and Newton on F(q; seed) = (x, z) from
it, as the torch route does. A row whose null space needs the torch path's exact formula (rank
J < m exactly) comes back with ``handoff`` :data:`SLOW`, for the torch route.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from ._kernel import JIT, lu, lu_solve, reached, residual, rotation_from_code, so3_log, solve_row
from ._stream_kernel import H_M, H_POSE, H_WIDEST, H_XDIM, P_CODING_STEP, P_LAMBDA
from ._stream_kernel import chain_views as _chain
from ._stream_kernel import coding as _coding
from ._stream_kernel import mlp as _mlp
from ._stream_kernel import views as _views

#: Routes (mnn_torch.runtime.seeded.ROUTES' order) and statuses (mnn_torch.solve.newton.STATUS' indices).
DIRECT, STEPS, RESTART, NONE, PROPOSAL = 0, 1, 2, 3, 4
REACHABLE, Z_NOT_ATTAINED, NOT_CONVERGED = 0, 2, 3
#: handoff: the row is finished; the whole row needs the torch route (a J_F on the way that
#: needs its exact formula, rank J < m exactly).
DONE, SLOW = 0, 1
#: pose_near's defaults (its max_iter and max_step), which the seeded route's pose search takes.
POSE_MAX_ITER, POSE_MAX_STEP = 30, 0.5
#: per-row integer outputs (columns of ``info``)
I_STATUS, I_ROUTE, I_ITERATIONS, I_STEPS, I_RESTARTS, I_WITHIN, I_PROPOSALS, I_HANDOFF = range(8)
INFO_SIZE = 8
#: where the learned starts (the ``prop`` rows) are tried (iopts[7]): after the steps, before the
#: table; or before the steps, for the targets beyond the reach.
AFTER_STEPS, BEFORE_STEPS = 0, 1

#: targets per block of parallel work: the rows' costs differ by 100x (a direct answer
#: against a restart search), so small blocks keep both threads busy.
BLOCK = 4


@njit(**JIT)
def _code_rotation(x, R):
    rotation_from_code(x, R)


@njit(**JIT)
def _so3_exp(w, R):
    """Rodrigues (rotations.so3_exp): R = I + a K + b K^2, the series near 0."""
    th2 = w[0] * w[0] + w[1] * w[1] + w[2] * w[2]
    if th2 < 1e-12:
        a = 1.0 - th2 / 6.0
        b = 0.5 - th2 / 24.0
    else:
        th = math.sqrt(th2)
        a = math.sin(th) / th
        b = (1.0 - math.cos(th)) / th2
    w0, w1, w2 = w[0], w[1], w[2]
    # K = [w]x; K^2 = w w^T - |w|^2 I
    R[0, 0] = 1.0 + b * (w0 * w0 - th2)
    R[1, 1] = 1.0 + b * (w1 * w1 - th2)
    R[2, 2] = 1.0 + b * (w2 * w2 - th2)
    R[0, 1] = -a * w2 + b * w0 * w1
    R[1, 0] = a * w2 + b * w0 * w1
    R[0, 2] = a * w1 + b * w0 * w2
    R[2, 0] = -a * w1 + b * w0 * w2
    R[1, 2] = -a * w0 + b * w1 * w2
    R[2, 1] = a * w0 + b * w1 * w2


@njit(**JIT)
def _distance(xs, x, pose, Ra, Rb):
    """(position distance, rotation angle) from code xs to code x (Reach.distance)."""
    dp = math.sqrt((x[0] - xs[0]) ** 2 + (x[1] - xs[1]) ** 2 + (x[2] - xs[2]) ** 2)
    if not pose:
        return dp, 0.0
    _code_rotation(xs, Ra)
    _code_rotation(x, Rb)
    d = 0.0
    for i in range(3):
        for j in range(3):
            d += (Ra[i, j] - Rb[i, j]) ** 2
    return dp, 2.0 * math.asin(min(math.sqrt(d) / (2.0 * math.sqrt(2.0)), 1.0))


@njit(**JIT)
def _within(xs, x, pose, reach_m, reach_rad, Ra, Rb):
    """Reach.contains."""
    dp, ang = _distance(xs, x, pose, Ra, Rb)
    ok = dp <= reach_m * (1 + 1e-9)
    if reach_rad > 0:
        ok = ok and ang <= reach_rad * (1 + 1e-9)
    return ok


@njit(**JIT)
def _step_count(xs, x, pose, reach_m, reach_rad, Ra, Rb):
    """Reach.steps: the fewest equal steps within the reach (a non-finite distance: 1)."""
    dp, ang = _distance(xs, x, pose, Ra, Rb)
    k = dp / reach_m
    if reach_rad > 0:
        k = max(k, ang / reach_rad)
    if not math.isfinite(k):
        k = 1.0
    return max(int(math.ceil(k - 1e-9)), 1)


@njit(**JIT)
def _along(xs, x, t, pose, Ra, Rb, E, w, Ex, R, out):
    """Reach.along: the code at fraction t of the segment xs -> x (t >= 1: x itself)."""
    if t >= 1.0:
        for i in range(x.shape[0]):
            out[i] = x[i]
        return
    for i in range(3):
        out[i] = xs[i] + t * (x[i] - xs[i])
    if not pose:
        return
    _code_rotation(xs, Ra)
    _code_rotation(x, Rb)
    for i in range(3):
        for j in range(3):
            E[i, j] = Ra[0, i] * Rb[0, j] + Ra[1, i] * Rb[1, j] + Ra[2, i] * Rb[2, j]
    so3_log(E, w)
    for i in range(3):
        w[i] *= t
    _so3_exp(w, Ex)
    for i in range(3):
        for j in range(3):
            R[i, j] = Ra[i, 0] * Ex[0, j] + Ra[i, 1] * Ex[1, j] + Ra[i, 2] * Ex[2, j]
    for i in range(3):
        out[3 + i] = R[i, 0]
        out[6 + i] = R[i, 1]


#: Table postures picked one at a time (a scan for the next smallest key) before one sort orders
#: the rest: most targets need one or two, and a sort of the whole table costs more than the solve.
LAZY = 16


@njit(**JIT)
def _table_keys(x, codes, reach_m, reach_rad, keys):
    """seeded._restart_order's keys of every table posture for target x into keys (T,) int64:
    |p - p_t|^2 / reach_m^2 + |c - c_t|^2 / reach_rad^2 rounded to 1e-6, times T plus the index
    (unique: equal distances are ordered by the index)."""
    T = codes.shape[0]
    for j in range(T):
        keys[j] = _key(_pose_distance(x, codes[j], reach_m, reach_rad), T, j)


@njit(**JIT)
def _pose_distance(x, c, reach_m, reach_rad):
    """|p - p_c|^2 / reach_m^2 + |c - c_c|^2 / reach_rad^2 between target x and code c (x_dim,)."""
    w_p = 1.0 / reach_m
    w_r = 1.0 / (reach_rad if reach_rad > 0 else 1.0)
    d = 0.0
    for i in range(3):
        d += ((x[i] - c[i]) * w_p) ** 2
    if x.shape[0] >= 9:
        for i in range(3, 9):
            d += ((x[i] - c[i]) * w_r) ** 2
    return d


@njit(**JIT)
def _key(d, T, j):
    """An order key: d rounded to 1e-6 (at most 1e9), times T plus the index j (unique)."""
    return np.int64(np.rint(min(d, 1e9) * 1e6)) * T + j


@njit(**JIT)
def propose_row(x, P2, L2, lo, hi, SP, prop):
    """The starts network packed in (P2, L2) (a StaticMLP with K heads, its output normalisation
    repeated per head: route.pack_starts) on the target code x, in float64: every head's posture
    into prop (K, n), clamped into [lo, hi]; a head whose posture is not finite stays NaN. SP
    (5, widest) scratch."""
    K, n = prop.shape
    _, o = _chain(P2, L2, n)
    y = SP[4]
    _mlp(P2, o, L2, x, SP[0], SP[1], SP[2], SP[3], y)
    for k in range(K):
        fin = True
        for i in range(n):
            fin = fin and math.isfinite(y[k * n + i])
        for i in range(n):
            prop[k, i] = min(max(y[k * n + i], lo[i]), hi[i]) if fin else np.nan


@njit(**JIT)
def _proposal_keys(x, seed, prop, pose, C, S, reach_m, reach_rad, near, pcodes, keys):
    """The learned starts prop (K, n)'s keys: :func:`_table_keys`' on their poses (into pcodes
    (K, x_dim)) plus ``near`` |prop_j - seed|^2 (rad^-2), rounded to 1e-6 as the table's; a start
    that is not finite (or whose pose is not) gets the largest key."""
    K = prop.shape[0]
    for j in range(K):
        fin = True
        for i in range(prop.shape[1]):
            fin = fin and math.isfinite(prop[j, i])
        if fin:
            reached(prop[j], pose, C, S, False, pcodes[j])
        for i in range(pcodes.shape[1]):
            fin = fin and math.isfinite(pcodes[j, i])
        if not fin:
            for i in range(pcodes.shape[1]):
                pcodes[j, i] = 1e9
    for j in range(K):
        d = _pose_distance(x, pcodes[j], reach_m, reach_rad)
        if pcodes[j, 0] != 1e9:
            for i in range(seed.shape[0]):
                d += near * (prop[j, i] - seed[i]) ** 2
        keys[j] = _key(d, K, j)


@njit(**JIT)
def _start(keys, order, b):
    """The table index of the b-th smallest key (b = 0, 1, ... in turn), ``order`` (T,) its memory:
    the first :data:`LAZY` by a scan for the smallest key above the last one, then all by one sort."""
    if b < LAZY:
        prev = keys[order[b - 1]] if b > 0 else -1
        best, best_key = -1, np.iinfo(np.int64).max
        for j in range(keys.shape[0]):
            k = keys[j]
            if k > prev and k < best_key:
                best, best_key = j, k
        order[b] = best
    elif b == LAZY:
        order[:] = np.argsort(keys)
    return order[b]


# Over 60 lines: one target's whole route; its stages share some twenty scratch arrays and options a split would pass along.
@njit(**JIT)
def route_row(x, z, seed, P, L, F, I, table, codes, opts, iopts, q, info, W, PN, TK, P2, L2, prop, PK, SP):
    """The route of one target (module docstring) into q (n,) and info (INFO_SIZE,); W and PN scratch.
    The learned starts: the starts network packed in (P2, L2) gives ``prop`` (K, n) (K = 0: none)
    when the route first needs them (:func:`propose_row`), tried where iopts[7] says
    (:data:`AFTER_STEPS`, :data:`BEFORE_STEPS`); PK (their poses (K, x_dim) float, keys (2, K)
    int64) and SP (the network's layers) their scratch."""
    n = seed.shape[0]
    m, pose, x_dim = L[H_M], L[H_POSE] != 0, L[H_XDIM]
    C, o_net = _chain(P, L, n)
    lo, hi = C[5], C[6]
    S, Rd, rv, rn, qn, dq, LU, tmp, xo, piv, AJ, u, base, start, h0, h1, g0, g1, _ = _views(F, I, n, m, x_dim,
                                                                                         L[H_WIDEST])
    tol, step_tol, max_step, damping, max_jump, reach_m, reach_rad = opts[0], opts[1], opts[2], opts[3], opts[4], opts[5], opts[6]
    direct_jump, near = opts[7], opts[8]
    max_iter, limit_patience, clamp, refine_stall, retry_stall, max_steps, restarts, where, cap = (
        iopts[0], iopts[1], iopts[2] != 0, iopts[3], iopts[4], iopts[5], iopts[6], iopts[7], iopts[8])
    lam, cstep = P[P_LAMBDA], P[P_CODING_STEP]
    qp, qc, xs, xk, zk, w3 = W[0, :n], W[1, :n], W[2, :x_dim], W[3, :x_dim], W[4, :n - m], W[5, :3]
    Ra, Rb = W[6, :9].reshape((3, 3)), W[7, :9].reshape((3, 3))
    E, Ex = W[8, :9].reshape((3, 3)), W[9, :9].reshape((3, 3))
    Rm = W[10, :9].reshape((3, 3))
    zero = W[11, :n - m]
    last = W[12, :n]  # where the routes got to: the start of the last pose search
    keep = W[13, :n]  # the learned starts' first pose solution
    for i in range(zero.shape[0]):
        zero[i] = 0.0
    its = 0

    for i in range(INFO_SIZE):
        info[i] = 0
    for i in range(n):
        q[i] = seed[i]
        last[i] = seed[i]
    reached(seed, pose, C, S, False, xs)
    within = _within(xs, x, pose, reach_m, reach_rad, Ra, Rb)
    info[I_WITHIN] = 1 if within else 0
    # direct
    if within:
        if not _coding(seed, x, z, pose, m, C, S, Rd, rv, AJ, piv, tmp, dq, lam, cstep, u, base):
            _finish(info, its, NOT_CONVERGED, NONE, 0, 0, SLOW)
            return
        _mlp(P, o_net, L, u, h0, h1, g0, g1, tmp)
        _answer(base, tmp, seed, q, lo, hi, clamp)
        res, it, slow = solve_row(q, seed, x, z, pose, m, C, S, Rd, rv, rn, qn, dq, LU, piv, tmp, xo, tol,
                                   max_iter, max_step, damping, clamp, limit_patience, True, refine_stall)
        if slow:
            _finish(info, its, NOT_CONVERGED, NONE, 0, 0, SLOW)
            return
        its += it
        for i in range(n):
            last[i] = q[i]
        if converged(res, tol, q, lo, hi) and largest_move(q, seed) <= direct_jump:
            _finish(info, its, REACHABLE, DIRECT, 1, 0, DONE)
            return
    if prop.shape[0] > 0 and where == BEFORE_STEPS and not within:
        ended, its = _learned(x, z, seed, P2, L2, SP, prop, PK, zero, pose, m, C, S, Rd, rv, rn, qn, dq, LU, piv, tmp, xo,
                              tol, max_iter, max_step, damping, clamp, limit_patience, retry_stall, reach_m, reach_rad,
                              near, cap, qp, qc, q, keep, info, its)
        if ended:
            return
    # steps from the seed, at least two
    K = min(max(_step_count(xs, x, pose, reach_m, reach_rad, Ra, Rb), 2), max_steps)
    for i in range(n):
        qc[i] = seed[i]
    ok = True
    for k in range(1, K + 1):
        t = k / float(K)
        _along(xs, x, t, pose, Ra, Rb, E, w3, Ex, Rm, xk)
        for j in range(zk.shape[0]):
            zk[j] = t * z[j]
        if not _coding(qc, xk, zero, pose, m, C, S, Rd, rv, AJ, piv, tmp, dq, lam, cstep, u, base):
            _finish(info, its, NOT_CONVERGED, NONE, 0, 0, SLOW)
            return
        _mlp(P, o_net, L, u, h0, h1, g0, g1, tmp)
        _answer(base, tmp, qc, qp, lo, hi, clamp)
        res, it, slow = solve_row(qp, seed, xk, zk, pose, m, C, S, Rd, rv, rn, qn, dq, LU, piv, tmp, xo,
                                   tol if k == K else max(step_tol, tol), max_iter, max_step, damping, clamp,
                                   limit_patience, True, refine_stall)
        if slow:
            _finish(info, its, NOT_CONVERGED, NONE, 0, 0, SLOW)
            return
        its += it
        if not (converged(res, tol if k == K else max(step_tol, tol), qp, lo, hi) and largest_move(qp, qc) <= max_jump):
            ok = False
            break
        for i in range(n):
            qc[i] = qp[i]
    if ok:
        for i in range(n):
            q[i] = qc[i]
        _finish(info, its, REACHABLE, STEPS, K, 0, DONE)
        return
    if not within:
        for i in range(n):
            last[i] = qc[i]
    else:  # near the seed a failure is mostly a joint limit in the way: that joint pinned
        got, it = _pose_then(last, x, z, seed, zero, pose, m, C, S, Rd, rv, rn, qn, dq, LU, piv, tmp, xo, tol,
                             max_iter, max_step, damping, clamp, limit_patience, retry_stall, max_jump, qp, q, PN)
        its += it
        if got != NOT_FOUND:
            _finish(info, its, REACHABLE if got == FOUND else Z_NOT_ATTAINED, DIRECT, 1, 0, SLOW if got == GOT_SLOW else DONE)
            return
    if prop.shape[0] > 0 and (where == AFTER_STEPS or within):
        ended, its = _learned(x, z, seed, P2, L2, SP, prop, PK, zero, pose, m, C, S, Rd, rv, rn, qn, dq, LU, piv, tmp, xo,
                              tol, max_iter, max_step, damping, clamp, limit_patience, retry_stall, reach_m, reach_rad,
                              near, cap, qp, qc, q, keep, info, its)
        if ended:
            return
    # restarts: the table's postures whose poses lie nearest the target first
    T = table.shape[0]
    count = min(restarts, T)
    if count > 0:
        keys, order = TK[0, :T], TK[1, :T]
        _table_keys(x, codes, reach_m, reach_rad, keys)
        for b in range(count):
            got, it = _table_start(_start(keys, order, b), x, z, seed, table, zero, pose, m, C, S, Rd, rv, rn, qn, dq, LU,
                                   piv, tmp, xo, tol, max_iter, max_step, damping, clamp, limit_patience, retry_stall, qp,
                                   qc, q)
            its += it
            if got == GOT_SLOW:
                _finish(info, its, NOT_CONVERGED, NONE, 0, b + 1, SLOW)
                return
            if got == FOUND:
                _finish(info, its, REACHABLE, RESTART, 1, b + 1, DONE)
                return
            if got == POSE_ONLY:
                for i in range(n):
                    q[i] = qp[i]
                _finish(info, its, Z_NOT_ATTAINED, RESTART, 1, b + 1, DONE)
                return
    # no route reached the pose: the pose from where the routes got to
    got, it = _pose_then(last, x, z, seed, zero, pose, m, C, S, Rd, rv, rn, qn, dq, LU, piv, tmp, xo, tol,
                         max_iter, max_step, damping, clamp, limit_patience, retry_stall, max_jump, qp, q, PN)
    its += it
    if got == NOT_FOUND:
        _finish(info, its, NOT_CONVERGED, NONE, 0, count, DONE)
    else:
        _finish(info, its, REACHABLE if got == FOUND else Z_NOT_ATTAINED, STEPS, 1, count, SLOW if got == GOT_SLOW else DONE)


@njit(**JIT)
def _proposals(x, z, seed, prop, PK, zero, pose, m, C, S, Rd, rv, rn, qn, dq, LU, piv, tmp, xo, tol, max_iter, max_step,
               damping, clamp, limit_patience, retry_stall, reach_m, reach_rad, near, cap, qp, qc, q, keep):
    """The learned starts prop (K, n) in the order of :func:`_proposal_keys`: first damped Newton on
    F(q; seed) = (x, z) from each, up to the first that converges inside the limits (FOUND, q
    that optimum); where none does, each again as a table posture (:func:`_table_start`: the
    pose, then F from it), up to the first that reaches the optimum (FOUND), else POSE_ONLY with
    the first pose solution in qp (``keep`` (n,) its scratch), or NOT_FOUND; only the first
    ``cap`` in that order. Returns (what, iterations, Newton starts made from them); a start that
    is not finite is not tried."""
    pcodes, PKEY = PK
    K = prop.shape[0]
    n = q.shape[0]
    lo, hi = C[5], C[6]
    keys, order = PKEY[0, :K], PKEY[1, :K]
    _proposal_keys(x, seed, prop, pose, C, S, reach_m, reach_rad, near, pcodes, keys)
    its, tried, pose_only = 0, 0, False
    K = min(K, cap)
    for b in range(K):
        j = _start(keys, order, b)
        if pcodes[j, 0] == 1e9:
            break
        for i in range(n):
            q[i] = min(max(prop[j, i], lo[i]), hi[i]) if clamp else prop[j, i]
        res, it, slow = solve_row(q, seed, x, z, pose, m, C, S, Rd, rv, rn, qn, dq, LU, piv, tmp, xo, tol, max_iter,
                                   max_step, damping, clamp, limit_patience, False, retry_stall)
        its += it
        tried += 1
        if slow:
            return GOT_SLOW, its, tried
        if converged(res, tol, q, lo, hi):
            return FOUND, its, tried
    for b in range(K):
        j = _start(keys, order, b)
        if pcodes[j, 0] == 1e9:
            break  # (the rest are not finite either: they sort last)
        got, it = _table_start(j, x, z, seed, prop, zero, pose, m, C, S, Rd, rv, rn, qn, dq, LU, piv, tmp, xo, tol,
                               max_iter, max_step, damping, clamp, limit_patience, retry_stall, qp, qc, q)
        its += it
        tried += 1
        if got == FOUND or got == GOT_SLOW:
            return got, its, tried
        if got == POSE_ONLY and not pose_only:
            pose_only = True
            for i in range(n):
                keep[i] = qp[i]
    if pose_only:
        for i in range(n):
            qp[i] = keep[i]
        return POSE_ONLY, its, tried
    return NOT_FOUND, its, tried


@njit(**JIT)
def _learned(x, z, seed, P2, L2, SP, prop, PK, zero, pose, m, C, S, Rd, rv, rn, qn, dq, LU, piv, tmp, xo, tol, max_iter,
             max_step, damping, clamp, limit_patience, retry_stall, reach_m, reach_rad, near, cap, qp, qc, q, keep, info, its):
    """The learned starts' stage of :func:`route_row`: the starts network's postures
    (:func:`propose_row`), tried (:func:`_proposals`). Returns (whether it ended the route, the
    row's iterations so far)."""
    propose_row(x, P2, L2, C[5], C[6], SP, prop)
    got, it, tried = _proposals(x, z, seed, prop, PK, zero, pose, m, C, S, Rd, rv, rn, qn, dq, LU, piv, tmp, xo, tol, max_iter,
                                max_step, damping, clamp, limit_patience, retry_stall, reach_m, reach_rad, near, cap, qp, qc,
                                q, keep)
    its += it
    return _proposal_end(info, its, got, tried, qp, q), its


@njit(**JIT)
def _proposal_end(info, its, got, tried, qp, q):
    """Whether the learned starts ended the route (:func:`_finish` then called): the optimum
    (reachable), the pose alone (z_not_attained, q the pose solution) or a J_F for the torch route."""
    info[I_PROPOSALS] += tried
    if got == NOT_FOUND:
        return False
    if got == GOT_SLOW:
        _finish(info, its, NOT_CONVERGED, NONE, 0, 0, SLOW)
    elif got == FOUND:
        _finish(info, its, REACHABLE, PROPOSAL, 1, 0, DONE)
    else:
        for i in range(q.shape[0]):
            q[i] = qp[i]
        _finish(info, its, Z_NOT_ATTAINED, PROPOSAL, 1, 0, DONE)
    return True


@njit(**JIT)
def pose_from(start, x, z, seed, P, L, F, I, opts, iopts, W, PN, q):
    """:func:`_pose_then` from ``start`` for one target (the pose alone, joints a limit stops pinned,
    then F(q; seed) = (x, z) from it, kept within opts' max_jump of the pose) into q, with the
    route's scratch. Returns (what, iterations): NOT_FOUND, FOUND, POSE_ONLY or GOT_SLOW."""
    n = seed.shape[0]
    m, pose, x_dim = L[H_M], L[H_POSE] != 0, L[H_XDIM]
    C, _ = _chain(P, L, n)
    S, Rd, rv, rn, qn, dq, LU, tmp, xo, piv = _views(F, I, n, m, x_dim, L[H_WIDEST])[:10]
    zero = W[11, :n - m]
    for i in range(zero.shape[0]):
        zero[i] = 0.0
    return _pose_then(start, x, z, seed, zero, pose, m, C, S, Rd, rv, rn, qn, dq, LU, piv, tmp, xo, opts[0], iopts[0],
                      opts[2], opts[3], iopts[2] != 0, iopts[1], iopts[4], opts[4], W[0, :n], q, PN)


#: what :func:`_pose_then` and :func:`_table_start` found: no pose; the pose and the optimum; the
#: pose alone; a J_F the torch path's exact formula must handle.
NOT_FOUND, FOUND, POSE_ONLY, GOT_SLOW = 0, 1, 2, 3


@njit(**JIT)
def _table_start(j, x, z, seed, table, zero, pose, m, C, S, Rd, rv, rn, qn, dq, LU, piv, tmp, xo, tol, max_iter, max_step,
                 damping, clamp, limit_patience, retry_stall, qp, q0, q):
    """Damped Newton from table posture j: the pose, phi measured from the start (q0 its copy), into
    qp; then F(q; seed) = (x, z) from that pose into q. Returns (what, iterations): NOT_FOUND (no
    pose), POSE_ONLY (the pose in qp, q did not converge), FOUND (q the optimum) or GOT_SLOW."""
    lo, hi = C[5], C[6]
    n = q.shape[0]
    for i in range(n):
        qp[i] = min(max(table[j, i], lo[i]), hi[i]) if clamp else table[j, i]
        q0[i] = table[j, i]
    res, its, slow = solve_row(qp, q0, x, zero, pose, m, C, S, Rd, rv, rn, qn, dq, LU, piv, tmp, xo, tol, max_iter,
                                max_step, damping, clamp, limit_patience, False, retry_stall)
    if slow:
        return GOT_SLOW, 0
    if not converged(res, tol, qp, lo, hi):
        return NOT_FOUND, its
    res, it, slow = _to_optimum(qp, q, x, z, seed, pose, m, C, S, Rd, rv, rn, qn, dq, LU, piv, tmp, xo, tol, max_iter,
                                max_step, damping, clamp, limit_patience, retry_stall)
    if slow:
        return GOT_SLOW, its
    return (FOUND if converged(res, tol, q, lo, hi) else POSE_ONLY), its + it


@njit(**JIT)
def _to_optimum(qp, q, x, z, seed, pose, m, C, S, Rd, rv, rn, qn, dq, LU, piv, tmp, xo, tol, max_iter, max_step, damping,
                clamp, limit_patience, retry_stall):
    """Damped Newton on F(q; seed) = (x, z) from the pose solution qp, into q. Returns solve_row's
    (residual, iterations, slow)."""
    for i in range(q.shape[0]):
        q[i] = qp[i]
    return solve_row(q, seed, x, z, pose, m, C, S, Rd, rv, rn, qn, dq, LU, piv, tmp, xo, tol, max_iter, max_step, damping,
                      clamp, limit_patience, False, retry_stall)


@njit(**JIT)
def _pose_then(start, x, z, seed, zero, pose, m, C, S, Rd, rv, rn, qn, dq, LU, piv, tmp, xo, tol, max_iter, max_step,
               damping, clamp, limit_patience, retry_stall, max_jump, qp, q, PN):
    """seeded._pose_then_optimum for one row: the pose alone from ``start`` (:func:`_pose_near`, joints a
    limit stops pinned there), then damped Newton on F(q; seed) = (x, z) from it; q (n,) is that
    optimum (FOUND) or, where Newton does not converge or jumps more than max_jump, the pose
    solution (POSE_ONLY); NOT_FOUND leaves q as it was. Returns (what, iterations)."""
    lo, hi = C[5], C[6]
    n = q.shape[0]
    for i in range(n):
        qp[i] = start[i]
    conv, its = _pose_near(qp, x, zero, pose, m, C, S, Rd, tol, POSE_MAX_ITER, POSE_MAX_STEP, PN)
    if not conv:
        return NOT_FOUND, its
    res, it, slow = _to_optimum(qp, q, x, z, seed, pose, m, C, S, Rd, rv, rn, qn, dq, LU, piv, tmp, xo, tol, max_iter,
                                max_step, damping, clamp, limit_patience, retry_stall)
    if slow:
        return GOT_SLOW, its
    its += it
    if converged(res, tol, q, lo, hi) and largest_move(q, qp) <= max_jump:
        return FOUND, its
    for i in range(n):
        q[i] = qp[i]
    return POSE_ONLY, its


@njit(**JIT)
def _task(q, x, zero, pose, m, C, S, Rd, e, Jt):
    """The task rows alone at q (pose.task_error_and_jacobian): the error e (m,) and its Jacobian
    Jt (m, n) (J_v; for a pose R^T J_w), from the residual's forward pass. Returns |e|."""
    Zx, Rt, Jv = S[1], S[3], S[6]
    n = q.shape[0]
    residual(q, q, x, zero, Rd, pose, m, C, S, e)
    acc = 0.0
    for i in range(m):
        acc += e[i] * e[i]
    for k in range(n):
        for j in range(3):
            Jt[j, k] = Jv[k, j]
            if pose:
                Jt[3 + j, k] = Rt[0, j] * Zx[k, 0] + Rt[1, j] * Zx[k, 1] + Rt[2, j] * Zx[k, 2]
    return math.sqrt(acc)


# Over 60 lines: the pinned-joint Newton loop of pose_near, its state in locals the loop reuses each iteration.
@njit(**JIT)
def _pose_near(q, x, zero, pose, m, C, S, Rd, tol, max_iter, max_step, PN):
    """:func:`mnn_torch.solve.pose.pose_near` for one row, q (n,) the start, in place: damped
    least-squares steps on the task alone, a joint on a limit whose step points out of the range
    losing its column. Returns (converged: |e| <= tol inside the limits, iterations)."""
    lo, hi = C[5], C[6]
    n = q.shape[0]
    e, en, Jt, Jn, A, y, dq, qn, piv = PN
    for i in range(n):
        q[i] = min(max(q[i], lo[i]), hi[i])
    if pose:
        rotation_from_code(x, Rd)
    err = _task(q, x, zero, pose, m, C, S, Rd, e, Jt)
    lam = 1e-3
    its = 0
    active = math.isfinite(err) and err > tol
    for _ in range(max_iter):
        if not active:
            break
        for p in range(2):  # the second pass without the columns pushing out of a limit
            for a in range(m):
                piv[a] = a
                for b in range(m):
                    acc = 0.0
                    for k in range(n):
                        if p == 0 or not ((q[k] <= lo[k] and dq[k] < 0) or (q[k] >= hi[k] and dq[k] > 0)):
                            acc += Jt[a, k] * Jt[b, k]
                    A[a, b] = acc
                A[a, a] += lam * lam
            lu(A, piv, m, m)
            lu_solve(A, piv, e, y, m)
            out = False
            for k in range(n):
                if p == 1 and ((q[k] <= lo[k] and dq[k] < 0) or (q[k] >= hi[k] and dq[k] > 0)):
                    qn[k] = 0.0  # (this column is out: its step is 0)
                    continue
                acc = 0.0
                for a in range(m):
                    acc -= Jt[a, k] * y[a]
                qn[k] = acc if math.isfinite(acc) else 0.0
            if p == 1:
                for k in range(n):
                    dq[k] = qn[k]
                break
            for k in range(n):
                dq[k] = qn[k]
                if (q[k] <= lo[k] and dq[k] < 0) or (q[k] >= hi[k] and dq[k] > 0):
                    out = True
            if not out:
                break
        big = 0.0
        for k in range(n):
            big = max(big, abs(dq[k]))
        scale = min(max_step / max(big, 1e-300), 1.0)
        for k in range(n):
            qn[k] = min(max(q[k] + dq[k] * scale, lo[k]), hi[k])
        errn = _task(qn, x, zero, pose, m, C, S, Rd, en, Jn)
        if math.isfinite(errn) and errn < err:
            for k in range(n):
                q[k] = qn[k]
            for a in range(m):
                e[a] = en[a]
                for k in range(n):
                    Jt[a, k] = Jn[a, k]
            err = errn
            lam = max(lam * 0.1, 1e-6)
        else:
            lam = lam * 10.0
        its += 1
        active = err > tol and lam < 1e3
    return converged(err, tol, q, lo, hi), its


@njit(**JIT)
def _finish(info, its, status, route, steps, restarts, handoff):
    info[I_STATUS], info[I_ROUTE], info[I_STEPS] = status, route, steps
    info[I_ITERATIONS] += its
    info[I_RESTARTS] += restarts
    info[I_HANDOFF] = handoff


@njit(**JIT)
def _answer(base, y, q_from, out, lo, hi, clamp):
    """out = base + y, q_from where that is not finite, clamped into the limits (solve_extended's start)."""
    n = base.shape[0]
    fin = True
    for i in range(n):
        out[i] = base[i] + y[i]
        if not math.isfinite(out[i]):
            fin = False
    for i in range(n):
        v = out[i] if fin else q_from[i]
        out[i] = min(max(v, lo[i]), hi[i]) if clamp else v


@njit(**JIT)
def largest_move(a, b):
    """max_i |a_i - b_i|: the largest joint move between two postures (n,)."""
    d = 0.0
    for i in range(a.shape[0]):
        d = max(d, abs(a[i] - b[i]))
    return d


@njit(**JIT)
def converged(res, tol, q, lo, hi):
    """NewtonResult.converged: residual <= tol with q inside the limits."""
    if not res <= tol:
        return False
    for i in range(q.shape[0]):
        if not (q[i] >= lo[i] and q[i] <= hi[i]):
            return False
    return True


@njit(**JIT)
def residual_at(q, seed, x, z, P, L, F, I, Fout, xout):
    """The extended residual F(q; seed) - (x, z) into Fout (n,) and fk(q) into xout (x_dim,)."""
    n = seed.shape[0]
    m, pose, x_dim = L[H_M], L[H_POSE] != 0, L[H_XDIM]
    C, _ = _chain(P, L, n)
    S, Rd = _views(F, I, n, m, x_dim, L[H_WIDEST])[:2]
    if pose:
        rotation_from_code(x, Rd)
    residual(q, seed, x, z, Rd, pose, m, C, S, Fout)
    reached(q, pose, C, S, True, xout)


@njit(**JIT)
def block_scratch(size, n, m, T):
    """One block's working memory: the stream's float and int scratch (F, I), the route's rows W,
    the pose search's arrays PN and the table keys and order TK."""
    PN = (np.empty(n), np.empty(n), np.empty((m, n)), np.empty((m, n)), np.empty((m, m)), np.empty(n), np.empty(n),
          np.empty(n), np.empty(n, np.int64))
    return np.zeros(size), np.zeros(2 * n, np.int64), np.zeros((14, max(n, 9))), PN, np.empty((2, T), np.int64)


@njit(**JIT)
def proposal_scratch(K, n, x_dim, widest):
    """The learned starts' scratch of :func:`route_row`: prop (K, n), PK (their poses (K, x_dim),
    keys and order (2, K)) and SP (5, widest) the starts network's layers."""
    return np.empty((K, n)), (np.empty((K, x_dim)), np.empty((2, K), np.int64)), np.zeros((5, max(widest, 1)))


@njit(parallel=True, **JIT)
def route_rows(X, Z, SEED, P, L, size, table, codes, opts, iopts, P2, L2, K, Q, INFO, FV, XO):
    """The route of every row of X (B, x_dim), Z (B, r), SEED (B, n) into Q (B, n) and INFO
    (B, INFO_SIZE) int64, with the residual FV (B, n) and fk(q) XO (B, x_dim) at the answer;
    ``size`` the length of one row's float scratch (the stream's :func:`scratch`); (P2, L2) the
    starts network with K heads (K = 0: none)."""
    B, n = SEED.shape
    m = L[H_M]
    nb = (B + BLOCK - 1) // BLOCK
    for blk in prange(nb):
        F, I, W, PN, TK = block_scratch(size, n, m, table.shape[0])
        prop, PK, SP = proposal_scratch(K, n, X.shape[1], L2[H_WIDEST])
        for b in range(blk * BLOCK, min(B, (blk + 1) * BLOCK)):
            route_row(X[b], Z[b], SEED[b], P, L, F, I, table, codes, opts, iopts, Q[b], INFO[b], W, PN, TK, P2, L2, prop,
                      PK, SP)
            if INFO[b, I_HANDOFF] == DONE:
                residual_at(Q[b], SEED[b], X[b], Z[b], P, L, F, I, FV[b], XO[b])


@njit(**JIT)
def route_one(X, Z, SEED, P, L, size, table, codes, opts, iopts, P2, L2, K, Q, INFO, FV, XO):
    """:func:`route_rows` for one row (B = 1), without the parallel region's start-up: the same
    arithmetic, the same answer."""
    n = SEED.shape[1]
    F, I, W, PN, TK = block_scratch(size, n, L[H_M], table.shape[0])
    prop, PK, SP = proposal_scratch(K, n, X.shape[1], L2[H_WIDEST])
    route_row(X[0], Z[0], SEED[0], P, L, F, I, table, codes, opts, iopts, Q[0], INFO[0], W, PN, TK, P2, L2, prop, PK, SP)
    if INFO[0, I_HANDOFF] == DONE:
        residual_at(Q[0], SEED[0], X[0], Z[0], P, L, F, I, FV[0], XO[0])


# ----------------------------------------------------------------- every solution
#: optimum kinds of a solution (pose.optimum_kind's): a minimum of phi along the self-motion
#: manifold, not decided, no minimum (a maximum or a saddle).
MINIMUM, UNDECIDED, NOT_MINIMUM = 1, 0, -1
#: pose.optimum_kind's step along the manifold (rad), its projection tolerance and flatness rule.
KIND_STEP, KIND_TOL = 1e-3, 1e-12


@njit(**JIT)
def _phi(q, seed, a):
    acc = 0.0
    for i in range(q.shape[0]):
        d = q[i] - seed[i]
        acc += a[i] * d * d
    return 0.5 * acc


@njit(**JIT)
def _kind(q, seed, x, zero, pose, m, C, S, Rd, PN, Nt, qs):
    """pose.optimum_kind for one stationary point q of phi(.; seed): along each column of an
    orthonormal basis Nt (n, r) of the null space at q, the points q +- KIND_STEP t projected back
    onto the pose (:func:`_pose_near` to KIND_TOL) and the second difference of phi."""
    a = C[4]
    n, r = q.shape[0], q.shape[0] - m
    if pose:
        rotation_from_code(x, Rd)
    residual(q, q, x, zero, Rd, pose, m, C, S, PN[5])
    N = S[10]
    for c in range(r):  # Gram-Schmidt of N's columns (QR's Q up to signs)
        for i in range(n):
            Nt[i, c] = N[i, c]
        for b in range(c):
            d = 0.0
            for i in range(n):
                d += Nt[i, b] * Nt[i, c]
            for i in range(n):
                Nt[i, c] -= d * Nt[i, b]
        nrm = 0.0
        for i in range(n):
            nrm += Nt[i, c] * Nt[i, c]
        nrm = math.sqrt(nrm)
        for i in range(n):
            Nt[i, c] /= nrm
    phi0 = _phi(q, seed, a)
    kind = MINIMUM
    for c in range(r):
        ok = True
        d2 = -2.0 * phi0
        for sgn in (1.0, -1.0):
            for i in range(n):
                qs[i] = q[i] + sgn * KIND_STEP * Nt[i, c]
            conv, _ = _pose_near(qs, x, zero, pose, m, C, S, Rd, KIND_TOL, POSE_MAX_ITER, POSE_MAX_STEP, PN)
            ok = ok and conv
            d2 += _phi(qs, seed, a)
        if not ok or abs(d2) <= max(1e-9 * abs(phi0), 1e-12) or not math.isfinite(d2):
            kind = UNDECIDED
        elif d2 < 0:
            kind = NOT_MINIMUM
            break
    return kind


# Over 60 lines: the parallel loop over targets with its per-thread scratch; a helper would take every array as an argument.
@njit(parallel=True, **JIT)
def solution_rows(X, Z, SEED, P, L, size, table, codes, opts, iopts, P2, L2, KP, starts, Q, INFO, FV, XO, QS, PHI, KIND,
                  COUNT):
    """The route of every row (as :func:`route_rows`) and then its distinct solutions: the route's
    answer where reachable, Newton from every learned start and from the ``starts`` table
    postures nearest the target (the pose,
    phi measured from the start, then F(q; seed) = (x, z)), those that converge inside the limits
    and lie more than 1e-6 (max-abs) from every one found before; with z = 0 each is classified
    (:func:`_kind`) and those shown to be no minimum are dropped; the rest in order of phi
    (integer keys rint(phi 1e12), then the order found) into QS (B, K, n), PHI (B, K), KIND (B, K),
    COUNT (B,) (the rows past COUNT are NaN)."""
    B, n = SEED.shape
    m = L[H_M]
    K = QS.shape[1]
    nb = (B + BLOCK - 1) // BLOCK
    C0, _ = _chain(P, L, n)
    for blk in prange(nb):
        F, I, W, PN, TK = block_scratch(size, n, m, table.shape[0])
        prop, PK, SP = proposal_scratch(KP, n, X.shape[1], L2[H_WIDEST])
        cand = np.empty((starts + 2 * KP + 1, n))
        keys = np.empty(starts + 2 * KP + 1, np.int64)
        kinds = np.empty(starts + 2 * KP + 1, np.int64)
        Nt = np.empty((n, n - m))
        qs = np.empty(n)
        S = _views(F, I, n, m, L[H_XDIM], L[H_WIDEST])[0]
        for b in range(blk * BLOCK, min(B, (blk + 1) * BLOCK)):
            route_row(X[b], Z[b], SEED[b], P, L, F, I, table, codes, opts, iopts, Q[b], INFO[b], W, PN, TK, P2, L2, prop,
                      PK, SP)
            if INFO[b, I_HANDOFF] != DONE:
                COUNT[b] = -1  # (the torch route's row: its solutions too)
                continue
            residual_at(Q[b], SEED[b], X[b], Z[b], P, L, F, I, FV[b], XO[b])
            if KP > 0:
                propose_row(X[b], P2, L2, C0[5], C0[6], SP, prop)
            count = _collect(X[b], Z[b], SEED[b], Q[b], INFO[b, I_STATUS] == REACHABLE, P, L, F, I, table, codes, opts,
                             iopts, starts, W, PN, TK, cand, kinds, prop)
            if count < 0:
                COUNT[b] = -1
                continue
            zero_z = True
            for j in range(Z.shape[1]):
                if Z[b, j] != 0.0:
                    zero_z = False
            kept = 0
            a = C0[4]
            for c in range(count):
                if zero_z:
                    kinds[c] = _kind(cand[c], SEED[b], X[b], W[11, :n - m], L[H_POSE] != 0, m, C0, S,
                                     W[6, :9].reshape((3, 3)), PN, Nt, qs)
                else:
                    kinds[c] = UNDECIDED
                if kinds[c] == NOT_MINIMUM:
                    continue
                for i in range(n):
                    cand[kept, i] = cand[c, i]
                kinds[kept] = kinds[c]
                keys[kept] = np.int64(np.rint(min(_phi(cand[kept], SEED[b], a), 1e6) * 1e12))
                kept += 1
            order = np.argsort(keys[:kept], kind="mergesort")  # (stable: equal keys keep the order found)
            COUNT[b] = min(kept, K)
            for k in range(K):
                for i in range(n):
                    QS[b, k, i] = np.nan
                PHI[b, k] = np.nan
                KIND[b, k] = UNDECIDED
            for k in range(min(kept, K)):
                c = order[k]
                for i in range(n):
                    QS[b, k, i] = cand[c, i]
                PHI[b, k] = _phi(cand[c], SEED[b], a)
                KIND[b, k] = kinds[c]


@njit(**JIT)
def _collect(x, z, seed, q, reachable, P, L, F, I, table, codes, opts, iopts, starts, W, PN, TK, cand, kinds, prop):
    """The distinct solutions of one target into cand (count, n): q where ``reachable``, then from
    every finite learned start prop (K, n) in its order Newton on F(q; seed) = (x, z), then the
    pose first and F from it, then the latter from the ``starts`` table postures nearest the
    target. Returns the count (-1: a J_F that needs the torch path's exact formula)."""
    n = seed.shape[0]
    m, pose, x_dim = L[H_M], L[H_POSE] != 0, L[H_XDIM]
    C, _ = _chain(P, L, n)
    S, Rd, rv, rn, qn, dq, LU, tmp, xo, piv = _views(F, I, n, m, x_dim, L[H_WIDEST])[:10]
    tol, max_step, damping, reach_m, reach_rad = opts[0], opts[2], opts[3], opts[5], opts[6]
    max_iter, limit_patience, clamp, retry_stall = iopts[0], iopts[1], iopts[2] != 0, iopts[4]
    qp, qc, zero = W[0, :n], W[1, :n], W[11, :n - m]
    count = 0
    if reachable:
        for i in range(n):
            cand[0, i] = q[i]
        count = 1
    T = table.shape[0]
    keys, order = TK[0, :T], TK[1, :T]
    _table_keys(x, codes, reach_m, reach_rad, keys)
    K = prop.shape[0]
    lo, hi = C[5], C[6]
    for b in range(2 * K + min(starts, T)):
        if b < 2 * K:
            j = b % K
            fin = True
            for i in range(n):
                fin = fin and math.isfinite(prop[j, i])
            if not fin:
                continue
        if b < K:
            for i in range(n):
                qp[i] = min(max(prop[j, i], lo[i]), hi[i]) if clamp else prop[j, i]
            res, _, slow = solve_row(qp, seed, x, z, pose, m, C, S, Rd, rv, rn, qn, dq, LU, piv, tmp, xo, tol, max_iter,
                                      max_step, damping, clamp, limit_patience, False, retry_stall)
            got = GOT_SLOW if slow else (FOUND if converged(res, tol, qp, lo, hi) else NOT_FOUND)
        elif b < 2 * K:
            got, _ = _table_start(j, x, z, seed, prop, zero, pose, m, C, S, Rd, rv, rn, qn, dq, LU, piv, tmp, xo, tol,
                                  max_iter, max_step, damping, clamp, limit_patience, retry_stall, qc, W[2, :n], qp)
        else:
            got, _ = _table_start(_start(keys, order, b - 2 * K), x, z, seed, table, zero, pose, m, C, S, Rd, rv, rn, qn, dq,
                                  LU, piv, tmp, xo, tol, max_iter, max_step, damping, clamp, limit_patience, retry_stall, qc,
                                  W[2, :n], qp)
        if got == GOT_SLOW:
            return -1
        if got != FOUND:
            continue
        new = True
        for c in range(count):
            if largest_move(cand[c], qp) <= 1e-6:
                new = False
                break
        if new:
            for i in range(n):
                cand[count, i] = qp[i]
            count += 1
    return count
