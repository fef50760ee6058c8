"""Goldstein step-size rule as a ``torch.optim.Optimizer`` (paper section 3.1, end).

The MNN of Daachi et al. (ICAR 2003) is trained by ``W <- W + eta P`` with
``P = -grad J`` and a step size ``eta`` chosen by the Goldstein rule. With
``g(eta) = J(W + eta P)`` and ``g'(0) = grad J . P < 0``, ``0 < xi1 < xi2 < 1``:

    a) eta_min = 0, eta_max = 10; compute g(0), g'(0); choose an initial eta
    b) if g(eta) <  g(0) + xi1 eta g'(0) go to (c), else eta_max = eta, go to (d)   (9)
    c) if g(eta) >= g(0) + xi2 eta g'(0) stop: eta accepted, else eta_min = eta    (10)
    d) select a new eta in [eta_min, eta_max] and return to (b)

(9) keeps eta from being too large, (10) keeps it from being too small.

Reading of the source: the raw text's garbled step (c) reads
"if g(eta) >= g(0) + xi2 eta g'(0) End (10) ... else eta_min = eta", which is
the inequality above; the clean page and the raw text agree.

The paper leaves (a) and (d) open. The choices made here: the initial eta
makes the predicted first-order decrease equal to that of the previous
accepted step, ``eta_prev g'_prev(0) / g'(0)`` (Nocedal & Wright, eq. 3.60),
which adapts to the change of scale between a conjugate-gradient direction and
a restart; ``eta_init`` on the first step, and 1 for an L-BFGS direction, whose
natural scale is the quasi-Newton step. On the test problems this used 30-50 %
fewer evaluations than ``eta_prev * grow`` for "sd" and made "cg" converge on
Rosenbrock. The new eta of (d) is the midpoint of the bracket once (9) has
lowered its upper end, else ``eta * grow`` capped at ``eta_max``
(extrapolation).

Besides the paper's steepest descent (``direction="sd"``), the same line search
drives Polak-Ribiere+ nonlinear conjugate gradient (``"cg"``) and L-BFGS
(``"lbfgs"``) directions. The optimizer mirrors ``torch.optim.LBFGS``: a single
parameter group, a closure that re-evaluates the loss, and all counters and
direction memory in ``self.state`` so that ``state_dict()`` round-trips.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass
from typing import Any, Callable, Optional, cast

import torch
from torch import Tensor
from torch.optim import Optimizer

from ..config import DIRECTIONS  # the search directions, stated in config

__all__ = ["Goldstein"]


@dataclass(frozen=True)
class _SearchResult:
    """Outcome of one Goldstein line search (:func:`_goldstein_search`).

    The first eta where (9) and (10) both hold is accepted. If (9) holds at the
    initial eta_hi and (10) fails there, that eta is accepted with
    ``at_upper_bound``. If the cap is reached (or the bracket collapses) the
    tried eta with the lowest g among those satisfying (9) is accepted with
    ``hit_cap`` and ``condition_10=False``; if no tried eta satisfies (9) the
    result is ``eta=0`` with ``condition_9=False``: a failure, the caller must
    not move.

    Attributes:
        eta: accepted step size; 0.0 when the search failed (do not move).
        loss: g(eta) at the accepted eta (g(0) when the search failed).
        evals: number of evaluations of g made by the search.
        last_eta: eta of the last evaluation of g (None if g was never called).
        condition_9: (9), sufficient decrease, holds at the accepted eta.
        condition_10: (10), step not too small, holds at the accepted eta.
        at_upper_bound: accepted at the initial upper bound eta_max, where (9)
            holds and (10) fails: the bracket allows no longer step.
        hit_cap: the search ended without (10) holding because the
            ``max_evals`` cap was reached or the bracket collapsed to floating
            point resolution.
    """

    eta: float
    loss: float
    evals: int
    last_eta: Optional[float]
    condition_9: bool
    condition_10: bool
    at_upper_bound: bool
    hit_cap: bool


def _goldstein_search(
    phi: Callable[[float], float],
    g0: float,
    dg0: float,
    eta: float,
    eta_lo: float,
    eta_hi: float,
    xi1: float,
    xi2: float,
    max_evals: int,
    grow: float,
) -> _SearchResult:
    """Goldstein rule (paper section 3.1, steps a-d) on a scalar function.

    Pure: it only calls ``phi`` and never touches parameters or state.

    Args:
        phi: eta -> g(eta) = J(W + eta P) as a Python float; NaN and inf
            fail (9), so they shrink the bracket like any too-long step.
        g0: g(0).
        dg0: g'(0) = grad J . P, which must be < 0 (a descent direction).
        eta: initial step size, clipped into [eta_lo, eta_hi].
        eta_lo, eta_hi: the initial bracket (the paper's eta_min = 0,
            eta_max = 10).
        xi1, xi2: constants of (9) and (10), 0 < xi1 < xi2 < 1.
        max_evals: cap on the number of evaluations of ``phi`` (>= 1).
        grow: extrapolation factor (> 1), used while eta_hi is still the
            initial upper bound.

    Returns:
        ``_SearchResult``, which says which eta is accepted.
    """
    eta_top = eta_hi
    eta = min(max(eta, eta_lo), eta_hi)
    hi_lowered = False
    best: Optional[tuple] = None
    last_eta: Optional[float] = None
    evals = 0
    while evals < max_evals:
        loss = phi(eta)
        evals += 1
        last_eta = eta
        if loss < g0 + xi1 * eta * dg0:  # (9): sufficient decrease, go to (c)
            if best is None or loss < best[1]:
                best = (eta, loss)
            if loss >= g0 + xi2 * eta * dg0:  # (10): not too small, accept
                return _SearchResult(eta, loss, evals, eta, True, True, False, False)
            if not hi_lowered and eta >= eta_top:
                return _SearchResult(eta, loss, evals, eta, True, False, True, False)
            eta_lo = eta
        else:
            eta_hi = eta
            hi_lowered = True
        next_eta = _next_eta(eta, eta_lo, eta_hi, hi_lowered, grow)
        if next_eta is None:
            break  # bracket narrower than floating point resolution
        eta = next_eta
    if best is not None:
        return _SearchResult(best[0], best[1], evals, last_eta, True, False, False, True)
    return _SearchResult(0.0, g0, evals, last_eta, False, False, False, True)


def _next_eta(eta: float, eta_lo: float, eta_hi: float, hi_lowered: bool, grow: float) -> Optional[float]:
    """Step (d): bisect once (9) has lowered the upper end, else extrapolate
    (``eta * grow`` capped at eta_hi). None when the midpoint is not inside the
    bracket (narrower than floating point resolution)."""
    if hi_lowered:
        eta = 0.5 * (eta_lo + eta_hi)
        if not eta_lo < eta < eta_hi:
            return None
        return eta
    return min(eta * grow, eta_hi)


def _as_float(loss: Any) -> float:
    """The closure's loss as a Python float (one host sync for a tensor)."""
    return float(loss.detach()) if isinstance(loss, Tensor) else float(loss)


