"""Memory neurons: the per-channel first-order recurrence of the MNN.

Paper section 3 ("Generalized MNN equations", after Sastry et al. 1994; see
docs/paper.md section 2). Every neuron of the input and hidden layers has a
memory neuron attached by a unit time delay:

    Vm^c(k) = M^c Vm^c(k-1) + (I - M^c) V^c(k-1),      M^c = diag(W^bc) in [0, 1]

Per channel this is the linear recurrence ``h_k = a h_(k-1) + b_k`` with
``a = M`` and ``b_k = (1 - M) V(k - d)``. There is no other feedback in the
network, so the recurrence can be evaluated in parallel over time:

* :func:`memory_loop` -- the reference step loop, one python step per k;
* :func:`memory_scan` -- a log-depth Hillis-Steele doubling scan with the
  integer powers ``a^(2^l)`` (no division by ``a`` or ``1 - a``, so ``a = 0``
  and ``a = 1`` are exact). Its backward pass is the adjoint
  recurrence ``lambda_k = a lambda_(k+1) + dL/dh_k`` run backwards in time by
  the same scan (the paper's temporal back-propagation of ``psi^mc``);
* :class:`MemoryNeurons` -- the learnable coefficients of one layer.

Tensors are batch-first: sequences are ``(B, T, C)``.
"""

from __future__ import annotations

from typing import List, Optional, Tuple

import torch
from torch import Tensor, nn

__all__ = ["memory_loop", "memory_scan", "MemoryNeurons", "MemoryState"]

MemoryState = Tuple[Tensor, Tensor]
"""``(Vm_last, V_last)``: the memory output and the layer output at the last
time step seen, each ``(B, C)``."""

#: Bounds of the initial memory coefficient (``MemoryNeurons.reset_parameters``).
INIT_COEFFICIENT_RANGE = (0.05, 0.95)


def memory_loop(a: Tensor, b: Tensor, h0: Tensor, *, reverse: bool = False) -> Tensor:
    """Reference step loop for ``h_k = a * h_(k-1) + b_k``.

    Args:
        a: (C,) per-channel coefficient (anything broadcasting to ``(B, C)``).
        b: (B, T, C) inputs.
        h0: (B, C) state before the first step, ``h_(-1)``.
        reverse: run backwards in time instead: ``h_k = a * h_(k+1) + b_k``
            with ``h_T = h0`` (the adjoint recurrence).

    Returns:
        (B, T, C) the sequence ``h_0 .. h_(T-1)``.
    """
    if b.shape[1] == 0:
        return b.clone()
    # unbind (not b[:, k]) keeps the autograd backward O(T): one stack, not T scatters.
    inputs = b.unbind(dim=1)
    out = []
    h = h0
    for b_k in reversed(inputs) if reverse else inputs:
        h = a * h + b_k
        out.append(h)
    if reverse:
        out.reverse()
    return torch.stack(out, dim=1)


def _level_powers(a: Tensor, T: int) -> List[Tensor]:
    """The coefficients ``a^(2^l)`` of the L = ceil(log2 T) doubling levels, each like ``a``.

    Level 0 is ``a`` itself; the others are integer powers (``0^n = 0`` and
    ``1^n = 1`` exactly; autograd's pow derivative is right at 0 for n >= 2,
    not for n = 1). Powers below sqrt(finfo.tiny) (1e-154 in float64, 1e-19
    in float32) are flushed to 0: they are far under the rounding of any term
    they multiply, and the flush keeps subnormal numbers, ~50x slower on
    CPUs, out of the scan.
    """
    levels = (T - 1).bit_length()
    if levels <= 1:
        return [a] * levels
    exponents = 2.0 ** torch.arange(1, levels, dtype=a.dtype, device=a.device)
    powers = torch.pow(a.unsqueeze(0), exponents.view(-1, *([1] * a.dim())))
    powers = powers.masked_fill(powers < torch.finfo(a.dtype).tiny ** 0.5, 0.0)
    return [a, *powers.unbind(0)]


def _doubling_scan_(
    h: Tensor, a: Tensor, h0: Optional[Tensor], reverse: bool, powers: List[Tensor]
) -> Tensor:
    """In-place Hillis-Steele scan: ``h`` holds ``b`` on entry, the result on exit.

    After level ``l`` (shift ``s = 2^l``), ``h_k`` holds the sum of the last
    ``2s`` terms ``a^j b_(k-j)``, and the shifted block enters with weight
    ``powers[l] = a^s``. Each level reads the old values into one reused
    buffer before writing, so the overlapping slices are safe and no level
    allocates. ``h0 = None`` means a zero initial state.
    """
    T = h.shape[1]
    if h0 is not None:
        h[:, T - 1 if reverse else 0].addcmul_(a, h0)
    buffer = torch.empty_like(h)
    for level, power in enumerate(powers):
        shift = 1 << level
        shifted = buffer[:, : T - shift]
        if reverse:
            torch.mul(h[:, shift:], power, out=shifted)
            h[:, : T - shift] += shifted
        else:
            torch.mul(h[:, : T - shift], power, out=shifted)
            h[:, shift:] += shifted
    return h


