"""Tests for mnn_torch.nn.model: MNN, StaticMLP, the explicit adjoint and the SSE criterion."""

import json

import pytest
import torch

from mnn_torch.nn.adjoint import adjoint_gradients
from mnn_torch.nn.loss import sse_loss
from mnn_torch.nn.model import MNN, StaticMLP, model_from_spec

F64 = torch.float64
TOL = dict(rtol=1e-12, atol=1e-12)


def _mnn(hidden=(5,), delay=1, direct=False, parallel=True, n_in=3, n_out=2, seed=0):
    torch.manual_seed(seed)
    model = MNN(n_in, list(hidden), n_out, memory_delay=delay, direct_input=direct, parallel=parallel)
    model = model.double()
    g = torch.Generator().manual_seed(seed + 100)
    model.set_normalization(
        torch.randn(n_in, generator=g),
        torch.rand(n_in, generator=g) + 0.5,
        torch.randn(n_out, generator=g),
        torch.rand(n_out, generator=g) + 0.5,
    )
    return model


def _random_state(model, batch, seed=0):
    g = torch.Generator().manual_seed(seed)
    return tuple(torch.rand(s.shape, generator=g, dtype=s.dtype) for s in model.init_state(batch))


def _assert_adjoint_equals_autograd(model, u, y_target, mask, state) -> dict:
    """The paper's double back-propagation (adjoint_gradients) against
    autograd of the same SSE: the loss to 1e-12, every parameter's gradient
    to 1e-10, in parameter order. Returns the adjoint gradients."""
    loss, grads = adjoint_gradients(model, u, y_target, mask, state)
    y, _ = model(u, state)
    reference = sse_loss(y, y_target, mask)
    names, params = zip(*model.named_parameters())
    auto = torch.autograd.grad(reference, params)
    assert list(grads) == list(names)
    torch.testing.assert_close(loss, reference.detach(), rtol=1e-12, atol=0.0)
    for name, want in zip(names, auto):
        torch.testing.assert_close(grads[name], want, rtol=1e-10, atol=1e-10, msg=name)
    return grads


@pytest.mark.parametrize("parallel", [True, False])
@pytest.mark.parametrize("direct", [False, True])
@pytest.mark.parametrize("delay", [0, 1])
@pytest.mark.parametrize("hidden", [(5,), (4, 3)])
def test_adjoint_gradients_equal_autograd(hidden, delay, direct, parallel):
    model = _mnn(hidden, delay, direct, parallel, seed=len(hidden) + 2 * delay)
    g = torch.Generator().manual_seed(7)
    B, T = 3, 9
    u = torch.randn(B, T, 3, generator=g, dtype=F64)
    y_target = torch.randn(B, T, 2, generator=g, dtype=F64)
    mask = torch.ones(B, T, dtype=F64)
    mask[1, 6:] = 0.0
    mask[2, 2:] = 0.0
    grads = _assert_adjoint_equals_autograd(model, u, y_target, mask, _random_state(model, B))
    assert not any(g.requires_grad for g in grads.values())
    assert "stages.0.w" in grads if direct else "stages.0.w" not in grads


def test_adjoint_gradients_ignore_masked_steps():
    model = _mnn(seed=3)
    u = torch.randn(2, 8, 3, dtype=F64)
    target = torch.randn(2, 8, 2, dtype=F64)
    mask = torch.ones(2, 8, dtype=F64)
    mask[:, 5:] = 0.0
    loss, grads = adjoint_gradients(model, u, target, mask)
    short_loss, short_grads = adjoint_gradients(model, u[:, :5], target[:, :5])
    torch.testing.assert_close(loss, short_loss, **TOL)
    for name in grads:
        torch.testing.assert_close(grads[name], short_grads[name], **TOL)


def test_adjoint_gradients_of_static_mlp_equal_autograd():
    torch.manual_seed(4)
    model = StaticMLP(3, [6, 4], 2).double()
    model.set_normalization([0.1, -0.2, 0.3], [1.5, 0.5, 2.0], [1.0, -1.0], [0.5, 3.0])
    u = torch.randn(4, 5, 3, dtype=F64)
    target = torch.randn(4, 5, 2, dtype=F64)
    mask = (torch.rand(4, 5) > 0.3).to(F64)
    loss, grads = adjoint_gradients(model, u, target, mask)
    y, _ = model(u)
    names, params = zip(*model.named_parameters())
    auto = torch.autograd.grad(sse_loss(y, target, mask), params)
    for name, want in zip(names, auto):
        torch.testing.assert_close(grads[name], want, rtol=1e-10, atol=1e-10, msg=name)


