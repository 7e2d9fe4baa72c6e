"""Measurements shared by ``reconstruct`` and ``compare-curves``: marker distances, ground truth,
the summary / paired tables (CSV and booktabs LaTeX) and their report sections.

Shapes: ``n`` frames of the take, ``m`` tracked levels, ``k`` true backbone samples per frame.
Distances are in mm, from a point to the closest point of the frame's curve.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from phshape.errors import InputError
from phshape.io.outputs import atomic_write_text, write_table
from phshape.io.report import Report
from phshape.io.truth import TruthBackbones
from phshape.pipeline.common import CHUNK_FRAMES, FrameCurves, TakeData, level_distances
from phshape.take.metrics import (
    identical_curves,
    posture_means,
    summary_rows,
    truth_distances,
    truth_frame_errors,
)
from phshape.take.poses import Poses

SUMMARY_COLUMNS = ["curve", "n_postures", "min_mm", "max_mm", "mean_mm", "best_count",
                   "best_pct", "time_per_posture_us", "n_no_solution", "n_common",
                   "mean_common_mm", "median_mm", "std_mm", "p95_mm", "min_common_mm",
                   "max_common_mm", "median_common_mm", "std_common_mm", "p95_common_mm"]
TRUTH_SUMMARY_COLUMNS = ["truth_mean_mm", "truth_max_mm", "n_truth"]
TRUTH_ERROR_COLUMNS = ["frame", "curve", "mean_mm", "max_mm", "status"]
LEVEL_COLUMNS = ["curve", "level", "n", "mean_mm", "max_mm"]
#: Frames per block when a per-frame table is written (rows of one Parquet row group / CSV block).
WRITE_FRAMES = 65_536
#: Digits of the distance columns: 3 significant digits (0.286, 2.29, 17.7 mm).
MM = "s3"


@dataclass(frozen=True)
class MarkerDistances:
    """Distances of the tracked levels to each curve: ``dists[c]`` (n, m), ``means[c]`` (n,)."""

    dists: dict
    means: dict


@dataclass(frozen=True)
class TruthMeasure:
    """Each curve against the true backbone: per-sample distances and per-frame mean / max.

    ``h`` and ``dists`` are per true sample, so large: a take processed in chunks keeps them
    only for the rows ``rows`` (evenly spread, :data:`FIGURE_FRAMES` at most) that figures draw;
    ``rows`` None means every frame.
    """

    path: Path
    h: np.ndarray          # (n, k) truth h (NaN: padding / frame without truth)
    has: np.ndarray        # (n,) bool: the frame has truth
    dists: dict            # curve -> (n, k)
    mean: dict             # curve -> (n,)
    max: dict              # curve -> (n,)
    rows: np.ndarray | None = None


# ---------------------------------------------------------------------------------------------
# Chunks of frames (issue 16: takes of any length in bounded memory)
# ---------------------------------------------------------------------------------------------
#: Default ``--chunk-frames``: frames with a pose per chunk. Takes with at most this many are one
#: chunk (the bundled takes have <= 668 frames). About 25 KB per frame of a chunk are in use
#: while its five curves and distances are computed, so a chunk costs about 200 MB.
DEFAULT_CHUNK_FRAMES = 8 * CHUNK_FRAMES
#: Figures that draw every posture's samples (the truth band against h) use at most this many
#: evenly spread postures; shorter takes use all of them.
FIGURE_FRAMES = 20_000


def chunk_size(chunk_frames: int | None) -> int:
    """``--chunk-frames`` rounded up to a multiple of :data:`CHUNK_FRAMES` (at least one).

    Curves are built in batches of CHUNK_FRAMES frames with a pose (their round-off depends on
    the batch), so chunks of whole batches give the same bits as one chunk.
    """
    n = DEFAULT_CHUNK_FRAMES if chunk_frames is None else int(chunk_frames)
    if n < 1:
        raise InputError(f"--chunk-frames must be at least 1, got {n}.")
    return -(-n // CHUNK_FRAMES) * CHUNK_FRAMES


def frame_chunks(valid: np.ndarray, chunk_frames: int | None = None) -> list[slice]:
    """Row slices covering the take in order, each holding :func:`chunk_size` frames with a pose.

    The cuts sit just before a frame with a pose, so chunk k holds exactly the frames with a pose
    number k * size ... (k + 1) * size - 1 (the frames without one ride along in order). A take
    without any pose is one chunk.
    """
    size = chunk_size(chunk_frames)
    valid = np.asarray(valid, dtype=bool)
    idx = np.flatnonzero(valid)
    cuts = [0] + [int(idx[k]) for k in range(size, idx.size, size)] + [valid.size]
    return [slice(a, b) for a, b in zip(cuts[:-1], cuts[1:])]


#: Poses fields that hold one row per frame (sliced by :func:`poses_rows`); dicts of such arrays.
_POSE_ROWS = ("frame", "time", "time_file", "base", "base_tangent", "tip", "tip_tangent",
              "tip_x", "valid", "reason", "world_to_base", "lengths_total", "lengths_section1")
_POSE_ROW_DICTS = ("levels", "level_missing", "fit_error_mm")


def concat_poses(parts: list[Poses]) -> Poses:
    """Consecutive row blocks of one take's poses as one :class:`Poses` (row fields joined)."""
    if len(parts) == 1:
        return parts[0]
    first = parts[0]
    kw = {f: None if getattr(first, f) is None else np.concatenate([getattr(q, f) for q in parts])
          for f in _POSE_ROWS}
    kw.update({f: {k: np.concatenate([getattr(q, f)[k] for q in parts])
                   for k in getattr(first, f)} for f in _POSE_ROW_DICTS})
    return replace(first, **kw)