def _doubling_scan(a: Tensor, b: Tensor, h0: Tensor, reverse: bool) -> Tensor:
    """Out-of-place doubling scan, differentiable by plain autograd."""
    if reverse:
        return _doubling_scan(a, b.flip(1), h0, False).flip(1)
    T = b.shape[1]
    h = torch.cat([b[:, :1] + (a * h0).unsqueeze(1), b[:, 1:]], dim=1)
    for level, power in enumerate(_level_powers(a, T)):
        shift = 1 << level
        h = torch.cat([h[:, :shift], h[:, shift:] + power * h[:, : T - shift]], dim=1)
    return h


class _MemoryScan(torch.autograd.Function):
    """Doubling scan whose backward is the adjoint scan run the other way.

    For ``h_k = a h_(k-1) + b_k`` and a loss L with ``g_k = dL/dh_k``:

        lambda_k = a lambda_(k+1) + g_k,   lambda_T = 0
        dL/db_k  = lambda_k,   dL/dh0 = a lambda_0,   dL/da = sum_k lambda_k h_(k-1)

    Under ``create_graph`` the backward is written with ``_MemoryScan`` itself
    and plain tensor ops, so it is differentiable again (double backward
    works); otherwise it scans in place, reusing the forward's powers.
    """

    @staticmethod
    def forward(ctx, a: Tensor, b: Tensor, h0: Tensor, reverse: bool) -> Tensor:
        powers = _level_powers(a, b.shape[1])
        h = b.clone(memory_format=torch.contiguous_format)
        _doubling_scan_(h, a, h0, reverse, powers)
        ctx.reverse = reverse
        ctx.powers = powers
        ctx.save_for_backward(a, h0, h)
        return h

    @staticmethod
    def backward(ctx, grad_h: Tensor):
        a, h0, h = ctx.saved_tensors
        reverse = ctx.reverse
        need_a, need_b, need_h0, _ = ctx.needs_input_grad
        if torch.is_grad_enabled():  # create_graph: keep the adjoint differentiable
            lam = _MemoryScan.apply(a, grad_h, torch.zeros_like(grad_h[:, 0]), not reverse)
        else:
            lam = grad_h.clone(memory_format=torch.contiguous_format)
            _doubling_scan_(lam, a, None, not reverse, ctx.powers)
        grad_a = grad_b = grad_h0 = None
        if need_a:
            if reverse:
                h_pred = torch.cat([h[:, 1:], h0.expand_as(h[:, 0]).unsqueeze(1)], dim=1)
            else:
                h_pred = torch.cat([h0.expand_as(h[:, 0]).unsqueeze(1), h[:, :-1]], dim=1)
            grad_a = (lam * h_pred).sum(dim=1).sum_to_size(a.shape)
        if need_b:
            grad_b = lam
        if need_h0:
            first = lam[:, -1] if reverse else lam[:, 0]
            grad_h0 = (a * first).sum_to_size(h0.shape)
        return grad_a, grad_b, grad_h0, None


def memory_scan(
    a: Tensor, b: Tensor, h0: Tensor, *, reverse: bool = False, adjoint: bool = True
) -> Tensor:
    """``h_k = a * h_(k-1) + b_k`` for all k at once (log2(T) doubling levels).

    Same result as :func:`memory_loop` up to rounding. Only integer powers
    ``a^(2^l)`` are formed, never ``1 / a``, ``log a`` or ``1 / (1 - a)``, so
    ``a`` exactly 0 or 1 (and anything near them) is safe.

    Args:
        a: (C,) per-channel coefficient (anything broadcasting to ``(B, C)``).
        b: (B, T, C) inputs.
        h0: (B, C) state before the first step, ``h_(-1)``.
        reverse: run backwards in time: ``h_k = a * h_(k+1) + b_k``, ``h_T = h0``.
        adjoint: backward pass by the hand-written adjoint scan (True, faster)
            or by autograd through the doubling levels (False).

    Returns:
        (B, T, C) the sequence ``h_0 .. h_(T-1)``. Differentiable w.r.t.
        ``a``, ``b`` and ``h0``.
    """
    if b.shape[1] == 0:
        return b.clone()
    if adjoint:
        return _MemoryScan.apply(a, b, h0, reverse)
    return _doubling_scan(a, b, h0, reverse)


