"""``phshape ik`` and ``phshape fk``: PH kinematics against the classical models (thesis ch. 4).

IK: tube lengths L1..L3 (base -> tip) and l1..l3 (base -> junction) from each frame's tip pose,
compared with the measured potentiometer lengths (thesis Tables 4.1, 4.2; Figs. 4.7-4.9). FK: tip
positions from the measured lengths, compared with the tracked tip (Table 4.3, Fig. 4.14). When
the take was made by ``phshape simulate``, the simulator's true lengths (``truth_frames.parquet``
beside the take) are used as a second reference.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa

from phshape.errors import InputError, UsageError
from phshape.io.outputs import (
    atomic_write_text,
    read_table,
    table_writer,
    write_json,
    write_table,
)
from phshape.io.report import Report
from phshape.io.tables import read_lengths_table
from phshape.kinematics import (
    FK_METHODS,
    IK_METHODS,
    as_arm,
    as_robot,
    get_fk_method,
    get_ik_method,
    require_cbha,
    supports_arm,
)
from phshape.kinematics.ph_forward import DEFAULT_NOISE_MM
from phshape.kinematics.rod import settings_for
from phshape.kinematics.trajectory_prior import ACCEL_GRID
from phshape.pipeline.common import (
    CurveOptions,
    Progress,
    Run,
    RunResult,
    TakeJob,
    load_config_for,
    load_take,
    make_manifest,
    no_progress,
    note_warning,
    resolve_takes,
    take_names,
)
from phshape.pipeline.fk_calibration import load_length_calibration
from phshape.pipeline.hybrid import load_hybrid
from phshape.pipeline.measures import FIGURE_FRAMES, chunk_size, frame_chunks
from phshape.plot import FigureOptions
from phshape.plot import kinematics as pk
from phshape.plot.animation import decimate
from phshape.take.config import LengthsConfig
from phshape.take.poses import LengthsRows

TUBES = ("L1", "L2", "L3", "l1", "l2", "l3")
#: Progress stages of ik / fk: frames solved, summed over the methods (one bar per take).
IK_STAGE = "IK: frames solved, all methods"
FK_STAGE = "FK: frames solved, all methods"
IK_SUMMARY = ["method", "tube", "min_err_mm", "max_err_mm", "mean_err_mm", "time_per_sample_us"]
FK_SUMMARY = ["method", "mean_err_mm", "std_err_mm", "max_err_mm", "time_per_sample_us"]

#: The thesis's published rows (another robot: for orientation only). Table 4.1: mean |error| of
#: L1, L2, L3 (mm); Table 4.2: time per sample (ms); Table 4.3: FK mean/std position error (mm).
THESIS_IK = {"ph": (1.9904, 1.9227, 1.9893, 0.27), "pcc-nr": (6.1716, 9.4906, 5.7737, 233.51),
             "hybrid": (1.3250, 9.6253, 4.9394, 12.08), "rod (thesis: FEM)": (3.6400, 3.0150, 3.7750, 50.0)}
THESIS_FK = {"ph": (1.027, 0.6559), "arc": (11.7686, 9.3256), "hybrid": (4.5558, 2.0990)}


#: Default methods: the CBHA layout, and any other (the methods that model N sections).
DEFAULT_METHODS = {"ik": ["ph", "pcc-nr"], "fk": ["ph", "arc"]}
DEFAULT_METHODS_SECTIONS = {"ik": ["ph", "pcc-nr"], "fk": ["arc"]}


def parse_methods(spec: str | None, kind: str) -> list[str]:
    registry = IK_METHODS if kind == "ik" else FK_METHODS
    default = DEFAULT_METHODS[kind]
    names = default if not spec else [s.strip() for s in spec.split(",") if s.strip()]
    for nm in names:
        if nm not in registry:
            raise UsageError(f"--methods: unknown {kind.upper()} method {nm!r}; valid: "
                             f"{', '.join(registry)}.")
    return names


def _with_lengths_file(cfg, lengths_file):
    if lengths_file is None:
        return cfg
    if cfg.lengths is None and arm_layout(cfg) is not None:
        names = arm_layout(cfg)[1]
        cols = cfg.robot.length_columns
        spec = LengthsConfig(file=Path(lengths_file), total=cols[-1],
                             section1=cols[0] if len(cols) > 1 else None, columns=names)
        return dataclasses.replace(cfg, lengths=spec)
    spec = cfg.lengths or LengthsConfig(file=Path(lengths_file), total=("L1", "L2", "L3"),
                                        section1=("l1", "l2", "l3"))
    return dataclasses.replace(cfg, lengths=dataclasses.replace(spec, file=Path(lengths_file)))


def config_with_lengths(config, path: Path, lengths_file):
    """The take's config with its own lengths table: ``--lengths FILE`` when given, else the
    table beside the take (:func:`phshape.pipeline.common.load_config_for`)."""
    return _with_lengths_file(load_config_for(config, path, lengths_given=lengths_file is not None),
                              lengths_file)


def _load_with_lengths(path: Path, name: str, config, lengths_file):
    """Config (with ``--lengths`` applied) and the take; refuses a take without tube lengths."""
    cfg = config_with_lengths(config, path, lengths_file)
    take = load_take(path, cfg, name)
    if take.poses.lengths_total is None:
        raise InputError(f"{path}: no measured tube lengths: add a [lengths] table to the config "
                         "or pass --lengths FILE (columns frame, L1..L3, l1..l3).")
    return cfg, take


def _truth_columns(path: Path, frames: np.ndarray, names) -> dict | None:
    """The simulator's truth (``truth_frames.parquet`` beside the take) joined on frame.

    ``lengths`` (n, len(names)) when every name is a column, ``tip`` (n, 3) when the tip is;
    None for real takes.
    """
    tf = Path(path).parent / "truth_frames.parquet"
    if not tf.exists():
        return None
    df = read_table(tf, columns=("frame", *names, "tip_x", "tip_y", "tip_z"))
    if "frame" not in df.columns:
        return None
    rows = pd.Index(df["frame"].to_numpy(dtype=np.int64)).get_indexer(
        np.asarray(frames, dtype=np.int64))

    def col(cols):
        v = df[list(cols)].to_numpy(dtype=float)[np.maximum(rows, 0)]
        v[rows < 0] = np.nan
        return v
    out = {}
    if set(names) <= set(df.columns):
        out["lengths"] = col(names)
    if {"tip_x", "tip_y", "tip_z"} <= set(df.columns):
        out["tip"] = col(("tip_x", "tip_y", "tip_z"))
    return out or None


def _truth(path: Path, frames: np.ndarray) -> dict | None:
    """The simulator's true tube lengths and tip, joined on frame (None for real takes)."""
    truth = _truth_columns(path, frames, TUBES)
    if truth is None or "lengths" not in truth:
        return None
    out = {"total": truth["lengths"][:, :3], "section1": truth["lengths"][:, 3:]}
    if "tip" in truth:
        out["tip"] = truth["tip"]
    return out


