"""`mnn solve`: registered on the main app.

    mnn solve CKPT --x X1 X2 [--z Z ...] [--seed Q1 .. Qn] [--refine] [--json]              (planar)
    mnn solve CKPT --p X Y Z [--quat QW QX QY QZ] [--z Z ...] [--seed Q1 .. Qn] [--refine]  (URDF arms)
    mnn solve CKPT --input FILE.npy|.csv [--seeds FILE.npy|.csv] [--out FILE.npz|.csv|.json] [--refine] [--json]
    mnn solve CKPT --path FILE.npy|.csv [--seed Q1 .. Qn] [--max-joint-step R] [--out FILE] [--json]  (cli.paths)

Seeded solving: ``--seed`` (one target; its n joint values typed like --z's)
or ``--seeds FILE`` (with --input; row i the seed of target row i) give the
posture the arm is in. phi is measured from it (q0 = seed) and, on a URDF
arm, the answer is the constrained optimum reached continuously from it,
anywhere in the workspace (NetworkIK.solve(seed=...): route direct, steps or
restart). Every result reports displacement |q - seed| and max_joint_move
max_i |q_i - seed_i| (rad; from the checkpoint's home without a seed), with a
seed the seed itself, and for seeded solves route, steps and restarts. A seed
of the wrong length, not finite or outside the joint limits is one error line
naming the row (exit 2).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import List, Optional, Tuple

import typer
from typer.core import TyperCommand

from mnn_cli.common import (RuntimeFailure, UsageFailure, check_checkpoint_path, check_out_file, expand_multi_values, guard,
                            print_json, table)
from mnn_cli.paths import solve_path_file
from mnn_cli.targets import OUT_SUFFIXES, limit_violation, read_seeds, read_targets, records, solution_records, write_results

#: `mnn solve` options that take one value per joint, typed like --z: ``--seed A B C`` means
#: ``--seed A --seed B --seed C`` (expanded by :class:`SolveCommand` before parsing).
SOLVE_MULTI_VALUE = ("--seed",)


class SolveCommand(TyperCommand):
    """`mnn solve`'s click command: :data:`SOLVE_MULTI_VALUE` options expanded before parsing."""

    def parse_args(self, ctx, args):
        return super().parse_args(ctx, expand_multi_values(list(args), SOLVE_MULTI_VALUE))


def _fmt(values) -> str:
    return ", ".join(f"{v:.6g}" for v in values)


def _domain_text(solver) -> str:
    d = solver.domain
    if d is None:
        return "unknown"
    reg = d["region"]
    if reg.get("kind") == "seeded":
        ang = f" and {reg['reach_deg']:g} deg" if reg.get("reach_deg") is not None else ""
        return f"within {reg['reach_m']:g} m{ang} of the seed's pose, z in [{d['z_range'][0]:g}, {d['z_range'][1]:g}]"
    if reg.get("kind") == "box":
        ang = f", orientation within {reg['max_angle_deg']:g} deg of home" if reg.get("max_angle_deg") is not None else ""
        return (f"box center ({_fmt(reg['center'])}) +- ({_fmt(reg['half_size'])}) m{ang}, "
                f"z in [{d['z_range'][0]:g}, {d['z_range'][1]:g}]")
    return (f"r in [{reg['r_min']:.4g}, {reg['r_max']:.4g}] m, angle in [{reg['angle_min_deg']:g}, {reg['angle_max_deg']:g}] deg, "
            f"z in [{d['z_range'][0]:g}, {d['z_range'][1]:g}]")


def _pt(values) -> str:
    return "(" + ", ".join(f"{v:g}" for v in values) + ")"


