"""``phshape calibrate``: learn the junction-point calibration (thesis 3.8) and apply it.

Training: for every frame of the training takes with a pose and a tracked junction, the
min-energy quintic PH curve is built, the junction correction computed (eqs. 3.114-3.118, and the
least-squares variant over every level), and the networks of :class:`phshape.learn.calibration.
Calibration` fitted. The report gives the MSE per set, learning curves and, on held-out takes,
the before/after table of thesis Table 3.5.
"""

from __future__ import annotations

import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pandas as pd

from phshape.curves import BezierCurve
from phshape.errors import InputError, ModelFileError, UsageError
from phshape.io.models import read_json, write_json_atomic
from phshape.io.outputs import atomic_write_text, file_sha256, write_json, write_table
from phshape.io.report import Report
from phshape.io.tables import read_lengths_table
from phshape.learn.calibration import (
    Calibration,
    CalibrationData,
    CalibrationOptions,
    config_summary,
    fit_calibration,
)
from phshape.learn.correction import junctions_correction
from phshape.learn.sizing import StepTally, learning_curve
from phshape.pipeline.common import (
    CurveOptions,
    Progress,
    Run,
    RunResult,
    build_curves,
    load_config_for,
    load_take,
    make_manifest,
    no_progress,
    note_warning,
    resolve_takes,
    take_names,
)
from phshape.pipeline.sizing import FIT_STAGE, sizing_report, write_sizing
from phshape.plot import FigureOptions
from phshape.plot import calibration as pcal
from phshape.take import metrics
from phshape.take.poses import LengthsRows

METHODS = ("thesis", "least-squares")
#: The thesis's hidden size (section 3.8.2), always in the learning curve for comparison.
THESIS_HIDDEN = (10,)


def read_calibration(path, config_summary: dict | None = None) -> Calibration:
    """Read and validate ``calibration.json``; optionally check it against a run's config.

    Raises
    ------
    ModelFileError
        Naming the file (and the entry, or every config difference).
    """
    cal = Calibration.from_dict(read_json(path), where=str(Path(path)))
    if config_summary is not None:
        try:
            cal.check_compatible(config_summary)
        except ModelFileError as exc:
            raise ModelFileError(f"{path}: {exc}") from exc
    return cal


def write_calibration(path, calibration: Calibration) -> None:
    """Write ``calibration.json`` atomically (temporary sibling file + rename)."""
    write_json_atomic(path, calibration.to_dict())


def _length_input_names(cfg) -> tuple[str, ...] | None:
    """Documented names of the run-time models' length inputs: None for the CBHA layout (its
    section-1 lengths l1..l3), else the ``L{k}_{a}`` of every section but the last."""
    if cfg.robot.is_cbha_layout:
        return None
    return tuple(c for sec in cfg.robot.length_columns[:-1] for c in sec)


def _has_lengths(take) -> bool:
    """Whether the take's config gives the length inputs of the run-time models."""
    if take.cfg.robot.is_cbha_layout:
        return getattr(take.poses, "lengths_section1", None) is not None
    return take.cfg.length_columns is not None and bool(_length_input_names(take.cfg))


def _summary_for(cfg, take, use_lengths: bool) -> dict:
    return config_summary(cfg.robot.name, cfg.robot.section_lengths_mm, take.level_names,
                          junction_level=cfg.junction_level, section1_lengths=use_lengths,
                          junction_levels=cfg.junction_levels,
                          length_inputs=_length_input_names(cfg) if use_lengths else None)


def _section1(take, use_lengths: bool, idx):
    """The length inputs of the frames ``idx``: the CBHA's l1..l3, else sections 1..N-1."""
    if not use_lengths:
        return None
    if not take.cfg.robot.is_cbha_layout:
        return _interior_lengths(take)[idx]
    l1 = getattr(take.poses, "lengths_section1", None)
    if l1 is None:
        raise InputError(f"{take.path}: the calibration uses section-1 potentiometer lengths, but "
                         "the config has no [lengths] table with `section1` columns.")
    return np.asarray(l1)[idx]


