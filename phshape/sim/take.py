"""Simulated Motive takes of the CBHA (or an N-section arm): equilibrium shapes -> markers,
rigid bodies, lengths.

Frames and conventions
----------------------
- **Base frame** (all truth tables): origin at the base backbone point, ``z`` along the backbone
  at the base, ``x`` toward tube angle 0 deg, mm.
- **Motive world**: Y up, right-handed; the base frame sits at ``base_position_m`` with rotation
  ``base_euler_xyz_deg`` (scipy extrinsic ``xyz``), i.e. ``x_world = R_wb x_base + t_wb``.
- Rigid body ``Base``: pivot at the base backbone point, local axes = base frame axes. Rigid body
  ``Tip``: pivot at the tip backbone point, local ``z`` = backbone tangent, local ``x`` = material
  ``d1`` (continuous with the base ``x``; the arm barely twists). So ``offset_mm = [0, 0, 0]``.
  Their poses are *fitted* (Kabsch) to the noisy measured positions of their plate markers (6 on the
  base flange, 4 on the tip plate), as
  Motive solves a rigid body; ``Mean Marker Error`` is the mean fit residual (in metres), and the
  ``Rigid Body Marker`` columns are the solved marker positions. A rigid body is blank in frames
  where fewer than 3 of its markers are seen.
- Markers ``CBHA:<level>_t<i>`` for levels base, mid1, junction, mid2, tip (rest arc lengths 0,
  L1/2, L1, L1 + L2/2, L1 + L2) and tubes i = 1..3, at the tube radius ``r(s)`` and angle
  ``psi_i`` in the material frame: their centroid is the backbone point.
- Noise: i.i.d. Gaussian per axis (``noise_mm``) on every measured marker; occlusion: per marker,
  contiguous gaps of 2-8 frames whose expected fraction of missing samples is ``occlusion``.
- **Other layouts** (N sections, M actuators per section, tendons: every layout but the CBHA's
  2 x 3 tubes, :func:`level_layout`): levels ``base, mid1, junction1, mid2, junction2, ...,
  midN, tip`` (every section's mid-point and end; ``junction{k}`` ends section k), each tracked
  by a ring of three markers ``Arm:<level>_m<i>`` 120 deg apart (from section k's first
  actuator angle) at the section's actuator radius, so their centroid is the backbone point.
  Lengths: ``L{k}_{a}`` (actuator a of section k, base to the end of section k, the path
  integrated in the rod solve), potentiometer/encoder noise as for the CBHA.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from phshape.geometry.rigid import fit_rigid_body
from phshape.kinematics.actuation import SimulatorSettings
from phshape.kinematics.rod_statics import G0, Equilibrium, solve_equilibrium
from phshape.sim import scenes

logger = logging.getLogger(__name__)

LEVELS = ("base", "mid1", "junction", "mid2", "tip")
#: Rigid-body plate markers in the body frame, mm (asymmetric, as Motive needs).
# The base plate is large (the arm's mounting flange on its table/Robotino) so that the per-frame
# base pose, and hence every base-frame point, is not dominated by rigid-body fit noise.
BASE_PLATE_MM = np.array([[105.0, 0.0, -20.0], [55.0, 80.0, -10.0], [-60.0, 85.0, -30.0],
                          [-100.0, -10.0, -15.0], [-45.0, -90.0, -25.0], [70.0, -75.0, -10.0]])
TIP_PLATE_MM = np.array([[50.0, 0.0, 10.0], [-18.0, 46.0, 10.0],
                         [-38.0, -30.0, 14.0], [10.0, -52.0, 10.0]])
CHUNK = 64


@dataclass(frozen=True)
class SimulatedTake:
    """Everything a simulated take consists of (arrays batch first, mm unless stated).

    Attributes
    ----------
    settings : SimulatorSettings
    mode : str
    seed : int
    mass_g : float
    noise_mm, occlusion : float
    frame : ndarray, shape (n_frames,)
    pressures : ndarray, shape (n_frames, 6)
        Inputs, bar.
    eq : Equilibrium
        True shapes in the base frame.
    level_s : ndarray, shape (5,)
        Rest arc length of the tracked levels.
    markers_true : dict name -> ndarray, shape (n_frames, 3)
        True positions of every measured marker, world frame.
    markers_measured : dict name -> ndarray, shape (n_frames, 3)
        Noisy, with NaN in occlusion gaps.
    rigid_bodies : dict name -> dict
        ``quat`` (n_frames, 4) x, y, z, w; ``position`` (n_frames, 3); ``error`` (n_frames,);
        ``markers`` (n_frames, k, 3) solved marker positions; ``quality`` (n_frames, k); all NaN
        where the body is not tracked. World frame.
    lengths_true, lengths_measured : ndarray, shape (n_frames, 6) or (n_frames, sum M)
        L1, L2, L3 (base to tip) and l1, l2, l3 (base to junction), mm; other layouts
        ``length_columns`` (L1_1 .. LN_M).
    noise_seed : int or None
        Seed of the measurement noise and occlusions when it is not ``seed``.
    levels : tuple of str
        Names of the tracked levels, base to tip (``level_s`` order).
    length_columns : tuple of str
        Names of the ``lengths_*`` columns.
    """

    settings: SimulatorSettings
    mode: str
    seed: int
    mass_g: float
    noise_mm: float
    occlusion: float
    frame: np.ndarray
    pressures: np.ndarray
    eq: Equilibrium
    level_s: np.ndarray
    markers_true: dict
    markers_measured: dict
    rigid_bodies: dict
    lengths_true: np.ndarray
    lengths_measured: np.ndarray
    noise_seed: int | None = None
    levels: tuple = LEVELS
    length_columns: tuple = ("L1", "L2", "L3", "l1", "l2", "l3")

    @property
    def n_frames(self) -> int:
        return int(self.frame.size)

    def world(self, points_base):
        """Base-frame points (..., 3) -> Motive world, mm."""
        s = self.settings
        return s.base_rotation.apply(np.asarray(points_base).reshape(-1, 3)).reshape(
            np.shape(points_base)) + s.base_position_mm


def solve_shapes(settings: SimulatorSettings, pressures, mass_g: float = 0.0,
                 progress: Callable[[int, int], None] | None = None) -> Equilibrium:
    """Equilibrium shapes for a sequence of inputs, solved in chunks (batched within a chunk).

    ``pressures`` are the inputs: tube pressures (bar) or tendon tensions (N), (n, sum M).
    """
    pressures = np.atleast_2d(np.asarray(pressures, dtype=float))
    rod = settings.rod
    g = settings.gravity_base
    stretch, bstar, stiff = settings.rod_inputs(pressures)
    moment = settings.actuator_moment(pressures)
    tip = g * (mass_g * 1e-3)
    parts = []
    n = pressures.shape[0]
    for i0 in range(0, n, CHUNK):
        sl = slice(i0, min(n, i0 + CHUNK))
        am = {} if moment is None else {"actuator_moment": moment[sl]}
        kw = dict(stiffening=stiff[sl], tip_force=tip, gravity=g, step_mm=settings.sample_step_mm)
        eq = solve_equilibrium(rod, stretch[sl], bstar[sl], **kw, **am)
        if not eq.success.all():
            # Load continuation for the hard frames: half the load first, then the full load.
            bad = np.flatnonzero(~eq.success)
            ab = {} if moment is None else {"actuator_moment": moment[sl][bad]}
            half = solve_equilibrium(rod, stretch[sl][bad], bstar[sl][bad], stiffening=stiff[sl][bad],
                                     tip_force=0.5 * tip, gravity=0.5 * g,
                                     step_mm=settings.sample_step_mm, **ab)
            retry = solve_equilibrium(rod, stretch[sl][bad], bstar[sl][bad], stiffening=stiff[sl][bad],
                                      tip_force=tip, gravity=g, m0_guess=half.base_moment,
                                      step_mm=settings.sample_step_mm, **ab)
            eq = _merge(eq, retry, bad)
        parts.append(eq)
        if progress is not None:
            progress(sl.stop, n)
    return concat_equilibria(parts)


def _merge(eq: Equilibrium, other: Equilibrium, idx) -> Equilibrium:
    out = {}
    for name in Equilibrium.__dataclass_fields__:
        a = getattr(eq, name)
        if name in ("s", "section_index"):
            out[name] = a
        else:
            a = a.copy()
            a[idx] = getattr(other, name)
            out[name] = a
    return Equilibrium(**out)


def concat_equilibria(parts) -> Equilibrium:
    """Equilibria of consecutive frame chunks as one (the grid ``s`` is shared)."""
    first = parts[0]
    return Equilibrium(**{
        name: getattr(first, name) if name in ("s", "section_index")
        else np.concatenate([getattr(p, name) for p in parts], axis=0)
        for name in Equilibrium.__dataclass_fields__
    })


def tube_points(settings: SimulatorSettings, eq: Equilibrium, idx) -> np.ndarray:
    """Tube-axis points at grid samples ``idx``: (n_frames, len(idx), n_tubes, 3), base frame."""
    psi = settings.tube_angles
    r = settings.rod.radius_at(eq.s[idx])
    rot = eq.rotations[:, idx]
    d1, d2 = rot[..., 0], rot[..., 1]
    off = (np.cos(psi)[None, None, :, None] * d1[:, :, None, :]
           + np.sin(psi)[None, None, :, None] * d2[:, :, None, :])
    return eq.positions[:, idx, None, :] + r[None, :, None, None] * off


@dataclass(frozen=True)
class LevelLayout:
    """The tracked levels of a simulated arm and their marker rings (rest arc length, mm).

    ``section[j]`` is the 0-based section whose radius and first angle level ``j``'s ring uses;
    ``angles[j]`` the ring's marker angles (rad) in the material frame.
    """

    names: tuple[str, ...]
    s: np.ndarray
    section: tuple[int, ...]
    angles: tuple[np.ndarray, ...]
    prefix: str
    marker_tag: str

    def marker_names(self, j: int) -> list[str]:
        return [f"{self.prefix}:{self.names[j]}_{self.marker_tag}{i + 1}"
                for i in range(self.angles[j].size)]


def level_layout(settings: SimulatorSettings) -> LevelLayout:
    """Levels and marker rings: the CBHA's (:data:`LEVELS`, tube markers) or the N-section ones."""
    lengths = np.asarray(settings.section_lengths_mm, dtype=float)
    if settings.is_cbha:
        l1, l2 = lengths
        s = np.array([0.0, 0.5 * l1, l1, l1 + 0.5 * l2, l1 + l2])
        return LevelLayout(LEVELS, s, (0, 0, 0, 1, 1), (settings.tube_angles,) * 5, "CBHA", "t")
    ends = np.concatenate([[0.0], np.cumsum(lengths)])
    n = lengths.size
    names, s, sec = ["base"], [0.0], [0]
    for k in range(n):
        names.append(f"mid{k + 1}")
        s.append(ends[k] + 0.5 * lengths[k])
        sec.append(k)
        names.append(f"junction{k + 1}" if k < n - 1 else "tip")
        s.append(ends[k + 1])
        sec.append(k)
    first = [float(a[0]) for a in settings.section_angles]
    angles = tuple(first[k] + np.deg2rad([0.0, 120.0, 240.0]) for k in sec)
    return LevelLayout(tuple(names), np.array(s), tuple(sec), angles, "Arm", "m")


