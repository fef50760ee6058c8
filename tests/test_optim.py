"""Tests for mnn_torch.train.optim: the Goldstein step-size rule (paper eqs. (9), (10))."""

import copy
import math

import numpy as np
import pytest
import torch

from mnn_torch.train.optim import Goldstein, _goldstein_search

DIRECTIONS = ["sd", "cg", "lbfgs"]


def _quadratic_problem(dim=10, cond=100.0, seed=0):
    """f(x) = 1/2 x^T A x - b^T x with eigenvalues of A log-spaced in [1, cond]."""
    rng = np.random.default_rng(seed)
    q, _ = np.linalg.qr(rng.standard_normal((dim, dim)))
    a = q @ np.diag(np.logspace(0.0, math.log10(cond), dim)) @ q.T
    a = 0.5 * (a + a.T)
    b = rng.standard_normal(dim)
    return a, b


A_NP, B_NP = _quadratic_problem()


def quadratic(x):
    a = torch.as_tensor(A_NP, dtype=x.dtype, device=x.device)
    b = torch.as_tensor(B_NP, dtype=x.dtype, device=x.device)
    return 0.5 * x @ (a @ x) - b @ x


def rosenbrock(x):
    return (1 - x[0]) ** 2 + 100 * (x[1] - x[0] ** 2) ** 2


def make_closure(opt, x, f):
    def closure():
        opt.zero_grad()
        loss = f(x)
        loss.backward()
        return loss

    return closure


def reference_grad(f, x):
    """Gradient of f at x computed independently of the optimizer."""
    x = x.detach().clone().requires_grad_(True)
    with torch.enable_grad():
        (grad,) = torch.autograd.grad(f(x), x)
    return grad


PROBLEMS = {
    "quadratic": (quadratic, lambda dtype: torch.zeros(10, dtype=dtype)),
    "rosenbrock": (rosenbrock, lambda dtype: torch.tensor([-1.2, 1.0], dtype=dtype)),
}


# --------------------------------------------------------------------------
# The pure line search


@pytest.mark.parametrize("eta0", [1e-3, 0.3, 1.0, 4.0, 10.0])
@pytest.mark.parametrize("xi1,xi2", [(1e-4, 0.9), (0.25, 0.75), (0.3, 0.6)])
def test_line_search_returns_eta_inside_known_goldstein_interval(eta0, xi1, xi2):
    # g(eta) = (eta - 1)^2: g(0) = 1, g'(0) = -2. (9) <=> eta < 2 (1 - xi1) and
    # (10) <=> eta >= 2 (1 - xi2), so the Goldstein interval is known exactly.
    res = _goldstein_search(
        lambda eta: (eta - 1.0) ** 2, 1.0, -2.0, eta0, 0.0, 10.0, xi1, xi2, 20, 2.0
    )
    assert res.condition_9 and res.condition_10
    assert not res.hit_cap and not res.at_upper_bound
    assert 2 * (1 - xi2) <= res.eta < 2 * (1 - xi1)
    assert res.loss == (res.eta - 1.0) ** 2
    assert res.last_eta == res.eta
    assert 1 <= res.evals <= 20


def test_line_search_counts_every_evaluation():
    calls = []

    def phi(eta):
        calls.append(eta)
        return (eta - 1.0) ** 2

    res = _goldstein_search(phi, 1.0, -2.0, 10.0, 0.0, 10.0, 0.25, 0.75, 20, 2.0)
    assert res.evals == len(calls)
    assert all(0.0 <= eta <= 10.0 for eta in calls)


def test_line_search_accepts_upper_bound_when_function_keeps_decreasing():
    # g(eta) = -eta: (9) holds everywhere, (10) nowhere; the search extrapolates
    # to eta_max and must stop there.
    res = _goldstein_search(lambda eta: -eta, 0.0, -1.0, 1.0, 0.0, 10.0, 1e-4, 0.9, 20, 2.0)
    assert res.eta == 10.0
    assert res.condition_9 and not res.condition_10
    assert res.at_upper_bound and not res.hit_cap
    assert res.evals == 5  # 1, 2, 4, 8, 10


