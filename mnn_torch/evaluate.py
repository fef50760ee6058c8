"""A checkpoint evaluated on its own sets: the point metrics of any arm, planar or URDF.

:func:`evaluate_checkpoint` rebuilds the checkpoint's training and test sets
(or loads them) and reports Table 1 of the paper (SSE / SSET) with the error
figures below, as one JSON-able dict. The paper's experiments (the E2 line,
the E3 control cases, the circle and tracking runs, the error map of the
planar arm) are the lab's: :mod:`mnn_torch.paper.evaluate` adds them to this
report under ``mnn eval``.

Definitions used in every report:

- SSE / SSET: the paper's J (section 3.1) on the training / test set, the
  network run over each sequence with its memory state reset per sequence
  (or carried, when the model was trained that way), exactly as in training.
  ``sset`` is on test paths inside the training region (interpolation),
  ``sset_outside`` on test paths in the band just beyond it
  (:class:`mnn_torch.data.regions.OutsideBand`, the paper's "out of the range of the
  learning set interval"), whichever ``data.test_region`` trained with; planar
  arms only (a URDF arm's box region has no outside reading: null there).
- joint RMS error: sqrt(mean over points and joints of (q_hat - q)^2), rad.
- position error: |x - f(q_hat)| per point, metres (the arm's fk).
- spatial arms (URDF): position error |p_d - p(q_hat)| (m); pose tasks also
  the orientation error, the rotation angle between R_d and R(q_hat)
  (degrees, from |R_d - R|_F, accurate at small angles);
  ``joint_limit_violations``: points whose q_hat has a joint outside its
  limits; ``limit_margin_rad``: each answer's smallest distance to a joint
  limit; with ``arm.criteria`` the criterion at the answers (and for
  manipulability the product and the smallest of J's singular values).
- |z| at the outputs: |g(q_hat; q0)| with the dataset's q0 for that point;
  z error: |g(q_hat; q0) - z| against the z the input asked for (half the
  test paths ask for z != 0, so |z| alone mixes request and error).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Optional

import numpy as np
import torch

from .checkpoint import CheckpointError, load_model
from .config import Config, config_from_dict, config_to_dict
from .data.build import build_datasets
from .data.store import Dataset, load_dataset
from .io import write_json
from .kinematics.arms import make_arm, same_arm
from .kinematics.base import Kinematics
from .nn.coding import coding_for
from .nn.loss import sse_loss

__all__ = ["stats", "stats_low", "point_metrics", "predict", "Evaluation", "evaluate_model", "evaluate_checkpoint"]


def stats(v: np.ndarray) -> dict:
    """median, 95th percentile and max of ``v`` (an inf value counts as the largest)."""
    # linear interpolation turns an inf neighbour into NaN: then the next value up
    p95 = np.percentile(v, 95, method="linear" if np.isfinite(v).all() else "higher")
    return {"median": float(np.median(v)), "p95": float(p95), "max": float(v.max())}


def stats_low(v: np.ndarray) -> dict:
    """median, 5th percentile and min (for figures where small is bad: a limit margin)."""
    p5 = np.percentile(v, 5, method="linear" if np.isfinite(v).all() else "lower")
    return {"median": float(np.median(v)), "p5": float(p5), "min": float(v.min())}


def _spatial_metrics(arm: Kinematics, inputs: np.ndarray, qh: torch.Tensor, q0t: torch.Tensor) -> tuple:
    """(position errors (K,), z at the answers (K, r), the URDF arm's further figures)."""
    extra: dict[str, Any] = {}
    errs = arm.task_errors(qh, torch.as_tensor(inputs[:, : arm.x_dim], dtype=torch.float64))
    pos = errs["position"].numpy()
    z = arm.constraint(qh, q0t).numpy()
    if "orientation" in errs:
        extra["orientation_error_deg"] = stats(np.degrees(errs["orientation"].numpy()))
    extra["joint_limit_violations"] = int((~arm.within_limits(qh)).sum())
    # the criterion phi at the answers, and each answer's smallest distance to a joint limit
    lo, hi = arm.joint_limits(qh.dtype)
    margin = torch.minimum(qh - lo, hi - qh).amin(-1).numpy()
    extra["limit_margin_rad"] = stats_low(margin)
    criteria = getattr(arm, "criteria", None)
    if criteria is not None:
        extra["criterion"] = {"names": [c for c, _ in criteria], "weights": [w for _, w in criteria],
                              **stats(arm.criterion(qh, q0t).numpy())}
        if any(c == "manipulability" for c, _ in criteria):
            sv = torch.linalg.svdvals(arm.jacobian(qh))
            extra["manipulability"] = stats_low(sv.prod(-1).numpy())
            extra["smallest_singular_value"] = stats_low(sv[..., -1].numpy())
    return pos, z, extra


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
        pos, z, extra = _spatial_metrics(arm, inputs, qh, q0t)
    z_err = np.abs(z - inputs[:, xd:]).max(1)
    err = q_hat - targets
    return {**extra,
        "points": int(len(targets)),
        "sse": float(sse_loss(qh, torch.as_tensor(targets, dtype=torch.float64))),
        "joint_rms_rad": float(np.sqrt((err**2).mean())),
        "joint_max_rad": float(np.abs(err).max()),
        "position_error_m": stats(pos),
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
        from .runtime.query import network_pass

        arm = make_arm(cfg.arm)
        xz = torch.as_tensor(ds.inputs, dtype=torch.float64)
        u, base = coding.encode(arm, xz[:, : arm.x_dim], xz[:, arm.x_dim :], torch.as_tensor(ds.q0, dtype=torch.float64))
        return coding.decode(network_pass(model, u), base).numpy()
    u, _, _ = ds.padded(dtype=p.dtype, device=p.device, single_sequence=cfg.model.carry_state)
    out, _ = model(u)
    return ds.unpad(out.double(), single_sequence=cfg.model.carry_state)


def _check_dataset(ds: Dataset, trained_on: dict, want_arm: dict) -> None:
    """CheckpointError when ``ds`` belongs to another arm, or to another q0 reading or home."""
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
        _check_dataset(ds, trained_on, want_arm)
    if data_dir is None and train_ds.meta.get("data_hash") != trained_on.get("data_hash"):
        raise CheckpointError("rebuilt datasets differ from the ones the checkpoint was trained on")
    return train_ds, test_ds


def _test_set(cfg: Config, region: str) -> Dataset:
    """The test split of ``cfg`` laid out ``inside`` the training region or in
    the band ``outside`` it (``data.test_region``; deterministic, cached)."""
    d = config_to_dict(cfg)
    d["data"]["test_region"] = region
    return build_datasets(config_from_dict(d))[1]


def _report(ckpt, cfg: Config, info: dict, arm: Kinematics, tr: dict, te: dict, to: dict, slots: dict) -> dict:
    """The report of the train (``tr``), test (``te``) and outside (``to``) metrics, ``slots`` after ``task``."""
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
        **slots,
    }
    for key in ("orientation_error_deg", "joint_limit_violations", "limit_margin_rad", "criterion", "manipulability",
                "smallest_singular_value"):
        if key in te:
            report[key] = te[key]
    if "joint_limit_violations" in tr:
        report["joint_limit_violations_train"] = tr["joint_limit_violations"]
    return report


@dataclass
class Evaluation:
    """One checkpoint evaluated: what :func:`evaluate_model` read and the report it made."""

    model: torch.nn.Module
    info: dict
    cfg: Config
    arm: Kinematics
    train_ds: Dataset
    test_ds: Dataset  # the test paths inside the training region
    report: dict


def evaluate_model(model, info: dict, cfg: Config, ckpt: str | Path, data_dir: Optional[str | Path] = None,
                   slots: Optional[dict] = None) -> Evaluation:
    """The point metrics of a loaded checkpoint (``load_model``'s model, info and cfg) on its
    training set, its test set inside the training region and (planar arms) the band outside it.

    data_dir: a folder with train.npz / test.npz (default: rebuilt from ``cfg``). slots:
    entries placed in the report after ``task``, before the URDF arms' figures (the lab's
    ``tracking``, ``skipped`` and ``plots``, which its experiments fill)."""
    arm = make_arm(cfg.arm)
    train_ds, test_ds = _datasets_for(cfg, info, Path(data_dir) if data_dir else None)
    sets = {test_ds.meta.get("test_region", "inside"): test_ds}
    # the outside band is a widened sector: planar arms only (a URDF arm's
    # box region has no outside reading yet)
    for region in ("inside", "outside") if arm.task == "planar" else ():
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
    report = _report(ckpt, cfg, info, arm, tr, te, to, dict(slots or {}))
    return Evaluation(model, info, cfg, arm, train_ds, test_ds, report)


def evaluate_checkpoint(ckpt: str | Path, out_dir: Optional[str | Path] = None, device: str = "cpu",
                        data_dir: Optional[str | Path] = None) -> dict:
    """The point metrics of a checkpoint on its own sets (:func:`evaluate_model`), as one
    JSON-able dict; written to ``out_dir/eval.json`` when ``out_dir`` is given."""
    model, info, cfg = load_model(ckpt, device=device)
    report = evaluate_model(model, info, cfg, ckpt, data_dir).report
    if out_dir is not None:
        Path(out_dir).mkdir(parents=True, exist_ok=True)
        write_json(Path(out_dir) / "eval.json", report)
    return report
