"""Matplotlib figures of the paper's experiments (section 4): training SSE,
Fig. 5 (E2 tracking errors and criterion), arm postures along a path, and
Figs. 6-8 (E3 desired vs end-effector paths, one panel per controller).

Every function writes one PNG, closes its figure and returns the path. The
Agg backend is selected here, so plotting needs no display.
"""

from __future__ import annotations

from pathlib import Path
from typing import Mapping, Optional, Sequence, Union

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

from .io import atomic_write  # noqa: E402
from .kinematics import PlanarArm  # noqa: E402

__all__ = ["plot_sse", "plot_tracking", "plot_postures", "plot_case"]

PathLike = Union[str, Path]
DPI = 120


def _np(a) -> np.ndarray:
    if isinstance(a, torch.Tensor):
        a = a.detach().cpu().numpy()
    return np.asarray(a, dtype=float)


def _save(fig, path: PathLike) -> Path:
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    try:
        atomic_write(p, lambda f: fig.savefig(f, dpi=DPI, format=p.suffix.lstrip(".") or "png"))
    finally:
        plt.close(fig)
    return p


def plot_sse(iterations: Sequence[float], sse: Sequence[float], path: PathLike) -> Path:
    """Training criterion vs iteration, log y (Table 1's SSE). iterations, sse: (K,)."""
    it, y = _np(iterations), _np(sse)
    fig, ax = plt.subplots(figsize=(6, 4), layout="constrained")
    positive = y > 0
    ax.semilogy(it[positive], y[positive], lw=1.2)
    ax.set_xlabel("iteration")
    ax.set_ylabel("SSE")
    ax.set_title("Training SSE")
    ax.grid(True, which="both", alpha=0.3)
    return _save(fig, path)


def plot_tracking(ex1: Sequence[float], ex2: Sequence[float], z: Sequence[float], path: PathLike) -> Path:
    """Fig. 5: (a) Cartesian tracking errors ex1, ex2 (K,) and (b) criterion z (K,) or (K, r) vs sample."""
    e1, e2, zz = _np(ex1), _np(ex2), _np(z)
    k = np.arange(len(e1))
    fig, (a, b) = plt.subplots(2, 1, figsize=(6, 6), sharex=True, layout="constrained")
    a.plot(k, e1, label="ex1")
    a.plot(k, e2, label="ex2")
    a.axhline(0.0, color="k", lw=0.5)
    a.set_ylabel("error (m)")
    a.set_title("(a) Cartesian tracking error")
    a.legend()
    a.grid(True, alpha=0.3)
    zz = zz.reshape(len(zz), -1)
    for c in range(zz.shape[1]):
        b.plot(np.arange(len(zz)), zz[:, c], label=f"z{c + 1}" if zz.shape[1] > 1 else "z")
    b.axhline(0.0, color="k", lw=0.5)
    b.set_xlabel("sample")
    b.set_ylabel("z = N^T dphi/dq")
    b.set_title("(b) Criterion")
    b.legend()
    b.grid(True, alpha=0.3)
    return _save(fig, path)


def plot_postures(arm: PlanarArm, q, x_des, path: PathLike, count: int = 10) -> Path:
    """The arm at ``count`` postures evenly spread over q (K, n), with the desired path x_des (K, 2)."""
    qt = torch.as_tensor(_np(q), dtype=torch.float64)
    xd = _np(x_des)
    pts = arm.joint_positions(qt).numpy()  # (K, n + 1, 2)
    K = len(pts)
    idx = np.unique(np.linspace(0, K - 1, min(count, K)).round().astype(int))
    fig, ax = plt.subplots(figsize=(6, 6), layout="constrained")
    colors = plt.cm.viridis(np.linspace(0, 1, len(idx)))
    for c, i in zip(colors, idx):
        ax.plot(pts[i, :, 0], pts[i, :, 1], "-o", color=c, lw=1.5, ms=3, alpha=0.8)
    ax.plot(pts[:, -1, 0], pts[:, -1, 1], color="tab:red", lw=1, label="end effector")
    ax.plot(xd[:, 0], xd[:, 1], "k--", lw=1, label="desired")
    _reach_circles(ax, arm.reach())
    allpts = np.concatenate([pts.reshape(-1, 2), xd.reshape(-1, 2)])
    allpts = allpts[np.isfinite(allpts).all(-1)]
    lo, hi = allpts.min(0), allpts.max(0)
    pad = 0.08 * float(np.max(hi - lo)) + 0.05
    ax.set_xlim(lo[0] - pad, hi[0] + pad)
    ax.set_ylim(lo[1] - pad, hi[1] + pad)
    ax.set_aspect("equal")
    ax.set_xlabel("x1 (m)")
    ax.set_ylabel("x2 (m)")
    ax.set_title("Arm postures along the path")
    ax.legend(loc="best")
    ax.grid(True, alpha=0.3)
    return _save(fig, path)


def _reach_circles(ax, reach: Optional[tuple]) -> None:
    if reach is None:
        return
    th = np.linspace(0, 2 * np.pi, 721)
    for r in reach:
        if r > 0:
            ax.plot(r * np.cos(th), r * np.sin(th), color="0.6", lw=0.8, ls=":")


def _limits(xd: np.ndarray, xs: list) -> tuple:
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


def plot_case(
    case_name: str,
    traces: Mapping[str, tuple],
    path: PathLike,
    unstable: Optional[Mapping[str, Union[bool, str, None]]] = None,
    reach: Optional[tuple] = None,
) -> Path:
    """Figs. 6-8: one panel per controller, desired path vs end-effector path.

    traces: name -> (x_des (T, 2), x (T, 2)). unstable: name -> reason (or
    True) for runs to mark "unstable" in their title. reach: (r_min, r_max)
    to draw the workspace boundary. All panels share one axis box, clipped
    (see :func:`_limits`) so a run that blew up does not hide the others.
    """
    names = list(traces)
    if not names:
        raise ValueError("plot_case needs at least one trace")
    unstable = dict(unstable or {})
    data = {k: (_np(traces[k][0]), _np(traces[k][1])) for k in names}
    xd_all = np.concatenate([d[0] for d in data.values()])
    xd_all = xd_all[np.isfinite(xd_all).all(-1)]
    xlim, ylim = _limits(xd_all, [d[1] for d in data.values()])
    cols = min(len(names), 4)
    rows = (len(names) + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(3.6 * cols, 3.8 * rows), squeeze=False, layout="constrained")
    for ax in axes.flat[len(names):]:
        ax.set_visible(False)
    for ax, name in zip(axes.flat, names):
        xd, x = data[name]
        _reach_circles(ax, reach)
        ax.plot(xd[:, 0], xd[:, 1], "k--", lw=1.5, label="desired")
        ax.plot(x[:, 0], x[:, 1], ":", color="tab:blue", lw=1.8, label="end effector")
        ax.plot(x[:1, 0], x[:1, 1], "o", color="tab:green", ms=4)
        ax.plot(x[-1:, 0], x[-1:, 1], "x", color="tab:red", ms=6)
        ax.set_xlim(*xlim)
        ax.set_ylim(*ylim)
        ax.set_aspect("equal", adjustable="box")
        flag = unstable.get(name)
        title = name
        if flag:
            title += " (unstable" + (f": {flag})" if isinstance(flag, str) else ")")
        ax.set_title(title, color="tab:red" if flag else "black")
        ax.set_xlabel("x1 (m)")
        ax.set_ylabel("x2 (m)")
        ax.grid(True, alpha=0.3)
    axes.flat[0].legend(loc="best", fontsize=8)
    fig.suptitle(f"Case {case_name}")
    return _save(fig, path)
