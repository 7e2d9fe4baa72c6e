"""Invariants of the quintic's total energy over random data (issue 25, part 1).

total = bending + int tau^2 ds >= bending on every curve; on a plane curve tau = 0, so
total == bending. Planarity is checked on the control points, independently of the energy code.
"""

import numpy as np
import pytest
from hypothesis import assume, given
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from phshape.curves import QuinticPHCurve

finite = st.floats(-2.0, 2.0, allow_nan=False, allow_infinity=False)
vec = st.tuples(finite, finite, finite).map(np.array)
angle = st.floats(0.0, 2 * np.pi, allow_nan=False)
# relative tolerance of both invariants: the total (closed form) and the bending energy
# (64-node Gauss rule) are each accurate to ~1e-12 on these curves
RTOL = 1e-9


@st.composite
def hermite_data(draw):
    """Random data with tangents bounded away from zero and the tip away from the base."""
    base = draw(vec)
    tip = base + draw(vec) + np.array([0.5, 0.5, 2.0])
    bt = draw(vec) * 0.5 + np.array([0.0, 0.0, 1.5])
    tt = draw(vec) * 0.8 + draw(st.sampled_from([np.array([0, 0, 1.5]), np.array([1.5, 0, 0])]))
    return base, bt, tip, tt


@st.composite
def plane_data(draw):
    """Random data in a random plane: C- and S-shapes (the tip tangent on either side)."""
    x = st.floats(-1.5, 1.5, allow_nan=False)
    tip = np.array([draw(x), 0.0, draw(st.floats(1.0, 3.0))])
    bt = np.array([0.0, 0.0, draw(st.floats(0.5, 2.0))])
    a = draw(st.floats(-1.4, 1.4))
    tt = draw(st.floats(0.5, 2.0)) * np.array([np.sin(a), 0.0, np.cos(a)])
    rot = Rotation.from_rotvec(np.array([draw(finite), draw(finite), draw(finite)]))
    base = draw(vec)
    return base, rot.apply(bt), base + rot.apply(tip), rot.apply(tt)


def _planarity(curve):
    cp = curve.control_points[0] - curve.control_points[0].mean(axis=0)
    sv = np.linalg.svd(cp, compute_uv=False)
    return sv[-1] / sv[0]


@given(hermite_data(), angle, angle)
def test_total_energy_is_at_least_the_bending_energy(data, phi0, phi2):
    c = QuinticPHCurve.from_hermite(*data, phi0=phi0, phi2=phi2)
    total, bending = c.total_energy()[0], c.bending_energy()[0]
    assert total >= bending * (1 - RTOL)


@given(hermite_data(), st.sampled_from(["cc", "zero", "min-energy"]))
def test_the_selections_total_energy_is_at_least_their_bending_energy(data, selection):
    c = QuinticPHCurve.from_hermite(*data, selection=selection, energy="total")
    assert c.total_energy()[0] >= c.bending_energy()[0] * (1 - RTOL)


@given(plane_data(), st.sampled_from(["cc", "zero", "min-energy"]))
def test_total_energy_of_a_plane_curve_is_its_bending_energy(data, selection):
    c = QuinticPHCurve.from_hermite(*data, selection=selection)
    assume(_planarity(c) < 1e-13)   # plane data give plane cc, zero and bending curves
    assert c.total_energy()[0] == pytest.approx(c.bending_energy()[0], rel=RTOL)
