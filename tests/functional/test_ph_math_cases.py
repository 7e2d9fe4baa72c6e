"""Reference values of PH_MATH.md section 8 (inputs and tolerances in ph_math_cases.json)."""

import json
from pathlib import Path

import numpy as np
import pytest

from phshape.curves import BezierCurve, CubicPHCurve, HermiteCurve, QuinticPHCurve

CASES = json.loads((Path(__file__).parent / "ph_math_cases.json").read_text())
Q1 = CASES["quintic_case1"]


def _data(d):
    return d["base"], d["base_tangent"], d["tip"], d["tip_tangent"]


def _angle_close(a, b, tol):
    return abs((a - b + np.pi) % (2 * np.pi) - np.pi) <= tol


@pytest.mark.parametrize("row", list(Q1["rows"]))
def test_quintic_case1_rows(row):
    ref = Q1["rows"][row]
    tol = dict(Q1["tolerance"], **ref.get("tolerance_override", {}))
    curve = QuinticPHCurve.from_hermite(*_data(Q1["data"]), **ref["options"])
    assert curve.status[0] == "ok"
    cp = curve.control_points[0]
    if "p2" in ref:
        np.testing.assert_allclose(cp[2], ref["p2"], atol=tol["point"])
        np.testing.assert_allclose(cp[3], ref["p3"], atol=tol["point"])
    # fixed control points (PH_MATH §2.2)
    np.testing.assert_allclose(cp[1], np.array([1, 0, 1]) / 5, atol=1e-14)
    np.testing.assert_allclose(cp[4], np.array([1, 1, 1]) - np.array([0, 1, 1]) / 5, atol=1e-14)
    np.testing.assert_allclose(cp[5], [1, 1, 1], atol=1e-14)
    if "L" in ref:
        assert curve.length()[0] == pytest.approx(ref["L"], abs=tol["length"])
    assert curve.bending_energy()[0] == pytest.approx(ref["ERMF"], abs=tol["energy"])
    if "E" in ref:
        assert curve.total_energy()[0] == pytest.approx(ref["E"], abs=tol.get("total", tol["energy"]))
    if "phi0" in ref and "selection" in ref["options"]:
        assert _angle_close(curve.phi0[0], ref["phi0"], tol["angle"])
        assert _angle_close(curve.phi2[0], ref["phi2"], tol["angle"])


def test_cc_matches_published_table2():
    pub = Q1["published_table2"]
    curve = QuinticPHCurve.from_hermite(*_data(Q1["data"]), selection="cc")
    assert curve.length()[0] == pytest.approx(pub["CC"]["L"], abs=pub["tolerance"])
    assert curve.total_energy()[0] == pytest.approx(pub["CC"]["E"], abs=pub["tolerance"])
    assert curve.bending_energy()[0] == pytest.approx(pub["CC"]["ERMF"], abs=pub["tolerance"])


def test_min_energy_is_not_above_cc_or_the_other_rows():
    curves = {
        sel: QuinticPHCurve.from_hermite(*_data(Q1["data"]), selection=sel)
        for sel in ("min-energy", "cc", "zero")
    }
    e = {k: v.bending_energy()[0] for k, v in curves.items()}
    assert e["min-energy"] <= e["cc"]
    assert e["min-energy"] < e["zero"]


@pytest.mark.parametrize("row", ["CC", "ZERO"])
def test_debug_vector(row):
    ref = CASES["debug_vector"][row]
    tol = CASES["debug_vector"]["tolerance"]
    if row == "CC":
        curve = QuinticPHCurve.from_hermite(*_data(Q1["data"]), selection="cc", frame="original")
        assert _angle_close(curve.phi0[0], ref["phi0"], 1e-8)
        assert _angle_close(curve.phi2[0], ref["phi2"], 1e-8)
    else:
        curve = QuinticPHCurve.from_hermite(*_data(Q1["data"]), phi0=0, phi2=0, frame="original")
    pre = curve.preimage[0]
    for k, name in enumerate(("A0", "A1", "A2")):
        np.testing.assert_allclose(pre[k], ref[name], atol=tol)
    np.testing.assert_allclose(curve.sigma_coefficients()[0], ref["sigma"], atol=tol)
    assert curve.length()[0] == pytest.approx(ref["L"], abs=tol)


