"""The total energy of the spatial PH quintic, E = int (kappa^2 + tau^2) sigma dt (docs/ph_math.md §5),
in closed form (docs/energy.md).

The torsion term N^2 / (sigma^3 rho^2), N = (r' x r'') . r''' = 4 (2 w_i |z|^2 + sigma
Im(z' z*)), is (2 w_i / sigma + theta')^2 / sigma with theta' = Im(z'/z): double poles at the
two roots of the complex quadratic z = w_j + i w_k and their conjugates, coefficient
-1/(4 sigma) at each; they approach [0, 1] where the curve nearly inflects, and there the
integrand spikes between the nodes of any fixed rule. The integrand is a proper rational
function, so it is the sum of its principal parts (double poles there, triple poles at the
roots of sigma), each integrated in closed form, the pairs of poles as divided differences that
do not cancel: no nodes, wherever a cheap test says the sum is accurate; elsewhere the parts
are subtracted and the remainder (zero up to rounding) is integrated by a Gauss-Legendre rule.
A plane (or straight) curve has no torsion: its total energy is its bending energy.
"""

from __future__ import annotations

import functools
import itertools
from dataclasses import dataclass, fields, replace

import numpy as np

from phshape.curves.base import STRAIGHT_TOL
from phshape.curves.quintic_closed_forms import TWO_PI
from phshape.curves.quintic_tuning import (
    CLOSED_COND,
    PLANAR_TOL,
    REAL_TOL,
    RULE_RESOLVES,
    SIGMA_MORE,
    SIGMA_NEWTON,
    SIGMA_POLISH,
    SIGMA_STEP_TOL,
    TOTAL_BLOCK,
    TOTAL_NODES,
)
from phshape.geometry.bezier import bernstein
from phshape.geometry.quadrature import gauss_legendre
from phshape.geometry.quaternion import cf_conj_mul, cf_sym_sandwich

__all__ = ["closed_total_energy", "total_energy"]




# Bernstein -> power basis: p = M @ b for the coefficients of a degree-4 polynomial
_B2P4 = np.array([[1, 0, 0, 0, 0], [-4, 4, 0, 0, 0], [6, -12, 6, 0, 0], [-4, 12, -12, 4, 0],
                  [1, -4, 6, -4, 1]], dtype=float)
_B2P4.setflags(write=False)


class _TotalRule:
    """Gauss-Legendre rule laid out for :func:`_total_cf` (node-major Bernstein matrices)."""

    def __init__(self, t, w):
        self.t, self.w = np.asarray(t, dtype=float), np.asarray(w, dtype=float)
        self.b4 = np.ascontiguousarray(bernstein(self.t, 4))  # (nt, 5)
        self.b3 = np.ascontiguousarray(bernstein(self.t, 3))
        self.b2 = np.ascontiguousarray(bernstein(self.t, 2))


@functools.cache
def _total_rule(n):
    """The ``n``-point :class:`_TotalRule` (built once per ``n``)."""
    return _TotalRule(*gauss_legendre(n))


def _horner(coef, p):
    """Power-basis polynomials ``coef`` (K+1, C, N) at complex points ``p`` (R, N) -> (R, C, N),
    with the first derivative."""
    val = coef[-1] * np.ones_like(p)[:, None]
    der = np.zeros_like(val)
    for c in coef[-2::-1]:
        der = der * p[:, None] + val
        val = val * p[:, None] + c
    return val, der


def _cross(a, b):
    """Cross product of component-first vectors (3, ...) (or (R, 3, ...))."""
    ax, ay, az = a[..., 0, :], a[..., 1, :], a[..., 2, :]
    bx, by, bz = b[..., 0, :], b[..., 1, :], b[..., 2, :]
    return ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx


