"""quintic-ph-length: PH quintics through G1 data with a prescribed arc length (Farouki 2019).

Oracles that share no numerics with the family: the arc length by adaptive quadrature of
|r'(t)| from the Bezier control points (not the PH polynomial integral), the interpolation
conditions, the PH property (|r'| a quartic polynomial, checked by a least-squares fit), and a
dense search over the free angles (72 x 72) polished by Nelder-Mead on the adaptive-quadrature
bending energy of the control points.
"""

from math import comb

import numpy as np
import pytest
from scipy.integrate import quad
from scipy.optimize import minimize
from scipy.spatial.transform import Rotation

from phshape.curves import QuinticPHCurve, get_family
from phshape.curves.quintic_length import QuinticLengthCurve
from phshape.errors import InputError


def _bez(cp, t, nu=0):
    """Bezier point/derivative by the Bernstein sum (independent of phshape.geometry)."""
    cp = np.asarray(cp, dtype=float)
    k = cp.shape[0] - 1
    for _ in range(nu):
        cp = k * (cp[1:] - cp[:-1])
        k -= 1
    return sum(comb(k, i) * (1 - t) ** (k - i) * t**i * cp[i] for i in range(k + 1))


def _quad_length(cp):
    return quad(lambda t: np.linalg.norm(_bez(cp, t, 1)), 0, 1, epsabs=0, epsrel=1e-12,
                limit=200)[0]


def _quad_energy(cp):
    def f(t):
        d1, d2 = _bez(cp, t, 1), _bez(cp, t, 2)
        return np.linalg.norm(np.cross(d1, d2)) ** 2 / np.linalg.norm(d1) ** 5

    return quad(f, 0, 1, epsabs=0, epsrel=1e-11, limit=200)[0]


def _poses(n, seed=3):
    rng = np.random.default_rng(seed)
    base = rng.normal(size=(n, 3)) * 5
    tip = base + rng.normal(size=(n, 3)) * 50 + [0, 0, 150]
    bt = rng.normal(size=(n, 3)) * 0.3 + [0, 0, 1]
    tt = rng.normal(size=(n, 3)) * 0.6 + [0, 0, 1]
    chord = np.linalg.norm(tip - base, axis=1)
    return base, bt, tip, tt, chord * rng.uniform(1.005, 2.0, n)


def test_registered_and_declares_length():
    assert get_family("quintic-ph-length") is QuinticLengthCurve
    assert QuinticLengthCurve.needs_length is True
    assert not getattr(QuinticPHCurve, "needs_length", False)


def test_length_interpolation_and_ph_property():
    ps, ds, pf, df, L = _poses(8)
    c = QuinticLengthCurve.from_hermite(ps, ds, pf, df, length=L)
    assert list(c.status) == ["ok"] * 8
    h = np.linspace(0, 1, 41)
    for i in range(8):
        cp = c.control_points[i]
        assert _quad_length(cp) == pytest.approx(L[i], rel=1e-10)
        np.testing.assert_allclose(_bez(cp, 0.0), ps[i], atol=1e-9)
        np.testing.assert_allclose(_bez(cp, 1.0), pf[i], atol=1e-9)
        d0, d1 = _bez(cp, 0.0, 1), _bez(cp, 1.0, 1)
        ti, tf = ds[i] / np.linalg.norm(ds[i]), df[i] / np.linalg.norm(df[i])
        np.testing.assert_allclose(d0, c.end_speed[i] * ti, rtol=1e-10, atol=1e-9)
        np.testing.assert_allclose(d1, c.end_speed[i] * tf, rtol=1e-10, atol=1e-9)
        # PH: |r'(t)| is a polynomial of degree 4 (a general quintic's speed is not)
        sp = np.array([np.linalg.norm(_bez(cp, t, 1)) for t in h])
        coef = np.polynomial.polynomial.polyfit(h, sp, 4)
        resid = sp - np.polynomial.polynomial.polyval(h, coef)
        assert np.max(np.abs(resid)) < 1e-9 * np.max(sp)
    np.testing.assert_allclose(c.length(), L, rtol=1e-11)


def test_least_energy_against_dense_search():
    ps, ds, pf, df, L = _poses(3, seed=11)
    c = QuinticLengthCurve.from_hermite(ps, ds, pf, df, length=L)
    g = np.arange(72) * (2 * np.pi / 72)
    p0, p2 = (a.ravel() for a in np.meshgrid(g, g, indexing="ij"))
    m = p0.size
    for i in range(3):
        rep = [np.broadcast_to(a[i], (m, 3)) for a in (ps, ds, pf, df)]
        grid = QuinticLengthCurve.from_hermite(*rep, length=np.full(m, L[i]), phi0=p0, phi2=p2)
        e = grid.bending_energy(64)
        j = int(np.nanargmin(e))

        def energy(x, i=i, rep=rep):
            one = QuinticLengthCurve.from_hermite(*(r[:1] for r in rep), length=L[i:i + 1],
                                                  phi0=x[0], phi2=x[1])
            return _quad_energy(one.control_points[0])

        res = minimize(energy, [p0[j], p2[j]], method="Nelder-Mead",
                       options={"xatol": 1e-7, "fatol": 1e-13, "maxiter": 400})
        ours = _quad_energy(c.control_points[i])
        assert ours <= res.fun * (1 + 1e-7)
        assert ours == pytest.approx(res.fun, rel=1e-6)
        assert c.bending_energy()[i] == pytest.approx(ours, rel=1e-9)


