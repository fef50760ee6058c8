"""Tests for mnn_torch.nn.memory: the memory-neuron recurrence and its parallel scan."""

import math

import pytest
import torch

from mnn_torch.nn.memory import MemoryNeurons, memory_loop, memory_scan

F64 = torch.float64
TOL = dict(rtol=1e-12, atol=1e-12)


def _coefficients(n_random: int, generator: torch.Generator) -> torch.Tensor:
    """Exact 0 and 1, values near both, and random ones in (0, 1)."""
    special = torch.tensor([0.0, 1.0, 1e-12, 1e-6, 1.0 - 1e-12, 1.0 - 1e-6], dtype=F64)
    return torch.cat([special, torch.rand(n_random, generator=generator, dtype=F64)])


def _values_and_grads(fn, a, b, h0, weights):
    leaves = [x.detach().clone().requires_grad_(True) for x in (a, b, h0)]
    h = fn(*leaves)
    grads = torch.autograd.grad((h * weights).sum(), leaves)
    return h.detach(), grads


@pytest.mark.parametrize("reverse", [False, True])
@pytest.mark.parametrize("adjoint", [True, False])
@pytest.mark.parametrize("T", [1, 2, 3, 17, 1000, 5000])
def test_scan_matches_loop_values_and_gradients(T, adjoint, reverse):
    g = torch.Generator().manual_seed(T)
    a = _coefficients(4, g)
    B, C = 2, a.shape[0]
    b = torch.randn(B, T, C, generator=g, dtype=F64)
    h0 = torch.randn(B, C, generator=g, dtype=F64)
    weights = torch.randn(B, T, C, generator=g, dtype=F64)
    h_loop, g_loop = _values_and_grads(lambda *x: memory_loop(*x, reverse=reverse), a, b, h0, weights)
    h_scan, g_scan = _values_and_grads(
        lambda *x: memory_scan(*x, reverse=reverse, adjoint=adjoint), a, b, h0, weights
    )
    torch.testing.assert_close(h_scan, h_loop, **TOL)
    for name, got, want in zip(("a", "b", "h0"), g_scan, g_loop):
        scale = 1.0 + want.abs().max()  # dL/da sums T products: compare relative to its size
        torch.testing.assert_close(got / scale, want / scale, **TOL, msg=f"gradient w.r.t. {name}")


def test_scan_with_zero_coefficient_is_exactly_the_input():
    g = torch.Generator().manual_seed(0)
    b = torch.randn(3, 50, 4, generator=g, dtype=F64, requires_grad=True)
    h0 = torch.randn(3, 4, generator=g, dtype=F64, requires_grad=True)
    a = torch.zeros(4, dtype=F64, requires_grad=True)
    h = memory_scan(a, b, h0)
    assert torch.equal(h, b)
    grad_a, grad_b, grad_h0 = torch.autograd.grad(h.sum(), (a, b, h0))
    assert torch.equal(grad_b, torch.ones_like(b))
    assert torch.equal(grad_h0, torch.zeros_like(h0))
    # dh_k/da at a = 0 is h_(k-1) = b_(k-1) (h0 for k = 0).
    torch.testing.assert_close(grad_a, h0.sum(0) + b[:, :-1].sum((0, 1)), **TOL)


def test_scan_with_unit_coefficient_is_a_cumulative_sum():
    g = torch.Generator().manual_seed(1)
    b = torch.randn(2, 300, 3, generator=g, dtype=F64)
    h0 = torch.randn(2, 3, generator=g, dtype=F64)
    a = torch.ones(3, dtype=F64, requires_grad=True)
    h = memory_scan(a, b, h0)
    torch.testing.assert_close(h, h0.unsqueeze(1) + b.cumsum(1), **TOL)
    (grad_a,) = torch.autograd.grad(h.sum(), a)
    assert torch.isfinite(grad_a).all()


@pytest.mark.parametrize("adjoint", [True, False])
def test_scan_is_finite_and_matches_loop_near_zero_and_one(adjoint):
    eps = torch.tensor([1e-300, 1e-15, 1e-8], dtype=F64)
    a = torch.cat([eps, 1.0 - eps[1:], torch.tensor([1.0 - 2.0**-52], dtype=F64)])
    g = torch.Generator().manual_seed(2)
    b = torch.randn(1, 2000, a.shape[0], generator=g, dtype=F64)
    h0 = torch.randn(1, a.shape[0], generator=g, dtype=F64)
    weights = torch.randn_like(b)
    h_scan, g_scan = _values_and_grads(lambda *x: memory_scan(*x, adjoint=adjoint), a, b, h0, weights)
    h_loop, g_loop = _values_and_grads(memory_loop, a, b, h0, weights)
    assert all(torch.isfinite(x).all() for x in (h_scan, *g_scan))
    torch.testing.assert_close(h_scan, h_loop, **TOL)
    for got, want in zip(g_scan, g_loop):
        scale = 1.0 + want.abs().max()
        torch.testing.assert_close(got / scale, want / scale, **TOL)


@pytest.mark.parametrize("reverse", [False, True])
def test_scan_adjoint_passes_gradcheck_and_gradgradcheck(reverse):
    g = torch.Generator().manual_seed(3)
    a = torch.rand(3, generator=g, dtype=F64, requires_grad=True)
    b = torch.randn(2, 6, 3, generator=g, dtype=F64, requires_grad=True)
    h0 = torch.randn(2, 3, generator=g, dtype=F64, requires_grad=True)

    def fn(a, b, h0):
        return memory_scan(a, b, h0, reverse=reverse)

    assert torch.autograd.gradcheck(fn, (a, b, h0))
    assert torch.autograd.gradgradcheck(fn, (a, b, h0))


