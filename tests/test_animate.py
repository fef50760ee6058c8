"""Tests for mnn_torch.paper.animate: frame decimation, the GIF's frames read back
with Pillow, and the filmstrip; for a URDF arm (the Panda) the drawn postures
checked against pinocchio's forward kinematics."""

from __future__ import annotations

import dataclasses

import matplotlib.figure
import numpy as np
import pinocchio as pin
import pytest
import torch
from PIL import Image

from mnn_torch.paper import animate
from mnn_torch.paper.animate import animate_case, animate_chain, filmstrip_case, filmstrip_chain, frame_indices
from mnn_torch.paper.control import LinePath, simulate
from mnn_torch.paper.control.circle import CirclePath
from mnn_torch.kinematics.chain import SerialChain
from mnn_torch.kinematics.planar import PlanarArm
from mnn_torch.kinematics.urdf import PANDA_HOME, panda_urdf_path

F64 = torch.float64
HOME = torch.tensor([0.3, 1.2, 0.8], dtype=F64)


@pytest.mark.parametrize("steps,max_frames", [(1, 250), (7, 250), (2501, 250), (2500, 250), (1000, 10), (11, 2)])
def test_frame_indices_are_a_uniform_decimation_with_the_last_sample_and_at_most_max_frames(steps, max_frames):
    idx = frame_indices(steps, max_frames)
    assert idx[0] == 0 and idx[-1] == steps - 1
    assert len(idx) <= max_frames and np.all(np.diff(idx) > 0)
    gaps = np.diff(idx)
    if len(gaps) > 1:
        assert np.all(gaps[:-1] == gaps[0]) and gaps[-1] <= gaps[0]
    if steps <= max_frames:
        assert len(idx) == steps  # one frame per control sample when they fit


def _runs():
    arm = PlanarArm([2.0, 0.5, 0.5])
    path = LinePath([2.0, 2.0], [2.1, 2.1], duration=0.3, hold=0.1)
    pd = lambda t, q, qd, x: 50.0 * (HOME + 0.1 - q) - 10.0 * qd
    push = lambda t, q, qd, x: torch.full((3,), 1e3, dtype=F64)
    runs = {
        "pd": simulate(arm, pd, HOME, path, path.t_end, 0.002),
        "blown": simulate(arm, push, HOME, path, path.t_end, 0.002, speed_limit=50.0),
    }
    return arm, runs


@pytest.mark.slow
def test_gif_has_one_frame_per_decimated_control_sample_and_survives_a_run_that_stopped(tmp_path):
    arm, runs = _runs()
    assert runs["blown"].reason == "speed>limit" and len(runs["blown"].t) < len(runs["pd"].t)
    steps = len(runs["pd"].t)  # 201
    for max_frames in (250, 40):
        out = animate_case(arm, runs, tmp_path / f"case_{max_frames}.gif", title="test", unstable={"blown": "speed>limit"},
                           max_frames=max_frames)
        with Image.open(out) as im:
            assert im.format == "GIF"
            assert im.n_frames == len(frame_indices(steps, max_frames))
            w, h = im.size
    assert w > 100 and h > 100
    assert not list(tmp_path.glob(".*"))  # no temporary file left behind


@pytest.mark.slow
def test_filmstrip_is_one_row_per_controller(tmp_path):
    arm, runs = _runs()
    one = filmstrip_case(arm, {"pd": runs["pd"]}, tmp_path / "one.png", columns=5)
    two = filmstrip_case(arm, runs, tmp_path / "two.png", columns=5)
    with Image.open(one) as a, Image.open(two) as b:
        assert a.size[0] == b.size[0]
        assert b.size[1] == pytest.approx(2 * a.size[1], rel=0.05)


# ------------------------------------------------------------ spatial (URDF) arms
PANDA_Q = torch.tensor(PANDA_HOME, dtype=F64)


