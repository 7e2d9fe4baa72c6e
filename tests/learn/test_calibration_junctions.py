"""Calibration with several tracked junctions (an arm of N sections): the thesis rule per
junction, the least-squares variant over every level, both run-time models, the file.

The independent oracle is a chain of constant-curvature arcs (tests/support/arcs.py): junctions
and levels are points of the arcs, not of the quintic being calibrated; tendon lengths are the
closed form of a constant-curvature section. Weights are checked against ``math.comb``, points
against de Casteljau.
"""

import json
import math

import numpy as np
import pytest
from support.arcs import arc_chain, de_casteljau

from phshape.curves import get_family
from phshape.errors import InputError, ModelFileError
from phshape.learn import calibration as cal
from phshape.learn import correction
from phshape.learn.correction import (
    STATUS_ILL_POSED,
    STATUS_MISSING,
    STATUS_OK,
    STATUS_SHARED,
    STATUS_SMALL_WEIGHT,
    closest_parameters,
    junctions_correction,
    plan_junctions,
    sq_distance,
)


def weight(c, h):
    return math.comb(5, c) * (1 - h) ** (5 - c) * h**c


# -- the rule --------------------------------------------------------------------------------


def test_plan_gives_each_junction_the_point_of_its_larger_weight():
    h = np.array([[0.37, 0.70],    # one on each side of 0.5: both fitted
                  [0.30, 0.45],    # both claim P2: the larger weight on P2 (h = 0.45) keeps it
                  [0.02, 0.98],    # both weights below 0.05
                  [np.nan, 0.70],  # first junction not tracked
                  [0.40, 0.60]])
    plan = plan_junctions(h)
    assert plan.point.tolist() == [[2, 3], [2, 2], [2, 3], [2, 3], [2, 3]]
    assert weight(2, 0.45) > weight(2, 0.30)
    assert plan.status.tolist() == [[STATUS_OK, STATUS_OK], [STATUS_SHARED, STATUS_OK],
                                    [STATUS_SMALL_WEIGHT, STATUS_SMALL_WEIGHT],
                                    [STATUS_MISSING, STATUS_OK], [STATUS_OK, STATUS_OK]]
    assert plan.active.tolist() == [[0, 1], [1, -1], [-1, -1], [-1, 1], [0, 1]]
    assert plan.frame_status.tolist() == [0, 0, 1, 0, 0]
    np.testing.assert_allclose(plan.weight[0], [weight(2, 0.37), weight(3, 0.70)], rtol=1e-13)


def test_plan_with_three_junctions_fits_two_and_says_why_not_the_third():
    plan = plan_junctions(np.array([[0.25, 0.5, 0.75]]))
    # 0.25 and 0.5 both claim P2; b2(0.5) = 0.3125 > b2(0.25) = 0.264: junction 2 keeps P2
    assert weight(2, 0.5) > weight(2, 0.25)
    assert plan.active.tolist() == [[1, 2]]
    assert plan.status.tolist() == [[STATUS_SHARED, STATUS_OK, STATUS_OK]]


def test_close_pair_across_half_is_refused_by_the_amplification_bound():
    for h1, h2, ill in ((0.47, 0.53, True), (0.45, 0.55, False), (0.37, 0.70, False)):
        m = np.array([[weight(2, h1), weight(3, h1)], [weight(2, h2), weight(3, h2)]])
        amp = np.abs(np.linalg.inv(m)).sum(axis=1).max()
        assert (amp > 1 / correction.MIN_BERNSTEIN_WEIGHT) == ill
        plan = plan_junctions(np.array([[h1, h2]]))
        if ill:
            assert sorted(plan.status[0].tolist()) == [STATUS_OK, STATUS_ILL_POSED]
            assert int(np.sum(plan.moved)) == 1
        else:
            assert plan.status[0].tolist() == [STATUS_OK, STATUS_OK]


@pytest.fixture(scope="module")
def quintic_frames():
    """Min-energy quintic PH control points of arc-chain poses (3 sections)."""
    kappa, phi, lengths = _drives(12, seed=3)
    pts, tan = arc_chain(kappa, phi, lengths)
    tip = pts[:, 2, 1]
    curve = get_family("quintic-ph").from_hermite(
        np.zeros_like(tip), np.tile([0.0, 0.0, 1.0], (len(tip), 1)), tip, tan,
        tangent_scale="chord", selection="min-energy")
    return np.array(curve.control_points), pts


