"""Typed configuration: YAML -> dataclasses -> validated once -> passed down.

No other module reads YAML or the command line. Every error is a
:class:`ConfigError` whose message names the key (``data.train_points``) and
what would fix it, so the CLI can print it as one line.

The package's modules: :mod:`.sections` (the dataclasses; each field's comment is
its documentation, docs/config.md), :mod:`.load` (YAML, ``--set`` overrides, the
older key names of :data:`OLD_KEYS`, the conversion to the dataclasses) and
:mod:`.validate` (the checks). Every public name is importable from here.
"""

from __future__ import annotations

from ..kinematics.urdf import resolve_urdf
from .load import (
    OLD_KEYS,
    apply_overrides,
    build_section,
    config_from_dict,
    config_to_dict,
    content_hash,
    load_config,
    load_config_dict,
    move_old_keys,
)
from .sections import (
    DIRECTIONS,
    AdamConfig,
    ArmConfig,
    CollisionConfig,
    Config,
    DataConfig,
    GoldsteinConfig,
    LbfgsConfig,
    ModelConfig,
    RegionConfig,
    StartsConfig,
    TaskLossConfig,
    TrainConfig,
)
from .validate import ConfigError, choice, need, region_radii, validate

__all__ = [
    "ConfigError",
    "CollisionConfig",
    "ArmConfig",
    "RegionConfig",
    "DataConfig",
    "StartsConfig",
    "ModelConfig",
    "GoldsteinConfig",
    "LbfgsConfig",
    "AdamConfig",
    "TaskLossConfig",
    "TrainConfig",
    "Config",
    "OLD_KEYS",
    "load_config",
    "load_config_dict",
    "config_from_dict",
    "config_to_dict",
    "apply_overrides",
    "build_section",
    "move_old_keys",
    "validate",
    "need",
    "choice",
    "content_hash",
    "region_radii",
    "resolve_urdf",
    "DIRECTIONS",
]
