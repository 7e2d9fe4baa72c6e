"""phshape.curves: registry, generic Bezier numerics, analytic cases, oracles."""

import numpy as np
import pytest
from scipy.integrate import quad, solve_ivp
from scipy.optimize import minimize_scalar

from phshape.curves import (
    CURVE_FAMILIES,
    ArcCurve,
    BezierCurve,
    CubicBezierCurve,
    CubicPHCurve,
    HermiteCurve,
    QuinticPHCurve,
    get_family,
)
from phshape.errors import InputError

RNG = np.random.default_rng(11)


def _poses(n, rng=RNG):
    base = rng.normal(size=(n, 3)) * 10
    tip = base + rng.normal(size=(n, 3)) * 50 + [0, 0, 150]
    bt = rng.normal(size=(n, 3)) * 0.3 + [0, 0, 1]
    tt = rng.normal(size=(n, 3)) * 0.5 + [0, 0, 1]
    return base, bt, tip, tt


def test_registry_keys_and_unknown_name():
    assert list(CURVE_FAMILIES) == ["hermite", "bezier", "cubic-ph", "quintic-ph", "arc",
                                    "quintic-ph-length"]
    assert get_family("quintic-ph") is QuinticPHCurve
    with pytest.raises(InputError, match="hermite, bezier, cubic-ph, quintic-ph, arc, quintic-ph-l"):
        get_family("septic")


def test_hermite_matches_hermite_basis_and_bezier():
    ps, ds, pf, df = _poses(5)
    h = np.linspace(0, 1, 7)
    herm = HermiteCurve.from_hermite(ps, ds, pf, df)
    bez = CubicBezierCurve.from_hermite(ps, ds, pf, df)
    # thesis eq. 3.20, the Hermite basis
    h00, h10 = 2 * h**3 - 3 * h**2 + 1, h**3 - 2 * h**2 + h
    h01, h11 = -2 * h**3 + 3 * h**2, h**3 - h**2
    ref = (h00[None, :, None] * ps[:, None] + h10[None, :, None] * ds[:, None]
           + h01[None, :, None] * pf[:, None] + h11[None, :, None] * df[:, None])
    np.testing.assert_allclose(herm.evaluate(h), ref, atol=1e-12)
    np.testing.assert_array_equal(herm.control_points, bez.control_points)
    assert (herm.family, bez.family) == ("hermite", "bezier")


def _de_casteljau(cp, h):
    pts = [np.array(p, dtype=float) for p in cp]
    while len(pts) > 1:
        pts = [(1 - h) * a + h * b for a, b in zip(pts[:-1], pts[1:], strict=True)]
    return pts[0]


def test_generic_bezier_is_first_class():
    cp = RNG.normal(size=(3, 6, 3))
    cp[1, 2] = np.nan
    curve = BezierCurve(cp)
    assert curve.family == "bezier5"
    assert list(curve.status) == ["ok", "invalid-input", "ok"]
    h = np.array([0.0, 0.3, 0.77, 1.0])
    for f in (0, 2):
        for j, hj in enumerate(h):
            np.testing.assert_allclose(curve.evaluate(h)[f, j], _de_casteljau(cp[f], hj),
                                       atol=1e-13)
    # derivative vs central differences
    eps = 1e-6
    fd = (curve.evaluate(h[1:3] + eps) - curve.evaluate(h[1:3] - eps)) / (2 * eps)
    np.testing.assert_allclose(curve.evaluate(h[1:3], 1)[[0, 2]], fd[[0, 2]], atol=1e-7)
    length = curve.length()
    assert np.isnan(length[1])
    ref = quad(lambda t: np.linalg.norm(curve.evaluate([t], 1)[0, 0]), 0, 1, epsabs=1e-13)[0]
    assert length[0] == pytest.approx(ref, rel=1e-10)
    sub = curve.take([0, 2])
    assert sub.n_frames == 2 and sub.family == "bezier5"


