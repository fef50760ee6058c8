"""Data-parallel training and dataset builds: 2 gloo ranks on CPU
against the 1-rank run, the sharding, and the faults (a killed rank, SIGTERM).

The 2-rank runs start real processes through torch.distributed's elastic
launcher; each takes a few seconds, so the few that exist do as much as they
can per launch.
"""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from mnn_cli.main import app
from mnn_torch.checkpoint import load_checkpoint
from mnn_torch.config import config_to_dict, load_config
from mnn_torch.data.build import build_datasets
from mnn_torch.train.distributed import Comm, shard_dataset
from mnn_torch.train.trainer import TrainError, train
from conftest import DEBUG, ROOT, debug_config as cfg_of

RUNS = {  # name: overrides; float64 is the debug preset's dtype
    "goldstein-lbfgs": ["train.optimizer=goldstein", "train.direction=lbfgs", "train.max_iter=12", "train.checkpoint_every=6"],
    "adam": ["train.optimizer=adam", "train.lr=0.05", "train.max_iter=12", "train.checkpoint_every=6"],
}
# Minibatch epochs: each rank draws from its own shard (3 sequences of 10
# points each here), so the run is not the 1-rank one; the ranks must still
# take the same steps (2 batches of 2 sequences per epoch, the odd shard
# wrapping around) and hold the same weights.
MINIBATCH = {"adam-minibatch": ["train.optimizer=adam", "train.lr=0.05", "train.max_iter=6", "train.batch_points=20",
                                "train.lr_schedule=cosine", "train.checkpoint_every=3"]}


def sse_rows(run_dir):
    with open(Path(run_dir) / "metrics.csv", newline="") as f:
        return [(int(r["iteration"]), float(r["sse"]), int(r["evals"])) for r in csv.DictReader(f)]


def flat_weights(model) -> bytes:
    return b"".join(p.detach().cpu().numpy().tobytes() for p in model.parameters())


def dataset_bytes(ds) -> dict:
    meta = {k: v for k, v in ds.meta.items() if k != "solve_s"}  # solve_s: the build's wall time
    return {"inputs": ds.inputs.tobytes(), "targets": ds.targets.tobytes(), "q0": ds.q0.tobytes(),
            "sequence": ds.sequence.tobytes(), "meta": json.dumps(meta, sort_keys=True)}


# --------------------------------------------------------------- sharding
@pytest.mark.parametrize("world", [1, 2, 3, 7])
def test_shards_cover_every_item_once_in_order_with_sizes_within_one(world):
    for count in (0, 1, 5, 6, 100):
        parts = [Comm(rank=r, world_size=world).shard(count) for r in range(world)]
        assert [i for p in parts for i in range(p.start, p.stop)] == list(range(count))
        sizes = [p.stop - p.start for p in parts]
        assert max(sizes) - min(sizes) <= 1


def test_dataset_shards_hold_whole_sequences_and_together_the_whole_set(tmp_path):
    train_ds, _, _ = build_datasets(cfg_of(), cache_dir=tmp_path)
    parts = [shard_dataset(train_ds, Comm(rank=r, world_size=4)) for r in range(4)]
    assert np.array_equal(np.concatenate([p.inputs for p in parts]), train_ds.inputs)
    assert np.array_equal(np.concatenate([p.sequence for p in parts]), train_ds.sequence)
    seen = [set(p.sequence.tolist()) for p in parts]
    for a in range(4):
        for b in range(a + 1, 4):
            assert not seen[a] & seen[b]  # no sequence is cut between ranks


class _BlocksInTurn(Comm):
    """All ranks' blocks solved one after the other in this process: the row
    sharding of a dataset build without the processes."""

    def map_rows(self, fn, *tensors):
        import dataclasses

        rows = tensors[0].shape[0]
        parts = [fn(*(t[self.shard(rows, r)] for t in tensors)) for r in range(self.world_size)]
        return type(parts[0])(**{f.name: torch.cat([getattr(p, f.name) for p in parts])
                                 for f in dataclasses.fields(parts[0])})


