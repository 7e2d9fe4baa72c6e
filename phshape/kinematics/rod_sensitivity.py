"""Rod statics with forward sensitivities: the shape and its derivatives in one integration.

The rod ODE of :mod:`phshape.kinematics.rod_statics` (same equations, same units, same frames)
is integrated together with its **variational (tangent) equations** with respect to the three
base-moment components ``m0`` and the rod inputs (the tube pressures, through the linear map
:meth:`phshape.kinematics.actuation.SimulatorSettings.rod_inputs`). One integration then gives
the state at every section end, the shooting Jacobian ``d m(L) / d m0`` and the input Jacobians
``d (p, R, m, tube lengths) / d pressures``: what the inversions of :mod:`phshape.kinematics.rod`
need, without finite differences.

Variational equations
---------------------
With ``w = R^T m``, ``K = c diag(EI, EI, GJ)(s)`` (``c`` the pressure stiffening) and
``u = K^-1 w + u*``, ``u* = (b / r(s), 0)``, a tangent ``(dp, dR, dm, dT)`` along a direction
that changes the inputs by ``(dlam, db, dc)`` obeys::

    dw  = dR^T m + R^T dm
    du  = K^-1 dw - (dc / c) K^-1 w + (db / r, 0)
    dp' = dlam d3 + lam dd3
    dR' = dR hat(u) + R hat(du)
    dm' = n x dp'                  (n(s) = F_tip + g M(s) does not depend on the inputs)
    dT_i' = (t_i . dt_i) / |t_i|   (tube-curve speed, as rod_statics)

Integrator
----------
A fixed-step Gragg-Bulirsch-Stoer scheme: ``macro_steps`` steps per section, each the modified
midpoint rule with 2, 4, ..., 2 ``levels`` sub-steps, extrapolated to zero step in ``h^2``
(the Aitken-Neville result, as fixed Lagrange weights; order ``2 levels``). The scheme is
explicit and linear in its stages, so the tangents it propagates are the **exact derivatives of
the discrete map** (not an approximation of them), and the extrapolation without the coarsest
result gives an error estimate per frame (of that lower-order result, so conservative): a
section whose estimate exceeds ``int_tol`` is integrated again with twice the steps. A section
integrates only the directions active so far (the base moment and the inputs of this and the
earlier sections; the others are exactly zero there). The default (one macro step per section, order 12,
74 right-hand sides for the two sections) agrees with DOP853 at rtol 1e-13 to ~6e-9 mm on the
bundled trajectory (estimate ~2e-8 mm), better than the simulator's own DOP853 at rtol 1e-9
(~5e-8 mm). The simulator keeps its integrator; this module is the inversions' fast path,
checked against it in the tests.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from phshape.kinematics.rod_statics import RodParams

__all__ = ["EquilibriumJet", "InputMap", "RodTangent", "equilibrium_jet", "extrapolation_weights",
           "input_map", "integrate_tangent", "load_threshold", "shoot"]

# State layout (as rod_statics): p (3), R row-major (9), m (3), tube arc lengths (n_tubes).
_P = slice(0, 3)
_R = slice(3, 12)
_M = slice(12, 15)
_T0 = 15

#: Most step doublings of a section whose error estimate exceeds ``int_tol``.
MAX_REFINE = 6


@dataclass(frozen=True)
class InputMap:
    """The affine map pressures -> rod inputs, ``v(p) = v0 + p @ dv`` per section.

    Attributes
    ----------
    stretch0 : ndarray, shape (n_sections,)
    d_stretch : ndarray, shape (n_inputs, n_sections)
    bstar0 : ndarray, shape (n_sections, 2)
    d_bstar : ndarray, shape (n_inputs, n_sections, 2)
    stiff0 : ndarray, shape (n_sections,)
    d_stiff : ndarray, shape (n_inputs, n_sections)
    """

    stretch0: np.ndarray
    d_stretch: np.ndarray
    bstar0: np.ndarray
    d_bstar: np.ndarray
    stiff0: np.ndarray
    d_stiff: np.ndarray

    @property
    def n_inputs(self) -> int:
        return self.d_stretch.shape[0]

    def evaluate(self, pressures):
        """``(stretch, bstar, stiffening)`` at ``pressures`` (n, n_inputs)."""
        p = np.asarray(pressures, dtype=float)
        return (self.stretch0 + p @ self.d_stretch,
                self.bstar0 + np.einsum("ni,ikc->nkc", p, self.d_bstar),
                self.stiff0 + p @ self.d_stiff)


def input_map(rod_inputs, n_inputs: int) -> InputMap:
    """Derivatives of an affine ``rod_inputs(pressures) -> (stretch, bstar, stiffening)``.

    Parameters
    ----------
    rod_inputs : callable
        E.g. :meth:`SimulatorSettings.rod_inputs`; must be affine in the pressures (it is: free
        strains proportional to pressure). The map is probed at zero and at the unit vectors,
        then checked at a second point, so a non-affine map raises instead of giving wrong
        derivatives.
    n_inputs : int

    Returns
    -------
    InputMap
    """
    probe = np.vstack([np.zeros(n_inputs), np.eye(n_inputs)])
    st, bs, sf = (np.asarray(a, dtype=float) for a in rod_inputs(probe))
    out = InputMap(stretch0=st[0], d_stretch=st[1:] - st[0], bstar0=bs[0], d_bstar=bs[1:] - bs[0],
                   stiff0=sf[0], d_stiff=sf[1:] - sf[0])
    check = np.linspace(0.3, 1.1, n_inputs)[None]
    got = rod_inputs(check)
    want = out.evaluate(check)
    if not all(np.allclose(g, w, rtol=1e-12, atol=1e-12) for g, w in zip(got, want, strict=True)):
        raise ValueError("rod_inputs is not affine in the pressures: no constant input Jacobian.")
    return out


@dataclass(frozen=True)
class RodTangent:
    """States at the section ends and their derivatives w.r.t. ``z = (m0, pressures)``.

    Attributes
    ----------
    values : ndarray, shape (n_frames, n_sections, n_state)
        ``p (3), R row-major (9), m (3), tube lengths (n_tubes)`` at the end of each section
        (tube lengths cumulative from the base).
    tangents : ndarray, shape (n_frames, n_sections, 3 + n_inputs, n_state)
        ``d values / d z_j`` (``z_0..2`` the base moment, N mm; ``z_3..`` the inputs, bar).
    error : ndarray, shape (n_frames,)
        Largest extrapolation error estimate of the position (mm) over the steps.
    """

    values: np.ndarray
    tangents: np.ndarray
    error: np.ndarray

    def position(self, k: int = -1):
        """Backbone point at the end of section ``k`` and its z-derivatives (n, 3), (n, nz, 3)."""
        return self.values[:, k, _P], self.tangents[:, k, :, _P]

    def rotation(self, k: int = -1):
        """Material frame (n, 3, 3) and its z-derivatives (n, nz, 3, 3) at the end of ``k``."""
        n, nz = self.tangents.shape[0], self.tangents.shape[2]
        return (self.values[:, k, _R].reshape(n, 3, 3),
                self.tangents[:, k, :, _R].reshape(n, nz, 3, 3))

    def moment(self, k: int = -1):
        """Internal moment (n, 3) and its z-derivatives (n, nz, 3) at the end of ``k``."""
        return self.values[:, k, _M], self.tangents[:, k, :, _M]

    def tube_lengths(self, k: int = -1):
        """Cumulative tube lengths (n, n_tubes) and their z-derivatives at the end of ``k``."""
        return self.values[:, k, _T0:], self.tangents[:, k, :, _T0:]


#: Cyclic index permutations: column j of R hat(v) is v[j+2] R[:, j+1] - v[j+1] R[:, j+2].
_C1, _C2 = np.array([1, 2, 0]), np.array([2, 0, 1])


class _Section:
    """Right-hand side of the state and its tangents on one section (batched over frames).

    Layout ``z[c, 0, frame]``: state component ``c``; ``z[c, 1 + j, frame]``: its derivative
    along direction ``j``. Small leading axes and the frames last keep every product an
    elementwise operation with long inner loops; few, large operations per call.
    """

    def __init__(self, rod: RodParams, lam, bstar, stiff, dlam, dbstar, dstiff, tip_force,
                 gravity):
        n = lam.shape[0]
        nz = 3 + dlam.shape[1]
        self.lam = lam[None, :]  # (1, n)
        self.bstar = np.zeros((3, 1, n))  # u* = bstar / r(s)
        self.bstar[:2, 0] = bstar.T
        # input directions (zero for the three base-moment directions)
        self.dlam = np.zeros((nz, n))
        self.dlam[3:] = dlam.T
        self.db = np.zeros((3, nz, n))
        self.db[:2, 3:] = dbstar.transpose(2, 1, 0)
        self.dc_c = np.zeros((nz, n))
        self.dc_c[3:] = (dstiff / stiff[:, None]).T
        self.tip_force, self.gravity = tip_force.T[:, None], gravity.T[:, None]  # (3, 1, n)
        psi = np.asarray(rod.tube_angles, dtype=float)
        self.c, self.sn = np.cos(psi)[:, None, None], np.sin(psi)[:, None, None]  # (nt, 1, 1)
        # linear radius and stiffness, quadratic mass beyond s: plain floats per call
        lt = rod.total_length
        self.radius = (rod.radius[0], (rod.radius[1] - rod.radius[0]) / lt)
        self.ei = (rod.bending_stiffness[0],
                   (rod.bending_stiffness[1] - rod.bending_stiffness[0]) / lt)
        rho0, rho1 = rod.linear_density
        self.mass = (rho0, (rho1 - rho0) / (2.0 * lt), lt)
        self.dr_c, self.dr_s = self.radius[1] * self.c, self.radius[1] * self.sn
        self.kdiag = np.array([1.0, 1.0, 1.0 / rod.torsion_ratio])[:, None, None] \
            / stiff[None, None, :]  # (3, 1, n), times 1/EI(s)

    def __call__(self, s, z):
        """``dz/ds`` for ``z`` of shape (n_state, 1 + nz, n_frames)."""
        r = self.radius[0] + self.radius[1] * s
        rho0, drho, lt = self.mass
        mass = rho0 * (lt - s) + drho * (lt * lt - s * s)
        rot = z[_R].reshape(3, 3, *z.shape[1:])  # rot[i, j] = R_ij (state and tangents)
        m = z[_M]
        r0, m0, dm = rot[:, :, :1], m[:, :1], m[:, 1:]  # the state; the moment tangents
        kinv = self.kdiag * (1.0 / (self.ei[0] + self.ei[1] * s))
        # R^T m for the state (and dR^T m for the tangents); + R^T dm for the tangents
        a = rot[0] * m0[0] + rot[1] * m0[1] + rot[2] * m0[2]
        dw = a[:, 1:] + r0[0] * dm[0] + r0[1] * dm[1] + r0[2] * dm[2]
        kw = kinv * a[:, :1]
        u = kw + self.bstar * (1.0 / r)
        du = kinv * dw - self.dc_c * kw + self.db * (1.0 / r)
        out = np.empty_like(z)
        # R' = R hat(u); dR' = dR hat(u) + R hat(du)
        d = u.take(_C2, axis=0)[None] * rot.take(_C1, axis=1) \
            - u.take(_C1, axis=0)[None] * rot.take(_C2, axis=1)
        d[:, :, 1:] += du.take(_C2, axis=0)[None] * r0.take(_C1, axis=1) \
            - du.take(_C1, axis=0)[None] * r0.take(_C2, axis=1)
        out[_R] = d.reshape(9, *z.shape[1:])
        # p' = lam d3; dp' = lam dd3 + dlam d3
        pp = out[_P]
        np.multiply(self.lam, rot[:, 2], out=pp)
        pp[:, 1:] += self.dlam * r0[:, 2]
        # m' = n x p' (n(s) = F_tip + g M(s) does not depend on the state or the inputs)
        nv = self.tip_force + self.gravity * mass
        out[_M] = nv.take(_C1, axis=0) * pp.take(_C2, axis=0) \
            - nv.take(_C2, axis=0) * pp.take(_C1, axis=0)
        # tube curve speed |lam e3 + r' a + r u x a| and its tangent
        ru = r * u
        tx = self.dr_c - ru[2] * self.sn
        ty = self.dr_s + ru[2] * self.c
        tz = self.lam + (ru[0] * self.sn - ru[1] * self.c)
        speed = np.sqrt(tx * tx + ty * ty + tz * tz)
        out[_T0:, :1] = speed
        rdu = r * du
        out[_T0:, 1:] = ((ty * self.c - tx * self.sn) * rdu[2]
                         + tz * (self.dlam + (rdu[0] * self.sn - rdu[1] * self.c))) / speed
        return out


def extrapolation_weights(levels: int) -> tuple[np.ndarray, np.ndarray]:
    """Weights of the extrapolation to zero step in ``h^2`` of midpoint results with 2, 4, ...,
    2 ``levels`` sub-steps (Lagrange at 0 in ``x = 1 / n^2``; what Aitken-Neville computes).

    Returns the weights of the full extrapolation (order 2 ``levels``) and of the one without the
    coarsest result (order 2 ``levels`` - 2; their difference is the error estimate).
    """
    x = 1.0 / (2.0 * np.arange(1, levels + 1)) ** 2

    def lagrange_at_zero(nodes):
        return np.array([np.prod([nodes[k] / (nodes[k] - nodes[j])
                                  for k in range(nodes.size) if k != j])
                         for j in range(nodes.size)])

    return lagrange_at_zero(x), np.r_[0.0, lagrange_at_zero(x[1:])]


def _gbs_step(f, s0, h, z, weights):
    """One extrapolated modified-midpoint step; returns the new state and the error estimate."""
    w_best, w_low = weights
    f0 = f(s0, z)
    best = None
    low = np.zeros((3, z.shape[2]))  # positions only, for the estimate
    for j in range(1, w_best.size + 1):
        nsub = 2 * j
        hs = h / nsub
        zm, zc = z, z + hs * f0
        for i in range(1, nsub):
            nxt = f(s0 + i * hs, zc)
            nxt *= 2.0 * hs
            nxt += zm
            zm, zc = zc, nxt
        best = zc * w_best[j - 1] if best is None else best + zc * w_best[j - 1]
        low += w_low[j - 1] * zc[_P, 0]
    err = np.abs(best[_P, 0] - low).max(axis=0)
    return best, err


def integrate_tangent(rod: RodParams, imap: InputMap, pressures, m0, *, tip_force=None,
                      gravity=None, macro_steps: int = 1, levels: int = 6,
                      int_tol: float = 1e-7) -> RodTangent:
    """Integrate the rod and its tangents from the base to the tip (batched over frames).

    Parameters
    ----------
    rod : RodParams
    imap : InputMap
        Pressures -> rod inputs (:func:`input_map`).
    pressures : array_like, shape (n_frames, n_inputs)
    m0 : array_like, shape (n_frames, 3)
        Base moment, N mm (base frame).
    tip_force, gravity : array_like, shape (n_frames, 3) or (3,), optional
        Tip force (N) and gravity (m/s^2), base frame, as in
        :func:`phshape.kinematics.rod_statics.solve_equilibrium`.
    macro_steps : int
        Steps per section of the extrapolation scheme (doubled where the estimate exceeds
        ``int_tol``; at most :data:`MAX_REFINE` doublings, after which ``error`` tells).
    levels : int
        Extrapolation levels (sub-step sequence 2, 4, ..., 2 levels; order 2 levels).
    int_tol : float
        Error estimate bound on the backbone points, mm.

    Returns
    -------
    RodTangent
    """
    p = np.atleast_2d(np.asarray(pressures, dtype=float))
    n, ni = p.shape
    m0 = np.asarray(m0, dtype=float).reshape(n, 3)
    fz = np.zeros((n, 3)) if tip_force is None else np.broadcast_to(
        np.asarray(tip_force, float), (n, 3))
    gz = np.zeros((n, 3)) if gravity is None else np.broadcast_to(
        np.asarray(gravity, float), (n, 3))
    lam, bstar, stiff = imap.evaluate(p)
    n_state = _T0 + len(rod.tube_angles)
    nz = 3 + ni
    z = np.zeros((n_state, 1 + nz, n))
    z[_R, 0] = np.eye(3).reshape(9, 1)
    z[_M, 0] = m0.T
    z[_M, 1:4] = np.eye(3)[:, :, None]
    starts = rod.section_starts
    ends_v, ends_t = [], []
    error = np.zeros(n)
    # an input acts from the first section it changes on: before that its tangent is exactly
    # zero, so each section integrates only the directions active so far
    acts = (np.abs(imap.d_stretch) + np.abs(imap.d_bstar).sum(axis=2) + np.abs(imap.d_stiff)) > 0
    seen = np.zeros(ni, bool)
    for k in range(rod.n_sections):
        seen |= acts[:, k]
        inp = np.flatnonzero(seen)
        cols = np.r_[0, 1, 2, 3, 4 + inp]
        f = _Section(rod, lam[:, k], bstar[:, k], stiff[:, k],
                     np.broadcast_to(imap.d_stretch[inp, k], (n, inp.size)),
                     np.broadcast_to(imap.d_bstar[inp, k], (n, inp.size, 2)),
                     np.broadcast_to(imap.d_stiff[inp, k], (n, inp.size)), fz, gz)
        steps = int(macro_steps)
        for _ in range(MAX_REFINE + 1):
            zk, err = _integrate_section(f, starts[k], starts[k + 1], z[:, cols], steps, levels)
            if err.max() <= int_tol:
                break
            steps *= 2
        z[:, cols] = zk
        error = np.maximum(error, err)
        ends_v.append(z[:, 0].T.copy())
        ends_t.append(z[:, 1:].transpose(2, 1, 0).copy())
    return RodTangent(values=np.stack(ends_v, axis=1), tangents=np.stack(ends_t, axis=1),
                      error=error)


def _integrate_section(f, s0, s1, z, steps, levels):
    h = (s1 - s0) / steps
    err = np.zeros(z.shape[2])
    weights = extrapolation_weights(levels)
    for i in range(steps):
        z, e = _gbs_step(f, s0 + i * h, h, z, weights)
        err = np.maximum(err, e)
    return z, err



@dataclass(frozen=True)
class EquilibriumJet:
    """Section-end outputs at an (almost) equilibrium and their derivatives along equilibria.

    The integration at ``(m0, p)`` leaves a tip moment ``m(L)``; the Newton correction
    ``dm0 = -A^-1 m(L)`` (``A = d m(L) / d m0``) is applied to the base moment and, to first
    order, to every output, so the values are those of the equilibrium at ``p`` up to
    ``O(|m(L)|^2)``. The derivatives are total derivatives along the equilibrium manifold:
    ``dX/dp = dX/dp|m0 + dX/dm0 . dm0/dp`` with ``dm0/dp = -A^-1 d m(L)/dp``.

    Attributes
    ----------
    tip, junction : ndarray, shape (n_frames, 3)
        Backbone point at the tip and at the end of the first section, base frame, mm.
    rot : ndarray, shape (n_frames, 3, 3)
        Tip material frame (columns d1, d2, d3).
    lengths : ndarray, shape (n_frames, 2 * n_tubes)
        Tube lengths base -> tip, then base -> end of the first section, mm.
    m0 : ndarray, shape (n_frames, 3)
        Corrected base moment, N mm.
    shooting_residual : ndarray, shape (n_frames,)
        ``|m(L)|`` of the integration (before the correction), N mm.
    d_tip, d_junction : ndarray, shape (n_frames, n_inputs, 3)
    d_rot : ndarray, shape (n_frames, n_inputs, 3, 3)
    d_lengths : ndarray, shape (n_frames, n_inputs, 2 * n_tubes)
    d_m0 : ndarray, shape (n_frames, n_inputs, 3)
        Derivatives with respect to each input (row ``i``: along input ``i``), per bar.
    """

    tip: np.ndarray
    junction: np.ndarray
    rot: np.ndarray
    lengths: np.ndarray
    m0: np.ndarray
    shooting_residual: np.ndarray
    d_tip: np.ndarray
    d_junction: np.ndarray
    d_rot: np.ndarray
    d_lengths: np.ndarray
    d_m0: np.ndarray


def equilibrium_jet(rod: RodParams, imap: InputMap, pressures, m0, *, tip_force=None,
                    gravity=None, **integration) -> EquilibriumJet:
    """One tangent integration at ``(m0, pressures)``, Newton-corrected (:class:`EquilibriumJet`).

    ``integration`` goes to :func:`integrate_tangent` (``macro_steps``, ``levels``, ``int_tol``).
    """
    m0 = np.atleast_2d(np.asarray(m0, dtype=float))
    t = integrate_tangent(rod, imap, pressures, m0, tip_force=tip_force, gravity=gravity,
                          **integration)
    m_tip, dm = t.moment(-1)
    a = dm[:, :3].transpose(0, 2, 1)  # (n, 3 [m(L)], 3 [m0])
    b = dm[:, 3:].transpose(0, 2, 1)  # (n, 3 [m(L)], n_inputs)
    step = -np.linalg.solve(a, m_tip[..., None])[..., 0]  # (n, 3)
    sens = -np.linalg.solve(a, b).transpose(0, 2, 1)  # (n, n_inputs, 3): dm0/dp_i

    def corrected(value, tangent):
        flat = tangent.reshape(tangent.shape[0], tangent.shape[1], -1)
        v = value.reshape(value.shape[0], -1) + np.einsum("nj,njk->nk", step, flat[:, :3])
        d = flat[:, 3:] + np.einsum("nij,njk->nik", sens, flat[:, :3])
        return v.reshape(value.shape), d.reshape((d.shape[0], d.shape[1]) + value.shape[1:])

    tip, d_tip = corrected(*t.position(-1))
    junction, d_junction = corrected(*t.position(0))
    rot, d_rot = corrected(*t.rotation(-1))
    total, d_total = corrected(*t.tube_lengths(-1))
    sec1, d_sec1 = corrected(*t.tube_lengths(0))
    return EquilibriumJet(tip=tip, junction=junction, rot=rot,
                          lengths=np.concatenate([total, sec1], axis=1), m0=m0 + step,
                          shooting_residual=np.linalg.norm(m_tip, axis=1), d_tip=d_tip,
                          d_junction=d_junction, d_rot=d_rot,
                          d_lengths=np.concatenate([d_total, d_sec1], axis=2), d_m0=sens)


def load_threshold(rod: RodParams, pressures, imap: InputMap, tip_force, gravity, tol):
    """Shooting tolerance per frame, ``tol (1 + M_ref)`` as in ``solve_equilibrium``, N mm."""
    stretch = imap.evaluate(np.atleast_2d(pressures))[0]
    n = stretch.shape[0]
    fz = np.zeros((n, 3)) if tip_force is None else np.broadcast_to(tip_force, (n, 3))
    gz = np.zeros((n, 3)) if gravity is None else np.broadcast_to(gravity, (n, 3))
    scale = (np.linalg.norm(fz, axis=1) + np.linalg.norm(gz, axis=1) * rod.total_mass) \
        * rod.total_length * stretch.max(axis=1)
    return tol * (1.0 + scale)


def shoot(rod: RodParams, imap: InputMap, pressures, m0_guess=None, *, tip_force=None,
          gravity=None, tol: float = 1e-9, max_iter: int = 25, **integration):
    """Newton shooting on the base moment with the analytic Jacobian (batched over frames).

    Parameters
    ----------
    rod, imap, pressures, tip_force, gravity
        As :func:`equilibrium_jet`.
    m0_guess : array_like, shape (n_frames, 3), optional
        Start (default zero); Newton steps are capped at half the current moment scale, as
        ``solve_equilibrium`` does.
    tol : float
        Stop when ``|m(L)| <= tol (1 + M_ref)`` (the returned values carry one more Newton
        correction on top).

    Returns
    -------
    jet : EquilibriumJet
    converged : ndarray of bool, shape (n_frames,)
    """
    p = np.atleast_2d(np.asarray(pressures, dtype=float))
    n = p.shape[0]
    m0 = np.zeros((n, 3)) if m0_guess is None else np.array(m0_guess, dtype=float).reshape(n, 3)
    fz, gz = (np.zeros((n, 3)) if v is None else np.broadcast_to(np.asarray(v, float), (n, 3))
              for v in (tip_force, gravity))
    thr = load_threshold(rod, p, imap, fz, gz, tol)
    cap = 0.5 * (thr / tol)  # half the load moment scale (+1)
    out: dict = {}
    converged = np.zeros(n, bool)
    active = np.arange(n)
    for it in range(max_iter + 1):
        jet = equilibrium_jet(rod, imap, p[active], m0[active], tip_force=fz[active],
                              gravity=gz[active], **integration)
        ok = jet.shooting_residual <= thr[active]
        finite = np.isfinite(jet.m0).all(axis=1)
        done = ok | ~finite | (it == max_iter)
        _store(out, jet, active[done], done, n)
        converged[active[ok]] = True
        step = jet.m0 - m0[active]
        big = np.linalg.norm(step, axis=1)
        lim = cap[active] + 0.5 * np.linalg.norm(m0[active], axis=1)
        step *= np.minimum(1.0, lim / np.maximum(big, 1e-300))[:, None]
        m0[active] += np.where(finite[:, None], step, 0.0)
        active = active[~done]
        if active.size == 0:
            break
    return EquilibriumJet(**out), converged


def _store(out: dict, jet: EquilibriumJet, rows, mask, n: int) -> None:
    """Write the rows ``mask`` of ``jet`` to frames ``rows`` of the arrays in ``out``."""
    for k in EquilibriumJet.__dataclass_fields__:
        v = getattr(jet, k)
        if k not in out:
            out[k] = np.full((n,) + v.shape[1:], np.nan)
        out[k][rows] = v[mask]
