"""`mnn bench --collision`: collision-free whole-workspace solving in a cell (the shipped Panda's
:data:`SCENE`: a table under the arm, a crate and a wall) with self-collision on, ours beside
TRAC-IK Speed with rejection (random re-seeds until an answer is collision-free, as MoveIt's
plugin does) on the same targets in one run.

Targets are the poses of postures uniform inside the limits that are collision-free (so each
has a free solution of its pose); seeds are other such postures. A target is solved
collision-free when the answer reaches the pose to 1e-10 inside the limits (TRAC-IK: to its
own 1e-5) and keeps every checked pair apart by the margin. The reference runs the pose alone
from :data:`REFERENCE_STARTS` random starts per target: which targets have a free solution
it can find besides the posture they came from (all of them do).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Callable, Optional

import numpy as np
import torch

from .common import one_call_latency, workspace_solved
from .peers import TRACIK_EPSILON, TRACIK_SKIPPED, tracik_available, tracik_solver

#: The cell of the bench (package path, read through the arm's config conventions).
SCENE = "package://mnn_torch/robots/panda-cell.yaml"
#: Targets, one-call targets, TRAC-IK targets and reference targets (full, quick).
SIZES = {"full": {"targets": 2000, "loop": 200, "peer": 300, "reference": 300},
         "quick": {"targets": 24, "loop": 4, "peer": 4, "reference": 4}}
#: The preset whose ``arm.collision`` (self-collision and its ignore list) a checkpoint without
#: one is measured with.
PRESET = str(Path(__file__).resolve().parents[1] / "configs" / "panda-workspace.yaml")
#: Random starts per target of the reference.
REFERENCE_STARTS = 512
#: TRAC-IK's time per target for its re-seeds (s): its own 5 ms timeout per call, re-seeded
#: until an answer is free or this much time has gone.
REJECTION_BUDGET_S = 0.05


def free_postures(checker, rng: np.random.Generator, count: int) -> np.ndarray:
    """``count`` collision-free postures uniform inside the limits (rejection from uniform draws)."""
    from mnn_torch.data.regions import uniform_postures

    out = []
    have = 0
    while have < count:
        q = uniform_postures(checker.arm, rng, max(64, 2 * (count - have)))
        q = q[checker.free(q)]
        out.append(q)
        have += len(q)
    return np.concatenate(out)[:count]


def _tracik_rejection(tk, checker, x: np.ndarray, seeds: np.ndarray, rng: np.random.Generator) -> tuple[dict, np.ndarray]:
    """TRAC-IK Speed per target: from the seed, then random postures inside the limits, until an
    answer is free (pose to its 1e-5 and the margin kept) or :data:`REJECTION_BUDGET_S` is spent."""
    from mnn_torch.data.regions import uniform_postures
    from mnn_torch.kinematics.rotations import code_rotation

    arm = checker.arm
    P, R = np.ascontiguousarray(x[:, :3]), code_rotation(torch.as_tensor(x)).numpy()
    q = np.full((len(x), arm.n), np.nan)
    calls = np.zeros(len(x), dtype=np.int64)
    tk.ik(P[0], R[0], np.ascontiguousarray(seeds[0]))  # warm-up
    t_all = time.perf_counter()
    for i in range(len(x)):
        start, seed = time.perf_counter(), np.ascontiguousarray(seeds[i])
        while time.perf_counter() - start < REJECTION_BUDGET_S:
            r = tk.ik(P[i], R[i], seed)
            calls[i] += 1
            if r is not None:
                a = np.asarray(r, dtype=np.float64)[None]
                if workspace_solved(arm, a, x[i:i + 1], TRACIK_EPSILON)[0] and checker.free(a)[0]:
                    q[i] = a[0]
                    break
            seed = np.ascontiguousarray(uniform_postures(arm, rng, 1)[0])
    loop_s = time.perf_counter() - t_all
    ok = np.isfinite(q).all(-1)
    return {"targets": int(len(x)), "free_solved": float(ok.mean()), "loop_s": loop_s,
            "free_solves_per_s": float(ok.sum() / loop_s), "calls_mean": float(calls.mean()),
            "budget_s": REJECTION_BUDGET_S}, q


def _reference(checker, x: np.ndarray, rng: np.random.Generator, starts: int) -> np.ndarray:
    """(R,) bool: the pose alone from ``starts`` random postures found a free solution."""
    from mnn_torch.data.regions import uniform_postures
    from mnn_torch.solve.pose import pose_near

    arm = checker.arm
    has = np.zeros(len(x), dtype=bool)
    for i in range(len(x)):
        q0 = torch.as_tensor(uniform_postures(arm, rng, starts))
        q, conv, _ = pose_near(arm, torch.as_tensor(x[i:i + 1]).expand(starts, -1).contiguous(), q0, 1e-10)
        qn = q.numpy()[conv.numpy()]
        has[i] = bool(len(qn) and checker.free(qn).any())
    return has


def bench_collision(ik, quick: bool = False, seed: int = 0, tracik: bool = True, scene: str = SCENE, margin: float = 0.0,
                    say: Optional[Callable[[str], None]] = None) -> dict:
    """The collision section: ours (``ik.solve(..., scene, self_collision=True)``) batched and one
    call at a time, the reference and TRAC-IK Speed with rejection. Returns a dict of figures."""
    from mnn_torch.kinematics.urdf import resolve_urdf

    say = say or (lambda name: None)
    sizes = SIZES["quick" if quick else "full"]
    if not ik.collision_config.active():  # the preset's self pairs where the checkpoint has none
        from mnn_torch.config import CollisionConfig, load_config

        ik = ik.with_collision(load_config(PRESET).arm.collision if Path(PRESET).is_file() else CollisionConfig(True))
    checker = ik.collision_model(resolve_urdf(scene), margin, True)
    arm = ik.arm
    rng = np.random.default_rng(seed)
    q_target = free_postures(checker, rng, sizes["targets"])
    x = arm.fk(torch.as_tensor(q_target)).numpy()
    seeds = free_postures(checker, rng, sizes["targets"])
    kw = {"scene": checker.scene, "margin": checker.margin, "self_collision": True}
    out = {"scene": scene, "margin": margin, "targets": len(x), "bodies": len(checker.bodies),
           "pairs": {"self": sum(not w for _, _, w in checker.pairs), "world": sum(w for _, _, w in checker.pairs)}}

    say("collision: check rate")
    Q = np.random.default_rng(1).uniform(*(v.numpy() for v in arm.joint_limits()), (200_000, arm.n))
    checker.clearance(Q[:16])
    t0 = time.perf_counter()
    checker.clearance(Q)
    out["checks_per_s"] = len(Q) / (time.perf_counter() - t0)

    say("collision: ours")
    out["ours"], ok = _collision_ours(ik, checker, x, seeds, kw, sizes["loop"])

    say("collision: reference")
    Rn = sizes["reference"]
    has = _reference(checker, x[:Rn], np.random.default_rng(seed + 1), REFERENCE_STARTS if not quick else 16)
    out["reference"] = {"targets": Rn, "starts": REFERENCE_STARTS if not quick else 16, "has_free": float(has.mean()),
                        "ours_free_solved_where_it_has": float(ok[:Rn][has].mean()) if has.any() else None}

    Pn = sizes["peer"]
    if not tracik:
        out["trac_ik"] = {"skipped": "not requested"}
    elif not tracik_available():
        out["trac_ik"] = {"skipped": TRACIK_SKIPPED}
    else:
        say("collision: TRAC-IK with rejection")
        out["trac_ik"] = _collision_tracik(ik, checker, x[:Pn], seeds[:Pn], kw, np.random.default_rng(seed + 2))
    return out


def _collision_ours(ik, checker, x: np.ndarray, seeds: np.ndarray, kw: dict, loop: int) -> tuple[dict, np.ndarray]:
    """Ours (``ik.solve(..., **kw)``) on the targets x from the seeds, batched and the first ``loop``
    one call each, and the same solve without checking; (figures, solved collision-free per target)."""
    arm = ik.arm
    ik.solve(x[:8], seed=seeds[:8], refine=True, **kw)  # warm-up
    t0 = time.perf_counter()
    res = ik.solve(x, seed=seeds, refine=True, **kw)
    batch_s = time.perf_counter() - t0
    q = res.q.numpy()
    ok = workspace_solved(arm, q, x) & checker.free(q)
    reach = res.reachable.numpy()
    names = res.status_names()
    ours = {
        "free_solved": float(ok.mean()), "reachable": float(reach.mean()), "batch_s": batch_s,
        "free_solves_per_s": float(ok.sum() / batch_s),
        "status": {s: names.count(s) for s in sorted(set(names))},
        "reachable_but_colliding": int((reach & ~checker.free(q)).sum()),
        "one_call": one_call_latency(ik, x[:loop], seeds[:loop], **kw),
    }
    plain = ik.unchecked().solve(x, seed=seeds, refine=True)
    ours["without_checking_colliding"] = float((plain.reachable.numpy() & ~checker.free(plain.q.numpy())).mean())
    return ours, ok


def _collision_tracik(ik, checker, x: np.ndarray, seeds: np.ndarray, kw: dict, rng: np.random.Generator) -> dict:
    """TRAC-IK Speed with rejection on the targets x from the seeds (:func:`_tracik_rejection`, its
    re-seeds drawn from ``rng``), beside ours (``ik.solve(..., **kw)``) on the same targets."""
    arm = ik.arm
    md = arm.model
    tk = tracik_solver("Speed", md.urdf, md.base_link, md.tip_link)
    t0 = time.perf_counter()
    sub = ik.solve(x, seed=seeds, refine=True, **kw)
    sub_s = time.perf_counter() - t0
    sub_ok = workspace_solved(arm, sub.q.numpy(), x) & checker.free(sub.q.numpy())
    r, _ = _tracik_rejection(tk, checker, x, seeds, rng)
    r["ours_free_solved_on_subset"] = float(sub_ok.mean())
    r["ours_free_solves_per_s_on_subset"] = float(sub_ok.sum() / sub_s)
    r["ours_vs_tracik_free_solves_per_s"] = (r["ours_free_solves_per_s_on_subset"] / r["free_solves_per_s"]
                                             if r["free_solves_per_s"] else None)
    return r


def collision_figures(c: dict) -> dict:
    """The headline figures of a :func:`bench_collision` result, flat (``collision_*``)."""
    ours, ref, tk = c["ours"], c["reference"], c.get("trac_ik", {})
    out = {"collision_targets": c["targets"], "collision_checks_per_s": c["checks_per_s"],
           "collision_free_solved": ours["free_solved"], "collision_reachable": ours["reachable"],
           "collision_free_solves_per_s": ours["free_solves_per_s"],
           "collision_reachable_but_colliding": ours["reachable_but_colliding"],
           "collision_without_checking_colliding": ours["without_checking_colliding"],
           "collision_one_call_p50_ms": ours["one_call"]["p50_ms"], "collision_one_call_p99_ms": ours["one_call"]["p99_ms"],
           "collision_reference_has_free": ref["has_free"],
           "collision_free_solved_where_reference_has": ref["ours_free_solved_where_it_has"]}
    if "free_solved" in tk:
        out.update(collision_tracik_free_solved=tk["free_solved"], collision_tracik_free_solves_per_s=tk["free_solves_per_s"],
                   collision_ours_free_solved_on_tracik_subset=tk["ours_free_solved_on_subset"],
                   collision_ours_vs_tracik_free_solves_per_s=tk["ours_vs_tracik_free_solves_per_s"])
    return {k: v for k, v in out.items() if isinstance(v, (int, float)) and not isinstance(v, bool)}
