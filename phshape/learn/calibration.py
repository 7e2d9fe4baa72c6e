"""Junction-point calibration of the quintic PH shape (thesis section 3.8): the serialisable
:class:`Calibration` and its training, :func:`fit_calibration`.

The minimum-energy quintic PH curve misses the tracked junction of the two sections by a few
millimetres (thesis Table 3.5). The calibration moves a free control point so that the curve
passes through the junction (:func:`phshape.learn.correction.junction_correction`, thesis eqs.
3.114-3.118), or moves both free points to fit every tracked level
(:func:`phshape.learn.least_squares.least_squares_correction`), and learns the correction with
small networks (:mod:`phshape.learn.nn`) so it can be applied where nothing but the tip pose is
known. A corrected curve is a :class:`phshape.curves.CalibratedQuinticCurve` (family
``quintic-ph-cal``, no longer PH).

Learned mappings (inputs and targets in :mod:`phshape.learn.features`):

* ``nn1``/``nn2``, the thesis's networks (3.8.2, Fig. 3.31): ``[P_c, h] -> P_c'`` for
  ``h <= 0.5`` / ``h > 0.5``; they need the tracked junction's ``h`` at run time.
* ``runtime``: ``[tip, unit tip tangent (, section-1 lengths)] -> [h, p_mid - r(h)]``, the
  junction's parameter and miss vector, both smooth in the tip pose; applied by feeding the
  predicted junction to the thesis rule itself. The corrected P2/P3 are *not* learned directly
  because the rule switches between P2 and P3 at ``h = 0.5``, exactly where the junctions are,
  which makes those targets discontinuous.
* ``runtime_least_squares``: the same inputs ``-> [P2' - P2, P3' - P3]`` for the least-squares
  correction (continuous, so its offsets are learned directly).

Several tracked junctions (an arm of N sections; ``config["junction_levels"]``): the thesis
rule is applied per junction (:func:`phshape.learn.correction.junctions_correction`: each
junction determines the free point of its larger Bernstein weight, two junctions on either side
of ``h = 0.5`` are solved together), NN1/NN2 take ``[P_c, h_1 .. h_J]``, ``runtime`` predicts
``[h_j, miss_j]`` for every junction, and ``runtime_least_squares`` is unchanged. With one
junction everything is the thesis method as before (same numbers, same file).

The hidden size of every network is either fixed (``hidden=(10,)`` is the thesis's) or chosen
by validation error among candidates (:mod:`phshape.learn.sizing`).

No file IO: :meth:`Calibration.to_dict` / :meth:`Calibration.from_dict`; files are
:mod:`phshape.io.models`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from phshape.curves import CalibratedQuinticCurve
from phshape.errors import InputError, ModelFileError
from phshape.geometry.bezier import bezier_evaluate
from phshape.learn.correction import (
    MIN_BERNSTEIN_WEIGHT,
    STATUS_ILL_POSED,
    STATUS_MISSING,
    STATUS_OK,
    STATUS_SHARED,
    STATUS_SMALL_WEIGHT,
    JunctionsCorrection,
    as_control_points,
    as_frame_array,
    closest_parameters,
    junction_correction,
    junctions_correction,
    plan_junctions,
)
from phshape.learn.features import (
    junction_targets,
    junctions_features,
    runtime_features,
    runtime_targets,
    thesis_features,
)
from phshape.learn.least_squares import LeastSquaresCorrection, least_squares_correction
from phshape.learn.mlp import MLP, expect_keys
from phshape.learn.sizing import CALIBRATION_CANDIDATES, OnStep, StepTally, fit_sized, planned_fits

__all__ = [
    "CALIBRATION_SCHEMA",
    "CALIBRATION_VERSION",
    "METHODS",
    "MODES",
    "Calibration",
    "CalibrationData",
    "CalibrationFit",
    "CalibrationOptions",
    "config_summary",
    "fit_calibration",
    "junctions_of",
    "n_length_inputs",
]

CALIBRATION_SCHEMA = "phshape.calibration"
CALIBRATION_VERSION = 1


def config_summary(robot_name: str, section_lengths_mm, level_names, *,
                   junction_level: str | None = "junction",
                   section1_lengths: bool = False, junction_levels=None,
                   length_inputs=None) -> dict:
    """What a calibration depends on in a run's config, as stored in ``calibration.json``.

    Parameters
    ----------
    robot_name : str
        ``[robot] name``.
    section_lengths_mm : sequence of float
        ``[robot] section_lengths_mm``.
    level_names : sequence of str
        Names of the tracked levels, base to tip.
    junction_level : str or None
        Name of the level used as the junction (``Config.junction_level``).
    section1_lengths : bool
        Whether the run-time model takes the section-1 potentiometer lengths as inputs.
    junction_levels : sequence of (int, str), optional
        Every tracked junction as ``(section, level name)`` (``Config.junction_levels``). Stored
        as ``"junction_levels"`` only when it is not the two-section default
        ``[(1, junction_level)]``, so that a CBHA calibration file is the same as before.
    length_inputs : sequence of str, optional
        With ``section1_lengths``: the names of the length columns the run-time model takes
        when they are not the CBHA's three section-1 lengths (an arm of N sections: the
        ``L{k}_{a}`` of the sections before the last). Stored as ``"length_inputs"``.

    Returns
    -------
    dict
    """
    out = {
        "robot": str(robot_name),
        "section_lengths_mm": [float(x) for x in section_lengths_mm],
        "levels": [str(x) for x in level_names],
        "junction_level": None if junction_level is None else str(junction_level),
        "section1_lengths": bool(section1_lengths),
    }
    if junction_levels is not None:
        jl = [[int(k), str(name)] for k, name in junction_levels]
        if jl != _default_junctions(out["junction_level"]):
            out["junction_levels"] = jl
    if length_inputs is not None and out["section1_lengths"]:
        out["length_inputs"] = [str(x) for x in length_inputs]
    return out


def n_length_inputs(config: dict) -> int:
    """Number of length inputs of the run-time models of a :func:`config_summary` (0, 3, ...)."""
    if not config.get("section1_lengths"):
        return 0
    return len(config["length_inputs"]) if "length_inputs" in config else 3


def _default_junctions(junction_level: str | None) -> list:
    return [] if junction_level is None else [[1, junction_level]]


def junctions_of(config: dict) -> tuple[tuple[int, str], ...]:
    """The tracked junctions ``((section, level name), ...)`` of a :func:`config_summary`."""
    jl = config.get("junction_levels", _default_junctions(config.get("junction_level")))
    return tuple((int(k), str(name)) for k, name in jl)


_CONFIG_KEYS = ("robot", "section_lengths_mm", "levels", "junction_level", "section1_lengths")
_CONFIG_OPTIONAL = ("junction_levels", "length_inputs")
_NETWORKS = ("nn1", "nn2", "runtime", "runtime_least_squares")
METHODS = ("thesis", "least-squares")
MODES = ("runtime", "thesis", "least-squares")

def _check_junction_levels(d: dict, where: str) -> list | None:
    if "junction_levels" not in d:
        return None
    jl = d["junction_levels"]
    ok = isinstance(jl, list) and all(
        isinstance(e, list) and len(e) == 2 and isinstance(e[0], int)
        and not isinstance(e[0], bool) and e[0] >= 1 and isinstance(e[1], str) for e in jl)
    if not ok:
        raise ModelFileError(f"{where}.junction_levels: expected a list of [section, level name] "
                             f"pairs, got {jl!r:.100}.")
    sections = [e[0] for e in jl]
    if sections != sorted(set(sections)):
        raise ModelFileError(f"{where}.junction_levels: sections must be distinct and sorted, "
                             f"got {sections}.")
    missing = [e[1] for e in jl if e[1] not in d["levels"]]
    if missing:
        raise ModelFileError(f"{where}.junction_levels: {missing[0]!r} is not one of the levels "
                             f"{d['levels']}.")
    names = dict((k, nm) for k, nm in jl)
    expected = names.get(1, jl[0][1] if jl else None)
    if d["junction_level"] != expected:
        raise ModelFileError(f"{where}.junction_level: expected {expected!r} (the section-1 "
                             f"junction, else the first), got {d['junction_level']!r}.")
    return jl


def _check_config_dict(d: Any, where: str) -> dict:
    expect_keys(d, required=set(_CONFIG_KEYS), optional=set(_CONFIG_OPTIONAL), where=where)
    if not isinstance(d["robot"], str):
        raise ModelFileError(f"{where}.robot: expected a string, got {d['robot']!r}.")
    lengths = d["section_lengths_mm"]
    if (not isinstance(lengths, list) or not lengths
            or not all(isinstance(x, (int, float)) and not isinstance(x, bool)
                       and math.isfinite(x) and x > 0 for x in lengths)):
        raise ModelFileError(
            f"{where}.section_lengths_mm: expected a list of positive numbers, got {lengths!r}."
        )
    levels = d["levels"]
    if not isinstance(levels, list) or not all(isinstance(x, str) for x in levels):
        raise ModelFileError(f"{where}.levels: expected a list of names, got {levels!r}.")
    if d["junction_level"] is not None and not isinstance(d["junction_level"], str):
        raise ModelFileError(
            f"{where}.junction_level: expected a name or null, got {d['junction_level']!r}."
        )
    if not isinstance(d["section1_lengths"], bool):
        raise ModelFileError(
            f"{where}.section1_lengths: expected true or false, got {d['section1_lengths']!r}."
        )
    jl = _check_junction_levels(d, where)
    li = d.get("length_inputs")
    if li is not None and (not isinstance(li, list) or not li
                           or not all(isinstance(x, str) for x in li) or not d["section1_lengths"]):
        raise ModelFileError(f"{where}.length_inputs: expected a non-empty list of column names "
                             f"(with section1_lengths true), got {li!r:.100}.")
    return config_summary(d["robot"], lengths, levels, junction_level=d["junction_level"],
                          section1_lengths=d["section1_lengths"], junction_levels=jl,
                          length_inputs=li)


@dataclass(frozen=True, eq=False)
class Calibration:
    """A trained junction calibration: networks, provenance and the config it expects.

    Attributes
    ----------
    method : {"thesis", "least-squares"}
        The correction the default run-time model learned: the thesis's one-point junction
        correction, or the least-squares fit of P2, P3 to every tracked level.
    config : dict
        From :func:`config_summary`; checked by :meth:`check_compatible`.
    nn1, nn2 : MLP or None
        The thesis's networks ``[P_c, h] -> P_c'`` for ``h <= 0.5`` (c = 2) and ``h > 0.5``
        (c = 3); they need the tracked junction's ``h`` at run time.
    runtime : MLP or None
        ``runtime_features -> junction_targets`` (``[h, miss]``) for the thesis correction,
        applied through :func:`junction_correction`.
    runtime_least_squares : MLP or None
        ``runtime_features -> runtime_targets`` (``[P2' - P2, P3' - P3]``) for the
        least-squares correction.
    training_takes : tuple of dict
        ``{"name": str, "sha256": str}`` per training take, with ``"mass_g"`` (its `[take]
        mass_g`) when the config states it.
    mse : dict
        Per network, ``{"train": float, "val": float, "test": float}`` (None if a set was empty).
    info : dict
        Free-form JSON-compatible details (stop reasons, sample counts, ...).
    min_weight : float
        The :func:`junction_correction` threshold used in training and in ``"runtime"`` mode.
    version : int
        File format version (:data:`CALIBRATION_VERSION`).
    """

    method: str
    config: dict
    nn1: MLP | None = None
    nn2: MLP | None = None
    runtime: MLP | None = None
    runtime_least_squares: MLP | None = None
    training_takes: tuple = ()
    mse: dict = field(default_factory=dict)
    info: dict = field(default_factory=dict)
    min_weight: float = MIN_BERNSTEIN_WEIGHT
    version: int = CALIBRATION_VERSION

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise InputError(f"`method` must be one of {list(METHODS)}, got {self.method!r}.")
        object.__setattr__(self, "config", _check_config_dict(self.config, "config"))
        object.__setattr__(self, "training_takes", tuple(dict(t) for t in self.training_takes))
        mw = self.min_weight
        if isinstance(mw, bool) or not isinstance(mw, (int, float)) or not 0.0 < mw < 1.0:
            raise InputError(f"`min_weight` must be a number in (0, 1), got {mw!r}.")
        self._check_networks()

    @property
    def junctions(self) -> tuple[tuple[int, str], ...]:
        """The tracked junctions ``((section, level name), ...)`` it was trained for."""
        return junctions_of(self.config)

    @property
    def n_junctions(self) -> int:
        """Number of tracked junctions (at least 1 for the networks' shapes)."""
        return max(len(self.junctions), 1)

    def _check_networks(self) -> None:
        exc = InputError
        n_rt = 6 + n_length_inputs(self.config)
        nj = self.n_junctions
        expected = {"nn1": (3 + nj, 3), "nn2": (3 + nj, 3), "runtime": (n_rt, 4 * nj),
                    "runtime_least_squares": (n_rt, 6)}
        for name in _NETWORKS:
            net = getattr(self, name)
            if net is None:
                continue
            if not isinstance(net, MLP):
                raise exc(f"`{name}` must be an MLP, got {type(net).__name__}.")
            shape = (net.n_inputs, net.n_outputs)
            if shape != expected[name]:
                raise exc(
                    f"network `{name}` maps {shape[0]} inputs to {shape[1]} outputs, "
                    f"expected {expected[name][0]} -> {expected[name][1]}"
                    + (" (section1_lengths is on)" if name.startswith("runtime") and n_rt > 6
                       else "") + "."
                )
        if self.method == "least-squares" and self.runtime_least_squares is None:
            raise exc("method 'least-squares' needs the `runtime_least_squares` network.")

    @property
    def default_mode(self) -> str:
        """Mode used by :meth:`apply` by default: the run-time model of ``method``."""
        return "least-squares" if self.method == "least-squares" else "runtime"

    # -- compatibility -----------------------------------------------------------------------
    def check_compatible(self, config_summary: dict) -> None:
        """Raise ModelFileError, naming every difference, if a run's config does not match.

        Parameters
        ----------
        config_summary : dict
            From :func:`config_summary` for the run.
        """
        other = _check_config_dict(config_summary, "run config")
        diffs = []
        mine = self.config
        if mine["robot"] != other["robot"]:
            diffs.append(f"robot: calibration {mine['robot']!r}, run {other['robot']!r}")
        a, b = mine["section_lengths_mm"], other["section_lengths_mm"]
        if len(a) != len(b) or not np.allclose(a, b, rtol=1e-9, atol=1e-6):
            diffs.append(f"section_lengths_mm: calibration {a}, run {b}")
        if mine["levels"] != other["levels"]:
            diffs.append(f"levels: calibration {mine['levels']}, run {other['levels']}")
        if mine["junction_level"] != other["junction_level"]:
            diffs.append(
                f"junction_level: calibration {mine['junction_level']!r}, "
                f"run {other['junction_level']!r}"
            )
        if junctions_of(mine) != junctions_of(other):
            show = lambda c: [f"{nm} (section {k})" for k, nm in junctions_of(c)]  # noqa: E731
            diffs.append(f"junctions: calibration {show(mine)}, run {show(other)}")
        if (mine["section1_lengths"] and other["section1_lengths"]
                and mine.get("length_inputs") != other.get("length_inputs")):
            diffs.append(f"length_inputs: calibration {mine.get('length_inputs', 'section 1')}, "
                         f"run {other.get('length_inputs', 'section 1')}")
        if mine["section1_lengths"] != other["section1_lengths"]:
            diffs.append(
                "section1_lengths: the calibration "
                + ("uses" if mine["section1_lengths"] else "does not use")
                + " the section-1 lengths, the run "
                + ("has them" if other["section1_lengths"] else "does not")
            )
        if diffs:
            raise ModelFileError(
                "the calibration was trained for a different configuration: " + "; ".join(diffs)
                + ". Retrain it with `phshape calibrate` for this config."
            )

    # -- applying ----------------------------------------------------------------------------

    def apply(self, control_points, tip=None, tip_tangent=None, section1_lengths=None, *,
              mode: str | None = None, h=None) -> np.ndarray:
        """Corrected control points.

        Parameters
        ----------
        control_points : array_like, shape (n_frames, 6, 3)
            Uncorrected quintic PH control points (base frame).
        tip, tip_tangent : array_like, shape (n_frames, 3)
            Tip pose (base frame); needed by the run-time modes.
        section1_lengths : array_like, shape (n_frames, 3) or (n_frames, n_lengths), optional
            Needed if the calibration was trained with them (the columns of ``length_inputs``
            with several sections).
        mode : {"runtime", "thesis", "least-squares"}, optional
            ``"runtime"``: the run-time model of the thesis correction; ``"least-squares"``: that
            of the least-squares correction; ``"thesis"``: NN1/NN2 from the moved point and the
            junction parameter ``h`` (needs the tracked junction). Default
            :attr:`default_mode`.
        h : array_like, shape (n_frames,) or (n_frames, n_junctions), optional
            Junction parameter(s) for ``mode="thesis"``, one column per tracked junction in the
            order of :attr:`junctions`.

        Returns
        -------
        ndarray, shape (n_frames, 6, 3)
            P0, P1, P4, P5 unchanged; P2, P3 NaN for frames whose inputs are missing (NaN ``h``
            in thesis mode, NaN tip pose in the run-time modes). In ``"runtime"`` mode a frame
            whose predicted junction has ``b_c(h) < min_weight`` keeps its uncorrected points;
            with several junctions, the thesis rule is applied to every predicted junction
            (:func:`phshape.learn.correction.junctions_correction`) and a frame keeps its
            uncorrected points if none of them can be fitted.
        """
        mode = self.default_mode if mode is None else mode
        if mode not in MODES:
            raise InputError(f"`mode` must be one of {list(MODES)}, got {mode!r}.")
        cp = as_control_points(control_points)
        if mode == "thesis":
            return self._apply_thesis(cp, h)
        net = self.runtime if mode == "runtime" else self.runtime_least_squares
        if net is None:
            raise InputError(f"this calibration has no run-time model for mode {mode!r}.")
        if tip is None or tip_tangent is None:
            raise InputError(f"mode {mode!r} needs `tip` and `tip_tangent`.")
        if self.config["section1_lengths"] and section1_lengths is None:
            raise InputError(
                "this calibration was trained with the section-1 lengths: pass `section1_lengths`."
            )
        if not self.config["section1_lengths"]:
            section1_lengths = None
        x = runtime_features(tip, tip_tangent, section1_lengths,
                             n_lengths=n_length_inputs(self.config))
        n = cp.shape[0]
        if x.shape[0] != n:
            raise InputError(f"`tip` must have shape ({n}, 3), got ({x.shape[0]}, 3).")
        y = net.predict(x)
        if mode == "least-squares":
            out = cp.copy()
            out[:, 2:4] = cp[:, 2:4] + y.reshape(n, 2, 3)
            return out
        return self._apply_predicted_junction(cp, y)

    def _apply_thesis(self, cp: np.ndarray, h) -> np.ndarray:
        """NN1/NN2 from the moved point and the tracked junction's ``h`` (thesis 3.8.2)."""
        if self.nn1 is None or self.nn2 is None:
            raise InputError("this calibration has no thesis networks (nn1, nn2).")
        if h is None:
            raise InputError("mode 'thesis' needs `h`, the junction parameter of each frame.")
        if self.n_junctions > 1:
            return self._apply_thesis_junctions(cp, h)
        h = as_frame_array(h, "h", cp.shape[0], ())
        out = cp.copy()
        out[:, 2:4] = np.nan
        feats = thesis_features(cp, h)
        for c, net in ((2, self.nn1), (3, self.nn2)):
            fs = feats[c]
            out[fs.frames, c] = net.predict(fs.inputs)
            other = 5 - c  # the point that is not moved keeps its value
            out[fs.frames, other] = cp[fs.frames, other]
        return out

    def _apply_thesis_junctions(self, cp: np.ndarray, h) -> np.ndarray:
        """NN1/NN2 with several junctions: inputs ``[P_c, h_1 .. h_J]``, points from the plan."""
        nj = self.n_junctions
        h = as_frame_array(h, "h", cp.shape[0], (nj,))
        finite = np.isfinite(h)
        plan = plan_junctions(np.where(finite, np.clip(h, 0.0, 1.0), np.nan),
                              min_weight=self.min_weight)
        out = cp.copy()
        feats = junctions_features(cp, h, plan.moved)
        for c, net in ((2, self.nn1), (3, self.nn2)):
            fs = feats[c]
            out[fs.frames, c] = net.predict(fs.inputs)
        # a junction not tracked: no input for the networks (as NaN h with one junction)
        out[~np.all(finite, axis=1), 2:4] = np.nan
        return out

    def _apply_predicted_junction(self, cp: np.ndarray, y: np.ndarray) -> np.ndarray:
        """The thesis rule through the run-time model's junction ``[h, miss]``."""
        if self.n_junctions > 1:
            return self._apply_predicted_junctions(cp, y)
        h_pred = np.clip(y[:, 0], 0.0, 1.0)
        p_mid = bezier_evaluate(cp, np.nan_to_num(h_pred, nan=0.5)[:, None])[:, 0] + y[:, 1:]
        corrected, _, status = junction_correction(
            cp, h_pred, p_mid, min_weight=self.min_weight, return_status=True)
        # A predicted junction too close to an end cannot be reached by a bounded move: keep
        # the uncorrected curve there (missing inputs stay NaN).
        small = status == STATUS_SMALL_WEIGHT
        corrected[small] = cp[small]
        corrected[status == STATUS_MISSING, 2:4] = np.nan
        return corrected

    def _apply_predicted_junctions(self, cp: np.ndarray, y: np.ndarray) -> np.ndarray:
        """The thesis rule per junction through the run-time model's ``[h_j, miss_j]`` blocks."""
        n, nj = cp.shape[0], self.n_junctions
        y = y.reshape(n, nj, 4)
        h_pred = np.clip(y[..., 0], 0.0, 1.0)
        p = bezier_evaluate(cp, np.nan_to_num(h_pred, nan=0.5)) + y[..., 1:]
        res = junctions_correction(cp, h_pred, p, min_weight=self.min_weight)
        corrected = res.control_points
        missing = ~np.all(np.isfinite(y), axis=(1, 2))
        # no predicted junction can be fitted: keep the uncorrected curve (missing inputs NaN)
        keep = (res.status != STATUS_OK) & ~missing
        corrected[keep] = cp[keep]
        corrected[missing, 2:4] = np.nan
        return corrected

    def apply_curve(self, curve, tip=None, tip_tangent=None, section1_lengths=None, *,
                    mode: str | None = None, h=None) -> CalibratedQuinticCurve:
        """The corrected curve of a ``quintic-ph`` curve (family ``quintic-ph-cal``).

        Same arguments as :meth:`apply`, with ``curve`` a quintic curve (``control_points``,
        ``status``). Frames the calibration cannot correct keep their uncorrected control points
        with status ``"calibration-failed"``; frames whose input curve is not ``"ok"`` keep its
        status.
        """
        cp = np.asarray(curve.control_points)
        new = self.apply(cp, tip, tip_tangent, section1_lengths, mode=mode, h=h)
        ok = np.asarray(curve.status) == "ok"
        status = np.where(ok & np.all(np.isfinite(new), axis=(1, 2)), "ok",
                          np.where(ok, "calibration-failed", np.asarray(curve.status)))
        return CalibratedQuinticCurve(np.where(np.isfinite(new), new, cp), status=status)

    # -- JSON --------------------------------------------------------------------------------
    def to_dict(self) -> dict:
        """JSON-compatible dict (schema ``phshape.calibration``)."""
        return {
            "schema": CALIBRATION_SCHEMA,
            "version": self.version,
            "method": self.method,
            "config": self.config,
            "networks": {name: (None if getattr(self, name) is None
                                else getattr(self, name).to_dict()) for name in _NETWORKS},
            "training_takes": [dict(t) for t in self.training_takes],
            "mse": self.mse,
            "info": self.info,
            "min_weight": self.min_weight,
        }

    @classmethod
    def from_dict(cls, d: Any, *, where: str = "calibration") -> Calibration:
        """Validate and build (raises ModelFileError naming the offending entry)."""
        expect_keys(d, required={"schema", "version", "method", "config", "networks",
                                  "training_takes", "mse", "info", "min_weight"},
                     optional=set(), where=where)
        if d["schema"] != CALIBRATION_SCHEMA:
            raise ModelFileError(
                f"{where}: not a phshape calibration (schema {d['schema']!r}, expected "
                f"{CALIBRATION_SCHEMA!r})."
            )
        if d["version"] != CALIBRATION_VERSION or isinstance(d["version"], bool):
            raise ModelFileError(
                f"{where}: unsupported calibration version {d['version']!r} (this phshape reads "
                f"version {CALIBRATION_VERSION})."
            )
        if d["method"] not in METHODS:
            raise ModelFileError(
                f"{where}.method: expected one of {list(METHODS)}, got {d['method']!r}."
            )
        config = _check_config_dict(d["config"], f"{where}.config")
        nets_d = d["networks"]
        expect_keys(nets_d, required=set(_NETWORKS), optional=set(), where=f"{where}.networks")
        nets = {name: (None if nets_d[name] is None
                       else MLP.from_dict(nets_d[name], where=f"{where}.networks.{name}"))
                for name in _NETWORKS}
        takes = d["training_takes"]
        if not isinstance(takes, list):
            raise ModelFileError(f"{where}.training_takes: expected a list, got {takes!r:.60}.")
        for i, t in enumerate(takes):
            expect_keys(t, required={"name", "sha256"}, optional={"mass_g"},
                         where=f"{where}.training_takes[{i}]")
            if "mass_g" in t and (isinstance(t["mass_g"], bool)
                                  or not isinstance(t["mass_g"], int | float)
                                  or not np.isfinite(t["mass_g"]) or t["mass_g"] < 0):
                raise ModelFileError(f"{where}.training_takes[{i}].mass_g: expected a payload "
                                     f">= 0 g, got {t['mass_g']!r:.40}.")
            if (not isinstance(t["name"], str) or not isinstance(t["sha256"], str)
                    or len(t["sha256"]) != 64
                    or any(ch not in "0123456789abcdef" for ch in t["sha256"])):
                raise ModelFileError(
                    f"{where}.training_takes[{i}]: expected a name and a 64-digit hex sha256, "
                    f"got {t!r:.100}."
                )
        mse = d["mse"]
        if not isinstance(mse, dict):
            raise ModelFileError(f"{where}.mse: expected an object, got {mse!r:.60}.")
        for name, sets in mse.items():
            lw = f"{where}.mse.{name}"
            expect_keys(sets, required={"train", "val", "test"}, optional=set(), where=lw)
            for k, v in sets.items():
                if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float))
                                      or not math.isfinite(v) or v < 0):
                    raise ModelFileError(f"{lw}.{k}: expected a non-negative number or null, got {v!r}.")
        if not isinstance(d["info"], dict):
            raise ModelFileError(f"{where}.info: expected an object, got {d['info']!r:.60}.")
        try:
            return cls(method=d["method"], config=config, training_takes=tuple(takes), mse=mse,
                       info=d["info"], min_weight=d["min_weight"], **nets)
        except InputError as exc:
            raise ModelFileError(f"{where}: {exc}") from exc


