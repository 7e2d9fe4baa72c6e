"""``phshape calibrate-fk``: the PH-FKM length-bias calibration as a file, and reading it for
``phshape fk --length-calibration`` (issue 16).

The model is :mod:`phshape.kinematics.length_bias`: at the tracked tip, the six-length
min-energy PH-IKM model's tube lengths differ from the measured ones by a smooth pose-dependent
bias ``e``; a ridge regression in quadratic features of the measured lengths and the tip
direction predicts it (penalty by 5-fold contiguous-block cross-validation on the calibration
takes), and the ``*-cal`` FK methods solve with ``L + e_hat``. The fit needs takes with a
tracked tip and the six potentiometer lengths.

``length_bias.json`` (strict JSON, :func:`phshape.io.models.write_length_calibration`) holds the
robot the calibration was made for (a run with another robot config is refused), the PH curve
options of its model (a run with others is refused), the takes (name, path, SHA-256, postures),
the cross-validation table of every penalty tried, the features' range and the model.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from phshape.errors import InputError, ModelFileError
from phshape.io.models import (
    LENGTH_CALIBRATION_SCHEMA,
    LENGTH_CALIBRATION_VERSION,
    read_length_calibration,
    write_length_calibration,
)
from phshape.io.outputs import atomic_write_text, file_sha256, write_json, write_table
from phshape.io.report import Report
from phshape.kinematics import as_robot
from phshape.kinematics.length_bias import LAMBDAS, LengthBias, fit_length_bias
from phshape.kinematics.ph_forward import length_model_error
from phshape.pipeline.common import (
    CurveOptions,
    Progress,
    Run,
    RunResult,
    load_config_for,
    load_take,
    make_manifest,
    no_progress,
    resolve_takes,
    take_names,
)

__all__ = ["FEATURE_NAMES", "MODEL_CURVE_OPTIONS", "FKCalibration", "calibrate_fk",
           "load_length_calibration", "robot_summary"]

#: Names of the model's ten features (:func:`phshape.kinematics.length_bias.length_bias_features`),
#: in order: each length minus its group's mean, the two means (mm), the tip direction's base
#: x and y components.
FEATURE_NAMES = ("L1-mean(L)", "L2-mean(L)", "L3-mean(L)", "l1-mean(l)", "l2-mean(l)",
                 "l3-mean(l)", "mean(L)", "mean(l)", "tip_tx", "tip_ty")
#: The PH curve options of the model error (``length_model_error`` builds the min-energy,
#: bending, chord quintic): the calibration holds only for FK runs with these.
MODEL_CURVE_OPTIONS = {"selection": "min-energy", "energy": "bending", "tangent_scale": "chord"}
LAMBDA_COLUMNS = ["ridge", "cv_mean_abs_mm", "chosen"]


def robot_summary(cfg) -> dict:
    """The ``[robot]`` geometry a calibration depends on (name, sections, lengths, tubes)."""
    r = cfg.robot
    return {"name": str(r.name), "sections": int(r.sections),
            "section_lengths_mm": [float(v) for v in r.section_lengths_mm],
            "tube_radius_mm": [float(v) for v in r.tube_radius_mm],
            "tube_angles_deg": [float(v) for v in r.tube_angles_deg]}


def _robot_differences(mine: dict, other: dict) -> list[str]:
    diffs = []
    for key in ("name", "sections"):
        if mine.get(key) != other.get(key):
            diffs.append(f"{key}: calibration {mine.get(key)!r}, run {other.get(key)!r}")
    for key in ("section_lengths_mm", "tube_radius_mm", "tube_angles_deg"):
        a, b = mine.get(key), other.get(key)
        try:
            same = len(a) == len(b) and np.allclose(a, b, rtol=1e-9, atol=1e-6)
        except (TypeError, ValueError):
            same = False
        if not same:
            diffs.append(f"{key}: calibration {a}, run {b}")
    return diffs


@dataclass(frozen=True)
class FKCalibration:
    """A PH-FKM length-bias calibration file's content.

    Attributes
    ----------
    bias : LengthBias
        The fitted model (applied by ``ph_fk(..., length_bias=bias)``).
    robot : dict
        :func:`robot_summary` of the calibration takes' config.
    takes : list of dict
        name, path, sha256, postures of each calibration take.
    lambda_search : list of dict
        ridge, cv_mean_abs_mm: the 5-fold cross-validation of every penalty tried.
    path : str
        Where it was read from ("" when built in memory).
    """

    bias: LengthBias
    robot: dict
    takes: list
    lambda_search: list
    path: str = ""

    def check_for(self, cfg, opts: CurveOptions) -> None:
        """``ModelFileError`` naming every difference if ``cfg``'s robot or the curve options
        are not the ones the calibration was made for."""
        diffs = _robot_differences(self.robot, robot_summary(cfg))
        run_opts = {"selection": opts.selection or "min-energy", "energy": opts.energy,
                    "tangent_scale": opts.tangent_scale}
        diffs += [f"--{k.replace('_', '-')}: calibration {v}, run {run_opts[k]}"
                  for k, v in MODEL_CURVE_OPTIONS.items() if run_opts[k] != v]
        if diffs:
            where = f"{self.path}: " if self.path else ""
            raise ModelFileError(f"{where}the length calibration was made for another "
                                 "configuration: " + "; ".join(diffs) + ". Run `phshape "
                                 "calibrate-fk` on takes of this robot.")

    @property
    def masses_g(self) -> list[float] | None:
        """The tip payloads of the calibration takes (``[take] mass_g``), or None when a take's
        is not recorded (a file written before they were, or a config without it)."""
        masses = [t.get("mass_g") for t in self.takes]
        if not masses or any(not isinstance(m, int | float) or isinstance(m, bool)
                             for m in masses):
            return None
        return [float(m) for m in masses]

    def mass_warning(self, mass_g) -> str | None:
        """One line when a take's payload ``mass_g`` lies outside the calibration takes' payloads.

        The bias is that of the arm's shapes, which a payload changes: fitted at 0 g and applied
        at 300 g on simulated takes, ``ph6-cal`` went from 2.2 to 2.5 mm (250 mm arm) and 2.8 to
        3.5 mm (550 mm arm) mean tip error. None when either payload is unknown.
        """
        masses = self.masses_g
        if masses is None or mass_g is None:
            return None
        lo, hi = min(masses), max(masses)
        if lo - 1e-9 <= float(mass_g) <= hi + 1e-9:
            return None
        span = f"{lo:g} g" if lo == hi else f"{lo:g}-{hi:g} g"
        where = f" {self.path}" if self.path else ""
        return (f"the length calibration{where} was fitted on takes with a {span} tip payload, "
                f"this take carries {float(mass_g):g} g ([take] mass_g): the bias of a loaded "
                "arm differs; calibrate on takes with this payload.")

    def to_dict(self) -> dict:
        b = self.bias
        return {
            "schema": LENGTH_CALIBRATION_SCHEMA, "version": LENGTH_CALIBRATION_VERSION,
            "robot": self.robot, "curve_options": dict(MODEL_CURVE_OPTIONS),
            "takes": self.takes, "lambda_search": self.lambda_search,
            "feature_range": {"features": list(FEATURE_NAMES),
                              "min": _unpad(b.lower, b.upper)[0].tolist(),
                              "max": _unpad(b.lower, b.upper)[1].tolist(),
                              "applied_lower": b.lower.tolist(),
                              "applied_upper": b.upper.tolist()},
            "model": b.to_dict(),
        }

    @classmethod
    def from_dict(cls, doc: dict, where: str = "") -> FKCalibration:
        """Strict inverse of :meth:`to_dict` (the envelope checked by the io reader)."""
        try:
            bias = LengthBias.from_dict(doc["model"])
        except InputError as exc:
            raise ModelFileError(f"{where}: model: {exc}") from exc
        if doc["curve_options"] != MODEL_CURVE_OPTIONS:
            raise ModelFileError(f"{where}: curve_options: expected {MODEL_CURVE_OPTIONS}, got "
                                 f"{doc['curve_options']}.")
        rng = doc["feature_range"]
        if (not isinstance(rng, dict) or set(rng) != {"features", "min", "max", "applied_lower",
                                                      "applied_upper"}
                or rng["features"] != list(FEATURE_NAMES)
                or not np.allclose(rng["applied_lower"], bias.lower)
                or not np.allclose(rng["applied_upper"], bias.upper)):
            raise ModelFileError(f"{where}: feature_range does not match the model's range.")
        robot = doc["robot"]
        if set(robot) != {"name", "sections", "section_lengths_mm", "tube_radius_mm",
                          "tube_angles_deg"}:
            raise ModelFileError(f"{where}: robot: expected name, sections, section_lengths_mm, "
                                 f"tube_radius_mm, tube_angles_deg; got {sorted(robot)}.")
        return cls(bias, robot, list(doc["takes"]), list(doc["lambda_search"]), where)


def _unpad(lower: np.ndarray, upper: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The features' observed min and max from the applied range (widened 10 % each side)."""
    span = (upper - lower) / 1.2
    lo = lower + 0.1 * span
    return lo, lo + span


