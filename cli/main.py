"""The `mnn` command line: thin typer commands over the mnn_torch library.

Each command parses its options, calls one library function and prints a
short table (or one JSON object with --json). Shared helpers, the failure
classes and the one mapping from exceptions to exit codes are in
:mod:`cli.common`; `mnn solve` is in :mod:`cli.solve`, `mnn export` and
`mnn bench` in :mod:`cli.tools`. A user error is one line on stderr: exit 2
for usage, config and bad input files, 1 for runtime failures;
`mnn --debug ...` shows the traceback instead. Ctrl-C during `mnn train`
finishes the iteration, saves last.ckpt and exits 0 with stopped_because
"interrupted"; Ctrl-C elsewhere exits 130.
"""

from __future__ import annotations

import json
import os
import shlex
import sys
import traceback
from pathlib import Path
from typing import List, Optional

import typer

from mnn_cli import solve, tools
from mnn_cli.common import (
    STATE,
    RuntimeFailure,
    UsageFailure,
    check_checkpoint_path,
    check_config_path,
    check_device,
    check_out_dir,
    check_out_file,
    clear_run,
    existing_run,
    expand_multi_values,
    exit_code,
    guard,
    load_config,
    message,
    print_json,
    progress,
    sniff,
    table,
)

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    help="Memory Neural Network inverse kinematics for redundant arms (Daachi et al., ICAR 2003).",
)
dataset_app = typer.Typer(no_args_is_help=True, help="Build and inspect the training/test sets.")
app.add_typer(dataset_app, name="dataset")


def _version(value: bool) -> None:
    if value:
        from mnn_torch import __version__

        typer.echo(f"mnn-torch {__version__}")
        raise typer.Exit(0)


@app.callback()
def _root(
    debug: bool = typer.Option(False, "--debug", help="Show tracebacks on errors."),
    version: bool = typer.Option(False, "--version", callback=_version, is_eager=True, help="Print the version and exit."),
):
    STATE["debug"] = debug


