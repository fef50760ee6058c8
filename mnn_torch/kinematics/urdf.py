"""URDF reading: a serial chain's float64 constants from the file (the spatial arms of
paper.md section 5).

URDF reading. The URDF is parsed with the standard library's
``xml.etree.ElementTree`` and every constant (origins, rpy, axes, limits) is
read as a Python float (float64). Reason: the torch-native reader
(pytorch_kinematics 0.10) builds its chain in float32 and ``.to(float64)``
keeps the float32-rounded constants (measured: 2e-8 m FK error on a 7-DOF
URDF), which breaks the 1e-12 cross-checks against pinocchio; the kinematic
subset of URDF needed here (links, revolute/continuous/fixed joints, origin,
axis, limit) is small enough to read directly and validate with one-line
errors. Prismatic, planar, floating and mimic joints are refused
(:class:`URDFError`); prismatic joints are left out on purpose (their
second-derivative terms differ and no target robot here needs them).

Model / functions split (as pinocchio's Model / Data): :func:`parse_urdf`
returns an immutable :class:`ChainModel` (float64 constants of the chain from
``base_link`` to ``tip_link``, fixed joints folded into the constant transform
before the next movable joint or into the tip transform); :class:`SerialChain`
holds one and evaluates batched torch functions over it, any dtype/device.
"""

from __future__ import annotations

import hashlib
import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import Optional, Sequence, cast

from .rotations import rpy_matrix

__all__ = ["PANDA_HOME", "PACKAGE_PREFIX", "URDFError", "ChainModel", "LinkCollision", "parse_urdf", "parse_collision",
           "panda_urdf_path", "resolve_urdf"]


_MOVABLE = ("revolute", "continuous")

_KNOWN_TYPES = ("revolute", "continuous", "fixed", "prismatic", "planar", "floating")

#: The published home posture of the Franka Panda (the Panda presets' home).
PANDA_HOME = (0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785)

PACKAGE_PREFIX = "package://mnn_torch/"

def resolve_urdf(value: str, base_dir: str | Path | None = None) -> str:
    """``arm.urdf`` as an absolute path: ``package://mnn_torch/...`` inside the
    installed package, a relative path against ``base_dir`` (the config
    file's folder; default the working directory)."""
    if value.startswith(PACKAGE_PREFIX):
        return str(Path(__file__).resolve().parents[1] / value[len(PACKAGE_PREFIX):])
    p = Path(value).expanduser()
    if not p.is_absolute():
        p = Path(base_dir if base_dir is not None else Path.cwd()) / p
    return str(p.resolve())

class URDFError(ValueError):
    """A URDF that cannot be turned into a redundant serial chain (one-line message)."""

def panda_urdf_path() -> Path:
    """Path of the Franka Panda URDF shipped with the package (base panda_link0, tip panda_link8)."""
    return Path(__file__).resolve().parents[1] / "robots" / "panda.urdf"

# ------------------------------------------------------------------- parsing
def _floats(text: Optional[str], count: int, what: str, default: Sequence[float]) -> tuple[float, ...]:
    if text is None:
        return tuple(float(v) for v in default)
    parts = text.split()
    if len(parts) != count:
        raise URDFError(f"{what}: expected {count} numbers, got {text!r}")
    try:
        vals = tuple(float(p) for p in parts)
    except ValueError:
        raise URDFError(f"{what}: not numbers: {text!r}") from None
    if not all(math.isfinite(v) for v in vals):
        raise URDFError(f"{what}: not finite: {text!r}")
    return vals

def _mat_mul(A, B):
    return [[sum(A[i][k] * B[k][j] for k in range(3)) for j in range(3)] for i in range(3)]

def _mat_vec(A, v):
    return [sum(A[i][k] * v[k] for k in range(3)) for i in range(3)]

def compose(T1, T2):
    """(R1, t1) o (R2, t2) = (R1 R2, t1 + R1 t2)."""
    R1, t1 = T1
    R2, t2 = T2
    Rt = _mat_vec(R1, t2)
    return _mat_mul(R1, R2), [t1[i] + Rt[i] for i in range(3)]

_IDENT = ([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], [0.0, 0.0, 0.0])

