"""The constant-curvature arc (the classical single-section model).

The circle through ``Ps`` tangent to ``ds`` at ``Ps`` and through ``Pf`` (a straight segment when
``Pf - Ps`` is parallel to ``ds``). With ``D = Pf - Ps``, ``t0 = ds/|ds|``, ``D_perp`` the part of
``D`` normal to ``t0`` and ``n = D_perp/|D_perp|``: curvature ``kappa = 2|D_perp|/|D|^2``,
central angle ``theta = 2 atan2(|D_perp|, D.t0)``, length ``L = theta/kappa`` (``|D|`` when
straight). The curve is parametrised by arc-length fraction ``h``::

    r(h) = Ps + t0 sin(theta h)/kappa + n (1 - cos(theta h))/kappa

evaluated in the form ``Ps + L h (t0 S(theta h) + n C(theta h))`` that stays exact as
``theta -> 0``. The tip tangent ``t0 cos(theta) + n sin(theta)`` generally misses ``df``; the
angle is ``tip_tangent_miss_rad``. Only the direction of ``ds`` is used; ``df`` only for the
miss angle. A tip straight behind the base (``D`` anti-parallel to ``ds``) has no such circle:
status ``"no-solution"``.

``control_points`` stores the rational quadratic Bezier form ``[Ps, P1, Pf]`` with ``P1`` the
intersection of the end tangent lines and ``weights = (1, cos(theta/2), 1)`` (NaN ``P1`` when
``theta = pi``; negative middle weight for ``theta > pi``).
"""

from __future__ import annotations

import numpy as np

from phshape.curves._hermite import prepare_hermite, status_from_reason
from phshape.curves.base import CurveBase, readonly
from phshape.geometry.frames import any_perpendicular

__all__ = ["ArcCurve"]

STRAIGHT_RTOL = 1e-12


