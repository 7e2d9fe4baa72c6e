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

``min-energy``  global minimum of the chosen energy over the torus. Bending energy
                (``_min_energy_bending``): a coarse ``GRID x GRID`` grid (``GRID_NODES``-point
                rule, evaluated through the (alpha, beta) structure of the preimage) and the CC
                choice as seeds; a vectorised trust-region Newton iteration with the exact
                gradient and Hessian (``_bending_jets``, ``BENDING_SEARCH_NODES``-point rule)
                from CC, and from the best grid point unless it lies next to the minimum found
                from CC; frames with a peaked integrand (search energy off by more than
                ``QUAD_CHECK`` from the ``POLISH_NODES`` rule) repeat the search with more nodes
                and more grid seeds; the winner is polished with the ``POLISH_NODES``-point rule
                to a Newton step below ``POLISH_TOL`` (so the angles are smooth functions of the
                data). Total energy: the same grid-plus-CC seeds refined by a modified Newton
                iteration with 7-point finite differences (``SEARCH_NODES``-point rule). In both
                cases the winner's energy is re-evaluated with 64 nodes and compared with CC's,
                and CC is kept when it is lower, so the result is never above CC.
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
from phshape.geometry.bezier import bernstein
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
FD_POLISH_ITERS = 0  # extra finite-difference Newton iterations with FINAL_NODES (total energy)
N_SEEDS = 2        # 1: refine only the better of (grid best, CC); 2: refine both
FINAL_NODES = 64   # nodes for the reported energies
NEWTON_ITERS = 8   # finite-difference Newton iterations (total energy)
# bending energy: Newton with exact gradient and Hessian (``_bending_jets``)
BENDING_SEARCH_NODES = 8   # Gauss-Legendre nodes of the search
SEARCH_ITERS = 12          # iteration cap of the search (per pair; converged pairs drop out)
SEARCH_TOL = 1e-4          # search stops after an accepted Newton step shorter than this (rad)
POLISH_NODES = 20          # nodes of the final polish of the winner
POLISH_ITERS = 10          # iteration cap of the polish
QUAD_CHECK = 1e-4          # search energy vs POLISH_NODES energy: redo the search more accurately
ACCURATE_SEARCH_NODES = 20  # nodes of the repeated search (and grid below) for such frames
ACCURATE_GRID_NODES = 12
ACCURATE_GRID_SEEDS = 4    # best grid points refined (besides CC) in the repeated search
POLISH_TOL = 1e-12         # polish stops after an accepted Newton step shorter than this (rad)
SAME_BASIN = 0.75          # grid best within this many grid spacings of the CC minimum: same basin
FD_STEP = 1e-4
CHUNK = 4096       # frames per block (the analytic search is overhead-bound below ~2000)
FD_CHUNK = 512     # frames per block of the finite-difference search (total energy)
GRID_BLOCK = 512   # frames per block of the coarse grid (memory-bound: stay in cache)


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
        # component-first copies for the analytic search
        self.q0c = np.ascontiguousarray(self.a0[:, 0].T)
        self.q2c = np.ascontiguousarray(self.a2[:, 0].T)
        self.cc = np.ascontiguousarray(self.c[:, 0].T)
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
        for name in ("q0c", "q2c", "cc"):
            setattr(new, name, getattr(self, name)[:, idx])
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


# -- analytic search for the bending energy ----------------------------------------------------
# Quaternions below are stored component-first, shape (4, ...), so that every component is a
# contiguous array. Jets are [f, f_0, f_2, f_00, f_02, f_22] (derivatives in phi0, phi2).

def _cm(x, y):
    """``conj(x) y`` for component-first quaternions."""
    x0, x1, x2, x3 = x
    y0, y1, y2, y3 = y
    return np.stack([x0 * y0 + x1 * y1 + x2 * y2 + x3 * y3,
                     x0 * y1 - x1 * y0 - x2 * y3 + x3 * y2,
                     x0 * y2 + x1 * y3 - x2 * y0 - x3 * y1,
                     x0 * y3 - x1 * y2 + x2 * y1 - x3 * y0])


