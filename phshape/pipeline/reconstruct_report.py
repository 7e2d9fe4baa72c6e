"""Rendering reconstruct: the tables, figures, manifest and report of a computed take.

:func:`write_take` publishes a :class:`~phshape.pipeline.reconstruct.TakeShapes` (made by
:func:`~phshape.pipeline.reconstruct.compute_take`) into a take's output folder: shapes.parquet
and backbone.parquet from their scratch copies, errors / summary / truth errors from the frame
store, the figures, the load model's outputs, the manifest and the report. :func:`write_combined`
the combined report of several takes.
"""

from __future__ import annotations

import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from phshape.curves import get_family
from phshape.io.atomic import atomic_path
from phshape.io.outputs import atomic_write_text, file_sha256, read_parquet_rows, write_json
from phshape.io.report import Report, command_line, fmt_sig
from phshape.pipeline.common import Progress, make_manifest, no_progress, resolve_takes
from phshape.pipeline.load_model import load_outputs, load_report
from phshape.pipeline.measures import (
    FIGURE_FRAMES,
    chunk_size,
    summary_sections,
    truth_section,
    write_latex,
    write_summary,
)
from phshape.pipeline.run import Run
from phshape.pipeline.streaming import FrameStore
from phshape.pipeline.takestream import (
    summary_stats,
    write_store_errors,
    write_store_truth_errors,
)
from phshape.plot import FigureOptions
from phshape.plot import shapes as pshapes
from phshape.plot.animation import animate_take, decimate
from phshape.plot.compare import truth_error_vs_h
from phshape.version import __version__

if TYPE_CHECKING:
    from phshape.pipeline.reconstruct import TakeShapes

METHOD = (
    "Each frame's base and tip poses (base frame: origin at the base backbone point, z along "
    "the base tangent) give G1 Hermite data, and the backbone is the `{family}` curve "
    "interpolating them (thesis ch. 3){sel}. Marker distances are from each tracked level to "
    "the closest point of the curve (safeguarded Newton on a sampled bracket); a posture's error "
    "is the mean over its tracked levels. The PH quintic Hermite interpolants and their free "
    "angles follow Farouki et al. (2008); lengths and energies of PH curves are exact "
    "polynomial integrals (the calibrated curve is not PH: Gauss-Legendre quadrature).")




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
    for lo, c in store.blocks(["has_backbone"]):
        idx = np.flatnonzero(c["has_backbone"])
        sel = ranks[(ranks >= seen) & (ranks < seen + idx.size)] - seen
        out.append(idx[sel] + lo)
        seen += idx.size
    return np.concatenate(out) if out else np.zeros(0, np.int64)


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


def _shape_figures(figs: Path, store: FrameStore, ts: TakeShapes, family: str,
                   level_names: list, cfg, rule, anim, samples: int, out: Path,
                   progress: Progress = no_progress, *,
                   figures: FigureOptions = FigureOptions()) -> dict:
    """The figures from the store: the 12 shapes read back from backbone.parquet, the
    workspace and length/energy plots over at most FIGURE_FRAMES evenly spread frames."""
    n = store.n
    n_ok = sum(int(c["has_backbone"].sum()) for _, c in store.blocks(["has_backbone"]))
    ranks = pshapes.shape_picks(np.ones(n_ok, bool))
    pick = _ok_rows_at(store, ranks)
    frames_at = store.read_rows("frame", pick)
    lv_pick = store.read_rows("levels", pick) if level_names else None
    fig_paths = {"shapes": pshapes.shapes_along_take(
        figs / "shapes_3d.png", _backbones_at(out, ranks, samples), frames_at, lv_pick,
        store.read_rows("tip", pick), family, options=figures)}
    rows = decimate(n, FIGURE_FRAMES)
    tm = store.read_rows("time", rows)
    if rule is not None:
        tm = store.read_rows("frame", rows) / rule[0] + rule[1]
    valid = store.read_rows("valid", rows)
    tips = store.read_rows("tip", rows)
    levels = store.read_rows("levels", rows) if level_names else None
    fig_paths["workspace"] = pshapes.workspace(figs / "workspace.png",
                                               np.where(valid[:, None], tips, np.nan), levels,
                                               level_names, tm, options=figures)
    measured = store.read_rows("measured", rows)
    fig_paths["length_energy"] = pshapes.length_energy(
        figs / "length_energy.png", tm, store.read_rows("length_mm", rows),
        store.read_rows("bending_energy", rows), family,
        measured if np.any(np.isfinite(measured)) else None,
        float(np.sum(cfg.robot.section_lengths_mm)), options=figures)
    if ts.truth_path is not None:
        fig_paths["truth_h"] = truth_error_vs_h(figs / "truth_error_vs_h.png",
                                                np.concatenate(ts.truth_samples["h"]),
                                                {family: np.concatenate(ts.truth_samples["d"])},
                                                options=figures)
    if anim is not None:
        fig_paths["animation"] = animate_take(
            figs / "animation.gif", anim["frame"], anim["time"], {family: anim["bbs"]},
            anim["levels"] if level_names else None, anim["tip"], progress=progress)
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
                  load_ctx=None, load_info=None, measured: Measured | None = None, *,
                  run: Run) -> None:
    rep = Report(f"phshape reconstruct: {info.name}")
    # --- load model ----------------------------------------------------------------------------
    if load_ctx is not None:
        rep.paragraph(f"**Loaded manipulation:** shapes from the load model's predicted tip pose "
                      f"for {load_ctx.mass_g:g} g (see the section below), not from the tracked "
                      f"tip pose of this take.")
    # --- end load model ------------------------------------------------------------------------
    n = counts["total"]
    sel = (f", selection `{opts.selection or 'min-energy'}`"
           if "selection" in get_family(info.family).OPTIONS else "")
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
    rep.warnings(run.report_notes())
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


