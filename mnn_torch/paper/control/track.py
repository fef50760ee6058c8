"""Tracking across the workspace: a seeded network queried from the measured posture every tick.

Beyond the paper: its control experiment (section 4) puts the trained
network in a joint loop along a short line; here a URDF arm's flange follows
a long closed pose path, and the network, trained with phi measured from
the seed (:mod:`mnn_torch.nn.seeded`), is given the arm's measured posture
as the seed at every control tick. It answers the posture that reaches the
next targets with the least joint motion from where the arm is, so no
reference posture and no training box bound the path.

The desired path (:class:`LoopPath`): the flange position goes once round
an ellipse of semi-axes (a, b) about ``center`` in the plane normal to
``normal`` (axis a along the plane's first axis, as the circle's
:func:`~mnn_torch.paper.control.circle.plane_axes`), starting and ending at
rest (the path parameter s(t) = u - sin(2 pi u) / (2 pi), u = t / period),
while the orientation turns about ``tilt_axis`` (base frame) from the start
orientation R0 by tilt (1 - cos 2 pi s) / 2: to ``tilt_deg`` halfway and back,
so the path closes. Then ``hold`` s at the start pose.

Controllers (``reset(q, path)`` and ``__call__(t, q, qd, x_d) -> tau``, through
:class:`~mnn_torch.paper.control.controllers.Compensated` as the circle's):

    ``neural``  :class:`SeededRate` on the seeded network: at tick t the
                network answers Q = (q_a, q_b) for the targets x_d(t) and
                x_d(t + dt) from the measured posture q (one batched call,
                phi measured from q), and tau = kv (kp (q_a - q) + (q_b - q_a) / dt - qd):
                a joint velocity loop driven towards the answer, with the
                answer's own rate along the path as feed-forward.
    ``exact``   the same law on the exact seeded IK (Newton on F(q'; q) =
                (x_d, 0) from the measured posture, q0 = q): the law's own
                error, so ``neural`` minus ``exact`` is the network's.
    ``dls``     damped least-squares rate control with the path's
                feed-forward: tau = kv (J_t^+ (-kp e - (e(t + dt) - e(t)) / dt) - qd),
                e = ``arm.task_error`` at x_d(t) and x_d(t + dt), J_t^+ the damped
                inverse of the error's Jacobian (the circle's ``dls`` plus the
                feed-forward, so it does not lag by v / kp).

Metrics (:func:`track_metrics`): deviation of the flange from the path curve
(the distance to the densely sampled curve, refined on its segments), the
tracking error |p - p_d(t)| and the orientation error to R_d(t) (degrees),
the largest joint step per tick of the measured posture and, for the seeded
laws, of the command (max_i |q_a,i - q_i|, what a network that jumped
branches would show), the joint-limit margin and the stability flags of E3.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Mapping, Optional

import numpy as np
import torch

from ...kinematics.base import Kinematics
from ...kinematics.rotations import code_rotation, rotation_angle, so3_exp
from ...solve.newton import solve_extended
from ...solve.rates import dls_rate
from .circle import CircleResult, joint_limit_margin, plane_axes, run_flags
from .controllers import Compensated
from .plant import DTYPE, SimResult, as_vector, simulate

__all__ = ["TRACK_CONTROLLERS", "LoopPath", "SeededRate", "network_answers", "exact_answers", "TaskDLSFeedForward",
           "path_deviation", "track_metrics", "run_track"]

#: The controllers of eval.track.controllers (module docstring).
TRACK_CONTROLLERS = ("neural", "exact", "dls")

#: Points of the dense curve the deviation is measured against (per revolution).
DENSE = 20000


@dataclass
class LoopPath:
    """x_d(t): the closed pose path of the module docstring.

    center (3,), semi_axes (a, b) in m, normal (3,), tilt_axis (3,) (base frame, any
    length; ignored with tilt_deg 0), tilt_deg, period (s), hold (s); orientation:
    (3, 3) R0 for a pose task, None for a position task (then the tilt is unused).
    Calls return the task code (3,) or (9,).
    """

    center: torch.Tensor
    semi_axes: tuple
    normal: torch.Tensor
    tilt_axis: torch.Tensor
    tilt_deg: float
    period: float
    hold: float = 0.0
    orientation: Optional[torch.Tensor] = None

    def __post_init__(self):
        self.center = as_vector(self.center, "center", 3)
        self.normal = as_vector(self.normal, "normal", 3)
        self.tilt_axis = as_vector(self.tilt_axis, "tilt_axis", 3)
        a, b = (float(v) for v in self.semi_axes)
        if not (a > 0 and b > 0 and math.isfinite(a) and math.isfinite(b)):
            raise ValueError(f"semi_axes must be two positive lengths, got {list(self.semi_axes)}")
        self.semi_axes = (a, b)
        for key, v in (("period", self.period),):
            if not (v > 0 and math.isfinite(v)):
                raise ValueError(f"{key} must be a positive number, got {v}")
        if not (self.hold >= 0 and math.isfinite(self.hold)):
            raise ValueError(f"hold must be >= 0 seconds, got {self.hold}")
        if not math.isfinite(self.tilt_deg):
            raise ValueError(f"tilt_deg must be finite, got {self.tilt_deg}")
        norm = float(torch.linalg.vector_norm(self.tilt_axis))
        if self.tilt_deg != 0 and not norm > 0:
            raise ValueError("tilt_axis must be a non-zero vector")
        self.unit_tilt = self.tilt_axis / norm if norm > 0 else self.tilt_axis
        if self.orientation is not None:
            self.orientation = torch.as_tensor(self.orientation, dtype=DTYPE).reshape(3, 3)
        self.unit_normal, self.a, self.b = plane_axes(self.normal)
        self._memo: dict = {}

    @property
    def t_end(self) -> float:
        return self.period + self.hold

    @property
    def x_dim(self) -> int:
        return 3 if self.orientation is None else 9

    def param(self, t) -> torch.Tensor:
        """The path parameter s in [0, 1] at times t (...): at rest at both ends."""
        u = torch.clamp(torch.as_tensor(t, dtype=DTYPE) / self.period, 0.0, 1.0)
        return u - torch.sin(2.0 * math.pi * u) / (2.0 * math.pi)

    def position(self, s) -> torch.Tensor:
        """Flange positions at parameters s (...). Returns: (..., 3)."""
        th = 2.0 * math.pi * torch.as_tensor(s, dtype=DTYPE)[..., None]
        a, b = self.semi_axes
        return self.center + a * torch.cos(th) * self.a + b * torch.sin(th) * self.b

    def rotation(self, s) -> torch.Tensor:
        """Flange orientations at parameters s (...). Returns: (..., 3, 3) (R0 for a position task)."""
        s = torch.as_tensor(s, dtype=DTYPE)
        R0 = torch.eye(3, dtype=DTYPE) if self.orientation is None else self.orientation
        angle = math.radians(self.tilt_deg) * (1.0 - torch.cos(2.0 * math.pi * s)) / 2.0
        return so3_exp(angle[..., None] * self.unit_tilt) @ R0

    def code(self, s) -> torch.Tensor:
        """The task code at parameters s (...): p, or (p, R[:, 0], R[:, 1]). Returns: (..., x_dim)."""
        p = self.position(s)
        if self.orientation is None:
            return p
        R = self.rotation(s)
        return torch.cat([p, R[..., :, 0], R[..., :, 1]], dim=-1)

    def __call__(self, t: float) -> torch.Tensor:
        """Desired task code at time t (s). Returns: (x_dim,). Memoised per t: a run asks for
        each tick's target several times (the plant's loop and the laws' look-ahead)."""
        key = float(t)
        x = self._memo.get(key)
        if x is None:
            if len(self._memo) > 100_000:
                self._memo.clear()
            x = self._memo[key] = self.code(self.param(key))
        return x

    def info(self) -> dict:
        """JSON-able description: the geometry, the span (largest distance between two points
        of the curve) and the largest turn of the flange from its start orientation."""
        s = torch.linspace(0.0, 1.0, 721, dtype=DTYPE)
        p = self.position(s)
        span = float(torch.cdist(p, p).max())
        turn = abs(self.tilt_deg) if self.orientation is not None else 0.0
        length = float(torch.linalg.vector_norm(p[1:] - p[:-1], dim=-1).sum())
        return {"center": [float(v) for v in self.center], "semi_axes_m": list(self.semi_axes),
                "normal": [float(v) for v in self.unit_normal], "tilt_axis": [float(v) for v in self.unit_tilt],
                "tilt_deg": float(self.tilt_deg), "period_s": self.period, "hold_s": self.hold,
                "span_m": span, "length_m": length, "turn_deg": float(turn),
                "peak_speed_m_s": 2.0 * length / self.period}


