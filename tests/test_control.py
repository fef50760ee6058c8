"""Tests for mnn_torch.paper.control: the plant, the four controllers of E3 and the metrics."""

import json
import math

import numpy as np
import pytest
import torch

from mnn_torch.config import ConfigError
from mnn_torch.paper.config import CaseConfig, ControlConfig, config_from_dict, eval_config
from mnn_torch.paper.control import (
    RMRC,
    LinePath,
    NeuralController,
    SimResult,
    exact_inverse,
    initial_posture,
    make_controllers,
    oscillation_hz,
    run_case,
    segment_distance,
    simulate,
    trace_metrics,
)
from mnn_torch.kinematics.planar import PlanarArm

import reference_numpy as ref

F64 = torch.float64
HOME = torch.tensor([0.3, 1.2, 0.8], dtype=F64)


def _cfg(**kw) -> ControlConfig:
    """Coarse and short, so the tests stay fast."""
    base = dict(dt=0.005, duration=0.5, hold=0.5)
    base.update(kw)
    return ControlConfig(**base)


def _constant(tau):
    def controller(t, q, qd, x_des):
        return tau

    return controller


# ------------------------------------------------------------------ plant
def test_plant_matches_constant_torque_closed_form_with_first_order_error():
    arm = PlanarArm([2.0, 1.0, 0.5])
    q0 = torch.tensor([0.1, -0.2, 0.3], dtype=F64)
    v0 = torch.tensor([0.5, 0.0, -1.0], dtype=F64)
    tau = torch.tensor([1.0, -2.0, 0.5], dtype=F64)
    T = 1.0
    exact = (q0 + v0 * T + tau * T**2 / 2).numpy()
    errors = []
    for dt in (0.02, 0.01, 0.005):
        sim = simulate(arm, _constant(tau), q0, lambda t: torch.zeros(2), T, dt, qd_init=v0)
        assert sim.reason is None
        assert sim.t[-1] == pytest.approx(T)
        np.testing.assert_allclose(sim.qd[-1], (v0 + tau * T).numpy(), atol=1e-12)
        err = sim.q[-1] - exact
        # semi-implicit Euler: q_K = q0 + v0 T + tau (T^2 + T dt) / 2
        np.testing.assert_allclose(err, (tau * T * dt / 2).numpy(), atol=1e-12)
        errors.append(np.abs(err).max())
    assert errors[1] == pytest.approx(errors[0] / 2, rel=1e-6)
    assert errors[2] == pytest.approx(errors[1] / 2, rel=1e-6)


def test_simulate_records_end_effector_and_desired_path():
    arm = PlanarArm([2.0, 1.0, 0.5])
    path = LinePath([1.0, 1.0], [1.2, 1.0], duration=0.1, hold=0.05)
    sim = simulate(arm, _constant(torch.zeros(3, dtype=F64)), HOME, path, path.t_end, 0.01)
    assert sim.q.shape == (16, 3) and sim.x.shape == (16, 2) and sim.x_des.shape == (16, 2)
    np.testing.assert_allclose(sim.x, arm.fk(torch.from_numpy(sim.q)).numpy())
    np.testing.assert_allclose(sim.x_des[5], [1.1, 1.0], atol=1e-12)
    np.testing.assert_allclose(sim.x_des[-1], [1.2, 1.0], atol=1e-12)


def test_simulate_stops_and_flags_a_speed_blow_up():
    arm = PlanarArm([2.0, 1.0, 0.5])
    push = _constant(torch.full((3,), 1e4, dtype=F64))
    sim = simulate(arm, push, HOME, lambda t: torch.zeros(2), 1.0, 0.001, speed_limit=50.0)
    assert sim.reason == "speed>limit"
    assert sim.t[-1] < 0.01
    assert np.abs(sim.qd[-1]).max() > 50.0


