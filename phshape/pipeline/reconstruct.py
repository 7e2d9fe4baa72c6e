"""``phshape reconstruct``: the backbone of every frame with one curve family."""

from __future__ import annotations

import os
import shutil
import time
from collections import Counter
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from phshape.curves import get_family
from phshape.errors import InputError
from phshape.io.atomic import atomic_path
from phshape.io.outputs import (
    TableWriter,
    atomic_write_text,
    file_sha256,
    read_parquet_rows,
    write_json,
)
from phshape.io.report import Report, command_line, fmt_sig
from phshape.io.truth import read_truth, truth_path_for
from phshape.pipeline.common import (
    CurveOptions,
    Run,
    RunResult,
    TakeJob,
    build_curves,
    load_config_for,
    load_take,
    make_manifest,
    resolve_takes,
    sample_backbones,
    take_names,
)
from phshape.pipeline.load_model import apply_load, load_outputs, load_report
from phshape.pipeline.measures import (
    FIGURE_FRAMES,
    chunk_size,
    marker_distances,
    measure_truth,
    rows_in,
    summary_sections,
    truth_section,
    write_latex,
    write_summary,
)
from phshape.pipeline.streaming import FrameStore, Moments, median, status_codes
from phshape.pipeline.takestream import (
    read_stream,
    summary_stats,
    truth_columns,
    whole_take_checks,
    write_store_errors,
    write_store_truth_errors,
)
from phshape.plot import FigureOptions, current_output, figure_output
from phshape.plot import shapes as pshapes
from phshape.plot.animation import MAX_FRAMES as ANIMATION_FRAMES
from phshape.plot.animation import animate_take, decimate
from phshape.plot.compare import truth_error_vs_h
from phshape.version import __version__

METHOD = (
    "Each frame's base and tip poses (base frame: origin at the base backbone point, z along "
    "the base tangent) give G1 Hermite data, and the backbone is the `{family}` curve "
    "interpolating them (thesis ch. 3){sel}. Marker distances are from each tracked level to "
    "the closest point of the curve (safeguarded Newton on a sampled bracket); a posture's error "
    "is the mean over its tracked levels. The PH quintic Hermite interpolants and their free "
    "angles follow Farouki et al. (2008); lengths and energies of PH curves are exact "
    "polynomial integrals (the calibrated curve is not PH: Gauss-Legendre quadrature).")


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
    with figure_output(figures):
        return _reconstruct_take(path, name, config, family, opts, out, calibration, load, animate,
                                 chunk_frames, run)


#: The folder (in a take's output folder) of its scratch files while the run lasts.
SCRATCH = ".phshape-scratch"


class _ShapeStream:
    """The chunk loop of one take: shapes.parquet and backbone.parquet (scratch copies) written
    piece by piece, per-frame numbers to a frame store, a few running numbers in memory."""

    def __init__(self, cfg, family, opts, calibration, truth, animate, scratch: Path,
                 keep_curve: bool = False, run: Run | None = None) -> None:
        self.cfg, self.family, self.opts, self.run = cfg, family, opts, run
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
        self.store = FrameStore(self.scratch / "store")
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
        cols = {"frame": frames, "valid": valid, "tfile": np.asarray(p.time_file, float),
                "time": np.asarray(p.time, float), "tip": tip, "reach": reach,
                "lmiss": ~np.all(np.isfinite(sub.level_points), axis=2),
                "levels": np.asarray(sub.level_points, float).reshape(k, m, 3),
                "okbb": ok, "measured": measured, "s0": status_codes(fc.status, self.words),
                "d0": (marker_distances(built, sub).dists[self.family] if m
                       else np.zeros((k, 0)))}
        for key in KEPT_COLUMNS:
            cols[key] = np.asarray(c[key], float)
        if self.truth is not None:
            tm = measure_truth(built, sub, self.truth)
            cols.update(truth_columns(self.truth, sub, tm, [self.family]))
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