def _check_cubic(curve, ref):
    tol = ref["tolerance"]
    np.testing.assert_allclose(curve.control_points[0], ref["control_points"], atol=tol)
    assert curve.length()[0] == pytest.approx(ref["L"], abs=tol)
    h = np.array([float(k) for k in ref["kappa"]])
    np.testing.assert_allclose(curve.curvature(h)[0], list(ref["kappa"].values()), rtol=tol)
    np.testing.assert_allclose(curve.torsion(h)[0] / curve.curvature(h)[0],
                               ref["tau_over_kappa"], rtol=1e-9)
    assert curve.bending_energy()[0] == pytest.approx(ref["ERMF"], abs=tol)
    assert curve.total_energy()[0] == pytest.approx(ref["E"], abs=tol)


def test_cubic_ph_integer_example_two_roots():
    ref = CASES["cubic_ph"]["integer"]
    curve = CubicPHCurve.from_hermite(*_data(ref["data"]))
    assert curve.status[0] == "ok"
    assert curve.n_solutions[0] == 2
    assert (curve.alpha[0], curve.beta[0]) == pytest.approx(ref["chosen"], abs=1e-12)
    _check_cubic(curve, ref)
    # the other root (29, 30) is a genuine PH cubic with L = 14
    from phshape.curves.cubic_ph import cubic_ph_speeds

    d = ref["data"]
    t1 = np.array(d["tip_tangent"]) / 3.0
    a, b = cubic_ph_speeds(np.zeros((1, 3)), np.array([[1.0, 0, 0]]), np.array([d["tip"]]),
                           t1[None])
    roots = sorted(zip(a[0], b[0], strict=True))
    np.testing.assert_allclose(roots, ref["roots"], atol=1e-10)
    other = BezierCurve([[0, 0, 0], [29 / 3, 0, 0], np.array(d["tip"]) - 30 * t1 / 3, d["tip"]])
    assert other.length(n_nodes=128)[0] == pytest.approx(ref["other_L"], abs=1e-9)


def test_cubic_ph_case1_double_root():
    ref = CASES["cubic_ph"]["case1"]
    curve = CubicPHCurve.from_hermite(*_data(ref["data"]))
    assert curve.status[0] == "ok"
    assert curve.n_solutions[0] == ref["n_solutions"]
    assert curve.alpha[0] == pytest.approx(ref["alpha"], rel=1e-12)
    assert curve.beta[0] == pytest.approx(ref["beta"], rel=1e-12)
    _check_cubic(curve, ref)


def test_thesis_cubic_is_not_ph():
    ref = CASES["thesis_cubic_not_ph"]
    curve = HermiteCurve.from_hermite(*_data(ref["data"]))
    np.testing.assert_allclose(curve.control_points[0], ref["control_points"], atol=1e-15)
    assert curve.length(n_nodes=128)[0] == pytest.approx(ref["L"], abs=ref["tolerance"])
    assert curve.bending_energy()[0] == pytest.approx(ref["ERMF"], abs=ref["tolerance"])
    assert curve.total_energy()[0] == pytest.approx(ref["E"], abs=ref["tolerance"])
    # |r'|^2 is a quartic; for a PH curve it is the square of a quadratic. Fit the best
    # quadratic square root at Chebyshev points and check the residual is O(1), not rounding.
    h = np.linspace(0, 1, 41)
    speed = curve.speed(h)[0]
    coef = np.polyfit(h, speed, 2)
    assert np.max(np.abs(np.polyval(coef, h) - speed)) > 1e-3
