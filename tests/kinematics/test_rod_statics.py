"""Rod solver (phshape.kinematics.rod_statics) against analytic cases and independent oracles."""

import math

import numpy as np
import pytest
from scipy.integrate import quad, solve_bvp

from phshape.kinematics.rod_statics import G0, RodParams, predict_base_moment, solve_equilibrium


def uniform_rod(length=200.0, ei=1.0e6, radius=20.0, density=0.0, sections=1):
    lengths = (length,) if sections == 1 else (0.6 * length, 0.4 * length)
    return RodParams(rest_lengths=lengths, radius=(radius, radius), bending_stiffness=(ei, ei),
                     linear_density=(density, density))


def test_cantilever_small_tip_load_matches_euler_bernoulli():
    length, ei, force = 200.0, 1.0e6, 0.02
    rod = uniform_rod(length, ei)
    eq = solve_equilibrium(rod, [[1.0]], [[[0.0, 0.0]]], tip_force=[[force, 0.0, 0.0]])
    assert eq.success.all()
    expected = force * length**3 / (3 * ei)  # 0.0533 mm
    assert eq.positions[0, -1, 0] == pytest.approx(expected, rel=2e-3)
    # Deflection curve w(s) = F s^2 (3L - s) / (6 EI).
    s = eq.s
    w = force * s**2 * (3 * length - s) / (6 * ei)
    assert np.max(np.abs(eq.positions[0, :, 0] - w)) < 2e-3 * expected
    assert abs(eq.positions[0, -1, 1]) < 1e-12


def test_large_tip_load_is_not_linear():
    """Guard against a solver that is only linear: a large load deflects less than F L^3/3EI."""
    length, ei, force = 200.0, 1.0e6, 50.0
    eq = solve_equilibrium(uniform_rod(length, ei), [[1.0]], [[[0.0, 0.0]]],
                           tip_force=[[force, 0.0, 0.0]])
    assert eq.success.all()
    linear = force * length**3 / (3 * ei)
    assert 0.5 * linear < eq.positions[0, -1, 0] < 0.95 * linear


@pytest.mark.parametrize("stretch", [1.0, 1.25])
def test_uniform_intrinsic_curvature_without_load_is_an_exact_circle(stretch):
    radius, b = 20.0, np.array([0.06, -0.08])  # |b| = 0.1
    rod = uniform_rod(150.0, radius=radius, sections=2)
    eq = solve_equilibrium(rod, [[stretch, stretch]], [[b, b]])
    kappa = np.linalg.norm(b) / radius / stretch  # curvature per unit deformed length
    # u = (b1, b2)/r; bending toward phi with u = kappa (-sin phi, cos phi)
    phi = math.atan2(-b[0], b[1])
    centre = np.array([math.cos(phi), math.sin(phi), 0.0]) / kappa
    dist = np.linalg.norm(eq.positions[0] - centre, axis=1)
    assert np.max(np.abs(dist - 1 / kappa)) < 1e-6
    # arc length position: angle swept = kappa * stretch * s
    theta = kappa * stretch * eq.s
    expected_z = np.sin(theta) / kappa
    assert np.max(np.abs(eq.positions[0, :, 2] - expected_z)) < 1e-6
    # no moment anywhere
    assert np.max(np.abs(eq.moments)) < 1e-9


def test_tube_lengths_of_a_circle_match_kinematics_eq1():
    radius, b = 25.0, np.array([0.09, 0.03])
    rod = uniform_rod(180.0, radius=radius, sections=2)
    lam = 1.1
    eq = solve_equilibrium(rod, [[lam, lam]], [[b, b]])
    kappa = np.linalg.norm(b) / radius / lam
    phi = math.atan2(-b[0], b[1])
    psi = np.asarray(rod.tube_angles)
    for k, rest in enumerate(np.cumsum(rod.rest_lengths)):
        ell = lam * rest
        expected = ell * (1 - kappa * radius * np.cos(psi - phi))  # KINEMATICS.md eq. 1
        np.testing.assert_allclose(eq.tube_lengths[0, k], expected, atol=1e-7)
    # and the relation the CBHA map uses: tube stretch 1 + e_i with b = (2/3) sum e (sin, -cos)
    e = lam - 1 + (b[0] * np.sin(psi) - b[1] * np.cos(psi))
    np.testing.assert_allclose(eq.tube_lengths[0, -1], (1 + e) * sum(rod.rest_lengths), atol=1e-7)


def cbha_like():
    return RodParams(rest_lengths=(140.0, 120.0), bending_stiffness=(6e5, 2e5),
                     linear_density=(1e-3, 0.5e-3))