def _interior_lengths(take) -> np.ndarray:
    """Actuator lengths to the end of every section but the last, on the take's frames (mm)."""
    cfg = take.cfg
    if cfg.length_columns is None or not _length_input_names(cfg):
        raise InputError(f"{take.path}: the calibration uses the actuator lengths to the section "
                         "ends, but the config has no [lengths] table (or the arm has one "
                         "section).")
    cols = [c for sec in cfg.length_columns[:-1] for c in sec]
    spec = cfg.lengths
    frame, values = read_lengths_table(spec.file, spec.frame_column, cols)
    joined, _ = LengthsRows(frame, values, 0, str(spec.file)).join(take.poses.frame)
    return joined


def _junction_columns(take, junctions) -> list[int]:
    return [take.level_names.index(name) for _, name in junctions]


class AppliedCalibration:
    """A calibration file bound to how it is applied (mode), used by reconstruct/compare."""

    def __init__(self, path: Path, calibration, mode: str | None = None) -> None:
        self.path = Path(path)
        self.calibration = calibration
        self.mode = mode or calibration.default_mode

    def __getstate__(self):  # process pools re-read the file (no pickled models on disk)
        return {"path": self.path, "mode": self.mode}

    def __setstate__(self, state):
        self.path = state["path"]
        self.mode = state["mode"]
        self.calibration = read_calibration(self.path)

    @property
    def uses_lengths(self) -> bool:
        return bool(self.calibration.config.get("section1_lengths"))

    def apply_to_curve(self, curve, take, idx):
        """The corrected (non-PH) quintic (``quintic-ph-cal``) for the frames ``idx`` of ``take``."""
        cfg_summary = _summary_for(take.cfg, take, self.uses_lengths)
        self.calibration.check_compatible(cfg_summary)
        note = payload_warning(self.calibration.training_takes, take.cfg.take.mass_g)
        if note:
            note_warning(f"{take.path}: the calibration {self.path} {note}")
        p = take.poses
        h = None
        if self.mode == "thesis":
            js = _junction_columns(take, self.calibration.junctions)
            res = curve.closest_point(take.level_points[idx][:, js])
            h = np.asarray(res.h)
            h = h[:, 0] if len(js) == 1 else h
        return self.calibration.apply_curve(curve, p.tip[idx], p.tip_tangent[idx],
                                            _section1(take, self.uses_lengths, idx),
                                            mode=self.mode, h=h)


def payload_warning(training_takes, mass_g) -> str | None:
    """``"was fitted on ... g ..."`` when a take's payload lies outside the training takes'.

    The correction learns the shapes of the training takes, which a payload changes: fitted at
    0 g and applied at 300 g on a simulated 250 mm arm, ``quintic-ph-cal`` went from 2.82 to
    3.24 mm (the PH shape from 5.11 to 6.39 mm). None when a payload is unknown (files written
    before the payloads were recorded, configs without ``[take] mass_g``).
    """
    masses = [t.get("mass_g") for t in training_takes]
    if mass_g is None or not masses or any(not isinstance(m, int | float) for m in masses):
        return None
    lo, hi = min(masses), max(masses)
    if lo - 1e-9 <= float(mass_g) <= hi + 1e-9:
        return None
    span = f"{lo:g} g" if lo == hi else f"{lo:g}-{hi:g} g"
    return (f"was fitted on takes with a {span} tip payload, this take carries "
            f"{float(mass_g):g} g ([take] mass_g): the correction learned the shapes of the "
            "training payload; calibrate on takes with this payload.")


def load_calibration_for_apply(path: Path, mode: str | None = None) -> AppliedCalibration:
    """Read ``calibration.json`` for ``reconstruct`` / ``compare-curves --calibration``."""
    return AppliedCalibration(Path(path), read_calibration(Path(path)), mode)


