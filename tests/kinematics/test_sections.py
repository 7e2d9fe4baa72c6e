"""N-section arms (3 or 4 actuators per section): geometry, PH-IKM, arc FKM and PCC-NR with bounds.

Oracles (tests/support/arm_oracles.py): the PCC arm integrated as an ODE in a no-twist frame
with solve_ivp (not eq. 1, not the closed-form transform), and the PH backbone's actuator paths
as Richardson-extrapolated dense polylines on an RMF integrated by solve_ivp.
"""

from __future__ import annotations

import warnings
from types import SimpleNamespace

import numpy as np
import pytest
from scipy.optimize import LinearConstraint, minimize
from support.arm_oracles import pcc_oracle, ph_polyline_oracle
from support.poses import cbha_poses

from phshape.curves import get_family
from phshape.errors import ConfigError, ConvergenceWarning, InputError
from phshape.kinematics import (
    ArmGeometry,
    RobotGeometry,
    arc_fk_sections,
    arc_length_matrix,
    arcs_from_lengths,
    as_arm,
    get_fk_method,
    get_ik_method,
    lengths_from_arcs,
    pcc_fk,
    pcc_fk_sections,
    pcc_ik_sections,
    ph_ik,
    ph_ik_sections,
    q_from_lengths,
    straight_arcs,
)

ANG4 = [np.deg2rad(np.array([0.0, 90.0, 180.0, 270.0]) + 30.0 * k) for k in range(3)]
BOUNDS = ((95.0, 105.0), (180.0, 200.0), (255.0, 285.0))


def tdcr(radii=((9.0, 9.0), (8.0, 8.0), (7.0, 7.0)), angles=ANG4, bounds=None):
    return ArmGeometry((100.0, 90.0, 80.0), radii, tuple(map(tuple, angles)),
                       length_bounds=bounds, actuator="tendon")


def random_arcs(arm, n, seed, bend=0.4, stretch=2.0):
    rng = np.random.default_rng(seed)
    x = np.tile(straight_arcs(arm), (n, 1))
    x[:, 0::3] += rng.uniform(-stretch, stretch, (n, arm.n_sections))
    x[:, 1::3] += rng.uniform(-bend, bend, (n, arm.n_sections))
    x[:, 2::3] += rng.uniform(-bend, bend, (n, arm.n_sections))
    return x


# --------------------------------------------------------------------------------------------
# geometry
# --------------------------------------------------------------------------------------------


def test_arm_geometry_from_config_forms_and_columns():
    cfg = {"section_lengths_mm": [100.0, 90.0, 80.0],
           "tube_radius_mm": [[9.0, 9.0], [8.0, 8.0], [7.0, 7.0]],
           "tube_angles_deg": [[0, 90, 180, 270], [30, 120, 210, 300], [60, 150, 240, 330]],
           "actuator_length_bounds_mm": [[95, 105], [180, 200], [255, 285]],
           "actuator": "tendon"}
    arm = as_arm(cfg)
    assert arm.columns == tuple(f"L{k}_{a}" for k in (1, 2, 3) for a in (1, 2, 3, 4))
    assert arm.n_actuators == (4, 4, 4) and not arm.is_cbha_layout and arm.cbha() is None
    np.testing.assert_allclose(arm.end_fractions, [100 / 270, 190 / 270, 1.0])
    np.testing.assert_allclose(arm.column_angles[4:8], np.deg2rad([30, 120, 210, 300]))
    assert arm.length_bounds == ((95.0, 105.0), (180.0, 200.0), (255.0, 285.0))
    assert arm.describe() == "3 sections x 4 actuators"
    # the spec's RobotConfig fields win over the CBHA-form ones
    obj = SimpleNamespace(section_lengths_mm=(100.0, 90.0, 80.0), tube_radius_mm=(9.0, 7.0),
                          tube_angles_deg=(0.0, 90.0, 180.0, 270.0),
                          section_radii_mm=((9.0, 9.0), (8.0, 8.0), (7.0, 7.0)),
                          section_angles_deg=((0, 90, 180, 270), (30, 120, 210, 300),
                                              (60, 150, 240, 330)),
                          actuator_length_bounds_mm=None, actuator="tendon")
    assert as_arm(obj).section_radii == arm.section_radii
    assert as_arm(obj).section_angles == arm.section_angles