def poses_rows(p: Poses, rows: slice) -> Poses:
    """The rows ``rows`` of ``p`` (views)."""
    kw = {f: None if getattr(p, f) is None else getattr(p, f)[rows] for f in _POSE_ROWS}
    kw.update({f: {k: v[rows] for k, v in getattr(p, f).items()} for f in _POSE_ROW_DICTS})
    return replace(p, **kw)


def poses_take(path: Path, name: str, cfg, poses: Poses) -> TakeData:
    """A :class:`TakeData` of ``poses`` (no capture)."""
    names = list(poses.level_names)
    n = len(poses.frame)
    lv = np.stack([poses.levels[k] for k in names], axis=1) if names else np.zeros((n, 0, 3))
    return TakeData(Path(path), name, None, poses, lv, names, cfg)


#: Rows without a pose held by :func:`recut` before they go out on their own.
FLUSH_ROWS = 65_536


def recut(blocks: Iterable[Poses], chunk_frames: int | None,
          exact: bool = False) -> Iterator[tuple[int, Poses]]:
    """Pose blocks in (take order, any sizes), pieces of the take out: ``(first row, poses)``.

    Each piece holds :func:`chunk_size` frames with a pose (the last one fewer), as the chunks of
    :func:`frame_chunks` do, so the curves are built in the same batches whatever the blocks;
    frames without a pose that follow a piece's last posed frame start the next piece, and a
    run of :data:`FLUSH_ROWS` of them with no posed frame in between goes out on its own (no
    curve is built there). A take without rows (one empty block) makes one empty piece.

    ``exact``: the pieces are exactly :func:`frame_chunks`'s chunks (a cut just before the
    first posed frame of the next chunk; no piece without a posed frame but in a take without
    any): the frames without a pose after a chunk's last posed frame wait for the next one.
    """
    size = chunk_size(chunk_frames)
    parts: list[Poses] = []
    rows = valid = start = 0
    for poses in blocks:
        parts.append(poses)
        rows += len(poses.frame)
        valid += int(np.count_nonzero(poses.valid))
        while (valid > size if exact else valid >= size or (valid == 0 and rows >= FLUSH_ROWS)):
            p = concat_poses(parts)
            idx = np.flatnonzero(np.asarray(p.valid, bool))
            if exact:
                cut = int(idx[size])
            elif valid == 0:
                cut = rows
            else:
                cut = int(idx[size - 1]) + 1
            yield start, poses_rows(p, slice(0, cut))
            start += cut
            rest = poses_rows(p, slice(cut, rows))
            parts = [rest] if len(rest.frame) else []
            rows -= cut
            valid = int(np.count_nonzero(rest.valid)) if parts else 0
    if parts:
        yield start, concat_poses(parts)


def rows_in(rows: np.ndarray, chunk: slice) -> np.ndarray:
    """The entries of the sorted take rows ``rows`` that fall in ``chunk``, as chunk rows."""
    sel = rows[(rows >= chunk.start) & (rows < chunk.stop)]
    return sel - chunk.start


def marker_distances(built: dict[str, FrameCurves], take: TakeData) -> MarkerDistances:
    dists = {fam: level_distances(fc, take) for fam, fc in built.items()}
    return MarkerDistances(dists, {fam: posture_means(d) for fam, d in dists.items()})


# ---------------------------------------------------------------------------------------------
# Ground truth
# ---------------------------------------------------------------------------------------------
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


def _count(v: float) -> str:
    return f"{int(v)}" if float(v).is_integer() else f"{v:.1f}"


def headline(rows: list[dict], means: dict | None = None, groups: list[set] | None = None) -> str:
    """Winner by (split) best count, compared with the best curve that is a *different* curve.

    Curves are the same when their per-posture distances agree everywhere (identity decided from
    the numbers: hermite and bezier are one cubic): ``groups`` as
    :func:`~phshape.take.metrics.identical_curves` makes them from ``means`` (give either). Means
    are over the common postures.
    """
    n_common = rows[0]["n_common"] if rows else 0
    if not rows or n_common == 0:
        never = [r["curve"] for r in rows if r["n_postures"] == 0]
        hint = (f" {', '.join(never)} has no solution in any frame: compare without it "
                f"(--curves)." if never else "")
        return ("No posture could be compared (no frame where every curve and a tracked level "
                "exist)." + hint)
    groups = identical_curves(means) if groups is None else groups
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
    if others and others[0]["mean_common_mm"] < best["mean_common_mm"]:
        # the most-often-closest curve is not the one with the lowest mean: say both
        low = others[0]
        group = next((g for g in groups if low["curve"] in g), {low["curve"]})
        low_who = " = ".join(r["curve"] for r in rows if r["curve"] in group)
        low_wins = sum(by[c]["best_count"] for c in group)
        s += (f"; the lowest mean is {low_who}'s, {low['mean_common_mm']:.2f} mm (closest in "
              f"{_count(low_wins)})")
    elif others:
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