def _sigma_roots(sp, t_min):
    """Two roots (one of each conjugate pair) of the speed quartic ``sigma``, shape (2, N), and
    the relative size (2, N) of the last Newton correction of each (a converged root has
    ``SIGMA_STEP_TOL`` or less: quadratic convergence, so its error is at rounding).

    sp : (5, N) power coefficients. sigma = |A|^2 > 0 on the real line, so its roots are two
    conjugate pairs. The pair nearest to [0, 1] is found by Newton's method in the complex plane
    from the local quadratic model at ``t_min`` (N,) (the sampled point of least speed), the
    other pair by deflation (exact division of sigma by the real quadratic of the first pair),
    then both are polished by ``SIGMA_POLISH`` Newton steps on sigma itself.
    """
    s0 = sp[0] + t_min * (sp[1] + t_min * (sp[2] + t_min * (sp[3] + t_min * sp[4])))
    s1 = sp[1] + t_min * (2.0 * sp[2] + t_min * (3.0 * sp[3] + t_min * 4.0 * sp[4]))
    s2 = 2.0 * sp[2] + t_min * (6.0 * sp[3] + t_min * 12.0 * sp[4])
    # start off the real axis (Newton started on it would stay there)
    im = np.maximum(np.sqrt(np.abs(2.0 * s0 * s2 - s1 * s1)) / np.abs(s2), 1e-3)
    s = t_min - s1 / s2 + 1j * im
    s = np.where(np.isfinite(s), s, t_min + 0.5j)
    roots, step = _sigma_pair(sp, s, SIGMA_NEWTON)
    # frames not converged yet (a far start): more steps on those only
    slow = np.nonzero(~np.all(step <= SIGMA_STEP_TOL * (1.0 + np.abs(roots)), axis=0))[0]
    if slow.size:
        roots[:, slow], step[:, slow] = _sigma_pair(sp[:, slow], roots[0, slow], SIGMA_MORE)
    with np.errstate(invalid="ignore", divide="ignore"):
        slow = ~np.all(step <= SIGMA_STEP_TOL * (1.0 + np.abs(roots)), axis=0)
    # Newton from the point of least speed can stall on a far, flat quartic (it then lands on
    # or near the real axis, where sigma > 0 has no root, and a "pole" subtracted there
    # ruins the integral). Check every root and solve the frames that fail (or whose Newton
    # has not converged yet) exactly.
    bad = (~_sigma_roots_ok(sp, roots) | slow) & np.all(np.isfinite(sp), axis=0) & (sp[4] != 0.0)
    if np.any(bad):
        rb = _sigma_roots_companion(sp[:, bad])
        d = _newton_quartic(sp[:, None, bad], rb)
        roots[:, bad] = np.where(np.isfinite(d), rb - d, rb)
        step[:, bad] = np.abs(d)
    with np.errstate(invalid="ignore", divide="ignore"):
        return roots, step / (1.0 + np.abs(roots))


def _sigma_pair(sp, s, n_iter):
    """``n_iter`` Newton steps on the quartic ``sp`` (5, N) from ``s`` (N,), the other pair by
    deflation (sigma = (t^2 + u t + v)(a t^2 + b t + c)), then ``SIGMA_POLISH`` steps on both.
    Returns the roots mapped to the upper half plane (2, N) and the last corrections (2, N)."""
    for _ in range(n_iter):
        s = s - _newton_quartic(sp, s)
    u, v = -2.0 * s.real, (s * np.conj(s)).real
    a = sp[4]
    b = sp[3] - u * a
    c = sp[2] - u * b - v * a
    s_2 = (-b + np.sqrt((b * b - 4.0 * a * c).astype(complex))) / (2.0 * a)
    roots = np.stack([s, s_2])
    step = np.zeros(roots.shape)
    for _ in range(SIGMA_POLISH):
        d = _newton_quartic(sp[:, None], roots)
        roots = roots - d
        step = np.abs(d)
    return np.where(roots.imag < 0.0, np.conj(roots), roots), step


def _newton_quartic(sp, s):
    """Newton correction ``sigma(s) / sigma'(s)`` of the quartic with power coefficients ``sp``
    (5, ...) at complex points ``s``."""
    v = sp[4] * s + sp[3]
    dv = sp[4] * np.ones_like(s)
    for c in (sp[2], sp[1], sp[0]):
        dv = dv * s + v
        v = v * s + c
    return v / dv


def _sigma_roots_ok(sp, roots, rtol: float = 1e-8) -> np.ndarray:
    """(N,) True where both ``roots`` (2, N) are roots of sigma (relative residual) off the
    real axis and distinct from each other (one of each conjugate pair)."""
    val = np.zeros(roots.shape, dtype=complex)
    mag = np.zeros(roots.shape)
    for c in sp[::-1]:
        val = val * roots + c
        mag = mag * np.abs(roots) + np.abs(c)
    with np.errstate(invalid="ignore", divide="ignore"):
        ok = np.isfinite(roots) & (np.abs(val) <= rtol * mag) & (roots.imag > 0.0)
        apart = np.abs(roots[0] - roots[1]) > 1e-8 * (1.0 + np.abs(roots[0]))
    return ok[0] & ok[1] & apart


def _sigma_roots_companion(sp) -> np.ndarray:
    """The roots in the upper half plane of the quartics ``sp`` (5, M) (power basis), (2, M),
    from the eigenvalues of their companion matrices (exact to rounding; the slow path)."""
    m = sp.shape[1]
    comp = np.zeros((m, 4, 4))
    comp[:, 1:, :3] = np.eye(3)
    comp[:, :, 3] = -(sp[:4] / sp[4]).T
    ev = np.linalg.eigvals(comp)                                  # (M, 4)
    ev = np.where(ev.imag < 0.0, np.conj(ev), ev)
    order = np.argsort(ev.real + 1e-12 * ev.imag, axis=1)
    ev = np.take_along_axis(ev, order, axis=1)
    # two conjugate pairs mapped to the upper half plane: keep one of each
    return np.stack([ev[:, 0], ev[:, 2]]) if m else np.zeros((2, 0), dtype=complex)


