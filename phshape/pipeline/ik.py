"""``phshape ik`` on one take: tube lengths from each tip pose against the measured lengths (thesis
Tables 4.1, 4.2; Figs. 4.7-4.9), for the CBHA layout (:func:`ik_take`) and N-section arms
(:func:`ik_take_sections`)."""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np

from phshape.io.outputs import (
    atomic_write_text,
    table_writer,
    write_json,
    write_table,
)
from phshape.io.report import Report
from phshape.kinematics import (
    get_ik_method,
)
from phshape.pipeline.common import (
    CurveOptions,
    Progress,
    Run,
    make_manifest,
    no_progress,
)
from phshape.pipeline.kinematics_base import (
    DEFAULT_METHODS,
    DEFAULT_METHODS_SECTIONS,
    IK_STAGE,
    IK_SUMMARY,
    ROD_NOTE,
    THESIS_IK,
    TUBES,
    FrameProgress,
    arm_layout,
    cbha_robot,
    check_methods,
    col_err_rows,
    config_with_lengths,
    err_rows,
    load_sections,
    load_with_lengths,
    method_kwargs,
    method_label,
    rod_caveat,
    solve_spans,
    truth_columns,
    truth_lengths,
)
from phshape.pipeline.measures import chunk_size, frame_chunks
from phshape.plot import FigureOptions
from phshape.plot import kinematics as pk

#: Per-frame extra columns of the CBHA IK methods, with the fill value of the rows without them.
IK_EXTRAS = (("junction_source", ""), ("iterations", -1), ("converged", False))


def _ik_whole_take(m: str, pcc_options: dict | None) -> bool:
    """Methods solved on the whole take at once: their warm start follows the trajectory.

    ``rod`` (its default warm start is solved along the take) and ``pcc-nr --pcc-start
    sequential`` (each frame starts from the previous one's solution); every other method solves
    each frame on its own, so it runs chunk by chunk.
    """
    return m == "rod" or (m == "pcc-nr" and (pcc_options or {}).get("warm_start") == "sequential")


def _ik_kwargs(m: str, cfg, opts: CurveOptions, p, idx, junction, pcc_options, rod_options,
               hybrid_model, progress) -> dict:
    """Options of IK method ``m`` for the frames ``idx`` (``junction``: their tracked junctions)."""
    if m == "ph":
        kw = {"junction": junction, "selection": opts.selection or "min-energy",
              "energy": opts.energy, "tangent_scale": opts.tangent_scale}
        if opts.tangent_scale == "length":
            # the nominal length: the potentiometers are what IK is compared with
            kw["length"] = np.full(idx.size, float(np.sum(cfg.robot.section_lengths_mm)))
        return kw
    if m == "pcc-nr":
        return dict(pcc_options or {})
    kw = method_kwargs(m, cfg, idx, p, rod_options, hybrid_model, "ik", progress)
    if m == "rod" and kw.pop("use_junction", True):
        kw["junction"] = junction
    if m == "hybrid":
        kw["junction"] = junction
    return kw


@dataclasses.dataclass
class _IKEstimate:
    """One IK method's per-frame outputs over the take (6 lengths, status, extras) and its time."""

    lengths: np.ndarray     # (n, 6) L1..L3, l1..l3; NaN where the frame has no pose
    status: np.ndarray      # (n,) str
    extra: dict             # column -> (n,) array (IK_EXTRAS)
    seconds: float = 0.0

    @classmethod
    def empty(cls, n: int) -> _IKEstimate:
        return cls(np.full((n, 6), np.nan), np.full(n, "no-pose", dtype=object), {})

    def fill(self, sol, idx: np.ndarray) -> None:
        """Store the solution ``sol`` of the frames ``idx`` (rows of the take)."""
        n = self.status.size
        self.lengths[idx] = np.concatenate([sol.total, sol.section1], axis=1)
        self.status[idx] = np.asarray(sol.status, dtype=object)
        r = sol.result
        if getattr(r, "junction_source", None) is not None:
            self.extra.setdefault("junction_source", np.full(n, "", dtype=object))[idx] = \
                np.asarray(r.junction_source, dtype=object)
        if hasattr(r, "iterations"):
            self.extra.setdefault("iterations", np.full(n, -1, dtype=np.int64))[idx] = \
                np.asarray(r.iterations)
        if hasattr(r, "converged"):
            self.extra.setdefault("converged", np.zeros(n, dtype=bool))[idx] = \
                np.asarray(r.converged)

    def finish(self) -> None:
        self.status = self.status.astype(str)
        if "junction_source" in self.extra:
            self.extra["junction_source"] = self.extra["junction_source"].astype(str)