def level_points(settings: SimulatorSettings, eq: Equilibrium, layout: LevelLayout,
                 idx) -> list[np.ndarray]:
    """Ring marker points of every level: one (n_frames, n_markers, 3) array each, base frame."""
    rod = settings.rod
    out = []
    for j, i in enumerate(idx):
        psi = layout.angles[j]
        r = float(rod.section_radius(layout.section[j], eq.s[i]))
        rot = eq.rotations[:, i]
        off = (np.cos(psi)[None, :, None] * rot[:, None, :, 0]
               + np.sin(psi)[None, :, None] * rot[:, None, :, 1])
        out.append(eq.positions[:, i, None, :] + r * off)
    return out


def length_columns(settings: SimulatorSettings) -> tuple[str, ...]:
    """Columns of the simulated lengths: L1..L3, l1..l3 (CBHA layout) or L1_1 .. LN_M."""
    if settings.is_cbha_layout:
        return ("L1", "L2", "L3", "l1", "l2", "l3")
    return tuple(f"L{k + 1}_{a + 1}" for k, m in enumerate(settings.n_actuators)
                 for a in range(m))


def occlusion_mask(rng, n_frames: int, n_entities: int, fraction: float,
                   gap_range=(2, 8)) -> np.ndarray:
    """Missing-sample mask (n_frames, n_entities): contiguous gaps, expected ``fraction`` missing."""
    mask = np.zeros((n_frames, n_entities), dtype=bool)
    if fraction <= 0:
        return mask
    mean_len = 0.5 * (gap_range[0] + gap_range[1])
    p_start = min(1.0, fraction / mean_len)
    starts = np.argwhere(rng.random((n_frames, n_entities)) < p_start)
    lengths = rng.integers(gap_range[0], gap_range[1] + 1, size=len(starts))
    for (f, e), length in zip(starts, lengths, strict=True):
        mask[f:f + length, e] = True
    return mask


