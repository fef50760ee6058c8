"""The workspace section of `mnn bench` (``workspace=True``, ``mnn bench --workspace``):
:func:`bench_workspace`.

``--workspace-ckpt`` is a seeded Panda checkpoint of configs/panda-workspace.yaml, else a tiny one
is trained in-process (2000 points, a 32-32 MLP, 20 iterations). 2000 targets (quick: 24), poses
of postures uniform inside the joint limits, from two seed sets (the checkpoint's home; postures
uniform inside the limits): the network + Newton (``NetworkIK.solve(seed=..., refine=True)``,
batched and one call at a time over the first 200) against damped Newton from the seed alone;
solved = pose error (position m and orientation rad) <= 1e-10 inside the limits by the arm's FK
(also at 1e-6 and 1e-5); routes, iteration medians and p95, |q - seed| medians. Seeded steps
(targets within 5 cm and 10 degrees of a random seed's pose): the network alone's errors, the
refined solves. TRAC-IK (``pytracik``, the ``peers`` extra; else ``trac_ik`` says skipped), Speed
and Distance, 5 ms timeout, epsilon 1e-5, on the first 1000 targets of each set, its chain
checked against ours (joints, limits, FK to 1e-9), and the ratios of this run. TRAC-IK stops at
its timeout: on a busy machine (``busy``) it finds fewer answers. Every solution
(:mod:`.solutions`) and the control-tick call (:mod:`.stream`) are part of the section.
"""

from __future__ import annotations

import math
import tempfile
import time
from pathlib import Path
from typing import Callable, Optional

import numpy as np
import torch

from mnn_torch.config import Config, load_config
from mnn_torch.data.build import build_datasets
from mnn_torch.kinematics.urdf import panda_urdf_path
from mnn_torch.solve.newton import solve_extended

from .common import (REPO_PANDA_WORKSPACE, WORKSPACE_TOLS, fractions, machine_info, median, one_call_latency, p95, ratio,
                     seed_rows, tol_key, workspace_solved)
from .peers import TRACIK_EPSILON, TRACIK_SKIPPED, TRACIK_TIMEOUT_S, tracik_available, tracik_chain, tracik_run, tracik_solver
from .solutions import bench_solutions
from .stream import bench_stream

#: The workspace section's sizes: targets, of which the first ``loop`` are solved one call at a
#: time and the first ``peer`` go to TRAC-IK (one call each, it has no batch).
WORKSPACE_SIZES = {"full": {"targets": 10000, "loop": 200, "peer": 1000, "solutions": 200},
                   "quick": {"targets": 24, "loop": 4, "peer": 24, "solutions": 3}}
#: The seeded-steps targets: within 5 cm and 10 degrees of the seed's own pose.
WORKSPACE_STEP = (0.05, 10.0)


def workspace_targets(arm, home, n_targets: int, seed: int = 0) -> dict:
    """The workspace section's targets and seeds, numpy float64 (a fixed generator):
    ``q_target`` (N, n) uniform inside the limits, ``x`` their poses; seed sets ``home`` (n,) and
    ``random`` (N, n) uniform inside the limits; the seeded steps ``step_seed`` (N, n) uniform inside
    the limits and ``step_x`` within :data:`WORKSPACE_STEP` of their poses."""
    from mnn_torch.data.regions import Reach, uniform_postures

    rng = np.random.default_rng(seed)
    q_target = uniform_postures(arm, rng, n_targets)
    x = arm.fk(torch.as_tensor(q_target)).numpy()
    random_seed = uniform_postures(arm, rng, n_targets)
    step_seed = uniform_postures(arm, rng, n_targets)
    step_x = Reach(WORKSPACE_STEP[0], math.radians(WORKSPACE_STEP[1])).sample(rng, arm.fk(torch.as_tensor(step_seed)).numpy())
    return {"q_target": q_target, "x": x, "home": np.asarray(home, dtype=np.float64).copy(), "random": random_seed,
            "step_seed": step_seed, "step_x": step_x}