# --------------------------------------------------------------------------------------------
# Training (what `phshape calibrate` calls)
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class CalibrationData:
    """The training frames of a calibration (base frame, mm).

    Attributes
    ----------
    control_points : array_like, shape (n_frames, 6, 3)
        Uncorrected quintic PH control points.
    tip, tip_tangent : array_like, shape (n_frames, 3)
    p_mid : array_like, shape (n_frames, 3) or (n_frames, n_junctions, 3)
        Tracked junction(s) (NaN where not tracked), in the order of the config's junctions.
    h : array_like, shape (n_frames,) or (n_frames, n_junctions), optional
        Junction parameters; default the closest point of the uncorrected curve (thesis 3.8.1).
    level_points : array_like, shape (n_frames, n_levels, 3), optional
        Every tracked level, for the least-squares correction (required for the method
        ``"least-squares"``; fitted as well whenever given).
    section1_lengths : array_like, shape (n_frames, 3) or (n_frames, n_lengths), optional
        Required iff the config's ``section1_lengths`` (the ``length_inputs`` columns if set).
    """

    control_points: Any
    tip: Any
    tip_tangent: Any
    p_mid: Any
    h: Any = None
    level_points: Any = None
    section1_lengths: Any = None


@dataclass(frozen=True)
class CalibrationOptions:
    """How :func:`fit_calibration` corrects and trains.

    Attributes
    ----------
    method : {"thesis", "least-squares"}
        The correction the default run-time model learns.
    hidden : tuple of int or None
        Hidden sizes of every network; ``(10,)`` is the thesis's; None chooses each network's
        size among ``candidates`` by validation error (:func:`phshape.learn.sizing.fit_sized`).
    candidates : tuple of tuple of int
    seed, fractions, n_init
        Passed to :func:`phshape.learn.nn.fit` for every network (the same seed, so the same
        split for the run-time models).
    max_epochs : int
        LM epoch limit per network.
    min_weight : float
        :func:`~phshape.learn.correction.junction_correction` threshold.
    ls_iterations, ls_regularization : int, float
        ``iterations`` and ``regularization`` of the least-squares correction.
    min_samples : int
        A network with fewer usable samples is not fitted (None), and ``info`` says so.
    """

    method: str = "thesis"
    hidden: tuple | None = (10,)
    candidates: tuple = CALIBRATION_CANDIDATES
    seed: int = 0
    fractions: tuple = (0.70, 0.15, 0.15)
    n_init: int = 1
    max_epochs: int = 1000
    min_weight: float = MIN_BERNSTEIN_WEIGHT
    ls_iterations: int = 30
    ls_regularization: float = 1e-3
    min_samples: int = 10

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise InputError(f"`method` must be one of {list(METHODS)}, got {self.method!r}.")
        if self.hidden is not None:
            object.__setattr__(self, "hidden", tuple(int(x) for x in np.atleast_1d(self.hidden)))