def test_line_search_cap_accepts_best_sufficient_decrease_step():
    # g(eta) = -eta with one evaluation allowed: (9) holds, (10) fails.
    res = _goldstein_search(lambda eta: -eta, 0.0, -1.0, 1.0, 0.0, 10.0, 1e-4, 0.9, 3, 2.0)
    assert res.hit_cap and res.condition_9 and not res.condition_10
    assert res.eta == 4.0 and res.loss == -4.0 and res.evals == 3


def test_line_search_fails_without_moving_when_nothing_decreases():
    # g'(0) claims descent but g increases: no eta satisfies (9).
    res = _goldstein_search(lambda eta: eta, 0.0, -1.0, 1.0, 0.0, 10.0, 1e-4, 0.9, 7, 2.0)
    assert res.eta == 0.0 and res.loss == 0.0
    assert not res.condition_9 and not res.condition_10 and res.hit_cap
    assert res.evals == 7


def test_line_search_treats_nan_as_too_long_step():
    res = _goldstein_search(
        lambda eta: math.nan if eta > 1.5 else (eta - 1.0) ** 2,
        1.0, -2.0, 8.0, 0.0, 10.0, 1e-4, 0.9, 20, 2.0,
    )
    assert res.condition_9 and res.condition_10 and 0.2 <= res.eta < 1.5


# --------------------------------------------------------------------------
# Hyperparameter validation


@pytest.mark.parametrize(
    "kwargs,name",
    [
        ({"xi1": 0.95, "xi2": 0.9}, "xi1"),
        ({"xi1": 0.0}, "xi1"),
        ({"xi2": 1.5}, "xi2"),
        ({"xi1": float("nan")}, "xi1"),
        ({"eta_max": 0.0}, "eta_max"),
        ({"eta_min": -1.0}, "eta_min"),
        ({"eta_min": 2.0, "eta_max": 1.0}, "eta_max"),
        ({"eta_init": 20.0}, "eta_init"),
        ({"eta_init": 0.0}, "eta_init"),
        ({"max_evals": 0}, "max_evals"),
        ({"max_evals": 2.5}, "max_evals"),
        ({"direction": "newton"}, "direction"),
        ({"history_size": 0}, "history_size"),
        ({"grow": 1.0}, "grow"),
    ],
)
def test_invalid_hyperparameter_raises_value_error_naming_it(kwargs, name):
    x = torch.zeros(2, requires_grad=True)
    with pytest.raises(ValueError, match=name):
        Goldstein([x], **kwargs)


def test_xi_order_error_message_names_both_values():
    x = torch.zeros(2, requires_grad=True)
    with pytest.raises(ValueError) as err:
        Goldstein([x], xi1=0.95, xi2=0.9)
    assert str(err.value) == "xi1 must satisfy 0 < xi1 < xi2 < 1, got xi1=0.95, xi2=0.9"


def test_several_param_groups_are_rejected():
    a = torch.zeros(2, requires_grad=True)
    b = torch.zeros(2, requires_grad=True)
    with pytest.raises(ValueError, match="parameter groups"):
        Goldstein([{"params": [a]}, {"params": [b], "xi1": 0.1}])


def test_hyperparameters_are_stored_in_defaults():
    x = torch.zeros(2, requires_grad=True)
    opt = Goldstein([x], xi1=0.1, xi2=0.8, direction="cg")
    assert opt.defaults["xi1"] == 0.1 and opt.defaults["xi2"] == 0.8
    assert opt.param_groups[0]["direction"] == "cg"
    assert opt.defaults["eta_min"] == 0.0 and opt.defaults["eta_max"] == 10.0


# --------------------------------------------------------------------------
# Accepted steps satisfy (9) and (10)


