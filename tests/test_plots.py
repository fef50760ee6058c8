"""Tests for mnn_torch.paper.plots: every figure writes a non-empty PNG and closes itself."""

from pathlib import Path

import matplotlib
import matplotlib.pyplot as plt
import numpy as np
import pytest
import torch

from mnn_torch.paper import plots
from mnn_torch.train import curve
from mnn_torch.kinematics.planar import PlanarArm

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
    (x0, x1), (y0, y1) = plots.axis_limits(x_des, [wild])
    assert x1 - x0 < 1.0 and y1 - y0 < 1.0
    assert x0 < 2.0 and x1 > 2.14 and y0 < 2.0 and y1 > 2.14


def test_plot_case_needs_a_trace(tmp_path):
    with pytest.raises(ValueError, match="at least one"):
        plots.plot_case("X1", {}, tmp_path / "none.png")


# ------------------------------------------------ figures for a paper
@pytest.fixture
def figures(monkeypatch):
    """Every figure a plot function makes, kept open for inspection (still saved)."""
    kept = []

    def keep(fig, path):
        kept.append(fig)
        fig.savefig(path)
        return Path(path)

    monkeypatch.setattr(plots, "_save", keep)
    monkeypatch.setattr(curve, "save_figure", keep)  # plot_sse, drawn by the training-curve module
    yield kept
    for fig in kept:
        plt.close(fig)


def _texts(fig):
    out = [fig._suptitle.get_text() if fig._suptitle else ""]
    for ax in fig.axes:
        out += [ax.get_title(), ax.get_xlabel(), ax.get_ylabel()]
    return out


def _fonts_readable(fig, minimum=10):
    for ax in fig.axes:
        for t in [ax.title, ax.xaxis.label, ax.yaxis.label, *ax.get_xticklabels(), *ax.get_yticklabels()]:
            if t.get_text():
                assert t.get_fontsize() >= minimum, (t.get_text(), t.get_fontsize())


def test_fig5_x_axis_is_the_position_along_the_line_and_the_title_names_run_and_arm(tmp_path, figures):
    x_d = np.linspace([0.0, 2.0], [2.0, 0.0], 60)
    s = np.linalg.norm(x_d - x_d[0], axis=1)
    plots.plot_tracking(0.01 * np.ones(60), -0.01 * np.ones(60), np.zeros(60), tmp_path / "f.png", s=s,
                        title=plots.run_title("paper", [2.0, 1.0, 0.5]))
    fig = figures[0]
    a, b = fig.axes[:2]
    assert b.get_xlabel() == "position along the line (m)"
    np.testing.assert_allclose(a.lines[0].get_xdata(), s)
    assert a.lines[0].get_xdata()[-1] == pytest.approx(2 * np.sqrt(2))
    assert "paper, arm (2, 1, 0.5) m" in fig._suptitle.get_text()
    _fonts_readable(fig)


def test_postures_draw_the_end_effector_over_the_desired_line_with_a_colour_bar(tmp_path, figures):
    arm = PlanarArm([2.0, 1.0, 0.5])
    s = torch.linspace(0, 1, 30, dtype=torch.float64)[:, None]
    q = torch.tensor([0.3, 1.2, 0.8], dtype=torch.float64) + s * torch.tensor([-0.4, 0.2, -0.3], dtype=torch.float64)
    x_des = arm.fk(q)
    plots.plot_postures(arm, q, x_des, tmp_path / "p.png", s=np.linspace(0, 1.5, 30), title="paper, arm (2, 1, 0.5) m")
    fig = figures[0]
    ax = fig.axes[0]
    desired = [ln for ln in ax.lines if ln.get_label() == "desired"][0]
    trace = [c for c in ax.collections if c.get_label() == "end effector"][0]
    assert trace.get_zorder() > desired.get_zorder()  # visible on top
    assert trace.get_linewidth()[0] < desired.get_linewidth()  # the thin line over the wide one
    # the trace is the arm's end effector, coloured by the position along the path
    segs = trace.get_segments()
    np.testing.assert_allclose(np.array([sg[0] for sg in segs]), arm.fk(q).numpy()[:-1])
    assert any(a.get_ylabel() == "position along the path (m)" for a in fig.axes[1:])
    assert "arm (2, 1, 0.5)" in ax.get_title()


