"""URDF serial chains (mnn_torch/kinematics/chain.py): checked against pinocchio, autograd,
explicit cofactor determinants, scipy SLSQP and hand-computed values."""

import json
import math
import shutil
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
import torch

from mnn_torch.kinematics.urdf import PANDA_HOME, URDFError, panda_urdf_path, parse_urdf
from mnn_torch.kinematics.chain import SerialChain
from mnn_torch.kinematics.primary import choose_primary_joints
from mnn_cli.bench.spatial import bench_chain
from mnn_torch.kinematics.rotations import rotation_from_code, so3_log

DATA = Path(__file__).parent / "data"
MIXED = DATA / "mixed_axes.urdf"
PANDA = panda_urdf_path()
F64 = torch.float64

# (urdf, tip, base) of the chains under test: the Panda, the mixed-axes arm
# from its root, and the mixed-axes arm from an intermediate link (4 joints).
CHAINS = {
    "panda": (PANDA, "panda_link8", None),
    "mixed": (MIXED, "tool", None),
    "mixed_sub": (MIXED, "tool", "l3"),
}


def random_q(chain, count, seed=0, margin=0.0):
    gen = torch.Generator().manual_seed(seed)
    lo, hi = chain.joint_limits()
    lo = torch.where(torch.isinf(lo), torch.full_like(lo, -math.pi), lo) + margin
    hi = torch.where(torch.isinf(hi), torch.full_like(hi, math.pi), hi) - margin
    return lo + (hi - lo) * torch.rand(count, chain.n, generator=gen, dtype=F64)


def pin_setup(urdf):
    model = pin.buildModelFromUrdf(str(urdf))
    return model, model.createData()


def pin_q(model, chain, q):
    """pinocchio configuration for our chain's q (other joints at 0; continuous joints as (cos, sin))."""
    qp = pin.neutral(model)
    for name, v in zip(chain.joint_names, q):
        jm = model.joints[model.getJointId(name)]
        if jm.nq == 2:
            qp[jm.idx_q:jm.idx_q + 2] = (math.cos(v), math.sin(v))
        else:
            qp[jm.idx_q] = v
    return qp


def pin_reference(urdf, chain, q):
    """Tip pose and 6 x n geometric Jacobian in the base_link frame, by pinocchio."""
    model, data = pin_setup(urdf)
    fid = model.getFrameId(chain.model.tip_link)
    bid = model.getFrameId(chain.model.base_link)
    cols = [model.joints[model.getJointId(n)].idx_v for n in chain.joint_names]
    ps, Rs, Js, joints = [], [], [], []
    for qq in q.numpy():
        qp = pin_q(model, chain, qq)
        pin.forwardKinematics(model, data, qp)
        pin.updateFramePlacements(model, data)
        Tb, Tt = data.oMf[bid], data.oMf[fid]
        rel = Tb.inverse() * Tt
        Jw = pin.computeFrameJacobian(model, data, qp, fid, pin.LOCAL_WORLD_ALIGNED)[:, cols]
        Rb = Tb.rotation
        Js.append(np.vstack([Rb.T @ Jw[:3], Rb.T @ Jw[3:]]))
        ps.append(rel.translation.copy())
        Rs.append(rel.rotation.copy())
        joints.append([(Tb.inverse() * data.oMi[model.getJointId(n)]).translation.copy() for n in chain.joint_names])
    return np.array(ps), np.array(Rs), np.array(Js), np.array(joints)


# ------------------------------------------------------------ vs pinocchio
@pytest.mark.parametrize("name", ["panda", "mixed", "mixed_sub"])
def test_fk_pose_and_geometric_jacobian_match_pinocchio(name):
    urdf, tip, base = CHAINS[name]
    chain = SerialChain(urdf, tip, base, task="pose" if name != "mixed_sub" else "position")
    q = random_q(chain, 20, seed=1)
    p_ref, R_ref, J_ref, joints_ref = pin_reference(urdf, chain, q)
    p, R = chain.fk_pose(q)
    pj, z, p_tip, _ = chain._forward(q)
    J6 = torch.cat([chain._jv(pj, z, p_tip), z], -1).transpose(-1, -2)
    assert np.abs(p.numpy() - p_ref).max() < 1e-12
    assert np.abs(R.numpy() - R_ref).max() < 1e-12
    assert np.abs(J6.numpy() - J_ref).max() < 1e-12
    assert np.abs(chain.jacobian(q).numpy() - J_ref[:, :chain.m]).max() < 1e-12
    frames = chain.frames(q)
    assert np.abs(frames[:, 1:-1].numpy() - joints_ref).max() < 1e-12
    assert torch.equal(frames[:, -1], p) and torch.equal(frames[:, 0], torch.zeros_like(p))


