"""An independent oracle for the total energy of PH quintics and its minimum over the angles.

It shares no numerics with ``phshape.curves.quintic_energy.total_energy`` (no pole algebra, no
fixed rule): the energy is ``scipy.integrate.quad`` of the textbook integrand
``|r' x r''|^2 / |r'|^5 + ((r' x r'') . r''')^2 |r'| / |r' x r''|^4`` at a tight tolerance, with
``points=`` at the real parts of the near-roots of ``|r' x r''|^2`` (found by ``np.roots`` of its
exact degree-12 interpolant) and of ``sigma^2 = |r'|^2``, and graded breakpoints (``r +- 10^-j``,
j = 2..12) around every local minimum ``r`` of ``|r' x r''|^2`` that nearly vanishes (the
curve nearly inflects: the torsion term spikes over a width like the root's imaginary part, 1e-7
or less, and quad alone can step over it and report convergence; such minima are found by dense
sampling and refined by bounded scalar minimisation). The minimum is grid-and-polish: a dense
grid of the torus evaluated with a composite Gauss rule of many panels (only used to rank
starting points), then Nelder-Mead on the quad energy from the best grid points.
"""

from __future__ import annotations

import warnings

import numpy as np
from scipy.integrate import IntegrationWarning, quad
from scipy.optimize import minimize, minimize_scalar

from phshape.curves.quintic_closed_forms import hodograph_coefficients
from phshape.geometry.bezier import bernstein, derivative_control_points

_CHEB = 0.5 + 0.5 * np.cos(np.pi * (np.arange(30) + 0.5) / 30)


def _integrand_parts(hod, t):
    d1 = derivative_control_points(hod, 1)
    d2 = derivative_control_points(hod, 2)
    rp = bernstein(t, 4) @ hod
    rpp = bernstein(t, 3) @ d1
    r3 = bernstein(t, 2) @ d2
    return rp, rpp, r3


def _near_roots(values, degree):
    """Real parts in (0, 1) of the roots (|imag| < 0.5) of the polynomial through ``values``."""
    coef = np.polynomial.polynomial.polyfit(_CHEB, values, degree)
    roots = np.roots(coef[::-1])
    return [float(r.real) for r in roots if 0.0 < r.real < 1.0 and abs(r.imag) < 0.5]


_DENSE = np.linspace(0.0, 1.0, 4001)
NEAR_INFLECTION = 1e-2  # a local minimum of |r' x r''|^2 below this times its median is graded


def _inflection_points(hod) -> list[float]:
    """Graded breakpoints around the near-zero local minima of ``|r' x r''|^2`` in [0, 1]."""
    rp, rpp, _ = _integrand_parts(hod, _DENSE)
    c2 = np.sum(np.cross(rp, rpp) ** 2, axis=-1)
    k = np.flatnonzero((c2[1:-1] <= c2[:-2]) & (c2[1:-1] <= c2[2:])) + 1
    k = np.concatenate([k, [0] if c2[0] < c2[1] else [], [c2.size - 1] if c2[-1] < c2[-2] else []])
    out = []
    for i in k.astype(int):
        if not c2[i] < NEAR_INFLECTION * np.median(c2):
            continue
        lo, hi = _DENSE[max(i - 1, 0)], _DENSE[min(i + 1, c2.size - 1)]
        r = minimize_scalar(
            lambda t: float(np.sum(np.cross(*_integrand_parts(hod, np.array([t]))[:2]) ** 2)),
            bounds=(lo, hi), method="bounded", options={"xatol": 1e-15}).x
        out += [r] + [r + sgn * 10.0**-j for j in range(2, 13) for sgn in (-1.0, 1.0)]
    return [float(t) for t in out if 0.0 < t < 1.0]


