"""``phshape reconstruct``: the backbone of every frame with one curve family."""

from __future__ import annotations

import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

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
    run_over_takes,
    sample_backbones,
    take_names,
)


def _shape_columns(fc, take, n: int) -> dict:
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
                     out: Path, calibration=None, load=None) -> dict:
    """Reconstruct one take into ``out`` (a folder that exists). Returns the take's counts.

    ``load``: a :class:`phshape.pipeline.load_model.LoadOptions`; the take's tip pose is then
    the free-load pose and the curves are built from the load model's predicted loaded pose.
    """
    from phshape.io.outputs import write_json, write_table
    from phshape.plot import shapes as pshapes

    t0 = time.perf_counter()
    cfg = load_config_for(config, path)
    take = load_take(path, cfg, name)
    # --- load model (thesis 4.3): predicted loaded tip pose replaces the free-load one -------
    load_ctx = None
    if load is not None:
        from phshape.pipeline.load_model import apply_load

        take, load_ctx = apply_load(take, cfg, load, config)
    # --- end load model ------------------------------------------------------------------------
    t_read = time.perf_counter() - t0
    n = len(take.poses.frame)
    fc = build_curves(family, take, cfg, opts, calibration)
    h, backbones = sample_backbones(fc, n, opts.samples)
    t_curves = time.perf_counter() - t0 - t_read

    cols = _shape_columns(fc, take, n)
    write_table(cols, parquet=out / "shapes.parquet")
    frames = np.asarray(take.poses.frame, dtype=np.int64)
    ok_rows = np.all(np.isfinite(backbones[:, :, 0]), axis=1)
    bb = backbones[ok_rows]
    write_table({
        "frame": np.repeat(frames[ok_rows], h.size),
        "h": np.tile(h, int(ok_rows.sum())),
        "x": bb[:, :, 0].ravel(), "y": bb[:, :, 1].ravel(), "z": bb[:, :, 2].ravel(),
    }, parquet=out / "backbone.parquet")

    figs = out / "figures"
    p = take.poses
    fig_paths = {
        "shapes": pshapes.shapes_along_take(figs / "shapes_3d.png", backbones, frames,
                                            take.level_points if take.level_names else None,
                                            p.tip, family),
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
    # --- load model: load_pose.parquet and the comparison with a tracked loaded take ---------
    load_info = None
    if load_ctx is not None:
        from phshape.pipeline.load_model import load_outputs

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
        {"family": family, **asdict(opts)},
    )
    # --- load model: provenance in the manifest -----------------------------------------------
    if load_ctx is not None:
        from phshape.io.outputs import file_sha256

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
                  load_ctx, load_info)
    return {"name": name, "path": str(path), **counts}


def _write_report(out, take, cfg, fc, cols, counts, level_missing, figs, opts, seconds,
                  load_ctx=None, load_info=None) -> None:
    from phshape.io.outputs import atomic_write_text
    from phshape.io.report import Report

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
        f"({fc.time_per_posture_us:.1f} µs per posture for the curves)."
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
            rows.append([label, v.min(), v.mean(), v.max()])
    rep.table(["quantity", "min", "mean", "max"], rows)
    if not getattr(fc.curve, "is_ph", True):
        rep.paragraph("The calibrated curve is not PH: its length and energy are computed by "
                      "Gauss-Legendre quadrature, not the PH closed form.")
    rep.heading("Figures")
    rep.figure(figs["shapes"], "figures/shapes_3d.png", "Shapes along the take, with tracked levels")
    rep.figure(figs["workspace"], "figures/workspace.png", "Workspace covered by the take")
    rep.figure(figs["length_energy"], "figures/length_energy.png", "Backbone length and energy over time")
    # --- load model ----------------------------------------------------------------------------
    if load_ctx is not None:
        from phshape.pipeline.load_model import load_report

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
    rep.bullets(files)
    atomic_write_text(out / "report.md", rep.to_markdown())
    atomic_write_text(out / "report.html", rep.to_html())


def reconstruct(takes, config, family: str, opts: CurveOptions, out: Path, *, jobs: int = 1,
                overwrite: bool = False, calibration=None,
                progress: Progress = no_progress, load=None) -> RunResult:
    """Reconstruct every take; per-take folders when several takes are given.

    ``load``: :class:`phshape.pipeline.load_model.LoadOptions` (``--load-model``); the takes are
    free-load takes and the shapes are built from the predicted loaded tip pose.
    """
    from phshape.curves import get_family
    from phshape.io.outputs import atomic_dir

    get_family(family)  # unknown family -> InputError before any work
    paths = resolve_takes(takes)
    names = take_names(paths)
    # --- load model ----------------------------------------------------------------------------
    if load is not None:
        from phshape.errors import InputError

        if calibration is not None:
            raise InputError("--load-model cannot be combined with --calibration.")
        if load.compare_take is not None and len(paths) != 1:
            raise InputError(f"--compare-take compares one free-load take with one loaded take; "
                             f"{len(paths)} takes given.")
    # --- end load model ------------------------------------------------------------------------
    out = Path(out)
    with atomic_dir(out, overwrite) as tmp:
        single = len(paths) == 1
        jobs_args = []
        for pth, nm in zip(paths, names):
            d = tmp if single else tmp / nm
            d.mkdir(parents=True, exist_ok=True)
            jobs_args.append((pth, nm, config, family, opts, d, calibration, load))
        results = run_over_takes(reconstruct_take, jobs_args, jobs, progress)
    total = sum(r["total"] for r in results)
    ok = sum(r["ok"] for r in results)
    headline = f"{ok} of {total} frames reconstructed with {family}"
    # --- load model ----------------------------------------------------------------------------
    if load is not None:
        headline += " from the load model's predicted loaded tip pose"
    # --- end load model ------------------------------------------------------------------------
    return RunResult(out=out, takes=results, counts={"total": total, "ok": ok},
                     headline=headline)