def _single(solver, x, zs, refine: bool, tol: float, seed=None, solutions: int = 0, lock=None, collision=None) -> dict:
    """The one-target result record (`mnn solve --x` / `--p [--quat]` [--seed]); x is
    the row as given (planar x1, x2; URDF arms the position [+ quaternion]), seed the
    checked --seed values or None."""
    import numpy as np

    from mnn_cli.targets import to_code

    code = to_code(solver.arm, np.array([x], dtype=np.float64), where="target")
    out = solver.solve(code, np.array([zs]), seed=None if seed is None else np.array([seed], dtype=np.float64),
                       refine=refine, tol=tol, **({"solutions": solutions} if solutions else {}), lock=lock,
                       **(collision or {}))
    a = out.to_numpy()
    rec = {
        "x": [float(v) for v in x],
        "z": [float(v) for v in zs],
        "q": a["q"][0].tolist(),
        "q0": a["q0"][0].tolist(),
        "position_error_m": float(a["position_error"][0]),
        "z_error": float(a["z_error"][0]),
        "residual": float(a["residual"][0]),
        "status": str(a["status"][0]),
        "reachable": bool(a["reachable"][0]),
        "in_domain": bool(a["in_domain"][0]),
        "iterations": int(a["iterations"][0]),
        "nearest": a["nearest"][0].tolist(),
        "refined": bool(refine),
        "seed": a["seed"][0].tolist() if seed is not None else None,
        "displacement": float(a["displacement"][0]),
        "max_joint_move": float(a["max_joint_move"][0]),
    }
    if "route" in a:
        rec.update(route=str(a["route"][0]), steps=int(a["steps"][0]), restarts=int(a["restarts"][0]))
    if "optimum" in a:
        rec["optimum"] = str(a["optimum"][0])
    if "descended" in a:
        rec["descended"] = bool(a["descended"][0])
    if "solutions" in a:
        rec["solutions"] = solution_records(a, 0)
    if "clearance" in a:
        rec.update(clearance_m=float(a["clearance"][0]), contact=str(a["contact"][0]))
    if lock is not None:
        rec["lock"] = {str(k): float(v) for k, v in lock.items()}
    if solver.arm.task != "planar":
        rec["p"] = rec["x"][:3]
        rec["quat"] = rec["x"][3:7] if solver.arm.task == "pose" else None
    return rec


def _why_not(solver, res: dict, tol: float) -> str:
    x, z = res["x"], res["z"]
    if res["status"] == "unreachable":
        r_min, r_max = solver.arm.reach()
        near = res["nearest"]
        return (f"target {_pt(x)} is unreachable: outside the workspace annulus [{r_min:g}, {r_max:g}] m; "
                f"nearest reachable point ({near[0]:.6g}, {near[1]:.6g})")
    seeded = "route" in res
    if res["status"] == "in_collision":
        return (f"target {_pt(x)} is reached, but every solution found collides: {res['contact']} "
                f"(clearance {res['clearance_m']:.3g} m; q is the solver's answer)")
    if res["status"] == "z_not_attained" and seeded:
        return (f"target {_pt(x)} is reachable from the seed, but z = {_fmt(z)} measured from the seed was not attained "
                f"inside the joint limits (|g(q) - z| = {res['z_error']:.3g}; q is the pose solution found)")
    if res["status"] == "z_not_attained":
        return (f"target {_pt(x)} is reachable, but z = {_fmt(z)} was not attained there "
                f"(|g(q) - z| = {res['z_error']:.3g} after Newton; z = 0 solves)")
    if not res["refined"]:  # URDF arms: the network's answer left the joint limits
        return f"target {_pt(x)}: the network's answer is outside the joint limits (try --refine)"
    if seeded:
        return (f"target {_pt(x)} was not reached from the seed: no route (direct, learned starts, steps, "
                f"{res['restarts']} restarts) "
                f"converged to tol {tol:g} inside the joint limits (residual {res['residual']:.3g})")
    limits = " inside the joint limits" if solver.arm.task != "planar" else ""
    return f"target {_pt(x)} is unreachable: Newton did not reach tol {tol:g}{limits} (residual {res['residual']:.3g})"


