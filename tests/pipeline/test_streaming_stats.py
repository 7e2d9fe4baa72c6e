"""Whole-take statistics in bounded memory (phshape.pipeline.streaming), against numpy / scipy
on the whole array (an independent oracle: they sort the values in memory)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from phshape.pipeline import measures
from phshape.pipeline import streaming as st
from phshape.pipeline.measures import frame_chunks, recut
from phshape.take.poses import Poses


def _source(v: np.ndarray, block: int = 37):
    return lambda: (v[i:i + block] for i in range(0, v.size, block))


def _series(rng, kind: str, n: int) -> np.ndarray:
    if kind == "normal":
        return rng.normal(2.0, 1.0, n)
    if kind == "ties":          # many repeated values, both signs
        return np.round(rng.normal(0.0, 3.0, n), 1)
    if kind == "same":
        return np.full(n, 1.5)
    return np.concatenate([rng.exponential(1e-6, n // 2), -rng.exponential(1e6, n - n // 2)])


@pytest.mark.parametrize("kind", ["normal", "ties", "same", "wide"])
def test_median_and_p95_by_radix_selection_equal_numpy(kind, monkeypatch):
    monkeypatch.setattr(st, "WINDOW", 7)        # every order statistic by selection
    rng = np.random.default_rng(3)
    for n in (8, 9, 50, 301, 1000):
        v = _series(rng, kind, n)
        med, p95 = st.median_p95(_source(v), n)
        assert med == np.median(v) and p95 == np.percentile(v, 95), (kind, n)
        assert st.median(_source(v), n) == np.median(v)
    assert np.isnan(st.median(_source(np.zeros(0)), 0))


@pytest.mark.parametrize("kind", ["normal", "ties", "wide"])
def test_wilcoxon_from_sorted_windows_equals_scipy(kind, monkeypatch):
    rng = np.random.default_rng(5)
    d = _series(rng, kind, 400) - 0.3
    d = d[np.abs(d) > 1e-9]
    ref = float(stats.wilcoxon(d, alternative="two-sided").pvalue)
    assert st.wilcoxon_p(_source(d), d.size) == ref          # in memory: scipy itself
    monkeypatch.setattr(st, "WINDOW", 16)                   # ranks over windows of |d|
    got = st.wilcoxon_p(_source(d), d.size)
    assert got == pytest.approx(ref, rel=1e-12, abs=1e-300)


def test_moments_equal_numpy():
    rng = np.random.default_rng(7)
    v = rng.normal(5.0, 2.0, 10_001)
    one = st.Moments()
    one.add(v)
    s = one.stats()     # one block: numpy's own numbers
    assert (s["mean"], s["std"], s["min"], s["max"]) == (v.mean(), v.std(ddof=1), v.min(), v.max())
    many = st.Moments()
    for b in _source(v, 333)():
        many.add(b)
    m = many.stats()
    assert m["mean"] == pytest.approx(v.mean(), rel=1e-14)
    assert m["std"] == pytest.approx(v.std(ddof=1), rel=1e-13)
    assert np.isnan(st.Moments().stats()["mean"])


def test_frame_store_round_trip(tmp_path):
    store = st.FrameStore(tmp_path / "s")
    rng = np.random.default_rng(1)
    a, b = rng.normal(size=(1000, 3)), rng.integers(0, 5, 1000).astype(np.int16)
    for lo in range(0, 1000, 170):
        store.append({"a": a[lo:lo + 170], "b": b[lo:lo + 170]})
    store.seal()
    back = st.FrameStore.open(tmp_path / "s")
    assert back.n == 1000 and back.names == ["a", "b"]
    np.testing.assert_array_equal(np.concatenate([c["a"] for _, c in back.blocks(["a"], 64)]), a)
    rows = np.array([0, 5, 640, 999])
    np.testing.assert_array_equal(back.read_rows("b", rows), b[rows])
    with pytest.raises(ValueError):
        st.FrameStore(tmp_path / "t").append({"a": a[:2], "b": b[:3]})


def _poses(valid: np.ndarray, first: int) -> Poses:
    n = valid.size
    v3 = np.where(valid[:, None], 1.0, np.nan) * np.ones((n, 3))
    return Poses(frame=np.arange(first, first + n), time=np.zeros(n), time_file=np.zeros(n),
                 base=v3, base_tangent=v3, tip=v3, tip_tangent=v3, tip_x=v3, levels={},
                 level_names=(), level_missing={}, valid=valid,
                 reason=np.where(valid, "", "no tip"), world_to_base=np.zeros((n, 4, 4)))


def _blocks(valid: np.ndarray, block: int):
    return (_poses(valid[lo:lo + block], lo) for lo in range(0, valid.size, block))


@pytest.mark.parametrize("block", [1, 7, 500, 5000])
def test_recut_pieces_hold_whole_chunks_whatever_the_blocks(block, monkeypatch):
    monkeypatch.setattr(measures, "FLUSH_ROWS", 300)
    rng = np.random.default_rng(2)
    valid = rng.random(5000) > 0.3
    valid[:700] = False            # a leading run without a pose longer than FLUSH_ROWS
    valid[2000:2600] = False       # and one inside a chunk
    pieces = [(start, p.frame.copy(), p.valid.copy())
              for start, p in recut(_blocks(valid, block), 1024)]
    assert np.array_equal(np.concatenate([f for _, f, _ in pieces]), np.arange(valid.size))
    assert all(start == f[0] for start, f, _ in pieces)
    counts = [int(v.sum()) for _, _, v in pieces]
    # the curves' batches: every piece with a pose holds a whole chunk, but the last one
    posed = [c for c in counts if c]
    assert all(c == 1024 for c in posed[:-1]) and 0 < posed[-1] <= 1024
    if block < 700:   # the leading run (no pose in the buffer) went out without waiting
        assert counts[0] == 0 and pieces[0][1].size >= 300


@pytest.mark.parametrize("block", [1, 7, 500, 5000])
def test_exact_recut_pieces_are_frame_chunks(block):
    rng = np.random.default_rng(4)
    valid = rng.random(5000) > 0.3
    valid[2000:2600] = False
    starts = [(start, start + len(p.frame)) for start, p in
              recut(_blocks(valid, block), 1024, exact=True)]
    assert [slice(a, b) for a, b in starts] == frame_chunks(valid, 1024)


def test_recut_is_pulled_piece_by_piece():
    # a piece is out as soon as its blocks are in: the source is not read ahead
    valid = np.ones(4096, bool)
    read = []

    def source():
        for lo in range(0, valid.size, 512):
            read.append(lo)
            yield _poses(valid[lo:lo + 512], lo)

    it = recut(source(), 1024)
    start, first = next(it)
    assert start == 0 and first.frame.size == 1024 and read == [0, 512]
    assert [s for s, _ in it] == [1024, 2048, 3072]


def test_an_empty_take_is_one_empty_piece():
    got = list(recut(iter([_poses(np.zeros(0, bool), 0)]), 1024))
    assert len(got) == 1 and got[0][0] == 0 and got[0][1].frame.size == 0


def _block(sc: st.FrameSchema, n: int) -> dict:
    rng = np.random.default_rng(5)
    out = {}
    for c in sc.columns:
        shape = (n, *c.shape)
        dt = np.dtype(c.dtype)
        out[c.name] = (rng.random(shape) > 0.5 if dt.kind == "b" else
                       rng.integers(0, 5, shape).astype(dt) if dt.kind == "i" else
                       rng.normal(size=shape))
    return out


def test_a_frame_store_with_a_schema_takes_exactly_its_columns(tmp_path):
    sc = st.FrameSchema(("hermite", "quintic-ph"), 3, truth=True)
    assert sc.distance("quintic-ph") == sc.distance(1) != sc.distance(0)
    names = [c.name for c in sc.columns]
    assert len(set(names)) == len(names) and sc.truth_max("hermite") in names
    store = st.FrameStore(tmp_path / "s", sc)
    block = _block(sc, 7)
    store.append(block)
    bad = dict(block)
    bad["d0"] = bad.pop(sc.distance(0))       # the old string-coded name
    with pytest.raises(ValueError, match="not in the store's schema"):
        store.append(bad)
    short = {k: v for k, v in block.items() if k != sc.status("hermite")}
    with pytest.raises(ValueError, match="missing"):
        store.append(short)
    wrong = dict(block, **{sc.distance(1): np.zeros((7, 2))})
    with pytest.raises(ValueError, match="per-frame shape"):
        store.append(wrong)
    lossy = dict(block, **{sc.FRAME: np.zeros(7)})     # float frames are not int64
    with pytest.raises(ValueError, match="is not"):
        store.append(lossy)
    with pytest.raises(KeyError):
        sc.status("arc")
    store.seal()
    back = st.FrameStore.open(tmp_path / "s")
    assert back.schema == sc and back.n == 7
    np.testing.assert_array_equal(back.read(sc.distance("quintic-ph"), 0, 7),
                                  block[sc.distance("quintic-ph")])


def test_a_frame_store_in_memory_reads_back_as_one_on_disk(tmp_path):
    sc = st.FrameSchema(("arc",), 2, truth=False)
    disk, mem = st.FrameStore(tmp_path / "d", sc), st.FrameStore(None, sc)
    before = sorted(tmp_path.rglob("*"))
    for n in (5, 0, 9):
        b = _block(sc, n)
        disk.append(b)
        mem.append(b)
    assert sorted(tmp_path.rglob("*")) != before and mem.folder is None
    disk.seal()
    mem.seal()
    assert mem.n == disk.n == 14
    for name in (c.name for c in sc.columns):
        for (lo_a, a), (lo_b, b) in zip(disk.blocks([name], 4), mem.blocks([name], 4), strict=True):
            assert lo_a == lo_b
            np.testing.assert_array_equal(a[name], b[name])
        np.testing.assert_array_equal(disk.read_rows(name, np.array([0, 6, 13])),
                                      mem.read_rows(name, np.array([0, 6, 13])))