def test_cbha_config_is_the_robot_geometry_exactly():
    cfg = SimpleNamespace(section_lengths_mm=(140.0, 120.0), tube_radius_mm=(28.0, 18.0),
                          tube_angles_deg=(90.0, 210.0, 330.0))
    arm = as_arm(cfg)
    assert arm.is_cbha_layout
    np.testing.assert_allclose(arm.section_radii, [[28.0, 28 - 10 * 140 / 260],
                                                   [28 - 10 * 140 / 260, 18.0]])
    assert arm.cbha() == RobotGeometry.from_config(cfg)
    np.testing.assert_allclose(arm.arc_radii, RobotGeometry().section_radii)
    # a CBHA layout with a per-section taper that is not one line is not a RobotGeometry
    assert as_arm({**vars(cfg), "tube_radius_mm": [[28, 24], [20, 18]]}).cbha() is None


@pytest.mark.parametrize("bad, match", [
    ({"tube_angles_deg": [0, 90]}, "distinct angles"),
    ({"tube_angles_deg": [0, 0, 360, 0]}, "distinct angles"),
    ({"tube_radius_mm": [[9, 9], [8, 8]]}, "section_radii"),
    ({"actuator_length_bounds_mm": [[105, 95], [1, 2], [3, 4]]}, "min < max"),
    ({"actuator": "cable"}, "actuator"),
    ({"section_lengths_mm": [100.0, -1.0, 80.0]}, "section_lengths"),
])
def test_arm_geometry_rejects_bad_layouts(bad, match):
    cfg = {"section_lengths_mm": [100.0, 90.0, 80.0], "tube_radius_mm": [9.0, 7.0],
           "tube_angles_deg": [0, 90, 180, 270], **bad}
    with pytest.raises(ConfigError, match=match):
        as_arm(cfg)


# --------------------------------------------------------------------------------------------
# PCC forward and the arc FKM, against the ODE oracle
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("angles", [ANG4, [np.deg2rad([90.0, 210.0, 330.0]) + 0.2 * k
                                           for k in range(4)]])
def test_pcc_chain_matches_the_ode_integration_of_the_piecewise_arc_backbone(angles):
    n_sec = len(angles)
    radii = tuple((9.0 - k, 9.0 - k) for k in range(n_sec))  # constant per section, jumps
    arm = ArmGeometry((100.0, 90.0, 80.0, 70.0)[:n_sec], radii, tuple(map(tuple, angles)))
    x = random_arcs(arm, 4, seed=n_sec, bend=0.9, stretch=5.0)
    tip, rot, ends = pcc_fk_sections(x, arm)
    lengths = lengths_from_arcs(x, arm)
    for i in range(x.shape[0]):
        o_tip, o_frame, o_len = pcc_oracle(x[i].reshape(n_sec, 3), radii, angles)
        np.testing.assert_allclose(tip[i], o_tip, atol=1e-8)
        np.testing.assert_allclose(rot[i], o_frame, atol=1e-10)
        np.testing.assert_allclose(lengths[i], o_len, atol=1e-8)
    np.testing.assert_allclose(ends[:, -1], tip)


