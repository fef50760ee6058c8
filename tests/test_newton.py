"""Tests for mnn_torch.solve.newton: the extended-Jacobian Newton solver of F(q) = (x, z)
(paper eq. (2)) checked against scipy's SLSQP on the constrained problem it
encodes, and the rate laws of eq. (1) against their defining equations.
"""

import math

import numpy as np
import pytest
import scipy.optimize
import torch

from mnn_torch.kinematics.planar import PlanarArm
from mnn_torch.solve.rates import dls_rate, pinv_rate
from mnn_torch.solve.newton import nearest_reachable, solve_extended, solve_sequences

import reference_numpy as ref

F64 = torch.float64
ARM = PlanarArm([2.0, 1.0, 0.5])  # the paper's E1 arm
ARM_E3 = PlanarArm([2.0, 0.5, 0.5])  # the paper's E3 arm: annulus [1, 3]
HOME = torch.tensor([0.3, 1.2, 0.8], dtype=F64)  # f(HOME) ~ (1.65, 1.96)


def T(a):
    return torch.as_tensor(a, dtype=F64)


def _slsqp(arm, x, q_s):
    """min phi(q) = 1/2 sum a_i l_i (q_i - q_s_i)^2  s.t.  f(q) = x, from q_s (q0 = q_s)."""
    al = np.array(arm.weights) * np.array(arm.lengths)
    res = scipy.optimize.minimize(
        lambda q: 0.5 * np.sum(al * (q - q_s) ** 2),
        q_s,
        jac=lambda q: al * (q - q_s),
        method="SLSQP",
        constraints={
            "type": "eq",
            "fun": lambda q: arm.fk(T(q)).numpy() - x,
            "jac": lambda q: arm.jacobian(T(q)).numpy(),
        },
        options={"ftol": 1e-15, "maxiter": 500},
    )
    assert res.success, res.message
    return res.x


# -------------------------------------------------------------- solve_extended
@pytest.mark.parametrize("x", [(1.5, 1.8), (2.0, 1.5), (1.0, 2.2), (2.5, 0.8), (0.5, 1.0), (3.0, 1.0), (0.3, 3.2)])
def test_slsqp_optimum_satisfies_constraint_and_solver_finds_it(x):
    x = np.array(x)
    q_s = HOME.numpy()
    q_star = _slsqp(ARM, x, q_s)
    # The optimum of phi on the self-motion manifold is where g = N^T dphi/dq = 0 (eq. 6).
    assert abs(ARM.constraint(T(q_star), HOME).item()) <= 1e-5
    sol = solve_extended(ARM, T(x), q_init=HOME, q0=HOME)
    assert bool(sol.converged)
    assert sol.residual.item() <= 1e-9
    np.testing.assert_allclose(sol.q.numpy(), q_star, rtol=0, atol=1e-5)


def test_solver_result_residual_is_the_true_residual():
    g = torch.Generator().manual_seed(0)
    x = torch.rand(20, 2, generator=g, dtype=F64) * 2.0 + 0.4
    z = 0.1 * torch.randn(20, 1, generator=g, dtype=F64)
    sol = solve_extended(ARM, x, HOME, z=z)
    true = torch.linalg.vector_norm(ARM.extended(sol.q, HOME) - torch.cat([x, z], -1), dim=-1)
    torch.testing.assert_close(sol.residual, true, rtol=0, atol=1e-15)
    assert torch.equal(sol.converged, sol.residual <= 1e-10)


def test_nonzero_z_solutions_satisfy_extended_model():
    g = torch.Generator().manual_seed(1)
    x = torch.rand(24, 2, generator=g, dtype=F64) * 2.2 + 0.3
    z = (torch.rand(24, 1, generator=g, dtype=F64) - 0.5) * 0.4
    q0 = HOME + 0.3 * torch.randn(24, 3, generator=g, dtype=F64)
    sol = solve_extended(ARM, x, HOME, q0=q0, z=z)
    assert sol.converged.all()
    torch.testing.assert_close(ARM.extended(sol.q, q0), torch.cat([x, z], -1), rtol=0, atol=1e-9)
    # and z != 0 really is a different point of the self-motion manifold than z = 0
    sol0 = solve_extended(ARM, x, HOME, q0=q0)
    assert ((sol.q - sol0.q).abs().amax(-1) > 1e-6).all()


