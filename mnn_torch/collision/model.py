"""An arm's collision bodies and the pairs checked: the URDF's <collision> geometry as
spheres and capsules, its self pairs, a scene's obstacles, and the clearance of postures.

URDF geometry becomes bodies so that every distance is exact and cheap (segment pairs):
a sphere is itself; a cylinder (and the ``<capsule>`` some URDFs use) is the capsule of
the same radius and length, which contains the cylinder (its ends reach ``radius``
further along the axis); a box is the capsule along its longest side with the half
diagonal of the other two as radius, which contains it; a mesh is the bounding capsule
fitted to its vertices (:mod:`mnn_torch.kinematics.capsule_fit`). Obstacles are exact
boxes, spheres and capsules (:mod:`.scene`).

Pairs: each two bodies of links not joined by a joint and not listed in ``ignore_pairs``
(self), and each moving body against each obstacle (world). Bodies fixed to each other
(on the same moving frame, or both on the base) are never paired: no posture changes
their distance.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Optional, Sequence, cast

import numpy as np

from ..kinematics.urdf import URDFError, parse_collision
from .scene import Scene

__all__ = ["Body", "CollisionModel", "CollisionError", "frame_with_z", "sampled_pairs"]


class CollisionError(ValueError):
    """Collision geometry that cannot be used (one line)."""


@dataclass(frozen=True)
class Body:
    """One sphere or capsule rigidly attached to frame ``frame`` (-1: the base; i: the URDF
    moving frame of joint i): centre ``centre`` (3,) and axis rotation ``rot`` (3, 3, its
    third column the axis) in that frame, ``half`` the half length of the segment (0: a sphere)."""

    name: str
    link: str
    frame: int
    centre: tuple
    rot: tuple
    half: float
    radius: float

    def ends(self) -> np.ndarray:
        """The segment's two ends (2, 3) in the body's frame."""
        c, z = np.asarray(self.centre), np.asarray(self.rot)[:, 2]
        return np.stack([c - self.half * z, c + self.half * z])


def frame_with_z(v: Sequence[float]) -> np.ndarray:
    """A rotation (3, 3) whose third column is the direction of v (the identity for v along +z)."""
    a = np.asarray(v, dtype=np.float64)
    a = a / np.linalg.norm(a)
    if a[2] == 1.0:
        return np.eye(3)
    e = np.array([1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = e - (e @ a) * a
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(a, x), a], axis=-1)


def _body(el, index: int) -> Body:
    """The body of a URDF <collision> element (see the module's text for each geometry)."""
    R, t = np.asarray(el.rot), np.asarray(el.trans)
    name = el.link if index == 0 else f"{el.link}#{index}"
    if el.geometry == "sphere":
        return Body(name, el.link, el.frame, tuple(t), tuple(map(tuple, R)), 0.0, el.size[0])
    if el.geometry in ("cylinder", "capsule"):
        return Body(name, el.link, el.frame, tuple(t), tuple(map(tuple, R)), 0.5 * el.size[1], el.size[0])
    if el.geometry == "box":
        h = 0.5 * np.asarray(el.size)
        k = int(np.argmax(h))  # the longest side (the first of equal ones)
        others = [h[i] for i in range(3) if i != k]
        return Body(name, el.link, el.frame, tuple(t), tuple(map(tuple, R @ frame_with_z(np.eye(3)[k]))),
                    float(h[k]), float(math.hypot(*others)))
    from ..kinematics.capsule_fit import fit_capsule, read_mesh_points

    try:
        pts = read_mesh_points(el.mesh, el.size)
    except (ValueError, OSError) as e:
        raise CollisionError(f"link {el.link!r}: cannot read collision mesh {el.mesh}: {e}") from None
    cap = fit_capsule(pts)
    p0, p1 = R @ np.asarray(cap.p0) + t, R @ np.asarray(cap.p1) + t
    axis = p1 - p0
    rot = frame_with_z(axis) if np.linalg.norm(axis) > 0 else R
    return Body(name, el.link, el.frame, tuple(0.5 * (p0 + p1)), tuple(map(tuple, rot)),
                0.5 * float(np.linalg.norm(axis)), cap.radius)


class CollisionModel:
    """The bodies of ``arm`` (a SerialChain), the pairs checked and the obstacles.

    ``self_collision``: check the arm against itself; ``ignore_pairs``: link-name pairs never
    checked; ``scene``: a :class:`~.scene.Scene`; ``margin`` (m): a posture is collision-free
    when every checked pair is at least this far apart. Distances are signed (negative:
    the bodies overlap by that depth).
    """

    def __init__(self, arm, *, self_collision: bool = True, ignore_pairs: Sequence = (), scene: Optional[Scene] = None,
                 margin: float = 0.0):
        from ..solve import fast

        if not fast.available():
            raise CollisionError("collision checking needs numba (pip install 'mnn-torch[fast]')")
        md = arm.model
        try:
            elements, self.unread_links, self._adjacent = parse_collision(md.urdf, md.tip_link, md.base_link)
        except URDFError as e:
            raise CollisionError(str(e)) from None
        counts: dict = {}
        self.bodies = []
        for el in elements:
            self.bodies.append(_body(el, counts.get(el.link, 0)))
            counts[el.link] = counts.get(el.link, 0) + 1
        if not self.bodies and (self_collision or (scene is not None and len(scene))):
            raise CollisionError(f"{md.urdf}: no link from {md.base_link} to {md.tip_link} has <collision> geometry: "
                                 "nothing to check (add <collision> elements to the URDF)")
        self.arm, self.margin, self.scene = arm, _margin(margin), scene if scene is not None else Scene(())
        self.self_collision = bool(self_collision)
        self.ignore_pairs = self._ignored(ignore_pairs)
        self.pairs = self._pairs()
        self._bodies = self._body_arrays(*cast("tuple[np.ndarray, np.ndarray]", fast.chain_constants(arm)[:2]), arm.axis_frames().numpy())
        self._arrays = self._bodies + self._scene_arrays()

    # ------------------------------------------------------------ pairs
    @property
    def links(self) -> list:
        """The links that have bodies, in order."""
        return list(dict.fromkeys(b.link for b in self.bodies))

    def _ignored(self, pairs: Sequence) -> frozenset:
        links = set(self.links)
        out = set()
        for i, p in enumerate(pairs or ()):
            if not isinstance(p, (list, tuple)) or len(p) != 2 or not all(isinstance(v, str) for v in p):
                raise CollisionError(f"ignore_pairs[{i}]: expected two link names, got {p!r}")
            for v in p:
                if v not in links:
                    raise CollisionError(f"ignore_pairs[{i}]: {v!r} is not a link with collision geometry "
                                         f"({', '.join(sorted(links))})")
            out.add(frozenset(p))
        return frozenset(out)

    @property
    def adjacent(self) -> frozenset:
        """Link pairs joined by a joint (frozensets of two names), never checked."""
        return self._adjacent

    def _pairs(self) -> list:
        """(body, body or obstacle, world) triples, self pairs first, each in body order."""
        out = []
        if self.self_collision:
            for i, a in enumerate(self.bodies):
                for j in range(i + 1, len(self.bodies)):
                    b = self.bodies[j]
                    key = frozenset((a.link, b.link))
                    if a.frame == b.frame or len(key) < 2 or key in self._adjacent or key in self.ignore_pairs:
                        continue
                    out.append((i, j, False))
        for i, a in enumerate(self.bodies):
            if a.frame >= 0:
                out.extend((i, k, True) for k in range(len(self.scene.obstacles)))
        return out

    def pair_name(self, k: int) -> str:
        """``link|link`` or ``link|obstacle`` of pair k (empty for -1)."""
        if k < 0:
            return ""
        i, j, world = self.pairs[k]
        other = self.scene.obstacles[j].name if world else self.bodies[j].name
        return f"{self.bodies[i].name}|{other}"

    def with_scene(self, scene: Optional[Scene], margin: Optional[float] = None) -> "CollisionModel":
        """The same arm and self pairs with another scene (and margin)."""
        out = object.__new__(CollisionModel)
        out.__dict__.update(self.__dict__)
        out.scene = scene if scene is not None else Scene(())
        if margin is not None:
            out.margin = _margin(margin)
        out.pairs = out._pairs()
        out._arrays = out._bodies + out._scene_arrays()
        return out

    # ------------------------------------------------------------ arrays
    def _body_arrays(self, A: np.ndarray, t: np.ndarray, U: np.ndarray) -> tuple:
        """The kernel's arrays of the arm (the same for every scene): chain constants, body frames,
        local ends (in the constants' axis-aligned frames, U_i^T folded in) and radii."""
        frame = np.array([b.frame for b in self.bodies], dtype=np.int64)
        local = np.zeros((len(self.bodies), 2, 3))
        for k, b in enumerate(self.bodies):
            e = b.ends()
            local[k] = e if b.frame < 0 else e @ U[b.frame]  # U^T e, row-wise
        rad = np.array([b.radius for b in self.bodies])
        return np.ascontiguousarray(A), np.ascontiguousarray(t), frame, local, rad

    def _scene_arrays(self) -> tuple:
        """The kernel's arrays of the pairs and the obstacles: pairs, obstacles and the pair bounds
        (both reaches; a box's pairs the body's alone: :func:`_kernel.clearance_row`)."""
        M = len(self.scene.obstacles)
        okind = np.array([{"sphere": 0, "capsule": 1, "box": 2}[o.shape] for o in self.scene.obstacles], dtype=np.int64)
        oR = np.array([o.rot for o in self.scene.obstacles]).reshape(M, 3, 3)
        ot = np.array([o.xyz for o in self.scene.obstacles]).reshape(M, 3)
        odim = np.array([o.dims for o in self.scene.obstacles]).reshape(M, 3)
        oseg = np.stack([ot - odim[:, 1:2] * oR[:, :, 2], ot + odim[:, 1:2] * oR[:, :, 2]], axis=1).reshape(M, 2, 3)
        oreach = np.array([0.0 if o.shape == "box" else o.dims[0] + o.dims[1] for o in self.scene.obstacles])
        pa = np.array([p[0] for p in self.pairs], dtype=np.int64)
        pb = np.array([p[1] for p in self.pairs], dtype=np.int64)
        world = np.array([p[2] for p in self.pairs], dtype=np.bool_)
        reach = np.array([b.half + b.radius for b in self.bodies])
        bound = np.array([reach[i] + (oreach[j] if w else reach[j]) for i, j, w in self.pairs])
        return pa, pb, world, okind, oR, ot, odim, oseg, bound

    # ------------------------------------------------------------ queries
    def _rows(self, q: Any) -> np.ndarray:
        q = q.detach().cpu().numpy() if hasattr(q, "detach") else q
        q = np.ascontiguousarray(np.atleast_2d(np.asarray(q, dtype=np.float64)))
        if q.ndim != 2 or q.shape[1] != self.arm.n:
            raise ValueError(f"postures must be (B, {self.arm.n}), got {q.shape}")
        return q

    def distances(self, q: Any) -> np.ndarray:
        """Every pair's signed distance (B, P) (m), pairs in :attr:`pairs` order."""
        from . import _kernel

        Q = self._rows(q)
        out = np.empty((len(Q), len(self.pairs)))
        if len(self.pairs):
            _kernel.pair_distances(Q, *self._arrays[:-1], out)
        return out

    def clearance(self, q: Any) -> tuple[np.ndarray, np.ndarray]:
        """(the least signed distance over the checked pairs (B,) in m, +inf with no pair and
        NaN for a posture that is not finite; the index of the pair attaining it (B,), -1 for none)."""
        from . import _kernel

        Q = self._rows(q)
        out = np.full(len(Q), np.inf)
        arg = np.full(len(Q), -1, dtype=np.int64)
        if len(self.pairs):
            _kernel.clearances(Q, *self._arrays, out, arg)
        return out, arg

    def free(self, q: Any) -> np.ndarray:
        """(B,) bool: every checked pair at least :attr:`margin` apart (False where not finite)."""
        return self.clearance(q)[0] >= self.margin

    @property
    def active(self) -> bool:
        """True when some pair is checked."""
        return len(self.pairs) > 0


def sampled_pairs(arm, samples: int = 100_000, seed: int = 0, chunk: int = 20_000) -> dict:
    """The self pairs of ``arm``'s links (joined ones aside) counted in collision over ``samples``
    postures uniform inside the joint limits (continuous joints over [-pi, pi]), the way MoveIt's
    setup assistant derives its disabled pairs: those in collision in every posture or in none
    may be ignored. Returns {"samples", "seed", "never", "always", "checked": [[a, b], ...],
    "counts": {"a|b": hits}} (link pairs in body order)."""
    model = CollisionModel(arm, self_collision=True)
    names = [(model.bodies[i].link, model.bodies[j].link) for i, j, _ in model.pairs]
    keys = list(dict.fromkeys(names))
    column = np.array([keys.index(k) for k in names], dtype=np.int64)
    lo, hi = (np.array(v) for v in (arm.model.lower, arm.model.upper))
    lo, hi = np.where(np.isfinite(lo), lo, -math.pi), np.where(np.isfinite(hi), hi, math.pi)
    rng = np.random.default_rng(seed)
    hits = np.zeros(len(keys), dtype=np.int64)
    for s in range(0, samples, chunk):
        q = lo + (hi - lo) * rng.random((min(chunk, samples - s), arm.n))
        inside = model.distances(q) < 0.0  # (B, body pairs)
        per_link = np.zeros((len(q), len(keys)), dtype=bool)
        for c in range(len(keys)):
            per_link[:, c] = inside[:, column == c].any(-1)
        hits += per_link.sum(0)
    groups = {"never": hits == 0, "always": hits == samples}
    out: dict[str, Any] = {"samples": int(samples), "seed": int(seed)}
    for name, mask in groups.items():
        out[name] = [list(keys[c]) for c in np.nonzero(mask)[0]]
    out["checked"] = [list(keys[c]) for c in np.nonzero(~(groups["never"] | groups["always"]))[0]]
    out["counts"] = {f"{a}|{b}": int(h) for (a, b), h in zip(keys, hits)}
    return out


def _margin(margin: float) -> float:
    """A margin (m) >= 0 and finite, else CollisionError."""
    if not (margin >= 0 and math.isfinite(margin)):
        raise CollisionError(f"the collision margin must be >= 0 m, got {margin}")
    return float(margin)
