"""One seeded inverse-kinematics call for one target, compiled with numba: the seeded
coding, the MLP and the Newton refinement in one function (private to this package:
:mod:`mnn_torch.solve.tick` is its public face, which
:class:`mnn_torch.runtime.stream.SeededStream` calls).

A control loop asks for one posture per tick, for a target a few millimetres
from where the arm is. Batched torch calls pay some fifty kernel launches and
tensor allocations for that one row; here the three stages run on arrays of a
few numbers that stay in registers and the L1 cache, and most of the time goes
to the MLP's weights (float64, 0.6 MB for the Panda's 35-256-256-7 network),
read once per call:

1. the coding of :func:`mnn_torch.nn.seeded.seeded_inputs`: the extended
   residual r and J_F at the seed (q0 = seed) by the Newton kernel's
   :func:`~mnn_torch.solve._kernel.residual` and ``jacobian``, the damped step
   dq = -J_F^T (J_F J_F^T + LAMBDA^2 I)^-1 r scaled to inf-norm <= MAX_STEP,
   u = (seed, dq, sin seed, cos seed, r) and base = seed + dq;
2. the :class:`~mnn_torch.nn.model.StaticMLP` forward pass in float64
   (normalise, hidden layers with the network's activation, linear output,
   denormalise): q = base + network(u), the seed where that is not finite
   (as :mod:`mnn_torch.runtime.seeded` does);
3. :func:`mnn_torch.solve.newton.solve_extended`'s per-row loop
   (:func:`~mnn_torch.solve._kernel.solve_row`) from q, clamped into the
   limits, with q0 = seed.

Everything a call reads and writes beside its inputs and outputs lies in four flat arrays,
built once: :func:`pack`'s ``P`` (float64: chain constants, solver options, weights) and
``L`` (int64: sizes and counts), :func:`scratch`'s ``F`` (float64) and ``I`` (int64),
carved into views inside the call. A numba call checks the type of every argument, about
0.15 us per array and several microseconds for a tuple of the kernel's 21 scratch arrays, so
flat arrays keep the call's own cost to a few microseconds, and the call allocates nothing.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ._kernel import JIT, at_limit, jacobian, lu, lu_solve, norm, residual, rotation_from_code, solve_row

#: Activation codes of the hidden layers (``StaticMLP.activation``).
ACTIVATION_CODES = {"sigmoid": 0, "tanh": 1, "silu": 2}

#: What the call ran (``stage``): the coding only, the network's answer, the refined answer.
CODING, NETWORK, REFINE = 0, 1, 2

# info (float64 array): the residual norm |F(q; seed) - (x, z)|, the Newton iterations, whether q
# converged (residual <= tol inside the limits), is inside the limits, touches a limit, and a status.
INFO_RESIDUAL, INFO_ITERATIONS, INFO_CONVERGED, INFO_WITHIN, INFO_AT_LIMIT, INFO_STATUS = range(6)
INFO_SIZE = 6
#: Statuses: done; a non-finite input; the seed outside the joint limits; the null space at the
#: seed or at the network's answer needs the torch path's exact formula (rank J < m exactly);
#: so does J_F at an iterate of the refinement (its start left in the scratch).
OK, NONFINITE, SEED_OUTSIDE, SLOW, SLOW_REFINE = range(5)

# L's header (then the primary and secondary joints, then the layer widths)
(H_N, H_M, H_POSE, H_XDIM, H_ACT, H_LAYERS, H_ANCHORED, H_CLAMP, H_MAX_ITER, H_LIMIT_PATIENCE, H_NEWTON,
 H_STALL_PATIENCE, H_NPRIM, H_NSEC, H_WIDEST) = range(15)
_HEADER = 15
# P's head (then the chain constants, then the normalisation and the layers)
P_TOL, P_MAX_STEP, P_DAMPING, P_LAMBDA, P_CODING_STEP = range(5)
_P_HEAD = 5


def pack(chain: tuple, x_dim: int, m: int, pose: bool, weights: list, biases: list, norm: tuple, activation: str,
         keep, lam: float, coding_step: float, *, tol: float, max_iter: int, max_step: float, damping: float,
         clamp: bool, limit_patience: int, newton: bool, stall_patience: int | None) -> tuple:
    """(P float64, L int64): everything :func:`stream_row` reads, flat.

    chain: :func:`mnn_torch.solve.fast.chain_constants`; weights[c] (n_out_c, n_in_c) and
    biases[c] (n_out_c,) the MLP's layers; norm: (in_mean, in_std, out_mean, out_std);
    keep: an anchored network's ``anchor_keep`` (n_in,) (None: not anchored), its output
    out_std (net(u) - net(u keep)); lam and coding_step: the coding's LAMBDA and MAX_STEP;
    the rest solve_extended's options (stall_patience None: no stall rule)."""
    A, t, Rtip, ttip, a, lo, hi, prim, sec = chain
    n = a.shape[0]
    sizes = [weights[0].shape[1]] + [w.shape[0] for w in weights]
    head = [0] * _HEADER
    head[H_N], head[H_M], head[H_POSE], head[H_XDIM] = n, m, int(pose), x_dim
    head[H_ACT], head[H_LAYERS], head[H_CLAMP] = ACTIVATION_CODES[activation], len(weights), int(clamp)
    head[H_ANCHORED] = int(keep is not None)
    head[H_MAX_ITER], head[H_LIMIT_PATIENCE], head[H_NEWTON] = max_iter, limit_patience, int(newton)
    head[H_STALL_PATIENCE] = -1 if stall_patience is None else stall_patience
    head[H_NPRIM], head[H_NSEC], head[H_WIDEST] = len(prim), len(sec), max(sizes)
    L = np.array(head + list(prim) + list(sec) + sizes, dtype=np.int64)
    p_head = [0.0] * _P_HEAD
    p_head[P_TOL], p_head[P_MAX_STEP], p_head[P_DAMPING] = tol, max_step, damping
    p_head[P_LAMBDA], p_head[P_CODING_STEP] = lam, coding_step
    # each weight transposed to (n_in, n_out), for _affine
    parts = [np.array(p_head), A, t, Rtip, ttip, a, lo, hi, *norm, np.ones(sizes[0]) if keep is None else keep]
    for w, b in zip(weights, biases):
        parts += [np.ascontiguousarray(w.T), b]
    P = np.concatenate([np.ascontiguousarray(p, dtype=np.float64).ravel() for p in parts])
    return P, L


