"""Markdown tables of `mnn bench --json` outputs: the workspace section (:func:`workspace_table`,
its README short form :func:`workspace_headline`), the criteria, paths and collision sections.

``python -m mnn_cli.bench.tables --workspace W [--readme README.md] [--workspace-doc
docs/workspace.md] [--criteria C --criteria-doc docs/criteria.md] [--paths P --paths-doc
docs/paths.md] [--collision K --collision-doc docs/collision.md]`` (``make docs``) writes each
table between its markers (``<!-- workspace:begin -->`` ...) of the pages named, under a
generated-by line; running it twice changes nothing. A file that is not the bench output asked
for is one line on stderr and exit code 2.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Optional, Sequence

from mnn_torch.paper.tables import ReportError, exit_code, rewrite_block, write_generated

from .common import ratio


def _cell(v, fmt: str = "{:.4g}") -> str:
    return "-" if v is None else fmt.format(v)


def _at(d: dict, tol: str):
    """A solver's solved fraction at the tolerance key ``tol`` (None where it has none)."""
    return (d.get("solved_at") or {}).get(tol)


def _pct(v) -> str:
    """A fraction as a percentage with two decimals ("-" for None)."""
    return _cell(None if v is None else 100 * v, "{:.2f}%")


def workspace_table(ws: dict) -> str:
    """The workspace section of a bench result (``result["workspace"]``) as markdown tables:
    the whole workspace from both seed sets, ours beside Newton from the seed and TRAC-IK, then
    the seeded steps. Every figure is the run's."""
    tk = ws.get("trac_ik", {})
    have_tk = "home" in tk
    L = [f"{ws['targets']} pose targets (joint angles uniform inside the limits, then FK); TRAC-IK on the first "
         f"{tk.get('subset', 0) if have_tk else 0} (Speed and Distance, 5 ms, epsilon 1e-5, one call each). "
         "Solved: the pose to the tolerance inside the limits, checked with the arm's FK.", "",
         "| seeds | solver | solved at 1e-10 | at 1e-5 | solves/s | iterations (median) | median abs(q - seed) (rad) |",
         "|---|---|---|---|---|---|---|"]
    L += _seed_set_rows(ws, tk, have_tk)
    routes = "; ".join(f"seeds {name}: " + ", ".join(f"{r} {c}" for r, c in ws["seed_sets"][name]["ours"]["routes"].items())
                       for name in ("home", "random"))
    L += ["", "How our batched answers were found (direct and steps: the seeded network's; proposal: the starts "
          f"network's; restart: the fixed table): {routes}."]
    L += _starts_lines(ws)
    L += ["", *_one_call_table(ws)]
    L += _seeded_steps_lines(ws, tk, have_tk)
    L += _solutions_and_stream_lines(ws)
    c = ws.get("conditions", {})
    L += ["", f"Machine: {c.get('cores_usable')} cores, {c.get('torch_threads')} torch threads, load average "
          f"{c.get('load_average_1m_start')} at the start and {c.get('load_average_1m_end')} at the end; "
          f"model: {ws.get('model', {}).get('source', '-')}."]
    return "\n".join(L)


def _seed_set_rows(ws: dict, tk: dict, have_tk: bool) -> list:
    """The whole-workspace rows of :func:`workspace_table`: per seed set, ours, the table-only run,
    Newton from the seed and TRAC-IK's modes."""
    L = []
    for name in ("home", "random"):
        s = ws["seed_sets"][name]
        o, n = s["ours"], s["newton"]
        L.append(f"| {name} | network + Newton (batched) | {_pct(o['solved'])} | {_pct(_at(o, '1e-05'))} | "
                 f"{_cell(o['solves_per_s'], '{:.0f}')} | {_cell(o['iterations_median'])} | {_cell(o['displacement_median'], '{:.3g}')} |")
        L.append(f"| {name} | network + Newton (one call per target) | | | {_cell(o['solves_per_s_one_at_a_time'], '{:.0f}')} | | |")
        tb = s.get("ours_table")
        if tb:
            L.append(f"| {name} | the same, table starts only (batched) | {_pct(tb['solved'])} | {_pct(_at(tb, '1e-05'))} | "
                     f"{_cell(tb['solves_per_s'], '{:.0f}')} | {_cell(tb['iterations_median'])} | "
                     f"{_cell(tb['displacement_median'], '{:.3g}')} |")
        L.append(f"| {name} | Newton from the seed alone | {_pct(n['solved'])} | {_pct(_at(n, '1e-05'))} | "
                 f"{_cell(n['solves_per_s'], '{:.0f}')} | {_cell(n['iterations_median'])} | {_cell(n.get('displacement_median'), '{:.3g}')} |")
        if have_tk:
            for mode in ("speed", "distance"):
                r = tk[name][mode]
                L.append(f"| {name} | TRAC-IK {mode.capitalize()} | {_pct(r['solved'])} | {_pct(_at(r, '1e-05'))} | "
                         f"{_cell(r['solves_per_s'], '{:.0f}')} | | {_cell(r.get('displacement_median'), '{:.3g}')} |")
    return L


