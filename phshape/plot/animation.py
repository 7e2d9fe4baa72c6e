"""``figures/animation.gif``: the backbone(s) and the tracked points over the take.

Frames are decimated evenly to at most ``max_frames`` (300); every GIF frame shows the take's
frame number and time. Written with matplotlib's Pillow writer (Pillow ships with matplotlib),
small enough to embed in a report (the size is kept under 5 MB by the resolution used).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.animation import PillowWriter
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from phshape.plot import REFERENCE, style, style_axes

MAX_FRAMES = 300
MAX_BYTES = 5_000_000
#: The progress stage of :func:`animate_take` (GIF frames drawn).
PROGRESS_STAGE = "animation: GIF frames"


def decimate(n: int, max_frames: int = MAX_FRAMES) -> np.ndarray:
    """Indices of at most ``max_frames`` evenly spread frames of ``n`` (first and last kept)."""
    if n <= max_frames:
        return np.arange(n)
    return np.unique(np.linspace(0, n - 1, max_frames).round().astype(int))


def animate_take(path: Path, frames: np.ndarray, times: np.ndarray,
                 backbones: dict[str, np.ndarray], levels: np.ndarray | None,
                 tips: np.ndarray, *, max_frames: int = MAX_FRAMES, fps: int = 12,
                 dpi: int = 72, progress=None) -> Path:
    """Write the GIF. ``backbones[c]`` (n, S, 3) NaN where no curve; levels (n, m, 3); tips (n, 3).

    ``progress(stage, done, total)``, if given, is called as GIF frames are drawn (stage
    :data:`PROGRESS_STAGE`; ``total`` the GIF's frames, at most ``max_frames``).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    idx = decimate(len(frames), max_frames)
    # two side views (z, the base tangent, up) with a fixed layout: a 3-D view or a
    # constrained layout re-computed on each of 300 frames is minutes instead of seconds
    fig = Figure(figsize=(8.0, 4.4), dpi=100)
    FigureCanvasAgg(fig)
    axs = [fig.add_axes((0.08, 0.12, 0.38, 0.74)), fig.add_axes((0.58, 0.12, 0.38, 0.74))]
    allpts = [b[idx].reshape(-1, 3) for b in backbones.values()] + [tips[idx], np.zeros((1, 3))]
    if levels is not None and levels.size:
        allpts.append(levels[idx].reshape(-1, 3))
    allpts = np.concatenate(allpts)
    fin = allpts[np.all(np.isfinite(allpts), axis=1)]
    lo, hi = (fin.min(axis=0), fin.max(axis=0)) if fin.size else (np.zeros(3), np.ones(3))
    half = 0.55 * max(float(np.max(hi - lo)), 1.0)
    mid = (lo + hi) / 2
    for ax, a, name in zip(axs, (0, 1), ("x", "y")):
        ax.set_xlim(mid[a] - half, mid[a] + half)
        ax.set_ylim(mid[2] - half, mid[2] + half)
        ax.set_aspect("equal", adjustable="box")
        ax.set_xlabel(f"{name} (mm)")
        ax.set_ylabel("z (mm, base tangent)")
        ax.set_title(f"side view {name}-z", fontsize=9)
        style_axes(ax)
    lines = {}
    for i, name in enumerate(backbones):
        kw = style(name, i)
        lines[name] = [ax.plot([], [], lw=1.6, label=name, **kw)[0] for ax in axs]
    ref = {"color": REFERENCE["color"], "ls": "none", "zorder": 10}
    lvs = [ax.plot([], [], marker="o", ms=4, label="tracked levels", **ref)[0] for ax in axs]
    tps = [ax.plot([], [], marker="^", ms=5, label="tracked tip", **ref)[0] for ax in axs]
    axs[0].legend(fontsize=7, frameon=False, loc="upper left")
    label = fig.suptitle("", fontsize=10)

    def update(j):
        i = idx[j]
        for name, ls in lines.items():
            b = backbones[name][i]
            for ln, a in zip(ls, (0, 1)):
                ln.set_data(b[:, a], b[:, 2])
        if levels is not None and levels.size:
            for ln, a in zip(lvs, (0, 1)):
                ln.set_data(levels[i][:, a], levels[i][:, 2])
        for ln, a in zip(tps, (0, 1)):
            ln.set_data([tips[i][a]], [tips[i][2]])
        label.set_text(f"frame {int(frames[i])}   t = {float(times[i]):.2f} s   "
                       f"({j + 1}/{idx.size})")

    tmp = path.with_name(f".{path.name}.tmp.gif")
    writer = PillowWriter(fps=fps)
    # the writer directly (one draw per frame; FuncAnimation.save draws each frame twice)
    with writer.saving(fig, str(tmp), dpi):
        for j in range(idx.size):
            update(j)
            writer.grab_frame()
            if progress is not None:
                progress(PROGRESS_STAGE, j + 1, idx.size)
    tmp.replace(path)
    return path