def test_panda_fk_at_home_and_zero():
    chain = SerialChain(PANDA, "panda_link8")
    home = torch.tensor(PANDA_HOME, dtype=F64)
    p_ref = pin_reference(PANDA, chain, home[None])[0][0]
    assert np.abs(chain.fk(home).numpy() - p_ref).max() < 1e-12
    # At q = 0 the flange is at x = a7 = 0.088, z = d1 + d3 + d5 - d_flange (hand-computed from the DH table).
    p0 = chain.fk(torch.zeros(7, dtype=F64))
    assert torch.allclose(p0, torch.tensor([0.088, 0.0, 0.333 + 0.316 + 0.384 - 0.107], dtype=F64), atol=1e-15)


def test_panda_joint_limits_are_the_published_ones():
    chain = SerialChain(PANDA, "panda_link8")
    published = [(-2.8973, 2.8973), (-1.7628, 1.7628), (-2.8973, 2.8973), (-3.0718, -0.0698),
                 (-2.8973, 2.8973), (-0.0175, 3.7525), (-2.8973, 2.8973)]
    lo, hi = chain.joint_limits()
    assert lo.tolist() == [a for a, _ in published] and hi.tolist() == [b for _, b in published]
    assert chain.joint_names == tuple(f"panda_joint{i}" for i in range(1, 8))
    assert torch.allclose(chain.home_default(), torch.tensor([(a + b) / 2 for a, b in published], dtype=F64))
    assert bool(chain.within_limits(torch.tensor(PANDA_HOME, dtype=F64)))


def test_mixed_chain_folds_fixed_joints_and_skips_branches():
    m = parse_urdf(MIXED, "tool")
    assert m.base_link == "world" and m.joint_names == tuple(f"j{i}" for i in range(1, 8))
    assert m.lower[2] == -math.inf and m.upper[2] == math.inf  # j3 is continuous
    assert all(abs(math.hypot(*a) - 1.0) < 1e-15 for a in m.axes)  # axes normalised
    sub = parse_urdf(MIXED, "tool", base_link="l3")
    assert sub.joint_names == ("j4", "j5", "j6", "j7")


# -------------------------------------------------------------- vs autograd
@pytest.mark.parametrize("name", ["panda", "mixed"])
def test_position_jacobian_matches_autograd(name):
    urdf, tip, base = CHAINS[name]
    chain = SerialChain(urdf, tip, base)
    q = random_q(chain, 6, seed=2)
    J = chain.jacobian(q)
    J_ad = torch.stack([torch.autograd.functional.jacobian(chain.fk, qq) for qq in q])
    assert (J - J_ad).abs().max() < 1e-12


def pose_rows_autograd(chain, q, x):
    return torch.autograd.functional.jacobian(lambda qq: chain.task_error(qq, x), q)


@pytest.mark.parametrize("name,task", [("panda", "position"), ("panda", "pose"), ("mixed", "position"),
                                       ("mixed", "pose"), ("mixed_sub", "position")])
def test_extended_jacobian_matches_autograd_of_extended_residual(name, task):
    urdf, tip, base = CHAINS[name]
    chain = SerialChain(urdf, tip, base, task=task)
    q = random_q(chain, 6, seed=3)
    q0 = random_q(chain, 6, seed=4)
    x = chain.fk(q)  # zero task error: where the pose rows are exact
    z = torch.zeros(chain.r, dtype=F64)
    JF = chain.extended_jacobian(q, q0)
    ref = torch.stack([
        torch.autograd.functional.jacobian(lambda qq: chain.extended_residual(qq, q0[b], x[b], z), q[b])
        for b in range(len(q))
    ])
    assert JF.shape == (6, chain.n, chain.n)
    assert (JF - ref).abs().max() < 1e-10
    # The constraint rows are exact away from the solution too (they do not depend on x).
    g_ref = torch.stack([torch.autograd.functional.jacobian(lambda qq: chain.constraint(qq, q0[b]), q[b]) for b in range(len(q))])
    assert (JF[:, chain.m:] - g_ref).abs().max() < 1e-10


