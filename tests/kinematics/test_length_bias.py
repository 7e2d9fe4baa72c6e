"""Length-bias calibration (phshape.kinematics.length_bias): the ridge fit, its range guard,
the strict dict round trip, and PH-FKM with it on a take whose lengths carry a known bias."""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest

from phshape.errors import InputError
from phshape.kinematics import RobotGeometry, pcc_fk, ph_fk, straight_q
from phshape.kinematics.length_bias import (
    LAMBDAS,
    LengthBias,
    fit_length_bias,
    length_bias_features,
)
from phshape.kinematics.ph import h_at_arc_fraction, ph_ik
from phshape.kinematics.ph_forward import length_model_error
from phshape.kinematics.tubes import tube_lengths_many

ROBOT = RobotGeometry()


def _inputs(n, seed):
    rng = np.random.default_rng(seed)
    total = 260.0 + rng.uniform(-20, 20, (n, 3))
    sec1 = 140.0 + rng.uniform(-15, 15, (n, 3))
    t = np.column_stack([rng.uniform(-0.6, 0.6, (n, 2)), np.ones(n)])
    return total, sec1, t


def _true_bias(total, sec1, t):
    z = length_bias_features(total, sec1, t)
    common = 1.0 + 0.02 * (z[:, 6] - 260.0) + 0.5 * z[:, 8] ** 2
    return np.column_stack([common + 0.01 * z[:, k] * z[:, 9] for k in range(3)]
                           + [0.5 * common + 0.02 * z[:, 3 + k] for k in range(3)])


def test_fit_recovers_a_quadratic_bias_and_guards_its_range():
    total, sec1, t = _inputs(400, 1)
    rng = np.random.default_rng(2)
    e = _true_bias(total, sec1, t) + rng.normal(0.0, 0.01, (400, 6))
    bias = fit_length_bias(e, total, sec1, t)
    assert bias.ridge in LAMBDAS and bias.n_postures == 400
    assert bias.cv_error_mm < 0.02 < bias.raw_error_mm  # noise 0.01 mm: ~0.008 mean |.|
    total2, sec2, t2 = _inputs(50, 3)
    e_hat, inside = bias.predict(total2, sec2, t2)
    assert inside.all()
    # prediction noise ~ 0.01 mm x sqrt(66 coefficients / 400 postures) = 0.004 mm (plus the
    # ridge's shrinkage); 0.03 mm is ~7 of those and 30x below the ~1 mm bias itself
    np.testing.assert_allclose(e_hat, _true_bias(total2, sec2, t2), atol=0.03)
    # outside the calibration range: no correction, flagged
    e_out, inside_out = bias.predict(total2 + 100.0, sec2, t2)
    assert not inside_out.any() and np.all(e_out == 0.0)


def test_dict_round_trip_is_strict_json():
    total, sec1, t = _inputs(200, 4)
    bias = fit_length_bias(_true_bias(total, sec1, t), total, sec1, t)
    d = json.loads(json.dumps(bias.to_dict()))
    back = LengthBias.from_dict(d)
    np.testing.assert_array_equal(back.predict(total, sec1, t)[0], bias.predict(total, sec1, t)[0])
    with pytest.raises(InputError, match="kind"):
        LengthBias.from_dict({**d, "kind": "calibration"})
    with pytest.raises(InputError, match="keys"):
        LengthBias.from_dict({**d, "extra": 1})
    with pytest.raises(InputError, match="coef"):
        LengthBias.from_dict({**d, "coef": d["coef"][:-1]})
    with pytest.raises(InputError, match="at least"):
        fit_length_bias(np.zeros((10, 6)), total[:10], sec1[:10], t[:10])


def _take(n, seed):
    rng = np.random.default_rng(seed)
    q = straight_q(ROBOT) + rng.uniform(-20, 20, (n, 6))
    tip, rot, _ = pcc_fk(q, ROBOT)
    tangent = rot[:, :, 2]
    base, bt = np.zeros((n, 3)), np.tile([0.0, 0.0, 1.0], (n, 1))
    ik = ph_ik(base, bt, tip, tangent, ROBOT, with_section1=False)
    hj = h_at_arc_fraction(ik.curve, np.full(n, 0.54))
    total, sec1 = tube_lengths_many(ik.curve, ROBOT.radius_base, ROBOT.radius_tip, ROBOT.angles,
                                    [None, hj])
    # "the arm": the PH model's lengths minus a smooth, pose-dependent bias
    e = _true_bias(total, sec1, tangent)
    return tip, tangent, total - e[:, :3], sec1 - e[:, 3:]


def test_ph6_with_a_calibration_from_another_take_recovers_the_tips():
    tip_c, tan_c, tot_c, sec_c = _take(200, 10)   # calibration take
    tip, tan, tot, sec = _take(24, 11)             # the take FK is run on
    e = length_model_error(tip_c, tan_c, tot_c, sec_c, ROBOT)
    bias = fit_length_bias(e, tot_c, sec_c, tan_c)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        raw = ph_fk(tot, tan, ROBOT, section1=sec, lengths="six")
        cal = ph_fk(tot, tan, ROBOT, section1=sec, lengths="six", length_bias=bias)
    e_raw = np.linalg.norm(raw.tip - tip, axis=1).mean()
    e_cal = np.linalg.norm(cal.tip - tip, axis=1)
    assert cal.bias_applied.all() and raw.bias_applied is None
    assert e_cal.mean() < 0.1 * e_raw and e_cal.max() < 0.5, (e_cal.mean(), e_raw)
    with pytest.raises(InputError, match="section-1"):
        ph_fk(tot, tan, ROBOT, length_bias=bias)
