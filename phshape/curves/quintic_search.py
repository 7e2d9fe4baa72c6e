"""The min-energy search over the free angles (phi0, phi2) of the spatial PH quintic.

For the bending energy (``_min_energy_bending``) a coarse grid (``GRID x GRID``, evaluated
through the (alpha, beta) structure of the preimage) and the CC choice as seeds; a vectorised
trust-region Newton iteration with the exact gradient and Hessian (``bending_jets``,
``BENDING_SEARCH_NODES``-point rule) from CC, and from the best grid point unless it lies next to
the minimum found from CC; frames with a peaked integrand (search energy off by more than
``QUAD_CHECK`` from the ``POLISH_NODES`` rule) repeat the search with more nodes and more grid
seeds; the winner is polished with the ``POLISH_NODES``-point rule to a Newton step below
``POLISH_TOL``. For the total energy see :func:`min_energy_total`. In both cases the winner's
energy is compared with CC's at ``FINAL_NODES`` and CC is kept when lower (never above CC).

Length bounds (thesis eq. 3.107) restrict ``beta = phi2 - phi0`` through the closed-form arc
length [1] eq. (62); seeds outside the bounds are discarded, Newton steps leaving them are
rejected, and a bound-active optimum is found on the boundary lines (``_boundary_search``).
The tuning constants are in :mod:`phshape.curves.quintic_tuning`.
"""

from __future__ import annotations

import numpy as np

from phshape.curves.quintic_bending import (
    Pairs,
    bending_energy,
    bending_rule,
    fast_bending,
    grid_bending,
    newton_jets,
)
from phshape.curves.quintic_closed_forms import (
    TWO_PI,
    arc_length,
    cc_beta,
    hc_alpha,
    preimage,
)
from phshape.curves.quintic_total import total_energy
from phshape.curves.quintic_tuning import (
    ACCURATE_GRID_NODES,
    ACCURATE_GRID_SEEDS,
    ACCURATE_SEARCH_NODES,
    BENDING_SEARCH_NODES,
    CHECK_NODES,
    DEDUPE_AFTER,
    DEDUPE_DIST,
    DEDUPE_REL,
    FD_CONVERGED,
    FD_STEP,
    FD_TINY,
    FINAL_NODES,
    GRID,
    GRID_BLOCK,
    GRID_DTYPE,
    GRID_NODES,
    NEWTON_ITERS,
    POLISH_ITERS,
    POLISH_NODES,
    POLISH_TOL,
    PRUNE_AFTER,
    PRUNE_RATIO,
    QUAD_CHECK,
    SAME_BASIN,
    SEARCH_FD_TOL,
    SEARCH_ITERS,
    SEARCH_NODES,
    SEARCH_TOL,
    TOTAL_GRID,
    TOTAL_GRID_SEEDS,
    TOTAL_NODES,
    VALLEY_BETAS,
    VALLEY_REACH,
    VALLEY_SEEDS,
    VALLEY_STEP,
)
from phshape.geometry.quaternion import (
    cf_conj_mul,
    cf_hopf,
    cf_rot_i,
    cf_sym_sandwich,
    hopf_preimage,
)

__all__ = ["EnergyProblem", "min_energy_angles", "min_energy_total", "valley_points"]




