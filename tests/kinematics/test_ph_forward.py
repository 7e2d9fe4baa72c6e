"""PH-FKM (phshape.kinematics.ph_forward): six lengths, the implicit-derivative Jacobian,
the conditioning column and the trajectory prior, checked against independent oracles."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from scipy.integrate import quad
from scipy.optimize import brentq

from phshape.errors import InputError
from phshape.geometry.bezier import bernstein
from phshape.kinematics import (
    RobotGeometry,
    get_fk_method,
    pcc_fk,
    ph_fk,
    ph_forward_model,
    ph_ik,
    straight_q,
)
from phshape.kinematics.ph import h_at_arc_fraction
from phshape.kinematics.ph_forward_model import LengthModel, junction_h, modified_newton
from phshape.kinematics.ph_jacobian import energy_jets, tube_length_derivatives
from phshape.kinematics.tubes import tube_lengths_many

ROBOT = RobotGeometry()


def _poses(n, seed, spread=20.0):
    rng = np.random.default_rng(seed)
    q = straight_q(ROBOT) + rng.uniform(-spread, spread, (n, 6))
    tip, rot, _ = pcc_fk(q, ROBOT)
    return np.zeros((n, 3)), np.tile([0.0, 0.0, 1.0], (n, 1)), tip, rot[:, :, 2]


def _six_lengths(base, bt, tip, tangent, fraction):
    """PH-IKM lengths L1..L3 and l1..l3 with the junction at an arc-length fraction."""
    ik = ph_ik(base, bt, tip, tangent, ROBOT, with_section1=False)
    hj = h_at_arc_fraction(ik.curve, fraction)
    total, sec1 = tube_lengths_many(ik.curve, ROBOT.radius_base, ROBOT.radius_tip, ROBOT.angles,
                                    [None, hj])
    return total, sec1


def test_ph6_inverts_the_six_length_ph_ikm():
    base, bt, tip, tangent = _poses(16, 3)
    frac = np.full(16, 0.55)
    total, sec1 = _six_lengths(base, bt, tip, tangent, frac)
    fk = ph_fk(total, tangent, ROBOT, section1=sec1, lengths="six", junction_fraction=frac)
    assert fk.converged.all()
    np.testing.assert_allclose(fk.tip, tip, atol=1e-5)
    assert fk.residuals.shape == (16, 6) and np.max(np.abs(fk.residuals)) < 1e-6
    # from a 10 mm offset start as well
    fk2 = ph_fk(total, tangent, ROBOT, tip + 10.0, section1=sec1, lengths="six",
                junction_fraction=frac)
    np.testing.assert_allclose(fk2.tip, tip, atol=1e-5)


def test_default_junction_fraction_is_the_measured_mean_length_ratio():
    base, bt, tip, tangent = _poses(8, 4)
    total, sec1 = _six_lengths(base, bt, tip, tangent, np.full(8, 0.55))
    ratio = sec1.mean(axis=1) / total.mean(axis=1)
    a = ph_fk(total, tangent, ROBOT, section1=sec1, lengths="six")
    b = ph_fk(total, tangent, ROBOT, section1=sec1, lengths="six", junction_fraction=ratio)
    np.testing.assert_allclose(a.tip, b.tip, atol=1e-9)
    assert abs(ratio - 0.55).max() < 5e-3  # mean tube length ~ centre line (KINEMATICS eq. 1)


def _fd_full_model(model, idx, tip, d):
    """Central differences of the full min-energy model (global angle search at every point)."""
    return np.stack([(model.evaluate(idx, tip + d * e)[0] - model.evaluate(idx, tip - d * e)[0])
                     / (2 * d) for e in np.eye(3)], axis=-1)


def test_analytic_jacobian_matches_central_differences_of_the_full_model():
    # oracle: central differences of the full model, which runs the global angle search at
    # every point and shares no code with the forward-mode derivative (ph_jacobian).
    # Tolerance from the step: the search polishes the angles to a Newton step < 1e-12 rad, so
    # the model is noisy by ~1e-12 rad x |dL/dphi| (< 10 mm/rad) = 1e-11 mm, giving 1e-8 mm/mm
    # at d = 1e-3 mm; the truncation d^2 |third derivative| / 6 is ~1e-11 (L varies on the
    # 100 mm scale). 1e-7 is ten times that bound; the previous finite-difference Jacobian was
    # off by ~1e-5.
    base, bt, tip, tangent = _poses(6, 5)
    n0 = np.tile([1.0, 0.0, 0.0], (6, 1))
    for frac in (None, np.full(6, 0.54)):
        model = LengthModel(ROBOT, base, bt, n0, tangent, None, frac, "min-energy", "bending",
                            "chord", 32)
        idx = np.arange(6)
        f0, phi = model.evaluate(idx, tip)
        jac, _ = model.jacobian(idx, tip, phi, f0)
        fd = _fd_full_model(model, idx, tip, 1e-3)
        assert np.max(np.abs(jac - fd)) <= 1e-7
        # the frozen-angle derivative alone is measurably different (the implicit term matters)
        d = 1e-3
        frozen = np.stack([(model._lengths(idx, model._curves(idx, tip + d * e, phi))
                            - model._lengths(idx, model._curves(idx, tip - d * e, phi))) / (2 * d)
                           for e in np.eye(3)], axis=-1)
        assert np.max(np.abs(frozen - fd)) > 1e-3


def test_energy_jets_match_differences_of_the_curve_energy():
    # oracle: QuinticPHCurve.bending_energy (the curve core's rule, 20 nodes as the search's
    # polish) of explicit-angle curves, by central differences; the jets share no code with it.
    base, bt, tip, tangent = _poses(5, 8)
    n0 = np.tile([1.0, 0.0, 0.0], (5, 1))
    model = LengthModel(ROBOT, base, bt, n0, tangent, None, None, "min-energy", "bending", "chord",
                        32)
    idx = np.arange(5)
    _, phi = model.evaluate(idx, tip)
    phi = phi + 0.1  # off the minimum: a nonzero gradient is checked too
    std = model.standard(idx, tip)
    jets = energy_jets(std.u0, std.u1, std.dp, phi[:, 0], phi[:, 1], n_nodes=20)

    def energy(dphi, dp_std):
        pts = tip + np.einsum("nji,nj->ni", std.rot, dp_std)  # standard -> original offset
        return model._curves(idx, pts, phi + dphi).bending_energy(n_nodes=20)

    z2, z3 = np.zeros((5, 2)), np.zeros((5, 3))
    e, d = 1e-4, 1e-3  # rad, mm; rounding ~1e-16 E / e^2 ~ 1e-8 E, truncation ~e^2 ~ 1e-8
    np.testing.assert_allclose(jets.energy, energy(z2, z3), rtol=1e-12)
    for a in range(2):
        ua = np.zeros((5, 2))
        ua[:, a] = e
        g = (energy(ua, z3) - energy(-ua, z3)) / (2 * e)
        np.testing.assert_allclose(jets.grad[a], g, rtol=1e-6, atol=1e-9 * np.abs(g).max())
        for b in range(2):
            ub = np.zeros((5, 2))
            ub[:, b] = e
            h = (energy(ua + ub, z3) - energy(ua - ub, z3) - energy(ub - ua, z3)
                 + energy(-ua - ub, z3)) / (4 * e * e)
            np.testing.assert_allclose(jets.hess[a, b], h, rtol=1e-5)
        for k in range(3):
            vk = np.zeros((5, 3))
            vk[:, k] = d
            m = (energy(ua, vk) - energy(ua, -vk) - energy(-ua, vk)
                 + energy(-ua, -vk)) / (4 * e * d)
            np.testing.assert_allclose(jets.hess[a, 2 + k], m, rtol=1e-5,
                                       atol=1e-5 * np.abs(m).max())


def test_fk_round_trip_and_the_reported_residual_is_the_global_models():
    # IK -> FK to < 1e-6 mm; the reported residual is that of the global-search model at the tip
    base, bt, tip, tangent = _poses(24, 9, spread=25.0)
    ik = ph_ik(base, bt, tip, tangent, ROBOT)
    for s1 in (None, ik.section1):
        fk = ph_fk(ik.total, tangent, ROBOT, section1=s1)
        assert fk.converged.all()
        assert np.max(np.linalg.norm(fk.tip - tip, axis=1)) < 1e-6
        again = ph_ik(base, bt, fk.tip, tangent, ROBOT, with_section1=False)
        np.testing.assert_allclose(np.max(np.abs(again.total - ik.total), axis=1), fk.residual,
                                   atol=1e-12)
        assert np.all(fk.residual <= 1e-9)


def test_newton_converges_in_few_iterations_and_reports_conditioning():
    base, bt, tip, tangent = _poses(20, 6)
    ik = ph_ik(base, bt, tip, tangent, ROBOT)
    fk = ph_fk(ik.total, tangent, ROBOT, section1=ik.section1)
    assert fk.converged.all()
    np.testing.assert_allclose(fk.tip, tip, atol=1e-6)
    assert np.max(fk.iterations) <= 8
    # cond_sv_min = smallest singular value of the FD Jacobian of the full model at the tip
    model = LengthModel(ROBOT, base, bt, np.tile([1.0, 0.0, 0.0], (20, 1)), tangent, None, None,
                        "min-energy", "bending", "chord", 32)
    fd = _fd_full_model(model, np.arange(20), tip, 1e-3)
    sv = np.linalg.svd(fd, compute_uv=False)[:, -1]
    np.testing.assert_allclose(fk.cond_sv_min, sv, rtol=2e-2)
    assert np.median(fk.cond_sv_min) < 0.2  # three lengths + imposed direction: ill-conditioned


def test_ph6_is_better_conditioned_than_ph():
    base, bt, tip, tangent = _poses(12, 7)
    total, sec1 = _six_lengths(base, bt, tip, tangent, np.full(12, 0.54))
    a = ph_fk(total, tangent, ROBOT, section1=sec1)
    b = ph_fk(total, tangent, ROBOT, section1=sec1, lengths="six", junction_fraction=0.54)
    assert np.all(b.cond_sv_min > a.cond_sv_min)


def _smooth_take(n=80, rate=120.0):
    t = np.arange(n) / rate
    q = straight_q(ROBOT) + 15.0 * np.sin(2 * np.pi * np.outer(t, [0.5, 0.7, 0.3, 0.6, 0.4, 0.8])
                                          + np.arange(6))
    tip, rot, _ = pcc_fk(q, ROBOT)
    return t, tip, rot[:, :, 2]


def test_trajectory_prior_reduces_the_noise_on_a_smooth_take():
    t, tip, tangent = _smooth_take()
    n = t.size
    base, bt = np.zeros((n, 3)), np.tile([0.0, 0.0, 1.0], (n, 1))
    ik = ph_ik(base, bt, tip, tangent, ROBOT)
    rng = np.random.default_rng(0)
    noisy = ik.total + rng.normal(0.0, 0.2, ik.total.shape)
    sec1 = ik.section1 + rng.normal(0.0, 0.2, ik.total.shape)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        frame = ph_fk(noisy, tangent, ROBOT, section1=sec1)
        traj = ph_fk(noisy, tangent, ROBOT, section1=sec1, trajectory=True, time=t)
        exact = ph_fk(ik.total, tangent, ROBOT, section1=ik.section1, trajectory=True, time=t)
    e_frame = np.linalg.norm(frame.tip - tip, axis=1).mean()
    e_traj = np.linalg.norm(traj.tip - tip, axis=1).mean()
    assert e_traj < 0.5 * e_frame
    # second differences (zig-zag) shrink
    zz = lambda p: np.linalg.norm(np.diff(p, 2, axis=0), axis=1).mean()  # noqa: E731
    assert zz(traj.tip) < 0.2 * zz(frame.tip)
    # on exact lengths the prior's bias (2000 mm/s^2 against 0.2 mm) is well below what the
    # noise does to the per-frame solutions (measured: ~0.6 mm mean vs ~4 mm)
    e_exact = np.linalg.norm(exact.tip - tip, axis=1).mean()
    assert e_exact < 0.3 * e_frame, (e_exact, e_traj, e_frame)


def test_trajectory_needs_increasing_time_and_ph6_needs_section1():
    t, tip, tangent = _smooth_take(10)
    n = t.size
    ik = ph_ik(np.zeros((n, 3)), np.tile([0.0, 0.0, 1.0], (n, 1)), tip, tangent, ROBOT)
    with pytest.raises(InputError, match="time"):
        ph_fk(ik.total, tangent, ROBOT, trajectory=True)
    with pytest.raises(InputError, match="increasing"):
        ph_fk(ik.total, tangent, ROBOT, section1=ik.section1, trajectory=True, time=t[::-1])
    with pytest.raises(InputError, match="section-1"):
        ph_fk(ik.total, tangent, ROBOT, lengths="six")
    with pytest.raises(InputError, match="lengths"):
        ph_fk(ik.total, tangent, ROBOT, lengths="seven")


def test_registry_variants():
    t, tip, tangent = _smooth_take(12)
    n = t.size
    ik = ph_ik(np.zeros((n, 3)), np.tile([0.0, 0.0, 1.0], (n, 1)), tip, tangent, ROBOT)
    for name in ("ph", "ph6", "ph-traj", "ph6-traj"):
        sol = get_fk_method(name).solve(ik.total, tangent, ROBOT, section1=ik.section1, time=t)
        assert sol.tip.shape == (n, 3) and sol.result.cond_sv_min.shape == (n,)


def _quad_junction(sig, frac):
    """h where quad(speed) reaches ``frac`` of the total (brentq)."""
    def speed(t):
        return float(bernstein(np.array([t]), 4)[0] @ sig)

    total = quad(speed, 0.0, 1.0, epsabs=1e-13)[0]
    return brentq(lambda x: quad(speed, 0.0, x, epsabs=1e-13)[0] - frac * total, 0.0, 1.0,
                  xtol=1e-15)


def test_junction_parameter_matches_quadrature_of_the_speed():
    # oracle: scipy quad of the quartic speed and brentq, independent of the Newton on the
    # closed-form arc-length quintic
    rng = np.random.default_rng(3)
    sig = rng.uniform(150.0, 400.0, (12, 5))
    frac = rng.uniform(0.3, 0.8, 12)
    h = junction_h(sig, frac)
    for k in range(12):
        assert abs(h[k] - _quad_junction(sig[k], frac[k])) < 1e-12


def _eigh_modified_newton(jet, radius):
    """Oracle of modified_newton: LAPACK's eigen-decomposition (numpy.linalg.eigh)."""
    g = np.stack([jet[1], jet[2]], axis=1)
    h = np.stack([np.stack([jet[3], jet[4]], -1), np.stack([jet[4], jet[5]], -1)], -2)
    good = np.all(np.isfinite(h), axis=(1, 2)) & np.all(np.isfinite(g), axis=1)
    lam, vec = np.linalg.eigh(np.where(good[:, None, None], h, np.eye(2)))
    floor = 1e-8 * np.max(np.abs(lam), axis=1, keepdims=True) + 1e-300
    c = -np.einsum("kji,kj->ki", vec, np.where(good[:, None], g, 0.0)) / np.maximum(
        np.abs(lam), floor)
    step = np.einsum("kij,kj->ki", vec, c)
    norm = np.linalg.norm(step, axis=1)
    inside = norm <= radius
    step *= np.where(inside, 1.0, radius / np.maximum(norm, 1e-300))[:, None]
    return np.where(good[:, None], step, 0.0), good & inside & (lam[:, 0] > 0)


