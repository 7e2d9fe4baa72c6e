"""``phshape reconstruct``: the backbone of every frame with one curve family."""

from __future__ import annotations

import shutil
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from phshape.curves import get_family
from phshape.errors import InputError
from phshape.io.outputs import (
    TableWriter,
)
from phshape.io.report import fmt_sig
from phshape.io.truth import read_truth, truth_path_for
from phshape.pipeline import reconstruct_report as report
from phshape.pipeline.common import (
    CurveOptions,
    Run,
    RunResult,
    TakeJob,
    build_curves,
    load_config_for,
    load_take,
    no_progress,
    resolve_takes,
    sample_backbones,
    take_names,
)
from phshape.pipeline.load_model import apply_load
from phshape.pipeline.measures import (
    FIGURE_FRAMES,
    chunk_size,
    marker_distances,
    measure_truth,
    rows_in,
)
from phshape.pipeline.streaming import (
    Column,
    FrameSchema,
    FrameStore,
    Moments,
    median,
    status_codes,
)
from phshape.pipeline.takestream import (
    TakeSource,
    iter_pieces,
    summary_stats,
    truth_columns,
    whole_take_checks,
)
from phshape.plot import FigureOptions
from phshape.plot.animation import MAX_FRAMES as ANIMATION_FRAMES
from phshape.plot.animation import decimate


def shape_columns(fc, take, n: int) -> dict:
    """Columns of shapes.parquet for one family over all frames of a take."""
    p = take.poses
    cols: dict = {
        "frame": np.asarray(p.frame, dtype=np.int64),
        "time": np.asarray(p.time, dtype=float),
        "status": fc.status.astype(str),
        "reason": fc.reason.astype(str),
        "family": np.full(n, fc.family),
        "selection": np.full(n, fc.selection),
    }
    if fc.curve is None:
        for k in ("length_mm", "bending_energy", "total_energy"):
            cols[k] = np.full(n, np.nan)
        return cols
    c = fc.curve
    ok = np.asarray(c.status) == "ok"
    with np.errstate(invalid="ignore"):
        length = np.where(ok, c.length(), np.nan)
        be = np.where(ok, c.bending_energy(), np.nan)
        te = np.where(ok, c.total_energy(), np.nan)
    cols["length_mm"] = fc.per_frame(length)
    cols["bending_energy"] = fc.per_frame(be)
    cols["total_energy"] = fc.per_frame(te)
    if hasattr(c, "tip_tangent_miss_rad"):
        cols["tip_tangent_miss_deg"] = fc.per_frame(np.degrees(np.asarray(c.tip_tangent_miss_rad)))
    cp = np.asarray(c.control_points, dtype=float)
    for i in range(cp.shape[1]):
        for a, axis in enumerate("xyz"):
            cols[f"p{i}_{axis}"] = fc.per_frame(cp[:, i, a])
    for attr in ("phi0", "phi2"):
        if hasattr(c, attr):
            cols[attr] = fc.per_frame(np.asarray(getattr(c, attr), dtype=float))
    return cols


def reconstruct_take(path: Path, name: str, config, family: str, opts: CurveOptions,
                     out: Path, calibration=None, load=None, figures: FigureOptions | None = None,
                     animate: bool = False, chunk_frames: int | None = None,
                     run: Run | None = None) -> dict:
    """Reconstruct one take into ``out`` (a folder that exists). Returns the take's counts.

    ``load``: a :class:`phshape.pipeline.load_model.LoadOptions`; the take's tip pose is then
    the free-load pose and the curves are built from the load model's predicted loaded pose
    (in one chunk: the load model's outputs need the whole take's curves).
    ``chunk_frames``: frames with a pose per chunk (see :func:`phshape.pipeline.measures.chunk_size`);
    the outputs equal a one-chunk run.
    """
    res = compute_take(path, name, config, family, opts, Path(out) / SCRATCH, calibration,
                       load, animate, chunk_frames, run)
    report.write_take(res, Path(out), run.progress if run is not None else no_progress,
                      figures=figures or FigureOptions(), run=run)
    return {"name": name, "path": str(path), **res.counts, "_store": str(res.store.folder),
            "_truth": res.truth_path is not None, "_time": res.time_us,
            "_levels": bool(res.level_names)}


#: The folder (in a take's output folder) of its scratch files while the run lasts.
SCRATCH = ".phshape-scratch"