def _publish_shapes(out: Path, scratch: Path, rule) -> None:
    """shapes.parquet from its scratch copy: the same row groups, ``time`` by the take's time
    rule (frame / rate + offset, as :func:`~phshape.take.poses.frame_time`) when it has one."""
    src = scratch / "shapes.parquet"
    if rule is None:
        os.replace(src, out / "shapes.parquet")
        return
    rate, offset = rule
    pf = pq.ParquetFile(src)
    with atomic_path(out / "shapes.parquet") as tmp:
        writer = pq.ParquetWriter(tmp, pf.schema_arrow)
        try:
            for g in range(pf.metadata.num_row_groups):
                t = pf.read_row_group(g)
                frame = t.column("frame").to_numpy()
                i = t.schema.get_field_index("time")
                t = t.set_column(i, t.schema.field(i), pa.array(frame / rate + offset))
                writer.write_table(t)
        finally:
            writer.close()


def _ok_rows_at(store: FrameStore, ranks: np.ndarray) -> np.ndarray:
    """The take rows of the ``ranks``-th frames with a backbone (sorted ranks)."""
    out, seen = [], 0
    for lo, c in store.blocks(["okbb"]):
        idx = np.flatnonzero(c["okbb"])
        sel = ranks[(ranks >= seen) & (ranks < seen + idx.size)] - seen
        out.append(idx[sel] + lo)
        seen += idx.size
    return np.concatenate(out) if out else np.zeros(0, np.int64)


def _shape_stats(store: FrameStore, ok_code: int) -> list:
    """The report's shape statistics (min, mean, median, std, max over the frames with a curve)."""
    rows = []
    for key, label in (("length_mm", "backbone length (mm)"),
                       ("bending_energy", "bending energy ∫κ² ds (1/mm)"),
                       ("total_energy", "total energy ∫(κ²+τ²) ds (1/mm)")):
        def source(key=key):
            for _, c in store.blocks([key, "s0"]):
                v = c[key][c["s0"] == ok_code]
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


def _reconstruct_take(path, name, config, family, opts, out, calibration, load, animate,
                      chunk_frames, run=None) -> dict:
    t0 = time.perf_counter()
    cfg = load_config_for(config, path)
    out = Path(out)
    load_ctx = None
    if load is not None:   # the load model (thesis 4.3) predicts the tip pose: the whole take
        take, load_ctx = apply_load(load_take(path, cfg, name), cfg, load, config)
        truth = None
        level_names = list(take.level_names)
        ts = _ShapeStream(cfg, family, opts, calibration, None, animate, out / SCRATCH, True, run)
        ts.rows_hint = len(take.poses.frame)
        ts.process(take, 0)
        capture, streamed = None, False
    else:
        take = None
        level_names = [lv.name for lv in cfg.levels]
        tpath = truth_path_for(Path(path))
        truth = read_truth(tpath) if tpath is not None else None
        ts = _ShapeStream(cfg, family, opts, calibration, truth, animate, out / SCRATCH, run=run)
        capture, streamed = read_stream(Path(path), name, cfg, ts, chunk_frames, exact=True)
    ts.close()
    ts.store.seal()
    store = ts.store
    n = store.n
    anim = None
    if animate:
        cat = {k: np.concatenate(v) for k, v in ts.anim.items() if k != "rows"}
        anim = {"frame": cat["frame"], "time": cat["time"], "levels": cat["levels"],
                "tip": cat["tip"], "bbs": cat["bbs"]}
    rule = whole_take_checks(Path(path), cfg, capture, store, truth, streamed, anim)
    t_read = 0.0
    t_curves = time.perf_counter() - t0
    ok_code = ts.words.index("ok") if "ok" in ts.words else -1
    time_us = 1e6 * ts.seconds / max(ts.posed, 1)
    _publish_shapes(out, out / SCRATCH, rule)
    os.replace(out / SCRATCH / "backbone.parquet", out / "backbone.parquet")

    # --- marker distances and ground truth of the chosen curve (as compare-curves) -----------
    rows = None
    if level_names:
        write_store_errors(out, store, [family], ts.words, level_names)
    if level_names or truth is not None:
        rows = summary_stats([store], [family], {family: time_us}, truth is not None).rows
        write_summary(out, rows)
    has_truth = 0
    if truth is not None:
        write_store_truth_errors(out, store, [family], ts.words)
        has_truth = sum(int(c["has"].sum()) for _, c in store.blocks(["has"]))

    fig_paths = _shape_figures(out / "figures", store, ts, family, level_names, cfg, rule,
                               anim, opts.samples, out)
    # --- load model: load_pose.parquet and the comparison with a tracked loaded take ---------
    load_info = None
    if load_ctx is not None:

        load_info = load_outputs(out, load_ctx, ts.fc, take, cfg, opts, family)
    # --- end load model ------------------------------------------------------------------------
    t_total = time.perf_counter() - t0

    ok = sum(int(np.sum(c["s0"] == ok_code)) for _, c in store.blocks(["s0"]))
    counts = {"total": n, "ok": ok, "failed": n - ok, "reasons": dict(ts.reasons.most_common())}
    level_missing = dict.fromkeys(level_names, 0)
    for _, c in store.blocks(["lmiss"]):
        for j, lv in enumerate(level_names):
            level_missing[lv] += int(c["lmiss"][:, j].sum())
    manifest = make_manifest(
        "reconstruct", cfg, [path],
        {**counts, "levels_missing": level_missing},
        {"read": t_read, "curves": t_curves, "total": t_total,
         "time_per_posture_us": time_us},
        {"family": family, **asdict(opts), "chunk_frames": None if load_ctx is not None else chunk_size(chunk_frames),
         "figure_formats": list(current_output().formats),
         "dpi": current_output().dpi, "animate": animate},
    )
    manifest["stream"] = {"streamed": streamed, "pieces": ts.pieces}
    if truth is not None:
        manifest["inputs"].append({"path": str(truth.path), "sha256": file_sha256(truth.path)})
    manifest["command_line"] = command_line()
    # --- load model: provenance in the manifest -----------------------------------------------
    if load_ctx is not None:
        manifest["inputs"].append({"path": str(load.model_path),
                                   "sha256": file_sha256(load.model_path)})
        manifest["options"]["load_model"] = {
            "path": str(load.model_path), "mass_g": load_ctx.mass_g,
            "compare_take": None if load.compare_take is None else str(load.compare_take)}
        if load.compare_take is not None:
            manifest["inputs"] += [{"path": str(c), "sha256": file_sha256(c)}
                                   for c in resolve_takes([load.compare_take])]
        manifest["load_model"] = {k: v for k, v in load_info.items() if k != "figures"}
    # --- end load model ------------------------------------------------------------------------
    write_json(out / "manifest.json", manifest)
    info = _TakeInfo(name, family, ts.selection, time_us, _shape_stats(store, ok_code),
                     None if truth is None else (truth.path, has_truth), bool(level_names))
    _write_report(out, info, counts, level_missing, fig_paths, opts, t_total,
                  load_ctx, load_info, Measured(rows, info.truth, manifest, ts.is_ph))
    return {"name": name, "path": str(path), **counts, "_store": str(store.folder),
            "_truth": truth is not None, "_time": time_us, "_levels": bool(level_names)}


