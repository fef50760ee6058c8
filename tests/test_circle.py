"""The Cartesian circle of spatial arms (mnn_torch/paper/control/circle.py).

Independent references: the circle's points and the deviation / joint-limit
margin against hand computations; the exact IK's postures against the
chain's forward kinematics; the MuJoCo runs against the ideal plant's; the
CLI keys on a tiny debug-spatial checkpoint trained in the test.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from mnn_torch.config import ConfigError
from mnn_torch.paper.config import config_from_dict, eval_config, load_config
from mnn_torch.paper.control.circle import (
    CirclePath,
    ExactPathIK,
    TaskDLS,
    circle_deviation,
    joint_limit_margin,
    make_circle_plant,
    run_circle,
)
from mnn_torch.paper.control.controllers import NeuralController
from mnn_torch.kinematics.chain import SerialChain
from mnn_torch.kinematics.urdf import panda_urdf_path
from cli_call import call

ROOT = Path(__file__).resolve().parents[1]
DEBUG = ROOT / "configs" / "debug-spatial.yaml"
F64 = torch.float64
HOME = torch.tensor([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785], dtype=F64)


@pytest.fixture(scope="module")
def panda():
    return SerialChain(panda_urdf_path(), "panda_link8")


# ---------------------------------------------------------------- geometry
def test_circle_points_lie_at_the_radius_in_its_plane_and_turn_counter_clockwise_about_the_normal():
    c, r = np.array([0.3, -0.1, 0.5]), 0.07
    normal = np.array([1.0, 1.0, 1.0])
    path = CirclePath(c, r, normal, period=2.0, revolutions=1.5, hold=0.5)
    n = normal / np.linalg.norm(normal)
    a = np.array([1.0, 0.0, 0.0]) - n[0] * n  # the base x axis projected onto the plane
    a /= np.linalg.norm(a)
    b = np.cross(n, a)
    np.testing.assert_allclose(path(0.0).numpy(), c + r * a, atol=1e-15)
    np.testing.assert_allclose(path(0.5).numpy(), c + r * b, atol=1e-15)  # a quarter turn in period / 4
    np.testing.assert_allclose(path(1.0).numpy(), c - r * a, atol=1e-15)
    np.testing.assert_allclose(path(3.0).numpy(), c - r * a, atol=1e-15)  # 1.5 turns: ends opposite
    np.testing.assert_allclose(path(3.4).numpy(), path(3.0).numpy(), atol=0)  # then holds
    assert path.t_end == pytest.approx(3.5)
    t, p = path.sample(31)
    v = p.numpy() - c
    np.testing.assert_allclose(np.linalg.norm(v, axis=1), r, rtol=1e-14)
    np.testing.assert_allclose(v @ n, 0.0, atol=1e-15)
    chords = np.linalg.norm(np.diff(p.numpy(), axis=0), axis=1)
    np.testing.assert_allclose(chords, 2 * r * math.sin(1.5 * math.pi / 30), rtol=1e-12)  # equal steps
    np.testing.assert_allclose(t.numpy(), np.linspace(0, 3.0, 31), atol=1e-15)
    # queries at a step: ceil(arc / step) + 1 = ceil(2 pi 0.07 1.5 / 0.02) + 1 = 34
    assert path.samples_at_step(0.02) == 34
    # a normal along x takes the y axis as a
    side = CirclePath([0, 0, 0], 1.0, [2.0, 0, 0], 1.0)
    np.testing.assert_allclose(side(0.0).numpy(), [0, 1, 0], atol=1e-15)
    np.testing.assert_allclose(side(0.25).numpy(), [0, 0, 1], atol=1e-15)  # x cross y = z


def test_a_pose_circle_holds_the_orientation_in_its_task_code():
    R = torch.tensor([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]], dtype=F64)
    path = CirclePath([0.1, 0.2, 0.3], 0.05, [0, 0, 1], 1.0, orientation=R)
    assert path.x_dim == 9
    for t in (0.0, 0.3, 0.9):
        x = path(t).numpy()
        np.testing.assert_array_equal(x[3:6], R[:, 0].numpy())
        np.testing.assert_array_equal(x[6:9], R[:, 1].numpy())
    assert path.sample(5)[1].shape == (5, 9)


def test_circle_deviation_and_joint_limit_margin_are_the_hand_computed_values():
    c, n, r = np.array([1.0, 2.0, 3.0]), np.array([0.0, 0.0, 2.0]), 0.1
    p = np.array([[1.1, 2.0, 3.0], [1.0, 2.0, 3.0], [1.0, 2.13, 3.04], [0.9, 2.0, 2.97]])
    np.testing.assert_allclose(circle_deviation(p, c, n, r), [0.0, 0.1, math.hypot(0.03, 0.04), 0.03], atol=1e-15)
    lo, hi = [-1.0, 0.0, -math.inf], [1.0, 2.0, math.inf]
    q = np.array([[0.5, 1.0, 50.0], [0.9, 0.3, -80.0], [0.2, 1.95, 0.0]])
    # margins: joint 0: 0.5, 0.1, 0.8; joint 1: 1.0, 0.3, 0.05; joint 2 unlimited
    m, j = joint_limit_margin(q, lo, hi)
    assert (m, j) == (pytest.approx(0.05), 1)
    m, j = joint_limit_margin(np.array([[1.2, 1.0, 0.0]]), lo, hi)
    assert (m, j) == (pytest.approx(-0.2), 0)  # crossed: negative


# ---------------------------------------------------------------- closed loop
def _ideal_circle(arm, kp, kd, samples=60):
    p, _ = arm.fk_pose(HOME)
    path = CirclePath(p, 0.05, [0, 0, 1], period=1.0, hold=0.2)
    plant = make_circle_plant(arm, "ideal", 0.002, None, 0.0)
    ik = ExactPathIK(arm, HOME, "fixed", HOME)
    ctl = {"exact": NeuralController(ik, kp, kd, samples), "dls": TaskDLS(arm, 20.0, 40.0, 0.01)}
    return run_circle(arm, path, ctl, HOME, plant), path, ctl


@pytest.mark.slow
def test_exact_ik_with_the_joint_pd_follows_the_circle_closely_and_closer_with_higher_gains(panda):
    low, path, ctl = _ideal_circle(panda, 400.0, 40.0)
    high, _, _ = _ideal_circle(panda, 1600.0, 80.0)  # both critically damped on unit inertia
    # the exact IK's postures put the tip on the circle, z = 0 (phi optimal)
    q_s = ctl["exact"].q_s
    np.testing.assert_allclose(panda.fk(q_s).numpy(), path.sample(60)[1].numpy(), atol=1e-9)
    assert np.abs(panda.constraint(q_s, HOME.expand_as(q_s)).numpy()).max() < 1e-9
    assert low.path["exact_ik_failed"] == 0 and low.path["start_converged"]
    m_lo, m_hi = low.metrics["exact"], high.metrics["exact"]
    assert not m_lo["unstable"] and not m_hi["unstable"]
    # the PD lags like a second-order filter: at w = 2 pi rad/s, w_n = sqrt(kp) = 20, a gain
    # 1 / (1 + (w / w_n)^2) = 0.91 cuts 4.5 mm inside this 5 cm circle; w_n = 40: 1.2 mm
    assert 0.003 < m_lo["max_dev_m"] < 0.008 and m_hi["max_dev_m"] < 0.5 * m_lo["max_dev_m"]
    assert m_hi["max_track_err_m"] < 0.6 * m_lo["max_track_err_m"]
    assert low.metrics["dls"]["max_dev_m"] < 0.002 and low.metrics["dls"]["final_error_m"] < 1e-3
    # the reported margin is that of the recorded trace
    lo, hi = panda.joint_limits()
    q = low.traces["exact"].q
    want = np.minimum(q - lo.numpy(), hi.numpy() - q).min()
    assert m_lo["joint_limit_margin_rad"] == pytest.approx(want) and not m_lo["joint_limit_crossed"]


@pytest.mark.slow
def test_the_pose_task_dls_holds_the_orientation_and_the_exact_pd_too():
    arm = SerialChain(panda_urdf_path(), "panda_link8", task="pose")
    p, R = arm.fk_pose(HOME)
    path = CirclePath(p, 0.05, [0, 0, 1], period=2.0, hold=0.2, orientation=R)
    plant = make_circle_plant(arm, "ideal", 0.002, None, 0.0)
    ctl = {"exact": NeuralController(ExactPathIK(arm, HOME, "fixed", HOME), 400.0, 40.0, 40), "dls": TaskDLS(arm, 20.0, 40.0, 0.01)}
    res = run_circle(arm, path, ctl, HOME, plant)
    for name in ctl:
        m = res.metrics[name]
        assert not m["unstable"] and m["max_dev_m"] < 0.005, (name, m)
        assert 0 <= m["max_orient_dev_deg"] < 1.0 and m["final_orient_error_deg"] < 0.1, (name, m)


@pytest.mark.slow
def test_in_mujoco_gravity_compensation_and_inertia_scaled_gains_track_and_without_gravity_compensation_it_sags(panda):
    p, _ = panda.fk_pose(HOME)
    path = CirclePath(p, 0.05, [0, 0, 1], period=1.0, hold=0.2)
    runs = {}
    for comp in ("gravity", "none"):
        plant = make_circle_plant(panda, "mujoco", 0.002, None, 0.1)
        assert plant.gravity_on
        ctl = {"exact": NeuralController(ExactPathIK(panda, HOME, "fixed", HOME), 400.0, 40.0, 40)}
        runs[comp] = run_circle(panda, path, ctl, HOME, plant, compensation=comp).metrics["exact"]
    ideal, _, _ = _ideal_circle(panda, 400.0, 40.0, samples=40)
    assert not runs["gravity"]["unstable"]
    assert runs["gravity"]["max_dev_m"] < 2.0 * ideal.metrics["exact"]["max_dev_m"]
    assert runs["none"]["max_dev_m"] > 3.0 * runs["gravity"]["max_dev_m"]


def test_circle_keys_are_validated_with_the_key_named():
    spatial = load_config(DEBUG)
    base = {"arm": {"urdf": spatial.arm.urdf, "tip_link": "panda_link8"},
            "data": {"region": {"kind": "box", "half_size": [0.1, 0.1, 0.1]}, "paths": "random"}, "eval": {"line": None}}
    for bad, key in (({"radius": 0.0}, "eval.circle.radius"), ({"normal": [0, 0, 0]}, "eval.circle.normal"),
                     ({"center": [0.1, 0.2]}, "eval.circle.center"), ({"plant": "bullet"}, "eval.circle.plant"),
                     ({"plant": "ideal", "gravity": True}, "eval.circle.gravity"), ({"controllers": ["rmrc"]}, r"eval.circle.controllers\[0\]"),
                     ({"samples": 1}, "eval.circle.samples"), ({"radiuss": 0.1}, "eval.circle.radiuss"),
                     ({"gain_scaling": "mass"}, "eval.circle.gain_scaling")):
        with pytest.raises(ConfigError, match=key):
            config_from_dict({**base, "eval": {"line": None, "circle": bad}})
    with pytest.raises(ConfigError, match="eval.circle: is for URDF arms"):
        config_from_dict({"eval": {"circle": {"radius": 0.2}}})
    assert eval_config(config_from_dict({**base, "eval": {"line": None, "circle": None}})).circle is None


# ---------------------------------------------------------------- CLI
@pytest.fixture(scope="module")
def tiny_ckpt(tmp_path_factory):
    import os

    base = tmp_path_factory.mktemp("circle")
    old = os.environ.get("MNN_CACHE")
    os.environ["MNN_CACHE"] = str(base / "cache")
    try:
        code, out, err = call(["train", DEBUG, "--out", base / "run", "--json"])
        assert code == 0, err
        yield base / "run" / "best.ckpt", base
    finally:
        if old is None:
            os.environ.pop("MNN_CACHE", None)
        else:
            os.environ["MNN_CACHE"] = old


@pytest.mark.slow
def test_mnn_eval_reports_the_circle_for_both_plants_and_writes_its_figure(tiny_ckpt, monkeypatch):
    ckpt, base = tiny_ckpt
    monkeypatch.setenv("MNN_CACHE", str(base / "cache"))
    code, out, err = call(["eval", ckpt, "--json"])
    assert code == 0, err
    ideal = json.loads(out)
    circle = ideal["tracking"]["circle"]
    assert set(circle) == {"neural", "exact", "dls", "path", "plant"}
    assert circle["plant"]["kind"] == "ideal" and circle["path"]["inside_training_box"] and circle["path"]["radius"] == 0.1
    keys = {"max_dev_m", "rms_dev_m", "max_track_err_m", "final_error_m", "max_orient_dev_deg", "rms_orient_dev_deg",
            "final_orient_error_deg", "joint_limit_margin_rad", "joint_limit_joint", "joint_limit_crossed", "max_joint_speed",
            "oscillation_hz", "t_stop_s", "unstable", "reason"}
    for name in ("neural", "exact", "dls"):
        assert set(circle[name]) == keys, name
        assert circle[name]["t_stop_s"] == pytest.approx(1.2)
    # 2 pi 0.1 / data.step 0.02 -> 33 queries
    assert circle["path"]["samples"] == 33 and circle["path"]["exact_ik_failed"] == 0
    code, out, err = call(["eval", ckpt, "--plant", "mujoco", "--animate", "--out", base / "ev", "--json"])
    assert code == 0, err
    real = json.loads(out)
    c2 = real["tracking"]["circle"]
    assert c2["plant"]["kind"] == "mujoco" and c2["plant"]["gravity"] and c2["plant"]["armature"] == [0.1] * 7
    assert {k: set(v) for k, v in c2.items() if k != "plant"} == {k: set(v) for k, v in circle.items() if k != "plant"}
    # the URDF animations draw the tracking across the workspace, which a box network skips
    assert real["skipped"] == ["animate", "track"]
    assert (base / "ev" / "fig_circle.png").stat().st_size > 10_000 and str(base / "ev" / "fig_circle.png") in real["plots"]
    # the exact IK's run is the same reference in both plants' reports: q_start too
    assert c2["path"]["q_start"] == circle["path"]["q_start"]
    code, out, err = call(["eval", ckpt, "--plant", "bullet"])
    assert code == 2 and "eval.circle.plant" in err
    code, out, err = call(["eval", ckpt, "--compensation", "none"])  # the human table
    assert code == 0, err
    for name in ("neural", "exact", "dls"):
        assert f"circle {name}: max dev" in out and f"circle {name}: max orientation dev" in out
    code, out, err = call(["eval", ckpt, "--no-control", "--json"])
    assert code == 0 and "circle" not in json.loads(out)["tracking"]