@pytest.mark.parametrize("name,task", [("panda", "pose"), ("mixed", "pose"), ("mixed_sub", "position")])
def test_cofactor_null_space_equals_explicit_determinants(name, task):
    urdf, tip, base = CHAINS[name]
    chain = SerialChain(urdf, tip, base, task=task)
    assert chain.r == 1
    q = random_q(chain, 50, seed=5)
    J = chain.jacobian(q)
    cols = range(chain.n)
    ref = torch.stack([(-1) ** i * torch.linalg.det(J[..., [j for j in cols if j != i]]) for i in cols], -1)
    assert (chain.null_space(q)[..., 0] - ref).abs().max() < 1e-13


def test_baillieul_null_space_has_identity_rows_at_secondary_joints():
    chain = SerialChain(PANDA, "panda_link8", primary_joints=(1, 2, 3))
    q = random_q(chain, 10, seed=6)
    N = chain.null_space(q)
    sec = [0, 4, 5, 6]
    assert torch.equal(N[:, sec, :], torch.eye(4, dtype=F64).expand(10, 4, 4))
    J = chain.jacobian(q)
    ref = -torch.linalg.solve(J[..., [1, 2, 3]], J[..., sec])
    assert (N[:, [1, 2, 3], :] - ref).abs().max() < 1e-12


@pytest.mark.parametrize("name,task", [("panda", "position"), ("panda", "pose"), ("mixed", "pose"), ("mixed_sub", "position")])
def test_null_space_is_orthogonal_to_jacobian(name, task):
    urdf, tip, base = CHAINS[name]
    chain = SerialChain(urdf, tip, base, task=task)
    q = random_q(chain, 200, seed=7, margin=0.05)
    J, N = chain.jacobian(q), chain.null_space(q)
    assert N.shape == (200, chain.n, chain.r)
    assert (J @ N).abs().max() < 1e-12 * max(1.0, float(N.abs().max()))


# ---------------------------------------------------------------- pose task
def rodrigues(w):
    """exp([w]x), written independently of the module (numpy)."""
    th = np.linalg.norm(w)
    K = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]]) / th
    return np.eye(3) + math.sin(th) * K + (1 - math.cos(th)) * K @ K


@pytest.mark.parametrize("angle", [1e-9, 1e-4, 0.3, 2.0, 2.5, math.pi - 1e-3, math.pi - 1e-7])
def test_so3_log_of_hand_made_rotations(angle):
    rng = np.random.default_rng(int(angle * 1e6) % 1000)
    u = rng.normal(size=3)
    u /= np.linalg.norm(u)
    w = angle * u
    got = so3_log(torch.tensor(rodrigues(w), dtype=F64)).numpy()
    assert np.abs(got - w).max() < 1e-10


def test_so3_log_at_pi_and_identity():
    u = np.array([1.0, 2.0, -2.0]) / 3.0
    got = so3_log(torch.tensor(rodrigues(math.pi * u), dtype=F64)).numpy()
    assert min(np.abs(got - math.pi * u).max(), np.abs(got + math.pi * u).max()) < 1e-12
    assert torch.equal(so3_log(torch.eye(3, dtype=F64)), torch.zeros(3, dtype=F64))


def test_pose_task_error_is_zero_at_fk_and_equals_the_rotation_error():
    chain = SerialChain(PANDA, "panda_link8", task="pose")
    q = random_q(chain, 8, seed=8)
    x = chain.fk(q)
    assert x.shape == (8, 9)
    assert chain.task_error(q, x).abs().max() < 1e-14
    # A target rotated by a known w in the tip frame and shifted by dp: error = (-dp, w).
    p, R = chain.fk_pose(q)
    w = np.array([0.3, -0.2, 0.5])
    Rd = R @ torch.tensor(rodrigues(-w), dtype=F64)
    dp = torch.tensor([0.01, -0.02, 0.03], dtype=F64)
    xd = torch.cat([p + dp, Rd[..., :, 0], Rd[..., :, 1]], -1)
    err = chain.task_error(q, xd)
    assert (err[:, :3] + dp).abs().max() < 1e-15
    assert (err[:, 3:] - torch.tensor(w, dtype=F64)).abs().max() < 1e-12