class _ShapeStream:
    """The chunk loop of one take: shapes.parquet and backbone.parquet (scratch copies) written
    piece by piece, per-frame numbers to a frame store, a few running numbers in memory."""

    def __init__(self, cfg, family, opts, calibration, truth, animate, scratch: Path,
                 level_names: list, keep_curve: bool = False, run: Run | None = None) -> None:
        self.cfg, self.family, self.opts, self.run = cfg, family, opts, run
        self.n_levels = len(level_names)
        self.calibration, self.truth, self.animate = calibration, truth, animate
        self.scratch, self.keep_curve = scratch, keep_curve
        self.rows_hint: int | None = None
        self.store = None
        self.ws = self.wb = None
        self.reset()

    def reset(self) -> None:
        self.close()
        if self.scratch.exists():
            shutil.rmtree(self.scratch)
        self.store = FrameStore(self.scratch / "store", shape_schema(
            self.family, self.n_levels, self.truth is not None))
        self.ws = TableWriter(self.scratch / "shapes.parquet", None)
        self.wb = TableWriter(self.scratch / "backbone.parquet", None)
        self.words: list[str] = []
        self.reasons: Counter = Counter()
        self.seconds, self.posed, self.is_ph, self.pieces = 0.0, 0, True, 0
        self.selection = ""
        self.fc = None
        self.anim: dict = {k: [] for k in ("rows", "frame", "time", "levels", "tip", "bbs")}
        self.tfig: dict = {"h": [], "d": []}

    def close(self) -> None:
        for w in (self.ws, self.wb):
            if w is not None:
                w.close()
        if self.store is not None:
            self.store.close()

    def process(self, sub, start: int) -> None:
        p = sub.poses
        k = len(p.frame)
        fc = build_curves(self.family, sub, self.cfg, self.opts, self.calibration, run=self.run)
        self.is_ph = self.is_ph and getattr(fc.curve, "is_ph", True)
        self.seconds += fc.seconds
        self.posed += len(fc.index)
        self.selection = fc.selection
        if self.keep_curve:
            self.fc = fc
        h, backbones = sample_backbones(fc, k, self.opts.samples)
        c = shape_columns(fc, sub, k)
        self.ws.write(c)
        frames = np.asarray(p.frame, dtype=np.int64)
        ok = np.all(np.isfinite(backbones[:, :, 0]), axis=1)
        bb = backbones[ok]
        self.wb.write({"frame": np.repeat(frames[ok], h.size), "h": np.tile(h, int(ok.sum())),
                       "x": bb[:, :, 0].ravel(), "y": bb[:, :, 1].ravel(),
                       "z": bb[:, :, 2].ravel()})
        del backbones, bb
        self.reasons.update(str(r) or str(s) for s, r in zip(fc.status, fc.reason) if s != "ok")
        built = {self.family: fc}
        valid = np.asarray(p.valid, bool)
        tip = np.asarray(p.tip, float)
        reach = np.full(k, np.nan)
        reach[valid] = np.linalg.norm(tip[valid] - np.asarray(p.base, float)[valid], axis=1)
        lt = getattr(p, "lengths_total", None)
        measured = np.full(k, np.nan)
        if lt is not None and np.any(np.isfinite(lt)):
            with np.errstate(invalid="ignore"):
                measured = np.nanmean(lt, axis=1)
        m = len(sub.level_names)
        sc = self.store.schema
        cols = {sc.FRAME: frames, sc.VALID: valid, sc.TIME_FILE: np.asarray(p.time_file, float),
                "time": np.asarray(p.time, float), sc.TIP: tip, sc.REACH: reach,
                sc.LEVEL_MISSING: ~np.all(np.isfinite(sub.level_points), axis=2),
                "levels": np.asarray(sub.level_points, float).reshape(k, m, 3),
                "has_backbone": ok, "measured": measured,
                sc.status(self.family): status_codes(fc.status, self.words),
                sc.distance(self.family): (marker_distances(built, sub).dists[self.family] if m
                                           else np.zeros((k, 0)))}
        for key in KEPT_COLUMNS:
            cols[key] = np.asarray(c[key], float)
        if self.truth is not None:
            tm = measure_truth(built, sub, self.truth)
            cols.update(truth_columns(sc, self.truth, sub, tm))
            hint = max(self.rows_hint or 0, start + k)
            local = rows_in(decimate(hint, FIGURE_FRAMES), slice(start, start + k))
            self.tfig["h"].append(tm.h[local])
            self.tfig["d"].append(tm.dists[self.family][local])
        self.store.append(cols)
        if self.animate:
            hint = max(self.rows_hint or 0, start + k)
            local = rows_in(decimate(hint, ANIMATION_FRAMES), slice(start, start + k))
            a = self.anim
            a["frame"].append(frames[local])
            a["time"].append(np.asarray(p.time, float)[local])
            a["levels"].append(sub.level_points[local])
            a["tip"].append(tip[local])
            a["bbs"].append(sample_backbones(fc, k, min(self.opts.samples, 40))[1][local])
        self.pieces += 1


