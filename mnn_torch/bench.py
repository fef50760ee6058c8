"""Performance figures of the implementation, measured in one run (`mnn bench`).

What is measured (all on the CPU this runs on; machine info is part of the
result):

- recurrence: the memory-neuron recurrence (paper section 3, docs/paper.md
  section 2) forward + backward, the reference step loop
  (:func:`memory_loop`) against the doubling scan (:func:`memory_scan`), for
  K = 1000 and 10000 steps, 15 channels, B = 1, float64 (the training dtype).
  ``recurrence_speedup`` is loop time / scan time at the largest K.
- batched IK: 100k targets drawn area-uniformly from the paper's region
  (first quadrant of the annulus, ``Sector.from_config``), z = 0, q0 = the
  model's home posture. The network (float32, one batched static-map pass,
  :func:`mnn_torch.network_ik.static_map`) against batched
  :func:`solve_extended` from the fixed start q = home (float64, tol 1e-10):
  ``batch_ik_speedup`` = solver time / network time, ``queries_per_s`` of the
  network.
- hybrid vs cold Newton on the same targets: the network's q refined by
  Newton (:func:`mnn_torch.network_ik.query` with ``refine=True``) against the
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
- ``ddp`` (:func:`bench_ddp`): data-parallel training (mnn_torch.train.distributed)
  on the large preset (configs/large.yaml, 30-30 network) with its training
  set raised to 200k points (planar), Goldstein/L-BFGS in float64: iterations
  per second of 1 rank x 2 threads against 2 ranks x 1 thread (gloo over
  loopback), the all-reduce share of an iteration, the all-reduce latency,
  time at the model's size and bandwidth, and the projection to 8 machines.

- spatial (``spatial=True``, ``mnn bench --spatial``): the Franka Panda pose
  task (configs/panda-pose.yaml, m = 6, r = 1). 100k targets (quick: 2000)
  drawn from the preset's region (position uniform in the box, orientation
  uniform in the 30 degree axis-angle ball), z = 0, q0 = home. Exact
  redundancy-resolved solves: the network's q refined by Newton to 1e-10
  (:func:`mnn_torch.network_ik.query`, ``refine=True``: plain Newton steps,
  damped after a rejection; the cold retry from home included) against the
  batched damped Newton (:func:`solve_extended`'s default) cold from home:
  ``spatial_hybrid_solves_per_s``, ``spatial_cold_solves_per_s``, their
  ratio, iteration medians and success fractions (converged to 1e-10 inside
  the joint limits; targets whose solution lies beyond a limit fail both).
  ``spatial_network_s`` is the network pass alone, in query's blocks of
  ``network_ik.NET_BLOCK`` targets. ``spatial_solver`` says which Newton loop ran (``numba``, the compiled one
  of :mod:`mnn_torch.solve.fast`, where installed); with it, the torch loop
  runs on the same targets too (``spatial_torch_*``) and
  ``spatial_compiled_vs_torch_hybrid_speedup`` / ``..._cold_speedup`` are
  the ratios. Each timing follows one small warm-up solve (kernel loading).
  The network is ``spatial_ckpt`` when given (e.g. the trained preset), else
  trained in-process (a small MLP, a few hundred iterations: a weak warm
  start; its position error is reported). Also
  :func:`mnn_torch.bench.bench_chain`: FK + Jacobian rows/s of our chain
  against pytorch_kinematics on the same batch.

- workspace (``workspace=True``, ``mnn bench --workspace``; ``--workspace-ckpt`` a seeded
  Panda checkpoint of configs/panda-workspace.yaml, else a tiny one trained in-process:
  2000 points, a 32-32 MLP, 20 iterations): :func:`bench_workspace`. 2000 targets
  (quick: 24), poses of postures uniform inside the joint limits, from two seed sets (the
  checkpoint's home; postures uniform inside the limits): the network + Newton
  (``NetworkIK.solve(seed=..., refine=True)``, batched and one call at a time over the first
  200) against damped Newton from the seed alone; solved = pose error (position m and
  orientation rad) <= 1e-10 inside the limits by the arm's FK (also at 1e-6 and 1e-5);
  routes, iteration medians and p95, |q - seed| medians. Seeded steps (targets within 5 cm
  and 10 degrees of a random seed's pose): the network alone's errors, the refined solves.
  TRAC-IK (``pytracik``, the ``peers`` extra; else ``trac_ik`` says skipped), Speed and
  Distance, 5 ms timeout, epsilon 1e-5, on the first 1000 targets of each set, its chain
  checked against ours (joints, limits, FK to 1e-9), and the ratios of this run. TRAC-IK
  stops at its timeout: on a busy machine (``busy``) it finds fewer answers.

The model is trained in-process (300 Goldstein iterations with the L-BFGS
direction on the paper config, float64; its SSE is reported) unless a
checkpoint is given. ``quick=True`` shrinks every size so the run takes a few
seconds (for CI; its numbers are not meaningful as performance figures).
"""

from __future__ import annotations

import math
import os
import platform
import tempfile
import time
from pathlib import Path
from typing import Callable, Optional, Sequence

import numpy as np
import torch

from .config import Config, config_from_dict, load_config
from .data.regions import Sector, default_home
from .data.build import build_datasets
from .kinematics.planar import PlanarArm
from .kinematics.arms import make_arm
from .kinematics.chain import SerialChain
from .kinematics.urdf import panda_urdf_path
from .nn.memory import memory_loop, memory_scan
from .network_ik import RETRY_STALL, network_pass, query, resolve_static_mode, static_map
from .peers import (TRACIK_EPSILON, TRACIK_SKIPPED, TRACIK_TIMEOUT_S, FdToStderr, one_call_latency,  # noqa: F401
                    tracik_available, tracik_solver, workspace_solved)
from .solve.newton import solve_extended

__all__ = ["SIZES", "WORKSPACE_SIZES", "WORKSPACE_TOLS", "bench_animate", "bench_batch_ik", "bench_ddp", "bench_latency",
           "bench_recurrence", "bench_spatial", "bench_workspace", "figures", "machine_info", "paper_config", "run_bench",
           "train_workspace_network", "bench_criteria", "criteria_figures", "workspace_figures", "workspace_solved", "workspace_table", "workspace_targets"]

#: Problem sizes of a full run and of ``quick``.
SIZES = {
    "full": {"recurrence_k": (1000, 10000), "targets": 100_000, "latency_calls": 20_000, "train_iter": 300,
             "train_points": None, "test_points": None, "ddp_points": 200_000, "ddp_iter": 3, "ddp_repeats": 200,
             "spatial_train_points": 4000, "spatial_train_iter": 300},
    "quick": {"recurrence_k": (100, 1000), "targets": 2_000, "latency_calls": 2_000, "train_iter": 10,
              "train_points": 60, "test_points": 30, "ddp_points": 200, "ddp_iter": 2, "ddp_repeats": 20,
              "spatial_train_points": 200, "spatial_train_iter": 10},
}

_REPO_PAPER = Path(__file__).resolve().parents[1] / "configs" / "paper.yaml"
_REPO_PANDA_POSE = Path(__file__).resolve().parents[1] / "configs" / "panda-pose.yaml"


def machine_info() -> dict:
    """Cores, CPU model, torch/numpy/python versions and torch's thread count."""
    cpu = platform.processor() or ""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    try:
        usable = len(os.sched_getaffinity(0))
    except AttributeError:
        usable = os.cpu_count()
    try:  # other load on the machine makes every timing here slower
        load = round(os.getloadavg()[0], 2)
    except (AttributeError, OSError):
        load = None
    return {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "cores_usable": usable,
        "torch_threads": torch.get_num_threads(),
        "torch_interop_threads": torch.get_num_interop_threads(),
        "torch": torch.__version__,
        "numpy": np.__version__,
        "python": platform.python_version(),
        "platform": platform.platform(),
        "load_average_1m": load,
    }


def paper_config() -> tuple[Config, str]:
    """The repository's configs/paper.yaml when present, else the config defaults
    (which are the paper's E1 setup). Returns (config, where it came from)."""
    if _REPO_PAPER.exists():
        return load_config(_REPO_PAPER), str(_REPO_PAPER)
    return config_from_dict({"name": "paper"}), "mnn_torch.config defaults (paper E1)"


def _large_config() -> Config:
    """configs/large.yaml (the largest preset: 30-30 network) when present, else the paper config."""
    path = _REPO_PAPER.parent / "large.yaml"
    return load_config(path) if path.exists() else paper_config()[0]


def _timeit(fn: Callable[[], object], repeats: int) -> float:
    """Median wall time of ``repeats`` calls (seconds), after one warm-up call."""
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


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

        loop_s = _timeit(run(memory_loop), 3 if K <= 2000 else 2)
        scan_s = _timeit(run(memory_scan), 20)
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

    from .export import NumpyStep, StepModule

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

    try:
        import onnxruntime  # noqa: F401
    except ImportError:
        return out
    from .export import export_onnx, onnx_session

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


def _cold_and_hybrid(m32, arm, x: torch.Tensor, home: torch.Tensor, backend: str = "auto"):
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
        net_s = _timeit(lambda: static_map(m32, u32), 5)
        q_net = static_map(m32, u32).double()
    pos = torch.linalg.vector_norm(arm.fk(q_net) - x, dim=-1)

    cold, cold_s, hyb, hybrid_s, hyb_ok = _cold_and_hybrid(m32, arm, x, home)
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


def _train_model(cfg: Config, train_ds, test_ds, iterations: int):
    from .config import config_to_dict
    from .train.trainer import train

    d = config_to_dict(cfg)
    d["train"].update(optimizer="goldstein", direction="lbfgs", max_iter=iterations, dtype="float64",
                      checkpoint_every=max(iterations, 1), patience=max(iterations, 1), batch_points=None,
                      epochs_per_iteration=1, time_limit_s=None)
    tcfg = config_from_dict(d)
    with tempfile.TemporaryDirectory() as tmp:
        result = train(tcfg, train_ds, test_ds, tmp, make_plot=False)
    return result.model.eval(), {"source": f"trained in-process: {iterations} Goldstein (L-BFGS direction) iterations",
                                 "sse": result.summary["sse"], "sset": result.summary["sset"],
                                 "train_s": result.summary["wall_s"]}