def test_tapered_paths_differ_from_eq1_only_by_the_taper_slope_term():
    radii = ((9.0, 8.0), (8.0, 7.5), (7.0, 5.0))
    arm = tdcr(radii)
    x = random_arcs(arm, 3, seed=5, bend=0.8)
    lengths = lengths_from_arcs(x, arm)  # eq. 1 with each section's mean radius
    for i in range(3):
        _, _, o_len = pcc_oracle(x[i].reshape(3, 3), radii, ANG4)
        # the exact path adds sqrt(1 + rho'^2/(1 - kappa rho cos)^2) - 1 per section: positive
        # and below sum_j (dR_j)^2 / (2 ell_j (1 - kappa_j R_max)^2)
        kappa = np.hypot(x[i, 1::3], x[i, 2::3]) / x[i, 0::3]
        dr = np.array([r[1] - r[0] for r in radii])
        bound = np.cumsum(dr**2 / (2 * x[i, 0::3] * (1 - kappa * 9.0) ** 2))
        diff = (o_len - lengths[i]).reshape(3, 4)
        assert np.all(diff > -1e-9)
        assert np.all(diff <= bound[:, None] * 1.0001 + 1e-9)


def test_arc_fkm_inverts_the_lengths_and_reports_the_least_squares_residual():
    arm = tdcr()
    x = random_arcs(arm, 20, seed=1, bend=0.7)
    lengths = lengths_from_arcs(x, arm)
    got, residual = arcs_from_lengths(lengths, arm)
    np.testing.assert_allclose(got, x, atol=1e-10)
    np.testing.assert_allclose(residual, 0.0, atol=1e-10)
    # noise: with 4 actuators one combination per section is not a pose; it is the residual
    rng = np.random.default_rng(2)
    noisy = lengths + rng.normal(0.0, 0.2, lengths.shape)
    fk = arc_fk_sections(noisy, arm)
    a = arc_length_matrix(arm)
    for k in range(3):  # section by section: the per-section least-squares residual
        rows = arm.column_section == k
        local = noisy[:, rows] - fk.arcs[:, : 3 * k] @ a[rows, : 3 * k].T
        m = a[rows, 3 * k: 3 * k + 3]
        ref = [np.linalg.lstsq(m, v, rcond=None) for v in local]
        np.testing.assert_allclose(fk.arcs[:, 3 * k: 3 * k + 3], [r[0] for r in ref], atol=1e-9)
        np.testing.assert_allclose(fk.residual[:, k], [np.sqrt(r[1][0]) for r in ref], atol=1e-9)
    assert np.all(fk.residual > 0) and np.all(fk.residual_mm < 1.5)
    bad = noisy.copy()
    bad[3, 5] = np.nan
    out = arc_fk_sections(bad, arm)
    assert out.status[3] == "invalid-input" and np.isnan(out.tip[3]).all()
    assert np.all(out.status[np.arange(20) != 3] == "ok")


def test_arc_fkm_of_ode_lengths_recovers_the_ode_tip():
    radii = ((9.0, 9.0), (8.0, 8.0), (7.0, 7.0))
    arm = tdcr(radii)
    x = random_arcs(arm, 3, seed=8, bend=0.8)
    for i in range(3):
        o_tip, _, o_len = pcc_oracle(x[i].reshape(3, 3), radii, ANG4)
        fk = arc_fk_sections(o_len[None], arm)
        np.testing.assert_allclose(fk.tip[0], o_tip, atol=1e-7)


def test_cbha_layout_arc_fkm_equals_the_two_section_pcc():
    robot = RobotGeometry()
    rng = np.random.default_rng(4)
    lengths = rng.normal(0, 6, (30, 6)) + [140, 140, 140, 260, 260, 260]  # l1..l3, L1..L3
    fk = arc_fk_sections(lengths, as_arm(robot))
    tip, rot, junction = pcc_fk(q_from_lengths(lengths[:, 3:], lengths[:, :3]), robot)
    np.testing.assert_allclose(fk.tip, tip, atol=1e-10)
    np.testing.assert_allclose(fk.rotation, rot, atol=1e-12)
    np.testing.assert_allclose(fk.ends[:, 0], junction, atol=1e-10)


# --------------------------------------------------------------------------------------------
# PH-IKM for N sections, against the polyline oracle
# --------------------------------------------------------------------------------------------


