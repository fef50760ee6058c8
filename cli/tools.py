"""`mnn solve`, `mnn export`, `mnn bench`: registered on the main app.

    mnn solve CKPT --x X1 X2 [--z Z ...] [--refine] [--json]            (planar)
    mnn solve CKPT --p X Y Z [--quat QW QX QY QZ] [--z Z ...] [--refine]  (URDF arms)
    mnn solve CKPT --input FILE.npy|.csv [--output FILE.npz] [--refine] [--json]
    mnn export CKPT --format onnx|torchscript|numpy --out FILE [--dtype float32] [--no-check] [--json]
    mnn bench [--quick] [--ckpt CKPT] [--threads N] [--json]
"""

from __future__ import annotations

from pathlib import Path
from typing import List, Optional, Tuple


def _row_layout(arm) -> tuple[int, str]:
    """(task columns, their names) of one --input row for this arm."""
    return {"planar": (2, "x1, x2"), "position": (3, "x, y, z"), "pose": (7, "x, y, z, qw, qx, qy, qz")}[arm.task]


def _to_code(arm, task_cols):
    """Task columns of the input rows -> the network's task code: a pose row's
    unit quaternion (w, x, y, z) becomes R[:, 0], R[:, 1]."""
    import numpy as np
    import torch

    from cli.main import UsageFailure
    from mnn_torch.kinematics import pose_code, quat_to_rotation

    if arm.task != "pose":
        return task_cols
    quat = task_cols[:, 3:7]
    norm = np.linalg.norm(quat, axis=1)
    bad = np.flatnonzero(np.abs(norm - 1.0) > 1e-6)
    if bad.size:
        raise UsageFailure(f"row {int(bad[0])}: the quaternion (qw, qx, qy, qz) must have unit norm, got |q| = {norm[bad[0]]:.6g}")
    R = quat_to_rotation(torch.as_tensor(quat, dtype=torch.float64))
    return pose_code(torch.as_tensor(task_cols[:, :3], dtype=torch.float64), R).numpy()


def _read_targets(path: Path, r: int, arm=None):
    """(x (B, x_dim), z (B, r)) from a .npy or .csv file of rows: planar
    x1, x2; position x, y, z; pose x, y, z, qw, qx, qy, qz; then optionally
    z_1..z_r (default 0). Pose rows are converted to the network's code."""
    import numpy as np

    from cli.main import UsageFailure

    if not path.exists():
        raise UsageFailure(f"{path}: input file not found")
    suffix = path.suffix.lower()
    try:
        if suffix == ".npy":
            data = np.load(path, allow_pickle=False)
        elif suffix in (".csv", ".txt"):
            try:
                data = np.loadtxt(path, delimiter=",", ndmin=2)
            except ValueError:  # a header line
                data = np.loadtxt(path, delimiter=",", ndmin=2, skiprows=1)
        else:
            raise UsageFailure(f"{path}: unsupported input type {suffix!r}; use .npy or .csv")
    except UsageFailure:
        raise
    except Exception as e:  # noqa: BLE001 - any parse error is a bad file
        raise UsageFailure(f"{path}: cannot read targets ({e.__class__.__name__}: {str(e).splitlines()[0] if str(e) else ''})") from None
    data = np.asarray(data)
    if data.ndim == 1:
        data = data[None, :]
    k, names = _row_layout(arm) if arm is not None else (2, "x1, x2")
    if data.ndim != 2 or data.shape[1] not in (k, k + r) or data.shape[0] == 0:
        raise UsageFailure(
            f"{path}: expected rows of {k} ({names}) or {k + r} ({names}, z_1..z_{r}) columns, got shape {data.shape}"
        )
    try:
        data = data.astype(np.float64)
    except (TypeError, ValueError):
        raise UsageFailure(f"{path}: targets must be numbers") from None
    bad = ~np.isfinite(data).all(1)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise UsageFailure(f"{path}: row {i} is not finite ({int(bad.sum())} bad rows): {data[i].tolist()}")
    x = data[:, :k]
    z = data[:, k:] if data.shape[1] > k else np.zeros((len(data), r))
    if arm is not None:
        try:
            x = _to_code(arm, x)
        except UsageFailure as e:
            raise UsageFailure(f"{path}: {e}") from None
    return x, z