@pytest.fixture(scope="module")
def panda_runs():
    """A pose-task Panda, a joint PD run (31 samples) and a pushed run that stops early."""
    arm = SerialChain(panda_urdf_path(), "panda_link8", task="pose")
    p, R = arm.fk_pose(PANDA_Q)
    path = CirclePath(p, 0.05, [1.0, 0.0, 0.0], period=0.3, orientation=R)
    goal = PANDA_Q + torch.linspace(-0.3, 0.3, 7, dtype=F64)
    pd = lambda t, q, qd, x: 100.0 * (goal - q) - 20.0 * qd
    push = lambda t, q, qd, x: torch.linspace(50.0, 200.0, 7, dtype=F64)
    runs = {
        "pd": simulate(arm, pd, PANDA_Q, path, path.t_end, 0.01),
        "pushed": simulate(arm, push, PANDA_Q, path, path.t_end, 0.01, speed_limit=3.0),
    }
    assert runs["pushed"].reason == "speed>limit" and 2 < len(runs["pushed"].t) < len(runs["pd"].t) == 31
    return arm, runs


def _pinocchio_frames(q: np.ndarray) -> np.ndarray:
    """Base origin, the 7 joint origins and the flange (panda_link8) by pinocchio. q: (T, 7). Returns: (T, 9, 3)."""
    model = pin.buildModelFromUrdf(str(panda_urdf_path()))
    data = model.createData()
    tip = model.getFrameId("panda_link8")
    out = []
    for row in q:
        pin.forwardKinematics(model, data, np.asarray(row, dtype=np.float64))
        pin.updateFramePlacements(model, data)
        out.append([np.zeros(3)] + [data.oMi[i].translation.copy() for i in range(1, 8)] + [data.oMf[tip].translation.copy()])
    return np.array(out)


def _line(ax, gid: str) -> np.ndarray:
    """The 3D points (P, 3) of the line with this gid in a 3D panel."""
    (line,) = [a for a in ax.lines if a.get_gid() == gid]
    return np.stack(line.get_data_3d(), axis=-1)


def _record_frames(monkeypatch) -> list:
    """Wrap the GIF writer's grab so that every frame leaves, per panel, its title and
    the links and trace lines as they were drawn."""
    frames = []
    grab = animate._CanvasPillowWriter.grab_frame

    def recording(self, **kw):
        panels = [ax for ax in self.fig.axes if ax.name == "3d"]
        frames.append([(ax, ax.get_title(), _line(ax, "links"), _line(ax, "trace")) for ax in panels])
        return grab(self, **kw)

    monkeypatch.setattr(animate._CanvasPillowWriter, "grab_frame", recording)
    return frames


def test_chain_gif_draws_each_frame_the_pinocchio_posture_and_a_stopped_run_holds_its_last(panda_runs, tmp_path, monkeypatch):
    arm, runs = panda_runs
    frames = _record_frames(monkeypatch)
    out = animate_chain(arm, runs, tmp_path / "panda.gif", title="circle", unstable={"pushed": "speed>limit"}, max_frames=12)
    idx = frame_indices(31, 12)  # 0, 3, ..., 30: 11 frames
    with Image.open(out) as im:
        assert im.format == "GIF" and im.n_frames == len(idx) == len(frames) == 11
    assert not list(tmp_path.glob(".*"))  # no temporary file left behind
    expect = {k: _pinocchio_frames(r.q) for k, r in runs.items()}
    last = len(runs["pushed"].t) - 1
    for k, panels in zip(idx, frames):
        (_, t_pd, links_pd, trace_pd), (_, t_pushed, links_pushed, trace_pushed) = panels
        assert t_pd == "pd" and t_pushed == "pushed (unstable: speed>limit)"
        np.testing.assert_allclose(links_pd, expect["pd"][k], atol=1e-12)
        np.testing.assert_allclose(trace_pd, expect["pd"][: k + 1, -1], atol=1e-12)
        j = min(k, last)  # past its end the stopped run stays at its last posture and trace
        np.testing.assert_allclose(links_pushed, expect["pushed"][j], atol=1e-12)
        np.testing.assert_allclose(trace_pushed, expect["pushed"][: j + 1, -1], atol=1e-12)
    assert idx[-1] > last  # the hold was shown