def test_ph_ikm_lengths_match_dense_polylines_on_an_integrated_rmf():
    radii = ((9.0, 8.5), (8.0, 7.2), (7.0, 6.0))  # tapers with jumps between sections
    arm = tdcr(radii)
    base, bt = np.zeros((3, 3)), np.tile([0.0, 0.0, 1.0], (3, 1))
    tip = np.array([[60.0, 30.0, 220.0], [120.0, -60.0, 120.0], [-20.0, 90.0, 180.0]])
    tt = np.array([[0.5, 0.3, 0.6], [0.8, -0.5, -0.3], [-0.2, 0.9, 0.1]])
    res = ph_ik_sections(base, bt, tip, tt, arm)
    assert np.all(res.status == "ok") and np.all(res.section_source == "nominal")
    curve = res.curve
    for i in range(3):
        oracle = ph_polyline_oracle(curve.take(np.array([i])), radii, ANG4, arm.end_fractions)
        np.testing.assert_allclose(res.lengths[i], oracle, atol=1e-8)
    # tracked section ends (section_h) move the integration limits and the section tapers
    sh = np.array([[0.30, 0.71], [0.42, np.nan], [np.nan, np.nan]])
    tr = ph_ik_sections(base, bt, tip, tt, arm, section_h=sh)
    assert tr.section_source.tolist() == [["tracked", "tracked"], ["tracked", "nominal"],
                                          ["nominal", "nominal"]]
    np.testing.assert_allclose(tr.lengths[2], res.lengths[2], atol=1e-12)
    for i in range(2):
        oracle = ph_polyline_oracle(curve.take(np.array([i])), radii, ANG4,
                                    ends_h=list(tr.section_h[i, :2]))
        np.testing.assert_allclose(tr.lengths[i], oracle, atol=1e-8)


def test_ph_ikm_junction_points_give_the_section_ends():
    arm = tdcr()
    base, bt, tip, tt = cbha_poses(6, seed=3)
    curve = get_family("quintic-ph").from_hermite(base, bt, tip, tt, selection="min-energy",
                                                  tangent_scale="chord")
    h = np.array([[0.2, 0.6], [0.35, 0.7], [0.4, 0.8], [0.3, 0.5], [0.25, 0.9], [0.5, 0.6]])
    pts = np.stack([curve.evaluate(h[:, j])[np.arange(6), np.arange(6)] for j in range(2)], 1)
    pts[5, 1] = np.nan
    res = ph_ik_sections(base, bt, tip, tt, arm, junctions=pts)
    np.testing.assert_allclose(res.section_h[:5, :2], h[:5], atol=1e-8)
    assert res.section_source[5].tolist() == ["tracked", "nominal"]
    ref = ph_ik_sections(base, bt, tip, tt, arm, section_h=res.section_h[:, :2])
    np.testing.assert_allclose(res.lengths, ref.lengths, atol=1e-12)


def test_cbha_layout_ph_ikm_equals_the_two_section_ph_ikm():
    robot = RobotGeometry()
    base, bt, tip, tt = cbha_poses(40, seed=7)
    old = ph_ik(base, bt, tip, tt, robot)
    new = ph_ik_sections(base, bt, tip, tt, as_arm(robot), n_nodes=32)
    np.testing.assert_allclose(new.lengths[:, 3:], old.total, atol=1e-9)
    np.testing.assert_allclose(new.lengths[:, :3], old.section1, atol=1e-9)
    np.testing.assert_allclose(new.section_h[:, 0], old.junction_h, atol=1e-12)


# --------------------------------------------------------------------------------------------
# PCC-NR for N sections, with and without bounds
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("angles", [ANG4, [np.deg2rad([90.0, 210.0, 330.0])] * 3])
def test_pcc_nr_round_trip_reaches_the_tip_nearest_the_straight_pose(angles):
    arm = tdcr(angles=angles)
    x = random_arcs(arm, 25, seed=11, bend=0.5)
    tip = pcc_fk_sections(x, arm)[0]
    res = pcc_ik_sections(tip, arm=arm)
    assert np.all(res.status == "ok")
    assert np.max(res.position_error) < 1e-8
    fk = arc_fk_sections(res.lengths, arm)  # the returned table drives the arm to the tip
    np.testing.assert_allclose(fk.tip, tip, atol=1e-8)
    np.testing.assert_allclose(fk.residual, 0.0, atol=1e-9)
    straight = lengths_from_arcs(straight_arcs(arm), arm)
    gen = np.linalg.norm(lengths_from_arcs(x, arm) - straight, axis=1)
    got = np.linalg.norm(res.lengths - straight, axis=1)
    assert np.all(got <= gen + 1e-9)


