"""A Cartesian circle for spatial (URDF) arms: the learned IK in a position loop.

Beyond the paper (paper.md section 5): the paper's
position-control experiment (section 4, the trained network as an inverse
geometric model under a joint loop, Figs. 5-8) on a real 7-DOF arm, the tip
following a circle instead of the planar lines.

The desired path (:class:`CirclePath`): the tip position moves at constant
speed around a circle of ``radius`` about ``center`` in the plane normal to
``normal``, ``revolutions`` times in ``period`` s each, then holds its
start point for ``hold`` s. Angle 0 lies along the plane's first axis a (the
base x axis projected onto the plane; the y axis when the normal is along x),
the motion turns counter-clockwise about the normal (a, b = normal x a). For
a pose task the orientation is held at ``orientation`` (the home
orientation), so the desired task code is (p_d(t), R_d[:, 0], R_d[:, 1]).

Controllers (each ``reset(q_init, path)`` and ``__call__(t, q, qd, x_d) ->
tau``, through :class:`~mnn_torch.paper.control.controllers.Compensated` as E3's):

    ``neural``  the network as the inverse geometric model: q_d = net(x_d, z = 0)
                at ``samples`` points of the circle in path order (one memory
                step each), interpolated linearly in time, joint PD
                (:class:`~mnn_torch.paper.control.controllers.NeuralController`).
    ``exact``   the same PD on q_d from the exact constrained IK, Newton on
                F(q; q0) = (x_d, 0) (:func:`~mnn_torch.solve.newton.solve_extended`,
                warm-started along the samples): the loop's own error, so
                ``neural`` minus ``exact`` is the network's.
    ``dls``     damped least-squares rate control on the task Jacobian,
                tau = kv (J_t^T (J_t J_t^T + lam^2 I)^-1 (-kp e) - qd), e =
                ``arm.task_error`` (position p - p_d; pose also log(R_d^T R)),
                J_t = J_v or [J_v; R^T J_w] (the rows of that error's rate).

Metrics (:func:`circle_metrics`): deviation from the circle (the distance of
the tip to the circle curve, sqrt((rho - r)^2 + h^2) with h the height above
the plane and rho the distance from the axis within it), tracking error
|p - p_d(t)|, final error, for pose tasks the orientation deviation from R_d
(degrees), the joint-limit margin (min over the run and the joints of the
distance to the nearest URDF limit, negative when crossed) and the E3
stability flags (stop reason, oscillation).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, Mapping, Optional, Sequence

import numpy as np
import torch

from ...kinematics.base import Kinematics
from ...kinematics.rotations import code_rotation, rotation_angle
from ...solve.rates import dls_rate
from ...solve.newton import solve_extended
from .controllers import CIRCLE_CONTROLLERS, Compensated, NeuralController
from .experiment import oscillation_hz
from .plant import DTYPE, IdealPlant, SimResult, as_vector, simulate

__all__ = [
    "CIRCLE_CONTROLLERS",
    "plane_axes",
    "CirclePath",
    "TaskDLS",
    "ExactPathIK",
    "circle_deviation",
    "joint_limit_margin",
    "circle_metrics",
    "run_flags",
    "CircleResult",
    "make_circle_plant",
    "run_circle",
]



def plane_axes(normal: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Unit normal n and the in-plane axes a (base x projected, or y if n is along x), b = n x a."""
    n = normal / torch.linalg.vector_norm(normal)
    e = torch.tensor([1.0, 0.0, 0.0], dtype=DTYPE)
    if abs(float(n @ e)) > 0.9:
        e = torch.tensor([0.0, 1.0, 0.0], dtype=DTYPE)
    a = e - (e @ n) * n
    a = a / torch.linalg.vector_norm(a)
    return n, a, torch.linalg.cross(n, a)


