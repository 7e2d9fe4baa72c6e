"""A take streamed through a use case's chunk loop, and its whole-take numbers from the store.

:func:`read_stream` reads a take and hands its pieces (:class:`~phshape.pipeline.measures.ChunkFeeder`)
to a chunk loop ``ts``: an object with ``process(take, start)``, ``reset()``, ``rows_hint`` and
a :class:`~phshape.pipeline.streaming.FrameStore` ``store`` where the loop keeps its per-frame
numbers. The rest makes from such stores what the whole-take code made from per-frame arrays:
the reach check, the time rule and the truth check (:func:`whole_take_checks`), the summary and
paired tables (:func:`summary_stats`), ``errors.parquet`` and ``truth_errors.parquet``.
Store columns: ``frame``, ``valid``, ``tfile``, ``tip``, ``reach``, ``lmiss`` and per curve i
``d{i}`` (level distances), ``s{i}`` (status code); with a truth ``has``, ``tbase``, ``ttip``,
``tm{i}``, ``tx{i}``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from phshape.errors import InputError
from phshape.io.outputs import table_writer
from phshape.pipeline.common import (
    ReachCheck,
    check_posed,
    check_reach,
    load_take,
    reach_check,
    read_capture,
    read_lengths,
    scale_fix,
)
from phshape.pipeline.measures import WRITE_FRAMES, ChunkFeeder
from phshape.pipeline.streaming import FrameStore, Moments, median, median_p95, wilcoxon_p
from phshape.take.metrics import posture_means, win_shares
from phshape.take.poses import (
    PoseStream,
    compute_poses,
    config_entities,
    rate_time_agrees,
    rate_time_offset,
    streams_poses,
)


def read_stream(path: Path, name: str, cfg, ts, chunk_frames, exact: bool = False) -> tuple:
    """Read the take and run its pieces through ``ts``: ``(capture, streamed)``.

    Configs whose poses depend on each frame alone are streamed from a Motive CSV (the poses of
    each block of rows computed as they are read); other takes are read whole and then cut.
    """
    feeder = ChunkFeeder(path, name, cfg, chunk_frames, ts.process, ts.reset, exact=exact)
    hint = PoseHint(feeder, ts, path, float(np.sum(cfg.robot.section_lengths_mm)))
    streamed = False
    if streams_poses(cfg):
        stream = PoseStream(cfg, consumer=hint, lengths=read_lengths(cfg))
        capture = read_capture(path, cfg, entities=config_entities(cfg), sink=stream)
        streamed = bool((getattr(capture, "extra", None) or {}).get("streamed"))
        if streamed:
            stream.finish(capture)
            check_posed(path, stream.tally.frames, stream.tally.reasons)
        else:
            poses = compute_poses(capture, cfg, read_lengths(cfg))
            check_posed(path, len(poses.frame), poses.invalid_reasons())
            check_reach(path, reach_check(poses, cfg, capture.length_units))
    else:
        take = load_take(path, cfg, name)
        capture, poses = take.capture, take.poses
    if not streamed:
        hint.reserve(len(poses.frame))
        hint.add(poses)
        del poses
    feeder.finish()
    ts.store.seal()
    return capture, streamed


@dataclass
class PoseHint:
    """The pose consumer: passes blocks to the feeder, the reader's row count to the take.

    It also stops a streamed take early whose first :data:`EARLY_REACH_FRAMES` frames with a
    pose are more than :data:`EARLY_REACH_FACTOR` times too large or too small for the arm (a
    unit mistake), instead of building every curve of a long take before the whole-take reach
    check (which still decides every other take, with its factor 4) says so.
    """

    feeder: ChunkFeeder
    ts: object             # the chunk loop (rows_hint)
    path: Path | None = None
    arm_mm: float = float("nan")   # sum(section_lengths_mm)
    _early: list = field(default_factory=list)
    _early_n: int = 0
    _early_done: bool = False

    def reserve(self, rows: int) -> None:
        self.feeder.reserve(rows)
        self.ts.rows_hint = int(rows)

    def add(self, poses) -> None:
        if not self._early_done:
            self._early_reach(poses)
        self.feeder.add(poses)

    def _early_reach(self, poses) -> None:
        valid = np.asarray(poses.valid, bool)
        d = np.linalg.norm(np.asarray(poses.tip)[valid] - np.asarray(poses.base)[valid], axis=1)
        d = d[np.isfinite(d)]
        self._early.append(d)
        self._early_n += d.size
        if self._early_n < EARLY_REACH_FRAMES:
            return
        self._early_done = True
        med = float(np.median(np.concatenate(self._early)))
        self._early = []
        r = med / self.arm_mm if self.arm_mm > 0 else float("nan")
        if np.isfinite(r) and not 1 / EARLY_REACH_FACTOR <= r <= EARLY_REACH_FACTOR:
            raise InputError(
                f"{self.path}: the first {self._early_n} frames with a pose have a median "
                f"base-to-tip distance of {med:.4g} mm, but the configured arm is "
                f"{self.arm_mm:.4g} mm long (sum of section_lengths_mm): {scale_fix(r)}. "
                "The take was not read further.")

    def clear(self) -> None:
        self.feeder.clear()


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
    if streamed:
        n = store.n
        reach = column_source(store, "reach")
        med = median(reach, count_values(reach))
        check_reach(path, ReachCheck(med, float(np.sum(cfg.robot.section_lengths_mm)),
                                     capture.length_units, count_values(reach)))
        rate = capture.export_frame_rate
        if rate and rate > 0 and n:
            def lag():
                for _, c in store.blocks(["frame", "tfile"]):
                    yield c["tfile"] - c["frame"] / rate
            offset = rate_time_offset(median(lag, n))
            resid = max(float(np.max(np.abs(c["tfile"] - (c["frame"] / rate + offset))))
                        for _, c in store.blocks(["frame", "tfile"]))
            if rate_time_agrees(str(capture.source), resid):
                rule = (float(rate), float(offset))
                if anim is not None:
                    anim["time"] = anim["frame"] / rate + offset
    if truth is None:
        return rule
    if not any(c["has"].any() for _, c in store.blocks(["has"])):
        raise InputError(f"{truth.path}: none of its {truth.frames.size} frames is a frame of "
                         f"the take {path} (frame numbers are the take's Frame column).")
    base, tip = column_source(store, "tbase"), column_source(store, "ttip")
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
    names = [f"d{i}" for i in use] + ([f"tm{i}" for i in range(k)] +
                                      [f"tx{i}" for i in range(k)] if truth else [])
    for st in stores:
        for _, c in st.blocks(names):
            yield ([posture_means(c[f"d{i}"]) if i in use else None for i in range(k)],
                   [c[f"tm{i}"] for i in range(k)] if truth else None,
                   [c[f"tx{i}"] for i in range(k)] if truth else None)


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


def write_store_errors(out: Path, store: FrameStore, curves: list[str], words: list[str],
                  level_names: list[str]) -> None:
    """errors.parquet / errors.csv (:func:`~phshape.pipeline.measures.write_errors`'s rows,
    curve-major, in blocks of WRITE_FRAMES frames) read back from the store."""
    names = np.asarray(level_names)
    m = len(level_names)
    lut = np.asarray(words + [""], dtype=str)
    with table_writer(parquet=out / "errors.parquet", csv=out / "errors.csv") as tw:
        for i, fam in enumerate(curves):
            for _, c in store.blocks(["frame", "lmiss", f"d{i}", f"s{i}"], WRITE_FRAMES):
                k = c["frame"].size
                st = lut[c[f"s{i}"]]
                status = np.where((st == "ok")[:, None],
                                  np.where(c["lmiss"], "level-missing", "ok"),
                                  np.repeat(st[:, None], m, axis=1))
                tw.write({"frame": np.repeat(c["frame"], m), "curve": np.full(k * m, fam),
                          "level": np.tile(names, k), "distance_mm": c[f"d{i}"].ravel(),
                          "status": status.astype(str).ravel()})
            if store.n == 0:
                tw.write({"frame": np.zeros(0, np.int64), "curve": np.full(0, fam),
                          "level": np.zeros(0, str), "distance_mm": np.zeros(0),
                          "status": np.zeros(0, str)})


def write_store_truth_errors(out: Path, store: FrameStore, curves: list[str],
                        words: list[str]) -> None:
    """truth_errors.parquet (:func:`~phshape.pipeline.measures.write_truth_errors`'s rows)."""
    lut = np.asarray(words + [""], dtype=str)
    with table_writer(parquet=out / "truth_errors.parquet") as tw:
        for i, fam in enumerate(curves):
            wrote = False
            for _, c in store.blocks(["frame", "has", f"tm{i}", f"tx{i}", f"s{i}"],
                                     WRITE_FRAMES):
                h = c["has"]
                if not h.any() and wrote:
                    continue
                tw.write({"frame": c["frame"][h], "curve": np.full(int(h.sum()), fam),
                          "mean_mm": c[f"tm{i}"][h], "max_mm": c[f"tx{i}"][h],
                          "status": lut[c[f"s{i}"][h]].astype(str)})
                wrote = True




def truth_columns(truth, sub, tm, curves: list[str]) -> dict:
    """A piece's store columns of the truth: ``has``, the distances the truth check takes
    medians of (``tbase``: first true sample to the base point, ``ttip``: last one to the
    tracked tip, on frames with a pose and a truth) and each curve's ``tm{i}`` / ``tx{i}``."""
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
    cols = {"has": np.asarray(tm.has, bool), "tbase": tbase, "ttip": ttip}
    for i, fam in enumerate(curves):
        cols[f"tm{i}"], cols[f"tx{i}"] = tm.mean[fam], tm.max[fam]
    return cols
