"""PH forward kinematics (thesis §4.4): tip positions whose PH-IKM reproduces measured tube lengths.

This module holds the entry points (:func:`ph_fk`, :func:`length_model_error`), the start and the
result; the length model ``L(p)`` and its Jacobian are :mod:`phshape.kinematics.ph_forward_model`,
the per-frame Newton / Gauss-Newton and the trajectory smoother
:mod:`phshape.kinematics.ph_forward_solve`. The tolerances named below live in those two modules.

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
    mean tube length is the centre-line length to first order in ``d kappa``, docs/kinematics_math.md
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
  first-order prediction ``phi + dphi/dp dp`` until a step below ``TRACK_LAST`` (1e-7 rad:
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

from phshape.arrays import as_params, as_points
from phshape.errors import ConvergenceWarning, InputError
from phshape.kinematics.cc import arc_transform, pcc_fk
from phshape.kinematics.length_bias import LengthBias
from phshape.kinematics.ph_forward_model import LengthModel
from phshape.kinematics.ph_forward_solve import (
    DEFAULT_ACCEL_MM_S2,
    DEFAULT_NOISE_MM,
    FrameState,
    sequential_start,
    smooth_trajectory,
    solve_frames,
)
from phshape.kinematics.tubes import as_robot, base_pose_frame

__all__ = ["PHFKResult", "ph_fk", "length_model_error", "DEFAULT_NOISE_MM", "DEFAULT_ACCEL_MM_S2"]

LENGTH_SETS = ("total", "six")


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
# Public entry points
# --------------------------------------------------------------------------------------------


def _cc_guess(lengths, tip_tangent, base, frame) -> np.ndarray:
    """Tip of one constant-curvature arc with the mean tube length and the imposed tangent.

    For tubes 120° apart the mean tube length is the centre-line length (docs/kinematics_math.md eq. 1);
    the tangent gives ``theta = acos(t_z)``, ``phi = atan2(t_y, t_x)`` in the base frame (§2.4).
    """
    t = np.einsum("nji,nj->ni", frame, tip_tangent)  # base-frame components
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    ell = lengths.mean(axis=1)
    theta = np.arccos(np.clip(t[:, 2], -1.0, 1.0))
    phi = np.arctan2(t[:, 1], t[:, 0])
    p, _ = arc_transform(ell, theta / ell, phi)
    return base + np.einsum("nij,nj->ni", frame, p)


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
    model = LengthModel(robot, b, frame[:, :, 2], frame[:, :, 0], tangent, ell, frac, selection,
                        energy, tangent_scale, n_nodes)
    opts = dict(tol=tol, xtol=xtol, max_iter=max_iter, max_step=max_step)
    if trajectory:
        if time is None:
            raise InputError("trajectory PH-FKM needs `time` (s) per row.")
        if tip0 is None and section1 is None:
            st = sequential_start(model, meas, p0, valid, **opts)
        else:  # the arc FKM's (or the caller's) starts are better than the previous frame's
            st = solve_frames(model, meas, p0, valid, **opts)
        accel_mm_s2 = smooth_trajectory(model, meas, st, np.flatnonzero(valid),
                                        np.asarray(time, dtype=float), noise_mm, accel_mm_s2)
    else:
        st = solve_frames(model, meas, p0, valid, **opts)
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
        model = LengthModel(robot, b, frame[:, :, 2], frame[:, :, 0], tangent, None,
                            np.clip(np.where(ok, frac, 0.5), 0.0, 1.0), "min-energy",
                            "bending", "chord", n_nodes)
        f, _ = model.evaluate(idx, tips[idx])
        out[idx] = f - meas[idx]
    return out


def _result(st: FrameState, valid, lengths, trajectory, tol, n) -> PHFKResult:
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