@dataclass(frozen=True)
class _TakeInfo:
    """What the report says of the take and its curve."""

    name: str
    family: str
    selection: str
    time_per_posture_us: float
    shape_rows: list       # the shape statistics table
    truth: tuple | None    # (truth path, frames with truth)
    levels: bool           # the take has tracked levels


def _shape_figures(figs: Path, store: FrameStore, ts: _ShapeStream, family: str,
                   level_names: list, cfg, rule, anim, samples: int, out: Path) -> dict:
    """The figures from the store: the 12 shapes read back from backbone.parquet, the
    workspace and length/energy plots over at most FIGURE_FRAMES evenly spread frames."""
    n = store.n
    n_ok = sum(int(c["okbb"].sum()) for _, c in store.blocks(["okbb"]))
    ranks = pshapes.shape_picks(np.ones(n_ok, bool))
    pick = _ok_rows_at(store, ranks)
    frames_at = store.read_rows("frame", pick)
    lv_pick = store.read_rows("levels", pick) if level_names else None
    fig_paths = {"shapes": pshapes.shapes_along_take(
        figs / "shapes_3d.png", _backbones_at(out, ranks, samples), frames_at, lv_pick,
        store.read_rows("tip", pick), family)}
    rows = decimate(n, FIGURE_FRAMES)
    tm = store.read_rows("time", rows)
    if rule is not None:
        tm = store.read_rows("frame", rows) / rule[0] + rule[1]
    valid = store.read_rows("valid", rows)
    tips = store.read_rows("tip", rows)
    levels = store.read_rows("levels", rows) if level_names else None
    fig_paths["workspace"] = pshapes.workspace(figs / "workspace.png",
                                               np.where(valid[:, None], tips, np.nan), levels,
                                               level_names, tm)
    measured = store.read_rows("measured", rows)
    fig_paths["length_energy"] = pshapes.length_energy(
        figs / "length_energy.png", tm, store.read_rows("length_mm", rows),
        store.read_rows("bending_energy", rows), family,
        measured if np.any(np.isfinite(measured)) else None,
        float(np.sum(cfg.robot.section_lengths_mm)))
    if ts.truth is not None:
        fig_paths["truth_h"] = truth_error_vs_h(figs / "truth_error_vs_h.png",
                                                np.concatenate(ts.tfig["h"]),
                                                {family: np.concatenate(ts.tfig["d"])})
    if anim is not None:
        fig_paths["animation"] = animate_take(
            figs / "animation.gif", anim["frame"], anim["time"], {family: anim["bbs"]},
            anim["levels"] if level_names else None, anim["tip"])
    return fig_paths


