"""A network's input coding: what it is given for a target, and how its output becomes the answer.

Two codings exist, and a network knows which one it was trained with
(:func:`coding_for` reads it from the config):

- :data:`PLAIN`, the paper's: u = (x, z), q = network(u);
- :data:`SEEDED`: u = (seed, dq, sin seed, cos seed, r), q = seed + dq + network(u)
  (:mod:`mnn_torch.nn.seeded` holds the formula and why).

The training data, the trainer, the evaluation, the solvers, the stream and
the exports all go through :meth:`Coding.encode` and :meth:`Coding.decode`,
so one object decides what a network sees; a non-finite answer (never seen
in practice, but a solver must not hand it on) falls back to a given posture
row by row in :meth:`Coding.decode`.
"""

from __future__ import annotations

import dataclasses
from typing import Optional

import torch
from torch import Tensor

from .seeded import anchored_inputs, coded_dataset, seeded_inputs, seeded_width

__all__ = ["Coding", "PLAIN", "SEEDED", "coding_for", "answer"]


@dataclasses.dataclass(frozen=True)
class Coding:
    """One input coding. ``name``: "plain" or "seeded"; ``takes_seed``: its inputs depend on a seed posture."""

    name: str
    takes_seed: bool

    def width(self, arm) -> int:
        """The network's input count for ``arm`` (x_dim + r, or 5 n)."""
        return seeded_width(arm.n) if self.takes_seed else arm.x_dim + arm.r

    def anchored(self, n: int) -> Optional[list[int]]:
        """The inputs that vanish at the seed's own pose (the network's anchor), None for the plain coding."""
        return anchored_inputs(n) if self.takes_seed else None

    def encode(self, arm, x: Tensor, z: Tensor, seed: Optional[Tensor] = None) -> tuple[Tensor, Optional[Tensor]]:
        """(u (B, width), base (B, n) or None) for targets x (B, x_dim), z (B, r) and seeds (B, n)
        (float64; the plain coding ignores the seed and has no base)."""
        if self.takes_seed:
            return seeded_inputs(arm, x, z, seed)
        return torch.cat([x, z], -1), None

    @staticmethod
    def decode(y: Tensor, base: Optional[Tensor], fallback: Optional[Tensor] = None) -> Tensor:
        """The answer q (B, n) float64 from the network's output y (B, n): base + y (or y); a row
        that is not finite is replaced by ``fallback``'s (B, n) row where one is given."""
        q = y.to(torch.float64) if base is None else base + y.to(device=base.device, dtype=torch.float64)
        if fallback is None:
            return q
        return torch.where(torch.isfinite(q).all(-1, keepdim=True), q, fallback)

    def dataset(self, arm, ds):
        """A dataset as the network sees it: the seeded coding turns inputs into u and targets into
        q* - base (:func:`~mnn_torch.nn.seeded.coded_dataset`); the plain coding leaves it as is."""
        return coded_dataset(arm, ds) if self.takes_seed else ds


PLAIN = Coding("plain", False)
SEEDED = Coding("seeded", True)


def coding_for(cfg) -> Coding:
    """The coding a config's network is trained with: :data:`SEEDED` for a seeded region or
    ``model.seed_input`` (the seed = each point's q0), else :data:`PLAIN`."""
    seeded = cfg.data.region.kind == "seeded" or bool(getattr(cfg.model, "seed_input", False))
    return SEEDED if seeded else PLAIN


@torch.no_grad()
def answer(model, coding: Coding, arm, x: Tensor, z: Tensor, seed: Optional[Tensor] = None) -> Tensor:
    """A static network's answer q (B, n) float64 to targets x (B, x_dim), z (B, r) from seeds
    (B, n): the coding in float64, one ``model.step`` from the empty state in the model's own
    dtype and device, then :meth:`Coding.decode` (no fallback)."""
    u, base = coding.encode(arm, x.to(torch.float64), z.to(torch.float64), None if seed is None else seed.to(torch.float64))
    p = next(model.parameters())
    y, _ = model.step(u.to(device=p.device, dtype=p.dtype), ())
    return coding.decode(y, base)