@dataclass(frozen=True)
class _Poles:
    """The poles of the total-energy integrand of a block of curves and their principal parts.

    F = rho / sigma^3 + T, with the torsion term T = N^2 / (sigma^3 rho^2) written as
    T = (2 w_i / sigma + theta')^2 / sigma, theta' = Im(z'/z) = sum_k Im(1 / (t - r_k)) (the
    turning rate of the principal normal in the Euler-Rodrigues frame; N = 4 (2 w_i |z|^2 +
    sigma Im(z' z*)), docs/energy.md). F is a proper rational function, so it equals the sum of
    its principal parts. At a root ``p`` of z (``p`` (2, N), and at its conjugate) T has
    ``hz / (t - p)^2 + hz1 / (t - p)`` with ``hz = -1/(4 sigma(p))`` and ``hz1`` its regular
    part ``sigma'(p)/(4 sigma(p)^2) - 2i w_i(p)/sigma(p)^2`` plus interaction terms
    ``-1/2 sum 1/(p - q) / sigma(p)`` over the other poles q of theta' (the other root of z and
    the conjugates), which :meth:`integrals` and :meth:`values` sum pairwise as divided
    differences (:func:`_divided_phi`, :func:`_divided_psi`): no 0/0 where two poles coincide
    (a plane or nearly plane curve: r2 = conj(r1)) and no cancellation where a root is nearly
    real. At the roots ``s`` of sigma (upper half plane, and their conjugates)
    ``hs / (t - s)^3 + hs1 / (t - s)^2 + hs2 / (t - s)``. All (2, N); a part not used is zero
    (its pole moved to 2 + 2i): a root of z at infinity, or real to rounding (``REAL_TOL``:
    its term of theta' vanishes on the real line and T has no pole there). ``use`` (2, N): the
    roots of z whose parts are used; ``sp`` (5, N): sigma's power coefficients, ``sz`` (2, N)
    sigma at ``p``; ``zr`` (2, N) the roots of z (where the part is used or not); ``planar``
    (N,): the torsion numerator N is zero to rounding (``PLANAR_TOL``; a plane or straight
    curve: no torsion, no parts at the roots of z); ``inflection`` (N,): a root of z real to
    rounding in [0, 1] on a curve that is not plane to rounding (``PLANAR_TOL``; E = inf, the
    limit of the energy as the root approaches the interval); ``exact`` (N,): every pole found
    and every part finite, the sigma roots converged (``SIGMA_STEP_TOL``): only then is the sum
    of the parts the whole integrand.
    """

    p: np.ndarray
    hz: np.ndarray
    hz1: np.ndarray
    use: np.ndarray
    sp: np.ndarray
    sz: np.ndarray
    s: np.ndarray
    hs: np.ndarray
    hs1: np.ndarray
    hs2: np.ndarray
    zr: np.ndarray
    planar: np.ndarray
    inflection: np.ndarray
    exact: np.ndarray

    def _pairs(self, *values):
        """The interaction pairs of theta'^2: (p_k, conj p_k) with weight 1/2 each, (p_0, p_1)
        with -1 and (p_0, conj p_1) with +1 (real parts taken). For each: the weight, where it
        is used, and the two points' entries of each of ``values`` ((2, N) arrays at the roots
        of z whose values at the conjugates are the conjugates: p, sigma(p), L(p))."""
        use = self.use
        both = use[0] & use[1]

        def at(k, c):
            return tuple(np.conj(x[k]) if c else x[k] for x in values)

        return ((0.5, use[0], at(0, False), at(0, True)), (0.5, use[1], at(1, False), at(1, True)),
                (-1.0, both, at(0, False), at(1, False)), (1.0, both, at(0, False), at(1, True)))

    def integrals(self):
        """The integrals over [0, 1] of all the parts, (N,), and the sum of their magnitudes
        (N,) (each term |coefficient| |integral|: the size of what cancels in the sum)."""
        p, s = self.p, self.s
        i2 = -1.0 / (1.0 - p) - 1.0 / p
        # log(1-p) - log(-p) as one log (equal off [0, 1], where the arguments differ by < pi)
        i1 = np.log((p - 1.0) / p)
        u0, u1 = 1.0 / s, 1.0 / (1.0 - s)
        j3 = 0.5 * (u0 * u0 - u1 * u1)
        j2 = -(u0 + u1)
        j1 = np.log((s - 1.0) / s)
        terms = (self.hz * i2, self.hz1 * i1, self.hs * j3, self.hs1 * j2, self.hs2 * j1)
        total = 2.0 * sum(x.real for x in terms).sum(axis=0)
        size = 2.0 * sum(np.abs(x) for x in terms).sum(axis=0)
        for weight, used, (u, su, lu), (v, sv, lv) in self._pairs(p, self.sz, i1):
            d, mag = _divided_phi(u, v, su, sv, lu, lv, self.sp)
            total = total + np.where(used, weight * d.real, 0.0)
            size = size + np.where(used, abs(weight) * mag, 0.0)
        return np.where(self.inflection, np.inf, total), size

    def take(self, idx):
        """The poles of the curves ``idx``."""
        return _Poles(*(getattr(self, f.name)[..., idx] for f in fields(self)))

    def values(self, t):
        """The sum of the parts at the real nodes ``t`` (nt,), shape (nt, N)."""
        ix = 1.0 / (t[:, None, None] - self.p)
        out = ((self.hz * ix + self.hz1) * ix).real.sum(axis=1)
        ix = 1.0 / (t[:, None, None] - self.s)
        out = out + (((self.hs * ix + self.hs1) * ix + self.hs2) * ix).real.sum(axis=1)
        out = 2.0 * out
        for weight, used, (u, su), (v, sv) in self._pairs(self.p, self.sz):
            out = out + np.where(used, weight * _divided_psi(t, u, v, su, sv, self.sp).real, 0.0)
        return out


