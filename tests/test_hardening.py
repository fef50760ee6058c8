"""Crash safety of `mnn train` (Ctrl-C, kill -9, then --resume) and the memory
recurrence of a whole network at coefficients exactly 0 and 1.

The kinematics and solver at exact singularities (q2 = 0, q2 = pi, targets on
the workspace boundary, unreachable targets) are covered in test_planar.py
and test_newton.py, and memory_scan vs memory_loop at a = 0 and a = 1 in
test_memory.py; they are not repeated here.
"""

from __future__ import annotations

import csv
import json
import math
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import torch

import mnn_cli.main as cli_main
from mnn_torch.checkpoint import load_checkpoint
from mnn_torch.config import load_config
from mnn_torch.data.build import build_datasets
from mnn_torch.nn.adjoint import adjoint_gradients
from mnn_torch.nn.loss import sse_loss
from mnn_torch.nn.model import MNN
from mnn_torch.train.trainer import train
from train_events import HANG_S, Events
from conftest import DEBUG, ROOT

MNN_BIN = Path(sys.executable).parent / "mnn"
F64 = torch.float64


pytestmark = pytest.mark.usefixtures("mnn_cache")


def complete_rows(run_dir):
    path = Path(run_dir) / "metrics.csv"
    if not path.exists():
        return []
    with open(path, newline="") as f:
        return [r for r in csv.DictReader(f) if all(r.get(k) for k in ("iteration", "sse", "sset", "eta", "evals", "wall_s"))]


def start_training(run_dir, every, events, iteration, kill=False):
    """`mnn train` in a subprocess that reports on ``events`` when it is about to
    start iteration ``iteration + 1`` (and with ``kill`` then SIGKILLs itself)."""
    # the installed console script; `python -m mnn_cli.main` where it is not installed
    entry = [str(MNN_BIN)] if MNN_BIN.exists() else [sys.executable, "-m", "mnn_cli.main"]
    args = [*entry, "train", str(DEBUG), "--out", str(run_dir),
            "--set", "train.max_iter=1000000", "--set", "train.patience=1000000",
            "--set", f"train.checkpoint_every={every}"]
    env = events.env(dict(os.environ), rank=0, iteration=iteration, kill=kill)
    return subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=ROOT)


@pytest.mark.slow
@pytest.mark.skipif(sys.platform != "linux", reason="train_events: an abstract unix socket and os.waitid")
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["ctrl_c", "sigterm"])
def test_ctrl_c_stops_cleanly_with_exit_0_a_loadable_last_ckpt_and_reason_interrupted(tmp_path, sig):
    run_dir = tmp_path / "run"
    with Events() as events:
        proc = start_training(run_dir, 5, events, iteration=10)
        try:
            events.wait(proc)  # iteration 10 done (and checkpointed), training goes on
            proc.send_signal(sig)
            out, err = proc.communicate(timeout=HANG_S)  # the timeout only guards against a hang
        finally:
            if proc.poll() is None:
                proc.kill()
    assert proc.returncode == 0, err
    assert "Traceback" not in out + err
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["stopped_because"] == "interrupted"
    last = load_checkpoint(run_dir / "last.ckpt")
    assert last.info["stopped_because"] == "interrupted"
    assert last.info["iteration"] == summary["iterations"] >= 10
    assert last.info["sse"] == summary["sse"]
    assert [int(r["iteration"]) for r in complete_rows(run_dir)] == list(range(1, summary["iterations"] + 1))