def _few(names: Sequence[str], k: int = 8) -> str:
    names = list(names)
    shown = ", ".join(names[:k])
    return shown + (f", ... ({len(names)} in all)" if len(names) > k else "")

@dataclass(frozen=True)
class ChainModel:
    """The constant, parsed chain from ``base_link`` to ``tip_link`` (float64 Python floats).

    For movable joint i (chain order): ``pre_rot[i]`` (3x3 row tuples) and
    ``pre_trans[i]`` map the previous moving frame (the base for i = 0) to the
    joint frame, ``axes[i]`` is the unit axis in the joint frame, ``lower[i]``
    / ``upper[i]`` the limits (+-inf for continuous joints). ``tip_rot`` /
    ``tip_trans``: last moving frame -> tip link frame.
    """

    urdf: str
    urdf_sha256: str
    robot_name: str
    base_link: str
    tip_link: str
    joint_names: tuple[str, ...]
    joint_types: tuple[str, ...]
    pre_rot: tuple
    pre_trans: tuple
    axes: tuple
    lower: tuple[float, ...]
    upper: tuple[float, ...]
    tip_rot: tuple
    tip_trans: tuple

    @property
    def n(self) -> int:
        return len(self.joint_names)

def parse_urdf(path: str | Path, tip_link: str, base_link: Optional[str] = None) -> ChainModel:
    """Read the chain base_link -> tip_link of a URDF file. Raises :class:`URDFError`."""
    path = Path(path)
    raw, root, _, _, path_joints, base_link = _read_chain(path, tip_link, base_link)
    chain = _fold_joints(path, path_joints)
    if not chain["names"]:
        raise URDFError(f"{path}: no movable (revolute or continuous) joint between {base_link!r} and {tip_link!r}")
    return ChainModel(
        urdf=str(path),
        urdf_sha256=hashlib.sha256(raw).hexdigest(),
        robot_name=root.get("name", ""),
        base_link=base_link,
        tip_link=tip_link,
        joint_names=tuple(chain["names"]),
        joint_types=tuple(chain["types"]),
        pre_rot=tuple(chain["pre_rot"]),
        pre_trans=tuple(chain["pre_trans"]),
        axes=tuple(chain["axes"]),
        lower=tuple(chain["lower"]),
        upper=tuple(chain["upper"]),
        tip_rot=tuple(tuple(r) for r in chain["tip"][0]),
        tip_trans=tuple(chain["tip"][1]),
    )

def _read_chain(path: Path, tip_link: str, base_link: Optional[str]):
    """(bytes, <robot> root, link names, child link -> joint above, the joints from the base to
    the tip, the base link) of a URDF file, every check of :func:`parse_urdf` made."""
    raw, root = _read_robot(path)
    links = _link_names(path, root)
    parent_joint = _parent_joints(path, root, set(links))
    _check_end_links(path, links, parent_joint, tip_link, base_link)
    path_joints, base_link = _joints_from_base(path, parent_joint, tip_link, base_link)
    return raw, root, links, parent_joint, path_joints, base_link


def _read_robot(path: Path) -> tuple[bytes, ET.Element]:
    """The file's bytes and its <robot> root element."""
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise URDFError(f"URDF file not found: {path}") from None
    except IsADirectoryError:
        raise URDFError(f"URDF path is a directory, not a file: {path}") from None
    except OSError as e:
        raise URDFError(f"cannot read URDF file {path}: {e.strerror or e}") from None
    try:
        root = ET.fromstring(raw)
    except ET.ParseError as e:
        raise URDFError(f"{path} is not valid XML: {e}") from None
    if root.tag != "robot":
        raise URDFError(f"{path} is not a URDF: the root element is <{root.tag}>, expected <robot>")
    return raw, root

def _link_names(path: Path, root: ET.Element) -> list[str]:
    """The <link> names in file order (each named once, at least one)."""
    links = []
    for el in root.findall("link"):
        name = el.get("name")
        if not name:
            raise URDFError(f"{path}: a <link> has no name")
        if name in links:
            raise URDFError(f"{path}: link {name!r} is defined twice")
        links.append(name)
    if not links:
        raise URDFError(f"{path}: the URDF has no <link>")
    return links