class ArcCurve(CurveBase):
    """Circular arcs (or segments), one per frame.

    Attributes
    ----------
    control_points : ndarray, shape (n_frames, 3, 3)
        Rational quadratic Bezier control points (see module docstring).
    weights : ndarray, shape (n_frames, 3)
    radius : ndarray, shape (n_frames,)
        ``inf`` for a straight segment.
    kappa, theta, arc_length : ndarray, shape (n_frames,)
    tip_tangent_miss_rad : ndarray, shape (n_frames,)
    """

    family = "arc"
    _frame_attrs = ("control_points", "weights", "status", "reason", "kappa", "theta",
                    "arc_length", "radius", "tip_tangent_miss_rad", "_ps", "_t0", "_n")

    @classmethod
    def from_hermite(cls, base, base_tangent, tip, tip_tangent, *, tangent_scale="raw",
                     length=None):
        """Build from Hermite data (only the direction of ``base_tangent`` shapes the arc).

        Parameters
        ----------
        base, base_tangent, tip, tip_tangent : array_like, shape (n_frames, 3) or (3,)
        tangent_scale : {"raw", "chord", "length"}
            Validated; it does not change the arc.
        length : array_like, shape (n_frames,), optional

        Returns
        -------
        ArcCurve
        """
        ps, ds, pf, df, reason = prepare_hermite(base, base_tangent, tip, tip_tangent,
                                                 tangent_scale=tangent_scale, length=length)
        status = status_from_reason(reason).astype(object)
        reason = reason.astype(object)
        with np.errstate(invalid="ignore", divide="ignore"):
            t0 = ds / np.linalg.norm(ds, axis=1, keepdims=True)
            dvec = pf - ps
            dd = np.linalg.norm(dvec, axis=1)
            par = np.sum(dvec * t0, axis=1)
            perp = dvec - par[:, None] * t0
            nperp = np.linalg.norm(perp, axis=1)
            straight = nperp <= STRAIGHT_RTOL * dd
            behind = straight & (par <= 0.0)
            nvec = np.where(straight[:, None], any_perpendicular(t0),
                            perp / np.where(straight, 1.0, nperp)[:, None])
            kappa = np.where(straight, 0.0, 2.0 * nperp / dd**2)
            theta = np.where(straight, 0.0, 2.0 * np.arctan2(nperp, par))
            arc_len = np.where(straight, dd, theta / kappa)
            t1 = t0 * np.cos(theta)[:, None] + nvec * np.sin(theta)[:, None]
            tf = df / np.linalg.norm(df, axis=1, keepdims=True)
            miss = np.arctan2(np.linalg.norm(np.cross(t1, tf), axis=1), np.sum(t1 * tf, axis=1))
            # rational quadratic form: P1 = Ps + t0 tan(theta/2)/kappa
            half = np.tan(theta / 2.0)
            p1 = np.where(straight[:, None], 0.5 * (ps + pf),
                          ps + t0 * (half / np.where(straight, 1.0, kappa))[:, None])
            weights = np.stack([np.ones_like(theta), np.cos(theta / 2.0), np.ones_like(theta)], 1)
            radius = 1.0 / kappa
        nosol = (status == "ok") & behind
        status[nosol] = "no-solution"
        reason[nosol] = "`tip` lies straight behind `base` along `base_tangent`: no arc"
        bad = status != "ok"
        obj = object.__new__(cls)
        obj.status = readonly(status.astype(str))
        obj.reason = readonly(reason.astype(str))
        cp = np.stack([ps, p1, pf], axis=1)
        cp[bad] = np.nan
        weights[bad] = np.nan
        for name, val in (("control_points", cp), ("weights", weights)):
            setattr(obj, name, readonly(val))
        for name, val in (("kappa", kappa), ("theta", theta), ("arc_length", arc_len),
                          ("radius", radius), ("tip_tangent_miss_rad", miss)):
            setattr(obj, name, readonly(np.where(bad, np.nan, val)))
        obj._ps = readonly(np.where(bad[:, None], np.nan, ps))
        obj._t0 = readonly(np.where(bad[:, None], np.nan, t0))
        obj._n = readonly(np.where(bad[:, None], np.nan, nvec))
        return obj

    def _eval_at(self, hh, nu):
        th = self.theta[:, None] * hh  # (n, m)
        ln = self.arc_length[:, None]
        t0, nv = self._t0[:, None, :], self._n[:, None, :]
        if nu == 0:
            # S(x) = sin(x)/x, C(x) = (1 - cos x)/x, exact near 0
            with np.errstate(invalid="ignore", divide="ignore"):
                small = np.abs(th) < 1e-4
                x = np.where(small, 1.0, th)
                s_ = np.where(small, 1.0 - th**2 / 6.0, np.sin(x) / x)
                c_ = np.where(small, th / 2.0 - th**3 / 24.0, (1.0 - np.cos(x)) / x)
            return self._ps[:, None, :] + (ln * hh)[..., None] * (
                t0 * s_[..., None] + nv * c_[..., None])
        # d^nu/dh^nu: L theta^(nu-1) times the rotated tangent
        ang = th + (nu - 1) * np.pi / 2.0
        fac = ln * self.theta[:, None] ** (nu - 1)
        return fac[..., None] * (t0 * np.cos(ang)[..., None] + nv * np.sin(ang)[..., None])

    def length(self, n_nodes: int = 64) -> np.ndarray:
        """Exact arc length ``theta R`` (or the chord when straight), shape (n_frames,), mm."""
        return np.array(self.arc_length)

    def bending_energy(self, n_nodes: int = 64) -> np.ndarray:
        """Exact ``int kappa^2 ds = L kappa^2`` (``= L/R^2``), shape (n_frames,)."""
        return self.arc_length * self.kappa**2

    def total_energy(self, n_nodes: int = 64) -> np.ndarray:
        """Same as :meth:`bending_energy` (a plane curve has no torsion), shape (n_frames,)."""
        return self.bending_energy()

    def torsion(self, h) -> np.ndarray:
        """Zero (plane curve), NaN for failed frames, shape (n_frames, n_h)."""
        h = np.atleast_1d(np.asarray(h, dtype=float))
        return np.zeros((self.n_frames, h.shape[0])) + 0.0 * self.kappa[:, None]
