"""The paper's "double back-propagation" (section 3; docs/paper.md section 2):
the loss J and dJ/dparameters of an :class:`~mnn_torch.nn.model.MNN` (or of a
:class:`~mnn_torch.nn.model.StaticMLP`) without autograd, by the adjoint
(Lagrange multiplier) recursions over the layers and over time.

    adjoint_gradients       the entry point: the equations, the dispatch on ``model.kind``
    mnn_adjoint             the MNN: output layer, output memory, then stage by stage
    stage_adjoint           one stage c: its gradients, the temporal and the spatial recursion
    output_memory_adjoint   the output memory neurons (``output_memory=True``)
    mlp_adjoint             the static MLP: the spatial recursion alone
    output_adjoint          J and psi^N at the (linear) output layer

The networks are told apart by their ``kind`` (``"mnn"``, ``"mlp"``, as
:func:`~mnn_torch.nn.model.model_from_spec`), so that this module does not
import :mod:`mnn_torch.nn.model`.
"""

from __future__ import annotations

from typing import Dict, Optional, Tuple

import torch
from torch import Tensor, nn

from mnn_torch.nn.base import Normalized, State
from mnn_torch.nn.loss import sse_loss
from mnn_torch.nn.memory import memory_loop, memory_scan

__all__ = ["adjoint_gradients"]


@torch.no_grad()
def adjoint_gradients(
    model: nn.Module,
    u: Tensor,
    y_target: Tensor,
    mask: Optional[Tensor] = None,
    state: Optional[State] = None,
) -> Tuple[Tensor, Dict[str, Tensor]]:
    """The paper's "double back-propagation": J and dJ/dparameters without autograd.

    Spatial recursion over layers c = N down to 0, temporal recursion over
    k = K down to 1 (here k = T-1 down to 0). Names as in the paper:
    psi^c_k is the multiplier of V^c(k), psi^mc_k that of Vm^c(k), and
    F^c_k = diag(f'(A^c(k))) = diag(V^c(k) (1 - V^c(k))) (F^N = I, linear
    output). The paper's Lagrangian L = J + sum psi^T (V - f(...)) makes its
    psi = -dJ/dV, hence its minus signs; here psi^c_k = dJ/dV^c(k) and
    psi^mc_k = dJ/dVm^c(k) (total derivatives), so every sign is +::

        psi^N_k   = out_std mask(k) (y(k) - y^d(k)) / NBC(N)             output layer
        psi^mc_k  = M^c psi^mc_(k+1) + Wm^cT F^(c+1)_k psi^(c+1)_k        temporal, psi^mc_T = 0
        psi^c_k   = (I - M^c) psi^mc_(k+d) + W^cT F^(c+1)_k psi^(c+1)_k   spatial (W^0 = 0)
        dJ/dWm^c  = sum_k F^(c+1)_k psi^(c+1)_k Vm^c(k)^T
        dJ/dW^c   = sum_k F^(c+1)_k psi^(c+1)_k V^c(k)^T
        dJ/dB^c   = sum_k F^c_k psi^c_k
        dJ/dM^c   = sum_k (Vm^c(k-1) - V^c(k-d)) psi^mc_k,   dJ/dtheta^c = M^c (1 - M^c) dJ/dM^c

    With d = 1, psi^mc_T = 0 in the spatial line: V^c(T-1) only feeds the
    next, unseen chunk. The temporal recursion is the memory recurrence run
    backwards, evaluated by :func:`memory_scan` (``reverse=True``), or by the
    loop if ``model.parallel`` is False. For a :class:`StaticMLP` only the
    spatial recursion remains.

    Args:
        model: an :class:`MNN` (or :class:`StaticMLP`).
        u: (B, T, n_in) raw inputs ((..., n_in) for a StaticMLP).
        y_target: (B, T, n_out) raw targets.
        mask: (B, T) 0/1 (padding at the end of sequences), None for all ones.
        state: initial state (no gradient flows to it); zeros when None.

    Returns:
        ``(loss, grads)``: J as in :func:`sse_loss` and a dict name -> tensor
        in the order and shapes of ``model.named_parameters()``.
    """
    if getattr(model, "anchor", None) is not None:
        raise ValueError("the adjoint gradient covers plain networks; an anchored MLP takes autograd")
    kind = getattr(model, "kind", None)
    if kind == "mlp":
        return mlp_adjoint(model, u, y_target, mask)
    if kind != "mnn":
        raise TypeError(f"adjoint_gradients supports MNN and StaticMLP, not {type(model).__name__}")
    return mnn_adjoint(model, u, y_target, mask, state)


