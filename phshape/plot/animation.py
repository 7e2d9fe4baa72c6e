"""``figures/animation.gif``: the backbone(s) and the tracked points over the take.

Frames are decimated evenly to at most ``max_frames`` (300); every GIF frame shows the take's
frame number and time. Written with matplotlib's Pillow writer (Pillow ships with matplotlib),
small enough to embed in a report (the size is kept under 5 MB by the resolution used).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.animation import FuncAnimation, PillowWriter

from phshape.plot import REFERENCE, equal_3d, new_figure, style, style_axes

MAX_FRAMES = 300
MAX_BYTES = 5_000_000


def decimate(n: int, max_frames: int = MAX_FRAMES) -> np.ndarray:
    """Indices of at most ``max_frames`` evenly spread frames of ``n`` (first and last kept)."""
    if n <= max_frames:
        return np.arange(n)
    return np.unique(np.linspace(0, n - 1, max_frames).round().astype(int))


def animate_take(path: Path, frames: np.ndarray, times: np.ndarray,
                 backbones: dict[str, np.ndarray], levels: np.ndarray | None,
                 tips: np.ndarray, *, max_frames: int = MAX_FRAMES, fps: int = 12,
                 dpi: int = 60) -> Path:
    """Write the GIF. ``backbones[c]`` (n, S, 3) NaN where no curve; levels (n, m, 3); tips (n, 3)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    idx = decimate(len(frames), max_frames)
    fig = new_figure(9.0, 4.4)
    ax3 = fig.add_subplot(1, 2, 1, projection="3d")
    ax2 = fig.add_subplot(1, 2, 2)
    allpts = [b[idx].reshape(-1, 3) for b in backbones.values()] + [tips[idx], np.zeros((1, 3))]
    if levels is not None and levels.size:
        allpts.append(levels[idx].reshape(-1, 3))
    allpts = np.concatenate(allpts)
    equal_3d(ax3, allpts)
    fin = allpts[np.all(np.isfinite(allpts), axis=1)]
    if fin.size:
        pad = 0.05 * max(float(np.ptp(fin[:, 0])), float(np.ptp(fin[:, 2])), 1.0)
        ax2.set_xlim(fin[:, 0].min() - pad, fin[:, 0].max() + pad)
        ax2.set_ylim(fin[:, 2].min() - pad, fin[:, 2].max() + pad)
    ax2.set_aspect("equal", adjustable="datalim")
    ax2.set_xlabel("x (mm)")
    ax2.set_ylabel("z (mm, base tangent)")
    style_axes(ax2)
    lines = {}
    for i, name in enumerate(backbones):
        kw = style(name, i)
        lines[name] = (ax3.plot([], [], [], lw=1.6, label=name, **kw)[0],
                       ax2.plot([], [], lw=1.6, label=name, **kw)[0])
    ref = {"color": REFERENCE["color"], "ls": "none", "zorder": 10}
    lv3 = ax3.plot([], [], [], marker="o", ms=4, label="tracked levels", **ref)[0]
    lv2 = ax2.plot([], [], marker="o", ms=4, label="tracked levels", **ref)[0]
    tp3 = ax3.plot([], [], [], marker="^", ms=5, label="tracked tip", **ref)[0]
    tp2 = ax2.plot([], [], marker="^", ms=5, label="tracked tip", **ref)[0]
    ax2.legend(fontsize=7, frameon=False, loc="best")
    label = fig.suptitle("", fontsize=10)

    def update(j):
        i = idx[j]
        for name, (l3, l2) in lines.items():
            b = backbones[name][i]
            l3.set_data_3d(b[:, 0], b[:, 1], b[:, 2])
            l2.set_data(b[:, 0], b[:, 2])
        if levels is not None and levels.size:
            lv = levels[i]
            lv3.set_data_3d(lv[:, 0], lv[:, 1], lv[:, 2])
            lv2.set_data(lv[:, 0], lv[:, 2])
        t = tips[i]
        tp3.set_data_3d([t[0]], [t[1]], [t[2]])
        tp2.set_data([t[0]], [t[2]])
        label.set_text(f"frame {int(frames[i])}   t = {float(times[i]):.2f} s   "
                       f"({j + 1}/{idx.size})")
        return []

    anim = FuncAnimation(fig, update, frames=idx.size, blit=False)
    tmp = path.with_name(f".{path.name}.tmp.gif")
    anim.save(tmp, writer=PillowWriter(fps=fps), dpi=dpi)
    tmp.replace(path)
    return path
