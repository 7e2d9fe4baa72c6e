"""PH-IKM and PH-FKM (phshape.kinematics.ph) on the real quintic PH curves."""

from __future__ import annotations

from math import comb

import numpy as np
import pytest
from scipy.optimize import brentq
from scipy.spatial.transform import Rotation

from phshape.curves import get_family
from phshape.kinematics import (
    RobotGeometry,
    get_fk_method,
    get_ik_method,
    h_at_arc_fraction,
    lengths_from_arc,
    pcc_fk,
    ph_fk,
    ph_ik,
    straight_q,
    tube_lengths,
)
from phshape.kinematics.tubes import arc_length_at

ROBOT = RobotGeometry()  # CBHA: 140 + 120 mm, radius 28 -> 18 mm, tubes at 90/210/330 deg
CONST = RobotGeometry(radius_base=22.0, radius_tip=22.0)


def _poses(n, seed, spread=20.0):
    rng = np.random.default_rng(seed)
    q = straight_q(ROBOT) + rng.uniform(-spread, spread, (n, 6))
    tip, rot, junction = pcc_fk(q, ROBOT)
    base = np.zeros((n, 3))
    bt = np.tile([0.0, 0.0, 1.0], (n, 1))
    return base, bt, tip, rot[:, :, 2], junction


def test_straight_arm_gives_equal_tube_lengths_equal_to_the_backbone_length():
    base, bt = np.zeros((1, 3)), np.array([[0.0, 0.0, 1.0]])
    tip = np.array([[0.0, 0.0, 255.0]])
    r = ph_ik(base, bt, tip, bt, CONST)
    assert r.status[0] == "ok"
    assert r.backbone_length[0] == pytest.approx(255.0, abs=1e-10)
    np.testing.assert_allclose(r.total, 255.0, atol=1e-9)
    np.testing.assert_allclose(r.section1, 255.0 * 140 / 260, atol=1e-9)
    assert r.junction_source[0] == "nominal"
    # with the CBHA's taper the straight tubes are slanted segments: sqrt(L² + (R1 - R2)²)
    r = ph_ik(base, bt, tip, bt, ROBOT)
    np.testing.assert_allclose(r.total, np.hypot(255.0, 10.0), atol=1e-9)


@pytest.mark.parametrize("theta,phi", [(0.6, 0.3), (1.2, -2.0), (1.8, 2.9)])
@pytest.mark.parametrize("tangent_scale", ["chord", "length"])
def test_circular_arc_pose_matches_the_constant_curvature_lengths(theta, phi, tangent_scale):
    ell = 250.0
    kappa = theta / ell
    tip = np.array([[np.cos(phi) * (1 - np.cos(theta)) / kappa,
                     np.sin(phi) * (1 - np.cos(theta)) / kappa, np.sin(theta) / kappa]])
    tangent = np.array([[np.cos(phi) * np.sin(theta), np.sin(phi) * np.sin(theta),
                         np.cos(theta)]])
    base, bt = np.zeros((1, 3)), np.array([[0.0, 0.0, 1.0]])
    r = ph_ik(base, bt, tip, tangent, CONST, tangent_scale=tangent_scale, length=ell)
    expected = lengths_from_arc(ell, kappa, phi, 22.0, CONST.angles)
    # The PH quintic through the arc's end poses is planar with total turning theta, so with a
    # constant radius each tube is exactly L_backbone - theta d cos(psi_i - phi) (eq. 1 with the
    # PH backbone length): the tube geometry reproduces eq. 1 to round-off ...
    np.testing.assert_allclose(r.total - r.backbone_length[:, None], expected - ell, atol=1e-9)
    # ... and the only difference from the arc is the backbone length, since a PH quintic is not
    # a circle: the min-energy quintic is shorter (chord scaling: -0.07, -1.0, -5.0 mm here;
    # "length" scaling: -0.01, -0.18, -0.88 mm)
    shortfall = ell - r.backbone_length[0]
    bound = {"chord": 0.6, "length": 0.1}[tangent_scale] * theta**4  # measured ~0.52, ~0.085
    assert 0 < shortfall < bound
    np.testing.assert_allclose(r.total, expected - shortfall, atol=1e-9)