def test_arc_analytic():
    # quarter circle of radius 50 in the x-z plane
    r = 50.0
    arc = ArcCurve.from_hermite([0, 0, 0], [0, 0, 1], [r, 0, r], [1, 0, 1])
    assert arc.status[0] == "ok"
    assert arc.radius[0] == pytest.approx(r)
    assert arc.length()[0] == pytest.approx(np.pi * r / 2)
    assert arc.bending_energy()[0] == pytest.approx(arc.length()[0] / r**2)
    h = np.linspace(0, 1, 9)
    pts = arc.evaluate(h)[0]
    np.testing.assert_allclose(np.linalg.norm(pts - [r, 0, 0], axis=1), r, atol=1e-12)
    np.testing.assert_allclose(arc.curvature(h)[0], 1 / r, rtol=1e-12)
    np.testing.assert_allclose(arc.torsion(h)[0], 0.0)
    # the arc's tip tangent is +x; the given one is 45 deg away
    assert arc.tip_tangent_miss_rad[0] == pytest.approx(np.pi / 4)
    # rational quadratic storage reproduces the arc
    cp, w = arc.control_points[0], arc.weights[0]
    t = 0.37
    b = np.array([(1 - t) ** 2, 2 * t * (1 - t), t**2]) * w
    pt = (b[:, None] * cp).sum(0) / b.sum()
    assert abs(np.linalg.norm(pt - [r, 0, 0]) - r) < 1e-12
    # generic quadrature of the numeric protocol agrees with the closed forms
    assert ArcCurve.__mro__[1].length(arc)[0] == pytest.approx(np.pi * r / 2, rel=1e-12)


def test_arc_straight_and_behind():
    arc = ArcCurve.from_hermite(np.zeros((2, 3)), [0, 0, 1], [[0, 0, 100], [0, 0, -5]],
                                [0, 0, 1])
    assert list(arc.status) == ["ok", "no-solution"]
    np.testing.assert_allclose(arc.evaluate([0.25])[0, 0], [0, 0, 25])
    assert arc.bending_energy()[0] == 0.0
    assert np.isnan(arc.length()[1])


# a family with a prescribed length (needs_length) has no straight solution of length = chord
# (tests/curves/test_quintic_length.py checks its limit L -> chord)
@pytest.mark.parametrize("family", [f for f, c in CURVE_FAMILIES.items()
                                    if not getattr(c, "needs_length", False)])
def test_straight_arm_every_family(family):
    cls = get_family(family)
    curve = cls.from_hermite([0, 0, 0], [0, 0, 1], [0, 0, 120], [0, 0, 1], tangent_scale="chord")
    assert curve.status[0] == "ok"
    h = np.linspace(0, 1, 11)
    pts = curve.evaluate(h)[0]
    np.testing.assert_allclose(pts[:, :2], 0.0, atol=1e-10)
    assert curve.length()[0] == pytest.approx(120.0, rel=1e-10)
    assert curve.bending_energy()[0] == pytest.approx(0.0, abs=1e-18)
    np.testing.assert_array_equal(curve.torsion(h)[0], 0.0)


def test_helix_curvature_and_torsion():
    # PH quintic (min-energy) on Hermite data of a helix r(s) = (a cos s, a sin s, b s):
    # kappa = a/(a^2+b^2), tau = b/(a^2+b^2). A short segment (0.4 rad) is approximated to O(h^4).
    a, b, s1 = 60.0, 20.0, 0.4

    def helix(s, nu=0):
        if nu == 0:
            return np.array([a * np.cos(s), a * np.sin(s), b * s])
        return s1 * np.array([-a * np.sin(s), a * np.cos(s), b])

    curve = QuinticPHCurve.from_hermite(helix(0), helix(0, 1), helix(s1), helix(s1, 1))
    h = np.linspace(0.1, 0.9, 5)
    kappa, tau = a / (a * a + b * b), b / (a * a + b * b)
    np.testing.assert_allclose(curve.curvature(h)[0], kappa, rtol=2e-3)
    np.testing.assert_allclose(curve.torsion(h)[0], tau, rtol=2e-2)
    assert curve.length()[0] == pytest.approx(s1 * np.hypot(a, b), rel=2e-5)


