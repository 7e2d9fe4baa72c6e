"""Tube geometry of a multi-tube continuum arm: the robot layout and tube lengths along a backbone.

Conventions
-----------
* Millimetres and radians. Arrays are batch first: points ``(n_frames, 3)``, sampled curves
  ``(n_frames, n_h, 3)``, per-frame scalars ``(n_frames,)``.
* Base frame: z along the backbone tangent at the base, x the base frame's x axis, y = z × x.
* Tube ``i`` sits at angle ``psi_i`` in the base x-y plane, measured from base x toward base y
  (the ``tube_angles_deg`` of the config, e.g. the CBHA's 90°, 210°, 330°: tube 1 on +y,
  counter-clockwise; the Webster-Jones layout of docs/kinematics_math.md §2.2).
* Along the backbone ``r(h)`` a tube is the offset curve (thesis §4.2, Fig. 4.2)

      T_i(h) = r(h) + rho(h) (cos psi_i n1(h) + sin psi_i n2(h)),

  where ``(t, n1, n2)`` is the rotation-minimising frame (RMF) of the backbone anchored at the
  base with ``n1(0)`` = base x (the CBHA cannot twist: its vertebrae carry the tubes with the
  backbone's orientation), ``n2 = t × n1``, and ``rho`` varies linearly in the **arc-length
  fraction** ``s(h)/S`` from the base radius ``R1`` to the tip radius ``R2`` (thesis §4.2: "linear
  variation of the radius from R1 to R2 along the backbone length"; ``radius_profile="parameter"``
  uses ``h`` instead).
* The tube's speed follows from the RMF derivative ``n' = -(r''·n / |r'|²) r'`` for any normal
  ``n`` carried by the RMF (docs/ph_math.md §5): with the unit normal ``m = cos psi n1 + sin psi n2``,

      |T'| = sqrt( (sigma - rho (r''·m) / sigma)² + rho'² ),   sigma = |r'|,
      rho' = (R2 - R1) sigma / S   (arc-length profile),

  which on a circular arc of curvature kappa with constant radius reduces to docs/kinematics_math.md eq. (1),
  ``l_i = ell (1 - kappa d cos(psi_i - phi))``.
* Lengths are integrated with composite Gauss-Legendre quadrature on ``[0, 1]``; lengths up to a
  per-frame ``h_end`` integrate the Legendre interpolant of the integrand on the last panel, so the
  same nodes serve every frame (exact for polynomial integrands of degree < ``order``).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from functools import lru_cache
from typing import Protocol, runtime_checkable

import numpy as np

from phshape.arrays import as_params, as_points
from phshape.curves.base import BezierCurve
from phshape.errors import ConfigError, InputError
from phshape.geometry.bezier import bernstein

__all__ = [
    "ACTUATOR_KINDS",
    "ArmGeometry",
    "FramedCurve",
    "N_SECTION_HINT",
    "RobotGeometry",
    "arc_length_at",
    "as_arm",
    "as_robot",
    "base_frame",
    "base_pose_frame",
    "cbha_only_message",
    "layout_matrix",
    "length_columns",
    "section_tube_lengths",
    "tube_lengths",
    "tube_lengths_many",
]


@runtime_checkable
class FramedCurve(Protocol):
    """What :func:`tube_lengths` needs from a backbone curve (any family, or a test curve).

    ``evaluate(h, nu)`` returns the ``nu``-th parametric derivative, shape (n_frames, n_h, 3),
    for ``nu`` in 0, 1, 2; ``rmf(h, normal0)`` returns ``(t, n1, n2)``, each (n_frames, n_h, 3),
    the rotation-minimising frame anchored at ``h = 0`` with ``n1(0) = normal0`` (n_frames, 3).
    """

    def evaluate(self, h, nu: int = 0) -> np.ndarray:
        """Points or parametric derivatives at ``h``, shape (n_frames, n_h, 3)."""
        ...

    def rmf(self, h, normal0=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Rotation-minimising frame ``(t, n1, n2)`` at ``h``, each (n_frames, n_h, 3)."""
        ...


# --------------------------------------------------------------------------------------------
# Robot layout
# --------------------------------------------------------------------------------------------

SECTION_RADIUS_MODES = ("mean", "base")


