"""Tests for mnn_torch.paper.animate: frame decimation, the GIF's frames read back
with Pillow, and the filmstrip."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from PIL import Image

from mnn_torch.paper.animate import animate_case, filmstrip_case, frame_indices
from mnn_torch.paper.control import LinePath, simulate
from mnn_torch.kinematics.planar import PlanarArm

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
