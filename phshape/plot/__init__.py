"""Figures (matplotlib, object-oriented API, Agg canvas; no pyplot global state).

Every function takes numpy arrays (mm, base frame) and writes one figure, in every format of the
:class:`FigureOptions` it is given (keyword ``options``; PNG at 200 dpi by default; SVG and PDF
are real vector files with the text kept as text). One style for the whole tool: each curve family and each IK/FK method has a fixed
colour and line style (:data:`STYLES`, colour-blind safe: Okabe-Ito and Paul Tol colours), the
same in every figure and every command, no two sharing a colour; references (tracked, measured,
truth) are black, dashed or with markers, drawn on top of the estimates.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import matplotlib
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from phshape.errors import InputError

#: One (colour, line style) per curve family / method, the same in every figure.
STYLES = {
    # curve families (Okabe-Ito)
    "hermite": ("#E69F00", "-"),
    "bezier": ("#882255", "--"),          # the same cubic as hermite: dashed on top of it
    "cubic-ph": ("#56B4E9", "-"),
    "quintic-ph": ("#0072B2", "-"),
    "quintic-ph-cal": ("#009E73", "-."),
    "arc": ("#CC79A7", "-."),             # also the arc-geometry FKM
    # IK / FK methods (Paul Tol)
    "ph": ("#332288", "-"),
    "pcc-nr": ("#D55E00", "--"),
    "rod": ("#117733", "-"),
    "hybrid": ("#999933", "-."),
}
#: Colours for anything not in STYLES (never used by a listed family or method).
FALLBACK = ["#44AA99", "#AA4499", "#DDCC77", "#88CCEE", "#661100"]
#: References: black, drawn on top (zorder) with a dashed line or markers.
REFERENCE = {"color": "#000000", "ls": "--", "lw": 1.1, "zorder": 5}
REFERENCE_NAMES = ("measured", "tracked", "truth")
#: Kept for callers that index colours by name.
COLORS = {k: v[0] for k, v in STYLES.items()} | {k: "#000000" for k in REFERENCE_NAMES}

FORMATS = ("png", "svg", "pdf")


@dataclass(frozen=True)
class FigureOptions:
    """Which files a figure is written as: ``formats`` (subset of png, svg, pdf) and PNG ``dpi``."""

    formats: tuple[str, ...] = ("png",)
    dpi: int = 200

    def __post_init__(self):
        bad = [f for f in self.formats if f not in FORMATS]
        if bad or not self.formats:
            raise InputError(f"--figure-format: {','.join(bad) or 'empty'} is not a subset of "
                             f"{','.join(FORMATS)}.")
        if not 20 <= int(self.dpi) <= 1200:
            raise InputError(f"--dpi: {self.dpi} is outside 20..1200.")


def parse_formats(spec: str | None) -> tuple[str, ...]:
    """``"png,svg"`` -> ``("png", "svg")`` (validated, duplicates removed, order kept)."""
    if not spec:
        return ("png",)
    items = [s.strip().lower().lstrip(".") for s in spec.split(",") if s.strip()]
    out = tuple(dict.fromkeys(items))
    FigureOptions(out)  # validates
    return out


def style(name: str, i: int = 0) -> dict:
    """Keyword arguments (color, ls) of a family / method / reference for ``ax.plot``."""
    if name in REFERENCE_NAMES:
        return {"color": REFERENCE["color"], "ls": REFERENCE["ls"], "zorder": REFERENCE["zorder"]}
    c, ls = STYLES.get(name, (FALLBACK[i % len(FALLBACK)], "-"))
    return {"color": c, "ls": ls}


def color(name: str, i: int = 0) -> str:
    return style(name, i)["color"]


def new_figure(width: float = 8.0, height: float = 5.0) -> Figure:
    fig = Figure(figsize=(width, height), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


_VECTOR_RC = {"svg.fonttype": "none", "pdf.fonttype": 42, "ps.fonttype": 42,
              "svg.hashsalt": "phshape", "pdf.compression": 6}


def save(fig: Figure, path: Path, options: FigureOptions = FigureOptions()) -> Path:
    """Write ``fig`` as ``path`` with each suffix of ``options.formats`` (atomic per file).

    Returns the file a report embeds: the PNG if one is written, else the SVG, else the PDF.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    opts = options
    written = {}
    with matplotlib.rc_context(_VECTOR_RC):
        for fmt in opts.formats:
            target = path.with_suffix(f".{fmt}")
            tmp = target.with_name(f".{target.name}.tmp.{fmt}")
            meta = {"Creator": "phshape"} if fmt != "png" else {"Software": "phshape"}
            if fmt == "svg":
                meta = {"Creator": "phshape", "Date": None}
            elif fmt == "pdf":
                meta = {"Creator": "phshape", "CreationDate": None}
            fig.savefig(tmp, format=fmt, dpi=opts.dpi, metadata=meta)
            tmp.replace(target)
            written[fmt] = target
    return next(written[f] for f in ("png", "svg", "pdf") if f in written)


def style_axes(ax) -> None:
    ax.grid(True, color="#dddddd", linewidth=0.6)
    ax.set_axisbelow(True)
    for side in ("top", "right"):
        if side in ax.spines:
            ax.spines[side].set_visible(False)


BASE_LABELS = ("x (mm)", "y (mm)", "z (mm, base tangent)")


def equal_3d(ax, points: np.ndarray, labels: tuple[str, str, str] = BASE_LABELS) -> None:
    """Equal aspect for a 3-D axes around the finite ``points`` (k, 3), base-frame convention.

    Every 3-D view of phshape uses the same convention: the plot's vertical axis is up (z along
    the base tangent for one arm in its base frame; a chain in the world frame passes its own
    ``labels`` naming the capture's up axis), the axes are labelled in mm and the box is zoomed
    out so the labels are not clipped.
    """
    pts = points[np.all(np.isfinite(points), axis=1)]
    if pts.size == 0:
        return
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    centre = (lo + hi) / 2
    half = max(float(np.max(hi - lo)) / 2, 1.0) * 1.05
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_zlim(centre[2] - half, centre[2] + half)
    ax.set_box_aspect((1, 1, 1), zoom=0.85)
    ax.set_xlabel(labels[0], labelpad=2)
    ax.set_ylabel(labels[1], labelpad=2)
    ax.set_zlabel(labels[2], labelpad=2)
    ax.tick_params(labelsize=7, pad=0)