@pytest.mark.parametrize("n", [4, 5])
def test_solver_converges_on_longer_arms(n):
    arm = PlanarArm([1.0] * n, [1.0 + 0.1 * i for i in range(n)])
    home = torch.linspace(0.3, 0.6, n, dtype=F64)
    x = arm.fk(home) + torch.tensor([[0.2, -0.1], [-0.3, 0.2], [0.1, 0.1]], dtype=F64)
    z = torch.tensor([[0.0] * (n - 2), [0.05] * (n - 2), [-0.05] * (n - 2)], dtype=F64)
    sol = solve_extended(arm, x, home, z=z)
    assert sol.converged.all()
    torch.testing.assert_close(arm.extended(sol.q, home), torch.cat([x, z], -1), rtol=0, atol=1e-9)


def test_batch_solve_agrees_with_one_at_a_time():
    g = torch.Generator().manual_seed(2)
    x = torch.rand(16, 2, generator=g, dtype=F64) * 2.4 + 0.3
    q_init = HOME + 0.2 * torch.randn(16, 3, generator=g, dtype=F64)
    z = 0.1 * torch.randn(16, 1, generator=g, dtype=F64)
    x[3] = torch.tensor([3.0, 3.0])  # one unreachable target in the batch must not disturb the others
    batch = solve_extended(ARM, x, q_init, z=z)
    for i in range(16):
        one = solve_extended(ARM, x[i], q_init[i], z=z[i])
        assert batch.converged[i].item() == one.converged.item()
        if one.converged:
            torch.testing.assert_close(batch.q[i], one.q, rtol=0, atol=1e-12)
            assert batch.iterations[i].item() == one.iterations.item()
        else:  # the unreachable target: both stall at the same closest point, up to round-off
            assert batch.residual[i].item() == pytest.approx(one.residual.item(), abs=1e-9)
            torch.testing.assert_close(batch.q[i], one.q, rtol=0, atol=1e-6)
    assert not batch.converged[3] and batch.converged.sum() == 15


@pytest.mark.parametrize(
    "arm, x",
    [
        (ARM, (3.6, 0.0)),  # |x| > sum l = 3.5
        (ARM, (2.5, 2.7)),
        (ARM_E3, (0.3, 0.3)),  # |x| < r_min = 1
        (ARM_E3, (0.0, 0.0)),
    ],
)
def test_unreachable_target_is_reported_not_converged_without_nan(arm, x):
    sol = solve_extended(arm, T(x), HOME)
    assert not bool(sol.converged)
    assert torch.isfinite(sol.q).all()
    assert math.isfinite(sol.residual.item())
    # no configuration can be closer to x than the annulus is
    r_min, r_max = arm.reach()
    rad = math.hypot(*x)
    gap = max(rad - r_max, r_min - rad)
    assert sol.residual.item() >= gap - 1e-12 > 0
    # the reported residual is the actual one at the returned q
    true = torch.linalg.vector_norm(arm.extended(sol.q, HOME) - torch.cat([T(x), torch.zeros(1, dtype=F64)]))
    assert sol.residual.item() == pytest.approx(true.item(), abs=1e-15)


@pytest.mark.parametrize(
    "arm, x",
    [
        (ARM, (3.5, 0.0)),  # outer boundary: q2 = q3 = 0
        (ARM, (3.5 / math.sqrt(2), 3.5 / math.sqrt(2))),
        (ARM_E3, (3 / math.sqrt(2), 3 / math.sqrt(2))),
        (ARM_E3, (1 / math.sqrt(2), 1 / math.sqrt(2))),  # inner boundary: q2 = pi (paper's X1 start area)
    ],
)
def test_target_at_exact_singularity_gives_finite_result(arm, x):
    sol = solve_extended(arm, T(x), HOME)
    assert torch.isfinite(sol.q).all() and torch.isfinite(sol.residual).all()
    # the reported residual is |F(q) - (x, 0)| recomputed in plain numpy
    F = ref.extended(arm.lengths, arm.weights, sol.q.numpy(), HOME.numpy())
    assert sol.residual.item() == pytest.approx(np.linalg.norm(F - np.array([*x, 0.0])), rel=1e-9, abs=1e-15)
    # it gets to the boundary point: f(q) = x to well within the distance to any other reachable point
    assert torch.linalg.vector_norm(arm.fk(sol.q) - T(x)).item() <= 1e-6
    # and to the one posture that reaches it, known in closed form: the arm
    # stretched (q2 = q3 = 0) on the outer boundary, folded back (q2 = pi,
    # q3 = 0) on the inner one, pointing along x
    r = math.hypot(*x)
    folded = r < sum(arm.lengths) - 1e-9
    want = np.array([math.atan2(x[1], x[0]), math.pi if folded else 0.0, 0.0])
    got = sol.q.numpy()
    wrap = lambda a: (a + math.pi) % (2 * math.pi) - math.pi  # noqa: E731
    np.testing.assert_allclose(wrap(got - want), 0.0, atol=2e-3)


