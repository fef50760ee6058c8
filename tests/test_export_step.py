"""Tests for mnn_torch.export: the single-step network with explicit state
(ONNX via onnxruntime, TorchScript, the lean numpy step) and `mnn export`.

Parity is checked the way a control loop uses the export: 50 steps, the
state outputs fed back as the next inputs, against the torch model.
"""

import copy
import json
import sys
import warnings

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from mnn_cli.main import app
from mnn_torch.checkpoint import load_model
from mnn_torch.config import config_from_dict
from mnn_torch.data.build import build_datasets
from mnn_torch.export import (
    ExportError,
    check_export,
    NumpyStep,
    export_model,
    export_onnx,
    export_torchscript,
    io_names,
    onnx_session,
)
from mnn_torch.nn.model import MNN, StaticMLP
from mnn_torch.train.trainer import train

F32, F64 = torch.float32, torch.float64
STEPS = 50


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    root = tmp_path_factory.mktemp("export")
    cfg = config_from_dict(
        {
            "name": "tiny",
            "data": {"train_points": 80, "test_points": 30, "sequence_length": 10},
            "model": {"hidden": [8]},
            "train": {"direction": "lbfgs", "max_iter": 15, "checkpoint_every": 15},
        }
    )
    train_ds, test_ds, _ = build_datasets(cfg, cache_dir=root / "cache")
    train(cfg, train_ds, test_ds, root / "run", make_plot=False)
    ckpt = root / "run" / "best.ckpt"
    model, _, _ = load_model(ckpt)
    return {"ckpt": ckpt, "model": model, "root": root}


def drive(model, batch=3, seed=0):
    """A smooth input sequence (STEPS, batch, n_in) around the training inputs."""
    rng = np.random.default_rng(seed)
    mean, std = model.in_mean.double().numpy(), model.in_std.double().numpy()
    walk = np.cumsum(rng.normal(0, 0.15, (STEPS, batch, model.n_in)), 0)
    return mean + std * np.tanh(walk)


def ort_loop(path, model, u):
    """Step an exported ONNX graph by hand: names from io_names, state fed back."""
    sess = onnx_session(path)
    ins, outs = io_names(model)
    feed = {name: np.zeros((u.shape[1], s.shape[1]), np.float32) for name, s in zip(ins[1:], model.init_state(1))}
    ys = []
    for k in range(u.shape[0]):
        feed["u"] = u[k].astype(np.float32)
        res = dict(zip(outs, sess.run(outs, feed)))
        ys.append(res["y"])
        feed = {name: res[name + "_next"] for name in ins[1:]}
    return np.stack(ys)


@torch.no_grad()
def torch_steps(model, u, dtype):
    m = copy.deepcopy(model).to(dtype)
    state = m.init_state(u.shape[1], dtype)
    ys = []
    for k in range(u.shape[0]):
        y, state = m.step(torch.as_tensor(u[k], dtype=dtype), state)
        ys.append(y.numpy())
    return np.stack(ys)


def test_io_names_are_u_then_every_state_tensor_and_their_next_values():
    ins, outs = io_names(MNN(3, [15], 3))
    assert ins == ["u", "vm0", "v0", "vm1", "v1"]
    assert outs == ["y", "vm0_next", "v0_next", "vm1_next", "v1_next"]
    assert io_names(StaticMLP(3, [5], 3)) == (["u"], ["y"])


def test_onnx_step_matches_torch_to_1e5_over_50_steps_with_state_fed_back(trained, tmp_path):
    pytest.importorskip("onnxruntime")
    model = trained["model"]
    path = tmp_path / "step.onnx"
    export_onnx(model, path, dtype="float32")
    u = drive(model)
    got = ort_loop(path, model, u)
    ref = torch_steps(model, u, F32)
    assert np.abs(got - ref).max() <= 1e-5
    # and it is the trained network over the whole sequence (forward pass, float64)
    with torch.no_grad():
        whole, _ = model(torch.as_tensor(u.transpose(1, 0, 2), dtype=F64))
    assert np.abs(got - whole.numpy().transpose(1, 0, 2)).max() <= 1e-4


