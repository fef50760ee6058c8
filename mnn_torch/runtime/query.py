"""Inverse-kinematics queries with a trained network, optionally refined by Newton.

:func:`query` answers B independent targets with the network used as a static map
(:func:`static_map`), and with ``refine=True`` starts the constrained Newton solver
(:func:`mnn_torch.solve.newton.solve_extended`) on F(q; q0) = (x, z), eq. (2), from that answer,
so the result satisfies F to ``tol`` in float64 on the branch the network chose; a target
Newton cannot solve from the network's answer is retried once from q0 (``fallback``).
:func:`query_seeded` answers targets anywhere in a URDF arm's workspace from a seed posture per
target (:mod:`mnn_torch.runtime.seeded`'s routes). The reference posture q0 of phi is, unless given, the
posture the network was trained around. How a dynamic network becomes a static map, and how
unreachable targets are reported: docs/decisions.md, "The network as a static map".
"""

from __future__ import annotations

import itertools
import math
from typing import Any, Optional

import numpy as np
import torch
from torch import Tensor, nn

from ..data.regions import default_home
from ..kinematics.base import Kinematics
from ..nn.coding import PLAIN, Coding
from ..nn.model import MNN, StaticMLP
from .result import NetworkIKResult, SolutionSet
from ..solve.newton import REFINE_STALL, RETRY_STALL, STATUS, nearest_reachable, residual_figures, solve_extended

__all__ = ["NET_BLOCK", "REFINE_TOL", "STATIC_MODES", "as_rows", "default_posture", "model_param", "network_pass", "query", "query_rows",
           "query_seeded", "resolve_static_mode", "static_map"]

STATIC_MODES = ("auto", "steady", "first_step")


def _worst_if_nan(r: torch.Tensor) -> torch.Tensor:
    """Residuals with NaN read as +inf, so that a comparison ranks them last."""
    return torch.nan_to_num(r, nan=math.inf)


def resolve_static_mode(model: nn.Module, mode: str) -> str:
    """``auto``: ``first_step`` when the network sees its input at the first
    step from the zero state (memory_delay 0 or a direct input), else ``steady``.

    Measured on the presets (20000 targets of the paper region, median / p95
    position error): paper net first_step 0.0117 / 0.025 m vs steady
    0.0221 / 0.27 m; large net 0.0016 / 0.0042 m vs 0.030 / 0.12 m. The first
    step from the zero state is what training fits for the first point of
    every sequence; the held-input fixed point is never trained.
    """
    if mode != "auto":
        return mode
    if isinstance(model, MNN) and model.memory_delay == 1 and not model.direct_input:
        return "steady"
    return "first_step"


#: Targets per network pass (fixed, see :func:`query`). Small enough that a
#: block's activations stay in the CPU cache: measured on the Panda pose preset
#: (SiLU 256-256, float32, 2 threads, 100k targets) the network pass takes
#: 0.10 s in blocks of 4096 against 0.20-0.23 s in blocks of 5000-65536 (the
#: same bits), the refined query 1.25x faster.
NET_BLOCK = 4096

#: The refinement's default tolerance on |F(q; q0) - (x, z)|.
REFINE_TOL = 1e-10


def model_param(model: nn.Module) -> Tensor:
    """The model's first parameter (else buffer): its dtype and device are the model's."""
    for t in itertools.chain(model.parameters(), model.buffers()):
        return t
    return torch.zeros((), dtype=torch.float32)


@torch.no_grad()
def static_map(model: nn.Module, u: Tensor, mode: str = "auto") -> Tensor:
    """The network as a map from independent inputs to outputs (see the module docstring).

    Args:
        model: an :class:`MNN`, a :class:`StaticMLP`, or any module with the
            ``forward(u (B, T, n_in), state) -> (y, state)`` interface.
        u: (B, n_in) raw inputs (x1, x2, z...), any dtype (cast to the model's).
        mode: ``"steady"`` (held-input fixed point), ``"first_step"`` (one
            step from the zero state, a batch of sequences of length 1) or
            ``"auto"`` (see :func:`resolve_static_mode`).
    Returns:
        (B, n_out) raw outputs in the model's dtype.
    """
    if mode not in STATIC_MODES:
        raise ValueError(f"static mode must be one of {STATIC_MODES}, got {mode!r}")
    mode = resolve_static_mode(model, mode)
    p = model_param(model)
    u = u.to(dtype=p.dtype, device=p.device)
    if isinstance(model, (MNN, StaticMLP)):
        return model.static(u, mode)  # both modes in closed form, one batched pass
    y, _ = model(u[:, None, :])
    return y[:, 0]


