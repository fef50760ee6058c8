"""Exports of a seeded network (mnn_torch.export.seeded): q from (x, z, seed) in ONNX, TorchScript
and numpy, the input coding inside the file.

Each property is checked against an independent computation: the coding's pieces against the
chain's own extended residual, extended Jacobian and null space (LU-based, a different
factorisation from the export's QR and Cholesky), and :func:`seeded_inputs`; every format's q for the shipped pose arm against the torch path is
tests/test_conformance.py's; here Baillieul's basis, singular seeds and half turns against the
torch path computed here (seeded_inputs, then the model), and the trained network's file against
``NetworkIK.solve``. Two networks: a seeded MLP with random weights (its correction
is far from zero, so the network's part of q is tested, not only the coding's) and a tiny one
trained through ``mnn train``.
"""

from __future__ import annotations

import copy
import json
import math
import warnings

import numpy as np
import pytest
import torch

from cli_call import call
from conftest import cache_dir
from mnn_torch.checkpoint import load_checkpoint, save_checkpoint
from mnn_torch.config import load_config
from mnn_torch.data.regions import Reach, uniform_postures
from mnn_torch.export import ExportError, ExportInfo, NumpyStep
from mnn_torch.export.ops import so3_log as export_so3_log
from mnn_torch.export.seeded import (
    NumpySeededStep,
    SeededCoding,
    export_seeded,
    run_seeded_export,
    seeded_constants,
    seeded_metadata,
)
from mnn_torch.kinematics.arms import make_arm
from mnn_torch.kinematics.chain import SerialChain
from mnn_torch.kinematics.rotations import pose_code, so3_exp, so3_log
from mnn_torch.kinematics.urdf import panda_urdf_path
from mnn_torch.runtime.network_ik import NetworkIK, load_network_ik
from mnn_torch.nn.model import StaticMLP
from mnn_torch.nn.seeded import LAMBDA, MAX_STEP, anchored_inputs, seeded_inputs

F64 = torch.float64
HOME = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]
DOMAIN = {"region": {"kind": "seeded", "reach_m": 0.1, "reach_deg": 20.0}, "z_range": [-0.01, 0.01]}
LIMIT = {"float32": 1e-4, "float64": 1e-9}
FORMATS = [("onnx", ".onnx", "float32"), ("onnx", ".onnx", "float64"), ("torchscript", ".pt", "float32"),
           ("torchscript", ".pt", "float64"), ("numpy", ".npz", "float64")]

CONFIG = """\
name: ws-export
arm: {urdf: package://mnn_torch/robots/panda.urdf, tip_link: panda_link8, task: pose}
data:
  region: {kind: seeded, reach_m: 0.1, reach_deg: 20}
  home: [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]
  train_points: 200
  test_points: 50
  sequence_length: 1
  paths: random
  z_range: [-0.01, 0.01]
  z_zero_fraction: 0.8
model: {kind: mlp, hidden: [16], activation: silu, init_range: null}
train: {optimizer: adam, lr: 0.003, batch_points: 64, epochs_per_iteration: 1, loss: task, task_null_weight: 0.25, max_iter: 3, patience: 1000, dtype: float32, checkpoint_every: 3}
eval: {line: null}
"""


# ------------------------------------------------------------ fixtures and helpers
@pytest.fixture(scope="module")
def arm():
    """The Panda pose task (n = 7, m = 6, r = 1: the cofactor basis)."""
    return make_arm(load_config("configs/panda-workspace.yaml").arm)


@pytest.fixture(scope="module")
def position_arm():
    """The Panda position task (r = 4: Baillieul's basis) with unequal weights and a criterion
    weight, so that N^T diag(w a) is not N^T."""
    return SerialChain(panda_urdf_path(), "panda_link8", task="position", weights=[1.0, 2.0, 0.5, 1.0, 3.0, 1.0, 1.5],
                       criterion="displacement", criterion_weights=[2.0])


def near_targets(arm, count: int, rng_seed: int, reach=Reach(0.1, math.radians(20))):
    """(x, z, seeds) float64 tensors: seeds uniform inside the limits, targets within reach of
    their poses, z uniform in [-0.01, 0.01]."""
    rng = np.random.default_rng(rng_seed)
    seeds = uniform_postures(arm, rng, count)
    x = reach.sample(rng, arm.fk(torch.as_tensor(seeds)).numpy())
    z = rng.uniform(-0.01, 0.01, size=(count, arm.r))
    return torch.as_tensor(x), torch.as_tensor(z), torch.as_tensor(seeds)


