"""Bounding capsules fitted to collision meshes, written as URDF <collision> elements.

A capsule (the points within a radius of a segment p0-p1) is the cheapest solid to test for
distance and overlap, so a link's collision geometry is a capsule (or two) covering the link's
published collision mesh. :func:`read_mesh_points` reads STL (binary, ASCII), OBJ and COLLADA
vertices. :func:`fit_capsule` gives a covering capsule of near-minimal volume: the axis line
(2 angles, 2 offsets) is optimised by Nelder-Mead from each principal axis; on a fixed line
the segment ends are exact for a given radius, the radius comes from a 1-D search (a grid
zoomed onto its best point). No random numbers; a capsule is convex, so it covers the points'
convex hull. :func:`fit_capsules` splits a link in two where one capsule is loose, and
:func:`capsule_collision_xml` writes the URDF <cylinder> mnn-torch reads as that capsule.

``python -m mnn_torch.kinematics.capsule_fit MESH[@x,y,z[,roll,pitch,yaw]] ... [--k 2]`` fits
the meshes (each placed by its optional transform) and prints the capsules and the XML.
"""

from __future__ import annotations

import argparse
import math
import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from decimal import ROUND_CEILING, Context
from pathlib import Path
from typing import Sequence, Union

import numpy as np
from scipy.optimize import minimize
from scipy.spatial import ConvexHull, QhullError

from .rotations import rpy_matrix

__all__ = ["Capsule", "read_mesh_points", "fit_capsule", "fit_capsules", "capsule_collision_xml"]


# ------------------------------------------------------------------ the capsule
@dataclass(frozen=True)
class Capsule:
    """The points within ``radius`` of the segment ``p0``-``p1`` (a sphere when p0 == p1)."""

    p0: tuple
    p1: tuple
    radius: float

    @property
    def length(self) -> float:
        return float(np.linalg.norm(np.subtract(self.p1, self.p0)))

    @property
    def volume(self) -> float:
        r = self.radius
        return math.pi * r * r * self.length + 4.0 / 3.0 * math.pi * r ** 3

    def distance(self, points) -> np.ndarray:
        """Each point's distance to the segment p0-p1 (inside the capsule where <= radius)."""
        return _segment_distance(np.asarray(points, dtype=float).reshape(-1, 3), np.asarray(self.p0), np.asarray(self.p1))