def test_ph_fk_of_ph_ik_returns_the_tip():
    base, bt, tip, tangent, _ = _poses(40, 11)
    ik = ph_ik(base, bt, tip, tangent, ROBOT)
    assert ik.success.all()
    fk = ph_fk(ik.total, tangent, ROBOT)
    assert fk.converged.all() and (fk.status == "ok").all()
    np.testing.assert_allclose(fk.tip, tip, atol=1e-6)
    # warm start from a nearby tip converges to the same point
    fk2 = ph_fk(ik.total, tangent, ROBOT, tip0=tip + 2.0)
    np.testing.assert_allclose(fk2.tip, tip, atol=1e-6)


def test_ph_fk_with_length_tangent_scale_inverts_ph_ik():
    base, bt, tip, tangent, _ = _poses(12, 21)
    length = np.linspace(250.0, 290.0, 12)
    ik = ph_ik(base, bt, tip, tangent, ROBOT, tangent_scale="length", length=length)
    assert ik.success.all()
    fk = ph_fk(ik.total, tangent, ROBOT, tangent_scale="length", length=length)
    assert fk.converged.all()
    np.testing.assert_allclose(fk.tip, tip, atol=1e-6)
    # the default magnitude is the mean measured tube length, a different (valid) model
    fk_default = ph_fk(ik.total, tangent, ROBOT, tangent_scale="length")
    assert fk_default.converged.all()
    assert np.max(np.linalg.norm(fk_default.tip - tip, axis=1)) > 1e-3


def test_ph_fk_in_a_moved_base_frame_and_invalid_rows():
    base, bt, tip, tangent, _ = _poses(6, 12)
    rot = Rotation.from_euler("xyz", [0.4, -0.3, 0.8]).as_matrix()
    off = np.array([5.0, -20.0, 7.0])
    b2, bt2, n02 = off + base @ rot.T, bt @ rot.T, np.tile(rot[:, 0], (6, 1))
    tip2, tan2 = off + tip @ rot.T, tangent @ rot.T
    ik = ph_ik(base, bt, tip, tangent, ROBOT)
    ik2 = ph_ik(b2, bt2, tip2, tan2, ROBOT, normal0=n02)
    np.testing.assert_allclose(ik2.total, ik.total, atol=1e-8)  # rigid-motion invariance
    lengths = ik.total.copy()
    lengths[2] = np.nan
    fk = get_fk_method("ph").solve(lengths, tan2, ROBOT, base=b2, base_tangent=bt2, normal0=n02)
    assert fk.status[2] == "invalid-input" and np.isnan(fk.tip[2]).all()
    keep = [0, 1, 3, 4, 5]
    np.testing.assert_allclose(fk.tip[keep], tip2[keep], atol=1e-6)


def test_junction_sources_and_section1_lengths():
    base, bt, tip, tangent, junction = _poses(8, 13)
    nominal = ph_ik(base, bt, tip, tangent, ROBOT)
    assert (nominal.junction_source == "nominal").all()
    # nominal h: arc length fraction 140/260 of the exact PH length
    s = arc_length_at(nominal.curve, nominal.junction_h)
    np.testing.assert_allclose(s / nominal.backbone_length, 140 / 260, atol=1e-12)
    h = np.full(8, 0.5)
    h[3] = np.nan  # untracked frame falls back to the nominal ratio
    tracked = ph_ik(base, bt, tip, tangent, ROBOT, junction_h=h)
    assert list(tracked.junction_source) == ["tracked"] * 3 + ["nominal"] + ["tracked"] * 4
    np.testing.assert_allclose(tracked.section1[3], nominal.section1[3], atol=1e-12)
    np.testing.assert_allclose(tracked.total, nominal.total, atol=1e-12)
    expected = tube_lengths(nominal.curve, 28.0, 18.0, ROBOT.angles, h_end=np.full(8, 0.5))
    np.testing.assert_allclose(tracked.section1[[0, 1, 2, 4]], expected[[0, 1, 2, 4]], atol=1e-12)
    # junction points: their closest backbone points give h
    pts = nominal.curve.evaluate(np.array([0.45]))[:, 0]
    from_pts = ph_ik(base, bt, tip, tangent, ROBOT, junction=pts)
    np.testing.assert_allclose(from_pts.junction_h, 0.45, atol=1e-7)
    assert (from_pts.junction_source == "tracked").all()
    # monotone: section-1 lengths grow with h
    assert np.all(h_at_arc_fraction(nominal.curve, 0.3) < nominal.junction_h)


