"""The bending energy of the spatial PH quintic and its exact derivatives in the free angles.

``bending_energy``  ERMF = int kappa^2 sigma dt = int rho / sigma^3 dt, Gauss-Legendre (the
                    integrand is smooth wherever the speed sigma stays away from zero), from
                    the preimage ``A0, A1, A2`` (shape (..., 4)).
``fast_bending``    the same from the angles (the hot loop of the grid and the bounded search).
``bending_jets``    the energy with its exact gradient and Hessian in (phi0, phi2).
``newton_jets``     the vectorised trust-region Newton iteration on those jets (:class:`Pairs`).
``grid_bending``    the energy on a coarse grid of the torus, through the (alpha, beta)
                    structure of the preimage.

The search that uses them is :mod:`phshape.curves.quintic_search`.
"""

from __future__ import annotations

import functools

import numpy as np

from phshape.curves.quintic_closed_forms import TWO_PI, sigma_coefficients, vect_jk
from phshape.curves.quintic_tuning import (
    BENDING_BLOCK,
    GRID,
    GRID_NODES,
    JET_BLOCK,
)
from phshape.geometry.bezier import bernstein
from phshape.geometry.quadrature import gauss_legendre
from phshape.geometry.quaternion import (
    cf_conj_mul,
    cf_hopf,
    cf_mul_conj,
    cf_mul_i,
    cf_rot_i,
    cf_sym_sandwich,
)

__all__ = ["Pairs", "bending_energy", "bending_jets", "bending_rule", "fast_bending",
           "grid_bending", "newton_jets"]




class _Rule:
    """Gauss-Legendre rule with the Bernstein matrices the bending energy needs."""

    def __init__(self, n):
        t, w = gauss_legendre(n)
        self.w = np.asarray(w)
        # w(t) = 2 [(1-t)^2 M01 + t(1-t) M02 + t^2 M12]  (vect(A* A') of the quadratic preimage)
        self.bw = np.ascontiguousarray((bernstein(t, 2) * [2.0, 1.0, 2.0]).T)
        # sigma(t) quartic Bernstein (docs/ph_math.md §2.2, [1] eq. 24)
        self.bs = np.ascontiguousarray(bernstein(t, 4).T)


@functools.cache
def bending_rule(n):
    """The ``n``-point Gauss-Legendre rule with the Bernstein matrices of the bending energy
    (built once per ``n``; ``fast_bending`` takes it)."""
    return _Rule(n)


def bending_energy(a0, a1, a2, n_nodes):
    """ERMF = int rho / sigma^3 dt with rho = 4 (w_j^2 + w_k^2), w = vect(A* A') (docs/ph_math.md §5)."""
    r = bending_rule(n_nodes)
    j01, k01 = vect_jk(a0, a1)
    j02, k02 = vect_jk(a0, a2)
    j12, k12 = vect_jk(a1, a2)
    wj = np.stack([j01, j02, j12], axis=-1) @ r.bw
    wk = np.stack([k01, k02, k12], axis=-1) @ r.bw
    sig = sigma_coefficients(a0, a1, a2) @ r.bs
    return (4.0 * (wj * wj + wk * wk) / (sig * sig * sig)) @ r.w