def test_correction_passes_through_every_fitted_junction(quintic_frames):
    cp, pts = quintic_frames
    q = pts[:, :2, 1]  # the two junctions, off the quintic by a few mm
    h = closest_parameters(cp, q)
    q = q.copy()
    h[4, 0] = np.nan
    q[4, 0] = np.nan  # junction 1 not tracked in frame 4
    h[5] = [0.30, 0.45]  # both claim P2 in frame 5
    res = junctions_correction(cp, h, q)
    new = res.control_points
    assert np.array_equal(new[:, [0, 1, 4, 5]], cp[:, [0, 1, 4, 5]])
    for i in range(len(cp)):
        for j in range(2):
            on = de_casteljau(new[i], h[i, j]) if np.isfinite(h[i, j]) else None
            if res.plan.status[i, j] == STATUS_OK:
                assert np.linalg.norm(on - q[i, j]) < 1e-9, (i, j)
            elif on is not None:
                assert np.linalg.norm(on - q[i, j]) > 1e-3, (i, j)
        for col, c in enumerate((2, 3)):
            if not res.plan.moved[i, col]:
                assert np.array_equal(new[i, c], cp[i, c])
    assert res.plan.moved[4].tolist() == [False, True]
    assert res.plan.status[5].tolist() == [STATUS_SHARED, STATUS_OK]
    assert np.all(res.status == STATUS_OK)


def test_one_junction_column_is_the_thesis_rule_exactly(quintic_frames):
    cp, pts = quintic_frames
    q = pts[:, 0, 1]
    h = closest_parameters(cp, q[:, None])[:, 0]
    h[2] = 0.01  # too close to the base
    one, moved, status = correction.junction_correction(cp, h, q, return_status=True)
    res = junctions_correction(cp, h[:, None], q[:, None])
    assert np.array_equal(res.control_points, one, equal_nan=True)
    assert np.array_equal(res.moved_index, moved) and np.array_equal(res.status, status)


# -- learned, on an arm of three constant-curvature sections ----------------------------------

LENGTHS = (100.0, 90.0, 80.0)
RADII = (9.0, 8.0, 7.0)
ANGLES = np.deg2rad([[0, 90, 180, 270], [30, 120, 210, 300], [60, 150, 240, 330]])
LEVELS = ["mid1", "junction1", "mid2", "junction2", "mid3"]
JUNCTIONS = [(1, "junction1"), (2, "junction2")]
LENGTH_COLUMNS = [f"L{k}_{a}" for k in (1, 2) for a in (1, 2, 3, 4)]
CONFIG = cal.config_summary("TDCR-3x4", LENGTHS, LEVELS, junction_level="junction1",
                            junction_levels=JUNCTIONS, section1_lengths=True,
                            length_inputs=LENGTH_COLUMNS)


def _drives(n, seed):
    rng = np.random.default_rng(seed)
    return rng.uniform(0.0, 1 / 180, (n, 3)), rng.uniform(-np.pi, np.pi, (n, 3)), LENGTHS


def arm_frames(n, seed):
    """Quintic PH control points of the tip pose, levels from the arcs, tendon lengths."""
    kappa, phi, lengths = _drives(n, seed)
    pts, tan = arc_chain(kappa, phi, lengths)
    tip = pts[:, 2, 1]
    curve = get_family("quintic-ph").from_hermite(
        np.zeros((n, 3)), np.tile([0.0, 0.0, 1.0], (n, 1)), tip, tan,
        tangent_scale="chord", selection="min-energy")
    levels = np.stack([pts[:, 0, 0], pts[:, 0, 1], pts[:, 1, 0], pts[:, 1, 1], pts[:, 2, 0]], 1)
    # tendon a of section k runs through sections 1..k; in a constant-curvature section j its
    # length is L_j (1 - kappa_j r_j cos(psi - phi_j))
    tendons = [sum(lengths[j] * (1 - kappa[:, j] * RADII[j] * np.cos(ANGLES[k, a] - phi[:, j]))
                   for j in range(k + 1)) for k in (0, 1) for a in range(4)]
    return np.array(curve.control_points), tip, tan, levels, np.stack(tendons, axis=1)


@pytest.fixture(scope="module")
def trained3():
    cp, tip, tan, levels, tendons = arm_frames(150, seed=1)
    result = cal.fit_calibration(
        cal.CalibrationData(cp, tip, tan, levels[:, [1, 3]], level_points=levels,
                            section1_lengths=tendons), CONFIG,
        options=cal.CalibrationOptions(hidden=(6,), max_epochs=30, ls_iterations=6),
        training_takes=[{"name": "tdcr.csv", "sha256": "cd" * 32}])
    return result


