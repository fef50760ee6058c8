"""Tests for mnn_cli.bench and `mnn bench`: every figure is produced and finite.

No timing assertions: the numbers depend on the machine. The quick run uses
tiny sizes so it fits in CI.
"""

import json
import math

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

import mnn_cli.bench.workspace as workspace_mod
from mnn_cli.bench.common import SIZES, machine_info
from mnn_cli.bench.ddp import NETWORK_10GBE
from mnn_cli.bench.planar import bench_recurrence
from mnn_cli.main import app

REQUIRED = [
    "recurrence_speedup",
    "batch_ik_speedup",
    "queries_per_s",
    "latency_us_median",
    "latency_us_p99",
    "hybrid_iters_median",
    "cold_iters_median",
    "hybrid_success",
    "cold_success",
    "hybrid_solves_per_s",
    "dataset_build_s",
    "latency_numpy_us_median",
    "latency_torchscript_us_median",
]


def _numbers(node):
    """Every int or float (not bool) in a nested dict / list."""
    if isinstance(node, dict):
        return [v for x in node.values() for v in _numbers(x)]
    if isinstance(node, list):
        return [v for x in node for v in _numbers(x)]
    return [node] if isinstance(node, (int, float)) and not isinstance(node, bool) else []


def _ring_s(nbytes, latency_s, bandwidth_Bps, ranks=8):
    """A ring all-reduce: 2 (P-1) messages, each rank sending 2 (P-1)/P of the bytes."""
    return 2 * (ranks - 1) * latency_s + 2 * (ranks - 1) / ranks * nbytes / bandwidth_Bps


@pytest.mark.slow
def test_bench_quick_json_reports_every_figure_finite(tmp_path, monkeypatch):
    monkeypatch.setenv("MNN_CACHE", str(tmp_path / "cache"))
    threads = torch.get_num_threads()
    res = CliRunner().invoke(app, ["bench", "--quick", "--json"])
    assert res.exit_code == 0, res.output
    rep = json.loads(res.stdout)
    assert rep["quick"] is True
    missing = [k for k in REQUIRED if k not in rep]
    assert not missing
    numeric = {k: v for k, v in rep.items() if isinstance(v, (int, float)) and not isinstance(v, bool)}
    assert set(REQUIRED) <= set(numeric)
    bad = {k: v for k, v in numeric.items() if not math.isfinite(v)}
    assert not bad
    assert numeric["latency_us_median"] > 0 and numeric["dataset_build_s"] > 0  # something was timed
    # the ratios are the ratios of the reported times, the rates targets per reported time
    ks = sorted(int(k[len("recurrence_speedup_k"):]) for k in rep if k.startswith("recurrence_speedup_k"))
    assert ks == sorted(SIZES["quick"]["recurrence_k"])
    for K in ks:
        assert rep[f"recurrence_speedup_k{K}"] == pytest.approx(rep[f"recurrence_loop_ms_k{K}"] / rep[f"recurrence_scan_ms_k{K}"])
    assert rep["recurrence_speedup"] == rep[f"recurrence_speedup_k{max(ks)}"]  # at the largest K
    B = rep["targets"]
    assert B == SIZES["quick"]["targets"]
    assert rep["queries_per_s"] == pytest.approx(B / rep["network_s"])
    assert rep["cold_solves_per_s"] == pytest.approx(B / rep["cold_s"])
    assert rep["hybrid_solves_per_s"] == pytest.approx(B / rep["hybrid_s"])
    assert rep["batch_ik_speedup"] == pytest.approx(rep["cold_s"] / rep["network_s"])
    assert rep["hybrid_vs_cold_speedup"] == pytest.approx(rep["cold_s"] / rep["hybrid_s"])
    # success fractions: a count of the targets over the targets
    for k in ("hybrid_success", "cold_success"):
        assert 0.0 <= rep[k] <= 1.0 and rep[k] * B == pytest.approx(round(rep[k] * B), abs=1e-6), (k, rep[k])
    m = rep["machine"]
    assert m["cores"] >= 1 and m["torch"] == torch.__version__ and m["torch_threads"] >= 1
    assert not (tmp_path / "cache").exists()  # the bench builds its sets without the cache
    assert torch.get_num_threads() == threads
    ddp = rep["ddp"]
    assert ddp["same_trajectory"] is True  # 2 ranks took the 1-rank steps
    assert not [v for v in _numbers(ddp) if not math.isfinite(v)]
    assert ddp["iterations"] == SIZES["quick"]["ddp_iter"]
    evals = ddp["evaluations_per_iteration"] * ddp["iterations"]  # closure calls of the run: a count, one at least per iteration
    assert evals == pytest.approx(round(evals)) and round(evals) >= ddp["iterations"]
    assert ddp["set"]["allreduce_bytes"] == 8 * (ddp["set"]["parameters"] + 1)
    t1, t2 = 1 / ddp["one_rank_two_threads_it_per_s"], 1 / ddp["two_ranks_one_thread_it_per_s"]
    assert ddp["two_ranks_vs_two_threads"] == pytest.approx(t1 / t2)
    # the 8-machine projection from the reported figures: compute = 2 x (iteration - all-reduce), each
    # iteration E loss/gradient all-reduces of allreduce_bytes and 3 one-value ones, in a ring of 8
    proj = ddp["projection_8_machines"]
    compute_1 = proj["compute_1_thread_s"]
    assert compute_1 == pytest.approx(2 * t2 * (1 - ddp["allreduce_share"]))
    loopback = (ddp["allreduce_latency_us"] / 1e6 / 2, ddp["allreduce_bandwidth_GBps"] * 1e9)  # one 2-message ring
    assumed = proj["10GbE"]["assumed"]
    assert assumed == NETWORK_10GBE
    for net, (latency, bandwidth) in (("loopback", loopback), ("10GbE", (assumed["latency_s"], assumed["bandwidth_Bps"]))):
        t8 = (compute_1 / 8 + ddp["evaluations_per_iteration"] * _ring_s(ddp["set"]["allreduce_bytes"], latency, bandwidth)
              + 3 * _ring_s(8, latency, bandwidth))
        p8 = proj[net]
        assert p8["iteration_s"] == pytest.approx(t8, rel=1e-9), net
        assert p8["speedup_vs_1_thread"] == pytest.approx(compute_1 / t8, rel=1e-9), net
        assert p8["allreduce_share"] == pytest.approx(1 - compute_1 / 8 / t8, rel=1e-9, abs=1e-12), net


