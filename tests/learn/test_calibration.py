"""phshape.learn calibration modules: thesis eqs. 3.114-3.118 (correction), the least-squares
variant, the features and the calibration dict / file."""

import json
import math

import numpy as np
import pytest

from phshape.curves import CalibratedQuinticCurve, QuinticPHCurve, get_family
from phshape.errors import InputError, ModelFileError
from phshape.geometry.bezier import bernstein, bezier_evaluate
from phshape.io.models import read_json, write_json_atomic
from phshape.learn import calibration as cal
from phshape.learn import correction, features, least_squares
from phshape.learn.correction import closest_parameters, sq_distance

# -- slow, obviously correct oracles ---------------------------------------------------------


def de_casteljau(points, h):
    """Point(s) of one Bezier curve (K + 1, 3) at h (scalar or (s,)), by repeated interpolation."""
    h = np.asarray(h, dtype=float)[..., None]
    pts = [np.asarray(p, dtype=float) for p in points]
    while len(pts) > 1:
        pts = [(1.0 - h) * a + h * b for a, b in zip(pts[:-1], pts[1:], strict=True)]
    return pts[0]


def oracle_closest_h(points, q, n=2001):
    """Closest parameter by dense sampling plus golden-section refinement (one curve, one point)."""
    step = np.linspace(0.0, 1.0, n)
    xs = de_casteljau(points, step)
    i = int(np.argmin(np.linalg.norm(xs - q, axis=1)))
    lo, hi = step[max(i - 1, 0)], step[min(i + 1, len(step) - 1)]
    g = (math.sqrt(5) - 1) / 2
    f = lambda t: np.linalg.norm(de_casteljau(points, t) - q)  # noqa: E731
    for _ in range(80):
        a, b = hi - g * (hi - lo), lo + g * (hi - lo)
        if f(a) < f(b):
            hi = b
        else:
            lo = a
    return 0.5 * (lo + hi)


# -- data ------------------------------------------------------------------------------------


def synthetic_arm(n, seed):
    """Smooth family of quintic control points driven by a 2-D bending input.

    Returns control points (n, 6, 3), tip (n, 3), unit tip tangent (n, 3) and the drive (n, 2).
    Not PH (the calibration works on any quintic); used where the curve core is not needed.
    """
    rng = np.random.default_rng(seed)
    ab = rng.uniform(-1.0, 1.0, (n, 2))
    a, b = ab[:, 0], ab[:, 1]
    tip = np.c_[60.0 * a, 60.0 * b, 240.0 - 20.0 * (a**2 + b**2)]
    tan = np.c_[a, b, np.full(n, 1.2)]
    tan /= np.linalg.norm(tan, axis=1, keepdims=True)
    cp = np.zeros((n, 6, 3))
    cp[:, 1] = [0.0, 0.0, 50.0]
    cp[:, 2] = np.c_[12.0 * a, 12.0 * b, 100.0 - 3.0 * a * b]
    cp[:, 3] = np.c_[32.0 * a + 4.0 * b, 32.0 * b, np.full(n, 148.0)]
    cp[:, 4] = tip - 50.0 * tan
    cp[:, 5] = tip
    return cp, tip, tan, ab


def true_junction(cp, ab):
    """A 'tracked' junction a few mm off the curve, smooth in the drive."""
    a, b = ab[:, 0], ab[:, 1]
    h = 0.5 + 0.12 * a - 0.05 * b
    miss = np.c_[3.0 * np.sin(2.0 * a), 2.5 * b, 1.5 + a * b]
    return bezier_evaluate(cp, h[:, None])[:, 0] + miss


@pytest.fixture(scope="module")
def quintics():
    """Min-energy quintic PH control points of six CBHA-like poses."""
    base = np.zeros((6, 3))
    base_t = np.tile([0.0, 0.0, 1.0], (6, 1))
    tip = np.array([[60, 10, 230], [-40, 30, 220], [20, -70, 210], [0, 0, 258],
                    [90, 40, 180], [-20, -20, 240]], dtype=float)
    tip_t = np.array([[0.5, 0, 1], [-0.4, 0.2, 1], [0.1, -0.6, 0.8], [0, 0, 1],
                      [1.0, 0.5, 0.3], [-0.1, -0.1, 1]], dtype=float)
    curve = get_family("quintic-ph").from_hermite(base, base_t, tip, tip_t,
                                                  tangent_scale="chord", selection="min-energy")
    return np.array(curve.control_points)


