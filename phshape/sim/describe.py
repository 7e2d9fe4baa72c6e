"""Text and metadata that describe a simulated take (no file IO: phshape.pipeline.simulate writes).

- :func:`config_text`: a config in the configs/cbha.toml format that reads the take, for the
  Motive CSV export (rigid bodies ``Base``/``Tip``) or the C3D export (no rigid bodies: the same
  bodies as marker clusters of their plate markers, with the plate layouts).
- :func:`take_metadata`: the settings stored as ``phshape`` metadata in the truth tables.
"""

from __future__ import annotations

import numpy as np

from phshape.kinematics.actuation import SimulatorSettings
from phshape.sim.take import BASE_PLATE_MM, LEVELS, TIP_PLATE_MM, SimulatedTake, level_layout
from phshape.take.config import linear_section_radii

TAKE_FORMATS = ("csv", "c3d")
LENGTH_COLUMNS = ("L1", "L2", "L3", "l1", "l2", "l3")


def _layout(plate) -> str:
    return "[" + ", ".join("[" + ", ".join(f"{float(v):.1f}" for v in row) + "]"
                           for row in plate) + "]"


def _body_source(name: str, plate, take_format: str) -> str:
    if take_format == "csv":
        return f'rigid_body = "{name}"'
    markers = ", ".join(f'"{name}:Marker{k + 1}"' for k in range(len(plate)))
    return (f"cluster = [{markers}]\n"
            f"cluster_layout_mm = {_layout(plate)}  # plate markers in the body frame")


def arr(v) -> str:
    """A TOML list of numbers (one decimal for whole numbers, else repr)."""
    return "[" + ", ".join(f"{float(x):.1f}" if float(x).is_integer() else repr(float(x))
                           for x in v) + "]"


def nested(rows) -> str:
    return "[" + ", ".join(arr(r) for r in rows) + "]"


def robot_text(take: SimulatedTake) -> str:
    """The ``[robot]`` table of an N-section take (the simulated robot, not the input config's)."""
    s = take.settings
    robot = s.robot_table or {}
    name = robot.get("name", "robot")
    radius = (arr(s.tube_radius_mm) if s.section_radii_mm is None
              else nested(s.section_radii_mm))
    angles = arr(s.tube_angles_deg) if s.section_angles_deg is None else nested(
        s.section_angles_deg)
    lines = [f'name = "{name}"', f"sections = {s.n_sections}",
             f"section_lengths_mm = {arr(s.section_lengths_mm)}",
             f'actuator = "{s.actuator}"', f"tube_radius_mm = {radius}",
             f"tube_angles_deg = {angles}"]
    bounds = robot.get("actuator_length_bounds_mm")
    same = (robot.get("sections") == s.n_sections and "section_lengths_mm" in robot
            and [float(v) for v in robot["section_lengths_mm"]] == list(s.section_lengths_mm))
    if bounds is not None and same:
        lines.append(f"actuator_length_bounds_mm = {nested(bounds)}")
    return "[robot]\n" + "\n".join(lines) + "\n"



def _ends_text(take_format: str) -> str:
    """The ``[base]`` and ``[tip]`` tables of a simulated take's config."""
    return f"""[base]
{_body_source("Base", BASE_PLATE_MM, take_format)}
tangent_axis = "+z"
x_axis = "+x"
offset_mm = [0.0, 0.0, 0.0]  # the simulated pivot is the backbone point

[tip]
{_body_source("Tip", TIP_PLATE_MM, take_format)}
tangent_axis = "+z"
x_axis = "+x"
offset_mm = [0.0, 0.0, 0.0]
"""