def as_rows(name: str, value: Any, width: int, batch: Optional[int], device) -> Tensor:
    """A float64 (B, width) tensor from an array-like; (width,) broadcasts to B rows. ValueError
    for another shape, or naming the first row that is not finite."""
    tensor = isinstance(value, Tensor)
    # (an array is checked in numpy: a few microseconds for the one-target call)
    a = value.to(dtype=torch.float64, device=device) if tensor else np.asarray(value, dtype=np.float64)
    one = a.ndim == 1 and batch is not None and a.shape[0] == width
    rows = (batch, width) if one else tuple(a.shape)
    if len(rows) != 2 or rows[1] != width or (batch is not None and rows[0] != batch):
        want = f"({batch if batch is not None else 'B'}, {width})"
        raise ValueError(f"{name} must have shape {want}, got {rows}")
    ok = (torch.isfinite(a).cpu().numpy() if tensor else np.isfinite(a)).reshape(-1, width).all(-1)
    if not ok.all():
        i = int(np.flatnonzero(~ok)[0])
        raise ValueError(f"{name} row {i} is not finite: {(a if one else a[i]).tolist()}")
    t = a if tensor else torch.from_numpy(a if a.flags.writeable else a.copy()).to(device)
    return t.expand(batch, width) if one else t


def network_pass(model: nn.Module, u: Tensor, static: str = "auto") -> Tensor:
    """:func:`static_map` over u (B, n_in) in fixed blocks of :data:`NET_BLOCK` rows, the pass
    :func:`query` runs: vectorised kernels round the tail of a tensor differently from its
    body, so fixed blocks keep the result independent of query's ``chunk``. Returns (B, n_out)."""
    blocks = [static_map(model, u[s:s + NET_BLOCK], static) for s in range(0, u.shape[0], NET_BLOCK)]
    return torch.cat(blocks) if blocks else static_map(model, u, static)


def default_posture(arm: Kinematics) -> list:
    return default_home(arm.n) if arm.task == "planar" else [float(v) for v in arm.home_default()]


def query(
    model: nn.Module,
    arm: Kinematics,
    x: Any,
    z: Any = None,
    q0: Any = None,
    refine: bool = False,
    tol: float = REFINE_TOL,
    chunk: int = 262144,
    max_iter: int = 100,
    static: str = "auto",
    fallback: bool = True,
    backend: str = "auto",
    coding: Coding = PLAIN,
) -> NetworkIKResult:
    """Inverse kinematics for B independent targets with the trained network.

    Each target is its own query: the network is used as a static map
    (:func:`static_map`; default ``static="auto"``, see :func:`resolve_static_mode`; ``"steady"`` is the fixed point of the
    network for the target held constant; ``"first_step"`` is one time step
    from the zero state, a batch of sequences of length 1, which for the
    paper's memory delay 1 does not depend on the target).

    Args:
        model: trained network, inputs (x1, x2, z), outputs q (raw units).
        arm: the arm it was trained for.
        x: (B, x_dim) task targets (array-like), finite: planar (x1, x2),
            position (x, y, z), pose (x, y, z, R[:, 0], R[:, 1]).
        z: (B, r) or (r,) constraint values; default 0 (phi optimal).
        q0: (B, n) or (n,) reference posture of phi; default the arm's
            :func:`default_home` (spatial: the centre of the joint ranges;
            use :class:`NetworkIK` to get the checkpoint's).
        refine: warm-start :func:`solve_extended` (float64) from the network's
            q and solve F(q; q0) = (x, z) to ``tol`` (plain Newton steps,
            ``newton=True``; the cold retry uses the damped default).
        tol: convergence threshold on |F(q; q0) - (x, z)| for ``refine``.
        chunk: targets per Newton batch (bounds the working memory; the
            result is the same for every chunk size).
        max_iter: Newton iterations per target for ``refine`` (a row that
            stalls stops earlier: :data:`REFINE_STALL`, :data:`RETRY_STALL`).
        static: see :func:`static_map`.
        fallback: with ``refine``, retry the targets Newton could not solve
            from the network's q once more from q0 (a cold start), keeping
            the better of the two; ``NetworkIKResult.fallback`` marks them.
        backend: :func:`solve_extended`'s (``auto``: the compiled loop for a
            URDF chain where numba is installed, else the torch loop).
        coding: the model's input coding (:mod:`mnn_torch.nn.coding`); with the seeded one,
            q0 is the seed.
    Returns:
        :class:`NetworkIKResult`.
    """
    x, z, q0 = query_rows(model, arm, x, z, q0, static, chunk, tol)
    u, base = coding.encode(arm, x, z, q0)
    # a non-finite network output (never seen in practice) falls back to q0.
    out = _empty_result(arm, coding.decode(network_pass(model, u, static), base, fallback=q0), q0)
    solve = dict(tol=tol, max_iter=max_iter, backend=backend)
    for s in range(0, x.shape[0], chunk):
        _query_chunk(arm, out, slice(s, min(s + chunk, x.shape[0])), x, z, q0, refine, fallback, solve)
    return out


