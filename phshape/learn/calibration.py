"""Junction-point calibration of the quintic PH shape (thesis section 3.8), library layer.

The minimum-energy quintic PH curve misses the tracked junction of the two sections by a few
millimetres (thesis Table 3.5). The calibration moves a free control point so that the curve
passes through the junction (:func:`junction_correction`, thesis eqs. 3.114-3.118), or moves both
free points to fit every tracked level (:func:`least_squares_correction`), and learns the
correction with small networks (:mod:`phshape.learn.nn`) so it can be applied where nothing but the tip
pose is known (:class:`Calibration`).

Everything works on plain control-point arrays; a corrected curve is a generic quintic Bezier
(no longer PH: its length and energy must be computed numerically, e.g. with
``phshape.curves.BezierCurve``).

Conventions: control points ``(n_frames, 6, 3)`` in mm, in the base frame (``P0`` the base,
``P5`` the tip); per-frame parameters ``(n_frames,)``; tracked levels ``(n_frames, n_levels, 3)``
with NaN for a level missing in a frame; per-level parameters ``(n_frames, n_levels)``. Nothing
loops over frames.

Learned mappings (:class:`Calibration`):

* ``nn1``/``nn2``, the thesis's networks (3.8.2, Fig. 3.31): ``[P_c, h] -> P_c'`` for
  ``h <= 0.5`` / ``h > 0.5``; they need the tracked junction's ``h`` at run time.
* ``runtime``: ``[tip, unit tip tangent (, section-1 lengths)] -> [h, p_mid - r(h)]``, the
  junction's parameter and miss vector, both smooth in the tip pose; applied by feeding the
  predicted junction to :func:`junction_correction` (the thesis rule itself). The corrected P2/P3
  are *not* learned directly because the rule switches between P2 and P3 at ``h = 0.5``, exactly
  where the junctions are, which makes those targets discontinuous.
* ``runtime_least_squares``: the same inputs ``-> [P2' - P2, P3' - P3]`` for the least-squares
  correction (continuous, so its offsets are learned directly).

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

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from phshape.errors import InputError, ModelFileError
from phshape.io.models import read_json, write_json_atomic
from phshape.learn.nn import MLP, expect_keys

__all__ = [
    "CALIBRATION_SCHEMA",
    "CALIBRATION_VERSION",
    "MIN_BERNSTEIN_WEIGHT",
    "STATUS_OK",
    "STATUS_SMALL_WEIGHT",
    "STATUS_MISSING",
    "bernstein",
    "bezier_evaluate",
    "bezier_closest_h",
    "junction_correction",
    "LeastSquaresCorrection",
    "least_squares_correction",
    "FeatureSet",
    "thesis_features",
    "runtime_features",
    "runtime_targets",
    "junction_targets",
    "config_summary",
    "Calibration",
    "fit_calibration",
]

CALIBRATION_SCHEMA = "phshape.calibration"
CALIBRATION_VERSION = 1

#: Smallest Bernstein weight ``C(5, c) (1 - h)^(5 - c) h^c`` of the moved point accepted by
#: :func:`junction_correction`. The correction divides the junction miss by this weight
#: (eq. 3.118), so 0.05 bounds the amplification to 20x: a 4 mm miss moves the point at most
#: 80 mm. For ``c = 2`` (h <= 0.5) the weight falls below 0.05 for h < 0.0826; for ``c = 3``
#: (h > 0.5) for h > 0.9174. The junction of a two-section arm sits near h = 0.5 (weight 0.3125).
MIN_BERNSTEIN_WEIGHT = 0.05

STATUS_OK = 0
STATUS_SMALL_WEIGHT = 1
STATUS_MISSING = 2

_DEGREE = 5
#: Proximal weight toward the current P2, P3 in the least-squares block step: keeps the 2 x 2
#: normal equations well conditioned when ``regularization`` is tiny and a frame has one level.
_PROX = 1e-9


# --------------------------------------------------------------------------------------------
# Bezier algebra on plain arrays
# --------------------------------------------------------------------------------------------


def bernstein(h, degree: int = _DEGREE) -> np.ndarray:
    """Bernstein basis ``b_k(h) = C(K, k) (1 - h)^(K - k) h^k`` (thesis eq. 3.83).

    Parameters
    ----------
    h : array_like, any shape
    degree : int

    Returns
    -------
    ndarray, shape h.shape + (degree + 1,)
    """
    h = np.asarray(h, dtype=float)[..., None]
    k = np.arange(degree + 1)
    binom = np.array([math.comb(degree, int(i)) for i in k], dtype=float)
    return binom * (1.0 - h) ** (degree - k) * h**k


def bezier_evaluate(control_points, h, nu: int = 0) -> np.ndarray:
    """Points (or derivatives) of per-frame Bezier curves at per-frame parameters.

    Parameters
    ----------
    control_points : array_like, shape (n_frames, K + 1, 3)
    h : array_like, shape (n_frames, m)
        Parameters of each frame (may differ between frames).
    nu : int
        Derivative order (0, 1 or 2, ...).

    Returns
    -------
    ndarray, shape (n_frames, m, 3)
    """
    cp = np.asarray(control_points, dtype=float)
    degree = cp.shape[1] - 1
    factor = 1.0
    for _ in range(nu):
        # hodograph control points: K (P_{k+1} - P_k)
        cp = np.diff(cp, axis=1)
        factor *= degree
        degree -= 1
    if degree < 0:
        return np.zeros(np.shape(h) + (3,))
    return factor * np.einsum("nmk,nkd->nmd", bernstein(h, degree), cp)


def bezier_closest_h(control_points, points, *, n_samples: int = 129,
                     newton_steps: int = 6) -> np.ndarray:
    """Parameter of the closest curve point to each point (vectorised fallback).

    Dense sampling (``n_samples`` uniform parameters) picks the best sample, then Newton steps on
    ``f(h) = (r(h) - q) . r'(h) = 0`` refine it, each step kept inside the sample's neighbouring
    cells, clipped to [0, 1], and accepted only if it does not increase the distance.

    Parameters
    ----------
    control_points : array_like, shape (n_frames, K + 1, 3)
    points : array_like, shape (n_frames, m, 3)
        NaN rows give NaN parameters.

    Returns
    -------
    h : ndarray, shape (n_frames, m)
    """
    cp = np.asarray(control_points, dtype=float)
    q = np.asarray(points, dtype=float)
    missing = ~np.all(np.isfinite(q), axis=-1) | ~np.all(np.isfinite(cp), axis=(1, 2))[:, None]
    q = np.where(missing[..., None], 0.0, q)
    cp_safe = np.where(np.isfinite(cp), cp, 0.0)
    grid = np.linspace(0.0, 1.0, n_samples)
    samples = np.einsum("sk,nkd->nsd", bernstein(grid, cp.shape[1] - 1), cp_safe)
    d2 = np.einsum("nmsd,nmsd->nms", q[:, :, None] - samples[:, None], q[:, :, None] - samples[:, None])
    h0 = grid[np.argmin(d2, axis=-1)]
    cell = 1.0 / (n_samples - 1)
    lo, hi = np.maximum(h0 - cell, 0.0), np.minimum(h0 + cell, 1.0)
    h = h0
    dist = _sq_dist(cp_safe, h, q)
    for _ in range(newton_steps):
        diff = bezier_evaluate(cp_safe, h) - q
        d1 = bezier_evaluate(cp_safe, h, 1)
        dd = bezier_evaluate(cp_safe, h, 2)
        f = np.einsum("nmd,nmd->nm", diff, d1)
        fp = np.einsum("nmd,nmd->nm", d1, d1) + np.einsum("nmd,nmd->nm", diff, dd)
        step = np.divide(f, fp, out=np.zeros_like(f), where=fp > 0)
        h_new = np.clip(h - step, lo, hi)
        dist_new = _sq_dist(cp_safe, h_new, q)
        better = dist_new <= dist
        h = np.where(better, h_new, h)
        dist = np.where(better, dist_new, dist)
    return np.where(missing, np.nan, h)


def _sq_dist(cp: np.ndarray, h: np.ndarray, q: np.ndarray) -> np.ndarray:
    diff = bezier_evaluate(cp, h) - q
    return np.einsum("nmd,nmd->nm", diff, diff)


def _curves_closest_h(control_points: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Closest-point parameters from ``phshape.curves.BezierCurve`` (NaN points -> NaN)."""
    from phshape.curves import BezierCurve

    cp = np.asarray(control_points, dtype=float)
    q = np.asarray(points, dtype=float)
    missing = ~np.all(np.isfinite(q), axis=-1)
    # Missing levels are replaced by the base point so the batch call is well defined.
    q = np.where(missing[..., None], cp[:, :1, :], q)
    h = np.array(BezierCurve(cp).closest_point(q).h, dtype=float)
    return np.where(missing, np.nan, h)