def _parent_joints(path: Path, root: ET.Element, link_set: set) -> dict[str, ET.Element]:
    """Child link -> the <joint> above it (every joint checked: unique, known type, links that exist, a tree)."""
    parent_joint: dict[str, ET.Element] = {}
    joint_names = set()
    for el in root.findall("joint"):
        jname = el.get("name") or "?"
        if jname in joint_names:
            raise URDFError(f"{path}: joint {jname!r} is defined twice")
        joint_names.add(jname)
        jtype = el.get("type")
        if jtype not in _KNOWN_TYPES:
            raise URDFError(f"{path}: joint {jname!r} has unknown type {jtype!r} (URDF types: {', '.join(_KNOWN_TYPES)})")
        par, chi = el.find("parent"), el.find("child")
        if par is None or chi is None or not par.get("link") or not chi.get("link"):
            raise URDFError(f"{path}: joint {jname!r} needs <parent link=...> and <child link=...>")
        for role, ln in (("parent", par.get("link")), ("child", chi.get("link"))):
            if ln not in link_set:
                raise URDFError(f"{path}: joint {jname!r} names {role} link {ln!r}, which is not a <link>")
        child = cast(str, chi.get("link"))  # checked non-empty above
        if child in parent_joint:
            other = parent_joint[child].get("name")
            raise URDFError(
                f"{path}: link {child!r} is the child of two joints ({other!r} and {jname!r}): "
                "a kinematic loop; a URDF must be a tree"
            )
        parent_joint[child] = el
    return parent_joint

def _check_end_links(path: Path, links: list, parent_joint: dict, tip_link: str, base_link: Optional[str]) -> None:
    """URDFError naming the end links (or all links) when tip_link or base_link is not a link."""
    link_set = set(links)
    if tip_link not in link_set:
        leaves = [ln for ln in links if ln not in {j.find("parent").get("link") for j in parent_joint.values()}]
        raise URDFError(f"{path}: unknown tip link {tip_link!r}; end links are: {_few(leaves)}; all links: {_few(links)}")
    if base_link is not None and base_link not in link_set:
        raise URDFError(f"{path}: unknown base link {base_link!r}; links are: {_few(links)}")

def _joints_from_base(path: Path, parent_joint: dict, tip_link: str, base_link: Optional[str]):
    """The joints from base_link (default: the root above the tip) down to tip_link, and the base link."""
    # Walk up from the tip to the base (or the root), detecting cycles.
    path_joints: list[ET.Element] = []
    seen = {tip_link}
    cur = tip_link
    while cur != base_link and cur in parent_joint:
        j = parent_joint[cur]
        path_joints.append(j)
        cur = j.find("parent").get("link")
        if cur in seen:
            raise URDFError(f"{path}: the joints above link {tip_link!r} form a loop through link {cur!r}; a URDF must be a tree")
        seen.add(cur)
    if base_link is None:
        base_link = cur
    elif cur != base_link:
        raise URDFError(f"{path}: tip link {tip_link!r} is not a descendant of base link {base_link!r} (its root is {cur!r})")
    path_joints.reverse()
    return path_joints, base_link

def _fold_joints(path: Path, path_joints: list) -> dict:
    """The movable joints' constants (lists names, types, pre_rot, pre_trans, axes, lower, upper), fixed
    joints folded into the next pre-transform; ``tip``: the (R, t) after the last movable joint."""
    chain: dict = {k: [] for k in ("names", "types", "pre_rot", "pre_trans", "axes", "lower", "upper")}
    acc = _IDENT
    for j in path_joints:
        jname, jtype = j.get("name"), j.get("type")
        _check_joint_kind(path, j, jname, jtype)
        acc = compose(acc, _origin(path, j, f"joint {jname!r}"))
        if jtype == "fixed":
            continue
        axis = _joint_axis(path, j, jname)
        lo, hi = _joint_range(path, j, jname, jtype)
        chain["names"].append(jname)
        chain["types"].append(jtype)
        chain["pre_rot"].append(tuple(tuple(r) for r in acc[0]))
        chain["pre_trans"].append(tuple(acc[1]))
        chain["axes"].append(axis)
        chain["lower"].append(lo)
        chain["upper"].append(hi)
        acc = _IDENT
    chain["tip"] = acc
    return chain