def test_solver_starting_at_singular_posture_gives_finite_result():
    q_init = torch.tensor([[0.5, 0.0, 0.0], [0.5, math.pi, 0.0]], dtype=F64)
    sol = solve_extended(ARM, T([[2.0, 1.0], [1.0, 2.0]]), q_init)
    assert torch.isfinite(sol.q).all() and torch.isfinite(sol.residual).all()


def test_nan_target_is_not_converged_and_leaves_the_rest_of_the_batch_alone():
    x = T([[1.5, 1.5], [float("nan"), 1.0], [2.0, 0.5]])
    sol = solve_extended(ARM, x, HOME)
    assert sol.converged.tolist() == [True, False, True]
    assert torch.isfinite(sol.q).all()
    ref = solve_extended(ARM, x[[0, 2]], HOME)
    torch.testing.assert_close(sol.q[[0, 2]], ref.q, rtol=0, atol=1e-12)


def test_float32_solve_with_float32_tolerance_matches_float64():
    x = T([[1.5, 1.5], [2.0, 0.5], [0.7, 2.0]])
    s64 = solve_extended(ARM, x, HOME)
    s32 = solve_extended(ARM, x.float(), HOME.float(), tol=1e-5)
    assert s32.q.dtype == torch.float32 and s32.converged.all()
    torch.testing.assert_close(s32.q.double(), s64.q, rtol=0, atol=1e-4)


def test_solver_rejects_bad_target_shapes():
    with pytest.raises(ValueError, match=r"x must have shape"):
        solve_extended(ARM, T([1.0, 1.0, 1.0]), HOME)
    with pytest.raises(ValueError, match=r"z must have shape"):
        solve_extended(ARM, T([1.0, 1.0]), HOME, z=T([0.0, 0.0]))


def test_solver_steps_are_clipped_to_max_step():
    # one iteration from HOME toward a far target moves no joint more than max_step
    sol = solve_extended(ARM, T([0.2, -2.0]), HOME, max_iter=1, max_step=0.1)
    assert (sol.q - HOME).abs().max().item() <= 0.1 + 1e-15


# ------------------------------------------------------------- solve_sequences
def _line(a, b, k):
    t = torch.linspace(0, 1, k, dtype=F64)[:, None]
    return T(a) + t * (T(b) - T(a))


def test_solve_sequences_keeps_one_branch_and_drops_unsolvable_points():
    p1 = _line([2.5, 0.5], [0.5, 2.5], 30)
    p2 = _line([1.0, 1.2], [2.2, 1.8], 30)
    p2[10] = T([3.0, 3.0])  # out of reach
    p2[11] = T([0.1, 0.0])  # inside r_min = 0.5
    x = torch.stack([p1, p2])
    z = torch.zeros(2, 30, 1, dtype=F64)
    z[1] = 0.05
    max_step = 0.75
    out = solve_sequences(ARM, x, z, HOME, q0_mode="previous", max_joint_step=max_step)
    assert out.q.shape == (2, 30, 3) and out.kept.shape == (2, 30)
    assert not out.kept[1, 10] and not out.kept[1, 11]
    assert not out.converged_mask[1, 10] and not out.converged_mask[1, 11]
    assert out.kept.sum() == 58
    assert (out.kept <= out.converged_mask).all()
    for s in range(2):
        kq = out.q[s][out.kept[s]]
        assert (kq[1:] - kq[:-1]).abs().max().item() <= max_step
        # every kept point solves F(q; q0) = (x, z) with q0 = the previous kept solution (home first)
        kept_idx = torch.nonzero(out.kept[s])[:, 0]
        prev = torch.cat([HOME[None], kq[:-1]])
        torch.testing.assert_close(out.q0[s, kept_idx], prev, rtol=0, atol=0)
        F = ARM.extended(kq, prev)
        torch.testing.assert_close(F, torch.cat([x[s, kept_idx], z[s, kept_idx]], -1), rtol=0, atol=1e-9)
    # the point after the gap is warm-started from the last kept one, so the branch continues
    assert (out.q[1, 12] - out.q[1, 9]).abs().max().item() <= max_step