def test_scan_of_empty_sequence_is_empty():
    b = torch.zeros(2, 0, 3)
    assert memory_scan(torch.rand(3), b, torch.zeros(2, 3)).shape == (2, 0, 3)
    assert memory_loop(torch.rand(3), b, torch.zeros(2, 3)).shape == (2, 0, 3)


def test_initial_coefficient_is_within_clipped_range():
    torch.manual_seed(0)
    m = MemoryNeurons(10_000).coefficient
    assert m.min() >= 0.05 - 1e-6 and m.max() <= 0.95 + 1e-6
    assert m.min() < 0.06 and m.max() > 0.94  # the clip is reached, the draw spans [0, 1]


def test_initialisation_is_deterministic_under_manual_seed():
    torch.manual_seed(5)
    first = MemoryNeurons(7).theta.detach().clone()
    torch.manual_seed(5)
    assert torch.equal(MemoryNeurons(7).theta.detach(), first)


def test_coefficient_stays_in_unit_interval_after_large_gradient_steps():
    torch.manual_seed(0)
    layer = MemoryNeurons(6)
    opt = torch.optim.SGD(layer.parameters(), lr=1e4)
    v = torch.randn(4, 20, 6)
    target = torch.randn(4, 20, 6) * 10.0
    for sign in (1.0, -1.0, 1.0):
        for _ in range(5):
            opt.zero_grad()
            vm, _ = layer(v)
            (sign * ((vm - target) ** 2).sum()).backward()
            opt.step()
            m = layer.coefficient
            assert torch.isfinite(m).all()
            assert (m >= 0.0).all() and (m <= 1.0).all()
    assert layer.theta.detach().abs().max() > 100.0  # the steps really were large


@pytest.mark.parametrize(
    "delay, expected",
    [
        # Vm(k) = M Vm(k-1) + (1 - M) V(k-1), Vm(-1) = V(-1) = 0, M = 1/2, V = 1, 2, 3.
        (1, [0.0, 0.5, 0.5 * 0.5 + 0.5 * 2.0]),
        # Vm(k) = M Vm(k-1) + (1 - M) V(k).
        (0, [0.5, 0.5 * 0.5 + 0.5 * 2.0, 0.5 * 1.25 + 0.5 * 3.0]),
    ],
)
@pytest.mark.parametrize("parallel", [True, False])
def test_delay_semantics_on_hand_computed_three_steps(delay, expected, parallel):
    layer = MemoryNeurons(2, delay=delay, parallel=parallel).double()
    with torch.no_grad():
        layer.theta.copy_(torch.tensor([0.0, math.log(3.0)], dtype=F64))  # M = 1/2 and M = 3/4
    v = torch.tensor([[[1.0, 4.0], [2.0, 8.0], [3.0, 12.0]]], dtype=F64)
    vm, (vm_last, v_last) = layer(v)
    torch.testing.assert_close(vm[0, :, 0], torch.tensor(expected, dtype=F64), **TOL)
    # Second channel, M = 3/4: delay 1 -> 0, 1, 0.75 + 2; delay 0 -> 1, 0.75 + 2, 2.0625 + 3.
    second = [0.0, 1.0, 2.75] if delay == 1 else [1.0, 2.75, 0.75 * 2.75 + 3.0]
    torch.testing.assert_close(vm[0, :, 1], torch.tensor(second, dtype=F64), **TOL)
    assert torch.equal(vm_last, vm[:, -1]) and torch.equal(v_last, v[:, -1])


@pytest.mark.parametrize("delay", [0, 1])
def test_memory_in_chunks_with_state_equals_whole_and_step_loop(delay):
    torch.manual_seed(1)
    layer = MemoryNeurons(5, delay=delay).double()
    v = torch.randn(3, 40, 5, dtype=F64)
    state = (torch.randn(3, 5, dtype=F64), torch.randn(3, 5, dtype=F64))
    whole, whole_state = layer(v, state)
    first, mid_state = layer(v[:, :13], state)
    second, end_state = layer(v[:, 13:], mid_state)
    torch.testing.assert_close(torch.cat([first, second], 1), whole, **TOL)
    for x, y in zip(end_state, whole_state):
        torch.testing.assert_close(x, y, **TOL)
    steps, s = [], state
    for k in range(v.shape[1]):
        vm_k, s = layer.step(v[:, k], s)
        steps.append(vm_k)
    torch.testing.assert_close(torch.stack(steps, 1), whole, **TOL)


def test_parallel_and_loop_memory_neurons_agree_with_gradients():
    torch.manual_seed(2)
    fast = MemoryNeurons(4, parallel=True).double()
    slow = MemoryNeurons(4, parallel=False).double()
    slow.load_state_dict(fast.state_dict())
    v = torch.randn(2, 64, 4, dtype=F64)
    out_fast, _ = fast(v)
    out_slow, _ = slow(v)
    torch.testing.assert_close(out_fast, out_slow, **TOL)
    (g_fast,) = torch.autograd.grad(out_fast.square().sum(), fast.theta)
    (g_slow,) = torch.autograd.grad(out_slow.square().sum(), slow.theta)
    torch.testing.assert_close(g_fast, g_slow, **TOL)


def test_invalid_delay_is_rejected():
    with pytest.raises(ValueError, match="delay"):
        MemoryNeurons(3, delay=2)
