"""PCC-NR: the constant-curvature model's Newton inversion (the thesis's "Newton-Raphson" IKM
comparator, Singh 2017; thesis §2.4.2, docs/kinematics_math.md §2.5), for the CBHA's six tube lengths
(:func:`pcc_ik_nr`) and for N sections (:func:`pcc_ik_sections`).

Both solve, for all frames at once, ``min |q - q_ref|`` subject to the tip equations by the
null-space SQP of ``_solve_batch``, on the forward maps of :mod:`phshape.kinematics.cc` (whose
module docstring states the conventions: arc parameters, tube angles, the no-twist transform).

* PCC-NR (:func:`pcc_ik_sections`): the tip position (optionally + direction) by the same
  null-space SQP as the CBHA's, over the 3N arc parameters; the solution nearest the straight
  pose in the table's lengths (``min |L - L_straight|``). **Length bounds** (``[min, max]`` per
  section, for every column of that section): a solution with every length inside is returned as
  is; otherwise the frame is re-solved with the bounds as linear constraints (SLSQP): if the
  target is reachable within the bounds (tip error <= ``reach_tol``) the in-bounds solution
  nearest the straight pose is returned with status ``"ok"``; if not, the **closest feasible
  pose** (the in-bounds lengths whose tip is nearest the target) with status ``"bounded"``. The
  returned lengths are always inside the bounds; ``at_bound`` says which frames touch one.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
from scipy.optimize import linprog, minimize

from phshape.arrays import as_points
from phshape.errors import ConvergenceWarning, InputError
from phshape.kinematics.cc import (
    ArcChain,
    PCCMap,
    arc_length_matrix,
    as_q,
    straight_arcs,
    straight_q,
)
from phshape.kinematics.tubes import ArmGeometry, as_arm, as_robot

__all__ = [
    "PCCIKResult",
    "PCCSectionsIKResult",
    "column_bounds",
    "orthonormal_pair",
    "pcc_ik_nr",
    "pcc_ik_sections",
    "unit_tangents",
]


@dataclass(frozen=True)
class PCCIKResult:
    """Per-frame result of :func:`pcc_ik_nr` (all arrays have the batch axis first).

    Attributes
    ----------
    q : ndarray, shape (n_frames, 6)
        Section lengths ``(l1, l2, l3, l1', l2', l3')`` (NaN for invalid frames).
    tip : ndarray, shape (n_frames, 3)
        FK tip of ``q``.
    position_error : ndarray, shape (n_frames,)
        ``|tip - target|`` (mm).
    residual : ndarray, shape (n_frames,)
        Norm of the full residual (position mm, plus ``direction_weight`` × direction terms).
    iterations : ndarray of int, shape (n_frames,)
    converged : ndarray of bool, shape (n_frames,)
        Residual below ``tol``.
    status : ndarray of str, shape (n_frames,)
        ``"ok"``, ``"not-converged"`` or ``"invalid-input"``.
    """

    q: np.ndarray
    tip: np.ndarray
    position_error: np.ndarray
    residual: np.ndarray
    iterations: np.ndarray
    converged: np.ndarray
    status: np.ndarray

    @property
    def total(self) -> np.ndarray:
        """Total tube lengths ``L_i = l_i + l_i'`` (base -> tip), shape (n_frames, 3)."""
        return self.q[:, :3] + self.q[:, 3:]

    @property
    def section1(self) -> np.ndarray:
        """Section-1 tube lengths ``l_i`` (base -> junction), shape (n_frames, 3)."""
        return self.q[:, :3]

    @property
    def success(self) -> np.ndarray:
        """Alias of ``converged``."""
        return self.converged


def orthonormal_pair(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors completing unit ``t`` (n, 3) to an orthonormal basis."""
    helper = np.where(
        (np.abs(t[:, 0]) < 0.9)[:, None], np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])
    )
    a = np.cross(t, helper)
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    return a, np.cross(t, a)


class _Residual:
    """Stacked residual ``e(q)``: tip position (3), then 2 weighted tangent terms if given."""

    def __init__(self, fk: PCCMap, tip, tangent, weight: float) -> None:
        self.fk, self.tip, self.weight = fk, tip, weight
        self.mode = "position" if tangent is None else "tangent"
        if tangent is not None:
            self.a, self.b = orthonormal_pair(tangent)
            self.t = tangent
        self.m = 3 if tangent is None else 5

    def subset(self, idx: np.ndarray) -> _Residual:
        new = object.__new__(_Residual)
        new.__dict__.update(self.__dict__)
        new.tip = self.tip[idx]
        if self.mode == "tangent":
            new.a, new.b, new.t = self.a[idx], self.b[idx], self.t[idx]
        return new

    def __call__(self, q: np.ndarray) -> np.ndarray:
        """``q`` shape (..., n, p) -> residual (..., n, m)."""
        tip, rot, _ = self.fk(q)
        e = tip - self.tip
        if self.mode == "position":
            return e
        t = rot[..., :, 2]
        # 2 tan(alpha/2) times the error direction, in the plane normal to the target tangent
        # (alpha = angle to t*): ≈ alpha near t*, zero only at t = t* (the plain projection
        # (t·a, t·b) also vanishes at t = -t*, a spurious root Newton finds from far poses).
        cos = np.einsum("...i,...i->...", t, self.t)
        scale = 2.0 / np.maximum(1.0 + cos, 1e-6)
        extra = scale[..., None] * np.stack(
            [np.einsum("...i,...i->...", t, self.a), np.einsum("...i,...i->...", t, self.b)],
            axis=-1,
        )
        return np.concatenate([e, self.weight * extra], axis=-1)


def _solve_batch(res: _Residual, q0, q_ref, *, tol, step_tol, max_iter, damping, max_step, fd_step):
    """Null-space SQP for ``min ½|q - q_ref|²`` subject to ``e(q) = 0``, all frames at once.

    Per iteration (Nocedal & Wright, *Numerical Optimization*, §18.1 null-space method):

    * ``J = U S Vᵀ`` (batched SVD, central-difference Jacobian: 12 FK evaluations in one call);
      range basis ``Y`` = first ``m`` columns of ``V``, null basis ``Z`` = the other ``p - m``
      (``p`` unknowns: 6 for the CBHA's ``q``, ``3N`` for :func:`pcc_ik_sections`).
    * normal step ``dn = -J⁺ e`` with the damped pseudo-inverse ``s / (s² + mu)``
      (``mu = damping * max(s)²``; Levenberg-Marquardt style, safe near singular poses);
    * multipliers ``lam = -(JJᵀ)⁻¹ J (q - q_ref)``; reduced Hessian
      ``W = I + Σ_i lam_i Zᵀ ∇²e_i Z`` from second differences of ``e`` along ``Z``
      (eigenvalues floored at 0.05 so the step always descends);
    * tangent step ``dt = -Z W⁻¹ Zᵀ (q - q_ref + dn)``; the step ``dn + dt`` is capped at
      ``max_step`` and halved until the exact-penalty merit ``½|q - q_ref|² + rho |e|``
      (``rho = 2|lam| + 1``) decreases.

    The fixed point solves ``e = 0`` with ``q - q_ref`` normal to the solution set: the solution
    locally nearest ``q_ref``. Without the reduced Hessian (a plain projected pull) the iteration
    stalls on the curved solution set, which is why the curvature term is there.
    """
    n = q0.shape[0]
    m = res.m
    p_dim = q0.shape[1]
    k = p_dim - m
    q = q0.copy()
    iters = np.zeros(n, dtype=int)
    e = res(q[None])[0]
    enorm = np.linalg.norm(e, axis=1)
    active = np.ones(n, dtype=bool)
    eye_p = np.eye(p_dim)
    alphas = 0.5 ** np.arange(8)
    h2 = 1e-3  # second-difference step (mm): truncation ~h², round-off ~eps |e| / h²
    for _ in range(max_iter):
        idx = np.flatnonzero(active)
        if idx.size == 0:
            break
        sub = res.subset(idx)
        qa, ea, ref = q[idx], e[idx], q_ref[idx]
        pert = fd_step * eye_p[:, None, :]
        f = sub(np.concatenate([qa[None] + pert, qa[None] - pert], axis=0))  # (12, K, m)
        jac = np.moveaxis((f[:p_dim] - f[p_dim:]) / (2.0 * fd_step), 0, -1)  # (K, m, p)
        u, s, vt = np.linalg.svd(jac)  # u (K, m, m), s (K, m), vt (K, p, p)
        mu = damping * s[:, :1] ** 2 + 1e-300
        ue = np.einsum("kji,kj->ki", u, ea)  # Uᵀ e
        dn = -np.einsum("kji,kj->ki", vt[:, :m, :], ue * s / (s * s + mu))
        z = qa - ref
        # multipliers from stationarity (q - q_ref) + Jᵀ lam = 0 (least squares)
        vz = np.einsum("kji,ki->kj", vt[:, :m, :], z)
        lam = -np.einsum("kij,kj->ki", u, vz * s / (s * s + mu))
        dq = dn
        if k > 0:
            zb = np.swapaxes(vt[:, m:, :], 1, 2)  # (K, 6, k) null basis
            # second differences of e along the null basis: W = I + Σ lam_i Zᵀ ∇²e_i Z
            dirs = []
            pairs = [(i, j) for i in range(k) for j in range(i + 1, k)]
            for i in range(k):
                dirs += [zb[:, :, i], -zb[:, :, i]]
            for i, j in pairs:
                a_, b_ = zb[:, :, i], zb[:, :, j]
                dirs += [a_ + b_, a_ - b_, -a_ + b_, -a_ - b_]
            fe = sub(qa[None] + h2 * np.stack(dirs))  # (n_dirs, K, m)
            hess = np.empty((idx.size, k, k, m))
            for i in range(k):
                hess[:, i, i] = (fe[2 * i] - 2.0 * ea + fe[2 * i + 1]) / h2**2
            base = 2 * k
            for p, (i, j) in enumerate(pairs):
                g = fe[base + 4 * p: base + 4 * p + 4]
                hess[:, i, j] = hess[:, j, i] = (g[0] - g[1] - g[2] + g[3]) / (4.0 * h2**2)
            w = np.eye(k) + np.einsum("kabm,km->kab", hess, lam)
            wv, wq = np.linalg.eigh(w)
            wv = np.maximum(wv, 0.05)
            grad = np.einsum("kia,ki->ka", zb, z + dn)
            p_t = -np.einsum("kab,kb->ka", wq, np.einsum("kba,kb->ka", wq, grad) / wv)
            dq = dn + np.einsum("kia,ka->ki", zb, p_t)
        norm = np.linalg.norm(dq, axis=1)
        dq *= np.minimum(1.0, max_step / np.maximum(norm, 1e-300))[:, None]
        trial = qa[None] + alphas[:, None, None] * dq[None]
        et = sub(trial)  # (n_alpha, K, m)
        tn = np.linalg.norm(et, axis=2)
        rho = 2.0 * np.linalg.norm(lam, axis=1) + 1.0
        merit0 = 0.5 * np.sum(z * z, axis=1) + rho * enorm[idx]
        dev = trial - ref[None]
        merit = 0.5 * np.sum(dev * dev, axis=2) + rho[None] * tn
        ok = merit <= merit0[None] - 1e-12 * np.abs(merit0[None])
        first = np.where(ok.any(axis=0), ok.argmax(axis=0), np.argmin(merit, axis=0))
        cols = np.arange(idx.size)
        q[idx] = trial[first, cols]
        e[idx] = et[first, cols]
        enorm[idx] = tn[first, cols]
        iters[idx] += 1
        moved = alphas[first] * np.linalg.norm(dq, axis=1)
        done = (enorm[idx] <= tol) & (moved <= step_tol)
        active[idx[done]] = False
    return q, e, enorm, iters


def unit_tangents(tip_tangent, n: int, valid: np.ndarray):
    """Unit tip tangents (n, 3) or None, and ``valid`` without frames whose tangent is unusable
    (non-finite or zero; those get +z so the batch stays finite)."""
    if tip_tangent is None:
        return None, valid
    tangent = as_points(tip_tangent, "tip_tangent", n_frames=n, allow_nan=True)
    norm = np.linalg.norm(tangent, axis=1)
    valid = valid & np.isfinite(norm) & (norm > 1e-12)
    safe = np.where(valid, norm, 1.0)[:, None]
    return np.where(valid[:, None], tangent / safe, np.array([0.0, 0.0, 1.0])), valid


def pcc_ik_nr(
    tip,
    tip_tangent=None,
    q0=None,
    *,
    robot,
    warm_start: str = "straight",
    q_ref="straight",
    direction_weight: float = 100.0,
    tol: float = 1e-9,
    step_tol: float = 1e-7,
    max_iter: int = 60,
    damping: float = 1e-9,
    max_step: float = 30.0,
    fd_step: float = 1e-5,
) -> PCCIKResult:
    """Six tube lengths reaching a tip position (optionally + tip direction), PCC model.

    The PCC-NR comparator (thesis §2.4.2: Newton inversion of eqs. 2.1-2.3; docs/kinematics_math.md §2.5),
    solved over all frames at once by a damped Gauss-Newton / null-space SQP iteration with
    central-difference Jacobians (see ``_solve_batch``).

    Regularisation: 6 unknowns against 3 (position) or 5 (+ tangent) equations. The returned
    ``q`` is the solution locally nearest ``q_ref`` (Euclidean in mm): ``min |q - q_ref|²``
    subject to the tip equations, solved exactly (KKT to round-off), so the answer depends on the
    target and ``q_ref`` only, not on the initial guess. ``q_ref="straight"`` (default) is the
    equal-length straight pose at nominal section lengths; ``"initial"`` is each frame's initial
    guess (with ``warm_start="sequential"``: the previous frame's solution).

    Note: the Jacobian of the full tip pose (position + rotation) of the two-section no-twist
    PCC model has rank 5 in ``q`` (observed numerically: smallest singular value ~1e-10 against
    ~1 at random poses), i.e. the tip's twist about its tangent follows from position and
    tangent; so a full tip rotation is not offered, and with the tangent one redundant direction
    remains, resolved by ``q_ref``. "Nearest" is local: on 2 x 6,314 random CBHA-like poses
    (±20 mm per tube) the solution from the straight start was never farther from ``q_ref``
    than the generating ``q``, but a far-away target may have several KKT points.

    Parameters
    ----------
    tip : array_like, shape (n_frames, 3)
        Target tip position in the base frame (mm). Non-finite frames get status
        ``"invalid-input"`` (and NaN lengths).
    tip_tangent : array_like, shape (n_frames, 3), optional
        Target tip tangent (normalised here); adds 2 equations.
    q0 : array_like, shape (n_frames, 6) or (6,), optional
        Initial guess; default the straight pose (sequentially: for the first frame only).
    robot : RobotGeometry or config mapping
    warm_start : {"straight", "sequential"}
        Start every frame from ``q0`` (one vectorised solve), or each frame from the previous
        frame's solution (a per-frame loop: serial, slower).
    q_ref : {"straight", "initial"} or array_like, shape (n_frames, 6) or (6,)
        Regularisation reference (see above).
    direction_weight : float
        mm per unit of tangent error in the residual.
    tol : float
        Convergence threshold on the residual norm (mm).
    step_tol, max_iter, damping, max_step, fd_step : float, int
        Stop when converged and the step is below ``step_tol`` (mm); damping
        ``mu = damping * s_max²`` of the pseudo-inverse; steps capped at ``max_step`` mm;
        central-difference step (mm).

    Returns
    -------
    PCCIKResult
    """
    robot = as_robot(robot)
    if warm_start not in ("straight", "sequential"):
        raise InputError(f"`warm_start` must be 'straight' or 'sequential', got {warm_start!r}.")
    tip = as_points(tip, "tip", allow_nan=True)
    n = tip.shape[0]
    valid = np.all(np.isfinite(tip), axis=1)
    tangent, valid = unit_tangents(tip_tangent, n, valid)
    straight = straight_q(robot)
    q_init = np.repeat(straight[None], n, 0) if q0 is None else as_q(q0, "q0", n).copy()
    if isinstance(q_ref, str):
        if q_ref not in ("straight", "initial"):
            raise InputError(f"`q_ref` must be 'straight', 'initial' or an array, got {q_ref!r}.")
        ref = np.repeat(straight[None], n, 0) if q_ref == "straight" else None
    else:
        ref = as_q(q_ref, "q_ref", n).copy()
    target = np.where(valid[:, None], tip, 0.0)
    res = _Residual(PCCMap(robot), target, tangent, float(direction_weight))
    opts = dict(tol=tol, step_tol=step_tol, max_iter=max_iter, damping=damping,
                max_step=max_step, fd_step=fd_step)

    if warm_start == "straight":
        q, e, enorm, iters = _solve_batch(res, q_init, q_init if ref is None else ref, **opts)
    else:
        q = np.full((n, 6), np.nan)
        enorm = np.full(n, np.nan)
        iters = np.zeros(n, dtype=int)
        guess = q_init[0]
        for k in range(n):  # a sequential warm start is inherently serial
            if not valid[k]:
                continue
            sub = res.subset(np.array([k]))
            start = guess[None]
            qk, _, nk, ik = _solve_batch(
                sub, start, start if ref is None else ref[k:k + 1], **opts
            )
            q[k], enorm[k], iters[k] = qk[0], nk[0], ik[0]
            if nk[0] <= tol:
                guess = qk[0]

    converged = valid & (enorm <= tol)
    q = np.where(valid[:, None], q, np.nan)
    tip_fk = res.fk(q)[0]
    status = np.where(~valid, "invalid-input", np.where(converged, "ok", "not-converged"))
    n_bad = int(np.count_nonzero(valid & ~converged))
    if n_bad:
        warnings.warn(
            f"pcc_ik_nr: {n_bad} of {n} frames did not converge (status 'not-converged').",
            ConvergenceWarning,
            stacklevel=2,
        )
    return PCCIKResult(
        q=q,
        tip=tip_fk,
        position_error=np.where(valid, np.linalg.norm(tip_fk - tip, axis=1), np.nan),
        residual=np.where(valid, enorm, np.nan),
        iterations=iters,
        converged=converged,
        status=status.astype(str),
    )


# --------------------------------------------------------------------------------------------
# N sections
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class PCCSectionsIKResult:
    """Per-frame result of :func:`pcc_ik_sections` (batch axis first).

    Attributes
    ----------
    lengths : ndarray, shape (n_frames, n_columns)
        ``L{k}_{a}`` in ``columns`` order (mm), inside the length bounds; NaN for invalid frames.
    columns : tuple of str
    arcs : ndarray, shape (n_frames, 3N)
    tip : ndarray, shape (n_frames, 3)
        FK tip of the returned lengths.
    position_error : ndarray, shape (n_frames,)
        ``|tip - target|`` (mm).
    residual : ndarray, shape (n_frames,)
        Norm of the full residual (position, plus weighted direction terms).
    iterations : ndarray of int, shape (n_frames,)
        SQP iterations (the bounded re-solve's are not counted).
    converged : ndarray of bool, shape (n_frames,)
        The target is reached (status ``"ok"``).
    at_bound : ndarray of bool, shape (n_frames,)
        Some length is at its bound (within 1e-6 mm).
    status : ndarray of str, shape (n_frames,)
        ``"ok"``, ``"bounded"`` (the target needs lengths outside the bounds: closest feasible
        pose), ``"not-converged"`` or ``"invalid-input"``.
    """

    lengths: np.ndarray
    columns: tuple[str, ...]
    arcs: np.ndarray
    tip: np.ndarray
    position_error: np.ndarray
    residual: np.ndarray
    iterations: np.ndarray
    converged: np.ndarray
    at_bound: np.ndarray
    status: np.ndarray

    @property
    def success(self) -> np.ndarray:
        """Alias of ``converged``."""
        return self.converged


#: Bounded re-solve: constraints are imposed this far inside the bounds (mm), so the returned
#: lengths are inside them despite round-off.
_BOUND_MARGIN = 1e-9


def column_bounds(arm: ArmGeometry) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper length bound (mm) of every ``L{k}_{a}`` column (n_columns,) each, from
    ``arm.length_bounds`` per section; ``-inf``/``inf`` without bounds."""
    n_cols = len(arm.columns)
    if arm.length_bounds is None:
        return np.full(n_cols, -np.inf), np.full(n_cols, np.inf)
    b = np.asarray(arm.length_bounds, dtype=float)[arm.column_section]
    return b[:, 0], b[:, 1]


def _frame_jacobian(res: _Residual, x: np.ndarray, coords: np.ndarray, step: float):
    """Residual (m,) and its central-difference Jacobian (m, p) at one frame's ``x`` (p,)."""
    p = x.size
    pert = step * np.eye(p)
    y = np.concatenate([x[None], x[None] + pert, x[None] - pert]) @ coords.T  # (2p+1, p)
    f = res(y[:, None, :])[:, 0, :]  # (2p+1, m)
    return f[0], ((f[1:p + 1] - f[p + 1:]) / (2.0 * step)).T


def _interior_point(amat, lo, hi) -> np.ndarray:
    """Arc parameters whose lengths are deepest inside the bounds (Chebyshev-style, by linprog)."""
    p = amat.shape[1]
    cost = np.zeros(p + 1)
    cost[-1] = -1.0  # maximise the slack t: lo + t <= A x <= hi - t
    a_ub = np.block([[-amat, np.ones((amat.shape[0], 1))], [amat, np.ones((amat.shape[0], 1))]])
    b_ub = np.concatenate([-lo, hi])
    sol = linprog(cost, A_ub=a_ub, b_ub=b_ub, bounds=[(None, None)] * p + [(0, None)])
    if not sol.success or sol.x[-1] <= 0:
        raise InputError("the actuator length bounds admit no pose of the constant-curvature "
                         "model (they contradict each other through the shared sections).")
    return sol.x[:p]


def _into_bounds(x, amat, lo, hi, interior):
    """Move ``x`` toward ``interior`` just far enough that every length is inside the bounds.

    The feasible set is convex and ``interior`` strictly inside, so the segment enters it; used
    to remove the ~1e-5 mm constraint violations SLSQP leaves.
    """
    g = np.concatenate([amat @ x - lo, hi - amat @ x])
    g_int = np.concatenate([amat @ interior - lo, hi - amat @ interior])
    bad = g < 0
    if not np.any(bad):
        return x
    t = np.max(-g[bad] / (g_int[bad] - g[bad]))
    return x + min(1.0, t * (1 + 1e-9) + 1e-12) * (interior - x)


def _bounded_frame(res: _Residual, coords, amat, lo, hi, x_start, x_ref, interior, *, reach_tol,
                   fd_step):
    """One frame under the length bounds: (x, reached) by SLSQP in two stages (module docstring)."""
    flo, fhi = np.isfinite(lo), np.isfinite(hi)
    a_lo, a_hi = amat[flo], amat[fhi]
    inside = [{"type": "ineq", "fun": lambda x: a_lo @ x - (lo[flo] + _BOUND_MARGIN),
               "jac": lambda x: a_lo},
              {"type": "ineq", "fun": lambda x: (hi[fhi] - _BOUND_MARGIN) - a_hi @ x,
               "jac": lambda x: -a_hi}]

    # the objective scaled to O(1) at the start: SLSQP's line search stalls on 1e4 mm² values
    scale = max(1.0, float(np.sum(_frame_jacobian(res, x_ref, coords, fd_step)[0] ** 2)))

    def closeness(x):
        e, j = _frame_jacobian(res, x, coords, fd_step)
        return 0.5 * float(e @ e) / scale, j.T @ e / scale

    opts = {"ftol": 1e-16, "maxiter": 300}
    # two starts: the straight pose (or the deepest in-bounds one) and the unbounded solution
    # pulled into the bounds; keep the better
    start = x_ref if np.all(amat @ x_ref >= lo) and np.all(amat @ x_ref <= hi) else interior
    best = None
    for x0 in (start, _into_bounds(x_start, amat, lo, hi, interior)):
        s1 = minimize(closeness, x0, jac=True, method="SLSQP", constraints=inside, options=opts)
        xc = _into_bounds(s1.x, amat, lo, hi, interior)
        ec = np.linalg.norm(_frame_jacobian(res, xc, coords, fd_step)[0])
        if best is None or ec < best[1]:
            best = (xc, ec)
    x1, e1 = best
    if e1 > reach_tol:
        return x1, False
    # reachable within the bounds: the in-bounds solution nearest the straight pose
    w = amat.T @ amat
    reach = {"type": "eq", "fun": lambda x: _frame_jacobian(res, x, coords, fd_step)[0],
             "jac": lambda x: _frame_jacobian(res, x, coords, fd_step)[1]}
    s2 = minimize(lambda x: (0.5 * float((x - x_ref) @ w @ (x - x_ref)), w @ (x - x_ref)), x1,
                  jac=True, method="SLSQP", constraints=[*inside, reach], options=opts)
    x2 = _into_bounds(s2.x, amat, lo, hi, interior)
    ok2 = (np.all(amat @ x2 >= lo) and np.all(amat @ x2 <= hi)
           and np.linalg.norm(_frame_jacobian(res, x2, coords, fd_step)[0]) <= reach_tol)
    return (x2 if ok2 else x1), True


def pcc_ik_sections(
    tip,
    tip_tangent=None,
    *,
    arm,
    warm_start: str = "straight",
    q_ref: str = "straight",
    direction_weight: float = 100.0,
    tol: float = 1e-9,
    step_tol: float = 1e-7,
    max_iter: int = 60,
    damping: float = 1e-9,
    max_step: float = 30.0,
    fd_step: float = 1e-5,
    reach_tol: float = 1e-6,
) -> PCCSectionsIKResult:
    """PCC-NR for N constant-curvature sections: every ``L{k}_{a}`` reaching a tip (+ direction).

    See the module docstring (its "PCC-NR" item): the null-space SQP of :func:`pcc_ik_nr` over the
    arc parameters in coordinates where the Euclidean distance is ``|L - L_ref|`` (mm of the
    table's lengths), then the bounded re-solve for frames whose lengths leave
    ``arm.length_bounds``.

    Parameters
    ----------
    tip : array_like, shape (n_frames, 3)
        Target tip in the base frame (mm); non-finite rows get ``"invalid-input"``.
    tip_tangent : array_like, shape (n_frames, 3), optional
        Target tip direction (2 more equations).
    arm : ArmGeometry or config
    warm_start : {"straight", "sequential"}
        As :func:`pcc_ik_nr`.
    q_ref : {"straight", "initial"}
        Regularisation reference: the straight pose, or each frame's start.
    direction_weight, tol, step_tol, max_iter, damping, max_step, fd_step :
        As :func:`pcc_ik_nr` (mm).
    reach_tol : float
        Tip residual (mm) below which a frame solved under active bounds counts as reached.

    Returns
    -------
    PCCSectionsIKResult
    """
    arm = as_arm(arm)
    if warm_start not in ("straight", "sequential"):
        raise InputError(f"`warm_start` must be 'straight' or 'sequential', got {warm_start!r}.")
    if q_ref not in ("straight", "initial"):
        raise InputError(f"`q_ref` must be 'straight' or 'initial', got {q_ref!r}.")
    tip = as_points(tip, "tip", allow_nan=True)
    n = tip.shape[0]
    valid = np.all(np.isfinite(tip), axis=1)
    tangent, valid = unit_tangents(tip_tangent, n, valid)
    amat = arc_length_matrix(arm)
    coords = np.linalg.qr(amat, mode="r")  # |coords (x - x')| = |A (x - x')|
    x_ref = straight_arcs(arm)
    y_ref = coords @ x_ref
    res = _Residual(ArcChain(arm.n_sections, coords), np.where(valid[:, None], tip, 0.0),
                    tangent, float(direction_weight))
    opts = dict(tol=tol, step_tol=step_tol, max_iter=max_iter, damping=damping,
                max_step=max_step, fd_step=fd_step)
    p = y_ref.size
    y0 = np.repeat(y_ref[None], n, 0)
    if warm_start == "straight":
        y, _, enorm, iters = _solve_batch(res, y0, y0, **opts)
    else:
        y, enorm = np.full((n, p), np.nan), np.full(n, np.nan)
        iters = np.zeros(n, dtype=int)
        guess = y_ref
        for k in range(n):  # a sequential warm start is inherently serial
            if not valid[k]:
                continue
            start = guess[None]
            yk, _, nk, ik = _solve_batch(res.subset(np.array([k])), start,
                                         start if q_ref == "initial" else y_ref[None], **opts)
            y[k], enorm[k], iters[k] = yk[0], nk[0], ik[0]
            if nk[0] <= tol:
                guess = yk[0]
    x = y @ np.linalg.inv(coords).T
    lengths = x @ amat.T
    lo, hi = column_bounds(arm)
    converged = valid & (enorm <= tol)
    outside = valid & np.any((lengths < lo) | (lengths > hi) | ~np.isfinite(lengths), axis=1)
    status = np.where(~valid, "invalid-input", np.where(converged, "ok", "not-converged"))
    status = status.astype(object)
    redo = np.flatnonzero(outside | (valid & ~converged)) if arm.length_bounds else []
    interior = _interior_point(amat, lo, hi) if len(redo) else None
    if arm.length_bounds is not None:
        for k in redo:
            xk, reached = _bounded_frame(res.subset(np.array([k])), coords, amat, lo, hi,
                                         np.nan_to_num(x[k]), x_ref, interior,
                                         reach_tol=reach_tol, fd_step=fd_step)
            x[k] = xk
            status[k] = "ok" if reached else "bounded"
            converged[k] = reached
        lengths = x @ amat.T
    x = np.where(valid[:, None], x, np.nan)
    lengths = np.where(valid[:, None], lengths, np.nan)
    tip_fk = ArcChain(arm.n_sections)(np.nan_to_num(x))[0]
    tip_fk[~valid] = np.nan
    full = res(np.nan_to_num(x @ coords.T)[None])[0]
    at_bound = valid & np.any((lengths - lo <= 1e-6) | (hi - lengths <= 1e-6), axis=1)
    n_bad = int(np.count_nonzero(status == "not-converged"))
    n_bounded = int(np.count_nonzero(status == "bounded"))
    if n_bad or n_bounded:
        warnings.warn(
            f"pcc_ik_sections: of {n} frames {n_bad} did not converge and {n_bounded} need "
            "lengths outside the bounds (status 'bounded': closest feasible pose).",
            ConvergenceWarning, stacklevel=2)
    return PCCSectionsIKResult(
        lengths=lengths,
        columns=arm.columns,
        arcs=x,
        tip=tip_fk,
        position_error=np.where(valid, np.linalg.norm(tip_fk - tip, axis=1), np.nan),
        residual=np.where(valid, np.linalg.norm(full, axis=1), np.nan),
        iterations=iters,
        converged=converged,
        at_bound=at_bound,
        status=status.astype(str),
    )
