"""Inverse-kinematics queries with a trained network, optionally refined by Newton.

Names: this module is the *network* side (:func:`query`, :class:`NetworkIK`,
:class:`NetworkIKResult`, :func:`load_network_ik`); the numerical Newton
solver it refines with is :mod:`mnn_torch.solve.newton` (:func:`solve_extended`
returning a :class:`~mnn_torch.solve.newton.NewtonResult`, and
:func:`solve_sequences` returning a :class:`~mnn_torch.solve.newton.PathSolution`).

The trained MNN answers "which q puts the end effector at x with the
optimality condition at value z?" (paper section 4, E2: "the trained network as
a static map"). :func:`query` asks it for a batch of independent targets and,
with ``refine=True``, uses its answer as the warm start of the constrained
Newton solver (:func:`mnn_torch.solve.newton.solve_extended`) on the extended model
F(q; q0) = (f(q), g(q; q0)) = (x, z), eq. (2), so the result satisfies F to
``tol`` in float64 and stays on the IK branch the network chose (the solver
clips every step to 0.5 rad).

How a dynamic network becomes a static map. The natural reading is "each
target one time step from the zero state" (a batch of sequences of length 1).
For the literal paper network that map does not depend on the target:
with memory delay d = 1 and W^0 = 0 the first hidden layer sees the input only
through Vm^0(0) = M Vm^0(-1) + (I - M) V^0(-1), which is 0 from the zero state,
so every target gets the same q. For that network the default
(``static="auto"``) is the network's
*steady state for a held input* (``static="steady"``): the limit of
``model(u repeated T times)`` as T -> infinity. At that fixed point every
memory neuron equals its layer's output (Vm^c = V^c), so the map is the
closed-form static network

    V^0 = u,   V^(c+1) = sigmoid((Wm^c + W^c) V^c + B^(c+1)),   y = (Wm^N-1 + W^N-1) V^N-1 + B^N

evaluated in one batched pass (no recurrence). Both static modes are
:meth:`mnn_torch.nn.model.MNN.static`, built on the model's one layer map. ``static="first_step"`` is the
one-step-from-zero-state reading: the trained behaviour for the first point of
each training sequence, and ``auto``'s choice whenever the network sees its
input at that step (d = 0 or a direct input, as in every preset) — it is 2-20x
more accurate there than the never-trained steady state. A :class:`~mnn_torch.nn.model.StaticMLP` has no state,
so both modes are its plain forward pass; any other module is run as a batch
of sequences of length 1.

The reference posture q0 of phi (eq. 5) is, unless given, the posture the
model was trained around: the ``home`` recorded in the checkpoint's dataset
metadata (:class:`NetworkIK` / :func:`load_network_ik` fill it in), else
:func:`mnn_torch.data.regions.default_home`.

A poor network answer can lie in the basin of a singular point of F (e.g. the
folded arm q2 = pi, q3 = -pi, where N = 0 and Newton stalls at |F - X| > 0).
With ``refine`` such targets are retried once from q0, as a cold solve would
(``fallback=True``, the default; ``NetworkIKResult.fallback`` marks them), so the
network's branch is kept wherever its start converges.

Spatial (URDF) arms (paper.md section 5) work the same way: x is the task
code (position x, y, z; pose x, y, z, R[:, 0], R[:, 1]), the residual is
``arm.extended_residual`` (task error, for a pose (p - p_d, log(R_d^T R)),
then g - z) and Newton keeps every joint inside its limits. There is no
closed-form workspace: a spatial target is ``reachable`` when (with
``refine``) Newton converges to ``tol`` inside the joint limits, or (without)
when the network's q is inside them; ``nearest`` is the task code the
returned q reaches (fk(q)).

Planar targets outside the workspace annulus [r_min, r_max], or (with ``refine``)
where Newton does not reach ``tol`` from either start, are reported ``reachable=False``; they
still get a finite q (with ``refine``, the solution at the nearest reachable
point when that one converges), the residual |F(q; q0) - (x, z)| against the
requested target, and ``nearest``, the nearest point of the annulus. Work is
done in chunks of ``chunk`` targets, so memory beyond the outputs is bounded.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Optional

import numpy as np
import torch
from torch import Tensor, nn

from .data.regions import default_home
from .kinematics.arms import make_arm
from .kinematics.base import Kinematics
from .kinematics.chain import DEFAULT_CRITERIA
from .kinematics.urdf import resolve_urdf
from .nn.coding import PLAIN, SEEDED, Coding, coding_for
from .nn.model import MNN, StaticMLP
from .solve.newton import STATUS, nearest_reachable, residual_figures, solve_extended

__all__ = ["NET_BLOCK", "OPTIMUM", "STATIC_MODES", "STATUS", "NetworkIKResult", "SolutionSet", "NetworkIK", "load_network_ik", "network_pass", "query",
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

#: ``solve_extended(stall_patience=...)`` of the refinement: from the network's
#: answer (Newton steps) a row is given up after 4 accepted steps in a row that
#: neither halved its residual nor were clipped to max_step, in the cold retry
#: and the z = 0 check (damped steps from q0) after 8. Measured on 100k Panda
#: pose targets (`mnn bench`'s): the converged rows converge in 2-5 iterations,
#: the same statuses and solutions as without the rule, and the 1.4% that cannot
#: be solved stop after at most 51 (cold retry 34) iterations instead of creeping
#: on to max_iter: 57.9k -> 69.7k solves/s.
REFINE_STALL = 4
RETRY_STALL = 8
#: The refinement's default tolerance on |F(q; q0) - (x, z)|.
REFINE_TOL = 1e-10

#: The walk of a refined answer that is no minimum of phi (:func:`_descend`): its step and its
#: length each way along the self-motion manifold (rad). Measured on the manipulability preset's
#: network (1000 box targets, 58 such answers): steps of 0.2 and 0.3 rad turn the same 48 of them
#: into minima, the latter in two thirds of the walk's time; walks of 1.2 to 2 rad turn 30 to 46
#: (the minima lie 1 rad and more from the maximum). docs/criteria.md.
DESCENT_STEP = 0.3
DESCENT_LENGTH = 3.0


#: Names of NetworkIKResult.optimum's values.
OPTIMUM = {1: "minimum", -1: "not_minimum", 0: "undecided"}


@dataclass
class SolutionSet:
    """Every solution of each target found on request (``solve(..., solutions=K)``); B targets.

    q: (B, K, n) the distinct solutions of F(q; seed) = (x, z) inside the joint limits (two within
        1e-6 rad of each other are one), in order of phi measured from the seed; NaN past ``count``;
    phi: (B, K) their phi(q; seed) (NaN past ``count``);
    optimum: (B, K) int64, +1 a minimum of phi along the self-motion manifold, 0 undecided (phi
        flat to rounding there, or z != 0: no stationary point to classify); solutions shown to be
        no minimum (a maximum or a saddle) are left out;
    count: (B,) int64, how many each target has (0 to K).
    """

    q: Tensor
    phi: Tensor
    optimum: Tensor
    count: Tensor

    def optimum_names(self) -> list:
        """(B, count) :data:`OPTIMUM` names, one list per target."""
        return [[OPTIMUM[int(v)] for v in row[:c]] for row, c in zip(self.optimum.tolist(), self.count.tolist())]


@dataclass
class NetworkIKResult:
    """Per-target result of :func:`query`; B targets, n joints.

    q: (B, n) float64 joint solution (finite for every target);
    q0: (B, n) float64 reference posture of phi used (a broadcast view when one
        posture was given for all);
    residual: (B,) float64 |F(q; q0) - (x, z)|, against the requested target;
    reachable: (B,) bool, inside the annulus and (with refine) converged to tol;
    iterations: (B,) int64 Newton iterations (0 without refine);
    nearest: (B, x_dim) float64 nearest reachable point (planar: the target
        itself when it lies in the annulus; spatial: fk(q), what q reaches);
    fallback: (B,) bool, q comes from the cold retry from q0, not from the
        network's start (refine only; see :func:`query`);
    position_error: (B,) float64 |f(q) - x| (m);
    z_error: (B,) float64 max_j |g_j(q; q0) - z_j| (units of z);
    status: (B,) int64 index into :data:`STATUS`;
    in_domain: (B,) bool, the target lies in the trained region and z range
        (set by :meth:`NetworkIK.solve` from the checkpoint's dataset metadata;
        None from :func:`query`, which knows no training domain).
    optimum: (B,) int64, refined solves with a criterion other than the
        displacement (``arm.criterion``): +1 where q is a minimum of phi on the
        self-motion manifold, -1 where it is a stationary point that is not (g = 0
        holds at maxima and saddles too), 0 undecided or not solved
        (:func:`~mnn_torch.solve.pose.optimum_kind`; names: :data:`OPTIMUM`); else None.
    descended: (B,) bool with ``optimum``: q comes from the walk down the self-motion
        manifold from a refined answer that was no minimum (:func:`_descend`); else None.
    within_reach: (B,) bool, seeded solves (:func:`query_seeded`): the target lies within the
        network's reach of the seed's pose (the direct route's condition); else None.
    proposals: (B,) int64, seeded solves: the learned starts tried (:mod:`mnn_torch.starts`); else None.
    clearance: (B,) float64 with collision checking (:mod:`mnn_torch.collision`): the least signed
        distance (m) over the checked pairs, negative where bodies overlap; else None.
    contact: with collision checking, per target the pair (``link|link`` or ``link|obstacle``)
        closer than the margin, "" where collision-free.
    solutions: a :class:`SolutionSet` where asked for (``solutions=K``), else None.
    """

    q: Tensor
    q0: Tensor
    residual: Tensor
    reachable: Tensor
    iterations: Tensor
    nearest: Tensor
    fallback: Tensor
    position_error: Tensor
    z_error: Tensor
    status: Tensor
    in_domain: Optional[Tensor] = None
    route: Optional[Tensor] = None
    steps: Optional[Tensor] = None
    restarts: Optional[Tensor] = None
    optimum: Optional[Tensor] = None
    descended: Optional[Tensor] = None
    within_reach: Optional[Tensor] = None
    solutions: Optional[SolutionSet] = None
    proposals: Optional[Tensor] = None
    clearance: Optional[Tensor] = None
    contact: Optional[list] = None

    @property
    def seed(self) -> Tensor:
        """(B, n): the seed posture phi is measured from (the same as ``q0``)."""
        return self.q0

    @property
    def displacement(self) -> Tensor:
        """(B,) |q - seed| (rad, Euclidean over the joints)."""
        return torch.linalg.vector_norm(self.q - self.q0, dim=-1)

    @property
    def max_joint_move(self) -> Tensor:
        """(B,) the largest single-joint move max_i |q_i - seed_i| (rad)."""
        return (self.q - self.q0).abs().amax(-1)

    def route_names(self) -> Optional[list]:
        """:data:`mnn_torch.seeded.ROUTES` name of every target (seeded solves), else None."""
        from .seeded import ROUTES

        return None if self.route is None else [ROUTES[i] for i in self.route.tolist()]

    def status_names(self) -> list:
        """:data:`STATUS` name of every target."""
        return [STATUS[i] for i in self.status.tolist()]

    def __len__(self) -> int:
        return int(self.q.shape[0])

    def to_numpy(self) -> dict:
        """The fields as numpy arrays (the ``--output`` npz layout)."""
        return {
            "q": self.q.detach().cpu().numpy(),
            "q0": np.ascontiguousarray(self.q0.detach().cpu().numpy()),
            "residual": self.residual.detach().cpu().numpy(),
            "reachable": self.reachable.detach().cpu().numpy(),
            "iterations": self.iterations.detach().cpu().numpy(),
            "nearest": self.nearest.detach().cpu().numpy(),
            "fallback": self.fallback.detach().cpu().numpy(),
            "position_error": self.position_error.detach().cpu().numpy(),
            "z_error": self.z_error.detach().cpu().numpy(),
            "status": np.array(self.status_names()),
            **({} if self.in_domain is None else {"in_domain": self.in_domain.detach().cpu().numpy()}),
            "seed": np.ascontiguousarray(self.q0.detach().cpu().numpy()),
            "displacement": self.displacement.detach().cpu().numpy(),
            "max_joint_move": self.max_joint_move.detach().cpu().numpy(),
            **({} if self.optimum is None else {"optimum": np.array([OPTIMUM[int(v)] for v in self.optimum.tolist()])}),
            **({} if self.descended is None else {"descended": self.descended.detach().cpu().numpy()}),
            **({} if self.route is None else {"route": np.array(self.route_names()),
                                               "steps": self.steps.detach().cpu().numpy(),
                                               "restarts": self.restarts.detach().cpu().numpy()}),
            **({} if self.clearance is None else {"clearance": self.clearance.detach().cpu().numpy(),
                                                   "contact": np.array(self.contact)}),
            **({} if self.solutions is None else {
                "solutions": self.solutions.q.detach().cpu().numpy(),
                "solution_phi": self.solutions.phi.detach().cpu().numpy(),
                "solution_optimum": np.array([[OPTIMUM[int(v)] for v in row] for row in self.solutions.optimum.tolist()]),
                "solution_count": self.solutions.count.detach().cpu().numpy()}),
        }


def _model_param(model: nn.Module) -> Tensor:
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
    p = _model_param(model)
    u = u.to(dtype=p.dtype, device=p.device)
    if isinstance(model, (MNN, StaticMLP)):
        return model.static(u, mode)  # both modes in closed form, one batched pass
    y, _ = model(u[:, None, :])
    return y[:, 0]


def _as_rows(name: str, value: Any, width: int, batch: Optional[int], device) -> Tensor:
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


def _default_home(arm: Kinematics) -> list:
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
    x, z, q0 = _query_rows(model, arm, x, z, q0, static, chunk, tol)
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
    seed: Any,
    z: Any = None,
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
    (:mod:`mnn_torch.seeded`: direct, in steps, or from restarts), phi measured from the seed.

    x: (B, x_dim) targets; seed: (B, n) or (n,) postures inside the joint limits (ValueError
    naming the row otherwise); z: (B, r), (r,) or None (0). ``coding``: the model's input coding
    (:mod:`mnn_torch.nn.coding`); with the seeded one, ``reach`` is its
    :class:`~mnn_torch.data.regions.Reach`; with the plain one it maps (x, z) (a box network) and
    the steps are Newton's from the seed. ``restarts``: postures of the restart table to try (default
    :data:`mnn_torch.seeded.RESTARTS`; 0 none). ``solutions`` K > 0 (with ``refine``): also up to
    K distinct solutions per target, ordered by phi (:func:`mnn_torch.seeded.solution_set`; the
    result's ``solutions``). ``starts``: a starts network (:mod:`mnn_torch.starts`) whose
    proposals the routes try (with ``refine``) where ``proposals`` says: ``before_steps`` (the
    targets beyond the reach), ``after_steps``; both before the table. Returns a
    :class:`NetworkIKResult` with q0 = the seed and ``route``, ``steps``, ``restarts`` per target."""
    from .seeded import BOX_REACH, RESTARTS, check_seeds, solution_set, solve_compiled, solve_seeded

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
    from .solve.route import PROPOSAL_PLACES

    if proposals not in PROPOSAL_PLACES:
        raise ValueError(f"proposals must be one of {', '.join(PROPOSAL_PLACES)}, got {proposals!r}")
    x, z, seed = _query_rows(model, arm, x, z, seed, static, 1, tol, name="seed")
    check_seeds(arm, seed)
    seed = seed.contiguous()
    starts = starts if refine else None
    o = solve_compiled(model, arm, x, z, seed, reach=reach, tol=tol, max_iter=max_iter, restarts=restarts, static=static,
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


def _seeded_result(arm: Kinematics, o: dict, seed: Tensor) -> NetworkIKResult:
    """The result of a seeded solve from :func:`mnn_torch.seeded.solve_seeded`'s tensors or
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


def _query_rows(model: nn.Module, arm: Kinematics, x, z, q0, static: str, chunk, tol: float, name: str = "q0"):
    """:func:`query`'s options checked and its inputs as float64 rows on the model's device:
    x (B, x_dim), z (B, r), q0 (B, n) (z and q0 broadcast or defaulted)."""
    if static not in STATIC_MODES:
        raise ValueError(f"static mode must be one of {STATIC_MODES}, got {static!r}")
    if isinstance(chunk, bool) or not isinstance(chunk, int) or chunk < 1:
        raise ValueError(f"chunk must be a positive int, got {chunk!r}")
    if not tol > 0:
        raise ValueError(f"tol must be > 0, got {tol!r}")
    device = _model_param(model).device
    x = _as_rows("x", x, arm.x_dim, None, device)
    B = x.shape[0]
    z = torch.zeros(B, arm.r, dtype=torch.float64, device=device) if z is None else _as_rows("z", z, arm.r, B, device)
    if q0 is None:
        q0 = _default_home(arm)
    return x, z, _as_rows(name, q0, arm.n, B, device)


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
    from .solve.pose import pose_near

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


class NetworkIK:
    """A trained network with its arm, reference posture and training domain.

    Attributes: ``model``, ``arm``, ``home`` ((n,) float64, the training
    reference posture), ``domain`` (the training set's ``region`` and
    ``z_range`` metadata, or None), ``info`` and ``cfg`` of the checkpoint
    (None when built directly). ``mnn_torch.load(ckpt)`` returns one.
    """

    def __init__(self, model: nn.Module, arm: Kinematics, home=None, info: Optional[dict] = None, cfg=None,
                 domain: Optional[dict] = None, starts: Optional[nn.Module] = None):
        self.model = model
        #: the starts network (:mod:`mnn_torch.starts`) the seeded routes try before the table, or None
        self.starts = starts
        self.arm = arm
        self.home = torch.as_tensor(_default_home(arm) if home is None else home, dtype=torch.float64)
        if self.home.shape != (arm.n,):
            raise ValueError(f"home must have {arm.n} entries, got {tuple(self.home.shape)}")
        self.info = info
        self.cfg = cfg
        self.domain = domain

    @property
    def seeded(self) -> bool:
        """Whether the network takes the seed as an input (trained on a seeded region)."""
        return self.domain is not None and self.domain["region"].get("kind") == "seeded"

    @property
    def coding(self) -> Coding:
        """The network's input coding (:mod:`mnn_torch.nn.coding`): the seeded one for a seeded network
        or one trained with model.seed_input (its seed each point's q0), else the plain one."""
        if self.seeded or (self.cfg is not None and coding_for(self.cfg).takes_seed):
            return SEEDED
        return PLAIN

    @property
    def reach(self):
        """The seeded network's :class:`~mnn_torch.data.regions.Reach` (None for other networks)."""
        from .data.regions import Reach

        return Reach.from_meta(self.domain["region"]) if self.seeded else None

    def in_domain(self, x: Any, z: Any = None, seed: Any = None) -> Tensor:
        """(B,) bool: x (B, x_dim) inside the trained region (planar: the
        sector; URDF arms: the box and, for pose tasks, the orientation cone
        around the home orientation; a seeded network: within the reach of the
        seed's pose (seed (B, n) or (n,), default :attr:`home`), the seed inside
        the limits) and every z (B, r) in the trained z range. All True when
        the solver knows no domain."""
        from .data.regions import Box, Sector

        x = _as_rows("x", x, self.arm.x_dim, None, "cpu")
        z = torch.zeros(len(x), self.arm.r, dtype=torch.float64) if z is None else _as_rows("z", z, self.arm.r, len(x), "cpu")
        if self.domain is None:
            return torch.ones(len(x), dtype=torch.bool)
        reg = self.domain["region"]
        lo, hi = self.domain["z_range"]
        if self.seeded:
            s = _as_rows("seed", self.home if seed is None else seed, self.arm.n, len(x), "cpu")
            inside = self.reach.contains(self.arm.fk(s), x) & self.arm.within_limits(s)
        elif reg.get("kind", "sector") == "box":
            box = Box(np.asarray(reg["center"], dtype=np.float64), np.asarray(reg["half_size"], dtype=np.float64))
            inside = box.contains(x[:, :3].numpy())
            if self.arm.task == "pose" and reg.get("max_angle_deg") is not None:
                from .kinematics.rotations import code_rotation

                R = code_rotation(x[:, :9]).numpy()
                R_home = code_rotation(self.arm.fk(self.home)).numpy()
                box = Box(box.center, box.half, R_home, np.radians(reg["max_angle_deg"]))
                inside = inside & box.contains_rotation(R)
            inside = torch.as_tensor(inside)
        else:
            sector = Sector(reg["r_min"], reg["r_max"], np.radians(reg["angle_min_deg"]), np.radians(reg["angle_max_deg"]))
            inside = torch.as_tensor(sector.contains(x.numpy()))
        return inside & ((z >= lo) & (z <= hi)).all(-1)

    def solve(self, x: Any, z: Any = None, seed: Any = None, refine: bool = False, q0: Any = None, *,
              scene: Any = None, margin: Optional[float] = None, self_collision: Optional[bool] = None,
              **kwargs) -> NetworkIKResult:
        """Inverse kinematics for targets x (B, x_dim) or one target (x_dim,); z: (B, r), (r,)
        or None (0).

        Collision checking (URDF arms; :mod:`mnn_torch.collision`): ``self_collision`` (default
        the config's ``arm.collision.self_collision``), ``scene`` (a Scene, a YAML file or its
        mapping; default the config's) and ``margin`` (m, default the config's). With either on,
        an answer is ``reachable`` only when collision-free; one that collides is replaced by a
        free solution of its target where one is found, else its status is ``in_collision``;
        the result's ``clearance`` and ``contact`` say how far and which pair. With a ``lock``
        the answers are checked and marked, not searched.

        seed: (B, n) or (n,) postures, one per target (where the arm is): phi is measured from
        it (q0 = seed) and, on a URDF arm, the answer is the constrained optimum reached
        continuously from it, anywhere in the workspace (:func:`query_seeded`; the result's
        ``route``, ``steps`` and ``restarts`` say how). A seeded network's default seed is
        :attr:`home`. Without a seed a box or planar network answers as :func:`query` with
        q0 (default :attr:`home`). The result's ``in_domain`` marks targets inside the
        training domain. ``lock``: {joint name or index: value}, joints held at those values while
        the others solve the task (:func:`_solve_locked`; always refined). Other keywords go to
        :func:`query` / :func:`query_seeded`.
        """
        x = np.atleast_2d(np.asarray(x.cpu() if isinstance(x, Tensor) else x, dtype=np.float64))
        checker = self.collision_model(scene, margin, self_collision)
        out = self._answer(x, z, seed, refine, q0, **kwargs)
        if checker is not None:
            from .collision.avoid import avoid

            xt = torch.from_numpy(np.ascontiguousarray(x))
            zt = torch.zeros(len(x), self.arm.r, dtype=torch.float64) if z is None else torch.as_tensor(
                np.asarray(z.cpu() if isinstance(z, Tensor) else z, dtype=np.float64)).expand(len(x), self.arm.r)
            learned = self.starts if self.starts is not None and kwargs.get("learned_starts", True) else None

            def proposals(xr: Tensor) -> Tensor:
                from .starts import propose

                return propose(learned, self.arm, xr)

            avoid(out, checker, xt, zt, search=kwargs.get("lock") is None, proposals=None if learned is None else proposals,
                  tol=kwargs.get("tol", REFINE_TOL))
        return out

    __call__ = solve

    def collision_model(self, scene: Any = None, margin: Optional[float] = None, self_collision: Optional[bool] = None):
        """The :class:`~mnn_torch.collision.CollisionModel` a solve checks with (see :meth:`solve`),
        or None where nothing is checked. ValueError (CollisionError, SceneError) for a bad scene
        or geometry."""
        from .collision import CollisionModel, Scene, load_scene, scene_from_dict

        cfg = self.collision_config
        want_self = cfg.self_collision if self_collision is None else bool(self_collision)
        if scene is None and cfg.scene is not None:
            scene = resolve_urdf(cfg.scene)
        if not want_self and scene is None:
            return None
        if self.arm.task == "planar":
            raise ValueError("collision checking is for URDF arms, whose links have collision geometry")
        if isinstance(scene, (str, Path)):  # (read again only when the file changed)
            st = Path(scene).stat() if Path(scene).is_file() else None
            files = self.__dict__.setdefault("_scene_files", {})
            key = (str(scene), st and st.st_mtime_ns, st and st.st_size)
            if key not in files:
                files.clear()
                files[key] = load_scene(scene)
            scene = files[key]
        elif isinstance(scene, dict):
            scene = scene_from_dict(scene)
        elif scene is not None and not isinstance(scene, Scene):
            raise ValueError(f"scene must be a Scene, a YAML file or its mapping, got {type(scene).__name__}")
        margin = cfg.margin if margin is None else float(margin)
        cache = self.__dict__.setdefault("_collision", {})
        key = (want_self, scene, margin)
        if key not in cache:
            base = cache.get(want_self)
            if base is None:
                base = cache[want_self] = CollisionModel(self.arm, self_collision=want_self, ignore_pairs=cfg.ignore_pairs)
            if len(cache) > 16:  # a few scenes at a time
                cache.clear()
                cache[want_self] = base
            cache[key] = base.with_scene(scene, margin)
        return cache[key]

    @property
    def collision_config(self):
        """The :class:`~mnn_torch.config.CollisionConfig` a solve checks with by default: the one
        given to :meth:`with_collision`, else the config's ``arm.collision`` (none without a config)."""
        from .config import CollisionConfig

        given = self.__dict__.get("_collision_config")
        if given is not None:
            return given
        return self.cfg.arm.collision if self.cfg is not None else CollisionConfig()

    def unchecked(self) -> "NetworkIK":
        """This network with collision checking off by default (its answers as without
        ``arm.collision``; a call's ``scene`` or ``self_collision`` still checks)."""
        from .config import CollisionConfig

        return self.with_collision(CollisionConfig()) if self.collision_config.active() else self

    def with_collision(self, collision) -> "NetworkIK":
        """This network (sharing its model) checking with ``collision`` (a
        :class:`~mnn_torch.config.CollisionConfig`) in place of :attr:`collision_config`."""
        import copy

        out = copy.copy(self)
        out.__dict__.pop("_collision", None)
        out.__dict__.pop("_scene_files", None)
        out._collision_config = collision
        return out

    def _answer(self, x: np.ndarray, z: Any, seed: Any, refine: bool, q0: Any, **kwargs) -> NetworkIKResult:
        """:meth:`solve` before collision checking."""
        if kwargs.get("lock") is not None:
            return self._solve_locked(x, z, seed, q0, **kwargs)
        kwargs.pop("lock", None)
        if seed is not None and q0 is not None:
            raise ValueError("give seed (where the arm is, phi measured from it) or q0, not both")
        if seed is None and self.seeded:
            seed = self.home if q0 is None else q0
        if kwargs.get("solutions") and (seed is None or self.arm.task == "planar"):
            raise ValueError("solutions=K is for seeded solves of a URDF arm: give seed=..., or use a seeded network")
        learned = kwargs.pop("learned_starts", True)
        if seed is not None and self.arm.task != "planar":
            out = query_seeded(self.model, self.arm, x, seed, z=z, refine=refine, coding=self.coding,
                               reach=self.reach, starts=self.starts if learned and self.seeded else None, **kwargs)
        else:
            q0 = seed if seed is not None else q0
            out = query(self.model, self.arm, x, z=z, q0=self.home if q0 is None else q0, refine=refine,
                        coding=self.coding, **kwargs)
        z_np = None if z is None else np.asarray(z.cpu() if isinstance(z, Tensor) else z, dtype=np.float64)
        z_rows = None if z is None else out.q.new_tensor(z_np).expand(len(x), self.arm.r)
        if self.seeded and out.within_reach is not None:  # (the seeds were checked inside the limits)
            lo, hi = self.domain["z_range"]
            inside = np.ones(len(x), dtype=bool) if z_np is None else \
                np.broadcast_to(((z_np >= lo) & (z_np <= hi)).reshape(-1, self.arm.r).all(-1), (len(x),))
            out.in_domain = (torch.from_numpy(out.within_reach.cpu().numpy() & inside)).to(out.q.device)
        else:
            out.in_domain = self.in_domain(x, None if z_rows is None else z_rows.cpu(),
                                           seed=out.q0.cpu() if self.seeded else None).to(out.q.device)
        if refine and getattr(self.arm, "criteria", None) not in (None, DEFAULT_CRITERIA):
            out.optimum = _optimum(self.arm, out, x)
            _descend(self.arm, out, x, z_rows, kwargs.get("tol", REFINE_TOL))
        return out

    def _solve_locked(self, x: np.ndarray, z: Any, seed: Any, q0: Any, lock: Any, tol: float = REFINE_TOL,
                      max_iter: int = 100, solutions: int = 0, refine: bool = True) -> NetworkIKResult:
        """solve() with joints locked (:mod:`mnn_torch.lock`): the network's answer from the seed (or
        q0, default :attr:`home`) with its locked joints set, then Newton over the free joints, phi
        and its condition over them measured from the seed; the locked joints exactly at their values."""
        from .lock import parse_lock, solve_locked
        from .seeded import restart_postures

        if self.arm.task == "planar":
            raise ValueError("lock is for URDF arms")
        lock = parse_lock(self.arm, lock)
        if isinstance(solutions, bool) or not isinstance(solutions, int) or solutions < 0:
            raise ValueError(f"solutions must be an int >= 0, got {solutions!r}")
        if z is not None and np.any(np.asarray(z.cpu() if isinstance(z, Tensor) else z, dtype=np.float64) != 0):
            raise ValueError("with lock, z is 0: the optimality condition is over the free joints")
        start = self._answer(x, None, seed, False, q0)
        ref = start.q0.to("cpu", torch.float64).contiguous()
        xt = torch.from_numpy(np.ascontiguousarray(x))
        o = solve_locked(self.arm, lock, xt, start.q.to("cpu", torch.float64), ref, restart_postures(self.arm), tol=tol,
                         max_iter=max_iter, solutions=solutions)
        fk = self.arm.fk(o["q"])
        F = o["F"]
        m = self.arm.m
        zero = torch.zeros(len(x), dtype=torch.float64)
        return NetworkIKResult(
            q=o["q"], q0=ref, residual=o["residual"], reachable=o["status"] == 0, iterations=o["iterations"], nearest=fk,
            fallback=torch.zeros(len(x), dtype=torch.bool), position_error=torch.linalg.vector_norm(F[:, :min(m, 3)], dim=-1),
            z_error=F[:, m:].abs().amax(-1) if F.shape[1] > m else zero, status=o["status"], in_domain=start.in_domain,
            within_reach=start.within_reach,
            solutions=SolutionSet(o["solutions"], o["phi"], o["optimum"], o["count"]) if solutions else None)

    def solve_path(self, x: Any, z: Any = None, seed: Any = None, *, max_joint_step: Optional[float] = None,
                   tol: float = REFINE_TOL, max_iter: int = 100, alternatives: Optional[int] = None,
                   centre: Optional[float] = None, scene: Any = None, margin: Optional[float] = None,
                   self_collision: Optional[bool] = None):
        """A path of targets x (T, x_dim), z (T, r), (r,) or None (0) from ``seed`` (n,) (default
        :attr:`home`) as a joint trajectory: each point seeded by the answer before it, no joint
        moving more than ``max_joint_step`` rad between points (default from the path's spacing),
        breaks named, continuous alternatives on a break (:func:`mnn_torch.path.solve_path`; a
        seeded network on a URDF arm). Returns a :class:`~mnn_torch.path.PathResult`. With
        collision checking (as :meth:`solve`) every point is checked and marked, not searched: its
        ``clearance`` and ``contact``, and ``in_collision`` for a reachable point that collides."""
        from .path import ALTERNATIVES, CENTRE, solve_path

        if not self.seeded or self.arm.task == "planar":
            raise ValueError("paths are solved by a seeded network of a URDF arm (data.region.kind: seeded)")
        if seed is not None and np.ndim(seed.cpu() if isinstance(seed, Tensor) else seed) != 1:
            raise ValueError(f"seed must be one posture of {self.arm.n} joints (the arm at the path's start)")
        x, z, s = _query_rows(self.model, self.arm, x, z, self.home if seed is None else seed, "auto", 1, tol, name="seed")
        if not len(x):
            raise ValueError("the path has no point")
        checker = self.collision_model(scene, margin, self_collision)
        out = solve_path(self.model, self.arm, x.cpu(), z.cpu(), s[0].cpu(), reach=self.reach, max_joint_step=max_joint_step,
                         tol=tol, max_iter=max_iter, alternatives=ALTERNATIVES if alternatives is None else alternatives,
                         centre=CENTRE if centre is None else centre)
        if checker is not None:
            from .collision.avoid import flag

            flag(out, checker)
        return out

    def init_state(self, batch: int = 1):
        """The zero memory state for :meth:`step` (a sequence start)."""
        return self.model.init_state(batch)

    @torch.no_grad()
    def step(self, x: Any, z: Any = None, state=None, seed: Any = None):
        """One streaming query (a control loop's call): the network alone, no refinement.

        x: (B, x_dim) or (x_dim,), z: (B, r), (r,) or None (0). A memory network carries
        its state: ``state`` from the last call (None: the zero state). A seeded network
        takes ``seed`` instead, (B, n) or (n,): the measured posture, phi measured from it
        (default :attr:`home`); its state stays empty. Returns ``(q (B, n) float64, state)``.
        """
        p = _model_param(self.model)
        x = torch.as_tensor(np.atleast_2d(np.asarray(x, dtype=np.float64)), dtype=torch.float64)
        z = torch.zeros(len(x), self.arm.r, dtype=torch.float64) if z is None else \
            torch.as_tensor(np.asarray(z, dtype=np.float64), dtype=torch.float64).expand(len(x), self.arm.r)
        if self.coding.takes_seed:
            from .nn.coding import answer
            from .seeded import check_seeds

            s = _as_rows("seed", self.home if seed is None else seed, self.arm.n, len(x), "cpu")
            check_seeds(self.arm, s)
            return answer(self.model, self.coding, self.arm, x, z, s), ()
        if seed is not None:
            raise ValueError("this network does not take a seed (it was not trained on a seeded region)")
        x, z = x.to(device=p.device, dtype=p.dtype), z.to(device=p.device, dtype=p.dtype)
        if state is None:
            state = self.model.init_state(len(x))
        u, base = self.coding.encode(self.arm, x, z)
        y, state = self.model.step(u, state)
        return self.coding.decode(y, base), state

    def export(self, path: str | Path, fmt: Optional[str] = None, dtype: str = "float32", check: bool = True):
        """Write the network (``fmt``: onnx, torchscript or numpy; default from the extension) with
        its metadata. Returns the ExportInfo.

        A box or planar network is the single step (inputs u and the memory state,
        :mod:`mnn_torch.export`); ``check`` runs 50 steps against ``model.step``. A seeded network
        answers q from (x, z, seed), its input coding inside the file
        (:mod:`mnn_torch.export_seeded`; ExportError for a criterion other than displacement);
        ``check`` compares 64 seeds inside the limits and targets within the reach of their poses
        with the torch path (the coding, then the model). ExportError beyond 1e-4 (float32) / 1e-9."""
        from .export import ExportError, check_export, export_metadata, export_model, format_for
        from .export_seeded import check_seeded_export, export_seeded, seeded_metadata

        fmt = fmt or format_for(path)
        if self.coding.takes_seed and not self.seeded:
            # its inputs are the seeded coding of (q0, x, z); the seeded exports cover URDF arms
            raise ExportError(f"{path}: this network takes the seed as an input; exports of such a planar network "
                              "are not written (use NetworkIK.solve(x, seed=...) or step(x, seed=...))")
        if self.seeded:
            meta = seeded_metadata(self.model, self.arm, self.info)
            info = export_seeded(self.model, self.arm, fmt, path, dtype, meta=meta)
        else:
            info = export_model(self.model, fmt, path, dtype, meta=export_metadata(self.model, self.info))
        if check:
            if self.seeded:
                diff = check_seeded_export(self.model, self.arm, info, reach=self.reach, z_range=self.domain["z_range"])
                against = "the torch path (the seeded coding, then the model)"
            else:
                diff, against = check_export(self.model, info), "model.step"
            limit = 1e-4 if info.dtype == "float32" else 1e-9
            if not diff <= limit:
                raise ExportError(f"{path}: the export differs from {against} by {diff:.3g} (> {limit:g})")
        return info


def _descend(arm, out: NetworkIKResult, x: np.ndarray, z: Optional[Tensor], tol: float) -> None:
    """The refined rows that stopped on a stationary point of phi that is no minimum (``optimum``
    -1: g = 0 holds at maxima and saddles too, and a network trained on a map with jumps may
    answer between two minima, near the maximum that parts them): on an arm with one redundant
    degree each walks its self-motion manifold from there both ways, downhill only
    (:func:`trace_best`, at most :data:`DESCENT_LENGTH` rad each way in :data:`DESCENT_STEP` steps),
    and Newton (the refinement's stall rule) starts again from the walk's best sample. The new
    answer replaces the old where it converged inside the limits to a minimum of lower phi; its
    iterations are added, ``out.descended`` marks it."""
    from .solve.pose import optimum_kind
    from .solve.selfmotion import trace_best

    out.descended = torch.zeros(len(out), dtype=torch.bool, device=out.q.device)
    optimum = out.optimum.cpu()
    rows = torch.nonzero((optimum == -1) & out.reachable.cpu())[:, 0]
    if arm.r != 1 or not len(rows):
        return
    q_old, q0 = out.q.cpu().to(torch.float64)[rows], out.q0.cpu().to(torch.float64)[rows]
    xr = torch.as_tensor(x, dtype=torch.float64)[rows]
    zr = torch.zeros(len(rows), 1, dtype=torch.float64) if z is None else z.cpu().to(torch.float64)[rows]
    start = trace_best(arm, xr, q_old, q0, step=DESCENT_STEP, length=DESCENT_LENGTH, downhill=True).q
    sol = solve_extended(arm, xr, start, q0=q0, z=zr, tol=tol, stall_patience=REFINE_STALL)
    ok = sol.converged & sol.within_limits
    kind = torch.zeros_like(optimum[rows])
    if bool(ok.any()):
        kind[ok] = optimum_kind(arm, sol.q[ok], q0[ok], xr[ok])
    take = ok & (kind == 1) & (arm.criterion(sol.q, q0) < arm.criterion(q_old, q0))
    if not bool(take.any()):
        return
    at = rows[take].to(out.q.device)
    out.q[at] = sol.q[take].to(out.q)
    out.optimum[at] = 1
    out.descended[at] = True
    out.iterations[at] += sol.iterations[take].to(out.iterations)
    out.nearest[at] = sol.fk[take].to(out.nearest)
    _residual_figures(arm, out, at, sol.F[take].to(out.residual))


def _optimum(arm, out: NetworkIKResult, x: np.ndarray) -> Tensor:
    """:func:`~mnn_torch.solve.pose.optimum_kind` of the reachable rows of a refined result (0 elsewhere)."""
    from .solve.pose import optimum_kind

    kind = torch.zeros(len(out), dtype=torch.int64)
    ok = out.reachable.cpu()
    if bool(ok.any()):
        q, q0 = out.q.cpu().to(torch.float64), out.q0.cpu().to(torch.float64)
        kind[ok] = optimum_kind(arm, q[ok], q0[ok], torch.as_tensor(x, dtype=torch.float64)[ok])
    return kind.to(out.q.device)


def load_network_ik(ckpt: str | Path, device: str = "cpu", dtype: Optional[str] = None) -> NetworkIK:
    """A :class:`NetworkIK` from a training checkpoint (network, arm and home posture).

    ``dtype`` ("float32"/"float64") overrides the stored one for the network;
    the Newton refinement is always float64.
    """
    from .checkpoint import load_model

    model, info, cfg, starts = load_model(ckpt, device=device, dtype=dtype, with_starts=True)
    arm = make_arm(cfg.arm)
    meta = info.get("dataset", {}).get("train", {}) or {}
    home = meta.get("home") or cfg.data.home
    domain = {"region": meta["region"], "z_range": meta["z_range"]} if "region" in meta and "z_range" in meta else None
    if starts is not None:
        from .checkpoint import CheckpointError
        from .starts import starts_from_state

        try:
            starts = starts_from_state(info["starts"], starts, arm).to(device)
        except (KeyError, TypeError, ValueError, RuntimeError) as e:
            raise CheckpointError(f"{ckpt}: the starts network it carries is not usable: {e}") from None
    return NetworkIK(model, arm, home=home, info=info, cfg=cfg, domain=domain, starts=starts)
