"""The spatial section of `mnn bench` (``spatial=True``, ``mnn bench --spatial``): the Franka Panda
pose task (configs/panda-pose.yaml, m = 6, r = 1).

100k targets (quick: 2000) drawn from the preset's region (position uniform in the box,
orientation uniform in the 30 degree axis-angle ball), z = 0, q0 = home. Exact
redundancy-resolved solves: the network's q refined by Newton to 1e-10
(:func:`mnn_torch.runtime.query.query`, ``refine=True``: plain Newton steps, damped after a
rejection; the cold retry from home included) against the batched damped Newton
(:func:`solve_extended`'s default) cold from home: ``spatial_hybrid_solves_per_s``,
``spatial_cold_solves_per_s``, their ratio, iteration medians and success fractions (converged
to 1e-10 inside the joint limits; targets whose solution lies beyond a limit fail both).
``spatial_network_s`` is the network pass alone, in query's blocks of ``mnn_torch.runtime.query.NET_BLOCK``
targets. ``spatial_solver`` says which Newton loop ran (``numba``, the compiled one of
:mod:`mnn_torch.solve.fast`, where installed); with it, the torch loop runs on the same targets
too (``spatial_torch_*``) and ``spatial_compiled_vs_torch_hybrid_speedup`` / ``..._cold_speedup``
are the ratios. Each timing follows one small warm-up solve (kernel loading). The network is
``spatial_ckpt`` when given (e.g. the trained preset), else trained in-process (a small MLP, a
few hundred iterations: a weak warm start; its position error is reported). Also
:func:`bench_chain`: FK + Jacobian rows/s of our chain against pytorch_kinematics on the same
batch.
"""

from __future__ import annotations

import math
import tempfile
import time
from pathlib import Path
from typing import Optional

import numpy as np
import torch

from mnn_torch.config import Config, config_from_dict, load_config
from mnn_torch.data.build import build_datasets
from mnn_torch.kinematics.chain import SerialChain
from mnn_torch.kinematics.urdf import panda_urdf_path
from mnn_torch.runtime.query import network_pass

from .common import REPO_PANDA_POSE, SIZES, timeit, train_model
from .planar import cold_and_hybrid


def _panda_pose_config() -> Config:
    """configs/panda-pose.yaml when present, else the same task written inline."""
    if REPO_PANDA_POSE.exists():
        return load_config(REPO_PANDA_POSE)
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
        net_s = timeit(lambda: network_pass(m32, u32), 3)  # query's pass, in its blocks
        q_net = network_pass(m32, u32).double()
    errs = arm.task_errors(q_net, x)

    from mnn_torch.solve.fast import loop_for

    solver = loop_for(arm, x.dtype, x.device)
    cold, cold_s, hyb, hybrid_s, hyb_ok = cold_and_hybrid(m32, arm, x, home)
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
        tcold, tcold_s, thyb, thybrid_s, thyb_ok = cold_and_hybrid(m32, arm, x, home, backend="torch")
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


def spatial_section(quick: bool, spatial_ckpt, say) -> dict:
    from mnn_torch.data.regions import Box, home_posture
    from mnn_torch.kinematics.arms import make_arm
    from mnn_torch.kinematics.rotations import pose_code

    sizes = SIZES["quick" if quick else "full"]
    if spatial_ckpt is not None:
        from mnn_torch.runtime.network_ik import load_network_ik

        solver = load_network_ik(spatial_ckpt, dtype="float64")
        model, arm, home, cfg = solver.model, solver.arm, solver.home, solver.cfg
        if arm.task != "pose":
            raise ValueError(f"{spatial_ckpt}: the spatial bench needs a pose-task checkpoint, got task {arm.task!r}")
        src = {"source": str(spatial_ckpt), "sse": solver.info.get("sse"), "sset": solver.info.get("sset")}
    else:
        from mnn_torch.config import config_to_dict

        d = config_to_dict(_panda_pose_config())
        d["data"].update(train_points=sizes["spatial_train_points"], test_points=sizes["spatial_train_points"] // 4)
        d["model"].update(kind="mlp", hidden=[32, 32])
        cfg = config_from_dict(d)
        say("spatial dataset")
        with tempfile.TemporaryDirectory() as cache:
            train_ds, test_ds, _ = build_datasets(cfg, cache_dir=Path(cache), use_cache=False)
        say("spatial model")
        model, src = train_model(cfg, train_ds, test_ds, sizes["spatial_train_iter"])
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
