"""The compiled seeded route: when it applies, the network packed for it, the call.

:func:`mnn_torch.runtime.seeded.solve_seeded` runs its routes (direct, steps, restarts) for a batch in
one compiled call (:mod:`mnn_torch.solve._route_kernel`, numba), parallel over the targets, when
the arm is a URDF chain with the displacement criterion, the network a
:class:`~mnn_torch.nn.model.StaticMLP` on the seeded coding, the tensors float64 on the CPU and
numba imports; the torch route runs elsewhere and is the reference the compiled one is tested
against (tests/test_route.py). The network runs in float64 there (its weights cast once), so a
float32 network's answers differ from the torch route's by the float32 rounding of the network
alone, and Newton takes both to the same solution.

:func:`pack_network` is also the packing of the one-target call (:class:`mnn_torch.solve.tick.Tick`); a
:class:`CompiledRoute` is built once per network and kept while the network's parameters are
not changed in place (:func:`compiled_route`).
"""

from __future__ import annotations

import inspect
import math
import weakref
from typing import Optional, Sequence, cast

import numpy as np
import torch

from . import fast
from ..nn.model import StaticMLP
from ..nn.seeded import LAMBDA, MAX_STEP
from .newton import solve_extended

__all__ = ["why_unsupported", "pack_network", "pack_starts", "packed_starts", "CompiledRoute", "RouteRows", "compiled_route",
           "REFINE_DEFAULTS", "PROPOSAL_PLACES"]

#: Where the learned starts are tried (CompiledRoute.options' ``proposals``; the kernel's codes).
PROPOSAL_PLACES = ("after_steps", "before_steps")

#: solve_extended's defaults (read from its signature), which the routes refine with.
REFINE_DEFAULTS = {name: p.default for name, p in inspect.signature(solve_extended).parameters.items()
                   if name in ("tol", "max_iter", "max_step", "damping", "limit_patience", "newton", "stall_patience")}
_ENFORCE_LIMITS = inspect.signature(solve_extended).parameters["enforce_limits"].default


# What a StaticMLP's buffers and layers are (torch types a Module's attributes Tensor | Module).
_Buffers = tuple[torch.Tensor, ...]
_Layers = Sequence[torch.nn.Linear]


def why_unsupported(model, arm) -> Optional[str]:
    """None when the compiled calls (the route and the stream) can run ``model`` on ``arm``, else why not."""
    why = fast.why_unsupported(arm, torch.empty(0, dtype=torch.float64))
    if why is None and not isinstance(model, StaticMLP):
        why = f"the compiled call runs a StaticMLP, not {type(model).__name__}"
    elif why is None and getattr(model, "heads", 1) != 1:
        why = "the compiled call runs a network with one head"
    return why


def clamps(arm) -> bool:
    """Whether solve_extended clamps the iterates into the limits for this arm (it has finite ones)."""
    lo, hi = arm.joint_limits(torch.float64, "cpu")
    return _ENFORCE_LIMITS and bool(torch.isfinite(lo).any() or torch.isfinite(hi).any())


def pack_network(model: StaticMLP, arm) -> tuple:
    """(P float64, L int64): the chain, the refinement's options (solve_extended's defaults) and the
    seeded network's weights in float64, flat (:func:`mnn_torch.solve._stream_kernel.pack`)."""
    from . import _stream_kernel as sk

    as64 = [t.detach().to("cpu", torch.float64).numpy() for t in
            cast(_Buffers, (model.in_mean, model.in_std, model.out_mean, model.out_std))]
    weights = [layer.weight.detach().to("cpu", torch.float64).numpy() for layer in cast(_Layers, model.layers)]
    biases = [layer.bias.detach().to("cpu", torch.float64).numpy() for layer in cast(_Layers, model.layers)]
    keep = getattr(model, "anchor_keep", None) if getattr(model, "anchor", None) is not None else None
    keep = None if keep is None else keep.detach().to("cpu", torch.float64).numpy()
    return sk.pack(fast.chain_constants(arm), arm.x_dim, arm.m, arm.task == "pose", weights, biases, tuple(as64),
                   model.activation, keep, LAMBDA, MAX_STEP, clamp=clamps(arm), **REFINE_DEFAULTS)


def pack_starts(model: StaticMLP, arm) -> tuple:
    """(P2, L2, K): a starts network (:mod:`mnn_torch.runtime.starts`, a StaticMLP with K heads on the
    target code) packed as :func:`pack_network` packs the seeded one, its output normalisation
    repeated for every head (the gate's logits left raw), so the kernel's MLP gives every head's
    posture (:func:`mnn_torch.solve._route_kernel.propose_row`)."""
    from . import _stream_kernel as sk

    K = model.heads
    f64 = [t.detach().to("cpu", torch.float64).numpy() for t in
           cast(_Buffers, (model.in_mean, model.in_std, model.out_mean, model.out_std))]
    out_mean = np.concatenate([np.tile(f64[2], K), np.zeros(K)])
    out_std = np.concatenate([np.tile(f64[3], K), np.ones(K)])
    weights = [layer.weight.detach().to("cpu", torch.float64).numpy() for layer in cast(_Layers, model.layers)]
    biases = [layer.bias.detach().to("cpu", torch.float64).numpy() for layer in cast(_Layers, model.layers)]
    P2, L2 = sk.pack(fast.chain_constants(arm), arm.x_dim, arm.m, arm.task == "pose", weights, biases,
                     (f64[0], f64[1], out_mean, out_std), model.activation, None, LAMBDA, MAX_STEP, clamp=clamps(arm),
                     **REFINE_DEFAULTS)
    return P2, L2, K