def _seeded_steps_lines(ws: dict, tk: dict, have_tk: bool) -> list:
    """The seeded-steps table of :func:`workspace_table` and the comparison with TRAC-IK under it."""
    L = []
    st = ws["seeded_steps"]
    o, n = st["ours"], st["newton"]
    L += ["", f"Seeded steps: {st['targets']} targets within {st['reach_m']} m and {st['reach_deg']} degrees of a seed "
          "uniform inside the limits.", "",
          "| solver | solved at 1e-10 | at 1e-5 | iterations (median) | median abs(q - seed) (rad) |", "|---|---|---|---|---|",
          f"| network alone: median error {st['network_position_error_mm_median']:.3g} mm, "
          f"{st['network_orientation_error_deg_median']:.3g} degrees | | | | |",
          f"| network + Newton | {_pct(o['solved'])} | {_pct(_at(o, '1e-05'))} | {_cell(o['iterations_median'])} | "
          f"{_cell(o['displacement_median'], '{:.3g}')} |",
          f"| Newton from the seed alone | {_pct(n['solved'])} | {_pct(_at(n, '1e-05'))} | {_cell(n['iterations_median'])} | "
          f"{_cell(n.get('displacement_median'), '{:.3g}')} |"]
    if have_tk:
        for mode in ("speed", "distance"):
            r = tk["seeded_steps"][mode]
            L.append(f"| TRAC-IK {mode.capitalize()} | {_pct(r['solved'])} | {_pct(_at(r, '1e-05'))} | | "
                     f"{_cell(r.get('displacement_median'), '{:.3g}')} |")
        s = tk["seeded_steps"]
        L += ["", f"On the {s['both_solved']} seeded-step targets both solved, our median abs(q - seed) is "
              f"{_cell(s['ours_vs_distance_displacement'], '{:.3f}')}x TRAC-IK Distance's; batched, ours runs at "
              f"{_cell(tk['home']['ours_batched_vs_speed_solves_per_s'], '{:.2f}')}x TRAC-IK Speed's solves/s (seed home) and "
              f"{_cell(tk['random']['ours_batched_vs_speed_solves_per_s'], '{:.2f}')}x (random seeds)."]
    else:
        L += ["", f"TRAC-IK: {tk.get('skipped', 'not run')}"]
    return L


def _solutions_and_stream_lines(ws: dict) -> list:
    """Every solution and the control-tick call of :func:`workspace_table` (none where the section has neither)."""
    L = []
    so = ws.get("solutions")
    if so:
        L += ["", f"Every solution (`solutions={so['k']}`, the first {so['targets']} targets, random seeds): ours "
              f"{so['ours_minima_mean']:.3g} minima of phi per target in {1e3 * so['ours_s'] / so['targets']:.3g} ms a target; "
              f"the reference (Newton from {so['reference_starts']} random starts per target) {so['reference_minima_mean']:.3g} "
              f"in {1e3 * so['reference_s'] / so['targets']:.3g} ms. Ours holds {_pct(so['recall'])} of the reference's "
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
    return L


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
                     f"{_cell(ratio(o['solves_per_s'], tb['solves_per_s']), '{:.2f}')}x the solves/s")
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


