"""Static equilibrium of a multi-section Kirchhoff rod (clamped base, loaded free tip).

Conventions
-----------
- Lengths in mm, forces in N, moments in N mm, bending stiffness in N mm^2, masses in kg,
  accelerations in m/s^2 (so ``kg * m/s^2 = N``), angles in radians.
- The spatial frame is the **base frame**: origin at the base backbone point, ``z`` = backbone
  tangent at the base, ``x`` toward tube angle 0. The material frame ``R = [d1 d2 d3]`` is the
  identity at ``s = 0``.
- ``s`` is the **rest** (material) arc length, ``0 <= s <= sum(rest_lengths)``. Section ``k``
  stretches uniformly by ``stretch[k]`` (``p' = stretch * R e3``, Kirchhoff: unshearable,
  inextensible after the input-dependent extension), so its deformed length is
  ``stretch[k] * rest_lengths[k]``.
- Batch first: every per-frame input has a leading ``n_frames`` axis; outputs never squeeze it.

Equations (Rucker & Webster 2011; docs/kinematics_math.md section 5), with ``'`` = d/ds::

    p' = lam R e3,   R' = R hat(u),   m' = -p' x n,
    u  = K^-1 R^T m + u*(s),          K = diag(EI, EI, GJ)(s),
    n(s) = F_tip + g * M(s)           (M(s) = mass of the rod beyond s; closed form),

with ``m(L) = 0`` at the free tip. The internal force is known in closed form, so the boundary
value problem reduces to shooting on the base moment ``m(0)`` (3 unknowns) against ``m(L) = 0``
(3 conditions). All frames of a batch and the three finite-difference copies that give the
Newton Jacobian are integrated together in one :func:`scipy.integrate.solve_ivp` call per
section (DOP853): the copies share the step sequence, so the finite differences are free of
step-size noise. The initial guess is the base moment of the loads acting on the *unloaded*
shape (``u = u*``), a first-order predictor that needs no sequential warm start; an explicit
``m0_guess`` (e.g. the previous frame's solution along a trajectory) can be passed instead.

The intrinsic curvature of section ``k`` is ``u*_xy(s) = b[k] / r(s)``, ``u*_z = 0``, with
``r(s)`` the tube radius (linear from base to tip): equal differential tube strains give more
curvature where the tubes sit closer to the backbone (see :mod:`phshape.kinematics.actuation`). The arc
length of each tube curve ``p + r(s) (cos psi d1 + sin psi d2)`` is integrated alongside as
extra quadrature states of the same high-order integration.

Two optional generalisations (for N-section and tendon-driven arms; both off by default, the
results above unchanged): ``RodParams.section_radii`` gives ``r(s)`` per section (linear from the
section's base to its tip value; a step at a section end adds no arc length: the tube-curve
integrals are of ``|q'|`` within each section), and ``solve_equilibrium(actuator_moment=...)``
adds a body-frame moment ``r(s) * a[k]`` (x-y) to the internal moment in the constitutive law,
``u = K^-1 (R^T m + r(s) a[k]) + u*``: the moment that tendons crossing the cross-section exert on
the backbone (see :mod:`phshape.kinematics.actuation`). ``m`` stays the moment of the external
loads (gravity, tip force), so the shooting problem is unchanged.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np
from scipy.integrate import solve_ivp

logger = logging.getLogger(__name__)

#: Standard gravity, m/s^2.
G0 = 9.80665

# State layout per integrated copy: p (3), R row-major (9), m (3), tube arc lengths (n_tubes).
_P = slice(0, 3)
_R = slice(3, 12)
_M = slice(12, 15)
_T0 = 15


@dataclass(frozen=True)
class RodParams:
    """Mechanical and geometric description of the rod (independent of the inputs).

    Attributes
    ----------
    rest_lengths : tuple of float
        Rest length of each section, mm (base to tip).
    radius : tuple of float
        Tube radius (tube axis to backbone) at the base and at the tip, mm; linear in ``s``.
    tube_angles : tuple of float
        Tube angles around the backbone in the material x-y plane, rad.
    bending_stiffness : tuple of float
        ``EI`` at the base and at the tip, N mm^2; linear in ``s``.
    torsion_ratio : float
        ``GJ / EI`` (large: the CBHA barely twists).
    linear_density : tuple of float
        Mass per unit rest length at the base and at the tip, kg/mm; linear in ``s``.
    section_radii : tuple of (float, float), optional
        Tube radius at the base and the tip of each section, mm (linear within a section);
        overrides ``radius`` for the solver when given (``radius`` is then (base of section 1,
        tip of the last section), informational).
    """

    rest_lengths: tuple
    radius: tuple = (28.0, 18.0)
    tube_angles: tuple = (math.pi / 2, 7 * math.pi / 6, 11 * math.pi / 6)
    bending_stiffness: tuple = (1.6e6, 0.5e6)
    torsion_ratio: float = 5.0
    linear_density: tuple = (1.0e-3, 0.5e-3)
    section_radii: tuple | None = None

    @property
    def total_length(self) -> float:
        return float(sum(self.rest_lengths))

    @property
    def n_sections(self) -> int:
        return len(self.rest_lengths)

    @property
    def section_starts(self) -> np.ndarray:
        return np.concatenate([[0.0], np.cumsum(self.rest_lengths)])

    def radius_at(self, s):
        """Tube radius at rest arc length ``s`` (a section end belongs to the section it ends)."""
        if self.section_radii is not None:
            s = np.asarray(s, dtype=float)
            k = np.clip(np.searchsorted(self.section_starts, s, side="left") - 1, 0,
                        self.n_sections - 1)
            return self.section_radius(k, s)
        r0, r1 = self.radius
        return r0 + (r1 - r0) * np.asarray(s, dtype=float) / self.total_length

    def section_radius(self, k, s):
        """Radius at ``s`` on section ``k`` (0-based; linear from its base to its tip value)."""
        if self.section_radii is None:
            return self.radius_at(s)
        radii = np.asarray(self.section_radii, dtype=float)
        k = np.asarray(k)
        start = self.section_starts[k]
        length = np.asarray(self.rest_lengths, dtype=float)[k]
        r0, r1 = radii[k, 0], radii[k, 1]
        return r0 + (r1 - r0) * (np.asarray(s, dtype=float) - start) / length

    def stiffness_at(self, s):
        e0, e1 = self.bending_stiffness
        return e0 + (e1 - e0) * np.asarray(s, dtype=float) / self.total_length

    def mass_beyond(self, s):
        """Mass of the rod between ``s`` and the tip, kg (closed form of the linear density)."""
        rho0, rho1 = self.linear_density
        lt = self.total_length
        s = np.asarray(s, dtype=float)
        return rho0 * (lt - s) + (rho1 - rho0) * (lt**2 - s**2) / (2.0 * lt)

    @property
    def total_mass(self) -> float:
        return float(self.mass_beyond(0.0))


@dataclass(frozen=True)
class Equilibrium:
    """Solved equilibrium shapes of a batch of frames (all arrays batch first).

    Attributes
    ----------
    s : ndarray, shape (n_s,)
        Rest arc length of the samples, mm (section ends and mid-points included).
    section_index : ndarray, shape (n_s,)
        Section of each sample (the junction sample belongs to the section it ends).
    positions : ndarray, shape (n_frames, n_s, 3)
        Backbone points in the base frame, mm.
    rotations : ndarray, shape (n_frames, n_s, 3, 3)
        Material frames ``[d1 d2 d3]`` (columns) in the base frame.
    moments : ndarray, shape (n_frames, n_s, 3)
        Internal moment ``m(s)`` in the base frame, N mm.
    tube_lengths : ndarray, shape (n_frames, n_sections, n_tubes)
        Arc length of each tube curve from the base to the end of each section, mm
        (cumulative: the last section gives the total tube lengths).
    base_force, base_moment : ndarray, shape (n_frames, 3)
        Internal force and moment at ``s = 0`` (the wrench the clamp exerts on the rod), N, N mm.
    success : ndarray of bool, shape (n_frames,)
    residual : ndarray, shape (n_frames,)
        ``|m(L)|`` at the returned solution, N mm.
    n_iter : ndarray of int, shape (n_frames,)
    """

    s: np.ndarray
    section_index: np.ndarray
    positions: np.ndarray
    rotations: np.ndarray
    moments: np.ndarray
    tube_lengths: np.ndarray
    base_force: np.ndarray
    base_moment: np.ndarray
    success: np.ndarray
    residual: np.ndarray
    n_iter: np.ndarray


def sample_grid(rest_lengths, step_mm: float = 2.0) -> tuple[list[np.ndarray], np.ndarray]:
    """Rest arc-length samples per section (odd count, so section mid-points are samples)."""
    grids = []
    start = 0.0
    for length in rest_lengths:
        n = 2 * math.ceil(length / (2.0 * step_mm)) + 1
        grids.append(start + np.linspace(0.0, length, n))
        start += length
    return grids, np.concatenate([grids[0]] + [g[1:] for g in grids[1:]])


class _Batch:
    """Right-hand side for ``n_copies`` stacked rods of one section (vectorised over copies)."""

    def __init__(self, rod: RodParams, stretch, bstar, stiff, tip_force, gravity,
                 section: int = 0, moment=None):
        self.rod = rod
        self.lam = stretch  # (nc,)
        self.bstar = bstar  # (nc, 2)
        self.stiff = stiff  # (nc,)
        self.tip_force = tip_force  # (nc, 3)
        self.gravity = gravity  # (nc, 3)
        self.moment = moment  # (nc, 2) actuator moment per unit radius, or None
        self.section = section
        psi = np.asarray(rod.tube_angles, dtype=float)
        self.c, self.sn = np.cos(psi), np.sin(psi)
        if rod.section_radii is None:
            self.dr = (rod.radius[1] - rod.radius[0]) / rod.total_length
        else:
            r0, r1 = rod.section_radii[section]
            self.dr = (r1 - r0) / rod.rest_lengths[section]
        self.n_state = _T0 + psi.size

    def __call__(self, s, yflat):
        nc = self.lam.shape[0]
        y = yflat.reshape(nc, self.n_state)
        rot = y[:, _R].reshape(nc, 3, 3)
        m = y[:, _M]
        r = float(self.rod.section_radius(self.section, s))
        ei = float(self.rod.stiffness_at(s)) * self.stiff
        rtm = np.einsum("bji,bj->bi", rot, m)
        if self.moment is not None:
            rtm[:, :2] += r * self.moment
        u = np.empty_like(rtm)
        u[:, 0] = rtm[:, 0] / ei + self.bstar[:, 0] / r
        u[:, 1] = rtm[:, 1] / ei + self.bstar[:, 1] / r
        u[:, 2] = rtm[:, 2] / (ei * self.rod.torsion_ratio)
        d1, d2, d3 = rot[:, :, 0], rot[:, :, 1], rot[:, :, 2]
        u1, u2, u3 = u[:, 0:1], u[:, 1:2], u[:, 2:3]
        dy = np.empty_like(y)
        pp = self.lam[:, None] * d3
        dy[:, _P] = pp
        drot = np.empty_like(rot)
        drot[:, :, 0] = u3 * d2 - u2 * d3  # R (u x e1)
        drot[:, :, 1] = u1 * d3 - u3 * d1  # R (u x e2)
        drot[:, :, 2] = u2 * d1 - u1 * d2  # R (u x e3)
        dy[:, _R] = drot.reshape(nc, 9)
        n = self.tip_force + self.gravity * float(self.rod.mass_beyond(s))
        dy[:, _M] = -np.cross(pp, n)
        # Tube curve q = p + r (c d1 + s d2): |q'| = |lam e3 + r' a + r u x a| (body frame).
        tx = self.dr * self.c - r * u3 * self.sn
        ty = self.dr * self.sn + r * u3 * self.c
        tz = self.lam[:, None] + r * (u1 * self.sn - u2 * self.c)
        dy[:, _T0:] = np.sqrt(tx * tx + ty * ty + tz * tz)
        return dy.reshape(-1)


def _integrate(rod, grids, stretch, bstar, stiff, tip_force, gravity, m0, rtol, atol,
               moment=None):
    """Integrate copies from the base to the tip; returns the state at every grid sample."""
    nc = m0.shape[0]
    n_tubes = len(rod.tube_angles)
    n_state = _T0 + n_tubes
    y = np.zeros((nc, n_state))
    y[:, _R] = np.eye(3).reshape(9)
    y[:, _M] = m0
    out = [y[:, None, :].copy()]
    tube_ends = []
    starts = rod.section_starts
    for k, grid in enumerate(grids):
        f = _Batch(rod, stretch[:, k], bstar[:, k], stiff[:, k], tip_force, gravity, k,
                   None if moment is None else moment[:, k])
        sol = solve_ivp(f, (starts[k], starts[k + 1]), y.reshape(-1), method="DOP853",
                        t_eval=grid, rtol=rtol, atol=atol)
        if sol.status != 0:  # pragma: no cover - DOP853 on this smooth problem does not fail
            raise RuntimeError(f"rod integration failed: {sol.message}")
        ys = sol.y.reshape(nc, n_state, grid.size).transpose(0, 2, 1)
        out.append(ys[:, 1:, :])
        y = ys[:, -1, :].copy()
        tube_ends.append(y[:, _T0:].copy())
    return np.concatenate(out, axis=1), np.stack(tube_ends, axis=1)


def predict_base_moment(rod: RodParams, positions, s, tip_force, gravity):
    """Base moment that balances the loads on a given shape (trapezoid rule), N mm.

    ``m(0) = int (p - p0) x g rho ds + (p(L) - p0) x F_tip``: the moment balance of the whole rod
    about the base point (used as the Newton predictor and as an equilibrium check).
    """
    rho0, rho1 = rod.linear_density
    rho = rho0 + (rho1 - rho0) * s / rod.total_length
    lever = positions - positions[:, :1, :]
    dist = np.cross(lever, gravity[:, None, :]) * rho[None, :, None]
    ds = np.diff(s)
    integral = 0.5 * np.einsum("k,bkj->bj", ds, dist[:, 1:] + dist[:, :-1])
    return integral + np.cross(lever[:, -1], tip_force)


def solve_equilibrium(
    rod: RodParams,
    stretch,
    bstar,
    *,
    stiffening=None,
    tip_force=None,
    gravity=None,
    m0_guess=None,
    actuator_moment=None,
    step_mm: float = 2.0,
    rtol: float = 1e-9,
    atol: float = 1e-9,
    tol: float = 1e-7,
    max_iter: int = 25,
) -> Equilibrium:
    """Solve the static equilibrium of a batch of rods.

    Parameters
    ----------
    rod : RodParams
    stretch : array_like, shape (n_frames, n_sections)
        Axial stretch of each section (deformed / rest length), > 0.
    bstar : array_like, shape (n_frames, n_sections, 2)
        Intrinsic-curvature coefficients: ``u*_xy(s) = bstar[k] / r(s)`` on section ``k``.
    stiffening : array_like, shape (n_frames, n_sections), optional
        Multiplier of ``EI`` and ``GJ`` per section (pressure stiffening); default 1.
    tip_force : array_like, shape (n_frames, 3), optional
        Point force at the tip in the base frame, N (payload weight); default 0.
    gravity : array_like, shape (3,) or (n_frames, 3), optional
        Gravitational acceleration in the base frame, m/s^2, acting on the rod's own mass;
        default 0.
    m0_guess : array_like, shape (n_frames, 3), optional
        Initial base moment (warm start); default: the moment of the loads on the unloaded shape.
    actuator_moment : array_like, shape (n_frames, n_sections, 2), optional
        Actuator moment per mm of radius, N: on section ``k`` the body-frame x-y moment
        ``r(s) * actuator_moment[k]`` (N mm) is added to ``R^T m`` in the constitutive law
        (tendon tensions, :mod:`phshape.kinematics.actuation`); default none.
    step_mm : float
        Sample spacing of the returned shapes (rest arc length).
    rtol, atol : float
        Integration tolerances (DOP853).
    tol : float
        Convergence: ``|m(L)| <= tol * (1 + M_ref)`` with ``M_ref`` = load moment scale.

    Returns
    -------
    Equilibrium
        Frames that did not converge have ``success = False`` (the last iterate is returned).
    """
    stretch = np.atleast_2d(np.asarray(stretch, dtype=float))
    nf, ns = stretch.shape
    if ns != rod.n_sections:
        raise ValueError(f"`stretch` must have shape (n_frames, {rod.n_sections}), got {stretch.shape}.")
    bstar = np.asarray(bstar, dtype=float).reshape(nf, ns, 2)
    stiff = np.ones((nf, ns)) if stiffening is None else np.asarray(stiffening, float).reshape(nf, ns)
    fz = np.zeros((nf, 3)) if tip_force is None else np.broadcast_to(
        np.asarray(tip_force, float), (nf, 3)).copy()
    gz = np.zeros((nf, 3)) if gravity is None else np.broadcast_to(
        np.asarray(gravity, float), (nf, 3)).copy()
    amom = None if actuator_moment is None else np.asarray(actuator_moment, float).reshape(nf, ns, 2)
    grids, s_all = sample_grid(rod.rest_lengths, step_mm)
    sec_index = np.concatenate([np.zeros(1, int)] + [np.full(g.size - 1, k) for k, g in enumerate(grids)])

    load_scale = (np.linalg.norm(fz, axis=1) + np.linalg.norm(gz, axis=1) * rod.total_mass) \
        * rod.total_length * float(np.max(stretch))
    threshold = tol * (1.0 + load_scale)
    delta = 1e-6 * float(max(rod.bending_stiffness)) * 1e-2  # FD step on m(0), N mm

    if m0_guess is None:
        if np.any(fz) or np.any(gz):
            free, _ = _integrate(rod, grids, stretch, bstar, stiff, fz, gz, np.zeros((nf, 3)), 1e-6, 1e-6,
                                 amom)
            m0 = predict_base_moment(rod, free[:, :, _P], s_all, fz, gz)
        else:
            m0 = np.zeros((nf, 3))
    else:
        m0 = np.array(m0_guess, dtype=float).reshape(nf, 3)

    states = np.zeros((nf, s_all.size, _T0 + len(rod.tube_angles)))
    tubes = np.zeros((nf, ns, len(rod.tube_angles)))
    residual = np.full(nf, np.inf)
    success = np.zeros(nf, bool)
    n_iter = np.zeros(nf, int)
    active = np.arange(nf)
    eye = np.eye(3) * delta
    for it in range(max_iter + 1):
        na = active.size
        # copies: [frame a, frame a + delta e1, + delta e2, + delta e3] for every active frame
        m_copies = (m0[active, None, :] + np.concatenate([np.zeros((1, 3)), eye])[None]).reshape(-1, 3)
        rep = [np.repeat(a[active], 4, axis=0) for a in (stretch, bstar, stiff, fz, gz)]
        am = None if amom is None else np.repeat(amom[active], 4, axis=0)
        ys, te = _integrate(rod, grids, *rep, m_copies, rtol, atol, am)
        ys = ys.reshape(na, 4, s_all.size, -1)
        te = te.reshape(na, 4, ns, -1)
        m_tip = ys[:, :, -1, _M]
        res = m_tip[:, 0]
        rnorm = np.linalg.norm(res, axis=1)
        states[active] = ys[:, 0]
        tubes[active] = te[:, 0]
        residual[active] = rnorm
        n_iter[active] = it
        done = rnorm <= threshold[active]
        success[active[done]] = True
        if it == max_iter or np.all(done):
            break
        jac = (m_tip[:, 1:] - m_tip[:, :1]).transpose(0, 2, 1) / delta  # (na, 3 [res], 3 [m0])
        step = np.linalg.solve(jac, -res[..., None])[..., 0]
        # Damp very large steps (far from the solution): at most 50 % of the current scale.
        scale = 0.5 * (np.linalg.norm(m0[active], axis=1) + load_scale[active] + 1.0)
        big = np.linalg.norm(step, axis=1)
        step *= np.minimum(1.0, scale / np.maximum(big, 1e-300))[:, None]
        keep = ~done
        m0[active[keep]] += step[keep]
        active = active[keep]

    if not np.all(success):
        logger.warning("rod equilibrium did not converge for %d of %d frames",
                       int(np.sum(~success)), nf)
    rot = states[:, :, _R].reshape(nf, s_all.size, 3, 3)
    return Equilibrium(
        s=s_all, section_index=sec_index, positions=states[:, :, _P], rotations=rot,
        moments=states[:, :, _M], tube_lengths=tubes,
        base_force=fz + gz * rod.total_mass, base_moment=states[:, 0, _M].copy(),
        success=success, residual=residual, n_iter=n_iter,
    )
