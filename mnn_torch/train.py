"""The trainer: full-batch minimisation of the paper's SSE (section 3.1).

    J = 1/NBC(N) sum_s 1/2 sum_k (y_s(k) - y_s^d(k))^2                  (Table 1 "SSE")

over all training sequences at once (padded, masked), with the Goldstein step
(paper, default), L-BFGS or Adam. Writes into the run folder:

    metrics.csv    one row per iteration: iteration, sse, sset, eta, evals, wall_s
    last.ckpt      every ``checkpoint_every`` iterations and at the end
    best.ckpt      the lowest training SSE among the checkpoint times and the end
    sse.png        SSE vs iteration, log scale, as in the paper
    summary.json   sse, sset, iterations, evaluations, wall_s, stopped_because, ...

A run resumed from ``last.ckpt`` continues bit for bit: the weights, the
optimizer state, the RNG, the counters and the patience bookkeeping are all in
the checkpoint, and the metrics rows after the checkpoint are discarded.
"""

from __future__ import annotations

import csv
import json
import math
import signal
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Optional

import numpy as np
import torch

from .checkpoint import Checkpoint, CheckpointError, atomic_write, load_checkpoint, save_checkpoint
from .config import Config, ConfigError, config_from_dict, config_to_dict
from .data import Dataset
from .kinematics import make_arm
from .model import adjoint_gradients, build_model, sse_loss
from .optim import Goldstein

__all__ = ["TrainError", "TrainResult", "make_model", "train", "dataset_tensors", "evaluate_sse"]

DTYPES = {"float32": torch.float32, "float64": torch.float64}
METRIC_FIELDS = ["iteration", "sse", "sset", "eta", "evals", "wall_s"]


class TrainError(RuntimeError):
    """Training could not start or continue (bad resume file, device, ...)."""


@dataclass
class TrainResult:
    summary: dict
    model: torch.nn.Module
    out_dir: Path


def make_model(cfg: Config, n_in: int, n_out: Optional[int] = None) -> torch.nn.Module:
    """The network of ``cfg.model``: inputs (x, z), outputs q.

    n_in = x_dim + r (planar and position: n; pose: n + 3), n_out = n
    (default ``n_in``, the planar and position case)."""
    m = cfg.model
    n_out = n_in if n_out is None else n_out
    if m.kind == "mnn":
        return build_model(
            "mnn",
            n_in=n_in,
            hidden=list(m.hidden),
            n_out=n_out,
            memory_delay=m.memory_delay,
            direct_input=m.direct_input,
            init_range=m.init_range,
        )
    return build_model("mlp", n_in=n_in, hidden=list(m.hidden), n_out=n_out, init_range=m.init_range)


def set_normalization(model: torch.nn.Module, ds: Dataset) -> None:
    """Inputs and targets scaled to zero mean, unit std (a constant column keeps std 1)."""
    def stats(a):
        with np.errstate(over="ignore", invalid="ignore"):  # overflow is reported by set_normalization
            mean = a.mean(0)
            std = a.std(0)
        std = np.where(std > 1e-12, std, 1.0)
        return torch.as_tensor(mean), torch.as_tensor(std)

    im, is_ = stats(ds.inputs)
    om, os_ = stats(ds.targets)
    model.set_normalization(im, is_, om, os_)


def dataset_tensors(ds: Dataset, cfg: Config, dtype, device):
    return ds.padded(dtype=dtype, device=device, single_sequence=cfg.model.carry_state)


@torch.no_grad()
def evaluate_sse(model, u, y, mask) -> float:
    out, _ = model(u)
    return float(sse_loss(out, y, mask))


def _make_optimizer(cfg: Config, params):
    t = cfg.train
    if t.optimizer == "goldstein":
        return Goldstein(
            params,
            eta_init=t.eta_init,
            eta_min=t.eta_min,
            eta_max=t.eta_max,
            xi1=t.xi1,
            xi2=t.xi2,
            max_evals=t.max_evals,
            direction=t.direction,
            history_size=t.history_size,
        )
    if t.optimizer == "lbfgs":
        # one L-BFGS iteration per trainer iteration, so iterations compare.
        return torch.optim.LBFGS(
            params, lr=1.0, max_iter=1, history_size=t.history_size, line_search_fn="strong_wolfe",
            tolerance_grad=0.0, tolerance_change=0.0,
        )
    return torch.optim.Adam(params, lr=t.lr)


