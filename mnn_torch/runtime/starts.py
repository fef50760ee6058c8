"""Learned starts: a network that proposes where Newton starts, for any target of a URDF arm.

A seeded network answers within its reach of the seed; farther, its answers are chained along
the task-space segment (the ``steps`` route), and where that fails the fixed restart table
gives the starts. The starts network is a :class:`~mnn_torch.nn.model.StaticMLP` with k heads
on the target's code alone, (x_dim) -> k postures, trained winner-takes-all
(:func:`~mnn_torch.nn.loss.heads_loss`) on postures drawn uniformly inside the joint limits
and their forward kinematics. Each head learns one part of the map from a pose to the postures
that reach it (a pose has a whole self-motion manifold of them, in several parts), so the
heads together propose starts on several parts, anywhere in the workspace.

The routes (:mod:`mnn_torch.runtime.seeded`) try them in the order of their own pose error (and
nearness to the seed): Newton on F(q; seed) = (x, z) from each, then, where none converges,
each as a restart-table posture (the pose with phi measured from the start, then F); the
table stays the last fallback. The compiled route runs the network itself, in float64, for
the rows that reach that stage. A checkpoint carries the network beside the seeded one
(``model.starts`` in the config, :func:`add_starts`, ``mnn starts``).
"""

from __future__ import annotations

import math
import time
import weakref
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Optional, Sequence, cast

import numpy as np
import torch
from torch import Tensor

from ..config import StartsConfig
from ..data.regions import uniform_postures
from ..kinematics.base import Kinematics
from ..nn.loss import heads_loss
from ..nn.model import StaticMLP, model_from_spec

__all__ = ["HEADS", "HIDDEN", "POINTS", "TIME_S", "StartsSettings", "train_starts", "propose", "starts_from_state",
           "starts_state", "proposal_error", "add_starts", "add_run_starts"]

#: Heads (postures proposed per target), hidden layers and training pairs: the config's
#: defaults (``model.starts``, :class:`mnn_torch.config.StartsConfig`; docs/decisions.md).
HEADS, HIDDEN, POINTS = StartsConfig.heads, tuple(StartsConfig().hidden), StartsConfig.points
#: Training time (s) of ``mnn starts`` on the machine's threads; the step count caps it too.
TIME_S = 300.0
#: Adam's learning rate, falling by a cosine to LR_END over the run; points per batch.
LR, LR_END, BATCH = 3e-3, 1e-5, 1024
#: The winner-takes-all loss's relaxed part (falls to 0 by half the run) and gate weight.
RELAX, GATE_WEIGHT = 0.01, 1e-5
#: Targets up to which :func:`propose` runs the network in numpy rather than torch.
NUMPY_ROWS = 16
#: Held-out targets for the proposal error the training reports.
HELD_OUT = 2000


