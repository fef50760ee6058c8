"""The control laws of E3 (paper section 4, Figs. 6-8) and the desired path.

Every controller takes the arm and plain gains (floats), never a config
object; ``make_controllers`` in :mod:`mnn_torch.paper.control.experiment` maps the
config onto them. Each has ``reset(q_init, path)`` and
``__call__(t, q, qd, x_d) -> tau`` with (n,) float64 tensors.

    ``RMRC``          eq. (11), tau = Kv (J_F^-1 Kp (X_d - X) - qd), with the
                      extended direct model X = F(q; q0) = (f(q), g(q; q0)) of
                      eq. (2), X_d = (x_d, 0) and J_F = dF/dq (n x n). q0 is the
                      posture at reset, held fixed: g(q; q0) = 0 is then "joint
                      displacement from the start is optimal on the self-motion
                      manifold" (the fixed-reference reading of eq. 5; it holds
                      trivially at t = 0, so the run starts with X = X_d). J_F is
                      inverted exactly (no regularisation), which is the point of
                      the comparison; an exactly singular J_F gives a non-finite
                      torque and stops the run.
    ``DLS``           tau = Kv (J^T (J J^T + lam^2 I)^-1 Kp (x_d - x) - qd), the
                      damped least-squares rate on the task Jacobian J (2 x n).
    ``PseudoInverse`` eq. (1) in the same loop, tau = Kv (J^+ Kp (x_d - x) +
                      (I - J^+ J) v - qd), v = -dphi/dq(q; q0) (eq. 5, same q0 as
                      RMRC): the null-space motion descends the criterion.
    ``NeuralController`` position control through an inverse geometric model:
                      the IK map (the MNN with z = 0) is queried at ``samples``
                      equally spaced points of the desired path, in path order
                      (one memory step per sample), q_d(t) is interpolated
                      linearly in time between them, and tau = Kp_j (q_d - q) -
                      Kd_j qd. The map is any callable ``ik_fn(x (S, 2)) -> q (S, n)``.

On a plant with dynamics the law's output u reaches the motors through
:class:`Compensated`: ``none`` applies u as the joint torque, ``gravity`` adds
the plant's gravity torque g(q), ``computed_torque`` applies M(q) u + c(q, qd)
+ g(q) (the plant's inverse dynamics with u as the joint acceleration).
With ``gain_scaling="inertia"`` (modes none and gravity) u is first scaled
per joint by D = diag M(q_start), the inertia each joint drives at the start
posture: every joint-space gain of the law (the neural PD's kp_joint and
kd_joint, the rate laws' velocity gain kv) becomes gain x M_jj, the standard
independent-joint tuning, so each joint responds as the unit-inertia joint
the gains were tuned for (coupling and the change of M(q) along the run are
left to the loop). On the ideal plant D = I: the same run bit for bit.
Eq. (11) as the paper writes it, tau = Kv (J^-1 Kp (X_d - X) - q_dot), is a
velocity servo on a unit-inertia joint: on a real arm that is the
``computed_torque`` mode (with it MuJoCo reproduces the ideal plant's run);
``gravity`` is eq. (11) used as a torque law on the real arm, the common
industrial reading (a joint velocity loop of gain Kv, gravity held by the
drive).

The desired path (:class:`LinePath`): x_d(t) moves linearly from ``start`` to
``end`` in ``duration`` seconds and then holds ``end`` for ``hold`` seconds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Optional

import torch

from ..config import CIRCLE_CONTROLLERS, COMPENSATIONS, CONTROLLERS, GAIN_SCALINGS  # the choice lists, stated in the lab's config
from ...kinematics.base import SINGULAR_RCOND
from ...kinematics.planar import PlanarArm
from ...solve.rates import dls_rate, pinv_rate
from .plant import DTYPE, as_vector

__all__ = ["samples_at_step", "LinePath", "RMRC", "DLS", "PseudoInverse", "NeuralController", "Compensated", "COMPENSATIONS", "GAIN_SCALINGS", "CONTROLLERS",
           "CIRCLE_CONTROLLERS", "IKFn"]

IKFn = Callable[[torch.Tensor], torch.Tensor]


@dataclass
class LinePath:
    """x_d(t): start -> end at constant speed in ``duration`` s, then ``hold`` s at end.

    start, end: (2,) points (any sequence; stored as float64 tensors).
    """

    start: torch.Tensor
    end: torch.Tensor
    duration: float
    hold: float = 0.0

    def __post_init__(self):
        self.start = as_vector(self.start, "start", 2)
        self.end = as_vector(self.end, "end", 2)
        if not (self.duration > 0 and math.isfinite(self.duration)):
            raise ValueError(f"duration must be a positive number of seconds, got {self.duration}")
        if not (self.hold >= 0 and math.isfinite(self.hold)):
            raise ValueError(f"hold must be >= 0 seconds, got {self.hold}")

    @property
    def t_end(self) -> float:
        return self.duration + self.hold

    def __call__(self, t: float) -> torch.Tensor:
        """Desired point at time t (s). Returns: (2,)."""
        s = min(max(t / self.duration, 0.0), 1.0)
        return self.start + s * (self.end - self.start)

    def sample(self, count: int) -> tuple[torch.Tensor, torch.Tensor]:
        """``count`` equally spaced points of the moving part, start and end included.

        Returns: times (count,) in [0, duration] and points (count, 2).
        """
        if count < 2:
            raise ValueError(f"need at least 2 samples of the path, got {count}")
        s = torch.linspace(0.0, 1.0, count, dtype=DTYPE)
        return s * self.duration, self.start + s[:, None] * (self.end - self.start)


def samples_at_step(start, end, step: float) -> int:
    """Query points of a straight path start -> end spaced at most ``step``
    apart, both ends included (at least 2): the network sees its inputs at the
    spacing it was trained at (data.step)."""
    length = float(torch.linalg.vector_norm(as_vector(end, "end", 2) - as_vector(start, "start", 2)))
    return max(2, int(math.ceil(length / step - 1e-9)) + 1)


class _AroundStart:
    """Rate controllers whose redundancy reference q0 is the posture at reset."""

    def __init__(self, arm: PlanarArm, kp: float, kv: float):
        self.arm, self.kp, self.kv = arm, float(kp), float(kv)
        self.q0: Optional[torch.Tensor] = None

    def reset(self, q_init: torch.Tensor, path=None) -> None:
        self.q0 = as_vector(q_init, "q_init", self.arm.n)

    def _need_reset(self) -> None:
        if self.q0 is None:
            raise RuntimeError(f"{type(self).__name__}.reset(q_init) must be called before the first step")


class RMRC(_AroundStart):
    """Resolved motion rate control on the extended model, eq. (11).

    tau = kv (J_F^-1 kp (X_d - X) - qd), X = F(q; q0), X_d = (x_d, 0), q0 =
    the posture at reset. No regularisation: near a singular J_F the rate is
    huge by design.
    """

    def __call__(self, t: float, q: torch.Tensor, qd: torch.Tensor, x_des: torch.Tensor) -> torch.Tensor:
        """q, qd: (n,), x_des: (2,). Returns: tau (n,)."""
        self._need_reset()
        X = self.arm.extended(q, self.q0)
        X_d = torch.cat([x_des, torch.zeros(self.arm.r, dtype=q.dtype)])
        JF = self.arm.extended_jacobian(q, self.q0)
        LU, piv, info = torch.linalg.lu_factor_ex(JF)
        d = LU.diagonal().abs()
        if int(info) != 0 or not bool(d.min() >= SINGULAR_RCOND * d.max()):
            # singular (an exact 0 pivot on one CPU is 1e-17 on another): the inverse of eq. (11) does not exist
            rate = torch.full_like(q, math.nan)
        else:
            rate = torch.linalg.lu_solve(LU, piv, (self.kp * (X_d - X))[:, None])[:, 0]  # J_F^-1 Kp (X_d - X)
        return self.kv * (rate - qd)  # eq. (11)


class DLS:
    """Damped least-squares rate control: tau = kv (J^T (J J^T + lam^2 I)^-1 kp (x_d - x) - qd)."""

    def __init__(self, arm: PlanarArm, kp: float, kv: float, damping: float):
        self.arm, self.kp, self.kv, self.damping = arm, float(kp), float(kv), float(damping)

    def reset(self, q_init: torch.Tensor, path=None) -> None:
        """Stateless; present for the controller protocol."""

    def __call__(self, t: float, q: torch.Tensor, qd: torch.Tensor, x_des: torch.Tensor) -> torch.Tensor:
        """q, qd: (n,), x_des: (2,). Returns: tau (n,)."""
        J = self.arm.jacobian(q)
        rate = dls_rate(J, self.kp * (x_des - self.arm.fk(q)), self.damping)
        return self.kv * (rate - qd)


class PseudoInverse(_AroundStart):
    """Eq. (1) in the rate loop: tau = kv (J^+ kp (x_d - x) + (I - J^+ J) v - qd).

    v = -dphi/dq (q; q0) (eq. 5), q0 = the posture at reset, so the null-space
    term pulls the self-motion back toward the start posture.
    """

    def __call__(self, t: float, q: torch.Tensor, qd: torch.Tensor, x_des: torch.Tensor) -> torch.Tensor:
        """q, qd: (n,), x_des: (2,). Returns: tau (n,)."""
        self._need_reset()
        J = self.arm.jacobian(q)
        v = -self.arm.criterion_grad(q, self.q0)
        rate = pinv_rate(J, self.kp * (x_des - self.arm.fk(q)), v)  # eq. (1)
        return self.kv * (rate - qd)


class NeuralController:
    """Joint PD on q_d(t) from an inverse geometric model queried along the path.

    At reset the path is sampled at ``samples`` equally spaced points (times
    t_s, points x_s) and ``ik_fn(x_s)`` gives q_s (S, n) in one pass, in path
    order, so a memory network advances its state once per sample. Then
    q_d(t) interpolates q_s linearly in time (q_s[-1] after the last sample)
    and tau = kp_joint (q_d - q) - kd_joint qd.

    Args:
        ik_fn: callable (S, 2) float64 tensor -> (S, n) joint angles.
    """

    def __init__(self, ik_fn: IKFn, kp_joint: float, kd_joint: float, samples: int = 20):
        if samples < 2:
            raise ValueError(f"samples must be >= 2, got {samples}")
        self.ik_fn = ik_fn
        self.kp, self.kd, self.samples = float(kp_joint), float(kd_joint), int(samples)
        self.t_s: Optional[torch.Tensor] = None
        self.x_s: Optional[torch.Tensor] = None
        self.q_s: Optional[torch.Tensor] = None

    def reset(self, q_init: torch.Tensor, path: LinePath) -> None:
        if not hasattr(path, "sample"):
            raise TypeError("the neural controller needs a path with .sample(count), e.g. LinePath")
        n = as_vector(q_init, "q_init").numel()
        self.t_s, self.x_s = path.sample(self.samples)
        with torch.no_grad():
            q_s = self.ik_fn(self.x_s.clone())
        q_s = torch.as_tensor(q_s).detach().to(DTYPE)
        if tuple(q_s.shape) != (self.samples, n):
            raise ValueError(f"ik_fn must return ({self.samples}, {n}) joint angles, got {tuple(q_s.shape)}")
        self.q_s = q_s

    def desired_joints(self, t: float) -> torch.Tensor:
        """q_d(t), linear in time between the samples. Returns: (n,)."""
        if self.q_s is None:
            raise RuntimeError("NeuralController.reset(q_init, path) must be called before the first step")
        t_s = self.t_s
        i = int(torch.searchsorted(t_s, torch.tensor([t], dtype=DTYPE), right=True)[0]) - 1
        i = min(max(i, 0), len(t_s) - 2)
        w = min(max((t - float(t_s[i])) / float(t_s[i + 1] - t_s[i]), 0.0), 1.0)
        return (1.0 - w) * self.q_s[i] + w * self.q_s[i + 1]

    def __call__(self, t: float, q: torch.Tensor, qd: torch.Tensor, x_des: torch.Tensor) -> torch.Tensor:
        """q, qd: (n,); x_des is not used (the path was sampled at reset). Returns: tau (n,)."""
        return self.kp * (self.desired_joints(t) - q) - self.kd * qd


class Compensated:
    """A control law whose output u reaches the motors through the plant's dynamics.

    mode ``none``: tau = D u; ``gravity``: tau = D u + g(q); ``computed_torque``:
    tau = M(q) u + c(q, qd) + g(q) = ``plant.inverse_dynamics(q, qd, u)``.
    D = I, or with ``gain_scaling="inertia"`` diag M(q_init) from
    ``plant.mass_matrix`` at reset (modes none and gravity; computed torque
    already multiplies by the full M(q)). ``plant`` is anything with
    ``gravity(q)``, ``inverse_dynamics(q, qd, qdd)`` and ``mass_matrix(q)``
    (:class:`~mnn_torch.paper.control.plant.IdealPlant`, where every mode and
    scaling is tau = u, or :class:`~mnn_torch.paper.control.sim_mujoco.MujocoPlant`).
    """

    def __init__(self, law: Callable, plant, mode: str, gain_scaling: str = "none"):
        if mode not in COMPENSATIONS:
            raise ValueError(f"compensation must be one of {', '.join(COMPENSATIONS)}, got {mode!r}")
        if gain_scaling not in GAIN_SCALINGS:
            raise ValueError(f"gain_scaling must be one of {', '.join(GAIN_SCALINGS)}, got {gain_scaling!r}")
        self.law, self.plant, self.mode, self.gain_scaling = law, plant, mode, gain_scaling
        self.scale: Optional[torch.Tensor] = None

    def reset(self, q_init: torch.Tensor, path=None) -> None:
        self.scale = None
        if self.gain_scaling == "inertia" and self.mode != "computed_torque":
            M = torch.as_tensor(self.plant.mass_matrix(q_init), dtype=DTYPE)
            self.scale = torch.diagonal(M).clone()  # M_jj(q_init), (n,)
        reset = getattr(self.law, "reset", None)
        if reset is not None:
            reset(q_init, path)

    def __call__(self, t: float, q: torch.Tensor, qd: torch.Tensor, x_des: torch.Tensor) -> torch.Tensor:
        """q, qd: (n,), x_des: the desired task point. Returns: the motor torque (n,)."""
        u = torch.as_tensor(self.law(t, q, qd, x_des), dtype=DTYPE)
        if self.mode == "computed_torque":
            return self.plant.inverse_dynamics(q, qd, u) if bool(torch.isfinite(u).all()) else u
        if self.scale is not None:
            u = self.scale * u
        if self.mode == "none" or not bool(torch.isfinite(u).all()):
            return u
        return u + self.plant.gravity(q)