@pytest.mark.parametrize("direction", DIRECTIONS)
@pytest.mark.parametrize("problem", ["quadratic", "rosenbrock"])
def test_every_accepted_step_satisfies_goldstein_inequalities(direction, problem):
    f, init = PROBLEMS[problem]
    x = init(torch.float64).requires_grad_(True)
    opt = Goldstein([x], direction=direction)
    xi1, xi2 = opt.defaults["xi1"], opt.defaults["xi2"]
    closure = make_closure(opt, x, f)
    n_steps, n_ok = 10, 0
    for _ in range(n_steps):
        x_before = x.detach().clone()
        grad_before = reference_grad(f, x_before)
        g0 = float(f(x_before))
        returned = opt.step(closure)
        st = opt.state[x]
        # step() returns the loss at the start of the step.
        assert float(returned.detach()) == g0
        eta, d = st["eta"], st["d"]
        assert st["moved"] and eta > 0
        assert torch.equal(x.detach(), torch.add(x_before, d, alpha=eta))
        dg0 = float(grad_before @ d)
        assert dg0 < 0
        g_new = float(f(x.detach()))  # independent re-evaluation
        assert st["loss"] == g_new
        assert g_new < g0 + xi1 * eta * dg0  # (9) holds for every step that moves
        if st["goldstein_ok"]:
            assert g_new >= g0 + xi2 * eta * dg0  # (10)
            n_ok += 1
        else:
            # The only documented exceptions to (10): the bracket's upper end
            # or the evaluation cap; neither may hide a (10) that actually holds.
            assert st["at_upper_bound"] or st["hit_max_evals"]
            assert g_new < g0 + xi2 * eta * dg0
    assert n_ok >= n_steps - 2


@pytest.mark.parametrize("direction", DIRECTIONS)
def test_grad_after_step_is_gradient_at_new_params(direction):
    x = torch.tensor([-1.2, 1.0], dtype=torch.float64, requires_grad=True)
    opt = Goldstein([x], direction=direction)
    closure = make_closure(opt, x, rosenbrock)
    for _ in range(4):
        opt.step(closure)
        assert torch.equal(x.grad, reference_grad(rosenbrock, x))


def test_grad_is_reevaluated_and_counted_when_cap_accepts_earlier_eta():
    # f(x) = (x - 3)^2 from x = 0: P = 6, g(eta) = (6 eta - 3)^2, eta* = 0.5 and
    # the Goldstein interval for (xi1, xi2) = (0.49, 0.51) is [0.49, 0.51).
    # Tries: 0.4 ((9) only), 0.8 (fails (9)), 0.6 (fails (9)), then the cap:
    # the best (9) point 0.4 is accepted and must be re-evaluated.
    x = torch.zeros(1, dtype=torch.float64, requires_grad=True)
    f = lambda z: ((z - 3.0) ** 2).sum()  # noqa: E731
    opt = Goldstein([x], eta_init=0.4, xi1=0.49, xi2=0.51, max_evals=3)
    opt.step(make_closure(opt, x, f))
    st = opt.state[x]
    assert st["hit_max_evals"] and st["condition_9"] and not st["condition_10"]
    assert not st["goldstein_ok"] and st["moved"]
    assert st["eta"] == 0.4 and st["ls_evals"] == 3
    assert torch.equal(x.detach(), torch.tensor([0.4 * 6.0], dtype=torch.float64))
    assert torch.equal(x.grad, reference_grad(f, x))
    # 1 (g(0)) + 3 (line search) + 1 (re-evaluation of the accepted point)
    assert st["evals"] == 5 and st["func_evals"] == 5
    assert st["loss"] == float(f(x.detach()))


# --------------------------------------------------------------------------
# Convergence


@pytest.mark.parametrize("direction", DIRECTIONS)
def test_converges_to_quadratic_minimiser(direction):
    x_star = np.linalg.solve(A_NP, B_NP)
    x = torch.zeros(10, dtype=torch.float64, requires_grad=True)
    opt = Goldstein([x], direction=direction)
    closure = make_closure(opt, x, quadratic)
    stalled = 0
    for _ in range(2000):
        opt.step(closure)
        # Stop at a tiny gradient or when float64 can no longer resolve a
        # decrease (two steps in a row without a point satisfying (9)).
        stalled = 0 if opt.state[x]["moved"] else stalled + 1
        if x.grad.abs().max() < 1e-9 or stalled == 2:
            break
    np.testing.assert_allclose(x.detach().numpy(), x_star, rtol=0, atol=1e-6)