def query_seeded(
    model: nn.Module,
    arm: Kinematics,
    x: Any,
    z: Any = None,
    *,
    seed: Any,
    refine: bool = False,
    tol: float = REFINE_TOL,
    max_iter: int = 100,
    static: str = "auto",
    backend: str = "auto",
    coding: Coding = PLAIN,
    reach=None,
    restarts: Optional[int] = None,
    solutions: int = 0,
    starts: Optional[nn.Module] = None,
    proposals: str = "before_steps",
) -> NetworkIKResult:
    """Inverse kinematics from a seed posture per target, anywhere in the workspace of a URDF arm
    (:mod:`mnn_torch.runtime.seeded`: direct, in steps, or from restarts), phi measured from the seed.

    x: (B, x_dim) targets; seed: (B, n) or (n,) postures inside the joint limits (ValueError
    naming the row otherwise); z: (B, r), (r,) or None (0). ``coding``: the model's input coding
    (:mod:`mnn_torch.nn.coding`); with the seeded one, ``reach`` is its
    :class:`~mnn_torch.data.regions.Reach`; with the plain one it maps (x, z) (a box network) and
    the steps are Newton's from the seed. ``restarts``: postures of the restart table to try (default
    :data:`mnn_torch.runtime.seeded.RESTARTS`; 0 none). ``solutions`` K > 0 (with ``refine``): also up to
    K distinct solutions per target, ordered by phi (:func:`mnn_torch.runtime.seeded.solution_set`; the
    result's ``solutions``). ``starts``: a starts network (:mod:`mnn_torch.runtime.starts`) whose
    proposals the routes try (with ``refine``) where ``proposals`` says: ``before_steps`` (the
    targets beyond the reach), ``after_steps``; both before the table. Returns a
    :class:`NetworkIKResult` with q0 = the seed and ``route``, ``steps``, ``restarts`` per target."""
    from .seeded import BOX_REACH, check_seeds, solution_set, solve_compiled, solve_seeded

    restarts = _seeded_options(arm, refine, restarts, solutions, proposals)
    x, z, seed = query_rows(model, arm, x, z, seed, static, 1, tol, name="seed")
    check_seeds(arm, seed)
    seed = seed.contiguous()
    starts = starts if refine else None
    o = solve_compiled(model, arm, x, z, seed, reach=reach or BOX_REACH, tol=tol, max_iter=max_iter, restarts=restarts, static=static,
                       net_pass=network_pass, solutions=solutions, starts=starts,
                       place=proposals) if refine and coding.takes_seed and backend != "torch" else None
    if o is not None:
        return _seeded_result(arm, o, seed)
    prop = None
    if starts is not None:
        from .starts import propose

        prop = propose(starts, arm, x).to(seed.device)
    o = solve_seeded(model, arm, x, z, seed, coding=coding, reach=reach, refine=refine, tol=tol,
                     max_iter=max_iter, static=static, backend=backend, restarts=restarts, net_pass=network_pass,
                     proposals=prop, place=proposals)
    o.update(F=arm.extended_residual(o["q"], seed, x, z), fk=arm.fk(o["q"]))
    if solutions:
        reachable = o["status"] == STATUS.index("reachable")
        o.update(solution_set(arm, x, z, seed, o["q"], reachable, solutions, reach=reach or BOX_REACH, tol=tol,
                              max_iter=max_iter, backend=backend, proposals=prop))
    return _seeded_result(arm, o, seed)