def test_simulate_stops_before_a_non_finite_torque_and_keeps_finite_arrays():
    arm = PlanarArm([2.0, 1.0, 0.5])

    def ctl(t, q, qd, x):
        return torch.full((3,), math.nan if t >= 0.05 else 1.0, dtype=F64)

    sim = simulate(arm, ctl, HOME, lambda t: torch.zeros(2), 1.0, 0.01)
    assert sim.reason == "non-finite"
    assert sim.t[-1] == pytest.approx(0.05)
    assert np.isfinite(sim.q).all() and np.isfinite(sim.x).all()


# ------------------------------------------------------------------ controllers
def test_rmrc_torque_is_eq_11_computed_by_hand():
    """tau = Kv (J_F^-1 Kp (X_d - X) - q_dot) in plain numpy (J_F by central
    differences of F) at moving, off-path states; a swapped Kp/Kv, the plain
    Jacobian J instead of J_F, or a missing -q_dot would each be caught."""
    arm = PlanarArm([2.0, 0.5, 0.5])
    kp, kv = 20.0, 40.0
    rng = np.random.default_rng(3)
    q_start = torch.tensor([0.3, 1.2, -0.7], dtype=F64)
    ctl = RMRC(arm, kp=kp, kv=kv)
    ctl.reset(q_start, LinePath([2.0, 2.0], [2.12, 2.12], duration=1.0))
    for _ in range(5):
        q = q_start.numpy() + rng.uniform(-0.3, 0.3, 3)
        qd = rng.uniform(-1.0, 1.0, 3)
        x_des = ref.fk(arm.lengths, q) + rng.uniform(-0.05, 0.05, 2)
        tau = ctl(0.0, torch.tensor(q), torch.tensor(qd), torch.tensor(x_des)).numpy()
        want = ref.rmrc_torque(arm.lengths, arm.weights, q, qd, x_des, q_start.numpy(), kp, kv)
        np.testing.assert_allclose(tau, want, rtol=1e-7, atol=1e-7)
        # the check discriminates: the usual mistakes give other torques
        swapped = ref.rmrc_torque(arm.lengths, arm.weights, q, qd, x_des, q_start.numpy(), kv, kp)
        X_d = np.concatenate([x_des, [0.0]])
        X = ref.extended(arm.lengths, arm.weights, q, q_start.numpy())
        with_J = kv * (np.linalg.pinv(ref.jacobian(arm.lengths, q)) @ (kp * (X_d - X)[:2]) - qd)
        no_qd = ref.rmrc_torque(arm.lengths, arm.weights, q, 0 * qd, x_des, q_start.numpy(), kp, kv)
        for wrong in (swapped, with_J, no_qd):
            assert np.abs(tau - wrong).max() > 1e-2
    # at rest on the path start the torque vanishes
    q_on, ok = initial_posture(arm, torch.tensor([2.0, 2.0], dtype=F64), HOME)
    assert ok
    ctl.reset(q_on)
    assert float(ctl(0.0, q_on, torch.zeros(3, dtype=F64), torch.tensor([2.0, 2.0], dtype=F64)).abs().max()) < 1e-9


@pytest.mark.parametrize("name", ["rmrc", "dls", "pinv"])
def test_rate_controllers_converge_on_a_well_conditioned_path(name):
    arm = PlanarArm([2.0, 1.0, 0.5])
    cfg = _cfg()
    case = CaseConfig("mid", [1.8, 1.0], [1.6, 1.3])
    res = run_case(arm, case, cfg, make_controllers(arm, cfg, names=[name]), HOME)
    m = res.metrics[name]
    assert res.path["reachable"] and res.path["ik_converged"]
    assert not m["unstable"] and m["reason"] is None
    assert m["final_error_m"] < 1e-3
    assert m["max_dev_m"] < 5e-3
    assert m["t_stop_s"] == pytest.approx(cfg.duration + cfg.hold)


