"""Target files in and result files out, for `mnn solve --input FILE --out FILE`.

Input: ``.npy`` (a (B, k) or (B, k + r) float array) or ``.csv`` / ``.txt``
(comma-separated rows), k task columns then optionally z_1..z_r (default 0):
planar arms x1, x2; URDF position tasks x, y, z; pose tasks x, y, z, qw, qx,
qy, qz (a unit quaternion, w first), converted to the network's orientation
code (R[:, 0], R[:, 1]). A CSV header is a first row in
which no field is a number; any other field that is not a number is an error
naming its line and column, so no row is ever dropped: output row i answers
input row i (its ``index``).

Output, by the extension of --out: ``.npz`` (arrays), ``.csv`` (one row per
target with a header) or ``.json`` (``{"summary": ..., "results": [...]}``),
written atomically.
"""

from __future__ import annotations

import csv
import io
from pathlib import Path

import numpy as np

from mnn_cli.common import UsageFailure

__all__ = ["OUT_SUFFIXES", "read_targets", "records", "row_layout", "to_code", "write_results"]

OUT_SUFFIXES = (".npz", ".csv", ".json")


def _number(text: str):
    try:
        return float(text)
    except ValueError:
        return None


def _read_csv(path: Path) -> np.ndarray:
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise UsageFailure(f"{path}: cannot read targets ({e.__class__.__name__})") from None
    rows = [(i + 1, [f.strip() for f in row]) for i, row in enumerate(csv.reader(io.StringIO(text))) if any(f.strip() for f in row)]
    if rows and all(_number(f) is None for f in rows[0][1]):
        rows = rows[1:]  # a header: no field of the first row is a number
    if not rows:
        raise UsageFailure(f"{path}: no targets in the file (expected rows x1, x2[, z...])")
    width = len(rows[0][1])
    data = np.empty((len(rows), width))
    for r, (line, fields) in enumerate(rows):
        if len(fields) != width:
            raise UsageFailure(f"{path}: line {line} has {len(fields)} columns, the first data row has {width}")
        for c, f in enumerate(fields):
            v = _number(f)
            if v is None:
                raise UsageFailure(f"{path}: cannot read targets: line {line}, column {c + 1}: {f!r} is not a number")
            data[r, c] = v
    return data


def row_layout(arm) -> tuple[int, str]:
    """(task columns, their names) of one input row for this arm."""
    return {"planar": (2, "x1, x2"), "position": (3, "x, y, z"), "pose": (7, "x, y, z, qw, qx, qy, qz")}[arm.task]


def to_code(arm, task_cols: np.ndarray, where: str = "row") -> np.ndarray:
    """Task columns -> the network's task code: a pose row's unit quaternion
    (w, x, y, z) becomes R[:, 0], R[:, 1]; other tasks are unchanged."""
    if arm is None or arm.task != "pose":
        return task_cols
    import torch

    from mnn_torch.kinematics.rotations import pose_code, quat_to_rotation

    quat = task_cols[:, 3:7]
    norm = np.linalg.norm(quat, axis=1)
    bad = np.flatnonzero(np.abs(norm - 1.0) > 1e-6)
    if bad.size:
        raise UsageFailure(f"{where} {int(bad[0])}: the quaternion (qw, qx, qy, qz) must have unit norm, got |q| = {norm[bad[0]]:.6g}")
    R = quat_to_rotation(torch.as_tensor(quat, dtype=torch.float64))
    return pose_code(torch.as_tensor(task_cols[:, :3], dtype=torch.float64), R).numpy()


