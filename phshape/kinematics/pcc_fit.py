"""PCC-NR that fits the whole tracked pose (:func:`pcc_ik_fit`): tip position, tip direction,
optionally the tip twist, and the tracked junctions, by weighted least squares
(Levenberg-Marquardt) over the 3N arc parameters of N chained constant-curvature sections
(:mod:`phshape.kinematics.cc`; the exact-equation solvers are :mod:`phshape.kinematics.pcc_nr`).
The weights' defaults and their measured effect: :data:`DIRECTION_WEIGHT_FIT`,
:data:`FIT_REGULARISATION`.
"""

from __future__ import annotations

import warnings

import numpy as np

from phshape.arrays import as_points
from phshape.errors import ConvergenceWarning, InputError
from phshape.kinematics.cc import ArcChain, arc_length_matrix, straight_arcs
from phshape.kinematics.pcc_nr import (
    PCCSectionsIKResult,
    column_bounds,
    orthonormal_pair,
    unit_tangents,
)
from phshape.kinematics.tubes import as_arm

__all__ = ["DIRECTION_WEIGHT_FIT", "FIT_REGULARISATION", "pcc_ik_fit"]

#: the lever of the tip direction over a section (a 0.01 rad error of a 100 mm section moves its
#: end by about 1 mm); tests/kinematics/test_pcc_fit.py measures the error for 30..1000 mm/rad.
DIRECTION_WEIGHT_FIT = 100.0
#: Regularisation toward the straight pose (weight of |L - L_straight|², mm² of the length
#: table, against the squared residual in mm²): it picks, among the poses an underdetermined fit
#: (few tracked bodies) cannot tell apart, the one nearest the straight pose, and keeps the
#: Levenberg-Marquardt steps along that solution set well conditioned (1e-8 left such frames
#: unconverged after 200 iterations). Its bias on a well-determined fit is about
#: ``FIT_REGULARISATION * |L - L_straight| / s_min^2`` (``s_min`` the smallest singular value of
#: the weighted residual's Jacobian in mm of lengths): measured on model-made poses at most
#: 5e-3 mm (tests/kinematics/test_pcc_fit.py) and 1e-2 mm on the CBHA trajectory of
#: benchmarks/kinematics.py (+-25 mm per section); an underdetermined frame misses its targets
#: by about as much.
FIT_REGULARISATION = 1e-4


class _PoseResidual:
    """Weighted residual of the tracked pose (rows: tip 3, direction 2, junctions 3 each,
    regularisation p), of arc parameters in coordinates ``y = C x``."""

    def __init__(self, chain: ArcChain, tip, tangent, junctions, weight, junction_weight,
                 reg, y_ref, tip_x=None, twist_weight=0.0):
        self.chain, self.tip, self.t = chain, tip, tangent
        self.x, self.wt = tip_x, twist_weight
        self.w, self.wj = weight, junction_weight
        self.sreg, self.y_ref = np.sqrt(reg), y_ref
        if tangent is not None:
            self.a, self.b = orthonormal_pair(tangent)
        self.has_j = junctions is not None
        if self.has_j:
            self.jmask = np.all(np.isfinite(junctions), axis=-1)  # (n, N-1)
            self.jt = np.where(self.jmask[..., None], junctions, 0.0)

    def subset(self, idx):
        new = object.__new__(_PoseResidual)
        new.__dict__.update(self.__dict__)
        new.tip = self.tip[idx]
        if self.t is not None:
            new.t, new.a, new.b = self.t[idx], self.a[idx], self.b[idx]
        if self.x is not None:
            new.x = self.x[idx]
        if self.has_j:
            new.jmask, new.jt = self.jmask[idx], self.jt[idx]
        return new

    def __call__(self, y):
        """``y`` (..., n, p) -> residual (..., n, m)."""
        tip, rot, ends = self.chain(y)
        parts = [tip - self.tip]
        if self.t is not None:
            t = rot[..., :, 2]
            # as pcc_nr's residual: 2 tan(alpha/2) along the error direction, zero only at t = t*
            cos = np.einsum("...i,...i->...", t, self.t)
            scale = 2.0 / np.maximum(1.0 + cos, 1e-6)
            parts.append(self.w * scale[..., None] * np.stack(
                [np.einsum("...i,...i->...", t, self.a), np.einsum("...i,...i->...", t, self.b)],
                axis=-1))
        if self.x is not None:
            # twist about the model's tip tangent: the tracked x axis projected normal to it,
            # against the model's; 2 tan(angle/2) as for the direction
            tm, xm = rot[..., :, 2], rot[..., :, 0]
            xp = self.x - np.einsum("...i,...i->...", self.x, tm)[..., None] * tm
            xn = np.linalg.norm(xp, axis=-1)
            sn = np.einsum("...i,...i->...", tm, np.cross(xm, xp)) / np.maximum(xn, 1e-12)
            cs = np.einsum("...i,...i->...", xm, xp) / np.maximum(xn, 1e-12)
            parts.append((self.wt * 2.0 * sn / np.maximum(1.0 + cs, 1e-6))[..., None])
        if self.has_j:
            d = (ends[..., :-1, :] - self.jt) * self.jmask[..., None]
            parts.append(self.wj * d.reshape(d.shape[:-2] + (-1,)))
        parts.append(self.sreg * (y - self.y_ref))
        return np.concatenate(parts, axis=-1)


