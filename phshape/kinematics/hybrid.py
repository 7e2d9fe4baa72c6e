"""Hybrid kinematics: a chain of 3UPS-1UP vertebra modules with learned parts (Lakhal 2016).

Thesis §2.4.3 (eqs. 2.9-2.10, Figs. 2.20-2.22). The choices the thesis leaves open are in
docs/hybrid.md; the short version:

Module geometry
---------------
The arm is a chain of ``K = M1 + M2`` inter-vertebra modules (default 8 + 8: the CBHA's tubes
are 16 vertebrae long, thesis §3.8.1 / §4.2.1, "17 vertebrae, 16 serial-parallel robots").
Vertebra ``k`` (``k = 0..K``) sits at the rest arc length ``s_k`` (equal spacing within each
section, ``s_{M1}`` = the junction) and carries the tube attachment points at the tube radius
``r_k = radius_at(s_k / S)`` (linear from ``R1`` at the base to ``R2`` at the tip: radii decrease
along the arm) and the tube angles ``psi_m`` of the config. Module ``k`` joins vertebra ``k-1``
(lower) to vertebra ``k`` (upper): the central UP leg translates the upper vertebra by ``Z_k``
along the lower vertebra's z (no shear) and tilts it by the pitch ``theta_k`` and the roll
``psi_k`` (no torsion). Its transform is eq. 2.10::

    T_k = [[ R_k, Z_k e3 ], [0, 1]],   R_k = Ry(theta_k) Rx(psi_k)
        = [[ c_th, s_th s_ps, s_th c_ps ], [0, c_ps, -s_ps], [-s_th, s_ps c_th, c_th c_ps]].

The three prismatic legs (UPS) run from ``a_m = r_{k-1} (cos psi_m, sin psi_m, 0)`` on the lower
vertebra to ``b_m = r_k (cos psi_m, sin psi_m, 0)`` on the upper one, so their lengths are
``q_mk = |Z_k e3 + R_k b_m - a_m|``; expanded (the corrected eq. 2.9; the printed one has typos)::

    q_mk² = Z² + r_{k-1}² + r_k² + 2 r_k Z (-s_th c_m + c_th s_ps s_m)
            - 2 r_{k-1} r_k (c_th c_m² + s_th s_ps c_m s_m + c_ps s_m²),
    c_m = cos psi_m, s_m = sin psi_m

(:func:`leg_lengths`). The tube lengths are the sums of the leg lengths: ``l_m`` over the
section-1 modules, ``L_m`` over all modules.

Learned parts (networks of :mod:`phshape.learn.nn`)
---------------------------------------------
IK (Fig. 2.22): ``junction``: tip position (base frame) → section-1 end point; ``ik_section1``:
section-1 end point → ``(Z_k, theta_k, psi_k)`` of the section-1 modules; ``ik_section2``: the tip
in the frame of the section-1 end vertebra (from composing the predicted section-1 modules) →
the section-2 modules. Then eq. 2.9 and the sums. FK (Fig. 2.21): ``fk_section1`` /
``fk_section2``: a section's three tube lengths (``l``, ``L - l``) → its modules' parameters
(the learned inverse of the modules together with the "block" that gives the joint variables
from the tube lengths), composed through eq. 2.10 to the tip.

The module parameters the networks are trained on are fitted to a true backbone by
:func:`fit_modules`; training is :mod:`phshape.pipeline.hybrid` (``phshape train-hybrid``).
Model files are JSON, never pickles: this module converts (:meth:`HybridModel.to_dict` /
:meth:`HybridModel.from_dict`); the file reading and writing live in :mod:`phshape.pipeline.hybrid`
(``load_hybrid``, ``save_hybrid``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from phshape.arrays import as_points
from phshape.errors import InputError, ModelFileError
from phshape.kinematics.tubes import as_robot, base_pose_frame
from phshape.learn.nn import MLP

__all__ = [
    "HYBRID_SCHEMA",
    "HybridModel",
    "HybridResult",
    "chain_frames",
    "fit_modules",
    "hybrid_fk",
    "hybrid_ik",
    "leg_lengths",
    "module_rotation",
    "module_transform",
    "tube_lengths_from_modules",
    "vertebra_layout",
]

HYBRID_SCHEMA = "phshape.hybrid-model"
HYBRID_VERSION = 1
NETWORKS = ("junction", "ik_section1", "ik_section2", "fk_section1", "fk_section2")


# --------------------------------------------------------------------------------------------
# Module geometry (eqs. 2.9, 2.10)
# --------------------------------------------------------------------------------------------


def module_rotation(theta, psi) -> np.ndarray:
    """Rotation of eq. 2.10, ``Ry(theta) Rx(psi)``, shape ``theta.shape + (3, 3)``."""
    th, ps = np.broadcast_arrays(np.asarray(theta, float), np.asarray(psi, float))
    ct, st, cp, sp = np.cos(th), np.sin(th), np.cos(ps), np.sin(ps)
    z = np.zeros_like(th)
    return np.stack([np.stack([ct, st * sp, st * cp], -1),
                     np.stack([z, cp, -sp], -1),
                     np.stack([-st, sp * ct, ct * cp], -1)], -2)


def module_transform(Z, theta, psi) -> np.ndarray:  # noqa: N803 - the thesis's symbol
    """Homogeneous transform of eq. 2.10 (upper vertebra in the lower's frame), ``(..., 4, 4)``."""
    rot = module_rotation(theta, psi)
    out = np.zeros(rot.shape[:-2] + (4, 4))
    out[..., :3, :3] = rot
    out[..., 2, 3] = Z
    out[..., 3, 3] = 1.0
    return out


def leg_lengths(Z, theta, psi, r_lower, r_upper, angles) -> np.ndarray:  # noqa: N803
    """Prismatic leg lengths of inter-vertebra modules (corrected eq. 2.9, module docstring).

    Parameters
    ----------
    Z, theta, psi : array_like, same shape ``S``
        Height (mm), pitch and roll (rad) of the upper vertebra relative to the lower one.
    r_lower, r_upper : array_like, broadcastable to ``S``
        Attachment radii of the lower and upper vertebra, mm.
    angles : array_like, shape (n_legs,)
        Tube (leg) angles ``psi_m`` in the vertebra x-y plane, rad.

    Returns
    -------
    q : ndarray, shape ``S + (n_legs,)``
        ``|Z e3 + R(theta, psi) b_m - a_m|``, mm.
    """
    Z, th, ps, r0, r1 = (np.asarray(v, float)[..., None] for v in np.broadcast_arrays(  # noqa: N806
        Z, theta, psi, r_lower, r_upper))
    ang = np.asarray(angles, float)
    c, s = np.cos(ang), np.sin(ang)
    ct, st, cp, sp = np.cos(th), np.sin(th), np.cos(ps), np.sin(ps)
    q2 = (Z * Z + r0 * r0 + r1 * r1 + 2.0 * r1 * Z * (-st * c + ct * sp * s)
          - 2.0 * r0 * r1 * (ct * c * c + st * sp * c * s + cp * s * s))
    return np.sqrt(np.maximum(q2, 0.0))


def chain_frames(params) -> np.ndarray:
    """Vertebra frames of a module chain: cumulative products of eq. 2.10.

    Parameters
    ----------
    params : array_like, shape (n, K, 3)
        ``(Z_k, theta_k, psi_k)`` of the modules, base to tip.

    Returns
    -------
    frames : ndarray, shape (n, K + 1, 4, 4)
        Vertebra ``k`` in the base frame (``frames[:, 0]`` = identity).
    """
    params = np.asarray(params, float)
    t = module_transform(params[..., 0], params[..., 1], params[..., 2])
    n, k = params.shape[:2]
    out = np.empty((n, k + 1, 4, 4))
    out[:, 0] = np.eye(4)
    for j in range(k):  # a chain: sequential in the modules, vectorised over frames
        out[:, j + 1] = out[:, j] @ t[:, j]
    return out


@dataclass(frozen=True)
class VertebraLayout:
    """Vertebra positions and radii: ``s`` (K + 1,) rest arc length, ``radius`` (K + 1,) mm."""

    modules: tuple[int, int]
    s: np.ndarray
    radius: np.ndarray
    angles: np.ndarray

    @property
    def n_modules(self) -> int:
        return int(sum(self.modules))


def vertebra_layout(robot, modules=(8, 8)) -> VertebraLayout:
    """Vertebrae equally spaced (rest arc length) within each section; radii per the taper.

    Parameters
    ----------
    robot : RobotGeometry or mapping
    modules : (int, int)
        Modules per section.
    """
    g = as_robot(robot)
    m = tuple(int(v) for v in modules)
    if len(m) != 2 or min(m) < 1:
        raise InputError(f"`modules` must be two positive counts, got {modules}.")
    l1, l2 = g.section_lengths
    s = np.concatenate([np.linspace(0.0, l1, m[0] + 1), l1 + np.linspace(0.0, l2, m[1] + 1)[1:]])
    return VertebraLayout(m, s, g.radius_at(s / g.total_length), g.angles)


def tube_lengths_from_modules(params, layout: VertebraLayout) -> tuple[np.ndarray, np.ndarray]:
    """Tube lengths as sums of leg lengths: ``total`` L1..L3 and ``section1`` l1..l3, (n, 3)."""
    params = np.asarray(params, float)
    q = leg_lengths(params[..., 0], params[..., 1], params[..., 2],
                    layout.radius[:-1], layout.radius[1:], layout.angles)  # (n, K, 3)
    return q.sum(axis=1), q[:, : layout.modules[0]].sum(axis=1)


def _angles_toward(d) -> tuple[np.ndarray, np.ndarray]:
    """``(theta, psi)`` with ``Ry(theta) Rx(psi) e3 = d`` (unit ``d``, lower-frame coordinates).

    ``R e3 = (s_th c_ps, -s_ps, c_th c_ps)``: ``psi = -asin(d_y)``, ``theta = atan2(d_x, d_z)``.
    """
    d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    return np.arctan2(d[..., 0], d[..., 2]), -np.arcsin(np.clip(d[..., 1], -1.0, 1.0))


def fit_modules(s, points, tip_tangent, layout: VertebraLayout) -> np.ndarray:
    """Module parameters of a backbone: the chain's vertebrae on the backbone (docs/hybrid.md).

    Vertebra targets ``P_k`` are the backbone at the vertebrae's rest arc lengths (linear
    interpolation of the samples). The chain is built base to tip: the first module's
    translation is along the clamped base z (``Z_1 = P_1 · e3``); every later module's lower
    vertebra is turned (pitch, roll of the module before) so that its z points at the next
    target and ``Z_k`` is the distance to it, so vertebrae ``2..K`` (the junction and the tip
    included) lie exactly on the backbone. The last module's rotation turns the tip vertebra's z
    onto ``tip_tangent``.

    Parameters
    ----------
    s : array_like, shape (n_s,)
        Rest arc length of the samples (increasing, from 0 to the total rest length), mm.
    points : array_like, shape (n, n_s, 3)
        Backbone samples in the base frame, mm.
    tip_tangent : array_like, shape (n, 3)
        Backbone tangent at the tip (base frame).
    layout : VertebraLayout

    Returns
    -------
    params : ndarray, shape (n, K, 3)
        ``(Z_k, theta_k, psi_k)``.
    """
    s = np.asarray(s, float)
    pts = np.asarray(points, float)
    n = pts.shape[0]
    # linear interpolation in s (vectorised over frames and coordinates)
    j = np.clip(np.searchsorted(s, layout.s, side="right") - 1, 0, s.size - 2)
    w = ((layout.s - s[j]) / (s[j + 1] - s[j]))[None, :, None]
    targets = (1.0 - w) * pts[:, j] + w * pts[:, j + 1]  # (n, K + 1, 3)
    k_mod = layout.n_modules
    params = np.zeros((n, k_mod, 3))
    frame = np.tile(np.eye(4), (n, 1, 1))
    t_tip = np.asarray(tip_tangent, float)
    for k in range(k_mod):
        origin, rot = frame[:, :3, 3], frame[:, :3, :3]
        if k == 0:
            z = np.einsum("ni,ni->n", targets[:, 1] - origin, rot[:, :, 2])
        else:
            z = np.linalg.norm(targets[:, k + 1] - origin, axis=1)
        upper = origin + z[:, None] * rot[:, :, 2]
        nxt = t_tip if k == k_mod - 1 else targets[:, k + 2] - upper
        th, ps = _angles_toward(np.einsum("nji,nj->ni", rot, nxt))
        params[:, k] = np.stack([z, th, ps], axis=1)
        frame = frame @ module_transform(z, th, ps)
    return params


# --------------------------------------------------------------------------------------------
# The model file
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class HybridModel:
    """A trained hybrid model: the vertebra layout, the five networks and training facts.

    Attributes
    ----------
    robot : dict
        ``section_lengths_mm``, ``tube_radius_mm`` ([base, tip]), ``tube_angles_deg``.
    modules : (int, int)
        Modules per section.
    networks : dict of str -> MLP
        ``junction``, ``ik_section1``, ``ik_section2``, ``fk_section1``, ``fk_section2``.
    training : dict
        Provenance and errors (free-form JSON).
    """

    robot: dict
    modules: tuple
    networks: dict
    training: dict

    @property
    def layout(self) -> VertebraLayout:
        return vertebra_layout(self.robot, self.modules)

    def check_robot(self, robot) -> None:
        """Raise ``InputError`` if ``robot``'s geometry is not the one the model was trained on."""
        if robot is None:
            return
        g, m = as_robot(robot), as_robot(self.robot)
        same = (np.allclose(g.section_lengths, m.section_lengths)
                and np.allclose([g.radius_base, g.radius_tip], [m.radius_base, m.radius_tip])
                and np.allclose(g.angles, m.angles))
        if not same:
            raise InputError(
                "the hybrid model was trained for another robot geometry "
                f"({self.robot}); retrain it with `phshape train-hybrid` for this config.")

    def to_dict(self) -> dict:
        return {"schema": HYBRID_SCHEMA, "version": HYBRID_VERSION, "robot": self.robot,
                "modules_per_section": list(self.modules),
                "networks": {k: self.networks[k].to_dict() for k in NETWORKS},
                "training": self.training}

    @classmethod
    def from_dict(cls, d, *, where: str = "hybrid model") -> HybridModel:
        """Validate and build (``ModelFileError`` on anything malformed)."""
        if not isinstance(d, dict):
            raise ModelFileError(f"{where}: expected a JSON object, got {type(d).__name__}.")
        need = {"schema", "version", "robot", "modules_per_section", "networks", "training"}
        missing, extra = need - set(d), set(d) - need
        if missing or extra:
            raise ModelFileError(f"{where}: missing keys {sorted(missing)}, unknown keys "
                                 f"{sorted(extra)}." if missing else
                                 f"{where}: unknown keys {sorted(extra)}.")
        if d["schema"] != HYBRID_SCHEMA:
            raise ModelFileError(f"{where}: schema {d['schema']!r} is not {HYBRID_SCHEMA!r} "
                                 "(write it with `phshape train-hybrid`).")
        if d["version"] != HYBRID_VERSION:
            raise ModelFileError(f"{where}: unsupported version {d['version']!r} "
                                 f"(this phshape reads {HYBRID_VERSION}).")
        mods = d["modules_per_section"]
        if (not isinstance(mods, list) or len(mods) != 2
                or not all(isinstance(v, int) and not isinstance(v, bool) and v >= 1 for v in mods)):
            raise ModelFileError(f"{where}: modules_per_section must be two positive integers.")
        robot = d["robot"]
        try:
            vertebra_layout(robot, mods)
        except Exception as exc:  # noqa: BLE001 - any bad geometry is a bad file
            raise ModelFileError(f"{where}: invalid robot: {exc}") from None
        nets = d["networks"]
        if not isinstance(nets, dict) or set(nets) != set(NETWORKS):
            raise ModelFileError(f"{where}: networks must be exactly {list(NETWORKS)}.")
        built = {k: MLP.from_dict(nets[k], where=f"{where}: networks.{k}") for k in NETWORKS}
        shapes = {"junction": (3, 3), "ik_section1": (3, 3 * mods[0]),
                  "ik_section2": (3, 3 * mods[1]), "fk_section1": (3, 3 * mods[0]),
                  "fk_section2": (3, 3 * mods[1])}
        for k, (ni, no) in shapes.items():
            if (built[k].n_inputs, built[k].n_outputs) != (ni, no):
                raise ModelFileError(
                    f"{where}: networks.{k} maps {built[k].n_inputs} -> {built[k].n_outputs} "
                    f"values, expected {ni} -> {no}.")
        if not isinstance(d["training"], dict):
            raise ModelFileError(f"{where}: training must be an object.")
        return cls(dict(robot), (int(mods[0]), int(mods[1])), built, dict(d["training"]))



def _as_model(model) -> HybridModel:
    if model is None:
        raise InputError("the hybrid method needs `model` (a HybridModel; read a file of "
                         "`phshape train-hybrid` with phshape.pipeline.hybrid.load_hybrid).")
    if isinstance(model, HybridModel):
        return model
    raise InputError(f"`model` must be a HybridModel, got {type(model).__name__} (read a model "
                     "file with phshape.pipeline.hybrid.load_hybrid).")


# --------------------------------------------------------------------------------------------
# IK and FK
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class HybridResult:
    """Per-frame hybrid result (batch first).

    ``total``, ``section1`` (n, 3) mm; ``tip`` (n, 3) (FK: the model's tip; IK: the tip of the
    predicted chain, input frame); ``junction`` (n, 3) (IK: the junction network's estimate;
    FK: the chain's section-1 end); ``params`` (n, K, 3) module parameters; ``status`` (n,);
    ``junction_source`` (IK only, n,): ``"tracked"`` or ``"learned"`` (``""`` for invalid rows).
    """

    total: np.ndarray
    section1: np.ndarray
    tip: np.ndarray
    junction: np.ndarray
    params: np.ndarray
    status: np.ndarray
    junction_source: np.ndarray | None = None


def _split(y, m):
    """Network output (n, 3 m) -> module parameters (n, m, 3): Z block, theta block, psi block."""
    return np.stack([y[:, :m], y[:, m:2 * m], y[:, 2 * m:]], axis=-1)


def hybrid_ik(base, base_tangent, tip, robot=None, *, model, normal0=None,
              junction=None) -> HybridResult:
    """Tube lengths of the hybrid model for tip positions (thesis Fig. 2.22).

    The tip alone does not determine the junction (a pose's bend can be split between the
    sections in many ways), so the learned tip -> junction network dominates the model's error.
    Where the take tracks the junction, give it as ``junction``: those frames use the tracked
    point instead of the network (``junction_source`` ``"tracked"``; the others ``"learned"``).

    Parameters
    ----------
    base, base_tangent, tip : array_like, shape (n, 3)
        Poses in any frame (base frame from ``base_tangent`` and ``normal0``); only the tip
        position is used (as in the thesis).
    robot : RobotGeometry or mapping, optional
        Checked against the model's geometry.
    model : HybridModel
    normal0 : array_like, shape (n, 3), optional
    junction : array_like, shape (n, 3), optional
        Tracked junction points in the same frame as ``tip`` (NaN rows: the network's).

    Returns
    -------
    HybridResult
    """
    mdl = _as_model(model)
    mdl.check_robot(robot)
    tip = as_points(tip, "tip", allow_nan=True)
    n = tip.shape[0]
    b, frame = base_pose_frame(n, base, base_tangent, normal0)
    local = np.einsum("nji,nj->ni", frame, tip - b)
    valid = np.all(np.isfinite(local), axis=1)
    lay = mdl.layout
    m1, m2 = lay.modules
    out = _empty(n, lay.n_modules)
    v = np.flatnonzero(valid)
    source = np.full(n, "", dtype="<U8")
    tracked = None
    if junction is not None:
        jw = as_points(junction, "junction", n_frames=n, allow_nan=True)
        tracked = np.einsum("nji,nj->ni", frame, jw - b)
    if v.size:
        x = local[v]
        junction = mdl.networks["junction"].predict(x)
        use = np.zeros(v.size, dtype=bool)
        if tracked is not None:
            use = np.all(np.isfinite(tracked[v]), axis=1)
            junction[use] = tracked[v][use]
        source[v] = np.where(use, "tracked", "learned")
        p1 = _split(mdl.networks["ik_section1"].predict(junction), m1)
        f1 = chain_frames(p1)[:, -1]
        rel = np.einsum("nji,nj->ni", f1[:, :3, :3], x - f1[:, :3, 3])
        p2 = _split(mdl.networks["ik_section2"].predict(rel), m2)
        params = np.concatenate([p1, p2], axis=1)
        total, sec1 = tube_lengths_from_modules(params, lay)
        tip_m = chain_frames(params)[:, -1, :3, 3]
        _fill(out, v, total, sec1, tip_m, junction, params, b, frame)
    return HybridResult(**out, junction_source=source)


def hybrid_fk(total, section1, robot=None, *, model, base=None, base_tangent=None,
              normal0=None) -> HybridResult:
    """Tip of the hybrid model for measured tube lengths (thesis Fig. 2.21).

    Parameters
    ----------
    total, section1 : array_like, shape (n, 3)
        ``L1..L3`` and ``l1..l3``, mm.
    robot : RobotGeometry or mapping, optional
        Checked against the model's geometry.
    model : HybridModel or path
    base, base_tangent, normal0 : array_like, shape (n, 3), optional
        Frame of the returned tip (default: the base frame).

    Returns
    -------
    HybridResult
        ``total`` / ``section1`` are the leg sums of the predicted modules (how well the learned
        inverse reproduces its input).
    """
    mdl = _as_model(model)
    mdl.check_robot(robot)
    if section1 is None:
        raise InputError("the hybrid FKM needs the section-1 tube lengths l1..l3 (`section1`).")
    total = as_points(total, "total", allow_nan=True)
    n = total.shape[0]
    section1 = as_points(section1, "section1", n_frames=n, allow_nan=True)
    b, frame = base_pose_frame(n, base, base_tangent, normal0)
    valid = np.all(np.isfinite(total), axis=1) & np.all(np.isfinite(section1), axis=1)
    lay = mdl.layout
    m1, m2 = lay.modules
    out = _empty(n, lay.n_modules)
    v = np.flatnonzero(valid)
    if v.size:
        p1 = _split(mdl.networks["fk_section1"].predict(section1[v]), m1)
        p2 = _split(mdl.networks["fk_section2"].predict(total[v] - section1[v]), m2)
        params = np.concatenate([p1, p2], axis=1)
        frames = chain_frames(params)
        tot, sec1 = tube_lengths_from_modules(params, lay)
        _fill(out, v, tot, sec1, frames[:, -1, :3, 3], frames[:, m1, :3, 3], params, b, frame)
    return HybridResult(**out)


def _empty(n, k) -> dict:
    nan3 = np.full((n, 3), np.nan)
    return {"total": nan3.copy(), "section1": nan3.copy(), "tip": nan3.copy(),
            "junction": nan3.copy(), "params": np.full((n, k, 3), np.nan),
            "status": np.full(n, "invalid-input", dtype="<U16")}


def _fill(out, v, total, sec1, tip, junction, params, b, frame):
    out["total"][v], out["section1"][v], out["params"][v] = total, sec1, params
    out["tip"][v] = b[v] + np.einsum("nij,nj->ni", frame[v], tip)
    out["junction"][v] = b[v] + np.einsum("nij,nj->ni", frame[v], junction)
    ok = np.all(np.isfinite(total), axis=1) & np.all(np.isfinite(tip), axis=1)
    out["status"][v] = np.where(ok, "ok", "not-finite")
