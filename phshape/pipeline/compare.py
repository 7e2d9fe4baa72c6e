"""``phshape compare-curves``: marker-distance comparison of curve families (thesis ch. 3)."""

from __future__ import annotations

import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

from phshape.errors import InputError
from phshape.pipeline.common import (
    DEFAULT_COMPARE,
    CurveOptions,
    Progress,
    RunResult,
    build_curves,
    level_distances,
    load_config_for,
    load_take,
    make_manifest,
    no_progress,
    resolve_takes,
    run_over_takes,
    sample_backbones,
    take_names,
)
from phshape.take.metrics import best_curves, level_rows, posture_means, summary_rows

SUMMARY_COLUMNS = ["curve", "n_postures", "min_mm", "max_mm", "mean_mm", "best_count",
                   "best_pct", "time_per_posture_us", "n_no_solution"]
LEVEL_COLUMNS = ["curve", "level", "n", "mean_mm", "max_mm"]


def parse_curves(spec: str | None, calibration=None) -> list[str]:
    """``hermite,bezier,...`` -> validated list (``quintic-ph-cal`` needs a calibration)."""
    from phshape.curves import CURVE_FAMILIES, DERIVED_FAMILIES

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


def _headline(rows: list[dict], n_common: int) -> str:
    if not rows or n_common == 0:
        never = [r["curve"] for r in rows if r["n_postures"] == 0]
        hint = (f" {', '.join(never)} has no solution in any frame: compare without it "
                f"(--curves)." if never else "")
        return ("No posture could be compared (no frame where every curve and a tracked level "
                "exist)." + hint)
    by_wins = sorted(rows, key=lambda r: (-r["best_count"], r["mean_mm"]))
    best = by_wins[0]
    ref = next((r for r in rows if r["curve"] == "hermite" and r["curve"] != best["curve"]), None)
    if ref is None:
        ref = next((r for r in sorted(rows, key=lambda r: r["mean_mm"]) if r["curve"] != best["curve"]), None)
    s = (f"{best['curve']} is closest in {best['best_count']} of {n_common} postures "
         f"({best['best_pct']:.1f} %), mean {best['mean_mm']:.2f} mm")
    if ref is not None:
        s += f" vs {ref['mean_mm']:.2f} mm for {ref['curve']}"
    return s + "."


def compare_take(path: Path, name: str, config, curves: list[str], opts: CurveOptions,
                 out: Path, calibration=None, progress: Progress = no_progress) -> dict:
    """Compare the curves on one take, writing tables, figures and a report into ``out``."""
    from phshape.io.outputs import write_json, write_table

    t0 = time.perf_counter()
    cfg = load_config_for(config, path)
    take = load_take(path, cfg, name)
    t_read = time.perf_counter() - t0
    p = take.poses
    n = len(p.frame)
    if not take.level_names:
        raise InputError(f"{path}: the config has no [[levels]]; compare-curves needs tracked "
                         "levels between base and tip to measure distances.")
    built, dists, means, times = {}, {}, {}, {}
    for i, fam in enumerate(curves):
        progress("curves and distances", i, len(curves))
        fc = build_curves(fam, take, cfg, opts, calibration)
        built[fam] = fc
        dists[fam] = level_distances(fc, take)
        means[fam] = posture_means(dists[fam])
        times[fam] = fc.time_per_posture_us
    progress("curves and distances", len(curves), len(curves))
    t_curves = time.perf_counter() - t0 - t_read

    frames = np.asarray(p.frame, dtype=np.int64)
    m = len(take.level_names)
    # errors.parquet / errors.csv: every frame x curve x level, with why a distance is missing.
    fr, cu, lv, dd, st = [], [], [], [], []
    level_missing = ~np.all(np.isfinite(take.level_points), axis=2)  # (n, m)
    for fam in curves:
        fc = built[fam]
        curve_ok = (fc.status == "ok")[:, None]
        status = np.where(curve_ok, np.where(level_missing, "level-missing", "ok"),
                          np.repeat(fc.status.astype(str)[:, None], m, axis=1))
        fr.append(np.repeat(frames, m))
        cu.append(np.full(n * m, fam))
        lv.append(np.tile(np.asarray(take.level_names), n))
        dd.append(dists[fam].ravel())
        st.append(status.astype(str).ravel())
    errors = {"frame": np.concatenate(fr), "curve": np.concatenate(cu),
              "level": np.concatenate(lv), "distance_mm": np.concatenate(dd),
              "status": np.concatenate(st)}
    write_table(errors, parquet=out / "errors.parquet", csv=out / "errors.csv")
    rows = summary_rows(means, times)
    write_table({k: [r[k] for r in rows] for k in SUMMARY_COLUMNS}, csv=out / "summary.csv")
    lrows = level_rows(dists, take.level_names)
    write_table({k: [r[k] for r in lrows] for k in LEVEL_COLUMNS}, csv=out / "summary_levels.csv")
    wins, common = best_curves(means)
    figs = _figures(out / "figures", take, curves, built, dists, means, wins, common, opts)
    t_total = time.perf_counter() - t0

    counts = {fam: {"ok": int(np.sum(built[fam].status == "ok")),
                    "no_solution": int(np.sum(built[fam].status == "no-solution")),
                    "no_pose": int(np.sum(built[fam].status == "no-pose"))} for fam in curves}
    lm = {k: int(v) for k, v in zip(take.level_names, level_missing.sum(axis=0))}
    no_pose = {str(r): int(c) for r, c in zip(*np.unique(
        np.asarray(p.reason)[~np.asarray(p.valid, bool)].astype(str), return_counts=True))}
    manifest = make_manifest("compare-curves", cfg, [path],
                         {"total": n, "with_pose": int(np.sum(p.valid)), "no_pose_reasons": no_pose,
                          "per_curve": counts, "levels_missing": lm,
                          "common_postures": int(common.sum())},
                         {"read": t_read, "curves_and_distances": t_curves, "total": t_total,
                          "time_per_posture_us": times},
                         {"curves": curves, **asdict(opts)})
    write_json(out / "manifest.json", manifest)
    headline = _headline(rows, int(common.sum()))
    _report(out, take.name, headline, rows, lrows, counts, lm, no_pose, int(common.sum()), n, figs,
            curves, opts)
    return {"name": name, "path": str(path), "total": n, "ok": int(common.sum()),
            "means": means, "dists": dists, "times": times, "level_names": take.level_names,
            "headline": headline, "counts": counts}