@pytest.mark.parametrize("direction,max_steps", [("lbfgs", 100), ("cg", 1500)])
def test_lbfgs_and_cg_reach_rosenbrock_minimum(direction, max_steps):
    x = torch.tensor([-1.2, 1.0], dtype=torch.float64, requires_grad=True)
    opt = Goldstein([x], direction=direction)
    closure = make_closure(opt, x, rosenbrock)
    for _ in range(max_steps):
        opt.step(closure)
        if (x.detach() - 1.0).abs().max() < 1e-5 and x.grad.abs().max() < 1e-8:
            break
    np.testing.assert_allclose(x.detach().numpy(), [1.0, 1.0], rtol=0, atol=1e-4)


def test_steepest_descent_decreases_rosenbrock_loss():
    x = torch.tensor([-1.2, 1.0], dtype=torch.float64, requires_grad=True)
    opt = Goldstein([x], direction="sd")
    closure = make_closure(opt, x, rosenbrock)
    losses = [float(rosenbrock(x.detach()))]
    for _ in range(200):
        opt.step(closure)
        losses.append(float(rosenbrock(x.detach())))
    assert all(b < a for a, b in zip(losses, losses[1:]))
    assert losses[-1] < 0.05 * losses[0]


def test_float32_quadratic_descends_and_keeps_dtype():
    x = torch.zeros(10, dtype=torch.float32, requires_grad=True)
    opt = Goldstein([x], direction="lbfgs")
    closure = make_closure(opt, x, quadratic)
    first = float(closure().detach())
    for _ in range(40):
        opt.step(closure)
    st = opt.state[x]
    assert x.dtype == torch.float32 and st["d"].dtype == torch.float32
    assert torch.isfinite(x).all()
    assert float(quadratic(x.detach())) < first
    x_star = np.linalg.solve(A_NP, B_NP)
    np.testing.assert_allclose(x.detach().numpy(), x_star, rtol=0, atol=1e-2)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="CUDA not available")
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("direction", DIRECTIONS)
def test_cuda_steps_stay_on_device_and_decrease_loss(direction, dtype):
    x = torch.tensor([-1.2, 1.0], dtype=dtype, device="cuda", requires_grad=True)
    opt = Goldstein([x], direction=direction)
    closure = make_closure(opt, x, rosenbrock)
    first = float(rosenbrock(x.detach()))
    for _ in range(10):
        loss0 = float(opt.step(closure).detach())
        st = opt.state[x]
        if st["moved"]:
            # (9) at the new point, evaluated independently on the device.
            bound = loss0 + opt.defaults["xi1"] * st["eta"] * st["dg0"]
            assert float(rosenbrock(x.detach())) < bound
    assert st["d"].device == x.device and st["d"].dtype == dtype
    assert x.grad.device == x.device and torch.isfinite(x).all()
    assert float(rosenbrock(x.detach())) < first


@pytest.mark.skipif(not torch.cuda.is_available(), reason="CUDA not available")
def test_cpu_state_dict_loads_onto_cuda_params():
    x = torch.tensor([-1.2, 1.0], dtype=torch.float64, requires_grad=True)
    opt = Goldstein([x], direction="lbfgs")
    closure = make_closure(opt, x, rosenbrock)
    for _ in range(5):
        opt.step(closure)
    y = x.detach().cuda().requires_grad_(True)
    restored = Goldstein([y], direction="lbfgs")
    restored.load_state_dict(copy.deepcopy(opt.state_dict()))
    st = restored.state[y]
    assert st["prev_flat_grad"].device == y.device
    assert all(t.device == y.device for t in st["old_dirs"] + st["old_stps"])
    restored.step(make_closure(restored, y, rosenbrock))
    assert torch.isfinite(y).all()


