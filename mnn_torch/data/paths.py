"""The ordered target paths of the datasets (paper section 4, E1): the planar raster and
random paths through a sector, and smooth random walks in a spatial box.

Spatial (URDF) arms (paper.md section 5) use a box region: the tip position
within ``half_size`` of ``center`` and, for pose tasks, the orientation within
``max_angle_deg`` of the home orientation. Their paths are smooth random
walks: the position moves ``data.step`` per point along a heading turned by
about ``turn_deg`` per step, the orientation (pose) rotates ``angle_step_deg``
per point about an axis that turns the same way; a step that would leave the
region is retried with fresh directions (else the point stays). Points whose
solution would lie beyond a joint limit are dropped and counted.
"""

from __future__ import annotations

import math
from typing import Any, Optional

import numpy as np

from .regions import Box, OutsideBand, Sector, rodrigues, random_unit_vectors

__all__ = ["box_paths", "raster_path", "random_paths"]


def _turn(rng: np.random.Generator, d: np.ndarray, turn: float) -> np.ndarray:
    """Unit directions d (S, 3) turned by about ``turn`` rad in a random perpendicular direction."""
    g = rng.normal(0.0, turn, d.shape)
    g -= (g * d).sum(1, keepdims=True) * d
    out = d + g
    return out / np.linalg.norm(out, axis=1, keepdims=True)


def box_paths(
    box: Box, rng: np.random.Generator, sequences: int, length: int, step: float, turn: float, angle_step: float = 0.0
) -> tuple[np.ndarray, Optional[np.ndarray]]:
    """Smooth random walks in the box (see the module docstring).

    Returns (p (sequences, length, 3), R (sequences, length, 3, 3) or None for
    position tasks)."""
    p = box.sample(rng, sequences)
    heading = random_unit_vectors(rng, sequences)
    P = np.empty((sequences, length, 3))
    P[:, 0] = p
    pose = box.R_home is not None
    if pose:
        R = box.sample_rotation(rng, sequences)
        axis = random_unit_vectors(rng, sequences)
        Rs = np.empty((sequences, length, 3, 3))
        Rs[:, 0] = R
    for k in range(1, length):
        new_h = _turn(rng, heading, turn)
        cand = p + step * new_h
        bad = ~box.contains(cand)
        for _ in range(32):
            if not bad.any():
                break
            new_h[bad] = random_unit_vectors(rng, int(bad.sum()))
            cand[bad] = p[bad] + step * new_h[bad]
            bad = ~box.contains(cand)
        cand[bad] = p[bad]  # box thinner than a step: stay in place
        p, heading = cand, new_h
        P[:, k] = p
        if pose:
            new_a = _turn(rng, axis, turn)
            candR = R @ rodrigues(angle_step * new_a)
            bad = ~box.contains_rotation(candR)
            for _ in range(32):
                if not bad.any():
                    break
                new_a[bad] = random_unit_vectors(rng, int(bad.sum()))
                candR[bad] = R[bad] @ rodrigues(angle_step * new_a[bad])
                bad = ~box.contains_rotation(candR)
            candR[bad] = R[bad]
            R, axis = candR, new_a
            Rs[:, k] = R
    return P, (Rs if pose else None)


def raster_path(sector: Sector, count: int) -> np.ndarray:
    """A serpentine raster through the sector: rows of constant radius swept
    alternately in +angle and -angle, joined by radial moves, with ``count``
    points equally spaced along it (spacing ~ sqrt(area / count)).

    Returns: (count, 2) ordered points.
    """
    h = math.sqrt(sector.area / count)
    rows = max(1, int(round((sector.r_max - sector.r_min) / h)))
    radii = sector.r_min + (np.arange(rows) + 0.5) * (sector.r_max - sector.r_min) / rows
    poly: Any = []  # the rows' points, then them joined
    for i, rad in enumerate(radii):
        m = max(2, int(math.ceil(rad * (sector.a1 - sector.a0) / (h / 4))))
        ang = np.linspace(sector.a0, sector.a1, m)
        if i % 2:
            ang = ang[::-1]
        poly.append(np.stack([rad * np.cos(ang), rad * np.sin(ang)], -1))
    poly = np.concatenate(poly, 0)
    seg = np.linalg.norm(np.diff(poly, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    # half a spacing in from each end, so points do not sit on the region edge.
    t = (np.arange(count) + 0.5) * s[-1] / count
    return np.stack([np.interp(t, s, poly[:, 0]), np.interp(t, s, poly[:, 1])], -1)


def random_paths(
    sector: Sector | OutsideBand, rng: np.random.Generator, sequences: int, length: int, step: float, turn: float
) -> np.ndarray:
    """Smooth random walks inside the sector: constant step, heading perturbed by
    N(0, turn) each step; a step that would leave the region is retried with
    fresh headings (then reversed). Returns: (sequences, length, 2)."""
    p = sector.sample(rng, sequences)
    heading = rng.uniform(0, 2 * np.pi, sequences)
    out = np.empty((sequences, length, 2))
    out[:, 0] = p
    for k in range(1, length):
        new_h = heading + rng.normal(0.0, turn, sequences)
        cand = p + step * np.stack([np.cos(new_h), np.sin(new_h)], -1)
        bad = ~sector.contains(cand)
        for _ in range(32):
            if not bad.any():
                break
            retry = rng.uniform(0, 2 * np.pi, bad.sum())
            new_h[bad] = retry
            cand[bad] = p[bad] + step * np.stack([np.cos(retry), np.sin(retry)], -1)
            bad = ~sector.contains(cand)
        # still outside (region thinner than a step): stay in place.
        cand[bad] = p[bad]
        p, heading = cand, new_h
        out[:, k] = p
    return out
