"""PH forward kinematics (thesis §4.4): tip positions whose PH-IKM reproduces measured tube lengths.

Conventions
-----------
* Millimetres and radians; arrays batch first (lengths ``(n_frames, 3)``, points
  ``(n_frames, 3)``, per-frame scalars ``(n_frames,)``); the base pose defaults to the origin,
  +z, base x = (1, 0, 0) (:func:`phshape.kinematics.tubes.base_pose_frame`).
* The model ``L(p)``: the PH-IKM of :func:`phshape.kinematics.ph.ph_ik` for the tip position
  ``p`` with the tip direction imposed (the thesis's stated limitation), i.e. the quintic PH
  backbone whose free angles ``phi = (phi0, phi2)`` minimise the energy ``E(p, phi)``, and the
  tube lengths on its base-anchored RMF.
* Methods (``lengths``):

  - ``"total"`` (``ph``, the thesis's PH-FKM): ``L1..L3(p) = L_measured``, 3 equations,
    3 unknowns, Newton.
  - ``"six"`` (``ph6``): all six potentiometers, ``L1..L3`` base -> tip and ``l1..l3`` base ->
    junction, by Gauss-Newton least squares; the section-1 lengths end where the backbone's arc
    length is the fraction ``mean(l) / mean(L)`` of its length (for tubes 120 degrees apart the
    mean tube length is the centre-line length to first order in ``d kappa``, KINEMATICS.md
    eq. 1, so the measured lengths give the junction's arc-length fraction). The six residuals
    are reported per frame.

* The Jacobian is the total derivative of the lengths with respect to the tip, the free angles'
  implicit derivative included (issue 16). The min-energy angles satisfy ``g = dE/dphi = 0``,
  so ``dphi/dp = -H^-1 M`` with ``H = d2E/dphi2`` (2 x 2) and ``M = d2E/dphi dp`` (2 x 3), and
  ``dL/dp = dL/dp|phi + dL/dphi dphi/dp``. For the min-energy bending model (the default) all
  of it is analytic (:mod:`phshape.kinematics.ph_jacobian`): ``H`` and ``M`` by forward-mode
  second derivatives of the search's polish rule (``POLISH_NODES`` Gauss-Legendre nodes), the
  lengths' derivative by forward mode through the tube-length quadrature (one 16-node panel:
  it agrees with the 32-node rule's derivative to 5e-14 relative on the benchmark trajectory,
  at half the cost), so Newton converges quadratically (measured on the benchmark trajectory
  from the arc start: median residual 0.44, 1.7e-4, 3.5e-10 mm; 3.4 iterations per frame on
  average). Newton on ``L1..L3`` takes a fresh Jacobian every iteration until the residual is
  below ``_REUSE`` (1e-6 mm; keeping it from 1e-2 mm on, as before, made the convergence linear
  at a rate ~3e-3 and cost one more trial tip per frame than it saved); least squares
  (``"six"``) takes a fresh one every iteration. Only the angle rows of the energy's Hessian
  (``H`` and ``M``) are formed. Newton on ``L1..L3`` (a square system: its root does not
  depend on the Jacobian) uses ``_COARSE_NODES`` (8) nodes for both rules while the residual
  is above ``_COARSE_RESIDUAL`` (0.05 mm): that Jacobian is 1.3e-5 relative off the fine one
  on the benchmark trajectory, which adds ~1.3e-5 r to a next residual of ~1e-3 r^2, it costs
  a third less, and the iteration counts are unchanged; ``cond_sv_min`` always comes from a
  fine one. Least squares (``"six"``) always takes the fine one (its optimum ``J^T f = 0``
  depends on it). Other
  selections/energies keep the finite-difference version (energy differences for ``H`` and
  ``M``, one forward difference of the lengths per column). Frames where ``H`` is not positive
  definite use the frozen-angle derivative.
* Angles along the iteration. Start: the local minimum reached from the CC angles (the global
  search's first seed) by a trust-region modified Newton iteration. Trial tips: the angles are
  *tracked* -- Newton on ``dE/dphi = 0`` (exact ``H``, the search's polish rule) from the
  first-order prediction ``phi + dphi/dp dp`` until a step below ``_TRACK_LAST`` (1e-7 rad:
  the error is then ~1e-14 rad) -- instead of a global search per trial. Newton on ``L1..L3``
  stops the tracking at a step below ``_TRACK_FAR`` (1e-4 rad: error ~1e-8 rad, lengths off by
  ~1e-7 mm) while the residual is above ``_COARSE_RESIDUAL``, where such an error does not
  change the step (one tracking iteration fewer per such trial). A frame that meets the stopping rule on tracked angles is then
  checked with the global search at its tip: where that finds another minimum (or the residual
  is off the tolerance), it goes on from the global angles (up to ``_ROUNDS`` rounds). The
  reported tips, residuals and angles are the global-search model's, as before; the trajectory
  smoother tracks its intermediate steps and takes its last one with the global search.
* Length-bias calibration (``length_bias``, :mod:`phshape.kinematics.length_bias`): the solve
  uses the measured lengths plus the model's expected bias at the true tip, fitted on another
  take.
* Conditioning: ``cond_sv_min``, the smallest singular value of the length Jacobian (mm of
  length per mm of tip), is reported per frame. A measurement error ``e`` can move the tip by up
  to ``|e| / cond_sv_min``. With the tip direction imposed, a lateral tip displacement barely
  changes ``L1..L3`` (the total turning is fixed by the two end tangents), so ``ph`` has
  ``cond_sv_min`` ~ 0.04 on CBHA poses; the section-1 lengths see the split of the bend between
  the sections (``ph6``: ~ 0.17).
* Trajectory option (``trajectory=True``): the frames are one time series (rows in time order,
  ``time`` in seconds) and the tips minimise, over all frames at once,
  ``sum_f |r_f(p_f)|^2 / noise_mm^2 + sum_f |a_f|^2 / accel_mm_s2^2`` -- a
  white-noise-acceleration prior: ``a_f`` is the finite-difference tip acceleration at frame
  ``f`` (non-uniform steps allowed; :mod:`phshape.kinematics.trajectory_prior`). The
  potentiometer noise ``noise_mm`` is stated (default 0.2 mm, the CBHA's); the tip acceleration
  scale ``accel_mm_s2`` is, by default (``None``), chosen per take by the evidence rule of
  :mod:`~phshape.kinematics.trajectory_prior` (type-II maximum likelihood on the problem
  linearised at the per-frame solutions; reported as ``PHFKResult.accel_mm_s2``): a fixed scale
  suits one speed of motion only (2000 mm/s^2 smooths a fast take flat). It starts from
  the per-frame solutions (from the arc FKM's tips when ``l1..l3`` are given, else warm-started
  along the take: each block of 64 frames from the previous block's last tip) and takes up to
  three Gauss-Newton steps of the joint (banded, sparse) problem. The rows must be one
  continuous time series (not a set of postures such as the workspace take).
"""

