"""``phshape compare-curves``: marker-distance comparison of curve families (thesis ch. 3).

Statistics (issue 12): the main table is over the postures where every compared curve exists;
ties split a posture's win equally; the headline compares the winner with the best *different*
curve; ``paired.csv`` has a Wilcoxon signed-rank test per pair. With a ``truth.parquet`` beside
the take, each curve is also measured against the true backbone (``truth_errors.parquet``).
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from phshape.curves import CURVE_FAMILIES, DERIVED_FAMILIES
from phshape.errors import InputError
from phshape.io.outputs import (
    atomic_write_text,
    file_sha256,
    write_json,
    write_table,
)
from phshape.io.report import Report, command_line
from phshape.pipeline.common import (
    DEFAULT_COMPARE,
    CurveOptions,
    Progress,
    RunResult,
    build_curves,
    load_config_for,
    load_take,
    make_manifest,
    no_progress,
    resolve_takes,
    run_folder,
    run_over_takes,
    sample_backbones,
    take_names,
)
from phshape.pipeline.measures import (
    FIGURE_FRAMES,
    LEVEL_COLUMNS,
    MM,
    SUMMARY_COLUMNS,
    MarkerDistances,
    TruthMeasure,
    chunk_size,
    frame_chunks,
    headline,
    load_truth,
    marker_distances,
    measure_truth,
    merge_curves,
    merge_truth,
    rows_in,
    summary_sections,
    summary_table,
    take_rows,
    write_errors,
    write_latex,
    write_paired,
    write_summary,
    write_truth_errors,
)
from phshape.plot import FigureOptions, current_output, figure_output
from phshape.plot import compare as pc
from phshape.plot.animation import MAX_FRAMES as ANIMATION_FRAMES
from phshape.plot.animation import animate_take, decimate
from phshape.take.metrics import best_curves, level_rows, posture_means
from phshape.version import __version__

__all__ = ["SUMMARY_COLUMNS", "LEVEL_COLUMNS", "compare_curves", "compare_take", "parse_curves"]

METHOD = (
    "Each frame's base and tip poses (base frame: origin at the base backbone point, z along "
    "the base tangent) give G1 Hermite data; every compared curve family interpolates them "
    "(thesis ch. 3: cubic Hermite/Bezier, the PH cubic, the PH quintic with its free angles "
    "chosen by `{selection}`, the circular arc). A tracked level's error is its distance to the "
    "closest point of the curve (safeguarded Newton on a sampled bracket, not the nearest "
    "sample); a posture's error is the mean over the levels tracked in it. The PH quintic "
    "Hermite interpolants follow Farouki et al. (2008); lengths and energies of PH curves are "
    "exact polynomial integrals.")


def parse_curves(spec: str | None, calibration=None) -> list[str]:
    """``hermite,bezier,...`` -> validated list (``quintic-ph-cal`` needs a calibration)."""
    names = list(DEFAULT_COMPARE) if not spec else [s.strip() for s in spec.split(",") if s.strip()]
    valid = list(CURVE_FAMILIES) + list(DERIVED_FAMILIES)
    for nm in names:
        if nm not in valid:
            raise InputError(f"--curves: unknown curve {nm!r}; valid: {', '.join(valid)}.")
    calibrated = [nm for nm, cls in DERIVED_FAMILIES.items() if cls.needs_calibration]
    if calibration is not None:
        names += [nm for nm in calibrated if nm not in names]
    for nm in names:
        if nm in calibrated and calibration is None:
            raise InputError(f"--curves {nm} needs --calibration FILE.")
    if len(set(names)) != len(names):
        raise InputError(f"--curves: a curve is listed twice: {spec}.")
    return names


def compare_take(path: Path, name: str, config, curves: list[str], opts: CurveOptions,
                 out: Path, calibration=None, figures: FigureOptions | None = None,
                 animate: bool = False, chunk_frames: int | None = None,
                 progress: Progress = no_progress) -> dict:
    """Compare the curves on one take, writing tables, figures and a report into ``out``.

    Frames are processed in chunks of ``chunk_frames`` frames with a pose (default
    :data:`~phshape.pipeline.measures.DEFAULT_CHUNK_FRAMES`), so memory does not grow with the
    take beyond a few numbers per frame; the outputs equal a one-chunk run.
    """
    with figure_output(figures):
        return _compare_take(path, name, config, curves, opts, out, calibration, animate,
                             chunk_frames, progress)


@dataclass
class _Measured:
    """What the chunk loop keeps of a take: per-frame numbers and the figures' few samples."""

    built: dict            # curve -> FrameCurves without the curve objects (status, reason)
    md: MarkerDistances
    tm: TruthMeasure | None
    postures: dict         # row -> (samples {curve: (80, 3)}, deviations {curve: (h, d, kind)})
    anim: dict | None      # "rows" -> rows drawn, curve -> (rows, S, 3) backbones