@pytest.mark.slow
@pytest.mark.parametrize("world", [5])  # blocks of 1-2 train and 0-1 test sequences
def test_solving_the_paths_in_rank_blocks_gives_the_one_batch_bytes(world):
    from mnn_torch.data.build import build_split

    cfg = cfg_of()
    for split in ("train", "test"):
        whole = build_split(cfg, split)
        blocks = build_split(cfg, split, comm=_BlocksInTurn(rank=0, world_size=world))
        assert dataset_bytes(blocks) == dataset_bytes(whole)


def test_a_spatial_build_in_rank_blocks_gives_the_one_batch_bytes():
    from mnn_torch.data.build import build_split

    cfg = load_config(Path(__file__).resolve().parents[1] / "configs" / "debug-spatial.yaml",
                      ["data.train_points=60", "data.test_points=30"])
    for split in ("train", "test"):
        whole = build_split(cfg, split)
        comm = _BlocksInTurn(rank=0, world_size=3)
        calls = []
        comm.map_rows = lambda fn, *t, _m=comm.map_rows: calls.append(1) or _m(fn, *t)
        blocks = build_split(cfg, split, comm=comm)
        assert calls, "the spatial build did not go through the ranks' row sharding"
        assert len(whole) > 0 and dataset_bytes(blocks) == dataset_bytes(whole)


def test_carry_state_cannot_be_split_across_ranks(tmp_path):
    cfg = cfg_of("model.carry_state=true")
    train_ds, test_ds, _ = build_datasets(cfg, cache_dir=tmp_path)
    with pytest.raises(TrainError, match="cannot be split across ranks"):
        train(cfg, train_ds, test_ds, tmp_path / "run", make_plot=False, comm=Comm(rank=0, world_size=2))


# ----------------------------------------------- 2 ranks against 1 rank
def first_evaluation(cfg, train_ds, test_ds, out, comm=None):
    """The training loss and its gradient at the initial weights, summed over the ranks: [loss, *grad]."""
    from mnn_torch.train.distributed import SINGLE
    from mnn_torch.train.trainer import _Trainer

    tr = _Trainer(cfg, train_ds, test_ds, out, comm or SINGLE)
    tr.load_data()
    loss = float(tr.closure().detach())
    return [loss] + [float(v) for p in tr.params for v in p.grad.reshape(-1)]


def _equivalence_worker(cache: str, out: str, resume_from: str) -> dict:
    """One rank: a sharded dataset build, the RUNS, and a resume of a 1-rank checkpoint."""
    from mnn_torch.train.distributed import init_from_env

    torch.set_num_threads(1)
    comm = init_from_env()
    try:
        train_ds, test_ds, _ = build_datasets(cfg_of(), cache_dir=Path(cache), use_cache=False, comm=comm)
        result = {"rank": comm.rank, "data": [dataset_bytes(train_ds), dataset_bytes(test_ds)], "weights": {}}
        result["first_evaluation"] = first_evaluation(cfg_of(*RUNS["goldstein-lbfgs"]), train_ds, test_ds, Path(out) / "eval", comm)
        for name, over in {**RUNS, **MINIBATCH}.items():
            res = train(cfg_of(*over), train_ds, test_ds, Path(out) / name, make_plot=False, comm=comm)
            result["weights"][name] = flat_weights(res.model)
            result.setdefault("evaluations", {})[name] = res.summary["evaluations"]
        res = train(cfg_of(*RUNS["goldstein-lbfgs"]), train_ds, test_ds, Path(out) / "resumed",
                    resume=resume_from, make_plot=False, comm=comm)
        result["weights"]["resumed"] = flat_weights(res.model)

        def sigterm_rank_1(it, total, sse):  # as a scheduler would signal one machine
            if comm.rank == 1 and it == 5:
                os.kill(os.getpid(), signal.SIGTERM)

        res = train(cfg_of("train.max_iter=1000", "train.checkpoint_every=100"), train_ds, test_ds, Path(out) / "signal",
                    make_plot=False, comm=comm, progress=sigterm_rank_1)
        result["signal"] = res.summary
        return result
    finally:
        torch.distributed.destroy_process_group()