def test_pcc_nr_with_the_tip_direction():
    arm = tdcr()
    x = random_arcs(arm, 10, seed=12, bend=0.5)
    tip, rot, _ = pcc_fk_sections(x, arm)
    res = pcc_ik_sections(tip, rot[:, :, 2], arm=arm)
    assert np.all(res.status == "ok")
    _, rot2, _ = pcc_fk_sections(res.arcs, arm)
    np.testing.assert_allclose(rot2[:, :, 2], rot[:, :, 2], atol=1e-9)
    np.testing.assert_allclose(res.tip, tip, atol=1e-9)


def _feasible_closest(arm, target):
    """Independent check: trust-constr on the tip distance from several starts, bounds linear."""
    a = arc_length_matrix(arm)
    lo = np.repeat([b[0] for b in arm.length_bounds], arm.n_actuators)
    hi = np.repeat([b[1] for b in arm.length_bounds], arm.n_actuators)
    best = np.inf
    rng = np.random.default_rng(0)
    for _ in range(4):
        x0 = straight_arcs(arm) + np.concatenate([[0, *rng.uniform(-0.1, 0.1, 2)]] * 3)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # trust-constr's quasi-Newton notes
            r = minimize(lambda x: np.sum((pcc_fk_sections(x, arm)[0][0] - target) ** 2), x0,
                         method="trust-constr", constraints=[LinearConstraint(a, lo, hi)],
                         options={"gtol": 1e-12, "xtol": 1e-12, "maxiter": 3000})
        if np.all(a @ r.x >= lo - 1e-6) and np.all(a @ r.x <= hi + 1e-6):
            best = min(best, np.sqrt(r.fun))
    return best


def _bounded_case():
    """Three targets: reachable within the bounds, only outside them (strong bend), too long."""
    arm = tdcr(bounds=BOUNDS)
    x = random_arcs(arm, 3, seed=21, bend=0.15, stretch=1.0)
    x[1, 1::3], x[1, 2::3] = 1.4, 0.3
    x[2, 0::3] = [110.0, 100.0, 90.0]
    return arm, pcc_fk_sections(x, arm)[0]


def test_pcc_nr_respects_the_length_bounds_and_flags_unreachable_poses():
    arm, tip = _bounded_case()
    lo = np.repeat([b[0] for b in BOUNDS], 4)
    hi = np.repeat([b[1] for b in BOUNDS], 4)
    unbounded = pcc_ik_sections(tip, arm=tdcr())
    need = np.any((unbounded.lengths < lo) | (unbounded.lengths > hi), axis=1)
    assert need.tolist() == [False, True, True]  # the test needs the bounds on frames 1, 2
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res = pcc_ik_sections(tip, arm=arm)
    assert any(issubclass(w.category, ConvergenceWarning) for w in caught)
    assert res.status.tolist() == ["ok", "bounded", "bounded"]
    assert np.all(res.lengths >= lo) and np.all(res.lengths <= hi)
    np.testing.assert_allclose(res.lengths[0], unbounded.lengths[0], atol=1e-9)
    assert res.position_error[0] < 1e-8
    assert res.at_bound.tolist() == [False, True, True]
    assert np.all(res.position_error[1:] > 1.0)
    assert not np.any(res.converged[1:])
    np.testing.assert_allclose(res.tip, pcc_fk_sections(res.arcs, arm)[0], atol=1e-12)