def test_solve_sequences_drops_converged_points_that_jump_branch():
    x = _line([1.5, 1.5], [1.8, 1.2], 6)[None]
    z = torch.zeros(1, 6, 1, dtype=F64)
    out = solve_sequences(ARM, x, z, HOME, max_joint_step=1e-4)
    assert out.converged_mask.all()
    # the first point is exempt (it starts from home); every later one moves > 1e-4 rad
    assert out.kept[0].tolist() == [True, False, False, False, False, False]


def test_solve_sequences_fixed_mode_uses_home_as_q0():
    x = _line([2.0, 0.6], [0.8, 2.0], 12)[None]
    z = torch.zeros(1, 12, 1, dtype=F64)
    out = solve_sequences(ARM, x, z, HOME, q0_mode="fixed")
    assert out.kept.all()
    torch.testing.assert_close(out.q0[0], HOME.expand(12, 3), rtol=0, atol=0)
    torch.testing.assert_close(ARM.extended(out.q[0], HOME), torch.cat([x[0], z[0]], -1), rtol=0, atol=1e-9)


def test_solve_sequences_matches_point_by_point_solve():
    x = _line([2.0, 0.6], [0.8, 2.0], 8)[None]
    z = torch.full((1, 8, 1), 0.03, dtype=F64)
    out = solve_sequences(ARM, x, z, HOME)
    last = HOME
    for k in range(8):
        one = solve_extended(ARM, x[0, k], last, q0=last, z=z[0, k])
        torch.testing.assert_close(out.q[0, k], one.q, rtol=0, atol=1e-12)
        last = one.q


def test_solve_sequences_reports_progress_and_rejects_bad_mode():
    calls = []
    x = _line([2.0, 0.6], [0.8, 2.0], 4)[None]
    solve_sequences(ARM, x, torch.zeros(1, 4, 1, dtype=F64), HOME, progress=lambda k, K: calls.append((k, K)))
    assert calls == [(1, 4), (2, 4), (3, 4), (4, 4)]
    with pytest.raises(ValueError, match="q0_mode"):
        solve_sequences(ARM, x, torch.zeros(1, 4, 1, dtype=F64), HOME, q0_mode="prev")


# ------------------------------------------------------------------ rate laws
def _random_J(count, n, seed):
    arm = PlanarArm(np.random.default_rng(seed).uniform(0.5, 1.5, n).tolist())
    q = (torch.rand(count, n, generator=torch.Generator().manual_seed(seed), dtype=F64) - 0.5) * 2 * math.pi
    return arm.jacobian(q)


@pytest.mark.parametrize("n", [3, 5])
def test_pinv_rate_tracks_xdot_and_null_term_is_in_null_space(n):
    g = torch.Generator().manual_seed(n)
    J = _random_J(20, n, seed=n)
    xdot = torch.randn(20, 2, generator=g, dtype=F64)
    v = torch.randn(20, n, generator=g, dtype=F64)
    qd0 = pinv_rate(J, xdot)
    qd = pinv_rate(J, xdot, v)
    torch.testing.assert_close((J @ qd0[..., None])[..., 0], xdot, rtol=0, atol=1e-10)
    torch.testing.assert_close((J @ qd[..., None])[..., 0], xdot, rtol=0, atol=1e-10)
    null_term = qd - qd0
    assert (J @ null_term[..., None]).abs().max().item() <= 1e-10
    # the null term is the orthogonal projection of v on ker J (numpy reference), and
    # the particular solution is the minimum-norm one (orthogonal to ker J)
    for i in range(20):
        Jn = J[i].numpy()
        P = np.eye(n) - np.linalg.pinv(Jn) @ Jn
        np.testing.assert_allclose(null_term[i].numpy(), P @ v[i].numpy(), rtol=0, atol=1e-10)
        np.testing.assert_allclose(qd0[i].numpy(), np.linalg.lstsq(Jn, xdot[i].numpy(), rcond=None)[0],
                                   rtol=0, atol=1e-10)


