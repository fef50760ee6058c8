"""Tracking across the workspace (mnn_torch/paper/control/track.py): the path, the deviation,
the control laws and their config.

Checked against independent computations: scipy's rotations and minimize_scalar for the
path geometry and the distance to it, autograd for the path's velocity, Newton's residual
for the exact seeded answers, and numpy's pseudo-inverse for the laws' feed-forward.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.optimize import minimize_scalar
from scipy.spatial.transform import Rotation

from mnn_torch.config import ConfigError
from mnn_torch.kinematics.arms import make_arm
from mnn_torch.nn.model import StaticMLP
from mnn_torch.nn.coding import SEEDED, answer
from mnn_torch.nn.seeded import anchored_inputs, seeded_width
from mnn_torch.paper.config import TrackConfig, eval_config, load_config
from mnn_torch.paper.control.plant import IdealPlant
from mnn_torch.paper.control.track import (LoopPath, SeededRate, TaskDLSFeedForward, exact_answers, network_answers,
                                           path_deviation, run_track)

CONFIG = "configs/panda-workspace.yaml"
HOME = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]


@pytest.fixture(scope="module")
def arm():
    return make_arm(load_config(CONFIG).arm)


@pytest.fixture(scope="module")
def path(arm):
    _, R0 = arm.fk_pose(torch.tensor(HOME, dtype=torch.float64))
    return LoopPath([0.45, 0.0, 0.45], (0.15, 0.32), [0, 0, 1], [0, 1, 0], 90.0, 6.0, 0.5, R0)


def test_the_loop_closes_starts_and_ends_at_rest_spans_its_axes_and_turns_the_flange_by_the_tilt(path):
    assert torch.allclose(path(0.0), path(path.period), atol=1e-12)
    assert torch.allclose(path(path.period), path(path.t_end), atol=0)  # the hold keeps the start pose
    t = torch.tensor([0.0, path.period], dtype=torch.float64, requires_grad=True)
    v = torch.autograd.functional.jacobian(lambda tt: path.position(path.param(tt)).sum(0), t)  # (3, 2)
    assert float(v.abs().max()) < 1e-12  # at rest at both ends
    info = path.info()
    assert info["span_m"] == pytest.approx(2 * 0.32, abs=1e-6) and info["turn_deg"] == 90.0
    R0 = path.rotation(0.0).numpy()
    Rh = path.rotation(0.5).numpy()
    rel = Rotation.from_matrix(Rh @ R0.T)
    assert np.degrees(rel.magnitude()) == pytest.approx(90.0, abs=1e-9)
    assert np.allclose(rel.as_rotvec() / rel.magnitude(), [0, 1, 0], atol=1e-12)  # about the tilt axis
    # the position code is the ellipse: ((p - c) . a / A)^2 + ((p - c) . b / B)^2 = 1 everywhere
    p = path.position(torch.rand(50, dtype=torch.float64)).numpy() - path.center.numpy()
    e = (p @ path.a.numpy() / 0.15) ** 2 + (p @ path.b.numpy() / 0.32) ** 2
    assert np.allclose(e, 1.0, atol=1e-12) and np.allclose(p @ path.unit_normal.numpy(), 0.0, atol=1e-12)


def test_the_deviation_is_the_distance_to_the_curve_that_scipy_finds(path):
    rng = np.random.default_rng(3)
    s = rng.uniform(size=40)
    on = path.position(torch.as_tensor(s)).numpy()
    off = rng.normal(size=(40, 3)) * rng.uniform(1e-5, 5e-3, size=(40, 1))
    p = on + off
    got = path_deviation(p, path, s)

    def dist(q, s0):
        f = lambda u: float(np.linalg.norm(q - path.position(torch.tensor(u, dtype=torch.float64)).numpy()))  # noqa: E731
        r = minimize_scalar(f, bounds=(s0 - 0.05, s0 + 0.05), method="bounded", options={"xatol": 1e-12})
        return r.fun

    want = np.array([dist(q, s0) for q, s0 in zip(p, s)])
    assert np.allclose(got, want, atol=2e-7)
    assert np.all(got <= np.linalg.norm(off, axis=-1) + 1e-12)  # never more than the offset from the own point


def test_the_exact_answers_hold_f_of_q_measured_from_the_seed(arm, path):
    seed = torch.tensor(HOME, dtype=torch.float64)
    X = torch.stack([path(t) for t in (0.0, 0.01, 0.02)])
    fn = exact_answers(arm)
    Q = fn(seed, X)
    F = arm.extended_residual(Q, seed.expand(3, 7), X, torch.zeros(3, 1, dtype=torch.float64))
    assert float(F.abs().max()) < 1e-9 and fn.failed == 0


def test_the_feed_forward_is_the_paths_joint_velocity(arm, path):
    """DLS's v_ff = J_t^+ (rate of the task error) and the seeded law's (Q+ - Q-) / 2h, both from
    the exact seeded answers, agree with numpy's pseudo-inverse of the analytic path velocity."""
    q_start = exact_answers(arm)(torch.tensor(HOME, dtype=torch.float64), path(1.5)[None])[0]
    t = 1.5
    tt = torch.tensor(t, dtype=torch.float64)
    v = torch.autograd.functional.jacobian(lambda u: path.position(path.param(u)), tt).numpy()  # (3,)
    Rdot = torch.autograd.functional.jacobian(lambda u: path.rotation(path.param(u)), tt).numpy()  # (3, 3)
    R = path.rotation(path.param(tt)).numpy()
    w = Rdot @ R.T
    w = np.array([w[2, 1], w[0, 2], w[1, 0]])  # base-frame angular velocity
    J = arm.jacobian(q_start).numpy()
    want = np.linalg.pinv(J) @ np.concatenate([v, w])  # the least-norm joint rate, as phi from q is
    h = 1e-3
    law = SeededRate(exact_answers(arm), kp=0.0, kv=1.0, dt=1e-3, lookahead=h)
    law.reset(q_start, path)
    tau = law(t, q_start, torch.zeros(7, dtype=torch.float64), path(t)).numpy()
    assert np.allclose(tau, want, atol=2e-4 * np.abs(want).max())  # kv = 1, kp = 0, qd = 0, first tick: v_ff
    dls = TaskDLSFeedForward(arm, kp=0.0, kv=1.0, damping=1e-6, dt=1e-3, lookahead=h)
    dls.reset(q_start, path)
    tau = dls(t, q_start, torch.zeros(7, dtype=torch.float64), path(t)).numpy()
    assert np.allclose(tau, want, atol=2e-4 * np.abs(want).max())