def test_case_panels_show_joint_speed_over_time_under_each_path_and_a_time_colour_bar(tmp_path, figures):
    t = np.linspace(0, 2.5, 300)
    x_des = np.array([2.0, 2.0]) + (t[:, None] / 2.5) * np.array([0.14, 0.14])
    qd_calm = 0.1 * np.ones((300, 3))
    qd_wild = np.exp(t)[:, None] * np.ones((1, 3))
    traces = {"rmrc": (x_des, x_des + 0.01), "neural": (x_des, x_des), "dls": (x_des, x_des)}
    speeds = {"rmrc": (t, qd_wild), "neural": (t, qd_calm), "dls": (t, qd_calm)}
    plots.plot_case("X3", traces, tmp_path / "c.png", unstable={"rmrc": "speed>limit"}, reach=(1.0, 3.0),
                    speeds=speeds, speed_limit=5.0, title="singular, arm (2, 0.5, 0.5) m")
    fig = figures[0]
    speed_axes = [a for a in fig.axes if a.get_ylabel() == "joint speed (rad/s)"]
    assert len(speed_axes) == 3
    rmrc_speed = speed_axes[0]
    np.testing.assert_allclose(rmrc_speed.lines[0].get_xdata(), t)
    np.testing.assert_allclose(rmrc_speed.lines[0].get_ydata(), np.exp(t))
    assert any(ln.get_ydata()[0] == 5.0 for ln in rmrc_speed.lines)  # the speed limit
    path_axes = [a for a in fig.axes if a.get_ylabel() == "$x_2$ (m)"]
    assert len(path_axes) == 3 and "unstable" in path_axes[0].get_title()
    # each speed panel sits under its path panel
    for p, sp in zip(path_axes, speed_axes):
        assert sp.get_position().y1 <= p.get_position().y0 + 1e-9
        assert abs(sp.get_position().x0 - p.get_position().x0) < 0.05
    assert any(a.get_ylabel() == "time (s)" for a in fig.axes)  # colour bar
    assert "singular, arm (2, 0.5, 0.5) m" in fig._suptitle.get_text()
    width, height = fig.get_size_inches()
    assert width <= 10  # two panels per row, not a wide strip
    _fonts_readable(fig)


def test_sse_figure_shows_sse_and_sset_together(tmp_path, figures):
    it = np.arange(1, 101)
    plots.plot_sse(it, 10.0 / it, tmp_path / "s.png", sset=12.0 / it, title="paper, arm (2, 1, 0.5) m")
    ax = figures[0].axes[0]
    assert [ln.get_label() for ln in ax.lines] == ["SSE (training)", "SSET (test)"]
    np.testing.assert_allclose(ax.lines[1].get_ydata(), 12.0 / it)
    assert ax.get_yscale() == "log" and "arm (2, 1, 0.5)" in ax.get_title()


def test_error_map_matches_an_independent_fk_of_the_networks_answers(tmp_path):
    from mnn_torch.paper.evaluate import error_map
    from mnn_torch.nn.model import MNN

    torch.manual_seed(0)
    arm = PlanarArm([2.0, 1.0, 0.5])
    model = MNN(3, [5], 3, memory_delay=0).double()
    x1, x2, err = error_map(model, arm, points=21)
    assert err.shape == (21, 21)
    i, j = 14, 16
    x = torch.tensor([[x1[j], x2[i]]], dtype=torch.float64)
    with torch.no_grad():
        seq, _ = model(torch.cat([x, torch.zeros(1, 1, dtype=torch.float64)], -1)[:, None, :])  # one step from zero
    want = float((arm.fk(seq[:, 0]) - x).norm())
    assert err[i, j] == pytest.approx(want, rel=1e-10)
    radius = np.hypot(*np.meshgrid(x1, x2))
    assert np.isnan(err[(radius > 3.5) | (radius < 0.5)]).all() and np.isfinite(err[(radius < 3.4) & (radius > 0.6)]).all()
    out = plots.plot_error_map(x1, x2, err, tmp_path / "m.png", reach=arm.reach(),
                               region={"r_min": 0.55, "r_max": 3.45, "angle_min_deg": 0, "angle_max_deg": 90})
    _check_png(out, tmp_path / "m.png")
