"""Tests for mnn_torch.kinematics: the planar arm of paper section 2 (paper.md section 1).

Analytic derivatives are checked against autograd, the null-space basis (4)
against a numpy construction written from the paper's formula, and the
forward model against a pose worked out by hand.
"""

import math

import numpy as np
import pytest
import torch
from torch.func import jacrev

from mnn_torch.kinematics.planar import PlanarArm

F64 = torch.float64
NS = [3, 4, 5, 6, 7]


def _random_arm(n, seed):
    rng = np.random.default_rng(seed)
    return PlanarArm(rng.uniform(0.3, 2.0, n).tolist(), rng.uniform(0.5, 2.0, n).tolist())


def _random_q(n, count, seed, dtype=F64):
    g = torch.Generator().manual_seed(seed)
    return (torch.rand(count, n, generator=g, dtype=F64) * 2 - 1).mul(math.pi).to(dtype)


def _singular_qs(n, seed):
    """Joint vectors on the paper's singular sets: q2 = 0 or q2 = pi with the other
    joints random, and with q3..qn = 0 as well (arm stretched out / folded back:
    J has rank 1, Ja and N vanish or lose rank)."""
    q = _random_q(n, 8, seed)
    q[0:4, 1] = 0.0
    q[4:8, 1] = math.pi
    q[2:4, 2:] = 0.0
    q[6:8, 2:] = 0.0
    return q


def _np_jacobian(lengths, q):
    """J from the column formula J[:, j] = (-sum_{i>=j} l_i sin th_i, sum_{i>=j} l_i cos th_i), loops."""
    n = len(lengths)
    th = np.cumsum(q)
    J = np.zeros((2, n))
    for j in range(n):
        for i in range(j, n):
            J[0, j] -= lengths[i] * math.sin(th[i])
            J[1, j] += lengths[i] * math.cos(th[i])
    return J


# ----------------------------------------------------------------- derivatives
@pytest.mark.parametrize("n", NS)
def test_jacobian_matches_autograd_of_fk(n):
    arm = _random_arm(n, seed=n)
    for q in _random_q(n, 8, seed=100 + n):
        want = jacrev(arm.fk)(q)
        got = arm.jacobian(q)
        torch.testing.assert_close(got, want, rtol=0, atol=1e-10)


@pytest.mark.parametrize("n", NS)
def test_extended_jacobian_matches_autograd_of_extended(n):
    arm = _random_arm(n, seed=10 + n)
    qs = torch.cat([_random_q(n, 8, seed=200 + n), _singular_qs(n, seed=300 + n)], 0)
    q0s = _random_q(n, qs.shape[0], seed=400 + n)
    for q, q0 in zip(qs, q0s):
        want = jacrev(lambda t: arm.extended(t, q0))(q)
        got = arm.extended_jacobian(q, q0)
        torch.testing.assert_close(got, want, rtol=0, atol=1e-10)


def test_extended_jacobian_batched_matches_per_sample():
    arm = _random_arm(5, seed=3)
    q = _random_q(5, 12, seed=4).reshape(3, 4, 5)
    q0 = _random_q(5, 12, seed=5).reshape(3, 4, 5)
    got = arm.extended_jacobian(q, q0)
    assert got.shape == (3, 4, 5, 5)
    for i in range(3):
        for j in range(4):
            want = jacrev(lambda t: arm.extended(t, q0[i, j]))(q[i, j])
            torch.testing.assert_close(got[i, j], want, rtol=0, atol=1e-10)


# ----------------------------------------------------------------- null space
@pytest.mark.parametrize("n", NS)
def test_null_space_is_annihilated_by_jacobian_including_singular_q(n):
    arm = _random_arm(n, seed=20 + n)
    q = torch.cat([_random_q(n, 32, seed=500 + n), _singular_qs(n, seed=600 + n)], 0)
    N = arm.null_space(q)
    assert N.shape == (q.shape[0], n, n - 2)
    assert torch.isfinite(N).all()
    JN = arm.jacobian(q) @ N
    assert JN.abs().max().item() <= 1e-12