@dataclass(frozen=True)
class RobotGeometry:
    """Tube layout of a two-section, three-tube arm (the CBHA), in mm and radians.

    Parameters
    ----------
    section_lengths : tuple of 2 floats
        Nominal backbone length of section 1 (base -> junction) and section 2 (junction -> tip).
    radius_base, radius_tip : float
        Tube offset from the backbone at the base (``R1``) and at the tip (``R2``); linear in arc
        length in between (thesis §4.2).
    tube_angles : tuple of 3 floats
        Tube angles ``psi_i`` (rad) in the base x-y plane from base x (see module docstring).
    section_radius : {"mean", "base"}
        Radius ``d`` each constant-curvature section uses (docs/kinematics_math.md eq. 1): ``"mean"`` (default)
        is the taper's mean over the section's nominal arc-length span, which is exact for
        ``∫(1 - kappa d(s) cos) ds`` on an arc (eq. 1 is linear in ``d``); it neglects only the
        taper's slope, a relative ``(dR/ds)²/2`` ≈ 7e-4 (≈0.1 mm per CBHA section). ``"base"`` uses
        the radius at the section's base.
    """

    section_lengths: tuple[float, float] = (140.0, 120.0)
    radius_base: float = 28.0
    radius_tip: float = 18.0
    tube_angles: tuple[float, float, float] = tuple(np.deg2rad([90.0, 210.0, 330.0]).tolist())
    section_radius: str = "mean"

    def __post_init__(self) -> None:
        """Normalise to floats and validate (``ConfigError`` on bad values)."""
        lengths = tuple(float(v) for v in self.section_lengths)
        angles = tuple(float(v) for v in self.tube_angles)
        object.__setattr__(self, "section_lengths", lengths)
        object.__setattr__(self, "tube_angles", angles)
        object.__setattr__(self, "radius_base", float(self.radius_base))
        object.__setattr__(self, "radius_tip", float(self.radius_tip))
        if len(lengths) != 2 or not all(np.isfinite(lengths)) or min(lengths) <= 0:
            raise ConfigError(
                f"`section_lengths` must be two positive lengths (mm), got {self.section_lengths}."
            )
        if len(angles) != 3 or not all(np.isfinite(angles)):
            raise ConfigError(f"`tube_angles` must be three angles, got {self.tube_angles}.")
        for name in ("radius_base", "radius_tip"):
            value = getattr(self, name)
            if not np.isfinite(value) or value <= 0:
                raise ConfigError(f"`{name}` must be a positive length (mm), got {value}.")
        if self.section_radius not in SECTION_RADIUS_MODES:
            raise ConfigError(
                f"`section_radius` must be one of {SECTION_RADIUS_MODES}, got {self.section_radius!r}."
            )
        m = layout_matrix(1.0, np.asarray(angles))
        if abs(np.linalg.det(m)) < 1e-6:
            raise ConfigError(
                f"`tube_angles` {np.rad2deg(angles).tolist()} deg do not determine a bend "
                "(two tubes at the same angle: the three tube points are collinear)."
            )

    @classmethod
    def from_config(cls, robot) -> RobotGeometry:
        """Build from a config ``[robot]`` table (mapping) or an object with the same attributes.

        Reads ``section_lengths_mm`` (2), ``tube_radius_mm`` ([base, tip]) and
        ``tube_angles_deg`` (3), as in ``configs/cbha.toml``; ``section_radius`` is optional.
        """
        if isinstance(robot, RobotGeometry):
            return robot

        def get(key, default=None):
            if isinstance(robot, Mapping):
                return robot.get(key, default)
            return getattr(robot, key, default)

        try:
            lengths = get("section_lengths_mm")
            radii = get("tube_radius_mm")
            angles = get("tube_angles_deg")
            if lengths is None or radii is None or angles is None:
                raise ConfigError(
                    "robot config needs `section_lengths_mm`, `tube_radius_mm` and "
                    "`tube_angles_deg`."
                )
            radii = np.atleast_1d(np.asarray(radii, dtype=float))
            if radii.shape not in ((1,), (2,)):
                raise ConfigError(
                    f"`tube_radius_mm` must be [base, tip] or one radius, got {radii.tolist()}."
                )
            return cls(
                section_lengths=tuple(np.asarray(lengths, dtype=float).tolist()),
                radius_base=float(radii[0]),
                radius_tip=float(radii[-1]),
                tube_angles=tuple(np.deg2rad(np.asarray(angles, dtype=float)).tolist()),
                section_radius=get("section_radius", "mean"),
            )
        except (TypeError, ValueError) as exc:
            if isinstance(exc, ConfigError):
                raise
            raise ConfigError(f"invalid robot config: {exc}") from exc

    @property
    def total_length(self) -> float:
        """Nominal backbone length base -> tip (mm)."""
        return self.section_lengths[0] + self.section_lengths[1]

    @property
    def junction_fraction(self) -> float:
        """Nominal arc-length fraction of the junction, ``section1 / (section1 + section2)``."""
        return self.section_lengths[0] / self.total_length

    def radius_at(self, fraction) -> np.ndarray:
        """Tube radius (mm) at arc-length fraction(s) ``fraction`` of the backbone."""
        f = np.asarray(fraction, dtype=float)
        return self.radius_base + (self.radius_tip - self.radius_base) * f

    @property
    def section_radii(self) -> np.ndarray:
        """Radius ``d`` of each constant-curvature section, shape (2,), per ``section_radius``."""
        c = self.junction_fraction
        if self.section_radius == "mean":
            return self.radius_at([c / 2.0, (1.0 + c) / 2.0])
        return self.radius_at([0.0, c])

    @property
    def angles(self) -> np.ndarray:
        """Tube angles as an array, shape (3,), radians."""
        return np.asarray(self.tube_angles, dtype=float)




ACTUATOR_KINDS = ("tube", "tendon")


def length_columns(n_actuators) -> tuple[str, ...]:
    """Lengths-table column names ``L{k}_{a}`` (section k, actuator a, both 1-based), base to tip."""
    return tuple(f"L{k}_{a}" for k, n in enumerate(n_actuators, 1) for a in range(1, n + 1))


