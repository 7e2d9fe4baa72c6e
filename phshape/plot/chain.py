"""Figures of a multi-link chain (``phshape chain``; thesis Figs. 5.5-5.8).

Inputs are world-frame millimetres; the figures turn the capture's up axis (Motive: Y) into the
plot's vertical axis so the rope hangs down. One colour per link, the same in both figures.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from phshape.plot import FigureOptions, equal_3d, new_figure, save, style_axes

#: Link colours (Okabe-Ito): arms blue / vermillion, the rope (any middle link) green, ...
LINK_COLORS = ["#0072B2", "#009E73", "#D55E00", "#CC79A7", "#E69F00", "#56B4E9"]


def link_color(i: int) -> str:
    return LINK_COLORS[i % len(LINK_COLORS)]


def _to_plot(points: np.ndarray, up_axis: str) -> np.ndarray:
    """World (x, y, z) -> plot (x, y, z) with the capture's up axis as plot z (a rotation)."""
    p = np.asarray(points, dtype=float)
    if up_axis == "y":
        return np.stack([p[..., 0], -p[..., 2], p[..., 1]], axis=-1)
    return p


def _pick_frames(ok: np.ndarray, k: int) -> np.ndarray:
    idx = np.flatnonzero(ok)
    if idx.size == 0:
        return idx
    return idx[np.unique(np.linspace(0, idx.size - 1, min(k, idx.size)).round().astype(int))]


def chain_frames(path: Path, names: list[str], backbones: list[np.ndarray],
                 levels: list[np.ndarray], frames: np.ndarray, up_axis: str = "y",
                 control_points: list[np.ndarray] | None = None, n_frames: int = 4, *, options: FigureOptions = FigureOptions()) -> Path:
    """The whole chain in a few frames: one 3-D panel each, plus a front view of all of them.

    Parameters
    ----------
    backbones : list of ndarray, shape (n_frames, n_h, 3)
        One per link (NaN rows where the link has no shape).
    levels : list of ndarray, shape (n_frames, m_i, 3)
        Tracked levels per link.
    control_points : list of ndarray, shape (n_frames, 6, 3), optional
    """
    ok = np.all([np.all(np.isfinite(b[:, :, 0]), axis=1) for b in backbones], axis=0)
    pick = _pick_frames(ok, n_frames)
    fig = new_figure(4.0 * max(len(pick), 1) + 1.0, 8.4)
    gs = fig.add_gridspec(2, max(len(pick), 1), height_ratios=[1.25, 1.0])
    bb_p = [_to_plot(b, up_axis) for b in backbones]
    lv_p = [_to_plot(v, up_axis) for v in levels]
    cp_p = [_to_plot(c, up_axis) for c in control_points] if control_points else None
    allpts = np.concatenate([b[pick].reshape(-1, 3) for b in bb_p]
                            + [v[pick].reshape(-1, 3) for v in lv_p]) if pick.size else \
        np.zeros((0, 3))
    for col, f in enumerate(pick):
        ax = fig.add_subplot(gs[0, col], projection="3d")
        for i, name in enumerate(names):
            b = bb_p[i][f]
            ax.plot(b[:, 0], b[:, 1], b[:, 2], color=link_color(i), lw=2.6, label=name)
            if cp_p is not None:
                c = cp_p[i][f]
                ax.plot(c[:, 0], c[:, 1], c[:, 2], color=link_color(i), lw=0.7, ls=":",
                        marker="s", ms=2.5, alpha=0.7)
            v = lv_p[i][f]
            ax.scatter(v[:, 0], v[:, 1], v[:, 2], s=22, color="white", edgecolor="k", lw=0.9,
                       depthshade=False, zorder=5)
        joints = [bb_p[i][f][-1] for i in range(len(names) - 1)]
        if joints:
            j = np.array(joints)
            ax.scatter(j[:, 0], j[:, 1], j[:, 2], s=60, marker="o", color="#333333",
                       depthshade=False)
        ends = np.array([bb_p[0][f][0], bb_p[-1][f][-1]])
        ax.scatter(ends[:, 0], ends[:, 1], ends[:, 2], s=80, marker="s", color="#777777",
                   depthshade=False)
        equal_3d(ax, allpts, ("x (mm)", "-z (mm, depth)", "y (mm, up)") if up_axis == "y"
                 else ("x (mm)", "y (mm)", "z (mm, up)"))
        ax.view_init(elev=16, azim=-58)
        ax.set_title(f"frame {frames[f]}", fontsize=10)
        for lab in (ax.xaxis.label, ax.yaxis.label, ax.zaxis.label):
            lab.set_fontsize(8)
        ax.tick_params(labelsize=7)
        ax.locator_params(nbins=4)
        if col == 0:
            ax.legend(fontsize=8, loc="upper left", frameon=False)
    # front and side views: every picked frame overlaid, light (early) to dark (late)
    ncol = max(len(pick), 1)
    half = max(ncol - 1, 1)   # front view wide, side view narrow
    views = [(fig.add_subplot(gs[1, :half]), 0, "x (mm)", "front view"),
             (fig.add_subplot(gs[1, half:] if ncol > 1 else gs[1, :]), 1,
              "-z (mm, depth)" if up_axis == "y" else "y (mm)", "side view")]
    up_label = f"{'y' if up_axis == 'y' else 'z'} (mm, up)"
    for ax2, a, xlabel, title in views:
        for jj, f in enumerate(pick):
            alpha = 0.3 + 0.7 * jj / max(len(pick) - 1, 1)
            for i, name in enumerate(names):
                b = bb_p[i][f]
                ax2.plot(b[:, a], b[:, 2], color=link_color(i), lw=2.2, alpha=alpha,
                         label=name if jj == len(pick) - 1 else None)
                v = lv_p[i][f]
                ax2.scatter(v[:, a], v[:, 2], s=16, color="white", edgecolor="k", lw=0.7,
                            zorder=4, alpha=alpha)
        ax2.set_aspect("equal", adjustable="datalim")  # fill the panel (no empty quarter)
        ax2.set_xlabel(xlabel)
        ax2.set_ylabel(up_label)
        ax2.set_title(f"{title}, same frames (light = early; white dots: tracked levels)"
                      if a == 0 else title, fontsize=10)
        style_axes(ax2)
    views[0][0].legend(fontsize=8, frameon=False, loc="lower center", ncol=len(names))
    fig.suptitle("chain reconstructed with one quintic PH curve per link "
                 "(dotted: control polygons)", fontsize=11)
    return save(fig, path, options)


