"""Rendering compare-curves: the tables, figures, manifest and report of a computed take.

:func:`write_take` writes a :class:`~phshape.pipeline.compare.TakeComparison` (made by
:func:`~phshape.pipeline.compare.compute_take`, which writes nothing) into a take's output
folder; :func:`write_combined` the pooled summary of several takes.
"""

from __future__ import annotations

import time
from dataclasses import asdict
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from phshape.curves import get_family, reference_family
from phshape.io.outputs import atomic_write_text, file_sha256, write_json, write_table
from phshape.io.report import Report, command_line
from phshape.pipeline.common import Progress, make_manifest, no_progress
from phshape.pipeline.measures import (
    FIGURE_FRAMES,
    LEVEL_COLUMNS,
    MM,
    chunk_size,
    summary_sections,
    write_latex,
    write_summary,
)
from phshape.pipeline.run import Run
from phshape.pipeline.streaming import READ_FRAMES, FrameStore
from phshape.pipeline.takestream import write_store_errors, write_store_truth_errors
from phshape.plot import FigureOptions
from phshape.plot import compare as pc
from phshape.plot.animation import animate_take, decimate
from phshape.take.metrics import PAIRED_COLUMNS, best_curves, posture_means
from phshape.version import __version__

if TYPE_CHECKING:
    from phshape.pipeline.compare import TakeComparison

METHOD = (
    "Each frame's base and tip poses (base frame: origin at the base backbone point, z along "
    "the base tangent) give G1 Hermite data; every compared curve family interpolates them "
    "(thesis ch. 3: cubic Hermite/Bezier, the PH cubic, the PH quintic with its free angles "
    "chosen by `{selection}`, the circular arc). A tracked level's error is its distance to the "
    "closest point of the curve (safeguarded Newton on a sampled bracket, not the nearest "
    "sample); a posture's error is the mean over the levels tracked in it. The PH quintic "
    "Hermite interpolants follow Farouki et al. (2008); lengths and energies of PH curves are "
    "exact polynomial integrals.")




def corrected_pairs(curves: list[str]) -> list[tuple[str, str]]:
    """``(base family, calibrated family)`` for each compared family a calibration corrects
    whose base family is compared too (the report's before/after table)."""
    out = []
    for nm in curves:
        cls = get_family(nm)
        if getattr(cls, "needs_calibration", False) and cls.base_family in curves:
            out.append((cls.base_family, nm))
    return out