def config_text(take: SimulatedTake, take_format: str = "csv") -> str:
    """A config in the configs/cbha.toml format for this take (payload in ``[take] mass_g``).

    ``take_format`` is ``"csv"`` (Motive rigid bodies) or ``"c3d"`` (marker clusters).
    """
    if take_format not in TAKE_FORMATS:
        raise ValueError(f"`take_format` must be one of {TAKE_FORMATS}, got {take_format!r}")
    s = take.settings
    if not s.is_cbha:
        return nsection_config_text(take, take_format)
    robot = s.robot_table or {}
    name = robot.get("name", "CBHA")

    capture = ('[capture]\nlength_units = "auto"        # the CSV says Meters\n'
               'up_axis = "y"                # Motive exports Y-up\n'
               'rotation_type = "auto"       # the CSV says Quaternion\n') if take_format == "csv" else (
        '[capture]\nlength_units = "auto"        # POINT:UNITS says mm\n'
        'up_axis = "y"                # the simulator\'s world is Y-up\n')
    levels = []
    for level in LEVELS[1:-1]:
        markers = ", ".join(f'"CBHA:{level}_t{i + 1}"' for i in range(len(s.tube_angles_deg)))
        role = '\nrole = "junction"' if level == "junction" else ""
        levels.append(f'[[levels]]\nname = "{level}"\nmarkers = [{markers}]{role}\n')
    seeds = f"seed {take.seed}" if take.noise_seed is None else \
        f"seed {take.seed}, noise seed {take.noise_seed}"
    return f"""# Config for a take simulated by `phshape simulate` (mode {take.mode}, {seeds},
# payload {take.mass_g:g} g, marker noise {take.noise_mm:g} mm, occlusion {take.occlusion:g}).
# Same format as configs/cbha.toml. Lengths in mm, angles in degrees.

{capture}
[robot]
name = "{name}"
sections = 2
section_lengths_mm = {arr(s.section_lengths_mm)}
tube_radius_mm = {arr(s.tube_radius_mm)}
tube_angles_deg = {arr(s.tube_angles_deg)}

{_ends_text(take_format)}
{chr(10).join(levels)}
[lengths]
file = "lengths.csv"
total = ["L1", "L2", "L3"]
section1 = ["l1", "l2", "l3"]

[take]
mass_g = {take.mass_g:.1f}                 # tip payload, g
{simulator_text(take)}"""


def simulator_text(take: SimulatedTake) -> str:
    """The ``[simulator]`` table of a tube arm simulated with other mechanics than the defaults.

    The rod IK/FK (``--methods rod``) read the mechanics from the config's ``[simulator]``, else
    the CBHA defaults: without this table a take of a stiffer, heavier or larger arm would be
    inverted with the CBHA's stiffness (measured: a 550 mm, 300 g arm's rod FK tip error 15.0 mm
    instead of 2.4 mm). Takes made with the defaults (the bundled CBHA takes) and tendon arms
    (no rod model) get no table ("").
    """
    s = take.settings
    table = s.toml_table
    if s.actuator != "tube" or table == SimulatorSettings().toml_table:
        return ""
    lines = [f"{k} = {arr(v) if isinstance(v, list) else repr(float(v))}" for k, v in table.items()]
    return ("\n# The simulated mechanics (configs/cbha_sim.toml's keys), read by `--methods rod`.\n"
            "[simulator]\n" + "\n".join(lines) + "\n")


def _capture(take_format: str) -> str:
    if take_format == "csv":
        return ('[capture]\nlength_units = "auto"        # the CSV says Meters\n'
                'up_axis = "y"                # Motive exports Y-up\n'
                'rotation_type = "auto"       # the CSV says Quaternion\n')
    return ('[capture]\nlength_units = "auto"        # POINT:UNITS says mm\n'
            'up_axis = "y"                # the simulator\'s world is Y-up\n')