from __future__ import annotations

import dataclasses
import warnings
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import spsolve

from phshape.arrays import as_params, as_points
from phshape.curves import get_family
from phshape.curves.quintic_closed_forms import preimage, sigma_coefficients, standard_rotation
from phshape.curves.quintic_energy import (
    POLISH_NODES,
    EnergyProblem,
    bending_jets,
)
from phshape.errors import ConvergenceWarning, InputError
from phshape.kinematics.cc import arc_transform, pcc_fk
from phshape.kinematics.length_bias import LengthBias
from phshape.kinematics.ph import h_at_arc_fraction, ph_ik
from phshape.kinematics.ph_jacobian import angle_derivative, energy_jets, tube_length_derivatives
from phshape.kinematics.trajectory_prior import acceleration_operator, choose_accel
from phshape.kinematics.tubes import as_robot, base_pose_frame, tube_lengths_many

__all__ = ["PHFKResult", "ph_fk", "length_model_error", "DEFAULT_NOISE_MM", "DEFAULT_ACCEL_MM_S2"]

LENGTH_SETS = ("total", "six")
#: Potentiometer noise (mm, one standard deviation) of the CBHA's string potentiometers.
DEFAULT_NOISE_MM = 0.2
#: A fixed tip acceleration scale of the trajectory prior (mm/s^2, about 0.2 g): the scale before
#: the evidence rule chose it per take (pass it as ``accel_mm_s2`` to reproduce such results).
DEFAULT_ACCEL_MM_S2 = 2000.0

_EPS_PHI = 1e-3   # rad, energy differences in the free angles
_EPS_P = 1e-2     # mm, energy differences in the tip
_EPS_J = 1e-4     # mm, forward difference of the lengths along the total derivative
_ENERGY_NODES = 16  # Gauss-Legendre nodes of the energy differences
_NEAR = 1.0       # mm: an evaluated Jacobian this close to the solution gives cond_sv_min
_TRACK_ITERS = 8  # Newton iterations of the angle tracking
_TRACK_LAST = 1e-7   # rad: the last tracking step (module docstring)
_TRACK_FAR = 1e-4    # rad: ... for Newton on L1..L3 far from its root (module docstring)
_JAC_NODES = 16   # one Gauss-Legendre panel for the lengths' derivative (module docstring)
_COARSE_NODES = 8  # nodes of the Jacobian far from the root (module docstring)
_COARSE_RESIDUAL = 0.05  # mm: ... i.e. above this residual
_DESCEND_ITERS = 30  # iterations of the descent from the CC angles
_TRACK_RADIUS = 0.3  # rad: tracking that moves the angles farther falls back to the search
_SAME_ANGLES = 1e-8  # rad: tracked and searched angles agree (both polished to POLISH_TOL)
_ROUNDS = 3       # solve / check against the global angle search rounds
_ROUNDING = 1e-15  # relative rounding of the energy rule (sum of POLISH_NODES terms)
_REUSE = 1e-6     # mm: below this residual Newton (3 lengths) keeps its last Jacobian