def load_length_calibration(path, cfg=None, opts: CurveOptions | None = None) -> FKCalibration:
    """Read ``length_bias.json``; with ``cfg`` (and ``opts``) refuse another robot (or other
    curve options) than the calibration's (``ModelFileError`` naming the file)."""
    cal = FKCalibration.from_dict(read_length_calibration(path), str(Path(path)))
    if cfg is not None:
        cal.check_for(cfg, opts or CurveOptions())
    return cal


# ---------------------------------------------------------------------------------------------
# Fitting
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class _TakeRows:
    name: str
    total: np.ndarray
    section1: np.ndarray
    tangent: np.ndarray
    error: np.ndarray   # the six-length model error at the tracked tip (n, 6)


def _take_rows(path: Path, name: str, cfg) -> _TakeRows:
    take = load_take(path, cfg, name)
    p = take.poses
    if p.lengths_total is None or p.lengths_section1 is None:
        raise InputError(f"{path}: calibrate-fk needs the six potentiometer lengths (a [lengths] "
                         "table with `total` and `section1` columns in the config).")
    ok = (np.asarray(p.valid, bool) & np.all(np.isfinite(p.lengths_total), axis=1)
          & np.all(np.isfinite(p.lengths_section1), axis=1))
    idx = np.flatnonzero(ok)
    total, sec1 = p.lengths_total[idx], p.lengths_section1[idx]
    tangent = p.tip_tangent[idx]
    e = length_model_error(p.tip[idx], tangent, total, sec1, as_robot(cfg.robot))
    keep = np.all(np.isfinite(e), axis=1)
    return _TakeRows(name, total[keep], sec1[keep], tangent[keep], e[keep])