#: Columns of shapes.parquet kept in the frame store (report statistics, figures).
KEPT_COLUMNS = ("length_mm", "bending_energy", "total_energy")


def shape_schema(family: str, n_levels: int, truth: bool) -> FrameSchema:
    """The frame store of a reconstructed take: the shared columns of one curve, and the file
    time, tracked level points (m, 3), whether the frame has a backbone, the measured length
    (potentiometers, NaN without) and :data:`KEPT_COLUMNS`."""
    f8 = np.dtype(float).str
    extra = (Column("time", f8, (), "the poses' time, s"),
             Column("levels", f8, (int(n_levels), 3), "tracked level points, mm"),
             Column("has_backbone", np.dtype(bool).str, (), "backbone samples are finite"),
             Column("measured", f8, (), "mean potentiometer length, mm"),
             *(Column(k, f8) for k in KEPT_COLUMNS))
    return FrameSchema((family,), int(n_levels), truth, extra)


def _shape_stats(store: FrameStore, ok_code: int) -> list:
    """The report's shape statistics (min, mean, median, std, max over the frames with a curve)."""
    status = store.schema.status(0)
    rows = []
    for key, label in (("length_mm", "backbone length (mm)"),
                       ("bending_energy", "bending energy ∫κ² ds (1/mm)"),
                       ("total_energy", "total energy ∫(κ²+τ²) ds (1/mm)")):
        def source(key=key):
            for _, c in store.blocks([key, status]):
                v = c[key][c[status] == ok_code]
                yield v[np.isfinite(v)]
        mo = Moments()
        for v in source():
            mo.add(v)
        if mo.n:
            st = mo.stats()
            vals = [st["min"], st["mean"], median(source, mo.n), st["std"], st["max"]]
            rows.append([label] + ([f"{x:.3e}" for x in vals] if "energy" in key
                                   else [fmt_sig(x, 4) for x in vals]))
    return rows


@dataclass
class TakeShapes:
    """reconstruct on one take, computed (:func:`compute_take`): the per-frame numbers in a
    frame store and the shapes / backbone tables as scratch files (``scratch``, both written
    piece by piece, memory bound), and the numbers the report needs;
    :mod:`phshape.pipeline.reconstruct_report` renders it."""

    name: str
    path: Path
    cfg: object
    family: str
    opts: CurveOptions
    chunk_frames: int | None
    animate: bool
    level_names: list
    scratch: Path                 # shapes.parquet, backbone.parquet (scratch copies)
    store: FrameStore
    words: list
    selection: str
    is_ph: bool
    time_us: float                # µs per posture for the curves
    timings: dict
    started: float
    rule: tuple | None            # (rate, offset) of the take's time, or None
    summary: list | None          # summary.csv rows (with levels or a truth)
    shape_rows: list              # the report's shape statistics
    counts: dict                  # total, ok, failed, reasons
    level_missing: dict
    truth_path: Path | None
    has_truth: int
    truth_samples: dict           # h, d of the truth figure's rows
    anim: dict | None
    streamed: bool
    pieces: int
    curves: object = None         # FrameCurves of the whole take (with a load model)
    take: object = None           # the take (with a load model)
    load: object = None           # LoadOptions
    load_ctx: object = None

    @property
    def n_frames(self) -> int:
        return self.store.n