def _figures(figdir: Path, take, curves, built, dists, means, wins, common, opts) -> dict:
    from phshape.plot import compare as pc

    frames = np.asarray(take.poses.frame)
    figs = {"per_posture": pc.error_per_posture(figdir / "error_per_posture.png", frames, means)}
    figs["wins"] = pc.win_share(figdir / "best_share.png", curves, [int(w.sum()) for w in wins],
                                int(common.sum()))
    figs["levels"] = pc.error_per_level(figdir / "error_per_level.png", take.level_names, dists)
    n = len(frames)
    if common.any():
        # The best and worst postures of the first PH curve compared (else the first curve).
        ref = next((c for c in ("quintic-ph", "quintic-ph-cal", "cubic-ph") if c in curves), curves[0])
        mm = np.where(common, means[ref], np.nan)
        best, worst = int(np.nanargmin(mm)), int(np.nanargmax(mm))
        winner = np.where(common, np.argmax(wins, axis=0), -1)
        # A posture where the reference curve loses, if any (thesis Fig. 3.27).
        loses = np.flatnonzero(common & ~wins[curves.index(ref)])
        pick = [best, worst]
        if loses.size:
            # the posture where the reference loses by the largest margin
            others = np.stack([means[c] for c in curves])[:, loses]
            pick.append(int(loses[np.argmax(mm[loses] - others.min(axis=0))]))
        samples = {}
        for fam in curves:
            _, samples[fam] = sample_backbones(built[fam], n, 80)
        titles = [f"best {ref} posture: frame {frames[best]} ({mm[best]:.2f} mm)",
                  f"worst {ref} posture: frame {frames[worst]} ({mm[worst]:.2f} mm)"]
        if len(pick) == 3:
            titles.append(f"{ref} not closest: frame {frames[pick[2]]}")
        figs["postures"] = pc.best_worst_postures(
            figdir / "best_worst_postures.png", [int(frames[i]) for i in pick], titles,
            [{fam: samples[fam][i] for fam in curves} for i in pick],
            [take.level_points[i] for i in pick], [take.poses.tip[i] for i in pick],
            level_names=take.level_names,
            distances=[{fam: dists[fam][i] for fam in curves} for i in pick])
        figs["winner_map"] = pc.winner_map(figdir / "winner_map.png", np.where(common[:, None], take.poses.tip, np.nan),
                                           winner, curves)
    return figs