@dataclass
class CirclePath:
    """x_d(t): the tip around a circle at constant speed, then ``hold`` s at its start point.

    center (3,), radius (m), normal (3,) (any length), period (s per
    revolution), revolutions, hold (s); orientation: (3, 3) R_d held for a pose
    task, None for a position task. Calls return the task code (3,) or (9,).
    """

    center: torch.Tensor
    radius: float
    normal: torch.Tensor
    period: float
    revolutions: float = 1.0
    hold: float = 0.0
    orientation: Optional[torch.Tensor] = None

    def __post_init__(self):
        self.center = as_vector(self.center, "center", 3)
        self.normal = as_vector(self.normal, "normal", 3)
        if not float(torch.linalg.vector_norm(self.normal)) > 0:
            raise ValueError("normal must be a non-zero vector")
        for key in ("radius", "period", "revolutions"):
            v = getattr(self, key)
            if not (v > 0 and math.isfinite(v)):
                raise ValueError(f"{key} must be a positive number, got {v}")
        if not (self.hold >= 0 and math.isfinite(self.hold)):
            raise ValueError(f"hold must be >= 0 seconds, got {self.hold}")
        if self.orientation is not None:
            self.orientation = torch.as_tensor(self.orientation, dtype=DTYPE).reshape(3, 3)
        self.unit_normal, self.a, self.b = plane_axes(self.normal)

    @property
    def duration(self) -> float:
        """Time to go round (s): period x revolutions."""
        return self.period * self.revolutions

    @property
    def t_end(self) -> float:
        return self.duration + self.hold

    @property
    def x_dim(self) -> int:
        return 3 if self.orientation is None else 9

    def angle(self, t) -> torch.Tensor:
        """Angle along the circle (rad) at times t (...). Returns: (...)."""
        t = torch.as_tensor(t, dtype=DTYPE)
        s = torch.clamp(t / self.duration, 0.0, 1.0)
        return 2.0 * math.pi * self.revolutions * s

    def position(self, theta: torch.Tensor) -> torch.Tensor:
        """Points of the circle at angles theta (...). Returns: (..., 3)."""
        theta = torch.as_tensor(theta, dtype=DTYPE)[..., None]
        return self.center + self.radius * (torch.cos(theta) * self.a + torch.sin(theta) * self.b)

    def code(self, p: torch.Tensor) -> torch.Tensor:
        """The task code of positions p (..., 3): p, or (p, R_d[:, 0], R_d[:, 1]). Returns: (..., x_dim)."""
        if self.orientation is None:
            return p
        R = self.orientation
        cols = torch.cat([R[:, 0], R[:, 1]]).expand(*p.shape[:-1], 6)
        return torch.cat([p, cols], dim=-1)

    def __call__(self, t: float) -> torch.Tensor:
        """Desired task code at time t (s). Returns: (x_dim,)."""
        return self.code(self.position(self.angle(t)))

    def sample(self, count: int) -> tuple[torch.Tensor, torch.Tensor]:
        """``count`` equally spaced points of the moving part (start and end included).

        Returns: times (count,) in [0, duration] and task codes (count, x_dim).
        """
        if count < 2:
            raise ValueError(f"need at least 2 samples of the path, got {count}")
        t = torch.linspace(0.0, self.duration, count, dtype=DTYPE)
        return t, self.code(self.position(self.angle(t)))

    def samples_at_step(self, step: float) -> int:
        """Query points spaced at most ``step`` (m) apart along the arc, both ends included."""
        length = 2.0 * math.pi * self.radius * self.revolutions
        return max(2, int(math.ceil(length / step - 1e-9)) + 1)


class TaskDLS:
    """Damped least-squares rate control on a spatial task: see the module docstring.

    tau = kv (J_t^T (J_t J_t^T + lam^2 I)^-1 (-kp e) - qd), e = arm.task_error(q, x_d).
    """

    def __init__(self, arm: Kinematics, kp: float, kv: float, damping: float):
        self.arm, self.kp, self.kv, self.damping = arm, float(kp), float(kv), float(damping)

    def reset(self, q_init: torch.Tensor, path=None) -> None:
        """Stateless; present for the controller protocol."""

    def __call__(self, t: float, q: torch.Tensor, qd: torch.Tensor, x_des: torch.Tensor) -> torch.Tensor:
        """q, qd: (n,), x_des: (x_dim,). Returns: tau (n,)."""
        arm = self.arm
        J = arm.jacobian(q)
        if arm.task == "pose":
            _, R = arm.fk_pose(q)
            J = torch.cat([J[:3], R.transpose(-1, -2) @ J[3:]], dim=0)  # d log(R_d^T R)/dt = R^T w
        e = arm.task_error(q, x_des)
        rate = dls_rate(J, -self.kp * e, self.damping)
        return self.kv * (rate - qd)