def _summary(input_, out, x, arrays, refine: bool, seeds=None) -> dict:
    import numpy as np

    ok = arrays["reachable"]
    status = arrays["status"]
    routes = arrays.get("route")
    return {
        "input": str(input_),
        "output": str(out) if out is not None else None,
        "targets": int(len(x)),
        "reachable": int(ok.sum()),
        "unreachable": int((~ok).sum()),
        "status": {s: int((status == s).sum()) for s in sorted(set(status.tolist()))},
        "outside_domain": int((~arrays["in_domain"]).sum()),
        "position_error_max_m": float(arrays["position_error"][ok].max()) if ok.any() else None,
        "position_error_median_m": float(np.median(arrays["position_error"])),
        "z_error_max": float(arrays["z_error"][ok].max()) if ok.any() else None,
        "residual_max_reachable": float(arrays["residual"][ok].max()) if ok.any() else None,
        "iterations_median": float(np.median(arrays["iterations"])),
        "refined": bool(refine),
        "seeds": str(seeds) if seeds is not None else None,
        "displacement_median": float(np.median(arrays["displacement"])),
        "displacement_max": float(arrays["displacement"].max()),
        "max_joint_move_max": float(arrays["max_joint_move"].max()),
        "route": None if routes is None else {s: int((routes == s).sum()) for s in sorted(set(routes.tolist()))},
        "optimum": None if "optimum" not in arrays else {s: int((arrays["optimum"] == s).sum())
                                                          for s in sorted(set(arrays["optimum"].tolist()))},
        "descended": None if "descended" not in arrays else int(arrays["descended"].sum()),
        **({} if "clearance" not in arrays else {
            "clearance_min_m": float(np.min(arrays["clearance"])) if len(x) else None,
            "in_contact": int((arrays["contact"] != "").sum())}),
    }


def _check_seed(arm, seed) -> Optional[list]:
    """The --seed values as a list of n floats (None without --seed); UsageFailure for a wrong
    count, a non-finite value or a posture outside the joint limits."""
    import numpy as np

    if not seed:
        return None
    seed = [float(v) for v in seed]
    if len(seed) != arm.n:
        raise UsageFailure(f"this {arm.n}-joint arm needs {arm.n} --seed values (q1..q{arm.n}), got {len(seed)}")
    if not np.isfinite(seed).all():
        raise UsageFailure(f"--seed {_pt(seed)} must be finite")
    hit = limit_violation(arm, np.array([seed]))
    if hit is not None:
        raise UsageFailure(f"--seed is outside the joint limits: {hit[1]}")
    return seed


def _one_rows(res: dict) -> list:
    """The (quantity, value) rows of the one-target table."""
    seeded = res["seed"] is not None
    rows = [("q (rad)", _fmt(res["q"])),
            ("seed (rad; q0 of phi)", _fmt(res["seed"])) if seeded else ("q0 (rad)", _fmt(res["q0"])),
            ("position error |f(q) - x| (m)", res["position_error_m"]),
            ("z error max |g(q) - z|", res["z_error"]),
            ("status", res["status"]),
            ("in the training domain", res["in_domain"]),
            ("Newton iterations", res["iterations"]),
            ("nearest reachable point", _fmt(res["nearest"])),
            ("displacement |q - seed| (rad)" if seeded else "displacement |q - home| (rad)", res["displacement"]),
            ("largest joint move max |q_i - seed_i| (rad)" if seeded else "largest joint move from home (rad)",
             res["max_joint_move"])]
    if "route" in res:
        rows += [("route", res["route"]), ("steps", res["steps"]), ("restarts", res["restarts"])]
    if "clearance_m" in res:
        rows += [("clearance, least signed distance (m)", res["clearance_m"]), ("in contact", res["contact"] or "none")]
    if res.get("lock"):
        rows.append(("locked joints (rad)", ", ".join(f"{k} = {v:.6g}" for k, v in res["lock"].items())))
    for k, sol in enumerate(res.get("solutions") or []):
        rows.append((f"solution {k + 1}: q (rad), phi, optimum", f"{_fmt(sol['q'])}, {sol['phi']:.6g}, {sol['optimum']}"))
    return rows