@dataclass(frozen=True, eq=False)
class CalibrationFit:
    """What :func:`fit_calibration` returns.

    Attributes
    ----------
    calibration : Calibration
    fits : dict of str to FitResult
        Per fitted network (learning curves for the report).
    junction : tuple
        ``(corrected, moved_index, status)`` of the thesis rule on the training frames (with
        several junctions ``moved_index`` is the first junction's point; see ``junctions``).
    junctions : JunctionsCorrection
        The thesis rule per junction on the training frames (which junction moved which point).
    least_squares : LeastSquaresCorrection or None
    size_searches : dict of str to SizeSearch
        Per network whose size was chosen by validation (empty when ``hidden`` was fixed).
    samples : dict of str to (X, Y)
        The usable training samples of every fitted network (for learning curves).
    """

    calibration: Calibration
    fits: dict
    junction: tuple
    least_squares: LeastSquaresCorrection | None
    size_searches: dict
    samples: dict
    junctions: JunctionsCorrection | None = None


class _NetworkFitter:
    """Fits the calibration's networks with one set of options, recording what it did."""

    def __init__(self, opts: CalibrationOptions, info: dict) -> None:
        self.opts = opts
        self.info = info
        self.fits: dict = {}
        self.searches: dict = {}
        self.samples: dict = {}

    def planned(self, x: np.ndarray, y: np.ndarray) -> int:
        """Networks :meth:`__call__` will train for these samples (before any size growth)."""
        o = self.opts
        n_ok = int(np.sum(np.all(np.isfinite(x), axis=1) & np.all(np.isfinite(y), axis=1)))
        if n_ok < o.min_samples:
            return 0
        return planned_fits(n_ok, x.shape[1], y.shape[1], o.hidden, candidates=o.candidates,
                            seed=o.seed, fractions=o.fractions)

    def __call__(self, name: str, x: np.ndarray, y: np.ndarray,
                 on_step: OnStep | None = None) -> MLP | None:
        o = self.opts
        ok = np.all(np.isfinite(x), axis=1) & np.all(np.isfinite(y), axis=1)
        if ok.sum() < o.min_samples:
            self.info["skipped"][name] = f"{int(ok.sum())} usable samples (< {o.min_samples})"
            return None
        res, search = fit_sized(x[ok], y[ok], o.hidden, candidates=o.candidates, seed=o.seed,
                                fractions=o.fractions, n_init=o.n_init, max_epochs=o.max_epochs,
                                metadata={"network": name}, on_step=on_step)
        self.fits[name] = res
        self.samples[name] = (x[ok], y[ok])
        if search is not None:
            self.searches[name] = search
        return res.model