def test_onnx_graph_declares_the_documented_names_and_a_dynamic_batch(trained, tmp_path):
    pytest.importorskip("onnxruntime")
    model = trained["model"]
    path = tmp_path / "step.onnx"
    info = export_onnx(model, path)
    sess = onnx_session(path)
    ins, outs = io_names(model)
    assert [i.name for i in sess.get_inputs()] == ins == info.inputs
    assert [o.name for o in sess.get_outputs()] == outs == info.outputs
    for batch in (1, 7):
        feed = {name: np.zeros((batch, s.shape[1]), np.float32) for name, s in zip(ins, [torch.zeros(1, model.n_in), *model.init_state(1)])}
        res = sess.run(None, feed)
        assert res[0].shape == (batch, model.n_out)


def test_onnx_signature_keeps_unused_state_inputs_for_memory_delay_0(tmp_path):
    pytest.importorskip("onnxruntime")
    torch.manual_seed(0)
    model = MNN(3, [6, 4], 3, memory_delay=0, direct_input=True)
    path = tmp_path / "d0.onnx"
    export_onnx(model, path)
    sess = onnx_session(path)
    assert [i.name for i in sess.get_inputs()] == io_names(model)[0]
    u = np.random.default_rng(1).normal(size=(STEPS, 2, 3))
    assert np.abs(ort_loop(path, model, u) - torch_steps(model, u, F32)).max() <= 1e-5


def test_torchscript_step_matches_model_step_over_50_steps(trained, tmp_path):
    model = trained["model"]
    path = tmp_path / "step.pt"
    export_torchscript(model, path, dtype="float32")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # torch >= 2.9 deprecates torch.jit
        mod = torch.jit.load(str(path))
    u = drive(model, seed=2)
    state = model.init_state(3, F32)
    got = []
    with torch.no_grad():
        for k in range(STEPS):
            y, *state = mod(torch.as_tensor(u[k], dtype=F32), *state)
            got.append(y.numpy())
    assert np.abs(np.stack(got) - torch_steps(model, u, F32)).max() <= 1e-6


@pytest.mark.parametrize(
    "make",
    [
        lambda: MNN(3, [8], 3),
        lambda: MNN(3, [6, 4], 3, memory_delay=0, direct_input=True),
        lambda: MNN(3, [8], 3, memory_delay=0, output_memory=True),
        lambda: MNN(3, [6, 4], 3, memory_delay=1, direct_input=True, output_memory=True),
        lambda: StaticMLP(3, [5], 3),
        lambda: StaticMLP(3, [5, 4], 3, activation="tanh"),
        lambda: StaticMLP(3, [5, 4], 3, init_range=None, activation="silu"),
    ],
)
def test_numpy_step_matches_model_step_in_float64_after_save_and_load(make, tmp_path):
    torch.manual_seed(3)
    model = make().double()
    model.set_normalization([0.5, 1.0, 0.0], [0.7, 0.8, 0.05], [0.1, 1.2, -0.3], [0.6, 0.9, 1.1])
    path = tmp_path / "step.npz"
    NumpyStep.from_model(model).save(path)
    ns = NumpyStep.load(path)
    u = drive(model, seed=4)
    state = ns.init_state(3)
    got = []
    for k in range(STEPS):
        y, state = ns.step(u[k], state)
        got.append(y)
    assert np.abs(np.stack(got) - torch_steps(model, u, F64)).max() <= 1e-12


def test_numpy_step_single_query_equals_the_batched_row():
    torch.manual_seed(4)
    ns = NumpyStep.from_model(MNN(3, [8], 3))
    u = np.array([[1.0, 2.0, 0.0], [0.5, 1.5, 0.1]])
    s1, sb = ns.init_state(), ns.init_state(2)
    for _ in range(3):
        y1, s1 = ns.step(u[0], s1)
        yb, sb = ns.step(u, sb)
    assert y1.shape == (3,)
    np.testing.assert_allclose(y1, yb[0], rtol=1e-13, atol=1e-13)


def test_missing_onnxruntime_is_one_clear_error(trained, tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "onnxruntime", None)  # import now raises ImportError
    with pytest.raises(ExportError, match="onnxruntime is not installed"):
        onnx_session(tmp_path / "x.onnx")
    res = CliRunner().invoke(app, ["export", str(trained["ckpt"]), "--format", "onnx", "--out", str(tmp_path / "m.onnx")])
    assert res.exit_code == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "onnxruntime is not installed" in lines[0]


