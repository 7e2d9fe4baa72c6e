"""Inputs and targets of the calibration's learned mappings (thesis 3.8.2 and the run-time models).

* :func:`thesis_features`: the thesis's NN1/NN2, ``[P_c, h] -> P_c'`` (they need the tracked
  junction's ``h`` at run time); :func:`junctions_features` the same with several tracked
  junctions, ``[P_c, h_1 .. h_J] -> P_c'``;
* :func:`runtime_features`: what a user has without the junction (tip pose, optionally the
  section-1 lengths), the inputs of the run-time models;
* :func:`junction_targets`: ``[h, p_mid - r(h)]``, the run-time target of the thesis rule (one
  block of four per tracked junction);
* :func:`runtime_targets`: ``[P2' - P2, P3' - P3]``, the run-time target of the least-squares
  correction.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from phshape.errors import InputError
from phshape.geometry.bezier import bezier_evaluate
from phshape.learn.correction import as_control_points, as_frame_array

__all__ = ["FeatureSet", "junction_targets", "junctions_features", "runtime_features",
           "runtime_targets", "thesis_features"]


@dataclass(frozen=True, eq=False)
class FeatureSet:
    """Network inputs and targets for a subset of frames.

    Attributes
    ----------
    inputs : ndarray, shape (n_samples, n_inputs)
    targets : ndarray, shape (n_samples, n_outputs) or None
        None when built for prediction only.
    frames : ndarray of int, shape (n_samples,)
        Indices of the samples' frames in the arrays given to the builder.
    """

    inputs: np.ndarray
    targets: np.ndarray | None
    frames: np.ndarray


def thesis_features(control_points, h, moved_index=None, corrected=None) -> dict[int, FeatureSet]:
    """Inputs and targets of the thesis's two networks (thesis 3.8.2, Fig. 3.31).

    NN1 (key 2) serves frames with ``h <= 0.5`` (P2 moved), NN2 (key 3) frames with ``h > 0.5``
    (P3 moved). Inputs are the original moved control point and ``h``: ``[x, y, z, h]``; targets
    the corrected moved point ``[x, y, z]``. Frames with NaN inputs (or NaN targets, when
    ``corrected`` is given) are left out; ``frames`` says which frames each row comes from.

    Parameters
    ----------
    control_points : array_like, shape (n_frames, 6, 3)
        Original (PH) control points.
    h : array_like, shape (n_frames,)
        Junction parameter.
    moved_index : array_like of int, shape (n_frames,), optional
        From :func:`junction_correction`; default from ``h`` (2 if ``h <= 0.5`` else 3).
    corrected : array_like, shape (n_frames, 6, 3), optional
        Corrected control points (training); None for prediction.

    Returns
    -------
    dict ``{2: FeatureSet, 3: FeatureSet}``
    """
    cp = as_control_points(control_points)
    n = cp.shape[0]
    h = as_frame_array(h, "h", n, ())
    if moved_index is None:
        moved = np.where(h <= 0.5, 2, 3)
    else:
        moved = as_frame_array(moved_index, "moved_index", n, ()).astype(int)
        if not np.all(np.isin(moved, (2, 3))):
            raise InputError("`moved_index` must contain only 2 and 3.")
    cor = None if corrected is None else as_control_points(corrected, "corrected")
    if cor is not None and cor.shape[0] != n:
        raise InputError(f"`corrected` must have shape ({n}, 6, 3), got {cor.shape}.")
    out = {}
    for c in (2, 3):
        x = np.concatenate([cp[:, c], h[:, None]], axis=1)
        ok = (moved == c) & np.all(np.isfinite(x), axis=1)
        y = None
        if cor is not None:
            y_all = cor[:, c]
            ok &= np.all(np.isfinite(y_all), axis=1)
            y = y_all[ok]
        out[c] = FeatureSet(inputs=x[ok], targets=y, frames=np.flatnonzero(ok))
    return out


def junctions_features(control_points, h, moved, corrected=None) -> dict[int, FeatureSet]:
    """Inputs and targets of NN1/NN2 with several tracked junctions.

    As :func:`thesis_features`, but the corrected point depends on every fitted junction (the
    two-junction solve of :func:`phshape.learn.correction.junctions_correction`), so the inputs
    are ``[x, y, z, h_1, ..., h_J]``: the original point and the parameter of every junction.
    Network ``c`` serves the frames whose point ``c`` is moved (``moved[:, c - 2]``, from
    :attr:`phshape.learn.correction.JunctionPlan.moved`, a function of the ``h`` alone); frames
    with a NaN input (a junction not tracked) are left out.

    Parameters
    ----------
    control_points : array_like, shape (n_frames, 6, 3)
    h : array_like, shape (n_frames, n_junctions)
    moved : array_like of bool, shape (n_frames, 2)
        Whether P2 / P3 is moved.
    corrected : array_like, shape (n_frames, 6, 3), optional

    Returns
    -------
    dict ``{2: FeatureSet, 3: FeatureSet}``
    """
    cp = as_control_points(control_points)
    n = cp.shape[0]
    h = np.asarray(h, dtype=float)
    h = as_frame_array(h, "h", n, (h.shape[-1] if h.ndim == 2 else 1,))
    mv = np.asarray(moved, dtype=bool)
    if mv.shape != (n, 2):
        raise InputError(f"`moved` must have shape ({n}, 2), got {mv.shape}.")
    cor = None if corrected is None else as_control_points(corrected, "corrected")
    if cor is not None and cor.shape[0] != n:
        raise InputError(f"`corrected` must have shape ({n}, 6, 3), got {cor.shape}.")
    out = {}
    for c in (2, 3):
        x = np.concatenate([cp[:, c], h], axis=1)
        ok = mv[:, c - 2] & np.all(np.isfinite(x), axis=1)
        y = None
        if cor is not None:
            ok &= np.all(np.isfinite(cor[:, c]), axis=1)
            y = cor[ok, c]
        out[c] = FeatureSet(inputs=x[ok], targets=y, frames=np.flatnonzero(ok))
    return out


def runtime_features(tip, tip_tangent, section1_lengths=None, *, n_lengths: int = 3) -> np.ndarray:
    """Inputs of the predictive (run-time) model: only what a user has without the junction.

    ``[tip (3), unit tip tangent (3)]`` plus, when given, the actuator lengths to the tracked
    junctions: the CBHA's section-1 tube lengths ``[l1, l2, l3]``, or for an arm of N sections
    the ``L{k}_{a}`` of the sections ``k < N`` (``n_lengths`` columns). Everything in the base
    frame (as ``phshape.take.poses`` gives the boundary conditions), so the base pose, fixed
    there, needs no input. The tangent is normalised so that its length convention does not
    matter.

    Parameters
    ----------
    tip : array_like, shape (n_frames, 3)
    tip_tangent : array_like, shape (n_frames, 3)
    section1_lengths : array_like, shape (n_frames, n_lengths), optional
    n_lengths : int
        Number of length columns expected (3 for the CBHA).

    Returns
    -------
    ndarray, shape (n_frames, 6) or (n_frames, 6 + n_lengths)
        NaN rows where an input is missing (the network then predicts NaN).
    """
    tip = np.asarray(tip, dtype=float)
    if tip.ndim == 1:
        tip = tip[None]
    if tip.ndim != 2 or tip.shape[1] != 3:
        raise InputError(f"`tip` must have shape (n_frames, 3), got {np.shape(tip)}.")
    n = tip.shape[0]
    tan = as_frame_array(tip_tangent, "tip_tangent", n, (3,))
    norm = np.linalg.norm(tan, axis=1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        tan = np.where(norm > 0, tan / norm, np.nan)
    cols = [tip, tan]
    if section1_lengths is not None:
        cols.append(as_frame_array(section1_lengths, "section1_lengths", n, (int(n_lengths),)))
    return np.concatenate(cols, axis=1)


def runtime_targets(control_points, corrected) -> np.ndarray:
    """Targets of the least-squares run-time model: offsets of P2 and P3 from the PH curve.

    Offsets (a few mm, smooth in the tip pose) are easier to learn than the absolute points
    (tens of mm, dominated by the PH construction the model does not need to relearn), and the
    uncorrected P2, P3 are always available at run time from the tip pose. Used for the
    least-squares correction, which is continuous in the data. (The thesis correction is not:
    it moves P2 or P3 depending on ``h <= 0.5``, so these offsets jump at ``h = 0.5``, right
    where the junctions are; its run-time model learns :func:`junction_targets` instead.)

    Parameters
    ----------
    control_points : array_like, shape (n_frames, 6, 3)
        Uncorrected (PH) control points.
    corrected : array_like, shape (n_frames, 6, 3)

    Returns
    -------
    ndarray, shape (n_frames, 6)
        ``[P2' - P2, P3' - P3]``; NaN rows for frames that were not corrected.
    """
    cp = as_control_points(control_points)
    cor = as_control_points(corrected, "corrected")
    if cor.shape != cp.shape:
        raise InputError(f"`corrected` must have shape {cp.shape}, got {cor.shape}.")
    return (cor[:, 2:4] - cp[:, 2:4]).reshape(cp.shape[0], 6)


def junction_targets(control_points, h, p_mid) -> np.ndarray:
    """Targets of the thesis run-time model: the junction's ``h`` and its miss vector.

    ``[h, p_mid - r(h)]`` with ``r`` the uncorrected curve: where on the curve the junction is,
    and how far off (a few mm). Both are smooth in the tip pose, unlike the corrected P2/P3 of
    the thesis rule, which switch between P2 and P3 at ``h = 0.5``. At run time the predicted
    junction ``r(h) + miss`` is fed to :func:`junction_correction`, so the corrected curve
    follows the thesis rule exactly (eq. 3.118) and passes through the predicted junction.

    With several junctions (``h`` of shape (n_frames, J), ``p_mid`` (n_frames, J, 3)) the
    targets are the J blocks ``[h_j, p_j - r(h_j)]`` side by side; a missing junction makes its
    block NaN (the row is then left out of training).

    Parameters
    ----------
    control_points : array_like, shape (n_frames, 6, 3)
        Uncorrected (PH) control points.
    h : array_like, shape (n_frames,) or (n_frames, n_junctions)
    p_mid : array_like, shape (n_frames, 3) or (n_frames, n_junctions, 3)
        Tracked junction(s) (NaN rows where not tracked).

    Returns
    -------
    ndarray, shape (n_frames, 4) or (n_frames, 4 n_junctions)
        NaN rows (blocks) where ``h`` or ``p_mid`` is missing.
    """
    cp = as_control_points(control_points)
    n = cp.shape[0]
    if np.ndim(h) == 2:
        m = np.shape(h)[1]
        h = as_frame_array(h, "h", n, (m,))
        p_mid = as_frame_array(p_mid, "p_mid", n, (m, 3))
        on_curve = bezier_evaluate(cp, np.nan_to_num(h, nan=0.5))
        out = np.concatenate([h[..., None], p_mid - on_curve], axis=2)  # (n, m, 4)
        out[~np.all(np.isfinite(out), axis=2)] = np.nan
        return out.reshape(n, 4 * m)
    h = as_frame_array(h, "h", n, ())
    p_mid = as_frame_array(p_mid, "p_mid", n, (3,))
    on_curve = bezier_evaluate(cp, np.nan_to_num(h, nan=0.5)[:, None])[:, 0]
    out = np.concatenate([h[:, None], p_mid - on_curve], axis=1)
    out[~np.all(np.isfinite(out), axis=1)] = np.nan
    return out