def _solve_one(solver, x, z, refine: bool, tol: float, as_json: bool, seed=None, solutions: int = 0, lock=None,
               collision=None) -> None:
    """`mnn solve --x` / `--p` [--seed]: print the result; warn outside the domain; exit 1 when not reachable."""
    import numpy as np

    r = solver.arm.r
    zs = list(z) if z else [0.0] * r
    if len(zs) != r:
        raise UsageFailure(f"this {solver.arm.n}-joint arm needs {r} --z value(s), got {len(zs)}")
    if not np.isfinite(list(x) + zs).all():
        raise UsageFailure(f"target {_pt(x)} must be finite")
    seed = _check_seed(solver.arm, seed)
    res = _single(solver, x, zs, refine, tol, seed, solutions, lock, collision)
    if as_json:
        print_json(res)
    else:
        table(f"solve {_pt(x)}", _one_rows(res))
    _warn_outside(solver, x, zs, res, refine)
    if res.get("optimum") == "not_minimum":
        typer.echo(f"warning: {_pt(x)}: q is a stationary point of phi ({_criterion_text(solver)}) that is not its minimum on "
                   "the self-motion manifold (g = 0 holds at maxima and saddles too)", err=True)
    if not res["reachable"]:
        raise RuntimeFailure(_why_not(solver, res, tol))


def _criterion_text(solver) -> str:
    return " + ".join(f"{w:g} {name}" if w != 1 else name for name, w in solver.arm.criteria)


def _warn_outside(solver, x, zs, res: dict, refine: bool) -> None:
    """The one warning line of a reachable answer outside the training domain. A seeded solve
    that went by steps, a learned start or restarts did not extrapolate the network (no warning); without
    --refine, a seeded network's answer beyond its reach chains uncorrected network steps."""
    if res["status"] != "reachable" or res["in_domain"] or res.get("route") in ("steps", "restart", "proposal") or res.get("lock"):
        return  # (a locked solve takes the network's answer as a start only)
    if solver.seeded and not refine and res.get("steps", 1) > 1:
        typer.echo(f"warning: {_pt(x)} lies beyond the network's reach ({_domain_text(solver)}): its answer chains "
                   f"{res['steps']} network steps without Newton; add --refine", err=True)
        return
    typer.echo(f"warning: {_pt(x)}, z = {_fmt(zs)} lies outside the training domain "
               f"({_domain_text(solver)}): the network extrapolates" + ("" if refine else "; add --refine"), err=True)


def _solve_file(solver, input_: Path, out: Optional[Path], refine: bool, tol: float, as_json: bool,
                seeds_file: Optional[Path] = None, solutions: int = 0, lock=None, collision=None) -> None:
    """`mnn solve --input` [--seeds]: solve every row, write --out, print the summary."""
    xs, zs = read_targets(input_, solver.arm.r, solver.arm)
    seeds = None if seeds_file is None else read_seeds(seeds_file, solver.arm, len(xs))
    arrays = solver.solve(xs, zs, seed=seeds, refine=refine, tol=tol, **({"solutions": solutions} if solutions else {}),
                          lock=lock, **(collision or {})).to_numpy()
    summary = _summary(input_, out, xs, arrays, refine, seeds_file)
    seeded = seeds is not None
    if out is not None:
        write_results(out, xs, zs, arrays, summary, seeded)
    if as_json:
        print_json(summary if out is not None else {**summary, "results": records(xs, zs, arrays, seeded)})
        return
    frm = "seed" if seeded else "home"
    rows = [
        ("targets", summary["targets"]),
        ("reachable / unreachable", f"{summary['reachable']} / {summary['unreachable']}"),
        ("status counts", ", ".join(f"{k} {v}" for k, v in summary["status"].items())),
        ("outside the training domain", summary["outside_domain"]),
        ("max position error, reachable (m)", summary["position_error_max_m"]),
        ("max z error, reachable", summary["z_error_max"]),
        ("median Newton iterations", summary["iterations_median"]),
        (f"displacement |q - {frm}| median / max (rad)", f"{summary['displacement_median']:.6g} / {summary['displacement_max']:.6g}"),
        (f"largest joint move from the {frm} (rad)", summary["max_joint_move_max"]),
    ]
    if summary["route"] is not None:
        rows.append(("route counts", ", ".join(f"{k} {v}" for k, v in summary["route"].items())))
    if summary["optimum"] is not None:
        rows.append(("optimum of phi", ", ".join(f"{k} {v}" for k, v in summary["optimum"].items())))
    if summary.get("descended"):
        rows.append(("walked down from a refined answer that was no minimum", summary["descended"]))
    if "clearance_min_m" in summary:
        rows.append(("answers in contact / least clearance (m)", f"{summary['in_contact']} / {summary['clearance_min_m']:.6g}"))
    if "solution_count" in arrays:
        rows.append(("solutions per target: mean / max", f"{arrays['solution_count'].mean():.3g} / {arrays['solution_count'].max()}"))
    table(f"solve {input_}" + (f" -> {out}" if out is not None else ""), rows)
    bad = (summary["optimum"] or {}).get("not_minimum", 0)
    if bad:
        typer.echo(f"warning: {bad} of {summary['targets']} answers are stationary points of phi ({_criterion_text(solver)}) "
                   "that are not its minimum on the self-motion manifold (optimum: not_minimum)", err=True)