def scratch(n: int, m: int, x_dim: int, widest: int) -> tuple:
    """(F float64, I int64): the working memory of one :func:`stream_row` call, sized by
    :func:`views` itself (one layout, in one place)."""
    I = np.zeros(2 * n, dtype=np.int64)
    probe = np.empty(16 * (n * n + 6 * n + x_dim + widest + 16))  # more than views carves
    return np.zeros(views(probe, I, n, m, x_dim, widest)[-1]), I


@njit(**JIT)
def _vec(F, o, k):
    return F[o:o + k], o + k


@njit(**JIT)
def _mat(F, o, a, b):
    return F[o:o + a * b].reshape((a, b)), o + a * b


@njit(**JIT)
def views(F, I, n, m, x_dim, widest):
    """The scratch tuple S of the Newton kernel (the shapes of ``_kernel._scratch``), then
    Rd (3, 3); rv, rn, qn, dq (n,); LU (n, n); tmp (n,); xo (x_dim,); piv (n,) int; AJ (n, n);
    u (5 n,); base, start (n,); h0, h1, g0, g1 (widest,): views of F and I; last the number of F's
    entries they take (ValueError where F or I is smaller)."""
    r = n - m
    o = 0
    P, o = _mat(F, o, n, 3)
    Zx, o = _mat(F, o, n, 3)
    ptip, o = _vec(F, o, 3)
    Rt, o = _mat(F, o, 3, 3)
    R, o = _mat(F, o, 3, 3)
    Rn, o = _mat(F, o, 3, 3)
    Jv, o = _mat(F, o, n, 3)
    J, o = _mat(F, o, m, n)
    W, o = _mat(F, o, n, max(m, 3))
    N, o = _mat(F, o, n, r)
    gphi, o = _vec(F, o, n)
    g, o = _vec(F, o, r)
    X, o = _mat(F, o, m, m)
    col, o = _vec(F, o, n)
    w3, o = _vec(F, o, 3)
    E, o = _mat(F, o, 3, 3)
    JF, o = _mat(F, o, n, n)
    M2, o = _mat(F, o, n, 6)
    v1, o = _vec(F, o, n)
    v2, o = _vec(F, o, n)
    perm = I[:n]
    S = (P, Zx, ptip, Rt, R, Rn, Jv, J, W, perm, N, gphi, g, X, col, w3, E, JF, M2, v1, v2)
    Rd, o = _mat(F, o, 3, 3)
    rv, o = _vec(F, o, n)
    rn, o = _vec(F, o, n)
    qn, o = _vec(F, o, n)
    dq, o = _vec(F, o, n)
    LU, o = _mat(F, o, n, n)
    tmp, o = _vec(F, o, n)
    xo, o = _vec(F, o, x_dim)
    piv = I[n:2 * n]
    AJ, o = _mat(F, o, n, n)
    u, o = _vec(F, o, 5 * n)
    base, o = _vec(F, o, n)
    start, o = _vec(F, o, n)
    h0, o = _vec(F, o, widest)
    h1, o = _vec(F, o, widest)
    g0, o = _vec(F, o, widest)
    g1, o = _vec(F, o, widest)
    if o > F.shape[0] or 2 * n > I.shape[0]:
        raise ValueError("the stream's scratch is smaller than its layout")
    return S, Rd, rv, rn, qn, dq, LU, tmp, xo, piv, AJ, u, base, start, h0, h1, g0, g1, o


