"""Paths: a sequence of targets becomes a joint trajectory that stays on its branch.

Point t is solved by the seeded route (:mod:`mnn_torch.runtime.seeded`) from the answer at point
t - 1: phi is the joint displacement measured from it (the paper's "minimum joint
displacement between two successive points", eq. 5), that seed moved a little toward the
middle of the joint ranges (:data:`CENTRE`), the network answers, Newton corrects to ``tol``;
the first point is solved from the user's seed. The whole path is one compiled call
(:mod:`mnn_torch.solve._path_kernel`).

Continuity: no joint moves more than ``max_joint_step`` (rad) between successive points
(default :func:`step_bound`, from the path's own spacing). Inside a path the route takes no
restart from the table and no direct answer beyond the bound, and where the route finds
nothing within the bound the pose alone is searched from the posture before (continuity
before phi's optimum: such a point is ``z_not_attained``). Where that fails too, the points
before it are walked again with the joints near a limit centred more strongly
(:data:`BACKTRACK`); a point that still
needs more is a **break**, named by its index and a reason (:data:`REASONS`):

``unreachable``
    no route reaches the pose (the walk holds the posture before it);
``limit``
    the posture before it has a joint on its limit (within :data:`ON_LIMIT`): the branch it
    follows ends there;
``singularity``
    the posture before it is near a singularity (the task Jacobian's smallest singular value
    below :data:`SINGULAR`): the path asks for a joint speed beyond the bound;
``jump``
    the pose is reached only farther than the bound (on another branch).

At a break the point is solved by the whole route (restarts included) and the walk goes on.
Then the path is walked again from the other solutions of its first pose (phi measured from
the seed) and of the point before the first break (backward to the start, then forward to the
end): the walks without a break are the **alternatives**, ranked by their joint motion.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Optional

import numpy as np
import torch
from torch import Tensor, nn

from ..data.regions import Reach
from ..kinematics.base import Kinematics
from .seeded import MAX_JUMP, RESTARTS, SOLUTION_STARTS, SOLUTION_TOL, check_seeds, restart_table, route_options
from ..solve import route
from ..solve.newton import STATUS

__all__ = ["REASONS", "MIN_STEP_BOUND", "STEP_LEVER", "STEP_FACTOR", "SINGULAR", "CENTRE", "BACKTRACK", "ALTERNATIVES", "PathBreak",
           "PathAlternative", "PathResult", "joint_motion", "point_seeds", "step_bound", "solve_path"]

#: Why a path breaks at a point (module docstring).
REASONS = ("jump", "limit", "singularity", "unreachable")
#: The default bound (:func:`step_bound`): at least this (rad) ...
MIN_STEP_BOUND = 0.1
#: ... else STEP_FACTOR times the largest step of the path, a position step counted as the
#: joint step that moves a point STEP_LEVER metres from a joint's axis by that much.
STEP_LEVER, STEP_FACTOR = 0.1, 2.0
#: The smallest singular value of the task Jacobian below which a break is a singularity's.
SINGULAR = 1e-2
#: Point t's seed is the answer before it moved toward the middle of the joint ranges by the
#: fraction CENTRE x its step (as :func:`_spacing`, at most 0.5): phi's optimum then drifts
#: away from the limits along the self-motion manifold, the classic null-space limit
#: avoidance, through the seed alone (docs/decisions.md: the measured choice).
CENTRE = 0.2
#: Before a break: the last 32, then 128, then 512 points walked again, the joints within 10% of
#: their range from a limit at the break (``solve._path_kernel.NEAR_LIMIT``) centred 32 times as
#: strongly (at most halfway to the middle per point), the others as before; the first walk that
#: reaches the point is kept. Rows: (points, the others' factor, the near joints' factor).
BACKTRACK = ((32, 1.0, 32.0), (128, 1.0, 32.0), (512, 1.0, 32.0))
#: Solutions per anchor (the first pose, the point before the first break) walked again.
ALTERNATIVES = 8
#: A joint this close to its limit (rad) is on it (for a break's reason).
ON_LIMIT = 1e-3


@dataclass
class PathBreak:
    """Point ``index`` of the path needs a joint to move more than the bound, for ``reason``."""

    index: int
    reason: str


@dataclass
class PathAlternative:
    """A walk of the whole path without a break: q (T, n), from a solution of point ``anchor``;
    ``motion`` as :attr:`PathResult.motion`."""

    q: Tensor
    anchor: int
    motion: float
    largest_step: float


@dataclass
class PathResult:
    """A path of T targets solved from ``seed`` (n,).

    q: (T, n) float64; status: (T,) int64 :data:`mnn_torch.solve.newton.STATUS` index per point;
    route: (T,) int64 :data:`mnn_torch.runtime.seeded.ROUTES` index; iterations: (T,) int64;
    step: (T,) float64 the largest joint move into each point (point 0: from the seed);
    residual: (T,) |F(q_t; s_t) - (x_t, z_t)|, s_t the point's seed (:func:`point_seeds`);
    centre: (T, n) the fraction each point's seed was moved toward the middle of each joint's range;
    breaks: the :class:`PathBreak` of every point that moved a joint more than
    ``max_joint_step``; alternatives: walks without a break, least motion first;
    clearance (T,) / contact (T,): with collision checking, each point's least signed distance
    (m) and the pair closer than the margin ("" where free), else None.
    """

    q: Tensor
    seed: Tensor
    status: Tensor
    route: Tensor
    iterations: Tensor
    step: Tensor
    residual: Tensor
    centre: Tensor
    max_joint_step: float
    breaks: list = field(default_factory=list)
    alternatives: list = field(default_factory=list)
    clearance: Optional[Tensor] = None
    contact: Optional[list] = None

    @property
    def continuous(self) -> bool:
        return not self.breaks

    @property
    def motion(self) -> float:
        """Total joint motion (rad): |q_0 - seed| + sum_t |q_t - q_{t-1}| (Euclidean norms)."""
        return joint_motion(self.q.numpy(), self.seed.numpy())

    @property
    def largest_step(self) -> float:
        """The largest joint move between successive points (rad; not from the seed)."""
        return float(self.step[1:].max()) if len(self.step) > 1 else 0.0

    def status_names(self) -> list:
        return [STATUS[i] for i in self.status.tolist()]


def joint_motion(q: np.ndarray, seed: np.ndarray) -> float:
    """Total joint motion (rad) of a trajectory q (T, n) from ``seed`` (n,): |q_0 - seed| + sum_t
    |q_t - q_{t-1}| (Euclidean norms)."""
    return float(np.linalg.norm(q[0] - seed) + np.linalg.norm(np.diff(q, axis=0), axis=-1).sum())


def _spacing(X: np.ndarray) -> np.ndarray:
    """(T,) each point's step from the point before (point 0: 0), max(|dp| / STEP_LEVER, angle)."""
    s = np.zeros(len(X))
    if len(X) > 1:
        x = torch.from_numpy(X)
        dp, ang = Reach.distance(x[:-1], x[1:])
        s[1:] = torch.maximum(dp / STEP_LEVER, ang).numpy()
    return s


