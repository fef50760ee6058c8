"""Signed distances between an arm's collision bodies and a scene's obstacles, compiled
with numba (imported only by :mod:`mnn_torch.collision.model`).

A link body is a sphere or a capsule: the set of points within ``radius`` of a segment
(a sphere's segment is one point), so every pair distance is a segment-to-segment or a
segment-to-box distance less the radii. Both are exact: the segment pair by the clamped
closed form of the two nearest parameters, the box by the box's signed distance
function minimised along the segment. That function is convex; on the pieces between
the parameters where the segment crosses a face plane, a mid plane or a plane where two
of the inside margins are equal it is the square root of a quadratic (outside) or
linear (inside), so its minimum is at one of a finite list of candidate parameters,
each evaluated (no iteration, no tolerance). Where a capsule reaches into a box the
value is the depth of its deepest point (the box's signed distance there, less the
radius), not the translation that separates them.

Body frames come from the chain's axis-aligned constants, with the arithmetic of the
solver's forward pass (:mod:`mnn_torch.solve._kernel`), one row at a time.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

# error_model="numpy": a NaN posture gives NaN distances, never an exception.
_JIT = dict(cache=True, error_model="numpy", nogil=True)

#: obstacle kinds (the bodies' are SPHERE and CAPSULE only)
SPHERE, CAPSULE, BOX = 0, 1, 2
#: the most candidate parameters of one segment-box distance (2 ends, 9 plane crossings,
#: 12 equal-margin crossings, then one minimiser per piece between them)
_CANDIDATES = 48
#: a bounding-sphere gap must clear the best distance by this much (m) to skip its pair,
#: so that rounding in the bound never hides the pair attaining the minimum
_SLACK = 1e-9
#: postures per block of parallel work (one scratch allocation per block)
BLOCK = 256


@njit(**_JIT)
def _frames(q, A, t, R, p):
    """The moving frame of every joint, R (n, 3, 3) and origin p (n, 3), in the chain's
    axis-aligned constants (each frame turned by its U_i; the bodies' local transforms
    carry U_i^T)."""
    n = q.shape[0]
    p0, p1, p2 = t[0, 0], t[0, 1], t[0, 2]
    for a in range(3):
        for b in range(3):
            R[0, a, b] = A[0, a, b]
    for i in range(n):
        if i > 0:
            t0, t1, t2 = t[i, 0], t[i, 1], t[i, 2]
            p0 += R[i - 1, 0, 0] * t0 + R[i - 1, 0, 1] * t1 + R[i - 1, 0, 2] * t2
            p1 += R[i - 1, 1, 0] * t0 + R[i - 1, 1, 1] * t1 + R[i - 1, 1, 2] * t2
            p2 += R[i - 1, 2, 0] * t0 + R[i - 1, 2, 1] * t1 + R[i - 1, 2, 2] * t2
            for a in range(3):
                for b in range(3):
                    R[i, a, b] = R[i - 1, a, 0] * A[i, 0, b] + R[i - 1, a, 1] * A[i, 1, b] + R[i - 1, a, 2] * A[i, 2, b]
        p[i, 0], p[i, 1], p[i, 2] = p0, p1, p2
        si, ci = math.sin(q[i]), math.cos(q[i])
        for a in range(3):
            xa, ya = R[i, a, 0], R[i, a, 1]
            R[i, a, 0] = ci * xa + si * ya  # R Rz(q_i)
            R[i, a, 1] = ci * ya - si * xa


@njit(**_JIT)
def _segments(q, A, t, frame, local, seg, R, p):
    """The bodies' segments in the base frame, seg (K, 2, 3) = both ends, from the local
    ends ``local`` (K, 2, 3) in each body's frame (-1: the base)."""
    _frames(q, A, t, R, p)
    for k in range(frame.shape[0]):
        f = frame[k]
        for e in range(2):
            for a in range(3):
                if f < 0:
                    seg[k, e, a] = local[k, e, a]
                else:
                    seg[k, e, a] = (p[f, a] + R[f, a, 0] * local[k, e, 0] + R[f, a, 1] * local[k, e, 1]
                                    + R[f, a, 2] * local[k, e, 2])


@njit(**_JIT)
def _clamp01(v):
    return 0.0 if v < 0.0 else (1.0 if v > 1.0 else v)