def _ik_method(m: str, cfg, opts: CurveOptions, p, idx, junction, robot, spans, pcc_options,
               rod_options, hybrid_model, progress, frames: FrameProgress | None = None
               ) -> _IKEstimate:
    """IK method ``m`` on the frames ``idx``, chunk by chunk (``spans``: position ranges of idx)."""
    meth = get_ik_method(m)
    est = _IKEstimate.empty(len(p.frame))
    if _ik_whole_take(m, pcc_options):
        spans = [slice(0, idx.size)]
    for s in spans:
        sel = idx[s]
        kw = _ik_kwargs(m, cfg, opts, p, sel, None if junction is None else junction[s],
                        pcc_options, rod_options, hybrid_model, progress)
        s0 = time.perf_counter()
        sol = meth.solve(p.base[sel], p.base_tangent[sel], p.tip[sel], p.tip_tangent[sel], robot,
                         **kw)
        est.seconds += time.perf_counter() - s0
        est.fill(sol, sel)
        if frames is not None:
            frames.add(sel.size)
    est.finish()
    return est


def _write_lengths(path: Path, frames, methods, est: dict, measured, times, chunks) -> None:
    """lengths.parquet: one row per frame and method, then the measurement (method-major), written
    chunk by chunk as row groups; per-method extras get their fill value where a method has none."""
    keys = [(k, fill) for k, fill in IK_EXTRAS if any(k in est[m].extra for m in methods)]
    meas_status = np.where(np.all(np.isfinite(measured[:, :3]), axis=1), "ok", "missing")
    with table_writer(parquet=path) as w:
        for m in [*methods, "measured"]:
            for r in chunks:
                k_rows = r.stop - r.start
                lengths = measured if m == "measured" else est[m].lengths
                block = {"frame": frames[r], "method": np.full(k_rows, m)}
                for k, tube in enumerate(TUBES):
                    block[tube] = lengths[r, k]
                block["status"] = meas_status[r] if m == "measured" else est[m].status[r]
                block["time_us"] = np.full(k_rows, np.nan if m == "measured" else times[m])
                for key, fill in keys:
                    x = {} if m == "measured" else est[m].extra
                    block[key] = x[key][r] if key in x else np.full(k_rows, fill)
                w.write(block)


