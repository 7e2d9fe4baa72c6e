"""Spatial PH quintic C1 Hermite interpolants (Farouki et al. 2008; PH_MATH §2, §3).

Construction (PH_MATH §2.1), done in the *standard frame* of each frame's data: translate the
base to 0 and rotate so that ``di + df`` lies along ``+i`` (PH_MATH §3; fallback axes: the chord,
then any perpendicular of ``di``), then use ``u = i`` and ``phi1 = 0``::

    A0 = sqrt|di| n_i exp(phi0 i),   A2 = sqrt|df| n_f exp(phi2 i)
    c  = 120 (pf - pi) - 15 (di + df)
    d  = c + 5 (A0 i A2* + A2 i A0*)
    B  = sqrt|d| n_d                 (phi1 = 0)
    A1 = B/4 - 3 (A0 + A2)/4

The curve depends on the two free angles ``(phi0, phi2)`` (a torus); they are reported in the
standard frame. The preimage (``A0, A1, A2``) is rotated back to the original frame (``u = i``
there too). Selections:

``min-energy``  global minimum of the chosen energy over the torus: the best point of a
                coarse ``GRID x GRID`` grid (``GRID_NODES``-point rule) and the CC choice as
                seeds, then a vectorised modified-Newton trust-region iteration (7-point
                finite-difference gradient and Hessian, eigenvalues floored) on both seeds for
                all frames at once (``SEARCH_NODES``-point rule); the winner's energy is
                re-evaluated with 64 nodes and compared with CC's, and CC is kept when it is
                lower, so the result is never above CC.
``cc``          the closed-form near-optimal choice of [1] eqs. (87)-(88) with the factor-2
                correction of ``w_h`` (PH_MATH §2.4), then the HC rule for ``alpha``.
``zero``        ``phi0 = phi2 = 0`` in standard form (STD-ZERO; rotation invariant).

Length bounds (thesis eq. 3.107) restrict ``beta = phi2 - phi0`` through the closed-form arc
length [1] eq. (62); they apply to ``min-energy`` only (seeds outside the bounds are discarded,
Newton steps leaving them are rejected, so a bound-active optimum is approached from inside).
"""

from __future__ import annotations

import numpy as np

from phshape.curves._hermite import prepare_hermite, status_from_reason
from phshape.curves.base import BezierCurve
from phshape.errors import InputError
from phshape.geometry.frames import any_perpendicular, rotation_to_x
from phshape.geometry.quadrature import gauss_legendre
from phshape.geometry.quaternion import hopf_preimage, qmul, quat_from_matrix, sandwich

__all__ = ["QuinticPHCurve", "SELECTIONS", "ENERGIES"]

SELECTIONS = ("min-energy", "cc", "zero")
ENERGIES = ("bending", "total")
TWO_PI = 2.0 * np.pi

# search settings (module constants so tests and benchmarks can see them)
GRID = 8           # coarse grid GRID x GRID over (phi0, phi2)
GRID_NODES = 6     # Gauss-Legendre nodes on the coarse grid
SEARCH_NODES = 12  # Gauss-Legendre nodes during the Newton refinement
POLISH_ITERS = 0   # extra Newton iterations with FINAL_NODES on the winner
N_SEEDS = 2        # 1: refine only the better of (grid best, CC); 2: refine both
FINAL_NODES = 64   # nodes for the reported energies
NEWTON_ITERS = 8
FD_STEP = 1e-4
CHUNK = 512        # frames per block (keeps temporaries in cache)


def _rot_i(a, phi):
    """``a exp(phi i)`` for quaternions a (..., 4) and angles phi (...)."""
    c, s = np.cos(phi), np.sin(phi)
    a0, a1, a2, a3 = np.moveaxis(a, -1, 0)
    return np.stack([a0 * c - a1 * s, a0 * s + a1 * c, a2 * c + a3 * s, a3 * c - a2 * s], axis=-1)


def _vect_jk_conj_prod(a, b):
    """(j, k) components of vect(a* b), each shape (...)."""
    a0, a1, a2, a3 = np.moveaxis(a, -1, 0)
    b0, b1, b2, b3 = np.moveaxis(b, -1, 0)
    # vect(a* b) = a0 b - b0 a - a x b
    j = a0 * b2 - b0 * a2 - (a3 * b1 - a1 * b3)
    k = a0 * b3 - b0 * a3 - (a1 * b2 - a2 * b1)
    return j, k


def _preimage(a0_0, a2_0, c, phi0, phi2, phi1=0.0):
    """Preimage for angles (PH_MATH §2.1), u = i, phi1 = 0.

    a0_0, a2_0 : (n, 1, 4) preimages at angle 0; c : (n, 1, 3); phi0, phi2 : (n, G).
    Returns A0, A1, A2 (n, G, 4) and d (n, G, 3).
    """
    a0 = _rot_i(a0_0, phi0)
    a2 = _rot_i(a2_0, phi2)
    d = c + 5.0 * (sandwich(a0, a2) + sandwich(a2, a0))
    b = hopf_preimage(d, phi1)
    a1 = 0.25 * b - 0.75 * (a0 + a2)
    return a0, a1, a2, d