def _training_arrays(take, cfg, opts: CurveOptions, use_lengths: bool):
    """Control points, tip pose, junction and levels of the frames usable for training."""
    fc = build_curves("quintic-ph", take, cfg, opts)
    if not cfg.junction_levels:
        raise InputError(f"{cfg.path}: no [[levels]] entry has role = \"junction\"; the "
                         "calibration needs the tracked junction.")
    js = _junction_columns(take, cfg.junction_levels)
    ok = fc.status[fc.index] == "ok"
    idx = fc.index[ok]
    cp = np.asarray(fc.curve.control_points)[ok]
    p = take.poses
    junction = take.level_points[idx][:, js]  # (n, J, 3)
    keep = np.any(np.all(np.isfinite(junction), axis=2), axis=1)  # a junction is tracked
    idx, cp = idx[keep], cp[keep]
    l1 = _section1(take, use_lengths, idx)
    if l1 is not None:
        good = np.all(np.isfinite(l1), axis=1)
        idx, cp, l1 = idx[good], cp[good], l1[good]
    p_mid = take.level_points[idx][:, js]
    return {"cp": cp, "tip": p.tip[idx], "tip_tangent": p.tip_tangent[idx],
            "p_mid": p_mid[:, 0] if len(js) == 1 else p_mid, "levels": take.level_points[idx],
            "l1": l1, "frames": np.asarray(p.frame)[idx]}


def _concat(parts: list[dict]) -> dict:
    out = {}
    for k in parts[0]:
        vals = [p[k] for p in parts]
        out[k] = None if vals[0] is None else np.concatenate(vals)
    return out


def evaluate_on_take(cal: AppliedCalibration, take, cfg, opts: CurveOptions) -> dict:
    """Mean distance per tracked level: PH shape vs each correction (thesis Table 3.5)."""
    fc = build_curves("quintic-ph", take, cfg, opts)
    ok = fc.status[fc.index] == "ok"
    idx = fc.index[ok]
    curve = fc.curve.take(np.flatnonzero(ok))
    levels = take.level_points[idx]
    rows = {"PH based shape": metrics.level_distances(curve, levels)}
    c = cal.calibration
    l1 = _section1(take, cal.uses_lengths, idx)
    p = take.poses
    modes = [("runtime", "corrected (run-time model, thesis rule)")]
    if c.runtime_least_squares is not None:
        modes.append(("least-squares", "corrected (run-time model, least squares)"))
    js = _junction_columns(take, c.junctions)
    hj = np.asarray(curve.closest_point(levels[:, js]).h)  # (n, J)
    if c.nn1 is not None and c.nn2 is not None:
        modes.append(("thesis", "corrected (NN1/NN2 with the tracked junction's h)"))
    h_thesis = hj[:, 0] if len(js) == 1 else hj
    for mode, label in modes:
        new = c.apply(np.asarray(curve.control_points), p.tip[idx], p.tip_tangent[idx], l1,
                      mode=mode, h=h_thesis if mode == "thesis" else None)
        cc = BezierCurve(np.where(np.isfinite(new), new, np.asarray(curve.control_points)))
        rows[label] = metrics.level_distances(cc, levels)
    # the exact correction with the tracked junction(s) (what the networks learn), for reference
    exact = junctions_correction(np.asarray(curve.control_points), hj, levels[:, js],
                                 min_weight=c.min_weight).control_points
    rows["exact thesis correction (tracked junction)"] = metrics.level_distances(
        BezierCurve(np.where(np.isfinite(exact), exact, np.asarray(curve.control_points))), levels)
    junctions = [(k, nm) for k, nm in c.junctions]
    return {"levels": take.level_names, "rows": rows, "n": int(idx.size), "junctions": junctions}