def _base_info(n: int, status: np.ndarray, opts: CalibrationOptions) -> dict:
    return {
        "n_frames": int(n),
        "junction_status_counts": {str(k): int(np.sum(status == k))
                                   for k in (STATUS_OK, STATUS_SMALL_WEIGHT, STATUS_MISSING)},
        "hidden": "validation" if opts.hidden is None else list(opts.hidden),
        "seed": int(opts.seed),
        "fractions": [float(x) for x in opts.fractions],
        "skipped": {},
    }


_JUNCTION_CODES = (STATUS_OK, STATUS_SMALL_WEIGHT, STATUS_MISSING, STATUS_SHARED, STATUS_ILL_POSED)


def _junctions_info(res: JunctionsCorrection, junctions) -> dict:
    """Per tracked junction: status counts and how often it determined P2 / P3."""
    plan = res.plan
    out = {}
    for j, (section, name) in enumerate(junctions):
        st = plan.status[:, j]
        out[name] = {
            "section": int(section),
            "status_counts": {str(k): int(np.sum(st == k)) for k in _JUNCTION_CODES},
            "moved_p2": int(np.sum(plan.active[:, 0] == j)),
            "moved_p3": int(np.sum(plan.active[:, 1] == j)),
        }
    return out


def _thesis_rule(cp, h, p_mid, junctions, opts: CalibrationOptions, closest_h):
    """The thesis rule on the training frames: (h, correction, thesis features, info)."""
    n = cp.shape[0]
    nj = max(len(junctions), 1)
    if nj == 1:
        p_mid = as_frame_array(p_mid, "p_mid", n, (3,))
        if h is None:
            h = np.asarray(closest_h(cp, p_mid[:, None, :]), dtype=float)[:, 0]
        h = as_frame_array(h, "h", n, ())
        res = junctions_correction(cp, h, p_mid[:, None], min_weight=opts.min_weight)
        info = _base_info(n, res.status, opts)
        feats = thesis_features(cp, h, res.moved_index, res.control_points)
        return h, p_mid, res, feats, info
    p_mid = as_frame_array(p_mid, "p_mid", n, (nj, 3))
    if h is None:
        h = np.asarray(closest_h(cp, p_mid), dtype=float)
    h = as_frame_array(h, "h", n, (nj,))
    res = junctions_correction(cp, h, p_mid, min_weight=opts.min_weight)
    info = _base_info(n, res.status, opts)
    info["junctions"] = _junctions_info(res, junctions)
    feats = junctions_features(cp, h, res.plan.moved, res.control_points)
    return h, p_mid, res, feats, info