# -- thesis correction -----------------------------------------------------------------------


H_BOTH_SIDES = np.array([0.15, 0.3, 0.45, 0.5, 0.5 + 1e-9, 0.7])


def test_junction_correction_passes_through_p_mid_on_both_sides_of_half(quintics):
    rng = np.random.default_rng(0)
    n = quintics.shape[0]
    h = H_BOTH_SIDES[:n]
    on_curve = np.array([de_casteljau(quintics[i], h[i]) for i in range(n)])
    p_mid = on_curve + rng.normal(0.0, 3.0, (n, 3))  # a few mm off, as in Table 3.5
    corrected, moved, status = correction.junction_correction(quintics, h, p_mid, return_status=True)
    assert corrected.shape == (n, 6, 3)
    assert np.array_equal(moved, np.where(h <= 0.5, 2, 3))
    assert np.all(status == correction.STATUS_OK)
    for i in range(n):
        miss = np.linalg.norm(de_casteljau(corrected[i], h[i]) - p_mid[i])
        assert miss < 1e-9, (i, h[i], miss)
        # before the correction the curve missed by millimetres
        assert np.linalg.norm(on_curve[i] - p_mid[i]) > 0.1
        kept = [k for k in range(6) if k != moved[i]]
        assert np.array_equal(corrected[i, kept], quintics[i, kept])
        assert not np.allclose(corrected[i, moved[i]], quintics[i, moved[i]])


def test_junction_correction_equals_eq_3_118_per_frame(quintics):
    rng = np.random.default_rng(1)
    n = quintics.shape[0]
    h = rng.uniform(0.2, 0.8, n)
    p_mid = rng.normal(0.0, 50.0, (n, 3)) + [0, 0, 120]
    corrected, moved = correction.junction_correction(quintics, h, p_mid)
    for i in range(n):
        c = 2 if h[i] <= 0.5 else 3
        w = [math.comb(5, k) * (1 - h[i]) ** (5 - k) * h[i] ** k for k in range(6)]
        num = p_mid[i] - sum(w[k] * quintics[i, k] for k in range(6) if k != c)
        np.testing.assert_allclose(corrected[i, c], num / w[c], rtol=1e-12, atol=1e-9)
        assert moved[i] == c


def test_junction_correction_guards_vanishing_weight_and_missing_data(quintics):
    cp = quintics[:5]
    # B2(h) = 10 (1 - h)^3 h^2 < 0.05 for h < 0.0826; B3 symmetric
    h = np.array([0.01, 0.99, 0.5, 0.09, np.nan])
    p_mid = bezier_evaluate(cp, np.nan_to_num(h, nan=0.5)[:, None])[:, 0] + 2.0
    p_mid[2] = np.nan
    corrected, moved, status = correction.junction_correction(cp, h, p_mid, return_status=True)
    assert status.tolist() == [correction.STATUS_SMALL_WEIGHT, correction.STATUS_SMALL_WEIGHT,
                               correction.STATUS_MISSING, correction.STATUS_OK, correction.STATUS_MISSING]
    assert np.all(np.isnan(corrected[0, 2])) and np.all(np.isnan(corrected[1, 3]))
    assert np.all(np.isfinite(corrected[3]))
    # frames that are not corrected keep every other control point
    assert np.array_equal(corrected[0, [0, 1, 3, 4, 5]], cp[0, [0, 1, 3, 4, 5]])
    # a looser threshold corrects h = 0.01 (and the result is then huge)
    big, _ = correction.junction_correction(cp[:1], h[:1], p_mid[:1], min_weight=1e-4)
    assert np.linalg.norm(big[0, 2] - cp[0, 2]) > 1000.0
    with pytest.raises(InputError, match=r"`h` must lie in \[0, 1\]"):
        correction.junction_correction(cp[:1], [1.2], p_mid[:1])
    with pytest.raises(InputError, match=r"`control_points` must have shape \(n_frames, 6, 3\)"):
        correction.junction_correction(np.zeros((2, 4, 3)), [0.5, 0.5], np.zeros((2, 3)))


