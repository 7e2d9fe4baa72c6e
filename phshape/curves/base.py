"""Shared curve machinery: the numeric protocol every family offers, and generic Bezier curves.

Conventions: parameters ``h`` in [0, 1] are shared by all frames (1-D); points are
``(n_frames, 3)``, samples ``(n_frames, n_h, 3)``, control points ``(n_frames, k + 1, 3)``,
per-frame scalars ``(n_frames,)``; millimetres. Frames whose status is not ``"ok"`` hold NaN
control points and give NaN everywhere; the batch never raises because of them.

Torsion is defined as 0 where the curve is locally straight, i.e. where
``|r' x r''| <= STRAIGHT_TOL * |r'| |r''|`` (the sine of the angle between the first and second
derivative is below ``STRAIGHT_TOL = 1e-8``), including ``r'' = 0``.
"""

from __future__ import annotations

import copy
from collections import namedtuple
from collections.abc import Mapping, Sequence

import numpy as np

from phshape.arrays import as_h
from phshape.errors import InputError
from phshape.geometry.bezier import bezier_evaluate, derivative_control_points
from phshape.geometry.frames import any_perpendicular, double_reflection
from phshape.geometry.quadrature import gauss_legendre

__all__ = ["CurveBase", "BezierCurve", "ClosestPoint", "STRAIGHT_TOL", "readonly"]

STRAIGHT_TOL = 1e-8

ClosestPoint = namedtuple("ClosestPoint", ["h", "point", "distance"])
ClosestPoint.__doc__ = """Closest points on each frame's curve.

h : ndarray, shape (n_frames, m)         parameter of the closest point
point : ndarray, shape (n_frames, m, 3)  the closest point, mm
distance : ndarray, shape (n_frames, m)  Euclidean distance, mm
"""


def readonly(arr):
    """A contiguous, read-only copy (or view) of ``arr``: curves are frozen value objects."""
    arr = np.ascontiguousarray(arr)
    arr.setflags(write=False)
    return arr


