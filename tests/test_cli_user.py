"""A new user's first hour: each thing a new user tripped over, as a CLI test.

Defaults that train, CSV input that never drops a row, runs that are not
overwritten, answers outside the training domain flagged, eval refusing data
that answers another question, one-line errors with the right exit code,
position and z errors apart, exports that carry their metadata, the Python
API and its README example, progress lines off a terminal.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import re
import signal
import warnings

import numpy as np
import pytest
import torch
import yaml

import mnn_cli.common as common
from test_cli import call
import mnn_torch
from mnn_torch.config import config_from_dict, load_config
from mnn_torch.data.build import build_datasets
from mnn_torch.data.store import load_dataset
from mnn_torch.kinematics.planar import PlanarArm
from mnn_torch.solve.newton import solve_extended
from mnn_torch.train.trainer import train
from conftest import DEBUG, ROOT, train_run

F64 = torch.float64
SMALL = {"train_points": 60, "test_points": 30, "sequence_length": 10}


pytestmark = pytest.mark.usefixtures("mnn_cache")


def one_error(code, out, err, want_code, *fragments):
    assert "Traceback" not in out + err
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    for f in fragments:
        assert f in lines[0], lines[0]
    assert code == want_code, (code, err)
    return lines[0]


def _train(tmp_path_factory, name, doc, iters=4):
    return train_run(tmp_path_factory, name, config_from_dict(doc)) / "best.ckpt"


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory):
    """A tiny 3-link network on the debug preset."""
    with open(DEBUG) as f:
        doc = yaml.safe_load(f)
    doc["train"]["max_iter"] = 4
    return _train(tmp_path_factory, "user-run", doc)


@pytest.fixture(scope="module")
def ckpt4(tmp_path_factory):
    """A tiny 4-link network (r = 2 constraint values)."""
    return _train(tmp_path_factory, "user-run4", {"arm": {"lengths": [1.0, 0.8, 0.6, 0.4]}, "data": SMALL,
                                                    "model": {"hidden": [4]}, "train": {"max_iter": 2}})


# ------------------------------------------------ 1. defaults that train
def test_a_config_with_only_the_arm_takes_the_presets_readings_and_the_literal_one_is_a_preset():
    only_arm = config_from_dict({"arm": {"lengths": [1.0, 0.8, 0.6, 0.4]}})
    paper = load_config(ROOT / "configs" / "paper.yaml")
    for section, key in [("data", "q0_mode"), ("model", "memory_delay"), ("model", "direct_input"),
                         ("train", "optimizer"), ("train", "goldstein")]:
        assert getattr(getattr(only_arm, section), key) == getattr(getattr(paper, section), key), key
    literal = load_config(ROOT / "configs" / "paper-literal.yaml")
    assert (literal.data.q0_mode, literal.model.memory_delay, literal.model.direct_input, literal.train.goldstein.direction) == \
        ("previous", 1, False, "sd")
    # the same experiment otherwise: only the readings differ from paper.yaml
    for section in ("arm", "eval"):
        assert getattr(literal, section) == getattr(paper, section)


@pytest.mark.slow
def test_the_default_readings_train_far_better_than_the_literal_ones_on_a_4_link_arm(tmp_path):
    """A short version of the readings' measurement (docs/readings.md: SSE 21.3 with the literal readings, 0.51 with the defaults, at 1500 iterations)."""
    base = {"arm": {"lengths": [1.0, 0.8, 0.6, 0.4]}, "data": {"train_points": 200, "test_points": 100}, "train": {"max_iter": 150}}
    literal = {**base, "data": {**base["data"], "q0_mode": "previous"}, "model": {"memory_delay": 1},
               "train": {**base["train"], "direction": "sd"}}
    sse = {}
    for name, doc in (("default", base), ("literal", literal)):
        cfg = config_from_dict(doc)
        tr, te, _ = build_datasets(cfg)
        sse[name] = train(cfg, tr, te, tmp_path / name, make_plot=False).summary["sset"]
    assert sse["default"] < 0.5 * sse["literal"], sse