def _log1p_ratio(w):
    """``log(1 + w) / w`` for complex ``w``, |w| < 0.05, by its series (no cancellation)."""
    series = np.zeros_like(w)
    for n in range(12, -1, -1):
        series = 1.0 / (n + 1) - w * series
    return series


def _sigma_dd(u, v, sp):
    """The divided difference sigma[u, v] (no cancellation) of the quartics with power
    coefficients ``sp`` (5, N) at points (N,)."""
    hm = np.ones_like(u)           # h_m = sum_{i <= m} u^i v^(m-i)
    vm = np.ones_like(v)
    dd = sp[1] * hm
    for c in (sp[2], sp[3], sp[4]):
        vm = vm * v
        hm = u * hm + vm
        dd = dd + c * hm
    return dd


def _divided_phi(u, v, su, sv, lu, lv, sp):
    """The divided difference phi[u, v] of phi(x) = L(x) / sigma(x), L(x) = int_0^1 dt/(t - x)
    = log((x - 1)/x), and the size of its two terms, for points (N,) off [0, 1] with their
    ``sigma`` and ``L`` values.

    phi[u, v] = L[u, v] / sigma(u) - L(v) sigma[u, v] / (sigma(u) sigma(v)). Where
    w = (u - v) / (u (v - 1)) is small, L(u) - L(v) = log(1 + w) + 2 pi i k (``k`` the branch
    the direct difference lands on: nonzero only when u and v lie on either side of the cut
    [0, 1], a nearly real root inside the interval, the torsion spike) by the series of
    log(1 + w) / w, so that near-coincident points (a plane or nearly plane curve, a root nearly
    real beyond an end) lose nothing to cancellation; elsewhere the direct difference is exact
    to rounding."""
    with np.errstate(invalid="ignore", divide="ignore"):
        ldd = (lu - lv) / (u - v)
    w = (u - v) / (u * (v - 1.0))
    small = np.nonzero(np.abs(w) < 0.05)[0]
    if small.size:
        ws, us, vs = w[small], u[small], v[small]
        lw = _log1p_ratio(ws)
        k = np.round(((lu[small] - lv[small]).imag - (lw * ws).imag) / TWO_PI)
        jump = np.where(k != 0.0, 1j * TWO_PI * k / np.where(k != 0.0, us - vs, 1.0), 0.0)
        ldd[small] = lw / (us * (vs - 1.0)) + jump
    a = ldd / su
    b = lv * _sigma_dd(u, v, sp) / (su * sv)
    return a - b, np.abs(a) + np.abs(b)


def _divided_psi(t, u, v, su, sv, sp):
    """The divided difference psi_t[u, v] of psi_t(x) = 1 / ((t - x) sigma(x)) at the nodes
    ``t`` (nt,) for points (N,) with their ``sigma`` values: (nt, N) (the pointwise form of
    :func:`_divided_phi`)."""
    tu, tv = t[:, None] - u, t[:, None] - v
    return 1.0 / (tu * tv * su) - _sigma_dd(u, v, sp) / (tv * su * sv)


