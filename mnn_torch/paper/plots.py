"""Matplotlib figures of the paper's experiments (section 4), sized and styled
for a paper: training SSE and SSET (Table 1's criterion), Fig. 5 (E2 tracking
errors and criterion over the position along the line), the arm's postures
along a path, Figs. 6-8 (E3 desired vs end-effector paths, one panel per
controller, with the joint speeds over time under each), and a map of the
network's position error over the workspace, and a spatial arm's tip around
the Cartesian circle (in the circle's plane, deviation and joint-limit margin
over time).

Conventions in every figure: the desired path is a wide light-grey line
underneath, the end effector a thin coloured line on top (coloured by time,
with a colour bar), start o and end x; ``title`` (e.g. "paper, arm (2, 1,
0.5)") names the run and the arm; fonts are 11 pt or larger. Every function
writes one PNG, closes its figure and returns the path. The Agg backend is
selected here, so plotting needs no display.
"""

from __future__ import annotations

from pathlib import Path
from typing import Mapping, Optional, Sequence, Union

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402
from matplotlib.collections import LineCollection  # noqa: E402
from matplotlib.colors import LogNorm  # noqa: E402

from ..train.curve import STYLE, PathLike, plot_sse, run_title  # noqa: E402 - the shared style; sse.png is the trainer's
from ..train.curve import as_array as _np, save_figure as _save, styled as _styled  # noqa: E402
from ..kinematics.planar import PlanarArm  # noqa: E402

__all__ = ["STYLE", "plot_sse", "plot_tracking", "plot_postures", "plot_case", "plot_error_map", "run_title", "axis_limits"]

DESIRED = {"color": "0.75", "lw": 4.0, "solid_capstyle": "round", "zorder": 1, "label": "desired"}
ACTUAL_Z = 3
TIME_CMAP = "viridis"


def _timed_line(ax, x: np.ndarray, t: np.ndarray, norm, label: str = "end effector"):
    """The end-effector path x (T, 2) coloured by t (T,), drawn above the desired path."""
    ok = np.isfinite(x).all(-1)
    x, t = x[ok], t[ok]
    seg = np.stack([x[:-1], x[1:]], 1)
    lc = LineCollection(seg, cmap=TIME_CMAP, norm=norm, lw=1.8, zorder=ACTUAL_Z, label=label)
    lc.set_array(0.5 * (t[:-1] + t[1:]))
    ax.add_collection(lc)
    if len(x):
        ax.plot(x[:1, 0], x[:1, 1], "o", color="tab:green", ms=6, zorder=ACTUAL_Z + 1, label="start")
        ax.plot(x[-1:, 0], x[-1:, 1], "x", color="tab:red", ms=8, mew=2, zorder=ACTUAL_Z + 1, label="end")
    return lc


@_styled
def plot_tracking(ex1: Sequence[float], ex2: Sequence[float], z: Sequence[float], path: PathLike,
                  s: Optional[Sequence[float]] = None, title: Optional[str] = None) -> Path:
    """Fig. 5: (a) Cartesian tracking errors ex1, ex2 (K,) and (b) criterion z (K,) or (K, r)
    over s (K,), the position along the line (m); over the sample index when s is None."""
    e1, e2, zz = _np(ex1), _np(ex2), _np(z)
    k = np.arange(len(e1)) if s is None else _np(s)
    fig, (a, b) = plt.subplots(2, 1, figsize=(6.4, 6.4), sharex=True, layout="constrained")
    a.plot(k, e1, "-o", ms=3, label="$e_{x1}$")
    a.plot(k, e2, "-s", ms=3, label="$e_{x2}$")
    a.axhline(0.0, color="k", lw=0.6)
    a.set_ylabel("error (m)")
    a.set_title("(a) Cartesian tracking error")
    a.legend()
    a.grid(True, alpha=0.3)
    zz = zz.reshape(len(zz), -1)
    for c in range(zz.shape[1]):
        b.plot(k, zz[:, c], "-o", ms=3, label=f"$z_{c + 1}$" if zz.shape[1] > 1 else "z")
    b.axhline(0.0, color="k", lw=0.6)
    b.set_xlabel("position along the line (m)" if s is not None else "sample")
    b.set_ylabel(r"$z = N^T\,\partial\varphi/\partial q$")
    b.set_title("(b) Optimality criterion")
    b.legend()
    b.grid(True, alpha=0.3)
    fig.suptitle("Fig. 5: line tracking" + (f" — {title}" if title else ""))
    return _save(fig, path)


