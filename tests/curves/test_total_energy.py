"""The total energy of the quintic PH and its min-energy search, against an independent oracle.

The oracle (``support.quintic_oracle``) is scipy's adaptive quadrature of the textbook integrand
with ``points=`` at the near-roots of |r' x r''|^2 and |r'|^2, and a grid-and-polish search on
it; it shares no numerics with ``quintic_energy.total_energy`` (closed-form pole parts).
"""

from __future__ import annotations

import numpy as np
import pytest
from support.poses import cbha_poses
from support.quintic_oracle import oracle_min_total, quad_total_energy

from phshape.curves import BezierCurve, QuinticPHCurve
from phshape.curves import quintic_energy as qe
from phshape.curves.quintic_closed_forms import hodograph_coefficients, sigma_coefficients
from phshape.geometry.frames import rotation_to_x
from phshape.geometry.quaternion import cf_conj_mul


def _poses(n, seed=0):
    return cbha_poses(n, seed, chord_scaled=True)


def _problem(ps, ds, pf, df):
    rot = rotation_to_x(ds + df)
    tr = lambda v: np.einsum("nij,nj->ni", rot, v)  # noqa: E731
    n = ps.shape[0]
    return qe.EnergyProblem(tr(ds), tr(df), tr(pf - ps), "total", np.full(n, -np.inf),
                            np.full(n, np.inf))


def _random_curves(n, seed):
    """Preimages at random angles on the torus (what a search visits), shape (n, 4) each."""
    prob = _problem(*_poses(n, seed=seed))
    rng = np.random.default_rng(seed + 100)
    p0, p2 = rng.uniform(0, 2 * np.pi, (n, 1)), rng.uniform(0, 2 * np.pi, (n, 1))
    a0, a1, a2, _ = prob.preimage(p0, p2)
    return a0[:, 0], a1[:, 0], a2[:, 0]


@pytest.fixture(scope="module")
def visited():
    """80 curves at random angles with their quad energies."""
    a0, a1, a2 = _random_curves(80, seed=3)
    ref = np.array([quad_total_energy(a0[i], a1[i], a2[i]) for i in range(a0.shape[0])])
    return a0, a1, a2, ref


@pytest.mark.slow
@pytest.mark.parametrize("closed", [True, False])
@pytest.mark.parametrize("n_nodes", [qe.TOTAL_NODES, 20, 64])
def test_total_energy_matches_adaptive_quadrature_on_every_visited_curve(visited, n_nodes,
                                                                          closed):
    a0, a1, a2, ref = visited
    got = qe.total_energy(a0, a1, a2, n_nodes, closed=closed)
    assert np.all(np.isfinite(ref))
    np.testing.assert_allclose(got, ref, rtol=1e-9)


@pytest.mark.slow
def test_the_node_free_energy_is_the_energy_where_it_says_so(visited):
    """The integrand is a proper rational function: the sum of its principal parts' closed-form
    integrals is the energy, no nodes. Where its own test says accurate (nearly every visited
    curve) it matches quad to 1e-9, and it is the same number as the rule path's to 1e-10."""
    a0, a1, a2, ref = visited
    e, ok = qe.closed_total_energy(a0, a1, a2)
    assert np.mean(ok) >= 0.95
    np.testing.assert_allclose(e[ok], ref[ok], rtol=1e-9)
    ruled = qe.total_energy(a0, a1, a2, qe.FINAL_NODES, closed=False)
    np.testing.assert_allclose(e[ok], ruled[ok], rtol=1e-10)


@pytest.mark.slow
def test_a_fixed_rule_misses_the_spikes_the_exact_energy_sees(visited):
    """The test has teeth: on the same curves a plain 64-node Gauss rule is off by far more than
    1 % somewhere (torsion spikes, slow curves)."""
    a0, a1, a2, ref = visited
    hod = hodograph_coefficients(a0, a1, a2)
    cps = np.concatenate([np.zeros((a0.shape[0], 1, 3)), np.cumsum(hod / 5.0, axis=1)], axis=1)
    plain = BezierCurve(cps).total_energy(64)
    assert np.max(np.abs(plain / ref - 1)) > 0.05


def test_reported_total_energy_is_exact():
    data = _poses(8, seed=7)
    for energy in ("bending", "total"):
        curve = QuinticPHCurve.from_hermite(*data, energy=energy)
        ref = np.array([quad_total_energy(*curve.preimage[i]) for i in range(8)])
        np.testing.assert_allclose(curve.total_energy(), ref, rtol=1e-9)


