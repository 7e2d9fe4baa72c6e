"""``phshape chain``: shapes of a multi-link soft continuum chain (thesis chapter 5).

Reads a take and a chain config (:mod:`phshape.take.chain`), measures every link's end poses and
tracked levels in the capture's world frame (mm), applies the joints (C1: shared point and tangent,
thesis 5.3.1; C0: shared point, each side's own tangent, 5.3.2), builds one minimum-energy quintic
PH curve per link (vectorised over frames) and writes the shapes, the per-link marker-distance
errors (thesis 5.4.2 reports 2.8, 8 and 3.1 mm for arm, rope, arm), figures and a report into an
atomic run folder.

All positions in the outputs are in millimetres in the **capture's world frame** (Motive's, Y up
unless ``[capture] up_axis`` says otherwise): one frame for all links.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from phshape.curves.quintic_ph import ENERGIES, SELECTIONS
from phshape.errors import InputError, UsageError
from phshape.io.outputs import atomic_write_text, write_json, write_table
from phshape.io.report import Report
from phshape.pipeline.common import (
    Progress,
    Run,
    RunResult,
    make_manifest,
    no_progress,
    read_capture,
    resolve_takes,
)
from phshape.plot import FigureOptions
from phshape.plot import chain as pchain
from phshape.take.chain import (
    ChainConfig,
    LinkEnds,
    build_chain,
    joint_continuity,
    load_chain_config,
    resolve_joints,
)
from phshape.take.metrics import level_distances
from phshape.take.poses import end_pose, first_finite, frame_time, level_points, prepare_capture

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ChainOptions:
    """How the link curves are built."""

    tangent_scale: str | None = None      # None: each link's tangent_scale, else "chord"
    selection: str = "min-energy"
    energy: str = "bending"
    samples: int = 50


@dataclass
class ChainData:
    """Measured per-link data of a take (world frame, mm)."""

    frame: np.ndarray                 # (n,)
    time: np.ndarray                  # (n,)
    ends: list                        # LinkEnds per link
    levels: list                      # (n, m_i, 3) per link
    up_axis: str = "y"


def _chain_config_for(config, take: Path) -> ChainConfig:
    if config is not None:
        return load_chain_config(Path(config))
    local = take.parent / "chain.toml"
    if local.exists():
        return load_chain_config(local)
    raise InputError(f"{take}: no --config given and no chain.toml beside the take.")


def measure_chain(capture, cfg: ChainConfig) -> ChainData:
    """End poses and level points of every link in the world frame (vectorised over frames).

    Marker-triangle normals (``markers`` sources) are oriented along the chain: a link's base
    normal toward its first tracked level (else its tip), its tip normal from its last tracked level
    (else its base), as the single-arm poses do.
    """

    cap = prepare_capture(capture, cfg)
    n = cap.n_frames
    ends, levels = [], []
    raw = []
    for link in cfg.links:
        b = end_pose(cap, link.base) if link.base is not None else None
        t = end_pose(cap, link.tip) if link.tip is not None else None
        lv = [level_points(cap, level) for level in link.levels]
        raw.append((b, t, lv))
        levels.append(np.stack(lv, axis=1) if lv else np.zeros((n, 0, 3)))

    # a link whose end comes from a joint takes the neighbour's point for the orientation
    points = []
    for i, (b, t, _) in enumerate(raw):
        bp = b.point if b is not None else (raw[i - 1][1].point if i and raw[i - 1][1] else None)
        tp = t.point if t is not None else (
            raw[i + 1][0].point if i + 1 < len(raw) and raw[i + 1][0] else None)
        points.append((bp, tp))
    for i, (b, t, lv) in enumerate(raw):
        bp, tp = points[i]
        if b is not None and b.needs_orientation:
            ahead = first_finite(lv, tp if tp is not None else np.full((n, 3), np.nan))
            flip = np.einsum("ni,ni->n", b.tangent, ahead - b.point) < 0
            b.tangent[flip] *= -1.0
        if t is not None and t.needs_orientation:
            behind = first_finite(lv[::-1], bp if bp is not None else np.full((n, 3), np.nan))
            flip = np.einsum("ni,ni->n", t.tangent, t.point - behind) < 0
            t.tangent[flip] *= -1.0
        for end in (b, t):
            if end is not None and end.marker_offset is not None:
                rot = np.stack([end.x, np.cross(end.tangent, end.x), end.tangent], axis=2)
                end.point = end.point + rot @ end.marker_offset

        def pt(e):
            if e is None:
                return None, None
            p, tg = e.point.copy(), e.tangent.copy()
            p[e.missing] = np.nan
            tg[e.missing] = np.nan
            return p, tg

        bpt, btg = pt(b)
        tpt, ttg = pt(t)
        ends.append(LinkEnds(bpt, btg, tpt, ttg))
    t_s, _ = frame_time(cap)
    return ChainData(np.asarray(cap.frame, dtype=np.int64), t_s, ends, levels,
                     cfg.capture.up_axis)


def link_tangent_scales(cfg: ChainConfig, opts: ChainOptions) -> list[str]:
    """Per-link tangent scale: --tangent-scale, else the link's ``tangent_scale``, else chord."""
    scales = [opts.tangent_scale or link.tangent_scale or "chord" for link in cfg.links]
    missing = [link.name for link, s in zip(cfg.links, scales, strict=True)
               if s == "length" and link.length_mm is None]
    if missing:
        raise InputError(f"tangent scale 'length' needs length_mm for link(s) "
                         f"{', '.join(missing)} in the chain config.")
    return scales


