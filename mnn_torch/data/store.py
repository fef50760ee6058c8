"""The dataset files (paper section 4, E1's training and test sets): :class:`Dataset`, saving and
loading ``train.npz`` / ``test.npz``, and the cache folder.

File format (``train.npz`` / ``test.npz``, loaded with ``allow_pickle=False``):

    inputs    (K, x_dim + r)   network inputs: task coordinates (planar x1, x2;
                               position x, y, z; pose x, y, z, R[:, 0], R[:, 1])
                               then z_1..z_r
    targets   (K, n) float64   joint solution q (rad)
    q0        (K, n) float64   reference posture of phi used for that point
    sequence  (K,)   int64     path id; points of a path are contiguous, in order
    meta      ()     str       JSON: arm, weights, q0 mode, region, seed,
                               solver tolerance, max residual, counts, ...
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch

from ..io import atomic_write, input_file

__all__ = ["FORMAT_VERSION", "DatasetError", "Dataset", "save_dataset", "load_dataset", "default_cache_dir"]


FORMAT_VERSION = 1


class DatasetError(ValueError):
    """A missing, corrupt or inconsistent dataset file."""


@dataclass
class Dataset:
    """One split. Arrays as in the module docstring; ``meta`` a dict."""

    inputs: np.ndarray
    targets: np.ndarray
    q0: np.ndarray
    sequence: np.ndarray
    meta: dict

    def __len__(self) -> int:
        return int(self.inputs.shape[0])

    def sequence_slices(self) -> list:
        """Index ranges of the contiguous sequences, in file order."""
        if len(self) == 0:
            return []
        cut = np.flatnonzero(np.diff(self.sequence) != 0) + 1
        bounds = np.concatenate([[0], cut, [len(self)]])
        return [slice(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:])]

    def padded(self, dtype=torch.float64, device="cpu", single_sequence: bool = False):
        """(u, y, mask): (B, T, n_in), (B, T, n_out), (B, T) with sequences padded at the end.

        ``single_sequence`` concatenates every sequence into one (B = 1): the
        layout used when the memory state is carried across sequences.
        """
        if len(self) == 0:
            raise DatasetError("the dataset has no points (every point was dropped?)")
        if single_sequence:
            sl = [slice(0, len(self))]
        else:
            sl = self.sequence_slices()
        T = max(s.stop - s.start for s in sl)
        B, n_in, n_out = len(sl), self.inputs.shape[1], self.targets.shape[1]
        u = np.zeros((B, T, n_in))
        y = np.zeros((B, T, n_out))
        mask = np.zeros((B, T))
        for b, s in enumerate(sl):
            k = s.stop - s.start
            u[b, :k] = self.inputs[s]
            y[b, :k] = self.targets[s]
            mask[b, :k] = 1.0
            # pad with the last point (finite values; masked out of the loss).
            u[b, k:] = self.inputs[s.stop - 1]
            y[b, k:] = self.targets[s.stop - 1]
        t = lambda a: torch.as_tensor(a, dtype=dtype, device=device)  # noqa: E731
        return t(u), t(y), t(mask)

    def unpad(self, values: torch.Tensor, single_sequence: bool = False) -> np.ndarray:
        """Inverse of :meth:`padded` for a (B, T, c) tensor: (K, c) in file order."""
        v = values.detach().cpu().numpy()
        if single_sequence:
            return v[0, : len(self)]
        return np.concatenate([v[b, : s.stop - s.start] for b, s in enumerate(self.sequence_slices())], 0)


def save_dataset(ds: Dataset, path: Path) -> None:
    """Atomic write of one split (temp file + rename)."""
    arrays: dict[str, Any] = dict(inputs=ds.inputs, targets=ds.targets, q0=ds.q0, sequence=ds.sequence, meta=np.array(json.dumps(ds.meta)))
    atomic_write(path, lambda f: np.savez(f, **arrays))


def load_dataset(path: Path) -> Dataset:
    """Load and check one split; raise DatasetError with one clear line.

    Any file that is not a dataset of this format gets the one message
    ``FILE: not a readable mnn-torch dataset (REASON)``, whatever numpy or
    zipfile raised; nothing in the file is unpickled.
    """
    path = input_file(path, "dataset", DatasetError, f"a dataset file (e.g. {Path(path)}/train.npz)")

    def bad(reason: str) -> DatasetError:
        return DatasetError(f"{path}: not a readable mnn-torch dataset ({reason})")

    arrays = _read_arrays(path, bad)
    meta = _read_meta(arrays, bad)
    n, n_in = _sizes(meta, bad)
    _check_arrays(arrays, n, n_in, bad)
    return Dataset(
        arrays["inputs"].astype(np.float64),
        arrays["targets"].astype(np.float64),
        arrays["q0"].astype(np.float64),
        arrays["sequence"].astype(np.int64),
        meta,
    )


def _read_arrays(path: Path, bad: Callable[[str], DatasetError]) -> dict:
    """The five arrays of the archive (nothing unpickled); ``bad(reason)`` for a file that is not one."""
    names = ("inputs", "targets", "q0", "sequence", "meta")
    try:
        loaded = np.load(path, allow_pickle=False)
    except Exception as e:  # noqa: BLE001 - numpy and zipfile raise many kinds on foreign files
        raise bad(f"not an .npz archive, or a corrupt one: {e.__class__.__name__}") from None
    if not isinstance(loaded, np.lib.npyio.NpzFile):
        raise bad("a numpy array file, not an .npz archive")
    try:
        with loaded as f:
            missing = [k for k in names if k not in f.files]
            if missing:
                raise bad(f"missing array {', '.join(missing)}")
            arrays = {k: f[k] for k in names}
    except DatasetError:
        raise
    except Exception as e:  # noqa: BLE001 - a damaged member, an object array (pickle refused), ...
        raise bad(f"corrupt archive member: {e.__class__.__name__}") from None
    return arrays


def _read_meta(arrays: dict, bad: Callable[[str], DatasetError]) -> dict:
    """The metadata dict of the 'meta' array, of this format version."""
    try:
        meta = json.loads(str(arrays["meta"])) if arrays["meta"].shape == () else None
    except (ValueError, RecursionError):
        meta = None
    if not isinstance(meta, dict):
        raise bad("corrupt metadata")
    if meta.get("format_version") != FORMAT_VERSION:
        raise bad(f"format version {meta.get('format_version')!r} is not supported, expected {FORMAT_VERSION}")
    return meta


def _sizes(meta: dict, bad: Callable[[str], DatasetError]) -> tuple[int, int]:
    """(n, n_in): the joints and the network inputs the metadata's arm implies, its home checked."""
    arm = meta.get("arm")
    if "x_dim" in meta:  # a spatial arm: sizes recorded in the metadata
        n, x_dim = meta.get("n"), meta.get("x_dim")
        if not isinstance(arm, dict) or not isinstance(n, int) or not isinstance(x_dim, int) or meta.get("task") not in ("position", "pose"):
            raise bad("corrupt metadata: arm")
        n_in = x_dim + n - (3 if meta["task"] == "position" else 6)
    else:
        lengths = arm.get("lengths") if isinstance(arm, dict) else None
        if not isinstance(lengths, list) or not lengths or not all(_is_number(v) for v in lengths):
            raise bad("corrupt metadata: arm")
        n = n_in = len(lengths)
    home = meta.get("home")
    if not isinstance(home, list) or len(home) != n or not all(_is_number(v) for v in home):
        raise bad("corrupt metadata: home")
    return n, n_in


def _check_arrays(arrays: dict, n: int, n_in: int, bad: Callable[[str], DatasetError]) -> None:
    """The arrays' dtypes, shapes (K points of n_in inputs, n joints) and finiteness."""
    inp, tgt, q0, seq = arrays["inputs"], arrays["targets"], arrays["q0"], arrays["sequence"]
    for k in ("inputs", "targets", "q0"):
        if arrays[k].dtype.kind not in "fi":
            raise bad(f"'{k}' must hold numbers, got dtype {arrays[k].dtype}")
    if seq.dtype.kind not in "iu":
        raise bad(f"'sequence' must hold integer path ids, got dtype {seq.dtype}")
    K = inp.shape[0] if inp.ndim >= 1 else -1
    ok = inp.ndim == 2 and inp.shape == (K, n_in) and tgt.shape == (K, n) and q0.shape == (K, n) and seq.shape == (K,)
    if not ok:
        raise bad("inconsistent array shapes")
    for k in ("inputs", "targets", "q0"):
        if not np.isfinite(arrays[k]).all():
            raise bad(f"non-finite values in '{k}'")


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def default_cache_dir() -> Path:
    env = os.environ.get("MNN_CACHE")
    if env:
        return Path(env)
    return Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "mnn-torch"
