"""Piecewise-constant-curvature (PCC) model of a two-section, three-tube arm (the CBHA), and of
N chained sections: the geometry and the forward maps.

This is the thesis's arc-geometry FKM (eqs. 2.1-2.3, after Escande 2015) written in the
convention-free vector form of docs/kinematics_math.md §2.2-2.4. Its Newton inversion (the thesis's
"Newton-Raphson" IKM comparator, Singh 2017) is :mod:`phshape.kinematics.pcc_nr`
(:func:`~phshape.kinematics.pcc_nr.pcc_ik_nr`, :func:`~phshape.kinematics.pcc_nr.pcc_ik_sections`),
the least-squares fit of the whole tracked pose :mod:`phshape.kinematics.pcc_fit`
(:func:`~phshape.kinematics.pcc_fit.pcc_ik_fit`); both use the conventions below and the maps
:class:`PCCMap` (two sections, ``q -> tip``) and :class:`ArcChain` (N sections, arcs -> tip).

Conventions
-----------
* Millimetres and radians; arrays batch first: ``(n_frames, 3)``, ``(n_frames, 6)``,
  ``(n_frames, 3, 3)``, per-frame scalars ``(n_frames,)``.
* Section base frame: z = backbone tangent at the section's base; tube ``i`` runs parallel to the
  backbone at radius ``d`` and angle ``psi_i`` in the base x-y plane, from x toward y
  (``tube_angles_deg`` of the config; the CBHA's 90°, 210°, 330° is the Webster-Jones row of the
  docs/kinematics_math.md table). Arc parameters: centre-line length ``ell``, curvature ``kappa >= 0``,
  bending angle ``theta = kappa ell``, bending-plane angle ``phi`` = the direction in the base
  x-y plane **toward which** the section bends (its centre of curvature). ``phi = 0`` when straight.
* Tube lengths (docs/kinematics_math.md eq. 1): ``l_i = ell - theta d cos(psi_i - phi)``. With the bending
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
* PCC-NR over N sections: :mod:`phshape.kinematics.pcc_nr`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from phshape.arrays import as_params, as_points
from phshape.errors import InputError
from phshape.kinematics.tubes import ArmGeometry, RobotGeometry, as_arm, as_robot, layout_matrix

__all__ = [
    "ArcChain",
    "ArcFKResult",
    "PCCMap",
    "arc_fk_sections",
    "arc_length_matrix",
    "arc_transform",
    "arcs_from_lengths",
    "as_q",
    "lengths_from_arc",
    "lengths_from_arcs",
    "lengths_from_q",
    "pcc_fk",
    "pcc_fk_sections",
    "q_from_lengths",
    "section_arc_from_lengths",
    "straight_arcs",
    "straight_q",
]

_SMALL_THETA2 = 1e-2  # theta < 0.1 rad: 4-term series, truncation < 1e-13 relative


def _angles(angles) -> np.ndarray:
    a = np.atleast_1d(np.asarray(angles, dtype=float))
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise InputError(f"`angles` must have shape (3,), got {a.shape}.")
    return a


def _ell_u(lengths: np.ndarray, radius: float, angles: np.ndarray):
    """Invert docs/kinematics_math.md eq. (1) linearly: ``(ell, u)`` from the three tube lengths."""
    sol = lengths @ np.linalg.inv(layout_matrix(float(radius), angles)).T
    return sol[..., 0], sol[..., 1:]


def section_arc_from_lengths(lengths, radius, angles) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Arc parameters of one constant-curvature section from its three tube lengths.

    Inverse of docs/kinematics_math.md eq. (1) (§2.2; thesis eq. 2.1 up to its layout): ``ell`` and the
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
    """Tube lengths of one constant-curvature section, docs/kinematics_math.md eq. (1) (§2.3).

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
    """Section tip position and rotation (docs/kinematics_math.md §2.4, form (ii)) from ``ell`` and ``u``."""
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
    """Robot-independent map of one constant-curvature arc (docs/kinematics_math.md §2.4; thesis eq. 2.2).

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
    q = as_q(q, "q")
    return q[:, :3] + q[:, 3:], q[:, :3].copy()


def straight_q(robot) -> np.ndarray:
    """Return the straight pose at nominal section lengths, shape (6,)."""
    robot = as_robot(robot)
    s1, s2 = robot.section_lengths
    return np.array([s1, s1, s1, s2, s2, s2])


def as_q(q, name: str, n_frames: int | None = None, allow_nan: bool = False) -> np.ndarray:
    """Six section lengths ``q`` (n_frames, 6) from ``q`` ((n_frames, 6) or (6,)), C-contiguous.

    A single row is broadcast to ``n_frames`` when given; ``InputError`` (naming ``name``) on a
    non-numeric value, a wrong shape, or (unless ``allow_nan``) a non-finite entry.
    """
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


class PCCMap:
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
    (module docstring; docs/kinematics_math.md §2.2-2.4).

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
    q = as_q(q, "q")
    return PCCMap(as_robot(robot))(q)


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


class ArcChain:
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
    return ArcChain(arm.n_sections)(_as_arcs(x, arm))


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
    tip, rot, ends = ArcChain(arm.n_sections)(x)
    tip, rot, ends = tip.copy(), np.array(rot), ends.copy()
    for arr in (tip, rot, ends, x, residual):
        arr[~valid] = np.nan
    status = np.where(valid, "ok", "invalid-input").astype(str)
    return ArcFKResult(tip, rot, ends, x, residual, status)
