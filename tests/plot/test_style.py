"""One figure style: the palette rule checked on the real Figure objects, vector output, GIF."""

from __future__ import annotations

import numpy as np
import pytest
from matplotlib.colors import to_hex

import phshape.plot as pp
from phshape.plot import compare as pc
from phshape.plot import kinematics as pk
from phshape.plot import shapes as ps
from phshape.plot.animation import decimate

BLACK = "#000000"


@pytest.fixture
def figures(monkeypatch):
    """Record every Figure the plot functions save (instead of writing it)."""
    seen = []

    def record(fig, path, options=None):
        seen.append(fig)
        return path

    for mod in (pc, pk, ps):
        monkeypatch.setattr(mod, "save", record)
    return seen


def _legend_entries(fig):
    """(label, colour, linestyle, marker) of every legend entry of every axes of the figure."""
    out = []
    for ax in fig.axes:
        leg = ax.get_legend()
        if leg is None:
            continue
        for h, t in zip(leg.legend_handles, leg.get_texts()):
            if hasattr(h, "get_color") and not hasattr(h, "get_facecolor"):
                c, ls, mk = h.get_color(), h.get_linestyle(), h.get_marker()
            elif hasattr(h, "get_facecolor"):
                fc = h.get_facecolor()
                c = fc[0] if np.ndim(fc) == 2 and len(fc) else fc
                if np.size(c) == 0 or (np.size(c) == 4 and c[3] == 0):  # open marker: its edge
                    ec = h.get_edgecolor()
                    c = ec[0] if np.ndim(ec) == 2 and len(ec) else ec
                paths = h.get_paths() if hasattr(h, "get_paths") else []
                ls, mk = "", (f"path{len(paths[0].vertices)}" if paths else "patch")
            else:
                c, ls, mk = h.get_color(), "", ""
            out.append((t.get_text(), to_hex(c), str(ls), str(mk)))
    return out


def _check_palette(fig):
    entries = _legend_entries(fig)
    assert entries, "a figure with series must have a legend"
    by_label = {}
    for label, c, _ls, _mk in entries:
        key = label.split(" (")[0]
        by_label.setdefault(key, set()).add(c)
    # one series keeps one colour across the panels of a figure
    for key, cs in by_label.items():
        assert len(cs) == 1, (key, cs)
    colours = [next(iter(cs)) for cs in by_label.values()]
    coloured = [c for c in colours if c != BLACK]
    assert len(coloured) == len(set(coloured)), by_label
    # references are black and told apart by line style / marker
    refs = {(ls, mk) for label, c, ls, mk in entries if c == BLACK}
    assert len(refs) == len({lab.split(" (")[0] for lab, c, _, _ in entries if c == BLACK})


def test_styles_are_unique_and_colour_blind_safe_sources():
    cols = [c for c, _ in pp.STYLES.values()]
    assert len(cols) == len(set(cols))
    assert BLACK not in cols and not set(cols) & set(pc.TIE_COLORS)
    for name in ("measured", "tracked", "truth"):
        assert pp.style(name)["color"] == BLACK


def test_compare_figures_follow_the_palette_rule(figures):
    rng = np.random.default_rng(0)
    names = ["hermite", "bezier", "cubic-ph", "quintic-ph", "arc", "quintic-ph-cal"]
    n, m = 30, 3
    means = {c: rng.uniform(1, 5, n) for c in names}
    means["cubic-ph"][:5] = np.nan
    dists = {c: rng.uniform(0, 5, (n, m)) for c in names}
    frames = np.arange(n)
    pc.error_per_posture("x.png", frames, means, {c: ~np.isfinite(means[c]) for c in names})
    pc.error_per_level("x.png", ["a", "b", "c"], dists)
    bb = {c: np.cumsum(rng.normal(0, 1, (20, 3)), axis=0) for c in names}
    dev = {c: (np.linspace(0, 1, 5), rng.uniform(0, 3, 5), "levels") for c in names}
    pc.best_worst_postures("x.png", [1, 2], ["a", "b"], [bb, bb], [rng.normal(0, 1, (m, 3))] * 2,
                           [np.ones(3)] * 2, ["a", "b", "c"], [dev, dev])
    winners = [("hermite", "bezier")] * 5 + [("quintic-ph",)] * 20 + [("arc",)] * 5
    pc.winner_map("x.png", rng.normal(0, 50, (n, 3)), winners, names)
    pc.truth_error_vs_h("x.png", np.tile(np.linspace(0, 1, 9), (n, 1)),
                        {c: rng.uniform(0, 3, (n, 9)) for c in names})
    assert len(figures) == 5
    for fig in figures:
        _check_palette(fig)
    # ties are shown as ties in the winner map
    labels = [e[0] for e in _legend_entries(figures[3])]
    assert any(lab.startswith("tie: hermite = bezier") for lab in labels)


def test_kinematics_figures_follow_the_palette_rule(figures):
    rng = np.random.default_rng(1)
    n = 25
    t = np.linspace(0, 1, n)
    meas = rng.uniform(280, 320, (n, 6))
    est = {m: meas + rng.normal(0, 2, (n, 6)) for m in ("ph", "pcc-nr", "hybrid", "rod")}
    pk.lengths_over_take("x.png", t, est, meas, [0, 1, 2], "L")
    pk.ik_errors("x.png", est, meas)
    ref = rng.normal(0, 50, (n, 3))
    tips = {m: ref + rng.normal(0, 2, (n, 3)) for m in ("ph", "arc", "hybrid", "rod")}
    pk.fk_trajectory("x.png", ref, tips)
    pk.fk_errors("x.png", t, ref, tips)
    for fig in figures:
        _check_palette(fig)
    # the reference is drawn on top of every estimate
    ax = figures[0].axes[0]
    z_ref = max(ln.get_zorder() for ln in ax.lines if ln.get_label() == "measured")
    assert all(z_ref > ln.get_zorder() for ln in ax.lines if ln.get_label() != "measured")


