"""Evaluation: Table 1 (SSE / SSET), the E2 line tracking (Fig. 5) and the E3
singularity runs (Figs. 6-8), from a checkpoint alone.

Definitions used in every report:

- SSE / SSET: the paper's J (section 3.1) on the training / test set, the
  network run over each sequence with its memory state reset per sequence
  (or carried, when the model was trained that way), exactly as in training.
  ``sset`` is on test paths inside the training region (interpolation),
  ``sset_outside`` on test paths in the band just beyond it
  (:class:`mnn_torch.data.regions.OutsideBand`, the paper's "out of the range of the
  learning set interval"), whichever ``data.test_region`` trained with.
- joint RMS error: sqrt(mean over points and joints of (q_hat - q)^2), rad.
- position error: |x - f(q_hat)| per point, metres (the arm's fk).
- spatial arms (URDF): position error |p_d - p(q_hat)| (m); pose tasks also
  the orientation error, the rotation angle between R_d and R(q_hat)
  (degrees, from |R_d - R|_F, accurate at small angles);
  ``joint_limit_violations``: points whose q_hat has a joint outside its
  limits. The E2 line and E3 control experiments are planar (the paper's
  arm): for a spatial checkpoint they are skipped and listed in ``skipped``
  (so is ``animate``: the animations draw planar arms).
- circle (spatial arms, ``eval.circle``): the tip around a Cartesian circle
  under the network + joint PD, the exact IK + the same PD and DLS rate
  control (:mod:`mnn_torch.paper.control.circle`), under ``tracking.circle``.
- |z| at the outputs: |g(q_hat; q0)| with the dataset's q0 for that point;
  z error: |g(q_hat; q0) - z| against the z the input asked for (half the
  test paths ask for z != 0, so |z| alone mixes request and error).
- E2 line: the network queried along the line with z = 0 and its memory
  carried along the path; the position loop below it is taken as perfect, so
  the arm is at q_hat(k). ex = x_d - f(q_hat); z = N^T dphi/dq at q_hat with
  q0 = the previous network output (home for the first sample) when the model
  was trained with q0 = previous, else the fixed home posture.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Optional

import numpy as np
import torch

from ..checkpoint import CheckpointError, load_model
from ..config import Config, ConfigError, config_from_dict, config_to_dict
from ..data.store import Dataset, load_dataset
from ..data.build import build_datasets
from ..io import write_json
from ..kinematics.arms import make_arm, same_arm
from ..kinematics.base import Kinematics
from ..kinematics.planar import PlanarArm
from ..nn.model import sse_loss
from ..nn.coding import SEEDED, answer, coding_for
from .config import eval_config

__all__ = ["point_metrics", "line_tracking", "evaluate_checkpoint", "path_ik"]


def _stats(v: np.ndarray) -> dict:
    # linear interpolation turns an inf neighbour into NaN: then the next value up
    p95 = np.percentile(v, 95, method="linear" if np.isfinite(v).all() else "higher")
    return {"median": float(np.median(v)), "p95": float(p95), "max": float(v.max())}


def _stats_low(v: np.ndarray) -> dict:
    """median, 5th percentile and min (for figures where small is bad: a limit margin)."""
    p5 = np.percentile(v, 5, method="linear" if np.isfinite(v).all() else "lower")
    return {"median": float(np.median(v)), "p5": float(p5), "min": float(v.min())}


def point_metrics(arm: Kinematics, inputs: np.ndarray, targets: np.ndarray, q0: np.ndarray, q_hat: np.ndarray) -> dict:
    """Per-set metrics of predictions ``q_hat`` (K, n) against ``targets`` (K, n).

    ``inputs`` (K, x_dim + r): the task coordinates then z."""
    qh = torch.as_tensor(q_hat, dtype=torch.float64)
    q0t = torch.as_tensor(q0, dtype=torch.float64)
    xd = arm.x_dim
    extra = {}
    if arm.task == "planar":
        F = arm.extended(qh, q0t).numpy()  # (f, g) at q_hat
        pos = np.linalg.norm(inputs[:, :2] - F[:, :2], axis=1)
        z = F[:, 2:]
    else:
        errs = arm.task_errors(qh, torch.as_tensor(inputs[:, :xd], dtype=torch.float64))
        pos = errs["position"].numpy()
        z = arm.constraint(qh, q0t).numpy()
        if "orientation" in errs:
            extra["orientation_error_deg"] = _stats(np.degrees(errs["orientation"].numpy()))
        extra["joint_limit_violations"] = int((~arm.within_limits(qh)).sum())
        # the criterion phi at the answers, and each answer's smallest distance to a joint limit
        lo, hi = arm.joint_limits(qh.dtype)
        margin = torch.minimum(qh - lo, hi - qh).amin(-1).numpy()
        extra["limit_margin_rad"] = _stats_low(margin)
        if getattr(arm, "criteria", None) is not None:
            extra["criterion"] = {"names": [c for c, _ in arm.criteria], "weights": [w for _, w in arm.criteria],
                                  **_stats(arm.criterion(qh, q0t).numpy())}
            if any(c == "manipulability" for c, _ in arm.criteria):
                sv = torch.linalg.svdvals(arm.jacobian(qh))
                extra["manipulability"] = _stats_low(sv.prod(-1).numpy())
                extra["smallest_singular_value"] = _stats_low(sv[..., -1].numpy())
    z_err = np.abs(z - inputs[:, xd:]).max(1)
    err = q_hat - targets
    return {**extra,
        "points": int(len(targets)),
        "sse": float(sse_loss(qh, torch.as_tensor(targets, dtype=torch.float64))),
        "joint_rms_rad": float(np.sqrt((err**2).mean())),
        "joint_max_rad": float(np.abs(err).max()),
        "position_error_m": _stats(pos),
        "abs_z": {"median": float(np.median(np.abs(z))), "max": float(np.abs(z).max())},
        "z_error": {"median": float(np.median(z_err)), "max": float(z_err.max())},
    }


@torch.no_grad()
def predict(model, cfg: Config, ds: Dataset) -> np.ndarray:
    """The network's answers q (K, n) over a dataset, sequences as in training (a seeded
    network: from each point's seed, its coding and base added back)."""
    p = next(model.parameters())
    coding = coding_for(cfg)
    if coding.takes_seed:
        from ..query import network_pass

        arm = make_arm(cfg.arm)
        xz = torch.as_tensor(ds.inputs, dtype=torch.float64)
        u, base = coding.encode(arm, xz[:, : arm.x_dim], xz[:, arm.x_dim :], torch.as_tensor(ds.q0, dtype=torch.float64))
        return coding.decode(network_pass(model, u), base).numpy()
    u, _, _ = ds.padded(dtype=p.dtype, device=p.device, single_sequence=cfg.model.carry_state)
    out, _ = model(u)
    return ds.unpad(out.double(), single_sequence=cfg.model.carry_state)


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
    from ..query import static_map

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