def _robot(cfg):
    return as_robot(cfg.robot)


#: Report label of the rod rows (the thesis's row of that kind is an FEM model).
ROD_LABEL = "rod (phshape's rod-statics model, not the thesis's FEM (Bieze 2018))"
ROD_NOTE = (
    "`rod` is phshape's own rod-statics model (the Kirchhoff rod that `phshape simulate` uses, "
    "phshape/kinematics/rod_statics.py), not the FEM model of the thesis (Bieze 2018). It finds the six "
    "tube inputs (pressures) whose static equilibrium {what}, then reports {out}. Because the "
    "bundled takes were made by that same model, its errors on them are a consistency check of "
    "the inversion (measurement noise, redundancy of the inputs), not a fair comparison with the "
    "geometric models.")


def _label(m: str) -> str:
    return ROD_LABEL if m == "rod" else m


def _length_calibration_file(m: str, length_calibration):
    """``length_calibration``, or the one-line error of a ``*-cal`` method without it."""
    if length_calibration is None:
        raise InputError(f"--methods {m} needs --length-calibration FILE (a length_bias.json "
                         "written by `phshape calibrate-fk`).")
    return length_calibration


def _method_kwargs(m: str, cfg, idx, p, rod_options, hybrid_model, kind: str,
                   progress=None, *, length_calibration=None, opts=None) -> dict:
    """Per-method options of the rod and hybrid comparators and the ``*-cal`` PH-FKM methods."""
    if m in CAL_FK:
        path = _length_calibration_file(m, length_calibration)
        return {"length_bias": load_length_calibration(path, cfg, opts).bias}
    if m == "rod":
        kw = {"settings": settings_for(cfg.robot, cfg.simulator),
              "mass_g": float(cfg.take.mass_g or 0.0), **(rod_options or {})}
        if progress is not None:
            kw["progress"] = progress
        if kind == "ik":
            kw["tip_x"] = p.tip_x[idx]
        else:
            for key in ("target", "warm_start", "use_junction"):
                kw.pop(key, None)
        return kw
    if m in ("hybrid", "hybrid-lj"):
        if hybrid_model is None:
            raise InputError("--methods hybrid needs --hybrid-model FILE (a model written by "
                             "`phshape train-hybrid`).")
        return {"model": load_hybrid(hybrid_model)}
    return {}


def _err_rows(method: str, est: np.ndarray, ref: np.ndarray, t_us: float) -> list[dict]:
    """Per-tube error rows of the CBHA's six lengths (L1..L3, l1..l3)."""
    return _col_err_rows(method, est, ref, TUBES, t_us)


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
    kw = _method_kwargs(m, cfg, idx, p, rod_options, hybrid_model, "ik", progress)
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


class FrameProgress:
    """Progress of one take in frames: the frames every method solved so far, of all methods'
    (one bar with an ETA; ``stage`` e.g. ``"IK: frames solved, all methods"``)."""

    def __init__(self, progress: Progress, stage: str, total: int) -> None:
        self.progress, self.stage, self.total, self.done = progress, stage, int(total), 0
        progress(stage, 0, max(self.total, 1))

    def add(self, frames: int) -> None:
        self.done += int(frames)
        self.progress(self.stage, self.done, max(self.total, 1))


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


def _ik_spans(valid: np.ndarray, idx: np.ndarray, chunk_frames: int | None) -> list[slice]:
    """Ranges of positions in ``idx`` (the frames with a pose) of each chunk of the take."""
    cuts = [int(np.searchsorted(idx, r.start)) for r in frame_chunks(valid, chunk_frames)]
    return [slice(a, b) for a, b in zip(cuts, [*cuts[1:], idx.size])]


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
    cfg, take = _load_with_lengths(path, name, config, lengths_file)
    p = take.poses
    n = len(p.frame)
    frames = np.asarray(p.frame, dtype=np.int64)
    measured = np.concatenate([p.lengths_total, p.lengths_section1 if p.lengths_section1 is not None
                               else np.full((n, 3), np.nan)], axis=1)
    robot = _robot(cfg)
    valid = np.asarray(p.valid, bool)
    idx = np.flatnonzero(valid)
    chunks = frame_chunks(valid, chunk_frames)
    spans = _ik_spans(valid, idx, chunk_frames)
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
        rows += _err_rows(m, est[m], measured, times[m])
    write_table({k: [r[k] for r in rows] for k in IK_SUMMARY}, csv=out / "summary.csv")
    truth = _truth(path, frames)
    truth_rows, truth_noise = [], None
    if truth is not None:
        ref = np.concatenate([truth["total"], truth["section1"]], axis=1)
        for m in methods:
            truth_rows += _err_rows(m, est[m], ref, times[m])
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
            f"{means[best]:.2f} mm" + (f" vs {others}" if others else "") + "." + _rod_caveat(best))


def _rod_caveat(best: str) -> str:
    return (" (rod is phshape's rod-statics model, the one that simulates the bundled takes: "
            "on them it is a consistency check.)" if best == "rod" else "")


