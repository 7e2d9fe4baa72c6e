"""Piecewise constant-curvature backbones (a chain of circular arcs), in closed form.

An independent source of arm shapes for the calibration tests: the junction and level points
come from arcs, not from the quintic curves being calibrated. Base at the origin, tangent +z.
"""

from __future__ import annotations

import numpy as np


def _rz(a):
    c, s = np.cos(a), np.sin(a)
    out = np.zeros(a.shape + (3, 3))
    out[..., 0, 0], out[..., 0, 1], out[..., 1, 0], out[..., 1, 1] = c, -s, s, c
    out[..., 2, 2] = 1.0
    return out


def _ry(a):
    c, s = np.cos(a), np.sin(a)
    out = np.zeros(a.shape + (3, 3))
    out[..., 0, 0], out[..., 0, 2], out[..., 2, 0], out[..., 2, 2] = c, s, -s, c
    out[..., 1, 1] = 1.0
    return out


def _arc(kappa, phi, length):
    """End point and rotation of one arc in its start frame (bending plane at angle phi)."""
    theta = kappa * length
    small = np.abs(kappa) < 1e-12
    k = np.where(small, 1.0, kappa)
    r = np.where(small, 0.0, (1.0 - np.cos(theta)) / k)
    z = np.where(small, length, np.sin(theta) / k)
    p = np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=-1)
    rot = _rz(phi) @ _ry(theta) @ _rz(-phi)
    return p, rot


def arc_chain(kappa, phi, lengths, fractions=(0.5, 1.0)):
    """Points of a chain of arcs at fractions of each section, and the tip tangent.

    Parameters
    ----------
    kappa, phi : ndarray, shape (n, N)
        Curvature (1/mm) and bending-plane angle (rad) of each section.
    lengths : sequence of N floats
        Section lengths (mm).
    fractions : sequence of float
        Fractions of each section's length at which points are returned (1.0 = its end).

    Returns
    -------
    points : ndarray, shape (n, N, len(fractions), 3)
    tip_tangent : ndarray, shape (n, 3)
    """
    kappa, phi = np.asarray(kappa, float), np.asarray(phi, float)
    n, n_sec = kappa.shape
    pos = np.zeros((n, 3))
    rot = np.tile(np.eye(3), (n, 1, 1))
    out = np.zeros((n, n_sec, len(fractions), 3))
    for k in range(n_sec):
        for i, f in enumerate(fractions):
            p, _ = _arc(kappa[:, k], phi[:, k], f * lengths[k])
            out[:, k, i] = pos + np.einsum("nij,nj->ni", rot, p)
        p, r = _arc(kappa[:, k], phi[:, k], lengths[k])
        pos = pos + np.einsum("nij,nj->ni", rot, p)
        rot = rot @ r
    return out, rot[:, :, 2]


def chain_rotation(kappa, phi, lengths):
    """Rotation (n, 3, 3) of the end frame of a chain of arcs (third column: the tangent)."""
    kappa, phi = np.asarray(kappa, float), np.asarray(phi, float)
    rot = np.tile(np.eye(3), (kappa.shape[0], 1, 1))
    for k in range(kappa.shape[1]):
        rot = rot @ _arc(kappa[:, k], phi[:, k], lengths[k])[1]
    return rot


def de_casteljau(points, h):
    """Point(s) of one Bezier curve (K + 1, 3) at h (scalar or (s,)), by repeated interpolation."""
    h = np.asarray(h, dtype=float)[..., None]
    pts = [np.asarray(p, dtype=float) for p in points]
    while len(pts) > 1:
        pts = [(1.0 - h) * a + h * b for a, b in zip(pts[:-1], pts[1:], strict=True)]
    return pts[0]