def _cat(rows: list[_TakeRows], key: str) -> np.ndarray:
    return np.concatenate([getattr(r, key) for r in rows])


def calibrate_fk(takes, config, out: Path, *, overwrite: bool = False,
                 progress: Progress = no_progress, run: Run | None = None) -> RunResult:
    """Fit the length bias on ``takes`` (tracked tip + six potentiometers); write ``out``:
    length_bias.json, lambda_search.csv, report.md/.html, manifest.json. ``run``: the
    command's run (its output folder and warnings; a new one by default)."""
    run = run if run is not None else Run("calibrate-fk")
    t0 = time.perf_counter()
    paths = resolve_takes(takes)
    names = take_names(paths)
    cfg0, parts, masses = None, [], []
    for i, (pth, nm) in enumerate(zip(paths, names)):
        cfg = load_config_for(config, pth)
        if cfg0 is None:
            cfg0 = cfg
        elif _robot_differences(robot_summary(cfg0), robot_summary(cfg)):
            raise InputError(f"{pth}: robot geometry differs from {paths[0]}'s; fit one length "
                             "calibration per robot.")
        parts.append(_take_rows(pth, nm, cfg))
        masses.append(None if cfg.take.mass_g is None else float(cfg.take.mass_g))
        progress("model error at the tracked tip", i + 1, len(paths))
    total, sec1, tangent, e = (_cat(parts, k) for k in ("total", "section1", "tangent", "error"))
    # the cross-validation of each penalty alone (same folds as the full search)
    search = [{"ridge": float(lam),
               "cv_mean_abs_mm": fit_length_bias(e, total, sec1, tangent,
                                                 lambdas=(lam,)).cv_error_mm}
              for lam in LAMBDAS]
    bias = fit_length_bias(e, total, sec1, tangent)
    for row in search:
        row["chosen"] = row["ridge"] == bias.ridge
    t_fit = time.perf_counter() - t0
    take_info = [{"name": r.name, "path": str(p), "sha256": file_sha256(p),
                  "postures": int(r.total.shape[0]), "mass_g": m}
                 for r, p, m in zip(parts, paths, masses)]
    cal = FKCalibration(bias, robot_summary(cfg0), take_info, search)
    before_after = []
    for r in parts:
        e_hat, inside = bias.predict(r.total, r.section1, r.tangent)
        before_after.append([r.name, r.total.shape[0], float(np.abs(r.error).mean()),
                             float(np.abs(r.error - e_hat).mean()), float(inside.mean())])
    out = Path(out)
    with run.folder(out, overwrite) as tmp:
        write_length_calibration(tmp / "length_bias.json", cal.to_dict())
        # what was written must read back as the same model
        back = load_length_calibration(tmp / "length_bias.json", cfg0)
        if not np.array_equal(back.bias.coef, bias.coef):  # pragma: no cover - a writer bug
            raise ModelFileError(f"{out}/length_bias.json does not read back as written.")
        write_table({k: [r[k] for r in search] for k in LAMBDA_COLUMNS},
                    csv=tmp / "lambda_search.csv")
        write_json(tmp / "manifest.json", make_manifest(
            "calibrate-fk", cfg0, paths, {"postures": bias.n_postures,
                                          "per_take": {t["name"]: t["postures"] for t in take_info}},
            {"fit": t_fit, "total": time.perf_counter() - t0},
            {"lambdas": list(LAMBDAS), "folds": 5, **MODEL_CURVE_OPTIONS},
            warnings=run.current_warnings()))
        _report(tmp, cal, before_after, run)
    head = (f"length calibration fitted on {bias.n_postures} postures: model error "
            f"{bias.raw_error_mm:.2f} mm -> {bias.cv_error_mm:.2f} mm held out (5-fold CV, ridge "
            f"{bias.ridge:g}); wrote {out / 'length_bias.json'}")
    return RunResult(out=out, headline=head)