def _resolve_device(name: str) -> torch.device:
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise TrainError(f"device {name!r} requested but CUDA is not available (use --device cpu)")
    return torch.device(name)


def train(
    cfg: Config,
    train_ds: Dataset,
    test_ds: Dataset,
    out_dir: str | Path,
    resume: Optional[str | Path] = None,
    progress: Optional[Callable[[int, int, float], None]] = None,
    make_plot: bool = True,
) -> TrainResult:
    """Train ``cfg.model`` on ``train_ds``; see the module docstring for the outputs.

    ``progress(iteration, max_iter, sse)`` is called after each iteration.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t = cfg.train
    dtype = DTYPES[t.dtype]
    device = _resolve_device(t.device)
    n = train_ds.targets.shape[1]
    n_in = train_ds.inputs.shape[1]
    if cfg.arm.urdf is None:
        if len(cfg.arm.lengths) != n or train_ds.meta.get("arm", {}).get("lengths") != list(cfg.arm.lengths):
            raise TrainError("the dataset was built for another arm than the config's arm.lengths")
    else:
        arm = make_arm(cfg.arm)
        if train_ds.meta.get("arm") != arm.to_dict() or n != arm.n or n_in != arm.x_dim + arm.r:
            raise TrainError("the dataset was built for another arm than the config's arm (urdf, tip_link, task, weights)")

    torch.manual_seed(t.seed)
    # cast first, so the normalisation statistics are stored in the training
    # dtype (not rounded to float32 and overflowing above 3e38).
    model = make_model(cfg, n_in, n).to(device=device, dtype=dtype)
    try:
        set_normalization(model, train_ds)
    except ValueError:
        raise TrainError("the dataset's inputs or targets are too large to normalise (non-finite mean or std)") from None
    optimizer = _make_optimizer(cfg, model.parameters())
    start_iter = 0
    evaluations = 0
    best_sse = math.inf
    best_iter = -1
    stale = 0
    best_saved = math.inf  # training SSE held by best.ckpt
    wall_before = 0.0
    if resume is not None:
        try:
            ck = load_checkpoint(resume, map_location=device)
        except CheckpointError as e:
            raise TrainError(str(e)) from None
        info = ck.info
        if info.get("kind") != "train":
            raise TrainError(f"{resume}: not a training checkpoint")
        try:
            saved_cfg = config_to_dict(config_from_dict(info["config"]))
        except (KeyError, ValueError):
            raise TrainError(f"{resume}: checkpoint holds no valid config; cannot resume") from None
        mine = config_to_dict(cfg)
        for section in ("arm", "data", "model"):
            if saved_cfg[section] != mine[section]:
                raise TrainError(f"{resume}: checkpoint was made with a different '{section}' config; cannot resume")
        try:
            model.load_state_dict(ck.model)
            if ck.optimizer is not None:
                optimizer.load_state_dict(ck.optimizer)
            if ck.rng is not None:
                torch.set_rng_state(ck.rng)
            start_iter = int(info["iteration"])
            evaluations = int(info["evaluations"])
            best_sse = float(info["best_sse"])
            best_iter = int(info["best_iter"])
            stale = int(info["stale"])
            best_saved = float(info.get("best_saved_sse", math.inf))
            wall_before = float(info["wall_s"])
        except (RuntimeError, KeyError, ValueError, TypeError, IndexError) as e:
            raise TrainError(f"{resume}: checkpoint does not match the model/optimizer ({e.__class__.__name__})") from None

    u, y, mask = dataset_tensors(train_ds, cfg, dtype, device)
    ut, yt, maskt = dataset_tensors(test_ds, cfg, dtype, device)
    params = [p for p in model.parameters()]
    names = [name for name, _ in model.named_parameters()]
    counter = {"evals": 0}

    def closure():
        counter["evals"] += 1
        optimizer.zero_grad(set_to_none=False)
        if t.gradient == "adjoint":
            loss, grads = adjoint_gradients(model, u, y, mask)
            for name, p in zip(names, params):
                p.grad = grads[name].to(p)
            return loss
        out_, _ = model(u)
        loss = sse_loss(out_, y, mask)
        loss.backward()
        return loss

    # Checked before the metrics file is opened and the SIGINT handler is
    # installed, so a failure here leaves neither behind.
    sse = evaluate_sse(model, u, y, mask)
    sset = evaluate_sse(model, ut, yt, maskt)
    if not math.isfinite(sse):
        raise TrainError("the initial SSE is not finite (check the dataset)")

    metrics_path = out / "metrics.csv"
    rows = _read_metrics(metrics_path, start_iter) if resume is not None else []
    _write_metrics(metrics_path, rows)
    mf = open(metrics_path, "a", newline="")
    writer = csv.writer(mf)

    def info_dict(iteration: int, sse: float, sset: float, stopped: Optional[str], wall: float) -> dict:
        return {
            "kind": "train",
            "config": config_to_dict(cfg),
            "model_config": model.config(),
            "dataset": {"train": train_ds.meta, "test": test_ds.meta},
            "iteration": iteration,
            "evaluations": evaluations,
            "sse": sse,
            "sset": sset,
            "best_sse": best_sse,
            "best_iter": best_iter,
            "stale": stale,
            "best_saved_sse": best_saved,
            "wall_s": wall,
            "stopped_because": stopped,
            "torch": torch.__version__,
        }

    def save(name: str, iteration: int, sse: float, sset: float, stopped=None, wall=0.0):
        save_checkpoint(
            out / name,
            Checkpoint(
                info=info_dict(iteration, sse, sset, stopped, wall),
                model=model.state_dict(),
                optimizer=optimizer.state_dict(),
                rng=torch.get_rng_state(),
            ),
        )

    # Ctrl-C or SIGTERM: finish the current iteration, save, exit cleanly.
    interrupted = {"flag": False}
    old_handlers = {}
    for sig in (signal.SIGINT, signal.SIGTERM):
        try:
            old_handlers[sig] = signal.signal(sig, lambda *a: interrupted.__setitem__("flag", True))
        except ValueError:  # not the main thread
            pass
    # temp files of a save that a kill -9 interrupted
    for tmp_file in out.glob(".*.tmp"):  # atomic_write's temp names
        try:
            tmp_file.unlink()
        except OSError:
            pass

    t0 = time.perf_counter()
    it = start_iter
    if resume is None:
        save("last.ckpt", 0, sse, sset, wall=0.0)
    stopped = None
    last_good = model.state_dict()
    last_good = {k: v.clone() for k, v in last_good.items()}
    try:
        while True:
            if it >= t.max_iter:
                stopped = "max_iter"
                break
            if t.target_sse is not None and sse <= t.target_sse:
                stopped = "target_sse"
                break
            if stale >= t.patience:
                stopped = "patience"
                break
            if t.time_limit_s is not None and wall_before + time.perf_counter() - t0 >= t.time_limit_s:
                stopped = "time_limit"
                break
            if interrupted["flag"]:
                stopped = "interrupted"
                break
            counter["evals"] = 0
            optimizer.step(closure)
            evaluations += counter["evals"]
            it += 1
            new_sse = evaluate_sse(model, u, y, mask)
            if not math.isfinite(new_sse) or not all(torch.isfinite(p).all() for p in params):
                model.load_state_dict(last_good)
                stopped = "non_finite"
                it -= 1
                break
            sset = evaluate_sse(model, ut, yt, maskt)
            if new_sse < best_sse * (1 - 1e-9):
                best_sse, best_iter, stale = new_sse, it, 0
            else:
                stale += 1
            sse = new_sse
            last_good = {k: v.detach().clone() for k, v in model.state_dict().items()}
            eta = _last_eta(optimizer)
            wall = wall_before + time.perf_counter() - t0
            writer.writerow([it, repr(sse), repr(sset), repr(eta), counter["evals"], f"{wall:.4f}"])
            if progress is not None:
                progress(it, t.max_iter, sse)
            if it % t.checkpoint_every == 0:
                mf.flush()
                if sse < best_saved:
                    best_saved = sse
                    save("best.ckpt", it, sse, sset, wall=wall)
                save("last.ckpt", it, sse, sset, wall=wall)
    finally:
        mf.close()
        for sig, handler in old_handlers.items():
            signal.signal(sig, handler)

    wall = wall_before + time.perf_counter() - t0
    best_path = out / "best.ckpt"
    if sse < best_saved or not best_path.exists():
        best_saved = sse
        save("best.ckpt", it, sse, sset, stopped, wall)
    if stopped != "non_finite":
        # after a NaN/Inf the optimizer state is spoilt: the last good
        # checkpoint on disk stays as it is.
        save("last.ckpt", it, sse, sset, stopped, wall)
    summary = {
        "name": cfg.name,
        "sse": sse,
        "sset": sset,
        "best_sse": min(best_sse, sse),
        "iterations": it,
        "evaluations": evaluations,
        "wall_s": round(wall, 3),
        "stopped_because": stopped,
        "optimizer": cfg.train.optimizer,
        "direction": cfg.train.direction if cfg.train.optimizer == "goldstein" else None,
        "model": model.config(),
        "n_train": len(train_ds),
        "n_test": len(test_ds),
        "parameters": sum(p.numel() for p in params),
    }
    _atomic_json(out / "summary.json", summary)
    if make_plot:
        from .plots import plot_sse

        rows = _read_metrics(metrics_path, it)
        if rows:
            plot_sse(
                [int(r["iteration"]) for r in rows],
                [float(r["sse"]) for r in rows],
                out / "sse.png",
            )
    return TrainResult(summary=summary, model=model, out_dir=out)


def _last_eta(optimizer) -> float:
    if isinstance(optimizer, Goldstein):
        st = optimizer.state[optimizer.param_groups[0]["params"][0]]
        return float(st.get("eta", float("nan")))
    if isinstance(optimizer, torch.optim.LBFGS):
        st = optimizer.state[optimizer.param_groups[0]["params"][0]]
        return float(st.get("t", float("nan")))
    return float(optimizer.param_groups[0]["lr"])


def _read_metrics(path: Path, upto: int) -> list:
    """Complete rows with iteration <= upto. A row cut short by a crash (kill -9
    mid-write) or any other unparsable row is dropped, not kept or fatal."""
    if not path.exists():
        return []
    rows = []
    with open(path, newline="") as f:
        for r in csv.DictReader(f):
            if any(not r.get(k) for k in METRIC_FIELDS):
                continue
            try:
                k = int(r["iteration"])
            except ValueError:
                continue
            if k <= upto:
                rows.append(r)
    return rows


def _write_metrics(path: Path, rows: list) -> None:
    def write(f):
        w = csv.DictWriter(f, fieldnames=METRIC_FIELDS)
        w.writeheader()
        for r in rows:
            w.writerow({k: r[k] for k in METRIC_FIELDS})

    atomic_write(path, write, mode="w")


def _atomic_json(path: Path, obj: dict) -> None:
    atomic_write(path, lambda f: f.write(json.dumps(obj, indent=2, sort_keys=True)), mode="w")


def load_model(ckpt_path: str | Path, device: str = "cpu", dtype: str | None = None):
    """Rebuild the trained network from a checkpoint alone. Returns (model, info, cfg)."""
    if dtype is not None and dtype not in DTYPES:
        raise ValueError(f"dtype must be one of {', '.join(DTYPES)}, got {dtype!r}")
    ck = load_checkpoint(ckpt_path, map_location=device)
    info = ck.info
    try:
        cfg = config_from_dict(info["config"])
    except ConfigError as e:  # e.g. the URDF it names has moved: say so
        raise CheckpointError(f"{ckpt_path}: the checkpoint's config is not usable here: {e}") from None
    except (KeyError, TypeError, ValueError) as e:
        raise CheckpointError(f"{ckpt_path}: checkpoint does not describe a valid model ({e.__class__.__name__})") from None
    try:
        mc = dict(info["model_config"])
        dt = DTYPES[dtype] if dtype else next(iter(ck.model.values())).dtype
        # cast before loading: load_state_dict copies into the existing
        # (float32) parameters, which would round float64 weights.
        model = build_model(**mc).to(device=device, dtype=dt)
        model.load_state_dict(ck.model)
    except (KeyError, TypeError, ValueError, RuntimeError, StopIteration) as e:
        raise CheckpointError(f"{ckpt_path}: checkpoint does not describe a valid model ({e.__class__.__name__})") from None
    model.eval()
    return model, info, cfg