class _Rule:
    """Gauss-Legendre rule with the Bernstein matrices the bending energy needs."""

    def __init__(self, n):
        t, w = gauss_legendre(n)
        s = 1.0 - t
        self.w = np.asarray(w)
        # w(t) = 2 [(1-t)^2 M01 + t(1-t) M02 + t^2 M12]  (vect(A* A') of the quadratic preimage)
        self.bw = 2.0 * np.stack([s * s, t * s, t * t])
        # sigma(t) quartic Bernstein (PH_MATH §2.2, [1] eq. 24)
        self.bs = np.stack([s**4, 4 * t * s**3, 6 * t**2 * s**2, 4 * t**3 * s, t**4])


_RULES: dict[int, _Rule] = {}


def _rule(n):
    if n not in _RULES:
        _RULES[n] = _Rule(n)
    return _RULES[n]


def _bending(a0, a1, a2, n_nodes):
    """ERMF = int rho / sigma^3 dt with rho = 4 (w_j^2 + w_k^2), w = vect(A* A') (PH_MATH §5)."""
    r = _rule(n_nodes)
    j01, k01 = _vect_jk_conj_prod(a0, a1)
    j02, k02 = _vect_jk_conj_prod(a0, a2)
    j12, k12 = _vect_jk_conj_prod(a1, a2)
    wj = np.stack([j01, j02, j12], axis=-1) @ r.bw
    wk = np.stack([k01, k02, k12], axis=-1) @ r.bw
    sig = _sigma_coeffs(a0, a1, a2) @ r.bs
    return (4.0 * (wj * wj + wk * wk) / (sig * sig * sig)) @ r.w


def _sigma_coeffs(a0, a1, a2):
    """Bernstein coefficients of sigma = |A|^2 ([1] eq. 24), shape (..., 5)."""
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


def _hodograph(a0, a1, a2):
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


def _total(a0, a1, a2, n_nodes):
    """E = int (kappa^2 + tau^2) sigma dt from the hodograph (PH_MATH §5)."""
    t, w = gauss_legendre(n_nodes)
    hod = _hodograph(a0, a1, a2)  # (..., 5, 3)
    s = 1.0 - t
    b4 = np.stack([s**4, 4 * t * s**3, 6 * t**2 * s**2, 4 * t**3 * s, t**4], axis=-1)
    b3 = np.stack([s**3, 3 * t * s**2, 3 * t**2 * s, t**3], axis=-1)
    b2 = np.stack([s**2, 2 * t * s, t**2], axis=-1)
    d1h = 4.0 * np.diff(hod, axis=-2)
    d2h = 3.0 * np.diff(d1h, axis=-2)
    r1 = np.einsum("ti,...ic->...tc", b4, hod)
    r2 = np.einsum("ti,...ic->...tc", b3, d1h)
    r3 = np.einsum("ti,...ic->...tc", b2, d2h)
    cr = np.cross(r1, r2)
    cr2 = np.sum(cr * cr, axis=-1)
    sig = np.sqrt(np.sum(r1 * r1, axis=-1))
    kap2 = cr2 / sig**6
    with np.errstate(invalid="ignore", divide="ignore"):
        straight = np.sqrt(cr2) <= 1e-8 * sig * np.linalg.norm(r2, axis=-1)
        tau = np.where(straight, 0.0, np.sum(cr * r3, axis=-1) / np.where(straight, 1.0, cr2))
    return ((kap2 + tau * tau) * sig) @ w


def _length(a0, a2, d, ndi, ndf):
    """Closed-form arc length, [1] eq. (62): L = (15(|di|+|df|) + |d| - 10 A0.A2)/120."""
    return (15.0 * (ndi + ndf) + np.linalg.norm(d, axis=-1)
            - 10.0 * np.sum(a0 * a2, axis=-1)) / 120.0



