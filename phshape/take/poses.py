"""Per-frame boundary conditions and tracked points in the robot's base frame.

:func:`compute_poses` turns a :class:`~phshape.take.capture.Capture` and a :class:`~phshape.take.config.Config`
into a :class:`Poses`, vectorised over frames.

Base frame: the origin is the base backbone point Ps (body position + R @ offset_mm, or the
marker centroid, or the fixed position), z is the base tangent ds, x is the base body's x axis
orthogonalised against z, y = z x x. All positions are in millimetres in that frame, so results do
not depend on Motive's up axis. Shapes: per-frame points ``(n_frames, 3)``, transforms
``(n_frames, 4, 4)``, masks and reasons ``(n_frames,)``. Frames without a base or tip pose are
kept (NaN, ``valid`` False, a ``reason``), counted and reported; never dropped.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field, replace

import numpy as np

from phshape.errors import ConfigError, InputError
from phshape.geometry.rigid import RigidFit, fit_cluster, layout_from_frames
from phshape.take.capture import Capture
from phshape.take.config import BodyConfig, Config, axis_vector

log = logging.getLogger(__name__)

#: |time - (frame / export rate + offset)| allowed before the file's time is kept as is (s).
TIME_TOLERANCE_S = 1.5e-3

#: A position coordinate farther than this many times the arm's configured length
#: (``sum(section_lengths_mm)``) from the capture origin is no arm's (a corrupt cell, a unit
#: mistake of 10^4 or more): the sample is missing, with a warning (docs/config.md).
POSITION_BOUND_FACTOR = 1e4

def take_warning(message: str) -> None:
    """One warning about a take, logged: the run that reads the take catches phshape's logged
    warnings (:func:`phshape.pipeline.run.collect`) and routes them through its one warning path
    (``--strict``, manifests, reports, ``inspect --json``). The warnings: frames without a
    base/tip pose, frames without a lengths row, Time differing from Frame / Export Frame Rate,
    samples beyond the position bound or not finite."""
    log.warning("%s", message)


def _nominal_length_mm(cfg) -> float:
    """The arm's configured length (mm); for a chain config (no ``robot``), the sum of its
    links' ``length_mm``, infinite (only non-finite samples are dropped) if a link has none."""
    robot = getattr(cfg, "robot", None)
    if robot is not None:
        return float(robot.nominal_length_mm)
    lengths = [link.length_mm for link in getattr(cfg, "links", ())]
    return float(sum(lengths)) if lengths and None not in lengths else float("inf")


def sanitize_capture(cap: Capture, cfg: Config) -> tuple[Capture, int, float]:
    """``cap`` with the samples no arm can have made missing; ``(capture, samples, bound_mm)``.

    A sample is one entity's Position/Rotation cells in one frame; it becomes missing (NaN)
    when one of them is infinite or a Position coordinate exceeds ``POSITION_BOUND_FACTOR``
    times the arm's configured length (in mm) in magnitude. NaN cells are ordinary missing
    samples and are not counted. Needs the capture's length unit.
    """
    bound_mm = POSITION_BOUND_FACTOR * _nominal_length_mm(cfg)
    data = np.asarray(cap.data)
    if data.size == 0:
        return cap, 0, bound_mm
    bound = bound_mm / cap.mm_per_unit
    is_pos = np.array([k.property == "Position" for k in cap.columns], dtype=bool)
    with np.errstate(invalid="ignore"):
        bad = np.isinf(data) | ((np.abs(data) > bound) & is_pos[None, :])
    if not bad.any():
        return cap, 0, bound_mm
    data = data.copy()
    data[bad] = np.nan
    groups: dict[tuple[str, str], list[int]] = {}
    for j, key in enumerate(cap.columns):
        if key.property in ("Position", "Rotation") and key.axis:
            groups.setdefault(key.entity, []).append(j)
    n_bad = 0
    for idx in groups.values():
        rows = bad[:, idx].any(axis=1)
        if rows.any():
            data[np.ix_(rows, idx)] = np.nan
            n_bad += int(rows.sum())
    return replace(cap, data=data), n_bad, bound_mm


def _warn_beyond(source: str, n_bad: int, bound_mm: float) -> None:
    if n_bad:
        take_warning(f"{source}: {n_bad} sample{'s' if n_bad != 1 else ''} (an entity in one "
                     f"frame) with a coordinate beyond {bound_mm:.4g} mm (1e4 x the arm's "
                     "configured length) or not finite are read as missing")


