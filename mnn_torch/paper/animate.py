"""Animations of the E3 runs (paper section 4, Figs. 6-8): the arm following the path.

:func:`animate_case` writes an animated GIF of one case, one panel per
controller: the arm's links, the desired path, the end-effector trace so far
and, in a zoomed inset, the path region where the deviations live. Frames are
the control samples decimated to at most ``max_frames`` (:func:`frame_indices`).
:func:`filmstrip_case` writes the still version for places that do not play
animations: one row per controller, ``columns`` instants of the run.

Both use matplotlib (Agg backend; the GIF through matplotlib.animation's
Pillow writer, the static parts drawn once and the moving ones blitted on
them for each frame) and write through :func:`~mnn_torch.io.atomic_write`.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Mapping, Optional, Union

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402
from matplotlib.animation import PillowWriter  # noqa: E402

from ..io import atomic_write  # noqa: E402
from ..kinematics.planar import PlanarArm  # noqa: E402

__all__ = ["frame_indices", "animate_case", "filmstrip_case"]

PathLike = Union[str, Path]


def frame_indices(steps: int, max_frames: int = 250) -> np.ndarray:
    """Control samples shown as frames: every k-th of ``steps`` (k the smallest
    stride giving at most ``max_frames``), the last sample always included.
    Returns: increasing int indices in [0, steps)."""
    if steps < 1:
        raise ValueError(f"need at least one recorded step, got {steps}")
    if max_frames < 2:
        raise ValueError(f"max_frames must be >= 2, got {max_frames}")
    stride = max(1, math.ceil((steps - 1) / (max_frames - 1)))
    idx = np.arange(0, steps, stride)
    if idx[-1] != steps - 1:
        idx = np.append(idx, steps - 1)
    return idx


def _prepare(arm: PlanarArm, traces: Mapping) -> tuple:
    """Joint positions (T_i, n + 1, 2) per run, the longest run's desired path and times."""
    names = list(traces)
    if not names:
        raise ValueError("need at least one run to draw")
    pts = {k: arm.joint_positions(torch.as_tensor(traces[k].q, dtype=torch.float64)).numpy() for k in names}
    longest = max(names, key=lambda k: len(traces[k].t))
    return names, pts, traces[longest].x_des, traces[longest].t


def _boxes(arm: PlanarArm, xd: np.ndarray, pts: Mapping) -> tuple:
    """The whole-arm box (base and reach) and the zoom box around the path."""
    from .plots import axis_limits

    r = float(sum(arm.lengths))
    allp = np.concatenate([p.reshape(-1, 2) for p in pts.values()] + [xd, np.zeros((1, 2))])
    allp = allp[np.isfinite(allp).all(-1)]
    lo = np.maximum(allp.min(0), -r) - 0.1
    hi = np.minimum(allp.max(0), r) + 0.1
    c, h = (lo + hi) / 2, float(np.max(hi - lo)) / 2
    full = ((c[0] - h, c[0] + h), (c[1] - h, c[1] + h))
    zoom = axis_limits(xd[np.isfinite(xd).all(-1)], [p[:, -1] for p in pts.values()])
    return full, zoom


def _grid(count: int) -> tuple:
    cols = min(count, 4)
    return (count + cols - 1) // cols, cols


def _title(name: str, unstable: Mapping) -> tuple:
    flag = unstable.get(name)
    if not flag:
        return name, "black"
    return name + " (unstable" + (f": {flag})" if isinstance(flag, str) else ")"), "tab:red"