@njit(**_JIT)
def segment_distance(a0, a1, a2, d0, d1, d2, b0, b1, b2, e0, e1, e2):
    """The least distance between the segments a + s d and b + t e, s, t in [0, 1]
    (the nearest parameters in closed form, each clamped and the other re-solved)."""
    r0, r1, r2 = a0 - b0, a1 - b1, a2 - b2
    dd = d0 * d0 + d1 * d1 + d2 * d2
    ee = e0 * e0 + e1 * e1 + e2 * e2
    f = e0 * r0 + e1 * r1 + e2 * r2
    s = 0.0
    u = 0.0
    if dd == 0.0 and ee == 0.0:
        pass
    elif dd == 0.0:
        u = _clamp01(f / ee)
    else:
        c = d0 * r0 + d1 * r1 + d2 * r2
        if ee == 0.0:
            s = _clamp01(-c / dd)
        else:
            b = d0 * e0 + d1 * e1 + d2 * e2
            den = dd * ee - b * b
            s = _clamp01((b * f - c * ee) / den) if den > 1e-14 * dd * ee else 0.0
            u = (b * s + f) / ee
            if u < 0.0:
                u = 0.0
                s = _clamp01(-c / dd)
            elif u > 1.0:
                u = 1.0
                s = _clamp01((b - c) / dd)
    w0 = r0 + s * d0 - u * e0
    w1 = r1 + s * d1 - u * e1
    w2 = r2 + s * d2 - u * e2
    return math.sqrt(w0 * w0 + w1 * w1 + w2 * w2)


@njit(**_JIT)
def _box_sdf(p0, p1, p2, h0, h1, h2):
    """The signed distance of a point to the box |x_i| <= h_i."""
    q0, q1, q2 = abs(p0) - h0, abs(p1) - h1, abs(p2) - h2
    o0, o1, o2 = max(q0, 0.0), max(q1, 0.0), max(q2, 0.0)
    return math.sqrt(o0 * o0 + o1 * o1 + o2 * o2) + min(max(q0, max(q1, q2)), 0.0)


@njit(**_JIT)
def _sort(ts, k):
    for i in range(1, k):
        v = ts[i]
        j = i - 1
        while j >= 0 and ts[j] > v:
            ts[j + 1] = ts[j]
            j -= 1
        ts[j + 1] = v


@njit(**_JIT)
def box_distance(a, d, h, ts):
    """min over s in [0, 1] of the box's signed distance at a + s d (box frame; h the half
    sides; ts a scratch of _CANDIDATES)."""
    ts[0], ts[1] = 0.0, 1.0
    k = 2
    for i in range(3):
        if d[i] != 0.0:
            for c in (-h[i], 0.0, h[i]):
                s = (c - a[i]) / d[i]
                if 0.0 < s < 1.0:
                    ts[k] = s
                    k += 1
    for i in range(3):
        for j in range(i + 1, 3):
            for si in (-1.0, 1.0):
                for sj in (-1.0, 1.0):
                    den = si * d[i] - sj * d[j]
                    if den != 0.0:
                        s = (h[i] - h[j] - si * a[i] + sj * a[j]) / den
                        if 0.0 < s < 1.0:
                            ts[k] = s
                            k += 1
    _sort(ts, k)
    best = math.inf
    for c in range(k):
        s = ts[c]
        best = min(best, _box_sdf(a[0] + s * d[0], a[1] + s * d[1], a[2] + s * d[2], h[0], h[1], h[2]))
    for c in range(k - 1):
        lo, hi = ts[c], ts[c + 1]
        if not hi > lo:
            continue
        mid = 0.5 * (lo + hi)
        qa, qb = 0.0, 0.0
        for i in range(3):
            x = a[i] + mid * d[i]
            if x > h[i] or x < -h[i]:
                off = a[i] - (h[i] if x > h[i] else -h[i])
                qa += d[i] * d[i]
                qb += off * d[i]
        if qa > 0.0:
            s = min(max(-qb / qa, lo), hi)
            best = min(best, _box_sdf(a[0] + s * d[0], a[1] + s * d[1], a[2] + s * d[2], h[0], h[1], h[2]))
    return best


@njit(**_JIT)
def _pair(seg, rad, pa, pb, world, okind, oR, ot, odim, oseg, a, d, ts):
    """The signed distance of one pair: body pa against body pb, or against obstacle pb."""
    s0, s1 = seg[pa, 0], seg[pa, 1]
    if not world:
        t0, t1 = seg[pb, 0], seg[pb, 1]
        return segment_distance(s0[0], s0[1], s0[2], s1[0] - s0[0], s1[1] - s0[1], s1[2] - s0[2],
                                t0[0], t0[1], t0[2], t1[0] - t0[0], t1[1] - t0[1], t1[2] - t0[2]) - rad[pa] - rad[pb]
    if okind[pb] != BOX:
        t0, t1 = oseg[pb, 0], oseg[pb, 1]
        return segment_distance(s0[0], s0[1], s0[2], s1[0] - s0[0], s1[1] - s0[1], s1[2] - s0[2],
                                t0[0], t0[1], t0[2], t1[0] - t0[0], t1[1] - t0[1], t1[2] - t0[2]) - rad[pa] - odim[pb, 0]
    for i in range(3):  # the segment in the box's frame: R^T (x - c)
        a[i] = (oR[pb, 0, i] * (s0[0] - ot[pb, 0]) + oR[pb, 1, i] * (s0[1] - ot[pb, 1])
                + oR[pb, 2, i] * (s0[2] - ot[pb, 2]))
        d[i] = oR[pb, 0, i] * (s1[0] - s0[0]) + oR[pb, 1, i] * (s1[1] - s0[1]) + oR[pb, 2, i] * (s1[2] - s0[2])
    return box_distance(a, d, odim[pb], ts) - rad[pa]