@pytest.fixture(scope="module")
def two_ranks(tmp_path_factory):
    """The 1-rank reference runs here, then the same on 2 launched ranks."""
    from torch.distributed.launcher.api import LaunchConfig, elastic_launch

    base = tmp_path_factory.mktemp("ddp")
    train_ds, test_ds, _ = build_datasets(cfg_of(), cache_dir=base / "cache", use_cache=False)
    one = {"first_evaluation": first_evaluation(cfg_of(*RUNS["goldstein-lbfgs"]), train_ds, test_ds, base / "eval1")}
    for name, over in RUNS.items():
        one[name] = train(cfg_of(*over), train_ds, test_ds, base / "one" / name, make_plot=False)
    # a 1-rank run stopped at 6, for the 2 ranks to resume
    train(cfg_of(*RUNS["goldstein-lbfgs"], "train.max_iter=6"), train_ds, test_ds, base / "half", make_plot=False)
    lc = LaunchConfig(min_nodes=1, max_nodes=1, nproc_per_node=2, rdzv_backend="c10d", rdzv_endpoint="localhost:0",
                      run_id="mnn-test-equivalence", max_restarts=0, monitor_interval=0.1)
    res = elastic_launch(lc, _equivalence_worker)(str(base / "cache"), str(base / "two"), str(base / "half" / "last.ckpt"))
    return {"base": base, "one": one, "two": res, "sets": (train_ds, test_ds)}


@pytest.mark.slow
def test_one_evaluation_on_two_ranks_is_the_one_rank_loss_and_gradient_to_rounding(two_ranks):
    """What holds on every machine: one loss and gradient evaluation summed
    over 2 ranks equals the 1-rank one up to the summation order (a few ulps
    relative); the iterations then amplify that rounding (next test)."""
    one = np.array(two_ranks["one"]["first_evaluation"])
    for r in (0, 1):
        two = np.array(two_ranks["two"][r]["first_evaluation"])
        assert two.shape == one.shape and one.size > 10
        assert abs(two[0] - one[0]) <= 1e-14 * abs(one[0])
        assert np.abs(two[1:] - one[1:]).max() <= 1e-13 * np.abs(one[1:]).max()
    assert two_ranks["two"][0]["first_evaluation"] == two_ranks["two"][1]["first_evaluation"]


@pytest.mark.slow
@pytest.mark.parametrize("name", list(RUNS))
def test_two_ranks_match_one_rank_in_sse_at_every_iteration(two_ranks, name):
    """Over 12 iterations the summation-order rounding of each evaluation grows
    but stays within 1e-10 relative (on an AMD CPU 60 iterations of the debug
    preset reached 2.8e-9: over thousands of iterations the runs part)."""
    a = sse_rows(two_ranks["base"] / "one" / name)
    b = sse_rows(two_ranks["base"] / "two" / name)
    assert len(a) == len(b) == 12
    assert [r[0] for r in a] == [r[0] for r in b]
    assert [r[2] for r in a] == [r[2] for r in b]  # the same line-search decisions
    rel = max(abs(x[1] - y[1]) / abs(x[1]) for x, y in zip(a, b))
    assert rel <= 1e-10
    assert a[-1][1] < 0.9 * a[0][1]  # the runs did train


@pytest.mark.slow
@pytest.mark.parametrize("name", list(RUNS) + list(MINIBATCH) + ["resumed"])
def test_every_rank_holds_bit_identical_weights(two_ranks, name):
    w0, w1 = (two_ranks["two"][r]["weights"][name] for r in (0, 1))
    assert w0 == w1
    if name in MINIBATCH:  # 6 sequences over 2 ranks, 2 per batch: 2 steps per epoch on each
        assert [two_ranks["two"][r]["evaluations"][name] for r in (0, 1)] == [6 * 2, 6 * 2]
    if name in RUNS:  # and the 1-rank weights up to summation order
        ref = np.frombuffer(flat_weights(two_ranks["one"][name].model), dtype=np.float64)
        np.testing.assert_allclose(np.frombuffer(w0, dtype=np.float64), ref, rtol=1e-8, atol=1e-10)


@pytest.mark.slow
def test_a_dataset_built_on_two_ranks_is_byte_identical_to_the_one_rank_build(two_ranks):
    train_ds, test_ds = two_ranks["sets"]
    for r in (0, 1):
        assert two_ranks["two"][r]["data"] == [dataset_bytes(train_ds), dataset_bytes(test_ds)]


