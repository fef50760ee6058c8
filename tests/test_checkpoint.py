"""Checkpoints: no code runs on load, every bad file is one clear
CheckpointError, writes are atomic, and a checkpoint is not used with another
arm's data."""

from __future__ import annotations

import pickle
import random
from pathlib import Path

import pytest
import torch

import mnn_torch.checkpoint as ckpt_mod
import mnn_torch.io as io_mod
from mnn_torch.checkpoint import FORMAT, FORMAT_VERSION, Checkpoint, CheckpointError, load_checkpoint, load_model, save_checkpoint
from mnn_torch.config import config_from_dict, load_config
from mnn_torch.data.build import build_datasets
from mnn_torch.paper.evaluate import evaluate_checkpoint
from conftest import DEBUG, train_run


pytestmark = pytest.mark.usefixtures("mnn_cache")


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    return train_run(tmp_path_factory, "ckpt-run", load_config(DEBUG, ["train.max_iter=6", "train.checkpoint_every=3"]))


@pytest.fixture
def real(run_dir):
    return run_dir / "last.ckpt"


def small_ckpt(value: float = 1.0) -> Checkpoint:
    return Checkpoint(
        info={"kind": "test", "value": value},
        model={"w": torch.full((3, 2), value, dtype=torch.float64)},
        optimizer={"state": {0: {"step": torch.tensor(4.0)}}, "param_groups": [{"lr": 0.1, "params": [0]}]},
        rng=torch.get_rng_state(),
    )


def leftovers(folder: Path) -> list:
    return sorted(p.name for p in folder.iterdir() if p.name.endswith(".tmp"))


# --------------------------------------------------------------- round trip
def test_save_then_load_returns_the_same_info_tensors_optimizer_and_rng(tmp_path):
    ck = small_ckpt(2.5)
    save_checkpoint(tmp_path / "a.ckpt", ck)
    got = load_checkpoint(tmp_path / "a.ckpt")
    assert got.info == ck.info
    assert torch.equal(got.model["w"], ck.model["w"]) and got.model["w"].dtype == torch.float64
    assert torch.equal(got.optimizer["state"][0]["step"], torch.tensor(4.0))
    assert got.optimizer["param_groups"] == ck.optimizer["param_groups"]
    assert torch.equal(got.rng, ck.rng)
    assert leftovers(tmp_path) == []


def test_load_model_restores_float64_weights_bit_for_bit(run_dir):
    stored = load_checkpoint(run_dir / "best.ckpt").model
    model, info, cfg = load_model(run_dir / "best.ckpt")
    got = model.state_dict()
    assert got.keys() == stored.keys()
    for k in stored:
        assert got[k].dtype == torch.float64
        assert torch.equal(got[k], stored[k]), k


# ---------------------------------------------------------- pickle payloads
class _Payload:
    """Unpickling this calls open(marker, "w"): it creates the marker file."""

    def __init__(self, marker: Path):
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


def _write_torch(path, marker):
    torch.save({"format": FORMAT, "version": FORMAT_VERSION, "info": "{}", "model": {}, "x": _Payload(marker)}, path)


def _write_pickle(protocol):
    def write(path, marker):
        with open(path, "wb") as f:
            pickle.dump({"format": FORMAT, "payload": _Payload(marker)}, f, protocol=protocol)

    return write


@pytest.mark.parametrize(
    "write",
    [_write_torch, _write_pickle(0), _write_pickle(2), _write_pickle(pickle.HIGHEST_PROTOCOL)],
    ids=["torch.save", "pickle-0", "pickle-2", "pickle-highest"],
)
def test_file_with_a_pickle_payload_is_refused_and_its_code_never_runs(tmp_path, write):
    bad, marker = tmp_path / "evil.ckpt", tmp_path / "marker"
    write(bad, marker)
    with pytest.raises(CheckpointError) as e:
        load_checkpoint(bad)
    assert str(bad) in str(e.value)
    assert not marker.exists()
    # the payload is live: an unrestricted unpickler does create the marker
    armed = tmp_path / "armed.ckpt"
    write(armed, tmp_path / "marker2")
    try:
        torch.load(armed, weights_only=False)
    except Exception:  # noqa: BLE001 - the plain pickle files are not torch archives
        with open(armed, "rb") as f:
            pickle.load(f)
    assert (tmp_path / "marker2").exists()


def test_payload_refusal_names_the_possible_code_payload(tmp_path):
    _write_torch(tmp_path / "evil.ckpt", tmp_path / "marker")
    with pytest.raises(CheckpointError, match="refused.*possible code payload"):
        load_checkpoint(tmp_path / "evil.ckpt")


