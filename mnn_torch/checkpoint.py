"""Checkpoints: safe to load from anyone, atomic to write.

A checkpoint is one file written with ``torch.save`` whose payload holds only
tensors, numbers, strings, lists and dicts:

    format            "mnn-torch-checkpoint"
    version           FORMAT_VERSION
    info              JSON string: resolved config, model config, dataset meta,
                      iteration, SSE figures, stop reason, ...
    model             model state_dict (weights, memory coefficients, normalisation)
    optimizer         optimizer state_dict (or None)
    rng               torch CPU RNG state (uint8 tensor)

Loading uses ``torch.load(weights_only=True)``, whose restricted unpickler
refuses any global other than tensor types: a file carrying a pickle payload
(``__reduce__`` calling os.system, say) is rejected before anything runs.
Writing goes to a temporary file in the same folder, is fsynced, then renamed
over the target, so an interruption leaves the previous checkpoint intact.
"""

from __future__ import annotations

import json
import os
import pickle
import tempfile
import warnings
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any, Callable, Optional

import torch

__all__ = [
    "FORMAT", "FORMAT_VERSION", "CheckpointError", "Checkpoint", "save_checkpoint", "load_checkpoint", "load_model", "atomic_write",
]

FORMAT = "mnn-torch-checkpoint"
FORMAT_VERSION = 1


class CheckpointError(ValueError):
    """A missing, corrupt, unsafe or incompatible checkpoint file."""


@dataclass
class Checkpoint:
    info: dict
    model: dict
    optimizer: Optional[dict]
    rng: Optional[torch.Tensor]


def save_checkpoint(path: str | Path, ckpt: Checkpoint) -> Path:
    """Atomically write ``ckpt`` to ``path`` (temp file + fsync + rename)."""
    payload = {
        "format": FORMAT,
        "version": FORMAT_VERSION,
        "info": json.dumps(ckpt.info, sort_keys=True, default=_json_default),
        "model": {k: v.detach().cpu() for k, v in ckpt.model.items()},
        "optimizer": _to_cpu(ckpt.optimizer),
        "rng": ckpt.rng,
    }
    return atomic_write(path, lambda f: torch.save(payload, f))


def atomic_write(path: str | Path, write: Callable[[IO], None], mode: str = "wb") -> Path:
    """Write a file so that readers see the old or the new version, never a part.

    ``write(f)`` fills a temporary file ``.NAME.XXXX.tmp`` in the same folder,
    which is fsynced and renamed over ``path``; on any error (or interruption)
    the temporary file is removed and ``path`` is untouched. The file gets the
    permissions of the user's umask.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    umask = os.umask(0)
    os.umask(umask)
    try:
        os.chmod(tmp, 0o666 & ~umask)  # as open() would create it, not mkstemp's 0600
        with os.fdopen(fd, mode, **({} if "b" in mode else {"newline": "", "encoding": "utf-8"})) as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def load_checkpoint(path: str | Path, map_location: str | torch.device = "cpu") -> Checkpoint:
    """Load a checkpoint without executing code from it; CheckpointError on any problem."""
    path = Path(path)
    if not path.exists():
        raise CheckpointError(f"{path}: checkpoint file not found")
    if path.is_dir():
        raise CheckpointError(f"{path}: is a directory, expected a checkpoint file (e.g. {path}/best.ckpt)")
    try:
        with warnings.catch_warnings():
            # torch warns about foreign pickle protocols; the error below is
            # the one line a user should see.
            warnings.simplefilter("ignore")
            payload = torch.load(path, map_location=map_location, weights_only=True)
    except pickle.UnpicklingError as e:
        if "global" in str(e).lower():
            raise CheckpointError(
                f"{path}: refused: the file references Python objects other than tensors and plain data "
                "(possible code payload)"
            ) from None
        raise CheckpointError(f"{path}: not a readable checkpoint (not a torch checkpoint, or a corrupt file)") from None
    except (RuntimeError, EOFError, zipfile.BadZipFile, OSError, ValueError, KeyError, AttributeError, TypeError):
        raise CheckpointError(f"{path}: not a readable checkpoint (truncated or corrupt file)") from None
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not an mnn-torch checkpoint")
    version = payload.get("version")
    if type(version) is not int or version != FORMAT_VERSION:
        raise CheckpointError(
            f"{path}: checkpoint format version {version!r} is not supported (expected {FORMAT_VERSION})"
        )
    try:
        info = json.loads(payload["info"])
        model = payload["model"]
        if not isinstance(info, dict) or not isinstance(model, dict):
            raise TypeError
        if not all(isinstance(v, torch.Tensor) for v in model.values()):
            raise TypeError
    except (KeyError, TypeError, json.JSONDecodeError):
        raise CheckpointError(f"{path}: corrupt checkpoint contents") from None
    rng = payload.get("rng")
    if rng is not None and not isinstance(rng, torch.Tensor):
        raise CheckpointError(f"{path}: corrupt checkpoint contents (rng)")
    return Checkpoint(info=info, model=model, optimizer=payload.get("optimizer"), rng=rng)


def load_model(ckpt_path: str | Path, device: str = "cpu", dtype: str | None = None):
    """Rebuild the trained network from a checkpoint alone. Returns (model, info, cfg)."""
    from .config import config_from_dict
    from .model import DTYPES, build_model

    if dtype is not None and dtype not in DTYPES:
        raise ValueError(f"dtype must be one of {', '.join(DTYPES)}, got {dtype!r}")
    ck = load_checkpoint(ckpt_path, map_location=device)
    info = ck.info
    try:
        cfg = config_from_dict(info["config"])
        mc = dict(info["model_config"])
        dt = DTYPES[dtype] if dtype else next(iter(ck.model.values())).dtype
        # cast before loading: load_state_dict copies into the existing
        # (float32) parameters, which would round float64 weights.
        model = build_model(**mc).to(device=device, dtype=dt)
        model.load_state_dict(ck.model)
    except (KeyError, TypeError, ValueError, RuntimeError, StopIteration) as e:
        raise CheckpointError(f"{ckpt_path}: checkpoint does not describe a valid model ({e.__class__.__name__})") from None
    model.eval()
    return model, info, cfg


def _to_cpu(obj: Any) -> Any:
    if isinstance(obj, torch.Tensor):
        return obj.detach().cpu()
    if isinstance(obj, dict):
        return {k: _to_cpu(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return type(obj)(_to_cpu(v) for v in obj)
    return obj


def _json_default(o: Any):
    if isinstance(o, Path):
        return str(o)
    if isinstance(o, torch.Tensor):
        return o.tolist()
    if hasattr(o, "item"):
        return o.item()
    raise TypeError(f"not JSON-serialisable: {type(o).__name__}")
