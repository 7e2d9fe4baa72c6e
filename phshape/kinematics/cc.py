"""Piecewise-constant-curvature (PCC) model of a two-section, three-tube arm (the CBHA).

This is the thesis's arc-geometry FKM (eqs. 2.1-2.3, after Escande 2015) written in the
convention-free vector form of KINEMATICS.md §2.2-2.4, plus its Newton inversion (the thesis's
"Newton-Raphson" IKM comparator, Singh 2017).

Conventions
-----------
* Millimetres and radians; arrays batch first: ``(n_frames, 3)``, ``(n_frames, 6)``,
  ``(n_frames, 3, 3)``, per-frame scalars ``(n_frames,)``.
* Section base frame: z = backbone tangent at the section's base; tube ``i`` runs parallel to the
  backbone at radius ``d`` and angle ``psi_i`` in the base x-y plane, from x toward y
  (``tube_angles_deg`` of the config; the CBHA's 90°, 210°, 330° is the Webster-Jones row of the
  KINEMATICS.md table). Arc parameters: centre-line length ``ell``, curvature ``kappa >= 0``,
  bending angle ``theta = kappa ell``, bending-plane angle ``phi`` = the direction in the base
  x-y plane **toward which** the section bends (its centre of curvature). ``phi = 0`` when straight.
* Tube lengths (KINEMATICS.md eq. 1): ``l_i = ell - theta d cos(psi_i - phi)``. With the bending
  vector ``u = theta (cos phi, sin phi)`` this is linear, ``l = M (ell, u_x, u_y)`` with rows
  ``M_i = (1, -d cos psi_i, -d sin psi_i)``; the inverse is ``M⁻¹`` for any non-degenerate
  layout (for three tubes 120° apart it is the vector form of §2.2,
  ``u = (2/(3d)) Σ (ell - l_i)(cos psi_i, sin psi_i)``, ``ell = mean(l)``).
* Section transform (§2.4, no-twist form (ii), ``R = Rz(phi) Ry(theta) Rz(-phi)``): rotation
  vector ``omega = (-u_y, u_x, 0)``, ``R = exp([omega]x)``, tip
  ``p = ell ((1 - cos theta)/theta² u_x, (1 - cos theta)/theta² u_y, sin theta/theta)``, with
  series for small ``theta`` (smooth in the lengths, no singularity at the straight pose).
* Sections are chained ``T = T1 T2`` with (ii), so section 2's tube angles are measured in the
  junction frame carried without twist (the CBHA's tubes are glued to the body). The thesis's
  eq. 2.2 rotation is form (ii) up to a sign typo in its (3,1) entry (it must be ``-cos phi
  sin theta``), and its eq. 2.1 ``phi = atan(√3 (l3 - l2) / (2 l1 - l2 - l3))`` is the vector
  form for the layout ψ = 180°, 60°, 300° (the table's 0°/120°/240° row mirrored in x) and, being
  an ``atan``, loses the quadrant; we use the configured layout and ``atan2`` instead.
* Six tube lengths ``q = (l1, l2, l3, l1', l2', l3')``: ``l_i`` is tube ``i``'s section-1 length
  (base -> junction), ``l_i'`` its section-2 length (junction -> tip). The potentiometers'
  **total** lengths ``L_i`` run base -> tip, so ``L_i = l_i + l_i'`` (:func:`q_from_lengths`,
  :func:`lengths_from_q`).
* Each section uses one radius ``d`` (``RobotGeometry.section_radii``): by default the mean of the
  linear base-to-tip taper over the section's nominal arc-length span.

N sections, 3 or more actuators each (:class:`~phshape.kinematics.tubes.ArmGeometry`)
------------------------------------------------------------------------------------------
* Arc parameters ``x = (ell_1, u_1x, u_1y, .., ell_N, u_Nx, u_Ny)`` (n_frames, 3N); sections
  chained with form (ii), so every actuator angle is measured in its section's base frame carried
  without twist from the arm's base.
* Actuator ``a`` of section ``k`` runs from the base to the end of section k, so its length (the
  table column ``L{k}_{a}``) is eq. (1) summed over the sections it passes:
  ``L_{k,a} = sum_{j<=k} (ell_j - d_j (u_jx cos psi_{k,a} + u_jy sin psi_{k,a}))``, linear in ``x``:
  ``L = A x`` (:func:`arc_length_matrix`).
* Arc FKM (:func:`arcs_from_lengths`): section by section, subtract from ``L_{k,a}`` the path
  through sections 1..k-1 at that actuator's angle and solve eq. (1) of section k for
  ``(ell_k, u_k)``: exactly with 3 actuators, by least squares with 4 or more (the residual
  ``|M_k x_k - l_k|`` is reported per section).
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

from phshape.arrays import as_params, as_points
from phshape.errors import ConvergenceWarning, InputError
from phshape.kinematics.tubes import ArmGeometry, RobotGeometry, as_arm, as_robot, layout_matrix

__all__ = [
    "ArcFKResult",
    "PCCSectionsIKResult",
    "arc_fk_sections",
    "arc_length_matrix",
    "arcs_from_lengths",
    "lengths_from_arcs",
    "pcc_fk_sections",
    "pcc_ik_sections",
    "pcc_ik_fit",
    "DIRECTION_WEIGHT_FIT",
    "straight_arcs",
    "section_arc_from_lengths",
    "lengths_from_arc",
    "arc_transform",
    "pcc_fk",
    "pcc_ik_nr",
    "PCCIKResult",
    "q_from_lengths",
    "lengths_from_q",
    "straight_q",
]

_SMALL_THETA2 = 1e-2  # theta < 0.1 rad: 4-term series, truncation < 1e-13 relative


def _angles(angles) -> np.ndarray:
    a = np.atleast_1d(np.asarray(angles, dtype=float))
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise InputError(f"`angles` must have shape (3,), got {a.shape}.")
    return a


def _ell_u(lengths: np.ndarray, radius: float, angles: np.ndarray):
    """Invert KINEMATICS.md eq. (1) linearly: ``(ell, u)`` from the three tube lengths."""
    sol = lengths @ np.linalg.inv(layout_matrix(float(radius), angles)).T
    return sol[..., 0], sol[..., 1:]


def section_arc_from_lengths(lengths, radius, angles) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Arc parameters of one constant-curvature section from its three tube lengths.

    Inverse of KINEMATICS.md eq. (1) (§2.2; thesis eq. 2.1 up to its layout): ``ell`` and the
    bending vector ``u = theta (cos phi, sin phi)`` solve ``l = M (ell, u)`` exactly.

    Parameters
    ----------
    lengths : array_like, shape (n_frames, 3)
        Tube lengths ``l_i`` of the section (mm).
    radius : float
        Tube offset ``d`` from the backbone (mm).
    angles : array_like, shape (3,)
        Tube angles ``psi_i`` (rad) in the section's base x-y plane.

    Returns
    -------
    ell : ndarray, shape (n_frames,)
        Centre-line length (mm).
    kappa : ndarray, shape (n_frames,)
        Curvature (1/mm), ``>= 0``.
    phi : ndarray, shape (n_frames,)
        Bending-plane angle (rad, toward the centre of curvature), in (-pi, pi]; 0 when straight.
    """
    lengths = as_points(lengths, "lengths")
    ell, u = _ell_u(lengths, _radius(radius), _angles(angles))
    theta = np.hypot(u[:, 0], u[:, 1])
    # a straight section has no bending plane: report 0 rather than the angle of round-off
    phi = np.where(theta > 1e-13, np.arctan2(u[:, 1], u[:, 0]), 0.0)
    return ell, theta / ell, phi


