"""The training recipe of the URDF presets: the static MLP's
activations and fan-in init, minibatch Adam epochs, the cosine learning rate,
their config validation, and arm records that do not depend on where the
package lies."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import pytest
import torch

from mnn_torch.kinematics.arms import same_arm
from mnn_torch.checkpoint import load_checkpoint
from mnn_torch.config import ConfigError
from mnn_torch.nn.adjoint import adjoint_gradients
from mnn_torch.nn.loss import sse_loss
from mnn_torch.nn.model import StaticMLP
from mnn_torch.train.trainer import train
from conftest import debug_config as cfg_of

F64 = torch.float64


pytestmark = pytest.mark.usefixtures("mnn_cache")


def run(sets, out, *overrides, **kw):
    return train(cfg_of(*overrides), sets[0], sets[1], out, make_plot=False, **kw)


def rows(run_dir):
    with open(Path(run_dir) / "metrics.csv", newline="") as f:
        return list(csv.DictReader(f))


MLP = ["model.kind=mlp", "model.hidden=[8, 8]", "model.activation=silu", "model.init_range=null", "train.optimizer=adam",
       "train.adam.lr=0.01"]


# ------------------------------------------------------------------ model
@pytest.mark.parametrize("activation, f", [("sigmoid", torch.sigmoid), ("tanh", torch.tanh),
                                           ("silu", lambda a: a / (1 + torch.exp(-a)))])
def test_mlp_forward_is_the_layer_equations_with_its_activation(activation, f):
    torch.manual_seed(0)
    m = StaticMLP(3, [5, 4], 2, activation=activation).double()
    m.set_normalization([0.1, 0.2, 0.3], [2.0, 0.5, 1.0], [1.0, -1.0], [0.5, 2.0])
    u = torch.randn(7, 3, dtype=F64)
    v = (u - m.in_mean) / m.in_std
    for c, layer in enumerate(m.layers):
        a = v @ layer.weight.T + layer.bias
        v = f(a) if c < 2 else a
    torch.testing.assert_close(m(u)[0], m.out_mean + m.out_std * v, rtol=1e-13, atol=1e-13)


def test_null_init_range_draws_each_layer_within_one_over_sqrt_fan_in():
    torch.manual_seed(1)
    m = StaticMLP(7, [256, 64], 7, init_range=None, activation="silu")
    for layer in m.layers:
        bound = layer.in_features ** -0.5
        for p in (layer.weight.detach(), layer.bias.detach()):
            assert float(p.abs().max()) <= bound
            assert float(p.abs().max()) > 0.9 * bound  # it uses the range, not a smaller one
    assert m.config()["init_range"] is None and m.config()["activation"] == "silu"


def test_tanh_adjoint_equals_autograd_and_silu_adjoint_is_refused():
    torch.manual_seed(2)
    m = StaticMLP(3, [6, 4], 2, activation="tanh").double()
    u, y = torch.randn(4, 5, 3, dtype=F64), torch.randn(4, 5, 2, dtype=F64)
    loss, grads = adjoint_gradients(m, u, y, None)
    names, params = zip(*m.named_parameters())
    auto = torch.autograd.grad(sse_loss(m(u)[0], y), params)
    for name, want in zip(names, auto):
        torch.testing.assert_close(grads[name], want, rtol=1e-10, atol=1e-12, msg=name)
    with pytest.raises(ValueError, match="sigmoid and tanh"):
        adjoint_gradients(StaticMLP(3, [4], 2, activation="silu").double(), u, y, None)


def test_mlp_rejects_an_unknown_activation_and_a_bad_range():
    with pytest.raises(ValueError, match="activation"):
        StaticMLP(3, [4], 2, activation="relu6")
    with pytest.raises(ValueError, match="init_range"):
        StaticMLP(3, [4], 2, init_range=0.0)


# ------------------------------------------------------------------ config
@pytest.mark.parametrize("overrides, key", [
    (["model.activation=relu"], "model.activation"),
    (["model.activation=tanh"], "model.activation"),  # the mnn stays sigmoid
    (["model.init_range=null"], "model.init_range"),  # the mnn needs a range
    (["train.adam.batch_points=64"], "train.adam.batch_points"),  # goldstein takes the full batch
    (["train.optimizer=adam", "train.adam.batch_points=0"], "train.adam.batch_points"),
    (["train.adam.lr_schedule=linear"], "train.adam.lr_schedule"),
    (["train.adam.lr=0.01", "train.adam.lr_end=0.1", "train.adam.lr_schedule=cosine"], "train.adam.lr_end"),
    (["train.adam.lr_end=0"], "train.adam.lr_end"),
    (["model.kind=mlp", "model.activation=silu", "train.gradient=adjoint"], "train.gradient"),
])
def test_bad_recipe_values_are_config_errors_naming_the_key(overrides, key):
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        cfg_of(*overrides)


# ------------------------------------------------------------------ training
@pytest.mark.slow
def test_an_adam_epoch_over_one_batch_of_every_point_is_the_full_batch_step(sets, tmp_path):
    """A batch at least as large as the set is the full batch: the same Adam
    steps, up to summation order (points vs padded sequences)."""
    full = run(sets, tmp_path / "full", *MLP, "train.max_iter=5", "train.dtype=float64")
    mini = run(sets, tmp_path / "mini", *MLP, "train.max_iter=5", "train.dtype=float64", "train.adam.batch_points=100000")
    assert mini.summary["evaluations"] == full.summary["evaluations"] == 5
    for a, b in zip(full.model.parameters(), mini.model.parameters()):
        torch.testing.assert_close(a, b, rtol=1e-10, atol=1e-12)


def test_an_epoch_takes_ceil_points_over_batch_steps_and_trains(sets, tmp_path):
    points = len(sets[0])
    res = run(sets, tmp_path / "r", *MLP, "train.max_iter=6", "train.adam.batch_points=16")
    assert res.summary["iterations"] == 6
    assert res.summary["evaluations"] == 6 * math.ceil(points / 16)
    sse = [float(r["sse"]) for r in rows(tmp_path / "r")]
    assert sse[-1] < 0.5 * sse[0]


def test_mnn_minibatches_hold_whole_sequences(sets, tmp_path):
    seqs = len(sets[0].sequence_slices())
    # sequence_length 10: 25 points -> 2 sequences per batch
    res = run(sets, tmp_path / "m", "train.optimizer=adam", "train.adam.lr=0.05", "train.max_iter=3", "train.adam.batch_points=25")
    assert res.summary["evaluations"] == 3 * math.ceil(seqs / 2)


def test_cosine_rate_follows_the_half_cosine_over_max_iter(sets, tmp_path):
    E, lr, end = 8, 0.02, 1e-4
    run(sets, tmp_path / "c", *MLP, f"train.max_iter={E}", f"train.adam.lr={lr}", f"train.adam.lr_end={end}",
        "train.adam.lr_schedule=cosine", "train.adam.batch_points=16")
    steps = math.ceil(len(sets[0]) / 16)
    for r in rows(tmp_path / "c"):
        e = int(r["iteration"]) - 1  # the row holds the rate of the epoch's last step
        p = (e + (steps - 1) / steps) / E
        want = end + 0.5 * (lr - end) * (1 + math.cos(math.pi * p))
        assert float(r["eta"]) == pytest.approx(want, rel=1e-12)


def test_constant_schedule_keeps_lr(sets, tmp_path):
    run(sets, tmp_path / "k", *MLP, "train.max_iter=3", "train.adam.lr=0.007", "train.adam.batch_points=16")
    assert {float(r["eta"]) for r in rows(tmp_path / "k")} == {0.007}


@pytest.mark.slow
def test_minibatch_run_resumes_bit_for_bit(sets, tmp_path):
    """Each epoch's batches are drawn from (seed, epoch): a run cut at 4 and
    resumed to 8 is the straight 8-epoch run, weights and trajectory."""
    opts = [*MLP, "train.adam.batch_points=16", "train.checkpoint_every=2"]
    straight = run(sets, tmp_path / "a", *opts, "train.max_iter=8")
    run(sets, tmp_path / "b", *opts, "train.max_iter=4")
    resumed = run(sets, tmp_path / "b", *opts, "train.max_iter=8", resume=tmp_path / "b" / "last.ckpt")
    assert resumed.summary["iterations"] == 8
    assert resumed.summary["sse"] == straight.summary["sse"]
    keep = ("iteration", "sse", "sset", "eta", "evals")
    assert [tuple(r[k] for k in keep) for r in rows(tmp_path / "a")] == [tuple(r[k] for k in keep) for r in rows(tmp_path / "b")]
    a, b = load_checkpoint(tmp_path / "a" / "last.ckpt").model, load_checkpoint(tmp_path / "b" / "last.ckpt").model
    assert all(torch.equal(a[k], b[k]) for k in a)


@pytest.mark.slow
def test_k_epochs_per_iteration_train_as_k_iterations_of_one_epoch(sets, tmp_path):
    """With a constant rate, 3 iterations of 2 epochs draw the batches of epochs 0..5
    in order: the 6-iteration one-epoch run's weights bit for bit, with half the
    SSE evaluations (the rows of every second iteration)."""
    one = run(sets, tmp_path / "one", *MLP, "train.max_iter=6", "train.adam.batch_points=16")
    two = run(sets, tmp_path / "two", *MLP, "train.max_iter=3", "train.adam.batch_points=16", "train.adam.epochs_per_iteration=2")
    assert two.summary["iterations"] == 3 and two.summary["evaluations"] == one.summary["evaluations"]
    assert all(torch.equal(a, b) for a, b in zip(one.model.parameters(), two.model.parameters()))
    assert [r["sse"] for r in rows(tmp_path / "two")] == [r["sse"] for r in rows(tmp_path / "one")][1::2]


@pytest.mark.parametrize("overrides", [["train.adam.epochs_per_iteration=0", "train.adam.batch_points=16"],
                                       ["train.adam.epochs_per_iteration=2"]])
def test_epochs_per_iteration_needs_a_positive_count_and_minibatches(sets, tmp_path, overrides):
    with pytest.raises(ConfigError, match="train.adam.epochs_per_iteration"):
        run(sets, tmp_path / "e", *MLP, "train.max_iter=2", *overrides)


def test_another_seed_draws_other_batches(sets, tmp_path):
    a = run(sets, tmp_path / "a", *MLP, "train.max_iter=3", "train.adam.batch_points=16")
    b = run(sets, tmp_path / "b", *MLP, "train.max_iter=3", "train.adam.batch_points=16", "train.seed=1")
    assert a.summary["sse"] != b.summary["sse"]


# ------------------------------------------------------------------ arms
def test_an_arm_record_is_the_same_arm_wherever_the_urdf_lies():
    a = {"urdf": "/one/checkout/panda.urdf", "urdf_sha256": "ab", "tip_link": "t", "weights": [1.0]}
    assert same_arm(a, dict(a, urdf="/another/install/panda.urdf"))
    assert not same_arm(a, dict(a, urdf_sha256="cd"))
    assert not same_arm(a, dict(a, tip_link="u"))
    assert not same_arm(a, None)


# ------------------------------------------------------------------ the task-space loss
def _quadratic_form(arm, q, length, null_weight=1.0):
    """J_p^T J_p / length^2 + J_w^T J_w + null_weight (I - J^+ J): the task loss's metric, from
    the Jacobian and its SVD pseudo-inverse (not from the null-space basis W uses)."""
    J = arm.jacobian(q)
    p = min(arm.m, 3)
    Jp, Jw = J[..., :p, :], J[..., p:, :]
    P = torch.eye(arm.n, dtype=q.dtype) - torch.linalg.pinv(J) @ J
    return Jp.transpose(-1, -2) @ Jp / length**2 + Jw.transpose(-1, -2) @ Jw + null_weight * P


@pytest.mark.parametrize("task,null_weight", [("pose", 1.0), ("pose", 0.25), ("position", 1.0), ("planar", 0.5)])
def test_task_space_weights_give_the_tip_error_over_length_the_orientation_and_the_self_motion(task, null_weight):
    from mnn_torch.kinematics.planar import PlanarArm
    from mnn_torch.kinematics.urdf import PANDA_HOME, panda_urdf_path
    from mnn_torch.kinematics.chain import SerialChain
    from mnn_torch.train.trainer import task_space_weights

    gen = torch.Generator().manual_seed(5)
    if task == "planar":
        arm = PlanarArm([2.0, 1.0, 0.5])
        q = 3 * torch.rand(64, 3, generator=gen, dtype=torch.float64)
    else:
        arm = SerialChain(panda_urdf_path(), "panda_link8", task=task)
        q = torch.tensor(PANDA_HOME, dtype=torch.float64) + 0.5 * torch.randn(64, 7, generator=gen, dtype=torch.float64)
    W = task_space_weights(arm, q, 0.3, null_weight)
    assert W.shape == (64, arm.n, arm.n)
    dq = torch.randn(64, arm.n, generator=gen, dtype=torch.float64)
    got = ((W @ dq[..., None])[..., 0] ** 2).sum(-1)
    want = (dq[:, None, :] @ _quadratic_form(arm, q, 0.3, null_weight) @ dq[..., None])[:, 0, 0]
    torch.testing.assert_close(got, want, rtol=1e-10, atol=1e-12)
    bad = q.clone()
    bad[0, 0] = float("nan")
    assert torch.equal(task_space_weights(arm, bad, 0.3)[0], torch.zeros(arm.n, arm.n, dtype=torch.float64))


@pytest.mark.parametrize("batch", [[], ["train.adam.batch_points=16"]])
def test_the_task_loss_run_reports_the_task_space_sse_at_its_final_weights(sets, tmp_path, batch):
    from mnn_torch.kinematics.arms import make_arm

    res = run(sets, tmp_path / "t", *MLP, "train.max_iter=4", "train.dtype=float64", "train.loss=task",
              "train.task_loss.length=0.5", "train.task_loss.null_weight=0.5", *batch)
    cfg, ds = cfg_of(), sets[0]
    arm = make_arm(cfg.arm)
    u, q = torch.as_tensor(ds.inputs, dtype=torch.float64), torch.as_tensor(ds.targets, dtype=torch.float64)
    with torch.no_grad():
        d = res.model(u)[0] - q
    M = _quadratic_form(arm, q, 0.5, 0.5)
    want = 0.5 * float((d[:, None, :] @ M @ d[..., None]).sum()) / arm.n
    joint = 0.5 * float((d ** 2).sum()) / arm.n
    assert res.summary["sse"] == pytest.approx(want, rel=1e-9)
    assert abs(want - joint) > 1e-3 * joint  # the two losses differ: the test tells them apart


@pytest.mark.parametrize("overrides,key", [(["train.loss=tip"], "train.loss"), (["train.task_loss.length=0"], "train.task_loss.length"),
                                           (["train.task_loss.null_weight=-1"], "train.task_loss.null_weight"),
                                           (["train.loss=task", "train.gradient=adjoint"], "train.loss")])
def test_bad_task_loss_settings_are_config_errors_naming_the_key(overrides, key):
    with pytest.raises(ConfigError, match=key):
        cfg_of(*overrides)
