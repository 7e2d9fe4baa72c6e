"""``phshape compare-curves``: marker-distance comparison of curve families (thesis ch. 3).

Statistics (issue 12): the main table is over the postures where every compared curve exists;
ties split a posture's win equally; the headline compares the winner with the best *different*
curve; ``paired.csv`` has a Wilcoxon signed-rank test per pair. With a ``truth.parquet`` beside
the take, each curve is also measured against the true backbone (``truth_errors.parquet``).
"""

from __future__ import annotations

import shutil
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from phshape.curves import CURVE_FAMILIES, DERIVED_FAMILIES, reference_family
from phshape.errors import InputError, UsageError
from phshape.io.outputs import frame_table
from phshape.io.truth import read_truth, truth_path_for
from phshape.pipeline import compare_report as report
from phshape.pipeline.common import (
    DEFAULT_COMPARE,
    CurveOptions,
    Run,
    RunResult,
    TakeJob,
    build_curves,
    load_config_for,
    no_progress,
    resolve_takes,
    sample_backbones,
    take_names,
)
from phshape.pipeline.measures import (
    FIGURE_FRAMES,
    LEVEL_COLUMNS,
    SUMMARY_COLUMNS,
    TRUTH_SUMMARY_COLUMNS,
    chunk_size,
    headline,
    marker_distances,
    measure_truth,
    rows_in,
)
from phshape.pipeline.streaming import (
    FrameSchema,
    FrameStore,
    Moments,
    status_codes,
)
from phshape.pipeline.takestream import (
    TakeSource,
    error_blocks,
    iter_pieces,
    summary_stats,
    truth_columns,
    whole_take_checks,
)
from phshape.plot import FigureOptions
from phshape.plot import compare as pc  # noqa: F401 - the figures module (tests spy on it)
from phshape.plot.animation import MAX_FRAMES as ANIMATION_FRAMES
from phshape.plot.animation import decimate
from phshape.take.metrics import PAIRED_COLUMNS, best_curves

__all__ = ["SUMMARY_COLUMNS", "LEVEL_COLUMNS", "SCRATCH", "compare_curves", "compare_take",
           "parse_curves"]

#: The folder (in a take's output folder) of its frame store while the run lasts.
SCRATCH = ".phshape-scratch"

def parse_curves(spec: str | None, calibration=None) -> list[str]:
    """``hermite,bezier,...`` -> validated list (``quintic-ph-cal`` needs a calibration)."""
    names = list(DEFAULT_COMPARE) if not spec else [s.strip() for s in spec.split(",") if s.strip()]
    valid = list(CURVE_FAMILIES) + list(DERIVED_FAMILIES)
    for nm in names:
        if nm not in valid:
            raise UsageError(f"--curves: unknown curve {nm!r}; valid: {', '.join(valid)}.")
    calibrated = [nm for nm, cls in DERIVED_FAMILIES.items() if cls.needs_calibration]
    if calibration is not None:
        names += [nm for nm in calibrated if nm not in names]
    for nm in names:
        if nm in calibrated and calibration is None:
            raise InputError(f"--curves {nm} needs --calibration FILE.")
    if len(set(names)) != len(names):
        raise InputError(f"--curves: a curve is listed twice: {spec}.")
    return names


def compare_take(path: Path, name: str, config, curves: list[str], opts: CurveOptions,
                 out: Path, calibration=None, figures: FigureOptions | None = None,
                 animate: bool = False, chunk_frames: int | None = None,
                 run: Run | None = None) -> dict:
    """Compare the curves on one take (:func:`compute_take`) and render it into ``out``
    (:func:`phshape.pipeline.compare_report.write_take`); the take's counts.

    Frames are processed in chunks of ``chunk_frames`` frames with a pose (default
    :data:`~phshape.pipeline.measures.DEFAULT_CHUNK_FRAMES`); a Motive CSV whose poses depend on
    each frame alone is read block by block while the chunks are processed (issue 16), so memory
    does not grow with the take: what is needed of every frame afterwards goes to a frame store
    in ``out/.phshape-scratch`` (left for the caller: :func:`compare_curves` removes it), the
    summaries are made from it block by block (exact medians and percentiles), the outputs
    equal a one-chunk run.
    """
    res = compute_take(path, name, config, curves, opts, calibration, animate, chunk_frames,
                       Path(out) / SCRATCH, run)
    report.write_take(res, Path(out), run.progress if run is not None else no_progress,
                      figures=figures or FigureOptions(), run=run)
    return {"name": name, "path": str(path), "total": res.n_frames, "ok": res.n_common,
            "store": str(res.store.folder), "times": res.times, "level_names": res.level_names,
            "headline": res.headline, "counts": res.counts,
            "with_truth": res.truth_path is not None}


