"""`mnn solve CKPT --path FILE [--seed Q1 .. Qn] [--max-joint-step R] [--out FILE] [--json]`.

The rows of FILE (read as `--input`'s targets: .npy or .csv, a bad row is one error naming it)
are the points of one path in order; the answer is NetworkIK.solve_path's joint trajectory
from the seed (default: the checkpoint's home). Output by the extension of --out: ``.npz``
(q, status, route, step, residual, break_index, break_reason, alternatives (A, T, n),
alternative_motion, alternative_anchor), ``.csv`` (one row per point: index, x, z, q, status,
route, step, residual, break) or ``.json`` ({"summary": ..., "points": [...], "alternatives":
[...]}); with collision checking (``--scene``, ``--self-collision``) also each point's clearance
and contact, points that collide marked in_collision. Exit 1 where the path breaks (one line
naming the first break), after the output.
"""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Optional

import numpy as np

from mnn_cli.common import RuntimeFailure, UsageFailure, print_json, table
from mnn_cli.targets import read_targets


def _summary(path: Path, out: Optional[Path], res) -> dict:
    return {"path": str(path), "output": None if out is None else str(out), "points": int(len(res.q)),
            "continuous": bool(res.continuous), "max_joint_step": float(res.max_joint_step),
            "breaks": [{"index": b.index, "reason": b.reason} for b in res.breaks],
            "status": {s: res.status_names().count(s) for s in sorted(set(res.status_names()))},
            "motion": res.motion, "largest_step": res.largest_step, "residual_max": float(res.residual.max()),
            "alternatives": [{"anchor": a.anchor, "motion": a.motion, "largest_step": a.largest_step}
                             for a in res.alternatives]}


def _points(x, z, res) -> list:
    names, broken = res.status_names(), {b.index: b.reason for b in res.breaks}
    from mnn_torch.runtime.seeded import ROUTES

    checked = res.clearance is not None
    return [{"index": t, "x": x[t].tolist(), "z": z[t].tolist(), "q": res.q[t].tolist(), "status": names[t],
             "route": ROUTES[int(res.route[t])], "step": float(res.step[t]), "residual": float(res.residual[t]),
             "break": broken.get(t),
             **({"clearance": float(res.clearance[t]), "contact": res.contact[t]} if checked else {})} for t in range(len(x))]


def _write(out: Path, x, z, res, summary: dict) -> None:
    from mnn_torch.io import atomic_write, json_text

    suffix = out.suffix.lower()
    if suffix == ".npz":
        T, n = res.q.shape
        alts = np.array([a.q.numpy() for a in res.alternatives]).reshape(-1, T, n)
        arrays = dict(x=x, z=z, q=res.q.numpy(), status=np.array(res.status_names()), route=res.route.numpy(),
                      step=res.step.numpy(), residual=res.residual.numpy(),
                      break_index=np.array([b.index for b in res.breaks], np.int64),
                      break_reason=np.array([b.reason for b in res.breaks], dtype="<U16"), alternatives=alts,
                      alternative_motion=np.array([a.motion for a in res.alternatives]),
                      alternative_anchor=np.array([a.anchor for a in res.alternatives], np.int64))
        if res.clearance is not None:
            arrays.update(clearance=res.clearance.numpy(), contact=np.array(res.contact))
        atomic_write(out, lambda f: np.savez(f, **arrays))
    elif suffix == ".json":
        doc = {"summary": summary, "points": _points(x, z, res),
               "alternatives": [{"anchor": a.anchor, "motion": a.motion, "q": a.q.tolist()} for a in res.alternatives]}
        atomic_write(out, lambda f: f.write(json_text(doc, indent=1)), mode="w")
    else:
        n = res.q.shape[1]
        header = ["index", *[f"x{j + 1}" for j in range(x.shape[1])], *[f"z{j + 1}" for j in range(z.shape[1])],
                  *[f"q{j + 1}" for j in range(n)], "status", "route", "step", "residual", "break",
                  *(["clearance", "contact"] if res.clearance is not None else [])]

        def write(f):
            w = csv.writer(f, lineterminator="\n")
            w.writerow(header)
            for p in _points(x, z, res):
                w.writerow([p["index"], *map(repr, p["x"]), *map(repr, p["z"]), *map(repr, p["q"]), p["status"], p["route"],
                            repr(p["step"]), repr(p["residual"]), p["break"] or "",
                            *([repr(p["clearance"]), p["contact"]] if "clearance" in p else [])])

        atomic_write(out, write, mode="w")


def solve_path_file(solver, path: Path, seed: Optional[list], out: Optional[Path], max_joint_step: Optional[float],
                    tol: float, as_json: bool, collision: Optional[dict] = None) -> None:
    """Solve the path in ``path``, write --out, print the summary; RuntimeFailure on a break."""
    if solver.arm.task == "planar" or not solver.seeded:
        raise UsageFailure("--path needs a seeded network of a URDF arm (data.region.kind: seeded)")
    if max_joint_step is not None and not (np.isfinite(max_joint_step) and max_joint_step > 0):
        raise UsageFailure(f"--max-joint-step must be a finite number > 0 (rad), got {max_joint_step:g}")
    x, z = read_targets(path, solver.arm.r, solver.arm)
    res = solver.solve_path(x, z, seed=None if seed is None else np.array(seed), max_joint_step=max_joint_step, tol=tol,
                            **(collision or {}))
    summary = _summary(path, out, res)
    if out is not None:
        _write(out, x, z, res, summary)
    if as_json:
        print_json(summary if out is not None else {**summary, "points": _points(x, z, res)})
    else:
        breaks = ", ".join(f"{b.index} ({b.reason})" for b in res.breaks[:8]) + (" ..." if len(res.breaks) > 8 else "")
        rows = [("points", summary["points"]), ("status counts", ", ".join(f"{k} {v}" for k, v in summary["status"].items())),
                ("bound on a joint's step between points (rad)", f"{res.max_joint_step:.6g}"),
                ("breaks", breaks or "none"), ("total joint motion (rad)", f"{res.motion:.6g}"),
                ("largest joint step (rad)", f"{res.largest_step:.6g}"),
                ("continuous alternatives (motion, rad)", ", ".join(f"{a.motion:.4g}" for a in res.alternatives) or "none")]
        table(f"solve path {path}" + (f" -> {out}" if out is not None else ""), rows)
    if res.breaks:
        b = res.breaks[0]
        raise RuntimeFailure(f"{path}: the path breaks at point {b.index} ({b.reason}): a joint would move more than "
                             f"{res.max_joint_step:.3g} rad; {len(res.breaks)} break(s), "
                             f"{len(res.alternatives)} continuous alternative(s)")
