"""Rod-statics kinematics: the simulator's Kirchhoff rod inverted for the six tube inputs.

This is phshape's mechanics comparator for thesis Tables 4.1-4.3. The thesis compares with a
finite-element model of the CBHA (Bieze 2018, "FEM" rows); no FEM model of the CBHA is available,
so phshape uses **its own rod-statics model**, the one ``phshape simulate`` uses
(:mod:`phshape.kinematics.rod_statics`, :mod:`phshape.kinematics.actuation`): a two-section Kirchhoff rod, clamped at the
base, loaded by its own weight and a tip payload, whose six inputs are the tube pressures (bar).
The bundled takes were made by that same model, so its errors on them are a **consistency check**
of the inversion, not a fair comparison with the geometric models.

Forward map
-----------
``forward(settings, pressures)`` → tip position and rotation (base frame) and the tube lengths
``L1..L3`` (base → tip) and ``l1..l3`` (base → junction), exactly as the simulator computes them
(``Equilibrium.tube_lengths``). The equilibrium is solved by the simulator's batched shooting
(:func:`phshape.kinematics.rod_statics.solve_equilibrium`); frames that do not converge are retried with the
simulator's load continuation (half the load first).

Inverse kinematics (``rod_ik``)
-------------------------------
Least squares over the six inputs ``p`` with bounds ``pressure_range_bar``::

    min_p |r(p)|²,   r = [tip(p) - tip*,  w L (d3(p) - t*),  w L (d1(p) - x*)]

(``target="position"`` keeps the first block, ``"pose"`` the first two, ``"full"`` all three;
``L`` is the nominal arm length, so direction errors are in mm at the tip scale, ``w`` =
``direction_weight``). The solver is a batched projected Levenberg-Marquardt iteration over
frames with the **analytic** Jacobian of the equilibrium: each iteration is one integration of
the rod and its variational equations (:mod:`phshape.kinematics.rod_sensitivity`, a fixed-step
extrapolation scheme more accurate than the simulator's DOP853) at the trial inputs, whose base
moment is predicted from the accepted point's ``dm0/dp`` and Newton-corrected in the same pass:
the shooting unknowns and the inputs converge together. The tangents give ``d m(L)/d m0`` and
``d (tip, R, junction, lengths)/d (m0, p)``; eliminating the shooting unknowns gives the total
derivatives along equilibria. The returned shapes are then those of the simulator's own
equilibrium solve (:func:`forward`, DOP853) at the solved inputs, warm-started on the solved base
moments, so tip, rotation and lengths are exactly what ``phshape simulate`` computes for them.
Position-only and pose targets leave 3 and 1 input directions free: the damped steps then give
the solution nearest the starting point, so the answer depends on the warm start.

With ``junction`` (the tracked section-1 end point, as PH-IKM uses it) a block
``w_j (junction(p) - junction*)`` is added: a pose target plus a junction point determines the
inputs.

Warm start (``warm_start``): ``"predictor"`` starts every frame from the pressures whose
*unloaded* shape has the tube lengths of the two-section constant-curvature IK (PCC-NR) of the
target: a tube at its free length in the natural shape has length ``rest_k (1 + strain_per_bar
p_i)`` (phshape.kinematics.actuation), so ``p_i = (l_i / rest_k - 1) / strain_per_bar``. ``"trajectory"``
(default) solves every ``stride``-th frame from that predictor first, then starts the frames in
between (inputs and base moments) from the linear interpolation, in frame order, of their solved
neighbours (the frames are assumed to be in trajectory order).

Forward kinematics (``rod_fk``)
-------------------------------
The six measured lengths determine the six inputs (six equations, six unknowns): least squares
``min_p |lengths(p) - lengths*|²`` with bounds, started from the free-length predictor above,
then the equilibrium tip of the solution.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from phshape.arrays import as_points
from phshape.errors import ConfigError, InputError
from phshape.kinematics.actuation import SIMULATOR_KEYS, TENDON_KEYS, SimulatorSettings
from phshape.kinematics.pcc_nr import pcc_ik_nr
from phshape.kinematics.rod_sensitivity import (
    EquilibriumJet,
    equilibrium_jet,
    input_map,
    load_threshold,
    shoot,
)
from phshape.kinematics.rod_statics import solve_equilibrium
from phshape.kinematics.tubes import RobotGeometry, as_robot, base_pose_frame

logger = logging.getLogger(__name__)

__all__ = ["RodResult", "forward", "free_length_pressures", "rod_fk", "rod_ik", "settings_for"]

#: Frames per block of the tangent integration (1.4 kB of tangent state per frame; the
#: extrapolation table holds ~30 such states).
CHUNK = 128


@dataclass(frozen=True)
class RodResult:
    """Per-frame result of :func:`rod_ik` / :func:`rod_fk` (batch axis first).

    Attributes
    ----------
    pressures : ndarray, shape (n_frames, 6)
        Inputs, bar (section 1 tubes 1..3, then section 2).
    total, section1 : ndarray, shape (n_frames, 3)
        Tube lengths L1..L3 and l1..l3 of the equilibrium, mm.
    tip : ndarray, shape (n_frames, 3)
        Equilibrium tip, input frame, mm.
    tip_rotation : ndarray, shape (n_frames, 3, 3)
        Tip material frame ``[d1 d2 d3]`` in the input frame.
    position_error : ndarray, shape (n_frames,)
        IK: ``|tip - target|``; FK: NaN. mm.
    length_error : ndarray, shape (n_frames,)
        FK: max ``|lengths - measured|``; IK: NaN. mm.
    iterations : ndarray of int, shape (n_frames,)
    converged : ndarray of bool, shape (n_frames,)
    status : ndarray of str, shape (n_frames,)
        ``"ok"``, ``"not-converged"``, ``"no-equilibrium"`` or ``"invalid-input"``.
    """

    pressures: np.ndarray
    total: np.ndarray
    section1: np.ndarray
    tip: np.ndarray
    tip_rotation: np.ndarray
    position_error: np.ndarray
    length_error: np.ndarray
    iterations: np.ndarray
    converged: np.ndarray
    status: np.ndarray


def settings_for(robot=None, simulator: dict | None = None):
    """Simulator settings for a robot geometry and an optional ``[simulator]`` table.

    Parameters
    ----------
    robot : RobotGeometry or mapping, optional
        Section lengths, tube radii and angles (a config ``[robot]`` table or a RobotGeometry).
    simulator : dict, optional
        ``[simulator]`` overrides (keys of :data:`phshape.kinematics.actuation.SIMULATOR_KEYS`).

    Returns
    -------
    SimulatorSettings
    """

    kw: dict = {}
    if robot is not None:
        g = as_robot(robot)
        kw = {"section_lengths_mm": tuple(g.section_lengths),
              "tube_radius_mm": (g.radius_base, g.radius_tip),
              "tube_angles_deg": tuple(np.rad2deg(g.angles).tolist()),
              "actuator": _actuator_of(robot)}
    valid = set(SIMULATOR_KEYS) | (set(TENDON_KEYS) if kw.get("actuator") == "tendon" else set())
    for key, value in (simulator or {}).items():
        if key not in valid:
            raise ConfigError(f"[simulator] {key}: unknown key; valid keys are "
                              f"{', '.join(sorted(valid))}")
        default = getattr(SimulatorSettings, key)
        kw[key] = tuple(float(v) for v in value) if isinstance(default, tuple) else float(value)
    s = SimulatorSettings(**kw)
    s.validate()
    return s


def _actuator_of(robot) -> str:
    """``"tube"`` or ``"tendon"``: the config's ``actuator`` (a RobotGeometry has tubes)."""
    value = robot.get("actuator") if isinstance(robot, Mapping) else getattr(robot, "actuator",
                                                                             None)
    return str(value or "tube")