def write_take(res: TakeShapes, out: Path, progress: Progress = no_progress, *,
               figures: FigureOptions = FigureOptions(), run: Run | None = None) -> None:
    """The take's outputs in ``out`` (figures in the formats and dpi of ``figures``); the
    manifest and the report list ``run``'s warnings (of the take being written)."""
    run = run if run is not None else Run("reconstruct")
    store, family, level_names, cfg, opts = res.store, res.family, res.level_names, res.cfg, \
        res.opts
    _publish_shapes(out, res.scratch, res.rule)
    os.replace(res.scratch / "backbone.parquet", out / "backbone.parquet")
    # --- marker distances and ground truth of the chosen curve (as compare-curves) -----------
    if level_names:
        write_store_errors(out, store, [family], res.words, level_names)
    if res.summary is not None:
        write_summary(out, res.summary)
    if res.truth_path is not None:
        write_store_truth_errors(out, store, [family], res.words)
    fig_paths = _shape_figures(out / "figures", store, res, family, level_names, cfg, res.rule,
                               res.anim, opts.samples, out, progress, figures=figures)
    # --- load model: load_pose.parquet and the comparison with a tracked loaded take ---------
    load, load_ctx, load_info = res.load, res.load_ctx, None
    if load_ctx is not None:
        load_info = load_outputs(out, load_ctx, res.curves, res.take, cfg, opts, family,
                                 figures=figures)
    # --- end load model ------------------------------------------------------------------------
    t_total = time.perf_counter() - res.started
    counts = res.counts
    manifest = make_manifest(
        "reconstruct", cfg, [res.path],
        {**counts, "levels_missing": res.level_missing},
        {**res.timings, "total": t_total, "time_per_posture_us": res.time_us},
        {"family": family, **asdict(opts),
         "chunk_frames": None if load_ctx is not None else chunk_size(res.chunk_frames),
         "figure_formats": list(figures.formats),
         "dpi": figures.dpi, "animate": res.animate},
        warnings=run.current_warnings(),
    )
    manifest["stream"] = {"streamed": res.streamed, "pieces": res.pieces}
    if res.truth_path is not None:
        manifest["inputs"].append({"path": str(res.truth_path),
                                   "sha256": file_sha256(res.truth_path)})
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
    info = _TakeInfo(res.name, family, res.selection, res.time_us, res.shape_rows,
                     None if res.truth_path is None else (res.truth_path, res.has_truth),
                     bool(level_names))
    _write_report(out, info, counts, res.level_missing, fig_paths, opts, t_total,
                  load_ctx, load_info, Measured(res.summary, info.truth, manifest, res.is_ph),
                  run=run)


def write_combined(tmp: Path, results: list[dict], family: str, paths, run: Run) -> None:
    """Several takes: a combined summary.csv/.tex and index.html/report.md linking each take
    (with ``run``'s report notes: takes processed and failed, the batch's warnings)."""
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
    rep.warnings(run.report_notes())
    html = rep.to_html()
    atomic_write_text(tmp / "report.md", rep.to_markdown())
    atomic_write_text(tmp / "report.html", html)
    atomic_write_text(tmp / "index.html", html)