def calibrate(takes, config, out: Path, *, method: str = "thesis", holdout=(),
              hidden: int | None = None, seed: int = 0, use_lengths: bool | None = None,
              opts: CurveOptions | None = None, overwrite: bool = False,
              learning: bool = True, max_epochs: int = 1000,
              progress: Progress = no_progress,
              figures: FigureOptions | None = None, run: Run | None = None) -> RunResult:
    """Fit a calibration on ``takes``; evaluate it on ``holdout`` takes; write ``out``.

    ``hidden``: neurons of every network's hidden layer (10 is the thesis's); None chooses each
    network's size by validation error (:func:`phshape.learn.sizing.fit_sized`). ``learning``:
    also refit the default run-time network on growing shares of the training postures
    (``learning_curve.csv``, ``figures/learning_vs_postures.png``). ``max_epochs``: the
    Levenberg-Marquardt epoch limit of every network (early stopping usually ends sooner).
    ``figures``: formats and dpi of the figures (default PNG at 200 dpi). ``run``: the command's
    run (its output folder and warnings; a new one by default).
    """
    run = run if run is not None else Run("calibrate")
    if method not in METHODS:
        raise UsageError(f"--method must be one of {', '.join(METHODS)}; got {method!r}.")
    opts = opts or CurveOptions()
    t0 = time.perf_counter()
    paths = resolve_takes(takes)
    hold_paths = resolve_takes(holdout) if holdout else []
    overlap = {p.resolve() for p in paths} & {p.resolve() for p in hold_paths}
    if overlap:
        raise InputError(f"--holdout take also used for training: {sorted(map(str, overlap))[0]}")
    parts, cfg0, take0, hashes = [], None, None, []
    for i, (pth, nm) in enumerate(zip(paths, take_names(paths))):
        cfg = load_config_for(config, pth)
        take = load_take(pth, cfg, nm)
        if use_lengths is None:
            use_lengths = _has_lengths(take)
        if cfg0 is None:
            cfg0, take0 = cfg, take
        parts.append(_training_arrays(take, cfg, opts, use_lengths))
        entry = {"name": nm, "sha256": file_sha256(pth)}
        if cfg.take.mass_g is not None:
            entry["mass_g"] = float(cfg.take.mass_g)
        hashes.append(entry)
        progress("read takes", i + 1, len(paths))
    data = _concat(parts)
    n = data["cp"].shape[0]
    if n < 30:
        raise InputError(f"only {n} training frames have a pose and a tracked junction; the "
                         "calibration needs at least 30 (70/15/15 split).")
    summary = _summary_for(cfg0, take0, bool(use_lengths))
    tally = StepTally(lambda done, total: progress(FIT_STAGE, done, total))
    result = fit_calibration(
        CalibrationData(data["cp"], data["tip"], data["tip_tangent"], data["p_mid"],
                        level_points=data["levels"], section1_lengths=data["l1"]),
        summary, options=CalibrationOptions(
            method=method, hidden=None if hidden is None else (int(hidden),), seed=seed,
            max_epochs=int(max_epochs)),
        training_takes=hashes, on_step=tally.sub())
    cal, fits = result.calibration, result.fits
    corrections = {"junction": result.junction, "least_squares": result.least_squares,
                   "junctions": result.junctions}
    t_fit = time.perf_counter() - t0
    curves = _learning_curves(result, method, seed, max_epochs, tally) if learning else None
    out = Path(out)
    with run.folder(out, overwrite) as tmp:
        write_calibration(tmp / "calibration.json", cal)
        applied = AppliedCalibration(tmp / "calibration.json", cal)
        evals = []
        for pth, nm in zip(hold_paths, take_names(hold_paths)):
            cfg = load_config_for(config, pth)
            take = load_take(pth, cfg, nm)
            evals.append((nm, evaluate_on_take(applied, take, cfg, opts)))
        train_eval = evaluate_on_take(applied, take0, cfg0, opts)
        write_evaluation(tmp / "evaluation.csv", evals, (take0.name, train_eval))
        figures = figures or FigureOptions()
        figs = _figures(tmp / "figures", fits, corrections, data, figures)
        name = _default_network(method)
        sizing = write_sizing(tmp, name, result.size_searches, curves,
                              f"{name}: held-out (validation) error vs training postures",
                              figures=figures)
        write_json(tmp / "manifest.json", make_manifest(
            "calibrate", cfg0, paths + hold_paths,
            {"training_frames": n, "holdout_takes": [e[0] for e in evals]},
            {"fit": t_fit, "total": time.perf_counter() - t0},
            {"method": method, "hidden": "validation" if hidden is None else hidden, "seed": seed, "use_lengths": bool(use_lengths),
             **({} if max_epochs == 1000 else {"max_epochs": int(max_epochs)}), **asdict(opts)},
            warnings=run.current_warnings()))
        _report(tmp, cal, fits, corrections, data, evals, train_eval, take0.name, figs, method,
                sizing, run)
    return RunResult(out=out, headline=calibrate_headline(n, method, out, evals))