def _as_settings(settings, robot, what: str = "the rod model"):
    """The rod model's settings; ``InputError`` for a tendon arm (the rod inverts tube pressures).

    The rod IK/FK solve for the six tube *pressures* of the tube model
    (:mod:`phshape.kinematics.actuation`): on a tendon arm it would silently model another robot
    (measured: 39-52 mm mean FK tip error on a simulated 2 x 3 tendon arm whose arc FKM gives
    1.4 mm), so it is refused, whatever the robot or the settings say is a tendon arm.
    """
    if isinstance(settings, SimulatorSettings):
        s = settings
    elif settings is None or isinstance(settings, dict):
        s = settings_for(robot, settings)
    else:
        raise InputError("`settings` must be a SimulatorSettings or a [simulator] table (dict).")
    if s.actuator != "tube" or (robot is not None and _actuator_of(robot) != "tube"):
        raise InputError(f"{what} inverts the tube-pressure model (CBHA bellows); this robot's "
                         "actuators are tendons: use the FK method arc, the IK methods ph / "
                         "pcc-nr, or a hybrid model trained on its takes.")
    return s


def forward(settings, pressures, *, mass_g: float = 0.0, m0_guess=None,
            rtol: float = 1e-9, atol: float = 1e-9, eq_tol: float = 1e-11):
    """Equilibrium tip pose and tube lengths for a batch of inputs (the simulator's rod model).

    Parameters
    ----------
    settings : SimulatorSettings
    pressures : array_like, shape (n, 6)
        Tube pressures, bar.
    mass_g : float
        Tip payload, g.
    m0_guess : array_like, shape (n, 3), optional
        Base moments to start the shooting from (warm start).
    rtol, atol : float
        Integration tolerances (DOP853), as the simulator's defaults.
    eq_tol : float
        Shooting tolerance on ``|m(L)|`` relative to the load moment (the simulator uses 1e-7;
        tighter here so that the inversions' answers are the equilibrium's to far below their
        own tolerances: one more Newton step, quadratic convergence).

    Returns
    -------
    tip : ndarray, shape (n, 3)
        Tip backbone point in the base frame, mm.
    rot : ndarray, shape (n, 3, 3)
        Tip material frame (columns d1, d2, d3).
    lengths : ndarray, shape (n, 6)
        ``L1..L3, l1..l3`` mm (arc lengths of the tube curves, as ``phshape simulate``).
    m0 : ndarray, shape (n, 3)
        Base moments of the solution (for warm starts).
    success : ndarray of bool, shape (n,)
    junction : ndarray, shape (n, 3)
        Backbone point at the end of section 1, mm.
    """

    p = np.atleast_2d(np.asarray(pressures, dtype=float))
    rod = settings.rod
    g = settings.gravity_base
    stretch, bstar, stiff = settings.rod_inputs(p)
    tipf = g * (float(mass_g) * 1e-3)
    step = 2.0 * max(rod.rest_lengths)  # only the section ends are needed
    kw = dict(stiffening=stiff, tip_force=tipf, gravity=g, step_mm=step, rtol=rtol, atol=atol,
              tol=eq_tol)
    eq = solve_equilibrium(rod, stretch, bstar, m0_guess=m0_guess, **kw)
    ok = eq.success.copy()
    jx = int(np.argmin(np.abs(eq.s - rod.rest_lengths[0])))
    tip, rot = eq.positions[:, -1].copy(), eq.rotations[:, -1].copy()
    junction = eq.positions[:, jx].copy()
    tubes, m0 = eq.tube_lengths.copy(), eq.base_moment.copy()
    if not ok.all():
        # the simulator's load continuation: half the load first, then the full load
        bad = np.flatnonzero(~ok)
        kb = {k: (v[bad] if isinstance(v, np.ndarray) and v.ndim == 2 and v.shape[0] == p.shape[0]
                  else v) for k, v in kw.items()}
        half = solve_equilibrium(rod, stretch[bad], bstar[bad], **{
            **kb, "tip_force": 0.5 * tipf, "gravity": 0.5 * g})
        eq2 = solve_equilibrium(rod, stretch[bad], bstar[bad], m0_guess=half.base_moment, **kb)
        tip[bad], rot[bad] = eq2.positions[:, -1], eq2.rotations[:, -1]
        junction[bad] = eq2.positions[:, jx]
        tubes[bad], m0[bad], ok[bad] = eq2.tube_lengths, eq2.base_moment, eq2.success
    lengths = np.concatenate([tubes[:, -1], tubes[:, 0]], axis=1)
    return tip, rot, lengths, m0, ok, junction