@_styled
def plot_postures(arm: PlanarArm, q, x_des, path: PathLike, count: int = 10, s: Optional[Sequence[float]] = None,
                  title: Optional[str] = None) -> Path:
    """The arm at ``count`` postures evenly spread over q (K, n), with the desired path x_des (K, 2);
    postures and the end-effector trace are coloured by s (K,) (position along the path, m;
    the sample index when None), with a colour bar."""
    qt = torch.as_tensor(_np(q), dtype=torch.float64)
    xd = _np(x_des)
    pts = arm.joint_positions(qt).numpy()  # (K, n + 1, 2)
    K = len(pts)
    ss = np.arange(K, dtype=float) if s is None else _np(s)
    norm = plt.Normalize(float(ss.min()), float(ss.max()) if ss.max() > ss.min() else float(ss.min()) + 1)
    idx = np.unique(np.linspace(0, K - 1, min(count, K)).round().astype(int))
    fig, ax = plt.subplots(figsize=(6.4, 5.6), layout="constrained")
    cmap = plt.get_cmap(TIME_CMAP)
    for i in idx:
        ax.plot(pts[i, :, 0], pts[i, :, 1], "-o", color=cmap(norm(ss[i])), lw=1.2, ms=3, alpha=0.7, zorder=2)
    ax.plot(xd[:, 0], xd[:, 1], **DESIRED)
    lc = _timed_line(ax, pts[:, -1], ss, norm)
    _reach_circles(ax, arm.reach())
    allpts = np.concatenate([pts.reshape(-1, 2), xd.reshape(-1, 2)])
    allpts = allpts[np.isfinite(allpts).all(-1)]
    lo, hi = allpts.min(0), allpts.max(0)
    pad = 0.08 * float(np.max(hi - lo)) + 0.05
    ax.set_xlim(lo[0] - pad, hi[0] + pad)
    ax.set_ylim(lo[1] - pad, hi[1] + pad)
    ax.set_aspect("equal")
    ax.set_xlabel("$x_1$ (m)")
    ax.set_ylabel("$x_2$ (m)")
    ax.set_title("Arm postures along the path" + (f"\n{title}" if title else ""))
    ax.legend(loc="best")
    ax.grid(True, alpha=0.3)
    fig.colorbar(lc, ax=ax, label="position along the path (m)" if s is not None else "sample")
    return _save(fig, path)


def _reach_circles(ax, reach: Optional[tuple]) -> None:
    if reach is None:
        return
    th = np.linspace(0, 2 * np.pi, 721)
    for r in reach:
        if r > 0:
            ax.plot(r * np.cos(th), r * np.sin(th), color="0.5", lw=0.9, ls=":", zorder=0)


def axis_limits(xd: np.ndarray, xs: list) -> tuple:
    """Axis box: the desired path padded, grown to fit trajectories up to a cap.

    The cap (the desired box padded by max(2 x its size, 0.2 m)) keeps one
    blown-up controller from shrinking the path to a dot in every panel.
    """
    lo, hi = xd.min(0), xd.max(0)
    size = float(np.max(hi - lo))
    pad = max(0.15 * size, 0.02)
    cap = max(2.0 * size, 0.2)
    box_lo, box_hi = lo - pad, hi + pad
    for x in xs:
        x = x[np.isfinite(x).all(-1)]
        if len(x):
            box_lo = np.minimum(box_lo, np.maximum(x.min(0), lo - cap) - pad)
            box_hi = np.maximum(box_hi, np.minimum(x.max(0), hi + cap) + pad)
    center, half = (box_lo + box_hi) / 2, float(np.max(box_hi - box_lo)) / 2
    return (center[0] - half, center[0] + half), (center[1] - half, center[1] + half)