def _seeded_options(arm: Kinematics, refine: bool, restarts: Optional[int], solutions: int, proposals: str) -> int:
    """ValueError for options :func:`query_seeded` refuses; returns the restarts to try
    (default :data:`mnn_torch.runtime.seeded.RESTARTS`)."""
    from .seeded import RESTARTS
    from ..solve.route import PROPOSAL_PLACES

    if arm.task == "planar":
        raise ValueError("seeded solving is for URDF arms; a planar arm takes q0 (query)")
    if restarts is None:
        restarts = RESTARTS
    if isinstance(restarts, bool) or not isinstance(restarts, int) or restarts < 0:
        raise ValueError(f"restarts must be an int >= 0, got {restarts!r}")
    if isinstance(solutions, bool) or not isinstance(solutions, int) or solutions < 0:
        raise ValueError(f"solutions must be an int >= 0, got {solutions!r}")
    if solutions and not refine:
        raise ValueError("solutions=K needs refine=True (every solution is one Newton reaches to tol)")
    if proposals not in PROPOSAL_PLACES:
        raise ValueError(f"proposals must be one of {', '.join(PROPOSAL_PLACES)}, got {proposals!r}")
    return restarts


def _seeded_result(arm: Kinematics, o: dict, seed: Tensor) -> NetworkIKResult:
    """The result of a seeded solve from :func:`mnn_torch.runtime.seeded.solve_seeded`'s tensors or
    ``solve_compiled``'s numpy arrays, with F, fk and, where asked for, the solutions. The residual
    figures are :func:`_residual_figures`'; the compiled call's are computed in numpy (for one
    target about 40 us less than through the result's tensors, a fifth of the call)."""
    # the flags before the conversion: numpy's for the compiled call (a few microseconds for one target)
    o = {**o, "reachable": o["status"] == STATUS.index("reachable"), "fallback": o["route"] == 2}
    t = {k: torch.from_numpy(v) if isinstance(v, np.ndarray) else v for k, v in o.items()}
    if isinstance(o["F"], np.ndarray):
        F = np.where(np.isfinite(o["F"]), o["F"], np.inf)
        F2 = F * F
        z_error = np.abs(F[:, arm.m:]).max(-1) if arm.r else np.zeros(len(F))
        fig = {"residual": np.sqrt(F2.sum(-1)), "position_error": np.sqrt(F2[:, :min(arm.m, 3)].sum(-1)), "z_error": z_error}
        fig = {k: torch.from_numpy(v) for k, v in fig.items()}
    else:
        out = _empty_result(arm, t["q"], seed)
        _residual_figures(arm, out, slice(0, len(seed)), t["F"])
        fig = {"residual": out.residual, "position_error": out.position_error, "z_error": out.z_error}
    return NetworkIKResult(
        q=t["q"], q0=seed, reachable=t["reachable"], iterations=t["iterations"], nearest=t["fk"], fallback=t["fallback"],
        status=t["status"], route=t["route"], steps=t["steps"], restarts=t["restarts"],
        within_reach=t["within_reach"], proposals=t.get("proposals"), **fig,
        solutions=SolutionSet(t["solutions"], t["phi"], t["optimum"], t["count"]) if "solutions" in t else None)