def _check_joint_kind(path: Path, j: ET.Element, jname: str, jtype: str) -> None:
    """URDFError for a joint on the chain that is not revolute, continuous or fixed, or is a mimic joint."""
    if jtype not in _MOVABLE + ("fixed",):
        raise URDFError(
            f"{path}: joint {jname!r} has type {jtype!r}; supported: revolute, continuous, fixed "
            "(prismatic joints are not implemented)"
        )
    if j.find("mimic") is not None:
        raise URDFError(f"{path}: joint {jname!r} is a mimic joint, which is not supported")

def _joint_axis(path: Path, j: ET.Element, jname: str) -> tuple[float, float, float]:
    """The joint's unit axis (default x)."""
    ax_el = j.find("axis")
    axis = _floats(ax_el.get("xyz") if ax_el is not None else None, 3, f"joint {jname!r} axis", (1, 0, 0))
    norm = math.sqrt(sum(a * a for a in axis))
    if norm < 1e-12:
        raise URDFError(f"{path}: joint {jname!r} has a zero axis {axis}")
    return cast("tuple[float, float, float]", tuple(a / norm for a in axis))  # _floats gave 3

def _joint_range(path: Path, j: ET.Element, jname: str, jtype: str) -> tuple[float, float]:
    """(lower, upper) of a revolute joint's <limit>; +-inf for a continuous joint."""
    if jtype != "revolute":
        return -math.inf, math.inf
    lim = j.find("limit")
    if lim is None:
        raise URDFError(f"{path}: revolute joint {jname!r} has no <limit> (use type='continuous' for an unlimited joint)")
    lo = _floats(lim.get("lower"), 1, f"joint {jname!r} limit lower", (0.0,))[0]
    hi = _floats(lim.get("upper"), 1, f"joint {jname!r} limit upper", (0.0,))[0]
    if not lo < hi:
        raise URDFError(f"{path}: revolute joint {jname!r} has an empty range lower={lo} >= upper={hi}")
    return lo, hi


# ------------------------------------------------------------ collision geometry
#: The <geometry> children read from a <collision> element.
GEOMETRIES = ("sphere", "cylinder", "capsule", "box", "mesh")


@dataclass(frozen=True)
class LinkCollision:
    """One <collision> element of a link rigidly attached to the chain.

    ``frame``: -1 for the base link's frame, else the index of the movable joint whose
    moving frame carries the link; ``rot`` / ``trans``: that frame -> the element's
    origin (the fixed joints between folded in). ``geometry``: the <geometry> child's tag
    (:data:`GEOMETRIES`); ``size``: sphere (r,), cylinder / capsule (r, length), box (sx, sy, sz),
    mesh (sx, sy, sz) scale with ``mesh`` the file's resolved path.
    """

    link: str
    frame: int
    rot: tuple
    trans: tuple
    geometry: str
    size: tuple
    mesh: Optional[str] = None


def parse_collision(path: str | Path, tip_link: str, base_link: Optional[str] = None) -> tuple[list, list, frozenset]:
    """The <collision> elements of the links rigidly attached to the chain base_link -> tip_link
    (the chain's links and every link hung below one of them by fixed joints, the tip's hand
    included). Returns (elements, skipped, adjacent): :class:`LinkCollision` in file order of
    links; the links below a joint off the chain that moves (a gripper's fingers), which are not
    read; the link pairs a joint joins (frozensets of two names)."""
    path = Path(path)
    _, root, links, parent_joint, path_joints, base_link = _read_chain(path, tip_link, base_link)
    place = {base_link: (-1, _IDENT)}
    k = 0
    for j in path_joints:
        parent, child = j.find("parent").get("link"), j.find("child").get("link")
        if j.get("type") == "fixed":
            place[child] = (place[parent][0], compose(place[parent][1], _origin(path, j, f"joint {j.get('name')!r}")))
        else:
            place[child] = (k, _IDENT)
            k += 1
    on_chain = {id(j) for j in path_joints}
    skipped = _hang_fixed(path, parent_joint, place, on_chain)
    by_link = {el.get("name"): el for el in root.findall("link")}
    out = []
    for name in links:
        if name in place:
            out.extend(_link_collisions(path, by_link[name], name, *place[name]))
    adjacent = frozenset(frozenset((j.find("parent").get("link"), child)) for child, j in parent_joint.items())
    return out, skipped, adjacent