def free_length_pressures(settings, total, section1) -> np.ndarray:
    """Pressures whose unloaded natural shape has the given tube lengths (clipped to the range).

    In the natural shape every tube has its free length ``rest_k (1 + strain_per_bar p_i)``
    (phshape.kinematics.actuation; the taper adds a relative ``(dr/ds)²/2`` ≈ 7e-4), so
    ``p_i = (l_i / rest_k - 1) / strain_per_bar`` per section.

    Parameters
    ----------
    settings : SimulatorSettings
    total, section1 : array_like, shape (n, 3)
        ``L1..L3`` and ``l1..l3``, mm.

    Returns
    -------
    ndarray, shape (n, 6)
    """
    total = np.asarray(total, dtype=float)
    section1 = np.asarray(section1, dtype=float)
    r1, r2 = settings.section_lengths_mm
    p = np.concatenate([(section1 / r1 - 1.0), ((total - section1) / r2 - 1.0)], axis=1)
    lo, hi = settings.pressure_range_bar
    return np.clip(p / settings.strain_per_bar, lo, hi)


# --------------------------------------------------------------------------------------------
# Batched projected Levenberg-Marquardt
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _LMResult:
    """Per-frame outcome of :func:`_lm`: inputs, their equilibrium, iteration record."""

    x: np.ndarray
    m0: np.ndarray
    tip: np.ndarray
    rot: np.ndarray
    lengths: np.ndarray
    junction: np.ndarray
    iterations: np.ndarray
    converged: np.ndarray
    equilibrium: np.ndarray


