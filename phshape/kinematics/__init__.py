"""phshape.kinematics: PH inverse/forward kinematics and the constant-curvature comparators.

Registries (the keys are the CLI names; ``get_ik_method`` / ``get_fk_method`` reject unknown
names with the valid list)::

    IK  ph       PH-IKM: min-energy quintic PH backbone, tubes on its RMF (thesis §4.2);
                 N sections: every L{k}_{a} (:func:`ph_ik_sections`)
        pcc-nr   two constant-curvature sections, six lengths by damped Newton (thesis §2.4.2);
                 N sections: 3N arc parameters, length bounds (:func:`pcc_ik_sections`);
                 with tracked junctions (``junction=`` / ``junctions=``, plus
                 ``use_tangent=True``): the whole tracked pose by weighted least squares
                 (:func:`pcc_ik_fit`, docs/kinematics.md)
        rod      phshape's rod-statics model (the simulator's) inverted for the six inputs
                 (the thesis's row is an FEM model, Bieze 2018; :mod:`.rod`)
        hybrid   vertebra chain of 3UPS-1UP modules with learned parts (Lakhal 2016, thesis
                 §2.4.3; needs ``model=`` a HybridModel, see phshape.pipeline.hybrid.load_hybrid;
                 :mod:`.hybrid`); uses the tracked junction (``junction=``) where given
        hybrid-lj  the same with the learned tip -> junction network everywhere
    FK  ph       PH-FKM: tip whose PH-IKM reproduces L1..L3, tip direction imposed (thesis §4.4)
        ph6      PH-FKM on all six lengths (L1..L3, l1..l3) by least squares (:mod:`.ph_forward`)
        ph-traj  ``ph`` over the whole trajectory with a stated smoothness prior (needs ``time``)
        ph6-traj ``ph6`` over the whole trajectory with the same prior
        ph-cal, ph6-cal, ph-traj-cal, ph6-traj-cal
                 the same with a length-bias calibration (needs ``length_bias=`` a
                 :class:`.length_bias.LengthBias` and ``section1``; written by
                 ``phshape calibrate-fk``)
        arc      arc-geometry FKM of two constant-curvature sections (thesis eqs. 2.1-2.3);
                 N sections from L{k}_{a} (:func:`arc_fk_sections`, ``lengths=``)
        rod      equilibrium tip of the inputs that reproduce the six lengths (:mod:`.rod`)
        hybrid   learned module inverse composed through eq. 2.10 (Fig. 2.21; :mod:`.hybrid`)

N sections (any other layout than the CBHA's: :class:`ArmGeometry`): ``ph`` (IK) and ``pcc-nr``
(IK) and ``arc`` (FK) handle any number of sections with 3 or more actuators each, on the
``L{k}_{a}`` lengths table (IK: ``IKSolution.lengths`` / ``columns``; FK: ``lengths=``); the other
methods model the CBHA only and refuse such a robot with one line naming the method
(:func:`require_cbha`).

Every method object has ``name``, ``description`` and ``solve(...)`` with one signature per kind:

* IK: ``solve(base, base_tangent, tip, tip_tangent, robot, *, junction_h=None, normal0=None,
  **options) -> IKSolution`` (``total``, ``section1`` (n_frames, 3) mm, ``status``, ``result``
  = the method's own result object);
* FK: ``solve(total, tip_tangent, robot, *, section1=None, base=None, base_tangent=None,
  normal0=None, **options) -> FKSolution`` (``tip`` (n_frames, 3) mm, ``status``, ``result``).

Poses may be given in any frame: the base frame is (``normal0`` = base x, default (1, 0, 0);
``base_tangent`` = base z). Modules: :mod:`.cc` (constant-curvature geometry and FK),
:mod:`.pcc_nr` (PCC-NR: its Newton inversion), :mod:`.pcc_fit` (PCC-NR as a least-squares fit of
the tracked pose), :mod:`.tubes` (robot layout, tube lengths on an RMF), :mod:`.ph` (PH-IKM),
:mod:`.ph_forward` (PH-FKM; its length model :mod:`.ph_forward_model`, its iteration
:mod:`.ph_forward_solve`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from phshape.arrays import as_points
from phshape.errors import InputError
from phshape.kinematics.cc import (
    ArcFKResult,
    arc_fk_sections,
    arc_length_matrix,
    arc_transform,
    arcs_from_lengths,
    lengths_from_arc,
    lengths_from_arcs,
    lengths_from_q,
    pcc_fk,
    pcc_fk_sections,
    q_from_lengths,
    section_arc_from_lengths,
    straight_arcs,
    straight_q,
)
from phshape.kinematics.hybrid import hybrid_fk, hybrid_ik
from phshape.kinematics.pcc_fit import pcc_ik_fit
from phshape.kinematics.pcc_nr import PCCIKResult, PCCSectionsIKResult, pcc_ik_nr, pcc_ik_sections
from phshape.kinematics.ph import (
    PHIKResult,
    PHSectionsIKResult,
    h_at_arc_fraction,
    ph_ik,
    ph_ik_sections,
)
from phshape.kinematics.ph_forward import PHFKResult, ph_fk
from phshape.kinematics.rod import rod_fk, rod_ik
from phshape.kinematics.tubes import (
    ArmGeometry,
    FramedCurve,
    RobotGeometry,
    as_arm,
    as_robot,
    base_pose_frame,
    cbha_only_message,
    length_columns,
    section_tube_lengths,
    tube_lengths,
)

__all__ = [
    "ArcFKResult",
    "ArmGeometry",
    "PCCSectionsIKResult",
    "PHSectionsIKResult",
    "arc_fk_sections",
    "arc_length_matrix",
    "arcs_from_lengths",
    "as_arm",
    "length_columns",
    "lengths_from_arcs",
    "pcc_fk_sections",
    "pcc_ik_sections",
    "pcc_ik_fit",
    "ph_ik_sections",
    "section_tube_lengths",
    "straight_arcs",
    "FK_METHODS",
    "IK_METHODS",
    "FKMethod",
    "FKSolution",
    "FramedCurve",
    "IKMethod",
    "IKSolution",
    "PCCIKResult",
    "PHFKResult",
    "PHIKResult",
    "RobotGeometry",
    "arc_transform",
    "as_robot",
    "get_fk_method",
    "get_ik_method",
    "require_cbha",
    "supports_arm",
    "h_at_arc_fraction",
    "lengths_from_arc",
    "lengths_from_q",
    "pcc_fk",
    "pcc_ik_nr",
    "ph_fk",
    "ph_ik",
    "q_from_lengths",
    "section_arc_from_lengths",
    "straight_q",
    "tube_lengths",
]


@dataclass(frozen=True)
class IKSolution:
    """Uniform IK output.

    ``total`` L1..L3 and ``section1`` l1..l3 (n_frames, 3) mm (the CBHA; None for other
    layouts), ``status`` (n_frames,) str, ``result`` (the method's own result: ``PHIKResult`` /
    ``PCCIKResult`` / ``PHSectionsIKResult`` / ``PCCSectionsIKResult``), and for N-section
    robots ``lengths`` (n_frames, n_columns) in the order of ``columns`` (``L1_1 .. LN_m``).
    """

    total: np.ndarray | None
    section1: np.ndarray | None
    status: np.ndarray
    result: object
    lengths: np.ndarray | None = None
    columns: tuple[str, ...] | None = None

#: Methods that handle any N-section layout (the rest model the CBHA only).
N_SECTION_METHODS = {"ik": ("ph", "pcc-nr"), "fk": ("arc",)}


def supports_arm(kind: str, name: str, robot) -> bool:
    """Whether method ``name`` of ``kind`` ("ik" / "fk") can run on ``robot``."""
    return name in N_SECTION_METHODS[kind] or as_arm(robot).cbha() is not None


def require_cbha(robot, what: str) -> RobotGeometry:
    """The CBHA geometry of ``robot``; ``InputError`` naming ``what`` for any other layout."""
    if isinstance(robot, RobotGeometry):
        return robot
    arm = as_arm(robot)
    geo = arm.cbha()
    if geo is None:
        raise InputError(cbha_only_message(what, arm))
    return as_robot(robot)


def _sections(robot):
    """The :class:`ArmGeometry` of a robot that the CBHA code cannot describe, else None."""
    if isinstance(robot, RobotGeometry):
        return None
    arm = as_arm(robot)
    return None if arm.cbha() is not None else arm


@dataclass(frozen=True)
class FKSolution:
    """Uniform FK output.

    ``tip`` (n_frames, 3) mm in the input frame, ``status`` (n_frames,) str, and ``result``
    (``PHFKResult``, or the arc FKM's tip rotation/junction as a dict).
    """

    tip: np.ndarray
    status: np.ndarray
    result: object


@dataclass(frozen=True)
class IKMethod:
    """A registered inverse-kinematics method (see the module docstring for ``solve``)."""

    name: str
    description: str
    solve: Callable[..., IKSolution]


@dataclass(frozen=True)
class FKMethod:
    """A registered forward-kinematics method (see the module docstring for ``solve``)."""

    name: str
    description: str
    solve: Callable[..., FKSolution]


def _ph_ik(base, base_tangent, tip, tip_tangent, robot, *, junction_h=None, normal0=None,
           **options) -> IKSolution:
    """PH-IKM; an N-section robot gets :func:`ph_ik_sections` (``junctions=``/``section_h=``)."""
    arm = _sections(robot)
    if arm is not None:
        if junction_h is not None or options.pop("junction", None) is not None:
            raise InputError("an N-section PH-IKM takes `junctions` (n, N-1, 3) or `section_h`.")
        r = ph_ik_sections(base, base_tangent, tip, tip_tangent, arm, normal0=normal0, **options)
        return IKSolution(None, None, r.status, r, r.lengths, r.columns)
    options.pop("junctions", None)
    r = ph_ik(base, base_tangent, tip, tip_tangent, robot, junction_h, normal0=normal0, **options)
    return IKSolution(r.total, r.section1, r.status, r)


def _pcc_ik(base, base_tangent, tip, tip_tangent, robot, *, junction_h=None, normal0=None,
            use_tangent: bool = False, junction=None, junctions=None, tip_x=None,
            **options) -> IKSolution:
    """Run PCC-NR in the base frame.

    ``use_tangent`` adds the tip direction (default: position only, as the thesis's NR).
    ``junction`` (CBHA, (n, 3)) / ``junctions`` (N sections, (n, N-1, 3)): tracked section ends
    in the input frame, and ``tip_x`` (the tracked tip x axis, with ``use_tangent``): when a
    junction is finite or ``tip_x`` is given, the whole tracked pose is fitted by weighted least
    squares (:func:`pcc_ik_fit`: tip, the direction, the twist, the junctions; its
    ``direction_weight``/``twist_weight``/``junction_weight`` in ``options``). ``junction_h`` is
    not used.
    """
    tip = as_points(tip, "tip", allow_nan=True)
    n = tip.shape[0]
    b, frame = base_pose_frame(n, base, base_tangent, normal0)
    local = np.einsum("nji,nj->ni", frame, tip - b)
    tangent = None
    if use_tangent:
        t = as_points(tip_tangent, "tip_tangent", n_frames=n, allow_nan=True)
        tangent = np.einsum("nji,nj->ni", frame, t)
    arm = _sections(robot)
    tracked = junctions if junctions is not None else junction
    jl = None
    if tracked is not None:
        jt = np.asarray(tracked, dtype=float)
        jt = jt[:, None, :] if jt.ndim == 2 else jt
        if np.any(np.isfinite(jt)):
            jl = np.einsum("nji,nkj->nki", frame, jt - b[:, None, :])
    xl = None
    if tip_x is not None and tangent is not None:
        xl = np.einsum("nji,nj->ni", frame, as_points(tip_x, "tip_x", n_frames=n,
                                                      allow_nan=True))
    if jl is not None or xl is not None:
        # the warm-start and tolerance options of the exact solvers do not apply to the fit
        fit = {k: options[k] for k in ("direction_weight", "junction_weight", "twist_weight",
                                       "regularisation") if k in options}
        r = pcc_ik_fit(local, tangent, jl, arm=robot if arm is None else arm, tip_x=xl, **fit)
        if arm is not None:
            return IKSolution(None, None, r.status, r, r.lengths, r.columns)
        return IKSolution(r.lengths[:, 3:6], r.lengths[:, :3], r.status, r)
    if arm is not None:
        r = pcc_ik_sections(local, tangent, arm=arm, **options)
        return IKSolution(None, None, r.status, r, r.lengths, r.columns)
    r = pcc_ik_nr(local, tangent, robot=robot, **options)
    return IKSolution(r.total, r.section1, r.status, r)


def _ph_fk(total, tip_tangent, robot, *, section1=None, base=None, base_tangent=None,
           normal0=None, **options) -> FKSolution:
    """Thesis PH-FKM on L1..L3 (``section1``, when given, only starts the iteration)."""
    robot = require_cbha(robot, "the ph FK")
    options.pop("time", None)
    r = ph_fk(total, tip_tangent, robot, section1=section1, base=base, base_tangent=base_tangent,
              normal0=normal0, **options)
    return FKSolution(r.tip, r.status, r)


def _ph6_fk(total, tip_tangent, robot, *, section1=None, base=None, base_tangent=None,
            normal0=None, **options) -> FKSolution:
    """Six-length PH-FKM, frame by frame (``time`` is not used)."""
    robot = require_cbha(robot, "the ph6 FK")
    options.pop("time", None)
    r = ph_fk(total, tip_tangent, robot, section1=section1, lengths="six", base=base,
              base_tangent=base_tangent, normal0=normal0, **options)
    return FKSolution(r.tip, r.status, r)


def _ph6_traj_fk(total, tip_tangent, robot, *, section1=None, base=None, base_tangent=None,
                 normal0=None, time=None, **options) -> FKSolution:
    """Six-length PH-FKM over the trajectory (rows in time order, ``time`` in s)."""
    robot = require_cbha(robot, "the ph6-traj FK")
    r = ph_fk(total, tip_tangent, robot, section1=section1, lengths="six", trajectory=True,
              time=time, base=base, base_tangent=base_tangent, normal0=normal0, **options)
    return FKSolution(r.tip, r.status, r)


def _ph_traj_fk(total, tip_tangent, robot, *, section1=None, base=None, base_tangent=None,
                normal0=None, time=None, **options) -> FKSolution:
    """Thesis PH-FKM (L1..L3) over the trajectory with the smoothness prior."""
    robot = require_cbha(robot, "the ph-traj FK")
    r = ph_fk(total, tip_tangent, robot, section1=section1, trajectory=True, time=time,
              base=base, base_tangent=base_tangent, normal0=normal0, **options)
    return FKSolution(r.tip, r.status, r)


def _calibrated(solve: Callable[..., FKSolution], name: str) -> Callable[..., FKSolution]:
    """``solve`` that requires a length-bias calibration (``length_bias=``)."""
    def run(total, tip_tangent, robot, *, length_bias=None, **kw) -> FKSolution:
        if length_bias is None:
            raise InputError(f"the {name} FKM needs a length-bias calibration (`length_bias`, "
                             "from `phshape calibrate-fk`).")
        return solve(total, tip_tangent, robot, length_bias=length_bias, **kw)
    return run


def _arc_fk_sections(lengths, arm, base, base_tangent, normal0) -> FKSolution:
    """Arc FKM of an N-section robot from its ``L{k}_{a}`` table, in the input frame."""
    if lengths is None:
        raise InputError(f"the arc FKM of a robot with {arm.describe()} needs `lengths` "
                         f"(columns {', '.join(arm.columns)}).")
    r = arc_fk_sections(lengths, arm)
    n = r.tip.shape[0]
    b, frame = base_pose_frame(n, base, base_tangent, normal0)
    tip = b + np.einsum("nij,nj->ni", frame, r.tip)
    ends = b[:, None] + np.einsum("nij,nkj->nki", frame, r.ends)
    return FKSolution(tip, r.status, {"rotation": frame @ r.rotation, "ends": ends,
                                      "residual": r.residual, "result": r})


def _arc_fk(total, tip_tangent, robot, *, section1=None, lengths=None, base=None,
            base_tangent=None, normal0=None) -> FKSolution:
    """Arc FKM from the six lengths (needs ``section1``), or an N-section robot's ``lengths``.

    ``tip_tangent`` is not used.
    """
    arm = _sections(robot)
    if arm is not None:
        return _arc_fk_sections(lengths, arm, base, base_tangent, normal0)
    if section1 is None:
        raise InputError("the arc FKM needs the section-1 tube lengths l1..l3 (`section1`).")
    total = as_points(total, "total", allow_nan=True)
    n = total.shape[0]
    section1 = as_points(section1, "section1", n_frames=n, allow_nan=True)
    valid = np.all(np.isfinite(total), axis=1) & np.all(np.isfinite(section1), axis=1)
    q = np.concatenate([section1, total - section1], axis=1)
    q = np.where(valid[:, None], q, straight_q(robot))
    tip, rot, junction = pcc_fk(q, robot)
    b, frame = base_pose_frame(n, base, base_tangent, normal0)
    tip = b + np.einsum("nij,nj->ni", frame, tip)
    junction = b + np.einsum("nij,nj->ni", frame, junction)
    rot = frame @ rot
    nan = ~valid
    tip[nan], junction[nan], rot[nan] = np.nan, np.nan, np.nan
    status = np.where(valid, "ok", "invalid-input").astype(str)
    return FKSolution(tip, status, {"rotation": rot, "junction": junction})


def _rod_ik(base, base_tangent, tip, tip_tangent, robot, *, junction_h=None, normal0=None,
            **options) -> IKSolution:
    """Rod-statics IK (:func:`phshape.kinematics.rod.rod_ik`); ``junction_h`` is not used."""
    robot = require_cbha(robot, "the rod IK")
    r = rod_ik(base, base_tangent, tip, tip_tangent, robot, normal0=normal0, **options)
    return IKSolution(r.total, r.section1, r.status, r)


def _rod_fk(total, tip_tangent, robot, *, section1=None, base=None, base_tangent=None,
            normal0=None, **options) -> FKSolution:
    """Rod-statics FK (:func:`phshape.kinematics.rod.rod_fk`); ``tip_tangent`` is not used."""
    robot = require_cbha(robot, "the rod FK")
    r = rod_fk(total, section1, robot, base=base, base_tangent=base_tangent, normal0=normal0,
               **options)
    return FKSolution(r.tip, r.status, r)


def _hybrid_ik(base, base_tangent, tip, tip_tangent, robot, *, junction_h=None, normal0=None,
               **options) -> IKSolution:
    """Hybrid IK (:func:`phshape.kinematics.hybrid.hybrid_ik`); needs ``model=``."""
    robot = require_cbha(robot, "the hybrid IK")
    r = hybrid_ik(base, base_tangent, tip, robot, normal0=normal0, **options)
    return IKSolution(r.total, r.section1, r.status, r)


def _hybrid_lj_ik(base, base_tangent, tip, tip_tangent, robot, *, junction_h=None, normal0=None,
                  junction=None, **options) -> IKSolution:
    """Hybrid IK with the learned tip -> junction network only (a tracked junction is ignored)."""
    robot = require_cbha(robot, "the hybrid-lj IK")
    r = hybrid_ik(base, base_tangent, tip, robot, normal0=normal0, **options)
    return IKSolution(r.total, r.section1, r.status, r)


def _hybrid_fk(total, tip_tangent, robot, *, section1=None, base=None, base_tangent=None,
               normal0=None, **options) -> FKSolution:
    """Hybrid FK (:func:`phshape.kinematics.hybrid.hybrid_fk`); needs ``model=``."""
    robot = require_cbha(robot, "the hybrid FK")
    r = hybrid_fk(total, section1, robot, base=base, base_tangent=base_tangent, normal0=normal0,
                  **options)
    return FKSolution(r.tip, r.status, r)


IK_METHODS: dict[str, IKMethod] = {
    "ph": IKMethod("ph", "PH-IKM: min-energy quintic PH backbone, tubes on its RMF", _ph_ik),
    "pcc-nr": IKMethod("pcc-nr", "two constant-curvature sections, damped Newton", _pcc_ik),
    "rod": IKMethod("rod", "phshape's rod-statics model inverted for the six inputs (not FEM)",
                    _rod_ik),
    "hybrid": IKMethod("hybrid", "vertebra chain of 3UPS-1UP modules with learned parts "
                       "(Lakhal 2016); the tracked junction where given", _hybrid_ik),
    "hybrid-lj": IKMethod("hybrid-lj", "hybrid with the learned tip -> junction network only",
                          _hybrid_lj_ik),
}

FK_METHODS: dict[str, FKMethod] = {
    "ph": FKMethod("ph", "PH-FKM: tip reproducing L1..L3 with the tip direction imposed", _ph_fk),
    "arc": FKMethod("arc", "arc-geometry FKM of two constant-curvature sections", _arc_fk),
    "ph6": FKMethod("ph6", "PH-FKM on all six lengths (least squares), tip direction imposed",
                    _ph6_fk),
    "ph-traj": FKMethod("ph-traj", "PH-FKM on L1..L3 over the trajectory (smoothness prior)",
                        _ph_traj_fk),
    "ph6-traj": FKMethod("ph6-traj", "six-length PH-FKM over the trajectory (smoothness prior)",
                         _ph6_traj_fk),
    "ph6-cal": FKMethod("ph6-cal", "ph6 with a length-bias calibration (phshape calibrate-fk)",
                        _calibrated(_ph6_fk, "ph6-cal")),
    "ph6-traj-cal": FKMethod("ph6-traj-cal", "ph6-traj with a length-bias calibration",
                             _calibrated(_ph6_traj_fk, "ph6-traj-cal")),
    "ph-cal": FKMethod("ph-cal", "ph with a length-bias calibration", _calibrated(_ph_fk, "ph-cal")),
    "ph-traj-cal": FKMethod("ph-traj-cal", "ph-traj with a length-bias calibration",
                            _calibrated(_ph_traj_fk, "ph-traj-cal")),
    "rod": FKMethod("rod", "equilibrium tip of the rod-statics inputs reproducing the lengths",
                    _rod_fk),
    "hybrid": FKMethod("hybrid", "learned vertebra-module inverse composed through eq. 2.10",
                       _hybrid_fk),
}


def get_ik_method(name: str) -> IKMethod:
    """IK method registered under ``name``; an unknown name raises ``InputError`` listing the valid ones."""
    try:
        return IK_METHODS[name]
    except (KeyError, TypeError):
        raise InputError(
            f"unknown IK method {name!r}; valid methods: {', '.join(IK_METHODS)}."
        ) from None


def get_fk_method(name: str) -> FKMethod:
    """FK method registered under ``name``; an unknown name raises ``InputError`` listing the valid ones."""
    try:
        return FK_METHODS[name]
    except (KeyError, TypeError):
        raise InputError(
            f"unknown FK method {name!r}; valid methods: {', '.join(FK_METHODS)}."
        ) from None