@njit(**JIT)
def chain_views(P, L, n):
    """The Newton kernel's constants tuple C = (A, t, Rtip, ttip, a, lo, hi, prim, sec), views of P and L,
    and the offset in P where the normalisation starts."""
    o = _P_HEAD
    A = P[o:o + 9 * n].reshape((n, 3, 3))
    o += 9 * n
    t, o = _mat(P, o, n, 3)
    Rtip, o = _mat(P, o, 3, 3)
    ttip, o = _vec(P, o, 3)
    a, o = _vec(P, o, n)
    lo, o = _vec(P, o, n)
    hi, o = _vec(P, o, n)
    nprim, nsec = L[H_NPRIM], L[H_NSEC]
    prim = L[_HEADER:_HEADER + nprim]
    sec = L[_HEADER + nprim:_HEADER + nprim + nsec]
    return (A, t, Rtip, ttip, a, lo, hi, prim, sec), o


@njit(**JIT)
def _activate(a, act):
    if act == 0:
        return 1.0 / (1.0 + math.exp(-a))
    if act == 1:
        return math.tanh(a)
    return a / (1.0 + math.exp(-a))  # silu: a sigmoid(a)


@njit(**JIT)
def _affine(Wt, b, h, out, g, gout, both):
    """out = b + W h (and with ``both`` gout = b + W g) for Wt = W^T (k_in, k_out): the rows of
    Wt added eight at a time, an inner loop over contiguous outputs that the compiler
    vectorises, reading and writing the outputs once per eight inputs (measured on a 256 x 256
    layer: 3x faster than one row at a time, as fast as a fast-math dot product, in a fixed
    order of additions); the second input reuses each row while it is in the L1 cache."""
    k_in, k_out = Wt.shape
    for i in range(k_out):
        out[i] = b[i]
        gout[i] = b[i]
    j = 0
    while j + 8 <= k_in:
        w0, w1, w2, w3, w4, w5, w6, w7 = Wt[j], Wt[j + 1], Wt[j + 2], Wt[j + 3], Wt[j + 4], Wt[j + 5], Wt[j + 6], Wt[j + 7]
        h0, h1, h2, h3, h4, h5, h6, h7 = h[j], h[j + 1], h[j + 2], h[j + 3], h[j + 4], h[j + 5], h[j + 6], h[j + 7]
        for i in range(k_out):
            out[i] += (((w0[i] * h0 + w1[i] * h1) + (w2[i] * h2 + w3[i] * h3))
                       + ((w4[i] * h4 + w5[i] * h5) + (w6[i] * h6 + w7[i] * h7)))
        if both:
            h0, h1, h2, h3, h4, h5, h6, h7 = g[j], g[j + 1], g[j + 2], g[j + 3], g[j + 4], g[j + 5], g[j + 6], g[j + 7]
            for i in range(k_out):
                gout[i] += (((w0[i] * h0 + w1[i] * h1) + (w2[i] * h2 + w3[i] * h3))
                            + ((w4[i] * h4 + w5[i] * h5) + (w6[i] * h6 + w7[i] * h7)))
        j += 8
    while j < k_in:
        w = Wt[j]
        hj, gj = h[j], g[j]
        for i in range(k_out):
            out[i] += w[i] * hj
        if both:
            for i in range(k_out):
                gout[i] += w[i] * gj
        j += 1