def point_seeds(arm: Kinematics, before: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """(T, n) the seed of each point: the posture before it (T, n) moved toward the middle of the
    joint ranges by the fractions centre (T, n) (point 0's are 0: the user's seed)."""
    lo, hi = (t.numpy() for t in arm.joint_limits(torch.float64, "cpu"))
    return before + centre * (0.5 * (lo + hi) - before)


def step_bound(arm: Kinematics, x: Tensor) -> float:
    """The default ``max_joint_step`` of path x (T, x_dim): max(:data:`MIN_STEP_BOUND`,
    :data:`STEP_FACTOR` x the path's largest step), a step counted as max(|dp| / :data:`STEP_LEVER`,
    the rotation angle), at most :data:`mnn_torch.runtime.seeded.MAX_JUMP` (the route's branch bound)."""
    return _bound(_spacing(np.asarray(x, dtype=np.float64)))


def _bound(spacing: np.ndarray) -> float:
    return min(max(MIN_STEP_BOUND, STEP_FACTOR * float(spacing.max(initial=0.0))), MAX_JUMP)


def _reason(arm: Kinematics, status: int, before: np.ndarray) -> str:
    if status == 3:
        return "unreachable"
    lo, hi = (t.numpy() for t in arm.joint_limits(torch.float64, "cpu"))
    if ((before - lo <= ON_LIMIT) | (hi - before <= ON_LIMIT)).any():
        return "limit"
    J = arm.jacobian(torch.from_numpy(before)[None])[0]
    s = torch.linalg.svdvals(J[: arm.m])
    return "singularity" if float(s[-1]) < SINGULAR else "jump"


@torch.no_grad()
def solve_path(model: nn.Module, arm: Kinematics, x: Tensor, z: Tensor, seed: Tensor, *, reach: Reach,
               max_joint_step: Optional[float] = None, tol: float = 1e-10, max_iter: int = 100,
               alternatives: int = ALTERNATIVES, restarts: int = RESTARTS, centre: float = CENTRE) -> PathResult:
    """The path x (T, x_dim), z (T, r) from ``seed`` (n,) (float64 CPU rows; module docstring) by
    the compiled route of a seeded network. ValueError where that route does not apply, for a bad
    bound, or for a seed outside the limits."""
    compiled = route.compiled_route(model, arm, lambda: restart_table(arm))
    if compiled is None:
        raise ValueError(f"paths need the compiled seeded route: {route.why_unsupported(model, arm)}")
    check_seeds(arm, seed[None])
    if not (math.isfinite(centre) and centre >= 0):
        raise ValueError(f"centre must be a finite number >= 0, got {centre!r}")
    if isinstance(alternatives, bool) or not isinstance(alternatives, int) or alternatives < 0:
        raise ValueError(f"alternatives must be an int >= 0, got {alternatives!r}")
    X, Z, S = (np.ascontiguousarray(t.detach().to("cpu", torch.float64).numpy()) for t in (x, z, seed))
    T = len(X)
    spacing = _spacing(X)
    bound = _bound(spacing) if max_joint_step is None else float(max_joint_step)
    if not (math.isfinite(bound) and bound > 0):
        raise ValueError(f"max_joint_step must be a finite number > 0 (rad), got {max_joint_step!r}")
    full = route_options(tol, max_iter, restarts, reach)
    walk = route.PathWalk(compiled, X, Z, bound, full, np.minimum(centre * spacing, 0.5), BACKTRACK)
    first = compiled.solve(X[:1], Z[:1], S[None], **full)
    walk.Q[0], walk.INFO[0] = first.arrays["q"][0], first.arrays["info"][0]
    if T > 1:
        walk.one(walk.Q[0].copy(), resume=True)
    out = _result(arm, walk, S, bound)
    if out.breaks and alternatives:
        out.alternatives = _alternatives(arm, compiled, walk, out, S, alternatives)
    return out


def _result(arm: Kinematics, walk: route.PathWalk, seed: np.ndarray, bound: float) -> PathResult:
    Q = walk.Q
    before = np.concatenate([seed[None], Q[:-1]])
    step = np.abs(Q - before).max(-1)
    qt = torch.from_numpy(Q)
    F = arm.extended_residual(qt, torch.from_numpy(point_seeds(arm, before, walk.CU)), torch.from_numpy(walk.X),
                              torch.from_numpy(walk.Z))
    residual = torch.linalg.vector_norm(torch.where(torch.isfinite(F), F, math.inf), dim=-1)
    status = walk.field("status")
    breaks = [PathBreak(int(t), _reason(arm, int(status[t]), Q[t - 1])) for t in np.flatnonzero(walk.BREAK)]
    return PathResult(q=qt, seed=torch.from_numpy(seed), status=torch.from_numpy(status.copy()),
                      route=torch.from_numpy(walk.field("route").copy()),
                      iterations=torch.from_numpy(walk.field("iterations").copy()), step=torch.from_numpy(step),
                      residual=residual, centre=torch.from_numpy(walk.CU.copy()), max_joint_step=bound, breaks=breaks)


def _alternatives(arm: Kinematics, compiled, walk: route.PathWalk, out: PathResult, seed: np.ndarray, k: int) -> list:
    """The walks without a break from the other solutions of point 0 (from the seed) and of the point
    before the first break (from the answer there), least motion first, distinct to SOLUTION_TOL."""
    b = out.breaks[0].index - 1
    anchors = [(0, seed)] + ([(b, out.q[b].numpy())] if b > 0 else [])
    starts, at = [], []
    for t, s in anchors:
        got = compiled.solve(walk.X[t:t + 1], walk.Z[t:t + 1], np.ascontiguousarray(s[None]), solutions=k,
                             starts=SOLUTION_STARTS, **walk.opts).arrays
        for j in range(int(max(got["count"][0], 0))):
            q = got["solutions"][0, j]
            if np.abs(q - out.q[t].numpy()).max() > SOLUTION_TOL:
                starts.append(q)
                at.append(t)
    if not starts:
        return []
    Q, first = walk.many(np.array(starts), np.array(at))
    found: list[PathAlternative] = []
    for a in np.flatnonzero(first < 0):
        if all(np.abs(Q[a] - f.q.numpy()).max() > SOLUTION_TOL for f in found):
            found.append(PathAlternative(torch.from_numpy(Q[a]), int(at[a]), joint_motion(Q[a], seed),
                                         float(np.abs(np.diff(Q[a], axis=0)).max()) if len(Q[a]) > 1 else 0.0))
    keys = [int(round(min(f.motion, 1e9) * 1e9)) for f in found]
    return [found[i] for i in sorted(range(len(found)), key=lambda i: (keys[i], i))]