class ExactPathIK:
    """A perfect stand-in for the network: Newton on F(q; q0) = (x, 0) along the samples.

    Each sample is solved warm-started from the previous solution (``q_start``
    for the first), q0 = ``q_home`` (``"fixed"``, default q_start) or the
    previous solution (``"previous"``), as the training targets were. A sample
    Newton does not solve (beyond the reach or a joint limit) keeps its last
    iterate and is counted in ``failed``. ``__call__(x (S, x_dim)) -> q (S, n)``.
    """

    def __init__(self, arm: Kinematics, q_start: torch.Tensor, q0_mode: str = "fixed", q_home: Optional[torch.Tensor] = None,
                 tol: float = 1e-10):
        if q0_mode not in ("previous", "fixed"):
            raise ValueError(f"q0_mode must be 'previous' or 'fixed', got {q0_mode!r}")
        self.arm, self.q0_mode, self.tol = arm, q0_mode, float(tol)
        self.q_start = as_vector(q_start, "q_start", arm.n)
        self.q_home = self.q_start if q_home is None else as_vector(q_home, "q_home", arm.n)
        self.failed = 0

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        last, out, self.failed = self.q_start, [], 0
        for k in range(x.shape[0]):
            q0 = last if self.q0_mode == "previous" else self.q_home
            sol = solve_extended(self.arm, x[k].to(DTYPE), last, q0=q0, tol=self.tol)
            self.failed += int(not bool(sol.converged))
            last = sol.q
            out.append(last)
        return torch.stack(out)


# ------------------------------------------------------------------ metrics
def circle_deviation(p: np.ndarray, center: Sequence[float], normal: Sequence[float], radius: float) -> np.ndarray:
    """Distance of points p (T, 3) to the circle (centre, unit-normalised normal, radius). Returns: (T,)."""
    p, c = np.asarray(p, dtype=float), np.asarray(center, dtype=float)
    n = np.asarray(normal, dtype=float)
    n = n / np.linalg.norm(n)
    v = p - c
    h = v @ n
    rho = np.linalg.norm(v - h[:, None] * n, axis=-1)
    return np.sqrt((rho - radius) ** 2 + h**2)


def joint_limit_margin(q: np.ndarray, lower: Sequence[float], upper: Sequence[float]) -> tuple[float, int]:
    """min over the rows and joints of q (T, n) of min(q - lower, upper - q), rad (negative: a limit
    was crossed), and the joint (0-based) where it is attained. Unlimited joints never attain it."""
    q = np.asarray(q, dtype=float)
    margin = np.minimum(q - np.asarray(lower, dtype=float), np.asarray(upper, dtype=float) - q)  # (T, n)
    per_joint = margin.min(0)
    j = int(np.argmin(per_joint))
    return float(per_joint[j]), j


def circle_metrics(arm: Kinematics, sim: SimResult, path: CirclePath, osc_amplitude: float = 0.05,
                   osc_max_hz: float = 2.0) -> dict:
    """Per-run metrics of one circle run, JSON-able (see the module docstring).

    max_dev_m, rms_dev_m: :func:`circle_deviation` of the tip (RMS over the
    recorded steps); max_track_err_m: max |p - p_d(t)|; final_error_m:
    |p - p_d| at the last state; pose tasks: max/rms_orient_dev_deg (angle
    between R(q) and R_d) and final_orient_error_deg; joint_limit_margin_rad,
    joint_limit_joint (the URDF name), joint_limit_crossed; max_joint_speed,
    oscillation_hz, t_stop_s, unstable, reason (as E3's
    :func:`~mnn_torch.paper.control.experiment.trace_metrics`).
    """
    p = sim.x[:, :3]
    dev = circle_deviation(p, path.center.numpy(), path.unit_normal.numpy(), path.radius)
    track = np.linalg.norm(p - sim.x_des[:, :3], axis=-1)
    out = {
        "max_dev_m": float(dev.max()),
        "rms_dev_m": float(np.sqrt(np.mean(dev**2))),
        "max_track_err_m": float(track.max()),
        "final_error_m": float(track[-1]),
    }
    if path.orientation is not None:
        codes = torch.from_numpy(sim.x)
        ang = np.degrees(rotation_angle(code_rotation(codes), path.orientation.expand(len(codes), 3, 3)).numpy())
        out.update(max_orient_dev_deg=float(ang.max()), rms_orient_dev_deg=float(np.sqrt(np.mean(ang**2))),
                   final_orient_error_deg=float(ang[-1]))
    out.update(run_flags(arm, sim, osc_amplitude, osc_max_hz))
    return out