# ---------------------------------------------------------------- the answers
AnswerFn = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]


def network_answers(model, arm: Kinematics) -> AnswerFn:
    """The seeded network's answers: ``fn(q (n,), X (K, x_dim)) -> Q (K, n)``, the seed q for every row."""
    from ...nn.coding import SEEDED, answer

    z = torch.zeros(1, arm.r, dtype=DTYPE)

    def fn(q: torch.Tensor, X: torch.Tensor) -> torch.Tensor:
        K = X.shape[0]
        return answer(model, SEEDED, arm, X, z.expand(K, arm.r), q.expand(K, arm.n))

    return fn


class exact_answers:
    """The exact seeded IK: Newton on F(q'; q) = (x, 0) from the measured posture q (q0 = q).
    ``fn(q, X) -> Q``; ``failed`` counts the rows Newton did not solve to ``tol``."""

    def __init__(self, arm: Kinematics, tol: float = 1e-10):
        self.arm, self.tol, self.failed = arm, float(tol), 0

    def __call__(self, q: torch.Tensor, X: torch.Tensor) -> torch.Tensor:
        K = X.shape[0]
        seed = q.expand(K, self.arm.n).contiguous()
        sol = solve_extended(self.arm, X, seed, q0=seed, tol=self.tol)
        self.failed += int((~sol.converged).sum())
        return sol.q


