"""Frames along sampled curves: perpendicular vectors, rotations to a standard frame, RMF.

Arrays are batch first: tangents ``(n_frames, n_h, 3)``, one vector per frame ``(n_frames, 3)``.
"""

from __future__ import annotations

import numpy as np

__all__ = ["any_perpendicular", "rotation_to_x", "double_reflection"]


def any_perpendicular(t: np.ndarray) -> np.ndarray:
    """A unit vector perpendicular to each ``t`` (continuous except where the axis switches).

    Parameters
    ----------
    t : ndarray, shape (..., 3)

    Returns
    -------
    ndarray, shape (..., 3)
    """
    t = np.asarray(t, dtype=float)
    # cross with the coordinate axis least aligned with t
    idx = np.argmin(np.abs(t), axis=-1)
    axis = np.zeros_like(t)
    np.put_along_axis(axis, idx[..., None], 1.0, axis=-1)
    p = np.cross(t, axis)
    with np.errstate(invalid="ignore", divide="ignore"):
        return p / np.linalg.norm(p, axis=-1, keepdims=True)


def rotation_to_x(a: np.ndarray) -> np.ndarray:
    """Rotation matrices ``R`` with ``R @ a/|a| = (1, 0, 0)``.

    Parameters
    ----------
    a : ndarray, shape (..., 3)
        Nonzero vectors.

    Returns
    -------
    ndarray, shape (..., 3, 3)
        Rows are an orthonormal right-handed basis whose first row is ``a/|a|``.
    """
    a = np.asarray(a, dtype=float)
    with np.errstate(invalid="ignore", divide="ignore"):
        e1 = a / np.linalg.norm(a, axis=-1, keepdims=True)
    e2 = any_perpendicular(e1)
    e3 = np.cross(e1, e2)
    return np.stack([e1, e2, e3], axis=-2)


def double_reflection(x: np.ndarray, t: np.ndarray, r0: np.ndarray) -> np.ndarray:
    """Rotation-minimising reference vectors by double reflection (Wang et al. 2008).

    Parameters
    ----------
    x : ndarray, shape (n_frames, n_s, 3)
        Points along each curve at increasing parameters.
    t : ndarray, shape (n_frames, n_s, 3)
        Unit tangents at those points.
    r0 : ndarray, shape (n_frames, 3)
        Unit normal at the first sample (perpendicular to ``t[:, 0]``).

    Returns
    -------
    ndarray, shape (n_frames, n_s, 3)
        The first normal ``r`` of the RMF; the second is ``t x r``. Global error O(step^4)
        (docs/ph_math.md §5).
    """
    n_s = x.shape[1]
    out = np.empty_like(t)
    r = np.array(r0, dtype=float)
    out[:, 0] = r
    with np.errstate(invalid="ignore", divide="ignore"):
        for i in range(n_s - 1):
            v1 = x[:, i + 1] - x[:, i]
            c1 = np.sum(v1 * v1, axis=-1, keepdims=True)
            rl = r - (2.0 / c1) * np.sum(v1 * r, axis=-1, keepdims=True) * v1
            tl = t[:, i] - (2.0 / c1) * np.sum(v1 * t[:, i], axis=-1, keepdims=True) * v1
            v2 = t[:, i + 1] - tl
            c2 = np.sum(v2 * v2, axis=-1, keepdims=True)
            step = (2.0 / c2) * np.sum(v2 * rl, axis=-1, keepdims=True) * v2
            r = rl - np.where(c2 > 0.0, step, 0.0)
            # keep r exactly unit and perpendicular (removes drift, does not change the method)
            r = r - np.sum(r * t[:, i + 1], axis=-1, keepdims=True) * t[:, i + 1]
            r = r / np.linalg.norm(r, axis=-1, keepdims=True)
            out[:, i + 1] = r
    return out