def ik_take(path: Path, name: str, config, methods: list[str], opts: CurveOptions, out: Path,
            lengths_file=None, pcc_options: dict | None = None, rod_options: dict | None = None,
            hybrid_model=None, chunk_frames: int | None = None,
            progress: Progress = no_progress, run: Run | None = None,
            figures: FigureOptions | None = None) -> dict:
    """IK on one take: lengths.parquet, summary.csv, figures (formats and dpi of ``figures``),
    report.

    Methods that solve each frame on its own run on chunks of ``chunk_frames`` frames with a pose
    (``--chunk-frames``; :func:`phshape.pipeline.measures.frame_chunks`): only the six lengths,
    the status and the extras of each frame outlive a chunk, and the outputs equal a one-chunk
    run. ``rod`` and ``pcc-nr --pcc-start sequential`` run on the whole take (their warm start
    follows the trajectory).
    """
    t0 = time.perf_counter()
    progress = run.progress if run is not None else progress
    run = run if run is not None else Run("ik")
    figures = figures or FigureOptions()
    if arm_layout(config_with_lengths(config, path, lengths_file)) is not None:
        return ik_take_sections(path, name, config, methods, opts, out, lengths_file,
                                pcc_options, progress, chunk_frames, figures=figures, run=run)
    methods = methods or DEFAULT_METHODS["ik"]
    cfg, take = load_with_lengths(path, name, config, lengths_file)
    p = take.poses
    n = len(p.frame)
    frames = np.asarray(p.frame, dtype=np.int64)
    measured = np.concatenate([p.lengths_total, p.lengths_section1 if p.lengths_section1 is not None
                               else np.full((n, 3), np.nan)], axis=1)
    robot = cbha_robot(cfg)
    valid = np.asarray(p.valid, bool)
    idx = np.flatnonzero(valid)
    chunks = frame_chunks(valid, chunk_frames)
    spans = solve_spans(valid, idx, chunk_frames)
    junction = None
    if cfg.junction_level is not None and cfg.junction_level in take.level_names:
        junction = take.level_points[idx, take.level_names.index(cfg.junction_level)]
    if "hybrid" in methods and "hybrid-lj" not in methods and junction is not None:
        # report both hybrid variants: tracked junction and the learned tip -> junction network
        methods = [*methods, "hybrid-lj"]
    sols: dict[str, _IKEstimate] = {}
    count = FrameProgress(progress, IK_STAGE, len(methods) * idx.size)
    for m in methods:
        sols[m] = _ik_method(m, cfg, opts, p, idx, junction, robot, spans, pcc_options,
                             rod_options, hybrid_model, progress, count)
    times = {m: 1e6 * sols[m].seconds / max(idx.size, 1) for m in methods}
    est = {m: sols[m].lengths for m in methods}
    status = {m: sols[m].status for m in methods}
    extra = {m: sols[m].extra for m in methods}
    _write_lengths(out / "lengths.parquet", frames, methods, sols, measured, times, chunks)
    rows = []
    for m in methods:
        rows += err_rows(m, est[m], measured, times[m])
    write_table({k: [r[k] for r in rows] for k in IK_SUMMARY}, csv=out / "summary.csv")
    truth = truth_lengths(path, frames)
    truth_rows, truth_noise = [], None
    if truth is not None:
        ref = np.concatenate([truth["total"], truth["section1"]], axis=1)
        for m in methods:
            truth_rows += err_rows(m, est[m], ref, times[m])
        write_table({k: [r[k] for r in truth_rows] for k in IK_SUMMARY}, csv=out / "summary_truth.csv")
        d = (measured - ref)[np.isfinite(measured - ref)]
        truth_noise = float(np.sqrt(np.mean(d**2))) if d.size else None
    time_s = np.asarray(p.time, dtype=float)
    figs = {"total": pk.lengths_over_take(out / "figures" / "lengths_L.png", time_s, est, measured,
                                          [0, 1, 2], "total tube lengths (base to tip)",
                                          options=figures),
            "section1": pk.lengths_over_take(out / "figures" / "lengths_l.png", time_s, est, measured,
                                             [3, 4, 5], "section-1 tube lengths (base to junction)",
                                             options=figures),
            "errors": pk.ik_errors(out / "figures" / "ik_errors.png", est, measured,
                                   options=figures)}
    counts = {m: {"ok": int(np.sum(status[m] == "ok")), "failed": int(np.sum(status[m] != "ok"))}
              for m in methods}
    js = extra.get("ph", {}).get("junction_source")
    junction_note = ""
    if js is not None:
        nt, nn_ = int(np.sum(js == "tracked")), int(np.sum(js == "nominal"))
        junction_note = (f"PH-IKM section-1 lengths end at the tracked junction in {nt} frames and "
                         f"at the nominal section ratio in {nn_} (column `junction_source`).")
    headline = _ik_headline(rows)
    params = {"methods": methods, **dataclasses.asdict(opts), "pcc": pcc_options or {},
              "chunk_frames": chunk_size(chunk_frames)}
    if "rod" in methods:
        params["rod"] = {**(rod_options or {}), "mass_g": float(cfg.take.mass_g or 0.0)}
    if "hybrid" in methods:
        params["hybrid_model"] = str(hybrid_model)
    write_json(out / "manifest.json", make_manifest(
        "ik", cfg, [path], {"total": n, "with_pose": int(idx.size), "per_method": counts},
        {"total": time.perf_counter() - t0, "time_per_sample_us": times}, params,
        warnings=run.current_warnings()))
    _ik_report(out, take.name, headline, rows, truth_rows, counts, junction_note, figs, methods, n,
               truth_noise, run=run)
    return {"name": name, "path": str(path), "total": n, "ok": int(idx.size), "headline": headline,
            "rows": rows}


def _mean_L(rows, method):
    v = [r["mean_err_mm"] for r in rows if r["method"] == method and r["tube"].startswith("L")]
    return float(np.nanmean(v)) if v else np.nan