def _lm_batch(res: _PoseResidual, y0, *, max_iter, fd_step, tol, max_step):
    """Levenberg-Marquardt on ``|res(y)|²`` for all frames at once (central-difference Jacobian).

    Steps are capped at ``max_step`` (mm of the length table): from the straight start an
    uncapped Gauss-Newton step can jump to a far, many-times-curled arc with a small residual.

    Returns y (n, p), the residual (n, m), iterations (n,), converged (n,): the relative cost
    decrease of the last accepted step below ``tol`` (a stationary point of the cost).
    """
    n, p = y0.shape
    y = y0.copy()
    r = res(y[None])[0]
    cost = np.sum(r * r, axis=1)
    mu = np.full(n, 1e-3)
    iters = np.zeros(n, dtype=int)
    converged = np.zeros(n, dtype=bool)
    active = np.ones(n, dtype=bool)
    eye = np.eye(p)
    for _ in range(max_iter):
        idx = np.flatnonzero(active)
        if idx.size == 0:
            break
        sub = res.subset(idx)
        ya, ra = y[idx], r[idx]
        pert = fd_step * eye[:, None, :]
        f = sub(np.concatenate([ya[None] + pert, ya[None] - pert], axis=0))
        jac = np.moveaxis((f[:p] - f[p:]) / (2.0 * fd_step), 0, -1)  # (K, m, p)
        jtj = np.einsum("kmi,kmj->kij", jac, jac)
        g = np.einsum("kmi,km->ki", jac, ra)
        diag = np.einsum("kii->ki", jtj)
        step = -np.linalg.solve(jtj + (mu[idx, None] * (diag + 1e-12))[..., None] * eye,
                                g[..., None])[..., 0]
        norm = np.linalg.norm(step, axis=1)
        step *= np.minimum(1.0, max_step / np.maximum(norm, 1e-300))[:, None]
        yt = ya + step
        rt = sub(yt[None])[0]
        ct = np.sum(rt * rt, axis=1)
        ok = ct < cost[idx]
        rel = np.where(ok, (cost[idx] - ct) / np.maximum(cost[idx], 1e-300), np.inf)
        y[idx] = np.where(ok[:, None], yt, ya)
        r[idx] = np.where(ok[:, None], rt, ra)
        cost[idx] = np.where(ok, ct, cost[idx])
        mu[idx] = np.where(ok, np.maximum(mu[idx] / 3.0, 1e-12), mu[idx] * 8.0)
        iters[idx] += 1
        small = np.linalg.norm(step, axis=1) < 1e-10 * (1.0 + np.linalg.norm(ya, axis=1))
        done = (ok & (rel < tol)) | small | (mu[idx] > 1e12)
        converged[idx] = converged[idx] | (ok & (rel < tol)) | small
        active[idx[done]] = False
    return y, r, iters, converged


