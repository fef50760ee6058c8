"""The primary joints of Baillieul's null-space basis (r > 1) and the ranking that picks them.

:func:`choose_primary_joints` is the default of ``SerialChain(primary_joints=None)``: the
m-subset of joints whose J_a is best conditioned over seeded postures, ranked by
:func:`rank_by_keys` on the figures of :func:`rcond_summary`.
"""

from __future__ import annotations

import itertools
import math
from typing import Optional, Sequence

import torch

from .base import SINGULAR_RCOND

__all__ = ["TIE_REL", "choose_primary_joints", "rank_by_keys", "rcond_summary"]

#: Figures within this relative distance are a tie (broken by the next key,
#: then by the joint indices): a last-bit difference between CPUs never flips an order.
TIE_REL = 1e-9


def rank_by_keys(rows: list, keys: Sequence[str], rel: float = TIE_REL) -> list:
    """``rows`` (dicts) sorted best first by the finite, larger-is-better
    figures ``keys`` in turn, figures within ``rel`` (relative) of the row
    ahead counting as equal, the remaining ties by ``row["joints"]``.

    NaN counts as the worst value (never a winner). The order is the same
    for any input order and for perturbations far below ``rel``: the values
    of a key, sorted, are grouped into runs that lie within ``rel`` of the
    run's largest value, and every row takes its run's largest value."""
    def clean(v):
        v = float(v)
        return -math.inf if math.isnan(v) else v

    def snapped(key):
        vals = sorted({clean(r[key]) for r in rows}, reverse=True)
        head, out = None, {}
        for v in vals:
            if head is None or not (head == v or (math.isfinite(head) and math.isfinite(v)
                                                  and abs(head - v) <= rel * max(abs(head), abs(v)))):
                head = v
            out[v] = head
        return {id(r): out[clean(r[key])] for r in rows}

    snaps = [snapped(k) for k in keys]
    return sorted(rows, key=lambda r: tuple(-s[id(r)] for s in snaps) + (tuple(r["joints"]),))


def choose_primary_joints(chain, home: Optional[Sequence[float]] = None, spread: float = 0.6,
                          samples: int = 1024, seed: int = 0) -> tuple[tuple[int, ...], list[dict]]:
    """Pick the m primary joints of Baillieul's basis (r > 1) of ``chain`` (a
    :class:`~mnn_torch.kinematics.chain.SerialChain`) by the conditioning of J_a.

    Postures: home (default: chain.home_default()) plus uniform noise of
    +-spread rad per joint, clipped to the limits, ``samples`` of them from a
    seeded generator (deterministic). For every m-subset, the reciprocal
    condition number rcond = s_min / s_max of J_a (in [0, 1], 0 where J_a is
    singular: below :data:`SINGULAR_RCOND`, or not finite) over the postures:
    the subset with the largest 5th percentile of rcond wins, ties (within
    :data:`TIE_REL`) by the median, then by the joint indices
    (:func:`rank_by_keys`). The table also gives cond = 1 / rcond (median,
    95th percentile, max; inf where singular).
    Returns: (subset, table sorted best first).

    Panda, position task (measured with 1024 postures): around the preset
    home (0, -0.785, 0, -2.356, 0, 1.571, 0.785) +-0.3 rad the best subset is
    joints (1, 2, 3) (0-based; Franka's joints 2-4): cond median 2.67, p95
    2.91, max 3.01; next (0, 1, 3) 2.72 / 3.05 / 4.22. Around the limits'
    mid-range +-0.6 rad (this default) it is also (1, 2, 3): 4.34 / 8.13 /
    10.88, ahead of (0, 1, 3) 4.37 / 8.65 / 38.75. Joints (0, 1, 2) are
    singular everywhere (the shoulder axes meet in one point).
    """
    gen = torch.Generator().manual_seed(seed)
    h = chain.home_default() if home is None else torch.as_tensor(home, dtype=torch.float64)
    lo, hi = chain.joint_limits()
    q = h + spread * (2 * torch.rand(samples, chain.n, generator=gen, dtype=torch.float64) - 1)
    q = torch.maximum(torch.minimum(q, hi), lo)
    pj, z, p_tip, _ = chain._forward(q)
    J = chain._jac_from(pj, z, p_tip)
    rows = []
    for sub in itertools.combinations(range(chain.n), chain.m):
        rows.append({"joints": sub, **rcond_summary(torch.linalg.svdvals(J[..., list(sub)]))})
    rows = rank_by_keys(rows, ("rcond_p05", "rcond_median"))
    return rows[0]["joints"], rows


def rcond_summary(s: torch.Tensor) -> dict:
    """Singular values s (samples, m), descending -> the figures
    :func:`choose_primary_joints` ranks by: rcond 5th percentile and median,
    cond median / 95th percentile / max. rcond is s_min / s_max, set to 0
    where it is below :data:`SINGULAR_RCOND` or not finite (a NaN or inf
    singular value, an all-zero J_a), so every figure is well defined."""
    rcond = s[..., -1] / s[..., 0]
    rcond = torch.where(torch.isfinite(rcond) & (rcond >= SINGULAR_RCOND), rcond, torch.zeros_like(rcond))
    cond = torch.where(rcond > 0, 1.0 / rcond, torch.full_like(rcond, math.inf))
    # the 95th percentile of cond is 1 / the 5th of rcond (lower interpolation keeps inf as inf)
    return {"rcond_p05": float(torch.quantile(rcond, 0.05, interpolation="lower")),
            "rcond_median": float(rcond.median()),
            "cond_median": float(cond.median()),
            "cond_p95": float(torch.quantile(cond, 0.95, interpolation="higher")),
            "cond_max": float(cond.max())}
