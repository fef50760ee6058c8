"""The trainer: full-batch minimisation of the paper's SSE (section 3.1).

    J = 1/NBC(N) sum_s 1/2 sum_k (y_s(k) - y_s^d(k))^2                  (Table 1 "SSE")

over all training sequences at once (padded, masked), with the Goldstein step
(paper, default), L-BFGS or Adam; Adam also on minibatches
(``train.adam.batch_points``: an iteration is then
``train.adam.epochs_per_iteration`` epochs, default one) with a constant or
cosine learning rate (``train.adam.lr_schedule``). Writes metrics.csv,
last.ckpt, best.ckpt, sse.png and summary.json into the run folder
(:mod:`mnn_torch.train.run_folder`).

A run resumed from ``last.ckpt`` continues bit for bit: the weights, the
optimizer state, the RNG, the counters and the patience bookkeeping are all in
the checkpoint, and the metrics rows after the checkpoint are discarded.

Data-parallel (``comm`` from :mod:`mnn_torch.train.distributed`): each rank holds a
block of whole sequences, every loss/gradient evaluation is summed over the
ranks, every rank takes the same step, and rank 0 alone writes the files
above. A checkpoint does not depend on the number of ranks.

The parts of a run, in order: :class:`_Trainer` (setup, and resume from a
checkpoint), :meth:`_Trainer.stop_reason` (the stop criteria, checked before
each iteration), :meth:`_Trainer.iterate` (one optimizer step and its
bookkeeping), :meth:`_Trainer.save` and :meth:`_Trainer.finish` (checkpoints,
summary.json); :func:`train` strings them together with the metrics file and
the plot.
"""

from __future__ import annotations

import contextlib
import csv
import math
import signal
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Callable, Optional, TextIO, cast

import numpy as np
import torch

from ..checkpoint import Checkpoint, save_checkpoint
from ..config import Config
from ..data.store import Dataset
from ..kinematics.arms import make_arm, same_arm
from ..io import write_json
from .distributed import SINGLE, Comm, shard_dataset
from ..nn.adjoint import adjoint_gradients
from ..nn.loss import heads_loss, sse_loss
from ..nn.model import DTYPES, model_for_config
from ..nn.coding import coding_for
from ..nn.seeded import is_seeded
from .optim import Goldstein
from .run_folder import (Counters, TrainError, checkpoint_info, goldstein_counts, last_eta, plot_metrics,
                         read_metrics, read_train_checkpoint, remove_stale_temps, run_summary, write_metrics)

if TYPE_CHECKING:
    from ..nn.model import MNN, StaticMLP

__all__ = ["TrainError", "TrainResult", "train", "evaluate_sse"]

#: A network with several heads (``model.heads``) trains on :func:`mnn_torch.nn.loss.heads_loss`:
#: the relaxed part starts at HEADS_RELAX and falls to 0 by HEADS_RELAX_UNTIL of the run (a
#: fixed relaxation pulls the losing heads, and the shared layers, towards every target);
#: the gate's cross-entropy weighs HEADS_GATE_WEIGHT per point.
HEADS_RELAX = 0.01
HEADS_RELAX_UNTIL = 0.5
HEADS_GATE_WEIGHT = 1e-5


@dataclass
class TrainResult:
    summary: dict
    model: torch.nn.Module
    out_dir: Path


def set_normalization(model: MNN | StaticMLP, ds: Dataset) -> None:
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


@torch.no_grad()
def task_space_weights(arm, q: torch.Tensor, length: float, null_weight: float = 1.0) -> torch.Tensor:
    """W(q) (..., n, n) of the task-space loss at the targets q (..., n):
    |W dq|^2 = |J_p dq|^2 / length^2 + |J_w dq|^2 + null_weight |N_o^T dq|^2.

    J_p: the position rows of the task Jacobian (metres per radian; divided by
    ``length``, metres that weigh as one radian of orientation), J_w: the
    orientation rows of a pose task, N_o: an orthonormal basis of the null
    space (QR of the arm's N), the self-motion the task rows do not see. So the
    loss weighs a joint error by what it does to the tip, and the network
    spends its accuracy where the IK is measured (position, orientation),
    keeping the posture along the self-motion at the radian scale of the joint
    loss times ``null_weight``. Non-finite q (none in a dataset) give W = 0."""
    ok = torch.isfinite(q).all(-1)
    qq = torch.where(ok[..., None], q, torch.zeros_like(q)).to(torch.float64)
    J = arm.jacobian(qq)
    p = min(arm.m, 3)
    rows = [J[..., :p, :] / length, J[..., p:, :]]
    if arm.r:
        Q = torch.linalg.qr(arm.null_space(qq))[0]
        rows.append(math.sqrt(null_weight) * Q.transpose(-1, -2))
    W = torch.cat(rows, -2)
    return torch.where(ok[..., None, None], W, torch.zeros_like(W)).to(q.dtype)