class _FeedForward:
    """The path's joint velocity v_ff at every tick (each law's own estimate) and its rate of change
    between ticks a_ff = (v_ff(t) - v_ff(t - dt)) / dt (0 at the first tick): tau = kv (v_ff +
    feedback - qd) + a_ff, so a joint does not lag by the velocity loop's time constant 1 / kv."""

    def __init__(self, kp: float, kv: float, dt: float, lookahead: float):
        self.kp, self.kv, self.dt, self.h = float(kp), float(kv), float(dt), float(lookahead)
        if not self.h > 0:
            raise ValueError(f"lookahead must be positive seconds, got {lookahead}")
        self.path, self.last_ff = None, None

    def reset(self, q_init: torch.Tensor, path=None) -> None:
        self.path, self.last_ff = path, None

    def _targets(self, t: float, x_des: torch.Tensor) -> torch.Tensor:
        """x_d(t - h), x_d(t), x_d(t + h) (3, x_dim)."""
        return torch.stack([torch.as_tensor(self.path(t - self.h), dtype=DTYPE), x_des,
                            torch.as_tensor(self.path(t + self.h), dtype=DTYPE)])

    def _torque(self, ff: torch.Tensor, feedback: torch.Tensor, qd: torch.Tensor) -> torch.Tensor:
        acc = torch.zeros_like(ff) if self.last_ff is None else (ff - self.last_ff) / self.dt
        self.last_ff = ff
        return self.kv * (ff + feedback - qd) + acc