def test_closed_form_modified_newton_step_matches_an_eigendecomposition():
    # the 2 x 2 closed form (eigenvalues m +- r, projector) against numpy.linalg.eigh, on
    # convex, indefinite, singular, diagonal, equal-eigenvalue and non-finite Hessians
    rng = np.random.default_rng(11)
    k = 4000
    jet = rng.normal(size=(6, k)) * np.exp(rng.normal(size=(6, k)))
    jet[4, :20] = 0.0                        # diagonal
    jet[3, :10] = jet[5, :10]                # ... with equal eigenvalues
    jet[4, 20:40] = 1e-13 * jet[3, 20:40]    # nearly diagonal
    jet[3:6, 40:60] = 1.0                    # singular
    jet[3, 60] = np.nan
    jet[1, 61] = np.inf
    radius = rng.uniform(0.0, 3.0, k)
    step, newton = modified_newton(jet, radius)
    ref, ref_newton = _eigh_modified_newton(jet, radius)
    scale = np.maximum(np.abs(ref).max(axis=1, keepdims=True), 1e-300)
    assert np.max(np.abs(step - ref) / scale) < 1e-12
    np.testing.assert_array_equal(newton, ref_newton)
    assert np.all(step[60:62] == 0.0) and not newton[60:62].any()


def test_descent_from_the_cc_angles_ends_at_the_global_minimum_in_few_iterations(monkeypatch):
    # the benchmark trajectory (benchmarks/kinematics.py), tips 2 mm off: the CC basin is the
    # global one there (oracle: the global angle search of ph_ik); a step whose energy change
    # is at the rounding level must not shrink the trust region in a loop (it took 18
    # iterations for one frame when such steps were refused)
    n = 6314
    t = np.linspace(0.0, 1.0, n)[:, None]
    q = straight_q(ROBOT) + 25.0 * np.sin(2 * np.pi * np.array([3.0, 5.0, 7.0, 4.0, 6.0, 9.0])
                                          * t + np.array([0.0, 2.1, 4.2, 1.0, 3.1, 5.2]))
    tip, rot, _ = pcc_fk(q, ROBOT)
    sel = np.linspace(0, n - 1, 300).astype(int)
    m = sel.size
    model = LengthModel(ROBOT, np.zeros((m, 3)), np.tile([0.0, 0.0, 1.0], (m, 1)),
                        np.tile([1.0, 0.0, 0.0], (m, 1)), rot[sel, :, 2], None, None, "min-energy",
                        "bending", "chord", 32)
    p0 = tip[sel] + np.random.default_rng(0).normal(0.0, 2.0, (m, 3))
    calls = []
    original = ph_forward_model.modified_newton
    monkeypatch.setattr(ph_forward_model, "modified_newton",
                        lambda jet, radius: calls.append(1) or original(jet, radius))
    _, phi, ok = model.descend(np.arange(m), p0)
    assert ok.all()
    assert len(calls) <= 12
    _, phi_global = model.evaluate(np.arange(m), p0)
    d = np.mod(phi - phi_global + np.pi, 2 * np.pi) - np.pi
    assert np.max(np.hypot(d[:, 0], d[:, 1])) < 1e-9


