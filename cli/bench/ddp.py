"""The ``ddp`` section of `mnn bench` (:func:`bench_ddp`): data-parallel training
(mnn_torch.train.distributed) on the large preset (configs/large.yaml, 30-30 network) with its
training set raised to 200k points (planar), Goldstein/L-BFGS in float64: iterations per second
of 1 rank x 2 threads against 2 ranks x 1 thread (gloo over loopback), the all-reduce share of an
iteration, the all-reduce latency, time at the model's size and bandwidth, and the projection to
8 machines.
"""

from __future__ import annotations

import math
import os
import tempfile
import time
from pathlib import Path
from typing import Optional

import numpy as np
import torch

from mnn_torch.config import Config, config_from_dict, load_config
from mnn_torch.data.build import build_datasets

from .common import REPO_PAPER, machine_info, paper_config


def large_config() -> Config:
    """configs/large.yaml (the largest preset: 30-30 network) when present, else the paper config."""
    path = REPO_PAPER.parent / "large.yaml"
    return load_config(path) if path.exists() else paper_config()[0]


# ----------------------------------------------------------- data-parallel
#: Assumed figures of a real cluster network for the 8-machine projection
#: (10 GbE: ~50 us per message, 1.25 GB/s); loopback gives the best case.
NETWORK_10GBE = {"latency_s": 50e-6, "bandwidth_Bps": 1.25e9}


def _ddp_config(cfg: Config, points: Optional[int], iterations: int) -> Config:
    from mnn_torch.config import config_to_dict

    d = config_to_dict(cfg)
    if points is not None:
        d["data"]["train_points"] = points
    d["train"].update(optimizer="goldstein", dtype="float64", device="cpu", max_iter=iterations,
                      checkpoint_every=iterations, patience=iterations + 1, target_sse=None, time_limit_s=None)
    d["train"]["goldstein"]["direction"] = "lbfgs"
    return config_from_dict(d)