@pytest.mark.slow
def test_pcc_nr_bounded_poses_are_the_closest_feasible_ones():
    arm, tip = _bounded_case()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        res = pcc_ik_sections(tip, arm=arm)
    for i in (1, 2):
        # no independent constrained search (trust-constr, several starts) does better
        assert res.position_error[i] <= _feasible_closest(arm, tip[i]) + 1e-5


def test_pcc_nr_finds_an_in_bounds_solution_when_the_nearest_one_is_outside():
    # 3 sections of 3 actuators: position-only IK is redundant (9 unknowns, 3 equations), so a
    # target whose straight-nearest solution leaves the bounds can often be reached inside them
    arm = tdcr(angles=[np.deg2rad([90.0, 210.0, 330.0])] * 3,
               bounds=((96.0, 104.0), (184.0, 196.0), (262.0, 278.0)))
    free = tdcr(angles=arm.section_angles)
    lo = np.repeat([b[0] for b in arm.length_bounds], 3)
    hi = np.repeat([b[1] for b in arm.length_bounds], 3)
    # a pose with every length inside the bounds (found by a search over random poses)
    x = np.array([[101.2595, 0.2314, -0.2277, 90.4981, 0.4697, -0.0558, 77.2005, -0.3105, 0.2654]])
    assert np.all((lengths_from_arcs(x, arm) >= lo) & (lengths_from_arcs(x, arm) <= hi))
    tip = pcc_fk_sections(x, arm)[0]
    nearest = pcc_ik_sections(tip, arm=free)
    assert np.any((nearest.lengths < lo) | (nearest.lengths > hi))
    res = pcc_ik_sections(tip, arm=arm)
    assert res.status.tolist() == ["ok"] and res.at_bound.tolist() == [True]
    assert res.position_error[0] < 1e-6
    assert np.all(res.lengths >= lo) and np.all(res.lengths <= hi)


# --------------------------------------------------------------------------------------------
# the registry
# --------------------------------------------------------------------------------------------


def test_registry_dispatches_n_section_robots_and_cbha_only_methods_refuse():
    arm = tdcr(bounds=BOUNDS)
    x = random_arcs(arm, 5, seed=30, bend=0.2, stretch=1.0)
    tip, rot, _ = pcc_fk_sections(x, arm)
    base, bt = np.zeros((5, 3)), np.tile([0.0, 0.0, 1.0], (5, 1))
    for name in ("ph", "pcc-nr"):
        sol = get_ik_method(name).solve(base, bt, tip, rot[:, :, 2], arm)
        assert sol.total is None and sol.columns == arm.columns
        assert sol.lengths.shape == (5, 12) and np.all(sol.status == "ok")
    direct = ph_ik_sections(base, bt, tip, rot[:, :, 2], arm)
    np.testing.assert_array_equal(get_ik_method("ph").solve(base, bt, tip, rot[:, :, 2],
                                                           arm).lengths, direct.lengths)
    fk = get_fk_method("arc").solve(None, None, arm, lengths=lengths_from_arcs(x, arm))
    np.testing.assert_allclose(fk.tip, tip, atol=1e-10)
    for kind, name in (("fk", "ph"), ("fk", "ph6"), ("fk", "rod"), ("fk", "hybrid"),
                       ("ik", "rod"), ("ik", "hybrid")):
        meth = get_fk_method(name) if kind == "fk" else get_ik_method(name)
        args = ((None, None, arm) if kind == "fk" else (base, bt, tip, rot[:, :, 2], arm))
        with pytest.raises(InputError, match=f"the {name} {kind.upper()} models the CBHA layout "
                                             "only.*3 sections x 4 actuators"):
            meth.solve(*args)
    # the CBHA layout still goes to the two-section code
    robot = RobotGeometry()
    b, t, tp, tt = cbha_poses(4, seed=2)
    sol = get_ik_method("ph").solve(b, t, tp, tt, robot)
    np.testing.assert_array_equal(sol.total, ph_ik(b, t, tp, tt, robot).total)