def test_standard_frame_lengths_match_the_curve_tube_lengths():
    # the trial tips' lengths (standard-frame preimage, value-only path of
    # tube_length_derivatives) against tube_lengths_many on the explicit-angle curves (the
    # curve core's RMF quadrature in the original frame), L and l; the value-only path gives
    # the same numbers as the derivative path
    base, bt, tip, tangent = _poses(10, 12)
    n0 = np.tile([1.0, 0.0, 0.0], (10, 1))
    frac = np.full(10, 0.55)
    model = LengthModel(ROBOT, base, bt, n0, tangent, None, frac, "min-energy", "bending", "chord",
                        32)
    idx = np.arange(10)
    _, phi = model.evaluate(idx, tip)
    std, prob = model.problem(idx, tip)
    got = model.lengths_standard(idx, std, prob, phi)
    curve = model._curves(idx, tip, phi)
    hj = h_at_arc_fraction(curve, frac)
    total, sec1 = tube_lengths_many(curve, ROBOT.radius_base, ROBOT.radius_tip, ROBOT.angles,
                                    [None, hj])
    np.testing.assert_allclose(got, np.concatenate([total, sec1], axis=1), rtol=0, atol=1e-9)
    jets = energy_jets(std.u0, std.u1, std.dp, phi[:, 0], phi[:, 1], n_nodes=20)
    args = (std.n0, ROBOT.radius_base, ROBOT.radius_tip, ROBOT.angles, hj, frac)
    values, none = tube_length_derivatives(jets.preimage, jets.preimage_grad[:0], *args)
    with_derivative, _ = tube_length_derivatives(jets.preimage, jets.preimage_grad[:1], *args)
    np.testing.assert_array_equal(values, with_derivative)
    assert none.shape == (10, 6, 0)