@dataclass(frozen=True)
class ArmGeometry:
    """Actuator layout of an N-section arm with 3 or more actuators per section (mm, radians).

    Actuator ``a`` of section ``k`` runs at angle ``psi[k][a]`` (base x-y plane, from base x toward
    base y, carried along the backbone without twist) from the base to the **end of section k**
    (a tendon of section k is routed through sections 1..k; a CBHA potentiometer along tube a).
    Its length is the lengths-table column ``L{k}_{a}`` (:attr:`columns`). In section ``j`` the
    actuators sit at section j's radius, linear in arc length from ``section_radii[j][0]`` at the
    section's base to ``section_radii[j][1]`` at its end (a jump between sections adds nothing:
    the path is integrated section by section).

    Parameters
    ----------
    section_lengths : tuple of N floats
        Nominal backbone length of each section, base to tip (mm).
    section_radii : tuple of N (base, tip) pairs
        Actuator offset from the backbone at each section's base and end (mm).
    section_angles : tuple of N tuples of floats
        Actuator angles of each section (rad), at least 3 distinct per section.
    length_bounds : tuple of N (min, max) pairs, optional
        Range of every ``L{k}_{a}`` of section k (mm); PCC-NR respects it.
    actuator : {"tube", "tendon"}
        What the actuators are (documentation; the geometry is the same).
    section_radius : {"mean", "base"}
        Radius ``d`` each constant-curvature section uses in docs/kinematics_math.md eq. (1): the mean of
        the section's taper (default, as :class:`RobotGeometry`) or its base radius.
    """

    section_lengths: tuple[float, ...]
    section_radii: tuple[tuple[float, float], ...]
    section_angles: tuple[tuple[float, ...], ...]
    length_bounds: tuple[tuple[float, float], ...] | None = None
    actuator: str = "tube"
    section_radius: str = "mean"

    def __post_init__(self) -> None:
        """Normalise to float tuples and validate (``ConfigError`` on bad values)."""
        try:
            lengths = tuple(float(v) for v in self.section_lengths)
            radii = tuple((float(a), float(b)) for a, b in self.section_radii)
            angles = tuple(tuple(float(v) for v in sec) for sec in self.section_angles)
            bounds = None if self.length_bounds is None else tuple(
                (float(a), float(b)) for a, b in self.length_bounds)
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"invalid arm geometry: {exc}") from exc
        n = len(lengths)
        if n < 1 or not all(np.isfinite(lengths)) or min(lengths) <= 0:
            raise ConfigError(f"`section_lengths` must be N >= 1 positive lengths (mm), got "
                              f"{self.section_lengths}.")
        if len(radii) != n or not np.all(np.isfinite(radii)) or np.min(radii) <= 0:
            raise ConfigError(f"`section_radii` must be {n} positive (base, tip) pairs (mm), got "
                              f"{self.section_radii}.")
        if len(angles) != n:
            raise ConfigError(f"`section_angles` must give {n} lists of angles, got {len(angles)}.")
        for k, sec in enumerate(angles, 1):
            a = np.asarray(sec)
            if a.size < 3 or not np.all(np.isfinite(a)) or np.linalg.matrix_rank(
                    layout_matrix(1.0, a), tol=1e-6) < 3:
                raise ConfigError(
                    f"section {k}: actuator angles {np.rad2deg(a).round(6).tolist()} deg do not "
                    "determine a bend (need at least 3 distinct angles).")
        if bounds is not None and (len(bounds) != n or not np.all(np.isfinite(bounds))
                                   or any(lo >= hi for lo, hi in bounds)):
            raise ConfigError(f"`length_bounds` must be {n} [min, max] pairs with min < max "
                              f"(mm), got {self.length_bounds}.")
        if self.actuator not in ACTUATOR_KINDS:
            raise ConfigError(f"`actuator` must be one of {ACTUATOR_KINDS}, got {self.actuator!r}.")
        if self.section_radius not in SECTION_RADIUS_MODES:
            raise ConfigError(f"`section_radius` must be one of {SECTION_RADIUS_MODES}, got "
                              f"{self.section_radius!r}.")
        object.__setattr__(self, "section_lengths", lengths)
        object.__setattr__(self, "section_radii", radii)
        object.__setattr__(self, "section_angles", angles)
        object.__setattr__(self, "length_bounds", bounds)

    @classmethod
    def from_config(cls, robot) -> ArmGeometry:
        """Build from a config ``[robot]`` (``RobotConfig``, mapping) or a :class:`RobotGeometry`.

        Reads ``section_lengths_mm``, ``section_radii_mm`` (else ``tube_radius_mm`` [base, tip]
        interpolated linearly in nominal arc length at the section ends), ``section_angles_deg``
        (else ``tube_angles_deg`` for every section), ``actuator_length_bounds_mm``, ``actuator``
        and ``section_radius`` (all optional but the lengths).
        """
        if isinstance(robot, ArmGeometry):
            return robot
        if isinstance(robot, RobotGeometry):
            c = robot.junction_fraction
            ang = tuple(robot.tube_angles)
            return cls(robot.section_lengths,
                       ((robot.radius_base, float(robot.radius_at(c))),
                        (float(robot.radius_at(c)), robot.radius_tip)),
                       (ang, ang), section_radius=robot.section_radius)

        def get(key, default=None):
            if isinstance(robot, Mapping):
                return robot.get(key, default)
            return getattr(robot, key, default)

        lengths = get("section_lengths_mm")
        if lengths is None:
            raise ConfigError("robot config needs `section_lengths_mm`.")
        try:
            lengths = [float(v) for v in lengths]
            n = len(lengths)
            radii = get("section_radii_mm")
            if radii is None:
                whole = get("tube_radius_mm", get("actuator_radius_mm"))
                if whole is None:
                    raise ConfigError("robot config needs `tube_radius_mm` (or `section_radii_mm`).")
                whole = np.atleast_1d(np.asarray(whole, dtype=float))
                if whole.ndim == 2:  # one [base, tip] per section
                    radii = whole
                else:
                    ends = np.concatenate([[0.0], np.cumsum(lengths)]) / np.sum(lengths)
                    r = whole[0] + (whole[-1] - whole[0]) * ends
                    radii = np.stack([r[:-1], r[1:]], axis=1)
            angles = get("section_angles_deg")
            if angles is None:
                one = get("tube_angles_deg", get("actuator_angles_deg"))
                if one is None:
                    raise ConfigError("robot config needs `tube_angles_deg` (or "
                                      "`section_angles_deg`).")
                one = list(one)
                angles = [one] * n if np.ndim(one[0]) == 0 else one
            return cls(
                section_lengths=tuple(lengths),
                section_radii=tuple(tuple(r) for r in np.asarray(radii, dtype=float).tolist()),
                section_angles=tuple(tuple(np.deg2rad(np.asarray(a, dtype=float)).tolist())
                                     for a in angles),
                length_bounds=get("actuator_length_bounds_mm"),
                actuator=get("actuator", "tube") or "tube",
                section_radius=get("section_radius", "mean") or "mean",
            )
        except (TypeError, ValueError, IndexError) as exc:
            raise ConfigError(f"invalid robot config: {exc}") from exc

    @property
    def n_sections(self) -> int:
        """Number of sections N."""
        return len(self.section_lengths)

    @property
    def n_actuators(self) -> tuple[int, ...]:
        """Actuators per section."""
        return tuple(len(a) for a in self.section_angles)

    @property
    def columns(self) -> tuple[str, ...]:
        """Lengths-table columns ``L1_1 .. LN_m`` in section order (:func:`length_columns`)."""
        return length_columns(self.n_actuators)

    @property
    def column_section(self) -> np.ndarray:
        """0-based section of each column, shape (n_columns,)."""
        return np.repeat(np.arange(self.n_sections), self.n_actuators)

    @property
    def column_angles(self) -> np.ndarray:
        """Actuator angle of each column (rad), shape (n_columns,)."""
        return np.concatenate([np.asarray(a, dtype=float) for a in self.section_angles])

    @property
    def total_length(self) -> float:
        """Nominal backbone length base -> tip (mm)."""
        return float(np.sum(self.section_lengths))

    @property
    def end_fractions(self) -> np.ndarray:
        """Nominal arc-length fraction of every section end, shape (N,) (the last is 1)."""
        c = np.cumsum(self.section_lengths) / self.total_length
        c[-1] = 1.0
        return c

    @property
    def arc_radii(self) -> np.ndarray:
        """Radius ``d`` of each constant-curvature section, shape (N,), per ``section_radius``."""
        r = np.asarray(self.section_radii, dtype=float)
        return r.mean(axis=1) if self.section_radius == "mean" else r[:, 0].copy()

    @property
    def is_cbha_layout(self) -> bool:
        """Two sections of three actuators at the same angles in both (the CBHA's layout)."""
        return (self.n_actuators == (3, 3)
                and np.allclose(self.section_angles[0], self.section_angles[1], atol=1e-12))

    def cbha(self) -> RobotGeometry | None:
        """The :class:`RobotGeometry` describing this arm exactly, or None.

        Exists for a CBHA layout whose radii are one linear taper over the whole arm (the only
        geometry the CBHA-only methods model); bounds are not part of it.
        """
        if not self.is_cbha_layout:
            return None
        (a0, a1), (b0, b1) = self.section_radii
        c = self.section_lengths[0] / self.total_length
        if not (abs(a1 - b0) <= 1e-9 * max(1.0, abs(a1))
                and abs(a0 + (b1 - a0) * c - a1) <= 1e-9 * max(1.0, abs(a1))):
            return None
        return RobotGeometry(self.section_lengths, a0, b1, self.section_angles[0],
                             self.section_radius)

    def describe(self) -> str:
        """``"3 sections x 4 actuators"`` (or ``"2 sections x (3, 4) actuators"``)."""
        na = self.n_actuators
        per = str(na[0]) if len(set(na)) == 1 else str(na)
        word = "section" if self.n_sections == 1 else "sections"
        return f"{self.n_sections} {word} x {per} actuators"


