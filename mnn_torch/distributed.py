"""Data-parallel training and dataset builds on torch.distributed (beyond the paper).

The paper's training criterion (section 3.1, Table 1 "SSE")

    J = 1/NBC(N) sum_s J_s ,   J_s = 1/2 sum_k ( y_s(k) - y_s^d(k) )^2

is a sum over training sequences s, and so is its gradient. Each rank holds
whole sequences (the memory recurrence of paper section 3 runs along a
sequence and is never cut), evaluates its part of J and of grad J, and one
all-reduce (a sum) gives every rank the full J and grad J. Every rank then
takes the same Goldstein / L-BFGS / Adam step from the same numbers, so the
weights stay bit-identical across ranks; a 1-rank and an N-rank run differ
only by the summation order of J and grad J. Rank 0 alone writes files.

Dataset builds (the constrained-IK solve of every path, paper section 4)
split the paths the same way and gather the solutions; each path is solved
independently, so the result is the same bits whatever the number of ranks.

Launching: ``mnn train CONFIG --out DIR --nproc N`` starts N local workers
with torch.distributed's elastic launcher (:func:`launch_training`, the
``torchrun --standalone`` set-up), and the same command runs as one worker
under ``torchrun`` on several machines (the environment variables RANK,
WORLD_SIZE, LOCAL_RANK, MASTER_ADDR, MASTER_PORT, as ``env://``). Backend
gloo on CPU, nccl for ``train.device=cuda``.

Faults: SIGINT/SIGTERM on any rank is agreed on by all ranks at the end of
the iteration (one all-reduce of the stop flags), so all stop together and
rank 0 writes one checkpoint. A rank that dies makes the others fail their
next collective (gloo sees the closed connection at once; a silent peer
after ``MNN_DIST_TIMEOUT_S`` seconds, default 300); they exit without
writing, the launcher stops the rest and names the lost rank, and the last
checkpoint (written atomically) stays intact and resumable on any number of
ranks.
"""

from __future__ import annotations

import dataclasses
import datetime
import logging
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Callable, Optional, Sequence

import numpy as np
import torch
import torch.distributed as dist

__all__ = ["Comm", "SINGLE", "PeerLost", "LaunchFailed", "in_torchrun", "init_from_env", "shard_dataset",
           "fetch_for_all", "launch_training", "read_summary", "train_ranks", "train_worker"]

TIMEOUT_ENV = "MNN_DIST_TIMEOUT_S"
DEFAULT_TIMEOUT_S = 300.0


class PeerLost(RuntimeError):
    """A collective failed: another rank died or stopped answering."""


class LaunchFailed(RuntimeError):
    """A launched worker failed; the message names the rank and why."""

    def __init__(self, message: str, usage: bool = False) -> None:
        super().__init__(message)
        self.usage = usage  # a bad config, dataset or checkpoint (the CLI's exit code 2)