CR_BEGIN = "<!-- criteria:begin -->"
CR_END = "<!-- criteria:end -->"
#: The figure each criterion is compared by, its label, and the TRAC-IK rows beside it.
CR_KEYS = {"joint_limits": ("margin_median", "smallest limit margin (rad)", ("trac_ik_distance",)),
           "manipulability": ("manipulability_median", "manipulability sqrt(det(J J^T))", ("trac_ik_manip1", "trac_ik_manip2"))}
CR_SOLVERS = {"exact": "ours, exact (best sample along the self-motion manifold + Newton)",
              "network": "ours, network + Newton"}


def _hidden_note(hidden) -> str:
    """A network's hidden layer sizes in a table's words: "3 x 256 hidden", "hidden 256, 128"."""
    if len(set(hidden)) == 1:
        return f"{len(hidden)} x {hidden[0]} hidden"
    return "hidden " + ", ".join(str(h) for h in hidden)


def criteria_table(cr: dict) -> str:
    """The criteria section of an ``mnn bench --criteria --json`` output (``result["criteria"]``) as
    markdown: per criterion and solver, solved, solves/s and the criterion's figure, and for ours
    the fraction of the targets both solved where ours is at least TRAC-IK's."""
    g = lambda v, fmt="{:.3g}": "-" if v is None else fmt.format(v)  # noqa: E731
    L = [f"{cr['targets']} pose targets of the {cr['region']}; ours solved to 1e-10, TRAC-IK (5 ms, epsilon 1e-5) "
         "to 1e-5, both checked by our FK inside the joint limits.", "",
         "| criterion | solver | solved | solves/s | median figure | at least TRAC-IK's (targets both solved) | solves/s over TRAC-IK's |",
         "|---|---|---|---|---|---|---|"]
    for name, (key, label, peers) in CR_KEYS.items():
        sec = cr.get(name)
        if not sec:
            continue
        for sname, slabel in CR_SOLVERS.items():
            row = sec.get(sname)
            if row is None:
                continue
            vs = [(p, sec[p].get(f"vs_{sname}")) for p in peers if isinstance(sec.get(p), dict) and sec[p].get(f"vs_{sname}")]
            extra = "; ".join(f"{sec[p]['solver'].split(' from ')[0]} {g(v['ours_at_least_theirs'] * 100, '{:.1f}')}% of {v['both_solved']}"
                              for p, v in vs)
            ratio = ", ".join(f"{g(v['ours_vs_theirs_solves_per_s'])}x" for _, v in vs)
            trained = ([f"{row['heads']} heads"] if row.get("heads", 1) > 1 else []) + (
                [_hidden_note(row["hidden"])] if row.get("hidden") else []) + (
                [f"robust loss {row['loss_robust']:g}"] if row.get("loss_robust") is not None else [])
            how = ", ".join(trained) + "; " if trained else ""
            alone = (f" ({how}network alone {row['alone_position_mm_median']:.3g} mm / {row['alone_orientation_deg_median']:.3g} deg median"
                     + (f"; {row['descended'] * 100:.1f}% walked down from a maximum" if "descended" in row else "") + ")"
                     if "alone_position_mm_median" in row else "")
            L.append(f"| {name} | {slabel}{alone} | {g(row['solved'] * 100, '{:.1f}')}% | {g(row['solves_per_s'], '{:,.0f}')} | "
                     f"{label} {g(row.get(key))} | {extra or '-'} | {ratio or '-'} |")
        for p in peers:
            row = sec.get(p)
            if isinstance(row, dict) and "solver" in row:
                L.append(f"| {name} | {row['solver']} | {g(row['solved_at_1e-5'] * 100, '{:.1f}')}% | "
                         f"{g(row['solves_per_s'], '{:,.0f}')} | {label} {g(row.get(key))} | - | - |")
    return "\n".join(L) + "\n"