def test_rotation_from_code_is_gram_schmidt():
    c1 = torch.tensor([2.0, 0.0, 0.0], dtype=F64)
    c2 = torch.tensor([1.0, 3.0, 0.0], dtype=F64)
    assert torch.allclose(rotation_from_code(c1, c2), torch.eye(3, dtype=F64), atol=1e-15)


# --------------------------------------------------------------- smoothness
def _path(chain, steps):
    t = torch.linspace(0, 1, steps, dtype=F64)[:, None]
    home = torch.tensor(PANDA_HOME, dtype=F64)
    amp = torch.tensor([1.2, 0.5, 1.0, 0.6, 1.5, 0.8, 1.4], dtype=F64)
    return home + amp * torch.sin(2 * math.pi * t * torch.arange(1, 8, dtype=F64) / 3)


@pytest.mark.parametrize("task", ["position", "pose"])
def test_null_space_is_continuous_along_a_path_where_svd_flips(task):
    chain = SerialChain(PANDA, "panda_link8", task=task)
    q = _path(chain, 4000)
    step = float((q[1:] - q[:-1]).norm(dim=-1).max())
    N = chain.null_space(q)
    jump = (N[1:] - N[:-1]).flatten(1).norm(dim=-1)
    assert float(jump.max()) < 50 * step * float(N.abs().max())
    # no sign flip: consecutive columns keep their direction
    cos = (N[1:] * N[:-1]).sum(-2) / (N[1:].norm(dim=-2) * N[:-1].norm(dim=-2))
    assert float(cos.min()) > 0.99
    # An SVD basis of the same null spaces jumps along the same path.
    V = torch.linalg.svd(chain.jacobian(q), full_matrices=True).Vh.transpose(-1, -2)[..., chain.m:]
    svd_jump = (V[1:] - V[:-1]).flatten(1).norm(dim=-1)
    assert float(svd_jump.max()) > 0.5


# --------------------------------------------------- z = 0 is the optimum
def _newton_on_extended(chain, q, q0, x, iters=30):
    z = torch.zeros(chain.r, dtype=F64)
    for _ in range(iters):
        res = chain.extended_residual(q, q0, x, z)
        if float(res.abs().max()) < 1e-13:
            break
        q = q - torch.linalg.solve(chain.extended_jacobian(q, q0), res)
    return q, float(chain.extended_residual(q, q0, x, z).abs().max())


@pytest.mark.parametrize("task", ["position", "pose"])
def test_zero_constraint_is_the_slsqp_optimum_of_min_phi_subject_to_the_task(task):
    from scipy.optimize import minimize

    chain = SerialChain(PANDA, "panda_link8", task=task)
    q0 = torch.tensor(PANDA_HOME, dtype=F64)
    a = np.array(chain.weights)
    gen = torch.Generator().manual_seed(9)
    for _ in range(3):
        q_t = q0 + 0.3 * (2 * torch.rand(7, generator=gen, dtype=F64) - 1)
        x_d = chain.fk(q_t)

        def cons(qn):
            return chain.task_error(torch.tensor(qn, dtype=F64), x_d).numpy()

        def cons_jac(qn):
            return chain.extended_jacobian(torch.tensor(qn, dtype=F64), q0)[: chain.m].numpy()

        sol = minimize(lambda qn: 0.5 * float(np.sum(a * (qn - q0.numpy()) ** 2)), q_t.numpy(),
                       jac=lambda qn: a * (qn - q0.numpy()), method="SLSQP",
                       constraints=[{"type": "eq", "fun": cons, "jac": cons_jac}],
                       options={"ftol": 1e-15, "maxiter": 500})
        assert sol.success, sol.message
        q_s = torch.tensor(sol.x, dtype=F64)
        assert chain.task_error(q_s, x_d).abs().max() < 1e-9
        assert chain.constraint(q_s, q0).abs().max() < 1e-6
        q_n, res = _newton_on_extended(chain, q_t, q0, x_d)
        assert res < 1e-12
        assert float(chain.criterion(q_n, q0)) <= float(chain.criterion(q_s, q0)) + 1e-9
        assert (q_n - q_s).abs().max() < 1e-5


