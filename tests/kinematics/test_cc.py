"""Constant-curvature model (phshape.kinematics.cc) against KINEMATICS.md and slow oracles."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import minimize
from scipy.spatial.transform import Rotation

from phshape.errors import ConfigError, ConvergenceWarning, InputError
from phshape.kinematics import (
    RobotGeometry,
    arc_transform,
    get_fk_method,
    get_ik_method,
    lengths_from_arc,
    lengths_from_q,
    pcc_fk,
    pcc_ik_nr,
    q_from_lengths,
    section_arc_from_lengths,
    straight_q,
)

ROBOT = RobotGeometry.from_config(
    {"section_lengths_mm": [140.0, 120.0], "tube_radius_mm": [28.0, 18.0],
     "tube_angles_deg": [90.0, 210.0, 330.0]}
)

# KINEMATICS.md §2.2 table: tube layout (deg) -> closed-form phi(l1, l2, l3)
S3 = np.sqrt(3.0)
LAYOUTS = {
    (90.0, 210.0, 330.0): lambda l1, l2, l3: np.arctan2(S3 * (l2 + l3 - 2 * l1), 3 * (l2 - l3)),
    (90.0, 330.0, 210.0): lambda l1, l2, l3: np.arctan2(S3 * (l2 + l3 - 2 * l1), 3 * (l3 - l2)),
    (0.0, 120.0, 240.0): lambda l1, l2, l3: np.arctan2(S3 * (l3 - l2), l2 + l3 - 2 * l1),
    (0.0, 240.0, 120.0): lambda l1, l2, l3: np.arctan2(3 * (l2 - l3), S3 * (l2 + l3 - 2 * l1)),
}
PROPS = settings(max_examples=60, deadline=None, derandomize=True)


def _wrap(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


@pytest.mark.parametrize("layout", list(LAYOUTS))
@PROPS
@given(
    ell=st.floats(40.0, 250.0),
    theta=st.floats(1e-3, 2.5),
    phi=st.floats(-np.pi, np.pi),
    radius=st.floats(5.0, 40.0),
)
def test_arc_from_lengths_inverts_eq1_for_every_layout(layout, ell, theta, phi, radius):
    angles = np.deg2rad(layout)
    lengths = lengths_from_arc(ell, theta / ell, phi, radius, angles)
    e, k, p = section_arc_from_lengths(lengths, radius, angles)
    assert e[0] == pytest.approx(ell, rel=1e-12)
    assert k[0] * e[0] == pytest.approx(theta, rel=1e-9, abs=1e-12)
    assert abs(_wrap(p[0] - phi)) < 1e-8
    # the vector form reproduces the table's closed form and theta = 2 sqrt(S) / (3 d)
    l1, l2, l3 = lengths[0]
    assert abs(_wrap(p[0] - LAYOUTS[layout](l1, l2, l3))) < 1e-8
    s = l1**2 + l2**2 + l3**2 - l1 * l2 - l1 * l3 - l2 * l3
    # (the sqrt(S) form loses digits by cancellation at small theta; the vector form does not)
    assert k[0] * e[0] == pytest.approx(2 * np.sqrt(s) / (3 * radius), rel=1e-9, abs=1e-8)


def test_arc_from_lengths_handles_a_general_layout_and_the_straight_pose():
    angles = np.deg2rad([10.0, 100.0, 250.0])  # not 120 deg apart: the linear solve still inverts
    lengths = lengths_from_arc([150.0, 150.0], [0.01, 0.0], [0.7, 0.0], 20.0, angles)
    e, k, p = section_arc_from_lengths(lengths, 20.0, angles)
    np.testing.assert_allclose(e, 150.0, rtol=1e-13)
    np.testing.assert_allclose(k, [0.01, 0.0], atol=1e-15)
    assert p[0] == pytest.approx(0.7, abs=1e-12) and p[1] == 0.0
    with pytest.raises(ConfigError, match="tube_angles"):
        RobotGeometry(tube_angles=(0.0, 0.0, 2.0))


def _oracle_section(ell, kappa, phi):
    """Thesis eq. 2.2 / KINEMATICS.md §2.4 (ii) as a 4x4 matrix, written out entry by entry."""
    th = kappa * ell
    c, s, ct, st_ = np.cos(phi), np.sin(phi), np.cos(th), np.sin(th)
    t = np.eye(4)
    t[:3, :3] = [[c * c * (ct - 1) + 1, s * c * (ct - 1), c * st_],
                 [s * c * (ct - 1), s * s * (ct - 1) + 1, s * st_],
                 [-c * st_, -s * st_, ct]]
    if kappa > 0:  # 1 - cos = 2 sin^2(theta/2): no cancellation at tiny theta
        one_minus = 2.0 * np.sin(th / 2.0) ** 2
        t[:3, 3] = [c * one_minus / kappa, s * one_minus / kappa, st_ / kappa]
    else:
        t[:3, 3] = [0.0, 0.0, ell]
    return t


def test_section_rotation_is_the_no_twist_form():
    rng = np.random.default_rng(3)
    ell, kappa, phi = rng.uniform(50, 150, 20), rng.uniform(0, 0.02, 20), rng.uniform(-3, 3, 20)
    _, rot = arc_transform(ell, kappa, phi)
    th = kappa * ell
    expected = (Rotation.from_euler("z", phi[:, None]) * Rotation.from_euler("y", th[:, None])
                * Rotation.from_euler("z", -phi[:, None])).as_matrix()
    np.testing.assert_allclose(rot, expected, atol=1e-14)


def test_pcc_fk_matches_a_per_frame_homogeneous_transform_oracle():
    rng = np.random.default_rng(4)
    q = straight_q(ROBOT) + rng.uniform(-25, 25, (40, 6))
    q[0] = straight_q(ROBOT)  # straight
    q[1, :3] = 140.0  # straight first section only
    q[2] = straight_q(ROBOT) + 1e-7 * np.arange(6)  # within the small-angle series
    tip, rot, junction = pcc_fk(q, ROBOT)
    d1, d2 = ROBOT.section_radii
    for i in range(q.shape[0]):  # slow oracle: compose 4x4 transforms frame by frame
        t = np.eye(4)
        for lengths, d in ((q[i, :3], d1), (q[i, 3:], d2)):
            e, k, p = section_arc_from_lengths(lengths, d, ROBOT.angles)
            t = t @ _oracle_section(e[0], k[0], p[0])
            if d == d1:
                np.testing.assert_allclose(junction[i], t[:3, 3], atol=1e-9)
        np.testing.assert_allclose(tip[i], t[:3, 3], atol=1e-9)
        np.testing.assert_allclose(rot[i], t[:3, :3], atol=1e-11)
    np.testing.assert_allclose(tip[0], [0, 0, 260.0], atol=1e-12)


def test_small_angle_series_is_continuous_with_the_closed_form():
    theta = np.array([0.0999999, 0.1000001])  # both sides of the series threshold
    p, rot = arc_transform(100.0 * np.ones(2), theta / 100.0, np.zeros(2))
    np.testing.assert_allclose(p[0], p[1], atol=2e-5)
    exact = 100.0 / theta * np.array([1 - np.cos(theta), np.sin(theta)])
    np.testing.assert_allclose(p[:, [0, 2]].T, exact, rtol=1e-13)


def test_mean_and_base_section_radius():
    np.testing.assert_allclose(ROBOT.section_radii, [28 - 10 * 70 / 260, 28 - 10 * 200 / 260])
    base = RobotGeometry(section_radius="base")
    np.testing.assert_allclose(base.section_radii, [28.0, 28 - 10 * 140 / 260])


def test_q_and_potentiometer_lengths_round_trip():
    total = np.array([[260.0, 250.0, 270.0]])
    section1 = np.array([[140.0, 130.0, 150.0]])
    q = q_from_lengths(total, section1)
    np.testing.assert_allclose(q, [[140, 130, 150, 120, 120, 120]])
    t2, s2 = lengths_from_q(q)
    np.testing.assert_allclose(t2, total)
    np.testing.assert_allclose(s2, section1)


def _targets(n, seed, spread=20.0):
    rng = np.random.default_rng(seed)
    q = straight_q(ROBOT) + rng.uniform(-spread, spread, (n, 6))
    tip, rot, _ = pcc_fk(q, ROBOT)
    return q, tip, rot[:, :, 2]


@pytest.mark.slow
def test_pcc_ik_position_reaches_the_target_and_is_the_nearest_solution():
    q_true, tip, _ = _targets(60, 5)
    res = pcc_ik_nr(tip, robot=ROBOT)
    assert res.converged.all() and (res.status == "ok").all()
    assert np.max(res.position_error) < 1e-8
    np.testing.assert_allclose(pcc_fk(res.q, ROBOT)[0], tip, atol=1e-8)
    # the regularised solution does not depend on the initial guess ...
    rng = np.random.default_rng(6)
    res2 = pcc_ik_nr(tip, q0=q_true + rng.normal(0, 3, q_true.shape), robot=ROBOT)
    np.testing.assert_allclose(res2.q, res.q, atol=1e-5)
    # ... and PCC-NR(PCC-FK(q)) returns q for q in the regularised solution set
    res3 = pcc_ik_nr(pcc_fk(res.q, ROBOT)[0], robot=ROBOT)
    np.testing.assert_allclose(res3.q, res.q, atol=1e-6)
    # slow oracle: SLSQP on min |q - q_straight|^2 s.t. tip(q) = target, from the true q
    ref = straight_q(ROBOT)
    for i in range(4):
        cons = {"type": "eq", "fun": lambda x, i=i: pcc_fk(x, ROBOT)[0][0] - tip[i]}
        sol = minimize(lambda x: np.sum((x - ref) ** 2), q_true[i], jac=lambda x: 2 * (x - ref),
                       constraints=[cons], method="SLSQP",
                       options={"ftol": 1e-12, "maxiter": 500})
        assert sol.success
        assert np.sum((res.q[i] - ref) ** 2) <= sol.fun + 1e-9
        np.testing.assert_allclose(res.q[i], sol.x, atol=1e-4)


def test_pcc_ik_position_and_tangent():
    q_true, tip, tangent = _targets(200, 7)
    res = pcc_ik_nr(tip, tangent, robot=ROBOT)
    assert res.converged.all()
    tip2, rot2, _ = pcc_fk(res.q, ROBOT)
    np.testing.assert_allclose(tip2, tip, atol=1e-8)
    np.testing.assert_allclose(rot2[:, :, 2], tangent, atol=1e-10)
    # nearest to the straight pose: never farther than the generating q
    ref = straight_q(ROBOT)
    assert np.all(np.linalg.norm(res.q - ref, axis=1) <= np.linalg.norm(q_true - ref, axis=1) + 1e-6)
    # PCC-NR(PCC-FK(q)) returns q: for the regularised q, and for q_true when it is the reference
    res3 = pcc_ik_nr(tip2, rot2[:, :, 2], robot=ROBOT)
    np.testing.assert_allclose(res3.q, res.q, atol=1e-6)
    res4 = pcc_ik_nr(tip, tangent, q0=q_true + 1.0, q_ref=q_true, robot=ROBOT)
    np.testing.assert_allclose(res4.q, q_true, atol=1e-6)


def test_pcc_ik_sequential_warm_start_follows_a_trajectory():
    s = np.linspace(0, 1, 25)[:, None]
    q = straight_q(ROBOT) + np.hstack([15 * np.sin(3 * s), -10 * s, 5 * np.cos(2 * s) - 5,
                                       -12 * s, 8 * np.sin(4 * s), 3 * s])
    tip = pcc_fk(q, ROBOT)[0]
    seq = pcc_ik_nr(tip, robot=ROBOT, warm_start="sequential", q_ref="initial")
    assert seq.converged.all()
    np.testing.assert_allclose(seq.tip, tip, atol=1e-8)
    assert np.max(np.abs(np.diff(seq.q, axis=0))) < 5.0  # no jumps between frames
    ref = pcc_ik_nr(tip, robot=ROBOT, warm_start="sequential")  # q_ref straight: path independent
    np.testing.assert_allclose(ref.q, pcc_ik_nr(tip, robot=ROBOT).q, atol=1e-5)


def test_pcc_ik_records_invalid_and_unconverged_frames():
    _, tip, _ = _targets(3, 8)
    tip[1] = np.nan
    res = pcc_ik_nr(tip, robot=ROBOT)
    assert list(res.status) == ["ok", "invalid-input", "ok"]
    assert np.isnan(res.q[1]).all() and np.isnan(res.total[1]).all()
    with pytest.warns(ConvergenceWarning, match="did not converge"):
        res = pcc_ik_nr(tip, robot=ROBOT, max_iter=1)
    assert "not-converged" in set(res.status)
    with pytest.raises(InputError, match="warm_start"):
        pcc_ik_nr(tip, robot=ROBOT, warm_start="previous")


def test_registry_rejects_unknown_names_and_transforms_the_base_frame():
    with pytest.raises(InputError, match="ph, pcc-nr"):
        get_ik_method("newton")
    with pytest.raises(InputError, match="ph, arc"):
        get_fk_method("cosserat")
    q, tip, tangent = _targets(10, 9)
    total, section1 = lengths_from_q(q)
    rot = Rotation.from_euler("xyz", [0.3, -0.2, 1.1]).as_matrix()
    offset = np.array([10.0, -5.0, 3.0])
    bt, n0 = rot[:, 2], rot[:, 0]
    fk = get_fk_method("arc").solve(total, None, ROBOT, section1=section1, base=offset,
                                    base_tangent=bt, normal0=n0)
    np.testing.assert_allclose(fk.tip, offset + tip @ rot.T, atol=1e-10)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ik = get_ik_method("pcc-nr").solve(offset, bt, offset + tip @ rot.T, tangent @ rot.T,
                                           ROBOT, normal0=n0, use_tangent=True)
    np.testing.assert_allclose(pcc_fk(q_from_lengths(ik.total, ik.section1), ROBOT)[0], tip,
                               atol=1e-8)
    with pytest.raises(InputError, match="section-1"):
        get_fk_method("arc").solve(total, None, ROBOT)
