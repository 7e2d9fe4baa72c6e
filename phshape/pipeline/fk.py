"""``phshape fk`` on one take: tip positions from the measured lengths against the tracked tip
(thesis Table 4.3, Fig. 4.14), for the CBHA layout (:func:`fk_take`) and N-section arms
(:func:`fk_take_sections`)."""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np
import pyarrow as pa

from phshape.errors import InputError
from phshape.io.outputs import (
    atomic_write_text,
    table_writer,
    write_json,
    write_table,
)
from phshape.io.report import Report
from phshape.kinematics import (
    get_fk_method,
)
from phshape.kinematics.ph_forward import DEFAULT_NOISE_MM
from phshape.kinematics.trajectory_prior import ACCEL_GRID
from phshape.pipeline.common import (
    CurveOptions,
    Progress,
    Run,
    make_manifest,
    no_progress,
    note_warning,
)
from phshape.pipeline.fk_calibration import load_length_calibration
from phshape.pipeline.kinematics_base import (
    CAL_FK,
    DEFAULT_METHODS,
    DEFAULT_METHODS_SECTIONS,
    FK_STAGE,
    FK_SUMMARY,
    LENGTHS_ONLY_FK,
    PH_FK,
    ROD_NOTE,
    THESIS_FK,
    TUBES,
    FrameProgress,
    arm_layout,
    cbha_robot,
    check_methods,
    config_with_lengths,
    load_sections,
    load_with_lengths,
    method_kwargs,
    method_label,
    rod_caveat,
    solve_spans,
    truth_columns,
)
from phshape.pipeline.measures import FIGURE_FRAMES, chunk_size
from phshape.plot import FigureOptions
from phshape.plot import kinematics as pk
from phshape.plot.animation import decimate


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
        kw.update(method_kwargs(m, cfg, idx, p, rod_options, hybrid_model, "fk",
                                 length_calibration=length_calibration, opts=opts))
    elif m in ("rod", "hybrid"):
        kw.update(method_kwargs(m, cfg, idx, p, rod_options, hybrid_model, "fk", progress))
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
    cfg, take = load_with_lengths(path, name, config, lengths_file)
    p = take.poses
    n = len(p.frame)
    frames = np.asarray(p.frame, dtype=np.int64)
    robot = cbha_robot(cfg)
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
            m_spans = solve_spans(m_have, m_idx, chunk_frames)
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
                + rod_caveat(best["method"]) + method_advice(rows))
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


#: The PH-FKM methods that use no length calibration.
UNCALIBRATED_PH = ("ph", "ph6", "ph-traj", "ph6-traj")


def method_advice(rows) -> str:
    """A sentence steering to the method right for the data, when an uncalibrated PH-FKM method
    lost to the arc FKM on this take (issue 25: its error is the PH backbone's model error)."""
    err = {r["method"]: r["mean_err_mm"] for r in rows if np.isfinite(r["mean_err_mm"])}
    ph = {m: e for m, e in err.items() if m in UNCALIBRATED_PH}
    if "arc" not in err or not ph or min(ph.values()) <= err["arc"]:
        return ""
    m = min(ph, key=ph.get)
    return (f" Without a calibration take use `arc` here ({err['arc']:.2f} mm vs {ph[m]:.2f} mm "
            f"for `{m}`): uncalibrated PH-FKM carries the PH backbone's model error (one "
            "min-energy curve is shorter than the arm and places the section junction by energy; "
            "docs/kinematics.md); with a calibration take, `phshape calibrate-fk` and `ph6-cal`.")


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
              [[method_label(r["method"]), r["mean_err_mm"], r["std_err_mm"], r["max_err_mm"],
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
    cfg, take, arm, names, measured = load_sections(path, name, config, lengths_file)
    methods = methods or DEFAULT_METHODS_SECTIONS["fk"]
    check_methods("fk", methods, arm)
    p = take.poses
    n = len(p.frame)
    frames = np.asarray(p.frame, dtype=np.int64)
    # the N-section FK methods (arc) need the lengths only: every frame with lengths gets a tip,
    # also where the tip or the base is not tracked
    have = np.all(np.isfinite(measured), axis=1)
    idx = np.flatnonzero(have)
    spans = solve_spans(have, idx, chunk_frames)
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
    truth = truth_columns(path, frames, names)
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