def read_targets(path: Path, r: int, arm=None):
    """(x (B, x_dim), z (B, r)) from a .npy or .csv file of rows: planar
    x1, x2; position x, y, z; pose x, y, z, qw, qx, qy, qz; then optionally
    z_1..z_r (default 0). Pose rows are converted to the network's code."""
    if not path.exists():
        raise UsageFailure(f"{path}: input file not found")
    if path.is_dir():
        raise UsageFailure(f"{path}: is a folder, expected a .npy or .csv file of targets")
    suffix = path.suffix.lower()
    if suffix == ".npy":
        try:
            data = np.load(path, allow_pickle=False)
        except Exception as e:  # noqa: BLE001 - any parse error is a bad file
            raise UsageFailure(f"{path}: cannot read targets ({e.__class__.__name__})") from None
        if data.dtype.kind not in "iuf":
            raise UsageFailure(f"{path}: targets must be numbers, got dtype {data.dtype}")
        data = np.asarray(data, dtype=np.float64)
    elif suffix in (".csv", ".txt"):
        data = _read_csv(path)
    else:
        raise UsageFailure(f"{path}: unsupported input type {suffix!r}; use .npy or .csv")
    if data.ndim == 1:
        data = data[None, :]
    k, names = row_layout(arm) if arm is not None else (2, "x1, x2")
    if data.ndim != 2 or data.shape[1] not in (k, k + r) or data.shape[0] == 0:
        raise UsageFailure(f"{path}: expected rows of {k} ({names}) or {k + r} ({names}, z_1..z_{r}) columns, got shape {data.shape}")
    bad = ~np.isfinite(data).all(1)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise UsageFailure(f"{path}: row {i} is not finite ({int(bad.sum())} bad rows): {data[i].tolist()}")
    x = data[:, :k]
    z = data[:, k:] if data.shape[1] > k else np.zeros((len(data), r))
    try:
        x = to_code(arm, x)
    except UsageFailure as e:
        raise UsageFailure(f"{path}: {e}") from None
    return x, z


def records(x: np.ndarray, z: np.ndarray, arrays: dict) -> list:
    """One JSON-able dict per target, in input order."""
    keys = ("position_error", "z_error", "residual", "status", "in_domain", "reachable", "iterations")
    out = []
    for i in range(len(x)):
        rec = {"index": i, "x": x[i].tolist(), "z": z[i].tolist(), "q": arrays["q"][i].tolist()}
        for k in keys:
            if k in arrays:
                v = arrays[k][i]
                rec[k if k not in ("position_error",) else "position_error_m"] = v.item() if hasattr(v, "item") else v
        out.append(rec)
    return out


def write_results(path: Path, x: np.ndarray, z: np.ndarray, arrays: dict, summary: dict) -> None:
    """Write the per-target results in the format the extension names."""
    from mnn_torch.io import atomic_write, json_text

    suffix = path.suffix.lower()
    index = np.arange(len(x))
    if suffix == ".npz":
        atomic_write(path, lambda f: np.savez(f, index=index, x=x, z=z, **arrays))
    elif suffix == ".json":
        doc = {"summary": summary, "results": records(x, z, arrays)}
        atomic_write(path, lambda f: f.write(json_text(doc, indent=1)), mode="w")
    elif suffix == ".csv":
        n, r = arrays["q"].shape[1], z.shape[1]
        cols = ["position_error", "z_error", "residual", "status", "in_domain", "reachable", "iterations"]
        cols = [c for c in cols if c in arrays]
        header = ["index", *[f"x{j + 1}" for j in range(x.shape[1])], *[f"z{j + 1}" for j in range(r)], *[f"q{j + 1}" for j in range(n)],
                  *["position_error_m" if c == "position_error" else c for c in cols]]

        def write(f):
            w = csv.writer(f, lineterminator="\n")
            w.writerow(header)
            for i in range(len(x)):
                vals = [arrays[c][i] for c in cols]
                w.writerow([i, *map(repr, x[i].tolist()), *map(repr, z[i].tolist()), *map(repr, arrays["q"][i].tolist()),
                            *[repr(v.item()) if isinstance(v, np.floating) else (str(v.item()).lower() if isinstance(v, np.bool_) else str(v)) for v in vals]])

        atomic_write(path, write, mode="w")
    else:  # checked before solving
        raise UsageFailure(f"--out {path}: must end in {' or '.join(OUT_SUFFIXES)}")
