"""Figures of reconstructed shapes along a take (``phshape reconstruct``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib import cm

from phshape.plot import REFERENCE, FigureOptions, color, equal_3d, new_figure, save, style_axes

#: Tracked levels (Paul Tol colours not used by any curve family or method; no red/green pair).
LEVEL_COLORS = ["#AA4499", "#44AA99", "#DDAA33", "#661100", "#88CCEE"]


def shape_picks(ok: np.ndarray, max_shapes: int = 12) -> np.ndarray:
    """Rows of the shapes :func:`shapes_along_take` draws: ``max_shapes`` spread over the ``ok`` rows.

    Given only those rows (in order), :func:`shapes_along_take` draws the same figure, so a long
    take needs the backbones of these few frames only.
    """
    ok = np.flatnonzero(ok)
    if not ok.size:
        return ok
    return ok[np.unique(np.linspace(0, ok.size - 1, min(max_shapes, ok.size)).round().astype(int))]


def shapes_along_take(path: Path, backbones: np.ndarray, frames: np.ndarray,
                      levels: np.ndarray | None, tips: np.ndarray, family: str,
                      max_shapes: int = 12, *, options: FigureOptions = FigureOptions()) -> Path:
    """Several shapes spread along the take, coloured by time, with their tracked points.

    backbones : (n, n_h, 3); levels : (n, m, 3) or None; tips : (n, 3).
    """
    pick = shape_picks(np.all(np.isfinite(backbones[:, :, 0]), axis=1), max_shapes)
    fig = new_figure(11, 5.2)
    ax3 = fig.add_subplot(1, 2, 1, projection="3d")
    ax2 = fig.add_subplot(1, 2, 2)
    if pick.size:
        cmap = cm.viridis
        for j, i in enumerate(pick):
            c = cmap(j / max(len(pick) - 1, 1))
            b = backbones[i]
            ax3.plot(b[:, 0], b[:, 1], b[:, 2], color=c, lw=1.8)
            ax2.plot(b[:, 0], b[:, 2], color=c, lw=1.8, label=f"frame {frames[i]}")
            if levels is not None:
                lv = levels[i]
                ax3.scatter(lv[:, 0], lv[:, 1], lv[:, 2], color=c, s=14, edgecolor="k", lw=0.4)
                ax2.scatter(lv[:, 0], lv[:, 2], color=c, s=14, edgecolor="k", lw=0.4, zorder=3)
            ax3.scatter(*tips[i], color=c, marker="^", s=22)
        allpts = backbones[pick].reshape(-1, 3)
        equal_3d(ax3, allpts)
        ax2.set_aspect("equal", adjustable="datalim")
        ax2.legend(fontsize=7, ncol=2, loc="best", frameon=False)
    ax3.set_title(f"{family} shapes along the take (colour = time)")
    ax2.set_title("side view (x-z); dots = tracked levels")
    ax2.set_xlabel("x (mm)")
    ax2.set_ylabel("z (mm, base tangent)")
    style_axes(ax2)
    return save(fig, path, options)


def workspace(path: Path, tips: np.ndarray, levels: np.ndarray | None,
              level_names: list[str] | None, time: np.ndarray, *, options: FigureOptions = FigureOptions()) -> Path:
    """Tip and tracked-level positions over the take: 3-D and two projections."""
    fig = new_figure(12, 4.4)
    ax3 = fig.add_subplot(1, 3, 1, projection="3d")
    axs = [fig.add_subplot(1, 3, 2), fig.add_subplot(1, 3, 3)]
    ok = np.all(np.isfinite(tips), axis=1)
    sc = ax3.scatter(tips[ok, 0], tips[ok, 1], tips[ok, 2], c=time[ok], cmap="viridis", s=6)
    pts = [tips[ok]]
    if levels is not None and level_names:
        for j, name in enumerate(level_names):
            lv = levels[:, j]
            g = np.all(np.isfinite(lv), axis=1)
            c = LEVEL_COLORS[j % len(LEVEL_COLORS)]
            ax3.scatter(lv[g, 0], lv[g, 1], lv[g, 2], s=3, alpha=0.5, color=c, label=name)
            for ax, (a, b) in zip(axs, [(0, 1), (0, 2)]):
                ax.scatter(lv[g, a], lv[g, b], s=3, alpha=0.5, color=c, label=name)
            pts.append(lv[g])
    for ax, (a, b), lab in zip(axs, [(0, 1), (0, 2)], [("x", "y"), ("x", "z")]):
        ax.scatter(tips[ok, a], tips[ok, b], c=time[ok], cmap="viridis", s=6, label="tip")
        ax.set_xlabel(f"{lab[0]} (mm)")
        ax.set_ylabel(f"{lab[1]} (mm{', base tangent' if lab[1] == 'z' else ''})")
        ax.set_aspect("equal", adjustable="datalim")
        style_axes(ax)
    axs[0].legend(fontsize=7, markerscale=3, frameon=False)
    axs[0].set_title("top view (x-y)", fontsize=10)
    axs[1].set_title("side view (x-z)", fontsize=10)
    equal_3d(ax3, np.concatenate(pts))
    ax3.set_title("workspace: tip (colour = time), levels", fontsize=10)
    fig.colorbar(sc, ax=axs[1], label="time (s)", shrink=0.8)
    return save(fig, path, options)


def length_energy(path: Path, time: np.ndarray, length: np.ndarray, energy: np.ndarray,
                  family: str, measured_length: np.ndarray | None = None,
                  nominal_length: float | None = None, *, options: FigureOptions = FigureOptions()) -> Path:
    """Backbone length and bending energy over the take."""
    fig = new_figure(10, 5.5)
    ax1, ax2 = fig.subplots(2, 1, sharex=True)
    ax1.plot(time, length, color=color(family), lw=1.4, label=f"{family} backbone length")
    if measured_length is not None and np.any(np.isfinite(measured_length)):
        ax1.plot(time, measured_length, color=REFERENCE["color"], lw=1.0, ls="--",
                 zorder=REFERENCE["zorder"], label="measured: mean potentiometer length")
    if nominal_length is not None:
        ax1.axhline(nominal_length, color="#888888", lw=0.8, ls=":", label="nominal length")
    ax1.set_ylabel("length (mm)")
    ax1.legend(fontsize=8, frameon=False)
    ax2.plot(time, energy, color=color(family), lw=1.4)
    ax2.set_ylabel("bending energy ∫κ² ds (1/mm)")
    ax2.ticklabel_format(axis="y", style="sci", scilimits=(-2, 3))
    ax2.set_xlabel("time (s)")
    for ax in (ax1, ax2):
        style_axes(ax)
    ax1.set_title("backbone length and bending energy over the take")
    return save(fig, path, options)
