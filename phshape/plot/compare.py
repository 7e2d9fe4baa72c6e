"""Figures of the curve comparison (``phshape compare-curves``; thesis Figs. 3.19-3.27)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from phshape.plot import color, equal_3d, new_figure, save, style_axes


def error_per_posture(path: Path, frames: np.ndarray, means: dict[str, np.ndarray]) -> Path:
    """Per-posture mean marker distance for each curve (thesis Fig. 3.26)."""
    fig = new_figure(11, 4.6)
    ax = fig.add_subplot(1, 1, 1)
    x = np.arange(frames.size)
    for i, (name, m) in enumerate(means.items()):
        ls = "--" if name == "bezier" else "-"
        ax.plot(x, m, ls, color=color(name, i), lw=1.3 if name != "bezier" else 1.0,
                label=f"{name} (mean {np.nanmean(m):.2f} mm)" if np.any(np.isfinite(m)) else name)
    ax.set_xlabel("posture (index along the take)")
    ax.set_ylabel("mean distance of tracked levels (mm)")
    ax.set_title("marker distance per posture")
    ax.legend(fontsize=8, frameon=False, ncol=3)
    style_axes(ax)
    return save(fig, path)


def win_share(path: Path, names: list[str], counts: list[int], n_common: int) -> Path:
    """Share of postures each curve is closest (ties share the win)."""
    fig = new_figure(7, 4)
    ax = fig.add_subplot(1, 1, 1)
    pct = [100.0 * c / n_common if n_common else 0.0 for c in counts]
    bars = ax.bar(names, pct, color=[color(n, i) for i, n in enumerate(names)], edgecolor="k", lw=0.5)
    for b, c, p in zip(bars, counts, pct):
        ax.text(b.get_x() + b.get_width() / 2, b.get_height() + 1, f"{c}\n({p:.1f} %)",
                ha="center", va="bottom", fontsize=8)
    ax.set_ylabel("postures where the curve is closest (%)")
    ax.set_ylim(0, max(pct + [1]) * 1.25 + 5)
    ax.set_title(f"best curve per posture ({n_common} postures where every curve exists)")
    style_axes(ax)
    return save(fig, path)


def error_per_level(path: Path, level_names: list[str], dists: dict[str, np.ndarray]) -> Path:
    """Mean distance per tracked level and curve (grouped bars, max as a whisker)."""
    fig = new_figure(8, 4.4)
    ax = fig.add_subplot(1, 1, 1)
    names = list(dists)
    width = 0.8 / max(len(names), 1)
    x = np.arange(len(level_names))
    for i, name in enumerate(names):
        d = dists[name]
        with np.errstate(invalid="ignore"):
            mean = np.array([np.nanmean(d[:, j]) if np.any(np.isfinite(d[:, j])) else np.nan
                             for j in range(len(level_names))])
        ax.bar(x + (i - (len(names) - 1) / 2) * width, mean, width, color=color(name, i),
               edgecolor="k", lw=0.4, label=name)
    ax.set_xticks(x, level_names)
    ax.set_ylabel("mean distance (mm)")
    ax.set_title("marker distance per tracked level")
    ax.legend(fontsize=8, frameon=False)
    style_axes(ax)
    return save(fig, path)


def best_worst_postures(path: Path, frame_ids: list[int], titles: list[str],
                        curves: list[dict[str, np.ndarray]], levels: list[np.ndarray],
                        tips: list[np.ndarray], level_names: list[str] | None = None,
                        distances: list[dict[str, np.ndarray]] | None = None) -> Path:
    """Selected postures in 3-D with tracked points and every curve (thesis Figs. 3.19, 3.27).

    With ``distances`` a second row shows each curve's distance to each tracked level, since the
    curves of one posture are usually too close to tell apart at the scale of the arm.
    """
    k = len(frame_ids)
    rows = 2 if distances is not None else 1
    fig = new_figure(5.2 * k, 5.2 + 3.0 * (rows - 1))
    gs = fig.add_gridspec(rows, k, height_ratios=[5.2, 3.0][:rows])
    for j in range(k):
        ax = fig.add_subplot(gs[0, j], projection="3d")
        pts = [levels[j], tips[j][None, :], np.zeros((1, 3))]
        for i, (name, b) in enumerate(curves[j].items()):
            if np.all(np.isfinite(b)):
                ls = "--" if name == "bezier" else "-"
                ax.plot(b[:, 0], b[:, 1], b[:, 2], ls, color=color(name, i), lw=1.6, label=name)
                pts.append(b)
        lv = levels[j]
        ax.scatter(lv[:, 0], lv[:, 1], lv[:, 2], color="k", s=28, depthshade=False,
                   label="tracked levels")
        ax.scatter(*tips[j], color="k", marker="^", s=30, depthshade=False)
        equal_3d(ax, np.concatenate([p for p in pts if p.size]))
        ax.set_title(titles[j], fontsize=9)
        if j == 0:
            ax.legend(fontsize=7, loc="upper left", frameon=False)
        if distances is not None:
            axb = fig.add_subplot(gs[1, j])
            names = list(distances[j])
            m = len(level_names or [])
            width = 0.8 / max(len(names), 1)
            x = np.arange(m)
            for i, name in enumerate(names):
                axb.bar(x + (i - (len(names) - 1) / 2) * width, distances[j][name], width,
                        color=color(name, i), edgecolor="k", lw=0.3, label=name)
            axb.set_xticks(x, level_names or [])
            axb.set_ylabel("distance (mm)")
            style_axes(axb)
    return save(fig, path)


def winner_map(path: Path, tips: np.ndarray, winner: np.ndarray, names: list[str]) -> Path:
    """Tip positions coloured by the closest curve: where in the workspace each curve wins."""
    fig = new_figure(11, 4.6)
    axs = [fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2)]
    for ax, (a, b), lab in zip(axs, [(0, 1), (0, 2)], [("x", "y"), ("x", "z")]):
        for i, name in enumerate(names):
            sel = winner == i
            if sel.any():
                ax.scatter(tips[sel, a], tips[sel, b], s=12, color=color(name, i),
                           edgecolor="k", lw=0.2, label=f"{name} ({int(sel.sum())})")
        ax.set_xlabel(f"tip {lab[0]} (mm)")
        ax.set_ylabel(f"tip {lab[1]} (mm)")
        ax.set_aspect("equal", adjustable="datalim")
        style_axes(ax)
    axs[0].legend(fontsize=8, frameon=False)
    fig.suptitle("where in the workspace each curve is closest (first of tied curves)")
    return save(fig, path)
