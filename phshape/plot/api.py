"""Figures the Python API returns (not saved: the caller shows or saves them)."""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

from phshape.plot import REFERENCE, equal_3d, new_figure, style


def backbones_figure(points: np.ndarray, frames: list[int], family: str,
                     levels: np.ndarray | None = None) -> Figure:
    """Backbones ``points`` (k, n, 3) of frames ``frames`` in one 3-D view, base frame, mm.

    ``levels`` (k, m, 3): tracked points drawn as black markers on top.
    """
    fig = new_figure(7.0, 6.0)
    ax = fig.add_subplot(projection="3d")
    st = style(family)
    shades = np.linspace(0.45, 1.0, max(len(frames), 1))
    for i, (pts, f) in enumerate(zip(points, frames)):
        ax.plot(pts[:, 0], pts[:, 1], pts[:, 2], color=st["color"], ls=st["ls"],
                alpha=float(shades[i]), lw=1.6, label=f"{family}, frame {f}" if i == 0 else None)
        ax.text(*pts[-1], f" {f}", fontsize=7)
    if levels is not None and levels.size:
        flat = levels.reshape(-1, 3)
        ax.scatter(flat[:, 0], flat[:, 1], flat[:, 2], color=REFERENCE["color"], marker="o",
                   s=12, depthshade=False, label="tracked levels", zorder=REFERENCE["zorder"])
    allpts = points.reshape(-1, 3)
    if levels is not None and levels.size:
        allpts = np.concatenate([allpts, levels.reshape(-1, 3)])
    equal_3d(ax, allpts)
    ax.set_title(f"{family} backbones (frame numbers at the tips)")
    ax.legend(loc="upper left", fontsize=8)
    return fig
