"""Closed-loop control near singularities: experiment E3 (paper section 4, Figs. 6-8).

The paper compares resolved motion rate control (RMRC, eq. 11) with the trained
network used as an inverse geometric model in a position-control loop, on
straight lines that start at, run to, or leave the workspace boundary of the
arm l = (2, 0.5, 0.5). It gives no robot dynamics, gains or time step, so this
module fixes them (values in :class:`~mnn_torch.config.ControlConfig`):

Plant (the same for every controller)
    Decoupled unit-inertia joints, ``q_ddot = tau``, integrated by
    semi-implicit (symplectic) Euler with a fixed step dt::

        qd_(k+1) = qd_k + dt tau_k
        q_(k+1)  = q_k + dt qd_(k+1)

    No gravity, friction, joint limits or torque limits: every difference
    between the runs comes from the control law. A run stops early, and is
    marked unstable, when a state or torque is not finite (``"non-finite"``)
    or a joint speed exceeds ``speed_limit`` (``"speed>limit"``); a run that
    completes but whose joint velocities keep reversing faster than
    ``osc_max_hz`` is marked ``"oscillation"`` (:func:`oscillation_hz`).

Desired path (:class:`LinePath`)
    x_d(t) moves linearly from ``case.start`` to ``case.end`` in ``duration``
    seconds and then holds ``case.end`` for ``hold`` seconds. The run starts
    at rest in the constrained IK solution F(q; q_home) = (start, 0)
    (:func:`initial_posture`, warm-started from the caller's ``q_home``); a
    start outside the workspace is first projected onto it
    (:func:`~mnn_torch.solvers.nearest_reachable`). The end point is never
    projected: X3's E = (2.14, 2.14) lies 0.026 m outside the reach 3 m of
    this arm, and how each law copes with that is part of the experiment.

Controllers (each has ``reset(q_init, path)`` and ``__call__(t, q, qd, x_d) -> tau``)
    ``rmrc``    eq. (11), tau = Kv (J_F^-1 Kp (X_d - X) - qd), with the
                extended direct model X = F(q; q0) = (f(q), g(q; q0)) of
                eq. (2), X_d = (x_d, 0) and J_F = dF/dq (n x n). q0 is the
                posture at the start of the run, held fixed: g(q; q0) = 0 is
                then "joint displacement from the start is optimal on the
                self-motion manifold" (the fixed-reference reading of eq. 5;
                it holds trivially at t = 0, so the run starts with X = X_d).
                J_F is inverted exactly (no regularisation), which is the point
                of the comparison; an exactly singular J_F gives a non-finite
                torque and stops the run.
    ``dls``     tau = Kv (J^T (J J^T + lam^2 I)^-1 Kp (x_d - x) - qd), the
                damped least-squares rate on the task Jacobian J (2 x n).
    ``pinv``    eq. (1) in the same loop, tau = Kv (J^+ Kp (x_d - x) +
                (I - J^+ J) v - qd), v = -dphi/dq(q; q0) (eq. 5, same q0 as
                RMRC): the null-space motion descends the criterion.
    ``neural``  position control through an inverse geometric model: the IK
                map (the MNN with z = 0) is queried at ``samples`` equally
                spaced points of the desired path, in path order (one memory
                step per sample), q_d(t) is interpolated linearly in time
                between them, and tau = Kp_j (q_d - q) - Kd_j qd. The map is
                any callable ``ik_fn(x (S, 2)) -> q (S, n)``;
                :func:`exact_inverse` is a perfect one (Newton on F).

All tensors are float64; trajectories come back as numpy arrays.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, Mapping, Optional, Sequence

import numpy as np
import torch

from .config import CaseConfig, ControlConfig
from .kinematics import PlanarArm
from .solvers import dls_rate, nearest_reachable, pinv_rate, solve_extended

__all__ = [
    "LinePath",
    "SimResult",
    "CaseResult",
    "RMRC",
    "DLS",
    "PseudoInverse",
    "NeuralController",
    "make_controllers",
    "exact_inverse",
    "initial_posture",
    "simulate",
    "segment_distance",
    "oscillation_hz",
    "trace_metrics",
    "path_conditioning",
    "run_case",
]

DTYPE = torch.float64
IKFn = Callable[[torch.Tensor], torch.Tensor]


def _vec(x, name: str, size: Optional[int] = None) -> torch.Tensor:
    t = torch.as_tensor(x, dtype=DTYPE).detach().clone().reshape(-1)
    if size is not None and t.numel() != size:
        raise ValueError(f"{name} must have {size} entries, got {t.numel()}")
    return t


# ------------------------------------------------------------------ desired path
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
        self.start = _vec(self.start, "start", 2)
        self.end = _vec(self.end, "end", 2)
        if not (self.duration > 0 and math.isfinite(self.duration)):
            raise ValueError(f"duration must be a positive number of seconds, got {self.duration}")
        if not (self.hold >= 0 and math.isfinite(self.hold)):
            raise ValueError(f"hold must be >= 0 seconds, got {self.hold}")

    @classmethod
    def from_case(cls, case: CaseConfig, cfg: ControlConfig) -> "LinePath":
        return cls(case.start, case.end, cfg.duration, cfg.hold)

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


# ------------------------------------------------------------------ controllers
class _AroundStart:
    """Rate controllers whose redundancy reference q0 is the posture at reset."""

    def __init__(self, arm: PlanarArm, kp: float, kv: float):
        self.arm, self.kp, self.kv = arm, float(kp), float(kv)
        self.q0: Optional[torch.Tensor] = None

    def reset(self, q_init: torch.Tensor, path=None) -> None:
        self.q0 = _vec(q_init, "q_init", self.arm.n)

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
        rate, info = torch.linalg.solve_ex(JF, self.kp * (X_d - X))  # J_F^-1 Kp (X_d - X)
        if int(info) != 0:  # exactly singular: the inverse of eq. (11) does not exist
            rate = torch.full_like(q, math.nan)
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
        n = _vec(q_init, "q_init").numel()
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


#: The controllers :func:`make_controllers` builds (eq. 11 RMRC, damped least
#: squares, pseudo-inverse eq. 1, the neural controller). Config validation uses it.
CONTROLLERS = ("rmrc", "neural", "dls", "pinv")


def make_controllers(
    arm: PlanarArm, cfg: ControlConfig, ik_fn: Optional[IKFn] = None, names: Optional[Sequence[str]] = None
) -> dict:
    """The controllers named in ``names`` (default ``cfg.controllers``), in that order.

    ``neural`` needs ``ik_fn`` (e.g. the MNN wrapped with z = 0, or :func:`exact_inverse`).
    """
    out = {}
    for name in cfg.controllers if names is None else names:
        if name == "rmrc":
            out[name] = RMRC(arm, cfg.kp, cfg.kv)
        elif name == "dls":
            out[name] = DLS(arm, cfg.kp, cfg.kv, cfg.dls_damping)
        elif name == "pinv":
            out[name] = PseudoInverse(arm, cfg.kp, cfg.kv)
        elif name == "neural":
            if ik_fn is None:
                raise ValueError("the neural controller needs ik_fn (a trained model or exact_inverse)")
            out[name] = NeuralController(ik_fn, cfg.kp_joint, cfg.kd_joint, cfg.samples)
        else:
            raise ValueError(f"unknown controller {name!r}: use one of {', '.join(CONTROLLERS)}")
    return out


def exact_inverse(arm: PlanarArm, q_start: torch.Tensor, q0_mode: str = "previous", tol: float = 1e-10) -> IKFn:
    """A perfect stand-in for the network: Newton on F(q; q0) = (x, 0) along the samples.

    Each sample is projected onto the workspace, solved warm-started from the
    previous solution (``q_start`` for the first), with q0 = the previous
    solution (``"previous"``, as the training targets) or q_start (``"fixed"``).
    Returns: ik_fn (S, 2) -> (S, n).
    """
    if q0_mode not in ("previous", "fixed"):
        raise ValueError(f"q0_mode must be 'previous' or 'fixed', got {q0_mode!r}")
    q_start = _vec(q_start, "q_start", arm.n)

    def ik_fn(x: torch.Tensor) -> torch.Tensor:
        x = nearest_reachable(arm, x.to(DTYPE))
        last, out = q_start, []
        for k in range(x.shape[0]):
            q0 = last if q0_mode == "previous" else q_start
            last = solve_extended(arm, x[k], last, q0=q0, tol=tol).q
            out.append(last)
        return torch.stack(out)

    return ik_fn


def initial_posture(
    arm: PlanarArm, start: torch.Tensor, q_home: torch.Tensor, tol: float = 1e-10
) -> tuple[torch.Tensor, bool]:
    """Constrained IK at the path start: F(q; q_home) = (start, 0), warm start q_home.

    An unreachable start is projected onto the workspace first.
    Returns: q (n,) and whether the solver converged.
    """
    x = nearest_reachable(arm, _vec(start, "start", 2))
    sol = solve_extended(arm, x, _vec(q_home, "q_home", arm.n), tol=tol)
    return sol.q, bool(sol.converged)


# ------------------------------------------------------------------ simulation
@dataclass
class SimResult:
    """One closed-loop run. T = recorded steps (fewer than planned if it stopped).

    t: (T,) s; q, qd, tau: (T, n) (tau[k] is the torque applied after state k,
    NaN for the last state); x: (T, 2) end effector; x_des: (T, 2);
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