# -- closest point ---------------------------------------------------------------------------


def test_closest_parameters_match_a_dense_sampling_oracle(quintics):
    rng = np.random.default_rng(2)
    n = quintics.shape[0]
    q = bezier_evaluate(quintics, rng.uniform(0, 1, (n, 3))) + rng.normal(0, 5.0, (n, 3, 3))
    q[0, 1] = quintics[0, 0] - [0, 0, 30.0]  # beyond the base: the closest point is h = 0
    q[1, 2] = np.nan
    h = closest_parameters(quintics, q)
    assert np.isnan(h[1, 2])
    assert h[0, 1] == 0.0
    for i in range(n):
        for j in range(3):
            if not np.all(np.isfinite(q[i, j])):
                continue
            d_fast = np.linalg.norm(de_casteljau(quintics[i], h[i, j]) - q[i, j])
            h_ref = oracle_closest_h(quintics[i], q[i, j])
            d_ref = np.linalg.norm(de_casteljau(quintics[i], h_ref) - q[i, j])
            assert d_fast <= d_ref + 1e-9



# -- least-squares correction ----------------------------------------------------------------


def _levels_on_modified_curve(cp, seed):
    """Three levels exactly on a quintic with the same P0, P1, P4, P5 but moved P2, P3."""
    rng = np.random.default_rng(seed)
    n = cp.shape[0]
    target = cp.copy()
    target[:, 2:4] += rng.normal(0.0, 4.0, (n, 2, 3))
    h_true = np.array([0.25, 0.5, 0.75]) + rng.uniform(-0.04, 0.04, (n, 3))
    return target, bezier_evaluate(target, h_true)


def test_least_squares_recovers_a_curve_through_three_levels(quintics):
    target, q = _levels_on_modified_curve(quintics, seed=3)
    lam = 1e-12  # exact data: (almost) no pull toward the original points
    res = least_squares.least_squares_correction(quintics, q, iterations=40,
                                                 regularization=lam)
    assert res.distance.shape == (quintics.shape[0], 3)
    assert np.max(res.distance) < 1e-6
    # the distances are measured independently on the returned curve
    for i in range(quintics.shape[0]):
        for j in range(3):
            h_ref = oracle_closest_h(res.control_points[i], q[i, j])
            assert np.linalg.norm(de_casteljau(res.control_points[i], h_ref) - q[i, j]) < 1e-6
    assert np.array_equal(res.control_points[:, [0, 1, 4, 5]], quintics[:, [0, 1, 4, 5]])
    # before: millimetres; the objective never increases, nor (up to the Tikhonov bound) does
    # the total squared distance
    assert np.all(res.sq_distance[0] > 1e-2)
    assert np.all(np.diff(res.objective, axis=0) <= 0.0)
    bound = lam * np.max(np.sum((target[:, 2:4] - quintics[:, 2:4]) ** 2, axis=(1, 2))) * 4
    assert np.all(np.diff(res.sq_distance, axis=0) <= bound)
    np.testing.assert_allclose(res.control_points, target, atol=1e-4)


def test_least_squares_history_is_monotone_on_many_random_frames():
    cp, *_ = synthetic_arm(60, seed=4)
    rng = np.random.default_rng(5)
    q = bezier_evaluate(cp, np.array([0.3, 0.5, 0.7]) + np.zeros((60, 3)))
    q = q + rng.normal(0.0, 3.0, q.shape)  # noisy: no exact solution
    q[::7, 1] = np.nan
    res = least_squares.least_squares_correction(cp, q, iterations=15, closest_h=closest_parameters)
    assert np.all(np.diff(res.objective, axis=0) <= 0.0)
    assert np.all(res.objective[-1] < 0.9 * res.objective[0])
    assert np.array_equal(res.objective[0], res.sq_distance[0])  # starts at the original curve
    assert np.array_equal(np.isnan(res.distance), np.isnan(q[..., 0]))


