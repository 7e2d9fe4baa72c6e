"""Text and metadata that describe a simulated take (no file IO: phshape.pipeline.simulate writes).

- :func:`config_text`: a config in the configs/cbha.toml format that reads the take, for the
  Motive CSV export (rigid bodies ``Base``/``Tip``) or the C3D export (no rigid bodies: the same
  bodies as marker clusters of their plate markers, with the plate layouts).
- :func:`take_metadata`: the settings stored as ``phshape`` metadata in the truth tables.
"""

from __future__ import annotations

from phshape.sim.take import BASE_PLATE_MM, LEVELS, TIP_PLATE_MM, SimulatedTake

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


def config_text(take: SimulatedTake, take_format: str = "csv") -> str:
    """A config in the configs/cbha.toml format for this take (payload in ``[take] mass_g``).

    ``take_format`` is ``"csv"`` (Motive rigid bodies) or ``"c3d"`` (marker clusters).
    """
    if take_format not in TAKE_FORMATS:
        raise ValueError(f"`take_format` must be one of {TAKE_FORMATS}, got {take_format!r}")
    s = take.settings
    robot = s.robot_table or {}
    name = robot.get("name", "CBHA")

    def arr(v):
        return "[" + ", ".join(f"{float(x):.1f}" if float(x).is_integer() else repr(float(x))
                               for x in v) + "]"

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

[base]
{_body_source("Base", BASE_PLATE_MM, take_format)}
tangent_axis = "+z"
x_axis = "+x"
offset_mm = [0.0, 0.0, 0.0]  # the simulated pivot is the backbone point

[tip]
{_body_source("Tip", TIP_PLATE_MM, take_format)}
tangent_axis = "+z"
x_axis = "+x"
offset_mm = [0.0, 0.0, 0.0]

{chr(10).join(levels)}
[lengths]
file = "lengths.csv"
total = ["L1", "L2", "L3"]
section1 = ["l1", "l2", "l3"]

[take]
mass_g = {take.mass_g:.1f}                 # tip payload, g
"""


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
        "level_s_mm": take.level_s.tolist(), "levels": list(LEVELS),
        "units": "mm, bar, g; base frame (z along the base tangent, x toward tube angle 0)",
    }
