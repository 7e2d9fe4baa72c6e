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

from phshape.curves import BezierCurve
from phshape.errors import InputError, ModelFileError
from phshape.io.models import read_json, write_json_atomic
from phshape.io.outputs import atomic_write_text, file_sha256, write_json
from phshape.io.report import Report
from phshape.learn.calibration import (
    Calibration,
    CalibrationData,
    CalibrationOptions,
    config_summary,
    fit_calibration,
)
from phshape.learn.correction import junction_correction
from phshape.learn.sizing import learning_curve
from phshape.pipeline.common import (
    CurveOptions,
    Progress,
    RunResult,
    build_curves,
    load_config_for,
    load_take,
    make_manifest,
    no_progress,
    resolve_takes,
    run_folder,
    take_names,
)
from phshape.pipeline.sizing import sizing_report, write_sizing
from phshape.plot import calibration as pcal
from phshape.take import metrics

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


def _summary_for(cfg, take, use_lengths: bool) -> dict:
    return config_summary(cfg.robot.name, cfg.robot.section_lengths_mm, take.level_names,
                          junction_level=cfg.junction_level, section1_lengths=use_lengths)


def _section1(take, use_lengths: bool, idx):
    if not use_lengths:
        return None
    l1 = getattr(take.poses, "lengths_section1", None)
    if l1 is None:
        raise InputError(f"{take.path}: the calibration uses section-1 potentiometer lengths, but "
                         "the config has no [lengths] table with `section1` columns.")
    return np.asarray(l1)[idx]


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
        p = take.poses
        h = None
        if self.mode == "thesis":
            j = take.level_names.index(take.cfg.junction_level)
            res = curve.closest_point(take.level_points[idx][:, j:j + 1])
            h = np.asarray(res.h)[:, 0]
        return self.calibration.apply_curve(curve, p.tip[idx], p.tip_tangent[idx],
                                            _section1(take, self.uses_lengths, idx),
                                            mode=self.mode, h=h)


def load_calibration_for_apply(path: Path, mode: str | None = None) -> AppliedCalibration:
    """Read ``calibration.json`` for ``reconstruct`` / ``compare-curves --calibration``."""
    return AppliedCalibration(Path(path), read_calibration(Path(path)), mode)