def _hodograph_cf(a0, a1, a2):
    """Hodograph Bernstein coefficients (5, 3, N), speed coefficients (5, N), the power
    coefficients z0, z1, z2 (N,) of z = w_j + i w_k (rho = 4 z z*) and those of w_i (3, N), of
    preimages (4, N) (w = vect(A* A') = 2[(1-t)^2 M01 + t(1-t) M02 + t^2 M12])."""
    half = 0.5
    hod = np.stack([half * cf_sym_sandwich(a0, a0), half * cf_sym_sandwich(a0, a1),
                    (cf_sym_sandwich(a0, a2) + 2.0 * cf_sym_sandwich(a1, a1)) / 6.0,
                    half * cf_sym_sandwich(a1, a2), half * cf_sym_sandwich(a2, a2)])  # (5,3,N)
    m01 = cf_conj_mul(a0, a1)
    m02 = cf_conj_mul(a0, a2)
    m12 = cf_conj_mul(a1, a2)
    sc = np.stack([np.sum(a0 * a0, axis=0), m01[0],
                   (2.0 * m02[0] + 4.0 * np.sum(a1 * a1, axis=0)) / 6.0, m12[0],
                   np.sum(a2 * a2, axis=0)])                                   # (5, N)
    # z = 2[(1-t)^2 M01 + t(1-t) M02 + t^2 M12] (j + i k parts of M_ij = vect(Ai* Aj))
    z01, z02, z12 = m01[2] + 1j * m01[3], m02[2] + 1j * m02[3], m12[2] + 1j * m12[3]
    wi = np.stack([2.0 * m01[1], 2.0 * (m02[1] - 2.0 * m01[1]),
                   2.0 * (m01[1] - m02[1] + m12[1])])
    return hod, sc, (2.0 * z01, 2.0 * (z02 - 2.0 * z01), 2.0 * (z01 - z02 + z12)), wi


def _poles(hod, sc, z, wi, t_min):
    """The poles of the integrand and their principal parts (:class:`_Poles`).

    hod, sc, z, wi: from :func:`_hodograph_cf`; t_min (N,): a point of [0, 1] of low speed
    (start of the sigma root search).
    """
    z0, z1, z2 = z
    disc = np.sqrt(z1 * z1 - 4.0 * z2 * z0)
    sgn = np.where((np.conj(z1) * disc).real >= 0.0, 1.0, -1.0)
    q = -0.5 * (z1 + sgn * disc)                                               # no cancellation
    r1, r2 = q / z2, z0 / q
    roots = np.stack([r1, r2])                                                 # (2, N)
    fin = np.isfinite(roots)
    pr = np.where(fin, roots, 2.0 + 2.0j)
    hp = np.einsum("ij,jcn->icn", _B2P4, hod)                                  # (5, 3, N)
    nc = _torsion_numerator(_taylor_shift(hp, 0.5))                             # in t - 1/2
    # plane to rounding: the torsion numerator's coefficients at the rounding of their terms
    scale = np.sum(np.sqrt(np.sum(hod * hod, axis=1)), axis=0)
    planar = np.max(np.abs(nc), axis=0) <= PLANAR_TOL * scale * scale * scale
    sp = _B2P4 @ sc
    s0, s1 = _horner(sp[:, None, :], pr)
    s0, s1 = s0[:, 0], s1[:, 0]
    wv = wi[0] + pr * (wi[1] + pr * wi[2])
    hz = np.empty((2, pr.shape[1]), dtype=complex)
    hz1 = np.empty_like(hz)
    use = np.zeros(hz.shape, dtype=bool)
    inflection = np.zeros(pr.shape[1], dtype=bool)
    exact = np.ones(pr.shape[1], dtype=bool)
    for k in range(2):
        p = pr[k]
        inv = 1.0 / s0[k]
        h = -0.25 * inv
        h1 = (0.25 * s1[k] - 2.0j * wv[k]) * inv * inv
        # a root real to rounding: its term of theta' is zero on the real line (no pole);
        # a root at infinity (z of lower degree) contributes nothing either
        real = np.abs(p.imag) <= REAL_TOL * (1.0 + np.abs(p))
        inside = real & (p.real >= 0.0) & (p.real <= 1.0)
        part = np.isfinite(h) & np.isfinite(h1)
        # a plane (or straight) curve has no torsion at all: no parts at the roots of z
        u = fin[k] & ~real & part & ~planar
        exact &= part | ~fin[k] | real | planar
        use[k] = u
        hz[k], hz1[k] = np.where(u, h, 0.0), np.where(u, h1, 0.0)
        # an inflection inside [0, 1] of a curve that is not plane: E = inf (the limit as a
        # root approaches the interval; a plane curve has no torsion at all)
        inflection |= fin[k] & inside & ~planar
    pz = np.where(use, pr, 2.0 + 2.0j)
    # the roots of sigma: triple poles of the whole integrand
    sr, step = _sigma_roots(sp, t_min)
    hs, hs1, hs2, s_ok = _sigma_coefficients(sr, sp, z, np.where(planar, 0.0, nc))
    exact &= np.all(s_ok & (step <= SIGMA_STEP_TOL), axis=0)
    s = np.where(s_ok, sr, 2.0 + 2.0j)
    sz = _horner(sp[:, None, :], pz)[0][:, 0]
    return _Poles(pz, hz, hz1, use, sp, sz, s, hs, hs1, hs2, roots, planar, inflection, exact)


