"""Markdown tables of the paper's section-4 figures from ``mnn reproduce`` reports.

Pure functions from one or several ``report.json`` files (several seeds,
several machines) to markdown: Table 1 (E1), the Fig. 5 line (E2), E3 per
case, controller and plant (Figs. 6-8), the ablation of the paper's
ambiguous readings and the optimizer race. Each figure is the value of the
first report (its seed and machine are named under the table) and, when
several reports are given, the spread min - max over them with the number of
runs that hold the figure.

``python -m mnn_torch.paper.tables --report R1 [--report R2 ...] --results
docs/results.md --readme README.md`` (``make docs``) writes the generated
section of docs/results.md and the headline table between
``<!-- results:begin -->`` and ``<!-- results:end -->`` in README.md; running
it twice changes nothing. ``--track`` and ``--paper-seeded`` (``mnn eval --json``
reports) write the tracking table of docs/control.md and the paper-seeded table
of docs/readings.md. The tables of ``mnn bench`` outputs are written by
``python -m mnn_cli.bench.tables``, which imports this module.

A report may also be the flat figures of a run whose report is gone
(``{"figures": {"ours.paper.sse": ...}, "seed": .., "machine": ..}``, as
``mnn reproduce --write-band`` accepts): it adds to the spread of the figures
it holds.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Optional, Sequence

from ..io import write_text

BEGIN = "<!-- results:begin -->"
END = "<!-- results:end -->"

#: The paper's own figures (section 4): Table 1 and the Fig. 5 read-offs.
PAPER_SSE = 0.05
PAPER_SSET = 0.08

PLANTS = (("singular", "ideal"), ("singular_mujoco", "MuJoCo"))
CONTROLLERS = ("rmrc", "neural", "dls", "pinv")
CONTROLLER_NAMES = {"rmrc": "RMRC (eq. 11)", "neural": "neural", "dls": "DLS", "pinv": "pinv (eq. 1)"}


class ReportError(ValueError):
    """A report that cannot be read; the message is one line naming the file."""


@dataclass
class Run:
    """One report: its flat figures, seed, machine and where it came from."""

    figures: dict
    seed: int
    machine: dict
    source: str
    wall_s: Optional[float] = None
    full: bool = True
    ablation_labels: Optional[dict] = None
    optimizers: Optional[list] = None


# ------------------------------------------------------------------ reading
def _flatten(prefix: str, obj, out: dict) -> None:
    if isinstance(obj, dict):
        for k, v in obj.items():
            _flatten(f"{prefix}.{k}" if prefix else str(k), v, out)
    elif isinstance(obj, bool) or (isinstance(obj, (int, float)) and obj is not None):
        out[prefix] = obj


def _number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(float(v))


def run_from_report(report, source: str = "report") -> Run:
    """A :class:`Run` from a parsed report (a full ``mnn reproduce`` report.json
    or the flat ``{"figures": ...}`` form). Raises :class:`ReportError`."""
    if not isinstance(report, dict):
        raise ReportError(f"{source}: not an mnn reproduce report (a JSON object is expected)")
    seed = report.get("seed", 0)
    machine = report.get("machine") or {}
    if not isinstance(machine, dict) or not isinstance(seed, int) or isinstance(seed, bool):
        raise ReportError(f"{source}: not an mnn reproduce report (seed must be an integer, machine an object)")
    if "ours" not in report and isinstance(report.get("figures"), dict):
        figs = {k: v for k, v in report["figures"].items() if isinstance(v, bool) or _number(v)}
        run = Run(figs, seed, machine, source, report.get("wall_s"), full=False)
    else:
        try:
            figs: dict = {}
            _flatten("ours", report["ours"], figs)
            for r in report.get("ablation", []):
                figs[f"ablation.{r['name']}.sse"] = r["sse"]
                figs[f"ablation.{r['name']}.sset"] = r["sset"]
            labels = {r["name"]: dict(r["label"]) for r in report.get("ablation", [])}
            for name, t in (report.get("training") or {}).items():
                figs[f"training.{name}.iterations"] = t["iterations"]
            optimizers = [dict(r) for r in report.get("optimizers", [])]
            for r in optimizers:
                r["label"]["optimizer"], r["sse"], r["stopped_because"]
        except (KeyError, TypeError, AttributeError) as e:
            raise ReportError(f"{source}: not an mnn reproduce report (missing or malformed {e})") from None
        run = Run(figs, seed, machine, source, report.get("wall_s"), True, labels, optimizers)
    for key in ("ours.paper.sse", "ours.paper.sset"):
        if not _number(run.figures.get(key)):
            raise ReportError(f"{source}: not an mnn reproduce report (no number at {key})")
    return run


def load_run(path) -> Run:
    """A :class:`Run` from a report file; a missing, unreadable or malformed
    file raises :class:`ReportError` with one line naming it."""
    try:
        text = Path(path).read_text()
    except OSError as e:
        raise ReportError(f"{path}: cannot read the report ({e.strerror or e})") from None
    try:
        report = json.loads(text)
    except ValueError as e:
        raise ReportError(f"{path}: not valid JSON ({e})") from None
    return run_from_report(report, str(path))


# --------------------------------------------------------------- formatting
def fmt(v) -> str:
    """A figure as printed in the tables: 3 significant digits, flags yes / no."""
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if not _number(v):
        return str(v)
    return f"{float(v):.3g}"


def machine_label(run: Run) -> str:
    """The machine a run names: its ``name`` or ``cpu`` if recorded, else CPUs, platform, torch."""
    m = run.machine
    parts = [str(m[k]) for k in ("name", "cpu") if m.get(k)]
    if m.get("cpus"):
        parts.append(f"{m['cpus']} CPUs")
    if m.get("platform"):
        parts.append(str(m["platform"]))
    if m.get("torch"):
        parts.append(f"torch {m['torch']}")
    if m.get("workers"):
        parts.append(f"{m['workers']} worker processes")
    return ", ".join(parts) or "machine not recorded"


def run_line(i: int, run: Run) -> str:
    wall = f", {float(run.wall_s):.0f} s wall" if _number(run.wall_s) else ""
    kind = "" if run.full else " (figures only)"
    return f"- run {i}: `{run.source}`{kind}: seed {run.seed}, {machine_label(run)}{wall}"


def spread(values: Sequence) -> Optional[tuple]:
    """(min, max, count) of the finite numbers in ``values``; None if there are none."""
    nums = [float(v) for v in values if _number(v)]
    return (min(nums), max(nums), len(nums)) if nums else None


def spread_cell(values: Sequence) -> str:
    s = spread(values)
    return "-" if s is None else f"{fmt(s[0])} - {fmt(s[1])} ({s[2]})"


def flag_cell(values: Sequence) -> str:
    """How many of the runs holding the flag have it set: "k of N"."""
    flags = [v for v in values if isinstance(v, bool)]
    if not flags:
        return "-"
    return f"{sum(flags)} of {len(flags)}"


def _table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> list:
    return ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)] + ["| " + " | ".join(r) + " |" for r in rows]


def _figure_rows(runs: Sequence[Run], items: Sequence[tuple]) -> list:
    """Rows (quantity, paper, run 1, [spread]) for (quantity, paper, key) items."""
    rows = []
    for quantity, paper, key in items:
        vals = [r.figures.get(key) for r in runs]
        row = [quantity, paper, fmt(vals[0])]
        if len(runs) > 1:
            row.append(flag_cell(vals) if any(isinstance(v, bool) for v in vals) else spread_cell(vals))
        rows.append(row)
    return rows


def _header(runs: Sequence[Run], first: str = "ours, run 1") -> list:
    return [first] + (["ours, min - max (runs)"] if len(runs) > 1 else [])


TABLE1 = (
    ("SSE (training, 1000 points)", fmt(PAPER_SSE), "ours.paper.sse"),
    ("SSET (test, 500 points inside the training region)", fmt(PAPER_SSET), "ours.paper.sset"),
    ("SSET (test, 500 points just outside it)", fmt(PAPER_SSET), "ours.paper.sset_outside"),
    ("position error, test inside, median (m)", "-", "ours.paper.position_error_m.median"),
    ("joint RMS error, test inside (rad)", "-", "ours.paper.joint_rms_rad.test"),
)
FIG5 = (
    ("max Cartesian error (m)", "about 0.03", "ours.paper.tracking.line.neural.max_error_m"),
    ("RMS Cartesian error (m)", "-", "ours.paper.tracking.line.neural.rms_error_m"),
    ("max abs z = N^T dphi/dq", "about 0.15 (at the start)", "ours.paper.tracking.line.neural.max_abs_z"),
)
HEADLINE = (
    ("Table 1: SSE (training)", fmt(PAPER_SSE), "ours.paper.sse"),
    ("Table 1: SSET (test inside the training region)", fmt(PAPER_SSET), "ours.paper.sset"),
    ("Table 1: SSET (test just outside it)", fmt(PAPER_SSET), "ours.paper.sset_outside"),
    ("Fig. 5: max Cartesian error on the line (m)", "about 0.03", "ours.paper.tracking.line.neural.max_error_m"),
    ("Fig. 5: max abs z on the line", "about 0.15", "ours.paper.tracking.line.neural.max_abs_z"),
    ("E3 X3 (target outside the workspace): RMRC (eq. 11) unstable", "deviates very far", "ours.singular.tracking.X3.rmrc.unstable"),
    ("E3 X3: neural max deviation (m)", "stays close", "ours.singular.tracking.X3.neural.max_dev_m"),
)


def table1(runs: Sequence[Run]) -> str:
    """Table 1 (E1): SSE, SSET inside and outside the training region."""
    return "\n".join(_table(["quantity", "paper"] + _header(runs), _figure_rows(runs, TABLE1)))


def fig5(runs: Sequence[Run]) -> str:
    """The Fig. 5 line (E2): max and RMS error, max abs z along x2 = -x1 + 2."""
    return "\n".join(_table(["quantity", "paper"] + _header(runs), _figure_rows(runs, FIG5)))


def _cases(runs: Sequence[Run], preset: str) -> list:
    """E3 case names in the order of the first run that has them (not the E2 line)."""
    for r in runs:
        cases = []
        for key in r.figures:
            parts = key.split(".")
            if len(parts) >= 5 and parts[:3] == ["ours", preset, "tracking"] and parts[3] != "line" and parts[3] not in cases:
                cases.append(parts[3])
        if cases:
            return cases
    return []


def e3(runs: Sequence[Run]) -> str:
    """E3 (Figs. 6-8): per case, controller and plant the max deviation from
    the path and whether the run went unstable. An unstable run's deviation is
    chaotic: it is shown for run 1 in brackets and left out of the spread."""
    header = ["case", "controller", "plant", "max dev (m), run 1", "unstable, run 1"]
    if len(runs) > 1:
        header += ["max dev (m), min - max over stable runs (runs)", "unstable in"]
    rows = []
    for case in _cases(runs, "singular"):
        for ctl in CONTROLLERS:
            for preset, plant in PLANTS:
                base = f"ours.{preset}.tracking.{case}.{ctl}"
                flags = [r.figures.get(base + ".unstable") for r in runs]
                devs = [r.figures.get(base + ".max_dev_m") for r in runs]
                if all(f is None for f in flags) and all(d is None for d in devs):
                    continue
                dev0 = fmt(devs[0]) if flags[0] is not True else (f"({fmt(devs[0])})" if devs[0] is not None else "-")
                row = [case, CONTROLLER_NAMES[ctl], plant, dev0, fmt(flags[0])]
                if len(runs) > 1:
                    stable = [d for d, f in zip(devs, flags) if f is False]
                    row += [spread_cell(stable), flag_cell(flags)]
                rows.append(row)
    return "\n".join(_table(header, rows))


def _label_cells(label: Optional[dict]) -> list:
    if not label:
        return ["-"] * 5
    mlp = label.get("model") == "mlp"
    di = label.get("direct_input")
    om = label.get("output_memory")
    return [str(label.get("q0_mode", "-")), str(label.get("model", "-")),
            "-" if mlp or label.get("memory_delay") is None else str(label["memory_delay"]),
            "-" if mlp or di is None else fmt(bool(di)), "-" if mlp or om is None else fmt(bool(om))]


def ablation(runs: Sequence[Run]) -> str:
    """The ablation rows (paper preset, 3000 iterations each): SSE and SSET per reading."""
    names, labels = [], {}
    for r in runs:
        for key in r.figures:
            if key.startswith("ablation.") and key.endswith(".sse"):
                name = key[len("ablation."):-len(".sse")]
                if name not in names:
                    names.append(name)
        for name, lb in (r.ablation_labels or {}).items():
            labels.setdefault(name, lb)
    header = ["q0 mode", "model", "memory_delay", "direct_input", "output memory", "SSE, run 1", "SSET, run 1"]
    if len(runs) > 1:
        header += ["SSE, min - max (runs)", "SSET, min - max (runs)"]
    rows = []
    for name in names:
        sse = [r.figures.get(f"ablation.{name}.sse") for r in runs]
        sset = [r.figures.get(f"ablation.{name}.sset") for r in runs]
        row = _label_cells(labels.get(name)) + [fmt(sse[0]), fmt(sset[0])]
        if len(runs) > 1:
            row += [spread_cell(sse), spread_cell(sset)]
        rows.append(row)
    return "\n".join(_table(header, rows))


def optimizers(runs: Sequence[Run]) -> str:
    """The optimizer race of run 1 (time to SSE 0.05 within 60 s): a wall-clock
    race, so it is one run's, on its machine, and has no spread."""
    first = next((r for r in runs if r.optimizers), None)
    if first is None:
        return ""
    rows = [[str(r["label"]["optimizer"]), fmt(r["stopped_because"] == "target_sse"), str(r.get("iterations", "-")),
             str(r.get("evaluations", "-")), fmt(r.get("wall_s")), fmt(r["sse"])] for r in first.optimizers]
    return "\n".join(_table(["optimizer", "reached 0.05", "iterations", "evaluations", "wall (s)", "SSE at the end"], rows))


