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

Several tracked junctions (an arm of N sections, :func:`junctions_correction`) add two codes
for a junction that the rule does not fit (the frame's code is 0 if any junction was fitted):

=====  ============================================================================
3      another junction of the frame claims the same free point with a larger
       Bernstein weight (one point cannot pass through two junctions)
4      the two junctions claim different points but lie so close together that the
       2 x 2 solve would amplify their misses more than ``1 / min_weight``
=====  ============================================================================
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from phshape.curves import BezierCurve
from phshape.errors import InputError
from phshape.geometry.bezier import bernstein, bezier_evaluate

__all__ = [
    "DEGREE",
    "MIN_BERNSTEIN_WEIGHT",
    "STATUS_ILL_POSED",
    "STATUS_MISSING",
    "STATUS_OK",
    "STATUS_SHARED",
    "STATUS_SMALL_WEIGHT",
    "JunctionPlan",
    "JunctionsCorrection",
    "as_control_points",
    "as_frame_array",
    "closest_parameters",
    "junction_correction",
    "junctions_correction",
    "plan_junctions",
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
STATUS_SHARED = 3
STATUS_ILL_POSED = 4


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


# --------------------------------------------------------------------------------------------
# Several tracked junctions: the thesis rule per junction
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class JunctionPlan:
    """Which free point each tracked junction of a frame determines (:func:`plan_junctions`).

    Attributes
    ----------
    point : ndarray of int, shape (n_frames, n_junctions)
        The point the thesis rule gives the junction: 2 if ``h <= 0.5`` else 3 (the larger
        Bernstein weight, thesis Fig. 3.30); 2 where ``h`` is NaN.
    weight : ndarray, shape (n_frames, n_junctions)
        ``b_point(h)``, the junction's weight on its point (NaN where missing).
    status : ndarray of int, shape (n_frames, n_junctions)
        0 fitted, 1 weight below ``min_weight``, 2 missing, 3 point taken by another junction,
        4 ill-posed pair (see the module docstring).
    active : ndarray of int, shape (n_frames, 2)
        Index of the junction that determines P2 (column 0) and P3 (column 1); -1 if none.
    """

    point: np.ndarray
    weight: np.ndarray
    status: np.ndarray
    active: np.ndarray

    @property
    def moved(self) -> np.ndarray:
        """``(n_frames, 2)`` bool: whether P2 / P3 is moved."""
        return self.active >= 0

    @property
    def frame_status(self) -> np.ndarray:
        """Per frame: 0 if a junction is fitted, else 2 if every junction is missing, else 1."""
        ok = np.any(self.moved, axis=1)
        missing = np.all(self.status == STATUS_MISSING, axis=1)
        return np.where(ok, STATUS_OK, np.where(missing, STATUS_MISSING, STATUS_SMALL_WEIGHT))


def _pair_matrix(b: np.ndarray, active: np.ndarray) -> np.ndarray:
    """``M[n] = [[b2(h_j2), b3(h_j2)], [b2(h_j3), b3(h_j3)]]`` for the active pair (n, 2, 2)."""
    rows = np.arange(b.shape[0])
    j = np.maximum(active, 0)
    return np.stack([b[rows, j[:, 0], 2:4], b[rows, j[:, 1], 2:4]], axis=1)


def plan_junctions(h, valid=None, *, min_weight: float = MIN_BERNSTEIN_WEIGHT) -> JunctionPlan:
    """The thesis rule generalised to several junctions: which junction determines which point.

    Each tracked junction ``j`` claims the free point with the larger Bernstein weight at its
    parameter (P2 if ``h_j <= 0.5``, else P3; thesis Fig. 3.30) and is refused, as in the
    one-junction rule, if that weight is below ``min_weight``. A quintic with fixed end points
    has two free points, so at most two junctions can be passed through exactly, and only if
    they claim different points: when several junctions claim the same point, the one with the
    largest weight on it keeps it (the smallest move) and the others get status 3. When the two
    claimed points belong to junctions so close together that the 2 x 2 solve amplifies their
    misses by more than ``1 / min_weight`` (the one-junction bound; the largest absolute row sum
    of the inverse), only the junction with the larger weight is fitted and the other gets
    status 4. Depends on ``h`` only, so it is the same at training and at run time.

    Parameters
    ----------
    h : array_like, shape (n_frames, n_junctions)
        Junction parameters (NaN for a junction not tracked in a frame).
    valid : array_like of bool, shape (n_frames, n_junctions), optional
        False for junctions that are missing for another reason (no point, failed curve).
    min_weight : float

    Returns
    -------
    JunctionPlan
    """
    h = np.array(h, dtype=float)
    if h.ndim != 2:
        raise InputError(f"`h` must have shape (n_frames, n_junctions), got {h.shape}.")
    if not (0.0 < min_weight < 1.0):
        raise InputError(f"`min_weight` must be in (0, 1), got {min_weight!r}.")
    finite = np.isfinite(h)
    if np.any((h[finite] < 0.0) | (h[finite] > 1.0)):
        raise InputError("`h` must lie in [0, 1] (NaN for junctions not tracked).")
    present = finite if valid is None else finite & np.asarray(valid, dtype=bool)
    hs = np.where(finite, h, 0.5)
    point = np.where(hs <= 0.5, 2, 3)
    b = bernstein(hs, DEGREE)  # (n, J, 6)
    weight = np.take_along_axis(b, point[..., None], axis=-1)[..., 0]
    status = np.where(present, np.where(weight < min_weight, STATUS_SMALL_WEIGHT, STATUS_OK),
                      STATUS_MISSING)
    n = h.shape[0]
    active = np.full((n, 2), -1)
    for col, c in enumerate((2, 3)):
        claims = (status == STATUS_OK) & (point == c)
        best = np.argmax(np.where(claims, weight, -np.inf), axis=1)
        has = np.any(claims, axis=1)
        active[:, col] = np.where(has, best, -1)
        shared = claims & (np.arange(h.shape[1])[None, :] != best[:, None])
        status = np.where(shared, STATUS_SHARED, status)
    pair = np.all(active >= 0, axis=1)
    if np.any(pair):
        m = _pair_matrix(b, active)
        det = m[:, 0, 0] * m[:, 1, 1] - m[:, 0, 1] * m[:, 1, 0]
        rowsum = np.maximum(np.abs(m[:, 1, 1]) + np.abs(m[:, 0, 1]),
                            np.abs(m[:, 1, 0]) + np.abs(m[:, 0, 0]))
        with np.errstate(divide="ignore"):
            ill = pair & (rowsum > np.abs(det) / min_weight)
        if np.any(ill):
            rows = np.flatnonzero(ill)
            w = weight[rows[:, None], active[rows]]  # (k, 2)
            drop = np.where(w[:, 0] >= w[:, 1], 1, 0)  # the column whose junction is dropped
            status[rows, active[rows, drop]] = STATUS_ILL_POSED
            active[rows, drop] = -1
    weight = np.where(finite, weight, np.nan)
    return JunctionPlan(point=point, weight=weight, status=status, active=active)


@dataclass(frozen=True, eq=False)
class JunctionsCorrection:
    """Result of :func:`junctions_correction`.

    Attributes
    ----------
    control_points : ndarray, shape (n_frames, 6, 3)
        P2 and/or P3 replaced so the curve passes through the fitted junctions; P2 and P3 NaN
        in frames where no junction was fitted (with one junction: NaN only at the point the
        rule would move, as :func:`junction_correction`).
    plan : JunctionPlan
        Which junction determined which point, and each junction's status.
    status : ndarray of int, shape (n_frames,)
        :attr:`JunctionPlan.frame_status`.
    """

    control_points: np.ndarray
    plan: JunctionPlan
    status: np.ndarray

    @property
    def moved_index(self) -> np.ndarray:
        """With one junction, :func:`junction_correction`'s ``moved_index`` (2 or 3 per frame)."""
        return self.plan.point[:, 0]


def junctions_correction(control_points, h, points, *,
                         min_weight: float = MIN_BERNSTEIN_WEIGHT) -> JunctionsCorrection:
    """The thesis rule (eq. 3.118) for every tracked junction: pass through each fitted junction.

    :func:`plan_junctions` says which junction determines P2 and which P3. With one fitted
    junction in a frame its point is eq. 3.118 exactly (the other free point is unchanged);
    with two (one claims P2, the other P3) both points are the unknowns of one linear system,
    ``b_2(h_j) P2 + b_3(h_j) P3 = q_j - sum_{k not in (2, 3)} b_k(h_j) P_k`` for both
    junctions, per coordinate, because moving P3 for the second junction also moves the curve
    at the first. With a single junction column this is :func:`junction_correction`.

    Parameters
    ----------
    control_points : array_like, shape (n_frames, 6, 3)
    h : array_like, shape (n_frames, n_junctions)
        Junction parameters in [0, 1], NaN where a junction is not tracked.
    points : array_like, shape (n_frames, n_junctions, 3)
        Tracked junction points (NaN rows where not tracked).
    min_weight : float

    Returns
    -------
    JunctionsCorrection
    """
    cp = as_control_points(control_points)
    n = cp.shape[0]
    h = np.asarray(h, dtype=float)
    if h.ndim == 1:
        h = h[:, None]
    m = h.shape[1] if h.ndim == 2 else 0
    h = as_frame_array(h, "h", n, (m,))
    q = as_frame_array(points, "points", n, (m, 3))
    if m == 0:
        raise InputError("`h` must have at least one junction column.")
    if m == 1:
        corrected, moved, status = junction_correction(cp, h[:, 0], q[:, 0],
                                                       min_weight=min_weight, return_status=True)
        active = np.full((n, 2), -1)
        active[:, 0] = np.where((status == STATUS_OK) & (moved == 2), 0, -1)
        active[:, 1] = np.where((status == STATUS_OK) & (moved == 3), 0, -1)
        hs = np.where(np.isfinite(h[:, 0]), h[:, 0], 0.5)
        weight = bernstein(hs, DEGREE)[np.arange(n), moved]
        plan = JunctionPlan(point=moved[:, None], status=status[:, None], active=active,
                            weight=np.where(np.isfinite(h[:, 0]), weight, np.nan)[:, None])
        return JunctionsCorrection(control_points=corrected, plan=plan, status=status)
    valid = np.all(np.isfinite(q), axis=-1) & np.all(np.isfinite(cp), axis=(1, 2))[:, None]
    plan = plan_junctions(h, valid, min_weight=min_weight)
    b = bernstein(np.where(np.isfinite(h), h, 0.5), DEGREE)  # (n, J, 6)
    cp0 = np.where(np.isfinite(cp), cp, 0.0)
    # right-hand sides t_j = q_j - sum_{k not in (2, 3)} b_k(h_j) P_k
    fixed = [0, 1, 4, 5]
    t = np.where(valid[..., None], q, 0.0) - np.einsum("njk,nkd->njd", b[..., fixed], cp0[:, fixed])
    rows = np.arange(n)
    act = plan.active
    out = cp.copy()
    one2 = (act[:, 0] >= 0) & (act[:, 1] < 0)
    one3 = (act[:, 1] >= 0) & (act[:, 0] < 0)
    for sel, c, col in ((one2, 2, 0), (one3, 3, 1)):
        r = rows[sel]
        j = act[r, col]
        other = 5 - c  # eq. 3.118 with the other free point unchanged
        num = t[r, j] - b[r, j, other][:, None] * cp0[r, other]
        out[r, c] = num / b[r, j, c][:, None]
    pair = np.all(act >= 0, axis=1)
    if np.any(pair):
        r = rows[pair]
        mat = _pair_matrix(b[r], act[r])
        rhs = np.stack([t[r, act[r, 0]], t[r, act[r, 1]]], axis=1)  # (k, 2, 3)
        out[r, 2:4] = np.linalg.solve(mat, rhs)
    none = ~np.any(act >= 0, axis=1)
    out[none, 2:4] = np.nan
    return JunctionsCorrection(control_points=out, plan=plan, status=plan.frame_status)