def test_sse_loss_is_half_sum_of_squares_over_outputs():
    y = torch.tensor([[[1.0, 2.0], [3.0, 4.0]]], dtype=F64)
    target = torch.zeros_like(y)
    assert sse_loss(y, target).item() == pytest.approx(0.5 * 30.0 / 2)
    mask = torch.tensor([[1.0, 0.0]], dtype=F64)
    assert sse_loss(y, target, mask).item() == pytest.approx(0.5 * 5.0 / 2)


@pytest.mark.parametrize("parallel", [True, False])
@pytest.mark.parametrize("delay", [0, 1])
def test_forward_in_halves_with_state_equals_whole(delay, parallel):
    model = _mnn((4, 3), delay, direct=True, parallel=parallel, seed=5)
    u = torch.randn(2, 30, 3, dtype=F64)
    whole, whole_state = model(u)
    first, mid = model(u[:, :11])
    second, end = model(u[:, 11:], mid)
    torch.testing.assert_close(torch.cat([first, second], 1), whole, **TOL)
    assert len(end) == 2 * 3
    for x, y in zip(end, whole_state):
        torch.testing.assert_close(x, y, **TOL)


@pytest.mark.parametrize("direct", [False, True])
@pytest.mark.parametrize("delay", [0, 1])
def test_step_loop_equals_forward(delay, direct):
    model = _mnn((4, 3), delay, direct, seed=6)
    u = torch.randn(2, 25, 3, dtype=F64)
    state = _random_state(model, 2, seed=1)
    y, final = model(u, state)
    outs, s = [], state
    for k in range(u.shape[1]):
        y_k, s = model.step(u[:, k], s)
        outs.append(y_k)
    torch.testing.assert_close(torch.stack(outs, 1), y, **TOL)
    for x, want in zip(s, final):
        torch.testing.assert_close(x, want, **TOL)


def test_parallel_and_loop_models_agree():
    fast = _mnn((5,), delay=1, parallel=True, seed=8)
    slow = _mnn((5,), delay=1, parallel=False, seed=9)
    slow.load_state_dict(fast.state_dict())
    u = torch.randn(2, 40, 3, dtype=F64)
    torch.testing.assert_close(fast(u)[0], slow(u)[0], **TOL)


def _jacobian_at_same_time(model, T=6, k=3):
    """d y[:, k] / d u[:, j] for j = 0..T-1, as a (T,) vector of max |entries|."""
    u = torch.randn(1, T, model.n_in, dtype=F64, requires_grad=True)
    y, _ = model(u)
    rows = [torch.autograd.grad(y[0, k, i], u, retain_graph=True)[0] for i in range(model.n_out)]
    return torch.stack(rows).abs().amax(dim=(0, 1, 3))


def test_without_direct_input_delay_one_output_does_not_depend_on_current_input():
    dependence = _jacobian_at_same_time(_mnn((5, 4), delay=1, direct=False, seed=10))
    assert dependence[3] == 0.0  # exactly: y(k) sees u only through Vm^0(k), i.e. u(<k)
    assert dependence[2] > 0.0 and dependence[0] > 0.0
    assert (dependence[4:] == 0.0).all()  # causal


def test_with_delay_zero_output_depends_on_current_input():
    dependence = _jacobian_at_same_time(_mnn((5,), delay=0, direct=False, seed=11))
    assert dependence[3] > 1e-6
    assert (dependence[4:] == 0.0).all()


def test_with_direct_input_output_depends_on_current_input():
    dependence = _jacobian_at_same_time(_mnn((5,), delay=1, direct=True, seed=12))
    assert dependence[3] > 1e-6


def test_static_mlp_output_at_k_depends_only_on_input_at_k():
    torch.manual_seed(13)
    dependence = _jacobian_at_same_time(StaticMLP(3, [5], 2).double())
    assert dependence[3] > 1e-6
    assert (dependence[torch.arange(6) != 3] == 0.0).all()


