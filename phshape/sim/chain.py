"""The closed-loop chain scene of thesis 5.4: two CBHA arms holding a rope that hangs under its weight.

Layout (Motive world, Y up, mm)
-------------------------------
Two CBHA arms stand side by side on a table, bases fixed ``base_distance_mm`` apart along world
``x``, each pointing up (base tangent = world +Y) with its base-frame ``x`` axis toward the other
arm. Each arm's tip plate carries a clip that holds one end of a rope: the rope leaves the tip
along ``clip_direction`` (in the tip body frame: ``(sin a, 0, cos a)``, ``a = clip_angle_deg``
from the tip tangent toward the tip's x axis, i.e. inward and down for ``a > 90``), so at each
joint the rope's tangent differs from the arm's tip tangent: the joints are C0 (thesis 5.3.2).

Mechanics (no curve model is used to make any shape)
----------------------------------------------------
- Arms: :func:`phshape.sim.take.solve_shapes`-like Kirchhoff rod equilibria (phshape.kinematics.rod_statics),
  driven by their own smooth pressure trajectories (phshape.sim.scenes.trajectory, one seed each),
  with gravity and the rope's pull as a tip point force.
- Rope: an isotropic, inextensible Kirchhoff rod of very low bending stiffness ``EI`` clamped at
  both tip clips (clamped-clamped), under its own weight; twist-free (a swivel at one clip, so the
  twisting moment is zero)::

      p' = t,  t' = (m x t) / EI,  m' = -t x n,  n' = -rho g,      (s = arc length)

  with ``p(0) = B``, ``t(0) = clip 1``, ``m(0) . t(0) = 0``, ``p(L) = C``, ``t(L) = -clip 2``: a
  12-state two-point boundary-value problem solved per frame by collocation
  (:func:`scipy.integrate.solve_bvp`), non-dimensionalised by ``L`` and the rope's weight, warm
  started from the previous frame (continuation along the trajectory; the boundary layers of
  length ``sqrt(EI / T)`` near the clamps defeat single shooting).
- Coupling: the rope's end forces ``n(0)`` (on arm 1's tip) and ``-n(L)`` (on arm 2's tip) load
  the arms; arm and rope are solved alternately (``coupling_iterations`` fixed-point passes, the
  first with half the rope's weight on each tip). The clamp *moments* of the rope on the tips are
  neglected (the arm solver has a free tip, ``m(L) = 0``): with a rope's ``EI`` they are 1-9 % of
  the moment of the rope's pull about the arm base in this scene (0.7-4 N mm against 45-70 N mm).
  Contact (rope against arm or table) is ignored.

Markers
-------
- Arm k (k = 1, 2): rigid bodies ``Base<k>`` and ``Tip<k>`` (pivot = backbone point, +z along the
  backbone; fitted to 6 and 4 plate markers) and tube markers ``CBHA<k>:<level>_t<i>`` for levels
  base, mid1, junction, mid2, tip, as in the single-arm take (phshape.sim.take).
- Rope: collars of three markers (radius ``collar_radius_mm`` around the rope axis; their centroid
  is the rope's centre line) near the ends (``Rope:endA_t<i>``, ``Rope:endB_t<i>``,
  ``end_collar_offset_mm`` from the clips: their triangle normals give the rope's own end
  tangents, O(B)_Rope and O(C)_Rope of thesis Table 5.1) and at ``n_rope_levels`` equally spaced
  points in between (``Rope:r<j>_t<i>``).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace

import numpy as np
from scipy.integrate import solve_bvp
from scipy.spatial.transform import Rotation

from phshape.errors import ConfigError
from phshape.kinematics.actuation import SimulatorSettings
from phshape.kinematics.rod_statics import G0, Equilibrium, solve_equilibrium
from phshape.sim import scenes
from phshape.sim.take import (
    BASE_PLATE_MM,
    CHUNK,
    LEVELS,
    TIP_PLATE_MM,
    concat_equilibria,
    measure,
    tube_points,
)

logger = logging.getLogger(__name__)

ARMS = ("arm1", "arm2")
#: Mesh limit of the rope's collocation solver (a converged rope needs a few hundred nodes).
MAX_NODES = 5000


@dataclass(frozen=True)
class ChainSceneSettings:
    """Layout, rope and drive of the two-arm-rope scene (mm, g, degrees, bar)."""

    base_distance_mm: float = 400.0
    table_height_mm: float = 750.0
    rope_length_mm: float = 420.0
    rope_mass_g: float = 30.0
    rope_bending_stiffness_Nmm2: float = 400.0
    clip_angle_deg: float = 120.0
    n_rope_levels: int = 5
    collar_radius_mm: float = 12.0
    end_collar_offset_mm: float = 30.0
    pressure_range_bar: tuple = (0.0, 1.5)
    coupling_iterations: int = 4
    rope_sample_step_mm: float = 5.0
    arm_truth_step_mm: float = 4.0

    def validate(self) -> None:
        checks = [
            (self.base_distance_mm > 0, "base_distance_mm must be > 0"),
            (self.rope_length_mm > 0, "rope_length_mm must be > 0"),
            (self.rope_mass_g > 0, "rope_mass_g must be > 0"),
            (self.rope_bending_stiffness_Nmm2 > 0, "rope_bending_stiffness_Nmm2 must be > 0"),
            (0 < self.clip_angle_deg < 180, "clip_angle_deg must be in (0, 180)"),
            (self.n_rope_levels >= 1, "n_rope_levels must be >= 1"),
            (0 <= self.end_collar_offset_mm < 0.25 * self.rope_length_mm,
             "end_collar_offset_mm must be in [0, rope_length_mm / 4)"),
            (self.coupling_iterations >= 1, "coupling_iterations must be >= 1"),
        ]
        for ok, msg in checks:
            if not ok:
                raise ConfigError(f"chain scene: {msg}")

    @property
    def clip_local(self) -> np.ndarray:
        """Rope direction leaving the clip, in the tip body frame (x, y, z = tangent)."""
        a = math.radians(self.clip_angle_deg)
        return np.array([math.sin(a), 0.0, math.cos(a)])

    @property
    def rope_density_kg_per_mm(self) -> float:
        return self.rope_mass_g * 1e-3 / self.rope_length_mm


def arm_placements(scene: ChainSceneSettings) -> list[tuple[Rotation, np.ndarray]]:
    """Base frame -> world (rotation, translation mm) of the two arms.

    Arm 1 at ``x = -d/2``, arm 2 at ``x = +d/2``; base z = world +Y; base x toward the other arm.
    """
    h = scene.table_height_mm
    d = 0.5 * scene.base_distance_mm
    out = []
    for sign in (-1.0, 1.0):
        x = np.array([-sign, 0.0, 0.0])      # toward the other arm
        z = np.array([0.0, 1.0, 0.0])
        y = np.cross(z, x)
        out.append((Rotation.from_matrix(np.column_stack([x, y, z])),
                    np.array([sign * d, h, 0.0])))
    return out


# ---- rope: clamped-clamped low-stiffness Kirchhoff rod ----------------------------------------

@dataclass(frozen=True)
class RopeSolution:
    """Rope equilibria of a batch of frames (world frame, mm, N).

    Attributes
    ----------
    s : ndarray, shape (n_s,)
        Arc length of the samples, mm.
    positions, tangents : ndarray, shape (n_frames, n_s, 3)
    end_forces : ndarray, shape (n_frames, 2, 3)
        Force of the rope on the clip at ``s = 0`` (arm 1) and at ``s = L`` (arm 2), N.
    success : ndarray of bool, shape (n_frames,)
    """

    s: np.ndarray
    positions: np.ndarray
    tangents: np.ndarray
    end_forces: np.ndarray
    success: np.ndarray


def _perp_basis(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    a = np.array([1.0, 0.0, 0.0]) if abs(t[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(t, a)
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(t, e1)


def _rope_guess(a, ta, c, tc, g_hat, x):
    """Initial rope shape on nodes ``x`` in [0, 1] (units of L): a sagging Hermite blend."""
    chord = (c - a)
    # cubic Hermite with tangents scaled so the guess is about as long as the rope (length 1)
    k = 1.2
    h00, h10 = 2 * x**3 - 3 * x**2 + 1, x**3 - 2 * x**2 + x
    h01, h11 = -2 * x**3 + 3 * x**2, x**3 - x**2
    p = (np.outer(h00, a) + np.outer(h10, k * ta) + np.outer(h01, c) + np.outer(h11, k * tc))
    sag = np.sqrt(max(1.0 - float(np.dot(chord, chord)), 0.0)) * 0.6
    p = p + np.outer(sag * np.sin(np.pi * x) ** 2, g_hat)
    dp = np.gradient(p, x, axis=0)
    t = dp / np.linalg.norm(dp, axis=1, keepdims=True)
    # n(x): the pull of the part beyond x; n(0) = half the weight down plus a horizontal tension
    # toward the far clip, n' = -g_hat (units of the rope's weight)
    horiz = chord - np.dot(chord, g_hat) * g_hat
    horiz = horiz / max(float(np.linalg.norm(horiz)), 1e-12)
    n = np.outer(np.ones_like(x), 0.5 * g_hat + 0.5 * horiz) - np.outer(x, g_hat)
    m = np.zeros_like(p)
    return np.concatenate([p, t, m, n], axis=1).T


def solve_rope(ends_a, tangents_a, ends_c, tangents_c, scene: ChainSceneSettings,
               gravity_world_m_s2=(0.0, -G0, 0.0), guess=None, tol: float = 1e-6):
    """Clamped-clamped rope equilibria for a batch of frames (one BVP per frame, warm started).

    Parameters
    ----------
    ends_a, ends_c : array_like, shape (n_frames, 3)
        Clip points (world mm) at ``s = 0`` and ``s = L``.
    tangents_a, tangents_c : array_like, shape (n_frames, 3)
        Rope tangent (direction of increasing ``s``) at the two clips.
    scene : ChainSceneSettings
    gravity_world_m_s2 : array_like, shape (3,)
    guess : list of (tuple (x, y) or None), optional
        Per-frame non-dimensional solutions to start from (e.g. the previous coupling pass);
        where None, the previous frame's solution within the batch is used, else a cold start.

    Returns
    -------
    RopeSolution, and the per-frame non-dimensional (x, y) solutions (to warm start again).
    """
    ends_a, ends_c = np.atleast_2d(ends_a), np.atleast_2d(ends_c)
    tangents_a, tangents_c = np.atleast_2d(tangents_a), np.atleast_2d(tangents_c)
    n = ends_a.shape[0]
    L = scene.rope_length_mm
    g = np.asarray(gravity_world_m_s2, float)
    g_norm = float(np.linalg.norm(g))
    g_hat = g / g_norm
    weight = scene.rope_density_kg_per_mm * g_norm * L           # N
    beta = weight * L * L / scene.rope_bending_stiffness_Nmm2     # rho g L^3 / EI
    s = np.linspace(0.0, L, int(round(L / scene.rope_sample_step_mm)) + 1)
    x_out = s / L
    pos = np.full((n, s.size, 3), np.nan)
    tan = np.full((n, s.size, 3), np.nan)
    forces = np.full((n, 2, 3), np.nan)
    success = np.zeros(n, bool)

    def rhs_for(b):
        def rhs(x, y):
            t, m, nn = y[3:6], y[6:9], y[9:12]
            return np.concatenate([t, b * np.cross(m, t, axis=0), -np.cross(t, nn, axis=0),
                                   np.broadcast_to(-g_hat[:, None], t.shape)])
        return rhs

    def solve_frame(f, starts):
        a, c = ends_a[f] / L, ends_c[f] / L
        ta = tangents_a[f] / np.linalg.norm(tangents_a[f])
        tc = tangents_c[f] / np.linalg.norm(tangents_c[f])
        e1, e2 = _perp_basis(tc)

        def bc(ya, yb):
            return np.concatenate([ya[0:3] - a, ya[3:6] - ta, [np.dot(ya[6:9], ta)],
                                   yb[0:3] - c, [np.dot(yb[3:6], e1), np.dot(yb[3:6], e2)]])

        x0 = np.linspace(0.0, 1.0, 201)
        for start in [*starts, None]:
            if start is None:
                # cold start: continuation in the stiffness, a stiff rod first, then the rope
                xg, yg = x0, _rope_guess(a, ta, c, tc, g_hat, x0)
                betas = np.geomspace(max(beta / 1000.0, 1.0), beta, 8)
            else:
                (xg, yg), betas = start, [beta]
            r = None
            for b in betas:
                r = solve_bvp(rhs_for(b), bc, xg, yg, tol=tol, max_nodes=MAX_NODES)
                if r.status != 0:
                    break
                xg, yg = r.x, r.y
            if r is not None and r.status == 0 and np.dot(r.sol(1.0)[3:6], tc) > 0:
                return r
        return None

    finite = np.all(np.isfinite(ends_a) & np.isfinite(ends_c), axis=1)
    solutions: list = [None] * n
    # forward pass warm started from the previous frame; failed frames are retried backwards
    # from their successor (the solutions of a smooth trajectory are close)
    order = [(f, -1) for f in range(n)] + [(f, +1) for f in range(n - 2, -1, -1)]
    for f, side in order:
        if not finite[f] or success[f] or (side == +1 and solutions[f + 1] is None):
            continue
        starts = []
        if guess is not None and guess[f] is not None:
            starts.append(guess[f])
        nb = f + side
        if 0 <= nb < n and solutions[nb] is not None:
            starts.append(solutions[nb])
        sol = solve_frame(f, starts if side == -1 else starts[-1:])
        if sol is None:
            continue
        xs = np.linspace(0.0, 1.0, 301)   # bounded warm-start mesh (solve_bvp refines it)
        solutions[f] = (xs, sol.sol(xs))
        ys = sol.sol(x_out)
        pos[f] = ys[0:3].T * L
        tan[f] = ys[3:6].T
        forces[f, 0] = ys[9:12, 0] * weight           # n(0): the rope's pull on clip A
        forces[f, 1] = -ys[9:12, -1] * weight         # -n(L): the rope's pull on clip C
        success[f] = True
    if not np.all(success[finite]):
        logger.warning("rope equilibrium did not converge in %d of %d frames",
                       int(np.sum(~success[finite])), int(finite.sum()))
    return RopeSolution(s, pos, tan, forces, success), solutions


# ---- the scene -------------------------------------------------------------------------------

def swing_trajectory(n_frames: int, tube_angles, pressure_range, seed: int, arm: int,
                     cycles: float = 1.5) -> np.ndarray:
    """Skipping-rope drive of one arm: tube pressures ``(n_frames, 6)``, bar.

    Each section bends back and forth across the span (toward world -z and +z, like two hands
    turning a skipping rope): ``p_i = c + a(t) cos(psi_i - theta(t))`` with the signed amplitude
    ``a(t)`` oscillating ``cycles`` times over the take, ``theta`` = base-frame +y (the direction
    across the span) plus a smooth lean of up to 15 degrees toward the other arm, and ``c = max pressure / 2``. The
    two sections get their own phase (seeded), so the shapes go
    through C- and S-shapes; the two arms share the swing (phase and amplitude, up to a small
    phase jitter) and each has its own lean. ``|a| <= c`` keeps the pressures in range.
    """
    shared = np.random.default_rng([seed, 31])      # the two hands turn the rope together
    own = np.random.default_rng([seed, 31, arm])
    lo, hi = pressure_range
    t = np.linspace(0.0, 1.0, n_frames)
    psi = np.asarray(tube_angles, dtype=float)
    c = lo + 0.5 * (hi - lo)
    out = []
    phase0 = shared.uniform(-0.3, 0.3)
    for k in range(2):
        phase = phase0 + (0.0 if k == 0 else shared.uniform(-1.2, 1.2)) + own.uniform(-0.05, 0.05)
        amp = (0.55 + 0.4 * scenes._smooth01(t, shared)) * (0.5 * (hi - lo))
        a = amp * np.sin(2 * np.pi * cycles * t + phase)
        # the section bends away from theta: theta = -y (base) bends toward +y; the wobble
        # always leans the bend toward the other arm (base +x), so the tips never pull apart
        wobble = np.deg2rad(15.0) * scenes._smooth01(t, own)
        if arm == 0:
            theta = -0.5 * np.pi - np.sign(a) * wobble
        else:   # arm 2's base y points the other way in the world (a mirror image)
            theta = 0.5 * np.pi + np.sign(a) * wobble
        out.append(c + a[:, None] * np.cos(psi[None, :] - theta[:, None]))
    return np.clip(np.concatenate(out, axis=1), lo, hi)


@dataclass(frozen=True)
class SimulatedChain:
    """A simulated two-arm-rope take (arrays batch first; world frame, mm).

    Attributes
    ----------
    settings : SimulatorSettings
        The arms' settings (both arms are the same robot).
    scene : ChainSceneSettings
    frame : ndarray, shape (n_frames,)
    pressures : ndarray, shape (n_frames, 2, 6)
    arms : list of Equilibrium
        Arm shapes in their base frames.
    placements : list of (Rotation, ndarray (3,))
        Base frame -> world of each arm.
    rope : RopeSolution
    markers_true, markers_measured : dict name -> ndarray, shape (n_frames, 3)
    rigid_bodies : dict name -> dict (quat, position, error, markers, quality, tracked)
    rope_level_s : ndarray, shape (n_rope_levels + 2,)
        Arc length of the rope collars (ends included), mm.
    """

    settings: SimulatorSettings
    scene: ChainSceneSettings
    seed: int
    noise_mm: float
    occlusion: float
    frame: np.ndarray
    pressures: np.ndarray
    arms: list
    placements: list
    rope: RopeSolution
    markers_true: dict
    markers_measured: dict
    rigid_bodies: dict
    rope_level_s: np.ndarray
    level_s: np.ndarray
    coupling_change_mm: list = field(default_factory=list)

    @property
    def n_frames(self) -> int:
        return int(self.frame.size)

    def arm_world(self, k: int, points_base: np.ndarray) -> np.ndarray:
        rot, t = self.placements[k]
        return rot.apply(points_base.reshape(-1, 3)).reshape(points_base.shape) + t

    @property
    def success(self) -> np.ndarray:
        return self.arms[0].success & self.arms[1].success & self.rope.success


def _solve_arm(settings, stretch, bstar, stiff, tip_force_base, gravity_base, m0=None):
    parts = []
    n = stretch.shape[0]
    for i0 in range(0, n, CHUNK):
        sl = slice(i0, min(n, i0 + CHUNK))
        parts.append(solve_equilibrium(
            settings.rod, stretch[sl], bstar[sl], stiffening=stiff[sl],
            tip_force=tip_force_base[sl], gravity=gravity_base,
            m0_guess=None if m0 is None else m0[sl], step_mm=settings.sample_step_mm))
    return concat_equilibria(parts)


def simulate_chain(settings: SimulatorSettings, n_frames: int = 100, *,
                   scene: ChainSceneSettings | None = None, seed: int = 0,
                   noise_mm: float = 0.3, occlusion: float = 0.0,
                   progress: Callable[[int, int], None] | None = None) -> SimulatedChain:
    """Simulate the closed-loop chain along a trajectory (see the module docstring)."""
    scene = scene or ChainSceneSettings()
    scene.validate()
    settings = replace(settings, pressure_range_bar=tuple(scene.pressure_range_bar))
    n = int(n_frames)
    placements = arm_placements(scene)
    g_world = np.array([0.0, -G0, 0.0])
    inputs = [swing_trajectory(n, settings.tube_angles, settings.pressure_range_bar, seed, k)
              for k in range(2)]
    rod_in = [settings.rod_inputs(p) for p in inputs]
    g_base = [rot.inv().apply(g_world) for rot, _ in placements]
    rope_weight = scene.rope_density_kg_per_mm * G0 * scene.rope_length_mm
    forces_world = [np.broadcast_to(0.5 * rope_weight * g_world / G0, (n, 3)).copy()
                    for _ in range(2)]
    clip = scene.clip_local
    arms: list[Equilibrium] = []
    rope = None
    guess = None
    changes = []
    last_tips = None
    total = scene.coupling_iterations * 3
    step = 0
    for _ in range(scene.coupling_iterations):
        arms = []
        for k in range(2):
            rot, _ = placements[k]
            fb = rot.inv().apply(forces_world[k])
            stretch, bstar, stiff = rod_in[k]
            arms.append(_solve_arm(settings, stretch, bstar, stiff, fb, g_base[k]))
            step += 1
            if progress:
                progress(step, total)
        tips, tans = [], []
        for k in range(2):
            rot, t = placements[k]
            eq = arms[k]
            tips.append(rot.apply(eq.positions[:, -1]) + t)
            r_tip = rot.as_matrix()[None] @ eq.rotations[:, -1]
            tans.append(np.einsum("nij,j->ni", r_tip, clip))
        span = np.linalg.norm(tips[1] - tips[0], axis=1)
        if np.any(span >= 0.97 * scene.rope_length_mm):
            raise ConfigError(f"chain scene: the arm tips come {span.max():.0f} mm apart, too far "
                              f"for a {scene.rope_length_mm:.0f} mm rope (use a longer rope or a "
                              "smaller base distance)")
        # rope from clip 1 (tangent = clip 1 direction) to clip 2 (arriving against clip 2's)
        rope, guess = solve_rope(tips[0], tans[0], tips[1], -tans[1], scene, g_world,
                                 guess=guess)
        step += 1
        if progress:
            progress(step, total)
        new = [np.where(rope.success[:, None], rope.end_forces[:, 0], forces_world[0]),
               np.where(rope.success[:, None], rope.end_forces[:, 1], forces_world[1])]
        if last_tips is not None:
            changes.append(float(max(np.nanmax(np.linalg.norm(tips[k] - last_tips[k], axis=1))
                                     for k in range(2))))
        last_tips = tips
        forces_world = new
    if changes:
        logger.info("coupling: largest tip change in the last pass %.4f mm", changes[-1])

    # ---- markers -----------------------------------------------------------------------------
    rng = np.random.default_rng([seed, 7919, 2])
    true_pts: dict[str, np.ndarray] = {}
    l1, l2 = settings.section_lengths_mm
    level_s = np.array([0.0, 0.5 * l1, l1, l1 + 0.5 * l2, l1 + l2])
    bodies_true = {}
    for k in range(2):
        eq = arms[k]
        rot, t = placements[k]
        idx = np.array([int(np.argmin(np.abs(eq.s - v))) for v in level_s])
        tubes = tube_points(settings, eq, idx)
        r_wb = rot.as_matrix()
        for j, level in enumerate(LEVELS):
            for i in range(tubes.shape[2]):
                true_pts[f"CBHA{k + 1}:{level}_t{i + 1}"] = tubes[:, j, i] @ r_wb.T + t
        bodies_true[f"Base{k + 1}"] = (np.broadcast_to(r_wb, (n, 3, 3)), np.broadcast_to(t, (n, 3)),
                                       BASE_PLATE_MM)
        bodies_true[f"Tip{k + 1}"] = (r_wb[None] @ eq.rotations[:, -1],
                                      eq.positions[:, -1] @ r_wb.T + t, TIP_PLATE_MM)
    for name, (rot, pos, plate) in bodies_true.items():
        pts = np.einsum("fij,kj->fki", rot, plate) + pos[:, None]
        for kk in range(plate.shape[0]):
            true_pts[f"{name}:Marker{kk + 1}"] = pts[:, kk]
    # rope collars
    L = scene.rope_length_mm
    off = scene.end_collar_offset_mm
    rope_level_s = np.linspace(off, L - off, scene.n_rope_levels + 2)
    ridx = np.array([int(np.argmin(np.abs(rope.s - v))) for v in rope_level_s])
    rope_level_s = rope.s[ridx]
    up = np.array([0.0, 1.0, 0.0])
    names = ["endA"] + [f"r{j + 1}" for j in range(scene.n_rope_levels)] + ["endB"]
    ang = np.deg2rad([90.0, 210.0, 330.0])
    for j, nm in enumerate(names):
        p = rope.positions[:, ridx[j]]
        t = rope.tangents[:, ridx[j]]
        e1 = np.cross(up, t)
        e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
        e2 = np.cross(t, e1)
        for i, a in enumerate(ang):
            true_pts[f"Rope:{nm}_t{i + 1}"] = p + scene.collar_radius_mm * (
                np.cos(a) * e1 + np.sin(a) * e2)

    measured, rigid = measure(rng, true_pts, bodies_true, n, noise_mm, occlusion)
    return SimulatedChain(
        settings=settings, scene=scene, seed=seed, noise_mm=float(noise_mm),
        occlusion=float(occlusion), frame=np.arange(n), pressures=np.stack(inputs, axis=1),
        arms=arms, placements=placements, rope=rope, markers_true=true_pts,
        markers_measured=measured, rigid_bodies=rigid, rope_level_s=rope_level_s,
        level_s=level_s, coupling_change_mm=changes)


# ---- configs and metadata (text and dicts; the files are written by phshape.pipeline) ---------------------------------------------------------------------------------

def rope_level_names(scene: ChainSceneSettings) -> list[str]:
    return ["endA"] + [f"r{j + 1}" for j in range(scene.n_rope_levels)] + ["endB"]


def chain_config_text(take: SimulatedChain) -> str:
    """The chain config (docs/chain.md) that reads this take: arm1 -(C0)- rope -(C0)- arm2."""
    n_t = len(take.settings.tube_angles_deg)
    l_arm = float(sum(take.settings.section_lengths_mm))

    def tubes(prefix, level):
        return "[" + ", ".join(f'"{prefix}:{level}_t{i + 1}"' for i in range(n_t)) + "]"

    def ring(level):
        return "[" + ", ".join(f'"Rope:{level}_t{i + 1}"' for i in range(3)) + "]"

    out = [f"""# Chain config for a take simulated by `phshape simulate --scene chain` (seed {take.seed},