def _iteration_s(run_dir: Path) -> tuple[float, int, list]:
    """(seconds per iteration, evaluations, SSE per iteration) from metrics.csv:
    the wall_s of the last row is the time of all iterations (saves excluded)."""
    import csv

    with open(run_dir / "metrics.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    return float(rows[-1]["wall_s"]) / len(rows), sum(int(r["evals"]) for r in rows), [float(r["sse"]) for r in rows]


def _time_allreduce(numel: int, repeats: int) -> float:
    """Median seconds of one all-reduce of ``numel`` float64 on the current group."""
    import torch.distributed as dist

    t = torch.ones(numel, dtype=torch.float64)
    for _ in range(3):
        dist.all_reduce(t)
    times = []
    for _ in range(repeats):
        dist.barrier()
        t0 = time.perf_counter()
        dist.all_reduce(t)
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def _ddp_worker(cfg_dict: dict, train_ds, test_ds, out: str, repeats: int) -> Optional[dict]:
    """One rank of the 2 x 1-thread run, then the all-reduce micro-benchmarks."""
    import torch.distributed as dist

    from mnn_torch.train.distributed import init_from_env
    from mnn_torch.train.trainer import train

    torch.set_num_threads(1)
    comm = init_from_env()
    try:
        cfg = config_from_dict(cfg_dict)
        res = train(cfg, train_ds, test_ds, out, make_plot=False, comm=comm)
        numel = res.summary["parameters"] + 1  # the loss and every gradient, as the closure sends them
        small = _time_allreduce(1, repeats)
        model = _time_allreduce(numel, repeats)
        big_numel = 1 << 20  # 8 MiB
        big = _time_allreduce(big_numel, max(3, repeats // 20))
        if comm.rank != 0:
            return None
        return {"reduce_s": comm.reduce_s, "reduce_calls": comm.reduce_calls, "numel": numel,
                "small_s": small, "model_s": model, "big_s": big, "big_bytes": big_numel * 8}
    finally:
        dist.destroy_process_group()


def _ring_allreduce_s(ranks: int, nbytes: float, latency_s: float, bandwidth_Bps: float) -> float:
    """Ring all-reduce time: 2 (P-1) messages, each rank sends 2 (P-1)/P of the data."""
    return 2 * (ranks - 1) * latency_s + 2 * (ranks - 1) / ranks * nbytes / bandwidth_Bps


def _projection_8_machines(compute_1: float, evals_per_iter: float, nbytes: float, alpha: float, beta: float) -> dict:
    """An iteration on 8 machines from one thread's compute time ``compute_1`` and the all-reduces
    of an iteration (``evals_per_iter`` of ``nbytes`` each), over loopback (latency ``alpha``,
    bandwidth ``beta``) and over the assumed :data:`NETWORK_10GBE`."""

    def projected(ranks: int, latency_s: float, bandwidth_Bps: float) -> float:
        # the E loss/gradient all-reduces plus 3 one-value ones (SSE, SSET, stop flags)
        comm = evals_per_iter * _ring_allreduce_s(ranks, nbytes, latency_s, bandwidth_Bps)
        comm += 3 * _ring_allreduce_s(ranks, 8, latency_s, bandwidth_Bps)
        return compute_1 / ranks + comm

    def speedup(latency_s, bandwidth_Bps):
        t8 = projected(8, latency_s, bandwidth_Bps)
        return {"iteration_s": t8, "speedup_vs_1_thread": compute_1 / t8,
                "allreduce_share": 1 - (compute_1 / 8) / t8}

    return {
        "model": "t(P) = t_compute(1 thread)/P + (E + 3) ring all-reduces of 2(P-1) messages",
        "compute_1_thread_s": compute_1,
        "loopback": speedup(alpha, beta),
        "10GbE": {**speedup(NETWORK_10GBE["latency_s"], NETWORK_10GBE["bandwidth_Bps"]), "assumed": NETWORK_10GBE},
    }


def bench_ddp(cfg: Config, points: Optional[int], iterations: int, repeats: int = 200) -> dict:
    """Goldstein/L-BFGS iterations per second, 1 rank x 2 threads against 2
    ranks x 1 thread (gloo, loopback) on the same set, config and seed, the
    all-reduce share of an iteration, the loopback all-reduce latency and
    bandwidth, and what they imply for 8 machines."""
    from torch.distributed.launcher.api import LaunchConfig, elastic_launch

    from mnn_torch.train.trainer import train

    dcfg = _ddp_config(cfg, points, iterations)
    with tempfile.TemporaryDirectory() as tmp:
        train_ds, test_ds, _ = build_datasets(dcfg, cache_dir=Path(tmp), use_cache=False)
        load_before = machine_info()["load_average_1m"]
        before = torch.get_num_threads()
        torch.set_num_threads(2)
        try:
            train(dcfg, train_ds, test_ds, Path(tmp) / "one", make_plot=False)
        finally:
            torch.set_num_threads(before)
        t1, evals1, sse1 = _iteration_s(Path(tmp) / "one")
        from mnn_torch.config import config_to_dict

        lc = LaunchConfig(min_nodes=1, max_nodes=1, nproc_per_node=2, rdzv_backend="c10d", rdzv_endpoint="localhost:0",
                          run_id=f"mnn-bench-{os.getpid()}", max_restarts=0, monitor_interval=0.1)
        net = elastic_launch(lc, _ddp_worker)(config_to_dict(dcfg), train_ds, test_ds, str(Path(tmp) / "two"), repeats)[0]
        t2, evals2, sse2 = _iteration_s(Path(tmp) / "two")
        load_after = machine_info()["load_average_1m"]
    reduce_per_iter = net["reduce_s"] / iterations
    # loopback: 2 ranks make one ring of 2 messages; alpha from the 1-value
    # all-reduce, beta from the 8 MiB one
    alpha = net["small_s"] / 2
    beta = net["big_bytes"] / max(net["big_s"] - 2 * alpha, 1e-12)
    evals_per_iter = evals2 / iterations
    compute_1 = 2 * (t2 - reduce_per_iter)  # one thread, the whole set, one iteration
    nbytes = net["numel"] * 8
    return {
        "set": {"train_points": len(train_ds), "sequences": len(train_ds.sequence_slices()),
                "hidden": list(dcfg.model.hidden), "parameters": net["numel"] - 1, "allreduce_bytes": nbytes},
        "iterations": iterations,
        "evaluations_per_iteration": evals_per_iter,
        "same_trajectory": evals1 == evals2 and all(math.isfinite(a) and math.isfinite(b) and abs(a - b) <= 1e-10 * max(abs(a), abs(b))
                                                  for a, b in zip(sse1, sse2)),
        "one_rank_two_threads_it_per_s": 1 / t1,
        "two_ranks_one_thread_it_per_s": 1 / t2,
        "two_ranks_vs_two_threads": t1 / t2,
        "allreduce_share": reduce_per_iter / t2,
        "allreduce_latency_us": 1e6 * net["small_s"],
        "allreduce_model_us": 1e6 * net["model_s"],
        "allreduce_bandwidth_GBps": beta / 1e9,
        "projection_8_machines": _projection_8_machines(compute_1, evals_per_iter, nbytes, alpha, beta),
        "conditions": {"load_average_1m_before": load_before, "load_average_1m_after": load_after,
                       "cores_usable": machine_info()["cores_usable"], "backend": "gloo", "dtype": "float64",
                       "optimizer": "goldstein/lbfgs"},
    }