def _muli(a):
    """``a i`` (component-first)."""
    return np.stack([-a[1], a[0], a[3], -a[2]])


def _rot_c(q, phi):
    """``q exp(phi i)`` (component-first q, angles phi broadcast against q[0])."""
    c, s = np.cos(phi), np.sin(phi)
    return np.stack([q[0] * c - q[1] * s, q[0] * s + q[1] * c,
                     q[2] * c + q[3] * s, q[3] * c - q[2] * s])


def _sym_c(a, b):
    """``vect(a i b* + b i a*)`` (component-first) -> (3, ...)."""
    x0, x1, x2, x3 = -a[1], a[0], a[3], -a[2]
    y0, y1, y2, y3 = -b[1], b[0], b[3], -b[2]
    b0, b1, b2, b3 = b
    e0, e1, e2, e3 = a
    return np.stack([
        (-x0 * b1 + x1 * b0 - x2 * b3 + x3 * b2) + (-y0 * e1 + y1 * e0 - y2 * e3 + y3 * e2),
        (-x0 * b2 + x1 * b3 + x2 * b0 - x3 * b1) + (-y0 * e2 + y1 * e3 + y2 * e0 - y3 * e1),
        (-x0 * b3 - x1 * b2 + x2 * b1 + x3 * b0) + (-y0 * e3 - y1 * e2 + y2 * e1 + y3 * e0)])


def _hopf_c(d):
    """``B = sqrt|d| n_d`` (phi1 = 0) component-first, and |d|; same formula as ``_fast_bending``."""
    dx, dy, dz = d
    nd = np.sqrt(dx * dx + dy * dy + dz * dz)
    npx = np.where(dx >= 0.0, nd + dx, (dy * dy + dz * dz) / np.where(dx >= 0.0, 1.0, nd - dx))
    sb = np.sqrt(0.5 * npx)
    inv = 0.5 / sb
    return np.stack([np.zeros_like(sb), sb, dy * inv, dz * inv]), nd