def query_rows(model: nn.Module, arm: Kinematics, x, z, q0, static: str, chunk, tol: float, name: str = "q0"):
    """:func:`query`'s options checked and its inputs as float64 rows on the model's device:
    x (B, x_dim), z (B, r), q0 (B, n) (z and q0 broadcast or defaulted)."""
    if static not in STATIC_MODES:
        raise ValueError(f"static mode must be one of {STATIC_MODES}, got {static!r}")
    if isinstance(chunk, bool) or not isinstance(chunk, int) or chunk < 1:
        raise ValueError(f"chunk must be a positive int, got {chunk!r}")
    if not tol > 0:
        raise ValueError(f"tol must be > 0, got {tol!r}")
    device = model_param(model).device
    x = as_rows("x", x, arm.x_dim, None, device)
    B = x.shape[0]
    z = torch.zeros(B, arm.r, dtype=torch.float64, device=device) if z is None else as_rows("z", z, arm.r, B, device)
    if q0 is None:
        q0 = default_posture(arm)
    return x, z, as_rows(name, q0, arm.n, B, device)


def _empty_result(arm: Kinematics, q: Tensor, q0: Tensor) -> NetworkIKResult:
    """The result :func:`query` fills chunk by chunk: q (B, n) the network's start, the rest unset."""
    B, device = q.shape[0], q.device
    return NetworkIKResult(
        q=q, q0=q0,
        residual=torch.empty(B, dtype=torch.float64, device=device),
        reachable=torch.empty(B, dtype=torch.bool, device=device),
        iterations=torch.zeros(B, dtype=torch.int64, device=device),
        nearest=torch.empty(B, arm.x_dim, dtype=torch.float64, device=device),
        fallback=torch.zeros(B, dtype=torch.bool, device=device),
        position_error=torch.empty(B, dtype=torch.float64, device=device),
        z_error=torch.empty(B, dtype=torch.float64, device=device),
        status=torch.zeros(B, dtype=torch.int64, device=device),
    )


def _query_chunk(arm: Kinematics, out: NetworkIKResult, sl: slice, x, z, q0, refine: bool, fallback: bool,
                 solve: dict) -> None:
    """:func:`query` on the rows ``sl``: workspace, refinement, status and residual figures into ``out``."""
    xs, zs, q0s, q = x[sl], z[sl], q0[sl], out.q[sl]
    planar = arm.task == "planar"
    inside, near = _workspace(arm, xs)
    ok = inside if planar else arm.within_limits(q)
    F = reached = None
    if refine:
        q_net = q.clone()
        q, its, conv, F, reached = _refine(arm, out, sl.start, near, q, q0s, zs, fallback, solve)
        out.q[sl] = q
        out.iterations[sl] = its
        ok = inside & conv
        _status_of_failed(arm, out, sl.start, xs, zs, q0s, inside & ~conv, fallback, solve)
        if not planar:
            q, F, reached = _pose_of_failed(arm, out, sl.start, xs, zs, q0s, q_net, F, reached, solve["tol"])
    out.status[sl] = torch.where(inside, out.status[sl], STATUS.index("unreachable"))
    # (task error: position, then for pose log(R_d^T R); then g - z) at the reported q: with
    # refine on a spatial arm the solver's own (it solved for x itself); a planar target
    # outside the annulus was solved at its nearest point, so its residual is taken against x
    if not refine or planar:
        F = arm.extended_residual(q, q0s, xs, zs)
    if not planar:  # the task code q reaches (the solver's own with refine)
        near = reached if refine else arm.fk(q)
    _residual_figures(arm, out, sl, F)
    out.reachable[sl] = ok
    out.nearest[sl] = near


def _workspace(arm: Kinematics, xs: Tensor) -> tuple[Tensor, Tensor]:
    """(inside (R,) bool, the point to solve for (R, x_dim)): planar, the annulus and its nearest
    point; spatial, every row inside and the target itself."""
    if arm.task == "planar":
        inside = arm.boundary_distance(xs) >= 0
        return inside, torch.where(inside[:, None], xs, nearest_reachable(arm, xs))
    # no closed-form workspace: Newton (or the limits) decides
    return torch.ones(xs.shape[0], dtype=torch.bool, device=xs.device), xs


