"""The run folder of a training run (:func:`mnn_torch.train.trainer.train`): what it
writes there and what a resume reads back.

    metrics.csv    one row per iteration: iteration, sse, sset, eta, evals, wall_s,
                   accepted_without_10 (Goldstein: steps so far accepted although
                   condition (10) failed, at the bracket's upper end or the cap)
    last.ckpt      every ``checkpoint_every`` iterations and at the end
    best.ckpt      the lowest training SSE among the checkpoint times and the end
    sse.png        SSE vs iteration, log scale, as in the paper
    summary.json   sse, sset, iterations, evaluations, wall_s, stopped_because,
                   goldstein {accepted_without_10, accepted_at_upper_bound, accepted_at_cap}, ...

A training checkpoint holds the weights, the optimizer state, the RNG and the
:class:`Counters`; its info is :func:`checkpoint_info`, and
:func:`read_train_checkpoint` reads one back for a resume of the same
arm/data/model. The metrics rows after the checkpoint are then discarded
(:func:`read_metrics`, :func:`write_metrics`).

The trainer appends the metrics rows itself (the one file opened for append);
everything else here goes through :mod:`mnn_torch.io`.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Optional

import torch

from ..checkpoint import Checkpoint, CheckpointError, load_checkpoint
from ..config import Config, config_from_dict, config_to_dict
from ..data.store import Dataset
from ..io import TEMP_GLOB, atomic_write
from .distributed import Comm, fetch_for_all
from .optim import Goldstein

if TYPE_CHECKING:
    from ..nn.model import MNN, StaticMLP

__all__ = ["TrainError", "Counters", "METRIC_FIELDS", "read_train_checkpoint", "checkpoint_info", "run_summary",
           "read_metrics", "write_metrics", "plot_metrics", "remove_stale_temps", "last_eta", "goldstein_counts"]

METRIC_FIELDS = ["iteration", "sse", "sset", "eta", "evals", "wall_s", "accepted_without_10"]
#: Columns every kept row must have (accepted_without_10 is blank for other optimizers).
_REQUIRED_FIELDS = METRIC_FIELDS[:6]


class TrainError(RuntimeError):
    """Training could not start or continue (bad resume file, device, ...)."""


@dataclass
class Counters:
    """The bookkeeping a checkpoint carries besides weights, optimizer state and RNG."""

    iteration: int = 0
    evaluations: int = 0
    best_sse: float = math.inf
    best_iter: int = -1
    stale: int = 0  # iterations since the last relative SSE gain of 1e-9 (patience)
    best_saved: float = math.inf  # training SSE held by best.ckpt
    wall_before: float = 0.0  # wall time of the run before this process resumed it

    @classmethod
    def from_info(cls, info: dict) -> "Counters":
        """The counters of a checkpoint's info (KeyError, ValueError, TypeError where it holds none)."""
        return cls(
            iteration=int(info["iteration"]),
            evaluations=int(info["evaluations"]),
            best_sse=float(info["best_sse"]),
            best_iter=int(info["best_iter"]),
            stale=int(info["stale"]),
            best_saved=float(info.get("best_saved_sse", math.inf)),
            wall_before=float(info["wall_s"]),
        )


# ------------------------------------------------------------- checkpoints
def read_train_checkpoint(path: str | Path, cfg: Config, device: torch.device, comm: Comm) -> Checkpoint:
    """The training checkpoint at ``path`` (rank 0's file, on every rank), checked to be
    one made with ``cfg``'s arm, data and model sections; TrainError otherwise."""
    local = fetch_for_all(Path(path), comm)
    try:
        ck = load_checkpoint(local, map_location=device)
    except CheckpointError as e:
        raise TrainError(str(e).replace(str(local), str(path))) from None
    finally:
        if local != Path(path):
            local.unlink()
    info = ck.info
    if info.get("kind") != "train":
        raise TrainError(f"{path}: not a training checkpoint")
    try:
        saved_cfg = config_to_dict(config_from_dict(info["config"]))
    except (KeyError, ValueError):
        raise TrainError(f"{path}: checkpoint holds no valid config; cannot resume") from None
    mine = config_to_dict(cfg)
    for section in ("arm", "data", "model"):
        if saved_cfg[section] != mine[section]:
            raise TrainError(f"{path}: checkpoint was made with a different '{section}' config; cannot resume")
    return ck


