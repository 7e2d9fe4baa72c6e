"""The thesis's junction correction (section 3.8.1, eqs. 3.114-3.118) on plain arrays.

The minimum-energy quintic PH curve misses the tracked junction of the two sections by a few
millimetres (thesis Table 3.5). :func:`junction_correction` moves one free control point so that
the curve passes through the junction. This module also holds what the other calibration
modules share: the per-frame status codes, the boundary coercers and the closest-point
parameters (:func:`closest_parameters`, the curves' own closest point).

Conventions: control points ``(n_frames, 6, 3)`` in mm, in the base frame (``P0`` the base,
``P5`` the tip); per-frame parameters ``(n_frames,)``; tracked levels ``(n_frames, n_levels, 3)``
with NaN for a level missing in a frame; per-level parameters ``(n_frames, n_levels)``. Nothing
loops over frames. Bezier evaluation is :mod:`phshape.geometry.bezier`.

Per-frame status codes (a batch never raises because some frames cannot be corrected):

=====  ============================================================================
code   meaning
=====  ============================================================================
0      corrected
1      the moved point's Bernstein weight at ``h`` is below ``min_weight`` (``h`` too
       close to 0 or 1): the exact correction would be a huge control point
2      missing data (NaN junction point, ``h`` or control points)
=====  ============================================================================
"""

from __future__ import annotations

import numpy as np

from phshape.curves import BezierCurve
from phshape.errors import InputError
from phshape.geometry.bezier import bernstein, bezier_evaluate

__all__ = [
    "DEGREE",
    "MIN_BERNSTEIN_WEIGHT",
    "STATUS_MISSING",
    "STATUS_OK",
    "STATUS_SMALL_WEIGHT",
    "as_control_points",
    "as_frame_array",
    "closest_parameters",
    "junction_correction",
    "sq_distance",
]

#: Degree of the calibrated curve (the quintic).
DEGREE = 5

#: Smallest Bernstein weight ``C(5, c) (1 - h)^(5 - c) h^c`` of the moved point accepted by
#: :func:`junction_correction`. The correction divides the junction miss by this weight
#: (eq. 3.118), so 0.05 bounds the amplification to 20x: a 4 mm miss moves the point at most
#: 80 mm. For ``c = 2`` (h <= 0.5) the weight falls below 0.05 for h < 0.0826; for ``c = 3``
#: (h > 0.5) for h > 0.9174. The junction of a two-section arm sits near h = 0.5 (weight 0.3125).
MIN_BERNSTEIN_WEIGHT = 0.05

STATUS_OK = 0
STATUS_SMALL_WEIGHT = 1
STATUS_MISSING = 2


def closest_parameters(control_points, points) -> np.ndarray:
    """Closest-point parameters of ``points`` on per-frame Bezier curves (NaN points -> NaN).

    The curves' closest point (:meth:`phshape.curves.CurveBase.closest_point`).

    Parameters
    ----------
    control_points : array_like, shape (n_frames, K + 1, 3)
    points : array_like, shape (n_frames, m, 3)

    Returns
    -------
    h : ndarray, shape (n_frames, m)
    """
    cp = np.asarray(control_points, dtype=float)
    q = np.asarray(points, dtype=float)
    missing = ~np.all(np.isfinite(q), axis=-1)
    # Missing levels are replaced by the base point so the batch call is well defined.
    q = np.where(missing[..., None], cp[:, :1, :], q)
    h = np.array(BezierCurve(cp).closest_point(q).h, dtype=float)
    return np.where(missing, np.nan, h)


def sq_distance(control_points, h, points) -> np.ndarray:
    """Squared distances ``|r(h) - q|^2`` per frame and point, shape (n_frames, m)."""
    diff = bezier_evaluate(control_points, h) - points
    return np.einsum("nmd,nmd->nm", diff, diff)



def as_control_points(value, name: str = "control_points") -> np.ndarray:
    """Quintic control points as a float ``(n_frames, 6, 3)`` copy (one frame may be 2-D)."""
    try:
        cp = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InputError(f"`{name}` must be numeric, got {type(value).__name__}.") from exc
    if cp.ndim == 2:
        cp = cp[None]
    if cp.ndim != 3 or cp.shape[1:] != (DEGREE + 1, 3):
        raise InputError(f"`{name}` must have shape (n_frames, 6, 3), got {np.shape(value)}.")
    return cp