@pytest.mark.parametrize("kind", ["mnn", "mlp"])
def test_normalization_round_trip(kind):
    torch.manual_seed(14)
    model = model_from_spec(kind, n_in=3, hidden=[5], n_out=2).double()
    plain = model_from_spec(kind, n_in=3, hidden=[5], n_out=2).double()
    plain.load_state_dict(model.state_dict())
    in_mean, in_std = torch.tensor([1.0, -2.0, 0.5]), torch.tensor([2.0, 0.5, 3.0])
    out_mean, out_std = torch.tensor([0.3, -0.7]), torch.tensor([4.0, 0.25])
    model.set_normalization(in_mean, in_std, out_mean, out_std)
    u = torch.randn(2, 10, 3, dtype=F64)
    y, _ = model(u)
    net, _ = plain((u - in_mean.double()) / in_std.double())
    torch.testing.assert_close(y, out_mean.double() + out_std.double() * net, **TOL)
    restored = model_from_spec(kind, n_in=3, hidden=[5], n_out=2).double()
    restored.load_state_dict(model.state_dict())  # buffers travel with the weights
    torch.testing.assert_close(restored(u)[0], y, **TOL)


def test_set_normalization_rejects_bad_values():
    model = MNN(3, [4], 2)
    with pytest.raises(ValueError, match="in_std"):
        model.set_normalization([0.0] * 3, [1.0, 0.0, 1.0], [0.0] * 2, [1.0] * 2)
    with pytest.raises(ValueError, match="out_mean"):
        model.set_normalization([0.0] * 3, [1.0] * 3, [0.0] * 3, [1.0] * 2)


@pytest.mark.parametrize(
    "model",
    [
        MNN(3, [6, 4], 2, memory_delay=0, direct_input=True, parallel=False, init_range=0.5),
        StaticMLP(3, [6], 2, init_range=0.3),
    ],
    ids=["mnn", "mlp"],
)
def test_config_round_trip_reproduces_outputs(model):
    config = json.loads(json.dumps(model.config()))
    for clone in (type(model).from_config(config), model_from_spec(**config)):
        assert clone.config() == model.config()
        clone.load_state_dict(model.state_dict())
        u = torch.randn(2, 7, 3)
        state = model.init_state(2)
        torch.testing.assert_close(clone(u, state)[0], model(u, state)[0], rtol=0, atol=0)


def test_build_model_rejects_unknown_kind():
    with pytest.raises(ValueError, match="mnn"):
        model_from_spec("rnn", n_in=3, hidden=[4], n_out=2)


def test_constructor_rejects_invalid_arguments():
    with pytest.raises(ValueError, match="memory_delay"):
        MNN(3, [4], 2, memory_delay=2)
    with pytest.raises(ValueError, match="hidden"):
        MNN(3, [0], 2)


def test_direct_input_false_creates_no_first_direct_weight():
    names = dict(MNN(3, [4, 5], 2).named_parameters())
    assert "stages.0.w" not in names and "stages.1.w" in names and "stages.2.w" in names
    assert "stages.0.w" in dict(MNN(3, [4], 2, direct_input=True).named_parameters())


def test_weights_start_in_init_range_and_are_seeded():
    torch.manual_seed(15)
    model = MNN(3, [15], 3, init_range=0.7)
    for name, p in model.named_parameters():
        if not name.endswith("theta"):
            assert p.abs().max() <= 0.7
    torch.manual_seed(15)
    again = MNN(3, [15], 3, init_range=0.7)
    for p, q in zip(model.parameters(), again.parameters()):
        assert torch.equal(p, q)
    g = torch.Generator().manual_seed(1)
    again.reset_parameters(g)
    assert not torch.equal(model.stages[0].wm, again.stages[0].wm)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("kind", ["mnn", "mlp"])
def test_forward_and_step_work_in_float32_and_float64(kind, dtype):
    torch.manual_seed(16)
    model = model_from_spec(kind, n_in=3, hidden=[15], n_out=3)
    reference = model_from_spec(kind, n_in=3, hidden=[15], n_out=3).double()
    reference.load_state_dict(model.state_dict())
    model = model.to(dtype)
    u = torch.randn(2, 12, 3, dtype=F64)
    y, state = model(u.to(dtype))
    assert y.dtype == dtype and y.shape == (2, 12, 3)
    assert all(s.dtype == dtype for s in state)
    y_k, _ = model.step(u[:, 0].to(dtype), model.init_state(2, dtype))
    assert y_k.dtype == dtype and y_k.shape == (2, 3)
    tol = 1e-5 if dtype == torch.float32 else 1e-12
    torch.testing.assert_close(y.double(), reference(u)[0], rtol=tol, atol=tol)


# ------------------------------------------------- a forward pass by hand
def _sig(a):
    import numpy as np

    return 1.0 / (1.0 + np.exp(-a))