@torch.no_grad()
def simulate(
    arm: PlanarArm,
    controller: Callable,
    q_init: torch.Tensor,
    desired_fn: Callable[[float], torch.Tensor],
    t_end: float,
    dt: float,
    speed_limit: float = math.inf,
    qd_init: Optional[torch.Tensor] = None,
) -> SimResult:
    """Run ``controller`` on the plant q_ddot = tau from (q_init, qd_init) for t_end s.

    Semi-implicit Euler: qd += dt tau; q += dt qd. ``controller.reset(q_init,
    desired_fn)`` is called first when it exists; ``controller(t, q, qd,
    x_des) -> tau`` at every step, x_des = desired_fn(t) (2,). Stops after
    recording a state with max |qd| > speed_limit, or before a non-finite
    torque or state.
    q_init, qd_init: (n,). Returns: :class:`SimResult`.
    """
    if not (dt > 0 and math.isfinite(dt)):
        raise ValueError(f"dt must be a positive number of seconds, got {dt}")
    n = arm.n
    q = _vec(q_init, "q_init", n)
    qd = torch.zeros(n, dtype=DTYPE) if qd_init is None else _vec(qd_init, "qd_init", n)
    reset = getattr(controller, "reset", None)
    if reset is not None:
        reset(q.clone(), desired_fn)
    steps = int(round(t_end / dt))
    Q = torch.empty(steps + 1, n, dtype=DTYPE)
    QD = torch.empty_like(Q)
    TAU = torch.full_like(Q, math.nan)
    XD = torch.empty(steps + 1, 2, dtype=DTYPE)
    reason = None
    k = 0
    while True:
        t = k * dt
        x_des = _vec(desired_fn(t), "desired_fn(t)", 2)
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
        qd = qd + dt * tau
        q = q + dt * qd
        if not (bool(torch.isfinite(q).all()) and bool(torch.isfinite(qd).all())):
            reason = "non-finite"
            break
        k += 1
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