def _panda_pose_config() -> Config:
    """configs/panda-pose.yaml when present, else the same task written inline."""
    if _REPO_PANDA_POSE.exists():
        return load_config(_REPO_PANDA_POSE)
    return config_from_dict({
        "name": "panda-pose",
        "arm": {"urdf": "package://mnn_torch/robots/panda.urdf", "tip_link": "panda_link8", "task": "pose"},
        "data": {"region": {"kind": "box", "half_size": [0.2, 0.2, 0.2], "max_angle_deg": 30},
                 "home": [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785], "q0_mode": "fixed", "paths": "random",
                 "step": 0.02, "z_range": [-0.01, 0.01]},
        "model": {"kind": "mlp", "hidden": [64, 64]},
        "eval": {"line": None},
    })


def bench_spatial(model: torch.nn.Module, arm, x: torch.Tensor, home: torch.Tensor, chain_batch: int) -> dict:
    """Exact pose solves/s: network + Newton vs cold Newton from home (same targets), and bench_chain."""
    import copy


    B = x.shape[0]
    m32 = copy.deepcopy(model).float().eval()
    u32 = torch.cat([x, torch.zeros(B, arm.r, dtype=x.dtype)], -1).float()
    with torch.inference_mode():
        net_s = _timeit(lambda: network_pass(m32, u32), 3)  # query's pass, in its blocks
        q_net = network_pass(m32, u32).double()
    errs = arm.task_errors(q_net, x)

    from .solve.fast import loop_for

    solver = loop_for(arm, x.dtype, x.device)
    cold, cold_s, hyb, hybrid_s, hyb_ok = _cold_and_hybrid(m32, arm, x, home)
    out = {
        "spatial_solver": solver,
        "spatial_targets": B,
        "spatial_network_s": net_s,
        "spatial_network_position_error_m_median": float(errs["position"].median()),
        "spatial_network_orientation_error_deg_median": math.degrees(float(errs["orientation"].median())),
        "spatial_cold_s": cold_s,
        "spatial_cold_iters_median": float(cold.iterations.double().median()),
        "spatial_cold_success": float(cold.converged.double().mean()),
        "spatial_cold_solves_per_s": B / cold_s,
        "spatial_hybrid_s": hybrid_s,
        "spatial_hybrid_iters_median": float(hyb.iterations.double().median()),
        "spatial_hybrid_success": float(hyb_ok.double().mean()),
        "spatial_hybrid_solves_per_s": B / hybrid_s,
        "spatial_hybrid_vs_cold_speedup": cold_s / hybrid_s,
    }
    if solver == "numba":  # the torch reference loop on the same targets, in the same run
        tcold, tcold_s, thyb, thybrid_s, thyb_ok = _cold_and_hybrid(m32, arm, x, home, backend="torch")
        out.update({
            "spatial_torch_cold_solves_per_s": B / tcold_s,
            "spatial_torch_hybrid_solves_per_s": B / thybrid_s,
            "spatial_torch_hybrid_success": float(thyb_ok.double().mean()),
            "spatial_compiled_vs_torch_hybrid_speedup": thybrid_s / hybrid_s,
            "spatial_compiled_vs_torch_cold_speedup": tcold_s / cold_s,
        })
    chain = bench_chain(batch=chain_batch, repeats=3)
    out.update({
        "chain_batch": chain["batch"],
        "chain_fk_jacobian_rows_per_s": chain["ours_rows_per_s"],
        "chain_extended_jacobian_rows_per_s": chain["ours_extended_jacobian_rows_per_s"],
        "pytorch_kinematics_rows_per_s": chain["pk_rows_per_s"],
        "chain_vs_pytorch_kinematics_speedup": chain["speedup_vs_pk"],
    })
    return out