@njit(**JIT)
def mlp(P, o, L, u, h0, h1, g0, g1, y):
    """The StaticMLP's forward pass on raw inputs u (n_in,) into y (n_out,), raw units; its
    parameters in P from offset o: in_mean, in_std, out_mean, out_std, keep, then per layer
    W^T, b. Anchored (L's H_ANCHORED): y = |u - u keep| out_std (net(u) - net(u keep)), both passes in one
    sweep over the weights (h the first, g the second), as StaticMLP.forward does."""
    layers = L[H_LAYERS]
    sizes = L[_HEADER + L[H_NPRIM] + L[H_NSEC]:]
    act = L[H_ACT]
    anchored = L[H_ANCHORED] != 0
    n_in, n_out = sizes[0], sizes[layers]
    in_mean, o = _vec(P, o, n_in)
    in_std, o = _vec(P, o, n_in)
    out_mean, o = _vec(P, o, n_out)
    out_std, o = _vec(P, o, n_out)
    keep, o = _vec(P, o, n_in)
    for j in range(n_in):
        h0[j] = (u[j] - in_mean[j]) / in_std[j]
        g0[j] = (u[j] * keep[j] - in_mean[j]) / in_std[j]
    src, dst, gsrc, gdst = h0, h1, g0, g1
    for c in range(layers):
        k_in, k_out = sizes[c], sizes[c + 1]
        Wt, o = _mat(P, o, k_in, k_out)
        b, o = _vec(P, o, k_out)
        _affine(Wt, b, src, dst, gsrc, gdst, anchored)
        if c < layers - 1:
            for i in range(k_out):
                dst[i] = _activate(dst[i], act)
            if anchored:
                for i in range(k_out):
                    gdst[i] = _activate(gdst[i], act)
        src, dst, gsrc, gdst = dst, src, gdst, gsrc
    size = 0.0
    if anchored:
        for j in range(n_in):
            d = u[j] - u[j] * keep[j]
            size += d * d
        size = math.sqrt(size)
    for i in range(n_out):
        y[i] = size * out_std[i] * (src[i] - gsrc[i]) if anchored else out_mean[i] + out_std[i] * src[i]


@njit(**JIT)
def coding(seed, x, z, pose, m, C, S, Rd, rv, AJ, piv, tmp, y, lam, coding_step, u, base):
    """seeded_inputs for one row into u (5 n,) and base (n,). Returns False where J_F at the seed
    needs the torch path's exact formula (rank J < m exactly)."""
    n = seed.shape[0]
    if pose:
        rotation_from_code(x, Rd)
    singular = residual(seed, seed, x, z, Rd, pose, m, C, S, rv)
    if singular or not jacobian(pose, m, C, S):
        return False
    JF = S[17]
    # (J_F J_F^T + LAMBDA^2 I) y = r, dq = -J_F^T y
    for i in range(n):
        piv[i] = i
        for j in range(n):
            acc = 0.0
            for k in range(n):
                acc += JF[i, k] * JF[j, k]
            AJ[i, j] = acc
        AJ[i, i] += lam * lam
    lu(AJ, piv, n, n)
    lu_solve(AJ, piv, rv, y, n)
    big = 0.0
    for i in range(n):
        acc = 0.0
        for k in range(n):
            acc -= JF[k, i] * y[k]
        if not math.isfinite(acc):
            acc = 0.0
        tmp[i] = acc
        big = max(big, abs(acc))
    scale = min(coding_step / max(big, 1e-300), 1.0)
    for i in range(n):
        d = tmp[i] * scale
        s = seed[i]
        u[i] = s
        u[n + i] = d
        u[2 * n + i] = math.sin(s)
        u[3 * n + i] = math.cos(s)
        u[4 * n + i] = rv[i] if math.isfinite(rv[i]) else 0.0
        base[i] = s + d
    return True