# ------------------------------------------------------------- bad URDFs
def _write(tmp_path, body, name="bad.urdf"):
    p = tmp_path / name
    p.write_text(f'<?xml version="1.0"?>\n<robot name="bad">{body}</robot>\n')
    return p


def _rev(name, parent, child, xyz="0 0 0.1", axis="0 0 1"):
    return (f'<joint name="{name}" type="revolute"><parent link="{parent}"/><child link="{child}"/>'
            f'<origin xyz="{xyz}"/><axis xyz="{axis}"/><limit lower="-1" upper="1" effort="1" velocity="1"/></joint>')


def _links(*names):
    return "".join(f'<link name="{n}"/>' for n in names)


def _assert_one_line(exc, *words):
    msg = str(exc.value)
    assert "\n" not in msg
    for w in words:
        assert w in msg, msg


def test_missing_file_is_a_one_line_error(tmp_path):
    with pytest.raises(URDFError) as e:
        SerialChain(tmp_path / "nope.urdf", "tip")
    _assert_one_line(e, "not found", "nope.urdf")
    assert isinstance(e.value, ValueError)


def test_not_xml_is_a_one_line_error(tmp_path):
    p = tmp_path / "x.urdf"
    p.write_text("<robot><link name='a'>")
    with pytest.raises(URDFError) as e:
        SerialChain(p, "a")
    _assert_one_line(e, "not valid XML")


def test_unknown_tip_link_lists_valid_names():
    with pytest.raises(URDFError) as e:
        SerialChain(PANDA, "panda_gripper")
    _assert_one_line(e, "unknown tip link 'panda_gripper'", "end links are: panda_hand", "panda_link0")


def test_unknown_base_and_tip_not_below_base(tmp_path):
    with pytest.raises(URDFError) as e:
        SerialChain(PANDA, "panda_link8", base_link="floor")
    _assert_one_line(e, "unknown base link 'floor'")
    with pytest.raises(URDFError) as e:
        SerialChain(PANDA, "panda_link3", base_link="panda_link5")
    _assert_one_line(e, "not a descendant", "panda_link5")


def test_loop_is_a_one_line_error(tmp_path):
    body = _links("a", "b", "c", "d") + _rev("j1", "a", "b") + _rev("j2", "b", "c") + _rev("j3", "c", "d") + _rev("j4", "a", "d")
    with pytest.raises(URDFError) as e:
        SerialChain(_write(tmp_path, body), "d")
    _assert_one_line(e, "link 'd' is the child of two joints", "loop")
    cyc = _links("a", "b", "c") + _rev("j1", "a", "b") + _rev("j2", "b", "c") + _rev("j3", "c", "a")
    with pytest.raises(URDFError) as e:
        SerialChain(_write(tmp_path, cyc, "cycle.urdf"), "c")
    _assert_one_line(e, "loop")


def test_no_movable_joint_is_a_one_line_error(tmp_path):
    body = _links("a", "b") + '<joint name="f" type="fixed"><parent link="a"/><child link="b"/></joint>'
    with pytest.raises(URDFError) as e:
        SerialChain(_write(tmp_path, body), "b")
    _assert_one_line(e, "no movable", "'a'", "'b'")


def test_not_redundant_is_a_one_line_error():
    with pytest.raises(URDFError) as e:
        SerialChain(MIXED, "tool", base_link="l4", task="position")  # j5, j6, j7: n = 3 = m
    _assert_one_line(e, "n=3", "m=3", "redundant")
    with pytest.raises(URDFError) as e:
        SerialChain(MIXED, "tool", base_link="l3", task="pose")  # n = 4 < 6
    _assert_one_line(e, "n=4", "m=6")


def test_prismatic_joint_is_refused(tmp_path):
    body = (_links("a", "b", "c", "d", "e") + _rev("j1", "a", "b") + _rev("j2", "b", "c") + _rev("j3", "c", "d")
            + '<joint name="slide" type="prismatic"><parent link="d"/><child link="e"/><axis xyz="1 0 0"/>'
              '<limit lower="0" upper="1" effort="1" velocity="1"/></joint>')
    with pytest.raises(URDFError) as e:
        SerialChain(_write(tmp_path, body), "e")
    _assert_one_line(e, "'slide'", "prismatic")


