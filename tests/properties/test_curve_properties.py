"""Property tests over random Hermite data (PH_MATH §8.8)."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy.integrate import quad
from scipy.spatial.transform import Rotation

from phshape.curves import BezierCurve, CubicPHCurve, HermiteCurve, QuinticPHCurve

finite = st.floats(-2.0, 2.0, allow_nan=False, allow_infinity=False)
vec = st.tuples(finite, finite, finite).map(np.array)
angle = st.floats(0.0, 2 * np.pi, allow_nan=False)


@st.composite
def hermite_data(draw):
    """Random data with tangents bounded away from zero and the tip away from the base."""
    base = draw(vec)
    tip = base + draw(vec) + np.array([0.5, 0.5, 2.0])
    bt = draw(vec) * 0.5 + np.array([0.0, 0.0, 1.5])
    tt = draw(vec) * 0.8 + draw(st.sampled_from([np.array([0, 0, 1.5]), np.array([1.5, 0, 0])]))
    return base, bt, tip, tt


H = np.linspace(0, 1, 11)


@given(hermite_data(), angle, angle, angle)
def test_end_conditions_and_speed_for_every_angle(data, phi0, phi1, phi2):
    ps, ds, pf, df = data
    c = QuinticPHCurve.from_hermite(ps, ds, pf, df, phi0=phi0, phi1=phi1, phi2=phi2)
    scale = 1 + np.abs(np.concatenate(data)).max()
    np.testing.assert_allclose(c.evaluate([0, 1])[0], [ps, pf], atol=1e-12 * scale)
    np.testing.assert_allclose(c.evaluate([0, 1], 1)[0], [ds, df], atol=1e-11 * scale)
    # |r'| = sigma exactly (PH_MATH §2.2): compare the Bezier derivative with |A|^2
    deriv = np.linalg.norm(BezierCurve(c.control_points).evaluate(H, 1)[0], axis=1)
    np.testing.assert_allclose(c.speed(H)[0], deriv, rtol=1e-10, atol=1e-12 * scale)
    # closed-form L ([1] eq. 62 / sum sigma_k / 5) vs adaptive quadrature of |r'|
    ref = quad(lambda t: np.linalg.norm(BezierCurve(c.control_points).evaluate([t], 1)[0, 0]),
               0, 1, epsabs=1e-13, epsrel=1e-13)[0]
    assert c.length()[0] == pytest.approx(ref, rel=1e-10)
    # length >= chord
    assert c.length()[0] >= np.linalg.norm(pf - ps) * (1 - 1e-12)


@given(hermite_data(), angle, angle, st.floats(-np.pi, np.pi))
def test_common_shift_leaves_curve_unchanged(data, phi0, phi2, shift):
    a = QuinticPHCurve.from_hermite(*data, phi0=phi0, phi2=phi2)
    b = QuinticPHCurve.from_hermite(*data, phi0=phi0 + shift, phi1=shift, phi2=phi2 + shift)
    np.testing.assert_allclose(a.control_points, b.control_points, atol=1e-11)
    # L depends on beta = phi2 - phi0 only (PH_MATH §2.3)
    c = QuinticPHCurve.from_hermite(*data, phi0=phi0 + shift, phi2=phi2 + shift)
    assert c.length()[0] == pytest.approx(a.length()[0], rel=1e-12)


def _rigid(data, rot, shift):
    ps, ds, pf, df = data
    return (rot.apply(np.array(ps)) + shift, rot.apply(np.array(ds)),
            rot.apply(np.array(pf)) + shift, rot.apply(np.array(df)))


@pytest.mark.parametrize("selection", ["min-energy", "cc", "zero"])
@given(data=hermite_data(), q=st.tuples(finite, finite, finite, finite), shift=vec)
def test_rigid_motion_invariance(selection, data, q, shift):
    qv = np.array(q) + np.array([0.0, 0.0, 0.0, 0.1])
    rot = Rotation.from_quat(qv / np.linalg.norm(qv))
    a = QuinticPHCurve.from_hermite(*data, selection=selection)
    b = QuinticPHCurve.from_hermite(*_rigid(data, rot, shift), selection=selection)
    assert b.length()[0] == pytest.approx(a.length()[0], rel=1e-9)
    assert b.bending_energy()[0] == pytest.approx(a.bending_energy()[0], rel=1e-6)
    if selection != "min-energy":
        # closed-form selections are exactly equivariant
        np.testing.assert_allclose(b.control_points[0], rot.apply(np.array(a.control_points[0])) + shift,
                                   atol=1e-9)
        assert b.total_energy()[0] == pytest.approx(a.total_energy()[0], rel=1e-7)


@given(st.lists(hermite_data(), min_size=2, max_size=5))
def test_vectorised_equals_per_frame_loop(frames):
    stacked = [np.array([f[k] for f in frames]) for k in range(4)]
    for cls, opts in ((QuinticPHCurve, {"selection": "min-energy"}),
                      (QuinticPHCurve, {"selection": "cc"}), (CubicPHCurve, {}),
                      (HermiteCurve, {})):
        batch = cls.from_hermite(*stacked, **opts)
        for i, f in enumerate(frames):
            single = cls.from_hermite(*f, **opts)
            assert batch.status[i] == single.status[0]
            np.testing.assert_allclose(batch.control_points[i], single.control_points[0],
                                       atol=1e-10, equal_nan=True)


@given(hermite_data())
def test_min_energy_not_above_cc_zero_and_random_angles(data):
    e = {s: QuinticPHCurve.from_hermite(*data, selection=s).bending_energy()[0]
         for s in ("min-energy", "cc", "zero")}
    assert e["min-energy"] <= e["cc"] * (1 + 1e-12)
    assert e["min-energy"] <= e["zero"] * (1 + 1e-12)
    rng = np.random.default_rng(0)
    angs = rng.uniform(0, 2 * np.pi, size=(64, 2))
    rep = [np.tile(v, (64, 1)) for v in data]
    rand = QuinticPHCurve.from_hermite(*rep, phi0=angs[:, 0], phi2=angs[:, 1]).bending_energy()
    assert e["min-energy"] <= rand.min() * (1 + 1e-9)


@given(hermite_data())
def test_std_zero_reversal_symmetric(data):
    ps, ds, pf, df = data
    a = QuinticPHCurve.from_hermite(ps, ds, pf, df, selection="zero")
    b = QuinticPHCurve.from_hermite(pf, -df, ps, -ds, selection="zero")
    np.testing.assert_allclose(b.control_points[0], a.control_points[0][::-1], atol=1e-10)


@given(hermite_data())
def test_generic_energy_equals_quaternion_energy(data):
    c = QuinticPHCurve.from_hermite(*data, selection="cc")
    generic = BezierCurve(c.control_points)
    assert c.bending_energy()[0] == pytest.approx(generic.bending_energy(128)[0], rel=1e-8)
