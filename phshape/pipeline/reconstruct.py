"""``phshape reconstruct``: the backbone of every frame with one curve family."""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from phshape.curves import get_family
from phshape.errors import InputError
from phshape.io.outputs import (
    atomic_write_text,
    file_sha256,
    read_parquet_rows,
    table_writer,
    write_json,
)
from phshape.io.report import Report, command_line, fmt_sig
from phshape.pipeline.common import (
    CurveOptions,
    Progress,
    RunResult,
    build_curves,
    count_reasons,
    load_config_for,
    load_take,
    make_manifest,
    no_progress,
    resolve_takes,
    run_folder,
    run_over_takes,
    sample_backbones,
    take_names,
)
from phshape.pipeline.load_model import apply_load, load_outputs, load_report
from phshape.pipeline.measures import (
    FIGURE_FRAMES,
    MarkerDistances,
    chunk_size,
    frame_chunks,
    load_truth,
    marker_distances,
    measure_truth,
    merge_curves,
    merge_truth,
    rows_in,
    summary_sections,
    summary_table,
    take_rows,
    truth_section,
    write_errors,
    write_latex,
    write_summary,
    write_truth_errors,
)
from phshape.plot import FigureOptions, current_output, figure_output
from phshape.plot import shapes as pshapes
from phshape.plot.animation import MAX_FRAMES as ANIMATION_FRAMES
from phshape.plot.animation import animate_take, decimate
from phshape.plot.compare import truth_error_vs_h
from phshape.take.metrics import posture_means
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
                     animate: bool = False, chunk_frames: int | None = None) -> dict:
    """Reconstruct one take into ``out`` (a folder that exists). Returns the take's counts.

    ``load``: a :class:`phshape.pipeline.load_model.LoadOptions`; the take's tip pose is then
    the free-load pose and the curves are built from the load model's predicted loaded pose
    (in one chunk: the load model's outputs need the whole take's curves).
    ``chunk_frames``: frames with a pose per chunk (see :func:`phshape.pipeline.measures.chunk_size`);
    the outputs equal a one-chunk run.
    """
    with figure_output(figures):
        return _reconstruct_take(path, name, config, family, opts, out, calibration, load, animate,
                                 chunk_frames)


#: Columns of shapes.parquet kept for every frame after its chunk (report statistics, figures).
KEPT_COLUMNS = ("status", "length_mm", "bending_energy", "total_energy")


@dataclass
class _Shapes:
    """What the chunk loop keeps of a take (shapes.parquet and backbone.parquet are written)."""

    fc: object             # FrameCurves of the whole take (its curve object only in one chunk)
    cols: dict             # KEPT_COLUMNS for every frame
    ok_rows: np.ndarray    # (n,) bool: frames with samples in backbone.parquet
    md: object             # MarkerDistances or None
    tm: object             # TruthMeasure or None
    anim: np.ndarray | None  # (rows, S, 3) backbones at the GIF's rows
    anim_rows: np.ndarray | None
    is_ph: bool