@pytest.mark.slow
def test_only_rank_0_writes_and_a_one_rank_checkpoint_resumes_on_two_ranks(two_ranks):
    base = two_ranks["base"]
    for name in list(RUNS) + ["resumed"]:
        files = sorted(p.name for p in (base / "two" / name).iterdir())
        assert files == ["best.ckpt", "last.ckpt", "metrics.csv", "summary.json"], files
    straight = sse_rows(base / "one" / "goldstein-lbfgs")
    resumed = sse_rows(base / "two" / "resumed")
    assert [r[0] for r in resumed] == list(range(7, 13))
    rel = max(abs(x[1] - y[1]) / abs(x[1]) for x, y in zip(straight[6:], resumed))
    assert rel <= 1e-10
    assert json.loads((base / "two" / "resumed" / "summary.json").read_text())["ranks"] == 2


@pytest.mark.slow
def test_sigterm_to_one_rank_stops_every_rank_after_that_iteration_with_one_checkpoint(two_ranks):
    for r in (0, 1):
        s = two_ranks["two"][r]["signal"]
        assert s["stopped_because"] == "interrupted" and s["iterations"] == 5
    last = load_checkpoint(two_ranks["base"] / "two" / "signal" / "last.ckpt").info
    assert last["iteration"] == 5 and last["stopped_because"] == "interrupted"
    assert [r[0] for r in sse_rows(two_ranks["base"] / "two" / "signal")] == [1, 2, 3, 4, 5]


# ------------------------------------------------------------------ CLI
def _cli(*args):
    return [sys.executable, "-c", "from mnn_cli.main import main; main()", *args]


