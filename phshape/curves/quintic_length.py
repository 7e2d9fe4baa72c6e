"""Spatial PH quintics through G1 Hermite data with a prescribed arc length (Farouki 2019).

Family ``quintic-ph-length``. Data: end points, end tangent *directions* ``ti``, ``tf`` and a
length ``L`` per frame (the keyword ``length``, the same one ``tangent_scale="length"`` uses).
The curve is the PH quintic C1 Hermite interpolant of docs/ph_math.md §2.1 with end derivatives
``r'(0) = s ti`` and ``r'(1) = s tf`` of one common magnitude ``s`` (R. T. Farouki, "Existence
of Pythagorean-hodograph quintic interpolants to spatial G1 Hermite data with prescribed arc
lengths", J. Symb. Comput. 95:202-216, 2019): the tangent magnitudes given with the data
are not used (``tangent_scale`` only validates them).

In the standard frame (docs/ph_math.md §3) with ``A0 = sqrt(s) a0 exp(phi0 i)``,
``A2 = sqrt(s) a2 exp(phi2 i)`` (``a0 i a0* = ti``, ``a2 i a2* = tf``), the closed-form arc
length ([1] eq. 62, Farouki et al. 2008) reads ``120 L = 30 s - 10 s A0.A2/s + |d|`` with
``d = 120 dp + s u``, ``u = 5 (a0' i a2'* + a2' i a0'*) - 15 (ti + tf)`` (primes: rotated by the
angles). With ``k = 30 - 10 a0'.a2'`` (in [20, 40]) the length condition is
``|120 dp + s u| = 120 L - k s``; squared, a quadratic ``g(s) = 0`` with
``g(0) = 120^2 (L^2 - |dp|^2)`` and ``g(120 L / k) = -|d|^2 <= 0``. So for every pair of free
angles there is exactly one admissible root ``s`` in ``(0, 120 L / k]`` when ``L > |dp|`` (the
smallest positive root) and none when ``L <= |dp|``: then the frame gets ``"no-solution"``
(a curve cannot be shorter than its chord). There is no upper limit on ``L``.

The free angles ``(phi0, phi2)`` are chosen to minimise the bending energy
``int kappa^2 ds`` (the shape rule of the ``quintic-ph`` family, [1] §6): a
``GRID x GRID`` grid over the torus, then a vectorised trust-region Newton iteration with
finite-difference derivatives from the ``SEEDS`` best grid points, the winner compared at
``FINAL_NODES``. ``phi1 = 0`` (only differences of the three angles matter).

[1] Farouki, Giannelli, Manni, Sestini, CAGD 25 (2008) 274-297.
"""

from __future__ import annotations

import numpy as np

from phshape.arrays import as_params
from phshape.curves._hermite import prepare_hermite, status_from_reason
from phshape.curves.base import readonly
from phshape.curves.quintic_closed_forms import TWO_PI, hodograph_coefficients, standard_rotation
from phshape.curves.quintic_energy import FINAL_NODES, bending_energy
from phshape.curves.quintic_ph import QuinticPHCurve
from phshape.errors import InputError
from phshape.geometry.quaternion import hopf_preimage, qmul, quat_from_matrix, rot_i, sym_sandwich

__all__ = ["QuinticLengthCurve", "end_speed"]

GRID = 16          # grid GRID x GRID over (phi0, phi2) seeding the search
GRID_NODES = 12    # Gauss-Legendre nodes of the grid energies
SEEDS = 3          # best grid points refined by Newton
SEARCH_NODES = 24  # nodes of the Newton search
NEWTON_ITERS = 40  # iteration cap of the search
FD_STEP = 1e-4     # finite-difference step (rad)
STEP_TOL = 1e-8    # the search stops once every accepted step is shorter than this (rad)
CHORD_RTOL = 1e-9  # L <= |dp| (1 + CHORD_RTOL): no solution
BLOCK = 512        # frames per block of the search (its (frames, points, nodes) arrays)


