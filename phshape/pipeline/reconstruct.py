"""``phshape reconstruct``: the backbone of every frame with one curve family."""

from __future__ import annotations

import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

from phshape.pipeline import (
    CurveOptions,
    Progress,
    RunResult,
    _count_reasons,
    _manifest,
    _noop,
    _sample_backbones,
    build_curves,
    load_config_for,
    load_take,
    resolve_takes,
    run_over_takes,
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
                     out: Path, calibration=None) -> dict:
    """Reconstruct one take into ``out`` (a folder that exists). Returns the take's counts."""
    from phshape.io.outputs import write_json, write_table
    from phshape.plot import shapes as pshapes

    t0 = time.perf_counter()
    cfg = load_config_for(config, path)
    take = load_take(path, cfg, name)
    t_read = time.perf_counter() - t0
    n = len(take.poses.frame)
    fc = build_curves(family, take, cfg, opts, calibration)
    h, backbones = _sample_backbones(fc, n, opts.samples)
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
    t_total = time.perf_counter() - t0

    counts = _count_reasons(fc.status, fc.reason)
    level_missing = {k: int(np.sum(v)) for k, v in getattr(p, "level_missing", {}).items()}
    manifest = _manifest(
        "reconstruct", cfg, [path],
        {**counts, "levels_missing": level_missing},
        {"read": t_read, "curves": t_curves, "total": t_total,
         "time_per_posture_us": fc.time_per_posture_us},
        {"family": family, **asdict(opts)},
    )
    write_json(out / "manifest.json", manifest)
    _write_report(out, take, cfg, fc, cols, counts, level_missing, fig_paths, opts, t_total)
    return {"name": name, "path": str(path), **counts}


def _write_report(out, take, cfg, fc, cols, counts, level_missing, figs, opts, seconds) -> None:
    from phshape.io.outputs import atomic_write_text
    from phshape.report import Report

    rep = Report(f"phshape reconstruct: {take.name}")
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
    if fc.family == "quintic-ph-cal":
        rep.paragraph("The calibrated curve is not PH: its length and energy are computed by "
                      "Gauss-Legendre quadrature, not the PH closed form.")
    rep.heading("Figures")
    rep.figure(figs["shapes"], "figures/shapes_3d.png", "Shapes along the take, with tracked levels")
    rep.figure(figs["workspace"], "figures/workspace.png", "Workspace covered by the take")
    rep.figure(figs["length_energy"], "figures/length_energy.png", "Backbone length and energy over time")
    rep.heading("Files")
    rep.bullets(["`shapes.parquet`: one row per frame (status, length, energies, control points)",
                 f"`backbone.parquet`: {opts.samples} samples per frame (frame, h, x, y, z; mm, base frame)",
                 "`manifest.json`: version, resolved config, input hashes, counts, timings"])
    atomic_write_text(out / "report.md", rep.to_markdown())
    atomic_write_text(out / "report.html", rep.to_html())


def reconstruct(takes, config, family: str, opts: CurveOptions, out: Path, *, jobs: int = 1,
                overwrite: bool = False, calibration=None,
                progress: Progress = _noop) -> RunResult:
    """Reconstruct every take; per-take folders when several takes are given."""
    from phshape.curves import get_family
    from phshape.io.outputs import atomic_dir

    if family != "quintic-ph-cal":
        get_family(family)  # unknown family -> InputError before any work
    paths = resolve_takes(takes)
    names = take_names(paths)
    out = Path(out)
    with atomic_dir(out, overwrite) as tmp:
        single = len(paths) == 1
        jobs_args = []
        for pth, nm in zip(paths, names):
            d = tmp if single else tmp / nm
            d.mkdir(parents=True, exist_ok=True)
            jobs_args.append((pth, nm, config, family, opts, d, calibration))
        results = run_over_takes(reconstruct_take, jobs_args, jobs, progress)
    total = sum(r["total"] for r in results)
    ok = sum(r["ok"] for r in results)
    return RunResult(out=out, takes=results, counts={"total": total, "ok": ok},
                     headline=f"{ok} of {total} frames reconstructed with {family}")