def _ik_headline(rows) -> str:
    methods = list(dict.fromkeys(r["method"] for r in rows))
    means = {m: _mean_L(rows, m) for m in methods}
    best = min(means, key=lambda m: (np.inf if np.isnan(means[m]) else means[m]))
    others = ", ".join(f"{means[m]:.2f} mm for {m}" for m in methods if m != best)
    return (f"{best} reproduces the measured tube lengths L1..L3 best: mean |error| "
            f"{means[best]:.2f} mm" + (f" vs {others}" if others else "") + "." + rod_caveat(best))


def _ik_report(out, name, headline, rows, truth_rows, counts, junction_note, figs, methods, n,
               truth_noise=None, *, run: Run):

    rep = Report(f"phshape ik: {name}")
    rep.paragraph(f"**{headline}**")
    rep.paragraph(f"{n} frames. Errors are absolute differences from the measured potentiometer "
                  "lengths. " + junction_note)
    rep.heading("Absolute length errors (cf. thesis Table 4.1) and time per sample (Table 4.2)")
    rep.table(["method", "tube", "min (mm)", "max (mm)", "mean (mm)", "µs / sample"],
              [[method_label(r["method"]), r["tube"], r["min_err_mm"], r["max_err_mm"], r["mean_err_mm"],
                r["time_per_sample_us"]] for r in rows], digits=[0, 0, 4, 3, 3, 1])
    if truth_rows:
        rep.heading("Against the simulator's true tube lengths")
        rep.paragraph("This take was made by `phshape simulate`: `truth_frames.parquet` beside it "
                      "holds the exact tube lengths" + (
                          "." if truth_noise is None else
                          f" (the measured ones differ from them by {truth_noise:.3g} mm RMS: "
                          "the potentiometer noise)."))
        rep.table(["method", "tube", "min (mm)", "max (mm)", "mean (mm)"],
                  [[method_label(r["method"]), r["tube"], r["min_err_mm"], r["max_err_mm"],
                    r["mean_err_mm"]] for r in truth_rows], digits=[0, 0, 4, 3, 3])
    rep.heading("The thesis's published rows (another robot: for orientation only)")
    rep.paragraph("Thesis Tables 4.1-4.2 were measured on the real CBHA of the thesis (another "
                  "robot, another trajectory); they are shown for orientation, not as a target. "
                  "Their 'rod' row is the FEM model of Bieze 2018.")
    rep.table(["method", "mean abs. error L1 (mm)", "L2", "L3", "ms / sample"],
              [[k, *v] for k, v in THESIS_IK.items()], digits=[0, 4, 4, 4, 2])
    if "rod" in methods:
        rep.paragraph(ROD_NOTE.format(
            what="puts the tip at the tracked pose and the section-1 end at the "
                  "tracked junction where it is tracked (least squares with bounds, warm-started "
                  "along the trajectory)",
            out="the tube lengths the simulator computes for that equilibrium"))
    rep.paragraph("Failed frames per method: " + ", ".join(
        f"`{m}` {c['failed']}" for m, c in counts.items()) + ".")
    rep.heading("Figures")
    rep.figure(figs["total"], "figures/lengths_L.png", "L1..L3 over the take (cf. Figs. 4.7-4.9)")
    rep.figure(figs["section1"], "figures/lengths_l.png", "l1..l3 over the take")
    rep.figure(figs["errors"], "figures/ik_errors.png", "Distribution of the length errors")
    rep.heading("Methods")
    rep.bullets([
        "`ph`: min-energy quintic PH backbone from the base pose to the tip pose; each tube is "
        "offset from it at the tube radius (linear from base to tip) and tube angle, carried by a "
        "rotation-minimising frame anchored to the base frame; lengths by Gauss-Legendre quadrature.",
        "`pcc-nr`: two constant-curvature sections (no-twist chaining), six lengths solved for the "
        "tip position by damped Newton; the solution nearest the straight pose.",
    ] + (["`rod`: phshape's rod-statics model (not FEM), six inputs by bounded least squares "
          "on the tip pose; lengths of its equilibrium."] if "rod" in methods else [])
      + (["`hybrid`: chain of 3UPS-1UP vertebra modules (Lakhal 2016, thesis §2.4.3): the "
          "junction (the tracked one where the take has it, else a network from the tip), "
          "networks for each section's module parameters (Z_k, theta_k, psi_k), leg lengths "
          "summed into tube lengths (docs/hybrid.md)."] if "hybrid" in methods else [])
      + (["`hybrid-lj`: the same model with the learned tip -> junction network in every frame "
          "(the thesis's variant; the tip does not determine the junction, so this network "
          "dominates its error)."] if "hybrid-lj" in methods else []))
    rep.provenance_file(out / "manifest.json")
    rep.warnings(run.report_notes())
    atomic_write_text(out / "report.md", rep.to_markdown())
    atomic_write_text(out / "report.html", rep.to_html())


