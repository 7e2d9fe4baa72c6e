"""Marker-distance errors and their summaries (thesis Tables 3.3 and 3.5).

Distances are from each tracked level point to the closest point of the frame's curve (not the
nearest sample). Shapes: level points ``(n_frames, n_levels, 3)`` with NaN rows for levels missing
in a frame; distances ``(n_frames, n_levels)``; per-posture means ``(n_frames,)``.
"""

from __future__ import annotations

import numpy as np
from scipy import stats


def level_distances(curve, level_points: np.ndarray) -> np.ndarray:
    """Distance (mm) from each tracked level point to the frame's curve.

    NaN where the level is missing in that frame or the curve has no solution.
    """
    pts = np.asarray(level_points, dtype=float)
    ok = np.asarray(curve.status) == "ok"
    dist = np.full(pts.shape[:2], np.nan)
    if not ok.any():
        return dist
    query = np.where(ok[:, None, None], pts, np.nan)
    with np.errstate(invalid="ignore"):
        res = curve.closest_point(query)
    d = np.asarray(res.distance, dtype=float)
    dist[ok] = d[ok]
    return dist


def posture_means(dist: np.ndarray) -> np.ndarray:
    """Mean over the levels present in each frame; NaN if none is present."""
    dist = np.asarray(dist, dtype=float)
    n_present = np.sum(np.isfinite(dist), axis=1)
    total = np.nansum(dist, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n_present > 0, total / np.maximum(n_present, 1), np.nan)


def best_curves(means: dict[str, np.ndarray], tie_mm: float = 1e-9) -> tuple[np.ndarray, np.ndarray]:
    """Which curves are closest in each posture.

    Parameters
    ----------
    means : dict name -> ndarray (n_frames,)
        Per-posture mean distances of each compared curve.
    tie_mm : float
        Curves within this distance of the best share the win (hermite and bezier are the same
        curve, so they always tie).

    Returns
    -------
    wins : ndarray of bool, shape (n_curves, n_frames)
        ``wins[i, f]`` is True if curve i is (one of) the best in frame f.
    common : ndarray of bool, shape (n_frames,)
        Frames where every compared curve has a value; wins are only counted there.
    """
    names = list(means)
    stack = np.stack([np.asarray(means[k], dtype=float) for k in names])
    common = np.all(np.isfinite(stack), axis=0)
    best = np.min(np.where(common, stack, np.inf), axis=0)
    wins = common & (stack <= best + tie_mm)
    return wins, common


def level_rows(dists: dict[str, np.ndarray], level_names: list[str]) -> list[dict]:
    """Rows of ``summary_levels.csv``: mean and max distance per curve and level."""
    rows = []
    for name, d in dists.items():
        for j, level in enumerate(level_names):
            col = d[:, j]
            fin = col[np.isfinite(col)]
            rows.append({
                "curve": name,
                "level": level,
                "n": int(fin.size),
                "mean_mm": float(fin.mean()) if fin.size else np.nan,
                "max_mm": float(fin.max()) if fin.size else np.nan,
            })
    return rows


# ---------------------------------------------------------------------------------------------
# Statistics a reviewer accepts (issue 12 item 7): common-posture set, tie splitting, pairs
# ---------------------------------------------------------------------------------------------
def win_shares(means: dict[str, np.ndarray], tie_mm: float = 1e-9) -> tuple[np.ndarray, np.ndarray]:
    """Per-posture win shares: a tie between k curves gives each 1/k of that posture.

    Returns ``(shares, common)``: ``shares`` (n_curves, n_frames) float, summing to 1 over the
    curves in every common posture and to 0 elsewhere; ``common`` as in :func:`best_curves`.
    """
    wins, common = best_curves(means, tie_mm)
    k = wins.sum(axis=0)
    shares = np.where(wins, 1.0 / np.maximum(k, 1), 0.0)
    return shares, common