def test_chain_panels_share_one_equal_sided_box_around_every_point_and_one_view(panda_runs, tmp_path, monkeypatch):
    arm, runs = panda_runs
    frames = _record_frames(monkeypatch)
    animate_chain(arm, runs, tmp_path / "panda.gif", max_frames=2, view=(30.0, -40.0))
    axes = [ax for ax, *_ in frames[0]]
    assert len(axes) == 2
    points = np.concatenate([_pinocchio_frames(r.q).reshape(-1, 3) for r in runs.values()] + [runs["pd"].x_des[:, :3]])
    for ax in axes:
        box = np.array([ax.get_xlim(), ax.get_ylim(), ax.get_zlim()])
        np.testing.assert_allclose(box, np.array([axes[0].get_xlim(), axes[0].get_ylim(), axes[0].get_zlim()]), atol=0)
        np.testing.assert_allclose(box[:, 1] - box[:, 0], box[0, 1] - box[0, 0], rtol=1e-12)  # a cube
        assert np.all(box[:, 0] < points.min(0)) and np.all(points.max(0) < box[:, 1])
        assert (ax.elev, ax.azim) == (30.0, -40.0)
        np.testing.assert_allclose(ax.get_box_aspect() / ax.get_box_aspect()[0], 1.0)
        dashed = [ln for ln in ax.lines if ln.get_linestyle() == "--"]  # the whole desired path
        np.testing.assert_allclose(np.stack(dashed[0].get_data_3d(), -1), runs["pd"].x_des[:, :3], atol=0)


def test_chain_filmstrip_is_one_row_per_controller_and_one_column_per_instant(panda_runs, tmp_path, monkeypatch):
    arm, runs = panda_runs
    saved = []
    savefig = matplotlib.figure.Figure.savefig

    def recording(self, *a, **kw):
        saved.append(self)
        return savefig(self, *a, **kw)

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", recording)
    one = filmstrip_chain(arm, {"pd": runs["pd"]}, tmp_path / "one.png", columns=4)
    two = filmstrip_chain(arm, runs, tmp_path / "two.png", columns=4)
    idx = frame_indices(31, 4)  # 0, 10, 20, 30
    expect = {k: _pinocchio_frames(r.q) for k, r in runs.items()}
    panels = [ax for ax in saved[1].axes if ax.name == "3d"]
    assert len([ax for ax in saved[0].axes if ax.name == "3d"]) == 4 and len(panels) == 2 * 4
    boxes = np.array([ax.get_position().bounds for ax in panels]).reshape(2, 4, 4)  # (x0, y0, w, h) per panel
    assert np.all(np.diff(boxes[:, :, 0], axis=1) > 0) and np.all(np.ptp(boxes[:, :, 1], axis=1) == 0)
    assert np.all(boxes[0, :, 1] > boxes[1, :, 1] + boxes[1, :, 3])  # the first controller's row on top
    for r, name in enumerate(runs):
        for c, k in enumerate(idx):
            j = min(int(k), len(runs[name].t) - 1)
            np.testing.assert_allclose(_line(panels[4 * r + c], "links"), expect[name][j], atol=1e-12)
    with Image.open(one) as a, Image.open(two) as b:
        assert a.format == b.format == "PNG"
        assert a.size[0] == b.size[0] and b.size[1] > a.size[1]


def test_chain_animations_refuse_what_they_cannot_draw_in_3d(panda_runs, tmp_path):
    arm, runs = panda_runs
    planar = PlanarArm([1.0, 1.0, 1.0])
    pd = runs["pd"]
    short_q = dataclasses.replace(pd, q=pd.q[:, :6])
    flat_goal = dataclasses.replace(pd, x_des=pd.x_des[:, :2])
    for draw in (animate_chain, filmstrip_chain):
        for a, traces, word in ((arm, {}, "at least one run"), (planar, {"pd": pd}, "spatial arm"),
                                (arm, {"pd": short_q}, "q must be"), (arm, {"pd": flat_goal}, "x_des must be")):
            with pytest.raises(ValueError, match=word):
                draw(a, traces, tmp_path / "x.out")
    assert not list(tmp_path.iterdir())