def test_dls_rate_tends_to_pinv_rate_as_damping_vanishes():
    g = torch.Generator().manual_seed(3)
    J = _random_J(20, 4, seed=4)
    xdot = torch.randn(20, 2, generator=g, dtype=F64)
    ref = pinv_rate(J, xdot)
    errs = [(dls_rate(J, xdot, damping=d) - ref).abs().max().item() for d in (1e-1, 1e-2, 1e-3, 1e-5)]
    assert errs[-1] <= 1e-7
    assert all(a > b for a, b in zip(errs, errs[1:]))


def test_dls_rate_equals_regularized_least_squares_solution():
    g = torch.Generator().manual_seed(5)
    J = _random_J(10, 3, seed=6)
    xdot = torch.randn(10, 2, generator=g, dtype=F64)
    lam = 0.05
    got = dls_rate(J, xdot, damping=lam)
    for i in range(10):
        Jn = J[i].numpy()
        # argmin |J qd - xdot|^2 + lam^2 |qd|^2 = (J^T J + lam^2 I)^-1 J^T xdot
        want = np.linalg.solve(Jn.T @ Jn + lam**2 * np.eye(3), Jn.T @ xdot[i].numpy())
        np.testing.assert_allclose(got[i].numpy(), want, rtol=0, atol=1e-10)


def test_dls_rate_stays_finite_at_singular_jacobian():
    J = ARM.jacobian(torch.tensor([0.3, 0.0, 0.0], dtype=F64))  # stretched out: rank 1
    qd = dls_rate(J, torch.tensor([1.0, 0.0], dtype=F64), damping=0.05)
    assert torch.isfinite(qd).all()


# ----------------------------------------------------------- nearest_reachable
@pytest.mark.parametrize("margin", [0.0, 0.1])
def test_nearest_reachable_returns_points_inside_the_annulus(margin):
    g = torch.Generator().manual_seed(7)
    x = (torch.rand(500, 2, generator=g, dtype=F64) - 0.5) * 10
    x = torch.cat([x, torch.zeros(1, 2, dtype=F64), T([[0.7, 0.7], [2.12, 2.12], [2.14, 2.14]])])
    r_min, r_max = ARM_E3.reach()
    p = nearest_reachable(ARM_E3, x, margin=margin)
    rad = torch.linalg.vector_norm(p, dim=-1)
    assert torch.isfinite(p).all()
    assert rad.min().item() >= r_min + margin - 1e-12
    assert rad.max().item() <= r_max - margin + 1e-12
    # points already inside are unchanged; others move radially (same direction)
    rx = torch.linalg.vector_norm(x, dim=-1)
    inside = (rx >= r_min + margin) & (rx <= r_max - margin)
    torch.testing.assert_close(p[inside], x[inside], rtol=0, atol=1e-15)
    nz = rx > 0
    cross = x[nz, 0] * p[nz, 1] - x[nz, 1] * p[nz, 0]
    assert cross.abs().max().item() <= 1e-12
    assert ((x[nz] * p[nz]).sum(-1) > 0).all()
    if margin > 0:  # a point strictly inside the annulus is reachable: the solver converges to it
        sol = solve_extended(ARM_E3, p[-3:], HOME)
        assert sol.converged.all()


def test_nearest_reachable_projection_is_the_closest_annulus_point():
    x = T([[4.0, 0.0], [0.0, 0.5], [0.0, 0.0]])
    p = nearest_reachable(ARM_E3, x)
    torch.testing.assert_close(p, T([[3.0, 0.0], [0.0, 1.0], [1.0, 0.0]]), rtol=0, atol=1e-15)