def register(app) -> None:
    """Attach the commands to ``app`` (called by cli.main)."""
    import typer

    from cli.main import RuntimeFailure, UsageFailure, _guard, _print_json, _table

    @app.command("solve")
    @_guard
    def solve_cmd(
        ckpt: Path = typer.Argument(..., help="A training checkpoint (e.g. runs/paper/best.ckpt)."),
        x: Optional[Tuple[float, float]] = typer.Option(None, "--x", help="One planar target: --x X1 X2 (metres)."),
        p: Optional[Tuple[float, float, float]] = typer.Option(None, "--p", help="One URDF-arm target position: --p X Y Z (metres, base frame)."),
        quat: Optional[Tuple[float, float, float, float]] = typer.Option(
            None, "--quat", help="Pose task: target orientation as a unit quaternion --quat QW QX QY QZ (w first)."),
        z: Optional[List[float]] = typer.Option(None, "--z", help="Constraint value(s) z, one --z per redundant joint (default 0)."),
        input_: Optional[Path] = typer.Option(
            None, "--input",
            help="Targets file (.npy or .csv), one row per target: planar x1, x2; position task x, y, z; "
                 "pose task x, y, z, qw, qx, qy, qz (quaternion w, x, y, z); then optionally z_1..z_r (default 0)."),
        output: Optional[Path] = typer.Option(None, "--output", help="Write q, q0, residual, reachable, iterations, nearest (.npz)."),
        refine: bool = typer.Option(False, "--refine", help="Refine the network's answer with Newton to --tol."),
        tol: float = typer.Option(1e-10, "--tol", help="Residual tolerance of the refinement."),
        as_json: bool = typer.Option(False, "--json", help="Print one JSON object."),
    ):
        """Inverse kinematics with the trained network (one target, or a file of targets)."""
        import numpy as np

        from mnn_torch.solve import load_solver

        if sum(v is not None for v in (x, p, input_)) != 1:
            raise UsageFailure("give exactly one of --x X1 X2 (planar), --p X Y Z (URDF arms) or --input FILE")
        if quat is not None and p is None:
            raise UsageFailure("--quat goes with --p X Y Z")
        if output is not None and input_ is None:
            raise UsageFailure("--output goes with --input (a single --x target is printed)")
        if output is not None and output.suffix.lower() != ".npz":
            raise UsageFailure(f"--output {output}: must be an .npz file")
        if not ckpt.exists():
            raise UsageFailure(f"{ckpt}: checkpoint not found")
        solver = load_solver(ckpt)
        r = solver.arm.r
        task = solver.arm.task
        if x is not None and task != "planar":
            raise UsageFailure(f"this checkpoint is for a {task} task of a URDF arm: give --p X Y Z" + (" --quat QW QX QY QZ" if task == "pose" else ""))
        if p is not None:
            if task == "planar":
                raise UsageFailure("this checkpoint is for a planar arm: give --x X1 X2")
            if (quat is None) != (task == "position"):
                raise UsageFailure("a pose task needs --quat QW QX QY QZ" if task == "pose" else "a position task takes no --quat")
            zs = list(z) if z else [0.0] * r
            if len(zs) != r:
                raise UsageFailure(f"this {solver.arm.n}-joint arm needs {r} --z value(s), got {len(zs)}")
            row = np.array([list(p) + list(quat or [])], dtype=np.float64)
            if not np.isfinite(row).all() or not np.isfinite(zs).all():
                raise UsageFailure("the target must be finite")
            out = solver.solve(_to_code(solver.arm, row), np.array([zs]), refine=refine, tol=tol)
            res = {
                "p": list(map(float, p)),
                "quat": None if quat is None else list(map(float, quat)),
                "z": [float(v) for v in zs],
                "q": out.q[0].tolist(),
                "q0": out.q0[0].tolist(),
                "residual": float(out.residual[0]),
                "reachable": bool(out.reachable[0]),
                "iterations": int(out.iterations[0]),
                "refined": bool(refine),
            }
            if as_json:
                _print_json(res)
            else:
                _table("solve " + " ".join(f"{v:g}" for v in row[0]), [
                    ("q (rad)", ", ".join(f"{v:.6g}" for v in res["q"])),
                    ("residual |(task error, g - z)|", res["residual"]),
                    ("reachable", res["reachable"]),
                    ("Newton iterations", res["iterations"]),
                ])
            if not res["reachable"]:
                why = (f"Newton did not reach tol {tol:g} inside the joint limits (residual {res['residual']:.3g})"
                       if refine else "the network's answer is outside the joint limits (try --refine)")
                raise RuntimeFailure(f"target is unreachable: {why}")
            return
        if x is not None:
            zs = list(z) if z else [0.0] * r
            if len(zs) != r:
                raise UsageFailure(f"this {solver.arm.n}-joint arm needs {r} --z value(s), got {len(zs)}")
            targets = np.array([x], dtype=np.float64)
            if not np.isfinite(targets).all() or not np.isfinite(zs).all():
                raise UsageFailure(f"target ({x[0]}, {x[1]}) must be finite")
            out = solver.solve(targets, np.array([zs]), refine=refine, tol=tol)
            res = {
                "x": list(map(float, x)),
                "z": [float(v) for v in zs],
                "q": out.q[0].tolist(),
                "q0": out.q0[0].tolist(),
                "residual": float(out.residual[0]),
                "reachable": bool(out.reachable[0]),
                "iterations": int(out.iterations[0]),
                "nearest": out.nearest[0].tolist(),
                "refined": bool(refine),
            }
            if as_json:
                _print_json(res)
            else:
                _table(
                    f"solve ({x[0]:g}, {x[1]:g})",
                    [
                        ("q (rad)", ", ".join(f"{v:.6g}" for v in res["q"])),
                        ("q0 (rad)", ", ".join(f"{v:.6g}" for v in res["q0"])),
                        ("residual |F(q) - (x, z)|", res["residual"]),
                        ("reachable", res["reachable"]),
                        ("Newton iterations", res["iterations"]),
                        ("nearest reachable point", ", ".join(f"{v:.6g}" for v in res["nearest"])),
                    ],
                )
            if not res["reachable"]:
                r_min, r_max = solver.arm.reach()
                why = (
                    f"outside the workspace annulus [{r_min:g}, {r_max:g}] m; nearest reachable point "
                    f"({res['nearest'][0]:.6g}, {res['nearest'][1]:.6g})"
                    if not r_min <= float(np.hypot(*x)) <= r_max
                    else f"Newton did not reach tol {tol:g} (residual {res['residual']:.3g})"
                )
                raise RuntimeFailure(f"target ({x[0]:g}, {x[1]:g}) is unreachable: {why}")
            return

        xs, zs = _read_targets(input_, r, solver.arm)
        out = solver.solve(xs, zs, refine=refine, tol=tol)
        arrays = out.to_numpy()
        if output is not None:
            output.parent.mkdir(parents=True, exist_ok=True)
            np.savez(output, x=xs, z=zs, **arrays)
        summary = {
            "input": str(input_),
            "output": str(output) if output is not None else None,
            "targets": int(len(xs)),
            "reachable": int(arrays["reachable"].sum()),
            "unreachable": int((~arrays["reachable"]).sum()),
            "residual_max_reachable": float(arrays["residual"][arrays["reachable"]].max()) if arrays["reachable"].any() else None,
            "residual_median": float(np.median(arrays["residual"])),
            "iterations_median": float(np.median(arrays["iterations"])),
            "refined": bool(refine),
        }
        if as_json:
            _print_json(summary)
            return
        _table(
            f"solve {input_}" + (f" -> {output}" if output is not None else ""),
            [
                ("targets", summary["targets"]),
                ("reachable / unreachable", f"{summary['reachable']} / {summary['unreachable']}"),
                ("max residual (reachable)", summary["residual_max_reachable"]),
                ("median residual", summary["residual_median"]),
                ("median Newton iterations", summary["iterations_median"]),
            ],
        )

    @app.command("export")
    @_guard
    def export_cmd(
        ckpt: Path = typer.Argument(..., help="A training checkpoint."),
        fmt: str = typer.Option(..., "--format", help="onnx, torchscript or numpy (a folded .npz for NumpyStep)."),
        out: Path = typer.Option(..., "--out", help="File to write."),
        dtype: str = typer.Option("float32", "--dtype", help="float32 or float64 (onnx, torchscript)."),
        check: bool = typer.Option(True, "--check/--no-check", help="Run 50 steps against model.step (onnx needs onnxruntime)."),
        as_json: bool = typer.Option(False, "--json", help="Print one JSON object."),
    ):
        """The single-step network with the memory state as explicit inputs/outputs.

        Inputs u (B, n_in) then vm0, v0, vm1, v1, ... (the state at k-1);
        outputs y (B, n_out) then vm0_next, v0_next, ... (the state at k).
        Start with zero states and feed each *_next back.
        """
        from mnn_torch.export import FORMATS, check_export, export_model
        from mnn_torch.train import load_model

        if fmt not in FORMATS:
            raise UsageFailure(f"--format must be one of {', '.join(FORMATS)}, got {fmt!r}")
        if dtype not in ("float32", "float64"):
            raise UsageFailure(f"--dtype must be float32 or float64, got {dtype!r}")
        if not ckpt.exists():
            raise UsageFailure(f"{ckpt}: checkpoint not found")
        if fmt == "onnx" and check:
            try:
                import onnxruntime  # noqa: F401
            except ImportError:
                raise UsageFailure(
                    "onnxruntime is not installed (optional extra): pip install 'mnn-torch[onnx]', or pass --no-check"
                ) from None
        model, _, _ = load_model(ckpt)
        info = export_model(model, fmt, out, dtype)
        if check:
            diff = check_export(model, info)
            limit = 1e-4 if info.dtype == "float32" else 1e-9
            if not diff <= limit:
                raise RuntimeFailure(f"{out}: the exported step differs from model.step by {diff:.3g} (> {limit:g})")
        rep = info.to_dict()
        if as_json:
            _print_json(rep)
            return
        rows = [
            ("file", rep["path"]),
            ("format / dtype", f"{rep['format']} / {rep['dtype']}"),
            ("inputs", ", ".join(f"{n} {tuple(rep['shapes'][n])}" for n in rep["inputs"])),
            ("outputs", ", ".join(f"{n} {tuple(rep['shapes'][n])}" for n in rep["outputs"])),
        ]
        if rep["check_max_abs_diff"] is not None:
            rows.append((f"max |y - model.step| over {rep['check_steps']} steps", rep["check_max_abs_diff"]))
        _table(f"export {ckpt}", rows)

    @app.command("bench")
    @_guard
    def bench_cmd(
        quick: bool = typer.Option(False, "--quick", help="Tiny sizes (a few seconds; for CI)."),
        ckpt: Optional[Path] = typer.Option(None, "--ckpt", help="Use this checkpoint instead of training one in-process."),
        threads: Optional[int] = typer.Option(None, "--threads", min=1, help="torch intra-op threads for the run (default: torch's)."),
        spatial: bool = typer.Option(False, "--spatial", help="Add the Panda pose section (exact solves/s, chain FK + J rows/s)."),
        spatial_ckpt: Optional[Path] = typer.Option(None, "--spatial-ckpt", help="Pose-task checkpoint for the spatial section (implies --spatial)."),
        planar: bool = typer.Option(True, "--planar/--no-planar", help="Run the planar (paper) sections."),
        as_json: bool = typer.Option(False, "--json", help="Print one JSON object."),
    ):
        """Recurrence, batched IK, hybrid Newton, streaming latency and dataset build timings."""
        from mnn_torch.bench import figures, run_bench

        for path in (ckpt, spatial_ckpt):
            if path is not None and not path.exists():
                raise UsageFailure(f"{path}: checkpoint not found")
        if not planar and not (spatial or spatial_ckpt):
            raise UsageFailure("--no-planar leaves nothing to run: add --spatial")
        say = (lambda name: typer.echo(f"bench: {name} ...", err=True)) if not as_json else None
        rep = run_bench(quick=quick, ckpt=ckpt, progress=say, threads=threads, spatial=spatial,
                        spatial_ckpt=spatial_ckpt, planar=planar)
        if as_json:
            _print_json(rep)
            return
        m = rep["machine"]
        rows = [("machine", f"{m['cpu']}, {m['cores']} cores, torch {m['torch']}, {m['torch_threads']} threads")]
        for key in ("model", "spatial_model"):
            if key in rep:
                rows.append((key.replace("_", " "), f"{rep[key]['source']} (SSE {rep[key]['sse']:.4g})"))
        rows += list(figures(rep).items())
        _table("mnn bench" + (" (quick)" if quick else ""), rows)
        if rep["busy"]:
            typer.echo(
                f"warning: load average {m['load_average_1m']} > {m['cores_usable']} cores: other work slows these timings",
                err=True,
            )
