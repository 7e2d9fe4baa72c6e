"""Forward-sensitivity rod statics (phshape.kinematics.rod_sensitivity).

Oracles: central finite differences (of the same discrete map for the tangents, of the simulator's
DOP853 equilibrium for the total Jacobians), the simulator's DOP853 at tight tolerance for the
values, and the exact circle of an unloaded rod with uniform intrinsic curvature.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from phshape.kinematics.rod import forward, settings_for
from phshape.kinematics.rod_sensitivity import (
    equilibrium_jet,
    input_map,
    integrate_tangent,
    shoot,
)
from phshape.kinematics.rod_statics import RodParams

ROBOT = {"section_lengths_mm": [140.0, 120.0], "tube_radius_mm": [28.0, 18.0],
         "tube_angles_deg": [90.0, 210.0, 330.0]}
P = np.array([[0.2, 0.9, 1.4, 0.0, 0.7, 1.1],
              [1.2, 0.1, 0.5, 1.5, 0.3, 0.0],
              [0.7, 0.7, 0.7, 0.2, 1.3, 0.6]])
MASS_G = 150.0


@pytest.fixture(scope="module")
def settings():
    return settings_for(ROBOT)


def _loads(settings, mass_g=MASS_G):
    g = settings.gravity_base
    return {"tip_force": g * mass_g * 1e-3, "gravity": g}


def test_tangents_are_the_derivatives_of_the_discrete_map(settings):
    """All 9 directions (base moment, six pressures) of every state component vs central FD."""
    imap = input_map(settings.rod_inputs, 6)
    m0 = np.array([[120.0, -40.0, 3.0], [-60.0, 90.0, -1.0], [10.0, 10.0, 0.5]])
    loads = _loads(settings)
    t = integrate_tangent(settings.rod, imap, P, m0, **loads)
    z = np.c_[m0, P]
    for j in range(9):
        h = 1e-3 if j < 3 else 1e-5
        plus, minus = z.copy(), z.copy()
        plus[:, j] += h
        minus[:, j] -= h
        vp = integrate_tangent(settings.rod, imap, plus[:, 3:], plus[:, :3], **loads).values
        vm = integrate_tangent(settings.rod, imap, minus[:, 3:], minus[:, :3], **loads).values
        fd = (vp - vm) / (2 * h)
        scale = np.abs(fd).max()
        np.testing.assert_allclose(t.tangents[:, :, j], fd, atol=1e-7 * scale, rtol=0,
                                   err_msg=f"direction {j}")


def test_values_match_the_simulator_integrator_at_tight_tolerance(settings):
    """Same equilibrium as rod_statics (DOP853, rtol 1e-12) to far below the simulator's own
    integration error at its default rtol 1e-9 (~5e-8 mm)."""
    loads = _loads(settings)
    tip, rot, lengths, m0, ok, junction = forward(settings, P, mass_g=MASS_G, rtol=1e-12,
                                                  atol=1e-12, eq_tol=1e-13)
    assert ok.all()
    jet, conv = shoot(settings.rod, input_map(settings.rod_inputs, 6), P, **loads)
    assert conv.all()
    np.testing.assert_allclose(jet.m0, m0, atol=1e-6)
    np.testing.assert_allclose(jet.tip, tip, atol=2e-8)
    np.testing.assert_allclose(jet.junction, junction, atol=2e-8)
    np.testing.assert_allclose(jet.rot, rot, atol=1e-10)
    np.testing.assert_allclose(jet.lengths, lengths, atol=2e-8)


def test_total_jacobian_matches_finite_differences_of_the_simulator(settings):
    """d(tip, d3, junction, lengths)/dp along equilibria vs central FD of the DOP853 forward map
    (independent numerics: adaptive integration, FD shooting Jacobian)."""
    loads = _loads(settings)
    jet, conv = shoot(settings.rod, input_map(settings.rod_inputs, 6), P, **loads)
    assert conv.all()
    h = 1e-4
    for i in range(6):
        e = np.zeros(6)
        e[i] = h
        fp = forward(settings, P + e, mass_g=MASS_G, rtol=1e-12, atol=1e-12, eq_tol=1e-13)
        fm = forward(settings, P - e, mass_g=MASS_G, rtol=1e-12, atol=1e-12, eq_tol=1e-13)
        for got, k in ((jet.d_tip, 0), (jet.d_lengths, 2), (jet.d_junction, 5)):
            fd = (fp[k] - fm[k]) / (2 * h)
            np.testing.assert_allclose(got[:, i], fd, atol=1e-5 * np.abs(fd).max() + 1e-9,
                                       rtol=0, err_msg=f"output {k}, input {i}")
        fd = (fp[1] - fm[1]) / (2 * h)
        np.testing.assert_allclose(jet.d_rot[:, i], fd, atol=1e-5 * np.abs(fd).max(), rtol=0)
        fd = (fp[3] - fm[3]) / (2 * h)
        np.testing.assert_allclose(jet.d_m0[:, i], fd, atol=1e-5 * np.abs(fd).max(), rtol=0)


def test_newton_correction_is_second_order(settings):
    """A base moment off by dm gives values off by O(dm^2) after the jet's correction."""
    imap = input_map(settings.rod_inputs, 6)
    loads = _loads(settings)
    exact, _ = shoot(settings.rod, imap, P, **loads)
    errs = []
    for off in (1.0, 0.1):
        jet = equilibrium_jet(settings.rod, imap, P, exact.m0 + off, **loads)
        errs.append(np.abs(jet.tip - exact.tip).max())
    assert errs[1] < 0.02 * errs[0]  # quadratic: 1/100 for a tenth of the offset


