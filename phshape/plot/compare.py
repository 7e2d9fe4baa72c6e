"""Figures of the curve comparison (``phshape compare-curves``; thesis Figs. 3.19-3.27)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from phshape.plot import REFERENCE, FigureOptions, equal_3d, new_figure, save, style, style_axes

#: Marker colours of tie groups in the winner map (greys: no curve family uses them).
TIE_COLORS = ["#BBBBBB", "#777777", "#DDDDDD", "#444444"]


#: Per-posture lines with more postures than this are drawn from a min/max envelope of
#: :data:`LINE_BINS` bins (about one per pixel column: the drawn line looks the same, spikes and
#: gaps included); shorter takes are drawn point by point.
LINE_POINTS = 20_000
LINE_BINS = 2_000


def minmax_decimate(y: np.ndarray, bins: int = LINE_BINS, width: int | None = None) -> np.ndarray:
    """Sorted indices of ``y`` that keep each of ``bins`` equal runs' min, max and first NaN.

    A line through these points covers the same vertical range in every bin as the full line,
    and breaks where the full line breaks (NaN), so a long series draws alike from ~3 points
    per bin. ``width``: the bins' width in points instead (a block of a longer series, cut on
    bin boundaries, then keeps what the whole series keeps in those bins).
    """
    y = np.asarray(y, dtype=float)
    n = y.size
    w = int(width) if width else max(-(-n // bins), 1)
    pad = np.full(-(-n // w) * w, np.nan)
    pad[:n] = y
    blocks = pad.reshape(-1, w)
    fin = np.isfinite(blocks)
    base = np.arange(blocks.shape[0]) * w
    lo = np.argmin(np.where(fin, blocks, np.inf), axis=1) + base
    hi = np.argmax(np.where(fin, blocks, -np.inf), axis=1) + base
    gap = np.argmax(~fin, axis=1) + base
    keep = np.concatenate([lo[fin.any(axis=1)], hi[fin.any(axis=1)], gap[(~fin).any(axis=1)]])
    return np.unique(keep[keep < n])


def _one_per_bin(xs: np.ndarray, n: int, bins: int = LINE_BINS) -> np.ndarray:
    """The first of the sorted positions ``xs`` (of ``n``) in each of ``bins`` equal bins."""
    b = (xs * bins) // max(n, 1)
    return xs[np.r_[True, b[1:] != b[:-1]]] if xs.size else xs


def _line_kw(name: str, i: int) -> dict:
    kw = style(name, i)
    if name == "bezier":       # the same curve as hermite: thinner, dashed, on top
        kw.update(lw=1.0, zorder=3)
    else:
        kw.update(lw=1.4)
    return kw


def error_per_posture(path: Path, frames: np.ndarray, means: dict[str, np.ndarray],
                      no_solution: dict[str, np.ndarray] | None = None, *, options: FigureOptions = FigureOptions()) -> Path:
    """Per-posture mean marker distance for each curve (thesis Fig. 3.26).

    ``no_solution[c]`` (n,) bool: postures with a pose where curve c has no solution; they are
    marked with crosses on the axis in that curve's colour instead of leaving silent gaps.
    """
    x = np.arange(frames.size)
    lines = []
    for name, m in means.items():
        fin = np.isfinite(m)
        lab = f"{name} (mean {np.nanmean(m):.3g} mm over {int(fin.sum())})" if fin.any() else name
        ns = no_solution.get(name) if no_solution else None
        xs = None
        if ns is not None and ns.any():
            lab += f"; × no solution: {int(ns.sum())}"
            xs = x[ns] if x.size <= LINE_POINTS else _one_per_bin(x[ns], x.size)
        keep = x if x.size <= LINE_POINTS else minmax_decimate(m)
        lines.append(PostureLine(name, x[keep], m[keep], xs, lab))
    return draw_error_per_posture(path, lines, options=options)


@dataclass(frozen=True)
class PostureLine:
    """One curve of :func:`draw_error_per_posture`: the points drawn (already decimated)."""

    name: str
    x: np.ndarray                  # posture index along the take
    y: np.ndarray                  # mean distance (mm), NaN breaks the line
    crosses: np.ndarray | None     # indices marked "no solution" on the axis
    label: str


def draw_error_per_posture(path: Path, lines: list[PostureLine], *, options: FigureOptions = FigureOptions()) -> Path:
    """The figure of :func:`error_per_posture` from the points to draw (a streamed take's)."""
    fig = new_figure(11, 4.6)
    ax = fig.add_subplot(1, 1, 1)
    for i, ln in enumerate(lines):
        kw = _line_kw(ln.name, i)
        if ln.crosses is not None:
            ax.plot(ln.crosses, np.zeros(ln.crosses.size), "x", color=kw["color"], ms=4,
                    mew=0.9, clip_on=False, zorder=6, label="_nolegend_")
        ax.plot(ln.x, ln.y, label=ln.label, **kw)
    ax.set_xlabel("posture (index along the take)")
    ax.set_ylabel("mean distance of tracked levels (mm)")
    ax.set_ylim(bottom=0)
    ax.set_title("marker distance per posture")
    ax.legend(fontsize=8, frameon=False, ncol=2)
    style_axes(ax)
    return save(fig, path, options)


def win_share(path: Path, names: list[str], counts: list[float], n_common: int, *, options: FigureOptions = FigureOptions()) -> Path:
    """Share of postures each curve is closest (a tie between k curves gives each 1/k)."""
    fig = new_figure(7.5, 4.2)
    ax = fig.add_subplot(1, 1, 1)
    pct = [100.0 * c / n_common if n_common else 0.0 for c in counts]
    bars = ax.bar(names, pct, color=[style(n, i)["color"] for i, n in enumerate(names)],
                  edgecolor="k", lw=0.5)
    for b, c, p in zip(bars, counts, pct):
        cs = f"{int(c)}" if float(c).is_integer() else f"{c:.1f}"
        ax.text(b.get_x() + b.get_width() / 2, b.get_height() + 1, f"{cs}\n({p:.1f} %)",
                ha="center", va="bottom", fontsize=8)
    ax.set_ylabel("postures where the curve is closest (%)")
    ax.set_ylim(0, max(pct + [1]) * 1.25 + 5)
    ax.set_title(f"best curve per posture ({n_common} postures where every curve exists;\n"
                 "ties split equally)", fontsize=10)
    style_axes(ax)
    return save(fig, path, options)


def error_per_level(path: Path, level_names: list[str], dists: dict[str, np.ndarray], *, options: FigureOptions = FigureOptions()) -> Path:
    """Mean distance per tracked level and curve (grouped bars)."""
    fig = new_figure(8, 4.4)
    ax = fig.add_subplot(1, 1, 1)
    names = list(dists)
    width = 0.8 / max(len(names), 1)
    x = np.arange(len(level_names))
    for i, name in enumerate(names):
        d = dists[name]
        mean = np.array([np.nanmean(d[:, j]) if np.any(np.isfinite(d[:, j])) else np.nan
                         for j in range(len(level_names))])
        ax.bar(x + (i - (len(names) - 1) / 2) * width, mean, width, color=style(name, i)["color"],
               edgecolor="k", lw=0.4, label=name)
    ax.set_xticks(x, level_names)
    ax.set_ylabel("mean distance (mm)")
    ax.set_title("marker distance per tracked level")
    ax.legend(fontsize=8, frameon=False)
    style_axes(ax)
    return save(fig, path, options)


def best_worst_postures(path: Path, frame_ids: list[int], titles: list[str],
                        curves: list[dict[str, np.ndarray]], levels: list[np.ndarray],
                        tips: list[np.ndarray], level_names: list[str] | None = None,
                        deviations: list[dict] | None = None, suptitle: str = "", *, options: FigureOptions = FigureOptions()) -> Path:
    """Selected postures in 3-D with tracked points and every curve (thesis Figs. 3.19, 3.27).

    Below each 3-D view a deviation view: each curve's distance to the reference against h
    along the backbone, since 1-5 mm differences are invisible at the scale of the arm.
    ``deviations[j][curve]`` is ``(h, d, kind)``: ``kind`` "truth" (a line over the true
    samples, tracked levels as markers added by the caller) or "levels".
    """
    k = len(frame_ids)
    rows = 2 if deviations is not None else 1
    fig = new_figure(5.0 * k + 0.4, 5.4 + 3.2 * (rows - 1))
    gs = fig.add_gridspec(rows, k, height_ratios=[5.4, 3.2][:rows])
    for j in range(k):
        ax = fig.add_subplot(gs[0, j], projection="3d")
        pts = [levels[j], tips[j][None, :], np.zeros((1, 3))]
        for i, (name, b) in enumerate(curves[j].items()):
            if np.all(np.isfinite(b)):
                ax.plot(b[:, 0], b[:, 1], b[:, 2], label=name, **_line_kw(name, i))
                pts.append(b)
        lv = levels[j]
        ax.scatter(lv[:, 0], lv[:, 1], lv[:, 2], color=REFERENCE["color"], s=26, marker="o",
                   depthshade=False, label="tracked levels", zorder=10)
        ax.scatter(*tips[j], color=REFERENCE["color"], marker="^", s=30, depthshade=False,
                   label="tracked tip", zorder=10)
        equal_3d(ax, np.concatenate([p for p in pts if p.size]))
        ax.set_title(titles[j], fontsize=9)
        if j == 0:
            ax.legend(fontsize=7, loc="upper left", frameon=False)
        if deviations is not None:
            _deviation(fig.add_subplot(gs[1, j]), deviations[j], j == 0)
    if suptitle:
        fig.suptitle(suptitle, fontsize=10)
    return save(fig, path, options)


def _deviation(ax, dev: dict, legend: bool) -> None:
    for i, (name, (h, d, kind)) in enumerate(dev.items()):
        kw = _line_kw(name, i)
        if kind == "truth":
            ax.plot(h, d, label=name, **kw)
        else:
            ax.plot(h, d, marker="o", ms=3.5, label=name, **kw)
    ax.set_xlim(0, 1)
    ax.set_ylim(bottom=0)
    ax.set_xlabel("h along the backbone (0 base, 1 tip)")
    kinds = {v[2] for v in dev.values()}
    ax.set_ylabel("distance to truth (mm)" if kinds == {"truth"} else
                  "distance to tracked level (mm)", fontsize=9)
    if legend:
        ax.legend(fontsize=7, frameon=False, ncol=2)
    style_axes(ax)


def winner_map(path: Path, tips: np.ndarray, winners: list[tuple[str, ...]],
               names: list[str], *, options: FigureOptions = FigureOptions()) -> Path:
    """Tip positions coloured by the closest curve; postures where curves tie are shown as ties.

    ``winners[f]``: the tuple of curves tied for closest in posture f (empty: not compared).
    """
    fig = new_figure(11, 4.8)
    axs = [fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2)]
    groups = sorted({w for w in winners if w},
                    key=lambda w: (len(w) > 1, [names.index(c) for c in w]))
    ties = [w for w in groups if len(w) > 1]
    for ax, (a, b), lab in zip(axs, [(0, 1), (0, 2)], [("x", "y"), ("x", "z")]):
        for w in groups:
            sel = np.array([x == w for x in winners], dtype=bool)
            if len(w) == 1:
                c, mk, label = style(w[0], names.index(w[0]))["color"], "o", w[0]
            else:
                c, mk = TIE_COLORS[ties.index(w) % len(TIE_COLORS)], "s"
                label = "tie: " + " = ".join(w)
            ax.scatter(tips[sel, a], tips[sel, b], s=14, color=c, marker=mk, edgecolor="k",
                       lw=0.25, label=f"{label} ({int(sel.sum())})")
        ax.set_xlabel(f"tip {lab[0]} (mm)")
        ax.set_ylabel(f"tip {lab[1]} (mm)")
        ax.set_aspect("equal", adjustable="datalim")
        style_axes(ax)
    axs[0].legend(fontsize=8, frameon=False)
    fig.suptitle("where in the workspace each curve is closest (common postures; ties shown as ties)")
    return save(fig, path, options)