def test_ph6_on_noisy_lengths_is_the_least_squares_optimum_of_the_fine_jacobian():
    # the least-squares optimum J^T f = 0 depends on the Jacobian: ph6 must end where the
    # analytic Jacobian (checked against central differences of the full model above) is
    # orthogonal to the residual; measured 7e-9 relative, 5e-7 with the 8-node Jacobian that
    # Newton on L1..L3 may use far from its root
    rng = np.random.default_rng(13)
    n = 12
    base, bt, tip, tangent = _poses(n, 13)
    ik = ph_ik(base, bt, tip, tangent, ROBOT)
    total = ik.total + rng.normal(0.0, 0.2, (n, 3))
    sec1 = ik.section1 + rng.normal(0.0, 0.2, (n, 3))
    fk = ph_fk(total, tangent, ROBOT, section1=sec1, lengths="six")
    frac = np.mean(sec1, axis=1) / np.mean(total, axis=1)
    model = LengthModel(ROBOT, base, bt, np.tile([1.0, 0.0, 0.0], (n, 1)), tangent, None, frac,
                        "min-energy", "bending", "chord", 32)
    idx = np.arange(n)
    f, phi = model.evaluate(idx, fk.tip)
    jac, _ = model.jacobian(idx, fk.tip, phi, f)
    res = f - np.concatenate([total, sec1], axis=1)
    np.testing.assert_allclose(res, fk.residuals, atol=1e-12)
    grad = np.linalg.norm(np.einsum("kmi,km->ki", jac, res), axis=1)
    assert np.max(grad / (np.linalg.norm(jac, axis=(1, 2)) * np.linalg.norm(res, axis=1))) < 5e-8