def _loads(settings, mass_g):
    g = settings.gravity_base
    return {"tip_force": g * (float(mass_g) * 1e-3), "gravity": g}


#: Shooting tolerance of the LM (relative to the load moment, ~600 N mm on the CBHA): a frame
#: starts, and stops, only with ``|m(L)| <= SHOOT_TOL (1 + M_ref)`` at its evaluation. Loose on
#: purpose: the jet's Newton correction leaves ``O(|m(L)|^2)``, ~1e-6 N mm at the bound
#: (Newton's constant is ~2e-6 / N mm on the CBHA), i.e. ~1e-7 mm at the tip; every LM
#: iteration continues the Newton iteration on ``m0``, so converged frames sit far below it.
SHOOT_TOL = 1e-3


def _start(settings, imap, x, m0_guess, mass_g):
    """Shooting to SHOOT_TOL at the start point (reference load continuation where it fails)."""
    loads = _loads(settings, mass_g)
    jet, ok = shoot(settings.rod, imap, x, m0_guess, tol=SHOOT_TOL, **loads)
    if not ok.all():
        bad = np.flatnonzero(~ok)
        m0 = forward(settings, x[bad], mass_g=mass_g)[3]
        jb, okb = shoot(settings.rod, imap, x[bad], m0, tol=SHOOT_TOL, **loads)
        for k in EquilibriumJet.__dataclass_fields__:
            getattr(jet, k)[bad] = getattr(jb, k)
        ok[bad] = okb
    return jet, ok


