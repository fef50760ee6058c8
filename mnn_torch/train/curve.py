"""The training-curve figure every run writes (sse.png: SSE and SSET vs iteration,
Table 1's criterion, paper section 3.1), and the figure style the paper's plots share.

The Agg backend is selected here, so plotting needs no display. Imported by the
trainer only when it draws sse.png.
"""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Optional, Sequence, Union

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

from ..io import atomic_write  # noqa: E402

__all__ = ["DPI", "STYLE", "PathLike", "run_title", "styled", "as_array", "save_figure", "plot_sse"]

PathLike = Union[str, Path]
DPI = 150
#: Font sizes and line widths of every figure (readable at print size).
STYLE = {
    "font.size": 11,
    "axes.titlesize": 12,
    "axes.labelsize": 11,
    "legend.fontsize": 10,
    "xtick.labelsize": 10,
    "ytick.labelsize": 10,
    "figure.titlesize": 13,
    "lines.linewidth": 1.6,
}


def run_title(name: Optional[str], lengths: Optional[Sequence[float]]) -> str:
    """"paper, arm (2, 1, 0.5) m": the run and the arm, for figure titles."""
    arm = f"arm ({', '.join(f'{v:g}' for v in lengths)}) m" if lengths is not None else ""
    return ", ".join(p for p in (name, arm) if p)


def styled(fn):
    """Run a plotting function under :data:`STYLE` (the rc settings of every figure)."""
    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        with plt.rc_context(STYLE):
            return fn(*args, **kwargs)

    return wrapper


def as_array(a) -> np.ndarray:
    """A tensor or sequence as a float numpy array (detached, on the CPU)."""
    if isinstance(a, torch.Tensor):
        a = a.detach().cpu().numpy()
    return np.asarray(a, dtype=float)


def save_figure(fig, path: PathLike) -> Path:
    """Write ``fig`` to ``path`` (format from the suffix, :data:`DPI`) atomically, close it, return the path."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    try:
        atomic_write(p, lambda f: fig.savefig(f, dpi=DPI, format=p.suffix.lstrip(".") or "png"))
    finally:
        plt.close(fig)
    return p


@styled
def plot_sse(iterations: Sequence[float], sse: Sequence[float], path: PathLike, sset: Optional[Sequence[float]] = None,
             title: Optional[str] = None) -> Path:
    """Training SSE and (when given) test SSET vs iteration, log y (Table 1's criterion). All (K,)."""
    it, y = as_array(iterations), as_array(sse)
    fig, ax = plt.subplots(figsize=(6.4, 4.2), layout="constrained")
    ax.semilogy(it[y > 0], y[y > 0], label="SSE (training)")
    if sset is not None:
        yt = as_array(sset)
        ax.semilogy(it[yt > 0], yt[yt > 0], ls="--", label="SSET (test)")
    ax.set_xlabel("iteration")
    ax.set_ylabel("criterion J (rad$^2$)")
    ax.set_title("Training criterion" + (f" — {title}" if title else ""))
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    return save_figure(fig, path)