def test_force_and_moment_balance_at_equilibrium():
    rod = cbha_like()
    g = np.array([0.3, -0.2, -1.0])
    g *= G0 / np.linalg.norm(g)
    tip = 0.35 * g
    stretch = np.array([[1.2, 1.1], [1.05, 1.3]])
    bstar = np.array([[[0.1, 0.0], [-0.1, 0.05]], [[0.0, -0.12], [0.0, 0.12]]])
    eq = solve_equilibrium(rod, stretch, bstar, stiffening=[[1.2, 1.1], [1.0, 1.4]],
                           tip_force=tip, gravity=g, step_mm=0.5)
    assert eq.success.all()
    # Base reaction = payload + the rod's weight (mass by independent quadrature).
    mass = quad(lambda s: 1e-3 + (0.5e-3 - 1e-3) * s / 260.0, 0, 260.0)[0]
    np.testing.assert_allclose(eq.base_force, np.tile(tip + mass * g, (2, 1)), rtol=1e-12)
    # Moment about the base point of every load on the solved shape = the clamp moment.
    m0 = predict_base_moment(rod, eq.positions, eq.s, np.tile(tip, (2, 1)), np.tile(g, (2, 1)))
    np.testing.assert_allclose(eq.base_moment, m0, rtol=0, atol=1e-4 * np.abs(m0).max())
    # The same balance about an interior point (s = 100): m(s) = moments of loads beyond s.
    j = int(np.argmin(np.abs(eq.s - 100.0)))
    sub = RodParams(rest_lengths=(260.0 - eq.s[j],), radius=rod.radius,
                    bending_stiffness=rod.bending_stiffness, linear_density=(
                        1e-3 + (0.5e-3 - 1e-3) * eq.s[j] / 260.0, 0.5e-3))
    mj = predict_base_moment(sub, eq.positions[:, j:], eq.s[j:] - eq.s[j],
                             np.tile(tip, (2, 1)), np.tile(g, (2, 1)))
    np.testing.assert_allclose(eq.moments[:, j], mj, atol=1e-4 * np.abs(mj).max())
    assert np.max(np.linalg.norm(eq.moments[:, -1], axis=1)) < 1e-3  # free tip


def test_matches_solve_bvp_on_a_loaded_tapered_rod():
    rod = RodParams(rest_lengths=(200.0,), radius=(28.0, 18.0), bending_stiffness=(6e5, 2e5),
                    torsion_ratio=5.0, linear_density=(1e-3, 0.5e-3))
    lam, b = 1.15, np.array([0.08, -0.05])
    g = np.array([1.0, 0.0, -1.0]) * G0 / math.sqrt(2)
    tip = 0.3 * g
    eq = solve_equilibrium(rod, [[lam]], [[b]], tip_force=tip, gravity=g)

    def rhs(s, y):  # slow oracle: 18 states (p, R, m), un-vectorised formulation
        out = np.zeros_like(y)
        for k in range(y.shape[1]):
            R = y[3:12, k].reshape(3, 3)
            m = y[12:15, k]
            ei = float(rod.stiffness_at(s[k]))
            u = R.T @ m / np.array([ei, ei, 5.0 * ei])
            u[:2] += b / float(rod.radius_at(s[k]))
            uh = np.array([[0, -u[2], u[1]], [u[2], 0, -u[0]], [-u[1], u[0], 0]])
            pp = lam * R[:, 2]
            n = tip + g * float(rod.mass_beyond(s[k]))
            out[0:3, k] = pp
            out[3:12, k] = (R @ uh).reshape(9)
            out[12:15, k] = -np.cross(pp, n)
        return out

    def bc(ya, yb):
        return np.concatenate([ya[0:3], ya[3:12] - np.eye(3).reshape(9), yb[12:15]])

    s = np.linspace(0, 200.0, 41)
    y0 = np.zeros((15, s.size))
    y0[3:12] = np.eye(3).reshape(9, 1)
    y0[2] = lam * s
    sol = solve_bvp(rhs, bc, s, y0, tol=1e-8, max_nodes=20000)
    assert sol.success
    ref = sol.sol(eq.s)[0:3].T
    assert np.max(np.abs(ref - eq.positions[0])) < 1e-3
    assert np.max(np.abs(eq.positions[0, -1] - eq.positions[0, 0])) > 100  # a real shape


def test_axial_tip_load_on_a_straight_rod_does_not_bend_it():
    rod = uniform_rod(200.0)
    eq = solve_equilibrium(rod, [[1.0]], [[[0.0, 0.0]]], tip_force=[[0.0, 0.0, -2.0]])
    assert np.max(np.abs(eq.positions[0, :, :2])) < 1e-9


def test_explicit_warm_start_gives_the_same_solution():
    rod = cbha_like()
    g = np.array([0.0, 0.3, -1.0]) * G0
    kw = dict(stiffening=[[1.0, 1.0]], tip_force=0.2 * g, gravity=g)
    a = solve_equilibrium(rod, [[1.1, 1.2]], [[[0.1, 0.0], [0.0, 0.1]]], **kw)
    b = solve_equilibrium(rod, [[1.1, 1.2]], [[[0.1, 0.0], [0.0, 0.1]]], m0_guess=a.base_moment, **kw)
    assert b.n_iter[0] == 0
    np.testing.assert_allclose(a.positions, b.positions, atol=1e-9)
