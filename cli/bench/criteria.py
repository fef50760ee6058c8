"""`mnn bench --criteria`: the solvers of a redundancy criterion (``arm.criterion: joint_limits``,
``manipulability``) beside the TRAC-IK modes that optimise the same thing, on the Panda box
preset's targets (:func:`bench_criteria`)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Optional, Sequence

import numpy as np
import torch

from mnn_torch.config import load_config
from mnn_torch.kinematics.arms import make_arm
from mnn_torch.kinematics.urdf import panda_urdf_path
from mnn_torch.solve.newton import RETRY_STALL, solve_extended

from .common import REPO_PANDA_POSE, median, ratio, timeit, workspace_solved
from .peers import TRACIK_EPSILON, TRACIK_SKIPPED, tracik_available, tracik_run, tracik_solver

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
    from mnn_torch.data.regions import Box
    from mnn_torch.kinematics.rotations import pose_code
    from mnn_torch.runtime.network_ik import load_network_ik

    base = load_config(REPO_PANDA_POSE)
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
    from mnn_torch.solve.selfmotion import trace_best

    arm = make_arm(load_config(REPO_PANDA_POSE, [f"arm.criterion={name}"]).arm)
    B = len(x)
    H = home.expand(B, arm.n)
    key = "margin" if name == "joint_limits" else "manipulability"
    solvers = {}
    last = {}

    def exact():
        start = trace_best(arm, x, H, H).q
        # the refinement's stall rule: a row that stops halving its residual is given up, not run to max_iter
        last["exact"] = solve_extended(arm, x, start, q0=H, tol=1e-10, stall_patience=RETRY_STALL).q.numpy()

    dt = timeit(exact, CRITERIA_REPEATS)
    solvers["exact"] = ({"solver": "Newton from the best sample along the self-motion manifold (trace_best)"},
                        last["exact"], dt)
    if net is not None:
        ik, src = net
        alone = ik.solve(x)
        e = arm.task_errors(alone.q.detach().cpu().double(), x)

        def network():
            last["network"] = ik.solve(x, refine=True)

        dt = timeit(network, CRITERIA_REPEATS)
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
        row.update(solved=float(ok.mean()), solves_per_s=B / dt, **{f"{k}_median": median(v[ok]) for k, v in vals.items()})
        sec[sname], ours_ok[sname] = row, (ok, vals[key], row["solves_per_s"])
        if arrays is not None:
            arrays[f"{name}/{sname}"] = q
    if not tracik_available():
        sec["trac_ik"] = {"skipped": TRACIK_SKIPPED}
        return sec
    sec.update(_criterion_tracik(name, arm, x, home, key, ours_ok, arrays))
    return sec


def _criterion_tracik(name: str, arm, x: torch.Tensor, home: torch.Tensor, key: str, ours_ok: dict,
                      arrays: Optional[dict]) -> dict:
    """The TRAC-IK rows of one criterion (:data:`CRITERIA_PEERS`), each beside our solvers' answers
    ``ours_ok`` ({solver: (solved, the criterion's figure, solves/s)}) on the targets both solved."""
    sec = {}
    modes, seed_name = CRITERIA_PEERS[name]
    lo, hi = arm.joint_limits()
    seed = (0.5 * (lo + hi)).numpy() if seed_name == "mid-range" else home.numpy()
    for mode in modes:
        tk = tracik_solver(mode, panda_urdf_path(), "panda_link0", "panda_link8")
        r, qt = tracik_run(tk, arm, x.numpy(), seed)
        tk_ok = workspace_solved(arm, qt, x.numpy(), TRACIK_EPSILON)
        vals = _criterion_values(arm, name, qt)
        row = {"solver": f"TRAC-IK {mode} from {seed_name}", "solved_at_1e-5": float(tk_ok.mean()),
               "solves_per_s": r["solves_per_s"], **{f"{k}_median": median(v[tk_ok]) for k, v in vals.items()}}
        for sname, (ok, v, per_s) in ours_ok.items():
            both = ok & tk_ok
            row[f"vs_{sname}"] = {"both_solved": int(both.sum()),
                                  "ours_at_least_theirs": float(np.mean(v[both] >= vals[key][both])) if both.any() else None,
                                  "ours_vs_theirs_solves_per_s": ratio(per_s, r["solves_per_s"])}
        sec[f"trac_ik_{mode.lower()}"] = row
        if arrays is not None:
            arrays[f"{name}/trac_ik_{mode.lower()}"] = qt
    return sec


def _limit_margin(arm, q: np.ndarray) -> np.ndarray:
    """Each posture's (rows of q) smallest distance to a joint limit (rad)."""
    lo, hi = (t.numpy() for t in arm.joint_limits())
    return np.minimum(q - lo, hi - q).min(1)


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