class Comm:
    """The process group as the trainer and the dataset build use it.

    ``Comm()`` is the single-process group (``SINGLE``): every method is the
    identity and nothing is sent. :func:`init_from_env` returns the real one.
    ``reduce_s`` and ``reduce_calls`` count the time spent in, and the number
    of, the loss/gradient all-reduces (for `mnn bench`).
    """

    def __init__(self, rank: int = 0, world_size: int = 1, local_rank: int = 0, device: str = "cpu") -> None:
        self.rank, self.world_size, self.local_rank = rank, world_size, local_rank
        self.device = torch.device(device)
        self.reduce_s = 0.0
        self.reduce_calls = 0

    @property
    def distributed(self) -> bool:
        return self.world_size > 1

    def _collective(self, op: Callable[[], Any]):
        try:
            return op()
        except (RuntimeError, ValueError) as e:  # gloo/nccl errors on a closed or silent peer
            raise PeerLost(f"rank {self.rank}: lost contact with another rank ({_first_line(e)})") from None

    # ------------------------------------------------------------- sharding
    def shard(self, count: int, rank: Optional[int] = None) -> slice:
        """The contiguous block of ``count`` items of this rank (or ``rank``); sizes differ by at most one."""
        r = self.rank if rank is None else rank
        bounds = np.linspace(0, count, self.world_size + 1).round().astype(int)
        return slice(int(bounds[r]), int(bounds[r + 1]))

    # ---------------------------------------------------------- reductions
    def sum_loss_and_grads(self, loss: torch.Tensor, params: Sequence[torch.Tensor]) -> torch.Tensor:
        """Sum ``loss`` and every ``p.grad`` over the ranks (one all-reduce); returns the summed loss."""
        if not self.distributed:
            return loss
        for p in params:
            if p.grad is None:  # a weight the loss does not reach on this rank
                p.grad = torch.zeros_like(p)
        flat = torch.cat([loss.detach().reshape(1), *(p.grad.reshape(-1) for p in params)]).to(self.device)
        t0 = time.perf_counter()
        self._collective(lambda: dist.all_reduce(flat))
        self.reduce_s += time.perf_counter() - t0
        self.reduce_calls += 1
        offset = 1
        for p in params:
            p.grad.copy_(flat[offset : offset + p.numel()].view_as(p))
            offset += p.numel()
        return flat[0].to(loss.device)

    def sum(self, value: float) -> float:
        """A float summed over the ranks (float64)."""
        if not self.distributed:
            return value
        t = torch.tensor([value], dtype=torch.float64, device=self.device)
        self._collective(lambda: dist.all_reduce(t))
        return float(t[0])

    def any(self, *flags: bool) -> list:
        """Each flag OR-ed over the ranks."""
        if not self.distributed:
            return [bool(f) for f in flags]
        t = torch.tensor([1 if f else 0 for f in flags], dtype=torch.int32, device=self.device)
        self._collective(lambda: dist.all_reduce(t, op=dist.ReduceOp.MAX))
        return [bool(v) for v in t.tolist()]

    def all(self, flag: bool) -> bool:
        return not self.any(not flag)[0]

    # --------------------------------------------------- copies from rank 0
    def broadcast_(self, tensors: Sequence[torch.Tensor]) -> None:
        """Overwrite ``tensors`` with rank 0's values (in place)."""
        if not self.distributed:
            return
        for t in tensors:
            buf = t.detach().to(self.device).contiguous()
            self._collective(lambda: dist.broadcast(buf, src=0))
            t.data.copy_(buf)

    def broadcast_bytes(self, data: Optional[bytes]) -> bytes:
        """Rank 0's ``data`` on every rank (the others pass None)."""
        if not self.distributed:
            return data
        n = torch.tensor([len(data) if self.rank == 0 else 0], dtype=torch.int64, device=self.device)
        self._collective(lambda: dist.broadcast(n, src=0))
        if int(n[0]) == 0:
            return b""
        buf = torch.zeros(int(n[0]), dtype=torch.uint8, device=self.device)
        if self.rank == 0:
            buf.copy_(torch.frombuffer(bytearray(data), dtype=torch.uint8))
        self._collective(lambda: dist.broadcast(buf, src=0))
        return buf.cpu().numpy().tobytes()

    # ------------------------------------------------------------- gathers
    def map_rows(self, fn: Callable[..., Any], *tensors: torch.Tensor):
        """``fn(*tensors)`` computed rows-sharded: each rank runs ``fn`` on its
        block of rows (dim 0), the results (a tensor dataclass whose fields
        have the rows in dim 0) are gathered in row order on every rank.
        Exact for a row-wise ``fn``: the bits do not depend on the world size."""
        if not self.distributed:
            return fn(*tensors)
        rows = tensors[0].shape[0]
        mine = self.shard(rows)
        if mine.stop > mine.start:
            local = fn(*(t[mine] for t in tensors))
        else:  # more ranks than rows: the shapes of one row, no rows
            one = fn(*(t[:1] for t in tensors))
            local = type(one)(**{f.name: getattr(one, f.name)[:0] for f in dataclasses.fields(one)})
        fields = {f.name: self._gather_rows(getattr(local, f.name), rows) for f in dataclasses.fields(local)}
        return type(local)(**fields)

    def _gather_rows(self, t: torch.Tensor, rows: int) -> torch.Tensor:
        sizes = [self.shard(rows, r).stop - self.shard(rows, r).start for r in range(self.world_size)]
        width = max(sizes)
        as_bool = t.dtype == torch.bool
        src = t.to(torch.uint8) if as_bool else t
        pad = torch.zeros((width, *src.shape[1:]), dtype=src.dtype, device=self.device)
        pad[: src.shape[0]] = src.to(self.device)
        parts = [torch.empty_like(pad) for _ in range(self.world_size)]
        self._collective(lambda: dist.all_gather(parts, pad))
        out = torch.cat([p[:n] for p, n in zip(parts, sizes)]).to(t.device)
        return out.bool() if as_bool else out