def _fast_bending(q0, q2, c, phi0, phi2, rule):
    """Bending energy from the angles, component-wise (the hot loop of the search).

    q0, q2 : 4-tuples of (n, 1) arrays, the preimages at angle 0; c : 3-tuple of (n, 1);
    phi0, phi2 : (n, G). Same mathematics as ``_preimage`` + ``_bending``.
    """
    c0, s0 = np.cos(phi0), np.sin(phi0)
    c2, s2 = np.cos(phi2), np.sin(phi2)
    # A exp(phi i)
    a0 = (q0[0] * c0 - q0[1] * s0, q0[0] * s0 + q0[1] * c0,
          q0[2] * c0 + q0[3] * s0, q0[3] * c0 - q0[2] * s0)
    a2 = (q2[0] * c2 - q2[1] * s2, q2[0] * s2 + q2[1] * c2,
          q2[2] * c2 + q2[3] * s2, q2[3] * c2 - q2[2] * s2)
    # A0 i A2* + A2 i A0* = 2 sym part; with X = A0 i: vect(X A2*) + vect(A2 i A0*)
    x0, x1, x2, x3 = -a0[1], a0[0], a0[3], -a0[2]
    y0, y1, y2, y3 = -a2[1], a2[0], a2[3], -a2[2]
    b0, b1, b2, b3 = a2
    e0, e1, e2, e3 = a0
    sx = (-x0 * b1 + x1 * b0 - x2 * b3 + x3 * b2) + (-y0 * e1 + y1 * e0 - y2 * e3 + y3 * e2)
    sy = (-x0 * b2 + x1 * b3 + x2 * b0 - x3 * b1) + (-y0 * e2 + y1 * e3 + y2 * e0 - y3 * e1)
    sz = (-x0 * b3 - x1 * b2 + x2 * b1 + x3 * b0) + (-y0 * e3 - y1 * e2 + y2 * e1 + y3 * e0)
    dx = c[0] + 5.0 * sx  # d = c + 5 (A0 i A2* + A2 i A0*), [1] eq. (51)
    dy = c[1] + 5.0 * sy
    dz = c[2] + 5.0 * sz
    # B = sqrt|d| n_d with phi1 = 0: B = (0, s, dy/(2s), dz/(2s)), s^2 = (|d| + dx)/2
    nd = np.sqrt(dx * dx + dy * dy + dz * dz)
    with np.errstate(invalid="ignore", divide="ignore"):
        npx = np.where(dx >= 0.0, nd + dx, (dy * dy + dz * dz) / (nd - dx))
        sb = np.sqrt(0.5 * npx)
        inv = 0.5 / sb
    bq = (0.0, sb, dy * inv, dz * inv)
    a1 = tuple(0.25 * bq[k] - 0.75 * (a0[k] + a2[k]) for k in range(4))

    def vjk(a, b):  # (j, k) of vect(a* b)
        return (a[0] * b[2] - b[0] * a[2] - (a[3] * b[1] - a[1] * b[3]),
                a[0] * b[3] - b[0] * a[3] - (a[1] * b[2] - a[2] * b[1]))

    def dot(a, b):
        return a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3]

    j01, k01 = vjk(a0, a1)
    j02, k02 = vjk(a0, a2)
    j12, k12 = vjk(a1, a2)
    sh = j01.shape
    jk = np.stack([j01, j02, j12, k01, k02, k12], axis=-1).reshape(-1, 3)
    w = (jk @ rule.bw).reshape(-1, 2, rule.w.shape[0])  # (N, 2, n_t): w_j, w_k at the nodes
    sc = np.stack([dot(a0, a0), dot(a0, a1), (2.0 * dot(a0, a2) + 4.0 * dot(a1, a1)) / 6.0,
                   dot(a1, a2), dot(a2, a2)], axis=-1).reshape(-1, 5)
    sig = sc @ rule.bs  # (N, n_t)
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        w *= w
        num = w[:, 0] + w[:, 1]
        den = sig * sig
        den *= sig
        num /= den
        return (num @ (4.0 * rule.w)).reshape(sh)