def runs_list(runs: Sequence[Run]) -> str:
    return "\n".join(run_line(i + 1, r) for i, r in enumerate(runs))


def headline(runs: Sequence[Run]) -> str:
    """The README's table: Table 1, the Fig. 5 line and E3's X3 beside the paper."""
    return "\n".join(_table(["figure", "paper"] + _header(runs), _figure_rows(runs, HEADLINE))
                     + ["", "Runs:", "", runs_list(runs)])


def _note(runs: Sequence[Run]) -> str:
    if len(runs) == 1:
        return "Every figure is the value of run 1 (below)."
    return (f"Every figure is the value of run 1 and the spread min - max over the {len(runs)} runs below "
            "(in brackets: how many of them hold the figure).")


def results_section(runs: Sequence[Run]) -> str:
    """The generated part of docs/results.md."""
    L = ["<!-- generated by `python -m mnn_torch.paper.tables` (make docs) from the reports listed; do not edit by hand -->", "",
         "Made by `mnn reproduce --out results` (`make reproduce`), tables by `make docs`. " + _note(runs), "",
         "Runs:", "", runs_list(runs), "",
         "### Table 1 (E1): `configs/paper.yaml`, 3-15-3 MNN", "", table1(runs), "",
         "### Fig. 5 (E2): the line x2 = -x1 + 2, 60 samples, z = 0", "", fig5(runs), "",
         "### Figs. 6-8 (E3): `configs/singular.yaml`, arm (2, 0.5, 0.5), ideal plant and MuJoCo", "",
         "Max deviation of the end effector from the desired segment. A run that went unstable has a chaotic "
         "deviation: it is shown in brackets for run 1 and left out of the spread.", "",
         e3(runs), "",
         "### Ablation: the paper's ambiguous readings (`configs/paper.yaml`, 3000 iterations each)", "",
         ablation(runs), ""]
    opt = optimizers(runs)
    if opt:
        first = next(i for i, r in enumerate(runs) if r.optimizers)
        L += ["### Optimizers: time to SSE 0.05 within 60 s (`configs/paper.yaml`)", "",
              f"A wall-clock race: the figures are run {first + 1}'s on its machine and move with the machine and its load.", "",
              opt, ""]
    return "\n".join(L)


