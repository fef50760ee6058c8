"""Tests for mnn_torch.paper.control.sim_mujoco: the generated MJCF against the planar
arm's kinematics and hand-derived rod dynamics, the compensation modes, and
E3 through MuJoCo (config, evaluation, CLI)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from mnn_torch.config import ConfigError
from mnn_torch.paper.config import CaseConfig, ControlConfig, config_from_dict, eval_config
from mnn_torch.paper.control import (
    Compensated,
    IdealPlant,
    exact_inverse,
    initial_posture,
    make_controllers,
    make_plant,
    run_case,
    simulate,
)
from mnn_torch.paper.control.sim_mujoco import GRAVITY, LINEAR_DENSITY, MujocoPlant, planar_arm_mjcf, rod_masses
from mnn_torch.kinematics.planar import PlanarArm

F64 = torch.float64
HOME = torch.tensor([0.3, 1.2, 0.8], dtype=F64)


# ------------------------------------------------------------ hand-derived rod arm
def _com_jacobians(lengths, q):
    """Centre of each uniform rod (l/2 along it) and its 2 x n Jacobian, by hand."""
    l = np.asarray(lengths, float)
    th = np.cumsum(q)
    n = len(l)
    coms, jacs = [], []
    for i in range(n):
        reach = np.append(l[:i], l[i] / 2)  # lever of each angle th_0..th_i
        p = np.array([np.sum(reach * np.cos(th[: i + 1])), np.sum(reach * np.sin(th[: i + 1]))])
        J = np.zeros((2, n))
        for j in range(i + 1):  # q_j turns every th_k with k >= j
            J[0, j] = -np.sum(reach[j:] * np.sin(th[j: i + 1]))
            J[1, j] = np.sum(reach[j:] * np.cos(th[j: i + 1]))
        coms.append(p)
        jacs.append(J)
    return coms, jacs


def _hand_mass_matrix(lengths, masses, q, armature=0.0):
    """M(q) = sum_i m_i Jc_i^T Jc_i + (m_i l_i^2 / 12) w_i w_i^T + armature I."""
    n = len(lengths)
    _, jacs = _com_jacobians(lengths, q)
    M = armature * np.eye(n)
    for i, (l, m, J) in enumerate(zip(lengths, masses, jacs)):
        w = np.zeros(n)
        w[: i + 1] = 1.0
        M += m * J.T @ J + m * l * l / 12.0 * np.outer(w, w)
    return M


def _hand_gravity(lengths, masses, q):
    """dV/dq with V = sum_i m_i g y_ci (gravity along -y)."""
    _, jacs = _com_jacobians(lengths, q)
    return sum(m * GRAVITY * J[1] for m, J in zip(masses, jacs))


def test_hand_mass_matrix_is_the_textbook_two_link_formula():
    l1, l2, m1, m2 = 1.3, 0.7, 2.1, 0.9
    q = np.array([0.4, -1.1])
    I1, I2, c1, c2 = m1 * l1**2 / 12, m2 * l2**2 / 12, l1 / 2, l2 / 2
    c = math.cos(q[1])
    M11 = I1 + I2 + m1 * c1**2 + m2 * (l1**2 + c2**2 + 2 * l1 * c2 * c)
    M12 = I2 + m2 * (c2**2 + l1 * c2 * c)
    M22 = I2 + m2 * c2**2
    np.testing.assert_allclose(_hand_mass_matrix([l1, l2], [m1, m2], q), [[M11, M12], [M12, M22]], rtol=1e-14)


# ------------------------------------------------------------ the generated model
@pytest.mark.parametrize("lengths,masses", [([2.0, 0.5, 0.5], None), ([1.0, 0.8, 0.6, 0.4, 0.2], [3.0, 1.5, 1.0, 0.7, 0.2])])
def test_generated_mjcf_has_the_configured_lengths_masses_and_kinematics(lengths, masses):
    plant = MujocoPlant.planar(lengths, masses, 0.001, gravity=True)
    want = rod_masses(lengths, masses)
    if masses is None:
        np.testing.assert_allclose(want, [LINEAR_DENSITY * l for l in lengths])
    m = plant.model
    np.testing.assert_allclose(m.body_mass[1:], want, rtol=1e-15)
    np.testing.assert_allclose(m.body_pos[2:, 0], lengths[:-1], rtol=1e-15)
    np.testing.assert_allclose(m.body_ipos[1:, 0], np.asarray(lengths) / 2, rtol=1e-15)
    assert m.opt.timestep == 0.001 and tuple(m.opt.gravity) == (0.0, -GRAVITY, 0.0)
    arm = PlanarArm(lengths)
    gen = torch.Generator().manual_seed(0)
    for q in (torch.rand(20, len(lengths), generator=gen, dtype=F64) * 2 - 1) * math.pi:
        np.testing.assert_allclose(plant.end_effector(q), arm.fk(q).numpy(), rtol=0, atol=1e-12)


@pytest.mark.parametrize("lengths,masses,armature", [([1.3, 0.7], [2.1, 0.9], 0.0), ([2.0, 0.5, 0.5], None, 1.0)])
def test_mass_matrix_and_gravity_of_mujoco_are_the_hand_derived_rod_arm(lengths, masses, armature):
    plant = MujocoPlant.planar(lengths, masses, 0.001, gravity=True, armature=armature)
    ms = rod_masses(lengths, masses)
    gen = np.random.default_rng(1)
    for q in gen.uniform(-math.pi, math.pi, size=(10, len(lengths))):
        np.testing.assert_allclose(plant.mass_matrix(q), _hand_mass_matrix(lengths, ms, q, armature), rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(plant.gravity(q).numpy(), _hand_gravity(lengths, ms, q), rtol=1e-10, atol=1e-10)


def test_a_torque_step_from_rest_gives_the_accelerations_m_inverse_tau():
    lengths = [2.0, 0.5, 0.5]
    plant = MujocoPlant.planar(lengths, None, 0.001, gravity=False)
    q = np.array([0.3, 1.2, 0.8])
    tau = np.array([1.5, -0.4, 0.2])
    plant.reset(q, np.zeros(3))
    q1, qd1 = plant.step(torch.from_numpy(tau))
    M_hand = _hand_mass_matrix(lengths, rod_masses(lengths), q)
    acc = np.linalg.solve(M_hand, tau)
    np.testing.assert_allclose(np.linalg.solve(plant.mass_matrix(q), tau), acc, rtol=1e-10)
    # semi-implicit Euler from rest: qd = dt qdd, q = q + dt qd
    np.testing.assert_allclose(qd1.numpy(), 0.001 * acc, rtol=1e-10, atol=1e-15)
    np.testing.assert_allclose(q1.numpy(), q + 0.001 * 0.001 * acc, rtol=1e-12, atol=1e-15)


def test_gravity_compensation_holds_the_arm_and_without_it_the_arm_falls():
    plant = MujocoPlant.planar([2.0, 0.5, 0.5], None, 0.002, gravity=True)
    arm = PlanarArm([2.0, 0.5, 0.5])
    zero = lambda t, q, qd, x: torch.zeros(3, dtype=F64)
    still = lambda t: torch.zeros(2, dtype=F64)
    held = simulate(arm, Compensated(zero, plant, "gravity"), HOME, still, 1.0, 0.002, plant=plant)
    assert held.reason is None and np.abs(held.q - HOME.numpy()).max() < 1e-9
    fell = simulate(arm, Compensated(zero, plant, "none"), HOME, still, 1.0, 0.002, plant=plant)
    assert np.abs(fell.q[-1] - HOME.numpy()).max() > 0.3
    assert fell.x[-1, 1] < fell.x[0, 1] - 0.3  # down is -x2


def test_a_blow_up_that_mujoco_resets_stops_the_run_as_non_finite(tmp_path, monkeypatch, capfd):
    monkeypatch.chdir(tmp_path)
    plant = MujocoPlant.planar([2.0, 0.5, 0.5], None, 0.001, gravity=False)
    arm = PlanarArm([2.0, 0.5, 0.5])
    kick = lambda t, q, qd, x: torch.full((3,), 1e13, dtype=F64)
    sim = simulate(arm, kick, HOME, lambda t: torch.zeros(2, dtype=F64), 1.0, 0.001, plant=plant)
    assert sim.reason == "non-finite"
    assert sim.t[-1] < 0.01
    assert np.isfinite(sim.q).all()
    # reported through the stop reason, not by MuJoCo's printer and log file
    assert not list(tmp_path.iterdir()) and "WARNING" not in capfd.readouterr().err


@pytest.mark.slow
def test_inertia_gain_scaling_multiplies_each_joints_output_by_its_start_inertia_and_is_the_identity_on_the_ideal_plant():
    lengths, masses = [2.0, 0.5, 0.5], [2.0, 0.5, 0.5]
    plant = MujocoPlant.planar(lengths, masses, 0.001, gravity=True, armature=1.0)
    u = torch.tensor([0.7, -1.1, 0.4], dtype=F64)
    law = lambda t, q, qd, x: u.clone()
    q_init, q = np.array([0.3, 1.2, 0.8]), torch.tensor([0.5, 0.9, -0.2], dtype=F64)
    comp = Compensated(law, plant, "gravity", "inertia")
    comp.reset(torch.from_numpy(q_init))
    D = np.diag(_hand_mass_matrix(lengths, masses, q_init, armature=1.0))  # M_jj at the start posture
    assert D[0] > 5.0 and D[2] < 1.1  # joint 1 drives the whole arm
    tau = comp(0.0, q, torch.zeros(3, dtype=F64), torch.zeros(2, dtype=F64)).numpy()
    np.testing.assert_allclose(tau, D * u.numpy() + _hand_gravity(lengths, masses, q.numpy()), rtol=1e-10)
    # computed torque already multiplies by the full M(q): the scaling does not apply
    ct = Compensated(law, plant, "computed_torque", "inertia")
    ct.reset(torch.from_numpy(q_init))
    np.testing.assert_allclose(ct(0.0, q, torch.zeros(3, dtype=F64), None).numpy(),
                               _hand_mass_matrix(lengths, masses, q.numpy(), 1.0) @ u.numpy() + _hand_gravity(lengths, masses, q.numpy()), rtol=1e-10)
    ideal = IdealPlant(3, 0.001)
    arm = PlanarArm(lengths)
    runs = {}
    for scaling in ("none", "inertia"):
        cfg = ControlConfig(dt=0.001, duration=0.3, hold=0.1, samples=8, gain_scaling=scaling)
        q_start, _ = initial_posture(arm, torch.tensor([2.0, 2.0], dtype=F64), HOME)
        ctls = make_controllers(arm, cfg, ik_fn=exact_inverse(arm, q_start))
        runs[scaling] = run_case(arm, CaseConfig("X2", [2.0, 2.0], [2.12, 2.12]), cfg, ctls, HOME, plant=ideal)
    for name in runs["none"].traces:
        assert np.array_equal(runs["none"].traces[name].q, runs["inertia"].traces[name].q), name
    with pytest.raises(ConfigError, match="eval.control.gain_scaling"):
        config_from_dict({"eval": {"control": {"gain_scaling": "mass"}}})


# ------------------------------------------------------------ E3 through MuJoCo
@pytest.mark.slow
def test_computed_torque_in_mujoco_reproduces_the_ideal_plant_run():
    arm = PlanarArm([2.0, 1.0, 0.5])
    case = CaseConfig("mid", [1.8, 1.0], [1.6, 1.3])
    cfg = ControlConfig(dt=0.005, duration=0.5, hold=0.25, samples=10, plant="mujoco", compensation="computed_torque")
    q_start, _ = initial_posture(arm, torch.tensor(case.start), HOME)
    ctls = make_controllers(arm, cfg, ik_fn=exact_inverse(arm, q_start))
    ideal = run_case(arm, case, cfg, ctls, HOME)
    plant = make_plant(arm, cfg, [3.0, 1.0, 0.4])
    assert plant.gravity_on
    real = run_case(arm, case, cfg, ctls, HOME, plant=plant)
    for name in ctls:
        np.testing.assert_allclose(real.traces[name].q, ideal.traces[name].q, rtol=0, atol=1e-9)
        assert real.metrics[name]["max_dev_m"] == pytest.approx(ideal.metrics[name]["max_dev_m"], abs=1e-9)
        # the motors carried M(q) u + g(q), not u
        assert np.nanmax(np.abs(real.traces[name].tau - ideal.traces[name].tau)) > 1.0


@pytest.mark.slow
def test_every_compensation_mode_is_the_ideal_plant_itself_on_the_ideal_plant():
    arm = PlanarArm([2.0, 0.5, 0.5])
    case = CaseConfig("X2", [2.0, 2.0], [2.12, 2.12])
    runs = {}
    for mode in ("none", "gravity", "computed_torque"):
        cfg = ControlConfig(dt=0.004, duration=0.4, hold=0.1, samples=8, compensation=mode, controllers=["rmrc", "dls"])
        runs[mode] = run_case(arm, case, cfg, make_controllers(arm, cfg), HOME)
    # an independent loop: semi-implicit Euler on q_ddot = tau with the bare laws
    cfg = ControlConfig(dt=0.004, duration=0.4, hold=0.1, controllers=["rmrc", "dls"])
    q_start = torch.tensor(runs["none"].path["q_start"], dtype=F64)
    path = runs["none"].traces["rmrc"].x_des
    for name, law in make_controllers(arm, cfg).items():
        law.reset(q_start.clone())
        q, qd, qs = q_start.clone(), torch.zeros(3, dtype=F64), [q_start.clone()]
        for k in range(len(path) - 1):
            tau = law(k * cfg.dt, q, qd, torch.from_numpy(path[k]))
            qd = qd + cfg.dt * tau
            q = q + cfg.dt * qd
            qs.append(q)
        for mode, res in runs.items():
            assert np.array_equal(res.traces[name].q, torch.stack(qs).numpy()), (name, mode)


def test_plant_keys_are_validated_with_the_key_named():
    with pytest.raises(ConfigError, match="eval.control.plant"):
        config_from_dict({"eval": {"control": {"plant": "bullet"}}})
    with pytest.raises(ConfigError, match="eval.control.gravity"):
        config_from_dict({"eval": {"control": {"plant": "ideal", "gravity": True}}})
    with pytest.raises(ConfigError, match="eval.control.compensation"):
        config_from_dict({"eval": {"control": {"compensation": "feedforward"}}})
    with pytest.raises(ConfigError, match="arm.masses"):
        config_from_dict({"arm": {"lengths": [2.0, 0.5, 0.5], "masses": [1.0, 1.0]}})
    with pytest.raises(ConfigError, match=r"arm.masses\[1\]"):
        config_from_dict({"arm": {"lengths": [2.0, 0.5, 0.5], "masses": [1.0, 0.0, 1.0]}})
    cfg = config_from_dict({"arm": {"lengths": [2.0, 0.5, 0.5], "masses": [1, 2, 3]}, "eval": {"control": {"plant": "mujoco", "gravity": False}}})
    plant = make_plant(PlanarArm(cfg.arm.lengths), eval_config(cfg).control, cfg.arm.masses)
    assert list(plant.model.body_mass[1:]) == [1.0, 2.0, 3.0] and not plant.gravity_on
    assert isinstance(make_plant(PlanarArm(cfg.arm.lengths), ControlConfig()), IdealPlant)


def test_masses_do_not_change_the_dataset_hash():
    from mnn_torch.data.build import data_hash

    base = {"arm": {"lengths": [2.0, 0.5, 0.5]}}
    heavy = {"arm": {"lengths": [2.0, 0.5, 0.5], "masses": [9.0, 9.0, 9.0]}}
    assert data_hash(config_from_dict(base)) == data_hash(config_from_dict(heavy))


def test_mjcf_rejects_a_mass_list_of_the_wrong_length():
    with pytest.raises(ValueError, match="one mass per link"):
        planar_arm_mjcf([1.0, 1.0], [1.0], 0.001, False)


@pytest.mark.slow
def test_mnn_eval_plant_mujoco_animate_writes_the_same_keys_the_plant_and_one_gif_per_case(tmp_path, monkeypatch):
    from PIL import Image
    from typer.testing import CliRunner

    from mnn_cli.main import app
    from mnn_torch.paper.animate import frame_indices
    from mnn_torch.data.build import build_datasets
    from mnn_torch.train.trainer import train

    monkeypatch.setenv("MNN_CACHE", str(tmp_path / "cache"))
    tiny = {
        "name": "singular-tiny",
        "arm": {"lengths": [2.0, 0.5, 0.5]},
        "data": {"region": {"angle_min_deg": 15.0, "angle_max_deg": 75.0, "margin": 0.002},
                 "train_points": 60, "test_points": 30, "sequence_length": 10, "z_range": [-0.05, 0.05]},
        "model": {"hidden": [6]},
        "train": {"max_iter": 5, "checkpoint_every": 5},
        "eval": {"line": None, "control": {"dt": 0.004, "duration": 0.3, "hold": 0.1}},
    }
    cfg = config_from_dict(tiny)
    tr, te, _ = build_datasets(cfg)
    train(cfg, tr, te, tmp_path / "run", make_plot=False)
    ckpt = str(tmp_path / "run" / "best.ckpt")
    runner = CliRunner()
    ideal = runner.invoke(app, ["eval", ckpt, "--json"])
    assert ideal.exit_code == 0, ideal.output
    real = runner.invoke(app, ["eval", ckpt, "--plant", "mujoco", "--animate", "--out", str(tmp_path / "ev"), "--json"])
    assert real.exit_code == 0, real.output
    a, b = json.loads(ideal.output), json.loads(real.output)
    assert a["plant"]["kind"] == "ideal" and b["plant"]["kind"] == "mujoco" and b["plant"]["gravity"] is True
    assert b["plant"]["masses"] == [2.0, 0.5, 0.5]
    for case in ("X1", "X2", "X3"):
        assert set(a["tracking"][case]) == set(b["tracking"][case])
        for name in ("rmrc", "neural", "dls", "pinv"):
            assert set(a["tracking"][case][name]) == set(b["tracking"][case][name])
    gifs = sorted(p.name for p in (tmp_path / "ev").glob("anim_*.gif"))
    assert gifs == ["anim_X1.gif", "anim_X2.gif", "anim_X3.gif"]
    steps = int(round((0.3 + 0.1) / 0.004)) + 1
    for g in gifs:
        with Image.open(tmp_path / "ev" / g) as im:
            assert im.n_frames == len(frame_indices(steps))
    assert all((tmp_path / "ev" / f"filmstrip_{c}.png").stat().st_size > 1000 for c in ("X1", "X2", "X3"))
    bad = runner.invoke(app, ["eval", ckpt, "--animate"])
    assert bad.exit_code == 2 and "--out" in bad.output
    bad = runner.invoke(app, ["eval", ckpt, "--plant", "bullet"])
    assert bad.exit_code == 2 and "eval.control.plant" in bad.output


# ------------------------------------------------------------ URDF arms
TRI_URDF = """<?xml version="1.0"?>
<robot name="tri">
  <link name="base"/>
  <link name="l1"><inertial><origin xyz="0.01 0 0.2" rpy="0 0 0"/><mass value="2.0"/>
    <inertia ixx="0.03" ixy="0" ixz="0" iyy="0.031" iyz="0" izz="0.004"/></inertial></link>
  <link name="l2"><inertial><origin xyz="0 0.02 0.15" rpy="0.1 0 0"/><mass value="1.2"/>
    <inertia ixx="0.012" ixy="0" ixz="0" iyy="0.011" iyz="0" izz="0.002"/></inertial></link>
  <link name="l3"><inertial><origin xyz="0.03 0 0.1" rpy="0 0 0"/><mass value="0.6"/>
    <inertia ixx="0.004" ixy="0" ixz="0" iyy="0.005" iyz="0" izz="0.001"/></inertial></link>
  <link name="tip"/>
  <joint name="j1" type="revolute"><parent link="base"/><child link="l1"/><origin xyz="0 0 0.1" rpy="0 0 0"/>
    <axis xyz="0 0 1"/><limit lower="-3" upper="3" effort="100" velocity="10"/></joint>
  <joint name="j2" type="revolute"><parent link="l1"/><child link="l2"/><origin xyz="0 0 0.4" rpy="0.3 0 0"/>
    <axis xyz="0 1 0"/><limit lower="-3" upper="3" effort="100" velocity="10"/></joint>
  <joint name="j3" type="revolute"><parent link="l2"/><child link="l3"/><origin xyz="0.05 0 0.35" rpy="0 0.2 0.1"/>
    <axis xyz="1 0 0"/><limit lower="-3" upper="3" effort="100" velocity="10"/></joint>
  <joint name="tip_joint" type="fixed"><parent link="l3"/><child link="tip"/><origin xyz="0.1 0.02 0.3" rpy="0 0 0"/></joint>
