"""A network with several heads (model.heads): the winner-takes-all loss, the gate's pick, the exports,
and training through the trainer. Checked against hand loops over the heads and against the model's
own candidates."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from mnn_torch.config import ConfigError, load_config
from mnn_torch.nn.loss import heads_loss
from mnn_torch.nn.model import GATE_TIE, StaticMLP, model_from_spec, pick_head


def _net(heads=3, n_in=4, n_out=3, seed=0):
    torch.manual_seed(seed)
    m = StaticMLP(n_in, [16], n_out, init_range=None, activation="silu", heads=heads).double()
    m.set_normalization(torch.zeros(n_in), torch.ones(n_in), torch.linspace(0.1, 0.3, n_out), torch.linspace(1.0, 3.0, n_out))
    return m.eval()


def test_pick_head_takes_the_largest_logit_the_lowest_at_a_tie_and_never_nan():
    q = torch.arange(2 * 3 * 2, dtype=torch.float64).reshape(2, 3, 2)
    logit = torch.tensor([[0.0, 2.0, 1.0], [1.0, 1.0 + GATE_TIE / 2, 1.0 - 1.0]], dtype=torch.float64)
    got = pick_head(q, logit)
    assert got.tolist() == [q[0, 1].tolist(), q[1, 0].tolist()]  # row 1: within GATE_TIE, the lower index
    nan = torch.tensor([[math.nan, -5.0, -6.0]], dtype=torch.float64)
    assert pick_head(q[:1], nan).tolist() == [q[0, 1].tolist()]
    # leading batch dims
    assert pick_head(q.expand(4, 2, 3, 2), logit.expand(4, 2, 3)).shape == (4, 2, 2)


def test_forward_answers_with_the_gates_head_of_the_candidates():
    m = _net()
    u = torch.randn(50, 4, dtype=torch.float64)
    with torch.no_grad():
        q, logit = m.candidates(u)
        y = m(u)[0]
    assert q.shape == (50, 3, 3) and logit.shape == (50, 3)
    by_hand = torch.stack([q[i, int(np.argmax(logit[i].numpy()))] for i in range(50)])
    assert torch.equal(y, by_hand)
    # the candidates are the last layer's columns, de-normalised head by head
    with torch.no_grad():
        raw = m.layers[1](torch.nn.functional.silu(m.layers[0](u)))
    assert torch.allclose(q[:, 2], raw[:, 6:9] * m.out_std + m.out_mean, atol=1e-14)
    assert torch.equal(logit, raw[:, 9:12])
    # a checkpoint's spec rebuilds it; one head keeps the old spec (no "heads" key)
    again = model_from_spec(**m.config()).double()
    again.load_state_dict(m.state_dict())
    assert torch.equal(again(u)[0], y)
    assert "heads" not in _net(heads=1).config()


@pytest.mark.parametrize("robust", [None, 0.3])
def test_heads_loss_is_the_best_heads_sse_term_plus_the_relaxation_and_the_gates_cross_entropy(robust):
    """With ``robust`` (train.loss_robust) each head's term is its pseudo-Huber, by hand."""
    g = torch.Generator().manual_seed(1)
    q = torch.randn(6, 4, 3, dtype=torch.float64, generator=g)
    logit = torch.randn(6, 4, dtype=torch.float64, generator=g)
    y = torch.randn(6, 3, dtype=torch.float64, generator=g)
    w = torch.randn(6, 3, 3, dtype=torch.float64, generator=g)
    mask = torch.tensor([1.0, 1.0, 0.0, 1.0, 0.5, 1.0], dtype=torch.float64)
    relax, gate = 0.2, 0.03
    total = 0.0
    for i in range(6):
        e = [0.5 * float(((w[i] @ (q[i, k] - y[i])) ** 2).sum()) / 3 for k in range(4)]
        if robust is not None:
            c = 0.5 * robust ** 2 / 3
            e = [2 * c * (math.sqrt(1 + v / c) - 1) for v in e]
        win = int(np.argmin(e))
        ce = -float(logit[i, win]) + math.log(sum(math.exp(float(v)) for v in logit[i]))
        total += float(mask[i]) * ((1 - relax) * min(e) + relax * sum(e) / 4 + gate * ce)
    got = float(heads_loss(q, logit, y, mask, w, relax=relax, gate_weight=gate, robust=robust))
    assert got == pytest.approx(total, rel=1e-12)
    if robust is not None:
        return
    # one head, no relaxation, no gate: the plain SSE
    from mnn_torch.nn.loss import sse_loss

    assert float(heads_loss(q[:, :1], logit[:, :1], y)) == pytest.approx(float(sse_loss(q[:, 0], y)), rel=1e-12)


