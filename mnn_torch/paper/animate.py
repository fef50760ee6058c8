"""Animations of the E3 runs (paper section 4, Figs. 6-8): the arm following the path.

:func:`animate_case` writes an animated GIF of one case, one panel per
controller: the arm's links, the desired path, the end-effector trace so far
and, in a zoomed inset, the path region where the deviations live. Frames are
the control samples decimated to at most ``max_frames`` (:func:`frame_indices`).
:func:`filmstrip_case` writes the still version for places that do not play
animations: one row per controller, ``columns`` instants of the run.

:func:`animate_chain` and :func:`filmstrip_chain` are the same two for a
spatial (URDF) arm, :class:`~mnn_torch.kinematics.chain.SerialChain`, in a 3D
view (the circle runs of paper.md section 5): the links as a polyline through
the chain's frames, its shadow on the floor of the box (a depth cue), the
desired tip path and the tip's trace, every panel in the same equal-aspect
box seen from the same angle.

All use matplotlib (Agg backend; the GIF through matplotlib.animation's
Pillow writer, the static parts drawn once and the moving ones blitted on
them for each frame) and write through :func:`~mnn_torch.io.atomic_write`.
A 3D view blits as well as a flat one while it stays fixed: its projection
is computed by the one full draw and every moving line is projected with it.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Mapping, Optional, Sequence, Union

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402
from matplotlib.animation import PillowWriter  # noqa: E402
from matplotlib.ticker import NullFormatter  # noqa: E402

from ..io import atomic_write  # noqa: E402
from ..kinematics.chain import SerialChain  # noqa: E402
from ..kinematics.planar import PlanarArm  # noqa: E402

__all__ = ["frame_indices", "animate_case", "filmstrip_case", "animate_chain", "filmstrip_chain"]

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


def _case_artists(ax, name: str, xd: np.ndarray, full: tuple, zoom: tuple, unstable: Mapping) -> tuple:
    """One controller's panel of :func:`animate_case`, the static parts drawn: returns its moving
    lines (the links, the trace, and the same two in the zoomed inset)."""
    (fx, fy), (zx, zy) = full, zoom
    ax.set_xlim(fx)
    ax.set_ylim(fy)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    text, color = _title(name, unstable)
    ax.set_title(text, color=color, fontsize=9)
    ax.plot(xd[:, 0], xd[:, 1], "k--", lw=1)
    link, = ax.plot([], [], "-o", color="tab:gray", lw=2, ms=3)
    trace, = ax.plot([], [], color="tab:blue", lw=1)
    inset = ax.inset_axes([0.02, 0.58, 0.4, 0.4])  # upper left: the arm reaches up and right
    inset.set_xlim(zx)
    inset.set_ylim(zy)
    inset.set_aspect("equal")
    inset.set_xticks([])
    inset.set_yticks([])
    inset.plot(xd[:, 0], xd[:, 1], "k--", lw=1)
    zlink, = inset.plot([], [], "-", color="tab:gray", lw=1.5)
    ztrace, = inset.plot([], [], color="tab:blue", lw=1)
    return link, trace, zlink, ztrace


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
    full, zoom = _boxes(arm, xd, pts)
    rows, cols = _grid(len(names))
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 3.4 * rows), dpi=dpi, squeeze=False, layout="constrained")
    for ax in axes.flat[len(names):]:
        ax.set_visible(False)
    links, traces_l, zlinks, ztraces = {}, {}, {}, {}
    for ax, name in zip(axes.flat, names):
        links[name], traces_l[name], zlinks[name], ztraces[name] = _case_artists(ax, name, xd, full, zoom, unstable)
    clock = fig.suptitle(title, fontsize=10)

    def draw(k: int):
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
    return _write_gif(fig, Path(path), fps, dpi, dynamic, idx, draw)


def _write_gif(fig, path: Path, fps: int, dpi: int, dynamic: list, idx: np.ndarray, draw) -> Path:
    """One GIF frame per sample k of ``idx``: ``draw(k)`` updates the ``dynamic`` artists, which are
    blitted over the static parts (drawn once, the layout then frozen). Closes ``fig``."""
    for a in dynamic:
        a.set_animated(True)
    fig.canvas.draw()  # the static parts and the layout (3D: each panel's projection), once
    fig.set_layout_engine("none")
    background = fig.canvas.copy_from_bbox(fig.bbox)
    writer = _CanvasPillowWriter(fps=fps)
    try:
        with writer.saving(fig, path, dpi):
            for k in idx:
                draw(int(k))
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
    GIF through :func:`~mnn_torch.io.atomic_write`.

    Every frame is mapped to one palette, made from the last frame: that frame
    holds every colour the animation shows (the static parts, each arm, the
    whole traces). Pillow's own quantizing of each RGBA frame takes about five
    times as long (measured 2.4 s against 0.5 s for a planar E3 GIF of 228
    frames)."""

    def grab_frame(self, **savefig_kwargs):
        from PIL import Image

        w, h = self.fig.canvas.get_width_height()
        frame = Image.frombuffer("RGBA", (w, h), bytes(self.fig.canvas.buffer_rgba()), "raw", "RGBA", 0, 1)
        self._frames.append(frame.convert("RGB"))  # the figure is opaque

    def finish(self):
        from PIL import Image

        palette = self._frames[-1].quantize(256, dither=Image.Dither.NONE)
        frames = [f.quantize(palette=palette, dither=Image.Dither.NONE) for f in self._frames]
        first, rest = frames[0], frames[1:]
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