def output_adjoint(model: Normalized, v_out: Tensor, y_target: Tensor, mask: Optional[Tensor]):
    """Loss J and psi^N = dJ/dV^N = out_std * mask * (y - y^d) / NBC(N), (..., n_out)."""
    y = model._denormalize(v_out)
    err = y - y_target
    if mask is not None:
        err = err * mask.unsqueeze(-1).to(err.dtype)
    loss = sse_loss(y, y_target, mask)
    return loss, err * (model.out_std / y.shape[-1])


def act_slope(activation: str, v: Tensor) -> Tensor:
    """f'(a) from v = f(a), for the activations whose slope v determines (the adjoint's F^c)."""
    if activation == "sigmoid":
        return v * (1.0 - v)
    if activation == "tanh":
        return 1.0 - v * v
    raise ValueError(f"the adjoint gradient supports the sigmoid and tanh activations, not {activation!r}")


def outer_sum(psi: Tensor, v: Tensor) -> Tensor:
    """sum over all leading dims of psi_k v_k^T: (..., n) x (..., m) -> (n, m)."""
    return psi.reshape(-1, psi.shape[-1]).T @ v.reshape(-1, v.shape[-1])


def mlp_adjoint(model: nn.Module, u: Tensor, y_target: Tensor,
                mask: Optional[Tensor]) -> Tuple[Tensor, Dict[str, Tensor]]:
    """:func:`adjoint_gradients` of a (plain, one-head) :class:`StaticMLP`: the spatial recursion alone,
    delta = F^c psi^c from the output layer down, F^c = f'(A^c) (:func:`act_slope`)."""
    grads: Dict[str, Tensor] = {}
    vs = model._run(model._normalize(u))
    loss, delta = output_adjoint(model, vs[-1], y_target, mask)
    for c in range(len(model.layers) - 1, -1, -1):
        layer = model.layers[c]
        grads[f"layers.{c}.weight"] = outer_sum(delta, vs[c])
        grads[f"layers.{c}.bias"] = delta.reshape(-1, delta.shape[-1]).sum(0)
        if c > 0:
            delta = (delta @ layer.weight) * act_slope(model.activation, vs[c])
    return loss, {name: grads[name] for name, _ in model.named_parameters()}


def mnn_adjoint(model: nn.Module, u: Tensor, y_target: Tensor, mask: Optional[Tensor],
                state: Optional[State]) -> Tuple[Tensor, Dict[str, Tensor]]:
    """:func:`adjoint_gradients` of an :class:`MNN`: the output layer (and its memory), then
    :func:`stage_adjoint` for c = NBCC down to 0."""
    grads: Dict[str, Tensor] = {}
    if state is None:
        state = model.init_state(u.shape[0], u.dtype, u.device)
    vs, vms, _ = model._run(model._normalize(u), state)
    # delta = F^(c+1)_k psi^(c+1)_k, starting at the linear output layer N.
    loss, delta = output_adjoint(model, vs[-1], y_target, mask)
    if model.out_memory is not None:
        delta = output_memory_adjoint(model, delta, vs[-1], vms[-1], state[-2:], grads)
    for c in range(len(model.stages) - 1, -1, -1):
        delta = stage_adjoint(model, c, delta, vms[c], vs[c], (state[2 * c], state[2 * c + 1]), grads)
    return loss, {name: grads[name] for name, _ in model.named_parameters()}


