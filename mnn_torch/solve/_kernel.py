"""The per-row Newton loop of :func:`mnn_torch.solve.newton.solve_extended` for a
URDF chain, compiled with numba (imported by :mod:`mnn_torch.solve.fast`; the stream, route
and path kernels of this package compose its functions into their calls).

Every function here works on one target at a time, on arrays of a few
numbers (a 7 x 7 J_F, a 7 x 6 factor), so its intermediates stay in registers
and the L1 cache; :func:`solve_rows` runs the rows in parallel blocks. The
arithmetic is that of the torch reference path (``SerialChain._forward``,
``kinematics.staged``'s ``_stage`` and ``_jacobian_stage``, ``so3_log``, ``rotation_from_code`` and the
loop of ``solve_extended``), step by step, so the two agree to rounding; the
tests hold them to each other.

Conventions: column i of J is joint i; for n - m = 1 the null space is the
cofactor vector N_i = (-1)^i det(J without column i), from one partially
pivoted LU of J^T; for n - m > 1 Baillieul's basis N = [-J_a^-1 J_b; I] over
the primary joints ``prim`` (paper.md section 5).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

# error_model="numpy": a division by zero gives inf/nan (as torch does), never an exception.
JIT = dict(cache=True, error_model="numpy", nogil=True)

#: rows per block of parallel work: enough blocks for the threads to balance
#: rows that iterate longer than others, few enough that the per-block
#: scratch allocations cost nothing.
BLOCK = 256


@njit(**JIT)
def _fk(q, A, t, Rtip, ttip, P, Zx, ptip, Rt, R, Rn):
    """Joint origins P (n, 3), axes Zx (n, 3), tip position ptip (3,) and rotation Rt (3, 3)
    (SerialChain._forward: axis-aligned joint frames, one constant product per joint)."""
    n = q.shape[0]
    p0, p1, p2 = t[0, 0], t[0, 1], t[0, 2]
    for a in range(3):
        for b in range(3):
            R[a, b] = A[0, a, b]
    for i in range(n):
        if i > 0:
            t0, t1, t2 = t[i, 0], t[i, 1], t[i, 2]
            p0 += R[0, 0] * t0 + R[0, 1] * t1 + R[0, 2] * t2
            p1 += R[1, 0] * t0 + R[1, 1] * t1 + R[1, 2] * t2
            p2 += R[2, 0] * t0 + R[2, 1] * t1 + R[2, 2] * t2
            for a in range(3):
                for b in range(3):
                    Rn[a, b] = R[a, 0] * A[i, 0, b] + R[a, 1] * A[i, 1, b] + R[a, 2] * A[i, 2, b]
            for a in range(3):
                for b in range(3):
                    R[a, b] = Rn[a, b]
        P[i, 0], P[i, 1], P[i, 2] = p0, p1, p2
        si, ci = math.sin(q[i]), math.cos(q[i])
        for a in range(3):
            Zx[i, a] = R[a, 2]
            xa, ya = R[a, 0], R[a, 1]
            R[a, 0] = ci * xa + si * ya  # R Rz(q_i)
            R[a, 1] = ci * ya - si * xa
    ptip[0] = p0 + R[0, 0] * ttip[0] + R[0, 1] * ttip[1] + R[0, 2] * ttip[2]
    ptip[1] = p1 + R[1, 0] * ttip[0] + R[1, 1] * ttip[1] + R[1, 2] * ttip[2]
    ptip[2] = p2 + R[2, 0] * ttip[0] + R[2, 1] * ttip[1] + R[2, 2] * ttip[2]
    for a in range(3):
        for b in range(3):
            Rt[a, b] = R[a, 0] * Rtip[0, b] + R[a, 1] * Rtip[1, b] + R[a, 2] * Rtip[2, b]


@njit(**JIT)
def so3_log(E, w):
    """Rotation vector of E (robot.so3_log's three regimes) into w (3,)."""
    v0 = 0.5 * (E[2, 1] - E[1, 2])
    v1 = 0.5 * (E[0, 2] - E[2, 0])
    v2 = 0.5 * (E[1, 0] - E[0, 1])
    c = 0.5 * (E[0, 0] + E[1, 1] + E[2, 2] - 1.0)
    s2 = v0 * v0 + v1 * v1 + v2 * v2
    if s2 < 1e-6 and c > 0:
        f = 1.0 + s2 / 6.0 + 3.0 * s2 * s2 / 40.0
        w[0], w[1], w[2] = f * v0, f * v1, f * v2
    elif c < -0.5:
        k = 0
        best = E[0, 0] - c
        for j in range(1, 3):
            if E[j, j] - c > best:
                best = E[j, j] - c
                k = j
        c0 = 0.5 * (E[0, k] + E[k, 0]) - (c if k == 0 else 0.0)
        c1 = 0.5 * (E[1, k] + E[k, 1]) - (c if k == 1 else 0.0)
        c2 = 0.5 * (E[2, k] + E[k, 2]) - (c if k == 2 else 0.0)
        nrm = math.sqrt(c0 * c0 + c1 * c1 + c2 * c2)
        u0, u1, u2 = c0 / nrm, c1 / nrm, c2 / nrm
        sign = -1.0 if u0 * v0 + u1 * v1 + u2 * v2 < 0 else 1.0
        theta = math.atan2(math.sqrt(s2), c)
        w[0], w[1], w[2] = sign * u0 * theta, sign * u1 * theta, sign * u2 * theta
    else:
        s = math.sqrt(s2)
        f = math.atan2(s, c) / s
        w[0], w[1], w[2] = f * v0, f * v1, f * v2


@njit(**JIT)
def rotation_from_code(x, Rd):
    """Gram-Schmidt of the code's columns x[3:6], x[6:9] (robot.rotation_from_code) into Rd (3, 3)."""
    n1 = math.sqrt(x[3] * x[3] + x[4] * x[4] + x[5] * x[5])
    b10, b11, b12 = x[3] / n1, x[4] / n1, x[5] / n1
    d = b10 * x[6] + b11 * x[7] + b12 * x[8]
    u0, u1, u2 = x[6] - d * b10, x[7] - d * b11, x[8] - d * b12
    n2 = math.sqrt(u0 * u0 + u1 * u1 + u2 * u2)
    b20, b21, b22 = u0 / n2, u1 / n2, u2 / n2
    Rd[0, 0], Rd[1, 0], Rd[2, 0] = b10, b11, b12
    Rd[0, 1], Rd[1, 1], Rd[2, 1] = b20, b21, b22
    Rd[0, 2] = b11 * b22 - b12 * b21
    Rd[1, 2] = b12 * b20 - b10 * b22
    Rd[2, 2] = b10 * b21 - b11 * b20


@njit(**JIT)
def lu(W, perm, rows, cols):
    """In-place partially pivoted LU of W[:rows, :cols] (rows >= cols), the pivot rows
    recorded in perm (which must start as the identity). Returns (row swaps, det U,
    a zero pivot met)."""
    swaps = 0
    det = 1.0
    zero = False
    for k in range(cols):
        p = k
        best = abs(W[k, k])
        for i in range(k + 1, rows):
            if abs(W[i, k]) > best:
                best = abs(W[i, k])
                p = i
        if p != k:
            for j in range(cols):
                W[k, j], W[p, j] = W[p, j], W[k, j]
            perm[k], perm[p] = perm[p], perm[k]
            swaps += 1
        piv = W[k, k]
        det *= piv
        if piv == 0.0:
            zero = True
            continue
        for i in range(k + 1, rows):
            W[i, k] /= piv
            f = W[i, k]
            for j in range(k + 1, cols):
                W[i, j] -= f * W[k, j]
    return swaps, det, zero


@njit(**JIT)
def lu_solve(LU, perm, b, out, k):
    """Solve (P^T L U) out = b for the k x k factor of :func:`lu` (rows of b taken by perm)."""
    for i in range(k):
        s = b[perm[i]]
        for j in range(i):
            s -= LU[i, j] * out[j]
        out[i] = s
    for i in range(k - 1, -1, -1):
        s = out[i]
        for j in range(i + 1, k):
            s -= LU[i, j] * out[j]
        out[i] = s / LU[i, i]


@njit(**JIT)
def _lu_solve_t(LU, w, y, k):
    """Solve (L U)^T y = w for the k x k factor of :func:`lu`, without its row permutation
    (the callers scatter y by perm): U^T w' = w forward, in place in w, then L^T y = w'."""
    for i in range(k):
        s = w[i]
        for j in range(i):
            s -= LU[j, i] * w[j]
        w[i] = s / LU[i, i]
    for i in range(k - 1, -1, -1):
        s = w[i]
        for j in range(i + 1, k):
            s -= LU[j, i] * y[j]
        y[i] = s


# Over 60 lines: FK, the task error and g for one row in one pass over the joints, written as the torch reference is.
@njit(**JIT)
def residual(q, q0, x, zt, Rd, pose, m, C, S, rv):
    """The extended residual (task error, g - z) of one row into rv (n,), leaving in the
    scratch S what :func:`jacobian` needs. Returns True where rank J < m exactly for
    n - m = 1 (N = 0 there, and J_F needs the slow exact path)."""
    A, t, Rtip, ttip, a, lo, hi, prim, sec = C
    P, Zx, ptip, Rt, R, Rn, Jv, J, W, perm, N, gphi, g, X, col, w3, E, JF, M2, v1, v2 = S
    n = q.shape[0]
    r = n - m
    _fk(q, A, t, Rtip, ttip, P, Zx, ptip, Rt, R, Rn)
    for i in range(n):
        d0, d1, d2 = ptip[0] - P[i, 0], ptip[1] - P[i, 1], ptip[2] - P[i, 2]
        z0, z1, z2 = Zx[i, 0], Zx[i, 1], Zx[i, 2]
        Jv[i, 0] = z1 * d2 - z2 * d1
        Jv[i, 1] = z2 * d0 - z0 * d2
        Jv[i, 2] = z0 * d1 - z1 * d0
        for j in range(3):
            J[j, i] = Jv[i, j]
            if pose:
                J[3 + j, i] = Zx[i, j]
        gphi[i] = a[i] * (q[i] - q0[i])
    for j in range(3):
        rv[j] = ptip[j] - x[j]
    if pose:
        for i in range(3):
            for k in range(3):
                E[i, k] = Rd[0, i] * Rt[0, k] + Rd[1, i] * Rt[1, k] + Rd[2, i] * Rt[2, k]
        so3_log(E, w3)
        rv[3], rv[4], rv[5] = w3[0], w3[1], w3[2]
    singular = False
    if r == 1:
        for i in range(n):  # W = J^T (n x m)
            perm[i] = i
            for j in range(m):
                W[i, j] = J[j, i]
        swaps, detU, zero = lu(W, perm, n, m)
        s = perm[m]
        if detU == 0.0:
            singular = True
            for i in range(n):
                N[i, 0] = 0.0
        else:
            Ns = detU if (n - 1 + swaps) % 2 == 0 else -detU
            # N / N_s: 1 at s, y = -(J[:, P]^-1 J[:, s]) at the pivot joints P, where
            # J[:, P] = (L1 U)^T
            for i in range(m):
                v1[i] = -J[i, s]
            _lu_solve_t(W, v1, v2, m)
            N[s, 0] = Ns
            for b in range(m):
                N[perm[b], 0] = v2[b] * Ns
        acc = 0.0
        for i in range(n):
            acc += N[i, 0] * gphi[i]
        g[0] = acc  # (perm[:m] are the pivot joints, perm[m] = s)
    else:
        for i in range(m):  # W = J_a (m x m), primary joints
            perm[i] = i
            for j in range(m):
                W[i, j] = J[i, prim[j]]
        lu(W, perm, m, m)
        for c in range(r):
            for i in range(m):
                v1[i] = J[i, sec[c]]
            lu_solve(W, perm, v1, v2, m)
            for i in range(n):
                N[i, c] = 0.0
            for b in range(m):
                N[prim[b], c] = -v2[b]
            N[sec[c], c] = 1.0
        for c in range(r):
            acc = 0.0
            for i in range(n):
                acc += N[i, c] * gphi[i]
            g[c] = acc
    for c in range(r):
        rv[m + c] = g[c] - zt[c]
    return singular


# Over 60 lines: J_F unrolled over the chain (task rows, then dg/dq by minors) on one scratch, as the torch stage computes it.
@njit(**JIT)
def jacobian(pose, m, C, S):
    """J_F (n, n) into S's JF at the point of the last :func:`residual` (mnn_torch.kinematics.staged's J_F stage).
    Returns False where that J_F is not finite (the caller hands the row to the slow exact path)."""
    A, t, Rtip, ttip, a, lo, hi, prim, sec = C
    P, Zx, ptip, Rt, R, Rn, Jv, J, W, perm, N, gphi, g, X, col, w3, E, JF, M2, v1, v2 = S
    n = Zx.shape[0]
    r = n - m
    for j in range(3):
        for k in range(n):
            JF[j, k] = J[j, k]
    if pose:
        for j in range(3):
            for k in range(n):
                JF[3 + j, k] = Rt[0, j] * Zx[k, 0] + Rt[1, j] * Zx[k, 1] + Rt[2, j] * Zx[k, 2]
    if r == 1:
        # X = (L1 U)^-1 = (J[:, P]^T)^-1 from the residual's LU of J^T (W, before W is reused
        # below): column c solves L1 U X[:, c] = e_c in pivot order, i.e. b = e_{perm[c]}.
        for c in range(m):
            for i in range(n):
                v1[i] = 0.0
            v1[perm[c]] = 1.0
            lu_solve(W, perm, v1, v2, m)
            for i in range(m):
                X[i, c] = v2[i]
        # mu (n x m): J mu = I, 0 at s, mu[P_b, j] = X[j, b]; lam = mu^T gphi;
        # M_i = -N_i lam + g mu_i (M2 holds M).
        g0 = g[0]
        for j in range(m):
            acc = 0.0
            for b in range(m):
                acc += X[j, b] * gphi[perm[b]]
            col[j] = acc  # lam
        s = perm[n - 1]
        for j in range(m):
            M2[s, j] = -N[s, 0] * col[j]
        for b in range(m):
            i = perm[b]
            for j in range(m):
                M2[i, j] = -N[i, 0] * col[j] + g0 * X[j, b]
        # T[k] = Jv_k . sum_{i<=k} (Mv_i x z_i) + z_k . sum_{i>k} (Jv_i x Mv_i + z_i x Mw_i)
        su0 = 0.0
        su1 = 0.0
        su2 = 0.0
        for i in range(n):
            m0, m1, m2 = M2[i, 0], M2[i, 1], M2[i, 2]
            j0, j1, j2 = Jv[i, 0], Jv[i, 1], Jv[i, 2]
            z0, z1, z2 = Zx[i, 0], Zx[i, 1], Zx[i, 2]
            u0 = j1 * m2 - j2 * m1
            u1 = j2 * m0 - j0 * m2
            u2 = j0 * m1 - j1 * m0
            if pose:
                w0, w1, w2 = M2[i, 3], M2[i, 4], M2[i, 5]
                u0 += z1 * w2 - z2 * w1
                u1 += z2 * w0 - z0 * w2
                u2 += z0 * w1 - z1 * w0
            W[i, 0], W[i, 1], W[i, 2] = u0, u1, u2
            su0 += u0
            su1 += u1
            su2 += u2
        p0 = 0.0
        p1 = 0.0
        p2 = 0.0
        c0 = 0.0
        c1 = 0.0
        c2 = 0.0
        for k in range(n):
            m0, m1, m2 = M2[k, 0], M2[k, 1], M2[k, 2]
            z0, z1, z2 = Zx[k, 0], Zx[k, 1], Zx[k, 2]
            p0 += m1 * z2 - m2 * z1
            p1 += m2 * z0 - m0 * z2
            p2 += m0 * z1 - m1 * z0
            c0 += W[k, 0]
            c1 += W[k, 1]
            c2 += W[k, 2]
            f0, f1, f2 = su0 - c0, su1 - c1, su2 - c2
            T = Jv[k, 0] * p0 + Jv[k, 1] * p1 + Jv[k, 2] * p2 + z0 * f0 + z1 * f1 + z2 * f2
            JF[m, k] = T + N[k, 0] * a[k]
        for k in range(n):
            if not math.isfinite(JF[m, k]):
                return False
        return True
    # r > 1: lam = J_a^-T gphi_a; G[i, k] = (lam_v x z_i) . Jv_k (i <= k), (Jv_i x lam_v + z_i x lam_w) . z_k (i > k)
    # Solve (P^T L U)^T lam = gphi_a: (L U)^T y = gphi_a, lam[perm[k]] = y[k].
    for i in range(m):
        v1[i] = gphi[prim[i]]
    _lu_solve_t(W, v1, v2, m)
    for k in range(m):
        col[perm[k]] = v2[k]
    l0, l1, l2 = col[0], col[1], col[2]
    for i in range(n):  # M2 rows: u_i (cols 0-2), w_i (cols 3-5)
        j0, j1, j2 = Jv[i, 0], Jv[i, 1], Jv[i, 2]
        z0, z1, z2 = Zx[i, 0], Zx[i, 1], Zx[i, 2]
        u0 = j1 * l2 - j2 * l1
        u1 = j2 * l0 - j0 * l2
        u2 = j0 * l1 - j1 * l0
        if pose:
            lw0, lw1, lw2 = col[3], col[4], col[5]
            u0 += z1 * lw2 - z2 * lw1
            u1 += z2 * lw0 - z0 * lw2
            u2 += z0 * lw1 - z1 * lw0
        M2[i, 0], M2[i, 1], M2[i, 2] = u0, u1, u2
        M2[i, 3] = l1 * z2 - l2 * z1
        M2[i, 4] = l2 * z0 - l0 * z2
        M2[i, 5] = l0 * z1 - l1 * z0
    ok = True
    for c in range(r):
        for k in range(n):
            acc = N[k, c] * a[k]
            for i in range(n):
                if i <= k:
                    Gik = M2[i, 3] * Jv[k, 0] + M2[i, 4] * Jv[k, 1] + M2[i, 5] * Jv[k, 2]
                else:
                    Gik = M2[i, 0] * Zx[k, 0] + M2[i, 1] * Zx[k, 1] + M2[i, 2] * Zx[k, 2]
                acc -= N[i, c] * Gik
            JF[m + c, k] = acc
            if not math.isfinite(acc):
                ok = False
    return ok


@njit(**JIT)
def _solve_square(JF, b, LU, piv, out, n):
    """out = JF^-1 b by a partially pivoted LU (copy of JF into LU). Returns False on a zero pivot."""
    for i in range(n):
        piv[i] = i
        for j in range(n):
            LU[i, j] = JF[i, j]
    _, _, zero = lu(LU, piv, n, n)
    if zero:
        return False
    lu_solve(LU, piv, b, out, n)
    return True


@njit(**JIT)
def _damped(JF, rv, lam, LU, piv, tmp, dq, n):
    """dq = -(J^T J + lam (I + diag J^T J))^-1 J^T r (solvers._damped_step)."""
    for i in range(n):
        acc = 0.0
        for k in range(n):
            acc += JF[k, i] * rv[k]
        tmp[i] = acc
        for j in range(n):
            acc = 0.0
            for k in range(n):
                acc += JF[k, i] * JF[k, j]
            LU[i, j] = acc
    for i in range(n):
        LU[i, i] += lam * (1.0 + LU[i, i])
        piv[i] = i
    lu(LU, piv, n, n)
    lu_solve(LU, piv, tmp, dq, n)
    for i in range(n):
        dq[i] = -dq[i]


@njit(**JIT)
def at_limit(q, lo, hi):
    for i in range(q.shape[0]):
        if abs(q[i] - lo[i]) <= 1e-9 or abs(hi[i] - q[i]) <= 1e-9:
            return True
    return False


@njit(**JIT)
def norm(v):
    acc = 0.0
    for i in range(v.shape[0]):
        acc += v[i] * v[i]
    return math.sqrt(acc)


@njit(**JIT)
def _scratch(n, m):
    r = n - m
    return (np.empty((n, 3)), np.empty((n, 3)), np.empty(3), np.empty((3, 3)), np.empty((3, 3)), np.empty((3, 3)),
            np.empty((n, 3)), np.empty((m, n)), np.empty((n, max(m, 3))), np.empty(n, np.int64), np.empty((n, r)),
            np.empty(n), np.empty(r), np.empty((m, m)), np.empty(n), np.empty(3), np.empty((3, 3)),
            np.empty((n, n)), np.empty((n, 6)), np.empty(n), np.empty(n))


@njit(**JIT)
def reached(q, pose, C, S, at_q, xo):
    """The task code fk(q) into xo (position; pose: p, R[:, 0], R[:, 1]), from the scratch
    when its last evaluation was at q (``at_q``), else from a fresh forward pass."""
    P, Zx, ptip, Rt, R, Rn = S[0], S[1], S[2], S[3], S[4], S[5]
    if not at_q:
        _fk(q, C[0], C[1], C[2], C[3], P, Zx, ptip, Rt, R, Rn)
    for a in range(3):
        xo[a] = ptip[a]
        if pose:
            xo[3 + a] = Rt[a, 0]
            xo[6 + a] = Rt[a, 1]


# Over 60 lines: solve_extended's loop for one row, step for step; its state lives in locals across iterations.
@njit(**JIT)
def solve_row(q, q0, x, zt, pose, m, C, S, Rd, rv, rn, qn, dq, LU, piv, tmp, xo,
               tol, max_iter, max_step, damping, clamp, limit_patience, newton, stall_patience):
    """solve_extended's loop for one row; q, rv and xo (fk(q), the task code reached) are
    written in place. Returns (residual norm, iterations, needs the slow path)."""
    lo, hi = C[5], C[6]
    JF = S[17]
    n = q.shape[0]
    if pose:
        rotation_from_code(x, Rd)
    singular = residual(q, q0, x, zt, Rd, pose, m, C, S, rv)
    res = norm(rv)
    if not (res > tol and math.isfinite(res)):
        reached(q, pose, C, S, True, xo)
        return res, 0, False
    if singular or not jacobian(pose, m, C, S):
        return res, 0, True
    lam = damping
    lm = not newton
    at_q = True
    stall = 0
    creep = 0
    it = 0
    for _ in range(max_iter):
        took = False
        if newton and not lm:
            for i in range(n):
                tmp[i] = -rv[i]
            ok = _solve_square(JF, tmp, LU, piv, dq, n)
            if ok:
                for i in range(n):
                    if not math.isfinite(dq[i]):
                        ok = False
            took = ok
            lm = not ok
        if not took:
            _damped(JF, rv, lam, LU, piv, tmp, dq, n)
        big = 0.0
        for i in range(n):
            big = max(big, abs(dq[i]))
        scale = min(max_step / max(big, 1e-300), 1.0)
        for i in range(n):
            v = q[i] + dq[i] * scale
            if clamp:
                v = min(max(v, lo[i]), hi[i])
            qn[i] = v
        singular = residual(qn, q0, x, zt, Rd, pose, m, C, S, rn)
        res_new = norm(rn)
        better = res_new < res and math.isfinite(res_new)
        at_q = better  # the scratch holds qn's evaluation, which becomes q's if accepted
        res_old = res
        if better:
            res = res_new
            for i in range(n):
                q[i] = qn[i]
                rv[i] = rn[i]
            lam = max(lam / 4, 1e-15)
        else:
            lam = lam * 8
        if newton:
            lm = lm or not better
        it += 1
        keep = res > tol and lam < 1e12 and math.isfinite(res)
        halved = res <= 0.5 * res_old
        if clamp:
            if at_limit(q, lo, hi) and not halved:
                stall += 1
            else:
                stall = 0
            keep = keep and stall < limit_patience
        if stall_patience >= 0:
            if halved:
                creep = 0
            elif better and not big > max_step:
                creep += 1
            keep = keep and creep < stall_patience
        if not keep:
            break
        # J_F at an accepted iterate that goes on (from its residual's scratch); a rejected
        # step keeps the J_F of q, which lives apart in JF.
        if better and (singular or not jacobian(pose, m, C, S)):
            return res, it, True
    reached(q, pose, C, S, at_q, xo)
    return res, it, False


@njit(parallel=True, **JIT)
def solve_rows(Q, Q0, X, Z, pose, m, A, t, Rtip, ttip, a, lo, hi, prim, sec,
               tol, max_iter, max_step, damping, clamp, limit_patience, newton, stall_patience,
               F, Xo, res, iters, slow):
    """Solve every row of Q (B, n) in place (see solvers.solve_extended for the arguments);
    F (B, n) the extended residual, Xo (B, x_dim) fk(q), res (B,) its norm, iters (B,) the iterations, slow (B,)
    the rows whose J_F was not finite (rank J < m exactly): left for the torch path.
    stall_patience < 0: no stall rule (solve_extended's None)."""
    B, n = Q.shape
    C = (A, t, Rtip, ttip, a, lo, hi, prim, sec)
    nb = (B + BLOCK - 1) // BLOCK
    for blk in prange(nb):
        S = _scratch(n, m)
        Rd = np.empty((3, 3))
        rn = np.empty(n)
        qn = np.empty(n)
        dq = np.empty(n)
        LU = np.empty((n, n))
        piv = np.empty(n, np.int64)
        tmp = np.empty(n)
        for row in range(blk * BLOCK, min(B, (blk + 1) * BLOCK)):
            rr, it, sl = solve_row(Q[row], Q0[row], X[row], Z[row], pose, m, C, S, Rd, F[row], rn, qn, dq, LU, piv, tmp,
                                    Xo[row], tol, max_iter, max_step, damping, clamp, limit_patience, newton, stall_patience)
            res[row] = rr
            iters[row] = it
            slow[row] = sl