def as_frame_array(value, name: str, n: int, tail: tuple) -> np.ndarray:
    """A per-frame array of shape ``(n,) + tail`` (one row broadcast to ``n``), as a copy."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InputError(f"`{name}` must be numeric, got {type(value).__name__}.") from exc
    if arr.ndim == len(tail):
        arr = arr[None]
    shape = (n,) + tail
    if arr.shape != shape:
        if arr.shape == (1,) + tail:
            arr = np.broadcast_to(arr, shape)
        else:
            want = ", ".join(["n_frames", *map(str, tail)])
            raise InputError(f"`{name}` must have shape ({want}) with n_frames = {n}, got {arr.shape}.")
    return np.array(arr)

# --------------------------------------------------------------------------------------------
# Thesis correction: move one point (eqs. 3.114-3.118)
# --------------------------------------------------------------------------------------------


def junction_correction(control_points, h, p_mid, *, min_weight: float = MIN_BERNSTEIN_WEIGHT,
                        return_status: bool = False):
    """Move P2 (h <= 0.5) or P3 (h > 0.5) so the curve passes through ``p_mid`` at ``h``.

    Solves the Bezier equation at ``h`` exactly for the moved point (thesis eq. 3.118):
    ``P_c = (P_mid - sum_{k != c} b_k(h) P_k) / b_c(h)``. The moved point is the one with the
    larger Bernstein weight at ``h`` (thesis Fig. 3.30); P0, P1, P4, P5 are unchanged.

    Parameters
    ----------
    control_points : array_like, shape (n_frames, 6, 3)
        The quintic (PH) control points.
    h : array_like, shape (n_frames,)
        Parameter of the junction on the curve, in [0, 1] (the thesis takes the closest point of
        the PH curve to ``p_mid``). NaN for a frame without a junction.
    p_mid : array_like, shape (n_frames, 3)
        Tracked junction point; NaN rows for frames where it was not tracked.
    min_weight : float
        Frames where ``b_c(h) < min_weight`` are not corrected (see
        :data:`MIN_BERNSTEIN_WEIGHT`): their moved point is NaN and their status 1.
    return_status : bool
        Also return the per-frame status codes.

    Returns
    -------
    corrected : ndarray, shape (n_frames, 6, 3)
        Copy of ``control_points`` with the moved point replaced (NaN where not corrected).
    moved_index : ndarray of int, shape (n_frames,)
        2 or 3 (2 where ``h`` is NaN).
    status : ndarray of int, shape (n_frames,)
        Only if ``return_status``: 0 corrected, 1 weight too small, 2 missing data.
    """
    cp = as_control_points(control_points)
    n = cp.shape[0]
    h = as_frame_array(h, "h", n, ())
    p_mid = as_frame_array(p_mid, "p_mid", n, (3,))
    finite_h = np.isfinite(h)
    if np.any((h[finite_h] < 0.0) | (h[finite_h] > 1.0)):
        raise InputError("`h` must lie in [0, 1] (NaN for frames without a junction).")
    if not (0.0 < min_weight < 1.0):
        raise InputError(f"`min_weight` must be in (0, 1), got {min_weight!r}.")

    missing = ~finite_h | ~np.all(np.isfinite(p_mid), axis=1) | ~np.all(np.isfinite(cp), axis=(1, 2))
    h_safe = np.where(finite_h, h, 0.5)
    moved = np.where(h_safe <= 0.5, 2, 3)  # thesis: h <= 0.5 moves P2, else P3
    b = bernstein(h_safe, DEGREE)  # (n, 6)
    rows = np.arange(n)
    b_c = b[rows, moved]
    # thesis eq. 3.118: numerator P_mid - sum_{k != c} b_k(h) P_k
    b_others = b.copy()
    b_others[rows, moved] = 0.0
    numerator = p_mid - np.einsum("nk,nkd->nd", b_others, np.where(np.isfinite(cp), cp, 0.0))
    small = ~missing & (b_c < min_weight)
    ok = ~missing & ~small
    new_point = np.full((n, 3), np.nan)
    new_point[ok] = numerator[ok] / b_c[ok, None]

    corrected = cp.copy()
    corrected[rows, moved] = np.where(ok[:, None], new_point, np.nan)
    status = np.where(missing, STATUS_MISSING, np.where(small, STATUS_SMALL_WEIGHT, STATUS_OK))
    if return_status:
        return corrected, moved, status
    return corrected, moved