@pytest.mark.parametrize("n", NS)
def test_null_space_has_full_rank_where_ja_is_regular(n):
    arm = _random_arm(n, seed=30 + n)
    q = _random_q(n, 32, seed=700 + n)
    det = arm.det_ja(q)
    regular = det.abs() > 1e-3
    assert regular.sum() > 20
    rank = torch.linalg.matrix_rank(arm.null_space(q[regular]))
    assert (rank == n - 2).all()


def test_null_space_of_n3_equals_adjugate_formula_computed_with_numpy():
    lengths = [2.0, 1.0, 0.5]
    arm = PlanarArm(lengths)
    for q in np.concatenate([np.random.default_rng(1).uniform(-np.pi, np.pi, (10, 3)),
                             [[0.4, 0.0, 0.3], [0.4, np.pi, -1.0], [1.0, 0.0, 0.0]]]):
        J = _np_jacobian(lengths, q)
        Ja, Jb = J[:, :2], J[:, 2:]
        (a, b), (c, d) = Ja
        adj = np.array([[d, -b], [-c, a]])
        det = a * d - b * c
        want = np.concatenate([adj @ Jb, -det * np.eye(1)], 0)
        got = arm.null_space(torch.tensor(q)).numpy()
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)


def test_det_ja_of_n3_equals_paper_formula():
    l1, l2, l3 = 2.0, 1.0, 0.5
    arm = PlanarArm([l1, l2, l3])
    q = _random_q(3, 50, seed=7)
    want = l1 * l2 * torch.sin(q[:, 1]) + l1 * l3 * torch.sin(q[:, 1] + q[:, 2])
    torch.testing.assert_close(arm.det_ja(q), want, rtol=0, atol=1e-12)


@pytest.mark.parametrize("n", NS)
def test_det_ja_equals_determinant_of_first_two_jacobian_columns(n):
    arm = _random_arm(n, seed=40 + n)
    q = _random_q(n, 20, seed=800 + n)
    want = torch.linalg.det(arm.jacobian(q)[..., :2])
    torch.testing.assert_close(arm.det_ja(q), want, rtol=0, atol=1e-12)


@pytest.mark.parametrize("n", NS)
def test_jacobian_has_rank_one_at_stretched_and_folded_postures(n):
    arm = _random_arm(n, seed=80 + n)
    q = _singular_qs(n, seed=1500 + n)[[2, 3, 6, 7]]
    sv = torch.linalg.svdvals(arm.jacobian(q))
    assert sv[:, 1].max().item() <= 1e-12
    assert arm.det_ja(q).abs().max().item() <= 1e-12


def test_det_ja_vanishes_at_q2_zero_and_pi_for_n3():
    arm = PlanarArm([2.0, 1.0, 0.5])
    q = torch.tensor([[0.3, 0.0, 0.0], [1.1, math.pi, 0.0], [-2.0, 0.0, math.pi]], dtype=F64)
    assert arm.det_ja(q).abs().max().item() <= 1e-12


# ------------------------------------------------------------ hand-computed pose
def test_hand_computed_pose_fk_joints_jacobian_and_null_space():
    # l = (2, 1, 0.5), q = (pi/2, -pi/2, 0): th = (pi/2, 0, 0); link 1 points up, links 2, 3 along +x.
    arm = PlanarArm([2.0, 1.0, 0.5])
    q = torch.tensor([math.pi / 2, -math.pi / 2, 0.0], dtype=F64)
    torch.testing.assert_close(arm.fk(q), torch.tensor([1.5, 2.0], dtype=F64), rtol=0, atol=1e-15)
    joints = torch.tensor([[0, 0], [0, 2], [1, 2], [1.5, 2]], dtype=F64)
    torch.testing.assert_close(arm.joint_positions(q), joints, rtol=0, atol=1e-15)
    # J[:, j] = (-S_j, C_j): S = (2, 0, 0), C = (1.5, 1.5, 0.5)
    J = torch.tensor([[-2.0, 0.0, 0.0], [1.5, 1.5, 0.5]], dtype=F64)
    torch.testing.assert_close(arm.jacobian(q), J, rtol=0, atol=1e-15)
    # det(Ja) = -2 * 1.5 - 0 * 1.5 = -3; adj(Ja) = [[1.5, 0], [-1.5, -2]]; adj(Ja) Jb = (0, -1)
    assert arm.det_ja(q).item() == pytest.approx(-3.0, abs=1e-15)
    torch.testing.assert_close(arm.null_space(q), torch.tensor([[0.0], [-1.0], [3.0]], dtype=F64),
                               rtol=0, atol=1e-15)