# ------------------------------------------------ 2. CSV input
def test_a_typo_in_the_first_csv_row_is_an_error_naming_line_and_column_not_a_header(ckpt, tmp_path):
    src = tmp_path / "t.csv"
    src.write_text("1.0,1.5x\n1.2,0.8\n1.4,0.6\n")
    one_error(*call(["solve", ckpt, "--input", src, "--out", tmp_path / "o.npz"]), 2, "line 1, column 2", "'1.5x'")
    assert not (tmp_path / "o.npz").exists()
    src.write_text("x1,x2\n1.2,0.8\n1.4,abc\n")
    one_error(*call(["solve", ckpt, "--input", src]), 2, "line 3, column 2", "'abc'")


def test_a_header_row_is_skipped_and_every_output_row_keeps_its_input_index(ckpt, tmp_path):
    rows = np.array([[1.2, 0.8, 0.0], [4.0, 0.5, 0.0], [1.4, 0.6, 0.05], [0.9, 1.3, -0.02]])
    src = tmp_path / "t.csv"
    src.write_text("x1, x2, z\n" + "\n".join(",".join(repr(v) for v in r) for r in rows.tolist()) + "\n")
    code, out, err = call(["solve", ckpt, "--input", src, "--out", tmp_path / "o.npz", "--refine"])
    assert code == 0 and err == "", err
    with np.load(tmp_path / "o.npz") as f:
        np.testing.assert_array_equal(f["index"], np.arange(4))
        np.testing.assert_array_equal(f["x"], rows[:, :2])
        np.testing.assert_array_equal(f["z"], rows[:, 2:])
        assert list(f["status"]) == ["reachable", "unreachable", "reachable", "reachable"]
        arm = PlanarArm([2.0, 1.0, 0.5])
        x = arm.fk(torch.as_tensor(f["q"]))
        ok = f["reachable"]
        assert float((x[ok] - torch.as_tensor(rows[ok, :2])).norm(dim=-1).max()) <= 1e-9


def test_an_empty_csv_is_one_error_line_without_a_numpy_warning(ckpt, tmp_path):
    for text in ("", "x1,x2\n", "\n\n"):
        src = tmp_path / "empty.csv"
        src.write_text(text)
        one_error(*call(["solve", ckpt, "--input", src]), 2, "no targets")


# ------------------------------------------------ 3. runs are not overwritten
@pytest.mark.slow
def test_train_over_an_existing_run_refuses_naming_resume_and_force_and_force_replaces_it(tmp_path):
    run = tmp_path / "run"
    assert call(["train", DEBUG, "--out", run, "--set", "train.max_iter=4"])[0] == 0
    before = (run / "last.ckpt").read_bytes()
    one_error(*call(["train", DEBUG, "--out", run, "--set", "train.max_iter=2"]), 2, "--resume", "--force", str(run / "last.ckpt"))
    assert (run / "last.ckpt").read_bytes() == before
    code, out, err = call(["train", DEBUG, "--out", run, "--set", "train.max_iter=2", "--force", "--json"])
    assert code == 0, err
    assert json.loads(out)["iterations"] == 2
    assert json.loads((run / "summary.json").read_text())["iterations"] == 2
    assert len((run / "metrics.csv").read_text().splitlines()) == 1 + 2


@pytest.mark.slow
def test_an_interrupted_run_prints_the_command_that_resumes_it(tmp_path, monkeypatch):
    run = tmp_path / "run"
    update = common.progress.update

    def interrupt_at_3(self, completed, total=None, extra=""):
        if self.description == "training" and completed == 3:
            # what Ctrl-C does here, without signalling the test runner: Python runs
            # the SIGINT handler in force, which must be the trainer's (the default
            # one would raise KeyboardInterrupt and the run would end with exit 130)
            handler = signal.getsignal(signal.SIGINT)
            assert callable(handler) and handler is not signal.default_int_handler, handler
            handler(signal.SIGINT, None)
        update(self, completed, total, extra)

    monkeypatch.setattr(common.progress, "update", interrupt_at_3)
    code, out, err = call(["train", DEBUG, "--out", run, "--set", "train.max_iter=8", "--json"])
    assert code == 0 and json.loads(out)["stopped_because"] == "interrupted"
    assert json.loads(out)["iterations"] == 3  # the iteration under way when interrupted, finished
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("interrupted at iteration 3: resume with: mnn train"), err
    command = lines[0].split("resume with: ")[1].split()
    monkeypatch.setattr(common.progress, "update", update)
    code, out, err = call([*command[1:], "--json"])
    assert code == 0, err
    assert json.loads(out)["iterations"] == 8 and json.loads(out)["stopped_because"] == "max_iter"