# ------------------------------------------------------------ spatial (URDF) arms
def _prepare_chain(arm: SerialChain, traces: Mapping) -> tuple:
    """Per run the chain's frames (T_i, n + 2, 3) (``arm.frames``: base, joint origins,
    tip), and the longest run's desired tip path (T, 3) and times (T,).
    Raises ValueError for no run, an arm without 3D frames or a run of the wrong shape."""
    names = list(traces)
    if not names:
        raise ValueError("need at least one run to draw")
    if not callable(getattr(arm, "frames", None)):
        raise ValueError(f"a 3D animation needs a spatial arm with frames(q) (a SerialChain), got {type(arm).__name__}")
    pts = {}
    for k in names:
        q = np.asarray(traces[k].q, dtype=np.float64)
        xd = np.asarray(traces[k].x_des)
        if q.ndim != 2 or len(q) < 1 or q.shape[1] != arm.n or len(traces[k].t) != len(q):
            raise ValueError(f"run {k!r}: q must be (T, {arm.n}) with T >= 1 and one time per row, got {q.shape}")
        if xd.ndim != 2 or xd.shape[1] < 3:
            raise ValueError(f"run {k!r}: x_des must be (T, x_dim >= 3) (the tip position first), got {xd.shape}")
        pts[k] = arm.frames(torch.from_numpy(q)).numpy()
        if pts[k].shape[-1] != 3:
            raise ValueError(f"a 3D animation needs frames in 3D, got {pts[k].shape[-1]} coordinates")
    longest = max(names, key=lambda k: len(traces[k].t))
    return names, pts, np.asarray(traces[longest].x_des, dtype=np.float64)[:, :3], np.asarray(traces[longest].t)


def _cube(xd: np.ndarray, pts: Mapping) -> np.ndarray:
    """An equal-sided box around the base, every frame of every run and the desired path.
    Returns: (3, 2) lower and upper limit per axis."""
    allp = np.concatenate([p.reshape(-1, 3) for p in pts.values()] + [xd, np.zeros((1, 3))])
    allp = allp[np.isfinite(allp).all(-1)]
    lo, hi = allp.min(0), allp.max(0)
    c = (lo + hi) / 2
    h = max(float(np.max(hi - lo)) / 2 * 1.05, 1e-3)  # 5 % air; a box for a single point too
    return np.stack([c - h, c + h], axis=-1)


def _panel_3d(ax, box: np.ndarray, view: Sequence[float], xd: np.ndarray) -> None:
    """The fixed part of one 3D panel: the box, the view, bare axes and the desired path (dashed)."""
    ax.set_xlim(*box[0])
    ax.set_ylim(*box[1])
    ax.set_zlim(*box[2])
    ax.set_box_aspect((1, 1, 1), zoom=1.15)
    ax.view_init(elev=view[0], azim=view[1])
    for axis in (ax.xaxis, ax.yaxis, ax.zaxis):
        axis.set_major_formatter(NullFormatter())  # the grid gives the scale; numbers would crowd a small panel
        axis.set_pane_color((0.95, 0.95, 0.95, 1.0))
    ax.plot(xd[:, 0], xd[:, 1], xd[:, 2], "k--", lw=1)


def _chain_artists(ax, lw: float = 2.0, ms: float = 3.0) -> tuple:
    """The moving lines of one panel: links (gid "links"), their floor shadow, the tip trace."""
    links, = ax.plot([], [], [], "-o", color="tab:gray", lw=lw, ms=ms, gid="links")
    shadow, = ax.plot([], [], [], "-", color="0.8", lw=lw * 0.75, gid="shadow")
    trace, = ax.plot([], [], [], color="tab:blue", lw=1, gid="trace")
    return links, shadow, trace


def _pose_chain(artists: tuple, p: np.ndarray, j: int, floor: float) -> None:
    """Set the lines of one panel to sample j of a run's frames p (T, n + 2, 3): the
    posture, its shadow at z = floor and the tip trace through samples 0..j."""
    links, shadow, trace = artists
    f = p[j]
    links.set_data_3d(f[:, 0], f[:, 1], f[:, 2])
    shadow.set_data_3d(f[:, 0], f[:, 1], np.full(len(f), floor))
    tip = p[: j + 1, -1]
    trace.set_data_3d(tip[:, 0], tip[:, 1], tip[:, 2])