def training_loss(out: torch.Tensor, y: torch.Tensor, mask: Optional[torch.Tensor], w: Optional[torch.Tensor],
                  robust: Optional[float] = None) -> torch.Tensor:
    """:func:`sse_loss` of out vs y, or with ``w`` (..., n, n) of W (out - y) (``train.loss: task``);
    ``robust`` is ``train.loss_robust`` (None: the squares)."""
    if w is None:
        return sse_loss(out, y, mask, robust)
    d = (w @ (out - y).unsqueeze(-1)).squeeze(-1)
    return sse_loss(d, torch.zeros_like(d), mask, robust)


@torch.no_grad()
def evaluate_sse(model, u, y, mask, w: Optional[torch.Tensor] = None) -> float:
    """The training loss of ``model`` on padded tensors; 0.0 for no sequences (``u`` None)."""
    if u is None:
        return 0.0
    out, _ = model(u)
    return float(training_loss(out, y, mask, w))


def _make_optimizer(cfg: Config, params):
    t = cfg.train
    if t.optimizer == "goldstein":
        g = t.goldstein
        return Goldstein(
            params,
            eta_init=g.eta_init,
            eta_min=g.eta_min,
            eta_max=g.eta_max,
            xi1=g.xi1,
            xi2=g.xi2,
            max_evals=g.max_evals,
            direction=g.direction,
            history_size=t.lbfgs.history_size,
        )
    if t.optimizer == "lbfgs":
        # one L-BFGS iteration per trainer iteration, so iterations compare.
        return torch.optim.LBFGS(
            params, lr=1.0, max_iter=1, history_size=t.lbfgs.history_size, line_search_fn="strong_wolfe",
            tolerance_grad=0.0, tolerance_change=0.0,
        )
    # The fused kernel (one pass over each parameter instead of some ten
    # elementwise kernels) is the same update; measured 2.74 -> 2.35 ms per
    # minibatch step of the Panda pose preset on 2 threads. torch < 2.4 has
    # no fused CPU Adam: the loop then.
    try:
        return torch.optim.Adam(params, lr=t.adam.lr, fused=True)
    except (RuntimeError, TypeError, ValueError):
        return torch.optim.Adam(params, lr=t.adam.lr)


def _resolve_device(name: str) -> torch.device:
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise TrainError(f"device {name!r} requested but CUDA is not available (use --device cpu)")
    return torch.device(name)