def as_arm(robot) -> ArmGeometry:
    """Coerce ``robot`` (an :class:`ArmGeometry`, a RobotGeometry, a config) at the boundary."""
    if robot is None:
        raise InputError("`robot` is required (an ArmGeometry or the config's [robot] table).")
    return ArmGeometry.from_config(robot)


#: What an N-section arm can use instead of a CBHA-only model (``kinematics.N_SECTION_METHODS``).
N_SECTION_HINT = "use the IK methods ph / pcc-nr or the FK method arc"


def cbha_only_message(what: str, arm: ArmGeometry) -> str:
    """The one-line refusal of a CBHA-only model ``what`` on the arm ``arm``."""
    return (f"{what} models the CBHA layout only (2 sections x 3 tubes at the same angles, one "
            f"radius taper); this robot has {arm.describe()}: {N_SECTION_HINT}.")


def as_robot(robot) -> RobotGeometry:
    """Coerce ``robot`` (a :class:`RobotGeometry`, a config mapping or object) at the boundary.

    A config that describes another layout than the CBHA's (any number of sections but 2, other
    than 3 actuators, section angles or radii that differ between the sections) is refused with
    ``InputError``: :class:`RobotGeometry` has one angle triple and one taper, so building it from
    such a config would silently model another robot (section 1's angles for both sections).
    """
    if robot is None:
        raise InputError("`robot` is required (a RobotGeometry or the config's [robot] table).")
    if isinstance(robot, RobotGeometry):
        return robot
    arm = ArmGeometry.from_config(robot)
    if arm.cbha() is None:
        raise InputError(cbha_only_message("the CBHA-only kinematics (PH IK/FK, rod statics, the "
                                           "hybrid model, the PH-FKM length calibration)", arm))
    return RobotGeometry.from_config(robot)


def base_frame(base_tangent: np.ndarray, normal0: np.ndarray) -> np.ndarray:
    """Columns (x, y, z) of the base frame, shape (n, 3, 3).

    ``z`` is the unit base tangent, ``x`` the base x axis ``normal0`` made orthogonal to ``z``
    (Gram-Schmidt), ``y = z × x``; both inputs (n, 3).
    """
    z = base_tangent / np.linalg.norm(base_tangent, axis=1, keepdims=True)
    x = normal0 - np.einsum("ni,ni->n", normal0, z)[:, None] * z
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    return np.stack([x, np.cross(z, x), z], axis=-1)


