"""The ideal plant of E3 (paper section 4, Figs. 6-8) and the closed-loop run.

The paper gives no robot dynamics. The default plant is the one that makes
every difference between runs come from the control law: decoupled
unit-inertia joints, ``q_ddot = tau``, integrated by semi-implicit
(symplectic) Euler with a fixed step dt::

    qd_(k+1) = qd_k + dt tau_k
    q_(k+1)  = q_k + dt qd_(k+1)

No gravity, friction, joint limits or torque limits. A physics plant with
inertia, coupling and gravity is :class:`mnn_torch.paper.control.sim_mujoco.MujocoPlant`;
both implement the plant protocol used by :func:`simulate`:

    reset(q, qd)                      set the state (n,), (n,)
    step(tau) -> (q, qd)              apply tau (n,) for one step dt
    inverse_dynamics(q, qd, qdd)      tau (n,) that gives qdd at (q, qd)
    gravity(q)                        the joint torque (n,) that holds q at rest
    mass_matrix(q)                    M(q) (n, n)

For the ideal plant the last three are ``qdd``, 0 and I, so every
compensation mode and gain scaling of
:class:`~mnn_torch.paper.control.controllers.Compensated` is the identity on it.

A run stops early, and is marked unstable, when a state or torque is not
finite (``"non-finite"``) or a joint speed exceeds ``speed_limit``
(``"speed>limit"``).

All tensors are float64; trajectories come back as numpy arrays.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Optional

import numpy as np
import torch

from ..config import PLANTS  # the plants E3 can run on, stated in the lab's config
from ...kinematics.base import Kinematics

__all__ = ["DTYPE", "PLANTS", "IdealPlant", "SimResult", "simulate", "as_vector"]

DTYPE = torch.float64


def as_vector(x, name: str, size: Optional[int] = None) -> torch.Tensor:
    """A fresh float64 (size,) tensor from any array-like; ValueError on a wrong size."""
    t = torch.as_tensor(x, dtype=DTYPE).detach().clone().reshape(-1)
    if size is not None and t.numel() != size:
        raise ValueError(f"{name} must have {size} entries, got {t.numel()}")
    return t


class IdealPlant:
    """Decoupled unit-inertia joints q_ddot = tau, semi-implicit Euler with step dt."""

    name = "ideal"
    gravity_on = False

    def __init__(self, n: int, dt: float):
        if not (dt > 0 and math.isfinite(dt)):
            raise ValueError(f"dt must be a positive number of seconds, got {dt}")
        self.n, self.dt = int(n), float(dt)
        self.q = torch.zeros(self.n, dtype=DTYPE)
        self.qd = torch.zeros(self.n, dtype=DTYPE)

    def reset(self, q: torch.Tensor, qd: torch.Tensor) -> None:
        self.q = as_vector(q, "q", self.n)
        self.qd = as_vector(qd, "qd", self.n)

    def step(self, tau: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """One step: qd += dt tau; q += dt qd. Returns the new (q, qd)."""
        self.qd = self.qd + self.dt * tau
        self.q = self.q + self.dt * self.qd
        return self.q, self.qd

    def inverse_dynamics(self, q: torch.Tensor, qd: torch.Tensor, qdd: torch.Tensor) -> torch.Tensor:
        """M = I, no bias forces: tau = qdd."""
        return torch.as_tensor(qdd, dtype=DTYPE)

    def gravity(self, q: torch.Tensor) -> torch.Tensor:
        """No gravity: zeros (n,)."""
        return torch.zeros(self.n, dtype=DTYPE)

    def mass_matrix(self, q: torch.Tensor) -> torch.Tensor:
        """Unit inertia, decoupled: I (n, n)."""
        return torch.eye(self.n, dtype=DTYPE)


@dataclass
class SimResult:
    """One closed-loop run. T = recorded steps (fewer than planned if it stopped).

    t: (T,) s; q, qd, tau: (T, n) (tau[k] is the torque applied after state k,
    NaN for the last state); x: (T, x_dim) end effector (``arm.fk``: (x1, x2)
    for a planar arm, a spatial arm's task code); x_des: (T, x_dim);
    reason: None, "non-finite" or "speed>limit" (the run stopped early).
    """

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    tau: np.ndarray
    x: np.ndarray
    x_des: np.ndarray
    reason: Optional[str] = None

    @property
    def stopped(self) -> bool:
        return self.reason is not None


def _start(arm: Kinematics, controller: Callable, q_init, desired_fn: Callable, dt: float, qd_init, plant) -> tuple:
    """The run's plant (default :class:`IdealPlant`) reset to (q_init, qd_init), and the controller
    reset when it can be: returns (plant, q, qd)."""
    if not (dt > 0 and math.isfinite(dt)):
        raise ValueError(f"dt must be a positive number of seconds, got {dt}")
    n = arm.n
    if plant is None:
        plant = IdealPlant(n, dt)
    elif abs(plant.dt - dt) > 1e-15:
        raise ValueError(f"the plant steps {plant.dt} s, the run asks for dt = {dt} s")
    q = as_vector(q_init, "q_init", n)
    qd = torch.zeros(n, dtype=DTYPE) if qd_init is None else as_vector(qd_init, "qd_init", n)
    plant.reset(q, qd)
    reset = getattr(controller, "reset", None)
    if reset is not None:
        reset(q.clone(), desired_fn)
    return plant, q, qd


def _closed_loop(arm: Kinematics, controller: Callable, plant, q, qd, desired_fn: Callable, dt: float, steps: int,
                 speed_limit: float, rec: tuple) -> tuple:
    """Steps the loop from (q, qd), state k into row k of ``rec`` = (Q, QD, TAU, XD), until
    ``steps`` or a stop: returns (k of the last state recorded, reason or None)."""
    Q, QD, TAU, XD = rec
    reason = None
    k = 0
    while True:
        t = k * dt
        x_des = as_vector(desired_fn(t), "desired_fn(t)", arm.x_dim)
        Q[k], QD[k], XD[k] = q, qd, x_des
        if float(qd.abs().max()) > speed_limit:
            reason = "speed>limit"
            break
        if k == steps:
            break
        tau = torch.as_tensor(controller(t, q, qd, x_des), dtype=DTYPE)
        if not bool(torch.isfinite(tau).all()):
            reason = "non-finite"
            break
        TAU[k] = tau
        q, qd = plant.step(tau)
        if not (bool(torch.isfinite(q).all()) and bool(torch.isfinite(qd).all())):
            reason = "non-finite"
            break
        k += 1
    return k, reason


@torch.no_grad()
def simulate(
    arm: Kinematics,
    controller: Callable,
    q_init: torch.Tensor,
    desired_fn: Callable[[float], torch.Tensor],
    t_end: float,
    dt: float,
    speed_limit: float = math.inf,
    qd_init: Optional[torch.Tensor] = None,
    plant=None,
) -> SimResult:
    """Run ``controller`` on ``plant`` from (q_init, qd_init) for t_end s.

    ``plant`` defaults to :class:`IdealPlant` (arm.n, dt); another plant must
    use the same step dt. ``controller.reset(q_init, desired_fn)`` is called
    first when it exists; ``controller(t, q, qd, x_des) -> tau`` at every
    step, x_des = desired_fn(t) (arm.x_dim,). Stops after recording a state with max
    |qd| > speed_limit, or before a non-finite torque or state.
    q_init, qd_init: (n,). Returns: :class:`SimResult`.
    """
    plant, q, qd = _start(arm, controller, q_init, desired_fn, dt, qd_init, plant)
    n = arm.n
    steps = int(round(t_end / dt))
    Q = torch.empty(steps + 1, n, dtype=DTYPE)
    QD = torch.empty_like(Q)
    TAU = torch.full_like(Q, math.nan)
    XD = torch.empty(steps + 1, arm.x_dim, dtype=DTYPE)
    k, reason = _closed_loop(arm, controller, plant, q, qd, desired_fn, dt, steps, speed_limit, (Q, QD, TAU, XD))
    T = k + 1
    times = torch.arange(T, dtype=DTYPE) * dt
    return SimResult(
        t=times.numpy(),
        q=Q[:T].numpy(),
        qd=QD[:T].numpy(),
        tau=TAU[:T].numpy(),
        x=arm.fk(Q[:T]).numpy(),
        x_des=XD[:T].numpy(),
        reason=reason,
    )