#: The routes whose answers start from a network (the seeded one's or the starts network's).
NETWORK_ROUTES = ("direct", "steps", "proposal")


def _ours(ik, x: np.ndarray, seed: np.ndarray, loop: int, **kw) -> tuple[dict, np.ndarray]:
    """The network + Newton (``ik.solve(refine=True, **kw)``) on targets x from seeds, batched, and
    the first ``loop`` one call each (:func:`one_call_latency`)."""
    arm, N = ik.arm, len(x)
    seeds = seed_rows(seed, N)
    ik.solve(x[:8], seed=seeds[:8], refine=True, tol=1e-10, **kw)  # warm-up (kernels, the compiled loop)
    t0 = time.perf_counter()
    res = ik.solve(x, seed=seeds, refine=True, tol=1e-10, **kw)
    batch_s = time.perf_counter() - t0
    one = one_call_latency(ik, x[:loop], seeds[:loop], **kw)
    q = res.q.cpu().numpy()
    ok = workspace_solved(arm, q, x)
    routes = res.route_names() or []
    from mnn_torch.runtime.seeded import ROUTES

    return {
        "solved": float(ok.mean()),
        "solved_at": fractions(arm, q, x),
        "reachable": float(np.mean([s == "reachable" for s in res.status_names()])),
        "batch_s": batch_s,
        "solves_per_s": N / batch_s,
        "loop_targets": loop,
        "one_call": one,
        "solves_per_s_one_at_a_time": 1e3 / one["mean_ms"] if loop else None,
        "iterations_median": median(res.iterations.numpy()),
        "iterations_p95": p95(res.iterations.numpy()),
        "iterations_mean": float(res.iterations.double().mean()) if N else None,
        "routes": {r: int(sum(1 for v in routes if v == r)) for r in ROUTES},
        "from_network": float(np.mean([v in NETWORK_ROUTES for v in routes])) if N else None,
        "proposals_mean": float(res.proposals.double().mean()) if N and res.proposals is not None else None,
        "displacement_median": median(res.displacement.numpy()[ok]),
        "max_joint_move_median": median(res.max_joint_move.numpy()[ok]),
    }, q


def _newton(arm, x: np.ndarray, seed: np.ndarray) -> tuple[dict, np.ndarray]:
    """Damped Newton from the seed alone (phi measured from the seed) on the same targets."""
    N = len(x)
    xt = torch.as_tensor(x)
    st = torch.as_tensor(np.ascontiguousarray(seed_rows(seed, N)))
    solve_extended(arm, xt[:8], q_init=st[:8], q0=st[:8], z=None, tol=1e-10, max_iter=100, stall_patience=8)
    t0 = time.perf_counter()
    sol = solve_extended(arm, xt, q_init=st, q0=st, z=None, tol=1e-10, max_iter=100, stall_patience=8)
    dt = time.perf_counter() - t0
    q = sol.q.numpy()
    ok = workspace_solved(arm, q, x)
    return {
        "solved": float(ok.mean()),
        "solved_at": fractions(arm, q, x),
        "converged": float(sol.converged.double().mean()),
        "batch_s": dt,
        "solves_per_s": N / dt,
        "iterations_median": median(sol.iterations.numpy()),
        "iterations_p95": p95(sol.iterations.numpy()),
        "displacement_median": median(np.linalg.norm(q - seed_rows(seed, N), axis=-1)[ok]),
    }, q


def _seed_sets(ik, t: dict, loop: int, keep: dict, say) -> dict:
    """Ours and Newton from the seed alone on the targets ``t["x"]`` from each seed set (and ours with
    the table in the starts network's place, where the network has one); the answers into ``keep``."""
    arm, x = ik.arm, t["x"]
    sets = {}
    for name in ("home", "random"):
        say(f"workspace: seeds {name}")
        ours, q = _ours(ik, x, t[name], loop)
        keep[f"{name}/ours"] = q
        newton, qn = _newton(arm, x, t[name])
        keep[f"{name}/newton"] = qn
        sets[name] = {"ours": ours, "newton": newton}
        if getattr(ik, "starts", None) is not None:  # the same route with the table in the network's place
            say(f"workspace: seeds {name}, table starts only")
            table, qt = _ours(ik, x, t[name], loop, learned_starts=False)
            keep[f"{name}/table"] = qt
            sets[name]["ours_table"] = table
    return sets


