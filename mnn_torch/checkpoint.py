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
    starts            optional: the state_dict of a starts network (mnn_torch.runtime.starts), its
                      config and training under info["starts"]; absent in older files

Loading uses ``torch.load(weights_only=True)``, whose restricted unpickler
refuses any global other than tensor types: a file carrying a pickle payload
(``__reduce__`` calling os.system, say) is rejected before anything runs.
Writing goes through :func:`mnn_torch.io.atomic_write` (a temporary file in
the same folder, fsynced, renamed over the target), so an interruption leaves
the previous checkpoint intact.
"""

from __future__ import annotations

import json
import pickle
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Optional

import torch

from .io import atomic_write  # noqa: F401 - re-exported: old imports keep working
from .io import input_file

__all__ = [
    "FORMAT", "FORMAT_VERSION", "CheckpointError", "Checkpoint", "save_checkpoint", "load_checkpoint", "load_model",
    "not_readable", "atomic_write",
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
    starts: Optional[dict] = None


def save_checkpoint(path: str | Path, ckpt: Checkpoint) -> Path:
    """Atomically write ``ckpt`` to ``path`` (temp file + fsync + rename)."""
    payload = {
        "format": FORMAT,
        "version": FORMAT_VERSION,
        "info": json.dumps(ckpt.info, sort_keys=True, default=_json_default),
        "model": {k: v.detach().cpu() for k, v in ckpt.model.items()},
        "optimizer": _to_cpu(ckpt.optimizer),
        "rng": ckpt.rng,
        **({} if ckpt.starts is None else {"starts": {k: v.detach().cpu() for k, v in ckpt.starts.items()}}),
    }
    return atomic_write(path, lambda f: torch.save(payload, f))


def load_checkpoint(path: str | Path, map_location: str | torch.device = "cpu") -> Checkpoint:
    """Load a checkpoint without executing code from it; CheckpointError on any problem.

    Any file that is not a checkpoint of this format and version gets the one
    message ``FILE: not a readable mnn-torch checkpoint (REASON)``, whatever
    the unpickler raised (IndexError on a text file, EOFError, zip errors, ...).
    """
    path = input_file(path, "checkpoint", CheckpointError, f"a checkpoint file (e.g. {Path(path)}/best.ckpt)")
    try:
        with warnings.catch_warnings():
            # torch warns about foreign pickle protocols; the error below is
            # the one line a user should see.
            warnings.simplefilter("ignore")
            payload = torch.load(path, map_location=map_location, weights_only=True)
    except pickle.UnpicklingError as e:
        if "global" in str(e).lower():
            raise not_readable(
                path, "refused: the file references Python objects other than tensors and plain data, possible code payload"
            ) from None
        raise not_readable(path, "not a torch file, or a corrupt one") from None
    except Exception as e:  # noqa: BLE001 - torch's unpickler raises IndexError, EOFError, zip and runtime errors on junk
        raise not_readable(path, f"not a torch file, or a truncated or corrupt one: {e.__class__.__name__}") from None
    return _check_payload(path, payload)


def not_readable(path: str | Path, reason: str) -> CheckpointError:
    """The one error for a file that is not a usable checkpoint."""
    return CheckpointError(f"{path}: not a readable mnn-torch checkpoint ({reason})")


def _check_payload(path: Path, payload: Any) -> Checkpoint:
    """Every field of the format present with its type, or CheckpointError."""
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        held = type(payload).__name__ if not isinstance(payload, dict) else f"format {payload.get('format')!r}"
        raise not_readable(path, f"a torch file, but not an mnn-torch checkpoint: {held}")
    version = payload.get("version")
    if type(version) is not int or version != FORMAT_VERSION:
        raise not_readable(path, f"format version {version!r} is not supported, expected {FORMAT_VERSION}")
    missing = [k for k in ("info", "model", "optimizer", "rng") if k not in payload]
    if missing:
        raise not_readable(path, f"corrupt contents: missing {', '.join(missing)}")
    try:
        info = json.loads(payload["info"]) if isinstance(payload["info"], str) else None
    except (ValueError, RecursionError):
        info = None
    if not isinstance(info, dict):
        raise not_readable(path, "corrupt contents: info")
    model = payload["model"]
    if not isinstance(model, dict) or not model or not all(
        isinstance(k, str) and isinstance(v, torch.Tensor) for k, v in model.items()
    ):
        raise not_readable(path, "corrupt contents: model")
    optimizer = payload["optimizer"]
    if optimizer is not None and not isinstance(optimizer, dict):
        raise not_readable(path, "corrupt contents: optimizer")
    rng = payload["rng"]
    if rng is not None and not (isinstance(rng, torch.Tensor) and rng.dtype == torch.uint8):
        raise not_readable(path, "corrupt contents: rng")
    starts = payload.get("starts")
    if starts is not None and not (isinstance(starts, dict) and starts and isinstance(info.get("starts"), dict) and all(
            isinstance(k, str) and isinstance(v, torch.Tensor) for k, v in starts.items())):
        raise not_readable(path, "corrupt contents: starts")
    return Checkpoint(info=info, model=model, optimizer=optimizer, rng=rng, starts=starts)


def load_model(ckpt_path: str | Path, device: str = "cpu", dtype: str | None = None, with_starts: bool = False):
    """Rebuild the trained network from a checkpoint alone. Returns (model, info, cfg), and with
    ``with_starts`` the starts network's tensors (None where the file has none) fourth."""
    from .config import ConfigError, config_from_dict
    from .nn.model import DTYPES, model_from_spec

    if dtype is not None and dtype not in DTYPES:
        raise ValueError(f"dtype must be one of {', '.join(DTYPES)}, got {dtype!r}")
    ck = load_checkpoint(ckpt_path, map_location=device)
    info = ck.info
    try:
        cfg = config_from_dict(info["config"])
    except ConfigError as e:  # e.g. the URDF it names has moved: say so
        raise CheckpointError(f"{ckpt_path}: the checkpoint's config is not usable here: {e}") from None
    except (KeyError, TypeError, ValueError) as e:
        raise not_readable(ckpt_path, f"does not describe a valid model: {e.__class__.__name__}") from None
    _check_criterion_form(ckpt_path, cfg, info)
    try:
        mc = dict(info["model_config"])
        dt = DTYPES[dtype] if dtype else next(iter(ck.model.values())).dtype
        # cast before loading: load_state_dict copies into the existing
        # (float32) parameters, which would round float64 weights.
        model = model_from_spec(**mc).to(device=device, dtype=dt)
        model.load_state_dict(ck.model)
    except (KeyError, TypeError, ValueError, RuntimeError, StopIteration) as e:
        raise not_readable(ckpt_path, f"does not describe a valid model: {e.__class__.__name__}") from None
    model.eval()
    return (model, info, cfg, ck.starts) if with_starts else (model, info, cfg)


def _check_criterion_form(path, cfg, info: dict) -> None:
    """CheckpointError where the network was trained for another joint_limits criterion than this
    version's (its training set's arm record holds the soft minimum's p; a record without p is of a
    joint_limits phi other than the soft minimum): its answers would resolve the redundancy by another phi."""
    from .kinematics.criteria import criterion_record

    want = criterion_record(cfg.arm.criterion).get("joint_limits_power")
    if want is None:
        return
    train = info.get("dataset", {}).get("train") if isinstance(info.get("dataset"), dict) else None
    have = (train.get("arm") or {}).get("joint_limits_power") if isinstance(train, dict) else None
    if have != want:
        was = "a joint_limits phi without the soft minimum's p" if have is None else f"the soft minimum with p = {have}"
        raise CheckpointError(f"{path}: trained with another joint_limits criterion ({was}; this version's "
                              f"is the soft minimum with p = {want:g}): retrain it")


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