def animate_chain(
    arm: SerialChain,
    traces: Mapping,
    path: PathLike,
    title: str = "",
    unstable: Optional[Mapping] = None,
    max_frames: int = 120,
    fps: int = 20,
    dpi: int = 60,
    view: Sequence[float] = (25.0, -60.0),
) -> Path:
    """A spatial arm's runs as an animated GIF: one 3D panel per controller.

    arm: a :class:`~mnn_torch.kinematics.chain.SerialChain` (anything with
    ``n`` and ``frames(q) -> (..., n + 2, 3)``). traces: name ->
    :class:`~mnn_torch.paper.control.plant.SimResult` (t (T,), q (T, n),
    x_des (T, x_dim), its first three entries the tip position). Runs may have
    different lengths; one that stopped early holds its last posture. Frames:
    :func:`frame_indices` (longest T, max_frames); a 3D panel costs more to
    draw than a flat one, hence fewer frames than :func:`animate_case`. The
    trace is the tip through every control sample up to the frame's.
    view: (elevation, azimuth) in degrees, the same for every panel.
    Raises ValueError for no run or an arm / run not drawable in 3D.
    Returns the path.
    """
    unstable = dict(unstable or {})
    names, pts, xd, times = _prepare_chain(arm, traces)
    idx = frame_indices(len(times), max_frames)
    box = _cube(xd, pts)
    rows, cols = _grid(len(names))
    w, h, top = 3.0 * cols, 3.1 * rows + 0.45, 0.45  # inches; the top strip holds the clock
    fig = plt.figure(figsize=(w, h), dpi=dpi)
    fig.subplots_adjust(left=0, right=1, bottom=0, top=1 - top / h, wspace=0, hspace=0.08)
    moving = {}
    for i, name in enumerate(names):
        ax = fig.add_subplot(rows, cols, i + 1, projection="3d")
        _panel_3d(ax, box, view, xd)
        text, color = _title(name, unstable)
        ax.set_title(text, color=color, fontsize=9, pad=0)
        moving[name] = _chain_artists(ax)
    clock = fig.suptitle(title, fontsize=10, y=1 - 0.04 / h, va="top")

    dynamic = [a for arts in moving.values() for a in arts] + [clock]

    def draw(k: int):
        for name in names:
            _pose_chain(moving[name], pts[name], min(k, len(pts[name]) - 1), box[2, 0])
        clock.set_text(f"{title}   t = {times[k]:.2f} s")

    return _write_gif(fig, Path(path), fps, dpi, dynamic, idx, draw)


def filmstrip_chain(
    arm: SerialChain,
    traces: Mapping,
    path: PathLike,
    title: str = "",
    unstable: Optional[Mapping] = None,
    columns: int = 5,
    dpi: int = 80,
    view: Sequence[float] = (25.0, -60.0),
) -> Path:
    """The still of :func:`animate_chain`: one row per controller, ``columns``
    instants of the longest run (:func:`frame_indices`), each a 3D panel with
    the arm, the desired path and the trace so far, in one box and view.
    Raises ValueError as :func:`animate_chain`. Returns the path (a PNG)."""
    unstable = dict(unstable or {})
    names, pts, xd, times = _prepare_chain(arm, traces)
    idx = frame_indices(len(times), columns)
    box = _cube(xd, pts)
    rows, cols = len(names), len(idx)
    w, h, top, left = 1.9 * cols + 0.4, 1.9 * rows + 0.5, 0.5, 0.4  # inches; row labels on the left
    fig = plt.figure(figsize=(w, h))
    fig.subplots_adjust(left=left / w, right=1, bottom=0, top=1 - top / h, wspace=0, hspace=0.05)
    for r, name in enumerate(names):
        text, color = _title(name, unstable)
        for c, k in enumerate(idx):
            ax = fig.add_subplot(rows, cols, r * cols + c + 1, projection="3d")
            _panel_3d(ax, box, view, xd)
            _pose_chain(_chain_artists(ax, lw=1.5, ms=2), pts[name], min(int(k), len(pts[name]) - 1), box[2, 0])
            if r == 0:
                ax.set_title(f"t = {times[int(k)]:.2f} s", fontsize=8, pad=0)
            if c == 0:
                ax.text2D(-0.04, 0.5, text.replace(" (", "\n("), color=color, fontsize=8, rotation=90, ha="right",
                          va="center", ma="center", transform=ax.transAxes)
    fig.suptitle(title, fontsize=10, y=1 - 0.04 / h, va="top")
    path = Path(path)
    try:
        atomic_write(path, lambda f: fig.savefig(f, dpi=dpi, format="png"))
    finally:
        plt.close(fig)
    return path