# ------------------------------------------------ 4. outside the training domain
def test_a_reachable_target_outside_the_trained_region_is_flagged_with_a_warning(ckpt):
    code, out, err = call(["solve", ckpt, "--x", "-1.5", "-1.0", "--json"])  # third quadrant; trained on the first
    assert code == 0
    rep = json.loads(out)
    assert rep["in_domain"] is False and rep["status"] == "reachable"
    assert err.startswith("warning: ") and len(err.splitlines()) == 1 and "outside the training domain" in err
    code, out, err = call(["solve", ckpt, "--x", "1.2", "0.8", "--json"])
    assert code == 0 and err == "" and json.loads(out)["in_domain"] is True
    code, out, err = call(["solve", ckpt, "--x", "1.2", "0.8", "--z", "0.5", "--json"])  # z range [-0.1, 0.1]
    assert json.loads(out)["in_domain"] is False and "z in [-0.1, 0.1]" in err


def test_a_reachable_position_with_an_unattainable_z_is_not_called_unreachable(ckpt):
    solver = mnn_torch.load(ckpt)
    x, home = torch.tensor([[1.2, 0.8]], dtype=F64), solver.home[None]
    z5 = solve_extended(solver.arm, x, home, q0=home, z=torch.full((1, 1), 5.0, dtype=F64))
    zero = solve_extended(solver.arm, x, home, q0=home, z=torch.zeros(1, 1, dtype=F64))
    assert not bool(z5.converged[0]) and bool(zero.converged[0])  # the position is reachable, z = 5 is not reached
    code, out, err = call(["solve", ckpt, "--x", "1.2", "0.8", "--z", "5", "--refine", "--json"])
    rep = json.loads(out)
    assert rep["status"] == "z_not_attained" and rep["position_error_m"] < rep["z_error"]
    line = one_error(code, "", err.splitlines()[-1], 1, "is reachable, but z = 5 was not attained")
    assert "unreachable" not in line
    code, out, err = call(["solve", ckpt, "--x", "4", "1", "--refine", "--json"])
    assert json.loads(out)["status"] == "unreachable"
    one_error(code, "", err, 1, "is unreachable: outside the workspace annulus")


def test_batch_results_carry_in_domain_and_status_for_every_target(ckpt, tmp_path):
    src = tmp_path / "t.npy"
    np.save(src, np.array([[1.2, 0.8, 0.0], [-1.5, -1.0, 0.0], [1.2, 0.8, 5.0]]))
    code, out, err = call(["solve", ckpt, "--input", src, "--refine", "--json"])
    assert code == 0, err
    rep = json.loads(out)
    assert [r["in_domain"] for r in rep["results"]] == [True, False, False]
    assert [r["status"] for r in rep["results"]] == ["reachable", "reachable", "z_not_attained"]
    assert rep["outside_domain"] == 2 and rep["status"] == {"reachable": 2, "z_not_attained": 1}


# ------------------------------------------------ 5. eval: experiments and data that do not fit
@pytest.mark.slow
def test_eval_skips_an_e2_line_outside_the_arms_reach_with_one_warning(tmp_path_factory):
    small = _train(tmp_path_factory, "small-arm", {"arm": {"lengths": [0.5, 0.4, 0.3]}, "data": SMALL,
                                                   "model": {"hidden": [4]}, "train": {"max_iter": 2}})
    code, out, err = call(["eval", small, "--json"])
    assert code == 0
    rep = json.loads(out)
    assert set(rep["tracking"]["line"]) == {"skipped"} and "workspace annulus [0, 1.2] m" in rep["tracking"]["line"]["skipped"]
    assert err.startswith("warning: E2 line skipped") and len(err.splitlines()) == 1
    code, out, err = call(["eval", small])
    assert code == 0 and "line: max" not in out and "skipped" in out