def calibrate_headline(n: int, method: str, out: Path, evals: list) -> str:
    """One line: frames, method, file, and on the first held-out take the mean distance of
    every tracked level before (PH shape) and after the model the calibration applies by
    default (the run-time model of ``method``: :data:`DEFAULT_MODEL`), junctions marked."""
    head = f"calibration fitted on {n} frames ({method}); wrote {out / 'calibration.json'}"
    if not evals:
        return head
    nm, ev = evals[0]
    label = DEFAULT_MODEL[method] if DEFAULT_MODEL[method] in ev["rows"] else RUNTIME_THESIS
    junctions = {name for _, name in ev["junctions"] if "junction" not in name}
    parts = []
    for j, level in enumerate(ev["levels"]):
        before = np.nanmean(ev["rows"][PH_SHAPE][:, j])
        after = np.nanmean(ev["rows"][label][:, j])
        parts.append(f"{level}{' (junction)' if level in junctions else ''} {before:.2f} mm -> "
                     f"{after:.2f} mm")
    return (head + f"; on {nm}, mean distance PH shape -> {label.removeprefix('corrected (')[:-1]}"
            f" (applied by default): " + ", ".join(parts))


#: Row labels of the before/after tables, and their short names in ``evaluation.csv``.
PH_SHAPE = "PH based shape"
RUNTIME_THESIS = "corrected (run-time model, thesis rule)"
MODEL_IDS = {
    PH_SHAPE: "quintic-ph",
    RUNTIME_THESIS: "runtime-thesis",
    "corrected (run-time model, least squares)": "runtime-least-squares",
    "corrected (NN1/NN2 with the tracked junction's h)": "thesis-nn1-nn2",
    "exact thesis correction (tracked junction)": "exact-thesis",
}
#: The row of the model a calibration of each ``--method`` applies by default.
DEFAULT_MODEL = {"thesis": RUNTIME_THESIS,
                 "least-squares": "corrected (run-time model, least squares)"}


def write_evaluation(path: Path, evals: list, train: tuple) -> pd.DataFrame:
    """``evaluation.csv``: distance (mm) of every tracked level, junctions marked, per model.

    One row per (take, level, model): ``set`` is ``holdout`` or ``training`` (in-sample),
    ``junction_section`` the section a junction level ends (empty for other levels), ``model``
    one of :data:`MODEL_IDS`' values (``quintic-ph`` = before calibration), and the mean,
    median and largest distance over the frames where the level is tracked.
    """
    rows = []
    for set_name, (take_name, ev) in [("holdout", e) for e in evals] + [("training", train)]:
        section = {name: k for k, name in ev["junctions"]}
        for label, d in ev["rows"].items():
            for j, level in enumerate(ev["levels"]):
                col = d[:, j]
                fin = col[np.isfinite(col)]
                rows.append({
                    "take": take_name, "set": set_name, "level": level,
                    "junction_section": section.get(level, pd.NA), "model": MODEL_IDS[label],
                    "mean_mm": float(fin.mean()) if fin.size else np.nan,
                    "median_mm": float(np.median(fin)) if fin.size else np.nan,
                    "max_mm": float(fin.max()) if fin.size else np.nan,
                    "n_frames": int(fin.size),
                })
    df = pd.DataFrame(rows)
    df["junction_section"] = df["junction_section"].astype("Int64")
    return write_table(df, csv=path)


def _default_network(method: str) -> str:
    return "runtime_least_squares" if method == "least-squares" else "runtime"


def _learning_curves(result, method: str, seed: int, max_epochs: int = 1000,
                     tally: StepTally | None = None) -> list:
    """Learning curves of the default run-time network: its size, and the thesis's if other
    (their refits counted by ``tally``)."""
    tally = tally or StepTally(None)
    name = _default_network(method)
    if name not in result.fits:
        return []
    x, y = result.samples[name]
    fitted = result.fits[name]
    known = dict(result.size_searches[name].fits) if name in result.size_searches else {}
    known[tuple(fitted.model.hidden)] = fitted
    sizes = [tuple(fitted.model.hidden)]
    if THESIS_HIDDEN not in sizes:
        sizes.append(THESIS_HIDDEN)
    return [learning_curve(x, y, h, seed=seed, full=known.get(h), max_epochs=max_epochs,
                           on_step=tally.sub()) for h in sizes]