def checkpoint_info(cfg: Config, model: MNN | StaticMLP, train_ds: Dataset, test_ds: Dataset, c: Counters,
                    sse: float, sset: float, stopped: Optional[str], wall: float) -> dict:
    """The info of a training checkpoint (what :func:`read_train_checkpoint` and a resume read)."""
    return {
        "kind": "train",
        "config": config_to_dict(cfg),
        "model_config": model.config(),
        "dataset": {"train": train_ds.meta, "test": test_ds.meta},
        "iteration": c.iteration,
        "evaluations": c.evaluations,
        "sse": sse,
        "sset": sset,
        "best_sse": c.best_sse,
        "best_iter": c.best_iter,
        "stale": c.stale,
        "best_saved_sse": c.best_saved,
        "wall_s": wall,
        "stopped_because": stopped,
        "torch": torch.__version__,
    }


def run_summary(cfg: Config, model: MNN | StaticMLP, optimizer: torch.optim.Optimizer, train_ds: Dataset,
                test_ds: Dataset, c: Counters, sse: float, sset: float, stopped: str, wall: float, ranks: int) -> dict:
    """summary.json of a run that stopped because of ``stopped`` after ``wall`` seconds on ``ranks`` ranks."""
    t = cfg.train
    return {
        "name": cfg.name,
        "sse": sse,
        "sset": sset,
        "best_sse": min(c.best_sse, sse),
        "iterations": c.iteration,
        "evaluations": c.evaluations,
        "wall_s": round(wall, 3),
        "stopped_because": stopped,
        "optimizer": t.optimizer,
        "direction": t.goldstein.direction if t.optimizer == "goldstein" else None,
        "goldstein": goldstein_counts(optimizer) or None,
        "model": model.config(),
        "n_train": len(train_ds),
        "n_test": len(test_ds),
        "parameters": sum(p.numel() for p in model.parameters()),
        "ranks": ranks,
    }


def remove_stale_temps(out: Path) -> None:
    """Temp files of a save that a kill -9 interrupted (atomic_write's names)."""
    for tmp_file in out.glob(TEMP_GLOB):
        try:
            tmp_file.unlink()
        except OSError:
            pass


# ----------------------------------------------------------------- metrics
def read_metrics(path: Path, upto: int) -> list:
    """Complete rows with iteration <= upto. A row cut short by a crash (kill -9
    mid-write) or any other unparsable row is dropped, not kept or fatal."""
    if not path.exists():
        return []
    rows = []
    with open(path, newline="") as f:
        for r in csv.DictReader(f):
            if any(not r.get(k) for k in _REQUIRED_FIELDS):
                continue
            try:
                k = int(r["iteration"])
            except ValueError:
                continue
            if k <= upto:
                rows.append(r)
    return rows


def write_metrics(path: Path, rows: list) -> None:
    """metrics.csv with the header and ``rows`` (dicts of :data:`METRIC_FIELDS`), written whole."""
    def write(f):
        w = csv.DictWriter(f, fieldnames=METRIC_FIELDS)
        w.writeheader()
        for r in rows:
            w.writerow({k: r.get(k) or "" for k in METRIC_FIELDS})

    atomic_write(path, write, mode="w")


def plot_metrics(metrics_path: Path, upto: int, png: Path, cfg: Config) -> None:
    """sse.png: the training (and test) SSE of the metrics rows up to iteration ``upto``."""
    from .curve import plot_sse, run_title

    rows = read_metrics(metrics_path, upto)
    if rows:
        plot_sse(
            [int(r["iteration"]) for r in rows],
            [float(r["sse"]) for r in rows],
            png,
            sset=[float(r["sset"]) for r in rows],
            title=run_title(cfg.name, cfg.arm.lengths),
        )


def last_eta(optimizer) -> float:
    """The step of the last iteration: Goldstein's eta, L-BFGS's t, else the learning rate."""
    if isinstance(optimizer, Goldstein):
        st = optimizer.state[optimizer.param_groups[0]["params"][0]]
        return float(st.get("eta", float("nan")))
    if isinstance(optimizer, torch.optim.LBFGS):
        st = optimizer.state[optimizer.param_groups[0]["params"][0]]
        return float(st.get("t", float("nan")))
    return float(optimizer.param_groups[0]["lr"])


def goldstein_counts(optimizer) -> dict:
    """Accepted steps where condition (10) failed, over the whole run (resumes included)."""
    if not isinstance(optimizer, Goldstein):
        return {}
    st = optimizer.state[optimizer.param_groups[0]["params"][0]]
    return {k: int(st.get(k, 0)) for k in ("accepted_without_10", "accepted_at_upper_bound", "accepted_at_cap")}