@dataclass(frozen=True)
class PHFKResult:
    """Per-frame result of :func:`ph_fk`.

    Attributes
    ----------
    tip : ndarray, shape (n_frames, 3)
        Tip position (mm); NaN for invalid frames.
    residual : ndarray, shape (n_frames,)
        ``max_i |L_i(PH-IKM(tip)) - L_i|`` over the lengths used (mm).
    residuals : ndarray, shape (n_frames, 3) or (n_frames, 6)
        Model minus measured length per tube (``L1..L3`` then ``l1..l3``), mm.
    cond_sv_min : ndarray, shape (n_frames,)
        Smallest singular value of the length Jacobian at the solution (mm/mm).
    iterations : ndarray of int, shape (n_frames,)
    converged : ndarray of bool, shape (n_frames,)
    status : ndarray of str, shape (n_frames,)
        ``"ok"``, ``"not-converged"`` or ``"invalid-input"``.
    bias_applied : ndarray of bool, shape (n_frames,), or None
        With a length-bias calibration: where it was applied (inside its range).
    accel_mm_s2 : float or None
        Trajectory option: the tip acceleration scale of the prior (mm/s^2), given or chosen.
    """

    tip: np.ndarray
    residual: np.ndarray
    residuals: np.ndarray
    cond_sv_min: np.ndarray
    iterations: np.ndarray
    converged: np.ndarray
    status: np.ndarray
    bias_applied: np.ndarray | None = None
    accel_mm_s2: float | None = None

    @property
    def success(self) -> np.ndarray:
        """Alias of ``converged``."""
        return self.converged


# --------------------------------------------------------------------------------------------
# The length model and its Jacobian
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Model:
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
    fixed: _FixedFrames = dataclasses.field(init=False, repr=False, compare=False)

    def __post_init__(self):
        object.__setattr__(self, "fixed", _FixedFrames.of(self.bt, self.tangent, self.n0))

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

    def standard(self, idx, pts) -> _Standard:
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
        return _Standard(rot, u0s, u1s, np.einsum("nij,nj->ni", rot, chord),
                         None if self.ell is None else self.ell[idx], n0s, scale)

    def problem(self, idx, pts):
        """Standard-frame data and the unbounded bending :class:`EnergyProblem` of the quintics
        to ``pts`` (the problem ``ph_ik``'s angle search solves)."""
        std = self.standard(idx, pts)
        s = std.scale[:, None]
        return std, EnergyProblem(std.u0 * s, std.u1 * s, std.dp, "bending",
                                  np.full(idx.size, -np.inf), np.full(idx.size, np.inf))

    def track(self, idx, pts, phi, last=_TRACK_LAST):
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
            # quadratic convergence: after a step below _TRACK_LAST the error is ~1e-14 rad,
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
            step, newton = _modified_newton(jet, radius[act])
            norm = np.linalg.norm(step, axis=1)
            fin = newton & (norm <= _TRACK_LAST)
            x[act[fin]] += step[fin]
            ok[act[fin]] = True
            keep = ~fin
            act, jet, step, norm = act[keep], jet[:, keep], step[keep], norm[keep]
            if act.size == 0:
                break
            trial = x[act] + step
            jn = self._jets(prob, act, trial)
            # a step whose energy change is below the rule's rounding (a Newton step a little
            # above _TRACK_LAST) is accepted too: refusing it shrank the radius in a loop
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
            hj = _junction_h(sigma_coefficients(a0, a1, a2), self.frac[idx])
        pre = np.stack([a0.T, a1.T, a2.T])                   # (3, 4, k)
        out, _ = tube_length_derivatives(
            pre, np.zeros((0,) + pre.shape), std.n0, self.robot.radius_base,
            self.robot.radius_tip, self.robot.angles, hj,
            None if self.frac is None else self.frac[idx], n_nodes=self.n_nodes)
        return out

    def angles(self, idx, pts, phi, last=_TRACK_LAST):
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
            hj = _junction_h(sig, self.frac[idx])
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
class _FixedFrames:
    """Per frame: the unit end tangents and base normal (original frame) and, where the
    standard frame's axis ``u0 + u1`` does not (nearly) vanish (``ok``), the rotation to it and
    those vectors in it (the same for every tip: :meth:`_Model.standard`)."""

    u0: np.ndarray    # (n, 3)
    u1: np.ndarray    # (n, 3)
    n0: np.ndarray    # (n, 3) base normal, made normal to u0
    ok: np.ndarray    # (n,) the rotation below is the tip's
    rot: np.ndarray   # (n, 3, 3)
    u0s: np.ndarray   # (n, 3)
    u1s: np.ndarray   # (n, 3)
    n0s: np.ndarray   # (n, 3)

    @classmethod
    def of(cls, bt, tangent, n0) -> _FixedFrames:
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
class _Standard:
    """Standard-frame data of a batch of quintics (docs/ph_math.md §3)."""

    rot: np.ndarray    # (k, 3, 3) rows map original -> standard coordinates
    u0: np.ndarray     # (k, 3) unit base tangent
    u1: np.ndarray     # (k, 3) unit tip tangent
    dp: np.ndarray     # (k, 3) tip - base
    ell: np.ndarray | None  # (k,) fixed end-derivative magnitude, or None (chord)
    n0: np.ndarray     # (k, 3) unit base x, normal to the base tangent
    scale: np.ndarray  # (k,) end-derivative magnitude

    def take(self, sub) -> _Standard:
        return _Standard(*(None if v is None else v[sub] for v in
                           (self.rot, self.u0, self.u1, self.dp, self.ell, self.n0, self.scale)))