# marker noise {take.noise_mm:g} mm, occlusion {take.occlusion:g}): the closed loop of thesis 5.4,
# two CBHA arms (fixed bases) holding a rope. Format: docs/chain.md. Lengths in mm.
# The rope leaves each tip clip at {take.scene.clip_angle_deg:g} deg from the arm's tip tangent, so both
# joints are C0 (thesis 5.3.2): the shared point is the arm's tip, and the rope's own end tangent
# comes from the three-marker collar near each rope end ({take.scene.end_collar_offset_mm:g} mm from the clip; its
# triangle normal).

[capture]
length_units = "auto"
up_axis = "y"
rotation_type = "auto"

[chain]
name = "two CBHA arms and a rope"
"""]
    for k in (1, 2):
        if k == 2:
            out.append(f"""[[links]]
name = "rope"
length_mm = {take.scene.rope_length_mm:.1f}
tangent_scale = "length"       # a hanging rope is longer than its chord
base = {{ markers = {ring("endA")} }}
tip = {{ markers = {ring("endB")} }}
""")
            for nm in rope_level_names(take.scene)[1:-1]:
                out.append(f'[[links.levels]]\nname = "{nm}"\nmarkers = {ring(nm)}\n')
            out.append('[[joints]]\nlinks = ["rope", "arm2"]\ncontinuity = "C0"\n'
                       'point = "next"             # the arm\'s tip is the joint point\n')
        # arm 2 runs from its tip (the joint) to its base: reversed direction along the chain
        base_src, tip_src = (f'{{ rigid_body = "Base{k}" }}', f'{{ rigid_body = "Tip{k}" }}')
        if k == 1:
            out.append(f"""[[links]]