class _Problem:
    """Standard-frame data of a block of frames, with vectorised energy evaluation."""

    def __init__(self, di, df, dp, energy, lmin, lmax):
        self.di, self.df = di, df
        self.ndi = np.linalg.norm(di, axis=-1)[:, None]
        self.ndf = np.linalg.norm(df, axis=-1)[:, None]
        self.a0 = hopf_preimage(di, 0.0)[:, None, :]
        self.a2 = hopf_preimage(df, 0.0)[:, None, :]
        self.c = (120.0 * dp - 15.0 * (di + df))[:, None, :]  # [1] eq. (50)
        self.energy = energy
        self.q0 = tuple(self.a0[..., k] for k in range(4))
        self.q2 = tuple(self.a2[..., k] for k in range(4))
        self.cq = tuple(self.c[..., k] for k in range(3))
        self.lmin = lmin[:, None]
        self.lmax = lmax[:, None]
        self.bounded = bool(np.any(np.isfinite(lmin)) or np.any(np.isfinite(lmax)))

    def subset(self, idx):
        """The same problem restricted to frames ``idx`` (used to drop converged frames)."""
        new = object.__new__(_Problem)
        new.__dict__.update(self.__dict__)
        for name in ("di", "df", "ndi", "ndf", "a0", "a2", "c", "lmin", "lmax"):
            setattr(new, name, getattr(self, name)[idx])
        for name in ("q0", "q2", "cq"):
            setattr(new, name, tuple(v[idx] for v in getattr(self, name)))
        return new

    def preimage(self, phi0, phi2):
        return _preimage(self.a0, self.a2, self.c, phi0, phi2)

    def length(self, phi0, phi2):
        a0, _, a2, d = self.preimage(phi0, phi2)
        return _length(a0, a2, d, self.ndi, self.ndf)

    def raw(self, phi0, phi2, n_nodes):
        """Energy at angles (n, G) -> (n, G), ignoring the length bounds."""
        if self.energy == "bending":
            e = _fast_bending(self.q0, self.q2, self.cq, phi0, phi2, _rule(n_nodes))
        else:
            a0, a1, a2, _ = self.preimage(phi0, phi2)
            e = _total(a0, a1, a2, n_nodes)
        return np.where(np.isnan(e), np.inf, e)

    def __call__(self, phi0, phi2, n_nodes):
        """Energy at angles (n, G) -> (n, G); +inf outside the length bounds."""
        if self.energy == "bending" and not self.bounded:
            e = _fast_bending(self.q0, self.q2, self.cq, phi0, phi2, _rule(n_nodes))
            return np.where(np.isnan(e), np.inf, e)
        a0, a1, a2, d = self.preimage(phi0, phi2)
        if self.energy == "bending":
            e = _bending(a0, a1, a2, n_nodes)
        else:
            e = _total(a0, a1, a2, n_nodes)
        if self.bounded:
            ln = _length(a0, a2, d, self.ndi, self.ndf)
            slack = 1e-12 * ln
            e = np.where((ln >= self.lmin - slack) & (ln <= self.lmax + slack), e, np.inf)
        return np.where(np.isnan(e), np.inf, e)

    # -- CC ([1] §7, eqs. 85-88 with the factor-2 correction, PH_MATH §2.4) --------------------
    def cc_beta(self):
        di, df = self.di, self.df
        dp = (self.c[:, 0] + 15.0 * (di + df)) / 120.0
        ndi, ndf = self.ndi[:, 0], self.ndf[:, 0]
        ti = di / ndi[:, None]
        tf = df / ndf[:, None]
        w = 3.0 * dp - (di + df)
        de = tf - ti
        nde = np.linalg.norm(de, axis=-1, keepdims=True)
        e_hat = np.where(nde > 1e-12, de / np.where(nde > 1e-12, nde, 1.0), 0.0)
        w0 = w - np.sum(w * e_hat, axis=-1, keepdims=True) * e_hat
        # ellipse v(beta) = e cos(beta) + f sin(beta) = A0 i A2* + A2 i A0* (phi0 = 0, phi2 = beta)
        a0, a2 = self.a0[:, 0], self.a2[:, 0]
        e = sandwich(a0, a2) + sandwich(a2, a0)
        f = 2.0 * qmul(a0, a2 * np.array([1.0, -1.0, -1.0, -1.0]))[:, 1:]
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

    def hc_alpha(self, beta):
        """The alpha minimising |A1 - (A0+A2)/2|^2 at fixed beta ([1] eq. 86), closed form."""
        beta = np.asarray(beta)
        a0 = _rot_i(self.a0[:, 0], -beta / 2.0)
        a2 = _rot_i(self.a2[:, 0], beta / 2.0)
        d = self.c[:, 0] + 5.0 * (sandwich(a0, a2) + sandwich(a2, a0))
        b = hopf_preimage(d, 0.0)
        s = a0 + a2
        # maximise B.(S exp(alpha i)) = P cos(alpha) - Q sin(alpha)
        p = np.sum(b * s, axis=-1)
        bi = np.stack([-b[..., 1], b[..., 0], b[..., 3], -b[..., 2]], axis=-1)
        q = np.sum(bi * s, axis=-1)
        return np.arctan2(-q, p)

    def cc_angles(self):
        beta = self.cc_beta()
        alpha = self.hc_alpha(beta)
        return np.mod(alpha - beta / 2.0, TWO_PI), np.mod(alpha + beta / 2.0, TWO_PI)


_OFFSETS = np.array([[0, 0], [1, 0], [-1, 0], [0, 1], [0, -1], [1, 1], [-1, -1]], dtype=float)


def _newton_active(prob, x, n_nodes, n_iter):
    """:func:`_newton` one iteration at a time, dropping (frame, seed) pairs once converged.

    x : (n, 2) angles of independent pairs (prob has one row per pair) -> (n, 2), (n,).
    """
    n = x.shape[0]
    fx = np.full(n, np.inf)
    radius = np.full(n, 0.5)
    active = np.arange(n)
    sub = prob
    for _ in range(n_iter):
        if active.size == 0:
            break
        xa, fa, ra, step = _newton(sub, x[active][:, None, :], n_nodes, 1,
                                   radius=radius[active][:, None], return_state=True)
        x[active] = xa[:, 0]
        fx[active] = fa[:, 0]
        radius[active] = ra[:, 0]
        # converged once the step changes the energy by < 1e-13 (relative)
        keep = ~(step[:, 0] < 1e-13) & np.isfinite(fa[:, 0])
        active = active[keep]
        sub = sub.subset(keep)
    return x, fx


