"""Boundary validation of Hermite data and the tangent magnitude policy."""

from __future__ import annotations

import numpy as np

from phshape.arrays import as_params, as_points
from phshape.errors import InputError

TANGENT_SCALES = ("raw", "chord", "length")


def prepare_hermite(base, base_tangent, tip, tip_tangent, *, tangent_scale="raw", length=None):
    """Coerce Hermite data, apply the tangent policy and flag bad frames.

    Parameters
    ----------
    base, base_tangent, tip, tip_tangent : array_like, shape (n_frames, 3) or (3,)
        Points (mm) and tangents (directions or derivatives, see ``tangent_scale``).
    tangent_scale : {"raw", "chord", "length"}
        ``raw``: tangents used as given; ``chord``: normalised, then scaled by ``|tip - base|``;
        ``length``: normalised, then scaled by ``length``.
    length : array_like, shape (n_frames,) or scalar
        Backbone length per frame for ``tangent_scale="length"``.

    Returns
    -------
    ps, ds, pf, df : ndarray, shape (n_frames, 3)
        Bad frames are filled with NaN.
    reason : ndarray of str, shape (n_frames,)
        ``""`` for usable frames, otherwise a message naming the argument.

    Raises
    ------
    InputError
        Wrong shapes or an unknown policy (whole-call errors, not per frame).
    """
    if tangent_scale not in TANGENT_SCALES:
        raise InputError(
            f"`tangent_scale` must be one of {', '.join(TANGENT_SCALES)}, got {tangent_scale!r}."
        )
    arrays = {"base": base, "base_tangent": base_tangent, "tip": tip, "tip_tangent": tip_tangent}
    n = max(np.atleast_2d(np.asarray(v, dtype=float)).shape[0] for v in arrays.values())
    out = {k: as_points(v, k, n_frames=n, allow_nan=True).copy() for k, v in arrays.items()}
    reason = np.full(n, "", dtype=object)

    def flag(mask, msg):
        new = mask & (reason == "")
        reason[new] = msg

    for k, v in out.items():
        flag(~np.all(np.isfinite(v), axis=1), f"`{k}` contains NaN or infinite values")
    ps, ds, pf, df = out["base"], out["base_tangent"], out["tip"], out["tip_tangent"]
    with np.errstate(invalid="ignore", divide="ignore"):
        nds = np.linalg.norm(ds, axis=1)
        ndf = np.linalg.norm(df, axis=1)
        chord = np.linalg.norm(pf - ps, axis=1)
        scale_ref = np.maximum(np.maximum(np.abs(ps).max(axis=1), np.abs(pf).max(axis=1)), 1.0)
        flag(~(nds > 0.0), "`base_tangent` must be nonzero")
        flag(~(ndf > 0.0), "`tip_tangent` must be nonzero")
        cross = np.linalg.norm(np.cross(ds, df), axis=1) / (nds * ndf)
        flag((chord <= 1e-12 * scale_ref) & (cross <= 1e-12),
             "`tip` coincides with `base` and the tangents are parallel")
        if tangent_scale == "chord":
            flag(~(chord > 0.0), "`tip` coincides with `base` (tangent_scale='chord')")
            ds = ds / nds[:, None] * chord[:, None]
            df = df / ndf[:, None] * chord[:, None]
        elif tangent_scale == "length":
            if length is None:
                raise InputError("`length` is required with tangent_scale='length'.")
            ln = as_params(length, "length", n_frames=n)
            flag(~(ln > 0.0) | ~np.isfinite(ln), "`length` must be positive and finite")
            ds = ds / nds[:, None] * ln[:, None]
            df = df / ndf[:, None] * ln[:, None]
    bad = reason != ""
    for a in (ps, ds, pf, df):
        a[bad] = np.nan
    return ps, ds, pf, df, reason.astype(str)


def status_from_reason(reason: np.ndarray) -> np.ndarray:
    """``"ok"`` where ``reason`` is empty, ``"invalid-input"`` elsewhere."""
    return np.where(reason == "", "ok", "invalid-input").astype(str)