def test_total_energy_of_a_plane_curve_is_the_bending_energy():
    # planar data: no torsion anywhere, poles with vanishing parts must contribute nothing
    curve = QuinticPHCurve.from_hermite([0, 0, 0], [0, 0, 1.5], [0.5, 0.5, 2], [0, 0, 1.5],
                                        selection="cc")
    assert curve.total_energy()[0] == pytest.approx(curve.bending_energy()[0], rel=1e-9)


@pytest.mark.slow
def test_total_min_energy_is_the_global_minimum_of_the_oracle():
    """20+ CBHA-like poses: the returned curve, re-evaluated by adaptive quadrature, is within
    1 % of the oracle's grid-and-polish minimum everywhere and within 1e-6 on nearly all."""
    n = 20
    data = _poses(n, seed=11)
    curve = QuinticPHCurve.from_hermite(*data, energy="total")
    cc = QuinticPHCurve.from_hermite(*data, selection="cc")
    ours = np.array([quad_total_energy(*curve.preimage[i]) for i in range(n)])
    oracle = np.array([oracle_min_total(_problem(*(x[i:i + 1] for x in data)))[0]
                       for i in range(n)])
    rel = ours / oracle - 1
    assert np.all(rel <= 0.01), rel
    assert np.mean(rel <= 1e-6) >= 0.95, rel
    assert np.all(curve.total_energy() <= cc.total_energy() * (1 + 1e-12))


def _valley_curves(n, seed, scatter=0.0):
    """Preimages at the analytic valley points (an inflection just outside [0, 1]), moved by
    normal noise of ``scatter`` rad (roots of z from real to rounding to well off the axis)."""
    prob = _problem(*_poses(n, seed=seed))
    v0, v2 = qe.valley_points(prob)
    i, k = np.nonzero(np.isfinite(v0))
    d = np.random.default_rng(seed).normal(size=(2, i.size)) * scatter
    a0, a1, a2, _ = prob.subset(i).preimage((v0[i, k] + d[0])[:, None],
                                            (v2[i, k] + d[1])[:, None])
    return a0[:, 0], a1[:, 0], a2[:, 0]


def _z_roots(a0, a1, a2):
    """Roots (n, 2) of z = w_j + i w_k, w = vect(A* A') = 2[(1-t)^2 M01 + t(1-t) M02 + t^2 M12]
    (M_ij = vect(Ai* Aj)), by ``np.roots``, for preimages (n, 4)."""
    def zc(x, y):
        m = cf_conj_mul(x.T, y.T)
        return m[2] + 1j * m[3]
    z01, z02, z12 = zc(a0, a1), zc(a0, a2), zc(a1, a2)
    coef = np.stack([z01 - z02 + z12, z02 - 2 * z01, z01], axis=1)  # t^2, t, 1
    return np.array([np.roots(c) for c in coef])


@pytest.mark.slow
def test_total_energy_is_right_on_the_valleys():
    """On the valleys a root of z is (nearly) real outside [0, 1]: the principal parts at it and
    at its conjugate nearly cancel. They are summed as one divided difference of
    log((x - 1)/x) / sigma(x) (no cancellation), so the node-free energy and the rule path
    match quad to 1e-9 on and around the valleys (before: a series in Im(p)^2 and a graded
    rule; while ``log(1-p) - log(-p)`` was two logs, their branch cuts on points where the root
    is real to rounding, as Newton reaches them, made it 10-100 % off, even negative)."""
    for scatter in (1e-6, 1e-3, 1e-2):
        b0, b1, b2 = _valley_curves(8, seed=22, scatter=scatter)
        ref = np.array([quad_total_energy(b0[i], b1[i], b2[i]) for i in range(b0.shape[0])])
        np.testing.assert_allclose(qe.total_energy(b0, b1, b2, qe.TOTAL_NODES), ref, rtol=1e-9)
        e, ok = qe.closed_total_energy(b0, b1, b2)
        assert np.mean(ok) >= 0.9
        np.testing.assert_allclose(e[ok], ref[ok], rtol=1e-9)
    a0, a1, a2 = _valley_curves(12, seed=21)
    assert a0.shape[0] >= 20
    # the sample has nearly real roots beyond each end
    r = _z_roots(a0, a1, a2)
    real = np.abs(r.imag) < 1e-3 * np.abs(r.real - 0.5)
    assert np.any(real & (r.real < 0)) and np.any(real & (r.real > 1))
    ref = np.array([quad_total_energy(a0[i], a1[i], a2[i]) for i in range(a0.shape[0])])
    for n_nodes in (qe.TOTAL_NODES, qe.FINAL_NODES):
        np.testing.assert_allclose(qe.total_energy(a0, a1, a2, n_nodes), ref, rtol=1e-9)
        np.testing.assert_allclose(qe.total_energy(a0, a1, a2, n_nodes, closed=False), ref,
                                   rtol=1e-9)
    e, ok = qe.closed_total_energy(a0, a1, a2)
    assert np.mean(ok) >= 0.9
    np.testing.assert_allclose(e[ok], ref[ok], rtol=1e-9)


