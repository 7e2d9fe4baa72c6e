"""Correctness of the analytic min-energy search of the quintic PH (no timings here).

The search (``phshape.curves.quintic_ph._min_energy_bending``) uses exact gradients and Hessians
of the bending energy (``_bending_jets``) and a structured coarse grid (``_grid_bending``); these
tests pin them to the plain energy evaluation and check the optimality of the result.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import minimize
from support.poses import cbha_poses

from phshape.curves import QuinticPHCurve
from phshape.curves import quintic_energy as qp
from phshape.geometry.frames import rotation_to_x


def _poses(n, seed=0):
    return cbha_poses(n, seed)


def _awkward(n, seed=1):
    """Random data with very unequal end speeds (peaked integrands)."""
    rng = np.random.default_rng(seed)
    ps = rng.normal(size=(n, 3))
    pf = ps + rng.normal(size=(n, 3)) * rng.uniform(0.1, 3, (n, 1))
    ds = rng.normal(size=(n, 3)) * rng.uniform(0.05, 4, (n, 1))
    df = rng.normal(size=(n, 3)) * rng.uniform(0.05, 4, (n, 1))
    return ps, ds, pf, df


def _problem(ps, ds, pf, df, lmin=None, lmax=None):
    rot = rotation_to_x(ds + df)
    tr = lambda v: np.einsum("nij,nj->ni", rot, v)  # noqa: E731
    n = ps.shape[0]
    lmin = np.full(n, -np.inf) if lmin is None else lmin
    lmax = np.full(n, np.inf) if lmax is None else lmax
    return qp.EnergyProblem(tr(ds), tr(df), tr(pf - ps), "bending", lmin, lmax)


def _chord(ps, ds, pf, df):
    c = np.linalg.norm(pf - ps, axis=1, keepdims=True)
    return ps, ds * c, pf, df * c


@pytest.mark.parametrize("n_nodes", [8, 20])
def test_jets_match_energy_and_central_differences(n_nodes):
    prob = _problem(*_chord(*_poses(40)))
    rng = np.random.default_rng(3)
    p0, p2 = rng.uniform(0, 2 * np.pi, 40), rng.uniform(0, 2 * np.pi, 40)
    jet = qp.Pairs(prob, np.arange(40)).jets(p0, p2, n_nodes)
    f = lambda a, b: prob(a[:, None], b[:, None], n_nodes)[:, 0]  # noqa: E731
    np.testing.assert_allclose(jet[0], f(p0, p2), rtol=1e-12)
    h = 1e-5
    scale = np.abs(jet[0])
    g0 = (f(p0 + h, p2) - f(p0 - h, p2)) / (2 * h)
    g2 = (f(p0, p2 + h) - f(p0, p2 - h)) / (2 * h)
    h = 1e-3
    # fourth-order central differences for the Hessian
    def d2(da, db):
        return (-f(p0 + 2 * da, p2 + 2 * db) + 16 * f(p0 + da, p2 + db) - 30 * f(p0, p2)
                + 16 * f(p0 - da, p2 - db) - f(p0 - 2 * da, p2 - 2 * db)) / (12 * h * h)
    h00, h22 = d2(h, 0.0), d2(0.0, h)
    hpp = d2(h, h)  # second derivative along (1, 1): h00 + 2 h02 + h22
    h02 = 0.5 * (hpp - h00 - h22)
    # the energy varies strongly over the torus: compare with a tolerance relative to E
    for got, want in ((jet[1], g0), (jet[2], g2), (jet[3], h00), (jet[4], h02), (jet[5], h22)):
        assert np.median(np.abs(got - want) / scale) < 1e-6
        assert np.all(np.abs(got - want) <= 1e-3 * (scale + np.abs(want)))


def test_structured_grid_equals_plain_evaluation():
    prob = _problem(*_chord(*_poses(30)))
    g0, g2, e = qp.grid_bending(prob, n_nodes=6)
    np.testing.assert_allclose(e, prob(g0, g2, 6), rtol=1e-11)
    # the grid is the usual GRID x GRID grid of (phi0, phi2) at half-integer steps
    h = 2 * np.pi / qp.GRID
    k0 = np.mod(g0[0] / h - 0.5, qp.GRID)
    k2 = np.mod(g2[0] / h - 0.5, qp.GRID)
    np.testing.assert_allclose(k0, np.round(k0), atol=1e-9)
    assert len({(round(a) % qp.GRID, round(b) % qp.GRID) for a, b in zip(k0, k2)}) == qp.GRID**2


def test_structured_grid_bounds():
    data = _chord(*_poses(20))
    prob0 = _problem(*data)
    g0, g2, _ = qp.grid_bending(prob0)
    ln = prob0.length(g0, g2)
    lmax = np.median(ln, axis=1)
    prob = _problem(*data, lmax=lmax)
    _, _, e = qp.grid_bending(prob)
    assert np.all(np.isinf(e) == (ln > lmax[:, None] * (1 + 1e-12)))


@pytest.mark.parametrize("kind", ["cbha", "awkward"])
def test_min_energy_is_a_polished_minimum(kind):
    data = _chord(*_poses(200)) if kind == "cbha" else _awkward(200)
    curve = QuinticPHCurve.from_hermite(*data)
    cc = QuinticPHCurve.from_hermite(*data, selection="cc")
    ok = curve.status == "ok"
    assert np.all(curve.bending_energy()[ok] <= cc.bending_energy()[ok] * (1 + 1e-12))
    prob = _problem(*data)
    jet = qp.Pairs(prob, np.arange(200)).jets(curve.phi0, curve.phi2, qp.POLISH_NODES)
    use = ok & (curve.bending_energy() < cc.bending_energy())  # not replaced by CC
    g = np.hypot(jet[1], jet[2])[use] / jet[0][use]
    assert np.all(g < 1e-7)
    assert np.median(g) < 1e-11
    # a local minimum: positive definite Hessian
    det = jet[3] * jet[5] - jet[4] ** 2
    assert np.all((det > 0) & (jet[3] > 0))


def test_min_energy_matches_dense_grid_plus_polish_oracle():
    data = _chord(*_poses(6, seed=4))
    curve = QuinticPHCurve.from_hermite(*data)
    e = curve.bending_energy()
    for i in range(6):
        prob = _problem(*(x[i:i + 1] for x in data))
        g = np.linspace(0, 2 * np.pi, 48, endpoint=False)
        a, b = np.meshgrid(g, g, indexing="ij")
        eg = prob(a.reshape(1, -1), b.reshape(1, -1), 32)[0]
        f = lambda x, prob=prob: prob(np.array([[x[0]]]), np.array([[x[1]]]), 64)[0, 0]  # noqa: E731
        best = min(minimize(f, [a.ravel()[k], b.ravel()[k]], method="Nelder-Mead",
                            options={"xatol": 1e-10, "fatol": 1e-16, "maxiter": 4000}).fun
                   for k in np.argsort(eg)[:3])
        assert e[i] <= best * (1 + 1e-9)


def test_min_energy_angles_are_smooth_in_the_pose():
    """The polished angles are a smooth function of the data (PH-FKM differentiates them)."""
    ps, ds, pf, df = _poses(50, seed=2)
    off = np.array([1e-5, 3e-6, -5e-6])
    r = [QuinticPHCurve.from_hermite(ps, ds, pf + k * off, df, tangent_scale="chord")
         for k in (-1, 0, 1)]
    for name in ("phi0", "phi2"):
        p = np.unwrap(np.stack([getattr(c, name) for c in r]), axis=0)
        assert np.max(np.abs(p[0] - 2 * p[1] + p[2])) < 1e-9
        assert np.max(np.abs(p[2] - p[0])) < 1e-4


def test_min_energy_block_and_single_frame_agree():
    data = _chord(*_poses(12, seed=5))
    batch = QuinticPHCurve.from_hermite(*data)
    for i in range(0, 12, 3):
        one = QuinticPHCurve.from_hermite(*(x[i] for x in data))
        np.testing.assert_allclose(one.control_points[0], batch.control_points[i], atol=1e-9)


def test_min_energy_length_bounds_respected():
    data = _chord(*_poses(60, seed=6))
    free = QuinticPHCurve.from_hermite(*data)
    lmax = free.length() * 0.999
    lmin = free.length() * 1.001
    for kw in ({"max_length": lmax}, {"min_length": lmin}):
        c = QuinticPHCurve.from_hermite(*data, **kw)
        ok = c.status == "ok"
        assert ok.any()
        ln = c.length()[ok]
        if "max_length" in kw:
            assert np.all(ln <= lmax[ok] * (1 + 1e-9))
        else:
            assert np.all(ln >= lmin[ok] * (1 - 1e-9))
        assert np.all(c.bending_energy()[ok] >= free.bending_energy()[ok] * (1 - 1e-12))


def test_single_precision_grid_ranks_like_the_double_precision_grid():
    """The search ranks its coarse grid in float32 (``GRID_DTYPE``): near each frame's best grid
    point the energies agree to 1e-5 (elsewhere, where sigma nearly vanishes, to 1e-4), and the
    best grid point is the same wherever the best two are not tied within that."""
    prob = _problem(*_chord(*_poses(300, seed=8)))
    _, _, e64 = qp.grid_bending(prob)
    _, _, e32 = qp.grid_bending(prob, dtype=np.float32)
    np.testing.assert_allclose(e32, e64, rtol=1e-4)
    low = e64 <= 2.0 * e64.min(axis=1, keepdims=True)
    np.testing.assert_allclose(e32[low], e64[low], rtol=1e-5)
    top2 = np.sort(e64, axis=1)[:, :2]
    clear = top2[:, 1] > top2[:, 0] * (1 + 1e-4)
    assert clear.mean() > 0.9
    assert np.all(np.argmin(e32, axis=1)[clear] == np.argmin(e64, axis=1)[clear])
