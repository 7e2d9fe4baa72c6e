"""Closed forms of the spatial PH quintic C1 Hermite interpolant (docs/ph_math.md §2, §3, §5).

Everything here is an explicit formula of the preimage ``A0, A1, A2`` (scalar-first
quaternions, ``u = i``, shape (..., 4)) or of the Hermite data in the standard frame: the
construction from the free angles ([1] eqs. 46-51), hodograph and speed coefficients
([1] eqs. 22, 24), the closed-form arc length ([1] eq. 62), the standard frame (docs/ph_math.md §3) and
the CC choice of the angles ([1] eqs. 85-88 with the factor-2 correction of docs/ph_math.md §2.4).
The energies and the min-energy search live in :mod:`phshape.curves.quintic_energy` (and the
modules it names).
"""

from __future__ import annotations

import numpy as np

from phshape.geometry.frames import any_perpendicular, rotation_to_x
from phshape.geometry.quaternion import conj_mul, hopf_preimage, qmul, rot_i, sandwich

__all__ = [
    "TWO_PI",
    "preimage",
    "hodograph_coefficients",
    "sigma_coefficients",
    "arc_length",
    "standard_rotation",
    "cc_beta",
    "hc_alpha",
    "cc_angles",
    "vect_jk",
]

TWO_PI = 2.0 * np.pi


def preimage(a0_0, a2_0, c, phi0, phi2, phi1=0.0):
    """Preimage for the free angles (docs/ph_math.md §2.1), ``u = i``.

    a0_0, a2_0 : (..., 4) preimages of the end derivatives at angle 0; c : (..., 3) the vector
    ``120 (pf - pi) - 15 (di + df)``; phi0, phi2, phi1 broadcast against the leading axes.
    Returns A0, A1, A2 (..., 4) and d (..., 3).
    """
    a0 = rot_i(a0_0, phi0)
    a2 = rot_i(a2_0, phi2)
    d = c + 5.0 * (sandwich(a0, a2) + sandwich(a2, a0))
    b = hopf_preimage(d, phi1)
    a1 = 0.25 * b - 0.75 * (a0 + a2)
    return a0, a1, a2, d


def hodograph_coefficients(a0, a1, a2):
    """Hodograph Bernstein coefficients h0..h4 ([1] eq. 22), shape (..., 5, 3)."""
    s = sandwich
    return np.stack(
        [
            s(a0, a0),
            0.5 * (s(a0, a1) + s(a1, a0)),
            (s(a0, a2) + 4.0 * s(a1, a1) + s(a2, a0)) / 6.0,
            0.5 * (s(a1, a2) + s(a2, a1)),
            s(a2, a2),
        ],
        axis=-2,
    )


def sigma_coefficients(a0, a1, a2):
    """Bernstein coefficients of the speed ``sigma = |A|^2`` ([1] eq. 24), shape (..., 5)."""
    return np.stack(
        [
            np.sum(a0 * a0, axis=-1),
            np.sum(a0 * a1, axis=-1),
            (2.0 * np.sum(a0 * a2, axis=-1) + 4.0 * np.sum(a1 * a1, axis=-1)) / 6.0,
            np.sum(a1 * a2, axis=-1),
            np.sum(a2 * a2, axis=-1),
        ],
        axis=-1,
    )


def arc_length(a0, a2, d, ndi, ndf):
    """Closed-form arc length, [1] eq. (62): ``L = (15(|di|+|df|) + |d| - 10 A0.A2)/120``."""
    return (15.0 * (ndi + ndf) + np.linalg.norm(d, axis=-1)
            - 10.0 * np.sum(a0 * a2, axis=-1)) / 120.0


def standard_rotation(ds, df, chord, good):
    """Rotations to the standard frame (docs/ph_math.md §3): rows map original -> standard coordinates.

    The axis is ``ds + df``; when it (nearly) vanishes, the chord, then any perpendicular of
    ``ds``. Frames not ``good`` get some rotation (their data are NaN). Shape (n, 3, 3).
    """
    with np.errstate(invalid="ignore", divide="ignore"):
        axis = ds + df
        small = np.linalg.norm(axis, axis=1) <= 1e-12 * (
            np.linalg.norm(ds, axis=1) + np.linalg.norm(df, axis=1))
        axis = np.where(small[:, None], chord, axis)
        small2 = np.linalg.norm(axis, axis=1) <= 1e-12 * np.linalg.norm(ds, axis=1)
        axis = np.where(small2[:, None], any_perpendicular(ds), axis)
    return rotation_to_x(np.where(good[:, None], axis, 1.0))