# ------------------------------------------------------------------ metrics
def segment_distance(x: np.ndarray, a: Sequence[float], b: Sequence[float]) -> np.ndarray:
    """Euclidean distance of points x (T, 2) to the segment [a, b]. Returns: (T,)."""
    x = np.asarray(x, dtype=float)
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    d = b - a
    L2 = float(d @ d)
    s = np.zeros(len(x)) if L2 == 0 else np.clip((x - a) @ d / L2, 0.0, 1.0)
    return np.linalg.norm(x - (a + s[:, None] * d), axis=-1)


def oscillation_hz(t: np.ndarray, qd: np.ndarray, amplitude: float) -> float:
    """Worst-joint rate of velocity reversals, in full cycles per second of run.

    A reversal is counted when qd_j swings from above +amplitude to below
    -amplitude or back (hysteresis: wobbles inside the band do not count).
    Two reversals make one cycle. t: (T,), qd: (T, n). Returns: Hz (0 for a
    run shorter than one step).
    """
    t, qd = np.asarray(t, dtype=float), np.asarray(qd, dtype=float)
    span = float(t[-1] - t[0]) if len(t) > 1 else 0.0
    if span <= 0:
        return 0.0
    worst = 0
    for j in range(qd.shape[1]):
        sign = np.where(qd[:, j] > amplitude, 1, np.where(qd[:, j] < -amplitude, -1, 0))
        sign = sign[sign != 0]
        worst = max(worst, int(np.count_nonzero(sign[1:] != sign[:-1])))
    return worst / 2.0 / span


def _cond(JF: torch.Tensor) -> torch.Tensor:
    """2-norm condition number of (..., n, n) matrices; inf where singular."""
    s = torch.linalg.svdvals(JF)
    return s[..., 0] / s[..., -1]


def _json_float(v: float) -> Optional[float]:
    """A float for JSON; None stands for infinite / undefined."""
    v = float(v)
    return v if math.isfinite(v) else None