@pytest.mark.slow
def test_eval_refuses_data_built_with_another_q0_mode_or_other_weights(ckpt, tmp_path):
    cfg = load_config(DEBUG, ["data.q0_mode=previous"])
    build_datasets(cfg, out_dir=tmp_path / "prev")
    one_error(*call(["eval", ckpt, "--data", tmp_path / "prev", "--no-control"]), 2, "q0_mode previous", "trained with fixed")
    cfg = load_config(DEBUG, ["arm.weights=[1, 2, 1]"])
    build_datasets(cfg, out_dir=tmp_path / "w")
    one_error(*call(["eval", ckpt, "--data", tmp_path / "w", "--no-control"]), 2, "weights [1.0, 2.0, 1.0] vs [1.0, 1.0, 1.0]")


# ------------------------------------------------ 6. messages and exit codes
def test_bad_values_and_paths_are_usage_errors_with_one_clear_line(ckpt, tmp_path):
    one_error(*call(["solve", ckpt, "--x", "1", "1", "--tol", "-1"]), 2, "--tol must be > 0")
    (tmp_path / "folder.npz").mkdir()
    src = tmp_path / "t.npy"
    np.save(src, np.array([[1.2, 0.8]]))
    line = one_error(*call(["solve", ckpt, "--input", src, "--out", tmp_path / "folder.npz"]), 2, "is a folder")
    assert ".tmp" not in line and "Errno" not in line
    line = one_error(*call(["export", ckpt, "--out", tmp_path / "folder.npz", "--format", "numpy"]), 2, "is a folder")
    assert ".tmp" not in line and "Errno" not in line


def test_a_checkpoint_given_as_config_and_a_dataset_given_as_checkpoint_are_named(ckpt, tmp_path):
    one_error(*call(["train", ckpt, "--out", tmp_path / "r"]), 2, "is a checkpoint, not a YAML config", f"--resume {ckpt}")
    one_error(*call(["dataset", "build", ckpt, "--out", tmp_path / "d"]), 2, "is a checkpoint")
    build_datasets(load_config(DEBUG), out_dir=tmp_path / "data")
    one_error(*call(["eval", tmp_path / "data" / "train.npz"]), 2, "is a dataset file", "not a checkpoint")
    one_error(*call(["solve", tmp_path / "data" / "train.npz", "--x", "1", "1"]), 2, "is a dataset file")
    one_error(*call(["eval", DEBUG]), 2, "is a YAML config, not a checkpoint")
    one_error(*call(["dataset", "show", ckpt]), 2, "is a checkpoint, not a dataset file")


def test_z_takes_its_values_like_x_and_a_wrong_count_names_the_option(ckpt, ckpt4):
    code, out, err = call(["solve", ckpt4, "--x", "1.2", "1.0", "--z", "0.02", "-0.01", "--refine", "--json"])
    assert code == 0, err
    rep = json.loads(out)
    assert rep["z"] == [0.02, -0.01]
    arm = PlanarArm([1.0, 0.8, 0.6, 0.4])
    g = arm.constraint(torch.tensor([rep["q"]], dtype=F64), torch.tensor([rep["q0"]], dtype=F64))[0]
    assert torch.allclose(g, torch.tensor([0.02, -0.01], dtype=F64), atol=1e-9)
    assert call(["solve", ckpt4, "--x", "1.2", "1.0", "--z", "0.02", "--z", "-0.01", "--refine", "--json"])[1] == out
    one_error(*call(["solve", ckpt, "--x", "1", "1", "--z", "0", "0"]), 2, "needs 1 --z value(s), got 2")


def test_usage_hints_name_the_subcommand(ckpt):
    one_error(*call(["solve", ckpt, "--bogus"]), 2, "(try: mnn solve --help)")
    one_error(*call(["dataset", "build"]), 2, "(try: mnn dataset build --help)")
    one_error(*call(["frobnicate"]), 2, "(try: mnn --help)")


# ------------------------------------------------ 7. solve output and exports
def test_solve_json_reports_q_position_error_and_z_error_apart(ckpt):
    code, out, err = call(["solve", ckpt, "--x", "1.2", "0.8", "--z", "0.03", "--json"])
    assert code == 0, err
    rep = json.loads(out)
    arm = PlanarArm([2.0, 1.0, 0.5])
    q, q0 = torch.tensor([rep["q"]], dtype=F64), torch.tensor([rep["q0"]], dtype=F64)
    pos = float((arm.fk(q)[0] - torch.tensor([1.2, 0.8], dtype=F64)).norm())
    zerr = float((arm.constraint(q, q0)[0] - 0.03).abs().max())
    assert rep["position_error_m"] == pytest.approx(pos, rel=1e-12, abs=1e-15)
    assert rep["z_error"] == pytest.approx(zerr, rel=1e-12, abs=1e-15)
    assert rep["residual"] == pytest.approx(math.hypot(pos, zerr), rel=1e-9)
    assert rep["status"] == "reachable" and rep["refined"] is False


