"""Figures of the loaded-manipulation model (``phshape load-model``, ``reconstruct --load-model``).

Thesis section 4.3: learning curves of the network, predicted vs. tracked loaded tips
(Fig. 4.11/4.12 style side views), errors per mass, and the shapes from the predicted and the
tracked loaded pose (Fig. 4.13). Positions in mm, base frame.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib import cm

from phshape.plot import FigureOptions, color, equal_3d, new_figure, save, style_axes

_PRED = color("quintic-ph")
_TRACKED = color("measured")
_FREE = "#999999"


def learning_curve(path: Path, curve: np.ndarray, best_epoch: int, stop_reason: str, *, options: FigureOptions = FigureOptions()) -> Path:
    """Train and validation MSE per epoch (log scale), the kept epoch marked.

    curve : (n_epochs + 1, 2) train, validation MSE in output units.
    """
    fig = new_figure(7.5, 4.2)
    ax = fig.add_subplot(1, 1, 1)
    ep = np.arange(curve.shape[0])
    ax.semilogy(ep, curve[:, 0], color=_PRED, lw=1.5, label="train")
    if np.any(np.isfinite(curve[:, 1])):
        ax.semilogy(ep, curve[:, 1], color="#D55E00", lw=1.5, label="validation")
    ax.axvline(best_epoch, color="#555555", ls="--", lw=0.9,
               label=f"kept: epoch {best_epoch} (stop: {stop_reason})")
    ax.set_xlabel("epoch (Levenberg-Marquardt iteration)")
    ax.set_ylabel("MSE (output units)")
    ax.set_title("load model: learning curves")
    ax.legend(frameon=False, fontsize=8)
    style_axes(ax)
    return save(fig, path, options)


def predicted_vs_tracked(path: Path, free: np.ndarray, tracked: np.ndarray, pred: np.ndarray,
                         mass: np.ndarray, label: str, *, options: FigureOptions = FigureOptions()) -> Path:
    """Free-load, tracked loaded and predicted loaded tips; error histogram.

    free, tracked, pred : (n, 3) mm; mass : (n,) g.
    """
    fig = new_figure(13, 4.6)
    axs = fig.subplots(1, 3)
    masses = np.unique(mass)
    cmap = cm.viridis
    for k, (a, b) in enumerate([(0, 2), (1, 2)]):
        ax = axs[k]
        ax.scatter(free[:, a], free[:, b], s=10, color=_FREE, label="free-load tip (input)")
        # the tracked tips are the reference: black open circles, drawn on top of the
        # predictions; each mass's predictions get their own colour (no two series share one)
        ax.scatter(tracked[:, a], tracked[:, b], s=26, facecolor="none", edgecolor="#000000",
                   lw=0.9, label="tracked loaded tip", zorder=5)
        for i, m in enumerate(masses):
            sel = mass == m
            c = cmap(i / max(len(masses) - 1, 1))
            ax.scatter(pred[sel, a], pred[sel, b], s=10, marker="x", color=c, lw=1.0,
                       label=f"predicted {m:g} g")
        seg = np.stack([free[:, [a, b]], pred[:, [a, b]]], axis=1)
        for s in seg[:: max(1, len(seg) // 60)]:
            ax.plot(s[:, 0], s[:, 1], color="#bbbbbb", lw=0.5, zorder=0)
        ax.set_xlabel(f"{'xyz'[a]} (mm)")
        ax.set_ylabel(f"{'xyz'[b]} (mm)")
        ax.set_aspect("equal", adjustable="datalim")
        style_axes(ax)
    axs[0].set_title(f"{label}: circles tracked, crosses predicted (colour: mass)")
    axs[1].set_title("side view y-z")
    axs[0].legend(fontsize=7, frameon=False, loc="best")
    err = np.linalg.norm(pred - tracked, axis=1)
    base = np.linalg.norm(free - tracked, axis=1)
    ax = axs[2]
    hi = max(float(np.nanmax(base)) if base.size else 1.0, 1e-3)
    bins = np.linspace(0.0, hi * 1.05, 40)
    ax.hist(base[np.isfinite(base)], bins=bins, color=_FREE, alpha=0.8,
            label=f"free-load tip (used unchanged: mean {np.nanmean(base):.2f} mm)")
    ax.hist(err[np.isfinite(err)], bins=bins, color=_PRED, alpha=0.9,
            label=f"load model (all masses: mean {np.nanmean(err):.2f} mm)")
    ax.set_xlabel("tip position error vs. tracked loaded tip (mm)")
    ax.set_ylabel("pairs")
    ax.set_title("tip error")
    ax.legend(fontsize=8, frameon=False)
    style_axes(ax)
    return save(fig, path, options)


def error_by_mass(path: Path, rows: list[dict], *, options: FigureOptions = FigureOptions()) -> Path:
    """Mean tip error per mass (test set and held-out masses): model vs. the free-load pose."""
    fig = new_figure(7.5, 4.2)
    ax = fig.add_subplot(1, 1, 1)
    per = [r for r in rows if r["mass_g"] != "all" and r["n"] > 0]
    ms = np.array([float(r["mass_g"]) for r in per])
    model = np.array([r["tip_mean_mm"] for r in per], dtype=float)
    base = np.array([r["baseline_tip_mean_mm"] for r in per], dtype=float)
    hold = np.array([r["set"] == "holdout" for r in per])
    order = np.argsort(ms)
    # Log scale: the free-load error is exactly 0 at 0 g (the input is the output), not drawn.
    base = np.where(base > 0, base, np.nan)
    model = np.where(model > 0, model, np.nan)
    ax.plot(ms[order], base[order], "o-", color=_FREE, label="free-load pose unchanged")
    ax.plot(ms[order], model[order], "o-", color=_PRED, label="load model")
    if hold.any():
        ax.scatter(ms[hold], model[hold], s=110, facecolor="none", edgecolor="#D55E00", lw=1.6,
                   zorder=4, label="held-out mass (not in the fit)")
    ax.set_yscale("log")
    ax.set_xlabel("payload mass (g)")
    ax.set_ylabel("mean tip position error (mm)")
    ax.set_title("tip error per mass (test pairs; held-out masses: all pairs)")
    ax.legend(frameon=False, fontsize=8)
    style_axes(ax)
    return save(fig, path, options)


def loaded_shapes(path: Path, pred_bb: np.ndarray, trk_bb: np.ndarray, free_bb: np.ndarray,
                  levels: np.ndarray, frames: np.ndarray, mass_g: float,
                  max_shapes: int = 6, *, options: FigureOptions = FigureOptions()) -> Path:
    """Thesis Fig. 4.13: shapes from the predicted and the tracked loaded pose.

    pred_bb, trk_bb, free_bb : (n, n_h, 3) sampled backbones (NaN rows where no curve);
    levels : (n, m, 3) the loaded take's tracked levels.
    """
    ok = np.flatnonzero(np.all(np.isfinite(pred_bb[:, :, 0]), axis=1)
                        & np.all(np.isfinite(trk_bb[:, :, 0]), axis=1))
    fig = new_figure(12, 5.4)
    ax3 = fig.add_subplot(1, 2, 1, projection="3d")
    ax2 = fig.add_subplot(1, 2, 2)
    if ok.size:
        pick = ok[np.unique(np.linspace(0, ok.size - 1, min(max_shapes, ok.size)).round()
                            .astype(int))]
        for j, i in enumerate(pick):
            lab = j == 0
            # The predicted shape is drawn wide and the tracked one thin and dashed on top, so
            # both stay visible when they coincide.
            ax3.plot(*free_bb[i].T, color=_FREE, lw=1.0, ls=":")
            ax3.plot(*pred_bb[i].T, color=_PRED, lw=3.2, alpha=0.75)
            ax3.plot(*trk_bb[i].T, color=_TRACKED, lw=1.1, ls="--")
            ax2.plot(free_bb[i, :, 0], free_bb[i, :, 2], color=_FREE, lw=1.0, ls=":",
                     label="free-load shape" if lab else None)
            ax2.plot(pred_bb[i, :, 0], pred_bb[i, :, 2], color=_PRED, lw=3.2, alpha=0.75,
                     label="from predicted loaded pose" if lab else None)
            ax2.plot(trk_bb[i, :, 0], trk_bb[i, :, 2], color=_TRACKED, lw=1.1, ls="--",
                     label="from tracked loaded pose" if lab else None)
            lv = levels[i]
            ax3.scatter(lv[:, 0], lv[:, 1], lv[:, 2], color="#D55E00", s=12)
            ax2.scatter(lv[:, 0], lv[:, 2], color="#D55E00", s=12, zorder=4,
                        label="tracked levels (loaded)" if lab else None)
            ax2.annotate(f"{frames[i]}", pred_bb[i, -1, [0, 2]], fontsize=7,
                         xytext=(3, 3), textcoords="offset points")
        equal_3d(ax3, np.concatenate([pred_bb[pick].reshape(-1, 3),
                                      trk_bb[pick].reshape(-1, 3),
                                      free_bb[pick].reshape(-1, 3)]))
        ax2.set_aspect("equal", adjustable="datalim")
        ax2.legend(fontsize=8, frameon=False, loc="best")
    ax3.set_title(f"{mass_g:g} g: predicted (solid) vs tracked (dashed) pose")
    ax2.set_title("side view x-z (numbers: frame)")
    ax2.set_xlabel("x (mm)")
    ax2.set_ylabel("z (mm)")
    style_axes(ax2)
    return save(fig, path, options)


def tip_error_over_frames(path: Path, frames: np.ndarray, err_mm: np.ndarray,
                          free_err_mm: np.ndarray, dist_pred: np.ndarray,
                          dist_trk: np.ndarray, dist_free: np.ndarray | None = None, *, options: FigureOptions = FigureOptions()) -> Path:
    """Tip error (model vs. free-load pose) and the marker distances of the shapes per frame."""
    fig = new_figure(10, 5.5)
    ax1, ax2 = fig.subplots(2, 1, sharex=True)
    ax1.plot(frames, np.where(free_err_mm > 0, free_err_mm, np.nan), color=_FREE, lw=1.2,
             label="free-load pose")
    ax1.plot(frames, np.where(err_mm > 0, err_mm, np.nan), color=_PRED, lw=1.4,
             label="predicted pose")
    ax1.set_ylabel("tip error vs. tracked (mm)")
    ax1.set_yscale("log")
    ax1.legend(fontsize=8, frameon=False)
    if dist_free is not None:
        ax2.plot(frames, dist_free, color=_FREE, lw=1.0, ls=":", label="free-load shape")
    ax2.plot(frames, dist_pred, color=_PRED, lw=3.0, alpha=0.75, label="shape from predicted pose")
    ax2.plot(frames, dist_trk, color=_TRACKED, lw=1.1, ls="--", label="shape from tracked pose")
    ax2.set_ylabel("mean marker distance (mm)")
    ax2.set_xlabel("frame")
    ax2.legend(fontsize=8, frameon=False)
    for ax in (ax1, ax2):
        style_axes(ax)
    ax1.set_title("loaded take: tip error and marker distances")
    return save(fig, path, options)
