"""The trainer: exact resume, determinism, run-folder outputs, stop
criteria, NaN/Inf handling, adjoint vs autograd, and the SSE it reports.

All runs use the debug preset (60/30 points, hidden [6]) so each takes well
under a second.
"""

from __future__ import annotations

import csv
import json
import math
import signal
from pathlib import Path

import numpy as np
import pytest
import torch

import mnn_torch.train.trainer as train_mod
from mnn_torch.checkpoint import load_checkpoint
from mnn_torch.checkpoint import load_model
from mnn_torch.train.trainer import TrainError, train
from conftest import debug_config as cfg_of

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


pytestmark = pytest.mark.usefixtures("mnn_cache")


def run(sets, out, *overrides, **kw):
    kw.setdefault("make_plot", False)
    return train(cfg_of(*overrides), sets[0], sets[1], out, **kw)


def metric_rows(run_dir):
    with open(Path(run_dir) / "metrics.csv", newline="") as f:
        return list(csv.DictReader(f))


def weights(ckpt):
    return load_checkpoint(ckpt).model


def assert_same_weights(a, b):
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k


OPTIMIZERS = [
    ("goldstein", "sd"),
    ("goldstein", "lbfgs"),
    ("lbfgs", "sd"),  # torch.optim.LBFGS
    ("adam", "sd"),
]


# ------------------------------------------------------------------ resume
@pytest.mark.slow
@pytest.mark.parametrize("optimizer, direction", OPTIMIZERS)
def test_resume_from_last_ckpt_reaches_the_same_sse_and_weights_bit_for_bit(sets, tmp_path, optimizer, direction):
    opts = [f"train.optimizer={optimizer}", f"train.goldstein.direction={direction}", "train.checkpoint_every=5"]
    straight = run(sets, tmp_path / "a", *opts, "train.max_iter=20")
    first = run(sets, tmp_path / "b", *opts, "train.max_iter=10")
    assert first.summary["iterations"] == 10
    resumed = run(sets, tmp_path / "b", *opts, "train.max_iter=20", resume=tmp_path / "b" / "last.ckpt")

    assert resumed.summary["iterations"] == straight.summary["iterations"] == 20
    assert resumed.summary["sse"] == straight.summary["sse"]
    assert resumed.summary["sset"] == straight.summary["sset"]
    assert resumed.summary["evaluations"] == straight.summary["evaluations"]
    assert_same_weights(weights(tmp_path / "a" / "last.ckpt"), weights(tmp_path / "b" / "last.ckpt"))
    # the whole trajectory, not only the end point (wall_s naturally differs)
    keep = ("iteration", "sse", "sset", "eta", "evals")
    a = [tuple(r[k] for k in keep) for r in metric_rows(tmp_path / "a")]
    b = [tuple(r[k] for k in keep) for r in metric_rows(tmp_path / "b")]
    assert a == b and len(a) == 20


@pytest.mark.slow
def test_resume_after_a_crash_discards_rows_past_the_checkpoint_and_matches_a_straight_run(sets, tmp_path):
    straight = run(sets, tmp_path / "a", "train.checkpoint_every=5", "train.max_iter=20")

    def crash(it, total, sse):
        if it == 13:
            raise RuntimeError("simulated crash")

    with pytest.raises(RuntimeError, match="simulated crash"):
        run(sets, tmp_path / "b", "train.checkpoint_every=5", "train.max_iter=20", progress=crash)
    assert load_checkpoint(tmp_path / "b" / "last.ckpt").info["iteration"] == 10
    resumed = run(sets, tmp_path / "b", "train.checkpoint_every=5", "train.max_iter=20", resume=tmp_path / "b" / "last.ckpt")
    assert resumed.summary["sse"] == straight.summary["sse"]
    assert [r["iteration"] for r in metric_rows(tmp_path / "b")] == [str(i) for i in range(1, 21)]
    assert [r["sse"] for r in metric_rows(tmp_path / "b")] == [r["sse"] for r in metric_rows(tmp_path / "a")]


def test_resume_drops_a_metrics_row_cut_short_by_a_crash(sets, tmp_path):
    run(sets, tmp_path, "train.checkpoint_every=5", "train.max_iter=10")
    with open(tmp_path / "metrics.csv", "a") as f:
        f.write("1")  # "1" of "11,..." half written when the process died
    run(sets, tmp_path, "train.checkpoint_every=5", "train.max_iter=12", resume=tmp_path / "last.ckpt")
    rows = metric_rows(tmp_path)
    assert [r["iteration"] for r in rows] == [str(i) for i in range(1, 13)]
    assert all(r["sse"] for r in rows)