def _measure_chunks(take, cfg, curves, opts, calibration, truth, animate, chunk_frames,
                    progress) -> _Measured:
    """Curves, distances and truth chunk by chunk; only per-frame numbers outlive a chunk."""
    n = len(take.poses.frame)
    chunks = frame_chunks(take.poses.valid, chunk_frames)
    parts: dict = {fam: [] for fam in curves}
    dists: dict = {fam: [] for fam in curves}
    tparts: list = []
    postures: dict = {}
    fig_rows = decimate(n, FIGURE_FRAMES)
    anim_rows = decimate(n, ANIMATION_FRAMES) if animate else None
    anim = {fam: [] for fam in curves} if animate else None
    for c, rows in enumerate(chunks):
        sub = take_rows(take, rows)
        built = {}
        for i, fam in enumerate(curves):
            progress("curves and distances", c * len(curves) + i, len(chunks) * len(curves))
            built[fam] = build_curves(fam, sub, cfg, opts, calibration)
        md = marker_distances(built, sub)
        tm = measure_truth(built, sub, truth) if truth is not None else None
        for fam in curves:
            # the merge keeps status, reasons and indices: the curve objects (control points,
            # preimages, energies per frame) are dropped with the chunk, not at the end
            parts[fam].append(replace(built[fam], curve=None))
            dists[fam].append(md.dists[fam])
        if tm is not None:
            keep = rows_in(fig_rows, rows)
            tparts.append((tm, keep))
        postures.update(_posture_samples(sub, curves, built, md, tm, rows.start))
        if anim is not None:
            local = rows_in(anim_rows, rows)
            for fam in curves:
                anim[fam].append(sample_backbones(built[fam], rows.stop - rows.start,
                                                  min(opts.samples, 40))[1][local])
        del built, md, tm
    progress("curves and distances", len(chunks) * len(curves), len(chunks) * len(curves))
    starts = [r.start for r in chunks]
    built = {fam: merge_curves(parts[fam], starts) for fam in curves}
    d = {fam: np.concatenate(dists[fam]) for fam in curves}
    md = MarkerDistances(d, {fam: posture_means(v) for fam, v in d.items()})
    tm = merge_truth(tparts, curves, fig_rows if len(chunks) > 1 else None)
    if anim is not None:
        anim = {"rows": anim_rows, **{fam: np.concatenate(v) for fam, v in anim.items()}}
    return _Measured(built, md, tm, postures, anim)


def _posture_picks(curves, means, wins, common) -> tuple[str, np.ndarray, list[int]]:
    """The postures the posture figure shows, chosen among the common postures.

    The best and worst of the first PH curve compared (else the first curve), and where it
    loses by the largest margin (thesis Fig. 3.27). Each is an arg-min/max over the rows with the
    first one on ties, so a take's picks are among its chunks' picks.
    """
    ref = next((c for c in ("quintic-ph", "quintic-ph-cal", "cubic-ph") if c in curves), curves[0])
    mm = np.where(common, means[ref], np.nan)
    pick = [int(np.nanargmin(mm)), int(np.nanargmax(mm))]
    loses = np.flatnonzero(common & ~wins[curves.index(ref)])
    if loses.size:
        others = np.stack([means[c] for c in curves])[:, loses]
        pick.append(int(loses[np.argmax(mm[loses] - others.min(axis=0))]))
    return ref, mm, pick


