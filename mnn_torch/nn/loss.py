"""The training criteria (paper Table 1 "SSE"): the paper's sum of squares
(:func:`sse_loss`), its robust (pseudo-Huber) reading (:func:`robust_terms`,
``train.loss_robust``) and the winner-takes-all loss of a network with several
heads (:func:`heads_loss`).
"""

from __future__ import annotations

from typing import Optional

import torch
import torch.nn.functional as F
from torch import Tensor

__all__ = ["LOSSES", "sse_loss", "robust_terms", "heads_loss"]

#: The training loss (``train.loss``): ``joint`` the paper's SSE on the joint
#: angles; ``task`` the same sum on W(q*) (q - q*) (mnn_torch.train.trainer.task_space_weights).
LOSSES = ("joint", "task")


def sse_loss(y: Tensor, y_target: Tensor, mask: Optional[Tensor] = None, robust: Optional[float] = None) -> Tensor:
    """The paper's training criterion (Table 1 "SSE").

        J = 1/NBC(N) sum_s J_s,   J_s = 1/2 sum_{b,k} mask[b,k] (y_s[b,k] - y_s^d[b,k])^2

    Args:
        y, y_target: (..., n_out) outputs and targets (raw units).
        mask: (...) weights, 0/1 for padding; None means all ones.
        robust: None for the squares; else each point's term goes through
            :func:`robust_terms` with this error scale (``train.loss_robust``).

    Returns:
        Scalar J.
    """
    sq = (y - y_target).square()
    if robust is not None:
        per = robust_terms(0.5 * sq.sum(-1) / y.shape[-1], robust, y.shape[-1])
        return per.sum() if mask is None else (per * mask.to(per.dtype)).sum()
    if mask is not None:
        sq = sq * mask.unsqueeze(-1).to(sq.dtype)
    return 0.5 * sq.sum() / y.shape[-1]


def robust_terms(e: Tensor, scale: float, n: int) -> Tensor:
    """Pseudo-Huber of per-point loss terms e = 1/2 |d|^2 / n (``train.loss_robust``).

        rho(e) = 2 c (sqrt(1 + e / c) - 1),   c = 1/2 scale^2 / n

    rho(e) = e - e^2 / (4 c) + ... for |d| << scale (the squares, so the optimum of a fit
    that reaches the targets is unchanged) and 2 sqrt(c e) = |d| scale / n for |d| >> scale
    (linear in the error): the few points whose error is far above the rest (the targets
    beside a jump of the map, a rare branch) no longer dominate the gradient, which
    then goes to the bulk's accuracy. Computed as 2 e / (1 + sqrt(1 + e / c)), the same
    value without the cancellation of sqrt(1 + e / c) - 1 for small e in float32.
    """
    c = 0.5 * scale * scale / n
    return 2.0 * e / (1.0 + torch.sqrt(1.0 + e / c))


def heads_loss(q: Tensor, logit: Tensor, y_target: Tensor, mask: Optional[Tensor] = None,
               w: Optional[Tensor] = None, relax: float = 0.0, gate_weight: float = 0.0,
               robust: Optional[float] = None) -> Tensor:
    """The winner-takes-all loss of a network with k heads (``StaticMLP(heads=k)``).

    Each target's loss is that of its best head (:func:`sse_loss`'s per-point term, on
    W (q - y) with ``w``), so each head learns one branch of a map with jumps instead of
    their average; ``relax`` (0..1) moves that much of the weight onto the mean over the
    heads (so no head starts dead); the gate learns, by cross-entropy weighted by
    ``gate_weight``, which head wins.

    Args:
        q: (..., k, n) every head's raw answer; logit: (..., k) the gate's.
        y_target: (..., n); mask: (...) weights, None all ones; w: (..., n, n) or None.
        robust: None, or each head's term through :func:`robust_terms` with this scale.
    Returns:
        Scalar loss.
    """
    d = q - y_target.unsqueeze(-2)
    if w is not None:
        d = d @ w.transpose(-1, -2)  # (W d_k) for every head k, one batched product
    e = 0.5 * d.square().sum(-1) / q.shape[-1]  # (..., k)
    if robust is not None:
        e = robust_terms(e, robust, q.shape[-1])  # increasing in e: the same winner
    best, win = e.min(-1)
    per = (1.0 - relax) * best + relax * e.mean(-1)
    if gate_weight:
        k = logit.shape[-1]
        ce = F.cross_entropy(logit.reshape(-1, k), win.reshape(-1), reduction="none").reshape(win.shape)
        per = per + gate_weight * ce
    if mask is not None:
        per = per * mask.to(per.dtype)
    return per.sum()