def _hopf_jets(d, d1, d2):
    """``B = hopf(d)`` (phi1 = 0) with its first two derivatives along ``d(t)``, and ``|d|``.

    d, d1, d2 : (3, ...) value, first and second derivative of d. ``|d| + d_x`` is evaluated as
    ``(d_y^2 + d_z^2)/(|d| - d_x)`` when ``d_x < 0`` (no cancellation), derivatives included.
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
    zero = np.zeros_like(sb)
    b = np.stack([zero, sb, dy * u, dz * u])
    b1 = np.stack([zero, sb1, d1[1] * u + dy * u1, d1[2] * u + dz * u1])
    b2 = np.stack([zero, sb2, d2[1] * u + 2.0 * d1[1] * u1 + dy * u2,
                   d2[2] * u + 2.0 * d1[2] * u1 + dz * u2])
    return b, b1, b2, nd, nd1, nd2


class _JetRule:
    """Gauss-Legendre rule laid out for :func:`_bending_jets` (node-major)."""

    def __init__(self, n):
        r = _rule(n)
        self.bsT = np.ascontiguousarray(r.bs.T)  # (nt, 5)
        self.bwT = np.ascontiguousarray(r.bw.T)  # (nt, 3)
        self.w4 = 4.0 * r.w
        self.n = n


_JET_RULES: dict[int, _JetRule] = {}


def _jet_rule(n):
    if n not in _JET_RULES:
        _JET_RULES[n] = _JetRule(n)
    return _JET_RULES[n]


def _bending_jets(q0, q2, c, ndi, ndf, phi0, phi2, n_nodes):
    """Bending energy with its exact gradient and Hessian in (phi0, phi2) (PH_MATH §2.1, §5).

    q0, q2 : (4, N) preimages at angle 0; c : (3, N); ndi, ndf : (N,) = |di|, |df|;
    phi0, phi2 : (N,). Returns the jets (6, N) = [E, E_0, E_2, E_00, E_02, E_22] (n_nodes-point
    Gauss-Legendre rule, the same quadrature as ``_fast_bending``) and the arc length (N,).

    A0 depends on phi0 only (d/dphi0 A0 = A0 i), A2 on phi2 only, B on beta = phi2 - phi0 only
    (through d(beta), d' = 5 sym(A0, A2 i), d'' = -5 sym(A0, A2)), A1 = B/4 - 3(A0 + A2)/4. The
    coefficients of sigma and of w = vect(A* A') are bilinear in (A0, B, A2), so their jets follow
    from the seven products conj(X) Y below by the product rule.
    """
    jr = _jet_rule(n_nodes)
    a0 = _rot_c(q0, phi0)
    a2 = _rot_c(q2, phi2)
    sym = _sym_c(a0, a2)
    d = c + 5.0 * sym
    b, b1, b2, nd, nd1, nd2 = _hopf_jets(d, 5.0 * _sym_c(a0, _muli(a2)), -5.0 * sym)
    p = _cm(a0, a2)
    u, u1, u2 = _cm(a0, b), _cm(a0, b1), _cm(a0, b2)
    w, w1, w2 = _cm(b, a2), _cm(b1, a2), _cm(b2, a2)
    shp = phi0.shape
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
    s = jr.bsT @ sig.reshape(6, 5, -1)   # (6, nt, N)
    wj = jr.bwT @ mj.reshape(6, 3, -1)
    wk = jr.bwT @ mk.reshape(6, 3, -1)
    j0, ja, jb, jaa, jab, jbb = wj
    k0, ka, kb, kaa, kab, kbb = wk
    nv = j0 * j0 + k0 * k0
    na = 2.0 * (j0 * ja + k0 * ka)
    nb = 2.0 * (j0 * jb + k0 * kb)
    naa = 2.0 * (ja * ja + j0 * jaa + ka * ka + k0 * kaa)
    nab = 2.0 * (ja * jb + j0 * jab + ka * kb + k0 * kab)
    nbb = 2.0 * (jb * jb + j0 * jbb + kb * kb + k0 * kbb)
    inv = 1.0 / s[0]
    g = inv * inv * inv
    pa, pb = s[1] * inv, s[2] * inv
    w4 = jr.w4
    out = np.empty((6, s.shape[2]))
    nvg = nv * g
    out[0] = w4 @ nvg
    out[1] = w4 @ ((na - 3.0 * nv * pa) * g)
    out[2] = w4 @ ((nb - 3.0 * nv * pb) * g)
    out[3] = w4 @ ((naa - 6.0 * na * pa) * g + 3.0 * nvg * (4.0 * pa * pa - s[3] * inv))
    out[4] = w4 @ ((nab - 3.0 * (na * pb + nb * pa)) * g
                   + 3.0 * nvg * (4.0 * pa * pb - s[4] * inv))
    out[5] = w4 @ ((nbb - 6.0 * nb * pb) * g + 3.0 * nvg * (4.0 * pb * pb - s[5] * inv))
    length = (15.0 * (ndi + ndf) + nd - 10.0 * p[0]) / 120.0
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


class _Pairs:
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

    def jets(self, phi0, phi2, n_nodes, sel=None):
        if sel is None:
            q0, q2, c, ndi, ndf, lmin, lmax = (self.q0, self.q2, self.c, self.ndi, self.ndf,
                                               self.lmin, self.lmax)
        else:
            q0, q2, c = self.q0[:, sel], self.q2[:, sel], self.c[:, sel]
            ndi, ndf, lmin, lmax = self.ndi[sel], self.ndf[sel], self.lmin[sel], self.lmax[sel]
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            jet, ln = _bending_jets(q0, q2, c, ndi, ndf, phi0, phi2, n_nodes)
            ok = np.isfinite(jet[0])
            if self.bounded:
                slack = 1e-12 * ln
                ok &= (ln >= lmin - slack) & (ln <= lmax + slack)
        jet[0] = np.where(ok, jet[0], np.inf)
        return jet


def _newton_jets(pairs, phi0, phi2, n_nodes, n_iter, tol, radius=0.5, jet=None):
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


def _grid_bending(prob, n_beta=GRID, n_alpha=GRID, n_nodes=GRID_NODES):
    """Bending energy on a coarse grid of the torus, using its structure in (alpha, beta).

    With alpha = (phi0 + phi2)/2, beta = phi2 - phi0 and the gauge factor exp(-alpha i), the
    preimage is A0 = q0 exp(-beta/2 i), A2 = q2 exp(beta/2 i), A1 = B exp(-alpha i)/4 - 3(A0+A2)/4
    with B = B(beta): at fixed beta, sigma(t) and w(t) are affine in (cos alpha, sin alpha), so
    B is solved once per beta and every alpha costs a few operations per node. The square
    [0, 2 pi)^2 in (alpha, beta) is a fundamental domain of the (phi0, phi2) torus. Arrays are
    laid out frames-last so that every elementwise loop runs over the frames.
    Returns phi0, phi2, E (n, n_beta * n_alpha); E = inf outside the length bounds.
    """
    r = _rule(n_nodes)
    n = prob.di.shape[0]
    beta = np.arange(n_beta) * (TWO_PI / n_beta)                              # (K,)
    alpha = (np.arange(n_alpha)[None, :] + 0.5 + 0.5 * (np.arange(n_beta)[:, None] % 2)) * (
        TWO_PI / n_alpha)                                                      # (K, M)
    a0 = _rot_c(prob.q0c[:, None, :], -0.5 * beta[:, None])                   # (4, K, n)
    a2 = _rot_c(prob.q2c[:, None, :], 0.5 * beta[:, None])
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        b, nd = _hopf_c(prob.cc[:, None, :] + 5.0 * _sym_c(a0, a2))
        p = _cm(a0, a2)
        u = _cm(a0, b)
        w = _cm(b, a2)
        ndi, ndf = prob.ndi[:, 0], prob.ndf[:, 0]                              # (n,)
        p0 = p[0]                                                              # (K, n)
        zero = np.zeros_like(p0)
        bsT = r.bs.T                                                           # (nt, 5)
        bwT = r.bw.T                                                           # (nt, 3)
        # sigma(t) = s0 + cos(alpha) sc + sin(alpha) ss, each (K, nt, n)
        s0 = bsT @ np.stack([ndi + zero, -0.75 * (ndi + p0),
                             (2.0 * p0 + 4.0 * (nd / 16.0 + 0.5625 * (ndi + ndf + 2.0 * p0)))
                             / 6.0, -0.75 * (p0 + ndf), ndf + zero], axis=1)
        sc = bsT[:, 1:4] @ np.stack([0.25 * u[0], -0.25 * (u[0] + w[0]), 0.25 * w[0]], axis=1)
        ss = bsT[:, 1:4] @ np.stack([0.25 * u[1], -0.25 * (u[1] - w[1]), -0.25 * w[1]], axis=1)
        # w = (wj, wk): wj = wj0 + C wc + S ws, wk = wk0 - C ws + S wc
        lin = (r.bw[1] - 0.75 * (r.bw[0] + r.bw[2]))[:, None]                 # (nt, 1)
        wj0 = p[2][:, None, :] * lin
        wk0 = p[3][:, None, :] * lin
        wc = 0.25 * (bwT[:, 0:1] * u[2][:, None, :] + bwT[:, 2:3] * w[2][:, None, :])
        ws = -0.25 * (bwT[:, 0:1] * u[3][:, None, :] + bwT[:, 2:3] * w[3][:, None, :])
        n0 = wj0 * wj0 + wk0 * wk0 + wc * wc + ws * ws
        nc = 2.0 * (wj0 * wc - wk0 * ws)
        ns = 2.0 * (wj0 * ws + wk0 * wc)
        ca = np.cos(alpha)[:, :, None, None]
        sa = np.sin(alpha)[:, :, None, None]
        sig = ca * sc[:, None]                                                 # (K, M, nt, n)
        sig += s0[:, None]
        sig += sa * ss[:, None]
        num = ca * nc[:, None]
        num += n0[:, None]
        num += sa * ns[:, None]
        den = sig * sig
        den *= sig
        num /= den
        e = np.einsum("t,kmtn->nkm", 4.0 * r.w, num)                           # (n, K, M)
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


def _torus_dist(a0, a2, b0, b2):
    d0 = np.mod(a0 - b0 + np.pi, TWO_PI) - np.pi
    d2 = np.mod(a2 - b2 + np.pi, TWO_PI) - np.pi
    return np.hypot(d0, d2)


def _search_bending(prob, search_nodes, grid_nodes, n_grid_seeds=1):
    """Steps 1-3 of :func:`_min_energy_bending`: returns the angles, their search energies and
    the CC angles. With ``n_grid_seeds > 1`` the best ``n_grid_seeds`` grid points are all
    refined (no same-basin shortcut)."""
    n = prob.di.shape[0]
    rows = np.arange(n)
    if n > GRID_BLOCK:
        parts = [_grid_bending(prob.subset(np.arange(lo, min(n, lo + GRID_BLOCK))),
                               n_nodes=grid_nodes) for lo in range(0, n, GRID_BLOCK)]
        g0 = np.concatenate([q[0] for q in parts])
        g2 = np.concatenate([q[1] for q in parts])
        e_grid = np.concatenate([q[2] for q in parts])
    else:
        g0, g2, e_grid = _grid_bending(prob, n_nodes=grid_nodes)
    best = np.argmin(e_grid, axis=1)
    gb0, gb2 = g0[rows, best], g2[rows, best]
    cc0, cc2 = prob.cc_angles()
    if prob.bounded:
        beta = gb2 - gb0
        alpha = prob.hc_alpha(beta)
        s0, s2 = alpha - beta / 2, alpha + beta / 2
    else:
        s0, s2 = cc0, cc2
    x0, x2, jet = _newton_jets(_Pairs(prob, rows), s0, s2, search_nodes, SEARCH_ITERS,
                               SEARCH_TOL)
    f = jet[0]
    if n_grid_seeds > 1:
        top = np.argsort(e_grid, axis=1)[:, :n_grid_seeds]
        idx = np.repeat(rows, n_grid_seeds)
        sel = top.ravel()
        z0, z2 = g0[idx, sel], g2[idx, sel]
        ok = np.isfinite(e_grid[idx, sel])
        idx, z0, z2 = idx[ok], z0[ok], z2[ok]
    else:
        need = (~(_torus_dist(x0, x2, gb0, gb2) <= SAME_BASIN * TWO_PI / GRID)
                | ~np.isfinite(f) | prob.bounded)
        idx = np.nonzero(need & np.isfinite(e_grid[rows, best]))[0]
        z0, z2 = gb0[idx], gb2[idx]
    if idx.size:
        y0, y2, jy = _newton_jets(_Pairs(prob, idx), z0, z2, search_nodes, SEARCH_ITERS,
                                  SEARCH_TOL)
        for s_ in range(max(1, n_grid_seeds)):
            # one seed per frame at a time (idx is frame-major, frames may repeat)
            first = np.ones(idx.size, dtype=bool) if n_grid_seeds == 1 else (
                np.arange(idx.size) == np.searchsorted(idx, idx) + s_)
            fy = np.where(first, jy[0], np.inf)
            better = fy < f[idx]
            k = idx[better]
            x0[k], x2[k], f[k] = y0[better], y2[better], fy[better]
    return x0, x2, f, cc0, cc2


def _min_energy_bending(prob):
    """Global minimum of the bending energy for a block of frames (analytic derivatives).

    1. coarse grid (``_grid_bending``, ``GRID_NODES`` rule) and the CC choice (HC alpha at the
       best grid beta when length bounds are given);
    2. Newton from that seed (``BENDING_SEARCH_NODES`` rule, exact gradient and Hessian);
    3. Newton from the best grid point too, for every frame whose best grid point is not next to
       the minimum found in 2 (farther than ``SAME_BASIN`` grid spacings; always when bounded);
       the lower of the two wins;
    4. frames whose search energy is off by more than ``QUAD_CHECK`` (relative) from the
       ``POLISH_NODES`` rule (peaked integrands: very unequal end speeds) repeat 1-3 with the
       ``ACCURATE_SEARCH_NODES`` / ``ACCURATE_GRID_NODES`` rules, refining the best
       ``ACCURATE_GRID_SEEDS`` grid points;
    5. the winner is polished with the ``POLISH_NODES`` rule until the Newton step is below
       ``POLISH_TOL``; the result is compared with CC at ``FINAL_NODES`` as before.
    """
    n = prob.di.shape[0]
    rows = np.arange(n)
    x0, x2, f, cc0, cc2 = _search_bending(prob, BENDING_SEARCH_NODES, GRID_NODES)
    pairs = _Pairs(prob, rows)
    jet = pairs.jets(x0, x2, POLISH_NODES)
    with np.errstate(invalid="ignore"):
        redo = ~(np.abs(jet[0] - f) <= QUAD_CHECK * np.abs(jet[0]))
    idx = np.nonzero(redo)[0]
    if idx.size:
        y0, y2, _, _, _ = _search_bending(prob.subset(idx), ACCURATE_SEARCH_NODES,
                                          ACCURATE_GRID_NODES, ACCURATE_GRID_SEEDS)
        x0[idx], x2[idx] = y0, y2
        jet[:, idx] = pairs.jets(y0, y2, POLISH_NODES, idx)
    x0, x2, jet = _newton_jets(pairs, x0, x2, POLISH_NODES, POLISH_ITERS, POLISH_TOL, jet=jet)
    fw = prob(x0[:, None], x2[:, None], FINAL_NODES)
    return _finish(prob, x0, x2, fw[:, 0], cc0, cc2)


def _finish(prob, phi0, phi2, e_best, cc0, cc2):
    """Bounds (boundary search) or the never-worse-than-CC rule, then wrap the angles."""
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


def _min_energy(prob, n_iter=NEWTON_ITERS):
    """Global search over the torus for a block of frames; returns phi0, phi2 (n,), feasible.

    The bending energy uses the analytic search (``_min_energy_bending``); the total energy the
    finite-difference one below.
    """
    if prob.energy == "bending":
        return _min_energy_bending(prob)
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
    if FD_POLISH_ITERS:
        xw, _ = _newton(prob, xw, FINAL_NODES, FD_POLISH_ITERS)
    fw = prob(xw[..., 0], xw[..., 1], FINAL_NODES)
    phi0, phi2 = xw[:, 0, 0], xw[:, 0, 1]
    e_best = fw[:, 0]
    return _finish(prob, phi0, phi2, e_best, cc0, cc2)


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
            step = FD_CHUNK if (selection == "min-energy" and energy == "total") else CHUNK
            for lo in range(0, n, step):
                sl = slice(lo, lo + step)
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

        h = np.atleast_1d(np.asarray(h, dtype=float))
        return self.sigma_coefficients() @ bernstein(h, 4).T

    def length(self, n_nodes: int = 64) -> np.ndarray:
        """Exact arc length ``(sigma_0 + ... + sigma_4)/5`` (PH_MATH §2.2), shape (n_frames,)."""
        return self.sigma_coefficients().sum(axis=1) / 5.0

    def bending_energy(self, n_nodes: int = 64) -> np.ndarray:
        """``int kappa^2 ds = int rho/sigma^3 dt`` (Gauss-Legendre), shape (n_frames,), 1/mm."""
        a = self.preimage
        with np.errstate(invalid="ignore", divide="ignore"):
            return _bending(a[:, 0], a[:, 1], a[:, 2], n_nodes)