def _figures(figdir: Path, fits: dict, corrections: dict, data: dict,
             figures: FigureOptions) -> dict:
    figs = {"learning": pcal.learning_curves(figdir / "learning_curves.png", fits,
                                             options=figures)}
    corrected, moved, status = corrections["junction"]
    figs["moves"] = pcal.correction_sizes(figdir / "corrections.png", data["cp"], corrected,
                                          moved, corrections.get("least_squares"),
                                          options=figures)
    return figs


def _table_rows(ev: dict) -> tuple[list[str], list[list]]:
    header = ["tracked level"] + list(ev["rows"])
    several = len(ev["junctions"]) > 1
    section = {name: k for k, name in ev["junctions"]}
    rows = []
    for j, level in enumerate(ev["levels"]):
        label = (f"{level} (junction, end of section {section[level]})"
                 if several and level in section else level)
        rows.append([label] + [float(np.nanmean(d[:, j])) if np.any(np.isfinite(d[:, j])) else np.nan
                               for d in ev["rows"].values()])
    if several:
        js = [ev["levels"].index(name) for _, name in ev["junctions"]]
        rows.append(["all junctions"] + [float(np.nanmean(d[:, js])) for d in ev["rows"].values()])
    rows.append(["all levels"] + [float(np.nanmean(d)) for d in ev["rows"].values()])
    return header, rows


_WHY_NOT = {1: "its point's Bernstein weight below the limit (too close to an end)",
            2: "not tracked", 3: "its point taken by a junction with a larger weight",
            4: "too close to the other junction for a stable 2 x 2 solve"}


def _junctions_paragraph(cal, n: int) -> str:
    """What the thesis rule did per junction (several junctions)."""
    parts = []
    for name, d in cal.info["junctions"].items():
        counts = d["status_counts"]
        fitted = int(counts["0"])
        text = (f"`{name}` (end of section {d['section']}) was passed through exactly in "
                f"{fitted} of {n} frames (it determined P2 in {d['moved_p2']}, P3 in "
                f"{d['moved_p3']})")
        why = [f"{counts[str(k)]} {reason}" for k, reason in _WHY_NOT.items()
               if int(counts[str(k)])]
        parts.append(text + ("; not fitted: " + ", ".join(why) if why else ""))
    return ("The thesis rule (eqs. 3.114-3.118) per junction: each tracked junction moves the "
            "free point with the larger Bernstein weight at its parameter (P2 if h <= 0.5, else "
            "P3); two junctions on either side of h = 0.5 move both points together (one 2 x 2 "
            "solve per coordinate), so the curve passes through both. " + "; ".join(parts)
            + ". The least-squares variant moves P2 and P3 to fit every tracked level.")