def test_two_heads_learn_a_map_with_a_jump_that_one_head_averages():
    """y = x + 2 [x > 0]: one head smooths the jump, two heads (winner-takes-all) and the gate fit
    both sides."""
    x = torch.linspace(-1, 1, 401, dtype=torch.float64)[:, None]
    y = x + 2.0 * (x > 0)

    def fit(heads):
        torch.manual_seed(0)
        m = StaticMLP(1, [16], 1, init_range=None, activation="silu", heads=heads).double()
        m.set_normalization(x.mean(0), x.std(0), y.mean(0), y.std(0))
        opt = torch.optim.Adam(m.parameters(), lr=0.01)
        for it in range(1500):
            relax = 0.01 * max(0.0, 1 - it / 750)
            if heads > 1:
                loss = heads_loss(*m.candidates(x), y, relax=relax, gate_weight=0.01)
            else:
                loss = ((m(x)[0] - y) ** 2).sum()
            opt.zero_grad()
            loss.backward()
            opt.step()
        with torch.no_grad():
            return (m(x)[0] - y).abs()[:, 0]

    near = (x[:, 0].abs() > 0.02) & (x[:, 0].abs() < 0.2)  # beside the jump
    one, two = fit(1), fit(2)
    assert float(one[near].median()) > 0.05
    assert float(two[near].median()) < 0.2 * float(one[near].median())
    assert float(two.median()) < 0.01


def test_the_exports_answer_as_the_network(tmp_path):
    from mnn_torch.export import NumpyStep, check_export, export_model

    m = _net(heads=4)
    u = torch.randn(30, 4, dtype=torch.float64)
    with torch.no_grad():
        ns = NumpyStep.from_model(m)
        assert ns.n_out == 3
        assert np.abs(ns.step(u.numpy())[0] - m(u)[0].numpy()).max() < 1e-13
        ns.save(tmp_path / "h.npz")
        assert np.abs(NumpyStep.load(tmp_path / "h.npz").step(u.numpy())[0] - m(u)[0].numpy()).max() < 1e-13
    info = export_model(m, "torchscript", tmp_path / "h.pt", "float64")
    assert check_export(m, info) < 1e-12
    pytest.importorskip("onnxruntime")
    info = export_model(m, "onnx", tmp_path / "h.onnx", "float64")
    assert check_export(m, info) < 1e-12


@pytest.mark.parametrize("override, key", [
    (["model.heads=0"], "model.heads"),
    (["model.heads=true"], "model.heads"),
    (["model.heads=2", "model.kind=mnn", "model.activation=sigmoid", "model.init_range=1.0"], "model.heads"),
    (["model.heads=2", "model.seed_input=true"], "model.heads"),
])
def test_a_bad_heads_value_names_its_key(override, key):
    with pytest.raises(ConfigError, match=key):
        load_config("configs/panda-pose.yaml", override)


def test_a_network_with_heads_trains_loads_and_is_refined(tmp_path_factory):
    """The trainer's winner-takes-all path on the debug-spatial preset with manipulability: the
    checkpoint rebuilds the heads, its answers are the gate's pick, refinement reaches 1e-9."""
    from conftest import train_run

    from mnn_torch.runtime.network_ik import load_network_ik
    from mnn_torch.runtime.query import static_map

    cfg = load_config("configs/debug-spatial.yaml", ["arm.criterion=manipulability", "model.heads=3",
                                                     "train.optimizer=adam", "train.batch_points=64",
                                                     "train.lr=0.003", "train.max_iter=4"])
    out = train_run(tmp_path_factory, "heads", cfg)
    ik = load_network_ik(out / "best.ckpt")
    assert ik.model.heads == 3 and ik.model.layers[-1].out_features == 3 * (ik.arm.n + 1)
    q = ik.home + 0.05
    x = ik.arm.fk(q.expand(3, ik.arm.n) + torch.tensor([[0.0], [0.02], [-0.02]], dtype=torch.float64))
    u = torch.cat([x, torch.zeros(3, 1, dtype=torch.float64)], -1)
    with torch.no_grad():
        cand, logit = ik.model.candidates(u.to(ik.model.in_mean.dtype))
    by_hand = torch.stack([cand[i, int(torch.argmax(logit[i]))] for i in range(3)]).double()
    assert torch.allclose(ik.solve(x).q, by_hand, atol=1e-6)
    assert torch.allclose(static_map(ik.model, u).double(), by_hand, atol=1e-6)
    res = ik.solve(x, refine=True)
    assert res.status_names() == ["reachable"] * 3
    assert float(ik.arm.task_error(res.q, x).abs().max()) < 1e-9
    assert float(ik.arm.constraint(res.q, res.q0).abs().max()) < 1e-9