def cc_beta(di, df, c, a0_0, a2_0):
    """``beta = phi2 - phi0`` of the CC choice ([1] §7, eqs. 85-88, docs/ph_math.md §2.4), shape (n,).

    di, df : (n, 3) end derivatives in the standard frame; c : (n, 3); a0_0, a2_0 : (n, 4).
    """
    dp = (c + 15.0 * (di + df)) / 120.0
    ndi = np.linalg.norm(di, axis=-1)
    ndf = np.linalg.norm(df, axis=-1)
    ti = di / ndi[:, None]
    tf = df / ndf[:, None]
    w = 3.0 * dp - (di + df)
    de = tf - ti
    nde = np.linalg.norm(de, axis=-1, keepdims=True)
    e_hat = np.where(nde > 1e-12, de / np.where(nde > 1e-12, nde, 1.0), 0.0)
    w0 = w - np.sum(w * e_hat, axis=-1, keepdims=True) * e_hat
    # ellipse v(beta) = e cos(beta) + f sin(beta) = A0 i A2* + A2 i A0* (phi0 = 0, phi2 = beta)
    e = sandwich(a0_0, a2_0) + sandwich(a2_0, a0_0)
    f = 2.0 * qmul(a0_0, a2_0 * np.array([1.0, -1.0, -1.0, -1.0]))[:, 1:]
    # w_h is a positive multiple of w0 chosen to lie on the ellipse (factor 2 restored);
    # the 2x2 least-squares solve of e cb + f sb = w_h gives (cos beta, sin beta) up to that
    # positive factor, so beta = atan2 does not need the normalisation.
    ee = np.sum(e * e, -1)
    ff = np.sum(f * f, -1)
    ef = np.sum(e * f, -1)
    ew = np.sum(e * w0, -1)
    fw = np.sum(f * w0, -1)
    reg = 1e-14 * (ee + ff)
    det = (ee + reg) * (ff + reg) - ef * ef
    cb = ((ff + reg) * ew - ef * fw) / det
    sb = ((ee + reg) * fw - ef * ew) / det
    return np.arctan2(sb, cb)


def hc_alpha(a0_0, a2_0, c, beta):
    """The alpha minimising ``|A1 - (A0+A2)/2|^2`` at fixed beta ([1] eq. 86), closed form.

    a0_0, a2_0 : (n, 4); c : (n, 3); beta : (n,) or broadcastable. Returns alpha, same shape.
    """
    beta = np.asarray(beta)
    a0 = rot_i(a0_0, -beta / 2.0)
    a2 = rot_i(a2_0, beta / 2.0)
    d = c + 5.0 * (sandwich(a0, a2) + sandwich(a2, a0))
    b = hopf_preimage(d, 0.0)
    s = a0 + a2
    # maximise B.(S exp(alpha i)) = P cos(alpha) - Q sin(alpha)
    p = np.sum(b * s, axis=-1)
    bi = np.stack([-b[..., 1], b[..., 0], b[..., 3], -b[..., 2]], axis=-1)
    q = np.sum(bi * s, axis=-1)
    return np.arctan2(-q, p)


def cc_angles(di, df, c, a0_0, a2_0):
    """``(phi0, phi2)`` of the CC choice in [0, 2 pi), shape (n,) each."""
    beta = cc_beta(di, df, c, a0_0, a2_0)
    alpha = hc_alpha(a0_0, a2_0, c, beta)
    return np.mod(alpha - beta / 2.0, TWO_PI), np.mod(alpha + beta / 2.0, TWO_PI)


def vect_jk(a, b):
    """(j, k) components of ``vect(a* b)``, each shape (...)."""
    p = conj_mul(a, b)
    return p[..., 2], p[..., 3]