def test_bad_options_are_errors():
    with pytest.raises(URDFError, match="task"):
        SerialChain(PANDA, "panda_link8", task="orientation")
    with pytest.raises(URDFError, match="weights"):
        SerialChain(PANDA, "panda_link8", weights=[1.0] * 6)
    with pytest.raises(URDFError, match="weights"):
        SerialChain(PANDA, "panda_link8", weights=[1.0] * 6 + [0.0])
    with pytest.raises(URDFError, match="primary_joints"):
        SerialChain(PANDA, "panda_link8", primary_joints=(1, 1, 2))
    with pytest.raises(URDFError, match="primary_joints"):
        SerialChain(PANDA, "panda_link8", task="pose", primary_joints=(0, 1, 2, 3, 4, 5))


# ------------------------------------------------- description and misc
def test_to_dict_round_trips_and_detects_a_changed_urdf(tmp_path):
    urdf = tmp_path / "panda.urdf"
    shutil.copy(PANDA, urdf)
    chain = SerialChain(urdf, "panda_link8", weights=[1, 2, 3, 4, 5, 6, 7])
    d = json.loads(json.dumps(chain.to_dict()))
    assert d["joint_names"] == list(chain.joint_names) and d["primary_joints"] == [1, 2, 3]
    assert d["limits"][3] == [-3.0718, -0.0698]
    again = SerialChain.from_dict(d)
    q = random_q(chain, 4)
    assert torch.equal(again.extended(q, q), chain.extended(q, q))
    urdf.write_text(urdf.read_text().replace('lower="-1.7628"', 'lower="-1.7"'))
    with pytest.raises(URDFError, match="changed"):
        SerialChain.from_dict(d)
    mixed = SerialChain(MIXED, "tool", task="pose").to_dict()
    assert mixed["limits"][2] == [None, None] and mixed["primary_joints"] is None


def test_default_primary_joints_are_the_measured_best_near_the_panda_home():
    chain = SerialChain(PANDA, "panda_link8")
    best, rows = choose_primary_joints(chain, home=PANDA_HOME, spread=0.3)
    assert chain.primary_joints == best == (1, 2, 3)
    assert rows[0]["cond_max"] < 10
    assert [r for r in rows if r["joints"] == (0, 1, 2)][0]["cond_median"] > 1e10  # shoulder axes meet


def test_float32_and_extended_match_the_parts():
    chain = SerialChain(MIXED, "tool", task="pose")
    q = random_q(chain, 16, seed=10)
    q0 = chain.home_default().expand_as(q)
    F = chain.extended(q, q0)
    assert torch.equal(F[..., :9], chain.fk(q)) and torch.allclose(F[..., 9:], chain.constraint(q, q0), rtol=0, atol=1e-15)
    F32 = chain.extended(q.float(), q0.float())
    assert F32.dtype == torch.float32 and (F32.double() - F).abs().max() < 1e-4
    qg = q.clone().requires_grad_(True)
    (grad,) = torch.autograd.grad(chain.criterion(qg, q0).sum(), qg)
    assert torch.allclose(chain.criterion_grad(q, q0), grad, rtol=0, atol=1e-15)


def test_bench_chain_reports_both_chains_on_a_tiny_batch():
    out = bench_chain(batch=64, repeats=1)
    assert out["batch"] == 64 and out["ours_rows_per_s"] > 0 and out["ours_newton_step_rows_per_s"] > 0
    assert out["ours_extended_jacobian_rows_per_s"] > 0 and out["ours_jacobian_rows_per_s"] > 0
    assert out["pk_rows_per_s"] > 0 and out["pk_fk_max_diff_m"] < 1e-6


@pytest.mark.parametrize("task", ["position", "pose"])
def test_fused_residual_and_jacobian_equal_the_separate_calls(task):
    chain = SerialChain(MIXED, "tool", task=task)
    q = random_q(chain, 32, seed=11)
    q0 = random_q(chain, 32, seed=12)
    x = chain.fk(random_q(chain, 32, seed=13))
    z = torch.full((32, chain.r), 0.01, dtype=F64)
    res, JF = chain.extended_residual_and_jacobian(q, q0, x, z)
    assert torch.allclose(res, chain.extended_residual(q, q0, x, z), rtol=0, atol=1e-14)
    assert torch.equal(JF, chain.extended_jacobian(q, q0))
    xk, J = chain.fk_jacobian(q)
    assert torch.equal(xk, chain.fk(q)) and torch.equal(J, chain.jacobian(q))


