"""The one Bernstein/Bezier kernel set: basis, hodograph control points, evaluation.

Arrays are batch first: control points ``(n_frames, k + 1, 3)``, parameters ``(n_frames, m)``.
Every module that evaluates a Bezier polynomial (the curve families, the calibration, the tube
lengths, the PH kinematics) uses these functions, so there is one basis to get right.
"""

from __future__ import annotations

from math import comb

import numpy as np


def bernstein(h, degree: int) -> np.ndarray:
    """Bernstein basis ``b_k(h) = C(K, k) h^k (1 - h)^(K - k)`` (thesis eq. 3.83).

    Parameters
    ----------
    h : array_like, any shape
        Real, or complex (the analytic continuation, used to evaluate PH polynomials at their
        complex roots).
    degree : int
        ``K >= 0``.

    Returns
    -------
    ndarray, shape h.shape + (degree + 1,)
    """
    k = np.arange(degree + 1)
    binom = np.array([comb(degree, int(i)) for i in k], dtype=float)
    hh = np.asarray(h)
    hh = hh.astype(np.result_type(hh.dtype, float), copy=False)[..., None]
    return binom * hh**k * (1.0 - hh) ** (degree - k)


def derivative_control_points(control_points, nu: int = 1) -> np.ndarray:
    """Control points of the ``nu``-th hodograph, shape (..., k + 1 - nu, 3).

    ``K (P_{i+1} - P_i)`` applied ``nu`` times; an empty point axis when ``nu > k``.
    """
    cp = np.asarray(control_points, dtype=float)
    k = cp.shape[-2] - 1
    for j in range(nu):
        cp = (k - j) * np.diff(cp, axis=-2)
    return cp


def bezier_evaluate(control_points, h, nu: int = 0) -> np.ndarray:
    """Points (or the ``nu``-th derivative) of per-frame Bezier curves at per-frame parameters.

    Parameters
    ----------
    control_points : array_like, shape (n_frames, K + 1, 3)
    h : array_like, shape (n_frames, m)
        Parameters of each frame (may differ between frames).
    nu : int
        Derivative order.

    Returns
    -------
    ndarray, shape (n_frames, m, 3)
    """
    cp = np.asarray(control_points, dtype=float)
    k = cp.shape[1] - 1
    hh = np.asarray(h, dtype=float)
    if nu > k:
        return np.zeros((*hh.shape, cp.shape[-1]))
    return np.einsum("nmi,nic->nmc", bernstein(hh, k - nu), derivative_control_points(cp, nu))
