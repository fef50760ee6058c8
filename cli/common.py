"""What every `mnn` command shares: the failure classes, the one mapping from
exceptions to exit codes, output helpers (table, JSON, progress), and the
checks of input and output paths.

Exit codes: 0 success; 2 usage and bad input (an option, a config value, a
missing, foreign or corrupt file, an unusable --out path); 1 a runtime failure
(the command started but could not complete); 130 interrupted. Every error is
one line on stderr starting with ``error:``; ``mnn --debug`` adds the traceback.
"""

from __future__ import annotations

import functools
import sys
import time
import traceback
from pathlib import Path
from typing import List, Optional

import typer

__all__ = [
    "STATE",
    "UsageFailure",
    "RuntimeFailure",
    "exit_code",
    "fail",
    "guard",
    "print_json",
    "table",
    "progress",
    "check_device",
    "load_config",
    "check_out_file",
    "check_out_dir",
    "existing_run",
    "clear_run",
    "check_config_path",
    "check_checkpoint_path",
    "sniff",
]

STATE = {"debug": False}


class UsageFailure(Exception):
    """A bad argument, option or input file: exit code 2."""


class RuntimeFailure(Exception):
    """The command could not complete: exit code 1."""


def _usage_errors() -> tuple:
    from mnn_torch.checkpoint import CheckpointError
    from mnn_torch.config import ConfigError
    from mnn_torch.data.store import DatasetError

    return (UsageFailure, ConfigError, DatasetError, CheckpointError)


def exit_code(exc: BaseException) -> int:
    """The one mapping from an exception to the process exit code."""
    if isinstance(exc, KeyboardInterrupt):
        return 130
    return 2 if isinstance(exc, _usage_errors()) else 1


def message(exc: BaseException) -> str:
    """The first line of an exception's text (its class name when empty)."""
    from mnn_torch.io import first_line

    return first_line(exc)


def fail(exc: BaseException):
    """Print ``error: ...`` (and the traceback under --debug) and exit."""
    if STATE["debug"]:
        traceback.print_exc()
    if isinstance(exc, KeyboardInterrupt):
        typer.echo("error: interrupted", err=True)
    else:
        typer.echo(f"error: {message(exc)}", err=True)
    raise typer.Exit(exit_code(exc))


def guard(fn):
    """Turn every exception of a command into one error line and its exit code."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except typer.Exit:
            raise
        except BaseException as exc:  # noqa: BLE001 - every error becomes one line
            if isinstance(exc, SystemExit):
                raise
            fail(exc)

    return wrapper


def print_json(obj) -> None:
    from mnn_torch.io import json_text

    typer.echo(json_text(obj, indent=2, sort_keys=True, default=str))


def table(title: str, rows: list) -> None:
    """A two-column (quantity, value) table on stdout."""
    from rich.console import Console
    from rich.table import Table

    tab = Table(title=title, show_header=True, header_style="bold")
    tab.add_column("quantity")
    tab.add_column("value", justify="right")
    for k, v in rows:
        tab.add_row(str(k), f"{v:.6g}" if isinstance(v, float) else str(v))
    Console().print(tab)


class progress:
    """Progress of a long command on stderr.

    On a terminal: a rich bar that disappears when done. Elsewhere (a file, a
    pipe, a batch job): one plain line every ``every`` (default
    :attr:`EVERY`) seconds, e.g.
    ``training: 1200/15000 SSE 0.081 (32 s)``, so a long run is never silent.

    Use as a context manager; ``update(completed, total=None, extra="")``.
    """

    #: seconds between two plain progress lines
    EVERY = 5.0

    def __init__(self, description: str, total: Optional[int] = None, every: Optional[float] = None, stream=None):
        from rich.console import Console

        self.description = description
        self.total = total
        self.every = self.EVERY if every is None else every
        self.stream = stream
        self.console = Console(stderr=True)
        self.bar = None
        self.t0 = self.last = 0.0

    def __enter__(self):
        self.t0 = self.last = time.monotonic()
        if self.console.is_terminal and self.stream is None:
            from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

            self.bar = Progress(
                TextColumn("{task.description}"),
                BarColumn(),
                TextColumn("{task.completed}/{task.total}"),
                TextColumn("{task.fields[extra]}"),
                TimeElapsedColumn(),
                transient=True,
                console=self.console,
            )
            self.bar.__enter__()
            self.task = self.bar.add_task(self.description, total=self.total, extra="")
        return self

    def update(self, completed: int, total: Optional[int] = None, extra: str = "") -> None:
        if total is not None:
            self.total = total
        if self.bar is not None:
            self.bar.update(self.task, completed=completed, total=self.total, extra=extra)
            return
        now = time.monotonic()
        if now - self.last >= self.every:
            self.last = now
            of = f"/{self.total}" if self.total else ""
            line = f"{self.description}: {completed}{of}" + (f" {extra}" if extra else "") + f" ({now - self.t0:.0f} s)"
            print(line, file=self.stream or sys.stderr, flush=True)

    def __exit__(self, *exc):
        if self.bar is not None:
            self.bar.__exit__(*exc)
        return False


def check_device(option: str, device: Optional[str]) -> None:
    if device is not None and device.startswith("cuda"):
        import torch

        if not torch.cuda.is_available():
            raise UsageFailure(f"{option} {device}: CUDA is not available")


def sniff(path: Path) -> Optional[str]:
    """``"checkpoint"`` (a torch zip), ``"dataset"`` (a numpy .npz) or None,
    from the first bytes and the archive's member names; reads no pickle."""
    import zipfile

    try:
        with open(path, "rb") as f:
            head = f.read(4)
        if head != b"PK\x03\x04":
            return None
        with zipfile.ZipFile(path) as z:
            names = z.namelist()
    except (OSError, zipfile.BadZipFile):
        return None
    if any(n.endswith("data.pkl") for n in names):
        return "checkpoint"
    if "meta.npy" in names and "inputs.npy" in names:
        return "dataset"
    return None


