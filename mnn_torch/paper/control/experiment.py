"""Experiment E3 (paper section 4, Figs. 6-8): the cases, the runs and their metrics.

The paper compares resolved motion rate control (RMRC, eq. 11) with the trained
network used as an inverse geometric model in a position-control loop, on
straight lines that start at, run to, or leave the workspace boundary of the
arm l = (2, 0.5, 0.5). It gives no robot dynamics, gains or time step, so the
project fixes them (values in :class:`~mnn_torch.paper.config.ControlConfig`; the
plant in :mod:`mnn_torch.paper.control.plant`, the laws in
:mod:`mnn_torch.paper.control.controllers`).

Each case is a :class:`~mnn_torch.paper.control.controllers.LinePath` from
``case.start`` to ``case.end``. The run starts at rest in the constrained IK
solution F(q; q_home) = (start, 0) (:func:`initial_posture`, warm-started from
the caller's ``q_home``); a start outside the workspace is first projected onto
it (:func:`~mnn_torch.solve.newton.nearest_reachable`). The end point is never
projected: X3's E = (2.14, 2.14) lies 0.026 m outside the reach 3 m of this
arm, and how each law copes with that is part of the experiment.

Metrics (:func:`trace_metrics`): deviation from the desired segment, tracking
error, final error, joint speed, oscillation; a run that completes but whose
joint velocities keep reversing faster than ``osc_max_hz`` is marked
``"oscillation"`` (:func:`oscillation_hz`). :func:`exact_inverse` is a perfect
stand-in for the network (Newton on F).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, Mapping, Optional, Sequence

import numpy as np
import torch

from ..config import CaseConfig, ControlConfig
from ...kinematics.base import SINGULAR_RCOND
from ...kinematics.planar import PlanarArm
from ...solve.newton import nearest_reachable, solve_extended
from .controllers import CONTROLLERS, DLS, RMRC, Compensated, IKFn, LinePath, NeuralController, PseudoInverse
from .plant import DTYPE, IdealPlant, SimResult, as_vector, simulate

__all__ = [
    "case_path",
    "make_controllers",
    "exact_inverse",
    "initial_posture",
    "segment_distance",
    "oscillation_hz",
    "trace_metrics",
    "path_conditioning",
    "CaseResult",
    "make_plant",
    "plant_info",
    "run_case",
]


def case_path(case: CaseConfig, cfg: ControlConfig) -> LinePath:
    """The desired path of one case: start -> end in cfg.duration s, then cfg.hold s."""
    return LinePath(case.start, case.end, cfg.duration, cfg.hold)


def make_controllers(
    arm: PlanarArm, cfg: ControlConfig, ik_fn: Optional[IKFn] = None, names: Optional[Sequence[str]] = None,
    samples: Optional[int] = None,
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
            # samples= (evaluate passes the per-case count at the training
            # step), else eval.control.samples, else 20 queries per path
            count = samples if samples is not None else (cfg.samples if cfg.samples is not None else 20)
            out[name] = NeuralController(ik_fn, cfg.kp_joint, cfg.kd_joint, count)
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
    q_start = as_vector(q_start, "q_start", arm.n)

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
    x = nearest_reachable(arm, as_vector(start, "start", 2))
    sol = solve_extended(arm, x, as_vector(q_home, "q_home", arm.n), tol=tol)
    return sol.q, bool(sol.converged)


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
    """2-norm condition number of (..., n, n) matrices; inf where singular
    (s_min / s_max below SINGULAR_RCOND: an exact 0 on one CPU is 1e-17 on
    another) or not finite."""
    finite = torch.isfinite(JF).all(-1).all(-1)
    s = torch.linalg.svdvals(torch.where(finite[..., None, None], JF, torch.zeros_like(JF)))
    rcond = s[..., -1] / s[..., 0]
    ok = finite & torch.isfinite(rcond) & (rcond >= SINGULAR_RCOND)
    return torch.where(ok, 1.0 / torch.where(ok, rcond, torch.ones_like(rcond)), torch.full_like(rcond, math.inf))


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
    q_start = as_vector(q_start, "q_start", arm.n)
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
        """name -> (x_des (T, 2), x (T, 2)), the input of :func:`mnn_torch.paper.plots.plot_case`."""
        return {k: (s.x_des, s.x) for k, s in self.traces.items()}


def make_plant(arm: PlanarArm, cfg: ControlConfig, masses: Optional[Sequence[float]] = None):
    """The plant ``cfg.plant`` names, stepping cfg.dt: ideal or the arm in MuJoCo.

    masses: the link masses (kg) of the MuJoCo arm (``arm.masses``; None = uniform
    rods of :data:`~mnn_torch.paper.control.sim_mujoco.LINEAR_DENSITY`). ``cfg.gravity``
    null = on for MuJoCo.
    """
    if cfg.plant == "ideal":
        if cfg.gravity:
            raise ValueError("the ideal plant has no gravity (eval.control.gravity must be false or null)")
        return IdealPlant(arm.n, cfg.dt)
    if cfg.plant == "mujoco":
        from .sim_mujoco import MujocoPlant

        gravity = True if cfg.gravity is None else bool(cfg.gravity)
        return MujocoPlant.planar([float(l) for l in arm.lengths], masses, cfg.dt, gravity, cfg.armature)
    raise ValueError(f"unknown plant {cfg.plant!r}: use ideal or mujoco")


def plant_info(plant, cfg: ControlConfig) -> dict:
    """What ran the E3 cases, JSON-able: kind, gravity, compensation, gain scaling, dt (s), link masses (kg)."""
    info = {"kind": plant.name, "gravity": plant.gravity_on, "compensation": cfg.compensation,
            "gain_scaling": cfg.gain_scaling, "dt": plant.dt}
    if plant.name == "mujoco":
        info["masses"] = [float(v) for v in plant.model.body_mass[1:]]
        info["armature"] = [float(v) for v in plant.model.dof_armature]
    return info


def run_case(
    arm: PlanarArm,
    case: CaseConfig,
    cfg: ControlConfig,
    controllers: Mapping[str, Callable],
    q_home: torch.Tensor,
    plant=None,
) -> CaseResult:
    """Run every controller on one case from the same initial posture.

    q_home: (n,) warm start of the initial constrained IK (selects the branch).
    plant: the plant of every run (default :class:`IdealPlant`); each law's
    output reaches its motors through :class:`Compensated` with
    ``cfg.compensation`` and ``cfg.gain_scaling`` (every mode and scaling is
    the identity on the ideal plant).
    Returns: :class:`CaseResult`.
    """
    if plant is None:
        plant = IdealPlant(arm.n, cfg.dt)
    path = case_path(case, cfg)
    q_start, start_ok = initial_posture(arm, path.start, q_home)
    info = path_conditioning(arm, path, q_start)
    info.update(q_start=[float(v) for v in q_start], start_converged=start_ok)
    result = CaseResult(case.name, [float(v) for v in case.start], [float(v) for v in case.end], path=info)
    for name, ctl in controllers.items():
        law = Compensated(ctl, plant, cfg.compensation, cfg.gain_scaling)
        sim = simulate(arm, law, q_start, path, path.t_end, cfg.dt, cfg.speed_limit, plant=plant)
        result.metrics[name] = trace_metrics(arm, sim, path, cfg.osc_amplitude, cfg.osc_max_hz)
        result.traces[name] = sim
    return result