# -------------------------------------------------------------- bad files
def _truncated(path, real):
    data = real.read_bytes()
    path.write_bytes(data[: len(data) // 2])


def _version(v):
    def make(path, real):
        payload = torch.load(real, weights_only=True)
        payload["version"] = v
        torch.save(payload, path)

    return make


def _field(key, value):
    def make(path, real):
        payload = torch.load(real, weights_only=True)
        payload[key] = value
        torch.save(payload, path)

    return make


BAD_FILES = {
    "truncated": (_truncated, "not a readable mnn-torch checkpoint"),
    "random-bytes": (lambda p, r: p.write_bytes(random.Random(0).randbytes(4096)), "not a readable mnn-torch checkpoint"),
    "empty": (lambda p, r: p.write_bytes(b""), "not a readable mnn-torch checkpoint"),
    "text": (lambda p, r: p.write_text("name: debug\n"), "not a readable mnn-torch checkpoint"),
    "version-999": (_version(999), "format version 999 is not supported"),
    "version-true": (_version(True), "format version True is not supported"),
    "version-str": (_version("1"), "format version '1' is not supported"),
    "other-format": (_field("format", "something-else"), "not an mnn-torch checkpoint"),
    "not-a-dict": (lambda p, r: torch.save([1, 2, 3], p), "not an mnn-torch checkpoint"),
    "info-not-json": (_field("info", "{not json"), "corrupt contents"),
    "model-not-tensors": (_field("model", {"w": 1.0}), "corrupt contents"),
    "rng-not-tensor": (_field("rng", [1, 2]), "corrupt contents"),
}


@pytest.mark.parametrize("name", list(BAD_FILES))
def test_bad_file_is_a_checkpoint_error_with_a_clear_one_line_message(tmp_path, real, name):
    make, fragment = BAD_FILES[name]
    path = tmp_path / f"{name}.ckpt"
    make(path, real)
    with pytest.raises(CheckpointError) as e:
        load_checkpoint(path)
    msg = str(e.value)
    assert fragment in msg and str(path) in msg
    assert "\n" not in msg


def test_directory_and_missing_path_are_checkpoint_errors(tmp_path):
    with pytest.raises(CheckpointError, match="is a directory"):
        load_checkpoint(tmp_path)
    with pytest.raises(CheckpointError, match="checkpoint file not found"):
        load_checkpoint(tmp_path / "missing.ckpt")


def test_valid_file_without_a_model_description_is_refused_by_load_model(tmp_path, real):
    ck = load_checkpoint(real)
    save_checkpoint(tmp_path / "x.ckpt", Checkpoint({**ck.info, "model_config": {"kind": "nope"}}, ck.model, None, None))
    with pytest.raises(CheckpointError, match="does not describe a valid model"):
        load_model(tmp_path / "x.ckpt")


# ------------------------------------------------------------ atomic save
def _interrupting_save(exc):
    def partial_save(obj, f, *a, **k):
        f.write(b"PK\x03\x04 half a checkpoint")
        f.flush()
        raise exc

    return partial_save


@pytest.mark.parametrize("exc", [OSError("disk full"), KeyboardInterrupt()], ids=["OSError", "KeyboardInterrupt"])
def test_save_interrupted_mid_write_leaves_the_previous_file_intact_and_no_temp_file(tmp_path, monkeypatch, exc):
    target = tmp_path / "last.ckpt"
    save_checkpoint(target, small_ckpt(1.0))
    before = target.read_bytes()
    monkeypatch.setattr(ckpt_mod.torch, "save", _interrupting_save(exc))
    with pytest.raises(type(exc)):
        save_checkpoint(target, small_ckpt(2.0))
    monkeypatch.undo()
    assert target.read_bytes() == before
    assert load_checkpoint(target).info["value"] == 1.0
    assert leftovers(tmp_path) == [] and sorted(p.name for p in tmp_path.iterdir()) == ["last.ckpt"]


def test_save_failing_at_the_rename_leaves_the_previous_file_intact_and_no_temp_file(tmp_path, monkeypatch):
    target = tmp_path / "last.ckpt"
    save_checkpoint(target, small_ckpt(1.0))
    before = target.read_bytes()

    def failing_replace(src, dst):
        raise OSError("rename failed")

    monkeypatch.setattr(io_mod.os, "replace", failing_replace)
    with pytest.raises(OSError, match="rename failed"):
        save_checkpoint(target, small_ckpt(2.0))
    monkeypatch.undo()
    assert target.read_bytes() == before
    assert load_checkpoint(target).info["value"] == 1.0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["last.ckpt"]


def test_a_completed_save_replaces_the_file(tmp_path):
    target = tmp_path / "last.ckpt"
    save_checkpoint(target, small_ckpt(1.0))
    save_checkpoint(target, small_ckpt(3.0))
    assert load_checkpoint(target).info["value"] == 3.0
    assert leftovers(tmp_path) == []


# ------------------------------------------------------------- other arm
def test_checkpoint_of_one_arm_is_refused_with_a_dataset_of_another_arm(tmp_path, run_dir):
    other = config_from_dict({"arm": {"lengths": [2.0, 0.5, 0.5]},
                              "data": {"train_points": 30, "test_points": 15, "sequence_length": 10}})
    build_datasets(other, out_dir=tmp_path / "other")
    with pytest.raises(CheckpointError, match=r"arm \[2\.0, 0\.5, 0\.5\] does not match the checkpoint's arm \[2\.0, 1\.0, 0\.5\]"):
        evaluate_checkpoint(run_dir / "best.ckpt", data_dir=tmp_path / "other", plots=False)


def test_atomic_write_follows_the_umask_and_leaves_no_temp_file(tmp_path):
    import os

    from mnn_torch.checkpoint import atomic_write

    old = os.umask(0o027)
    try:
        p = atomic_write(tmp_path / "f.bin", lambda f: f.write(b"abc"))
    finally:
        os.umask(old)
    assert p.read_bytes() == b"abc"
    assert (p.stat().st_mode & 0o777) == 0o640
    assert [q.name for q in tmp_path.iterdir()] == ["f.bin"]
