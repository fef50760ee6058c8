"""Reading a config: YAML, ``--set`` overrides, the flat aliases of grouped keys, the typed sections.

No other module reads YAML or the command line. A mapping becomes a
:class:`~mnn_torch.config.sections.Config` in :func:`config_from_dict`: keys of
:data:`OLD_KEYS` read as their grouped keys, each section built from its
dataclass (every value converted to its field's type), then validated once
(:func:`mnn_torch.config.validate.validate`).
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import json
import math
import types
import typing
from pathlib import Path
from typing import Any, Union

import yaml

from ..io import input_file
from ..kinematics.urdf import PACKAGE_PREFIX, resolve_urdf
from .sections import Config
from .validate import ConfigError, validate

__all__ = ["OLD_KEYS", "move_old_keys", "build_section", "config_from_dict", "config_to_dict", "load_config",
           "load_config_dict", "apply_overrides", "content_hash"]

#: The flat aliases a config (a YAML file, a checkpoint's stored config, a ``--set``) may
#: hold, each with the key its value is read as: the optimizers'
#: settings and the task loss's weights grouped under train.goldstein, train.lbfgs,
#: train.adam and train.task_loss. Both spellings of one key in one config are an error.
OLD_KEYS: dict[str, str] = {
    "train.direction": "train.goldstein.direction",
    "train.eta_init": "train.goldstein.eta_init",
    "train.eta_min": "train.goldstein.eta_min",
    "train.eta_max": "train.goldstein.eta_max",
    "train.xi1": "train.goldstein.xi1",
    "train.xi2": "train.goldstein.xi2",
    "train.max_evals": "train.goldstein.max_evals",
    "train.history_size": "train.lbfgs.history_size",
    "train.lr": "train.adam.lr",
    "train.lr_schedule": "train.adam.lr_schedule",
    "train.lr_end": "train.adam.lr_end",
    "train.batch_points": "train.adam.batch_points",
    "train.epochs_per_iteration": "train.adam.epochs_per_iteration",
    "train.task_length": "train.task_loss.length",
    "train.task_null_weight": "train.task_loss.null_weight",
}
_OLD_NAME = {new: old for old, new in OLD_KEYS.items()}


def _holder(data: Any, dotted: str) -> Any:
    """The mapping in ``data`` that holds the key ``dotted`` (``train.lr``: ``data["train"]``
    when it has "lr"), or None."""
    *sections, name = dotted.split(".")
    node = data
    for part in sections:
        node = node.get(part) if isinstance(node, dict) else None
    return node if isinstance(node, dict) and name in node else None


def move_old_keys(data: Any) -> Any:
    """``data`` with the value of each :data:`OLD_KEYS` key it holds moved to the new key
    (a copy when any moves; ``data`` itself is left as it is). ConfigError naming both
    keys when both are given, or naming the new key's section when that is not a mapping."""
    if not isinstance(data, dict) or all(_holder(data, old) is None for old in OLD_KEYS):
        return data
    data = copy.deepcopy(data)
    for old, new in OLD_KEYS.items():
        holder = _holder(data, old)
        if holder is None:
            continue
        value = holder.pop(old.rpartition(".")[2])
        *sections, name = new.split(".")
        node = data
        for i, part in enumerate(sections):
            if node.get(part) is None:
                node[part] = {}
            node = node[part]
            if not isinstance(node, dict):
                raise ConfigError(f"{'.'.join(sections[: i + 1])}: expected a mapping of keys, got {node!r}")
        if name in node:
            raise ConfigError(f"{old}, {new}: one key under two names ({old} is read as {new}); give {new} only")
        node[name] = value
    return data


# ---------------------------------------------------------------- conversion
def _unwrap_optional(tp):
    origin = typing.get_origin(tp)
    if origin is Union or (hasattr(types, "UnionType") and origin is getattr(types, "UnionType")):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(args) > 1:  # e.g. Optional[Union[str, list[str]]]: the union of the rest
            return Union[tuple(args)], type(None) in typing.get_args(tp)
        return args[0], True
    return tp, False


def _convert_scalar(value: Any, tp, key: str):
    if tp is bool:
        if isinstance(value, bool):
            return value
        raise ConfigError(f"{key}: expected true or false, got {value!r}")
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            if isinstance(value, float) and value.is_integer():
                return int(value)
            raise ConfigError(f"{key}: expected an integer, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, str):
            # YAML 1.1 reads 1e-11 (no dot) as a string; accept numeric strings.
            try:
                value = float(value)
            except ValueError:
                raise ConfigError(f"{key}: expected a number, got {value!r}") from None
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{key}: expected a number, got {value!r}")
        try:
            f = float(value)
        except OverflowError:
            raise ConfigError(f"{key}: number too large, got {value!r}") from None
        if not math.isfinite(f):
            raise ConfigError(f"{key}: expected a finite number, got {value!r}")
        return f
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{key}: expected a string, got {value!r}")
        return value
    raise ConfigError(f"{key}: unsupported type {tp}")  # pragma: no cover


def build_section(cls, data: Any, prefix: str):
    """The dataclass ``cls`` from a mapping, each value converted to its
    field's type (``list[float]``, a nested dataclass, ``Optional[...]``);
    ConfigError naming ``prefix.key`` on an unknown key or a wrong type."""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"{prefix or 'config'}: expected a mapping of keys, got {data!r}")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    for k in data:
        if k not in names:
            where = f"{prefix}.{k}" if prefix else str(k)
            raise ConfigError(f"{where}: unknown key (valid keys: {', '.join(sorted(names))})")
    kwargs = {}
    for f in dataclasses.fields(cls):
        if f.name not in data:
            continue
        key = f"{prefix}.{f.name}" if prefix else f.name
        kwargs[f.name] = _value(hints[f.name], data[f.name], key)
    return cls(**kwargs)