#: The single-process group.
SINGLE = Comm()


def _first_line(e: BaseException) -> str:
    text = str(e).strip()
    return text.splitlines()[0] if text else e.__class__.__name__


def in_torchrun() -> bool:
    """True inside a worker started by torchrun / the elastic launcher (RANK and WORLD_SIZE set)."""
    return "RANK" in os.environ and "WORLD_SIZE" in os.environ


def _timeout_s() -> float:
    raw = os.environ.get(TIMEOUT_ENV)
    if raw is None:
        return DEFAULT_TIMEOUT_S
    try:
        value = float(raw)
    except ValueError:
        value = -1.0
    if not value > 0:
        raise ValueError(f"{TIMEOUT_ENV}={raw!r}: must be a positive number of seconds")
    return value


def init_from_env(device: str = "cpu") -> Comm:
    """Join the process group the environment describes (``env://``): gloo on
    CPU, nccl on CUDA (each local rank its own GPU)."""
    rank, world = int(os.environ["RANK"]), int(os.environ["WORLD_SIZE"])
    local = int(os.environ.get("LOCAL_RANK", "0"))
    cuda = device.startswith("cuda")
    if cuda:
        torch.cuda.set_device(local % max(torch.cuda.device_count(), 1))
        device = f"cuda:{torch.cuda.current_device()}"
    if not dist.is_initialized():
        dist.init_process_group("nccl" if cuda else "gloo", timeout=datetime.timedelta(seconds=_timeout_s()))
    return Comm(rank=rank, world_size=world, local_rank=local, device=device if cuda else "cpu")


def shard_dataset(ds, comm: Comm):
    """This rank's whole sequences of a :class:`mnn_torch.data.Dataset` (a contiguous block)."""
    if not comm.distributed:
        return ds
    slices = ds.sequence_slices()
    mine = slices[comm.shard(len(slices))]
    if not mine:
        rows = np.zeros(0, dtype=np.int64)
    else:
        rows = np.arange(mine[0].start, mine[-1].stop)
    return type(ds)(ds.inputs[rows], ds.targets[rows], ds.q0[rows], ds.sequence[rows], ds.meta)


def fetch_for_all(path: Path, comm: Comm) -> Path:
    """A local copy of rank 0's file ``path`` on every rank (rank 0's path itself
    there): a resume works on machines that cannot see rank 0's disk."""
    if not comm.distributed:
        return path
    data = None
    if comm.rank == 0:
        try:
            data = Path(path).read_bytes()
        except OSError:
            data = b""  # the loader then reports the file as unreadable on every rank
    data = comm.broadcast_bytes(data)
    if comm.rank == 0:
        return path
    fd, tmp = tempfile.mkstemp(prefix="mnn-resume-", suffix=".ckpt")
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    return Path(tmp)


