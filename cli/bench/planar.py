"""The planar sections of `mnn bench`: the paper's arm (configs/paper.yaml), measured on the CPU
this runs on (:func:`run_planar`; machine info is part of the result).

- recurrence: the memory-neuron recurrence (paper section 3, docs/paper.md
  section 2) forward + backward, the reference step loop
  (:func:`memory_loop`) against the doubling scan (:func:`memory_scan`), for
  K = 1000 and 10000 steps, 15 channels, B = 1, float64 (the training dtype).
  ``recurrence_speedup`` is loop time / scan time at the largest K.
- batched IK: 100k targets drawn area-uniformly from the paper's region
  (first quadrant of the annulus, ``Sector.from_config``), z = 0, q0 = the
  model's home posture. The network (float32, one batched static-map pass,
  :func:`mnn_torch.runtime.query.static_map`) against batched
  :func:`solve_extended` from the fixed start q = home (float64, tol 1e-10):
  ``batch_ik_speedup`` = solver time / network time, ``queries_per_s`` of the
  network.
- hybrid vs cold Newton on the same targets: the network's q refined by
  Newton (:func:`mnn_torch.runtime.query.query` with ``refine=True``) against the
  cold start from home. Iteration medians, the fraction converged to 1e-10,
  and ``hybrid_solves_per_s`` (network + refinement, batched).
- streaming latency of one query at B = 1 with the memory state carried:
  ``model.step`` (float32, ``torch.inference_mode``) is ``latency_us_*``;
  the same step traced with TorchScript, in the lean numpy path
  (:class:`mnn_torch.export.NumpyStep`, float64) and, when onnxruntime is
  installed, through the exported ONNX graph, under their own keys.
- ``dataset_build_s``: building the paper's training and test sets from
  scratch (``use_cache=False``).
- ``animate_gifs_s``: ``mnn eval --animate``'s drawing for the singular
  preset, the three E3 GIFs and their filmstrips (:mod:`mnn_torch.paper.animate`),
  of runs made beforehand (not timed) on the ideal plant with the exact
  inverse standing in for the network (wall and this process's CPU
  seconds, the latter less sensitive to a busy machine); ``animate_frames``
  per GIF.
- ``ddp``: data-parallel training (:mod:`.ddp`).

The model is trained in-process (300 Goldstein iterations with the L-BFGS
direction on the paper config, float64; its SSE is reported) unless a
checkpoint is given. ``quick=True`` shrinks every size so the run takes a few
seconds (for CI; its numbers are not meaningful as performance figures).
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from mnn_torch.config import config_from_dict, load_config
from mnn_torch.data.build import build_datasets
from mnn_torch.data.regions import Sector, default_home
from mnn_torch.kinematics.planar import PlanarArm
from mnn_torch.runtime.query import query, resolve_static_mode, static_map
from mnn_torch.nn.memory import memory_loop, memory_scan
from mnn_torch.solve.newton import solve_extended

from .common import REPO_PAPER, SIZES, machine_info, paper_config, timeit, train_model
from .ddp import bench_ddp, large_config


def bench_recurrence(ks=(1000, 10000), channels: int = 15, batch: int = 1, dtype=torch.float64) -> dict:
    """Forward + backward of h_k = a h_(k-1) + b_k: loop vs scan, per K."""
    gen = torch.Generator().manual_seed(0)
    out = {}
    for K in ks:
        theta = torch.randn(channels, generator=gen, dtype=dtype).requires_grad_(True)
        b = torch.randn(batch, K, channels, generator=gen, dtype=dtype).requires_grad_(True)
        h0 = torch.zeros(batch, channels, dtype=dtype)

        def run(fn):
            def go():
                theta.grad = b.grad = None
                h = fn(torch.sigmoid(theta), b, h0)
                (h * h).sum().backward()

            return go

        loop_s = timeit(run(memory_loop), 3 if K <= 2000 else 2)
        scan_s = timeit(run(memory_scan), 20)
        out[K] = {"loop_ms": 1e3 * loop_s, "scan_ms": 1e3 * scan_s, "speedup": loop_s / scan_s}
    return out


def _latency(fn: Callable[[], object], calls: int) -> tuple[float, float]:
    """(median, p99) in microseconds of single calls, after 200 warm-up calls."""
    for _ in range(min(200, calls)):
        fn()
    clock = time.perf_counter_ns
    ts = np.empty(calls)
    for i in range(calls):
        t0 = clock()
        fn()
        ts[i] = clock() - t0
    return float(np.median(ts)) / 1e3, float(np.percentile(ts, 99)) / 1e3


def bench_latency(model: torch.nn.Module, calls: int) -> dict:
    """Streaming single-query latency, state carried, for each step path."""
    import copy

    from mnn_torch.export import NumpyStep, StepModule

    out = {}
    m32 = copy.deepcopy(model).float().eval()
    u = torch.tensor([[1.0, 2.0] + [0.0] * (m32.n_in - 2)], dtype=torch.float32)
    holder = [m32.init_state(1, torch.float32)]

    def eager():
        _, holder[0] = m32.step(u, holder[0])

    with torch.inference_mode():
        out["latency_us_median"], out["latency_us_p99"] = _latency(eager, calls)

    with torch.no_grad():
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            traced = torch.jit.trace(StepModule(m32), (u, *m32.init_state(1, torch.float32)), check_trace=False)
            traced = torch.jit.optimize_for_inference(torch.jit.freeze(traced.eval()))
    ts_state = [list(m32.init_state(1, torch.float32))]

    def scripted():
        _, *ts_state[0] = traced(u, *ts_state[0])

    with torch.inference_mode():
        out["latency_torchscript_us_median"], out["latency_torchscript_us_p99"] = _latency(scripted, calls)

    ns = NumpyStep.from_model(model)
    un = u[0].double().numpy()
    np_state = [ns.init_state()]

    def lean():
        _, np_state[0] = ns.step(un, np_state[0])

    out["latency_numpy_us_median"], out["latency_numpy_us_p99"] = _latency(lean, calls)
    out.update(_onnxruntime_latency(model, u, calls))
    return out


def _onnxruntime_latency(model: torch.nn.Module, u: torch.Tensor, calls: int) -> dict:
    """The step through the exported ONNX graph in onnxruntime, state carried (``latency_onnxruntime_us_*``);
    empty where onnxruntime is not installed."""
    out = {}
    try:
        import onnxruntime  # noqa: F401
    except ImportError:
        return out
    from mnn_torch.export import export_onnx, onnx_session

    with tempfile.TemporaryDirectory() as tmp:
        export_onnx(model, Path(tmp) / "step.onnx")
        sess = onnx_session(Path(tmp) / "step.onnx")
    names = [i.name for i in sess.get_inputs()]
    feed = {name: np.zeros((1, i.shape[1]), dtype=np.float32) for name, i in zip(names, sess.get_inputs())}
    feed["u"] = u.numpy()

    def ort():
        res = sess.run(None, feed)
        for name, value in zip(names[1:], res[1:]):
            feed[name] = value

    out["latency_onnxruntime_us_median"], out["latency_onnxruntime_us_p99"] = _latency(ort, calls)
    return out


def cold_and_hybrid(m32, arm, x: torch.Tensor, home: torch.Tensor, backend: str = "auto"):
    """Exact solves of the targets x to 1e-10, timed: Newton cold from home, and
    the network's answer refined by Newton (``backend``: solve_extended's).
    Returns (cold, cold_s, hybrid, hybrid_s, hybrid_ok)."""
    # one small solve first, so that neither time includes loading (or compiling) a kernel
    query(m32, arm, x[:64], q0=home, refine=True, tol=1e-10, backend=backend)
    t0 = time.perf_counter()
    cold = solve_extended(arm, x, home, q0=home, tol=1e-10, backend=backend)
    cold_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    hyb = query(m32, arm, x, q0=home, refine=True, tol=1e-10, backend=backend)
    hybrid_s = time.perf_counter() - t0
    return cold, cold_s, hyb, hybrid_s, hyb.reachable & (hyb.residual <= 1e-10)


def bench_batch_ik(model: torch.nn.Module, arm: PlanarArm, x: torch.Tensor, home: torch.Tensor) -> dict:
    """Network vs cold Newton vs hybrid (network + Newton) on the same targets."""
    import copy

    B = x.shape[0]
    m32 = copy.deepcopy(model).float().eval()
    u32 = torch.cat([x, torch.zeros(B, arm.r, dtype=x.dtype)], -1).float()
    with torch.inference_mode():
        net_s = timeit(lambda: static_map(m32, u32), 5)
        q_net = static_map(m32, u32).double()
    pos = torch.linalg.vector_norm(arm.fk(q_net) - x, dim=-1)

    cold, cold_s, hyb, hybrid_s, hyb_ok = cold_and_hybrid(m32, arm, x, home)
    return {
        "targets": B,
        "network_s": net_s,
        "queries_per_s": B / net_s,
        "network_position_error_m_median": float(pos.median()),
        "cold_s": cold_s,
        "batch_ik_speedup": cold_s / net_s,
        "cold_iters_median": float(cold.iterations.double().median()),
        "cold_iters_max": int(cold.iterations.max()),
        "cold_success": float(cold.converged.double().mean()),
        "cold_solves_per_s": B / cold_s,
        "hybrid_s": hybrid_s,
        "hybrid_iters_median": float(hyb.iterations.double().median()),
        "hybrid_iters_max": int(hyb.iterations.max()),
        "hybrid_success": float(hyb_ok.double().mean()),
        "hybrid_solves_per_s": B / hybrid_s,
        "hybrid_vs_cold_speedup": cold_s / hybrid_s,
    }


def _planar_model(ckpt, cfg, train_ds, test_ds, iterations: int):
    """(model, arm, home, the config of the targets' region, the model's source record): the
    checkpoint's where one is given, else a model trained in-process on the paper config."""
    if ckpt is not None:
        from mnn_torch.runtime.network_ik import load_network_ik

        solver = load_network_ik(ckpt, dtype="float64")
        model, arm, home = solver.model, solver.arm, solver.home
        region_cfg = solver.cfg
        source = {"source": str(ckpt), "sse": solver.info.get("sse"), "sset": solver.info.get("sset")}
    else:
        model, source = train_model(cfg, train_ds, test_ds, iterations)
        arm = PlanarArm.from_config(cfg.arm)
        home = torch.tensor(train_ds.meta.get("home") or default_home(arm.n), dtype=torch.float64)
        region_cfg = cfg
    return model, arm, home, region_cfg, source


