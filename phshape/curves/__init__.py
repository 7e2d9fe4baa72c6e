"""phshape.curves: curve families built from Hermite data, batch-first over frames.

Registry (the keys are the CLI names)::

    hermite     HermiteCurve       cubic Hermite (thesis eq. 3.20)
    bezier      CubicBezierCurve   the same cubic in Bezier form (thesis 3.64/3.73/3.74);
                                   the thesis's "cubic PH", which is not PH in general
    cubic-ph    CubicPHCurve       genuine spatial PH cubic, G1 (docs/ph_math.md §4.2)
    quintic-ph  QuinticPHCurve     spatial PH quintic C1 Hermite (docs/ph_math.md §2), selections
                                   min-energy (default), cc, zero
    arc         ArcCurve           constant-curvature arc through the tip
    quintic-ph-length  QuinticLengthCurve  spatial PH quintic through G1 data with a
                                   prescribed arc length (Farouki 2019); needs ``length``
                                   (``needs_length``)

Derived (``DERIVED_FAMILIES``, also found by ``get_family``; not built from Hermite data)::

    quintic-ph-cal  CalibratedQuinticCurve  quintic-ph with P2, P3 moved by a junction
                                            calibration (not PH; ``needs_calibration``)

Every family: ``cls.from_hermite(base, base_tangent, tip, tip_tangent, *, tangent_scale="raw",
length=None, **options)``; every curve: ``status``, ``control_points``, ``evaluate(h, nu)``,
``length()``, ``curvature(h)``, ``torsion(h)``, ``bending_energy()``, ``total_energy()``,
``closest_point(points)``, ``rmf(h, normal0)``, ``take(indices)``. ``BezierCurve(control_points)``
is the generic polynomial Bezier curve (family ``"bezier<k>"``).
"""

from __future__ import annotations

from phshape.curves._hermite import TANGENT_SCALES
from phshape.curves.arc import ArcCurve
from phshape.curves.base import STRAIGHT_TOL, BezierCurve, ClosestPoint, CurveBase
from phshape.curves.calibrated import CalibratedQuinticCurve
from phshape.curves.cubic_ph import CubicPHCurve
from phshape.curves.hermite import CubicBezierCurve, HermiteCurve
from phshape.curves.quintic_length import QuinticLengthCurve
from phshape.curves.quintic_ph import QuinticPHCurve
from phshape.errors import UsageError

CURVE_FAMILIES = {
    "hermite": HermiteCurve,
    "bezier": CubicBezierCurve,
    "cubic-ph": CubicPHCurve,
    "quintic-ph": QuinticPHCurve,
    "arc": ArcCurve,
    "quintic-ph-length": QuinticLengthCurve,
}

#: Families derived from a registered one by a learned model, not built from Hermite data
#: (their ``from_hermite`` raises; ``base_family`` and ``needs_calibration`` say how to get one).
DERIVED_FAMILIES = {
    "quintic-ph-cal": CalibratedQuinticCurve,
}


def get_family(name: str):
    """Curve class registered under ``name``.

    Raises
    ------
    UsageError
        Unknown name (an :class:`~phshape.errors.InputError`; exit code 2 on the command
        line); the message lists the valid ones.
    """
    try:
        return CURVE_FAMILIES[name]
    except (KeyError, TypeError):
        pass
    try:
        return DERIVED_FAMILIES[name]
    except (KeyError, TypeError):
        raise UsageError(
            f"unknown curve family {name!r}; valid families: {', '.join(CURVE_FAMILIES)}."
        ) from None


def hermite_family(name: str, corrected: bool = False):
    """The class whose ``from_hermite`` builds the curves of family ``name``.

    The family itself; for a derived family that a calibration corrects
    (``needs_calibration``) and ``corrected`` True, its ``base_family`` (the calibration then
    corrects those curves). A derived family without a calibration is its own class, whose
    ``from_hermite`` raises and names what is missing.
    """
    cls = get_family(name)
    if corrected and getattr(cls, "needs_calibration", False):
        return get_family(cls.base_family)
    return cls


def reference_family(names):
    """The reference curve of a comparison among ``names``: the one of lowest
    ``reference_rank`` (the PH quintic, its calibrated form, the PH cubic), else the first."""
    ranked = [(get_family(nm).reference_rank, i, nm) for i, nm in enumerate(names)
              if get_family(nm).reference_rank is not None]
    return min(ranked)[2] if ranked else names[0]


__all__ = [
    "CURVE_FAMILIES",
    "DERIVED_FAMILIES",
    "STRAIGHT_TOL",
    "TANGENT_SCALES",
    "ArcCurve",
    "BezierCurve",
    "CalibratedQuinticCurve",
    "ClosestPoint",
    "CubicBezierCurve",
    "CubicPHCurve",
    "CurveBase",
    "HermiteCurve",
    "QuinticLengthCurve",
    "QuinticPHCurve",
    "get_family",
    "hermite_family",
    "reference_family",
]