@pytest.mark.parametrize("fmt, name", [("onnx", "m.onnx"), ("torchscript", "m.pt"), ("numpy", "m.npz")])
def test_cli_export_writes_the_file_and_reports_names_and_parity(trained, tmp_path, fmt, name):
    if fmt == "onnx":
        pytest.importorskip("onnxruntime")
    out = tmp_path / name
    res = CliRunner().invoke(app, ["export", str(trained["ckpt"]), "--format", fmt, "--out", str(out), "--json"])
    assert res.exit_code == 0, res.output
    rep = json.loads(res.stdout)
    assert out.exists() and rep["inputs"] == ["u", "vm0", "v0", "vm1", "v1"]
    assert rep["check_steps"] == STEPS and rep["check_max_abs_diff"] <= 1e-5


def test_cli_export_unknown_format_is_a_usage_error(trained, tmp_path):
    res = CliRunner().invoke(app, ["export", str(trained["ckpt"]), "--format", "tflite", "--out", str(tmp_path / "m")])
    assert res.exit_code == 2 and res.stderr.startswith("error: --format")


def test_export_model_rejects_unknown_formats():
    with pytest.raises(ExportError, match="unknown export format"):
        export_model(MNN(3, [4], 3), "tflite", "x")


@pytest.mark.parametrize("output_memory", [False, True])
@pytest.mark.parametrize("delay", [0, 1])
def test_numpy_step_is_the_network_to_1e12_over_2000_steps(delay, output_memory):
    """The numpy copy of the step against the one definition on the model,
    over a long streaming run in float64: both the torch step loop and the
    sequence forward pass (parallel scan)."""
    torch.manual_seed(11)
    model = MNN(3, [7], 3, memory_delay=delay, direct_input=True, output_memory=output_memory).double()
    model.set_normalization([0.5, 1.0, 0.0], [0.7, 0.8, 0.05], [0.1, 1.2, -0.3], [0.6, 0.9, 1.1])
    T = 2000
    rng = np.random.default_rng(5)
    u = np.array([0.5, 1.0, 0.0]) + np.array([0.7, 0.8, 0.05]) * np.tanh(np.cumsum(rng.normal(0, 0.1, (T, 2, 3)), 0))
    ns = NumpyStep.from_model(model)
    state, got = ns.init_state(2), []
    for k in range(T):
        y, state = ns.step(u[k], state)
        got.append(y)
    got = np.stack(got)
    with torch.no_grad():
        whole, _ = model(torch.as_tensor(u.transpose(1, 0, 2)))
    assert np.abs(got - torch_steps(model, u, F64)).max() <= 1e-12
    assert np.abs(got - whole.numpy().transpose(1, 0, 2)).max() <= 1e-12


def test_onnx_and_torchscript_export_carry_the_output_memory_state(tmp_path):
    pytest.importorskip("onnxruntime")
    torch.manual_seed(2)
    model = MNN(3, [6], 3, memory_delay=0, output_memory=True)
    ins, outs = io_names(model)
    assert ins == ["u", "vm0", "v0", "vm1", "v1", "vm2", "v2"] and outs[-2:] == ["vm2_next", "v2_next"]
    path = tmp_path / "om.onnx"
    export_onnx(model, path)
    u = np.random.default_rng(1).normal(size=(STEPS, 2, 3))
    assert np.abs(ort_loop(path, model, u) - torch_steps(model, u, F32)).max() <= 1e-5
    info = export_torchscript(model, tmp_path / "om.pt")
    assert info.inputs == ins


@pytest.mark.parametrize("activation", ["tanh", "silu"])
def test_onnx_export_of_a_tanh_or_silu_mlp_matches_torch(activation, tmp_path):
    torch.manual_seed(5)
    model = StaticMLP(4, [16, 16], 3, init_range=None, activation=activation)
    model.set_normalization([0.1, 0.2, 0.3, 0.0], [0.5, 0.5, 0.5, 0.1], [0.0, 1.0, -1.0], [0.3, 0.3, 0.3])
    info = export_model(model, "onnx", tmp_path / "m.onnx")
    assert check_export(model, info) <= 1e-5