#: Progress stages of ``chain``, in frames summed over the links.
CURVES_STAGE = "curves (frames)"
MEASURES_STAGE = "measures (frames)"


def _build_links(herm, scales, lengths, opts: ChainOptions, progress: Progress) -> list:
    """:func:`build_chain` one link at a time (the same curves: each link is built on its own),
    with progress in frames summed over the links. Not cut into frame chunks: a batch's size
    changes the last bits of the quintic solution."""
    n = int(herm[0].base.shape[0]) if herm else 0
    total = n * len(herm)
    progress(CURVES_STAGE, 0, total)
    curves = []
    for i, h in enumerate(herm):
        curves += build_chain([h], tangent_scale=[scales[i]], lengths=[lengths[i]],
                              selection=opts.selection, energy=opts.energy)
        progress(CURVES_STAGE, (i + 1) * n, total)
    return curves


def chain_take(path: Path, cfg: ChainConfig, opts: ChainOptions, out: Path,
               progress: Progress = no_progress, *,
               figures: FigureOptions = FigureOptions(), run: Run | None = None) -> dict:
    """Reconstruct one chain take into ``out`` (an existing folder); returns its summary.
    ``figures``: formats and dpi of the figures; ``run``: whose warnings the manifest and the
    report list."""
    run = run if run is not None else Run("chain")

    t0 = time.perf_counter()
    capture = read_capture(path, cfg)
    data = measure_chain(capture, cfg)
    n = data.frame.size
    t_read = time.perf_counter() - t0
    herm = resolve_joints(data.ends, cfg.joints)
    t1 = time.perf_counter()
    scales = link_tangent_scales(cfg, opts)
    curves = _build_links(herm, scales, [lk.length_mm for lk in cfg.links], opts, progress)
    t_curves = time.perf_counter() - t1

    names = list(cfg.link_names)
    h = np.linspace(0.0, 1.0, opts.samples)
    backbones, dists, status = [], [], []
    shape_cols: dict[str, list] = {}
    progress(MEASURES_STAGE, 0, n * len(curves))
    for i, (link, c) in enumerate(zip(cfg.links, curves, strict=True)):
        st = np.asarray(c.status).astype(str)
        ok = st == "ok"
        status.append(st)
        bb = np.asarray(c.evaluate(h), dtype=float)
        bb[~ok] = np.nan
        backbones.append(bb)
        dists.append(level_distances(c, data.levels[i]))
        with np.errstate(invalid="ignore"):
            length = np.where(ok, c.length(), np.nan)
            be = np.where(ok, c.bending_energy(), np.nan)
        cols = {"frame": data.frame, "time": data.time, "link": np.full(n, link.name),
                "link_index": np.full(n, i, dtype=np.int64), "status": st,
                "reason": np.asarray(c.reason).astype(str), "length_mm": length,
                "bending_energy": be}
        cp = np.asarray(c.control_points, dtype=float)
        for k in range(cp.shape[1]):
            for a, axis in enumerate("xyz"):
                cols[f"p{k}_{axis}"] = np.where(ok, cp[:, k, a], np.nan)
        for k, v in cols.items():
            shape_cols.setdefault(k, []).append(np.asarray(v))
        progress(MEASURES_STAGE, (i + 1) * n, n * len(curves))
    gap, angle = joint_continuity(curves)

    write_table({k: np.concatenate(v) for k, v in shape_cols.items()},
                parquet=out / "shapes.parquet")
    bb_cols: dict[str, list] = {k: [] for k in ("frame", "link", "h", "x", "y", "z")}
    for name, bb in zip(names, backbones, strict=True):
        rows = np.all(np.isfinite(bb[:, :, 0]), axis=1)
        k = int(rows.sum())
        bb_cols["frame"].append(np.repeat(data.frame[rows], h.size))
        bb_cols["link"].append(np.full(k * h.size, name))
        bb_cols["h"].append(np.tile(h, k))
        for a, axis in enumerate("xyz"):
            bb_cols[axis].append(bb[rows, :, a].ravel())
    write_table({k: np.concatenate(v) for k, v in bb_cols.items()},
                parquet=out / "backbone.parquet")
    err_cols: dict[str, list] = {k: [] for k in ("frame", "link", "level", "distance_mm")}
    summary_rows = []
    for link, d in zip(cfg.links, dists, strict=True):
        for j, lv in enumerate(link.level_names):
            err_cols["frame"].append(data.frame)
            err_cols["link"].append(np.full(n, link.name))
            err_cols["level"].append(np.full(n, lv))
            err_cols["distance_mm"].append(d[:, j])
        v = d[np.isfinite(d)]
        summary_rows.append({"link": link.name, "n": int(v.size),
                             "mean_mm": float(v.mean()) if v.size else float("nan"),
                             "max_mm": float(v.max()) if v.size else float("nan")})
    empty = np.zeros(0)
    write_table({k: (np.concatenate(v) if v else empty) for k, v in err_cols.items()},
                parquet=out / "errors.parquet", csv=out / "errors.csv")
    write_table({k: np.array([r[k] for r in summary_rows]) for k in ("link", "n", "mean_mm",
                                                                      "max_mm")},
                csv=out / "summary.csv")

    figs = out / "figures"
    fig_paths = {
        "chain": pchain.chain_frames(figs / "chain_3d.png", names, backbones, data.levels,
                                     data.frame, data.up_axis,
                                     [np.asarray(c.control_points, float) for c in curves],
                                     options=figures),
        "errors": pchain.link_errors(figs / "errors.png", names, dists, data.time,
                                     options=figures),
    }
    t_total = time.perf_counter() - t0

    ok_all = np.all(np.stack(status) == "ok", axis=0)
    counts = {"total": int(n), "ok": int(ok_all.sum()), "failed": int(n - ok_all.sum()),
              "per_link_ok": {nm: int(np.sum(st == "ok")) for nm, st in zip(names, status)}}
    not_applied = [link.name for link in cfg.links if link.calibration is not None]
    manifest = make_manifest(
        "chain", cfg, [path], counts,
        {"read": t_read, "curves": t_curves, "total": t_total},
        {**opts.__dict__, "tangent_scales": dict(zip(names, scales, strict=True)),
         "calibration_not_applied": not_applied},
        warnings=run.current_warnings(),
    )
    write_json(out / "manifest.json", manifest)
    _write_report(out, path, cfg, opts, scales, counts, summary_rows, gap, angle, status,
                  fig_paths, not_applied, t_total, run)
    return {"name": path.stem, "path": str(path), **counts, "summary": summary_rows}