def _default_closest_h() -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
    try:
        from phshape.curves import BezierCurve  # noqa: F401
    except ImportError:
        return bezier_closest_h
    return _curves_closest_h


# --------------------------------------------------------------------------------------------
# Boundary coercion
# --------------------------------------------------------------------------------------------


def _as_control_points(value, name: str = "control_points") -> np.ndarray:
    try:
        cp = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InputError(f"`{name}` must be numeric, got {type(value).__name__}.") from exc
    if cp.ndim == 2:
        cp = cp[None]
    if cp.ndim != 3 or cp.shape[1:] != (_DEGREE + 1, 3):
        raise InputError(f"`{name}` must have shape (n_frames, 6, 3), got {np.shape(value)}.")
    return cp


def _as_frame_array(value, name: str, n: int, tail: tuple) -> np.ndarray:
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
    cp = _as_control_points(control_points)
    n = cp.shape[0]
    h = _as_frame_array(h, "h", n, ())
    p_mid = _as_frame_array(p_mid, "p_mid", n, (3,))
    finite_h = np.isfinite(h)
    if np.any((h[finite_h] < 0.0) | (h[finite_h] > 1.0)):
        raise InputError("`h` must lie in [0, 1] (NaN for frames without a junction).")
    if not (0.0 < min_weight < 1.0):
        raise InputError(f"`min_weight` must be in (0, 1), got {min_weight!r}.")

    missing = ~finite_h | ~np.all(np.isfinite(p_mid), axis=1) | ~np.all(np.isfinite(cp), axis=(1, 2))
    h_safe = np.where(finite_h, h, 0.5)
    moved = np.where(h_safe <= 0.5, 2, 3)  # thesis: h <= 0.5 moves P2, else P3
    b = bernstein(h_safe)  # (n, 6)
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
# Least-squares variant: move P2 and P3 to fit every tracked level
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class LeastSquaresCorrection:
    """Result of :func:`least_squares_correction`.

    Attributes
    ----------
    control_points : ndarray, shape (n_frames, 6, 3)
        Corrected control points (P2 and P3 moved; unchanged where no level is tracked).
    h : ndarray, shape (n_frames, n_levels)
        Closest-point parameters of the levels on the corrected curve (NaN where missing).
    sq_distance : ndarray, shape (n_iterations + 1, n_frames)
        Sum over tracked levels of the squared distance to the curve (mm^2), before the first
        solve (row 0, the original curve) and after each iteration.
    objective : ndarray, shape (n_iterations + 1, n_frames)
        ``sq_distance + regularization * |X - X_orig|^2``, the minimised quantity; never
        increases. (``sq_distance`` alone can rise, by at most ``regularization`` times the
        decrease of ``|X - X_orig|^2``.)
    n_levels : ndarray of int, shape (n_frames,)
        Tracked levels per frame.
    status : ndarray of int, shape (n_frames,)
        0 corrected, 2 no tracked level or non-finite control points (returned unchanged).
    distance : ndarray, shape (n_frames, n_levels)
        Distance of each level to the corrected curve (mm), NaN where missing.
    """

    control_points: np.ndarray
    h: np.ndarray
    sq_distance: np.ndarray
    objective: np.ndarray
    n_levels: np.ndarray
    status: np.ndarray
    distance: np.ndarray


