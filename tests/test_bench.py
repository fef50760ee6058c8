"""Tests for mnn_torch.bench and `mnn bench`: every figure is produced and finite.

No timing assertions: the numbers depend on the machine. The quick run uses
tiny sizes so it fits in CI.
"""

import json
import math

import pytest
import torch
from typer.testing import CliRunner

import mnn_torch.bench as bench_mod
from mnn_cli.main import app
from mnn_torch.bench import SIZES, bench_recurrence, machine_info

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
    assert assumed == bench_mod.NETWORK_10GBE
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
    from mnn_torch.bench import bench_batch_ik
    from mnn_torch.kinematics.planar import PlanarArm
    from mnn_torch.nn.model import MNN
    from mnn_torch.network_ik import query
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
    # targets solved the same fraction (the two agree to rounding: tests/test_fastsolve.py)
    assert rep["spatial_solver"] == "numba"
    assert rep["spatial_torch_hybrid_success"] == rep["spatial_hybrid_success"]
    ratio = rep["spatial_hybrid_solves_per_s"] / rep["spatial_torch_hybrid_solves_per_s"]
    assert rep["spatial_compiled_vs_torch_hybrid_speedup"] == pytest.approx(ratio)
    ratio = rep["spatial_cold_solves_per_s"] / rep["spatial_torch_cold_solves_per_s"]
    assert rep["spatial_compiled_vs_torch_cold_speedup"] == pytest.approx(ratio)