class MemoryNeurons(nn.Module):
    """The memory neurons of one layer: ``C`` learnable coefficients ``M``.

    Paper equation (input layer; hidden layers alike)::

        Vm(k) = M Vm(k-1) + (I - M) V(k-1)          (delay = 1, the paper)
        Vm(k) = M Vm(k-1) + (I - M) V(k)            (delay = 0)

    With ``delay = 1`` the memory holds V up to k-1 (the literal paper
    equation); with ``delay = 0`` it also sees the current V(k).

    ``M`` must stay in [0, 1] (paper: "M^c = diag(W^bc)" with a feedback
    weight in [0, 1]). It is reparametrised as ``M = sigmoid(theta)``, so
    every gradient step keeps it in [0, 1]; the ends 0 and 1 are limits.
    ``theta`` is initialised from ``M0 ~ U[0, 1]`` clipped to [0.05, 0.95]
    (so ``|theta| <= 2.94`` and the sigmoid is not saturated at the start):
    ``theta = logit(M0)``.

    Args:
        n_channels: C, the number of neurons of the layer.
        delay: d in {1, 0}, see above.
        parallel: evaluate sequences with :func:`memory_scan` (True) or the
            reference :func:`memory_loop` (False).
    """

    def __init__(self, n_channels: int, delay: int = 1, parallel: bool = True) -> None:
        super().__init__()
        if delay not in (0, 1):
            raise ValueError(f"memory delay must be 0 or 1, got {delay!r}")
        if n_channels < 1:
            raise ValueError(f"n_channels must be >= 1, got {n_channels!r}")
        self.n_channels = int(n_channels)
        self.delay = int(delay)
        self.parallel = bool(parallel)
        self.theta = nn.Parameter(torch.empty(self.n_channels))
        self.reset_parameters()

    @property
    def coefficient(self) -> Tensor:
        """(C,) the memory coefficient ``M = sigmoid(theta)`` in [0, 1]."""
        return torch.sigmoid(self.theta)

    @torch.no_grad()
    def reset_parameters(self, generator: Optional[torch.Generator] = None) -> None:
        """``theta = logit(clip(U[0, 1], 0.05, 0.95))`` (global RNG or ``generator``)."""
        device = generator.device if generator is not None else self.theta.device
        m0 = torch.rand(self.n_channels, generator=generator, dtype=self.theta.dtype, device=device)
        self.theta.copy_(torch.logit(m0.clamp(*INIT_COEFFICIENT_RANGE)))

    def init_state(
        self,
        batch: int,
        dtype: Optional[torch.dtype] = None,
        device: Optional[torch.device] = None,
    ) -> MemoryState:
        """Zero state ``(Vm_last, V_last)``, each (batch, C)."""
        dtype = self.theta.dtype if dtype is None else dtype
        device = self.theta.device if device is None else device
        zeros = torch.zeros(batch, self.n_channels, dtype=dtype, device=device)
        return zeros, zeros

    def forward(self, v: Tensor, state: Optional[MemoryState] = None) -> Tuple[Tensor, MemoryState]:
        """Memory outputs over a sequence.

        Args:
            v: (B, T, C) layer outputs V(0..T-1).
            state: ``(Vm(-1), V(-1))``, each (B, C); zeros when None.

        Returns:
            ``(vm, state)``: vm (B, T, C) the memory outputs Vm(0..T-1), and
            the new state ``(Vm(T-1), V(T-1))``. ``V_last`` is kept for
            ``delay = 0`` too (unused there) so the state layout is uniform.
        """
        if state is None:
            state = self.init_state(v.shape[0], v.dtype, v.device)
        vm_last, v_last = state
        if v.shape[1] == 0:
            return v.clone(), (vm_last, v_last)
        m = self.coefficient
        if self.delay == 1:
            source = torch.cat([v_last.unsqueeze(1), v[:, :-1]], dim=1)
        else:
            source = v
        b = (1.0 - m) * source
        if self.parallel:
            vm = memory_scan(m, b, vm_last)
        else:
            vm = memory_loop(m, b, vm_last)
        return vm, (vm[:, -1], v[:, -1])

    def first_step(self, v: Tensor) -> Tensor:
        """Vm(0) from the zero state for layer outputs V(0) (..., C): ``(1 - M) V(0)``
        with ``delay = 0``, zeros with ``delay = 1`` (it holds V(-1) = 0). The
        same arithmetic as :meth:`forward` at k = 0, so the values are equal bit for bit."""
        if self.delay == 1:
            return torch.zeros_like(v)
        return (1.0 - self.coefficient) * v

    def step(self, v_k: Tensor, state: MemoryState) -> Tuple[Tensor, MemoryState]:
        """One time step: v_k (B, C), state ``(Vm(k-1), V(k-1))`` -> ``(Vm(k), (Vm(k), V(k)))``."""
        vm_prev, v_prev = state
        source = v_prev if self.delay == 1 else v_k
        vm = torch.lerp(source, vm_prev, torch.sigmoid(self.theta))
        return vm, (vm, v_k)

    def extra_repr(self) -> str:
        return f"n_channels={self.n_channels}, delay={self.delay}, parallel={self.parallel}"
