"""Rod solver generalisations for N-section / tendon arms (per-section radii, actuator moment)
against analytic constant-curvature arcs and an independent scipy.solve_bvp elastica."""

import math

import numpy as np
import pytest
from scipy.integrate import solve_bvp

from phshape.kinematics.rod_statics import RodParams, solve_equilibrium


def arc_point(kappa, phi, s):
    """Point at arc length s of a circular arc from the origin along +z bending toward phi."""
    th = kappa * s
    return np.array([math.cos(phi) * (1 - math.cos(th)) / kappa,
                     math.sin(phi) * (1 - math.cos(th)) / kappa, math.sin(th) / kappa])


def tendon_moment(tension, psi):
    """Body-frame x-y moment per mm of radius of a tendon at angle psi (N)."""
    return tension * np.array([-math.sin(psi), math.cos(psi)])


def test_tendon_moment_gives_a_constant_curvature_arc_toward_the_tendon():
    ei, r, tau, psi = 5.0e3, 8.0, 2.0, math.radians(30.0)
    lengths = (100.0, 90.0, 80.0)
    angles = tuple(math.radians(a) for a in (0.0, 90.0, 180.0, 270.0, 30.0, 210.0))
    rod = RodParams(rest_lengths=lengths, radius=(r, r), tube_angles=angles,
                    bending_stiffness=(ei, ei), linear_density=(0.0, 0.0),
                    section_radii=((r, r),) * 3)
    mom = np.repeat(tendon_moment(tau, psi)[None, None], 3, axis=1)   # (1, 3, 2)
    eq = solve_equilibrium(rod, np.ones((1, 3)), np.zeros((1, 3, 2)), actuator_moment=mom)
    assert eq.success.all()
    kappa = tau * r / ei                       # 3.2e-3 / mm: 0.86 rad over 270 mm
    for i in (len(eq.s) // 3, -1):
        np.testing.assert_allclose(eq.positions[0, i], arc_point(kappa, psi, eq.s[i]),
                                   rtol=0, atol=1e-6)
    # path of a tendon at angle a, radius r on the arc: s (1 - kappa r cos(a - phi)) (KINEMATICS eq. 1)
    ends = np.cumsum(lengths)
    want = ends[:, None] * (1 - kappa * r * np.cos(np.asarray(angles)[None] - psi))
    np.testing.assert_allclose(eq.tube_lengths[0], want, rtol=0, atol=1e-6)


def test_section_radii_are_piecewise_and_steps_add_no_length():
    ei, tau, psi = 5.0e3, 1.5, math.radians(200.0)
    lengths = (100.0, 90.0, 80.0)
    radii = ((9.0, 9.0), (8.0, 8.0), (7.0, 7.0))
    angles = (0.0, math.pi / 2)
    rod = RodParams(rest_lengths=lengths, radius=(9.0, 7.0), tube_angles=angles,
                    bending_stiffness=(ei, ei), linear_density=(0.0, 0.0), section_radii=radii)
    assert rod.radius_at(100.0) == 9.0 and rod.radius_at(100.0 + 1e-9) == pytest.approx(8.0)
    assert rod.radius_at(270.0) == 7.0 and rod.radius_at(0.0) == 9.0
    # the same moment (N mm) in every section: scale the per-radius moment by 1 / r_k
    m_mm = tendon_moment(tau, psi) * 8.0
    mom = np.stack([m_mm / r0 for r0, _ in radii])[None]
    eq = solve_equilibrium(rod, np.ones((1, 3)), np.zeros((1, 3, 2)), actuator_moment=mom)
    kappa = 8.0 * tau / ei
    np.testing.assert_allclose(eq.positions[0, -1], arc_point(kappa, psi, 270.0), atol=1e-6)
    per_section = np.array([[lk * (1 - kappa * rk[0] * math.cos(a - psi)) for a in angles]
                            for lk, rk in zip(lengths, radii, strict=True)])
    np.testing.assert_allclose(eq.tube_lengths[0], np.cumsum(per_section, axis=0), atol=1e-6)


def test_tapered_section_radius_in_the_intrinsic_curvature():
    """Tube model with per-section radii: u* = b / r(s) with r linear within the section."""
    lengths, radii = (120.0,), ((20.0, 10.0),)
    rod = RodParams(rest_lengths=lengths, radius=(20.0, 10.0), tube_angles=(0.0,),
                    bending_stiffness=(1e6, 1e6), linear_density=(0.0, 0.0), section_radii=radii)
    whole = RodParams(rest_lengths=lengths, radius=(20.0, 10.0), tube_angles=(0.0,),
                      bending_stiffness=(1e6, 1e6), linear_density=(0.0, 0.0))
    b = [[[0.02, -0.05]]]
    a = solve_equilibrium(rod, [[1.1]], b)
    w = solve_equilibrium(whole, [[1.1]], b)
    # one section: the per-section radius is the whole-arm one
    np.testing.assert_allclose(a.positions, w.positions, rtol=0, atol=1e-9)
    np.testing.assert_allclose(a.tube_lengths, w.tube_lengths, rtol=0, atol=1e-9)


def test_tendon_under_gravity_matches_an_independent_planar_bvp():
    length, ei, r, tau, rho = 200.0, 4.0e3, 8.0, 1.0, 2.0e-4   # kg/mm: 40 g rod
    g = np.array([-9.80665, 0.0, -2.0])                          # m/s^2, in the x-z plane
    rod = RodParams(rest_lengths=(length,), radius=(r, r), tube_angles=(0.0, math.pi),
                    bending_stiffness=(ei, ei), linear_density=(rho, rho),
                    section_radii=((r, r),))
    mom = tendon_moment(tau, 0.0)[None, None]                   # tendon on +x
    eq = solve_equilibrium(rod, [[1.0]], [[[0.0, 0.0]]], gravity=g, actuator_moment=mom,
                           tol=1e-10)
    assert eq.success.all()

    def rhs(s, y):                      # theta, m_y, x, z; n = g * mass beyond s
        th, m = y[0], y[1]
        mass = rho * (length - s)
        nx, nz = g[0] * mass, g[2] * mass
        return np.vstack([(m + r * tau) / ei, -(np.cos(th) * nx - np.sin(th) * nz),
                          np.sin(th), np.cos(th)])

    def bc(ya, yb):
        return np.array([ya[0], yb[1], ya[2], ya[3]])

    s = np.linspace(0.0, length, 201)
    sol = solve_bvp(rhs, bc, s, np.zeros((4, s.size)), tol=1e-10, max_nodes=100000)
    assert sol.success
    ref = sol.sol(eq.s)
    np.testing.assert_allclose(eq.positions[0, :, 0], ref[2], atol=2e-5)
    np.testing.assert_allclose(eq.positions[0, :, 2], ref[3], atol=2e-5)
    assert np.max(np.abs(eq.positions[0, :, 1])) < 1e-9
    # gravity along -x beats the tendon near the base: the shape is not an arc
    assert eq.positions[0, -1, 0] < 0.5 * arc_point(r * tau / ei, 0.0, length)[0]
