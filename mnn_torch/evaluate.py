"""Evaluation: Table 1 (SSE / SSET), the E2 line tracking (Fig. 5) and the E3
singularity runs (Figs. 6-8), from a checkpoint alone.

Definitions used in every report:

- SSE / SSET: the paper's J (section 3.1) on the training / test set, the
  network run over each sequence with its memory state reset per sequence
  (or carried, when the model was trained that way), exactly as in training.
- joint RMS error: sqrt(mean over points and joints of (q_hat - q)^2), rad.
- position error: |x - f(q_hat)| per point, metres (the arm's fk).
- spatial arms (URDF): position error |p_d - p(q_hat)| (m); pose tasks also
  the orientation error, the rotation angle between R_d and R(q_hat)
  (degrees, from |R_d - R|_F, accurate at small angles);
  ``joint_limit_violations``: points whose q_hat has a joint outside its
  limits. The E2 line and E3 control experiments are planar (the paper's
  arm): for a spatial checkpoint they are skipped and listed in ``skipped``.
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

import json
from pathlib import Path
from typing import Optional

import numpy as np
import torch

from .checkpoint import CheckpointError
from .config import Config
from .data import Dataset, build_datasets, load_dataset
from .kinematics import Kinematics, PlanarArm, make_arm
from .model import sse_loss
from .train import dataset_tensors, load_model

__all__ = ["point_metrics", "line_tracking", "evaluate_checkpoint", "network_ik"]


def _stats(v: np.ndarray) -> dict:
    return {"median": float(np.median(v)), "p95": float(np.percentile(v, 95)), "max": float(v.max())}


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
    """The network's outputs (K, n) over a dataset, sequences as in training."""
    p = next(model.parameters())
    u, y, mask = dataset_tensors(ds, cfg, p.dtype, p.device)
    out, _ = model(u)
    return ds.unpad(out.double(), single_sequence=cfg.model.carry_state)


def network_ik(model, n: int):
    """``ik(x (S, 2)) -> q (S, n)``: the network along one path, z = 0, memory carried."""
    p = next(model.parameters())

    @torch.no_grad()
    def ik(x: torch.Tensor) -> torch.Tensor:
        x = torch.as_tensor(x, dtype=p.dtype, device=p.device)
        z = torch.zeros(*x.shape[:-1], n - 2, dtype=p.dtype, device=p.device)
        out, _ = model(torch.cat([x, z], -1)[None])
        return out[0].to(torch.float64).cpu()

    return ik


def line_tracking(model, cfg: Config, home: list, q0_mode: str) -> dict:
    """E2 / Fig. 5: returns metrics and the arrays to plot."""
    line = cfg.eval.line
    arm = PlanarArm.from_config(cfg.arm)
    s = np.linspace(0.0, 1.0, line.samples)[:, None]
    x_d = (1 - s) * np.array(line.start) + s * np.array(line.end)
    q_hat = network_ik(model, arm.n)(torch.as_tensor(x_d))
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
        "samples": int(line.samples),
    }
    return {"metrics": metrics, "x_d": x_d, "x": x, "q": q_hat.numpy(), "e": e, "z": z}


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
        if ds.meta.get("arm") != want_arm:
            have = ds.meta.get("arm") or {}
            raise CheckpointError(
                f"the dataset's arm {have.get('lengths', have.get('urdf'))} does not match the checkpoint's arm {want_arm.get('lengths', want_arm.get('urdf'))}"
            )
    if data_dir is None and train_ds.meta.get("data_hash") != trained_on.get("data_hash"):
        raise CheckpointError("rebuilt datasets differ from the ones the checkpoint was trained on")
    return train_ds, test_ds


def evaluate_checkpoint(
    ckpt: str | Path,
    out_dir: Optional[str | Path] = None,
    device: str = "cpu",
    data_dir: Optional[str | Path] = None,
    plots: bool = True,
    control: bool = True,
) -> dict:
    """Everything ``mnn eval`` reports, as one JSON-able dict (plots into out_dir)."""
    model, info, cfg = load_model(ckpt, device=device)
    arm = make_arm(cfg.arm)
    train_ds, test_ds = _datasets_for(cfg, info, Path(data_dir) if data_dir else None)
    q_train = predict(model, cfg, train_ds)
    q_test = predict(model, cfg, test_ds)
    tr = point_metrics(arm, train_ds.inputs, train_ds.targets, train_ds.q0, q_train)
    te = point_metrics(arm, test_ds.inputs, test_ds.targets, test_ds.q0, q_test)
    report = {
        "checkpoint": str(ckpt),
        "name": cfg.name,
        "sse": tr["sse"],
        "sset": te["sse"],
        "n_train": tr["points"],
        "n_test": te["points"],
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
    for key in ("orientation_error_deg", "joint_limit_violations"):
        if key in te:
            report[key] = te[key]
    if "joint_limit_violations" in tr:
        report["joint_limit_violations_train"] = tr["joint_limit_violations"]
    out = Path(out_dir) if out_dir is not None else None
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    home = train_ds.meta["home"]
    if arm.task != "planar":
        # E2 (line) and E3 (controllers) are the paper's planar experiments.
        report["skipped"] = [k for k, v in (("line", cfg.eval.line), ("control", cfg.eval.control)) if v is not None]
    elif cfg.eval.line is not None:
        lt = line_tracking(model, cfg, home, cfg.data.q0_mode)
        report["tracking"]["line"] = {"neural": lt["metrics"]}
        if out is not None and plots:
            from .plots import plot_postures, plot_tracking

            report["plots"].append(str(plot_tracking(lt["e"][:, 0], lt["e"][:, 1], lt["z"], out / "fig5_tracking.png")))
            report["plots"].append(str(plot_postures(arm, lt["q"], lt["x_d"], out / "fig5_postures.png")))
    if control and cfg.eval.control is not None and arm.task == "planar":
        report["tracking"].update(_control_cases(model, cfg, arm, home, out if plots else None, report))
    if out is not None:
        (out / "eval.json").write_text(json.dumps(report, indent=2, sort_keys=True))
    return report


def _control_cases(model, cfg: Config, arm: PlanarArm, home: list, out: Optional[Path], report: dict) -> dict:
    """E3: every configured controller on every case, from the same start posture."""
    from . import control as ctl

    results = {}
    c = cfg.eval.control
    controllers = ctl.make_controllers(arm, c, ik_fn=network_ik(model, arm.n))
    for case in c.cases:
        res = ctl.run_case(arm, case, c, controllers, torch.as_tensor(home, dtype=torch.float64))
        d = res.to_dict()
        results[case.name] = {**d["controllers"], "path": d["path"]}
        if out is not None:
            from .plots import plot_case

            unstable = {k: m.get("reason") for k, m in d["controllers"].items() if m.get("unstable")}
            report["plots"].append(
                str(plot_case(case.name, res.plot_traces(), out / f"fig_{case.name}.png", unstable=unstable, reach=arm.reach()))
            )
    return results