@pytest.mark.parametrize(
    "weights, phi, g",
    [
        # a l = (2, 1, 0.5); dphi = (pi, -pi/2, 0); g = N^T dphi = (0, -1, 3) . dphi = pi/2
        (None, 3 * math.pi**2 / 8, math.pi / 2),
        # a l = (2, 2, 1.5); dphi = (pi, -pi, 0); phi = (2 + 2) (pi/2)^2 / 2; g = pi
        ([1.0, 2.0, 3.0], math.pi**2 / 2, math.pi),
    ],
)
def test_criterion_and_constraint_at_hand_computed_pose(weights, phi, g):
    arm = PlanarArm([2.0, 1.0, 0.5], weights)
    q = torch.tensor([math.pi / 2, -math.pi / 2, 0.0], dtype=F64)
    q0 = torch.zeros(3, dtype=F64)
    assert arm.criterion(q, q0).item() == pytest.approx(phi, abs=1e-14)
    assert arm.constraint(q, q0).shape == (1,)
    assert arm.constraint(q, q0).item() == pytest.approx(g, abs=1e-14)
    torch.testing.assert_close(arm.extended(q, q0), torch.tensor([1.5, 2.0, g], dtype=F64),
                               rtol=0, atol=1e-14)


@pytest.mark.parametrize("n", NS)
def test_criterion_grad_and_constraint_match_numpy_and_autograd(n):
    arm = _random_arm(n, seed=50 + n)
    q = _random_q(n, 10, seed=900 + n)
    q0 = _random_q(n, 10, seed=1000 + n)
    al = np.array(arm.weights) * np.array(arm.lengths)
    dq = (q - q0).numpy()
    np.testing.assert_allclose(arm.criterion(q, q0).numpy(), 0.5 * (al * dq**2).sum(-1), rtol=1e-14)
    for i in range(q.shape[0]):
        grad = jacrev(lambda t: arm.criterion(t, q0[i]))(q[i])
        torch.testing.assert_close(arm.criterion_grad(q[i], q0[i]), grad, rtol=0, atol=1e-12)
        N = arm.null_space(q[i]).numpy()
        np.testing.assert_allclose(arm.constraint(q[i], q0[i]).numpy(), N.T @ (al * dq[i]),
                                   rtol=0, atol=1e-12)


def test_constraint_is_the_slope_of_phi_along_the_null_space_and_zero_at_its_minimum():
    """g = N^T dphi/dq is the derivative of phi along each null-space column,
    d/ds phi(q + s N_j) at s = 0 (checked by central differences of phi,
    with no gradient formula), and vanishes where phi is minimal on the
    self-motion manifold: at q = q0, and at the optimum scipy finds."""
    arm = _random_arm(5, seed=9)
    q = _random_q(5, 10, seed=11)
    q0 = _random_q(5, 10, seed=12)
    g = arm.constraint(q, q0)
    N = arm.null_space(q)
    h = 1e-6
    for j in range(N.shape[-1]):
        step = h * N[..., :, j]
        slope = (arm.criterion(q + step, q0) - arm.criterion(q - step, q0)) / (2 * h)
        torch.testing.assert_close(g[..., j], slope, rtol=1e-6, atol=1e-7)
    assert float(g.abs().min()) > 1e-6  # away from the optimum the slope is not zero
    assert arm.constraint(q, q).abs().max().item() == 0.0
    # min phi subject to f(q) = x, by SLSQP, satisfies g = 0
    import scipy.optimize

    arm3 = PlanarArm([2.0, 1.0, 0.5])
    q_ref = torch.tensor([0.3, 1.2, 0.8], dtype=torch.float64)
    x = arm3.fk(torch.tensor([0.6, 0.9, 0.4], dtype=torch.float64)).numpy()
    phi = lambda v: float(arm3.criterion(torch.tensor(v), q_ref))  # noqa: E731
    fk_gap = lambda v: arm3.fk(torch.tensor(v)).numpy() - x  # noqa: E731
    opt = scipy.optimize.minimize(phi, [0.6, 0.9, 0.4], constraints=[{"type": "eq", "fun": fk_gap}],
                                  method="SLSQP", options={"ftol": 1e-14, "maxiter": 500})
    assert opt.success
    assert abs(float(arm3.constraint(torch.tensor(opt.x), q_ref))) < 1e-5


