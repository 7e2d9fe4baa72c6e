"""Spatial PH quintic C1 Hermite interpolants (Farouki et al. 2008; docs/ph_math.md §2, §3).

Construction (docs/ph_math.md §2.1), done in the *standard frame* of each frame's data: translate the
base to 0 and rotate so that ``di + df`` lies along ``+i`` (docs/ph_math.md §3; fallback axes: the chord,
then any perpendicular of ``di``), then use ``u = i`` and ``phi1 = 0``::

    A0 = sqrt|di| n_i exp(phi0 i),   A2 = sqrt|df| n_f exp(phi2 i)
    c  = 120 (pf - pi) - 15 (di + df)
    d  = c + 5 (A0 i A2* + A2 i A0*)
    B  = sqrt|d| n_d                 (phi1 = 0)
    A1 = B/4 - 3 (A0 + A2)/4

The curve depends on the two free angles ``(phi0, phi2)`` (a torus); they are reported in the
standard frame. The preimage (``A0, A1, A2``) is rotated back to the original frame (``u = i``
there too). Selections:

``min-energy``  global minimum of the chosen energy over the torus
                (:mod:`phshape.curves.quintic_search`); never above CC.
``cc``          the closed-form near-optimal choice of [1] eqs. (87)-(88) with the factor-2
                correction of ``w_h`` (docs/ph_math.md §2.4), then the HC rule for ``alpha``
                (:mod:`phshape.curves.quintic_closed_forms`).
``zero``        ``phi0 = phi2 = 0`` in standard form (STD-ZERO; rotation invariant).

Length bounds (thesis eq. 3.107) restrict ``beta = phi2 - phi0`` through the closed-form arc
length [1] eq. (62); they apply to ``min-energy`` only.

This module holds the class and its construction; the formulas live in
``quintic_closed_forms``, the energies in ``quintic_bending`` and ``quintic_total``, the search
in ``quintic_search``, their tuning constants in ``quintic_tuning``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from phshape.curves._hermite import prepare_hermite, status_from_reason
from phshape.curves.base import BezierCurve, readonly
from phshape.curves.quintic_bending import bending_energy
from phshape.curves.quintic_closed_forms import (
    TWO_PI,
    hodograph_coefficients,
    preimage,
    sigma_coefficients,
    standard_rotation,
)
from phshape.curves.quintic_search import EnergyProblem, min_energy_angles
from phshape.curves.quintic_total import total_energy
from phshape.curves.quintic_tuning import CHUNK, FD_CHUNK, FINAL_NODES
from phshape.errors import InputError
from phshape.geometry.bezier import bernstein
from phshape.geometry.quaternion import hopf_preimage, qmul, quat_from_matrix

__all__ = ["QuinticPHCurve", "SELECTIONS", "ENERGIES"]

SELECTIONS = ("min-energy", "cc", "zero")
ENERGIES = ("bending", "total")


@dataclass(frozen=True)
class _StandardData:
    """Hermite data of a batch in the standard frame (docs/ph_math.md §3)."""

    ps: np.ndarray      # (n, 3) base, original frame
    ds: np.ndarray      # (n, 3) base derivative, original frame
    pf: np.ndarray      # (n, 3) tip, original frame
    df: np.ndarray      # (n, 3) tip derivative, original frame
    rot: np.ndarray     # (n, 3, 3) rows map original -> standard coordinates
    di: np.ndarray      # (n, 3) base derivative, standard frame
    dfs: np.ndarray     # (n, 3) tip derivative, standard frame
    dp: np.ndarray      # (n, 3) tip - base, standard frame


def _standard_data(ps, ds, pf, df, good, frame):
    n = ps.shape[0]
    chord = pf - ps
    if frame == "standard":
        rot = standard_rotation(ds, df, chord, good)
    else:
        rot = np.broadcast_to(np.eye(3), (n, 3, 3)).copy()

    def to_std(v):
        return np.einsum("nij,nj->ni", rot, np.where(good[:, None], v, 1.0))

    return _StandardData(ps, ds, pf, df, rot, to_std(ds), to_std(df), to_std(chord))


def _choose_angles(std, selection, energy, lmin, lmax):
    """Free angles (phi0, phi2) in the standard frame, and the feasibility of the bounds."""
    n = std.di.shape[0]
    p0 = np.zeros(n)
    p2 = np.zeros(n)
    feasible = np.ones(n, dtype=bool)
    if selection == "zero":
        return p0, p2, feasible
    step = FD_CHUNK if (selection == "min-energy" and energy == "total") else CHUNK
    for lo in range(0, n, step):
        sl = slice(lo, lo + step)
        prob = EnergyProblem(std.di[sl], std.dfs[sl], std.dp[sl], energy, lmin[sl], lmax[sl])
        if selection == "cc":
            p0[sl], p2[sl] = prob.cc_angles()
        else:
            p0[sl], p2[sl], feasible[sl] = min_energy_angles(prob)
    return p0, p2, feasible


def _curve_from_angles(std, p0, p1, p2):
    """Control points (original frame) and preimage (original frame, ``u = i``)."""
    n = p0.shape[0]
    a0_0 = hopf_preimage(std.di, 0.0)
    a2_0 = hopf_preimage(std.dfs, 0.0)
    c = 120.0 * std.dp - 15.0 * (std.di + std.dfs)
    a0, a1, a2, _ = preimage(a0_0[:, None], a2_0[:, None], c[:, None], p0[:, None],
                             p2[:, None], p1[:, None])
    a0, a1, a2 = a0[:, 0], a1[:, 0], a2[:, 0]
    hod = hodograph_coefficients(a0, a1, a2)  # (n, 5, 3)
    cps = np.concatenate([np.zeros((n, 1, 3)), np.cumsum(hod / 5.0, axis=1)], axis=1)
    cps[:, 5] = std.dp  # p5 = pf exactly (the construction guarantees it up to rounding)
    cp = np.einsum("nkj,nji->nki", cps, std.rot) + std.ps[:, None, :]  # back: v = R^T v_std
    # the data fix p0, p1, p4, p5 ([1] eq. 46); store them exactly
    cp[:, 0], cp[:, 1] = std.ps, std.ps + std.ds / 5.0
    cp[:, 4], cp[:, 5] = std.pf - std.df / 5.0, std.pf
    q = quat_from_matrix(np.transpose(std.rot, (0, 2, 1)))
    pre = qmul(q[:, None, :], np.stack([a0, a1, a2], axis=1))
    return cp, pre


def _per_frame(value, n):
    return np.broadcast_to(np.asarray(value, dtype=float), (n,)).copy()


class QuinticPHCurve(BezierCurve):
    """Spatial PH quintic C1 Hermite interpolants (control points (n_frames, 6, 3)).

    A frozen value object: build it with :meth:`from_hermite`.

    Attributes
    ----------
    phi0, phi2 : ndarray, shape (n_frames,)
        Free angles in [0, 2 pi) in the standard frame (``u = i``, ``phi1 = 0``), or in the
        original frame for the internal ``frame="original"`` option.
    phi1 : ndarray, shape (n_frames,)
        Middle angle (0 unless given).
    preimage : ndarray, shape (n_frames, 3, 4)
        ``A0, A1, A2`` scalar-first, in the original coordinates with ``u = i``
        (``r'(t) = A(t) i A*(t)``).
    selection, energy : str
    """

    family = "quintic-ph"
    _frame_attrs = ("control_points", "status", "reason", "phi0", "phi1", "phi2", "preimage")
    #: The options :meth:`from_hermite` takes from a caller's pool (its test-only angles and
    #: ``frame`` are not among them), with their defaults.
    OPTIONS = {"selection": "min-energy", "energy": "bending", "min_length": None,
               "max_length": None}
    reference_rank = 0

    def __init__(self, control_points, *, status, reason, phi0, phi1, phi2, preimage,
                 selection, energy) -> None:
        super().__init__(control_points, status=status, reason=reason)
        self.phi0 = readonly(phi0)
        self.phi1 = readonly(phi1)
        self.phi2 = readonly(phi2)
        self.preimage = readonly(preimage)
        self.selection = selection
        self.energy = energy

    @classmethod
    def from_hermite(cls, base, base_tangent, tip, tip_tangent, *, tangent_scale="raw",
                     length=None, selection="min-energy", energy="bending", min_length=None,
                     max_length=None, phi0=None, phi2=None, phi1=None, frame="standard"):
        """Build from Hermite data.

        Parameters
        ----------
        base, base_tangent, tip, tip_tangent : array_like, shape (n_frames, 3) or (3,)
            End points (mm) and end derivatives ``r'(0)``, ``r'(1)`` (after ``tangent_scale``).
        tangent_scale : {"raw", "chord", "length"}
        length : array_like, shape (n_frames,), optional
            Backbone length for ``tangent_scale="length"``.
        selection : {"min-energy", "cc", "zero"}
            How the free angles are chosen (module docstring).
        energy : {"bending", "total"}
            Energy minimised by ``min-energy``.
        min_length, max_length : float or array_like, shape (n_frames,), optional
            Arc-length bounds for ``min-energy``; frames where they cannot be met get
            ``"no-solution"``.
        phi0, phi2 : float or array_like, shape (n_frames,), optional
            Explicit free angles (override ``selection``; used by tests).
        phi1 : float or array_like, shape (n_frames,), optional
            Explicit middle angle (default 0); only differences of the three angles matter.
        frame : {"standard", "original"}
            Internal: ``"original"`` solves with ``u = i`` in the given coordinates (the
            convention of [1]'s tables, not rotation invariant).

        Returns
        -------
        QuinticPHCurve
        """
        if selection not in SELECTIONS:
            raise InputError(f"`selection` must be one of {', '.join(SELECTIONS)}, "
                             f"got {selection!r}.")
        if energy not in ENERGIES:
            raise InputError(f"`energy` must be one of {', '.join(ENERGIES)}, got {energy!r}.")
        if frame not in ("standard", "original"):
            raise InputError(f"`frame` must be 'standard' or 'original', got {frame!r}.")
        ps, ds, pf, df, reason = prepare_hermite(base, base_tangent, tip, tip_tangent,
                                                 tangent_scale=tangent_scale, length=length)
        n = ps.shape[0]
        lmin = _per_frame(-np.inf if min_length is None else min_length, n)
        lmax = _per_frame(np.inf if max_length is None else max_length, n)
        status = status_from_reason(reason).astype(object)
        reason = reason.astype(object)
        std = _standard_data(ps, ds, pf, df, status == "ok", frame)
        explicit = phi0 is not None or phi2 is not None
        if explicit:
            p0 = _per_frame(0.0 if phi0 is None else phi0, n)
            p2 = _per_frame(0.0 if phi2 is None else phi2, n)
            feasible = np.ones(n, dtype=bool)
        else:
            p0, p2, feasible = _choose_angles(std, selection, energy, lmin, lmax)
        infeasible = (status == "ok") & ~feasible
        status[infeasible] = "no-solution"
        reason[infeasible] = "the length bounds cannot be met by a PH quintic for this pose"
        p1 = _per_frame(0.0 if phi1 is None else phi1, n)
        cp, pre = _curve_from_angles(std, p0, p1, p2)
        bad = status != "ok"
        cp[bad] = np.nan
        pre[bad] = np.nan
        return cls(cp, status=status.astype(str), reason=reason.astype(str),
                   phi0=np.where(bad, np.nan, np.mod(p0, TWO_PI)), phi1=p1,
                   phi2=np.where(bad, np.nan, np.mod(p2, TWO_PI)), preimage=pre,
                   selection="angles" if explicit else selection, energy=energy)

    # PH closed forms ----------------------------------------------------------------------
    def sigma_coefficients(self) -> np.ndarray:
        """Bernstein coefficients of the parametric speed ([1] eq. 24), shape (n_frames, 5)."""
        a = self.preimage
        return sigma_coefficients(a[:, 0], a[:, 1], a[:, 2])

    def speed(self, h) -> np.ndarray:
        """``sigma(h) = |A(h)|^2`` (exact polynomial speed), shape (n_frames, n_h), mm."""
        h = np.atleast_1d(np.asarray(h, dtype=float))
        return self.sigma_coefficients() @ bernstein(h, 4).T

    def length(self, n_nodes: int = 64) -> np.ndarray:
        """Exact arc length ``(sigma_0 + ... + sigma_4)/5`` (docs/ph_math.md §2.2), shape (n_frames,)."""
        return self.sigma_coefficients().sum(axis=1) / 5.0

    def bending_energy(self, n_nodes: int = 64) -> np.ndarray:
        """``int kappa^2 ds = int rho/sigma^3 dt`` (Gauss-Legendre), shape (n_frames,), 1/mm."""
        a = self.preimage
        with np.errstate(invalid="ignore", divide="ignore"):
            return bending_energy(a[:, 0], a[:, 1], a[:, 2], n_nodes)

    def total_energy(self, n_nodes: int = FINAL_NODES) -> np.ndarray:
        """``int (kappa^2 + tau^2) ds`` (thesis eq. 3.109), shape (n_frames,), 1/mm.

        The torsion spikes near inflections are integrated in closed form
        (:func:`phshape.curves.quintic_total.total_energy`), so a near-inflection is never
        missed by the rule; a plane curve's total energy is its bending energy.
        """
        a = self.preimage
        return total_energy(a[:, 0], a[:, 1], a[:, 2], n_nodes)