def continuous_quat(q):
    """Flip quaternion signs so consecutive tracked frames are in the same hemisphere."""
    q = q.copy()
    prev = None
    for i in range(q.shape[0]):  # tiny loop over frames with NaN gaps; not a hot path
        if np.isnan(q[i, 0]):
            continue
        if (q[i, 3] < 0) if prev is None else (np.dot(q[i], prev) < 0):
            q[i] = -q[i]
        prev = q[i]
    return q


def simulate_take(
    settings: SimulatorSettings,
    mode: str = "trajectory",
    n_frames: int | None = None,
    *,
    mass_g: float = 0.0,
    seed: int = 0,
    noise_mm: float = 0.3,
    occlusion: float = 0.0,
    noise_seed: int | None = None,
    pressures=None,
    progress: Callable[[int, int], None] | None = None,
) -> SimulatedTake:
    """Simulate a take: inputs -> equilibrium shapes -> noisy Motive entities and lengths.

    ``pressures`` (n_frames, 6) in bar overrides ``mode``; otherwise the inputs come from
    :func:`phshape.sim.scenes.make_inputs` with ``seed``. Measurement noise and occlusions use a
    separate stream seeded from ``noise_seed`` (default: ``seed``), so the same seed gives the same
    inputs at every mass, and a different ``noise_seed`` draws an independent noise realisation
    (marker noise, occlusions, potentiometer noise) for the same inputs.
    """
    if pressures is None:
        if mode not in scenes.MODES:
            raise ValueError(f"unknown mode {mode!r}; valid modes are {', '.join(scenes.MODES)}")
        n_frames = scenes.DEFAULT_FRAMES[mode] if n_frames is None else int(n_frames)
        pressures = scenes.make_section_inputs(mode, n_frames, settings.section_angles,
                                               settings.input_range, seed)
    pressures = np.atleast_2d(np.asarray(pressures, dtype=float))
    n = pressures.shape[0]
    if not (math.isfinite(mass_g) and mass_g >= 0):
        raise ValueError(f"`mass_g` must be >= 0, got {mass_g}")
    eq = solve_shapes(settings, pressures, mass_g, progress)

    layout = level_layout(settings)
    level_s = layout.s
    idx = np.array([int(np.argmin(np.abs(eq.s - v))) for v in level_s])
    if np.max(np.abs(eq.s[idx] - level_s)) > 1e-9:  # pragma: no cover - grid guarantees it
        raise RuntimeError("level arc lengths are not grid samples")

    rng = np.random.default_rng([seed if noise_seed is None else int(noise_seed), 7919])
    to_world = settings.base_rotation
    t_wb = settings.base_position_mm
    r_wb = to_world.as_matrix()

    true_pts: dict[str, np.ndarray] = {}
    if settings.is_cbha:
        tubes = tube_points(settings, eq, idx)  # (n, 5, n_tubes, 3)
        for j, level in enumerate(LEVELS):
            for i in range(tubes.shape[2]):
                true_pts[f"CBHA:{level}_t{i + 1}"] = tubes[:, j, i] @ r_wb.T + t_wb
    else:
        for j, pts in enumerate(level_points(settings, eq, layout, idx)):
            for i, name in enumerate(layout.marker_names(j)):
                true_pts[name] = pts[:, i] @ r_wb.T + t_wb
    # Rigid-body plate markers (true, world).
    tip_rot = r_wb[None] @ eq.rotations[:, -1]
    tip_pos = eq.positions[:, -1] @ r_wb.T + t_wb
    bodies_true = {
        "Base": (np.broadcast_to(r_wb, (n, 3, 3)), np.broadcast_to(t_wb, (n, 3)), BASE_PLATE_MM),
        "Tip": (tip_rot, tip_pos, TIP_PLATE_MM),
    }
    for name, (rot, pos, plate) in bodies_true.items():
        pts = np.einsum("fij,kj->fki", rot, plate) + pos[:, None]
        for k in range(plate.shape[0]):
            true_pts[f"{name}:Marker{k + 1}"] = pts[:, k]

    measured, rigid = measure(rng, true_pts, bodies_true, n, noise_mm, occlusion)

    if settings.is_cbha_layout:
        lengths_true = np.concatenate([eq.tube_lengths[:, 1], eq.tube_lengths[:, 0]], axis=1)
    else:
        lengths_true = settings.actuator_lengths(eq.tube_lengths)
    sig = settings.potentiometer_noise_mm
    lengths_meas = lengths_true + (rng.normal(0.0, sig, lengths_true.shape) if sig > 0 else 0.0)
    return SimulatedTake(
        settings=settings, mode=mode, seed=seed, mass_g=float(mass_g), noise_mm=float(noise_mm),
        occlusion=float(occlusion), frame=np.arange(n), pressures=pressures, eq=eq,
        level_s=level_s, markers_true=true_pts, markers_measured=measured, rigid_bodies=rigid,
        lengths_true=lengths_true, lengths_measured=lengths_meas,
        noise_seed=None if noise_seed is None else int(noise_seed),
        levels=layout.names, length_columns=length_columns(settings),
    )