def _is_real(value: Any) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


def _is_int(value: Any) -> bool:
    return isinstance(value, numbers.Integral) and not isinstance(value, bool)


def _validate(
    eta_init: float,
    eta_min: float,
    eta_max: float,
    xi1: float,
    xi2: float,
    max_evals: int,
    direction: str,
    history_size: int,
    grow: float,
) -> None:
    """Raise ValueError naming the first invalid hyperparameter."""
    for name, value in (
        ("eta_init", eta_init),
        ("eta_min", eta_min),
        ("eta_max", eta_max),
        ("xi1", xi1),
        ("xi2", xi2),
        ("grow", grow),
    ):
        if not _is_real(value) or not math.isfinite(value):
            raise ValueError(f"{name} must be a finite real number, got {name}={value!r}")
    if eta_min < 0:
        raise ValueError(f"eta_min must be >= 0, got eta_min={eta_min}")
    if eta_max <= eta_min:
        raise ValueError(
            f"eta_max must be > eta_min, got eta_max={eta_max}, eta_min={eta_min}"
        )
    if not eta_min < eta_init <= eta_max:
        raise ValueError(
            f"eta_init must satisfy eta_min < eta_init <= eta_max, got "
            f"eta_init={eta_init}, eta_min={eta_min}, eta_max={eta_max}"
        )
    if not 0 < xi1 < 1:
        raise ValueError(f"xi1 must satisfy 0 < xi1 < 1, got xi1={xi1}")
    if not 0 < xi2 < 1:
        raise ValueError(f"xi2 must satisfy 0 < xi2 < 1, got xi2={xi2}")
    if not xi1 < xi2:
        raise ValueError(
            f"xi1 must satisfy 0 < xi1 < xi2 < 1, got xi1={xi1}, xi2={xi2}"
        )
    if not _is_int(max_evals) or max_evals < 1:
        raise ValueError(f"max_evals must be an integer >= 1, got max_evals={max_evals!r}")
    if direction not in DIRECTIONS:
        raise ValueError(
            f"direction must be one of {', '.join(map(repr, DIRECTIONS))}, "
            f"got direction={direction!r}"
        )
    if not _is_int(history_size) or history_size < 1:
        raise ValueError(
            f"history_size must be an integer >= 1, got history_size={history_size!r}"
        )
    if grow <= 1:
        raise ValueError(f"grow must be > 1, got grow={grow}")