def run_flags(arm: Kinematics, sim: SimResult, osc_amplitude: float = 0.05, osc_max_hz: float = 2.0) -> dict:
    """The limit and stability part of a spatial run's metrics, JSON-able: joint_limit_margin_rad,
    joint_limit_joint (the URDF name), joint_limit_crossed, max_joint_speed, oscillation_hz,
    t_stop_s, unstable, reason (the run's stop reason, else "oscillation" above osc_max_hz)."""
    osc = oscillation_hz(sim.t, sim.qd, osc_amplitude)
    reason = sim.reason
    if reason is None and osc > osc_max_hz:
        reason = "oscillation"
    lo, hi = arm.joint_limits()
    margin, j = joint_limit_margin(sim.q, lo.numpy(), hi.numpy())
    names = getattr(arm, "joint_names", None)
    return {
        "joint_limit_margin_rad": margin if math.isfinite(margin) else None,
        "joint_limit_joint": (names[j] if names is not None else j) if math.isfinite(margin) else None,
        "joint_limit_crossed": bool(margin < 0),
        "max_joint_speed": float(np.abs(sim.qd).max()),
        "oscillation_hz": float(osc),
        "t_stop_s": float(sim.t[-1]),
        "unstable": reason is not None,
        "reason": reason,
    }


@dataclass
class CircleResult:
    """The runs on one path and plant (the circle's, and the tracking across the workspace's):
    ``metrics`` per controller, ``path`` info (JSON-able) and the traces."""

    metrics: dict = field(default_factory=dict)
    path: dict = field(default_factory=dict)
    traces: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return {**self.metrics, "path": self.path}


def make_circle_plant(arm: Kinematics, plant: str, dt: float, gravity: Optional[bool], armature: float):
    """The ideal plant (n unit-inertia joints) or the URDF arm in MuJoCo (gravity null = on),
    checked to have the chain's joints and forward kinematics."""
    if plant == "ideal":
        if gravity:
            raise ValueError("the ideal plant has no gravity (eval.circle.gravity must be false or null)")
        return IdealPlant(arm.n, dt)
    if plant != "mujoco":
        raise ValueError(f"unknown plant {plant!r}: use ideal or mujoco")
    from .sim_mujoco import MujocoPlant

    model = getattr(arm, "model", None)
    if model is None:
        raise ValueError("the MuJoCo plant of the circle needs a URDF arm")
    sim = MujocoPlant.from_urdf(model.urdf, model.tip_link, dt, True if gravity is None else bool(gravity), armature)
    if sim.n != arm.n:
        raise ValueError(f"{model.urdf}: MuJoCo sees {sim.n} joints, the chain {arm.n}: the URDF must hold the chain alone")
    q = arm.home_default()
    gap = float(np.abs(sim.end_effector(q) - arm.fk_pose(q)[0].numpy()).max())
    if not gap <= 1e-9:  # NaN too
        raise ValueError(f"{model.urdf}: MuJoCo's tip differs from the chain's by {gap:.3g} m (is arm.base_link the URDF root?)")
    return sim


@torch.no_grad()
def run_circle(
    arm: Kinematics,
    path: CirclePath,
    controllers: Mapping[str, Callable],
    q_home: torch.Tensor,
    plant,
    compensation: str = "gravity",
    gain_scaling: str = "inertia",
    speed_limit: float = math.inf,
    osc_amplitude: float = 0.05,
    osc_max_hz: float = 2.0,
) -> CircleResult:
    """Every controller around the circle from rest at the exact constrained IK of its start point.

    q_home: (n,) warm start and q0 of that IK. Returns: :class:`CircleResult`.
    """
    q_home = as_vector(q_home, "q_home", arm.n)
    sol = solve_extended(arm, path(0.0), q_home, q0=q_home)
    q_start = sol.q
    lo, hi = arm.joint_limits()
    info = {
        "center": [float(v) for v in path.center], "radius": path.radius,
        "normal": [float(v) for v in path.unit_normal], "period_s": path.period,
        "revolutions": path.revolutions, "hold_s": path.hold,
        "q_start": [float(v) for v in q_start], "start_converged": bool(sol.converged),
        "start_margin_rad": joint_limit_margin(q_start[None].numpy(), lo.numpy(), hi.numpy())[0],
    }
    result = CircleResult(path=info)
    for name, ctl in controllers.items():
        law = Compensated(ctl, plant, compensation, gain_scaling)
        sim = simulate(arm, law, q_start, path, path.t_end, plant.dt, speed_limit, plant=plant)
        result.metrics[name] = circle_metrics(arm, sim, path, osc_amplitude, osc_max_hz)
        result.traces[name] = sim
        if isinstance(ctl, NeuralController) and "samples" not in info:
            info["samples"] = ctl.samples
        if isinstance(ctl, NeuralController) and isinstance(ctl.ik_fn, ExactPathIK):
            info["exact_ik_failed"] = ctl.ik_fn.failed
    return result