@dataclass(frozen=True)
class Measured:
    """What the report needs beyond the shapes: summary rows, truth measure, manifest."""

    rows: list | None
    truth: object
    manifest: dict
    is_ph: bool = True     # the curve is PH (length and energy in closed form)


def _backbones_at(out: Path, ranks: np.ndarray, samples: int) -> np.ndarray:
    """(len(ranks), samples, 3) backbone samples of the ``ranks``-th frames with a backbone,
    read back from the backbone.parquet this run wrote (``samples`` rows per frame, in order)."""
    at = (np.asarray(ranks)[:, None] * samples + np.arange(samples)).ravel()
    got = read_parquet_rows(out / "backbone.parquet", at, ["x", "y", "z"])
    return np.stack([got["x"], got["y"], got["z"]], axis=-1).reshape(len(ranks), samples, 3)


def _write_report(out, info: _TakeInfo, counts, level_missing, figs, opts, seconds,
                  load_ctx=None, load_info=None, measured: Measured | None = None) -> None:
    rep = Report(f"phshape reconstruct: {info.name}")
    # --- load model ----------------------------------------------------------------------------
    if load_ctx is not None:
        rep.paragraph(f"**Loaded manipulation:** shapes from the load model's predicted tip pose "
                      f"for {load_ctx.mass_g:g} g (see the section below), not from the tracked "
                      f"tip pose of this take.")
    # --- end load model ------------------------------------------------------------------------
    n = counts["total"]
    sel = f", selection `{opts.selection or 'min-energy'}`" if info.family.startswith("quintic") else ""
    rep.paragraph(
        f"**{counts['ok']} of {n} frames reconstructed** with `{info.family}`{sel}, tangents scaled "
        f"by `{opts.tangent_scale}`, in {seconds:.2f} s "
        f"({info.time_per_posture_us:.1f} µs per posture for the curves)"
        + _distance_sentence(measured) + "."
    )
    if counts["failed"]:
        rep.heading("Frames not reconstructed")
        rep.table(["reason", "frames"], [[r, c] for r, c in counts["reasons"].items()], digits=0)
    if any(level_missing.values()):
        rep.paragraph("Tracked levels missing (left out of those frames only): " + ", ".join(
            f"{k}: {v} frames" for k, v in level_missing.items()))
    rep.heading("Shape statistics")
    rows = info.shape_rows
    rep.table(["quantity", "min", "mean", "median", "std", "max"], rows, digits=0)
    if measured is not None and measured.rows and info.levels:
        summary_sections(rep, measured.rows, None)
    elif measured is not None and measured.truth is not None:
        truth_section(rep, measured.rows)
    if measured is not None and measured.truth is not None:
        rep.paragraph(f"Ground truth: `{measured.truth[0]}`, {measured.truth[1]} of {n} frames "
                      "(`truth_errors.parquet`).")
    elif load_ctx is not None:
        rep.paragraph("A truth.parquet beside the take is not used with --load-model: it is the "
                      "free-load shape, not the loaded one.")
    if measured is not None and not measured.is_ph:
        rep.paragraph("The calibrated curve is not PH: its length and energy are computed by "
                      "Gauss-Legendre quadrature, not the PH closed form.")
    rep.heading("Figures")
    for key, cap in (("shapes", "Shapes along the take, with tracked levels"),
                     ("workspace", "Workspace covered by the take"),
                     ("length_energy", "Backbone length and energy over time"),
                     ("truth_h", "Distance of the true backbone to the curve against h"),
                     ("animation", "The take animated: the backbone and the tracked points")):
        if key in figs:
            rep.figure(figs[key], f"figures/{Path(figs[key]).name}", cap)
    # --- load model ----------------------------------------------------------------------------
    if load_ctx is not None:

        load_report(rep, load_info, load_ctx)
    # --- end load model ------------------------------------------------------------------------
    rep.heading("Files")
    files = ["`shapes.parquet`: one row per frame (status, length, energies, control points)",
             f"`backbone.parquet`: {opts.samples} samples per frame (frame, h, x, y, z; mm, base frame)",
             "`manifest.json`: version, resolved config, input hashes, counts, timings"]
    # --- load model ----------------------------------------------------------------------------
    if load_ctx is not None:
        files.append("`load_pose.parquet`: per frame: free-load, predicted (and tracked) tip "
                     "pose, errors and marker distances")
    # --- end load model ------------------------------------------------------------------------
    if measured is not None and measured.rows:
        files += ["`errors.parquet`, `errors.csv`: frame, curve, level, distance_mm, status",
                  "`summary.csv`, `summary.tex`: the compare-curves columns for this curve"]
    if measured is not None and measured.truth is not None:
        files.append("`truth_errors.parquet`: frame, curve, mean_mm, max_mm (distance of the "
                     "true backbone samples to the curve), status")
    rep.bullets(files)
    rep.method(METHOD.format(family=info.family, sel=sel))
    if measured is not None:
        rep.provenance(measured.manifest)
        if measured.rows:
            write_latex(out, rep, measured.rows, None)
    atomic_write_text(out / "report.md", rep.to_markdown())
    atomic_write_text(out / "report.html", rep.to_html())