def base_pose_frame(n: int, base=None, base_tangent=None, normal0=None):
    """Base point (n, 3) and frame (n, 3, 3) with the defaults origin, +z and base x = (1, 0, 0).

    The common boundary of every kinematics method that takes poses in any frame.
    """
    base = np.zeros((n, 3)) if base is None else as_points(base, "base", n_frames=n)
    bt = np.tile([0.0, 0.0, 1.0], (n, 1)) if base_tangent is None else as_points(
        base_tangent, "base_tangent", n_frames=n)
    n0 = np.tile([1.0, 0.0, 0.0], (n, 1)) if normal0 is None else as_points(
        normal0, "normal0", n_frames=n)
    return base, base_frame(bt, n0)


def layout_matrix(radius, angles: np.ndarray) -> np.ndarray:
    """Matrix ``M`` with ``l = M @ (ell, u_x, u_y)``: docs/kinematics_math.md eq. (1) with u = theta(cos, sin)(phi).

    ``l_i = ell - d (u_x cos psi_i + u_y sin psi_i)``; shape (3, 3).
    """
    return np.stack(
        [np.ones_like(angles), -radius * np.cos(angles), -radius * np.sin(angles)], axis=-1
    )


# --------------------------------------------------------------------------------------------
# Quadrature
# --------------------------------------------------------------------------------------------


@lru_cache(maxsize=16)
def _panels(n_panels: int, order: int):
    """Composite Gauss-Legendre rule on [0, 1] and the Legendre partial-integration table.

    Returns ``h`` (n_h,), ``w`` (n_h,) and ``leg`` (order, order) with
    ``leg[m, k] = (2m + 1)/2 w_k P_m(x_k)`` (node values -> Legendre coefficients on a panel).
    """
    x, w = np.polynomial.legendre.leggauss(order)
    edges = np.linspace(0.0, 1.0, n_panels + 1)
    half = 0.5 * np.diff(edges)
    h = (edges[:-1, None] + half[:, None] * (x[None, :] + 1.0)).ravel()
    weights = (half[:, None] * w[None, :]).ravel()
    vander = np.polynomial.legendre.legvander(x, order - 1)  # (order nodes, m)
    leg = (2.0 * np.arange(order)[:, None] + 1.0) / 2.0 * (w[None, :] * vander.T)
    for arr in (h, weights, leg):
        arr.setflags(write=False)
    return h, weights, leg


def _partial_weights(x_end: np.ndarray, n_panels: int, order: int) -> np.ndarray:
    """Weights ``W`` (n, n_h) with ``∫_0^{x_end} f dh ≈ W @ f`` on the composite GL nodes.

    Full panels before ``x_end`` use the GL weights; on the panel containing ``x_end`` the Legendre
    interpolant of the node values is integrated exactly, using
    ``∫_{-1}^{X} P_0 = X + 1`` and ``∫_{-1}^{X} P_m = (P_{m+1}(X) - P_{m-1}(X)) / (2m + 1)``.
    """
    h, w, leg = _panels(n_panels, order)
    x_end = np.clip(np.asarray(x_end, dtype=float), 0.0, 1.0)
    n = x_end.shape[0]
    panel = np.minimum((x_end * n_panels).astype(int), n_panels - 1)
    a = panel / n_panels
    half = 0.5 / n_panels
    xi = (x_end - a) / half - 1.0  # local coordinate in [-1, 1]
    p = np.polynomial.legendre.legvander(xi, order)  # (n, order + 1): P_0..P_order at xi
    integ = np.empty((n, order))
    integ[:, 0] = xi + 1.0
    m = np.arange(1, order)
    integ[:, 1:] = (p[:, 2:] - p[:, :-2]) / (2.0 * m + 1.0)
    local = half * integ @ leg  # (n, order): weights on the panel's nodes
    node_panel = np.repeat(np.arange(n_panels), order)
    weights = np.where(node_panel[None, :] < panel[:, None], w[None, :], 0.0)
    rows = np.arange(n)[:, None]
    cols = panel[:, None] * order + np.arange(order)[None, :]
    weights[rows, cols] = local
    return weights


def _check_sampled(arr, name: str, n_frames: int | None, n_h: int) -> np.ndarray:
    arr = np.asarray(arr, dtype=float)
    if arr.ndim != 3 or arr.shape[1:] != (n_h, 3) or (n_frames is not None and arr.shape[0] != n_frames):
        expected = f"({n_frames if n_frames is not None else 'n_frames'}, {n_h}, 3)"
        raise InputError(f"curve {name} must have shape {expected}, got {arr.shape}.")
    return arr


def arc_length_at(curve: FramedCurve, h_end, *, n_nodes: int = 64, order: int = 16) -> np.ndarray:
    """Arc length of ``curve`` from ``h = 0`` to a per-frame ``h_end``.

    Parameters
    ----------
    curve : FramedCurve
        Needs ``evaluate(h, nu=1)``.
    h_end : array_like, shape (n_frames,)
        Upper parameter per frame, clipped to [0, 1].
    n_nodes, order : int
        Composite Gauss-Legendre nodes on [0, 1] and nodes per panel.

    Returns
    -------
    s : ndarray, shape (n_frames,)
    """
    n_panels = _n_panels(n_nodes, order)
    h, _, _ = _panels(n_panels, order)
    d1 = np.asarray(curve.evaluate(h, nu=1), dtype=float)
    d1 = _check_sampled(d1, "evaluate(h, nu=1)", None, h.size)
    sigma = np.linalg.norm(d1, axis=-1)
    h_end = as_params(h_end, "h_end", n_frames=sigma.shape[0])
    weights = _partial_weights(h_end, n_panels, order)
    return np.einsum("nj,nj->n", weights, sigma)


