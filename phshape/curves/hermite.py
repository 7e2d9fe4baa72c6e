"""The ordinary cubic Hermite interpolant (thesis eq. 3.20) and its Bezier form.

``hermite`` and ``bezier`` are the same cubic: the Hermite basis with end derivatives
``ds``, ``df`` equals the Bezier cubic ``[Ps, Ps + ds/3, Pf - df/3, Pf]`` (thesis eqs. 3.64,
3.73, 3.74). Both are kept because the thesis compares them. The thesis calls the Bezier one a
"cubic PH" curve; it is not PH in general (docs/ph_math.md §4.1, §8.5): see ``cubic-ph`` for the
genuine PH cubic.
"""

from __future__ import annotations

import numpy as np

from phshape.curves._hermite import prepare_hermite, status_from_reason
from phshape.curves.base import BezierCurve

__all__ = ["HermiteCurve", "CubicBezierCurve"]


class HermiteCurve(BezierCurve):
    """Cubic Hermite interpolant, stored as a cubic Bezier (control points (n_frames, 4, 3))."""

    family = "hermite"

    @classmethod
    def from_hermite(cls, base, base_tangent, tip, tip_tangent, *, tangent_scale="raw",
                     length=None):
        """Build from Hermite data.

        Parameters
        ----------
        base, base_tangent, tip, tip_tangent : array_like, shape (n_frames, 3) or (3,)
            End points (mm) and end derivatives ``r'(0)``, ``r'(1)`` after ``tangent_scale``.
        tangent_scale : {"raw", "chord", "length"}
        length : array_like, shape (n_frames,), optional

        Returns
        -------
        HermiteCurve
        """
        ps, ds, pf, df, reason = prepare_hermite(base, base_tangent, tip, tip_tangent,
                                                 tangent_scale=tangent_scale, length=length)
        cp = np.stack([ps, ps + ds / 3.0, pf - df / 3.0, pf], axis=1)  # thesis eq. 3.64
        return cls(cp, status=status_from_reason(reason), reason=reason)


class CubicBezierCurve(HermiteCurve):
    """The thesis's Bezier cubic ``P1 = P0 + ds/3, P2 = P3 - df/3``; same curve as ``hermite``."""

    family = "bezier"
