"""Target files in and result files out, for `mnn solve --input FILE --out FILE`.

Input: ``.npy`` (a (B, k) or (B, k + r) float array) or ``.csv`` / ``.txt``
(comma-separated rows), k task columns then optionally z_1..z_r (default 0):
planar arms x1, x2; URDF position tasks x, y, z; pose tasks x, y, z, qw, qx,
qy, qz (a unit quaternion, w first), converted to the network's orientation
code (R[:, 0], R[:, 1]). A CSV header is a first row in
which no field is a number; any other field that is not a number is an error
naming its line and column, so no row is ever dropped: output row i answers
input row i (its ``index``).

Seeds (`mnn solve --input FILE --seeds FILE`): the same file types and reader,
one row of n joint values q_1..q_n per target row (row i the seed of target
row i), each finite and inside the joint limits; anything else is one error
naming the row (:func:`read_seeds`).

Output, by the extension of --out: ``.npz`` (arrays), ``.csv`` (one row per
target with a header) or ``.json`` (``{"summary": ..., "results": [...]}``),
written atomically. Every format carries displacement (|q - seed|, rad; from
the checkpoint's home without a seed) and max_joint_move (max_i |q_i - seed_i|),
with seeds the seed (csv: seed_1..seed_n), and for seeded solves route, steps
and restarts.
"""

from __future__ import annotations

import csv
import io
from pathlib import Path

import numpy as np

from mnn_cli.common import UsageFailure

__all__ = ["OUT_SUFFIXES", "RESULT_KEYS", "limit_violation", "read_seeds", "read_targets", "records", "row_layout",
           "solution_records", "to_code", "write_results"]

OUT_SUFFIXES = (".npz", ".csv", ".json")


def _number(text: str):
    try:
        return float(text)
    except ValueError:
        return None


def _read_csv(path: Path, what: str = "targets", expect: str = "x1, x2[, z...]") -> np.ndarray:
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise UsageFailure(f"{path}: cannot read {what} ({e.__class__.__name__})") from None
    rows = [(i + 1, [f.strip() for f in row]) for i, row in enumerate(csv.reader(io.StringIO(text))) if any(f.strip() for f in row)]
    if rows and all(_number(f) is None for f in rows[0][1]):
        rows = rows[1:]  # a header: no field of the first row is a number
    if not rows:
        raise UsageFailure(f"{path}: no {what} in the file (expected rows {expect})")
    width = len(rows[0][1])
    data = np.empty((len(rows), width))
    for r, (line, fields) in enumerate(rows):
        if len(fields) != width:
            raise UsageFailure(f"{path}: line {line} has {len(fields)} columns, the first data row has {width}")
        for c, f in enumerate(fields):
            v = _number(f)
            if v is None:
                raise UsageFailure(f"{path}: cannot read {what}: line {line}, column {c + 1}: {f!r} is not a number")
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


def _read_rows(path: Path, what: str = "targets", expect: str = "x1, x2[, z...]", file: str = "input") -> np.ndarray:
    """The float64 array of a .npy or .csv/.txt file (a 1-D array as one row), the one reader of
    --input and --seeds: ``what`` names the rows in the messages, ``expect`` the columns."""
    if not path.exists():
        raise UsageFailure(f"{path}: {file} file not found")
    if path.is_dir():
        raise UsageFailure(f"{path}: is a folder, expected a .npy or .csv file of {what}")
    suffix = path.suffix.lower()
    if suffix == ".npy":
        try:
            data = np.load(path, allow_pickle=False)
        except Exception as e:  # noqa: BLE001 - any parse error is a bad file
            raise UsageFailure(f"{path}: cannot read {what} ({e.__class__.__name__})") from None
        if data.dtype.kind not in "iuf":
            raise UsageFailure(f"{path}: {what} must be numbers, got dtype {data.dtype}")
        data = np.asarray(data, dtype=np.float64)
    elif suffix in (".csv", ".txt"):
        data = _read_csv(path, what, expect)
    else:
        raise UsageFailure(f"{path}: unsupported input type {suffix!r}; use .npy or .csv")
    return data[None, :] if data.ndim == 1 else data


def limit_violation(arm, seeds: np.ndarray):
    """The first row of seeds (B, n) outside the arm's joint limits, as (row, "qJ = v not in
    [lo, hi]") with J counted from 1 like the q1..qn columns; None when every row is inside."""
    import torch

    lo, hi = (t.numpy() for t in arm.joint_limits(torch.float64, "cpu"))
    out = (seeds < lo) | (seeds > hi)
    if not out.any():
        return None
    i = int(np.flatnonzero(out.any(1))[0])
    j = int(np.flatnonzero(out[i])[0])
    return i, f"q{j + 1} = {seeds[i, j]:.6g} not in [{lo[j]:.6g}, {hi[j]:.6g}]"


def read_seeds(path: Path, arm, count: int) -> np.ndarray:
    """(count, n) float64 seeds from a .npy or .csv file (the reader of :func:`read_targets`,
    header rule included): row i the joint posture q_1..q_n the arm starts target row i from.
    A wrong column or row count, a non-finite value or a seed outside the joint limits is a
    UsageFailure naming the row."""
    n = arm.n
    cols = f"q_1..q_{n}"
    data = _read_rows(path, "seeds", cols, "--seeds")
    if data.ndim != 2 or data.shape[0] == 0:
        raise UsageFailure(f"{path}: expected rows of {n} joint values ({cols}), got shape {data.shape}")
    if data.shape[1] != n:
        raise UsageFailure(f"{path}: seed row 0 has {data.shape[1]} values, this {n}-joint arm needs {n} ({cols})")
    if len(data) != count:
        which = f"target row {len(data)} has no seed" if len(data) < count else f"seed row {count} has no target"
        raise UsageFailure(f"{path}: {len(data)} seed rows for {count} targets ({which}); "
                           "row i of --seeds is the seed of target row i of --input")
    bad = ~np.isfinite(data).all(1)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise UsageFailure(f"{path}: seed row {i} is not finite ({int(bad.sum())} bad rows): {data[i].tolist()}")
    hit = limit_violation(arm, data)
    if hit is not None:
        raise UsageFailure(f"{path}: seed row {hit[0]} is outside the joint limits: {hit[1]}")
    return data