def _junction_points(cfg, take, idx: np.ndarray, n_sections: int) -> np.ndarray:
    """Tracked section ends (len(idx), N-1, 3) from the junction levels; NaN where untracked."""
    pts = np.full((idx.size, max(n_sections - 1, 0), 3), np.nan)
    for section, level in cfg.junction_levels:
        if level in take.level_names and 1 <= section <= n_sections - 1:
            pts[:, section - 1] = take.level_points[idx, take.level_names.index(level)]
    return pts


def _mean_all(rows, method) -> float:
    v = [r["mean_err_mm"] for r in rows if r["method"] == method]
    return float(np.nanmean(v)) if v and np.any(np.isfinite(v)) else np.nan


def _ik_extras(sol, idx: np.ndarray, n: int, into: dict) -> None:
    """Per-frame extra columns of one N-section IK method on the frames ``idx`` into ``into``.

    ``into`` maps a column to its array over all n frames (made at the first chunk that has it;
    the junction sources as objects until :func:`_finish_extras`).
    """
    r = sol.result
    src = getattr(r, "section_source", None)
    if src is not None:
        for k in range(src.shape[1]):
            into.setdefault(f"junction{k + 1}_source", np.full(n, "", dtype=object))[idx] = \
                src[:, k]
    for key, fill, dtype in (("iterations", -1, np.int64), ("converged", False, bool),
                             ("at_bound", False, bool)):
        if hasattr(r, key):
            into.setdefault(key, np.full(n, fill, dtype=dtype))[idx] = np.asarray(getattr(r, key))


def _finish_extras(x: dict) -> dict:
    return {k: v.astype(str) if v.dtype == object else v for k, v in x.items()}


def _write_section_lengths(path: Path, frames, methods, names, est, measured, status, times,
                           extra, chunks) -> None:
    """lengths.parquet of an N-section IK: method-major, then the measured rows, one row group
    per chunk of frames; per-method extras get their fill value where a method has none."""
    keys = list(dict.fromkeys(k for m in methods for k in extra[m]))
    fills = {}
    for key in keys:
        sample = next(extra[m][key] for m in methods if key in extra[m])
        fills[key] = ({np.dtype(bool): False, np.dtype(np.int64): -1}.get(sample.dtype, ""),
                      sample.dtype)
    measured_status = np.where(np.all(np.isfinite(measured), axis=1), "ok", "missing")
    with table_writer(parquet=path) as tw:
        for m in [*methods, "measured"]:
            values = measured if m == "measured" else est[m]
            for r in chunks:
                k = r.stop - r.start
                block = {"frame": frames[r], "method": np.full(k, m)}
                for j, col in enumerate(names):
                    block[col] = values[r, j]
                block["status"] = measured_status[r] if m == "measured" else status[m][r]
                block["time_us"] = np.full(k, np.nan if m == "measured" else times[m])
                for key in keys:
                    have = extra.get(m, {})
                    fill, dtype = fills[key]
                    block[key] = have[key][r] if key in have else np.full(k, fill, dtype=dtype)
                tw.write(block)