def test_least_squares_with_one_level_uses_the_minimum_norm_change(quintics):
    rng = np.random.default_rng(6)
    n = quintics.shape[0]
    h0 = np.full((n, 1), 0.45)
    p = bezier_evaluate(quintics, h0)[:, 0] + rng.normal(0.0, 3.0, (n, 3))
    # h held at 0.45: the problem is linear and its minimum-norm solution is known in closed
    # form, dP2 = b2 v, dP3 = b3 v with v = miss / (b2^2 + b3^2)
    res = least_squares.least_squares_correction(quintics, p[:, None], h_levels=h0, regularization=1e-12,
                                       closest_h=lambda cp, q: h0)
    w = bernstein(0.45, 5)
    miss = p - bezier_evaluate(quintics, h0)[:, 0]
    v = miss / (w[2] ** 2 + w[3] ** 2)
    np.testing.assert_allclose(res.control_points[:, 2], quintics[:, 2] + w[2] * v, atol=1e-6)
    np.testing.assert_allclose(res.control_points[:, 3], quintics[:, 3] + w[3] * v, atol=1e-6)
    # with free h the curve still passes through the level, moving both points by less in
    # total than the one-point thesis move
    free = least_squares.least_squares_correction(quintics, p[:, None], regularization=1e-12,
                                        closest_h=closest_parameters)
    assert np.max(free.distance) < 1e-6
    d_ls = free.control_points[:, 2:4] - quintics[:, 2:4]
    thesis, _ = correction.junction_correction(quintics, free.h[:, 0], p)
    d_thesis = thesis[:, 2:4] - quintics[:, 2:4]
    for i in range(n):
        assert np.linalg.norm(d_ls[i, 0]) > 0.1 and np.linalg.norm(d_ls[i, 1]) > 0.1
        assert np.linalg.norm(d_ls[i]) < 0.9 * np.linalg.norm(d_thesis[i])


def test_least_squares_without_levels_leaves_the_frame_unchanged(quintics):
    q = np.full((quintics.shape[0], 2, 3), np.nan)
    q[1:, 0] = bezier_evaluate(quintics[1:], np.full((quintics.shape[0] - 1, 1), 0.5))[:, 0] + 2
    res = least_squares.least_squares_correction(quintics, q, closest_h=closest_parameters)
    assert res.status[0] == correction.STATUS_MISSING and np.all(res.status[1:] == correction.STATUS_OK)
    assert np.array_equal(res.control_points[0], quintics[0])
    assert res.n_levels.tolist() == [0] + [1] * (quintics.shape[0] - 1)


# -- features --------------------------------------------------------------------------------


def test_feature_builders():
    cp, tip, tan, ab = synthetic_arm(40, seed=7)
    p_mid = true_junction(cp, ab)
    h = closest_parameters(cp, p_mid[:, None])[:, 0]
    p_mid[3] = np.nan
    corrected, moved = correction.junction_correction(cp, h, p_mid)
    feats = features.thesis_features(cp, h, moved, corrected)
    assert set(feats) == {2, 3}
    assert len(feats[2].frames) + len(feats[3].frames) == 39  # frame 3 has no junction
    assert 3 not in feats[2].frames and 3 not in feats[3].frames
    for c in (2, 3):
        fs = feats[c]
        assert fs.inputs.shape == (len(fs.frames), 4) and fs.targets.shape == (len(fs.frames), 3)
        assert np.array_equal(fs.inputs[:, :3], cp[fs.frames, c])
        assert np.array_equal(fs.inputs[:, 3], h[fs.frames])
        assert np.array_equal(fs.targets, corrected[fs.frames, c])
        assert np.all((h[fs.frames] <= 0.5) == (c == 2))
    x = features.runtime_features(tip, 7.0 * tan)
    assert x.shape == (40, 6)
    np.testing.assert_allclose(x[:, 3:], tan, rtol=1e-14)
    assert features.runtime_features(tip, tan, np.ones((40, 3))).shape == (40, 9)
    y = features.junction_targets(cp, h, p_mid)
    assert y.shape == (40, 4) and np.all(np.isnan(y[3]))
    back = bezier_evaluate(cp, y[:, :1])[:, 0] + y[:, 1:]
    np.testing.assert_allclose(np.delete(back, 3, 0), np.delete(p_mid, 3, 0), atol=1e-12)
    off = features.runtime_targets(cp, corrected)
    assert off.shape == (40, 6)
    # the thesis rule moves one point: one half of the offsets is zero
    assert np.all((np.abs(off[:, :3]).sum(1) == 0) | (np.abs(off[:, 3:]).sum(1) == 0))