def test_neural_controller_with_a_perfect_inverse_tracks():
    arm = PlanarArm([2.0, 1.0, 0.5])
    cfg = _cfg(samples=10)
    case = CaseConfig("mid", [1.8, 1.0], [1.6, 1.3])
    q_start, _ = initial_posture(arm, torch.tensor(case.start), HOME)
    ctls = make_controllers(arm, cfg, ik_fn=exact_inverse(arm, q_start), names=["neural"])
    m = run_case(arm, case, cfg, ctls, HOME).metrics["neural"]
    assert not m["unstable"]
    assert m["final_error_m"] < 1e-3
    assert m["max_dev_m"] < 5e-3


def test_neural_desired_joints_interpolate_the_samples_in_time():
    q_s = torch.arange(12, dtype=F64).reshape(4, 3)
    calls = []

    def ik_fn(x):
        calls.append(x.clone())
        return q_s

    ctl = NeuralController(ik_fn, kp_joint=1.0, kd_joint=0.0, samples=4)
    path = LinePath([0.0, 1.0], [0.3, 1.0], duration=3.0, hold=1.0)
    ctl.reset(q_s[0], path)
    assert len(calls) == 1
    np.testing.assert_allclose(calls[0][:, 0].numpy(), [0.0, 0.1, 0.2, 0.3], atol=1e-12)
    np.testing.assert_allclose(ctl.desired_joints(1.0).numpy(), q_s[1].numpy())
    np.testing.assert_allclose(ctl.desired_joints(1.5).numpy(), (0.5 * (q_s[1] + q_s[2])).numpy())
    np.testing.assert_allclose(ctl.desired_joints(3.7).numpy(), q_s[3].numpy())
    tau = ctl(1.0, torch.zeros(3, dtype=F64), torch.zeros(3, dtype=F64), path(1.0))
    np.testing.assert_allclose(tau.numpy(), q_s[1].numpy())


def test_neural_controller_rejects_an_inverse_of_the_wrong_shape():
    ctl = NeuralController(lambda x: torch.zeros(len(x), 2, dtype=F64), 400.0, 40.0, samples=5)
    with pytest.raises(ValueError, match=r"\(5, 3\)"):
        ctl.reset(HOME, LinePath([1.0, 1.0], [1.1, 1.0], duration=1.0))


def test_make_controllers_needs_an_inverse_for_neural():
    arm = PlanarArm([2.0, 1.0, 0.5])
    with pytest.raises(ValueError, match="ik_fn"):
        make_controllers(arm, ControlConfig())
    assert list(make_controllers(arm, ControlConfig(controllers=["dls", "rmrc"]))) == ["dls", "rmrc"]


# ------------------------------------------------------------------ metrics
def test_deviation_metric_of_an_offset_trajectory_is_the_offset():
    arm = PlanarArm([2.0, 1.0, 0.5])
    path = LinePath([1.0, 1.0], [1.3, 1.4], duration=1.0)
    t, pts = path.sample(51)
    normal = torch.tensor([0.8, -0.6], dtype=F64)  # unit, orthogonal to (0.3, 0.4)
    x = (pts + 0.01 * normal).numpy()
    T = len(x)
    sim = SimResult(
        t=t.numpy(), q=np.tile(HOME.numpy(), (T, 1)), qd=np.zeros((T, 3)), tau=np.zeros((T, 3)),
        x=x, x_des=pts.numpy(),
    )
    m = trace_metrics(arm, sim, path)
    assert m["max_dev_m"] == pytest.approx(0.01, abs=1e-12)
    assert m["rms_dev_m"] == pytest.approx(0.01, abs=1e-12)
    assert m["max_track_err_m"] == pytest.approx(0.01, abs=1e-12)
    assert m["final_error_m"] == pytest.approx(0.01, abs=1e-12)


def test_segment_distance_past_an_end_point_is_the_distance_to_that_end():
    d = segment_distance(np.array([[2.5, 0.0], [-1.0, 1.0], [1.0, -0.5]]), [0.0, 0.0], [2.0, 0.0])
    np.testing.assert_allclose(d, [0.5, math.sqrt(2.0), 0.5])