_STARTS: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def packed_starts(model: Optional[StaticMLP], arm) -> tuple:
    """:func:`pack_starts` of ``model`` on ``arm``, kept while its tensors are not changed (as
    :func:`compiled_route`); ``model`` None: an empty pack (K = 0)."""
    if model is None:
        return np.zeros(1), np.zeros(32, np.int64), 0
    return fast.model_cached(_STARTS, model, arm, lambda: pack_starts(model, arm))


class CompiledRoute:
    """The packed network, restart table and scratch size of the compiled route for one network and arm.

    table: (T, n) restart postures, codes: (T, x_dim) their poses (float64, as the torch route's)."""

    def __init__(self, model: StaticMLP, arm, table: torch.Tensor, codes: torch.Tensor) -> None:
        from . import _stream_kernel as sk

        self.arm = arm
        self.P, self.L = pack_network(model, arm)
        self.table = np.ascontiguousarray(table.detach().to("cpu", torch.float64).numpy())
        self.codes = np.ascontiguousarray(codes.detach().to("cpu", torch.float64).numpy())
        self.size = int(sk.scratch(arm.n, arm.m, arm.x_dim, int(self.L[sk.H_WIDEST]))[0].shape[0])
        self.clamp = clamps(arm)

    def options(self, *, tol, step_tol, max_jump, reach, max_iter, refine_stall, retry_stall, max_steps, restarts,
                direct_jump=math.inf, proposals="before_steps", near=0.5, route_proposals=8) -> tuple:
        """The kernel's (float, int) option arrays. ``direct_jump``: the largest joint move from the
        seed a direct answer may make (beyond it the steps are tried; a path's bound).
        ``proposals``: where the learned starts are tried, ``before_steps`` (targets beyond the
        reach) or ``after_steps`` (both before the table's); ``near`` the weight of |start - seed|^2
        in their order (:func:`mnn_torch.solve._route_kernel._proposal_keys`), ``route_proposals``
        the most of them the route tries (the solutions take all)."""
        d = REFINE_DEFAULTS
        fopts = np.array([tol, step_tol, d["max_step"], d["damping"], max_jump, reach.reach_m,
                          -1.0 if reach.reach_rad is None else reach.reach_rad, direct_jump, near], dtype=np.float64)
        iopts = np.array([max_iter, d["limit_patience"], int(self.clamp), refine_stall, retry_stall, max_steps, restarts,
                          PROPOSAL_PLACES.index(proposals), route_proposals], dtype=np.int64)
        return fopts, iopts

    def solve(self, x: np.ndarray, z: np.ndarray, seed: np.ndarray, solutions: int = 0, starts: int = 0,
              learned=None, **opts) -> "RouteRows":
        """The whole route of every row of x (B, x_dim), z (B, r), seed (B, n) (float64, contiguous).
        ``opts``: tol, max_iter, restarts, reach, step_tol, max_jump, max_steps, refine_stall,
        retry_stall, proposals (:mod:`mnn_torch.runtime.seeded`'s). ``learned``: the starts network
        (:mod:`mnn_torch.runtime.starts`) whose postures the kernel computes for the rows that need
        them, None none. ``solutions`` K > 0: also up to K distinct
        solutions per row from the route's answer, the learned starts and ``starts`` table
        postures (arrays solutions (B, K, n), phi (B, K), optimum (B, K), count (B,); count -1 on
        a slow row)."""
        from . import _route_kernel as rk

        B, n = seed.shape
        rows = RouteRows({"q": np.empty((B, n)), "info": np.zeros((B, rk.INFO_SIZE), np.int64),
                          "F": np.zeros((B, n)), "fk": np.zeros((B, self.arm.x_dim))})
        a = rows.arrays
        fopts, iopts = self.options(**opts)
        args = (x, z, seed, self.P, self.L, self.size, self.table, self.codes, fopts, iopts, *packed_starts(learned, self.arm))
        if solutions <= 0 and B == 1:  # (one row: no parallel region, no threads to set)
            rk.route_one(*args, a["q"], a["info"], a["F"], a["fk"])
            return rows
        fast.set_threads()
        if solutions <= 0:
            rk.route_rows(*args, a["q"], a["info"], a["F"], a["fk"])
            return rows
        a.update(solutions=np.empty((B, solutions, n)), phi=np.empty((B, solutions)),
                 optimum=np.zeros((B, solutions), np.int64), count=np.zeros(B, np.int64))
        rk.solution_rows(*args, int(starts), a["q"], a["info"], a["F"], a["fk"], a["solutions"], a["phi"], a["optimum"],
                         a["count"])
        return rows


