"""Spatial (URDF) arms through every consumer: config keys, box datasets,
the generic solver, evaluation, `mnn solve` with quaternion targets and
export, on the tiny preset configs/debug-spatial.yaml (Panda, pose task).

Independent references: pinocchio's forward kinematics of the returned q,
scipy's Rotation for the quaternion conversions, and the box/cone geometry
recomputed from the stored task codes.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
import torch
from scipy.spatial.transform import Rotation

from mnn_torch.config import ConfigError, config_from_dict, config_to_dict, load_config
from mnn_torch.data.build import build_datasets, build_split
from mnn_torch.data.store import load_dataset
from mnn_torch.export import EXTENSIONS
from mnn_torch.kinematics.arms import make_arm
from mnn_torch.kinematics.rotations import code_rotation, pose_code, quat_to_rotation, rotation_angle, rotation_to_quat
from mnn_torch.kinematics.chain import SerialChain
from mnn_torch.kinematics.urdf import panda_urdf_path
from mnn_torch.solve.newton import solve_extended
from cli_call import call

ROOT = Path(__file__).resolve().parents[1]
DEBUG = ROOT / "configs" / "debug-spatial.yaml"
F64 = torch.float64
HOME = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]


pytestmark = pytest.mark.usefixtures("mnn_cache")




def _pin_pose(q: np.ndarray):
    """Flange position and rotation by pinocchio, one posture at a time."""
    model = pin.buildModelFromUrdf(str(panda_urdf_path()))
    data = model.createData()
    fid = model.getFrameId("panda_link8")
    ps, Rs = [], []
    for row in q:
        pin.forwardKinematics(model, data, np.asarray(row, dtype=np.float64))
        pin.updateFramePlacements(model, data)
        ps.append(data.oMf[fid].translation.copy())
        Rs.append(data.oMf[fid].rotation.copy())
    return np.array(ps), np.array(Rs)


def _angle(Ra: np.ndarray, Rb: np.ndarray) -> np.ndarray:
    return np.linalg.norm(Rotation.from_matrix(np.swapaxes(Ra, -1, -2) @ Rb).as_rotvec(), axis=-1)


@pytest.fixture(scope="module")
def cfg():
    return load_config(DEBUG)


@pytest.fixture(scope="module")
def sets(cfg, tmp_path_factory):
    return build_datasets(cfg, cache_dir=tmp_path_factory.mktemp("c"), use_cache=False)[:2]


# ------------------------------------------------------------------ config
def test_urdf_and_lengths_are_mutually_exclusive_and_named():
    with pytest.raises(ConfigError, match=r"arm\.lengths, arm\.urdf"):
        config_from_dict({"arm": {"lengths": [1, 1, 1], "urdf": str(panda_urdf_path()), "tip_link": "panda_link8"}})


@pytest.mark.parametrize(
    "arm, region, key",
    [
        ({"task": "pose"}, {"kind": "box", "half_size": [0.1, 0.1, 0.1]}, "data.region.max_angle_deg"),
        ({"task": "position"}, {"kind": "box", "half_size": [0.1, 0.1, 0.1], "max_angle_deg": 10}, "data.region.max_angle_deg"),
        ({"task": "position"}, {"kind": "sector"}, "data.region.kind"),
        ({"task": "position"}, {"kind": "box"}, "data.region.half_size"),
        ({"task": "position"}, {"kind": "box", "half_size": [0.1, 0.1]}, "data.region.half_size"),
        ({"task": "orientation"}, {"kind": "box", "half_size": [0.1, 0.1, 0.1]}, "arm.task"),
        ({"task": "position", "tip_link": "nope"}, {"kind": "box", "half_size": [0.1, 0.1, 0.1]}, "arm.urdf"),
        ({"task": "position", "weights": [1.0, 2.0]}, {"kind": "box", "half_size": [0.1, 0.1, 0.1]}, "arm.weights"),
    ],
)
def test_bad_spatial_keys_are_errors_naming_the_key(arm, region, key):
    d = {"arm": {"urdf": str(panda_urdf_path()), "tip_link": "panda_link8", **arm},
         "data": {"region": region, "paths": "random"}, "eval": {"line": None}}
    with pytest.raises(ConfigError) as e:
        config_from_dict(d)
    assert str(e.value).startswith(key), str(e.value)


def test_planar_keys_are_refused_for_spatial_use_and_vice_versa():
    with pytest.raises(ConfigError, match=r"^arm\.task"):
        config_from_dict({"arm": {"task": "pose"}})
    with pytest.raises(ConfigError, match=r"^data\.region\.kind"):
        config_from_dict({"data": {"region": {"kind": "box", "half_size": [1, 1, 1]}}})


def test_relative_urdf_is_resolved_against_the_config_folder(tmp_path):
    sub = tmp_path / "robot"
    sub.mkdir()
    (sub / "arm.urdf").write_bytes(panda_urdf_path().read_bytes())
    (tmp_path / "c.yaml").write_text(
        "arm: {urdf: robot/arm.urdf, tip_link: panda_link8}\n"
        "data: {region: {kind: box, half_size: [0.1, 0.1, 0.1]}, paths: random}\n"
    )
    cfg = load_config(tmp_path / "c.yaml")
    assert Path(cfg.arm.urdf) == (sub / "arm.urdf").resolve() and cfg.arm.lengths is None
    assert make_arm(cfg.arm).n == 7


# --------------------------------------------------------------- datasets
def test_spatial_build_is_deterministic_and_seed_dependent(cfg, sets, tmp_path):
    again = build_split(cfg, "train")
    train = sets[0]
    for k in ("inputs", "targets", "q0", "sequence"):
        assert np.array_equal(getattr(again, k), getattr(train, k)), k
    other = build_split(config_from_dict({**config_to_dict(cfg), "data": {**config_to_dict(cfg)["data"], "seed": 1}}), "train")
    assert not np.array_equal(other.inputs[:5], train.inputs[:5])


def test_spatial_points_lie_in_the_box_and_the_cone_and_solve_the_extended_model(cfg, sets):
    arm = make_arm(cfg.arm)
    home = torch.tensor(HOME, dtype=F64)
    p_home, R_home = _pin_pose(np.array([HOME]))
    for ds in sets:
        x = ds.inputs[:, :9]
        assert (np.abs(x[:, :3] - p_home[0]) <= 0.1 + 1e-12).all()
        R = code_rotation(torch.as_tensor(x)).numpy()
        assert (np.degrees(_angle(R_home[0][None], R)) <= 15 + 1e-9).all()
        # pinocchio FK of the stored q is the stored target; g(q; home) = z
        p, Rq = _pin_pose(ds.targets)
        assert np.abs(p - x[:, :3]).max() <= 1e-9 and _angle(R, Rq).max() <= 1e-9
        g = arm.constraint(torch.as_tensor(ds.targets), home.expand(len(ds), 7)).numpy()
        assert np.abs(g - ds.inputs[:, 9:]).max() <= 1e-9
        assert arm.within_limits(torch.as_tensor(ds.targets)).all()
        c = ds.meta["counts"]
        assert c["kept"] == len(ds) and c["requested"] == c["kept"] + c["dropped_not_converged"] + c["dropped_joint_limits"] + c["dropped_branch_jump"]
    assert sets[0].meta["arm"] == arm.to_dict() and sets[0].meta["x_dim"] == 9


class _NarrowChain(SerialChain):
    """The Panda with joint 1 limited to +-0.02 rad."""

    def joint_limits(self, dtype=torch.float64, device="cpu"):
        lo, hi = super().joint_limits(dtype, device)
        lo, hi = lo.clone(), hi.clone()
        lo[0], hi[0] = -0.02, 0.02
        return lo, hi


def test_points_beyond_a_joint_limit_are_dropped_and_counted(cfg):
    narrow = _NarrowChain(panda_urdf_path(), "panda_link8", task="pose")
    ds = build_split(cfg, "train", arm=narrow)
    c = ds.meta["counts"]
    assert c["dropped_joint_limits"] > 0 and c["kept"] == len(ds) > 0
    assert c["requested"] == c["kept"] + c["dropped_not_converged"] + c["dropped_joint_limits"] + c["dropped_branch_jump"]
    assert (np.abs(ds.targets[:, 0]) <= 0.02 + 1e-15).all()


# ----------------------------------------------------------------- solver
def test_pose_solve_converges_to_the_target_by_pinocchio():
    arm = SerialChain(panda_urdf_path(), "panda_link8", task="pose")
    gen = torch.Generator().manual_seed(3)
    home = torch.tensor(HOME, dtype=F64)
    q_true = home + 0.3 * (torch.rand(64, 7, generator=gen, dtype=F64) - 0.5)
    x = arm.fk(q_true)
    sol = solve_extended(arm, x, home, q0=home, tol=1e-12)
    assert sol.converged.all() and sol.within_limits.all()
    p, R = _pin_pose(sol.q.numpy())
    Rd = code_rotation(x).numpy()
    assert np.abs(p - x[:, :3].numpy()).max() <= 1e-9 and _angle(Rd, R).max() <= 1e-9
    g = arm.constraint(sol.q, home.expand(64, 7))
    assert g.abs().max() <= 1e-10


def test_target_beyond_a_joint_limit_is_not_converged_and_stays_inside_finite():
    narrow = _NarrowChain(panda_urdf_path(), "panda_link8", task="position")
    home = torch.tensor(HOME, dtype=F64)
    q_far = home.clone()
    q_far[0] = 0.5  # the tip swings sideways: the solution needs joint 1 > 0.02
    x = narrow.fk(q_far)[None]
    sol = solve_extended(narrow, x, home, q0=home)
    assert not sol.converged.any() and sol.at_limit.all() and sol.within_limits.all()
    assert torch.isfinite(sol.q).all() and torch.isfinite(sol.residual).all()


def test_query_status_of_a_target_beyond_a_limit_is_the_explicit_z_zero_check(monkeypatch):
    """With z = 0 the query skips its z = 0 re-solve (the cold retry was that solve): the
    statuses equal those of the explicit check, and one solve fewer runs; a target whose
    optimum no solve reaches gets the pose alone (pose_near from the network's answer) where
    that is reached inside the limits, z_not_attained."""
    from mnn_torch.solve.pose import pose_near

    import mnn_torch.runtime.query as nik

    narrow = _NarrowChain(panda_urdf_path(), "panda_link8", task="position")
    home = torch.tensor(HOME, dtype=F64)
    q_far, q_near = home.clone(), home.clone()
    q_far[0], q_near[0] = 0.5, 0.01  # beyond joint 1's 0.02 limit, and inside it
    x = narrow.fk(torch.stack([q_far, q_near, q_far]))
    z = torch.tensor([[0.0] * 4, [0.0] * 4, [0.05, 0.0, 0.0, 0.0]], dtype=F64)

    class Echo(torch.nn.Module):  # a "network" answering home for every target
        def forward(self, u):
            return home.expand(*u.shape[:-1], 7), ()

    solves = []
    real = nik.solve_extended
    monkeypatch.setattr(nik, "solve_extended", lambda *a, **k: solves.append(a[1].shape[0]) or real(*a, **k))
    res = nik.query(Echo(), narrow, x, z=z, q0=home, refine=True)
    want = []
    for i in range(3):
        if bool(res.reachable[i]):
            want.append("reachable")
            continue
        zero = real(narrow, x[i:i + 1], home, q0=home, z=torch.zeros(1, 4, dtype=F64))
        pose = pose_near(narrow, x[i:i + 1], home[None], 1e-10)[1]
        want.append("z_not_attained" if bool(zero.converged[0]) or bool(pose[0]) else "not_converged")
    assert [nik.STATUS[int(v)] for v in res.status] == want
    assert want[0] == "z_not_attained" and want[1] == "reachable"
    # the optimum lies beyond joint 1's limit; the other joints make up the position inside the limits
    lo, hi = narrow.joint_limits()
    reached = narrow.fk(res.q[0:1])[0]
    assert float((reached - x[0]).norm()) <= 1e-10 and bool(((res.q[0] >= lo) & (res.q[0] <= hi)).all())
    assert float(res.position_error[0]) <= 1e-10 and float(res.z_error[0]) > 1e-6
    assert solves == [3, 2, 1]  # the refinement, the cold retry of both failures, the z = 0 check of the z != 0 one


def test_quaternion_conversions_match_scipy():
    rng = np.random.default_rng(0)
    R = Rotation.random(50, random_state=1)
    qxyzw = R.as_quat()
    qwxyz = np.concatenate([qxyzw[:, 3:], qxyzw[:, :3]], 1) * rng.choice([-1.0, 1.0], (50, 1))
    Rm = quat_to_rotation(torch.as_tensor(qwxyz)).numpy()
    assert np.abs(Rm - R.as_matrix()).max() <= 1e-14
    back = rotation_to_quat(torch.as_tensor(R.as_matrix())).numpy()
    assert np.abs(np.abs((back * qwxyz).sum(1)) - 1).max() <= 1e-14 and (back[:, 0] >= 0).all()
    code = pose_code(torch.zeros(50, 3, dtype=F64), torch.as_tensor(R.as_matrix()))
    assert rotation_angle(code_rotation(code), torch.as_tensor(R.as_matrix())).max() <= 1e-7


# ---------------------------------------------------------- CLI end to end
@pytest.mark.slow
def test_cli_end_to_end_on_the_tiny_spatial_preset(tmp_path, sets):
    data = tmp_path / "data"
    code, out, err = call(["dataset", "build", DEBUG, "--out", data, "--json"])
    assert code == 0, err
    assert json.loads(out)["train"]["kept"] == len(sets[0])
    run = tmp_path / "run"
    code, out, err = call(["train", DEBUG, "--out", run, "--json"])
    assert code == 0, err
    code, out, err = call(["eval", run / "best.ckpt", "--data", data, "--json"])
    assert code == 0, err
    rep = json.loads(out)
    for key in ("sse", "sset", "position_error_m", "orientation_error_deg", "joint_limit_violations", "z_error"):
        assert key in rep, key
    # the tracking across the workspace is for seeded networks: a box network skips it
    assert rep["skipped"] == ["track"] and set(rep["tracking"]) == {"circle"} and rep["task"] == "pose"
    # errors of an untrained-ish net: finite, below the box / cone size
    assert 0 < rep["position_error_m"]["median"] < 0.5 and 0 < rep["orientation_error_deg"]["median"] < 90
    # the reported position error is |p_d - p(q_hat)| by pinocchio
    test = load_dataset(data / "test.npz")

    # solve: the test targets as (x, y, z, qw, qx, qy, qz, z_1), one far away
    x = test.inputs[:, :9]
    quat = rotation_to_quat(code_rotation(torch.as_tensor(x))).numpy()
    rows = np.concatenate([x[:, :3], quat, test.inputs[:, 9:]], 1)
    rows = np.concatenate([rows, [[3.0, 3.0, 3.0, 1.0, 0.0, 0.0, 0.0, 0.0]]], 0)
    np.savetxt(tmp_path / "t.csv", rows, delimiter=",")
    code, out, err = call(["solve", run / "best.ckpt", "--input", tmp_path / "t.csv", "--output", tmp_path / "q.npz",
                           "--refine", "--json"])
    assert code == 0, err
    res = np.load(tmp_path / "q.npz")
    assert set(res.files) >= {"q", "q0", "residual", "reachable", "iterations"}
    assert np.isfinite(res["q"]).all() and np.isfinite(res["residual"]).all()
    assert res["reachable"][:-1].all() and not res["reachable"][-1]
    assert res["residual"][:-1].max() <= 1e-10
    q = res["q"][:-1]
    p, R = _pin_pose(q)
    assert np.abs(p - x[:, :3]).max() <= 1e-9 and _angle(code_rotation(torch.as_tensor(x)).numpy(), R).max() <= 1e-9
    arm = make_arm(load_config(DEBUG).arm)
    assert arm.within_limits(torch.as_tensor(q)).all()
    g = arm.constraint(torch.as_tensor(q), torch.tensor(HOME, dtype=F64).expand(len(q), 7)).numpy()
    assert np.abs(g - test.inputs[:, 9:]).max() <= 1e-10

    # one target on the command line, and a bad quaternion
    code, out, err = call(["solve", run / "best.ckpt", "--p", *rows[0, :3], "--quat", *rows[0, 3:7], "--z", rows[0, 7],
                           "--refine", "--json"])
    assert code == 0, err
    assert json.loads(out)["reachable"] and json.loads(out)["residual"] <= 1e-10
    code, out, err = call(["solve", run / "best.ckpt", "--p", 0.3, 0.0, 0.5, "--quat", 2.0, 0.0, 0.0, 0.0])
    assert code == 2 and "unit norm" in err and len(err.splitlines()) == 1
    code, out, err = call(["solve", run / "best.ckpt", "--x", 0.3, 0.0])
    assert code == 2 and "--p X Y Z" in err

    # export: the step's input is x_dim + r = 10 wide
    for fmt in ("numpy", "onnx"):
        code, out, err = call(["export", run / "best.ckpt", "--format", fmt, "--out", tmp_path / ("m" + EXTENSIONS[fmt][0]), "--json"])
        assert code == 0, err
        info = json.loads(out)
        assert info["shapes"]["u"] == ["B", 10] and info["shapes"]["y"] == ["B", 7]