# ------------------------------------------------------------------ writing
def replace_block(text: str, body: str, source: str = "file", begin: str = BEGIN, end: str = END) -> str:
    """``text`` with the lines between ``begin`` and ``end`` replaced by ``body``;
    the markers and everything outside them stay byte for byte."""
    i = text.find(begin)
    j = text.find(end, i + len(begin)) if i >= 0 else -1
    if i < 0 or j < 0:
        raise ReportError(f"{source}: no {begin} ... {end} block to replace")
    nl = "\r\n" if "\r\n" in text else "\n"
    return text[: i + len(begin)] + nl + nl.join(body.strip("\n").split("\n")) + nl + text[j:]


def rewrite_block(path: Path, body: str, create: bool, begin: str = BEGIN, end: str = END) -> bool:
    """Replace the block in ``path`` (a new file holding only the block when
    ``create`` and it does not exist). Returns whether the file changed."""
    if path.exists():
        with open(path, newline="") as f:
            old = f.read()
    elif create:
        old = f"{begin}\n{end}\n"
    else:
        raise ReportError(f"{path}: no such file")
    new = replace_block(old, body, str(path), begin, end)
    if new != old or not path.exists():
        write_text(path, new)
        return True
    return False


TRACK_BEGIN = "<!-- track:begin -->"
TRACK_END = "<!-- track:end -->"
#: The controllers' names in the tracking table.
TRACK_NAMES = {"neural": "seeded network (no refinement)", "exact": "exact seeded IK (Newton from the measured posture)",
               "dls": "DLS rate control (with the path's feed-forward)"}