def test_recurrence_bench_reports_loop_and_scan_for_each_k():
    rec = bench_recurrence(ks=(8, 64), channels=3)
    assert sorted(rec) == [8, 64]
    for r in rec.values():
        assert r["loop_ms"] > 0 and r["scan_ms"] > 0
        assert r["speedup"] == pytest.approx(r["loop_ms"] / r["scan_ms"])


def test_machine_info_names_cores_threads_and_versions():
    info = machine_info()
    assert {"cpu", "cores", "cores_usable", "torch", "torch_threads", "numpy", "python"} <= set(info)
    assert info["cores_usable"] <= info["cores"]


@pytest.mark.slow
def test_batch_ik_figures_match_their_definitions_recomputed_independently():
    """Each deterministic figure of bench_batch_ik recomputed from its
    definition: the network's median position error by a numpy forward pass
    and numpy kinematics, the success rates and iteration counts by separate
    solver runs, the throughputs from the reported times."""
    import numpy as np

    import reference_numpy as ref
    from mnn_cli.bench.planar import bench_batch_ik
    from mnn_torch.kinematics.planar import PlanarArm
    from mnn_torch.nn.model import MNN
    from mnn_torch.runtime.query import query
    from mnn_torch.solve.newton import solve_extended

    torch.manual_seed(0)
    arm = PlanarArm([2.0, 1.0, 0.5])
    model = MNN(3, [6], 3, memory_delay=0).double().eval()
    model.set_normalization([1.2, 1.2, 0.0], [0.6, 0.6, 1.0], [0.5, 1.0, 0.5], [0.5, 0.5, 0.5])
    home = torch.tensor([0.3, 1.2, 0.8], dtype=torch.float64)
    rng = np.random.default_rng(0)
    r, a = rng.uniform(1.0, 3.0, 40), rng.uniform(0.2, 1.4, 40)
    x = torch.tensor(np.stack([r * np.cos(a), r * np.sin(a)], -1))
    rep = bench_batch_ik(model, arm, x, home)

    assert rep["targets"] == 40
    assert rep["queries_per_s"] == pytest.approx(40 / rep["network_s"], rel=1e-12)
    assert rep["batch_ik_speedup"] == pytest.approx(rep["cold_s"] / rep["network_s"], rel=1e-12)
    assert rep["hybrid_solves_per_s"] == pytest.approx(40 / rep["hybrid_s"], rel=1e-12)
    # the network runs in float32: its first step from the zero state, by numpy
    u = np.concatenate([x.numpy(), np.zeros((40, 1))], -1)
    q_net = ref.mnn_forward(u[None], ref.mnn_params(model), delay=0)[0]
    pos = np.linalg.norm(ref.fk(arm.lengths, q_net) - x.numpy(), axis=-1)
    # torch's median: the lower of the two middle values for an even count
    lower_median = lambda v: float(np.sort(np.asarray(v, dtype=float))[(len(v) - 1) // 2])  # noqa: E731
    assert rep["network_position_error_m_median"] == pytest.approx(lower_median(pos), rel=1e-4, abs=1e-6)
    cold = solve_extended(arm, x, home, q0=home, tol=1e-10)
    assert rep["cold_success"] == pytest.approx(float(cold.converged.double().mean()))
    assert rep["cold_iters_median"] == lower_median(cold.iterations.numpy())
    assert rep["cold_iters_max"] == int(cold.iterations.max())
    hyb = query(model.float(), arm, x, q0=home, refine=True, tol=1e-10)
    residual = np.array([np.linalg.norm(ref.extended(arm.lengths, arm.weights, q, home.numpy()) - np.array([*xi, 0.0]))
                         for q, xi in zip(hyb.q.numpy(), x.numpy())])
    assert rep["hybrid_success"] == pytest.approx(float(np.mean(hyb.reachable.numpy() & (residual <= 1e-10 * (1 + 1e-6)))))
    assert rep["hybrid_iters_median"] == lower_median(hyb.iterations.numpy())


SPATIAL = [
    "spatial_hybrid_solves_per_s",
    "spatial_cold_solves_per_s",
    "spatial_hybrid_vs_cold_speedup",
    "spatial_hybrid_iters_median",
    "spatial_cold_iters_median",
    "spatial_hybrid_success",
    "spatial_cold_success",
    "spatial_network_position_error_m_median",
    "chain_fk_jacobian_rows_per_s",
    "pytorch_kinematics_rows_per_s",
    "chain_vs_pytorch_kinematics_speedup",
]


@pytest.mark.slow
def test_bench_quick_spatial_section_reports_every_figure_finite(tmp_path, monkeypatch):
    monkeypatch.setenv("MNN_CACHE", str(tmp_path / "cache"))
    res = CliRunner().invoke(app, ["bench", "--quick", "--spatial", "--no-planar", "--json"])
    assert res.exit_code == 0, res.output
    rep = json.loads(res.stdout)
    missing = [k for k in SPATIAL if not isinstance(rep.get(k), (int, float))]
    assert not missing
    assert all(math.isfinite(rep[k]) for k in SPATIAL)
    assert all(rep[k] >= 0 for k in ("spatial_hybrid_iters_median", "spatial_cold_iters_median",
                                     "spatial_network_position_error_m_median"))
    # success fractions: a count of the targets over the targets
    B = rep["spatial_targets"]
    assert B == SIZES["quick"]["targets"]
    for k in ("spatial_hybrid_success", "spatial_cold_success"):
        assert 0.0 <= rep[k] <= 1.0 and rep[k] * B == pytest.approx(round(rep[k] * B), abs=1e-6), (k, rep[k])
    # the rates are targets (rows) per reported time, the ratios those of the reported times or rates
    assert rep["spatial_hybrid_solves_per_s"] == pytest.approx(B / rep["spatial_hybrid_s"])
    assert rep["spatial_cold_solves_per_s"] == pytest.approx(B / rep["spatial_cold_s"])
    assert rep["spatial_hybrid_vs_cold_speedup"] == pytest.approx(rep["spatial_cold_s"] / rep["spatial_hybrid_s"])
    assert rep["chain_vs_pytorch_kinematics_speedup"] == pytest.approx(
        rep["chain_fk_jacobian_rows_per_s"] / rep["pytorch_kinematics_rows_per_s"])
    assert "recurrence_speedup" not in rep  # --no-planar
    # numba is installed (the fast extra): the compiled loop ran, and the torch loop beside it on the same
    # targets solved the same fraction (the two agree to rounding: tests/test_fast.py)
    assert rep["spatial_solver"] == "numba"
    assert rep["spatial_torch_hybrid_success"] == rep["spatial_hybrid_success"]
    ratio = rep["spatial_hybrid_solves_per_s"] / rep["spatial_torch_hybrid_solves_per_s"]
    assert rep["spatial_compiled_vs_torch_hybrid_speedup"] == pytest.approx(ratio)
    ratio = rep["spatial_cold_solves_per_s"] / rep["spatial_torch_cold_solves_per_s"]
    assert rep["spatial_compiled_vs_torch_cold_speedup"] == pytest.approx(ratio)


# ----------------------------------------------------------- whole workspace
# The workspace section (bench_workspace) on the tiny seeded Panda network the quick run trains,
# its figures re-derived from the returned answers with pinocchio's FK and limits (independent of
# mnn_torch's kinematics and of every solver's own status).
WS_JOINTS = [f"panda_joint{i}" for i in range(1, 8)]


class _PinPanda:
    """pinocchio's Panda: joint limits and the flange (panda_link8) pose in panda_link0's frame."""

    def __init__(self):
        import pinocchio as pin

        from mnn_torch.kinematics.urdf import panda_urdf_path

        self.pin = pin
        self.model = pin.buildModelFromUrdf(str(panda_urdf_path()))
        self.data = self.model.createData()
        self.idx = [self.model.joints[self.model.getJointId(n)].idx_q for n in WS_JOINTS]
        self.lo = np.array([self.model.lowerPositionLimit[i] for i in self.idx])
        self.hi = np.array([self.model.upperPositionLimit[i] for i in self.idx])
        self.tip, self.base = self.model.getFrameId("panda_link8"), self.model.getFrameId("panda_link0")

    def pose(self, q):
        qp = self.pin.neutral(self.model)
        qp[self.idx] = q
        self.pin.forwardKinematics(self.model, self.data, qp)
        self.pin.updateFramePlacements(self.model, self.data)
        rel = self.data.oMf[self.base].inverse() * self.data.oMf[self.tip]
        return rel.translation.copy(), rel.rotation.copy()

    def errors(self, q, x):
        """(position m, rotation angle rad) of each row of q against the pose codes x; inf for a NaN row."""
        pos, ang = np.full(len(q), np.inf), np.full(len(q), np.inf)
        for i, (qi, xi) in enumerate(zip(q, x)):
            if not np.isfinite(qi).all():
                continue
            p, R = self.pose(qi)
            c0 = xi[3:6] / np.linalg.norm(xi[3:6])
            c1 = xi[6:9] - c0 * (c0 @ xi[6:9])
            c1 /= np.linalg.norm(c1)
            Rt = np.stack([c0, c1, np.cross(c0, c1)], -1)
            pos[i] = np.linalg.norm(p - xi[:3])
            ang[i] = 2 * np.arcsin(min(1.0, np.linalg.norm(R - Rt) / (2 * math.sqrt(2))))  # accurate at small angles
        return pos, ang

    def solved(self, q, x, tol):
        pos, ang = self.errors(q, x)
        inside = np.all((q >= self.lo) & (q <= self.hi), -1)  # NaN rows are not inside
        return (pos <= tol) & (ang <= tol) & inside


@pytest.fixture(scope="module")
def ws_quick():
    """The tiny seeded network of the quick run and its workspace section at the quick sizes, with the answers."""
    from mnn_cli.bench.workspace import WORKSPACE_SIZES, bench_workspace, train_workspace_network

    ik, src = train_workspace_network()
    s = WORKSPACE_SIZES["quick"]
    arrays = {}
    ws = bench_workspace(ik, s["targets"], s["loop"], s["peer"], arrays=arrays, solution_targets=s["solutions"])
    return ik, src, ws, arrays


def _tracik_importable() -> bool:
    try:
        import pytracik  # noqa: F401
        import trac_ik  # noqa: F401
    except ImportError:
        return False
    return True


def test_workspace_solved_checks_pose_orientation_and_limits():
    from mnn_cli.bench.common import workspace_solved
    from mnn_cli.bench.workspace import _workspace_config
    from mnn_torch.data.regions import uniform_postures
    from mnn_torch.kinematics.arms import make_arm

    arm = make_arm(_workspace_config().arm)
    q = uniform_postures(arm, np.random.default_rng(3), 6)
    x = arm.fk(torch.as_tensor(q)).numpy()
    assert workspace_solved(arm, q, x).all()
    bad = q.copy()
    bad[0, 0] += 1e-6  # moves the pose by more than 1e-10
    bad[1] = np.nan  # no answer
    lo, hi = (t.numpy() for t in arm.joint_limits())
    x_out = x.copy()
    bad[2, 3] = hi[3] + 1e-3  # outside the limits, its own pose the target: still not solved
    x_out[2] = arm.fk(torch.as_tensor(bad[2])).numpy()
    got = workspace_solved(arm, bad, x_out)
    assert got.tolist() == [False, False, False, True, True, True]
    assert workspace_solved(arm, bad[:1], x[:1], tol=1e-3).all()  # within a looser tolerance


def test_workspace_tracik_part_says_skipped_without_pytracik(monkeypatch):
    import sys

    from mnn_cli.bench.peers import TRACIK_SKIPPED
    from mnn_cli.bench.workspace import _workspace_tracik

    monkeypatch.setitem(sys.modules, "pytracik", None)  # import pytracik -> ImportError
    res = _workspace_tracik(None, {}, {}, {}, 10, lambda name: None)
    assert res == {"skipped": "pytracik is not installed (pip install 'mnn-torch[peers]')"} == {"skipped": TRACIK_SKIPPED}
    # figures leave TRAC-IK out rather than fail
    from mnn_cli.bench.workspace import workspace_figures

    ws = {"targets": 1, "seed_sets": {}, "trac_ik": res,
          "seeded_steps": {"network_position_error_mm_median": 1.0, "network_orientation_error_deg_median": 1.0,
                           "ours": {"solved": 1.0, "iterations_median": 2.0, "displacement_median": 0.1},
                           "newton": {"iterations_median": 3.0}}}
    figs = workspace_figures(ws)
    assert not [k for k in figs if k.startswith("tracik")]


def test_workspace_tracik_part_runs_the_arms_own_chain_or_says_why_not(monkeypatch):
    """TRAC-IK is built on the arm's own URDF, base and tip (not the Panda's): on another chain its
    FK agrees with ours to rounding, or the part says why it was skipped instead of scoring it."""
    from mnn_cli.bench import workspace as b
    from mnn_torch.config import ArmConfig
    from mnn_torch.kinematics.arms import make_arm

    from conftest import ROOT

    arm = make_arm(ArmConfig(urdf=str(ROOT / "tests" / "data" / "mixed_axes.urdf"), tip_link="tool", task="pose"))
    built = []

    class Fake:  # a TRAC-IK whose FK is another arm's (so that the chain check must refuse it)
        dof, joint_limits = arm.n, tuple(t.numpy() for t in arm.joint_limits())

        def fk(self, q):
            return np.zeros(3) + 1.0, np.eye(3)

    monkeypatch.setattr(b, "tracik_available", lambda: True)
    monkeypatch.setattr(b, "tracik_solver", lambda mode, urdf, base, tip: built.append((str(urdf), base, tip)) or Fake())
    ik = type("IK", (), {"arm": arm})()
    res = b._workspace_tracik(ik, {}, {}, {}, 10, lambda name: None)
    assert {u for u, _, _ in built} == {arm.model.urdf} and {t for _, _, t in built} == {"tool"}
    assert res["urdf"] == arm.model.urdf and res["chain"]["fk_agrees"] is False and "FK differs" in res["skipped"]
    assert "home" not in res  # nothing scored against another chain


@pytest.mark.slow
def test_workspace_section_quick_figures_match_an_independent_fk_check(ws_quick):
    from mnn_cli.bench.common import WORKSPACE_TOLS
    from mnn_cli.bench.run import figures
    from mnn_cli.bench.workspace import WORKSPACE_SIZES

    ik, src, ws, arrays = ws_quick
    json.dumps(ws)  # JSON-ready
    pp = _PinPanda()
    s = WORKSPACE_SIZES["quick"]
    N = ws["targets"]
    assert N == s["targets"] and ws["loop_targets"] == s["loop"] and ws["seeded"] is True
    assert src["sse"] is not None and math.isfinite(src["sse"])
    # the targets: poses (pinocchio's FK) of postures inside the limits; the seeds inside the limits
    x = arrays["x"]
    pos, ang = pp.errors(arrays["q_target"], x)
    assert pos.max() <= 1e-12 and ang.max() <= 1e-12
    for name in ("q_target", "random", "step_seed"):
        assert np.all((arrays[name] >= pp.lo) & (arrays[name] <= pp.hi))
    np.testing.assert_array_equal(arrays["home"], ik.home.numpy())
    # the seeded-steps targets lie within 5 cm and 10 degrees of their seed's pose
    seed_x = np.stack([np.concatenate([p, R[:, 0], R[:, 1]]) for p, R in (pp.pose(q) for q in arrays["step_seed"])])
    dp, da = pp.errors(arrays["step_seed"], arrays["step_x"])
    assert dp.max() <= 0.05 + 1e-12 and da.max() <= math.radians(10) + 1e-9
    assert len(seed_x) == N

    def fractions(q, xs):
        return {f"{t:.0e}": float(pp.solved(q, xs, t).mean()) for t in WORKSPACE_TOLS}

    for name in ("home", "random"):
        seeds = np.broadcast_to(arrays[name], (N, 7))
        for solver, key in (("ours", "ours"), ("newton", "newton"), ("ours_table", "table")):
            rep, q = ws["seed_sets"][name][solver], arrays[f"{name}/{key}"]
            assert rep["solved_at"] == fractions(q, x), (name, solver)
            assert rep["solved"] == rep["solved_at"]["1e-10"]
            assert rep["solves_per_s"] == pytest.approx(N / rep["batch_s"])
            ok = pp.solved(q, x, 1e-10)
            d = np.linalg.norm(q - seeds, axis=-1)[ok]
            assert rep["displacement_median"] == (pytest.approx(float(np.median(d)), rel=1e-12) if ok.any() else None)
            assert rep["iterations_median"] <= rep["iterations_p95"]
        ours, table = ws["seed_sets"][name]["ours"], ws["seed_sets"][name]["ours_table"]
        for rep in (ours, table):
            assert sum(rep["routes"].values()) == N and set(rep["routes"]) == {"direct", "steps", "restart", "none", "proposal"}
            net = sum(rep["routes"][r] for r in ("direct", "steps", "proposal"))
            assert rep["from_network"] == pytest.approx(net / N)
        # the table-only run never proposes; with the starts network most far targets are its
        assert table["routes"]["proposal"] == 0 and table["proposals_mean"] == 0
        assert ours["routes"]["proposal"] >= N // 2 and ours["proposals_mean"] >= ours["routes"]["proposal"] / N
        one = ours["one_call"]
        assert one["calls"] == s["loop"] and one["p50_ms"] <= one["p99_ms"]
        assert ours["solves_per_s_one_at_a_time"] == pytest.approx(1e3 / one["mean_ms"])
        q = arrays[f"{name}/ours"]
        ok = pp.solved(q, x, 1e-10)
        if ok.any():
            assert ours["max_joint_move_median"] == pytest.approx(float(np.median(np.abs(q - seeds).max(-1)[ok])), rel=1e-12)
        assert 0.0 <= ours["reachable"] <= 1.0

    # seeded steps: the network's median errors, and the refined answers, by pinocchio
    st = ws["seeded_steps"]
    sx, ss = arrays["step_x"], arrays["step_seed"]
    pos, ang = pp.errors(arrays["steps/network"], sx)
    lower_median = lambda v: float(np.sort(v)[(len(v) - 1) // 2])  # noqa: E731  (torch's median)
    assert st["network_position_error_mm_median"] == pytest.approx(1e3 * lower_median(pos), rel=1e-9)
    assert st["network_orientation_error_deg_median"] == pytest.approx(math.degrees(lower_median(ang)), rel=1e-6, abs=1e-9)
    assert st["ours"]["solved_at"] == fractions(arrays["steps/ours"], sx)
    assert st["ours"]["one_call"]["calls"] == s["loop"] and st["ours"]["one_call"]["p50_ms"] <= st["ours"]["one_call"]["p99_ms"]
    assert st["newton"]["solved_at"] == fractions(arrays["steps/newton"], sx)
    ok = pp.solved(arrays["steps/ours"], sx, 1e-10)
    if ok.any():
        d = np.linalg.norm(arrays["steps/ours"] - ss, axis=-1)[ok]
        assert st["ours"]["displacement_median"] == pytest.approx(float(np.median(d)), rel=1e-12)

    # every solution: ours recounted from the stored answers (each reaches its target by pinocchio)
    so = ws["solutions"]
    assert so["targets"] == s["solutions"] and so["k"] == 8 and 0 <= so["found_of_reference_top_k"] <= so["reference_top_k"]
    counts = arrays["solutions/count"]
    assert so["ours_solutions_mean"] == pytest.approx(float(counts.mean()))
    for i in range(so["targets"]):
        for q in arrays["solutions/ours"][i, :counts[i]]:
            assert pp.solved(q[None], x[i:i + 1], 1e-10)[0]
    assert so["time_ratio"] == pytest.approx(so["ours_s"] / so["reference_s"])

    # the headline figures of the table
    figs = figures({"workspace": ws})
    for key in ("workspace_home_solved", "workspace_random_solved", "workspace_random_solves_per_s",
                "workspace_random_newton_solved", "workspace_steps_network_position_error_mm_median", "workspace_steps_solved"):
        assert key in figs and math.isfinite(figs[key]), key
    assert figs["workspace_random_solved"] == ws["seed_sets"]["random"]["ours"]["solved"]

    tk = ws["trac_ik"]
    if not _tracik_importable():
        assert tk == {"skipped": "pytracik is not installed (pip install 'mnn-torch[peers]')"}
        return
    # TRAC-IK's chain is ours (pinocchio agrees with both), and its answers re-checked with pinocchio
    assert tk["chain"]["same_joints"] and tk["chain"]["same_limits"] and tk["chain"]["fk_agrees"], tk["chain"]
    M = tk["subset"]
    assert M == min(N, s["peer"])
    for name, xs, seeds in (("home", x[:M], np.broadcast_to(arrays["home"], (M, 7))), ("random", x[:M], arrays["random"][:M]),
                            ("seeded_steps", sx[:M], ss[:M])):
        key = "steps" if name == "seeded_steps" else name
        for mode in ("speed", "distance"):
            rep, q = tk[name][mode], arrays[f"{key}/trac_ik_{mode}"]
            assert q.shape == (M, 7) and rep["targets"] == M
            assert rep["solved_at"] == fractions(q, xs), (name, mode)
            assert rep["found"] == float(np.isfinite(q).all(-1).mean())
            assert rep["solved_at"]["1e-05"] <= rep["found"]
            assert rep["solves_per_s"] == pytest.approx(M / rep["loop_s"])
            assert rep["one_call"]["calls"] == M and rep["one_call"]["mean_ms"] == pytest.approx(1e3 * rep["loop_s"] / M)
            ok5 = pp.solved(q, xs, 1e-5)
            if ok5.any():
                assert rep["displacement_median"] == pytest.approx(float(np.median(np.linalg.norm(q - seeds, axis=-1)[ok5])), rel=1e-12)
        assert tk[name]["ours_solved_on_subset"] == fractions(arrays[f"{key}/ours"][:M], xs)
    for name in ("home", "random"):
        ours = ws["seed_sets"][name]["ours"]
        assert tk[name]["ours_batched_vs_speed_solves_per_s"] == pytest.approx(ours["solves_per_s"] / tk[name]["speed"]["solves_per_s"])
    r = tk["seeded_steps"]
    both = pp.solved(arrays["steps/ours"][:M], sx[:M], 1e-10) & pp.solved(arrays["steps/trac_ik_distance"], sx[:M], 1e-5)
    assert r["both_solved"] == int(both.sum())
    if both.any():
        d_ours = np.median(np.linalg.norm(arrays["steps/ours"][:M] - ss[:M], axis=-1)[both])
        d_tk = np.median(np.linalg.norm(arrays["steps/trac_ik_distance"] - ss[:M], axis=-1)[both])
        assert r["ours_vs_distance_displacement"] == pytest.approx(d_ours / d_tk, rel=1e-9)
    assert figs["workspace_random_vs_tracik_speed_solves_per_s"] == tk["random"]["ours_batched_vs_speed_solves_per_s"]


@pytest.mark.slow
def test_bench_workspace_option_adds_the_section_to_json_and_table(ws_quick, monkeypatch):
    ik, src, _, _ = ws_quick
    monkeypatch.setattr(workspace_mod, "train_workspace_network", lambda: (ik, src))
    monkeypatch.setitem(workspace_mod.WORKSPACE_SIZES, "quick", {"targets": 3, "loop": 1, "peer": 3})
    res = CliRunner().invoke(app, ["bench", "--quick", "--workspace", "--no-planar", "--json"])
    assert res.exit_code == 0, res.output
    rep = json.loads(res.stdout)
    ws = rep["workspace"]
    assert ws["targets"] == 3 and ws["model"] == src and "recurrence_speedup" not in rep
    assert set(ws["seed_sets"]) == {"home", "random"}
    assert ("skipped" in ws["trac_ik"]) != _tracik_importable()
    # the printed table's rows carry the headline figures of the section
    from mnn_cli.tools import _bench_rows

    rows = dict(_bench_rows(rep))
    assert rows["workspace_random_solved"] == ws["seed_sets"]["random"]["ours"]["solved"]
    assert rows["workspace_steps_network_position_error_mm_median"] == ws["seeded_steps"]["network_position_error_mm_median"]
    assert ("tracik_speed_random_solves_per_s" in rows) == _tracik_importable()


def test_criteria_section_figures_match_pinocchio_and_each_answer_is_its_criterions_optimum(tmp_path_factory):
    """The criteria section at quick size, with a tiny manipulability network: solved fractions,
    margins and manipulabilities re-derived with pinocchio's FK and limits and numpy's SVD; the exact
    answers satisfy g = 0 of their criterion and are minima of phi by optimum_kind; the comparisons
    with TRAC-IK are recounted from the stored answers."""
    pytest.importorskip("pinocchio")
    from conftest import train_run

    from mnn_cli.bench.criteria import bench_criteria
    from mnn_torch.config import load_config
    from mnn_torch.kinematics.arms import make_arm
    from mnn_torch.solve.pose import optimum_kind

    run = train_run(tmp_path_factory, "crit_bench", load_config("configs/debug-spatial.yaml", ["arm.criterion=manipulability"]))
    arrays = {}
    out = bench_criteria(24, arrays=arrays, ckpts=[run / "best.ckpt"])
    pin = _PinPanda()
    x = arrays["x"]
    for name, key in (("joint_limits", "margin"), ("manipulability", "manipulability")):
        sec = out[name]
        arm = make_arm(load_config("configs/panda-pose.yaml", [f"arm.criterion={name}"]).arm)

        def value(q):
            if key == "margin":
                return np.minimum(q - pin.lo, pin.hi - q).min(1)
            return np.linalg.svd(arm.jacobian(torch.as_tensor(np.nan_to_num(q))).numpy(), compute_uv=False).prod(-1)

        solvers = ["exact"] + (["network"] if name == "manipulability" else [])
        assert set(solvers) <= set(sec) and ("network" in sec) == (name == "manipulability")
        ours = {}
        for sname in solvers:
            q = arrays[f"{name}/{sname}"]
            ok = pin.solved(q, x, 1e-10)
            assert sec[sname]["solved"] == pytest.approx(ok.mean()) and ok.mean() > 0.5
            assert sec[sname][f"{key}_median"] == pytest.approx(float(np.median(value(q)[ok])))
            ours[sname] = (ok, value(q))
        qe = torch.as_tensor(arrays[f"{name}/exact"][ours["exact"][0]])
        assert float(arm.constraint(qe, qe).abs().max()) < 1e-9
        assert bool((optimum_kind(arm, qe, qe, torch.as_tensor(x[ours["exact"][0]])) >= 0).all())
        if name == "manipulability":
            net = sec["network"]
            assert net["alone_position_mm_median"] > 0 and net["source"].endswith("best.ckpt") and net["heads"] == 1
            assert net["loss_robust"] is None  # the tests' network trains on the squares
            assert net["hidden"] == list(load_config("configs/debug-spatial.yaml").model.hidden)
        if not _tracik_importable():
            assert "skipped" in sec["trac_ik"]
            continue
        for mode in {"joint_limits": ("distance",), "manipulability": ("manip1", "manip2")}[name]:
            qt = arrays[f"{name}/trac_ik_{mode}"]
            tk_ok = pin.solved(qt, x, 1e-5)
            row = sec[f"trac_ik_{mode}"]
            assert row["solved_at_1e-5"] == pytest.approx(tk_ok.mean())
            for sname, (ok, v) in ours.items():
                both = ok & tk_ok
                assert row[f"vs_{sname}"]["both_solved"] == int(both.sum())
                if both.any():
                    assert row[f"vs_{sname}"]["ours_at_least_theirs"] == pytest.approx(float(np.mean(v[both] >= value(qt)[both])))


def test_the_criteria_bench_refuses_a_network_without_a_criterion_it_compares(tmp_path_factory):
    from conftest import train_run

    from mnn_cli.bench.criteria import bench_criteria
    from mnn_torch.config import load_config

    run = train_run(tmp_path_factory, "crit_bench_plain", load_config("configs/debug-spatial.yaml"))
    with pytest.raises(ValueError, match="criteria bench takes"):
        bench_criteria(4, ckpts=[run / "best.ckpt"])


def test_the_control_tick_section_converges_on_its_path_and_the_table_quotes_it(ws_quick):
    """bench_stream on the quick network: every refined call converges (the answers of the stream
    are checked against Newton in tests/test_stream.py); the percentiles are ordered, TRAC-IK runs
    the same calls when it imports, and the workspace table quotes the run's figures."""
    from mnn_cli.bench.stream import bench_stream
    from mnn_cli.bench.tables import workspace_table

    ik, _, ws, _ = ws_quick
    sm = bench_stream(ik, 60)
    for part in ("refined", "network"):
        r = sm[part]
        assert r["calls"] == 60 and r["p50_us"] <= r["p99_us"] <= r["max_us"]
    assert sm["refined"]["converged"] == 1.0 and sm["refined"]["iterations_mean"] >= 1
    if _tracik_importable():
        assert sm["trac_ik"]["calls"] == 60 and sm["trac_ik"]["found"] > 0.9
        assert sm["refined_vs_trac_ik_p99"] == pytest.approx(sm["trac_ik"]["p99_us"] / sm["refined"]["p99_us"])
    else:
        assert "skipped" in sm["trac_ik"]
    md = workspace_table({**ws, "stream": sm})
    assert f"p99 {sm['refined']['p99_us']:.0f} us" in md and f"p50 {sm['network']['p50_us']:.0f} us" in md
    # the learned starts against the table: the run's shares, statuses and ratio of rates
    o, tb = ws["seed_sets"]["home"]["ours"], ws["seed_sets"]["home"]["ours_table"]
    assert (f"seeds home: {100 * o['from_network']:.1f}% of the targets solved from a network's answer against "
            f"{100 * tb['from_network']:.1f}%") in md
    assert f"{o['solves_per_s'] / tb['solves_per_s']:.2f}x the solves/s" in md
    assert f"| home | the same, table starts only (batched) | {100 * tb['solved']:.2f}%" in md


def test_the_paths_section_counts_what_the_trajectories_show(ws_quick, monkeypatch):
    """`mnn bench --paths` at the quick size: the splines stay STEP apart inside the limits less the
    margin; the counts of ours are those of solve_path's results on the same paths (recomputed
    here from the joint steps), TRAC-IK's flips are the steps over the same bound plus the misses."""
    from mnn_cli.bench import paths as bp
    from mnn_cli.bench.tables import paths_table

    ik, src, _, _ = ws_quick
    monkeypatch.setattr(workspace_mod, "train_workspace_network", lambda: (ik, src))
    res = CliRunner().invoke(app, ["bench", "--quick", "--paths", "--no-planar", "--json"])
    assert res.exit_code == 0, res.output
    p = json.loads(res.stdout)["paths"]
    paths = bp.random_paths(ik.arm, np.random.default_rng(0), bp.SIZES["quick"]["paths"], bp.SIZES["quick"]["knots"])
    lo, hi = (t.numpy() for t in ik.arm.joint_limits())
    for P in paths:
        assert np.abs(np.diff(P, axis=0)).max() <= bp.STEP + 1e-12
        assert ((P >= lo + bp.MARGIN - 1e-12) & (P <= hi - bp.MARGIN + 1e-12)).all()
    assert p["points"] == sum(len(P) for P in paths)
    ours = [ik.solve_path(ik.arm.fk(torch.as_tensor(P)), seed=P[0]) for P in paths]
    over = [int((np.abs(np.diff(r.q.numpy(), axis=0)).max(1) > r.max_joint_step).sum()) for r in ours]
    lost = [r.status_names()[1:].count("not_converged") for r in ours]
    assert p["ours"]["continuous"] == sum(o + m == 0 for o, m in zip(over, lost))
    assert p["ours"]["breaks"] == sum(over) + sum(lost)
    assert ("skipped" in p["trac_ik"]) != _tracik_importable()
    md = "\n".join(paths_table(p))
    assert f"{p['ours']['us_per_point']:.0f}" in md and f"{p['paths']} paths, {p['points']} points" in md
    rows = dict(__import__("mnn_cli.tools", fromlist=["_bench_rows"])._bench_rows(json.loads(res.stdout)))
    assert rows["paths_continuous"] == p["ours"]["continuous"]
