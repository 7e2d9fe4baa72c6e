"""PH-based inverse and forward kinematics of a two-section, three-tube arm (thesis ch. 4).

Conventions
-----------
* Millimetres and radians; arrays batch first (points ``(n_frames, 3)``, lengths
  ``(n_frames, 3)``, per-frame scalars ``(n_frames,)``); poses are given in any frame, with the
  base frame's x axis ``normal0`` (default (1, 0, 0)) fixing where the tube angles start.
* **PH-IKM** (thesis §4.2, eqs. 4.1-4.6): per frame the quintic PH backbone from the base pose to
  the tip pose (``phshape.curves`` family ``"quintic-ph"``, min-energy selection by default, end
  derivatives scaled to the chord); the backbone length is the PH closed form (docs/ph_math.md §2.2,
  [1] eq. 62); the total tube lengths ``L1..L3`` (base -> tip) are the lengths of the offset tubes
  carried by the base-anchored RMF with the radius linear in arc length from ``R1`` to ``R2``
  (:func:`phshape.kinematics.tubes.tube_lengths`); the section-1 lengths ``l1..l3``
  (base -> junction) integrate the same tubes up to the junction's parameter ``h_j``: the tracked
  junction's when given (``junction_source = "tracked"``), else the ``h`` where the arc length is
  the nominal fraction ``section1 / (section1 + section2)`` of the backbone length (``"nominal"``,
  from the exact PH arc-length polynomial [1] §2.2).
* **N sections** (:func:`ph_ik_sections`): the same single backbone base -> tip; every section
  end at the tracked junction of that section where given, else at the nominal arc-length
  fraction ``(l_1 + .. + l_k) / (l_1 + .. + l_N)``; every actuator's length at every section end
  (the ``L{k}_{a}`` table) by :func:`phshape.kinematics.tubes.section_tube_lengths` (per-section
  radius tapers).
* **PH-FKM** (thesis §4.4, eqs. 4.10-4.22) inverts this model: :mod:`phshape.kinematics.ph_forward`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from phshape.arrays import as_params, as_points
from phshape.curves import get_family
from phshape.errors import InputError
from phshape.geometry.bezier import bernstein
from phshape.kinematics.tubes import as_arm, as_robot, section_tube_lengths, tube_lengths_many

__all__ = ["BACKBONE_FAMILIES", "PHIKResult", "PHSectionsIKResult", "backbone_curve", "ph_ik",
           "ph_ik_sections", "h_at_arc_fraction"]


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
    ``s_k = (1/5) Σ_{j<k} sigma_j`` (docs/ph_math.md §2.2; [1] eq. 24), solved by Newton with a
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
        # a converged step (|step| <= tol, f == 0 included) is taken as it is: at the root h
        # is a bracket end itself, and moving it to the bracket's middle would start over
        final = np.abs(step) <= tol
        out = ~final & (~np.isfinite(new) | (new <= lo) | (new >= hi))
        new = np.where(out, 0.5 * (lo + hi), new)
        done = np.abs(new - h) <= tol
        h = new
        if np.all(done | ~np.isfinite(h)):
            break
    return h


#: Backbone families of the PH-IKM (:func:`ph_ik`, :func:`ph_ik_sections`).
BACKBONE_FAMILIES = ("quintic-ph", "quintic-ph-length")


def backbone_curve(family, base, base_tangent, tip, tip_tangent, *, tangent_scale, length,
                   selection, energy, nominal_length, **options):
    """The PH-IKM backbone: ``quintic-ph`` (min-energy quintic, ``selection``/``energy``), or
    ``quintic-ph-length`` (the PH quintic of prescribed arc length ``length``, default
    ``nominal_length``: the arm's section-length sum; issue 25 part 4)."""
    if family not in BACKBONE_FAMILIES:
        raise InputError(f"`family` must be one of {', '.join(BACKBONE_FAMILIES)}, got "
                         f"{family!r}.")
    cls = get_family(family)
    if getattr(cls, "needs_length", False):
        return cls.from_hermite(base, base_tangent, tip, tip_tangent,
                                tangent_scale="raw" if tangent_scale == "length" else
                                tangent_scale,
                                length=nominal_length if length is None else length, **options)
    return cls.from_hermite(base, base_tangent, tip, tip_tangent, tangent_scale=tangent_scale,
                            length=length, selection=selection, energy=energy, **options)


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
    family: str = "quintic-ph",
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
    family : {"quintic-ph", "quintic-ph-length"}
        The backbone (:func:`backbone_curve`): with ``quintic-ph-length`` its arc length is
        ``length`` (default the nominal section-length sum) and ``tangent_scale`` only
        validates the tangents.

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
    curve = backbone_curve(family, base, base_tangent, tip, tip_tangent,
                           tangent_scale=tangent_scale, length=length, selection=selection,
                           energy=energy, nominal_length=float(sum(robot.section_lengths)),
                           **options)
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
class PHSectionsIKResult:
    """Per-frame result of :func:`ph_ik_sections`.

    Attributes
    ----------
    lengths : ndarray, shape (n_frames, n_columns)
        Every actuator's length at its section end, columns ``columns`` (mm); NaN where
        ``status != "ok"``.
    columns : tuple of str
        ``L1_1 .. LN_m`` (:attr:`phshape.kinematics.ArmGeometry.columns`).
    backbone_length : ndarray, shape (n_frames,)
        PH closed-form arc length (mm).
    section_h : ndarray, shape (n_frames, N)
        Curve parameter of every section end (the last is 1).
    section_source : ndarray of str, shape (n_frames, N - 1)
        Per inner section end: ``"tracked"`` (from the given junction) or ``"nominal"``.
    status : ndarray of str, shape (n_frames,)
        The curve's status (``"ok"``, ``"no-solution"``, ``"invalid-input"``).
    curve : QuinticPHCurve
        The backbones.
    """

    lengths: np.ndarray
    columns: tuple[str, ...]
    backbone_length: np.ndarray
    section_h: np.ndarray
    section_source: np.ndarray
    status: np.ndarray
    curve: object

    @property
    def success(self) -> np.ndarray:
        """``status == "ok"``, shape (n_frames,)."""
        return self.status == "ok"


def _section_ends(good, arm, tracked: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Section-end parameters (k, N) and "tracked"/"nominal" (k, N-1) from tracked h (NaN = none).

    Tracked values that would run backwards along the backbone (noise near a neighbour) are
    raised to the previous end (``np.maximum.accumulate``), so the table stays a path length.
    """
    k, n_sec = tracked.shape[0], arm.n_sections
    ends = np.ones((k, n_sec))
    use = np.isfinite(tracked)
    for j in range(n_sec - 1):
        col = tracked[:, j]
        if not np.all(use[:, j]):
            col = np.where(use[:, j], col, h_at_arc_fraction(good, arm.end_fractions[j]))
        ends[:, j] = col
    ends = np.maximum.accumulate(np.clip(ends, 0.0, 1.0), axis=1)
    return ends, np.where(use, "tracked", "nominal")


def ph_ik_sections(
    base,
    base_tangent,
    tip,
    tip_tangent,
    arm,
    *,
    junctions=None,
    section_h=None,
    selection: str = "min-energy",
    energy: str = "bending",
    tangent_scale: str = "chord",
    length=None,
    normal0=None,
    n_nodes: int = 64,
    family: str = "quintic-ph",
) -> PHSectionsIKResult:
    """PH-IKM of an N-section arm: every actuator's length at every section end.

    One quintic PH backbone from the base pose to the tip pose, as :func:`ph_ik`; the end of
    section k at the tracked junction of section k (``junctions`` / ``section_h``) where given,
    else at the nominal arc-length fraction; lengths by
    :func:`phshape.kinematics.tubes.section_tube_lengths` (RMF anchored at base x, per-section
    radius tapers).

    Parameters
    ----------
    base, base_tangent, tip, tip_tangent : array_like, shape (n_frames, 3)
        End points (mm) and tangent directions.
    arm : ArmGeometry or config
        Section lengths, radii, actuator angles.
    junctions : array_like, shape (n_frames, N - 1, 3), optional
        Tracked end point of sections 1..N-1 (NaN where not tracked): its closest backbone
        point gives that end's ``h``.
    section_h : array_like, shape (n_frames, N - 1), optional
        The ends' parameters directly (NaN = nominal); not with ``junctions``.
    selection, energy, tangent_scale, length, normal0, family :
        As :func:`ph_ik`.
    n_nodes : int
        Gauss-Legendre nodes of the length quadrature (the default agrees with a dense polyline
        oracle to 1e-8 mm on bent 3-section arms, tests/kinematics/test_sections.py).

    Returns
    -------
    PHSectionsIKResult
    """
    arm = as_arm(arm)
    if junctions is not None and section_h is not None:
        raise InputError("give `junctions` or `section_h`, not both.")
    curve = backbone_curve(family, base, base_tangent, tip, tip_tangent,
                           tangent_scale=tangent_scale, length=length, selection=selection,
                           energy=energy, nominal_length=arm.total_length)
    status = np.asarray(curve.status).astype(str)
    n, n_sec = status.shape[0], arm.n_sections
    ok = status == "ok"
    good = curve if np.all(ok) else (curve.take(np.flatnonzero(ok)) if np.any(ok) else None)
    lengths = np.full((n, len(arm.columns)), np.nan)
    ends_all = np.full((n, n_sec), np.nan)
    source = np.full((n, n_sec - 1), "nominal", dtype=object)
    if good is not None:
        idx = np.flatnonzero(ok)
        tracked = np.full((idx.size, n_sec - 1), np.nan)
        if section_h is not None:
            sh = np.asarray(section_h, dtype=float).reshape(n, n_sec - 1)
            tracked = sh[idx].copy()
            if np.any(np.isfinite(tracked) & ((tracked < 0) | (tracked > 1))):
                raise InputError("`section_h` must lie in [0, 1].")
        elif junctions is not None and n_sec > 1:
            pts = np.asarray(junctions, dtype=float)
            if pts.shape != (n, n_sec - 1, 3):
                raise InputError(f"`junctions` must have shape ({n}, {n_sec - 1}, 3), got "
                                 f"{pts.shape}.")
            pts = pts[idx]
            have = np.all(np.isfinite(pts), axis=2)
            if np.any(have):
                hh = np.asarray(good.closest_point(np.where(have[..., None], pts, 0.0)).h,
                                dtype=float)
                tracked = np.where(have, hh, np.nan)
        ends, src = _section_ends(good, arm, tracked)
        n0 = None if normal0 is None else as_points(normal0, "normal0", n_frames=n)[idx]
        lengths[idx] = section_tube_lengths(good, arm, ends, normal0=n0, n_nodes=n_nodes)
        ends_all[idx] = ends
        source[idx] = src
    return PHSectionsIKResult(
        lengths=lengths,
        columns=arm.columns,
        backbone_length=np.where(ok, np.asarray(curve.length(), dtype=float), np.nan),
        section_h=ends_all,
        section_source=source.astype(str),
        status=status,
        curve=curve,
    )