def _ik_report(out, name, headline, rows, truth_rows, counts, junction_note, figs, methods, n,
               truth_noise=None, *, run: Run):

    rep = Report(f"phshape ik: {name}")
    rep.paragraph(f"**{headline}**")
    rep.paragraph(f"{n} frames. Errors are absolute differences from the measured potentiometer "
                  "lengths. " + junction_note)
    rep.heading("Absolute length errors (cf. thesis Table 4.1) and time per sample (Table 4.2)")
    rep.table(["method", "tube", "min (mm)", "max (mm)", "mean (mm)", "µs / sample"],
              [[_label(r["method"]), r["tube"], r["min_err_mm"], r["max_err_mm"], r["mean_err_mm"],
                r["time_per_sample_us"]] for r in rows], digits=[0, 0, 4, 3, 3, 1])
    if truth_rows:
        rep.heading("Against the simulator's true tube lengths")
        rep.paragraph("This take was made by `phshape simulate`: `truth_frames.parquet` beside it "
                      "holds the exact tube lengths" + (
                          "." if truth_noise is None else
                          f" (the measured ones differ from them by {truth_noise:.3g} mm RMS: "
                          "the potentiometer noise)."))
        rep.table(["method", "tube", "min (mm)", "max (mm)", "mean (mm)"],
                  [[_label(r["method"]), r["tube"], r["min_err_mm"], r["max_err_mm"],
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


@dataclasses.dataclass(frozen=True)
class LengthNoise:
    """The potentiometer noise the ``-traj`` FK methods weight the lengths by (mm) and where it
    was stated: ``--length-noise-mm``, the config's ``[simulator] potentiometer_noise_mm`` (a
    simulated take states the noise it added), else the CBHA's 0.2 mm."""

    mm: float
    source: str


def length_noise(cfg, option: float | None = None) -> LengthNoise:
    """The stated potentiometer noise of a take (see :class:`LengthNoise`)."""
    if option is not None:
        if not (np.isfinite(option) and option > 0):
            raise InputError(f"--length-noise-mm must be a positive number of mm, got {option}.")
        return LengthNoise(float(option), "--length-noise-mm")
    value = (cfg.simulator or {}).get("potentiometer_noise_mm")
    if isinstance(value, int | float) and not isinstance(value, bool) and value > 0:
        return LengthNoise(float(value), "[simulator] potentiometer_noise_mm")
    return LengthNoise(DEFAULT_NOISE_MM, "the CBHA's, default; --length-noise-mm states another")


def _noise_text(noise: LengthNoise | None) -> str:
    if noise is None:
        return f"{DEFAULT_NOISE_MM:g} mm, stated"
    return f"{noise.mm:g} mm, stated: {noise.source}"


def _fk_kwargs(m: str, path: Path, cfg, opts: CurveOptions, p, idx, rod_options, hybrid_model,
               length_calibration, progress) -> dict:
    """Options of FK method ``m`` on the frames ``idx`` (``time``: theirs, for the -traj methods);
    an InputError when the method needs the section-1 lengths and a frame lacks them."""
    needs_l = m in ("arc", "rod", "hybrid") or m.startswith("ph6") or m in CAL_FK
    if needs_l and (p.lengths_section1 is None or not np.all(np.isfinite(p.lengths_section1[idx]))):
        raise InputError(f"{path}: the {m} FKM needs the section-1 lengths l1..l3 (a `section1` "
                         "entry in [lengths]).")
    kw: dict = {}
    if m in PH_FK:
        kw.update(selection=opts.selection or "min-energy", energy=opts.energy,
                  tangent_scale=opts.tangent_scale)
        if m.endswith(("-traj", "-traj-cal")):
            kw["time"] = np.asarray(p.time, dtype=float)[idx]
        kw.update(_method_kwargs(m, cfg, idx, p, rod_options, hybrid_model, "fk",
                                 length_calibration=length_calibration, opts=opts))
    elif m in ("rod", "hybrid"):
        kw.update(_method_kwargs(m, cfg, idx, p, rod_options, hybrid_model, "fk", progress))
    return kw


def _merge_fk_parts(parts, n: int) -> dict:
    """The chunks' PH-FKM diagnostics (``(rows, diag, _)`` each) as columns over all n frames."""
    out: dict = {}
    for sel, d, _ in parts:
        for key, v in d.items():
            out.setdefault(key, np.full(n, np.nan))[sel] = v
    return out


def fk_take(path: Path, name: str, config, methods: list[str], opts: CurveOptions, out: Path,
            lengths_file=None, rod_options: dict | None = None, hybrid_model=None,
            length_calibration=None, chunk_frames: int | None = None,
            length_noise_mm: float | None = None, progress: Progress = no_progress,
            run: Run | None = None, figures: FigureOptions | None = None) -> dict:
    """FK on one take: tips.parquet, summary.csv, figures (formats and dpi of ``figures``),
    report.

    Methods that solve each frame on its own run on chunks of ``chunk_frames`` frames with the
    lengths and a pose (``--chunk-frames``); ``rod`` and the ``*-traj*`` methods (they need the
    whole trajectory) run on the whole take. tips.parquet is written a method at a time.
    """
    t0 = time.perf_counter()
    progress = run.progress if run is not None else progress
    run = run if run is not None else Run("fk")
    figures = figures or FigureOptions()
    if arm_layout(config_with_lengths(config, path, lengths_file)) is not None:
        return fk_take_sections(path, name, config, methods, opts, out, lengths_file, progress,
                                chunk_frames, figures=figures, run=run)
    methods = methods or DEFAULT_METHODS["fk"]
    cfg, take = _load_with_lengths(path, name, config, lengths_file)
    p = take.poses
    n = len(p.frame)
    frames = np.asarray(p.frame, dtype=np.int64)
    robot = _robot(cfg)
    has_lengths = np.all(np.isfinite(p.lengths_total), axis=1)
    have = np.asarray(p.valid, bool) & has_lengths
    idx = np.flatnonzero(have)
    tips, status, times, diag, applied, accels = {}, {}, {}, {}, {}, {}
    noise = length_noise(cfg, length_noise_mm)
    count = FrameProgress(progress, FK_STAGE, sum(
        int(np.count_nonzero(has_lengths if m in LENGTHS_ONLY_FK else have)) for m in methods))
    for m in methods:
        # the PH-FKM methods impose the tracked tip direction; the others need the lengths only,
        # and give a tip where the tip (or the base) is not tracked too
        m_have = has_lengths if m in LENGTHS_ONLY_FK else have
        m_idx = np.flatnonzero(m_have)
        kw = _fk_kwargs(m, path, cfg, opts, p, m_idx, rod_options, hybrid_model,
                        length_calibration, progress)
        if m.endswith(("-traj", "-traj-cal")):
            kw["noise_mm"] = noise.mm
        if m == "rod" or m.endswith(("-traj", "-traj-cal")):
            m_spans = [slice(0, m_idx.size)]  # they follow the trajectory: the whole take at once
        else:
            m_spans = _ik_spans(m_have, m_idx, chunk_frames)
        t = np.full((n, 3), np.nan)
        st = np.full(n, "no-input", dtype=object)
        parts, seconds = [], 0.0
        for sp in m_spans:
            sel = m_idx[sp]
            kw_c = dict(kw, section1=None if p.lengths_section1 is None
                        else p.lengths_section1[sel])
            if "time" in kw:
                kw_c["time"] = kw["time"][sp]
            s0 = time.perf_counter()
            sol = get_fk_method(m).solve(p.lengths_total[sel], p.tip_tangent[sel], robot, **kw_c)
            seconds += time.perf_counter() - s0
            if getattr(sol.result, "accel_mm_s2", None) is not None:
                accels[m] = float(sol.result.accel_mm_s2)  # -traj: the prior's scale
            t[sel] = sol.tip
            st[sel] = np.asarray(sol.status, dtype=object)
            parts.append((sel, _fk_diagnostics(sol.result, np.arange(sel.size), sel.size),
                          getattr(sol.result, "bias_applied", None)))
            count.add(sel.size)
        times[m] = 1e6 * seconds / max(m_idx.size, 1)
        tips[m], status[m] = t, st.astype(str)
        diag[m] = _merge_fk_parts(parts, n)
        if any(b is not None for _, _, b in parts):
            applied[m] = np.full(n, None, dtype=object)
            for sel, _, b in parts:
                applied[m][sel] = np.asarray(b, dtype=bool).tolist()
    ref = np.where(np.asarray(p.valid, bool)[:, None], p.tip, np.nan)
    rows = _write_tips(out / "tips.parquet", frames, methods, tips, status, times, diag, applied,
                       ref)
    write_table({k: [r[k] for r in rows] for k in FK_SUMMARY}, csv=out / "summary.csv")
    figs = _fk_figures(out / "figures", np.asarray(p.time, float), ref, tips, figures)
    best = min(rows, key=lambda r: (np.inf if np.isnan(r["mean_err_mm"]) else r["mean_err_mm"]))
    others = ", ".join(f"{r['mean_err_mm']:.2f} mm for {r['method']}" for r in rows if r is not best)
    headline = (f"{best['method']} reproduces the tracked tip best: mean error "
                f"{best['mean_err_mm']:.2f} mm" + (f" vs {others}" if others else "") + "."
                + _rod_caveat(best["method"]))
    counts = {m: {"ok": int(np.sum(status[m] == "ok")), "failed": int(np.sum(status[m] != "ok"))}
              for m in methods}
    cond_rows = _conditioning_rows(methods, diag, tips, ref)
    params = {"methods": methods, **dataclasses.asdict(opts), "chunk_frames": chunk_size(chunk_frames)}
    if "rod" in methods:
        params["rod"] = {**(rod_options or {}), "mass_g": float(cfg.take.mass_g or 0.0)}
    if "hybrid" in methods:
        params["hybrid_model"] = str(hybrid_model)
    if accels:
        params["trajectory_accel_mm_s2"] = accels
        params["length_noise_mm"] = noise.mm
        params["length_noise_source"] = noise.source
    cal_rows = _calibration_rows(methods, applied, tips, ref)
    if cal_rows:
        params["length_calibration"] = str(length_calibration)
        mass_note = load_length_calibration(length_calibration).mass_warning(cfg.take.mass_g)
        if mass_note:
            note_warning(f"{path}: {mass_note}")
        for m, n_in_range, n_out, _ in cal_rows:
            if n_out:
                note_warning(f"{path}: {m}: {n_out} of {n_in_range + n_out} frames are outside "
                             f"the length calibration's range ({length_calibration}); they "
                             "keep their raw lengths.")
    write_json(out / "manifest.json", make_manifest(
        "fk", cfg, [path], {"total": n, "with_input": int(idx.size), "per_method": counts},
        {"total": time.perf_counter() - t0, "time_per_sample_us": times}, params,
        warnings=run.current_warnings()))
    _fk_report(out, take.name, headline, rows, counts, figs, n, int(idx.size), methods, cond_rows,
               cal_rows, length_calibration, accels, noise, run=run)
    return {"name": name, "path": str(path), "total": n, "ok": int(idx.size), "headline": headline}


def _fk_figures(folder: Path, time_s: np.ndarray, ref: np.ndarray, tips: dict,
                figures: FigureOptions) -> dict:
    """The trajectory and error figures, drawn from at most FIGURE_FRAMES evenly spread frames
    (every frame of a shorter take): Matplotlib holds about 10 KB per drawn frame."""
    rows = decimate(time_s.size, FIGURE_FRAMES)
    ref_d, tips_d = ref[rows], {m: t[rows] for m, t in tips.items()}
    return {"trajectory": pk.fk_trajectory(folder / "fk_trajectory.png", ref_d, tips_d,
                                           options=figures),
            "errors": pk.fk_errors(folder / "fk_errors.png", time_s[rows], ref_d, tips_d,
                                   options=figures)}


def _write_tips(path: Path, frames, methods, tips, status, times, diag, applied, ref) -> list:
    """tips.parquet, one method's rows (then the tracked tip's) per row group; the summary rows.

    The file equals a one-block write: PH-FKM diagnostics are NaN for the other methods and the
    tracked rows; ``bias_applied`` (*-cal methods: where the length-bias calibration was applied)
    is null elsewhere, a nullable bool even where the first method has none.
    """
    n = frames.size
    with_diag = any(diag[m] for m in methods)
    rows = []
    with table_writer(parquet=path, types={"bias_applied": pa.bool_()}) as tw:
        for m in [*methods, "tracked"]:
            block = _tip_block(frames, m, ref if m == "tracked" else tips[m])
            if m == "tracked":
                block.update(_tracked_columns(ref))
            else:
                err = np.linalg.norm(tips[m] - ref, axis=1)
                block["status"], block["err_mm"] = status[m], err
                block["time_us"] = np.full(n, times[m])
                rows.append(_tip_err_row(m, err, times[m]))
            if with_diag:
                for key in FK_DIAGNOSTICS:
                    block[key] = (diag[m] if m != "tracked" else {}).get(key, np.full(n, np.nan))
            if applied:
                block["bias_applied"] = applied.get(m, np.full(n, None, dtype=object))
            tw.write(block)
    return rows


#: FK methods that need the measured lengths only (no tracked tip direction): they run on every
#: frame with lengths, also where the tip or the base is not tracked.
LENGTHS_ONLY_FK = ("arc", "rod", "hybrid")
#: FK methods that are PH-FKM variants (they take the curve options and report diagnostics).
PH_FK = ("ph", "ph6", "ph-traj", "ph6-traj", "ph-cal", "ph6-cal", "ph-traj-cal", "ph6-traj-cal")
#: PH-FKM methods that apply a length-bias calibration (``--length-calibration``).
CAL_FK = ("ph-cal", "ph6-cal", "ph-traj-cal", "ph6-traj-cal")
#: Per-frame PH-FKM diagnostics in tips.parquet: the smallest singular value of the length
#: Jacobian (mm/mm), the largest |model - measured| length (mm), and each tube's residual.
FK_DIAGNOSTICS = ("cond_sv_min", "residual_mm", *(f"res_{t}" for t in TUBES))
#: cond_sv_min below this (mm/mm) is reported as ill-conditioned: 0.2 mm of length noise can
#: move the tip by more than 4 mm.
ILL_CONDITIONED = 0.05


def _fk_diagnostics(result, idx, n) -> dict:
    """Per-frame diagnostics of a PH-FKM result, expanded to all n frames (empty otherwise)."""
    sv = getattr(result, "cond_sv_min", None)
    if sv is None:
        return {}
    out = {"cond_sv_min": np.full(n, np.nan), "residual_mm": np.full(n, np.nan)}
    out["cond_sv_min"][idx] = sv
    out["residual_mm"][idx] = result.residual
    res = np.asarray(result.residuals)
    for k, tube in enumerate(TUBES):
        out[f"res_{tube}"] = np.full(n, np.nan)
        if k < res.shape[1]:
            out[f"res_{tube}"][idx] = res[:, k]
    return out


def _conditioning_rows(methods, diag, tips, ref) -> list[list]:
    """Report rows: per PH-FKM method, the conditioning and the error where it is poor."""
    rows = []
    for m in methods:
        sv = diag[m].get("cond_sv_min")
        if sv is None:
            continue
        ok = np.isfinite(sv)
        if not np.any(ok):
            continue
        err = np.linalg.norm(tips[m] - ref, axis=1)
        bad = ok & (sv < ILL_CONDITIONED)
        rows.append([m, float(np.median(sv[ok])), float(np.min(sv[ok])),
                     float(np.mean(bad[ok])),
                     float(np.nanmean(err[bad])) if np.any(bad & np.isfinite(err)) else np.nan,
                     float(np.nanmean(err[ok & ~bad])) if np.any(ok & ~bad & np.isfinite(err))
                     else np.nan,
                     float(np.nanmedian(diag[m]["residual_mm"][ok]))])
    return rows


#: A PH-FKM method's median residual above this many times the stated length noise is reported
#: as model bias (a least-squares fit of consistent lengths leaves residuals of the noise's order).
BIAS_RESIDUAL_FACTOR = 2.0


def _model_bias_lines(cond_rows, noise: LengthNoise | None) -> str:
    """One sentence per method whose residual says its error is model bias, not noise."""
    sigma = noise.mm if noise is not None else DEFAULT_NOISE_MM
    out = []
    for m, *_, res in cond_rows:
        if not (np.isfinite(res) and res > BIAS_RESIDUAL_FACTOR * sigma):
            continue
        fix = ("the length calibration does not remove it on this take" if m.endswith("-cal")
               else "`phshape calibrate-fk` learns that bias (the `-cal` methods)")
        out.append(f"`{m}`: the median residual {res:.3g} mm is {res / sigma:.1f} x the stated "
                   f"length noise ({sigma:g} mm): the measured lengths fit the PH model at no "
                   f"tip, so its error is model bias, not noise amplification; {fix}.")
    return " ".join(out)


def _calibration_rows(methods, applied, tips, ref) -> list[list]:
    """Per ``*-cal`` method: frames inside / outside the calibration range, and the mean error
    outside (where the method equals its uncalibrated one)."""
    rows = []
    for m in methods:
        if m not in applied:
            continue
        a = applied[m]
        has = np.array([v is not None for v in a])
        inside = np.array([v is True for v in a])
        err = np.linalg.norm(tips[m] - ref, axis=1)
        out_rows = has & ~inside
        rows.append([m, int(inside.sum()), int(out_rows.sum()),
                     float(np.nanmean(err[out_rows])) if np.any(out_rows & np.isfinite(err))
                     else np.nan])
    return rows


def _grid_edge(accel: float) -> str:
    """What an acceleration scale at an end of the evidence rule's grid means, for the report."""
    if accel >= ACCEL_GRID[-1]:
        return (" (the top of the grid: the lengths want no smoothing, as for postures that "
                "are not one smooth time series; the method then equals its per-frame variant)")
    if accel <= ACCEL_GRID[0]:
        return " (the bottom of the grid: the take may want still more smoothing)"
    return ""


def _fk_report(out, name, headline, rows, counts, figs, n, n_in, methods=(), cond_rows=(),
               cal_rows=(), length_calibration=None, accels=None, noise=None, *, run: Run):

    rep = Report(f"phshape fk: {name}")
    rep.paragraph(f"**{headline}**")
    rep.paragraph(
        f"{n_in} of {n} frames have a tracked pose and measured lengths. **PH-FKM needs the tip "
        "direction**, which is imposed from the take (the thesis's stated limitation): it solves "
        "for the tip position whose PH-IKM reproduces L1..L3 with that direction. The arc FKM uses "
        "the six lengths only.")
    rep.heading("Tip position error (cf. thesis Table 4.3)")
    rep.table(["method", "mean (mm)", "std (mm)", "max (mm)", "µs / sample", "failed"],
              [[_label(r["method"]), r["mean_err_mm"], r["std_err_mm"], r["max_err_mm"],
                r["time_per_sample_us"], counts[r["method"]]["failed"]] for r in rows],
              digits=[0, 3, 3, 3, 1, 0])
    if cond_rows:
        rep.heading("PH-FKM conditioning")
        rep.paragraph(
            "`cond_sv_min` (tips.parquet) is the smallest singular value of the length Jacobian "
            "at the solution, in mm of tube length per mm of tip: a length error e can move the "
            f"tip by up to e / cond_sv_min. Frames below {ILL_CONDITIONED} mm/mm are counted as "
            "ill-conditioned. With the tip direction imposed, a lateral tip displacement barely "
            "changes L1..L3 (the two end tangents fix the total turning), so `ph` is "
            "ill-conditioned on most poses; the section-1 lengths of `ph6` see how the bend is "
            "split between the sections. `residual` is the median of max |model - measured| "
            "length.")
        rep.table(["method", "median (mm/mm)", "min (mm/mm)", "ill-conditioned frames",
                   "mean error there (mm)", "mean error elsewhere (mm)", "residual (mm)"],
                  cond_rows, digits=[0, 4, 4, 3, 3, 3, 4])
        biased = _model_bias_lines(cond_rows, noise)
        if biased:
            rep.paragraph(biased)
    if cal_rows:
        rep.heading("Length-bias calibration")
        rep.paragraph(
            f"The `*-cal` methods solve with the measured lengths plus the model bias predicted "
            f"by `{length_calibration}` (`phshape calibrate-fk`). **It holds only inside the "
            "calibration takes' range of postures**: a frame outside it keeps its raw lengths "
            "(`bias_applied` false in tips.parquet), where the method equals its uncalibrated "
            "one.")
        rep.table(["method", "frames inside the range (corrected)", "frames outside (raw)",
                   "mean error outside (mm)"], cal_rows, digits=[0, 0, 0, 3])
    if any(m.endswith(("-traj", "-traj-cal")) for m in methods):
        chosen = "; ".join(f"{m}: {a:.0f} mm/s^2" + _grid_edge(a)
                           for m, a in (accels or {}).items())
        rep.paragraph(
            "`-traj` methods solve all frames at once with a white-noise-acceleration prior: "
            f"the lengths weighted by the potentiometer noise ({_noise_text(noise)}) and the "
            "finite-difference tip acceleration by a scale chosen for this take by the evidence "
            "rule (type-II maximum likelihood of the lengths, phshape.kinematics.trajectory_prior;"
            " no tracked tip is used)" + (f": {chosen}." if chosen else "."))
    rep.heading("The thesis's published rows (another robot: for orientation only)")
    rep.paragraph("Thesis Table 4.3 was measured on the real CBHA of the thesis (another robot, "
                  "another trajectory): for orientation, not as a target.")
    rep.table(["method", "mean (mm)", "std (mm)"], [[k, *v] for k, v in THESIS_FK.items()],
              digits=[0, 4, 4])
    if "rod" in methods:
        rep.paragraph(ROD_NOTE.format(
            what="reproduces the six measured tube lengths (bounded least squares)",
            out="the tip of that equilibrium"))
    if "hybrid" in methods:
        rep.paragraph("`hybrid`: per section, a network from the section's three tube lengths to "
                      "its vertebra modules' (Z_k, theta_k, psi_k), composed through eq. 2.10 "
                      "(Lakhal 2016, thesis Fig. 2.21; docs/hybrid.md).")
    rep.figure(figs["trajectory"], "figures/fk_trajectory.png", "Tip trajectory: tracked and each FKM (cf. Fig. 4.14)")
    rep.figure(figs["errors"], "figures/fk_errors.png", "Tip error over the take")
    rep.provenance_file(out / "manifest.json")
    rep.warnings(run.report_notes())
    atomic_write_text(out / "report.md", rep.to_markdown())
    atomic_write_text(out / "report.html", rep.to_html())


def _run(kind: str, takes, config, methods, opts, out, *, run: Run | None, overwrite, lengths_file,
         pcc_options=None, rod_options=None, hybrid_model=None,
         length_calibration=None, chunk_frames=None, length_noise_mm=None,
         figures: FigureOptions | None = None) -> RunResult:
    run = run if run is not None else Run(kind)
    names_m = parse_methods(methods, kind) if methods else None  # None: the robot's defaults
    chunk_size(chunk_frames)  # a bad --chunk-frames is an error before any work
    cal = [m for m in (names_m or []) if m in CAL_FK]
    if cal:  # before any take is read: a missing option or a bad file is one line, exit 3
        load_length_calibration(_length_calibration_file(cal[0], length_calibration))
    paths = resolve_takes(takes)
    if lengths_file is not None and len(paths) > 1:
        raise InputError("--lengths FILE applies to one take; give one take, or put [lengths] in the config.")
    names = take_names(paths)
    out = Path(out)
    with run.folder(out, overwrite) as tmp:
        jobs = []
        for pth, nm in zip(paths, names):
            d = tmp if len(paths) == 1 else tmp / nm
            d.mkdir(parents=True, exist_ok=True)
            kw = dict(path=pth, name=nm, config=config, methods=names_m, opts=opts, out=d,
                      lengths_file=lengths_file, rod_options=rod_options,
                      hybrid_model=hybrid_model, chunk_frames=chunk_frames, figures=figures)
            kw.update(dict(pcc_options=pcc_options) if kind == "ik" else
                      dict(length_calibration=length_calibration, length_noise_mm=length_noise_mm))
            jobs.append(TakeJob(pth, d, kw))
        worker = ik_take if kind == "ik" else fk_take
        results = run.over_takes(worker, jobs)
    return RunResult(out=out, takes=[{k: r[k] for k in ("name", "total", "headline")} for r in results],
                     headline=results[0]["headline"] if len(results) == 1 else
                     f"{len(results)} takes; see {out}/<take>/report.md")


def ik(takes, config, methods, opts, out, *, run: Run | None = None, overwrite=False, lengths_file=None,
       pcc_options=None, rod_options=None, hybrid_model=None,
       chunk_frames: int | None = None, figures: FigureOptions | None = None) -> RunResult:
    """IK use case; ``rod_options`` go to the rod IK, ``hybrid_model`` is the hybrid model file,
    ``chunk_frames`` the frames with a pose solved at a time (``--chunk-frames``), ``figures``
    the figures' formats and dpi."""
    return _run("ik", takes, config, methods, opts, out, run=run, overwrite=overwrite,
                lengths_file=lengths_file, pcc_options=pcc_options,
                rod_options=rod_options, hybrid_model=hybrid_model, chunk_frames=chunk_frames,
                figures=figures)


def fk(takes, config, methods, opts, out, *, run: Run | None = None, overwrite=False, lengths_file=None,
       rod_options=None, hybrid_model=None, length_calibration=None,
       chunk_frames: int | None = None, length_noise_mm: float | None = None,
       figures: FigureOptions | None = None) -> RunResult:
    """FK use case; ``rod_options`` go to the rod FK, ``hybrid_model`` is the hybrid model file,
    ``length_calibration`` the ``length_bias.json`` of the ``*-cal`` methods,
    ``length_noise_mm`` the potentiometer noise of the ``-traj`` methods (:func:`length_noise`),
    ``figures`` the figures' formats and dpi."""
    if length_noise_mm is not None:  # a bad value is one line before any take is read
        length_noise(None, length_noise_mm)
    return _run("fk", takes, config, methods, opts, out, run=run, overwrite=overwrite,
                lengths_file=lengths_file, rod_options=rod_options,
                hybrid_model=hybrid_model, length_calibration=length_calibration,
                chunk_frames=chunk_frames, length_noise_mm=length_noise_mm, figures=figures)


# --------------------------------------------------------------------------------------------
# N-section arms (any layout but the CBHA's): ph / pcc-nr IK and the arc FK on L{k}_{a} tables
# --------------------------------------------------------------------------------------------


def arm_layout(cfg):
    """``(ArmGeometry, column names)`` of a robot the CBHA code cannot describe, else None.

    The names are the lengths table's (``cfg.robot.length_columns``: ``L{k}_{a}``, or the CBHA's
    l1..l3, L1..L3 for a 2 x 3 layout with a per-section taper) in ``arm.columns`` order.
    """
    arm = as_arm(cfg.robot)
    if arm.cbha() is not None:
        return None
    names = tuple(c for sec in cfg.robot.length_columns for c in sec)
    return arm, names


def _check_methods(kind: str, methods: list[str], arm) -> None:
    for m in methods:
        if not supports_arm(kind, m, arm):
            require_cbha(arm, f"--methods {m}: the {m} {kind.upper()}")


def _measured_sections(path: Path, cfg, frames: np.ndarray, names) -> np.ndarray:
    """The ``[lengths]`` table's every actuator column joined on ``frames`` (NaN: no row)."""
    spec = cfg.lengths
    if spec is None or spec.columns is None:
        raise InputError(f"{path}: no measured actuator lengths: add a [lengths] table to the "
                         f"config or pass --lengths FILE (columns frame, {', '.join(names)}).")
    frame, values = read_lengths_table(spec.file, spec.frame_column, spec.columns)
    joined, hit = LengthsRows(frame, values, 0, str(spec.file)).join(frames)
    return joined


def _load_sections(path: Path, name: str, config, lengths_file):
    cfg = config_with_lengths(config, path, lengths_file)
    arm, names = arm_layout(cfg)
    take = load_take(path, cfg, name)
    frames = np.asarray(take.poses.frame, dtype=np.int64)
    return cfg, take, arm, names, _measured_sections(path, cfg, frames, names)


def _junction_points(cfg, take, idx: np.ndarray, n_sections: int) -> np.ndarray:
    """Tracked section ends (len(idx), N-1, 3) from the junction levels; NaN where untracked."""
    pts = np.full((idx.size, max(n_sections - 1, 0), 3), np.nan)
    for section, level in cfg.junction_levels:
        if level in take.level_names and 1 <= section <= n_sections - 1:
            pts[:, section - 1] = take.level_points[idx, take.level_names.index(level)]
    return pts


def _col_err_rows(method: str, est: np.ndarray, ref: np.ndarray, names, t_us: float) -> list[dict]:
    rows = []
    for k, col in enumerate(names):
        e = np.abs(est[:, k] - ref[:, k])
        e = e[np.isfinite(e)]
        rows.append({"method": method, "tube": col,
                     "min_err_mm": float(e.min()) if e.size else np.nan,
                     "max_err_mm": float(e.max()) if e.size else np.nan,
                     "mean_err_mm": float(e.mean()) if e.size else np.nan,
                     "time_per_sample_us": t_us})
    return rows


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
    cfg, take, arm, names, measured = _load_sections(path, name, config, lengths_file)
    methods = methods or DEFAULT_METHODS_SECTIONS["ik"]
    _check_methods("ik", methods, arm)
    p = take.poses
    n = len(p.frame)
    frames = np.asarray(p.frame, dtype=np.int64)
    valid = np.asarray(p.valid, bool)
    idx = np.flatnonzero(valid)
    junctions = _junction_points(cfg, take, idx, arm.n_sections)
    spans = _ik_spans(valid, idx, chunk_frames)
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
    rows = [r for m in methods for r in _col_err_rows(m, est[m], measured, names, times[m])]
    write_table({k: [r[k] for r in rows] for k in IK_SUMMARY}, csv=out / "summary.csv")
    truth = _truth_columns(path, frames, names)
    truth_rows = []
    if truth is not None and "lengths" in truth:
        truth_rows = [r for m in methods
                      for r in _col_err_rows(m, est[m], truth["lengths"], names, times[m])]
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


def _tip_err_row(method: str, err: np.ndarray, t_us: float) -> dict:
    """A row of fk's ``summary.csv`` over the finite errors: ``std_err_mm`` is the sample standard
    deviation (ddof 1, NaN with fewer than two frames), as compare-curves' ``std_mm``."""
    e = err[np.isfinite(err)]
    return {"method": method, "mean_err_mm": float(e.mean()) if e.size else np.nan,
            "std_err_mm": float(np.std(e, ddof=1)) if e.size > 1 else np.nan,
            "max_err_mm": float(e.max()) if e.size else np.nan, "time_per_sample_us": t_us}


def _tip_block(frames: np.ndarray, method: str, xyz: np.ndarray) -> dict:
    """The leading columns of one method's rows of tips.parquet."""
    return {"frame": frames, "method": np.full(frames.size, method),
            "x": xyz[:, 0], "y": xyz[:, 1], "z": xyz[:, 2]}


def _tracked_columns(ref: np.ndarray) -> dict:
    """status, err_mm, time_us of tips.parquet's ``tracked`` rows (err_mm NaN where missing)."""
    seen = np.all(np.isfinite(ref), axis=1)
    return {"status": np.where(seen, "ok", "missing"), "err_mm": np.where(seen, 0.0, np.nan),
            "time_us": np.full(ref.shape[0], np.nan)}


def _write_section_tips(path: Path, frames, methods, tips, status, times, resid, errs, ref,
                        n_sections: int) -> None:
    """tips.parquet of an N-section FK: one method's rows (then the tracked tip's) per row group."""
    n = frames.size
    with table_writer(parquet=path) as tw:
        for m in [*methods, "tracked"]:
            block = _tip_block(frames, m, ref if m == "tracked" else tips[m])
            if m == "tracked":
                block.update(_tracked_columns(ref))
                block["residual_mm"] = np.full(n, np.nan)
                for k in range(n_sections):
                    block[f"res_section{k + 1}"] = np.full(n, np.nan)
            else:
                block["status"], block["err_mm"] = status[m], errs[m]
                block["time_us"] = np.full(n, times[m])
                block["residual_mm"] = np.sqrt(np.sum(resid[m] ** 2, axis=1))
                for k in range(n_sections):
                    block[f"res_section{k + 1}"] = resid[m][:, k]
            tw.write(block)


def fk_take_sections(path: Path, name: str, config, methods, opts: CurveOptions, out: Path,
                     lengths_file=None, progress: Progress = no_progress,
                     chunk_frames: int | None = None, *,
                     figures: FigureOptions = FigureOptions(), run: Run | None = None) -> dict:
    """Arc FK of an N-section arm on one take: tips from the ``L{k}_{a}`` table.

    Chunk by chunk of ``chunk_frames`` frames with the lengths and a pose (each frame on its own).
    """
    t0 = time.perf_counter()
    run = run if run is not None else Run("fk")
    cfg, take, arm, names, measured = _load_sections(path, name, config, lengths_file)
    methods = methods or DEFAULT_METHODS_SECTIONS["fk"]
    _check_methods("fk", methods, arm)
    p = take.poses
    n = len(p.frame)
    frames = np.asarray(p.frame, dtype=np.int64)
    # the N-section FK methods (arc) need the lengths only: every frame with lengths gets a tip,
    # also where the tip or the base is not tracked
    have = np.all(np.isfinite(measured), axis=1)
    idx = np.flatnonzero(have)
    spans = _ik_spans(have, idx, chunk_frames)
    tips, status, times, resid = {}, {}, {}, {}
    count = FrameProgress(progress, FK_STAGE, len(methods) * idx.size)
    for m in methods:
        t = np.full((n, 3), np.nan)
        st = np.full(n, "no-input", dtype=object)
        r = np.full((n, arm.n_sections), np.nan)
        seconds = 0.0
        for sp in spans:
            sel = idx[sp]
            s0 = time.perf_counter()
            sol = get_fk_method(m).solve(None, p.tip_tangent[sel], arm, lengths=measured[sel])
            seconds += time.perf_counter() - s0
            t[sel] = sol.tip
            st[sel] = np.asarray(sol.status, dtype=object)
            r[sel] = sol.result["residual"]
            count.add(sel.size)
        times[m] = 1e6 * seconds / max(idx.size, 1)
        tips[m], status[m], resid[m] = t, st.astype(str), r
    ref = np.where(np.asarray(p.valid, bool)[:, None], p.tip, np.nan)
    errs = {m: np.linalg.norm(tips[m] - ref, axis=1) for m in methods}
    _write_section_tips(out / "tips.parquet", frames, methods, tips, status, times, resid, errs,
                        ref, arm.n_sections)
    rows = [_tip_err_row(m, errs[m], times[m]) for m in methods]
    write_table({k: [r[k] for r in rows] for k in FK_SUMMARY}, csv=out / "summary.csv")
    truth = _truth_columns(path, frames, names)
    truth_rows = []
    if truth is not None and "tip" in truth:
        truth_rows = [_tip_err_row(m, np.linalg.norm(tips[m] - truth["tip"], axis=1), times[m])
                      for m in methods]
        write_table({k: [r[k] for r in truth_rows] for k in FK_SUMMARY},
                    csv=out / "summary_truth.csv")
    figs = _fk_figures(out / "figures", np.asarray(p.time, float), ref, tips, figures)
    best = min(rows, key=lambda r: (np.inf if np.isnan(r["mean_err_mm"]) else r["mean_err_mm"]))
    others = ", ".join(f"{r['mean_err_mm']:.2f} mm for {r['method']}" for r in rows
                       if r is not best)
    headline = (f"{best['method']} reproduces the tracked tip best: mean error "
                f"{best['mean_err_mm']:.2f} mm" + (f" vs {others}" if others else "") + ".")
    counts = {m: {"ok": int(np.sum(status[m] == "ok")), "failed": int(np.sum(status[m] != "ok"))}
              for m in methods}
    params = {"methods": methods, **dataclasses.asdict(opts), "robot": arm.describe(),
              "columns": list(names), "chunk_frames": chunk_size(chunk_frames)}
    write_json(out / "manifest.json", make_manifest(
        "fk", cfg, [path], {"total": n, "with_input": int(idx.size), "per_method": counts},
        {"total": time.perf_counter() - t0, "time_per_sample_us": times}, params,
        warnings=run.current_warnings()))
    rep = Report(f"phshape fk: {take.name}")
    rep.paragraph(f"**{headline}**")
    rep.paragraph(
        f"{idx.size} of {n} frames have a tracked pose and every measured length "
        f"({', '.join(names)}). The arc FKM solves each section's arc from its actuators' "
        "lengths, after subtracting the path through the lower sections at each actuator's "
        "angle (least squares with 4 or more actuators: `residual_mm` and `res_section{k}` in "
        "tips.parquet), and chains the sections.")
    rep.heading("Tip position error against the tracked tip")
    rep.table(["method", "mean (mm)", "std (mm)", "max (mm)", "µs / sample", "failed",
               "median residual (mm)"],
              [[r["method"], r["mean_err_mm"], r["std_err_mm"], r["max_err_mm"],
                r["time_per_sample_us"], counts[r["method"]]["failed"],
                float(np.nanmedian(np.sqrt(np.sum(resid[r["method"]] ** 2, axis=1))))
                if idx.size else np.nan] for r in rows],
              digits=[0, 3, 3, 3, 1, 0, 4])
    if truth_rows:
        rep.heading("Against the simulator's true tip")
        rep.table(["method", "mean (mm)", "std (mm)", "max (mm)"],
                  [[r["method"], r["mean_err_mm"], r["std_err_mm"], r["max_err_mm"]]
                   for r in truth_rows], digits=[0, 3, 3, 3])
    rep.figure(figs["trajectory"], "figures/fk_trajectory.png", "Tip trajectory: tracked and each FKM")
    rep.figure(figs["errors"], "figures/fk_errors.png", "Tip error over the take")
    rep.provenance_file(out / "manifest.json")
    rep.warnings(run.report_notes())
    atomic_write_text(out / "report.md", rep.to_markdown())
    atomic_write_text(out / "report.html", rep.to_html())
    return {"name": name, "path": str(path), "total": n, "ok": int(idx.size), "headline": headline}