def _n_panels(n_nodes: int, order: int) -> int:
    if order < 2 or n_nodes < order or n_nodes % order:
        raise InputError(
            f"`n_nodes` must be a positive multiple of `order` ({order}), got {n_nodes}."
        )
    return n_nodes // order


def _ph_rmf_normal(preimage: np.ndarray, h: np.ndarray, normal0: np.ndarray,
                   n_panels: int, order: int) -> np.ndarray:
    """First RMF normal of a PH curve ``r' = A i A*`` at the quadrature nodes, closed form.

    docs/ph_math.md §5: the Euler-Rodrigues frame ``e_k = A (i, j, k) A* / sigma`` rotated about
    ``e1`` by ``theta(h) = -∫_0^h chi1``, ``chi1 = 2 (u0 v' - u0' v - p q' + p' q) / sigma``,
    plus the anchor angle that puts ``n1(0)`` on ``normal0``. ``chi1`` is smooth, so the
    cumulative Legendre quadrature gives the angle to round-off (no step-size error, unlike
    double reflection). ``preimage`` is (n, 3, 4) scalar-first ``A0, A1, A2`` (quadratic
    Bernstein); returns (n, n_h, 3).
    """
    b = np.stack([(1 - h) ** 2, 2 * h * (1 - h), h**2], axis=-1)  # (n_h, 3) quadratic basis
    db = np.stack([-2 * (1 - h), 2 - 4 * h, 2 * h], axis=-1)

    def erf23(a):
        w, x, y, z = (a[..., i] for i in range(4))
        sig = w * w + x * x + y * y + z * z
        e2 = np.stack([2 * (x * y - w * z), w * w - x * x + y * y - z * z, 2 * (y * z + w * x)], -1)
        e3 = np.stack([2 * (x * z + w * y), 2 * (y * z - w * x), w * w - x * x - y * y + z * z], -1)
        return e2 / sig[..., None], e3 / sig[..., None], sig

    a = b @ preimage  # (n, n_h, 4)
    da = db @ preimage
    e2, e3, sig = erf23(a)
    w, x, y, z = (a[..., i] for i in range(4))
    dw, dx, dy, dz = (da[..., i] for i in range(4))
    chi1 = 2.0 * (w * dx - dw * x - y * dz + dy * z) / sig
    theta = -(chi1 @ _partial_weights(h, n_panels, order).T)  # (n, n_h)
    e2_0, e3_0, _ = erf23(preimage[:, :1])  # A(0) = A0
    theta0 = np.arctan2(np.einsum("ni,ni->n", normal0, e3_0[:, 0]),
                        np.einsum("ni,ni->n", normal0, e2_0[:, 0]))
    ang = theta + theta0[:, None]
    return np.cos(ang)[..., None] * e2 + np.sin(ang)[..., None] * e3


# --------------------------------------------------------------------------------------------
# Tube lengths
# --------------------------------------------------------------------------------------------


def tube_lengths(
    curve: FramedCurve,
    radius_base,
    radius_tip,
    angles_rad,
    h_end=None,
    normal0=None,
    *,
    n_nodes: int = 32,
    order: int = 16,
    radius_profile: str = "arc-length",
    frame: str = "auto",
) -> np.ndarray:
    """Lengths of the tubes offset from a backbone and carried by its base-anchored RMF.

    Each tube is ``T_i(h) = r(h) + rho(h)(cos psi_i n1(h) + sin psi_i n2(h))`` (module docstring;
    thesis §4.2), and its length is ``∫_0^{h_end} |T_i'(h)| dh`` by composite Gauss-Legendre
    quadrature.

    Parameters
    ----------
    curve : FramedCurve
        Backbone with ``evaluate(h, nu)`` for ``nu`` = 1, 2 and ``rmf(h, normal0)``; every method
        returns shape (n_frames, n_h, 3).
    radius_base, radius_tip : float or array_like, shape (n_frames,)
        Tube offset at the base (``h = 0``) and at the tip (``h = 1``), mm.
    angles_rad : array_like, shape (n_tubes,)
        Tube angles ``psi_i`` in the base frame, from ``n1(0)`` toward ``n2(0)``.
    h_end : array_like, shape (n_frames,), optional
        Upper parameter per frame (e.g. the junction's ``h`` for section-1 lengths); default 1.
        The radius still follows the *whole* backbone's arc-length fraction.
    normal0 : array_like, shape (n_frames, 3), optional
        Base frame x; projected onto the plane normal to the base tangent. Default (1, 0, 0).
    n_nodes, order : int
        Total quadrature nodes on [0, 1] and nodes per panel (``n_nodes`` a multiple of
        ``order``). The default 32 (two 16-node panels) agrees with 128 nodes to 1e-12 mm
        on CBHA-size PH quintic backbones (tests/unit/test_kinematics_tubes.py).
    radius_profile : {"arc-length", "parameter"}
        Radius linear in the arc-length fraction ``s(h)/S`` (default) or in ``h``.
    frame : {"auto", "curve"}
        ``"auto"``: for a PH curve exposing ``preimage`` (n_frames, 3, 4) (``r' = A i A*``,
        e.g. ``QuinticPHCurve``) the RMF comes from the closed-form Euler-Rodrigues frame and
        its twist integral (docs/ph_math.md §5; exact to round-off and ~100x faster than double
        reflection); otherwise, and with ``"curve"``, from ``curve.rmf``.

    Returns
    -------
    lengths : ndarray, shape (n_frames, n_tubes)
    """
    return tube_lengths_many(curve, radius_base, radius_tip, angles_rad, [h_end], normal0,
                         n_nodes=n_nodes, order=order, radius_profile=radius_profile,
                         frame=frame)[0]


