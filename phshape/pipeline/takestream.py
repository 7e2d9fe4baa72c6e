"""A take pulled through a use case's loop over its pieces, and its whole-take numbers.

The flow of one take: :class:`TakeSource` yields the take's poses block by block (the reader's
blocks, :func:`phshape.io.iter_blocks`, each block's poses on its own,
:func:`phshape.take.poses.iter_block_poses`); :func:`iter_pieces` re-cuts them to
``--chunk-frames`` (:func:`phshape.pipeline.measures.recut`); a use case is a plain loop::

    source = TakeSource(path, name, cfg)
    for piece in iter_pieces(source, path, name, cfg, chunk_frames):
        ...   # curves, distances; the per-frame numbers appended to a FrameStore

Short and long takes take that path alike (a take read whole is one block). The per-frame
numbers go to a :class:`~phshape.pipeline.streaming.FrameStore` whose columns a
:class:`~phshape.pipeline.streaming.FrameSchema` names; the rest of this module makes from such
stores what the whole-take code made from per-frame arrays: the reach check, the time rule and
the truth check (:func:`whole_take_checks`), the summary and paired tables
(:func:`summary_stats`), ``errors.parquet`` and ``truth_errors.parquet``.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from phshape.errors import InputError
from phshape.io.outputs import table_writer
from phshape.pipeline.common import (
    ReachCheck,
    TakeData,
    check_capture,
    check_posed,
    check_reach,
    load_take,
    reach_check,
    read_blocks,
    read_capture,
    read_lengths,
    scale_fix,
)
from phshape.pipeline.measures import WRITE_FRAMES, poses_take, recut
from phshape.pipeline.streaming import (
    FrameSchema,
    FrameStore,
    Moments,
    median,
    median_p95,
    wilcoxon_p,
)
from phshape.take.metrics import posture_means, win_shares
from phshape.take.poses import (
    Poses,
    PoseTally,
    compute_poses,
    config_entities,
    header_setup,
    iter_block_poses,
    log_tally,
    rate_time_agrees,
    rate_time_offset,
    streams_poses,
)


@dataclass
class Piece:
    """A piece of a take: its poses as a :class:`~phshape.pipeline.common.TakeData` (no
    capture) and the take row of its first frame."""

    take: TakeData
    start: int


class TakeSource:
    """The poses of one take, block by block: ``for poses in TakeSource(path, name, cfg)``.

    Configs whose poses depend on each frame alone (:func:`~phshape.take.poses.streams_poses`)
    read a Motive CSV block by block (:func:`~phshape.pipeline.common.read_blocks`), each
    block's poses computed on its own (:func:`~phshape.take.poses.iter_block_poses`): only the
    frames, times and the current block are in memory. Other takes (C3D, Parquet, poses that
    need the whole take) are read whole and are one block. After the loop, ``capture`` is the
    take's capture (without data columns when ``streamed``); ``rows_hint`` is the most rows the
    take can have (the reader's line count) as soon as the first block is out.

    A streamed take is stopped early whose first :data:`EARLY_REACH_FRAMES` frames with a pose
    are more than :data:`EARLY_REACH_FACTOR` times too large or too small for the arm (a unit
    mistake), instead of building every curve of a long take before the whole-take reach check
    (:func:`whole_take_checks`, factor 4) says so; a take read whole has that check at once.
    """

    def __init__(self, path: Path, name: str, cfg) -> None:
        self.path, self.name, self.cfg = Path(path), name, cfg
        self.capture = None
        self.streamed = False
        self.rows_hint: int | None = None

    def __iter__(self) -> Iterator[Poses]:
        cfg, path = self.cfg, self.path
        lengths = read_lengths(cfg)
        if streams_poses(cfg):
            entities = config_entities(cfg)
            blocks = read_blocks(path, cfg, entities)
            setup = header_setup(blocks.template, cfg) if blocks.streamed else None
            if setup is not None:
                self.streamed = True
                yield from self._streamed(blocks, setup, lengths)
                return
            capture = read_capture(path, cfg, entities=entities)
            poses = compute_poses(capture, cfg, lengths)
            check_posed(path, len(poses.frame), poses.invalid_reasons())
            check_reach(path, reach_check(poses, cfg, capture.length_units))
        else:
            take = load_take(path, cfg, self.name)
            capture, poses = take.capture, take.poses
        self.capture, self.rows_hint = capture, len(poses.frame)
        yield poses

    def _streamed(self, blocks, setup, lengths) -> Iterator[Poses]:
        tally = PoseTally()
        early = EarlyReach(self.path, float(np.sum(self.cfg.robot.section_lengths_mm)))
        rows = 0
        for poses in iter_block_poses(blocks, self.cfg, setup, lengths, tally):
            self.rows_hint = blocks.rows_hint
            early.check(poses)
            rows += len(poses.frame)
            yield poses
        capture = check_capture(self.path, self.cfg, blocks.capture)
        if rows != capture.n_frames:
            raise InputError(f"{capture.source}: {rows} rows streamed for {capture.n_frames} "
                             "frames")
        check_posed(self.path, tally.frames, tally.reasons)
        log_tally(capture.source, tally, lengths)
        self.capture = capture


def iter_pieces(pose_blocks: Iterable[Poses], path: Path, name: str, cfg,
                chunk_frames: int | None, exact: bool = False) -> Iterator[Piece]:
    """The pieces of a take from its pose blocks, re-cut to ``chunk_frames`` frames with a pose
    (:func:`~phshape.pipeline.measures.recut`): what every use case loops over.

    ``pose_blocks``: any iterable of consecutive :class:`~phshape.take.poses.Poses` blocks in
    take order, of any sizes: a :class:`TakeSource` (a file), or a live stream's blocks as they
    arrive (``time`` the source's time; the whole-take time rule and reach check are then the
    caller's). The pieces hold whole curve batches, so the curves are the same bits whatever the
    blocks were.
    """
    for start, poses in recut(pose_blocks, chunk_frames, exact):
        yield Piece(poses_take(path, name, cfg, poses), start)


@dataclass
class EarlyReach:
    """The early unit check of a streamed take (:class:`TakeSource`)."""

    path: Path
    arm_mm: float                  # sum(section_lengths_mm)
    _seen: list = field(default_factory=list)
    _n: int = 0
    _done: bool = False

    def check(self, poses) -> None:
        if self._done:
            return
        valid = np.asarray(poses.valid, bool)
        d = np.linalg.norm(np.asarray(poses.tip)[valid] - np.asarray(poses.base)[valid], axis=1)
        d = d[np.isfinite(d)]
        self._seen.append(d)
        self._n += d.size
        if self._n < EARLY_REACH_FRAMES:
            return
        self._done = True
        med = float(np.median(np.concatenate(self._seen)))
        self._seen = []
        r = med / self.arm_mm if self.arm_mm > 0 else float("nan")
        if np.isfinite(r) and not 1 / EARLY_REACH_FACTOR <= r <= EARLY_REACH_FACTOR:
            raise InputError(
                f"{self.path}: the first {self._n} frames with a pose have a median "
                f"base-to-tip distance of {med:.4g} mm, but the configured arm is "
                f"{self.arm_mm:.4g} mm long (sum of section_lengths_mm): {scale_fix(r)}. "
                "The take was not read further.")


#: A streamed take is checked for a unit mistake once this many frames with a pose are read ...
EARLY_REACH_FRAMES = 1000
#: ... and stopped when their median base-to-tip distance is off the arm's length by more than
#: this factor (a unit mistake is 10, 25.4 or 1000; no arm curls its chord below L / 100 for
#: seconds); the whole-take check (factor ``PLAUSIBLE_FACTOR``) decides the rest.
EARLY_REACH_FACTOR = 100.0


def whole_take_checks(path: Path, cfg, capture, store: FrameStore, truth, streamed: bool,
                      anim: dict | None = None) -> tuple[float, float] | None:
    """The checks a whole-take read makes, from the store: the reach check, the time rule
    (streamed takes; the animation's times follow it) and the truth's frame.

    Returns the time rule of a streamed take whose file time is frame / rate + offset (then the
    poses' time is that, as :func:`~phshape.take.poses.frame_time` makes it): ``(rate,
    offset)``; else None (the blocks' time is the poses' time).
    """
    rule = None
    sc = store.schema
    if streamed:
        n = store.n
        reach = column_source(store, sc.REACH)
        med = median(reach, count_values(reach))
        check_reach(path, ReachCheck(med, float(np.sum(cfg.robot.section_lengths_mm)),
                                     capture.length_units, count_values(reach)))
        rate = capture.export_frame_rate
        if rate and rate > 0 and n:
            def lag():
                for _, c in store.blocks([sc.FRAME, sc.TIME_FILE]):
                    yield c[sc.TIME_FILE] - c[sc.FRAME] / rate
            offset = rate_time_offset(median(lag, n))
            resid = max(float(np.max(np.abs(c[sc.TIME_FILE] - (c[sc.FRAME] / rate + offset))))
                        for _, c in store.blocks([sc.FRAME, sc.TIME_FILE]))
            if rate_time_agrees(str(capture.source), resid):
                rule = (float(rate), float(offset))
                if anim is not None:
                    anim["time"] = anim["frame"] / rate + offset
    if truth is None:
        return rule
    if not any(c[sc.HAS_TRUTH].any() for _, c in store.blocks([sc.HAS_TRUTH])):
        raise InputError(f"{truth.path}: none of its {truth.frames.size} frames is a frame of "
                         f"the take {path} (frame numbers are the take's Frame column).")
    base, tip = column_source(store, sc.TRUTH_BASE), column_source(store, sc.TRUTH_TIP)
    nv = count_values(base)
    if nv:
        d_base, d_tip = median(base, nv), median(tip, nv)
        tol = max(5.0, 0.05 * float(np.sum(cfg.robot.section_lengths_mm)))
        if d_base > tol or d_tip > tol:
            raise InputError(
                f"{truth.path}: the true backbone is not in the frame of the curves: its first "
                f"sample is a median {d_base:.1f} mm from the base point and its last "
                f"{d_tip:.1f} mm from the tracked tip (allowed {tol:.1f} mm). truth.parquet "
                "must be in mm in the base frame (z along the base tangent), see data/README.md.")
    return rule


def column_source(store: FrameStore, name: str):
    """The finite values of a per-frame column, block by block (a statistics source)."""
    def source():
        for _, c in store.blocks([name]):
            v = c[name]
            yield v[np.isfinite(v)]
    return source


def count_values(source) -> int:
    return sum(int(b.size) for b in source())


# ---------------------------------------------------------------------------------------------
# Whole-take (and all-takes) statistics from the stores
# ---------------------------------------------------------------------------------------------
def mean_blocks(stores: list[FrameStore], k: int, truth: bool = False,
                 only: list[int] | None = None):
    """Per block of every store in turn: per-curve posture means (and truth mean / max).

    ``only``: the curves (indices) whose means are read; the others are None.
    """
    use = list(range(k)) if only is None else only
    for st in stores:
        sc = st.schema
        names = [sc.distance(i) for i in use] + ([sc.truth_mean(i) for i in range(k)] +
                                                 [sc.truth_max(i) for i in range(k)]
                                                 if truth else [])
        for _, c in st.blocks(names):
            yield ([posture_means(c[sc.distance(i)]) if i in use else None for i in range(k)],
                   [c[sc.truth_mean(i)] for i in range(k)] if truth else None,
                   [c[sc.truth_max(i)] for i in range(k)] if truth else None)


def series(stores, k, pick, only: list[int] | None = None):
    """A statistics source: ``pick(means)`` of every block (a 1-d array of finite values)."""
    def source():
        for m, _, _ in mean_blocks(stores, k, only=only):
            yield pick(m)
    return source


@dataclass(frozen=True)
class SummaryStats:
    rows: list             # summary.csv rows
    prows: list            # paired.csv rows
    groups: list           # identical-curve groups (take.metrics.identical_curves)


def summary_stats(stores: list[FrameStore], curves: list[str], times: dict, truth: bool,
                   tie_mm: float = 1e-9) -> SummaryStats:
    """summary.csv, paired.csv and the identical-curve groups, as ``take.metrics`` defines them
    (:func:`~phshape.take.metrics.summary_rows`, :func:`~phshape.take.metrics.paired_rows`,
    :func:`~phshape.take.metrics.identical_curves`), from running sums and exact order
    statistics over the stores' blocks."""
    k = len(curves)
    own = [Moments() for _ in curves]
    com = [Moments() for _ in curves]
    tmean, tmax = [Moments() for _ in curves], [Moments() for _ in curves]
    best = np.zeros(k)
    n_common = 0
    nfin = np.zeros(k, np.int64)
    nall = 0
    pairs = [(a, b) for a in range(k) for b in range(a + 1, k)]
    pd_ = {pr: {"m": Moments(), "wa": 0, "wb": 0, "ties": 0} for pr in pairs}
    same = {pr: [True, False] for pr in pairs}     # masks equal and within tol; a has a value
    for m, tmn, tmx in mean_blocks(stores, k, truth):
        stack = np.stack(m)
        fin = np.isfinite(stack)
        shares, common = win_shares(dict(zip(curves, m)), tie_mm)
        best += shares.sum(axis=1)
        n_common += int(common.sum())
        nall += stack.shape[1]
        nfin += fin.sum(axis=1)
        for i in range(k):
            own[i].add(m[i][fin[i]])
            com[i].add(m[i][common])
            if truth:
                f = np.isfinite(tmn[i])
                tmean[i].add(tmn[i][f])
                tmax[i].add(tmx[i][f])
        for a, b in pairs:
            both = fin[a] & fin[b]
            d = m[a][both] - m[b][both]
            tie = np.abs(d) <= tie_mm
            acc = pd_[(a, b)]
            acc["m"].add(d)
            acc["ties"] += int(tie.sum())
            acc["wa"] += int(np.sum(d[~tie] < 0))
            acc["wb"] += int(np.sum(d[~tie] > 0))
            s = same[(a, b)]
            s[1] = s[1] or bool(fin[a].any())
            s[0] = s[0] and bool(np.array_equal(fin[a], fin[b])) and bool(
                np.all(np.abs(m[a][fin[a]] - m[b][fin[a]]) <= tie_mm))
    rows = []
    for i, name in enumerate(curves):
        o, c = own[i].stats(), com[i].stats()
        omed, op95 = median_p95(series(stores, k, lambda m, i=i: m[i][np.isfinite(m[i])],
                                        [i]), own[i].n)
        cmed, cp95 = median_p95(series(stores, k, lambda m, i=i: m[i][
            np.all(np.isfinite(np.stack(m)), axis=0)]), com[i].n)
        r = {"curve": name, "n_postures": int(nfin[i]), "min_mm": o["min"], "max_mm": o["max"],
             "mean_mm": o["mean"], "best_count": float(best[i]),
             "best_pct": 100.0 * float(best[i]) / n_common if n_common else np.nan,
             "time_per_posture_us": float(times.get(name, np.nan)),
             "n_no_solution": int(nall - nfin[i]), "n_common": n_common,
             "mean_common_mm": c["mean"], "median_mm": omed, "std_mm": o["std"],
             "p95_mm": op95, "min_common_mm": c["min"], "max_common_mm": c["max"],
             "median_common_mm": cmed, "std_common_mm": c["std"], "p95_common_mm": cp95}
        if truth:
            r["truth_mean_mm"] = tmean[i].stats()["mean"]
            r["truth_max_mm"] = tmax[i].stats()["mean"]
            r["n_truth"] = int(tmean[i].n)
        rows.append(r)
    prows = []
    for a, b in pairs:
        acc = pd_[(a, b)]
        n = acc["m"].n

        def diff(m, a=a, b=b):
            both = np.isfinite(m[a]) & np.isfinite(m[b])
            return m[a][both] - m[b][both]

        def nonzero(m, a=a, b=b):
            d = diff(m)
            return d[np.abs(d) > tie_mm]

        nz = n - acc["ties"]
        p = (np.nan if n == 0 else 1.0 if nz == 0 else
             wilcoxon_p(series(stores, k, nonzero, [a, b]), nz))
        prows.append({"curve_a": curves[a], "curve_b": curves[b], "n": int(n),
                      "mean_diff_mm": acc["m"].stats()["mean"] if n else np.nan,
                      "median_diff_mm": median(series(stores, k, diff, [a, b]), n) if n else np.nan,
                      "wins_a": acc["wa"], "wins_b": acc["wb"], "ties": acc["ties"],
                      "wilcoxon_p": p})
    groups: list[set[str]] = []
    first: list[int] = []
    for i, nm in enumerate(curves):
        for g, f in zip(groups, first):
            s = same[(f, i)]
            if s[1] and s[0]:
                g.add(nm)
                break
        else:
            groups.append({nm})
            first.append(i)
    return SummaryStats(rows, prows, groups)


def error_blocks(store: FrameStore, curves: list[str], words: list[str],
                 level_names: list[str], size: int = WRITE_FRAMES) -> Iterator[dict]:
    """The rows of errors.parquet (frame, curve, level, distance_mm, status: every frame x
    curve x level, with why one is missing), curve-major, in blocks of ``size`` frames, from
    the store."""
    names = np.asarray(level_names)
    m = len(level_names)
    lut = np.asarray(words + [""], dtype=str)
    sc = store.schema
    for fam in curves:
        for _, c in store.blocks([sc.FRAME, sc.LEVEL_MISSING, sc.distance(fam),
                                  sc.status(fam)], size):
            k = c[sc.FRAME].size
            st = lut[c[sc.status(fam)]]
            status = np.where((st == "ok")[:, None],
                              np.where(c[sc.LEVEL_MISSING], "level-missing", "ok"),
                              np.repeat(st[:, None], m, axis=1))
            yield {"frame": np.repeat(c[sc.FRAME], m), "curve": np.full(k * m, fam),
                   "level": np.tile(names, k), "distance_mm": c[sc.distance(fam)].ravel(),
                   "status": status.astype(str).ravel()}
        if store.n == 0:
            yield {"frame": np.zeros(0, np.int64), "curve": np.full(0, fam),
                   "level": np.zeros(0, str), "distance_mm": np.zeros(0),
                   "status": np.zeros(0, str)}


def write_store_errors(out: Path, store: FrameStore, curves: list[str], words: list[str],
                       level_names: list[str]) -> None:
    """errors.parquet / errors.csv (:func:`error_blocks`, in blocks of WRITE_FRAMES frames)."""
    with table_writer(parquet=out / "errors.parquet", csv=out / "errors.csv") as tw:
        for block in error_blocks(store, curves, words, level_names):
            tw.write(block)


def write_store_truth_errors(out: Path, store: FrameStore, curves: list[str],
                        words: list[str]) -> None:
    """truth_errors.parquet (:func:`~phshape.pipeline.measures.write_truth_errors`'s rows)."""
    lut = np.asarray(words + [""], dtype=str)
    sc = store.schema
    with table_writer(parquet=out / "truth_errors.parquet") as tw:
        for fam in curves:
            wrote = False
            for _, c in store.blocks([sc.FRAME, sc.HAS_TRUTH, sc.truth_mean(fam),
                                      sc.truth_max(fam), sc.status(fam)], WRITE_FRAMES):
                h = c[sc.HAS_TRUTH]
                if not h.any() and wrote:
                    continue
                tw.write({"frame": c[sc.FRAME][h], "curve": np.full(int(h.sum()), fam),
                          "mean_mm": c[sc.truth_mean(fam)][h],
                          "max_mm": c[sc.truth_max(fam)][h],
                          "status": lut[c[sc.status(fam)][h]].astype(str)})
                wrote = True




def truth_columns(sc: FrameSchema, truth, sub, tm) -> dict:
    """A piece's store columns of the truth (schema ``sc``): whether a frame has one, the
    distances the truth check takes medians of (first true sample to the base point, last one
    to the tracked tip, on frames with a pose and a truth) and each curve's per-frame mean and
    max distance to the truth."""
    p = sub.poses
    n = len(p.frame)
    pts, has = truth.aligned(p.frame)
    v = has & np.asarray(p.valid, bool)
    tbase, ttip = np.full(n, np.nan), np.full(n, np.nan)
    if v.any():
        last_idx = np.sum(np.isfinite(pts[v, :, 0]), axis=1) - 1
        tbase[v] = np.linalg.norm(pts[v, 0], axis=1)
        last = pts[v][np.arange(int(v.sum())), last_idx]
        ttip[v] = np.linalg.norm(last - np.asarray(p.tip)[v], axis=1)
    cols = {sc.HAS_TRUTH: np.asarray(tm.has, bool), sc.TRUTH_BASE: tbase, sc.TRUTH_TIP: ttip}
    for fam in sc.curves:
        cols[sc.truth_mean(fam)], cols[sc.truth_max(fam)] = tm.mean[fam], tm.max[fam]
    return cols