def test_unloaded_uniform_curvature_is_an_exact_circle():
    radius, b, length = 20.0, np.array([0.06, -0.08]), 150.0
    rod = RodParams(rest_lengths=(0.6 * length, 0.4 * length), radius=(radius, radius),
                    bending_stiffness=(1e6, 1e6), linear_density=(0.0, 0.0))
    stretch = 1.2

    def rod_inputs(p):
        p = np.atleast_2d(p)
        n = p.shape[0]
        return (np.full((n, 2), stretch) + 0 * p[:, :2], np.tile(b, (n, 2, 1)) + 0 * p[:, :2, None],
                np.ones((n, 2)) + 0 * p[:, :2])

    jet, conv = shoot(rod, input_map(rod_inputs, 2), np.zeros((1, 2)))
    assert conv.all()
    kappa = np.linalg.norm(b) / radius / stretch
    phi = math.atan2(-b[0], b[1])
    theta = kappa * stretch * length
    expected = np.array([math.cos(phi) * (1 - math.cos(theta)),
                         math.sin(phi) * (1 - math.cos(theta)), math.sin(theta)]) / kappa
    np.testing.assert_allclose(jet.tip[0], expected, atol=1e-9)
    np.testing.assert_allclose(jet.m0, 0.0, atol=1e-12)


def test_error_estimate_refines_a_coarse_scheme(settings):
    """A low-order scheme (levels=2) is refined until its estimate meets int_tol."""
    imap = input_map(settings.rod_inputs, 6)
    loads = _loads(settings)
    m0 = shoot(settings.rod, imap, P, **loads)[0].m0
    tip = forward(settings, P, mass_g=MASS_G, m0_guess=m0, rtol=1e-12, atol=1e-12)[0]
    raw = integrate_tangent(settings.rod, imap, P, m0, levels=2, int_tol=1e9, **loads)
    fine = integrate_tangent(settings.rod, imap, P, m0, levels=2, int_tol=1e-2, **loads)
    assert raw.error.max() > 1e-2 >= fine.error.max()
    raw_err = np.abs(raw.values[:, -1, :3] - tip).max()
    fine_err = np.abs(fine.values[:, -1, :3] - tip).max()
    assert fine_err < 1e-2 * 0.1 and fine_err < 1e-3 * raw_err  # the estimate is conservative


def test_input_map_rejects_a_nonaffine_map(settings):
    def squared(p):
        st, bs, sf = settings.rod_inputs(p)
        return st, bs, sf + 0.1 * np.asarray(p)[:, :2] ** 2

    with pytest.raises(ValueError, match="not affine"):
        input_map(squared, 6)