def _taylor_shift(c, a):
    """Coefficients in u = t - a of the power-basis polynomials ``c`` (deg+1, ..., N) at real
    points ``a`` (N,) (repeated synthetic division)."""
    c = np.array(c, dtype=float)
    deg = c.shape[0] - 1
    for i in range(deg):
        for j in range(deg - 1, i - 1, -1):
            c[j] = c[j] + a * c[j + 1]
    return c


def _torsion_numerator(hp):
    """Power coefficients (7, N) of N = (r' x r'') . r''' from those of r' (5, 3, N).

    N = sum_{a,b,c} b c (c-1) t^(a+b+c-3) det(h_a, h_b, h_c): the determinants of the 10
    triples a < b < c of coefficient vectors, with integer weights (``_N_W``); degree 6 (the
    terms of degree 7 to 9 have a repeated vector)."""
    d = np.stack([sum(x * y for x, y in zip(_cross(hp[i], hp[j]), hp[k])) for i, j, k in _N_TRIPLES])
    return _N_W @ d


def _n_weights():
    triples = tuple(itertools.combinations(range(5), 3))
    w = np.zeros((7, len(triples)))
    for col, t in enumerate(triples):
        for perm in itertools.permutations(range(3)):
            a, b, c = (t[i] for i in perm)
            inv = sum(perm[i] > perm[j] for i in range(3) for j in range(i + 1, 3))
            w[sum(t) - 3, col] += (-1.0) ** inv * b * c * (c - 1)
    return triples, w


_N_TRIPLES, _N_W = _n_weights()
_N_W.setflags(write=False)


def _poly_jet(c, x):
    """Real power-basis polynomials ``c`` (K+1, N) at complex points ``x`` (R, N): the value
    and the first and second derivatives, each (R, N)."""
    v = c[-1] * np.ones_like(x)
    d1 = np.zeros_like(v)
    d2 = np.zeros_like(v)
    for coef in c[-2::-1]:
        d2 = d2 * x + d1
        d1 = d1 * x + v
        v = v * x + coef
    return v, d1, 2.0 * d2


def _sigma_coefficients(sr, sp, z, nc):
    """The triple-pole principal parts of the integrand at the roots ``sr`` (2, N) of sigma.

    F = (rho^3 + N^2) / (sigma^3 rho^2); at a root s, F = H(t)/(t-s)^3 with
    H = P G, P = rho^3 + N^2, G = 1 / (ls^3 prod_{q != s} (t-q)^3 rho^2) (ls: sigma's leading
    coefficient); ``nc`` (7, N): power coefficients of N in t - 1/2. Returns H(s), H'(s), H''(s)/2 (2, N)
    (zero where not finite) and where they are finite (2, N).
    """
    ls = sp[4]
    z0, z1, z2 = z
    cz0, cz1, cz2 = np.conj(z0), np.conj(z1), np.conj(z2)
    others_all = (sr[1], np.conj(sr[0]), np.conj(sr[1])), (sr[0], np.conj(sr[0]), np.conj(sr[1]))
    njet = _poly_jet(nc, sr - 0.5)
    out = np.zeros((3,) + sr.shape, dtype=complex)
    ok = np.zeros(sr.shape, dtype=bool)
    for k in range(2):
        s = sr[k]
        zz = z0 + s * (z1 + s * z2)
        zd = z1 + 2.0 * s * z2
        wz = cz0 + s * (cz1 + s * cz2)
        wd = cz1 + 2.0 * s * cz2
        rho = 4.0 * zz * wz
        rho1 = 4.0 * (zd * wz + zz * wd)
        rho2 = 4.0 * (2.0 * z2 * wz + 2.0 * zd * wd + 2.0 * zz * cz2)
        nn, nn1, nn2 = njet[0][k], njet[1][k], njet[2][k]
        pp = rho * rho * rho + nn * nn
        pp1 = 3.0 * rho * rho * rho1 + 2.0 * nn * nn1
        pp2 = 6.0 * rho * rho1 * rho1 + 3.0 * rho * rho * rho2 + 2.0 * nn1 * nn1 + 2.0 * nn * nn2
        prod = 1.0
        inv1 = 0.0
        inv2 = 0.0
        for o in others_all[k]:
            r = 1.0 / (s - o)
            prod = prod * (r * r * r)
            inv1 = inv1 + r
            inv2 = inv2 + r * r
        lr1 = rho1 / rho
        g = prod / (ls * ls * ls * rho * rho)
        g1 = -3.0 * inv1 - 2.0 * lr1
        g2 = 3.0 * inv2 - 2.0 * (rho2 / rho - lr1 * lr1)
        h = pp * g
        h1 = (pp1 + pp * g1) * g
        h2 = 0.5 * (pp2 + 2.0 * pp1 * g1 + pp * (g1 * g1 + g2)) * g
        use = np.isfinite(s) & np.isfinite(h) & np.isfinite(h1) & np.isfinite(h2)
        ok[k] = use
        for j, x in enumerate((h, h1, h2)):
            out[j, k] = np.where(use, x, 0.0)
    return out[0], out[1], out[2], ok