def _refine(arm: Kinematics, out: NetworkIKResult, s: int, near, q, q0s, zs, fallback: bool, solve: dict):
    """Newton from the network's answer q (R, n), and (``fallback``) the cold retry of the rows it
    does not solve, marked in ``out.fallback``. Returns q, iterations, converged, F (R, n), fk(q)."""
    # Out-of-reach targets are solved at their nearest point: the
    # closest the arm can get, still reported unreachable.
    # From the network's answer the damping is negligible: plain Newton steps (the damped
    # ones after a rejected step), one square LU per step instead of J_F^T J_F.
    sol = solve_extended(arm, near, q, q0=q0s, z=zs, newton=True, stall_patience=REFINE_STALL, **solve)
    q, its, conv, F, reached = sol.q, sol.iterations, sol.converged, sol.F, sol.fk
    retry = ~conv if fallback else torch.zeros_like(conv)
    if not bool(retry.any()):
        return q, its, conv, F, reached
    idx = torch.nonzero(retry)[:, 0]
    cold = solve_extended(arm, near[idx], q0s[idx], q0=q0s[idx], z=zs[idx], stall_patience=RETRY_STALL, **solve)
    # a NaN residual (a start where the basis is undefined) is the worst, never kept over a finite one
    take = cold.converged | (_worst_if_nan(cold.residual) < _worst_if_nan(sol.residual[idx]))
    q = q.clone()
    q[idx] = torch.where(take[:, None], cold.q, q[idx])
    its = its.clone()
    its[idx] += cold.iterations
    conv = conv.clone()
    conv[idx] = cold.converged | conv[idx]
    F = F.clone()
    F[idx] = torch.where(take[:, None], cold.F, F[idx])
    reached = reached.clone()
    reached[idx] = torch.where(take[:, None], cold.fk, reached[idx])
    out.fallback[s + idx] = take
    return q, its, conv, F, reached


def _status_of_failed(arm: Kinematics, out: NetworkIKResult, s: int, xs, zs, q0s, failed_rows, fallback: bool,
                      solve: dict) -> None:
    """Status of the in-reach rows Newton did not solve (failed_rows (R,) bool): z_not_attained
    where the position solves with z = 0, else not_converged."""
    failed = torch.nonzero(failed_rows)[:, 0]
    if not len(failed):
        return
    # does the position solve with z = 0? then only z is out of reach. Where z is 0
    # already and the cold retry ran, that retry was this very solve (same start q0,
    # same x, z = 0) and did not converge: not_converged without solving it again.
    out.status[s + failed] = STATUS.index("not_converged")
    ask = failed[(zs[failed] != 0).any(-1)] if fallback else failed
    if len(ask):
        zero = solve_extended(arm, xs[ask], q0s[ask], q0=q0s[ask], z=torch.zeros_like(zs[ask]),
                              stall_patience=RETRY_STALL, **solve)
        out.status[s + ask] = torch.where(zero.converged, STATUS.index("z_not_attained"), STATUS.index("not_converged"))


def _pose_of_failed(arm: Kinematics, out: NetworkIKResult, s: int, xs, zs, q0s, q_net, F, reached, tol: float):
    """The URDF-arm rows left ``not_converged``: the pose alone from the network's answer q_net
    (:func:`~mnn_torch.solve.pose.pose_near`, inside the limits); where it is reached, that pose
    solution is the answer, ``z_not_attained`` (the optimum was not found; the pose holds). Updates
    ``out``'s q, status and iterations; returns the chunk's q, F and fk(q) with those rows replaced."""
    from ..solve.pose import pose_near

    rows = torch.nonzero(out.status[s:s + len(xs)] == STATUS.index("not_converged"))[:, 0]
    q = out.q[s:s + len(xs)]
    if not len(rows):
        return q, F, reached
    qp, conv, its = pose_near(arm, xs[rows], q_net[rows], tol)
    out.iterations[s + rows] += its
    ids = rows[conv]
    if not len(ids):
        return q, F, reached
    out.q[s + ids] = qp[conv]
    out.status[s + ids] = STATUS.index("z_not_attained")
    F, reached = F.clone(), reached.clone()
    F[ids] = arm.extended_residual(qp[conv], q0s[ids], xs[ids], zs[ids])
    reached[ids] = arm.fk(qp[conv])
    return out.q[s:s + len(xs)], F, reached


def _residual_figures(arm: Kinematics, out: NetworkIKResult, sl: slice | Tensor, F: Tensor) -> None:
    """|F|, the position error and the z error of the rows ``sl`` from F (R, n) (:func:`residual_figures`)."""
    out.residual[sl], out.position_error[sl], out.z_error[sl] = residual_figures(arm, F)