def _shape_chunks(take, cfg, family, opts, calibration, truth, out, animate, chunks) -> _Shapes:
    """Curves, shapes.parquet, backbone.parquet, distances and truth, chunk by chunk."""
    n = len(take.poses.frame)
    fig_rows = decimate(n, FIGURE_FRAMES)
    anim_rows = decimate(n, ANIMATION_FRAMES) if animate else None
    parts, cols, ok_rows, dists, tparts, anim = [], {k: [] for k in KEPT_COLUMNS}, [], [], [], []
    is_ph = True
    with table_writer(parquet=out / "shapes.parquet") as ws, \
            table_writer(parquet=out / "backbone.parquet") as wb:
        for rows in chunks:
            sub = take_rows(take, rows)
            k = rows.stop - rows.start
            fc = build_curves(family, sub, cfg, opts, calibration)
            is_ph = is_ph and getattr(fc.curve, "is_ph", True)
            h, backbones = sample_backbones(fc, k, opts.samples)
            c = shape_columns(fc, sub, k)
            ws.write(c)
            frames = np.asarray(sub.poses.frame, dtype=np.int64)
            ok = np.all(np.isfinite(backbones[:, :, 0]), axis=1)
            bb = backbones[ok]
            wb.write({"frame": np.repeat(frames[ok], h.size), "h": np.tile(h, int(ok.sum())),
                      "x": bb[:, :, 0].ravel(), "y": bb[:, :, 1].ravel(),
                      "z": bb[:, :, 2].ravel()})
            for key in KEPT_COLUMNS:
                cols[key].append(c[key])
            ok_rows.append(ok)
            parts.append(fc)
            built = {family: fc}
            if take.level_names:
                dists.append(marker_distances(built, sub).dists[family])
            if truth is not None:
                tparts.append((measure_truth(built, sub, truth), rows_in(fig_rows, rows)))
            if anim_rows is not None:
                anim.append(sample_backbones(fc, k, min(opts.samples, 40))[1][rows_in(anim_rows, rows)])
            del built, backbones, bb, c
    one = len(chunks) == 1
    fc = parts[0] if one else merge_curves(parts, [r.start for r in chunks])
    md = None
    if dists:
        d = np.concatenate(dists)
        md = MarkerDistances({family: d}, {family: posture_means(d)})
    return _Shapes(fc, {k: np.concatenate(v) for k, v in cols.items()}, np.concatenate(ok_rows),
                   md, merge_truth(tparts, [family], None if one else fig_rows),
                   np.concatenate(anim) if anim else None, anim_rows, is_ph)