def _lm(settings, x0, residual_fn, *, mass_g, tol, xtol, max_iter, m0_guess=None):
    """Minimise ``|r(x)|²`` per frame within the pressure bounds (batched over frames).

    ``residual_fn(tip, rot, lengths, junction, rows, linear=False)`` returns the residuals
    (n_rows, m) of the frames ``rows`` (with ``linear=True``: the linear part applied to
    derivatives). Each iteration is **one** tangent integration
    (:func:`phshape.kinematics.rod_sensitivity.equilibrium_jet`) at the trial inputs, its base
    moment predicted from the accepted point's ``dm0/dp`` (the shooting unknowns follow the
    inputs in the same Newton iteration); the residual Jacobian is the analytic one along the
    equilibria. Rejected trial points raise the damping.
    """
    lo, hi = settings.pressure_range_bar
    n, nx = x0.shape
    x = np.clip(x0.copy(), lo, hi)
    imap = input_map(settings.rod_inputs, nx)
    loads = _loads(settings, mass_g)

    def evaluate(jet, rows):
        k = rows.size
        r = residual_fn(jet.tip, jet.rot, jet.lengths, jet.junction, rows)
        d = residual_fn(jet.d_tip.reshape(-1, 3), jet.d_rot.reshape(-1, 3, 3),
                        jet.d_lengths.reshape(k * nx, -1), jet.d_junction.reshape(-1, 3),
                        np.repeat(rows, nx), linear=True)
        return r, d.reshape(k, nx, -1).transpose(0, 2, 1)  # (k, m), (k, m, 6)

    all_rows = np.arange(n)
    jet, ok = _start(settings, imap, x, m0_guess, mass_g)
    thr = load_threshold(settings.rod, x, imap, loads["tip_force"], loads["gravity"], SHOOT_TOL)
    r, jac = evaluate(jet, all_rows)
    m0, dm0 = jet.m0.copy(), jet.d_m0.copy()
    vals = {k: getattr(jet, k).copy() for k in ("tip", "rot", "lengths", "junction")}
    cost = np.einsum("nm,nm->n", r, r)
    ok &= np.isfinite(cost)
    mu = np.full(n, 1e-10)
    iters = np.zeros(n, int)
    converged = cost <= tol**2
    active = np.flatnonzero(~converged & ok)
    for _ in range(max_iter):
        if active.size == 0:
            break
        ja, ra = jac[active], r[active]
        jtj = np.einsum("nmi,nmj->nij", ja, ja)
        g = np.einsum("nmi,nm->ni", ja, ra)
        # inputs at a bound whose gradient points out of the box are held (active set)
        xa = x[active]
        held = ((xa <= lo + 1e-12) & (g > 0)) | ((xa >= hi - 1e-12) & (g < 0))
        free = (~held).astype(float)
        jtj = jtj * free[:, :, None] * free[:, None, :] + np.eye(nx)[None] * held[:, :, None]
        g = g * free
        diag = np.einsum("nii->ni", jtj) + 1e-12
        a = jtj + mu[active, None, None] * diag[:, :, None] * np.eye(nx)[None]
        step = -np.linalg.solve(a, g[..., None])[..., 0] * free
        xt = np.clip(xa + step, lo, hi)
        m0t = m0[active] + np.einsum("ni,nij->nj", xt - xa, dm0[active])
        jt = equilibrium_jet(settings.rod, imap, xt, m0t, **loads)
        rt, jact = evaluate(jt, active)
        ct = np.einsum("nm,nm->n", rt, rt)
        better = np.isfinite(ct) & (ct < cost[active])
        acc = active[better]
        dx = np.abs(xt[better] - x[acc]).max(axis=1) if acc.size else np.zeros(0)
        x[acc], r[acc], jac[acc], cost[acc] = xt[better], rt[better], jact[better], ct[better]
        m0[acc], dm0[acc] = jt.m0[better], jt.d_m0[better]
        for k, v in vals.items():
            v[acc] = getattr(jt, k)[better]
        mu[acc] = np.maximum(mu[acc] / 3.0, 1e-15)
        rej = active[~better]
        mu[rej] = np.maximum(mu[rej] * 10.0, 1e-6)
        iters[active] += 1
        done = np.zeros(active.size, bool)
        shot = jt.shooting_residual[better] <= thr[acc]
        done[better] = ((ct[better] <= tol**2) | (dx <= xtol)) & shot
        # a rejected step that moves nothing (at a bound, or mu huge) is also a stop
        stuck = ~better & ((np.abs(xt - xa).max(axis=1) <= xtol) | (mu[active] > 1e8))
        converged[active[done | stuck]] = True
        active = active[~(done | stuck)]
    return _LMResult(x=x, m0=m0, iterations=iters, converged=converged, equilibrium=ok, **vals)


