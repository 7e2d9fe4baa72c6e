"""The PH-FKM's iteration (:mod:`phshape.kinematics.ph_forward`): per-frame Newton /
Gauss-Newton and the trajectory smoother, on a
:class:`~phshape.kinematics.ph_forward_model.LengthModel`.

* :func:`solve_frames`: Newton on ``L1..L3`` (3 rows) or Gauss-Newton least squares on the six
  lengths (6 rows) for all valid frames at once, from the descent's angles, with a line search
  on tracked angles and the check against the global angle search at the end (up to
  ``_ROUNDS`` rounds); the iterate is a :class:`FrameState`.
* :func:`sequential_start`: the per-frame solutions along a time series, warm-started block by
  block.
* :func:`smooth_trajectory`: Gauss-Newton on the joint trajectory problem (the
  white-noise-acceleration prior of :mod:`phshape.kinematics.trajectory_prior`).

Every tolerance here (``_REUSE``, ``_COARSE_RESIDUAL``, ``_TRACK_FAR``, ``_NEAR``...) is
explained in :mod:`phshape.kinematics.ph_forward`'s module docstring. Millimetres, radians,
seconds; arrays batch first.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import spsolve

from phshape.arrays import as_params
from phshape.errors import InputError
from phshape.kinematics.ph_forward_model import TRACK_LAST
from phshape.kinematics.trajectory_prior import acceleration_operator, choose_accel

__all__ = ["FrameState", "solve_frames", "sequential_start", "smooth_trajectory",
           "DEFAULT_NOISE_MM", "DEFAULT_ACCEL_MM_S2"]

#: Potentiometer noise (mm, one standard deviation) of the CBHA's string potentiometers.
DEFAULT_NOISE_MM = 0.2
#: A fixed tip acceleration scale of the trajectory prior (mm/s^2, about 0.2 g): the scale before
#: the evidence rule chose it per take (pass it as ``accel_mm_s2`` to reproduce such results).
DEFAULT_ACCEL_MM_S2 = 2000.0

_NEAR = 1.0       # mm: an evaluated Jacobian this close to the solution gives cond_sv_min
_TRACK_FAR = 1e-4    # rad: the last tracking step for Newton on L1..L3 far from its root
_COARSE_RESIDUAL = 0.05  # mm: the coarse Jacobian and _TRACK_FAR above this residual
_SAME_ANGLES = 1e-8  # rad: tracked and searched angles agree (both polished to POLISH_TOL)
_ROUNDS = 3       # solve / check against the global angle search rounds
_REUSE = 1e-6     # mm: below this residual Newton (3 lengths) keeps its last Jacobian


# --------------------------------------------------------------------------------------------
# Per-frame Newton / Gauss-Newton
# --------------------------------------------------------------------------------------------


@dataclass
class FrameState:
    """Mutable per-frame iterate of :func:`solve_frames`."""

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
    last = np.where(far_off, _TRACK_FAR, TRACK_LAST)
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


def solve_frames(model, meas, p0, valid, *, tol, xtol, max_iter, max_step):
    """Newton (3 lengths) or Gauss-Newton (6) from ``p0`` for all valid frames at once.

    Each iteration evaluates the analytic Jacobian (the angles' implicit derivative included)
    and tracks the min-energy angles along the step; a frame that meets the stopping rule on
    tracked angles is checked against the global angle search at its tip, and continues from the
    global angles where they differ (another basin became the minimum).
    """
    n, m = meas.shape
    st = FrameState(p=p0.copy(), f=np.full((n, m), np.nan), phi=np.full((n, 2), np.nan),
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


def smooth_trajectory(model, meas, st, rows, time, noise_mm, accel_mm_s2,
                      n_outer=3) -> float | None:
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


def sequential_start(model, meas, p0, valid, *, tol, xtol, max_iter, max_step):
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
        s = solve_frames(model, meas, p, mask, tol=tol, xtol=xtol, max_iter=max_iter,
                         max_step=max_step)
        out_p[rows] = s.p[rows]
        if st is None:
            st = s
        else:
            for name in ("p", "f", "phi", "cost", "jac", "jac_eval", "p_eval", "iters", "done",
                         "searched", "dphi"):
                getattr(st, name)[rows] = getattr(s, name)[rows]
    return st