def _posture_samples(sub, curves, built, md, tm, start: int) -> dict:
    """Backbone samples and deviation views of a chunk's candidate postures (take rows)."""
    wins, common = best_curves(md.means)
    if not common.any():
        return {}
    _, _, pick = _posture_picks(curves, md.means, wins, common)
    pick = sorted(set(pick))
    n = len(sub.poses.frame)
    samples = {fam: sample_backbones(built[fam], n, 80)[1][pick] for fam in curves}
    devs = _deviations(sub, curves, built, tm, pick)
    return {start + i: ({fam: samples[fam][j] for fam in curves}, devs[j])
            for j, i in enumerate(pick)}


def _compare_take(path, name, config, curves, opts, out, calibration, animate, chunk_frames,
                  progress) -> dict:
    t0 = time.perf_counter()
    cfg = load_config_for(config, path)
    # the raw capture (every exported column) is not needed once the poses exist
    take = replace(load_take(path, cfg, name), capture=None)
    t_read = time.perf_counter() - t0
    p = take.poses
    n = len(p.frame)
    if not take.level_names:
        raise InputError(f"{path}: the config has no [[levels]]; compare-curves needs tracked "
                         "levels between base and tip to measure distances.")
    nominal = float(np.sum(cfg.robot.section_lengths_mm))
    truth = load_truth(take, nominal)
    ms = _measure_chunks(take, cfg, curves, opts, calibration, truth, animate, chunk_frames,
                         progress)
    built, md, tm = ms.built, ms.md, ms.tm
    times = {fam: built[fam].time_per_posture_us for fam in curves}
    t_curves = time.perf_counter() - t0 - t_read

    write_errors(out, built, take, md)
    rows = summary_table(md.means, times, *((tm.mean, tm.max) if tm is not None else ()))
    write_summary(out, rows)
    lrows = level_rows(md.dists, take.level_names)
    write_table({k: [r[k] for r in lrows] for k in LEVEL_COLUMNS}, csv=out / "summary_levels.csv")
    prows = write_paired(out, md.means)
    if tm is not None:
        write_truth_errors(out, take, built, tm)
    wins, common = best_curves(md.means)
    figs = _figures(out / "figures", take, curves, built, md, tm, rows, wins, common,
                    ms.postures)
    if animate:
        progress("animation", 0, 1)
        figs["animation"] = _animation(out / "figures" / "animation.gif", take, ms.anim)
        progress("animation", 1, 1)
    t_total = time.perf_counter() - t0

    counts = {fam: {"ok": int(np.sum(built[fam].status == "ok")),
                    "no_solution": int(np.sum(built[fam].status == "no-solution")),
                    "no_pose": int(np.sum(built[fam].status == "no-pose"))} for fam in curves}
    lm = {k: int(v) for k, v in zip(take.level_names,
                                     (~np.all(np.isfinite(take.level_points), axis=2)).sum(axis=0))}
    no_pose = {str(r): int(c) for r, c in zip(*np.unique(
        np.asarray(p.reason)[~np.asarray(p.valid, bool)].astype(str), return_counts=True))}
    inputs = [path] + ([truth.path] if truth is not None else [])
    manifest = make_manifest("compare-curves", cfg, inputs,
                             {"total": n, "with_pose": int(np.sum(p.valid)),
                              "no_pose_reasons": no_pose, "per_curve": counts,
                              "levels_missing": lm, "common_postures": int(common.sum()),
                              "with_truth": int(tm.has.sum()) if tm is not None else 0},
                             {"read": t_read, "curves_and_distances": t_curves, "total": t_total,
                              "time_per_posture_us": times},
                             {"curves": curves, **asdict(opts),
                              "chunk_frames": chunk_size(chunk_frames),
                              "figure_formats": list(current_output().formats),
                              "dpi": current_output().dpi, "animate": animate})
    manifest["command_line"] = command_line()
    write_json(out / "manifest.json", manifest)
    head = headline(rows, md.means)
    _report(out, take.name, head, rows, prows, lrows, counts, lm, no_pose, n, figs, curves,
            opts, manifest, tm)
    return {"name": name, "path": str(path), "total": n, "ok": int(common.sum()),
            "means": md.means, "times": times, "level_names": take.level_names,
            "headline": head, "counts": counts,
            "truth_mean": tm.mean if tm is not None else None,
            "truth_max": tm.max if tm is not None else None}