def test_no_solution_and_bad_input():
    z = np.zeros((5, 3))
    e = np.tile([0.0, 0.0, 1.0], (5, 1))
    c = QuinticLengthCurve.from_hermite(z, e, 100 * e, e, length=[99.0, 100.0, 101.0, -1.0,
                                                                    np.nan])
    assert list(c.status) == ["no-solution", "no-solution", "ok", "invalid-input",
                              "invalid-input"]
    assert "chord" in c.reason[0] and "length" in c.reason[3]
    assert np.all(np.isnan(c.control_points[[0, 1, 3, 4]]))
    assert c.length()[2] == pytest.approx(101.0, rel=1e-10)
    with pytest.raises(InputError, match="length"):
        QuinticLengthCurve.from_hermite(z, e, 100 * e, e)
    with pytest.raises(InputError, match="min-energy"):
        QuinticLengthCurve.from_hermite(z, e, 100 * e, e, length=120.0, selection="cc")
    with pytest.raises(InputError, match="bending"):
        QuinticLengthCurve.from_hermite(z, e, 100 * e, e, length=120.0, energy="total")
    with pytest.raises(InputError, match="min_length"):
        QuinticLengthCurve.from_hermite(z, e, 100 * e, e, length=120.0, max_length=130.0)


def test_straight_limit():
    # L -> chord on straight data: the curve tends to the segment, its energy to 0
    c = QuinticLengthCurve.from_hermite(np.zeros((3, 3)), np.tile([0, 0, 1.0], (3, 1)),
                                        np.tile([0, 0, 120.0], (3, 1)),
                                        np.tile([0, 0, 1.0], (3, 1)),
                                        length=120.0 + np.array([1e-1, 1e-2, 1e-4]))
    e = c.bending_energy()
    off = np.max(np.abs(c.evaluate(np.linspace(0, 1, 101))[..., :2]), axis=(1, 2))
    assert np.all(np.diff(e) < 0) and e[-1] < 1e-4
    assert off[-1] < 0.1 and np.all(np.diff(off) < 0)


def test_batch_equals_single_and_rotation_invariant():
    ps, ds, pf, df, L = _poses(5, seed=7)
    c = QuinticLengthCurve.from_hermite(ps, ds, pf, df, length=L)
    one = QuinticLengthCurve.from_hermite(ps[2], ds[2], pf[2], df[2], length=L[2])
    np.testing.assert_allclose(one.control_points[0], c.control_points[2], atol=1e-8)
    rot = Rotation.from_rotvec([0.3, -1.1, 0.7])
    r = QuinticLengthCurve.from_hermite(rot.apply(ps), rot.apply(ds), rot.apply(pf),
                                        rot.apply(df), length=L)
    np.testing.assert_allclose(r.bending_energy(), c.bending_energy(), rtol=1e-8)
    np.testing.assert_allclose(r.length(), L, rtol=1e-11)
    pts = c.evaluate(np.linspace(0, 1, 9))
    np.testing.assert_allclose(r.evaluate(np.linspace(0, 1, 9)),
                               rot.apply(pts.reshape(-1, 3)).reshape(pts.shape), atol=1e-6)


def test_pipeline_passes_the_length_whatever_the_tangent_scale(tmp_path):
    # compare-curves / reconstruct build a needs_length family with the per-frame length of
    # --tangent-scale length (potentiometer mean, else nominal), also under the default "chord"
    from support.takes import DATA, cut_take

    from phshape.pipeline.common import CurveOptions, build_curves, load_take
    from phshape.take.config import load_config

    folder = cut_take(DATA / "tdcr3x4_trajectory", tmp_path / "t", 12)
    cfg = load_config(folder / "config.toml")
    take = load_take(folder / "take.csv", cfg)
    fc = build_curves("quintic-ph-length", take, cfg, CurveOptions(tangent_scale="chord"))
    ok = fc.curve.status == "ok"
    assert ok.sum() >= 10
    lt = np.asarray(take.poses.lengths_total, dtype=float)[fc.index]
    want = np.nanmean(lt, axis=1)
    assert np.all(np.isfinite(want))
    np.testing.assert_allclose(fc.curve.length()[ok], want[ok], rtol=1e-10)
    assert np.all(want > 1.01 * np.linalg.norm(take.poses.tip - take.poses.base, axis=1)[fc.index])