@pytest.mark.parametrize("ext", [".npz", ".csv", ".json"])
def test_batch_results_are_written_in_the_format_of_the_out_extension(ckpt, tmp_path, ext):
    rows = np.array([[1.2, 0.8, 0.0], [1.4, 0.6, 0.05], [4.0, 0.0, 0.0]])
    np.save(tmp_path / "t.npy", rows)
    dst = tmp_path / f"res{ext}"
    code, out, err = call(["solve", ckpt, "--input", tmp_path / "t.npy", "--out", dst, "--refine"])
    assert code == 0, err
    want = mnn_torch.load(ckpt).solve(rows[:, :2], rows[:, 2:], refine=True).to_numpy()
    if ext == ".npz":
        with np.load(dst, allow_pickle=False) as f:
            got_q, got_status, got_pos = f["q"], list(f["status"]), f["position_error"]
    elif ext == ".csv":
        lines = dst.read_text().splitlines()
        head = lines[0].split(",")
        assert head[:4] == ["index", "x1", "x2", "z1"]
        body = [dict(zip(head, line.split(","))) for line in lines[1:]]
        got_q = np.array([[float(b[f"q{j}"]) for j in (1, 2, 3)] for b in body])
        got_status = [b["status"] for b in body]
        got_pos = np.array([float(b["position_error_m"]) for b in body])
        assert [int(b["index"]) for b in body] == [0, 1, 2]
    else:
        doc = json.loads(dst.read_text())
        got_q = np.array([r["q"] for r in doc["results"]])
        got_status = [r["status"] for r in doc["results"]]
        got_pos = np.array([r["position_error_m"] for r in doc["results"]])
        assert doc["summary"]["targets"] == 3
    np.testing.assert_array_equal(got_q, want["q"])
    np.testing.assert_array_equal(got_pos, want["position_error"])
    assert got_status == ["reachable", "reachable", "unreachable"]


def test_solve_out_with_an_unknown_extension_is_refused(ckpt, tmp_path):
    np.save(tmp_path / "t.npy", np.array([[1.2, 0.8]]))
    one_error(*call(["solve", ckpt, "--input", tmp_path / "t.npy", "--out", tmp_path / "r.txt"]), 2, ".npz or .csv or .json")


@pytest.mark.parametrize("fmt, name", [pytest.param("onnx", "m.onnx", marks=pytest.mark.slow), ("torchscript", "m.pt"),
                                       ("numpy", "m.npz")])
def test_exports_carry_the_arm_home_region_z_range_normalisation_and_version(ckpt, tmp_path, fmt, name):
    out = tmp_path / name
    code, _, err = call(["export", ckpt, "--out", out, "--no-check"])  # format from the extension
    assert code == 0, err
    if fmt == "onnx":
        import onnx

        meta = json.loads({p.key: p.value for p in onnx.load(str(out)).metadata_props}["mnn_meta"])
    elif fmt == "torchscript":
        extra = {"mnn_meta.json": ""}
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)  # torch.jit is deprecated in torch >= 2.9
            torch.jit.load(str(out), _extra_files=extra)
        meta = json.loads(extra["mnn_meta.json"])
    else:
        from mnn_torch.export import NumpyStep

        meta = NumpyStep.load(out).meta
    train_meta = load_dataset_meta(ckpt)
    assert meta["arm"] == train_meta["arm"] and meta["home"] == train_meta["home"]
    assert meta["region"] == train_meta["region"] and meta["z_range"] == [-0.1, 0.1]
    assert meta["q0_mode"] == "fixed" and meta["mnn_torch_version"] == mnn_torch.__version__
    model = mnn_torch.load(ckpt).model
    assert meta["normalisation"]["in_mean"] == model.in_mean.double().tolist()
    assert meta["normalisation"]["out_std"] == model.out_std.double().tolist()


