"""Actuation models: tube pressures (CBHA) or tendon tensions -> the rod solver's inputs.

Inputs are **pressures in bar**, ``(n_frames, 6)``: tubes 1..3 of section 1, then tubes 1..3 of
section 2, with tube ``i`` at angle ``psi_i`` (``[robot] tube_angles_deg``, by default 90, 210,
330 deg) around the backbone in the material frame (section 2 tubes at the same angles: the tubes
are glued to the body, docs/kinematics_math.md section 2.4).

A pressurised tube lengthens. Tube ``i`` of section ``k`` has the free (unloaded) strain
``e_i = strain_per_bar * p_i``. The natural shape of the section is the one in which every tube
has its free length: with the tube curve ``p + r(s)(cos psi d1 + sin psi d2)`` its stretch per
unit rest length is ``lam + r(s)(u1 sin psi - u2 cos psi)`` (docs/kinematics_math.md eq. 1 in differential
form), so for ``N >= 3`` equally spaced tubes::

    lam_k      = 1 + mean_i(e_i)                                  (section extension)
    u*_xy(s)   = b_k / r(s),  b_k = (2/N) sum_i e_i (sin psi_i, -cos psi_i)

i.e. the section bends *away* from its most pressurised tube, and because the tube radius
``r(s)`` tapers from base to tip the intrinsic curvature grows along each section (the shapes are
variable-curvature even without load). Pressure also stiffens the bellows:
``EI_k = EI(s) * (1 + stiffening_per_bar * mean_i(p_i))``.

N sections, M actuators per section
-----------------------------------
The same tube map holds per section for any number of sections and tubes (``[robot]
section_lengths_mm``, per-section ``tube_radius_mm`` / ``tube_angles_deg``, docs/config.md): the
inputs are ``(n_frames, sum_k M_k)``, section 1's tubes first; section ``k``'s tubes act on
section ``k`` only (bellows), with that section's angles and radii.

Tendons (``[robot] actuator = "tendon"``)
------------------------------------------
Inputs are **tendon tensions in newtons**, ``(n_frames, sum_k M_k)`` in the same order (tendon
``a`` of section ``k`` at angle ``psi_ka`` and radius ``r(s)``; it runs through sections
``1..k`` and ends at the end of section ``k``). The model is **tension -> moment**: a tendon
under tension ``T`` routed through frictionless spacer disks loads the backbone exactly like a
force ``-T t`` applied where it crosses a cross-section (the tendon beyond the cut is in
equilibrium), so across every cross-section it crosses it adds the moment
``(r a) x (-T t)`` to the backbone's internal moment, with ``a = cos psi d1 + sin psi d2``.
Taking the tendon tangent ``t`` as the backbone tangent ``d3`` (the tendon's tilt against the
backbone, of relative order ``r |u|`` ~ 0.05 here, is neglected), this is the body-frame moment
``r(s) T (-sin psi, cos psi, 0)``: on section ``j``::

    m_act,xy(s) = r(s) a_j,   a_j = sum_{k >= j} sum_a T_ka (-sin psi_ka, cos psi_ka)

which :func:`phshape.kinematics.rod_statics.solve_equilibrium` adds in the constitutive law
(``actuator_moment``). The section bends *toward* its pulled tendons; without external load
and with constant ``EI`` and ``r`` a section is an exact arc of curvature ``|m_act| / EI``
(the classic constant-curvature tendon result, Webster & Jones 2010; Rucker & Webster 2011 is
the general routing model this simplifies). Why this and not a negative free strain of the
tendon's fibre (the tube map with ``e < 0``): a tendon is not a fibre glued to one section: it
acts on every section it passes through, pulls but cannot push, and its effect depends on the
backbone's stiffness (a free strain would make the shape independent of ``EI`` and of the load
history); the tension -> moment map gets all three right and keeps the rod's shooting problem
unchanged. The backbone is inextensible (stretch 1) and the tensions do not stiffen it. The
take's metadata (``truth_frames.parquet``) records the inputs as ``T{k}_{a}`` in N.

Parameters and defaults live in :class:`SimulatorSettings`; the ``[simulator]`` TOML table
(see configs/cbha_sim.toml, configs/tdcr3x4.toml) overrides them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from phshape.errors import ConfigError
from phshape.kinematics.rod_statics import G0, RodParams
from phshape.take.config import ParseContext, parse_robot, read_toml

#: Keys of the ``[simulator]`` table (name -> meaning); documented in configs/cbha_sim.toml.
SIMULATOR_KEYS = {
    "pressure_range_bar": "input range of every tube pressure, bar",
    "strain_per_bar": "free tube strain per bar (0.2: +30 % at 1.5 bar)",
    "stiffening_per_bar": "EI multiplier per bar of mean section pressure",
    "bending_stiffness_Nmm2": "EI at the base and at the tip, N mm^2 (linear in s)",
    "torsion_ratio": "GJ / EI",
    "linear_density_g_per_mm": "mass per rest length at the base and the tip, g/mm",
    "gravity_world_m_s2": "gravity in the Motive world frame (Y up), m/s^2",
    "base_position_m": "base backbone point in the Motive world, m",
    "base_euler_xyz_deg": "base frame -> world rotation, scipy extrinsic 'xyz' Euler angles, deg",
    "sample_step_mm": "spacing of the dense truth backbone (rest arc length), mm",
    "frame_rate_hz": "capture and export frame rate of the take",
    "potentiometer_noise_mm": "standard deviation of the wire-potentiometer noise, mm",
}
#: ``[simulator]`` keys of a tendon-driven arm (``actuator = "tendon"``), beside the shared ones.
TENDON_KEYS = {
    "tension_range_N": "input range of every tendon tension, N",
}
#: Keys of :data:`SIMULATOR_KEYS` that only the tube (pressure) model reads.
TUBE_ONLY_KEYS = ("pressure_range_bar", "strain_per_bar", "stiffening_per_bar")
ACTUATORS = ("tube", "tendon")


@dataclass(frozen=True)
class SimulatorSettings:
    """Robot geometry (from ``[robot]``) plus mechanics and scene settings (``[simulator]``)."""

    section_lengths_mm: tuple = (140.0, 120.0)
    tube_radius_mm: tuple = (28.0, 18.0)
    tube_angles_deg: tuple = (90.0, 210.0, 330.0)
    pressure_range_bar: tuple = (0.0, 1.5)
    strain_per_bar: float = 0.2
    stiffening_per_bar: float = 0.3
    bending_stiffness_Nmm2: tuple = (6.0e5, 2.0e5)
    torsion_ratio: float = 5.0
    linear_density_g_per_mm: tuple = (1.0, 0.5)
    gravity_world_m_s2: tuple = (0.0, -G0, 0.0)
    base_position_m: tuple = (0.42, 0.78, -0.15)
    base_euler_xyz_deg: tuple = (-82.0, 35.0, 0.0)
    sample_step_mm: float = 2.0
    frame_rate_hz: float = 120.0
    potentiometer_noise_mm: float = 0.2
    tension_range_N: tuple = (0.0, 4.0)
    #: ``"tube"`` (pressures, bar) or ``"tendon"`` (tensions, N).
    actuator: str = "tube"
    #: One (base, tip) radius per section, or None: ``tube_radius_mm`` linear over the arm.
    section_radii_mm: tuple | None = None
    #: One angle tuple per section, or None: ``tube_angles_deg`` in every section.
    section_angles_deg: tuple | None = None
    robot_table: dict = field(default_factory=dict, compare=False, repr=False)
    base_table: dict = field(default_factory=dict, compare=False, repr=False)
    tip_table: dict = field(default_factory=dict, compare=False, repr=False)

    # ---- construction ------------------------------------------------------------------
    @classmethod
    def from_toml(cls, config_path, sim_path=None) -> SimulatorSettings:
        """Settings of a config file's ``[robot]`` (and ``[simulator]``), then ``sim_path``'s.

        The files are parsed by the config reader (:func:`phshape.take.config.read_toml`); the
        tables go to :meth:`from_tables`, which is what code holding parsed tables should call.
        """
        cfg = read_toml(Path(config_path))
        sim = None if sim_path is None else read_toml(Path(sim_path)).get("simulator", {})
        return cls.from_tables(cfg, sim, where=str(config_path))

    @classmethod
    def from_tables(cls, cfg: dict, simulator: dict | None = None, *,
                    where: str = "config") -> SimulatorSettings:
        """Build from a parsed config (``[robot]``, optional ``[simulator]``, ``[base]``, ``[tip]``).

        ``simulator`` (a ``[simulator]`` table, e.g. of a separate simulator file) overrides the
        config's own ``[simulator]`` keys; ``where`` names the source in error messages.
        """
        config_path = where
        robot = cfg.get("robot")
        if not isinstance(robot, dict):
            raise ConfigError(f"{config_path}: missing [robot] table")
        kw = cls.robot_kw(robot, where)
        sim = dict(cfg.get("simulator", {}))
        sim.update(simulator or {})
        valid = {f.name for f in fields(cls)} & (set(SIMULATOR_KEYS) | set(TENDON_KEYS))
        for key, value in sim.items():
            if key not in valid:
                raise ConfigError(f"[simulator] {key}: unknown key; valid keys are "
                                  f"{', '.join(sorted(valid))}")
            default = getattr(cls, key)
            if isinstance(default, tuple):
                value = _floats(value, f"[simulator] {key}")
                if len(value) != len(default):
                    raise ConfigError(f"[simulator] {key} must have {len(default)} values, "
                                      f"got {len(value)}")
            else:
                value = float(_floats([value], f"[simulator] {key}")[0])
            kw[key] = value
        out = cls(**kw, robot_table=dict(robot), base_table=dict(cfg.get("base", {})),
                  tip_table=dict(cfg.get("tip", {})))
        out.validate()
        return out

    @classmethod
    def robot_kw(cls, robot: dict, where: str = "config") -> dict:
        """Settings fields of a ``[robot]`` table (parsed by :func:`phshape.take.config.parse_robot`).

        Keys the table leaves out take the CBHA defaults. The per-section forms are kept only
        when the table uses them (``section_radii_mm``) or its sections differ
        (``section_angles_deg``): a CBHA table gives exactly the fields it always gave.
        """
        table = dict(robot)
        table.setdefault("section_lengths_mm", list(cls.section_lengths_mm))
        table.setdefault("sections", len(table["section_lengths_mm"])
                         if isinstance(table["section_lengths_mm"], list) else 0)
        if "actuator_radius_mm" not in table:
            table.setdefault("tube_radius_mm", list(cls.tube_radius_mm))
        r = parse_robot(ParseContext(Path(where)), table)
        raw_radius = table.get("tube_radius_mm", table.get("actuator_radius_mm"))
        per_section = isinstance(raw_radius, list) and raw_radius and isinstance(raw_radius[0],
                                                                                 list)
        uniform = all(a == r.section_angles_deg[0] for a in r.section_angles_deg)
        return {"section_lengths_mm": r.section_lengths_mm, "tube_radius_mm": r.tube_radius_mm,
                "tube_angles_deg": r.tube_angles_deg, "actuator": r.actuator,
                "section_radii_mm": r.section_radii_mm if per_section else None,
                "section_angles_deg": None if uniform else r.section_angles_deg}

    def with_layout(self, sections: int | None = None,
                    actuators: int | None = None) -> SimulatorSettings:
        """These settings for another layout (``phshape simulate --sections N --actuators M``).

        Unchanged when both match (or are None). Otherwise: with another number of sections,
        the arm's nominal length is split into ``sections`` equal sections and the radius is
        ``tube_radius_mm`` (base, tip) linear over the arm; with another number of actuators
        (or sections), every section gets ``M`` actuators 360/M deg apart starting at section
        1's first angle, tendons of section k (1-based) rotated by (k - 1) * 360 / (M N) deg so
        that no two sections share a tendon path (tubes keep the same angles in every section,
        as the CBHA's). Mechanics ([simulator]) are unchanged.
        """
        n = self.n_sections if sections is None else int(sections)
        m = actuators
        if n < 1:
            raise ConfigError(f"--sections must be >= 1, got {n}")
        if m is not None and int(m) < 3:
            raise ConfigError(f"--actuators must be >= 3, got {m}")
        same_m = m is None or all(c == int(m) for c in self.n_actuators)
        if n == self.n_sections and same_m:
            return self
        kw: dict = {}
        if n != self.n_sections:
            total = float(sum(self.section_lengths_mm))
            kw.update(section_lengths_mm=(total / n,) * n, section_radii_mm=None)
        m = int(m) if m is not None else self.n_actuators[0]
        psi0 = float(self.tube_angles_deg[0])
        turn = 360.0 / (m * n) if self.actuator == "tendon" else 0.0
        angles = tuple(tuple(float(np.mod(psi0 + a * 360.0 / m + k * turn, 360.0))
                             for a in range(m)) for k in range(n))
        uniform = all(a == angles[0] for a in angles)
        kw.update(tube_angles_deg=angles[0], section_angles_deg=None if uniform else angles)
        out = replace(self, **kw)
        out.validate()
        return out

    def validate(self) -> None:
        lo, hi = self.pressure_range_bar
        tlo, thi = self.tension_range_N
        ns = len(self.section_lengths_mm)
        checks = [
            (self.actuator in ACTUATORS, f"actuator must be one of {', '.join(ACTUATORS)}"),
            (self.section_radii_mm is None or len(self.section_radii_mm) == ns,
             "section_radii_mm needs one (base, tip) per section"),
            (self.section_angles_deg is None or (len(self.section_angles_deg) == ns and all(
                len(a) >= 3 for a in self.section_angles_deg)),
             "section_angles_deg needs one list of >= 3 angles per section"),
            (0 <= tlo < thi, "tension_range_N must be [low, high] with 0 <= low < high"),
            (all(v > 0 for v in self.section_lengths_mm), "section_lengths_mm must be > 0"),
            (all(v > 0 for v in self.tube_radius_mm), "tube_radius_mm must be > 0"),
            (len(self.tube_angles_deg) >= 3, "tube_angles_deg needs at least 3 tubes"),
            (0 <= lo < hi, "pressure_range_bar must be [low, high] with 0 <= low < high"),
            (all(v > 0 for v in self.bending_stiffness_Nmm2), "bending_stiffness_Nmm2 must be > 0"),
            (self.torsion_ratio > 0, "torsion_ratio must be > 0"),
            (all(v >= 0 for v in self.linear_density_g_per_mm), "linear_density must be >= 0"),
            (self.sample_step_mm > 0, "sample_step_mm must be > 0"),
            (self.frame_rate_hz > 0, "frame_rate_hz must be > 0"),
            (self.potentiometer_noise_mm >= 0, "potentiometer_noise_mm must be >= 0"),
            (self.strain_per_bar * hi < 1.0, "strain_per_bar * max pressure must be < 1"),
        ]
        for ok, msg in checks:
            if not ok:
                raise ConfigError(f"simulator settings: {msg}")

    def with_(self, **kw) -> SimulatorSettings:
        return replace(self, **kw)

    # ---- derived -----------------------------------------------------------------------
    @property
    def tube_angles(self) -> np.ndarray:
        return np.deg2rad(np.asarray(self.tube_angles_deg, dtype=float))

    @property
    def n_sections(self) -> int:
        return len(self.section_lengths_mm)

    @property
    def section_angles(self) -> tuple[np.ndarray, ...]:
        """Actuator angles of every section, rad."""
        if self.section_angles_deg is None:
            return (self.tube_angles,) * self.n_sections
        return tuple(np.deg2rad(np.asarray(a, dtype=float)) for a in self.section_angles_deg)

    @property
    def n_actuators(self) -> tuple[int, ...]:
        return tuple(a.size for a in self.section_angles)

    @property
    def uniform_angles(self) -> bool:
        """Every section has the same actuator angles (the tube paths are shared)."""
        return self.section_angles_deg is None

    @property
    def is_cbha_layout(self) -> bool:
        """2 sections of 3 actuators at the same angles (tables L1..L3, l1..l3; nsec_spec.md)."""
        return self.n_sections == 2 and self.uniform_angles and len(self.tube_angles_deg) == 3

    @property
    def is_cbha(self) -> bool:
        """The CBHA simulator as it always was: CBHA layout, tubes, whole-arm radius."""
        return self.is_cbha_layout and self.actuator == "tube" and self.section_radii_mm is None

    @property
    def input_range(self) -> tuple:
        """Range of every input: ``pressure_range_bar`` (tubes) or ``tension_range_N``."""
        return self.tension_range_N if self.actuator == "tendon" else self.pressure_range_bar

    @property
    def path_angles(self) -> np.ndarray:
        """Angles of the integrated actuator paths (rad): one set if uniform, else every actuator."""
        if self.uniform_angles:
            return self.tube_angles
        return np.concatenate(self.section_angles)

    @property
    def rod(self) -> RodParams:
        return RodParams(
            rest_lengths=tuple(self.section_lengths_mm),
            radius=tuple(self.tube_radius_mm),
            tube_angles=tuple(self.path_angles.tolist()),
            bending_stiffness=tuple(self.bending_stiffness_Nmm2),
            torsion_ratio=float(self.torsion_ratio),
            linear_density=tuple(v * 1e-3 for v in self.linear_density_g_per_mm),
            section_radii=None if self.section_radii_mm is None else tuple(
                tuple(r) for r in self.section_radii_mm),
        )

    def actuator_lengths(self, tube_lengths) -> np.ndarray:
        """Every actuator's path length, base -> end of its section: (n, sum M), L1_1 .. LN_M.

        ``tube_lengths`` is :attr:`Equilibrium.tube_lengths` (n, n_sections, n_paths) of
        :attr:`rod`.
        """
        tl = np.asarray(tube_lengths, dtype=float)
        if self.uniform_angles:
            return tl.reshape(tl.shape[0], -1)
        out, i = [], 0
        for k, m in enumerate(self.n_actuators):
            out.append(tl[:, k, i:i + m])
            i += m
        return np.concatenate(out, axis=1)

    @property
    def base_rotation(self) -> Rotation:
        """Base frame -> Motive world rotation."""
        return Rotation.from_euler("xyz", self.base_euler_xyz_deg, degrees=True)

    @property
    def base_position_mm(self) -> np.ndarray:
        return np.asarray(self.base_position_m, dtype=float) * 1000.0

    @property
    def gravity_base(self) -> np.ndarray:
        """Gravity expressed in the base frame, m/s^2."""
        return self.base_rotation.inv().apply(np.asarray(self.gravity_world_m_s2, dtype=float))

    def rod_inputs(self, pressures):
        """Map pressures to the rod's per-section inputs.

        Parameters
        ----------
        pressures : array_like, shape (n_frames, 3 * 2)
            Tube pressures, bar (section 1 tubes 1..3, then section 2 tubes 1..3).

        Returns
        -------
        stretch : ndarray, shape (n_frames, 2)
        bstar : ndarray, shape (n_frames, 2, 2)
            Intrinsic-curvature coefficients (``u*_xy = bstar / r(s)``), see the module docstring.
        stiffening : ndarray, shape (n_frames, 2)
        """
        ns, counts = self.n_sections, self.n_actuators
        p = np.asarray(pressures, dtype=float)
        if p.ndim == 1:
            p = p[None]
        if p.ndim != 2 or p.shape[1] != sum(counts):
            raise ValueError(f"`pressures` must have shape (n_frames, {sum(counts)}), got {p.shape}.")
        if self.actuator == "tendon":
            n = p.shape[0]
            return np.ones((n, ns)), np.zeros((n, ns, 2)), np.ones((n, ns))
        if self.uniform_angles:
            n_t = counts[0]
            p = p.reshape(-1, ns, n_t)
            e = self.strain_per_bar * p
            psi = self.tube_angles
            stretch = 1.0 + e.mean(axis=2)
            bstar = (2.0 / n_t) * np.stack([e @ np.sin(psi), -(e @ np.cos(psi))], axis=-1)
            stiffening = 1.0 + self.stiffening_per_bar * p.mean(axis=2)
            return stretch, bstar, stiffening
        parts = np.split(p, np.cumsum(counts)[:-1], axis=1)
        stretch, bstar, stiffening = [], [], []
        for pk, psi in zip(parts, self.section_angles, strict=True):
            e = self.strain_per_bar * pk
            stretch.append(1.0 + e.mean(axis=1))
            bstar.append((2.0 / psi.size) * np.stack([e @ np.sin(psi), -(e @ np.cos(psi))], -1))
            stiffening.append(1.0 + self.stiffening_per_bar * pk.mean(axis=1))
        return np.stack(stretch, 1), np.stack(bstar, 1), np.stack(stiffening, 1)

    def actuator_moment(self, inputs) -> np.ndarray | None:
        """Tendon moment per mm of radius on each section, N (n, n_sections, 2); None for tubes.

        ``a_j = sum_{k >= j} sum_a T_ka (-sin psi_ka, cos psi_ka)`` (module docstring).
        """
        if self.actuator != "tendon":
            return None
        t = np.atleast_2d(np.asarray(inputs, dtype=float))
        counts = self.n_actuators
        if t.shape[1] != sum(counts):
            raise ValueError(f"`inputs` must have shape (n_frames, {sum(counts)}), got {t.shape}.")
        own = np.stack([np.stack([-(tk @ np.sin(psi)), tk @ np.cos(psi)], axis=-1)
                        for tk, psi in zip(np.split(t, np.cumsum(counts)[:-1], axis=1),
                                           self.section_angles, strict=True)], axis=1)
        return np.cumsum(own[:, ::-1], axis=1)[:, ::-1]

    @property
    def toml_table(self) -> dict:
        """The ``[simulator]`` values the actuator model reads, as a plain dict (provenance)."""
        keys = list(SIMULATOR_KEYS)
        if self.actuator == "tendon":
            keys = [k for k in keys if k not in TUBE_ONLY_KEYS] + list(TENDON_KEYS)
        return {k: (list(v) if isinstance(v, tuple) else v)
                for k, v in ((k, getattr(self, k)) for k in keys)}


def _floats(value, what: str) -> tuple:
    if not isinstance(value, list | tuple):
        raise ConfigError(f"{what} must be a list of numbers, got {value!r}")
    out = []
    for v in value:
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise ConfigError(f"{what} must contain finite numbers, got {v!r}")
        out.append(float(v))
    return tuple(out)