def _datasets_for(cfg: Config, info: dict, data_dir: Optional[Path]):
    """The checkpoint's sets: rebuilt from its config (deterministic, cached) or
    loaded from ``data_dir``; refused if they belong to another arm or config."""
    if data_dir is not None:
        train_ds = load_dataset(Path(data_dir) / "train.npz")
        test_ds = load_dataset(Path(data_dir) / "test.npz")
    else:
        train_ds, test_ds, _ = build_datasets(cfg)
    trained_on = (info.get("dataset") or {}).get("train") or {}
    want_arm = trained_on.get("arm")
    if not isinstance(want_arm, dict):
        raise CheckpointError("the checkpoint does not record the arm of its training set")
    for ds in (train_ds, test_ds):
        have = ds.meta.get("arm") or {}
        if not same_arm(have, want_arm):
            diff = "; ".join(f"{k} {have.get(k)} vs {want_arm.get(k)}" for k in sorted(set(have) | set(want_arm)) if have.get(k) != want_arm.get(k))
            raise CheckpointError(
                f"the dataset's arm {have.get('lengths', have.get('urdf'))} does not match the checkpoint's arm {want_arm.get('lengths', want_arm.get('urdf'))} ({diff}, dataset vs checkpoint)"
            )
        for key in ("q0_mode", "home"):
            if key in trained_on and ds.meta.get(key) != trained_on[key]:
                raise CheckpointError(
                    f"the dataset was built with {key} {ds.meta.get(key)}, the checkpoint was trained with {trained_on[key]}: "
                    "its targets answer another question; rebuild with the checkpoint's config (omit --data)"
                )
    if data_dir is None and train_ds.meta.get("data_hash") != trained_on.get("data_hash"):
        raise CheckpointError("rebuilt datasets differ from the ones the checkpoint was trained on")
    return train_ds, test_ds