def test_an_anchored_network_answers_the_seed_for_its_own_pose_and_the_loop_runs_on_it(arm):
    model = StaticMLP(seeded_width(7), [16], 7, init_range=None, activation="silu", anchor=anchored_inputs(7)).double()
    seeds = torch.tensor(HOME, dtype=torch.float64) + 0.1 * torch.randn(5, 7, dtype=torch.float64, generator=torch.Generator().manual_seed(1))
    q = answer(model, SEEDED, arm, arm.fk(seeds), torch.zeros(5, 1, dtype=torch.float64), seeds)
    assert float((q - seeds).abs().max()) < 1e-12
    # a short loop on the ideal plant with the output layer small: the answers are the coding's base
    # (the damped Newton step) plus a little of the network, the run completes without a jump
    with torch.no_grad():
        model.layers[-1].weight.mul_(1e-3)
    _, R0 = arm.fk_pose(torch.tensor(HOME, dtype=torch.float64))
    short = LoopPath([0.4, 0.0, 0.5], (0.03, 0.05), [0, 0, 1], [0, 1, 0], 10.0, 1.0, 0.05, R0)
    law = SeededRate(network_answers(model, arm), 20.0, 40.0, 2e-3)
    res = run_track(arm, short, {"neural": law}, torch.tensor(HOME, dtype=torch.float64), IdealPlant(7, 2e-3))
    m = res.metrics["neural"]
    assert not m["unstable"] and m["t_stop_s"] == pytest.approx(1.05)
    assert m["max_command_step_rad"] < 0.01 and not m["joint_limit_crossed"]


def test_the_exact_law_tracks_a_short_loop_on_the_ideal_plant_better_than_without_feed_forward(arm):
    _, R0 = arm.fk_pose(torch.tensor(HOME, dtype=torch.float64))
    short = LoopPath([0.4, 0.0, 0.5], (0.05, 0.08), [0, 0, 1], [0, 1, 0], 15.0, 1.0, 0.2, R0)
    home = torch.tensor(HOME, dtype=torch.float64)
    plant = IdealPlant(7, 2e-3)
    res = run_track(arm, short, {"exact": SeededRate(exact_answers(arm), 20.0, 40.0, 2e-3),
                                 "dls": TaskDLSFeedForward(arm, 20.0, 40.0, 0.01, 2e-3)}, home, plant)
    for name, m in res.metrics.items():
        assert not m["unstable"], name
        assert m["final_error_m"] < 1e-5, name  # the hold settles on the start pose (exponentially, kp = 20)
    # without the feed-forward (a plain PD towards the answer) the same loop lags far more
    class NoFeedForward(SeededRate):
        def _torque(self, ff, feedback, qd):
            return self.kv * (feedback - qd)

    lag = run_track(arm, short, {"pd": NoFeedForward(exact_answers(arm), 20.0, 40.0, 2e-3)}, home, plant).metrics["pd"]
    assert res.metrics["exact"]["max_track_err_m"] < 0.2 * lag["max_track_err_m"]


@pytest.mark.parametrize("override, key", [
    ({"plants": ["ideal", "nope"]}, "eval.track.plants[1]"),
    ({"semi_axes": [0.1, -0.2]}, "eval.track.semi_axes"),
    ({"plant": "mujoco"}, "eval.track.plant"),
    ({"tilt_axis": [0, 0, 0]}, "eval.track.tilt_axis"),
    ({"period": 0}, "eval.track.period"),
    ({"controllers": ["neural", "rmrc"]}, "eval.track.controllers[1]"),
    ({"plants": ["ideal"], "gravity": True}, "eval.track.gravity"),
])
def test_a_bad_track_key_is_named(override, key):
    with pytest.raises(ConfigError) as e:
        eval_config({"track": override})
    assert key in str(e.value)


def test_a_planar_arm_must_leave_the_track_at_its_defaults():
    from mnn_torch.paper.config import config_from_dict

    from mnn_torch.config import config_to_dict

    cfg = load_config("configs/paper.yaml")
    assert eval_config(cfg).track == TrackConfig()
    d = config_to_dict(cfg)
    d["eval"] = {**d.get("eval", {}), "track": {"period": 3.0}}
    with pytest.raises(ConfigError, match="eval.track"):
        config_from_dict(d)