def _write_report(out, path, cfg, opts, scales, counts, summary_rows, gap, angle, status, figs,
                  not_applied, seconds, run: Run) -> None:

    rep = Report(f"phshape chain: {cfg.name}")
    rep.paragraph(
        f"**{counts['ok']} of {counts['total']} frames** have a shape for every link of the chain "
        f"({' - '.join(cfg.link_names)}), each a minimum-energy quintic PH curve (selection "
        f"`{opts.selection}`, energy `{opts.energy}`; tangents scaled by "
        + ", ".join(f"`{s}` ({nm})" for nm, s in zip(cfg.link_names, scales, strict=True))
        + "), "
        f"in {seconds:.2f} s. Take: `{path}`. Positions are in mm in the capture's world frame.")
    rep.heading("Marker-distance error per link")
    rep.paragraph("Distance from each tracked level of a link to the closest point of the link's "
                  "curve, over all frames and levels (thesis 5.4.2 reports mean errors of 2.8 mm, "
                  "8 mm and 3.1 mm for CBHA 1, the rope and CBHA 2).")
    rep.table(["link", "distances", "mean (mm)", "max (mm)"],
              [[r["link"], r["n"], r["mean_mm"], r["max_mm"]] for r in summary_rows],
              digits=[0, 0, 2, 2])
    rep.heading("Joints")
    rows = []
    for j, jt in enumerate(cfg.joints):
        g = gap[:, j][np.isfinite(gap[:, j])]
        a = np.degrees(angle[:, j][np.isfinite(angle[:, j])])
        rows.append([f"{jt.previous} → {jt.next}", jt.continuity, jt.point,
                     g.max() if g.size else np.nan, a.mean() if a.size else np.nan,
                     a.max() if a.size else np.nan])
    rep.table(["joint", "continuity", "point from", "max gap (mm)", "mean tangent angle (°)",
               "max tangent angle (°)"], rows, digits=[0, 0, 0, 6, 2, 2])
    rep.paragraph("C1 joints share the point and the tangent (angle 0, thesis 5.3.1); C0 joints "
                  "share the point only, each side keeps its own tangent (5.3.2).")
    bad = {nm: int(np.sum(st != "ok")) for nm, st in zip(cfg.link_names, status)}
    if any(bad.values()):
        rep.paragraph("Frames without a shape, per link: " + ", ".join(
            f"{k}: {v}" for k, v in bad.items()))
    if not_applied:
        rep.paragraph("**Calibration not applied**: the chain config names a calibration for "
                      + ", ".join(f"`{x}`" for x in not_applied)
                      + "; applying per-link calibrations is not implemented yet, so these links "
                      "use the uncalibrated quintic PH curve.")
    rep.heading("Figures")
    rep.figure(figs["chain"], "figures/chain_3d.png",
               "The whole chain in a few frames: curves, control polygons and tracked levels")
    rep.figure(figs["errors"], "figures/errors.png", "Marker-distance error per link")
    rep.heading("Files")
    rep.bullets([
        "`shapes.parquet`: one row per (frame, link): status, length_mm, bending_energy, control "
        "points p0..p5 (mm, world frame)",
        f"`backbone.parquet`: {opts.samples} samples per (frame, link): frame, link, h, x, y, z",
        "`errors.parquet`, `errors.csv`: frame, link, level, distance_mm",
        "`summary.csv`: link, n, mean_mm, max_mm",
        "`manifest.json`: version, resolved config, input hash, counts, timings",
    ])
    rep.provenance_file(out / "manifest.json")
    rep.warnings(run.report_notes())
    atomic_write_text(out / "report.md", rep.to_markdown())
    atomic_write_text(out / "report.html", rep.to_html())