def run_planar(quick, ckpt, progress) -> dict:
    """The planar sections of the module docstring in one run, with the machine it ran on."""
    sizes = SIZES["quick" if quick else "full"]
    say = progress or (lambda name: None)
    cfg, cfg_source = paper_config()
    if quick:
        from mnn_torch.config import config_to_dict

        d = config_to_dict(cfg)
        d["data"].update(train_points=sizes["train_points"], test_points=sizes["test_points"])
        cfg = config_from_dict(d)
    result = {"quick": bool(quick), "config": cfg_source, "machine": machine_info()}
    result.update({k: v for k, v in result["machine"].items() if k in ("cores", "torch", "torch_threads")})
    load = result["machine"]["load_average_1m"]
    result["busy"] = bool(load is not None and load > (result["machine"]["cores_usable"] or 1))

    say("dataset build")
    with tempfile.TemporaryDirectory() as cache:
        t0 = time.perf_counter()
        train_ds, test_ds, _ = build_datasets(cfg, cache_dir=Path(cache), use_cache=False)
        result["dataset_build_s"] = time.perf_counter() - t0
    result["dataset_points"] = {"train": len(train_ds), "test": len(test_ds)}

    say("model")
    model, arm, home, region_cfg, result["model"] = _planar_model(ckpt, cfg, train_ds, test_ds, sizes["train_iter"])
    result["model"]["static_map"] = resolve_static_mode(model, "auto")

    say("recurrence")
    rec = bench_recurrence(sizes["recurrence_k"])
    for K, r in rec.items():
        result[f"recurrence_loop_ms_k{K}"] = r["loop_ms"]
        result[f"recurrence_scan_ms_k{K}"] = r["scan_ms"]
        result[f"recurrence_speedup_k{K}"] = r["speedup"]
    result["recurrence_speedup"] = rec[max(rec)]["speedup"]

    say("batched IK")
    sector = Sector.from_config(region_cfg)
    x = torch.as_tensor(sector.sample(np.random.default_rng(0), sizes["targets"]), dtype=torch.float64)
    result.update(bench_batch_ik(model, arm, x, home))

    say("latency")
    result["latency_calls"] = sizes["latency_calls"]
    result.update(bench_latency(model, sizes["latency_calls"]))

    say("data-parallel")
    result["ddp"] = bench_ddp(large_config(), sizes["ddp_points"], sizes["ddp_iter"], sizes["ddp_repeats"])

    say("animations")
    result.update(bench_animate(quick))
    result["machine"]["load_average_1m_end"] = machine_info()["load_average_1m"]
    return result


