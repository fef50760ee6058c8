"""The loaders never mislead: every file that is not a
checkpoint (or not a dataset) is the one ``FILE: not a readable mnn-torch
checkpoint (...)`` CheckpointError (``... dataset (...)`` DatasetError),
whatever torch's unpickler or numpy raise inside, and ``mnn eval`` /
``mnn dataset show`` print that one line and exit 2. Loading never runs code.
"""

from __future__ import annotations

import json
import random
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mnn_torch.checkpoint import CheckpointError, load_checkpoint
from mnn_torch.config import load_config
from mnn_torch.data.store import DatasetError, load_dataset
from mnn_torch.checkpoint import load_model
from cli_call import call
from conftest import DEBUG, train_run

CKPT_LINE = "not a readable mnn-torch checkpoint ("
DATA_LINE = "not a readable mnn-torch dataset ("
PASSWD = "".join(f"user{i}:x:{1000 + i}:{1000 + i}:User {i},,,:/home/user{i}:/bin/bash\n" for i in range(12))
LENGTHS = [*range(0, 70), 100, 255, 256, 511, 1000, 1023, 4096, 65537]


pytestmark = pytest.mark.usefixtures("mnn_cache")


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """A tiny trained run: (run folder, dataset folder)."""
    data = tmp_path_factory.mktemp("fuzz-data")
    return train_run(tmp_path_factory, "fuzz-run", load_config(DEBUG, ["train.max_iter=3"]), data_dir=data), data




def assert_one_line(code, out, err, fragment):
    assert "Traceback" not in out + err
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and fragment in lines[0], err
    assert code == 2, (code, err)


def assert_not_a_checkpoint(path: Path):
    with pytest.raises(CheckpointError) as e:
        load_checkpoint(path)
    msg = str(e.value)
    assert msg.startswith(f"{path}: {CKPT_LINE}") and msg.endswith(")") and "\n" not in msg, msg


def assert_not_a_dataset(path: Path):
    with pytest.raises(DatasetError) as e:
        load_dataset(path)
    msg = str(e.value)
    assert msg.startswith(f"{path}: {DATA_LINE}") and msg.endswith(")") and "\n" not in msg, msg


# ------------------------------------------------------------- junk files
def _zip_with(path: Path, members: dict) -> None:
    with zipfile.ZipFile(path, "w") as z:
        for name, data in members.items():
            z.writestr(name, data)


def _torch_save(obj):
    return lambda p: torch.save(obj, p)


JUNK = {
    "passwd": lambda p: p.write_text(PASSWD),
    "two-lines": lambda p: p.write_text("a\nb\n"),
    "one-word": lambda p: p.write_text("hello"),
    "yaml": lambda p: p.write_text(DEBUG.read_text()),
    "json": lambda p: p.write_text(json.dumps({"format": "mnn-torch-checkpoint", "version": 1})),
    "zip-junk": lambda p: _zip_with(p, {"junk.txt": b"\x00\x01junk", "data.pkl": b"not a pickle"}),
    "zip-empty": lambda p: _zip_with(p, {}),
    "zip-header-only": lambda p: p.write_bytes(b"PK\x03\x04" + b"\x00" * 100),
    "pickle-proto-2-prefix": lambda p: p.write_bytes(b"\x80\x02" + bytes(range(50))),
    "pickle-of-list": lambda p: p.write_bytes(b"\x80\x04]\x94(K\x01K\x02e."),
    "torch-list": _torch_save([1, 2, 3]),
    "torch-tensor": _torch_save(torch.zeros(3)),
    "torch-dict": _torch_save({"a": 1}),
    "torch-none": _torch_save(None),
    "npy": lambda p: np.save(open(p, "wb"), np.arange(5)),
}


@pytest.mark.parametrize("name", list(JUNK))
def test_a_junk_file_is_the_one_not_readable_checkpoint_error(tmp_path, name):
    path = tmp_path / f"{name}.ckpt"
    JUNK[name](path)
    assert_not_a_checkpoint(path)


@pytest.mark.parametrize("length", LENGTHS)
def test_random_bytes_of_every_length_are_the_one_not_readable_error(tmp_path, length):
    data = random.Random(length).randbytes(length)
    for prefix in (b"", b"PK\x03\x04", b"\x80\x02", b"\x80\x05"):
        path = tmp_path / f"r{len(prefix)}.ckpt"
        path.write_bytes(prefix + data)
        assert_not_a_checkpoint(path)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.binary(max_size=3000))