# --------------------------------------------------------------------------------------------
# IK and FK
# --------------------------------------------------------------------------------------------


def rod_ik(base, base_tangent, tip, tip_tangent=None, robot=None, *, normal0=None, tip_x=None,
           junction=None, junction_weight: float = 1.0, settings=None, mass_g: float = 0.0, target: str = "pose",
           direction_weight: float = 1.0, warm_start: str = "trajectory", stride: int = 8,
           tol: float = 1e-6, xtol: float = 1e-9, max_iter: int = 30,
           progress=None) -> RodResult:
    """Six tube inputs whose rod equilibrium puts the tip at the target pose; their tube lengths.

    Parameters
    ----------
    base, base_tangent, tip, tip_tangent : array_like, shape (n, 3)
        Poses in any frame (the base frame is built from ``base_tangent`` and ``normal0``).
        Frames with a non-finite target are returned as ``"invalid-input"``.
    robot : RobotGeometry or mapping, optional
        Used only when ``settings`` is not a SimulatorSettings.
    normal0 : array_like, shape (n, 3), optional
        Base frame x; default (1, 0, 0).
    tip_x : array_like, shape (n, 3), optional
        Tip x axis (the tip body's; needed for ``target="full"``).
    junction : array_like, shape (n, 3), optional
        Tracked junction points (NaN where not tracked): where given, the equilibrium's
        section-1 end must match it too (``junction_weight`` times the position error), which
        fixes the input direction a pose target leaves free (the split of the bending between
        the sections). PH-IKM gets the same points.
    junction_weight : float
    settings : SimulatorSettings or dict, optional
        The rod model (default: the simulator's defaults on ``robot``'s geometry).
    mass_g : float
        Tip payload, g.
    target : {"position", "pose", "full"}
        Residual blocks (module docstring): tip position; + tip direction; + tip x axis.
    direction_weight : float
        Weight of the direction blocks (times the nominal arm length).
    warm_start : {"trajectory", "predictor"}
        See the module docstring.
    stride : int
        Frame stride of the first pass of the ``"trajectory"`` warm start.
    tol : float
        Stop when ``|r| <= tol`` (mm).
    xtol : float
        Stop when an accepted step changes no input by more than ``xtol`` bar.
    max_iter : int
    progress : callable, optional
        ``progress(stage, done, total)`` after each block of :data:`PROGRESS_BLOCK` frames
        (the frames are solved block by block; each frame's iteration is independent of the
        others, so the blocks give the same answers as one batch).

    Returns
    -------
    RodResult
    """

    if target not in ("position", "pose", "full"):
        raise InputError(f"`target` must be 'position', 'pose' or 'full', got {target!r}.")
    if warm_start not in ("trajectory", "predictor"):
        raise InputError(f"`warm_start` must be 'trajectory' or 'predictor', got {warm_start!r}.")
    if int(stride) < 1:
        raise InputError(f"`stride` must be >= 1, got {stride}.")
    tip = as_points(tip, "tip", allow_nan=True)
    n = tip.shape[0]
    s = _as_settings(settings, robot, "the rod IK")
    b, frame = base_pose_frame(n, base, base_tangent, normal0)
    local = np.einsum("nji,nj->ni", frame, tip - b)
    need = [local]
    t_loc = x_loc = None
    if target in ("pose", "full"):
        if tip_tangent is None:
            raise InputError(f"rod IK with target={target!r} needs `tip_tangent`.")
        t = as_points(tip_tangent, "tip_tangent", n_frames=n, allow_nan=True)
        t_loc = np.einsum("nji,nj->ni", frame, t)
        t_loc = t_loc / np.linalg.norm(t_loc, axis=1, keepdims=True)
        need.append(t_loc)
    if target == "full":
        if tip_x is None:
            raise InputError("rod IK with target='full' needs `tip_x` (the tip body's x axis).")
        xx = as_points(tip_x, "tip_x", n_frames=n, allow_nan=True)
        x_loc = np.einsum("nji,nj->ni", frame, xx)
        x_loc = x_loc / np.linalg.norm(x_loc, axis=1, keepdims=True)
        need.append(x_loc)
    valid = np.all(np.concatenate([np.isfinite(a) for a in need], axis=1), axis=1)
    j_loc = None
    if junction is not None:
        jw = as_points(junction, "junction", n_frames=n, allow_nan=True)
        j_loc = np.einsum("nji,nj->ni", frame, jw - b)
    vidx = np.flatnonzero(valid)
    scale = direction_weight * float(sum(s.section_lengths_mm))

    def residual(tp, rot, _lengths, jn, rows, linear=False):
        # affine in the outputs; ``linear=True`` drops the targets (applied to derivatives)
        c = 0.0 if linear else 1.0
        parts = [tp - c * local[vidx][rows]]
        if j_loc is not None:
            jt = j_loc[vidx][rows]
            parts.append(np.where(np.isfinite(jt), junction_weight * (jn - c * jt), 0.0))
        if t_loc is not None:
            parts.append(scale * (rot[:, :, 2] - c * t_loc[vidx][rows]))
        if x_loc is not None:
            parts.append(scale * (rot[:, :, 0] - c * x_loc[vidx][rows]))
        return np.concatenate(parts, axis=1)

    out = _empty(n)
    if vidx.size:
        kw = dict(mass_g=mass_g, tol=tol, xtol=xtol, max_iter=max_iter)
        m0 = None
        if warm_start == "trajectory" and vidx.size > 2 * stride:
            coarse = np.unique(np.r_[np.arange(0, vidx.size, int(stride)), vidx.size - 1])

            def sub_residual(tp, rot, lengths, jn, rows, linear=False):
                return residual(tp, rot, lengths, jn, coarse[rows], linear)

            sol = _lm_blocks(s, _predictor(s, local[vidx][coarse]), None, sub_residual, kw,
                             None, "rod IK coarse frames")
            x0, m0 = (np.stack([np.interp(np.arange(vidx.size), coarse, v[:, j])
                                for j in range(v.shape[1])], axis=1) for v in (sol.x, sol.m0))
        else:
            x0 = _predictor(s, local[vidx])
        res = _lm_blocks(s, x0, m0, residual, kw, progress, "rod IK frames")
        _fill(out, vidx, res, b, frame)
        out["position_error"][vidx] = np.linalg.norm(res.tip - local[vidx], axis=1)
    return RodResult(**out)


