"""``phshape compare-curves``: marker-distance comparison of curve families (thesis ch. 3).

Statistics (issue 12): the main table is over the postures where every compared curve exists;
ties split a posture's win equally; the headline compares the winner with the best *different*
curve; ``paired.csv`` has a Wilcoxon signed-rank test per pair. With a ``truth.parquet`` beside
the take, each curve is also measured against the true backbone (``truth_errors.parquet``).
"""

from __future__ import annotations

import time
from dataclasses import asdict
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
    LEVEL_COLUMNS,
    MM,
    SUMMARY_COLUMNS,
    headline,
    load_truth,
    marker_distances,
    measure_truth,
    summary_sections,
    summary_table,
    write_errors,
    write_latex,
    write_paired,
    write_summary,
    write_truth_errors,
)
from phshape.plot import FigureOptions, current_output, figure_output
from phshape.plot import compare as pc
from phshape.plot.animation import animate_take
from phshape.take.metrics import best_curves, level_rows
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
                 animate: bool = False, progress: Progress = no_progress) -> dict:
    """Compare the curves on one take, writing tables, figures and a report into ``out``."""
    with figure_output(figures):
        return _compare_take(path, name, config, curves, opts, out, calibration, animate,
                             progress)


def _compare_take(path, name, config, curves, opts, out, calibration, animate, progress) -> dict:
    t0 = time.perf_counter()
    cfg = load_config_for(config, path)
    take = load_take(path, cfg, name)
    t_read = time.perf_counter() - t0
    p = take.poses
    n = len(p.frame)
    if not take.level_names:
        raise InputError(f"{path}: the config has no [[levels]]; compare-curves needs tracked "
                         "levels between base and tip to measure distances.")
    nominal = float(np.sum(cfg.robot.section_lengths_mm))
    truth = load_truth(take, nominal)
    built, times = {}, {}
    for i, fam in enumerate(curves):
        progress("curves and distances", i, len(curves))
        built[fam] = build_curves(fam, take, cfg, opts, calibration)
        times[fam] = built[fam].time_per_posture_us
    md = marker_distances(built, take)
    progress("curves and distances", len(curves), len(curves))
    tm = measure_truth(built, take, truth) if truth is not None else None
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
    figs = _figures(out / "figures", take, curves, built, md, tm, rows, wins, common)
    if animate:
        progress("animation", 0, 1)
        figs["animation"] = _animation(out / "figures" / "animation.gif", take, built, opts)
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


def _animation(path: Path, take, built: dict, opts: CurveOptions) -> Path:
    n = len(take.poses.frame)
    bbs = {fam: sample_backbones(fc, n, min(opts.samples, 40))[1] for fam, fc in built.items()}
    return animate_take(path, np.asarray(take.poses.frame), np.asarray(take.poses.time, float),
                        bbs, take.level_points if take.level_names else None,
                        np.asarray(take.poses.tip, float))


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


def _figures(figdir: Path, take, curves, built, md, tm, rows, wins, common) -> dict:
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
        # The best and worst postures of the first PH curve compared (else the first curve),
        # chosen among the common postures: the posture set of the main table.
        ref = next((c for c in ("quintic-ph", "quintic-ph-cal", "cubic-ph") if c in curves), curves[0])
        mm = np.where(common, md.means[ref], np.nan)
        best, worst = int(np.nanargmin(mm)), int(np.nanargmax(mm))
        loses = np.flatnonzero(common & ~wins[curves.index(ref)])
        pick = [best, worst]
        if loses.size:
            # a posture where the reference loses, by the largest margin (thesis Fig. 3.27)
            others = np.stack([md.means[c] for c in curves])[:, loses]
            pick.append(int(loses[np.argmax(mm[loses] - others.min(axis=0))]))
        samples = {fam: sample_backbones(built[fam], n, 80)[1] for fam in curves}
        titles = [f"best {ref} posture: frame {frames[best]} ({mm[best]:.3g} mm)",
                  f"worst {ref} posture: frame {frames[worst]} ({mm[worst]:.3g} mm)"]
        if len(pick) == 3:
            titles.append(f"{ref} not closest: frame {frames[pick[2]]}")
        figs["postures"] = pc.best_worst_postures(
            figdir / "best_worst_postures.png", [int(frames[i]) for i in pick], titles,
            [{fam: samples[fam][i] for fam in curves} for i in pick],
            [take.level_points[i] for i in pick], [take.poses.tip[i] for i in pick],
            level_names=take.level_names, deviations=_deviations(take, curves, built, tm, pick),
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
                   animate: bool = False) -> RunResult:
    """Compare curve families on every take; a combined summary when several takes are given."""
    names_curves = parse_curves(curves, calibration)
    paths = resolve_takes(takes)
    names = take_names(paths)
    out = Path(out)
    with run_folder(out, overwrite) as tmp:
        single = len(paths) == 1
        args = []
        for pth, nm in zip(paths, names):
            d = tmp if single else tmp / nm
            d.mkdir(parents=True, exist_ok=True)
            args.append((pth, nm, config, names_curves, opts, d, calibration, figures, animate))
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