@lru_cache(maxsize=32)
def _bernstein_nodes(n_panels: int, order: int, degree: int) -> np.ndarray:
    """Bernstein basis of ``degree`` at the composite nodes, shape (n_h, degree + 1)."""
    h, _, _ = _panels(n_panels, order)
    out = bernstein(h, degree)
    out.setflags(write=False)
    return out


def _dot3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Dot product over a last axis of length 3 (faster than einsum for large batches)."""
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2]


def _derivatives(curve, h, n_panels, order):
    """Return ``r'`` and ``r''`` at the nodes, shape (n, n_h, 3) each.

    From the control points for polynomial Bezier curves (cached basis, one matmul), else from
    ``curve.evaluate``.
    """
    cp = getattr(curve, "control_points", None)
    if isinstance(curve, BezierCurve) and isinstance(cp, np.ndarray) and cp.shape[1] >= 3:
        k = cp.shape[1] - 1
        d1 = k * np.diff(cp, axis=1)
        d2 = (k - 1) * np.diff(d1, axis=1)
        b1 = _bernstein_nodes(n_panels, order, k - 1)
        b2 = _bernstein_nodes(n_panels, order, k - 2)
        return b1 @ d1, b2 @ d2
    d1 = _check_sampled(curve.evaluate(h, nu=1), "evaluate(h, nu=1)", None, h.size)
    d2 = _check_sampled(curve.evaluate(h, nu=2), "evaluate(h, nu=2)", d1.shape[0], h.size)
    return d1, d2


@dataclass(frozen=True)
class _Nodes:
    """A backbone at the composite Gauss-Legendre nodes: derivatives and its base-anchored RMF."""

    n_panels: int
    order: int
    h: np.ndarray       # (n_h,)
    w: np.ndarray       # (n_h,)
    d1: np.ndarray      # (n, n_h, 3) r'
    d2: np.ndarray      # (n, n_h, 3) r''
    n1: np.ndarray      # (n, n_h, 3) RMF normal, n1(0) = base x
    n2: np.ndarray      # (n, n_h, 3) t x n1
    sigma: np.ndarray   # (n, n_h) |r'|


def _node_frame(curve, normal0, n_nodes: int, order: int, frame: str) -> _Nodes:
    """Derivatives and RMF of ``curve`` at the nodes (the shared part of every tube integral)."""
    if frame not in ("auto", "curve"):
        raise InputError(f"`frame` must be 'auto' or 'curve', got {frame!r}.")
    n_panels = _n_panels(n_nodes, order)
    h, w, _ = _panels(n_panels, order)

    d1, d2 = _derivatives(curve, h, n_panels, order)
    n = d1.shape[0]
    # Anchor: base x projected on the plane normal to the base tangent (Gram-Schmidt).
    t0 = np.asarray(curve.evaluate(np.array([0.0]), nu=1), dtype=float)[:, 0, :]
    t0 = t0 / np.linalg.norm(t0, axis=-1, keepdims=True)
    if normal0 is None:
        normal0 = np.broadcast_to(np.array([1.0, 0.0, 0.0]), (n, 3))
    normal0 = as_points(normal0, "normal0", n_frames=n)
    normal0 = normal0 - np.einsum("ni,ni->n", normal0, t0)[:, None] * t0
    norm0 = np.linalg.norm(normal0, axis=-1)
    if np.any(norm0 < 1e-9):
        raise InputError("`normal0` must not be parallel to the base tangent.")
    normal0 = normal0 / norm0[:, None]

    preimage = getattr(curve, "preimage", None) if frame == "auto" else None
    if isinstance(preimage, np.ndarray) and preimage.shape == (n, 3, 4):
        n1 = _ph_rmf_normal(preimage, h, normal0, n_panels, order)
    else:
        _, n1, _ = curve.rmf(h, normal0=normal0)
        n1 = _check_sampled(n1, "rmf(h)[1]", n, h.size)
    sigma = np.sqrt(_dot3(d1, d1))  # (n, n_h)
    n2 = np.cross(d1, n1) / sigma[..., None]  # right-handed (t, n1, n2): n2(0) = base y
    return _Nodes(n_panels, order, h, w, d1, d2, n1, n2, sigma)


def tube_lengths_many(curve, radius_base, radius_tip, angles_rad, h_ends, normal0=None, *,
                      n_nodes=32, order=16, radius_profile="arc-length", frame="auto"):
    """:func:`tube_lengths` for several upper limits at once (one integrand, several weights).

    ``h_ends`` is a list of per-frame upper parameters (each (n_frames,) or ``None`` for 1);
    returns a list of (n_frames, n_tubes) length arrays, one per entry (same options as
    :func:`tube_lengths`).
    """
    if radius_profile not in ("arc-length", "parameter"):
        raise InputError(
            f"`radius_profile` must be 'arc-length' or 'parameter', got {radius_profile!r}."
        )
    angles = np.atleast_1d(np.asarray(angles_rad, dtype=float))
    if angles.ndim != 1 or not np.all(np.isfinite(angles)):
        raise InputError(f"`angles_rad` must be a 1-D array of angles, got shape {angles.shape}.")
    nodes = _node_frame(curve, normal0, n_nodes, order, frame)
    n_panels, h, w = nodes.n_panels, nodes.h, nodes.w
    d2, n1, n2, sigma = nodes.d2, nodes.n1, nodes.n2, nodes.sigma
    n = sigma.shape[0]
    r_base = as_params(radius_base, "radius_base", n_frames=n)
    r_tip = as_params(radius_tip, "radius_tip", n_frames=n)
    checked = []
    for h_end in h_ends:
        if h_end is not None:
            h_end = as_params(h_end, "h_end", n_frames=n)
            if not np.all(np.isfinite(h_end)) or np.any((h_end < 0) | (h_end > 1)):
                raise InputError("`h_end` must lie in [0, 1].")
        checked.append(h_end)

    total = sigma @ w  # S, (n,)
    if radius_profile == "arc-length":
        # s at every node: integrate sigma's Legendre interpolant up to each node.
        cumul = _partial_weights(h, n_panels, order)  # (n_h, n_h)
        frac = (sigma @ cumul.T) / total[:, None]
        drho = (r_tip - r_base)[:, None] * sigma / total[:, None]
    else:
        frac = np.broadcast_to(h, sigma.shape)
        drho = np.broadcast_to((r_tip - r_base)[:, None], sigma.shape)
    rho = r_base[:, None] + (r_tip - r_base)[:, None] * frac

    a1 = _dot3(d2, n1)  # r''·n1
    a2 = _dot3(d2, n2)  # r''·n2
    c, s = np.cos(angles), np.sin(angles)
    k_over = rho / sigma
    r2m = a1[..., None] * c + a2[..., None] * s  # (n, n_h, n_tubes): r''·m_i
    speed = np.sqrt((sigma[..., None] - k_over[..., None] * r2m) ** 2 + drho[..., None] ** 2)
    out = []
    for h_end in checked:
        if h_end is None:
            out.append(w @ speed)
        else:
            weights = _partial_weights(h_end, n_panels, order)
            out.append((weights[:, None, :] @ speed)[:, 0, :])
    return out


def section_tube_lengths(curve: FramedCurve, arm, h_ends, normal0=None, *, n_nodes: int = 64,
                         order: int = 16, frame: str = "auto") -> np.ndarray:
    """Every actuator's length at every section end of an N-section arm (the ``L{k}_{a}`` table).

    Actuator ``a`` of section ``k`` is the offset curve
    ``T(h) = r(h) + rho_j(h) (cos psi n1(h) + sin psi n2(h))`` on the base-anchored RMF
    (:func:`tube_lengths`), integrated section by section from the base to the end of section k:
    in section ``j`` (``h`` from ``h_ends[:, j-1]`` to ``h_ends[:, j]``) its radius ``rho_j`` is
    linear in arc length from section j's base radius at the section's start to its tip radius
    at the section's end. Each section's integrand uses its own (smooth) radius line, so the
    piecewise radius costs no accuracy: ``∫_{h_{j-1}}^{h_j} = W(h_j) f_j - W(h_{j-1}) f_j`` with
    the partial Gauss-Legendre weights of :func:`tube_lengths`.

    With one linear taper over the whole arm and ``h_ends`` at the nominal arc-length fractions
    this is :func:`tube_lengths_many` at those ends (the CBHA's PH-IKM).

    Parameters
    ----------
    curve : FramedCurve
        Backbones, base -> tip over ``h`` in [0, 1].
    arm : ArmGeometry or config
        Section radii and actuator angles.
    h_ends : array_like, shape (n_frames, N)
        Curve parameter of every section end, non-decreasing in [0, 1] (the last is normally 1).
    normal0 : array_like, shape (n_frames, 3), optional
        Base frame x (where the actuator angles start); default (1, 0, 0).
    n_nodes, order : int
        Composite Gauss-Legendre nodes on [0, 1] and nodes per panel.
    frame : {"auto", "curve"}
        As :func:`tube_lengths`.

    Returns
    -------
    lengths : ndarray, shape (n_frames, n_columns)
        In ``arm.columns`` order (``L1_1 .. LN_m``), mm.
    """
    arm = as_arm(arm)
    nodes = _node_frame(curve, normal0, n_nodes, order, frame)
    sigma = nodes.sigma
    n, n_sec = sigma.shape[0], arm.n_sections
    ends = np.asarray(h_ends, dtype=float)
    if ends.ndim == 1:
        ends = ends[None, :]
    if ends.shape != (n, n_sec):
        raise InputError(f"`h_ends` must have shape ({n}, {n_sec}), got {np.shape(h_ends)}.")
    if (not np.all(np.isfinite(ends)) or np.any((ends < 0) | (ends > 1))
            or np.any(np.diff(ends, axis=1) < 0)):
        raise InputError("`h_ends` must be non-decreasing in [0, 1] along each row.")
    cumul = _partial_weights(nodes.h, nodes.n_panels, nodes.order)  # (n_h, n_h)
    s_nodes = sigma @ cumul.T  # arc length at every node, (n, n_h)
    weights = [np.zeros_like(sigma)] + [_partial_weights(ends[:, j], nodes.n_panels, nodes.order)
                                        for j in range(n_sec)]
    s_end = [np.einsum("nh,nh->n", wt, sigma) for wt in weights]
    psi = arm.column_angles
    col_sec = arm.column_section
    a1, a2 = _dot3(nodes.d2, nodes.n1), _dot3(nodes.d2, nodes.n2)
    r2m = a1[..., None] * np.cos(psi) + a2[..., None] * np.sin(psi)  # (n, n_h, n_cols)
    out = np.zeros((n, psi.size))
    for j in range(n_sec):
        cols = col_sec >= j  # actuators of sections j+1.. run through section j
        r_base, r_tip = arm.section_radii[j]
        span = s_end[j + 1] - s_end[j]
        slope = np.where(span > 0, (r_tip - r_base) / np.where(span > 0, span, 1.0), 0.0)
        rho = r_base + slope[:, None] * (s_nodes - s_end[j][:, None])
        drho = slope[:, None] * sigma
        speed = np.sqrt((sigma[..., None] - (rho / sigma)[..., None] * r2m[..., cols]) ** 2
                        + drho[..., None] ** 2)
        dw = weights[j + 1] - weights[j]
        out[:, cols] += np.einsum("nh,nhc->nc", dw, speed)
    return out