def _spatial_section(quick: bool, spatial_ckpt, say) -> dict:
    from .data.regions import Box, home_posture
    from .kinematics.arms import make_arm
    from .kinematics.rotations import pose_code

    sizes = SIZES["quick" if quick else "full"]
    if spatial_ckpt is not None:
        from .network_ik import load_network_ik

        solver = load_network_ik(spatial_ckpt, dtype="float64")
        model, arm, home, cfg = solver.model, solver.arm, solver.home, solver.cfg
        if arm.task != "pose":
            raise ValueError(f"{spatial_ckpt}: the spatial bench needs a pose-task checkpoint, got task {arm.task!r}")
        src = {"source": str(spatial_ckpt), "sse": solver.info.get("sse"), "sset": solver.info.get("sset")}
    else:
        from .config import config_to_dict

        d = config_to_dict(_panda_pose_config())
        d["data"].update(train_points=sizes["spatial_train_points"], test_points=sizes["spatial_train_points"] // 4)
        d["model"].update(kind="mlp", hidden=[32, 32])
        cfg = config_from_dict(d)
        say("spatial dataset")
        with tempfile.TemporaryDirectory() as cache:
            train_ds, test_ds, _ = build_datasets(cfg, cache_dir=Path(cache), use_cache=False)
        say("spatial model")
        model, src = _train_model(cfg, train_ds, test_ds, sizes["spatial_train_iter"])
        arm = make_arm(cfg.arm)
        home = torch.tensor(home_posture(cfg, arm), dtype=torch.float64)
    box = Box.from_config(cfg, arm, home.tolist())
    rng = np.random.default_rng(0)
    P = torch.as_tensor(box.sample(rng, sizes["targets"]))
    R = torch.as_tensor(box.sample_rotation(rng, sizes["targets"]))
    x = pose_code(P, R)
    say("spatial solves")
    out = {"spatial_model": src}
    out.update(bench_spatial(model, arm, x, home, sizes["targets"]))
    return out


def run_bench(quick: bool = False, ckpt: Optional[str | Path] = None,
              progress: Optional[Callable[[str], None]] = None, threads: Optional[int] = None,
              spatial: bool = False, spatial_ckpt: Optional[str | Path] = None, planar: bool = True,
              workspace: bool = False, workspace_ckpt: Optional[str | Path] = None, criteria: bool = False,
              criteria_ckpts: Sequence[str | Path] = (), paths: bool = False,
              paths_ckpt: Optional[str | Path] = None, collision: bool = False,
              collision_ckpt: Optional[str | Path] = None) -> dict:
    """All figures of the module docstring in one run. Returns one flat-ish dict.

    ``threads`` sets torch's intra-op thread count for the run (restored
    after); None keeps torch's default. On a machine that is busy with other
    work (``machine.load_average_1m`` above the core count), multi-threaded
    kernels can be many times slower than single-threaded ones, because a
    parallel region waits for its slowest, descheduled thread; ``busy`` flags it.

    ``workspace`` (or a ``workspace_ckpt``, a seeded Panda checkpoint such as
    configs/panda-workspace.yaml's) adds the ``workspace`` section (:func:`bench_workspace`);
    ``criteria`` (or ``criteria_ckpts``, box pose networks trained with joint_limits or
    manipulability) the ``criteria`` section (:func:`bench_criteria`); ``paths`` the ``paths``
    section (:func:`mnn_torch.bench_paths.bench_paths`; ``paths_ckpt`` its seeded Panda network,
    else the workspace checkpoint's, else one trained as the workspace section's); ``collision`` (or
    ``collision_ckpt``, a seeded Panda network) the ``collision`` section
    (:func:`mnn_torch.bench_collision.bench_collision`; else one trained as the workspace section's).
    """
    if threads is not None and (isinstance(threads, bool) or not isinstance(threads, int) or threads < 1):
        raise ValueError(f"threads must be a positive int, got {threads!r}")
    before = torch.get_num_threads()
    if threads is not None:
        torch.set_num_threads(threads)
    try:
        if planar:
            result = _run(quick, ckpt, progress)
        else:
            result = {"quick": bool(quick), "machine": machine_info()}
            result.update({k: v for k, v in result["machine"].items() if k in ("cores", "torch", "torch_threads")})
            load = result["machine"]["load_average_1m"]
            result["busy"] = bool(load is not None and load > (result["machine"]["cores_usable"] or 1))
        if spatial or spatial_ckpt is not None:
            result.update(_spatial_section(quick, spatial_ckpt, progress or (lambda name: None)))
        if workspace or workspace_ckpt is not None:
            result.update(_workspace_section(quick, workspace_ckpt, progress or (lambda name: None)))
        if paths or paths_ckpt is not None:
            result["paths"] = _paths_section(quick, paths_ckpt or workspace_ckpt, progress or (lambda name: None))
        if collision or collision_ckpt is not None:
            result["collision"] = _collision_section(quick, collision_ckpt, progress or (lambda name: None))
        if criteria or criteria_ckpts:
            (progress or (lambda name: None))("criteria")
            result["criteria"] = bench_criteria(24 if quick else 1000, ckpts=criteria_ckpts)
        return result
    finally:
        torch.set_num_threads(before)


def _run(quick, ckpt, progress) -> dict:
    sizes = SIZES["quick" if quick else "full"]
    say = progress or (lambda name: None)
    cfg, cfg_source = paper_config()
    if quick:
        from .config import config_to_dict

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
    if ckpt is not None:
        from .network_ik import load_network_ik

        solver = load_network_ik(ckpt, dtype="float64")
        model, arm, home = solver.model, solver.arm, solver.home
        region_cfg = solver.cfg
        result["model"] = {"source": str(ckpt), "sse": solver.info.get("sse"), "sset": solver.info.get("sset")}
    else:
        model, result["model"] = _train_model(cfg, train_ds, test_ds, sizes["train_iter"])
        arm = PlanarArm.from_config(cfg.arm)
        home = torch.tensor(train_ds.meta.get("home") or default_home(arm.n), dtype=torch.float64)
        region_cfg = cfg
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
    result["ddp"] = bench_ddp(_large_config(), sizes["ddp_points"], sizes["ddp_iter"], sizes["ddp_repeats"])

    say("animations")
    result.update(bench_animate(quick))
    result["machine"]["load_average_1m_end"] = machine_info()["load_average_1m"]
    return result


def bench_animate(quick: bool = False) -> dict:
    """Seconds to draw the singular preset's three E3 GIFs and filmstrips (runs made first, not timed)."""
    from .paper.animate import animate_case, filmstrip_case, frame_indices
    from .paper.control import exact_inverse, initial_posture, make_controllers, run_case

    from .paper.config import eval_config

    cfg = load_config(_REPO_PAPER.with_name("singular.yaml"))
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


def figures(result: dict) -> dict:
    """The numeric top-level figures (for tables and finiteness checks), and the headline
    figures of the workspace section (:func:`workspace_figures`) when it ran."""
    out = {k: v for k, v in result.items() if isinstance(v, (int, float)) and not isinstance(v, bool)}
    if isinstance(result.get("workspace"), dict):
        out.update(workspace_figures(result["workspace"]))
    if isinstance(result.get("criteria"), dict):
        out.update(criteria_figures(result["criteria"]))
    if isinstance(result.get("paths"), dict):
        from .bench_paths import paths_figures

        out.update(paths_figures(result["paths"]))
    if isinstance(result.get("collision"), dict):
        from .bench_collision import collision_figures

        out.update(collision_figures(result["collision"]))
    return out


def criteria_figures(cr: dict) -> dict:
    """The headline figures of a :func:`bench_criteria` result, flat (``criteria_*``)."""
    out = {}
    for name in CRITERIA_PEERS:
        sec = cr.get(name, {})
        for sname in ("exact", "network"):
            if sname in sec:
                out[f"criteria_{name}_{sname}_solved"] = sec[sname]["solved"]
                out[f"criteria_{name}_{sname}_solves_per_s"] = sec[sname]["solves_per_s"]
        for key, row in sec.items():
            if key.startswith("trac_ik_"):
                out[f"criteria_{name}_{key}_solves_per_s"] = row["solves_per_s"]
                for sname in ("exact", "network"):
                    vs = row.get(f"vs_{sname}")
                    if vs:
                        out[f"criteria_{name}_{sname}_at_least_{key}"] = vs["ours_at_least_theirs"]
                        out[f"criteria_{name}_{sname}_vs_{key}_solves_per_s"] = vs["ours_vs_theirs_solves_per_s"]
    return {k: v for k, v in out.items() if isinstance(v, (int, float)) and not isinstance(v, bool)}


def workspace_figures(ws: dict) -> dict:
    """The headline figures of a :func:`bench_workspace` result, flat (``workspace_*``); None-valued
    figures (nothing solved, TRAC-IK skipped) are left out."""
    out = {"workspace_targets": ws["targets"]}
    for name, sets in ws["seed_sets"].items():
        o, n = sets["ours"], sets["newton"]
        out.update({
            f"workspace_{name}_solved": o["solved"],
            f"workspace_{name}_reachable": o["reachable"],
            f"workspace_{name}_solves_per_s": o["solves_per_s"],
            f"workspace_{name}_solves_per_s_one_at_a_time": o["solves_per_s_one_at_a_time"],
            f"workspace_{name}_iters_median": o["iterations_median"],
            f"workspace_{name}_displacement_median": o["displacement_median"],
            f"workspace_{name}_from_network": o.get("from_network"),
            **({f"workspace_{name}_table_solves_per_s": sets["ours_table"]["solves_per_s"],
                f"workspace_{name}_table_reachable": sets["ours_table"]["reachable"]} if "ours_table" in sets else {}),
            f"workspace_{name}_newton_solved": n["solved"],
            f"workspace_{name}_newton_solves_per_s": n["solves_per_s"],
        })
    st = ws["seeded_steps"]
    out.update({
        "workspace_steps_network_position_error_mm_median": st["network_position_error_mm_median"],
        "workspace_steps_network_orientation_error_deg_median": st["network_orientation_error_deg_median"],
        "workspace_steps_solved": st["ours"]["solved"],
        "workspace_steps_iters_median": st["ours"]["iterations_median"],
        "workspace_steps_displacement_median": st["ours"]["displacement_median"],
        "workspace_steps_newton_iters_median": st["newton"]["iterations_median"],
    })
    sm = ws.get("stream")
    if sm:
        out.update({f"workspace_stream_{part}_{k}": sm[part][k] for part in ("refined", "network") for k in ("p50_us", "p99_us")})
        if sm.get("refined_vs_trac_ik_p99") is not None:
            out["workspace_stream_refined_vs_trac_ik_p99"] = sm["refined_vs_trac_ik_p99"]
    tk = ws.get("trac_ik", {})
    if "chain" in tk and "home" in tk:
        out["tracik_subset"] = tk["subset"]
        for name in ws["seed_sets"]:
            r = tk[name]
            for mode in ("speed", "distance"):
                out[f"tracik_{mode}_{name}_solved_1e-5"] = r[mode]["solved_at"][_tol_key(TRACIK_EPSILON)]
                out[f"tracik_{mode}_{name}_solves_per_s"] = r[mode]["solves_per_s"]
            out[f"workspace_{name}_vs_tracik_speed_solves_per_s"] = r["ours_batched_vs_speed_solves_per_s"]
        st = tk["seeded_steps"]
        out["tracik_distance_steps_displacement_median"] = st["distance"]["displacement_median"]
        out["workspace_steps_vs_tracik_distance_displacement"] = st["ours_vs_distance_displacement"]
    return {k: v for k, v in out.items() if isinstance(v, (int, float)) and not isinstance(v, bool)}


# ----------------------------------------------------------- data-parallel
#: Assumed figures of a real cluster network for the 8-machine projection
#: (10 GbE: ~50 us per message, 1.25 GB/s); loopback gives the best case.
NETWORK_10GBE = {"latency_s": 50e-6, "bandwidth_Bps": 1.25e9}


def _ddp_config(cfg: Config, points: Optional[int], iterations: int) -> Config:
    from .config import config_to_dict

    d = config_to_dict(cfg)
    if points is not None:
        d["data"]["train_points"] = points
    d["train"].update(optimizer="goldstein", direction="lbfgs", dtype="float64", device="cpu", max_iter=iterations,
                      checkpoint_every=iterations, patience=iterations + 1, target_sse=None, time_limit_s=None)
    return config_from_dict(d)


def _iteration_s(run_dir: Path) -> tuple[float, int, list]:
    """(seconds per iteration, evaluations, SSE per iteration) from metrics.csv:
    the wall_s of the last row is the time of all iterations (saves excluded)."""
    import csv

    with open(run_dir / "metrics.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    return float(rows[-1]["wall_s"]) / len(rows), sum(int(r["evals"]) for r in rows), [float(r["sse"]) for r in rows]


def _time_allreduce(numel: int, repeats: int) -> float:
    """Median seconds of one all-reduce of ``numel`` float64 on the current group."""
    import torch.distributed as dist

    t = torch.ones(numel, dtype=torch.float64)
    for _ in range(3):
        dist.all_reduce(t)
    times = []
    for _ in range(repeats):
        dist.barrier()
        t0 = time.perf_counter()
        dist.all_reduce(t)
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def _ddp_worker(cfg_dict: dict, train_ds, test_ds, out: str, repeats: int) -> Optional[dict]:
    """One rank of the 2 x 1-thread run, then the all-reduce micro-benchmarks."""
    import torch.distributed as dist

    from .train.distributed import init_from_env
    from .train.trainer import train

    torch.set_num_threads(1)
    comm = init_from_env()
    try:
        cfg = config_from_dict(cfg_dict)
        res = train(cfg, train_ds, test_ds, out, make_plot=False, comm=comm)
        numel = res.summary["parameters"] + 1  # the loss and every gradient, as the closure sends them
        small = _time_allreduce(1, repeats)
        model = _time_allreduce(numel, repeats)
        big_numel = 1 << 20  # 8 MiB
        big = _time_allreduce(big_numel, max(3, repeats // 20))
        if comm.rank != 0:
            return None
        return {"reduce_s": comm.reduce_s, "reduce_calls": comm.reduce_calls, "numel": numel,
                "small_s": small, "model_s": model, "big_s": big, "big_bytes": big_numel * 8}
    finally:
        dist.destroy_process_group()


def _ring_allreduce_s(ranks: int, nbytes: float, latency_s: float, bandwidth_Bps: float) -> float:
    """Ring all-reduce time: 2 (P-1) messages, each rank sends 2 (P-1)/P of the data."""
    return 2 * (ranks - 1) * latency_s + 2 * (ranks - 1) / ranks * nbytes / bandwidth_Bps


def bench_ddp(cfg: Config, points: Optional[int], iterations: int, repeats: int = 200) -> dict:
    """Goldstein/L-BFGS iterations per second, 1 rank x 2 threads against 2
    ranks x 1 thread (gloo, loopback) on the same set, config and seed, the
    all-reduce share of an iteration, the loopback all-reduce latency and
    bandwidth, and what they imply for 8 machines."""
    from torch.distributed.launcher.api import LaunchConfig, elastic_launch

    from .train.trainer import train

    dcfg = _ddp_config(cfg, points, iterations)
    with tempfile.TemporaryDirectory() as tmp:
        train_ds, test_ds, _ = build_datasets(dcfg, cache_dir=Path(tmp), use_cache=False)
        load_before = machine_info()["load_average_1m"]
        before = torch.get_num_threads()
        torch.set_num_threads(2)
        try:
            train(dcfg, train_ds, test_ds, Path(tmp) / "one", make_plot=False)
        finally:
            torch.set_num_threads(before)
        t1, evals1, sse1 = _iteration_s(Path(tmp) / "one")
        from .config import config_to_dict

        lc = LaunchConfig(min_nodes=1, max_nodes=1, nproc_per_node=2, rdzv_backend="c10d", rdzv_endpoint="localhost:0",
                          run_id=f"mnn-bench-{os.getpid()}", max_restarts=0, monitor_interval=0.1)
        net = elastic_launch(lc, _ddp_worker)(config_to_dict(dcfg), train_ds, test_ds, str(Path(tmp) / "two"), repeats)[0]
        t2, evals2, sse2 = _iteration_s(Path(tmp) / "two")
        load_after = machine_info()["load_average_1m"]
    reduce_per_iter = net["reduce_s"] / iterations
    # loopback: 2 ranks make one ring of 2 messages; alpha from the 1-value
    # all-reduce, beta from the 8 MiB one
    alpha = net["small_s"] / 2
    beta = net["big_bytes"] / max(net["big_s"] - 2 * alpha, 1e-12)
    evals_per_iter = evals2 / iterations
    compute_1 = 2 * (t2 - reduce_per_iter)  # one thread, the whole set, one iteration
    nbytes = net["numel"] * 8

    def projected(ranks: int, latency_s: float, bandwidth_Bps: float) -> float:
        # the E loss/gradient all-reduces plus 3 one-value ones (SSE, SSET, stop flags)
        comm = evals_per_iter * _ring_allreduce_s(ranks, nbytes, latency_s, bandwidth_Bps)
        comm += 3 * _ring_allreduce_s(ranks, 8, latency_s, bandwidth_Bps)
        return compute_1 / ranks + comm

    def speedup(latency_s, bandwidth_Bps):
        t8 = projected(8, latency_s, bandwidth_Bps)
        return {"iteration_s": t8, "speedup_vs_1_thread": compute_1 / t8,
                "allreduce_share": 1 - (compute_1 / 8) / t8}

    return {
        "set": {"train_points": len(train_ds), "sequences": len(train_ds.sequence_slices()),
                "hidden": list(dcfg.model.hidden), "parameters": net["numel"] - 1, "allreduce_bytes": nbytes},
        "iterations": iterations,
        "evaluations_per_iteration": evals_per_iter,
        "same_trajectory": evals1 == evals2 and all(math.isfinite(a) and math.isfinite(b) and abs(a - b) <= 1e-10 * max(abs(a), abs(b))
                                                  for a, b in zip(sse1, sse2)),
        "one_rank_two_threads_it_per_s": 1 / t1,
        "two_ranks_one_thread_it_per_s": 1 / t2,
        "two_ranks_vs_two_threads": t1 / t2,
        "allreduce_share": reduce_per_iter / t2,
        "allreduce_latency_us": 1e6 * net["small_s"],
        "allreduce_model_us": 1e6 * net["model_s"],
        "allreduce_bandwidth_GBps": beta / 1e9,
        "projection_8_machines": {
            "model": "t(P) = t_compute(1 thread)/P + (E + 3) ring all-reduces of 2(P-1) messages",
            "compute_1_thread_s": compute_1,
            "loopback": speedup(alpha, beta),
            "10GbE": {**speedup(NETWORK_10GBE["latency_s"], NETWORK_10GBE["bandwidth_Bps"]), "assumed": NETWORK_10GBE},
        },
        "conditions": {"load_average_1m_before": load_before, "load_average_1m_after": load_after,
                       "cores_usable": machine_info()["cores_usable"], "backend": "gloo", "dtype": "float64",
                       "optimizer": "goldstein/lbfgs"},
    }


def bench_chain(batch: int = 100_000, repeats: int = 3, urdf: Optional[str | Path] = None, tip_link: str = "panda_link8") -> dict:
    """FK + Jacobian rows/s of :class:`SerialChain` vs pytorch_kinematics on the same float64 batch.

    Both compute the tip pose and the 6 x n geometric Jacobian (ours: pose task
    ``fk_jacobian``, one pass; pytorch_kinematics: ``forward_kinematics`` +
    ``jacobian``, as a user calls them), and the Jacobian alone (``jacobian``
    each). Also ours: ``extended_jacobian`` and one Newton step's inputs
    (``extended_residual_and_jacobian``), pose task, q0 = home_default. Best of ``repeats``, wall clock. Returns a
    dict of rows/s, the ratios and the max FK position difference (m, the
    float32 constants of pytorch_kinematics); pytorch_kinematics missing ->
    its keys are None.
    """
    path = Path(urdf) if urdf is not None else panda_urdf_path()
    chain = SerialChain(path, tip_link, task="pose")
    lo, hi = chain.joint_limits()
    gen = torch.Generator().manual_seed(0)
    q = lo + (hi - lo) * torch.rand(batch, chain.n, generator=gen, dtype=torch.float64)

    def best(fn):
        t = math.inf
        for _ in range(repeats):
            t0 = time.perf_counter()
            fn()
            t = min(t, time.perf_counter() - t0)
        return t

    q0 = chain.home_default().expand_as(q)
    with torch.no_grad():
        t_ours = best(lambda: chain.fk_jacobian(q))
        t_ours_j = best(lambda: chain.jacobian(q))
        t_extj = best(lambda: chain.extended_jacobian(q, q0))
        t_ext = best(lambda: chain.extended_residual_and_jacobian(q, q0, chain.fk(q0), torch.zeros(chain.r, dtype=q.dtype)))
    out = {"batch": batch, "threads": torch.get_num_threads(), "ours_rows_per_s": batch / t_ours,
           "ours_jacobian_rows_per_s": batch / t_ours_j, "ours_extended_jacobian_rows_per_s": batch / t_extj,
           "ours_newton_step_rows_per_s": batch / t_ext,
           "pk_rows_per_s": None, "pk_jacobian_rows_per_s": None, "speedup_vs_pk": None,
           "jacobian_speedup_vs_pk": None, "pk_fk_max_diff_m": None}
    try:
        import pytorch_kinematics as pk
    except ImportError:
        return out
    pkc = pk.build_serial_chain_from_urdf(path.read_bytes(), tip_link).to(dtype=torch.float64)
    with torch.no_grad():
        t_pk = best(lambda: (pkc.forward_kinematics(q), pkc.jacobian(q)))
        t_pk_j = best(lambda: pkc.jacobian(q))
        p_pk = pkc.forward_kinematics(q).get_matrix()[:, :3, 3]
        diff = float((p_pk - chain.fk_pose(q)[0]).abs().max())
    out.update(pk_rows_per_s=batch / t_pk, pk_jacobian_rows_per_s=batch / t_pk_j, speedup_vs_pk=t_pk / t_ours,
               jacobian_speedup_vs_pk=t_pk_j / t_ours_j, pk_fk_max_diff_m=diff)
    return out


# ----------------------------------------------------------- whole workspace
#: The pose tolerances every solved fraction of the workspace section is given at (position m and
#: orientation rad both, inside the joint limits): 1e-10 is the exact solve; TRAC-IK stops at its
#: epsilon (1e-5 by default), so 1e-6 and 1e-5 are reported for everyone too.
WORKSPACE_TOLS = (1e-10, 1e-6, 1e-5)
#: The workspace section's sizes: targets, of which the first ``loop`` are solved one call at a
#: time and the first ``peer`` go to TRAC-IK (one call each, it has no batch).
WORKSPACE_SIZES = {"full": {"targets": 10000, "loop": 200, "peer": 1000, "solutions": 200},
                   "quick": {"targets": 24, "loop": 4, "peer": 24, "solutions": 3}}
#: ``solve(..., solutions=K)``'s K in the workspace section, and the random starts of its reference.
SOLUTIONS_K = 8
SOLUTIONS_REFERENCE_STARTS = 512
#: The seeded-steps targets: within 5 cm and 10 degrees of the seed's own pose.
WORKSPACE_STEP = (0.05, 10.0)

_REPO_PANDA_WORKSPACE = _REPO_PAPER.parent / "panda-workspace.yaml"


def _tol_key(tol: float) -> str:
    return f"{tol:.0e}"  # "1e-10", "1e-06", "1e-05"


def _fractions(arm, q, x) -> dict:
    """{tol key: solved fraction} at every :data:`WORKSPACE_TOLS`."""
    return {_tol_key(t): float(workspace_solved(arm, q, x, t).mean()) if len(x) else None for t in WORKSPACE_TOLS}


def _median(v) -> Optional[float]:
    v = np.asarray(v, dtype=np.float64)
    return float(np.median(v)) if v.size else None


def _p95(v) -> Optional[float]:
    v = np.asarray(v, dtype=np.float64)
    return float(np.percentile(v, 95)) if v.size else None


def workspace_targets(arm, home, n_targets: int, seed: int = 0) -> dict:
    """The workspace section's targets and seeds, numpy float64 (a fixed generator):
    ``q_target`` (N, n) uniform inside the limits, ``x`` their poses; seed sets ``home`` (n,) and
    ``random`` (N, n) uniform inside the limits; the seeded steps ``step_seed`` (N, n) uniform inside
    the limits and ``step_x`` within :data:`WORKSPACE_STEP` of their poses."""
    from .data.regions import Reach, uniform_postures

    rng = np.random.default_rng(seed)
    q_target = uniform_postures(arm, rng, n_targets)
    x = arm.fk(torch.as_tensor(q_target)).numpy()
    random_seed = uniform_postures(arm, rng, n_targets)
    step_seed = uniform_postures(arm, rng, n_targets)
    step_x = Reach(WORKSPACE_STEP[0], math.radians(WORKSPACE_STEP[1])).sample(rng, arm.fk(torch.as_tensor(step_seed)).numpy())
    return {"q_target": q_target, "x": x, "home": np.asarray(home, dtype=np.float64).copy(), "random": random_seed,
            "step_seed": step_seed, "step_x": step_x}


def _rows(seed: np.ndarray, n: int) -> np.ndarray:
    """(n, joints): one seed per target (a single seed repeated)."""
    return np.ascontiguousarray(np.broadcast_to(seed, (n, seed.shape[-1])) if seed.ndim == 1 else seed)


#: The routes whose answers start from a network (the seeded one's or the starts network's).
NETWORK_ROUTES = ("direct", "steps", "proposal")


def _ours(ik, x: np.ndarray, seed: np.ndarray, loop: int, **kw) -> tuple[dict, np.ndarray]:
    """The network + Newton (``ik.solve(refine=True, **kw)``) on targets x from seeds, batched, and
    the first ``loop`` one call each (:func:`one_call_latency`)."""
    arm, N = ik.arm, len(x)
    seeds = _rows(seed, N)
    ik.solve(x[:8], seed=seeds[:8], refine=True, tol=1e-10, **kw)  # warm-up (kernels, the compiled loop)
    t0 = time.perf_counter()
    res = ik.solve(x, seed=seeds, refine=True, tol=1e-10, **kw)
    batch_s = time.perf_counter() - t0
    one = one_call_latency(ik, x[:loop], seeds[:loop], **kw)
    q = res.q.cpu().numpy()
    ok = workspace_solved(arm, q, x)
    routes = res.route_names() or []
    from .seeded import ROUTES

    return {
        "solved": float(ok.mean()),
        "solved_at": _fractions(arm, q, x),
        "reachable": float(np.mean([s == "reachable" for s in res.status_names()])),
        "batch_s": batch_s,
        "solves_per_s": N / batch_s,
        "loop_targets": loop,
        "one_call": one,
        "solves_per_s_one_at_a_time": 1e3 / one["mean_ms"] if loop else None,
        "iterations_median": _median(res.iterations.numpy()),
        "iterations_p95": _p95(res.iterations.numpy()),
        "iterations_mean": float(res.iterations.double().mean()) if N else None,
        "routes": {r: int(sum(1 for v in routes if v == r)) for r in ROUTES},
        "from_network": float(np.mean([v in NETWORK_ROUTES for v in routes])) if N else None,
        "proposals_mean": float(res.proposals.double().mean()) if N and res.proposals is not None else None,
        "displacement_median": _median(res.displacement.numpy()[ok]),
        "max_joint_move_median": _median(res.max_joint_move.numpy()[ok]),
    }, q


def _newton(arm, x: np.ndarray, seed: np.ndarray) -> tuple[dict, np.ndarray]:
    """Damped Newton from the seed alone (phi measured from the seed) on the same targets."""
    N = len(x)
    xt = torch.as_tensor(x)
    st = torch.as_tensor(np.ascontiguousarray(_rows(seed, N)))
    solve_extended(arm, xt[:8], q_init=st[:8], q0=st[:8], z=None, tol=1e-10, max_iter=100, stall_patience=8)
    t0 = time.perf_counter()
    sol = solve_extended(arm, xt, q_init=st, q0=st, z=None, tol=1e-10, max_iter=100, stall_patience=8)
    dt = time.perf_counter() - t0
    q = sol.q.numpy()
    ok = workspace_solved(arm, q, x)
    return {
        "solved": float(ok.mean()),
        "solved_at": _fractions(arm, q, x),
        "converged": float(sol.converged.double().mean()),
        "batch_s": dt,
        "solves_per_s": N / dt,
        "iterations_median": _median(sol.iterations.numpy()),
        "iterations_p95": _p95(sol.iterations.numpy()),
        "displacement_median": _median(np.linalg.norm(q - _rows(seed, N), axis=-1)[ok]),
    }, q


def _tracik_chain(tk, arm, postures: np.ndarray) -> dict:
    """TRAC-IK's chain against ours: joint count, limits and FK on ``postures``."""
    lo, hi = (t.numpy() for t in arm.joint_limits())
    out = {"joints": int(tk.dof), "our_joints": int(arm.n)}
    if tk.dof != arm.n:
        out.update(same_joints=False, fk_agrees=False, note=f"TRAC-IK's chain has {tk.dof} joints, ours {arm.n}")
        return out
    tlo, thi = tk.joint_limits
    with np.errstate(invalid="ignore"):  # (an unlimited joint: inf on both sides is the same limit)
        gap = [np.where(np.asarray(a) == np.asarray(c), 0.0, np.abs(np.asarray(a) - np.asarray(c))) for a, c in ((tlo, lo), (thi, hi))]
    lim = float(max(np.nan_to_num(g, nan=np.inf).max() for g in gap))
    fk = 0.0
    for q in postures:
        p, R = tk.fk(np.ascontiguousarray(q))
        x = arm.fk(torch.as_tensor(q)).numpy()
        fk = max(fk, float(np.abs(p - x[:3]).max()), float(np.abs(R[:, 0] - x[3:6]).max()), float(np.abs(R[:, 1] - x[6:9]).max()))
    # KDL keeps the URDF's limits in single precision (1.7628 -> 1.76279998): equal to 1e-6
    out.update(same_joints=True, limits_max_diff=lim, same_limits=lim <= 1e-6, fk_postures=int(len(postures)),
               fk_max_diff=fk, fk_agrees=fk <= 1e-9)
    if not out["fk_agrees"]:
        out["note"] = f"TRAC-IK's FK differs from ours by {fk:.3g} (> 1e-9): its answers are checked with our FK"
    return out


def _tracik_run(tk, arm, x: np.ndarray, seed: np.ndarray) -> tuple[dict, np.ndarray]:
    """One TRAC-IK call per target (q or None); NaN rows where it found nothing."""
    from .kinematics.rotations import code_rotation

    N = len(x)
    seeds = np.ascontiguousarray(_rows(seed, N))
    P = np.ascontiguousarray(x[:, :3])
    R = code_rotation(torch.as_tensor(x)).numpy()
    q = np.full((N, arm.n), np.nan)
    tk.ik(P[0], R[0], seeds[0])  # warm-up
    ms = np.empty(N)
    for i in range(N):
        t0 = time.perf_counter()
        r = tk.ik(P[i], R[i], seeds[i])
        ms[i] = 1e3 * (time.perf_counter() - t0)
        if r is not None:
            q[i] = r
    dt = float(ms.sum()) / 1e3
    found = np.isfinite(q).all(-1)
    ok5 = workspace_solved(arm, q, x, TRACIK_EPSILON)
    return {
        "targets": N,
        "found": float(found.mean()),
        "solved": float(workspace_solved(arm, q, x).mean()),
        "solved_at": _fractions(arm, q, x),
        "loop_s": dt,
        "solves_per_s": N / dt,
        "one_call": {"calls": N, "p50_ms": float(np.percentile(ms, 50)), "p99_ms": float(np.percentile(ms, 99)),
                     "mean_ms": float(ms.mean())},
        "displacement_median": _median(np.linalg.norm(q - seeds, axis=-1)[ok5]),
    }, q


def _ratio(a, b) -> Optional[float]:
    return a / b if a is not None and b not in (None, 0) else None


def bench_workspace(ik, n_targets: int = 2000, loop_targets: int = 200, peer_targets: int = 1000, seed: int = 0,
                    tracik: bool = True, arrays: Optional[dict] = None, say: Optional[Callable[[str], None]] = None,
                    solution_targets: int = 0) -> dict:
    """The whole-workspace figures of a seeded Panda network ``ik`` (a :class:`NetworkIK`), beside
    Newton from the seed alone and TRAC-IK (when ``pytracik`` imports).

    Targets (:func:`workspace_targets`): ``n_targets`` poses of postures uniform inside the limits,
    from two seed sets (``home``: ``ik.home``; ``random``: postures uniform inside the limits), and
    the seeded steps (targets within 5 cm / 10 degrees of a random seed's pose). A target is solved
    where the answer's pose error (position m and orientation rad) is <= 1e-10 inside the limits, by
    the arm's FK (:func:`workspace_solved`); ``solved_at`` gives the fractions at every
    :data:`WORKSPACE_TOLS`. ``solves_per_s``: targets per second of the run (solved or not).
    The first ``loop_targets`` are also solved one call each, and the first ``peer_targets`` go to
    TRAC-IK (Speed and Distance, 5 ms timeout, epsilon 1e-5; one call each). |q - seed| medians
    (rad, Euclidean) are over the solved targets (TRAC-IK's over those solved to its 1e-5).
    ``solution_targets``: the first that many targets from the random seeds also solved with
    ``solutions=8`` beside :func:`reference_solutions` (:func:`bench_solutions`).

    ``arrays``: a dict filled with the targets (:func:`workspace_targets`) and every answer q
    (keys ``"<set>/<solver>"``), for checks; the returned dict is JSON-ready. Collision checking
    is off here whatever the checkpoint's config says (TRAC-IK checks none; the collision section
    measures it: :mod:`mnn_torch.bench_collision`).
    """
    from .seeded import ROUTES

    say = say or (lambda name: None)
    ik = ik.unchecked()
    arm = ik.arm
    if arm.task != "pose":
        raise ValueError(f"the workspace bench needs a pose-task network, got task {arm.task!r}")
    N = int(n_targets)
    loop, peer = min(N, int(loop_targets)), min(N, int(peer_targets))
    t = workspace_targets(arm, ik.home.numpy(), N, seed)
    keep = arrays if arrays is not None else {}
    keep.update(t)
    x = t["x"]
    m = machine_info()
    out = {"conditions": {"cores_usable": m["cores_usable"], "torch_threads": m["torch_threads"],
                          "load_average_1m_start": m["load_average_1m"]},
           "targets": N, "loop_targets": loop, "seed": seed, "seeded": bool(ik.seeded),
           "tolerances": [_tol_key(v) for v in WORKSPACE_TOLS], "seed_sets": {}}
    for name in ("home", "random"):
        say(f"workspace: seeds {name}")
        ours, q = _ours(ik, x, t[name], loop)
        keep[f"{name}/ours"] = q
        newton, qn = _newton(arm, x, t[name])
        keep[f"{name}/newton"] = qn
        out["seed_sets"][name] = {"ours": ours, "newton": newton}
        if getattr(ik, "starts", None) is not None:  # the same route with the table in the network's place
            say(f"workspace: seeds {name}, table starts only")
            table, qt = _ours(ik, x, t[name], loop, learned_starts=False)
            keep[f"{name}/table"] = qt
            out["seed_sets"][name]["ours_table"] = table

    say("workspace: seeded steps")
    sx, ss = t["step_x"], t["step_seed"]
    net = ik.solve(sx, seed=ss, refine=False)
    e = arm.task_errors(net.q, torch.as_tensor(sx))
    keep["steps/network"] = net.q.numpy()
    ref = ik.solve(sx, seed=ss, refine=True, tol=1e-10)
    qr = ref.q.numpy()
    keep["steps/ours"] = qr
    ok = workspace_solved(arm, qr, sx)
    newton, qn = _newton(arm, sx, ss)
    keep["steps/newton"] = qn
    out["seeded_steps"] = {
        "targets": N,
        "reach_m": WORKSPACE_STEP[0],
        "reach_deg": WORKSPACE_STEP[1],
        "network_position_error_mm_median": 1e3 * float(e["position"].median()),
        "network_orientation_error_deg_median": math.degrees(float(e["orientation"].median())),
        "ours": {"solved": float(ok.mean()), "solved_at": _fractions(arm, qr, sx),
                 "reachable": float(np.mean([v == "reachable" for v in ref.status_names()])),
                 "one_call": one_call_latency(ik, sx[:loop], ss[:loop]),
                 "routes": {r: int(sum(1 for v in (ref.route_names() or []) if v == r)) for r in ROUTES},
                 "iterations_median": _median(ref.iterations.numpy()),
                 "displacement_median": _median(np.linalg.norm(qr - ss, axis=-1)[ok])},
        "newton": {"solved": newton["solved"], "solved_at": newton["solved_at"],
                   "iterations_median": newton["iterations_median"], "displacement_median": newton["displacement_median"]},
    }
    if solution_targets:
        say("workspace: every solution")
        S = min(N, int(solution_targets))
        out["solutions"], arr = bench_solutions(ik, x[:S], t["random"][:S])
        keep.update(arr)
    out["trac_ik"] = _workspace_tracik(ik, t, keep, out, peer, say) if tracik else {"skipped": "not requested"}
    out["conditions"]["load_average_1m_end"] = machine_info()["load_average_1m"]
    return out


def reference_solutions(arm, x: np.ndarray, seeds: np.ndarray, starts: int, seed: int = 0) -> list:
    """The distinct minima of phi(.; seed) among the solutions of F(q; seed) = (x, 0) that damped Newton
    reaches from ``starts`` postures uniform inside the limits per target (the pose, phi measured
    from the start, then F from it; inside the limits to 1e-10), those within
    :data:`~mnn_torch.seeded.SOLUTION_TOL` of one another counted once, classified by
    :func:`~mnn_torch.solve.pose.optimum_kind`. Returns, per target, an (M, n) array in order of phi."""
    from .data.regions import uniform_postures
    from .seeded import SOLUTION_TOL
    from .solve.pose import optimum_kind

    rng = np.random.default_rng(seed)
    out = []
    for i in range(len(x)):
        start = torch.as_tensor(uniform_postures(arm, rng, starts))
        xs = torch.as_tensor(x[i]).expand(starts, -1)
        sd = torch.as_tensor(seeds[i]).expand(starts, -1)
        pose = solve_extended(arm, xs, start, q0=start, tol=1e-10, stall_patience=8)
        fin = solve_extended(arm, xs, pose.q, q0=sd, tol=1e-10, stall_patience=8)
        q = fin.q[pose.converged & fin.converged]
        kept = []
        for row in q:
            if all(float((row - k).abs().max()) > SOLUTION_TOL for k in kept):
                kept.append(row)
        if not kept:
            out.append(np.zeros((0, arm.n)))
            continue
        Q = torch.stack(kept)
        kind = optimum_kind(arm, Q, sd[:len(Q)], xs[:len(Q)])
        Q = Q[kind == 1]
        out.append(Q[torch.argsort(arm.criterion(Q, sd[:len(Q)]), stable=True)].numpy())
    return out


def bench_solutions(ik, x: np.ndarray, seeds: np.ndarray, k: int = SOLUTIONS_K,
                    reference_starts: int = SOLUTIONS_REFERENCE_STARTS) -> tuple[dict, dict]:
    """``ik.solve(x, seed=seeds, refine=True, solutions=k)`` beside :func:`reference_solutions` on the
    same targets: the minima found per target, and the share of the reference's k lowest minima
    ours holds (within 1e-6 rad). Returns (figures, arrays)."""
    ik.solve(x[:2], seed=seeds[:2], refine=True, solutions=k)  # warm-up (the compiled call)
    t0 = time.perf_counter()
    res = ik.solve(x, seed=seeds, refine=True, solutions=k)
    ours_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    ref = reference_solutions(ik.arm, x, seeds, reference_starts)
    ref_s = time.perf_counter() - t0
    sol = res.solutions
    count, kinds = sol.count.numpy(), sol.optimum.numpy()
    minima = [sol.q[i, :count[i]].numpy()[kinds[i, :count[i]] == 1] for i in range(len(x))]
    wanted = found = extra = 0
    for mine, theirs in zip(minima, ref):
        top = theirs[:k]
        wanted += len(top)
        found += sum(1 for r in top if len(mine) and np.abs(mine - r).max(-1).min() <= 1e-6)
        extra += sum(1 for q in mine if not len(theirs) or np.abs(theirs - q).max(-1).min() > 1e-6)
    return {
        "targets": int(len(x)), "k": k, "reference_starts": reference_starts,
        "ours_s": ours_s, "reference_s": ref_s, "time_ratio": _ratio(ours_s, ref_s),
        "ours_solutions_mean": float(count.mean()), "ours_minima_mean": float(np.mean([len(m) for m in minima])),
        "reference_minima_mean": float(np.mean([len(r) for r in ref])),
        "reference_top_k": wanted, "found_of_reference_top_k": found, "recall": _ratio(found, wanted),
        "ours_minima_not_in_reference": extra,
    }, {"solutions/ours": sol.q.numpy(), "solutions/count": count}


def _workspace_tracik(ik, t: dict, keep: dict, out: dict, peer: int, say) -> dict:
    """TRAC-IK (Speed and Distance) on the first ``peer`` targets of each set, and the ratios."""
    if not tracik_available():
        return {"skipped": TRACIK_SKIPPED}
    say("workspace: TRAC-IK")
    arm = ik.arm
    # the arm's own chain (the Panda's where the arm does not say which URDF it is)
    model = getattr(arm, "model", None)
    urdf = Path(model.urdf) if getattr(model, "urdf", None) else panda_urdf_path()
    base, tip = (model.base_link, model.tip_link) if getattr(model, "urdf", None) else ("panda_link0", "panda_link8")
    solvers = {mode.lower(): tracik_solver(mode, urdf, base, tip) for mode in ("Speed", "Distance")}
    from .data.regions import uniform_postures

    chain = _tracik_chain(solvers["speed"], arm, uniform_postures(arm, np.random.default_rng(seed=7), 5))
    res = {"urdf": str(urdf), "base_link": base, "tip_link": tip, "timeout_s": TRACIK_TIMEOUT_S, "epsilon": TRACIK_EPSILON,
           "subset": peer, "chain": chain}
    if not (chain["same_joints"] and chain["fk_agrees"]):  # (another chain's answers would be judged as ours)
        res["skipped"] = chain["note"]
        return res
    x = t["x"][:peer]
    for name in ("home", "random"):
        seed = t[name] if t[name].ndim == 1 else t[name][:peer]
        ours = out["seed_sets"][name]["ours"]
        r = {"ours_solved_on_subset": _fractions(arm, keep[f"{name}/ours"][:peer], x)}
        for mode, tk in solvers.items():
            r[mode], keep[f"{name}/trac_ik_{mode}"] = _tracik_run(tk, arm, x, seed)
        r["ours_batched_vs_speed_solves_per_s"] = _ratio(ours["solves_per_s"], r["speed"]["solves_per_s"])
        r["ours_one_at_a_time_vs_speed_solves_per_s"] = _ratio(ours["solves_per_s_one_at_a_time"], r["speed"]["solves_per_s"])
        res[name] = r
    sx, ss = t["step_x"][:peer], t["step_seed"][:peer]
    qo = keep["steps/ours"][:peer]
    r = {"ours_solved_on_subset": _fractions(arm, qo, sx)}
    for mode, tk in solvers.items():
        r[mode], keep[f"steps/trac_ik_{mode}"] = _tracik_run(tk, arm, sx, ss)
    # |q - seed| on the targets both solved (ours to 1e-10, TRAC-IK Distance to its 1e-5)
    both = workspace_solved(arm, qo, sx) & workspace_solved(arm, keep["steps/trac_ik_distance"], sx, TRACIK_EPSILON)
    d_ours = _median(np.linalg.norm(qo - ss, axis=-1)[both])
    d_tk = _median(np.linalg.norm(keep["steps/trac_ik_distance"] - ss, axis=-1)[both])
    r.update(both_solved=int(both.sum()), ours_displacement_median_both=d_ours, distance_displacement_median_both=d_tk,
             ours_vs_distance_displacement=_ratio(d_ours, d_tk))
    res["seeded_steps"] = r
    return res


def _workspace_config() -> Config:
    """configs/panda-workspace.yaml shrunk for a few seconds' training (2000 points, a 32-32 MLP,
    20 iterations, no time limit, the starts network left to :func:`train_workspace_network`)."""
    overrides = ["data.train_points=2000", "data.test_points=200", "model.hidden=[32, 32]", "train.max_iter=20",
                 "train.time_limit_s=null", "train.checkpoint_every=20", "model.starts.time_s=0"]
    return load_config(_REPO_PANDA_WORKSPACE, overrides)


#: The quick bench's starts network (a few hundred steps: enough for most far targets).
QUICK_STARTS = dict(heads=4, hidden=[64, 64], points=20000, max_steps=300)


def train_workspace_network():
    """A tiny seeded Panda network trained in-process (:func:`_workspace_config`) with a small
    starts network (:data:`QUICK_STARTS`), as a NetworkIK, and its source record."""
    from .network_ik import load_network_ik
    from .starts import StartsSettings, train_starts
    from .train.trainer import train

    cfg = _workspace_config()
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        train_ds, test_ds, _ = build_datasets(cfg, cache_dir=Path(tmp) / "cache", use_cache=False)
        result = train(cfg, train_ds, test_ds, Path(tmp) / "run", make_plot=False)
        ik = load_network_ik(Path(tmp) / "run" / "best.ckpt")
        settings = StartsSettings(**QUICK_STARTS)
        ik.starts = train_starts(ik.arm, settings)
        seconds = time.perf_counter() - t0
    return ik, {"source": f"trained in-process: configs/panda-workspace.yaml, {cfg.data.train_points} points, "
                          f"hidden {list(cfg.model.hidden)}, {cfg.train.max_iter} iterations",
                "sse": result.summary["sse"], "sset": result.summary["sset"], "train_s": seconds,
                "starts": {"heads": settings.heads, "hidden": settings.hidden, **settings.report}}


def _paths_section(quick: bool, ckpt, say) -> dict:
    from .bench_paths import bench_paths

    ik, src = _seeded_network(ckpt, say, "paths")
    out = bench_paths(ik, quick=quick, say=say)
    out["model"] = src
    return out


def _seeded_network(ckpt, say, section: str):
    """(the NetworkIK of ``ckpt``, else of a tiny seeded network trained here; its source)."""
    from .network_ik import load_network_ik

    if ckpt is not None:
        return load_network_ik(ckpt), {"source": str(ckpt)}
    say(f"{section} model")
    return train_workspace_network()


def _collision_section(quick: bool, ckpt, say) -> dict:
    from .bench_collision import bench_collision

    ik, src = _seeded_network(ckpt, say, "collision")
    out = bench_collision(ik, quick=quick, say=say)
    out["model"] = src
    return out


def _workspace_section(quick: bool, workspace_ckpt, say) -> dict:
    sizes = WORKSPACE_SIZES["quick" if quick else "full"]
    if workspace_ckpt is not None:
        from .network_ik import load_network_ik

        ik = load_network_ik(workspace_ckpt)  # as mnn_torch.load: the stored dtype
        src = {"source": str(workspace_ckpt), "sse": ik.info.get("sse"), "sset": ik.info.get("sset"),
               "starts": (ik.info.get("starts") or {}).get("trained")}
    else:
        say("workspace model")
        ik, src = train_workspace_network()
    out = bench_workspace(ik, sizes["targets"], sizes["loop"], sizes["peer"], say=say, solution_targets=sizes.get("solutions", 0))
    out["model"] = src
    say("control-tick latency")
    out["stream"] = bench_stream(ik, 200 if quick else 5000)
    return {"workspace": out}


def bench_stream(ik, calls: int = 5000, seed: int = 0) -> dict:
    """One control-tick call on one thread (:func:`~mnn_torch.solve.stream.stream_latency`): the
    compiled network + Newton to 1e-10, the network alone, and TRAC-IK Speed on the same path
    from the previous answer (one call per target, when pytracik imports; Speed returns at its
    first solution, Distance always runs to its timeout)."""
    from .solve.stream import stream_latency, stream_path

    out = {"refined": stream_latency(ik, calls, seed, refine=True), "network": stream_latency(ik, calls, seed, refine=False)}
    if not tracik_available() or getattr(ik.arm, "model", None) is None:
        out["trac_ik"] = {"skipped": "pytracik is not installed (pip install 'mnn-torch[peers]')"}
        return out
    from .kinematics.rotations import code_rotation

    arm = ik.arm
    tk = tracik_solver("Speed", arm.model.urdf, arm.model.base_link, arm.model.tip_link)
    x = stream_path(ik, ik.home.numpy(), calls, 0.003, seed)
    P, R = np.ascontiguousarray(x[:, :3]), code_rotation(torch.as_tensor(x)).numpy()
    q = ik.home.numpy().astype(np.float64)
    us, found = np.empty(calls), np.zeros(calls, dtype=bool)
    for k in range(calls):
        t0 = time.perf_counter_ns()
        r = tk.ik(P[k], R[k], q)
        us[k] = (time.perf_counter_ns() - t0) / 1e3
        if r is not None:
            q, found[k] = np.asarray(r, dtype=np.float64), True
    out["trac_ik"] = {"solver": "Speed", "timeout_s": TRACIK_TIMEOUT_S, "epsilon": TRACIK_EPSILON, "calls": calls,
                      "p50_us": float(np.percentile(us, 50)), "p99_us": float(np.percentile(us, 99)),
                      "found": float(found.mean())}
    out["refined_vs_trac_ik_p99"] = _ratio(out["trac_ik"]["p99_us"], out["refined"]["p99_us"])
    return out


def _cell(v, fmt: str = "{:.4g}") -> str:
    return "-" if v is None else fmt.format(v)


def workspace_table(ws: dict) -> str:
    """The workspace section of a bench result (``result["workspace"]``) as markdown tables:
    the whole workspace from both seed sets, ours beside Newton from the seed and TRAC-IK, then
    the seeded steps. Every figure is the run's."""
    tk = ws.get("trac_ik", {})
    have_tk = "home" in tk
    at = lambda d, tol: (d.get("solved_at") or {}).get(tol)  # noqa: E731
    pct = lambda v: _cell(None if v is None else 100 * v, "{:.2f}%")  # noqa: E731
    L = [f"{ws['targets']} pose targets (joint angles uniform inside the limits, then FK); TRAC-IK on the first "
         f"{tk.get('subset', 0) if have_tk else 0} (Speed and Distance, 5 ms, epsilon 1e-5, one call each). "
         "Solved: the pose to the tolerance inside the limits, checked with the arm's FK.", "",
         "| seeds | solver | solved at 1e-10 | at 1e-5 | solves/s | iterations (median) | median abs(q - seed) (rad) |",
         "|---|---|---|---|---|---|---|"]
    for name in ("home", "random"):
        s = ws["seed_sets"][name]
        o, n = s["ours"], s["newton"]
        L.append(f"| {name} | network + Newton (batched) | {pct(o['solved'])} | {pct(at(o, '1e-05'))} | "
                 f"{_cell(o['solves_per_s'], '{:.0f}')} | {_cell(o['iterations_median'])} | {_cell(o['displacement_median'], '{:.3g}')} |")
        L.append(f"| {name} | network + Newton (one call per target) | | | {_cell(o['solves_per_s_one_at_a_time'], '{:.0f}')} | | |")
        tb = s.get("ours_table")
        if tb:
            L.append(f"| {name} | the same, table starts only (batched) | {pct(tb['solved'])} | {pct(at(tb, '1e-05'))} | "
                     f"{_cell(tb['solves_per_s'], '{:.0f}')} | {_cell(tb['iterations_median'])} | "
                     f"{_cell(tb['displacement_median'], '{:.3g}')} |")
        L.append(f"| {name} | Newton from the seed alone | {pct(n['solved'])} | {pct(at(n, '1e-05'))} | "
                 f"{_cell(n['solves_per_s'], '{:.0f}')} | {_cell(n['iterations_median'])} | {_cell(n.get('displacement_median'), '{:.3g}')} |")
        if have_tk:
            for mode in ("speed", "distance"):
                r = tk[name][mode]
                L.append(f"| {name} | TRAC-IK {mode.capitalize()} | {pct(r['solved'])} | {pct(at(r, '1e-05'))} | "
                         f"{_cell(r['solves_per_s'], '{:.0f}')} | | {_cell(r.get('displacement_median'), '{:.3g}')} |")
    routes = "; ".join(f"seeds {name}: " + ", ".join(f"{r} {c}" for r, c in ws["seed_sets"][name]["ours"]["routes"].items())
                       for name in ("home", "random"))
    L += ["", "How our batched answers were found (direct and steps: the seeded network's; proposal: the starts "
          f"network's; restart: the fixed table): {routes}."]
    L += _starts_lines(ws)
    L += ["", *_one_call_table(ws)]
    st = ws["seeded_steps"]
    o, n = st["ours"], st["newton"]
    L += ["", f"Seeded steps: {st['targets']} targets within {st['reach_m']} m and {st['reach_deg']} degrees of a seed "
          "uniform inside the limits.", "",
          "| solver | solved at 1e-10 | at 1e-5 | iterations (median) | median abs(q - seed) (rad) |", "|---|---|---|---|---|",
          f"| network alone: median error {st['network_position_error_mm_median']:.3g} mm, "
          f"{st['network_orientation_error_deg_median']:.3g} degrees | | | | |",
          f"| network + Newton | {pct(o['solved'])} | {pct(at(o, '1e-05'))} | {_cell(o['iterations_median'])} | "
          f"{_cell(o['displacement_median'], '{:.3g}')} |",
          f"| Newton from the seed alone | {pct(n['solved'])} | {pct(at(n, '1e-05'))} | {_cell(n['iterations_median'])} | "
          f"{_cell(n.get('displacement_median'), '{:.3g}')} |"]
    if have_tk:
        for mode in ("speed", "distance"):
            r = tk["seeded_steps"][mode]
            L.append(f"| TRAC-IK {mode.capitalize()} | {pct(r['solved'])} | {pct(at(r, '1e-05'))} | | "
                     f"{_cell(r.get('displacement_median'), '{:.3g}')} |")
        s = tk["seeded_steps"]
        L += ["", f"On the {s['both_solved']} seeded-step targets both solved, our median abs(q - seed) is "
              f"{_cell(s['ours_vs_distance_displacement'], '{:.3f}')}x TRAC-IK Distance's; batched, ours runs at "
              f"{_cell(tk['home']['ours_batched_vs_speed_solves_per_s'], '{:.2f}')}x TRAC-IK Speed's solves/s (seed home) and "
              f"{_cell(tk['random']['ours_batched_vs_speed_solves_per_s'], '{:.2f}')}x (random seeds)."]
    else:
        L += ["", f"TRAC-IK: {tk.get('skipped', 'not run')}"]
    so = ws.get("solutions")
    if so:
        L += ["", f"Every solution (`solutions={so['k']}`, the first {so['targets']} targets, random seeds): ours "
              f"{so['ours_minima_mean']:.3g} minima of phi per target in {1e3 * so['ours_s'] / so['targets']:.3g} ms a target; "
              f"the reference (Newton from {so['reference_starts']} random starts per target) {so['reference_minima_mean']:.3g} "
              f"in {1e3 * so['reference_s'] / so['targets']:.3g} ms. Ours holds {pct(so['recall'])} of the reference's "
              f"{so['k']} lowest-phi minima ({so['found_of_reference_top_k']} of {so['reference_top_k']}) in "
              f"{_cell(so['time_ratio'], '{:.3f}')}x its time; {so['ours_minima_not_in_reference']} of ours are minima the "
              "reference missed."]
    sm = ws.get("stream")
    if sm:
        r, nw, tr = sm["refined"], sm["network"], sm.get("trac_ik", {})
        L += ["", f"One control-tick call ({r['calls']} calls along a path of poses {r['step_mm']:.1f} mm apart, the seed "
              f"the last answer, one thread, {r['backend']}): network + Newton to 1e-10 p50 {r['p50_us']:.0f} us, "
              f"p99 {r['p99_us']:.0f} us ({100 * r['converged']:.1f}% converged); the network alone p50 "
              f"{nw['p50_us']:.0f} us, p99 {nw['p99_us']:.0f} us"
              + (f"; TRAC-IK {tr['solver']} from the last answer p50 {tr['p50_us']:.0f} us, p99 {tr['p99_us']:.0f} us." if "p99_us" in tr
                 else ".")]
    c = ws.get("conditions", {})
    L += ["", f"Machine: {c.get('cores_usable')} cores, {c.get('torch_threads')} torch threads, load average "
          f"{c.get('load_average_1m_start')} at the start and {c.get('load_average_1m_end')} at the end; "
          f"model: {ws.get('model', {}).get('source', '-')}."]
    return "\n".join(L)


def _starts_lines(ws: dict) -> list:
    """The learned starts against the table in the workspace table: from the network, the optimum
    reached (status reachable), iterations, as markdown lines (none without a table-only run)."""
    pct = lambda v: _cell(None if v is None else 100 * v, "{:.1f}%")  # noqa: E731
    parts = []
    for name in ("home", "random"):
        o, tb = ws["seed_sets"][name]["ours"], ws["seed_sets"][name].get("ours_table")
        if not tb:
            return []
        parts.append(f"seeds {name}: {pct(o['from_network'])} of the targets solved from a network's answer against "
                     f"{pct(tb['from_network'])} with the table's; the optimum measured from the seed reached (reachable) "
                     f"on {pct(o['reachable'])} against {pct(tb['reachable'])}; Newton iterations median "
                     f"{_cell(o['iterations_median'])} (mean {_cell(o.get('iterations_mean'), '{:.1f}')}) against "
                     f"{_cell(tb['iterations_median'])} (mean {_cell(tb.get('iterations_mean'), '{:.1f}')}); "
                     f"{_cell(_ratio(o['solves_per_s'], tb['solves_per_s']), '{:.2f}')}x the solves/s")
    trained = (ws.get("model") or {}).get("starts") or {}
    net = f" ({trained.get('heads')} heads, hidden {trained.get('hidden')})" if trained else ""
    return ["", f"Learned starts{net} against the same route with the table in their place: " + "; ".join(parts) + "."]


def _one_call_table(ws: dict) -> list:
    """One target per ``solve()`` call on one thread: ours (far targets from both seed sets, and the
    seeded steps) beside TRAC-IK Speed's call on the same targets, as markdown lines."""
    tk = ws.get("trac_ik", {})
    ms = lambda d, k: _cell((d or {}).get(k), "{:.3g}")  # noqa: E731
    L = [f"One target per call through `solve()` (one thread; ours on the first {ws['loop_targets']} targets of each set, "
         f"TRAC-IK Speed on its first {tk.get('subset', 0) if 'home' in tk else 0}): milliseconds per call.", "",
         "| targets | ours p50 | ours p99 | TRAC-IK Speed p50 | TRAC-IK Speed p99 |", "|---|---|---|---|---|"]
    rows = [(f"whole workspace, seeds {name}", ws["seed_sets"][name]["ours"].get("one_call"), name) for name in ("home", "random")]
    rows.append((f"within {ws['seeded_steps']['reach_m']} m of the seed", ws["seeded_steps"]["ours"].get("one_call"), "seeded_steps"))
    for label, ours, key in rows:
        theirs = (tk.get(key) or {}).get("speed", {}).get("one_call")
        L.append(f"| {label} | {ms(ours, 'p50_ms')} | {ms(ours, 'p99_ms')} | {ms(theirs, 'p50_ms')} | {ms(theirs, 'p99_ms')} |")
    return L


def workspace_headline(ws: dict) -> str:
    """The README's short form of :func:`workspace_table`: ours beside TRAC-IK Speed from both seed
    sets, the seeded steps and the control-tick call, every figure the run's."""
    tk = ws.get("trac_ik", {})
    pct = lambda v: _cell(None if v is None else 100 * v, "{:.2f}%")  # noqa: E731
    L = [f"{ws['targets']} pose targets uniform over the joint ranges; solved: the pose to the tolerance inside the limits.", "",
         "| seeds | ours (network + Newton, batched): solved at 1e-10, solves/s | TRAC-IK Speed: solved at 1e-5, solves/s |",
         "|---|---|---|"]
    for name in ("home", "random"):
        o = ws["seed_sets"][name]["ours"]
        r = tk.get(name, {}).get("speed")
        theirs = "-" if r is None else f"{pct((r.get('solved_at') or {}).get('1e-05'))}, {_cell(r['solves_per_s'], '{:.0f}')}"
        L.append(f"| {name} | {pct(o['solved'])}, {_cell(o['solves_per_s'], '{:.0f}')} | {theirs} |")
    st = ws["seeded_steps"]
    L += ["", f"Targets within {st['reach_m']} m / {st['reach_deg']} degrees of a seed: the network alone "
          f"{st['network_position_error_mm_median']:.3g} mm / {st['network_orientation_error_deg_median']:.3g} degrees "
          f"median, {pct(st['ours']['solved'])} solved exactly after Newton.", ""]
    one, theirs = ws["seed_sets"]["home"]["ours"].get("one_call"), tk.get("home", {}).get("speed", {}).get("one_call")
    if one and one.get("p50_ms") is not None:
        L += [f"One target per `solve()` call anywhere in the workspace (home seeds, one thread): p50 {one['p50_ms']:.2f} ms, "
              f"p99 {one['p99_ms']:.2f} ms" + (f"; TRAC-IK Speed p50 {theirs['p50_ms']:.2f} ms, p99 {theirs['p99_ms']:.2f} ms."
                                              if theirs else "."), ""]
    sm = ws.get("stream")
    if sm:
        r, tr = sm["refined"], sm.get("trac_ik", {})
        L.append(f"One control-tick call (network + Newton to 1e-10, one thread): p50 {r['p50_us']:.0f} us, p99 "
                 f"{r['p99_us']:.0f} us" + (f"; TRAC-IK {tr['solver']} p50 {tr['p50_us']:.0f} us, p99 {tr['p99_us']:.0f} us."
                                           if "p99_us" in tr else "."))
    return "\n".join(L) + "\n"


#: The criteria of the criteria section and, for each, the TRAC-IK modes beside it and their seed.
CRITERIA_PEERS = {"joint_limits": (("Distance",), "mid-range"), "manipulability": (("Manip1", "Manip2"), "home")}


#: Timed calls of each of our criteria solvers on the whole target set (their median is quoted).
CRITERIA_REPEATS = 3


def bench_criteria(n_targets: int = 1000, seed: int = 0, arrays: Optional[dict] = None,
                   ckpts: Sequence[str | Path] = ()) -> dict:
    """``arm.criterion: joint_limits`` beside TRAC-IK Distance (from the mid-range seed) and
    ``manipulability`` beside TRAC-IK Manip1 and Manip2 (from home), on ``n_targets`` pose
    targets of the Panda box preset's region (configs/panda-pose.yaml), per criterion
    (:func:`_criterion_section`): ``exact``, Newton on F (z = 0) from the best sample of phi
    along each target's self-motion manifold (:func:`~mnn_torch.solve.selfmotion.trace_best`);
    ``network``, a checkpoint of ``ckpts`` trained with that criterion, refined (Newton from its
    answer). Per solver: solved (the pose inside the limits, ours to 1e-10, TRAC-IK to 1e-5),
    solves/s (ours: the median of :data:`CRITERIA_REPEATS` calls on all targets after a warm-up one), the smallest joint-limit margin (rad) or the manipulability sqrt(det(J J^T)) and
    the smallest singular value of J; on the targets both solved, the fraction where ours is at
    least the peer's. ``arrays`` gets the targets and the answers (keys ``criterion/solver``)."""
    from .data.regions import Box
    from .kinematics.rotations import pose_code
    from .network_ik import load_network_ik

    base = load_config(_REPO_PANDA_POSE)
    home = torch.as_tensor(base.data.home, dtype=torch.float64)
    rng = np.random.default_rng(seed)
    box = Box.from_config(base, make_arm(base.arm), base.data.home)
    P, R = box.sample(rng, n_targets), box.sample_rotation(rng, n_targets)
    x = pose_code(torch.as_tensor(P), torch.as_tensor(R))
    nets = {}
    for path in ckpts:
        ik = load_network_ik(path, dtype="float64").unchecked()  # (TRAC-IK checks no collision)
        names = [c for c, _ in getattr(ik.arm, "criteria", ())]
        if len(names) != 1 or names[0] not in CRITERIA_PEERS or ik.arm.task != "pose" or ik.seeded:
            raise ValueError(f"{path}: the criteria bench takes box pose networks trained with one of "
                             f"{', '.join(CRITERIA_PEERS)}, this one has {' + '.join(names) or 'no criterion'}")
        nets[names[0]] = (ik, str(path))
    if arrays is not None:
        arrays["x"] = x.numpy()
    out = {"targets": n_targets, "region": "configs/panda-pose.yaml box"}
    for name in CRITERIA_PEERS:
        out[name] = _criterion_section(name, x, home, nets.get(name), arrays)
    return out


def _criterion_values(arm, name: str, q: np.ndarray) -> dict:
    """Per posture (rows of q): ``margin`` (joint_limits) or ``manipulability`` and ``sigma_min``."""
    if name == "joint_limits":
        return {"margin": _limit_margin(arm, q)}
    s = torch.linalg.svdvals(arm.jacobian(torch.as_tensor(np.nan_to_num(q)))).numpy()
    return {"manipulability": s.prod(-1), "sigma_min": s.min(-1)}


def _criterion_section(name: str, x: torch.Tensor, home: torch.Tensor, net, arrays: Optional[dict]) -> dict:
    """One criterion of :func:`bench_criteria`: our solvers, the TRAC-IK modes, the comparisons."""
    from .solve.selfmotion import trace_best

    arm = make_arm(load_config(_REPO_PANDA_POSE, [f"arm.criterion={name}"]).arm)
    B = len(x)
    H = home.expand(B, arm.n)
    key = "margin" if name == "joint_limits" else "manipulability"
    solvers = {}
    last = {}

    def exact():
        start = trace_best(arm, x, H, H).q
        # the refinement's stall rule: a row that stops halving its residual is given up, not run to max_iter
        last["exact"] = solve_extended(arm, x, start, q0=H, tol=1e-10, stall_patience=RETRY_STALL).q.numpy()

    dt = _timeit(exact, CRITERIA_REPEATS)
    solvers["exact"] = ({"solver": "Newton from the best sample along the self-motion manifold (trace_best)"},
                        last["exact"], dt)
    if net is not None:
        ik, src = net
        alone = ik.solve(x)
        e = arm.task_errors(alone.q.detach().cpu().double(), x)

        def network():
            last["network"] = ik.solve(x, refine=True)

        dt = _timeit(network, CRITERIA_REPEATS)
        res = last["network"]
        solvers["network"] = ({"solver": "network + Newton (torch loop; a walk down where it is no minimum)",
                               "source": src, "heads": ik.model.heads,
                               "loss_robust": None if ik.cfg is None else ik.cfg.train.loss_robust,
                               "hidden": None if ik.cfg is None else list(ik.cfg.model.hidden),
                               "descended": float(res.descended.float().mean()),
                               "alone_position_mm_median": 1e3 * float(e["position"].median()),
                               "alone_orientation_deg_median": math.degrees(float(e["orientation"].median()))},
                              res.q.detach().cpu().double().numpy(), dt)
    sec, ours_ok = {}, {}
    for sname, (row, q, dt) in solvers.items():
        ok = workspace_solved(arm, q, x.numpy())
        vals = _criterion_values(arm, name, q)
        row.update(solved=float(ok.mean()), solves_per_s=B / dt, **{f"{k}_median": _median(v[ok]) for k, v in vals.items()})
        sec[sname], ours_ok[sname] = row, (ok, vals[key], row["solves_per_s"])
        if arrays is not None:
            arrays[f"{name}/{sname}"] = q
    if not tracik_available():
        sec["trac_ik"] = {"skipped": TRACIK_SKIPPED}
        return sec
    modes, seed_name = CRITERIA_PEERS[name]
    lo, hi = arm.joint_limits()
    seed = (0.5 * (lo + hi)).numpy() if seed_name == "mid-range" else home.numpy()
    for mode in modes:
        tk = tracik_solver(mode, panda_urdf_path(), "panda_link0", "panda_link8")
        r, qt = _tracik_run(tk, arm, x.numpy(), seed)
        tk_ok = workspace_solved(arm, qt, x.numpy(), TRACIK_EPSILON)
        vals = _criterion_values(arm, name, qt)
        row = {"solver": f"TRAC-IK {mode} from {seed_name}", "solved_at_1e-5": float(tk_ok.mean()),
               "solves_per_s": r["solves_per_s"], **{f"{k}_median": _median(v[tk_ok]) for k, v in vals.items()}}
        for sname, (ok, v, per_s) in ours_ok.items():
            both = ok & tk_ok
            row[f"vs_{sname}"] = {"both_solved": int(both.sum()),
                                  "ours_at_least_theirs": float(np.mean(v[both] >= vals[key][both])) if both.any() else None,
                                  "ours_vs_theirs_solves_per_s": _ratio(per_s, r["solves_per_s"])}
        sec[f"trac_ik_{mode.lower()}"] = row
        if arrays is not None:
            arrays[f"{name}/trac_ik_{mode.lower()}"] = qt
    return sec


def _limit_margin(arm, q: np.ndarray) -> np.ndarray:
    """Each posture's (rows of q) smallest distance to a joint limit (rad)."""
    lo, hi = (t.numpy() for t in arm.joint_limits())
    return np.minimum(q - lo, hi - q).min(1)