def _posture_picks(curves, means, wins, common) -> tuple[str, np.ndarray, list[int]]:
    """The postures the posture figure shows, chosen among the common postures.

    The best and worst of the first PH curve compared (else the first curve), and where it
    loses by the largest margin (thesis Fig. 3.27). Each is an arg-min/max over the rows with the
    first one on ties, so a take's picks are among its chunks' picks.
    """
    ref = reference_family(curves)
    mm = np.where(common, means[ref], np.nan)
    pick = [int(np.nanargmin(mm)), int(np.nanargmax(mm))]
    loses = np.flatnonzero(common & ~wins[curves.index(ref)])
    if loses.size:
        others = np.stack([means[c] for c in curves])[:, loses]
        pick.append(int(loses[np.argmax(mm[loses] - others.min(axis=0))]))
    return ref, mm, pick


#: Curve statuses counted in the manifest (a curve's other statuses count as none of them).
_COUNTED = {"ok": "ok", "no-solution": "no_solution", "no-pose": "no_pose"}


@dataclass
class _Pick:
    """A posture the posture figure shows (running arg-min / arg-max over the chunks)."""

    row: int
    value: float
    frame: int
    samples: dict          # curve -> (80, 3) backbone samples
    deviation: dict        # curve -> (h, d, kind)
    levels: np.ndarray     # (m, 3)
    tip: np.ndarray        # (3,)
    rival: str = ""        # the largest loss: "<ref> x mm; <closest curve> y mm"


