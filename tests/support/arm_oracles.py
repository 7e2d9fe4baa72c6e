"""Independent oracles for N-section arms: dense ODE integration, no phshape kinematics numerics.

* :func:`pcc_oracle` integrates the piecewise-constant-curvature backbone as an ODE in a
  Bishop (no-twist) frame with ``solve_ivp`` (``r' = t``, ``t' = k1 n1 + k2 n2``,
  ``n_i' = -k_i t`` with constant ``(k1, k2)`` per section) and, in the same ODE, the length of
  every actuator path ``P = r + rho (cos psi n1 + sin psi n2)`` as ``∫ |P'| ds`` with ``P'`` from
  the state derivatives. It uses neither KINEMATICS.md eq. (1) nor the closed-form arc transform.
* :func:`ph_polyline_oracle` samples a backbone curve densely, carries its RMF by integrating
  ``n1' = -(r''·n1 / |r'|²) r'`` with ``solve_ivp`` (not the closed-form ERF twist of
  phshape.kinematics.tubes), finds the section ends from the integrated arc length, and measures
  every actuator path as a polyline (Richardson-extrapolated from two samplings).
"""

from __future__ import annotations

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import brentq


def pcc_oracle(arcs, radii, angles):
    """Tip (3,), tip frame (3, 3) and actuator lengths of one N-section PCC arm by ODE.

    ``arcs`` (N, 3): per section (ell, u_x, u_y) with the bending vector ``u = theta (cos phi,
    sin phi)`` in the section's base frame; ``radii`` (N, 2) per-section (base, tip) radius,
    linear in arc length within the section; ``angles`` list of N arrays. Returns the tip, the
    frame (columns n1, n2, t) and the list of per-section arrays of actuator lengths
    (actuator a of section k integrated from the base to the end of section k).
    """
    psi = np.concatenate([np.asarray(a, float) for a in angles])
    sec = np.repeat(np.arange(len(angles)), [len(a) for a in angles])
    state = np.concatenate([np.zeros(3), [0, 0, 1.0], [1.0, 0, 0], [0, 1.0, 0],
                            np.zeros(psi.size)])
    for j, (ell, ux, uy) in enumerate(np.asarray(arcs, float)):
        k1, k2 = ux / ell, uy / ell
        rb, rt = radii[j]
        drho = (rt - rb) / ell
        live = sec >= j

        def f(s, y, k1=k1, k2=k2, rb=rb, drho=drho, live=live):
            t, n1, n2 = y[3:6], y[6:9], y[9:12]
            dt = k1 * n1 + k2 * n2
            dn1, dn2 = -k1 * t, -k2 * t
            rho = rb + drho * s
            m = np.cos(psi)[:, None] * n1 + np.sin(psi)[:, None] * n2
            dm = np.cos(psi)[:, None] * dn1 + np.sin(psi)[:, None] * dn2
            dp = t + drho * m + rho * dm
            speed = np.where(live, np.linalg.norm(dp, axis=1), 0.0)
            return np.concatenate([t, dt, dn1, dn2, speed])

        sol = solve_ivp(f, (0.0, ell), state, method="DOP853", rtol=1e-12, atol=1e-12)
        state = sol.y[:, -1]
    tip = state[:3]
    frame = np.stack([state[6:9], state[9:12], state[3:6]], axis=1)
    return tip, frame, state[12:]


def _rmf_dense(curve):
    """Dense solution of the RMF normal and the arc length over ``h`` in [0, 1]."""
    def d(h, nu):
        return np.asarray(curve.evaluate(np.array([h]), nu=nu), float)[0, 0]

    def f(h, y):
        r1, r2 = d(h, 1), d(h, 2)
        n1 = y[:3]
        return np.concatenate([-(r2 @ n1) / (r1 @ r1) * r1, [np.linalg.norm(r1)]])

    t0 = d(0.0, 1)
    t0 /= np.linalg.norm(t0)
    n0 = np.array([1.0, 0, 0]) - t0[0] * t0
    n0 /= np.linalg.norm(n0)
    return solve_ivp(f, (0.0, 1.0), np.concatenate([n0, [0.0]]), method="DOP853", rtol=1e-13,
                     atol=1e-13, dense_output=True)


def ph_polyline_oracle(curve, radii, angles, end_fractions=None, n_h: int = 4001, ends_h=None):
    """Actuator lengths ``L{k}_{a}`` (columns in section order) of a one-frame backbone.

    ``curve`` is a one-frame curve with ``evaluate(h, nu)``; ``radii`` (N, 2) per-section radius
    linear in arc length between the section's ends; ``end_fractions`` (N,) the section ends as
    arc-length fractions (the last 1), or ``ends_h`` the inner ends' curve parameters.
    """
    sol = _rmf_dense(curve)
    total = sol.sol(1.0)[3]
    if ends_h is None:
        ends_h = [brentq(lambda h, c=c: sol.sol(h)[3] - c * total, 0.0, 1.0, xtol=1e-15)
                  for c in end_fractions[:-1]]
    ends_h = [0.0, *ends_h, 1.0]
    psi = np.concatenate([np.asarray(a, float) for a in angles])
    sec = np.repeat(np.arange(len(angles)), [len(a) for a in angles])

    def seg_lengths(j, m):
        h = np.linspace(ends_h[j], ends_h[j + 1], m)
        y = sol.sol(h)  # (4, m)
        r = np.asarray(curve.evaluate(h, nu=0), float)[0]
        r1 = np.asarray(curve.evaluate(h, nu=1), float)[0]
        t = r1 / np.linalg.norm(r1, axis=1, keepdims=True)
        n1 = y[:3].T
        n1 = n1 - np.sum(n1 * t, axis=1, keepdims=True) * t
        n1 /= np.linalg.norm(n1, axis=1, keepdims=True)
        n2 = np.cross(t, n1)
        s = y[3]
        rb, rt = radii[j]
        rho = rb + (rt - rb) * (s - s[0]) / (s[-1] - s[0])
        out = np.zeros(psi.size)
        for c in np.flatnonzero(sec >= j):
            p = r + rho[:, None] * (np.cos(psi[c]) * n1 + np.sin(psi[c]) * n2)
            out[c] = np.sum(np.linalg.norm(np.diff(p, axis=0), axis=1))
        return out

    total_len = np.zeros(psi.size)
    for j in range(len(angles)):
        coarse, fine = seg_lengths(j, n_h), seg_lengths(j, 2 * n_h - 1)
        total_len += fine + (fine - coarse) / 3.0  # polyline error ~ 1/m²
    return total_len