def test_resume_from_a_checkpoint_whose_config_has_the_flat_train_keys(sets, tmp_path):
    """A checkpoint's stored config with the optimizer settings as flat train keys (OLD_KEYS)
    resumes as the same run."""
    from mnn_torch.checkpoint import save_checkpoint
    from mnn_torch.config import OLD_KEYS

    opts = ["train.optimizer=adam", "train.adam.lr=0.02", "train.checkpoint_every=2"]
    straight = run(sets, tmp_path / "a", *opts, "train.max_iter=4")
    run(sets, tmp_path / "b", *opts, "train.max_iter=2")
    ck = load_checkpoint(tmp_path / "b" / "last.ckpt")
    flat = ck.info["config"]["train"]
    for old, new in OLD_KEYS.items():
        _, group, name = new.split(".")
        flat[old.split(".", 1)[1]] = flat[group].pop(name)
    for group in {new.split(".")[1] for new in OLD_KEYS.values()}:
        assert flat.pop(group) == {}
    assert flat["lr"] == 0.02
    save_checkpoint(tmp_path / "b" / "last.ckpt", ck)
    resumed = run(sets, tmp_path / "b", *opts, "train.max_iter=4", resume=tmp_path / "b" / "last.ckpt")
    assert resumed.summary["sse"] == straight.summary["sse"] and resumed.summary["iterations"] == 4
    assert_same_weights(weights(tmp_path / "a" / "last.ckpt"), weights(tmp_path / "b" / "last.ckpt"))


def test_resume_with_a_different_model_config_is_refused(sets, tmp_path):
    run(sets, tmp_path, "train.max_iter=2")
    with pytest.raises(TrainError, match="different 'model' config"):
        run(sets, tmp_path, "train.max_iter=4", "model.hidden=[7]", resume=tmp_path / "last.ckpt")


def test_resume_from_a_corrupt_file_is_a_train_error(sets, tmp_path):
    bad = tmp_path / "bad.ckpt"
    bad.write_bytes(b"\x00" * 64)
    with pytest.raises(TrainError, match="not a readable mnn-torch checkpoint"):
        run(sets, tmp_path / "run", resume=bad)


# ------------------------------------------------------------ determinism
@pytest.mark.slow
def test_same_config_and_seed_give_bit_identical_sse_and_another_seed_does_not(sets, tmp_path):
    a = run(sets, tmp_path / "a", "train.max_iter=8")
    b = run(sets, tmp_path / "b", "train.max_iter=8")
    c = run(sets, tmp_path / "c", "train.max_iter=8", "train.seed=1")
    assert a.summary["sse"] == b.summary["sse"]
    assert [r["sse"] for r in metric_rows(tmp_path / "a")] == [r["sse"] for r in metric_rows(tmp_path / "b")]
    assert c.summary["sse"] != a.summary["sse"]


# --------------------------------------------------------------- outputs
@pytest.mark.slow
def test_run_folder_holds_summary_one_metrics_row_per_iteration_plot_and_checkpoints(sets, tmp_path):
    res = run(sets, tmp_path, "train.max_iter=7", "train.checkpoint_every=3", make_plot=True)
    summary = json.loads((tmp_path / "summary.json").read_text())
    for key in ("sse", "sset", "iterations", "evaluations", "wall_s", "stopped_because"):
        assert key in summary, key
    assert summary == json.loads(json.dumps(res.summary))
    assert summary["iterations"] == 7 and summary["stopped_because"] == "max_iter"
    assert summary["evaluations"] >= 7
    rows = metric_rows(tmp_path)
    assert [int(r["iteration"]) for r in rows] == list(range(1, 8))
    assert float(rows[-1]["sse"]) == summary["sse"]
    assert sum(int(r["evals"]) for r in rows) == summary["evaluations"]
    png = (tmp_path / "sse.png").read_bytes()
    assert png.startswith(PNG_MAGIC) and len(png) > 1000
    last, best = load_checkpoint(tmp_path / "last.ckpt"), load_checkpoint(tmp_path / "best.ckpt")
    assert last.info["iteration"] == 7 and last.info["stopped_because"] == "max_iter"
    assert best.info["sse"] == summary["best_sse"]


def test_summary_sse_equals_an_independent_recomputation_from_best_ckpt(sets, tmp_path):
    res = run(sets, tmp_path, "train.max_iter=10")
    train_ds = sets[0]
    model, info, cfg = load_model(tmp_path / "best.ckpt")
    assert info["iteration"] == res.summary["iterations"]
    n_out = train_ds.targets.shape[1]
    total = 0.0
    with torch.no_grad():  # each sequence on its own, memory from zero, in numpy
        for s in train_ds.sequence_slices():
            q_hat = model(torch.as_tensor(train_ds.inputs[s])[None])[0][0].numpy()
            total += float((0.5 * (q_hat - train_ds.targets[s]) ** 2).sum())
    assert total / n_out == pytest.approx(res.summary["sse"], rel=1e-12)


