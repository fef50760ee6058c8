"""Seeded solving (mnn_torch.runtime.seeded, NetworkIK.solve(seed=...)) and the seeded data and coding.

Each property is checked against an independent computation: the constrained optimum by
scipy's SLSQP, one Newton solve, autograd's Jacobian, scipy's rotations, pinocchio's FK.
The network in the solver tests is a seeded MLP whose weights are all zero, so its answer is
exactly the coding's base (the damped Newton step from the seed): the routes are tested, not a
training run.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from mnn_torch.config import ConfigError, load_config
from mnn_torch.data.regions import Reach, uniform_postures
from mnn_torch.kinematics.arms import make_arm
from mnn_torch.kinematics.rotations import code_rotation, rotation_angle, so3_exp, so3_log
from mnn_torch.runtime.network_ik import NetworkIK
from mnn_torch.solve.newton import STATUS
from mnn_torch.nn.coding import SEEDED
from mnn_torch.nn.model import StaticMLP
from mnn_torch.nn.seeded import LAMBDA, MAX_STEP, seeded_inputs, seeded_width
from mnn_torch.runtime.seeded import ROUTES, check_seeds, restart_postures, solve_seeded
from mnn_torch.solve.newton import solve_extended

CONFIG = "configs/panda-workspace.yaml"
HOME = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]


@pytest.fixture(scope="module")
def arm():
    return make_arm(load_config(CONFIG).arm)


@pytest.fixture(scope="module")
def ik(arm):
    model = StaticMLP(seeded_width(arm.n), [8], arm.n, init_range=None).double()
    with torch.no_grad():
        for p in model.parameters():
            p.zero_()
    domain = {"region": {"kind": "seeded", "reach_m": 0.1, "reach_deg": 20.0}, "z_range": [-0.01, 0.01]}
    return NetworkIK(model, arm, home=HOME, domain=domain)


def _near_targets(arm, count: int, rng_seed: int, reach=Reach(0.05, math.radians(10))):
    """Seeds uniform inside the limits (kept 0.2 rad clear of them) and targets within reach of their poses."""
    rng = np.random.default_rng(rng_seed)
    lo, hi = (t.numpy() for t in arm.joint_limits())
    seeds = lo + 0.2 + rng.uniform(size=(count, arm.n)) * (hi - lo - 0.4)
    x = reach.sample(rng, arm.fk(torch.as_tensor(seeds)).numpy())
    return seeds, x


def _pinocchio_pose(q: np.ndarray):
    pin = pytest.importorskip("pinocchio")
    from mnn_torch.kinematics.urdf import panda_urdf_path

    model = pin.buildModelFromUrdf(str(panda_urdf_path()))
    data = model.createData()
    fid = model.getFrameId("panda_link8")
    out = []
    for row in q:
        pin.framesForwardKinematics(model, data, np.asarray(row, dtype=np.float64))
        M = data.oMf[fid]
        out.append((M.translation.copy(), M.rotation.copy()))
    return out


# ---------------------------------------------------------------- geometry and coding
def test_so3_exp_is_scipys_rotation_and_so3_log_inverts_it():
    from scipy.spatial.transform import Rotation

    w = np.random.default_rng(0).normal(size=(50, 3))
    w = w / np.linalg.norm(w, axis=1, keepdims=True) * np.random.default_rng(1).uniform(0, 3.0, (50, 1))
    w[0] = 0.0
    R = so3_exp(torch.as_tensor(w)).numpy()
    assert np.allclose(R, Rotation.from_rotvec(w).as_matrix(), atol=1e-13)
    assert np.allclose(so3_log(torch.as_tensor(R)).numpy(), w, atol=1e-10)


def test_a_segment_runs_straight_and_along_the_geodesic_and_its_steps_stay_within_the_reach(arm):
    q = torch.as_tensor(uniform_postures(arm, np.random.default_rng(3), 20))
    a, b = arm.fk(q[:10]), arm.fk(q[10:])
    reach = Reach(0.1, math.radians(20))
    K = reach.steps(a, b)
    dp, ang = Reach.distance(a, b)
    # the fewest steps: K - 1 equal steps would leave the reach, K stay within it
    assert torch.all((dp / K <= 0.1 + 1e-12) & (ang / K <= math.radians(20) + 1e-12))
    assert torch.all((dp / (K - 1) > 0.1) | (ang / (K - 1) > math.radians(20)) | (K == 1))
    for t in (0.0, 0.25, 0.5, 1.0):
        p = Reach.along(a, b, torch.full((10,), t, dtype=torch.float64))
        assert torch.allclose(p[:, :3], a[:, :3] + t * (b[:, :3] - a[:, :3]), atol=1e-14)
        Ra, Rb, Rt = code_rotation(a), code_rotation(b), code_rotation(p)
        # on the geodesic: the angle from a is t of the whole, the angle to b the rest
        assert torch.allclose(rotation_angle(Ra, Rt), t * ang, atol=1e-9)
        assert torch.allclose(rotation_angle(Rt, Rb), (1 - t) * ang, atol=1e-9)
    assert torch.equal(Reach.along(a, b, torch.ones(10, dtype=torch.float64)), b)


def test_the_coding_holds_the_damped_newton_step_of_autograds_jacobian(arm):
    seeds, x = _near_targets(arm, 6, 1)
    s, xt = torch.as_tensor(seeds), torch.as_tensor(x)
    z = torch.full((6, 1), 0.003, dtype=torch.float64)
    u, base = seeded_inputs(arm, xt, z, s)
    n = arm.n
    assert u.shape == (6, seeded_width(n))
    for i in range(6):
        # J_F at the seed by autograd of the residual (q0 fixed at the seed); its orientation rows
        # are the solver's, the tip-frame angular Jacobian: the derivative of log(R(s)^T R(q)) at s
        # (the residual's own derivative agrees with it at zero orientation error)
        J = torch.autograd.functional.jacobian(lambda q: arm.extended_residual(q, s[i], xt[i], z[i]), s[i].clone())
        R_s = arm.fk_pose(s[i])[1]
        J[3:6] = torch.autograd.functional.jacobian(lambda q: so3_log(R_s.T @ arm.fk_pose(q)[1]), s[i].clone())
        r = arm.extended_residual(s[i], s[i], xt[i], z[i])
        dq = -J.T @ torch.linalg.solve(J @ J.T + LAMBDA**2 * torch.eye(n, dtype=torch.float64), r)
        dq = dq * min(1.0, MAX_STEP / float(dq.abs().max()))
        assert torch.allclose(u[i, n:2 * n], dq, atol=1e-9)
        assert torch.allclose(base[i], s[i] + dq, atol=1e-9)
        assert torch.allclose(u[i, :n], s[i]) and torch.allclose(u[i, 2 * n:3 * n], torch.sin(s[i]))
        assert torch.allclose(u[i, 4 * n:], r, atol=1e-12)


# ---------------------------------------------------------------- the solver
def test_the_seeded_answer_is_the_constrained_optimum_measured_from_the_seed_by_slsqp(arm, ik):
    from scipy.optimize import minimize

    seeds, x = _near_targets(arm, 8, 2)
    res = ik.solve(x, seed=seeds, refine=True)
    lo, hi = (t.numpy() for t in arm.joint_limits())
    checked = 0
    for i in range(8):
        if res.status_names()[i] != "reachable":
            continue
        xi = torch.as_tensor(x[i])

        def task(q):
            return arm.task_error(torch.as_tensor(q), xi).numpy()

        opt = minimize(lambda q: 0.5 * np.sum((q - seeds[i]) ** 2), seeds[i], jac=lambda q: q - seeds[i],
                       constraints=[{"type": "eq", "fun": task}], bounds=list(zip(lo, hi)), method="SLSQP",
                       options={"ftol": 1e-14, "maxiter": 500})
        assert opt.success and np.abs(task(opt.x)).max() < 1e-8
        assert np.abs(res.q[i].numpy() - opt.x).max() < 1e-6
        checked += 1
    assert checked >= 6


def test_steps_along_a_segment_end_on_the_one_newton_solution_where_that_converges(arm, ik):
    rng = np.random.default_rng(4)
    lo, hi = (t.numpy() for t in arm.joint_limits())
    seeds = lo + 0.4 + rng.uniform(size=(12, arm.n)) * (hi - lo - 0.8)
    # targets 0.2-0.3 m and up to 40 degrees away: two to four steps of the reach
    x = Reach(0.3, math.radians(40)).sample(rng, arm.fk(torch.as_tensor(seeds)).numpy())
    d, _ = Reach.distance(arm.fk(torch.as_tensor(seeds)), torch.as_tensor(x))
    res = ik.solve(x, seed=seeds, refine=True, restarts=0)
    one = solve_extended(arm, torch.as_tensor(x), torch.as_tensor(seeds), q0=torch.as_tensor(seeds), tol=1e-10)
    routes = res.route_names()
    both = [i for i in range(12) if routes[i] == "steps" and bool(one.converged[i]) and float(d[i]) > 0.1]
    assert len(both) >= 4
    for i in both:
        assert res.steps[i] >= 2
        assert torch.allclose(res.q[i], one.q[i], atol=1e-8)


def test_every_status_says_what_holds_checked_with_pinocchio(arm, ik):
    # the whole workspace: targets anywhere the arm reaches, one seed for all (home)
    qt = uniform_postures(arm, np.random.default_rng(7), 40)
    x = arm.fk(torch.as_tensor(qt)).numpy()
    res = ik.solve(x, seed=HOME, refine=True)
    poses = _pinocchio_pose(res.q.numpy())
    R_d = code_rotation(torch.as_tensor(x)).numpy()
    seed = torch.as_tensor(HOME, dtype=torch.float64).expand(40, arm.n)
    g = arm.constraint(res.q, seed)[:, 0].numpy()
    lo, hi = (t.numpy() for t in arm.joint_limits())
    inside = ((res.q.numpy() >= lo) & (res.q.numpy() <= hi)).all(1)
    names = res.status_names()
    for i, (p, R) in enumerate(poses):
        pos = np.linalg.norm(p - x[i, :3])
        ang = np.linalg.norm(so3_log(torch.as_tensor(R_d[i].T @ R)).numpy())
        if names[i] == "reachable":
            assert inside[i] and pos < 1e-9 and ang < 1e-9 and abs(g[i]) < 1e-9
        elif names[i] == "z_not_attained":  # the pose holds inside the limits, the optimality not
            assert inside[i] and pos < 1e-9 and ang < 1e-9 and abs(g[i]) > 1e-10
    # the targets are poses of postures inside the limits: every one is reached
    assert all(n in ("reachable", "z_not_attained") for n in names)
    assert set(res.route_names()) <= set(ROUTES) - {"none"}
    assert torch.allclose(res.displacement, torch.linalg.vector_norm(res.q - seed, dim=-1))


def test_an_answer_does_not_depend_on_the_other_targets_of_the_batch(arm, ik):
    qt = uniform_postures(arm, np.random.default_rng(8), 12)
    x = arm.fk(torch.as_tensor(qt)).numpy()
    whole = ik.solve(x, seed=HOME, refine=True)
    for i in (0, 5, 11):
        alone = ik.solve(x[i], seed=HOME, refine=True)
        assert torch.equal(alone.q[0], whole.q[i]) and alone.status_names() == [whole.status_names()[i]]


def test_a_seed_outside_the_limits_or_not_finite_is_refused_naming_its_row(arm, ik):
    seeds, x = _near_targets(arm, 3, 9)
    bad = seeds.copy()
    bad[1, 3] = 0.5  # the Panda's joint 4 range is [-3.07, -0.07]
    with pytest.raises(ValueError, match="seed row 1 is outside the joint limits: joint 3"):
        ik.solve(x, seed=bad, refine=True)
    bad = seeds.copy()
    bad[2, 0] = math.nan
    with pytest.raises(ValueError, match="seed row 2 is not finite"):
        ik.solve(x, seed=bad)
    with pytest.raises(ValueError, match="or q0, not both"):
        ik.solve(x, seed=seeds, q0=seeds)
    with pytest.raises(ValueError, match="outside the joint limits"):
        check_seeds(arm, torch.as_tensor(bad[:2]) + 10.0)


def test_the_restart_table_is_inside_the_limits_and_the_same_on_every_call(arm):
    a, b = restart_postures(arm), restart_postures(arm)
    assert torch.equal(a, b) and a.shape == (1024, arm.n)
    lo, hi = arm.joint_limits()
    assert bool(((a >= lo) & (a <= hi)).all())


def test_in_domain_means_within_the_reach_of_the_seed(arm, ik):
    seeds, x = _near_targets(arm, 10, 10, reach=Reach(0.2, math.radians(40)))
    inside = ik.in_domain(x, seed=seeds)
    dp, ang = Reach.distance(arm.fk(torch.as_tensor(seeds)), torch.as_tensor(x))
    assert torch.equal(inside, (dp <= 0.1) & (ang <= math.radians(20)))
    res = ik.solve(x, seed=seeds)
    assert torch.equal(res.in_domain, inside)


def test_without_refine_far_targets_chain_the_network_along_the_steps(arm, ik):
    q = torch.as_tensor(uniform_postures(arm, np.random.default_rng(11), 4))
    x = arm.fk(q)
    seed = torch.as_tensor(HOME, dtype=torch.float64).expand(4, arm.n).contiguous()
    out = solve_seeded(ik.model, arm, x, torch.zeros(4, 1, dtype=torch.float64), seed, coding=SEEDED,
                       reach=ik.reach, refine=False, tol=1e-10, max_iter=100, static="auto", backend="auto",
                       restarts=0, net_pass=lambda m, u, s: torch.zeros(len(u), arm.n, dtype=torch.float64))
    K = ik.reach.steps(arm.fk(seed), x)
    assert torch.equal(out["steps"], torch.where(K > 1, K, 1))
    # the zero network's chained answer is the chain of damped Newton steps along the segment
    qk = seed.clone()
    for i in range(4):
        qi = seed[i:i + 1].clone()
        for k in range(1, int(K[i]) + 1):
            xk = Reach.along(arm.fk(seed[i:i + 1]), x[i:i + 1], torch.tensor([k / int(K[i])], dtype=torch.float64))
            qi = seeded_inputs(arm, xk, torch.zeros(1, 1, dtype=torch.float64), qi)[1]
        qk[i] = qi[0]
    assert torch.allclose(out["q"], qk, atol=1e-12)


# ---------------------------------------------------------------- data and config
def test_the_seeded_set_holds_the_constrained_optimum_of_targets_within_reach(tmp_path):
    from mnn_torch.data.build import build_split

    cfg = load_config(CONFIG, ["data.train_points=300", "data.test_points=50"])
    ds = build_split(cfg, "train")
    arm = make_arm(cfg.arm)
    q, seed, xz = (torch.as_tensor(a) for a in (ds.targets, ds.q0, ds.inputs))
    assert ds.meta["region"]["kind"] == "seeded" and ds.meta["q0_mode"] == "seed"
    c = ds.meta["counts"]
    assert c["kept"] == len(ds) and c["requested"] == 300
    assert c["kept"] + c["dropped_not_converged"] + c["dropped_joint_limits"] + c["dropped_branch_jump"] == 300
    F = arm.extended_residual(q, seed, xz[:, :9], xz[:, 9:])
    assert float(F.abs().max()) < 1e-9
    assert bool(arm.within_limits(seed).all()) and bool(arm.within_limits(q).all())
    dp, ang = Reach.distance(arm.fk(seed), xz[:, :9])
    assert float(dp.max()) <= 0.1 + 1e-12 and float(ang.max()) <= math.radians(20) + 1e-9
    assert np.array_equal(ds.sequence, np.arange(len(ds)))


@pytest.mark.parametrize("override, key", [
    (["data.region.reach_m=null"], "data.region.reach_m"),
    (["data.region.reach_deg=null"], "data.region.reach_deg"),
    (["data.region.reach_deg=120"], "data.region.reach_deg"),
    (["model.kind=mnn", "model.activation=sigmoid", "model.init_range=1.0"], "model.kind"),
    (["data.sequence_length=20"], "data.sequence_length"),
    (["data.region.half_size=[0.1,0.1,0.1]"], "data.region.half_size"),
])
def test_a_bad_seeded_config_names_its_key(override, key):
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        load_config(CONFIG, override)


def test_reach_keys_are_refused_outside_a_seeded_region():
    with pytest.raises(ConfigError, match=r"data\.region\.reach_m"):
        load_config("configs/panda-pose.yaml", ["data.region.reach_m=0.1"])


def test_the_status_list_is_unchanged():
    # the indices results carry keep their meaning; collision checking appended its own
    assert STATUS == ("reachable", "unreachable", "z_not_attained", "not_converged", "in_collision")