@dataclass(frozen=True, eq=False)
class Poses:
    """Per-frame poses in the base frame (mm). See the module docstring for the conventions.

    Attributes
    ----------
    frame : ndarray, shape (n_frames,), int64
    time : ndarray, shape (n_frames,)
        Seconds: frame / export rate (+ the file's constant offset) when the file's time agrees
        with it within ``TIME_TOLERANCE_S`` (Motive rounds it), else the file's time.
    time_file : ndarray, shape (n_frames,)
        ``Time (Seconds)`` as written.
    base, base_tangent : ndarray, shape (n_frames, 3)
        Ps (zeros) and ds ((0, 0, 1)) where the base pose exists, NaN elsewhere.
    tip, tip_tangent, tip_x : ndarray, shape (n_frames, 3)
        Pf (mm), unit df, and the tip body's unit x axis (orthogonal to df).
    levels : dict of str -> ndarray, shape (n_frames, 3)
        Intermediate backbone points, NaN where the level is missing.
    level_names : tuple of str
        Configured intermediate levels, base -> tip.
    level_missing : dict of str -> ndarray, shape (n_frames,), bool
    valid : ndarray, shape (n_frames,), bool
        Base and tip pose available.
    reason : ndarray, shape (n_frames,), str
        ``""`` where valid, else why not (``"tip rigid body 'Tip' not tracked"``).
    lengths_total, lengths_section1 : ndarray, shape (n_frames, 3), or None
        Potentiometer lengths (mm) joined on frame; NaN where the table has no row. For an
        N-section arm: the last section's and the first section's ``L{k}_{a}`` columns
        (``[lengths] total``/``section1`` of the config), (n_frames, M_k).
    world_to_base : ndarray, shape (n_frames, 4, 4)
        Homogeneous transform from world mm to base-frame mm (NaN where no base pose).
    offsets_mm : dict of str -> ndarray, shape (3,)
        Backbone offsets used for rigid-body ends (configured or estimated from [reference]).
    reference_residual_mm : float or None
        RMS distance of the reference frames' backbone points from the base tangent line.
    fit_error_mm : dict of str -> ndarray, shape (n_frames,)
        For ends and levels read from a marker cluster (``"base"``, ``"tip"`` or the level
        name): the rigid fit's mean marker distance per frame, mm (Motive's Mean Marker Error);
        NaN where the cluster is not tracked.
    """

    frame: np.ndarray
    time: np.ndarray
    time_file: np.ndarray
    base: np.ndarray
    base_tangent: np.ndarray
    tip: np.ndarray
    tip_tangent: np.ndarray
    tip_x: np.ndarray
    levels: dict
    level_names: tuple
    level_missing: dict
    valid: np.ndarray
    reason: np.ndarray
    world_to_base: np.ndarray
    lengths_total: np.ndarray | None = None
    lengths_section1: np.ndarray | None = None
    offsets_mm: dict = field(default_factory=dict)
    reference_residual_mm: float | None = None
    time_recomputed: bool = False
    up_axis: str = "y"
    source: str = ""
    fit_error_mm: dict = field(default_factory=dict)

    @property
    def n_frames(self) -> int:
        return int(self.frame.shape[0])

    @property
    def n_valid(self) -> int:
        return int(np.count_nonzero(self.valid))

    @property
    def n_invalid(self) -> int:
        return self.n_frames - self.n_valid

    def invalid_reasons(self) -> dict[str, int]:
        """Count of frames per reason (only frames without a pose)."""
        reasons, counts = np.unique(self.reason[~self.valid], return_counts=True)
        return {str(r): int(c) for r, c in zip(reasons, counts, strict=True)}

    def summary(self) -> str:
        """One paragraph for reports: valid frames, why the others are not, missing levels."""
        lines = [f"{self.n_valid} of {self.n_frames} frames have a base and tip pose"]
        for r, c in self.invalid_reasons().items():
            lines.append(f"  {c} frames: {r}")
        for name in self.level_names:
            miss = int(np.count_nonzero(self.level_missing[name] & self.valid))
            if miss:
                lines.append(f"  level {name!r} missing in {miss} valid frames")
        return "\n".join(lines)


# ---- rotation helpers ------------------------------------------------------------------------