# -- the calibration bundle ------------------------------------------------------------------

CONFIG = cal.config_summary("CBHA", [140.0, 120.0], ["mid1", "junction", "mid2"])
HASH = "ab" * 32


def _levels(cp, ab):
    a, b = ab[:, 0], ab[:, 1]
    lv = np.empty((cp.shape[0], 3, 3))
    lv[:, 0] = bezier_evaluate(cp, np.full((len(a), 1), 0.27))[:, 0] + np.c_[1.0 * a, 0.5 + 0 * a, b]
    lv[:, 1] = true_junction(cp, ab)
    lv[:, 2] = bezier_evaluate(cp, np.full((len(a), 1), 0.76))[:, 0] + np.c_[2.0 * b, -2.0 * a, 1.0 + 0 * a]
    return lv


@pytest.fixture(scope="module")
def trained():
    cp, tip, tan, ab = synthetic_arm(200, seed=8)
    levels = _levels(cp, ab)
    result = cal.fit_calibration(
        cal.CalibrationData(cp, tip, tan, levels[:, 1], level_points=levels), CONFIG,
        options=cal.CalibrationOptions(method="thesis", hidden=(10,), seed=0, max_epochs=60,
                                       ls_iterations=10),
        training_takes=[{"name": "take1.csv", "sha256": HASH}])
    return result.calibration, result.fits, result


def _junction_distance(cp, p_mid):
    h = closest_parameters(cp, p_mid[:, None])
    return np.sqrt(sq_distance(cp, h, p_mid[:, None]))[:, 0]


def test_trained_calibration_reduces_the_error_on_new_frames(trained):
    calib, fits, corrections = trained
    assert set(fits) == {"nn1", "nn2", "runtime", "runtime_least_squares"}
    assert calib.mse["runtime"]["test"] is not None
    cp, tip, tan, ab = synthetic_arm(100, seed=9)  # frames not used for training
    levels = _levels(cp, ab)
    before = _junction_distance(cp, levels[:, 1])
    runtime = calib.apply(cp, tip, tan)  # default mode: run-time model, no junction needed
    assert np.array_equal(runtime[:, [0, 1, 4, 5]], cp[:, [0, 1, 4, 5]])
    after = _junction_distance(runtime, levels[:, 1])
    assert np.mean(after) < 0.2 * np.mean(before)
    h = closest_parameters(cp, levels[:, 1:2])[:, 0]
    thesis = calib.apply(cp, mode="thesis", h=h)
    assert np.mean(_junction_distance(thesis, levels[:, 1])) < 0.2 * np.mean(before)
    # the least-squares model reduces the mean error over all levels
    ls = calib.apply(cp, tip, tan, mode="least-squares")
    h_all = closest_parameters(cp, levels)
    d_before = np.sqrt(sq_distance(cp, h_all, levels)).mean()
    h_ls = closest_parameters(ls, levels)
    assert np.sqrt(sq_distance(ls, h_ls, levels)).mean() < 0.8 * d_before


def test_calibration_json_round_trip(trained, tmp_path):
    calib = trained[0]
    path = tmp_path / "calibration.json"
    write_json_atomic(path, calib.to_dict())
    again = cal.Calibration.from_dict(read_json(path), where=str(path))
    again.check_compatible(CONFIG)
    assert again.to_dict() == json.loads(path.read_text())
    cp, tip, tan, ab = synthetic_arm(20, seed=10)
    h = np.linspace(0.3, 0.7, 20)
    for mode in ("runtime", "least-squares"):
        assert np.array_equal(again.apply(cp, tip, tan, mode=mode), calib.apply(cp, tip, tan, mode=mode))
    assert np.array_equal(again.apply(cp, mode="thesis", h=h), calib.apply(cp, mode="thesis", h=h))
    assert again.training_takes == ({"name": "take1.csv", "sha256": HASH},)
    assert again.method == "thesis" and again.version == cal.CALIBRATION_VERSION