def random_net(arm, seed: int = 0) -> StaticMLP:
    """A seeded, anchored MLP with random weights and the coding's normalisation (float64)."""
    model = StaticMLP(5 * arm.n, [16, 16], arm.n, init_range=None, activation="silu", anchor=anchored_inputs(arm.n))
    model.reset_parameters(torch.Generator().manual_seed(seed))
    x, z, seeds = near_targets(arm, 256, 100 + seed)
    u, _ = seeded_inputs(arm, x, z, seeds)
    with torch.no_grad():
        model.in_mean.copy_(u.mean(0))
        model.in_std.copy_(u.std(0).clamp(min=1e-3))
        model.out_std.fill_(0.05)
    return model.double()


@torch.no_grad()
def torch_path(model, arm, x, z, seeds, dtype=F64):
    """q = base + model(u) with u, base = seeded_inputs (float64), the model in ``dtype``."""
    u, base = seeded_inputs(arm, x, z, seeds)
    y, _ = copy.deepcopy(model).to(dtype).step(u.to(dtype), ())
    return (base + y.to(F64)).numpy(), base.numpy()


def rounded(dtype: str, *arrays):
    """The arrays as the export's inputs carry them (float32 rounding), back in float64."""
    return [torch.as_tensor(np.asarray(a).astype(np.float32 if dtype == "float32" else np.float64), dtype=F64)
            for a in arrays]


def read_meta(path, fmt: str) -> dict:
    """The metadata written into an export, read back as a user would."""
    if fmt == "onnx":
        import onnx

        return json.loads({p.key: p.value for p in onnx.load(str(path)).metadata_props}["mnn_meta"])
    if fmt == "torchscript":
        extra = {"mnn_meta.json": ""}
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            torch.jit.load(str(path), _extra_files=extra)
        return json.loads(extra["mnn_meta.json"])
    return NumpySeededStep.load(path).meta


def one_error(code, out, err, *fragments):
    """A refusal: a non-zero exit code and one non-empty stderr line naming the fragments, no traceback."""
    assert "Traceback" not in out + err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    for f in fragments:
        assert f in lines[0], lines[0]
    assert code != 0


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory):
    """A tiny seeded Panda pose network, trained through `mnn train`."""
    folder = tmp_path_factory.mktemp("ws-export")
    config = folder / "ws-export.yaml"
    config.write_text(CONFIG)
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("MNN_CACHE", str(cache_dir(tmp_path_factory)))
        code, out, err = call(["train", config, "--out", folder / "run", "--json"])
    assert code == 0, err
    return folder / "run" / "best.ckpt"


@pytest.fixture(scope="module")
def trained(ckpt):
    ik = load_network_ik(ckpt)
    assert ik.seeded
    return ik


# ------------------------------------------------------------ the coding
@pytest.mark.parametrize("which", ["arm", "position_arm"])
def test_the_coding_at_the_seed_is_the_chains_residual_extended_jacobian_and_null_space(which, request):
    arm = request.getfixturevalue(which)
    x, z, s = near_targets(arm, 64, 1)
    coding = SeededCoding(seeded_constants(arm))
    ns = NumpySeededStep(NumpyStep.from_model(random_net(arm)), {"seeded": seeded_constants(arm)})
    r_ref, JF_ref = arm.extended_residual_and_jacobian(s, s, x, z)
    N_ref = arm.null_space(s)
    u_ref, base_ref = seeded_inputs(arm, x, z, s)
    scale = lambda t: 1.0 + t.abs().amax((-1, -2), keepdim=True)  # noqa: E731 - per posture
    r, JF = coding.residual_and_jacobian(x, z, s)
    rn, JFn = (torch.as_tensor(a) for a in ns.residual_and_jacobian(x.numpy(), z.numpy(), s.numpy()))
    for got_r, got_JF in ((r, JF), (rn, JFn)):
        assert torch.allclose(got_r, r_ref, rtol=0, atol=1e-12)
        # J_F at the seed: [J_task; N^T diag(w a)], the chain's full dg/dq where grad phi = 0
        assert float(((got_JF - JF_ref).abs() / scale(JF_ref)).max()) < 1e-11
    J = arm.jacobian(s)
    for N in (coding.null_space(J), torch.as_tensor(ns.null_space(J.numpy()))):
        assert float(((N - N_ref).abs() / scale(N_ref)).max()) < 1e-11
    for u, base in (coding(x, z, s), [torch.as_tensor(a) for a in ns.coding(x.numpy(), z.numpy(), s.numpy())]):
        assert torch.allclose(u, u_ref, rtol=0, atol=1e-11) and torch.allclose(base, base_ref, rtol=0, atol=1e-11)