def quad_total_energy(a0, a1, a2, epsrel=1e-11, strict=True):
    """Total energy of one curve, preimage ``a0, a1, a2`` (4,), by adaptive quadrature.

    quad's error estimate must be below 1e-9 (relative); otherwise AssertionError, or inf with
    ``strict=False`` (the polish treats such a curve, always an extreme spike, as no minimum).
    """
    hod = hodograph_coefficients(a0, a1, a2)
    rp, rpp, _ = _integrand_parts(hod, _CHEB)
    cr2 = np.sum(np.cross(rp, rpp) ** 2, axis=-1)
    pts = sorted(set(_near_roots(cr2, 12) + _near_roots(np.sum(rp * rp, axis=-1), 8)
                     + _inflection_points(hod)))

    def f(t):
        rp, rpp, r3 = _integrand_parts(hod, np.array([t]))
        cr = np.cross(rp[0], rpp[0])
        c2 = cr @ cr
        s = np.sqrt(rp[0] @ rp[0])
        return c2 / s**5 + (cr @ r3[0]) ** 2 * s / c2**2

    with warnings.catch_warnings():
        # quad warns when rounding stops it short of epsrel; its error estimate is checked
        warnings.simplefilter("ignore", IntegrationWarning)
        val, err = quad(f, 0.0, 1.0, points=pts or None, epsabs=0.0, epsrel=epsrel,
                        limit=4000)[:2]
    if not err <= 1e-9 * abs(val):
        if not strict:
            return np.inf
        raise AssertionError(f"quad oracle not converged: {val} +- {err}")
    return val


def dense_total_energy(a0, a1, a2, panels=128, nodes=6):
    """Composite Gauss-Legendre total energy, preimages (..., 4): only to rank grid points."""
    x, w = np.polynomial.legendre.leggauss(nodes)
    edges = np.linspace(0.0, 1.0, panels + 1)
    t = (edges[:-1, None] + (0.5 * (x + 1.0))[None] / panels).ravel()
    wt = np.tile(0.5 * w / panels, panels)
    hod = hodograph_coefficients(a0, a1, a2)
    rp = np.einsum("tk,...kc->...tc", bernstein(t, 4), hod)
    rpp = np.einsum("tk,...kc->...tc", bernstein(t, 3), derivative_control_points(hod, 1))
    r3 = np.einsum("tk,...kc->...tc", bernstein(t, 2), derivative_control_points(hod, 2))
    cr = np.cross(rp, rpp)
    c2 = np.sum(cr * cr, axis=-1)
    s = np.sqrt(np.sum(rp * rp, axis=-1))
    with np.errstate(divide="ignore", invalid="ignore"):
        f = c2 / s**5 + np.sum(cr * r3, axis=-1) ** 2 * s / c2**2
    return np.where(np.isfinite(f), f, np.inf) @ wt


def oracle_min_total(prob, grid=32, starts=4):
    """Grid-and-polish minimum of the total energy for a one-frame ``EnergyProblem``.

    Returns (energy by quad, phi0, phi2).
    """
    g = (np.arange(grid) + 0.5) * (2.0 * np.pi / grid)
    p0, p2 = np.meshgrid(g, g, indexing="ij")
    a0, a1, a2, _ = prob.preimage(p0.reshape(1, -1), p2.reshape(1, -1))
    e = dense_total_energy(a0[0], a1[0], a2[0])

    def fd(x):
        b0, b1, b2, _ = prob.preimage(np.array([[x[0]]]), np.array([[x[1]]]))
        return dense_total_energy(b0[0, 0], b1[0, 0], b2[0, 0])

    def fq(x):
        b0, b1, b2, _ = prob.preimage(np.array([[x[0]]]), np.array([[x[1]]]))
        v = quad_total_energy(b0[0, 0], b1[0, 0], b2[0, 0], strict=False)
        return v if np.isfinite(v) else 1e300

    best = (np.inf, np.nan, np.nan)
    for k in np.argsort(e)[:starts]:
        r = minimize(fd, [p0.ravel()[k], p2.ravel()[k]], method="Nelder-Mead",
                     options={"xatol": 1e-9, "fatol": 1e-15, "maxiter": 2000})
        v = fq(r.x)
        if not abs(v - r.fun) <= 1e-8 * v:
            # the composite rule is not trustworthy here: polish on the quad energy itself
            r = minimize(fq, r.x, method="Nelder-Mead",
                         options={"xatol": 1e-7, "fatol": 1e-13, "maxiter": 600})
            v = r.fun
        if v < best[0]:
            best = (v, r.x[0], r.x[1])
    return best
