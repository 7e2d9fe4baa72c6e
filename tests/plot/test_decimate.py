"""The min/max envelope that long per-posture lines are drawn from (issue 16)."""

from __future__ import annotations

import numpy as np

from phshape.plot.compare import minmax_decimate


def test_envelope_keeps_every_bins_range_and_the_gaps():
    rng = np.random.default_rng(5)
    y = rng.random(100_003)
    y[40_000:40_500] = np.nan
    y[70_001] = 25.0
    k = minmax_decimate(y, bins=1000)
    assert k.size <= 3 * 1001 and np.all(np.diff(k) > 0)
    w = -(-y.size // 1000)
    for b in range(0, y.size, w):          # every bin: the kept points span its full range
        seg, kept = y[b:b + w], y[k[(k >= b) & (k < b + w)]]
        if np.isfinite(seg).any():
            assert np.nanmin(kept) == np.nanmin(seg) and np.nanmax(kept) == np.nanmax(seg)
        if np.isnan(seg).any():
            assert np.isnan(kept).any()     # the line breaks where the full line breaks
    assert 70_001 in k


def test_short_series_keeps_what_it_has():
    y = np.array([1.0, np.nan, 3.0])
    assert minmax_decimate(y, bins=10).tolist() == [0, 1, 2]
