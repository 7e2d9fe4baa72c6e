"""CBHA actuation model: six tube pressures -> section extensions and intrinsic curvatures.

Inputs are **pressures in bar**, ``(n_frames, 6)``: tubes 1..3 of section 1, then tubes 1..3 of
section 2, with tube ``i`` at angle ``psi_i`` (``[robot] tube_angles_deg``, by default 90, 210,
330 deg) around the backbone in the material frame (section 2 tubes at the same angles: the tubes
are glued to the body, KINEMATICS.md section 2.4).

A pressurised tube lengthens. Tube ``i`` of section ``k`` has the free (unloaded) strain
``e_i = strain_per_bar * p_i``. The natural shape of the section is the one in which every tube
has its free length: with the tube curve ``p + r(s)(cos psi d1 + sin psi d2)`` its stretch per
unit rest length is ``lam + r(s)(u1 sin psi - u2 cos psi)`` (KINEMATICS.md eq. 1 in differential
form), so for ``N >= 3`` equally spaced tubes::

    lam_k      = 1 + mean_i(e_i)                                  (section extension)
    u*_xy(s)   = b_k / r(s),  b_k = (2/N) sum_i e_i (sin psi_i, -cos psi_i)

i.e. the section bends *away* from its most pressurised tube, and because the tube radius
``r(s)`` tapers from base to tip the intrinsic curvature grows along each section (the shapes are
variable-curvature even without load). Pressure also stiffens the bellows:
``EI_k = EI(s) * (1 + stiffening_per_bar * mean_i(p_i))``.

Parameters and defaults live in :class:`SimulatorSettings`; the ``[simulator]`` TOML table
(see configs/cbha_sim.toml) overrides them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from phshape.errors import ConfigError
from phshape.kinematics.rod_statics import G0, RodParams
from phshape.take.config import read_toml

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
        kw: dict = {}
        for key in ("section_lengths_mm", "tube_radius_mm", "tube_angles_deg"):
            if key in robot:
                kw[key] = _floats(robot[key], f"{config_path}: [robot] {key}")
        sections = robot.get("sections", len(kw.get("section_lengths_mm", (0, 0))))
        if sections != 2 or len(kw.get("section_lengths_mm", (1, 1))) != 2:
            raise ConfigError(f"{config_path}: the CBHA simulator needs a two-section robot "
                              f"([robot] sections = 2 and two section_lengths_mm)")
        if len(kw.get("tube_radius_mm", (1, 1))) != 2:
            raise ConfigError(f"{config_path}: [robot] tube_radius_mm must be [base, tip]")
        sim = dict(cfg.get("simulator", {}))
        sim.update(simulator or {})
        valid = {f.name for f in fields(cls)} & set(SIMULATOR_KEYS)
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

    def validate(self) -> None:
        lo, hi = self.pressure_range_bar
        checks = [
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
    def rod(self) -> RodParams:
        return RodParams(
            rest_lengths=tuple(self.section_lengths_mm),
            radius=tuple(self.tube_radius_mm),
            tube_angles=tuple(self.tube_angles.tolist()),
            bending_stiffness=tuple(self.bending_stiffness_Nmm2),
            torsion_ratio=float(self.torsion_ratio),
            linear_density=tuple(v * 1e-3 for v in self.linear_density_g_per_mm),
        )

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
        n_t = len(self.tube_angles_deg)
        p = np.asarray(pressures, dtype=float)
        if p.ndim == 1:
            p = p[None]
        if p.ndim != 2 or p.shape[1] != 2 * n_t:
            raise ValueError(f"`pressures` must have shape (n_frames, {2 * n_t}), got {p.shape}.")
        p = p.reshape(-1, 2, n_t)
        e = self.strain_per_bar * p
        psi = self.tube_angles
        stretch = 1.0 + e.mean(axis=2)
        bstar = (2.0 / n_t) * np.stack([e @ np.sin(psi), -(e @ np.cos(psi))], axis=-1)
        stiffening = 1.0 + self.stiffening_per_bar * p.mean(axis=2)
        return stretch, bstar, stiffening

    @property
    def toml_table(self) -> dict:
        """The ``[simulator]`` values as a plain dict (for provenance records)."""
        return {k: (list(v) if isinstance(v, tuple) else v)
                for k, v in ((k, getattr(self, k)) for k in SIMULATOR_KEYS)}


def _floats(value, what: str) -> tuple:
    if not isinstance(value, list | tuple):
        raise ConfigError(f"{what} must be a list of numbers, got {value!r}")
    out = []
    for v in value:
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise ConfigError(f"{what} must contain finite numbers, got {v!r}")
        out.append(float(v))
    return tuple(out)
