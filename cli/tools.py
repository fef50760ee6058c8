"""`mnn export`, `mnn bench`: registered on the main app (`mnn solve` is in :mod:`cli.solve`).

    mnn export CKPT --out FILE.onnx|.pt|.npz [--format onnx|torchscript|numpy] [--dtype float32] [--no-check] [--json]
    mnn bench [--quick] [--ckpt CKPT] [--threads N] [--json]
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from mnn_cli.common import UsageFailure, check_checkpoint_path, check_out_file, guard, print_json, table


def export_cmd(
    ckpt: Path = typer.Argument(..., help="A training checkpoint."),
    out: Path = typer.Option(..., "--out", help="File to write: .onnx, .pt (TorchScript) or .npz (numpy step)."),
    fmt: Optional[str] = typer.Option(None, "--format", help="onnx, torchscript or numpy (default: from the --out extension)."),
    dtype: str = typer.Option("float32", "--dtype", help="float32 or float64 (onnx, torchscript)."),
    check: bool = typer.Option(True, "--check/--no-check", help="Run 50 steps against model.step (onnx needs onnxruntime)."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object."),
):
    """The single-step network with the memory state as explicit inputs/outputs.

    Inputs u (B, n_in) then vm0, v0, vm1, v1, ... (the state at k-1);
    outputs y (B, n_out) then vm0_next, v0_next, ... (the state at k).
    Start with zero states and feed each *_next back. A seeded network
    takes x (B, x_dim), z (B, r) and seed (B, n) and answers q (B, n), its
    input coding inside the file. The file carries its metadata (arm,
    weights, home, region, z range, normalisation, version).
    """
    from mnn_torch.runtime.network_ik import load_network_ik

    want = _export_format(out, fmt, dtype)
    check_checkpoint_path(ckpt)
    if want == "onnx" and check:
        _need_onnxruntime()
    rep = load_network_ik(ckpt).export(out, want, dtype, check=check).to_dict()
    if as_json:
        print_json(rep)
        return
    table(f"export {ckpt}", _export_rows(rep))


def _export_format(out: Path, fmt: Optional[str], dtype: str) -> str:
    """The export format (--format, else from --out's extension), with --format, --dtype and --out checked."""
    from mnn_torch.export import EXTENSIONS, FORMATS, format_for

    if fmt is not None and fmt not in FORMATS:
        raise UsageFailure(f"--format must be one of {', '.join(FORMATS)}, got {fmt!r}")
    if dtype not in ("float32", "float64"):
        raise UsageFailure(f"--dtype must be float32 or float64, got {dtype!r}")
    want = fmt or _format_of(out, format_for)
    check_out_file("--out", out, EXTENSIONS[want])
    return want


def _need_onnxruntime() -> None:
    """UsageFailure where onnxruntime (needed by the onnx check) is not installed."""
    try:
        import onnxruntime  # noqa: F401
    except ImportError:
        raise UsageFailure(
            "onnxruntime is not installed (optional extra): pip install 'mnn-torch[onnx]', or pass --no-check"
        ) from None


def _export_rows(rep: dict) -> list:
    """The (quantity, value) rows of `mnn export`'s table from the export report."""
    rows = [
        ("file", rep["path"]),
        ("format / dtype", f"{rep['format']} / {rep['dtype']}"),
        ("inputs", ", ".join(f"{n} {tuple(rep['shapes'][n])}" for n in rep["inputs"])),
        ("outputs", ", ".join(f"{n} {tuple(rep['shapes'][n])}" for n in rep["outputs"])),
    ]
    if rep["check_max_abs_diff"] is not None and rep.get("check_targets"):
        rows.append((f"max |q - torch path| over {rep['check_targets']} seeds", rep["check_max_abs_diff"]))
    elif rep["check_max_abs_diff"] is not None:
        rows.append((f"max |y - model.step| over {rep['check_steps']} steps", rep["check_max_abs_diff"]))
    return rows


def bench_cmd(
    quick: bool = typer.Option(False, "--quick", help="Tiny sizes (a few seconds; for CI)."),
    ckpt: Optional[Path] = typer.Option(None, "--ckpt", help="Use this checkpoint instead of training one in-process."),
    threads: Optional[int] = typer.Option(None, "--threads", min=1, help="torch intra-op threads for the run (default: torch's)."),
    spatial: bool = typer.Option(False, "--spatial", help="Add the Panda pose section (exact solves/s, chain FK + J rows/s)."),
    spatial_ckpt: Optional[Path] = typer.Option(None, "--spatial-ckpt", help="Pose-task checkpoint for the spatial section (implies --spatial)."),
    planar: bool = typer.Option(True, "--planar/--no-planar", help="Run the planar (paper) sections."),
    workspace: bool = typer.Option(False, "--workspace", help="Add the whole-workspace Panda section (seeded network + Newton, "
                                   "Newton alone and TRAC-IK when pytracik is installed)."),
    workspace_ckpt: Optional[Path] = typer.Option(None, "--workspace-ckpt", help="Seeded Panda checkpoint for the workspace "
                                                  "section (configs/panda-workspace.yaml; implies --workspace)."),
    criteria: bool = typer.Option(False, "--criteria", help="Add the criteria section (joint_limits beside TRAC-IK "
                                  "Distance, manipulability beside Manip1 and Manip2 when pytracik is installed)."),
    criteria_ckpt: Optional[list[Path]] = typer.Option(None, "--criteria-ckpt", help="A box pose checkpoint trained with "
                                                       "joint_limits or manipulability for the criteria section (repeatable; "
                                                       "implies --criteria)."),
    paths: bool = typer.Option(False, "--paths", help="Add the paths section: smooth pose paths as joint trajectories, "
                               "ours beside TRAC-IK Distance seeded with the answer before."),
    paths_ckpt: Optional[Path] = typer.Option(None, "--paths-ckpt", help="Seeded Panda checkpoint for the paths section "
                                              "(default: --workspace-ckpt's, else one trained; implies --paths)."),
    collision: bool = typer.Option(False, "--collision", help="Add the collision section: whole-workspace targets in the "
                                   "Panda cell with self-collision on, ours beside TRAC-IK Speed with rejection."),
    collision_ckpt: Optional[Path] = typer.Option(None, "--collision-ckpt", help="Seeded Panda checkpoint for the collision "
                                                  "section (default: one trained; implies --collision)."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object."),
):
    """Recurrence, batched IK, hybrid Newton, streaming latency and dataset build timings."""
    from mnn_cli.bench.run import run_bench

    for path in (ckpt, spatial_ckpt, workspace_ckpt, paths_ckpt, collision_ckpt, *(criteria_ckpt or ())):
        if path is not None:
            check_checkpoint_path(path)
    if not planar and not (spatial or spatial_ckpt or workspace or workspace_ckpt or criteria or criteria_ckpt or paths or paths_ckpt
                           or collision or collision_ckpt):
        raise UsageFailure("--no-planar leaves nothing to run: add --spatial, --workspace, --criteria, --paths or --collision")
    say = (lambda name: typer.echo(f"bench: {name} ...", err=True)) if not as_json else None
    rep = run_bench(quick=quick, ckpt=ckpt, progress=say, threads=threads, spatial=spatial,
                    spatial_ckpt=spatial_ckpt, planar=planar, workspace=workspace, workspace_ckpt=workspace_ckpt,
                    criteria=criteria, criteria_ckpts=tuple(criteria_ckpt or ()), paths=paths,
                    paths_ckpt=paths_ckpt, collision=collision, collision_ckpt=collision_ckpt)
    if as_json:
        print_json(rep)
        return
    table("mnn bench" + (" (quick)" if quick else ""), _bench_rows(rep))
    if rep["busy"]:
        m = rep["machine"]
        typer.echo(
            f"warning: load average {m['load_average_1m']} > {m['cores_usable']} cores: other work slows these timings",
            err=True,
        )


def _bench_rows(rep: dict) -> list:
    """The (quantity, value) rows of `mnn bench`'s table from the bench report."""
    from mnn_cli.bench.run import figures

    m = rep["machine"]
    rows = [("machine", f"{m['cpu']}, {m['cores']} cores, torch {m['torch']}, {m['torch_threads']} threads")]
    for key in ("model", "spatial_model"):
        if key in rep:
            rows.append((key.replace("_", " "), f"{rep[key]['source']} (SSE {rep[key]['sse']:.4g})"))
    if "spatial_solver" in rep:
        rows.append(("spatial solver", rep["spatial_solver"]))
    rows += list(figures(rep).items())
    return rows


#: The commands this module adds: (name, function), each run under :func:`cli.common.guard`.
COMMANDS = (("export", export_cmd), ("bench", bench_cmd))


def register(app) -> None:
    """Attach the commands to ``app`` (called by cli.main)."""
    for name, fn in COMMANDS:
        app.command(name)(guard(fn))


def _format_of(out: Path, format_for) -> str:
    from mnn_torch.export import ExportError

    try:
        return format_for(out)
    except ExportError as e:
        raise UsageFailure(f"--out {e}; or pass --format") from None