def _total_cf(a0, a1, a2, rule, poles=None):
    """:func:`total_energy` with the remainder rule ``rule`` for component-first preimages
    (4, N).

    Returns the energies (N,) and the poles (:class:`_Poles`). ``poles``: the poles of these
    curves when the caller has them.
    """
    hod, sc, z, wi = _hodograph_cf(a0, a1, a2)
    d1 = 4.0 * np.diff(hod, axis=0)
    d2 = 3.0 * np.diff(d1, axis=0)
    npt = a0.shape[1]
    # the integrand at the nodes
    rp = (rule.b4 @ hod.reshape(5, -1)).reshape(-1, 3, npt)
    rpp = (rule.b3 @ d1.reshape(4, -1)).reshape(-1, 3, npt)
    r3 = (rule.b2 @ d2.reshape(3, -1)).reshape(-1, 3, npt)
    cx, cy, cz = _cross(rp, rpp)
    cr2 = cx * cx + cy * cy + cz * cz
    nn = cx * r3[:, 0] + cy * r3[:, 1] + cz * r3[:, 2]
    sig = rule.b4 @ sc
    rpp2 = rpp[:, 0] * rpp[:, 0] + rpp[:, 1] * rpp[:, 1] + rpp[:, 2] * rpp[:, 2]
    if poles is None:
        poles = _poles(hod, sc, z, wi, rule.t[np.argmin(sig, axis=0)])
    # no torsion where the curve is locally straight, nor anywhere on a plane curve (there N
    # is rounding and the torsion term 0/0)
    straight = (cr2 <= (STRAIGHT_TOL * sig) ** 2 * rpp2) | poles.planar
    cr2s = np.where(straight, 1.0, cr2)
    f = cr2 / (sig * sig * sig * sig * sig) + np.where(straight, 0.0, nn * nn * sig / (cr2s * cr2s))
    # a root pair of sigma the rule resolves by itself is not subtracted: nearly real beyond an
    # end (a near-cusp) its parts are large and cancel (1e-8 relative); the rule's error there
    # is below rho^(-2 n) (rho: the Bernstein ellipse through the root, n the nodes per panel)
    parts = poles
    far = _ellipse_rho(poles.s) ** (-2.0 * rule.w.shape[0]) < RULE_RESOLVES
    if np.any(far):
        parts = replace(poles, s=np.where(far, 2.0 + 2.0j, poles.s),
                        hs=np.where(far, 0.0, poles.hs), hs1=np.where(far, 0.0, poles.hs1),
                        hs2=np.where(far, 0.0, poles.hs2))
    exact, _ = parts.integrals()
    return rule.w @ (f - parts.values(rule.t)) + exact, poles


def _ellipse_rho(s):
    """The parameter rho >= 1 of the Bernstein ellipse of [0, 1] through the points ``s``."""
    x = 2.0 * s - 1.0
    r = np.sqrt(x - 1.0) * np.sqrt(x + 1.0)
    return np.maximum(np.abs(x + r), np.abs(x - r))


def _total_closed(a0, a1, a2):
    """The total energy as the sum of the integrals of the principal parts (no nodes), for
    component-first preimages (4, N).

    Returns the energies (N,), whether each is accurate (N,) and the poles. Accurate
    (``CLOSED_COND``): every pole found and every part finite (:class:`_Poles` ``exact``), and
    the integrals summed with little cancellation: sum of their magnitudes <= ``CLOSED_COND``
    |E|; or an inflection (E = inf).
    """
    hod, sc, z, wi = _hodograph_cf(a0, a1, a2)
    start = _total_rule(TOTAL_NODES)
    t_min = start.t[np.argmin(start.b4 @ sc, axis=0)]
    poles = _poles(hod, sc, z, wi, t_min)
    e, size = poles.integrals()
    ok = poles.exact & (size <= CLOSED_COND * np.abs(e))
    return e, ok | poles.inflection, poles