def _case_panel(ax, name: str, xd: np.ndarray, x: np.ndarray, t: np.ndarray, norm, limits: tuple, reach: Optional[tuple],
                unstable: Mapping):
    """One controller's panel of :func:`plot_case`: the desired path and the end effector's,
    coloured by ``t``; returns the end effector's LineCollection."""
    xlim, ylim = limits
    ax.set_visible(True)
    _reach_circles(ax, reach)
    ax.plot(xd[:, 0], xd[:, 1], **DESIRED)
    lc = _timed_line(ax, x, t, norm)
    ax.set_xlim(*xlim)
    ax.set_ylim(*ylim)
    ax.set_aspect("equal", adjustable="box")
    flag = unstable.get(name)
    head = name + (" (unstable" + (f": {flag})" if isinstance(flag, str) else ")") if flag else "")
    ax.set_title(head, color="tab:red" if flag else "black")
    ax.set_xlabel("$x_1$ (m)")
    ax.set_ylabel("$x_2$ (m)")
    ax.grid(True, alpha=0.3)
    return lc


def _speed_panel(sx, speed: tuple, speed_limit: Optional[float], t_max: float) -> None:
    """The joint speeds |qd_i| (``speed``: (t (T,), qd (T, n))) over time, log scale, under a panel of :func:`plot_case`."""
    sx.set_visible(True)
    t, qd = _np(speed[0]), np.abs(_np(speed[1]))
    for j in range(qd.shape[1]):
        sx.semilogy(t, np.maximum(qd[:, j], 1e-6), lw=1.1, label=f"$|\\dot q_{j + 1}|$")
    if speed_limit is not None:
        sx.axhline(speed_limit, color="tab:red", ls="--", lw=1.0, label="limit")
    sx.set_xlim(0.0, t_max)
    sx.set_ylim(1e-4, max(1.0, float(np.nanmax(qd)) if np.isfinite(qd).any() else 1.0, speed_limit or 0) * 2)
    sx.set_xlabel("time (s)")
    sx.set_ylabel("joint speed (rad/s)")
    sx.grid(True, which="major", alpha=0.3)


def _case_axes(count: int, speeds: bool) -> tuple:
    """The figure of :func:`plot_case` for ``count`` controllers, every axis hidden: (fig, axes, cols, per)."""
    cols = 1 if count == 1 else 2
    rows = (count + cols - 1) // cols
    per = 2 if speeds else 1
    ratios = [3.0, 1.4] * rows if speeds else [1.0] * rows
    fig, axes = plt.subplots(rows * per, cols, figsize=(4.6 * cols, (4.0 + (1.9 if speeds else 0.0)) * rows),
                             squeeze=False, layout="constrained", gridspec_kw={"height_ratios": ratios})
    for ax in axes.flat:
        ax.set_visible(False)
    return fig, axes, cols, per


@_styled
def plot_case(
    case_name: str,
    traces: Mapping[str, tuple],
    path: PathLike,
    unstable: Optional[Mapping[str, Union[bool, str, None]]] = None,
    reach: Optional[tuple] = None,
    speeds: Optional[Mapping[str, tuple]] = None,
    speed_limit: Optional[float] = None,
    title: Optional[str] = None,
) -> Path:
    """Figs. 6-8: one panel per controller, desired path vs end-effector path,
    and under it (when ``speeds`` is given) the joint speeds |qd_i| over time.

    traces: name -> (x_des (T, 2), x (T, 2)). speeds: name -> (t (T,), qd
    (T, n)); the end-effector paths are coloured by that time (else by the
    sample index). unstable: name -> reason (or True) for runs to mark
    "unstable" in their title. reach: (r_min, r_max) to draw the workspace
    boundary. speed_limit: drawn on the speed panels. All path panels share
    one axis box, clipped (see :func:`axis_limits`) so a run that blew up does not
    hide the others; two controllers per row.
    """
    names = list(traces)
    if not names:
        raise ValueError("plot_case needs at least one trace")
    unstable = dict(unstable or {})
    speeds = dict(speeds or {})
    data = {k: (_np(traces[k][0]), _np(traces[k][1])) for k in names}
    xd_all = np.concatenate([d[0] for d in data.values()])
    xd_all = xd_all[np.isfinite(xd_all).all(-1)]
    limits = axis_limits(xd_all, [d[1] for d in data.values()])
    times = {k: (_np(speeds[k][0]) if k in speeds else np.arange(len(data[k][1]), dtype=float)) for k in names}
    t_max = max(float(t.max()) if len(t) else 1.0 for t in times.values())
    norm = plt.Normalize(0.0, t_max if t_max > 0 else 1.0)
    fig, axes, cols, per = _case_axes(len(names), bool(speeds))
    lc = None
    for i, name in enumerate(names):
        r, c = divmod(i, cols)
        xd, x = data[name]
        lc = _case_panel(axes[r * per, c], name, xd, x, times[name][: len(x)], norm, limits, reach, unstable)
        if name in speeds:
            _speed_panel(axes[r * per + 1, c], speeds[name], speed_limit, t_max)
    axes[0, 0].legend(loc="best", fontsize=9)
    if speeds:
        axes[1, 0].legend(loc="lower right", fontsize=8, ncol=2)
    if lc is not None:
        fig.colorbar(lc, ax=[a for a in axes.flat if a.get_visible()], label="time (s)" if speeds else "sample",
                     shrink=0.6, location="right")
    fig.suptitle(f"Case {case_name}" + (f" — {title}" if title else ""))
    return _save(fig, path)