def paths_table(p: dict) -> list:
    """The markdown lines of the paths section."""
    o, t = p["ours"], p.get("trac_ik", {})
    L = [f"{p['paths']} paths, {p['points']} points (median {p['points_per_path_median']:.0f} per path): joint-space "
         f"splines through {p['knots']} random postures {p['margin_rad']} rad inside the limits, {p['step_rad']} rad "
         f"per point at most, as poses. Each has a continuous solution (its spline). Bound on a joint's step: median "
         f"{p['bound_median_rad']:.3g} rad.", "",
         "| | paths without a flip | flips | total joint motion, median (rad) | per point (us) |",
         "|---|---|---|---|---|",
         f"| ours (`solve_path`) | {o['continuous']} (with an alternative: {o['continuous_or_alternative']}) | "
         f"{o['breaks']} ({', '.join(f'{k} {v}' for k, v in sorted(o['break_reasons'].items())) or 'none'}) | "
         f"{o['motion_median']:.3g} | {o['us_per_point']:.0f} |"]
    if "skipped" in t:
        L.append(f"| TRAC-IK Distance | skipped: {t['skipped']} | | | |")
    else:
        L.append(f"| TRAC-IK Distance, seeded with the answer before | {t['continuous']} | {t['flips']} "
                 f"(no answer {t['misses']}) | {t['motion_median']:.3g} | {t['us_per_point']:.0f} |")
        L += ["", f"Ours answers a point {p['ours_vs_tracik_rate']:.3g}x as fast as TRAC-IK Distance in this run. Of ours, "
              f"{p['ours']['exact_points']} of {p['points']} points reach their pose to 1e-10 inside the limits; "
              f"{t['inexact']} of TRAC-IK's "
              f"({100 * t['inexact'] / max(p['points'], 1):.1f}%) are off by more than its epsilon 1e-5."]
    L.append(f"The splines themselves move {p['reference_motion_median']:.3g} rad (median).")
    return L


def collision_table(c: dict) -> list:
    """The markdown lines of the collision section."""
    o, ref, t = c["ours"], c["reference"], c.get("trac_ik", {})
    pct = lambda v: "-" if v is None else f"{100 * v:.1f}%"  # noqa: E731
    status = ", ".join(f"{k} {v}" for k, v in o["status"].items())
    L = [f"{c['targets']} whole-workspace pose targets (the poses of collision-free postures uniform inside the limits) "
         f"from collision-free random seeds, in `{c['scene']}` with self-collision on ({c['bodies']} bodies, "
         f"{c['pairs']['self']} self pairs, {c['pairs']['world']} body-obstacle pairs, margin {c['margin']:g} m). Solved "
         "collision-free: the pose to 1e-10 (TRAC-IK: its 1e-5) inside the limits, every checked pair apart.", "",
         "| | solved collision-free | collision-free solves/s | one call p50 / p99 (ms) |", "|---|---|---|---|",
         f"| ours (`solve(..., scene, self_collision=True)`) | {pct(o['free_solved'])} (reachable: {pct(o['reachable'])}) | "
         f"{o['free_solves_per_s']:,.0f} | {o['one_call']['p50_ms']:.3g} / {o['one_call']['p99_ms']:.3g} |"]
    if "skipped" in t:
        L.append(f"| TRAC-IK Speed with rejection | skipped: {t['skipped']} | | |")
    else:
        L.append(f"| TRAC-IK Speed with rejection (first {t['targets']} targets; re-seeded at random up to "
                 f"{1e3 * t['budget_s']:.0f} ms per target, {t['calls_mean']:.2g} calls on average) | {pct(t['free_solved'])} "
                 f"(ours on them: {pct(t['ours_free_solved_on_subset'])}) | {t['free_solves_per_s']:,.0f} "
                 f"(ours on them: {t['ours_free_solves_per_s_on_subset']:,.0f}, {t['ours_vs_tracik_free_solves_per_s']:.3g}x) | - |")
    L += ["", f"Statuses: {status}. Answers marked reachable that collide: {o['reachable_but_colliding']}. Without checking, "
          f"{pct(o['without_checking_colliding'])} of the answers marked reachable collide. The reference (the pose alone "
          f"from {ref['starts']} random starts on the first {ref['targets']} targets) finds a collision-free solution for "
          f"{pct(ref['has_free'])}; ours solves {pct(ref['ours_free_solved_where_it_has'])} of those collision-free. "
          f"The check alone: {c['checks_per_s']:,.0f} postures/s (2 threads)."]
    return L


