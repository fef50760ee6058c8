"""The robust training loss (train.loss_robust): the pseudo-Huber of each point's term, checked
against its formula by hand, its gradient against autograd, the fit it gives against
scipy.optimize on the same objective, and its path through the trainer (the heads' loss with it:
tests/test_heads.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from mnn_torch.config import ConfigError
from mnn_torch.nn.loss import robust_terms, sse_loss
from mnn_torch.train.trainer import train, training_loss
from conftest import debug_config as cfg_of

pytestmark = pytest.mark.usefixtures("mnn_cache")


def _rho(d, scale):
    """The pseudo-Huber of one point's error vector d, by hand."""
    n = len(d)
    e = 0.5 * sum(v * v for v in d) / n
    c = 0.5 * scale * scale / n
    return 2 * c * (math.sqrt(1 + e / c) - 1)


def test_the_robust_terms_are_the_squares_for_small_errors_and_linear_for_large_ones():
    scale, n = 0.01, 3
    c = 0.5 * scale ** 2 / n
    for size in (1e-5, 1e-4):  # |d| << scale: the squares to O(e / c)
        e = torch.tensor(0.5 * size ** 2 / n, dtype=torch.float64)
        assert float(robust_terms(e, scale, n)) == pytest.approx(float(e), rel=0.5 * float(e) / c + 1e-12)
    for size in (1.0, 100.0):  # |d| >> scale: |d| scale / n - 2c, linear in |d|
        e = torch.tensor(0.5 * size ** 2 / n, dtype=torch.float64)
        assert float(robust_terms(e, scale, n)) == pytest.approx(size * scale / n - 2 * c, rel=1e-4)


def test_the_robust_sse_is_the_hand_sum_and_its_gradient_is_bounded_by_the_scale():
    g = torch.Generator().manual_seed(3)
    y = torch.randn(7, 4, dtype=torch.float64, generator=g) * torch.logspace(-3, 1, 7, dtype=torch.float64)[:, None]
    t = torch.zeros(7, 4, dtype=torch.float64)
    mask = torch.tensor([1.0, 0.0, 1.0, 0.5, 1.0, 1.0, 1.0], dtype=torch.float64)
    scale = 0.05
    want = sum(float(mask[i]) * _rho(y[i].tolist(), scale) for i in range(7))
    y.requires_grad_(True)
    got = sse_loss(y, t, mask, robust=scale)
    assert got.item() == pytest.approx(want, rel=1e-12)
    got.backward()
    # d rho / d y = rho'(e) y / n with rho'(e) = 1 / sqrt(1 + e / c), by hand
    n, c = 4, 0.5 * scale ** 2 / 4
    e = 0.5 * y.detach().square().sum(-1) / n
    hand = mask[:, None] * y.detach() / n / torch.sqrt(1 + e / c)[:, None]
    assert torch.allclose(y.grad, hand, rtol=1e-12, atol=0)
    # far-off points pull with at most scale / n, the squares with |y| / n
    assert float(y.grad.norm(dim=-1).max()) <= scale / n * (1 + 1e-12)
    assert float(y.detach().norm(dim=-1).max()) / n > 10 * scale / n


def test_the_robust_fit_of_a_line_with_outliers_is_scipys_optimum_and_near_the_line():
    """y = 2 x + 1 with 5% of the points 3 off: least squares is pulled off the line; the robust
    loss, minimised by Adam through sse_loss, lands on scipy's minimum of the hand objective."""
    from scipy.optimize import minimize

    rng = np.random.default_rng(0)
    x = np.linspace(-1, 1, 200)
    y = 2 * x + 1 + 0.001 * rng.standard_normal(200)
    bad = rng.choice(200, 10, replace=False)
    y[bad] += 3.0
    scale = 0.01

    def objective(p):
        return sum(_rho([p[0] * xi + p[1] - yi], scale) for xi, yi in zip(x, y))

    ref = minimize(objective, np.polyfit(x, y, 1), method="Nelder-Mead",
                   options={"xatol": 1e-10, "fatol": 1e-14, "maxiter": 20000}).x
    p = torch.tensor(np.polyfit(x, y, 1), dtype=torch.float64, requires_grad=True)
    xt, yt = torch.as_tensor(x)[:, None], torch.as_tensor(y)[:, None]
    opt = torch.optim.LBFGS([p], max_iter=500, tolerance_grad=1e-14, tolerance_change=1e-16, line_search_fn="strong_wolfe")

    def closure():
        opt.zero_grad()
        loss = sse_loss(p[0] * xt + p[1], yt, robust=scale)
        loss.backward()
        return loss

    for _ in range(5):
        opt.step(closure)
    assert np.abs(p.detach().numpy() - ref).max() < 1e-6
    lsq = np.polyfit(x, y, 1)
    assert abs(lsq[1] - 1) > 0.1  # the squares are pulled by the outliers ...
    assert np.abs(p.detach().numpy() - [2, 1]).max() < 0.01  # ... the robust fit is not


def test_the_trainer_trains_on_the_robust_loss_and_reports_the_squares(sets, tmp_path):
    mlp = ["model.kind=mlp", "model.hidden=[8, 8]", "model.activation=silu", "model.init_range=null",
           "train.optimizer=adam", "train.lr=0.01", "train.max_iter=4", "train.dtype=float64"]
    plain = train(cfg_of(*mlp), sets[0], sets[1], tmp_path / "p", make_plot=False)
    rob = train(cfg_of(*mlp, "train.loss_robust=0.001"), sets[0], sets[1], tmp_path / "r", make_plot=False)
    u, q = torch.as_tensor(sets[0].inputs, dtype=torch.float64), torch.as_tensor(sets[0].targets, dtype=torch.float64)
    with torch.no_grad():
        out = rob.model(u)[0]
    assert rob.summary["sse"] == pytest.approx(float(sse_loss(out, q)), rel=1e-9)  # the squares
    assert float(training_loss(out, q, None, None, 0.001)) < 0.5 * rob.summary["sse"]  # not the robust loss
    # the key reaches the gradient: the same seed and batches train other weights
    w_p, w_r = (torch.cat([t.detach().flatten() for t in r.model.parameters()]) for r in (plain, rob))
    assert float((w_p - w_r).abs().max()) > 1e-3


@pytest.mark.parametrize("overrides", [["train.loss_robust=0"], ["train.loss_robust=-0.1"], ["train.loss_robust=abc"],
                                       ["train.loss_robust=0.01", "train.gradient=adjoint", "train.loss=joint"]])
def test_a_bad_robust_setting_names_its_key(overrides):
    with pytest.raises(ConfigError, match="train.loss_robust"):
        cfg_of(*overrides)


def test_the_robust_terms_keep_small_errors_in_float32():
    """The form without cancellation: a float32 term of 1e-14 (far below the scale) keeps its
    value to float32's precision, where 2 c (sqrt(1 + e / c) - 1) would round it to 0."""
    e = torch.tensor([1e-14, 1e-9, 1e-3], dtype=torch.float32)
    got = robust_terms(e, 0.002, 7).double()
    want = robust_terms(e.double(), 0.002, 7)
    assert torch.allclose(got, want, rtol=1e-6, atol=0)
    c = 0.5 * 0.002 ** 2 / 7
    assert float(2 * c * (torch.sqrt(1 + e[0] / c) - 1)) == 0.0  # the naive form loses it