def _report(out, name, headline, rows, lrows, counts, lm, no_pose, n_common, n, figs, curves, opts):
    from phshape.io.outputs import atomic_write_text
    from phshape.io.report import Report

    rep = Report(f"phshape compare-curves: {name}")
    rep.paragraph(f"**{headline}**")
    rep.paragraph(
        f"{n} frames; distances are from each tracked level to the closest point of the curve; a "
        f"posture's error is the mean over the levels tracked in that frame. Best counts use the "
        f"{n_common} postures where every compared curve exists (ties share the win: `hermite` and "
        f"`bezier` are the same cubic, so they always tie). Tangents scaled by `{opts.tangent_scale}`."
    )
    rep.heading("Average distances (cf. thesis Tables 3.3 and 3.4)")
    rep.table(["curve", "postures", "min (mm)", "max (mm)", "mean (mm)", "best", "best %",
               "µs / posture", "no solution"],
              [[r["curve"], r["n_postures"], r["min_mm"], r["max_mm"], r["mean_mm"],
                r["best_count"], r["best_pct"], r["time_per_posture_us"], r["n_no_solution"]]
               for r in rows], digits=[0, 0, 3, 3, 3, 0, 1, 1, 0])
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
              digits=[0, 0, 0, 3, 3])
    if "quintic-ph" in curves and "quintic-ph-cal" in curves:
        by = {(r["curve"], r["level"]): r["mean_mm"] for r in lrows}
        levels = [r["level"] for r in lrows if r["curve"] == "quintic-ph"]
        rep.heading("Calibration before/after (cf. thesis Table 3.5)")
        rep.table(["distance", "PH based shape (mm)", "corrected shape (mm)"],
                  [[lv, by["quintic-ph", lv], by["quintic-ph-cal", lv]] for lv in levels])
        rep.paragraph("Valid as a test only if this take was not used to train the calibration. "
                      "The corrected curve is not PH (length and energy by quadrature).")
    rep.heading("Figures")
    caps = {"per_posture": ("error_per_posture.png", "Mean marker distance per posture (cf. Fig. 3.26)"),
            "wins": ("best_share.png", "Share of postures where each curve is closest"),
            "levels": ("error_per_level.png", "Mean distance per tracked level"),
            "postures": ("best_worst_postures.png", "Best and worst postures with every curve (cf. Figs. 3.19, 3.27)"),
            "winner_map": ("winner_map.png", "Where in the workspace each curve is closest")}
    for key, (fname, cap) in caps.items():
        if key in figs:
            rep.figure(figs[key], f"figures/{fname}", cap)
    rep.heading("Files")
    rep.bullets(["`errors.parquet`, `errors.csv`: frame, curve, level, distance_mm, status",
                 "`summary.csv`: per curve, Table 3.3 columns plus win counts and time per posture",
                 "`summary_levels.csv`: per curve and level", "`manifest.json`: provenance and counts"])
    atomic_write_text(out / "report.md", rep.to_markdown())
    atomic_write_text(out / "report.html", rep.to_html())


def compare_curves(takes, config, curves: str | None, opts: CurveOptions, out: Path, *,
                   jobs: int = 1, overwrite: bool = False, calibration=None,
                   progress: Progress = no_progress) -> RunResult:
    """Compare curve families on every take; a combined summary when several takes are given."""
    from phshape.io.outputs import atomic_dir, atomic_write_text, write_table
    from phshape.io.report import Report

    names_curves = parse_curves(curves, calibration)
    paths = resolve_takes(takes)
    names = take_names(paths)
    out = Path(out)
    with atomic_dir(out, overwrite) as tmp:
        single = len(paths) == 1
        args = []
        for pth, nm in zip(paths, names):
            d = tmp if single else tmp / nm
            d.mkdir(parents=True, exist_ok=True)
            args.append((pth, nm, config, names_curves, opts, d, calibration))
        results = run_over_takes(compare_take, args, jobs, progress)
        if single:
            headline = results[0]["headline"]
        else:
            means = {c: np.concatenate([r["means"][c] for r in results]) for c in names_curves}
            times = {c: float(np.mean([r["times"][c] for r in results])) for c in names_curves}
            rows = summary_rows(means, times)
            write_table({k: [r[k] for r in rows] for k in SUMMARY_COLUMNS}, csv=tmp / "summary.csv")
            _, common = best_curves(means)
            headline = _headline(rows, int(common.sum()))
            rep = Report("phshape compare-curves: all takes")
            rep.paragraph(f"**{headline}**")
            rep.table(["curve", "postures", "min (mm)", "max (mm)", "mean (mm)", "best", "best %", "µs / posture"],
                      [[r["curve"], r["n_postures"], r["min_mm"], r["max_mm"], r["mean_mm"],
                        r["best_count"], r["best_pct"], r["time_per_posture_us"]] for r in rows],
                      digits=[0, 0, 3, 3, 3, 0, 1, 1])
            rep.heading("Takes")
            rep.bullets([f"[{r['name']}]({r['name']}/report.md): {r['headline']}" for r in results])
            atomic_write_text(tmp / "report.md", rep.to_markdown())
            atomic_write_text(tmp / "report.html", rep.to_html())
    total = sum(r["total"] for r in results)
    return RunResult(out=out, takes=[{k: r[k] for k in ("name", "path", "total", "ok", "headline")}
                                     for r in results],
                     counts={"total": total}, headline=headline)