def test_exactly_singular_posture_gives_zero_cofactor_and_finite_exact_jacobian():
    # Stretched arm: rank J = 2 < m = 3 at q = 0, so N = 0 exactly while dg/dq is not 0. The
    # reference is central differences of g from explicit cofactor determinants (autograd of
    # torch.linalg.det is not used: at singular matrices it returns 0 here).
    chain = SerialChain(DATA / "stretched_4dof.urdf", "tip")
    q0 = torch.tensor([0.1, 0.2, -0.3, 0.4], dtype=F64)

    def g_ref(qq):
        J = chain.jacobian(qq)
        N = torch.stack([(-1) ** i * torch.linalg.det(J[..., [j for j in range(4) if j != i]]) for i in range(4)], -1)
        return (N * chain.criterion_grad(qq, q0)).sum(-1)

    q = torch.zeros(4, dtype=F64)
    assert torch.equal(chain.null_space(q), torch.zeros(4, 1, dtype=F64))
    h, E = 1e-5, torch.eye(4, dtype=F64)
    fd = torch.stack([(g_ref(q + h * E[k]) - g_ref(q - h * E[k])) / (2 * h) for k in range(4)])
    qb = torch.stack([q, q + 0.3])
    JF = chain.extended_jacobian(qb, q0)
    assert torch.isfinite(JF).all()
    assert float(fd.abs().max()) > 0.05 and (JF[0, 3] - fd).abs().max() < 1e-8
    assert (JF[1] - chain.extended_jacobian(q + 0.3, q0)).abs().max() < 1e-15  # the regular row: the fast path


@pytest.mark.parametrize("task", ["position", "pose"])
def test_every_method_is_batch_first_for_any_leading_shape(task):
    chain = SerialChain(PANDA, "panda_link8", task=task)
    q = random_q(chain, 6, seed=14).reshape(2, 3, 7)
    q0 = torch.tensor(PANDA_HOME, dtype=F64)
    x = chain.fk(q)
    outs = {
        "fk": (x, (2, 3, chain.x_dim)),
        "jacobian": (chain.jacobian(q), (2, 3, chain.m, 7)),
        "null_space": (chain.null_space(q), (2, 3, 7, chain.r)),
        "constraint": (chain.constraint(q, q0), (2, 3, chain.r)),
        "extended": (chain.extended(q, q0), (2, 3, chain.x_dim + chain.r)),
        "task_error": (chain.task_error(q, x), (2, 3, chain.m)),
        "extended_jacobian": (chain.extended_jacobian(q, q0), (2, 3, 7, 7)),
        "frames": (chain.frames(q), (2, 3, 9, 3)),
    }
    for name, (val, shape) in outs.items():
        assert val.shape == shape, name
    # element (1, 2) alone, unbatched, gives the same values
    single = chain.extended_jacobian(q[1, 2], q0)
    assert (single - outs["extended_jacobian"][0][1, 2]).abs().max() < 1e-14
    assert (chain.extended(q[1, 2], q0) - outs["extended"][0][1, 2]).abs().max() < 1e-14


def test_panda_urdf_loads_in_mujoco_with_the_same_frames_and_limits():
    import mujoco
    model = mujoco.MjModel.from_xml_path(str(PANDA))
    data = mujoco.MjData(model)
    chain = SerialChain(PANDA, "panda_link8")
    q = random_q(chain, 3, seed=15)
    for qq in q:
        data.qpos[:] = qq.numpy()
        mujoco.mj_forward(model, data)
        # MuJoCo fuses link0 into the world and link8 into link7: bodies 1..7 are links 1..7.
        assert np.abs(data.xpos[1:8] - chain.frames(qq)[1:-1].numpy()).max() < 1e-12
    lo, hi = chain.joint_limits()
    assert np.array_equal(model.jnt_range, torch.stack([lo, hi], -1).numpy())
    assert model.body_mass.sum() > 15.0  # the Gaz et al. masses of links 1-7 (16.06 kg)


