"""Length-bias calibration of the PH-IKM model for PH-FKM (issue 16).

Why
---
The min-energy quintic is not the arm: at the *tracked* tip its tube lengths differ from the
measured ones by a smooth, pose-dependent bias ``e = L_model(tip) - L_measured``. On the bundled
simulated takes (``benchmarks/fk_accuracy.py``) it is 1.2 mm for ``L1..L3`` and 1.5 mm for
``l1..l3`` (mean |e|), almost all of it common to the three tubes. ``ph`` is ill-conditioned
(``cond_sv_min`` ~ 0.04 mm/mm), so even the 0.15 mm differential part of ``e`` moves the tip by
~4 mm; ``ph6`` is well conditioned (~0.17) but the section-1 bias puts its tip ~15 mm off.

The model
---------
A calibration take with tracked tips and potentiometers gives ``e`` per posture (six values:
the ``ph6`` model, junction at the arc-length fraction ``mean(l) / mean(L)`` of the measured
lengths). A ridge regression predicts ``e`` from what FK has at run time:

* features ``z = (L - mean L, l - mean l, mean L, mean l, t_x, t_y)`` (10; ``t`` the unit tip
  direction in the base frame), standardised with the calibration take's mean and deviation;
* all monomials of degree <= 2 of ``z`` (1 + 10 + 55 = 66 columns);
* the ridge penalty ``lambda`` (on the standardised design, intercept included) is chosen from
  ``LAMBDAS`` by 5-fold cross-validation **on the calibration take** (folds: five contiguous
  blocks of rows, so neighbouring frames of a time series do not validate each other), the
  smallest held-out mean |e - e_hat|; nothing is taken from the take it is applied to;
* the model is applied only inside the calibration take's range: a posture any of whose
  features lies outside ``[min - 0.1 range, max + 0.1 range]`` of the calibration take keeps
  its raw lengths (``inside`` is False; a quadratic fit extrapolates badly).

PH-FKM then solves with ``L + e_hat`` (``ph_fk(..., length_bias=...)``). The correction only
holds inside the calibration take's range of postures: trained on the 300-frame trajectory and
applied to the 668-posture workspace it leaves 1.3 mm of model error and a 12 mm tip error
(measured), against 0.2-0.35 mm and 1.5 mm the other way round.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from phshape.arrays import as_points
from phshape.errors import InputError

__all__ = ["LengthBias", "LAMBDAS", "fit_length_bias", "length_bias_features"]

#: Ridge penalties tried by the cross-validation (standardised design).
LAMBDAS = (1e-3, 1e-2, 1e-1, 1.0, 10.0, 100.0)
N_FOLDS = 5
N_FEATURES = 10


def length_bias_features(total, section1, tip_tangent_base) -> np.ndarray:
    """Raw features ``z`` (n, 10) of the module docstring (lengths in mm, unit tangent)."""
    total = as_points(total, "total")
    n = total.shape[0]
    sec1 = as_points(section1, "section1", n_frames=n)
    t = as_points(tip_tangent_base, "tip_tangent", n_frames=n)
    t = t / np.linalg.norm(t, axis=1, keepdims=True)
    return np.column_stack([total - total.mean(1, keepdims=True),
                            sec1 - sec1.mean(1, keepdims=True), total.mean(1), sec1.mean(1),
                            t[:, :2]])


def _design(z: np.ndarray) -> np.ndarray:
    cols = [np.ones(z.shape[0])] + [z[:, i] for i in range(z.shape[1])]
    cols += [z[:, i] * z[:, j] for i in range(z.shape[1]) for j in range(i, z.shape[1])]
    return np.column_stack(cols)


def _ridge(x, y, lam):
    return np.linalg.solve(x.T @ x + lam * np.eye(x.shape[1]), x.T @ y)


@dataclass(frozen=True)
class LengthBias:
    """A fitted length-bias model (module docstring); plain arrays, JSON-safe via ``to_dict``.

    Attributes
    ----------
    mean, scale : ndarray, shape (10,)
        Standardisation of the features (calibration take).
    coef : ndarray, shape (66, 6)
        Ridge coefficients; outputs ``e`` for ``L1..L3`` then ``l1..l3`` (mm).
    ridge : float
        The penalty the cross-validation chose.
    cv_error_mm : float
        Its held-out mean |e - e_hat| (mm) on the calibration take.
    raw_error_mm : float
        Mean |e| (mm) on the calibration take before the correction.
    n_postures : int
    lower, upper : ndarray, shape (10,)
        The features' range on the calibration take, widened by 10 % on both sides.
    """

    mean: np.ndarray
    scale: np.ndarray
    coef: np.ndarray
    ridge: float
    cv_error_mm: float
    raw_error_mm: float
    n_postures: int
    lower: np.ndarray
    upper: np.ndarray

    def predict(self, total, section1, tip_tangent_base) -> tuple[np.ndarray, np.ndarray]:
        """``e_hat`` (n, 6), the model minus measured lengths expected at the true tip (mm; 0
        outside the calibration range), and ``inside`` (n,) bool."""
        raw = length_bias_features(total, section1, tip_tangent_base)
        inside = np.all((raw >= self.lower) & (raw <= self.upper), axis=1)
        e_hat = _design((raw - self.mean) / self.scale) @ self.coef
        return np.where(inside[:, None], e_hat, 0.0), inside

    def to_dict(self) -> dict:
        return {"kind": "phshape-length-bias", "version": 1, "mean": self.mean.tolist(),
                "scale": self.scale.tolist(), "coef": self.coef.tolist(),
                "ridge": self.ridge, "cv_error_mm": self.cv_error_mm,
                "raw_error_mm": self.raw_error_mm, "n_postures": self.n_postures,
                "lower": self.lower.tolist(), "upper": self.upper.tolist()}

    @classmethod
    def from_dict(cls, d: dict) -> LengthBias:
        """Strict inverse of :meth:`to_dict` (``InputError`` naming what is wrong)."""
        keys = {"kind", "version", "mean", "scale", "coef", "ridge", "cv_error_mm",
                "raw_error_mm", "n_postures", "lower", "upper"}
        if not isinstance(d, dict) or d.get("kind") != "phshape-length-bias":
            raise InputError("not a phshape length-bias model (`kind` must be "
                             "'phshape-length-bias').")
        if set(d) != keys:
            raise InputError(f"length-bias model: expected keys {sorted(keys)}, got {sorted(d)}.")
        if d["version"] != 1:
            raise InputError(f"length-bias model: unsupported version {d['version']!r}.")
        vec = {k: np.asarray(d[k], float) for k in ("mean", "scale", "lower", "upper")}
        coef = np.asarray(d["coef"], float)
        n_cols = _design(np.zeros((1, N_FEATURES))).shape[1]
        if any(v.shape != (N_FEATURES,) for v in vec.values()) or coef.shape != (n_cols, 6):
            raise InputError(f"length-bias model: `mean`, `scale`, `lower`, `upper` must have "
                             f"{N_FEATURES} values and `coef` shape ({n_cols}, 6).")
        if not (all(np.all(np.isfinite(v)) for v in vec.values()) and np.all(np.isfinite(coef))
                and np.all(vec["scale"] > 0)):
            raise InputError("length-bias model: non-finite or non-positive values.")
        return cls(vec["mean"], vec["scale"], coef, float(d["ridge"]), float(d["cv_error_mm"]),
                   float(d["raw_error_mm"]), int(d["n_postures"]), vec["lower"], vec["upper"])


def fit_length_bias(errors, total, section1, tip_tangent_base, *, lambdas=LAMBDAS) -> LengthBias:
    """Fit the ridge model of the module docstring.

    Parameters
    ----------
    errors : array_like, shape (n, 6)
        ``e`` per calibration posture: the six-length model at the tracked tip minus the
        measured ``L1..L3, l1..l3`` (mm; ``phshape.kinematics.ph_forward.length_model_error``).
    total, section1 : array_like, shape (n, 3)
        Measured lengths (mm).
    tip_tangent_base : array_like, shape (n, 3)
        Tip direction in the base frame.
    lambdas : sequence of float
        Ridge penalties tried by the 5-fold cross-validation.
    """
    e = np.asarray(errors, dtype=float)
    z = length_bias_features(total, section1, tip_tangent_base)
    ok = np.all(np.isfinite(e), axis=1) & np.all(np.isfinite(z), axis=1)
    e, z = e[ok], z[ok]
    n = z.shape[0]
    n_cols = _design(z[:1]).shape[1]
    if e.shape[1:] != (6,) or n < 2 * n_cols:
        raise InputError(f"the length-bias fit needs at least {2 * n_cols} postures with six "
                         f"finite errors, got {n}.")
    mean, scale = z.mean(axis=0), z.std(axis=0)
    scale = np.where(scale > 0, scale, 1.0)
    x = _design((z - mean) / scale)
    fold = (np.arange(n) * N_FOLDS) // n  # contiguous blocks
    cv = []
    for lam in lambdas:
        res = [np.abs(e[fold == k] - x[fold == k] @ _ridge(x[fold != k], e[fold != k], lam))
               for k in range(N_FOLDS)]
        cv.append(float(np.mean(np.concatenate(res))))
    best = int(np.argmin(cv))
    coef = _ridge(x, e, lambdas[best])
    lo, hi = z.min(axis=0), z.max(axis=0)
    pad = 0.1 * (hi - lo)
    return LengthBias(mean, scale, coef, float(lambdas[best]), cv[best], float(np.abs(e).mean()),
                      n, lo - pad, hi + pad)