@njit(**JIT)
def _finite(v):
    for i in range(v.shape[0]):
        if not math.isfinite(v[i]):
            return False
    return True


@njit(**JIT)
def _limit_flags(q, lo, hi, info):
    within = True
    for i in range(q.shape[0]):
        if not (q[i] >= lo[i] and q[i] <= hi[i]):
            within = False
    info[INFO_WITHIN] = 1.0 if within else 0.0
    info[INFO_AT_LIMIT] = 1.0 if at_limit(q, lo, hi) else 0.0
    return within


@njit(**JIT)
def stream_row(x, seed, z, P, L, F, I, q, info, stage):
    """The seeded answer q (n,) for one target x (x_dim,), z (r,) from the posture seed (n,),
    written into q; info (:data:`INFO_SIZE`,) as the INFO_* indices say.

    ``stage``: :data:`CODING` fills only the scratch's coding (u, base), :data:`NETWORK` also
    the network's answer q = base + network(u) (its residual in info), :data:`REFINE` the answer
    refined by Newton to tol. A status other than OK leaves q meaningless; :func:`views` reads the
    coding (u, base) and, for a SLOW_REFINE, the refinement's ``start`` back."""
    n, m, pose, x_dim = L[H_N], L[H_M], L[H_POSE] != 0, L[H_XDIM]
    C, o_net = chain_views(P, L, n)
    lo, hi = C[5], C[6]
    S, Rd, rv, rn, qn, dq, LU, tmp, xo, piv, AJ, u, base, start, h0, h1, g0, g1, _ = views(F, I, n, m, x_dim,
                                                                                         L[H_WIDEST])
    for k in range(INFO_SIZE):
        info[k] = 0.0
    if not (_finite(x) and _finite(seed) and _finite(z)):
        info[INFO_STATUS] = NONFINITE
        return
    for i in range(n):
        if seed[i] < lo[i] or seed[i] > hi[i]:
            info[INFO_STATUS] = SEED_OUTSIDE
            return
    if not coding(seed, x, z, pose, m, C, S, Rd, rv, AJ, piv, tmp, dq, P[P_LAMBDA], P[P_CODING_STEP], u, base):
        info[INFO_STATUS] = SLOW
        return
    if stage == CODING:
        return
    mlp(P, o_net, L, u, h0, h1, g0, g1, tmp)
    for i in range(n):
        q[i] = base[i] + tmp[i]
    if not _finite(q):
        for i in range(n):
            q[i] = seed[i]
    tol = P[P_TOL]
    if stage == NETWORK:
        # (Rd holds the target's rotation from the coding)
        if residual(q, seed, x, z, Rd, pose, m, C, S, rv):
            info[INFO_STATUS] = SLOW
            return
        res = norm(rv)
        info[INFO_RESIDUAL] = res
        within = _limit_flags(q, lo, hi, info)
        info[INFO_CONVERGED] = 1.0 if (res <= tol and within) else 0.0
        return
    clamp = L[H_CLAMP] != 0
    for i in range(n):
        if clamp:
            q[i] = min(max(q[i], lo[i]), hi[i])
        start[i] = q[i]
    res, it, slow = solve_row(q, seed, x, z, pose, m, C, S, Rd, rv, rn, qn, dq, LU, piv, tmp, xo,
                               tol, L[H_MAX_ITER], P[P_MAX_STEP], P[P_DAMPING], clamp, L[H_LIMIT_PATIENCE],
                               L[H_NEWTON] != 0, L[H_STALL_PATIENCE])
    if slow:
        info[INFO_STATUS] = SLOW_REFINE
        return
    info[INFO_RESIDUAL] = res
    info[INFO_ITERATIONS] = it
    within = _limit_flags(q, lo, hi, info)
    info[INFO_CONVERGED] = 1.0 if (res <= tol and within) else 0.0
