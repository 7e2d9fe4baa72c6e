"""Loaded-manipulation model: the free-load tip pose and a payload mass -> the loaded tip pose.

Thesis section 4.3 (Fig. 4.10, eq. 4.7): a soft arm bends under the load it carries, so the
free-load geometry is wrong for a loaded arm. A feed-forward network with two hidden layers of
about 11 neurons learns

    (P_fl, d_fl, m)  ->  (P_f, d_f)

from the free-load tip position ``P_fl`` (mm), the free-load unit tip direction ``d_fl`` and the
payload mass ``m`` (g) to the tip position ``P_f`` and unit direction ``d_f`` under that load.
The PH shape of the loaded arm is then reconstructed from the base pose and the predicted tip
pose (thesis Fig. 4.13).

Training pairs
--------------
Takes of the *same inputs* (actuation sequence) at several masses: frame ``f`` of the free-load
(0 g) take gives the input pose, frame ``f`` of the take at mass ``M`` gives the output pose
(:func:`pair_by_frame`). Pairing is by frame number, so the takes must list the same frame
numbers; a frame whose pose is missing in either take is left out and counted. The 0 g pairs
(identity) are part of the training data, as in the thesis (0 to 350 g).

Shapes: per-frame tip positions and directions ``(n_frames, 3)`` in the base frame, masses
``(n_frames,)`` in grams; network inputs ``(n_samples, 7)``, outputs ``(n_samples, 6)``.
Millimetres and grams, angles in radians inside (degrees only in reports).

The network is :class:`phshape.learn.nn.MLP` (MATLAB ``fitnet`` + ``trainlm`` style, mapminmax
scaling, validation early stopping). The thesis trained with gradient descent plus momentum on
98,304 samples; Levenberg-Marquardt suits the few hundred pairs of a lab session better.

JSON
----
:class:`LoadModel` is written as ``load_model.json`` (schema ``phshape.load_model``, version 1,
no pickle): the network, the names of its inputs and outputs, the training takes (hashes,
masses), the fit summary (per-set MSE, errors) and the config geometry the poses were computed
with. :meth:`LoadModel.from_dict` validates everything and raises
:class:`phshape.errors.ModelFileError` with the offending key.

numpy only: no pandas, no matplotlib.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from phshape.errors import InputError, ModelFileError
from phshape.learn.mlp import MLP, expect_keys
from phshape.version import __version__

__all__ = [
    "INPUT_NAMES",
    "OUTPUT_NAMES",
    "LOAD_MODEL_SCHEMA",
    "LOAD_MODEL_VERSION",
    "TipPoses",
    "Pairs",
    "LoadModel",
    "features",
    "pair_by_frame",
    "pose_errors",
    "unit_rows",
    "config_signature",
    "check_config",
]

LOAD_MODEL_SCHEMA = "phshape.load_model"
LOAD_MODEL_VERSION = 1

#: Network inputs, thesis eq. 4.7 plus the mass (Fig. 4.10).
INPUT_NAMES = ("tip_x_mm", "tip_y_mm", "tip_z_mm", "dir_x", "dir_y", "dir_z", "mass_g")
#: Network outputs: the loaded tip pose.
OUTPUT_NAMES = ("tip_x_mm", "tip_y_mm", "tip_z_mm", "dir_x", "dir_y", "dir_z")


# --------------------------------------------------------------------------------------------
# Features and pairing
# --------------------------------------------------------------------------------------------


def _as_rows(value, name: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InputError(f"`{name}` must be numeric, got {type(value).__name__}.") from exc
    if arr.ndim == 1 and arr.shape == (3,):
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise InputError(f"`{name}` must have shape (n_frames, 3), got {arr.shape}.")
    return arr


def unit_rows(v) -> np.ndarray:
    """Rows of ``v`` (n, 3) divided by their norms; NaN rows where the norm is 0 or not finite."""
    v = np.asarray(v, dtype=float)
    norm = np.linalg.norm(v, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        out = v / norm
    bad = ~np.isfinite(norm[..., 0]) | (norm[..., 0] <= 1e-12)
    out[bad] = np.nan
    return out


def features(tip, tip_tangent, mass_g) -> np.ndarray:
    """Network inputs of thesis eq. 4.7 / Fig. 4.10: ``[P_fl, d_fl, m]``.

    Parameters
    ----------
    tip : array_like, shape (n_frames, 3)
        Free-load tip position ``P_fl`` (mm, base frame).
    tip_tangent : array_like, shape (n_frames, 3)
        Free-load tip direction ``d_fl``; renormalised here.
    mass_g : float or array_like, shape (n_frames,)
        Payload mass (g), >= 0.

    Returns
    -------
    X : ndarray, shape (n_frames, 7)
        Columns :data:`INPUT_NAMES`; NaN rows where the pose is missing.
    """
    tip = _as_rows(tip, "tip")
    d = _as_rows(tip_tangent, "tip_tangent")
    if d.shape != tip.shape:
        raise InputError(f"`tip_tangent` must have shape {tip.shape}, got {d.shape}.")
    m = np.asarray(mass_g, dtype=float)
    if m.ndim == 0:
        m = np.full(tip.shape[0], float(m))
    if m.shape != (tip.shape[0],):
        raise InputError(f"`mass_g` must be a number or have shape ({tip.shape[0]},), got {m.shape}.")
    if np.any(~np.isfinite(m)) or np.any(m < 0):
        raise InputError("`mass_g` must be finite and >= 0 (grams).")
    return np.concatenate([tip, unit_rows(d), m[:, None]], axis=1)


@dataclass(frozen=True, eq=False)
class TipPoses:
    """The tip poses of one take and the payload it carried.

    Attributes
    ----------
    name : str
        Take name (for messages and reports).
    mass_g : float
        Payload mass (g).
    frame : ndarray, shape (n_frames,), int
        Frame numbers (the pairing key).
    tip, tip_tangent : ndarray, shape (n_frames, 3)
        Tip position (mm) and unit direction in the base frame; NaN where missing.
    valid : ndarray, shape (n_frames,), bool
    sha256 : str
        Hash of the take file (provenance in load_model.json).
    path : str
    """

    name: str
    mass_g: float
    frame: np.ndarray
    tip: np.ndarray
    tip_tangent: np.ndarray
    valid: np.ndarray
    sha256: str = ""
    path: str = ""

    def __post_init__(self) -> None:
        frame = np.asarray(self.frame)
        tip = _as_rows(self.tip, "tip")
        d = _as_rows(self.tip_tangent, "tip_tangent")
        valid = np.asarray(self.valid, dtype=bool)
        n = frame.shape[0]
        if frame.ndim != 1 or tip.shape[0] != n or d.shape[0] != n or valid.shape != (n,):
            raise InputError(
                f"take {self.name}: frame, tip, tip_tangent and valid must have {n} rows, got "
                f"{tip.shape}, {d.shape}, {valid.shape}."
            )
        if len(np.unique(frame)) != n:
            raise InputError(f"take {self.name}: frame numbers are not unique.")
        if not (math.isfinite(self.mass_g) and self.mass_g >= 0):
            raise InputError(f"take {self.name}: mass must be >= 0 g, got {self.mass_g!r}.")
        ok = valid & np.all(np.isfinite(tip), axis=1) & np.all(np.isfinite(d), axis=1)
        object.__setattr__(self, "frame", frame.astype(np.int64))
        object.__setattr__(self, "tip", tip)
        object.__setattr__(self, "tip_tangent", unit_rows(d))
        object.__setattr__(self, "valid", ok)
        object.__setattr__(self, "mass_g", float(self.mass_g))


@dataclass(frozen=True, eq=False)
class Pairs:
    """Training pairs built by :func:`pair_by_frame` (one row per usable (frame, mass)).

    Attributes
    ----------
    X : ndarray, shape (n_pairs, 7)
        ``[P_fl, d_fl, m]`` (:data:`INPUT_NAMES`).
    Y : ndarray, shape (n_pairs, 6)
        ``[P_f, d_f]`` tracked in the loaded take (:data:`OUTPUT_NAMES`).
    frame : ndarray, shape (n_pairs,), int
    mass_g : ndarray, shape (n_pairs,)
    take : ndarray, shape (n_pairs,), int
        Index of the loaded take (in the ``loaded`` sequence given) each pair comes from.
    dropped : dict
        ``{take name: frames left out because a pose is missing in either take}``.
    """

    X: np.ndarray
    Y: np.ndarray
    frame: np.ndarray
    mass_g: np.ndarray
    take: np.ndarray
    dropped: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.X.shape[0])

    def subset(self, mask) -> Pairs:
        """Rows where ``mask`` is True (same ``dropped``)."""
        m = np.asarray(mask, dtype=bool)
        return Pairs(self.X[m], self.Y[m], self.frame[m], self.mass_g[m], self.take[m],
                     dict(self.dropped))


def pair_by_frame(free: TipPoses, loaded: Sequence[TipPoses]) -> Pairs:
    """Pair the free-load take with each loaded take by frame number.

    Parameters
    ----------
    free : TipPoses
        The 0 g take: its poses are the inputs ``(P_fl, d_fl)``.
    loaded : sequence of TipPoses
        Takes of the same inputs at masses ``M`` (the 0 g take itself may be included: its pairs
        are the identity). Every take must list exactly the frame numbers of ``free``.

    Returns
    -------
    Pairs

    Raises
    ------
    InputError
        ``free`` does not carry 0 g, a take lists different frame numbers (it cannot be a
        recording of the same inputs), or no pair is left.
    """
    if free.mass_g != 0.0:
        raise InputError(
            f"the free-load take {free.name} carries {free.mass_g:g} g; the inputs of the load "
            f"model are the poses of a 0 g take (thesis eq. 4.7)."
        )
    fset = free.frame
    X, Y, fr, ms, tk = [], [], [], [], []
    dropped: dict = {}
    for i, t in enumerate(loaded):
        if t.frame.shape != fset.shape or not np.array_equal(np.sort(t.frame), np.sort(fset)):
            only_free = np.setdiff1d(fset, t.frame)
            only_this = np.setdiff1d(t.frame, fset)
            detail = []
            if only_free.size:
                detail.append(f"{only_free.size} frame(s) only in {free.name} (first "
                              f"{only_free[0]})")
            if only_this.size:
                detail.append(f"{only_this.size} frame(s) only in {t.name} (first "
                              f"{only_this[0]})")
            raise InputError(
                f"take {t.name} ({t.mass_g:g} g, {t.frame.size} frames) does not list the frames "
                f"of the free-load take {free.name} ({fset.size} frames): "
                f"{'; '.join(detail)}. Training pairs are matched by frame number, so every take "
                f"must be a recording of the same input sequence."
            )
        # Same frame set: align rows of t to the free take's order.
        order = np.argsort(t.frame)
        pos = order[np.searchsorted(t.frame[order], fset)]
        ok = free.valid & t.valid[pos]
        dropped[t.name] = int(np.sum(~ok))
        X.append(features(free.tip[ok], free.tip_tangent[ok], t.mass_g))
        Y.append(np.concatenate([t.tip[pos][ok], t.tip_tangent[pos][ok]], axis=1))
        fr.append(fset[ok])
        ms.append(np.full(int(ok.sum()), t.mass_g))
        tk.append(np.full(int(ok.sum()), i, dtype=np.int64))
    if not X or sum(len(x) for x in X) == 0:
        raise InputError("no training pair: every frame misses a tip pose in one of the takes.")
    return Pairs(np.concatenate(X), np.concatenate(Y), np.concatenate(fr), np.concatenate(ms),
                 np.concatenate(tk), dropped)


def pose_errors(tip, tip_tangent, ref_tip, ref_tangent) -> tuple[np.ndarray, np.ndarray]:
    """Tip position error (mm) and direction error (rad) between two sets of poses.

    Parameters
    ----------
    tip, tip_tangent, ref_tip, ref_tangent : array_like, shape (n_frames, 3)

    Returns
    -------
    position_mm, angle_rad : ndarray, shape (n_frames,)
        NaN where either pose is missing.
    """
    a = _as_rows(tip, "tip")
    b = _as_rows(ref_tip, "ref_tip")
    da = unit_rows(_as_rows(tip_tangent, "tip_tangent"))
    db = unit_rows(_as_rows(ref_tangent, "ref_tangent"))
    pos = np.linalg.norm(a - b, axis=1)
    # atan2 of |cross| and dot is accurate for small angles (arccos is not).
    cross = np.linalg.norm(np.cross(da, db), axis=1)
    dot = np.sum(da * db, axis=1)
    return pos, np.arctan2(cross, dot)


# --------------------------------------------------------------------------------------------
# Config signature: the geometry the poses were computed with
# --------------------------------------------------------------------------------------------


def config_signature(cfg) -> dict:
    """The parts of a :class:`phshape.take.config.Config` that define the tip pose.

    Robot name, number and lengths of the sections, and for the base and the tip: the pose
    source, tangent axis, x axis and backbone offset. A model trained with one signature is
    refused for poses computed with another (:func:`check_config`).
    """
    def body(b) -> dict:
        return {"source": b.source, "tangent_axis": b.tangent_axis, "x_axis": b.x_axis,
                "offset_mm": [float(v) for v in b.offset_mm]}

    return {
        "robot": {"name": cfg.robot.name, "sections": int(cfg.robot.sections),
                  "section_lengths_mm": [float(v) for v in cfg.robot.section_lengths_mm]},
        "base": body(cfg.base),
        "tip": body(cfg.tip),
    }


def check_config(expected: dict, cfg, where: str = "load_model.json") -> None:
    """Raise ModelFileError if ``cfg`` does not match the signature the model was trained with."""
    got = config_signature(cfg)
    diffs = []
    for sec in ("robot", "base", "tip"):
        for key, val in expected.get(sec, {}).items():
            g = got[sec].get(key)
            if isinstance(val, list) and isinstance(g, list):
                same = len(val) == len(g) and np.allclose(val, g, atol=1e-9)
            else:
                same = val == g
            if not same:
                diffs.append(f"[{sec}] {key}: model {val!r}, config {g!r}")
    if diffs:
        raise ModelFileError(
            f"{where}: the model was trained on poses computed with another config "
            f"({'; '.join(diffs)}). Use the config the model was trained with, or retrain."
        )


# --------------------------------------------------------------------------------------------
# The model
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class LoadModel:
    """The trained load model (thesis Fig. 4.10) with its provenance.

    Attributes
    ----------
    network : MLP
        7 inputs (:data:`INPUT_NAMES`), 6 outputs (:data:`OUTPUT_NAMES`).
    masses_g : tuple of float
        Masses whose pairs were used for the fit (train/validation/test), sorted.
    holdout_masses_g : tuple of float
        Masses left out of the fit and evaluated separately.
    takes : tuple of dict
        ``{"name", "path", "sha256", "mass_g", "frames", "pairs"}`` per take.
    fit : dict
        Fit summary (:meth:`phshape.learn.nn.FitResult.summary`, errors per set).
    config : dict
        :func:`config_signature` of the config the poses were computed with.
    input_range : dict
        ``{"min": [...7], "max": [...7]}`` of the training inputs, to flag extrapolation.
    phshape_version : str
    """

    network: MLP
    masses_g: tuple
    holdout_masses_g: tuple = ()
    takes: tuple = ()
    fit: dict = field(default_factory=dict)
    config: dict = field(default_factory=dict)
    input_range: dict = field(default_factory=dict)
    phshape_version: str = __version__

    def __post_init__(self) -> None:
        if self.network.n_inputs != len(INPUT_NAMES) or self.network.n_outputs != len(OUTPUT_NAMES):
            raise InputError(
                f"a load model network has {len(INPUT_NAMES)} inputs and {len(OUTPUT_NAMES)} "
                f"outputs, got {self.network.n_inputs} and {self.network.n_outputs}."
            )
        object.__setattr__(self, "masses_g", tuple(sorted(float(m) for m in self.masses_g)))
        object.__setattr__(self, "holdout_masses_g",
                           tuple(sorted(float(m) for m in self.holdout_masses_g)))

    @property
    def mass_range_g(self) -> tuple[float, float]:
        """Smallest and largest training mass (g)."""
        return (min(self.masses_g), max(self.masses_g))

    def predict(self, tip, tip_tangent, mass_g) -> tuple[np.ndarray, np.ndarray]:
        """Loaded tip pose from the free-load pose and the mass (thesis Fig. 4.10).

        Parameters
        ----------
        tip : array_like, shape (n_frames, 3)
            Free-load tip position (mm, base frame).
        tip_tangent : array_like, shape (n_frames, 3)
            Free-load tip direction.
        mass_g : float or array_like, shape (n_frames,)

        Returns
        -------
        tip, tip_tangent : ndarray, shape (n_frames, 3)
            Predicted loaded position (mm) and *unit* direction (the network's direction output
            is renormalised). NaN rows where the input pose is missing.
        """
        return self.predict_features(features(tip, tip_tangent, mass_g))

    def predict_features(self, X) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`predict` from a feature matrix ``X`` (n, 7) built by :func:`features`."""
        out = self.network.predict(X)
        return out[:, :3], unit_rows(out[:, 3:])

    def out_of_range(self, X, *, pose_only: bool = False) -> np.ndarray:
        """Rows of ``X`` (n, 7) outside the training inputs' box (extrapolation), shape (n,).

        ``pose_only``: check the six pose columns only (the mass is checked on its own against
        :attr:`mass_range_g`).
        """
        X = np.asarray(X, dtype=float)
        if not self.input_range:
            return np.zeros(X.shape[0], dtype=bool)
        lo = np.asarray(self.input_range["min"], dtype=float)
        hi = np.asarray(self.input_range["max"], dtype=float)
        if pose_only:
            X, lo, hi = X[:, :6], lo[:6], hi[:6]
        tol = 1e-9 * np.maximum(1.0, np.abs(hi - lo))
        with np.errstate(invalid="ignore"):
            return np.any((X - lo < -tol) | (X - hi > tol), axis=1)

    # -- JSON --------------------------------------------------------------------------------
    def to_dict(self) -> dict:
        """JSON-compatible dict (schema ``phshape.load_model``, version 1)."""
        return {
            "schema": LOAD_MODEL_SCHEMA,
            "version": LOAD_MODEL_VERSION,
            "phshape_version": self.phshape_version,
            "description": ("Loaded tip pose from the free-load tip pose and the payload mass "
                            "(thesis section 4.3, eq. 4.7, Fig. 4.10). Base frame, mm, g."),
            "inputs": list(INPUT_NAMES),
            "outputs": list(OUTPUT_NAMES),
            "network": self.network.to_dict(),
            "training": {
                "pairing": "frame",
                "masses_g": list(self.masses_g),
                "holdout_masses_g": list(self.holdout_masses_g),
                "takes": [dict(t) for t in self.takes],
                "input_range": {k: list(v) for k, v in self.input_range.items()},
            },
            "fit": self.fit,
            "config": self.config,
        }

    @classmethod
    def from_dict(cls, d: Any, *, where: str = "load_model.json") -> LoadModel:
        """Build a model from :meth:`to_dict` output, validating everything.

        Raises
        ------
        ModelFileError
            Wrong schema or version, missing or unknown keys, a network that is not 7 -> 6,
            input/output names that are not :data:`INPUT_NAMES` / :data:`OUTPUT_NAMES`,
            non-finite numbers, malformed training information.
        """
        expect_keys(d, required={"schema", "version", "inputs", "outputs", "network",
                                  "training", "config"},
                     optional={"phshape_version", "description", "fit"}, where=where)
        if d["schema"] != LOAD_MODEL_SCHEMA:
            raise ModelFileError(
                f"{where}: expected schema {LOAD_MODEL_SCHEMA!r}, got {d['schema']!r} "
                f"(is this a load_model.json written by `phshape load-model`?)."
            )
        if isinstance(d["version"], bool) or d["version"] != LOAD_MODEL_VERSION:
            raise ModelFileError(
                f"{where}: unsupported {LOAD_MODEL_SCHEMA} version {d['version']!r} "
                f"(this phshape reads version {LOAD_MODEL_VERSION})."
            )
        for key, names in (("inputs", INPUT_NAMES), ("outputs", OUTPUT_NAMES)):
            if d[key] != list(names):
                raise ModelFileError(f"{where}: `{key}` must be {list(names)}, got {d[key]!r}.")
        network = MLP.from_dict(d["network"], where=f"{where}, network")
        if network.n_inputs != len(INPUT_NAMES) or network.n_outputs != len(OUTPUT_NAMES):
            raise ModelFileError(
                f"{where}, network: expected {len(INPUT_NAMES)} inputs and {len(OUTPUT_NAMES)} "
                f"outputs, got layer_sizes {list(network.layer_sizes)}."
            )
        tr = d["training"]
        w = f"{where}, training"
        expect_keys(tr, required={"pairing", "masses_g", "holdout_masses_g", "takes",
                                   "input_range"}, optional=set(), where=w)
        if tr["pairing"] != "frame":
            raise ModelFileError(f"{w}.pairing: expected 'frame', got {tr['pairing']!r}.")
        masses = _mass_list(tr["masses_g"], f"{w}.masses_g")
        if not masses:
            raise ModelFileError(f"{w}.masses_g: at least one training mass is needed.")
        holdout = _mass_list(tr["holdout_masses_g"], f"{w}.holdout_masses_g")
        if not isinstance(tr["takes"], list) or not all(isinstance(t, dict) for t in tr["takes"]):
            raise ModelFileError(f"{w}.takes: expected a list of objects.")
        for i, t in enumerate(tr["takes"]):
            expect_keys(t, required={"name", "path", "sha256", "mass_g", "frames", "pairs"},
                         optional=set(), where=f"{w}.takes[{i}]")
        ir = tr["input_range"]
        expect_keys(ir, required={"min", "max"}, optional=set(), where=f"{w}.input_range")
        rng = {}
        for k in ("min", "max"):
            arr = _numbers(ir[k], (len(INPUT_NAMES),), f"{w}.input_range.{k}")
            rng[k] = tuple(float(v) for v in arr)
        cfg = d["config"]
        expect_keys(cfg, required={"robot", "base", "tip"}, optional=set(),
                     where=f"{where}, config")
        for sec in ("robot", "base", "tip"):
            if not isinstance(cfg[sec], dict):
                raise ModelFileError(f"{where}, config.{sec}: expected an object.")
        fit = d.get("fit", {})
        if not isinstance(fit, dict):
            raise ModelFileError(f"{where}, fit: expected an object.")
        return cls(network=network, masses_g=tuple(masses), holdout_masses_g=tuple(holdout),
                   takes=tuple(tr["takes"]), fit=fit, config=cfg, input_range=rng,
                   phshape_version=str(d.get("phshape_version", "")))



def _numbers(value: Any, shape: tuple, where: str) -> np.ndarray:
    if not isinstance(value, list) or any(isinstance(v, bool) or not isinstance(v, (int, float))
                                          for v in value):
        raise ModelFileError(f"{where}: expected a list of numbers, got {value!r:.60}.")
    arr = np.asarray(value, dtype=float)
    if arr.shape != shape:
        raise ModelFileError(f"{where}: expected {shape[0]} numbers, got {arr.size}.")
    if not np.all(np.isfinite(arr)):
        raise ModelFileError(f"{where}: numbers must be finite.")
    return arr


def _mass_list(value: Any, where: str) -> list[float]:
    if not isinstance(value, list):
        raise ModelFileError(f"{where}: expected a list of masses (g), got {value!r:.60}.")
    arr = _numbers(value, (len(value),), where)
    if np.any(arr < 0):
        raise ModelFileError(f"{where}: masses must be >= 0 g, got {value!r}.")
    return [float(v) for v in arr]