def stage_adjoint(model: nn.Module, c: int, delta: Tensor, vm: Tensor, v: Tensor,
                  start: Tuple[Tensor, Tensor], grads: Dict[str, Tensor]) -> Optional[Tensor]:
    """Stage c of an :class:`MNN` (M^c, Wm^c, W^c, B^(c+1)): its gradients into ``grads``, from
    delta = F^(c+1) psi^(c+1) (B, T, NBC(c+1)), Vm^c and V^c (B, T, NBC(c)) and the start state
    ``(Vm^c, V^c)`` before the chunk. Returns delta = F^c psi^c of layer c, None for c = 0."""
    stage = model.stages[c]
    delay = model.memory_delay
    vm_start, v_start = start
    m = stage.memory.coefficient
    grads[f"stages.{c}.wm"] = outer_sum(delta, vm)
    grads[f"stages.{c}.bias"] = delta.sum((0, 1))
    if stage.w is not None:
        grads[f"stages.{c}.w"] = outer_sum(delta, v)
    # Temporal: psi^mc_k = M^c psi^mc_(k+1) + Wm^cT delta_k.
    drive = delta @ stage.wm
    zeros = torch.zeros_like(vm_start)
    if model.parallel:
        psi_m = memory_scan(m, drive, zeros, reverse=True)
    else:
        psi_m = memory_loop(m, drive, zeros, reverse=True)
    vm_prev = torch.cat([vm_start.unsqueeze(1), vm[:, :-1]], dim=1)
    v_source = torch.cat([v_start.unsqueeze(1), v[:, :-1]], dim=1) if delay == 1 else v
    grad_m = ((vm_prev - v_source) * psi_m).sum((0, 1))
    grads[f"stages.{c}.memory.theta"] = grad_m * m * (1.0 - m)
    if c == 0:
        return None
    # Spatial: psi^c_k = (I - M^c) psi^mc_(k+d) + W^cT delta_k, then delta = F^c_k psi^c_k.
    if delay == 1:
        psi_m = torch.cat([psi_m[:, 1:], torch.zeros_like(psi_m[:, :1])], dim=1)
    psi = (1.0 - m) * psi_m
    if stage.w is not None:
        psi = psi + delta @ stage.w
    return psi * v * (1.0 - v)


def output_memory_adjoint(model: nn.Module, g: Tensor, v: Tensor, vm: Tensor, start,
                          grads: Dict[str, Tensor]) -> Tensor:
    """Adjoint of the output memory (``MNN._output_memory``) of an :class:`MNN`; returns dJ/dA^N.

    With g_k = dJ/dV^N(k) from the loss alone and lam_k = dJ/dVm^N(k) (total):

        lam_k    = (M + (I - M) beta) lam_(k+1) + beta g_k,   lam_T = 0    (reverse scan)
        dJ/dA_k  = dJ/dV^N(k) = g_k + (I - M) lam_(k+1)
        dJ/dbeta = sum_k dJ/dV^N(k) Vm^N(k),   dJ/dM = sum_k (Vm^N(k-1) - V^N(k-1)) lam_k
    """
    m, beta = model.out_memory.coefficient, model.out_feedback
    vm_start, v_start = start
    zeros = torch.zeros_like(vm_start)
    scan = memory_scan if model.parallel else memory_loop
    lam = scan(model.output_coefficient, beta * g, zeros, reverse=True)
    lam_next = torch.cat([lam[:, 1:], torch.zeros_like(lam[:, :1])], dim=1)
    delta = g + (1.0 - m) * lam_next
    grads["out_feedback"] = (delta * vm).sum((0, 1))
    vm_prev = torch.cat([vm_start.unsqueeze(1), vm[:, :-1]], dim=1)
    v_prev = torch.cat([v_start.unsqueeze(1), v[:, :-1]], dim=1)
    grads["out_memory.theta"] = ((vm_prev - v_prev) * lam).sum((0, 1)) * m * (1.0 - m)
    return delta