def fit_calibration(data: CalibrationData, config: dict, *,
                    options: CalibrationOptions = CalibrationOptions(), training_takes=(),
                    closest_h: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None,
                    on_step: OnStep | None = None) -> CalibrationFit:
    """Compute the corrections of the training frames and fit every network of a calibration.

    Parameters
    ----------
    data : CalibrationData
    config : dict
        From :func:`config_summary`.
    options : CalibrationOptions
    training_takes : sequence of dict
        ``{"name": ..., "sha256": ...}`` per training take.
    closest_h : callable, optional
        Closest-point routine (default :func:`phshape.learn.correction.closest_parameters`).
    on_step : callable, optional
        ``on_step(done, total)``: networks trained so far (every candidate of a size search
        counts) out of those expected for all of the calibration's networks; the total grows
        only when a size search extends. It only observes: the fit is the same without it.

    Returns
    -------
    CalibrationFit
    """
    o = options
    config = _check_config_dict(config, "config")
    closest_h = closest_h or closest_parameters
    cp = as_control_points(data.control_points)
    n = cp.shape[0]
    l1 = data.section1_lengths if config["section1_lengths"] else None
    if config["section1_lengths"] and l1 is None:
        raise InputError("the config uses the section-1 lengths: pass `section1_lengths`.")
    if o.method == "least-squares" and data.level_points is None:
        raise InputError("method 'least-squares' needs `level_points`.")

    h, p_mid, jres, feats, info = _thesis_rule(cp, data.h, data.p_mid, junctions_of(config), o,
                                               closest_h)
    corrected, moved, status = jres.control_points, jres.moved_index, jres.status
    fit_net = _NetworkFitter(o, info)
    # every network's samples first, so that the count of networks to train is known up front
    sets = {"nn1": (feats[2].inputs, feats[2].targets),
            "nn2": (feats[3].inputs, feats[3].targets)}
    x_rt = runtime_features(data.tip, data.tip_tangent, l1, n_lengths=n_length_inputs(config))
    if x_rt.shape[0] != n:
        raise InputError(f"`tip` must have shape ({n}, 3), got {x_rt.shape}.")
    y_rt = junction_targets(cp, h, p_mid)
    y_rt[status != STATUS_OK] = np.nan
    sets["runtime"] = (x_rt, y_rt)
    ls = None
    if data.level_points is not None:
        ls = least_squares_correction(cp, data.level_points, iterations=o.ls_iterations,
                                      regularization=o.ls_regularization, closest_h=closest_h)
        info["least_squares"] = {"iterations": int(o.ls_iterations),
                                 "regularization": float(o.ls_regularization)}
        y_ls = runtime_targets(cp, ls.control_points)
        y_ls[ls.status != STATUS_OK] = np.nan
        sets["runtime_least_squares"] = (x_rt, y_ls)
    tally = StepTally(on_step)
    plan = {name: fit_net.planned(x, y) for name, (x, y) in sets.items()} if on_step else {}
    if on_step is not None:
        tally.total = sum(plan.values())
        on_step(0, tally.total)
    nets = {name: fit_net(name, x, y, tally.sub(plan.get(name, 0)))
            for name, (x, y) in sets.items()}
    nets.setdefault("runtime_least_squares", None)
    _check_fitted(o.method, nets, info)
    fits = fit_net.fits
    info["stop_reasons"] = {k: r.stop_reason for k, r in fits.items()}
    info["n_samples"] = {k: r.summary()["n_samples"] for k, r in fits.items()}
    if fit_net.searches:
        info["size_search"] = {k: s.to_dict() for k, s in fit_net.searches.items()}
    mse = {k: r.summary()["mse"] for k, r in fits.items()}
    cal = Calibration(method=o.method, config=config, training_takes=tuple(training_takes),
                      mse=mse, info=info, min_weight=o.min_weight, **nets)
    return CalibrationFit(calibration=cal, fits=fits, junction=(corrected, moved, status),
                          least_squares=ls, size_searches=dict(fit_net.searches),
                          samples=dict(fit_net.samples), junctions=jres)


def _check_fitted(method: str, nets: dict, info: dict) -> None:
    if method == "least-squares" and nets["runtime_least_squares"] is None:
        raise InputError(
            "method 'least-squares': too few frames with tracked levels to fit the run-time model."
        )
    if method == "thesis" and nets["runtime"] is None:
        raise InputError(
            "too few frames with a tracked junction to fit the run-time model "
            f"({info['junction_status_counts']['0']} corrected frames)."
        )