__all__ = ["G0", "LEVELS", "LevelLayout", "SimulatedTake", "concat_equilibria", "length_columns",
           "level_layout", "level_points", "simulate_take", "solve_shapes"]


def measure(rng, true_pts: dict, bodies_true: dict, n: int, noise_mm: float, occlusion: float):
    """What the cameras see: noisy, occluded markers and the rigid bodies fitted to them.

    ``true_pts`` maps marker names to true world positions (n, 3) mm (NaN where a marker has no
    defined position); ``bodies_true`` maps rigid-body names to (rotation, position, plate) with
    plate markers named ``<body>:Marker<k>`` in ``true_pts``. Returns ``(measured, rigid)``: the
    measured markers (NaN while occluded) and, per body, its fitted pose, Mean Marker Error, solved
    plate markers, Marker Quality and tracked mask (blank when fewer than 3 markers are seen).
    """
    names = list(true_pts)
    miss = occlusion_mask(rng, n, len(names), occlusion)
    measured = {}
    for j, name in enumerate(names):
        noisy = true_pts[name] + rng.normal(0.0, noise_mm, size=(n, 3)) if noise_mm > 0 \
            else true_pts[name].copy()
        noisy = np.array(noisy, dtype=float)
        noisy[miss[:, j]] = np.nan
        noisy[~np.all(np.isfinite(true_pts[name]), axis=1)] = np.nan
        measured[name] = noisy
    rigid = {}
    for name, (_, _, plate) in bodies_true.items():
        k = plate.shape[0]
        meas = np.stack([measured[f"{name}:Marker{i + 1}"] for i in range(k)], axis=1)
        vis = ~np.isnan(meas[..., 0])
        rot, pos, tracked = fit_rigid_body(plate, meas, vis)
        solved = np.einsum("fij,kj->fki", rot, plate) + pos[:, None]
        resid = np.linalg.norm(np.where(vis[..., None], meas - solved, 0.0), axis=2)
        err = resid.sum(axis=1) / np.maximum(vis.sum(axis=1), 1)
        quat = np.full((n, 4), np.nan)
        if tracked.any():
            quat[tracked] = Rotation.from_matrix(rot[tracked]).as_quat()
        quality = np.where(vis, np.clip(1.0 - resid / (10.0 * max(noise_mm, 1e-3)), 0.0, 1.0), 0.0)
        quality[~tracked] = np.nan
        err[~tracked] = np.nan
        rigid[name] = dict(quat=continuous_quat(quat), position=pos, error=err,
                           markers=solved, quality=quality, tracked=tracked)
    return measured, rigid