def read_targets(path: Path, r: int, arm=None):
    """(x (B, x_dim), z (B, r)) from a .npy or .csv file of rows: planar
    x1, x2; position x, y, z; pose x, y, z, qw, qx, qy, qz; then optionally
    z_1..z_r (default 0). Pose rows are converted to the network's code."""
    data = _read_rows(path)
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


#: Per-target result fields of every output format, in order (``position_error`` is written
#: ``position_error_m``); the seeded solves' route, steps and restarts and, for refined solves with
#: another criterion than the displacement, the optimum (minimum / not_minimum / undecided) and
#: whether the answer walked down from one that was no minimum (descended) come last where present,
#: then with collision checking the clearance (m) and the pair in contact ("" where free).
RESULT_KEYS = ("position_error", "z_error", "residual", "status", "in_domain", "reachable", "iterations",
               "displacement", "max_joint_move", "route", "steps", "restarts", "optimum", "descended", "clearance", "contact")


def _plain(v):
    """A numpy scalar as the JSON value it stands for."""
    return v.item() if hasattr(v, "item") else v


def solution_records(arrays: dict, i: int) -> list:
    """Target i's solutions (``solve(..., solutions=K)``) as JSON-able dicts {q, phi, optimum}, in order of phi."""
    return [{"q": arrays["solutions"][i, k].tolist(), "phi": float(arrays["solution_phi"][i, k]),
             "optimum": str(arrays["solution_optimum"][i, k])} for k in range(int(arrays["solution_count"][i]))]


def records(x: np.ndarray, z: np.ndarray, arrays: dict, seeded: bool = False) -> list:
    """One JSON-able dict per target, in input order; ``seed`` the row's seed where seeds were
    given (``seeded``), else None (displacement is then measured from the checkpoint's home);
    ``solutions`` where they were asked for."""
    out = []
    for i in range(len(x)):
        rec = {"index": i, "x": x[i].tolist(), "z": z[i].tolist(), "q": arrays["q"][i].tolist(),
               "seed": arrays["seed"][i].tolist() if seeded else None}
        for k in RESULT_KEYS:
            if k in arrays:
                rec[k if k != "position_error" else "position_error_m"] = _plain(arrays[k][i])
        if "solutions" in arrays:
            rec["solutions"] = solution_records(arrays, i)
        out.append(rec)
    return out


def _csv_value(v) -> str:
    if isinstance(v, np.floating):
        return repr(v.item())
    if isinstance(v, np.bool_):
        return str(v.item()).lower()
    return str(v)


def write_results(path: Path, x: np.ndarray, z: np.ndarray, arrays: dict, summary: dict, seeded: bool = False) -> None:
    """Write the per-target results in the format the extension names (``seeded``: the seeds
    were given, so the csv and json carry them; the npz carries every array)."""
    from mnn_torch.io import atomic_write, json_text

    suffix = path.suffix.lower()
    index = np.arange(len(x))
    if suffix == ".npz":
        atomic_write(path, lambda f: np.savez(f, index=index, x=x, z=z, **arrays))
    elif suffix == ".json":
        doc = {"summary": summary, "results": records(x, z, arrays, seeded)}
        atomic_write(path, lambda f: f.write(json_text(doc, indent=1)), mode="w")
    elif suffix == ".csv":
        n, r = arrays["q"].shape[1], z.shape[1]
        cols = [c for c in RESULT_KEYS if c in arrays]
        seed_cols = [f"seed_{j + 1}" for j in range(n)] if seeded else []
        K = arrays["solutions"].shape[1] if "solutions" in arrays else 0
        sol_cols = (["solution_count"] + [f"s{k + 1}_{c}" for k in range(K) for c in [*(f"q{j + 1}" for j in range(n)), "phi", "optimum"]]
                    if K else [])
        header = ["index", *[f"x{j + 1}" for j in range(x.shape[1])], *[f"z{j + 1}" for j in range(r)], *[f"q{j + 1}" for j in range(n)],
                  *seed_cols, *["position_error_m" if c == "position_error" else c for c in cols], *sol_cols]

        def solution_cells(i):  # (empty cells past the target's count)
            if not K:
                return []
            c = int(arrays["solution_count"][i])
            cells = [str(c)]
            for k in range(K):
                cells += ([*map(repr, arrays["solutions"][i, k].tolist()), repr(float(arrays["solution_phi"][i, k])),
                           str(arrays["solution_optimum"][i, k])] if k < c else [""] * (n + 2))
            return cells

        def write(f):
            w = csv.writer(f, lineterminator="\n")
            w.writerow(header)
            for i in range(len(x)):
                seed = list(map(repr, arrays["seed"][i].tolist())) if seeded else []
                w.writerow([i, *map(repr, x[i].tolist()), *map(repr, z[i].tolist()), *map(repr, arrays["q"][i].tolist()),
                            *seed, *[_csv_value(arrays[c][i]) for c in cols], *solution_cells(i)])

        atomic_write(path, write, mode="w")
    else:  # checked before solving
        raise UsageFailure(f"--out {path}: must end in {' or '.join(OUT_SUFFIXES)}")