def nsection_config_text(take: SimulatedTake, take_format: str) -> str:
    """:func:`config_text` for every layout but the CBHA's: junction levels with ``section``."""
    s = take.settings
    layout = level_layout(s)
    levels = []
    for j, level in enumerate(layout.names[1:-1], start=1):
        markers = ", ".join(f'"{m}"' for m in layout.marker_names(j))
        role = ""
        if level.startswith("junction"):
            role = f'\nrole = "junction"\nsection = {layout.section[j] + 1}'
        levels.append(f'[[levels]]\nname = "{level}"\nmarkers = [{markers}]{role}\n')
    seeds = f"seed {take.seed}" if take.noise_seed is None else \
        f"seed {take.seed}, noise seed {take.noise_seed}"
    unit = "tendon tensions, N" if s.actuator == "tendon" else "tube pressures, bar"
    if s.is_cbha_layout:     # 2 x 3 at the same angles: the CBHA's table names (nsec_spec.md)
        lengths = ('[lengths]\nfile = "lengths.csv"\ntotal = ["L1", "L2", "L3"]\n'
                   'section1 = ["l1", "l2", "l3"]\n')
    else:
        lengths = ('[lengths]\nfile = "lengths.csv"         # columns L{k}_{a}: actuator a of '
                   'section k, base to the end of section k\n')
    return f"""# Config for a take simulated by `phshape simulate` (mode {take.mode}, {seeds},
# payload {take.mass_g:g} g, marker noise {take.noise_mm:g} mm, occlusion {take.occlusion:g}):
# {s.n_sections} sections of {"/".join(map(str, s.n_actuators))} actuators ({unit} in
# truth_frames.parquet). Format: docs/config.md. Lengths in mm, angles in degrees.

{_capture(take_format)}
{robot_text(take)}
{_ends_text(take_format)}
{chr(10).join(levels)}
{lengths}
[take]
mass_g = {take.mass_g:.1f}                 # tip payload, g
{simulator_text(take)}"""


def input_columns(take: SimulatedTake) -> list[str]:
    """Names of the input columns in truth_frames.parquet (p1..p6 for the CBHA)."""
    s = take.settings
    if s.is_cbha:
        return [f"p{j + 1}" for j in range(take.pressures.shape[1])]
    tag = "T" if s.actuator == "tendon" else "p"
    return [f"{tag}{k + 1}_{a + 1}" for k, m in enumerate(s.n_actuators) for a in range(m)]


def take_metadata(take: SimulatedTake) -> dict:
    """JSON-ready settings of a simulated take (stored with its truth tables)."""
    s = take.settings
    return {
        "mode": take.mode, "seed": take.seed, "mass_g": take.mass_g, "noise_mm": take.noise_mm,
        "occlusion": take.occlusion,
        **({} if take.noise_seed is None else {"noise_seed": take.noise_seed}),
        "simulator": s.toml_table,
        "section_lengths_mm": list(s.section_lengths_mm), "tube_radius_mm": list(s.tube_radius_mm),
        "tube_angles_deg": list(s.tube_angles_deg),
        "base_to_world": {"rotation_xyzw": s.base_rotation.as_quat().tolist(),
                          "translation_mm": s.base_position_mm.tolist()},
        "level_s_mm": take.level_s.tolist(), "levels": list(take.levels),
        "units": "mm, bar, g; base frame (z along the base tangent, x toward tube angle 0)",
        **({} if s.is_cbha else _nsection_metadata(take)),
    }


def _nsection_metadata(take: SimulatedTake) -> dict:
    s = take.settings
    tendon = s.actuator == "tendon"
    return {
        "sections": s.n_sections, "actuator": s.actuator,
        "section_radii_mm": [list(r) for r in s.section_radii_mm or linear_section_radii(
            s.tube_radius_mm, s.section_lengths_mm)],
        "section_angles_deg": [list(np.rad2deg(a)) for a in s.section_angles],
        "inputs": {"kind": "tendon tension" if tendon else "tube pressure",
                   "unit": "N" if tendon else "bar", "columns": input_columns(take),
                   "range": list(s.input_range),
                   "model": ("tension -> moment r(s) T (-sin psi, cos psi) on every section the "
                             "tendon crosses (phshape.kinematics.actuation)") if tendon else
                            "free tube strain strain_per_bar * p (phshape.kinematics.actuation)"},
        "length_columns": list(take.length_columns),
        "units": ("mm, N (tendon tensions), g; base frame (z along the base tangent, x toward "
                  "actuator angle 0)") if tendon else
                 "mm, bar, g; base frame (z along the base tangent, x toward tube angle 0)",
    }