def test_closed_form_ph_rmf_matches_the_curve_double_reflection():
    base, bt, tip, tangent, _ = _poses(5, 14, spread=30.0)
    curve = get_family("quintic-ph").from_hermite(base, bt, tip, tangent, tangent_scale="chord")
    fast = tube_lengths(curve, 28.0, 18.0, ROBOT.angles)
    slow = tube_lengths(curve, 28.0, 18.0, ROBOT.angles, frame="curve")
    np.testing.assert_allclose(fast, slow, atol=1e-8)
    dense = tube_lengths(curve, 28.0, 18.0, ROBOT.angles, n_nodes=128)
    np.testing.assert_allclose(fast, dense, atol=1e-9)


def test_registry_ph_ik_matches_the_function_and_failed_frames_are_nan():
    base, bt, tip, tangent, _ = _poses(4, 15)
    tip[1] = 0.0  # tip on the base: the curve core reports invalid input
    sol = get_ik_method("ph").solve(base, bt, tip, tangent, ROBOT)
    assert sol.status[1] != "ok" and np.isnan(sol.total[1]).all()
    direct = ph_ik(base[[0, 2, 3]], bt[[0, 2, 3]], tip[[0, 2, 3]], tangent[[0, 2, 3]], ROBOT)
    np.testing.assert_allclose(sol.total[[0, 2, 3]], direct.total, atol=1e-12)


def test_h_at_arc_fraction_converges_quadratically_to_the_root_brentq_finds():
    # speeds from 1 to ~900 along one curve (random end tangents): Newton with the bisection
    # guard, 12 iterations; a converged step at the root is no longer bisected away (it was:
    # 38 of 400 frames were up to 0.07 off after 8 iterations and were saved by the 60 cap)
    rng = np.random.default_rng(1)
    n = 400
    d, th, az = rng.uniform(120, 220, n), rng.uniform(0, np.pi / 4, n), rng.uniform(0, 2 * np.pi, n)
    tip = np.stack([d * np.sin(th) * np.cos(az), d * np.sin(th) * np.sin(az), d * np.cos(th)], 1)
    tt = rng.normal(0, 0.5, (n, 3))
    tt[:, 2] = 1
    curve = get_family("quintic-ph").from_hermite(np.zeros((n, 3)), np.tile([0, 0, 1.0], (n, 1)),
                                                  tip, tt)
    frac = rng.uniform(0, 1, n)
    sig = np.asarray(curve.sigma_coefficients())
    s_k = np.concatenate([np.zeros((n, 1)), np.cumsum(sig, axis=1) / 5], axis=1)

    def s_of(h, k):  # the arc-length polynomial (PH_MATH §2.2), in plain Bernstein form
        return sum(comb(5, j) * h**j * (1 - h) ** (5 - j) * s_k[k, j] for j in range(6))

    ref = np.array([brentq(lambda h, k=k: s_of(h, k) - frac[k] * s_k[k, -1], 0, 1, xtol=1e-15)
                    for k in range(n)])
    assert np.ptp(sig, axis=1).max() > 500  # the sample holds strongly non-uniform speeds
    assert np.max(np.abs(h_at_arc_fraction(curve, frac, max_iter=12) - ref)) < 1e-13