# -------------------------------------------------------- stop criteria
def test_large_target_sse_stops_before_the_first_iteration(sets, tmp_path):
    res = run(sets, tmp_path, "train.target_sse=1e6")
    assert res.summary["stopped_because"] == "target_sse"
    assert res.summary["iterations"] == 0 and res.summary["evaluations"] == 0


@pytest.mark.slow
def test_target_sse_stops_once_reached(sets, tmp_path):
    run(sets, tmp_path / "ref", "train.max_iter=20")
    ref = [float(r["sse"]) for r in metric_rows(tmp_path / "ref")]
    target = ref[9]  # the SSE after iteration 10
    res = run(sets, tmp_path / "t", "train.max_iter=20", f"train.target_sse={target!r}")
    assert res.summary["stopped_because"] == "target_sse"
    first_hit = next(i for i, v in enumerate(ref, start=1) if v <= target)
    assert res.summary["iterations"] == first_hit


def test_patience_stops_after_that_many_iterations_without_gain(sets, tmp_path):
    # Adam with a vanishing step leaves the SSE unchanged: every iteration after the first is stale.
    res = run(sets, tmp_path, "train.optimizer=adam", "train.adam.lr=1e-300", "train.patience=3", "train.max_iter=50")
    assert res.summary["stopped_because"] == "patience"
    assert res.summary["iterations"] == 4


def test_time_limit_stops_a_run_part_way(sets, tmp_path, monkeypatch):
    # the trainer's clock (time.perf_counter in mnn_torch.train.trainer) made to advance
    # by one second during each iteration, and not otherwise
    import types

    clock = {"now": 1000.0}
    monkeypatch.setattr(train_mod, "time", types.SimpleNamespace(perf_counter=lambda: clock["now"]))
    iterate = train_mod._Trainer.iterate

    def one_second_iteration(self):
        clock["now"] += 1.0
        return iterate(self)

    monkeypatch.setattr(train_mod._Trainer, "iterate", one_second_iteration)
    res = run(sets, tmp_path, "train.max_iter=1000", "train.time_limit_s=2.5")
    # 2 s < 2.5 s after iteration 2, 3 s >= 2.5 s after iteration 3: the check before iteration 4 stops it
    assert res.summary["stopped_because"] == "time_limit"
    assert res.summary["iterations"] == 3
    assert res.summary["wall_s"] == 3.0 >= 2.5
    assert [float(r["wall_s"]) for r in metric_rows(tmp_path)] == [1.0, 2.0, 3.0]
    assert load_checkpoint(tmp_path / "last.ckpt").info["stopped_because"] == "time_limit"


# ----------------------------------------------------------- NaN / Inf
def test_non_finite_loss_stops_with_non_finite_and_keeps_a_finite_loadable_last_ckpt(sets, tmp_path, monkeypatch):
    real = train_mod.sse_loss
    calls = {"n": 0}

    def poisoned(*a, **k):
        calls["n"] += 1
        loss = real(*a, **k)
        return loss * math.nan if calls["n"] > 40 else loss

    monkeypatch.setattr(train_mod, "sse_loss", poisoned)
    res = run(sets, tmp_path, "train.max_iter=100", "train.checkpoint_every=3")
    assert res.summary["stopped_because"] == "non_finite"
    assert 0 < res.summary["iterations"] < 100
    assert math.isfinite(res.summary["sse"])
    rows = metric_rows(tmp_path)
    assert int(rows[-1]["iteration"]) == res.summary["iterations"]  # the failed step left no row
    assert float(rows[-1]["sse"]) == res.summary["sse"]
    assert all(torch.isfinite(p).all() for p in res.model.parameters())
    last = load_checkpoint(tmp_path / "last.ckpt")
    assert last.info["iteration"] % 3 == 0 and last.info["iteration"] <= res.summary["iterations"]
    assert all(torch.isfinite(v).all() for v in last.model.values())
    assert all(torch.isfinite(v).all() for v in load_checkpoint(tmp_path / "best.ckpt").model.values())


