"""The PH-FKM's length model ``L(p)`` and its Jacobian (:mod:`phshape.kinematics.ph_forward`).

For a batch of frames with a fixed base pose and an imposed tip direction,
:class:`LengthModel` maps trial tip positions ``p`` to the PH-IKM's tube lengths
(``L1..L3``, plus ``l1..l3`` to the junction for the six-length method) and gives:

* the global angle search at a tip (:meth:`LengthModel.evaluate`, i.e.
  :func:`phshape.kinematics.ph.ph_ik`);
* the min-energy angles *tracked* from nearby angles by Newton on ``dE/dphi = 0``
  (:meth:`LengthModel.track`, :meth:`LengthModel.angles`), and the descent from the CC angles
  (:meth:`LengthModel.descend`, a trust-region modified Newton step: :func:`modified_newton`);
* the total derivative ``dL/dp`` with the angles' implicit derivative
  (:meth:`LengthModel.jacobian`: analytic for the min-energy bending model through
  :mod:`phshape.kinematics.ph_jacobian`, else by differences);
* the standard-frame data of the quintics (:class:`FixedFrames`, :class:`StandardData`,
  docs/ph_math.md §3) and the junction's ``h`` at an arc-length fraction (:func:`junction_h`).

The iteration that uses it (per-frame Newton / Gauss-Newton and the trajectory smoother) is
:mod:`phshape.kinematics.ph_forward_solve`; the entry points and the choice of every tolerance
below are documented in :mod:`phshape.kinematics.ph_forward`'s module docstring.
Millimetres and radians; arrays batch first.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from phshape.curves import get_family
from phshape.curves.quintic_closed_forms import preimage, sigma_coefficients, standard_rotation
from phshape.curves.quintic_energy import (
    POLISH_NODES,
    EnergyProblem,
    bending_jets,
)
from phshape.kinematics.ph import h_at_arc_fraction, ph_ik
from phshape.kinematics.ph_jacobian import angle_derivative, energy_jets, tube_length_derivatives
from phshape.kinematics.tubes import tube_lengths_many

__all__ = ["LengthModel", "FixedFrames", "StandardData", "junction_h", "modified_newton",
           "TRACK_LAST"]

#: rad: the last step of the angle tracking (the error is then ~1e-14 rad; the
#: :mod:`~phshape.kinematics.ph_forward` module docstring); also the solver's default.
TRACK_LAST = 1e-7
_EPS_PHI = 1e-3   # rad, energy differences in the free angles
_EPS_P = 1e-2     # mm, energy differences in the tip
_EPS_J = 1e-4     # mm, forward difference of the lengths along the total derivative
_ENERGY_NODES = 16  # Gauss-Legendre nodes of the energy differences
_TRACK_ITERS = 8  # Newton iterations of the angle tracking
_JAC_NODES = 16   # one Gauss-Legendre panel for the lengths' derivative (ph_forward's docstring)
_COARSE_NODES = 8  # nodes of the Jacobian far from the root (ph_forward's docstring)
_DESCEND_ITERS = 30  # iterations of the descent from the CC angles
_TRACK_RADIUS = 0.3  # rad: tracking that moves the angles farther falls back to the search
_ROUNDING = 1e-15  # relative rounding of the energy rule (sum of POLISH_NODES terms)


@dataclass(frozen=True)
class LengthModel:
    """``L(p)`` for a set of frames: fixed base pose, imposed tip direction, model options."""

    robot: object
    base: np.ndarray       # (n, 3)
    bt: np.ndarray         # (n, 3)
    n0: np.ndarray         # (n, 3)
    tangent: np.ndarray    # (n, 3)
    ell: np.ndarray | None  # (n,) end-derivative magnitude for tangent_scale="length"
    frac: np.ndarray | None  # (n,) junction arc-length fraction (None: L1..L3 only)
    selection: str
    energy: str
    tangent_scale: str
    n_nodes: int
    # the tip-independent part of the standard frames (docs/ph_math.md §3), computed once: the axis
    # ``di + df`` is along ``u0 + u1`` whatever the tip (mod. docstring of ph_jacobian)
    fixed: FixedFrames = dataclasses.field(init=False, repr=False, compare=False)

    def __post_init__(self):
        object.__setattr__(self, "fixed", FixedFrames.of(self.bt, self.tangent, self.n0))

    @property
    def n_rows(self) -> int:
        return 3 if self.frac is None else 6

    @property
    def analytic(self) -> bool:
        """The min-energy bending model: analytic Jacobian and angle tracking."""
        return self.selection == "min-energy" and self.energy == "bending"

    def _curves(self, rep, pts, phi):
        kw = {} if self.ell is None else {"length": self.ell[rep]}
        return get_family("quintic-ph").from_hermite(
            self.base[rep], self.bt[rep], pts, self.tangent[rep], tangent_scale=self.tangent_scale,
            selection=self.selection, energy=self.energy, phi0=phi[:, 0], phi2=phi[:, 1], **kw)

    def _energy(self, curve):
        # only differences of it enter (H, M): a 16-node rule is smooth and consistent enough
        if self.energy == "total":
            return np.asarray(curve.total_energy(n_nodes=_ENERGY_NODES), dtype=float)
        return np.asarray(curve.bending_energy(n_nodes=_ENERGY_NODES), dtype=float)

    def _lengths(self, rep, curve):
        ends = [None] if self.frac is None else [None, h_at_arc_fraction(curve, self.frac[rep])]
        out = tube_lengths_many(curve, self.robot.radius_base, self.robot.radius_tip,
                                self.robot.angles, ends, normal0=self.n0[rep], n_nodes=self.n_nodes)
        return np.concatenate(out, axis=1)

    def evaluate(self, idx, pts):
        """Lengths (k, n_rows) and selected angles (k, 2) with the full angle selection."""
        kw = {} if self.ell is None else {"length": self.ell[idx]}
        r = ph_ik(self.base[idx], self.bt[idx], pts, self.tangent[idx], self.robot,
                  normal0=self.n0[idx], selection=self.selection, energy=self.energy,
                  tangent_scale=self.tangent_scale, n_nodes=self.n_nodes, with_section1=False,
                  **kw)
        phi = np.stack([r.curve.phi0, r.curve.phi2], axis=1)
        if self.frac is None:
            return r.total, phi
        ok = r.success
        out = np.full((idx.size, 6), np.nan)
        if np.any(ok):
            sub = np.flatnonzero(ok)
            out[sub] = self._lengths(idx[sub], r.curve.take(sub) if not np.all(ok) else r.curve)
        return out, phi

    def standard(self, idx, pts) -> StandardData:
        """Standard-frame data of the quintics to the tips ``pts`` (docs/ph_math.md §3); the rotation
        and the rotated tangents and base normal from :attr:`fixed` where they do not depend
        on the tip."""
        chord = pts - self.base[idx]
        scale = np.linalg.norm(chord, axis=1) if self.ell is None else self.ell[idx]
        good = np.isfinite(scale) & (scale > 0)
        fx = self.fixed
        rot, u0s, u1s, n0s = fx.rot[idx], fx.u0s[idx], fx.u1s[idx], fx.n0s[idx]
        slow = np.flatnonzero(~(good & fx.ok[idx]))
        if slow.size:  # the chord (or any) fallback axis, or no curve: as standard_rotation
            ids, sc = idx[slow], scale[slow, None]
            r = standard_rotation(fx.u0[ids] * sc, fx.u1[ids] * sc, chord[slow], good[slow])
            rot[slow] = r
            u0s[slow] = np.einsum("nij,nj->ni", r, fx.u0[ids])
            u1s[slow] = np.einsum("nij,nj->ni", r, fx.u1[ids])
            n0s[slow] = np.einsum("nij,nj->ni", r, fx.n0[ids])
        return StandardData(rot, u0s, u1s, np.einsum("nij,nj->ni", rot, chord),
                            None if self.ell is None else self.ell[idx], n0s, scale)

    def problem(self, idx, pts):
        """Standard-frame data and the unbounded bending :class:`EnergyProblem` of the quintics
        to ``pts`` (the problem ``ph_ik``'s angle search solves)."""
        std = self.standard(idx, pts)
        s = std.scale[:, None]
        return std, EnergyProblem(std.u0 * s, std.u1 * s, std.dp, "bending",
                                  np.full(idx.size, -np.inf), np.full(idx.size, np.inf))

    def track(self, idx, pts, phi, last=TRACK_LAST):
        """Min-energy angles at ``pts`` by Newton from ``phi`` (exact H, the search's polish rule)
        until a step below ``last`` (rad; scalar or per frame).

        Returns the angles (k, 2), whether Newton converged to a minimum nearby (else the
        caller falls back to the global search), and the standard-frame data and problem.
        """
        last = np.broadcast_to(np.asarray(last, dtype=float), (idx.size,))
        std, prob = self.problem(idx, pts)
        x0, x2 = phi[:, 0].copy(), phi[:, 1].copy()
        ok = np.zeros(idx.size, dtype=bool)
        act = np.arange(idx.size)
        moved = np.zeros(idx.size)
        for _ in range(_TRACK_ITERS):
            if act.size == 0:
                break
            with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
                jet, _ = bending_jets(prob.q0c[:, act], prob.q2c[:, act], prob.cc[:, act],
                                      prob.ndi[act, 0], prob.ndf[act, 0], x0[act], x2[act],
                                      POLISH_NODES)
                g1, g2, h11, h12, h22 = jet[1], jet[2], jet[3], jet[4], jet[5]
                det = h11 * h22 - h12 * h12
                s0 = -(h22 * g1 - h12 * g2) / det
                s2 = -(h11 * g2 - h12 * g1) / det
            norm = np.hypot(s0, s2)
            good = np.isfinite(norm) & (det > 0) & (h11 > 0)
            moved[act] += np.where(good, norm, np.inf)
            good &= moved[act] <= _TRACK_RADIUS
            x0[act] = np.where(good, x0[act] + s0, x0[act])
            x2[act] = np.where(good, x2[act] + s2, x2[act])
            # quadratic convergence: after a step below TRACK_LAST the error is ~1e-14 rad,
            # as close as the search's own polish (steps below POLISH_TOL) gets
            fin = good & (norm <= last[act])
            ok[act[fin]] = True
            act = act[good & ~fin]
        return np.stack([x0, x2], axis=1), ok, std, prob

    def descend(self, idx, pts):
        """Local minimum of the energy from the CC angles (the global search's first seed) by a
        trust-region modified Newton iteration (exact H, the polish rule; steps that raise the
        energy are refused): the starting basin, checked by the global search at the end.

        Returns lengths (k, n_rows), angles (k, 2) and where it converged (else NaN rows).
        """
        std, prob = self.problem(idx, pts)
        x = np.stack(prob.cc_angles(), axis=1)
        k = idx.size
        radius = np.full(k, 0.5)
        ok = np.zeros(k, dtype=bool)
        act = np.arange(k)
        jet = self._jets(prob, act, x)
        for _ in range(_DESCEND_ITERS):
            if act.size == 0:
                break
            step, newton = modified_newton(jet, radius[act])
            norm = np.linalg.norm(step, axis=1)
            fin = newton & (norm <= TRACK_LAST)
            x[act[fin]] += step[fin]
            ok[act[fin]] = True
            keep = ~fin
            act, jet, step, norm = act[keep], jet[:, keep], step[keep], norm[keep]
            if act.size == 0:
                break
            trial = x[act] + step
            jn = self._jets(prob, act, trial)
            # a step whose energy change is below the rule's rounding (a Newton step a little
            # above TRACK_LAST) is accepted too: refusing it shrank the radius in a loop
            acc = np.isfinite(jn[0]) & ((jn[0] < jet[0] + _ROUNDING * np.abs(jet[0]))
                                        | (norm < 1e-9))
            x[act[acc]] = trial[acc]
            jet[:, acc] = jn[:, acc]
            radius[act] = np.where(acc, np.minimum(np.maximum(radius[act], 2.0 * norm), 1.0),
                                   0.25 * radius[act])
            live = np.isfinite(jet[0]) & (radius[act] > 1e-12)
            act, jet = act[live], jet[:, live]
        out = np.full((k, self.n_rows), np.nan)
        if np.any(ok):
            sub = np.flatnonzero(ok)
            out[sub] = self._lengths_where(idx, std, prob, x, sub)
        return out, x, ok

    @staticmethod
    def _jets(prob, rows, x):
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            jet, _ = bending_jets(prob.q0c[:, rows], prob.q2c[:, rows], prob.cc[:, rows],
                                  prob.ndi[rows, 0], prob.ndf[rows, 0], x[:, 0], x[:, 1],
                                  POLISH_NODES)
        return jet

    def _lengths_where(self, idx, std, prob, phi, sub):
        """:meth:`lengths_standard` for the rows ``sub`` of a batch (no copies when all)."""
        if sub.size == idx.size:
            return self.lengths_standard(idx, std, prob, phi)
        return self.lengths_standard(idx[sub], std.take(sub), prob.subset(sub), phi[sub])

    def lengths_standard(self, idx, std, prob, phi):
        """Model lengths (k, n_rows) from the standard-frame preimage at the angles ``phi`` (the
        same tube-length quadrature as :func:`tube_lengths_many`, without building the curves)."""
        a0, a1, a2, _ = preimage(prob.a0, prob.a2, prob.c, phi[:, :1], phi[:, 1:])
        a0, a1, a2 = a0[:, 0], a1[:, 0], a2[:, 0]
        hj = None
        if self.frac is not None:
            hj = junction_h(sigma_coefficients(a0, a1, a2), self.frac[idx])
        pre = np.stack([a0.T, a1.T, a2.T])                   # (3, 4, k)
        out, _ = tube_length_derivatives(
            pre, np.zeros((0,) + pre.shape), std.n0, self.robot.radius_base,
            self.robot.radius_tip, self.robot.angles, hj,
            None if self.frac is None else self.frac[idx], n_nodes=self.n_nodes)
        return out

    def angles(self, idx, pts, phi, last=TRACK_LAST):
        """Lengths and min-energy angles at ``pts`` tracked from ``phi`` (to a step below
        ``last``); the global search where the tracking fails, and always for other
        selections/energies."""
        if not self.analytic:
            return self.evaluate(idx, pts)
        new, ok, std, prob = self.track(idx, pts, phi, last)
        out = np.full((idx.size, self.n_rows), np.nan)
        if np.any(ok):
            sub = np.flatnonzero(ok)
            out[sub] = self._lengths_where(idx, std, prob, new, sub)
        if not np.all(ok):
            sub = np.flatnonzero(~ok)
            out[sub], new[sub] = self.evaluate(idx[sub], pts[sub])
        return out, new

    def jacobian(self, idx, pts, phi, centre, coarse: bool = False):
        """Total derivative ``dL/dp`` (k, n_rows, 3) at the min-energy angles ``phi`` and the
        angles' derivative ``dphi/dp`` (k, 2, 3).

        Analytic for the min-energy bending model (:mod:`phshape.kinematics.ph_jacobian`),
        else by differences (``centre`` (k, n_rows): the model lengths at ``(pts, phi)``).
        """
        if not self.analytic:
            return self._fd_jacobian(idx, pts, phi, centre)
        std = self.standard(idx, pts)
        jets = energy_jets(std.u0, std.u1, std.dp, phi[:, 0], phi[:, 1], length=std.ell,
                           n_nodes=_COARSE_NODES if coarse else POLISH_NODES)
        dphi, _ = angle_derivative(jets)                      # (k, 2, 3), d/d(dp_std)
        g = jets.preimage_grad                                 # (5, 3, 4, k)
        dirs = g[2:] + np.einsum("aqck,kaj->jqck", g[:2], dphi)  # (3, 3, 4, k)
        hj = None
        if self.frac is not None:
            sig = sigma_coefficients(*(np.moveaxis(jets.preimage[j], 0, -1) for j in range(3)))
            hj = junction_h(sig, self.frac[idx])
        _, dl = tube_length_derivatives(
            jets.preimage, dirs, std.n0, self.robot.radius_base, self.robot.radius_tip,
            self.robot.angles, hj, None if self.frac is None else self.frac[idx],
            n_nodes=_COARSE_NODES if coarse else _JAC_NODES,
            order=_COARSE_NODES if coarse else _JAC_NODES)
        return dl @ std.rot, dphi @ std.rot

    def _fd_jacobian(self, idx, pts, phi, centre):
        """Differences of the energy (H, M) and of the lengths along the total derivative."""
        k = idx.size
        dphi = self._fd_angle_derivative(idx, pts, phi)  # (k, 2, 3)
        h = _EPS_J
        pts_all = np.concatenate([pts + h * v for v in np.eye(3)])
        phi_all = np.concatenate([phi + h * dphi[:, :, j] for j in range(3)])
        rep = np.tile(idx, 3)
        lj = self._lengths(rep, self._curves(rep, pts_all, phi_all)).reshape(3, k, -1)
        return np.moveaxis((lj - centre[None]) / h, 0, -1), dphi

    def _fd_angle_derivative(self, idx, pts, phi):
        """``dphi/dp = -H^-1 M`` (k, 2, 3) by differences of the energy (15 per frame)."""
        k = idx.size
        e, d = _EPS_PHI, _EPS_P
        centre = np.array([[0, 0], [e, 0], [0, e], [2 * e, 0], [0, 2 * e], [e, e]])
        grad_only = centre[:3]
        blocks = [(np.zeros(3), centre)] + [(d * v, grad_only) for v in np.eye(3)]
        pts_all = np.concatenate([np.concatenate([pts + dp] * len(da)) for dp, da in blocks])
        phi_all = np.concatenate([np.concatenate([phi + a for a in da]) for _, da in blocks])
        rep = np.tile(idx, sum(len(da) for _, da in blocks))
        en = self._energy(self._curves(rep, pts_all, phi_all))
        c = en[: 6 * k].reshape(6, k)
        h00 = (c[3] - 2 * c[1] + c[0]) / e**2
        h22 = (c[4] - 2 * c[2] + c[0]) / e**2
        h02 = (c[5] - c[1] - c[2] + c[0]) / e**2
        hess = np.stack([np.stack([h00, h02], -1), np.stack([h02, h22], -1)], -2)  # (k, 2, 2)
        g0 = np.stack([c[1] - c[0], c[2] - c[0]], -1) / e
        m = np.empty((k, 2, 3))
        for j in range(3):
            b = en[6 * k + 3 * k * j: 6 * k + 3 * k * (j + 1)].reshape(3, k)
            m[:, :, j] = (np.stack([b[1] - b[0], b[2] - b[0]], -1) / e - g0) / d
        det = h00 * h22 - h02**2
        pd = np.isfinite(det) & (det > 0) & (h00 > 0) & np.all(np.isfinite(m), axis=(1, 2))
        out = np.zeros((k, 2, 3))
        if np.any(pd):
            out[pd] = -np.linalg.solve(hess[pd], m[pd])
        return out


@dataclass(frozen=True)
class FixedFrames:
    """Per frame: the unit end tangents and base normal (original frame) and, where the
    standard frame's axis ``u0 + u1`` does not (nearly) vanish (``ok``), the rotation to it and
    those vectors in it (the same for every tip: :meth:`LengthModel.standard`)."""

    u0: np.ndarray    # (n, 3)
    u1: np.ndarray    # (n, 3)
    n0: np.ndarray    # (n, 3) base normal, made normal to u0
    ok: np.ndarray    # (n,) the rotation below is the tip's
    rot: np.ndarray   # (n, 3, 3)
    u0s: np.ndarray   # (n, 3)
    u1s: np.ndarray   # (n, 3)
    n0s: np.ndarray   # (n, 3)

    @classmethod
    def of(cls, bt, tangent, n0) -> FixedFrames:
        with np.errstate(invalid="ignore", divide="ignore"):
            u0 = bt / np.linalg.norm(bt, axis=1, keepdims=True)
            u1 = tangent / np.linalg.norm(tangent, axis=1, keepdims=True)
            n0 = n0 - np.einsum("ni,ni->n", n0, u0)[:, None] * u0
            n0 = n0 / np.linalg.norm(n0, axis=1, keepdims=True)
            # standard_rotation switches to the chord below 1e-12 (|ds| + |df|): a wide margin
            ok = (np.all(np.isfinite(u0), axis=1) & np.all(np.isfinite(u1), axis=1)
                  & (np.linalg.norm(u0 + u1, axis=1) > 1e-9))
        rot = standard_rotation(u0, u1, u0, ok)
        return cls(u0, u1, n0, ok, rot, np.einsum("nij,nj->ni", rot, u0),
                   np.einsum("nij,nj->ni", rot, u1), np.einsum("nij,nj->ni", rot, n0))


@dataclass(frozen=True)
class StandardData:
    """Standard-frame data of a batch of quintics (docs/ph_math.md §3)."""

    rot: np.ndarray    # (k, 3, 3) rows map original -> standard coordinates
    u0: np.ndarray     # (k, 3) unit base tangent
    u1: np.ndarray     # (k, 3) unit tip tangent
    dp: np.ndarray     # (k, 3) tip - base
    ell: np.ndarray | None  # (k,) fixed end-derivative magnitude, or None (chord)
    n0: np.ndarray     # (k, 3) unit base x, normal to the base tangent
    scale: np.ndarray  # (k,) end-derivative magnitude

    def take(self, sub) -> StandardData:
        return StandardData(*(None if v is None else v[sub] for v in
                              (self.rot, self.u0, self.u1, self.dp, self.ell, self.n0, self.scale)))


def junction_h(sig, frac, n_iter: int = 12):
    """``h`` with arc length ``frac`` of the total (the quantity of :func:`h_at_arc_fraction`):
    Newton on the exact quintic ``s(h) = sum s_k b5_k(h)`` (docs/ph_math.md §2.2) from ``h = frac``, to
    a step below 1e-15 (``s' = sigma > 0``; steps are kept in [0, 1])."""
    n = sig.shape[0]
    s_k = np.concatenate([np.zeros((n, 1)), np.cumsum(sig, axis=1) / 5.0], axis=1)  # (n, 6)
    target = frac * s_k[:, -1]
    h = np.clip(np.asarray(frac, dtype=float).copy(), 0.0, 1.0)
    binom5, binom4 = np.array([1, 5, 10, 10, 5, 1.0]), np.array([1, 4, 6, 4, 1.0])
    for _ in range(n_iter):
        u = 1.0 - h
        hp = h[:, None] ** np.arange(6)
        up = u[:, None] ** np.arange(6)
        s = np.sum(binom5 * hp * up[:, ::-1] * s_k, axis=1)
        ds = np.sum(binom4 * hp[:, :5] * up[:, 4::-1] * sig, axis=1)
        step = (s - target) / ds
        h = np.clip(h - step, 0.0, 1.0)
        if not np.any(np.abs(step) > 1e-15):
            break
    return h


def modified_newton(jet, radius):
    """Step (k, 2) from energy jets ``[E, E_0, E_2, E_00, E_02, E_22]``: Newton with the
    Hessian's eigenvalues replaced by their absolute values (floored), clipped to ``radius``;
    and whether it is the plain Newton step (convex, inside the radius).

    The 2 x 2 eigen-decomposition in closed form: eigenvalues ``m +- r`` (``m`` the mean of the
    diagonal, ``r = hypot((a - c) / 2, b)``) and the projector ``P`` on the upper eigenvector,
    so ``|H|^-1 = P / |l_hi| + (I - P) / |l_lo|`` (the entries of ``P`` in the form without
    cancellation).
    """
    g0, g2, a, b, c = jet[1], jet[2], jet[3], jet[4], jet[5]
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        good = np.isfinite(a) & np.isfinite(b) & np.isfinite(c) & np.isfinite(g0) & np.isfinite(g2)
        a, b, c = np.where(good, a, 1.0), np.where(good, b, 0.0), np.where(good, c, 1.0)
        g0, g2 = np.where(good, g0, 0.0), np.where(good, g2, 0.0)
        half, mid = 0.5 * (a - c), 0.5 * (a + c)
        r = np.hypot(half, b)
        l_hi, l_lo = mid + r, mid - r
        floor = 1e-8 * np.maximum(np.abs(l_hi), np.abs(l_lo)) + 1e-300
        i_hi, i_lo = 1.0 / np.maximum(np.abs(l_hi), floor), 1.0 / np.maximum(np.abs(l_lo), floor)
        split = r > 0
        rr = np.where(split, r, 1.0)
        small = b * b / (2.0 * rr * (rr + np.abs(half)))  # the projector's smaller diagonal entry
        p00 = np.where(half >= 0, 1.0 - small, small)
        p11 = 1.0 - p00
        p01 = b / (2.0 * rr)
        p00, p11, p01 = np.where(split, p00, 1.0), np.where(split, p11, 0.0), np.where(
            split, p01, 0.0)
        d = i_hi - i_lo
        step = -np.stack([(i_lo + d * p00) * g0 + d * p01 * g2,
                          d * p01 * g0 + (i_lo + d * p11) * g2], axis=1)
        norm = np.hypot(step[:, 0], step[:, 1])
        inside = norm <= radius
        step *= np.where(inside, 1.0, radius / np.maximum(norm, 1e-300))[:, None]
    return step, good & inside & (l_lo > 0)