@pytest.mark.parametrize("family", ["quintic-ph", "hermite", "arc"])
def test_closest_point_against_dense_oracle(family):
    ps, ds, pf, df = _poses(4, np.random.default_rng(3))
    curve = get_family(family).from_hermite(ps, ds, pf, df, tangent_scale="chord")
    pts = pf[:, None, :] * RNG.uniform(-0.3, 1.3, size=(4, 6, 1)) + RNG.normal(size=(4, 6, 3)) * 20
    pts[1, 2] = np.nan
    res = curve.closest_point(pts)
    assert np.isnan(res.h[1, 2]) and np.isnan(res.distance[1, 2])
    hs = np.linspace(0, 1, 4001)
    for f in range(4):
        samples = curve.evaluate(hs)[f]
        for j in range(6):
            if f == 1 and j == 2:
                continue
            p = pts[f, j]
            k = np.argmin(np.linalg.norm(samples - p, axis=1))
            lo, hi = hs[max(k - 1, 0)], hs[min(k + 1, len(hs) - 1)]
            opt = minimize_scalar(
                lambda t, f=f, p=p: np.linalg.norm(curve.evaluate([t])[f, 0] - p),
                bounds=(lo, hi), method="bounded", options={"xatol": 1e-12})
            ref = min(opt.fun, np.linalg.norm(samples[0] - p), np.linalg.norm(samples[-1] - p))
            assert res.distance[f, j] == pytest.approx(ref, abs=1e-6)
            np.testing.assert_allclose(np.linalg.norm(res.point[f, j] - p), res.distance[f, j])


def _rmf_oracle(curve, frame, n0, h_out):
    def rhs(t, y):
        d1 = curve.evaluate([t], 1)[frame, 0]
        d2 = curve.evaluate([t], 2)[frame, 0]
        sp = np.linalg.norm(d1)
        tan = d1 / sp
        dtan = (d2 - np.dot(tan, d2) * tan) / sp
        return -np.dot(y, dtan) * tan  # RMF transport: n' = -(n . t') t

    sol = solve_ivp(rhs, (0, 1), n0, t_eval=h_out, rtol=1e-12, atol=1e-13, method="DOP853")
    return sol.y.T


@pytest.mark.parametrize("family", ["quintic-ph", "hermite"])
def test_rmf_against_ode_oracle(family):
    ps, ds, pf, df = _poses(2, np.random.default_rng(5))
    curve = get_family(family).from_hermite(ps, ds, pf, df, tangent_scale="chord")
    h = np.array([0.0, 0.2, 0.5, 0.9, 1.0])
    normal0 = np.array([[1.0, 0, 0], [0, 1.0, 0]])
    t, n1, n2 = curve.rmf(h, normal0)
    np.testing.assert_allclose(np.sum(t * n1, axis=-1), 0.0, atol=1e-12)
    np.testing.assert_allclose(n2, np.cross(t, n1), atol=1e-15)
    for f in range(2):
        t0 = t[f, 0]
        n0 = normal0[f] - np.dot(normal0[f], t0) * t0
        n0 /= np.linalg.norm(n0)
        ref = _rmf_oracle(curve, f, n0, h)
        ref /= np.linalg.norm(ref, axis=1, keepdims=True)
        ang = np.arctan2(np.linalg.norm(np.cross(ref, n1[f]), axis=1),
                         np.sum(ref * n1[f], axis=1))
        assert np.max(ang) < 1e-6


def test_batch_with_bad_frames_does_not_raise():
    ps, ds, pf, df = _poses(4)
    ds[1] = 0.0
    pf[2, 0] = np.nan
    for cls in CURVE_FAMILIES.values():
        kw = {"length": 400.0} if getattr(cls, "needs_length", False) else {}
        curve = cls.from_hermite(ps, ds, pf, df, **kw)
        assert list(curve.status[1:3]) == ["invalid-input", "invalid-input"]
        assert "base_tangent" in curve.reason[1] and "tip" in curve.reason[2]
        assert np.all(np.isnan(curve.control_points[1:3]))
        with np.errstate(invalid="ignore"):
            assert np.all(np.isnan(curve.length()[1:3]))
        single = cls.from_hermite(ps[3], ds[3], pf[3], df[3], **kw)
        np.testing.assert_allclose(curve.control_points[3], single.control_points[0], atol=1e-10)