class CurveBase:
    """Numeric protocol shared by all families (subclasses implement ``_eval_at``).

    Attributes
    ----------
    family : str
        Registry key.
    status : ndarray of str, shape (n_frames,)
        ``"ok"``, ``"no-solution"`` or ``"invalid-input"``.
    reason : ndarray of str, shape (n_frames,)
        Empty for ``"ok"`` frames, otherwise a one-line explanation naming the argument.
    """

    family = "curve"
    #: names of per-frame array attributes (sliced by :meth:`take`)
    _frame_attrs: tuple[str, ...] = ("status", "reason")
    #: The keyword options of :meth:`from_hermite` the family accepts besides ``tangent_scale``
    #: and ``length``, with their defaults (None: not passed unless given). A family declares
    #: its own (as SciPy's solvers do); :meth:`hermite_options` checks and fills them.
    OPTIONS: Mapping[str, object] = {}
    #: Preference of the family as the reference curve of a comparison (the posture figure's
    #: best / worst postures): lowest first; None: never preferred (the first curve then).
    reference_rank: int | None = None

    @classmethod
    def hermite_options(cls, given: Mapping[str, object], *, strict: bool = True) -> dict:
        """The keyword options of :meth:`from_hermite` from ``given`` (name -> value).

        Declared options (:attr:`OPTIONS`) take their value from ``given`` when it is not
        None, else their default (defaults of None are left out). ``strict``: an option the
        family does not declare is an :class:`~phshape.errors.InputError` listing the valid
        ones; else it is ignored (a pool of shared options, such as the CLI's ``--selection``,
        of which each family takes its own).
        """
        extra = sorted(set(given) - set(cls.OPTIONS))
        if strict and extra:
            valid = ", ".join(cls.OPTIONS) or "none"
            raise InputError(f"curve family {cls.family!r}: unknown option(s) "
                             f"{', '.join(extra)}; valid options: {valid}.")
        out = {k: d for k, d in cls.OPTIONS.items() if d is not None}
        out.update({k: v for k, v in given.items() if k in cls.OPTIONS and v is not None})
        return out

    @classmethod
    def concat(cls, parts: Sequence[CurveBase]) -> CurveBase:
        """One batch over the frames of ``parts`` (one family, built with the same options),
        in order.

        Per-frame attributes are the arrays whose first axis is each part's ``n_frames``; the
        rest (family, options) is the first part's.
        """
        if not parts:
            raise InputError("concat: no curves given.")
        first = parts[0]
        if len(parts) == 1:
            return first
        if any(type(c) is not type(first) for c in parts):
            raise InputError("concat: the curves are not of one family: "
                             f"{sorted({type(c).__name__ for c in parts})}.")
        sizes = [int(c.n_frames) for c in parts]
        new = copy.copy(first)
        for name in first.__dict__:
            vals = [c.__dict__.get(name) for c in parts]
            if all(isinstance(v, np.ndarray) and v.ndim >= 1 and v.shape[0] == k
                   for v, k in zip(vals, sizes)):
                val = np.concatenate(vals, axis=0)
                val.setflags(write=False)
                new.__dict__[name] = val
        return new

    # -- subclasses --------------------------------------------------------------------------
    def _eval_at(self, hh: np.ndarray, nu: int) -> np.ndarray:
        """Derivative ``nu`` at per-frame parameters ``hh`` (n_frames, m) -> (n_frames, m, 3)."""
        raise NotImplementedError

    # -- protocol ----------------------------------------------------------------------------
    @property
    def n_frames(self) -> int:
        """Number of frames."""
        return int(self.status.shape[0])

    @property
    def ok(self) -> np.ndarray:
        """Boolean mask of frames with status ``"ok"``, shape (n_frames,)."""
        return self.status == "ok"

    def evaluate(self, h, nu: int = 0) -> np.ndarray:
        """Points (``nu = 0``) or derivatives with respect to ``h``.

        Parameters
        ----------
        h : array_like, shape (n_h,)
            Parameters shared by all frames.
        nu : int
            Derivative order.

        Returns
        -------
        ndarray, shape (n_frames, n_h, 3)
        """
        h = as_h(h)
        if int(nu) != nu or nu < 0:
            raise InputError(f"`nu` must be a non-negative integer, got {nu!r}.")
        hh = np.broadcast_to(h, (self.n_frames, h.shape[0]))
        return self._eval_at(hh, int(nu))

    def _derivs(self, h):
        return self.evaluate(h, 1), self.evaluate(h, 2), self.evaluate(h, 3)

    @staticmethod
    def _kappa_tau(d1, d2, d3):
        with np.errstate(invalid="ignore", divide="ignore"):
            cr = np.cross(d1, d2)
            cr2 = np.sum(cr * cr, axis=-1)
            s1 = np.sqrt(np.sum(d1 * d1, axis=-1))
            s2 = np.sqrt(np.sum(d2 * d2, axis=-1))
            kappa = np.sqrt(cr2) / s1**3
            straight = np.sqrt(cr2) <= STRAIGHT_TOL * s1 * s2
            tau = np.where(straight, 0.0, np.sum(cr * d3, axis=-1) / np.where(straight, 1.0, cr2))
        tau = np.where(np.isnan(kappa), np.nan, tau)
        return kappa, tau, s1

    def curvature(self, h) -> np.ndarray:
        """Curvature ``|r' x r''| / |r'|^3`` at ``h``, shape (n_frames, n_h), 1/mm."""
        d1, d2 = self.evaluate(h, 1), self.evaluate(h, 2)
        with np.errstate(invalid="ignore", divide="ignore"):
            cr = np.cross(d1, d2)
            return np.linalg.norm(cr, axis=-1) / np.linalg.norm(d1, axis=-1) ** 3

    def torsion(self, h) -> np.ndarray:
        """Torsion ``(r' x r'').r''' / |r' x r''|^2``, shape (n_frames, n_h), 1/mm.

        0 where the curve is locally straight (module docstring, ``STRAIGHT_TOL``).
        """
        return self._kappa_tau(*self._derivs(h))[1]

    def speed(self, h) -> np.ndarray:
        """Parametric speed ``|r'(h)|``, shape (n_frames, n_h), mm."""
        return np.linalg.norm(self.evaluate(h, 1), axis=-1)

    def length(self, n_nodes: int = 64) -> np.ndarray:
        """Arc length by ``n_nodes``-point Gauss-Legendre quadrature, shape (n_frames,), mm."""
        t, w = gauss_legendre(n_nodes)
        return self.speed(t) @ w

    def bending_energy(self, n_nodes: int = 64) -> np.ndarray:
        """``int kappa^2 ds`` by Gauss-Legendre quadrature, shape (n_frames,), 1/mm."""
        t, w = gauss_legendre(n_nodes)
        kappa, _, s1 = self._kappa_tau(*self._derivs(t))
        return (kappa**2 * s1) @ w

    def total_energy(self, n_nodes: int = 64) -> np.ndarray:
        """``int (kappa^2 + tau^2) ds`` (thesis eq. 3.109), shape (n_frames,), 1/mm."""
        t, w = gauss_legendre(n_nodes)
        kappa, tau, s1 = self._kappa_tau(*self._derivs(t))
        return ((kappa**2 + tau**2) * s1) @ w

    # -- closest point -----------------------------------------------------------------------
    def closest_point(self, points, *, n_samples: int = 128, max_iter: int = 60) -> ClosestPoint:
        """Closest point on each frame's curve (``0 <= h <= 1``) to given points.

        Coarse sampling picks the best sample; a safeguarded Newton iteration on
        ``g(h) = (r(h) - p) . r'(h)`` inside the bracket of the neighbouring samples refines it
        (bisection whenever Newton leaves the bracket); the end points are compared last.

        Parameters
        ----------
        points : array_like, shape (n_frames, m, 3) or (m, 3)
            Query points; NaN rows give NaN results.

        Returns
        -------
        ClosestPoint
            ``h`` (n_frames, m), ``point`` (n_frames, m, 3), ``distance`` (n_frames, m).
        """
        p = np.asarray(points, dtype=float)
        if p.ndim == 2 and p.shape[-1] == 3:
            p = np.broadcast_to(p, (self.n_frames, *p.shape))
        if p.ndim != 3 or p.shape[-1] != 3 or p.shape[0] != self.n_frames:
            raise InputError(
                f"`points` must have shape ({self.n_frames}, m, 3), got {np.shape(points)}."
            )
        n, m = p.shape[:2]
        bad = ~np.all(np.isfinite(p), axis=-1)
        p = np.where(bad[..., None], 0.0, p)
        hs = np.linspace(0.0, 1.0, n_samples)
        xs = self.evaluate(hs)  # (n, S, 3)
        with np.errstate(invalid="ignore"):
            d2 = (
                np.sum(p * p, axis=-1)[..., None]
                - 2.0 * np.einsum("nmc,nsc->nms", p, xs)
                + np.sum(xs * xs, axis=-1)[:, None, :]
            )
        d2 = np.where(np.isnan(d2), np.inf, d2)
        idx = np.argmin(d2, axis=-1)
        lo = hs[np.maximum(idx - 1, 0)]
        hi = hs[np.minimum(idx + 1, n_samples - 1)]
        h = hs[idx]
        with np.errstate(invalid="ignore", divide="ignore"):
            for _ in range(max_iter):
                r0 = self._eval_at(h, 0) - p
                r1 = self._eval_at(h, 1)
                r2 = self._eval_at(h, 2)
                g = np.sum(r0 * r1, axis=-1)
                gp = np.sum(r1 * r1, axis=-1) + np.sum(r0 * r2, axis=-1)
                hi = np.where(g > 0.0, h, hi)
                lo = np.where(g <= 0.0, h, lo)
                hn = h - g / gp
                use_newton = (gp > 0.0) & (hn > lo) & (hn < hi)
                hn = np.where(use_newton, hn, 0.5 * (lo + hi))
                step = np.abs(hn - h)
                h = hn
                if not np.any(step > 1e-15):
                    break
            pt = self._eval_at(h, 0)
            dist = np.linalg.norm(pt - p, axis=-1)
            for end in (0.0, 1.0):
                he = np.full_like(h, end)
                pe = self._eval_at(he, 0)
                de = np.linalg.norm(pe - p, axis=-1)
                better = de < dist
                h = np.where(better, he, h)
                pt = np.where(better[..., None], pe, pt)
                dist = np.where(better, de, dist)
        nanmask = bad | ~np.isfinite(dist)
        h = np.where(nanmask, np.nan, h)
        dist = np.where(nanmask, np.nan, dist)
        pt = np.where(nanmask[..., None], np.nan, pt)
        return ClosestPoint(h, pt, dist)

    # -- rotation-minimising frame -----------------------------------------------------------
    def rmf(self, h, normal0=None, *, n_steps: int = 1024):
        """Rotation-minimising frame anchored at ``h = 0`` (double reflection, Wang et al. 2008).

        The frame is propagated on a uniform grid of ``n_steps`` steps merged with the requested
        parameters (global error O(n_steps^-4), about 1e-10 rad for smooth arms).

        Parameters
        ----------
        h : array_like, shape (n_h,)
            Parameters in [0, 1].
        normal0 : array_like, shape (n_frames, 3) or (3,), optional
            First normal at the base; projected onto the plane normal to the base tangent.
            Default: any perpendicular (``phshape.geometry.any_perpendicular``).

        Returns
        -------
        t, n1, n2 : ndarray, shape (n_frames, n_h, 3)
            Unit tangent, first and second normal (``n2 = t x n1``).
        """
        h = as_h(h)
        if np.any((h < 0.0) | (h > 1.0)) or not np.all(np.isfinite(h)):
            raise InputError("`h` must lie in [0, 1] for the rotation-minimising frame.")
        grid, inv = np.unique(np.concatenate([np.linspace(0.0, 1.0, n_steps + 1), h]),
                              return_inverse=True)
        req = inv[n_steps + 1:]
        x = self.evaluate(grid)
        with np.errstate(invalid="ignore", divide="ignore"):
            d1 = self.evaluate(grid, 1)
            t = d1 / np.linalg.norm(d1, axis=-1, keepdims=True)
            t0 = t[:, 0]
            if normal0 is None:
                r0 = any_perpendicular(t0)
            else:
                n0 = np.asarray(normal0, dtype=float)
                n0 = np.broadcast_to(n0, t0.shape)
                r0 = n0 - np.sum(n0 * t0, axis=-1, keepdims=True) * t0
                r0 = r0 / np.linalg.norm(r0, axis=-1, keepdims=True)
        r = double_reflection(x, t, r0)
        tt, rr = t[:, req], r[:, req]
        return tt, rr, np.cross(tt, rr)

    # -- batch helpers -----------------------------------------------------------------------
    def take(self, indices) -> CurveBase:
        """A curve of the same family holding only the given frames (indices or a mask)."""
        idx = np.asarray(indices)
        new = object.__new__(type(self))
        new.__dict__.update(self.__dict__)
        for name in self._frame_attrs:
            val = getattr(self, name)
            if val is not None:
                setattr(new, name, readonly(np.asarray(val)[idx]))
        return new

    def __repr__(self) -> str:
        n_ok = int(np.sum(self.ok))
        return f"<{type(self).__name__} family={self.family!r} n_frames={self.n_frames} ok={n_ok}>"