class _TakeStream:
    """What the chunk loop of one take keeps: a frame store on disk and a few running numbers.

    Per frame (in the store, read back in blocks): frame, pose flag, file time, tip, base-tip
    distance, missing levels, each curve's level distances and status code and, with a truth,
    its per-frame mean / max and the truth's frame check distances. In memory: per-reason
    counters, curve seconds, the posture picks with their samples, and the (evenly spread) rows
    the animation and the truth figure draw.
    """

    def __init__(self, cfg, curves, opts, calibration, truth, animate, scratch: Path | None,
                 run: Run | None) -> None:
        self.cfg, self.curves, self.opts = cfg, curves, opts
        self.calibration, self.truth, self.animate = calibration, truth, animate
        self.scratch, self.run = scratch, run
        self.progress = run.progress if run is not None else no_progress
        self.rows_hint: int | None = None
        self.reset()

    def reset(self) -> None:
        if getattr(self, "store", None) is not None:
            self.store.close()
        if self.scratch is not None and self.scratch.exists():
            shutil.rmtree(self.scratch)
        self.store = FrameStore(self.scratch, FrameSchema(
            tuple(self.curves), len(self.cfg.levels), self.truth is not None))
        self.words: list[str] = []                       # status code -> status
        self.no_pose: dict[str, int] = {}
        self.seconds = {fam: 0.0 for fam in self.curves}
        self.posed = {fam: 0 for fam in self.curves}
        self.picks: dict[str, _Pick] = {}
        self.anim: dict = {"rows": [], "frame": [], "time": [], "levels": [], "tip": [],
                           **{fam: [] for fam in self.curves}}
        self.tfig: dict = {"h": [], **{fam: [] for fam in self.curves}}
        self.pieces = 0
        self.busy = 0.0                                  # seconds in process()

    def process(self, sub, start: int) -> None:
        """One piece of the take (:func:`~phshape.pipeline.takestream.iter_pieces`)."""
        t0 = time.perf_counter()
        self._process(sub, start)
        self.busy += time.perf_counter() - t0

    def _process(self, sub, start: int) -> None:
        p = sub.poses
        n = len(p.frame)
        built = {}
        # in frames of the take (the reader counted its lines first), so the ETA means something
        total = max(self.rows_hint or 0, start + n)
        for i, fam in enumerate(self.curves):
            self.progress("curves and distances", start + n * i // len(self.curves), total)
            built[fam] = build_curves(fam, sub, self.cfg, self.opts, self.calibration, run=self.run)
        md = marker_distances(built, sub)
        tm = measure_truth(built, sub, self.truth) if self.truth is not None else None
        valid = np.asarray(p.valid, bool)
        tip = np.asarray(p.tip, float)
        reach = np.full(n, np.nan)
        reach[valid] = np.linalg.norm(tip[valid] - np.asarray(p.base, float)[valid], axis=1)
        sc = self.store.schema
        cols = {sc.FRAME: np.asarray(p.frame, np.int64), sc.VALID: valid,
                sc.TIME_FILE: np.asarray(p.time_file, float), sc.TIP: tip, sc.REACH: reach,
                sc.LEVEL_MISSING: ~np.all(np.isfinite(sub.level_points), axis=2)}
        for fam in self.curves:
            cols[sc.distance(fam)] = md.dists[fam]
            cols[sc.status(fam)] = status_codes(built[fam].status, self.words)
            self.seconds[fam] += built[fam].seconds
            self.posed[fam] += len(built[fam].index)
        if tm is not None:
            cols.update(truth_columns(sc, self.truth, sub, tm))
        self.store.append(cols)
        for r, c in zip(*np.unique(np.asarray(p.reason)[~valid].astype(str), return_counts=True)):
            self.no_pose[str(r)] = self.no_pose.get(str(r), 0) + int(c)
        self._update_picks(sub, built, md, tm, start)
        self._keep_samples(sub, built, tm, start)
        self.pieces += 1

    def _update_picks(self, sub, built, md, tm, start: int) -> None:
        """Best, worst and largest-loss postures so far: strict improvements only, so the
        first of equal postures in take order wins, as an arg-min / arg-max over the take."""
        wins, common = best_curves(md.means)
        if not common.any():
            return
        _, mm, pick = _posture_picks(self.curves, md.means, wins, common)
        cand = {"best": float(mm[pick[0]]), "worst": float(mm[pick[1]])}
        rival = ""
        if len(pick) == 3:
            errs = {c: float(md.means[c][pick[2]]) for c in self.curves}
            closest = min(errs, key=errs.get)
            cand["lose"] = float(mm[pick[2]]) - errs[closest]
            rival = f"{mm[pick[2]]:.3g} mm; {closest} {errs[closest]:.3g} mm"
        rows = dict(zip(("best", "worst", "lose"), pick))
        better = [k for k, v in cand.items() if k not in self.picks
                  or (v < self.picks[k].value if k == "best" else v > self.picks[k].value)]
        if not better:
            return
        local = sorted({rows[k] for k in better})
        n = len(sub.poses.frame)
        samples = {fam: sample_backbones(built[fam], n, 80)[1][local] for fam in self.curves}
        devs = _deviations(sub, self.curves, built, tm, local)
        for k in better:
            j = local.index(rows[k])
            i = rows[k]
            self.picks[k] = _Pick(start + i, cand[k], int(sub.poses.frame[i]),
                                  {fam: samples[fam][j] for fam in self.curves}, devs[j],
                                  np.array(sub.level_points[i]), np.array(sub.poses.tip[i]),
                                  rival if k == "lose" else "")

    def _keep_samples(self, sub, built, tm, start: int) -> None:
        n = len(sub.poses.frame)
        chunk = slice(start, start + n)
        hint = max(self.rows_hint or 0, start + n)
        if tm is not None:
            local = rows_in(decimate(hint, FIGURE_FRAMES), chunk)
            self.tfig["h"].append(tm.h[local])
            for fam in self.curves:
                self.tfig[fam].append(tm.dists[fam][local])
        if self.animate:
            local = rows_in(decimate(hint, ANIMATION_FRAMES), chunk)
            a = self.anim
            a["rows"].append(local + start)
            a["frame"].append(np.asarray(sub.poses.frame)[local])
            a["time"].append(np.asarray(sub.poses.time, float)[local])
            a["levels"].append(sub.level_points[local])
            a["tip"].append(np.asarray(sub.poses.tip, float)[local])
            for fam in self.curves:
                a[fam].append(sample_backbones(built[fam], n, min(self.opts.samples, 40))[1][local])


def _level_rows(store: FrameStore, curves: list[str], level_names: list[str]) -> list[dict]:
    """summary_levels.csv (:func:`~phshape.take.metrics.level_rows`) from the store."""
    m = len(level_names)
    acc = {(c, j): Moments() for c in range(len(curves)) for j in range(m)}
    sc = store.schema
    for _, cols in store.blocks([sc.distance(c) for c in curves]):
        for i, c in enumerate(curves):
            d = cols[sc.distance(c)]
            for j in range(m):
                col = d[:, j]
                acc[(i, j)].add(col[np.isfinite(col)])
    return [{"curve": c, "level": lv, "n": int(acc[(i, j)].n),
             "mean_mm": acc[(i, j)].stats()["mean"], "max_mm": acc[(i, j)].stats()["max"]}
            for i, c in enumerate(curves) for j, lv in enumerate(level_names)]


def _status_counts(store: FrameStore, curves: list[str], words: list[str]) -> dict:
    counts = {fam: dict.fromkeys(_COUNTED.values(), 0) for fam in curves}
    sc = store.schema
    for _, c in store.blocks([sc.status(fam) for fam in curves]):
        for fam in curves:
            codes, cnt = np.unique(c[sc.status(fam)], return_counts=True)
            for code, v in zip(codes, cnt):
                key = _COUNTED.get(words[int(code)])
                if key is not None:
                    counts[fam][key] += int(v)
    return counts


@dataclass
class TakeComparison:
    """compare-curves on one take, computed: its tables and the numbers its report needs.

    Made by :func:`compute_take` (no output written); :mod:`phshape.pipeline.compare_report`
    renders it (tables, figures, manifest, report). ``store`` holds the per-frame numbers
    (:class:`~phshape.pipeline.streaming.FrameStore`, schema
    :class:`~phshape.pipeline.streaming.FrameSchema`): on disk in the run's scratch folder for
    the CLI (memory bound), in memory for the Python API.
    """

    name: str
    path: Path
    cfg: object
    curves: list
    level_names: list
    opts: CurveOptions
    chunk_frames: int | None
    animate: bool
    store: FrameStore
    words: list                  # status code -> status word
    summary: list                # summary.csv rows
    paired: list                 # paired.csv rows
    levels: list                 # summary_levels.csv rows
    groups: list                 # identical-curve groups
    headline: str
    counts: dict                 # per curve: ok / no_solution / no_pose frames
    level_missing: dict          # level -> frames where it is missing
    no_pose: dict                # reason -> frames without a pose
    times: dict                  # curve -> µs per posture
    timings: dict                # read, curves_and_distances (s)
    started: float               # perf_counter at the start (the manifest's total time)
    truth_path: Path | None
    has_truth: int               # frames with a truth
    picks: dict                  # the posture figure's postures (best, worst, lose)
    truth_samples: dict          # evenly spread rows of the truth figure (h, per curve)
    anim: dict | None            # the animation's frames
    streamed: bool
    pieces: int

    @property
    def n_frames(self) -> int:
        return self.store.n

    @property
    def n_common(self) -> int:
        return self.summary[0]["n_common"] if self.summary else 0

    def summary_table(self) -> pd.DataFrame:
        """summary.csv as a DataFrame."""
        cols = SUMMARY_COLUMNS + [c for c in TRUTH_SUMMARY_COLUMNS
                                  if self.summary and c in self.summary[0]]
        return frame_table({k: [r[k] for r in self.summary] for k in cols})

    def paired_table(self) -> pd.DataFrame:
        return frame_table({k: [r[k] for r in self.paired] for k in PAIRED_COLUMNS})

    def levels_table(self) -> pd.DataFrame:
        return frame_table({k: [r[k] for r in self.levels] for k in LEVEL_COLUMNS})

    def errors_table(self) -> pd.DataFrame:
        """errors.parquet as a DataFrame (every frame x curve x level: memory grows with the
        take; the CLI writes it block by block instead)."""
        parts = list(error_blocks(self.store, self.curves, self.words, self.level_names))
        return frame_table({k: np.concatenate([b[k] for b in parts]) for k in parts[0]})


def compute_take(path: Path, name: str, config, curves: list[str], opts: CurveOptions,
                 calibration=None, animate: bool = False, chunk_frames: int | None = None,
                 scratch: Path | None = None,
                 run: Run | None = None) -> TakeComparison:
    """Compare the curves on one take: a :class:`TakeComparison`, no output written.

    The take is pulled piece by piece (:func:`~phshape.pipeline.takestream.iter_pieces`); the
    per-frame numbers go to a frame store in ``scratch`` (None: in memory).
    """
    t0 = time.perf_counter()
    progress = run.progress if run is not None else no_progress
    cfg = load_config_for(config, path)
    if not cfg.levels:
        raise InputError(f"{path}: the config has no [[levels]]; compare-curves needs tracked "
                         "levels between base and tip to measure distances.")
    level_names = [lv.name for lv in cfg.levels]
    tpath = truth_path_for(Path(path))
    truth = read_truth(tpath) if tpath is not None else None
    ts = _TakeStream(cfg, curves, opts, calibration, truth, animate, scratch, run)
    source = TakeSource(Path(path), name, cfg)
    for piece in iter_pieces(source, Path(path), name, cfg, chunk_frames):
        ts.rows_hint = source.rows_hint
        ts.process(piece.take, piece.start)
    store = ts.store.seal()
    n = store.n
    anim = _anim_arrays(ts) if animate else None
    whole_take_checks(Path(path), cfg, source.capture, store, truth, source.streamed, anim)
    progress("curves and distances", max(n, 1), max(n, 1))
    times = {fam: 1e6 * ts.seconds[fam] / max(ts.posed[fam], 1) for fam in curves}
    # the take is read while its curves are built: "read" is the rest of that pass
    t_curves = ts.busy
    t_read = time.perf_counter() - t0 - t_curves
    st = summary_stats([store], curves, times, truth is not None)
    lm = dict.fromkeys(level_names, 0)
    has_truth = 0
    sc = store.schema
    for _, c in store.blocks([sc.LEVEL_MISSING] + ([sc.HAS_TRUTH] if truth is not None else [])):
        for j, lv in enumerate(level_names):
            lm[lv] += int(c[sc.LEVEL_MISSING][:, j].sum())
        if truth is not None:
            has_truth += int(c[sc.HAS_TRUTH].sum())
    return TakeComparison(
        name=name, path=Path(path), cfg=cfg, curves=list(curves), level_names=level_names,
        opts=opts, chunk_frames=chunk_frames, animate=animate, store=store, words=ts.words,
        summary=st.rows, paired=st.prows, levels=_level_rows(store, curves, level_names),
        groups=st.groups, headline=headline(st.rows, groups=st.groups),
        counts=_status_counts(store, curves, ts.words), level_missing=lm,
        no_pose=dict(sorted(ts.no_pose.items())), times=times,
        timings={"read": t_read, "curves_and_distances": t_curves}, started=t0,
        truth_path=None if truth is None else truth.path, has_truth=has_truth,
        picks=ts.picks, truth_samples=ts.tfig, anim=anim, streamed=source.streamed,
        pieces=ts.pieces)


def _anim_arrays(ts) -> dict:
    a = ts.anim
    cat = {k: np.concatenate(v) if v else np.zeros(0) for k, v in a.items()}
    return {"frame": cat["frame"], "time": cat["time"], "levels": cat["levels"],
            "tip": cat["tip"], "bbs": {fam: cat[fam] for fam in ts.curves}}


def _closest_h(fc, take, pick: list[int]) -> tuple[np.ndarray, np.ndarray]:
    """``(h, d)`` (len(pick), m): the curve parameter of each level's closest point and its distance."""
    m = len(take.level_names)
    h = np.full((len(pick), m), np.nan)
    d = np.full((len(pick), m), np.nan)
    if fc.curve is None:
        return h, d
    pos = {int(f): j for j, f in enumerate(fc.index)}
    q = np.full((len(fc.index), m, 3), np.nan)
    for i in pick:
        if i in pos:
            q[pos[i]] = take.level_points[i]
    with np.errstate(invalid="ignore"):
        res = fc.curve.closest_point(q)
    ok = np.asarray(fc.curve.status) == "ok"
    for r, i in enumerate(pick):
        if i in pos and ok[pos[i]]:
            h[r], d[r] = np.asarray(res.h)[pos[i]], np.asarray(res.distance)[pos[i]]
    return h, d


def _deviations(take, curves, built, tm, pick) -> list[dict]:
    """Per picked posture: each curve's distance to the truth (or to the levels) against h."""
    out = [dict() for _ in pick]
    for fam in curves:
        hl, dl = _closest_h(built[fam], take, pick)
        for r, i in enumerate(pick):
            if tm is not None and tm.has[i] and np.isfinite(tm.dists[fam][i]).any():
                ok = np.isfinite(tm.h[i]) & np.isfinite(tm.dists[fam][i])
                out[r][fam] = (tm.h[i][ok], tm.dists[fam][i][ok], "truth")
            elif np.isfinite(dl[r]).any():
                ok = np.isfinite(dl[r])
                # the curve interpolates base and tip: zero deviation at h = 0 and h = 1
                h = np.concatenate([[0.0], hl[r][ok], [1.0]])
                d = np.concatenate([[0.0], dl[r][ok], [0.0]])
                o = np.argsort(h)
                out[r][fam] = (h[o], d[o], "levels")
    return out


@dataclass(frozen=True)
class PooledComparison:
    """The takes of one run pooled: summary and paired rows over every posture of every take."""

    summary: list
    paired: list
    groups: list
    headline: str


def pool_takes(stores: list[FrameStore], results: list[dict], curves: list[str]
               ) -> PooledComparison:
    """The combined summary of several takes (their frame stores pooled)."""
    times = {c: float(np.mean([r["times"][c] for r in results])) for c in curves}
    with_truth = all(r["with_truth"] for r in results)
    st = summary_stats(stores, curves, times, with_truth)
    return PooledComparison(st.rows, st.prows, st.groups, headline(st.rows, groups=st.groups))


def compare_curves(takes, config, curves: str | None, opts: CurveOptions, out: Path, *,
                   run: Run | None = None, overwrite: bool = False, calibration=None,
                   figures: FigureOptions | None = None,
                   animate: bool = False, chunk_frames: int | None = None) -> RunResult:
    """Compare curve families on every take; a combined summary when several takes are given.

    ``chunk_frames``: frames with a pose per chunk (``--chunk-frames``; rounded up to a
    multiple of 1024, see :func:`phshape.pipeline.measures.chunk_size`).
    """
    run = run if run is not None else Run("compare-curves")
    names_curves = parse_curves(curves, calibration)
    chunk_size(chunk_frames)  # a bad --chunk-frames is an error before any work
    paths = resolve_takes(takes)
    names = take_names(paths)
    out = Path(out)
    with run.folder(out, overwrite) as tmp:
        single = len(paths) == 1
        jobs = []
        for pth, nm in zip(paths, names):
            d = tmp if single else tmp / nm
            d.mkdir(parents=True, exist_ok=True)
            jobs.append(TakeJob(pth, d, dict(
                path=pth, name=nm, config=config, curves=names_curves, opts=opts, out=d,
                calibration=calibration, figures=figures, animate=animate,
                chunk_frames=chunk_frames)))
        try:
            results = run.over_takes(compare_take, jobs)
            if single:
                head = results[0]["headline"]
            else:
                stores = [FrameStore.open(Path(r["store"])) for r in results]
                pooled = pool_takes(stores, results, names_curves)
                head = report.write_combined(tmp, pooled, results, paths, run)
        finally:   # the takes' frame stores are this run's scratch, never an output
            for job in jobs:
                shutil.rmtree(job.out / SCRATCH, ignore_errors=True)
    total = sum(r["total"] for r in results)
    return RunResult(out=out, takes=[{k: r[k] for k in ("name", "path", "total", "ok", "headline")}
                                     for r in results],
                     counts={"total": total}, headline=head)


