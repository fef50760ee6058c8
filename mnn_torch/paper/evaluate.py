"""The paper's experiments in ``mnn eval``: E2 line tracking (Fig. 5), the E3 singularity
runs (Figs. 6-8), the circle and the tracking of URDF arms, the error map of the planar
arm, from a checkpoint alone.

:func:`evaluate_checkpoint` is the library's evaluation (:mod:`mnn_torch.evaluate`: Table 1's
SSE / SSET and the point metrics, whose definitions are there) followed by every section of
:data:`SECTIONS` that applies to the checkpoint, in the registry's order.

- The E2 line and E3 control experiments are planar (the paper's arm): for a
  spatial checkpoint they are skipped and listed in ``skipped`` (so is
  ``animate``: the animations draw planar arms, or a URDF arm's tracking runs).
- circle (spatial arms, ``eval.circle``): the tip around a Cartesian circle
  under the network + joint PD, the exact IK + the same PD and DLS rate
  control (:mod:`mnn_torch.paper.control.circle`), under ``tracking.circle``.
- track (spatial arms that take the seed, ``eval.track``): the flange along a
  closed pose path across the workspace (:mod:`mnn_torch.paper.control.track`).
- E2 line: the network queried along the line with z = 0 and its memory
  carried along the path; the position loop below it is taken as perfect, so
  the arm is at q_hat(k). ex = x_d - f(q_hat); z = N^T dphi/dq at q_hat with
  q0 = the previous network output (home for the first sample) when the model
  was trained with q0 = previous, else the fixed home posture.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Optional

import numpy as np
import torch

from ..checkpoint import CheckpointError, load_model
from ..config import Config, ConfigError
from ..evaluate import evaluate_model
from ..io import write_json
from ..kinematics.base import Kinematics
from ..kinematics.planar import PlanarArm
from ..nn.coding import SEEDED, answer, coding_for
from .config import EvalConfig, eval_config

__all__ = ["line_tracking", "evaluate_checkpoint", "path_ik", "Run", "Section", "SECTIONS"]


def path_ik(model, n: int, r: Optional[int] = None):
    """``ik(x (S, x_dim)) -> q (S, n)``: the network along one path, z = 0 (r values,
    default n - 2, the planar arm's), memory carried."""
    p = next(model.parameters())
    r = n - 2 if r is None else int(r)

    @torch.no_grad()
    def ik(x: torch.Tensor) -> torch.Tensor:
        x = torch.as_tensor(x, dtype=p.dtype, device=p.device)
        z = torch.zeros(*x.shape[:-1], r, dtype=p.dtype, device=p.device)
        out, _ = model(torch.cat([x, z], -1)[None])
        return out[0].to(torch.float64).cpu()

    return ik


def seeded_path_ik(model, arm, home):
    """``ik(x (S, x_dim)) -> q (S, n)`` for a network that takes the seed: along one path, z = 0,
    each point's seed its own answer to the previous point (``home`` for the first), the
    previous posture fed back as a controller would."""
    h = torch.as_tensor(home, dtype=torch.float64)
    z = torch.zeros(1, arm.r, dtype=torch.float64)

    @torch.no_grad()
    def ik(x: torch.Tensor) -> torch.Tensor:
        x = torch.as_tensor(x, dtype=torch.float64)
        seed, out = h[None], []
        for k in range(x.shape[0]):
            seed = answer(model, SEEDED, arm, x[k:k + 1], z, seed)
            out.append(seed[0])
        return torch.stack(out)

    return ik


def network_path_ik(model, cfg: Config, arm, home):
    """The path IK of the line and the controllers: :func:`seeded_path_ik` for a network that
    takes the seed, else :func:`path_ik`."""
    return seeded_path_ik(model, arm, home) if coding_for(cfg).takes_seed else path_ik(model, arm.n, arm.r)


#: The sampling steps of the E2 / E3 sweeps, as multiples of the training step data.step.
STEP_FACTORS = (0.25, 0.5, 1.0, 2.0)


def line_samples(cfg: Config, step: Optional[float] = None) -> int:
    """Query points of the E2 line: eval.line.samples, or (null, or a given
    ``step``) spaced at the step along the line (default the training step)."""
    from .control.controllers import samples_at_step

    line = eval_config(cfg).line
    if step is None and line.samples is not None:
        return int(line.samples)
    return samples_at_step(line.start, line.end, cfg.data.step if step is None else step)


def line_tracking(model, cfg: Config, home: list, q0_mode: str, samples: Optional[int] = None) -> dict:
    """E2 / Fig. 5: returns metrics and the arrays to plot. ``samples``
    overrides :func:`line_samples` (the step sweep)."""
    line = eval_config(cfg).line
    arm = PlanarArm.from_config(cfg.arm)
    count = line_samples(cfg) if samples is None else int(samples)
    s = np.linspace(0.0, 1.0, count)[:, None]
    x_d = (1 - s) * np.array(line.start) + s * np.array(line.end)
    q_hat = network_path_ik(model, cfg, arm, home)(torch.as_tensor(x_d))
    h = torch.as_tensor(home, dtype=torch.float64)
    if q0_mode == "previous":
        q0 = torch.cat([h[None], q_hat[:-1]], 0)
    else:
        q0 = h.expand_as(q_hat)
    x = arm.fk(q_hat).numpy()
    e = x_d - x
    z = arm.constraint(q_hat, q0).numpy()
    dist = np.linalg.norm(e, axis=1)
    metrics = {
        "max_error_m": float(dist.max()),
        "rms_error_m": float(np.sqrt((dist**2).mean())),
        "max_abs_z": float(np.abs(z).max()),
        "final_error_m": float(dist[-1]),
        "samples": count,
        "step_m": float(np.linalg.norm(x_d[1] - x_d[0])),
    }
    return {"metrics": metrics, "x_d": x_d, "x": x, "q": q_hat.numpy(), "e": e, "z": z}


@torch.no_grad()
def error_map(model, arm: PlanarArm, points: int = 121, seed=None):
    """The network's position error |f(q_hat(x, z=0)) - x| (m) on a points x
    points grid over the workspace box, each x one query from the zero state
    (the static map of ``mnn solve``; a network that takes the seed: from ``seed``
    for every x). Returns (x1 (W,), x2 (H,), error (H, W)),
    NaN outside the workspace annulus, inf where the network's answer is not finite."""
    from ..runtime.query import static_map

    r_min, r_max = arm.reach()
    g = np.linspace(-1.02 * r_max, 1.02 * r_max, points)
    X1, X2 = np.meshgrid(g, g)
    x = torch.as_tensor(np.stack([X1.ravel(), X2.ravel()], 1))
    zeros = torch.zeros(len(x), arm.r, dtype=x.dtype)
    if seed is not None:
        q = answer(model, SEEDED, arm, x, zeros, torch.as_tensor(seed, dtype=torch.float64).expand(len(x), arm.n)).cpu()
    else:
        q = static_map(model, torch.cat([x, zeros], -1)).to(torch.float64).cpu()
    err = torch.linalg.vector_norm(arm.fk(q) - x, dim=-1).numpy()
    err[~np.isfinite(err)] = np.inf  # a non-finite answer counts as the worst, not as "outside"
    err[(arm.boundary_distance(x) < 0).numpy()] = np.nan
    return g, g, err.reshape(X1.shape)


def _in_sector(region: dict, x1: np.ndarray, x2: np.ndarray) -> np.ndarray:
    from ..data.regions import Sector

    X1, X2 = np.meshgrid(x1, x2)
    sector = Sector(region["r_min"], region["r_max"], np.radians(region["angle_min_deg"]), np.radians(region["angle_max_deg"]))
    return sector.contains(np.stack([X1, X2], -1))


def line_outside_reach(cfg: Config, arm: PlanarArm) -> Optional[str]:
    """Why the E2 line cannot be tracked by this arm (a sample outside the
    workspace annulus), or None when every sample is reachable."""
    line = eval_config(cfg).line
    count = line_samples(cfg)
    s = np.linspace(0.0, 1.0, count)[:, None]
    x_d = (1 - s) * np.array(line.start) + s * np.array(line.end)
    out = arm.boundary_distance(torch.as_tensor(x_d)) < 0
    if not bool(out.any()):
        return None
    r_min, r_max = arm.reach()
    return (f"the E2 line {line.start} -> {line.end} leaves this arm's workspace annulus [{r_min:g}, {r_max:g}] m "
            f"at {int(out.sum())} of {count} samples; set eval.line to a segment inside it (or null)")

@dataclass
class Run:
    """What the sections of one evaluation read, and the report they fill.

    out: the folder for eval.json, the figures and animations (None: none written);
    plots, control, animate: :func:`evaluate_checkpoint`'s flags; title: the planar
    arm's figure title ("" for a URDF arm)."""

    model: torch.nn.Module
    cfg: Config
    ev: EvalConfig
    arm: Kinematics
    home: list
    region: Optional[dict]  # the training set's region (planar arms: the sector)
    out: Optional[Path]
    plots: bool
    control: bool
    animate: bool
    report: dict
    title: str = ""

    @property
    def planar(self) -> bool:
        return self.arm.task == "planar"

    @property
    def seeded(self) -> bool:
        """The network was trained on the seeded region (it takes the seed as an input)."""
        return self.cfg.data.region.kind == "seeded"

    @property
    def figures(self) -> Optional[Path]:
        """The folder for figures: ``out`` when plots are on, else None."""
        return self.out if self.plots else None


@dataclass(frozen=True)
class Section:
    """One of the paper's experiments in ``mnn eval``.

    applies(run): whether it runs for this checkpoint and these flags. run(run): the
    entries it adds to ``report["tracking"]`` ({} for none); it may also add its own
    keys to ``run.report`` (``error_map``, ``plant``, ``animations``) and append to
    the report's ``plots`` and ``skipped`` lists."""

    applies: Callable[[Run], bool]
    run: Callable[[Run], dict]


def _skip_planar_only(r: Run) -> dict:
    """A URDF arm: the planar experiments its config names are listed in ``skipped``."""
    # E2 (line) and E3 (controllers) are the paper's planar experiments.
    r.report["skipped"] = [k for k, v in (("line", r.ev.line), ("control", r.ev.control)) if v is not None]
    if r.animate and not (r.control and r.ev.track is not None and r.seeded):
        r.report["skipped"].append("animate")  # the URDF animations draw the tracking runs
    return {}


def _error_map_section(r: Run) -> dict:
    """The planar arm's position error over the workspace (z = 0): ``report["error_map"]``."""
    grid = error_map(r.model, r.arm, seed=r.home if coding_for(r.cfg).takes_seed else None)
    inside = _in_sector(r.region, grid[0], grid[1]) if r.region else np.isfinite(grid[2])
    e = grid[2]
    r.report["error_map"] = {
        "grid": int(len(grid[0])),
        "median_in_region_m": float(np.nanmedian(e[inside])) if inside.any() else None,
        "max_in_region_m": float(np.nanmax(e[inside])) if inside.any() else None,
        "median_outside_region_m": float(np.nanmedian(e[~inside & np.isfinite(e)])) if (~inside & np.isfinite(e)).any() else None,
    }
    if r.out is not None and r.plots:
        from .plots import plot_error_map

        r.report["plots"].append(str(plot_error_map(*grid, r.out / "fig_error_map.png", reach=r.arm.reach(), region=r.region,
                                                    title=r.title)))
    return {}


def _line_section(r: Run) -> dict:
    """E2 / Fig. 5: the line, and the same line at the spacings of :data:`STEP_FACTORS`
    (or why this arm cannot reach it)."""
    skip = line_outside_reach(r.cfg, r.arm)
    if skip is not None:
        return {"line": {"skipped": skip}}
    cfg = r.cfg
    lt = line_tracking(r.model, cfg, r.home, cfg.data.q0_mode)
    steps = []
    for f in STEP_FACTORS:  # the same line queried at other spacings (a memory network depends on it)
        m = line_tracking(r.model, cfg, r.home, cfg.data.q0_mode, samples=line_samples(cfg, f * cfg.data.step))["metrics"]
        steps.append({"step_factor": f, **m})
    if r.out is not None and r.plots:
        from .plots import plot_postures, plot_tracking

        along = np.linalg.norm(lt["x_d"] - lt["x_d"][0], axis=1)  # position along the line (m)
        plot = r.report["plots"]
        plot.append(str(plot_tracking(lt["e"][:, 0], lt["e"][:, 1], lt["z"], r.out / "fig5_tracking.png", s=along, title=r.title)))
        plot.append(str(plot_postures(r.arm, lt["q"], lt["x_d"], r.out / "fig5_postures.png", s=along, title=r.title)))
    return {"line": {"neural": lt["metrics"], "steps": steps}}


def _circle_section(r: Run) -> dict:
    """The Cartesian circle of a URDF arm; skipped for a network that takes the seed."""
    if r.seeded:
        # the circle's controller queries a box network with (x, z) alone
        r.report["skipped"].append("circle")
        return {}
    return {"circle": _circle(r.model, r.cfg, r.arm, r.home, r.figures, r.report)}


def _track_section(r: Run) -> dict:
    """The tracking across the workspace of a URDF arm; skipped for a box network."""
    if not r.seeded:
        # the path spans the workspace; a box network answers inside its box only
        r.report["skipped"].append("track")
        return {}
    return {"track": _track(r.model, r.cfg, r.arm, r.home, r.figures, r.report, r.animate and r.out is not None)}


def _control_section(r: Run) -> dict:
    """E3 / Figs. 6-8: every controller on every case of eval.control."""
    return _control_cases(r.model, r.cfg, r.arm, r.home, r.figures, r.report, r.title, r.animate and r.out is not None)


#: The paper's experiments of ``mnn eval``, run in this order (the report's key order).
SECTIONS: dict[str, Section] = {
    "planar_only": Section(lambda r: not r.planar, _skip_planar_only),
    "error_map": Section(lambda r: r.planar, _error_map_section),
    "line": Section(lambda r: r.planar and r.ev.line is not None, _line_section),
    "circle": Section(lambda r: r.control and r.ev.circle is not None and (r.seeded or not r.planar), _circle_section),
    "track": Section(lambda r: r.control and r.ev.track is not None and not r.planar, _track_section),
    "control": Section(lambda r: r.control and r.ev.control is not None and r.planar, _control_section),
}


def _lab_config(ckpt, cfg: Config, plant: Optional[str], compensation: Optional[str]) -> Config:
    """The checkpoint's config with its eval section checked and the plant overrides applied."""
    try:
        eval_config(cfg)
    except ConfigError as e:
        raise CheckpointError(f"{ckpt}: the checkpoint's config is not usable here: {e}") from None
    return _with_control_overrides(cfg, plant, compensation)


def evaluate_checkpoint(
    ckpt: str | Path,
    out_dir: Optional[str | Path] = None,
    device: str = "cpu",
    data_dir: Optional[str | Path] = None,
    plots: bool = True,
    control: bool = True,
    plant: Optional[str] = None,
    compensation: Optional[str] = None,
    animate: bool = False,
) -> dict:
    """Everything ``mnn eval`` reports, as one JSON-able dict (plots into out_dir): the
    library's :func:`~mnn_torch.evaluate.evaluate_model`, then every applicable section of
    :data:`SECTIONS`.

    plant, compensation: override the checkpoint's ``eval.control.plant`` /
    ``compensation`` (E3). animate: also write an animated GIF and a
    filmstrip PNG per E3 case into out_dir.
    """
    model, info, cfg = load_model(ckpt, device=device)
    cfg = _lab_config(ckpt, cfg, plant, compensation)
    done = evaluate_model(model, info, cfg, ckpt, data_dir, slots={"tracking": {}, "skipped": [], "plots": []})
    out = Path(out_dir) if out_dir is not None else None
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    arm = done.arm
    title = ""
    if arm.task == "planar":
        from .plots import run_title

        title = run_title(cfg.name, arm.lengths)
    r = Run(model, cfg, eval_config(cfg), arm, done.train_ds.meta["home"], done.train_ds.meta.get("region"), out, plots,
            control, animate, done.report, title)
    for section in SECTIONS.values():
        if section.applies(r):
            r.report["tracking"].update(section.run(r))
    if out is not None:
        write_json(out / "eval.json", r.report)
    return r.report


def _with_control_overrides(cfg: Config, plant: Optional[str], compensation: Optional[str]) -> Config:
    """The config with the plant / compensation of eval.control (E3, planar arms) and
    eval.circle (URDF arms) replaced, validated again."""
    if plant is None and compensation is None:
        return cfg
    ev = eval_config(cfg)
    sections = {"control": ev.control if cfg.arm.urdf is None else None,
                "circle": ev.circle if cfg.arm.urdf is not None else None}
    if all(v is None for v in sections.values()):
        raise ConfigError("--plant / --compensation: the checkpoint's config has no eval.control (E3) section"
                          if cfg.arm.urdf is None else "--plant / --compensation: the checkpoint's config has no eval.circle section")
    new = dict(cfg.eval)
    for key, c in sections.items():
        if c is not None:
            new[key] = dataclasses.asdict(dataclasses.replace(c, plant=c.plant if plant is None else plant,
                                                              compensation=c.compensation if compensation is None else compensation))
    cfg = dataclasses.replace(cfg, eval=new)
    eval_config(cfg)
    return cfg


def _circle(model, cfg: Config, arm, home: list, out: Optional[Path], report: dict) -> dict:
    """The Cartesian circle of a spatial arm (eval.circle): every controller, metrics and path info."""
    from .control.circle import CirclePath, ExactPathIK, TaskDLS, make_circle_plant, run_circle
    from .control.controllers import NeuralController

    c = eval_config(cfg).circle
    q_home = torch.as_tensor(home, dtype=torch.float64)
    p_home, R_home = arm.fk_pose(q_home)
    center = p_home if c.center is None else c.center
    path = CirclePath(center, c.radius, c.normal, c.period, c.revolutions, c.hold, R_home if arm.task == "pose" else None)
    count = c.samples if c.samples is not None else path.samples_at_step(cfg.data.step)
    plant = make_circle_plant(arm, c.plant, c.dt, c.gravity, c.armature)
    controllers = {}
    for name in c.controllers:
        if name == "dls":
            controllers[name] = TaskDLS(arm, c.kp, c.kv, c.dls_damping)
        else:
            ik = path_ik(model, arm.n, arm.r) if name == "neural" else ExactPathIK(arm, q_home, cfg.data.q0_mode, q_home)
            controllers[name] = NeuralController(ik, c.kp_joint, c.kd_joint, count)
    res = run_circle(arm, path, controllers, q_home, plant, c.compensation, c.gain_scaling, c.speed_limit,
                     c.osc_amplitude, c.osc_max_hz)
    result = res.to_dict()
    # is the circle inside the training box (where the network was trained)?
    region = cfg.data.region
    box_c = p_home.numpy() if region.center is None else np.asarray(region.center, dtype=float)
    ring = path.position(torch.linspace(0.0, 2.0 * np.pi, 361, dtype=torch.float64)).numpy()
    result["path"]["inside_training_box"] = bool((np.abs(ring - box_c) <= np.asarray(region.half_size) + 1e-12).all())
    info = {"kind": plant.name, "gravity": plant.gravity_on, "compensation": c.compensation, "gain_scaling": c.gain_scaling, "dt": plant.dt}
    if plant.name == "mujoco":
        info["armature"] = [float(v) for v in plant.model.dof_armature]
    result["plant"] = info
    if out is not None:
        from .plots import plot_circle

        lo, hi = arm.joint_limits()
        margins = {k: (s.t, np.minimum(s.q - lo.numpy(), hi.numpy() - s.q).min(-1)) for k, s in res.traces.items()}
        unstable = {k: m["reason"] for k, m in res.metrics.items() if m.get("unstable")}
        title = f"{cfg.name}: circle r = {c.radius:g} m, {plant.name} plant"
        report["plots"].append(str(plot_circle({k: (s.t, s.x_des[:, :3], s.x[:, :3]) for k, s in res.traces.items()},
                                               path.center.numpy(), path.unit_normal.numpy(), path.radius, out / "fig_circle.png",
                                               margins=margins, title=title, unstable=unstable)))
    return result


def _collision_model(cfg: Config, arm):
    """The checker of the config's ``arm.collision`` (None where it asks for none)."""
    col = cfg.arm.collision
    if not col.active():
        return None
    from ..collision import CollisionModel, load_scene
    from ..kinematics.urdf import resolve_urdf

    scene = None if col.scene is None else load_scene(resolve_urdf(col.scene))
    return CollisionModel(arm, self_collision=col.self_collision, ignore_pairs=col.ignore_pairs, scene=scene, margin=col.margin)


def _track(model, cfg: Config, arm, home: list, out: Optional[Path], report: dict, animate: bool = False) -> dict:
    """The tracking across the workspace (eval.track): per plant, every controller's metrics; the path info."""
    from .control.circle import make_circle_plant
    from .control.track import LoopPath, SeededRate, TaskDLSFeedForward, exact_answers, network_answers, run_track

    c = eval_config(cfg).track
    q_home = torch.as_tensor(home, dtype=torch.float64)
    p_home, R_home = arm.fk_pose(q_home)
    path = LoopPath(p_home if c.center is None else c.center, tuple(c.semi_axes), c.normal, c.tilt_axis, c.tilt_deg,
                    c.period, c.hold, R_home if arm.task == "pose" else None)
    result = {}
    for plant_name in c.plants:
        plant = make_circle_plant(arm, plant_name, c.dt, c.gravity, c.armature)
        controllers = {}
        for name in c.controllers:
            if name == "dls":
                controllers[name] = TaskDLSFeedForward(arm, c.kp, c.kv, c.dls_damping, c.dt, c.lookahead)
            else:
                answer = network_answers(model, arm) if name == "neural" else exact_answers(arm)
                controllers[name] = SeededRate(answer, c.kp, c.kv, c.dt, c.lookahead)
        res = run_track(arm, path, controllers, q_home, plant, c.compensation, c.gain_scaling, c.speed_limit,
                        c.osc_amplitude, c.osc_max_hz, _collision_model(cfg, arm))
        d = res.to_dict()
        result["path"] = d.pop("path")
        info = {"gravity": plant.gravity_on, "compensation": c.compensation, "gain_scaling": c.gain_scaling, "dt": plant.dt}
        if plant.name == "mujoco":
            info["armature"] = [float(v) for v in plant.model.dof_armature]
        result[plant_name] = {**d, "plant": info}
        unstable = {k: m["reason"] for k, m in res.metrics.items() if m.get("unstable")}
        title = f"{cfg.name}: across the workspace, {plant.name} plant"
        if out is not None:
            from .plots import plot_track

            lo, hi = (v.numpy() for v in arm.joint_limits())
            margins = {k: (sim.t, np.minimum(sim.q - lo, hi - sim.q).min(-1)) for k, sim in res.traces.items()}
            report["plots"].append(str(plot_track(res.traces, path, out / f"fig_track_{plant_name}.png", margins=margins,
                                                  title=title, unstable=unstable)))
        if animate:
            from .animate import animate_chain, filmstrip_chain

            report.setdefault("animations", []).append(
                str(animate_chain(arm, res.traces, out / f"anim_track_{plant_name}.gif", title=title, unstable=unstable)))
            report["plots"].append(str(filmstrip_chain(arm, res.traces, out / f"filmstrip_track_{plant_name}.png", title=title,
                                                       unstable=unstable)))
    return result


def _control_cases(model, cfg: Config, arm: PlanarArm, home: list, out: Optional[Path], report: dict, title: str = "", animate: bool = False) -> dict:
    """E3: every configured controller on every case, from the same start posture."""
    from . import control as ctl

    results = {}
    c = eval_config(cfg).control
    ik = network_path_ik(model, cfg, arm, home)
    plant = ctl.make_plant(arm, c, cfg.arm.masses)
    report["plant"] = ctl.plant_info(plant, c)
    q_home = torch.as_tensor(home, dtype=torch.float64)
    for case in c.cases:
        count = c.samples if c.samples is not None else ctl.samples_at_step(case.start, case.end, cfg.data.step)
        controllers = ctl.make_controllers(arm, c, ik_fn=ik, samples=count)
        res = ctl.run_case(arm, case, c, controllers, q_home, plant=plant)
        d = res.to_dict()
        results[case.name] = {**d["controllers"], "path": d["path"]}
        if "neural" in controllers:
            # the neural controller with the network queried at other spacings along the path
            steps = []
            for f in STEP_FACTORS:
                n_s = ctl.samples_at_step(case.start, case.end, f * cfg.data.step)
                one = ctl.run_case(arm, case, c, ctl.make_controllers(arm, c, ik_fn=ik, names=["neural"], samples=n_s), q_home, plant=plant)
                m = one.to_dict()["controllers"]["neural"]
                steps.append({"step_factor": f, "samples": n_s, **{k: m.get(k) for k in ("max_dev_m", "final_error_m", "unstable")}})
            results[case.name]["path"]["neural_steps"] = steps
            results[case.name]["path"]["neural_samples"] = count
        unstable = {k: m.get("reason") for k, m in d["controllers"].items() if m.get("unstable")}
        if out is not None:
            from .plots import plot_case

            report["plots"].append(
                str(plot_case(case.name, res.plot_traces(), out / f"fig_{case.name}.png", unstable=unstable, reach=arm.reach(),
                              speeds={k: (sim.t, sim.qd) for k, sim in res.traces.items()}, speed_limit=c.speed_limit, title=title))
            )
        if animate:
            from .animate import animate_case, filmstrip_case

            anim_title = f"Case {case.name}, {plant.name} plant"
            report.setdefault("animations", []).append(
                str(animate_case(arm, res.traces, out / f"anim_{case.name}.gif", title=anim_title, unstable=unstable))
            )
            report["plots"].append(str(filmstrip_case(arm, res.traces, out / f"filmstrip_{case.name}.png", title=anim_title, unstable=unstable)))
    return results