class EnergyProblem:
    """Standard-frame data of a block of frames, with vectorised energy evaluation."""

    def __init__(self, di, df, dp, energy, lmin, lmax):
        self.di, self.df = di, df
        self.ndi = np.linalg.norm(di, axis=-1)[:, None]
        self.ndf = np.linalg.norm(df, axis=-1)[:, None]
        self.a0 = hopf_preimage(di, 0.0)[:, None, :]
        self.a2 = hopf_preimage(df, 0.0)[:, None, :]
        self.c = (120.0 * dp - 15.0 * (di + df))[:, None, :]  # [1] eq. (50)
        self.energy = energy
        # component-first (4, n, 1) / (3, n, 1) for the grid and bounded evaluation
        self.q0 = np.ascontiguousarray(np.moveaxis(self.a0, -1, 0))
        self.q2 = np.ascontiguousarray(np.moveaxis(self.a2, -1, 0))
        self.cq = np.ascontiguousarray(np.moveaxis(self.c, -1, 0))
        # component-first copies for the analytic search
        self.q0c = np.ascontiguousarray(self.a0[:, 0].T)
        self.q2c = np.ascontiguousarray(self.a2[:, 0].T)
        self.cc = np.ascontiguousarray(self.c[:, 0].T)
        self.lmin = lmin[:, None]
        self.lmax = lmax[:, None]
        self.bounded = bool(np.any(np.isfinite(lmin)) or np.any(np.isfinite(lmax)))

    def subset(self, idx):
        """The same problem restricted to frames ``idx`` (used to drop converged frames)."""
        new = object.__new__(EnergyProblem)
        new.__dict__.update(self.__dict__)
        for name in ("di", "df", "ndi", "ndf", "a0", "a2", "c", "lmin", "lmax"):
            setattr(new, name, getattr(self, name)[idx])
        for name in ("q0", "q2", "cq", "q0c", "q2c", "cc"):
            setattr(new, name, getattr(self, name)[:, idx])
        return new

    def preimage(self, phi0, phi2):
        return preimage(self.a0, self.a2, self.c, phi0, phi2)

    def length(self, phi0, phi2):
        a0, _, a2, d = self.preimage(phi0, phi2)
        return arc_length(a0, a2, d, self.ndi, self.ndf)

    def raw(self, phi0, phi2, n_nodes):
        """Energy at angles (n, G) -> (n, G), ignoring the length bounds."""
        if self.energy == "bending":
            e = fast_bending(self.q0, self.q2, self.cq, phi0, phi2, bending_rule(n_nodes))
        else:
            a0, a1, a2, _ = self.preimage(phi0, phi2)
            e = total_energy(a0, a1, a2, n_nodes)
        return np.where(np.isnan(e), np.inf, e)

    def __call__(self, phi0, phi2, n_nodes):
        """Energy at angles (n, G) -> (n, G); +inf outside the length bounds."""
        if self.energy == "bending" and not self.bounded:
            e = fast_bending(self.q0, self.q2, self.cq, phi0, phi2, bending_rule(n_nodes))
            return np.where(np.isnan(e), np.inf, e)
        a0, a1, a2, d = self.preimage(phi0, phi2)
        if self.energy == "bending":
            e = bending_energy(a0, a1, a2, n_nodes)
        else:
            e = total_energy(a0, a1, a2, n_nodes)
        if self.bounded:
            ln = arc_length(a0, a2, d, self.ndi, self.ndf)
            slack = 1e-12 * ln
            e = np.where((ln >= self.lmin - slack) & (ln <= self.lmax + slack), e, np.inf)
        return np.where(np.isnan(e), np.inf, e)

    # -- CC ([1] §7, eqs. 85-88 with the factor-2 correction, docs/ph_math.md §2.4) --------------------
    def cc_beta(self):
        """``beta`` of the CC choice (:func:`phshape.curves.quintic_closed_forms.cc_beta`)."""
        return cc_beta(self.di, self.df, self.c[:, 0], self.a0[:, 0], self.a2[:, 0])

    def hc_alpha(self, beta):
        """The HC ``alpha`` at fixed ``beta`` ([1] eq. 86)."""
        return hc_alpha(self.a0[:, 0], self.a2[:, 0], self.c[:, 0], beta)

    def cc_angles(self):
        beta = self.cc_beta()
        alpha = self.hc_alpha(beta)
        return np.mod(alpha - beta / 2.0, TWO_PI), np.mod(alpha + beta / 2.0, TWO_PI)


# finite-difference stencil of the total-energy Newton (in units of FD_STEP): the centre, the
# four axis points and one diagonal point (the mixed derivative to first order in FD_STEP)
_OFFSETS = np.array([[0, 0], [1, 0], [-1, 0], [0, 1], [0, -1], [1, 1]], dtype=float)
_OFFSETS.setflags(write=False)


