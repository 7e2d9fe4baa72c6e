"""Latency statistics in constant memory, and the counters of a live run."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

#: Latency histogram: log-spaced bins from 100 ns to 100 s, 0.5 % wide (a quantile is read to
#: the bin's geometric centre: within 0.25 % of the exact order statistic).
_LO, _HI, _BINS = 1e-7, 1e2, 4160
_EDGES = np.geomspace(_LO, _HI, _BINS + 1)


@dataclass
class LatencyStats:
    """Running count, max and quantiles of latencies (s) without keeping them."""

    counts: np.ndarray = field(default_factory=lambda: np.zeros(_BINS + 2, np.int64))
    n: int = 0
    max: float = float("nan")
    total: float = 0.0

    def add(self, values) -> None:
        v = np.asarray(values, float).ravel()
        v = v[np.isfinite(v)]
        if not v.size:
            return
        idx = np.searchsorted(_EDGES, np.clip(v, 0.0, None), side="right")
        np.add.at(self.counts, idx, 1)
        self.n += int(v.size)
        self.total += float(v.sum())
        m = float(v.max())
        self.max = m if not np.isfinite(self.max) else max(self.max, m)

    def quantile(self, q: float) -> float:
        """The ``q``-quantile (0..1) to the histogram's resolution; NaN when empty."""
        if self.n == 0:
            return float("nan")
        rank = int(np.ceil(q * self.n))
        i = int(np.searchsorted(np.cumsum(self.counts), max(rank, 1)))
        if i == 0:
            return _LO
        if i > _BINS:
            return self.max
        return float(min(np.sqrt(_EDGES[i - 1] * _EDGES[i]), self.max))

    def summary_ms(self) -> dict:
        """``{"n", "p50_ms", "p99_ms", "max_ms", "mean_ms"}``."""
        def ms(x):
            return None if not np.isfinite(x) else round(1e3 * x, 4)
        return {"n": self.n, "p50_ms": ms(self.quantile(0.50)), "p99_ms": ms(self.quantile(0.99)),
                "max_ms": ms(self.max), "mean_ms": ms(self.total / self.n) if self.n else None}


@dataclass
class Counters:
    """What a live run counted: frames in (received), out (published), dropped (stale or
    overwritten before their turn), malformed packets, per-status frames, reconnections."""

    frames_in: int = 0
    frames_out: int = 0
    dropped_stale: int = 0
    dropped_overflow: int = 0
    malformed: int = 0
    reconnects: int = 0
    model_changes: int = 0
    status: dict = field(default_factory=dict)

    @property
    def dropped(self) -> int:
        return self.dropped_stale + self.dropped_overflow

    def as_dict(self) -> dict:
        return {"frames_in": self.frames_in, "frames_out": self.frames_out,
                "dropped": self.dropped, "dropped_stale": self.dropped_stale,
                "dropped_overflow": self.dropped_overflow, "malformed_packets": self.malformed,
                "reconnects": self.reconnects, "model_changes": self.model_changes,
                "status": dict(sorted(self.status.items()))}
