"""A path of targets walked point by point in compiled code (imported only by
:mod:`mnn_torch.solve.route`; :mod:`mnn_torch.runtime.path` is what a user calls).

Each point is the seeded route of :mod:`~mnn_torch.solve._route_kernel` from the answer at
the point before (phi measured from it; that seed moved toward the middle of the joint ranges
by the fraction ``centre[t]``), with two changes that keep the walk on its branch:
no restarts from the table, and a direct answer that moves a joint more than the path's
bound is not taken (the steps along the short segment are tried instead, each within the
bound). Where the route finds nothing within the bound, the pose alone from the posture
before (joints a limit stops pinned), then F from it: continuity comes before phi's optimum
(such a point is ``z_not_attained`` where F does not converge). Where that fails too, the
points before it are walked again with the joints near a limit at the break centred more
strongly (``back``: how many points, the other joints' factor, the near joints' factor), the
self-motion moved away from the limit that ended the walk. A point whose
answer still moves a joint more than the bound, or that no route reaches, is a break. A walk that ``resume``\\ s solves a break's point by the whole route
(restarts included) and goes on from there; an unreachable point keeps the posture before
it. Otherwise the walk stops at its first break.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from ._kernel import JIT
from ._route_kernel import (DONE, FOUND, I_HANDOFF, I_ITERATIONS, I_ROUTE, I_STATUS, INFO_SIZE, NOT_CONVERGED, POSE_ONLY,
                            REACHABLE, STEPS, Z_NOT_ATTAINED, block_scratch, largest_move, pose_from, proposal_scratch,
                            route_row)
from ._stream_kernel import H_M
from ._stream_kernel import chain_views

#: A joint closer to a limit than this share of its range is near it (the backtracking's own pull).
NEAR_LIMIT = 0.1


@njit(**JIT)
def _point(X, Z, t, d, gain, bound, centre, P, L, F, I, W, PN, TK, table, codes, fpath, ipath, Q, INFO, CU, seed, qtry):
    """Point t from the posture Q[t - d] within the bound: the route without restarts from the
    seed (Q[t - d] moved toward the middle of the ranges, joint i by min(gain[i] x centre[t], 0.5)),
    else the pose alone from Q[t - d], then F from it; CU[t] (n,) the fractions taken. Returns
    whether it holds."""
    n = Q.shape[1]
    lo, hi = chain_views(P, L, n)[0][5:7]
    for i in range(n):
        c = min(gain[i] * centre[t], 0.5)
        CU[t, i] = c
        seed[i] = Q[t - d, i] + c * (0.5 * (lo[i] + hi[i]) - Q[t - d, i])
    prop, PK, SP = proposal_scratch(0, n, X.shape[1], 1)
    route_row(X[t], Z[t], seed, P, L, F, I, table, codes, fpath, ipath, Q[t], INFO[t], W, PN, TK, P, L, prop, PK, SP)
    if INFO[t, I_HANDOFF] == DONE and INFO[t, I_STATUS] != NOT_CONVERGED and largest_move(Q[t], Q[t - d]) <= bound:
        return True
    got, its = pose_from(Q[t - d], X[t], Z[t], seed, P, L, F, I, fpath, ipath, W, PN, qtry)
    INFO[t, I_ITERATIONS] += its
    if (got == FOUND or got == POSE_ONLY) and largest_move(qtry, Q[t - d]) <= bound:
        for i in range(n):
            Q[t, i] = qtry[i]
        INFO[t, I_STATUS] = REACHABLE if got == FOUND else Z_NOT_ATTAINED
        INFO[t, I_ROUTE] = STEPS
        INFO[t, I_HANDOFF] = DONE
        return True
    return False


@njit(**JIT)
def _backtrack(X, Z, t0, t, d, back, bound, centre, P, L, F, I, W, PN, TK, table, codes, fpath, ipath, Q, INFO, CU, seed,
               qtry, QB, IB, CB):
    """Point t broke: the last ``back[j, 0]`` points before it walked again with the centring of
    the joints within NEAR_LIMIT of a limit at Q[t - d] ``back[j, 2]`` times as strong, the
    others' ``back[j, 1]`` times; the first j that reaches t without a break kept, the points
    restored where none does. Returns whether one did."""
    n = Q.shape[1]
    lo, hi = chain_views(P, L, n)[0][5:7]
    g = np.empty(n)
    for j in range(back.shape[0]):
        for i in range(n):
            near = min(Q[t - d, i] - lo[i], hi[i] - Q[t - d, i]) < NEAR_LIMIT * (hi[i] - lo[i])
            g[i] = back[j, 2] if near else back[j, 1]
        s = t - d * int(back[j, 0])
        if (s - t0) * d < 0:
            s = t0
        a, b = min(s, t), max(s, t) + 1
        QB[a:b], IB[a:b], CB[a:b] = Q[a:b], INFO[a:b], CU[a:b]
        ok = True
        u = s + d
        while ok and (t - u) * d >= 0:
            ok = _point(X, Z, u, d, g, bound, centre, P, L, F, I, W, PN, TK, table, codes, fpath, ipath, Q, INFO,
                        CU, seed, qtry)
            u += d
        if ok:
            return True
        Q[a:b], INFO[a:b], CU[a:b] = QB[a:b], IB[a:b], CB[a:b]
        if s == t0:
            break
    return False


@njit(**JIT)
def _walk(X, Z, t0, t1, resume, bound, centre, back, P, L, F, I, W, PN, TK, table, codes, fpath, ipath, ffull, ifull, Q,
          INFO, BREAK, CU, seed, qtry, QB, IB, CB):
    """Points t0 +- 1 .. t1 (toward t1) from the posture Q[t0]; into Q, INFO (T, INFO_SIZE) and
    BREAK (1 at a break) and CU (T,) each point's centring fraction; ``seed``, ``qtry`` (n,), QB,
    IB, CB (T, ...) scratch. Returns the first break (-1: none)."""
    d = 1 if t1 >= t0 else -1
    first = -1
    t = t0 + d
    lo, hi = chain_views(P, L, Q.shape[1])[0][5:7]
    ones = np.ones(Q.shape[1])
    while (t1 - t) * d >= 0:
        ok = _point(X, Z, t, d, ones, bound, centre, P, L, F, I, W, PN, TK, table, codes, fpath, ipath, Q, INFO, CU, seed,
                    qtry)
        if not ok:
            ok = _backtrack(X, Z, t0, t, d, back, bound, centre, P, L, F, I, W, PN, TK, table, codes, fpath, ipath, Q, INFO,
                            CU, seed, qtry, QB, IB, CB)
        BREAK[t] = 0 if ok else 1
        if not ok:
            if not resume:
                return t
            its = INFO[t, I_ITERATIONS]
            for i in range(Q.shape[1]):
                CU[t, i] = min(centre[t], 0.5)
                seed[i] = Q[t - d, i] + CU[t, i] * (0.5 * (lo[i] + hi[i]) - Q[t - d, i])
            prop, PK, SP = proposal_scratch(0, Q.shape[1], X.shape[1], 1)
            route_row(X[t], Z[t], seed, P, L, F, I, table, codes, ffull, ifull, Q[t], INFO[t], W, PN, TK, P, L, prop, PK,
                      SP)
            INFO[t, I_ITERATIONS] += its
            if INFO[t, I_HANDOFF] != DONE or INFO[t, I_STATUS] == NOT_CONVERGED:
                for i in range(Q.shape[1]):  # no pose: the walk holds the posture before
                    Q[t, i] = Q[t - d, i]
                INFO[t, I_STATUS] = NOT_CONVERGED
                INFO[t, I_HANDOFF] = DONE
            elif largest_move(Q[t], Q[t - d]) <= bound:
                BREAK[t] = 0  # (a restart found a pose within the bound after all)
        if BREAK[t] != 0 and first < 0:
            first = t
        t += d
    return first


@njit(**JIT)
def path_walk(X, Z, start, t0, t1, resume, bound, centre, back, P, L, size, table, codes, fpath, ipath, ffull, ifull, Q, INFO,
              BREAK, CU):
    """One walk from ``start`` at point t0 to t1 (:func:`_walk`)."""
    n = start.shape[0]
    F, I, W, PN, TK = block_scratch(size, n, L[H_M], table.shape[0])
    for i in range(n):
        Q[t0, i] = start[i]
    return _walk(X, Z, t0, t1, resume, bound, centre, back, P, L, F, I, W, PN, TK, table, codes, fpath, ipath, ffull, ifull,
                 Q, INFO, BREAK, CU, np.empty(n), np.empty(n), np.empty_like(Q), np.empty_like(INFO), np.empty_like(CU))


@njit(parallel=True, **JIT)
def path_walks(X, Z, STARTS, T0, bound, centre, back, P, L, size, table, codes, fpath, ipath, ffull, ifull, Q, INFO, BREAK, CU, FIRST):
    """Walks from STARTS (A, n) at points T0 (A,), parallel over the starts, each backward to point 0
    and then (where that had no break) forward to the last point, stopping at the first break, into
    Q (A, T, n), INFO (A, T, INFO_SIZE), BREAK, CU (A, T); FIRST (A,) the first break (-1: none)."""
    A, n = STARTS.shape
    T = X.shape[0]
    m = L[H_M]
    for a in prange(A):
        F, I, W, PN, TK = block_scratch(size, n, m, table.shape[0])
        for i in range(n):
            Q[a, T0[a], i] = STARTS[a, i]
        for i in range(INFO_SIZE):
            INFO[a, T0[a], i] = 0
        BREAK[a, T0[a]] = 0
        seed, qtry, QB, IB, CB = np.empty(n), np.empty(n), np.empty((T, n)), np.empty((T, INFO_SIZE), np.int64), np.empty((T, n))
        CU[a, T0[a]] = 0.0
        first = _walk(X, Z, T0[a], 0, False, bound, centre, back, P, L, F, I, W, PN, TK, table, codes, fpath, ipath, ffull,
                      ifull, Q[a], INFO[a], BREAK[a], CU[a], seed, qtry, QB, IB, CB)
        if first < 0:
            first = _walk(X, Z, T0[a], T - 1, False, bound, centre, back, P, L, F, I, W, PN, TK, table, codes, fpath, ipath,
                          ffull, ifull, Q[a], INFO[a], BREAK[a], CU[a], seed, qtry, QB, IB, CB)
        FIRST[a] = first