def _newton(prob, x, n_nodes, n_iter, radius=None, return_state=False):
    """Vectorised trust-region Newton on the torus for all frames and seeds at once.

    x : (n, S, 2) seeds -> refined angles (n, S, 2) and energies (n, S).
    """
    n, ns, _ = x.shape
    h = FD_STEP
    if radius is None:
        radius = np.full((n, ns), 0.5)
    fx = None
    pred = np.full((n, ns), np.inf)
    for _ in range(n_iter):
        pts = x[:, :, None, :] + h * _OFFSETS  # (n, S, 6, 2)
        f = prob(pts[..., 0].reshape(n, -1), pts[..., 1].reshape(n, -1), n_nodes)
        f = f.reshape(n, ns, 7)
        f0 = f[..., 0]
        fx = f0
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            g1 = (f[..., 1] - f[..., 2]) / (2 * h)
            g2 = (f[..., 3] - f[..., 4]) / (2 * h)
            h11 = (f[..., 1] - 2 * f0 + f[..., 2]) / h**2
            h22 = (f[..., 3] - 2 * f0 + f[..., 4]) / h**2
            # second-order mixed difference from the 7-point stencil
            h12 = (f[..., 5] + f[..., 6] - f[..., 1] - f[..., 2] - f[..., 3] - f[..., 4]
                   + 2 * f0) / (2 * h**2)
            # modified Newton: eigen-decompose the 2x2 Hessian and use |lambda| (floored), so
            # flat or slightly indefinite valleys are followed instead of stalling
            m = 0.5 * (h11 + h22)
            r = np.hypot(0.5 * (h11 - h22), h12)
            lam1, lam2 = m + r, m - r
            va = np.stack([h12, lam1 - h11], axis=-1)
            vb = np.stack([lam1 - h22, h12], axis=-1)
            na, nb = np.hypot(va[..., 0], va[..., 1]), np.hypot(vb[..., 0], vb[..., 1])
            v1 = np.where((na >= nb)[..., None], va / na[..., None], vb / nb[..., None])
            v1 = np.where(np.isfinite(v1), v1, np.array([1.0, 0.0]))
            v2 = np.stack([-v1[..., 1], v1[..., 0]], axis=-1)
            floor = 1e-8 * np.maximum(np.abs(lam1), np.abs(lam2)) + 1e-300
            c1 = -(g1 * v1[..., 0] + g2 * v1[..., 1]) / np.maximum(np.abs(lam1), floor)
            c2 = -(g1 * v2[..., 0] + g2 * v2[..., 1]) / np.maximum(np.abs(lam2), floor)
            p1 = c1 * v1[..., 0] + c2 * v2[..., 0]
            p2 = c1 * v1[..., 1] + c2 * v2[..., 1]
            norm = np.hypot(p1, p2)
            scale = np.where(norm > radius, radius / norm, 1.0)
            p1, p2 = p1 * scale, p2 * scale
            norm = np.minimum(norm, radius)
            ok = np.isfinite(p1) & np.isfinite(p2)
            p1, p2 = np.where(ok, p1, 0.0), np.where(ok, p2, 0.0)
        xn = x + np.stack([p1, p2], axis=-1)
        fn = prob(xn[..., 0], xn[..., 1], n_nodes)
        with np.errstate(invalid="ignore"):
            accept = fn < f0
        x = np.where(accept[..., None], xn, x)
        fx = np.where(accept, fn, f0)
        # predicted relative decrease of the step; a rejected step is not converged
        with np.errstate(invalid="ignore", divide="ignore"):
            pred = np.where(accept, np.abs(g1 * p1 + g2 * p2) / np.abs(fn), np.inf)
        radius = np.where(accept, np.minimum(np.maximum(radius, 2.0 * norm), 1.0), 0.25 * radius)
        # converged everywhere (steps at the finite-difference resolution): stop early
        if not np.any(np.where(np.isfinite(fx), norm, 0.0) > 1e-7):
            break
    if return_state:
        return x, fx, radius, pred
    return x, fx