def _junction_h(sig, frac, n_iter: int = 12):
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


def _cc_guess(lengths, tip_tangent, base, frame) -> np.ndarray:
    """Tip of one constant-curvature arc with the mean tube length and the imposed tangent.

    For tubes 120° apart the mean tube length is the centre-line length (KINEMATICS.md eq. 1);
    the tangent gives ``theta = acos(t_z)``, ``phi = atan2(t_y, t_x)`` in the base frame (§2.4).
    """
    t = np.einsum("nji,nj->ni", frame, tip_tangent)  # base-frame components
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    ell = lengths.mean(axis=1)
    theta = np.arccos(np.clip(t[:, 2], -1.0, 1.0))
    phi = np.arctan2(t[:, 1], t[:, 0])
    p, _ = arc_transform(ell, theta / ell, phi)
    return base + np.einsum("nij,nj->ni", frame, p)


# --------------------------------------------------------------------------------------------
# Per-frame Newton / Gauss-Newton
# --------------------------------------------------------------------------------------------


@dataclass
class _State:
    """Mutable per-frame iterate of :func:`_solve_frames`."""

    p: np.ndarray       # (n, 3)
    f: np.ndarray       # (n, m) model - measured
    phi: np.ndarray     # (n, 2)
    cost: np.ndarray    # (n,) 0.5 |f|^2
    jac: np.ndarray     # (n, m, 3), Jacobian at p_eval
    jac_eval: np.ndarray  # (n, m, 3), the same (kept for the trajectory smoother)
    p_eval: np.ndarray  # (n, 3), where it was evaluated
    iters: np.ndarray
    done: np.ndarray    # converged (tolerance or noise floor)
    searched: np.ndarray  # the angles at p come from the global search (not tracked)
    dphi: np.ndarray    # (n, 2, 3), the angles' derivative at p_eval


def _modified_newton(jet, radius):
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


def _gn_step(jac, f):
    """Gauss-Newton / Newton step ``-J^+ f`` per frame (least squares for 6 rows)."""
    with np.errstate(invalid="ignore"):
        jt = np.transpose(jac, (0, 2, 1))
        a = jt @ jac
        b = (jt @ f[..., None])[..., 0]
        try:
            dp = -np.linalg.solve(a, b[..., None])[..., 0]
        except np.linalg.LinAlgError:
            dp = -np.einsum("kij,kj->ki", np.linalg.pinv(jac), f)
    return np.where(np.isfinite(dp), dp, 0.0)


def _line_search(model, meas, st, idx, dp, dphi, max_step):
    """Full step, else the first of 5 halvings (tried in turn) that lowers the cost; updates
    ``st`` in place.

    The angles at a trial tip are tracked from the first-order prediction ``phi + dphi dp``.
    """
    norm = np.linalg.norm(dp, axis=1)
    dp = dp * np.minimum(1.0, max_step / np.maximum(norm, 1e-300))[:, None]
    moved = np.zeros(idx.size, dtype=bool)
    # Newton on L1..L3 far from its root: angles to ~1e-8 rad (lengths to ~1e-7 mm) do
    far_off = (np.max(np.abs(st.f[idx]), axis=1) > _COARSE_RESIDUAL) & (meas.shape[1] == 3)
    last = np.where(far_off, _TRACK_FAR, _TRACK_LAST)
    for scale in 0.5 ** np.arange(6):
        rows = np.flatnonzero(~moved)
        if rows.size == 0:
            break
        ids = idx[rows]
        step = scale * dp[rows]
        trial = st.p[ids] + step
        ft, phit = model.angles(ids, trial, st.phi[ids] + np.einsum("kaj,kj->ka", dphi[rows], step),
                                last[rows])
        ft = ft - meas[ids]
        cost = 0.5 * np.sum(ft**2, axis=1)
        ok = np.isfinite(cost) & (cost < st.cost[ids])
        upd = ids[ok]
        st.p[upd], st.f[upd], st.phi[upd], st.cost[upd] = trial[ok], ft[ok], phit[ok], cost[ok]
        st.searched[upd] = not model.analytic
        moved[rows[ok]] = True
    return moved, norm


def _torus_dist(a, b):
    d = np.mod(a - b + np.pi, 2.0 * np.pi) - np.pi
    return np.hypot(d[:, 0], d[:, 1])


def _verify(model, meas, st, ids):
    """Replace tracked angles by the global search's at the current tips; True where they agree
    (the tracked minimum is the global one)."""
    f, phi = model.evaluate(ids, st.p[ids])
    same = _torus_dist(phi, st.phi[ids]) <= _SAME_ANGLES
    st.f[ids], st.phi[ids] = f - meas[ids], phi
    st.cost[ids] = 0.5 * np.sum(st.f[ids] ** 2, axis=1)
    st.cost[ids] = np.where(np.isfinite(st.cost[ids]), st.cost[ids], np.inf)
    st.searched[ids] = True
    return same