class RouteRows:
    """What a compiled route left per row: ``arrays`` q, F (the residual at q), fk (B, ...) and the
    integer fields of :meth:`field`; :meth:`slow` the rows for the torch route."""

    FIELDS = ("status", "route", "iterations", "steps", "restarts", "within", "proposals")

    def __init__(self, arrays: dict) -> None:
        self.arrays = arrays

    def field(self, name: str) -> np.ndarray:
        """(B,) int64: status (STATUS index), route (ROUTES index), iterations, steps, restarts, within
        (0/1), proposals (the learned starts tried)."""
        return self.arrays["info"][:, self.FIELDS.index(name)]

    def slow(self) -> np.ndarray:
        """(B,) bool: the rows the whole torch route solves (a null space on the way that needs its
        exact formula, rank J < m exactly; with solutions, their solutions too); the others are finished."""
        slow = self.arrays["info"][:, len(self.FIELDS)] != 0
        return slow | (self.arrays["count"] < 0) if "count" in self.arrays else slow


class PathWalk:
    """The arrays and options of the walks of one path on a :class:`CompiledRoute`
    (:mod:`mnn_torch.runtime.path` is what a user calls): X (T, x_dim), Z (T, r) float64; ``full`` the
    route's options (:meth:`CompiledRoute.options`' keywords) for a break's point; inside the path
    no restarts, the steps and direct answers within ``bound``; ``centre`` (T,) each point's
    centring fraction, ``back`` the backtracking's (points, strength) rows."""

    def __init__(self, compiled: CompiledRoute, X: np.ndarray, Z: np.ndarray, bound: float, full: dict,
                 centre: np.ndarray, back) -> None:
        from . import _route_kernel as rk

        self.c, self.X, self.Z, self.bound, self.opts = compiled, X, Z, bound, full
        self.centre = np.ascontiguousarray(centre, dtype=np.float64)
        self.back = np.array(back, dtype=np.float64).reshape(-1, 3)
        self.full = compiled.options(**full)
        self.path = compiled.options(**{**full, "restarts": 0, "max_jump": min(bound, full["max_jump"])},
                                     direct_jump=bound)
        T, n = len(X), compiled.arm.n
        self.Q, self.INFO = np.zeros((T, n)), np.zeros((T, rk.INFO_SIZE), np.int64)
        self.BREAK, self.CU = np.zeros(T, np.int64), np.zeros((T, n))

    def field(self, name: str) -> np.ndarray:
        """(T,) int64 of the primary walk: status, route, iterations (:attr:`RouteRows.FIELDS`)."""
        return self.INFO[:, RouteRows.FIELDS.index(name)]

    def _args(self) -> tuple:
        return (self.c.P, self.c.L, self.c.size, self.c.table, self.c.codes, *self.path, *self.full)

    def one(self, start: np.ndarray, resume: bool) -> int:
        """The primary walk from ``start`` at point 0 into Q, INFO, BREAK, CU. Returns its first break (-1: none)."""
        from . import _path_kernel as pk

        fast.set_threads()
        return int(pk.path_walk(self.X, self.Z, start, 0, len(self.X) - 1, resume, self.bound, self.centre, self.back,
                                *self._args(), self.Q, self.INFO, self.BREAK, self.CU))

    def many(self, starts: np.ndarray, anchors: np.ndarray) -> tuple:
        """Walks from starts (A, n) at points anchors (A,), each stopping at its first break:
        (Q (A, T, n), FIRST (A,) the first break, -1 none)."""
        from . import _path_kernel as pk
        from . import _route_kernel as rk

        A, T = len(starts), len(self.X)
        Q, INFO = np.zeros((A, T, starts.shape[1])), np.zeros((A, T, rk.INFO_SIZE), np.int64)
        BREAK, FIRST, CU = np.zeros((A, T), np.int64), np.zeros(A, np.int64), np.zeros((A, T, starts.shape[1]))
        fast.set_threads()
        pk.path_walks(self.X, self.Z, np.ascontiguousarray(starts), anchors.astype(np.int64), self.bound, self.centre,
                      self.back, *self._args(), Q, INFO, BREAK, CU, FIRST)
        return Q, FIRST


_CACHE: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def compiled_route(model, arm, table_fn) -> Optional[CompiledRoute]:
    """The :class:`CompiledRoute` of ``model`` on ``arm`` (None where :func:`why_unsupported` says
    why not), built once and kept while the model's parameters and buffers are neither changed in
    place nor given new data (their version counters and data pointers are its key);
    ``table_fn()`` gives (table, codes) when it is built."""

    def build():
        return None if why_unsupported(model, arm) is not None else CompiledRoute(model, arm, *table_fn())

    return fast.model_cached(_CACHE, model, arm, build)