def _predictor(settings, local_tip):
    """Free-length pressures of the PCC-NR tube lengths of base-frame tip targets."""
    robot_g = _robot_of(settings)
    pc = pcc_ik_nr(local_tip, None, robot=robot_g)
    tot = np.where(np.isfinite(pc.total), pc.total, robot_g.total_length)
    sec = np.where(np.isfinite(pc.section1), pc.section1, robot_g.section_lengths[0])
    return free_length_pressures(settings, tot, sec)


#: Frames per block of the rod solvers (memory of the tangent integration, progress reports).
PROGRESS_BLOCK = CHUNK


def _lm_blocks(settings, x0, m0, residual_fn, kw, progress, stage) -> _LMResult:
    """:func:`_lm` over blocks of frames, reporting ``progress(stage, done, total)``.

    Each frame's iteration is independent of the others, so the blocks give the answers of one
    batch; they bound the memory of the tangent integration.
    """
    n = x0.shape[0]
    parts = []
    if progress is not None:
        progress(stage, 0, n)
    for lo in range(0, n, PROGRESS_BLOCK):
        rows = np.arange(lo, min(n, lo + PROGRESS_BLOCK))

        def block_residual(tp, rot, lengths, jn, r, linear=False, _rows=rows):
            return residual_fn(tp, rot, lengths, jn, _rows[r], linear)

        parts.append(_lm(settings, x0[rows], block_residual, **kw,
                         m0_guess=None if m0 is None else m0[rows]))
        if progress is not None:
            progress(stage, int(rows[-1]) + 1, n)
    return _LMResult(**{k: np.concatenate([getattr(p, k) for p in parts])
                        for k in _LMResult.__dataclass_fields__})


