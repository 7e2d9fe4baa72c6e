"""Figures of ``phshape ik`` / ``phshape fk`` (thesis Figs. 4.7-4.9 and 4.14)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from phshape.plot import color, equal_3d, new_figure, save, style_axes

_NAMES = ("L1", "L2", "L3", "l1", "l2", "l3")


def lengths_over_take(path: Path, time: np.ndarray, est: dict, measured: np.ndarray,
                      tubes: list[int], title: str) -> Path:
    """One panel per tube: each method's length and the measurement over the take."""
    fig = new_figure(11, 2.5 * len(tubes) + 0.6)
    axs = fig.subplots(len(tubes), 1, sharex=True)
    for ax, k in zip(np.atleast_1d(axs), tubes):
        ax.plot(time, measured[:, k], color="k", lw=2.2, alpha=0.35, label="measured")
        for i, (m, e) in enumerate(est.items()):
            ax.plot(time, e[:, k], color=color(m, i), lw=1.2, label=m)
        ax.set_ylabel(f"{_NAMES[k]} (mm)")
        style_axes(ax)
    np.atleast_1d(axs)[0].legend(fontsize=8, frameon=False, ncol=len(est) + 1, loc="upper right")
    np.atleast_1d(axs)[0].set_title(title)
    np.atleast_1d(axs)[-1].set_xlabel("time (s)")
    return save(fig, path)


def ik_errors(path: Path, est: dict, measured: np.ndarray) -> Path:
    """Box plots of |error| per tube and method."""
    fig = new_figure(10, 4)
    ax = fig.add_subplot(1, 1, 1)
    methods = list(est)
    width = 0.8 / max(len(methods), 1)
    for i, m in enumerate(methods):
        data = []
        for k in range(6):
            e = np.abs(est[m][:, k] - measured[:, k])
            data.append(e[np.isfinite(e)])
        pos = np.arange(6) + (i - (len(methods) - 1) / 2) * width
        bp = ax.boxplot(data, positions=pos, widths=width * 0.9, patch_artist=True,
                        showfliers=False, manage_ticks=False)
        for box in bp["boxes"]:
            box.set_facecolor(color(m, i))
            box.set_alpha(0.8)
        ax.plot([], [], color=color(m, i), lw=6, label=m)
    ax.set_xticks(np.arange(6), _NAMES)
    ax.set_ylabel("|estimated - measured| (mm)")
    ax.set_title("tube-length errors (boxes: quartiles, whiskers: 1.5 IQR)")
    ax.legend(fontsize=8, frameon=False)
    style_axes(ax)
    return save(fig, path)


def fk_trajectory(path: Path, ref: np.ndarray, tips: dict) -> Path:
    """Tracked tip trajectory and each FKM's (3-D and x-z view)."""
    fig = new_figure(11, 5)
    ax3 = fig.add_subplot(1, 2, 1, projection="3d")
    ax2 = fig.add_subplot(1, 2, 2)
    ax3.plot(ref[:, 0], ref[:, 1], ref[:, 2], color="k", lw=2.5, alpha=0.4, label="tracked")
    ax2.plot(ref[:, 0], ref[:, 2], color="k", lw=2.5, alpha=0.4, label="tracked")
    pts = [ref]
    for i, (m, t) in enumerate(tips.items()):
        ax3.plot(t[:, 0], t[:, 1], t[:, 2], color=color(m, i), lw=1.2, label=m)
        ax2.plot(t[:, 0], t[:, 2], color=color(m, i), lw=1.2, label=m)
        pts.append(t)
    equal_3d(ax3, np.concatenate(pts))
    ax2.set_xlabel("x (mm)")
    ax2.set_ylabel("z (mm)")
    ax2.set_aspect("equal", adjustable="datalim")
    ax2.legend(fontsize=8, frameon=False)
    style_axes(ax2)
    ax3.set_title("tip trajectory (base frame)")
    return save(fig, path)


def fk_errors(path: Path, time: np.ndarray, ref: np.ndarray, tips: dict) -> Path:
    fig = new_figure(10, 3.6)
    ax = fig.add_subplot(1, 1, 1)
    for i, (m, t) in enumerate(tips.items()):
        ax.plot(time, np.linalg.norm(t - ref, axis=1), color=color(m, i), lw=1.2, label=m)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("tip position error (mm)")
    ax.set_yscale("log")
    ax.legend(fontsize=8, frameon=False)
    style_axes(ax)
    return save(fig, path)
