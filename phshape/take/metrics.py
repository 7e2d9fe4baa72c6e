"""Marker-distance errors and their summaries (thesis Tables 3.3 and 3.5).

Distances are from each tracked level point to the closest point of the frame's curve (not the
nearest sample). Shapes: level points ``(n_frames, n_levels, 3)`` with NaN rows for levels missing
in a frame; distances ``(n_frames, n_levels)``; per-posture means ``(n_frames,)``.
"""

from __future__ import annotations

import numpy as np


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


def summary_rows(means: dict[str, np.ndarray], times_us: dict[str, float],
                 tie_mm: float = 1e-9) -> list[dict]:
    """Rows of ``summary.csv``: Table 3.3 (min/max/mean of per-posture means) with win counts.

    ``best_pct`` is relative to the postures where every compared curve exists.
    """
    wins, common = best_curves(means, tie_mm)
    n_common = int(common.sum())
    rows = []
    for i, name in enumerate(means):
        m = np.asarray(means[name], dtype=float)
        fin = m[np.isfinite(m)]
        rows.append({
            "curve": name,
            "n_postures": int(fin.size),
            "min_mm": float(fin.min()) if fin.size else np.nan,
            "max_mm": float(fin.max()) if fin.size else np.nan,
            "mean_mm": float(fin.mean()) if fin.size else np.nan,
            "best_count": int(wins[i].sum()),
            "best_pct": 100.0 * wins[i].sum() / n_common if n_common else np.nan,
            "time_per_posture_us": float(times_us.get(name, np.nan)),
            "n_no_solution": int(np.sum(~np.isfinite(m))),
        })
    return rows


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