def total_energy(a0, a1, a2, n_nodes, closed=True):
    """``E = int (kappa^2 + tau^2) sigma dt`` (docs/ph_math.md §5) for preimages of shape (..., 4).

    kappa^2 sigma = rho / sigma^3 and tau^2 sigma = N^2 / (sigma^3 rho^2) with
    N = (r' x r'') . r''' (polynomials in t), rho = 4 z z* (z = w_j + i w_k, a complex
    quadratic with roots r1, r2). As N = 4 (2 w_i |z|^2 + sigma Im(z' z*)), the torsion term is
    (2 w_i / sigma + theta')^2 / sigma with theta' = Im(z'/z) = sum_k Im(1/(t - r_k)): double
    poles at r1, r2 and their conjugates with the coefficient -1/(4 sigma(r_k)); near an
    inflection a root approaches [0, 1] and the integrand spikes. The roots of sigma (two
    conjugate pairs) are triple poles of the whole integrand. The integrand is a proper
    rational function, so it is the sum of the principal parts at these poles
    (:class:`_Poles`), each integrated in closed form (``-1/(1-p) - 1/p``, ``log((p-1)/p)``,
    and the divided differences of ``log((x-1)/x) / sigma(x)`` for the pairs of poles, which
    stay exact where two poles (nearly) coincide: plane and nearly plane curves, roots nearly
    real beyond an end):

    ``closed`` (default): E is that sum, no nodes, wherever it is accurate
    (:func:`_total_closed`: poles found, little cancellation among the parts); elsewhere, and
    for every curve with ``closed=False``, the parts are subtracted from the integrand and the
    remainder (zero in exact arithmetic; it absorbs the rounding of the parts) is integrated by
    the ``n_nodes``-point Gauss-Legendre rule. On the rule path torsion is 0 where the curve is
    locally straight (``STRAIGHT_TOL``). A root of z real to rounding (``REAL_TOL``) adds
    nothing (its term of theta' vanishes on the real line); inside [0, 1] on a curve that is
    not plane to rounding (``PLANAR_TOL``) it is an inflection: E = inf, the limit as the root
    approaches the interval (the energy grows like pi / (2 |Im r| sigma)). A plane curve has no
    torsion: its total energy is its bending energy, inflections or not.
    Returns shape (...); NaN where the data are NaN, inf on a genuine inflection.
    """
    shape, cf = _component_first(a0, a1, a2)
    e = np.empty(cf[0].shape[1])
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        # blocks of TOTAL_BLOCK curves: the temporaries stay in cache (about 2x faster)
        for lo in range(0, e.size, TOTAL_BLOCK):
            blk = [c[:, lo:lo + TOTAL_BLOCK] for c in cf]
            if closed:
                eb, ok, poles = _total_closed(*blk)
                redo = np.nonzero(~ok)[0]
                if redo.size:
                    # with the poles found here
                    eb[redo] = _total_ruled(*(c[:, redo] for c in blk), n_nodes,
                                            poles.take(redo))
            else:
                eb = _total_ruled(*blk, n_nodes)
            e[lo:lo + TOTAL_BLOCK] = eb
    return e.reshape(shape)


def closed_total_energy(a0, a1, a2):
    """The node-free total energy (the sum of the closed-form integrals of the principal
    parts, :func:`total_energy`) and whether it is accurate (:func:`_total_closed`), for
    preimages of shape (..., 4) -> two arrays of shape (...). Where not accurate the value is
    the plain sum all the same (``total_energy`` uses the rule there)."""
    shape, cf = _component_first(a0, a1, a2)
    e = np.empty(cf[0].shape[1])
    ok = np.empty(e.shape, dtype=bool)
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        for lo in range(0, e.size, TOTAL_BLOCK):
            sl = slice(lo, lo + TOTAL_BLOCK)
            e[sl], ok[sl], _ = _total_closed(*(c[:, sl] for c in cf))
    return e.reshape(shape), ok.reshape(shape)


def _component_first(a0, a1, a2):
    """Preimages (..., 4) broadcast and laid out component-first (4, N); and the shape (...)."""
    a0, a1, a2 = (np.asarray(a, dtype=float) for a in (a0, a1, a2))
    shape = np.broadcast_shapes(a0.shape, a1.shape, a2.shape)[:-1]
    return shape, [np.ascontiguousarray(np.broadcast_to(a, shape + (4,)).reshape(-1, 4).T)
                   for a in (a0, a1, a2)]


def _total_ruled(a0, a1, a2, n_nodes, poles=None):
    """The rule path of :func:`total_energy` for component-first preimages (4, N).

    ``poles``: the curves' poles when the caller has them (then they are not found again).
    """
    return _total_cf(a0, a1, a2, _total_rule(n_nodes), poles=poles)[0]
