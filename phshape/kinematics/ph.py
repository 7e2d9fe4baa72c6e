"""PH-based inverse and forward kinematics of a two-section, three-tube arm (thesis ch. 4).

Conventions
-----------
* Millimetres and radians; arrays batch first (points ``(n_frames, 3)``, lengths
  ``(n_frames, 3)``, per-frame scalars ``(n_frames,)``); poses are given in any frame, with the
  base frame's x axis ``normal0`` (default (1, 0, 0)) fixing where the tube angles start.
* **PH-IKM** (thesis §4.2, eqs. 4.1-4.6): per frame the quintic PH backbone from the base pose to
  the tip pose (``phshape.curves`` family ``"quintic-ph"``, min-energy selection by default, end
  derivatives scaled to the chord); the backbone length is the PH closed form (PH_MATH.md §2.2,
  [1] eq. 62); the total tube lengths ``L1..L3`` (base -> tip) are the lengths of the offset tubes
  carried by the base-anchored RMF with the radius linear in arc length from ``R1`` to ``R2``
  (:func:`phshape.kinematics.tubes.tube_lengths`); the section-1 lengths ``l1..l3``
  (base -> junction) integrate the same tubes up to the junction's parameter ``h_j``: the tracked
  junction's when given (``junction_source = "tracked"``), else the ``h`` where the arc length is
  the nominal fraction ``section1 / (section1 + section2)`` of the backbone length (``"nominal"``,
  from the exact PH arc-length polynomial [1] §2.2).
* **PH-FKM** (thesis §4.4, eqs. 4.10-4.22): with the tip direction imposed (the thesis's stated
  limitation: the PH construction needs it), find the tip position whose PH-IKM reproduces the three
  total lengths: 3 equations, 3 unknowns, vectorised Newton over all frames (see :func:`ph_fk`).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from phshape.arrays import as_params, as_points
from phshape.curves import get_family
from phshape.errors import ConvergenceWarning, InputError
from phshape.geometry.bezier import bernstein
from phshape.kinematics.cc import arc_transform
from phshape.kinematics.tubes import as_robot, base_frame, tube_lengths_many

__all__ = ["PHIKResult", "PHFKResult", "ph_ik", "ph_fk", "h_at_arc_fraction"]


@dataclass(frozen=True)
class PHIKResult:
    """Per-frame result of :func:`ph_ik`.

    Attributes
    ----------
    total : ndarray, shape (n_frames, 3)
        Tube lengths ``L1..L3`` base -> tip (mm); NaN where ``status != "ok"``.
    section1 : ndarray, shape (n_frames, 3)
        Tube lengths ``l1..l3`` base -> junction (mm).
    backbone_length : ndarray, shape (n_frames,)
        PH closed-form arc length (mm).
    junction_h : ndarray, shape (n_frames,)
        Curve parameter of the junction.
    junction_source : ndarray of str, shape (n_frames,)
        ``"tracked"`` (from the given junction) or ``"nominal"`` (section ratio).
    status : ndarray of str, shape (n_frames,)
        The curve's status (``"ok"``, ``"no-solution"``, ``"invalid-input"``).
    curve : QuinticPHCurve
        The backbones.
    """

    total: np.ndarray
    section1: np.ndarray
    backbone_length: np.ndarray
    junction_h: np.ndarray
    junction_source: np.ndarray
    status: np.ndarray
    curve: object

    @property
    def success(self) -> np.ndarray:
        """``status == "ok"``, shape (n_frames,)."""
        return self.status == "ok"


def h_at_arc_fraction(curve, fraction, *, tol: float = 1e-14, max_iter: int = 60) -> np.ndarray:
    """Parameter ``h`` where the arc length is ``fraction`` of a PH quintic's total length.

    Uses the exact arc-length polynomial ``s(h) = Σ s_k b^5_k(h)``,
    ``s_k = (1/5) Σ_{j<k} sigma_j`` (PH_MATH.md §2.2; [1] eq. 24), solved by Newton with a
    bisection safeguard (``s`` is increasing: ``s' = sigma > 0``).

    Parameters
    ----------
    curve : QuinticPHCurve
        Needs ``sigma_coefficients()`` (n_frames, 5).
    fraction : float or array_like, shape (n_frames,)
        In [0, 1].

    Returns
    -------
    h : ndarray, shape (n_frames,)
    """
    sig = np.asarray(curve.sigma_coefficients(), dtype=float)
    n = sig.shape[0]
    frac = as_params(fraction, "fraction", n_frames=n)
    s_k = np.concatenate([np.zeros((n, 1)), np.cumsum(sig, axis=1) / 5.0], axis=1)  # (n, 6)
    target = frac * s_k[:, -1]
    lo, hi = np.zeros(n), np.ones(n)
    h = frac.copy()
    for _ in range(max_iter):
        s = np.einsum("nk,nk->n", bernstein(h, 5), s_k)
        ds = np.einsum("nk,nk->n", bernstein(h, 4), sig)
        f = s - target
        lo = np.where(f < 0, h, lo)
        hi = np.where(f >= 0, h, hi)
        with np.errstate(divide="ignore", invalid="ignore"):
            step = f / ds
        new = h - step
        out = ~np.isfinite(new) | (new <= lo) | (new >= hi)
        new = np.where(out, 0.5 * (lo + hi), new)
        done = np.abs(new - h) <= tol
        h = new
        if np.all(done | ~np.isfinite(h)):
            break
    return h


def ph_ik(
    base,
    base_tangent,
    tip,
    tip_tangent,
    robot,
    junction_h=None,
    *,
    junction=None,
    selection: str = "min-energy",
    energy: str = "bending",
    tangent_scale: str = "chord",
    length=None,
    normal0=None,
    n_nodes: int = 32,
    phi0=None,
    phi2=None,
    with_section1: bool = True,
) -> PHIKResult:
    """PH-IKM: tube lengths of the min-energy quintic PH backbone through a base and a tip pose.

    See the module docstring (thesis §4.2, eqs. 4.1-4.6).

    Parameters
    ----------
    base, base_tangent, tip, tip_tangent : array_like, shape (n_frames, 3)
        End points (mm) and tangent directions (scaled per ``tangent_scale``).
    robot : RobotGeometry or config mapping / RobotConfig
        Section lengths, base/tip tube radius, tube angles.
    junction_h : array_like, shape (n_frames,), optional
        Junction parameter per frame (e.g. from the tracked junction); NaN entries fall back to the
        nominal ratio.
    junction : array_like, shape (n_frames, 3), optional
        Tracked junction points instead of ``junction_h``: their closest points on the backbone
        give ``h`` (NaN rows fall back to the nominal ratio).
    selection, energy, tangent_scale : str
        Passed to ``QuinticPHCurve.from_hermite`` (min-energy bending: the thesis's choice).
        ``"chord"`` scales both end derivatives to the chord length; on strongly bent arms this
        shortens the backbone (measured on exact arcs of length 250 mm: -0.03 % at 34° bend,
        -0.4 % at 69°, -2 % at 103°); ``"length"`` with ``length`` = the nominal backbone length
        follows an arc to ~1e-4 relative.
    length : array_like, shape (n_frames,), optional
        End-derivative magnitude for ``tangent_scale="length"`` (mm).
    normal0 : array_like, shape (n_frames, 3), optional
        Base frame x (where tube angles start); default (1, 0, 0).
    n_nodes : int
        Gauss-Legendre nodes of the tube-length quadrature.
    phi0, phi2 : array_like, shape (n_frames,), optional
        Explicit free angles of the quintic (override ``selection``; used by :func:`ph_fk`).
    with_section1 : bool
        ``False`` skips the junction and ``l1..l3`` (NaN), as :func:`ph_fk` needs only ``L``.

    Returns
    -------
    PHIKResult
    """
    robot = as_robot(robot)
    if junction_h is not None and junction is not None:
        raise InputError("give `junction_h` or `junction`, not both.")
    options = {}
    if phi0 is not None or phi2 is not None:
        options = {"phi0": phi0, "phi2": phi2}
    curve = get_family("quintic-ph").from_hermite(
        base, base_tangent, tip, tip_tangent, tangent_scale=tangent_scale, length=length,
        selection=selection, energy=energy, **options,
    )
    status = np.asarray(curve.status).astype(str)
    n = status.shape[0]
    ok = status == "ok"
    # evaluate the good frames only; failed frames are reported as NaN
    good = curve if np.all(ok) else (curve.take(np.flatnonzero(ok)) if np.any(ok) else None)
    total = np.full((n, 3), np.nan)
    section1 = np.full((n, 3), np.nan)
    h_j = np.full(n, np.nan)
    source = np.full(n, "nominal", dtype=object)
    length = np.asarray(curve.length(), dtype=float)
    if good is not None:
        idx = np.flatnonzero(ok)
        k = idx.size
        n0 = None if normal0 is None else as_points(normal0, "normal0", n_frames=n)[idx]
        tracked = np.full(k, np.nan)
        if junction_h is not None:
            tracked = as_params(junction_h, "junction_h", n_frames=n)[idx].copy()
            bad = np.isfinite(tracked) & ((tracked < 0) | (tracked > 1))
            if np.any(bad):
                raise InputError("`junction_h` must lie in [0, 1].")
        elif junction is not None:
            pts = as_points(junction, "junction", n_frames=n, allow_nan=True)[idx]
            tracked = np.asarray(good.closest_point(pts[:, None, :]).h, dtype=float)[:, 0]
        use = np.isfinite(tracked)
        hj = tracked
        if with_section1 and not np.all(use):
            hj = np.where(use, tracked, h_at_arc_fraction(good, robot.junction_fraction))
        ends = [None, hj] if with_section1 else [None]
        out = tube_lengths_many(good, robot.radius_base, robot.radius_tip, robot.angles, ends,
                            normal0=n0, n_nodes=n_nodes)
        total[idx], h_j[idx] = out[0], hj
        if with_section1:
            section1[idx] = out[1]
        source[idx] = np.where(use, "tracked", "nominal")
    if junction_h is None and junction is None:
        source[:] = "nominal"
    return PHIKResult(
        total=total,
        section1=section1,
        backbone_length=np.where(ok, length, np.nan),
        junction_h=h_j,
        junction_source=source.astype(str),
        status=status,
        curve=curve,
    )


@dataclass(frozen=True)
class PHFKResult:
    """Per-frame result of :func:`ph_fk`.

    Attributes
    ----------
    tip : ndarray, shape (n_frames, 3)
        Tip position (mm); NaN for invalid frames.
    residual : ndarray, shape (n_frames,)
        ``max_i |L_i(PH-IKM(tip)) - L_i|`` (mm).
    iterations : ndarray of int, shape (n_frames,)
    converged : ndarray of bool, shape (n_frames,)
    status : ndarray of str, shape (n_frames,)
        ``"ok"``, ``"not-converged"`` or ``"invalid-input"``.
    """

    tip: np.ndarray
    residual: np.ndarray
    iterations: np.ndarray
    converged: np.ndarray
    status: np.ndarray

    @property
    def success(self) -> np.ndarray:
        """Alias of ``converged``."""
        return self.converged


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


def ph_fk(
    lengths_total,
    tip_tangent,
    robot,
    tip0=None,
    *,
    base=None,
    base_tangent=None,
    normal0=None,
    selection: str = "min-energy",
    energy: str = "bending",
    tangent_scale: str = "chord",
    length=None,
    tol: float = 1e-9,
    xtol: float = 1e-9,
    max_iter: int = 40,
    fd_step: float = 1e-4,
    max_step: float = 20.0,
    n_nodes: int = 32,
) -> PHFKResult:
    """PH-FKM: the tip position whose PH-IKM reproduces three total tube lengths (thesis §4.4).

    Newton on ``F(p) = L(PH-IKM(base, p, tip_tangent)) - lengths_total`` (3 equations, 3 unknowns)
    for all frames at once, started from ``tip0`` (e.g. the previous frame's tip) or from one
    constant-curvature arc with the mean tube length and the imposed tangent.

    Basin fixing: the min-energy free angles ``(phi0, phi2)`` of the quintic can jump between
    local minima between nearby evaluations, which would wreck a finite-difference Jacobian. So
    ``F`` itself always uses the full selection (global min-energy search), but each iteration's
    central-difference Jacobian is taken with the angles **frozen** at the current point's optimum
    (explicit ``phi0, phi2``). The frozen-angle Jacobian omits ``∂L/∂phi · dphi/dp``, so
    convergence is linear (measured: ~3-4 digits per iteration on CBHA-like poses), but the fixed
    point is the exact root of ``F``. Steps are capped at ``max_step`` mm and halved while the
    residual does not decrease.

    Parameters
    ----------
    lengths_total : array_like, shape (n_frames, 3)
        Measured total tube lengths ``L1..L3`` (base -> tip, mm). Non-finite rows: invalid.
    tip_tangent : array_like, shape (n_frames, 3)
        Imposed tip direction (from the take).
    robot : RobotGeometry or config mapping / RobotConfig
    tip0 : array_like, shape (n_frames, 3), optional
        Initial tip guess; default the constant-curvature estimate.
    base, base_tangent, normal0 : array_like, shape (n_frames, 3), optional
        Base pose; default origin, +z, base x = (1, 0, 0).
    selection, energy, tangent_scale : str
        As in :func:`ph_ik`.
    length : array_like, shape (n_frames,), optional
        End-derivative magnitude for ``tangent_scale="length"`` (mm); default the mean of the
        three measured tube lengths (for tubes 120 degrees apart, the centre-line length of an
        arc, KINEMATICS.md eq. 1).
    tol, xtol : float
        Converged when ``max_i |F_i| <= tol`` (mm), or at the noise floor (the Newton step is
        below ``xtol`` mm, or no step length decreases the residual) with
        ``max_i |F_i| <= 1000 tol``: the min-energy angle search makes ``F`` noisy at ~1e-9 to
        1e-8 mm, so most frames stop at the floor; tips agree to ~1e-7 mm.
    max_iter, fd_step, max_step, n_nodes : int, float
        Newton iterations, FD step (mm), step cap (mm), quadrature nodes.

    Returns
    -------
    PHFKResult
    """
    robot = as_robot(robot)
    lengths = as_points(lengths_total, "lengths_total", allow_nan=True)
    n = lengths.shape[0]
    tangent = as_points(tip_tangent, "tip_tangent", n_frames=n, allow_nan=True)
    base = np.zeros((n, 3)) if base is None else as_points(base, "base", n_frames=n)
    bt = np.tile([0.0, 0.0, 1.0], (n, 1)) if base_tangent is None else as_points(
        base_tangent, "base_tangent", n_frames=n)
    n0 = np.tile([1.0, 0.0, 0.0], (n, 1)) if normal0 is None else as_points(
        normal0, "normal0", n_frames=n)
    valid = np.all(np.isfinite(lengths), axis=1) & np.all(np.isfinite(tangent), axis=1)
    valid &= np.linalg.norm(np.where(valid[:, None], tangent, 1.0), axis=1) > 1e-12
    frame = base_frame(bt, n0)
    if tip0 is None:
        p = np.full((n, 3), np.nan)
        if np.any(valid):
            p[valid] = _cc_guess(lengths[valid], tangent[valid], base[valid], frame[valid])
    else:
        p = as_points(tip0, "tip0", n_frames=n, allow_nan=True).copy()
        valid &= np.all(np.isfinite(p), axis=1)

    common = dict(selection=selection, energy=energy, tangent_scale=tangent_scale,
                  n_nodes=n_nodes, with_section1=False)
    ell = None
    if tangent_scale == "length":
        ell = np.nanmean(lengths, axis=1) if length is None else as_params(
            length, "length", n_frames=n)

    def scale(ix):
        return {} if ell is None else {"length": ell[ix]}

    def lengths_at(idx, pts, **extra):
        r = ph_ik(base[idx], bt[idx], pts, tangent[idx], robot, normal0=n0[idx], **common,
                  **scale(idx), **extra)
        return r

    iters = np.zeros(n, dtype=int)
    resid = np.full(n, np.nan)
    active = valid.copy()
    r0 = lengths_at(np.flatnonzero(valid), p[valid]) if np.any(valid) else None
    f = np.full((n, 3), np.nan)
    phi = np.full((n, 2), np.nan)
    if r0 is not None:
        f[valid] = r0.total - lengths[valid]
        phi[valid] = np.stack([r0.curve.phi0, r0.curve.phi2], axis=1)
    resid = np.max(np.abs(f), axis=1)
    eye = np.eye(3)
    halvings = 0.5 ** np.arange(6)
    xconv = np.zeros(n, dtype=bool)
    for _ in range(max_iter):
        active &= np.isfinite(resid) & (resid > tol) & ~xconv
        idx = np.flatnonzero(active)
        if idx.size == 0:
            break
        k = idx.size
        # frozen-angle central differences: 6 evaluations stacked in one batch
        pts = (p[idx][None] + fd_step * np.concatenate([eye, -eye])[:, None, :]).reshape(-1, 3)
        rep = np.tile(idx, 6)
        rj = ph_ik(base[rep], bt[rep], pts, tangent[rep], robot, normal0=n0[rep],
                   phi0=np.tile(phi[idx, 0], 6), phi2=np.tile(phi[idx, 1], 6), **common,
                   **scale(rep))
        lj = rj.total.reshape(6, k, 3)
        jac = np.moveaxis((lj[:3] - lj[3:]) / (2.0 * fd_step), 0, -1)  # (k, 3 lengths, 3 coords)
        with np.errstate(invalid="ignore"):
            try:
                dp = -np.linalg.solve(jac, f[idx][..., None])[..., 0]
            except np.linalg.LinAlgError:
                dp = -np.einsum("kij,kj->ki", np.linalg.pinv(jac), f[idx])
        dp = np.where(np.isfinite(dp), dp, 0.0)
        norm = np.linalg.norm(dp, axis=1)
        small = norm <= xtol  # the tip is pinned to ~xtol: accept (the residual is noise)
        xconv[idx[small]] = True
        dp *= np.minimum(1.0, max_step / np.maximum(norm, 1e-300))[:, None]
        # full step first; backtracking (all halvings in one batch) only where it fails
        moved = np.zeros(k, dtype=bool)
        for scales, rows in ((halvings[:1], np.arange(k)), (halvings[1:], None)):
            if rows is None:
                rows = np.flatnonzero(~moved)
                if rows.size == 0:
                    break
            ns, kr = scales.size, rows.size
            ids = idx[rows]
            trial = (p[ids][None] + scales[:, None, None] * dp[rows][None]).reshape(-1, 3)
            rep = np.tile(ids, ns)
            rt = ph_ik(base[rep], bt[rep], trial, tangent[rep], robot, normal0=n0[rep], **common,
                       **scale(rep))
            ft = (rt.total - lengths[rep]).reshape(ns, kr, 3)
            rn = np.max(np.abs(ft), axis=2)
            rn = np.where(np.isfinite(rn), rn, np.inf)
            better = rn < resid[ids][None]
            ok = better.any(axis=0)
            sel = better.argmax(axis=0)[ok]
            cols = np.flatnonzero(ok)
            upd = ids[ok]
            phis = np.stack([rt.curve.phi0, rt.curve.phi2], axis=1).reshape(ns, kr, 2)
            p[upd] = trial.reshape(ns, kr, 3)[sel, cols]
            f[upd] = ft[sel, cols]
            phi[upd] = phis[sel, cols]
            resid[upd] = rn[sel, cols]
            moved[rows[ok]] = True
        iters[idx] += 1
        xconv[idx[~moved]] = True  # no decrease possible: at the evaluation noise floor
    converged = valid & ((resid <= tol) | (xconv & (resid <= 1e3 * tol)))
    status = np.where(~valid, "invalid-input", np.where(converged, "ok", "not-converged"))
    n_bad = int(np.count_nonzero(valid & ~converged))
    if n_bad:
        warnings.warn(
            f"ph_fk: {n_bad} of {n} frames did not converge (status 'not-converged').",
            ConvergenceWarning,
            stacklevel=2,
        )
    return PHFKResult(
        tip=np.where(valid[:, None], p, np.nan),
        residual=np.where(valid, resid, np.nan),
        iterations=iters,
        converged=converged,
        status=status.astype(str),
    )