def end_speed(ti, tf, dp, length, phi0, phi2):
    """The common end-derivative magnitude ``s`` for which the arc length is ``length``.

    Parameters
    ----------
    ti, tf : ndarray, shape (n, 3)
        Unit end tangents (standard frame or any frame: ``u = i`` in that frame).
    dp : ndarray, shape (n, 3)
        ``tip - base`` in the same frame.
    length : ndarray, shape (n,)
        Prescribed arc length, mm.
    phi0, phi2 : ndarray, shape (n, G)
        Free angles.

    Returns
    -------
    ndarray, shape (n, G)
        ``s`` (mm, the speed ``|r'|`` at both ends); NaN where ``length <= |dp|``.
    """
    a0 = rot_i(hopf_preimage(ti, 0.0)[:, None, :], phi0)
    a2 = rot_i(hopf_preimage(tf, 0.0)[:, None, :], phi2)
    return _speed(a0, a2, ti, tf, dp, length)[0]


def _speed(a0, a2, ti, tf, dp, length):
    """``s`` (n, G) and the vector ``d = 120 dp + s u`` (n, G, 3) for unit preimages a0, a2."""
    u = 5.0 * sym_sandwich(a0, a2) - 15.0 * (ti + tf)[:, None, :]
    k = 30.0 - 10.0 * np.sum(a0 * a2, axis=-1)
    pv = 120.0 * dp[:, None, :]
    lm = 120.0 * np.asarray(length, dtype=float)[:, None]
    # g(s) = (lm - k s)^2 - |pv + s u|^2 = qa s^2 + qb s + qc
    qa = k * k - np.sum(u * u, axis=-1)
    qb = -2.0 * lm * k - 2.0 * np.sum(pv * u, axis=-1)
    qc = lm * lm - np.sum(pv * pv, axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        # g(0) > 0 >= g(lm / k): a real root exists, the discriminant is >= 0 up to rounding
        sq = np.sqrt(np.maximum(qb * qb - 4.0 * qa * qc, 0.0))
        qq = -0.5 * (qb + np.copysign(sq, qb))
        r1, r2 = qq / qa, qc / qq
        r1 = np.where(r1 > 0.0, r1, np.inf)
        r2 = np.where(r2 > 0.0, r2, np.inf)
        s = np.minimum(r1, r2)
    ok = (qc > 0.0) & np.isfinite(s)
    s = np.where(ok, s, np.nan)
    return s, pv + s[..., None] * u


class _Problem:
    """Standard-frame data of a block of frames: angles -> preimage -> bending energy."""

    def __init__(self, ti, tf, dp, length):
        self.ti, self.tf, self.dp, self.length = ti, tf, dp, length
        self.a0 = hopf_preimage(ti, 0.0)[:, None, :]
        self.a2 = hopf_preimage(tf, 0.0)[:, None, :]

    def take(self, idx):
        """The problem restricted to rows ``idx``."""
        return _Problem(self.ti[idx], self.tf[idx], self.dp[idx], self.length[idx])

    def preimage(self, phi0, phi2, phi1=0.0):
        a0 = rot_i(self.a0, phi0)
        a2 = rot_i(self.a2, phi2)
        s, d = _speed(a0, a2, self.ti, self.tf, self.dp, self.length)
        r = np.sqrt(s)[..., None]
        a0, a2 = r * a0, r * a2
        # [1] eqs. (49)-(51): d = c + 5 (A0 i A2* + A2 i A0*) with c = 120 dp - 15 s (ti + tf)
        b = hopf_preimage(d, phi1)
        a1 = 0.25 * b - 0.75 * (a0 + a2)
        return a0, a1, a2, s

    def energy(self, phi0, phi2, n_nodes):
        a0, a1, a2, _ = self.preimage(phi0, phi2)
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            e = bending_energy(a0, a1, a2, n_nodes)
        return np.where(np.isfinite(e), e, np.inf)


# stencil of the finite-difference Newton (units of FD_STEP): centre, four axis points, diagonal
_OFFSETS = np.array([[1, 0], [-1, 0], [0, 1], [0, -1], [1, 1]], dtype=float)


def _newton(prob, x, f):
    """Trust-region Newton on the torus for independent (frame, seed) pairs.

    prob has one row per pair; x (P, 2) seeds and f (P,) their energies -> refined x, f.
    Pairs drop out once converged (steps below ``STEP_TOL``).
    """
    h = FD_STEP
    radius = np.full(x.shape[0], 0.5)
    act = np.arange(x.shape[0])
    sub = prob
    for _ in range(NEWTON_ITERS):
        xa, fa, ra = x[act], f[act], radius[act]
        pts = xa[:, None, :] + h * _OFFSETS  # (m, 5, 2)
        fs = sub.energy(pts[..., 0], pts[..., 1], SEARCH_NODES)
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            g1 = (fs[:, 0] - fs[:, 1]) / (2 * h)
            g2 = (fs[:, 2] - fs[:, 3]) / (2 * h)
            h11 = (fs[:, 0] - 2 * fa + fs[:, 1]) / h**2
            h22 = (fs[:, 2] - 2 * fa + fs[:, 3]) / h**2
            h12 = (fs[:, 4] - fs[:, 0] - fs[:, 2] + fa) / h**2
            # modified Newton: |eigenvalues| of the 2x2 Hessian, floored
            m = 0.5 * (h11 + h22)
            r = np.hypot(0.5 * (h11 - h22), h12)
            lam1, lam2 = m + r, m - r
            ang = 0.5 * np.arctan2(2.0 * h12, h11 - h22)
            v1 = np.stack([np.cos(ang), np.sin(ang)], axis=-1)
            v2 = np.stack([-v1[:, 1], v1[:, 0]], axis=-1)
            floor = 1e-8 * np.maximum(np.abs(lam1), np.abs(lam2)) + 1e-300
            c1 = -(g1 * v1[:, 0] + g2 * v1[:, 1]) / np.maximum(np.abs(lam1), floor)
            c2 = -(g1 * v2[:, 0] + g2 * v2[:, 1]) / np.maximum(np.abs(lam2), floor)
            p = c1[:, None] * v1 + c2[:, None] * v2
            norm = np.hypot(p[:, 0], p[:, 1])
            scale = np.where(norm > ra, ra / norm, 1.0)
            p = p * scale[:, None]
            norm = np.minimum(norm, ra)
            good = np.all(np.isfinite(p), axis=-1) & np.isfinite(fa)
            p = np.where(good[:, None], p, 0.0)
        xn = xa + p
        fn = sub.energy(xn[:, :1], xn[:, 1:], SEARCH_NODES)[:, 0]
        accept = fn < fa
        x[act] = np.where(accept[:, None], xn, xa)
        f[act] = np.where(accept, fn, fa)
        radius[act] = np.where(accept, np.minimum(np.maximum(ra, 2.0 * norm), 1.0), 0.25 * ra)
        keep = good & ((accept & (norm > STEP_TOL)) | (~accept & (radius[act] > STEP_TOL)))
        if not np.any(keep):
            break
        act = act[keep]
        sub = sub.take(keep)
    return x, f


def min_energy_angles(ti, tf, dp, length):
    """Least-bending-energy free angles ``(phi0, phi2)`` for the prescribed lengths, (n,) each.

    Inputs in the standard frame (:func:`end_speed`); frames without a solution give NaN.
    """
    n = ti.shape[0]
    p0 = np.full(n, np.nan)
    p2 = np.full(n, np.nan)
    g = (np.arange(GRID) + 0.5) * (TWO_PI / GRID)
    g0, g2 = (a.reshape(1, -1) for a in np.meshgrid(g, g, indexing="ij"))
    for lo in range(0, n, BLOCK):
        sl = slice(lo, lo + BLOCK)
        prob = _Problem(ti[sl], tf[sl], dp[sl], length[sl])
        m = prob.ti.shape[0]
        e = prob.energy(np.broadcast_to(g0, (m, g0.size)), np.broadcast_to(g2, (m, g2.size)),
                        GRID_NODES)
        best = np.argsort(e, axis=1)[:, :SEEDS]
        x = np.stack([g0[0, best], g2[0, best]], axis=-1)  # (m, S, 2)
        f = prob.energy(x[..., 0], x[..., 1], SEARCH_NODES)
        pairs = prob.take(np.repeat(np.arange(m), SEEDS))  # one row per (frame, seed)
        x, f = _newton(pairs, x.reshape(-1, 2), f.reshape(-1))
        x = x.reshape(m, SEEDS, 2)
        ef = prob.energy(x[..., 0], x[..., 1], FINAL_NODES)
        k = np.argmin(ef, axis=1)
        rows = np.arange(m)
        ok = np.isfinite(ef[rows, k])
        p0[sl] = np.where(ok, x[rows, k, 0], np.nan)
        p2[sl] = np.where(ok, x[rows, k, 1], np.nan)
    return p0, p2


class QuinticLengthCurve(QuinticPHCurve):
    """PH quintics through G1 Hermite data with a prescribed arc length (module docstring).

    Attributes
    ----------
    end_speed : ndarray, shape (n_frames,)
        ``|r'(0)| = |r'(1)|``, mm (chosen by the length condition).
    prescribed_length : ndarray, shape (n_frames,)
        The ``length`` asked for, mm.
    phi0, phi1, phi2, preimage : as :class:`~phshape.curves.QuinticPHCurve`
    """

    family = "quintic-ph-length"
    #: the family needs the per-frame ``length`` keyword (the pipeline passes it whatever
    #: ``tangent_scale`` is)
    needs_length = True
    _frame_attrs = QuinticPHCurve._frame_attrs + ("end_speed", "prescribed_length")

    def __init__(self, control_points, *, end_speed, prescribed_length, **kw) -> None:
        super().__init__(control_points, **kw)
        self.end_speed = readonly(end_speed)
        self.prescribed_length = readonly(prescribed_length)

    @classmethod
    def from_hermite(cls, base, base_tangent, tip, tip_tangent, *, tangent_scale="raw",
                     length=None, selection="min-energy", energy="bending", min_length=None,
                     max_length=None, phi0=None, phi2=None, phi1=None, frame="standard"):
        """Build from G1 Hermite data and a prescribed length.

        Parameters
        ----------
        base, base_tangent, tip, tip_tangent : array_like, shape (n_frames, 3) or (3,)
            End points (mm) and end tangents (only their directions are used).
        tangent_scale : {"raw", "chord", "length"}
            Validated only: the tangent magnitudes come from the length condition.
        length : float or array_like, shape (n_frames,)
            Prescribed arc length (mm); required.
        selection : {"min-energy"}
            The free angles minimise the bending energy (the only selection).
        energy : {"bending"}
        min_length, max_length : None
            Not accepted (the length is prescribed).
        phi0, phi2, phi1 : float or array_like, shape (n_frames,), optional
            Explicit free angles in the standard frame (override the selection; tests).
        frame : {"standard"}

        Returns
        -------
        QuinticLengthCurve
        """
        if length is None:
            raise InputError("`length` is required by quintic-ph-length (the prescribed arc "
                             "length per frame, mm).")
        if selection != "min-energy":
            raise InputError(f"quintic-ph-length chooses its free angles by min-energy only, "
                             f"got selection {selection!r}.")
        if energy != "bending":
            raise InputError(f"quintic-ph-length minimises the bending energy only, got energy "
                             f"{energy!r}.")
        if min_length is not None or max_length is not None:
            raise InputError("quintic-ph-length prescribes the length: min_length/max_length do "
                             "not apply.")
        if frame != "standard":
            raise InputError(f"`frame` must be 'standard' for quintic-ph-length, got {frame!r}.")
        ps, ds, pf, df, reason = prepare_hermite(base, base_tangent, tip, tip_tangent,
                                                 tangent_scale=tangent_scale,
                                                 length=length if tangent_scale == "length"
                                                 else None)
        n = ps.shape[0]
        ln = as_params(length, "length", n_frames=n).copy()
        reason = reason.astype(object)
        status = status_from_reason(reason.astype(str)).astype(object)
        bad_len = (status == "ok") & ~(np.isfinite(ln) & (ln > 0.0))
        status[bad_len] = "invalid-input"
        reason[bad_len] = "`length` must be positive and finite"
        good = status == "ok"
        with np.errstate(invalid="ignore", divide="ignore"):
            ti = ds / np.linalg.norm(ds, axis=1, keepdims=True)
            tf = df / np.linalg.norm(df, axis=1, keepdims=True)
            chord_v = pf - ps
            chord = np.linalg.norm(chord_v, axis=1)
            short = good & ~(ln > chord * (1.0 + CHORD_RTOL))
        status[short] = "no-solution"
        reason[short] = "the prescribed `length` is not longer than the chord |tip - base|"
        good = status == "ok"
        ti = np.where(good[:, None], ti, [1.0, 0.0, 0.0])
        tf = np.where(good[:, None], tf, [1.0, 0.0, 0.0])
        chord_v = np.where(good[:, None], chord_v, [1.0, 0.0, 0.0])  # placeholder, NaN later
        lsafe = np.where(good, ln, 2.0)
        rot = standard_rotation(ti, tf, chord_v, good)
        ti_s = np.einsum("nij,nj->ni", rot, ti)
        tf_s = np.einsum("nij,nj->ni", rot, tf)
        dp_s = np.einsum("nij,nj->ni", rot, chord_v)
        explicit = phi0 is not None or phi2 is not None
        if explicit:
            p0 = np.broadcast_to(np.asarray(0.0 if phi0 is None else phi0, float), (n,)).copy()
            p2 = np.broadcast_to(np.asarray(0.0 if phi2 is None else phi2, float), (n,)).copy()
        else:
            p0, p2 = np.zeros(n), np.zeros(n)
            if np.any(good):
                p0[good], p2[good] = min_energy_angles(ti_s[good], tf_s[good], dp_s[good],
                                                       lsafe[good])
        p1 = np.broadcast_to(np.asarray(0.0 if phi1 is None else phi1, float), (n,)).copy()
        prob = _Problem(ti_s, tf_s, dp_s, lsafe)
        a0, a1, a2, s = prob.preimage(p0[:, None], p2[:, None], p1[:, None])
        a0, a1, a2, s = a0[:, 0], a1[:, 0], a2[:, 0], s[:, 0]
        failed = good & ~(np.isfinite(s) & np.all(np.isfinite(a1), axis=1))
        status[failed] = "no-solution"
        reason[failed] = "no PH quintic of the prescribed length was found for this pose"
        hod = hodograph_coefficients(a0, a1, a2)
        cps = np.concatenate([np.zeros((n, 1, 3)), np.cumsum(hod / 5.0, axis=1)], axis=1)
        cp = np.einsum("nkj,nji->nki", cps, rot) + ps[:, None, :]
        # the data fix p0, p1, p4, p5 ([1] eq. 46); store them exactly
        cp[:, 0], cp[:, 5] = ps, pf
        cp[:, 1] = ps + s[:, None] * ti / 5.0
        cp[:, 4] = pf - s[:, None] * tf / 5.0
        q = quat_from_matrix(np.transpose(rot, (0, 2, 1)))
        pre = qmul(q[:, None, :], np.stack([a0, a1, a2], axis=1))
        bad = status != "ok"
        cp[bad] = np.nan
        pre[bad] = np.nan
        return cls(cp, status=status.astype(str), reason=reason.astype(str),
                   phi0=np.where(bad, np.nan, np.mod(p0, TWO_PI)), phi1=p1,
                   phi2=np.where(bad, np.nan, np.mod(p2, TWO_PI)), preimage=pre,
                   selection="angles" if explicit else "min-energy", energy="bending",
                   end_speed=np.where(bad, np.nan, s),
                   prescribed_length=np.where(bad & ~short, np.nan, ln))