def _report(out, cal, fits, corrections, data, evals, train_eval, train_name, figs, method,
            sizing, run: Run):
    rep = Report("phshape calibrate: junction-point calibration of the quintic PH shape")
    n = data["cp"].shape[0]
    corrected, moved, status = corrections["junction"]
    if "junctions" in cal.info:
        rep.paragraph(
            f"Fitted on **{n} frames** of {len(cal.training_takes)} take(s); method `{method}`; "
            f"{len(cal.junctions)} tracked junctions. " + _junctions_paragraph(cal, n)
            + f" {int(np.sum(status != 0))} frames had no junction that could be fitted. The "
            "corrected curve is no longer PH: its length and energy are computed by quadrature.")
    else:
        rep.paragraph(
            f"Fitted on **{n} frames** of {len(cal.training_takes)} take(s); method `{method}`. "
            f"The thesis rule (eqs. 3.114-3.118) moved P2 in {int(np.sum(moved == 2))} frames and "
            f"P3 in {int(np.sum(moved == 3))}; {int(np.sum(status != 0))} frames could not be "
            "corrected (junction parameter too close to an end, or missing data). The corrected "
            "curve is no longer PH: its length and energy are computed by quadrature.")
    if evals:
        for nm, ev in evals:
            rep.heading(f"Before/after on the held-out take {nm} (cf. thesis Table 3.5)")
            header, rows = _table_rows(ev)
            rep.table(header, rows, caption=f"mean distance (mm) over {ev['n']} postures")
            _verdict(rep, ev)
    else:
        rep.paragraph("No held-out take was given (`--holdout TAKE`): the table below is on the "
                      "training data and is optimistic.")
    rep.heading(f"On the training take {train_name}")
    header, rows = _table_rows(train_eval)
    rep.table(header, rows, caption=f"mean distance (mm) over {train_eval['n']} postures (in-sample)")
    rep.heading("Networks")
    net_rows = []
    for name, fit in fits.items():
        s = fit.summary()
        net_rows.append([name, str(fit.model.layer_sizes), fit.mse["train"], fit.mse["val"],
                         fit.mse["test"], s.get("best_epoch", fit.best_epoch), fit.stop_reason])
    rep.table(["network", "layers", "MSE train", "MSE val", "MSE test", "best epoch", "stopped by"],
              net_rows, digits=[0, 0, 5, 5, 5, 0, 0])
    rep.paragraph(
        "Trained with Levenberg-Marquardt (MATLAB `trainlm` re-implemented in numpy, analytic "
        "Jacobian), 70/15/15 split, early stopping after 6 epochs without a better validation "
        "error, as in the thesis. `nn1`/`nn2` are the thesis's networks (moved control point and "
        "junction h -> corrected point); they need the tracked junction at run time. The run-time "
        "models (the default when applying) need only the tip pose"
        + (_lengths_phrase(cal.config) if cal.config.get("section1_lengths") else "."))
    rep.figure(figs["learning"], "figures/learning_curves.png", "Learning curves (MSE per epoch)")
    sizing_report(rep, sizing, "`--hidden N`")
    rep.figure(figs["moves"], "figures/corrections.png", "Size of the corrections of P2 and P3")
    rep.heading("Using it")
    rep.code("phshape reconstruct TAKE --config C --calibration calibration.json --out DIR\n"
             "phshape compare-curves TAKE --config C --calibration calibration.json --out DIR")
    rep.provenance_file(out / "manifest.json")
    rep.warnings(run.report_notes())
    atomic_write_text(out / "report.md", rep.to_markdown())
    atomic_write_text(out / "report.html", rep.to_html())


def _lengths_phrase(config: dict) -> str:
    names = config.get("length_inputs")
    if names is None:
        return " and the section-1 potentiometer lengths."
    return f" and the actuator lengths to the section ends before the tip ({', '.join(names)})."


def _verdict(rep, ev: dict) -> None:
    rows = ev["rows"]
    base = float(np.nanmean(rows["PH based shape"]))
    thesis = float(np.nanmean(rows["corrected (run-time model, thesis rule)"]))
    text = (f"Over all levels the run-time thesis correction gives {thesis:.3f} mm against "
            f"{base:.3f} mm for the PH shape")
    ls = rows.get("corrected (run-time model, least squares)")
    if ls is not None:
        lsm = float(np.nanmean(ls))
        text += (f"; the least-squares variant gives {lsm:.3f} mm, so it "
                 f"{'beats' if lsm < thesis else 'does not beat'} the thesis method on this take")
    if len(ev["junctions"]) > 1:
        per = []
        for _, name in ev["junctions"]:
            j = ev["levels"].index(name)
            per.append(f"{name} {np.nanmean(rows[PH_SHAPE][:, j]):.3f} -> "
                       f"{np.nanmean(rows[RUNTIME_THESIS][:, j]):.3f} mm"
                       + (f" (least squares {np.nanmean(ls[:, j]):.3f} mm)" if ls is not None
                          else ""))
        text += "; at the junctions (run-time thesis model): " + ", ".join(per)
    rep.paragraph(text + ".")