def _newton_active(prob, x, n_nodes, n_iter, frame=None, fx=None, tol=None):
    """:func:`_newton` one iteration at a time, dropping (frame, seed) pairs once converged.

    x : (n, 2) angles of independent pairs (prob has one row per pair) -> (n, 2), (n,).
    ``fx`` (n,): the energies at ``x`` with the same rule where the caller has them (NaN where
    not); each later iteration reuses the energy of the point it starts from.
    With ``frame`` (n,) (the frame of each pair), a pair is also dropped after ``PRUNE_AFTER``
    iterations while its energy is above ``PRUNE_RATIO`` times the best of its frame's pairs
    (it cannot win: steps only lower the energy, and it is then close to its local minimum).
    ``tol``: the predicted relative decrease below which a pair is done (``FD_CONVERGED``).
    """
    tol = FD_CONVERGED if tol is None else tol
    n = x.shape[0]
    fx = np.full(n, np.nan) if fx is None else np.array(fx, dtype=float)
    radius = np.full(n, 0.5)
    active = np.arange(n)
    sub = prob
    for it in range(n_iter):
        if frame is not None and it >= PRUNE_AFTER and active.size:
            best = np.full(frame.max() + 1, np.inf)
            np.minimum.at(best, frame, fx)
            keep = ~(fx[active] > PRUNE_RATIO * best[frame[active]])
            active = active[keep]
            sub = sub.subset(keep)
        if frame is not None and it >= DEDUPE_AFTER and active.size:
            keep = ~_duplicates(x, fx, frame, active)
            active = active[keep]
            sub = sub.subset(keep)
        if active.size == 0:
            break
        xa, fa, ra, step, norm = _newton(sub, x[active][:, None, :], n_nodes, 1,
                                         radius=radius[active][:, None], return_state=True,
                                         f_center=fx[active][:, None])
        x[active] = xa[:, 0]
        fx[active] = fa[:, 0]
        radius[active] = ra[:, 0]
        # converged once the step changes the energy by < FD_CONVERGED (relative)
        # or once a step at the finite-difference resolution no longer lowers it (rounding)
        keep = ~(step[:, 0] < tol) & np.isfinite(fa[:, 0]) & ~(norm[:, 0] < FD_TINY)
        active = active[keep]
        sub = sub.subset(keep)
    return x, fx


def _duplicates(x, fx, frame, active):
    """(len(active),) True where an active pair has another pair of its frame within
    ``DEDUPE_DIST`` rad (torus) whose energy is lower (or equal, earlier) and within
    ``DEDUPE_REL`` of its own: both are then converging to the same local minimum (a wall
    between them would raise both energies far above each other), and one is enough.
    ``frame`` (n,) is sorted (pairs frame-major)."""
    n = x.shape[0]
    pos = np.arange(n) - np.searchsorted(frame, frame)
    nf, ns = frame[-1] + 1, pos.max() + 1
    xd = np.full((nf, ns, 2), np.nan)
    fd = np.full((nf, ns), np.inf)
    xd[frame, pos] = x
    fd[frame, pos] = np.where(np.isfinite(fx), fx, np.inf)
    fa, pa = frame[active], pos[active]
    xo, fo = xd[fa], fd[fa]                                     # (m, ns, 2), (m, ns)
    dist = _torus_dist(x[active, None, 0], x[active, None, 1], xo[..., 0], xo[..., 1])
    f = fx[active, None]
    with np.errstate(invalid="ignore"):
        lower = (fo < f) | ((fo == f) & (np.arange(ns)[None] < pa[:, None]))
        close = (dist < DEDUPE_DIST) & (np.abs(fo - f) <= DEDUPE_REL * np.abs(f))
    return np.any(lower & close & (np.arange(ns)[None] != pa[:, None]), axis=1)