def check_config_path(path: Path) -> None:
    """A checkpoint or dataset given where a YAML config belongs: say so."""
    if path.is_file():
        kind = sniff(path)
        if kind == "checkpoint":
            raise UsageFailure(
                f"{path}: is a checkpoint, not a YAML config; to continue its run: mnn train CONFIG --out DIR --resume {path}"
            )
        if kind == "dataset":
            raise UsageFailure(f"{path}: is a dataset file, not a YAML config (e.g. configs/paper.yaml)")


def check_checkpoint_path(path: Path) -> None:
    """A missing path, or a dataset or config given where a checkpoint belongs."""
    if not path.exists():
        raise UsageFailure(f"{path}: checkpoint file not found")
    if path.is_file():
        if sniff(path) == "dataset":
            raise UsageFailure(f"{path}: is a dataset file (mnn dataset show {path}), not a checkpoint (e.g. runs/paper/best.ckpt)")
        if path.suffix.lower() in (".yaml", ".yml"):
            raise UsageFailure(f"{path}: is a YAML config, not a checkpoint; train it first: mnn train {path} --out DIR")


def load_config(path: Path, overrides: List[str]):
    from mnn_torch.paper.config import load_config as _load  # the library's sections and the lab's eval

    check_config_path(path)
    return _load(path, overrides)


def _no_file_above(option: str, path: Path) -> None:
    """The nearest existing ancestor of ``path`` must be a folder (else mkdir fails with an errno)."""
    for parent in path.parents:
        if parent.exists():
            if not parent.is_dir():
                raise UsageFailure(f"{option} {path}: {parent} is a file, not a folder")
            return


def check_out_file(option: str, path: Path, suffixes: tuple) -> None:
    """An output file path: the right extension, not a folder, no file in the way of its folder."""
    if path.is_dir():
        raise UsageFailure(f"{option} {path}: is a folder; give a file name, e.g. {path / ('out' + suffixes[0])}")
    if path.suffix.lower() not in suffixes:
        raise UsageFailure(f"{option} {path}: must end in {' or '.join(suffixes)}")
    _no_file_above(option, path)


#: The files `mnn train` writes into its --out folder.
RUN_FILES = ("last.ckpt", "best.ckpt", "metrics.csv", "summary.json", "sse.png")


def existing_run(path: Path) -> bool:
    """Does the folder hold a training run (a checkpoint, metrics or summary)?"""
    return path.is_dir() and any((path / name).exists() for name in RUN_FILES[:4])


def clear_run(path: Path) -> None:
    """Remove a run's files from its folder (`mnn train --force`); other files stay."""
    for name in RUN_FILES:
        if (path / name).is_file():
            (path / name).unlink()


def check_out_dir(option: str, path: Path) -> None:
    """An output folder path: not an existing file, no file in the way above it."""
    if path.exists() and not path.is_dir():
        raise UsageFailure(f"{option} {path}: is a file; give a folder")
    _no_file_above(option, path)


def expand_multi_values(argv: List[str], options) -> List[str]:
    """``--z A B C`` -> ``--z A --z B --z C`` for each of ``options`` (the numbers after the
    option, up to the next non-number), so a vector is typed like ``--x X1 X2``."""
    out, i = [], 0
    while i < len(argv):
        out.append(argv[i])
        if argv[i] in options and i + 1 < len(argv):
            out.append(argv[i + 1])
            i += 2
            while i < len(argv) and _is_number(argv[i]):
                out += [out[-2], argv[i]]
                i += 1
            continue
        i += 1
    return out


def _is_number(token: str) -> bool:
    try:
        float(token)
    except ValueError:
        return False
    return True