def trace_metrics(
    arm: PlanarArm,
    sim: SimResult,
    path: LinePath,
    osc_amplitude: float = 0.05,
    osc_max_hz: float = 2.0,
) -> dict:
    """Per-run metrics, all plain floats / bools / str / None (JSON-able).

    max_dev_m, rms_dev_m: distance of x(t) to the desired segment (geometric,
    RMS over the recorded steps); max_track_err_m: max |x(t) - x_d(t)|;
    final_error_m: |x(T) - path.end| at the last recorded step (for an
    unreachable end this is at least its distance outside the workspace);
    max_joint_speed: max |qd| (rad/s); oscillation_hz: :func:`oscillation_hz`;
    max_cond_JF: max condition number of J_F(q; q(0)) along the run (None if
    singular); t_stop_s: time of the last recorded state; unstable, reason:
    the stop reason of the run, or "oscillation" when oscillation_hz >
    osc_max_hz.
    """
    x = sim.x
    dev = segment_distance(x, path.start.numpy(), path.end.numpy())
    osc = oscillation_hz(sim.t, sim.qd, osc_amplitude)
    reason = sim.reason
    if reason is None and osc > osc_max_hz:
        reason = "oscillation"
    q = torch.from_numpy(sim.q)
    cond = _cond(arm.extended_jacobian(q, q[:1].expand_as(q)))
    return {
        "max_dev_m": float(dev.max()),
        "rms_dev_m": float(np.sqrt(np.mean(dev**2))),
        "max_track_err_m": float(np.linalg.norm(x - sim.x_des, axis=-1).max()),
        "final_error_m": float(np.linalg.norm(x[-1] - path.end.numpy())),
        "max_joint_speed": float(np.abs(sim.qd).max()),
        "oscillation_hz": float(osc),
        "max_cond_JF": _json_float(cond.max()),
        "t_stop_s": float(sim.t[-1]),
        "unstable": reason is not None,
        "reason": reason,
    }


@torch.no_grad()
def path_conditioning(arm: PlanarArm, path: LinePath, q_start: torch.Tensor, points: int = 101) -> dict:
    """How singular the desired path is: cond(J_F) along its constrained IK solution.

    The segment is sampled at ``points`` points, each projected onto the
    workspace and solved for F(q; q_start) = (x, 0) warm-started from the
    previous point (q0 = q_start fixed, as RMRC's). Returns (JSON-able):
    cond_JF_max, cond_JF_end (None = singular), reachable (the whole segment
    lies in the workspace annulus), end_outside_m (distance of the end point
    outside the workspace, 0 if inside), ik_converged (every point solved).
    """
    q_start = _vec(q_start, "q_start", arm.n)
    _, x = path.sample(points)
    xp = nearest_reachable(arm, x)
    last, qs, ok = q_start, [], True
    for k in range(points):
        sol = solve_extended(arm, xp[k], last, q0=q_start)
        ok = ok and bool(sol.converged)
        last = sol.q
        qs.append(last)
    q = torch.stack(qs)
    cond = _cond(arm.extended_jacobian(q, q_start.expand_as(q)))
    r_min, r_max = arm.reach()
    rad = torch.linalg.vector_norm(x, dim=-1)
    r_end = float(torch.linalg.vector_norm(path.end))
    return {
        "cond_JF_max": _json_float(cond.max()),
        "cond_JF_end": _json_float(cond[-1]),
        "reachable": bool(((rad >= r_min) & (rad <= r_max)).all()),
        "end_outside_m": max(0.0, r_end - r_max, r_min - r_end),
        "ik_converged": ok,
    }


@dataclass
class CaseResult:
    """One E3 case: JSON-able ``metrics`` per controller and ``path`` info, and the traces.

    metrics: name -> :func:`trace_metrics` dict; path: :func:`path_conditioning`
    dict plus q_start and start_converged; traces: name -> :class:`SimResult`.
    """

    name: str
    start: list
    end: list
    metrics: dict = field(default_factory=dict)
    path: dict = field(default_factory=dict)
    traces: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        """Everything but the traces, JSON-able."""
        return {"name": self.name, "start": self.start, "end": self.end, "path": self.path, "controllers": self.metrics}

    def plot_traces(self) -> dict:
        """name -> (x_des (T, 2), x (T, 2)), the input of :func:`mnn_torch.plots.plot_case`."""
        return {k: (s.x_des, s.x) for k, s in self.traces.items()}


def run_case(
    arm: PlanarArm,
    case: CaseConfig,
    cfg: ControlConfig,
    controllers: Mapping[str, Callable],
    q_home: torch.Tensor,
) -> CaseResult:
    """Run every controller on one case from the same initial posture.

    q_home: (n,) warm start of the initial constrained IK (selects the branch).
    Returns: :class:`CaseResult`.
    """
    path = LinePath.from_case(case, cfg)
    q_start, start_ok = initial_posture(arm, path.start, q_home)
    info = path_conditioning(arm, path, q_start)
    info.update(q_start=[float(v) for v in q_start], start_converged=start_ok)
    result = CaseResult(case.name, [float(v) for v in case.start], [float(v) for v in case.end], path=info)
    for name, ctl in controllers.items():
        sim = simulate(arm, ctl, q_start, path, path.t_end, cfg.dt, cfg.speed_limit)
        result.metrics[name] = trace_metrics(arm, sim, path, cfg.osc_amplitude, cfg.osc_max_hz)
        result.traces[name] = sim
    return result