def track_table(track: dict) -> str:
    """The tracking across the workspace of an ``mnn eval`` report (``report["tracking"]["track"]``)
    as a markdown table: per plant and controller, the run's figures."""
    path = track["path"]
    f = lambda v, k=1e3, fmt="{:.3g}": "-" if v is None else fmt.format(k * v)  # noqa: E731
    L = [f"The flange once round a {2 * path['semi_axes_m'][0]:g} m x {2 * path['semi_axes_m'][1]:g} m ellipse "
         f"(span {path['span_m']:.2f} m, {path['length_m']:.2f} m long) while turning by {path['turn_deg']:g} degrees "
         f"and back, in {path['period_s']:g} s (peak {path['peak_speed_m_s']:.2f} m/s), then {path['hold_s']:g} s held; "
         "every controller queried at every 1 ms tick from the measured posture.", "",
         "| plant | controller | max deviation (mm) | RMS deviation (mm) | max orientation error (deg) | "
         "largest joint step per tick (rad) | largest commanded step (rad) | joint-limit margin (rad) | stable |",
         "|---|---|---|---|---|---|---|---|---|"]
    for plant in ("ideal", "mujoco"):
        runs = track.get(plant)
        if runs is None:
            continue
        for name, label in TRACK_NAMES.items():
            m = runs.get(name)
            if m is None:
                continue
            L.append(f"| {plant} | {label} | {f(m['max_dev_m'])} | {f(m['rms_dev_m'])} | "
                     f"{f(m.get('max_orient_err_deg'), 1.0)} | {f(m['max_joint_step_rad'], 1.0, '{:.2g}')} | "
                     f"{f(m.get('max_command_step_rad'), 1.0, '{:.2g}')} | {f(m['joint_limit_margin_rad'], 1.0, '{:.2f}')} | "
                     f"{'no: ' + str(m['reason']) if m['unstable'] else 'yes'} |")
    ratios = [f"{plant} {track[plant]['neural']['max_dev_m'] / track[plant]['dls']['max_dev_m']:.3g}x"
              for plant in ("ideal", "mujoco") if {"neural", "dls"} <= set(track.get(plant, {}))
              and track[plant]["dls"]["max_dev_m"] > 0]
    if ratios:
        L += ["", "The seeded network's max deviation over DLS's on the same path and plant: " + ", ".join(ratios) + "."]
    return "\n".join(L) + "\n"