def test_tangent_scale_policies():
    ps, ds, pf, df = _poses(3)
    chord = np.linalg.norm(pf - ps, axis=1)
    c = HermiteCurve.from_hermite(ps, ds, pf, df, tangent_scale="chord")
    np.testing.assert_allclose(np.linalg.norm(c.evaluate([0.0], 1)[:, 0], axis=1), chord)
    c = HermiteCurve.from_hermite(ps, ds, pf, df, tangent_scale="length", length=[1.0, 2.0, 3.0])
    np.testing.assert_allclose(np.linalg.norm(c.evaluate([1.0], 1)[:, 0], axis=1), [1, 2, 3])
    with pytest.raises(InputError, match="tangent_scale"):
        HermiteCurve.from_hermite(ps, ds, pf, df, tangent_scale="unit")
    with pytest.raises(InputError, match="tip"):
        HermiteCurve.from_hermite(ps, ds, np.zeros((3, 4)), df)


def test_cubic_ph_no_solution_and_pick_is_ph():
    curve = CubicPHCurve.from_hermite(np.zeros((3, 3)), [1, 0, 0],
                                      [[1, 1, 0], [5, 0, 0], [1, 0, 0]],
                                      [[1, 0, 0], [1, 0, 0], [-1, 0, 0]])
    assert list(curve.status) == ["no-solution", "ok", "no-solution"]
    np.testing.assert_allclose(curve.control_points[1, :, 0], [0, 5 / 3, 10 / 3, 5])
    # random data: every ok frame is PH (|r'|^2 is the square of a quadratic: sigma fits)
    ps, ds, pf, df = _poses(200, np.random.default_rng(2))
    curve = CubicPHCurve.from_hermite(ps, ds, pf, df)
    ok = curve.ok
    assert 0 < ok.sum() < 200
    h = np.linspace(0, 1, 9)
    speed = curve.speed(h)[ok]
    for row in speed:
        coef = np.polyfit(h, row, 2)
        np.testing.assert_allclose(np.polyval(coef, h), row, rtol=1e-7)


@pytest.mark.parametrize("delta", [+0.001, -0.01])
def test_quintic_length_bounds(delta):
    # case 1: L(beta) ranges over about [1.80, 1.8254] (PH_MATH §8); the free optimum has 1.8233
    data = ([0, 0, 0], [1, 0, 1], [1, 1, 1], [0, 1, 1])
    free = QuinticPHCurve.from_hermite(*data)
    target = free.length()[0] + delta
    opts = {"min_length": target} if delta > 0 else {"max_length": target}
    bound = QuinticPHCurve.from_hermite(*data, **opts)
    assert bound.status[0] == "ok"
    if delta > 0:
        assert bound.length()[0] >= target - 1e-9
    else:
        assert bound.length()[0] <= target + 1e-9
    assert bound.bending_energy()[0] > free.bending_energy()[0]
    assert bound.length()[0] == pytest.approx(target, abs=1e-9)  # the bound is active
    # oracle: dense scan of the torus (one vectorised call), feasible points only
    a, b = np.meshgrid(np.linspace(0, 2 * np.pi, 121), np.linspace(-np.pi, np.pi, 401))
    a, b = a.ravel(), b.ravel()
    rep = [np.tile(np.asarray(v, dtype=float), (a.size, 1)) for v in data]
    scan = QuinticPHCurve.from_hermite(*rep, phi0=a - b / 2, phi2=a + b / 2)
    ln = scan.length()
    feas = (ln >= target) if delta > 0 else (ln <= target)
    best = np.min(scan.bending_energy(16)[feas])
    assert bound.bending_energy()[0] <= best * (1 + 1e-6)
    impossible = QuinticPHCurve.from_hermite(*data, min_length=10.0)
    assert impossible.status[0] == "no-solution"
    assert np.all(np.isnan(impossible.control_points))


def test_quintic_total_energy_selection_not_above_bending_choice_in_total():
    data = _poses(3, np.random.default_rng(9))
    eb = QuinticPHCurve.from_hermite(*data, tangent_scale="chord")
    et = QuinticPHCurve.from_hermite(*data, tangent_scale="chord", energy="total")
    assert np.all(et.total_energy() <= eb.total_energy() * (1 + 1e-9))
    assert np.all(eb.bending_energy() <= et.bending_energy() * (1 + 1e-9))