def solve_cmd(
    ckpt: Path = typer.Argument(..., help="A training checkpoint (e.g. runs/paper/best.ckpt)."),
    x: Optional[Tuple[float, float]] = typer.Option(None, "--x", help="One planar target: --x X1 X2 (metres)."),
    p: Optional[Tuple[float, float, float]] = typer.Option(None, "--p", help="One URDF-arm target position: --p X Y Z (metres, base frame)."),
    quat: Optional[Tuple[float, float, float, float]] = typer.Option(
        None, "--quat", help="Pose task: target orientation as a unit quaternion --quat QW QX QY QZ (w first)."),
    z: Optional[List[float]] = typer.Option(None, "--z", help="Constraint value(s) z, one per redundant joint: --z Z1 [Z2 ...] (default 0)."),
    seed: Optional[List[float]] = typer.Option(None, "--seed", help="One target: the posture the arm is in, one value per joint: "
        "--seed Q1 .. Qn (rad, inside the joint limits). phi is measured from it (q0 = seed); on a URDF arm the answer is reached "
        "continuously from it."),
    input_: Optional[Path] = typer.Option(None, "--input", help="Targets file (.npy or .csv), one row per target: planar x1, x2; "
        "position task x, y, z; pose task x, y, z, qw, qx, qy, qz (quaternion w, x, y, z); then optionally z_1..z_r (default 0)."),
    seeds: Optional[Path] = typer.Option(None, "--seeds", help="With --input: seed postures (.npy of shape (B, n) or .csv, "
                                         "read like --input), row i the seed of target row i."),
    out: Optional[Path] = typer.Option(None, "--out", "--output", help="Results file for --input: .npz, .csv or .json (by extension)."),
    refine: bool = typer.Option(False, "--refine", help="Refine the network's answer with Newton to --tol."),
    tol: float = typer.Option(1e-10, "--tol", help="Residual tolerance of the refinement (> 0)."),
    solutions: int = typer.Option(0, "--solutions", help="With --refine, on a URDF arm with a seed (or a seeded network): "
                                  "also up to K distinct solutions per target, in order of phi measured from the seed."),
    lock: Optional[List[str]] = typer.Option(None, "--lock", help="Hold a joint at a value: --lock NAME=VALUE "
        "(URDF joint name or 0-based index; rad; repeatable). The other joints solve the task, phi over them; implies --refine."),
    path: Optional[Path] = typer.Option(None, "--path", help="A path: the rows of FILE (read as --input's) are its points in order; "
        "the answer is a joint trajectory from --seed (default home) without a branch flip, breaks named (seeded networks)."),
    max_joint_step: Optional[float] = typer.Option(
        None, "--max-joint-step", help="With --path: the largest joint move between points (rad; default from the path's spacing)."),
    scene: Optional[Path] = typer.Option(
        None, "--scene", help="Obstacles (a YAML scene, docs/collision.md): an answer must keep clear of them (URDF arms)."),
    margin: Optional[float] = typer.Option(None, "--margin", help="Collision checking: the least distance (m) an answer keeps "
                                           "between checked bodies (default the checkpoint's arm.collision.margin, else 0)."),
    self_collision: Optional[bool] = typer.Option(None, "--self-collision/--no-self-collision", help="Check the arm against itself "
                                                  "(default the checkpoint's arm.collision.self_collision)."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object (with q for every target)."),
):
    """Inverse kinematics with the trained network (one target, a file of targets, or a path).

    Every result says its status (reachable, unreachable, z_not_attained,
    not_converged, in_collision), the position error (m) and the z error apart, and
    in_domain: whether the target lies in the region and z range the
    network was trained on (outside it the answer is an extrapolation).

    Seeded solving: --seed Q1 .. Qn (one target) or --seeds FILE (with
    --input, row i the seed of target row i) is the posture the arm is in.
    phi is measured from it (q0 = seed) and, on a URDF arm, the answer is the
    constrained optimum reached continuously from it anywhere in the
    workspace, by route direct, proposal (learned starts), steps or restart (reported with the number of
    steps and restarts). Results report displacement |q - seed| and
    max_joint_move max_i |q_i - seed_i| (rad), from the checkpoint's home
    without a seed; the table, --json and --out (csv: seed_1..seed_n,
    displacement, max_joint_move, route, steps, restarts) carry them. A seed
    of the wrong length, not finite or outside the joint limits is refused
    with one error line naming the row.
    """
    if path is not None:
        _solve_path(ckpt, path, x, p, input_, seed, seeds, solutions, out, max_joint_step, tol, as_json, scene, margin, self_collision)
        return
    if max_joint_step is not None:
        raise UsageFailure("--max-joint-step goes with --path FILE")
    _solve_targets(ckpt, x, p, quat, z, seed, input_, seeds, out, refine, tol, solutions, lock, as_json, scene, margin, self_collision)


def _solve_path(ckpt: Path, path: Path, x, p, input_, seed, seeds, solutions: int, out: Optional[Path], max_joint_step,
                tol: float, as_json: bool, scene, margin, self_collision) -> None:
    """`mnn solve --path FILE` [--seed]: the options checked, the checkpoint loaded, the path solved (cli.paths)."""
    from mnn_torch.runtime.network_ik import load_network_ik

    _check_path_options(x, p, input_, seeds, solutions, out, tol)
    check_checkpoint_path(ckpt)
    solver = load_network_ik(ckpt)
    solve_path_file(solver, path, _check_seed(solver.arm, seed), out, max_joint_step, tol, as_json,
                    _check_collision(solver, scene, margin, self_collision))


def _solve_targets(ckpt: Path, x, p, quat, z, seed, input_, seeds, out: Optional[Path], refine: bool, tol: float,
                   solutions: int, lock, as_json: bool, scene, margin, self_collision) -> None:
    """`mnn solve --x` / `--p` [--quat] / `--input`: the options checked, the checkpoint loaded, one target
    (:func:`_solve_one`) or the file (:func:`_solve_file`) solved."""
    from mnn_torch.runtime.network_ik import load_network_ik

    _check_solve_options(x, p, quat, input_, out, tol, seed, seeds)
    if solutions < 0 or (solutions and not (refine or lock)):
        raise UsageFailure(f"--solutions K takes K >= 1 with --refine, got {solutions}" + ("" if refine else " without --refine"))
    check_checkpoint_path(ckpt)
    solver = load_network_ik(ckpt)
    _check_target_for_task(solver.arm.task, x, p, quat)
    locks = _check_lock(solver.arm, lock, z)
    collision = _check_collision(solver, scene, margin, self_collision)
    refine = refine or locks is not None
    if solutions and locks is None and (solver.arm.task == "planar" or not (solver.seeded or seed or seeds is not None)):
        raise UsageFailure("--solutions is for seeded solves of a URDF arm: give --seed (or --seeds), or use a seeded network")
    if input_ is None:
        _solve_one(solver, list(x) if x is not None else list(p) + list(quat or []), z, refine, tol, as_json, seed, solutions,
                   locks, collision)
    else:
        _solve_file(solver, input_, out, refine, tol, as_json, seeds, solutions, locks, collision)


def _check_collision(solver, scene: Optional[Path], margin: Optional[float], self_collision: Optional[bool]) -> dict:
    """The solve() keywords of --scene, --margin and --self-collision, the scene read and the
    checker built once; UsageFailure for a bad scene, margin or geometry."""
    if scene is None and margin is None and self_collision is None:
        return {}
    if margin is not None and not (margin >= 0 and math.isfinite(margin)):
        raise UsageFailure(f"--margin must be >= 0 (m), got {margin:g}")
    try:
        checker = solver.collision_model(scene, margin, self_collision)
    except ValueError as e:  # SceneError, CollisionError
        raise UsageFailure(str(e)) from None
    if checker is None:
        raise UsageFailure("--margin checks collisions: give --scene FILE or --self-collision")
    return {"scene": checker.scene, "margin": checker.margin, "self_collision": checker.self_collision}


def _check_lock(arm, lock, z) -> Optional[dict]:
    """The --lock NAME=VALUE entries as {name or index: value}, checked against the arm (None
    without --lock); UsageFailure for a bad entry."""
    from mnn_torch.runtime.lock import parse_lock

    if not lock:
        return None
    if arm.task == "planar":
        raise UsageFailure("--lock is for URDF arms")
    if z and any(v != 0 for v in z):
        raise UsageFailure("--lock leaves z at 0: the optimality condition is over the free joints")
    out = {}
    for entry in lock:
        name, sep, value = entry.partition("=")
        if not sep or not name.strip():
            raise UsageFailure(f"--lock {entry!r}: write NAME=VALUE (a URDF joint name or index, then rad)")
        try:
            out[name.strip()] = float(value)
        except ValueError:
            raise UsageFailure(f"--lock {entry!r}: {value!r} is not a number") from None
    try:
        parse_lock(arm, out)
    except ValueError as e:
        raise UsageFailure(f"--{e}") from None
    return out


def _check_path_options(x, p, input_, seeds, solutions, out, tol: float) -> None:
    """UsageFailure for an option that does not go with --path."""
    if x is not None or p is not None or input_ is not None or seeds is not None or solutions:
        raise UsageFailure("--path FILE takes its points from the file: leave out --x, --p, --input, --seeds and --solutions "
                           "(give the start posture with --seed Q1 .. Qn)")
    if out is not None:
        check_out_file("--out", out, OUT_SUFFIXES)
    if not tol > 0:
        raise UsageFailure(f"--tol must be > 0, got {tol:g}")


def _check_solve_options(x, p, quat, input_, out, tol: float, seed=None, seeds=None) -> None:
    """UsageFailure for a combination of `mnn solve` options that does not go together."""
    if sum(v is not None for v in (x, p, input_)) != 1:
        raise UsageFailure("give exactly one of --x X1 X2 (planar), --p X Y Z (URDF arms) or --input FILE")
    if quat is not None and p is None:
        raise UsageFailure("--quat goes with --p X Y Z")
    if seed and seeds is not None:
        raise UsageFailure("give --seed Q1 .. Qn (one target) or --seeds FILE (with --input), not both")
    if seeds is not None and input_ is None:
        raise UsageFailure("--seeds FILE goes with --input FILE (one seed row per target row); for one target give --seed Q1 .. Qn")
    if seed and input_ is not None:
        raise UsageFailure("--seed is for one target; with --input give --seeds FILE (row i the seed of target row i)")
    if out is not None and input_ is None:
        raise UsageFailure("--out goes with --input (a single target is printed)")
    if out is not None:
        check_out_file("--out", out, OUT_SUFFIXES)
    if not tol > 0:
        raise UsageFailure(f"--tol must be > 0, got {tol:g}")


def _check_target_for_task(task: str, x, p, quat) -> None:
    """UsageFailure where the one target given (--x, --p [--quat]) does not fit the checkpoint's task."""
    if x is not None and task != "planar":
        raise UsageFailure(f"this checkpoint is for a {task} task of a URDF arm: give --p X Y Z" + (" --quat QW QX QY QZ" if task == "pose" else ""))
    if p is not None:
        if task == "planar":
            raise UsageFailure("this checkpoint is for a planar arm: give --x X1 X2")
        if (quat is None) != (task == "position"):
            raise UsageFailure("a pose task needs --quat QW QX QY QZ" if task == "pose" else "a position task takes no --quat")


def register(app) -> None:
    """Attach `mnn solve` to ``app`` (called by cli.main)."""
    app.command("solve", cls=SolveCommand)(guard(solve_cmd))