def _per_posture(path: Path, store: FrameStore, ts, curves: list[str],
                 rows: list[dict], figures: FigureOptions) -> Path:
    """error_per_posture.png from the store: every posture up to LINE_POINTS, else each bin's
    min / max / first gap (:func:`~phshape.plot.compare.minmax_decimate`) block by block."""
    n = store.n
    big = n > pc.LINE_POINTS
    w = max(-(-n // pc.LINE_BINS), 1) if big else 1
    size = w * max(READ_FRAMES // w, 1)
    ns_code = ts.words.index("no-solution") if "no-solution" in ts.words else -1
    xs = {c: [] for c in curves}
    ys = {c: [] for c in curves}
    cross = {c: [] for c in curves}
    last_bin = dict.fromkeys(curves, -1)
    sc = store.schema
    names = [sc.VALID] + [sc.distance(c) for c in curves] + [sc.status(c) for c in curves]
    for lo, cols in store.blocks(names, size):
        for c in curves:
            m = posture_means(cols[sc.distance(c)])
            keep = pc.minmax_decimate(m, width=w) if big else np.arange(m.size)
            xs[c].append(keep + lo)
            ys[c].append(m[keep])
            x = np.flatnonzero(cols[sc.VALID] & (cols[sc.status(c)] == ns_code)) + lo
            if big and x.size:     # the first of each of LINE_BINS bins (plot._one_per_bin)
                b = (x * pc.LINE_BINS) // max(n, 1)
                first = np.r_[b[0] != last_bin[c], b[1:] != b[:-1]]
                last_bin[c] = int(b[-1])
                x = x[first]
            cross[c].append(x)
    lines = []
    for r in rows:
        c = r["curve"]
        lab = (f"{c} (mean {r['mean_mm']:.3g} mm over {r['n_postures']})" if r["n_postures"]
               else c)
        cx = _cat(cross[c])
        nsol = _count_no_solution(store, curves.index(c), ns_code)
        if nsol:
            lab += f"; × no solution: {nsol}"
        lines.append(pc.PostureLine(c, _cat(xs[c]), _cat(ys[c]), cx if nsol else None, lab))
    return pc.draw_error_per_posture(path, lines, options=figures)


def _cat(parts: list) -> np.ndarray:
    return np.concatenate(parts) if parts else np.zeros(0)


def _count_no_solution(store: FrameStore, i: int, code: int) -> int:
    sc = store.schema
    return sum(int(np.sum(c[sc.VALID] & (c[sc.status(i)] == code)))
               for _, c in store.blocks([sc.VALID, sc.status(i)]))


def _figures(figdir: Path, store: FrameStore, ts, curves, level_names, lrows,
             rows, truth, figures: FigureOptions) -> dict:
    n = store.n
    figs = {"per_posture": _per_posture(figdir / "error_per_posture.png", store, ts, curves,
                                        rows, figures)}
    n_common = rows[0]["n_common"] if rows else 0
    figs["wins"] = pc.win_share(figdir / "best_share.png", curves,
                                [r["best_count"] for r in rows], n_common, options=figures)
    # one row of per-level means: the figure's nanmean over postures is that mean
    lmeans = {c: np.array([[r["mean_mm"] for r in lrows if r["curve"] == c]]).reshape(
        1, len(level_names)) for c in curves}
    figs["levels"] = pc.error_per_level(figdir / "error_per_level.png", level_names, lmeans,
                                        options=figures)
    if truth is not None:
        h = np.concatenate(ts.truth_samples["h"])
        figs["truth_h"] = pc.truth_error_vs_h(figdir / "truth_error_vs_h.png", h,
                                              {fam: np.concatenate(ts.truth_samples[fam])
                                               for fam in curves}, options=figures)
    if n_common and "best" in ts.picks:
        ref = reference_family(curves)
        pk = [ts.picks["best"], ts.picks["worst"]] + (
            [ts.picks["lose"]] if "lose" in ts.picks else [])
        titles = [f"best {ref} posture: frame {pk[0].frame} ({pk[0].value:.3g} mm)",
                  f"worst {ref} posture: frame {pk[1].frame} ({pk[1].value:.3g} mm)"]
        if len(pk) == 3:
            titles.append(f"{ref} not closest: frame {pk[2].frame} ({pk[2].rival})")
        figs["postures"] = pc.best_worst_postures(
            figdir / "best_worst_postures.png", [q.frame for q in pk], titles,
            [q.samples for q in pk], [q.levels for q in pk], [q.tip for q in pk],
            level_names=level_names, deviations=[q.deviation for q in pk],
            suptitle=f"postures chosen among the {n_common} common postures (the main table's "
                     f"set); below: distance to the {'truth' if truth is not None else 'tracked levels'}"
                     " against h", options=figures)
        # the map draws the common postures among at most FIGURE_FRAMES evenly spread ones
        drawn = decimate(n, FIGURE_FRAMES)
        tips = store.read_rows(store.schema.TIP, drawn)
        means = {c: posture_means(store.read_rows(store.schema.distance(c), drawn))
                 for c in curves}
        wins, common = best_curves(means)
        winners = [tuple(c for c, w in zip(curves, wins[:, f]) if w) if common[f] else ()
                   for f in range(drawn.size)]
        figs["winner_map"] = pc.winner_map(figdir / "winner_map.png",
                                           np.where(common[:, None], tips, np.nan),
                                           winners, curves, options=figures)
    return figs


CAPTIONS = {
    "per_posture": ("error_per_posture", "Mean marker distance per posture (cf. Fig. 3.26); "
                    "crosses on the axis: no solution"),
    "wins": ("best_share", "Share of the common postures where each curve is closest (ties split)"),
    "levels": ("error_per_level", "Mean distance per tracked level"),
    "truth_h": ("truth_error_vs_h", "Distance of the true backbone to each curve against h"),
    "postures": ("best_worst_postures", "Best and worst postures with every curve, with their "
                 "deviation views (cf. Figs. 3.19, 3.27)"),
    "winner_map": ("winner_map", "Where in the workspace each curve is closest (ties as ties)"),
    "animation": ("animation", "The take animated: every curve and the tracked points"),
}


def _report(out, name, head, rows, prows, lrows, counts, lm, no_pose, n, figs, curves, opts,
            manifest, tm, run: Run):
    rep = Report(f"phshape compare-curves: {name}")
    rep.paragraph(f"**{head}**")
    n_common = rows[0]["n_common"] if rows else 0
    rep.paragraph(
        f"{n} frames; distances are from each tracked level to the closest point of the curve; a "
        f"posture's error is the mean over the levels tracked in that frame. The main table and "
        f"the best counts use the {n_common} postures where every compared curve exists. "
        f"Tangents scaled by `{opts.tangent_scale}`.")
    summary_sections(rep, rows, prows)
    if tm is not None:
        rep.paragraph(f"Ground truth: `{tm[0]}`, {tm[1]} of {n} frames "
                      "(`truth_errors.parquet`).")
    unsolved = {c: v["no_solution"] for c, v in counts.items() if v["no_solution"]}
    if unsolved:
        rep.paragraph("Frames where a curve has no solution: " + ", ".join(
            f"`{c}` {v} of {n} ({100 * v / n:.1f} %)" for c, v in unsolved.items())
            + ". The genuine PH cubic interpolates G1 data only when a quadratic has an admissible root.")
    if no_pose:
        rep.paragraph("Frames without a pose (not compared): " + "; ".join(
            f"{r}: {c}" for r, c in no_pose.items()) + ".")
    if any(lm.values()):
        rep.paragraph("Levels missing (left out of that frame's mean): " + ", ".join(
            f"{k} in {v} frames" for k, v in lm.items()) + ".")
    rep.heading("Per tracked level")
    rep.table(["curve", "level", "n", "mean (mm)", "max (mm)"],
              [[r["curve"], r["level"], r["n"], r["mean_mm"], r["max_mm"]] for r in lrows],
              digits=[0, 0, 0, MM, MM])
    for base, cal in corrected_pairs(curves):
        by = {(r["curve"], r["level"]): r["mean_mm"] for r in lrows}
        levels = [r["level"] for r in lrows if r["curve"] == base]
        rep.heading("Calibration before/after (cf. thesis Table 3.5)")
        rep.table(["distance", "PH based shape (mm)", "corrected shape (mm)"],
                  [[lv, by[base, lv], by[cal, lv]] for lv in levels],
                  digits=[0, MM, MM])
        rep.paragraph("Valid as a test only if this take was not used to train the calibration. "
                      "The corrected curve is not PH (length and energy by quadrature).")
    rep.heading("Figures")
    for key, (_stem, cap) in CAPTIONS.items():
        if key in figs:
            rep.figure(figs[key], f"figures/{Path(figs[key]).name}", cap)
    rep.heading("Files")
    files = ["`errors.parquet`, `errors.csv`: frame, curve, level, distance_mm, status",
             "`summary.csv`: per curve, Table 3.3 columns, win counts (ties split), time per "
             "posture, n_common, mean_common_mm, median_mm, std_mm, p95_mm (and the *_common_mm "
             "statistics)" + (", truth_mean_mm, truth_max_mm" if tm is not None else ""),
             "`summary.tex`, `paired.tex`, `summary_levels.tex`: the tables as booktabs LaTeX",
             "`paired.csv`: curve_a, curve_b, n, mean_diff_mm, median_diff_mm, wins_a, wins_b, "
             "ties, wilcoxon_p",
             "`summary_levels.csv`: per curve and level", "`manifest.json`: provenance and counts"]
    if tm is not None:
        files.append("`truth_errors.parquet`: frame, curve, mean_mm, max_mm (distance of the "
                     "true backbone samples to the curve), status")
    rep.bullets(files)
    rep.method(METHOD.format(selection=opts.selection or "min-energy"))
    rep.provenance(manifest)
    write_latex(out, rep, rows, prows, lrows)
    rep.warnings(run.report_notes())
    atomic_write_text(out / "report.md", rep.to_markdown())
    atomic_write_text(out / "report.html", rep.to_html())


def write_take(res: TakeComparison, out: Path, progress: Progress = no_progress, *,
               figures: FigureOptions = FigureOptions(), run: Run | None = None) -> None:
    """The take's tables, figures (in the formats and dpi of ``figures``), manifest and report
    in ``out``; the manifest and the report list ``run``'s warnings (of the take being written)."""
    run = run if run is not None else Run("compare-curves")
    store, curves, level_names = res.store, res.curves, res.level_names
    rows, prows, lrows = res.summary, res.paired, res.levels
    truth = res.truth_path
    write_store_errors(out, store, curves, res.words, level_names)
    write_summary(out, rows)
    write_table({k: [r[k] for r in lrows] for k in LEVEL_COLUMNS}, csv=out / "summary_levels.csv")
    write_table({k: [r[k] for r in prows] for k in PAIRED_COLUMNS}, csv=out / "paired.csv")
    if truth is not None:
        write_store_truth_errors(out, store, curves, res.words)
    figs = _figures(out / "figures", store, res, curves, level_names, lrows, rows, truth,
                    figures)
    if res.animate:
        anim = res.anim
        figs["animation"] = animate_take(out / "figures" / "animation.gif", anim["frame"],
                                         anim["time"], anim["bbs"], anim["levels"], anim["tip"],
                                         progress=progress)
    t_total = time.perf_counter() - res.started
    n, no_pose, counts, lm = res.n_frames, res.no_pose, res.counts, res.level_missing
    n_common = res.n_common
    inputs = [res.path] + ([truth] if truth is not None else [])
    manifest = make_manifest("compare-curves", res.cfg, inputs,
                             {"total": n, "with_pose": n - sum(no_pose.values()),
                              "no_pose_reasons": no_pose, "per_curve": counts,
                              "levels_missing": lm, "common_postures": n_common,
                              "with_truth": res.has_truth},
                             {**res.timings, "total": t_total,
                              "time_per_posture_us": res.times},
                             {"curves": curves, **asdict(res.opts),
                              "chunk_frames": chunk_size(res.chunk_frames),
                              "figure_formats": list(figures.formats),
                              "dpi": figures.dpi, "animate": res.animate},
                             warnings=run.current_warnings())
    manifest["command_line"] = command_line()
    # the posture figure's frames; how the take was read (streamed: block by block, in pieces)
    manifest["postures"] = {k: q.frame for k, q in res.picks.items()} if n_common else {}
    manifest["stream"] = {"streamed": res.streamed, "pieces": res.pieces}
    write_json(out / "manifest.json", manifest)
    tm_info = None if truth is None else (truth, res.has_truth)
    _report(out, res.name, res.headline, rows, prows, lrows, counts, lm, no_pose, n, figs,
            curves, res.opts, manifest, tm_info, run)


def write_combined(tmp: Path, pooled, results: list[dict], paths, run: Run) -> str:
    """Combined summary.csv/.tex, paired.csv and index.html/report.md over several takes
    (``pooled``: :func:`phshape.pipeline.compare.pool_takes`; ``run``: the batch's run, whose
    report notes the index shows); the headline."""
    rows, prows, head = pooled.summary, pooled.paired, pooled.headline
    write_summary(tmp, rows)
    write_table({k: [r[k] for r in prows] for k in PAIRED_COLUMNS}, csv=tmp / "paired.csv")
    rep = Report("phshape compare-curves: all takes")
    rep.paragraph(f"**{head}**")
    rep.paragraph(f"{len(results)} takes, {sum(r['total'] for r in results)} frames; postures "
                  "of all takes pooled.")
    summary_sections(rep, rows, prows, " of all takes")
    rep.heading("Takes")
    rep.bullets([f"[{r['name']}]({r['name']}/report.html) ([md]({r['name']}/report.md)): "
                 f"{r['headline']}" for r in results])
    rep.method(METHOD.format(selection="see each take's report") + " Per-posture values of all "
               "takes are pooled into one set before the statistics.")
    manifest = {"phshape_version": __version__,
                "command": "compare-curves", "command_line": command_line(),
                "config": {"path": "per take (see each take's report)", "resolved": {}},
                "inputs": [{"path": str(p), "sha256": file_sha256(p)} for p in paths]}
    rep.provenance(manifest)
    write_latex(tmp, rep, rows, prows)
    rep.warnings(run.report_notes())
    md = rep.to_markdown()
    html = rep.to_html()
    atomic_write_text(tmp / "report.md", md)
    atomic_write_text(tmp / "report.html", html)
    atomic_write_text(tmp / "index.html", html)
    return head