def load_dataset_meta(ckpt):
    from mnn_torch.checkpoint import load_checkpoint

    return load_checkpoint(ckpt).info["dataset"]["train"]


def test_export_refuses_an_extension_that_does_not_match_the_format(ckpt, tmp_path):
    one_error(*call(["export", ckpt, "--format", "onnx", "--out", tmp_path / "a.npz"]), 2, "must end in .onnx")
    one_error(*call(["export", ckpt, "--out", tmp_path / "a.bin"]), 2, "unknown export extension '.bin'")
    assert not list(tmp_path.iterdir())


# ------------------------------------------------ 8. Python API
def test_version_comes_from_the_package_and_mnn_version_prints_it():
    text = (ROOT / "pyproject.toml").read_text()
    assert mnn_torch.__version__ == re.search(r'^version\s*=\s*"([^"]+)"', text, re.M).group(1)
    code, out, err = call(["--version"])
    assert code == 0 and out.strip() == f"mnn-torch {mnn_torch.__version__}"


def test_load_solve_step_and_export_agree_with_the_cli_and_the_model(ckpt, tmp_path):
    solver = mnn_torch.load(ckpt)
    out = solver.solve([1.2, 0.8], refine=True)  # one target as a flat pair
    code, cli_out, _ = call(["solve", ckpt, "--x", "1.2", "0.8", "--refine", "--json"])
    assert out.q[0].tolist() == json.loads(cli_out)["q"]
    assert bool(out.in_domain[0]) and out.status_names() == ["reachable"]
    # step() carries the memory: two steps equal the network run over the 2-point sequence
    xs = torch.tensor([[1.2, 0.8], [1.25, 0.78]], dtype=F64)
    q1, state = solver.step(xs[0])
    q2, state = solver.step(xs[1], state=state)
    u = torch.cat([xs, torch.zeros(2, 1, dtype=F64)], -1)[None].to(next(solver.model.parameters()).dtype)
    seq, _ = solver.model(u)
    torch.testing.assert_close(torch.cat([q1, q2]), seq[0].double(), rtol=0, atol=1e-12)
    info = solver.export(tmp_path / "s.npz")
    assert info.format == "numpy" and info.check_max_abs_diff <= 1e-9


def _readme_example() -> str:
    text = (ROOT / "README.md").read_text()
    section = text.split("## Python API", 1)[1]
    return re.search(r"```python\n(.*?)```", section, re.S).group(1)


def test_the_readme_python_example_runs_against_a_tiny_checkpoint(ckpt, tmp_path, monkeypatch):
    (tmp_path / "runs" / "paper").mkdir(parents=True)
    (tmp_path / "runs" / "paper" / "best.ckpt").write_bytes(ckpt.read_bytes())
    monkeypatch.chdir(tmp_path)
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        exec(compile(_readme_example(), "README.md", "exec"), {})
    assert mnn_torch.__version__ in out.getvalue()
    assert any(p.suffix == ".npz" for p in tmp_path.iterdir())


# ------------------------------------------------ 9. progress off a terminal
@pytest.mark.slow
def test_progress_lines_go_to_stderr_when_it_is_not_a_terminal(tmp_path, monkeypatch):
    monkeypatch.setattr(common.progress, "EVERY", 0.0)
    code, out, err = call(["train", DEBUG, "--out", tmp_path / "r", "--set", "train.max_iter=3", "--json"])
    assert code == 0
    lines = [ln for ln in err.splitlines() if not ln.startswith("solving: ")]  # a dataset build, unless cached
    assert [ln.split(" SSE")[0] for ln in lines] == ["training: 1/3", "training: 2/3", "training: 3/3"]
    sse = float(lines[-1].split("SSE ")[1].split()[0])
    assert sse == pytest.approx(json.loads(out)["sse"], rel=1e-4)
    code, out, err = call(["dataset", "build", DEBUG, "--out", tmp_path / "d", "--no-cache", "--json"])
    assert code == 0 and err.splitlines() and all(ln.startswith("solving: ") for ln in err.splitlines())
    assert load_dataset(tmp_path / "d" / "train.npz").meta["counts"]["kept"] == json.loads(out)["train"]["kept"]
