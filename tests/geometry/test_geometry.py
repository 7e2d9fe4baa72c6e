"""phshape.geometry: quaternion algebra, quadrature, frames."""

import numpy as np
import pytest

from phshape.geometry import (
    any_perpendicular,
    exp_i,
    gauss_legendre,
    hopf_preimage,
    qconj,
    qmul,
    quat_from_matrix,
    rotation_to_x,
    sandwich,
)
from phshape.geometry.quaternion import cf_conj_mul, cf_mul_conj

RNG = np.random.default_rng(7)


def _left_matrix(a):
    """Matrix L(a) with a b = L(a) @ b (independent of qmul's formula)."""
    w, x, y, z = a
    return np.array([[w, -x, -y, -z], [x, w, -z, y], [y, z, w, -x], [z, -y, x, w]])


def test_qmul_matches_matrix_form_and_is_associative():
    a, b, c = RNG.normal(size=(3, 4))
    np.testing.assert_allclose(qmul(a, b), _left_matrix(a) @ b, atol=1e-14)
    np.testing.assert_allclose(qmul(qmul(a, b), c), qmul(a, qmul(b, c)), atol=1e-13)
    # i j = k
    i, j = np.eye(4)[1], np.eye(4)[2]
    np.testing.assert_array_equal(qmul(i, j), np.eye(4)[3])
    # |ab| = |a||b|
    assert np.linalg.norm(qmul(a, b)) == pytest.approx(np.linalg.norm(a) * np.linalg.norm(b))


def test_sandwich_is_vector_part_of_a_i_bstar():
    a, b = RNG.normal(size=(2, 10, 4))
    i = np.array([0.0, 1, 0, 0])
    full = qmul(qmul(a, i), qconj(b))
    np.testing.assert_allclose(sandwich(a, b), full[:, 1:], atol=1e-13)


def test_component_first_conjugate_products_match_the_matrix_form():
    """cf_conj_mul(x, y) = x* y and cf_mul_conj(x, y) = x y* (component-first, (4, n))."""
    x, y = RNG.normal(size=(2, 6, 4))
    xs = x * [1.0, -1, -1, -1]
    ys = y * [1.0, -1, -1, -1]
    want_conj_mul = np.stack([_left_matrix(a) @ b for a, b in zip(xs, y, strict=True)])
    want_mul_conj = np.stack([_left_matrix(a) @ b for a, b in zip(x, ys, strict=True)])
    np.testing.assert_allclose(cf_conj_mul(x.T, y.T).T, want_conj_mul, atol=1e-13)
    np.testing.assert_allclose(cf_mul_conj(x.T, y.T).T, want_mul_conj, atol=1e-13)


def test_hopf_preimage_solves_and_gauge_is_right_multiplication():
    d = RNG.normal(size=(50, 3)) * 10
    phi = RNG.uniform(0, 2 * np.pi, 50)
    a = hopf_preimage(d, phi)
    np.testing.assert_allclose(sandwich(a, a), d, atol=1e-12)
    np.testing.assert_allclose(qmul(hopf_preimage(d, 0.0), exp_i(phi)), a, atol=1e-12)
    # PH_MATH §1: phi = 0 gives a pure vector (the bisector quaternion)
    assert np.max(np.abs(hopf_preimage(d, 0.0)[:, 0])) < 1e-15


@pytest.mark.parametrize("eps", [0.0, 1e-9, 1e-5])
def test_hopf_preimage_near_and_at_minus_i(eps):
    d = np.array([[-2.0, eps, -eps]])
    a = hopf_preimage(d, 0.3)
    assert np.all(np.isfinite(a))
    np.testing.assert_allclose(sandwich(a, a), d, atol=1e-14)


def test_gauss_legendre_exact_for_degree_2n_minus_1():
    t, w = gauss_legendre(8)
    assert np.sum(w * t**15) == pytest.approx(1 / 16, rel=1e-14)
    assert np.sum(w * t**16) != pytest.approx(1 / 17, rel=1e-14)


def test_rotation_to_x_and_quaternion_agree():
    a = RNG.normal(size=(20, 3))
    r = rotation_to_x(a)
    np.testing.assert_allclose(np.einsum("nij,nj->ni", r, a / np.linalg.norm(a, axis=1)[:, None]),
                               np.tile([1.0, 0, 0], (20, 1)), atol=1e-14)
    np.testing.assert_allclose(np.linalg.det(r), 1.0)
    q = quat_from_matrix(r)
    v = RNG.normal(size=(20, 3))
    vq = np.concatenate([np.zeros((20, 1)), v], axis=1)
    rotated = qmul(qmul(q, vq), qconj(q))[:, 1:]
    np.testing.assert_allclose(rotated, np.einsum("nij,nj->ni", r, v), atol=1e-13)
    p = any_perpendicular(a)
    np.testing.assert_allclose(np.sum(p * a, axis=1), 0.0, atol=1e-14)
