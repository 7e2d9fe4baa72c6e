"""Quaternion algebra for PH preimages, scalar-first ``(w, x, y, z)`` as in the PH literature.

Conventions (docs/ph_math.md §1): ``A = (a, a_vec)``, ``AB = (ab - a.b, a b_vec + b a_vec + a x b)``,
``A* = (a, -a_vec)``. Vectors are pure quaternions. All functions work on leading axes: an
array of shape ``(..., 4)`` is a stack of quaternions, ``(..., 3)`` a stack of vectors.
These are *not* orientations (use ``scipy.spatial.transform.Rotation``, which is x, y, z, w).

The ``cf_*`` kernels are the same algebra on *component-first* arrays, shape ``(4, ...)`` for
quaternions and ``(3, ...)`` for vectors, so that every component is a contiguous array (the hot
loops of the quintic PH energy search use them).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

__all__ = [
    "qmul",
    "qconj",
    "qdot",
    "sandwich",
    "sym_sandwich",
    "hopf_preimage",
    "exp_i",
    "rot_i",
    "conj_mul",
    "quat_from_matrix",
    "cf_conj_mul",
    "cf_mul_conj",
    "cf_mul_i",
    "cf_rot_i",
    "cf_sym_sandwich",
    "cf_hopf",
]


def qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Quaternion product ``a b``.

    Parameters
    ----------
    a, b : ndarray, shape (..., 4)
        Scalar-first quaternions (broadcast against each other).

    Returns
    -------
    ndarray, shape (..., 4)
    """
    a0, a1, a2, a3 = np.moveaxis(np.asarray(a), -1, 0)
    b0, b1, b2, b3 = np.moveaxis(np.asarray(b), -1, 0)
    return np.stack(
        [
            a0 * b0 - a1 * b1 - a2 * b2 - a3 * b3,
            a0 * b1 + a1 * b0 + a2 * b3 - a3 * b2,
            a0 * b2 - a1 * b3 + a2 * b0 + a3 * b1,
            a0 * b3 + a1 * b2 - a2 * b1 + a3 * b0,
        ],
        axis=-1,
    )


def qconj(a: np.ndarray) -> np.ndarray:
    """Conjugate ``a*`` of quaternions, shape (..., 4)."""
    out = np.array(a, dtype=float, copy=True)
    out[..., 1:] *= -1.0
    return out


def qdot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """4-D dot product ``a . b = scal(a b*)``, shape (...)."""
    return np.sum(np.asarray(a) * np.asarray(b), axis=-1)


