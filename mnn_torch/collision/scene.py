"""Scenes: the obstacles around an arm, read from YAML in the arm's base frame.

URDF conventions: lengths in metres, ``xyz`` a position, ``rpy`` roll-pitch-yaw (rad,
fixed axes x, y, z), a capsule's axis its local z with ``length`` the segment between
the two half-sphere centres (a URDF cylinder's length)::

    obstacles:
      - box: {size: [1.2, 0.8, 0.05], xyz: [0.4, 0, -0.025]}
        name: table
      - sphere: {radius: 0.1, xyz: [0.5, 0.3, 0.4]}
      - capsule: {radius: 0.05, length: 0.6, xyz: [0.6, -0.3, 0.3], rpy: [0, 0, 0]}

A bad entry (unknown shape or key, a size that is not positive, a value that is not a
finite number) is a :class:`SceneError` naming the entry.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from ..kinematics.rotations import rpy_matrix

__all__ = ["SHAPES", "Obstacle", "Scene", "SceneError", "load_scene", "scene_from_dict"]

#: obstacle shapes and the size keys each takes
SHAPES = {"box": ("size",), "sphere": ("radius",), "capsule": ("radius", "length")}


class SceneError(ValueError):
    """A scene that cannot be read (one line naming the entry)."""


@dataclass(frozen=True)
class Obstacle:
    """One obstacle: ``shape`` (a key of :data:`SHAPES`), ``dims``: box half sides, sphere
    (r, 0, 0), capsule (r, length / 2, 0); ``rot`` (3, 3) and ``xyz`` (3,) its pose in the base frame."""

    name: str
    shape: str
    dims: tuple
    rot: tuple
    xyz: tuple


@dataclass(frozen=True)
class Scene:
    """The obstacles of a scene, and where they came from."""

    obstacles: tuple
    source: str = ""

    def __len__(self) -> int:
        return len(self.obstacles)


def load_scene(path: str | Path) -> Scene:
    """A scene from a YAML file (SceneError for a missing, unreadable or bad file)."""
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except FileNotFoundError:
        raise SceneError(f"scene file not found: {path}") from None
    except (OSError, UnicodeDecodeError) as e:
        raise SceneError(f"cannot read scene file {path}: {getattr(e, 'strerror', None) or e}") from None
    except yaml.YAMLError as e:
        raise SceneError(f"scene {path} is not valid YAML: {str(e).splitlines()[0]}") from None
    return scene_from_dict(data, str(path))


def scene_from_dict(data: Any, source: str = "scene") -> Scene:
    """A scene from its mapping ``{"obstacles": [...]}`` (SceneError naming the entry)."""
    if not isinstance(data, dict) or set(data) - {"obstacles"}:
        extra = sorted(set(data) - {"obstacles"}) if isinstance(data, dict) else None
        raise SceneError(f"{source}: a scene is a mapping with the one key 'obstacles'"
                         + (f"; unknown keys {extra}" if extra else f", got {type(data).__name__}"))
    entries = data.get("obstacles") or []
    if not isinstance(entries, list):
        raise SceneError(f"{source}: obstacles must be a list, got {type(entries).__name__}")
    return Scene(tuple(_obstacle(e, f"{source}: obstacles[{i}]", i) for i, e in enumerate(entries)), source)


def _obstacle(entry: Any, where: str, index: int) -> Obstacle:
    if not isinstance(entry, dict):
        raise SceneError(f"{where}: an obstacle is a mapping {{shape: {{...}}}}, got {entry!r}")
    shapes = [k for k in entry if k != "name"]
    if len(shapes) != 1 or shapes[0] not in SHAPES:
        raise SceneError(f"{where}: needs one shape key of {', '.join(SHAPES)}, got {shapes}")
    shape = shapes[0]
    spec = entry[shape]
    if not isinstance(spec, dict):
        raise SceneError(f"{where}: {shape} needs a mapping of {', '.join(SHAPES[shape])}, xyz, rpy")
    unknown = sorted(set(spec) - set(SHAPES[shape]) - {"xyz", "rpy"})
    if unknown:
        raise SceneError(f"{where}: unknown {shape} keys {unknown} (takes {', '.join(SHAPES[shape])}, xyz, rpy)")
    for key in SHAPES[shape]:
        if key not in spec:
            raise SceneError(f"{where}: {shape} needs {key}")
    xyz = _numbers(spec.get("xyz", [0, 0, 0]), 3, f"{where}: {shape}.xyz")
    rpy = _numbers(spec.get("rpy", [0, 0, 0]), 3, f"{where}: {shape}.rpy")
    if shape == "box":
        size = _numbers(spec["size"], 3, f"{where}: box.size")
        dims = tuple(0.5 * v for v in size)
    else:
        r = _numbers([spec["radius"]], 1, f"{where}: {shape}.radius")[0]
        half = 0.5 * _numbers([spec["length"]], 1, f"{where}: capsule.length")[0] if shape == "capsule" else 0.0
        if half < 0:
            raise SceneError(f"{where}: capsule.length must be >= 0, got {2 * half}")
        dims = (r, half, 0.0)
        size = (r,)
    if not all(v > 0 for v in size):
        raise SceneError(f"{where}: {shape} sizes must be positive, got {list(size)}")
    name = entry.get("name", f"{shape} {index}")
    if not isinstance(name, str) or not name:
        raise SceneError(f"{where}: name must be a non-empty string, got {name!r}")
    return Obstacle(name, shape, dims, tuple(map(tuple, rpy_matrix(*(float(v) for v in rpy)))), xyz)


def _numbers(value: Any, count: int, what: str) -> tuple:
    if not isinstance(value, (list, tuple)) or len(value) != count:
        raise SceneError(f"{what}: expected {count} numbers, got {value!r}")
    out = []
    for v in value:
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise SceneError(f"{what}: expected finite numbers, got {value!r}")
        out.append(float(v))
    return tuple(out)