def test_oscillation_detector_fires_on_an_oscillating_trace_and_not_on_a_smooth_one():
    t = np.linspace(0.0, 2.0, 2001)
    osc = np.stack([0.5 * np.sin(2 * np.pi * 10 * t), np.zeros_like(t)], -1)
    smooth = np.stack([np.sin(np.pi * t / 2.0), -0.3 * np.sin(np.pi * t / 2.0)], -1)
    jitter = np.stack([0.01 * np.sin(2 * np.pi * 50 * t), np.zeros_like(t)], -1)
    assert oscillation_hz(t, osc, 0.05) == pytest.approx(10.0, rel=0.05)
    assert oscillation_hz(t, smooth, 0.05) == 0.0
    assert oscillation_hz(t, jitter, 0.05) == 0.0


def test_trace_metrics_flags_oscillation_above_the_threshold():
    arm = PlanarArm([2.0, 1.0, 0.5])
    path = LinePath([1.0, 1.0], [1.1, 1.0], duration=1.0)
    t = np.linspace(0.0, 1.0, 1001)
    qd = np.zeros((len(t), 3))
    qd[:, 1] = 0.2 * np.sin(2 * np.pi * 8 * t)
    q = HOME.numpy() + np.cumsum(qd, 0) * 1e-3
    x = arm.fk(torch.from_numpy(q)).numpy()

    def metrics(qd_):
        sim = SimResult(t=t, q=q, qd=qd_, tau=np.zeros_like(q), x=x, x_des=x)
        return trace_metrics(arm, sim, path, osc_amplitude=0.05, osc_max_hz=2.0)

    m = metrics(qd)
    assert m["oscillation_hz"] == pytest.approx(8.0, rel=0.1)
    assert m["unstable"] and m["reason"] == "oscillation"
    calm = metrics(0.1 * qd)
    assert not calm["unstable"] and calm["reason"] is None


# ------------------------------------------------------------------ E3 geometry
@pytest.mark.slow
def test_unreachable_end_point_does_not_crash_and_is_reported():
    arm = PlanarArm([2.0, 0.5, 0.5])
    cfg = ControlConfig(dt=0.005, duration=2.0, hold=0.5)
    case = CaseConfig("X3", [2.0, 2.0], [2.14, 2.14])
    q_start, _ = initial_posture(arm, torch.tensor(case.start), HOME)
    res = run_case(arm, case, cfg, make_controllers(arm, cfg, ik_fn=exact_inverse(arm, q_start)), HOME)
    json.dumps(res.to_dict(), allow_nan=False)
    outside = math.hypot(2.14, 2.14) - 3.0
    assert not res.path["reachable"]
    assert res.path["end_outside_m"] == pytest.approx(outside, abs=1e-12)
    for name, m in res.metrics.items():
        for key, v in m.items():
            if isinstance(v, float):
                assert math.isfinite(v), (name, key)
        assert np.isfinite(res.traces[name].x).all()
        if not m["unstable"]:
            assert m["final_error_m"] >= outside - 1e-9
    assert res.metrics["rmrc"]["unstable"]
    assert res.metrics["rmrc"]["reason"] in ("non-finite", "speed>limit", "oscillation")
    assert not res.metrics["neural"]["unstable"]
    assert res.metrics["neural"]["final_error_m"] < outside + 1e-3


def test_initial_posture_projects_an_unreachable_start_onto_the_workspace():
    arm = PlanarArm([2.0, 0.5, 0.5])
    q, _ = initial_posture(arm, torch.tensor([2.2, 2.2], dtype=F64), HOME)
    x = arm.fk(q)
    assert float(torch.linalg.vector_norm(x)) == pytest.approx(3.0, abs=1e-4)
    assert float(x[0] - x[1]) == pytest.approx(0.0, abs=1e-4)


def test_control_config_rejects_fewer_than_two_samples():
    with pytest.raises(ConfigError, match="eval.control.samples"):
        config_from_dict({"eval": {"control": {"samples": 1}}})
    cfg = config_from_dict({"eval": {"control": {"samples": 7}}})
    assert eval_config(cfg).control.samples == 7