def sandwich(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Vector part of ``a i b*`` (``u = i``), shape (..., 3).

    Parameters
    ----------
    a, b : ndarray, shape (..., 4)
    """
    a0, a1, a2, a3 = np.moveaxis(np.asarray(a), -1, 0)
    b0, b1, b2, b3 = np.moveaxis(np.asarray(b), -1, 0)
    # a i = (-a1, a0, a3, -a2); then (a i) b*, vector part (docs/ph_math.md §1)
    c0, c1, c2, c3 = -a1, a0, a3, -a2
    return np.stack(
        [
            -c0 * b1 + c1 * b0 - c2 * b3 + c3 * b2,
            -c0 * b2 + c1 * b3 + c2 * b0 - c3 * b1,
            -c0 * b3 - c1 * b2 + c2 * b1 + c3 * b0,
        ],
        axis=-1,
    )


def sym_sandwich(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a i b* + b i a*`` (a pure vector), shape (..., 3)."""
    return sandwich(a, b) + sandwich(b, a)


def exp_i(phi: np.ndarray) -> np.ndarray:
    """``exp(phi i) = cos(phi) + sin(phi) i``, shape (..., 4)."""
    phi = np.asarray(phi, dtype=float)
    z = np.zeros_like(phi)
    return np.stack([np.cos(phi), np.sin(phi), z, z], axis=-1)


def rot_i(a: np.ndarray, phi) -> np.ndarray:
    """``a exp(phi i)`` (the gauge rotation of a preimage), shape (..., 4).

    Same as ``qmul(a, exp_i(phi))`` without forming ``exp_i``.
    """
    c, s = np.cos(phi), np.sin(phi)
    a0, a1, a2, a3 = np.moveaxis(np.asarray(a), -1, 0)
    return np.stack([a0 * c - a1 * s, a0 * s + a1 * c, a2 * c + a3 * s, a3 * c - a2 * s], axis=-1)


def conj_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a* b``, shape (..., 4) (its vector part is ``vect(a* b)`` of docs/ph_math.md §5)."""
    return np.moveaxis(cf_conj_mul(np.moveaxis(np.asarray(a), -1, 0),
                                   np.moveaxis(np.asarray(b), -1, 0)), 0, -1)


def hopf_preimage(d: np.ndarray, phi) -> np.ndarray:
    """Solve ``A i A* = d`` for ``A`` (one member of the gauge circle, angle ``phi``).

    ``A = sqrt|d| n exp(phi i)`` with ``n`` the bisector of ``d/|d|`` and ``i`` (docs/ph_math.md §1), in
    the component form ``sqrt((1+l)|d|/2) (-sin phi + cos phi i + (m cos phi + n sin phi)/(1+l) j
    + (n cos phi - m sin phi)/(1+l) k)`` with ``d/|d| = (l, m, n)``. ``1 + l`` is computed as
    ``(m^2 + n^2)/(1 - l)`` when ``l < 0`` so that the formula stays accurate up to ``d`` parallel
    to ``-i``; exactly there the fallback of docs/ph_math.md §3 is used,
    ``A = sqrt|d| (j cos phi + k sin phi)``.

    Parameters
    ----------
    d : ndarray, shape (..., 3)
    phi : float or ndarray, shape (...)

    Returns
    -------
    ndarray, shape (..., 4)
    """
    d = np.asarray(d, dtype=float)
    phi = np.asarray(phi, dtype=float)
    nd = np.sqrt(np.sum(d * d, axis=-1))
    with np.errstate(invalid="ignore", divide="ignore"):
        lam, mu, nu = np.moveaxis(d, -1, 0) / nd
        perp2 = mu * mu + nu * nu
        one_plus = np.where(lam >= 0.0, 1.0 + lam, perp2 / (1.0 - lam))
        c, s = np.cos(phi), np.sin(phi)
        scale = np.sqrt(0.5 * one_plus * nd)
        out = np.stack(
            np.broadcast_arrays(
                -scale * s,
                scale * c,
                scale * (mu * c + nu * s) / one_plus,
                scale * (nu * c - mu * s) / one_plus,
            ),
            axis=-1,
        )
    singular = one_plus <= 1e-300
    if np.any(singular):
        # docs/ph_math.md §3: for d = -|d| i, A = sqrt|d| (delta_perp1 cos phi + delta_perp2 sin phi)
        root = np.sqrt(nd)
        alt = np.stack(
            np.broadcast_arrays(0.0 * root, 0.0 * root, root * c, root * s), axis=-1
        )
        out = np.where(singular[..., None], alt, out)
    zero = nd == 0.0
    if np.any(zero):
        out = np.where(zero[..., None], 0.0, out)
    return out


def quat_from_matrix(rot: np.ndarray) -> np.ndarray:
    """Unit quaternion (scalar-first) of rotation matrices, so that ``Q v Q* = rot @ v``.

    Parameters
    ----------
    rot : ndarray, shape (..., 3, 3)

    Returns
    -------
    ndarray, shape (..., 4)
    """
    rot = np.asarray(rot, dtype=float)
    shape = rot.shape[:-2]
    xyzw = Rotation.from_matrix(rot.reshape(-1, 3, 3)).as_quat()  # scipy stores (x, y, z, w)
    return xyzw[:, [3, 0, 1, 2]].reshape(*shape, 4)


# -- component-first kernels (shape (4, ...) / (3, ...)) -------------------------------------------

def cf_conj_mul(x, y):
    """``x* y`` for component-first quaternions, shape (4, ...)."""
    x0, x1, x2, x3 = x
    y0, y1, y2, y3 = y
    return np.stack([x0 * y0 + x1 * y1 + x2 * y2 + x3 * y3,
                     x0 * y1 - x1 * y0 - x2 * y3 + x3 * y2,
                     x0 * y2 + x1 * y3 - x2 * y0 - x3 * y1,
                     x0 * y3 - x1 * y2 + x2 * y1 - x3 * y0])


def cf_mul_conj(x, y):
    """``x y*`` for component-first quaternions, shape (4, ...)."""
    x0, x1, x2, x3 = x
    y0, y1, y2, y3 = y
    return np.stack([x0 * y0 + x1 * y1 + x2 * y2 + x3 * y3,
                     -x0 * y1 + x1 * y0 - x2 * y3 + x3 * y2,
                     -x0 * y2 + x1 * y3 + x2 * y0 - x3 * y1,
                     -x0 * y3 - x1 * y2 + x2 * y1 + x3 * y0])


def cf_mul_i(a):
    """``a i`` for component-first quaternions, shape (4, ...)."""
    return np.stack([-a[1], a[0], a[3], -a[2]])


def cf_rot_i(q, phi):
    """``q exp(phi i)`` for component-first ``q`` (angles broadcast against ``q[0]``)."""
    c, s = np.cos(phi), np.sin(phi)
    return np.stack([q[0] * c - q[1] * s, q[0] * s + q[1] * c,
                     q[2] * c + q[3] * s, q[3] * c - q[2] * s])


def cf_sym_sandwich(a, b):
    """``vect(a i b* + b i a*)`` for component-first quaternions, shape (3, ...)."""
    x0, x1, x2, x3 = -a[1], a[0], a[3], -a[2]
    y0, y1, y2, y3 = -b[1], b[0], b[3], -b[2]
    b0, b1, b2, b3 = b
    e0, e1, e2, e3 = a
    return np.stack([
        (-x0 * b1 + x1 * b0 - x2 * b3 + x3 * b2) + (-y0 * e1 + y1 * e0 - y2 * e3 + y3 * e2),
        (-x0 * b2 + x1 * b3 + x2 * b0 - x3 * b1) + (-y0 * e2 + y1 * e3 + y2 * e0 - y3 * e1),
        (-x0 * b3 - x1 * b2 + x2 * b1 + x3 * b0) + (-y0 * e3 - y1 * e2 + y2 * e1 + y3 * e0)])


def cf_hopf(d):
    """``B = sqrt|d| n_d`` (``hopf_preimage`` at ``phi = 0``) component-first, and ``|d|``.

    d : (3, ...). ``|d| + d_x`` is evaluated as ``(d_y^2 + d_z^2)/(|d| - d_x)`` when ``d_x < 0``.
    Returns B (4, ...) and |d| (...).
    """
    dx, dy, dz = d
    nd = np.sqrt(dx * dx + dy * dy + dz * dz)
    npx = np.where(dx >= 0.0, nd + dx, (dy * dy + dz * dz) / np.where(dx >= 0.0, 1.0, nd - dx))
    sb = np.sqrt(0.5 * npx)
    inv = 0.5 / sb
    return np.stack([np.zeros_like(sb), sb, dy * inv, dz * inv]), nd