@_styled
def plot_error_map(x1: np.ndarray, x2: np.ndarray, error: np.ndarray, path: PathLike, reach: Optional[tuple] = None,
                   region: Optional[Mapping] = None, title: Optional[str] = None) -> Path:
    """The network's position error |f(q_hat(x)) - x| (m) over a grid of the workspace.

    x1 (W,), x2 (H,): grid axes; error (H, W), NaN where nothing is plotted
    (outside the workspace). region: the trained sector (``r_min``, ``r_max``,
    ``angle_min_deg``, ``angle_max_deg``), outlined. Log colour scale.
    """
    e = _np(error)
    fig, ax = plt.subplots(figsize=(6.6, 5.6), layout="constrained")
    finite = e[np.isfinite(e) & (e > 0)]
    lo, hi = (float(finite.min()), float(finite.max())) if finite.size else (1e-6, 1.0)
    mesh = ax.pcolormesh(_np(x1), _np(x2), np.where(e > 0, e, np.nan), shading="nearest", cmap="magma_r",
                         norm=LogNorm(vmin=max(lo, hi * 1e-5), vmax=hi))
    _reach_circles(ax, reach)
    if region is not None:
        a = np.radians(np.linspace(region["angle_min_deg"], region["angle_max_deg"], 200))
        r0, r1 = region["r_min"], region["r_max"]
        outline = np.concatenate([np.stack([r1 * np.cos(a), r1 * np.sin(a)], 1),
                                  np.stack([r0 * np.cos(a[::-1]), r0 * np.sin(a[::-1])], 1)])
        outline = np.concatenate([outline, outline[:1]])
        ax.plot(outline[:, 0], outline[:, 1], color="tab:cyan", lw=2.0, label="trained region")
        ax.legend(loc="lower left")
    ax.set_aspect("equal")
    ax.set_xlabel("$x_1$ (m)")
    ax.set_ylabel("$x_2$ (m)")
    ax.set_title("Network position error, z = 0" + (f"\n{title}" if title else ""))
    fig.colorbar(mesh, ax=ax, label="$|f(\\hat q) - x|$ (m)")
    return _save(fig, path)


