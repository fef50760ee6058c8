"""`mnn reproduce`: every table and figure of paper section 4 beside ours.

One deterministic job list: build the datasets, train the paper and singular
presets, evaluate them (Table 1, Fig. 5, Figs. 6-8), run the ablation over the
paper's ambiguous readings and the optimizer comparison, and write
``DIR/report.md`` (+ ``report.json`` and the PNGs). Training jobs run in a
pool of worker processes (one torch thread each), so the 2-core budget is
used fully; results do not depend on the pool size.
"""

from __future__ import annotations

import json
import math
import os
import platform
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Optional

from ..config import apply_overrides, load_config_dict
from .config import config_from_dict
from ..io import write_json, write_text

__all__ = [
    "Job", "run_jobs", "reproduce", "ablation_jobs", "optimizer_jobs", "PAPER",
    "deterministic_figures", "make_band", "check_report", "BAND_REL", "BAND_ABS", "BAND_SPREAD",
]

# The paper's own numbers (section 4), quoted beside ours.
PAPER = {
    "sse": 0.05,
    "sset": 0.08,
    "fig5": "errors ex1, ex2 within about 0.03 (larger at the start); z up to about 0.15 at the start, small afterwards",
    "X1": "RMRC oscillates and leaves the arm uncontrolled; neural: small deviations at the start, then follows",
    "X2": "RMRC behaves unexpectedly near D; neural approximately follows",
    "X3": "RMRC deviates very far; neural stays close to the path",
}


@dataclass
class Job:
    name: str
    config: dict  # plain config mapping (validated in the worker)
    out: str
    group: str = ""
    label: dict = field(default_factory=dict)


def _run_job(job: Job) -> dict:
    import torch

    from ..data.build import build_datasets
    from ..train.trainer import train

    torch.set_num_threads(1)
    cfg = config_from_dict(job.config)
    train_ds, test_ds, _ = build_datasets(cfg)
    res = train(cfg, train_ds, test_ds, job.out)
    return {**res.summary, "name": job.name, "group": job.group, "label": job.label, "out": job.out}


def run_jobs(jobs: list, workers: int, progress: Optional[Callable[[str, int, int], None]] = None) -> list:
    """Run training jobs, ``workers`` at a time; results in job order."""
    results = [None] * len(jobs)
    if workers <= 1:
        for i, j in enumerate(jobs):
            results[i] = _run_job(j)
            if progress:
                progress(j.name, i + 1, len(jobs))
        return results
    import multiprocessing as mp

    with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn")) as ex:
        futs = {ex.submit(_run_job, j): i for i, j in enumerate(jobs)}
        done = 0
        for f in as_completed(futs):
            i = futs[f]
            results[i] = f.result()
            done += 1
            if progress:
                progress(jobs[i].name, done, len(jobs))
    return results


def ablation_jobs(base: dict, out: Path, max_iter: int) -> list:
    """Both q0 readings x memory_delay {1, 0} x direct_input {off, on}, the
    output-layer memory (paper prose, on the presets' d = 0 network), plus the static MLP."""
    jobs = []
    for q0 in ("fixed", "previous"):
        variants = [(d, di, False) for d in (1, 0) for di in (False, True)] + [(0, False, True)]
        for d, di, om in variants:
            over = [f"data.q0_mode={q0}", f"model.memory_delay={d}", f"model.direct_input={str(di).lower()}",
                    f"model.output_memory={str(om).lower()}", f"train.max_iter={max_iter}", "train.target_sse=null"]
            name = f"abl_{q0}_d{d}_{'di' if di else 'nodi'}" + ("_om" if om else "")
            jobs.append(Job(name, apply_overrides(base, over), str(out / name), "ablation",
                            {"q0_mode": q0, "model": "mnn", "memory_delay": d, "direct_input": di, "output_memory": om}))
        over = [f"data.q0_mode={q0}", "model.kind=mlp", f"train.max_iter={max_iter}", "train.target_sse=null"]
        name = f"abl_{q0}_mlp"
        jobs.append(Job(name, apply_overrides(base, over), str(out / name), "ablation",
                        {"q0_mode": q0, "model": "mlp", "memory_delay": None, "direct_input": None, "output_memory": None}))
    return jobs


