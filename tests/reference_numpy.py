"""Independent reference computations for the tests, in plain numpy.

Written from docs/paper.md alone, sharing no code with mnn_torch: planar-arm
kinematics (eqs. 2, 4-7), the extended Jacobian by central differences,
RMRC's torque (eq. 11), the MNN forward pass (paper section 3) as a step
loop, and point-to-segment distances. Tests compare the library with these.
"""

from __future__ import annotations

import numpy as np


def fk(lengths, q):
    """f(q), eq. (7): (..., n) -> (..., 2)."""
    th = np.cumsum(q, axis=-1)
    lengths = np.asarray(lengths, dtype=float)
    return np.stack([(lengths * np.cos(th)).sum(-1), (lengths * np.sin(th)).sum(-1)], -1)


def jacobian(lengths, q):
    """J = df/dq (2, n) at one q: J[:, j] = (-sum_{i>=j} l_i sin th_i, sum_{i>=j} l_i cos th_i)."""
    th = np.cumsum(q)
    lengths = np.asarray(lengths, dtype=float)
    n = len(q)
    J = np.zeros((2, n))
    for j in range(n):
        J[0, j] = -sum(lengths[i] * np.sin(th[i]) for i in range(j, n))
        J[1, j] = sum(lengths[i] * np.cos(th[i]) for i in range(j, n))
    return J


def null_space(lengths, q):
    """N = [adj(Ja) Jb ; -det(Ja) I_r], eq. (4): (n, n - 2) at one q."""
    J = jacobian(lengths, q)
    a, b, c, d = J[0, 0], J[0, 1], J[1, 0], J[1, 1]
    adj = np.array([[d, -b], [-c, a]])
    r = len(q) - 2
    return np.vstack([adj @ J[:, 2:], -(a * d - b * c) * np.eye(r)])


def extended(lengths, weights, q, q0):
    """F(q) = (f(q), N^T dphi/dq), eqs. (2), (5), (6), at one q: (n,)."""
    grad = np.asarray(weights, dtype=float) * np.asarray(lengths, dtype=float) * (np.asarray(q) - np.asarray(q0))
    return np.concatenate([fk(lengths, q), null_space(lengths, q).T @ grad])


def extended_jacobian_fd(lengths, weights, q, q0, h=1e-6):
    """J_F = dF/dq (n, n) by central differences (no analytic formula)."""
    q = np.asarray(q, dtype=float)
    cols = []
    for j in range(len(q)):
        e = np.zeros_like(q)
        e[j] = h
        cols.append((extended(lengths, weights, q + e, q0) - extended(lengths, weights, q - e, q0)) / (2 * h))
    return np.stack(cols, 1)


def rmrc_torque(lengths, weights, q, qd, x_des, q0, kp, kv):
    """Eq. (11): tau = Kv (J_F^-1 Kp (X_d - X) - q_dot), X = F(q; q0), X_d = (x_d, 0)."""
    n = len(q)
    X = extended(lengths, weights, q, q0)
    X_d = np.concatenate([np.asarray(x_des, dtype=float), np.zeros(n - 2)])
    JF = extended_jacobian_fd(lengths, weights, q, q0)
    return kv * (np.linalg.solve(JF, kp * (X_d - X)) - np.asarray(qd, dtype=float))


def simulate_rmrc(lengths, weights, q_start, start, end, duration, hold, dt, kp, kv):
    """The E3 plant q_ddot = tau (semi-implicit Euler) under eq. (11) along start -> end.

    Returns the end-effector positions (T, 2) of the recorded states.
    """
    start, end = np.asarray(start, dtype=float), np.asarray(end, dtype=float)
    q, qd = np.array(q_start, dtype=float), np.zeros(len(q_start))
    q0 = q.copy()
    steps = int(round((duration + hold) / dt))
    xs = []
    for k in range(steps + 1):
        t = k * dt
        s = min(max(t / duration, 0.0), 1.0)
        x_des = start + s * (end - start)
        xs.append(fk(lengths, q))
        if k == steps:
            break
        tau = rmrc_torque(lengths, weights, q, qd, x_des, q0, kp, kv)
        qd = qd + dt * tau
        q = q + dt * qd
    return np.array(xs)


def segment_distance(x, a, b):
    """Distance of points (T, 2) to the segment [a, b], by projection onto it."""
    x, a, b = (np.asarray(v, dtype=float) for v in (x, a, b))
    ab = b - a
    s = np.clip(((x - a) @ ab) / (ab @ ab), 0.0, 1.0)
    return np.linalg.norm(x - (a + s[:, None] * ab), axis=-1)


def sigmoid(a):
    return 1.0 / (1.0 + np.exp(-a))


def mnn_forward(u, params, delay, out_memory=None):
    """MNN outputs y(0..T-1) (T, ..., n_out) for raw inputs u (T, ..., n_in), paper section 3.

    ``params``: dict with in_mean, in_std, out_mean, out_std and per stage c a
    dict ``stages[c]`` with M (memory coefficients of layer c), Wm, W (or
    None, the paper's W^0 = 0), B (bias of layer c + 1). ``out_memory``:
    None, or a dict with M (output memory coefficients) and beta (feedback
    weights): V^N(k) = A^N(k) + beta Vm^N(k), Vm^N(k) = M Vm^N(k-1) + (1 - M)
    V^N(k-1) (Sastry et al. 1994). Written as a plain loop over k and c.
    """
    stages = params["stages"]
    L = len(stages)
    batch = u.shape[1:-1]
    vm_prev = [np.zeros((*batch, len(s["M"]))) for s in stages]
    v_prev = [np.zeros((*batch, len(s["M"]))) for s in stages]
    vmo_prev = vo_prev = None
    if out_memory is not None:
        vmo_prev = np.zeros((*batch, len(out_memory["M"])))
        vo_prev = np.zeros((*batch, len(out_memory["M"])))
    ys = []
    for k in range(u.shape[0]):
        v = (u[k] - params["in_mean"]) / params["in_std"]
        for c, s in enumerate(stages):
            source = v_prev[c] if delay == 1 else v
            vm = s["M"] * vm_prev[c] + (1.0 - s["M"]) * source
            vm_prev[c], v_prev[c] = vm, v
            a = vm @ s["Wm"].T + s["B"]
            if s["W"] is not None:
                a = a + v @ s["W"].T
            v = sigmoid(a) if c < L - 1 else a
        if out_memory is not None:
            vmo = out_memory["M"] * vmo_prev + (1.0 - out_memory["M"]) * vo_prev
            v = v + out_memory["beta"] * vmo
            vmo_prev, vo_prev = vmo, v
        ys.append(params["out_mean"] + params["out_std"] * v)
    return np.array(ys)


def mnn_params(model):
    """The weights of an mnn_torch MNN in :func:`mnn_forward`'s layout (float64 numpy)."""
    f = lambda t: None if t is None else t.detach().cpu().double().numpy()  # noqa: E731
    stages = [
        {"M": f(s.memory.coefficient), "Wm": f(s.wm), "W": f(s.w), "B": f(s.bias)} for s in model.stages
    ]
    params = {k: f(getattr(model, k)) for k in ("in_mean", "in_std", "out_mean", "out_std")}
    params["stages"] = stages
    return params
