"""Evaluation: point metrics on hand-made predictions, E2 line
tracking with an exact inverse, the eval report's schema and plots, and the
library's report (mnn_torch.evaluate) as the part of the lab's that is not an experiment."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from mnn_torch.paper.config import config_from_dict, eval_config, load_config
from mnn_torch.data.build import build_datasets
from mnn_torch.data.regions import default_home
from mnn_torch.evaluate import evaluate_checkpoint as library_evaluation, point_metrics
from mnn_torch.paper.evaluate import SECTIONS, evaluate_checkpoint, line_tracking
from mnn_torch.kinematics.planar import PlanarArm
from mnn_torch.solve.newton import solve_sequences
from mnn_torch.train.trainer import train

import reference_numpy as ref
from conftest import DEBUG, cache_dir

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
CONTROL_KEYS = ("max_dev_m", "rms_dev_m", "final_error_m", "max_joint_speed", "unstable")


pytestmark = pytest.mark.usefixtures("mnn_cache")


@pytest.fixture(scope="module")
def debug_sets(tmp_path_factory):
    cfg = load_config(DEBUG)
    tr, te, _ = build_datasets(cfg, cache_dir=cache_dir(tmp_path_factory))
    return cfg, tr, te


def fk_numpy(lengths, q):
    """Independent forward kinematics (paper eq. 7): (K, n) -> (K, 2)."""
    th = np.cumsum(q, axis=-1)
    l = np.asarray(lengths)
    return np.stack([(l * np.cos(th)).sum(-1), (l * np.sin(th)).sum(-1)], -1)


# ------------------------------------------------------------ point metrics
def test_perfect_inverse_has_zero_sse_and_zero_position_error(debug_sets):
    cfg, tr, _ = debug_sets
    arm = PlanarArm(cfg.arm.lengths)
    m = point_metrics(arm, tr.inputs, tr.targets, tr.q0, tr.targets.copy())
    assert m["points"] == len(tr) == 60
    assert m["sse"] == 0.0 and m["joint_rms_rad"] == 0.0 and m["joint_max_rad"] == 0.0
    # the targets were solved to 1e-10: the position error is zero to that tolerance
    assert m["position_error_m"]["max"] < 1e-9
    # |g(q_hat; q0)| of the exact solution is the commanded |z| of each point
    assert m["abs_z"]["max"] == pytest.approx(np.abs(tr.inputs[:, 2]).max(), abs=1e-9)
    assert m["abs_z"]["median"] == pytest.approx(np.median(np.abs(tr.inputs[:, 2])), abs=1e-9)
    # ... so the constraint error against the commanded z is zero
    assert np.abs(tr.inputs[:, 2]).max() > 1e-3
    assert m["z_error"]["max"] < 1e-9


@pytest.mark.parametrize("joint, delta", [(0, 0.01), (1, -0.05), (2, 0.2)])
def test_joint_offset_gives_k_delta_squared_over_2n_and_the_fk_displacement(debug_sets, joint, delta):
    cfg, tr, _ = debug_sets
    arm = PlanarArm(cfg.arm.lengths)
    K, n = tr.targets.shape
    q_hat = tr.targets.copy()
    q_hat[:, joint] += delta
    m = point_metrics(arm, tr.inputs, tr.targets, tr.q0, q_hat)
    assert m["sse"] == pytest.approx(K * delta**2 / (2 * n), rel=1e-12)
    assert m["joint_rms_rad"] == pytest.approx(abs(delta) / np.sqrt(n), rel=1e-12)
    assert m["joint_max_rad"] == pytest.approx(abs(delta), rel=1e-12)
    shift = np.linalg.norm(fk_numpy(cfg.arm.lengths, q_hat) - fk_numpy(cfg.arm.lengths, tr.targets), axis=1)
    assert shift.min() > 0
    pe = m["position_error_m"]
    assert pe["median"] == pytest.approx(np.median(shift), abs=1e-9)
    assert pe["p95"] == pytest.approx(np.percentile(shift, 95), abs=1e-9)
    assert pe["max"] == pytest.approx(shift.max(), abs=1e-9)


# ------------------------------------------------------------ line tracking
class ExactInverse(torch.nn.Module):
    """Stands in for the network: the constrained IK solution (z = 0) along the
    queried path, q0 = the previous solution (home first), like the MNN's
    memory carried along the path."""

    def __init__(self, arm, home, offset=0.0):
        super().__init__()
        self.arm, self.home, self.offset = arm, torch.as_tensor(home, dtype=torch.float64), offset
        self.dummy = torch.nn.Parameter(torch.zeros(1, dtype=torch.float64))

    def forward(self, u):
        x, z = u[..., :2], u[..., 2:]
        sol = solve_sequences(self.arm, x.double(), z.double(), self.home, q0_mode="previous", tol=1e-12)
        assert sol.converged_mask.all()
        return sol.q + self.offset, None


def test_line_tracking_with_an_exact_inverse_has_no_error_and_no_z(debug_sets):
    cfg, _, _ = debug_sets
    arm = PlanarArm(cfg.arm.lengths)
    home = default_home(arm.n)
    res = line_tracking(ExactInverse(arm, home), cfg, home, "previous")
    m = res["metrics"]
    assert m["samples"] == eval_config(cfg).line.samples == res["x_d"].shape[0]
    assert m["max_error_m"] < 1e-9 and m["rms_error_m"] < 1e-9 and m["final_error_m"] < 1e-9
    assert m["max_abs_z"] < 1e-9
    np.testing.assert_allclose(res["x_d"][0], eval_config(cfg).line.start, atol=1e-15)
    np.testing.assert_allclose(res["x_d"][-1], eval_config(cfg).line.end, atol=1e-15)


def test_line_tracking_error_is_the_fk_displacement_of_a_wrong_inverse(debug_sets):
    cfg, _, _ = debug_sets
    arm = PlanarArm(cfg.arm.lengths)
    home = default_home(arm.n)
    res = line_tracking(ExactInverse(arm, home, offset=0.02), cfg, home, "previous")
    want = np.linalg.norm(res["x_d"] - fk_numpy(cfg.arm.lengths, res["q"]), axis=1)
    assert res["metrics"]["max_error_m"] == pytest.approx(want.max(), abs=1e-12)
    assert res["metrics"]["rms_error_m"] == pytest.approx(np.sqrt((want**2).mean()), abs=1e-12)
    assert res["metrics"]["max_error_m"] > 1e-3


# --------------------------------------------------------------- reports
@pytest.fixture(scope="module")
def debug_run(tmp_path_factory, debug_sets):
    cfg, tr, te = debug_sets
    out = tmp_path_factory.mktemp("eval-run")
    res = train(cfg, tr, te, out, make_plot=False)
    return out, res.summary


@pytest.mark.slow
def test_eval_report_has_the_documented_schema_and_writes_its_plots(tmp_path, debug_run):
    run_dir, summary = debug_run
    rep = evaluate_checkpoint(run_dir / "best.ckpt", out_dir=tmp_path)
    for key in ("sse", "sset", "n_train", "n_test", "position_error_m", "tracking"):
        assert key in rep, key
    assert set(rep["position_error_m"]) >= {"median", "p95", "max"}
    assert set(rep["tracking"]["line"]["neural"]) >= {"max_error_m", "rms_error_m", "max_abs_z"}
    assert rep["n_train"] == summary["n_train"] == 60 and rep["n_test"] == summary["n_test"]
    # Table 1 from the checkpoint alone equals what training reported
    assert rep["sse"] == pytest.approx(summary["sse"], rel=1e-12)
    assert rep["sset"] == pytest.approx(summary["sset"], rel=1e-12)
    on_disk = json.loads((tmp_path / "eval.json").read_text())
    assert on_disk == json.loads(json.dumps(rep))
    assert {Path(p).name for p in rep["plots"]} == {"fig5_tracking.png", "fig5_postures.png", "fig_error_map.png"}
    for p in rep["plots"]:
        data = Path(p).read_bytes()
        assert data.startswith(PNG_MAGIC) and len(data) > 1000


SINGULAR_TINY = {
    "name": "singular-tiny",
    "arm": {"lengths": [2.0, 0.5, 0.5]},
    "data": {
        "region": {"angle_min_deg": 15.0, "angle_max_deg": 75.0, "margin": 0.002},
        "train_points": 60, "test_points": 30, "sequence_length": 10, "z_range": [-0.05, 0.05],
    },
    "model": {"hidden": [6]},
    "train": {"max_iter": 5, "checkpoint_every": 5},
    "eval": {"line": None, "control": {"dt": 0.004, "duration": 0.3, "hold": 0.1}},
}


@pytest.mark.slow
def test_control_report_has_every_case_and_controller_with_their_metrics_and_plots(tmp_path):
    cfg = config_from_dict(SINGULAR_TINY)
    tr, te, _ = build_datasets(cfg)
    train(cfg, tr, te, tmp_path / "run", make_plot=False)
    rep = evaluate_checkpoint(tmp_path / "run" / "best.ckpt", out_dir=tmp_path / "eval")
    assert "line" not in rep["tracking"]
    assert set(rep["tracking"]) == {"X1", "X2", "X3"}
    for case in ("X1", "X2", "X3"):
        res = rep["tracking"][case]
        for ctl in ("rmrc", "neural", "dls", "pinv"):
            m = res[ctl]
            for key in CONTROL_KEYS:
                assert key in m, (case, ctl, key)
            assert isinstance(m["unstable"], bool)
    # RMRC's figures against an independent run: the plant, eq. (11) with a
    # finite-difference J_F and the deviation, all in plain numpy
    arm, c = PlanarArm.from_config(cfg.arm), eval_config(cfg).control
    compared = []
    for case in c.cases:
        m = rep["tracking"][case.name]["rmrc"]
        if m["unstable"]:
            assert case.name == "X3"  # the target leaves the workspace
            continue
        xs = ref.simulate_rmrc(arm.lengths, arm.weights, rep["tracking"][case.name]["path"]["q_start"],
                               case.start, case.end, c.duration, c.hold, c.dt, c.kp, c.kv)
        dev = ref.segment_distance(xs, case.start, case.end)
        assert m["max_dev_m"] == pytest.approx(dev.max(), rel=1e-5, abs=1e-10)
        assert m["rms_dev_m"] == pytest.approx(np.sqrt(np.mean(dev**2)), rel=1e-5, abs=1e-10)
        assert m["final_error_m"] == pytest.approx(np.linalg.norm(xs[-1] - np.asarray(case.end)), rel=1e-5, abs=1e-10)
        compared.append(case.name)
    assert compared[:2] == ["X1", "X2"]
    names = {Path(p).name for p in rep["plots"]}
    assert names == {"fig_X1.png", "fig_X2.png", "fig_X3.png", "fig_error_map.png"}
    for p in rep["plots"]:
        assert Path(p).read_bytes().startswith(PNG_MAGIC) and Path(p).stat().st_size > 1000


# ------------------------------- readings end to end, checked independently
def _sse_numpy(q, target):
    return 0.5 * float(((q - target) ** 2).sum()) / q.shape[1]


@pytest.mark.slow
def test_carry_state_trains_and_evaluates_the_sets_as_one_long_sequence(tmp_path):
    """model.carry_state: true keeps the memory across sequences; eval's SSE
    is the numpy network run over the whole set as one sequence."""
    from mnn_torch.checkpoint import load_model

    cfg = load_config(DEBUG, ["model.carry_state=true", "train.max_iter=8", "model.memory_delay=0"])
    tr, te, _ = build_datasets(cfg)
    res = train(cfg, tr, te, tmp_path / "run", make_plot=False)
    rep = evaluate_checkpoint(tmp_path / "run" / "last.ckpt", control=False)
    model, _, _ = load_model(tmp_path / "run" / "last.ckpt")
    params = ref.mnn_params(model)
    for ds, key in ((tr, "sse"), (te, "sset")):
        whole = ref.mnn_forward(ds.inputs[:, None, :], params, delay=0)[:, 0]
        assert rep[key] == pytest.approx(_sse_numpy(whole, ds.targets), rel=1e-10)
        assert res.summary[key] == pytest.approx(rep[key], rel=1e-10)
        # and that is not what the per-sequence reading gives
        per_seq = np.concatenate([ref.mnn_forward(ds.inputs[s, None, :], params, delay=0)[:, 0] for s in ds.sequence_slices()])
        assert abs(_sse_numpy(per_seq, ds.targets) - rep[key]) > 1e-6 * rep[key]


@pytest.mark.slow
def test_q0_previous_end_to_end_targets_training_and_eval_use_the_previous_posture(tmp_path):
    """data.q0_mode: previous: the set's q0 is the previous target of the same
    path (home at a path start) and each target solves F(q; q0) = (x, z);
    eval's line figures use the network's previous answer as q0 (numpy)."""
    from mnn_torch.checkpoint import load_model

    cfg = load_config(DEBUG, ["data.q0_mode=previous", "train.max_iter=5", "model.memory_delay=0"])
    tr, te, _ = build_datasets(cfg)
    arm = PlanarArm.from_config(cfg.arm)
    home = np.array(tr.meta["home"])
    for ds in (tr, te):
        for s in ds.sequence_slices():
            np.testing.assert_array_equal(ds.q0[s][0], home)
            np.testing.assert_array_equal(ds.q0[s][1:], ds.targets[s][:-1])
        for k in range(0, len(ds), 7):
            F = ref.extended(arm.lengths, arm.weights, ds.targets[k], ds.q0[k])
            np.testing.assert_allclose(F, ds.inputs[k], atol=1e-9)
    train(cfg, tr, te, tmp_path / "run", make_plot=False)
    rep = evaluate_checkpoint(tmp_path / "run" / "last.ckpt", control=False)
    assert rep["q0_mode"] == "previous"
    model, _, _ = load_model(tmp_path / "run" / "last.ckpt")
    line = eval_config(cfg).line
    s = np.linspace(0.0, 1.0, line.samples)[:, None]
    x_d = (1 - s) * np.array(line.start) + s * np.array(line.end)
    u = np.concatenate([x_d, np.zeros((len(x_d), 1))], -1)
    q_hat = ref.mnn_forward(u[:, None, :], ref.mnn_params(model), delay=0)[:, 0]
    q0 = np.vstack([home, q_hat[:-1]])
    z = np.array([ref.extended(arm.lengths, arm.weights, q_hat[k], q0[k])[2] for k in range(len(q_hat))])
    err = np.linalg.norm(x_d - ref.fk(arm.lengths, q_hat), axis=-1)
    m = rep["tracking"]["line"]["neural"]
    assert m["max_abs_z"] == pytest.approx(np.abs(z).max(), rel=1e-9)
    assert m["max_error_m"] == pytest.approx(err.max(), rel=1e-9)
    # every z of the line, and the fixed reading gives other values
    lt = line_tracking(model, cfg, tr.meta["home"], "previous")
    np.testing.assert_allclose(lt["z"][:, 0], z, rtol=0, atol=1e-12)
    z_fixed = np.array([ref.extended(arm.lengths, arm.weights, q, home)[2] for q in q_hat])
    assert np.abs(z_fixed[1:] - z[1:]).max() > 1e-3
    # the SSE against the set's own targets, by numpy
    q_test = np.concatenate([ref.mnn_forward(te.inputs[s, None, :], ref.mnn_params(model), delay=0)[:, 0]
                             for s in te.sequence_slices()])
    assert rep["sset"] == pytest.approx(_sse_numpy(q_test, te.targets), rel=1e-10)


@pytest.mark.slow
def test_output_memory_trains_resumes_evaluates_and_exports(tmp_path):
    from mnn_torch.export import NumpyStep
    from mnn_torch.checkpoint import load_model

    cfg = load_config(DEBUG, ["model.output_memory=true", "model.memory_delay=0", "train.max_iter=6",
                              "train.checkpoint_every=3", "train.gradient=adjoint"])
    tr, te, _ = build_datasets(cfg)
    first = train(cfg, tr, te, tmp_path / "run", make_plot=False)
    assert first.summary["model"]["output_memory"] is True
    model, _, _ = load_model(tmp_path / "run" / "last.ckpt")
    assert model.output_memory and "out_feedback" in dict(model.named_parameters())
    rep = evaluate_checkpoint(tmp_path / "run" / "last.ckpt", control=False)
    assert rep["sse"] == pytest.approx(first.summary["sse"], rel=1e-10)
    # numpy step over the test set's first sequence equals the network
    s = te.sequence_slices()[0]
    ns = NumpyStep.from_model(model)
    state, ys = ns.init_state(), []
    for u in te.inputs[s]:
        y, state = ns.step(u, state)
        ys.append(y)
    with torch.no_grad():
        want, _ = model(torch.as_tensor(te.inputs[s])[None])
    np.testing.assert_allclose(np.stack(ys), want[0].numpy(), rtol=0, atol=1e-12)
    # resume from the iteration-3 checkpoint continues the same run
    cfg9 = load_config(DEBUG, ["model.output_memory=true", "model.memory_delay=0", "train.max_iter=9",
                               "train.checkpoint_every=3", "train.gradient=adjoint"])
    resumed = train(cfg9, tr, te, tmp_path / "run", resume=tmp_path / "run" / "last.ckpt", make_plot=False)
    assert resumed.summary["iterations"] == 9


@pytest.mark.parametrize("trained_with", ["inside", "outside"])
def test_eval_reports_sset_inside_and_sset_outside_whichever_test_region_trained(tmp_path, trained_with):
    from mnn_torch.data.regions import Sector
    from mnn_torch.checkpoint import load_model

    cfg = load_config(DEBUG, ["train.max_iter=3", "model.memory_delay=0", f"data.test_region={trained_with}"])
    tr, te, _ = build_datasets(cfg)
    train(cfg, tr, te, tmp_path / "run", make_plot=False)
    rep = evaluate_checkpoint(tmp_path / "run" / "last.ckpt", control=False)
    model, _, _ = load_model(tmp_path / "run" / "last.ckpt")
    params = ref.mnn_params(model)
    sets = {r: build_datasets(load_config(DEBUG, [f"data.test_region={r}"]))[1] for r in ("inside", "outside")}
    sector = Sector.from_config(cfg)
    assert sector.contains(sets["inside"].inputs[:, :2]).all() and not sector.contains(sets["outside"].inputs[:, :2]).any()
    for key, ds in (("sset", sets["inside"]), ("sset_outside", sets["outside"])):
        q = np.concatenate([ref.mnn_forward(ds.inputs[s, None, :], params, delay=0)[:, 0] for s in ds.sequence_slices()])
        assert rep[key] == pytest.approx(_sse_numpy(q, ds.targets), rel=1e-10)
    assert rep["n_test_outside"] == len(sets["outside"]) and rep["n_test"] == len(sets["inside"])


@pytest.mark.slow
def test_e2_and_e3_are_queried_at_the_training_step_by_default_and_swept_over_steps(tmp_path, debug_run):
    """A memory network depends on its input history, so E2 / E3
    query it at data.step unless the config says otherwise, and the report
    gives the tracking figures at 0.25-2x that step, each equal to a separate
    run at that sample count."""
    import math

    from mnn_torch.checkpoint import load_model
    from mnn_torch.paper.evaluate import STEP_FACTORS, line_tracking

    run_dir, _ = debug_run
    rep = evaluate_checkpoint(run_dir / "best.ckpt", control=False)
    model, info, cfg = load_model(run_dir / "best.ckpt")
    line = rep["tracking"]["line"]
    assert line["neural"]["samples"] == eval_config(cfg).line.samples == 12  # debug.yaml sets it explicitly
    length = math.dist(eval_config(cfg).line.start, eval_config(cfg).line.end)
    assert [s["step_factor"] for s in line["steps"]] == list(STEP_FACTORS)
    for s in line["steps"]:
        step = s["step_factor"] * cfg.data.step
        assert s["samples"] == math.ceil(length / step - 1e-9) + 1 and s["step_m"] <= step + 1e-12
        again = line_tracking(model, cfg, info["dataset"]["train"]["home"], cfg.data.q0_mode, samples=s["samples"])["metrics"]
        assert s["max_error_m"] == again["max_error_m"] and s["max_abs_z"] == again["max_abs_z"]

    tiny = {**SINGULAR_TINY, "eval": {"line": None, "control": {**SINGULAR_TINY["eval"]["control"], "controllers": ["neural"]}}}
    cfg = config_from_dict(tiny)
    assert eval_config(cfg).control.samples is None
    tr, te, _ = build_datasets(cfg)
    train(cfg, tr, te, tmp_path / "run", make_plot=False)
    rep = evaluate_checkpoint(tmp_path / "run" / "best.ckpt")
    for case in eval_config(cfg).control.cases:
        path = rep["tracking"][case.name]["path"]
        length = math.dist(case.start, case.end)
        assert path["neural_samples"] == max(2, math.ceil(length / cfg.data.step - 1e-9) + 1)
        assert [s["samples"] for s in path["neural_steps"]] == [
            max(2, math.ceil(length / (f * cfg.data.step) - 1e-9) + 1) for f in STEP_FACTORS]
        at_train = next(s for s in path["neural_steps"] if s["step_factor"] == 1.0)
        assert at_train["max_dev_m"] == rep["tracking"][case.name]["neural"]["max_dev_m"]


# ------------------------------------- the library's report and the lab's sections
LAB_KEYS = {"tracking", "skipped", "plots", "error_map", "plant", "animations"}


def _restricted(lab: dict, library: dict) -> dict:
    return {k: v for k, v in lab.items() if k in library}


@pytest.mark.slow
def test_the_library_report_of_a_planar_checkpoint_is_the_labs_without_its_sections(tmp_path, debug_run):
    run_dir, _ = debug_run
    lab = evaluate_checkpoint(run_dir / "best.ckpt", control=False)
    lib = library_evaluation(run_dir / "best.ckpt", out_dir=tmp_path)
    assert not LAB_KEYS & set(lib)
    assert set(lab) - set(lib) == {"tracking", "skipped", "plots", "error_map"}
    # the same numbers, and in the same order (json.dumps text)
    assert json.dumps(lib) == json.dumps(_restricted(lab, lib))
    assert json.loads((tmp_path / "eval.json").read_text()) == json.loads(json.dumps(lib))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["eval.json"]  # no figure


@pytest.mark.slow
def test_the_library_report_of_a_urdf_checkpoint_is_the_labs_without_its_sections(tmp_path):
    cfg = load_config(Path(DEBUG).parent / "debug-spatial.yaml", ["data.train_points=40", "data.test_points=20", "train.max_iter=3"])
    tr, te, _ = build_datasets(cfg)
    train(cfg, tr, te, tmp_path / "run", make_plot=False)
    ckpt = tmp_path / "run" / "best.ckpt"
    lab = evaluate_checkpoint(ckpt)
    lib = library_evaluation(ckpt)
    assert not LAB_KEYS & set(lib)
    assert {"orientation_error_deg", "joint_limit_violations", "limit_margin_rad", "joint_limit_violations_train"} <= set(lib)
    assert lib["sset_outside"] is None and lib["n_test_outside"] == 0  # a box region has no outside band
    assert json.dumps(lib) == json.dumps(_restricted(lab, lib))
    # the lab added its sections: the circle ran, the planar ones and the box network's track are skipped
    assert set(lab) - set(lib) == {"tracking", "skipped", "plots"}
    assert set(lab["tracking"]) == {"circle"} and lab["skipped"] == ["track"]
    # and its slots sit after "task", where they always were
    keys = list(lab)
    assert keys[keys.index("task") + 1: keys.index("task") + 4] == ["tracking", "skipped", "plots"]


def test_the_sections_run_in_the_order_of_the_report():
    assert list(SECTIONS) == ["planar_only", "error_map", "line", "circle", "track", "control"]
    assert all(callable(s.applies) and callable(s.run) for s in SECTIONS.values())