def _solve_frames(model, meas, p0, valid, *, tol, xtol, max_iter, max_step):
    """Newton (3 lengths) or Gauss-Newton (6) from ``p0`` for all valid frames at once.

    Each iteration evaluates the analytic Jacobian (the angles' implicit derivative included)
    and tracks the min-energy angles along the step; a frame that meets the stopping rule on
    tracked angles is checked against the global angle search at its tip, and continues from the
    global angles where they differ (another basin became the minimum).
    """
    n, m = meas.shape
    st = _State(p=p0.copy(), f=np.full((n, m), np.nan), phi=np.full((n, 2), np.nan),
                cost=np.full(n, np.inf), jac=np.full((n, m, 3), np.nan),
                jac_eval=np.full((n, m, 3), np.nan), p_eval=np.full((n, 3), np.nan),
                iters=np.zeros(n, dtype=int), done=np.zeros(n, dtype=bool),
                searched=np.zeros(n, dtype=bool), dphi=np.zeros((n, 2, 3)))
    vi = np.flatnonzero(valid)
    if vi.size and model.analytic:  # the CC basin's minimum; the global search checks the end
        f, phi, ok = model.descend(vi, st.p[vi])
        st.f[vi], st.phi[vi] = f - meas[vi], phi
        st.cost[vi] = np.where(ok, 0.5 * np.sum(st.f[vi] ** 2, axis=1), np.inf)
        vi = vi[~ok]
    if vi.size:
        _verify(model, meas, st, vi)
    active = valid.copy()
    keep = np.zeros(n, dtype=bool)  # the last step with the stored Jacobian lowered the cost
    coarse = np.zeros(n, dtype=bool)  # the stored Jacobian is the first iteration's coarse one
    for _ in range(_ROUNDS):
        for _ in range(max_iter):
            resid = np.max(np.abs(st.f), axis=1)
            stop = st.done | ((resid <= tol) if m == 3 else False)
            active &= np.isfinite(resid) & ~stop
            idx = np.flatnonzero(active)
            if idx.size == 0:
                break
            # Newton on the 3 x 3 system keeps a Jacobian once the residual is below _REUSE
            # (the root does not depend on it); least squares always takes a fresh one
            ev = idx[~((resid[idx] <= _REUSE) & keep[idx])] if m == 3 else idx
            if ev.size:  # far from the root (3 x 3 only) the coarse rules' Jacobian does as well
                far_off = (resid[ev] > _COARSE_RESIDUAL) & (m == 3)
                for rows, crude in ((ev[far_off], True), (ev[~far_off], False)):
                    if rows.size:
                        st.jac[rows], st.dphi[rows] = model.jacobian(
                            rows, st.p[rows], st.phi[rows], st.f[rows] + meas[rows], coarse=crude)
                        coarse[rows] = crude
                st.jac_eval[ev], st.p_eval[ev] = st.jac[ev], st.p[ev]
            fresh = np.isin(idx, ev)
            dp = _gn_step(st.jac[idx], st.f[idx])
            moved, norm = _line_search(model, meas, st, idx, dp, st.dphi[idx], max_step)
            st.iters[idx] += 1
            keep[idx] = moved
            # the tip is pinned to ~xtol, or no step lowers the residual with the exact
            # Jacobian: at the noise floor of the angle search (or the least-squares optimum)
            st.done[idx[(norm <= xtol) | (~moved & fresh)]] = True
        # the final tips' angles from the global search; frames where it finds another minimum
        # (or the residual moved off the tolerance) go on from there
        check = np.flatnonzero(valid & ~st.searched & np.all(np.isfinite(st.f), axis=1))
        if check.size == 0:
            break
        same = _verify(model, meas, st, check)
        resid = np.max(np.abs(st.f[check]), axis=1)
        again = ~same | ((resid > tol) & ~st.done[check] if m == 3 else False)
        st.done[check[~same]] = False
        active[check[again]] = True
        if not np.any(again):
            break
    # conditioning from a Jacobian within _NEAR mm of the final tip (the Jacobian varies on
    # the scale of the arm: relative change ~1e-3 per mm)
    far = np.linalg.norm(st.p_eval - st.p, axis=1)
    need = np.flatnonzero(valid & (~(far <= _NEAR) | coarse)
                          & np.all(np.isfinite(st.f), axis=1))
    if need.size:
        st.jac_eval[need], st.dphi[need] = model.jacobian(need, st.p[need], st.phi[need],
                                                          st.f[need] + meas[need])
        st.jac[need] = st.jac_eval[need]
        st.p_eval[need] = st.p[need]
    return st


# --------------------------------------------------------------------------------------------
# Trajectory smoothing
# --------------------------------------------------------------------------------------------