# --------------------------------------------------------------------------
# State and counters


@pytest.mark.parametrize("direction", DIRECTIONS)
def test_state_dict_round_trip_continues_bit_identically(direction):
    x = torch.tensor([-1.2, 1.0], dtype=torch.float64, requires_grad=True)
    opt = Goldstein([x], direction=direction)
    closure = make_closure(opt, x, rosenbrock)
    for _ in range(5):
        opt.step(closure)
    saved_state = copy.deepcopy(opt.state_dict())
    saved_x = x.detach().clone()
    for _ in range(5):
        opt.step(closure)
    uninterrupted = x.detach().clone()

    y = saved_x.clone().requires_grad_(True)
    restored = Goldstein([y], direction="sd", xi1=0.3, xi2=0.6)
    restored.load_state_dict(saved_state)
    assert restored.param_groups[0]["direction"] == direction
    closure_y = make_closure(restored, y, rosenbrock)
    for _ in range(5):
        restored.step(closure_y)
    assert torch.equal(y.detach(), uninterrupted)
    assert restored.state[y]["n_iter"] == opt.state[x]["n_iter"] == 10
    assert restored.state[y]["func_evals"] == opt.state[x]["func_evals"]
    assert restored.state[y]["eta"] == opt.state[x]["eta"]


def test_cg_restarts_to_steepest_descent_at_least_every_n_steps():
    x = torch.zeros(10, dtype=torch.float64, requires_grad=True)
    opt = Goldstein([x], direction="cg")
    closure = make_closure(opt, x, quadratic)
    flags = []
    for _ in range(40):
        opt.step(closure)
        st = opt.state[x]
        flags.append(st["restarted"])
        if st["restarted"]:  # P = -grad at the start of the step
            assert torch.equal(st["d"], -st["prev_flat_grad"])
    assert flags[0]
    longest, run = 0, 0
    for restarted in flags:
        run = 0 if restarted else run + 1
        longest = max(longest, run)
    assert 1 <= longest <= 10 - 1  # some conjugate steps, restart every n = 10


@pytest.mark.parametrize(
    "g,expected",
    [
        # beta = g.(g - g_prev) / |g_prev|^2 = 1: P = -g + P_prev.
        ([0.0, 1.0, 0.0], [-1.0, -1.0, 0.0]),
        # beta = -0.24 < 0 is clamped to 0 (the "+" of PR+): P = -g.
        ([0.5, 0.0, 0.1], [-0.5, 0.0, -0.1]),
    ],
)
def test_cg_direction_is_polak_ribiere_plus(g, expected):
    x = torch.zeros(3, dtype=torch.float64, requires_grad=True)
    opt = Goldstein([x], direction="cg")
    g_prev = torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64)
    state = {"prev_flat_grad": g_prev, "d": -g_prev, "cg_steps": 1}
    g = torch.tensor(g, dtype=torch.float64)
    d, dg0, restarted = opt._direction(g, state, opt.param_groups[0])
    assert torch.equal(d, torch.tensor(expected, dtype=torch.float64))
    assert dg0 == float(g @ d) < 0 and not restarted


def test_lbfgs_skips_pairs_with_non_positive_curvature():
    state = {"old_dirs": [], "old_stps": [], "ro": []}
    group = {"history_size": 3}
    s = torch.tensor([1.0, 0.0], dtype=torch.float64)
    Goldstein._update_history(torch.tensor([-1.0, 2.0], dtype=torch.float64), s, state, group)
    Goldstein._update_history(torch.tensor([0.0, 2.0], dtype=torch.float64), s, state, group)
    assert state["old_dirs"] == [] and "H_diag" not in state
    for k in range(1, 5):
        y = torch.tensor([float(k), 0.0], dtype=torch.float64)
        Goldstein._update_history(y, s, state, group)
    assert len(state["old_dirs"]) == 3  # history_size pairs kept, the oldest dropped
    assert [float(y[0]) for y in state["old_dirs"]] == [2.0, 3.0, 4.0]
    assert float(state["H_diag"]) == 1.0 / 4.0