def optimizer_jobs(base: dict, out: Path, target: float, time_limit: float, max_iter: int) -> list:
    """Iterations, evaluations and wall time to reach SSE ``target``, same config and seed."""
    variants = [
        ("goldstein-sd", ["train.optimizer=goldstein", "train.goldstein.direction=sd"]),
        ("goldstein-cg", ["train.optimizer=goldstein", "train.goldstein.direction=cg"]),
        ("goldstein-lbfgs", ["train.optimizer=goldstein", "train.goldstein.direction=lbfgs"]),
        ("torch-lbfgs", ["train.optimizer=lbfgs"]),
        ("adam", ["train.optimizer=adam"]),
    ]
    jobs = []
    for name, over in variants:
        over = over + [f"train.target_sse={target}", f"train.time_limit_s={time_limit}", f"train.max_iter={max_iter}",
                       f"train.patience={max_iter}"]
        jobs.append(Job(f"opt_{name}", apply_overrides(base, over), str(out / f"opt_{name}"), "optimizer", {"optimizer": name}))
    return jobs


def cpu_model() -> str:
    """The CPU's model name (Linux /proc/cpuinfo; else platform.processor()):
    figures of a chaotic training run differ between CPUs, so a report says
    which CPU made it."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def _fmt(v, digits=4) -> str:
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.{digits}g}"
    return str(v)


def _presets(configs_dir: str | Path, quick: bool, seed: int) -> tuple:
    """The paper, singular and seeded presets as config mappings: train.seed moved by ``seed``, and
    ``quick``: cut to a smoke run."""
    cdir = Path(configs_dir)
    paper = load_config_dict(cdir / "paper.yaml")
    singular = load_config_dict(cdir / "singular.yaml")
    seeded = load_config_dict(cdir / "paper-seeded.yaml")
    if seed:
        paper, singular, seeded = (apply_overrides(c, [f"train.seed={c.get('train', {}).get('seed', 0) + seed}"])
                                   for c in (paper, singular, seeded))
    if quick:
        # a smoke run of the whole pipeline (tests): tiny sets, few iterations.
        small = ["data.train_points=80", "data.test_points=40", "data.sequence_length=10", "model.hidden=[6]", "train.max_iter=15"]
        paper = apply_overrides(paper, small)
        seeded = apply_overrides(seeded, small)
        singular = apply_overrides(singular, small + ["eval.control.duration=0.3", "eval.control.hold=0.1", "eval.control.dt=0.004"])
    return paper, singular, seeded


def _evaluate_presets(by_name: dict, out: Path) -> dict:
    """``mnn eval`` of the paper, seeded and singular runs (the singular one also on the MuJoCo plant)."""
    from .evaluate import evaluate_checkpoint

    evals = {}
    evals["paper"] = evaluate_checkpoint(Path(by_name["paper"]["out"]) / "best.ckpt", out_dir=out / "paper")
    evals["paper_seeded"] = evaluate_checkpoint(Path(by_name["paper_seeded"]["out"]) / "best.ckpt", out_dir=out / "paper_seeded")
    singular_ckpt = Path(by_name["singular"]["out"]) / "best.ckpt"
    evals["singular"] = evaluate_checkpoint(singular_ckpt, out_dir=out / "singular", animate=True)
    # E3 again on the arm in MuJoCo (gravity on, gravity compensation): the same
    # laws and gains on an arm with inertia, coupling and gravity.
    evals["singular_mujoco"] = evaluate_checkpoint(singular_ckpt, out_dir=out / "singular_mujoco", plant="mujoco", animate=True)
    return evals


def reproduce(
    out: str | Path,
    configs_dir: str | Path,
    quick: bool = False,
    workers: Optional[int] = None,
    progress: Optional[Callable[[str, int, int], None]] = None,
    seed: int = 0,
) -> dict:
    """Run everything and write DIR/report.md; returns the report as a dict.

    ``seed`` is added to train.seed of every training job (the network's
    initial weights and the training's random draws; the datasets stay those
    of the presets): the reports of several seeds give the spread
    that :func:`make_band` turns into the reproduction band."""
    t_start = time.perf_counter()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paper, singular, seeded = _presets(configs_dir, quick, seed)
    workers = workers or min(2, os.cpu_count() or 1)
    abl_iter = 20 if quick else 3000
    opt_time = 5.0 if quick else 60.0
    jobs = [
        Job("paper", paper, str(out / "paper"), "main"),
        Job("singular", singular, str(out / "singular"), "main"),
        Job("paper_seeded", seeded, str(out / "paper_seeded"), "main"),
    ]
    jobs += ablation_jobs(paper, out / "ablation", abl_iter)
    jobs += optimizer_jobs(paper, out / "optimizers", 0.05, opt_time, 100000)
    results = run_jobs(jobs, workers, progress)
    by_name = {r["name"]: r for r in results}
    evals = _evaluate_presets(by_name, out)
    wall = time.perf_counter() - t_start
    report = {
        "paper": PAPER,
        "ours": {k: {kk: vv for kk, vv in v.items() if kk != "plots"} for k, v in evals.items()},
        "plots": {k: v["plots"] for k, v in evals.items()},
        "training": {k: by_name[k] for k in ("paper", "singular", "paper_seeded")},
        "ablation": [r for r in results if r["group"] == "ablation"],
        "optimizers": [r for r in results if r["group"] == "optimizer"],
        "wall_s": round(wall, 1),
        "quick": quick,
        "seed": seed,
        "machine": _machine(workers),
    }
    write_json(out / "report.json", report, default=str)
    write_text(out / "report.md", render_report(report, out))
    return report


def _machine(workers: int) -> dict:
    """The machine that made a report: CPUs, CPU model, Python, platform, torch, the worker processes."""
    import torch

    machine = {"cpus": os.cpu_count(), "cpu": cpu_model(), "python": platform.python_version(), "platform": platform.platform()}
    machine["torch"] = torch.__version__
    machine["workers"] = workers
    return machine


def _plant_line(info: dict) -> str:
    """One line on the plant that ran E3 (eval.json's "plant")."""
    if info.get("kind") != "mujoco":
        return "decoupled unit-inertia joints q_ddot = tau, semi-implicit Euler, dt " + _fmt(info.get("dt")) + " s"
    return (f"MuJoCo, uniform-rod links of {', '.join(_fmt(m) for m in info.get('masses', []))} kg, drive armature "
            f"{_fmt((info.get('armature') or [None])[0])} kg m^2, gravity {'on (along -x2)' if info.get('gravity') else 'off'}, "
            f"motor torque = {_TORQUE.get(info.get('compensation'), '?')}"
            f"{', joint gains x M_jj(q_start)' if info.get('gain_scaling') == 'inertia' and info.get('compensation') != 'computed_torque' else ''}, "
            f"dt {_fmt(info.get('dt'))} s")


_TORQUE = {"none": "the law's output u", "gravity": "u + g(q) (gravity compensation)", "computed_torque": "M(q) u + c + g (computed torque)"}


# ---------------------------------------------------------- results check
#: Width of the committed band. Training is a long chaotic iteration: another
#: CPU, BLAS code path or thread count changes the last bits of the first
#: iterations, and 15000 iterations later the network is another one. So the
#: band is the spread of the figure over several seeds (and machines), widened
#: by BAND_SPREAD times that spread plus BAND_REL of the figure plus BAND_ABS:
#: lo = min - BAND_SPREAD (max - min) - BAND_REL |min| - BAND_ABS, and the
#: same above max. It still fails a regression that doubles a figure.
BAND_REL = 0.25
BAND_ABS = 1e-4
BAND_SPREAD = 0.5


def deterministic_figures(report: dict) -> dict:
    """The report's figures that a fixed seed and iteration count determine
    on one machine (not wall times, not the time-limited optimizer race), as
    flat ``"path.to.figure" -> number or bool``.

    A controller run that went unstable gives its ``unstable`` flag only:
    the deviation and final error of a diverging run are chaotic (they
    differ by 40x between CPUs for the same code and seed)."""
    figs = {}
    for preset in ("paper", "singular", "paper_seeded"):
        o = report["ours"].get(preset)
        if o is None:
            continue
        for key in ("sse", "sset", "sset_outside"):
            if key in o:
                figs[f"ours.{preset}.{key}"] = o[key]
        figs[f"ours.{preset}.position_error_m.median"] = o["position_error_m"]["median"]
        for case, res in o["tracking"].items():
            for ctl, m in res.items():
                if ctl == "path" or not isinstance(m, dict):
                    continue
                keys = ("unstable",) if m.get("unstable") else ("max_error_m", "max_abs_z", "max_dev_m", "final_error_m", "unstable")
                for key in keys:
                    if key in m:
                        figs[f"ours.{preset}.tracking.{case}.{ctl}.{key}"] = m[key]
        if preset in report["training"]:
            figs[f"training.{preset}.iterations"] = report["training"][preset]["iterations"]
    for r in report["ablation"]:
        figs[f"ablation.{r['name']}.sse"] = r["sse"]
        figs[f"ablation.{r['name']}.sset"] = r["sset"]
    return figs


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(float(v))


def make_band(reports, rel: float = BAND_REL, abs_: float = BAND_ABS, spread: float = BAND_SPREAD) -> dict:
    """The tolerance band (JSON-able) around the deterministic figures of one
    report or a list of them (several seeds, several machines). An entry may
    also be the flat figures of a run alone, ``{"figures": {...}, "seed": ..,
    "machine": ..}`` (e.g. a band's reference run, whose report is gone).

    A flag (bool) is checked exactly when every report agrees on it; a figure
    that is a number in every report gets [lo, hi] as in :data:`BAND_SPREAD`
    with ``reference`` its median and ``values`` the reports' values. Figures
    that are missing from a report, not finite in one, or flags that differ
    between the reports are left out and listed under ``unchecked`` (e.g. the
    deviation of a controller that went unstable in one of the runs)."""
    reports = [reports] if isinstance(reports, dict) else list(reports)
    if not reports:
        raise ValueError("make_band needs at least one report")
    figs = [r["figures"] if "ours" not in r and "figures" in r else deterministic_figures(r) for r in reports]
    band, unchecked = {}, []
    for key in sorted(set().union(*figs)):
        vals = [f.get(key, "missing") for f in figs]
        if all(isinstance(v, bool) for v in vals) and len(set(vals)) == 1:
            band[key] = {"equals": vals[0]}
        elif all(_is_number(v) for v in vals):
            v = sorted(float(x) for x in vals)
            lo, hi = v[0], v[-1]
            w = spread * (hi - lo)
            band[key] = {"min": lo - w - rel * abs(lo) - abs_, "max": hi + w + rel * abs(hi) + abs_,
                         "reference": v[(len(v) - 1) // 2], "values": [float(x) for x in vals]}
        else:
            unchecked.append(key)
    return {"made_from": [{"seed": r.get("seed", 0), "wall_s": r.get("wall_s"), "machine": r.get("machine")} for r in reports],
            "rel": rel, "abs": abs_, "spread": spread, "figures": band, "unchecked": unchecked}


def check_report(report: dict, band: dict) -> list:
    """One line per figure of ``band`` that ``report`` misses or leaves; [] if all are inside.

    A number the report lacks because its run went unstable is not listed
    again: the run's ``unstable`` flag, which the band checks exactly, says it."""
    figs = deterministic_figures(report)
    bad = []
    for key, want in band["figures"].items():
        if key not in figs:
            flag = key.rsplit(".", 1)[0] + ".unstable"
            if figs.get(flag) is True and flag in band["figures"]:
                continue
            bad.append(f"{key}: missing from the report")
            continue
        v = figs[key]
        if "equals" in want:
            if v != want["equals"]:
                bad.append(f"{key}: {v!r}, expected {want['equals']!r}")
        elif not _is_number(v) or not (want["min"] <= float(v) <= want["max"]):
            bad.append(f"{key}: {v!r} outside [{want['min']:.6g}, {want['max']:.6g}] (reference {want['reference']:.6g})")
    return bad


def _table1_lines(rep: dict, out: Path) -> list:
    """The title, the run's line and Table 1 (E1) of the paper preset."""
    p, pe = rep["paper"], rep["ours"]["paper"]
    L = []
    L.append("# mnn-torch reproduction of Daachi et al. (ICAR 2003), section 4\n")
    L.append(f"Made by `mnn reproduce --out {out}` in {rep['wall_s']} s on {rep['machine']['cpus']} CPU(s), "
             f"torch {rep['machine']['torch']}, {rep['machine']['workers']} worker process(es)"
             + (" (QUICK smoke run: numbers are not meaningful)." if rep["quick"] else ".") + "\n")
    tp = rep["training"]["paper"]
    L.append("## Table 1 (E1): training SSE and test SSET\n")
    L.append("| quantity | paper | ours |\n|---|---|---|")
    L.append(f"| SSE (training, {pe['n_train']} points) | {p['sse']} | {_fmt(pe['sse'])} |")
    L.append(f"| SSET (test, {pe['n_test']} points inside the training region) | {p['sset']} | {_fmt(pe['sset'])} |")
    L.append(f"| SSET (test, {pe['n_test_outside']} points in the band just outside it) | {p['sset']} (the paper's test: \"out of the range of the learning set\") | {_fmt(pe['sset_outside'])} |")
    L.append(f"| joint RMS error, test (rad) | - | {_fmt(pe['joint_rms_rad']['test'])} |")
    L.append(f"| position error, test: median / p95 / max (m) | - | {_fmt(pe['position_error_m']['median'])} / {_fmt(pe['position_error_m']['p95'])} / {_fmt(pe['position_error_m']['max'])} |")
    L.append(f"| max abs z at the outputs, test | - | {_fmt(pe['abs_z']['max'])} |")
    L.append(f"| constraint error abs(g(q_hat) - z), test: median / max | - | {_fmt(pe['z_error']['median'])} / {_fmt(pe['z_error']['max'])} |")
    L.append("")
    L.append(f"Preset `configs/paper.yaml` (q0 mode `{pe['q0_mode']}`, model {json.dumps(pe['model'])}); "
             f"{tp['optimizer']}{'/' + tp['direction'] if tp.get('direction') else ''}, {tp['iterations']} iterations, "
             f"{tp['evaluations']} evaluations, {tp['wall_s']} s, stopped because {tp['stopped_because']}. "
             "Command: `mnn train configs/paper.yaml --out runs/paper && mnn eval runs/paper/best.ckpt`.\n")
    return L


def _fig5_lines(p: dict, pe: dict) -> list:
    """Fig. 5 (E2) of the paper preset: the line, and the same line at other spacings."""
    L = []
    m = pe["tracking"]["line"]["neural"]
    L.append("## Fig. 5 (E2): tracking the line x2 = -x1 + 2 (60 samples, z = 0)\n")
    L.append("| quantity | paper | ours |\n|---|---|---|")
    L.append(f"| max Cartesian error (m) | about 0.03 | {_fmt(m['max_error_m'])} |")
    L.append(f"| RMS Cartesian error (m) | - | {_fmt(m['rms_error_m'])} |")
    L.append(f"| max abs z = N^T dphi/dq | about 0.15 (at the start) | {_fmt(m['max_abs_z'])} |")
    L.append(f"\nPaper: {p['fig5']}.\n")
    steps = pe["tracking"]["line"].get("steps")
    if steps:
        L.append("The same line queried at other spacings (the network is a memory network: training paths are "
                 "`data.step` apart; the paper's 60 samples are every 0.047 m):\n")
        L.append("| step / data.step | spacing (m) | samples | max error (m) | RMS error (m) | max abs z |\n|---|---|---|---|---|---|")
        for st in steps:
            L.append(f"| {_fmt(st['step_factor'])} | {_fmt(st['step_m'])} | {st['samples']} | {_fmt(st['max_error_m'])} | "
                     f"{_fmt(st['rms_error_m'])} | {_fmt(st['max_abs_z'])} |")
        L.append("")
    L.append("![Fig. 5](paper/fig5_tracking.png)\n\n![postures](paper/fig5_postures.png)\n")
    return L


def _error_map_lines(em: dict) -> list:
    """The paper network's position error over the workspace."""
    return ["## Beyond the paper: the network's position error over the workspace (z = 0)\n",
            f"Median {_fmt(em['median_in_region_m'])} m inside the trained region (max {_fmt(em['max_in_region_m'])} m), "
            f"{_fmt(em['median_outside_region_m'])} m outside it: `mnn solve` flags targets outside as `in_domain: false`.\n",
            "![error map](paper/fig_error_map.png)\n"]


def _e3_case_lines(p: dict, se: dict, case: str, runs: list, out: Path) -> list:
    """One E3 case: every controller on every plant, the step sweep, cond(J_F) and the figures."""
    L = []
    L.append(f"### {case}\n\nPaper: {p.get(case, '-')}.\n")
    L.append("| controller | plant | max dev (m) | RMS dev (m) | final error (m) | max joint speed (rad/s) | oscillation (Hz) | unstable | reason |")
    L.append("|---|---|---|---|---|---|---|---|---|")
    for name, m in se["tracking"][case].items():
        if not isinstance(m, dict) or "max_dev_m" not in m:
            continue
        for kind, _, ev in runs:
            mm = ev["tracking"].get(case, {}).get(name)
            if mm is None:
                continue
            L.append(f"| {name} | {kind} | {_fmt(mm['max_dev_m'])} | {_fmt(mm['rms_dev_m'])} | {_fmt(mm['final_error_m'])} | "
                     f"{_fmt(mm['max_joint_speed'])} | {_fmt(mm['oscillation_hz'])} | {_fmt(mm['unstable'])} | {mm.get('reason') or '-'} |")
    pc = se["tracking"][case].get("path", {})
    if pc.get("neural_steps"):
        L.append("\nNeural controller (ideal plant) with the network queried at other spacings along the path: " + "; ".join(
            f"{_fmt(st['step_factor'])} x data.step ({st['samples']} samples): max dev {_fmt(st['max_dev_m'])} m"
            + (" (unstable)" if st.get("unstable") else "") for st in pc["neural_steps"]) + ".")
    L.append(f"\ncond(J_F) along the desired path: max {_fmt(pc.get('cond_JF_max'))}, at the end {_fmt(pc.get('cond_JF_end'))}"
             f" (None = exactly singular); end point outside the workspace by {_fmt(pc.get('end_outside_m'))} m.\n")
    for kind, folder, ev in runs:
        L.append(f"\n![{case} {kind}]({folder}/fig_{case}.png)\n")
        if (out / folder / f"anim_{case}.gif").exists():
            L.append(f"![{case} {kind} animation]({folder}/anim_{case}.gif)\n\n![{case} {kind} filmstrip]({folder}/filmstrip_{case}.png)\n")
    return L


def _e3_lines(p: dict, o: dict, se: dict, out: Path) -> list:
    """Figs. 6-8 (E3) of the singular preset: the plants, then each case."""
    L = []
    sm = o.get("singular_mujoco")
    runs = [("ideal", "singular", se)] + ([("mujoco", "singular_mujoco", sm)] if sm is not None else [])
    L.append("## Figs. 6-8 (E3): RMRC vs neural near singularities (arm l = (2, 0.5, 0.5))\n")
    L.append(f"Singular preset: SSE {_fmt(se['sse'])}, SSET {_fmt(se['sset'])}. Command: "
             "`mnn train configs/singular.yaml --out runs/singular && mnn eval runs/singular/best.ckpt --out runs/singular --animate`"
             " (`--plant mujoco` for the MuJoCo rows).\n")
    for kind, _, ev in runs:
        L.append(f"- plant `{kind}`: {_plant_line(ev.get('plant', {}))}")
    L.append("")
    for case in se["tracking"]:
        if case == "line":
            continue
        L.extend(_e3_case_lines(p, se, case, runs, out))
    return L


def _seeded_lines(rep: dict, ps: dict) -> list:
    """The seeded preset (q0 = previous, the previous posture an input) beside the paper preset and the ablation."""
    p, pe = rep["paper"], rep["ours"]["paper"]
    L = []
    L.append("## The paper's reading q0 = previous, learnable: the previous posture as an input\n")
    L.append("With q0 = the previous configuration (eq. 5's \"minimum displacement between two successive points\") the "
             "target q depends on the whole path; given the previous posture as an input (the seeded coding, "
             "`model.seed_input`, `configs/paper-seeded.yaml`: a 15-cell sigmoid MLP on it) it is a plain map.\n")
    L.append("| run | q0 | previous posture an input | SSE | SSET | SSET outside |\n|---|---|---|---|---|---|")
    L.append(f"| paper (Table 1) | - | - | {p['sse']} | {p['sset']} | {p['sset']} |")
    L.append(f"| configs/paper.yaml | fixed | no | {_fmt(pe['sse'])} | {_fmt(pe['sset'])} | {_fmt(pe['sset_outside'])} |")
    for r in rep["ablation"]:
        if r["label"]["q0_mode"] == "previous":
            lb = r["label"]
            what = "static MLP" if lb["model"] == "mlp" else (
                f"MNN, memory_delay {_fmt(lb['memory_delay'])}, direct_input {_fmt(lb['direct_input'])}"
                + (", output memory" if lb.get("output_memory") else ""))
            L.append(f"| ablation: {what} | previous | no | {_fmt(r['sse'])} | {_fmt(r['sset'])} | - |")
    L.append(f"| configs/paper-seeded.yaml | previous | yes | {_fmt(ps['sse'])} | {_fmt(ps['sset'])} | {_fmt(ps['sset_outside'])} |")
    m = ps["tracking"].get("line", {}).get("neural")
    if m:
        L.append(f"\nFig. 5's line with the network's own previous answer fed back as the seed: max error {_fmt(m['max_error_m'])} m, "
                 f"RMS {_fmt(m['rms_error_m'])} m, max abs z {_fmt(m['max_abs_z'])} (z measured from the previous answer).\n")
        L.append("![Fig. 5, previous posture fed back](paper_seeded/fig5_tracking.png)\n")
    tq = rep["training"].get("paper_seeded", {})
    L.append(f"Training: {tq.get('iterations')} iterations, {tq.get('wall_s')} s, stopped because {tq.get('stopped_because')}. "
             "Command: `mnn train configs/paper-seeded.yaml --out runs/paper-seeded && mnn eval runs/paper-seeded/best.ckpt`.\n")
    return L


def _ablation_and_optimizer_lines(rep: dict) -> list:
    """The ablation over the paper's ambiguous readings and the optimizer comparison."""
    L = []
    L.append("## Ablation: the paper's ambiguous readings (paper preset, same seed)\n")
    L.append("| q0 mode | model | memory_delay | direct_input | output memory | SSE | SSET | iterations | wall (s) |")
    L.append("|---|---|---|---|---|---|---|---|---|")
    for r in rep["ablation"]:
        lb = r["label"]
        L.append(f"| {lb['q0_mode']} | {lb['model']} | {_fmt(lb['memory_delay'])} | {_fmt(lb['direct_input'])} | "
                 f"{_fmt(lb.get('output_memory'))} | {_fmt(r['sse'])} | {_fmt(r['sset'])} | {r['iterations']} | {_fmt(r['wall_s'])} |")
    L.append("\nCommand: `mnn ablation configs/paper.yaml --out runs/ablation`.\n")
    L.append("## Optimizers: iterations, evaluations and wall time to reach SSE 0.05 (paper preset, same seed)\n")
    L.append("| optimizer | reached | iterations | evaluations | wall (s) | final SSE | SSET |")
    L.append("|---|---|---|---|---|---|---|")
    for r in rep["optimizers"]:
        L.append(f"| {r['label']['optimizer']} | {_fmt(r['stopped_because'] == 'target_sse')} | {r['iterations']} | "
                 f"{r['evaluations']} | {_fmt(r['wall_s'])} | {_fmt(r['sse'])} | {_fmt(r['sset'])} |")
    L.append("\nCommand: `mnn optimizers configs/paper.yaml --out runs/optimizers`.\n")
    return L


def render_report(rep: dict, out: Path) -> str:
    """report.md: the paper's tables and figures beside ours, from the report :func:`reproduce` made."""
    p, o = rep["paper"], rep["ours"]
    pe, se = o["paper"], o.get("singular")
    L = _table1_lines(rep, out)
    if "neural" in pe["tracking"].get("line", {}):
        L.extend(_fig5_lines(p, pe))
    em = pe.get("error_map")
    if em:
        L.extend(_error_map_lines(em))
    if se is not None:
        L.extend(_e3_lines(p, o, se, out))
    ps = o.get("paper_seeded")
    if ps is not None:
        L.extend(_seeded_lines(rep, ps))
    L.extend(_ablation_and_optimizer_lines(rep))
    return "\n".join(L) + "\n"