def test_any_byte_string_is_the_one_not_readable_error(tmp_path, data):
    path = tmp_path / "h.ckpt"
    path.write_bytes(data)
    assert_not_a_checkpoint(path)


def test_every_truncation_of_a_real_checkpoint_is_the_one_not_readable_error(tmp_path, run):
    real = (run[0] / "last.ckpt").read_bytes()
    cuts = sorted({*range(0, 200, 7), *range(0, len(real), max(1, len(real) // 60))} - {len(real)})
    for cut in cuts:
        path = tmp_path / f"cut{cut}.ckpt"
        path.write_bytes(real[:cut])
        assert_not_a_checkpoint(path)


def _mutate(key, value=None, drop=False):
    def make(path, real):
        payload = torch.load(real, weights_only=True)
        if drop:
            del payload[key]
        else:
            payload[key] = value
        torch.save(payload, path)

    return make


def _info_without(key):
    def make(path, real):
        payload = torch.load(real, weights_only=True)
        info = json.loads(payload["info"])
        del info[key]
        payload["info"] = json.dumps(info)
        torch.save(payload, path)

    return make


NEAR_MISSES = {
    **{f"missing-{k}": _mutate(k, drop=True) for k in ("format", "version", "info", "model", "optimizer", "rng")},
    "version-0": _mutate("version", 0),
    "version-2": _mutate("version", 2),
    "version-float": _mutate("version", 1.0),
    "info-list-json": _mutate("info", "[1, 2]"),
    "info-not-a-string": _mutate("info", 5),
    "model-empty": _mutate("model", {}),
    "model-a-list": _mutate("model", [torch.zeros(2)]),
    "optimizer-a-list": _mutate("optimizer", [1]),
    "rng-float-tensor": _mutate("rng", torch.zeros(4)),
    "info-without-config": _info_without("config"),
    "info-without-model_config": _info_without("model_config"),
    "weights-of-another-shape": _mutate("model", {"stages.0.wm": torch.zeros(2, 2)}),
}


@pytest.mark.parametrize("name", list(NEAR_MISSES))
def test_a_checkpoint_with_a_missing_or_wrong_field_is_the_one_not_readable_error(tmp_path, run, name):
    path = tmp_path / f"{name}.ckpt"
    NEAR_MISSES[name](path, run[0] / "last.ckpt")
    with pytest.raises(CheckpointError) as e:
        load_model(path)  # load_checkpoint, then the model it describes
    msg = str(e.value)
    assert msg.startswith(f"{path}: {CKPT_LINE}") and "\n" not in msg, msg


def test_a_dataset_file_is_not_a_checkpoint_and_a_checkpoint_not_a_dataset(run):
    out, data = run
    assert_not_a_checkpoint(data / "train.npz")
    assert_not_a_dataset(out / "last.ckpt")


def test_a_pickle_payload_never_runs_and_is_the_one_error(tmp_path):
    marker = tmp_path / "marker"

    class Payload:
        def __reduce__(self):
            return (open, (str(marker), "w"))

    path = tmp_path / "evil.ckpt"
    torch.save({"format": "mnn-torch-checkpoint", "version": 1, "info": Payload()}, path)
    assert_not_a_checkpoint(path)
    assert not marker.exists()


# --------------------------------------------------------------- the CLI
CLI_CASES = ["passwd", "two-lines", "zip-junk", "torch-list", "npy", "pickle-of-list"]


@pytest.mark.parametrize("name", CLI_CASES)
def test_mnn_eval_of_a_non_checkpoint_prints_one_line_and_exits_2(tmp_path, name):
    path = tmp_path / name
    JUNK[name](path)
    assert_one_line(*call(["eval", path, "--no-control"]), f"{path}: {CKPT_LINE}")


@pytest.mark.parametrize("name", ["missing-info", "version-2", "info-without-config", "weights-of-another-shape"])
def test_mnn_eval_of_a_near_miss_checkpoint_prints_one_line_and_exits_2(tmp_path, run, name):
    path = tmp_path / f"{name}.ckpt"
    NEAR_MISSES[name](path, run[0] / "last.ckpt")
    assert_one_line(*call(["eval", path, "--no-control"]), f"{path}: {CKPT_LINE}")


def test_mnn_eval_of_random_bytes_and_of_a_dataset_prints_one_line_and_exits_2(tmp_path, run):
    for length in (0, 1, 2, 17, 1000):
        path = tmp_path / f"r{length}"
        path.write_bytes(random.Random(length).randbytes(length))
        assert_one_line(*call(["eval", path, "--no-control"]), f"{path}: {CKPT_LINE}")
    # a dataset is named as one, still one line and exit 2
    assert_one_line(*call(["eval", run[1] / "train.npz", "--no-control"]), "is a dataset file")


# ------------------------------------------------------------- datasets
def _npz(**override):
    def make(path, real):
        with np.load(real, allow_pickle=False) as f:
            arrays = {k: f[k] for k in f.files}
        for k, v in override.items():
            if v is None:
                del arrays[k]
            else:
                arrays[k] = v
        with open(path, "wb") as fh:
            np.savez(fh, **arrays)

    return make


def _meta(**change):
    def make(path, real):
        with np.load(real, allow_pickle=False) as f:
            meta = json.loads(str(f["meta"]))
        for k, v in change.items():
            if v is None:
                meta.pop(k)
            else:
                meta[k] = v
        _npz(meta=np.array(json.dumps(meta)))(path, real)

    return make


DATA_NEAR_MISSES = {
    **{f"missing-{k}": _npz(**{k: None}) for k in ("inputs", "targets", "q0", "sequence", "meta")},
    "object-array": _npz(inputs=np.array([{"a": 1}], dtype=object)),
    "meta-not-json": _npz(meta=np.array("{nope")),
    "meta-a-list": _npz(meta=np.array("[1]")),
    "meta-an-array": _npz(meta=np.array(["{}", "{}"])),
    "meta-version-2": _meta(format_version=2),
    "meta-without-arm": _meta(arm=None),
    "meta-arm-strings": _meta(arm={"lengths": ["a", "b", "c"]}),
    "meta-without-home": _meta(home=None),
    "meta-home-short": _meta(home=[0.0]),
    "inputs-strings": _npz(inputs=np.array([["a", "b", "c"]])),
    "inputs-wrong-shape": _npz(inputs=np.zeros((2, 2))),
    "inputs-nan": lambda p, r: _npz(inputs=np.full_like(np.load(r)["inputs"], np.nan))(p, r),
    "sequence-floats": lambda p, r: _npz(sequence=np.load(r)["sequence"].astype(float))(p, r),
}


@pytest.mark.parametrize("name", list(JUNK))
def test_a_junk_file_is_the_one_not_readable_dataset_error(tmp_path, name):
    path = tmp_path / f"{name}.npz"
    JUNK[name](path)
    assert_not_a_dataset(path)


@pytest.mark.parametrize("name", list(DATA_NEAR_MISSES))
def test_a_dataset_with_a_missing_or_wrong_array_is_the_one_not_readable_error(tmp_path, run, name):
    path = tmp_path / f"{name}.npz"
    DATA_NEAR_MISSES[name](path, run[1] / "train.npz")
    assert_not_a_dataset(path)


def test_random_bytes_and_every_truncation_of_a_real_dataset_are_the_one_error(tmp_path, run):
    for length in LENGTHS:
        for prefix in (b"", b"PK\x03\x04", b"\x93NUMPY"):
            path = tmp_path / f"r{length}-{len(prefix)}.npz"
            path.write_bytes(prefix + random.Random(length).randbytes(length))
            assert_not_a_dataset(path)
    real = (run[1] / "train.npz").read_bytes()
    for cut in range(0, len(real), max(1, len(real) // 80)):
        path = tmp_path / f"cut{cut}.npz"
        path.write_bytes(real[:cut])
        assert_not_a_dataset(path)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.binary(max_size=3000))
def test_any_byte_string_is_the_one_not_readable_dataset_error(tmp_path, data):
    path = tmp_path / "h.npz"
    path.write_bytes(data)
    assert_not_a_dataset(path)


@pytest.mark.parametrize("name", ["passwd", "two-lines", "zip-junk", "npy", "torch-list"])
def test_mnn_dataset_show_of_a_non_dataset_prints_one_line_and_exits_2(tmp_path, name):
    path = tmp_path / name
    JUNK[name](path)
    assert_one_line(*call(["dataset", "show", path]), f"{path}: {DATA_LINE}")


def test_mnn_eval_with_a_bad_data_folder_prints_one_line_and_exits_2(tmp_path, run):
    out, data = run
    bad = tmp_path / "data"
    bad.mkdir()
    (bad / "train.npz").write_text(PASSWD)
    (bad / "test.npz").write_bytes((data / "test.npz").read_bytes())
    assert_one_line(*call(["eval", out / "last.ckpt", "--data", bad, "--no-control"]), DATA_LINE)
    _meta(home=None)(bad / "train.npz", data / "train.npz")
    assert_one_line(*call(["eval", out / "last.ckpt", "--data", bad, "--no-control"]), DATA_LINE)
