"""Whole-take numbers of a take processed in chunks, in bounded memory (issue 16).

A streamed command keeps no per-frame array in memory. What it needs of every frame afterwards
(each curve's level distances and status, the tips, ...) goes to a :class:`FrameStore`: raw
per-frame columns in a scratch folder of the run's own temporary folder (removed before the run
is published), read back in blocks. The whole-take statistics are then made from those blocks:

* :class:`Moments`: count, mean, sum of squared deviations (combined block by block, Chan et
  al.), min and max. One block gives numpy's own numbers (``mean``, ``std(ddof=1)``).
* :func:`median_p95`, :func:`median`: exact order statistics. Up to :data:`WINDOW` values they
  are gathered and given to ``np.median`` / ``np.percentile``; above, each order statistic is
  found by radix selection on the value's bit pattern (16 bits a pass, at most 5 passes over the
  blocks) and combined with numpy's interpolation rule.
* :func:`wilcoxon_p`: the two-sided Wilcoxon signed-rank p-value: ``scipy.stats.wilcoxon`` on
  up to :data:`WINDOW` values; above, its normal approximation from exact rank sums, the values'
  magnitudes visited in sorted windows of at most :data:`WINDOW` values.

A *source* is a callable returning a fresh iterator over the blocks of one series (1-d float
arrays, finite values only), so a statistic may read it several times.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy import stats

#: Values of a series held at once by the order statistics and the Wilcoxon ranks (1 MB).
WINDOW = 1 << 17
#: Frames per block when a store is read back.
READ_FRAMES = 65_536

Source = Callable[[], Iterator[np.ndarray]]


@dataclass(frozen=True)
class Column:
    """One per-frame column of a frame store: its name, dtype and per-frame shape."""

    name: str
    dtype: str                  # numpy dtype string ("<f8", "|b1", "<i2", "<i8")
    shape: tuple = ()           # per-frame shape: () a scalar, (3,) a point, (m,) per level
    doc: str = ""


F8, B1, I2, I8 = np.dtype(float).str, np.dtype(bool).str, np.dtype(np.int16).str, \
    np.dtype(np.int64).str


@dataclass(frozen=True)
class FrameSchema:
    """The per-frame columns of a take's frame store (compare-curves, reconstruct), by name.

    Every take: ``frame``, ``valid`` (the frame has a pose), ``time_file`` (the file's time),
    ``tip`` (3,), ``reach`` (base-to-tip distance, NaN without a pose), ``level_missing``
    (m,); per curve (:meth:`distance`, :meth:`status`) its level distances (m,) and its status
    code (into the use case's status words, :func:`status_codes`); with a truth ``has_truth``,
    ``truth_base_mm`` / ``truth_tip_mm`` (the truth's frame check distances) and per curve
    :meth:`truth_mean` / :meth:`truth_max`. ``extra``: a use case's own columns.
    """

    curves: tuple = ()
    n_levels: int = 0
    truth: bool = False
    extra: tuple = ()           # Column

    FRAME = "frame"
    VALID = "valid"
    TIME_FILE = "time_file"
    TIP = "tip"
    REACH = "reach"
    LEVEL_MISSING = "level_missing"
    HAS_TRUTH = "has_truth"
    TRUTH_BASE = "truth_base_mm"
    TRUTH_TIP = "truth_tip_mm"

    def _curve(self, curve) -> str:
        name = self.curves[curve] if isinstance(curve, int) else curve
        if name not in self.curves:
            raise KeyError(f"{name!r} is not a curve of this store: {self.curves}")
        return name

    def distance(self, curve) -> str:
        """The column of a curve's (name or index) level distances, mm, (m,) per frame."""
        return f"distance_mm:{self._curve(curve)}"

    def status(self, curve) -> str:
        """The column of a curve's status codes (int16)."""
        return f"status:{self._curve(curve)}"

    def truth_mean(self, curve) -> str:
        return f"truth_mean_mm:{self._curve(curve)}"

    def truth_max(self, curve) -> str:
        return f"truth_max_mm:{self._curve(curve)}"

    @property
    def columns(self) -> tuple:
        m = (int(self.n_levels),)
        cols = [Column(self.FRAME, I8), Column(self.VALID, B1), Column(self.TIME_FILE, F8),
                Column(self.TIP, F8, (3,)), Column(self.REACH, F8),
                Column(self.LEVEL_MISSING, B1, m)]
        for c in self.curves:
            cols += [Column(self.distance(c), F8, m), Column(self.status(c), I2)]
        if self.truth:
            cols += [Column(self.HAS_TRUTH, B1), Column(self.TRUTH_BASE, F8),
                     Column(self.TRUTH_TIP, F8)]
            for c in self.curves:
                cols += [Column(self.truth_mean(c), F8), Column(self.truth_max(c), F8)]
        return tuple(cols) + tuple(self.extra)

    def check(self, block: dict) -> dict:
        """The block's arrays in the schema's order and dtypes; ValueError naming the column
        that is missing, unknown, of another shape or not safely cast to its dtype."""
        cols = self.columns
        want = {c.name for c in cols}
        for name in block:
            if name not in want:
                raise ValueError(f"column {name!r} is not in the store's schema")
        out = {}
        for c in cols:
            if c.name not in block:
                raise ValueError(f"column {c.name!r} of the schema is missing from the block")
            arr = np.asarray(block[c.name])
            if tuple(arr.shape[1:]) != tuple(c.shape):
                raise ValueError(f"column {c.name!r}: per-frame shape {arr.shape[1:]}, schema "
                                 f"{tuple(c.shape)}")
            if not np.can_cast(arr.dtype, np.dtype(c.dtype), "safe"):
                raise ValueError(f"column {c.name!r}: {arr.dtype} is not {np.dtype(c.dtype)}")
            out[c.name] = arr.astype(c.dtype, copy=False)
        return out

    def to_json(self) -> dict:
        return {"curves": list(self.curves), "n_levels": int(self.n_levels),
                "truth": bool(self.truth),
                "extra": [[c.name, c.dtype, list(c.shape), c.doc] for c in self.extra]}

    @classmethod
    def from_json(cls, d: dict) -> FrameSchema:
        return cls(tuple(d["curves"]), int(d["n_levels"]), bool(d["truth"]),
                   tuple(Column(n, t, tuple(s), doc) for n, t, s, doc in d["extra"]))


class FrameStore:
    """Per-frame columns appended block by block to raw files in ``folder``, read back in blocks.

    With a :class:`FrameSchema`, every block must hold exactly its columns (dtypes and shapes
    checked); without one, the columns are fixed by the first :meth:`append` (name -> dtype and
    trailing shape). Numeric and bool only. :meth:`seal` closes the files and writes an index
    (with the schema), so another process can :meth:`open` the store.
    """

    def __init__(self, folder: Path | None, schema: FrameSchema | None = None) -> None:
        """``folder`` None: the columns are kept in memory (the Python API: no file written)."""
        self.folder = None if folder is None else Path(folder)
        if self.folder is not None:
            self.folder.mkdir(parents=True, exist_ok=True)
        self._mem: dict[str, list | np.ndarray] | None = {} if folder is None else None
        self.schema = schema
        self.n = 0
        self._cols: dict[str, tuple[np.dtype, tuple]] = {}
        self._files: dict = {}

    def _path(self, name: str) -> Path:
        return self.folder / f"{list(self._cols).index(name)}.bin"

    def append(self, columns: dict[str, np.ndarray]) -> None:
        if self.schema is not None:
            columns = self.schema.check(columns)
        if len({np.shape(a)[0] for a in columns.values()}) > 1:
            raise ValueError("columns of one block differ in length")
        k = None
        for name, arr in columns.items():
            arr = np.ascontiguousarray(arr)
            if name not in self._cols:
                if self.n:
                    raise ValueError(f"column {name!r} added after the first block")
                self._cols[name] = (arr.dtype, tuple(arr.shape[1:]))
                if self._mem is not None:
                    self._mem[name] = []
                else:
                    self._files[name] = open(self._path(name), "wb")  # noqa: SIM115
            dtype, shape = self._cols[name]
            if arr.dtype != dtype or tuple(arr.shape[1:]) != shape:
                raise ValueError(f"column {name!r}: {arr.dtype}{arr.shape[1:]}, was "
                                 f"{dtype}{shape}")
            k = arr.shape[0]
            if self._mem is not None:
                self._mem[name].append(arr.copy())
            else:
                arr.tofile(self._files[name])
        self.n += k or 0

    def close(self) -> None:
        """Close the files (a store given up; :meth:`seal` for one read back)."""
        for fh in self._files.values():
            fh.close()
        self._files = {}

    def seal(self) -> FrameStore:
        self.close()
        if self._mem is not None:
            self._mem = {k: v if isinstance(v, np.ndarray) else
                         np.concatenate(v) if v else np.zeros((0,) + self._cols[k][1],
                                                              self._cols[k][0])
                         for k, v in self._mem.items()}
            return self
        index = {"n": self.n, "columns": [[k, v[0].str, list(v[1])] for k, v in self._cols.items()],
                 "schema": None if self.schema is None else self.schema.to_json()}
        (self.folder / "index.json").write_text(json.dumps(index))
        return self

    @classmethod
    def open(cls, folder: Path) -> FrameStore:
        index = json.loads((Path(folder) / "index.json").read_text())
        schema = index.get("schema")
        store = cls(folder, None if schema is None else FrameSchema.from_json(schema))
        store.n = int(index["n"])
        store._cols = {k: (np.dtype(d), tuple(s)) for k, d, s in index["columns"]}
        return store

    @property
    def names(self) -> list[str]:
        return list(self._cols)

    def read(self, name: str, lo: int, hi: int) -> np.ndarray:
        """Rows ``lo:hi`` of a column (the store must be sealed)."""
        dtype, shape = self._cols[name]
        if self._mem is not None:
            view = self._mem[name][lo:min(hi, self.n)]
            view.flags.writeable = False
            return view
        per = int(np.prod(shape)) if shape else 1
        hi = min(hi, self.n)
        k = max(hi - lo, 0)
        a = np.fromfile(self._path(name), dtype=dtype, count=k * per,
                        offset=lo * per * dtype.itemsize)
        return a.reshape((k,) + shape)

    def read_rows(self, name: str, rows: np.ndarray) -> np.ndarray:
        """A column at the sorted row numbers ``rows`` (block by block)."""
        rows = np.asarray(rows, dtype=np.int64)
        dtype, shape = self._cols[name]
        out = np.empty((rows.size,) + shape, dtype=dtype)
        for lo in range(0, self.n, READ_FRAMES):
            sel = (rows >= lo) & (rows < lo + READ_FRAMES)
            if sel.any():
                out[sel] = self.read(name, lo, lo + READ_FRAMES)[rows[sel] - lo]
        return out

    def blocks(self, names: list[str], size: int = READ_FRAMES) -> Iterator[tuple[int, dict]]:
        """``(first row, {name: rows})`` for consecutive blocks of ``size`` rows."""
        for lo in range(0, self.n, size):
            yield lo, {nm: self.read(nm, lo, lo + size) for nm in names}


def status_codes(status: np.ndarray, words: list[str]) -> np.ndarray:
    """Per-frame status words as int16 codes into ``words`` (new words are appended to it), so a
    frame store keeps two bytes per frame instead of a text column."""
    uniq, inv = np.unique(np.asarray(status, dtype=str), return_inverse=True)
    for w in uniq:
        if str(w) not in words:
            words.append(str(w))
    lut = np.array([words.index(str(w)) for w in uniq], dtype=np.int16)
    return lut[inv.reshape(-1)]


# ---------------------------------------------------------------------------------------------
# Moments
# ---------------------------------------------------------------------------------------------
@dataclass
class Moments:
    """Count, mean, sum of squared deviations, min and max of the values added so far."""

    n: int = 0
    mean: float = 0.0
    m2: float = 0.0
    min: float = math.inf
    max: float = -math.inf

    def add(self, v: np.ndarray) -> None:
        """Add finite values (a block)."""
        v = np.asarray(v, dtype=float)
        k = int(v.size)
        if k == 0:
            return
        mb = float(v.mean())
        dev = v - mb
        m2b = float(np.sum(dev * dev))
        self.min, self.max = min(self.min, float(v.min())), max(self.max, float(v.max()))
        if self.n == 0:
            self.n, self.mean, self.m2 = k, mb, m2b
            return
        n = self.n + k
        delta = mb - self.mean
        self.mean += delta * k / n
        self.m2 += m2b + delta * delta * self.n * k / n
        self.n = n

    def stats(self) -> dict:
        """``min, max, mean, std`` (sample, ddof 1) as ``take.metrics`` names them; NaN if none."""
        if self.n == 0:
            return {k: np.nan for k in ("min", "max", "mean", "std")}
        return {"min": self.min, "max": self.max, "mean": self.mean,
                "std": math.sqrt(self.m2 / (self.n - 1)) if self.n > 1 else np.nan}


# ---------------------------------------------------------------------------------------------
# Exact order statistics
# ---------------------------------------------------------------------------------------------
_SIGN = np.uint64(1 << 63)


def _keys(v: np.ndarray) -> np.ndarray:
    """uint64 keys ordered like the float64 values (IEEE bits, negatives flipped)."""
    b = np.ascontiguousarray(v, dtype=np.float64).view(np.uint64)
    return np.where(b >= _SIGN, ~b, b | _SIGN)


def _value(key: int) -> float:
    k = np.uint64(key)
    b = k & ~_SIGN if k >= _SIGN else ~k
    return float(np.array([b], dtype=np.uint64).view(np.float64)[0])


def _gather(source: Source) -> np.ndarray:
    parts = [np.asarray(b, dtype=float) for b in source()]
    return np.concatenate(parts) if parts else np.zeros(0)


def select(source: Source, ranks: list[int]) -> list[float]:
    """The values of the 0-based ``ranks`` in the sorted series (radix selection on the bits:
    each pass narrows every rank's candidates by 16 bits, until at most WINDOW are left)."""
    todo = {r: [0, 0, 0] for r in ranks}      # rank -> [prefix, known bits, values below]
    out: dict[int, float] = {}
    while True:
        active = [r for r, st in todo.items() if r not in out]
        if not active:
            break
        hists = {r: np.zeros(1 << 16, dtype=np.int64) for r in active}
        for b in source():
            k = _keys(b)
            for r in active:
                prefix, known, _ = todo[r]
                kk = k[(k >> np.uint64(64 - known)) == np.uint64(prefix)] if known else k
                hists[r] += np.bincount(((kk >> np.uint64(64 - known - 16))
                                         & np.uint64(0xFFFF)).astype(np.intp), minlength=1 << 16)
        small = []
        for r in active:
            st, hist = todo[r], hists[r]
            cum = np.cumsum(hist)
            j = int(np.searchsorted(cum, r - st[2], side="right"))
            st[2] += int(cum[j - 1]) if j else 0
            st[0], st[1] = (st[0] << 16) | j, st[1] + 16
            if st[1] == 64:
                out[r] = _value(st[0])
            elif hist[j] <= WINDOW:
                small.append(r)
        if small:
            got = {r: [] for r in small}
            for b in source():
                b = np.asarray(b, dtype=float)
                k = _keys(b)
                for r in small:
                    prefix, known, _ = todo[r]
                    got[r].append(b[(k >> np.uint64(64 - known)) == np.uint64(prefix)])
            for r in small:
                out[r] = float(np.sort(np.concatenate(got[r]))[r - todo[r][2]])
    return [out[r] for r in ranks]


def _lerp(a: float, b: float, t: float) -> float:
    """numpy's linear interpolation between order statistics (``np.percentile``'s rule)."""
    diff = np.float64(b) - np.float64(a)
    if t >= 0.5:
        return float(np.float64(b) - diff * (1 - t))
    return float(np.float64(a) + diff * t)


def median_p95(source: Source, n: int) -> tuple[float, float]:
    """``(np.median, np.percentile(..., 95))`` of the ``n`` values of ``source``; NaN if none."""
    if n == 0:
        return np.nan, np.nan
    if n <= WINDOW:
        v = _gather(source)
        return float(np.median(v)), float(np.percentile(v, 95))
    lo, hi, t = _percentile_ranks(n, 95.0)
    a, b, c, d = select(source, [(n - 1) // 2, n // 2, lo, hi])
    return _median(a, b, n), _lerp(c, d, t)


def median(source: Source, n: int) -> float:
    """``np.median`` of the ``n`` values of ``source`` (NaN if none)."""
    if n == 0:
        return np.nan
    if n <= WINDOW:
        return float(np.median(_gather(source)))
    return _median(*select(source, [(n - 1) // 2, n // 2]), n)


def _median(a: float, b: float, n: int) -> float:
    return a if n % 2 else float(np.mean(np.array([a, b])))


def _percentile_ranks(n: int, q: float) -> tuple[int, int, float]:
    qq = np.true_divide(q, 100)
    virtual = (n - 1) * qq                                  # numpy's "linear" method
    lo = int(np.floor(virtual))
    return min(max(lo, 0), n - 1), min(max(lo + 1, 0), n - 1), float(virtual - lo)


# ---------------------------------------------------------------------------------------------
# Wilcoxon signed-rank test
# ---------------------------------------------------------------------------------------------
def _sorted_windows(source: Source, prefix: int = 0, known: int = 0
                    ) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """``(sorted |d|, d > 0 in that order)`` in windows of <= WINDOW values, ascending |d|.

    Only values whose |d| key has the top ``known`` bits ``prefix``; a window never splits
    equal values (a key repeated more than WINDOW times is one window of a single value).
    """
    shift = 64 - known - 16
    hist = np.zeros(1 << 16, dtype=np.int64)
    for b in source():
        k = _keys(np.abs(b))
        if known:
            k = k[(k >> np.uint64(64 - known)) == np.uint64(prefix)]
        hist += np.bincount(((k >> np.uint64(shift)) & np.uint64(0xFFFF)).astype(np.intp),
                            minlength=1 << 16)

    def digits(k: np.ndarray) -> np.ndarray:
        return ((k >> np.uint64(shift)) & np.uint64(0xFFFF)).astype(np.intp)

    def collect(j0: int, j1: int):
        got_a, got_s = [], []
        for b in source():
            a = np.abs(b)
            k = _keys(a)
            dg = digits(k)
            sel = (dg >= j0) & (dg <= j1)
            if known:
                sel &= (k >> np.uint64(64 - known)) == np.uint64(prefix)
            got_a.append(a[sel])
            got_s.append(b[sel] > 0)
        a, s = np.concatenate(got_a), np.concatenate(got_s)
        o = np.argsort(a, kind="stable")
        return a[o], s[o]

    j0, total, prev = None, 0, -1
    for j in np.flatnonzero(hist):
        j = int(j)
        c = int(hist[j])
        if c > WINDOW:
            if j0 is not None:
                yield collect(j0, prev)
                j0, total = None, 0
            if known + 16 == 64:
                yield collect(j, j)
            else:
                yield from _sorted_windows(source, (prefix << 16) | j, known + 16)
            continue
        if j0 is not None and total + c > WINDOW:
            yield collect(j0, prev)
            j0, total = None, 0
        if j0 is None:
            j0 = j
        total += c
        prev = j
    if j0 is not None:
        yield collect(j0, prev)


def wilcoxon_p(source: Source, n: int) -> float:
    """Two-sided ``scipy.stats.wilcoxon`` p-value of the ``n`` nonzero differences of ``source``.

    Up to :data:`WINDOW` values scipy itself; above, its asymptotic rule (``method="auto"``
    takes it above 50 values, no continuity correction) from exact rank sums with average ranks
    for ties and scipy's tie correction.
    """
    if n == 0:
        return np.nan
    if n <= WINDOW:
        return float(stats.wilcoxon(_gather(source), alternative="two-sided").pvalue)
    r_plus, ties, offset = 0.0, 0.0, 0
    for a, pos in _sorted_windows(source):
        _, start, counts = np.unique(a, return_index=True, return_counts=True)
        # average rank of a run of equal values: offset + start + (count + 1) / 2
        ranks = np.repeat(offset + start + (counts + 1) / 2.0, counts)
        r_plus += float(np.sum(ranks[pos]))
        ties += float(np.sum(counts.astype(float) ** 3 - counts))
        offset += a.size
    cnt = float(n)
    mn = cnt * (cnt + 1.0) * 0.25
    se = math.sqrt((cnt * (cnt + 1.0) * (2.0 * cnt + 1.0) - ties / 2) / 24)
    z = (r_plus - mn) / se
    return float(min(2 * stats.norm.sf(abs(z)), 1.0))