@njit(**_JIT)
def _scratch(n, K):
    return (np.empty((n, 3, 3)), np.empty((n, 3)), np.empty((K, 2, 3)), np.empty(3), np.empty(3), np.empty(_CANDIDATES))


@njit(parallel=True, **_JIT)
def pair_distances(Q, A, t, frame, local, rad, pa, pb, world, okind, oR, ot, odim, oseg, out):
    """Every pair's signed distance for each posture: out (B, P)."""
    B, n = Q.shape
    for blk in prange((B + BLOCK - 1) // BLOCK):
        R, p, seg, a, d, ts = _scratch(n, frame.shape[0])
        for r in range(blk * BLOCK, min(B, (blk + 1) * BLOCK)):
            _segments(Q[r], A, t, frame, local, seg, R, p)
            for k in range(pa.shape[0]):
                out[r, k] = _pair(seg, rad, pa[k], pb[k], world[k], okind, oR, ot, odim, oseg, a, d, ts)


@njit(**_JIT)
def clearance_row(q, A, t, frame, local, rad, pa, pb, world, okind, oR, ot, odim, oseg, bound, R, p, seg, a, d, ts):
    """(the least signed distance over the pairs, its pair) for one posture; NaN and -1 where
    a distance is NaN. ``bound`` (P,): a pair's distance is at least its bodies' bounding-sphere
    distance, so a pair whose bound is not below the best so far is skipped (the minimum and
    the first pair attaining it are unchanged). The bound: the distance of the two midpoints less
    both reaches (half length + radius: a sphere about each body), and for a box the box's signed
    distance at the body's midpoint less the body's reach (the signed distance is 1-Lipschitz)."""
    _segments(q, A, t, frame, local, seg, R, p)
    best, arg = math.inf, -1
    for k in range(pa.shape[0]):
        i, j = pa[k], pb[k]
        ci0 = 0.5 * (seg[i, 0, 0] + seg[i, 1, 0])
        ci1 = 0.5 * (seg[i, 0, 1] + seg[i, 1, 1])
        ci2 = 0.5 * (seg[i, 0, 2] + seg[i, 1, 2])
        if world[k] and okind[j] == BOX:  # the box's signed distance at the midpoint, less the body's reach
            v0, v1, v2 = ci0 - ot[j, 0], ci1 - ot[j, 1], ci2 - ot[j, 2]
            gap = _box_sdf(oR[j, 0, 0] * v0 + oR[j, 1, 0] * v1 + oR[j, 2, 0] * v2,
                           oR[j, 0, 1] * v0 + oR[j, 1, 1] * v1 + oR[j, 2, 1] * v2,
                           oR[j, 0, 2] * v0 + oR[j, 1, 2] * v1 + oR[j, 2, 2] * v2, odim[j, 0], odim[j, 1], odim[j, 2]) - bound[k]
        else:
            if world[k]:
                cj0, cj1, cj2 = ot[j, 0], ot[j, 1], ot[j, 2]
            else:
                cj0 = 0.5 * (seg[j, 0, 0] + seg[j, 1, 0])
                cj1 = 0.5 * (seg[j, 0, 1] + seg[j, 1, 1])
                cj2 = 0.5 * (seg[j, 0, 2] + seg[j, 1, 2])
            gap = math.sqrt((ci0 - cj0) ** 2 + (ci1 - cj1) ** 2 + (ci2 - cj2) ** 2) - bound[k]
        if gap - _SLACK >= best:
            continue
        v = _pair(seg, rad, i, j, world[k], okind, oR, ot, odim, oseg, a, d, ts)
        if v != v or gap != gap:
            return math.nan, -1
        if v < best:
            best, arg = v, k
    return best, arg


@njit(parallel=True, **_JIT)
def clearances(Q, A, t, frame, local, rad, pa, pb, world, okind, oR, ot, odim, oseg, bound, out, arg):
    """:func:`clearance_row` for each posture: out (B,), arg (B,)."""
    B, n = Q.shape
    for blk in prange((B + BLOCK - 1) // BLOCK):
        R, p, seg, a, d, ts = _scratch(n, frame.shape[0])
        for r in range(blk * BLOCK, min(B, (blk + 1) * BLOCK)):
            out[r], arg[r] = clearance_row(Q[r], A, t, frame, local, rad, pa, pb, world, okind, oR, ot, odim, oseg,
                                           bound, R, p, seg, a, d, ts)