def truth_error_vs_h(path: Path, h: np.ndarray, dists: dict[str, np.ndarray], *, options: FigureOptions = FigureOptions()) -> Path:
    """Distance of the true backbone to each curve against h: median and 90 % band over postures.

    ``h`` (n, k) and ``dists[c]`` (n, k), NaN for padding / frames without truth or solution.
    """
    fig = new_figure(9, 4.4)
    ax = fig.add_subplot(1, 1, 1)
    grid = np.linspace(0.0, 1.0, 101)
    for i, (name, d) in enumerate(dists.items()):
        rows = [np.interp(grid, hh[np.isfinite(hh) & np.isfinite(dd)],
                          dd[np.isfinite(hh) & np.isfinite(dd)])
                for hh, dd in zip(h, d) if np.sum(np.isfinite(hh) & np.isfinite(dd)) >= 2]
        if not rows:
            continue
        r = np.asarray(rows)
        kw = _line_kw(name, i)
        med = np.median(r, axis=0)
        ax.plot(grid, med, label=f"{name} (median over {len(rows)} postures)", **kw)
        ax.fill_between(grid, np.percentile(r, 5, axis=0), np.percentile(r, 95, axis=0),
                        color=kw["color"], alpha=0.12, lw=0, label="_nolegend_")
    ax.set_xlim(0, 1)
    ax.set_ylim(bottom=0)
    ax.set_xlabel("h along the true backbone (0 base, 1 tip)")
    ax.set_ylabel("distance to the curve (mm)")
    ax.set_title("error against the ground truth along the backbone (band: 5-95 % of postures)")
    ax.legend(fontsize=8, frameon=False)
    style_axes(ax)
    return save(fig, path, options)