def test_the_rotation_log_agrees_with_so3_log_in_all_three_regimes():
    rng = np.random.default_rng(2)
    axis = torch.as_tensor(rng.normal(size=(600, 3)))
    axis = axis / torch.linalg.vector_norm(axis, dim=-1, keepdim=True)
    # small (below 1e-3 rad), middle, near pi (cos < -0.5) and pi itself
    angle = torch.as_tensor(np.concatenate([rng.uniform(0, 1e-3, 150), rng.uniform(1e-3, 2.0, 150),
                                            rng.uniform(2.1, math.pi, 290), np.full(10, math.pi)]))
    E = so3_exp(axis * angle[:, None])
    ref = so3_log(E)
    assert torch.allclose(export_so3_log(E), ref, rtol=0, atol=1e-12)
    assert torch.allclose(torch.linalg.vector_norm(ref, dim=-1), angle, atol=1e-7)


# ------------------------------------------------------------ every format against the torch path
@pytest.mark.parametrize("fmt, ext", [("onnx", ".onnx"), ("torchscript", ".pt"), ("numpy", ".npz")])
def test_baillieuls_basis_and_the_weights_are_exported_too(position_arm, fmt, ext, tmp_path):
    if fmt == "onnx":
        pytest.importorskip("onnxruntime")
    model = random_net(position_arm, 1)
    info = export_seeded(model, position_arm, fmt, tmp_path / f"seeded{ext}", "float64")
    x, z, s = near_targets(position_arm, 200, 4)
    ref, _ = torch_path(model, position_arm, x, z, s)
    assert np.abs(run_seeded_export(info, x.numpy(), z.numpy(), s.numpy()) - ref).max() <= 1e-10


def test_singular_seeds_and_half_turns_give_the_torch_paths_answer(arm, tmp_path):
    pytest.importorskip("onnxruntime")
    rng = np.random.default_rng(5)
    s = torch.as_tensor(uniform_postures(arm, rng, 12))
    s[0] = 0.0  # the arm stretched upright: J loses rank, every cofactor is 0
    s[1, 1:] = 0.0
    p, R = arm.fk_pose(s)
    axis = torch.as_tensor(rng.normal(size=(12, 3)))
    axis = axis / torch.linalg.vector_norm(axis, dim=-1, keepdim=True)
    angle = torch.tensor([math.pi, math.pi - 1e-5, 3.0, 2.2] * 3, dtype=F64)[:, None]
    x = pose_code(p + 0.3 * torch.as_tensor(rng.normal(size=(12, 3))), R @ so3_exp(axis * angle))
    z = torch.as_tensor(rng.normal(size=(12, 1)))
    model = random_net(arm)
    ref, _ = torch_path(model, arm, x, z, s)
    for fmt, ext in (("onnx", ".onnx"), ("torchscript", ".pt"), ("numpy", ".npz")):
        got = run_seeded_export(export_seeded(model, arm, fmt, tmp_path / f"e{ext}", "float64"), x.numpy(), z.numpy(), s.numpy())
        assert np.isfinite(got).all() and np.abs(got - ref).max() <= 1e-9, fmt


def test_the_anchored_numpy_network_is_the_torch_network_and_zero_at_the_seeds_own_pose(arm):
    model = random_net(arm)
    x, z, s = near_targets(arm, 50, 6)
    u, _ = seeded_inputs(arm, x, z, s)
    step = NumpyStep.from_model(model)
    with torch.no_grad():
        ref = model.step(u, ())[0].numpy()
    assert np.abs(step.step(u.numpy())[0] - ref).max() <= 1e-12
    u0 = u.clone()
    u0[:, anchored_inputs(arm.n)] = 0.0  # the target is the seed's own pose, z = 0
    assert np.array_equal(step.step(u0.numpy())[0], np.zeros((50, arm.n)))


# ------------------------------------------------------------ NetworkIK.export, metadata, refusals
@pytest.mark.parametrize("fmt, ext, dtype", [FORMATS[0], FORMATS[3], FORMATS[4]])
def test_network_ik_writes_a_checked_file_whose_metadata_round_trips(trained, fmt, ext, dtype, tmp_path):
    if fmt == "onnx":
        pytest.importorskip("onnxruntime")
    path = tmp_path / f"seeded{ext}"
    info = trained.export(path, dtype=dtype)
    assert info.format == fmt and info.check_targets == 64 and info.check_max_abs_diff <= LIMIT[info.dtype]
    meta = read_meta(path, fmt)
    assert meta == json.loads(json.dumps(seeded_metadata(trained.model, trained.arm, trained.info)))
    assert meta["inputs"] == ["x", "z", "seed"] and meta["outputs"] == ["q"]
    block = meta["seeded"]
    assert block["LAMBDA"] == LAMBDA and block["MAX_STEP"] == MAX_STEP and block["criterion"] == "displacement"
    assert (block["n"], block["m"], block["r"], block["x_dim"]) == (7, 6, 1, 9)
    c = trained.arm.constants(F64, "cpu")
    for key in ("A", "t", "Rtip", "ttip"):
        assert torch.equal(torch.tensor(block[key], dtype=F64), c[key]), key
    assert meta["region"] == trained.domain["region"] and meta["z_range"] == trained.domain["z_range"]
    # the metadata alone rebuilds the coding
    x, z, s = near_targets(trained.arm, 20, 7)
    u, base = SeededCoding(block)(x, z, s)
    u_ref, base_ref = seeded_inputs(trained.arm, x, z, s)
    assert torch.allclose(u, u_ref, rtol=0, atol=1e-11) and torch.allclose(base, base_ref, rtol=0, atol=1e-11)


