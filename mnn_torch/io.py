"""The one way this project writes a file (atomically), checks a file it reads,
and words an error in one line.

Every output (checkpoints, datasets, metrics.csv, summary.json, eval.json,
report.json/report.md, exports, figures, solve results) goes through
:func:`atomic_write`: the content is written to a temporary file
``.NAME.XXXX.tmp`` in the target's folder, fsynced, and renamed over the
target, so a reader (or a crash, Ctrl-C, kill -9) sees the old file or the
new one, never a part. An input file a user names (a checkpoint, a dataset) is
first checked by :func:`input_file` (missing, or a folder), and an error
reported on one line gets :func:`first_line`. Not a paper section:
infrastructure.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from pathlib import Path
from typing import IO, Any, Callable

__all__ = ["atomic_write", "write_json", "write_text", "json_text", "finite_for_json", "input_file", "first_line",
           "TEMP_GLOB"]

#: Names of the temporary files (a run folder's leftovers after kill -9).
TEMP_GLOB = ".*.tmp"


def atomic_write(path: str | Path, write: Callable[[IO], object], mode: str = "wb") -> Path:
    """Write a file so that readers see the old or the new version, never a part.

    ``write(f)`` fills a temporary file ``.NAME.XXXX.tmp`` in the same folder,
    which is fsynced and renamed over ``path``; on any error (or interruption)
    the temporary file is removed and ``path`` is untouched. The file gets the
    permissions of the user's umask. ``mode`` is ``"wb"`` or ``"w"`` (UTF-8,
    no newline translation).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    umask = os.umask(0)
    os.umask(umask)
    try:
        os.chmod(tmp, 0o666 & ~umask)  # as open() would create it, not mkstemp's 0600
        text_args: dict[str, Any] = {} if "b" in mode else {"newline": "", "encoding": "utf-8"}
        with os.fdopen(fd, mode, **text_args) as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def write_text(path: str | Path, text: str) -> Path:
    """Atomically write a UTF-8 text file."""
    return atomic_write(path, lambda f: f.write(text), mode="w")


def finite_for_json(obj: Any) -> Any:
    """``obj`` with every non-finite float (Python or numpy) replaced by None.

    JSON has no NaN or infinity: ``json.dumps`` writes ``NaN`` / ``Infinity``,
    which strict readers (jq, JavaScript, Go) refuse. null is what the
    reports document for "infinite / undefined" (e.g. cond of an exactly
    singular J_F, the residual of a target the arm cannot reach)."""
    if isinstance(obj, float) or (type(obj).__module__ == "numpy" and hasattr(obj, "dtype") and obj.dtype.kind == "f" and obj.ndim == 0):
        return float(obj) if math.isfinite(float(obj)) else None
    if isinstance(obj, dict):
        return {k: finite_for_json(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [finite_for_json(v) for v in obj]
    return obj


def json_text(obj: Any, **dumps: Any) -> str:
    """Strict JSON text of ``obj`` (non-finite floats as null, see :func:`finite_for_json`);
    ``dumps`` go to json.dumps."""
    return json.dumps(finite_for_json(obj), **{"allow_nan": False, **dumps})


def write_json(path: str | Path, obj: Any, **dumps: Any) -> Path:
    """Atomically write ``obj`` as indented, key-sorted strict JSON (``dumps`` go to json.dumps)."""
    return write_text(path, json_text(obj, **{"indent": 2, "sort_keys": True, **dumps}))


def input_file(path: str | Path, what: str, error: type[Exception] = ValueError, expected: str | None = None) -> Path:
    """``path`` as a Path once it names a file: ``error("PATH: WHAT file not found")`` where nothing is
    there, ``error("PATH: is a directory, expected EXPECTED")`` (default "a WHAT file") for a folder."""
    path = Path(path)
    if not path.exists():
        raise error(f"{path}: {what} file not found")
    if path.is_dir():
        raise error(f"{path}: is a directory, expected {expected if expected is not None else f'a {what} file'}")
    return path


def first_line(e: BaseException) -> str:
    """The first line of an exception's message (its class name when empty): an error in one line."""
    text = str(e).strip()
    return text.splitlines()[0] if text else e.__class__.__name__