def bench_animate(quick: bool = False) -> dict:
    """Seconds to draw the singular preset's three E3 GIFs and filmstrips (runs made first, not timed)."""
    from mnn_torch.paper.animate import animate_case, filmstrip_case, frame_indices
    from mnn_torch.paper.control import exact_inverse, initial_posture, make_controllers, run_case

    from mnn_torch.paper.config import eval_config

    cfg = load_config(REPO_PAPER.with_name("singular.yaml"))
    c = eval_config(cfg).control
    if quick:
        import dataclasses

        c = dataclasses.replace(c, dt=0.004, duration=0.3, hold=0.1)
    arm = PlanarArm.from_config(cfg.arm)
    home = torch.tensor(default_home(arm.n), dtype=torch.float64)
    runs = []
    for case in c.cases:
        q_start, _ = initial_posture(arm, torch.tensor(case.start, dtype=torch.float64), home)
        res = run_case(arm, case, c, make_controllers(arm, c, ik_fn=exact_inverse(arm, q_start)), home)
        runs.append(res)
    with tempfile.TemporaryDirectory() as out:
        t0, c0 = time.perf_counter(), time.process_time()
        for res in runs:
            animate_case(arm, res.traces, Path(out) / f"anim_{res.name}.gif", title=res.name)
            filmstrip_case(arm, res.traces, Path(out) / f"filmstrip_{res.name}.png", title=res.name)
        seconds, cpu = time.perf_counter() - t0, time.process_time() - c0
    steps = max(len(s.t) for s in runs[0].traces.values())
    return {"animate_gifs_s": seconds, "animate_gifs_cpu_s": cpu, "animate_frames": int(len(frame_indices(steps)))}