def chain(take, config, out: Path, opts: ChainOptions = ChainOptions(), *,
          overwrite: bool = False, progress: Progress = no_progress,
          figures: FigureOptions | None = None, run: Run | None = None) -> RunResult:
    """``phshape chain TAKE --config chain.toml --out DIR``: one take, one run folder
    (``figures``: formats and dpi of the figures, default PNG at 200 dpi; ``run``: the command's
    run, its output folder and warnings, a new one by default)."""
    run = run if run is not None else Run("chain")

    if opts.selection not in SELECTIONS:
        raise UsageError(f"--selection must be one of {', '.join(SELECTIONS)}, got "
                         f"{opts.selection!r}.")
    if opts.energy not in ENERGIES:
        raise UsageError(f"--energy must be one of {', '.join(ENERGIES)}, got {opts.energy!r}.")
    paths = resolve_takes([take])
    if len(paths) != 1:
        raise InputError(f"{take}: phshape chain reads one take, got {len(paths)}.")
    path = paths[0]
    cfg = _chain_config_for(config, path)
    link_tangent_scales(cfg, opts)
    out = Path(out)
    with run.folder(out, overwrite) as tmp:
        res = chain_take(path, cfg, opts, tmp, progress, figures=figures or FigureOptions(),
                         run=run)
    per = ", ".join(f"{r['link']} {r['mean_mm']:.2f} mm" for r in res["summary"])
    return RunResult(out=out, takes=[res], counts={"total": res["total"], "ok": res["ok"]},
                     headline=f"{res['ok']} of {res['total']} frames: chain of "
                              f"{len(cfg.links)} links; mean marker distance {per}")


__all__ = ["ChainData", "ChainOptions", "chain", "chain_take", "measure_chain"]