def least_squares_correction(control_points, level_points, h_levels=None, *,
                             iterations: int = 30, regularization: float = 1e-3,
                             tol: float = 1e-14,
                             closest_h: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None,
                             ) -> LeastSquaresCorrection:
    """Move P2 and P3 to minimise the squared distances from every tracked level to the curve.

    Minimises, per frame, ``J = sum_j dist(q_j, curve)^2 + lambda |X - X_orig|^2`` over
    ``X = [P2; P3]`` (P0, P1, P4, P5 fixed) by alternating (a) the closest-point parameters
    ``h_j`` of the levels on the current curve and (b) the linear least-squares solve for P2, P3
    with ``h`` fixed: with ``b_k = b_k(h_j)`` (thesis eq. 3.83) and
    ``t_j = q_j - sum_{k not in (2, 3)} b_k P_k``,

        min_X  sum_j |t_j - b_2 P2 - b_3 P3|^2 + lambda |X - X_orig|^2

    (batched 2 x 2 normal equations). The Tikhonov term toward the original P2, P3 keeps the
    problem well posed. It matters: P2 and P3 have similar Bernstein weights, and with ``h`` free
    the levels can be matched by curves whose P2, P3 lie tens of centimetres away for a gain of
    a fraction of a millimetre (on synthetic data, ``lambda = 1e-9`` gave median moves of 120 mm;
    the default ``1e-3`` gives about 5 mm: a 10 mm move costs as much as 0.1 mm^2 of squared
    distance). With one level (or levels at the same ``h``) the levels leave a direction free and,
    as ``lambda -> 0``, the solution is the *minimum-norm change* of (P2, P3), spread over both
    points in proportion to their Bernstein weights (``dP2 = b_2 v``, ``dP3 = b_3 v``); with no
    level the curve is unchanged.

    Plain alternation is slow when moving P2, P3 mostly slides the curve along itself, so each
    iteration also tries a damped point-to-plane Gauss-Newton step (the distance linearised
    with ``h`` eliminated) and keeps, per frame, whichever candidate gives the lower ``J``;
    step (a) keeps a level's previous ``h`` if the new one is not closer. Hence ``objective``
    never increases.

    Parameters
    ----------
    control_points : array_like, shape (n_frames, 6, 3)
    level_points : array_like, shape (n_frames, n_levels, 3)
        Tracked backbone points, NaN rows for missing levels.
    h_levels : array_like, shape (n_frames, n_levels), optional
        Starting parameters; default: closest points on the original curve (the thesis's choice
        for the junction).
    iterations : int
        Maximum iterations; stops earlier when no frame's objective decreases by more than
        ``tol`` times its initial value.
    regularization : float
        ``lambda`` (dimensionless: both terms are mm^2). Use a tiny value (e.g. 1e-12) to fit
        levels that a quintic with these end points can pass through exactly.
    tol : float
    closest_h : callable ``(control_points (n, 6, 3), points (n, m, 3)) -> h (n, m)``, optional
        Closest-point routine; default ``phshape.curves.BezierCurve.closest_point`` when the curves
        module is available, else :func:`bezier_closest_h`.

    Returns
    -------
    LeastSquaresCorrection
    """
    cp = _as_control_points(control_points)
    n = cp.shape[0]
    q = np.asarray(level_points, dtype=float)
    if q.ndim == 2:
        q = q[None]
    if q.ndim != 3 or q.shape[0] != n or q.shape[2] != 3:
        raise InputError(
            f"`level_points` must have shape (n_frames, n_levels, 3) with n_frames = {n}, "
            f"got {np.shape(level_points)}."
        )
    bad_frames = ~np.all(np.isfinite(cp), axis=(1, 2))  # failed reconstructions: left as NaN
    cp_in = cp
    cp = np.where(bad_frames[:, None, None], 0.0, cp)
    if regularization <= 0:
        raise InputError(f"`regularization` must be > 0, got {regularization!r}.")
    if closest_h is None:
        closest_h = _default_closest_h()
    m = q.shape[1]
    valid = np.all(np.isfinite(q), axis=-1) & ~bad_frames[:, None]  # (n, m)
    q0 = np.where(valid[..., None], q, 0.0)

    if h_levels is None:
        h = np.asarray(closest_h(cp, q), dtype=float)
    else:
        h = _as_frame_array(h_levels, "h_levels", n, (m,))
        bad = valid & ~((h >= 0) & (h <= 1))
        if np.any(bad):
            raise InputError("`h_levels` must lie in [0, 1] for every tracked level.")
    h = np.where(valid, np.clip(np.nan_to_num(h, nan=0.5), 0.0, 1.0), 0.5)

    lam = float(regularization)

    def sq_distance(cp_, h_):
        d = np.where(valid, _sq_dist(cp_, h_, q0), 0.0)
        return d  # (n, m)

    x_orig = cp[:, 2:4].copy()  # (n, 2, 3)

    def objective(cp_, d_):
        return d_.sum(axis=1) + lam * np.sum((cp_[:, 2:4] - x_orig) ** 2, axis=(1, 2))

    d = sq_distance(cp, h)
    hist_d = [d.sum(axis=1)]
    hist_j = [objective(cp, d)]

    def refit_h(cp_new, h_prev):
        # (a) closest-point parameters on a new curve; keep the previous h if it is closer
        h_try = np.asarray(closest_h(cp_new, q), dtype=float)
        h_try = np.where(valid, np.clip(np.nan_to_num(h_try, nan=0.5), 0.0, 1.0), 0.5)
        d_old = sq_distance(cp_new, h_prev)
        d_try = sq_distance(cp_new, h_try)
        closer = d_try <= d_old
        return np.where(closer, h_try, h_prev), np.where(closer, d_try, d_old)

    fixed = np.array([0, 1, 4, 5])
    mu = np.full(n, 1e-4)
    eye2, eye3, eye6 = np.eye(2), np.eye(3), np.eye(6)
    for _ in range(int(iterations)):
        b = bernstein(h) * valid[..., None]  # (n, m, 6); missing levels contribute nothing
        a = b[..., 2:4]  # (n, m, 2): weights of P2, P3 at each level
        # (b) point-to-point linear least squares for P2, P3 at fixed h: a block-coordinate step
        # of J (the tiny proximal term only conditions the solve), so J cannot increase.
        t = q0 - np.einsum("nmk,nkd->nmd", b[..., fixed], cp[:, fixed])
        normal = np.einsum("nmi,nmj->nij", a, a) + (lam + _PROX) * eye2
        rhs = np.einsum("nmi,nmd->nid", a, t) + lam * x_orig + _PROX * cp[:, 2:4]
        cp_pp = cp.copy()
        cp_pp[:, 2:4] = np.linalg.solve(normal, rhs)
        h_pp, d_pp = refit_h(cp_pp, h)
        j_pp = objective(cp_pp, d_pp)
        # (b') point-to-plane Gauss-Newton step on the distance with h eliminated: to first
        # order only the part of a move normal to the curve changes a level's distance. Plain
        # alternation converges slowly when moving P2, P3 mostly slides the curve along itself;
        # this step converges fast and is only taken where it lowers J.
        e = np.where(valid[..., None], q0 - bezier_evaluate(cp, h), 0.0)  # (n, m, 3)
        tan = bezier_evaluate(cp, h, 1)
        tn = np.linalg.norm(tan, axis=-1, keepdims=True)
        tan = np.divide(tan, tn, out=np.zeros_like(tan), where=tn > 0)
        interior = ((h > 0.0) & (h < 1.0))[..., None, None]
        proj = eye3 - np.where(interior, np.einsum("nmd,nme->nmde", tan, tan), 0.0)
        big = (np.einsum("nmi,nmk,nmde->nidke", a, a, proj).reshape(n, 6, 6)
               + (lam + mu)[:, None, None] * eye6)
        rhs6 = (np.einsum("nmi,nmde,nme->nid", a, proj, e)
                + lam * (x_orig - cp[:, 2:4])).reshape(n, 6, 1)
        cp_gn = cp.copy()
        cp_gn[:, 2:4] += np.linalg.solve(big, rhs6).reshape(n, 2, 3)
        h_gn, d_gn = refit_h(cp_gn, h)
        j_gn = objective(cp_gn, d_gn)
        # Per frame keep the best of: Gauss-Newton, block step, no change.
        use_gn = (j_gn <= j_pp) & (j_gn <= hist_j[-1])
        use_pp = ~use_gn & (j_pp <= hist_j[-1])
        # Levenberg-Marquardt damping of the Gauss-Newton step, adapted per frame.
        mu = np.where(use_gn, np.maximum(mu / 10.0, 1e-12), np.minimum(mu * 10.0, 1e2))
        cp = np.where(use_gn[:, None, None], cp_gn, np.where(use_pp[:, None, None], cp_pp, cp))
        h = np.where(use_gn[:, None], h_gn, np.where(use_pp[:, None], h_pp, h))
        d = np.where(use_gn[:, None], d_gn, np.where(use_pp[:, None], d_pp, d))
        hist_j.append(np.where(use_gn, j_gn, np.where(use_pp, j_pp, hist_j[-1])))
        hist_d.append(d.sum(axis=1))
        if np.all(hist_j[-2] - hist_j[-1] <= tol * np.maximum(hist_j[0], 1e-300)):
            break

    n_levels = valid.sum(axis=1)
    status = np.where(n_levels > 0, STATUS_OK, STATUS_MISSING)
    cp = np.where(bad_frames[:, None, None], cp_in, cp)
    res = LeastSquaresCorrection(
        control_points=cp, h=np.where(valid, h, np.nan), sq_distance=np.array(hist_d),
        objective=np.array(hist_j), n_levels=n_levels, status=status,
        distance=np.where(valid, np.sqrt(sq_distance(cp, h)), np.nan),
    )
    return res


