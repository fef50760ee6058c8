"""Tests for mnn_torch.plots: every figure writes a non-empty PNG and closes itself."""

import matplotlib
import matplotlib.pyplot as plt
import numpy as np
import pytest
import torch

from mnn_torch import plots
from mnn_torch.kinematics import PlanarArm

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _check_png(p, expected):
    assert p == expected
    assert p.exists()
    assert p.stat().st_size > 1024
    assert p.read_bytes()[:8] == PNG_MAGIC
    assert plt.get_fignums() == []


def test_plots_use_the_agg_backend():
    assert matplotlib.get_backend().lower() == "agg"


def test_plot_sse_writes_a_png(tmp_path):
    it = np.arange(200)
    sse = 10.0 * np.exp(-it / 40.0) + 0.05
    _check_png(plots.plot_sse(it, sse, tmp_path / "sse.png"), tmp_path / "sse.png")


def test_plot_tracking_writes_a_png(tmp_path):
    k = np.arange(60)
    ex1, ex2 = 0.03 * np.exp(-k / 5.0), -0.02 * np.exp(-k / 8.0)
    z = 0.15 * np.exp(-k / 4.0)
    _check_png(plots.plot_tracking(ex1, ex2, z, tmp_path / "fig5.png"), tmp_path / "fig5.png")


def test_plot_postures_writes_a_png_from_tensors(tmp_path):
    arm = PlanarArm([2.0, 1.0, 0.5])
    s = torch.linspace(0, 1, 30, dtype=torch.float64)[:, None]
    q = torch.tensor([0.3, 1.2, 0.8], dtype=torch.float64) + s * torch.tensor([-0.4, 0.2, -0.3], dtype=torch.float64)
    x_des = arm.fk(q)
    _check_png(plots.plot_postures(arm, q, x_des, tmp_path / "sub" / "post.png"), tmp_path / "sub" / "post.png")


def test_plot_case_writes_a_png_with_a_blown_up_controller(tmp_path):
    t = np.linspace(0, 1, 200)[:, None]
    x_des = np.array([2.0, 2.0]) + t * np.array([0.14, 0.14])
    good = x_des + 0.002 * np.sin(20 * t)
    wild = x_des + np.concatenate([np.zeros((150, 2)), 50.0 * np.random.default_rng(0).standard_normal((50, 2))])
    traces = {"rmrc": (x_des, wild), "neural": (x_des, good), "dls": (x_des, good)}
    out = plots.plot_case("X3", traces, tmp_path / "x3.png", unstable={"rmrc": "speed>limit"}, reach=(1.0, 3.0))
    _check_png(out, tmp_path / "x3.png")


def test_plot_case_limits_are_clipped_around_the_desired_path():
    x_des = np.array([[2.0, 2.0], [2.14, 2.14]])
    wild = np.array([[2.0, 2.0], [40.0, -40.0]])
    (x0, x1), (y0, y1) = plots._limits(x_des, [wild])
    assert x1 - x0 < 1.0 and y1 - y0 < 1.0
    assert x0 < 2.0 and x1 > 2.14 and y0 < 2.0 and y1 > 2.14


def test_plot_case_needs_a_trace(tmp_path):
    with pytest.raises(ValueError, match="at least one"):
        plots.plot_case("X1", {}, tmp_path / "none.png")