def _origin(path: Path, el: ET.Element, what: str):
    """The (R, t) of an element's <origin> (identity where absent)."""
    org = el.find("origin")
    xyz = _floats(org.get("xyz") if org is not None else None, 3, f"{what} origin xyz", (0, 0, 0))
    rpy = _floats(org.get("rpy") if org is not None else None, 3, f"{what} origin rpy", (0, 0, 0))
    return rpy_matrix(*rpy), list(xyz)


def _hang_fixed(path: Path, parent_joint: dict, place: dict, on_chain: set) -> list:
    """Adds to ``place`` the links hung by fixed joints below placed links; returns the links
    below moving joints off the chain (not placed)."""
    children: dict = {}
    for child, j in parent_joint.items():
        children.setdefault(j.find("parent").get("link"), []).append((child, j))
    skipped, todo = [], list(place)
    while todo:
        link = todo.pop()
        for child, j in children.get(link, []):
            if id(j) in on_chain or child in place:
                continue
            if j.get("type") == "fixed":
                place[child] = (place[link][0], compose(place[link][1], _origin(path, j, f"joint {j.get('name')!r}")))
                todo.append(child)
            else:
                skipped.append(child)
    return sorted(skipped)


def _link_collisions(path: Path, el: ET.Element, name: str, frame: int, T) -> list:
    """The link's <collision> elements as :class:`LinkCollision` (URDFError naming the link)."""
    out = []
    for c in el.findall("collision"):
        what = f"link {name!r} <collision>"
        geo = c.find("geometry")
        shape = None if geo is None or len(geo) == 0 else geo[0]
        if shape is None or shape.tag not in GEOMETRIES:
            tag = None if shape is None else shape.tag
            raise URDFError(f"{path}: {what} needs a <geometry> with one of {', '.join(GEOMETRIES)}, got {tag!r}")
        R, t = compose(T, _origin(path, c, what))
        size, mesh = _geometry_size(path, shape, what)
        out.append(LinkCollision(name, frame, tuple(tuple(r) for r in R), tuple(t), shape.tag, size, mesh))
    return out


def _geometry_size(path: Path, shape: ET.Element, what: str) -> tuple[tuple, Optional[str]]:
    """A <geometry> child's sizes (positive and finite) and, for a mesh, its file."""
    tag = shape.tag
    if tag == "mesh":
        scale = _floats(shape.get("scale"), 3, f"{what} mesh scale", (1, 1, 1))
        name = shape.get("filename")
        if not name:
            raise URDFError(f"{path}: {what} <mesh> has no filename")
        return scale, _mesh_path(path, name)
    need = {"sphere": ("radius",), "box": ("size",)}.get(tag, ("radius", "length"))
    missing = [a for a in need if shape.get(a) is None]
    if missing:
        raise URDFError(f"{path}: {what} <{tag}> needs {' and '.join(missing)}")
    size = _floats(shape.get(need[0]), 3 if tag == "box" else 1, f"{what} {tag} {need[0]}", ())
    if tag in ("cylinder", "capsule"):
        size += _floats(shape.get("length"), 1, f"{what} {tag} length", ())
    if not (all(v > 0 for v in size[:3 if tag == "box" else 1]) and all(v >= 0 for v in size)):
        raise URDFError(f"{path}: {what} <{tag}> needs positive sizes, got {list(size)}")
    return size, None


def _mesh_path(path: Path, name: str) -> str:
    """A mesh filename as a path: ``package://PKG/rest`` found in a folder PKG beside or above
    the URDF, ``file://`` or a path relative to the URDF's folder."""
    if name.startswith("package://"):
        pkg, _, rest = name[len("package://"):].partition("/")
        for d in [path.resolve().parent, *path.resolve().parents]:
            if d.name == pkg and (d / rest).is_file():
                return str(d / rest)
            if (d / pkg / rest).is_file():
                return str(d / pkg / rest)
        return name
    if name.startswith("file://"):
        name = name[len("file://"):]
    p = Path(name)
    return str(p if p.is_absolute() else path.resolve().parent / p)
