"""Figures of ``phshape calibrate``: learning curves and correction sizes."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from phshape.plot import FigureOptions, new_figure, save, style_axes


def learning_curves(path: Path, fits: dict, *, options: FigureOptions = FigureOptions()) -> Path:
    """Train/validation MSE per epoch of every fitted network (log scale)."""
    k = max(len(fits), 1)
    fig = new_figure(4.2 * k, 3.6)
    for i, (name, fit) in enumerate(fits.items()):
        ax = fig.add_subplot(1, k, i + 1)
        lc = np.asarray(fit.learning_curve)
        ep = np.arange(lc.shape[0])
        ax.semilogy(ep, lc[:, 0], color="#0072B2", label="train")
        ax.semilogy(ep, lc[:, 1], color="#D55E00", label="validation")
        ax.axvline(fit.best_epoch, color="#888888", ls=":", lw=1,
                   label=f"kept: epoch {fit.best_epoch}")
        ax.set_title(name, fontsize=10)
        ax.set_xlabel("epoch")
        if i == 0:
            ax.set_ylabel("MSE (output units²)")
        ax.legend(fontsize=7, frameon=False)  # every panel readable on its own
        style_axes(ax)
    return save(fig, path, options)


def correction_sizes(path: Path, cp: np.ndarray, corrected: np.ndarray, moved: np.ndarray,
                     least_squares=None, *, options: FigureOptions = FigureOptions()) -> Path:
    """Histogram of how far the calibration moves P2/P3 (thesis rule and least squares)."""
    fig = new_figure(7, 3.8)
    ax = fig.add_subplot(1, 1, 1)
    d = np.linalg.norm(corrected[:, 2:4] - cp[:, 2:4], axis=2).max(axis=1)
    d = d[np.isfinite(d)]
    bins = np.linspace(0, np.percentile(d, 99) if d.size else 1, 40)
    ax.hist(d, bins=bins, color="#0072B2", alpha=0.75, label="thesis rule (P2 or P3 per junction)")
    if least_squares is not None:
        ls = np.asarray(least_squares.control_points)
        d2 = np.linalg.norm(ls[:, 2:4] - cp[:, 2:4], axis=2).max(axis=1)
        d2 = d2[np.isfinite(d2)]
        ax.hist(d2, bins=bins, color="#D55E00", alpha=0.6, label="least squares (P2 and P3)")
    ax.set_xlabel("largest control-point move (mm)")
    ax.set_ylabel("frames")
    ax.legend(fontsize=8, frameon=False)
    ax.set_title("how far the calibration moves the free control points")
    style_axes(ax)
    return save(fig, path, options)