def _reconstruct_take(path, name, config, family, opts, out, calibration, load, animate,
                      chunk_frames) -> dict:
    t0 = time.perf_counter()
    cfg = load_config_for(config, path)
    take = load_take(path, cfg, name)
    # --- load model (thesis 4.3): predicted loaded tip pose replaces the free-load one -------
    load_ctx = None
    if load is not None:

        take, load_ctx = apply_load(take, cfg, load, config)
    else:
        take = replace(take, capture=None)  # the raw capture is not needed once the poses exist
    # --- end load model ------------------------------------------------------------------------
    t_read = time.perf_counter() - t0
    n = len(take.poses.frame)
    truth = None if load_ctx is not None else load_truth(
        take, float(np.sum(cfg.robot.section_lengths_mm)))
    chunks = ([slice(0, n)] if load_ctx is not None
              else frame_chunks(take.poses.valid, chunk_frames))
    sh = _shape_chunks(take, cfg, family, opts, calibration, truth, out, animate, chunks)
    fc, cols, md, tm = sh.fc, sh.cols, sh.md, sh.tm
    t_curves = time.perf_counter() - t0 - t_read
    frames = np.asarray(take.poses.frame, dtype=np.int64)

    # --- marker distances and ground truth of the chosen curve (as compare-curves) -----------
    built = {family: fc}
    rows = None
    if md is not None:
        write_errors(out, built, take, md)
    if md is not None or tm is not None:
        means = md.means if md is not None else {family: np.full(n, np.nan)}
        rows = summary_table(means, {family: fc.time_per_posture_us},
                             *((tm.mean, tm.max) if tm is not None else ()))
        write_summary(out, rows)
    if tm is not None:
        write_truth_errors(out, take, built, tm)

    figs = out / "figures"
    p = take.poses
    pick = pshapes.shape_picks(sh.ok_rows)
    fig_paths = {
        "shapes": pshapes.shapes_along_take(figs / "shapes_3d.png",
                                            _backbones_at(out, sh.ok_rows, pick, opts.samples),
                                            frames[pick],
                                            take.level_points[pick] if take.level_names else None,
                                            np.asarray(p.tip)[pick], family),
        "workspace": pshapes.workspace(figs / "workspace.png", np.where(p.valid[:, None], p.tip, np.nan),
                                       take.level_points, take.level_names, np.asarray(p.time)),
    }
    lt = getattr(p, "lengths_total", None)
    measured = None
    if lt is not None and np.any(np.isfinite(lt)):
        with np.errstate(invalid="ignore"):
            measured = np.nanmean(lt, axis=1)
    fig_paths["length_energy"] = pshapes.length_energy(
        figs / "length_energy.png", np.asarray(p.time), cols["length_mm"], cols["bending_energy"],
        family, measured, float(np.sum(cfg.robot.section_lengths_mm)))
    if tm is not None:
        fig_paths["truth_h"] = truth_error_vs_h(figs / "truth_error_vs_h.png", tm.h, tm.dists)
    if animate:
        r = sh.anim_rows
        fig_paths["animation"] = animate_take(
            figs / "animation.gif", frames[r], np.asarray(p.time, float)[r], {family: sh.anim},
            take.level_points[r] if take.level_names else None, np.asarray(p.tip, float)[r])
    # --- load model: load_pose.parquet and the comparison with a tracked loaded take ---------
    load_info = None
    if load_ctx is not None:

        load_info = load_outputs(out, load_ctx, fc, take, cfg, opts, family)
    # --- end load model ------------------------------------------------------------------------
    t_total = time.perf_counter() - t0

    counts = count_reasons(fc.status, fc.reason)
    level_missing = {k: int(np.sum(v)) for k, v in getattr(p, "level_missing", {}).items()}
    manifest = make_manifest(
        "reconstruct", cfg, [path],
        {**counts, "levels_missing": level_missing},
        {"read": t_read, "curves": t_curves, "total": t_total,
         "time_per_posture_us": fc.time_per_posture_us},
        {"family": family, **asdict(opts), "chunk_frames": None if load_ctx is not None else chunk_size(chunk_frames),
         "figure_formats": list(current_output().formats),
         "dpi": current_output().dpi, "animate": animate},
    )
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
            from phshape.pipeline.common import resolve_takes

            manifest["inputs"] += [{"path": str(c), "sha256": file_sha256(c)}
                                   for c in resolve_takes([load.compare_take])]
        manifest["load_model"] = {k: v for k, v in load_info.items() if k != "figures"}
    # --- end load model ------------------------------------------------------------------------
    write_json(out / "manifest.json", manifest)
    _write_report(out, take, cfg, fc, cols, counts, level_missing, fig_paths, opts, t_total,
                  load_ctx, load_info, Measured(rows, tm, manifest, sh.is_ph))
    return {"name": name, "path": str(path), **counts,
            "_means": md.means if md is not None else None,
            "_truth": (tm.mean, tm.max) if tm is not None else None,
            "_time": fc.time_per_posture_us}


@dataclass(frozen=True)
class Measured:
    """What the report needs beyond the shapes: summary rows, truth measure, manifest."""

    rows: list | None
    truth: object
    manifest: dict
    is_ph: bool = True     # the curve is PH (length and energy in closed form)


def _backbones_at(out: Path, ok_rows: np.ndarray, pick: np.ndarray, samples: int) -> np.ndarray:
    """(len(pick), samples, 3) backbone samples of the frames ``pick`` (rows with ``ok_rows``),
    read back from the backbone.parquet this run wrote (``samples`` rows per frame, in order)."""
    rank = np.cumsum(ok_rows)[pick] - 1
    at = (rank[:, None] * samples + np.arange(samples)).ravel()
    got = read_parquet_rows(out / "backbone.parquet", at, ["x", "y", "z"])
    return np.stack([got["x"], got["y"], got["z"]], axis=-1).reshape(len(pick), samples, 3)


