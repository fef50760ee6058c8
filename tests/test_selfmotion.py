"""The walk along the self-motion manifold (mnn_torch.solve.selfmotion.trace_best).

Checked against the planar 3-link arm's self-motion manifold in closed form (the wrist point
for each end-link angle, both elbow branches) and, for the Panda, against the poses and phi
computed directly and scipy's SLSQP.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from mnn_torch.config import load_config
from mnn_torch.kinematics.arms import make_arm
from mnn_torch.kinematics.planar import PlanarArm
from mnn_torch.solve.newton import solve_extended
from mnn_torch.solve.selfmotion import trace_best

POSE = "configs/panda-pose.yaml"


def _planar_loop(lengths, p, count=400001):
    """Every posture of a 3R planar arm with its tip at p, in closed form: end-link angle psi on a
    fine grid, the wrist w = p - l3 (cos psi, sin psi), both elbow branches. Returns (K, 3)."""
    l1, l2, l3 = lengths
    psi = np.linspace(-math.pi, math.pi, count)
    w = p[None, :] - l3 * np.stack([np.cos(psi), np.sin(psi)], -1)
    c2 = (np.sum(w**2, -1) - l1**2 - l2**2) / (2 * l1 * l2)
    ok = np.abs(c2) <= 1
    out = []
    for sgn in (1.0, -1.0):
        q2 = sgn * np.arccos(c2[ok])
        q1 = np.arctan2(w[ok, 1], w[ok, 0]) - np.arctan2(l2 * np.sin(q2), l1 + l2 * np.cos(q2))
        out.append(np.stack([q1, q2, psi[ok] - q1 - q2], -1))
    return np.concatenate(out)


def _wrapped_phi(q, q0):
    d = (q - q0 + math.pi) % (2 * math.pi) - math.pi
    return 0.5 * (d**2).sum(-1)


def test_the_walk_finds_the_best_minimum_of_the_closed_form_loop_where_newton_stops_at_a_worse_one():
    lengths = (1.0, 1.0, 1.0)
    arm = PlanarArm(lengths)
    rng = np.random.default_rng(3)
    targets, loops, q0s, starts = [], [], [], []
    for _ in range(16):
        ang = rng.uniform(-0.5, 0.5)  # psi and atan2 near 0: the closed form does not wrap along the loop
        p = 2.55 * np.array([math.cos(ang), math.sin(ang)])  # near the reach: the loop is closed and short
        loop = _planar_loop(lengths, p)
        q0 = loop[rng.integers(len(loop))] + rng.uniform(-0.6, 0.6, 3)
        start = loop[rng.integers(len(loop))]
        if np.abs(loop - q0).max() >= math.pi:  # keep to q0 within pi of the whole loop: phi is then
            continue  # the plain displacement whichever lift of the loop the walk is on
        targets.append(p), loops.append(loop), q0s.append(q0), starts.append(start)
    assert len(targets) >= 8
    x, q0t, qs = (torch.as_tensor(np.array(a)) for a in (targets, q0s, starts))
    tr = trace_best(arm, x, qs, q0t, step=0.02)  # all targets in one batch
    assert bool(tr.on_manifold.all()) and int(tr.samples.min()) > 10
    assert float((arm.fk(tr.q) - x).abs().max()) < 1e-9  # every kept sample is on the pose
    best = solve_extended(arm, x, tr.q, q0=q0t, tol=1e-12)
    near = solve_extended(arm, x, qs, q0=q0t, tol=1e-12)
    assert bool(best.converged.all())
    grid_min = torch.as_tensor([_wrapped_phi(loop, q0).min() for loop, q0 in zip(loops, q0s)])
    assert torch.allclose(arm.criterion(best.q, q0t), grid_min, rtol=0, atol=1e-8)
    # Newton from the start alone ended on a worse minimum at least once
    assert bool((near.converged & (arm.criterion(near.q, q0t) > grid_min + 1e-3)).any())


@pytest.fixture(scope="module")
def manip():
    return make_arm(load_config(POSE, ["arm.criterion=manipulability"]).arm)


def test_on_the_panda_every_sample_is_on_the_pose_and_the_pick_is_no_worse_than_slsqp_from_home(manip):
    from scipy.optimize import minimize

    home = torch.as_tensor(load_config(POSE).data.home, dtype=torch.float64)
    q_t = home + 0.3 * torch.as_tensor(np.random.default_rng(5).uniform(-1, 1, (4, manip.n)))
    x = manip.fk(q_t)
    H = home.expand(4, manip.n)
    tr = trace_best(manip, x, H, H)
    lo, hi = manip.joint_limits()
    assert bool(tr.on_manifold.all())
    assert float(manip.task_error(tr.q, x).abs().max()) < 1e-9 and bool(((tr.q >= lo) & (tr.q <= hi)).all())
    assert torch.allclose(tr.phi, manip.criterion(tr.q, H), rtol=0, atol=0)
    sol = solve_extended(manip, x, tr.q, q0=H, tol=1e-10)
    assert bool(sol.converged.all())
    for i in range(4):
        xi = x[i]
        slsqp = minimize(lambda v: float(manip.criterion(torch.as_tensor(v), home)), home.numpy(),
                         constraints=[{"type": "eq", "fun": lambda v: manip.task_error(torch.as_tensor(v), xi).numpy()}],
                         bounds=list(zip(lo.numpy() + 1e-3, hi.numpy() - 1e-3)), method="SLSQP",
                         options={"ftol": 1e-14, "maxiter": 1000})
        assert slsqp.success
        assert float(manip.criterion(sol.q[i], home)) <= slsqp.fun + 1e-9


def test_an_arm_with_more_than_one_redundant_degree_is_refused():
    arm = make_arm(load_config("configs/panda-position.yaml").arm)
    q = torch.zeros(1, arm.n, dtype=torch.float64)
    with pytest.raises(ValueError, match="r = 1"):
        trace_best(arm, arm.fk(q), q, q)


def test_downhill_walks_from_a_maximum_end_at_a_minimum_past_which_phi_rises(manip):
    """From SLSQP's least-manipulability posture (a maximum of phi on the manifold), the downhill
    walk stops early and Newton from its pick ends on a minimum (the second differences of
    optimum_kind) of lower phi; the full walk, which sees every sample the downhill one does,
    is no worse."""
    from scipy.optimize import minimize

    from mnn_torch.solve.pose import optimum_kind

    home = torch.as_tensor(load_config(POSE).data.home, dtype=torch.float64)
    q_t = home + 0.15 * torch.as_tensor(np.random.default_rng(4).uniform(-1, 1, (4, manip.n)))
    x = manip.fk(q_t)
    lo, hi = (t.numpy() for t in manip.joint_limits())
    worst, rows = [], []
    for i in range(4):
        xi = x[i]
        low = minimize(lambda v: -float(manip.criterion(torch.as_tensor(v), home)), q_t[i].numpy() + 0.3,
                       constraints=[{"type": "eq", "fun": lambda v: manip.task_error(torch.as_tensor(v), xi).numpy()}],
                       bounds=list(zip(lo + 1e-3, hi - 1e-3)), method="SLSQP", options={"ftol": 1e-14, "maxiter": 2000})
        if low.success and np.all((low.x > lo + 0.01) & (low.x < hi - 0.01)):
            worst.append(low.x), rows.append(i)
    assert len(rows) >= 1
    qw, xw = torch.as_tensor(np.array(worst)), x[rows]
    H = home.expand(len(rows), manip.n)
    assert optimum_kind(manip, qw, H, xw).tolist() == [-1] * len(rows)
    down = trace_best(manip, xw, qw, H, step=0.2, length=3.0, downhill=True)
    full = trace_best(manip, xw, qw, H, step=0.2, length=3.0)
    assert bool((down.samples < full.samples).all()) and bool((full.phi <= down.phi).all())
    assert bool((down.phi < manip.criterion(qw, H)).all())
    sol = solve_extended(manip, xw, down.q, q0=H, tol=1e-10)
    assert bool(sol.converged.all())
    assert optimum_kind(manip, sol.q, H, xw).tolist() == [1] * len(rows)
    assert bool((manip.criterion(sol.q, H) < manip.criterion(qw, H)).all())
