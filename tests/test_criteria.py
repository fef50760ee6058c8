"""Redundancy criteria beside the displacement (arm.criterion): joint_limits and weighted sums.

Checked against autograd (gradient, Hessian, J_F) and scipy's SLSQP (the constrained optimum).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from mnn_torch.config import ConfigError, load_config
from mnn_torch.kinematics.arms import make_arm
from mnn_torch.solve.newton import solve_extended
from mnn_torch.solve.selfmotion import trace_best

POSE = "configs/panda-pose.yaml"


def _arm(*overrides):
    return make_arm(load_config(POSE, list(overrides)).arm)


@pytest.fixture(scope="module")
def jl():
    return _arm("arm.criterion=joint_limits")


@pytest.fixture(scope="module")
def mixed():
    return _arm("arm.criterion=[displacement, joint_limits]", "arm.criterion_weights=[1.0, 0.05]")


def _inside(arm, count, seed, margin=0.1):
    lo, hi = (t.numpy() for t in arm.joint_limits())
    rng = np.random.default_rng(seed)
    return torch.as_tensor(lo + margin + rng.uniform(size=(count, arm.n)) * (hi - lo - 2 * margin))


def test_the_soft_minimum_is_minus_log_of_the_smallest_margin_within_its_bound(jl):
    from mnn_torch.kinematics.criteria import JOINT_LIMITS_POWER as p

    lo, hi = (t.numpy() for t in jl.joint_limits())
    q = _inside(jl, 20, 0, margin=1e-3)
    m = np.concatenate([q.numpy() - lo, hi - q.numpy()], 1)  # (20, 2 n) by hand
    by_hand = np.log((m ** -p).sum(1)) / p
    phi = jl.criterion(q, q).numpy()
    assert np.allclose(phi, by_hand, rtol=1e-12, atol=1e-12)
    smallest = -np.log(m.min(1))
    assert np.all(phi >= smallest - 1e-12) and np.all(phi <= smallest + math.log(2 * jl.n) / p + 1e-12)
    mid = 0.5 * (torch.as_tensor(lo) + torch.as_tensor(hi))
    for j in range(jl.n):
        for end in (lo[j], hi[j]):
            qe = mid.clone()
            qe[j] = end - 1e-6 * np.sign(end - float(mid[j]))
            assert float(jl.criterion(qe, mid)) > -math.log(1e-6) - 1e-9


def test_the_optimum_keeps_the_smallest_margin_of_slsqps_max_min_within_the_bound(jl):
    """Newton's optimum against scipy's SLSQP maximising the smallest margin t itself on the
    same pose (variables (q, t), margins >= t): the soft minimum's optimum has a smallest margin
    between (2 n)^(-1/p) t and t."""
    from scipy.optimize import minimize

    from mnn_torch.kinematics.criteria import JOINT_LIMITS_POWER as p

    home = torch.as_tensor(load_config(POSE).data.home, dtype=torch.float64)
    q_t = home + 0.2 * torch.as_tensor(np.random.default_rng(7).uniform(-1, 1, (6, jl.n)))
    x = jl.fk(q_t)
    sol = solve_extended(jl, x, q_t, q0=q_t, tol=1e-10, max_iter=300)
    lo, hi = (t.numpy() for t in jl.joint_limits())
    checked = 0
    for i in range(6):
        if not bool(sol.converged[i]):
            continue
        qi = sol.q[i].numpy()
        xi = x[i]
        cons = [{"type": "eq", "fun": lambda v: jl.task_error(torch.as_tensor(v[:-1]), xi).numpy()},
                {"type": "ineq", "fun": lambda v: np.concatenate([v[:-1] - lo, hi - v[:-1]]) - v[-1]}]
        m0 = min((qi - lo).min(), (hi - qi).min())
        opt = minimize(lambda v: -v[-1], np.append(qi, m0), jac=lambda v: np.append(np.zeros(jl.n), -1.0),
                       constraints=cons, method="SLSQP", options={"ftol": 1e-14, "maxiter": 1000})
        assert opt.success
        t = opt.x[-1]
        assert (2 * jl.n) ** (-1.0 / p) * t - 1e-9 <= m0 <= t + 1e-7
        checked += 1
    assert checked >= 4


@pytest.mark.parametrize("which", ["jl", "mixed"])
def test_gradient_and_hessian_are_autograds(which, request):
    arm = request.getfixturevalue(which)
    q = _inside(arm, 5, 1)
    q0 = _inside(arm, 5, 2)
    for i in range(5):
        qi = q[i].clone().requires_grad_(True)
        g, = torch.autograd.grad(arm.criterion(qi, q0[i]), qi)
        assert torch.allclose(g, arm.criterion_grad(q[i], q0[i]), atol=1e-10)
        H = torch.autograd.functional.hessian(lambda v: arm.criterion(v, q0[i]), q[i].clone())
        assert torch.allclose(H, arm.criterion_hessian(q[i]), atol=1e-8)


def test_the_extended_jacobian_with_the_soft_minimum_is_autograds(jl):
    q = _inside(jl, 4, 3)
    x = jl.fk(q)  # zero task error: the orientation rows are exact there
    z = torch.zeros(4, 1, dtype=torch.float64)
    for i in range(4):
        J = torch.autograd.functional.jacobian(lambda v: jl.extended_residual(v, q[i], x[i], z[i]), q[i].clone())
        assert torch.allclose(J, jl.extended_jacobian(q[i], q[i]), atol=1e-9)


@pytest.mark.parametrize("which", ["jl", "mixed"])
def test_z_zero_is_the_constrained_optimum_of_the_criterion_by_slsqp(which, request):
    from scipy.optimize import minimize

    arm = request.getfixturevalue(which)
    home = torch.as_tensor(load_config(POSE).data.home, dtype=torch.float64)
    # targets near home: poses of postures a little off it
    q_t = home + 0.15 * torch.as_tensor(np.random.default_rng(4).uniform(-1, 1, (6, arm.n)))
    x = arm.fk(q_t)
    H = home.expand(6, arm.n)
    # from the best sample along the manifold: the soft minimum has maxima too (home is one for these)
    sol = solve_extended(arm, x, trace_best(arm, x, H, H).q, q0=H, tol=1e-10, max_iter=200)
    lo, hi = (t.numpy() for t in arm.joint_limits())
    checked = 0
    for i in range(6):
        if not bool(sol.converged[i]):
            continue
        xi = x[i]

        def task(v):
            return arm.task_error(torch.as_tensor(v), xi).numpy()

        def phi(v):
            return float(arm.criterion(torch.as_tensor(v), home))

        def dphi(v):
            return arm.criterion_grad(torch.as_tensor(v), home).numpy()

        opt = minimize(phi, sol.q[i].numpy() + 0.02, jac=dphi, constraints=[{"type": "eq", "fun": task}],
                       bounds=list(zip(lo + 1e-3, hi - 1e-3)), method="SLSQP", options={"ftol": 1e-15, "maxiter": 1000})
        assert opt.success and np.abs(task(opt.x)).max() < 1e-8
        assert np.abs(sol.q[i].numpy() - opt.x).max() < 1e-6
        checked += 1
    assert checked >= 4


def test_the_compiled_loop_declines_other_criteria_and_the_torch_loop_solves(jl):
    q = _inside(jl, 3, 5)
    x = jl.fk(q)
    with pytest.raises(ValueError, match="displacement criterion only"):
        solve_extended(jl, x, q, backend="numba")
    auto = solve_extended(jl, x, q + 0.05, tol=1e-10)
    assert bool(auto.converged.all())
    g = jl.constraint(auto.q, auto.q)
    assert float(g.abs().max()) < 1e-9 and float(jl.task_error(auto.q, x).abs().max()) < 1e-10


def test_the_criterion_is_recorded_with_the_arm_and_the_default_record_is_unchanged(jl):
    from mnn_torch.kinematics.criteria import JOINT_LIMITS_POWER

    d = jl.to_dict()
    assert d["criterion"] == ["joint_limits"] and d["criterion_weights"] == [1.0]
    assert d["joint_limits_power"] == JOINT_LIMITS_POWER
    plain = _arm().to_dict()
    assert not {"criterion", "criterion_weights", "joint_limits_power"} & set(plain)
    assert type(jl).from_dict(d).criteria == jl.criteria


@pytest.mark.parametrize("override, key", [
    (["arm.criterion=manip"], "arm.criterion"),
    (["arm.criterion=[joint_limits, joint_limits]"], "arm.criterion"),
    (["arm.criterion=[displacement, joint_limits]", "arm.criterion_weights=[1.0]"], "arm.criterion_weights"),
    (["arm.criterion=joint_limits", "arm.criterion_weights=[-1.0]"], r"arm.criterion_weights\[0\]"),
    (["arm.criterion_weights=[1.0]"], "arm.criterion_weights"),
])
def test_a_bad_criterion_names_its_key(override, key):
    with pytest.raises(ConfigError, match=key):
        load_config(POSE, override)


def test_a_planar_arm_takes_no_criterion():
    with pytest.raises(ConfigError, match="arm.criterion"):
        load_config("configs/paper.yaml", ["arm.criterion=joint_limits"])


def test_a_joint_limits_dataset_holds_its_optimum(tmp_path, monkeypatch):
    from mnn_torch.data.build import build_split, data_hash

    cfg = load_config("configs/panda-pose.yaml", ["arm.criterion=joint_limits", "data.train_points=200",
                                                  "data.test_points=40"])
    ds = build_split(cfg, "train")
    arm = make_arm(cfg.arm)
    q, q0, xz = (torch.as_tensor(a) for a in (ds.targets, ds.q0, ds.inputs))
    F = arm.extended_residual(q, q0, xz[:, :9], xz[:, 9:])
    assert len(ds) > 100 and float(F.abs().max()) < 1e-9
    assert ds.meta["arm"]["criterion"] == ["joint_limits"]
    assert data_hash(cfg) != data_hash(load_config("configs/panda-pose.yaml"))
    key = data_hash(cfg)
    monkeypatch.setattr("mnn_torch.kinematics.criteria.JOINT_LIMITS_POWER", 16.0)  # another soft minimum, another set
    assert data_hash(cfg) != key
    assert not math.isnan(float(arm.criterion(q, q0).max()))


# ---------------------------------------------------------------- manipulability
@pytest.fixture(scope="module")
def manip():
    return _arm("arm.criterion=manipulability")


def _fd(f, q, eps=1e-6):
    """Central differences of f (n,) -> (...) along each joint: (..., n)."""
    cols = [(f(q + eps * e) - f(q - eps * e)) / (2 * eps) for e in torch.eye(len(q), dtype=q.dtype)]
    return torch.stack(cols, -1)


def test_manipulability_is_minus_log_sqrt_det_and_its_derivatives_match_differences(manip):
    q = _inside(manip, 3, 6)
    for i in range(3):
        J = manip.jacobian(q[i])
        assert float(manip.criterion(q[i], q[i])) == pytest.approx(-0.5 * math.log(float(torch.det(J @ J.T))), rel=1e-12)
        g = manip.criterion_grad(q[i][None], q[i][None])[0]
        assert torch.allclose(g, _fd(lambda v: manip.criterion(v, v), q[i]), atol=1e-7)
        H = manip.criterion_hessian(q[i][None])[0]
        assert torch.allclose(H, _fd(lambda v: manip.criterion_grad(v[None], v[None])[0], q[i]).T, atol=1e-6)
        x, z = manip.fk(q[i]), torch.zeros(1, dtype=torch.float64)
        JF = _fd(lambda v: manip.extended_residual(v, q[i], x, z), q[i])
        assert torch.allclose(manip.extended_jacobian(q[i], q[i]), JF, atol=1e-7)


def test_the_manipulability_gradient_and_hessian_along_n_are_autograds(manip):
    q = _inside(manip, 6, 7, margin=0.3)
    g_auto = torch.stack([torch.autograd.grad(manip.criterion(v, v), v)[0]
                          for v in (qi.clone().requires_grad_(True) for qi in q)])
    assert torch.allclose(manip.criterion_grad(q, q), g_auto, rtol=1e-10, atol=1e-12)
    N = manip.null_space(q)
    HN = manip.criterion_hessian_along(q, N)
    for i in range(len(q)):
        H = torch.autograd.functional.hessian(lambda v: manip.criterion(v, v), q[i].clone())
        assert torch.allclose(HN[i], H @ N[i], rtol=1e-7, atol=1e-9)
        assert torch.allclose(manip.criterion_hessian(q[i][None])[0], H, rtol=1e-7, atol=1e-8)


def test_newton_on_manipulability_ends_on_slsqps_maximum_of_it_and_tells_maxima_apart(manip):
    from scipy.optimize import minimize

    from mnn_torch.solve.pose import optimum_kind

    home = torch.as_tensor(load_config(POSE).data.home, dtype=torch.float64)
    q_t = home + 0.15 * torch.as_tensor(np.random.default_rng(4).uniform(-1, 1, (4, manip.n)))
    x = manip.fk(q_t)
    sol = solve_extended(manip, x, home.expand(4, manip.n), q0=home.expand(4, manip.n), tol=1e-10, max_iter=200)
    assert bool(sol.converged.all())
    lo, hi = (t.numpy() for t in manip.joint_limits())
    worst = []
    for i in range(4):
        xi = x[i]

        def task(v):
            return manip.task_error(torch.as_tensor(v), xi).numpy()

        def phi(v):
            return float(manip.criterion(torch.as_tensor(v), home))

        best = minimize(phi, sol.q[i].numpy() + 0.02, constraints=[{"type": "eq", "fun": task}],
                        # ftol 1e-14: at 1e-15 SLSQP's differenced gradient cannot resolve the decrease and
                        # it may cycle to maxiter from a start that differs in its last bits
                        bounds=list(zip(lo + 1e-3, hi - 1e-3)), method="SLSQP", options={"ftol": 1e-14, "maxiter": 1000})
        assert best.success and np.abs(sol.q[i].numpy() - best.x).max() < 1e-6
        low = minimize(lambda v: -phi(v), sol.q[i].numpy() + 0.3, constraints=[{"type": "eq", "fun": task}],
                       bounds=list(zip(lo + 1e-3, hi - 1e-3)), method="SLSQP", options={"ftol": 1e-14, "maxiter": 2000})
        if low.success and np.all((low.x > lo + 0.01) & (low.x < hi - 0.01)):  # an interior least-manipulability posture
            worst.append((i, low.x))
    n_sol = optimum_kind(manip, sol.q, home.expand(4, manip.n), x)
    assert n_sol.tolist() == [1, 1, 1, 1]
    assert len(worst) >= 1
    idx = [i for i, _ in worst]
    qw = torch.as_tensor(np.array([w for _, w in worst]))
    assert float(manip.constraint(qw, qw).abs().max()) < 1e-5  # stationary: g = 0 there too
    assert optimum_kind(manip, qw, home.expand(len(idx), manip.n), x[idx]).tolist() == [-1] * len(idx)


def test_a_manipulability_dataset_keeps_the_minima_of_phi_only():
    from mnn_torch.data.build import build_split
    from mnn_torch.solve.pose import optimum_kind

    cfg = load_config(POSE, ["arm.criterion=manipulability", "data.train_points=60", "data.test_points=20",
                             "data.sequence_length=10"])
    ds = build_split(cfg, "train")
    arm = make_arm(cfg.arm)
    q, q0, xz = (torch.as_tensor(a) for a in (ds.targets, ds.q0, ds.inputs))
    assert len(ds) > 30 and "dropped_not_minimum" in ds.meta["counts"]
    assert float(arm.extended_residual(q, q0, xz[:, :9], xz[:, 9:]).abs().max()) < 1e-9
    assert bool((optimum_kind(arm, q, q0, xz[:, :9]) >= 0).all())


def test_a_network_trained_with_joint_limits_is_refined_to_its_optimum_and_records_it(tmp_path_factory):
    """Training, the checkpoint, the solve and the export metadata with arm.criterion joint_limits
    (tiny: the debug-spatial preset)."""
    from conftest import train_run

    from mnn_torch.runtime.network_ik import load_network_ik

    cfg = load_config("configs/debug-spatial.yaml", ["arm.criterion=joint_limits"])
    out = train_run(tmp_path_factory, "crit", cfg)
    ik = load_network_ik(out / "best.ckpt")
    assert ik.arm.criteria == (("joint_limits", 1.0),)
    q = ik.home + 0.05
    x = ik.arm.fk(q.expand(3, ik.arm.n) + torch.tensor([[0.0], [0.02], [-0.02]], dtype=torch.float64))
    res = ik.solve(x, refine=True)
    assert res.status_names() == ["reachable"] * 3
    g = ik.arm.constraint(res.q, res.q)
    assert float(g.abs().max()) < 1e-9 and float(ik.arm.task_error(res.q, x).abs().max()) < 1e-9
    # the refined answers are said to be minima of phi, as optimum_kind finds them on its own
    from mnn_torch.solve.pose import optimum_kind

    assert res.optimum.tolist() == optimum_kind(ik.arm, res.q, res.q0, x).tolist() == [1, 1, 1]
    assert res.to_numpy()["optimum"].tolist() == ["minimum"] * 3
    assert ik.solve(x).optimum is None  # unrefined: a network's answer is no stationary point to classify
    info = ik.export(tmp_path_factory.mktemp("crit_export") / "step.npz")
    assert info.meta["arm"]["criterion"] == ["joint_limits"]
    # a checkpoint whose training set carries another (or no) soft minimum p is refused, not re-read
    import json

    from mnn_torch.checkpoint import CheckpointError

    payload = torch.load(out / "best.ckpt", weights_only=True)
    for power in (None, 8.0):
        rec = json.loads(payload["info"])
        arm_rec = rec["dataset"]["train"]["arm"]
        arm_rec.pop("joint_limits_power")
        if power is not None:
            arm_rec["joint_limits_power"] = power
        stale = tmp_path_factory.mktemp("crit_stale") / "best.ckpt"
        torch.save({**payload, "info": json.dumps(rec)}, stale)
        with pytest.raises(CheckpointError, match="another joint_limits criterion.*retrain"):
            load_network_ik(stale)