def link_errors(path: Path, names: list[str], dists: list[np.ndarray], time: np.ndarray, *, options: FigureOptions = FigureOptions()) -> Path:
    """Marker-distance error per link: distribution (box) and per-frame mean over time."""
    fig = new_figure(11, 4.2)
    ax1, ax2 = fig.subplots(1, 2, width_ratios=[1, 2.2])
    data = [d[np.isfinite(d)] for d in dists]
    present = [i for i, v in enumerate(data) if v.size]
    if present:
        bp = ax1.boxplot([data[i] for i in present], widths=0.55, patch_artist=True,
                         showfliers=True, flierprops={"markersize": 2.5, "alpha": 0.5},
                         medianprops={"color": "#000000", "lw": 1.4})
        ax1.set_xticks(range(1, len(present) + 1), [names[i] for i in present])
        for patch, i in zip(bp["boxes"], present, strict=True):
            patch.set_facecolor(link_color(i))
            patch.set_alpha(0.55)
        for k, i in enumerate(present):
            m = float(np.mean(data[i]))
            ax1.scatter([k + 1], [m], marker="D", color="k", s=18, zorder=5)
            ax1.annotate(f"{m:.1f} mm", (k + 1, m), xytext=(8, 0), textcoords="offset points",
                         fontsize=8, va="center")
    ax1.set_ylabel("distance to the link's curve (mm)")
    ax1.set_title("all levels and frames (◆ mean)", fontsize=10)
    for i, (name, d) in enumerate(zip(names, dists, strict=True)):
        with np.errstate(invalid="ignore"):
            cnt = np.sum(np.isfinite(d), axis=1)
            mean = np.where(cnt > 0, np.nansum(d, axis=1) / np.maximum(cnt, 1), np.nan) \
                if d.shape[1] else np.full(d.shape[0], np.nan)
        ax2.plot(time, mean, color=link_color(i), lw=1.6, label=name)
    ax2.set_xlabel("time (s)")
    ax2.set_ylabel("mean over the link's levels (mm)")
    ax2.set_title("per frame", fontsize=10)
    ax2.legend(fontsize=8, frameon=False)
    for ax in (ax1, ax2):
        style_axes(ax)
        ax.set_ylim(bottom=0)
    return save(fig, path, options)
