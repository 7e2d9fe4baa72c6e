"""Tube lengths on a rotation-minimising frame, against exact curves and scipy quad."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import quad

from phshape.errors import InputError
from phshape.kinematics import FramedCurve, RobotGeometry, lengths_from_arc, tube_lengths
from phshape.kinematics.tubes import arc_length_at

ANGLES = np.deg2rad([90.0, 210.0, 330.0])


class Helix:
    """Exact helix (circle when ``pitch == 0``) with its exact Bishop frame; batch of frames.

    Local helix ``(a cos(s/c), a sin(s/c), b s/c)``, ``c = sqrt(a² + b²)``, arc length
    ``s(h) = S (h + w h²)/(1 + w)`` (``w`` warps the parameter), placed so that the base point is
    the origin, the base tangent is +z and the initial principal normal (toward the centre of
    curvature) is ``(cos phi, sin phi, 0)``. RMF: ``n1 = cos(alpha0 - tau s) N + sin(...) B``.
    Works with complex ``h`` (complex-step oracle).
    """

    def __init__(self, radius, pitch, length, phi, warp=0.0):
        self.a, self.b, self.S, self.w = float(radius), float(pitch), float(length), float(warp)
        self.c = np.hypot(self.a, self.b)
        self.kappa, self.tau = self.a / self.c**2, self.b / self.c**2
        t0 = np.array([0.0, self.a, self.b]) / self.c
        n0 = np.array([-1.0, 0.0, 0.0])
        b0 = np.cross(t0, n0)
        nphi = np.array([np.cos(phi), np.sin(phi), 0.0])
        ez = np.array([0.0, 0.0, 1.0])
        self.q = np.stack([ez, nphi, np.cross(ez, nphi)], 1) @ np.stack([t0, n0, b0], 0)
        self.origin = -self.q @ np.array([self.a, 0.0, 0.0])

    def s(self, h, nu=0):
        k = self.S / (1.0 + self.w)
        return [k * (h + self.w * h * h), k * (1 + 2 * self.w * h), 2 * k * self.w + 0 * h][nu]

    def _local(self, s):
        a, b, c = self.a, self.b, self.c
        x, one = s / c, np.ones_like(s)
        r = np.stack([a * np.cos(x), a * np.sin(x), b * x], -1)
        t = np.stack([-a * np.sin(x), a * np.cos(x), b * one], -1) / c
        n = np.stack([-np.cos(x), -np.sin(x), 0 * one], -1)
        bb = np.stack([b * np.sin(x), -b * np.cos(x), a * one], -1) / c
        return r, t, n, bb

    def point(self, h):
        r, *_ = self._local(self.s(h))
        return r @ self.q.T + self.origin

    def evaluate(self, h, nu=0):
        h = np.atleast_1d(np.asarray(h, dtype=float))
        _, t, n, _ = self._local(self.s(h))
        if nu == 0:
            out = self.point(h)
        elif nu == 1:
            out = (t * self.s(h, 1)[:, None]) @ self.q.T
        else:
            out = (self.kappa * n * self.s(h, 1)[:, None] ** 2 + t * self.s(h, 2)[:, None]) @ self.q.T
        return out[None]

    def frame(self, h, normal0):
        s = self.s(h)
        _, t, n, b = self._local(s)
        _, _, n0, b0 = self._local(np.zeros(1))
        loc = self.q.T @ normal0
        alpha0 = np.arctan2(loc @ b0[0], loc @ n0[0])
        ang = (alpha0 - self.tau * s)[..., None]
        n1 = np.cos(ang) * n + np.sin(ang) * b
        return t @ self.q.T, n1 @ self.q.T, np.cross(t, n1) @ self.q.T

    def rmf(self, h, normal0=None):
        h = np.atleast_1d(np.asarray(h, dtype=float))
        n0 = np.array([1.0, 0.0, 0.0]) if normal0 is None else np.asarray(normal0)[0]
        return tuple(v[None] for v in self.frame(h, n0))

    def tube(self, h, psi, r_base, r_tip, normal0):
        _, n1, n2 = self.frame(h, normal0)
        rho = r_base + (r_tip - r_base) * self.s(h) / self.S
        return self.point(h) + rho[..., None] * (np.cos(psi) * n1 + np.sin(psi) * n2)


class Batch:
    """Stack single-frame test curves into one batch (the protocol is batch-first)."""

    def __init__(self, curves):
        self.curves = curves

    def evaluate(self, h, nu=0):
        return np.concatenate([c.evaluate(h, nu) for c in self.curves])

    def rmf(self, h, normal0=None):
        parts = [c.rmf(h, None if normal0 is None else normal0[i:i + 1])
                 for i, c in enumerate(self.curves)]
        return tuple(np.concatenate(p) for p in zip(*parts, strict=True))


class Line:
    """Straight backbone along +z with the trivial RMF."""

    def __init__(self, length):
        self.length = length

    def evaluate(self, h, nu=0):
        h = np.atleast_1d(np.asarray(h, dtype=float))
        z = np.zeros_like(h)
        out = [np.stack([z, z, self.length * h], -1), np.stack([z, z, z + self.length], -1),
               np.stack([z, z, z], -1)][nu]
        return out[None]

    def rmf(self, h, normal0=None):
        h = np.atleast_1d(np.asarray(h, dtype=float))
        one = np.ones_like(h)[:, None]
        return (one * [0, 0, 1.0])[None], (one * [1.0, 0, 0])[None], (one * [0, 1.0, 0])[None]


def _quad_length(curve, psi, r_base, r_tip, h_end=1.0):
    normal0 = np.array([1.0, 0.0, 0.0])
    eps = 1e-30

    def speed(h):  # complex-step derivative of the analytic tube: exact to round-off
        d = np.imag(curve.tube(np.array([h + 1j * eps]), psi, r_base, r_tip, normal0)) / eps
        return np.linalg.norm(d)

    val, _ = quad(speed, 0.0, h_end, epsabs=1e-13, epsrel=1e-13, limit=200)
    return val


def test_test_curves_follow_the_protocol_and_their_frames_are_rotation_minimising():
    hel = Helix(40.0, 15.0, 250.0, 0.4, warp=0.3)
    assert isinstance(hel, FramedCurve)
    h = np.linspace(0, 1, 7)
    t, n1, n2 = hel.rmf(h, np.array([[1.0, 0.0, 0.0]]))
    np.testing.assert_allclose(n1[0, 0], [1.0, 0.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(t[0, 0], [0.0, 0.0, 1.0], atol=1e-15)
    # n1' is parallel to t (complex step on the frame)
    d = np.imag(hel.frame(h + 1e-30j, np.array([1.0, 0, 0]))[1]) / 1e-30
    np.testing.assert_allclose(np.einsum("hi,hi->h", d, n2[0]), 0.0, atol=1e-12)


@pytest.mark.parametrize("phi", [0.0, 0.9, -2.5])
def test_exact_circular_arc_with_constant_radius_matches_kinematics_eq1(phi):
    kappa, ell, d = 1 / 150.0, 240.0, 22.0
    arc = Helix(1 / kappa, 0.0, ell, phi, warp=0.4)
    got = tube_lengths(arc, d, d, ANGLES)
    expected = lengths_from_arc(ell, kappa, phi, d, ANGLES)
    np.testing.assert_allclose(got, expected, atol=1e-9)
    part = tube_lengths(arc, d, d, ANGLES, h_end=0.37)
    s = arc.s(0.37)
    np.testing.assert_allclose(part, lengths_from_arc(s, kappa, phi, d, ANGLES), atol=1e-9)


def test_tapered_helix_matches_scipy_quad_on_the_analytic_tube():
    curves = [Helix(60.0, 20.0, 260.0, 0.3, warp=0.5), Helix(90.0, -35.0, 200.0, 2.0, warp=-0.3)]
    batch = Batch(curves)
    got = tube_lengths(batch, 28.0, 18.0, ANGLES)
    h_end = np.array([0.54, 0.21])
    part = tube_lengths(batch, 28.0, 18.0, ANGLES, h_end=h_end)
    for i, c in enumerate(curves):
        for k, psi in enumerate(ANGLES):
            assert got[i, k] == pytest.approx(_quad_length(c, psi, 28.0, 18.0), abs=1e-9)
            assert part[i, k] == pytest.approx(_quad_length(c, psi, 28.0, 18.0, h_end[i]),
                                               abs=1e-9)
    # the "parameter" radius profile differs from the arc-length one on a warped parameter
    lin = tube_lengths(batch, 28.0, 18.0, ANGLES, radius_profile="parameter")
    assert np.max(np.abs(lin - got)) > 1e-3


def test_normal0_rotates_the_tubes_and_is_projected_on_the_base_plane():
    hel = Helix(70.0, 10.0, 250.0, 0.0, warp=0.2)
    ref = tube_lengths(hel, 25.0, 25.0, ANGLES + 0.5)
    n0 = np.array([[np.cos(0.5), np.sin(0.5), 0.3]])  # tilted: only its base-plane part counts
    got = tube_lengths(hel, 25.0, 25.0, ANGLES, normal0=n0)
    np.testing.assert_allclose(got, ref, atol=1e-9)
    with pytest.raises(InputError, match="parallel"):
        tube_lengths(hel, 25.0, 25.0, ANGLES, normal0=[0.0, 0.0, 2.0])


def test_straight_backbone_gives_equal_lengths_including_the_taper_slope():
    line = Line(260.0)
    np.testing.assert_allclose(tube_lengths(line, 25.0, 25.0, ANGLES), 260.0, atol=1e-10)
    # tapered: each tube is the straight segment from radius 28 at the base to 18 at the tip
    np.testing.assert_allclose(tube_lengths(line, 28.0, 18.0, ANGLES), np.hypot(260.0, 10.0),
                               atol=1e-10)


def test_arc_length_at_and_input_checks():
    hel = Helix(50.0, 12.0, 230.0, 1.0, warp=0.6)
    h = np.array([0.0, 0.3, 0.999, 1.0])
    got = arc_length_at(Batch([hel] * 4), h)
    np.testing.assert_allclose(got, hel.s(h), atol=1e-10)
    with pytest.raises(InputError, match="multiple"):
        tube_lengths(hel, 28.0, 18.0, ANGLES, n_nodes=40)
    with pytest.raises(InputError, match="h_end"):
        tube_lengths(hel, 28.0, 18.0, ANGLES, h_end=1.5)


def test_robot_geometry_from_config_objects():
    from types import SimpleNamespace

    cfg = SimpleNamespace(section_lengths_mm=(140.0, 120.0), tube_radius_mm=(28.0, 18.0),
                          tube_angles_deg=(90.0, 210.0, 330.0))
    robot = RobotGeometry.from_config(cfg)
    assert robot.total_length == 260.0
    assert robot.junction_fraction == pytest.approx(140 / 260)
    np.testing.assert_allclose(robot.angles, ANGLES)
    with pytest.raises(InputError, match="tube_radius_mm"):
        RobotGeometry.from_config({"section_lengths_mm": [1, 2], "tube_angles_deg": [0, 1, 2]})