name = "arm1"
length_mm = {l_arm:.1f}
base = {base_src}
tip = {tip_src}
""")
            levels = LEVELS[1:-1]
        else:
            out.append(f"""[[links]]
name = "arm2"                  # walked from its tip (joint C) down to its fixed base (D)
length_mm = {l_arm:.1f}
base = {{ rigid_body = "Tip2", tangent_axis = "-z" }}
tip = {{ rigid_body = "Base2", tangent_axis = "-z" }}
""")
            levels = LEVELS[1:-1][::-1]
        for lv in levels:
            out.append(f'[[links.levels]]\nname = "{lv}"\nmarkers = {tubes(f"CBHA{k}", lv)}\n')
        if k == 1:
            out.append('[[joints]]\nlinks = ["arm1", "rope"]\ncontinuity = "C0"\n'
                       'point = "previous"         # the arm\'s tip is the joint point\n')
    return "\n".join(out)


def chain_metadata(take: SimulatedChain) -> dict:
    """JSON-ready settings and layout of the scene (stored with the truth tables)."""
    return {
        "scene": "chain", "seed": take.seed, "noise_mm": take.noise_mm,
        "occlusion": take.occlusion, "simulator": take.settings.toml_table,
        "chain_scene": {k: (list(v) if isinstance(v, tuple) else v)
                        for k, v in asdict(take.scene).items()},
        "arm_base_to_world": [{"rotation_xyzw": rot.as_quat().tolist(),
                               "translation_mm": t.tolist()} for rot, t in take.placements],
        "arm_level_s_mm": take.level_s.tolist(), "arm_levels": list(LEVELS),
        "rope_level_s_mm": take.rope_level_s.tolist(),
        "rope_levels": rope_level_names(take.scene),
        "coupling_tip_change_mm": take.coupling_change_mm,
        "units": "mm, N, bar; Motive world frame (Y up)",
    }


__all__ = ["ARMS", "ChainSceneSettings", "RopeSolution", "SimulatedChain", "arm_placements",
           "chain_config_text", "chain_metadata", "rope_level_names", "simulate_chain",
           "solve_rope"]