# ------------------------------------------------------------------ workers
def _set_threads() -> None:
    """One share of the cores per local worker, unless OMP_NUM_THREADS says otherwise."""
    if "OMP_NUM_THREADS" in os.environ:
        return
    local_world = int(os.environ.get("LOCAL_WORLD_SIZE", "1"))
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:
        cores = os.cpu_count() or 1
    torch.set_num_threads(max(1, cores // local_world))


def train_worker(cfg_dict: dict, out: str, resume: Optional[str] = None, make_plot: bool = True) -> Optional[dict]:
    """One rank of a data-parallel run: join the group, build the datasets
    (sharded), train (sharded). Returns the summary on rank 0, None elsewhere.
    Errors propagate (a lost peer as :class:`PeerLost`, no file written)."""
    from .config import config_from_dict
    from .data import build_datasets
    from .train import train

    cfg = config_from_dict(cfg_dict)
    comm = init_from_env(cfg.train.device)
    _set_threads()
    try:
        train_ds, test_ds, _ = build_datasets(cfg, comm=comm)
        res = train(cfg, train_ds, test_ds, out, resume=resume, make_plot=make_plot, comm=comm)
        return res.summary if comm.rank == 0 else None
    finally:
        if dist.is_initialized():
            try:
                dist.destroy_process_group()
            except Exception:  # noqa: BLE001 - a broken group cannot always be torn down
                pass


#: Exit code of a worker that stopped because another rank was lost.
PEER_LOST_EXIT = 3
#: Set (to "1") in the workers of :func:`launch_training`: they leave the
#: one-line report to the launcher (through torchelastic's error file).
LAUNCHED_ENV = "MNN_LAUNCHED"


def _worker_main(argv: Sequence[str]) -> int:
    """``python -m mnn_torch.distributed CONFIG_JSON OUT [RESUME]``: the worker
    command of :func:`launch_training`. Exit codes as the CLI's: 2 for a bad
    config, dataset or checkpoint, 1 for other failures, 3 for a lost peer."""
    import json

    from .checkpoint import CheckpointError
    from .config import ConfigError
    from .data import DatasetError

    cfg_dict, out = json.loads(argv[0]), argv[1]
    resume = argv[2] if len(argv) > 2 else None
    try:
        train_worker(cfg_dict, out, resume)
        return 0
    except KeyboardInterrupt:
        return 130
    except Exception as e:  # noqa: BLE001 - every error becomes one line
        code = PEER_LOST_EXIT if isinstance(e, PeerLost) else 2 if isinstance(e, (ConfigError, DatasetError, CheckpointError)) else 1
        if os.environ.get(LAUNCHED_ENV) == "1":
            from torch.distributed.elastic.multiprocessing.errors import get_error_handler

            get_error_handler().record_exception(e)  # read by the launcher
        else:
            print(f"error: rank {os.environ.get('RANK', '?')}: {_first_line(e)}", file=sys.stderr, flush=True)
        return code


def _failure_text(f) -> str:
    """The worker's one-line error from an elastic ProcessFailure ("" if none)."""
    msg = f.message.get("message", "") if isinstance(f.message, dict) else ""
    kind, sep, text = msg.partition(": ")
    return _first_line(Exception(text if sep and " " not in kind else msg)) if msg else ""


def _describe(failures: dict) -> "LaunchFailed":
    """The rank that failed first for its own reason (not for a lost peer), in one line."""
    items = sorted(failures.items(), key=lambda kv: kv[1].timestamp)
    own = [kv for kv in items if kv[1].exitcode != PEER_LOST_EXIT]
    rank, f = (own or items)[0]
    text = _failure_text(f)
    if f.exitcode is not None and f.exitcode < 0:
        import signal

        why = f"was killed by signal {signal.Signals(-f.exitcode).name}"
    elif f.exitcode == PEER_LOST_EXIT:
        why = "lost contact with another rank"
    elif text:
        why = f"failed: {text}"
    else:
        why = f"exited with code {f.exitcode}"
    return LaunchFailed(f"rank {rank} (pid {f.pid}) {why}; the other ranks stopped", f.exitcode == 2)


def launch_training(cfg_dict: dict, out: str | Path, nproc: int, resume: Optional[str | Path] = None) -> dict:
    """Train on ``nproc`` local ranks started by torch.distributed's elastic
    launcher (what ``torchrun --standalone --nproc-per-node nproc`` does), each
    running ``python -m mnn_torch.distributed``; returns rank 0's summary.

    Raises :class:`LaunchFailed` naming the rank that failed (no restarts: a
    failed run continues from its last checkpoint). When this process gets
    SIGINT/SIGTERM the launcher passes it on to the workers, which finish the
    iteration, save and stop; the launcher's ``SignalException`` is then
    raised here (``out/summary.json`` holds the stopped run's summary).
    """
    import json
    import uuid

    from torch.distributed.elastic.multiprocessing.errors import ChildFailedError
    from torch.distributed.launcher.api import LaunchConfig, elastic_launch

    args = ["-m", "mnn_torch.distributed", json.dumps(cfg_dict), str(out)] + ([] if resume is None else [str(resume)])
    lc = LaunchConfig(
        min_nodes=1, max_nodes=1, nproc_per_node=nproc,
        rdzv_backend="c10d", rdzv_endpoint="localhost:0", run_id=f"mnn-{uuid.uuid4().hex[:12]}",
        max_restarts=0, monitor_interval=0.1,
        # time for every rank to finish its iteration and rank 0 to save after SIGINT/SIGTERM
        shutdown_timeout=int(_timeout_s()),
    )
    # torchelastic's loggers each carry their own level: quiet them one by one
    quiet = [lg for name, lg in logging.root.manager.loggerDict.items()
             if name.startswith("torch.distributed") and isinstance(lg, logging.Logger)]
    levels = [lg.level for lg in quiet]
    for lg in quiet:
        lg.setLevel(logging.CRITICAL)  # their reports are replaced by LaunchFailed's one line
    before = os.environ.get(LAUNCHED_ENV)
    os.environ[LAUNCHED_ENV] = "1"  # inherited by the workers
    started = time.time()
    try:
        elastic_launch(lc, sys.executable)(*args)
    except ChildFailedError as e:
        raise _describe(e.failures) from None
    finally:
        for lg, level in zip(quiet, levels):
            lg.setLevel(level)
        if before is None:
            os.environ.pop(LAUNCHED_ENV, None)
        else:
            os.environ[LAUNCHED_ENV] = before
    return read_summary(out, started)


def train_ranks(cfg_dict: dict, out: str | Path, resume: Optional[str | Path], nproc: int) -> Optional[dict]:
    """`mnn train` on several ranks: as one worker under torchrun (``nproc`` 1),
    else as the launcher of ``nproc`` local workers. Returns the summary (None
    on ranks other than 0). LaunchFailed for a bad request or a failed rank
    (with what to do next); KeyboardInterrupt when a signal stopped the
    launch before rank 0 could save."""
    from torch.distributed.elastic.multiprocessing import SignalException

    if in_torchrun():
        if nproc != 1:
            raise LaunchFailed("--nproc: under torchrun the workers are torchrun's (--nproc-per-node); leave --nproc out", True)
        return train_worker(cfg_dict, str(out), None if resume is None else str(resume))
    if cfg_dict["train"]["device"].startswith("cuda") and nproc > torch.cuda.device_count():
        raise LaunchFailed(f"--nproc {nproc}: only {torch.cuda.device_count()} CUDA device(s) for nccl (one per rank)", True)
    started = time.time()
    try:
        return launch_training(cfg_dict, out, nproc, resume)
    except LaunchFailed as e:
        raise LaunchFailed(f"{e}; the last checkpoint ({Path(out) / 'last.ckpt'}) is intact: continue with --resume",
                           e.usage) from None
    except SignalException:
        try:  # Ctrl-C / SIGTERM: the ranks finished their iteration and rank 0 saved
            return read_summary(out, started)
        except LaunchFailed:
            raise KeyboardInterrupt from None


def read_summary(out: str | Path, since: float) -> dict:
    """``out/summary.json`` if rank 0 wrote it at or after ``since`` (a time.time())."""
    import json

    path = Path(out) / "summary.json"
    if not path.exists() or path.stat().st_mtime < since:
        raise LaunchFailed(f"{path}: rank 0 wrote no summary")
    return json.loads(path.read_text())


if __name__ == "__main__":
    from mnn_torch.distributed import _worker_main as main  # the package's module, not a second __main__ copy

    sys.exit(main(sys.argv[1:]))