def _smooth(model, meas, st, rows, time, noise_mm, accel_mm_s2, n_outer=3) -> float | None:
    """Gauss-Newton on the joint trajectory problem for the frames ``rows`` (in time order);
    ``accel_mm_s2`` None: chosen by the evidence rule. Returns the scale used."""
    if rows.size < 3:
        return None
    t = as_params(time, "time")[rows]
    if not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
        raise InputError("trajectory PH-FKM needs strictly increasing finite `time` (s).")
    if accel_mm_s2 is None:
        ok = (np.all(np.isfinite(st.jac[rows]), axis=(1, 2))
              & np.all(np.isfinite(st.f[rows]), axis=1) & np.all(np.isfinite(st.p[rows]), axis=1))
        accel_mm_s2 = (choose_accel(st.jac[rows][ok], st.f[rows][ok], st.p[rows][ok], t[ok],
                                    noise_mm).accel_mm_s2
                       if np.count_nonzero(ok) >= 3 else DEFAULT_ACCEL_MM_S2)
    acc = acceleration_operator(t)
    # whiten: lengths by the noise, accelerations by the prior scale
    w_acc = 1.0 / accel_mm_s2
    for it in range(n_outer):
        jac = st.jac[rows]
        jtj = np.einsum("kmi,kmj->kij", jac, jac) / noise_mm**2
        jtf = np.einsum("kmi,km->ki", jac, st.f[rows]) / noise_mm**2
        blocks = sp.block_diag(list(jtj), format="csr")
        a = (blocks + w_acc**2 * (acc.T @ acc)).tocsc()
        p = st.p[rows].ravel()
        b = -(jtf.ravel() + w_acc**2 * (acc.T @ (acc @ p)))
        dp = spsolve(a, b).reshape(-1, 3)
        if not np.all(np.isfinite(dp)):
            break
        new = st.p[rows] + dp
        last = it == n_outer - 1 or np.max(np.abs(dp)) < 1e-6
        if last:  # the result's angles come from the global search
            f, phi = model.evaluate(rows, new)
        else:     # tracked along the step from the first-order prediction
            f, phi = model.angles(rows, new, st.phi[rows] + np.einsum("kaj,kj->ka",
                                                                     st.dphi[rows], dp))
        st.p[rows], st.f[rows], st.phi[rows] = new, f - meas[rows], phi
        st.cost[rows] = 0.5 * np.sum(st.f[rows] ** 2, axis=1)
        st.jac[rows], st.dphi[rows] = model.jacobian(rows, new, phi, f)
        st.jac_eval[rows], st.p_eval[rows] = st.jac[rows], new
        if last:
            break
    return float(accel_mm_s2)


def _sequential_start(model, meas, p0, valid, *, tol, xtol, max_iter, max_step):
    """Per-frame solutions along the time series, warm-started: each block of 64 frames starts
    from the last solved tip of the previous block (the first block from ``p0``)."""
    st = None
    chunk = 64
    vi = np.flatnonzero(valid)
    p = p0.copy()
    # solve the first frame, then blocks of frames started from the last solved tip
    out_p = p.copy()
    for lo in range(0, vi.size, chunk):
        rows = vi[lo: lo + chunk]
        if lo:
            p[rows] = out_p[vi[lo - 1]]
        mask = np.zeros_like(valid)
        mask[rows] = True
        s = _solve_frames(model, meas, p, mask, tol=tol, xtol=xtol, max_iter=max_iter,
                          max_step=max_step)
        out_p[rows] = s.p[rows]
        if st is None:
            st = s
        else:
            for name in ("p", "f", "phi", "cost", "jac", "jac_eval", "p_eval", "iters", "done",
                         "searched", "dphi"):
                getattr(st, name)[rows] = getattr(s, name)[rows]
    return st


# --------------------------------------------------------------------------------------------
# Public entry point
# --------------------------------------------------------------------------------------------


def _prepare(lengths_total, section1, tip_tangent, tip0, base, base_tangent, normal0, lengths,
             robot):
    """Validated arrays, the per-frame measured lengths (n, 3 or 6) and the valid mask."""
    total = as_points(lengths_total, "lengths_total", allow_nan=True)
    n = total.shape[0]
    tangent = as_points(tip_tangent, "tip_tangent", n_frames=n, allow_nan=True)
    b, frame = base_pose_frame(n, base, base_tangent, normal0)
    meas = total
    if lengths == "six":
        if section1 is None:
            raise InputError("the six-length PH-FKM (`ph6`) needs the section-1 lengths l1..l3.")
        meas = np.concatenate([total, as_points(section1, "section1", n_frames=n,
                                                allow_nan=True)], axis=1)
    valid = np.all(np.isfinite(meas), axis=1) & np.all(np.isfinite(tangent), axis=1)
    valid &= np.linalg.norm(np.where(valid[:, None], tangent, 1.0), axis=1) > 1e-12
    if tip0 is None:
        p0 = np.full((n, 3), np.nan)
        if np.any(valid):
            p0[valid] = _cc_guess(total[valid], tangent[valid], b[valid], frame[valid])
        if section1 is not None:
            # the arc FKM of the six lengths: ~2 mm from the PH solution on CBHA takes, where
            # the single arc can be ~100 mm off laterally (the three L barely see that)
            s1 = as_points(section1, "section1", n_frames=n, allow_nan=True)
            arc = valid & np.all(np.isfinite(s1), axis=1)
            if np.any(arc):
                q = np.concatenate([s1[arc], total[arc] - s1[arc]], axis=1)
                local, _, _ = pcc_fk(q, robot)
                p0[arc] = b[arc] + np.einsum("nij,nj->ni", frame[arc], local)
    else:
        p0 = as_points(tip0, "tip0", n_frames=n, allow_nan=True).copy()
        valid &= np.all(np.isfinite(p0), axis=1)
    return meas, tangent, b, frame, p0, valid