CALIBRATION_RANGE_WARNING = (
    "**The correction holds only inside the calibration range.** A posture any of whose "
    "features lies outside the applied range below keeps its raw lengths (`bias_applied` is "
    "false in tips.parquet, and the `*-cal` method equals its uncalibrated one there); inside "
    "it, the quadratic model interpolates the calibration takes. Calibrate on takes that cover "
    "the workspace you will use: fitted on the 300-frame bundled trajectory and applied to the "
    "668-posture workspace, the PH-FKM tip error is 12 mm (against 1.5 mm the other way round; "
    "phshape/kinematics/length_bias.py).")


def _report(out: Path, cal: FKCalibration, before_after: list, run: Run) -> None:
    b = cal.bias
    rep = Report("phshape calibrate-fk: PH-FKM length-bias calibration")
    rep.paragraph(
        f"**Fitted on {b.n_postures} postures of {len(cal.takes)} take(s); mean |e| "
        f"{b.raw_error_mm:.3f} mm before, {b.cv_error_mm:.3f} mm held out after (ridge "
        f"{b.ridge:g}).** `e` is the six-length min-energy PH-IKM model's tube lengths at the "
        "tracked tip (junction at the measured fraction mean(l)/mean(L), as `ph6`) minus the "
        "measured L1..L3, l1..l3. A ridge regression on all monomials of degree <= 2 of ten "
        "standardised features (below) predicts it; `phshape fk --methods ph6-cal,... "
        "--length-calibration length_bias.json` solves with the measured lengths plus the "
        "prediction.")
    rep.paragraph(CALIBRATION_RANGE_WARNING)
    rep.heading("Ridge penalty: 5-fold cross-validation")
    rep.paragraph("Folds are five contiguous blocks of the calibration postures (neighbouring "
                  "frames do not validate each other); the penalty with the smallest held-out "
                  "mean |e - e_hat| is kept (lambda_search.csv).")
    rep.table(["ridge", "held-out mean abs (mm)", "chosen"],
              [[f"{r['ridge']:g}", r["cv_mean_abs_mm"], "yes" if r["chosen"] else ""]
               for r in cal.lambda_search], digits=[6, 4, 0])
    rep.heading("Model error on the calibration takes")
    rep.paragraph("In sample (the model was fitted on these postures; the held-out figure "
                  "above is the honest one).")
    rep.table(["take", "postures", "mean abs e before (mm)", "after (mm)", "inside the range"],
              before_after, digits=[0, 0, 4, 4, 3])
    rep.heading("Calibration range")
    lo, hi = _unpad(b.lower, b.upper)
    rep.paragraph("Observed range of each feature on the calibration takes and the range where "
                  "the correction is applied (widened by 10 % of the span on both sides).")
    rep.table(["feature", "min", "max", "applied from", "applied to"],
              [[f, lo[k], hi[k], b.lower[k], b.upper[k]] for k, f in enumerate(FEATURE_NAMES)],
              digits=[0, 4, 4, 4, 4])
    rep.heading("Takes")
    rep.paragraph("`fk` warns when a take's tip payload (`[take] mass_g`) lies outside these "
                  "takes' payloads: a payload changes the shapes and so the bias.")
    rep.table(["take", "postures", "payload (g)", "sha256"],
              [[t["name"], t["postures"], "unknown" if t.get("mass_g") is None
                else f"{t['mass_g']:g}", t["sha256"][:16]] for t in cal.takes],
              digits=[0, 0, 0, 0])
    rep.provenance_file(out / "manifest.json")
    rep.warnings(run.report_notes())
    atomic_write_text(out / "report.md", rep.to_markdown())
    atomic_write_text(out / "report.html", rep.to_html())