@_styled
def plot_circle(traces: Mapping[str, tuple], center: Sequence[float], normal: Sequence[float], radius: float,
                path: PathLike, margins: Optional[Mapping[str, tuple]] = None, title: str = "",
                unstable: Optional[Mapping[str, str]] = None) -> Path:
    """The Cartesian circle of a spatial arm (mnn_torch/paper/control/circle.py).

    traces: controller -> (t (T,), p_des (T, 3), p (T, 3)); margins:
    controller -> (t (T,), joint-limit margin (T,) rad). Top row: the tip in
    the circle's plane (the plane's axes, desired path underneath), one panel
    per controller; bottom: the deviation from the circle over time (mm) and
    the joint-limit margin over time.
    """
    from .control.circle import plane_axes, circle_deviation

    n, a, b = (v.numpy() for v in plane_axes(torch.as_tensor(list(normal), dtype=torch.float64)))
    c = np.asarray(center, dtype=float)
    names = list(traces)
    k = max(1, len(names))
    fig = plt.figure(figsize=(4.2 * k, 8.4), constrained_layout=True)
    gs = fig.add_gridspec(2, k)
    for i, name in enumerate(names):
        t, pd, p = (_np(v) for v in traces[name])
        ax = fig.add_subplot(gs[0, i])
        dpl = np.stack([(pd - c) @ a, (pd - c) @ b], -1)
        xpl = np.stack([(p - c) @ a, (p - c) @ b], -1)
        ax.plot(dpl[:, 0], dpl[:, 1], **DESIRED)
        norm = plt.Normalize(float(t[0]), float(t[-1]) if t[-1] > t[0] else float(t[0]) + 1.0)
        lc = _timed_line(ax, xpl, t, norm, "tip")
        ax.set_aspect("equal")
        lim = 1.25 * radius
        ax.set_xlim(-lim, lim)
        ax.set_ylim(-lim, lim)
        ax.set_xlabel("in-plane a (m)")
        if i == 0:
            ax.set_ylabel("in-plane b (m)")
        label = name + (f" ({unstable[name]})" if unstable and name in unstable else "")
        ax.set_title(label)
        if i == k - 1:
            fig.colorbar(lc, ax=ax, label="t (s)", shrink=0.8)
    ax = fig.add_subplot(gs[1, : max(1, k // 2 + k % 2)] if k > 1 else gs[1, 0])
    for name in names:
        t, _, p = (_np(v) for v in traces[name])
        ok = np.isfinite(p).all(-1)
        ax.plot(t[ok], 1e3 * circle_deviation(p[ok], c, n, radius), label=name)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("deviation from the circle (mm)")
    ax.legend()
    if margins and k > 1:
        ax = fig.add_subplot(gs[1, k // 2 + k % 2:])
        for name, (t, m) in margins.items():
            ax.plot(_np(t), _np(m), label=name)
        ax.axhline(0.0, color="k", lw=0.8)
        ax.set_xlabel("t (s)")
        ax.set_ylabel("joint-limit margin (rad)")
        ax.legend()
    if title:
        fig.suptitle(title)
    return _save(fig, path)



def plot_track(traces: Mapping, path, out: PathLike, margins: Optional[Mapping[str, tuple]] = None, title: str = "",
               unstable: Optional[Mapping[str, str]] = None) -> Path:
    """The tracking across the workspace (mnn_torch/paper/control/track.py) on one plant.

    traces: controller -> SimResult; path: the LoopPath; margins: controller -> (t (T,),
    joint-limit margin (T,) rad). Panels: the flange's path seen along the loop's normal
    (desired dashed), the deviation from the path curve over time (mm), the orientation
    error to R_d(t) (degrees; pose tasks) and the joint-limit margin over time."""
    from ..kinematics.rotations import code_rotation, rotation_angle
    from .control.track import path_deviation

    c, a, b = (v.numpy() for v in (path.center, path.a, path.b))
    fig, axes = plt.subplots(2, 2, figsize=(10.5, 8.4), constrained_layout=True)
    ax = axes[0, 0]
    dense = path.position(torch.linspace(0.0, 1.0, 721, dtype=torch.float64)).numpy() - c
    ax.plot(dense @ a, dense @ b, **DESIRED)
    pose = path.orientation is not None
    for name, sim in traces.items():
        ok = np.isfinite(sim.x).all(-1)
        p = sim.x[ok, :3] - c
        ax.plot(p @ a, p @ b, lw=1.0, label=name + (f" ({unstable[name]})" if unstable and name in unstable else ""))
        s = path.param(torch.as_tensor(sim.t[ok])).numpy()
        axes[0, 1].plot(sim.t[ok], 1e3 * path_deviation(sim.x[ok, :3], path, s), lw=1.0, label=name)
        if pose:
            ang = rotation_angle(code_rotation(torch.from_numpy(sim.x[ok])), code_rotation(torch.from_numpy(sim.x_des[ok])))
            axes[1, 0].plot(sim.t[ok], np.degrees(ang.numpy()), lw=1.0, label=name)
    ax.set_aspect("equal")
    ax.set_xlabel("in-plane a (m)")
    ax.set_ylabel("in-plane b (m)")
    ax.legend(fontsize=8)
    axes[0, 1].set_xlabel("t (s)")
    axes[0, 1].set_ylabel("deviation from the path (mm)")
    axes[0, 1].legend(fontsize=8)
    axes[1, 0].set_xlabel("t (s)")
    axes[1, 0].set_ylabel("orientation error to R_d(t) (deg)")
    if not pose:
        axes[1, 0].set_visible(False)
    ax = axes[1, 1]
    for name, (t, m) in (margins or {}).items():
        ax.plot(_np(t), _np(m), lw=1.0, label=name)
    ax.axhline(0.0, color="k", lw=0.8)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("joint-limit margin (rad)")
    if margins:
        ax.legend(fontsize=8)
    if title:
        fig.suptitle(title)
    return _save(fig, out)