def ph_fk(
    lengths_total,
    tip_tangent,
    robot,
    tip0=None,
    *,
    section1=None,
    lengths: str = "total",
    junction_fraction=None,
    trajectory: bool = False,
    time=None,
    noise_mm: float = DEFAULT_NOISE_MM,
    accel_mm_s2: float | None = None,
    base=None,
    base_tangent=None,
    normal0=None,
    selection: str = "min-energy",
    energy: str = "bending",
    tangent_scale: str = "chord",
    length=None,
    length_bias: LengthBias | None = None,
    tol: float = 1e-9,
    xtol: float = 1e-7,
    max_iter: int = 20,
    max_step: float = 150.0,
    n_nodes: int = 32,
) -> PHFKResult:
    """PH-FKM: tip positions whose PH-IKM reproduces the measured lengths (module docstring).

    Parameters
    ----------
    lengths_total : array_like, shape (n_frames, 3)
        Measured total tube lengths ``L1..L3`` (base -> tip, mm). Non-finite rows: invalid.
    tip_tangent : array_like, shape (n_frames, 3)
        Imposed tip direction (from the take).
    robot : RobotGeometry or config mapping / RobotConfig
    tip0 : array_like, shape (n_frames, 3), optional
        Initial tip guess; default the arc FKM's tip of the six lengths when ``section1`` is
        given (also for ``lengths="total"``, where they only start the iteration), else one
        constant-curvature arc with the mean tube length and the imposed tangent.
    section1 : array_like, shape (n_frames, 3), optional
        Measured ``l1..l3`` (base -> junction, mm); required by ``lengths="six"``.
    lengths : {"total", "six"}
        ``"total"``: the thesis's 3 x 3 solve on ``L1..L3``; ``"six"``: least squares on all six.
    junction_fraction : float or array_like, shape (n_frames,), optional
        Arc-length fraction of the junction for ``"six"``; default ``mean(l) / mean(L)`` of the
        measured lengths (module docstring).
    trajectory : bool
        Treat the rows as one time series (``time`` required) with the smoothness prior of the
        module docstring.
    time : array_like, shape (n_frames,), optional
        Seconds, strictly increasing over the valid rows (``trajectory=True``).
    noise_mm : float
        Potentiometer noise (mm) of the trajectory prior.
    accel_mm_s2 : float, optional
        Tip acceleration scale (mm/s^2) of the trajectory prior; default (None) chosen per take
        by the evidence rule (module docstring), reported as ``accel_mm_s2`` of the result.
    base, base_tangent, normal0 : array_like, shape (n_frames, 3), optional
        Base pose; default origin, +z, base x = (1, 0, 0).
    selection, energy, tangent_scale : str
        As in :func:`phshape.kinematics.ph.ph_ik`.
    length : array_like, shape (n_frames,), optional
        End-derivative magnitude for ``tangent_scale="length"`` (mm); default the mean of the
        three measured total lengths.
    length_bias : LengthBias, optional
        A length-bias calibration (:mod:`phshape.kinematics.length_bias`, fitted on another
        take): the solve uses ``L + e_hat`` (and ``l + e_hat``), ``e_hat`` predicted from the
        measured lengths and the tip direction; needs ``section1``. The junction fraction and
        the residuals refer to the raw and the corrected lengths respectively.
    tol, xtol : float
        Converged when ``max_i |F_i| <= tol`` (mm; ``"total"``), or when the step is below
        ``xtol`` mm or no step lowers the residual (the noise floor of the angle search, or the
        least-squares optimum for ``"six"``); for ``"total"`` the residual must then be below
        ``1000 tol``.
    max_iter, max_step, n_nodes : int, float, int
        Iterations, step cap (mm), quadrature nodes of the tube lengths.

    Returns
    -------
    PHFKResult
    """
    if lengths not in LENGTH_SETS:
        raise InputError(f"`lengths` must be one of {', '.join(LENGTH_SETS)}, got {lengths!r}.")
    robot = as_robot(robot)
    meas, tangent, b, frame, p0, valid = _prepare(lengths_total, section1, tip_tangent, tip0,
                                                  base, base_tangent, normal0, lengths, robot)
    n = meas.shape[0]
    ell = None
    if tangent_scale == "length":
        ell = np.nanmean(meas[:, :3], axis=1) if length is None else as_params(
            length, "length", n_frames=n)
    frac = None
    if lengths == "six":
        if junction_fraction is not None:
            frac = as_params(junction_fraction, "junction_fraction", n_frames=n)
        else:
            with np.errstate(invalid="ignore", divide="ignore"):
                frac = np.mean(meas[:, 3:], axis=1) / np.mean(meas[:, :3], axis=1)
        frac = np.where(valid & np.isfinite(frac), np.clip(frac, 0.0, 1.0),
                        robot.junction_fraction)
    applied = None
    if length_bias is not None:
        meas, applied = _corrected(meas, section1, tangent, frame, valid, length_bias)
    model = _Model(robot, b, frame[:, :, 2], frame[:, :, 0], tangent, ell, frac, selection,
                   energy, tangent_scale, n_nodes)
    opts = dict(tol=tol, xtol=xtol, max_iter=max_iter, max_step=max_step)
    if trajectory:
        if time is None:
            raise InputError("trajectory PH-FKM needs `time` (s) per row.")
        if tip0 is None and section1 is None:
            st = _sequential_start(model, meas, p0, valid, **opts)
        else:  # the arc FKM's (or the caller's) starts are better than the previous frame's
            st = _solve_frames(model, meas, p0, valid, **opts)
        accel_mm_s2 = _smooth(model, meas, st, np.flatnonzero(valid),
                              np.asarray(time, dtype=float), noise_mm, accel_mm_s2)
    else:
        st = _solve_frames(model, meas, p0, valid, **opts)
    return dataclasses.replace(_result(st, valid, lengths, trajectory, tol, n),
                               bias_applied=applied,
                               accel_mm_s2=accel_mm_s2 if trajectory else None)