def _value(tp, value: Any, key: str):
    tp, optional = _unwrap_optional(tp)
    if value is None:
        if optional:
            return None
        raise ConfigError(f"{key}: a value is required (got null)")
    if typing.get_origin(tp) is Union:  # the first member the value converts to
        for member in typing.get_args(tp):
            try:
                return _value(member, value, key)
            except ConfigError:
                pass
        raise ConfigError(f"{key}: expected a name or a list of names, got {value!r}")
    if dataclasses.is_dataclass(tp):
        return build_section(tp, value, key)
    if tp is dict:  # a section kept as given (Config.eval)
        if not isinstance(value, dict):
            raise ConfigError(f"{key}: expected a mapping of keys, got {value!r}")
        return copy.deepcopy(value)
    if typing.get_origin(tp) is list:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{key}: expected a list, got {value!r}")
        (elem,) = typing.get_args(tp)
        if dataclasses.is_dataclass(elem):
            return [build_section(elem, v, f"{key}[{i}]") for i, v in enumerate(value)]
        if typing.get_origin(elem) is list:
            return [_value(elem, v, f"{key}[{i}]") for i, v in enumerate(value)]
        return [_convert_scalar(v, elem, f"{key}[{i}]") for i, v in enumerate(value)]
    return _convert_scalar(value, tp, key)


def config_from_dict(data: Any) -> Config:
    """Build and validate a :class:`Config` from a plain mapping (the ``eval``
    section is kept as given: :func:`mnn_torch.paper.config.config_from_dict`
    validates it too). A key of :data:`OLD_KEYS` is read as its new key."""
    data = move_old_keys(data)
    cfg = build_section(Config, data, "")
    arm = data.get("arm") if isinstance(data, dict) else None
    if cfg.arm.urdf is not None:
        if isinstance(arm, dict) and arm.get("lengths") is not None:
            raise ConfigError("arm.lengths, arm.urdf: give one of them (lengths for a planar arm, urdf for a spatial one), not both")
        cfg.arm.lengths = None
    validate(cfg)
    return cfg


def config_to_dict(cfg: Config) -> dict:
    """The config as a plain mapping of its sections (the keys of :mod:`.sections`;
    :func:`config_from_dict` reads it back)."""
    return dataclasses.asdict(cfg)


def load_config(path: str | Path, overrides: list[str] | None = None) -> Config:
    """Read a YAML file, apply ``key=value`` overrides, validate."""
    return config_from_dict(load_config_dict(path, overrides))


def _resolve_urdf_in(data: dict, base_dir) -> None:
    """arm.urdf and arm.collision.scene made absolute against base_dir (package:// kept)."""
    arm = data.get("arm")
    if not isinstance(arm, dict):
        return
    for sec, key in ((arm, "urdf"), (arm.get("collision"), "scene")):
        if isinstance(sec, dict) and isinstance(sec.get(key), str) and sec[key] and not sec[key].startswith(PACKAGE_PREFIX):
            sec[key] = resolve_urdf(sec[key], base_dir)


def load_config_dict(path: str | Path, overrides: list[str] | None = None) -> dict:
    """The YAML file as a plain mapping with the overrides applied (not yet
    validated: :func:`config_from_dict` does that). ConfigError on a missing,
    unreadable or non-mapping file.

    A relative ``arm.urdf`` or ``arm.collision.scene`` in the file is made absolute
    against the file's folder; one given as an override, against the working directory.
    ``package://mnn_torch/...`` is kept as written (portable; resolved when
    the arm is built)."""
    p = input_file(path, "config", ConfigError, "a YAML config file")
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise ConfigError(f"{p}: cannot read config file ({e.__class__.__name__})") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        raise ConfigError(f"{p}: not valid YAML{where}") from None
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"{p}: expected a mapping of config keys at the top level")
    _resolve_urdf_in(data, p.resolve().parent)
    data = apply_overrides(data, overrides or [])
    _resolve_urdf_in(data, None)  # an override's relative path, against the working directory
    return data


def apply_overrides(data: dict, overrides: list[str]) -> dict:
    """Apply ``a.b.c=value`` strings (value parsed as YAML) to a nested mapping.

    A key of :data:`OLD_KEYS` sets its new key; either spelling replaces the
    value that ``data`` holds under the other."""
    data = copy.deepcopy(data)
    for item in overrides:
        if "=" not in item:
            raise ConfigError(f"--set {item!r}: expected key=value, e.g. --set train.max_iter=500")
        key, raw = item.split("=", 1)
        key = key.strip()
        if not key:
            raise ConfigError(f"--set {item!r}: empty key")
        try:
            val = yaml.safe_load(raw)
        except yaml.YAMLError:
            raise ConfigError(f"--set {key}: value {raw!r} is not valid YAML") from None
        key = OLD_KEYS.get(key, key)
        holder = _holder(data, _OLD_NAME[key]) if key in _OLD_NAME else None
        if holder is not None:  # the value this override replaces, under its older name
            del holder[_OLD_NAME[key].rpartition(".")[2]]
        node = data
        parts = key.split(".")
        for part in parts[:-1]:
            nxt = node.get(part)
            if nxt is None:
                nxt = {}
                node[part] = nxt
            if not isinstance(nxt, dict):
                raise ConfigError(f"--set {key}: {part} is not a section")
            node = nxt
        node[parts[-1]] = val
    return data


def content_hash(obj: Any) -> str:
    """Stable short hash of a JSON-able object (dataset cache key)."""
    blob = json.dumps(obj, sort_keys=True, default=str).encode()
    return hashlib.sha256(blob).hexdigest()[:16]
