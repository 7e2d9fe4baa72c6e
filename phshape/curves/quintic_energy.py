"""Energies of the spatial PH quintic and the min-energy search over its free angles.

Energies (PH_MATH §5), as functions of the preimage ``A0, A1, A2`` (shape (..., 4)):

``bending_energy``  ERMF = int kappa^2 sigma dt = int rho / sigma^3 dt, Gauss-Legendre (the
                    integrand is smooth wherever the speed sigma stays away from zero).
``total_energy``    E = int (kappa^2 + tau^2) sigma dt. The torsion term N^2 / (sigma^3 rho^2),
                    N = (r' x r'') . r''' = 4 (2 w_i |z|^2 + sigma Im(z' z*)), has double
                    poles at the four roots of rho = 4 |z|^2 (z = w_j + i w_k, a complex
                    quadratic), coefficient -1/(4 sigma) at each: they approach [0, 1]
                    where the curve nearly inflects, and there the integrand spikes between the
                    nodes of any fixed rule. The integrand is a proper rational function, so it
                    is the sum of its principal parts (double poles there, triple poles at the
                    roots of sigma), each integrated in closed form: no nodes, wherever a cheap
                    test says the sum is accurate; elsewhere the parts are subtracted and the
                    remainder (zero up to rounding) is integrated by a Gauss-Legendre rule.

Search (``min_energy_angles``): for the bending energy a coarse grid (``GRID x GRID``, evaluated
through the (alpha, beta) structure of the preimage) and the CC choice as seeds; a vectorised
trust-region Newton iteration with the exact gradient and Hessian (``bending_jets``,
``BENDING_SEARCH_NODES``-point rule) from CC, and from the best grid point unless it lies next to
the minimum found from CC; frames with a peaked integrand (search energy off by more than
``QUAD_CHECK`` from the ``POLISH_NODES`` rule) repeat the search with more nodes and more grid
seeds; the winner is polished with the ``POLISH_NODES``-point rule to a Newton step below
``POLISH_TOL``. For the total energy see :func:`min_energy_total`. In both cases the winner's
energy is compared with CC's at ``FINAL_NODES`` and CC is kept when lower (never above CC).

Length bounds (thesis eq. 3.107) restrict ``beta = phi2 - phi0`` through the closed-form arc
length [1] eq. (62); seeds outside the bounds are discarded, Newton steps leaving them are
rejected, and a bound-active optimum is found on the boundary lines (``_boundary_search``).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, fields, replace

import numpy as np

from phshape.curves.base import STRAIGHT_TOL
from phshape.curves.quintic_closed_forms import (
    TWO_PI,
    arc_length,
    cc_beta,
    hc_alpha,
    preimage,
    sigma_coefficients,
    vect_jk,
)
from phshape.geometry.bezier import bernstein
from phshape.geometry.quadrature import gauss_legendre
from phshape.geometry.quaternion import (
    cf_conj_mul,
    cf_hopf,
    cf_mul_conj,
    cf_mul_i,
    cf_rot_i,
    cf_sym_sandwich,
    hopf_preimage,
)

__all__ = [
    "EnergyProblem",
    "Pairs",
    "bending_energy",
    "bending_jets",
    "closed_total_energy",
    "grid_bending",
    "min_energy_angles",
    "min_energy_total",
    "total_energy",
    "valley_points",
    "CHUNK",
    "FD_CHUNK",
]


# search settings (module constants so tests and benchmarks can see them)
GRID = 8           # coarse grid GRID x GRID over (phi0, phi2)
GRID_NODES = 6     # Gauss-Legendre nodes on the coarse grid
SEARCH_NODES = 12  # Gauss-Legendre nodes of the 1-D Newton on the length-bound lines
TOTAL_NODES = 6    # nodes of the remainder rule of the exact total energy (search and result)
TOTAL_GRID = 8     # grid TOTAL_GRID x TOTAL_GRID of the total-energy search (was 12; 8 and 6
                   # found the same minima on 1,000 CBHA-like poses checked by the quad oracle)
TOTAL_GRID_SEEDS = 3  # best grid points refined (besides CC) by the total-energy search
FINAL_NODES = 64   # nodes for the reported energies
NEWTON_ITERS = 12  # finite-difference Newton iterations (total energy)
VALLEY_BETAS = 12  # beta lines on which the total-energy search locates its valleys
VALLEY_REACH = 0.5  # ... with the inflection parameter t within this of [0, 1] (outside it)
VALLEY_STEP = 0.02  # ... sampled at this step, then refined by regula falsi
VALLEY_SEEDS = 2   # best valley points refined by the total-energy search
CHECK_NODES = 20   # total-energy search: candidates are compared at this rule
# bending energy: Newton with exact gradient and Hessian (``bending_jets``)
BENDING_SEARCH_NODES = 8   # Gauss-Legendre nodes of the search
SEARCH_ITERS = 12          # iteration cap of the search (per pair; converged pairs drop out)
SEARCH_TOL = 1e-3          # search stops after an accepted Newton step shorter than this (rad)
POLISH_NODES = 20          # nodes of the final polish of the winner
POLISH_ITERS = 10          # iteration cap of the polish
QUAD_CHECK = 1e-4          # search energy vs POLISH_NODES energy: redo the search more accurately
ACCURATE_SEARCH_NODES = 20  # nodes of the repeated search (and grid below) for such frames
ACCURATE_GRID_NODES = 12
ACCURATE_GRID_SEEDS = 4    # best grid points refined (besides CC) in the repeated search
POLISH_TOL = 1e-6          # polish stops after an accepted Newton step shorter than this (rad)
SAME_BASIN = 0.75          # grid best within this many grid spacings of the CC minimum: same basin
FD_STEP = 1e-4
PRUNE_AFTER = 3    # total-energy search: iterations before seeds far above their frame's best
PRUNE_RATIO = 1.5  # ... (this factor) are dropped
DEDUPE_AFTER = 2   # total-energy search: iterations before a pair next to a lower pair of its
DEDUPE_DIST = 1e-3  # ... frame (this close, rad) with nearly its energy (DEDUPE_REL) is dropped
DEDUPE_REL = 1e-3
FD_TINY = 1e-7     # a step shorter than this (rad) is at the finite-difference resolution
FD_CONVERGED = 1e-11  # predicted relative energy decrease of a step below which a pair is done
SEARCH_FD_TOL = 1e-8  # ... in the total-energy search (its winner then to FD_CONVERGED)
CHUNK = 4096       # frames per block (the analytic search is overhead-bound below ~2000)
FD_CHUNK = 512     # frames per block of the finite-difference search (total energy)
TOTAL_BLOCK = 2048  # curves per block of the total-energy evaluation (cache-sized)
SIGMA_NEWTON = 4   # Newton steps for the nearest root pair of the speed quartic (total energy)
SIGMA_MORE = 5     # ... more steps for the frames not converged after those
SIGMA_POLISH = 2   # ... then Newton steps on both roots (the deflated one is polished)
SIGMA_STEP_TOL = 1e-9  # ... last relative correction of a converged root (node-free energy)
REAL_TOL = 1e-14   # total energy: a root p of z with |Im p| <= REAL_TOL (1 + |p|) is real
PLANAR_TOL = 1e-12  # ... a curve whose torsion numerator is below PLANAR_TOL |hodograph|^3 is plane
RULE_RESOLVES = 1e-20  # rule path: a sigma root pair with rho^(-2 nodes) below this is not subtracted
CLOSED_COND = 1e3  # node-free total energy: sum of the parts' magnitudes <= this times |E|
GRID_BLOCK = 512   # frames per block of the coarse grid (memory-bound: stay in cache)
GRID_DTYPE = np.float32  # precision of the coarse grid of the bending search (ranking only)
BENDING_BLOCK = 65536   # node values per block of ``fast_bending`` (its arrays stay in cache)
JET_BLOCK = 8192        # node values per block of ``bending_jets`` (likewise; fewer page faults)


class _Rule:
    """Gauss-Legendre rule with the Bernstein matrices the bending energy needs."""

    def __init__(self, n):
        t, w = gauss_legendre(n)
        self.w = np.asarray(w)
        # w(t) = 2 [(1-t)^2 M01 + t(1-t) M02 + t^2 M12]  (vect(A* A') of the quadratic preimage)
        self.bw = np.ascontiguousarray((bernstein(t, 2) * [2.0, 1.0, 2.0]).T)
        # sigma(t) quartic Bernstein (PH_MATH §2.2, [1] eq. 24)
        self.bs = np.ascontiguousarray(bernstein(t, 4).T)


_RULES: dict[int, _Rule] = {}


def _rule(n):
    if n not in _RULES:
        _RULES[n] = _Rule(n)
    return _RULES[n]


def bending_energy(a0, a1, a2, n_nodes):
    """ERMF = int rho / sigma^3 dt with rho = 4 (w_j^2 + w_k^2), w = vect(A* A') (PH_MATH §5)."""
    r = _rule(n_nodes)
    j01, k01 = vect_jk(a0, a1)
    j02, k02 = vect_jk(a0, a2)
    j12, k12 = vect_jk(a1, a2)
    wj = np.stack([j01, j02, j12], axis=-1) @ r.bw
    wk = np.stack([k01, k02, k12], axis=-1) @ r.bw
    sig = sigma_coefficients(a0, a1, a2) @ r.bs
    return (4.0 * (wj * wj + wk * wk) / (sig * sig * sig)) @ r.w


# Bernstein -> power basis: p = M @ b for the coefficients of a degree-4 polynomial
_B2P4 = np.array([[1, 0, 0, 0, 0], [-4, 4, 0, 0, 0], [6, -12, 6, 0, 0], [-4, 12, -12, 4, 0],
                  [1, -4, 6, -4, 1]], dtype=float)


class _TotalRule:
    """Gauss-Legendre rule laid out for :func:`_total_cf` (node-major Bernstein matrices)."""

    def __init__(self, t, w):
        self.t, self.w = np.asarray(t, dtype=float), np.asarray(w, dtype=float)
        self.b4 = np.ascontiguousarray(bernstein(self.t, 4))  # (nt, 5)
        self.b3 = np.ascontiguousarray(bernstein(self.t, 3))
        self.b2 = np.ascontiguousarray(bernstein(self.t, 2))


_TOTAL_RULES: dict[object, _TotalRule] = {}


def _total_rule(n):
    if n not in _TOTAL_RULES:
        _TOTAL_RULES[n] = _TotalRule(*gauss_legendre(n))
    return _TOTAL_RULES[n]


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
    roots of z whose parts are used; ``sp`` (5, N): sigma's power coefficients; ``zr`` (2, N)
    the roots of z (where the part is used or not); ``planar`` (N,): the torsion numerator N
    is zero to rounding (``PLANAR_TOL``; a plane or straight curve: no torsion, no parts at the
    roots of z); ``inflection`` (N,): a root of z real to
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
    s: np.ndarray
    hs: np.ndarray
    hs1: np.ndarray
    hs2: np.ndarray
    zr: np.ndarray
    planar: np.ndarray
    inflection: np.ndarray
    exact: np.ndarray

    def _pairs(self):
        """The interaction pairs (u, v, weight, used) of theta'^2: (p_k, conj p_k) with weight
        1/2 each, (p_0, p_1) with -1 and (p_0, conj p_1) with +1 (real parts taken)."""
        p, use = self.p, self.use
        both = use[0] & use[1]
        return ((p[0], np.conj(p[0]), 0.5, use[0]), (p[1], np.conj(p[1]), 0.5, use[1]),
                (p[0], p[1], -1.0, both), (p[0], np.conj(p[1]), 1.0, both))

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
        for u, v, weight, used in self._pairs():
            d, mag = _divided_phi(u, v, self.sp)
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
        for u, v, weight, used in self._pairs():
            out = out + np.where(used, weight * _divided_psi(t, u, v, self.sp).real, 0.0)
        return out


def _log1p_ratio(w):
    """``log(1 + w) / w`` for complex ``w`` without cancellation (series for small |w|)."""
    small = np.abs(w) < 0.05
    ws = np.where(small, w, 0.0)
    series = np.zeros_like(ws)
    for n in range(12, -1, -1):
        series = 1.0 / (n + 1) - ws * series
    wl = np.where(small, 1.0, w)
    return np.where(small, series, np.log(1.0 + wl) / wl)


def _sigma_dd(u, v, sp):
    """sigma(u), sigma(v) and the divided difference sigma[u, v] (no cancellation), for the
    power coefficients ``sp`` (5, N) and points (N,)."""
    su = sp[4] * u + sp[3]
    sv = sp[4] * v + sp[3]
    hm = np.ones_like(u)           # h_m = sum_{i <= m} u^i v^(m-i)
    vm = np.ones_like(v)
    dd = sp[1] * hm
    for c in (sp[2], sp[3], sp[4]):
        vm = vm * v
        hm = u * hm + vm
        dd = dd + c * hm
    for c in (sp[2], sp[1], sp[0]):
        su = su * u + c
        sv = sv * v + c
    return su, sv, dd


def _divided_phi(u, v, sp):
    """The divided difference phi[u, v] of phi(x) = L(x) / sigma(x), L(x) = int_0^1 dt/(t - x)
    = log((x - 1)/x), and the size of its two terms, for points (N,) off [0, 1].

    phi[u, v] = L[u, v] / sigma(u) - L(v) sigma[u, v] / (sigma(u) sigma(v)); L(u) - L(v) =
    log(1 + w) + 2 pi i k with w = (u - v) / (u (v - 1)), k the branch the direct difference
    lands on (nonzero only when u and v lie on either side of the cut [0, 1]: a nearly real
    root inside the interval, the torsion spike), so that near-coincident points (a plane or
    nearly plane curve, a root nearly real beyond an end) lose nothing to cancellation."""
    w = (u - v) / (u * (v - 1.0))
    lw = _log1p_ratio(w)
    lu, lv = np.log((u - 1.0) / u), np.log((v - 1.0) / v)
    k = np.round(((lu - lv).imag - (lw * w).imag) / TWO_PI)
    jump = np.where(k != 0.0, 1j * TWO_PI * k / np.where(k != 0.0, u - v, 1.0), 0.0)
    ldd = lw / (u * (v - 1.0)) + jump
    su, sv, sdd = _sigma_dd(u, v, sp)
    a = ldd / su
    b = lv * sdd / (su * sv)
    return a - b, np.abs(a) + np.abs(b)


def _divided_psi(t, u, v, sp):
    """The divided difference psi_t[u, v] of psi_t(x) = 1 / ((t - x) sigma(x)) at the nodes
    ``t`` (nt,) for points (N,): (nt, N) (the pointwise form of :func:`_divided_phi`)."""
    su, sv, sdd = _sigma_dd(u, v, sp)
    tu, tv = t[:, None] - u, t[:, None] - v
    return 1.0 / (tu * tv * su) - sdd / (tv * su * sv)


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
    return _Poles(pz, hz, hz1, use, sp, s, hs, hs1, hs2, roots, planar, inflection, exact)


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
    triples = [t for t in itertools.combinations(range(5), 3)]
    w = np.zeros((7, len(triples)))
    for col, t in enumerate(triples):
        for perm in itertools.permutations(range(3)):
            a, b, c = (t[i] for i in perm)
            inv = sum(perm[i] > perm[j] for i in range(3) for j in range(i + 1, 3))
            w[sum(t) - 3, col] += (-1.0) ** inv * b * c * (c - 1)
    return triples, w


_N_TRIPLES, _N_W = _n_weights()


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
    """``E = int (kappa^2 + tau^2) sigma dt`` (PH_MATH §5) for preimages of shape (..., 4).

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


def fast_bending(q0, q2, c, phi0, phi2, rule):
    """Bending energy from the angles (the hot loop of the grid and the bounded search).

    q0, q2 : (4, n, 1) component-first preimages at angle 0; c : (3, n, 1); phi0, phi2 : (n, G).
    Same mathematics as ``preimage`` + ``bending_energy``. Evaluated in blocks of frames of about
    ``BENDING_BLOCK`` node values, so that the (points, nodes) arrays stay in cache.
    """
    phi0, phi2 = np.broadcast_arrays(phi0, phi2)
    n, g = phi0.shape
    step = max(1, BENDING_BLOCK // max(1, g * rule.w.shape[0]))
    if n <= step:
        return _fast_bending_block(q0, q2, c, phi0, phi2, rule)
    out = np.empty((n, g))
    for lo in range(0, n, step):
        sl = slice(lo, lo + step)
        out[sl] = _fast_bending_block(q0[:, sl], q2[:, sl], c[:, sl], phi0[sl], phi2[sl], rule)
    return out


def _fast_bending_block(q0, q2, c, phi0, phi2, rule):
    """:func:`fast_bending` for one block of frames."""
    a0 = cf_rot_i(q0, phi0)
    a2 = cf_rot_i(q2, phi2)
    # d = c + 5 (A0 i A2* + A2 i A0*), [1] eq. (51); B = sqrt|d| n_d with phi1 = 0
    with np.errstate(invalid="ignore", divide="ignore"):
        b, _ = cf_hopf(c + 5.0 * cf_sym_sandwich(a0, a2))
    a1 = 0.25 * b - 0.75 * (a0 + a2)
    m01 = cf_conj_mul(a0, a1)
    m02 = cf_conj_mul(a0, a2)
    m12 = cf_conj_mul(a1, a2)
    sh = phi0.shape
    jk = np.stack([m01[2], m02[2], m12[2], m01[3], m02[3], m12[3]], axis=-1).reshape(-1, 3)
    w = (jk @ rule.bw).reshape(-1, 2, rule.w.shape[0])  # (N, 2, n_t): w_j, w_k at the nodes
    sc = np.stack([np.sum(a0 * a0, axis=0), m01[0],
                   (2.0 * m02[0] + 4.0 * np.sum(a1 * a1, axis=0)) / 6.0,
                   m12[0], np.sum(a2 * a2, axis=0)], axis=-1).reshape(-1, 5)
    sig = sc @ rule.bs  # (N, n_t)
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        w *= w
        num = w[:, 0] + w[:, 1]
        den = sig * sig
        den *= sig
        num /= den
        return (num @ (4.0 * rule.w)).reshape(sh)


class EnergyProblem:
    """Standard-frame data of a block of frames, with vectorised energy evaluation."""

    def __init__(self, di, df, dp, energy, lmin, lmax):
        self.di, self.df = di, df
        self.ndi = np.linalg.norm(di, axis=-1)[:, None]
        self.ndf = np.linalg.norm(df, axis=-1)[:, None]
        self.a0 = hopf_preimage(di, 0.0)[:, None, :]
        self.a2 = hopf_preimage(df, 0.0)[:, None, :]
        self.c = (120.0 * dp - 15.0 * (di + df))[:, None, :]  # [1] eq. (50)
        self.energy = energy
        # component-first (4, n, 1) / (3, n, 1) for the grid and bounded evaluation
        self.q0 = np.ascontiguousarray(np.moveaxis(self.a0, -1, 0))
        self.q2 = np.ascontiguousarray(np.moveaxis(self.a2, -1, 0))
        self.cq = np.ascontiguousarray(np.moveaxis(self.c, -1, 0))
        # component-first copies for the analytic search
        self.q0c = np.ascontiguousarray(self.a0[:, 0].T)
        self.q2c = np.ascontiguousarray(self.a2[:, 0].T)
        self.cc = np.ascontiguousarray(self.c[:, 0].T)
        self.lmin = lmin[:, None]
        self.lmax = lmax[:, None]
        self.bounded = bool(np.any(np.isfinite(lmin)) or np.any(np.isfinite(lmax)))

    def subset(self, idx):
        """The same problem restricted to frames ``idx`` (used to drop converged frames)."""
        new = object.__new__(EnergyProblem)
        new.__dict__.update(self.__dict__)
        for name in ("di", "df", "ndi", "ndf", "a0", "a2", "c", "lmin", "lmax"):
            setattr(new, name, getattr(self, name)[idx])
        for name in ("q0", "q2", "cq", "q0c", "q2c", "cc"):
            setattr(new, name, getattr(self, name)[:, idx])
        return new

    def preimage(self, phi0, phi2):
        return preimage(self.a0, self.a2, self.c, phi0, phi2)

    def length(self, phi0, phi2):
        a0, _, a2, d = self.preimage(phi0, phi2)
        return arc_length(a0, a2, d, self.ndi, self.ndf)

    def raw(self, phi0, phi2, n_nodes):
        """Energy at angles (n, G) -> (n, G), ignoring the length bounds."""
        if self.energy == "bending":
            e = fast_bending(self.q0, self.q2, self.cq, phi0, phi2, _rule(n_nodes))
        else:
            a0, a1, a2, _ = self.preimage(phi0, phi2)
            e = total_energy(a0, a1, a2, n_nodes)
        return np.where(np.isnan(e), np.inf, e)

    def __call__(self, phi0, phi2, n_nodes):
        """Energy at angles (n, G) -> (n, G); +inf outside the length bounds."""
        if self.energy == "bending" and not self.bounded:
            e = fast_bending(self.q0, self.q2, self.cq, phi0, phi2, _rule(n_nodes))
            return np.where(np.isnan(e), np.inf, e)
        a0, a1, a2, d = self.preimage(phi0, phi2)
        if self.energy == "bending":
            e = bending_energy(a0, a1, a2, n_nodes)
        else:
            e = total_energy(a0, a1, a2, n_nodes)
        if self.bounded:
            ln = arc_length(a0, a2, d, self.ndi, self.ndf)
            slack = 1e-12 * ln
            e = np.where((ln >= self.lmin - slack) & (ln <= self.lmax + slack), e, np.inf)
        return np.where(np.isnan(e), np.inf, e)

    # -- CC ([1] §7, eqs. 85-88 with the factor-2 correction, PH_MATH §2.4) --------------------
    def cc_beta(self):
        """``beta`` of the CC choice (:func:`phshape.curves.quintic_closed_forms.cc_beta`)."""
        return cc_beta(self.di, self.df, self.c[:, 0], self.a0[:, 0], self.a2[:, 0])

    def hc_alpha(self, beta):
        """The HC ``alpha`` at fixed ``beta`` ([1] eq. 86)."""
        return hc_alpha(self.a0[:, 0], self.a2[:, 0], self.c[:, 0], beta)

    def cc_angles(self):
        beta = self.cc_beta()
        alpha = self.hc_alpha(beta)
        return np.mod(alpha - beta / 2.0, TWO_PI), np.mod(alpha + beta / 2.0, TWO_PI)


# finite-difference stencil of the total-energy Newton (in units of FD_STEP): the centre, the
# four axis points and one diagonal point (the mixed derivative to first order in FD_STEP)
_OFFSETS = np.array([[0, 0], [1, 0], [-1, 0], [0, 1], [0, -1], [1, 1]], dtype=float)


def _newton_active(prob, x, n_nodes, n_iter, frame=None, fx=None, tol=None):
    """:func:`_newton` one iteration at a time, dropping (frame, seed) pairs once converged.

    x : (n, 2) angles of independent pairs (prob has one row per pair) -> (n, 2), (n,).
    ``fx`` (n,): the energies at ``x`` with the same rule where the caller has them (NaN where
    not); each later iteration reuses the energy of the point it starts from.
    With ``frame`` (n,) (the frame of each pair), a pair is also dropped after ``PRUNE_AFTER``
    iterations while its energy is above ``PRUNE_RATIO`` times the best of its frame's pairs
    (it cannot win: steps only lower the energy, and it is then close to its local minimum).
    ``tol``: the predicted relative decrease below which a pair is done (``FD_CONVERGED``).
    """
    tol = FD_CONVERGED if tol is None else tol
    n = x.shape[0]
    fx = np.full(n, np.nan) if fx is None else np.array(fx, dtype=float)
    radius = np.full(n, 0.5)
    active = np.arange(n)
    sub = prob
    for it in range(n_iter):
        if frame is not None and it >= PRUNE_AFTER and active.size:
            best = np.full(frame.max() + 1, np.inf)
            np.minimum.at(best, frame, fx)
            keep = ~(fx[active] > PRUNE_RATIO * best[frame[active]])
            active = active[keep]
            sub = sub.subset(keep)
        if frame is not None and it >= DEDUPE_AFTER and active.size:
            keep = ~_duplicates(x, fx, frame, active)
            active = active[keep]
            sub = sub.subset(keep)
        if active.size == 0:
            break
        xa, fa, ra, step, norm = _newton(sub, x[active][:, None, :], n_nodes, 1,
                                         radius=radius[active][:, None], return_state=True,
                                         f_center=fx[active][:, None])
        x[active] = xa[:, 0]
        fx[active] = fa[:, 0]
        radius[active] = ra[:, 0]
        # converged once the step changes the energy by < FD_CONVERGED (relative)
        # or once a step at the finite-difference resolution no longer lowers it (rounding)
        keep = ~(step[:, 0] < tol) & np.isfinite(fa[:, 0]) & ~(norm[:, 0] < FD_TINY)
        active = active[keep]
        sub = sub.subset(keep)
    return x, fx


def _duplicates(x, fx, frame, active):
    """(len(active),) True where an active pair has another pair of its frame within
    ``DEDUPE_DIST`` rad (torus) whose energy is lower (or equal, earlier) and within
    ``DEDUPE_REL`` of its own: both are then converging to the same local minimum (a wall
    between them would raise both energies far above each other), and one is enough.
    ``frame`` (n,) is sorted (pairs frame-major)."""
    n = x.shape[0]
    pos = np.arange(n) - np.searchsorted(frame, frame)
    nf, ns = frame[-1] + 1, pos.max() + 1
    xd = np.full((nf, ns, 2), np.nan)
    fd = np.full((nf, ns), np.inf)
    xd[frame, pos] = x
    fd[frame, pos] = np.where(np.isfinite(fx), fx, np.inf)
    fa, pa = frame[active], pos[active]
    xo, fo = xd[fa], fd[fa]                                     # (m, ns, 2), (m, ns)
    dist = _torus_dist(x[active, None, 0], x[active, None, 1], xo[..., 0], xo[..., 1])
    f = fx[active, None]
    with np.errstate(invalid="ignore"):
        lower = (fo < f) | ((fo == f) & (np.arange(ns)[None] < pa[:, None]))
        close = (dist < DEDUPE_DIST) & (np.abs(fo - f) <= DEDUPE_REL * np.abs(f))
    return np.any(lower & close & (np.arange(ns)[None] != pa[:, None]), axis=1)


def _newton(prob, x, n_nodes, n_iter, radius=None, return_state=False, f_center=None):
    """Vectorised trust-region Newton on the torus for all frames and seeds at once.

    x : (n, S, 2) seeds -> refined angles (n, S, 2) and energies (n, S). ``f_center`` (n, S):
    the energies at the seeds (NaN where unknown, then evaluated); later iterations start from
    the energy of the point they start from.
    """
    n, ns, _ = x.shape
    h = FD_STEP
    if radius is None:
        radius = np.full((n, ns), 0.5)
    fx = np.full((n, ns), np.nan) if f_center is None else np.array(f_center, dtype=float)
    pred = np.full((n, ns), np.inf)
    for _ in range(n_iter):
        # the stencil points; the centre's energy is known except at unknown seeds
        m = _OFFSETS.shape[0] - 1
        pts = x[:, :, None, :] + h * _OFFSETS[1:]  # (n, S, m, 2)
        f = np.empty((n, ns, m + 1))
        f[..., 1:] = prob(pts[..., 0].reshape(n, -1), pts[..., 1].reshape(n, -1),
                          n_nodes).reshape(n, ns, m)
        f[..., 0] = fx
        i, k = np.nonzero(np.isnan(fx))
        if i.size:
            f[i, k, 0] = prob.subset(i)(x[i, k, :1], x[i, k, 1:], n_nodes)[:, 0]
        f0 = f[..., 0]
        fx = f0
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            g1 = (f[..., 1] - f[..., 2]) / (2 * h)
            g2 = (f[..., 3] - f[..., 4]) / (2 * h)
            h11 = (f[..., 1] - 2 * f0 + f[..., 2]) / h**2
            h22 = (f[..., 3] - 2 * f0 + f[..., 4]) / h**2
            # mixed difference from the diagonal point (error O(FD_STEP) relative: Newton's
            # steps stay superlinear; every step is checked on the energy itself)
            h12 = (f[..., 5] - f[..., 1] - f[..., 3] + f0) / h**2
            # modified Newton: eigen-decompose the 2x2 Hessian and use |lambda| (floored), so
            # flat or slightly indefinite valleys are followed instead of stalling
            m = 0.5 * (h11 + h22)
            r = np.hypot(0.5 * (h11 - h22), h12)
            lam1, lam2 = m + r, m - r
            va = np.stack([h12, lam1 - h11], axis=-1)
            vb = np.stack([lam1 - h22, h12], axis=-1)
            na, nb = np.hypot(va[..., 0], va[..., 1]), np.hypot(vb[..., 0], vb[..., 1])
            v1 = np.where((na >= nb)[..., None], va / na[..., None], vb / nb[..., None])
            v1 = np.where(np.isfinite(v1), v1, np.array([1.0, 0.0]))
            v2 = np.stack([-v1[..., 1], v1[..., 0]], axis=-1)
            floor = 1e-8 * np.maximum(np.abs(lam1), np.abs(lam2)) + 1e-300
            c1 = -(g1 * v1[..., 0] + g2 * v1[..., 1]) / np.maximum(np.abs(lam1), floor)
            c2 = -(g1 * v2[..., 0] + g2 * v2[..., 1]) / np.maximum(np.abs(lam2), floor)
            p1 = c1 * v1[..., 0] + c2 * v2[..., 0]
            p2 = c1 * v1[..., 1] + c2 * v2[..., 1]
            norm = np.hypot(p1, p2)
            scale = np.where(norm > radius, radius / norm, 1.0)
            p1, p2 = p1 * scale, p2 * scale
            norm = np.minimum(norm, radius)
            ok = np.isfinite(p1) & np.isfinite(p2)
            p1, p2 = np.where(ok, p1, 0.0), np.where(ok, p2, 0.0)
        xn = x + np.stack([p1, p2], axis=-1)
        fn = prob(xn[..., 0], xn[..., 1], n_nodes)
        with np.errstate(invalid="ignore"):
            accept = fn < f0
        x = np.where(accept[..., None], xn, x)
        fx = np.where(accept, fn, f0)
        # predicted relative decrease of the step; a rejected step is not converged
        with np.errstate(invalid="ignore", divide="ignore"):
            pred = np.where(accept, np.abs(g1 * p1 + g2 * p2) / np.abs(fn), np.inf)
        radius = np.where(accept, np.minimum(np.maximum(radius, 2.0 * norm), 1.0), 0.25 * radius)
        # converged everywhere (steps at the finite-difference resolution): stop early
        if not np.any(np.where(np.isfinite(fx), norm, 0.0) > 1e-7):
            break
    if return_state:
        return x, fx, radius, pred, norm
    return x, fx


def _boundary_search(prob, n_beta=256, n_alpha=24, n_iter=6):
    """Best point on the length bounds L(beta) = L_min or L_max (thesis eq. 3.107).

    L depends on beta only ([1] eq. 62), so the boundary is a few lines beta = const on the
    torus: find the roots by a sampled sign change plus bisection, then minimise over alpha on
    each (grid plus 1-D Newton). Returns phi0, phi2, energy (n,), energy inf where no root.
    """
    n = prob.di.shape[0]
    rows = np.arange(n)
    betas = np.linspace(-np.pi, np.pi, n_beta + 1)[:-1]
    step = betas[1] - betas[0]

    def length(beta):
        return prob.length(-beta / 2.0, beta / 2.0)

    lb = length(np.broadcast_to(betas, (n, n_beta)))
    roots = []
    for bound in (prob.lmin, prob.lmax):
        f = lb - bound
        with np.errstate(invalid="ignore"):
            change = (np.sign(f) != np.sign(np.roll(f, -1, axis=1))) & np.isfinite(f)
        idx = np.argsort(~change, axis=1, kind="stable")[:, :2]
        valid = change[rows[:, None], idx]
        lo = betas[idx]
        hi = lo + step
        flo = f[rows[:, None], idx]
        for _ in range(45):
            mid = 0.5 * (lo + hi)
            fm = length(mid) - bound
            same = np.sign(fm) == np.sign(flo)
            lo = np.where(same, mid, lo)
            flo = np.where(same, fm, flo)
            hi = np.where(same, hi, mid)
        roots.append(np.where(valid, 0.5 * (lo + hi), np.nan))
    beta = np.concatenate(roots, axis=1)  # (n, 4)
    nb = beta.shape[1]
    alphas = (np.arange(n_alpha) + 0.5) * (TWO_PI / n_alpha)
    bb = np.repeat(beta, n_alpha, axis=1)
    aa = np.tile(alphas, nb)[None, :] + 0.0 * bb
    e = prob.raw(aa - bb / 2, aa + bb / 2, GRID_NODES).reshape(n, nb, n_alpha)
    e = np.where(np.isnan(e), np.inf, e)
    alpha = alphas[np.argmin(e, axis=2)]  # (n, nb)
    h = FD_STEP
    rad = np.full(alpha.shape, 0.3)
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        for _ in range(n_iter):
            a3 = alpha[..., None] + h * np.array([0.0, 1.0, -1.0])
            b3 = np.broadcast_to(beta[..., None], a3.shape)
            f = prob.raw((a3 - b3 / 2).reshape(n, -1), (a3 + b3 / 2).reshape(n, -1),
                         SEARCH_NODES).reshape(n, nb, 3)
            g = (f[..., 1] - f[..., 2]) / (2 * h)
            hh = (f[..., 1] - 2 * f[..., 0] + f[..., 2]) / h**2
            p = np.where(hh > 0, -g / hh, -np.sign(g) * rad)
            p = np.clip(p, -rad, rad)
            p = np.where(np.isfinite(p), p, 0.0)
            fn = prob.raw(alpha - beta / 2 + p, alpha + beta / 2 + p, SEARCH_NODES)
            acc = fn < f[..., 0]
            alpha = np.where(acc, alpha + p, alpha)
            rad = np.where(acc, rad, 0.25 * rad)
    ef = prob.raw(alpha - beta / 2, alpha + beta / 2, FINAL_NODES)
    ef = np.where(np.isfinite(beta), ef, np.inf)
    k = np.argmin(ef, axis=1)
    a, b = alpha[rows, k], beta[rows, k]
    return a - b / 2, a + b / 2, ef[rows, k]


# -- analytic search for the bending energy ----------------------------------------------------
# Quaternions below are stored component-first, shape (4, ...), so that every component is a
# contiguous array. Jets are [f, f_0, f_2, f_00, f_02, f_22] (derivatives in phi0, phi2).

def _hopf_jets(d, d1, d2):
    """``B = hopf(d)`` (phi1 = 0) with its first two derivatives along ``d(t)``, and ``|d|``.

    d, d1, d2 : (3, ...) value, first and second derivative of d. ``|d| + d_x`` is evaluated as
    ``(d_y^2 + d_z^2)/(|d| - d_x)`` when ``d_x < 0`` (no cancellation), derivatives included.
    Returns the i, j and k parts of B (its scalar part is 0), each (3, ...) = [value, first,
    second derivative], then |d| and its two derivatives.
    """
    dx, dy, dz = d
    nd = np.sqrt(dx * dx + dy * dy + dz * dz)
    nd1 = (dx * d1[0] + dy * d1[1] + dz * d1[2]) / nd
    nd2 = (d1[0] * d1[0] + d1[1] * d1[1] + d1[2] * d1[2]
           + dx * d2[0] + dy * d2[1] + dz * d2[2] - nd1 * nd1) / nd
    neg = dx < 0.0
    pp = dy * dy + dz * dz
    pp1 = 2.0 * (dy * d1[1] + dz * d1[2])
    pp2 = 2.0 * (d1[1] * d1[1] + d1[2] * d1[2] + dy * d2[1] + dz * d2[2])
    qq = np.where(neg, nd - dx, 1.0)
    qq1 = nd1 - d1[0]
    qq2 = nd2 - d2[0]
    rq = pp / qq
    rq1 = (pp1 - rq * qq1) / qq
    rq2 = (pp2 - 2.0 * rq1 * qq1 - rq * qq2) / qq
    r = np.where(neg, rq, nd + dx)          # 2 sb^2
    r1 = np.where(neg, rq1, nd1 + d1[0])
    r2 = np.where(neg, rq2, nd2 + d2[0])
    sb = np.sqrt(0.5 * r)
    sb1 = 0.25 * r1 / sb
    sb2 = (0.5 * r2 - 2.0 * sb1 * sb1) / (2.0 * sb)
    u = 0.5 / sb
    u1 = -u * sb1 / sb
    u2 = u * (2.0 * sb1 * sb1 / (sb * sb) - sb2 / sb)
    # the i, j, k parts of B, each with its two derivatives (the scalar part is 0)
    bi = np.stack([sb, sb1, sb2])
    bj = np.stack([dy * u, d1[1] * u + dy * u1, d2[1] * u + 2.0 * d1[1] * u1 + dy * u2])
    bk = np.stack([dz * u, d1[2] * u + dz * u1, d2[2] * u + 2.0 * d1[2] * u1 + dz * u2])
    return bi, bj, bk, nd, nd1, nd2


# rows of the products vector X of :func:`bending_jets` (all the coefficients are linear in X)
_XP, _XU, _XW = 0, 4, 16          # conj(A0) A2 (4); conj(A0) B^(k) (4 x 3); conj(B^(k)) A2 (4 x 3)
_XND, _XNDI, _XNDF = 28, 31, 32   # |d| and its two derivatives; |di|; |df|
_NX = 33


def _jet_coefficients(x):
    """Jets of the sigma Bernstein coefficients and of vect(Ai* Aj) from the products ``x``.

    x : (_NX, ...) = conj(A0) A2, conj(A0) B^(k), conj(B^(k)) A2 (k = 0, 1, 2: B and its beta
    derivatives), |d|, |d|', |d|'', |di|, |df|. Returns sig (6, 5, ...), mj, mk (6, 3, ...)
    (jets [value, d/dphi0, d/dphi2, d2/dphi0^2, d2/dphi0 dphi2, d2/dphi2^2]). The map is linear
    in ``x``: :class:`_JetRule` applies it once to the unit vectors (its matrix ``m``), and
    :func:`bending_jets` then forms all the coefficient jets of a block in one matrix product.
    """
    shp = x.shape[1:]
    p = x[_XP:_XP + 4]
    u, u1, u2 = (x[_XU + k:_XU + 12:3] for k in range(3))
    w, w1, w2 = (x[_XW + k:_XW + 12:3] for k in range(3))
    nd, nd1, nd2, ndi, ndf = x[_XND], x[_XND + 1], x[_XND + 2], x[_XNDI], x[_XNDF]
    # (dot, j, k) of conj(X) Y for X, Y in {x, x i}: from P = conj(x) y,
    # conj(x i) y = -i P, conj(x) y i = P i, conj(x i) y i = -i P i.
    t = lambda q: q[[0, 2, 3]]  # noqa: E731
    ti = lambda q: np.stack([q[1], q[3], -q[2]])  # noqa: E731
    to = lambda q: np.stack([-q[1], q[3], -q[2]])  # noqa: E731
    p02 = np.empty((6, 3) + shp)     # jets of F(A0, A2)
    p02[0] = t(p)
    p02[1] = ti(p)
    p02[2] = to(p)
    p02[3] = -p02[0]
    p02[4] = np.stack([p[0], -p[2], -p[3]])
    p02[5] = p02[3]
    tu1, tu2, tiu1 = t(u1), t(u2), ti(u1)
    p0b = np.empty((6, 3) + shp)     # jets of F(A0, B), B' = (-b1, b1), B'' = (b2, -b2, b2)
    p0b[0] = t(u)
    p0b[1] = ti(u) - tu1
    p0b[2] = tu1
    p0b[3] = tu2 - p0b[0] - 2.0 * tiu1
    p0b[4] = tiu1 - tu2
    p0b[5] = tu2
    tw1, tw2, tow1 = t(w1), t(w2), to(w1)
    pb2 = np.empty((6, 3) + shp)     # jets of F(B, A2)
    pb2[0] = t(w)
    pb2[1] = -tw1
    pb2[2] = tw1 + to(w)
    pb2[3] = tw2
    pb2[4] = -tw2 - tow1
    pb2[5] = tw2 + 2.0 * tow1 - pb2[0]
    d02, d0b, db2 = p02[:, 0], p0b[:, 0], pb2[:, 0]
    sig = np.zeros((6, 5) + shp)     # sigma Bernstein coefficients ([1] eq. 24)
    sig[0, 0] = ndi
    sig[0, 4] = ndf
    sig[:, 1] = 0.25 * d0b - 0.75 * d02
    sig[0, 1] -= 0.75 * ndi
    sig[:, 3] = 0.25 * db2 - 0.75 * d02
    sig[0, 3] -= 0.75 * ndf
    a11 = 1.125 * d02 - 0.375 * (d0b + db2)           # |A1|^2
    a11[0] += nd / 16.0 + 0.5625 * (ndi + ndf)
    a11[1] -= nd1 / 16.0
    a11[2] += nd1 / 16.0
    a11[3] += nd2 / 16.0
    a11[4] -= nd2 / 16.0
    a11[5] += nd2 / 16.0
    sig[:, 2] = (2.0 * d02 + 4.0 * a11) / 6.0
    mj = np.empty((6, 3) + shp)      # (j, k) of M01, M02, M12 = vect(Ai* Aj)
    mk = np.empty((6, 3) + shp)
    mj[:, 1], mk[:, 1] = p02[:, 1], p02[:, 2]
    mj[:, 0] = 0.25 * p0b[:, 1] - 0.75 * p02[:, 1]
    mk[:, 0] = 0.25 * p0b[:, 2] - 0.75 * p02[:, 2]
    mj[:, 2] = 0.25 * pb2[:, 1] - 0.75 * p02[:, 1]
    mk[:, 2] = 0.25 * pb2[:, 2] - 0.75 * p02[:, 2]
    return sig, mj, mk


class _JetRule:
    """Gauss-Legendre rule laid out for :func:`bending_jets`.

    ``m`` (66, _NX): ``_jet_coefficients`` as a matrix acting on the products vector (rows: the
    jets of the 5 sigma coefficients, then per jet the 3 j and the 3 k parts of vect(Ai* Aj)), so
    that :func:`bending_jets` forms all coefficient jets in one matrix product.
    """

    def __init__(self, n):
        r = _rule(n)
        self.bsT = np.ascontiguousarray(r.bs.T)  # (nt, 5)
        self.bwT = np.ascontiguousarray(r.bw.T)  # (nt, 3)
        self.w4 = 4.0 * r.w
        self.n = n
        sig, mj, mk = _jet_coefficients(np.eye(_NX))   # (6, 5, _NX), (6, 3, _NX)
        wjk = np.stack([mj, mk], axis=1).reshape(36, _NX)       # rows (jet, j/k, coefficient)
        self.m = np.ascontiguousarray(np.concatenate([sig.reshape(30, _NX), wjk]))  # (66, _NX)


_JET_RULES: dict[int, _JetRule] = {}


def _jet_rule(n):
    if n not in _JET_RULES:
        _JET_RULES[n] = _JetRule(n)
    return _JET_RULES[n]


def bending_jets(q0, q2, c, ndi, ndf, phi0, phi2, n_nodes):
    """Bending energy with its exact gradient and Hessian in (phi0, phi2) (PH_MATH §2.1, §5).

    q0, q2 : (4, N) preimages at angle 0; c : (3, N); ndi, ndf : (N,) = |di|, |df|;
    phi0, phi2 : (N,). Returns the jets (6, N) = [E, E_0, E_2, E_00, E_02, E_22] (n_nodes-point
    Gauss-Legendre rule, the same quadrature as ``fast_bending``) and the arc length (N,).

    A0 depends on phi0 only (d/dphi0 A0 = A0 i), A2 on phi2 only, B on beta = phi2 - phi0 only
    (through d(beta), d' = 5 sym(A0, A2 i), d'' = -5 sym(A0, A2)), A1 = B/4 - 3(A0 + A2)/4. The
    coefficients of sigma and of w = vect(A* A') are bilinear in (A0, B, A2), so their jets are
    linear in the products conj(A0) A2, conj(A0) B^(k), conj(B^(k)) A2 (``_jet_coefficients``),
    formed in one matrix product (``_JetRule.m``), then evaluated at the nodes (Bernstein).
    """
    return _jets_in_blocks(q0, q2, c, ndi, ndf, phi0, phi2, n_nodes)


def _jets_in_blocks(q0, q2, c, ndi, ndf, phi0, phi2, n_nodes, sym_cs=None):
    """:func:`bending_jets` in blocks of about ``JET_BLOCK`` node values (``sym_cs``: see
    :func:`_bending_jets_block`)."""
    step = max(64, JET_BLOCK // _jet_rule(n_nodes).n)
    if np.ndim(phi0) != 1 or phi0.shape[0] <= step:
        return _bending_jets_block(q0, q2, c, ndi, ndf, phi0, phi2, n_nodes, sym_cs)
    n = phi0.shape[0]
    ndi, ndf = np.broadcast_to(ndi, (n,)), np.broadcast_to(ndf, (n,))
    out = np.empty((6, n))
    length = np.empty(n)
    for lo in range(0, n, step):
        sl = slice(lo, lo + step)
        cs = None if sym_cs is None else (sym_cs[0][:, sl], sym_cs[1][:, sl])
        out[:, sl], length[sl] = _bending_jets_block(q0[:, sl], q2[:, sl], c[:, sl], ndi[sl],
                                                     ndf[sl], phi0[sl], phi2[sl], n_nodes, cs)
    return out, length


def _bending_jets_block(q0, q2, c, ndi, ndf, phi0, phi2, n_nodes, sym_cs=None):
    """:func:`bending_jets` for one block of pairs.

    ``sym_cs``: (sym(q0, q2), 2 vect(q0 q2*)) (3, N) each, when the caller has them; then
    sym(A0, A2) = cos(beta) sym(q0, q2) + sin(beta) 2 vect(q0 q2*) and its beta derivative
    sym(A0, A2 i) follow in closed form (beta = phi2 - phi0).
    """
    jr = _jet_rule(n_nodes)
    shp = phi0.shape
    a0 = cf_rot_i(q0, phi0)
    a2 = cf_rot_i(q2, phi2)
    if sym_cs is None:
        sym = cf_sym_sandwich(a0, a2)
        dsym = cf_sym_sandwich(a0, cf_mul_i(a2))
    else:
        beta = phi2 - phi0
        cb, sb = np.cos(beta), np.sin(beta)
        sym = cb * sym_cs[0] + sb * sym_cs[1]
        dsym = cb * sym_cs[1] - sb * sym_cs[0]
    d = c + 5.0 * sym
    y1, y2, y3, nd, nd1, nd2 = _hopf_jets(d, 5.0 * dsym, -5.0 * sym)
    x = np.empty((_NX,) + shp)
    x[_XP:_XP + 4] = cf_conj_mul(a0, a2)
    # conj(A0) B^(k) and conj(B^(k)) A2 (B^(k) has no scalar part), written in place
    e0, e1, e2, e3 = a0[:, None]
    f0, f1, f2, f3 = a2[:, None]
    xu = x[_XU:_XU + 12].reshape((4, 3) + shp)
    xu[0] = e1 * y1 + e2 * y2 + e3 * y3
    xu[1] = e0 * y1 - e2 * y3 + e3 * y2
    xu[2] = e0 * y2 + e1 * y3 - e3 * y1
    xu[3] = e0 * y3 - e1 * y2 + e2 * y1
    xw = x[_XW:_XW + 12].reshape((4, 3) + shp)
    xw[0] = y1 * f1 + y2 * f2 + y3 * f3
    xw[1] = -y1 * f0 - y2 * f3 + y3 * f2
    xw[2] = y1 * f3 - y2 * f0 - y3 * f1
    xw[3] = -y1 * f2 + y2 * f1 - y3 * f0
    x[_XND], x[_XND + 1], x[_XND + 2], x[_XNDI], x[_XNDF] = nd, nd1, nd2, ndi, ndf
    y = jr.m @ x.reshape(_NX, -1)                                      # (66, N)
    s = jr.bsT @ y[:30].reshape(6, 5, -1)                              # (6, nt, N)
    wq = (jr.bwT @ y[30:].reshape(12, 3, -1)).reshape(6, 2, jr.n, -1)  # (jet, j/k, nt, N)
    # E = sum_t w4 n / s^3 with n = |w|^2 = wj^2 + wk^2; its jets by the product rule, each
    # sum over (j/k, nodes) one einsum: with wh = w4 / s^3, p = s_x / s, q = wh n,
    # n_x = 2 w0.w_x and n_xy = 2 (w_x.w_y + w0.w_xy)
    inv = 1.0 / s[0]
    wh = inv * inv
    wh *= inv
    wh *= jr.w4[:, None]
    p = s[1:3] * inv                                                   # (2, nt, N)
    w0, w1, w2 = wq[0], wq[1:3], wq[3:6]
    q = np.einsum("ctn,ctn->tn", w0, w0)
    q *= wh
    half = np.einsum("ctn,ictn->itn", w0, w1)                          # n_x / 2
    half *= wh
    e_q = q.sum(axis=0)
    e_qp = np.einsum("tn,itn->in", q, p)
    e_qpp = np.einsum("tn,itn,jtn->ijn", q, p, p)
    e_qs = np.einsum("tn,ktn,tn->kn", q, s[3:6], inv)
    e_h = half.sum(axis=1)
    e_hp = np.einsum("itn,jtn->ijn", half, p)
    e_11 = np.einsum("tn,ictn,jctn->ijn", wh, w1, w1)
    e_02 = np.einsum("tn,ctn,kctn->kn", wh, w0, w2)
    out = np.empty((6, s.shape[2]))
    out[0] = e_q
    out[1] = 2.0 * e_h[0] - 3.0 * e_qp[0]
    out[2] = 2.0 * e_h[1] - 3.0 * e_qp[1]
    out[3] = 2.0 * (e_11[0, 0] + e_02[0]) - 12.0 * e_hp[0, 0] + 12.0 * e_qpp[0, 0] - 3.0 * e_qs[0]
    out[4] = (2.0 * (e_11[0, 1] + e_02[1]) - 6.0 * (e_hp[0, 1] + e_hp[1, 0])
              + 12.0 * e_qpp[0, 1] - 3.0 * e_qs[1])
    out[5] = 2.0 * (e_11[1, 1] + e_02[2]) - 12.0 * e_hp[1, 1] + 12.0 * e_qpp[1, 1] - 3.0 * e_qs[2]
    length = (15.0 * (ndi + ndf) + nd - 10.0 * x[_XP]) / 120.0
    return out.reshape((6,) + shp), length


def _newton_step(jet, radius):
    """Modified Newton step from jets (|eigenvalues|, floored) clipped to the trust radius.

    Returns the step (p0, p2), its length, and whether it is a plain Newton step (convex, inside
    the trust region).
    """
    g1, g2, h11, h12, h22 = jet[1], jet[2], jet[3], jet[4], jet[5]
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        m = 0.5 * (h11 + h22)
        r = np.hypot(0.5 * (h11 - h22), h12)
        lam1, lam2 = m + r, m - r
        va0, va1 = h12, lam1 - h11
        vb0, vb1 = lam1 - h22, h12
        na, nb = np.hypot(va0, va1), np.hypot(vb0, vb1)
        usea = na >= nb
        v0 = np.where(usea, va0 / na, vb0 / nb)
        v1 = np.where(usea, va1 / na, vb1 / nb)
        bad = ~(np.isfinite(v0) & np.isfinite(v1))
        v0 = np.where(bad, 1.0, v0)
        v1 = np.where(bad, 0.0, v1)
        floor = 1e-8 * np.maximum(np.abs(lam1), np.abs(lam2)) + 1e-300
        c1 = -(g1 * v0 + g2 * v1) / np.maximum(np.abs(lam1), floor)
        c2 = -(g2 * v0 - g1 * v1) / np.maximum(np.abs(lam2), floor)
        p1 = c1 * v0 - c2 * v1
        p2 = c1 * v1 + c2 * v0
        norm = np.hypot(p1, p2)
        inside = norm <= radius
        scale = np.where(inside, 1.0, radius / norm)
        p1, p2 = p1 * scale, p2 * scale
        ok = np.isfinite(p1) & np.isfinite(p2)
        p1, p2 = np.where(ok, p1, 0.0), np.where(ok, p2, 0.0)
        newton = (lam2 > 0.0) & inside & ok
    return p1, p2, np.where(ok, np.minimum(norm, radius), 0.0), newton


class Pairs:
    """Component-first data of independent (frame, seed) pairs for the analytic Newton."""

    def __init__(self, prob, idx):
        self.q0 = prob.q0c[:, idx]
        self.q2 = prob.q2c[:, idx]
        self.c = prob.cc[:, idx]
        self.ndi = prob.ndi[idx, 0]
        self.ndf = prob.ndf[idx, 0]
        self.bounded = prob.bounded
        self.lmin = prob.lmin[idx, 0]
        self.lmax = prob.lmax[idx, 0]
        # sym(A0, A2) depends on beta only: its two coefficients (``_bending_jets_block``)
        self.sym_c = cf_sym_sandwich(self.q0, self.q2)
        self.sym_s = 2.0 * cf_mul_conj(self.q0, self.q2)[1:]

    def jets(self, phi0, phi2, n_nodes, sel=None):
        if sel is None:
            q0, q2, c, ndi, ndf, lmin, lmax = (self.q0, self.q2, self.c, self.ndi, self.ndf,
                                               self.lmin, self.lmax)
            sym_cs = (self.sym_c, self.sym_s)
        else:
            q0, q2, c = self.q0[:, sel], self.q2[:, sel], self.c[:, sel]
            ndi, ndf, lmin, lmax = self.ndi[sel], self.ndf[sel], self.lmin[sel], self.lmax[sel]
            sym_cs = (self.sym_c[:, sel], self.sym_s[:, sel])
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            jet, ln = _jets_in_blocks(q0, q2, c, ndi, ndf, phi0, phi2, n_nodes, sym_cs)
            ok = np.isfinite(jet[0])
            if self.bounded:
                slack = 1e-12 * ln
                ok &= (ln >= lmin - slack) & (ln <= lmax + slack)
        jet[0] = np.where(ok, jet[0], np.inf)
        return jet


def _newton_jets(pairs, phi0, phi2, n_nodes, n_iter, tol, radius=0.5, jet=None):
    """Vectorised trust-region Newton with exact derivatives, one row per independent pair.

    A pair is done once its plain Newton step is shorter than ``tol``: that step is taken
    without a further evaluation (the error after it is ~tol^2, quadratic convergence), so the
    returned jets are those of the last evaluated point. A pair whose trust region has
    collapsed is done too. Returns the angles and the jets.
    """
    phi0 = np.array(phi0, dtype=float)
    phi2 = np.array(phi2, dtype=float)
    n = phi0.shape[0]
    if jet is None:
        jet = pairs.jets(phi0, phi2, n_nodes)
    radius = np.full(n, radius)
    active = np.arange(n)
    for _ in range(n_iter):
        if active.size == 0:
            break
        ja = jet[:, active]
        ra = radius[active]
        p1, p2, norm, newton = _newton_step(ja, ra)
        y0, y2 = phi0[active] + p1, phi2[active] + p2
        # a plain Newton step shorter than tol is taken without checking (quadratic
        # convergence: the error after it is ~tol^2), and the pair is done
        last = newton & (norm <= tol)
        if np.any(last):
            il = active[last]
            phi0[il], phi2[il] = y0[last], y2[last]
            keep = ~last
            active, ja, ra = active[keep], ja[:, keep], ra[keep]
            y0, y2, norm, newton = y0[keep], y2[keep], norm[keep], newton[keep]
            if active.size == 0:
                break
        jn = pairs.jets(y0, y2, n_nodes, None if active.size == n else active)
        fa, fn = ja[0], jn[0]
        with np.errstate(invalid="ignore"):
            # near the minimum the energy change is below rounding: take the Newton step anyway
            acc = (fn < fa) | (newton & (norm < 1e-6) & (fn <= fa + 1e-13 * np.abs(fa)))
        acc &= np.isfinite(fn)
        ia = active[acc]
        phi0[ia], phi2[ia] = y0[acc], y2[acc]
        jet[:, ia] = jn[:, acc]
        radius[active] = np.where(acc, np.minimum(np.maximum(ra, 2.0 * norm), 1.0), 0.25 * ra)
        done = (~acc & (ra < 1e-12)) | ~np.isfinite(fa)
        active = active[~done]
    return phi0, phi2, jet


def _grid_nodes(r, coef):
    """s0, sc, ss (sigma) and n0, nc, ns (the numerator |w|^2) of :func:`grid_bending` at the
    nodes of rule ``r``, (K, 6, nt, n), from the 19 coefficients ``coef`` (K, 19, n) per beta.

    Columns of ``coef``: the 5 Bernstein coefficients of s0, the 3 inner ones of sc and of ss;
    then, with p, u, w the (j, k) parts of A0* A2, A0* B, B* A2: |p|^2, |u|^2, u.w, |w|^2, p.u,
    p.w, p x u, p x w. At the nodes wj0 + i wk0 = lin p and wc - i ws = (bw0 u + bw2 w)/4 (as
    complex numbers j + i k), so n0 = |wj0 + i wk0|^2 + |wc - i ws|^2, nc = 2 (wj0 wc - wk0 ws)
    and ns = 2 (wj0 ws + wk0 wc) are those products times the node weights of ``_GridRule``.
    """
    nt = r.w.shape[0]
    if nt not in _GRID_RULES:
        _GRID_RULES[nt] = _GridRule(r)
    g = _GRID_RULES[nt]
    k, _, n = coef.shape
    out = np.empty((k, 6, nt, n))
    np.matmul(g.bs, coef[:, 0:5], out=out[:, 0])
    np.matmul(g.bs3, coef[:, 5:11].reshape(k, 2, 3, n), out=out[:, 1:3])
    np.matmul(g.n0, coef[:, 11:15], out=out[:, 3])
    np.matmul(g.nc, coef[:, 15:19].reshape(k, 2, 2, n), out=out[:, 4:6])
    return out


class _GridRule:
    """Node matrices of :func:`_grid_nodes` for one Gauss-Legendre rule."""

    def __init__(self, r):
        bs = r.bs.T                                            # (nt, 5)
        bw0, bw2 = r.bw[0], r.bw[2]                            # (nt,)
        lin = r.bw[1] - 0.75 * (bw0 + bw2)
        self.bs = np.ascontiguousarray(bs)
        self.bs3 = np.ascontiguousarray(bs[:, 1:4])
        self.n0 = np.ascontiguousarray(np.stack([lin * lin, 0.0625 * bw0 * bw0,
                                                 0.125 * bw0 * bw2, 0.0625 * bw2 * bw2], 1))
        self.nc = np.ascontiguousarray(np.stack([0.5 * lin * bw0, 0.5 * lin * bw2], 1))


_GRID_RULES: dict[int, _GridRule] = {}


def grid_bending(prob, n_beta=GRID, n_alpha=GRID, n_nodes=GRID_NODES, dtype=np.float64):
    """Bending energy on a coarse grid of the torus, using its structure in (alpha, beta).

    With alpha = (phi0 + phi2)/2, beta = phi2 - phi0 and the gauge factor exp(-alpha i), the
    preimage is A0 = q0 exp(-beta/2 i), A2 = q2 exp(beta/2 i), A1 = B exp(-alpha i)/4 - 3(A0+A2)/4
    with B = B(beta): at fixed beta, sigma(t) and w(t) are affine in (cos alpha, sin alpha), so
    B is solved once per beta and every alpha costs a few operations per node. The square
    [0, 2 pi)^2 in (alpha, beta) is a fundamental domain of the (phi0, phi2) torus. Arrays are
    laid out frames-last so that every elementwise loop runs over the frames.
    The search ranks its grid in single precision (``dtype=np.float32``, relative error ~1e-6,
    faster): the grid only picks seeds, every energy that decides is recomputed.
    Returns phi0, phi2, E (n, n_beta * n_alpha); E = inf outside the length bounds.
    """
    r = _rule(n_nodes)
    n = prob.di.shape[0]
    beta = np.arange(n_beta) * (TWO_PI / n_beta)                              # (K,)
    alpha = (np.arange(n_alpha)[None, :] + 0.5 + 0.5 * (np.arange(n_beta)[:, None] % 2)) * (
        TWO_PI / n_alpha)                                                      # (K, M)
    a0 = cf_rot_i(prob.q0c[:, None, :], -0.5 * beta[:, None])                   # (4, K, n)
    a2 = cf_rot_i(prob.q2c[:, None, :], 0.5 * beta[:, None])
    cb, sb = np.cos(beta)[:, None], np.sin(beta)[:, None]                      # (K, 1)
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        # sym(A0, A2) = cos(beta) sym(q0, q2) + sin(beta) 2 vect(q0 q2*), and
        # A0* A2 = exp(beta/2 i) q0* q2 exp(beta/2 i): its j, k parts do not depend on beta
        sym_c = cf_sym_sandwich(prob.q0c, prob.q2c)[:, None, :]                 # (3, 1, n)
        sym_s = 2.0 * cf_mul_conj(prob.q0c, prob.q2c)[1:, None, :]
        b, nd = cf_hopf(prob.cc[:, None, :] + 5.0 * (cb * sym_c + sb * sym_s))
        pc = cf_conj_mul(prob.q0c, prob.q2c)                                   # (4, n)
        p = (pc[0] * cb - pc[1] * sb, None, pc[2], pc[3])
        u = cf_conj_mul(a0, b)
        w = cf_conj_mul(b, a2)
        ndi, ndf = prob.ndi[:, 0], prob.ndf[:, 0]                              # (n,)
        p0 = p[0]                                                              # (K, n)
        # sigma(t) = s0 + cos(alpha) sc + sin(alpha) ss and the numerator
        # |w|^2 = n0 + cos(alpha) nc + sin(alpha) ns at fixed beta; s0 ... ns at the nodes are
        # linear in the 19 coefficients below (``_grid_nodes``). sigma is scaled by
        # 1/(|di| + |df|) and the numerator by its cube: the energy is unchanged and the
        # (K, M, nt, n) arrays stay far from overflow in single precision
        scale = 1.0 / (ndi + ndf)
        s3 = scale * scale * scale
        coef = np.empty((n_beta, 19, n))
        coef[:, 0] = ndi * scale
        coef[:, 1] = -0.75 * (ndi + p0) * scale
        coef[:, 2] = (2.0 * p0 + 4.0 * (nd / 16.0 + 0.5625 * (ndi + ndf + 2.0 * p0))) / 6.0 * scale
        coef[:, 3] = -0.75 * (p0 + ndf) * scale
        coef[:, 4] = ndf * scale
        coef[:, 5] = 0.25 * u[0] * scale
        coef[:, 6] = -0.25 * (u[0] + w[0]) * scale
        coef[:, 7] = 0.25 * w[0] * scale
        coef[:, 8] = 0.25 * u[1] * scale
        coef[:, 9] = -0.25 * (u[1] - w[1]) * scale
        coef[:, 10] = -0.25 * w[1] * scale
        coef[:, 11] = (p[2] * p[2] + p[3] * p[3]) * s3
        coef[:, 12] = (u[2] * u[2] + u[3] * u[3]) * s3
        coef[:, 13] = (u[2] * w[2] + u[3] * w[3]) * s3
        coef[:, 14] = (w[2] * w[2] + w[3] * w[3]) * s3
        coef[:, 15] = (p[2] * u[2] + p[3] * u[3]) * s3
        coef[:, 16] = (p[2] * w[2] + p[3] * w[3]) * s3
        coef[:, 17] = (p[3] * u[2] - p[2] * u[3]) * s3
        coef[:, 18] = (p[3] * w[2] - p[2] * w[3]) * s3
        nt = r.w.shape[0]
        # (K, 2, 3, nt n): [s0, sc, ss] and [n0, nc, ns], then combined with [1, cos, sin]
        coef = _grid_nodes(r, coef).astype(dtype).reshape(n_beta, 2, 3, nt * n)
        trig = np.stack([np.ones_like(alpha), np.cos(alpha), np.sin(alpha)], axis=-1)
        sn = (trig.astype(dtype)[:, None] @ coef).reshape(n_beta, 2, n_alpha, nt, n)
        sig, num = sn[:, 0], sn[:, 1]                                          # (K, M, nt, n)
        den = sig * sig
        den *= sig
        num /= den
        e = np.einsum("t,kmtn->nkm", (4.0 * r.w).astype(dtype), num).astype(float)  # (n, K, M)
        e = np.where(np.isnan(e), np.inf, e)
        if prob.bounded:
            ln = ((15.0 * (ndi + ndf) + nd - 10.0 * p0) / 120.0).T                # (n, K)
            slack = 1e-12 * ln
            ok = (ln >= prob.lmin - slack) & (ln <= prob.lmax + slack)
            e = np.where(ok[:, :, None], e, np.inf)
    bb = np.broadcast_to(beta[:, None], alpha.shape)
    phi0 = np.broadcast_to((alpha - 0.5 * bb).ravel(), (n, alpha.size))
    phi2 = np.broadcast_to((alpha + 0.5 * bb).ravel(), (n, alpha.size))
    return phi0, phi2, e.reshape(n, -1)


def _torus_dist(a0, a2, b0, b2):
    d0 = np.mod(a0 - b0 + np.pi, TWO_PI) - np.pi
    d2 = np.mod(a2 - b2 + np.pi, TWO_PI) - np.pi
    return np.hypot(d0, d2)


def _search_bending(prob, search_nodes, grid_nodes, n_grid_seeds=1):
    """Steps 1-3 of :func:`_min_energy_bending`: returns the angles, their search energies and
    the CC angles. With ``n_grid_seeds > 1`` the best ``n_grid_seeds`` grid points are all
    refined (no same-basin shortcut)."""
    n = prob.di.shape[0]
    rows = np.arange(n)
    if n > GRID_BLOCK:
        parts = [grid_bending(prob.subset(np.arange(lo, min(n, lo + GRID_BLOCK))),
                               n_nodes=grid_nodes, dtype=GRID_DTYPE)
                 for lo in range(0, n, GRID_BLOCK)]
    else:
        parts = [grid_bending(prob, n_nodes=grid_nodes, dtype=GRID_DTYPE)]
    # the grid points are the same for every frame; the energies (n, G) made C-contiguous
    # block by block (argmin copies a non-contiguous array whole)
    g0, g2 = parts[0][0][0], parts[0][1][0]
    e_grid = np.concatenate([np.ascontiguousarray(q[2]) for q in parts])
    best = np.argmin(e_grid, axis=1)
    gb0, gb2 = g0[best], g2[best]
    cc0, cc2 = prob.cc_angles()
    if prob.bounded:
        beta = gb2 - gb0
        alpha = prob.hc_alpha(beta)
        s0, s2 = alpha - beta / 2, alpha + beta / 2
    else:
        s0, s2 = cc0, cc2
    x0, x2, jet = _newton_jets(Pairs(prob, rows), s0, s2, search_nodes, SEARCH_ITERS,
                               SEARCH_TOL)
    f = jet[0]
    if n_grid_seeds > 1:
        top = np.argsort(e_grid, axis=1)[:, :n_grid_seeds]
        idx = np.repeat(rows, n_grid_seeds)
        sel = top.ravel()
        z0, z2 = g0[sel], g2[sel]
        ok = np.isfinite(e_grid[idx, sel])
        idx, z0, z2 = idx[ok], z0[ok], z2[ok]
    else:
        need = (~(_torus_dist(x0, x2, gb0, gb2) <= SAME_BASIN * TWO_PI / GRID)
                | ~np.isfinite(f) | prob.bounded)
        idx = np.nonzero(need & np.isfinite(e_grid[rows, best]))[0]
        z0, z2 = gb0[idx], gb2[idx]
    if idx.size:
        y0, y2, jy = _newton_jets(Pairs(prob, idx), z0, z2, search_nodes, SEARCH_ITERS,
                                  SEARCH_TOL)
        for s_ in range(max(1, n_grid_seeds)):
            # one seed per frame at a time (idx is frame-major, frames may repeat)
            first = np.ones(idx.size, dtype=bool) if n_grid_seeds == 1 else (
                np.arange(idx.size) == np.searchsorted(idx, idx) + s_)
            fy = np.where(first, jy[0], np.inf)
            better = fy < f[idx]
            k = idx[better]
            x0[k], x2[k], f[k] = y0[better], y2[better], fy[better]
    return x0, x2, f, cc0, cc2


def _min_energy_bending(prob):
    """Global minimum of the bending energy for a block of frames (analytic derivatives).

    1. coarse grid (``grid_bending``, ``GRID_NODES`` rule) and the CC choice (HC alpha at the
       best grid beta when length bounds are given);
    2. Newton from that seed (``BENDING_SEARCH_NODES`` rule, exact gradient and Hessian);
    3. Newton from the best grid point too, for every frame whose best grid point is not next to
       the minimum found in 2 (farther than ``SAME_BASIN`` grid spacings; always when bounded);
       the lower of the two wins;
    4. frames whose search energy is off by more than ``QUAD_CHECK`` (relative) from the
       ``POLISH_NODES`` rule (peaked integrands: very unequal end speeds) repeat 1-3 with the
       ``ACCURATE_SEARCH_NODES`` / ``ACCURATE_GRID_NODES`` rules, refining the best
       ``ACCURATE_GRID_SEEDS`` grid points;
    5. the winner is polished with the ``POLISH_NODES`` rule until the Newton step is below
       ``POLISH_TOL``; the result is compared with CC at ``FINAL_NODES`` as before.
    """
    n = prob.di.shape[0]
    rows = np.arange(n)
    x0, x2, f, cc0, cc2 = _search_bending(prob, BENDING_SEARCH_NODES, GRID_NODES)
    pairs = Pairs(prob, rows)
    jet = pairs.jets(x0, x2, POLISH_NODES)
    with np.errstate(invalid="ignore"):
        redo = ~(np.abs(jet[0] - f) <= QUAD_CHECK * np.abs(jet[0]))
    idx = np.nonzero(redo)[0]
    if idx.size:
        y0, y2, _, _, _ = _search_bending(prob.subset(idx), ACCURATE_SEARCH_NODES,
                                          ACCURATE_GRID_NODES, ACCURATE_GRID_SEEDS)
        x0[idx], x2[idx] = y0, y2
        jet[:, idx] = pairs.jets(y0, y2, POLISH_NODES, idx)
    x0, x2, jet = _newton_jets(pairs, x0, x2, POLISH_NODES, POLISH_ITERS, POLISH_TOL, jet=jet)
    if prob.bounded:
        fw = prob(x0[:, None], x2[:, None], FINAL_NODES)[:, 0]
        return _finish(prob, x0, x2, fw, cc0, cc2)
    # the winner and CC at the final rule in one evaluation
    fw = prob(np.stack([x0, cc0], axis=1), np.stack([x2, cc2], axis=1), FINAL_NODES)
    return _finish(prob, x0, x2, fw[:, 0], cc0, cc2, e_cc=fw[:, 1])


def _finish(prob, phi0, phi2, e_best, cc0, cc2, e_cc=None):
    """Bounds (boundary search) or the never-worse-than-CC rule, then wrap the angles.

    ``e_cc``: CC's energy at ``FINAL_NODES`` when the caller has it."""
    if prob.bounded:
        # a bound-active optimum lies on L(beta) = bound; compare with the interior result
        b0, b2, eb = _boundary_search(prob)
        use_b = eb < e_best
        phi0 = np.where(use_b, b0, phi0)
        phi2 = np.where(use_b, b2, phi2)
        e_best = np.where(use_b, eb, e_best)
        # the boundary point itself must respect the other bound
        ln = prob.length(phi0[:, None], phi2[:, None])[:, 0]
        e_best = np.where((ln >= prob.lmin[:, 0] - 1e-9 * ln)
                          & (ln <= prob.lmax[:, 0] + 1e-9 * ln), e_best, np.inf)
    else:
        # never worse than CC
        if e_cc is None:
            e_cc = prob(cc0[:, None], cc2[:, None], FINAL_NODES)[:, 0]
        use_cc = e_cc < e_best
        phi0 = np.where(use_cc, cc0, phi0)
        phi2 = np.where(use_cc, cc2, phi2)
    feasible = np.isfinite(e_best)
    return np.mod(phi0, TWO_PI), np.mod(phi2, TWO_PI), feasible


def _valley_quartic(ph, uh, wh, t):
    """``|P(t)|^2 - |Q(t)|^2`` and ``P(t)``, ``Q(t)`` of :func:`valley_points`."""
    pt = 2.0 * ph * (t * (1.0 - t) - 0.75 * ((1.0 - t) ** 2 + t * t))
    qt = 0.5 * ((1.0 - t) ** 2 * uh + t * t * wh)
    return (pt * np.conj(pt)).real - (qt * np.conj(qt)).real, pt, qt


def valley_points(prob, n_beta=VALLEY_BETAS, reach=VALLEY_REACH, step=VALLEY_STEP):
    """Points of the torus where the curve has an inflection just outside [0, 1] (analytic).

    The total energy has walls where ``z = w_j + i w_k`` has a real root in [0, 1] (an
    inflection: E = inf) and, along the same curves of the torus where the root is real but
    just outside [0, 1], narrow valleys that a coarse grid misses and where the global minimum
    often lies. In the gauge of :func:`grid_bending` (fixed beta: A0, A2 and B fixed,
    A1 = B exp(-alpha i)/4 - 3(A0 + A2)/4), z(t) = P(t) + exp(alpha i) Q(t) with
    P = 2 p (t(1-t) - 3/4((1-t)^2 + t^2)), Q = ((1-t)^2 u + t^2 w)/2, where p, u, w are the
    (j + i k) parts of A0* A2, A0* B, B* A2. A real root t needs |P(t)| = |Q(t)| (a real quartic)
    and then alpha = arg(-P(t)/Q(t)). On each of ``n_beta`` lines of beta the root nearest to
    t = 0 in [-reach, 0] and nearest to t = 1 in [1, 1 + reach] is found (sign change on a
    ``step`` grid, then regula falsi). Returns phi0, phi2 (n, 2 n_beta), NaN where none.
    """
    beta = (np.arange(n_beta) + 0.25) * (TWO_PI / n_beta)                       # (K,)
    a0 = cf_rot_i(prob.q0c[:, None, :], -0.5 * beta[:, None])                   # (4, K, n)
    a2 = cf_rot_i(prob.q2c[:, None, :], 0.5 * beta[:, None])
    ks = np.arange(int(round(reach / step)) + 1) * step
    alphas = []
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        b, _ = cf_hopf(prob.cc[:, None, :] + 5.0 * cf_sym_sandwich(a0, a2))
        p, u, w = cf_conj_mul(a0, a2), cf_conj_mul(a0, b), cf_conj_mul(b, a2)
        ph, uh, wh = p[2] + 1j * p[3], u[2] + 1j * u[3], w[2] + 1j * w[3]      # (K, n)
        for ts in (-ks, 1.0 + ks):                   # outward from each end of [0, 1]
            g = _valley_quartic(ph[:, None], uh[:, None], wh[:, None], ts[None, :, None])[0]
            change = np.sign(g[:, 1:]) != np.sign(g[:, :-1])                    # (K, T-1, n)
            first = np.argmax(change, axis=1)[:, None]
            has = np.take_along_axis(change, first, axis=1)[:, 0]
            ga = np.take_along_axis(g, first, axis=1)[:, 0]
            gb = np.take_along_axis(g, first + 1, axis=1)[:, 0]
            ta, tb = ts[first[:, 0]], ts[first[:, 0] + 1]
            for _ in range(3):
                tr = ta + (tb - ta) * ga / (ga - gb)
                gr = _valley_quartic(ph, uh, wh, tr)[0]
                left = np.sign(gr) == np.sign(ga)
                ta, ga = np.where(left, tr, ta), np.where(left, gr, ga)
                tb, gb = np.where(left, tb, tr), np.where(left, gb, gr)
            _, pt, qt = _valley_quartic(ph, uh, wh, ta + (tb - ta) * ga / (ga - gb))
            alphas.append(np.where(has, np.angle(-pt / qt), np.nan))
    alpha = np.concatenate(alphas, axis=0)                                      # (2K, n)
    bb = np.concatenate([beta, beta])[:, None]
    return (alpha - 0.5 * bb).T, (alpha + 0.5 * bb).T


def min_energy_angles(prob):
    """Global search over the torus for a block of frames; returns phi0, phi2 (n,), feasible.

    The bending energy uses the analytic search (``_min_energy_bending``), the total energy
    :func:`min_energy_total`.
    """
    if prob.energy == "bending":
        return _min_energy_bending(prob)
    return min_energy_total(prob)


def min_energy_total(prob):
    """Global minimum of the total energy for a block of frames (exact energies).

    The landscape has walls: where the curve has an inflection inside [0, 1] the energy is
    infinite, so the torus splits into cells and a local method stays in its cell; along the
    same curves, where the inflection lies just outside [0, 1], it has narrow valleys (about
    0.03 rad wide) that hold the global minimum in a few per cent of CBHA-like poses. Every
    energy below is the closed-form :func:`total_energy` (spikes included):

    1. a ``TOTAL_GRID x TOTAL_GRID`` grid of the torus;
    2. the valleys located analytically (:func:`valley_points`) on ``VALLEY_BETAS`` lines;
    3. seeds: CC (with length bounds: the HC alpha at the best grid beta), the best
       ``TOTAL_GRID_SEEDS`` grid points and the best ``VALLEY_SEEDS`` valley points;
    4. a trust-region modified Newton iteration (6-point finite differences, steps that raise the
       energy are rejected, so a seed never crosses a wall) from every seed, to a predicted
       relative decrease of ``SEARCH_FD_TOL``; pairs far above their frame's best are pruned
       (``PRUNE_AFTER``), and pairs next to a lower pair of their frame dropped
       (``DEDUPE_AFTER``, :func:`_duplicates`);
    5. the refined seeds are compared at ``CHECK_NODES`` (where the node-free energy is not
       trusted, a rule of a few nodes can be off where two poles nearly coincide; a candidate
       is chosen on a value that agrees with the final rule), the lowest wins and is
       converged to ``FD_CONVERGED``; it is compared with CC as in the bending search.
    """
    n = prob.di.shape[0]
    rows = np.arange(n)
    g = (np.arange(TOTAL_GRID) + 0.5) * (TWO_PI / TOTAL_GRID)
    p0, p2 = np.meshgrid(g, g, indexing="ij")
    p0 = np.broadcast_to(p0.ravel(), (n, TOTAL_GRID * TOTAL_GRID))
    p2 = np.broadcast_to(p2.ravel(), (n, TOTAL_GRID * TOTAL_GRID))
    e_grid = prob(p0, p2, TOTAL_NODES)
    top = np.argsort(e_grid, axis=1)[:, :TOTAL_GRID_SEEDS]
    v0, v2 = valley_points(prob)
    ok = np.isfinite(v0)
    e_val = np.full(v0.shape, np.inf)
    iv, kv = np.nonzero(ok)
    if iv.size:
        e_val[iv, kv] = prob.subset(iv)(v0[iv, kv][:, None], v2[iv, kv][:, None],
                                        TOTAL_NODES)[:, 0]
    vtop = np.argsort(e_val, axis=1)[:, :VALLEY_SEEDS]
    cc0, cc2 = prob.cc_angles()
    if prob.bounded:
        # CC may violate the bounds: use the best grid beta with the HC alpha
        beta = p2[rows, top[:, 0]] - p0[rows, top[:, 0]]
        alpha = prob.hc_alpha(beta)
        s0, s2 = alpha - beta / 2, alpha + beta / 2
    else:
        s0, s2 = cc0, cc2
    x = np.concatenate([np.stack([s0, s2], axis=-1)[:, None],
                        np.stack([p0[rows[:, None], top], p2[rows[:, None], top]], axis=-1),
                        np.stack([v0[rows[:, None], vtop], v2[rows[:, None], vtop]], axis=-1)],
                       axis=1)  # (n, S, 2)
    use = np.isfinite(x[..., 0])
    use[:, -VALLEY_SEEDS:] &= np.isfinite(e_val[rows[:, None], vtop])
    ns = x.shape[1]
    frame, seed = np.nonzero(use)
    # the seeds' energies at TOTAL_NODES where known (grid and valley points; not CC)
    fs = np.concatenate([np.full((n, 1), np.nan), e_grid[rows[:, None], top],
                         e_val[rows[:, None], vtop]], axis=1)
    xp, fp = _newton_active(prob.subset(frame), x[frame, seed].copy(), TOTAL_NODES,
                            NEWTON_ITERS, frame=frame, fx=fs[frame, seed], tol=SEARCH_FD_TOL)
    x[frame, seed] = xp
    fc = np.full((n, ns), np.inf)
    fc[frame, seed] = prob.subset(frame)(xp[:, :1], xp[:, 1:], CHECK_NODES)[:, 0]
    ft = np.full((n, ns), np.nan)
    ft[frame, seed] = fp
    win = np.argmin(fc, axis=1)
    # the winner converged to FD_CONVERGED (the other pairs stopped at SEARCH_FD_TOL)
    xw, _ = _newton_active(prob, x[rows, win].copy(), TOTAL_NODES, NEWTON_ITERS,
                           fx=ft[rows, win])
    w0, w2 = xw[:, 0], xw[:, 1]
    # the winner at the rule CC is compared with (ties within rounding must go one way)
    fw = prob(w0[:, None], w2[:, None], FINAL_NODES)[:, 0]
    return _finish(prob, w0, w2, fw, cc0, cc2)