def ik_take_sections(path: Path, name: str, config, methods, opts: CurveOptions, out: Path,
                     lengths_file=None, pcc_options: dict | None = None,
                     progress: Progress = no_progress, chunk_frames: int | None = None, *,
                     figures: FigureOptions = FigureOptions(), run: Run | None = None) -> dict:
    """IK of an N-section arm on one take: every ``L{k}_{a}`` per method, against the table.

    Chunk by chunk of ``chunk_frames`` frames with a pose, as the CBHA path (``pcc-nr --pcc-start
    sequential`` on the whole take: it follows the trajectory).
    """
    t0 = time.perf_counter()
    run = run if run is not None else Run("ik")
    cfg, take, arm, names, measured = load_sections(path, name, config, lengths_file)
    methods = methods or DEFAULT_METHODS_SECTIONS["ik"]
    check_methods("ik", methods, arm)
    p = take.poses
    n = len(p.frame)
    frames = np.asarray(p.frame, dtype=np.int64)
    valid = np.asarray(p.valid, bool)
    idx = np.flatnonzero(valid)
    junctions = _junction_points(cfg, take, idx, arm.n_sections)
    spans = solve_spans(valid, idx, chunk_frames)
    est, status, times, extra = {}, {}, {}, {}
    count = FrameProgress(progress, IK_STAGE, len(methods) * idx.size)
    for m in methods:
        e = np.full((n, len(names)), np.nan)
        st = np.full(n, "no-pose", dtype=object)
        x: dict = {}
        seconds = 0.0
        for sp in [slice(0, idx.size)] if _ik_whole_take(m, pcc_options) else spans:
            sel = idx[sp]
            if m == "ph":
                kw = {"junctions": junctions[sp], "selection": opts.selection or "min-energy",
                      "energy": opts.energy, "tangent_scale": opts.tangent_scale}
                if opts.tangent_scale == "length":
                    kw["length"] = np.full(sel.size, arm.total_length)
            else:
                kw = dict(pcc_options or {})
            s0 = time.perf_counter()
            sol = get_ik_method(m).solve(p.base[sel], p.base_tangent[sel], p.tip[sel],
                                         p.tip_tangent[sel], arm, **kw)
            seconds += time.perf_counter() - s0
            e[sel] = sol.lengths
            st[sel] = np.asarray(sol.status, dtype=object)
            _ik_extras(sol, sel, n, x)
            count.add(sel.size)
        times[m] = 1e6 * seconds / max(idx.size, 1)
        est[m], status[m], extra[m] = e, st.astype(str), _finish_extras(x)
    _write_section_lengths(out / "lengths.parquet", frames, methods, names, est, measured,
                           status, times, extra, frame_chunks(valid, chunk_frames))
    rows = [r for m in methods for r in col_err_rows(m, est[m], measured, names, times[m])]
    write_table({k: [r[k] for r in rows] for k in IK_SUMMARY}, csv=out / "summary.csv")
    truth = truth_columns(path, frames, names)
    truth_rows = []
    if truth is not None and "lengths" in truth:
        truth_rows = [r for m in methods
                      for r in col_err_rows(m, est[m], truth["lengths"], names, times[m])]
        write_table({k: [r[k] for r in truth_rows] for k in IK_SUMMARY},
                    csv=out / "summary_truth.csv")
    time_s = np.asarray(p.time, dtype=float)
    sec = arm.column_section
    figs = {f"section{k + 1}": pk.lengths_over_take(
        out / "figures" / f"lengths_section{k + 1}.png", time_s, est, measured,
        list(np.flatnonzero(sec == k)), f"actuator lengths, base to the end of section {k + 1}",
        names=list(names), options=figures) for k in range(arm.n_sections)}
    figs["errors"] = pk.ik_errors(out / "figures" / "ik_errors.png", est, measured,
                                  names=list(names), actuator=cfg.robot.actuator,
                                  options=figures)
    counts = {m: {"ok": int(np.sum(status[m] == "ok")), "failed": int(np.sum(status[m] != "ok"))}
              for m in methods}
    means = {m: _mean_all(rows, m) for m in methods}
    best = min(means, key=lambda m: (np.inf if np.isnan(means[m]) else means[m]))
    others = ", ".join(f"{means[m]:.2f} mm for {m}" for m in methods if m != best)
    headline = (f"{best} reproduces the measured actuator lengths best: mean |error| over the "
                f"{len(names)} columns {means[best]:.2f} mm" + (f" vs {others}" if others else "")
                + ".")
    params = {"methods": methods, **dataclasses.asdict(opts), "pcc": pcc_options or {},
              "robot": arm.describe(), "columns": list(names),
              "chunk_frames": chunk_size(chunk_frames)}
    write_json(out / "manifest.json", make_manifest(
        "ik", cfg, [path], {"total": n, "with_pose": int(idx.size), "per_method": counts},
        {"total": time.perf_counter() - t0, "time_per_sample_us": times}, params,
        warnings=run.current_warnings()))
    _ik_sections_report(out, take.name, arm, names, headline, rows, truth_rows, counts, extra,
                        figs, methods, n, run=run)
    return {"name": name, "path": str(path), "total": n, "ok": int(idx.size), "headline": headline,
            "rows": rows}