def _test_set(cfg: Config, region: str) -> Dataset:
    """The test split of ``cfg`` laid out ``inside`` the training region or in
    the band ``outside`` it (``data.test_region``; deterministic, cached)."""
    d = config_to_dict(cfg)
    d["data"]["test_region"] = region
    return build_datasets(config_from_dict(d))[1]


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
    """Everything ``mnn eval`` reports, as one JSON-able dict (plots into out_dir).

    plant, compensation: override the checkpoint's ``eval.control.plant`` /
    ``compensation`` (E3). animate: also write an animated GIF and a
    filmstrip PNG per E3 case into out_dir.
    """
    model, info, cfg = load_model(ckpt, device=device)
    try:
        eval_config(cfg)
    except ConfigError as e:
        raise CheckpointError(f"{ckpt}: the checkpoint's config is not usable here: {e}") from None
    cfg = _with_control_overrides(cfg, plant, compensation)
    ev = eval_config(cfg)
    arm = make_arm(cfg.arm)
    train_ds, test_ds = _datasets_for(cfg, info, Path(data_dir) if data_dir else None)
    planar = arm.task == "planar"
    sets = {test_ds.meta.get("test_region", "inside"): test_ds}
    # the outside band is a widened sector: planar arms only (a URDF arm's
    # box region has no outside reading yet)
    for region in ("inside", "outside") if planar else ():
        if region not in sets:
            sets[region] = _test_set(cfg, region)
    test_ds = sets["inside"]
    q_train = predict(model, cfg, train_ds)
    q_test = predict(model, cfg, test_ds)
    tr = point_metrics(arm, train_ds.inputs, train_ds.targets, train_ds.q0, q_train)
    te = point_metrics(arm, test_ds.inputs, test_ds.targets, test_ds.q0, q_test)
    out_ds = sets.get("outside")
    empty = {"sse": None, "points": 0, "position_error_m": None, "joint_rms_rad": None}
    to = point_metrics(arm, out_ds.inputs, out_ds.targets, out_ds.q0, predict(model, cfg, out_ds)) if out_ds is not None else empty
    report = {
        "checkpoint": str(ckpt),
        "name": cfg.name,
        "sse": tr["sse"],
        "sset": te["sse"],
        "sset_outside": to["sse"],
        "n_train": tr["points"],
        "n_test": te["points"],
        "n_test_outside": to["points"],
        "position_error_outside_m": to["position_error_m"],
        "joint_rms_outside_rad": to["joint_rms_rad"],
        "joint_rms_rad": {"train": tr["joint_rms_rad"], "test": te["joint_rms_rad"]},
        "position_error_m": te["position_error_m"],
        "position_error_train_m": tr["position_error_m"],
        "abs_z": te["abs_z"],
        "z_error": te["z_error"],
        "iteration": info.get("iteration"),
        "model": info.get("model_config"),
        "q0_mode": cfg.data.q0_mode,
        "task": arm.task,
        "tracking": {},
        "skipped": [],
        "plots": [],
    }
    for key in ("orientation_error_deg", "joint_limit_violations", "limit_margin_rad", "criterion", "manipulability",
                "smallest_singular_value"):
        if key in te:
            report[key] = te[key]
    if "joint_limit_violations" in tr:
        report["joint_limit_violations_train"] = tr["joint_limit_violations"]
    out = Path(out_dir) if out_dir is not None else None
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    home = train_ds.meta["home"]
    title, skip = "", None
    if arm.task != "planar":
        # E2 (line) and E3 (controllers) are the paper's planar experiments.
        report["skipped"] = [k for k, v in (("line", ev.line), ("control", ev.control)) if v is not None]
        if animate and not (control and ev.track is not None and cfg.data.region.kind == "seeded"):
            report["skipped"].append("animate")  # the URDF animations draw the tracking runs
    else:
        from .plots import run_title

        title = run_title(cfg.name, arm.lengths)
        region = train_ds.meta.get("region")
        grid = error_map(model, arm, seed=home if coding_for(cfg).takes_seed else None)
        inside = _in_sector(region, grid[0], grid[1]) if region else np.isfinite(grid[2])
        e = grid[2]
        report["error_map"] = {
            "grid": int(len(grid[0])),
            "median_in_region_m": float(np.nanmedian(e[inside])) if inside.any() else None,
            "max_in_region_m": float(np.nanmax(e[inside])) if inside.any() else None,
            "median_outside_region_m": float(np.nanmedian(e[~inside & np.isfinite(e)])) if (~inside & np.isfinite(e)).any() else None,
        }
        if out is not None and plots:
            from .plots import plot_error_map

            report["plots"].append(str(plot_error_map(*grid, out / "fig_error_map.png", reach=arm.reach(), region=region, title=title)))
        skip = line_outside_reach(cfg, arm) if ev.line is not None else None
    if skip is not None:
        report["tracking"]["line"] = {"skipped": skip}
    elif arm.task == "planar" and ev.line is not None:
        lt = line_tracking(model, cfg, home, cfg.data.q0_mode)
        steps = []
        for f in STEP_FACTORS:  # the same line queried at other spacings (a memory network depends on it)
            m = line_tracking(model, cfg, home, cfg.data.q0_mode, samples=line_samples(cfg, f * cfg.data.step))["metrics"]
            steps.append({"step_factor": f, **m})
        report["tracking"]["line"] = {"neural": lt["metrics"], "steps": steps}
        if out is not None and plots:
            from .plots import plot_postures, plot_tracking

            along = np.linalg.norm(lt["x_d"] - lt["x_d"][0], axis=1)  # position along the line (m)
            report["plots"].append(str(plot_tracking(lt["e"][:, 0], lt["e"][:, 1], lt["z"], out / "fig5_tracking.png", s=along, title=title)))
            report["plots"].append(str(plot_postures(arm, lt["q"], lt["x_d"], out / "fig5_postures.png", s=along, title=title)))
    if control and ev.circle is not None and cfg.data.region.kind == "seeded":
        # the circle's controller queries a box network with (x, z) alone
        report["skipped"].append("circle")
    elif control and ev.circle is not None and arm.task != "planar":
        report["tracking"]["circle"] = _circle(model, cfg, arm, home, out if plots else None, report)
    if control and ev.track is not None and arm.task != "planar":
        if cfg.data.region.kind == "seeded":
            report["tracking"]["track"] = _track(model, cfg, arm, home, out if plots else None, report, animate and out is not None)
        else:
            # the path spans the workspace; a box network answers inside its box only
            report["skipped"].append("track")
    if control and ev.control is not None and arm.task == "planar":
        report["tracking"].update(_control_cases(model, cfg, arm, home, out if plots else None, report, title, animate and out is not None))
    if out is not None:
        write_json(out / "eval.json", report)
    return report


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