def _corrected(meas, section1, tangent, frame, valid, bias):
    """``meas`` plus the predicted model bias (module :mod:`phshape.kinematics.length_bias`)
    and where it was applied (inside the calibration range)."""
    if section1 is None:
        raise InputError("a length-bias calibration needs the section-1 lengths l1..l3.")
    total = meas[:, :3]
    sec1 = as_points(section1, "section1", n_frames=meas.shape[0], allow_nan=True)
    out = meas.copy()
    applied = np.zeros(meas.shape[0], dtype=bool)
    ok = valid & np.all(np.isfinite(sec1), axis=1)
    if np.any(ok):
        t_base = np.einsum("nji,nj->ni", frame[ok], tangent[ok])
        e_hat, inside = bias.predict(total[ok], sec1[ok], t_base)
        out[ok] += e_hat[:, : meas.shape[1]]
        applied[ok] = inside
    return out, applied


def length_model_error(tip, tip_tangent, lengths_total, section1, robot, *, base=None,
                       base_tangent=None, normal0=None, n_nodes: int = 32) -> np.ndarray:
    """``e`` (n, 6): the six-length PH-IKM model at the (tracked) tip minus the measured
    ``L1..L3, l1..l3`` (mm), the junction at the measured fraction ``mean(l) / mean(L)`` as
    ``ph6`` places it; the data of :func:`phshape.kinematics.length_bias.fit_length_bias`."""
    robot = as_robot(robot)
    total = as_points(lengths_total, "lengths_total", allow_nan=True)
    n = total.shape[0]
    sec1 = as_points(section1, "section1", n_frames=n, allow_nan=True)
    tips = as_points(tip, "tip", n_frames=n, allow_nan=True)
    tangent = as_points(tip_tangent, "tip_tangent", n_frames=n, allow_nan=True)
    b, frame = base_pose_frame(n, base, base_tangent, normal0)
    with np.errstate(invalid="ignore", divide="ignore"):
        frac = np.mean(sec1, axis=1) / np.mean(total, axis=1)
    meas = np.concatenate([total, sec1], axis=1)
    ok = (np.all(np.isfinite(meas), axis=1) & np.all(np.isfinite(tips), axis=1)
          & np.all(np.isfinite(tangent), axis=1) & np.isfinite(frac))
    out = np.full((n, 6), np.nan)
    idx = np.flatnonzero(ok)
    if idx.size:
        model = _Model(robot, b, frame[:, :, 2], frame[:, :, 0], tangent, None,
                       np.clip(np.where(ok, frac, 0.5), 0.0, 1.0), "min-energy", "bending",
                       "chord", n_nodes)
        f, _ = model.evaluate(idx, tips[idx])
        out[idx] = f - meas[idx]
    return out


def _result(st: _State, valid, lengths, trajectory, tol, n) -> PHFKResult:
    resid = np.max(np.abs(st.f), axis=1)
    finite = valid & np.isfinite(resid)
    if lengths == "total" and not trajectory:
        converged = finite & ((resid <= tol) | (st.done & (resid <= 1e3 * tol)))
    else:
        converged = finite  # least squares: the optimum, whatever its residual (reported)
    sv = np.full(n, np.nan)
    good = valid & np.all(np.isfinite(st.jac_eval), axis=(1, 2))
    if np.any(good):
        sv[good] = np.linalg.svd(st.jac_eval[good], compute_uv=False)[:, -1]
    status = np.where(~valid, "invalid-input", np.where(converged, "ok", "not-converged"))
    n_bad = int(np.count_nonzero(valid & ~converged))
    if n_bad:
        warnings.warn(f"ph_fk: {n_bad} of {n} frames did not converge (status 'not-converged').",
                      ConvergenceWarning, stacklevel=3)
    return PHFKResult(
        tip=np.where(valid[:, None], st.p, np.nan),
        residual=np.where(valid, resid, np.nan),
        residuals=np.where(valid[:, None], st.f, np.nan),
        cond_sv_min=sv,
        iterations=st.iters,
        converged=converged,
        status=status.astype(str),
    )