def test_no_label_is_clipped(figures):
    rng = np.random.default_rng(2)
    bb = {c: np.cumsum(rng.normal(0, 1, (20, 3)), axis=0) for c in ("hermite", "quintic-ph")}
    dev = {c: (np.linspace(0, 1, 5), rng.uniform(0, 3, 5), "levels") for c in bb}
    pc.best_worst_postures("x.png", [1, 2, 3], ["a", "b", "c"], [bb] * 3,
                           [rng.normal(0, 1, (3, 3))] * 3, [np.ones(3)] * 3, ["a", "b", "c"],
                           [dev] * 3)
    fig = figures[0]
    fig.canvas.draw()
    r = fig.canvas.get_renderer()
    w, h = fig.bbox.width, fig.bbox.height
    for ax in fig.axes:
        labs = [ax.xaxis.label, ax.yaxis.label] + ([ax.zaxis.label] if hasattr(ax, "zaxis") else [])
        for lab in labs:
            if lab.get_text():
                bb_ = lab.get_window_extent(r)
                assert bb_.x0 >= -1 and bb_.x1 <= w + 1 and bb_.y0 >= -1 and bb_.y1 <= h + 1, \
                    lab.get_text()


def test_save_writes_every_format_with_text_as_text(tmp_path):
    fig = pp.new_figure(3, 2)
    ax = fig.add_subplot(1, 1, 1)
    ax.plot([0, 1], [0, 1], label="quintic-ph")
    ax.set_title("a searchable title")
    main = pp.save(fig, tmp_path / "f.png", pp.FigureOptions(("svg", "pdf", "png"), dpi=50))
    assert main == tmp_path / "f.png"
    assert "a searchable title" in (tmp_path / "f.svg").read_text()
    pdf = (tmp_path / "f.pdf").read_bytes()
    assert b"/FontFile2" in pdf or b"/FontFile" in pdf  # a font embedded: text, not outlines
    assert not list(tmp_path.glob(".*tmp*"))
    with pytest.raises(ValueError, match="jpg"):
        pp.parse_formats("png,jpg")


def test_decimation_keeps_at_most_300_frames_with_both_ends():
    idx = decimate(1234)
    assert idx.size == 300 and idx[0] == 0 and idx[-1] == 1233
    assert np.array_equal(decimate(40), np.arange(40))


def test_load_and_chain_figures_follow_the_palette_rule(monkeypatch):
    """The load model's tip view (tracked = black reference, predictions one colour per mass)
    and the chain's error boxes (a black median, not a link's colour)."""
    from phshape.plot import chain as pch
    from phshape.plot import load as pl

    seen = []
    for mod in (pl, pch):
        monkeypatch.setattr(mod, "save", lambda fig, path, options=None: seen.append(fig) or path)
    rng = np.random.default_rng(0)
    n = 60
    mass = np.repeat([0.0, 100.0, 200.0], n // 3)
    free = rng.normal(size=(n, 3)) * 50 + [0, 0, 250]
    tracked = free + [0, 0, -10] * (mass[:, None] / 100)
    pl.predicted_vs_tracked(None, free, tracked, tracked + rng.normal(size=(n, 3)), mass, "test")
    _check_palette(seen[-1])
    labels = [e[0] for e in _legend_entries(seen[-1])]
    assert "tracked loaded tip" in labels and "predicted 200 g" in labels

    pch.link_errors(None, ["arm1", "rope", "arm2"],
                    [rng.random((40, 3)) * s for s in (2, 20, 2)], np.arange(40) / 120)
    ax = seen[-1].axes[0]
    box_colours = {to_hex(p.get_facecolor()) for p in ax.patches}
    medians = [ln for ln in ax.lines if len(ln.get_xdata()) == 2
               and ln.get_ydata()[0] == ln.get_ydata()[1] and ln.get_linewidth() == 1.4]
    assert medians and {to_hex(m.get_color()) for m in medians} == {BLACK}
    assert BLACK not in box_colours


def test_learning_figure_gives_every_series_its_own_colour(monkeypatch):
    """Validation and training of each hidden size, and the size search, are distinct series."""
    from types import SimpleNamespace as NS

    from phshape.plot import learning as plg

    seen = []
    monkeypatch.setattr(plg, "save", lambda fig, path, options=None: seen.append(fig) or path)
    curves = [NS(hidden=(h,), n_train=[100, 200, 400], mse_train=[0.1, 0.09, 0.08],
                 mse_val=[0.3, 0.2, 0.15]) for h in (80, 10)]
    trials = [NS(hidden=(h,), n_params=14 * h + 4, mse_train=1 / h, mse_val=2 / h)
              for h in (5, 10, 20)]
    plg.learning_vs_postures(None, curves, NS(trials=trials, chosen=(20,)), title="t")
    _check_palette(seen[-1])
    assert len(_legend_entries(seen[-1])) == 7
