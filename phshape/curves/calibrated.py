"""The calibrated quintic (family ``quintic-ph-cal``): the min-energy quintic PH curve with P2, P3
moved by a junction calibration (thesis section 3.8).

The calibration (:class:`phshape.learn.calibration.Calibration`) moves the quintic's middle
control points so that the curve passes through (or near) the tracked levels; the result is a
degree-5 Bezier curve that is **no longer Pythagorean-hodograph**: its length and energies come
from the generic Gauss-Legendre quadrature of :class:`~phshape.curves.BezierCurve`, not from the
PH closed forms.

It is registered like any family so the pipeline can treat it as one, but it cannot be built
from Hermite data alone: :meth:`CalibratedQuinticCurve.from_hermite` raises and names the way to
make one (a calibration applied to a ``quintic-ph`` curve, ``--calibration FILE`` on the CLI).
The class attributes say so: :attr:`base_family` is the family the calibration corrects and
:attr:`needs_calibration` is True.
"""

from __future__ import annotations

from phshape.curves.base import BezierCurve
from phshape.curves.quintic_ph import QuinticPHCurve
from phshape.errors import InputError

__all__ = ["CalibratedQuinticCurve"]


class CalibratedQuinticCurve(BezierCurve):
    """Quintic Bezier curves corrected by a junction calibration, one per frame (not PH).

    Parameters
    ----------
    control_points : array_like, shape (n_frames, 6, 3)
        The corrected control points (mm, base frame).
    status, reason : array_like of str, shape (n_frames,), optional
        As :class:`~phshape.curves.BezierCurve`; the calibration marks frames it could not
        correct ``"calibration-failed"``.
    """

    family = "quintic-ph-cal"
    #: The family whose curves the calibration corrects.
    base_family = "quintic-ph"
    #: Built by applying a calibration, never from Hermite data alone.
    needs_calibration = True
    #: The corrected curve is not Pythagorean-hodograph.
    is_ph = False
    #: The options of the curves it corrects (they are built by the base family).
    OPTIONS = QuinticPHCurve.OPTIONS
    reference_rank = 1

    def __init__(self, control_points, *, status=None, reason=None) -> None:
        super().__init__(control_points, status=status, reason=reason)
        if self.degree != 5:
            raise InputError(
                f"a {self.family} curve is a quintic: `control_points` must have shape "
                f"(n_frames, 6, 3), got {self.control_points.shape}."
            )

    @classmethod
    def from_hermite(cls, base, base_tangent, tip, tip_tangent, **options):
        """Not available: a calibrated quintic needs a calibration, not only Hermite data.

        Raises
        ------
        InputError
            Always; build a ``quintic-ph`` curve and apply a calibration
            (``Calibration.apply_curve``, or ``--calibration FILE`` on the command line).
        """
        raise InputError(
            f"the {cls.family} curve is a {cls.base_family} curve corrected by a calibration: "
            "it cannot be built from a pose alone; pass --calibration FILE (made by "
            "`phshape calibrate`)."
        )
