"""`mnn solve`, `mnn export`, `mnn bench`: registered on the main app.

    mnn solve CKPT --x X1 X2 [--z Z ...] [--refine] [--json]
    mnn solve CKPT --input FILE.npy|.csv [--output FILE.npz] [--refine] [--json]
    mnn export CKPT --format onnx|torchscript|numpy --out FILE [--dtype float32] [--no-check] [--json]
    mnn bench [--quick] [--ckpt CKPT] [--threads N] [--json]
"""

from __future__ import annotations

from pathlib import Path
from typing import List, Optional, Tuple

from cli.common import RuntimeFailure, UsageFailure, guard, print_json, table


def _read_targets(path: Path, r: int):
    """(x (B, 2), z (B, r)) from a .npy or .csv file of rows x1, x2[, z_1..z_r]."""
    import numpy as np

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
    if data.ndim != 2 or data.shape[1] not in (2, 2 + r) or data.shape[0] == 0:
        raise UsageFailure(
            f"{path}: expected rows of 2 (x1, x2) or {2 + r} (x1, x2, z) columns, got shape {data.shape}"
        )
    try:
        data = data.astype(np.float64)
    except (TypeError, ValueError):
        raise UsageFailure(f"{path}: targets must be numbers") from None
    bad = ~np.isfinite(data).all(1)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise UsageFailure(f"{path}: row {i} is not finite ({int(bad.sum())} bad rows): {data[i].tolist()}")
    x = data[:, :2]
    z = data[:, 2:] if data.shape[1] > 2 else np.zeros((len(data), r))
    return x, z


def register(app) -> None:
    """Attach the commands to ``app`` (called by cli.main)."""
    import typer

    @app.command("solve")
    @guard
    def solve_cmd(
        ckpt: Path = typer.Argument(..., help="A training checkpoint (e.g. runs/paper/best.ckpt)."),
        x: Optional[Tuple[float, float]] = typer.Option(None, "--x", help="One target: --x X1 X2 (metres)."),
        z: Optional[List[float]] = typer.Option(None, "--z", help="Constraint value(s) z, one --z per redundant joint (default 0)."),
        input_: Optional[Path] = typer.Option(None, "--input", help="Targets file (.npy or .csv): rows x1, x2[, z...]."),
        output: Optional[Path] = typer.Option(None, "--output", help="Write q, q0, residual, reachable, iterations, nearest (.npz)."),
        refine: bool = typer.Option(False, "--refine", help="Refine the network's answer with Newton to --tol."),
        tol: float = typer.Option(1e-10, "--tol", help="Residual tolerance of the refinement."),
        as_json: bool = typer.Option(False, "--json", help="Print one JSON object."),
    ):
        """Inverse kinematics with the trained network (one target, or a file of targets)."""
        import numpy as np

        from mnn_torch.solve import load_solver

        if (x is None) == (input_ is None):
            raise UsageFailure("give exactly one of --x X1 X2 or --input FILE")
        if output is not None and input_ is None:
            raise UsageFailure("--output goes with --input (a single --x target is printed)")
        if output is not None and output.suffix.lower() != ".npz":
            raise UsageFailure(f"--output {output}: must be an .npz file")
        if not ckpt.exists():
            raise UsageFailure(f"{ckpt}: checkpoint not found")
        solver = load_solver(ckpt)
        r = solver.arm.r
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
                print_json(res)
            else:
                table(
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

        xs, zs = _read_targets(input_, r)
        out = solver.solve(xs, zs, refine=refine, tol=tol)
        arrays = out.to_numpy()
        if output is not None:
            from mnn_torch.io import atomic_write

            target = output if output.suffix == ".npz" else output.with_name(output.name + ".npz")  # as np.savez names it
            atomic_write(target, lambda f: np.savez(f, x=xs, z=zs, **arrays))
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
            print_json(summary)
            return
        table(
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
    @guard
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
        from mnn_torch.checkpoint import load_model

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
            print_json(rep)
            return
        rows = [
            ("file", rep["path"]),
            ("format / dtype", f"{rep['format']} / {rep['dtype']}"),
            ("inputs", ", ".join(f"{n} {tuple(rep['shapes'][n])}" for n in rep["inputs"])),
            ("outputs", ", ".join(f"{n} {tuple(rep['shapes'][n])}" for n in rep["outputs"])),
        ]
        if rep["check_max_abs_diff"] is not None:
            rows.append((f"max |y - model.step| over {rep['check_steps']} steps", rep["check_max_abs_diff"]))
        table(f"export {ckpt}", rows)

    @app.command("bench")
    @guard
    def bench_cmd(
        quick: bool = typer.Option(False, "--quick", help="Tiny sizes (a few seconds; for CI)."),
        ckpt: Optional[Path] = typer.Option(None, "--ckpt", help="Use this checkpoint instead of training one in-process."),
        threads: Optional[int] = typer.Option(None, "--threads", min=1, help="torch intra-op threads for the run (default: torch's)."),
        as_json: bool = typer.Option(False, "--json", help="Print one JSON object."),
    ):
        """Recurrence, batched IK, hybrid Newton, streaming latency and dataset build timings."""
        from mnn_torch.bench import figures, run_bench

        if ckpt is not None and not ckpt.exists():
            raise UsageFailure(f"{ckpt}: checkpoint not found")
        say = (lambda name: typer.echo(f"bench: {name} ...", err=True)) if not as_json else None
        rep = run_bench(quick=quick, ckpt=ckpt, progress=say, threads=threads)
        if as_json:
            print_json(rep)
            return
        m = rep["machine"]
        rows = [("machine", f"{m['cpu']}, {m['cores']} cores, torch {m['torch']}, {m['torch_threads']} threads"),
                ("model", f"{rep['model']['source']} (SSE {rep['model']['sse']:.4g})")]
        rows += list(figures(rep).items())
        table("mnn bench" + (" (quick)" if quick else ""), rows)
        if rep["busy"]:
            typer.echo(
                f"warning: load average {m['load_average_1m']} > {m['cores_usable']} cores: other work slows these timings",
                err=True,
            )