WS_BEGIN = "<!-- workspace:begin -->"
WS_END = "<!-- workspace:end -->"
PATHS_BEGIN = "<!-- paths:begin -->"
PATHS_END = "<!-- paths:end -->"
COLLISION_BEGIN = "<!-- collision:begin -->"
COLLISION_END = "<!-- collision:end -->"


def _write_workspace(path: Path, readme: Optional[Path], doc: Optional[Path]) -> None:
    """The workspace tables of a bench result (its ``workspace`` section): the short form into
    ``readme``, the full tables into ``doc``."""
    try:
        with open(path) as f:
            data = json.load(f)
        ws = data.get("workspace", data)
        head = f"<!-- generated by `make docs` from {path.as_posix()}; do not edit by hand -->\n\n"
        bodies = [(readme, head + workspace_headline(ws)), (doc, head + workspace_table(ws))]
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as e:
        raise ReportError(f"{path}: not a bench result with a workspace section ({e.__class__.__name__}: {e})") from None
    for target, body in bodies:
        if target is not None:
            rewrite_block(target, body, create=False, begin=WS_BEGIN, end=WS_END)


def _write_criteria(path: Path, targets: Sequence[Path]) -> None:
    """The criteria table of a bench output (or of its ``criteria`` part) into each target file."""
    write_generated(path, targets, lambda d: criteria_table(d["criteria"] if "criteria" in d else d),
                    "a bench output with a criteria section", CR_BEGIN, CR_END)


def _write_paths(path: Path, targets: Sequence[Path]) -> None:
    """The paths table of a bench output (``mnn bench --paths --json``, its ``paths`` part) into each target file."""
    write_generated(path, targets, lambda d: "\n".join(paths_table(d["paths"] if "paths" in d else d)) + "\n",
                    "a bench output with a paths section", PATHS_BEGIN, PATHS_END)


def _write_collision(path: Path, targets: Sequence[Path]) -> None:
    """The collision table of a bench output (``mnn bench --collision --json``, its ``collision`` part) into each target file."""
    write_generated(path, targets, lambda d: "\n".join(collision_table(d["collision"] if "collision" in d else d)) + "\n",
                    "a bench output with a collision section", COLLISION_BEGIN, COLLISION_END)


def main(argv: Optional[Sequence[str]] = None) -> int:
    p = argparse.ArgumentParser(prog="python -m mnn_cli.bench.tables",
                                description="Write the bench tables of docs/ from `mnn bench --json` outputs.")
    p.add_argument("--readme", type=Path, help="README.md: the block between the workspace markers gets --workspace's short form")
    p.add_argument("--workspace", type=Path, help="an `mnn bench --workspace --json` output: its short form goes between the "
                   "workspace markers of --readme, its full tables between those of docs/workspace.md (--workspace-doc)")
    p.add_argument("--workspace-doc", type=Path, help="docs/workspace.md")
    p.add_argument("--criteria", type=Path, help="an `mnn bench --criteria --json` output: its table goes between the "
                   "criteria markers of docs/criteria.md (--criteria-doc)")
    p.add_argument("--criteria-doc", type=Path, help="docs/criteria.md")
    p.add_argument("--paths", type=Path, help="an `mnn bench --paths --json` output: its table goes between the paths "
                   "markers of docs/paths.md (--paths-doc)")
    p.add_argument("--paths-doc", type=Path, help="docs/paths.md")
    p.add_argument("--collision", type=Path, help="an `mnn bench --collision --json` output: its table goes between the "
                   "collision markers of docs/collision.md (--collision-doc)")
    p.add_argument("--collision-doc", type=Path, help="docs/collision.md")
    a = p.parse_args(argv)
    def write() -> None:
        if a.workspace is not None:
            _write_workspace(a.workspace, a.readme, a.workspace_doc)
        if a.criteria is not None:
            _write_criteria(a.criteria, [f for f in (a.criteria_doc,) if f is not None])
        if a.paths is not None and a.paths_doc is not None:
            _write_paths(a.paths, [a.paths_doc])
        if a.collision is not None and a.collision_doc is not None:
            _write_collision(a.collision, [a.collision_doc])

    return exit_code(write)


if __name__ == "__main__":
    sys.exit(main())