def _write_report(out, take, cfg, fc, cols, counts, level_missing, figs, opts, seconds,
                  load_ctx=None, load_info=None, measured: Measured | None = None) -> None:
    rep = Report(f"phshape reconstruct: {take.name}")
    # --- load model ----------------------------------------------------------------------------
    if load_ctx is not None:
        rep.paragraph(f"**Loaded manipulation:** shapes from the load model's predicted tip pose "
                      f"for {load_ctx.mass_g:g} g (see the section below), not from the tracked "
                      f"tip pose of this take.")
    # --- end load model ------------------------------------------------------------------------
    ok = cols["status"] == "ok"
    n = counts["total"]
    sel = f", selection `{opts.selection or 'min-energy'}`" if fc.family.startswith("quintic") else ""
    rep.paragraph(
        f"**{counts['ok']} of {n} frames reconstructed** with `{fc.family}`{sel}, tangents scaled "
        f"by `{opts.tangent_scale}`, in {seconds:.2f} s "
        f"({fc.time_per_posture_us:.1f} µs per posture for the curves)" + _distance_sentence(measured)
        + "."
    )
    if counts["failed"]:
        rep.heading("Frames not reconstructed")
        rep.table(["reason", "frames"], [[r, c] for r, c in counts["reasons"].items()], digits=0)
    if any(level_missing.values()):
        rep.paragraph("Tracked levels missing (left out of those frames only): " + ", ".join(
            f"{k}: {v} frames" for k, v in level_missing.items()))
    rep.heading("Shape statistics")
    rows = []
    for key, label in (("length_mm", "backbone length (mm)"),
                       ("bending_energy", "bending energy ∫κ² ds (1/mm)"),
                       ("total_energy", "total energy ∫(κ²+τ²) ds (1/mm)")):
        v = np.asarray(cols[key], dtype=float)[ok]
        v = v[np.isfinite(v)]
        if v.size:
            vals = [v.min(), v.mean(), float(np.median(v)),
                    float(np.std(v, ddof=1)) if v.size > 1 else np.nan, v.max()]
            # energies (1e-3 .. 1e1 1/mm) in scientific notation, lengths with 4 digits
            rows.append([label] + ([f"{x:.3e}" for x in vals] if "energy" in key
                                   else [fmt_sig(x, 4) for x in vals]))
    rep.table(["quantity", "min", "mean", "median", "std", "max"], rows, digits=0)
    if measured is not None and measured.rows and take.level_names:
        summary_sections(rep, measured.rows, None)
    elif measured is not None and measured.truth is not None:
        truth_section(rep, measured.rows)
    if measured is not None and measured.truth is not None:
        tm = measured.truth
        rep.paragraph(f"Ground truth: `{tm.path}`, {int(tm.has.sum())} of {n} frames "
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
    rep.method(METHOD.format(family=fc.family, sel=sel))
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


def reconstruct(takes, config, family: str, opts: CurveOptions, out: Path, *, jobs: int = 1,
                overwrite: bool = False, calibration=None,
                progress: Progress = no_progress, load=None,
                figures: FigureOptions | None = None, animate: bool = False,
                chunk_frames: int | None = None) -> RunResult:
    """Reconstruct every take; per-take folders when several takes are given.

    ``load``: :class:`phshape.pipeline.load_model.LoadOptions` (``--load-model``); the takes are
    free-load takes and the shapes are built from the predicted loaded tip pose.
    """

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
    with run_folder(out, overwrite) as tmp:
        single = len(paths) == 1
        jobs_args = []
        for pth, nm in zip(paths, names):
            d = tmp if single else tmp / nm
            d.mkdir(parents=True, exist_ok=True)
            jobs_args.append((pth, nm, config, family, opts, d, calibration, load, figures,
                              animate, chunk_frames))
        results = run_over_takes(reconstruct_take, jobs_args, jobs, progress)
        if not single:
            _combined(tmp, results, family, paths)
    extras = [{k: r.pop(k) for k in ("_means", "_truth", "_time")} for r in results]
    del extras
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
    if all(r["_means"] is not None for r in results):
        means = {family: np.concatenate([r["_means"][family] for r in results])}
        tr = ()
        if all(r["_truth"] is not None for r in results):
            tr = ({family: np.concatenate([r["_truth"][0][family] for r in results])},
                  {family: np.concatenate([r["_truth"][1][family] for r in results])})
        rows = summary_table(means, {family: float(np.mean([r["_time"] for r in results]))}, *tr)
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
