"""Performance figures of the implementation, measured in one run (`mnn bench`): :func:`run_bench`
runs the sections asked for and :func:`figures` flattens their headline figures.

The sections: the planar ones (:mod:`.planar`: recurrence, batched IK, hybrid Newton, streaming
latency, dataset build, animations, and :mod:`.ddp`, data-parallel training), the Panda pose task
(:mod:`.spatial`), the whole workspace (:mod:`.workspace`), the criteria (:mod:`.criteria`), the
paths (:mod:`.paths`) and collision-free solving (:mod:`.collision`). All run on the CPU this
runs on; machine info is part of the result. ``quick=True`` shrinks every size so the run takes
a few seconds (for CI; its numbers are not meaningful as performance figures).
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable, Optional, Sequence

import torch

from .common import machine_info
from .criteria import bench_criteria, criteria_figures
from .planar import run_planar
from .spatial import spatial_section
from .workspace import seeded_network, workspace_figures, workspace_section


def run_bench(quick: bool = False, ckpt: Optional[str | Path] = None,
              progress: Optional[Callable[[str], None]] = None, threads: Optional[int] = None,
              spatial: bool = False, spatial_ckpt: Optional[str | Path] = None, planar: bool = True,
              workspace: bool = False, workspace_ckpt: Optional[str | Path] = None, criteria: bool = False,
              criteria_ckpts: Sequence[str | Path] = (), paths: bool = False,
              paths_ckpt: Optional[str | Path] = None, collision: bool = False,
              collision_ckpt: Optional[str | Path] = None) -> dict:
    """All figures of the module docstring in one run. Returns one flat-ish dict.

    ``threads`` sets torch's intra-op thread count for the run (restored
    after); None keeps torch's default. On a machine that is busy with other
    work (``machine.load_average_1m`` above the core count), multi-threaded
    kernels can be many times slower than single-threaded ones, because a
    parallel region waits for its slowest, descheduled thread; ``busy`` flags it.

    ``workspace`` (or a ``workspace_ckpt``, a seeded Panda checkpoint such as
    configs/panda-workspace.yaml's) adds the ``workspace`` section (:func:`~.workspace.bench_workspace`);
    ``criteria`` (or ``criteria_ckpts``, box pose networks trained with joint_limits or
    manipulability) the ``criteria`` section (:func:`~.criteria.bench_criteria`); ``paths`` the ``paths``
    section (:func:`~.paths.bench_paths`; ``paths_ckpt`` its seeded Panda network,
    else the workspace checkpoint's, else one trained as the workspace section's); ``collision`` (or
    ``collision_ckpt``, a seeded Panda network) the ``collision`` section
    (:func:`~.collision.bench_collision`; else one trained as the workspace section's).
    """
    if threads is not None and (isinstance(threads, bool) or not isinstance(threads, int) or threads < 1):
        raise ValueError(f"threads must be a positive int, got {threads!r}")
    before = torch.get_num_threads()
    if threads is not None:
        torch.set_num_threads(threads)
    try:
        if planar:
            result = run_planar(quick, ckpt, progress)
        else:
            result = {"quick": bool(quick), "machine": machine_info()}
            result.update({k: v for k, v in result["machine"].items() if k in ("cores", "torch", "torch_threads")})
            load = result["machine"]["load_average_1m"]
            result["busy"] = bool(load is not None and load > (result["machine"]["cores_usable"] or 1))
        if spatial or spatial_ckpt is not None:
            result.update(spatial_section(quick, spatial_ckpt, progress or (lambda name: None)))
        if workspace or workspace_ckpt is not None:
            result.update(workspace_section(quick, workspace_ckpt, progress or (lambda name: None)))
        if paths or paths_ckpt is not None:
            result["paths"] = _paths_section(quick, paths_ckpt or workspace_ckpt, progress or (lambda name: None))
        if collision or collision_ckpt is not None:
            result["collision"] = _collision_section(quick, collision_ckpt, progress or (lambda name: None))
        if criteria or criteria_ckpts:
            (progress or (lambda name: None))("criteria")
            result["criteria"] = bench_criteria(24 if quick else 1000, ckpts=criteria_ckpts)
        return result
    finally:
        torch.set_num_threads(before)


def figures(result: dict) -> dict:
    """The numeric top-level figures (for tables and finiteness checks), and the headline
    figures of the workspace section (:func:`~.workspace.workspace_figures`) when it ran."""
    out = {k: v for k, v in result.items() if isinstance(v, (int, float)) and not isinstance(v, bool)}
    if isinstance(result.get("workspace"), dict):
        out.update(workspace_figures(result["workspace"]))
    if isinstance(result.get("criteria"), dict):
        out.update(criteria_figures(result["criteria"]))
    if isinstance(result.get("paths"), dict):
        from .paths import paths_figures

        out.update(paths_figures(result["paths"]))
    if isinstance(result.get("collision"), dict):
        from .collision import collision_figures

        out.update(collision_figures(result["collision"]))
    return out


def _paths_section(quick: bool, ckpt, say) -> dict:
    from .paths import bench_paths

    ik, src = seeded_network(ckpt, say, "paths")
    out = bench_paths(ik, quick=quick, say=say)
    out["model"] = src
    return out


def _collision_section(quick: bool, ckpt, say) -> dict:
    from .collision import bench_collision

    ik, src = seeded_network(ckpt, say, "collision")
    out = bench_collision(ik, quick=quick, say=say)
    out["model"] = src
    return out