</robot>
"""


def test_a_urdf_arm_in_mujoco_has_pinocchios_kinematics_mass_matrix_and_gravity(tmp_path):
    import pinocchio as pin

    path = tmp_path / "tri.urdf"
    path.write_text(TRI_URDF)
    plant = MujocoPlant.from_urdf(path, "tip", 0.001, gravity=True, armature=0.1)
    assert plant.n == 3 and plant.model.nu == 3 and plant.gravity_on and not plant.planar
    model = pin.buildModelFromUrdf(str(path))
    data = model.createData()
    tip = model.getFrameId("tip")
    for q in np.random.default_rng(0).uniform(-2.5, 2.5, size=(10, 3)):
        pin.framesForwardKinematics(model, data, q)
        M = pin.crba(model, data, q)
        M = np.triu(M) + np.triu(M, 1).T  # crba fills the upper triangle
        np.testing.assert_allclose(plant.end_effector(q), data.oMf[tip].translation, rtol=0, atol=1e-12)
        np.testing.assert_allclose(plant.mass_matrix(q), M + 0.1 * np.eye(3), rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(plant.gravity(q).numpy(), pin.computeGeneralizedGravity(model, data, q), rtol=1e-10, atol=1e-12)


def test_a_urdf_link_that_moves_without_an_inertial_is_one_error_naming_it(tmp_path):
    import re

    path = tmp_path / "bad.urdf"
    path.write_text(re.sub(r'<link name="l2"><inertial>.*?</inertial></link>', '<link name="l2"/>', TRI_URDF, flags=re.S))
    with pytest.raises(ValueError, match="link 'l2' moves"):
        MujocoPlant.from_urdf(path, "tip", 0.001, gravity=True)
    with pytest.raises(ValueError, match="no link 'hand'"):
        MujocoPlant.from_urdf(tmp_path / "bad.urdf", "hand", 0.001, gravity=True)


def test_plant_overrides_need_an_e3_section_and_are_validated():
    from mnn_torch.config import Config
    from mnn_torch.paper.evaluate import _with_control_overrides

    with pytest.raises(ConfigError, match="no eval.control"):
        _with_control_overrides(Config(), "mujoco", None)
    cfg = config_from_dict({"eval": {"control": {}}})
    assert _with_control_overrides(cfg, None, None) is cfg
    over = _with_control_overrides(cfg, "mujoco", "none")
    assert (eval_config(over).control.plant, eval_config(over).control.compensation) == ("mujoco", "none")
    assert eval_config(cfg).control.plant == "ideal"  # the checkpoint's config is left alone
    with pytest.raises(ConfigError, match="eval.control.compensation"):
        _with_control_overrides(cfg, None, "feedforward")


def test_the_panda_urdf_in_mujoco_has_the_serial_chains_kinematics_and_pinocchios_mass_matrix():
    import pinocchio as pin

    from mnn_torch.kinematics.chain import SerialChain
    from mnn_torch.kinematics.urdf import panda_urdf_path

    path = panda_urdf_path()
    plant = MujocoPlant.from_urdf(path, "panda_link8", 0.001, gravity=True)
    chain = SerialChain(path, "panda_link8")
    assert plant.n == chain.n == 7
    model = pin.buildModelFromUrdf(str(path))
    data = model.createData()
    lo, hi = chain.joint_limits()
    for q in np.random.default_rng(2).uniform(lo.numpy(), hi.numpy(), size=(10, 7)):
        np.testing.assert_allclose(plant.end_effector(q), chain.fk(torch.from_numpy(q)).numpy(), rtol=0, atol=1e-12)
        M = pin.crba(model, data, q)
        np.testing.assert_allclose(plant.mass_matrix(q), np.triu(M) + np.triu(M, 1).T, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(plant.gravity(q).numpy(), pin.computeGeneralizedGravity(model, data, q), rtol=1e-9, atol=1e-10)
