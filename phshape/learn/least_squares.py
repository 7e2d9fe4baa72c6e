"""The least-squares junction correction: move P2 and P3 so the curve fits every tracked level.

A variant of the thesis's one-point rule (:mod:`phshape.learn.correction`): instead of passing
exactly through the junction, the quintic's two middle control points are fitted to all tracked
levels at once (see :func:`least_squares_correction`). Same conventions and status codes as
:mod:`phshape.learn.correction`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from phshape.errors import InputError
from phshape.geometry.bezier import bernstein, bezier_evaluate
from phshape.learn.correction import (
    DEGREE,
    STATUS_MISSING,
    STATUS_OK,
    as_control_points,
    as_frame_array,
    closest_parameters,
    sq_distance,
)

__all__ = ["LeastSquaresCorrection", "least_squares_correction"]

#: Proximal weight toward the current P2, P3 in the least-squares block step: keeps the 2 x 2
#: normal equations well conditioned when ``regularization`` is tiny and a frame has one level.
_PROX = 1e-9
_FIXED = np.array([0, 1, 4, 5])
_EYE2, _EYE3, _EYE6 = np.eye(2), np.eye(3), np.eye(6)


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


class _LevelFit:
    """The per-frame problem: levels ``q`` (zeros where missing), the weight and the start."""

    def __init__(self, cp: np.ndarray, q: np.ndarray, lam: float, closest_h) -> None:
        n = cp.shape[0]
        self.bad_frames = ~np.all(np.isfinite(cp), axis=(1, 2))  # failed reconstructions
        self.valid = np.all(np.isfinite(q), axis=-1) & ~self.bad_frames[:, None]  # (n, m)
        self.q = q
        self.q0 = np.where(self.valid[..., None], q, 0.0)
        self.lam = lam
        self.closest_h = closest_h
        self.cp0 = np.where(self.bad_frames[:, None, None], 0.0, cp)
        self.x_orig = self.cp0[:, 2:4].copy()  # (n, 2, 3)
        self.n = n

    def start_h(self, h_levels) -> np.ndarray:
        if h_levels is None:
            h = np.asarray(self.closest_h(self.cp0, self.q), dtype=float)
        else:
            h = as_frame_array(h_levels, "h_levels", self.n, (self.q.shape[1],))
            if np.any(self.valid & ~((h >= 0) & (h <= 1))):
                raise InputError("`h_levels` must lie in [0, 1] for every tracked level.")
        return np.where(self.valid, np.clip(np.nan_to_num(h, nan=0.5), 0.0, 1.0), 0.5)

    def sq_distance(self, cp: np.ndarray, h: np.ndarray) -> np.ndarray:
        return np.where(self.valid, sq_distance(cp, h, self.q0), 0.0)  # (n, m)

    def objective(self, cp: np.ndarray, d: np.ndarray) -> np.ndarray:
        return d.sum(axis=1) + self.lam * np.sum((cp[:, 2:4] - self.x_orig) ** 2, axis=(1, 2))

    def refit_h(self, cp_new: np.ndarray, h_prev: np.ndarray):
        """(a) closest-point parameters on a new curve; keep the previous h if it is closer."""
        h_try = np.asarray(self.closest_h(cp_new, self.q), dtype=float)
        h_try = np.where(self.valid, np.clip(np.nan_to_num(h_try, nan=0.5), 0.0, 1.0), 0.5)
        d_old = self.sq_distance(cp_new, h_prev)
        d_try = self.sq_distance(cp_new, h_try)
        closer = d_try <= d_old
        return np.where(closer, h_try, h_prev), np.where(closer, d_try, d_old)

    def block_step(self, cp: np.ndarray, b: np.ndarray) -> np.ndarray:
        """(b) point-to-point linear least squares for P2, P3 at fixed h.

        A block-coordinate step of J (the tiny proximal term only conditions the solve), so J
        cannot increase.
        """
        a = b[..., 2:4]  # (n, m, 2): weights of P2, P3 at each level
        t = self.q0 - np.einsum("nmk,nkd->nmd", b[..., _FIXED], cp[:, _FIXED])
        normal = np.einsum("nmi,nmj->nij", a, a) + (self.lam + _PROX) * _EYE2
        rhs = np.einsum("nmi,nmd->nid", a, t) + self.lam * self.x_orig + _PROX * cp[:, 2:4]
        out = cp.copy()
        out[:, 2:4] = np.linalg.solve(normal, rhs)
        return out

    def gauss_newton_step(self, cp: np.ndarray, h: np.ndarray, b: np.ndarray,
                          mu: np.ndarray) -> np.ndarray:
        """(b') damped point-to-plane Gauss-Newton step on the distance with h eliminated.

        To first order only the part of a move normal to the curve changes a level's distance.
        Plain alternation converges slowly when moving P2, P3 mostly slides the curve along
        itself; this step converges fast and is only taken where it lowers J.
        """
        n = self.n
        a = b[..., 2:4]
        e = np.where(self.valid[..., None], self.q0 - bezier_evaluate(cp, h), 0.0)  # (n, m, 3)
        tan = bezier_evaluate(cp, h, 1)
        tn = np.linalg.norm(tan, axis=-1, keepdims=True)
        tan = np.divide(tan, tn, out=np.zeros_like(tan), where=tn > 0)
        interior = ((h > 0.0) & (h < 1.0))[..., None, None]
        proj = _EYE3 - np.where(interior, np.einsum("nmd,nme->nmde", tan, tan), 0.0)
        big = (np.einsum("nmi,nmk,nmde->nidke", a, a, proj).reshape(n, 6, 6)
               + (self.lam + mu)[:, None, None] * _EYE6)
        rhs6 = (np.einsum("nmi,nmde,nme->nid", a, proj, e)
                + self.lam * (self.x_orig - cp[:, 2:4])).reshape(n, 6, 1)
        out = cp.copy()
        out[:, 2:4] += np.linalg.solve(big, rhs6).reshape(n, 2, 3)
        return out


def _pick(use_gn, use_pp, gn, pp, cur):
    """Per frame: the Gauss-Newton candidate, else the block step, else no change."""
    shape = (-1,) + (1,) * (np.ndim(cur) - 1)
    return np.where(use_gn.reshape(shape), gn, np.where(use_pp.reshape(shape), pp, cur))


def _as_levels(level_points, n: int) -> np.ndarray:
    q = np.asarray(level_points, dtype=float)
    if q.ndim == 2:
        q = q[None]
    if q.ndim != 3 or q.shape[0] != n or q.shape[2] != 3:
        raise InputError(
            f"`level_points` must have shape (n_frames, n_levels, 3) with n_frames = {n}, "
            f"got {np.shape(level_points)}."
        )
    return q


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
        Closest-point routine; default :func:`phshape.learn.correction.closest_parameters` (the
        curves' closest point).

    Returns
    -------
    LeastSquaresCorrection
    """
    cp_in = as_control_points(control_points)
    q = _as_levels(level_points, cp_in.shape[0])
    if regularization <= 0:
        raise InputError(f"`regularization` must be > 0, got {regularization!r}.")
    prob = _LevelFit(cp_in, q, float(regularization), closest_h or closest_parameters)
    cp = prob.cp0
    h = prob.start_h(h_levels)
    d = prob.sq_distance(cp, h)
    hist_d = [d.sum(axis=1)]
    hist_j = [prob.objective(cp, d)]
    mu = np.full(prob.n, 1e-4)
    for _ in range(int(iterations)):
        b = bernstein(h, DEGREE) * prob.valid[..., None]  # (n, m, 6); missing levels add nothing
        cp_pp = prob.block_step(cp, b)
        h_pp, d_pp = prob.refit_h(cp_pp, h)
        j_pp = prob.objective(cp_pp, d_pp)
        cp_gn = prob.gauss_newton_step(cp, h, b, mu)
        h_gn, d_gn = prob.refit_h(cp_gn, h)
        j_gn = prob.objective(cp_gn, d_gn)
        use_gn = (j_gn <= j_pp) & (j_gn <= hist_j[-1])
        use_pp = ~use_gn & (j_pp <= hist_j[-1])
        # Levenberg-Marquardt damping of the Gauss-Newton step, adapted per frame.
        mu = np.where(use_gn, np.maximum(mu / 10.0, 1e-12), np.minimum(mu * 10.0, 1e2))
        cp = _pick(use_gn, use_pp, cp_gn, cp_pp, cp)
        h = _pick(use_gn, use_pp, h_gn, h_pp, h)
        d = _pick(use_gn, use_pp, d_gn, d_pp, d)
        hist_j.append(_pick(use_gn, use_pp, j_gn, j_pp, hist_j[-1]))
        hist_d.append(d.sum(axis=1))
        if np.all(hist_j[-2] - hist_j[-1] <= tol * np.maximum(hist_j[0], 1e-300)):
            break

    valid = prob.valid
    n_levels = valid.sum(axis=1)
    status = np.where(n_levels > 0, STATUS_OK, STATUS_MISSING)
    cp = np.where(prob.bad_frames[:, None, None], cp_in, cp)
    return LeastSquaresCorrection(
        control_points=cp, h=np.where(valid, h, np.nan), sq_distance=np.array(hist_d),
        objective=np.array(hist_j), n_levels=n_levels, status=status,
        distance=np.where(valid, np.sqrt(prob.sq_distance(cp, h)), np.nan),
    )