def test_mismatched_config_is_rejected_with_what_differs(trained, tmp_path):
    calib = trained[0]
    other = cal.config_summary("OtherArm", [140.0, 125.0], ["mid1", "junction"])
    with pytest.raises(ModelFileError) as err:
        calib.check_compatible(other)
    msg = str(err.value)
    assert "robot: calibration 'CBHA', run 'OtherArm'" in msg
    assert "section_lengths_mm: calibration [140.0, 120.0], run [140.0, 125.0]" in msg
    assert "levels: calibration ['mid1', 'junction', 'mid2'], run ['mid1', 'junction']" in msg
    calib.check_compatible(dict(CONFIG))  # the same config passes
    with pytest.raises(ModelFileError, match=r"^the calibration was trained for.*section1_lengths"):
        calib.check_compatible(cal.config_summary(
            "CBHA", [140.0, 120.0], ["mid1", "junction", "mid2"], section1_lengths=True))


def _mutations():
    def wrong_runtime_inputs(d):
        layers = d["networks"]["runtime"]["layers"]
        d["networks"]["runtime"]["layer_sizes"][0] = 9
        layers[0]["weight"] = [row + [0.0, 0.0, 0.0] for row in layers[0]["weight"]]
        d["networks"]["runtime"]["input_scaling"]["offset"] += [0.0] * 3
        d["networks"]["runtime"]["input_scaling"]["gain"] += [1.0] * 3

    return [
        (lambda d: d.update(version=99), "unsupported calibration version 99"),
        (lambda d: d.update(schema="phshape.mlp"), "not a phshape calibration"),
        (lambda d: d["config"].pop("levels"), "config: missing key(s) 'levels'"),
        (lambda d: d["networks"]["nn1"]["layers"][0].update(bias=[0.0]), "networks.nn1.layers[0].bias: expected shape (10,)"),
        (wrong_runtime_inputs, "network `runtime` maps 9 inputs to 4 outputs, expected 6 -> 4"),
        (lambda d: d["training_takes"][0].update(sha256="xyz"), "64-digit hex sha256"),
        (lambda d: d["mse"]["nn1"].update(val=-1.0), "mse.nn1.val: expected a non-negative number"),
        (lambda d: d.update(method="magic"), "method: expected one of ['thesis', 'least-squares']"),
    ]


@pytest.mark.parametrize("mutate, message", _mutations())
def test_corrupt_calibration_is_rejected(trained, tmp_path, mutate, message):
    d = trained[0].to_dict()
    cal.Calibration.from_dict(json.loads(json.dumps(d)))  # valid as written
    d = json.loads(json.dumps(d))
    mutate(d)
    path = tmp_path / "calibration.json"
    path.write_text(json.dumps(d))
    with pytest.raises(ModelFileError) as err:
        cal.Calibration.from_dict(read_json(path), where=str(path))
    assert message in str(err.value)
    assert str(path) in str(err.value)