@pytest.mark.parametrize("delay", [0, 1])
@pytest.mark.parametrize("direct", [False, True])
def test_two_steps_of_a_tiny_mnn_equal_the_paper_equations_written_out(delay, direct):
    """A 2-2-1 MNN with given weights, two time steps, every term of paper
    section 3 written out in numpy; forward and the step loop must match."""
    import numpy as np

    M0, Wm0, W0, B1 = np.array([0.2, 0.7]), np.array([[0.5, -1.0], [2.0, 0.25]]), np.array([[1.0, 0.0], [0.5, -1.0]]), np.array([0.1, -0.3])
    M1, Wm1, W1, B2 = np.array([0.4, 0.9]), np.array([[1.5, -0.5]]), np.array([[0.2, 0.3]]), np.array([0.05])
    in_mean, in_std, out_mean, out_std = np.array([0.1, -0.2]), np.array([2.0, 0.5]), np.array([0.3]), np.array([1.5])
    u = np.array([[0.5, -1.0], [1.5, 0.25]])

    model = MNN(2, [2], 1, memory_delay=delay, direct_input=direct).double()
    with torch.no_grad():
        s0, s1 = model.stages
        s0.memory.theta.copy_(torch.logit(torch.tensor(M0)))
        s1.memory.theta.copy_(torch.logit(torch.tensor(M1)))
        s0.wm.copy_(torch.tensor(Wm0)), s0.bias.copy_(torch.tensor(B1))
        s1.wm.copy_(torch.tensor(Wm1)), s1.w.copy_(torch.tensor(W1)), s1.bias.copy_(torch.tensor(B2))
        if direct:
            s0.w.copy_(torch.tensor(W0))
    model.set_normalization(in_mean, in_std, out_mean, out_std)

    # k = 0 from the zero state: V^0(-1) = Vm^0(-1) = 0, V^1(-1) = Vm^1(-1) = 0
    v0_0 = (u[0] - in_mean) / in_std
    vm0_0 = M0 * 0.0 + (1 - M0) * (v0_0 if delay == 0 else 0.0)
    v1_0 = _sig(Wm0 @ vm0_0 + (W0 @ v0_0 if direct else 0.0) + B1)
    vm1_0 = M1 * 0.0 + (1 - M1) * (v1_0 if delay == 0 else 0.0)
    y_0 = out_mean + out_std * (Wm1 @ vm1_0 + W1 @ v1_0 + B2)
    # k = 1
    v0_1 = (u[1] - in_mean) / in_std
    vm0_1 = M0 * vm0_0 + (1 - M0) * (v0_1 if delay == 0 else v0_0)
    v1_1 = _sig(Wm0 @ vm0_1 + (W0 @ v0_1 if direct else 0.0) + B1)
    vm1_1 = M1 * vm1_0 + (1 - M1) * (v1_1 if delay == 0 else v1_0)
    y_1 = out_mean + out_std * (Wm1 @ vm1_1 + W1 @ v1_1 + B2)
    want = np.stack([y_0, y_1])

    with torch.no_grad():
        y, _ = model(torch.tensor(u)[None])
        state = model.init_state(1)
        steps = []
        for k in range(2):
            yk, state = model.step(torch.tensor(u[k])[None], state)
            steps.append(yk[0])
    np.testing.assert_allclose(y[0].numpy(), want, rtol=0, atol=1e-14)
    np.testing.assert_allclose(torch.stack(steps).numpy(), want, rtol=0, atol=1e-14)
    # the state after two steps holds (Vm^c(1), V^c(1)) per layer
    np.testing.assert_allclose(np.concatenate([t[0].numpy() for t in state]), np.concatenate([vm0_1, v0_1, vm1_1, v1_1]), atol=1e-14)
    if delay == 1 and not direct:  # the literal reading: y(0) does not see u(0)
        np.testing.assert_allclose(y_0, out_mean + out_std * (Wm1 @ (0 * M1) + W1 @ _sig(B1) + B2), atol=1e-15)


# ------------------------------------------------------ output-layer memory
def _om_model(delay=0, direct=False, parallel=True, seed=0, hidden=(5,)):
    torch.manual_seed(seed)
    model = MNN(3, list(hidden), 2, memory_delay=delay, direct_input=direct, parallel=parallel, output_memory=True).double()
    model.set_normalization([0.2, -0.1, 0.3], [0.8, 1.3, 0.6], [0.4, -0.2], [1.5, 0.7])
    return model


