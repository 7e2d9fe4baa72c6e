"""Figures of ``phshape ik`` / ``phshape fk`` (thesis Figs. 4.7-4.9 and 4.14)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.patches import Patch

from phshape.plot import REFERENCE, FigureOptions, equal_3d, new_figure, save, style, style_axes
from phshape.plot.compare import LINE_POINTS, minmax_decimate

#: Tube names as mathtext: total lengths L_i and section-1 lengths ell_i (``l1`` reads as ``I1``).
_NAMES = ("$L_1$", "$L_2$", "$L_3$", r"$\ell_1$", r"$\ell_2$", r"$\ell_3$")


def lengths_over_take(path: Path, time: np.ndarray, est: dict, measured: np.ndarray,
                      tubes: list[int], title: str, names: list[str] | None = None, *, options: FigureOptions = FigureOptions()) -> Path:
    """One panel per tube: each method's length and the measurement over the take.

    ``names`` labels every column of ``measured`` (default the CBHA's L1..L3, l1..l3). Takes of
    more than :data:`~phshape.plot.compare.LINE_POINTS` frames draw each line from its min/max
    envelope (:func:`~phshape.plot.compare.minmax_decimate`): the same look, a few thousand points.
    """
    labels = _NAMES if names is None else [_mathtext(nm) for nm in names]
    fig = new_figure(11, 2.5 * len(tubes) + 0.6)
    axs = fig.subplots(len(tubes), 1, sharex=True)
    for ax, k in zip(np.atleast_1d(axs), tubes):
        for i, (m, e) in enumerate(est.items()):
            keep = _line_points(e[:, k])
            ax.plot(time[keep], e[keep, k], lw=1.3, label=m, **style(m, i))
        # the reference on top, black dashed, so no estimate hides it
        keep = _line_points(measured[:, k])
        ax.plot(time[keep], measured[keep, k], color=REFERENCE["color"], ls="--", lw=1.0,
                zorder=REFERENCE["zorder"], label="measured")
        ax.set_ylabel(f"{labels[k]} (mm)")
        style_axes(ax)
    np.atleast_1d(axs)[0].legend(fontsize=8, frameon=False, ncol=len(est) + 1, loc="upper right")
    np.atleast_1d(axs)[0].set_title(title)
    np.atleast_1d(axs)[-1].set_xlabel("time (s)")
    return save(fig, path, options)


def _line_points(y: np.ndarray) -> np.ndarray | slice:
    """The points of a per-frame line to draw: all of them, or its min/max envelope when long."""
    return slice(None) if y.size <= LINE_POINTS else minmax_decimate(y)


def _mathtext(name: str) -> str:
    """``L2_3`` -> ``$L_{2,3}$`` (actuator 3 of section 2); other names as they are."""
    k, sep, a = name[1:].partition("_")
    return f"$L_{{{k},{a}}}$" if name.startswith("L") and sep and k.isdigit() and a.isdigit() \
        else name


def ik_errors(path: Path, est: dict, measured: np.ndarray, names: list[str] | None = None,
              actuator: str = "tube", *, options: FigureOptions = FigureOptions()) -> Path:
    """Box plots of |error| per actuator and method (``names``: as :func:`lengths_over_take`;
    ``actuator``: "tube" or "tendon", for the title)."""
    labels = _NAMES if names is None else [_mathtext(nm) for nm in names]
    n_cols = len(labels)
    fig = new_figure(max(10.0, 0.8 * n_cols), 4)
    ax = fig.add_subplot(1, 1, 1)
    methods = list(est)
    width = 0.8 / max(len(methods), 1)
    handles = []
    for i, m in enumerate(methods):
        data = []
        for k in range(n_cols):
            e = np.abs(est[m][:, k] - measured[:, k])
            data.append(e[np.isfinite(e)])
        pos = np.arange(n_cols) + (i - (len(methods) - 1) / 2) * width
        bp = ax.boxplot(data, positions=pos, widths=width * 0.9, patch_artist=True,
                        showfliers=False, manage_ticks=False)
        c = style(m, i)["color"]
        for box in bp["boxes"]:
            box.set_facecolor(c)
            box.set_edgecolor("k")
        for med in bp["medians"]:
            med.set_color("k" if c not in ("#332288", "#117733") else "white")
        handles.append(Patch(facecolor=c, edgecolor="k", label=m))
    ax.set_xticks(np.arange(n_cols), labels)
    ax.set_ylabel("|estimated - measured| (mm)")
    ax.set_title(f"{actuator}-length errors (boxes: quartiles, whiskers: 1.5 IQR)")
    ax.legend(handles=handles, fontsize=8, frameon=False)
    style_axes(ax)
    return save(fig, path, options)


def fk_trajectory(path: Path, ref: np.ndarray, tips: dict, *, options: FigureOptions = FigureOptions()) -> Path:
    """Tracked tip trajectory and each FKM's (3-D and x-z view)."""
    fig = new_figure(11, 5)
    ax3 = fig.add_subplot(1, 2, 1, projection="3d")
    ax2 = fig.add_subplot(1, 2, 2)
    pts = [ref]
    for i, (m, t) in enumerate(tips.items()):
        ax3.plot(t[:, 0], t[:, 1], t[:, 2], lw=1.3, label=m, **style(m, i))
        ax2.plot(t[:, 0], t[:, 2], lw=1.3, label=m, **style(m, i))
        pts.append(t)
    ref_kw = {"color": REFERENCE["color"], "ls": "--", "lw": 1.0, "zorder": REFERENCE["zorder"]}
    ax3.plot(ref[:, 0], ref[:, 1], ref[:, 2], label="tracked", **ref_kw)
    ax2.plot(ref[:, 0], ref[:, 2], label="tracked", **ref_kw)
    equal_3d(ax3, np.concatenate(pts))
    ax2.set_xlabel("x (mm)")
    ax2.set_ylabel("z (mm, base tangent)")
    ax2.set_aspect("equal", adjustable="datalim")
    ax2.legend(fontsize=8, frameon=False)
    style_axes(ax2)
    ax3.set_title("tip trajectory (base frame)")
    ax2.set_title("side view (x-z)")
    return save(fig, path, options)


def fk_errors(path: Path, time: np.ndarray, ref: np.ndarray, tips: dict, *, options: FigureOptions = FigureOptions()) -> Path:
    fig = new_figure(10, 3.6)
    ax = fig.add_subplot(1, 1, 1)
    for i, (m, t) in enumerate(tips.items()):
        ax.plot(time, np.linalg.norm(t - ref, axis=1), lw=1.3, label=m, **style(m, i))
    ax.set_xlabel("time (s)")
    ax.set_ylabel("tip position error (mm)")
    ax.set_title("tip position error against the tracked tip")
    ax.set_yscale("log")
    ax.legend(fontsize=8, frameon=False)
    style_axes(ax)
    return save(fig, path, options)