def test_truncated_calibration_file_is_rejected(trained, tmp_path):
    path = tmp_path / "calibration.json"
    write_json_atomic(path, trained[0].to_dict())
    text = path.read_text()
    path.write_text(text[: len(text) // 2])
    with pytest.raises(ModelFileError, match="not valid JSON"):
        cal.Calibration.from_dict(read_json(path), where=str(path))


def test_apply_validates_its_inputs(trained):
    calib = trained[0]
    cp, tip, tan, _ = synthetic_arm(5, seed=12)
    with pytest.raises(InputError, match="mode 'thesis' needs `h`"):
        calib.apply(cp, mode="thesis")
    with pytest.raises(InputError, match="needs `tip` and `tip_tangent`"):
        calib.apply(cp)
    with pytest.raises(InputError, match="`mode` must be one of"):
        calib.apply(cp, tip, tan, mode="fast")
    out = calib.apply(cp, mode="thesis", h=[0.4, np.nan, 0.6, 0.5, 0.55])
    assert np.all(np.isnan(out[1, 2:4])) and np.all(np.isfinite(out[[0, 2, 3, 4]]))


def test_runtime_apply_marks_frames_without_a_tip_pose(trained):
    calib = trained[0]
    cp, tip, tan, _ = synthetic_arm(4, seed=13)
    tip[2] = np.nan
    for mode in ("runtime", "least-squares"):
        out = calib.apply(cp, tip, tan, mode=mode)
        assert np.all(np.isnan(out[2, 2:4])), mode
        assert np.array_equal(out[2, [0, 1, 4, 5]], cp[2, [0, 1, 4, 5]])
        assert np.all(np.isfinite(np.delete(out, 2, axis=0)))


def test_calibration_module_does_not_import_heavy_packages():
    import subprocess
    import sys

    code = (
        "import sys, phshape.learn.calibration, phshape.learn.nn\n"
        "print(','.join(m for m in ('pandas', 'matplotlib', 'typer', 'torch', 'sklearn') "
        "if m in sys.modules))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""


def test_least_squares_keeps_failed_frames_as_they_are(quintics):
    cp = quintics.copy()
    cp[1] = np.nan
    q = bezier_evaluate(np.nan_to_num(cp), np.full((cp.shape[0], 1), 0.5)) + 1.0
    res = least_squares.least_squares_correction(cp, q, closest_h=closest_parameters)
    assert np.all(np.isnan(res.control_points[1])) and res.status[1] == correction.STATUS_MISSING
    assert np.all(np.isfinite(np.delete(res.control_points, 1, axis=0)))
    assert np.all(np.delete(res.status, 1) == correction.STATUS_OK)


def test_apply_curve_gives_a_registered_calibrated_quintic(trained, quintics):
    calib = trained[0]
    base = np.zeros((6, 3))
    curve = QuinticPHCurve.from_hermite(base, np.tile([0.0, 0.0, 1.0], (6, 1)),
                                        quintics[:, 5], quintics[:, 5] - quintics[:, 4],
                                        tangent_scale="chord")
    tip_t = np.asarray(curve.evaluate(np.array([1.0]), 1))[:, 0]
    out = calib.apply_curve(curve, quintics[:, 5], tip_t)
    assert isinstance(out, CalibratedQuinticCurve) and out.family == "quintic-ph-cal"
    assert get_family("quintic-ph-cal") is CalibratedQuinticCurve
    assert not out.is_ph and out.base_family == "quintic-ph"
    expected = calib.apply(np.asarray(curve.control_points), quintics[:, 5], tip_t)
    assert np.array_equal(out.control_points, expected)
    assert list(out.status) == ["ok"] * 6
    with pytest.raises(InputError, match="--calibration FILE"):
        CalibratedQuinticCurve.from_hermite(base, base, base, base)


def test_on_step_counts_the_networks_and_changes_nothing():
    cp, tip, tan, ab = synthetic_arm(120, seed=3)
    levels = _levels(cp, ab)
    data = cal.CalibrationData(cp, tip, tan, levels[:, 1], level_points=levels)
    opts = cal.CalibrationOptions(hidden=None, candidates=((2,), (4,)), max_epochs=15,
                                  ls_iterations=5)
    calls = []
    a = cal.fit_calibration(data, CONFIG, options=opts, on_step=lambda d, t: calls.append((d, t)))
    b = cal.fit_calibration(data, CONFIG, options=opts)
    for name in ("nn1", "nn2", "runtime", "runtime_least_squares"):
        pa, pb = getattr(a.calibration, name).params(), getattr(b.calibration, name).params()
        assert np.array_equal(pa, pb), name     # bit for bit: the callback only observes
    assert a.calibration.mse == b.calibration.mse
    # four networks, two candidates each, plus one per size search that grew past its edge
    grown = sum(len(s.trials) - 2 for s in a.size_searches.values())
    assert calls[0] == (0, 8) and calls[-1] == (8 + grown, 8 + grown), calls
    done = [d for d, _ in calls]
    assert done == sorted(done) and all(d <= t for d, t in calls)
    assert sorted(set(done)) == list(range(8 + grown + 1))
