"""The `mnn` command line: thin typer commands over the mnn_torch library.

Each command parses its options, loads and validates the config, calls one
library function and prints a short table (or one JSON object with --json).
A user error is one line on stderr: exit 2 for usage and config errors
(including a missing or corrupt checkpoint, an unavailable CUDA device), 1 for
runtime failures; `mnn --debug ...` shows the traceback instead. Ctrl-C during
`mnn train` finishes the iteration, saves last.ckpt and exits 0 with
stopped_because "interrupted"; Ctrl-C elsewhere exits 130.
"""

from __future__ import annotations

import json
import sys
import traceback
from pathlib import Path
from typing import List, Optional

import typer

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    help="Memory Neural Network inverse kinematics for redundant arms (Daachi et al., ICAR 2003).",
)
dataset_app = typer.Typer(no_args_is_help=True, help="Build and inspect the training/test sets.")
app.add_typer(dataset_app, name="dataset")

_STATE = {"debug": False}


class UsageFailure(Exception):
    """A bad argument or config: exit code 2."""


class RuntimeFailure(Exception):
    """The command could not complete: exit code 1."""


def _fail(exc: BaseException) -> None:
    from mnn_torch.checkpoint import CheckpointError
    from mnn_torch.config import ConfigError
    from mnn_torch.data import DatasetError

    if _STATE["debug"]:
        traceback.print_exc()
    msg = str(exc).strip().splitlines()[0] if str(exc).strip() else exc.__class__.__name__
    typer.echo(f"error: {msg}", err=True)
    # a bad config, argument or input file is a usage error (2); the rest runtime (1)
    raise typer.Exit(2 if isinstance(exc, (ConfigError, UsageFailure, DatasetError, CheckpointError)) else 1)


def _guard(fn):
    """Turn library exceptions into one-line errors with the right exit code."""
    import functools

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except typer.Exit:
            raise
        except KeyboardInterrupt:
            typer.echo("error: interrupted", err=True)
            raise typer.Exit(130)
        except Exception as exc:  # noqa: BLE001 - every error becomes one line
            _fail(exc)

    return wrapper


@app.callback()
def _root(debug: bool = typer.Option(False, "--debug", help="Show tracebacks on errors.")):
    _STATE["debug"] = debug


def _load(config: Path, overrides: List[str]):
    from mnn_torch.config import load_config

    return load_config(config, overrides)


def _print_json(obj) -> None:
    typer.echo(json.dumps(obj, indent=2, sort_keys=True, default=str))


def _table(title: str, rows: list) -> None:
    from rich.console import Console
    from rich.table import Table

    tab = Table(title=title, show_header=True, header_style="bold")
    tab.add_column("quantity")
    tab.add_column("value", justify="right")
    for k, v in rows:
        tab.add_row(str(k), f"{v:.6g}" if isinstance(v, float) else str(v))
    Console().print(tab)


def _progress_bar(description: str):
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    console = Console(stderr=True)
    return Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        TextColumn("{task.completed}/{task.total}"),
        TextColumn("{task.fields[extra]}"),
        TimeElapsedColumn(),
        transient=True,
        console=console,
        # off when stderr is a file or pipe: a bar stopped there leaves a
        # blank line in front of the one-line error message.
        disable=not console.is_terminal,
    )


def _check_device(option: str, device: Optional[str]) -> None:
    if device is not None and device.startswith("cuda"):
        import torch

        if not torch.cuda.is_available():
            raise UsageFailure(f"{option} {device}: CUDA is not available")