def _seeded_steps(ik, t: dict, N: int, loop: int, keep: dict, say) -> dict:
    """The seeded steps: the network alone's errors, ours refined and Newton from the seed alone on
    the targets near their seeds (``t["step_x"]``, ``t["step_seed"]``); the answers into ``keep``."""
    from mnn_torch.runtime.seeded import ROUTES

    arm = ik.arm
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
    return {
        "targets": N,
        "reach_m": WORKSPACE_STEP[0],
        "reach_deg": WORKSPACE_STEP[1],
        "network_position_error_mm_median": 1e3 * float(e["position"].median()),
        "network_orientation_error_deg_median": math.degrees(float(e["orientation"].median())),
        "ours": {"solved": float(ok.mean()), "solved_at": fractions(arm, qr, sx),
                 "reachable": float(np.mean([v == "reachable" for v in ref.status_names()])),
                 "one_call": one_call_latency(ik, sx[:loop], ss[:loop]),
                 "routes": {r: int(sum(1 for v in (ref.route_names() or []) if v == r)) for r in ROUTES},
                 "iterations_median": median(ref.iterations.numpy()),
                 "displacement_median": median(np.linalg.norm(qr - ss, axis=-1)[ok])},
        "newton": {"solved": newton["solved"], "solved_at": newton["solved_at"],
                   "iterations_median": newton["iterations_median"], "displacement_median": newton["displacement_median"]},
    }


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
    ``solutions=8`` beside :func:`~.solutions.reference_solutions` (:func:`~.solutions.bench_solutions`).

    ``arrays``: a dict filled with the targets (:func:`workspace_targets`) and every answer q
    (keys ``"<set>/<solver>"``), for checks; the returned dict is JSON-ready. Collision checking
    is off here whatever the checkpoint's config says (TRAC-IK checks none; the collision section
    measures it: :mod:`.collision`).
    """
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
           "tolerances": [tol_key(v) for v in WORKSPACE_TOLS], "seed_sets": {}}
    out["seed_sets"] = _seed_sets(ik, t, loop, keep, say)
    out["seeded_steps"] = _seeded_steps(ik, t, N, loop, keep, say)
    if solution_targets:
        say("workspace: every solution")
        S = min(N, int(solution_targets))
        out["solutions"], arr = bench_solutions(ik, x[:S], t["random"][:S])
        keep.update(arr)
    out["trac_ik"] = _workspace_tracik(ik, t, keep, out, peer, say) if tracik else {"skipped": "not requested"}
    out["conditions"]["load_average_1m_end"] = machine_info()["load_average_1m"]
    return out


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
    from mnn_torch.data.regions import uniform_postures

    chain = tracik_chain(solvers["speed"], arm, uniform_postures(arm, np.random.default_rng(seed=7), 5))
    res = {"urdf": str(urdf), "base_link": base, "tip_link": tip, "timeout_s": TRACIK_TIMEOUT_S, "epsilon": TRACIK_EPSILON,
           "subset": peer, "chain": chain}
    if not (chain["same_joints"] and chain["fk_agrees"]):  # (another chain's answers would be judged as ours)
        res["skipped"] = chain["note"]
        return res
    x = t["x"][:peer]
    for name in ("home", "random"):
        seed = t[name] if t[name].ndim == 1 else t[name][:peer]
        ours = out["seed_sets"][name]["ours"]
        r = {"ours_solved_on_subset": fractions(arm, keep[f"{name}/ours"][:peer], x)}
        for mode, tk in solvers.items():
            r[mode], keep[f"{name}/trac_ik_{mode}"] = tracik_run(tk, arm, x, seed)
        r["ours_batched_vs_speed_solves_per_s"] = ratio(ours["solves_per_s"], r["speed"]["solves_per_s"])
        r["ours_one_at_a_time_vs_speed_solves_per_s"] = ratio(ours["solves_per_s_one_at_a_time"], r["speed"]["solves_per_s"])
        res[name] = r
    sx, ss = t["step_x"][:peer], t["step_seed"][:peer]
    qo = keep["steps/ours"][:peer]
    r = {"ours_solved_on_subset": fractions(arm, qo, sx)}
    for mode, tk in solvers.items():
        r[mode], keep[f"steps/trac_ik_{mode}"] = tracik_run(tk, arm, sx, ss)
    # |q - seed| on the targets both solved (ours to 1e-10, TRAC-IK Distance to its 1e-5)
    both = workspace_solved(arm, qo, sx) & workspace_solved(arm, keep["steps/trac_ik_distance"], sx, TRACIK_EPSILON)
    d_ours = median(np.linalg.norm(qo - ss, axis=-1)[both])
    d_tk = median(np.linalg.norm(keep["steps/trac_ik_distance"] - ss, axis=-1)[both])
    r.update(both_solved=int(both.sum()), ours_displacement_median_both=d_ours, distance_displacement_median_both=d_tk,
             ours_vs_distance_displacement=ratio(d_ours, d_tk))
    res["seeded_steps"] = r
    return res


def _workspace_config() -> Config:
    """configs/panda-workspace.yaml shrunk for a few seconds' training (2000 points, a 32-32 MLP,
    20 iterations, no time limit, the starts network left to :func:`train_workspace_network`)."""
    overrides = ["data.train_points=2000", "data.test_points=200", "model.hidden=[32, 32]", "train.max_iter=20",
                 "train.time_limit_s=null", "train.checkpoint_every=20", "model.starts.time_s=0"]
    return load_config(REPO_PANDA_WORKSPACE, overrides)


#: The quick bench's starts network (a few hundred steps: enough for most far targets).
QUICK_STARTS = dict(heads=4, hidden=[64, 64], points=20000, max_steps=300)


def train_workspace_network():
    """A tiny seeded Panda network trained in-process (:func:`_workspace_config`) with a small
    starts network (:data:`QUICK_STARTS`), as a NetworkIK, and its source record."""
    from mnn_torch.runtime.network_ik import load_network_ik
    from mnn_torch.runtime.starts import StartsSettings, train_starts
    from mnn_torch.train.trainer import train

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


def seeded_network(ckpt, say, section: str):
    """(the NetworkIK of ``ckpt``, else of a tiny seeded network trained here; its source)."""
    from mnn_torch.runtime.network_ik import load_network_ik

    if ckpt is not None:
        return load_network_ik(ckpt), {"source": str(ckpt)}
    say(f"{section} model")
    return train_workspace_network()


def workspace_section(quick: bool, workspace_ckpt, say) -> dict:
    sizes = WORKSPACE_SIZES["quick" if quick else "full"]
    if workspace_ckpt is not None:
        from mnn_torch.runtime.network_ik import load_network_ik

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
                out[f"tracik_{mode}_{name}_solved_1e-5"] = r[mode]["solved_at"][tol_key(TRACIK_EPSILON)]
                out[f"tracik_{mode}_{name}_solves_per_s"] = r[mode]["solves_per_s"]
            out[f"workspace_{name}_vs_tracik_speed_solves_per_s"] = r["ours_batched_vs_speed_solves_per_s"]
        st = tk["seeded_steps"]
        out["tracik_distance_steps_displacement_median"] = st["distance"]["displacement_median"]
        out["workspace_steps_vs_tracik_distance_displacement"] = st["ours_vs_distance_displacement"]
    return {k: v for k, v in out.items() if isinstance(v, (int, float)) and not isinstance(v, bool)}