@pytest.mark.slow
def test_total_min_energy_finds_the_valley_minima():
    """Poses of seed 0 where the search of 761c247 (grid and seeds only) stopped in a wider cell:
    by quad its curves had 0.0357, 0.0254, 0.0216, 0.0232 against 0.0236, 0.0182, 0.0023,
    0.0076 at the valley minima. The returned curve must be at or below the oracle's minimum
    and a local minimum of the quad energy."""
    data = tuple(x[[150, 452, 1384, 1458]] for x in _poses(1500, seed=0))
    curve = QuinticPHCurve.from_hermite(*data, energy="total")
    for i in range(4):
        prob = _problem(*(x[i:i + 1] for x in data))
        ours = quad_total_energy(*curve.preimage[i])
        assert ours <= oracle_min_total(prob)[0] * (1 + 1e-6)
        for d0, d2 in ((1e-4, 0.0), (0.0, 1e-4), (1e-4, 1e-4), (1e-4, -1e-4)):
            for sgn in (-1.0, 1.0):
                a0, a1, a2, _ = prob.preimage(np.array([[curve.phi0[i] + sgn * d0]]),
                                              np.array([[curve.phi2[i] + sgn * d2]]))
                assert quad_total_energy(a0[0, 0], a1[0, 0], a2[0, 0]) >= ours * (1 - 1e-12)


def test_speed_roots_far_from_the_interval_are_found_for_every_rule():
    """A CC curve whose speed quartic has its roots far from [0, 1] (3.27 +- 0.58i,
    -1.13 +- 1.40i): Newton from the node of least speed stalled near the real axis for the
    64-node rule, a "pole" was subtracted inside [0, 1] and the energy came out as 0.28 (and
    -0.19 via QuinticPHCurve.total_energy) instead of 0.00437 (scipy quad)."""
    a = np.array([[0.23759716443628692, 8.164778900616232, -0.23759716443628665, 8.164778900616232],
                  [1.7604933795870654, 9.526320968520597, 1.4588698311553117, 7.247871548311117],
                  [2.533318270477324, 9.34074998289718, 2.441378309067713, 5.8148511646024215]])
    ref = quad_total_energy(*a)
    for n in (20, 32, 64, 128):
        got = qe.total_energy(a[None, 0], a[None, 1], a[None, 2], n, closed=False)[0]
        assert got == pytest.approx(ref, rel=1e-9), n
    e, ok = qe.closed_total_energy(a[None, 0], a[None, 1], a[None, 2])
    assert ok[0] and e[0] == pytest.approx(ref, rel=1e-9)


def test_the_oracle_sees_an_inflection_spike_quad_alone_steps_over():
    # a curve the old oracle's minimisation drifted to (pose 421 of benchmarks/curves.py's 2,000):
    # |r' x r''|^2 nearly vanishes at t = 0.28387504 (a root of z 7e-8 off the real axis), and
    # quad with breakpoints only at the roots' real parts from a fitted polynomial returned
    # 0.0346 and claimed convergence; the energy is 1.18e5 (the library's exact closed form and
    # the oracle with graded breakpoints agree)
    tip = np.array([[-3.993231068899004, -20.921694245157383, 163.57705965271128]])
    tangent = np.array([[0.06741579161951707, -0.7870065475509496, 0.6132501978411818]])
    chord = np.linalg.norm(tip)
    prob = _problem(np.zeros((1, 3)), np.array([[0.0, 0.0, chord]]), tip, tangent * chord)
    a0, a1, a2, _ = prob.preimage(np.array([[0.2964715875479012]]),
                                  np.array([[5.640960795409835]]))
    oracle = quad_total_energy(a0[0, 0], a1[0, 0], a2[0, 0])
    exact = qe.total_energy(a0[:, 0], a1[:, 0], a2[:, 0], qe.FINAL_NODES)[0]
    assert oracle > 1e5
    assert abs(oracle / exact - 1) < 1e-6


