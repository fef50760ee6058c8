"""The `mnn` command line: round trips on the debug preset, and bad input
giving exactly one `error:` line on stderr with exit 2 (config/usage) or 1
(runtime), never a traceback.

Most cases call ``mnn_cli.main.main`` (the console entry point) in-process; a few
run the installed ``mnn`` / ``python -m mnn_cli.main`` to check what a shell sees.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest
import torch
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from mnn_cli.main import app
from mnn_torch.config import config_from_dict, load_config
from mnn_torch.data.build import build_datasets
from cli_call import call
from conftest import DEBUG, ROOT, cache_dir, train_run

MNN = Path(sys.executable).parent / "mnn"
TINY = ["--set", "data.train_points=30", "--set", "data.test_points=15", "--set", "data.sequence_length=10"]


pytestmark = pytest.mark.usefixtures("mnn_cache")




def assert_one_error_line(code, out, err, want_code, fragment=""):
    assert "Traceback" not in out + err
    lines = err.splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("error: "), err
    assert fragment in lines[0], lines[0]
    assert code == want_code, (code, err)


@pytest.fixture(scope="module")
def debug_run(tmp_path_factory):
    return train_run(tmp_path_factory, "cli-run", load_config(DEBUG, ["train.max_iter=5"]))


# ------------------------------------------------------------- round trips
def test_dataset_build_writes_both_splits_and_show_prints_their_meta(tmp_path):
    runner = CliRunner()
    r = runner.invoke(app, ["dataset", "build", str(DEBUG), "--out", str(tmp_path), "--json"])
    assert r.exit_code == 0, r.output
    summary = json.loads(r.stdout)
    assert summary["train"]["kept"] == 60 and summary["test"]["kept"] == 30
    assert (tmp_path / "train.npz").stat().st_size > 0 and (tmp_path / "test.npz").stat().st_size > 0
    r = runner.invoke(app, ["dataset", "show", str(tmp_path / "train.npz")])
    assert r.exit_code == 0, r.output
    shown = json.loads(r.stdout)
    assert shown["points"] == 60
    assert shown["meta"]["split"] == "train" and shown["meta"]["arm"]["lengths"] == [2.0, 1.0, 0.5]
    assert shown["meta"]["data_hash"] == summary["data_hash"]


@pytest.mark.slow
def test_train_then_eval_json_on_the_debug_preset(tmp_path):
    runner = CliRunner()
    r = runner.invoke(app, ["train", str(DEBUG), "--out", str(tmp_path / "run"), "--set", "train.max_iter=6", "--json"])
    assert r.exit_code == 0, r.output
    s = json.loads(r.stdout)
    assert s["iterations"] == 6 and s["stopped_because"] == "max_iter"
    r = runner.invoke(app, ["eval", str(tmp_path / "run" / "best.ckpt"), "--json", "--out", str(tmp_path / "ev")])
    assert r.exit_code == 0, r.output
    rep = json.loads(r.stdout)
    assert rep["sse"] == pytest.approx(s["sse"], rel=1e-12)
    assert rep["n_train"] == 60 and rep["n_test"] == 30
    assert set(rep["position_error_m"]) >= {"median", "p95", "max"}
    assert set(rep["tracking"]["line"]["neural"]) >= {"max_error_m", "rms_error_m", "max_abs_z"}
    assert (tmp_path / "ev" / "eval.json").exists()


def test_train_table_output_names_the_stop_reason(tmp_path):
    code, out, err = call(["train", DEBUG, "--out", tmp_path, "--set", "train.max_iter=3"])
    assert code == 0 and err == ""
    assert "stopped because" in out and "max_iter" in out


@pytest.mark.slow
def test_reproduce_quick_runs_end_to_end_and_writes_report(tmp_path):
    r = CliRunner().invoke(app, ["reproduce", "--quick", "--out", str(tmp_path), "--configs", str(ROOT / "configs"), "--workers", "2"])
    assert r.exit_code == 0, r.output
    report = (tmp_path / "report.md").read_text()
    assert "Table 1" in report and "QUICK" in report
    rep = json.loads((tmp_path / "report.json").read_text())
    assert rep["quick"] is True and len(rep["ablation"]) == 12 and len(rep["optimizers"]) == 5
    assert (tmp_path / "paper" / "fig5_tracking.png").exists()
    # the paper's reading q0 = previous with the previous posture as an input, beside the ablation's
    ps = rep["ours"]["paper_seeded"]
    assert ps["q0_mode"] == "previous" and rep["training"]["paper_seeded"]["iterations"] == 15
    assert "q0 = previous, learnable" in report and f"| previous | yes | {ps['sse']:.4g} |" in report


# --------------------------------------------------------------- bad input
# (name, YAML text or bytes, exit code, fragment of the message) for `mnn dataset build FILE`.
BAD_CONFIGS = [
    ("unknown-top-level-key", "foo: 1\n", 2, "foo: unknown key"),
    ("unknown-nested-key", "data:\n  train_pointz: 3\n", 2, "data.train_pointz: unknown key"),
    ("unknown-deep-key", "data:\n  region:\n    radius: 1\n", 2, "data.region.radius: unknown key"),
    ("wrong-type-int", "data:\n  train_points: many\n", 2, "data.train_points: expected an integer"),
    ("wrong-type-list", "arm:\n  lengths: 3\n", 2, "arm.lengths: expected a list"),
    ("wrong-type-bool", "model:\n  direct_input: 3\n", 2, "model.direct_input: expected true or false"),
    ("wrong-type-section", "data:\n  region: 5\n", 2, "data.region: expected a mapping"),
    ("fractional-count", "data:\n  train_points: 60.5\n", 2, "data.train_points: expected an integer"),
    ("missing-required-value", "data:\n  train_points: null\n", 2, "data.train_points: a value is required"),
    ("negative-link-length", "arm:\n  lengths: [2, -1, 0.5]\n", 2, "arm.lengths[1]: must be positive"),
    ("zero-link-length", "arm:\n  lengths: [2, 0, 0.5]\n", 2, "arm.lengths[1]: must be positive"),
    ("nan-link-length", "arm:\n  lengths: [2, .nan, 0.5]\n", 2, "arm.lengths[1]: expected a finite number"),
    ("inf-link-length", "arm:\n  lengths: [2, .inf, 0.5]\n", 2, "arm.lengths[1]: expected a finite number"),
    ("nan-weight", "arm:\n  weights: [1, .nan, 1]\n", 2, "arm.weights[1]: expected a finite number"),
    ("negative-weight", "arm:\n  weights: [1, -2, 1]\n", 2, "arm.weights[1]: must be positive"),
    ("zero-weight", "arm:\n  weights: [1, 1, 0]\n", 2, "arm.weights[2]: must be positive"),
    ("weights-count", "arm:\n  weights: [1, 1]\n", 2, "arm.weights: needs one weight per link"),
    ("two-links", "arm:\n  lengths: [2, 1]\n", 2, "at least 3 links"),
    ("negative-count", "data:\n  train_points: -5\n", 2, "data.train_points: must be a positive count"),
    ("zero-count", "data:\n  test_points: 0\n", 2, "data.test_points: must be a positive count"),
    ("zero-sequence-length", "data:\n  sequence_length: 0\n", 2, "data.sequence_length: must be a positive count"),
    ("empty-region-angles", "data:\n  region:\n    angle_min_deg: 50\n    angle_max_deg: 40\n", 2, "empty region"),
    ("empty-region-radii", "data:\n  region:\n    r_min: 2.0\n    r_max: 1.5\n", 2, "empty region"),
    ("region-beyond-reach", "data:\n  region:\n    r_max: 9\n", 2, "data.region.r_max: must be <="),
    ("bad-choice", "model:\n  kind: rnn\n", 2, "model.kind: must be one of"),
    ("invalid-yaml", "data: [1, 2\n", 2, "not valid YAML"),
    ("tab-indented-yaml", "data:\n\ttrain_points: 3\n", 2, "not valid YAML"),
    ("binary-file", b"\xff\xfe\x00\x80garbage", 2, "cannot read config file"),
    ("top-level-list", "- 1\n- 2\n", 2, "expected a mapping of config keys"),
    ("top-level-scalar", "42\n", 2, "expected a mapping of config keys"),
    ("date-as-name", "name: 2020-01-01\n", 2, "name: expected a string"),
]


@pytest.mark.parametrize("name, text, code, fragment", BAD_CONFIGS, ids=[c[0] for c in BAD_CONFIGS])
def test_bad_config_is_one_error_line_naming_the_key(tmp_path, name, text, code, fragment):
    cfg = tmp_path / "bad.yaml"
    cfg.write_bytes(text if isinstance(text, bytes) else text.encode())
    assert_one_error_line(*call(["dataset", "build", cfg, "--out", tmp_path / "out"]), code, fragment)
    assert not (tmp_path / "out").exists()


def test_missing_and_directory_config_paths_are_usage_errors(tmp_path):
    assert_one_error_line(*call(["dataset", "build", tmp_path / "nope.yaml", "--out", tmp_path]), 2, "config file not found")
    assert_one_error_line(*call(["train", tmp_path, "--out", tmp_path / "r"]), 2, "is a directory")


CUDA = torch.cuda.is_available()
BAD_OPTIONS = [
    ("non-number-option", ["train", DEBUG, "--out", "{tmp}/r", "--seed", "abc"], 2, "Invalid value for '--seed'"),
    ("set-without-equals", ["train", DEBUG, "--out", "{tmp}/r", "--set", "train.max_iter"], 2, "expected key=value"),
    ("set-wrong-type", ["train", DEBUG, "--out", "{tmp}/r", "--set", "train.max_iter=abc"], 2, "train.max_iter: expected an integer"),
    ("set-nan", ["train", DEBUG, "--out", "{tmp}/r", "--set", "arm.lengths=[2, .nan, 1]"], 2, "expected a finite number"),
    ("set-into-a-value", ["train", DEBUG, "--out", "{tmp}/r", "--set", "train.max_iter.x=3"], 2, "is not a section"),
    ("bad-dtype", ["train", DEBUG, "--out", "{tmp}/r", "--dtype", "float16"], 2, "train.dtype: must be one of"),
    ("bad-device", ["train", DEBUG, "--out", "{tmp}/r", "--device", "tpu"], 2, "train.device: must be cpu or cuda"),
    ("negative-option", ["ablation", DEBUG, "--out", "{tmp}/a", "--max-iter", "0"], 2, "Invalid value for '--max-iter'"),
    ("nan-target", ["optimizers", DEBUG, "--out", "{tmp}/o", "--target", "nan"], 2, "train.target_sse"),
    ("negative-time-limit", ["optimizers", DEBUG, "--out", "{tmp}/o", "--time-limit", "-1"], 2, "train.time_limit_s: must be positive"),
    ("unknown-command", ["frobnicate"], 2, "No such command"),
    ("unknown-option", ["train", DEBUG, "--out", "{tmp}/r", "--bogus"], 2, "No such option"),
    ("missing-argument", ["train"], 2, "Missing argument"),
    ("missing-option", ["train", DEBUG], 2, "Missing option '--out'"),
    ("reproduce-without-configs", ["reproduce", "--configs", "{tmp}", "--out", "{tmp}/rep"], 2, "paper.yaml: not found"),
]
if not CUDA:
    BAD_OPTIONS += [
        ("train-cuda-unavailable", ["train", DEBUG, "--out", "{tmp}/r", "--device", "cuda"], 2, "CUDA is not available"),
        ("train-cuda-in-config", ["train", DEBUG, "--out", "{tmp}/r", "--set", "train.device=cuda:0"], 2, "CUDA is not available"),
    ]


@pytest.mark.parametrize("name, args, code, fragment", BAD_OPTIONS, ids=[c[0] for c in BAD_OPTIONS])
def test_bad_option_is_one_error_line(tmp_path, name, args, code, fragment):
    args = [str(a).replace("{tmp}", str(tmp_path)) for a in args]
    assert_one_error_line(*call(args), code, fragment)


def _payload_file(path, marker):
    class Payload:
        def __reduce__(self):
            return (open, (str(marker), "w"))

    torch.save({"format": "mnn-torch-checkpoint", "version": 1, "x": Payload()}, path)


@pytest.mark.parametrize(
    "name, make, fragment",
    [
        ("missing", None, "checkpoint file not found"),
        ("directory", "dir", "is a directory"),
        ("random-bytes", lambda p, real, m: p.write_bytes(bytes(range(256)) * 8), "not a readable mnn-torch checkpoint"),
        ("truncated", lambda p, real, m: p.write_bytes(real.read_bytes()[:3000]), "not a readable mnn-torch checkpoint"),
        ("empty", lambda p, real, m: p.write_bytes(b""), "not a readable mnn-torch checkpoint"),
        ("pickle-payload", lambda p, real, m: _payload_file(p, m), "possible code payload"),
    ],
)
@pytest.mark.parametrize("command", ["eval", "resume"])
def test_bad_checkpoint_is_one_error_line_with_exit_2(tmp_path, debug_run, name, make, fragment, command):
    path, marker = tmp_path / "x.ckpt", tmp_path / "marker"
    if make == "dir":
        path = tmp_path
    elif make is not None:
        make(path, debug_run / "last.ckpt", marker)
    if command == "eval":
        args = ["eval", path, "--no-control"]
    else:
        args = ["train", DEBUG, "--out", tmp_path / "run", "--resume", path]
    assert_one_error_line(*call(args), 2, fragment)
    assert not marker.exists()


def test_eval_device_cuda_without_cuda_is_a_usage_error(debug_run):
    if CUDA:
        pytest.skip("CUDA is available here")
    assert_one_error_line(*call(["eval", debug_run / "best.ckpt", "--device", "cuda"]), 2, "CUDA is not available")


def test_dataset_show_of_missing_or_foreign_file_is_a_usage_error(tmp_path):
    assert_one_error_line(*call(["dataset", "show", tmp_path / "nope.npz"]), 2, "dataset file not found")
    assert_one_error_line(*call(["dataset", "show", DEBUG]), 2, "not a readable mnn-torch dataset")


def test_eval_with_another_arms_data_is_refused(tmp_path, debug_run):
    other = config_from_dict({"arm": {"lengths": [2.0, 0.5, 0.5]}, "data": {"train_points": 30, "test_points": 15, "sequence_length": 10}})
    build_datasets(other, out_dir=tmp_path / "other")
    assert_one_error_line(*call(["eval", debug_run / "best.ckpt", "--data", tmp_path / "other"]), 2, "does not match the checkpoint's arm")


def test_an_out_folder_blocked_by_a_file_is_a_usage_error_naming_it(tmp_path):
    blocker = tmp_path / "a-file"
    blocker.write_text("x")
    assert_one_error_line(*call(["train", DEBUG, "--out", blocker, "--set", "train.max_iter=1"]), 2, "is a file; give a folder")
    assert_one_error_line(*call(["dataset", "build", DEBUG, "--out", blocker / "sub"]), 2, f"{blocker} is a file, not a folder")


def test_runtime_failures_are_one_error_line_with_exit_1(tmp_path, debug_run):
    # a readable checkpoint of another model cannot be resumed
    assert_one_error_line(
        *call(["train", DEBUG, "--out", tmp_path / "r", "--set", "model.hidden=[4]", "--resume", debug_run / "last.ckpt"]),
        1, "different 'model' config",
    )


# ---------------------------------------------------- through a real shell
def _env(tmp_path_factory):
    return {**os.environ, "MNN_CACHE": str(cache_dir(tmp_path_factory))}


@pytest.mark.skipif(not MNN.exists(), reason="the mnn console script is not installed beside this python")
def test_installed_mnn_prints_one_error_line_and_exits_2_on_a_usage_error(tmp_path, tmp_path_factory):
    p = subprocess.run([str(MNN), "train", str(DEBUG), "--out", str(tmp_path), "--seed", "abc"],
                       capture_output=True, text=True, env=_env(tmp_path_factory), timeout=120)
    assert p.returncode == 2
    assert p.stderr.splitlines() == [p.stderr.strip()] and p.stderr.startswith("error: ")
    assert "Traceback" not in p.stderr + p.stdout


def test_python_m_cli_main_reports_a_corrupt_checkpoint_in_one_line(tmp_path, tmp_path_factory):
    bad = tmp_path / "bad.ckpt"
    bad.write_bytes(b"PK\x03\x04" + b"\x00" * 100)
    p = subprocess.run([sys.executable, "-m", "mnn_cli.main", "eval", str(bad)], cwd=ROOT,
                       capture_output=True, text=True, env=_env(tmp_path_factory), timeout=120)
    assert p.returncode == 2
    assert len(p.stderr.splitlines()) == 1 and p.stderr.startswith("error: ") and "not a readable mnn-torch checkpoint" in p.stderr
    assert "Traceback" not in p.stderr + p.stdout


# ------------------------------------------------------- property: junk YAML
_KEYS = sorted({"name", "arm", "data", "model", "train", "eval",
                "lengths", "weights", "region", "kind", "r_min", "r_max", "margin", "step", "paths", "home",
                  "z_range", "q0_mode", "seed", "tol", "max_iter", "hidden", "memory_delay", "line", "control"})
_SCALARS = (
    st.none() | st.booleans() | st.integers(-10**6, 10**6) | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=6) | st.sampled_from([0, -1, 1, 3, 1e-300, 1e300, "", "nan", "1e-11", "~", "[", "{a: 1}"])
)
_VALUES = st.recursive(
    _SCALARS,
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.sampled_from(_KEYS) | st.text(max_size=5), inner, max_size=3),
    max_leaves=10,
)


def _targeted():
    """One real key path of the schema (sizes excepted) set to a junk value."""
    base = config_from_dict({})
    paths = []
    for section in ("arm", "data", "model", "train"):
        for key in vars(getattr(base, section)):
            if key not in ("train_points", "test_points", "sequence_length"):
                paths.append((section, key))
    paths += [("data", "region", k) for k in vars(base.data.region)]

    def nest(path, value):
        for k in reversed(path):
            value = {k: value}
        return value

    return st.builds(nest, st.sampled_from(paths), _VALUES)


@pytest.mark.slow
@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(doc=st.one_of(_targeted(), st.dictionaries(st.sampled_from(_KEYS) | st.text(max_size=5), _VALUES, max_size=4), _VALUES))
def test_junk_yaml_never_gives_a_traceback(doc):
    with tempfile.TemporaryDirectory() as d:
        cfg = Path(d) / "junk.yaml"
        cfg.write_text(yaml.safe_dump(doc, allow_unicode=True))
        code, out, err = call(["dataset", "build", cfg, "--out", Path(d) / "out", "--json", *TINY])
    assert "Traceback" not in out + err
    assert code in (0, 1, 2)
    if code:
        assert len(err.splitlines()) == 1 and err.startswith("error: "), err