@pytest.mark.parametrize("name,task", [("panda", "pose"), ("mixed_sub", "position")])
def test_cofactor_square_lu_path_equals_the_differentiable_tall_lu_path(name, task):
    urdf, tip, base = CHAINS[name]
    chain = SerialChain(urdf, tip, base, task=task)
    q = random_q(chain, 100, seed=16)
    q0 = random_q(chain, 100, seed=17)
    N_fast = chain.null_space(q)  # no grad: the padded square LU
    qg = q.clone().requires_grad_(True)
    N_grad = chain.null_space(qg)  # requires grad: the tall LU
    assert (N_fast - N_grad.detach()).abs().max() < 1e-14
    JF_grad = chain.extended_jacobian(qg, q0).detach()
    assert (chain.extended_jacobian(q, q0) - JF_grad).abs().max() < 1e-12


def test_newton_on_the_pose_task_converges_quadratically():
    # The pose rows [J_v; R^T J_w] are exact only at zero orientation error; their error is
    # O(|e|), which keeps Newton quadratic: each residual is at most C times the previous squared.
    chain = SerialChain(PANDA, "panda_link8", task="pose")
    q0 = torch.tensor(PANDA_HOME, dtype=F64)
    gen = torch.Generator().manual_seed(18)
    q_t = q0 + 0.3 * (2 * torch.rand(64, 7, generator=gen, dtype=F64) - 1)
    x = chain.fk(q_t)
    q = q_t + 0.05 * (2 * torch.rand(64, 7, generator=gen, dtype=F64) - 1)
    z = torch.zeros(1, dtype=F64)
    norms = []
    for _ in range(6):
        res, JF = chain.extended_residual_and_jacobian(q, q0, x, z)
        norms.append(res.norm(dim=-1))
        q = q - torch.linalg.solve(JF, res[..., None])[..., 0]
    norms = torch.stack(norms)
    assert float(norms[-1].max()) < 1e-12
    big = norms[:-1] > 1e-7  # above round-off
    ratio = norms[1:][big] / norms[:-1][big] ** 2
    assert float(ratio.max()) < 100.0


@pytest.mark.parametrize("joint,words", [
    ('<joint name="j" type="revolute"><parent link="c"/><child link="d"/><axis xyz="0 0 1"/></joint>', ["'j'", "no <limit>"]),
    ('<joint name="j" type="revolute"><parent link="c"/><child link="d"/><axis xyz="0 0 0"/>'
     '<limit lower="-1" upper="1" effort="1" velocity="1"/></joint>', ["'j'", "zero axis"]),
    ('<joint name="j" type="revolute"><parent link="c"/><child link="d"/><axis xyz="0 0 1"/>'
     '<limit lower="1" upper="-1" effort="1" velocity="1"/></joint>', ["'j'", "empty range"]),
    ('<joint name="j" type="revolute"><parent link="c"/><child link="d"/><origin xyz="0 0"/>'
     '<limit lower="-1" upper="1" effort="1" velocity="1"/></joint>', ["'j'", "origin xyz", "3 numbers"]),
    ('<joint name="j" type="hinge"><parent link="c"/><child link="d"/></joint>', ["'j'", "unknown type 'hinge'"]),
    ('<joint name="j" type="revolute"><parent link="c"/><child link="zz"/></joint>', ["'j'", "'zz'", "not a <link>"]),
])
def test_malformed_joints_are_one_line_errors_naming_the_joint(tmp_path, joint, words):
    body = _links("a", "b", "c", "d") + _rev("j1", "a", "b") + _rev("j2", "b", "c") + joint
    with pytest.raises(URDFError) as e:
        SerialChain(_write(tmp_path, body), "d")
    _assert_one_line(e, *words)


def test_weights_are_checked_like_the_planar_arms():
    from mnn_torch.kinematics.planar import PlanarArm

    for bad, msg in ((["x"] * 7, r"weights\[0\] must be a number"), ([1.0] * 6 + [0.0], r"weights\[6\] must be a positive finite")):
        with pytest.raises(URDFError, match=msg):
            SerialChain(str(panda_urdf_path()), "panda_link8", weights=bad)
        with pytest.raises(ValueError, match=msg.replace("6", "3")):
            PlanarArm([1.0, 1.0, 1.0, 1.0], weights=bad[:3] + bad[-1:])
