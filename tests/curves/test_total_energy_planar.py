"""The total energy on plane, nearly plane and other degenerate curves (issue 25, part 1).

Oracles that share no numerics with ``quintic_energy.total_energy`` (closed-form principal
parts and their divided differences): a plane curve has no torsion, so its total energy is
``quad`` of the curvature term ``|r' x r''|^2 / |r'|^5`` alone (the curve's planarity checked on
its control points); every other curve is checked against ``support.quintic_oracle`` (``quad``
of the textbook integrand with breakpoints at the near-inflections); a straight curve has zero
energy and a helix ``(kappa^2 + tau^2) L = L / (a^2 + b^2)`` in closed form.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from scipy.integrate import IntegrationWarning, quad
from scipy.spatial.transform import Rotation
from support.quintic_oracle import quad_total_energy
from typer.testing import CliRunner

from phshape.cli import app
from phshape.curves import BezierCurve, QuinticPHCurve
from phshape.curves import quintic_energy as qe
from phshape.curves import quintic_total as qt

# the two poses of issue 25 (tangents scaled to the chord, as the CLI does)
S_POSE = ((0, 0, 0), (0, 0, 1), (60, 0, 240), (1, 0, 1))     # the help example: an S-curve
C_POSE = ((0, 0, 0), (0, 0, 1), (100, 0, 100), (1, 0, 0))    # a quarter turn


def _planarity(curve):
    """Smallest singular value of the centred control points over their largest (0: plane)."""
    cp = curve.control_points - curve.control_points.mean(axis=1, keepdims=True)
    sv = np.linalg.svd(cp, compute_uv=False)
    return sv[:, -1] / sv[:, 0]


def _quad_bending(cp):
    """``int kappa^2 ds`` of one Bezier curve (control points (6, 3)) by adaptive quadrature."""
    bez = BezierCurve(cp[None])

    def f(t):
        d1, d2 = bez.evaluate([t], 1)[0, 0], bez.evaluate([t], 2)[0, 0]
        c = np.cross(d1, d2)
        return (c @ c) / np.linalg.norm(d1) ** 5

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", IntegrationWarning)
        val, err = quad(f, 0.0, 1.0, epsabs=0.0, epsrel=1e-12, limit=400)
    assert err <= 1e-10 * val
    return val


def _tilted(pose, tilt):
    """The pose with its tip tangent turned by ``tilt`` rad out of the xz-plane."""
    base, bt, tip, tt = pose
    t = np.asarray(tt, dtype=float) / np.linalg.norm(tt)
    return base, bt, tip, t * np.cos(tilt) + np.array([0.0, np.sin(tilt), 0.0])


def _curve(pose, **kw):
    return QuinticPHCurve.from_hermite(*pose, tangent_scale="chord", **kw)


@pytest.mark.parametrize("pose", [S_POSE, C_POSE], ids=["S", "C"])
@pytest.mark.parametrize("selection,energy", [("min-energy", "bending"), ("min-energy", "total"),
                                              ("cc", "bending"), ("zero", "bending")])
def test_total_energy_of_the_issue_poses_is_their_bending_energy(pose, selection, energy):
    """Issue 25: 2.14e13 (S) and 0.016024 < bending 0.016152 (C) before the fix."""
    curve = _curve(pose, selection=selection, energy=energy)
    # the total-energy search stops within ~1e-11 rad of the plane curve on the C pose (its
    # torsion energy there is ~1e-22); on the S pose any tilt would be a torsion spike
    assert _planarity(curve)[0] < (1e-14 if pose is S_POSE else 1e-9)
    ref = _quad_bending(curve.control_points[0])
    assert curve.total_energy()[0] == pytest.approx(ref, rel=1e-9)
    assert curve.bending_energy()[0] == pytest.approx(ref, rel=1e-9)
    e, ok = qe.closed_total_energy(*(curve.preimage[:, k] for k in range(3)))
    assert ok[0] and e[0] == pytest.approx(ref, rel=1e-9)
    rule = qe.total_energy(*(curve.preimage[:, k] for k in range(3)), qe.TOTAL_NODES,
                           closed=False)
    assert rule[0] == pytest.approx(ref, rel=1e-9)


def test_the_cli_help_example_prints_the_bending_energy_as_total():
    res = CliRunner().invoke(app, ["curve", "--family", "quintic-ph", "--base", "0,0,0",
                                   "--base-tangent", "0,0,1", "--tip", "60,0,240",
                                   "--tip-tangent", "1,0,1", "--energy", "total", "--json"])
    assert res.exit_code == 0, res.output
    import json

    out = json.loads(res.output)
    # 0.0034415 is the 40-digit value quoted in the issue
    assert out["total_energy"] == pytest.approx(0.0034415, abs=5e-8)
    assert out["total_energy"] == pytest.approx(out["bending_energy"], rel=1e-9)


@pytest.mark.parametrize("selection", ["cc", "zero", "min-energy"])
def test_a_straight_curve_has_no_energy(selection):
    length = 150.0
    axis = np.array([0.3, -0.2, 1.0]) / np.linalg.norm([0.3, -0.2, 1.0])
    for energy in ("bending", "total"):
        c = QuinticPHCurve.from_hermite(np.zeros(3), axis * length, axis * length,
                                        axis * length, selection=selection, energy=energy)
        assert c.total_energy()[0] == pytest.approx(0.0, abs=1e-15)
        assert c.bending_energy()[0] == pytest.approx(0.0, abs=1e-15)


def _plane_poses(n, seed, kind):
    """``kind`` 'S' (tip tangent turned back across the chord: an inflection), 'arc' (data of a
    circular arc of 0.3 .. 3 rad) in random planes (random rotations), base tangent along the
    rotated z."""
    rng = np.random.default_rng(seed)
    rot = Rotation.random(n, random_state=seed)
    out = []
    for i in range(n):
        if kind == "arc":
            ang, r = rng.uniform(0.3, 3.0), rng.uniform(60, 200)
            tip = r * np.array([1 - np.cos(ang), 0.0, np.sin(ang)])
            tt = np.array([np.sin(ang), 0.0, np.cos(ang)])
        else:
            tip = np.array([rng.uniform(20, 80), 0.0, rng.uniform(150, 250)])
            a = rng.uniform(0.3, 1.0)
            tt = np.array([-np.sin(a), 0.0, np.cos(a)])
        out.append((rot[i].apply(np.zeros(3)), rot[i].apply([0.0, 0.0, 1.0]), rot[i].apply(tip),
                    rot[i].apply(tt)))
    return out


@pytest.mark.parametrize("kind", ["S", "arc"])
@pytest.mark.parametrize("selection", ["cc", "zero", "min-energy"])
def test_plane_curves_in_any_plane_have_no_torsion(kind, selection):
    """S-curves (an inflection inside [0, 1]: there the torsion term is 0/0) and circular arcs,
    in random planes: the total energy is the bending energy by quad."""
    for pose in _plane_poses(3, seed=5, kind=kind):
        c = _curve(pose, selection=selection)
        assert _planarity(c)[0] < 1e-13
        ref = _quad_bending(c.control_points[0])
        assert c.total_energy()[0] == pytest.approx(ref, rel=1e-9)


def test_the_s_curves_do_inflect_inside_the_interval():
    """The S class has teeth: its curves inflect (|r' x r''| vanishes inside (0, 1))."""
    for pose in _plane_poses(3, seed=5, kind="S"):
        c = _curve(pose, selection="cc")
        bez = BezierCurve(c.control_points)
        t = np.linspace(0, 1, 2001)
        k = np.cross(bez.evaluate(t, 1)[0], bez.evaluate(t, 2)[0])
        normal = np.cross(bez.evaluate([0.0], 1)[0, 0], pose[2] - pose[0])
        sign = np.sign(k @ normal)
        assert np.any(sign[1:] != sign[:-1])


def test_a_helix_segment_has_the_helix_energy():
    """Hermite data of r(s) = (a cos s, a sin s, b s): the quintic's total energy by quad, and
    within 2 % of the helix's own (kappa^2 + tau^2) L = L / (a^2 + b^2) (constant torsion)."""
    a, b, s1 = 60.0, 20.0, 0.4

    def helix(s, nu=0):
        if nu == 0:
            return np.array([a * np.cos(s), a * np.sin(s), b * s])
        return s1 * np.array([-a * np.sin(s), a * np.cos(s), b])

    for selection in ("cc", "zero", "min-energy"):
        c = QuinticPHCurve.from_hermite(helix(0), helix(0, 1), helix(s1), helix(s1, 1),
                                        selection=selection, energy="total")
        ref = quad_total_energy(*c.preimage[0])
        assert c.total_energy()[0] == pytest.approx(ref, rel=1e-9)
        helix_energy = s1 * np.hypot(a, b) / (a * a + b * b)
        assert c.total_energy()[0] == pytest.approx(helix_energy, rel=2e-2)
        assert c.total_energy()[0] > c.bending_energy()[0] * 1.05  # the torsion counts


@pytest.mark.parametrize("tilt", [1e-8, 1e-6, 1e-4, 1e-3])
@pytest.mark.parametrize("pose", [S_POSE, C_POSE], ids=["S", "C"])
@pytest.mark.parametrize("selection", ["cc", "zero", "min-energy"])
def test_nearly_plane_curves_match_the_oracle(pose, tilt, selection):
    """Tilted out of the plane by 1e-8 .. 1e-3 rad. Nearly plane C-curves: r2 ~ conj(r1), two
    double poles that nearly coincide (their parts cancel): total barely above bending. Nearly
    plane S-curves: a root of z ~tilt off the real axis inside [0, 1], a torsion spike of
    energy ~ pi / (2 |Im r| sigma) (1e6 at 1e-8). The oracle's quad resolves a spike of width
    1e-8 to about 1e-8 (its graded breakpoints), hence 1e-7 there."""
    c = _curve(_tilted(pose, tilt), selection=selection, energy="total")
    ref = quad_total_energy(*c.preimage[0])
    rtol = 1e-7 if tilt < 1e-5 else 1e-9
    assert c.total_energy()[0] == pytest.approx(ref, rel=rtol)
    assert c.total_energy()[0] >= c.bending_energy()[0] * (1 - 1e-12)


def test_the_divided_differences_are_what_makes_nearly_plane_curves_right(monkeypatch):
    """Teeth: with the pairs of poles summed as plain differences (phi(u) - phi(v)) / (u - v)
    instead of the cancellation-free divided differences, the C pose at tilts 1e-10 .. 1e-6
    comes out off the oracle (3e-8) and below its bending energy (impossible)."""
    def plain(u, v, su, sv, lu, lv, sp):
        d = (lu / su - lv / sv) / (u - v)
        return d, np.abs(lu / su / (u - v)) + np.abs(lv / sv / (u - v))

    curves = [_curve(_tilted(C_POSE, tilt), selection="cc") for tilt in (1e-10, 1e-8, 1e-6)]
    good = np.array([c.total_energy()[0] for c in curves])
    bending = np.array([c.bending_energy()[0] for c in curves])
    monkeypatch.setattr(qt, "_divided_phi", plain)
    bad = np.array([c.total_energy()[0] for c in curves])
    refs = np.array([quad_total_energy(*c.preimage[0]) for c in curves])
    np.testing.assert_allclose(good, refs, rtol=1e-9)
    assert np.all(good >= bending * (1 - 1e-12))
    assert np.max(np.abs(bad / refs - 1)) > 1e-8
    assert np.any(bad < bending * (1 - 1e-12))


def _problem(pose):
    """The one-frame ``EnergyProblem`` of a pose (chord-scaled tangents, standard frame)."""
    from phshape.curves.quintic_closed_forms import standard_rotation

    base, bt, tip, tt = (np.asarray(v, dtype=float)[None] for v in pose)
    chord = np.linalg.norm(tip - base)
    ds = bt / np.linalg.norm(bt) * chord
    df = tt / np.linalg.norm(tt) * chord
    rot = standard_rotation(ds, df, tip - base, np.array([True]))
    tr = lambda v: np.einsum("nij,nj->ni", rot, v)  # noqa: E731
    return qe.EnergyProblem(tr(ds), tr(df), tr(tip - base), "total", np.array([-np.inf]),
                            np.array([np.inf]))


@pytest.mark.slow
def test_the_total_energy_search_finds_the_plane_minima():
    """Plane poses (the two of the issue, an S-curve and an arc in random planes): the search's
    curve is plane, its total energy (quad of its curvature term) is the minimum of the bending
    energy (a lower bound of the total energy everywhere), and no point of a dense 48 x 48 grid
    of the torus evaluated by the oracle (composite Gauss rule to rank, quad on the best 6) is
    lower."""
    from support.quintic_oracle import dense_total_energy

    poses = [S_POSE, C_POSE] + _plane_poses(1, seed=8, kind="S") + _plane_poses(1, seed=9,
                                                                                  kind="arc")
    g = (np.arange(48) + 0.5) * (2 * np.pi / 48)
    p0, p2 = (x.reshape(1, -1) for x in np.meshgrid(g, g, indexing="ij"))
    for pose in poses:
        ours = _curve(pose, energy="total")
        bend = _curve(pose, energy="bending")
        assert _planarity(ours)[0] < 1e-9
        e_ours = _quad_bending(ours.control_points[0])
        assert e_ours == pytest.approx(bend.bending_energy()[0], rel=1e-9)
        prob = _problem(pose)
        a0, a1, a2, _ = prob.preimage(p0, p2)
        rank = dense_total_energy(a0[0], a1[0], a2[0])
        best = min(quad_total_energy(a0[0, k], a1[0, k], a2[0, k], strict=False)
                   for k in np.argsort(rank)[:6])
        assert e_ours <= best * (1 + 1e-9)


def test_the_torsion_numerator_identity():
    """N = (r' x r'') . r''' (from the Bezier control points) = 4 (2 w_i |z|^2 + sigma
    Im(z' conj z)) (from the preimage: w = vect(A* A'), z = w_j + i w_k), the identity the
    closed form's principal parts rest on (docs/energy.md)."""
    from phshape.geometry.quaternion import qmul

    rng = np.random.default_rng(12)
    t = np.linspace(0.0, 1.0, 9)
    conj = np.array([1.0, -1.0, -1.0, -1.0])
    for a in rng.normal(size=(20, 3, 4)):
        # A(t), A'(t), A'' and w = vect(A* A'), w' = vect(A* A'') (A*' A' has no vector part)
        at = np.outer((1 - t) ** 2, a[0]) + np.outer(2 * (1 - t) * t, a[1]) + np.outer(t * t, a[2])
        dat = np.outer(-2 * (1 - t), a[0]) + np.outer(2 - 4 * t, a[1]) + np.outer(2 * t, a[2])
        ddat = np.tile(2 * a[0] - 4 * a[1] + 2 * a[2], (t.size, 1))
        w = np.array([qmul(x * conj, y) for x, y in zip(at, dat)])[:, 1:]
        dw = np.array([qmul(x * conj, y) for x, y in zip(at, ddat)])[:, 1:]
        sigma = np.sum(at * at, axis=1)
        z, dz = w[:, 1] + 1j * w[:, 2], dw[:, 1] + 1j * dw[:, 2]
        ident = 4 * (2 * w[:, 0] * np.abs(z) ** 2 + sigma * (dz * np.conj(z)).imag)
        # N from the derivatives of the Bezier curve with the same hodograph
        bez = BezierCurve(_cps_from_preimage(a)[None])
        d1, d2, d3 = (bez.evaluate(t, k)[0] for k in (1, 2, 3))
        n = np.einsum("ij,ij->i", np.cross(d1, d2), d3)
        np.testing.assert_allclose(ident, n, rtol=1e-10, atol=1e-10 * np.max(np.abs(n)))


def _cps_from_preimage(a):
    """Control points (6, 3) of the PH quintic with preimage ``a`` (3, 4), r(0) = 0."""
    from phshape.curves.quintic_closed_forms import hodograph_coefficients

    hod = hodograph_coefficients(a[0], a[1], a[2])
    return np.concatenate([np.zeros((1, 3)), np.cumsum(hod / 5.0, axis=0)])