def fast_bending(q0, q2, c, phi0, phi2, rule):
    """Bending energy from the angles (the hot loop of the grid and the bounded search).

    q0, q2 : (4, n, 1) component-first preimages at angle 0; c : (3, n, 1); phi0, phi2 : (n, G).
    Same mathematics as ``preimage`` + ``bending_energy``. Evaluated in blocks of frames of about
    ``BENDING_BLOCK`` node values, so that the (points, nodes) arrays stay in cache.
    """
    phi0, phi2 = np.broadcast_arrays(phi0, phi2)
    n, g = phi0.shape
    step = max(1, BENDING_BLOCK // max(1, g * rule.w.shape[0]))
    if n <= step:
        return _fast_bending_block(q0, q2, c, phi0, phi2, rule)
    out = np.empty((n, g))
    for lo in range(0, n, step):
        sl = slice(lo, lo + step)
        out[sl] = _fast_bending_block(q0[:, sl], q2[:, sl], c[:, sl], phi0[sl], phi2[sl], rule)
    return out


def _fast_bending_block(q0, q2, c, phi0, phi2, rule):
    """:func:`fast_bending` for one block of frames."""
    a0 = cf_rot_i(q0, phi0)
    a2 = cf_rot_i(q2, phi2)
    # d = c + 5 (A0 i A2* + A2 i A0*), [1] eq. (51); B = sqrt|d| n_d with phi1 = 0
    with np.errstate(invalid="ignore", divide="ignore"):
        b, _ = cf_hopf(c + 5.0 * cf_sym_sandwich(a0, a2))
    a1 = 0.25 * b - 0.75 * (a0 + a2)
    m01 = cf_conj_mul(a0, a1)
    m02 = cf_conj_mul(a0, a2)
    m12 = cf_conj_mul(a1, a2)
    sh = phi0.shape
    jk = np.stack([m01[2], m02[2], m12[2], m01[3], m02[3], m12[3]], axis=-1).reshape(-1, 3)
    w = (jk @ rule.bw).reshape(-1, 2, rule.w.shape[0])  # (N, 2, n_t): w_j, w_k at the nodes
    sc = np.stack([np.sum(a0 * a0, axis=0), m01[0],
                   (2.0 * m02[0] + 4.0 * np.sum(a1 * a1, axis=0)) / 6.0,
                   m12[0], np.sum(a2 * a2, axis=0)], axis=-1).reshape(-1, 5)
    sig = sc @ rule.bs  # (N, n_t)
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        w *= w
        num = w[:, 0] + w[:, 1]
        den = sig * sig
        den *= sig
        num /= den
        return (num @ (4.0 * rule.w)).reshape(sh)


# -- analytic search for the bending energy ----------------------------------------------------
# Quaternions below are stored component-first, shape (4, ...), so that every component is a
# contiguous array. Jets are [f, f_0, f_2, f_00, f_02, f_22] (derivatives in phi0, phi2).

def _hopf_jets(d, d1, d2):
    """``B = hopf(d)`` (phi1 = 0) with its first two derivatives along ``d(t)``, and ``|d|``.

    d, d1, d2 : (3, ...) value, first and second derivative of d. ``|d| + d_x`` is evaluated as
    ``(d_y^2 + d_z^2)/(|d| - d_x)`` when ``d_x < 0`` (no cancellation), derivatives included.
    Returns the i, j and k parts of B (its scalar part is 0), each (3, ...) = [value, first,
    second derivative], then |d| and its two derivatives.
    """
    dx, dy, dz = d
    nd = np.sqrt(dx * dx + dy * dy + dz * dz)
    nd1 = (dx * d1[0] + dy * d1[1] + dz * d1[2]) / nd
    nd2 = (d1[0] * d1[0] + d1[1] * d1[1] + d1[2] * d1[2]
           + dx * d2[0] + dy * d2[1] + dz * d2[2] - nd1 * nd1) / nd
    neg = dx < 0.0
    pp = dy * dy + dz * dz
    pp1 = 2.0 * (dy * d1[1] + dz * d1[2])
    pp2 = 2.0 * (d1[1] * d1[1] + d1[2] * d1[2] + dy * d2[1] + dz * d2[2])
    qq = np.where(neg, nd - dx, 1.0)
    qq1 = nd1 - d1[0]
    qq2 = nd2 - d2[0]
    rq = pp / qq
    rq1 = (pp1 - rq * qq1) / qq
    rq2 = (pp2 - 2.0 * rq1 * qq1 - rq * qq2) / qq
    r = np.where(neg, rq, nd + dx)          # 2 sb^2
    r1 = np.where(neg, rq1, nd1 + d1[0])
    r2 = np.where(neg, rq2, nd2 + d2[0])
    sb = np.sqrt(0.5 * r)
    sb1 = 0.25 * r1 / sb
    sb2 = (0.5 * r2 - 2.0 * sb1 * sb1) / (2.0 * sb)
    u = 0.5 / sb
    u1 = -u * sb1 / sb
    u2 = u * (2.0 * sb1 * sb1 / (sb * sb) - sb2 / sb)
    # the i, j, k parts of B, each with its two derivatives (the scalar part is 0)
    bi = np.stack([sb, sb1, sb2])
    bj = np.stack([dy * u, d1[1] * u + dy * u1, d2[1] * u + 2.0 * d1[1] * u1 + dy * u2])
    bk = np.stack([dz * u, d1[2] * u + dz * u1, d2[2] * u + 2.0 * d1[2] * u1 + dz * u2])
    return bi, bj, bk, nd, nd1, nd2


# rows of the products vector X of :func:`bending_jets` (all the coefficients are linear in X)
_XP, _XU, _XW = 0, 4, 16          # conj(A0) A2 (4); conj(A0) B^(k) (4 x 3); conj(B^(k)) A2 (4 x 3)
_XND, _XNDI, _XNDF = 28, 31, 32   # |d| and its two derivatives; |di|; |df|
_NX = 33


def _jet_coefficients(x):
    """Jets of the sigma Bernstein coefficients and of vect(Ai* Aj) from the products ``x``.

    x : (_NX, ...) = conj(A0) A2, conj(A0) B^(k), conj(B^(k)) A2 (k = 0, 1, 2: B and its beta
    derivatives), |d|, |d|', |d|'', |di|, |df|. Returns sig (6, 5, ...), mj, mk (6, 3, ...)
    (jets [value, d/dphi0, d/dphi2, d2/dphi0^2, d2/dphi0 dphi2, d2/dphi2^2]). The map is linear
    in ``x``: :class:`_JetRule` applies it once to the unit vectors (its matrix ``m``), and
    :func:`bending_jets` then forms all the coefficient jets of a block in one matrix product.
    """
    shp = x.shape[1:]
    p = x[_XP:_XP + 4]
    u, u1, u2 = (x[_XU + k:_XU + 12:3] for k in range(3))
    w, w1, w2 = (x[_XW + k:_XW + 12:3] for k in range(3))
    nd, nd1, nd2, ndi, ndf = x[_XND], x[_XND + 1], x[_XND + 2], x[_XNDI], x[_XNDF]
    # (dot, j, k) of conj(X) Y for X, Y in {x, x i}: from P = conj(x) y,
    # conj(x i) y = -i P, conj(x) y i = P i, conj(x i) y i = -i P i.
    t = lambda q: q[[0, 2, 3]]  # noqa: E731
    ti = lambda q: np.stack([q[1], q[3], -q[2]])  # noqa: E731
    to = lambda q: np.stack([-q[1], q[3], -q[2]])  # noqa: E731
    p02 = np.empty((6, 3) + shp)     # jets of F(A0, A2)
    p02[0] = t(p)
    p02[1] = ti(p)
    p02[2] = to(p)
    p02[3] = -p02[0]
    p02[4] = np.stack([p[0], -p[2], -p[3]])
    p02[5] = p02[3]
    tu1, tu2, tiu1 = t(u1), t(u2), ti(u1)
    p0b = np.empty((6, 3) + shp)     # jets of F(A0, B), B' = (-b1, b1), B'' = (b2, -b2, b2)
    p0b[0] = t(u)
    p0b[1] = ti(u) - tu1
    p0b[2] = tu1
    p0b[3] = tu2 - p0b[0] - 2.0 * tiu1
    p0b[4] = tiu1 - tu2
    p0b[5] = tu2
    tw1, tw2, tow1 = t(w1), t(w2), to(w1)
    pb2 = np.empty((6, 3) + shp)     # jets of F(B, A2)
    pb2[0] = t(w)
    pb2[1] = -tw1
    pb2[2] = tw1 + to(w)
    pb2[3] = tw2
    pb2[4] = -tw2 - tow1
    pb2[5] = tw2 + 2.0 * tow1 - pb2[0]
    d02, d0b, db2 = p02[:, 0], p0b[:, 0], pb2[:, 0]
    sig = np.zeros((6, 5) + shp)     # sigma Bernstein coefficients ([1] eq. 24)
    sig[0, 0] = ndi
    sig[0, 4] = ndf
    sig[:, 1] = 0.25 * d0b - 0.75 * d02
    sig[0, 1] -= 0.75 * ndi
    sig[:, 3] = 0.25 * db2 - 0.75 * d02
    sig[0, 3] -= 0.75 * ndf
    a11 = 1.125 * d02 - 0.375 * (d0b + db2)           # |A1|^2
    a11[0] += nd / 16.0 + 0.5625 * (ndi + ndf)
    a11[1] -= nd1 / 16.0
    a11[2] += nd1 / 16.0
    a11[3] += nd2 / 16.0
    a11[4] -= nd2 / 16.0
    a11[5] += nd2 / 16.0
    sig[:, 2] = (2.0 * d02 + 4.0 * a11) / 6.0
    mj = np.empty((6, 3) + shp)      # (j, k) of M01, M02, M12 = vect(Ai* Aj)
    mk = np.empty((6, 3) + shp)
    mj[:, 1], mk[:, 1] = p02[:, 1], p02[:, 2]
    mj[:, 0] = 0.25 * p0b[:, 1] - 0.75 * p02[:, 1]
    mk[:, 0] = 0.25 * p0b[:, 2] - 0.75 * p02[:, 2]
    mj[:, 2] = 0.25 * pb2[:, 1] - 0.75 * p02[:, 1]
    mk[:, 2] = 0.25 * pb2[:, 2] - 0.75 * p02[:, 2]
    return sig, mj, mk


class _JetRule:
    """Gauss-Legendre rule laid out for :func:`bending_jets`.

    ``m`` (66, _NX): ``_jet_coefficients`` as a matrix acting on the products vector (rows: the
    jets of the 5 sigma coefficients, then per jet the 3 j and the 3 k parts of vect(Ai* Aj)), so
    that :func:`bending_jets` forms all coefficient jets in one matrix product.
    """

    def __init__(self, n):
        r = bending_rule(n)
        self.bsT = np.ascontiguousarray(r.bs.T)  # (nt, 5)
        self.bwT = np.ascontiguousarray(r.bw.T)  # (nt, 3)
        self.w4 = 4.0 * r.w
        self.n = n
        sig, mj, mk = _jet_coefficients(np.eye(_NX))   # (6, 5, _NX), (6, 3, _NX)
        wjk = np.stack([mj, mk], axis=1).reshape(36, _NX)       # rows (jet, j/k, coefficient)
        self.m = np.ascontiguousarray(np.concatenate([sig.reshape(30, _NX), wjk]))  # (66, _NX)


@functools.cache
def _jet_rule(n):
    """The ``n``-point :class:`_JetRule` (built once per ``n``)."""
    return _JetRule(n)


def bending_jets(q0, q2, c, ndi, ndf, phi0, phi2, n_nodes):
    """Bending energy with its exact gradient and Hessian in (phi0, phi2) (docs/ph_math.md §2.1, §5).

    q0, q2 : (4, N) preimages at angle 0; c : (3, N); ndi, ndf : (N,) = |di|, |df|;
    phi0, phi2 : (N,). Returns the jets (6, N) = [E, E_0, E_2, E_00, E_02, E_22] (n_nodes-point
    Gauss-Legendre rule, the same quadrature as ``fast_bending``) and the arc length (N,).

    A0 depends on phi0 only (d/dphi0 A0 = A0 i), A2 on phi2 only, B on beta = phi2 - phi0 only
    (through d(beta), d' = 5 sym(A0, A2 i), d'' = -5 sym(A0, A2)), A1 = B/4 - 3(A0 + A2)/4. The
    coefficients of sigma and of w = vect(A* A') are bilinear in (A0, B, A2), so their jets are
    linear in the products conj(A0) A2, conj(A0) B^(k), conj(B^(k)) A2 (``_jet_coefficients``),
    formed in one matrix product (``_JetRule.m``), then evaluated at the nodes (Bernstein).
    """
    return _jets_in_blocks(q0, q2, c, ndi, ndf, phi0, phi2, n_nodes)


def _jets_in_blocks(q0, q2, c, ndi, ndf, phi0, phi2, n_nodes, sym_cs=None):
    """:func:`bending_jets` in blocks of about ``JET_BLOCK`` node values (``sym_cs``: see
    :func:`_bending_jets_block`)."""
    step = max(64, JET_BLOCK // _jet_rule(n_nodes).n)
    if np.ndim(phi0) != 1 or phi0.shape[0] <= step:
        return _bending_jets_block(q0, q2, c, ndi, ndf, phi0, phi2, n_nodes, sym_cs)
    n = phi0.shape[0]
    ndi, ndf = np.broadcast_to(ndi, (n,)), np.broadcast_to(ndf, (n,))
    out = np.empty((6, n))
    length = np.empty(n)
    for lo in range(0, n, step):
        sl = slice(lo, lo + step)
        cs = None if sym_cs is None else (sym_cs[0][:, sl], sym_cs[1][:, sl])
        out[:, sl], length[sl] = _bending_jets_block(q0[:, sl], q2[:, sl], c[:, sl], ndi[sl],
                                                     ndf[sl], phi0[sl], phi2[sl], n_nodes, cs)
    return out, length


def _bending_jets_block(q0, q2, c, ndi, ndf, phi0, phi2, n_nodes, sym_cs=None):
    """:func:`bending_jets` for one block of pairs.

    ``sym_cs``: (sym(q0, q2), 2 vect(q0 q2*)) (3, N) each, when the caller has them; then
    sym(A0, A2) = cos(beta) sym(q0, q2) + sin(beta) 2 vect(q0 q2*) and its beta derivative
    sym(A0, A2 i) follow in closed form (beta = phi2 - phi0).
    """
    jr = _jet_rule(n_nodes)
    shp = phi0.shape
    a0 = cf_rot_i(q0, phi0)
    a2 = cf_rot_i(q2, phi2)
    if sym_cs is None:
        sym = cf_sym_sandwich(a0, a2)
        dsym = cf_sym_sandwich(a0, cf_mul_i(a2))
    else:
        beta = phi2 - phi0
        cb, sb = np.cos(beta), np.sin(beta)
        sym = cb * sym_cs[0] + sb * sym_cs[1]
        dsym = cb * sym_cs[1] - sb * sym_cs[0]
    d = c + 5.0 * sym
    y1, y2, y3, nd, nd1, nd2 = _hopf_jets(d, 5.0 * dsym, -5.0 * sym)
    x = np.empty((_NX,) + shp)
    x[_XP:_XP + 4] = cf_conj_mul(a0, a2)
    # conj(A0) B^(k) and conj(B^(k)) A2 (B^(k) has no scalar part), written in place
    e0, e1, e2, e3 = a0[:, None]
    f0, f1, f2, f3 = a2[:, None]
    xu = x[_XU:_XU + 12].reshape((4, 3) + shp)
    xu[0] = e1 * y1 + e2 * y2 + e3 * y3
    xu[1] = e0 * y1 - e2 * y3 + e3 * y2
    xu[2] = e0 * y2 + e1 * y3 - e3 * y1
    xu[3] = e0 * y3 - e1 * y2 + e2 * y1
    xw = x[_XW:_XW + 12].reshape((4, 3) + shp)
    xw[0] = y1 * f1 + y2 * f2 + y3 * f3
    xw[1] = -y1 * f0 - y2 * f3 + y3 * f2
    xw[2] = y1 * f3 - y2 * f0 - y3 * f1
    xw[3] = -y1 * f2 + y2 * f1 - y3 * f0
    x[_XND], x[_XND + 1], x[_XND + 2], x[_XNDI], x[_XNDF] = nd, nd1, nd2, ndi, ndf
    y = jr.m @ x.reshape(_NX, -1)                                      # (66, N)
    s = jr.bsT @ y[:30].reshape(6, 5, -1)                              # (6, nt, N)
    wq = (jr.bwT @ y[30:].reshape(12, 3, -1)).reshape(6, 2, jr.n, -1)  # (jet, j/k, nt, N)
    # E = sum_t w4 n / s^3 with n = |w|^2 = wj^2 + wk^2; its jets by the product rule, each
    # sum over (j/k, nodes) one einsum: with wh = w4 / s^3, p = s_x / s, q = wh n,
    # n_x = 2 w0.w_x and n_xy = 2 (w_x.w_y + w0.w_xy)
    inv = 1.0 / s[0]
    wh = inv * inv
    wh *= inv
    wh *= jr.w4[:, None]
    p = s[1:3] * inv                                                   # (2, nt, N)
    w0, w1, w2 = wq[0], wq[1:3], wq[3:6]
    q = np.einsum("ctn,ctn->tn", w0, w0)
    q *= wh
    half = np.einsum("ctn,ictn->itn", w0, w1)                          # n_x / 2
    half *= wh
    e_q = q.sum(axis=0)
    e_qp = np.einsum("tn,itn->in", q, p)
    e_qpp = np.einsum("tn,itn,jtn->ijn", q, p, p)
    e_qs = np.einsum("tn,ktn,tn->kn", q, s[3:6], inv)
    e_h = half.sum(axis=1)
    e_hp = np.einsum("itn,jtn->ijn", half, p)
    e_11 = np.einsum("tn,ictn,jctn->ijn", wh, w1, w1)
    e_02 = np.einsum("tn,ctn,kctn->kn", wh, w0, w2)
    out = np.empty((6, s.shape[2]))
    out[0] = e_q
    out[1] = 2.0 * e_h[0] - 3.0 * e_qp[0]
    out[2] = 2.0 * e_h[1] - 3.0 * e_qp[1]
    out[3] = 2.0 * (e_11[0, 0] + e_02[0]) - 12.0 * e_hp[0, 0] + 12.0 * e_qpp[0, 0] - 3.0 * e_qs[0]
    out[4] = (2.0 * (e_11[0, 1] + e_02[1]) - 6.0 * (e_hp[0, 1] + e_hp[1, 0])
              + 12.0 * e_qpp[0, 1] - 3.0 * e_qs[1])
    out[5] = 2.0 * (e_11[1, 1] + e_02[2]) - 12.0 * e_hp[1, 1] + 12.0 * e_qpp[1, 1] - 3.0 * e_qs[2]
    length = (15.0 * (ndi + ndf) + nd - 10.0 * x[_XP]) / 120.0
    return out.reshape((6,) + shp), length


def _newton_step(jet, radius):
    """Modified Newton step from jets (|eigenvalues|, floored) clipped to the trust radius.

    Returns the step (p0, p2), its length, and whether it is a plain Newton step (convex, inside
    the trust region).
    """
    g1, g2, h11, h12, h22 = jet[1], jet[2], jet[3], jet[4], jet[5]
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        m = 0.5 * (h11 + h22)
        r = np.hypot(0.5 * (h11 - h22), h12)
        lam1, lam2 = m + r, m - r
        va0, va1 = h12, lam1 - h11
        vb0, vb1 = lam1 - h22, h12
        na, nb = np.hypot(va0, va1), np.hypot(vb0, vb1)
        usea = na >= nb
        v0 = np.where(usea, va0 / na, vb0 / nb)
        v1 = np.where(usea, va1 / na, vb1 / nb)
        bad = ~(np.isfinite(v0) & np.isfinite(v1))
        v0 = np.where(bad, 1.0, v0)
        v1 = np.where(bad, 0.0, v1)
        floor = 1e-8 * np.maximum(np.abs(lam1), np.abs(lam2)) + 1e-300
        c1 = -(g1 * v0 + g2 * v1) / np.maximum(np.abs(lam1), floor)
        c2 = -(g2 * v0 - g1 * v1) / np.maximum(np.abs(lam2), floor)
        p1 = c1 * v0 - c2 * v1
        p2 = c1 * v1 + c2 * v0
        norm = np.hypot(p1, p2)
        inside = norm <= radius
        scale = np.where(inside, 1.0, radius / norm)
        p1, p2 = p1 * scale, p2 * scale
        ok = np.isfinite(p1) & np.isfinite(p2)
        p1, p2 = np.where(ok, p1, 0.0), np.where(ok, p2, 0.0)
        newton = (lam2 > 0.0) & inside & ok
    return p1, p2, np.where(ok, np.minimum(norm, radius), 0.0), newton


class Pairs:
    """Component-first data of independent (frame, seed) pairs for the analytic Newton."""

    def __init__(self, prob, idx):
        self.q0 = prob.q0c[:, idx]
        self.q2 = prob.q2c[:, idx]
        self.c = prob.cc[:, idx]
        self.ndi = prob.ndi[idx, 0]
        self.ndf = prob.ndf[idx, 0]
        self.bounded = prob.bounded
        self.lmin = prob.lmin[idx, 0]
        self.lmax = prob.lmax[idx, 0]
        # sym(A0, A2) depends on beta only: its two coefficients (``_bending_jets_block``)
        self.sym_c = cf_sym_sandwich(self.q0, self.q2)
        self.sym_s = 2.0 * cf_mul_conj(self.q0, self.q2)[1:]

    def jets(self, phi0, phi2, n_nodes, sel=None):
        if sel is None:
            q0, q2, c, ndi, ndf, lmin, lmax = (self.q0, self.q2, self.c, self.ndi, self.ndf,
                                               self.lmin, self.lmax)
            sym_cs = (self.sym_c, self.sym_s)
        else:
            q0, q2, c = self.q0[:, sel], self.q2[:, sel], self.c[:, sel]
            ndi, ndf, lmin, lmax = self.ndi[sel], self.ndf[sel], self.lmin[sel], self.lmax[sel]
            sym_cs = (self.sym_c[:, sel], self.sym_s[:, sel])
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            jet, ln = _jets_in_blocks(q0, q2, c, ndi, ndf, phi0, phi2, n_nodes, sym_cs)
            ok = np.isfinite(jet[0])
            if self.bounded:
                slack = 1e-12 * ln
                ok &= (ln >= lmin - slack) & (ln <= lmax + slack)
        jet[0] = np.where(ok, jet[0], np.inf)
        return jet


def newton_jets(pairs, phi0, phi2, n_nodes, n_iter, tol, radius=0.5, jet=None):
    """Vectorised trust-region Newton with exact derivatives, one row per independent pair.

    A pair is done once its plain Newton step is shorter than ``tol``: that step is taken
    without a further evaluation (the error after it is ~tol^2, quadratic convergence), so the
    returned jets are those of the last evaluated point. A pair whose trust region has
    collapsed is done too. Returns the angles and the jets.
    """
    phi0 = np.array(phi0, dtype=float)
    phi2 = np.array(phi2, dtype=float)
    n = phi0.shape[0]
    if jet is None:
        jet = pairs.jets(phi0, phi2, n_nodes)
    radius = np.full(n, radius)
    active = np.arange(n)
    for _ in range(n_iter):
        if active.size == 0:
            break
        ja = jet[:, active]
        ra = radius[active]
        p1, p2, norm, newton = _newton_step(ja, ra)
        y0, y2 = phi0[active] + p1, phi2[active] + p2
        # a plain Newton step shorter than tol is taken without checking (quadratic
        # convergence: the error after it is ~tol^2), and the pair is done
        last = newton & (norm <= tol)
        if np.any(last):
            il = active[last]
            phi0[il], phi2[il] = y0[last], y2[last]
            keep = ~last
            active, ja, ra = active[keep], ja[:, keep], ra[keep]
            y0, y2, norm, newton = y0[keep], y2[keep], norm[keep], newton[keep]
            if active.size == 0:
                break
        jn = pairs.jets(y0, y2, n_nodes, None if active.size == n else active)
        fa, fn = ja[0], jn[0]
        with np.errstate(invalid="ignore"):
            # near the minimum the energy change is below rounding: take the Newton step anyway
            acc = (fn < fa) | (newton & (norm < 1e-6) & (fn <= fa + 1e-13 * np.abs(fa)))
        acc &= np.isfinite(fn)
        ia = active[acc]
        phi0[ia], phi2[ia] = y0[acc], y2[acc]
        jet[:, ia] = jn[:, acc]
        radius[active] = np.where(acc, np.minimum(np.maximum(ra, 2.0 * norm), 1.0), 0.25 * ra)
        done = (~acc & (ra < 1e-12)) | ~np.isfinite(fa)
        active = active[~done]
    return phi0, phi2, jet


def _grid_nodes(r, coef):
    """s0, sc, ss (sigma) and n0, nc, ns (the numerator |w|^2) of :func:`grid_bending` at the
    nodes of rule ``r``, (K, 6, nt, n), from the 19 coefficients ``coef`` (K, 19, n) per beta.

    Columns of ``coef``: the 5 Bernstein coefficients of s0, the 3 inner ones of sc and of ss;
    then, with p, u, w the (j, k) parts of A0* A2, A0* B, B* A2: |p|^2, |u|^2, u.w, |w|^2, p.u,
    p.w, p x u, p x w. At the nodes wj0 + i wk0 = lin p and wc - i ws = (bw0 u + bw2 w)/4 (as
    complex numbers j + i k), so n0 = |wj0 + i wk0|^2 + |wc - i ws|^2, nc = 2 (wj0 wc - wk0 ws)
    and ns = 2 (wj0 ws + wk0 wc) are those products times the node weights of ``_GridRule``.
    """
    nt = r.w.shape[0]
    g = _grid_rule(nt)
    k, _, n = coef.shape
    out = np.empty((k, 6, nt, n))
    np.matmul(g.bs, coef[:, 0:5], out=out[:, 0])
    np.matmul(g.bs3, coef[:, 5:11].reshape(k, 2, 3, n), out=out[:, 1:3])
    np.matmul(g.n0, coef[:, 11:15], out=out[:, 3])
    np.matmul(g.nc, coef[:, 15:19].reshape(k, 2, 2, n), out=out[:, 4:6])
    return out


class _GridRule:
    """Node matrices of :func:`_grid_nodes` for one Gauss-Legendre rule."""

    def __init__(self, r):
        bs = r.bs.T                                            # (nt, 5)
        bw0, bw2 = r.bw[0], r.bw[2]                            # (nt,)
        lin = r.bw[1] - 0.75 * (bw0 + bw2)
        self.bs = np.ascontiguousarray(bs)
        self.bs3 = np.ascontiguousarray(bs[:, 1:4])
        self.n0 = np.ascontiguousarray(np.stack([lin * lin, 0.0625 * bw0 * bw0,
                                                 0.125 * bw0 * bw2, 0.0625 * bw2 * bw2], 1))
        self.nc = np.ascontiguousarray(np.stack([0.5 * lin * bw0, 0.5 * lin * bw2], 1))


@functools.cache
def _grid_rule(n):
    """The :class:`_GridRule` of the ``n``-point rule (built once per ``n``)."""
    return _GridRule(bending_rule(n))


def grid_bending(prob, n_beta=GRID, n_alpha=GRID, n_nodes=GRID_NODES, dtype=np.float64):
    """Bending energy on a coarse grid of the torus, using its structure in (alpha, beta).

    With alpha = (phi0 + phi2)/2, beta = phi2 - phi0 and the gauge factor exp(-alpha i), the
    preimage is A0 = q0 exp(-beta/2 i), A2 = q2 exp(beta/2 i), A1 = B exp(-alpha i)/4 - 3(A0+A2)/4
    with B = B(beta): at fixed beta, sigma(t) and w(t) are affine in (cos alpha, sin alpha), so
    B is solved once per beta and every alpha costs a few operations per node. The square
    [0, 2 pi)^2 in (alpha, beta) is a fundamental domain of the (phi0, phi2) torus. Arrays are
    laid out frames-last so that every elementwise loop runs over the frames.
    The search ranks its grid in single precision (``dtype=np.float32``, relative error ~1e-6,
    faster): the grid only picks seeds, every energy that decides is recomputed.
    Returns phi0, phi2, E (n, n_beta * n_alpha); E = inf outside the length bounds.
    """
    r = bending_rule(n_nodes)
    n = prob.di.shape[0]
    beta = np.arange(n_beta) * (TWO_PI / n_beta)                              # (K,)
    alpha = (np.arange(n_alpha)[None, :] + 0.5 + 0.5 * (np.arange(n_beta)[:, None] % 2)) * (
        TWO_PI / n_alpha)                                                      # (K, M)
    a0 = cf_rot_i(prob.q0c[:, None, :], -0.5 * beta[:, None])                   # (4, K, n)
    a2 = cf_rot_i(prob.q2c[:, None, :], 0.5 * beta[:, None])
    cb, sb = np.cos(beta)[:, None], np.sin(beta)[:, None]                      # (K, 1)
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        # sym(A0, A2) = cos(beta) sym(q0, q2) + sin(beta) 2 vect(q0 q2*), and
        # A0* A2 = exp(beta/2 i) q0* q2 exp(beta/2 i): its j, k parts do not depend on beta
        sym_c = cf_sym_sandwich(prob.q0c, prob.q2c)[:, None, :]                 # (3, 1, n)
        sym_s = 2.0 * cf_mul_conj(prob.q0c, prob.q2c)[1:, None, :]
        b, nd = cf_hopf(prob.cc[:, None, :] + 5.0 * (cb * sym_c + sb * sym_s))
        pc = cf_conj_mul(prob.q0c, prob.q2c)                                   # (4, n)
        p = (pc[0] * cb - pc[1] * sb, None, pc[2], pc[3])
        u = cf_conj_mul(a0, b)
        w = cf_conj_mul(b, a2)
        ndi, ndf = prob.ndi[:, 0], prob.ndf[:, 0]                              # (n,)
        p0 = p[0]                                                              # (K, n)
        # sigma(t) = s0 + cos(alpha) sc + sin(alpha) ss and the numerator
        # |w|^2 = n0 + cos(alpha) nc + sin(alpha) ns at fixed beta; s0 ... ns at the nodes are
        # linear in the 19 coefficients below (``_grid_nodes``). sigma is scaled by
        # 1/(|di| + |df|) and the numerator by its cube: the energy is unchanged and the
        # (K, M, nt, n) arrays stay far from overflow in single precision
        scale = 1.0 / (ndi + ndf)
        s3 = scale * scale * scale
        coef = np.empty((n_beta, 19, n))
        coef[:, 0] = ndi * scale
        coef[:, 1] = -0.75 * (ndi + p0) * scale
        coef[:, 2] = (2.0 * p0 + 4.0 * (nd / 16.0 + 0.5625 * (ndi + ndf + 2.0 * p0))) / 6.0 * scale
        coef[:, 3] = -0.75 * (p0 + ndf) * scale
        coef[:, 4] = ndf * scale
        coef[:, 5] = 0.25 * u[0] * scale
        coef[:, 6] = -0.25 * (u[0] + w[0]) * scale
        coef[:, 7] = 0.25 * w[0] * scale
        coef[:, 8] = 0.25 * u[1] * scale
        coef[:, 9] = -0.25 * (u[1] - w[1]) * scale
        coef[:, 10] = -0.25 * w[1] * scale
        coef[:, 11] = (p[2] * p[2] + p[3] * p[3]) * s3
        coef[:, 12] = (u[2] * u[2] + u[3] * u[3]) * s3
        coef[:, 13] = (u[2] * w[2] + u[3] * w[3]) * s3
        coef[:, 14] = (w[2] * w[2] + w[3] * w[3]) * s3
        coef[:, 15] = (p[2] * u[2] + p[3] * u[3]) * s3
        coef[:, 16] = (p[2] * w[2] + p[3] * w[3]) * s3
        coef[:, 17] = (p[3] * u[2] - p[2] * u[3]) * s3
        coef[:, 18] = (p[3] * w[2] - p[2] * w[3]) * s3
        nt = r.w.shape[0]
        # (K, 2, 3, nt n): [s0, sc, ss] and [n0, nc, ns], then combined with [1, cos, sin]
        coef = _grid_nodes(r, coef).astype(dtype).reshape(n_beta, 2, 3, nt * n)
        trig = np.stack([np.ones_like(alpha), np.cos(alpha), np.sin(alpha)], axis=-1)
        sn = (trig.astype(dtype)[:, None] @ coef).reshape(n_beta, 2, n_alpha, nt, n)
        sig, num = sn[:, 0], sn[:, 1]                                          # (K, M, nt, n)
        den = sig * sig
        den *= sig
        num /= den
        e = np.einsum("t,kmtn->nkm", (4.0 * r.w).astype(dtype), num).astype(float)  # (n, K, M)
        e = np.where(np.isnan(e), np.inf, e)
        if prob.bounded:
            ln = ((15.0 * (ndi + ndf) + nd - 10.0 * p0) / 120.0).T                # (n, K)
            slack = 1e-12 * ln
            ok = (ln >= prob.lmin - slack) & (ln <= prob.lmax + slack)
            e = np.where(ok[:, :, None], e, np.inf)
    bb = np.broadcast_to(beta[:, None], alpha.shape)
    phi0 = np.broadcast_to((alpha - 0.5 * bb).ravel(), (n, alpha.size))
    phi2 = np.broadcast_to((alpha + 0.5 * bb).ravel(), (n, alpha.size))
    return phi0, phi2, e.reshape(n, -1)