def rod_fk(total, section1, robot=None, *, base=None, base_tangent=None, normal0=None,
           settings=None, mass_g: float = 0.0, tol: float = 1e-6, xtol: float = 1e-9,
           max_iter: int = 30, progress=None) -> RodResult:
    """Equilibrium tip for measured tube lengths: the six inputs reproducing them, then the tip.

    Parameters
    ----------
    total, section1 : array_like, shape (n, 3)
        Measured ``L1..L3`` and ``l1..l3``, mm (frames with NaN are ``"invalid-input"``).
    robot, settings, mass_g, tol, xtol, max_iter, progress
        As :func:`rod_ik`.
    base, base_tangent, normal0 : array_like, shape (n, 3), optional
        Frame of the returned tip (default: the base frame).

    Returns
    -------
    RodResult
        ``length_error`` is the largest ``|length - measured|`` of the six (mm); a length outside
        the reachable range leaves an input at its bound and a non-zero error.
    """
    total = as_points(total, "total", allow_nan=True)
    n = total.shape[0]
    if section1 is None:
        raise InputError("the rod FKM needs the section-1 tube lengths l1..l3 (`section1`).")
    section1 = as_points(section1, "section1", n_frames=n, allow_nan=True)
    s = _as_settings(settings, robot, "the rod FK")
    b, frame = base_pose_frame(n, base, base_tangent, normal0)
    valid = np.all(np.isfinite(total), axis=1) & np.all(np.isfinite(section1), axis=1)
    vidx = np.flatnonzero(valid)
    meas = np.concatenate([total, section1], axis=1)

    def residual(_tip, _rot, lengths, _junction, rows, linear=False):
        return lengths if linear else lengths - meas[vidx][rows]

    out = _empty(n)
    if vidx.size:
        x0 = free_length_pressures(s, total[vidx], section1[vidx])
        kw = dict(mass_g=mass_g, tol=tol, xtol=xtol, max_iter=max_iter)
        res = _lm_blocks(s, x0, None, residual, kw, progress, "rod FK frames")
        _fill(out, vidx, res, b, frame)
        out["length_error"][vidx] = np.abs(res.lengths - meas[vidx]).max(axis=1)
    return RodResult(**out)


def _robot_of(settings):

    return RobotGeometry(section_lengths=tuple(settings.section_lengths_mm),
                         radius_base=settings.tube_radius_mm[0],
                         radius_tip=settings.tube_radius_mm[1],
                         tube_angles=tuple(settings.tube_angles.tolist()))


def _empty(n) -> dict:
    nan3 = np.full((n, 3), np.nan)
    return {"pressures": np.full((n, 6), np.nan), "total": nan3.copy(), "section1": nan3.copy(),
            "tip": nan3.copy(), "tip_rotation": np.full((n, 3, 3), np.nan),
            "position_error": np.full(n, np.nan), "length_error": np.full(n, np.nan),
            "iterations": np.zeros(n, int), "converged": np.zeros(n, bool),
            "status": np.full(n, "invalid-input", dtype="<U16")}


def _fill(out, vidx, res: _LMResult, b, frame):
    out["pressures"][vidx] = res.x
    out["total"][vidx], out["section1"][vidx] = res.lengths[:, :3], res.lengths[:, 3:]
    out["tip"][vidx] = b[vidx] + np.einsum("nij,nj->ni", frame[vidx], res.tip)
    out["tip_rotation"][vidx] = frame[vidx] @ res.rot
    ok, conv = res.equilibrium, res.converged
    out["iterations"][vidx], out["converged"][vidx] = res.iterations, conv & ok
    out["status"][vidx] = np.where(~ok, "no-equilibrium", np.where(conv, "ok", "not-converged"))