def _mean_distance(cp, levels):
    h = closest_parameters(cp, levels)
    return np.sqrt(sq_distance(cp, h, levels)).mean(axis=0)


def test_both_run_time_models_beat_the_ph_shape_on_held_out_frames(trained3):
    calib = trained3.calibration
    info = calib.info["junctions"]
    assert info["junction1"]["moved_p2"] == 150 and info["junction2"]["moved_p3"] == 150
    cp, tip, tan, levels, tendons = arm_frames(120, seed=2)  # not used for training
    before = _mean_distance(cp, levels)
    runtime = calib.apply(cp, tip, tan, tendons)
    after = _mean_distance(runtime, levels)
    for j in (1, 3):  # each tracked junction
        assert after[j] < 0.2 * before[j], (LEVELS[j], before[j], after[j])
    assert after.mean() < 0.5 * before.mean()
    ls = _mean_distance(calib.apply(cp, tip, tan, tendons, mode="least-squares"), levels)
    assert ls.mean() < 0.5 * before.mean()
    assert np.array_equal(runtime[:, [0, 1, 4, 5]], cp[:, [0, 1, 4, 5]])


def test_thesis_networks_take_every_junction_parameter(trained3):
    calib = trained3.calibration
    assert calib.nn1.n_inputs == 5 and calib.runtime.n_outputs == 8
    assert calib.runtime.n_inputs == 6 + len(LENGTH_COLUMNS)
    cp, _, _, levels, _ = arm_frames(6, seed=4)
    h = closest_parameters(cp, levels[:, [1, 3]])
    h[2, 1] = np.nan
    out = calib.apply(cp, mode="thesis", h=h)
    assert np.all(np.isnan(out[2, 2:4]))
    assert np.all(np.isfinite(np.delete(out, 2, axis=0)))
    with pytest.raises(InputError, match=r"`h` must have shape \(n_frames, 2\)"):
        calib.apply(cp, mode="thesis", h=h[:, 0])


def test_file_records_the_junctions_and_refuses_other_ones(trained3, tmp_path):
    calib = trained3.calibration
    d = json.loads(json.dumps(calib.to_dict()))
    assert d["config"]["junction_levels"] == [[1, "junction1"], [2, "junction2"]]
    assert d["config"]["length_inputs"] == LENGTH_COLUMNS
    again = cal.Calibration.from_dict(d)
    assert again.junctions == tuple(JUNCTIONS)
    cp, tip, tan, _, tendons = arm_frames(5, seed=5)
    assert np.array_equal(again.apply(cp, tip, tan, tendons), calib.apply(cp, tip, tan, tendons))
    only_one = cal.config_summary("TDCR-3x4", LENGTHS, LEVELS, junction_level="junction1",
                                  junction_levels=[(1, "junction1")], section1_lengths=True,
                                  length_inputs=LENGTH_COLUMNS)
    with pytest.raises(ModelFileError, match=r"junctions: calibration \['junction1 \(section 1\)', "
                       r"'junction2 \(section 2\)'\], run \['junction1 \(section 1\)'\]"):
        calib.check_compatible(only_one)
    other_lengths = dict(CONFIG, length_inputs=LENGTH_COLUMNS[:4])
    with pytest.raises(ModelFileError, match="length_inputs"):
        calib.check_compatible(other_lengths)
    calib.check_compatible(dict(CONFIG))


@pytest.mark.parametrize("junctions, message", [
    ([[2, "junction2"], [1, "junction1"]], "distinct and sorted"),
    ([[1, "junction1"], [2, "elbow"]], "'elbow' is not one of the levels"),
    ([[1, "junction2"], [2, "junction1"]], "junction_level: expected 'junction2'"),
    ([[0, "junction1"]], "pairs"),
])
def test_bad_junction_list_in_a_file_is_rejected(trained3, junctions, message):
    d = json.loads(json.dumps(trained3.calibration.to_dict()))
    d["config"]["junction_levels"] = junctions
    with pytest.raises(ModelFileError, match=message):
        cal.Calibration.from_dict(d, where="cal.json")


def test_the_two_section_default_is_not_written():
    """A CBHA calibration's config (one junction, section 1) is stored as before."""
    plain = cal.config_summary("CBHA", [140.0, 120.0], ["mid1", "junction", "mid2"])
    explicit = cal.config_summary("CBHA", [140.0, 120.0], ["mid1", "junction", "mid2"],
                                  junction_levels=[(1, "junction")])
    assert plain == explicit and "junction_levels" not in plain
    assert cal.junctions_of(plain) == ((1, "junction"),)