# ------------------------------------------------------------------- workspace
@pytest.mark.parametrize(
    "lengths, reach",
    [((2.0, 0.5, 0.5), (1.0, 3.0)), ((1.0, 1.0, 1.0), (0.0, 3.0)), ((2.0, 1.0, 0.5), (0.5, 3.5)),
     ((0.5, 3.0, 1.0, 0.5), (1.0, 5.0))],
)
def test_reach_is_the_annulus_of_the_arm(lengths, reach):
    arm = PlanarArm(list(lengths))
    assert arm.reach() == pytest.approx(reach, abs=1e-15)


def test_reach_bounds_fk_over_random_postures_and_is_attained():
    arm = PlanarArm([2.0, 0.5, 0.5])
    q = _random_q(3, 20000, seed=12)
    rad = torch.linalg.vector_norm(arm.fk(q), dim=-1)
    r_min, r_max = arm.reach()
    assert rad.min().item() >= r_min - 1e-12 and rad.max().item() <= r_max + 1e-12
    straight = torch.tensor([0.3, 0.0, 0.0], dtype=F64)
    folded = torch.tensor([0.3, math.pi, 0.0], dtype=F64)
    assert torch.linalg.vector_norm(arm.fk(straight)).item() == pytest.approx(r_max, abs=1e-14)
    assert torch.linalg.vector_norm(arm.fk(folded)).item() == pytest.approx(r_min, abs=1e-14)


def test_boundary_distance_is_signed_distance_to_annulus():
    arm = PlanarArm([2.0, 0.5, 0.5])  # annulus [1, 3]
    x = torch.tensor([[2.0, 0.0], [0.0, 2.5], [4.0, 0.0], [0.5, 0.0], [0.0, 0.0]], dtype=F64)
    torch.testing.assert_close(arm.boundary_distance(x), torch.tensor([1.0, 0.5, -1.0, -0.5, -1.0], dtype=F64))


# ------------------------------------------------------------- invalid inputs
@pytest.mark.parametrize(
    "lengths, weights, fragment",
    [
        ([1.0, 1.0], None, "n=2"),
        ([1.0], None, "n=1"),
        ([1.0, 0.0, 1.0], None, "lengths[1]"),
        ([1.0, 1.0, -0.5], None, "lengths[2]"),
        ([float("nan"), 1.0, 1.0], None, "lengths[0]"),
        ([1.0, float("inf"), 1.0], None, "lengths[1]"),
        ([1.0, "abc", 1.0], None, "lengths[1]"),
        ([1.0, 1.0, 1.0], [1.0, 1.0], "got 2"),
        ([1.0, 1.0, 1.0], [1.0, 1.0, 1.0, 1.0], "got 4"),
        ([1.0, 1.0, 1.0], [1.0, 0.0, 1.0], "weights[1]"),
        ([1.0, 1.0, 1.0], [1.0, 1.0, -2.0], "weights[2]"),
        ([1.0, 1.0, 1.0], [float("nan"), 1.0, 1.0], "weights[0]"),
        ([1.0, 1.0, 1.0], [1.0, float("-inf"), 1.0], "weights[1]"),
        ("123", None, "lengths"),
        (3.0, None, "lengths"),
    ],
)
def test_invalid_arm_raises_value_error_naming_the_bad_value(lengths, weights, fragment):
    with pytest.raises(ValueError) as e:
        PlanarArm(lengths, weights)
    assert fragment in str(e.value)


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), 0.0, -1.0])
def test_invalid_length_message_shows_the_value(bad):
    with pytest.raises(ValueError, match=r"lengths\[2\].*" + repr(bad).replace("(", r"\(")):
        PlanarArm([1.0, 1.0, bad])


@pytest.mark.parametrize("method", ["fk", "jacobian", "null_space", "det_ja", "joint_positions"])
@pytest.mark.parametrize("shape", [(4,), (5, 2), (2,), ()])
def test_q_of_wrong_last_dimension_raises_value_error(method, shape):
    arm = PlanarArm([1.0, 1.0, 1.0])
    with pytest.raises(ValueError, match=r"\(\.\.\., 3\)"):
        getattr(arm, method)(torch.zeros(shape, dtype=F64))


