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

Launching (:mod:`mnn_torch.train.launch`): ``mnn train CONFIG --out DIR --nproc N``
starts N local workers with torch.distributed's elastic launcher (the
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
import os
import tempfile
import time
from pathlib import Path
from typing import Any, Callable, Optional, Sequence, cast

import numpy as np
import torch
import torch.distributed as dist

from ..io import first_line

__all__ = ["Comm", "SINGLE", "PeerLost", "in_torchrun", "init_from_env", "shard_dataset", "fetch_for_all"]

TIMEOUT_ENV = "MNN_DIST_TIMEOUT_S"
DEFAULT_TIMEOUT_S = 300.0


class PeerLost(RuntimeError):
    """A collective failed: another rank died or stopped answering."""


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
            raise PeerLost(f"rank {self.rank}: lost contact with another rank ({first_line(e)})") from None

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
        # every p.grad is set: the loop above fills the missing ones
        flat = torch.cat([loss.detach().reshape(1), *(cast(torch.Tensor, p.grad).reshape(-1) for p in params)]).to(self.device)
        t0 = time.perf_counter()
        self._collective(lambda: dist.all_reduce(flat))
        self.reduce_s += time.perf_counter() - t0
        self.reduce_calls += 1
        offset = 1
        for p in params:
            cast(torch.Tensor, p.grad).copy_(flat[offset : offset + p.numel()].view_as(p))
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
        # rank 0 (the only rank when not distributed) passes bytes
        if not self.distributed:
            return cast(bytes, data)
        n = torch.tensor([len(cast(bytes, data)) if self.rank == 0 else 0], dtype=torch.int64, device=self.device)
        self._collective(lambda: dist.broadcast(n, src=0))
        if int(n[0]) == 0:
            return b""
        buf = torch.zeros(int(n[0]), dtype=torch.uint8, device=self.device)
        if self.rank == 0:
            buf.copy_(torch.frombuffer(bytearray(cast(bytes, data)), dtype=torch.uint8))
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


def in_torchrun() -> bool:
    """True inside a worker started by torchrun / the elastic launcher (RANK and WORLD_SIZE set)."""
    return "RANK" in os.environ and "WORLD_SIZE" in os.environ


def timeout_s() -> float:
    """Seconds a rank waits for the others: MNN_DIST_TIMEOUT_S (TIMEOUT_ENV), else DEFAULT_TIMEOUT_S;
    ValueError on a value that is not a positive number."""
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
        dist.init_process_group("nccl" if cuda else "gloo", timeout=datetime.timedelta(seconds=timeout_s()))
    return Comm(rank=rank, world_size=world, local_rank=local, device=device if cuda else "cpu")


def shard_dataset(ds, comm: Comm):
    """This rank's whole sequences of a :class:`mnn_torch.data.store.Dataset` (a contiguous block)."""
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
