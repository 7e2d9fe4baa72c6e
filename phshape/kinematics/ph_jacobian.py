"""Analytic derivatives of the PH-IKM length model with respect to the tip (PH-FKM, issue 16).

Conventions
-----------
* Millimetres and radians; per-frame arrays batch first. Everything here works in the
  *standard frame* of the quintic (docs/ph_math.md §3: rows of ``rot`` map original -> standard
  coordinates, base at the origin). With the tip direction imposed and the end derivatives
  scaled to the chord (or to a fixed length) the axis ``di + df`` keeps its direction when the
  tip moves, so ``rot`` does not depend on the tip (only the docs/ph_math.md §3 fallback for
  ``di + df ~ 0``, a tip pointing back along the base, breaks this) and
  ``d/dp = d/d(dp_std) @ rot``.
* The model. For the tip offset ``dp`` (standard frame) and the free angles ``phi = (phi0,
  phi2)`` the quintic is ([1] eqs. 46-51, docs/ph_math.md §2.1)::

      s = |dp| (tangent_scale "chord") or the given length ("length")
      A0 = sqrt(s) h(u0) exp(phi0 i),  A2 = sqrt(s) h(u1) exp(phi2 i)     (h: Hopf preimage)
      d  = 120 dp - 15 s (u0 + u1) + 5 (A0 i A2* + A2 i A0*),  B = sqrt|d| n_d
      A1 = B/4 - 3 (A0 + A2)/4

  with ``u0, u1`` the unit end tangents. Its bending energy ``E = int rho / sigma^3 dt`` is the
  ``n``-point Gauss-Legendre rule of :func:`phshape.curves.quintic_energy.bending_energy`.
* :func:`energy_jets` carries the value, gradient and Hessian of every intermediate through
  these formulas in the five variables ``(phi0, phi2, dp_x, dp_y, dp_z)`` (forward-mode
  second-order differentiation: the product, quotient and chain rules, no differences), so
  ``H = d2E/dphi2`` and ``M = d2E/dphi d(dp)`` are exact for the rule, and the min-energy
  angles' derivative is ``dphi/d(dp) = -H^-1 M`` (implicit function theorem on ``dE/dphi = 0``).
* :func:`tube_length_derivatives` carries first derivatives of the preimage through the tube
  lengths of :func:`phshape.kinematics.tubes.tube_lengths_many` (closed-form RMF: the
  Euler-Rodrigues frame and its twist integral, radius linear in arc length, composite
  Gauss-Legendre rule, docs/ph_math.md §5, thesis §4.2), up to the tip and up to the junction whose
  parameter ``h_j`` follows the arc-length fraction (``dh_j = (f dS - ds(h_j)) / sigma(h_j)``).
  The same quadrature as the value, so the derivative is that of the computed lengths.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from phshape.geometry.bezier import bernstein
from phshape.geometry.quadrature import gauss_legendre
from phshape.geometry.quaternion import hopf_preimage, qconj, qmul

__all__ = ["EnergyJets", "energy_jets", "angle_derivative", "tube_length_derivatives"]


# --------------------------------------------------------------------------------------------
# Forward-mode jets
# --------------------------------------------------------------------------------------------


class _Jet:
    """Value ``v`` (shape S), gradient ``g`` (K, *S) and optional Hessian rows ``h`` (R, K, *S).

    The Hessian is kept only for its first ``R <= K`` rows (the derivatives of ``g[:R]``): the
    PH-FKM needs ``d2E/dphi dx`` (``R = 2``), not the tip-tip block, and the rows ``R..K`` would
    cost more than half of the work.
    """

    __slots__ = ("v", "g", "h")
    __array_ufunc__ = None  # ndarray (op) _Jet defers to the _Jet's reflected operator

    def __init__(self, v, g, h=None):
        self.v, self.g, self.h = v, g, h

    def __add__(self, o):
        if isinstance(o, _Jet):
            return _Jet(self.v + o.v, self.g + o.g, None if self.h is None else self.h + o.h)
        return _Jet(self.v + o, self.g, self.h)

    __radd__ = __add__

    def __neg__(self):
        return _Jet(-self.v, -self.g, None if self.h is None else -self.h)

    def __sub__(self, o):
        return self + (-o)

    def __rsub__(self, o):
        return (-self) + o

    def __mul__(self, o):
        if isinstance(o, _Jet):
            h = None
            if self.h is not None:
                r = self.h.shape[0]
                h = (self.h * o.v + o.h * self.v + self.g[:r, None] * o.g[None, :]
                     + o.g[:r, None] * self.g[None, :])
            return _Jet(self.v * o.v, self.g * o.v + o.g * self.v, h)
        return _Jet(self.v * o, self.g * o, None if self.h is None else self.h * o)

    __rmul__ = __mul__

    def __truediv__(self, o):
        if isinstance(o, _Jet):
            return self * o.recip()
        return self * (1.0 / o)

    def __rtruediv__(self, o):
        return self.recip() * o

    def _chain(self, f, f1, f2):
        h = None
        if self.h is not None:
            h = f1 * self.h + f2 * (self.g[: self.h.shape[0], None] * self.g[None, :])
        return _Jet(f, f1 * self.g, h)

    def recip(self):
        r = 1.0 / self.v
        return self._chain(r, -r * r, 2.0 * r * r * r)

    def sqrt(self):
        s = np.sqrt(self.v)
        return self._chain(s, 0.5 / s, -0.25 / (s * s * s))

    def cos(self):
        c, s = np.cos(self.v), np.sin(self.v)
        return self._chain(c, -s, -c)

    def sin(self):
        c, s = np.cos(self.v), np.sin(self.v)
        return self._chain(s, c, -s)

    def __getitem__(self, i):
        """Component ``i`` of a component-first jet, keeping the axis: (1, n)."""
        sl = slice(i, i + 1)
        return _Jet(self.v[sl], self.g[:, sl], None if self.h is None else self.h[:, :, sl])

    def nodes(self, mat):
        """``sum_c self[c] mat[c]`` for a list-free jet of per-frame rows: (N,) -> (N, n_t)."""
        return _Jet(self.v[..., None] * mat, self.g[..., None] * mat,
                    None if self.h is None else self.h[..., None] * mat)

    def matmul(self, mat):
        """Linear map on the last axis: ``v @ mat`` and the same for the derivatives."""
        return _Jet(self.v @ mat, self.g @ mat, None if self.h is None else self.h @ mat)


class _Val:
    """A :class:`_Jet` without derivatives (the lengths alone): the same operations on values."""

    __slots__ = ("v",)
    __array_ufunc__ = None

    def __init__(self, v):
        self.v = v

    def __add__(self, o):
        return _Val(self.v + (o.v if isinstance(o, _Val) else o))

    __radd__ = __add__

    def __neg__(self):
        return _Val(-self.v)

    def __sub__(self, o):
        return _Val(self.v - (o.v if isinstance(o, _Val) else o))

    def __rsub__(self, o):
        return _Val(o - self.v)

    def __mul__(self, o):
        return _Val(self.v * (o.v if isinstance(o, _Val) else o))

    __rmul__ = __mul__

    def recip(self):
        return _Val(1.0 / self.v)

    def sqrt(self):
        return _Val(np.sqrt(self.v))

    def cos(self):
        return _Val(np.cos(self.v))

    def sin(self):
        return _Val(np.sin(self.v))

    def matmul(self, mat):
        return _Val(self.v @ mat)


def _column(a):
    """Per-frame (n,) jet or value as a column (n, 1) broadcasting over the nodes."""
    if isinstance(a, _Val):
        return _Val(a.v[:, None])
    return _Jet(a.v[:, None], a.g[..., None])


def _where(mask, a: _Jet, b: _Jet) -> _Jet:
    return _Jet(np.where(mask, a.v, b.v), np.where(mask, a.g, b.g),
                None if a.h is None else np.where(mask, a.h, b.h))


def _atan2(y: _Jet, x: _Jet) -> _Jet:
    """First-order jet of ``arctan2(y, x)``."""
    if isinstance(y, _Val):
        return _Val(np.arctan2(y.v, x.v))
    r2 = x.v * x.v + y.v * y.v
    return _Jet(np.arctan2(y.v, x.v), (x.v * y.g - y.v * x.g) / r2)


def _bilinear(t, a: _Jet, b: _Jet) -> _Jet:
    """Jet of ``out_m = sum_ij t[m, i, j] a_i b_j`` (component-first jets)."""
    ta = np.einsum("mij,in->mjn", t, a.v)
    tb = np.einsum("mij,jn->min", t, b.v)
    v = np.einsum("min,in->mn", tb, a.v)
    g = np.einsum("min,kin->kmn", tb, a.g) + np.einsum("mjn,kjn->kmn", ta, b.g)
    h = None
    if a.h is not None:
        r = a.h.shape[0]
        ga = np.einsum("xmjn,yjn->xymn", np.einsum("mij,xin->xmjn", t, a.g[:r]), b.g)
        gb = np.einsum("xmin,yin->xymn", np.einsum("mij,xjn->xmin", t, b.g[:r]), a.g)
        h = (np.einsum("min,xyin->xymn", tb, a.h) + np.einsum("mjn,xyjn->xymn", ta, b.h)
             + ga + gb)
    return _Jet(v, g, h)


def _cat(jets) -> _Jet:
    """Stack component-first jets along the component axis."""
    return _Jet(np.concatenate([j.v for j in jets]), np.concatenate([j.g for j in jets], axis=1),
                None if jets[0].h is None else np.concatenate([j.h for j in jets], axis=2))


def _quat_tensor(kind):
    """``t`` (m, 4, 4) of a bilinear quaternion product: ``"conj"`` = (j, k) parts of ``a* b``
    ... rows 0, 2, 3 of ``a* b``; ``"sym"`` = ``vect(a i b* + b i a*)``; ``"dot"`` = ``a . b``."""
    eye = np.eye(4)
    if kind == "dot":
        return eye[None]
    out = np.empty((3, 4, 4))
    for i in range(4):
        for j in range(4):
            if kind == "conj":
                out[:, i, j] = qmul(qconj(eye[i]), eye[j])[[0, 2, 3]]
            else:
                out[:, i, j] = (qmul(qmul(eye[i], eye[1]), qconj(eye[j]))
                                + qmul(qmul(eye[j], eye[1]), qconj(eye[i])))[1:]
    return out


_CONJ = _quat_tensor("conj")   # rows: a.b (scalar of a* b), then the j and k parts of a* b
_SYM = _quat_tensor("sym")
_DOT4 = _quat_tensor("dot")
_DOT3 = np.eye(3)[None]


def _dot(a, b):
    out = a[0] * b[0]
    for x, y in zip(a[1:], b[1:], strict=True):
        out = out + x * y
    return out


def _hopf(d):
    """``B = sqrt|d| n_d`` (phi = 0) as in :func:`phshape.geometry.quaternion.cf_hopf`."""
    dx, dy, dz = d
    nd = (dx * dx + dy * dy + dz * dz).sqrt()
    perp = dy * dy + dz * dz
    pos = dx.v >= 0.0
    with np.errstate(invalid="ignore", divide="ignore"):
        alt = perp / _where(pos, nd - dx + 1.0, nd - dx)
    npx = _where(pos, nd + dx, alt)
    sb = (0.5 * npx).sqrt()
    inv = 0.5 / sb
    return [0.0 * sb, sb, dy * inv, dz * inv]


# --------------------------------------------------------------------------------------------
# Energy jets and the angle derivative
# --------------------------------------------------------------------------------------------


@lru_cache(maxsize=8)
def _energy_rule(n):
    t, w = gauss_legendre(n)
    bw = np.ascontiguousarray((bernstein(t, 2) * [2.0, 1.0, 2.0]).T)  # (3, n): w = vect(A* A')
    bs = np.ascontiguousarray(bernstein(t, 4).T)                      # (5, n): sigma
    return np.asarray(w), bw, bs


@dataclass(frozen=True)
class EnergyJets:
    """Bending energy and its derivatives in ``x = (phi0, phi2, dp_x, dp_y, dp_z)``.

    Attributes
    ----------
    energy : ndarray, shape (n,)
    grad : ndarray, shape (5, n)
    hess : ndarray, shape (2, 5, n)
        The Hessian's rows of ``phi0, phi2`` (``H`` = ``hess[:, :2]``, ``M`` = ``hess[:, 2:]``).
    preimage : ndarray, shape (3, 4, n)
        ``A0, A1, A2`` (standard frame, component-first).
    preimage_grad : ndarray, shape (5, 3, 4, n)
        Their first derivatives in ``x``.
    """

    energy: np.ndarray
    grad: np.ndarray
    hess: np.ndarray
    preimage: np.ndarray
    preimage_grad: np.ndarray


def energy_jets(u0, u1, dp, phi0, phi2, *, length=None, n_nodes: int = 20) -> EnergyJets:
    """Bending energy of the quintic (module docstring), its exact gradient and the angle rows
    of its exact Hessian.

    Parameters
    ----------
    u0, u1 : ndarray, shape (n, 3)
        Unit base and tip tangents in the standard frame.
    dp : ndarray, shape (n, 3)
        Tip minus base in the standard frame (mm).
    phi0, phi2 : ndarray, shape (n,)
        Free angles (standard frame).
    length : ndarray, shape (n,), optional
        End-derivative magnitude (``tangent_scale="length"``); default the chord ``|dp|``.
    n_nodes : int
        Gauss-Legendre nodes of the energy rule.
    """
    n = dp.shape[0]
    k, rows = 5, 2  # variables; Hessian rows kept (the angles': H and M)
    # jets are component-first: a quaternion's value is (4, n), a scalar's (1, n)

    def var(value, first):
        value = np.atleast_2d(np.asarray(value, dtype=float))
        m = value.shape[0]
        g = np.zeros((k, m, n))
        g[first + np.arange(m), np.arange(m)] = 1.0
        return _Jet(value, g, np.zeros((rows, k, m, n)))

    p0, p2 = var(phi0, 0), var(phi2, 1)
    x = var(np.asarray(dp, dtype=float).T, 2)                  # (3, n)
    if length is None:
        s = _bilinear(_DOT3, x, x).sqrt()
    else:
        s = _Jet(np.asarray(length, dtype=float)[None], np.zeros((k, 1, n)),
                 np.zeros((rows, k, 1, n)))
    rs = s.sqrt()

    def end(u, phi):
        q = hopf_preimage(u, 0.0).T                            # (4, n)
        qi = np.stack([-q[1], q[0], q[3], -q[2]])              # q i
        return rs * (phi.cos() * q + phi.sin() * qi)           # sqrt(s) q exp(phi i)

    a0, a2 = end(u0, p0), end(u1, p2)
    d = 120.0 * x - s * (15.0 * (u0 + u1).T) + 5.0 * _bilinear(_SYM, a0, a2)
    b = _cat(_hopf([d[i] for i in range(3)]))
    a1 = 0.25 * b - 0.75 * (a0 + a2)
    m01, m02, m12 = (_bilinear(_CONJ, p, q) for p, q in ((a0, a1), (a0, a2), (a1, a2)))
    sq0, sq1, sq2 = (_bilinear(_DOT4, q, q) for q in (a0, a1, a2))
    cs = _cat([sq0, m01[0], (2.0 * m02[0] + 4.0 * sq1) / 6.0, m12[0], sq2])
    cj = _cat([m01[1], m02[1], m12[1]])
    ck = _cat([m01[2], m02[2], m12[2]])
    e, grad, hess = _integrate_energy(cj, ck, cs, n_nodes)
    pre = np.stack([a0.v, a1.v, a2.v])                          # (3, 4, n)
    pre_g = np.stack([a0.g, a1.g, a2.g], axis=1)                 # (5, 3, 4, n)
    return EnergyJets(e, grad, hess, pre, pre_g)


def _integrate_energy(cj, ck, cs, n_nodes):
    """``E = int 4 (w_j^2 + w_k^2) / sigma^3`` and its derivatives from the coefficient jets.

    ``w_j, w_k`` (quadratic) and ``sigma`` (quartic) are Bernstein polynomials whose coefficient
    jets are ``cj, ck`` (3, n) and ``cs`` (5, n). With ``x = (w_j, w_k, sigma)`` at a node and
    ``f(x) = 4 (w_j^2 + w_k^2) / sigma^3``: ``E_a = sum w f_x . x_a`` and
    ``E_ab = sum w (f_x . x_ab + x_a^T f_xx x_b)``; ``x_ab`` is linear in the coefficients'
    Hessians, so the first term is contracted on the coefficients, not at the nodes. The rows
    ``a`` are the ``R`` rows the coefficient jets carry.
    """
    w, bw, bs = _energy_rule(n_nodes)
    wj, wk, sig = cj.v.T @ bw, ck.v.T @ bw, cs.v.T @ bs          # (n, n_t)
    gj = np.swapaxes(cj.g, 1, 2) @ bw                            # (K, n, n_t)
    gk = np.swapaxes(ck.g, 1, 2) @ bw
    gs = np.swapaxes(cs.g, 1, 2) @ bs
    i1 = 1.0 / sig
    i3 = i1 * i1 * i1
    i4 = i3 * i1
    p = wj * wj + wk * wk
    fj, fk, fs = 8.0 * wj * i3, 8.0 * wk * i3, -12.0 * p * i4
    energy = (4.0 * p * i3) @ w
    grad = (gj * fj + gk * fk + gs * fs) @ w
    hess = (np.einsum("abcn,nc->abn", cj.h, (fj * w) @ bw.T)
            + np.einsum("abcn,nc->abn", ck.h, (fk * w) @ bw.T)
            + np.einsum("abcn,nc->abn", cs.h, (fs * w) @ bs.T))
    yj = w * (8.0 * i3 * gj - 24.0 * i4 * wj * gs)
    yk = w * (8.0 * i3 * gk - 24.0 * i4 * wk * gs)
    ys = w * (-24.0 * i4 * (wj * gj + wk * gk) + 48.0 * p * i4 * i1 * gs)
    r = cj.h.shape[0]                                                 # the Hessian rows kept
    xx = np.concatenate([gj[:r], gk[:r], gs[:r]], axis=-1).transpose(1, 0, 2)  # (n, R, 3 n_t)
    yy = np.concatenate([yj, yk, ys], axis=-1).transpose(1, 2, 0)   # (n, 3 n_t, K)
    hess = hess + np.moveaxis(xx @ yy, 0, -1)
    return energy, grad, hess


def angle_derivative(jets: EnergyJets):
    """``dphi/d(dp) = -H^-1 M`` (n, 2, 3) and where ``H`` is positive definite (n,)."""
    hess = np.moveaxis(jets.hess, -1, 0)  # (n, 2, 5): the angle rows
    h, m = hess[:, :2, :2], hess[:, :2, 2:]
    det = h[:, 0, 0] * h[:, 1, 1] - h[:, 0, 1] * h[:, 1, 0]
    pd = np.isfinite(det) & (det > 0) & (h[:, 0, 0] > 0) & np.all(np.isfinite(m), axis=(1, 2))
    out = np.zeros((hess.shape[0], 2, 3))
    if np.any(pd):
        out[pd] = -np.linalg.solve(h[pd], m[pd])
    return out, pd


# --------------------------------------------------------------------------------------------
# Tube lengths and their derivative
# --------------------------------------------------------------------------------------------


@lru_cache(maxsize=8)
def _panels(n_panels: int, order: int):
    """Composite Gauss-Legendre nodes/weights on [0, 1] and the node -> Legendre table."""
    x, w = np.polynomial.legendre.leggauss(order)
    edges = np.linspace(0.0, 1.0, n_panels + 1)
    half = 0.5 * np.diff(edges)
    h = (edges[:-1, None] + half[:, None] * (x[None, :] + 1.0)).ravel()
    weights = (half[:, None] * w[None, :]).ravel()
    vander = np.polynomial.legendre.legvander(x, order - 1)
    leg = (2.0 * np.arange(order)[:, None] + 1.0) / 2.0 * (w[None, :] * vander.T)
    return h, weights, leg


def _partial(x_end, n_panels: int, order: int):
    """Weights ``W`` (n, n_h) with ``int_0^x_end f = W @ f`` (Legendre interpolant on the last
    panel, as :func:`phshape.kinematics.tubes.tube_lengths`) and ``P`` (n, n_h) with
    ``f(x_end) ~ P @ f`` (the same interpolant's value)."""
    h, w, leg = _panels(n_panels, order)
    x_end = np.clip(np.asarray(x_end, dtype=float), 0.0, 1.0)
    n = x_end.shape[0]
    panel = np.minimum((x_end * n_panels).astype(int), n_panels - 1)
    half = 0.5 / n_panels
    xi = (x_end - panel / n_panels) / half - 1.0
    p = np.polynomial.legendre.legvander(xi, order)
    integ = np.empty((n, order))
    integ[:, 0] = xi + 1.0
    m = np.arange(1, order)
    integ[:, 1:] = (p[:, 2:] - p[:, :-2]) / (2.0 * m + 1.0)
    node_panel = np.repeat(np.arange(n_panels), order)
    weights = np.where(node_panel[None, :] < panel[:, None], w[None, :], 0.0)
    interp = np.zeros((n, h.size))
    rows = np.arange(n)[:, None]
    cols = panel[:, None] * order + np.arange(order)[None, :]
    weights[rows, cols] = half * integ @ leg
    interp[rows, cols] = p[:, :order] @ leg
    return weights, interp


def _vect_sandwich_tensor(u):
    """``T`` (3, 4, 4) with ``vect(a u b*)_m = sum_ij T[m, i, j] a_i b_j``."""
    eye = np.eye(4)
    out = np.empty((3, 4, 4))
    for i in range(4):
        for j in range(4):
            out[:, i, j] = qmul(qmul(eye[i], u), qconj(eye[j]))[1:]
    return out


@lru_cache(maxsize=8)
def _tube_tensors(n_nodes: int, order: int):
    """Constant maps from the preimage products ``P[k, l, i, j] = A_k,i A_l,j`` (144) to the
    quartic Bernstein coefficients (11 x 5, 144) of the polynomials the tube lengths need,
    the quartic basis at the nodes (n_h, 5), ``A_0 (j, k) A_0*`` from ``P[0, 0]`` (6, 16) and
    the cumulative weights (n_h, n_h). The polynomials: ``r''`` (3),
    ``A j A*`` (3), ``A k A*`` (3) (the Euler-Rodrigues frame times sigma), ``sigma`` and
    ``chi1 sigma`` (docs/ph_math.md §5), with ``A(h) = sum_k A_k b_k(h)`` (quadratic Bernstein)."""
    h, _, _ = _panels(n_nodes // order, order)
    b = np.stack([(1 - h) ** 2, 2 * h * (1 - h), h**2])       # (3, n_h)
    db = np.stack([-2 * (1 - h), 2 - 4 * h, 2 * h])
    bb = b[:, None] * b[None, :]                               # (3, 3, n_h)
    dbb = db[:, None] * b[None, :] + b[:, None] * db[None, :]
    bdb = b[:, None] * db[None, :]
    ti, tj, tk = (_vect_sandwich_tensor(np.eye(4)[c]) for c in (1, 2, 3))
    omega = np.zeros((4, 4))  # chi1 sigma = sum_kl Omega(A_k, A_l) b_k b_l'
    omega[0, 1], omega[1, 0], omega[2, 3], omega[3, 2] = 2.0, -2.0, -2.0, 2.0
    rows = ([np.einsum("mij,klt->mtklij", ti, dbb)]
            + [np.einsum("mij,klt->mtklij", t, bb) for t in (tj, tk)]
            + [np.einsum("ij,klt->tklij", np.eye(4), bb)[None],
               np.einsum("ij,klt->tklij", omega, bdb)[None]])
    out = np.concatenate(rows, axis=0).reshape(11, h.size, 144)
    # every row is a polynomial of degree <= 4 in h: factor it through the quartic Bernstein
    # basis, (11, n_h, 144) = B4 (n_h, 5) x coef (11, 5, 144), exact up to rounding
    b4 = bernstein(h, 4)
    coef = np.linalg.lstsq(b4, np.moveaxis(out, 1, 0).reshape(h.size, -1), rcond=None)[0]
    coef = np.moveaxis(coef.reshape(5, 11, 144), 0, 1).reshape(55, 144)
    start = np.concatenate([tj, tk], axis=0).reshape(6, 16)  # A_0 (j, k) A_0* from P[0, 0]
    cumul, _ = _partial(h, n_nodes // order, order)          # int_0^{h_node}
    return np.ascontiguousarray(coef), np.ascontiguousarray(b4), start, cumul


def _node_jet(q, row):
    """Jet (n, n_h) of row ``row`` of the node quantities ``q`` (value (11, n_h, n), derivative
    (K, 11, n_h, n), or None: values only)."""
    if q[1] is None:
        return _Val(q[0][row].T)
    return _Jet(q[0][row].T, np.swapaxes(q[1][:, row], 1, 2))


def tube_length_derivatives(preimage, preimage_dot, normal0, radius_base, radius_tip, angles,
                            junction_h=None, junction_fraction=None, *, n_nodes: int = 32,
                            order: int = 16):
    """Tube lengths and their derivatives along given preimage directions.

    Parameters
    ----------
    preimage : ndarray, shape (3, 4, n)
        ``A0, A1, A2`` component-first (any frame in which ``normal0`` is given).
    preimage_dot : ndarray, shape (K, 3, 4, n)
        Derivatives of the preimage along ``K`` directions.
    normal0 : ndarray, shape (n, 3)
        Base frame x (unit, normal to the base tangent), same frame.
    radius_base, radius_tip : float
    angles : ndarray, shape (n_tubes,)
    junction_h, junction_fraction : ndarray, shape (n,), optional
        Junction parameter and the arc-length fraction that defines it; given both, the
        section-1 lengths are returned as well.
    n_nodes, order : int
        Composite Gauss-Legendre rule (as :func:`phshape.kinematics.tubes.tube_lengths`).

    Returns
    -------
    lengths : ndarray, shape (n, n_tubes) or (n, 2 n_tubes)
        ``L`` (then ``l``) as :func:`phshape.kinematics.tubes.tube_lengths_many` computes them.
    derivative : ndarray, shape (n, n_tubes or 2 n_tubes, K)
    """
    n_panels = n_nodes // order
    h, w, _ = _panels(n_panels, order)
    coef, b4, start, cumul = _tube_tensors(n_nodes, order)
    k, n = preimage_dot.shape[0], preimage.shape[-1]
    # products P[k, l, i, j] = A_k,i A_l,j and their derivatives (none: K = 0, lengths only)
    pv = (preimage[:, None, :, None] * preimage[None, :, None, :]).reshape(144, n)
    pg = preimage_dot[:, :, None, :, None] * preimage[None, None, :, None, :]
    pg = (pg + np.swapaxes(np.swapaxes(pg, 1, 2), 3, 4)).reshape(k, 144, n)
    q = (b4 @ (coef @ pv).reshape(11, 5, n),
         b4 @ (coef @ pg).reshape(k, 11, 5, n) if k else None)
    d2 = [_node_jet(q, r) for r in range(3)]
    ej = [_node_jet(q, r) for r in range(3, 6)]
    ek = [_node_jet(q, r) for r in range(6, 9)]
    sig, chis = _node_jet(q, 9), _node_jet(q, 10)
    p00v = pv.reshape(3, 3, 16, n)[0, 0]
    p00g = pg.reshape(k, 3, 3, 16, n)[:, 0, 0]
    e0v, e0g = start @ p00v, start @ p00g                      # (6, n), (K, 6, n)
    n0 = np.asarray(normal0, dtype=float).T                    # (3, n)
    if k:
        theta0 = _atan2(_Jet(np.sum(n0 * e0v[3:], 0), np.sum(n0 * e0g[:, 3:], 1)),
                        _Jet(np.sum(n0 * e0v[:3], 0), np.sum(n0 * e0g[:, :3], 1)))
    else:
        theta0 = _Val(np.arctan2(np.sum(n0 * e0v[3:], 0), np.sum(n0 * e0v[:3], 0)))
    inv_sig = sig.recip()
    theta = -((chis * inv_sig).matmul(cumul.T))
    ang = theta + _column(theta0)
    ca, sa = ang.cos(), ang.sin()
    # n1 = cos e2 + sin e3, n2 = e1 x n1 = cos e3 - sin e2, so with P = r''.(A j A*),
    # Q = r''.(A k A*): r''.(cos psi n1 + sin psi n2) = (P cos(ang+psi) + Q sin(ang+psi))/sigma
    pp, qq = _dot(d2, ej), _dot(d2, ek)
    total = sig.matmul(w)                                       # S (n,)
    inv_total = total.recip()
    inv_t = _column(inv_total)
    dr = radius_tip - radius_base
    drho = dr * sig * inv_t
    rho = radius_base + dr * (sig.matmul(cumul.T) * inv_t)
    k_over = rho * inv_sig * inv_sig
    drho2 = drho * drho
    # P cos(ang + psi) + Q sin(ang + psi) = cos psi (P ca + Q sa) + sin psi (Q ca - P sa): the
    # two jets once, then a linear combination per tube
    kc, ks = k_over * (pp * ca + qq * sa), k_over * (qq * ca - pp * sa)
    speeds = []
    for psi in np.asarray(angles, dtype=float):
        u = sig - (kc * np.cos(psi) + ks * np.sin(psi))
        speeds.append((u * u + drho2).sqrt())
    vals = [sp.matmul(w) for sp in speeds]
    out_v = [v.v for v in vals]
    if not k:
        if junction_h is not None:
            wts, _ = _partial(junction_h, n_panels, order)
            out_v += [np.einsum("nj,nj->n", wts, sp.v) for sp in speeds]
        out = np.stack(out_v, axis=1)
        return out, np.zeros(out.shape + (0,))
    out_g = [v.g for v in vals]
    if junction_h is not None:
        wts, interp = _partial(junction_h, n_panels, order)
        sig_j = np.einsum("nj,nj->n", interp, sig.v)
        dsj = np.einsum("nj,knj->kn", wts, sig.g)
        dhj = (junction_fraction * total.g - dsj) / sig_j      # (K, n)
        for sp in speeds:
            out_v.append(np.einsum("nj,nj->n", wts, sp.v))
            out_g.append(np.einsum("nj,knj->kn", wts, sp.g)
                         + np.einsum("nj,nj->n", interp, sp.v) * dhj)
    return np.stack(out_v, axis=1), np.moveaxis(np.stack(out_g, axis=-1), 0, -1)
