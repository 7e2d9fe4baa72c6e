"""Figures (matplotlib, object-oriented API, Agg canvas; no pyplot global state).

Every function takes numpy arrays (mm, base frame) and writes one PNG. Colours of curve families
are fixed across all figures so a reader learns them once.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

#: One colour per curve family / method, the same in every figure (colour-blind safe, Okabe-Ito).
COLORS = {
    "hermite": "#E69F00",
    "bezier": "#F0E442",
    "cubic-ph": "#56B4E9",
    "quintic-ph": "#0072B2",
    "quintic-ph-cal": "#009E73",
    "arc": "#CC79A7",
    "measured": "#000000",
    "ph": "#0072B2",
    "pcc-nr": "#D55E00",
    "hybrid": "#009E73",
    "rod": "#CC79A7",
}
_FALLBACK = ["#882255", "#44AA99", "#999933", "#AA4499", "#332288"]


def color(name: str, i: int = 0) -> str:
    return COLORS.get(name, _FALLBACK[i % len(_FALLBACK)])


def new_figure(width: float = 8.0, height: float = 5.0) -> Figure:
    fig = Figure(figsize=(width, height), dpi=110, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def save(fig: Figure, path: Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp, dpi=110)
    tmp.replace(path)
    return path


def style_axes(ax) -> None:
    ax.grid(True, color="#dddddd", linewidth=0.6)
    ax.set_axisbelow(True)
    for side in ("top", "right"):
        if side in ax.spines:
            ax.spines[side].set_visible(False)


def equal_3d(ax, points: np.ndarray) -> None:
    """Equal aspect for a 3-D axes around the finite ``points`` (k, 3)."""
    pts = points[np.all(np.isfinite(points), axis=1)]
    if pts.size == 0:
        return
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    centre = (lo + hi) / 2
    half = max(float(np.max(hi - lo)) / 2, 1.0) * 1.05
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_zlim(centre[2] - half, centre[2] + half)
    ax.set_box_aspect((1, 1, 1))
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_zlabel("z (mm)")