def _training_arrays(take, cfg, opts: CurveOptions, use_lengths: bool):
    """Control points, tip pose, junction and levels of the frames usable for training."""
    fc = build_curves("quintic-ph", take, cfg, opts)
    if cfg.junction_level is None:
        raise InputError(f"{cfg.path}: no [[levels]] entry has role = \"junction\"; the "
                         "calibration needs the tracked junction.")
    j = take.level_names.index(cfg.junction_level)
    ok = fc.status[fc.index] == "ok"
    idx = fc.index[ok]
    cp = np.asarray(fc.curve.control_points)[ok]
    p = take.poses
    junction = take.level_points[idx, j]
    keep = np.all(np.isfinite(junction), axis=1)
    idx, cp = idx[keep], cp[keep]
    l1 = _section1(take, use_lengths, idx)
    if l1 is not None:
        good = np.all(np.isfinite(l1), axis=1)
        idx, cp, l1 = idx[good], cp[good], l1[good]
    return {"cp": cp, "tip": p.tip[idx], "tip_tangent": p.tip_tangent[idx],
            "p_mid": take.level_points[idx, j], "levels": take.level_points[idx],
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
    j = take.level_names.index(cfg.junction_level)
    hj = np.asarray(curve.closest_point(levels[:, j:j + 1]).h)[:, 0]
    if c.nn1 is not None and c.nn2 is not None:
        modes.append(("thesis", "corrected (NN1/NN2 with the tracked junction's h)"))
    for mode, label in modes:
        new = c.apply(np.asarray(curve.control_points), p.tip[idx], p.tip_tangent[idx], l1,
                      mode=mode, h=hj if mode == "thesis" else None)
        cc = BezierCurve(np.where(np.isfinite(new), new, np.asarray(curve.control_points)))
        rows[label] = metrics.level_distances(cc, levels)
    # the exact correction with the tracked junction (what the networks learn), for reference
    exact, _ = junction_correction(np.asarray(curve.control_points), hj, levels[:, j])
    rows["exact thesis correction (tracked junction)"] = metrics.level_distances(
        BezierCurve(np.where(np.isfinite(exact), exact, np.asarray(curve.control_points))), levels)
    return {"levels": take.level_names, "rows": rows, "n": int(idx.size)}


def calibrate(takes, config, out: Path, *, method: str = "thesis", holdout=(),
              hidden: int | None = None, seed: int = 0, use_lengths: bool | None = None,
              opts: CurveOptions | None = None, overwrite: bool = False,
              learning: bool = True, progress: Progress = no_progress) -> RunResult:
    """Fit a calibration on ``takes``; evaluate it on ``holdout`` takes; write ``out``.

    ``hidden``: neurons of every network's hidden layer (10 is the thesis's); None chooses each
    network's size by validation error (:func:`phshape.learn.sizing.fit_sized`). ``learning``:
    also refit the default run-time network on growing shares of the training postures
    (``learning_curve.csv``, ``figures/learning_vs_postures.png``).
    """
    if method not in METHODS:
        raise InputError(f"--method must be one of {', '.join(METHODS)}; got {method!r}.")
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
            use_lengths = getattr(take.poses, "lengths_section1", None) is not None
        if cfg0 is None:
            cfg0, take0 = cfg, take
        parts.append(_training_arrays(take, cfg, opts, use_lengths))
        hashes.append({"name": nm, "sha256": file_sha256(pth)})
        progress("read takes", i + 1, len(paths))
    data = _concat(parts)
    n = data["cp"].shape[0]
    if n < 30:
        raise InputError(f"only {n} training frames have a pose and a tracked junction; the "
                         "calibration needs at least 30 (70/15/15 split).")
    summary = _summary_for(cfg0, take0, bool(use_lengths))
    progress("fit", 0, 1)
    result = fit_calibration(
        CalibrationData(data["cp"], data["tip"], data["tip_tangent"], data["p_mid"],
                        level_points=data["levels"], section1_lengths=data["l1"]),
        summary, options=CalibrationOptions(
            method=method, hidden=None if hidden is None else (int(hidden),), seed=seed),
        training_takes=hashes)
    cal, fits = result.calibration, result.fits
    corrections = {"junction": result.junction, "least_squares": result.least_squares}
    progress("fit", 1, 1)
    t_fit = time.perf_counter() - t0
    curves = _learning_curves(result, method, seed) if learning else None
    out = Path(out)
    with run_folder(out, overwrite) as tmp:
        write_calibration(tmp / "calibration.json", cal)
        applied = AppliedCalibration(tmp / "calibration.json", cal)
        evals = []
        for pth, nm in zip(hold_paths, take_names(hold_paths)):
            cfg = load_config_for(config, pth)
            take = load_take(pth, cfg, nm)
            evals.append((nm, evaluate_on_take(applied, take, cfg, opts)))
        train_eval = evaluate_on_take(applied, take0, cfg0, opts)
        figs = _figures(tmp / "figures", fits, corrections, data)
        name = _default_network(method)
        sizing = write_sizing(tmp, name, result.size_searches, curves,
                              f"{name}: held-out (validation) error vs training postures")
        write_json(tmp / "manifest.json", make_manifest(
            "calibrate", cfg0, paths + hold_paths,
            {"training_frames": n, "holdout_takes": [e[0] for e in evals]},
            {"fit": t_fit, "total": time.perf_counter() - t0},
            {"method": method, "hidden": "validation" if hidden is None else hidden, "seed": seed, "use_lengths": bool(use_lengths),
             **asdict(opts)}))
        _report(tmp, cal, fits, corrections, data, evals, train_eval, take0.name, figs, method,
                sizing)
    head = f"calibration fitted on {n} frames ({method}); wrote {out / 'calibration.json'}"
    if evals:
        nm, ev = evals[0]
        j = ev["levels"].index(cfg0.junction_level)
        before = np.nanmean(ev["rows"]["PH based shape"][:, j])
        after = np.nanmean(ev["rows"]["corrected (run-time model, thesis rule)"][:, j])
        head += f"; on {nm}: junction error {before:.2f} mm -> {after:.2f} mm"
    return RunResult(out=out, headline=head)


def _default_network(method: str) -> str:
    return "runtime_least_squares" if method == "least-squares" else "runtime"


def _learning_curves(result, method: str, seed: int) -> list:
    """Learning curves of the default run-time network: its size, and the thesis's if other."""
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
    return [learning_curve(x, y, h, seed=seed, full=known.get(h)) for h in sizes]


def _figures(figdir: Path, fits: dict, corrections: dict, data: dict) -> dict:
    figs = {"learning": pcal.learning_curves(figdir / "learning_curves.png", fits)}
    corrected, moved, status = corrections["junction"]
    figs["moves"] = pcal.correction_sizes(figdir / "corrections.png", data["cp"], corrected,
                                          moved, corrections.get("least_squares"))
    return figs


def _table_rows(ev: dict) -> tuple[list[str], list[list]]:
    header = ["tracked level"] + list(ev["rows"])
    rows = []
    for j, level in enumerate(ev["levels"]):
        rows.append([level] + [float(np.nanmean(d[:, j])) if np.any(np.isfinite(d[:, j])) else np.nan
                               for d in ev["rows"].values()])
    rows.append(["all levels"] + [float(np.nanmean(d)) for d in ev["rows"].values()])
    return header, rows


def _report(out, cal, fits, corrections, data, evals, train_eval, train_name, figs, method,
            sizing):
    rep = Report("phshape calibrate: junction-point calibration of the quintic PH shape")
    n = data["cp"].shape[0]
    corrected, moved, status = corrections["junction"]
    rep.paragraph(
        f"Fitted on **{n} frames** of {len(cal.training_takes)} take(s); method `{method}`. "
        f"The thesis rule (eqs. 3.114-3.118) moved P2 in {int(np.sum(moved == 2))} frames and P3 "
        f"in {int(np.sum(moved == 3))}; {int(np.sum(status != 0))} frames could not be corrected "
        "(junction parameter too close to an end, or missing data). The corrected curve is no "
        "longer PH: its length and energy are computed by quadrature.")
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
        + (" and the section-1 potentiometer lengths." if cal.config.get("section1_lengths") else "."))
    rep.figure(figs["learning"], "figures/learning_curves.png", "Learning curves (MSE per epoch)")
    sizing_report(rep, sizing, "`--hidden N`")
    rep.figure(figs["moves"], "figures/corrections.png", "Size of the corrections of P2 and P3")
    rep.heading("Using it")
    rep.code("phshape reconstruct TAKE --config C --calibration calibration.json --out DIR\n"
             "phshape compare-curves TAKE --config C --calibration calibration.json --out DIR")
    rep.provenance_file(out / "manifest.json")
    atomic_write_text(out / "report.md", rep.to_markdown())
    atomic_write_text(out / "report.html", rep.to_html())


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
    rep.paragraph(text + ".")
