"""compare-curves statistics (issue 12 item 7): tie splitting, identity, paired tests, truth."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from phshape.curves import get_family
from phshape.pipeline.measures import headline, summary_table
from phshape.take.metrics import (
    identical_curves,
    paired_rows,
    summary_rows,
    truth_distances,
    truth_frame_errors,
)


def _means():
    rng = np.random.default_rng(3)
    cubic = rng.uniform(1.0, 3.0, 40)
    return {
        "a": cubic.copy(),                      # identical twins (like hermite / bezier)
        "twin": cubic.copy(),
        "b": cubic - 0.4 * (np.arange(40) % 2),  # better in every second posture, tie otherwise
        "c": np.where(np.arange(40) < 30, cubic + 5.0, np.nan),  # worse, 10 postures missing
    }


def test_ties_split_so_best_pct_sums_to_100():
    rows = summary_rows(_means(), {})
    by = {r["curve"]: r for r in rows}
    n_common = rows[0]["n_common"]
    assert n_common == 30
    assert sum(r["best_pct"] for r in rows) == pytest.approx(100.0)
    assert sum(r["best_count"] for r in rows) == pytest.approx(n_common)
    # 15 common postures where b is alone best; 15 where a, twin and b tie (1/3 each)
    assert by["b"]["best_count"] == pytest.approx(15 + 15 / 3)
    assert by["a"]["best_count"] == pytest.approx(5.0) == by["twin"]["best_count"]
    assert by["c"]["best_count"] == 0


def test_common_and_own_statistics_are_over_the_stated_posture_sets():
    m = _means()
    by = {r["curve"]: r for r in summary_rows(m, {})}
    c = m["c"][np.isfinite(m["c"])]
    assert by["c"]["n_postures"] == 30 and by["c"]["n_no_solution"] == 10
    assert by["c"]["mean_mm"] == pytest.approx(c.mean())
    a_common = m["a"][:30]
    assert by["a"]["mean_common_mm"] == pytest.approx(a_common.mean())
    assert by["a"]["mean_mm"] == pytest.approx(m["a"].mean())
    assert by["a"]["median_mm"] == pytest.approx(np.median(m["a"]))
    assert by["a"]["std_mm"] == pytest.approx(np.std(m["a"], ddof=1))
    assert by["a"]["p95_mm"] == pytest.approx(np.percentile(m["a"], 95))


def test_identity_is_decided_from_the_numbers_not_the_names():
    m = _means()
    groups = identical_curves(m)
    assert {"a", "twin"} in groups and {"b"} in groups and {"c"} in groups
    # renamed so the names say nothing: still found
    renamed = {"hermite": m["b"], "x": m["a"], "y": m["twin"]}
    assert {"x", "y"} in identical_curves(renamed)
    # "hermite" and "bezier" that differ numerically are NOT identical
    assert {"hermite"} in identical_curves({"hermite": m["a"], "bezier": m["a"] + 1e-3})


def test_headline_compares_the_winner_with_a_different_curve():
    m = {"hermite": np.array([1.0, 1.0, 2.0, 2.0]), "bezier": np.array([1.0, 1.0, 2.0, 2.0]),
         "quintic-ph": np.array([1.5, 1.5, 1.5, 1.5]), "arc": np.array([3.0, 3.0, 3.0, 3.0])}
    rows = summary_table(m, {})
    h = headline(rows, m)
    # hermite = bezier win 2 postures together; quintic-ph wins 2: tie on wins, lower mean first
    assert "for bezier" not in h and "for hermite" not in h
    assert "hermite = bezier" in h or "quintic-ph is closest" in h
    m2 = {"hermite": np.array([1.0, 1.0, 1.0]), "bezier": np.array([1.0, 1.0, 1.0]),
          "quintic-ph": np.array([2.0, 2.0, 2.0])}
    h2 = headline(summary_table(m2, {}), m2)
    assert h2.startswith("hermite = bezier (identical curves on this take) is closest in 3 of 3")
    assert "vs 2.00 mm for quintic-ph" in h2


def test_paired_rows_counts_and_an_analytic_wilcoxon_p():
    a = np.array([1.0, 2.0, 3.0, 4.0, 5.0, 6.0])
    b = a + np.array([0.1, 0.2, 0.3, 0.4, 0.5, 0.0])   # a closer in 5, one tie
    row = paired_rows({"a": a, "b": b})[0]
    assert (row["n"], row["wins_a"], row["wins_b"], row["ties"]) == (6, 5, 0, 1)
    assert row["mean_diff_mm"] == pytest.approx(-1.5 / 6)
    assert row["median_diff_mm"] == pytest.approx(-0.25)
    # exact signed-rank test, 5 non-zero differences all of one sign: p = 2 / 2^5
    assert row["wilcoxon_p"] == pytest.approx(2 / 32)


def test_identical_curves_give_p_1_without_a_warning():
    a = np.linspace(1, 3, 50)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        row = paired_rows({"hermite": a, "bezier": a.copy()})[0]
        none = paired_rows({"x": np.full(3, np.nan), "y": np.ones(3)})[0]
    assert row["wilcoxon_p"] == 1.0 and row["ties"] == 50
    assert none["n"] == 0 and np.isnan(none["wilcoxon_p"])


def _dense_distance(points_on_curve: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Brute force: distance of each q to a dense polyline (point-to-segment), no Newton."""
    a, b = points_on_curve[:-1], points_on_curve[1:]
    ab = b - a
    t = np.clip(np.einsum("qsk,sk->qs", q[:, None, :] - a[None], ab) / np.sum(ab * ab, axis=1), 0, 1)
    foot = a[None] + t[..., None] * ab[None]
    return np.min(np.linalg.norm(q[:, None, :] - foot, axis=2), axis=1)


@pytest.mark.parametrize("family", ["quintic-ph", "hermite", "arc"])
def test_truth_distances_agree_with_dense_sampling(family):
    rng = np.random.default_rng(7)
    n = 4
    base = np.zeros((n, 3))
    bt = np.tile([0.0, 0.0, 1.0], (n, 1))
    tip = np.column_stack([rng.uniform(-80, 80, n), rng.uniform(-80, 80, n), rng.uniform(180, 250, n)])
    tt = tip / np.linalg.norm(tip, axis=1, keepdims=True) + rng.normal(0, 0.3, (n, 3))
    tt /= np.linalg.norm(tt, axis=1, keepdims=True)
    chord = np.linalg.norm(tip, axis=1, keepdims=True)
    curve = get_family(family).from_hermite(base, bt * chord, tip, tt * chord)
    ok = np.asarray(curve.status) == "ok"
    assert ok.all()
    # "true" samples: points near the curve, plus some beyond the ends (closest = an end point)
    h = np.linspace(-0.05, 1.05, 60)
    on = np.asarray(curve.evaluate(np.clip(h, 0, 1)))
    truth = on + rng.normal(0, 3.0, on.shape)
    truth[:, 5] = np.nan  # padding / missing sample
    d = truth_distances(curve, truth)
    dense = np.asarray(curve.evaluate(np.linspace(0, 1, 20001)))
    for f in range(n):
        good = np.all(np.isfinite(truth[f]), axis=1)
        ref = _dense_distance(dense[f], truth[f][good])
        np.testing.assert_allclose(d[f][good], ref, atol=2e-4)
    assert np.isnan(d[:, 5]).all()
    mean, mx = truth_frame_errors(d)
    np.testing.assert_allclose(mean, np.nanmean(d, axis=1))
    np.testing.assert_allclose(mx, np.nanmax(d, axis=1))