def _newton(prob, x, n_nodes, n_iter, radius=None, return_state=False, f_center=None):
    """Vectorised trust-region Newton on the torus for all frames and seeds at once.

    x : (n, S, 2) seeds -> refined angles (n, S, 2) and energies (n, S). ``f_center`` (n, S):
    the energies at the seeds (NaN where unknown, then evaluated); later iterations start from
    the energy of the point they start from.
    """
    n, ns, _ = x.shape
    h = FD_STEP
    if radius is None:
        radius = np.full((n, ns), 0.5)
    fx = np.full((n, ns), np.nan) if f_center is None else np.array(f_center, dtype=float)
    pred = np.full((n, ns), np.inf)
    for _ in range(n_iter):
        # the stencil points; the centre's energy is known except at unknown seeds
        m = _OFFSETS.shape[0] - 1
        pts = x[:, :, None, :] + h * _OFFSETS[1:]  # (n, S, m, 2)
        f = np.empty((n, ns, m + 1))
        f[..., 1:] = prob(pts[..., 0].reshape(n, -1), pts[..., 1].reshape(n, -1),
                          n_nodes).reshape(n, ns, m)
        f[..., 0] = fx
        i, k = np.nonzero(np.isnan(fx))
        if i.size:
            f[i, k, 0] = prob.subset(i)(x[i, k, :1], x[i, k, 1:], n_nodes)[:, 0]
        f0 = f[..., 0]
        fx = f0
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            g1 = (f[..., 1] - f[..., 2]) / (2 * h)
            g2 = (f[..., 3] - f[..., 4]) / (2 * h)
            h11 = (f[..., 1] - 2 * f0 + f[..., 2]) / h**2
            h22 = (f[..., 3] - 2 * f0 + f[..., 4]) / h**2
            # mixed difference from the diagonal point (error O(FD_STEP) relative: Newton's
            # steps stay superlinear; every step is checked on the energy itself)
            h12 = (f[..., 5] - f[..., 1] - f[..., 3] + f0) / h**2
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
        return x, fx, radius, pred, norm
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
        parts = [grid_bending(prob.subset(np.arange(lo, min(n, lo + GRID_BLOCK))),
                               n_nodes=grid_nodes, dtype=GRID_DTYPE)
                 for lo in range(0, n, GRID_BLOCK)]
    else:
        parts = [grid_bending(prob, n_nodes=grid_nodes, dtype=GRID_DTYPE)]
    # the grid points are the same for every frame; the energies (n, G) made C-contiguous
    # block by block (argmin copies a non-contiguous array whole)
    g0, g2 = parts[0][0][0], parts[0][1][0]
    e_grid = np.concatenate([np.ascontiguousarray(q[2]) for q in parts])
    best = np.argmin(e_grid, axis=1)
    gb0, gb2 = g0[best], g2[best]
    cc0, cc2 = prob.cc_angles()
    if prob.bounded:
        beta = gb2 - gb0
        alpha = prob.hc_alpha(beta)
        s0, s2 = alpha - beta / 2, alpha + beta / 2
    else:
        s0, s2 = cc0, cc2
    x0, x2, jet = newton_jets(Pairs(prob, rows), s0, s2, search_nodes, SEARCH_ITERS,
                               SEARCH_TOL)
    f = jet[0]
    if n_grid_seeds > 1:
        top = np.argsort(e_grid, axis=1)[:, :n_grid_seeds]
        idx = np.repeat(rows, n_grid_seeds)
        sel = top.ravel()
        z0, z2 = g0[sel], g2[sel]
        ok = np.isfinite(e_grid[idx, sel])
        idx, z0, z2 = idx[ok], z0[ok], z2[ok]
    else:
        need = (~(_torus_dist(x0, x2, gb0, gb2) <= SAME_BASIN * TWO_PI / GRID)
                | ~np.isfinite(f) | prob.bounded)
        idx = np.nonzero(need & np.isfinite(e_grid[rows, best]))[0]
        z0, z2 = gb0[idx], gb2[idx]
    if idx.size:
        y0, y2, jy = newton_jets(Pairs(prob, idx), z0, z2, search_nodes, SEARCH_ITERS,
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

    1. coarse grid (``grid_bending``, ``GRID_NODES`` rule) and the CC choice (HC alpha at the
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
    pairs = Pairs(prob, rows)
    jet = pairs.jets(x0, x2, POLISH_NODES)
    with np.errstate(invalid="ignore"):
        redo = ~(np.abs(jet[0] - f) <= QUAD_CHECK * np.abs(jet[0]))
    idx = np.nonzero(redo)[0]
    if idx.size:
        y0, y2, _, _, _ = _search_bending(prob.subset(idx), ACCURATE_SEARCH_NODES,
                                          ACCURATE_GRID_NODES, ACCURATE_GRID_SEEDS)
        x0[idx], x2[idx] = y0, y2
        jet[:, idx] = pairs.jets(y0, y2, POLISH_NODES, idx)
    x0, x2, jet = newton_jets(pairs, x0, x2, POLISH_NODES, POLISH_ITERS, POLISH_TOL, jet=jet)
    if prob.bounded:
        fw = prob(x0[:, None], x2[:, None], FINAL_NODES)[:, 0]
        return _finish(prob, x0, x2, fw, cc0, cc2)
    # the winner and CC at the final rule in one evaluation
    fw = prob(np.stack([x0, cc0], axis=1), np.stack([x2, cc2], axis=1), FINAL_NODES)
    return _finish(prob, x0, x2, fw[:, 0], cc0, cc2, e_cc=fw[:, 1])


def _finish(prob, phi0, phi2, e_best, cc0, cc2, e_cc=None):
    """Bounds (boundary search) or the never-worse-than-CC rule, then wrap the angles.

    ``e_cc``: CC's energy at ``FINAL_NODES`` when the caller has it."""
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
        if e_cc is None:
            e_cc = prob(cc0[:, None], cc2[:, None], FINAL_NODES)[:, 0]
        use_cc = e_cc < e_best
        phi0 = np.where(use_cc, cc0, phi0)
        phi2 = np.where(use_cc, cc2, phi2)
    feasible = np.isfinite(e_best)
    return np.mod(phi0, TWO_PI), np.mod(phi2, TWO_PI), feasible


def _valley_quartic(ph, uh, wh, t):
    """``|P(t)|^2 - |Q(t)|^2`` and ``P(t)``, ``Q(t)`` of :func:`valley_points`."""
    pt = 2.0 * ph * (t * (1.0 - t) - 0.75 * ((1.0 - t) ** 2 + t * t))
    qt = 0.5 * ((1.0 - t) ** 2 * uh + t * t * wh)
    return (pt * np.conj(pt)).real - (qt * np.conj(qt)).real, pt, qt


def valley_points(prob, n_beta=VALLEY_BETAS, reach=VALLEY_REACH, step=VALLEY_STEP):
    """Points of the torus where the curve has an inflection just outside [0, 1] (analytic).

    The total energy has walls where ``z = w_j + i w_k`` has a real root in [0, 1] (an
    inflection: E = inf) and, along the same curves of the torus where the root is real but
    just outside [0, 1], narrow valleys that a coarse grid misses and where the global minimum
    often lies. In the gauge of :func:`grid_bending` (fixed beta: A0, A2 and B fixed,
    A1 = B exp(-alpha i)/4 - 3(A0 + A2)/4), z(t) = P(t) + exp(alpha i) Q(t) with
    P = 2 p (t(1-t) - 3/4((1-t)^2 + t^2)), Q = ((1-t)^2 u + t^2 w)/2, where p, u, w are the
    (j + i k) parts of A0* A2, A0* B, B* A2. A real root t needs |P(t)| = |Q(t)| (a real quartic)
    and then alpha = arg(-P(t)/Q(t)). On each of ``n_beta`` lines of beta the root nearest to
    t = 0 in [-reach, 0] and nearest to t = 1 in [1, 1 + reach] is found (sign change on a
    ``step`` grid, then regula falsi). Returns phi0, phi2 (n, 2 n_beta), NaN where none.
    """
    beta = (np.arange(n_beta) + 0.25) * (TWO_PI / n_beta)                       # (K,)
    a0 = cf_rot_i(prob.q0c[:, None, :], -0.5 * beta[:, None])                   # (4, K, n)
    a2 = cf_rot_i(prob.q2c[:, None, :], 0.5 * beta[:, None])
    ks = np.arange(int(round(reach / step)) + 1) * step
    alphas = []
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        b, _ = cf_hopf(prob.cc[:, None, :] + 5.0 * cf_sym_sandwich(a0, a2))
        p, u, w = cf_conj_mul(a0, a2), cf_conj_mul(a0, b), cf_conj_mul(b, a2)
        ph, uh, wh = p[2] + 1j * p[3], u[2] + 1j * u[3], w[2] + 1j * w[3]      # (K, n)
        for ts in (-ks, 1.0 + ks):                   # outward from each end of [0, 1]
            g = _valley_quartic(ph[:, None], uh[:, None], wh[:, None], ts[None, :, None])[0]
            change = np.sign(g[:, 1:]) != np.sign(g[:, :-1])                    # (K, T-1, n)
            first = np.argmax(change, axis=1)[:, None]
            has = np.take_along_axis(change, first, axis=1)[:, 0]
            ga = np.take_along_axis(g, first, axis=1)[:, 0]
            gb = np.take_along_axis(g, first + 1, axis=1)[:, 0]
            ta, tb = ts[first[:, 0]], ts[first[:, 0] + 1]
            for _ in range(3):
                tr = ta + (tb - ta) * ga / (ga - gb)
                gr = _valley_quartic(ph, uh, wh, tr)[0]
                left = np.sign(gr) == np.sign(ga)
                ta, ga = np.where(left, tr, ta), np.where(left, gr, ga)
                tb, gb = np.where(left, tb, tr), np.where(left, gb, gr)
            _, pt, qt = _valley_quartic(ph, uh, wh, ta + (tb - ta) * ga / (ga - gb))
            alphas.append(np.where(has, np.angle(-pt / qt), np.nan))
    alpha = np.concatenate(alphas, axis=0)                                      # (2K, n)
    bb = np.concatenate([beta, beta])[:, None]
    return (alpha - 0.5 * bb).T, (alpha + 0.5 * bb).T


def min_energy_angles(prob):
    """Global search over the torus for a block of frames; returns phi0, phi2 (n,), feasible.

    The bending energy uses the analytic search (``_min_energy_bending``), the total energy
    :func:`min_energy_total`.
    """
    if prob.energy == "bending":
        return _min_energy_bending(prob)
    return min_energy_total(prob)


def min_energy_total(prob):
    """Global minimum of the total energy for a block of frames (exact energies).

    The landscape has walls: where the curve has an inflection inside [0, 1] the energy is
    infinite, so the torus splits into cells and a local method stays in its cell; along the
    same curves, where the inflection lies just outside [0, 1], it has narrow valleys (about
    0.03 rad wide) that hold the global minimum in a few per cent of CBHA-like poses. Every
    energy below is the closed-form :func:`total_energy` (spikes included):

    1. a ``TOTAL_GRID x TOTAL_GRID`` grid of the torus;
    2. the valleys located analytically (:func:`valley_points`) on ``VALLEY_BETAS`` lines;
    3. seeds: CC (with length bounds: the HC alpha at the best grid beta), the best
       ``TOTAL_GRID_SEEDS`` grid points and the best ``VALLEY_SEEDS`` valley points;
    4. a trust-region modified Newton iteration (6-point finite differences, steps that raise the
       energy are rejected, so a seed never crosses a wall) from every seed, to a predicted
       relative decrease of ``SEARCH_FD_TOL``; pairs far above their frame's best are pruned
       (``PRUNE_AFTER``), and pairs next to a lower pair of their frame dropped
       (``DEDUPE_AFTER``, :func:`_duplicates`);
    5. the refined seeds are compared at ``CHECK_NODES`` (where the node-free energy is not
       trusted, a rule of a few nodes can be off where two poles nearly coincide; a candidate
       is chosen on a value that agrees with the final rule), the lowest wins and is
       converged to ``FD_CONVERGED``; it is compared with CC as in the bending search.
    """
    n = prob.di.shape[0]
    rows = np.arange(n)
    g = (np.arange(TOTAL_GRID) + 0.5) * (TWO_PI / TOTAL_GRID)
    p0, p2 = np.meshgrid(g, g, indexing="ij")
    p0 = np.broadcast_to(p0.ravel(), (n, TOTAL_GRID * TOTAL_GRID))
    p2 = np.broadcast_to(p2.ravel(), (n, TOTAL_GRID * TOTAL_GRID))
    e_grid = prob(p0, p2, TOTAL_NODES)
    top = np.argsort(e_grid, axis=1)[:, :TOTAL_GRID_SEEDS]
    v0, v2 = valley_points(prob)
    ok = np.isfinite(v0)
    e_val = np.full(v0.shape, np.inf)
    iv, kv = np.nonzero(ok)
    if iv.size:
        e_val[iv, kv] = prob.subset(iv)(v0[iv, kv][:, None], v2[iv, kv][:, None],
                                        TOTAL_NODES)[:, 0]
    vtop = np.argsort(e_val, axis=1)[:, :VALLEY_SEEDS]
    cc0, cc2 = prob.cc_angles()
    if prob.bounded:
        # CC may violate the bounds: use the best grid beta with the HC alpha
        beta = p2[rows, top[:, 0]] - p0[rows, top[:, 0]]
        alpha = prob.hc_alpha(beta)
        s0, s2 = alpha - beta / 2, alpha + beta / 2
    else:
        s0, s2 = cc0, cc2
    x = np.concatenate([np.stack([s0, s2], axis=-1)[:, None],
                        np.stack([p0[rows[:, None], top], p2[rows[:, None], top]], axis=-1),
                        np.stack([v0[rows[:, None], vtop], v2[rows[:, None], vtop]], axis=-1)],
                       axis=1)  # (n, S, 2)
    use = np.isfinite(x[..., 0])
    use[:, -VALLEY_SEEDS:] &= np.isfinite(e_val[rows[:, None], vtop])
    ns = x.shape[1]
    frame, seed = np.nonzero(use)
    # the seeds' energies at TOTAL_NODES where known (grid and valley points; not CC)
    fs = np.concatenate([np.full((n, 1), np.nan), e_grid[rows[:, None], top],
                         e_val[rows[:, None], vtop]], axis=1)
    xp, fp = _newton_active(prob.subset(frame), x[frame, seed].copy(), TOTAL_NODES,
                            NEWTON_ITERS, frame=frame, fx=fs[frame, seed], tol=SEARCH_FD_TOL)
    x[frame, seed] = xp
    fc = np.full((n, ns), np.inf)
    fc[frame, seed] = prob.subset(frame)(xp[:, :1], xp[:, 1:], CHECK_NODES)[:, 0]
    ft = np.full((n, ns), np.nan)
    ft[frame, seed] = fp
    win = np.argmin(fc, axis=1)
    # the winner converged to FD_CONVERGED (the other pairs stopped at SEARCH_FD_TOL)
    xw, _ = _newton_active(prob, x[rows, win].copy(), TOTAL_NODES, NEWTON_ITERS,
                           fx=ft[rows, win])
    w0, w2 = xw[:, 0], xw[:, 1]
    # the winner at the rule CC is compared with (ties within rounding must go one way)
    fw = prob(w0[:, None], w2[:, None], FINAL_NODES)[:, 0]
    return _finish(prob, w0, w2, fw, cc0, cc2)
