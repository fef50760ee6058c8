"""Launching data-parallel training (beyond the paper): the worker of one rank
and the local launcher of N ranks, on torch.distributed's elastic agent.

:func:`train_ranks` is ``mnn train --nproc N`` (and ``mnn train`` under
torchrun): as the launcher it starts N workers ``python -m mnn_torch.train.launch``
through ``torch.distributed.launcher.api.elastic_launch`` (what
``torchrun --standalone --nproc-per-node N`` does); under torchrun this
process is one worker (:func:`train_worker`). The computation each rank does
is :mod:`mnn_torch.train.distributed` (sharded sequences, summed loss/gradient, the
paper's criterion of section 3.1) and :mod:`mnn_torch.train.trainer`.

A failed rank is reported as one line naming it (:class:`LaunchFailed`); a
worker that only lost its peer exits with ``PEER_LOST_EXIT`` and is not the
one named. SIGINT/SIGTERM to the launcher reach the workers, which finish
the iteration, save (rank 0) and stop.
"""

from __future__ import annotations

import logging
import os
import signal
import sys
import time
from pathlib import Path
from typing import Optional, Sequence

import torch
import torch.distributed as dist

from ..io import first_line
from .distributed import PeerLost, in_torchrun, init_from_env, timeout_s

__all__ = ["LaunchFailed", "PEER_LOST_EXIT", "launch_training", "read_summary", "train_ranks", "train_worker"]


class LaunchFailed(RuntimeError):
    """A launched worker failed; the message names the rank and why."""

    def __init__(self, message: str, usage: bool = False) -> None:
        super().__init__(message)
        self.usage = usage  # a bad config, dataset or checkpoint (the CLI's exit code 2)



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
    from ..config import config_from_dict
    from ..data.build import build_datasets
    from .trainer import train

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
#: Where torchelastic tells a worker to write its error report (and reads it back in the launcher).
ERROR_FILE_ENV = "TORCHELASTIC_ERROR_FILE"


def _worker_main(argv: Sequence[str]) -> int:
    """``python -m mnn_torch.train.launch CONFIG_JSON OUT [RESUME]``: the worker
    command of :func:`launch_training`. Exit codes as the CLI's: 2 for a bad
    config, dataset or checkpoint, 1 for other failures, 3 for a lost peer."""
    import json

    from ..checkpoint import CheckpointError
    from ..config import ConfigError
    from ..data.store import DatasetError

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
            _record(e)  # read by the launcher
        else:
            print(f"error: rank {os.environ.get('RANK', '?')}: {first_line(e)}", file=sys.stderr, flush=True)
        return code


def _record(e: BaseException) -> None:
    """torchelastic's error file for ``e``, whole or absent: written beside its path and renamed
    onto it, so a launcher that ends this rank (SIGTERM) while it writes never reads half a file."""
    from torch.distributed.elastic.multiprocessing.errors import get_error_handler

    path = os.environ.get(ERROR_FILE_ENV)
    if not path:
        get_error_handler().record_exception(e)
        return
    part = f"{path}.{os.getpid()}.part"
    os.environ[ERROR_FILE_ENV] = part
    try:
        get_error_handler().record_exception(e)
    finally:
        os.environ[ERROR_FILE_ENV] = path
    if os.path.exists(part):
        os.replace(part, path)


def _failure_text(f) -> str:
    """The worker's one-line error from an elastic ProcessFailure ("" if none)."""
    msg = f.message.get("message", "") if isinstance(f.message, dict) else ""
    kind, sep, text = msg.partition(": ")
    return first_line(Exception(text if sep and " " not in kind else msg)) if msg else ""


def _lost_peer(f) -> bool:
    """Whether a failed rank stopped only because another rank was lost: its exit
    code, or the PeerLost its error file records. The second covers a rank that
    recorded PeerLost and was then ended on its way out by the launcher's SIGTERM
    to the survivors (exit code -15, not PEER_LOST_EXIT)."""
    msg = f.message.get("message", "") if isinstance(f.message, dict) else ""
    ended = f.exitcode == -signal.SIGTERM and not msg  # ended by the launcher before its error file was whole
    return f.exitcode == PEER_LOST_EXIT or ended or msg.startswith(f"{PeerLost.__name__}: ")


def _describe(failures: dict) -> "LaunchFailed":
    """The rank that failed first for its own reason (not for a lost peer), in one line.

    The timestamps are whole seconds, and a lost-peer rank's comes from its
    error file, so it can be earlier than the failed rank's (taken when the
    launcher noticed it): the lost-peer ranks are left out by what they
    report, not by the order."""
    items = sorted(failures.items(), key=lambda kv: kv[1].timestamp)
    own = [kv for kv in items if not _lost_peer(kv[1])]
    rank, f = (own or items)[0]
    text = _failure_text(f)
    if _lost_peer(f):
        why = "lost contact with another rank"
    elif f.exitcode is not None and f.exitcode < 0:
        import signal

        why = f"was killed by signal {signal.Signals(-f.exitcode).name}"
    elif text:
        why = f"failed: {text}"
    else:
        why = f"exited with code {f.exitcode}"
    return LaunchFailed(f"rank {rank} (pid {f.pid}) {why}; the other ranks stopped", f.exitcode == 2)


def launch_training(cfg_dict: dict, out: str | Path, nproc: int, resume: Optional[str | Path] = None) -> dict:
    """Train on ``nproc`` local ranks started by torch.distributed's elastic
    launcher (what ``torchrun --standalone --nproc-per-node nproc`` does), each
    running ``python -m mnn_torch.train.launch``; returns rank 0's summary.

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

    args = ["-m", "mnn_torch.train.launch", json.dumps(cfg_dict), str(out)] + ([] if resume is None else [str(resume)])
    lc = LaunchConfig(
        min_nodes=1, max_nodes=1, nproc_per_node=nproc,
        rdzv_backend="c10d", rdzv_endpoint="localhost:0", run_id=f"mnn-{uuid.uuid4().hex[:12]}",
        max_restarts=0, monitor_interval=0.1,
        # time for every rank to finish its iteration and rank 0 to save after SIGINT/SIGTERM
        shutdown_timeout=int(timeout_s()),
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
    from mnn_torch.train.launch import _worker_main as main  # the package's module, not a second __main__ copy

    sys.exit(main(sys.argv[1:]))