def test_func_evals_counts_every_closure_call():
    x = torch.tensor([-1.2, 1.0], dtype=torch.float64, requires_grad=True)
    opt = Goldstein([x], direction="lbfgs")
    calls = 0
    inner = make_closure(opt, x, rosenbrock)

    def closure():
        nonlocal calls
        calls += 1
        return inner()

    per_step = []
    for _ in range(6):
        opt.step(closure)
        per_step.append(opt.state[x]["evals"])
        assert opt.state[x]["evals"] <= 1 + opt.defaults["max_evals"] + 1
    assert opt.state[x]["func_evals"] == calls == sum(per_step)
    assert opt.state[x]["n_iter"] == 6


# --------------------------------------------------------------------------
# Non-descent situations


@pytest.mark.parametrize("direction", DIRECTIONS)
def test_zero_gradient_does_not_move_params_or_produce_nan(direction):
    x = torch.zeros(3, dtype=torch.float64, requires_grad=True)
    f = lambda z: (z**2).sum()  # noqa: E731
    opt = Goldstein([x], direction=direction)
    closure = make_closure(opt, x, f)
    for _ in range(2):
        loss = opt.step(closure)
        st = opt.state[x]
        assert torch.equal(x.detach(), torch.zeros(3, dtype=torch.float64))
        assert not torch.isnan(loss) and not torch.isnan(x).any()
        assert not st["moved"] and st["eta"] == 0.0 and not st["goldstein_ok"]
        assert st["evals"] == 1 and st["ls_evals"] == 0


def test_failed_line_search_leaves_params_and_grad_unchanged():
    # The closure reports a gradient of -1 while the loss grows in every
    # direction, so -grad looks like descent but no eta satisfies (9).
    x = torch.zeros(2, dtype=torch.float64, requires_grad=True)
    opt = Goldstein([x], max_evals=6)

    def closure():
        opt.zero_grad()
        loss = (x**2).sum()
        loss.backward()
        x.grad.fill_(-1.0)
        return loss

    opt.step(closure)
    st = opt.state[x]
    assert torch.equal(x.detach(), torch.zeros(2, dtype=torch.float64))
    assert torch.equal(x.grad, torch.full((2,), -1.0, dtype=torch.float64))
    assert not st["moved"] and not st["condition_9"] and st["hit_max_evals"]
    assert st["eta"] == 0.0 and st["ls_evals"] == 6 and st["evals"] == 8


# ------------------------------------------- the real network's loss
def _mnn_problem(seed=0):
    """A tiny MNN, float64, on random sequences; returns (model, u, y)."""
    from mnn_torch.nn.model import MNN

    g = torch.Generator().manual_seed(seed)
    model = MNN(3, [5], 3, memory_delay=0, direct_input=True).double()
    model.reset_parameters(g)
    u = torch.rand(4, 8, 3, generator=g, dtype=torch.float64)
    y = torch.sin(2.0 * u.cumsum(1))
    return model, u, y


def _loss_and_grad(model, u, y):
    from mnn_torch.nn.loss import sse_loss

    params = list(model.parameters())
    with torch.enable_grad():
        loss = sse_loss(model(u)[0], y)
        grads = torch.autograd.grad(loss, params)
    return float(loss.detach()), torch.cat([g.reshape(-1) for g in grads])