@pytest.mark.slow
@pytest.mark.skipif(sys.platform != "linux", reason="train_events: an abstract unix socket and os.waitid")
def test_kill_9_loses_at_most_checkpoint_every_iterations_and_resume_finishes_exactly(tmp_path):
    every = 7
    run_dir = tmp_path / "run"
    # SIGKILL 3 iterations after the third checkpoint: mid-interval, work since it unsaved
    with Events() as events:
        proc = start_training(run_dir, every, events, iteration=3 * every + 3, kill=True)
        try:
            events.wait(proc)
            proc.communicate(timeout=HANG_S)
        finally:
            if proc.poll() is None:
                proc.kill()
    assert proc.returncode == -signal.SIGKILL
    saved = load_checkpoint(run_dir / "last.ckpt").info["iteration"]
    logged = int(complete_rows(run_dir)[-1]["iteration"])
    assert saved == 3 * every, saved  # the last checkpoint before the kill, intact
    assert saved <= logged <= saved + every, (saved, logged)  # the work lost is at most one checkpoint interval

    goal = saved + 10
    code = None
    try:
        cli_main.main(["train", str(DEBUG), "--out", str(run_dir), "--set", f"train.max_iter={goal}",
                       "--set", "train.patience=1000000", "--set", f"train.checkpoint_every={every}",
                       "--resume", str(run_dir / "last.ckpt"), "--json"])
    except SystemExit as e:
        code = e.code
    assert code == 0
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["iterations"] == goal and summary["stopped_because"] == "max_iter", summary
    assert [int(r["iteration"]) for r in complete_rows(run_dir)] == list(range(1, goal + 1))

    # ... and it is the run that was never killed
    cfg = load_config(DEBUG, [f"train.max_iter={goal}", "train.patience=1000000", f"train.checkpoint_every={every}"])
    tr, te, _ = build_datasets(cfg)
    straight = train(cfg, tr, te, tmp_path / "straight", make_plot=False)
    assert straight.summary["sse"] == summary["sse"]
    assert [r["sse"] for r in complete_rows(tmp_path / "straight")] == [r["sse"] for r in complete_rows(run_dir)]


def test_ctrl_c_before_training_starts_is_one_line_and_exit_130(tmp_path, monkeypatch, capsys):
    import mnn_torch.data.build as data_mod

    def interrupted(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(data_mod, "build_datasets", interrupted)
    with pytest.raises(SystemExit) as e:
        cli_main.main(["train", str(DEBUG), "--out", str(tmp_path)])
    assert e.value.code == 130
    err = capsys.readouterr().err
    assert err.splitlines() == ["error: interrupted"]


# -------------------------------------------- memory coefficients at the ends
@pytest.mark.parametrize("theta", [math.inf, -math.inf], ids=["M=1", "M=0"])
@pytest.mark.parametrize("delay", [1, 0])
def test_network_with_memory_coefficients_exactly_0_or_1_is_finite_and_its_paths_agree(theta, delay):
    torch.manual_seed(0)
    u = torch.randn(2, 9, 3, dtype=F64)
    y = torch.randn(2, 9, 3, dtype=F64)
    outs, grads = {}, {}
    for parallel in (True, False):
        model = MNN(3, [4, 5], 3, memory_delay=delay, parallel=parallel).double()
        torch.manual_seed(1)
        model.reset_parameters()
        with torch.no_grad():
            for stage in model.stages:
                stage.memory.theta.fill_(theta)
        assert all(((s.memory.coefficient == 1.0) if theta > 0 else (s.memory.coefficient == 0.0)).all() for s in model.stages)
        out, _ = model(u)
        state, steps = model.init_state(2), []
        for k in range(u.shape[1]):
            o, state = model.step(u[:, k], state)
            steps.append(o)
        torch.testing.assert_close(torch.stack(steps, 1), out, rtol=0, atol=1e-12)
        sse_loss(out, y).backward()
        auto = {n: p.grad for n, p in model.named_parameters()}
        _, adj = adjoint_gradients(model, u, y)
        for n in auto:
            assert torch.isfinite(auto[n]).all() and torch.isfinite(adj[n]).all(), n
            torch.testing.assert_close(adj[n], auto[n], rtol=1e-10, atol=1e-12, msg=n)
        outs[parallel], grads[parallel] = out.detach(), auto
    torch.testing.assert_close(outs[True], outs[False], rtol=0, atol=1e-12)
    for n in grads[True]:
        torch.testing.assert_close(grads[True][n], grads[False][n], rtol=1e-10, atol=1e-12)
    if theta > 0:
        # M = 1 from a zero state: the input memory never fills (W^0 = 0), so the output is constant
        torch.testing.assert_close(outs[True], outs[True][:, :1].expand_as(outs[True]), rtol=0, atol=1e-12)