@pytest.mark.slow
@pytest.mark.skipif(sys.platform != "linux", reason="train_events: an abstract unix socket and os.waitid")
def test_a_killed_rank_stops_the_run_with_one_line_and_sigterm_stops_all_ranks_with_a_resumable_checkpoint(tmp_path):
    from train_events import HANG_S, Events

    out = tmp_path / "run"
    env = {**os.environ, "MNN_CACHE": str(tmp_path / "cache"), "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
    args = ["train", str(DEBUG), "--out", str(out), "--nproc", "2", "--set", "train.max_iter=100000",
            "--set", "train.patience=100000", "--set", "train.checkpoint_every=5"]
    # Rank 1 is SIGKILLed once every rank has finished iteration 10 (rank 0 has
    # then written row 10 and checkpoint 10) and before iteration 11 starts.
    with Events() as ev:
        proc = subprocess.Popen(_cli(*args), cwd=ROOT, env=ev.env(env, rank=1, iteration=10, kill=True),
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            killed = ev.wait(proc)
            _, err = proc.communicate(timeout=HANG_S)  # the timeout only guards against a hang
        finally:
            if proc.poll() is None:
                proc.kill()
    assert (killed["rank"], killed["iteration"]) == (1, 10)
    assert proc.returncode == 1
    lines = err.strip().splitlines()
    assert len(lines) == 1 and f"rank 1 (pid {killed['pid']})" in lines[0] and "SIGKILL" in lines[0], err
    assert "--resume" in lines[0]
    at_kill = load_checkpoint(out / "last.ckpt").info["iteration"]  # intact
    assert at_kill == 10
    assert [r[0] for r in sse_rows(out)] == list(range(1, 11))  # no rank took another step
    assert not list(out.glob("summary.json"))  # the ranks exited without writing

    # resume on 2 ranks; SIGTERM to the launcher, once rank 0 is past iteration
    # at_kill + 8, stops both after an iteration
    with Events() as ev:
        proc = subprocess.Popen(_cli(*args, "--resume", str(out / "last.ckpt"), "--json"), cwd=ROOT,
                                env=ev.env(env, rank=0, iteration=at_kill + 8),
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            ev.wait(proc)
            proc.send_signal(signal.SIGTERM)
            so, err = proc.communicate(timeout=HANG_S)
        finally:
            if proc.poll() is None:
                proc.kill()
    assert proc.returncode == 0, err
    summary = json.loads(so)
    assert summary["stopped_because"] == "interrupted" and summary["ranks"] == 2
    assert summary["iterations"] >= at_kill + 8
    last = load_checkpoint(out / "last.ckpt").info
    assert last["iteration"] == summary["iterations"] and last["stopped_because"] == "interrupted"
    rows = sse_rows(out)
    assert [r[0] for r in rows] == list(range(1, summary["iterations"] + 1))

    # and the 2-rank checkpoint resumes on 1 rank
    cfg = cfg_of("train.max_iter=100000", "train.patience=100000", "train.checkpoint_every=5")
    d = config_to_dict(cfg)
    d["train"]["max_iter"] = summary["iterations"] + 3
    from mnn_torch.config import config_from_dict

    train_ds, test_ds, _ = build_datasets(cfg, cache_dir=tmp_path / "cache")
    more = train(config_from_dict(d), train_ds, test_ds, out, resume=out / "last.ckpt", make_plot=False)
    assert more.summary["iterations"] == summary["iterations"] + 3 and more.summary["ranks"] == 1


def _failure(exitcode, timestamp, pid, message):
    """What torchelastic's ProcessFailure carries to the launcher's report."""
    from types import SimpleNamespace

    return SimpleNamespace(exitcode=exitcode, timestamp=timestamp, pid=pid, message=message)


def _peer_lost(rank):
    return {"message": f"PeerLost: rank {rank}: lost contact with another rank (Connection closed by peer)",
            "extraInfo": {"py_callstack": "...", "timestamp": "100"}}


@pytest.mark.parametrize("order", ["killed first", "survivor first"])
def test_the_report_names_the_killed_rank_when_the_launchers_sigterm_ends_the_survivor_on_its_way_out(order):
    """Rank 1 is killed; rank 0 records PeerLost (error file, second 100), and
    the launcher's SIGTERM to the survivors ends it before it exits with
    PEER_LOST_EXIT (-15). The launcher noticed rank 1 in the next second (101):
    the report must still name rank 1, whatever the order or the seconds."""
    from mnn_torch.train.launch import _describe

    killed = _failure(-signal.SIGKILL, 101, 22, "Signal 9 (SIGKILL) received by PID 22")
    survivor = _failure(-signal.SIGTERM, 100, 11, _peer_lost(0))
    failures = {1: killed, 0: survivor} if order == "killed first" else {0: survivor, 1: killed}
    e = _describe(failures)
    assert str(e) == "rank 1 (pid 22) was killed by signal SIGKILL; the other ranks stopped"
    assert e.usage is False


def test_the_report_names_a_rank_that_failed_for_its_own_reason_not_the_ranks_that_lost_it():
    from mnn_torch.train.launch import PEER_LOST_EXIT, _describe

    own = _failure(2, 101, 22, {"message": "DatasetError: train.npz: not a dataset", "extraInfo": {}})
    lost = _failure(PEER_LOST_EXIT, 100, 11, _peer_lost(0))
    lost_then_terminated = _failure(-signal.SIGTERM, 100, 33, _peer_lost(2))
    e = _describe({0: lost, 2: lost_then_terminated, 1: own})
    assert str(e) == "rank 1 (pid 22) failed: train.npz: not a dataset; the other ranks stopped"
    assert e.usage is True  # exit code 2: a bad config, dataset or checkpoint
    # only ranks that lost a peer (none reports its own failure): the earliest of them, said as such
    earlier = _failure(-signal.SIGTERM, 99, 33, _peer_lost(2))
    assert str(_describe({0: lost, 2: earlier})) == "rank 2 (pid 33) lost contact with another rank; the other ranks stopped"


def test_nproc_under_torchrun_is_a_usage_error(monkeypatch, tmp_path):
    monkeypatch.setenv("RANK", "0")
    monkeypatch.setenv("WORLD_SIZE", "1")
    res = CliRunner().invoke(app, ["train", str(DEBUG), "--out", str(tmp_path), "--nproc", "2"])
    assert res.exit_code == 2
    assert "torchrun" in res.output


@pytest.mark.parametrize("command", ["ablation", "optimizers"])
def test_sweep_help_says_how_runs_spread_over_workers(command):
    res = CliRunner().invoke(app, [command, "--help"], terminal_width=200)
    assert res.exit_code == 0
    text = " ".join(res.output.split())
    assert "spawn pool" in text and "--nproc" in text
