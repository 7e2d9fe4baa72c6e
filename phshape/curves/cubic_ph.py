"""The genuine spatial PH cubic G1 Hermite interpolant (docs/ph_math.md §4.2).

Only the tangent *directions* are used (the speeds ``alpha``, ``beta`` are the unknowns), so
``tangent_scale`` has no effect on the shape. The quadratic has 0, 1 or 2 admissible roots
(``alpha, beta > 0``); the one of lower bending energy is chosen, and a frame without one gets
status ``"no-solution"`` (never a silent fallback). A discriminant within ``DISC_RTOL = 1e-12`` of zero
(relative to the size of its terms) counts as zero, so the double root of [1] case 1 is kept
(and not split in two by rounding); a genuine root pair closer than that is merged, with a
relative error of about 1e-6 in the speeds.
Parallel tangents (``t0 = t1``) admit only the straight line (``tip - base`` along ``t0``,
built with ``alpha = beta = |tip - base|``); anti-parallel tangents give ``"no-solution"``.
"""

from __future__ import annotations

import numpy as np

from phshape.curves._hermite import prepare_hermite, status_from_reason
from phshape.curves.base import BezierCurve

__all__ = ["CubicPHCurve", "cubic_ph_speeds"]

DISC_RTOL = 1e-12
PARALLEL_TOL = 1e-12


def cubic_ph_speeds(ps, t0, pf, t1):
    """Both candidate end speeds of the G1 PH cubic (docs/ph_math.md §4.2).

    Parameters
    ----------
    ps, pf : ndarray, shape (n_frames, 3)
    t0, t1 : ndarray, shape (n_frames, 3)
        Unit tangents.

    Returns
    -------
    alpha, beta : ndarray, shape (n_frames, 2)
        NaN where a root is not real or not admissible (``alpha, beta > 0``).
    """
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        d3 = 3.0 * (pf - ps)
        c = np.sum(t0 * t1, axis=-1)
        sp = t0 + t1
        sm = t0 - t1
        nsp = np.linalg.norm(sp, axis=-1)
        nsm = np.linalg.norm(sm, axis=-1)
        big_c = nsp / 2.0
        big_s = nsm / 2.0
        bhat = sp / nsp[:, None]
        cr = np.cross(t0, t1)
        zhat = cr / np.linalg.norm(cr, axis=-1, keepdims=True)
        dd = np.sum(d3 * sm, axis=-1) / (1.0 - c)  # (33): alpha - beta = D
        p = np.sum(d3 * bhat, axis=-1)
        q = np.sum(d3 * zhat, axis=-1) ** 2 / big_s**2
        a2 = big_c**2 - 0.25  # (34): a2 s^2 + a1 s + a0 = 0
        a1 = -2.0 * p * big_c
        a0 = p**2 + q + dd**2 / 4.0
        disc = a1**2 - 4.0 * a2 * a0
        tol = DISC_RTOL * (a1**2 + np.abs(4.0 * a2 * a0))
        disc = np.where(np.abs(disc) <= tol, 0.0, disc)
        root = np.sqrt(disc)  # NaN when negative
        # numerically stable roots; a2 -> 0 (tangents at 120 deg) leaves the linear root a0/qq
        sgn = np.where(a1 >= 0.0, 1.0, -1.0)
        qq = -0.5 * (a1 + sgn * root)
        s1 = qq / a2
        s2 = a0 / qq
        s = np.stack([s1, s2], axis=-1)
        alpha = (s + dd[:, None]) / 2.0
        beta = (s - dd[:, None]) / 2.0
        good = np.isfinite(alpha) & np.isfinite(beta) & (alpha > 0.0) & (beta > 0.0)
        # a double root shows up twice; keep one copy
        dup = np.isclose(s[:, 0], s[:, 1], rtol=1e-12, atol=0.0)
        good[:, 1] &= ~dup
    return np.where(good, alpha, np.nan), np.where(good, beta, np.nan)


class CubicPHCurve(BezierCurve):
    """Spatial PH cubic through the end points with the given end tangent directions.

    Attributes
    ----------
    control_points : ndarray, shape (n_frames, 4, 3)
    alpha, beta : ndarray, shape (n_frames,)
        End speeds ``|r'(0)|``, ``|r'(1)|`` of the chosen root.
    n_solutions : ndarray of int, shape (n_frames,)
        Number of admissible roots (0, 1 or 2).
    """

    family = "cubic-ph"
    reference_rank = 2
    _frame_attrs = ("control_points", "status", "reason", "alpha", "beta", "n_solutions")

    @classmethod
    def from_hermite(cls, base, base_tangent, tip, tip_tangent, *, tangent_scale="raw",
                     length=None):
        """Build from Hermite data (tangent directions only; see the module docstring).

        Parameters
        ----------
        base, base_tangent, tip, tip_tangent : array_like, shape (n_frames, 3) or (3,)
        tangent_scale : {"raw", "chord", "length"}
            Validated, but only directions are used.
        length : array_like, shape (n_frames,), optional

        Returns
        -------
        CubicPHCurve
        """
        ps, ds, pf, df, reason = prepare_hermite(base, base_tangent, tip, tip_tangent,
                                                 tangent_scale=tangent_scale, length=length)
        status = status_from_reason(reason).astype(object)
        with np.errstate(invalid="ignore", divide="ignore"):
            t0 = ds / np.linalg.norm(ds, axis=1, keepdims=True)
            t1 = df / np.linalg.norm(df, axis=1, keepdims=True)
            alpha, beta = cubic_ph_speeds(ps, t0, pf, t1)
            # parallel tangents: only the straight line, when tip - base runs along t0
            dp = pf - ps
            chord = np.linalg.norm(dp, axis=1)
            par = np.linalg.norm(np.cross(t0, t1), axis=1) <= PARALLEL_TOL
            same = par & (np.sum(t0 * t1, axis=1) > 0)
            line = same & (np.linalg.norm(np.cross(dp, t0), axis=1) <= PARALLEL_TOL * chord) & (
                np.sum(dp * t0, axis=1) > 0)
            alpha[par] = np.nan
            beta[par] = np.nan
            alpha[line, 0] = chord[line]
            beta[line, 0] = chord[line]
            cps = np.stack(
                [
                    np.stack([ps, ps + alpha[:, k, None] * t0 / 3.0,
                              pf - beta[:, k, None] * t1 / 3.0, pf], axis=1)
                    for k in range(2)
                ],
                axis=1,
            )  # (n, 2, 4, 3)
        n = ps.shape[0]
        n_sol = np.sum(np.isfinite(alpha), axis=1)
        # 24 nodes are plenty to rank the two roots; the reported energy uses 64
        energy = BezierCurve(cps.reshape(2 * n, 4, 3)).bending_energy(24).reshape(n, 2)
        energy = np.where(np.isfinite(energy), energy, np.inf)
        pick = np.argmin(energy, axis=1)
        rows = np.arange(n)
        cp = cps[rows, pick]
        a, b = alpha[rows, pick], beta[rows, pick]
        nosol = (status == "ok") & (n_sol == 0)
        status[nosol] = "no-solution"
        reason = reason.astype(object)
        reason[nosol] = "no admissible PH cubic for these end tangents (docs/ph_math.md §4.2)"
        cp[status != "ok"] = np.nan
        obj = cls(cp, status=status.astype(str), reason=reason.astype(str))
        obj.alpha = np.where(status == "ok", a, np.nan)
        obj.beta = np.where(status == "ok", b, np.nan)
        obj.n_solutions = n_sol
        return obj