def compute_take(path: Path, name: str, config, family: str, opts: CurveOptions,
                 scratch: Path, calibration=None, load=None, animate: bool = False,
                 chunk_frames: int | None = None, run: Run | None = None) -> TakeShapes:
    """Reconstruct one take into the scratch folder ``scratch``: a :class:`TakeShapes` (no
    output of the run written)."""
    t0 = time.perf_counter()
    cfg = load_config_for(config, path)
    scratch = Path(scratch)
    load_ctx = take = None
    if load is not None:   # the load model (thesis 4.3) predicts the tip pose: the whole take
        take, load_ctx = apply_load(load_take(path, cfg, name), cfg, load, config)
        truth = None
        level_names = list(take.level_names)
        ts = _ShapeStream(cfg, family, opts, calibration, None, animate, scratch, level_names,
                          True, run)
        ts.rows_hint = len(take.poses.frame)
        ts.process(take, 0)
        capture, streamed = None, False
    else:
        level_names = [lv.name for lv in cfg.levels]
        tpath = truth_path_for(Path(path))
        truth = read_truth(tpath) if tpath is not None else None
        ts = _ShapeStream(cfg, family, opts, calibration, truth, animate, scratch,
                          level_names, run=run)
        source = TakeSource(Path(path), name, cfg)
        for piece in iter_pieces(source, Path(path), name, cfg, chunk_frames, exact=True):
            ts.rows_hint = source.rows_hint
            ts.process(piece.take, piece.start)
        capture, streamed = source.capture, source.streamed
    ts.close()
    ts.store.seal()
    store = ts.store
    sc = store.schema
    n = store.n
    anim = None
    if animate:
        cat = {k: np.concatenate(v) for k, v in ts.anim.items() if k != "rows"}
        anim = {"frame": cat["frame"], "time": cat["time"], "levels": cat["levels"],
                "tip": cat["tip"], "bbs": cat["bbs"]}
    rule = whole_take_checks(Path(path), cfg, capture, store, truth, streamed, anim)
    t_curves = time.perf_counter() - t0
    ok_code = ts.words.index("ok") if "ok" in ts.words else -1
    time_us = 1e6 * ts.seconds / max(ts.posed, 1)
    rows = None
    if level_names or truth is not None:
        rows = summary_stats([store], [family], {family: time_us}, truth is not None).rows
    has_truth = 0
    if truth is not None:
        has_truth = sum(int(c[sc.HAS_TRUTH].sum()) for _, c in store.blocks([sc.HAS_TRUTH]))
    status = sc.status(family)
    ok = sum(int(np.sum(c[status] == ok_code)) for _, c in store.blocks([status]))
    counts = {"total": n, "ok": ok, "failed": n - ok, "reasons": dict(ts.reasons.most_common())}
    level_missing = dict.fromkeys(level_names, 0)
    for _, c in store.blocks([sc.LEVEL_MISSING]):
        for j, lv in enumerate(level_names):
            level_missing[lv] += int(c[sc.LEVEL_MISSING][:, j].sum())
    return TakeShapes(
        name=name, path=Path(path), cfg=cfg, family=family, opts=opts,
        chunk_frames=chunk_frames, animate=animate, level_names=level_names, scratch=scratch,
        store=store, words=ts.words, selection=ts.selection, is_ph=ts.is_ph, time_us=time_us,
        timings={"read": 0.0, "curves": t_curves}, started=t0, rule=rule, summary=rows,
        shape_rows=_shape_stats(store, ok_code), counts=counts, level_missing=level_missing,
        truth_path=None if truth is None else truth.path, has_truth=has_truth,
        truth_samples=ts.tfig, anim=anim, streamed=streamed, pieces=ts.pieces,
        curves=ts.fc, take=take, load=load, load_ctx=load_ctx)


def reconstruct(takes, config, family: str, opts: CurveOptions, out: Path, *,
                run: Run | None = None,
                overwrite: bool = False, calibration=None, load=None,
                figures: FigureOptions | None = None, animate: bool = False,
                chunk_frames: int | None = None) -> RunResult:
    """Reconstruct every take; per-take folders when several takes are given.

    ``load``: :class:`phshape.pipeline.load_model.LoadOptions` (``--load-model``); the takes are
    free-load takes and the shapes are built from the predicted loaded tip pose.
    """

    run = run if run is not None else Run("reconstruct")
    get_family(family)  # unknown family -> InputError before any work
    chunk_size(chunk_frames)  # a bad --chunk-frames too
    paths = resolve_takes(takes)
    names = take_names(paths)
    # --- load model ----------------------------------------------------------------------------
    if load is not None:

        if calibration is not None:
            raise InputError("--load-model cannot be combined with --calibration.")
        if load.compare_take is not None and len(paths) != 1:
            raise InputError(f"--compare-take compares one free-load take with one loaded take; "
                             f"{len(paths)} takes given.")
    # --- end load model ------------------------------------------------------------------------
    out = Path(out)
    with run.folder(out, overwrite) as tmp:
        single = len(paths) == 1
        jobs = []
        for pth, nm in zip(paths, names):
            d = tmp if single else tmp / nm
            d.mkdir(parents=True, exist_ok=True)
            jobs.append(TakeJob(pth, d, dict(
                path=pth, name=nm, config=config, family=family, opts=opts, out=d,
                calibration=calibration, load=load, figures=figures, animate=animate,
                chunk_frames=chunk_frames)))
        try:
            results = run.over_takes(reconstruct_take, jobs)
            if not single:
                report.write_combined(tmp, results, family, paths, run)
        finally:   # the takes' scratch files (frame stores), never an output
            for job in jobs:
                shutil.rmtree(job.out / SCRATCH, ignore_errors=True)
    for r in results:
        for k in ("_store", "_truth", "_time", "_levels"):
            r.pop(k)
    total = sum(r["total"] for r in results)
    ok = sum(r["ok"] for r in results)
    headline = f"{ok} of {total} frames reconstructed with {family}"
    # --- load model ----------------------------------------------------------------------------
    if load is not None:
        headline += " from the load model's predicted loaded tip pose"
    # --- end load model ------------------------------------------------------------------------
    return RunResult(out=out, takes=results, counts={"total": total, "ok": ok},
                     headline=headline)