class Goldstein(Optimizer):
    """Line-search descent with the Goldstein step-size rule (paper eqs. (9), (10)).

    Each ``step`` evaluates the loss and gradient at W, picks a descent
    direction P, finds eta by the Goldstein rule and leaves the parameters at
    ``W + eta P``. Like ``torch.optim.LBFGS`` it supports one parameter group
    only and needs a closure.

    Args:
        params: iterable of parameters (a single group).
        eta_init: initial eta of the first step (default 1.0: the unit step,
            the scale at which the paper's bracket [0, 10] is set). Later steps
            start from ``eta_prev g'_prev(0) / g'(0)`` (see the module
            docstring), L-BFGS steps from 1, always clipped into
            [eta_min, eta_max]. Must satisfy eta_min < eta_init <= eta_max.
        eta_min: lower end of the initial bracket (default 0.0, as the paper).
        eta_max: upper end of the initial bracket (default 10.0, as the paper).
        xi1: constant of (9), sufficient decrease (default 1e-4, the usual
            Armijo constant: (9) then only rejects steps that achieve almost
            none of the decrease predicted by g'(0)). The paper gives no value.
        xi2: constant of (10), step not too small (default 0.9). It must exceed
            1/2, otherwise the exact minimiser along P of a quadratic, where
            g = g(0) + eta* g'(0) / 2, would violate (10). With (1e-4, 0.9) a
            quadratic accepts eta in [0.2, 1.9998) eta*, a wide interval that
            is usually hit in one or two evaluations. The paper gives no value.
        max_evals: cap on line-search evaluations of g(eta) per step
            (default 20: like LBFGS's ``max_iter``; 20 bisections shrink the
            bracket by 1e6). The closure is also called once for g(0) and at
            most once more to re-evaluate the accepted point.
        direction: ``"sd"`` steepest descent P = -grad (the paper),
            ``"cg"`` Polak-Ribiere+ conjugate gradient (restarted to -grad when
            not a descent direction and every ``n`` steps, n = number of
            parameters), ``"lbfgs"`` the L-BFGS two-loop direction. In every
            case P falls back to -grad when grad . P >= 0.
        history_size: number of (s, y) pairs kept by ``"lbfgs"`` (default 10:
            3-20 pairs is the usual range, and it keeps memory at 20 flat
            copies of the parameters).
        grow: extrapolation factor of step (d) while no tried eta has failed
            (9) (default 2.0: doubling, which reaches eta_max = 10 from 1e-3 in
            14 evaluations).

    State (``self.state[first_param]``, round-trips through ``state_dict``):
        ``n_iter`` steps taken, ``func_evals`` closure calls in total,
        ``evals`` closure calls in the last step (g(0), the line search and a
        possible re-evaluation), ``ls_evals`` line-search evaluations in the
        last step, ``eta`` the accepted eta of the last step (0.0 if it did not
        move), ``eta_prev`` and ``dg0_prev`` the eta and g'(0) of the last step
        that moved (for the next initial eta), ``d`` the direction
        of the last step (flat), ``dg0`` its g'(0), ``loss`` the loss at the
        accepted point, flags ``moved``, ``condition_9``, ``condition_10``,
        ``goldstein_ok`` (both hold), ``at_upper_bound``, ``hit_max_evals``,
        ``restarted`` ("cg"/"lbfgs" used -grad: no memory, periodic restart
        or not a descent direction), the counts over all steps of the steps
        accepted although (10) fails, ``accepted_without_10`` =
        ``accepted_at_upper_bound`` (eta = eta_max, (9) holds there) +
        ``accepted_at_cap`` (``max_evals`` reached or the bracket collapsed:
        the lowest tried g satisfying (9)), and the direction memory
        ``prev_flat_grad``, ``cg_steps``, ``old_dirs``, ``old_stps``, ``ro``,
        ``H_diag``. Stored tensors are never modified in place.
    """

    def __init__(
        self,
        params,
        eta_init: float = 1.0,
        eta_min: float = 0.0,
        eta_max: float = 10.0,
        xi1: float = 1e-4,
        xi2: float = 0.9,
        max_evals: int = 20,
        direction: str = "sd",
        history_size: int = 10,
        grow: float = 2.0,
    ) -> None:
        _validate(eta_init, eta_min, eta_max, xi1, xi2, max_evals, direction, history_size, grow)
        defaults = dict(
            eta_init=eta_init,
            eta_min=eta_min,
            eta_max=eta_max,
            xi1=xi1,
            xi2=xi2,
            max_evals=max_evals,
            direction=direction,
            history_size=history_size,
            grow=grow,
        )
        super().__init__(params, defaults)
        if len(self.param_groups) != 1:
            raise ValueError(
                "Goldstein doesn't support per-parameter options (parameter groups), "
                f"got {len(self.param_groups)} groups"
            )
        self._params = self.param_groups[0]["params"]
        self._numel_cache: Optional[int] = None

    def _numel(self) -> int:
        if self._numel_cache is None:
            self._numel_cache = sum(
                2 * p.numel() if torch.is_complex(p) else p.numel() for p in self._params
            )
        return self._numel_cache

    def _gather_flat_grad(self) -> Tensor:
        views = []
        for p in self._params:
            if p.grad is None:
                view = p.new_zeros(p.numel())
            elif p.grad.is_sparse:
                view = p.grad.to_dense().view(-1)
            else:
                view = p.grad.reshape(-1)
            if torch.is_complex(view):
                view = torch.view_as_real(view).view(-1)
            views.append(view)
        return torch.cat(views, 0)

    def _set_params(self, base: list, eta: float, d: Tensor) -> None:
        """Set the parameters to ``base + eta d`` (the same bits for the same eta)."""
        offset = 0
        for p, x in zip(self._params, base):
            if torch.is_complex(p):
                p, x = torch.view_as_real(p), torch.view_as_real(x)
            numel = p.numel()
            p.copy_(x)
            p.add_(d[offset : offset + numel].view_as(p), alpha=eta)
            offset += numel

    def _restore_params(self, base: list) -> None:
        for p, x in zip(self._params, base):
            p.copy_(x)

    def _direction(self, g: Tensor, state: dict, group: dict) -> tuple:
        """Return (P, g'(0) as float, restarted) for the flat gradient ``g``."""
        method = group["direction"]
        d: Optional[Tensor]
        if method == "sd":
            d = g.neg()
            return d, float(g.dot(d)), False
        prev_g = state.get("prev_flat_grad")
        d = None
        if method == "cg" and prev_g is not None and state["cg_steps"] < self._numel():
            # Polak-Ribiere+: beta = max(0, g.(g - g_prev) / |g_prev|^2).
            beta = (g.dot(g - prev_g) / prev_g.dot(prev_g)).clamp(min=0)
            d = state["d"] * beta - g
        elif method == "lbfgs" and prev_g is not None:
            self._update_history(g - prev_g, state["d"] * state["eta"], state, group)
            if state["old_dirs"]:
                d = self._two_loop(g, state)
        if d is not None:
            dg0 = float(g.dot(d))
            if dg0 < 0:
                return d, dg0, False
        d = g.neg()
        return d, float(g.dot(d)), True

    @staticmethod
    def _update_history(y: Tensor, s: Tensor, state: dict, group: dict) -> None:
        """Append the pair (s, y) unless its curvature y.s is not positive.

        The Goldstein rule, unlike the Wolfe conditions, does not guarantee
        y.s > 0, so pairs that would break positive definiteness are skipped
        (with a relative tolerance so that 1 / y.s stays finite).
        """
        ys = y.dot(s)
        tol = torch.finfo(y.dtype).eps * y.norm() * s.norm()
        if not bool(ys > tol):
            return
        keep = group["history_size"]
        state["old_dirs"] = (state["old_dirs"] + [y])[-keep:]
        state["old_stps"] = (state["old_stps"] + [s])[-keep:]
        state["ro"] = (state["ro"] + [1.0 / ys])[-keep:]
        state["H_diag"] = ys / y.dot(y)

    @staticmethod
    def _two_loop(g: Tensor, state: dict) -> Tensor:
        """L-BFGS two-loop recursion: returns -H g with H the inverse-Hessian estimate."""
        ys_, ss_, ro = state["old_dirs"], state["old_stps"], state["ro"]
        q = g.neg()
        al = [None] * len(ys_)
        for i in range(len(ys_) - 1, -1, -1):
            al[i] = ss_[i].dot(q) * ro[i]
            q.sub_(ys_[i] * al[i])
        r = q.mul_(state["H_diag"])
        for i in range(len(ys_)):
            be = ys_[i].dot(r) * ro[i]
            r.add_(ss_[i] * (al[i] - be))
        return r

    @staticmethod
    def _initial_eta(state: dict, group: dict, dg0: float, restarted: bool) -> float:
        """Step (a): the first eta to try, clipped into [eta_min, eta_max]."""
        if group["direction"] == "lbfgs" and not restarted:
            eta = 1.0
        elif state.get("eta_prev") is not None:
            # Same first-order decrease as the previous accepted step.
            eta = state["eta_prev"] * state["dg0_prev"] / dg0
        else:
            eta = group["eta_init"]
        return min(max(eta, group["eta_min"]), group["eta_max"])

    @torch.no_grad()
    def step(self, closure: Callable[[], Tensor]) -> Tensor:  # type: ignore[override]
        """Perform one Goldstein line-search step.

        Args:
            closure: re-evaluates the model, calls ``backward()`` and returns
                the loss (a tensor). It is called with grad enabled.

        Returns:
            The loss at the START of the step (the parameters before the
            update), as returned by the first closure call, like
            ``torch.optim.LBFGS``. The loss at the new parameters is
            ``self.state[first_param]["loss"]``.

        After the step the parameters are ``W + eta P`` and their ``.grad`` is
        the gradient there (the accepted point is re-evaluated once, and
        counted, when it was not the last one evaluated). When no step is
        possible (g'(0) >= 0 for -grad, non-finite loss, or no tried eta
        satisfies (9)) the parameters are left unchanged.
        """
        closure = torch.enable_grad()(closure)
        group = self.param_groups[0]
        # As in LBFGS, the global state lives under the first param so that
        # load_state_dict casts its tensors to the params' device and dtype.
        state = self.state[self._params[0]]
        self._init_state(state)

        orig_loss = closure()
        g0 = _as_float(orig_loss)
        evals = 1
        flat_grad = self._gather_flat_grad()
        state["n_iter"] += 1

        d, dg0, restarted = self._direction(flat_grad, state, group)
        result = None
        if math.isfinite(g0) and dg0 < 0:
            result, search_evals = self._search(closure, state, group, g0, d, dg0, restarted)
            evals += search_evals
        self._record(state, result, evals, g0, d, dg0, restarted)
        self._update_memory(state, result, dg0, flat_grad, restarted)
        return orig_loss

    @staticmethod
    def _init_state(state: dict) -> None:
        """The counters and the direction memory of a first step."""
        state.setdefault("n_iter", 0)
        state.setdefault("func_evals", 0)
        state.setdefault("cg_steps", 0)
        state.setdefault("old_dirs", [])
        state.setdefault("old_stps", [])
        state.setdefault("ro", [])
        for counter in ("accepted_without_10", "accepted_at_upper_bound", "accepted_at_cap"):
            state.setdefault(counter, 0)

    def _search(self, closure: Callable[[], Tensor], state: dict, group: dict, g0: float, d: Tensor, dg0: float,
                restarted: bool) -> tuple[_SearchResult, int]:
        """The line search along ``d`` from the current parameters W; returns
        (its ``_SearchResult``, closure calls). Leaves the parameters at the accepted
        W + eta d, or at W when the search failed, with their ``.grad`` there (one more
        closure call, counted, where that point was not the last one evaluated)."""
        base = [p.clone(memory_format=torch.contiguous_format) for p in self._params]

        def phi(eta: float) -> float:
            self._set_params(base, eta, d)
            return _as_float(closure())

        result = _goldstein_search(
            phi,
            g0,
            dg0,
            self._initial_eta(state, group, dg0, restarted),
            group["eta_min"],
            group["eta_max"],
            group["xi1"],
            group["xi2"],
            group["max_evals"],
            group["grow"],
        )
        evals = result.evals
        if result.condition_9:
            if result.last_eta != result.eta:
                self._set_params(base, result.eta, d)
                closure()
                evals += 1
        else:
            self._restore_params(base)
            closure()
            evals += 1
        return result, evals

    @staticmethod
    def _record(state: dict, result: Optional[_SearchResult], evals: int, g0: float, d: Tensor, dg0: float,
                restarted: bool) -> None:
        """The step's counters and flags in ``state`` (``result`` None: no search was made)."""
        moved = result is not None and result.condition_9
        found = cast(_SearchResult, result)  # read below only where moved, so not None
        state["func_evals"] += evals
        state["evals"] = evals
        state["ls_evals"] = 0 if result is None else result.evals
        state["d"] = d
        state["dg0"] = dg0
        state["restarted"] = restarted
        state["moved"] = moved
        state["eta"] = found.eta if moved else 0.0
        state["loss"] = found.loss if moved else g0
        state["condition_9"] = moved
        state["condition_10"] = moved and found.condition_10
        state["goldstein_ok"] = state["condition_10"]
        state["at_upper_bound"] = moved and found.at_upper_bound
        state["hit_max_evals"] = result is not None and result.hit_cap
        if moved and not found.condition_10:
            # accepted although (10) fails: the bracket's upper end or the cap
            state["accepted_without_10"] += 1
            state["accepted_at_upper_bound"] += int(found.at_upper_bound)
            state["accepted_at_cap"] += int(not found.at_upper_bound)

    @staticmethod
    def _update_memory(state: dict, result: Optional[_SearchResult], dg0: float, flat_grad: Tensor,
                       restarted: bool) -> None:
        """What the next step's initial eta and direction start from."""
        if result is not None and result.condition_9:  # moved
            state["eta_prev"] = result.eta
            state["dg0_prev"] = dg0
            state["prev_flat_grad"] = flat_grad  # torch.cat made a fresh tensor
            state["cg_steps"] = 1 if restarted else state["cg_steps"] + 1
        else:
            # No step: forget the direction memory so the next step restarts
            # from -grad instead of repeating the same failed direction.
            state["prev_flat_grad"] = None
            state["cg_steps"] = 0
            state["old_dirs"], state["old_stps"], state["ro"] = [], [], []
            state["H_diag"] = None