@pytest.mark.parametrize("direct", [False, True])
@pytest.mark.parametrize("delay", [0, 1])
def test_output_memory_forward_scan_loop_and_step_equal_the_numpy_equations(delay, direct):
    import numpy as np

    import reference_numpy as ref

    model = _om_model(delay, direct, seed=delay + 2 * direct)
    loop = copy_model(model, parallel=False)
    u = torch.randn(3, 40, 3, dtype=F64, generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        y, state = model(u)
        y_loop, _ = loop(u)
        st, steps = model.init_state(3), []
        for k in range(u.shape[1]):
            yk, st = model.step(u[:, k], st)
            steps.append(yk)
        y_half, s_half = model(u[:, :17])
        y_rest, _ = model(u[:, 17:], s_half)
    p = ref.mnn_params(model)
    om = {"M": model.out_memory.coefficient.detach().numpy(), "beta": model.out_feedback.detach().numpy()}
    want = ref.mnn_forward(u.numpy().transpose(1, 0, 2), p, delay, out_memory=om).transpose(1, 0, 2)
    np.testing.assert_allclose(y.numpy(), want, rtol=0, atol=1e-12)
    torch.testing.assert_close(y_loop, y, **TOL)
    torch.testing.assert_close(torch.stack(steps, 1), y, **TOL)
    torch.testing.assert_close(torch.cat([y_half, y_rest], 1), y, **TOL)
    for a, b in zip(st, state):
        torch.testing.assert_close(a, b, **TOL)
    # the feedback matters: the same weights without it give other outputs
    om0 = {**om, "beta": 0 * om["beta"]}
    assert np.abs(ref.mnn_forward(u.numpy().transpose(1, 0, 2), p, delay, out_memory=om0).transpose(1, 0, 2) - want).max() > 1e-3


def copy_model(model, parallel):
    other = model_from_spec(**{**model.config(), "parallel": parallel}).double()
    other.load_state_dict(model.state_dict())
    return other


@pytest.mark.parametrize("parallel", [True, False])
@pytest.mark.parametrize("delay", [0, 1])
@pytest.mark.parametrize("hidden", [(5,), (4, 3)])
def test_adjoint_gradients_with_output_memory_equal_autograd(hidden, delay, parallel):
    model = _om_model(delay, direct=True, parallel=parallel, seed=3, hidden=hidden)
    g = torch.Generator().manual_seed(8)
    B, T = 3, 11
    u = torch.randn(B, T, 3, generator=g, dtype=F64)
    y_target = torch.randn(B, T, 2, generator=g, dtype=F64)
    mask = torch.ones(B, T, dtype=F64)
    mask[0, 7:] = 0.0
    grads = _assert_adjoint_equals_autograd(model, u, y_target, mask, _random_state(model, B))
    assert {"out_memory.theta", "out_feedback"} <= set(grads)


def test_static_maps_with_output_memory_are_the_first_step_and_the_held_input_limit():
    import math

    model = _om_model(delay=0, direct=True, seed=5)
    with torch.no_grad():
        model.out_feedback.mul_(0.5)  # a contraction: |M + (1 - M) beta| < 1
    u = torch.randn(6, 3, dtype=F64, generator=torch.Generator().manual_seed(2))
    coef = float(model.output_coefficient.detach().abs().max())
    m_max = max(coef, *(float(s.memory.coefficient.detach().max()) for s in model.stages))
    T = int(math.ceil(math.log(1e-14) / math.log(m_max))) + 50
    with torch.no_grad():
        first, _ = model(u[:, None, :])
        held, _ = model(u[:, None, :].expand(-1, T, -1))
        torch.testing.assert_close(model.static(u, "first_step"), first[:, 0], rtol=0, atol=0)
        torch.testing.assert_close(model.static(u, "steady"), held[:, -1], rtol=0, atol=1e-10)


def test_output_memory_is_off_by_default_and_does_not_move_the_other_initial_weights():
    torch.manual_seed(0)
    plain = MNN(3, [5], 3)
    torch.manual_seed(0)
    om = MNN(3, [5], 3, output_memory=True)
    assert plain.out_memory is None and plain.config()["output_memory"] is False
    for name, p in plain.named_parameters():
        torch.testing.assert_close(om.state_dict()[name], p.detach(), rtol=0, atol=0)
    assert model_from_spec(**om.config()).output_memory is True
    with pytest.raises(ValueError, match="output_memory"):
        MNN(3, [5], 3, output_memory=1)
