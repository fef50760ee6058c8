"""What a solve returns: :class:`NetworkIKResult`, one row per target, and the
:class:`SolutionSet` of every solution of each target found on request."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np
import torch
from torch import Tensor

from ..solve.newton import STATUS

__all__ = ["OPTIMUM", "SolutionSet", "NetworkIKResult"]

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
    """Per-target result of :func:`mnn_torch.runtime.query.query`; B targets, n joints.

    q: (B, n) float64 joint solution (finite for every target);
    q0: (B, n) float64 reference posture of phi used (a broadcast view when one
        posture was given for all);
    residual: (B,) float64 |F(q; q0) - (x, z)|, against the requested target;
    reachable: (B,) bool, inside the annulus and (with refine) converged to tol;
    iterations: (B,) int64 Newton iterations (0 without refine);
    nearest: (B, x_dim) float64 nearest reachable point (planar: the target
        itself when it lies in the annulus; spatial: fk(q), what q reaches);
    fallback: (B,) bool, q comes from the cold retry from q0, not from the
        network's start (refine only; see :func:`mnn_torch.runtime.query.query`);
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
        manifold from a refined answer that was no minimum (:func:`mnn_torch.runtime.network_ik.NetworkIK.solve`'s descent); else None.
    within_reach: (B,) bool, seeded solves (:func:`mnn_torch.runtime.query.query_seeded`): the target lies within the
        network's reach of the seed's pose (the direct route's condition); else None.
    proposals: (B,) int64, seeded solves: the learned starts tried (:mod:`mnn_torch.runtime.starts`); else None.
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
        """:data:`mnn_torch.runtime.seeded.ROUTES` name of every target (seeded solves), else None."""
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