def _animation(path: Path, take, anim: dict) -> Path:
    """The GIF from the backbones kept at its (evenly spread) rows during the chunk loop."""
    r = anim["rows"]
    bbs = {fam: v for fam, v in anim.items() if fam != "rows"}
    return animate_take(path, np.asarray(take.poses.frame)[r],
                        np.asarray(take.poses.time, float)[r], bbs,
                        take.level_points[r] if take.level_names else None,
                        np.asarray(take.poses.tip, float)[r])


def _closest_h(fc, take, pick: list[int]) -> tuple[np.ndarray, np.ndarray]:
    """``(h, d)`` (len(pick), m): the curve parameter of each level's closest point and its distance."""
    m = len(take.level_names)
    h = np.full((len(pick), m), np.nan)
    d = np.full((len(pick), m), np.nan)
    if fc.curve is None:
        return h, d
    pos = {int(f): j for j, f in enumerate(fc.index)}
    q = np.full((len(fc.index), m, 3), np.nan)
    for i in pick:
        if i in pos:
            q[pos[i]] = take.level_points[i]
    with np.errstate(invalid="ignore"):
        res = fc.curve.closest_point(q)
    ok = np.asarray(fc.curve.status) == "ok"
    for r, i in enumerate(pick):
        if i in pos and ok[pos[i]]:
            h[r], d[r] = np.asarray(res.h)[pos[i]], np.asarray(res.distance)[pos[i]]
    return h, d


def _deviations(take, curves, built, tm, pick) -> list[dict]:
    """Per picked posture: each curve's distance to the truth (or to the levels) against h."""
    out = [dict() for _ in pick]
    for fam in curves:
        hl, dl = _closest_h(built[fam], take, pick)
        for r, i in enumerate(pick):
            if tm is not None and tm.has[i] and np.isfinite(tm.dists[fam][i]).any():
                ok = np.isfinite(tm.h[i]) & np.isfinite(tm.dists[fam][i])
                out[r][fam] = (tm.h[i][ok], tm.dists[fam][i][ok], "truth")
            elif np.isfinite(dl[r]).any():
                ok = np.isfinite(dl[r])
                # the curve interpolates base and tip: zero deviation at h = 0 and h = 1
                h = np.concatenate([[0.0], hl[r][ok], [1.0]])
                d = np.concatenate([[0.0], dl[r][ok], [0.0]])
                o = np.argsort(h)
                out[r][fam] = (h[o], d[o], "levels")
    return out