def _boundary_search(prob, n_beta=256, n_alpha=24, n_iter=6):
    """Best point on the length bounds L(beta) = L_min or L_max (thesis eq. 3.107).

    L depends on beta only ([1] eq. 62), so the boundary is a few lines beta = const on the
    torus: find the roots by a sampled sign change plus bisection, then minimise over alpha on
    each (grid plus 1-D Newton). Returns phi0, phi2, energy (n,), energy inf where no root.
    """
    n = prob.di.shape[0]
    rows = np.arange(n)
    betas = np.linspace(-np.pi, np.pi, n_beta + 1)[:-1]
    step = betas[1] - betas[0]

    def length(beta):
        return prob.length(-beta / 2.0, beta / 2.0)

    lb = length(np.broadcast_to(betas, (n, n_beta)))
    roots = []
    for bound in (prob.lmin, prob.lmax):
        f = lb - bound
        with np.errstate(invalid="ignore"):
            change = (np.sign(f) != np.sign(np.roll(f, -1, axis=1))) & np.isfinite(f)
        idx = np.argsort(~change, axis=1, kind="stable")[:, :2]
        valid = change[rows[:, None], idx]
        lo = betas[idx]
        hi = lo + step
        flo = f[rows[:, None], idx]
        for _ in range(45):
            mid = 0.5 * (lo + hi)
            fm = length(mid) - bound
            same = np.sign(fm) == np.sign(flo)
            lo = np.where(same, mid, lo)
            flo = np.where(same, fm, flo)
            hi = np.where(same, hi, mid)
        roots.append(np.where(valid, 0.5 * (lo + hi), np.nan))
    beta = np.concatenate(roots, axis=1)  # (n, 4)
    nb = beta.shape[1]
    alphas = (np.arange(n_alpha) + 0.5) * (TWO_PI / n_alpha)
    bb = np.repeat(beta, n_alpha, axis=1)
    aa = np.tile(alphas, nb)[None, :] + 0.0 * bb
    e = prob.raw(aa - bb / 2, aa + bb / 2, GRID_NODES).reshape(n, nb, n_alpha)
    e = np.where(np.isnan(e), np.inf, e)
    alpha = alphas[np.argmin(e, axis=2)]  # (n, nb)
    h = FD_STEP
    rad = np.full(alpha.shape, 0.3)
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        for _ in range(n_iter):
            a3 = alpha[..., None] + h * np.array([0.0, 1.0, -1.0])
            b3 = np.broadcast_to(beta[..., None], a3.shape)
            f = prob.raw((a3 - b3 / 2).reshape(n, -1), (a3 + b3 / 2).reshape(n, -1),
                         SEARCH_NODES).reshape(n, nb, 3)
            g = (f[..., 1] - f[..., 2]) / (2 * h)
            hh = (f[..., 1] - 2 * f[..., 0] + f[..., 2]) / h**2
            p = np.where(hh > 0, -g / hh, -np.sign(g) * rad)
            p = np.clip(p, -rad, rad)
            p = np.where(np.isfinite(p), p, 0.0)
            fn = prob.raw(alpha - beta / 2 + p, alpha + beta / 2 + p, SEARCH_NODES)
            acc = fn < f[..., 0]
            alpha = np.where(acc, alpha + p, alpha)
            rad = np.where(acc, rad, 0.25 * rad)
    ef = prob.raw(alpha - beta / 2, alpha + beta / 2, FINAL_NODES)
    ef = np.where(np.isfinite(beta), ef, np.inf)
    k = np.argmin(ef, axis=1)
    a, b = alpha[rows, k], beta[rows, k]
    return a - b / 2, a + b / 2, ef[rows, k]


def _min_energy(prob, n_iter=NEWTON_ITERS):
    """Global search over the torus for a block of frames; returns phi0, phi2 (n,)."""
    n = prob.di.shape[0]
    g = (np.arange(GRID) + 0.5) * (TWO_PI / GRID)
    p0, p2 = np.meshgrid(g, g, indexing="ij")
    p0 = np.broadcast_to(p0.ravel(), (n, GRID * GRID))
    p2 = np.broadcast_to(p2.ravel(), (n, GRID * GRID))
    e_grid = prob(p0, p2, GRID_NODES)
    best = np.argmin(e_grid, axis=1)
    rows = np.arange(n)
    cc0, cc2 = prob.cc_angles()
    seeds = [np.stack([p0[rows, best], p2[rows, best]], axis=-1)]
    if prob.bounded:
        # CC may violate the bounds: use the best grid beta with the HC alpha as second seed
        beta = p2[rows, best] - p0[rows, best]
        alpha = prob.hc_alpha(beta)
        seeds.append(np.stack([alpha - beta / 2, alpha + beta / 2], axis=-1))
    else:
        seeds.append(np.stack([cc0, cc2], axis=-1))
    x = np.stack(seeds, axis=1)  # (n, 2, 2)
    if N_SEEDS == 1:
        e_seed2 = prob(x[:, 1, 0:1], x[:, 1, 1:2], GRID_NODES)[:, 0]
        pick = np.where(e_seed2 < e_grid[rows, best], 1, 0)
        x = x[rows, pick][:, None, :]
    ns = x.shape[1]
    pair_frame = np.repeat(rows, ns)
    xp, fp = _newton_active(prob.subset(pair_frame), x.reshape(-1, 2).copy(), SEARCH_NODES,
                            n_iter)
    x, fx = xp.reshape(n, ns, 2), fp.reshape(n, ns)
    win = np.argmin(fx, axis=1)
    xw = x[rows, win][:, None, :]
    if POLISH_ITERS:
        xw, _ = _newton(prob, xw, FINAL_NODES, POLISH_ITERS)
    fw = prob(xw[..., 0], xw[..., 1], FINAL_NODES)
    phi0, phi2 = xw[:, 0, 0], xw[:, 0, 1]
    e_best = fw[:, 0]
    if prob.bounded:
        # a bound-active optimum lies on L(beta) = bound; compare with the interior result
        b0, b2, eb = _boundary_search(prob)
        use_b = eb < e_best
        phi0 = np.where(use_b, b0, phi0)
        phi2 = np.where(use_b, b2, phi2)
        e_best = np.where(use_b, eb, e_best)
        # the boundary point itself must respect the other bound
        ln = prob.length(phi0[:, None], phi2[:, None])[:, 0]
        e_best = np.where((ln >= prob.lmin[:, 0] - 1e-9 * ln)
                          & (ln <= prob.lmax[:, 0] + 1e-9 * ln), e_best, np.inf)
    else:
        # never worse than CC
        e_cc = prob(cc0[:, None], cc2[:, None], FINAL_NODES)[:, 0]
        use_cc = e_cc < e_best
        phi0 = np.where(use_cc, cc0, phi0)
        phi2 = np.where(use_cc, cc2, phi2)
    feasible = np.isfinite(e_best)
    return np.mod(phi0, TWO_PI), np.mod(phi2, TWO_PI), feasible