def _stats(values: np.ndarray) -> dict:
    """min, max, mean, median, std (ddof 1), p95 of the finite ``values`` (NaN when none)."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return {k: np.nan for k in ("min", "max", "mean", "median", "std", "p95")}
    return {"min": float(v.min()), "max": float(v.max()), "mean": float(v.mean()),
            "median": float(np.median(v)),
            "std": float(np.std(v, ddof=1)) if v.size > 1 else np.nan,
            "p95": float(np.percentile(v, 95))}


def summary_rows(means: dict[str, np.ndarray], times_us: dict[str, float],
                 tie_mm: float = 1e-9) -> list[dict]:
    """Rows of ``summary.csv`` (thesis Table 3.3 with win counts and fair statistics).

    ``min_mm``, ``max_mm``, ``mean_mm``, ``median_mm``, ``std_mm`` (sample, ddof 1), ``p95_mm``
    are over the postures where that curve exists (``n_postures``). The ``*_common_mm`` columns
    are over the ``n_common`` postures where every compared curve exists, the set the best
    counts use. ``best_count``: a posture where k curves tie (within ``tie_mm``) gives each 1/k,
    so ``best_count`` sums to ``n_common`` and ``best_pct`` to 100 over the compared curves.
    """
    shares, common = win_shares(means, tie_mm)
    n_common = int(common.sum())
    rows = []
    for i, name in enumerate(means):
        m = np.asarray(means[name], dtype=float)
        own, com = _stats(m), _stats(np.where(common, m, np.nan))
        best = float(shares[i].sum())
        rows.append({
            "curve": name,
            "n_postures": int(np.isfinite(m).sum()),
            "min_mm": own["min"], "max_mm": own["max"], "mean_mm": own["mean"],
            "best_count": best,
            "best_pct": 100.0 * best / n_common if n_common else np.nan,
            "time_per_posture_us": float(times_us.get(name, np.nan)),
            "n_no_solution": int(np.sum(~np.isfinite(m))),
            "n_common": n_common,
            "mean_common_mm": com["mean"],
            "median_mm": own["median"], "std_mm": own["std"], "p95_mm": own["p95"],
            "min_common_mm": com["min"], "max_common_mm": com["max"],
            "median_common_mm": com["median"], "std_common_mm": com["std"],
            "p95_common_mm": com["p95"],
        })
    return rows


def identical_curves(means: dict[str, np.ndarray], tol_mm: float = 1e-9) -> list[set[str]]:
    """Groups of curves that are numerically the same curve on this data.

    Two curves are identical when they exist in the same postures and their per-posture mean
    distances agree within ``tol_mm`` in every one of them (hermite and bezier are the same
    cubic). Decided from the numbers, never from the names.
    """
    names = list(means)
    groups: list[set[str]] = []
    for nm in names:
        a = np.asarray(means[nm], dtype=float)
        for g in groups:
            b = np.asarray(means[next(iter(g))], dtype=float)
            fa, fb = np.isfinite(a), np.isfinite(b)
            if fa.any() and np.array_equal(fa, fb) and np.all(np.abs(a[fa] - b[fa]) <= tol_mm):
                g.add(nm)
                break
        else:
            groups.append({nm})
    return groups


PAIRED_COLUMNS = ["curve_a", "curve_b", "n", "mean_diff_mm", "median_diff_mm", "wins_a",
                  "wins_b", "ties", "wilcoxon_p"]


def paired_rows(means: dict[str, np.ndarray], tie_mm: float = 1e-9) -> list[dict]:
    """Rows of ``paired.csv``: every pair of curves on the postures where both exist.

    ``mean_diff_mm``/``median_diff_mm`` are of ``a - b`` (negative: ``a`` is closer);
    ``wins_a``/``wins_b`` count postures where one is closer by more than ``tie_mm``, ``ties`` the
    others. ``wilcoxon_p`` is the two-sided Wilcoxon signed-rank p-value
    (:func:`scipy.stats.wilcoxon`) of the per-posture differences, ties left out (Wilcoxon's own
    treatment of zero differences); it is 1 when every difference is a tie (identical curves,
    e.g. hermite and bezier) and NaN when the pair has no common posture.
    """
    names = list(means)
    rows = []
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            ma, mb = np.asarray(means[a], dtype=float), np.asarray(means[b], dtype=float)
            both = np.isfinite(ma) & np.isfinite(mb)
            d = ma[both] - mb[both]
            tie = np.abs(d) <= tie_mm
            nz = d[~tie]
            if d.size == 0:
                p = np.nan
            elif nz.size == 0:
                p = 1.0
            else:
                p = float(stats.wilcoxon(nz, alternative="two-sided").pvalue)
            rows.append({
                "curve_a": a, "curve_b": b, "n": int(d.size),
                "mean_diff_mm": float(d.mean()) if d.size else np.nan,
                "median_diff_mm": float(np.median(d)) if d.size else np.nan,
                "wins_a": int(np.sum(nz < 0)), "wins_b": int(np.sum(nz > 0)),
                "ties": int(tie.sum()), "wilcoxon_p": p,
            })
    return rows


# ---------------------------------------------------------------------------------------------
# Ground truth (a dense true backbone per frame)
# ---------------------------------------------------------------------------------------------
def truth_distances(curve, truth_points: np.ndarray) -> np.ndarray:
    """Distance (mm) from each true backbone sample to the closest point of the frame's curve.

    ``truth_points`` (n_frames, k, 3), NaN rows for padding or frames without truth. NaN where the
    sample is missing or the curve has no solution. Same rule as :func:`level_distances`.
    """
    return level_distances(curve, truth_points)


def truth_frame_errors(dist: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per frame: mean and max over the true samples of their distance to the curve (NaN if none)."""
    d = np.asarray(dist, dtype=float)
    have = np.isfinite(d).any(axis=1)
    mean = posture_means(d)
    mx = np.full(d.shape[0], np.nan)
    if have.any():
        mx[have] = np.nanmax(d[have], axis=1)
    return mean, mx