@dataclass(frozen=True)
class LengthsRows:
    """Rows of a potentiometer lengths table (arrays in: :func:`compute_poses` reads no file).

    ``values`` holds the ``[lengths] total`` columns, then the ``section1`` ones if any.
    """

    frame: np.ndarray            # (r,) int64 frame numbers
    values: np.ndarray           # (r, 3) or (r, 6) mm
    n_section1: int = 0          # 0 or the number of section-1 columns (3 for the CBHA)
    source: str = ""             # the table's path, for messages

    def join(self, frames: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Values on ``frames`` (NaN where the table has no row) and which frames had one."""
        frames = np.asarray(frames)
        order = np.argsort(self.frame)
        tframe, values = self.frame[order], self.values[order]
        n = frames.size
        joined = np.full((n, values.shape[1]), np.nan)
        if tframe.size == 0:
            return joined, np.zeros(n, bool)
        pos = np.clip(np.searchsorted(tframe, frames), 0, tframe.size - 1)
        hit = tframe[pos] == frames
        joined[hit] = values[pos[hit]]
        return joined, hit


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrices ``(n, 3, 3)`` (body -> world) from ``(n, 4)`` (x, y, z, w); NaN kept."""
    q = np.asarray(q, dtype=float)
    x, y, z, w = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    r = np.empty((q.shape[0], 3, 3))
    r[:, 0, 0] = 1 - 2 * (y * y + z * z)
    r[:, 0, 1] = 2 * (x * y - z * w)
    r[:, 0, 2] = 2 * (x * z + y * w)
    r[:, 1, 0] = 2 * (x * y + z * w)
    r[:, 1, 1] = 1 - 2 * (x * x + z * z)
    r[:, 1, 2] = 2 * (y * z - x * w)
    r[:, 2, 0] = 2 * (x * z - y * w)
    r[:, 2, 1] = 2 * (y * z + x * w)
    r[:, 2, 2] = 1 - 2 * (x * x + y * y)
    return r


def _unit(v: np.ndarray) -> np.ndarray:
    with np.errstate(invalid="ignore", divide="ignore"):
        return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _orthogonal_x(tangent: np.ndarray, x: np.ndarray) -> np.ndarray:
    return _unit(x - np.einsum("ni,ni->n", x, tangent)[:, None] * tangent)


@dataclass
class _End:
    point: np.ndarray        # (n, 3) world mm
    tangent: np.ndarray      # (n, 3) unit
    x: np.ndarray            # (n, 3)
    missing: np.ndarray      # (n,) bool
    why: np.ndarray          # (n,) object: reason where missing
    needs_orientation: bool = False   # markers: orient the normal base -> tip later
    marker_offset: np.ndarray | None = None
    rotation: np.ndarray | None = None
    body_position: np.ndarray | None = None
    fit_error: np.ndarray | None = None


def _marker_points(cap: Capture, names, marker_type: str) -> np.ndarray:
    return np.stack([cap.position(marker_type, m) for m in names], axis=0)   # (3, n, 3)


def cluster_fit(cap: Capture, names, marker_type: str, layout=None, where: str = "") -> RigidFit:
    """Rigid-body fit of a marker cluster (see ``cluster`` in :mod:`phshape.take.config`).

    Raises
    ------
    InputError
        If ``layout`` is None and no frame has every cluster marker (no layout to fit).
    """
    measured = np.stack([cap.position(marker_type, m) for m in names], axis=1)   # (n, k, 3)
    if layout is None:
        try:
            layout = layout_from_frames(measured)
        except ValueError:
            raise InputError(f"{cap.source}: {where}: no frame has every marker of the cluster "
                             "tracked, so its layout is unknown; give cluster_layout_mm") from None
    return fit_cluster(layout, measured)


def _cluster_end(cap: Capture, body: BodyConfig, why: np.ndarray) -> _End:
    fit = cluster_fit(cap, body.cluster, body.marker_type, body.cluster_layout_mm,
                      f"[{body.end}] cluster")
    rot, p = fit.rotation, fit.position
    point = p + rot @ np.asarray(body.offset_mm, float)
    tangent = _unit(rot @ axis_vector(body.tangent_axis))
    x = _orthogonal_x(tangent, rot @ axis_vector(body.x_axis))
    missing = ~fit.tracked
    why[missing] = f"{body.end} marker cluster has fewer than 3 markers tracked"
    return _End(point, tangent, x, missing, why, rotation=rot, body_position=p,
                fit_error=fit.mean_error)


def end_pose(cap: Capture, body: BodyConfig) -> _End:
    n = cap.n_frames
    why = np.full(n, "", dtype=object)
    if body.source == "cluster":
        return _cluster_end(cap, body, why)
    if body.source == "fixed":
        point = np.broadcast_to(np.asarray(body.position_mm, float), (n, 3)).copy()
        tangent = np.broadcast_to(_unit(np.asarray(body.tangent, float)), (n, 3)).copy()
        x = _orthogonal_x(tangent, np.broadcast_to(np.asarray(body.x, float), (n, 3)))
        return _End(point, tangent, x, np.zeros(n, bool), why)
    if body.source == "rigid_body":
        p = cap.position("Rigid Body", body.rigid_body)
        rot = quat_to_matrix(cap.quaternion("Rigid Body", body.rigid_body))
        point = p + rot @ np.asarray(body.offset_mm, float)
        tangent = _unit(rot @ axis_vector(body.tangent_axis))
        x = _orthogonal_x(tangent, rot @ axis_vector(body.x_axis))
        missing = ~np.all(np.isfinite(point) & np.isfinite(tangent), axis=1)
        why[missing] = f"{body.end} rigid body {body.rigid_body!r} not tracked"
        return _End(point, tangent, x, missing, why, rotation=rot, body_position=p)
    m = _marker_points(cap, body.markers, body.marker_type)
    centroid = m.mean(axis=0)
    normal = np.cross(m[1] - m[0], m[2] - m[0])
    scale = np.max(np.linalg.norm(m - centroid, axis=2), axis=0)
    nn = np.linalg.norm(normal, axis=1)
    absent = ~np.all(np.isfinite(m), axis=(0, 2))
    with np.errstate(invalid="ignore"):
        degenerate = ~absent & ~(nn > 1e-6 * scale * scale)
    for i, name in enumerate(body.markers):
        lost = ~np.all(np.isfinite(m[i]), axis=1) & (why == "")
        why[lost] = f"{body.end} marker {name!r} not tracked"
    why[degenerate] = f"{body.end} markers are collinear"
    tangent = _unit(normal)
    x = _orthogonal_x(tangent, m[0] - centroid)
    missing = absent | degenerate
    tangent[missing] = np.nan
    offset = np.asarray(body.offset_mm, float) if any(body.offset_mm) else None
    return _End(centroid, tangent, x, missing, why, needs_orientation=True, marker_offset=offset)


def first_finite(points_list: list[np.ndarray], default: np.ndarray) -> np.ndarray:
    """Per frame, the first of ``points_list`` (each (n, 3)) that is tracked, else ``default``."""
    out = default.copy()
    for pts in reversed(points_list):
        ok = np.all(np.isfinite(pts), axis=1)
        out[ok] = pts[ok]
    return out


def _orient_marker_normals(base: _End, tip: _End, level_points: list[np.ndarray]) -> None:
    """Flip triangle normals so they point from base to tip (x is unchanged by a flip).

    The direction base -> tip is taken locally: from the base to the nearest tracked level (for
    the base) and from the last tracked level to the tip (for the tip), falling back to the
    base-tip chord. The chord alone fails for arms bent by more than 180 degrees.
    """
    if base.needs_orientation:
        ahead = first_finite(level_points, tip.point)
        flip = np.einsum("ni,ni->n", base.tangent, ahead - base.point) < 0
        base.tangent[flip] *= -1.0
    if tip.needs_orientation:
        behind = first_finite(level_points[::-1], base.point)
        flip = np.einsum("ni,ni->n", tip.tangent, tip.point - behind) < 0
        tip.tangent[flip] *= -1.0
    for end in (base, tip):
        if end.marker_offset is not None:
            # offset_mm in the virtual body's frame (x, y = t x x, t), once t is oriented
            rot = np.stack([end.x, np.cross(end.tangent, end.x), end.tangent], axis=2)
            end.point = end.point + rot @ end.marker_offset


def level_points(cap: Capture, level) -> np.ndarray:
    if getattr(level, "cluster", None) is not None:
        fit = cluster_fit(cap, level.cluster, level.marker_type, level.cluster_layout_mm,
                          f"level {level.name!r} cluster")
        return fit.position + fit.rotation @ np.asarray(level.offset_mm, float)
    if level.markers is not None:
        return _marker_points(cap, level.markers, level.marker_type).mean(axis=0)
    p = cap.position("Rigid Body", level.rigid_body)
    rot = quat_to_matrix(cap.quaternion("Rigid Body", level.rigid_body))
    return p + rot @ np.asarray(level.offset_mm, float)


def frame_time(cap: Capture) -> tuple[np.ndarray, bool]:
    """Time (s) from frame / export rate when the file's rounded time agrees with it."""
    t_file = np.asarray(cap.time, dtype=float)
    rate = cap.export_frame_rate
    if not rate or rate <= 0 or cap.n_frames == 0:
        return t_file.copy(), False
    t_rate = cap.frame / rate
    offset = rate_time_offset(float(np.median(t_file - t_rate)))
    resid = np.abs(t_file - (t_rate + offset))
    if rate_time_agrees(cap.source, float(np.max(resid))):
        return t_rate + offset, True
    return t_file.copy(), False


def rate_time_offset(median_s: float) -> float:
    """The constant offset of the file's time from frame / rate: its median, 0 when tiny."""
    return 0.0 if abs(median_s) <= TIME_TOLERANCE_S else median_s


def rate_time_agrees(source: str, max_resid_s: float) -> bool:
    """True if frame / rate + offset is the file's time within TIME_TOLERANCE_S; else a warning.

    :func:`frame_time` on a whole take; a take streamed in blocks decides from the same median
    and maximum (exact, over every frame).
    """
    if max_resid_s <= TIME_TOLERANCE_S:
        return True
    take_warning(f"{source}: Time (Seconds) differs from Frame / Export Frame Rate by up to "
                 f"{max_resid_s:.4f} s; using the file's time")
    return False


def prepare_capture(cap: Capture, cfg: Config, *, warn: bool = True) -> Capture:
    """Apply the config's [capture] settings (units, rotation type); error if the unit is unknown.

    Samples no arm can have become missing (:func:`sanitize_capture`), with a warning unless
    ``warn`` is False (a streamed take warns once, for all its blocks).
    """
    if cfg.capture.length_units != "auto":
        cap = cap.with_length_units(cfg.capture.length_units)
    if cap.length_units is None:
        raise ConfigError(
            f"{cap.source}: the take does not say its length unit (no 'Length Units' in line 1) "
            "and the config has [capture] length_units = \"auto\"; set it to \"m\", \"cm\" or "
            "\"mm\" (the unit the take was exported in)."
        )
    if cfg.capture.rotation_type != "auto":
        cap = replace(cap, rotation_type=cfg.capture.rotation_type)
    cap, n_bad, bound_mm = sanitize_capture(cap, cfg)
    if warn:
        _warn_beyond(cap.source, n_bad, bound_mm)
    elif n_bad:
        cap.extra["beyond_bound_samples"] = n_bad
    return cap


def estimate_offsets(cap: Capture, cfg: Config) -> tuple[dict[str, np.ndarray], float, int]:
    """Rigid-body backbone offsets from the ``[reference]`` frames (arm straight).

    Least squares over the reference frames: the tip point and the level points lie on the base
    tangent line, ``(I - ds ds^T)(P - Ps) = 0``. Only the offset components perpendicular to each
    body's tangent axis are estimated (the along-axis component slides along the line and keeps
    its configured value).

    Returns
    -------
    offsets : dict ``"base"``/``"tip"`` -> ndarray (3,), in the body's local frame (mm)
    residual_mm : float, RMS distance from the line after the fit
    n_frames : int, reference frames used
    """
    ref = cfg.reference
    if ref is None:
        raise ConfigError("no [reference] in the config")
    cap = prepare_capture(cap, cfg)
    sel = (cap.frame >= ref.first_frame) & (cap.frame <= ref.last_frame)
    if not sel.any():
        raise ConfigError(f"[reference] frames {ref.first_frame}-{ref.last_frame} are not in "
                          f"{cap.source} (it has frames {cap.frame.min()}-{cap.frame.max()})")
    base = end_pose(cap, cfg.base)
    tip = end_pose(cap, cfg.tip)
    est = set(ref.estimate)
    unknowns: list[tuple[str, np.ndarray]] = []   # (end, basis (3, 2)) in body coordinates
    for name, body in (("base", cfg.base), ("tip", cfg.tip)):
        if name in est:
            t = axis_vector(body.tangent_axis)
            basis = np.eye(3)[:, [i for i in range(3) if t[i] == 0]]
            unknowns.append((name, basis))
    col = {name: 2 * i for i, (name, _) in enumerate(unknowns)}
    n_unk = 2 * len(unknowns)
    # Base point without the estimated part: pb + Rb ob0 (the configured offset).
    rows_a, rows_b = [], []
    ok_base = sel & ~base.missing
    d = base.tangent
    proj = np.eye(3)[None] - d[:, :, None] * d[:, None, :]        # (n, 3, 3)

    def add(mask, point_other, other_end):
        # proj @ (P_other - Ps) = 0, linear in the unknown offset parts.
        k = np.flatnonzero(mask)
        if k.size == 0:
            return
        a = np.zeros((k.size, 3, n_unk))
        if "base" in col:
            a[:, :, col["base"]:col["base"] + 2] = -proj[k] @ base.rotation[k] @ dict(unknowns)["base"]
        if other_end == "tip" and "tip" in col:
            a[:, :, col["tip"]:col["tip"] + 2] = proj[k] @ tip.rotation[k] @ dict(unknowns)["tip"]
        b = -np.einsum("nij,nj->ni", proj[k], point_other[k] - base.point[k])
        rows_a.append(a.reshape(-1, n_unk))
        rows_b.append(b.reshape(-1))

    add(ok_base & ~tip.missing, tip.point, "tip")
    for level in cfg.levels:
        pts = level_points(cap, level)
        add(ok_base & np.all(np.isfinite(pts), axis=1), pts, "level")
    if not rows_a:
        raise ConfigError("[reference]: no reference frame has both the base and a tip or level "
                          "point tracked")
    a = np.concatenate(rows_a)
    b = np.concatenate(rows_b)
    sol, _, rank, sv = np.linalg.lstsq(a, b, rcond=None)
    if rank < n_unk or (sv.size and sv[-1] < 1e-6 * sv[0]):
        raise ConfigError(
            "[reference]: the reference frames do not determine the offsets of "
            + " and ".join(name for name, _ in unknowns)
            + " (add marker levels, or estimate one end only)"
        )
    offsets = {}
    for name, basis in unknowns:
        body = cfg.base if name == "base" else cfg.tip
        offsets[name] = np.asarray(body.offset_mm, float) + basis @ sol[col[name]:col[name] + 2]
    resid = a @ sol - b
    rms = float(np.sqrt(np.mean(resid.reshape(-1, 3) ** 2 * 3))) if resid.size else 0.0
    return offsets, rms, int(np.count_nonzero(ok_base))


@dataclass(frozen=True)
class PoseSetup:
    """What the poses of every frame share: the end bodies (with estimated offsets)."""

    base: BodyConfig
    tip: BodyConfig
    offsets: dict                         # "base"/"tip" -> (3,) offsets of rigid-body ends
    residual: float | None = None         # [reference] fit residual, mm


def pose_setup(cap: Capture, cfg: Config) -> PoseSetup:
    """The end bodies of ``cfg``, their offsets estimated from ``[reference]`` if it has one."""
    residual = None
    base_cfg, tip_cfg = cfg.base, cfg.tip
    if cfg.reference is not None:
        est, residual, used = estimate_offsets(cap, cfg)
        if "base" in est:
            base_cfg = replace(base_cfg, offset_mm=tuple(float(v) for v in est["base"]))
        if "tip" in est:
            tip_cfg = replace(tip_cfg, offset_mm=tuple(float(v) for v in est["tip"]))
        log.info("offsets from %d reference frames: %s (residual %.3f mm)", used,
                 {k: np.round(v, 3).tolist() for k, v in est.items()}, residual)
    offsets = {name: np.asarray(body.offset_mm, float)
               for name, body in (("base", base_cfg), ("tip", tip_cfg))
               if body.source in ("rigid_body", "cluster")}
    return PoseSetup(base_cfg, tip_cfg, offsets, residual)


def config_entities(cfg: Config) -> set[tuple[str, str]]:
    """The (type, name) entities of a take that the poses of ``cfg`` read."""
    out: set[tuple[str, str]] = set()
    for body in (cfg.base, cfg.tip, *cfg.levels):
        names = getattr(body, "cluster", None) or body.markers
        if names is not None and getattr(body, "source", "") != "rigid_body":
            out.update((body.marker_type, m) for m in names)
        elif body.rigid_body is not None:
            out.add(("Rigid Body", body.rigid_body))
    return out


def streams_poses(cfg: Config) -> bool:
    """True if every frame's pose depends on that frame alone (no whole-take estimate).

    Not so with ``[reference]`` offsets, or a marker cluster without ``cluster_layout_mm``
    (its layout is the first frame with every marker).
    """
    bodies = (cfg.base, cfg.tip, *cfg.levels)
    return cfg.reference is None and not any(
        getattr(b, "cluster", None) is not None and b.cluster_layout_mm is None for b in bodies)


def _block_poses(cap: Capture, cfg: Config, setup: PoseSetup) -> dict:
    """The per-frame pose arrays of the rows of ``cap`` (each frame on its own)."""
    n = cap.n_frames
    base = end_pose(cap, setup.base)
    tip = end_pose(cap, setup.tip)
    world_levels = [level_points(cap, level) for level in cfg.levels]
    _orient_marker_normals(base, tip, world_levels)

    # Base frame: columns x, y, z of base-to-world rotation.
    z = base.tangent
    x = _orthogonal_x(z, base.x)
    y = np.cross(z, x)
    r_bw = np.stack([x, y, z], axis=2)                                # (n, 3, 3)
    r_wb = np.transpose(r_bw, (0, 2, 1))
    origin = base.point

    def to_base(points):
        return np.einsum("nij,nj->ni", r_wb, points - origin)

    def dir_to_base(v):
        return np.einsum("nij,nj->ni", r_wb, v)

    base_ok = ~base.missing
    tip_ok = ~tip.missing
    valid = base_ok & tip_ok
    reason = np.where(base.missing & tip.missing, base.why + "; " + tip.why,
                      np.where(base.missing, base.why, tip.why))
    reason = np.where(valid, "", reason).astype(str)

    nan3 = np.full((n, 3), np.nan)
    out = {
        "base": np.where(base_ok[:, None], 0.0, np.nan) * np.ones((n, 3)),
        "base_tangent": np.where(base_ok[:, None], np.array([0.0, 0.0, 1.0]), nan3),
        "tip": np.where(valid[:, None], to_base(tip.point), nan3),
        "valid": valid, "reason": reason,
    }
    tip_tan = np.where(valid[:, None], _unit(dir_to_base(tip.tangent)), nan3)
    out["tip_tangent"] = tip_tan
    out["tip_x"] = np.where(valid[:, None], _orthogonal_x(tip_tan, dir_to_base(tip.x)), nan3)
    for level, world in zip(cfg.levels, world_levels, strict=True):
        pts = to_base(world)
        miss = ~np.all(np.isfinite(pts), axis=1)
        pts[miss] = np.nan
        out["level:" + level.name] = pts
        out["missing:" + level.name] = miss

    w2b = np.zeros((n, 4, 4))
    w2b[:, :3, :3] = r_wb
    w2b[:, :3, 3] = -np.einsum("nij,nj->ni", r_wb, origin)
    w2b[:, 3, 3] = 1.0
    w2b[base.missing] = np.nan
    out["world_to_base"] = w2b
    for name, end in (("base", base), ("tip", tip)):
        if end.fit_error is not None:
            out["fit:" + name] = end.fit_error
    for level in cfg.levels:
        if getattr(level, "cluster", None) is not None:
            out["fit:" + level.name] = cluster_fit(cap, level.cluster, level.marker_type,
                                                   level.cluster_layout_mm).mean_error
    return out


def _join_lengths(cap: Capture, cfg: Config, lengths: LengthsRows | None):
    """``(lengths_total, lengths_section1, frames without a lengths row)`` of ``cap``'s rows."""
    lengths_total = lengths_s1 = None
    if cfg.lengths is not None and lengths is None:
        raise ConfigError(f"{cfg.lengths.file}: the config has a [lengths] table; pass its rows "
                          "(phshape.pipeline.common.read_lengths reads them).")
    if lengths is None:
        return None, None, 0
    joined, hit = lengths.join(cap.frame)
    n_total = joined.shape[1] - lengths.n_section1   # 3 (CBHA) or the last section's M
    lengths_total = joined[:, :n_total]
    if lengths.n_section1:
        lengths_s1 = joined[:, n_total:]
    return lengths_total, lengths_s1, int(np.count_nonzero(~hit))


def _poses(cap: Capture, cfg: Config, setup: PoseSetup, arrays: dict, joined: tuple,
           time: np.ndarray, recomputed: bool) -> Poses:
    names = tuple(lv.name for lv in cfg.levels)
    return Poses(
        frame=np.asarray(cap.frame, dtype=np.int64).copy(), time=time,
        time_file=np.asarray(cap.time, float).copy(),
        base=arrays["base"], base_tangent=arrays["base_tangent"], tip=arrays["tip"],
        tip_tangent=arrays["tip_tangent"], tip_x=arrays["tip_x"],
        levels={k: arrays["level:" + k] for k in names}, level_names=names,
        level_missing={k: arrays["missing:" + k] for k in names}, valid=arrays["valid"],
        reason=arrays["reason"], world_to_base=arrays["world_to_base"],
        lengths_total=joined[0], lengths_section1=joined[1], offsets_mm=setup.offsets,
        reference_residual_mm=setup.residual, time_recomputed=recomputed,
        up_axis=cfg.capture.up_axis, source=cap.source,
        fit_error_mm={k[4:]: v for k, v in arrays.items() if k.startswith("fit:")},
    )


@dataclass
class PoseTally:
    """What the pose log lines of a take say, summed block by block (a streamed take)."""

    frames: int = 0
    no_lengths: int = 0                                   # frames without a lengths row
    reasons: dict = field(default_factory=dict)           # reason -> frames without a pose
    fit: dict = field(default_factory=dict)               # name -> [sum, count, max]

    def add(self, poses: Poses, no_lengths: int) -> None:
        self.frames += poses.n_frames
        self.no_lengths += no_lengths
        for r, c in poses.invalid_reasons().items():
            self.reasons[r] = self.reasons.get(r, 0) + c
        for name, err in poses.fit_error_mm.items():
            fin = err[np.isfinite(err)]
            acc = self.fit.setdefault(name, [0.0, 0, -np.inf])
            if fin.size:
                acc[0] += float(fin.sum())
                acc[1] += int(fin.size)
                acc[2] = max(acc[2], float(fin.max()))


def _log_lengths(source: str, no_lengths: int, lengths: LengthsRows | None) -> None:
    if lengths is not None and no_lengths:
        take_warning(f"{source}: {no_lengths} frames have no row in the lengths table "
                     f"{lengths.source}")


def _log_fit(source: str, name: str, mean: float, mx: float) -> None:
    log.info("%s: %s marker-cluster fit: mean marker error %.3f mm (max %.3f)", source, name,
             mean, mx)


def _log_invalid(source: str, n_invalid: int, n: int, reasons: dict) -> None:
    if n_invalid:
        take_warning(f"{source}: {n_invalid} of {n} frames have no base/tip pose: "
                     + " | ".join(f"{c} x {r}" for r, c in reasons.items()))


def log_tally(source: str, tally: PoseTally, lengths: LengthsRows | None) -> None:
    """The log lines :func:`compute_poses` writes for a whole take, from a streamed take's tally."""
    _log_lengths(source, tally.no_lengths, lengths)
    for name, (total, count, mx) in tally.fit.items():
        if count:
            _log_fit(source, name, total / count, mx)
    reasons = dict(sorted(tally.reasons.items()))
    _log_invalid(source, sum(reasons.values()), tally.frames, reasons)


def _assemble(cap: Capture, cfg: Config, setup: PoseSetup, arrays: dict,
              lengths: LengthsRows | None) -> Poses:
    """The Poses of the whole take ``cap`` (frame, time, source) from its per-frame arrays."""
    joined = _join_lengths(cap, cfg, lengths)
    _log_lengths(cap.source, joined[2], lengths)
    for name, err in arrays.items():
        if name.startswith("fit:") and np.isfinite(err).any():
            _log_fit(cap.source, name[4:], float(np.nanmean(err)), float(np.nanmax(err)))
    time, recomputed = frame_time(cap)
    poses = _poses(cap, cfg, setup, arrays, joined, time, recomputed)
    _log_invalid(cap.source, poses.n_invalid, cap.n_frames, poses.invalid_reasons())
    return poses


def compute_poses(cap: Capture, cfg: Config, lengths: LengthsRows | None = None) -> Poses:
    """Base frame, Ps, ds, Pf, df, level points and lengths for every frame (vectorised).

    Raises
    ------
    ConfigError
        If the take has no length unit and the config does not supply one.
    InputError
        If a configured rigid body or marker is not in the take (the message lists what is).
    """
    cap = prepare_capture(cap, cfg)
    setup = pose_setup(cap, cfg)
    return _assemble(cap, cfg, setup, _block_poses(cap, cfg, setup), lengths)


def join_short_blocks(blocks: Iterable[Capture], min_rows: int) -> Iterator[Capture]:
    """Consecutive blocks of rows, each joined to its neighbour while either has fewer than
    ``min_rows`` rows (numpy takes other loops for one-row arrays: ``einsum`` over a single
    frame rounds differently, and the poses must not depend on where a reader's blocks end).
    The last block is held until the next one comes, so the output never ends on a short block
    that could have been joined."""
    held = None
    for block in blocks:
        if held is None:
            held = block
        elif held.n_frames < min_rows or block.n_frames < min_rows:
            held = replace(held, frame=np.concatenate([held.frame, block.frame]),
                           time=np.concatenate([held.time, block.time]),
                           data=np.concatenate([held.data, block.data]))
        else:
            yield held
            held = block
    if held is not None:
        yield held


def block_poses(block: Capture, cfg: Config, setup: PoseSetup,
                lengths: LengthsRows | None = None) -> tuple[Poses, int]:
    """The poses of a block of rows, each frame on its own (:func:`streams_poses`), and the
    number of its frames without a lengths row.

    ``time`` is the file's time (``time_recomputed`` False): the whole-take time rule is the
    caller's (:func:`rate_time_offset`, :func:`rate_time_agrees`). A pure function of the block.
    """
    cap = prepare_capture(block, cfg)
    part = _block_poses(cap, cfg, setup)
    joined = _join_lengths(cap, cfg, lengths)
    return _poses(cap, cfg, setup, part, joined, np.asarray(cap.time, float).copy(), False), \
        joined[2]


def header_setup(header: Capture, cfg: Config) -> PoseSetup | None:
    """The pose setup of a take from its header (a capture without rows), or None when the
    header leaves the length unit unknown (:func:`compute_poses` on the whole take says so)."""
    try:
        return pose_setup(prepare_capture(header, cfg), cfg)
    except ConfigError:
        return None


def iter_block_poses(blocks: Iterable[Capture], cfg: Config, setup: PoseSetup,
                     lengths: LengthsRows | None = None,
                     tally: PoseTally | None = None) -> Iterator[Poses]:
    """The poses of a take's blocks of rows, in order (:func:`block_poses` over
    :func:`join_short_blocks`); ``tally`` sums what the take's pose log lines say
    (:func:`log_tally` writes them once the take is read)."""
    if not streams_poses(cfg):
        raise ConfigError("these poses need the whole take ([reference] or a cluster "
                          "without cluster_layout_mm); use compute_poses")
    for block in join_short_blocks(blocks, PoseStream.MIN_ROWS):
        poses, no_lengths = block_poses(block, cfg, setup, lengths)
        if tally is not None:
            tally.add(poses, no_lengths)
        yield poses


class PoseStream:
    """The poses of a whole take gathered block by block (``for block in iter_blocks(...):
    stream.add(block)``): only the per-frame poses stay, never the take's columns. For configs
    where :func:`streams_poses` holds; the result equals :func:`compute_poses` on the whole take.
    """

    #: Blocks of fewer rows are joined to a neighbour before their poses are computed
    #: (:func:`join_short_blocks`).
    MIN_ROWS = 16

    def __init__(self, cfg: Config) -> None:
        if not streams_poses(cfg):
            raise ConfigError("these poses need the whole take ([reference] or a cluster "
                              "without cluster_layout_mm); use compute_poses")
        self.cfg = cfg
        self._rows = 0                      # rows computed so far
        self._capacity = 0                  # rows the arrays are allocated for (reserve)
        self._arrays: dict = {}             # key -> per-frame array, rows [0, _rows) filled
        self._reasons: list[np.ndarray] = []   # per block (their string widths differ)
        self._pending: Capture | None = None
        self._setup: PoseSetup | None = None
        self._beyond = 0                    # samples beyond the bound, summed over blocks

    def reserve(self, rows: int) -> None:
        """At most ``rows`` rows will be added: the pose arrays are allocated once, filled in
        place (no per-block pieces beside the whole-take arrays)."""
        self._capacity = max(int(rows), 0)

    def accepts(self, header: Capture) -> bool:
        """False if the take's header leaves the length unit unknown (compute_poses says so)."""
        self._setup = header_setup(header, self.cfg)
        return self._setup is not None

    def add(self, block: Capture) -> None:
        """Rows following those added before (the last block waits for the next one)."""
        held = self._pending
        if held is None:
            self._pending = block
        elif held.n_frames < self.MIN_ROWS or block.n_frames < self.MIN_ROWS:
            self._pending = replace(held, frame=np.concatenate([held.frame, block.frame]),
                                    time=np.concatenate([held.time, block.time]),
                                    data=np.concatenate([held.data, block.data]))
        else:
            self._compute(held)
            self._pending = block

    def _compute(self, block: Capture) -> None:
        cap = prepare_capture(replace(block, extra=dict(block.extra)), self.cfg, warn=False)
        self._beyond += int(cap.extra.get("beyond_bound_samples", 0))
        if self._setup is None:
            self._setup = pose_setup(cap, self.cfg)
        part = _block_poses(cap, self.cfg, self._setup)
        self._reasons.append(part.pop("reason"))
        k = cap.n_frames
        lo, hi = self._rows, self._rows + k
        if hi > self._capacity:     # more rows than reserved: grow (amortised doubling)
            self._capacity = max(hi, 2 * self._capacity)
            for key, arr in self._arrays.items():
                grown = np.empty((self._capacity,) + arr.shape[1:], dtype=arr.dtype)
                grown[:lo] = arr[:lo]
                self._arrays[key] = grown
        for key, value in part.items():
            if key not in self._arrays:
                self._arrays[key] = np.empty((self._capacity,) + value.shape[1:],
                                             dtype=value.dtype)
            self._arrays[key][lo:hi] = value
        self._rows = hi

    def finish(self, cap: Capture, lengths: LengthsRows | None = None) -> Poses:
        """The Poses of the whole take; ``cap`` holds its frame, time and header (no columns)."""
        cap = prepare_capture(cap, self.cfg)
        if self._pending is not None:
            self._compute(self._pending)
            self._pending = None
        if not self._reasons:
            raise InputError(f"{cap.source}: no rows were streamed")
        _warn_beyond(cap.source, self._beyond, POSITION_BOUND_FACTOR
                     * float(self.cfg.robot.nominal_length_mm))
        self._beyond = 0
        n = self._rows
        # rows fewer than reserved (blank lines): views, or copies when much was reserved
        arrays = {key: arr if arr.shape[0] == n else arr[:n] if n >= 0.9 * arr.shape[0]
                  else arr[:n].copy() for key, arr in self._arrays.items()}
        arrays["reason"] = np.concatenate(self._reasons)
        self._arrays, self._reasons, self._rows = {}, [], 0
        if n != cap.n_frames:
            raise InputError(f"{cap.source}: {n} rows streamed for {cap.n_frames} frames")
        return _assemble(cap, self.cfg, self._setup, arrays, lengths)