# --------------------------------------------------------------------------------------------
# Features for the learned mappings
# --------------------------------------------------------------------------------------------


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
    cp = _as_control_points(control_points)
    n = cp.shape[0]
    h = _as_frame_array(h, "h", n, ())
    if moved_index is None:
        moved = np.where(h <= 0.5, 2, 3)
    else:
        moved = _as_frame_array(moved_index, "moved_index", n, ()).astype(int)
        if not np.all(np.isin(moved, (2, 3))):
            raise InputError("`moved_index` must contain only 2 and 3.")
    cor = None if corrected is None else _as_control_points(corrected, "corrected")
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


def runtime_features(tip, tip_tangent, section1_lengths=None) -> np.ndarray:
    """Inputs of the predictive (run-time) model: only what a user has without the junction.

    ``[tip (3), unit tip tangent (3)]`` plus, when given, the section-1 tube lengths
    ``[l1, l2, l3]``. Everything in the base frame (as ``phshape.take.poses`` gives the boundary
    conditions), so the base pose, fixed there, needs no input. The tangent is normalised so
    that its length convention does not matter.

    Parameters
    ----------
    tip : array_like, shape (n_frames, 3)
    tip_tangent : array_like, shape (n_frames, 3)
    section1_lengths : array_like, shape (n_frames, 3), optional

    Returns
    -------
    ndarray, shape (n_frames, 6) or (n_frames, 9)
        NaN rows where an input is missing (the network then predicts NaN).
    """
    tip = np.asarray(tip, dtype=float)
    if tip.ndim == 1:
        tip = tip[None]
    if tip.ndim != 2 or tip.shape[1] != 3:
        raise InputError(f"`tip` must have shape (n_frames, 3), got {np.shape(tip)}.")
    n = tip.shape[0]
    tan = _as_frame_array(tip_tangent, "tip_tangent", n, (3,))
    norm = np.linalg.norm(tan, axis=1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        tan = np.where(norm > 0, tan / norm, np.nan)
    cols = [tip, tan]
    if section1_lengths is not None:
        cols.append(_as_frame_array(section1_lengths, "section1_lengths", n, (3,)))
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
    cp = _as_control_points(control_points)
    cor = _as_control_points(corrected, "corrected")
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

    Parameters
    ----------
    control_points : array_like, shape (n_frames, 6, 3)
        Uncorrected (PH) control points.
    h : array_like, shape (n_frames,)
    p_mid : array_like, shape (n_frames, 3)
        Tracked junction (NaN rows where not tracked).

    Returns
    -------
    ndarray, shape (n_frames, 4)
        NaN rows where ``h`` or ``p_mid`` is missing.
    """
    cp = _as_control_points(control_points)
    n = cp.shape[0]
    h = _as_frame_array(h, "h", n, ())
    p_mid = _as_frame_array(p_mid, "p_mid", n, (3,))
    on_curve = bezier_evaluate(cp, np.nan_to_num(h, nan=0.5)[:, None])[:, 0]
    out = np.concatenate([h[:, None], p_mid - on_curve], axis=1)
    out[~np.all(np.isfinite(out), axis=1)] = np.nan
    return out


# --------------------------------------------------------------------------------------------
# The calibration file
# --------------------------------------------------------------------------------------------


def config_summary(robot_name: str, section_lengths_mm, level_names, *,
                   junction_level: str | None = "junction",
                   section1_lengths: bool = False) -> dict:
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
        Name of the level used as the junction.
    section1_lengths : bool
        Whether the run-time model takes the section-1 potentiometer lengths as inputs.

    Returns
    -------
    dict
    """
    return {
        "robot": str(robot_name),
        "section_lengths_mm": [float(x) for x in section_lengths_mm],
        "levels": [str(x) for x in level_names],
        "junction_level": None if junction_level is None else str(junction_level),
        "section1_lengths": bool(section1_lengths),
    }


_CONFIG_KEYS = ("robot", "section_lengths_mm", "levels", "junction_level", "section1_lengths")
_NETWORKS = ("nn1", "nn2", "runtime", "runtime_least_squares")
_METHODS = ("thesis", "least-squares")
_MODES = ("runtime", "thesis", "least-squares")


def _check_config_dict(d: Any, where: str) -> dict:
    expect_keys(d, required=set(_CONFIG_KEYS), optional=set(), where=where)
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
    return config_summary(d["robot"], lengths, levels, junction_level=d["junction_level"],
                          section1_lengths=d["section1_lengths"])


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
        ``{"name": str, "sha256": str}`` per training take.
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
        if self.method not in _METHODS:
            raise InputError(f"`method` must be one of {list(_METHODS)}, got {self.method!r}.")
        object.__setattr__(self, "config", _check_config_dict(self.config, "config"))
        object.__setattr__(self, "training_takes", tuple(dict(t) for t in self.training_takes))
        mw = self.min_weight
        if isinstance(mw, bool) or not isinstance(mw, (int, float)) or not 0.0 < mw < 1.0:
            raise InputError(f"`min_weight` must be a number in (0, 1), got {mw!r}.")
        self._check_networks()

    def _check_networks(self) -> None:
        exc = InputError
        n_rt = 9 if self.config["section1_lengths"] else 6
        expected = {"nn1": (4, 3), "nn2": (4, 3), "runtime": (n_rt, 4),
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
                    + (" (section1_lengths is on)" if name.startswith("runtime") and n_rt == 9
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
        section1_lengths : array_like, shape (n_frames, 3), optional
            Needed if the calibration was trained with them.
        mode : {"runtime", "thesis", "least-squares"}, optional
            ``"runtime"``: the run-time model of the thesis correction; ``"least-squares"``: that
            of the least-squares correction; ``"thesis"``: NN1/NN2 from the moved point and the
            junction parameter ``h`` (needs the tracked junction). Default
            :attr:`default_mode`.
        h : array_like, shape (n_frames,), optional
            Junction parameter for ``mode="thesis"``.

        Returns
        -------
        ndarray, shape (n_frames, 6, 3)
            P0, P1, P4, P5 unchanged; P2, P3 NaN for frames whose inputs are missing (NaN ``h``
            in thesis mode, NaN tip pose in the run-time modes). In ``"runtime"`` mode a frame
            whose predicted junction has ``b_c(h) < min_weight`` keeps its uncorrected points.
        """
        mode = self.default_mode if mode is None else mode
        if mode not in _MODES:
            raise InputError(f"`mode` must be one of {list(_MODES)}, got {mode!r}.")
        cp = _as_control_points(control_points)
        n = cp.shape[0]
        out = cp.copy()
        if mode == "thesis":
            if self.nn1 is None or self.nn2 is None:
                raise InputError("this calibration has no thesis networks (nn1, nn2).")
            if h is None:
                raise InputError("mode 'thesis' needs `h`, the junction parameter of each frame.")
            h = _as_frame_array(h, "h", n, ())
            out[:, 2:4] = np.nan
            feats = thesis_features(cp, h)
            for c, net in ((2, self.nn1), (3, self.nn2)):
                fs = feats[c]
                out[fs.frames, c] = net.predict(fs.inputs)
                other = 5 - c  # the point that is not moved keeps its value
                out[fs.frames, other] = cp[fs.frames, other]
            return out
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
        x = runtime_features(tip, tip_tangent, section1_lengths)
        if x.shape[0] != n:
            raise InputError(f"`tip` must have shape ({n}, 3), got ({x.shape[0]}, 3).")
        y = net.predict(x)
        if mode == "least-squares":
            out[:, 2:4] = cp[:, 2:4] + y.reshape(n, 2, 3)
            return out
        # thesis correction through the predicted junction (see junction_targets)
        h_pred = np.clip(y[:, 0], 0.0, 1.0)
        p_mid = bezier_evaluate(cp, np.nan_to_num(h_pred, nan=0.5)[:, None])[:, 0] + y[:, 1:]
        corrected, _, status = junction_correction(
            cp, h_pred, p_mid, min_weight=self.min_weight,
            return_status=True)
        # A predicted junction too close to an end cannot be reached by a bounded move: keep
        # the uncorrected curve there (missing inputs stay NaN).
        small = status == STATUS_SMALL_WEIGHT
        corrected[small] = cp[small]
        corrected[status == STATUS_MISSING, 2:4] = np.nan
        return corrected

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
        if d["method"] not in _METHODS:
            raise ModelFileError(
                f"{where}.method: expected one of {list(_METHODS)}, got {d['method']!r}."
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
            expect_keys(t, required={"name", "sha256"}, optional=set(),
                         where=f"{where}.training_takes[{i}]")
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

    def to_json(self, path) -> None:
        """Write ``calibration.json`` atomically (temporary sibling file + rename)."""
        write_json_atomic(path, self.to_dict())

    @classmethod
    def from_json(cls, path, *, config_summary: dict | None = None) -> Calibration:
        """Read and validate a calibration file; optionally check it against a run's config."""
        cal = cls.from_dict(read_json(path), where=str(Path(path)))
        if config_summary is not None:
            try:
                cal.check_compatible(config_summary)
            except ModelFileError as exc:
                raise ModelFileError(f"{path}: {exc}") from exc
        return cal


# --------------------------------------------------------------------------------------------
# Training (what `phshape calibrate` calls)
# --------------------------------------------------------------------------------------------


def fit_calibration(control_points, tip, tip_tangent, config: dict, *, p_mid, h=None,
                    level_points=None, section1_lengths=None, method: str = "thesis",
                    training_takes=(), hidden=(10,), seed: int = 0,
                    fractions=(0.70, 0.15, 0.15), n_init: int = 1,
                    min_weight: float = MIN_BERNSTEIN_WEIGHT,
                    closest_h: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None,
                    ls_iterations: int = 30, ls_regularization: float = 1e-3,
                    min_samples: int = 10, **fit_options):
    """Compute the corrections of the training frames and fit every network of a calibration.

    Parameters
    ----------
    control_points : array_like, shape (n_frames, 6, 3)
        Uncorrected quintic PH control points (base frame).
    tip, tip_tangent : array_like, shape (n_frames, 3)
    config : dict
        From :func:`config_summary`.
    p_mid : array_like, shape (n_frames, 3)
        Tracked junction (NaN where not tracked).
    h : array_like, shape (n_frames,), optional
        Junction parameters; default the closest point of the uncorrected curve (thesis 3.8.1).
    level_points : array_like, shape (n_frames, n_levels, 3), optional
        Every tracked level, for the least-squares correction (required if ``method`` is
        ``"least-squares"``; fitted as well whenever given).
    section1_lengths : array_like, shape (n_frames, 3), optional
        Required iff ``config["section1_lengths"]``.
    method : {"thesis", "least-squares"}
    training_takes : sequence of dict
        ``{"name": ..., "sha256": ...}`` (see :func:`phshape.io.atomic.file_sha256`).
    hidden, seed, fractions, n_init, **fit_options
        Passed to :func:`phshape.learn.nn.fit` for every network (the same seed, so the same split
        for the run-time models).
    min_weight : float
        :func:`junction_correction` threshold.
    closest_h : callable, optional
        Closest-point routine (see :func:`least_squares_correction`).
    ls_iterations, ls_regularization : int, float
        ``iterations`` and ``regularization`` of :func:`least_squares_correction`.
    min_samples : int
        A network with fewer usable samples is not fitted (None), and ``info`` says so.

    Returns
    -------
    calibration : Calibration
    fits : dict of str to phshape.learn.nn.FitResult
        Per fitted network (learning curves for the report).
    corrections : dict
        ``"junction"``: (corrected, moved_index, status) of the thesis rule; ``"least_squares"``:
        the :class:`LeastSquaresCorrection` or None.
    """
    from phshape.learn import nn

    if method not in _METHODS:
        raise InputError(f"`method` must be one of {list(_METHODS)}, got {method!r}.")
    config = _check_config_dict(config, "config")
    cp = _as_control_points(control_points)
    n = cp.shape[0]
    p_mid = _as_frame_array(p_mid, "p_mid", n, (3,))
    if closest_h is None:
        closest_h = _default_closest_h()
    if h is None:
        h = np.asarray(closest_h(cp, p_mid[:, None, :]), dtype=float)[:, 0]
    h = _as_frame_array(h, "h", n, ())
    if config["section1_lengths"] and section1_lengths is None:
        raise InputError("the config uses the section-1 lengths: pass `section1_lengths`.")
    if not config["section1_lengths"]:
        section1_lengths = None
    if method == "least-squares" and level_points is None:
        raise InputError("method 'least-squares' needs `level_points`.")

    corrected, moved, status = junction_correction(cp, h, p_mid, min_weight=min_weight,
                                                   return_status=True)
    info: dict = {
        "n_frames": int(n),
        "junction_status_counts": {str(k): int(np.sum(status == k))
                                   for k in (STATUS_OK, STATUS_SMALL_WEIGHT, STATUS_MISSING)},
        "hidden": [int(x) for x in np.atleast_1d(hidden)],
        "seed": int(seed),
        "fractions": [float(x) for x in fractions],
        "skipped": {},
    }
    fits: dict = {}

    def _fit(name, x, y):
        ok = np.all(np.isfinite(x), axis=1) & np.all(np.isfinite(y), axis=1)
        if ok.sum() < min_samples:
            info["skipped"][name] = f"{int(ok.sum())} usable samples (< {min_samples})"
            return None
        res = nn.fit(x[ok], y[ok], hidden, seed=seed, fractions=fractions, n_init=n_init,
                     metadata={"network": name}, **fit_options)
        fits[name] = res
        return res.model

    feats = thesis_features(cp, h, moved, corrected)
    nets = {
        "nn1": _fit("nn1", feats[2].inputs, feats[2].targets),
        "nn2": _fit("nn2", feats[3].inputs, feats[3].targets),
    }
    x_rt = runtime_features(tip, tip_tangent, section1_lengths)
    if x_rt.shape[0] != n:
        raise InputError(f"`tip` must have shape ({n}, 3), got {x_rt.shape}.")
    y_rt = junction_targets(cp, h, p_mid)
    y_rt[status != STATUS_OK] = np.nan
    nets["runtime"] = _fit("runtime", x_rt, y_rt)
    ls = None
    nets["runtime_least_squares"] = None
    if level_points is not None:
        ls = least_squares_correction(cp, level_points, iterations=ls_iterations,
                                      regularization=ls_regularization, closest_h=closest_h)
        info["least_squares"] = {"iterations": int(ls_iterations),
                                 "regularization": float(ls_regularization)}
        y_ls = runtime_targets(cp, ls.control_points)
        y_ls[ls.status != STATUS_OK] = np.nan
        nets["runtime_least_squares"] = _fit("runtime_least_squares", x_rt, y_ls)
    if method == "least-squares" and nets["runtime_least_squares"] is None:
        raise InputError(
            "method 'least-squares': too few frames with tracked levels to fit the run-time model."
        )
    if method == "thesis" and nets["runtime"] is None:
        raise InputError(
            "too few frames with a tracked junction to fit the run-time model "
            f"({info['junction_status_counts']['0']} corrected frames)."
        )
    info["stop_reasons"] = {k: r.stop_reason for k, r in fits.items()}
    info["n_samples"] = {k: r.summary()["n_samples"] for k, r in fits.items()}
    mse = {k: r.summary()["mse"] for k, r in fits.items()}
    cal = Calibration(method=method, config=config, training_takes=tuple(training_takes),
                      mse=mse, info=info, min_weight=min_weight, **nets)
    return cal, fits, {"junction": (corrected, moved, status), "least_squares": ls}