class QuinticPHCurve(BezierCurve):
    """Spatial PH quintic C1 Hermite interpolants (control points (n_frames, 6, 3)).

    Attributes
    ----------
    phi0, phi2 : ndarray, shape (n_frames,)
        Free angles in [0, 2 pi) in the standard frame (``u = i``, ``phi1 = 0``), or in the
        original frame for the internal ``frame="original"`` option.
    preimage : ndarray, shape (n_frames, 3, 4)
        ``A0, A1, A2`` scalar-first, in the original coordinates with ``u = i``
        (``r'(t) = A(t) i A*(t)``).
    selection, energy : str
    """

    family = "quintic-ph"
    _frame_attrs = ("control_points", "status", "reason", "phi0", "phi1", "phi2", "preimage")

    @classmethod
    def from_hermite(cls, base, base_tangent, tip, tip_tangent, *, tangent_scale="raw",
                     length=None, selection="min-energy", energy="bending", min_length=None,
                     max_length=None, phi0=None, phi2=None, phi1=None, frame="standard"):
        """Build from Hermite data.

        Parameters
        ----------
        base, base_tangent, tip, tip_tangent : array_like, shape (n_frames, 3) or (3,)
            End points (mm) and end derivatives ``r'(0)``, ``r'(1)`` (after ``tangent_scale``).
        tangent_scale : {"raw", "chord", "length"}
        length : array_like, shape (n_frames,), optional
            Backbone length for ``tangent_scale="length"``.
        selection : {"min-energy", "cc", "zero"}
            How the free angles are chosen (module docstring).
        energy : {"bending", "total"}
            Energy minimised by ``min-energy``.
        min_length, max_length : float or array_like, shape (n_frames,), optional
            Arc-length bounds for ``min-energy``; frames where they cannot be met get
            ``"no-solution"``.
        phi0, phi2 : float or array_like, shape (n_frames,), optional
            Explicit free angles (override ``selection``; used by tests).
        phi1 : float or array_like, shape (n_frames,), optional
            Explicit middle angle (default 0); only differences of the three angles matter.
        frame : {"standard", "original"}
            Internal: ``"original"`` solves with ``u = i`` in the given coordinates (the
            convention of [1]'s tables, not rotation invariant).

        Returns
        -------
        QuinticPHCurve
        """
        if selection not in SELECTIONS:
            raise InputError(f"`selection` must be one of {', '.join(SELECTIONS)}, "
                             f"got {selection!r}.")
        if energy not in ENERGIES:
            raise InputError(f"`energy` must be one of {', '.join(ENERGIES)}, got {energy!r}.")
        if frame not in ("standard", "original"):
            raise InputError(f"`frame` must be 'standard' or 'original', got {frame!r}.")
        ps, ds, pf, df, reason = prepare_hermite(base, base_tangent, tip, tip_tangent,
                                                 tangent_scale=tangent_scale, length=length)
        n = ps.shape[0]
        lmin = np.broadcast_to(np.asarray(-np.inf if min_length is None else min_length,
                                          dtype=float), (n,)).copy()
        lmax = np.broadcast_to(np.asarray(np.inf if max_length is None else max_length,
                                          dtype=float), (n,)).copy()
        status = status_from_reason(reason).astype(object)
        reason = reason.astype(object)
        good = status == "ok"
        # standard frame (PH_MATH §3): rows of rot map original -> standard coordinates
        with np.errstate(invalid="ignore", divide="ignore"):
            axis = ds + df
            small = np.linalg.norm(axis, axis=1) <= 1e-12 * (
                np.linalg.norm(ds, axis=1) + np.linalg.norm(df, axis=1))
            chord = pf - ps
            axis = np.where(small[:, None], chord, axis)
            small2 = np.linalg.norm(axis, axis=1) <= 1e-12 * np.linalg.norm(ds, axis=1)
            axis = np.where(small2[:, None], any_perpendicular(ds), axis)
        if frame == "standard":
            rot = rotation_to_x(np.where(good[:, None], axis, 1.0))
        else:
            rot = np.broadcast_to(np.eye(3), (n, 3, 3)).copy()
        di = np.einsum("nij,nj->ni", rot, np.where(good[:, None], ds, 1.0))
        dfs = np.einsum("nij,nj->ni", rot, np.where(good[:, None], df, 1.0))
        dp = np.einsum("nij,nj->ni", rot, np.where(good[:, None], chord, 1.0))
        p0 = np.zeros(n)
        p2 = np.zeros(n)
        feasible = np.ones(n, dtype=bool)
        if phi0 is not None or phi2 is not None:
            p0[:] = 0.0 if phi0 is None else phi0
            p2[:] = 0.0 if phi2 is None else phi2
        elif selection in ("cc", "min-energy"):
            for lo in range(0, n, CHUNK):
                sl = slice(lo, lo + CHUNK)
                prob = _Problem(di[sl], dfs[sl], dp[sl], energy, lmin[sl], lmax[sl])
                if selection == "cc":
                    p0[sl], p2[sl] = prob.cc_angles()
                else:
                    p0[sl], p2[sl], feasible[sl] = _min_energy(prob)
        infeasible = good & ~feasible
        status[infeasible] = "no-solution"
        reason[infeasible] = "the length bounds cannot be met by a PH quintic for this pose"
        # final curve in the standard frame
        a0_0 = hopf_preimage(di, 0.0)
        a2_0 = hopf_preimage(dfs, 0.0)
        c = 120.0 * dp - 15.0 * (di + dfs)
        p1 = np.zeros(n) + (0.0 if phi1 is None else np.asarray(phi1, dtype=float))
        a0, a1, a2, _ = _preimage(a0_0[:, None], a2_0[:, None], c[:, None], p0[:, None],
                                  p2[:, None], p1[:, None])
        a0, a1, a2 = a0[:, 0], a1[:, 0], a2[:, 0]
        hod = _hodograph(a0, a1, a2)  # (n, 5, 3)
        cps = np.concatenate([np.zeros((n, 1, 3)), np.cumsum(hod / 5.0, axis=1)], axis=1)
        cps[:, 5] = dp  # p5 = pf exactly (the construction guarantees it up to rounding)
        cp = np.einsum("nkj,nji->nki", cps, rot) + ps[:, None, :]  # back: v = R^T v_std
        # the data fix p0, p1, p4, p5 ([1] eq. 46); store them exactly
        cp[:, 0], cp[:, 1], cp[:, 4], cp[:, 5] = ps, ps + ds / 5.0, pf - df / 5.0, pf
        q = quat_from_matrix(np.transpose(rot, (0, 2, 1)))
        pre = qmul(q[:, None, :], np.stack([a0, a1, a2], axis=1))
        bad = status != "ok"
        cp[bad] = np.nan
        pre[bad] = np.nan
        obj = cls(cp, status=status.astype(str), reason=reason.astype(str))
        obj.phi0 = np.where(bad, np.nan, np.mod(p0, TWO_PI))
        obj.phi2 = np.where(bad, np.nan, np.mod(p2, TWO_PI))
        obj.preimage = pre
        obj.selection = selection if phi0 is None and phi2 is None else "angles"
        obj.phi1 = p1
        obj.energy = energy
        for name in ("phi0", "phi2", "preimage"):
            getattr(obj, name).setflags(write=False)
        return obj

    # PH closed forms ----------------------------------------------------------------------
    def sigma_coefficients(self) -> np.ndarray:
        """Bernstein coefficients of the parametric speed ([1] eq. 24), shape (n_frames, 5)."""
        a = self.preimage
        return _sigma_coeffs(a[:, 0], a[:, 1], a[:, 2])

    def speed(self, h) -> np.ndarray:
        """``sigma(h) = |A(h)|^2`` (exact polynomial speed), shape (n_frames, n_h), mm."""
        from phshape.curves.base import _bernstein

        h = np.atleast_1d(np.asarray(h, dtype=float))
        return self.sigma_coefficients() @ _bernstein(h, 4).T

    def length(self, n_nodes: int = 64) -> np.ndarray:
        """Exact arc length ``(sigma_0 + ... + sigma_4)/5`` (PH_MATH §2.2), shape (n_frames,)."""
        return self.sigma_coefficients().sum(axis=1) / 5.0

    def bending_energy(self, n_nodes: int = 64) -> np.ndarray:
        """``int kappa^2 ds = int rho/sigma^3 dt`` (Gauss-Legendre), shape (n_frames,), 1/mm."""
        a = self.preimage
        with np.errstate(invalid="ignore", divide="ignore"):
            return _bending(a[:, 0], a[:, 1], a[:, 2], n_nodes)