def _segment_distance(P: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ab = b - a
    den = float(ab @ ab)
    s = np.zeros(len(P)) if den == 0.0 else np.clip((P - a) @ ab / den, 0.0, 1.0)
    return np.linalg.norm(P - a - s[:, None] * ab, axis=1)


# ------------------------------------------------------------------ mesh files
def read_mesh_points(path: Union[str, Path], scale: Sequence[float] = (1.0, 1.0, 1.0)) -> np.ndarray:
    """The vertices (N, 3) of a mesh file, multiplied by ``scale`` per axis (URDF <mesh scale>).

    STL (binary or ASCII) gives every triangle's corners (repeated where triangles share them);
    OBJ its ``v`` lines; COLLADA (.dae) the POSITION sources of the geometries, placed by the
    <node> transforms that instance them (matrix, translate, rotate, scale) and converted to
    metres by <asset><unit meter>. A file that cannot be read raises ValueError naming it.
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as e:
        raise ValueError(f"{path}: cannot read the mesh file ({e.strerror or e})") from None
    ext = path.suffix.lower()
    readers = {".stl": _read_stl_points, ".obj": _read_obj, ".dae": _read_dae}
    if ext not in readers:
        raise ValueError(f"{path}: unsupported mesh format {ext or '(no extension)'!r} (STL, OBJ or COLLADA .dae)")
    try:
        pts = readers[ext](data)
    except ValueError as e:
        raise ValueError(f"{path}: {e}") from None
    except (ET.ParseError, KeyError, IndexError, TypeError, AttributeError) as e:
        raise ValueError(f"{path}: not a readable {ext[1:].upper()} mesh ({type(e).__name__}: {e})") from None
    if pts.size == 0:
        raise ValueError(f"{path}: the mesh has no vertices")
    if not np.all(np.isfinite(pts)):
        raise ValueError(f"{path}: the mesh has non-finite vertex coordinates")
    return pts * np.asarray(scale, dtype=float).reshape(1, 3)


def _stl_triangles(data: bytes) -> np.ndarray:
    """The triangles (T, 3, 3) of a binary or ASCII STL file's bytes."""
    if len(data) >= 84:
        n = int(np.frombuffer(data[80:84], dtype="<u4")[0])
        binary = len(data) == 84 + 50 * n or (not data.lstrip().startswith(b"solid") and len(data) >= 84 + 50 * n)
        if binary:
            rec = np.dtype([("normal", "<f4", (3,)), ("v", "<f4", (3, 3)), ("attr", "<u2")])
            return np.frombuffer(data, dtype=rec, count=n, offset=84)["v"].astype(float)
    if not data.lstrip().startswith(b"solid"):
        raise ValueError("not an STL mesh (neither binary, whose size is 84 + 50 * triangles, nor ASCII 'solid')")
    nums = re.findall(rb"vertex\s+(\S+)\s+(\S+)\s+(\S+)", data)
    if not nums or len(nums) % 3:
        raise ValueError(f"ASCII STL with {len(nums)} 'vertex' lines (want a positive multiple of 3)")
    try:
        return np.array(nums, dtype=float).reshape(-1, 3, 3)
    except ValueError:
        raise ValueError("ASCII STL with a 'vertex' line that is not three numbers") from None


def _read_stl_points(data: bytes) -> np.ndarray:
    return _stl_triangles(data).reshape(-1, 3)


def _read_obj(data: bytes) -> np.ndarray:
    rows = []
    for k, line in enumerate(data.decode("utf-8", errors="replace").splitlines(), 1):
        parts = line.split()
        if parts and parts[0] == "v":
            try:
                rows.append([float(x) for x in parts[1:4]])
            except ValueError:
                raise ValueError(f"OBJ line {k}: 'v' needs three numbers, got {line.strip()!r}") from None
            if len(rows[-1]) != 3:
                raise ValueError(f"OBJ line {k}: 'v' needs three numbers, got {line.strip()!r}")
    return np.array(rows, dtype=float).reshape(-1, 3)


def _dae_local(node: ET.Element) -> np.ndarray:
    """A COLLADA <node>'s own transform: its transform children composed in order."""
    T = np.eye(4)
    for el in node:
        vals = np.array((el.text or "").split(), dtype=float) if el.tag in ("matrix", "translate", "rotate", "scale") else None
        if vals is None:
            continue
        M = np.eye(4)
        if el.tag == "matrix":
            M = vals.reshape(4, 4)
        elif el.tag == "translate":
            M[:3, 3] = vals[:3]
        elif el.tag == "scale":
            M[:3, :3] = np.diag(vals[:3])
        else:
            M[:3, :3] = _axis_angle(vals[:3], math.radians(vals[3]))
        T = T @ M
    return T


def _axis_angle(axis, angle: float) -> np.ndarray:
    k = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K


def _read_dae(data: bytes) -> np.ndarray:
    root = ET.fromstring(data)
    for el in root.iter():
        if isinstance(el.tag, str) and "}" in el.tag:
            el.tag = el.tag.split("}", 1)[1]
    unit = root.find("asset/unit")
    meter = float(unit.get("meter", "1")) if unit is not None else 1.0
    geoms = {g.get("id"): g for g in root.iter("geometry")}
    if not geoms:
        raise ValueError("COLLADA file with no <geometry>")

    def positions(g: ET.Element) -> np.ndarray:
        mesh = g.find("mesh")
        if mesh is None:
            return np.zeros((0, 3))
        sources = {s.get("id"): s for s in mesh.findall("source")}
        inp = [i for i in mesh.find("vertices").findall("input") if i.get("semantic") == "POSITION"][0]  # type: ignore[union-attr]  # a missing element: AttributeError, reported by read_mesh_points
        src = sources[inp.get("source").lstrip("#")]  # type: ignore[union-attr]  # a missing element: AttributeError, reported by read_mesh_points
        vals = np.array(src.find("float_array").text.split(), dtype=float)  # type: ignore[union-attr]  # a missing element: AttributeError, reported by read_mesh_points
        acc = src.find("technique_common/accessor")
        stride = int(acc.get("stride", "3")) if acc is not None else 3
        return vals.reshape(-1, stride)[:, :3]

    parts = []

    def walk(node: ET.Element, T: np.ndarray) -> None:
        T = T @ _dae_local(node)
        for ig in node.findall("instance_geometry"):
            P = positions(geoms[ig.get("url").lstrip("#")])  # type: ignore[union-attr]  # a missing element: AttributeError, reported by read_mesh_points
            parts.append(P @ T[:3, :3].T + T[:3, 3])
        for child in node.findall("node"):
            walk(child, T)

    for scene in root.iter("visual_scene"):
        for node in scene.findall("node"):
            walk(node, np.eye(4))
    if not parts:  # no scene instancing the geometries: take them as they are
        parts = [positions(g) for g in geoms.values()]
    return np.concatenate(parts, axis=0) * meter


# ------------------------------------------------------------------ fitting
def _principal_frame(P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Centroid and principal axes (rows, largest spread first, each signed so that its
    largest-magnitude component is positive, so the frame does not hang on the eigensolver)."""
    m = P.mean(axis=0)
    w, V = np.linalg.eigh(np.cov((P - m).T, bias=True) if len(P) > 1 else np.zeros((3, 3)))
    E = V[:, ::-1].T.copy()
    for i in range(3):
        if E[i, np.argmax(np.abs(E[i]))] < 0:
            E[i] = -E[i]
    if np.linalg.det(E) < 0:
        E[2] = -E[2]
    return m, E


def _hull(P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The convex hull's vertices and its edges (index pairs into them); all the points and no
    edges where the points span no volume."""
    try:
        h = ConvexHull(P)
    except (QhullError, ValueError):
        return np.unique(P, axis=0), np.zeros((0, 2), dtype=int)
    idx = np.sort(h.vertices)
    remap = -np.ones(len(P), dtype=int)
    remap[idx] = np.arange(len(idx))
    s = remap[h.simplices]
    e = np.concatenate([s[:, [0, 1]], s[:, [1, 2]], s[:, [0, 2]]])
    return P[idx], np.unique(np.sort(e, axis=1), axis=0)


def _volume(r, a, b):
    return np.pi * r * r * np.maximum(b - a, 0.0) + 4.0 / 3.0 * np.pi * r ** 3


def _ends(t: np.ndarray, d2: np.ndarray, r: np.ndarray):
    """For radii r (m,), the tightest segment [a, b] on the line (exact): point i is covered
    iff t_i in [a - h_i, b + h_i] with h_i = sqrt(r^2 - d2_i)."""
    h = np.sqrt(np.maximum(r[:, None] ** 2 - d2[None, :], 0.0))
    return np.min(t + h, axis=1), np.max(t - h, axis=1)


_GRID, _ZOOMS = 24, 3


def _line_fit(t: np.ndarray, d2: np.ndarray) -> tuple[float, float, float, float]:
    """The least-volume capsule on a fixed line: (volume, r, a, b), a > b meaning a sphere.
    The radius is searched on [r_min, r_sphere] (r_min: farthest point from the line; at
    r_sphere a sphere centred on the line covers all, so the volume only grows beyond it) by
    a 1-D search: a grid of radii, zoomed ``_ZOOMS`` times onto the best point's neighbours
    (a bracket of 2 / 23 of the previous one each time, vectorised over the grid)."""
    r_lo = math.sqrt(float(d2.max()))
    half = 0.5 * float(t.max() - t.min())
    r_hi = math.sqrt(half * half + r_lo * r_lo)
    best = None
    lo, hi = r_lo, r_hi
    for _ in range(_ZOOMS + 1):
        rs = np.linspace(lo, hi, _GRID)
        a, b = _ends(t, d2, rs)
        v = _volume(rs, a, b)
        k = int(np.argmin(v))
        if best is None or v[k] < best[0]:
            best = (float(v[k]), float(rs[k]), float(a[k]), float(b[k]))
        lo, hi = rs[max(k - 1, 0)], rs[min(k + 1, _GRID - 1)]
        if hi - lo <= 1e-15 * r_hi:
            break
    assert best is not None  # the loop runs at least once and sets it
    return best


def _line(x: np.ndarray, E: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The line of parameters x = (alpha, beta, o2, o3) in the frame E (rows): direction
    cos(a)cos(b) e1 + sin(a)cos(b) e2 + sin(b) e3 through o2 e2 + o3 e3."""
    al, be, o2, o3 = x
    u = math.cos(al) * math.cos(be) * E[0] + math.sin(al) * math.cos(be) * E[1] + math.sin(be) * E[2]
    return o2 * E[1] + o3 * E[2], u


def _line_volume(P: np.ndarray, c: np.ndarray, u: np.ndarray):
    Q = P - c
    t = Q @ u
    d2 = np.maximum(np.einsum("ij,ij->i", Q, Q) - t * t, 0.0)
    return _line_fit(t, d2)


def _capsule_on_line(P: np.ndarray, c: np.ndarray, u: np.ndarray, m: np.ndarray, s: float) -> Capsule:
    """The capsule of the least-volume fit on the line (c, u) of the normalised points P, in
    the original units (centre m, scale s), its radius the exact farthest point distance."""
    _, _, a, b = _line_volume(P, c, u)
    if b <= a:
        a = b = 0.5 * (a + b)
    p0, p1 = m + s * (c + a * u), m + s * (c + b * u)
    r = float(_segment_distance(m + s * P, p0, p1).max())
    return Capsule(tuple(float(v) for v in p0), tuple(float(v) for v in p1), r)


def _normalise(points) -> tuple[np.ndarray, np.ndarray, float, np.ndarray]:
    X = np.asarray(points, dtype=float).reshape(-1, 3)
    if len(X) == 0 or not np.all(np.isfinite(X)):
        raise ValueError("fit_capsule needs at least one point, all finite")
    m, E = _principal_frame(X)
    s = float(np.max(np.linalg.norm(X - m, axis=1)))
    return X, m, (s if s > 0 else 1.0), E


def _nelder_mead(V: np.ndarray, Ek: np.ndarray, x0: np.ndarray, step: float) -> tuple[float, np.ndarray]:
    """Nelder-Mead over the line parameters from x0 (initial simplex of edge ``step``): the
    best (volume, x), x0 included."""
    def f(x: np.ndarray) -> float:
        return _line_volume(V, *_line(x, Ek))[0]

    f0 = f(x0)
    res = minimize(f, x0, method="Nelder-Mead",
                   options={"initial_simplex": np.vstack([x0, x0 + step * np.eye(4)]), "xatol": 1e-7, "fatol": 1e-10,
                            "maxiter": 4000, "maxfev": 8000})
    return (float(res.fun), res.x) if res.fun < f0 else (f0, x0)


def fit_capsule(points) -> Capsule:
    """A capsule covering every point (and so their convex hull), of near-minimal volume.

    Works on the convex hull's vertices, centred on the points' centroid and scaled to unit
    size. From each of the three principal axes (through the centroid) the axis line's two
    angles and two offsets are optimised by Nelder-Mead on the volume of the tightest capsule on
    that line (:func:`_line_fit`); the best of the three is restarted once from its result.
    The radius is then the exact largest point distance to the segment. Deterministic.
    """
    X, m, s, E = _normalise(points)
    V, _ = _hull((X - m) / s)
    if len(V) == 1 or float(np.max(np.linalg.norm(V - V[0], axis=1))) == 0.0:
        return Capsule(tuple(float(v) for v in X[0]), tuple(float(v) for v in X[0]), float(np.max(np.linalg.norm(X - X[0], axis=1))))
    runs = []
    for k in range(3):
        Ek = E[[k, (k + 1) % 3, (k + 2) % 3]]
        runs.append(_nelder_mead(V, Ek, np.zeros(4), 0.2) + (Ek,))
    fx, x, Ek = min(runs, key=lambda run: run[0])
    fx2, x2 = _nelder_mead(V, Ek, x, 0.02)
    best = (fx, Ek, x) if fx <= fx2 else (fx2, Ek, x2)
    cap = _capsule_on_line(V, *_line(best[2], best[1]), m, s)
    r = float(cap.distance(X).max())  # exact over every input point, not only the hull's
    return Capsule(cap.p0, cap.p1, max(r, cap.radius))


def _split_sides(V: np.ndarray, edges: np.ndarray, t: np.ndarray, cut: float) -> tuple[np.ndarray, np.ndarray]:
    """The hull vertices on each side of the plane t = cut, each with the points where hull
    edges cross the plane: their hulls are the convex hull clipped to each side."""
    ti, tj = t[edges[:, 0]], t[edges[:, 1]]
    cross = (ti - cut) * (tj - cut) < 0
    e = edges[cross]
    w = ((cut - t[e[:, 0]]) / (t[e[:, 1]] - t[e[:, 0]]))[:, None]
    X = V[e[:, 0]] + w * (V[e[:, 1]] - V[e[:, 0]])
    return np.vstack([V[t <= cut], X]), np.vstack([V[t >= cut], X])


def _quick_volume(P: np.ndarray, maxfev: int = 100) -> float:
    """A fast screening fit: Nelder-Mead from the principal axis only, stopped after ``maxfev``
    volumes (a volume within about 1% of :func:`fit_capsule`'s)."""
    if len(P) < 2:
        return 0.0
    m, E = _principal_frame(P)
    s = float(np.max(np.linalg.norm(P - m, axis=1)))
    if s == 0.0:
        return 0.0
    Q = (P - m) / s

    def f(x: np.ndarray) -> float:
        return _line_volume(Q, *_line(x, E))[0]

    res = minimize(f, np.zeros(4), method="Nelder-Mead",
                   options={"initial_simplex": np.vstack([np.zeros(4), 0.2 * np.eye(4)]), "maxfev": maxfev})
    return min(float(res.fun), f(np.zeros(4))) * s ** 3


def fit_capsules(points, k: int = 1, grid: int = 24, refine: int = 3) -> list[Capsule]:
    """``k`` capsules (1 or 2) that together cover the points' convex hull.

    k = 2 splits along the principal axis by a plane: each capsule covers the hull clipped to
    its side (the hull vertices there and the points where hull edges cross the plane). The
    plane is searched on ``grid`` evenly spaced cuts: each cut is scored by the sum of the two
    sides' volumes from a short screening fit, and the ``refine`` best cuts by the sum of the
    two :func:`fit_capsule` volumes; the least sum wins (the sum counts any overlap twice).
    """
    if k == 1:
        return [fit_capsule(points)]
    if k != 2:
        raise ValueError(f"fit_capsules: k must be 1 or 2, got {k}")
    if grid < 1 or refine < 1:
        raise ValueError(f"fit_capsules: grid and refine must be at least 1, got {grid} and {refine}")
    X, m, s, E = _normalise(points)
    V, edges = _hull((X - m) / s)
    t = V @ E[0]
    lo, hi = float(t.min()), float(t.max())
    if hi - lo == 0.0:
        return [fit_capsule(points)] * 2
    cuts = lo + (hi - lo) * np.arange(1, grid + 1) / (grid + 1)
    sides = [_split_sides(V, edges, t, c) for c in cuts]
    quick = [_quick_volume(a) + _quick_volume(b) for a, b in sides]
    best = None
    for j in sorted(range(grid), key=lambda j: (quick[j], j))[:refine]:
        caps = [fit_capsule(m + s * side) for side in sides[j]]
        total = sum(c.volume for c in caps)
        if best is None or total < best[0]:
            best = (total, caps)
    assert best is not None  # grid, refine >= 1: at least one cut was fitted
    caps = best[1]
    # the hull is qhull's, exact up to rounding: widen a capsule to cover any point left out
    D = np.stack([c.distance(X) - c.radius for c in caps])
    out = D.min(axis=0) > 0
    for i in range(2):
        mine = out & (np.argmin(D, axis=0) == i)
        if mine.any():
            caps[i] = Capsule(caps[i].p0, caps[i].p1, caps[i].radius + float(D[i, mine].max()))
    return caps


# ------------------------------------------------------------------ URDF output
def _g(x: float) -> str:
    return f"{float(x) + 0.0:.10g}"


def _g_up(x: float) -> str:
    """x rounded up to 10 significant digits (a radius that still covers)."""
    return _g(float(Context(prec=10, rounding=ROUND_CEILING).create_decimal(repr(float(x)))))


def capsule_collision_xml(capsule: Capsule, indent: Union[str, int] = "    ") -> str:
    """A URDF <collision> element for the capsule (lines prefixed by ``indent``, a string or a
    number of spaces): a <cylinder radius length> whose <origin> puts its centre at the
    segment's midpoint and its local z along p1 - p0 (rpy with roll 0); a <sphere> for a
    segment of length 0. 10 significant digits, the radius rounded up."""
    ind = " " * indent if isinstance(indent, int) else indent
    p0, p1 = np.asarray(capsule.p0, dtype=float), np.asarray(capsule.p1, dtype=float)
    mid, d = 0.5 * (p0 + p1), p1 - p0
    L = float(np.linalg.norm(d))
    xyz = " ".join(_g(v) for v in mid)
    if L == 0.0:
        rpy, geom = "0 0 0", f'<sphere radius="{_g_up(capsule.radius)}"/>'
    else:
        pitch = math.atan2(math.hypot(d[0], d[1]), d[2])
        yaw = math.atan2(d[1], d[0]) if math.hypot(d[0], d[1]) > 0 else 0.0
        rpy = f"0 {_g(pitch)} {_g(yaw)}"
        geom = f'<cylinder radius="{_g_up(capsule.radius)}" length="{_g(L)}"/>'
    return "\n".join([
        f"{ind}<collision>",
        f'{ind}  <origin xyz="{xyz}" rpy="{rpy}"/>',
        f"{ind}  <geometry>",
        f"{ind}    {geom}",
        f"{ind}  </geometry>",
        f"{ind}</collision>",
    ])


# ------------------------------------------------------------------ command line
def _placed_mesh(spec: str) -> np.ndarray:
    """MESH or MESH@x,y,z[,roll,pitch,yaw]: the mesh's vertices in the parent frame."""
    path, xf = spec, [0.0] * 6
    if "@" in spec:
        head, tail = spec.rsplit("@", 1)
        try:
            vals = [float(v) for v in tail.split(",")]
        except ValueError:
            vals = None
        if vals is not None:
            if len(vals) not in (3, 6):
                raise ValueError(f"{spec}: the transform after '@' needs 3 or 6 numbers (x,y,z[,roll,pitch,yaw])")
            path, xf = head, vals + [0.0] * (6 - len(vals))
    P = read_mesh_points(path)
    return P @ np.array(rpy_matrix(*xf[3:])).T + np.asarray(xf[:3])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m mnn_torch.kinematics.capsule_fit",
                                 description="Fit bounding capsules to meshes and print them as URDF <collision> elements.")
    ap.add_argument("meshes", nargs="+", metavar="MESH[@x,y,z[,roll,pitch,yaw]]",
                    help="STL/OBJ/DAE files, each optionally placed in the link frame (metres, radians)")
    ap.add_argument("--k", type=int, choices=(1, 2), default=1, help="number of capsules (default 1)")
    ap.add_argument("--indent", type=int, default=4, help="spaces before each <collision> (default 4)")
    args = ap.parse_args(argv)
    try:
        P = np.vstack([_placed_mesh(s) for s in args.meshes])
    except ValueError as e:
        ap.exit(2, f"error: {e}\n")
    caps = fit_capsules(P, args.k)
    for i, c in enumerate(caps):
        print(f"capsule {i}: p0 = ({', '.join(_g(v) for v in c.p0)}) p1 = ({', '.join(_g(v) for v in c.p1)}) "
              f"r = {_g(c.radius)} length = {_g(c.length)} volume = {_g(c.volume)}")
    print(f"total volume {_g(sum(c.volume for c in caps))} for {len(P)} points")
    for c in caps:
        print(capsule_collision_xml(c, args.indent))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