def write_generated(path: Path, targets: Sequence[Path], render, what: str, begin: str, end: str) -> None:
    """The markdown ``render(data)`` makes of the JSON file ``path`` into each target file between
    ``begin`` and ``end``, under the generated-by line; one ReportError naming ``what`` the file
    is not, where it cannot be read or rendered."""
    try:
        with open(path) as f:
            data = json.load(f)
        body = f"<!-- generated by `make docs` from {path.as_posix()}; do not edit by hand -->\n\n" + render(data)
    except (OSError, ValueError, KeyError, TypeError, AttributeError, IndexError) as e:
        raise ReportError(f"{path}: not {what} ({e.__class__.__name__}: {e})") from None
    for t in targets:
        rewrite_block(t, body, create=False, begin=begin, end=end)


def _write_track(path: Path, targets: Sequence[Path]) -> None:
    """The tracking table of an eval report (or of its ``tracking.track`` part) into each target file."""
    write_generated(path, targets, lambda d: track_table(d["tracking"]["track"] if "tracking" in d else d),
                    "an eval report with a tracking.track section", TRACK_BEGIN, TRACK_END)


PS_BEGIN = "<!-- paper-seeded:begin -->"
PS_END = "<!-- paper-seeded:end -->"


def paper_seeded_table(ev: dict, run: Run, ev_source: str = "") -> str:
    """The paper's reading q0 = previous made learnable: the ``mnn eval --json`` report of
    configs/paper-seeded.yaml beside Table 1, the fixed-q0 preset and the ablation's
    q0 = previous rows of a reproduce run (run 1)."""
    f = run.figures
    g = lambda v: "-" if v is None else f"{v:.3g}"  # noqa: E731
    L = ["| run | q0 of phi | previous posture an input | SSE | SSET (inside) | SSET (just outside) |", "|---|---|---|---|---|---|",
         "| paper, Table 1 | - | - | 0.05 | 0.08 | 0.08 |",
         f"| configs/paper.yaml (run 1) | fixed | no | {g(f.get('ours.paper.sse'))} | {g(f.get('ours.paper.sset'))} | "
         f"{g(f.get('ours.paper.sset_outside'))} |"]
    for name, lb in sorted((run.ablation_labels or {}).items()):
        if lb.get("q0_mode") == "previous":
            what = "static MLP" if lb.get("model") == "mlp" else (
                f"MNN, memory_delay {lb.get('memory_delay')}, direct_input {str(lb.get('direct_input')).lower()}"
                + (", output memory" if lb.get("output_memory") else ""))
            L.append(f"| ablation (run 1): {what} | previous | no | {g(f.get(f'ablation.{name}.sse'))} | "
                     f"{g(f.get(f'ablation.{name}.sset'))} | - |")
    hidden = ev.get("model", {}).get("hidden") or []
    L.append(f"| configs/paper-seeded.yaml (MLP, {' + '.join(str(h) for h in hidden)} cells) | previous | yes | {g(ev['sse'])} | "
             f"{g(ev['sset'])} | {g(ev.get('sset_outside'))} |")
    line = ev.get("tracking", {}).get("line", {}).get("neural")
    out = "\n".join(L) + "\n"
    if line:
        out += (f"\nFig. 5's line, each point's seed the network's own previous answer: max error {g(line['max_error_m'])} m "
                f"(paper about 0.03; run 1 of configs/paper.yaml {g(f.get('ours.paper.tracking.line.neural.max_error_m'))}), "
                f"max abs z {g(line['max_abs_z'])} (paper about 0.15).\n")
    return out