# --------------------------------------------------------------------- dataset
@dataset_app.command("build")
@guard
def dataset_build(
    config: Path = typer.Argument(..., help="YAML config (e.g. configs/paper.yaml)."),
    out: Path = typer.Option(..., "--out", help="Folder for train.npz and test.npz."),
    set_: List[str] = typer.Option([], "--set", help="Override a config key: --set data.seed=3"),
    no_cache: bool = typer.Option(False, "--no-cache", help="Rebuild even if cached."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object."),
):
    """Solve the constrained IK over the config's region and write the sets."""
    from mnn_torch.data.build import build_datasets

    cfg = load_config(config, set_)
    check_out_dir("--out", out)
    with progress("solving") as bar:
        train_ds, test_ds, cached = build_datasets(cfg, out_dir=out, use_cache=not no_cache, progress=lambda k, K: bar.update(k, K))
    summary = {
        "out": str(out),
        "from_cache": cached,
        "train": train_ds.meta["counts"],
        "test": test_ds.meta["counts"],
        "max_residual": max(train_ds.meta["max_residual"] or 0.0, test_ds.meta["max_residual"] or 0.0),
        "q0_mode": train_ds.meta["q0_mode"],
        "data_hash": train_ds.meta["data_hash"],
    }
    if as_json:
        print_json(summary)
        return
    table(
        f"datasets -> {out}",
        [
            ("train points kept", train_ds.meta["counts"]["kept"]),
            ("train dropped (no convergence)", train_ds.meta["counts"]["dropped_not_converged"]),
            ("train dropped (branch jump)", train_ds.meta["counts"]["dropped_branch_jump"]),
            ("test points kept", test_ds.meta["counts"]["kept"]),
            ("test dropped", test_ds.meta["counts"]["requested"] - test_ds.meta["counts"]["kept"]),
            ("sequences (train/test)", f"{train_ds.meta['counts']['sequences']}/{test_ds.meta['counts']['sequences']}"),
            ("max solver residual", summary["max_residual"]),
            ("q0 mode", summary["q0_mode"]),
            ("from cache", cached),
        ],
    )


def _is_checkpoint(path: Path) -> bool:
    """A torch zip that really is an mnn-torch checkpoint (the safe loader says so)."""
    from mnn_torch.checkpoint import CheckpointError, load_checkpoint

    try:
        load_checkpoint(path)
    except CheckpointError:
        return False
    return True


@dataset_app.command("show")
@guard
def dataset_show(
    path: Path = typer.Argument(..., help="A train.npz or test.npz file."),
):
    """Print a dataset file's metadata as JSON."""
    from mnn_torch.data.store import load_dataset

    if path.is_file() and sniff(path) == "checkpoint" and _is_checkpoint(path):
        raise UsageFailure(f"{path}: is a checkpoint, not a dataset file (mnn eval {path} evaluates it)")
    ds = load_dataset(path)
    print_json({"points": len(ds), "meta": ds.meta})


# ----------------------------------------------------------------------- train
def _train_overrides(set_: List[str], seed, device, dtype) -> List[str]:
    extra = list(set_)
    if seed is not None:
        extra += [f"train.seed={seed}"]
    if device is not None:
        extra += [f"train.device={device}"]
    if dtype is not None:
        extra += [f"train.dtype={dtype}"]
    return extra


@app.command("train")
@guard
def train_cmd(
    config: Path = typer.Argument(..., help="YAML config (e.g. configs/paper.yaml)."),
    out: Path = typer.Option(..., "--out", help="Run folder (checkpoints, metrics, summary)."),
    set_: List[str] = typer.Option([], "--set", help="Override a config key: --set train.max_iter=500"),
    seed: Optional[int] = typer.Option(None, "--seed", help="Training seed (train.seed)."),
    device: Optional[str] = typer.Option(None, "--device", help="cpu or cuda[:N] (train.device)."),
    dtype: Optional[str] = typer.Option(None, "--dtype", help="float32 or float64 (train.dtype)."),
    resume: Optional[Path] = typer.Option(None, "--resume", help="Continue from a last.ckpt (of a run on any number of ranks)."),
    nproc: int = typer.Option(1, "--nproc", min=1, help="Data-parallel worker processes on this machine (torch.distributed, "
                              "gloo on CPU, nccl on CUDA); under torchrun leave it out (torchrun's --nproc-per-node)."),
    force: bool = typer.Option(False, "--force", help="Replace an existing run in --out (its checkpoints, metrics and summary)."),
    as_json: bool = typer.Option(False, "--json", help="Print the summary as JSON."),
):
    """Build (or reuse) the datasets and train the network.

    An --out folder that holds a run is refused unless --resume continues it
    or --force replaces it. An interrupted run (Ctrl-C, SIGTERM) saves and
    prints the command that resumes it.
    """
    overrides = _train_overrides(set_, seed, device, dtype)
    cfg = load_config(config, overrides)
    check_device("--device" if device is not None else "train.device", cfg.train.device)
    check_out_dir("--out", out)
    if os.environ.get("RANK", "0") == "0":
        _check_run_folder(out, resume, force)
    s = _train(cfg, out, resume, nproc)
    if s is None:  # not rank 0: rank 0 reports
        return
    _train_report(s, config, out, overrides, as_json)


def _check_run_folder(out: Path, resume: Optional[Path], force: bool) -> None:
    """Rank 0's check of --resume (a readable checkpoint) and of a run already in --out (refused
    without --force; cleared with it)."""
    from mnn_torch.checkpoint import load_checkpoint

    if resume is not None:
        load_checkpoint(resume)  # a missing or corrupt file is a usage error (exit 2), as in `mnn eval`
    elif existing_run(out) and not force:
        raise UsageFailure(f"--out {out}: holds a run already; continue it with --resume {out / 'last.ckpt'}, or replace it with --force")
    elif force:
        clear_run(out)


def _train(cfg, out: Path, resume: Optional[Path], nproc: int) -> Optional[dict]:
    """The run's summary: over --nproc ranks (or under torchrun; None on the ranks but 0), else in
    this process with the datasets built (or reused) first."""
    from mnn_torch.train.distributed import in_torchrun

    if nproc > 1 or in_torchrun():
        from mnn_torch.config import config_to_dict
        from mnn_torch.train.launch import LaunchFailed, train_ranks

        try:
            return train_ranks(config_to_dict(cfg), out, resume, nproc)
        except LaunchFailed as e:
            raise (UsageFailure if e.usage else RuntimeFailure)(str(e)) from None
    from mnn_torch.data.build import build_datasets
    from mnn_torch.train.trainer import train

    with progress("solving") as bar:
        train_ds, test_ds, _ = build_datasets(cfg, progress=lambda k, K: bar.update(k, K))
    with progress("training", total=cfg.train.max_iter) as bar:
        return train(cfg, train_ds, test_ds, out, resume=resume,
                     progress=lambda it, total, sse: bar.update(it, extra=f"SSE {sse:.5g}")).summary


def _train_report(s: dict, config: Path, out: Path, overrides: List[str], as_json: bool) -> None:
    """`mnn train`'s output: the resume command of an interrupted run (stderr), then the summary."""
    if s["stopped_because"] == "interrupted":
        again = ["mnn", "train", str(config), "--out", str(out), *[a for kv in overrides for a in ("--set", kv)], "--resume", str(out / "last.ckpt")]
        typer.echo(f"interrupted at iteration {s['iterations']}: resume with: {shlex.join(again)}", err=True)
    if as_json:
        print_json(s)
        return
    table(
        f"training -> {out}",
        [
            ("SSE (train)", s["sse"]),
            ("SSET (test)", s["sset"]),
            ("iterations", s["iterations"]),
            ("function evaluations", s["evaluations"]),
            ("wall time (s)", s["wall_s"]),
            ("stopped because", s["stopped_because"]),
        ],
    )


# ------------------------------------------------------------------------ eval
@app.command("eval")
@guard
def eval_cmd(
    ckpt: Path = typer.Argument(..., help="A checkpoint (e.g. runs/paper/best.ckpt)."),
    out: Optional[Path] = typer.Option(None, "--out", help="Folder for eval.json and the PNG figures."),
    data: Optional[Path] = typer.Option(None, "--data", help="Folder with train.npz/test.npz (default: rebuild from the checkpoint's config)."),
    device: str = typer.Option("cpu", "--device", help="cpu or cuda[:N]."),
    no_control: bool = typer.Option(False, "--no-control", help="Skip the E3 controller runs (URDF arms: the circle)."),
    plant: Optional[str] = typer.Option(None, "--plant", help="E3 / circle plant, ideal or mujoco (default: the checkpoint's eval.control.plant / eval.circle.plant)."),
    compensation: Optional[str] = typer.Option(
        None, "--compensation", help="E3 / circle motor torque: none, gravity or computed_torque (default: the checkpoint's)."
    ),
    animate: bool = typer.Option(False, "--animate", help="Also write an animated GIF and a filmstrip PNG per E3 case (needs --out)."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object."),
):
    """Table 1 (SSE, SSET) and the tracking experiments the checkpoint's config names."""
    from mnn_torch.paper.evaluate import evaluate_checkpoint

    check_device("--device", device)
    check_checkpoint_path(ckpt)
    if out is not None:
        check_out_dir("--out", out)
    if animate and out is None:
        raise UsageFailure("--animate needs --out (the folder for the GIFs)")
    rep = evaluate_checkpoint(ckpt, out_dir=out, device=device, data_dir=data, control=not no_control,
                              plant=plant, compensation=compensation, animate=animate)
    skipped = rep["tracking"].get("line", {}).get("skipped")
    if skipped:
        typer.echo(f"warning: E2 line skipped: {skipped}", err=True)
    if as_json:
        print_json(rep)
    else:
        table(f"evaluation of {ckpt}", _eval_rows(rep))


def _eval_rows(rep: dict) -> list:
    """The `mnn eval` table: Table 1, the error map, E2 and E3 lines."""
    pe = rep["position_error_m"]
    rows = [
        ("SSE (train)", rep["sse"]),
        ("SSET (test)", rep["sset"]),
        ("SSET (test outside the training region)", rep["sset_outside"]),
        ("points train / test", f"{rep['n_train']} / {rep['n_test']}"),
        ("joint RMS error test (rad)", rep["joint_rms_rad"]["test"]),
        ("position error test median / p95 / max (m)", f"{pe['median']:.3g} / {pe['p95']:.3g} / {pe['max']:.3g}"),
        ("max |z| at outputs (test)", rep["abs_z"]["max"]),
        ("|g(q) - z| median / max (test)", f"{rep['z_error']['median']:.3g} / {rep['z_error']['max']:.3g}"),
    ]
    em = rep.get("error_map")
    if em and em["median_in_region_m"] is not None:
        outside = f"{em['median_outside_region_m']:.3g}" if em["median_outside_region_m"] is not None else "-"
        rows.append(("error map z = 0: median in / outside trained region (m)", f"{em['median_in_region_m']:.3g} / {outside}"))
    oe = rep.get("orientation_error_deg")
    if oe:
        rows.append(("orientation error test median / p95 / max (deg)", f"{oe['median']:.3g} / {oe['p95']:.3g} / {oe['max']:.3g}"))
    if "joint_limit_violations" in rep:
        rows.append(("points outside the joint limits (test)", rep["joint_limit_violations"]))
    if "limit_margin_rad" in rep:
        m = rep["limit_margin_rad"]
        rows.append(("smallest joint-limit margin median / p5 / min (rad)", f"{m['median']:.3g} / {m['p5']:.3g} / {m['min']:.3g}"))
    if "criterion" in rep:
        c = rep["criterion"]
        rows.append((f"criterion {' + '.join(c['names'])} median / max", f"{c['median']:.4g} / {c['max']:.4g}"))
    if rep.get("skipped"):
        rows.append(("skipped (planar-only experiments)", ", ".join(rep["skipped"])))
    line = rep["tracking"].get("line")
    if line and "skipped" in line:
        rows.append(("E2 line", "skipped (see the warning)"))
    elif line:
        m = line["neural"]
        rows += [("line: max / RMS error (m)", f"{m['max_error_m']:.3g} / {m['rms_error_m']:.3g}"), ("line: max |z|", m["max_abs_z"])]
    for case, res in rep["tracking"].items():
        if case == "line":
            continue
        for name, m in res.items():
            if name in ("path", "plant"):
                continue
            flag = f" UNSTABLE ({m['reason']})" if m["unstable"] else ""
            rows.append((f"{case} {name}: max dev / final err (m)", f"{m['max_dev_m']:.3g} / {m['final_error_m']:.3g}{flag}"))
            if case == "circle":
                if "max_orient_dev_deg" in m:
                    rows.append((f"circle {name}: max orientation dev (deg)", f"{m['max_orient_dev_deg']:.3g}"))
                margin = m["joint_limit_margin_rad"]
                crossed = " CROSSED" if m["joint_limit_crossed"] else ""
                rows.append((f"circle {name}: joint-limit margin (rad)",
                             f"{margin:.3g} ({m['joint_limit_joint']}){crossed}" if margin is not None else "no limits"))
    return rows


# ------------------------------------------------------- ablation / optimizers
def _run_group(kind: str, config: Path, out: Path, set_: List[str], workers: int, as_json: bool, **kw):
    from mnn_torch.config import load_config_dict
    from mnn_torch.paper.config import config_from_dict
    from mnn_torch.paper.reproduce import ablation_jobs, optimizer_jobs, run_jobs

    check_config_path(config)
    check_out_dir("--out", out)
    base = load_config_dict(config, set_)
    cfg = config_from_dict(base)  # validates the file and the overrides
    jobs = ablation_jobs(base, out, kw["max_iter"]) if kind == "ablation" else optimizer_jobs(base, out, kw["target"], kw["time_limit"], 100000)
    for job in jobs:  # a bad --target / --time-limit fails here, before any worker starts
        config_from_dict(job.config)
    with progress(kind, total=len(jobs)) as bar:
        results = run_jobs(jobs, workers, lambda name, i, n: bar.update(i, extra=name))
    if as_json:
        print_json(results)
        return
    from rich.console import Console
    from rich.table import Table

    tab = Table(title=f"{kind}: {cfg.name}")
    for col in ("run", "SSE", "SSET", "iterations", "evaluations", "wall (s)", "stopped"):
        tab.add_column(col)
    for r in results:
        tab.add_row(r["name"], f"{r['sse']:.4g}", f"{r['sset']:.4g}", str(r["iterations"]), str(r["evaluations"]), f"{r['wall_s']:.1f}", str(r["stopped_because"]))
    Console().print(tab)


_WORKERS_HELP = ("Runs trained at once, each in its own process of a spawn pool on this machine (one torch thread each; "
                 "results do not depend on it). For one big run over several processes or machines use mnn train --nproc / torchrun.")


@app.command("ablation")
@guard
def ablation_cmd(
    config: Path = typer.Argument(..., help="YAML config (e.g. configs/paper.yaml)."),
    out: Path = typer.Option(..., "--out", help="Folder for one run per variant."),
    max_iter: int = typer.Option(3000, "--max-iter", min=1, help="Iterations per variant."),
    workers: int = typer.Option(2, "--workers", min=1, help=_WORKERS_HELP),
    set_: List[str] = typer.Option([], "--set", help="Override a config key."),
    as_json: bool = typer.Option(False, "--json"),
):
    """q0 fixed/previous x memory_delay 1/0 x direct_input off/on, output-layer memory, plus the static MLP."""
    _run_group("ablation", config, out, set_, workers, as_json, max_iter=max_iter)


@app.command("optimizers")
@guard
def optimizers_cmd(
    config: Path = typer.Argument(..., help="YAML config (e.g. configs/paper.yaml)."),
    out: Path = typer.Option(..., "--out", help="Folder for one run per optimizer."),
    target: float = typer.Option(0.05, "--target", help="SSE to reach."),
    time_limit: float = typer.Option(60.0, "--time-limit", help="Seconds per optimizer."),
    workers: int = typer.Option(2, "--workers", min=1, help=_WORKERS_HELP),
    set_: List[str] = typer.Option([], "--set", help="Override a config key."),
    as_json: bool = typer.Option(False, "--json"),
):
    """Iterations, evaluations and time to reach SSE --target for each optimizer."""
    _run_group("optimizers", config, out, set_, workers, as_json, target=target, time_limit=time_limit)


# ------------------------------------------------------------------- reproduce
@app.command("reproduce")
@guard
def reproduce_cmd(
    out: Path = typer.Option(Path("results"), "--out", help="Folder for report.md, report.json and figures."),
    configs: Path = typer.Option(Path("configs"), "--configs", help="Folder with paper.yaml and singular.yaml."),
    workers: int = typer.Option(2, "--workers", min=1, help="Parallel training processes."),
    quick: bool = typer.Option(False, "--quick", help="Tiny smoke run of the whole pipeline."),
    check: bool = typer.Option(False, "--check", help="Exit 1 when a deterministic figure leaves the committed band (--band)."),
    band: Path = typer.Option(Path("configs/reproduce-band.json"), "--band", help="Tolerance band of the deterministic figures."),
    report: Optional[List[Path]] = typer.Option(
        None, "--report", help="Use this report.json instead of running (with --check; repeat it with --write-band for a band over seeds)."),
    write_band: Optional[Path] = typer.Option(None, "--write-band", help="Write the band around the figures of this run (or of every --report)."),
    seed: int = typer.Option(0, "--seed", min=0, help="Added to train.seed of every training job (initial weights; the datasets stay)."),
):
    """Paper section 4 end to end: Table 1, Fig. 5, Figs. 6-8, ablation, optimizers."""
    from mnn_torch.io import write_json
    from mnn_torch.paper.reproduce import check_report, make_band, reproduce

    report = list(report or [])
    if report and not (check or write_band):
        raise UsageFailure("--report needs --check or --write-band")
    if check and len(report) > 1:
        raise UsageFailure("--check takes one --report")
    want = _read_json(band, "band file") if check else None
    reps = [_read_json(r, "report") for r in report]
    if reps:
        rep = reps[0]
    else:
        for name in ("paper.yaml", "singular.yaml"):
            if not (configs / name).exists():
                raise UsageFailure(f"{configs / name}: not found (run from the repository root or pass --configs)")
            load_config(configs / name, [])
        check_out_dir("--out", out)
        with progress("reproduce") as bar:
            rep = reproduce(out, configs, quick=quick, workers=workers, seed=seed,
                            progress=lambda name, i, n: bar.update(i, n, extra=name))
        pe = rep["ours"]["paper"]
        table(
            f"reproduction -> {out}/report.md ({rep['wall_s']} s)",
            [("SSE (paper 0.05)", pe["sse"]), ("SSET (paper 0.08)", pe["sset"]), ("SSET outside the training region", pe.get("sset_outside"))],
        )
    if write_band is not None:
        try:
            write_json(write_band, make_band(reps or [rep]))
        except (KeyError, TypeError, AttributeError):
            raise UsageFailure(f"{', '.join(map(str, report))}: not a report (no deterministic figures)") from None
    if check:
        try:
            bad = check_report(rep, want)
        except (KeyError, TypeError, AttributeError):
            raise UsageFailure(f"{band}: not a band file, or {report[0] if report else out / 'report.json'} not a report") from None
        for line in bad:
            typer.echo(f"outside the band: {line}")
        if bad:
            raise RuntimeFailure(f"{len(bad)} of {len(want['figures'])} figures outside the band {band}; first: {bad[0]}")
        typer.echo(f"check: all {len(want['figures'])} deterministic figures inside the band {band}")


def _read_json(path: Path, what: str):
    try:
        obj = json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise UsageFailure(f"{path}: {what} not found") from None
    except (OSError, ValueError, UnicodeDecodeError) as e:
        raise UsageFailure(f"{path}: not a readable {what} ({e.__class__.__name__})") from None
    if not isinstance(obj, dict):
        raise UsageFailure(f"{path}: not a readable {what} (not a JSON object)")
    return obj


# ---------------------------------------------------------------------- starts
@app.command("starts")
@guard
def starts_cmd(
    ckpt: Path = typer.Argument(..., help="A seeded checkpoint (e.g. runs/panda-workspace/best.ckpt)."),
    out: Optional[Path] = typer.Option(None, "--out", help="The checkpoint to write (default: CKPT's folder, <stem>-starts.ckpt)."),
    time_s: float = typer.Option(300.0, "--time", help="Training seconds (the default is what docs/decisions.md measured)."),
    steps: Optional[int] = typer.Option(None, "--steps", help="Stop after this many Adam steps (reproducible anywhere; default: the time alone)."),
    heads: int = typer.Option(16, "--heads", help="Postures proposed per target (the route tries the first 8 in its order; solutions=K all)."),
    hidden: str = typer.Option("256,256,256", "--hidden", help="Hidden layer widths, comma-separated."),
    points: int = typer.Option(400_000, "--points", help="Training postures (uniform inside the joint limits)."),
    seed: int = typer.Option(0, "--seed", help="Generator seed of the data and the weights."),
    force: bool = typer.Option(False, "--force", help="Replace --out if it exists."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object."),
):
    """Learned starts: train a network that proposes where Newton starts for any target of the
    arm, and write the checkpoint with it (the seeded routes try its postures before the table)."""
    from mnn_torch.runtime.starts import StartsSettings, add_starts

    check_checkpoint_path(ckpt)
    try:
        widths = [int(h) for h in hidden.split(",")]
    except ValueError:
        raise UsageFailure(f"--hidden {hidden!r}: give comma-separated positive ints, e.g. 256,256,256") from None
    settings = StartsSettings(heads=heads, hidden=widths, points=points, time_s=time_s, seed=seed,
                              **({} if steps is None else {"max_steps": steps}))
    try:
        settings.check()
    except ValueError as e:
        option = {"time_s": "--time", "max_steps": "--steps"}.get(str(e).split()[0], f"--{str(e).split()[0]}")
        raise UsageFailure(f"{option}: {e}") from None
    out = out if out is not None else ckpt.with_name(f"{ckpt.stem}-starts.ckpt")
    check_out_file("--out", out, (".ckpt",))
    if out.exists() and not force:
        raise UsageFailure(f"--out {out}: exists; give another --out, or --force to replace it")
    rep = add_starts(str(ckpt), str(out), settings, force=force, log=None if as_json else (lambda line: typer.echo(line, err=True)))
    if as_json:
        print_json(rep)
    else:
        table(f"learned starts in {out}", [(k, v) for k, v in rep.items()])


@app.command("collision-pairs")
@guard
def collision_pairs_cmd(
    config: Path = typer.Argument(..., help="A config whose arm (a URDF with <collision> geometry) to sample."),
    set_: List[str] = typer.Option([], "--set", help="Override a config value: --set key=value (repeatable)."),
    samples: int = typer.Option(100_000, "--samples", help="Postures sampled uniformly inside the joint limits."),
    seed: int = typer.Option(0, "--seed", help="Generator seed of the postures."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object (with every pair's count)."),
):
    """The self pairs that collide in none or in all of the sampled postures (as MoveIt's setup
    assistant derives its disabled pairs): the arm.collision.ignore_pairs list to put in a config."""
    from mnn_torch.collision import CollisionError
    from mnn_torch.collision.model import sampled_pairs
    from mnn_torch.kinematics.arms import make_arm

    if samples < 1:
        raise UsageFailure(f"--samples must be >= 1, got {samples}")
    cfg = load_config(config, set_)
    if cfg.arm.urdf is None:
        raise UsageFailure("collision-pairs is for URDF arms (arm.urdf)")
    try:
        rep = sampled_pairs(make_arm(cfg.arm), samples, seed)
    except CollisionError as e:
        raise UsageFailure(str(e)) from None
    if as_json:
        print_json(rep)
        return
    typer.echo(f"# {samples} postures (seed {seed}): {len(rep['never'])} pairs never in collision, "
               f"{len(rep['always'])} always, {len(rep['checked'])} checked")
    typer.echo("    ignore_pairs:")
    for a, b in rep["never"] + rep["always"]:
        typer.echo(f"      - [{a}, {b}]")


solve.register(app)
tools.register(app)


def _is_a(exc: BaseException, name: str) -> bool:
    """Class-name test, so this works with click and with typer's vendored copy."""
    return any(c.__name__ == name for c in type(exc).__mro__)


#: Options that take one value per redundant joint: ``--z 0.1 0.2`` means ``--z 0.1 --z 0.2``.
MULTI_VALUE = ("--z",)


def main(argv: Optional[List[str]] = None) -> None:
    """Console entry point: usage errors become one line on stderr (exit 2)."""
    argv = expand_multi_values(list(sys.argv[1:] if argv is None else argv), MULTI_VALUE)
    try:
        rc = app(args=argv, prog_name="mnn", standalone_mode=False)
    except SystemExit:
        raise
    except BaseException as e:  # noqa: BLE001 - the one place errors become exit codes
        if _is_a(e, "NoArgsIsHelpError"):
            sys.exit(2)
        if _is_a(e, "UsageError") or _is_a(e, "BadParameter"):
            msg = e.format_message().strip().replace("\n", " ")
            ctx = getattr(e, "ctx", None)
            where = ctx.command_path if ctx is not None and ctx.command_path else "mnn"
            typer.echo(f"error: {msg} (try: {where} --help)", err=True)
            sys.exit(2)
        if _is_a(e, "Abort") or isinstance(e, KeyboardInterrupt):
            typer.echo("error: aborted", err=True)
            sys.exit(130)
        if _is_a(e, "Exit"):
            sys.exit(getattr(e, "exit_code", 1))
        if STATE["debug"]:
            traceback.print_exc()
        typer.echo(f"error: {message(e)}", err=True)
        sys.exit(exit_code(e))
    sys.exit(rc if isinstance(rc, int) else 0)


if __name__ == "__main__":
    main()