def _distance_sentence(measured: Measured | None) -> str:
    if measured is None or not measured.rows or not np.isfinite(measured.rows[0]["mean_mm"]):
        return ""
    r = measured.rows[0]
    s = (f"; mean marker distance {fmt_sig(r['mean_mm'])} mm (median {fmt_sig(r['median_mm'])}, "
         f"p95 {fmt_sig(r['p95_mm'])} mm) over {r['n_postures']} postures")
    if "truth_mean_mm" in r:
        s += f"; mean distance to the ground truth {fmt_sig(r['truth_mean_mm'])} mm"
    return s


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
                _combined(tmp, results, family, paths)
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


def _combined(tmp: Path, results: list[dict], family: str, paths) -> None:
    """Several takes: a combined summary.csv/.tex and index.html/report.md linking each take."""
    rep = Report(f"phshape reconstruct: {len(results)} takes with {family}")
    total = sum(r["total"] for r in results)
    ok = sum(r["ok"] for r in results)
    rep.paragraph(f"**{ok} of {total} frames reconstructed with {family} over {len(results)} "
                  "takes.**")
    rows = None
    if all(r["_levels"] for r in results):
        stores = [FrameStore.open(Path(r["_store"])) for r in results]
        rows = summary_stats(stores, [family],
                             {family: float(np.mean([r["_time"] for r in results]))},
                             all(r["_truth"] for r in results)).rows
        write_summary(tmp, rows)
        summary_sections(rep, rows, None, " of all takes (pooled)")
    rep.heading("Takes")
    rep.table(["take", "frames", "reconstructed", "report"],
              [[r["name"], r["total"], r["ok"], f"{r['name']}/report.html"] for r in results],
              digits=0)
    rep.bullets([f"[{r['name']}]({r['name']}/report.md): {r['ok']} of {r['total']} frames"
                 for r in results])
    rep.method(METHOD.format(family=family, sel="") + " Per-posture values of all takes are "
               "pooled before the statistics.")
    rep.provenance({"phshape_version": __version__, "command": "reconstruct",
                    "command_line": command_line(),
                    "config": {"path": "per take (see each take's report)", "resolved": {}},
                    "inputs": [{"path": str(p), "sha256": file_sha256(p)} for p in paths]})
    if rows:
        write_latex(tmp, rep, rows, None)
    html = rep.to_html()
    atomic_write_text(tmp / "report.md", rep.to_markdown())
    atomic_write_text(tmp / "report.html", html)
    atomic_write_text(tmp / "index.html", html)
