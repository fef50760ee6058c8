"""The trained network as a solver: :class:`NetworkIK` holds the network, its arm, its home
posture and its training domain, and answers :meth:`NetworkIK.solve` (independent targets, from a
seed or from q0), :meth:`NetworkIK.solve_path`, :meth:`NetworkIK.step` (one streaming query) and
:meth:`NetworkIK.export`; :func:`load_network_ik` builds one from a checkpoint. The queries
themselves are :mod:`mnn_torch.runtime.query`'s; the result is :class:`~mnn_torch.runtime.result.NetworkIKResult`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Optional

import numpy as np
import torch
from torch import Tensor, nn

from ..kinematics.arms import make_arm
from ..kinematics.base import Kinematics
from ..kinematics.criteria import DEFAULT_CRITERIA
from ..kinematics.urdf import resolve_urdf
from ..nn.coding import PLAIN, SEEDED, Coding, coding_for
from .query import REFINE_TOL, as_rows, default_posture, model_param, query, query_rows, query_seeded
from .result import NetworkIKResult, SolutionSet
from ..solve.newton import REFINE_STALL, residual_figures, solve_extended

__all__ = ["NetworkIK", "load_network_ik"]

#: The walk of a refined answer that is no minimum of phi (:func:`_descend`): its step and its
#: length each way along the self-motion manifold (rad). Measured on the manipulability preset's
#: network (1000 box targets, 58 such answers): steps of 0.2 and 0.3 rad turn the same 48 of them
#: into minima, the latter in two thirds of the walk's time; walks of 1.2 to 2 rad turn 30 to 46
#: (the minima lie 1 rad and more from the maximum). docs/criteria.md.
DESCENT_STEP = 0.3
DESCENT_LENGTH = 3.0


class NetworkIK:
    """A trained network with its arm, reference posture and training domain.

    Attributes: ``model``, ``arm``, ``home`` ((n,) float64, the training
    reference posture), ``domain`` (the training set's ``region`` and
    ``z_range`` metadata, or None), ``info`` and ``cfg`` of the checkpoint
    (None when built directly). ``mnn_torch.load(ckpt)`` returns one.
    """

    def __init__(self, model: nn.Module, arm: Kinematics, home=None, info: Optional[dict] = None, cfg=None,
                 domain: Optional[dict] = None, starts: Optional[nn.Module] = None):
        self.model = model
        #: the starts network (:mod:`mnn_torch.runtime.starts`) the seeded routes try before the table, or None
        self.starts = starts
        self.arm = arm
        self.home = torch.as_tensor(default_posture(arm) if home is None else home, dtype=torch.float64)
        if self.home.shape != (arm.n,):
            raise ValueError(f"home must have {arm.n} entries, got {tuple(self.home.shape)}")
        self.info = info
        self.cfg = cfg
        self.domain = domain

    @property
    def seeded(self) -> bool:
        """Whether the network takes the seed as an input (trained on a seeded region)."""
        return self.domain is not None and self.domain["region"].get("kind") == "seeded"

    @property
    def coding(self) -> Coding:
        """The network's input coding (:mod:`mnn_torch.nn.coding`): the seeded one for a seeded network
        or one trained with model.seed_input (its seed each point's q0), else the plain one."""
        if self.seeded or (self.cfg is not None and coding_for(self.cfg).takes_seed):
            return SEEDED
        return PLAIN

    @property
    def reach(self):
        """The seeded network's :class:`~mnn_torch.data.regions.Reach` (None for other networks)."""
        from ..data.regions import Reach

        return Reach.from_meta(self.domain["region"]) if self.seeded else None

    def in_domain(self, x: Any, z: Any = None, seed: Any = None) -> Tensor:
        """(B,) bool: x (B, x_dim) inside the trained region (planar: the
        sector; URDF arms: the box and, for pose tasks, the orientation cone
        around the home orientation; a seeded network: within the reach of the
        seed's pose (seed (B, n) or (n,), default :attr:`home`), the seed inside
        the limits) and every z (B, r) in the trained z range. All True when
        the solver knows no domain."""
        from ..data.regions import Box, Sector

        x = as_rows("x", x, self.arm.x_dim, None, "cpu")
        z = torch.zeros(len(x), self.arm.r, dtype=torch.float64) if z is None else as_rows("z", z, self.arm.r, len(x), "cpu")
        if self.domain is None:
            return torch.ones(len(x), dtype=torch.bool)
        reg = self.domain["region"]
        lo, hi = self.domain["z_range"]
        if self.seeded:
            s = as_rows("seed", self.home if seed is None else seed, self.arm.n, len(x), "cpu")
            inside = self.reach.contains(self.arm.fk(s), x) & self.arm.within_limits(s)
        elif reg.get("kind", "sector") == "box":
            box = Box(np.asarray(reg["center"], dtype=np.float64), np.asarray(reg["half_size"], dtype=np.float64))
            inside = box.contains(x[:, :3].numpy())
            if self.arm.task == "pose" and reg.get("max_angle_deg") is not None:
                from ..kinematics.rotations import code_rotation

                R = code_rotation(x[:, :9]).numpy()
                R_home = code_rotation(self.arm.fk(self.home)).numpy()
                box = Box(box.center, box.half, R_home, np.radians(reg["max_angle_deg"]))
                inside = inside & box.contains_rotation(R)
            inside = torch.as_tensor(inside)
        else:
            sector = Sector(reg["r_min"], reg["r_max"], np.radians(reg["angle_min_deg"]), np.radians(reg["angle_max_deg"]))
            inside = torch.as_tensor(sector.contains(x.numpy()))
        return inside & ((z >= lo) & (z <= hi)).all(-1)

    def solve(self, x: Any, z: Any = None, seed: Any = None, refine: bool = False, q0: Any = None, *,
              scene: Any = None, margin: Optional[float] = None, self_collision: Optional[bool] = None,
              **kwargs) -> NetworkIKResult:
        """Inverse kinematics for targets x (B, x_dim) or one target (x_dim,); z: (B, r), (r,)
        or None (0).

        Collision checking (URDF arms; :mod:`mnn_torch.collision`): ``self_collision`` (default
        the config's ``arm.collision.self_collision``), ``scene`` (a Scene, a YAML file or its
        mapping; default the config's) and ``margin`` (m, default the config's). With either on,
        an answer is ``reachable`` only when collision-free; one that collides is replaced by a
        free solution of its target where one is found, else its status is ``in_collision``;
        the result's ``clearance`` and ``contact`` say how far and which pair. With a ``lock``
        the answers are checked and marked, not searched.

        seed: (B, n) or (n,) postures, one per target (where the arm is): phi is measured from
        it (q0 = seed) and, on a URDF arm, the answer is the constrained optimum reached
        continuously from it, anywhere in the workspace (:func:`query_seeded`; the result's
        ``route``, ``steps`` and ``restarts`` say how). A seeded network's default seed is
        :attr:`home`. Without a seed a box or planar network answers as :func:`query` with
        q0 (default :attr:`home`). The result's ``in_domain`` marks targets inside the
        training domain. ``lock``: {joint name or index: value}, joints held at those values while
        the others solve the task (:func:`_solve_locked`; always refined). Other keywords go to
        :func:`query` / :func:`query_seeded`.
        """
        x = np.atleast_2d(np.asarray(x.cpu() if isinstance(x, Tensor) else x, dtype=np.float64))
        checker = self.collision_model(scene, margin, self_collision)
        out = self._answer(x, z, seed, refine, q0, **kwargs)
        if checker is not None:
            from ..collision.avoid import avoid

            xt = torch.from_numpy(np.ascontiguousarray(x))
            zt = torch.zeros(len(x), self.arm.r, dtype=torch.float64) if z is None else torch.as_tensor(
                np.asarray(z.cpu() if isinstance(z, Tensor) else z, dtype=np.float64)).expand(len(x), self.arm.r)
            learned = self.starts if self.starts is not None and kwargs.get("learned_starts", True) else None

            def proposals(xr: Tensor) -> Tensor:
                from .starts import propose

                return propose(learned, self.arm, xr)

            avoid(out, checker, xt, zt, search=kwargs.get("lock") is None, proposals=None if learned is None else proposals,
                  tol=kwargs.get("tol", REFINE_TOL))
        return out

    __call__ = solve

    def collision_model(self, scene: Any = None, margin: Optional[float] = None, self_collision: Optional[bool] = None):
        """The :class:`~mnn_torch.collision.CollisionModel` a solve checks with (see :meth:`solve`),
        or None where nothing is checked. ValueError (CollisionError, SceneError) for a bad scene
        or geometry."""
        from ..collision import CollisionModel, Scene, load_scene, scene_from_dict

        cfg = self.collision_config
        want_self = cfg.self_collision if self_collision is None else bool(self_collision)
        if scene is None and cfg.scene is not None:
            scene = resolve_urdf(cfg.scene)
        if not want_self and scene is None:
            return None
        if self.arm.task == "planar":
            raise ValueError("collision checking is for URDF arms, whose links have collision geometry")
        if isinstance(scene, (str, Path)):  # (read again only when the file changed)
            st = Path(scene).stat() if Path(scene).is_file() else None
            files = self.__dict__.setdefault("_scene_files", {})
            key = (str(scene), st and st.st_mtime_ns, st and st.st_size)
            if key not in files:
                files.clear()
                files[key] = load_scene(scene)
            scene = files[key]
        elif isinstance(scene, dict):
            scene = scene_from_dict(scene)
        elif scene is not None and not isinstance(scene, Scene):
            raise ValueError(f"scene must be a Scene, a YAML file or its mapping, got {type(scene).__name__}")
        margin = cfg.margin if margin is None else float(margin)
        cache = self.__dict__.setdefault("_collision", {})
        key = (want_self, scene, margin)
        if key not in cache:
            base = cache.get(want_self)
            if base is None:
                base = cache[want_self] = CollisionModel(self.arm, self_collision=want_self, ignore_pairs=cfg.ignore_pairs)
            if len(cache) > 16:  # a few scenes at a time
                cache.clear()
                cache[want_self] = base
            cache[key] = base.with_scene(scene, margin)
        return cache[key]

    @property
    def collision_config(self):
        """The :class:`~mnn_torch.config.CollisionConfig` a solve checks with by default: the one
        given to :meth:`with_collision`, else the config's ``arm.collision`` (none without a config)."""
        from ..config import CollisionConfig

        given = self.__dict__.get("_collision_config")
        if given is not None:
            return given
        return self.cfg.arm.collision if self.cfg is not None else CollisionConfig()

    def unchecked(self) -> "NetworkIK":
        """This network with collision checking off by default (its answers as without
        ``arm.collision``; a call's ``scene`` or ``self_collision`` still checks)."""
        from ..config import CollisionConfig

        return self.with_collision(CollisionConfig()) if self.collision_config.active() else self

    def with_collision(self, collision) -> "NetworkIK":
        """This network (sharing its model) checking with ``collision`` (a
        :class:`~mnn_torch.config.CollisionConfig`) in place of :attr:`collision_config`."""
        import copy

        out = copy.copy(self)
        out.__dict__.pop("_collision", None)
        out.__dict__.pop("_scene_files", None)
        out._collision_config = collision
        return out

    def _answer(self, x: np.ndarray, z: Any, seed: Any, refine: bool, q0: Any, **kwargs) -> NetworkIKResult:
        """:meth:`solve` before collision checking."""
        if kwargs.get("lock") is not None:
            return self._solve_locked(x, z, seed, q0, **kwargs)
        kwargs.pop("lock", None)
        if seed is not None and q0 is not None:
            raise ValueError("give seed (where the arm is, phi measured from it) or q0, not both")
        if seed is None and self.seeded:
            seed = self.home if q0 is None else q0
        if kwargs.get("solutions") and (seed is None or self.arm.task == "planar"):
            raise ValueError("solutions=K is for seeded solves of a URDF arm: give seed=..., or use a seeded network")
        learned = kwargs.pop("learned_starts", True)
        if seed is not None and self.arm.task != "planar":
            out = query_seeded(self.model, self.arm, x, z, seed=seed, refine=refine, coding=self.coding,
                               reach=self.reach, starts=self.starts if learned and self.seeded else None, **kwargs)
        else:
            q0 = seed if seed is not None else q0
            out = query(self.model, self.arm, x, z=z, q0=self.home if q0 is None else q0, refine=refine,
                        coding=self.coding, **kwargs)
        z_np = None if z is None else np.asarray(z.cpu() if isinstance(z, Tensor) else z, dtype=np.float64)
        z_rows = None if z is None else out.q.new_tensor(z_np).expand(len(x), self.arm.r)
        if self.seeded and out.within_reach is not None:  # (the seeds were checked inside the limits)
            lo, hi = self.domain["z_range"]
            inside = np.ones(len(x), dtype=bool) if z_np is None else \
                np.broadcast_to(((z_np >= lo) & (z_np <= hi)).reshape(-1, self.arm.r).all(-1), (len(x),))
            out.in_domain = (torch.from_numpy(out.within_reach.cpu().numpy() & inside)).to(out.q.device)
        else:
            out.in_domain = self.in_domain(x, None if z_rows is None else z_rows.cpu(),
                                           seed=out.q0.cpu() if self.seeded else None).to(out.q.device)
        if refine and getattr(self.arm, "criteria", None) not in (None, DEFAULT_CRITERIA):
            out.optimum = _optimum(self.arm, out, x)
            _descend(self.arm, out, x, z_rows, kwargs.get("tol", REFINE_TOL))
        return out

    def _solve_locked(self, x: np.ndarray, z: Any, seed: Any, q0: Any, lock: Any, tol: float = REFINE_TOL,
                      max_iter: int = 100, solutions: int = 0, refine: bool = True) -> NetworkIKResult:
        """solve() with joints locked (:mod:`mnn_torch.runtime.lock`): the network's answer from the seed (or
        q0, default :attr:`home`) with its locked joints set, then Newton over the free joints, phi
        and its condition over them measured from the seed; the locked joints exactly at their values."""
        from .lock import parse_lock, solve_locked
        from .seeded import restart_postures

        if self.arm.task == "planar":
            raise ValueError("lock is for URDF arms")
        lock = parse_lock(self.arm, lock)
        if isinstance(solutions, bool) or not isinstance(solutions, int) or solutions < 0:
            raise ValueError(f"solutions must be an int >= 0, got {solutions!r}")
        if z is not None and np.any(np.asarray(z.cpu() if isinstance(z, Tensor) else z, dtype=np.float64) != 0):
            raise ValueError("with lock, z is 0: the optimality condition is over the free joints")
        start = self._answer(x, None, seed, False, q0)
        ref = start.q0.to("cpu", torch.float64).contiguous()
        xt = torch.from_numpy(np.ascontiguousarray(x))
        o = solve_locked(self.arm, lock, xt, start.q.to("cpu", torch.float64), ref, restart_postures(self.arm), tol=tol,
                         max_iter=max_iter, solutions=solutions)
        fk = self.arm.fk(o["q"])
        F = o["F"]
        m = self.arm.m
        zero = torch.zeros(len(x), dtype=torch.float64)
        return NetworkIKResult(
            q=o["q"], q0=ref, residual=o["residual"], reachable=o["status"] == 0, iterations=o["iterations"], nearest=fk,
            fallback=torch.zeros(len(x), dtype=torch.bool), position_error=torch.linalg.vector_norm(F[:, :min(m, 3)], dim=-1),
            z_error=F[:, m:].abs().amax(-1) if F.shape[1] > m else zero, status=o["status"], in_domain=start.in_domain,
            within_reach=start.within_reach,
            solutions=SolutionSet(o["solutions"], o["phi"], o["optimum"], o["count"]) if solutions else None)

    def solve_path(self, x: Any, z: Any = None, seed: Any = None, *, max_joint_step: Optional[float] = None,
                   tol: float = REFINE_TOL, max_iter: int = 100, alternatives: Optional[int] = None,
                   centre: Optional[float] = None, scene: Any = None, margin: Optional[float] = None,
                   self_collision: Optional[bool] = None):
        """A path of targets x (T, x_dim), z (T, r), (r,) or None (0) from ``seed`` (n,) (default
        :attr:`home`) as a joint trajectory: each point seeded by the answer before it, no joint
        moving more than ``max_joint_step`` rad between points (default from the path's spacing),
        breaks named, continuous alternatives on a break (:func:`mnn_torch.runtime.path.solve_path`; a
        seeded network on a URDF arm). Returns a :class:`~mnn_torch.runtime.path.PathResult`. With
        collision checking (as :meth:`solve`) every point is checked and marked, not searched: its
        ``clearance`` and ``contact``, and ``in_collision`` for a reachable point that collides."""
        from .path import ALTERNATIVES, CENTRE, solve_path

        if not self.seeded or self.arm.task == "planar":
            raise ValueError("paths are solved by a seeded network of a URDF arm (data.region.kind: seeded)")
        if seed is not None and np.ndim(seed.cpu() if isinstance(seed, Tensor) else seed) != 1:
            raise ValueError(f"seed must be one posture of {self.arm.n} joints (the arm at the path's start)")
        x, z, s = query_rows(self.model, self.arm, x, z, self.home if seed is None else seed, "auto", 1, tol, name="seed")
        if not len(x):
            raise ValueError("the path has no point")
        checker = self.collision_model(scene, margin, self_collision)
        out = solve_path(self.model, self.arm, x.cpu(), z.cpu(), s[0].cpu(), reach=self.reach, max_joint_step=max_joint_step,
                         tol=tol, max_iter=max_iter, alternatives=ALTERNATIVES if alternatives is None else alternatives,
                         centre=CENTRE if centre is None else centre)
        if checker is not None:
            from ..collision.avoid import flag

            flag(out, checker)
        return out

    def init_state(self, batch: int = 1):
        """The zero memory state for :meth:`step` (a sequence start)."""
        return self.model.init_state(batch)

    @torch.no_grad()
    def step(self, x: Any, z: Any = None, *, seed: Any = None, state=None):
        """One streaming query (a control loop's call): the network alone, no refinement.

        x: (B, x_dim) or (x_dim,), z: (B, r), (r,) or None (0). A memory network carries
        its state: ``state`` from the last call (None: the zero state). A seeded network
        takes ``seed`` instead, (B, n) or (n,): the measured posture, phi measured from it
        (default :attr:`home`); its state stays empty. Returns ``(q (B, n) float64, state)``.
        """
        p = model_param(self.model)
        x = torch.as_tensor(np.atleast_2d(np.asarray(x, dtype=np.float64)), dtype=torch.float64)
        z = torch.zeros(len(x), self.arm.r, dtype=torch.float64) if z is None else \
            torch.as_tensor(np.asarray(z, dtype=np.float64), dtype=torch.float64).expand(len(x), self.arm.r)
        if self.coding.takes_seed:
            from ..nn.coding import answer
            from .seeded import check_seeds

            s = as_rows("seed", self.home if seed is None else seed, self.arm.n, len(x), "cpu")
            check_seeds(self.arm, s)
            return answer(self.model, self.coding, self.arm, x, z, s), ()
        if seed is not None:
            raise ValueError("this network does not take a seed (it was not trained on a seeded region)")
        x, z = x.to(device=p.device, dtype=p.dtype), z.to(device=p.device, dtype=p.dtype)
        if state is None:
            state = self.model.init_state(len(x))
        u, base = self.coding.encode(self.arm, x, z)
        y, state = self.model.step(u, state)
        return self.coding.decode(y, base), state

    def export(self, path: str | Path, fmt: Optional[str] = None, dtype: str = "float32", check: bool = True):
        """Write the network (``fmt``: onnx, torchscript or numpy; default from the extension) with
        its metadata. Returns the ExportInfo.

        A box or planar network is the single step (inputs u and the memory state,
        :mod:`mnn_torch.export`); ``check`` runs 50 steps against ``model.step``. A seeded network
        answers q from (x, z, seed), its input coding inside the file
        (:mod:`mnn_torch.export.seeded`; ExportError for a criterion other than displacement);
        ``check`` compares 64 seeds inside the limits and targets within the reach of their poses
        with the torch path (the coding, then the model). ExportError beyond 1e-4 (float32) / 1e-9."""
        from ..export.step import ExportError, check_export, export_metadata, export_model, format_for
        from ..export.seeded import check_seeded_export, export_seeded, seeded_metadata

        fmt = fmt or format_for(path)
        if self.coding.takes_seed and not self.seeded:
            # its inputs are the seeded coding of (q0, x, z); the seeded exports cover URDF arms
            raise ExportError(f"{path}: this network takes the seed as an input; exports of such a planar network "
                              "are not written (use NetworkIK.solve(x, seed=...) or step(x, seed=...))")
        if self.seeded:
            meta = seeded_metadata(self.model, self.arm, self.info)
            info = export_seeded(self.model, self.arm, fmt, path, dtype, meta=meta)
        else:
            info = export_model(self.model, fmt, path, dtype, meta=export_metadata(self.model, self.info))
        if check:
            if self.seeded:
                diff = check_seeded_export(self.model, self.arm, info, reach=self.reach, z_range=self.domain["z_range"])
                against = "the torch path (the seeded coding, then the model)"
            else:
                diff, against = check_export(self.model, info), "model.step"
            limit = 1e-4 if info.dtype == "float32" else 1e-9
            if not diff <= limit:
                raise ExportError(f"{path}: the export differs from {against} by {diff:.3g} (> {limit:g})")
        return info


def _descend(arm, out: NetworkIKResult, x: np.ndarray, z: Optional[Tensor], tol: float) -> None:
    """The refined rows that stopped on a stationary point of phi that is no minimum (``optimum``
    -1: g = 0 holds at maxima and saddles too, and a network trained on a map with jumps may
    answer between two minima, near the maximum that parts them): on an arm with one redundant
    degree each walks its self-motion manifold from there both ways, downhill only
    (:func:`trace_best`, at most :data:`DESCENT_LENGTH` rad each way in :data:`DESCENT_STEP` steps),
    and Newton (the refinement's stall rule) starts again from the walk's best sample. The new
    answer replaces the old where it converged inside the limits to a minimum of lower phi; its
    iterations are added, ``out.descended`` marks it."""
    from ..solve.pose import optimum_kind
    from ..solve.selfmotion import trace_best

    out.descended = torch.zeros(len(out), dtype=torch.bool, device=out.q.device)
    optimum = out.optimum.cpu()
    rows = torch.nonzero((optimum == -1) & out.reachable.cpu())[:, 0]
    if arm.r != 1 or not len(rows):
        return
    q_old, q0 = out.q.cpu().to(torch.float64)[rows], out.q0.cpu().to(torch.float64)[rows]
    xr = torch.as_tensor(x, dtype=torch.float64)[rows]
    zr = torch.zeros(len(rows), 1, dtype=torch.float64) if z is None else z.cpu().to(torch.float64)[rows]
    start = trace_best(arm, xr, q_old, q0, step=DESCENT_STEP, length=DESCENT_LENGTH, downhill=True).q
    sol = solve_extended(arm, xr, start, q0=q0, z=zr, tol=tol, stall_patience=REFINE_STALL)
    ok = sol.converged & sol.within_limits
    kind = torch.zeros_like(optimum[rows])
    if bool(ok.any()):
        kind[ok] = optimum_kind(arm, sol.q[ok], q0[ok], xr[ok])
    take = ok & (kind == 1) & (arm.criterion(sol.q, q0) < arm.criterion(q_old, q0))
    if not bool(take.any()):
        return
    at = rows[take].to(out.q.device)
    out.q[at] = sol.q[take].to(out.q)
    out.optimum[at] = 1
    out.descended[at] = True
    out.iterations[at] += sol.iterations[take].to(out.iterations)
    out.nearest[at] = sol.fk[take].to(out.nearest)
    out.residual[at], out.position_error[at], out.z_error[at] = residual_figures(arm, sol.F[take].to(out.residual))


def _optimum(arm, out: NetworkIKResult, x: np.ndarray) -> Tensor:
    """:func:`~mnn_torch.solve.pose.optimum_kind` of the reachable rows of a refined result (0 elsewhere)."""
    from ..solve.pose import optimum_kind

    kind = torch.zeros(len(out), dtype=torch.int64)
    ok = out.reachable.cpu()
    if bool(ok.any()):
        q, q0 = out.q.cpu().to(torch.float64), out.q0.cpu().to(torch.float64)
        kind[ok] = optimum_kind(arm, q[ok], q0[ok], torch.as_tensor(x, dtype=torch.float64)[ok])
    return kind.to(out.q.device)


def load_network_ik(ckpt: str | Path, device: str = "cpu", dtype: Optional[str] = None) -> NetworkIK:
    """A :class:`NetworkIK` from a training checkpoint (network, arm and home posture).

    ``dtype`` ("float32"/"float64") overrides the stored one for the network;
    the Newton refinement is always float64.
    """
    from ..checkpoint import load_model

    model, info, cfg, starts = load_model(ckpt, device=device, dtype=dtype, with_starts=True)
    arm = make_arm(cfg.arm)
    meta = info.get("dataset", {}).get("train", {}) or {}
    home = meta.get("home") or cfg.data.home
    domain = {"region": meta["region"], "z_range": meta["z_range"]} if "region" in meta and "z_range" in meta else None
    if starts is not None:
        from ..checkpoint import CheckpointError
        from .starts import starts_from_state

        try:
            starts = starts_from_state(info["starts"], starts, arm).to(device)
        except (KeyError, TypeError, ValueError, RuntimeError) as e:
            raise CheckpointError(f"{ckpt}: the starts network it carries is not usable: {e}") from None
    return NetworkIK(model, arm, home=home, info=info, cfg=cfg, domain=domain, starts=starts)