# --------------------------------------------------------------------- dataset
@dataset_app.command("build")
@_guard
def dataset_build(
    config: Path = typer.Argument(..., help="YAML config (e.g. configs/paper.yaml)."),
    out: Path = typer.Option(..., "--out", help="Folder for train.npz and test.npz."),
    set_: List[str] = typer.Option([], "--set", help="Override a config key: --set data.seed=3"),
    no_cache: bool = typer.Option(False, "--no-cache", help="Rebuild even if cached."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object."),
):
    """Solve the constrained IK over the config's region and write the sets."""
    from mnn_torch.data import build_datasets

    cfg = _load(config, set_)
    with _progress_bar("solving") as bar:
        task = bar.add_task("solving", total=None, extra="")

        def progress(k, K):
            bar.update(task, completed=k, total=K)

        train_ds, test_ds, cached = build_datasets(cfg, out_dir=out, use_cache=not no_cache, progress=progress)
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
        _print_json(summary)
        return
    _table(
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


@dataset_app.command("show")
@_guard
def dataset_show(
    path: Path = typer.Argument(..., help="A train.npz or test.npz file."),
):
    """Print a dataset file's metadata as JSON."""
    from mnn_torch.data import load_dataset

    ds = load_dataset(path)
    _print_json({"points": len(ds), "meta": ds.meta})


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
@_guard
def train_cmd(
    config: Path = typer.Argument(..., help="YAML config (e.g. configs/paper.yaml)."),
    out: Path = typer.Option(..., "--out", help="Run folder (checkpoints, metrics, summary)."),
    set_: List[str] = typer.Option([], "--set", help="Override a config key: --set train.max_iter=500"),
    seed: Optional[int] = typer.Option(None, "--seed", help="Training seed (train.seed)."),
    device: Optional[str] = typer.Option(None, "--device", help="cpu or cuda[:N] (train.device)."),
    dtype: Optional[str] = typer.Option(None, "--dtype", help="float32 or float64 (train.dtype)."),
    resume: Optional[Path] = typer.Option(None, "--resume", help="Continue from a last.ckpt."),
    as_json: bool = typer.Option(False, "--json", help="Print the summary as JSON."),
):
    """Build (or reuse) the datasets and train the network."""
    from mnn_torch.checkpoint import load_checkpoint
    from mnn_torch.data import build_datasets
    from mnn_torch.train import train

    cfg = _load(config, _train_overrides(set_, seed, device, dtype))
    _check_device("--device" if device is not None else "train.device", cfg.train.device)
    if resume is not None:
        load_checkpoint(resume)  # a missing or corrupt file is a usage error (exit 2), as in `mnn eval`
    train_ds, test_ds, _ = build_datasets(cfg)
    with _progress_bar("training") as bar:
        task = bar.add_task("training", total=cfg.train.max_iter, extra="")

        def progress(it, total, sse):
            bar.update(task, completed=it, extra=f"SSE {sse:.5g}")

        result = train(cfg, train_ds, test_ds, out, resume=resume, progress=progress)
    s = result.summary
    if as_json:
        _print_json(s)
        return
    _table(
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
@_guard
def eval_cmd(
    ckpt: Path = typer.Argument(..., help="A checkpoint (e.g. runs/paper/best.ckpt)."),
    out: Optional[Path] = typer.Option(None, "--out", help="Folder for eval.json and the PNG figures."),
    data: Optional[Path] = typer.Option(None, "--data", help="Folder with train.npz/test.npz (default: rebuild from the checkpoint's config)."),
    device: str = typer.Option("cpu", "--device", help="cpu or cuda[:N]."),
    no_control: bool = typer.Option(False, "--no-control", help="Skip the E3 controller runs."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object."),
):
    """Table 1 (SSE, SSET) and the tracking experiments the checkpoint's config names."""
    from mnn_torch.evaluate import evaluate_checkpoint

    _check_device("--device", device)
    rep = evaluate_checkpoint(ckpt, out_dir=out, device=device, data_dir=data, control=not no_control)
    if as_json:
        _print_json(rep)
        return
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
    line = rep["tracking"].get("line")
    if line:
        m = line["neural"]
        rows += [("line: max / RMS error (m)", f"{m['max_error_m']:.3g} / {m['rms_error_m']:.3g}"), ("line: max |z|", m["max_abs_z"])]
    for case, res in rep["tracking"].items():
        if case == "line":
            continue
        for name, m in res.items():
            if name == "path":
                continue
            flag = f" UNSTABLE ({m['reason']})" if m["unstable"] else ""
            rows.append((f"{case} {name}: max dev / final err (m)", f"{m['max_dev_m']:.3g} / {m['final_error_m']:.3g}{flag}"))
    _table(f"evaluation of {ckpt}", rows)


# ------------------------------------------------------- ablation / optimizers
def _run_group(kind: str, config: Path, out: Path, set_: List[str], workers: int, as_json: bool, **kw):
    from mnn_torch.config import config_from_dict, load_config_dict
    from mnn_torch.reproduce import ablation_jobs, optimizer_jobs, run_jobs

    base = load_config_dict(config, set_)
    cfg = config_from_dict(base)  # validates the file and the overrides
    jobs = ablation_jobs(base, out, kw["max_iter"]) if kind == "ablation" else optimizer_jobs(base, out, kw["target"], kw["time_limit"], 100000)
    for job in jobs:  # a bad --target / --time-limit fails here, before any worker starts
        config_from_dict(job.config)
    with _progress_bar(kind) as bar:
        task = bar.add_task(kind, total=len(jobs), extra="")
        results = run_jobs(jobs, workers, lambda name, i, n: bar.update(task, completed=i, extra=name))
    if as_json:
        _print_json(results)
        return
    from rich.console import Console
    from rich.table import Table

    tab = Table(title=f"{kind}: {cfg.name}")
    for col in ("run", "SSE", "SSET", "iterations", "evaluations", "wall (s)", "stopped"):
        tab.add_column(col)
    for r in results:
        tab.add_row(r["name"], f"{r['sse']:.4g}", f"{r['sset']:.4g}", str(r["iterations"]), str(r["evaluations"]), f"{r['wall_s']:.1f}", str(r["stopped_because"]))
    Console().print(tab)


@app.command("ablation")
@_guard
def ablation_cmd(
    config: Path = typer.Argument(..., help="YAML config (e.g. configs/paper.yaml)."),
    out: Path = typer.Option(..., "--out", help="Folder for one run per variant."),
    max_iter: int = typer.Option(3000, "--max-iter", min=1, help="Iterations per variant."),
    workers: int = typer.Option(2, "--workers", min=1, help="Parallel training processes."),
    set_: List[str] = typer.Option([], "--set", help="Override a config key."),
    as_json: bool = typer.Option(False, "--json"),
):
    """q0 fixed/previous x memory_delay 1/0 x direct_input off/on, output-layer memory, plus the static MLP."""
    _run_group("ablation", config, out, set_, workers, as_json, max_iter=max_iter)


@app.command("optimizers")
@_guard
def optimizers_cmd(
    config: Path = typer.Argument(..., help="YAML config (e.g. configs/paper.yaml)."),
    out: Path = typer.Option(..., "--out", help="Folder for one run per optimizer."),
    target: float = typer.Option(0.05, "--target", help="SSE to reach."),
    time_limit: float = typer.Option(60.0, "--time-limit", help="Seconds per optimizer."),
    workers: int = typer.Option(2, "--workers", min=1),
    set_: List[str] = typer.Option([], "--set", help="Override a config key."),
    as_json: bool = typer.Option(False, "--json"),
):
    """Iterations, evaluations and time to reach SSE --target for each optimizer."""
    _run_group("optimizers", config, out, set_, workers, as_json, target=target, time_limit=time_limit)


# ------------------------------------------------------------------- reproduce
@app.command("reproduce")
@_guard
def reproduce_cmd(
    out: Path = typer.Option(Path("results"), "--out", help="Folder for report.md, report.json and figures."),
    configs: Path = typer.Option(Path("configs"), "--configs", help="Folder with paper.yaml and singular.yaml."),
    workers: int = typer.Option(2, "--workers", min=1, help="Parallel training processes."),
    quick: bool = typer.Option(False, "--quick", help="Tiny smoke run of the whole pipeline."),
    check: bool = typer.Option(False, "--check", help="Exit 1 when a deterministic figure leaves the committed band (--band)."),
    band: Path = typer.Option(Path("configs/reproduce-band.json"), "--band", help="Tolerance band of the deterministic figures."),
    report: Optional[Path] = typer.Option(None, "--report", help="Use this report.json instead of running (with --check or --write-band)."),
    write_band: Optional[Path] = typer.Option(None, "--write-band", help="Write the band around this run's figures to this file."),
):
    """Paper section 4 end to end: Table 1, Fig. 5, Figs. 6-8, ablation, optimizers."""
    from mnn_torch.io import write_json
    from mnn_torch.reproduce import check_report, make_band, reproduce

    if report is not None and not (check or write_band):
        raise UsageFailure("--report needs --check or --write-band")
    want = _read_json(band, "band file") if check else None
    if report is not None:
        rep = _read_json(report, "report")
    else:
        for name in ("paper.yaml", "singular.yaml"):
            if not (configs / name).exists():
                raise UsageFailure(f"{configs / name}: not found (run from the repository root or pass --configs)")
            _load(configs / name, [])
        with _progress_bar("reproduce") as bar:
            task = bar.add_task("reproduce", total=None, extra="")
            rep = reproduce(out, configs, quick=quick, workers=workers,
                            progress=lambda name, i, n: bar.update(task, completed=i, total=n, extra=name))
        pe = rep["ours"]["paper"]
        _table(
            f"reproduction -> {out}/report.md ({rep['wall_s']} s)",
            [("SSE (paper 0.05)", pe["sse"]), ("SSET (paper 0.08)", pe["sset"]), ("SSET outside the training region", pe.get("sset_outside"))],
        )
    if write_band is not None:
        write_json(write_band, make_band(rep))
    if check:
        try:
            bad = check_report(rep, want)
        except (KeyError, TypeError, AttributeError):
            raise UsageFailure(f"{band}: not a band file, or {report or out / 'report.json'} not a report") from None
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


from cli import tools as _tools  # noqa: E402  (solve, export, bench)

_tools.register(app)


def _is_a(exc: BaseException, name: str) -> bool:
    """Class-name test, so this works with click and with typer's vendored copy."""
    return any(c.__name__ == name for c in type(exc).__mro__)


def main(argv: Optional[List[str]] = None) -> None:
    """Console entry point: usage errors become one line on stderr (exit 2)."""
    try:
        rc = app(args=argv, prog_name="mnn", standalone_mode=False)
    except SystemExit:
        raise
    except BaseException as e:  # noqa: BLE001 - the one place errors become exit codes
        if _is_a(e, "NoArgsIsHelpError"):
            sys.exit(2)
        if _is_a(e, "UsageError") or _is_a(e, "BadParameter"):
            msg = e.format_message().strip().replace("\n", " ")
            typer.echo(f"error: {msg} (try: mnn --help)", err=True)
            sys.exit(2)
        if _is_a(e, "Abort") or isinstance(e, KeyboardInterrupt):
            typer.echo("error: aborted", err=True)
            sys.exit(130)
        if _is_a(e, "Exit"):
            sys.exit(getattr(e, "exit_code", 1))
        if _STATE["debug"]:
            traceback.print_exc()
        typer.echo(f"error: {e}", err=True)
        sys.exit(1)
    sys.exit(rc if isinstance(rc, int) else 0)


if __name__ == "__main__":
    main()
