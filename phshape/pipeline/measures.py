"""Measurements shared by ``reconstruct`` and ``compare-curves``: marker distances, ground truth,
the summary / paired tables (CSV and booktabs LaTeX) and their report sections.

Shapes: ``n`` frames of the take, ``m`` tracked levels, ``k`` true backbone samples per frame.
Distances are in mm, from a point to the closest point of the frame's curve.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from phshape.errors import InputError
from phshape.io.outputs import atomic_write_text, write_table
from phshape.io.report import Report
from phshape.io.truth import TruthBackbones, read_truth, truth_path_for
from phshape.pipeline.common import FrameCurves, TakeData, level_distances
from phshape.take.metrics import (
    PAIRED_COLUMNS,
    identical_curves,
    paired_rows,
    posture_means,
    summary_rows,
    truth_distances,
    truth_frame_errors,
)

SUMMARY_COLUMNS = ["curve", "n_postures", "min_mm", "max_mm", "mean_mm", "best_count",
                   "best_pct", "time_per_posture_us", "n_no_solution", "n_common",
                   "mean_common_mm", "median_mm", "std_mm", "p95_mm", "min_common_mm",
                   "max_common_mm", "median_common_mm", "std_common_mm", "p95_common_mm"]
TRUTH_SUMMARY_COLUMNS = ["truth_mean_mm", "truth_max_mm", "n_truth"]
TRUTH_ERROR_COLUMNS = ["frame", "curve", "mean_mm", "max_mm", "status"]
LEVEL_COLUMNS = ["curve", "level", "n", "mean_mm", "max_mm"]
#: Digits of the distance columns: 3 significant digits (0.286, 2.29, 17.7 mm).
MM = "s3"


@dataclass(frozen=True)
class MarkerDistances:
    """Distances of the tracked levels to each curve: ``dists[c]`` (n, m), ``means[c]`` (n,)."""

    dists: dict
    means: dict


@dataclass(frozen=True)
class TruthMeasure:
    """Each curve against the true backbone: per-sample distances and per-frame mean / max."""

    path: Path
    h: np.ndarray          # (n, k) truth h (NaN: padding / frame without truth)
    has: np.ndarray        # (n,) bool: the frame has truth
    dists: dict            # curve -> (n, k)
    mean: dict             # curve -> (n,)
    max: dict              # curve -> (n,)


def marker_distances(built: dict[str, FrameCurves], take: TakeData) -> MarkerDistances:
    dists = {fam: level_distances(fc, take) for fam, fc in built.items()}
    return MarkerDistances(dists, {fam: posture_means(d) for fam, d in dists.items()})


def write_errors(out: Path, built: dict[str, FrameCurves], take: TakeData,
                 md: MarkerDistances) -> None:
    """``errors.parquet``/``errors.csv``: every frame x curve x level, with why one is missing."""
    frames = np.asarray(take.poses.frame, dtype=np.int64)
    n, m = len(frames), len(take.level_names)
    level_missing = ~np.all(np.isfinite(take.level_points), axis=2)  # (n, m)
    fr, cu, lv, dd, st = [], [], [], [], []
    for fam, fc in built.items():
        curve_ok = (fc.status == "ok")[:, None]
        status = np.where(curve_ok, np.where(level_missing, "level-missing", "ok"),
                          np.repeat(fc.status.astype(str)[:, None], m, axis=1))
        fr.append(np.repeat(frames, m))
        cu.append(np.full(n * m, fam))
        lv.append(np.tile(np.asarray(take.level_names), n))
        dd.append(md.dists[fam].ravel())
        st.append(status.astype(str).ravel())
    write_table({"frame": np.concatenate(fr), "curve": np.concatenate(cu),
                 "level": np.concatenate(lv), "distance_mm": np.concatenate(dd),
                 "status": np.concatenate(st)},
                parquet=out / "errors.parquet", csv=out / "errors.csv")


# ---------------------------------------------------------------------------------------------
# Ground truth
# ---------------------------------------------------------------------------------------------
def load_truth(take: TakeData, nominal_length_mm: float) -> TruthBackbones | None:
    """The take's ``truth.parquet`` (beside it), checked to be in the curves' frame; else None.

    The curves live in the base frame (base point at the origin, the tracked tip pose at the
    tip). A truth in another frame or unit would give plausible but wrong errors, so the median
    distance of the truth's first sample to the origin and of its last sample to the tracked tip
    must both be within ``max(5 mm, 5 % of the nominal length)``; else InputError (exit 3).
    """
    path = truth_path_for(take.path)
    if path is None:
        return None
    truth = read_truth(path)
    pts, has = truth.aligned(take.poses.frame)
    if not has.any():
        raise InputError(f"{path}: none of its {truth.frames.size} frames is a frame of the take "
                         f"{take.path} (frame numbers are the take's Frame column).")
    valid = has & np.asarray(take.poses.valid, bool)
    if valid.any():
        first = pts[valid, 0]
        last_idx = np.sum(np.isfinite(pts[valid, :, 0]), axis=1) - 1
        last = pts[valid][np.arange(int(valid.sum())), last_idx]
        d_base = float(np.median(np.linalg.norm(first, axis=1)))
        d_tip = float(np.median(np.linalg.norm(last - np.asarray(take.poses.tip)[valid], axis=1)))
        tol = max(5.0, 0.05 * float(nominal_length_mm))
        if d_base > tol or d_tip > tol:
            raise InputError(
                f"{path}: the true backbone is not in the frame of the curves: its first sample "
                f"is a median {d_base:.1f} mm from the base point and its last {d_tip:.1f} mm "
                f"from the tracked tip (allowed {tol:.1f} mm). truth.parquet must be in mm in "
                "the base frame (z along the base tangent), see data/README.md.")
    return truth


def measure_truth(built: dict[str, FrameCurves], take: TakeData,
                  truth: TruthBackbones) -> TruthMeasure:
    pts, has = truth.aligned(take.poses.frame)
    n, k = pts.shape[:2]
    hh = np.full((n, k), np.nan)
    pos = np.searchsorted(truth.frames, np.asarray(take.poses.frame, np.int64)[has])
    hh[has] = truth.h[pos]
    dists, mean, mx = {}, {}, {}
    for fam, fc in built.items():
        d = np.full((n, k), np.nan)
        if fc.curve is not None and fc.index.size:
            d[fc.index] = truth_distances(fc.curve, pts[fc.index])
        dists[fam] = d
        mean[fam], mx[fam] = truth_frame_errors(d)
    return TruthMeasure(truth.path, hh, has, dists, mean, mx)


def write_truth_errors(out: Path, take: TakeData, built: dict[str, FrameCurves],
                       tm: TruthMeasure) -> None:
    """``truth_errors.parquet``: frame, curve, mean_mm, max_mm (and status) per frame with truth."""
    frames = np.asarray(take.poses.frame, dtype=np.int64)[tm.has]
    cols: dict = {c: [] for c in TRUTH_ERROR_COLUMNS}
    for fam, fc in built.items():
        cols["frame"].append(frames)
        cols["curve"].append(np.full(frames.size, fam))
        cols["mean_mm"].append(tm.mean[fam][tm.has])
        cols["max_mm"].append(tm.max[fam][tm.has])
        cols["status"].append(fc.status[tm.has].astype(str))
    write_table({c: np.concatenate(v) for c, v in cols.items()},
                parquet=out / "truth_errors.parquet")


# ---------------------------------------------------------------------------------------------
# Summary, paired and level tables
# ---------------------------------------------------------------------------------------------
def summary_table(means: dict, times: dict, truth_mean: dict | None = None,
                  truth_max: dict | None = None) -> list[dict]:
    """``summary.csv`` rows; with truth also truth_mean_mm / truth_max_mm (means over postures)."""
    rows = summary_rows(means, times)
    if truth_mean is not None:
        for r in rows:
            tmn, tmx = truth_mean[r["curve"]], truth_max[r["curve"]]
            fin = np.isfinite(tmn)
            r["truth_mean_mm"] = float(np.mean(tmn[fin])) if fin.any() else np.nan
            r["truth_max_mm"] = float(np.mean(tmx[fin])) if fin.any() else np.nan
            r["n_truth"] = int(fin.sum())
    return rows


def write_summary(out: Path, rows: list[dict]) -> None:
    cols = SUMMARY_COLUMNS + [c for c in TRUTH_SUMMARY_COLUMNS if rows and c in rows[0]]
    write_table({k: [r[k] for r in rows] for k in cols}, csv=out / "summary.csv")


def write_paired(out: Path, means: dict) -> list[dict]:
    rows = paired_rows(means)
    write_table({k: [r[k] for r in rows] for k in PAIRED_COLUMNS}, csv=out / "paired.csv")
    return rows


def _count(v: float) -> str:
    return f"{int(v)}" if float(v).is_integer() else f"{v:.1f}"


def headline(rows: list[dict], means: dict) -> str:
    """Winner by (split) best count, compared with the best curve that is a *different* curve.

    Curves are the same when their per-posture distances agree everywhere (identity decided from
    the numbers: hermite and bezier are one cubic). Means are over the common postures.
    """
    n_common = rows[0]["n_common"] if rows else 0
    if not rows or n_common == 0:
        never = [r["curve"] for r in rows if r["n_postures"] == 0]
        hint = (f" {', '.join(never)} has no solution in any frame: compare without it "
                f"(--curves)." if never else "")
        return ("No posture could be compared (no frame where every curve and a tracked level "
                "exist)." + hint)
    groups = identical_curves(means)
    by = {r["curve"]: r for r in rows}
    # rank identity groups by their summed (split) wins, then by the common-posture mean
    ranked = sorted(groups, key=lambda g: (-sum(by[c]["best_count"] for c in g),
                                           min(by[c]["mean_common_mm"] for c in g)))
    same = ranked[0]
    members = [r["curve"] for r in rows if r["curve"] in same]
    best = by[members[0]]
    wins = sum(by[c]["best_count"] for c in same)
    who = " = ".join(members)
    who_note = " (identical curves on this take)" if len(members) > 1 else ""
    s = (f"{who}{who_note} is closest in {_count(wins)} of {n_common} postures "
         f"({100.0 * wins / n_common:.1f} %), mean {best['mean_common_mm']:.2f} mm")
    others = [r for r in sorted(rows, key=lambda r: r["mean_common_mm"])
              if r["curve"] not in same and np.isfinite(r["mean_common_mm"])]
    if others:
        s += f" vs {others[0]['mean_common_mm']:.2f} mm for {others[0]['curve']}"
    return s + f" (means over the {n_common} postures where every curve exists)."


MAIN_HEADER = ["curve", "postures", "mean (mm)", "median (mm)", "std (mm)", "p95 (mm)",
               "max (mm)", "best", "best %"]
OWN_HEADER = ["curve", "postures", "min (mm)", "max (mm)", "mean (mm)", "median (mm)",
              "std (mm)", "p95 (mm)", "no solution", "µs / posture"]
PAIRED_HEADER = ["curve a", "curve b", "n", "mean a-b (mm)", "median a-b (mm)", "a closer",
                 "b closer", "ties", "Wilcoxon p"]


def _main(rows):
    return [[r["curve"], r["n_common"], r["mean_common_mm"], r["median_common_mm"],
             r["std_common_mm"], r["p95_common_mm"], r["max_common_mm"], _count(r["best_count"]),
             r["best_pct"]] for r in rows]


def _own(rows):
    return [[r["curve"], r["n_postures"], r["min_mm"], r["max_mm"], r["mean_mm"], r["median_mm"],
             r["std_mm"], r["p95_mm"], r["n_no_solution"], r["time_per_posture_us"]] for r in rows]


def _paired(prows):
    return [[p["curve_a"], p["curve_b"], p["n"], p["mean_diff_mm"], p["median_diff_mm"],
             p["wins_a"], p["wins_b"], p["ties"], p["wilcoxon_p"]] for p in prows]


def _truth(rows):
    return [[r["curve"], r["n_truth"], r["truth_mean_mm"], r["truth_max_mm"]] for r in rows]


MAIN_DIGITS = [0, 0, MM, MM, MM, MM, MM, 0, 1]
OWN_DIGITS = [0, 0, MM, MM, MM, MM, MM, MM, 0, "s3"]
PAIRED_DIGITS = [0, 0, 0, MM, MM, 0, 0, 0, "s2"]
TRUTH_HEADER = ["curve", "postures", "mean distance to truth (mm)", "mean of max distance (mm)"]
TRUTH_DIGITS = [0, 0, MM, MM]
TIE_NOTE = ("Ties (curves within 1e-9 mm of the best, e.g. `hermite` and `bezier`, the same "
            "cubic) share a posture equally, so `best` sums to the number of postures and "
            "`best %` to 100 over the compared curves.")


def summary_sections(rep: Report, rows: list[dict], prows: list[dict] | None,
                     title_suffix: str = "") -> None:
    """The summary tables of a report: common-posture (main), own postures, paired, truth."""
    n_common = rows[0]["n_common"] if rows else 0
    if len(rows) == 1:
        rep.heading(f"Marker distance of the tracked levels{title_suffix}")
        rep.table(OWN_HEADER, _own(rows), digits=OWN_DIGITS,
                  caption="Per-posture error = mean over the tracked levels; std is the sample "
                          "standard deviation over postures.")
        if "truth_mean_mm" in rows[0]:
            truth_section(rep, rows)
        return
    rep.heading(f"Marker distance on the {n_common} common postures{title_suffix} "
                "(cf. thesis Table 3.3)")
    rep.table(MAIN_HEADER, _main(rows), digits=MAIN_DIGITS,
              caption=f"Common postures: the {n_common} postures where every compared curve "
                      "exists. Per-posture error = mean over the tracked levels; std is the "
                      "sample standard deviation over postures.")
    rep.paragraph(TIE_NOTE)
    rep.heading("Each curve on all its postures (cf. thesis Table 3.4 for the time)")
    rep.table(OWN_HEADER, _own(rows), digits=OWN_DIGITS,
              caption="Over every posture where that curve exists; not comparable between "
                      "curves with different posture counts.")
    if prows:
        rep.heading("Paired comparison")
        rep.table(PAIRED_HEADER, _paired(prows), digits=PAIRED_DIGITS,
                  caption="Each pair on the postures where both exist: differences a - b of the "
                          "per-posture means (negative: a is closer).")
        rep.paragraph("Wilcoxon signed-rank test (two-sided, scipy.stats.wilcoxon) on the "
                      "per-posture differences; ties (|a - b| <= 1e-9 mm) are left out of the "
                      "test, and p = 1 when every posture is a tie (identical curves).")
    if rows and "truth_mean_mm" in rows[0]:
        truth_section(rep, rows)


def truth_section(rep: Report, rows: list[dict]) -> None:
    rep.heading("Against the ground truth (truth.parquet)")
    rep.table(TRUTH_HEADER, _truth(rows), digits=TRUTH_DIGITS,
              caption="Per posture: mean and max over the true backbone samples of their "
                      "distance to the closest point of the curve; then the mean over postures.")


def write_latex(out: Path, rep: Report, rows: list[dict], prows: list[dict] | None,
                level_rows: list[dict] | None = None) -> None:
    """``summary.tex`` (and ``paired.tex``, ``summary_levels.tex``): booktabs, for ``\\input``."""
    n_common = rows[0]["n_common"] if rows else 0
    tex = "" if len(rows) == 1 else rep.latex(
        MAIN_HEADER, _main(rows), MAIN_DIGITS,
        caption=f"Marker distance on the {n_common} common postures") + "\n"
    tex += rep.latex(OWN_HEADER, _own(rows), OWN_DIGITS,
                            caption="Each curve on all its postures")
    if rows and "truth_mean_mm" in rows[0]:
        tex += "\n" + rep.latex(TRUTH_HEADER, _truth(rows), TRUTH_DIGITS,
                                caption="Distance to the ground-truth backbone")
    atomic_write_text(out / "summary.tex", tex)
    if prows:
        atomic_write_text(out / "paired.tex", rep.latex(PAIRED_HEADER, _paired(prows),
                                                        PAIRED_DIGITS, caption="Paired comparison"))
    if level_rows:
        atomic_write_text(out / "summary_levels.tex", rep.latex(
            ["curve", "level", "n", "mean (mm)", "max (mm)"],
            [[r["curve"], r["level"], r["n"], r["mean_mm"], r["max_mm"]] for r in level_rows],
            [0, 0, 0, MM, MM], caption="Marker distance per tracked level"))