def _sigma_roots_by_eigvals(a0, a1, a2):
    """Roots (n, 4) of the speed quartics of preimages (n, 4) (companion matrices)."""
    sc = sigma_coefficients(a0, a1, a2)                       # Bernstein (n, 5)
    b2p = np.array([[1, 0, 0, 0, 0], [-4, 4, 0, 0, 0], [6, -12, 6, 0, 0], [-4, 12, -12, 4, 0],
                    [1, -4, 6, -4, 1]], dtype=float)
    pw = sc @ b2p.T                                            # power basis, t^0 .. t^4
    comp = np.zeros((pw.shape[0], 4, 4))
    comp[:, 1:, :3] = np.eye(3)
    comp[:, :, 3] = -pw[:, :4] / pw[:, 4:]
    return np.linalg.eigvals(comp)


def _adversarial_curves():
    """Curves where the closed form is most at risk, by class (preimages (n, 4) each):
    nearly straight and nearly planar interpolants (CC and min-energy), and from 20,000 curves at
    random angles the 6 with a speed root nearest a root of z, with a speed root nearest the real
    axis (a near-cusp) and with a root of z nearest [0, 1] (a near-inflection)."""
    rng = np.random.default_rng(4)
    n = 6
    length = rng.uniform(100, 200, n)[:, None]
    axis = np.tile([0.0, 0.0, 1.0], (n, 1))
    out = {}
    tip = np.concatenate([1e-3 * rng.normal(size=(n, 2)), length], axis=1)
    tan = axis + 1e-5 * rng.normal(size=(n, 3))
    c = QuinticPHCurve.from_hermite(np.zeros((n, 3)), axis * length, tip, tan * length,
                                    selection="cc")
    out["nearly straight"] = c.preimage
    ang = rng.uniform(-1, 1, n)
    tip = np.concatenate([0.4 * length * rng.uniform(-1, 1, (n, 1)),
                          1e-4 * rng.normal(size=(n, 1)), length], axis=1)
    tan = np.stack([np.sin(ang), 1e-4 * rng.normal(size=n), np.cos(ang)], axis=1)
    for sel in ("cc", "min-energy"):
        c = QuinticPHCurve.from_hermite(np.zeros((n, 3)), axis * length, tip, tan * length,
                                        selection=sel, energy="total")
        out[f"nearly planar ({sel})"] = c.preimage
    a0, a1, a2 = _random_curves(20000, seed=9)
    s = _sigma_roots_by_eigvals(a0, a1, a2)
    p = _z_roots(a0, a1, a2)
    d_sp = np.min(np.abs(s[:, :, None] - p[:, None, :]).reshape(s.shape[0], -1), axis=1)
    d_cusp = np.min(np.abs(s.imag), axis=1)
    inside = (p.real > -0.2) & (p.real < 1.2)
    d_infl = np.min(np.where(inside, np.abs(p.imag), np.inf), axis=1)
    for name, d in (("speed root near a root of z", d_sp), ("near-cusp", d_cusp),
                    ("near-inflection", d_infl)):
        k = np.argsort(d)[:n]
        out[name] = np.stack([a0[k], a1[k], a2[k]], axis=1)
    return out


@pytest.mark.slow
def test_total_energy_on_adversarial_curves():
    """On every class: the energy (closed form where trusted, else the rule) matches quad to
    1e-9, and so does the plain closed form on the curves its test trusts (most of them; the
    teeth of that test are in test_total_energy_is_right_on_the_valleys)."""
    trusted = 0
    for name, a in _adversarial_curves().items():
        a0, a1, a2 = a[:, 0], a[:, 1], a[:, 2]
        ref = np.array([quad_total_energy(a0[i], a1[i], a2[i]) for i in range(a0.shape[0])])
        np.testing.assert_allclose(qe.total_energy(a0, a1, a2, qe.TOTAL_NODES), ref,
                                   rtol=1e-9, err_msg=name)
        e, ok = qe.closed_total_energy(a0, a1, a2)
        np.testing.assert_allclose(e[ok], ref[ok], rtol=1e-9, err_msg=name)
        trusted += int(np.sum(ok))
    assert trusted >= 30