class _Trainer:
    """One training run: the model, its optimizer, the data tensors and the counters."""

    def __init__(self, cfg: Config, train_ds: Dataset, test_ds: Dataset, out: Path, comm: Comm = SINGLE) -> None:
        t = cfg.train
        self.cfg, self.train_ds, self.test_ds, self.out, self.comm = cfg, train_ds, test_ds, out, comm
        self.writer = comm.rank == 0  # rank 0 alone writes files
        self.dtype = DTYPES[t.dtype]
        self.device = _resolve_device(t.device)
        self.absolute = None  # seeded sets: the (train, test) sets before the coding
        n = train_ds.targets.shape[1]
        n_in = train_ds.inputs.shape[1]
        if cfg.arm.urdf is None:
            lengths = cast("list[float]", cfg.arm.lengths)  # a planar arm's (ArmConfig.check)
            if len(lengths) != n or train_ds.meta.get("arm", {}).get("lengths") != list(lengths):
                raise TrainError("the dataset was built for another arm than the config's arm.lengths")
        else:
            arm = make_arm(cfg.arm)
            if not same_arm(train_ds.meta.get("arm"), arm.to_dict()) or n != arm.n or n_in != arm.x_dim + arm.r:
                raise TrainError("the dataset was built for another arm than the config's arm (urdf, tip_link, task, weights)")
            if is_seeded(train_ds.meta.get("region")) != (cfg.data.region.kind == "seeded"):
                raise TrainError("the dataset's region kind (seeded or not) is not the config's data.region.kind")
        coding = coding_for(cfg)
        if coding.takes_seed:
            # the network sees the seeded coding (mnn_torch.nn.seeded) of each point's q0; the loss weights stay at q*
            arm = make_arm(cfg.arm)
            self.absolute = (train_ds, test_ds)
            self.train_ds, self.test_ds = train_ds, test_ds = coding.dataset(arm, train_ds), coding.dataset(arm, test_ds)
            n_in = coding.width(arm)
        torch.manual_seed(t.seed)
        # cast first, so the normalisation statistics are stored in the training
        # dtype (not rounded to float32 and overflowing above 3e38).
        # (model_for_config builds one of the two kinds)
        self.model = cast("MNN | StaticMLP", model_for_config(cfg, n_in, n).to(device=self.device, dtype=self.dtype))
        try:
            set_normalization(self.model, train_ds)
        except ValueError:
            raise TrainError("the dataset's inputs or targets are too large to normalise (non-finite mean or std)") from None
        self.optimizer = _make_optimizer(cfg, self.model.parameters())
        self.counters = Counters()
        self.params = list(self.model.parameters())
        self.names = [name for name, _ in self.model.named_parameters()]
        self.step_evals = 0  # closure calls in the current iteration
        self.progress_at = 0.0  # the run's progress at the current step (Adam's schedule)
        self.sse = self.sset = math.nan
        self.t0 = time.perf_counter()

    # ------------------------------------------------------- setup and resume
    def resume(self, path: str | Path) -> None:
        """Weights, optimizer state, RNG and counters from a training checkpoint of the same arm/data/model."""
        ck = read_train_checkpoint(path, self.cfg, self.device, self.comm)
        try:
            self.model.load_state_dict(ck.model)
            if ck.optimizer is not None:
                self.optimizer.load_state_dict(ck.optimizer)
            if ck.rng is not None:
                torch.set_rng_state(ck.rng)
            self.counters = Counters.from_info(ck.info)
        except (RuntimeError, KeyError, ValueError, TypeError, IndexError) as e:
            raise TrainError(f"{path}: checkpoint does not match the model/optimizer ({e.__class__.__name__})") from None

    def load_data(self) -> None:
        """This rank's padded training and test tensors and the SSE figures at the start."""
        single = self.cfg.model.carry_state
        if single and self.comm.distributed:
            raise TrainError("model.carry_state makes the whole set one sequence, which cannot be split across ranks; "
                             "train it on one rank")
        # every rank starts from rank 0's weights (the same seed gives the same
        # ones; this makes it so on any mix of machines)
        self.comm.broadcast_(list(self.model.state_dict().values()))

        def tensors(ds):
            part = shard_dataset(ds, self.comm)
            if len(part) == 0:  # more ranks than sequences: this one adds nothing
                return None, None, None
            return part.padded(dtype=self.dtype, device=self.device, single_sequence=single)

        self.u, self.y, self.mask = tensors(self.train_ds)
        self.ut, self.yt, self.maskt = tensors(self.test_ds)
        self.w = self.wt = None
        if self.cfg.train.loss == "task":
            t = self.cfg.train
            arm, length, nw = make_arm(self.cfg.arm), t.task_loss.length, t.task_loss.null_weight
            y, yt = self.y, self.yt
            if self.absolute is not None:  # W at the constrained optimum q*, not at the coded target
                y, yt = tensors(self.absolute[0])[1], tensors(self.absolute[1])[1]
            self.w = None if y is None else task_space_weights(arm, y, length, nw)
            self.wt = None if yt is None else task_space_weights(arm, yt, length, nw)
        self._setup_minibatches()
        self.sse = self.train_sse()
        self.sset = self.test_sse()
        if not math.isfinite(self.sse):
            raise TrainError("the initial SSE is not finite (check the dataset)")

    def train_sse(self) -> float:
        return self.comm.sum(evaluate_sse(self.model, self.u, self.y, self.mask, self.w))

    def test_sse(self) -> float:
        return self.comm.sum(evaluate_sse(self.model, self.ut, self.yt, self.maskt, self.wt))

    def wall(self) -> float:
        return self.counters.wall_before + time.perf_counter() - self.t0

    def _setup_minibatches(self) -> None:
        """The rows minibatches are drawn from (``train.adam.batch_points``): single
        points for the static mlp (flattened, padding dropped), whole padded
        sequences for the mnn; rows per batch and batches per epoch, the same
        on every rank (each draws from its own shard)."""
        a = self.cfg.train.adam
        self.batch_rows = None
        if a.batch_points is None:
            return
        self.bw = None
        if self.u is None:
            self.bu = self.by = self.bmask = None
            rows = 0
        elif self.cfg.model.kind == "mlp":
            keep = self.mask.reshape(-1) > 0
            self.bu = self.u.reshape(-1, self.u.shape[-1])[keep]
            self.by = self.y.reshape(-1, self.y.shape[-1])[keep]
            if self.w is not None:
                self.bw = self.w.reshape(-1, *self.w.shape[-2:])[keep]
            self.bmask = None
            rows = self.bu.shape[0]
        else:
            self.bu, self.by, self.bmask, self.bw = self.u, self.y, self.mask, self.w
            rows = self.u.shape[0]
        per_row = 1 if self.cfg.model.kind == "mlp" else self.cfg.data.sequence_length
        self.batch_rows = max(1, a.batch_points // per_row)
        self.local_rows = rows
        total = int(round(self.comm.sum(float(rows))))
        self.batches_per_epoch = max(1, math.ceil(total / self.comm.world_size / self.batch_rows))

    # ------------------------------------------------------------ iteration
    def closure(self, rows: Optional[torch.Tensor] = None):
        """The loss at the current weights (summed over the ranks), its gradient left in ``.grad``.

        rows: the minibatch (indices into the minibatch rows), None = the full batch."""
        self.step_evals += 1
        self.optimizer.zero_grad(set_to_none=False)
        if rows is None:
            u, y, mask, w = self.u, self.y, self.mask, self.w
        elif self.bu is None:
            u = None
        else:
            u, y = self.bu[rows], cast(torch.Tensor, self.by)[rows]  # set with self.bu
            mask = None if self.bmask is None else self.bmask[rows]
            w = None if self.bw is None else self.bw[rows]
        if u is None:  # no sequences on this rank
            for p in self.params:
                p.grad = torch.zeros_like(p)
            loss = torch.zeros((), dtype=self.dtype, device=self.device)
        elif self.cfg.train.gradient == "adjoint":
            loss, grads = adjoint_gradients(self.model, u, y, mask)
            for name, p in zip(self.names, self.params):
                p.grad = grads[name].to(p)
        elif self.model.heads > 1:
            q, logit = cast("StaticMLP", self.model).candidates(u)  # heads > 1: a StaticMLP
            relax = HEADS_RELAX * max(0.0, 1.0 - self.progress_at / HEADS_RELAX_UNTIL)
            loss = heads_loss(q, logit, y, mask, w, relax=relax, gate_weight=HEADS_GATE_WEIGHT,
                              robust=self.cfg.train.loss_robust)
            loss.backward()
        else:
            out_, _ = self.model(u)
            loss = training_loss(out_, y, mask, w, self.cfg.train.loss_robust)
            loss.backward()
        return self.comm.sum_loss_and_grads(loss, self.params)

    def _progress(self) -> float:
        """How far the run is, in [0, 1]: the larger of iterations / max_iter and
        wall / time_limit_s (rank 0's, so every rank agrees)."""
        t = self.cfg.train
        p = self.counters.iteration / t.max_iter
        if t.time_limit_s is not None:
            p = max(p, self.wall() / t.time_limit_s)
        v = torch.tensor([min(p, 1.0)], dtype=torch.float64)
        self.comm.broadcast_([v])
        return float(v)

    def _set_lr(self, progress: float) -> None:
        """Adam's rate at this progress under ``train.adam.lr_schedule``."""
        a = self.cfg.train.adam
        if a.lr_schedule == "constant":
            lr = a.lr
        else:
            lr = a.lr_end + 0.5 * (a.lr - a.lr_end) * (1.0 + math.cos(math.pi * min(max(progress, 0.0), 1.0)))
        for group in self.optimizer.param_groups:
            group["lr"] = lr
        self.lr, self.progress_at = lr, progress

    def _step(self) -> None:
        """One trainer iteration: one optimizer step on the full batch, or
        ``train.adam.epochs_per_iteration`` epochs of minibatch steps (``train.adam.batch_points``)."""
        t = self.cfg.train
        if t.optimizer != "adam":
            self.progress_at = self._progress()
            self.optimizer.step(self.closure)
            return
        start = self._progress()
        if self.batch_rows is None:
            self._set_lr(start)
            self.optimizer.step(self.closure)
            return
        # the progress one iteration adds: 1 / max_iter; with a time budget, the
        # last iteration's wall time share when that is more
        per_iter = 1.0 / t.max_iter
        if t.time_limit_s is not None:
            per_iter = max(per_iter, getattr(self, "_iter_progress", 0.0))
        n = max(self.local_rows, 1)
        b = min(self.batch_rows, n)  # a batch never holds a row twice
        k, bpe = t.adam.epochs_per_iteration, self.batches_per_epoch
        for e in range(k):
            g = torch.Generator().manual_seed(int(t.seed) * 1_000_003 + self.counters.iteration * k + e)
            perm = torch.randperm(n, generator=g).to(self.device)
            for i in range(bpe):
                self._set_lr(start + per_iter * (e * bpe + i) / (k * bpe))
                # a shard smaller than the others wraps around (every rank takes as many steps)
                rows = perm[(i * b + torch.arange(b, device=self.device)) % n]
                self.optimizer.step(lambda: self.closure(rows))
        if t.time_limit_s is not None:
            self._iter_progress = self._progress() - start

    def iterate(self) -> bool:
        """One optimizer step and its bookkeeping. False (weights restored to
        the last good ones, nothing counted) when the step made the SSE or a
        weight non-finite."""
        c = self.counters
        last_good = {k: v.detach().clone() for k, v in self.model.state_dict().items()}
        self.step_evals = 0
        self._step()
        c.evaluations += self.step_evals
        new_sse = self.train_sse()
        if not math.isfinite(new_sse) or not all(torch.isfinite(p).all() for p in self.params):
            self.model.load_state_dict(last_good)
            return False
        c.iteration += 1
        self.sset = self.test_sse()
        if new_sse < c.best_sse * (1 - 1e-9):
            c.best_sse, c.best_iter, c.stale = new_sse, c.iteration, 0
        else:
            c.stale += 1
        self.sse = new_sse
        return True

    def metrics_row(self) -> list:
        eta = last_eta(self.optimizer)
        return [self.counters.iteration, repr(self.sse), repr(self.sset), repr(eta), self.step_evals, f"{self.wall():.4f}",
                goldstein_counts(self.optimizer).get("accepted_without_10", "")]

    # ------------------------------------------------------------- stopping
    def stop_reason(self, interrupted: bool) -> Optional[str]:
        """Why the run stops before the next iteration, or None to go on.

        The clock and the signals are each rank's own: a stop that any rank
        asks for is agreed on by all (one all-reduce), so all stop together."""
        t, c = self.cfg.train, self.counters
        if c.iteration >= t.max_iter:
            return "max_iter"
        if t.target_sse is not None and self.sse <= t.target_sse:
            return "target_sse"
        if c.stale >= t.patience:
            return "patience"
        time_up = t.time_limit_s is not None and self.wall() >= t.time_limit_s
        time_up, interrupted = self.comm.any(time_up, interrupted)
        if time_up:
            return "time_limit"
        if interrupted:
            return "interrupted"
        return None

    # --------------------------------------------------------------- saving
    def info(self, stopped: Optional[str], wall: float) -> dict:
        return checkpoint_info(self.cfg, self.model, self.train_ds, self.test_ds, self.counters, self.sse, self.sset,
                               stopped, wall)

    def save(self, name: str, stopped: Optional[str] = None, wall: float = 0.0) -> None:
        if not self.writer:
            return
        save_checkpoint(
            self.out / name,
            Checkpoint(
                info=self.info(stopped, wall),
                model=self.model.state_dict(),
                optimizer=self.optimizer.state_dict(),
                rng=torch.get_rng_state(),
            ),
        )

    def checkpoint(self, wall: float) -> None:
        """The periodic save: best.ckpt when the SSE is the lowest saved yet, then last.ckpt.
        (Every rank keeps the bookkeeping; rank 0 writes.)"""
        if self.sse < self.counters.best_saved:
            self.counters.best_saved = self.sse
            self.save("best.ckpt", wall=wall)
        self.save("last.ckpt", wall=wall)

    def finish(self, stopped: str) -> dict:
        """The final checkpoints and summary.json; returns the summary."""
        c = self.counters
        wall = self.wall()
        if self.sse < c.best_saved or (self.writer and not (self.out / "best.ckpt").exists()):
            c.best_saved = self.sse
            self.save("best.ckpt", stopped, wall)
        if stopped != "non_finite":
            # after a NaN/Inf the optimizer state is spoilt: the last good
            # checkpoint on disk stays as it is.
            self.save("last.ckpt", stopped, wall)
        summary = run_summary(self.cfg, self.model, self.optimizer, self.train_ds, self.test_ds, c, self.sse, self.sset,
                              stopped, wall, self.comm.world_size)
        if self.writer:
            write_json(self.out / "summary.json", summary)
        return summary


class _StopSignals:
    """Ctrl-C or SIGTERM inside the block sets ``requested`` (the run then
    finishes its iteration, saves and stops); the old handlers come back after."""

    def __init__(self) -> None:
        self.requested = False
        self._old: dict = {}

    def _handle(self, *args) -> None:
        self.requested = True

    def __enter__(self) -> "_StopSignals":
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                self._old[sig] = signal.signal(sig, self._handle)
            except ValueError:  # not the main thread
                pass
        return self

    def __exit__(self, *exc) -> None:
        for sig, handler in self._old.items():
            signal.signal(sig, handler)


def train(
    cfg: Config,
    train_ds: Dataset,
    test_ds: Dataset,
    out_dir: str | Path,
    resume: Optional[str | Path] = None,
    progress: Optional[Callable[[int, int, float], None]] = None,
    make_plot: bool = True,
    comm: Comm = SINGLE,
) -> TrainResult:
    """Train ``cfg.model`` on ``train_ds``; see the module docstring for the outputs.

    ``progress(iteration, max_iter, sse)`` is called after each iteration (on
    every rank). ``comm``: the ranks to share the work with (every rank calls
    ``train`` with the same arguments and the full datasets).
    """
    out = Path(out_dir)
    run = _Trainer(cfg, train_ds, test_ds, out, comm)
    if run.writer:
        out.mkdir(parents=True, exist_ok=True)
    if resume is not None:
        run.resume(resume)
    # Checked before the metrics file is opened and the signal handlers are
    # installed, so a failure here leaves neither behind.
    run.load_data()

    metrics_path = out / "metrics.csv"
    with contextlib.ExitStack() as stack:
        mf = None
        if run.writer:
            write_metrics(metrics_path, read_metrics(metrics_path, run.counters.iteration) if resume is not None else [])
            mf = stack.enter_context(open(metrics_path, "a", newline=""))
            remove_stale_temps(out)
        signals = stack.enter_context(_StopSignals())
        stopped = _iterations(run, mf, signals, progress, fresh=resume is None)

    summary = run.finish(stopped)
    if run.writer and cfg.model.starts.time_s > 0 and stopped not in ("interrupted", "non_finite"):
        from ..runtime.starts import add_run_starts

        summary["starts"] = add_run_starts(cfg, out / "best.ckpt")
        write_json(out / "summary.json", summary)
    if make_plot and run.writer:
        plot_metrics(metrics_path, run.counters.iteration, out / "sse.png", cfg)
    return TrainResult(summary=summary, model=run.model, out_dir=out)


def _iterations(run: _Trainer, mf: Optional[TextIO], signals: _StopSignals,
                progress: Optional[Callable[[int, int, float], None]], fresh: bool) -> str:
    """The run's iterations until it stops; returns why (:meth:`_Trainer.stop_reason`, or
    "non_finite"). A fresh run (not a resume) first saves last.ckpt at iteration 0; after
    each iteration its row goes to ``mf`` (rank 0's metrics.csv, open for append; None on
    the other ranks), then ``progress``, then every ``checkpoint_every`` a checkpoint."""
    t = run.cfg.train
    writer = None if mf is None else csv.writer(mf)
    run.t0 = time.perf_counter()
    if fresh:
        run.save("last.ckpt", wall=0.0)
    while True:
        stopped = run.stop_reason(signals.requested)
        if stopped is not None:
            return stopped
        if not run.iterate():
            return "non_finite"
        if writer is not None:
            writer.writerow(run.metrics_row())
        if progress is not None:
            progress(run.counters.iteration, t.max_iter, run.sse)
        if run.counters.iteration % t.checkpoint_every == 0:
            if mf is not None:
                mf.flush()
            run.checkpoint(run.wall())