def pcc_ik_fit(
    tip,
    tip_tangent=None,
    junctions=None,
    *,
    arm,
    tip_x=None,
    direction_weight: float = DIRECTION_WEIGHT_FIT,
    twist_weight: float | None = None,
    junction_weight: float = 1.0,
    regularisation: float = FIT_REGULARISATION,
    max_iter: int = 200,
    fd_step: float = 1e-6,
    tol: float = 1e-12,
    max_step: float = 10.0,
) -> PCCSectionsIKResult:
    """PCC-NR that fits the whole tracked pose: tip position, tip direction, tracked junctions.

    Weighted least squares over the ``3N`` arc parameters (N chained constant-curvature
    sections, the model of :func:`~phshape.kinematics.pcc_nr.pcc_ik_sections`; the CBHA is
    ``N = 2`` with its six lengths ``L1_a`` = section 1, ``L2_a`` = base to tip)::

        min |tip(x) - tip*|² + direction_weight² |d(t(x), t*)|² + junction_weight² Σ_k
            |end_k(x) - J_k*|² + regularisation |A (x - x_straight)|²

    with ``d`` the 2-vector ``2 tan(alpha/2)`` along the direction error (``alpha`` the angle
    between the model's and the tracked tip tangent; ``≈ alpha`` for small errors), ``end_k`` the
    backbone point at the end of section ``k``, ``A`` the length-table matrix (so the last term
    is in mm² of the actuator lengths). Junctions that are NaN (untracked) drop out frame by
    frame. The tip twist is not fitted: the no-twist chained model's twist follows from the
    other terms (``pcc_ik_nr``'s note for two sections). Solved by Levenberg-Marquardt from the
    straight pose, all frames at once. Actuator length bounds are not imposed; ``at_bound``
    reports frames whose lengths leave them (status ``"outside-bounds"``).

    Parameters
    ----------
    tip : array_like, shape (n_frames, 3)
        Tracked tip in the base frame (mm).
    tip_tangent : array_like, shape (n_frames, 3), optional
        Tracked tip direction (normalised here).
    junctions : array_like, shape (n_frames, N - 1, 3), optional
        Tracked section ends in the base frame (mm), NaN where untracked.
    arm : ArmGeometry or config
    direction_weight : float
        mm per radian (:data:`DIRECTION_WEIGHT_FIT`).
    junction_weight : float
        Weight of a junction's position error relative to the tip's.
    regularisation, max_iter, fd_step, tol, max_step :
        Pull toward the straight pose (mm⁻² scale), iteration cap, central-difference step,
        relative cost decrease that ends the iteration, step cap (mm of the length table).

    Returns
    -------
    PCCSectionsIKResult
        ``residual`` is the norm of the weighted residual (mm); ``converged`` a stationary
        point was reached.
    """
    arm = as_arm(arm)
    tip = as_points(tip, "tip", allow_nan=True)
    n = tip.shape[0]
    valid = np.all(np.isfinite(tip), axis=1)
    tangent, valid = unit_tangents(tip_tangent, n, valid)
    nj = arm.n_sections - 1
    if junctions is not None:
        junctions = np.asarray(junctions, dtype=float)
        if junctions.ndim == 2 and nj == 1:
            junctions = junctions[:, None, :]
        if junctions.shape != (n, nj, 3):
            raise InputError(f"`junctions` must have shape ({n}, {nj}, 3), got "
                             f"{np.shape(junctions)}.")
    amat = arc_length_matrix(arm)
    coords = np.linalg.qr(amat, mode="r")
    x_ref = straight_arcs(arm)
    y_ref = coords @ x_ref
    xt = None
    if tip_x is not None:
        if tangent is None:
            raise InputError("`tip_x` (the tip twist) needs `tip_tangent`.")
        xt = as_points(tip_x, "tip_x", n_frames=n, allow_nan=True)
        xn = np.linalg.norm(xt, axis=1)
        valid = valid & np.isfinite(xn) & (xn > 1e-12)
        xt = np.where(valid[:, None], xt / np.where(valid, xn, 1.0)[:, None], [1.0, 0.0, 0.0])
    tw = float(direction_weight if twist_weight is None else twist_weight)
    res = _PoseResidual(ArcChain(arm.n_sections, coords), np.where(valid[:, None], tip, 0.0),
                        tangent, junctions, float(direction_weight), float(junction_weight),
                        float(regularisation), y_ref, xt, tw)
    y0 = np.repeat(y_ref[None], n, 0)
    y, r, iters, converged = _lm_batch(res, y0, max_iter=max_iter, fd_step=fd_step, tol=tol,
                                       max_step=max_step)
    x = y @ np.linalg.inv(coords).T
    lengths = x @ amat.T
    lo, hi = column_bounds(arm)
    outside = valid & np.any((lengths < lo - 1e-6) | (hi + 1e-6 < lengths), axis=1)
    converged = valid & converged
    status = np.where(~valid, "invalid-input", np.where(
        ~converged, "not-converged", np.where(outside, "outside-bounds", "ok"))).astype(str)
    x = np.where(valid[:, None], x, np.nan)
    lengths = np.where(valid[:, None], lengths, np.nan)
    tip_fk = ArcChain(arm.n_sections)(np.nan_to_num(x))[0]
    tip_fk[~valid] = np.nan
    n_bad = int(np.count_nonzero(status == "not-converged"))
    if n_bad:
        warnings.warn(f"pcc_ik_fit: {n_bad} of {n} frames did not converge.",
                      ConvergenceWarning, stacklevel=2)
    return PCCSectionsIKResult(
        lengths=lengths,
        columns=arm.columns,
        arcs=x,
        tip=tip_fk,
        position_error=np.where(valid, np.linalg.norm(tip_fk - tip, axis=1), np.nan),
        residual=np.where(valid, np.linalg.norm(r, axis=1), np.nan),
        iterations=iters,
        converged=converged,
        at_bound=outside,
        status=status,
    )