def _ik_sections_report(out, name, arm, names, headline, rows, truth_rows, counts, extra, figs,
                        methods, n, *, run: Run):
    rep = Report(f"phshape ik: {name}")
    rep.paragraph(f"**{headline}**")
    lay = (f"{arm.n_sections} sections, actuators per section {list(arm.n_actuators)} "
           f"({arm.actuator}s)")
    rep.paragraph(
        f"{n} frames; {lay}. Column `L{{k}}_{{a}}` is actuator a of section k, from the base to "
        "the end of section k. Errors are absolute differences from the measured table.")
    js = {k: v for k, v in extra.get("ph", {}).items() if k.endswith("_source")}
    if js:
        rep.paragraph("PH-IKM section ends: " + "; ".join(
            f"end of section {k[8:-7]} tracked in {int(np.sum(v == 'tracked'))} frames, nominal "
            f"in {int(np.sum(v == 'nominal'))}" for k, v in js.items())
            + " (columns `junction{k}_source`).")
    rep.heading("Absolute length errors and time per sample")
    rep.table(["method", "column", "min (mm)", "max (mm)", "mean (mm)", "µs / sample"],
              [[r["method"], r["tube"], r["min_err_mm"], r["max_err_mm"], r["mean_err_mm"],
                r["time_per_sample_us"]] for r in rows], digits=[0, 0, 4, 3, 3, 1])
    if truth_rows:
        rep.heading("Against the simulator's true actuator lengths")
        rep.paragraph("This take was made by `phshape simulate`: `truth_frames.parquet` beside it "
                      "holds the exact lengths.")
        rep.table(["method", "column", "min (mm)", "max (mm)", "mean (mm)"],
                  [[r["method"], r["tube"], r["min_err_mm"], r["max_err_mm"], r["mean_err_mm"]]
                   for r in truth_rows], digits=[0, 0, 4, 3, 3])
    pcc = extra.get("pcc-nr", {})
    if "at_bound" in pcc:
        rep.paragraph(
            "PCC-NR respects the actuator-length bounds of the config "
            f"({'none given' if arm.length_bounds is None else list(map(list, arm.length_bounds))}"
            " mm per section): the returned lengths are inside them; a pose that needs lengths "
            "outside is solved as the closest feasible pose (status `bounded`). "
            f"Frames at a bound: {int(np.sum(pcc['at_bound']))}.")
    rep.paragraph("Failed frames per method: " + ", ".join(
        f"`{m}` {c['failed']}" for m, c in counts.items()) + ".")
    rep.heading("Figures")
    for k in range(arm.n_sections):
        rep.figure(figs[f"section{k + 1}"], f"figures/lengths_section{k + 1}.png",
                   f"Actuator lengths to the end of section {k + 1} over the take")
    rep.figure(figs["errors"], "figures/ik_errors.png", "Distribution of the length errors")
    rep.heading("Methods")
    rep.bullets([b for m, b in (
        ("ph", "`ph`: one min-energy quintic PH backbone from the base pose to the tip pose; the "
               "end of section k at the tracked junction of section k where it is tracked, else "
               "at its nominal arc-length fraction; every actuator offset at its section's radius "
               "(linear within each section) and angle on the base-anchored rotation-minimising "
               "frame, integrated section by section (Gauss-Legendre)."),
        ("pcc-nr", "`pcc-nr`: N constant-curvature sections chained without twist; the 3N arc "
                   "parameters reaching the tip position by damped Newton (null-space SQP), the "
                   "solution nearest the straight pose in the table's lengths; lengths by "
                   "the arc formula of docs/kinematics.md (the constant-curvature model) summed over "
                   "the sections each actuator passes."),
    ) if m in methods])
    rep.provenance_file(out / "manifest.json")
    rep.warnings(run.report_notes())
    atomic_write_text(out / "report.md", rep.to_markdown())
    atomic_write_text(out / "report.html", rep.to_html())