class SeededRate(_FeedForward):
    """On the answers Q = answer(q, x_d(t - h), x_d(t), x_d(t + h)) from the measured posture q:
    feedback kp (Q_t - q), v_ff = (Q_+ - Q_-) / (2 h) (module docstring).

    ``max_command_step`` records max_i |Q_t,i - q_i| over the run (rad)."""

    def __init__(self, answer: AnswerFn, kp: float, kv: float, dt: float, lookahead: float = 0.001):
        super().__init__(kp, kv, dt, lookahead)
        self.answer = answer
        self.max_command_step = 0.0

    def reset(self, q_init: torch.Tensor, path=None) -> None:
        super().reset(q_init, path)
        self.max_command_step = 0.0

    def __call__(self, t: float, q: torch.Tensor, qd: torch.Tensor, x_des: torch.Tensor) -> torch.Tensor:
        Q = self.answer(q, self._targets(t, x_des))
        step = Q[1] - q
        self.max_command_step = max(self.max_command_step, float(step.abs().max()))
        return self._torque((Q[2] - Q[0]) / (2.0 * self.h), self.kp * step, qd)


class TaskDLSFeedForward(_FeedForward):
    """Damped least-squares rate control on the task error e = ``arm.task_error(q, x_d)``:
    feedback J_t^+ (-kp e(t)), v_ff = J_t^+ (-(e(t + h) - e(t - h)) / (2 h)) (module docstring)."""

    def __init__(self, arm: Kinematics, kp: float, kv: float, damping: float, dt: float, lookahead: float = 0.001):
        super().__init__(kp, kv, dt, lookahead)
        self.arm, self.damping = arm, float(damping)

    def __call__(self, t: float, q: torch.Tensor, qd: torch.Tensor, x_des: torch.Tensor) -> torch.Tensor:
        arm = self.arm
        # the error's Jacobian rows: J_v and, for a pose, R^T J_w (d log(R_d^T R)/dt = R^T w)
        e, J = arm.task_error_and_jacobian(q.expand(3, arm.n), self._targets(t, x_des))
        J = J[1]
        rates = dls_rate(J.expand(2, *J.shape), torch.stack([-self.kp * e[1], -(e[2] - e[0]) / (2.0 * self.h)]), self.damping)
        return self._torque(rates[1], rates[0], qd)


# ------------------------------------------------------------------ metrics
def path_deviation(p: np.ndarray, path: LoopPath, s: np.ndarray, window: float = 0.1) -> np.ndarray:
    """Distance of flange positions p (T, 3) to the path curve. s (T,): the desired parameters
    at the same ticks; the nearest point is sought within ``window`` (a fraction of the loop)
    of them on the curve sampled at :data:`DENSE` points, then on its two neighbouring
    segments (exact for a point nearer the curve than its radius of curvature). Returns (T,)."""
    dense = path.position(torch.linspace(0.0, 1.0, DENSE + 1, dtype=DTYPE)).numpy()  # closed: last = first
    half = int(math.ceil(window * DENSE))
    offs = np.arange(-half, half + 1)
    out = np.empty(len(p))
    for lo in range(0, len(p), 512):
        pc = p[lo : lo + 512]
        centre = np.rint(np.asarray(s[lo : lo + 512]) * DENSE).astype(np.int64)
        idx = (centre[:, None] + offs[None, :]) % DENSE  # (C, W)
        d2 = ((dense[idx] - pc[:, None, :]) ** 2).sum(-1)
        k = idx[np.arange(len(pc)), np.argmin(d2, axis=1)]  # argmin ties: the first, any is the same distance
        best = np.sqrt(d2.min(1))
        for nb in ((k - 1) % DENSE, (k + 1) % DENSE):
            a, b = dense[k], dense[nb]
            ab = b - a
            w = np.clip(((pc - a) * ab).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-300), 0.0, 1.0)
            best = np.minimum(best, np.linalg.norm(pc - (a + w[:, None] * ab), axis=-1))
        out[lo : lo + 512] = best
    return out