def _write_paper_seeded(path: Path, run: Run, targets: Sequence[Path]) -> None:
    """The paper-seeded table of an eval report into each target file."""
    try:
        with open(path) as fh:
            ev = json.load(fh)
        body = (f"<!-- generated by `make docs` from {path.as_posix()} and {run.source}; do not edit by hand -->\n\n"
                + paper_seeded_table(ev, run))
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as e:
        raise ReportError(f"{path}: not an eval report of a planar network ({e.__class__.__name__}: {e})") from None
    for t in targets:
        rewrite_block(t, body, create=False, begin=PS_BEGIN, end=PS_END)


def main(argv: Optional[Sequence[str]] = None) -> int:
    p = argparse.ArgumentParser(prog="python -m mnn_torch.paper.tables",
                                description="Write the results tables from mnn reproduce report.json files.")
    p.add_argument("--report", action="append", required=True, help="a report.json (repeat for several seeds / machines; the first is run 1)")
    p.add_argument("--results", type=Path, help="docs/results.md: the block between the results markers is rewritten (created if missing)")
    p.add_argument("--readme", type=Path, help="README.md: the block between the results markers gets the headline table")
    p.add_argument("--track", type=Path, help="an `mnn eval --json` report of a seeded network: its tracking across the "
                   "workspace goes between the track markers of docs/control.md (--track-doc)")
    p.add_argument("--track-doc", type=Path, help="docs/control.md")
    p.add_argument("--paper-seeded", type=Path, help="an `mnn eval --json` report of configs/paper-seeded.yaml: its Table 1 "
                   "beside run 1's goes between the paper-seeded markers of docs/readings.md (--paper-seeded-doc)")
    p.add_argument("--paper-seeded-doc", type=Path, help="docs/readings.md")
    a = p.parse_args(argv)
    def write() -> None:
        if a.track is not None:
            _write_track(a.track, [f for f in (a.track_doc,) if f is not None])
        runs = [load_run(r) for r in a.report]
        if a.paper_seeded is not None:
            _write_paper_seeded(a.paper_seeded, runs[0], [f for f in (a.paper_seeded_doc,) if f is not None])
        if a.results is None and a.readme is None:
            print(results_section(runs))
            return
        if a.results is not None:
            rewrite_block(a.results, results_section(runs), create=True)
        if a.readme is not None:
            rewrite_block(a.readme, headline(runs), create=False)

    return exit_code(write)


def exit_code(write: Callable[[], None]) -> int:
    """Run ``write``: 0, or 2 with one error line on stderr for a bad input file (ReportError,
    OSError) -- the exit status of the table commands."""
    try:
        write()
    except ReportError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except OSError as e:
        print(f"error: {getattr(e, 'filename', None) or ''}: {e.strerror or e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