def test_the_file_answers_what_solve_answers_without_refine_within_the_reach(trained, tmp_path):
    info = trained.export(tmp_path / "seeded.npz")
    x, z, s = near_targets(trained.arm, 30, 8)
    res = trained.solve(x.numpy(), z=z.numpy(), seed=s.numpy())
    assert bool(res.in_domain.all())
    got = NumpySeededStep.load(info.path)(x.numpy(), z.numpy(), s.numpy())
    assert np.abs(got - res.q.numpy()).max() <= 1e-5  # the checkpoint's float32 network
    one = NumpySeededStep.load(info.path).step(x[0].numpy(), seed=s[0].numpy())  # one query, z = 0
    assert one.shape == (7,) and np.abs(one - trained.solve(x[0].numpy(), seed=s[0].numpy()).q[0].numpy()).max() <= 1e-5


@pytest.mark.parametrize("criterion", ["joint_limits", ["displacement", "joint_limits"], "manipulability"])
def test_a_seeded_export_of_another_criterion_is_refused_before_anything_is_written(criterion, tmp_path):
    arm = SerialChain(panda_urdf_path(), "panda_link8", task="pose", criterion=criterion)
    model = StaticMLP(5 * arm.n, [4], arm.n).double()
    ik = NetworkIK(model, arm, home=HOME, domain=DOMAIN)
    with pytest.raises(ExportError, match="displacement criterion only"):
        ik.export(tmp_path / "seeded.onnx")
    assert not (tmp_path / "seeded.onnx").exists()


def test_each_numpy_loader_refuses_the_other_kind_of_file(trained, tmp_path):
    trained.export(tmp_path / "seeded.npz", check=False)
    with pytest.raises(ExportError, match="NumpySeededStep"):
        NumpyStep.load(tmp_path / "seeded.npz")
    plain = NumpyStep.from_model(StaticMLP(3, [4], 3))
    plain.save(tmp_path / "plain.npz")
    with pytest.raises(ExportError, match="not a seeded export"):
        NumpySeededStep.load(tmp_path / "plain.npz")


# ------------------------------------------------------------ the command line
def test_mnn_export_of_a_seeded_checkpoint_writes_a_file_answering_the_torch_path(ckpt, trained, tmp_path):
    pytest.importorskip("onnxruntime")
    out = tmp_path / "seeded.onnx"
    code, text, err = call(["export", ckpt, "--out", out, "--json"])
    assert code == 0, err
    rep = json.loads(text)
    assert rep["inputs"] == ["x", "z", "seed"] and rep["outputs"] == ["q"] and rep["check_targets"] == 64
    assert rep["shapes"] == {"x": ["B", 9], "z": ["B", 1], "seed": ["B", 7], "q": ["B", 7]}
    assert rep["check_max_abs_diff"] <= 1e-4
    x, z, s = rounded("float32", *near_targets(trained.arm, 40, 9))
    ref, _ = torch_path(trained.model, trained.arm, x, z, s, torch.float32)
    written = ExportInfo(str(out), "onnx", "float32", rep["inputs"], rep["outputs"])
    assert np.abs(run_seeded_export(written, x.numpy(), z.numpy(), s.numpy()) - ref).max() <= 1e-5
    code, table, err = call(["export", ckpt, "--out", tmp_path / "seeded.npz"])
    assert code == 0, err
    assert "max |q - torch path| over 64 seeds" in table and "seed ('B', 7)" in table


def test_mnn_export_refuses_a_seeded_checkpoint_of_another_criterion_in_one_line(ckpt, tmp_path):
    c = load_checkpoint(ckpt)
    c.info["config"]["arm"]["criterion"] = "manipulability"
    other = save_checkpoint(tmp_path / "manipulability.ckpt", c)
    out = tmp_path / "seeded.pt"
    one_error(*call(["export", other, "--out", out]), "displacement criterion only", "manipulability")
    assert not out.exists()
    one_error(*call(["export", ckpt, "--out", tmp_path / "seeded.txt"]), "--out")