@dataclass
class StartsSettings:
    """How a starts network is trained (``mnn starts``' options)."""

    heads: int = HEADS
    hidden: Sequence[int] = HIDDEN
    points: int = POINTS
    time_s: float = TIME_S
    max_steps: int = 10 ** 9
    seed: int = 0
    activation: str = "silu"
    #: what the run measured (filled by :func:`train_starts`)
    report: dict = field(default_factory=dict)

    def check(self) -> None:
        """ValueError naming the setting that is out of range."""
        for name, low in (("heads", 1), ("points", 2), ("max_steps", 1)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < low:
                raise ValueError(f"{name} must be an int >= {low}, got {v!r}")
        if not (isinstance(self.time_s, (int, float)) and math.isfinite(self.time_s) and self.time_s > 0):
            raise ValueError(f"time_s must be a finite number > 0, got {self.time_s!r}")
        if not self.hidden or not all(isinstance(h, int) and not isinstance(h, bool) and h >= 1 for h in self.hidden):
            raise ValueError(f"hidden must list positive ints, got {list(self.hidden)!r}")


def _pairs(arm: Kinematics, count: int, rng: np.random.Generator) -> tuple[Tensor, Tensor]:
    """(x (count, x_dim), q (count, n)) float64: postures uniform inside the limits and their poses."""
    q = torch.from_numpy(uniform_postures(arm, rng, count))
    return arm.fk(q), q


def train_starts(arm: Kinematics, settings: Optional[StartsSettings] = None,
                 log: Optional[Callable[[str], None]] = None) -> StaticMLP:
    """A starts network for ``arm`` (module docstring), trained for ``settings.time_s`` seconds or
    ``max_steps`` Adam steps, whichever ends first. ``settings.report`` gets steps, seconds and
    the held-out proposal errors (:func:`proposal_error`). The data and the initial weights
    come from ``settings.seed`` alone; how many steps fit in the time depends on the machine."""
    s = settings or StartsSettings()
    s.check()
    rng = np.random.default_rng(s.seed)
    x, q = _pairs(arm, s.points + HELD_OUT, rng)
    x_test = x[s.points:]
    x, q = x[:s.points].float(), q[:s.points].float()
    gen = torch.Generator().manual_seed(s.seed)
    model = StaticMLP(arm.x_dim, list(s.hidden), arm.n, init_range=None, activation=s.activation, heads=s.heads)
    model.reset_parameters(gen)
    model.set_normalization(x.mean(0), x.std(0).clamp_min(1e-6), q.mean(0), q.std(0).clamp_min(1e-6))
    opt = torch.optim.Adam(model.parameters(), lr=LR)
    t0, step, epoch = time.perf_counter(), 0, 0
    done = False
    while not done:
        perm = torch.randperm(s.points, generator=gen)
        for b in range(0, s.points - BATCH + 1 if s.points >= BATCH else 1, BATCH):
            frac = max((time.perf_counter() - t0) / s.time_s, step / s.max_steps)
            if frac >= 1.0:
                done = True
                break
            for g in opt.param_groups:
                g["lr"] = LR_END + 0.5 * (LR - LR_END) * (1.0 + math.cos(math.pi * frac))
            rows = perm[b:b + BATCH]
            cand, logit = model.candidates(x[rows])
            relax = RELAX * max(0.0, 1.0 - frac / 0.5)
            loss = heads_loss(cand, logit, q[rows], relax=relax, gate_weight=GATE_WEIGHT) / len(rows)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            step += 1
        epoch += 1
        if log is not None:
            log(f"starts: epoch {epoch}, step {step}, {time.perf_counter() - t0:.0f} s, loss {float(loss):.3g}")
    model.eval()
    err = proposal_error(arm, model, x_test)
    s.report = {"steps": step, "seconds": round(time.perf_counter() - t0, 1), "points": s.points,
                "best_position_mm_median": round(1e3 * float(err.median()), 2),
                "best_position_mm_p90": round(1e3 * float(torch.quantile(err, 0.9)), 2)}
    return model


@torch.no_grad()
def propose(model: StaticMLP, arm: Kinematics, x: Tensor) -> Tensor:
    """Every head's posture for targets x (B, x_dim): (B, k, n) float64 on x's device, inside the
    joint limits (a non-finite answer stays NaN: the routes skip it). A few targets on the CPU
    run in numpy on the network's weights (:class:`_Numpy`: for one target about 50 us less than
    torch's call), the rest in torch (whose threads, unlike numpy's BLAS threads, leave the
    compiled route's threads the cores); both in the network's dtype."""
    cand: np.ndarray | Tensor
    if x.device.type == "cpu" and len(x) <= NUMPY_ROWS:
        lo, hi = arm.joint_limits_np()
        cand = _numpy_net(model).candidates(x.detach().numpy())
        with np.errstate(invalid="ignore"):
            return torch.from_numpy(np.where(np.isfinite(cand), np.clip(cand, lo, hi), cand))
    p = next(model.parameters())
    cand = model.candidates(x.to(p.device, p.dtype))[0].to(torch.float64)
    lo, hi = arm.joint_limits(torch.float64, cand.device)
    return torch.minimum(torch.maximum(cand, lo), hi).where(torch.isfinite(cand), cand)


class _Numpy:
    """A :class:`~mnn_torch.nn.model.StaticMLP`'s candidates in numpy: the same layers and
    normalisation, in the network's dtype (tested against ``model.candidates``)."""

    ACT: dict[str, Callable[[Any], Any]] = {"sigmoid": lambda a: 1.0 / (1.0 + np.exp(-a)), "tanh": np.tanh, "silu": lambda a: a / (1.0 + np.exp(-a))}

    def __init__(self, model: StaticMLP) -> None:
        def arr(t):
            return t.detach().cpu().numpy().copy()

        self.dtype = arr(model.in_mean).dtype
        self.in_mean, self.in_std = arr(model.in_mean), arr(model.in_std)
        self.out_mean, self.out_std = arr(model.out_mean), arr(model.out_std)
        self.layers = [(np.ascontiguousarray(arr(l.weight).T), arr(l.bias)) for l in model.layers]
        self.act = self.ACT[model.activation]
        self.k, self.n = model.heads, model.n_out

    def candidates(self, x: np.ndarray) -> np.ndarray:
        """x (B, x_dim) raw -> every head's answer (B, k, n) float64."""
        h = (x.astype(self.dtype) - self.in_mean) / self.in_std
        last = len(self.layers) - 1
        with np.errstate(over="ignore", invalid="ignore"):
            for c, (Wt, b) in enumerate(self.layers):
                h = h @ Wt + b
                if c < last:
                    h = self.act(h)
        q = h[:, :self.k * self.n].reshape(len(x), self.k, self.n) * self.out_std + self.out_mean
        return q.astype(np.float64)


_NUMPY: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def _numpy_net(model: StaticMLP) -> _Numpy:
    """The :class:`_Numpy` copy of ``model``, rebuilt when a parameter or buffer is changed in place
    or given new data (their version counters and data pointers are its key)."""
    from ..solve.fast import model_cached

    return model_cached(_NUMPY, model, None, lambda: _Numpy(model))


@torch.no_grad()
def proposal_error(arm: Kinematics, model: StaticMLP, x: Tensor) -> Tensor:
    """(B,) the position error (m) of the best of the proposals for each target x (B, x_dim)."""
    cand = propose(model, arm, x)
    B, k, n = cand.shape
    reached = arm.fk(cand.reshape(B * k, n)).reshape(B, k, -1)
    d = torch.linalg.vector_norm(reached[..., :3] - x[:, None, :3].to(reached), dim=-1)
    return torch.nan_to_num(d, nan=math.inf).amin(-1)


def starts_state(model: StaticMLP, settings: StartsSettings) -> dict:
    """What a checkpoint stores of a starts network: its config, how it was trained, its tensors."""
    return {"model_config": model.config(), "trained": {"heads": settings.heads, "hidden": list(settings.hidden),
                                                         "seed": settings.seed, **settings.report},
            "state": {k: v.detach().cpu() for k, v in model.state_dict().items()}}


def starts_from_state(info: dict, state: dict, arm: Kinematics) -> StaticMLP:
    """The starts network a checkpoint stores (``info``: model_config and trained; ``state``: its
    tensors). ValueError where it does not fit ``arm`` or is not a network with heads."""
    mc = dict(info["model_config"])
    if mc.get("kind") != "mlp" or mc.get("n_in") != arm.x_dim or mc.get("n_out") != arm.n:
        raise ValueError(f"the starts network maps {mc.get('n_in')} -> {mc.get('n_out')}, the arm {arm.x_dim} -> {arm.n}")
    model = model_from_spec(**mc)
    model.load_state_dict(state)
    return cast(StaticMLP, model.eval())  # kind mlp: a StaticMLP


def add_starts(ckpt: str, out: str, settings: Optional[StartsSettings] = None, *, force: bool = False,
               log: Optional[Callable[[str], None]] = None) -> dict:
    """Train a starts network for the seeded checkpoint ``ckpt``'s arm and write the checkpoint
    with it to ``out`` (atomically; an existing ``out`` only with ``force``). Returns the
    training report (:attr:`StartsSettings.report`) with the file written. ValueError for a
    checkpoint that is not seeded (its routes are the ones that take starts); FileExistsError
    for an ``out`` in the way."""
    from ..checkpoint import Checkpoint, load_checkpoint, load_model, save_checkpoint
    from ..kinematics.arms import make_arm

    s = settings or StartsSettings()
    s.check()
    if Path(out).exists() and not force:
        raise FileExistsError(f"{out} exists; give another --out, or --force to replace it")
    _, info, cfg = load_model(ckpt)
    region = (info.get("dataset", {}).get("train", {}) or {}).get("region") or {}
    if region.get("kind") != "seeded":
        raise ValueError(f"{ckpt}: not a seeded network (data.region.kind: seeded); only its routes take learned starts")
    ck = load_checkpoint(ckpt)
    model = train_starts(make_arm(cfg.arm), s, log=log)
    state = starts_state(model, s)
    info = dict(ck.info, starts={"model_config": state["model_config"], "trained": state["trained"]})
    path = save_checkpoint(out, Checkpoint(info=info, model=ck.model, optimizer=ck.optimizer, rng=ck.rng,
                                           starts=state["state"]))
    return {**state["trained"], "out": str(path)}


def add_run_starts(cfg, best: "str | Path") -> dict:
    """The starts network of a training run whose config asks for one (``model.starts.time_s`` >
    0): trained for the run's arm and written into its ``best`` checkpoint (atomically). Returns
    the training report."""
    sc = cfg.model.starts
    settings = StartsSettings(heads=sc.heads, hidden=list(sc.hidden), points=sc.points, time_s=sc.time_s,
                              seed=cfg.data.seed)
    return add_starts(str(best), str(best), settings, force=True)