def animate_case(
    arm: PlanarArm,
    traces: Mapping,
    path: PathLike,
    title: str = "",
    unstable: Optional[Mapping] = None,
    max_frames: int = 250,
    fps: int = 25,
    dpi: int = 60,
) -> Path:
    """One case as an animated GIF: one panel per controller.

    traces: name -> :class:`~mnn_torch.paper.control.plant.SimResult` (q (T, n),
    x_des (T, 2), t (T,)). A run that stopped early stays at its last state.
    Frames: :func:`frame_indices` (longest T, max_frames). Returns the path.
    """
    unstable = dict(unstable or {})
    names, pts, xd, times = _prepare(arm, traces)
    idx = frame_indices(len(times), max_frames)
    (fx, fy), (zx, zy) = _boxes(arm, xd, pts)
    rows, cols = _grid(len(names))
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 3.4 * rows), dpi=dpi, squeeze=False, layout="constrained")
    for ax in axes.flat[len(names):]:
        ax.set_visible(False)
    links, traces_l, zlinks, ztraces = {}, {}, {}, {}
    for ax, name in zip(axes.flat, names):
        ax.set_xlim(fx)
        ax.set_ylim(fy)
        ax.set_aspect("equal")
        ax.set_xticks([])
        ax.set_yticks([])
        text, color = _title(name, unstable)
        ax.set_title(text, color=color, fontsize=9)
        ax.plot(xd[:, 0], xd[:, 1], "k--", lw=1)
        links[name], = ax.plot([], [], "-o", color="tab:gray", lw=2, ms=3)
        traces_l[name], = ax.plot([], [], color="tab:blue", lw=1)
        inset = ax.inset_axes([0.02, 0.58, 0.4, 0.4])  # upper left: the arm reaches up and right
        inset.set_xlim(zx)
        inset.set_ylim(zy)
        inset.set_aspect("equal")
        inset.set_xticks([])
        inset.set_yticks([])
        inset.plot(xd[:, 0], xd[:, 1], "k--", lw=1)
        zlinks[name], = inset.plot([], [], "-", color="tab:gray", lw=1.5)
        ztraces[name], = inset.plot([], [], color="tab:blue", lw=1)
    clock = fig.suptitle(title, fontsize=10)

    def draw(frame: int):
        k = int(idx[frame])
        for name in names:
            p = pts[name]
            j = min(k, len(p) - 1)
            # the trace through the frame samples up to now (what the eye can resolve)
            ee = p[np.append(idx[idx < j], j), -1]
            links[name].set_data(p[j, :, 0], p[j, :, 1])
            zlinks[name].set_data(p[j, :, 0], p[j, :, 1])
            traces_l[name].set_data(ee[:, 0], ee[:, 1])
            ztraces[name].set_data(ee[:, 0], ee[:, 1])
        clock.set_text(f"{title}   t = {times[k]:.2f} s")

    dynamic = [*links.values(), *traces_l.values(), *zlinks.values(), *ztraces.values(), clock]
    for a in dynamic:
        a.set_animated(True)
    fig.canvas.draw()  # the static parts and the layout, once
    fig.set_layout_engine("none")
    background = fig.canvas.copy_from_bbox(fig.bbox)

    path = Path(path)
    writer = _CanvasPillowWriter(fps=fps)
    try:
        with writer.saving(fig, path, dpi):
            for frame in range(len(idx)):
                draw(frame)
                fig.canvas.restore_region(background)
                for a in dynamic:
                    fig.draw_artist(a)
                writer.grab_frame()
    finally:
        plt.close(fig)
    return path


class _CanvasPillowWriter(PillowWriter):
    """matplotlib's Pillow GIF writer, grabbing the canvas as it is (blitted)
    instead of re-rendering the whole figure for every frame, and writing the
    GIF through :func:`~mnn_torch.io.atomic_write`."""

    def grab_frame(self, **savefig_kwargs):
        from PIL import Image

        w, h = self.fig.canvas.get_width_height()
        self._frames.append(Image.frombuffer("RGBA", (w, h), bytes(self.fig.canvas.buffer_rgba()), "raw", "RGBA", 0, 1))

    def finish(self):
        first, rest = self._frames[0], self._frames[1:]
        atomic_write(self.outfile, lambda f: first.save(f, format="GIF", save_all=True, append_images=rest,
                                                        duration=int(1000 / self.fps), loop=0))


def filmstrip_case(
    arm: PlanarArm,
    traces: Mapping,
    path: PathLike,
    title: str = "",
    unstable: Optional[Mapping] = None,
    columns: int = 6,
    dpi: int = 80,
) -> Path:
    """The still of :func:`animate_case`: one row per controller, ``columns``
    equally spaced instants of the longest run (the arm, the desired path and
    the trace so far). Returns the path."""
    unstable = dict(unstable or {})
    names, pts, xd, times = _prepare(arm, traces)
    idx = frame_indices(len(times), columns)
    (fx, fy), _ = _boxes(arm, xd, pts)
    fig, axes = plt.subplots(len(names), len(idx), figsize=(1.8 * len(idx), 1.9 * len(names)), squeeze=False, layout="constrained")
    for r, name in enumerate(names):
        p = pts[name]
        text, color = _title(name, unstable)
        axes[r, 0].set_ylabel(text, color=color, fontsize=8)
        for c, k in enumerate(idx):
            ax = axes[r, c]
            j = min(int(k), len(p) - 1)
            ax.plot(xd[:, 0], xd[:, 1], "k--", lw=0.8)
            ax.plot(p[: j + 1, -1, 0], p[: j + 1, -1, 1], color="tab:blue", lw=0.8)
            ax.plot(p[j, :, 0], p[j, :, 1], "-o", color="tab:gray", lw=1.5, ms=2)
            ax.set_xlim(fx)
            ax.set_ylim(fy)
            ax.set_aspect("equal")
            ax.set_xticks([])
            ax.set_yticks([])
            if r == 0:
                ax.set_title(f"t = {times[int(k)]:.2f} s", fontsize=8)
    fig.suptitle(title, fontsize=10)
    path = Path(path)
    try:
        atomic_write(path, lambda f: fig.savefig(f, dpi=dpi, format="png"))
    finally:
        plt.close(fig)
    return path