def _figures(figdir: Path, take, curves, built, md, tm, rows, wins, common, postures) -> dict:
    frames = np.asarray(take.poses.frame)
    valid = np.asarray(take.poses.valid, bool)
    no_sol = {fam: valid & (built[fam].status == "no-solution") for fam in curves}
    figs = {"per_posture": pc.error_per_posture(figdir / "error_per_posture.png", frames,
                                                md.means, no_sol)}
    figs["wins"] = pc.win_share(figdir / "best_share.png", curves,
                                [r["best_count"] for r in rows], int(common.sum()))
    figs["levels"] = pc.error_per_level(figdir / "error_per_level.png", take.level_names, md.dists)
    if tm is not None:
        figs["truth_h"] = pc.truth_error_vs_h(figdir / "truth_error_vs_h.png", tm.h, tm.dists)
    n = len(frames)
    n_common = int(common.sum())
    if common.any():
        ref, mm, pick = _posture_picks(curves, md.means, wins, common)
        best, worst = pick[:2]
        titles = [f"best {ref} posture: frame {frames[best]} ({mm[best]:.3g} mm)",
                  f"worst {ref} posture: frame {frames[worst]} ({mm[worst]:.3g} mm)"]
        if len(pick) == 3:
            titles.append(f"{ref} not closest: frame {frames[pick[2]]}")
        figs["postures"] = pc.best_worst_postures(
            figdir / "best_worst_postures.png", [int(frames[i]) for i in pick], titles,
            [postures[i][0] for i in pick],
            [take.level_points[i] for i in pick], [take.poses.tip[i] for i in pick],
            level_names=take.level_names, deviations=[postures[i][1] for i in pick],
            suptitle=f"postures chosen among the {n_common} common postures (the main table's "
                     f"set); below: distance to the {'truth' if tm is not None else 'tracked levels'}"
                     " against h")
        winners = [tuple(c for c, w in zip(curves, wins[:, f]) if w) if common[f] else ()
                   for f in range(n)]
        figs["winner_map"] = pc.winner_map(figdir / "winner_map.png",
                                           np.where(common[:, None], take.poses.tip, np.nan),
                                           winners, curves)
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
            manifest, tm):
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
        rep.paragraph(f"Ground truth: `{tm.path}`, {int(tm.has.sum())} of {n} frames "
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
    if "quintic-ph" in curves and "quintic-ph-cal" in curves:
        by = {(r["curve"], r["level"]): r["mean_mm"] for r in lrows}
        levels = [r["level"] for r in lrows if r["curve"] == "quintic-ph"]
        rep.heading("Calibration before/after (cf. thesis Table 3.5)")
        rep.table(["distance", "PH based shape (mm)", "corrected shape (mm)"],
                  [[lv, by["quintic-ph", lv], by["quintic-ph-cal", lv]] for lv in levels],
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
    atomic_write_text(out / "report.md", rep.to_markdown())
    atomic_write_text(out / "report.html", rep.to_html())


def compare_curves(takes, config, curves: str | None, opts: CurveOptions, out: Path, *,
                   jobs: int = 1, overwrite: bool = False, calibration=None,
                   progress: Progress = no_progress, figures: FigureOptions | None = None,
                   animate: bool = False, chunk_frames: int | None = None) -> RunResult:
    """Compare curve families on every take; a combined summary when several takes are given.

    ``chunk_frames``: frames with a pose per chunk (``--chunk-frames``; rounded up to a
    multiple of 1024, see :func:`phshape.pipeline.measures.chunk_size`).
    """
    names_curves = parse_curves(curves, calibration)
    chunk_size(chunk_frames)  # a bad --chunk-frames is an error before any work
    paths = resolve_takes(takes)
    names = take_names(paths)
    out = Path(out)
    with run_folder(out, overwrite) as tmp:
        single = len(paths) == 1
        args = []
        for pth, nm in zip(paths, names):
            d = tmp if single else tmp / nm
            d.mkdir(parents=True, exist_ok=True)
            args.append((pth, nm, config, names_curves, opts, d, calibration, figures, animate,
                         chunk_frames))
        results = run_over_takes(compare_take, args, jobs, progress)
        if single:
            head = results[0]["headline"]
        else:
            head = _combined(tmp, results, names_curves, paths, figures)
    total = sum(r["total"] for r in results)
    return RunResult(out=out, takes=[{k: r[k] for k in ("name", "path", "total", "ok", "headline")}
                                     for r in results],
                     counts={"total": total}, headline=head)


def _combined(tmp: Path, results: list[dict], curves: list[str], paths, figures) -> str:
    """Combined summary.csv/.tex, paired.csv and index.html/report.md over several takes."""
    means = {c: np.concatenate([r["means"][c] for r in results]) for c in curves}
    times = {c: float(np.mean([r["times"][c] for r in results])) for c in curves}
    with_truth = all(r["truth_mean"] is not None for r in results)
    tr = (({c: np.concatenate([r["truth_mean"][c] for r in results]) for c in curves},
           {c: np.concatenate([r["truth_max"][c] for r in results]) for c in curves})
          if with_truth else ())
    rows = summary_table(means, times, *tr)
    write_summary(tmp, rows)
    prows = write_paired(tmp, means)
    head = headline(rows, means)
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
    md = rep.to_markdown()
    html = rep.to_html()
    atomic_write_text(tmp / "report.md", md)
    atomic_write_text(tmp / "report.html", html)
    atomic_write_text(tmp / "index.html", html)
    return head