@pytest.mark.parametrize("method", ["criterion", "constraint", "extended", "extended_jacobian"])
def test_q0_of_wrong_last_dimension_raises_value_error_naming_q0(method):
    arm = PlanarArm([1.0, 1.0, 1.0])
    with pytest.raises(ValueError, match="q0"):
        getattr(arm, method)(torch.zeros(3, dtype=F64), torch.zeros(4, dtype=F64))


def test_integer_or_non_tensor_q_raises_value_error():
    arm = PlanarArm([1.0, 1.0, 1.0])
    with pytest.raises(ValueError, match="floating"):
        arm.fk(torch.zeros(3, dtype=torch.long))
    with pytest.raises(ValueError, match="torch.Tensor"):
        arm.fk([0.0, 0.0, 0.0])


# -------------------------------------------------------- dtypes and batching
@pytest.mark.parametrize("n", [3, 6])
def test_float32_matches_float64_and_keeps_dtype(n):
    arm = _random_arm(n, seed=60 + n)
    q64 = _random_q(n, 50, seed=1100 + n)
    q064 = _random_q(n, 50, seed=1200 + n)
    q32, q032 = q64.float(), q064.float()
    pairs = [
        (arm.fk(q32), arm.fk(q64)),
        (arm.jacobian(q32), arm.jacobian(q64)),
        (arm.null_space(q32), arm.null_space(q64)),
        (arm.det_ja(q32), arm.det_ja(q64)),
        (arm.criterion(q32, q032), arm.criterion(q64, q064)),
        (arm.constraint(q32, q032), arm.constraint(q64, q064)),
        (arm.extended(q32, q032), arm.extended(q64, q064)),
        (arm.extended_jacobian(q32, q032), arm.extended_jacobian(q64, q064)),
    ]
    for got, want in pairs:
        assert got.dtype == torch.float32
        scale = max(1.0, want.abs().max().item())
        assert (got.double() - want).abs().max().item() <= 1e-5 * scale


@pytest.mark.parametrize("n", [3, 5])
def test_batch_shapes_with_several_leading_dims_match_flat_results(n):
    arm = _random_arm(n, seed=70 + n)
    lead = (2, 3, 4)
    q = _random_q(n, 24, seed=1300 + n).reshape(*lead, n)
    q0 = _random_q(n, 24, seed=1400 + n).reshape(*lead, n)
    r = n - 2
    expect = {
        "fk": (arm.fk(q), (*lead, 2)),
        "joint_positions": (arm.joint_positions(q), (*lead, n + 1, 2)),
        "jacobian": (arm.jacobian(q), (*lead, 2, n)),
        "null_space": (arm.null_space(q), (*lead, n, r)),
        "det_ja": (arm.det_ja(q), lead),
        "criterion": (arm.criterion(q, q0), lead),
        "criterion_grad": (arm.criterion_grad(q, q0), (*lead, n)),
        "constraint": (arm.constraint(q, q0), (*lead, r)),
        "extended": (arm.extended(q, q0), (*lead, n)),
        "extended_jacobian": (arm.extended_jacobian(q, q0), (*lead, n, n)),
    }
    qf, q0f = q.reshape(-1, n), q0.reshape(-1, n)
    for name, (got, shape) in expect.items():
        assert got.shape == shape, name
        fn = getattr(arm, name)
        takes_q0 = name in ("criterion", "criterion_grad", "constraint", "extended", "extended_jacobian")
        for k in (0, 7, 23):
            want = fn(qf[k], q0f[k]) if takes_q0 else fn(qf[k])
            torch.testing.assert_close(got.reshape(24, *got.shape[3:])[k], want, rtol=0, atol=1e-13)


def test_gradients_flow_through_extended_model():
    arm = PlanarArm([2.0, 1.0, 0.5])
    q = torch.tensor([0.3, 1.2, 0.8], dtype=F64, requires_grad=True)
    q0 = torch.zeros(3, dtype=F64)
    arm.extended(q, q0).sum().backward()
    want = arm.extended_jacobian(q.detach(), q0).sum(0)
    torch.testing.assert_close(q.grad, want, rtol=0, atol=1e-12)