class BezierCurve(CurveBase):
    """Polynomial Bezier curves of any degree, one per frame.

    Parameters
    ----------
    control_points : array_like, shape (n_frames, k + 1, 3) or (k + 1, 3)
        Control points in mm. Frames with non-finite control points get status
        ``"invalid-input"``.
    status, reason : array_like of str, shape (n_frames,), optional
        Per-frame status (used by the families); default from finiteness.

    Attributes
    ----------
    control_points : ndarray, shape (n_frames, k + 1, 3)
    degree : int
    family : str
        ``"bezier<k>"`` for a generic curve (e.g. ``"bezier5"``), the registry key for families.
    """

    _frame_attrs = ("control_points", "status", "reason")

    def __init__(self, control_points, *, status=None, reason=None) -> None:
        cp = np.asarray(control_points, dtype=float)
        if cp.ndim == 2:
            cp = cp[None]
        if cp.ndim != 3 or cp.shape[-1] != 3 or cp.shape[1] < 2:
            raise InputError(
                f"`control_points` must have shape (n_frames, k + 1, 3) with k >= 1, "
                f"got {np.shape(control_points)}."
            )
        finite = np.all(np.isfinite(cp), axis=(1, 2))
        if status is None:
            status = np.where(finite, "ok", "invalid-input")
        status = np.asarray(status, dtype=object).astype(str)
        if reason is None:
            reason = np.where(status == "ok", "", "non-finite control points")
        self.control_points = readonly(cp)
        self.status = readonly(np.asarray(status, dtype=str))
        self.reason = readonly(np.asarray(reason, dtype=str))
        if type(self) is BezierCurve:
            self.family = f"bezier{self.degree}"

    @property
    def degree(self) -> int:
        """Polynomial degree ``k``."""
        return int(self.control_points.shape[1] - 1)

    def derivative_control_points(self, nu: int = 1) -> np.ndarray:
        """Control points of the ``nu``-th derivative, shape (n_frames, k + 1 - nu, 3)."""
        return derivative_control_points(self.control_points, nu)

    def _eval_at(self, hh, nu):
        return bezier_evaluate(self.control_points, hh, nu)