def test_diverging_optimizer_stops_with_non_finite_and_restores_the_last_good_weights(sets, tmp_path):
    res = run(sets, tmp_path, "train.optimizer=adam", "train.adam.lr=1e300", "train.max_iter=10")
    assert res.summary["stopped_because"] == "non_finite"
    assert res.summary["iterations"] == 0
    start = load_checkpoint(tmp_path / "last.ckpt")
    assert start.info["iteration"] == 0
    assert res.summary["sse"] == start.info["sse"]
    assert_same_weights({k: v for k, v in res.model.state_dict().items()}, start.model)


def test_non_finite_initial_sse_is_a_train_error_that_restores_the_sigint_handler(sets, tmp_path, monkeypatch):
    monkeypatch.setattr(train_mod, "sse_loss", lambda *a, **k: torch.tensor(math.inf, dtype=torch.float64))
    before = signal.getsignal(signal.SIGINT)
    with pytest.raises(TrainError, match="initial SSE is not finite"):
        run(sets, tmp_path)
    assert signal.getsignal(signal.SIGINT) is before


def test_dataset_too_large_to_normalise_is_a_train_error(sets, tmp_path):
    train_ds, test_ds = sets
    bad = type(train_ds)(train_ds.inputs, train_ds.targets.copy(), train_ds.q0, train_ds.sequence, train_ds.meta)
    bad.targets[3, 1] = 1e300
    with pytest.raises(TrainError, match="too large to normalise"):
        train(cfg_of(), bad, test_ds, tmp_path, make_plot=False)


# ------------------------------------------------------ gradient paths
@pytest.mark.parametrize("optimizer", ["goldstein", "adam"])
def test_adjoint_gradient_gives_the_autograd_sse_trajectory(sets, tmp_path, optimizer):
    a = run(sets, tmp_path / "a", f"train.optimizer={optimizer}", "train.max_iter=5", "train.gradient=autograd")
    b = run(sets, tmp_path / "b", f"train.optimizer={optimizer}", "train.max_iter=5", "train.gradient=adjoint")
    sa = np.array([float(r["sse"]) for r in metric_rows(tmp_path / "a")])
    sb = np.array([float(r["sse"]) for r in metric_rows(tmp_path / "b")])
    assert len(sa) == len(sb) == 5
    np.testing.assert_allclose(sb, sa, rtol=1e-9, atol=0)
    assert sa[-1] < sa[0]  # the runs did move
    assert a.summary["evaluations"] == b.summary["evaluations"]


@pytest.mark.slow
@pytest.mark.parametrize("resume", [False, True])
def test_a_temp_file_left_by_a_killed_save_does_not_break_training(sets, tmp_path, resume):
    out = tmp_path / "run"
    if resume:
        run(sets, out, "train.max_iter=10", "train.checkpoint_every=5")
    out.mkdir(exist_ok=True)
    leftover = out / ".last.ckpt.abc123.tmp"
    leftover.write_bytes(b"half a checkpoint")
    res = run(sets, out, "train.max_iter=20", "train.checkpoint_every=5",
              resume=(out / "last.ckpt") if resume else None)
    assert res.summary["iterations"] == 20
    assert not leftover.exists()
    assert load_checkpoint(out / "last.ckpt").info["iteration"] == 20


@pytest.mark.slow
def test_best_checkpoint_holds_the_lowest_sse_among_checkpoint_times(sets, tmp_path):
    # Adam with a large step is not monotone: best.ckpt must still be the
    # lowest SSE seen at a checkpoint time (or the end), not the last one.
    out = tmp_path / "adam"
    run(sets, out, "train.optimizer=adam", "train.adam.lr=3.0", "train.max_iter=60", "train.checkpoint_every=5",
        "train.patience=1000")
    rows = metric_rows(out)
    at_ckpt = [float(r["sse"]) for r in rows if int(r["iteration"]) % 5 == 0]
    assert at_ckpt[-1] > min(at_ckpt)  # the run really is non-monotone
    best = load_checkpoint(out / "best.ckpt").info
    assert best["sse"] == pytest.approx(min(at_ckpt), rel=0, abs=0)


# ---------------------------------------------------------------- layering
@pytest.mark.slow
def test_solve_export_evaluate_and_the_cli_import_no_trainer():
    import os
    import subprocess
    import sys

    code = (
        "import sys; import mnn_torch.runtime.network_ik, mnn_torch.export, mnn_torch.paper.evaluate, mnn_torch.checkpoint, mnn_cli.main; "
        "print('mnn_torch.train.trainer' in sys.modules)"
    )
    root = Path(__file__).resolve().parents[1]
    out = subprocess.run([sys.executable, "-c", code], cwd=root, capture_output=True, text=True, check=True,
                         env={**os.environ, "PYTHONPATH": str(root)})
    assert out.stdout.strip() == "False"