def lengths_from_arc(ell, kappa, phi, radius, angles) -> np.ndarray:
    """Tube lengths of one constant-curvature section, KINEMATICS.md eq. (1) (§2.3).

    Parameters
    ----------
    ell, kappa, phi : array_like, shape (n_frames,)
        Centre-line length (mm), curvature (1/mm), bending-plane angle (rad).
    radius : float
        Tube offset ``d`` (mm).
    angles : array_like, shape (3,)
        Tube angles ``psi_i`` (rad).

    Returns
    -------
    l : ndarray, shape (n_frames, 3)
        ``l_i = ell - kappa ell d cos(psi_i - phi)``.
    """
    ell = as_params(ell, "ell")
    kappa = as_params(kappa, "kappa", n_frames=ell.shape[0])
    phi = as_params(phi, "phi", n_frames=ell.shape[0])
    a = _angles(angles)
    theta = kappa * ell
    return ell[:, None] - _radius(radius) * theta[:, None] * np.cos(a[None, :] - phi[:, None])


def _radius(radius) -> float:
    r = float(radius)
    if not np.isfinite(r) or r <= 0:
        raise InputError(f"`radius` must be a positive length (mm), got {radius!r}.")
    return r


def _series(theta2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return ``a = sin(theta)/theta`` and ``b = (1 - cos theta)/theta²``, smooth at 0."""
    small = theta2 < _SMALL_THETA2
    x = np.where(small, theta2, 0.0)
    a_s = 1.0 - x / 6.0 * (1.0 - x / 20.0 * (1.0 - x / 42.0 * (1.0 - x / 72.0)))
    b_s = 0.5 * (1.0 - x / 12.0 * (1.0 - x / 30.0 * (1.0 - x / 56.0 * (1.0 - x / 90.0))))
    th2 = np.where(small, 1.0, theta2)
    th = np.sqrt(th2)
    a = np.where(small, a_s, np.sin(th) / th)
    b = np.where(small, b_s, (1.0 - np.cos(th)) / th2)
    return a, b


def _transform_u(ell: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Section tip position and rotation (KINEMATICS.md §2.4, form (ii)) from ``ell`` and ``u``."""
    ux, uy = u[..., 0], u[..., 1]
    a, b = _series(ux * ux + uy * uy)
    p = np.stack([ell * b * ux, ell * b * uy, ell * a], axis=-1)
    # R = I + a K + b K², K = [omega]x, omega = (-u_y, u_x, 0) (Rodrigues)
    zero = np.zeros_like(ux)
    k = np.stack(
        [
            np.stack([zero, zero, ux], axis=-1),
            np.stack([zero, zero, uy], axis=-1),
            np.stack([-ux, -uy, zero], axis=-1),
        ],
        axis=-2,
    )
    eye = np.broadcast_to(np.eye(3), k.shape)
    r = eye + a[..., None, None] * k + b[..., None, None] * (k @ k)
    return p, r


def arc_transform(ell, kappa, phi) -> tuple[np.ndarray, np.ndarray]:
    """Robot-independent map of one constant-curvature arc (KINEMATICS.md §2.4; thesis eq. 2.2).

    Parameters
    ----------
    ell, kappa, phi : array_like, shape (n_frames,)

    Returns
    -------
    p : ndarray, shape (n_frames, 3)
        ``[cos phi (1 - cos theta)/kappa, sin phi (1 - cos theta)/kappa, sin theta/kappa]``.
    R : ndarray, shape (n_frames, 3, 3)
        No-twist rotation ``Rz(phi) Ry(theta) Rz(-phi)``, form (ii).
    """
    ell = as_params(ell, "ell")
    kappa = as_params(kappa, "kappa", n_frames=ell.shape[0])
    phi = as_params(phi, "phi", n_frames=ell.shape[0])
    theta = kappa * ell
    u = np.stack([theta * np.cos(phi), theta * np.sin(phi)], axis=-1)
    return _transform_u(ell, u)


def q_from_lengths(total, section1) -> np.ndarray:
    """Six section lengths ``q`` from potentiometer totals ``L`` (base->tip) and ``l`` (base->junction).

    Parameters
    ----------
    total, section1 : array_like, shape (n_frames, 3)

    Returns
    -------
    q : ndarray, shape (n_frames, 6)
        ``(l1, l2, l3, L1 - l1, L2 - l2, L3 - l3)``.
    """
    total = as_points(total, "total")
    section1 = as_points(section1, "section1", n_frames=total.shape[0])
    return np.concatenate([section1, total - section1], axis=1)


def lengths_from_q(q) -> tuple[np.ndarray, np.ndarray]:
    """Potentiometer totals ``L`` (n_frames, 3) and section-1 lengths ``l`` (n_frames, 3) from ``q``."""
    q = _as_q(q, "q")
    return q[:, :3] + q[:, 3:], q[:, :3].copy()


def straight_q(robot) -> np.ndarray:
    """Return the straight pose at nominal section lengths, shape (6,)."""
    robot = as_robot(robot)
    s1, s2 = robot.section_lengths
    return np.array([s1, s1, s1, s2, s2, s2])


def _as_q(q, name: str, n_frames: int | None = None, allow_nan: bool = False) -> np.ndarray:
    try:
        arr = np.asarray(q, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InputError(f"`{name}` must be numeric, got {q!r}") from exc
    if arr.ndim == 1:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != 6:
        raise InputError(f"`{name}` must have shape (n_frames, 6), got {np.shape(q)}.")
    if n_frames is not None and arr.shape[0] != n_frames:
        if arr.shape[0] != 1:
            raise InputError(f"`{name}` must have shape ({n_frames}, 6), got {arr.shape}.")
        arr = np.broadcast_to(arr, (n_frames, 6))
    if not allow_nan and not np.all(np.isfinite(arr)):
        raise InputError(f"`{name}` contains NaN or infinite values.")
    return np.ascontiguousarray(arr)


class _PCC:
    """Precomputed two-section map ``q -> (tip, R, junction)`` for one robot (no validation)."""

    def __init__(self, robot: RobotGeometry) -> None:
        d1, d2 = robot.section_radii
        a = robot.angles
        self.inv1 = np.linalg.inv(layout_matrix(d1, a)).T
        self.inv2 = np.linalg.inv(layout_matrix(d2, a)).T

    def __call__(self, q: np.ndarray):
        s1 = q[..., :3] @ self.inv1
        s2 = q[..., 3:] @ self.inv2
        p1, r1 = _transform_u(s1[..., 0], s1[..., 1:])
        p2, r2 = _transform_u(s2[..., 0], s2[..., 1:])
        tip = p1 + np.einsum("...ij,...j->...i", r1, p2)
        return tip, r1 @ r2, p1


def pcc_fk(q, robot) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Arc-geometry FKM of the two-section arm (thesis eqs. 2.1-2.3, Escande 2015).

    ``T = T1(q[:, :3]) T2(q[:, 3:])`` with each section's transform from its lengths
    (module docstring; KINEMATICS.md §2.2-2.4).

    Parameters
    ----------
    q : array_like, shape (n_frames, 6)
        Section lengths ``(l1, l2, l3, l1', l2', l3')`` (mm); see :func:`q_from_lengths`.
    robot : RobotGeometry or config mapping
        Tube angles and section radii.

    Returns
    -------
    tip : ndarray, shape (n_frames, 3)
        Tip backbone point in the base frame (mm).
    rotation : ndarray, shape (n_frames, 3, 3)
        Tip frame in the base frame (third column = tip tangent).
    junction : ndarray, shape (n_frames, 3)
        Junction backbone point (end of section 1).
    """
    q = _as_q(q, "q")
    return _PCC(as_robot(robot))(q)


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


def _orthonormal_pair(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors completing unit ``t`` (n, 3) to an orthonormal basis."""
    helper = np.where(
        (np.abs(t[:, 0]) < 0.9)[:, None], np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])
    )
    a = np.cross(t, helper)
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    return a, np.cross(t, a)


class _Residual:
    """Stacked residual ``e(q)``: tip position (3), then 2 weighted tangent terms if given."""

    def __init__(self, fk: _PCC, tip, tangent, weight: float) -> None:
        self.fk, self.tip, self.weight = fk, tip, weight
        self.mode = "position" if tangent is None else "tangent"
        if tangent is not None:
            self.a, self.b = _orthonormal_pair(tangent)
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



def _unit_tangents(tip_tangent, n: int, valid: np.ndarray):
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

    The PCC-NR comparator (thesis §2.4.2: Newton inversion of eqs. 2.1-2.3; KINEMATICS.md §2.5),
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
    tangent, valid = _unit_tangents(tip_tangent, n, valid)
    straight = straight_q(robot)
    q_init = np.repeat(straight[None], n, 0) if q0 is None else _as_q(q0, "q0", n).copy()
    if isinstance(q_ref, str):
        if q_ref not in ("straight", "initial"):
            raise InputError(f"`q_ref` must be 'straight', 'initial' or an array, got {q_ref!r}.")
        ref = np.repeat(straight[None], n, 0) if q_ref == "straight" else None
    else:
        ref = _as_q(q_ref, "q_ref", n).copy()
    target = np.where(valid[:, None], tip, 0.0)
    res = _Residual(_PCC(robot), target, tangent, float(direction_weight))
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


def arc_length_matrix(arm) -> np.ndarray:
    """Matrix ``A`` (n_columns, 3N) with ``L = A x``: every ``L{k}_{a}`` from the arc parameters."""
    arm = as_arm(arm)
    d = arm.arc_radii
    psi, sec = arm.column_angles, arm.column_section
    a = np.zeros((psi.size, 3 * arm.n_sections))
    for j in range(arm.n_sections):
        rows = sec >= j
        a[rows, 3 * j] = 1.0
        a[rows, 3 * j + 1] = -d[j] * np.cos(psi[rows])
        a[rows, 3 * j + 2] = -d[j] * np.sin(psi[rows])
    return a


def straight_arcs(arm) -> np.ndarray:
    """Arc parameters of the straight arm at nominal section lengths, shape (3N,)."""
    arm = as_arm(arm)
    x = np.zeros(3 * arm.n_sections)
    x[0::3] = arm.section_lengths
    return x


def _as_arcs(x, arm: ArmGeometry, name: str = "arcs") -> np.ndarray:
    arr = np.asarray(x, dtype=float)
    if arr.ndim == 1:
        arr = arr[None]
    if arr.ndim != 2 or arr.shape[1] != 3 * arm.n_sections:
        raise InputError(f"`{name}` must have shape (n_frames, {3 * arm.n_sections}), got "
                         f"{np.shape(x)}.")
    return arr


def _as_lengths(lengths, arm: ArmGeometry) -> np.ndarray:
    arr = np.asarray(lengths, dtype=float)
    if arr.ndim == 1:
        arr = arr[None]
    n_cols = len(arm.columns)
    if arr.ndim != 2 or arr.shape[1] != n_cols:
        raise InputError(f"`lengths` must have shape (n_frames, {n_cols}) (columns "
                         f"{', '.join(arm.columns)}), got {np.shape(lengths)}.")
    return arr


def lengths_from_arcs(x, arm) -> np.ndarray:
    """Every actuator's length ``L{k}_{a}`` (n_frames, n_columns) from arc parameters (n_frames, 3N)."""
    arm = as_arm(arm)
    return _as_arcs(x, arm) @ arc_length_matrix(arm).T


def arcs_from_lengths(lengths, arm) -> tuple[np.ndarray, np.ndarray]:
    """Arc parameters from the ``L{k}_{a}`` table, section by section (the arc FKM's inverse of eq. 1).

    Parameters
    ----------
    lengths : array_like, shape (n_frames, n_columns)
        In ``arm.columns`` order (mm).
    arm : ArmGeometry or config

    Returns
    -------
    arcs : ndarray, shape (n_frames, 3N)
        ``(ell_k, u_kx, u_ky)`` per section.
    residual : ndarray, shape (n_frames, N)
        Least-squares residual ``|M_k x_k - l_k|`` of each section (mm; 0 with 3 actuators).
    """
    arm = as_arm(arm)
    lengths = _as_lengths(lengths, arm)
    a = arc_length_matrix(arm)
    sec = arm.column_section
    n = lengths.shape[0]
    x = np.zeros((n, 3 * arm.n_sections))
    residual = np.zeros((n, arm.n_sections))
    for k in range(arm.n_sections):
        rows = sec == k
        # the part of each L_{k,a} that lies in sections 1..k-1
        lower = x[:, : 3 * k] @ a[rows, : 3 * k].T
        local = lengths[:, rows] - lower
        m = a[rows, 3 * k: 3 * k + 3]
        sol = local @ np.linalg.pinv(m).T
        x[:, 3 * k: 3 * k + 3] = sol
        residual[:, k] = np.linalg.norm(sol @ m.T - local, axis=1)
    return x, residual


class _ArcChain:
    """``x -> (tip, R, section ends)`` of N chained arcs, optionally in coordinates ``y = C x``."""

    def __init__(self, n_sections: int, coords: np.ndarray | None = None) -> None:
        self.n = n_sections
        self.inv = None if coords is None else np.linalg.inv(coords).T

    def __call__(self, y: np.ndarray):
        x = y if self.inv is None else y @ self.inv
        tip = np.zeros(x.shape[:-1] + (3,))
        rot = np.broadcast_to(np.eye(3), x.shape[:-1] + (3, 3))
        ends = []
        for j in range(self.n):
            p, r = _transform_u(x[..., 3 * j], x[..., 3 * j + 1: 3 * j + 3])
            tip = tip + np.einsum("...ij,...j->...i", rot, p)
            rot = rot @ r
            ends.append(tip)
        return tip, rot, np.stack(ends, axis=-2)


def pcc_fk_sections(x, arm) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Tip, tip rotation and section ends of N chained constant-curvature sections.

    Parameters
    ----------
    x : array_like, shape (n_frames, 3N)
        Arc parameters ``(ell_k, u_kx, u_ky)`` per section.
    arm : ArmGeometry or config

    Returns
    -------
    tip : ndarray, shape (n_frames, 3)
    rotation : ndarray, shape (n_frames, 3, 3)
        Tip frame (third column the tip tangent).
    ends : ndarray, shape (n_frames, N, 3)
        Backbone point at the end of every section (the last is the tip).
    """
    arm = as_arm(arm)
    return _ArcChain(arm.n_sections)(_as_arcs(x, arm))


@dataclass(frozen=True)
class ArcFKResult:
    """Per-frame result of :func:`arc_fk_sections`.

    ``tip`` (n, 3), ``rotation`` (n, 3, 3), ``ends`` (n, N, 3) in the base frame; ``arcs``
    (n, 3N); ``residual`` (n, N) the per-section least-squares residual (mm) and
    ``residual_mm`` (n,) its root sum of squares; ``status`` ``"ok"`` / ``"invalid-input"``.
    """

    tip: np.ndarray
    rotation: np.ndarray
    ends: np.ndarray
    arcs: np.ndarray
    residual: np.ndarray
    status: np.ndarray

    @property
    def residual_mm(self) -> np.ndarray:
        """Root sum of squares of the section residuals, shape (n_frames,)."""
        return np.sqrt(np.sum(self.residual**2, axis=1))


def arc_fk_sections(lengths, arm) -> ArcFKResult:
    """Arc FKM of an N-section arm from the ``L{k}_{a}`` table (:func:`arcs_from_lengths`, chained).

    Rows with a non-finite length get status ``"invalid-input"`` and NaN outputs.
    """
    arm = as_arm(arm)
    lengths = _as_lengths(lengths, arm)
    valid = np.all(np.isfinite(lengths), axis=1)
    safe = np.where(valid[:, None], lengths, lengths_from_arcs(straight_arcs(arm), arm))
    x, residual = arcs_from_lengths(safe, arm)
    tip, rot, ends = _ArcChain(arm.n_sections)(x)
    tip, rot, ends = tip.copy(), np.array(rot), ends.copy()
    for arr in (tip, rot, ends, x, residual):
        arr[~valid] = np.nan
    status = np.where(valid, "ok", "invalid-input").astype(str)
    return ArcFKResult(tip, rot, ends, x, residual, status)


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


def _column_bounds(arm: ArmGeometry) -> tuple[np.ndarray, np.ndarray]:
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

    See the module docstring ("N sections"): the null-space SQP of :func:`pcc_ik_nr` over the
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
    tangent, valid = _unit_tangents(tip_tangent, n, valid)
    amat = arc_length_matrix(arm)
    coords = np.linalg.qr(amat, mode="r")  # |coords (x - x')| = |A (x - x')|
    x_ref = straight_arcs(arm)
    y_ref = coords @ x_ref
    res = _Residual(_ArcChain(arm.n_sections, coords), np.where(valid[:, None], tip, 0.0),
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
    lo, hi = _column_bounds(arm)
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
    tip_fk = _ArcChain(arm.n_sections)(np.nan_to_num(x))[0]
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


# --------------------------------------------------------------------------------------------
# PCC-NR on the whole tracked pose: tip position + direction + tracked junctions (least squares)
# --------------------------------------------------------------------------------------------

#: Default weight of the tip-direction residual, mm per radian: a direction error of ``a`` rad
#: costs as much as ``DIRECTION_WEIGHT_FIT * a`` mm of tip position error. 100 mm/rad is about
#: the lever of the tip direction over a section (a 0.01 rad error of a 100 mm section moves its
#: end by about 1 mm); tests/kinematics/test_pcc_fit.py measures the error for 30..1000 mm/rad.
DIRECTION_WEIGHT_FIT = 100.0
#: Regularisation toward the straight pose (weight of |L - L_straight|², mm² of the length
#: table, against the squared residual in mm²): it picks, among the poses an underdetermined fit
#: (few tracked bodies) cannot tell apart, the one nearest the straight pose, and keeps the
#: Levenberg-Marquardt steps along that solution set well conditioned (1e-8 left such frames
#: unconverged after 200 iterations). Its bias on a well-determined fit is about
#: ``FIT_REGULARISATION * |L - L_straight| / s_min^2`` (``s_min`` the smallest singular value of
#: the weighted residual's Jacobian in mm of lengths): measured on model-made poses at most
#: 5e-3 mm (tests/kinematics/test_pcc_fit.py) and 1e-2 mm on the CBHA trajectory of
#: benchmarks/kinematics.py (+-25 mm per section); an underdetermined frame misses its targets
#: by about as much.
FIT_REGULARISATION = 1e-4


class _PoseResidual:
    """Weighted residual of the tracked pose (rows: tip 3, direction 2, junctions 3 each,
    regularisation p), of arc parameters in coordinates ``y = C x``."""

    def __init__(self, chain: _ArcChain, tip, tangent, junctions, weight, junction_weight,
                 reg, y_ref, tip_x=None, twist_weight=0.0):
        self.chain, self.tip, self.t = chain, tip, tangent
        self.x, self.wt = tip_x, twist_weight
        self.w, self.wj = weight, junction_weight
        self.sreg, self.y_ref = np.sqrt(reg), y_ref
        if tangent is not None:
            self.a, self.b = _orthonormal_pair(tangent)
        self.has_j = junctions is not None
        if self.has_j:
            self.jmask = np.all(np.isfinite(junctions), axis=-1)  # (n, N-1)
            self.jt = np.where(self.jmask[..., None], junctions, 0.0)

    def subset(self, idx):
        new = object.__new__(_PoseResidual)
        new.__dict__.update(self.__dict__)
        new.tip = self.tip[idx]
        if self.t is not None:
            new.t, new.a, new.b = self.t[idx], self.a[idx], self.b[idx]
        if self.x is not None:
            new.x = self.x[idx]
        if self.has_j:
            new.jmask, new.jt = self.jmask[idx], self.jt[idx]
        return new

    def __call__(self, y):
        """``y`` (..., n, p) -> residual (..., n, m)."""
        tip, rot, ends = self.chain(y)
        parts = [tip - self.tip]
        if self.t is not None:
            t = rot[..., :, 2]
            # as _Residual: 2 tan(alpha/2) along the error direction, zero only at t = t*
            cos = np.einsum("...i,...i->...", t, self.t)
            scale = 2.0 / np.maximum(1.0 + cos, 1e-6)
            parts.append(self.w * scale[..., None] * np.stack(
                [np.einsum("...i,...i->...", t, self.a), np.einsum("...i,...i->...", t, self.b)],
                axis=-1))
        if self.x is not None:
            # twist about the model's tip tangent: the tracked x axis projected normal to it,
            # against the model's; 2 tan(angle/2) as for the direction
            tm, xm = rot[..., :, 2], rot[..., :, 0]
            xp = self.x - np.einsum("...i,...i->...", self.x, tm)[..., None] * tm
            xn = np.linalg.norm(xp, axis=-1)
            sn = np.einsum("...i,...i->...", tm, np.cross(xm, xp)) / np.maximum(xn, 1e-12)
            cs = np.einsum("...i,...i->...", xm, xp) / np.maximum(xn, 1e-12)
            parts.append((self.wt * 2.0 * sn / np.maximum(1.0 + cs, 1e-6))[..., None])
        if self.has_j:
            d = (ends[..., :-1, :] - self.jt) * self.jmask[..., None]
            parts.append(self.wj * d.reshape(d.shape[:-2] + (-1,)))
        parts.append(self.sreg * (y - self.y_ref))
        return np.concatenate(parts, axis=-1)


def _lm_batch(res: _PoseResidual, y0, *, max_iter, fd_step, tol, max_step):
    """Levenberg-Marquardt on ``|res(y)|²`` for all frames at once (central-difference Jacobian).

    Steps are capped at ``max_step`` (mm of the length table): from the straight start an
    uncapped Gauss-Newton step can jump to a far, many-times-curled arc with a small residual.

    Returns y (n, p), the residual (n, m), iterations (n,), converged (n,): the relative cost
    decrease of the last accepted step below ``tol`` (a stationary point of the cost).
    """
    n, p = y0.shape
    y = y0.copy()
    r = res(y[None])[0]
    cost = np.sum(r * r, axis=1)
    mu = np.full(n, 1e-3)
    iters = np.zeros(n, dtype=int)
    converged = np.zeros(n, dtype=bool)
    active = np.ones(n, dtype=bool)
    eye = np.eye(p)
    for _ in range(max_iter):
        idx = np.flatnonzero(active)
        if idx.size == 0:
            break
        sub = res.subset(idx)
        ya, ra = y[idx], r[idx]
        pert = fd_step * eye[:, None, :]
        f = sub(np.concatenate([ya[None] + pert, ya[None] - pert], axis=0))
        jac = np.moveaxis((f[:p] - f[p:]) / (2.0 * fd_step), 0, -1)  # (K, m, p)
        jtj = np.einsum("kmi,kmj->kij", jac, jac)
        g = np.einsum("kmi,km->ki", jac, ra)
        diag = np.einsum("kii->ki", jtj)
        step = -np.linalg.solve(jtj + (mu[idx, None] * (diag + 1e-12))[..., None] * eye,
                                g[..., None])[..., 0]
        norm = np.linalg.norm(step, axis=1)
        step *= np.minimum(1.0, max_step / np.maximum(norm, 1e-300))[:, None]
        yt = ya + step
        rt = sub(yt[None])[0]
        ct = np.sum(rt * rt, axis=1)
        ok = ct < cost[idx]
        rel = np.where(ok, (cost[idx] - ct) / np.maximum(cost[idx], 1e-300), np.inf)
        y[idx] = np.where(ok[:, None], yt, ya)
        r[idx] = np.where(ok[:, None], rt, ra)
        cost[idx] = np.where(ok, ct, cost[idx])
        mu[idx] = np.where(ok, np.maximum(mu[idx] / 3.0, 1e-12), mu[idx] * 8.0)
        iters[idx] += 1
        small = np.linalg.norm(step, axis=1) < 1e-10 * (1.0 + np.linalg.norm(ya, axis=1))
        done = (ok & (rel < tol)) | small | (mu[idx] > 1e12)
        converged[idx] = converged[idx] | (ok & (rel < tol)) | small
        active[idx[done]] = False
    return y, r, iters, converged


def pcc_ik_fit(
    tip,
    tip_tangent=None,
    junctions=None,
    *,
    arm,
    tip_x=None,
    direction_weight: float = DIRECTION_WEIGHT_FIT,
    twist_weight: float | None = None,
    junction_weight: float = 1.0,
    regularisation: float = FIT_REGULARISATION,
    max_iter: int = 200,
    fd_step: float = 1e-6,
    tol: float = 1e-12,
    max_step: float = 10.0,
) -> PCCSectionsIKResult:
    """PCC-NR that fits the whole tracked pose: tip position, tip direction, tracked junctions.

    Weighted least squares over the ``3N`` arc parameters (N chained constant-curvature
    sections, the model of :func:`pcc_ik_sections`; the CBHA is ``N = 2`` with its six lengths
    ``L1_a`` = section 1, ``L2_a`` = base to tip)::

        min |tip(x) - tip*|² + direction_weight² |d(t(x), t*)|² + junction_weight² Σ_k
            |end_k(x) - J_k*|² + regularisation |A (x - x_straight)|²

    with ``d`` the 2-vector ``2 tan(alpha/2)`` along the direction error (``alpha`` the angle
    between the model's and the tracked tip tangent; ``≈ alpha`` for small errors), ``end_k`` the
    backbone point at the end of section ``k``, ``A`` the length-table matrix (so the last term
    is in mm² of the actuator lengths). Junctions that are NaN (untracked) drop out frame by
    frame. The tip twist is not fitted: the no-twist chained model's twist follows from the
    other terms (``pcc_ik_nr``'s note for two sections). Solved by Levenberg-Marquardt from the
    straight pose, all frames at once. Actuator length bounds are not imposed; ``at_bound``
    reports frames whose lengths leave them (status ``"outside-bounds"``).

    Parameters
    ----------
    tip : array_like, shape (n_frames, 3)
        Tracked tip in the base frame (mm).
    tip_tangent : array_like, shape (n_frames, 3), optional
        Tracked tip direction (normalised here).
    junctions : array_like, shape (n_frames, N - 1, 3), optional
        Tracked section ends in the base frame (mm), NaN where untracked.
    arm : ArmGeometry or config
    direction_weight : float
        mm per radian (:data:`DIRECTION_WEIGHT_FIT`).
    junction_weight : float
        Weight of a junction's position error relative to the tip's.
    regularisation, max_iter, fd_step, tol, max_step :
        Pull toward the straight pose (mm⁻² scale), iteration cap, central-difference step,
        relative cost decrease that ends the iteration, step cap (mm of the length table).

    Returns
    -------
    PCCSectionsIKResult
        ``residual`` is the norm of the weighted residual (mm); ``converged`` a stationary
        point was reached.
    """
    arm = as_arm(arm)
    tip = as_points(tip, "tip", allow_nan=True)
    n = tip.shape[0]
    valid = np.all(np.isfinite(tip), axis=1)
    tangent, valid = _unit_tangents(tip_tangent, n, valid)
    nj = arm.n_sections - 1
    if junctions is not None:
        junctions = np.asarray(junctions, dtype=float)
        if junctions.ndim == 2 and nj == 1:
            junctions = junctions[:, None, :]
        if junctions.shape != (n, nj, 3):
            raise InputError(f"`junctions` must have shape ({n}, {nj}, 3), got "
                             f"{np.shape(junctions)}.")
    amat = arc_length_matrix(arm)
    coords = np.linalg.qr(amat, mode="r")
    x_ref = straight_arcs(arm)
    y_ref = coords @ x_ref
    xt = None
    if tip_x is not None:
        if tangent is None:
            raise InputError("`tip_x` (the tip twist) needs `tip_tangent`.")
        xt = as_points(tip_x, "tip_x", n_frames=n, allow_nan=True)
        xn = np.linalg.norm(xt, axis=1)
        valid = valid & np.isfinite(xn) & (xn > 1e-12)
        xt = np.where(valid[:, None], xt / np.where(valid, xn, 1.0)[:, None], [1.0, 0.0, 0.0])
    tw = float(direction_weight if twist_weight is None else twist_weight)
    res = _PoseResidual(_ArcChain(arm.n_sections, coords), np.where(valid[:, None], tip, 0.0),
                        tangent, junctions, float(direction_weight), float(junction_weight),
                        float(regularisation), y_ref, xt, tw)
    y0 = np.repeat(y_ref[None], n, 0)
    y, r, iters, converged = _lm_batch(res, y0, max_iter=max_iter, fd_step=fd_step, tol=tol,
                                       max_step=max_step)
    x = y @ np.linalg.inv(coords).T
    lengths = x @ amat.T
    lo, hi = _column_bounds(arm)
    outside = valid & np.any((lengths < lo - 1e-6) | (hi + 1e-6 < lengths), axis=1)
    converged = valid & converged
    status = np.where(~valid, "invalid-input", np.where(
        ~converged, "not-converged", np.where(outside, "outside-bounds", "ok"))).astype(str)
    x = np.where(valid[:, None], x, np.nan)
    lengths = np.where(valid[:, None], lengths, np.nan)
    tip_fk = _ArcChain(arm.n_sections)(np.nan_to_num(x))[0]
    tip_fk[~valid] = np.nan
    n_bad = int(np.count_nonzero(status == "not-converged"))
    if n_bad:
        warnings.warn(f"pcc_ik_fit: {n_bad} of {n} frames did not converge.",
                      ConvergenceWarning, stacklevel=2)
    return PCCSectionsIKResult(
        lengths=lengths,
        columns=arm.columns,
        arcs=x,
        tip=tip_fk,
        position_error=np.where(valid, np.linalg.norm(tip_fk - tip, axis=1), np.nan),
        residual=np.where(valid, np.linalg.norm(r, axis=1), np.nan),
        iterations=iters,
        converged=converged,
        at_bound=outside,
        status=status,
    )