def track_metrics(arm: Kinematics, sim: SimResult, path: LoopPath, osc_amplitude: float = 0.05, osc_max_hz: float = 2.0,
                  max_command_step: Optional[float] = None, collision=None) -> dict:
    """Per-run metrics of one run along the path, JSON-able (module docstring): max_dev_m,
    rms_dev_m, max_track_err_m, final_error_m; pose tasks: max/rms_orient_err_deg,
    final_orient_error_deg; max_joint_step_rad (measured, per tick), max_command_step_rad
    (seeded laws), joint_limit_margin_rad / _joint / _crossed, max_joint_speed,
    oscillation_hz, t_stop_s, unstable, reason; with ``collision`` (a CollisionModel) the
    measured posture of every tick checked: clearance_min_m and ticks_in_collision (closer
    than its margin)."""
    p = sim.x[:, :3]
    s = path.param(torch.as_tensor(sim.t)).numpy()
    dev = path_deviation(p, path, s)
    track = np.linalg.norm(p - sim.x_des[:, :3], axis=-1)
    out = {"max_dev_m": float(dev.max()), "rms_dev_m": float(np.sqrt(np.mean(dev**2))),
           "max_track_err_m": float(track.max()), "final_error_m": float(track[-1])}
    if path.orientation is not None:
        ang = np.degrees(rotation_angle(code_rotation(torch.from_numpy(sim.x)), code_rotation(torch.from_numpy(sim.x_des))).numpy())
        out.update(max_orient_err_deg=float(ang.max()), rms_orient_err_deg=float(np.sqrt(np.mean(ang**2))),
                   final_orient_error_deg=float(ang[-1]))
    steps = np.abs(np.diff(sim.q, axis=0))
    out.update(max_joint_step_rad=float(steps.max()) if steps.size else 0.0,
               max_command_step_rad=None if max_command_step is None else float(max_command_step))
    out.update(run_flags(arm, sim, osc_amplitude, osc_max_hz))
    if collision is not None:
        c = collision.clearance(sim.q)[0]
        out.update(clearance_min_m=float(c.min()) if c.size else None, ticks_in_collision=int((~(c >= collision.margin)).sum()))
    return out


@torch.no_grad()
def run_track(
    arm: Kinematics,
    path: LoopPath,
    controllers: Mapping[str, Callable],
    q_home: torch.Tensor,
    plant,
    compensation: str = "gravity",
    gain_scaling: str = "inertia",
    speed_limit: float = math.inf,
    osc_amplitude: float = 0.05,
    osc_max_hz: float = 2.0,
    collision=None,
) -> CircleResult:
    """Every controller along the path from rest at the exact IK of its start pose (Newton from
    ``q_home``, phi measured from it); ``collision``: a CollisionModel each tick's measured
    posture is checked with (:func:`track_metrics`). Returns a
    :class:`~mnn_torch.paper.control.circle.CircleResult`."""
    q_home = as_vector(q_home, "q_home", arm.n)
    sol = solve_extended(arm, path(0.0), q_home, q0=q_home)
    q_start = sol.q
    lo, hi = arm.joint_limits()
    info = {**path.info(), "q_start": [float(v) for v in q_start], "start_converged": bool(sol.converged),
            "start_margin_rad": joint_limit_margin(q_start[None].numpy(), lo.numpy(), hi.numpy())[0]}
    result = CircleResult(path=info)
    for name, ctl in controllers.items():
        law = Compensated(ctl, plant, compensation, gain_scaling)
        sim = simulate(arm, law, q_start, path, path.t_end, plant.dt, speed_limit, plant=plant)
        step = ctl.max_command_step if isinstance(ctl, SeededRate) else None
        result.metrics[name] = track_metrics(arm, sim, path, osc_amplitude, osc_max_hz, step, collision)
        if isinstance(ctl, SeededRate) and isinstance(ctl.answer, exact_answers):
            result.metrics[name]["newton_failed"] = ctl.answer.failed
        result.traces[name] = sim
    return result