@pytest.mark.slow
@pytest.mark.parametrize(
    "direction, eta_init, eta_max, max_evals",
    [("lbfgs", 1.0, 10.0, 20), ("sd", 1.0, 10.0, 20), ("lbfgs", 0.05, 0.05, 20), ("sd", 1e-4, 10.0, 1)],
    ids=["lbfgs", "sd", "lbfgs-short-bracket", "sd-cap-1"],
)
def test_every_accepted_step_on_the_network_loss_satisfies_9_and_10_or_is_counted(direction, eta_init, eta_max, max_evals):
    """Each step is re-checked outside the optimizer: J and grad J . dW at the
    old weights by autograd, J at the new weights by a fresh forward pass. (9)
    must hold at every step that moved; (10) at every step except those the
    optimizer counts as accepted without it (bracket end or evaluation cap)."""
    from mnn_torch.nn.loss import sse_loss

    model, u, y = _mnn_problem()
    xi1, xi2 = 1e-4, 0.9
    opt = Goldstein(model.parameters(), direction=direction, eta_init=eta_init, eta_max=eta_max, max_evals=max_evals,
                    xi1=xi1, xi2=xi2)
    params = list(model.parameters())

    def closure():
        opt.zero_grad()
        loss = sse_loss(model(u)[0], y)
        loss.backward()
        return loss

    without_10 = moved = 0
    for _ in range(40):
        w0 = torch.cat([p.detach().reshape(-1) for p in params]).clone()
        j0, g0 = _loss_and_grad(model, u, y)
        before = opt.state[params[0]].get("accepted_without_10", 0)
        opt.step(closure)
        st = opt.state[params[0]]
        w1 = torch.cat([p.detach().reshape(-1) for p in params])
        j1, _ = _loss_and_grad(model, u, y)
        slope = float(g0 @ (w1 - w0))  # eta g'(0)
        if not st["moved"]:
            assert torch.equal(w0, w1)
            continue
        moved += 1
        tol = 1e-12 * max(1.0, abs(j0))
        assert slope < 0
        assert j1 < j0 + xi1 * slope + tol  # (9)
        holds_10 = j1 >= j0 + xi2 * slope - tol
        counted = st["accepted_without_10"] - before
        assert counted in (0, 1)
        if not holds_10:
            assert counted == 1 and (st["at_upper_bound"] or st["hit_max_evals"])
        if counted:
            without_10 += 1
            assert not st["condition_10"]
    assert moved >= 30
    st = opt.state[params[0]]
    assert st["accepted_without_10"] == without_10 == st["accepted_at_upper_bound"] + st["accepted_at_cap"]
    if eta_max < 1 or max_evals < 5:  # the settings that force acceptances without (10)
        assert without_10 > 0
    # the counters round-trip with the rest of the state
    other = Goldstein(_mnn_problem()[0].parameters(), direction=direction)
    other.load_state_dict(opt.state_dict())
    assert other.state[list(other.param_groups[0]["params"])[0]]["accepted_without_10"] == without_10


def test_training_writes_the_count_of_steps_accepted_without_10_to_metrics_and_summary(tmp_path, monkeypatch):
    import csv
    import json
    from pathlib import Path

    from mnn_torch.config import load_config
    from mnn_torch.data.build import build_datasets
    from mnn_torch.train.trainer import train

    monkeypatch.setenv("MNN_CACHE", str(tmp_path / "cache"))
    debug = Path(__file__).resolve().parents[1] / "configs" / "debug.yaml"
    cfg = load_config(debug, ["train.max_iter=12", "train.optimizer=goldstein", "train.eta_max=0.01", "train.eta_init=0.01", "train.direction=sd"])
    tr, te, _ = build_datasets(cfg)
    res = train(cfg, tr, te, tmp_path / "run", make_plot=False)
    with open(tmp_path / "run" / "metrics.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    counts = [int(r["accepted_without_10"]) for r in rows]
    assert counts == sorted(counts) and all(b - a in (0, 1) for a, b in zip(counts, counts[1:]))
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    g = summary["goldstein"]
    assert g == res.summary["goldstein"]
    assert g["accepted_without_10"] == counts[-1] == g["accepted_at_upper_bound"] + g["accepted_at_cap"]
    # eta_max = 0.01 is far below the natural step: the bracket end is hit
    assert g["accepted_at_upper_bound"] > 0
    cfg_adam = load_config(debug, ["train.max_iter=3", "train.optimizer=adam"])
    res = train(cfg_adam, tr, te, tmp_path / "adam", make_plot=False)
    assert res.summary["goldstein"] is None
    with open(tmp_path / "adam" / "metrics.csv", newline="") as f:
        assert {r["accepted_without_10"] for r in csv.DictReader(f)} == {""}
