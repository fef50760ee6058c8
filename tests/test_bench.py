"""Tests for mnn_torch.bench and `mnn bench`: every figure is produced and finite.

No timing assertions: the numbers depend on the machine. The quick run uses
tiny sizes so it fits in CI.
"""

import json
import math

import pytest
import torch
from typer.testing import CliRunner

from cli.main import app
from mnn_torch.bench import bench_recurrence, machine_info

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
    assert all(numeric[k] > 0 for k in ("recurrence_speedup", "queries_per_s", "latency_us_median", "dataset_build_s"))
    assert 0.0 <= rep["hybrid_success"] <= 1.0 and 0.0 <= rep["cold_success"] <= 1.0
    assert any(k.startswith("recurrence_speedup_k") for k in rep)
    m = rep["machine"]
    assert m["cores"] >= 1 and m["torch"] == torch.__version__ and m["torch_threads"] >= 1
    assert not (tmp_path / "cache").exists()  # the bench builds its sets without the cache
    assert torch.get_num_threads() == threads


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


def test_bench_quick_spatial_section_reports_every_figure_finite(tmp_path, monkeypatch):
    monkeypatch.setenv("MNN_CACHE", str(tmp_path / "cache"))
    res = CliRunner().invoke(app, ["bench", "--quick", "--spatial", "--no-planar", "--json"])
    assert res.exit_code == 0, res.output
    rep = json.loads(res.stdout)
    missing = [k for k in SPATIAL if not isinstance(rep.get(k), (int, float))]
    assert not missing
    assert all(math.isfinite(rep[k]) and rep[k] >= 0 for k in SPATIAL)
    assert 0.0 <= rep["spatial_hybrid_success"] <= 1.0 and 0.0 <= rep["spatial_cold_success"] <= 1.0
    assert rep["spatial_hybrid_vs_cold_speedup"] == pytest.approx(rep["spatial_cold_s"] / rep["spatial_hybrid_s"])
    assert "recurrence_speedup" not in rep  # --no-planar
