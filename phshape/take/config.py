"""Robot and take configuration: a TOML file (read with :mod:`tomllib`) -> frozen dataclasses.

``load_config(path)`` validates every key once; unknown keys (or sections) raise
:class:`~phshape.errors.ConfigError` listing the valid ones. Relative file paths are resolved
against the config file's folder. Lengths are millimetres, angles degrees (as written by users).
The reference config is ``configs/cbha.toml``; docs/config.md has the same reference as here.

Sections and keys
-----------------
``[capture]``
    ``length_units`` = ``"auto"`` (default: the file's ``Length Units``) | ``"m"`` | ``"cm"`` |
    ``"mm"`` (supplies the unit when the file has none; a file stating a different unit is an
    error unless ``force_length_units = true``, which makes the config's unit win; export *Scale*
    is not recorded by Motive).
    ``up_axis`` = ``"y"`` (default; Motive exports Y-up) | ``"z"``: informational, for figures.
    ``rotation_type`` = ``"auto"`` (default: from the file; Motive's XYZ when the file has Euler
    columns but no ``Rotation Type``) | ``"Quaternion"`` | an Euler order ``"XYZ"`` ...
``[robot]`` (required)
    ``name`` (str); ``sections`` (int >= 1); ``section_lengths_mm`` (one positive length per
    section, base to tip); ``actuator`` = ``"tube"`` (default; CBHA bellows, lengthen under
    pressure) | ``"tendon"``; ``tube_radius_mm`` = [base, tip] (actuator offset from the
    backbone, linear in nominal arc length over the whole arm) or one [base, tip] per section;
    ``tube_angles_deg`` (angle of each actuator around the backbone in the base x-y plane, e.g.
    [90, 210, 330], default) or one list per section (each >= 3 distinct angles).
    ``actuator_radius_mm`` / ``actuator_angles_deg`` are synonyms (one of each pair).
    ``actuator_length_bounds_mm`` (optional): one [min, max] per section, the range of every
    actuator length of section k (base to the end of section k). ``RobotConfig`` keeps
    ``tube_radius_mm`` = (base of section 1, tip of section N) and ``tube_angles_deg`` = section
    1's angles, and adds ``section_radii_mm``, ``section_angles_deg``, ``n_actuators``,
    ``is_cbha_layout`` (2 sections x 3 actuators at the same angles) and ``length_columns``.
``[base]`` and ``[tip]`` (required): exactly one source
    * ``rigid_body = "Name"``: a Motive rigid body. ``tangent_axis`` (default ``"+z"``): the body
      axis along the backbone, base to tip; ``x_axis`` (default ``"+x"``): the body axis that
      gives x (orthogonalised against the tangent); ``offset_mm`` (default [0, 0, 0]): the
      backbone point in the body's local frame (Motive positions are the pivot, not the centroid).
    * ``markers = ["a", "b", "c"]``: a virtual body from three tube markers: the centroid is the
      point, the triangle normal oriented from base to tip is the tangent, the direction to the
      first marker is x. ``marker_type`` (default ``"Marker"``, the measured markers; or
      ``"Rigid Body Marker"``, model-fitted) and ``offset_mm`` (in the virtual body's frame).
    * ``position_mm = [x, y, z]`` with ``tangent = [..]`` and ``x = [..]``: a fixed pose in world
      coordinates (mm and unit-free direction vectors).
    * ``cluster = ["m1", "m2", "m3", ...]``: a rigid body fitted (SVD / Kabsch, every frame with at
      least 3 of them seen) to 3 or more markers, for takes without rigid bodies (C3D). Optional
      ``cluster_layout_mm = [[x, y, z], ...]``: the markers in the body frame (one per marker);
      without it the body frame is the world's axes at the first frame where every cluster marker
      is seen, with the origin at their centroid. ``tangent_axis``, ``x_axis``, ``offset_mm`` and
      ``marker_type`` as above; the fit's mean marker distance is kept as its error.
``[[levels]]`` (optional, ordered base -> tip)
    ``name`` (unique); ``markers = [three tube markers]`` (the centroid is the backbone point,
    with ``marker_type`` as above) or ``rigid_body = "Name"`` (with optional ``offset_mm``);
    ``cluster = [3+ markers]`` (with optional ``cluster_layout_mm`` and ``offset_mm``, as for
    an end: the point is the fitted body's origin plus the offset);
    ``role = "junction"`` on a level where two sections meet, with ``section = k`` (1 .. N-1:
    the end of section k; with 2 sections a junction without it is section 1's; with more every
    junction says it; one level per section end, ordered base -> tip). ``cfg.junction_levels``
    lists (section, name); ``cfg.junction_level`` is section 1's (else the first) junction.
``[lengths]`` (optional actuator-length / potentiometer table)
    ``file`` (CSV or Parquet, relative to the config); ``frame_column`` (default ``"frame"``).
    Actuator ``a`` of section ``k`` (base to the end of section k) is the column ``L{k}_{a}``;
    ``columns`` = [every name, in that order] when the file uses other names (optional).
    The CBHA layout keeps its names: ``total`` = [3 column names] (L1..L3, base to tip) and
    ``section1`` = [3 column names] (optional; l1..l3, base to the junction), or ``columns`` =
    [l1, l2, l3, L1, L2, L3]; other layouts take ``columns`` only.
``[take]`` (optional)
    ``mass_g``: payload mass at the tip in grams (>= 0), for calibration and reports.
``[simulator]`` (optional)
    Settings of ``phshape simulate``; kept as a raw table (``cfg.simulator``) and validated by
    :mod:`phshape.sim`, not here.
``[reference]`` (optional)
    ``frame = N`` or ``frames = [first, last]`` (inclusive): frames where the arm is straight;
    ``estimate`` (default ``["base", "tip"]``): rigid-body ends whose ``offset_mm`` is estimated
    from those frames (least squares: the backbone points lie on the base tangent line; the
    offset component along each body's tangent is not observable and keeps its configured value).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10 (pyproject installs tomli there)
    import tomli as tomllib

from phshape.errors import ConfigError

LENGTH_UNITS = ("auto", "m", "cm", "mm")
UP_AXES = ("y", "z")
AXES = ("+x", "-x", "+y", "-y", "+z", "-z")
MARKER_TYPES = ("Marker", "Rigid Body Marker")
EULER_ORDERS = ("XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX")


@dataclass(frozen=True)
class CaptureConfig:
    """``[capture]``: how to read the take."""

    length_units: str = "auto"
    up_axis: str = "y"
    rotation_type: str = "auto"
    #: ``length_units`` wins over a different ``Length Units`` in the file (else: an error).
    force_length_units: bool = False


@dataclass(frozen=True)
class RobotConfig:
    """``[robot]``: the arm's geometry (mm, degrees).

    ``tube_radius_mm`` is (base of section 1, tip of section N) and ``tube_angles_deg`` section
    1's angles, whatever form the file used; ``section_radii_mm`` and ``section_angles_deg`` hold
    every section's. Built without them (``RobotConfig(name, sections, lengths, radius,
    angles)``), they are filled from the whole-arm forms: the radius linear in nominal arc length,
    the same angles in every section.
    """

    name: str
    sections: int
    section_lengths_mm: tuple[float, ...]
    tube_radius_mm: tuple[float, float]
    tube_angles_deg: tuple[float, ...]
    #: One (base, tip) actuator offset per section, mm.
    section_radii_mm: tuple[tuple[float, float], ...] = ()
    #: One tuple of actuator angles per section (deg, base x-y plane).
    section_angles_deg: tuple[tuple[float, ...], ...] = ()
    #: ``"tube"`` (CBHA bellows, lengthen under pressure) or ``"tendon"``.
    actuator: str = "tube"
    #: One (min, max) per section: range of the actuator lengths base -> end of section k, mm.
    actuator_length_bounds_mm: tuple[tuple[float, float], ...] | None = None

    def __post_init__(self) -> None:
        if not self.section_radii_mm:
            object.__setattr__(self, "section_radii_mm", linear_section_radii(
                self.tube_radius_mm, self.section_lengths_mm))
        if not self.section_angles_deg:
            object.__setattr__(self, "section_angles_deg",
                               (tuple(self.tube_angles_deg),) * self.sections)

    @property
    def nominal_length_mm(self) -> float:
        """Sum of the section lengths."""
        return float(sum(self.section_lengths_mm))

    @property
    def n_actuators(self) -> tuple[int, ...]:
        """Number of actuators of each section."""
        return tuple(len(a) for a in self.section_angles_deg)

    @property
    def is_cbha_layout(self) -> bool:
        """Two sections of three actuators at the same angles (the CBHA's tables: L1..L3, l1..l3)."""
        return (self.sections == 2 and self.n_actuators == (3, 3)
                and self.section_angles_deg[0] == self.section_angles_deg[1])

    @property
    def length_columns(self) -> tuple[tuple[str, ...], ...]:
        """The documented lengths-table column names, one tuple per section (base -> end of k).

        ``L{k}_{a}`` (actuator ``a`` of section ``k``, 1-based); for the CBHA layout
        ``(("l1", "l2", "l3"), ("L1", "L2", "L3"))`` as the tables have always been written.
        """
        if self.is_cbha_layout:
            return (("l1", "l2", "l3"), ("L1", "L2", "L3"))
        return tuple(tuple(f"L{k + 1}_{a + 1}" for a in range(m))
                     for k, m in enumerate(self.n_actuators))


def linear_section_radii(radius: tuple[float, float],
                         section_lengths: tuple[float, ...]) -> tuple[tuple[float, float], ...]:
    """(base, tip) radius per section of a [base, tip] whole-arm radius, linear in arc length."""
    ends = np.concatenate([[0.0], np.cumsum(section_lengths)])
    frac = ends / ends[-1]
    r = radius[0] + (radius[1] - radius[0]) * frac
    return tuple((float(r[k]), float(r[k + 1])) for k in range(len(section_lengths)))


@dataclass(frozen=True)
class BodyConfig:
    """``[base]`` / ``[tip]``: where an end's pose comes from.

    ``source`` is ``"rigid_body"``, ``"markers"``, ``"cluster"`` or ``"fixed"``.
    """

    end: str
    source: str
    rigid_body: str | None = None
    markers: tuple[str, ...] | None = None
    marker_type: str = "Marker"
    tangent_axis: str = "+z"
    x_axis: str = "+x"
    offset_mm: tuple[float, float, float] = (0.0, 0.0, 0.0)
    position_mm: tuple[float, float, float] | None = None
    tangent: tuple[float, float, float] | None = None
    x: tuple[float, float, float] | None = None
    cluster: tuple[str, ...] | None = None
    cluster_layout_mm: tuple[tuple[float, float, float], ...] | None = None

    @property
    def label(self) -> str:
        """How the end is named in messages (``rigid body 'Tip'``, ...)."""
        if self.source == "rigid_body":
            return f"rigid body {self.rigid_body!r}"
        if self.source == "cluster":
            return f"marker cluster {', '.join(repr(m) for m in self.cluster or ())}"
        if self.source == "markers":
            return f"markers {', '.join(repr(m) for m in self.markers or ())}"
        return "fixed pose"


@dataclass(frozen=True)
class LevelConfig:
    """One ``[[levels]]`` entry: a tracked backbone point between base and tip."""

    name: str
    markers: tuple[str, ...] | None = None
    rigid_body: str | None = None
    marker_type: str = "Marker"
    offset_mm: tuple[float, float, float] = (0.0, 0.0, 0.0)
    role: str = ""
    cluster: tuple[str, ...] | None = None
    cluster_layout_mm: tuple[tuple[float, float, float], ...] | None = None
    #: A junction level: the section it ends (1 .. sections - 1); None for other levels.
    section: int | None = None


@dataclass(frozen=True)
class LengthsConfig:
    """``[lengths]``: actuator-length (potentiometer) table joined on the frame number.

    ``columns`` are the file's names of ``L1_1 .. L1_M, L2_1 ..`` (every actuator, base to the
    end of its section, in the documented order), or None when only ``total`` (and no
    ``section1``) is known. ``total`` is the last section's columns (base to tip) and
    ``section1`` the first section's (base to the first section end; None for one section).
    """

    file: Path
    total: tuple[str, ...]
    section1: tuple[str, ...] | None = None
    frame_column: str = "frame"
    columns: tuple[str, ...] | None = None


@dataclass(frozen=True)
class ReferenceConfig:
    """``[reference]``: frames where the arm is straight, for pivot-offset estimation."""

    first_frame: int
    last_frame: int
    estimate: tuple[str, ...] = ("base", "tip")


@dataclass(frozen=True)
class TakeConfig:
    """``[take]``: facts about the recording that are not in the file."""

    mass_g: float | None = None


@dataclass(frozen=True)
class Config:
    """A validated robot/take configuration."""

    path: Path | None
    capture: CaptureConfig
    robot: RobotConfig
    base: BodyConfig
    tip: BodyConfig
    levels: tuple[LevelConfig, ...] = ()
    lengths: LengthsConfig | None = None
    reference: ReferenceConfig | None = None
    take: TakeConfig = TakeConfig()
    simulator: dict | None = None

    @property
    def junction_level(self) -> str | None:
        """The section-1 junction level's name if there is one, else the first junction's, or None."""
        junctions = [lv for lv in self.levels if lv.role == "junction"]
        for level in junctions:
            if level.section == 1:
                return level.name
        return junctions[0].name if junctions else None

    @property
    def junction_levels(self) -> tuple[tuple[int, str], ...]:
        """(section, level name) of every junction level, sorted by section."""
        return tuple(sorted((lv.section, lv.name) for lv in self.levels
                            if lv.role == "junction" and lv.section is not None))

    @property
    def length_columns(self) -> tuple[tuple[str, ...], ...] | None:
        """The ``[lengths]`` file's column names per section (``L{k}_1 ..``), or None.

        None without ``[lengths]`` or when the file's section-1 columns are not given (a CBHA
        table with ``total`` only).
        """
        if self.lengths is None or self.lengths.columns is None:
            return None
        out, i = [], 0
        for m in self.robot.n_actuators:
            out.append(tuple(self.lengths.columns[i:i + m]))
            i += m
        return tuple(out)

    @property
    def level_names(self) -> tuple[str, ...]:
        return tuple(level.name for level in self.levels)


# ---- validation helpers --------------------------------------------------------------------

_SECTIONS = ("capture", "robot", "base", "tip", "levels", "lengths", "reference", "take",
             "simulator")
_TAKE_KEYS = ("mass_g",)
_CAPTURE_KEYS = ("length_units", "up_axis", "rotation_type", "force_length_units")
_ROBOT_KEYS = ("name", "sections", "section_lengths_mm", "tube_radius_mm", "tube_angles_deg",
               "actuator_radius_mm", "actuator_angles_deg", "actuator",
               "actuator_length_bounds_mm")
ACTUATORS = ("tube", "tendon")
_BODY_KEYS = ("rigid_body", "markers", "marker_type", "tangent_axis", "x_axis", "offset_mm",
              "position_mm", "tangent", "x", "cluster", "cluster_layout_mm")
_LEVEL_KEYS = ("name", "markers", "rigid_body", "marker_type", "offset_mm", "role", "cluster",
               "cluster_layout_mm", "section")
_LENGTHS_KEYS = ("file", "frame_column", "total", "section1", "columns")
_REFERENCE_KEYS = ("frame", "frames", "estimate")


class ParseContext:
    """Where a config is being read (its file name), for messages that say where a key is wrong."""

    def __init__(self, path: Path | None) -> None:
        self.path = path
        self.name = path.name if path else "config"

    def err(self, where: str, message: str) -> ConfigError:
        return ConfigError(f"{self.name}: {where}: {message}")

    def keys(self, table, valid, where: str) -> dict:
        if not isinstance(table, dict):
            raise self.err(where, f"must be a table, got {type(table).__name__}")
        unknown = [k for k in table if k not in valid]
        if unknown:
            raise self.err(where, f"unknown key(s) {', '.join(map(repr, unknown))}; valid keys: "
                           f"{', '.join(valid)}")
        return table

    def string(self, value, where: str, choices=None) -> str:
        if not isinstance(value, str) or not value.strip():
            raise self.err(where, f"must be a non-empty string, got {value!r}")
        if choices is not None and value not in choices:
            raise self.err(where, f"must be one of {', '.join(map(repr, choices))}, got {value!r}")
        return value

    def numbers(self, value, where: str, n: int | None = None, positive=False) -> tuple:
        if not isinstance(value, list) or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) for v in value
        ):
            raise self.err(where, f"must be a list of numbers, got {value!r}")
        if n is not None and len(value) != n:
            raise self.err(where, f"must have {n} values, got {len(value)}")
        if not all(np.isfinite(v) for v in value):
            raise self.err(where, "must be finite")
        if positive and not all(v > 0 for v in value):
            raise self.err(where, f"must be positive, got {value!r}")
        if "_mm" in where and not all(abs(v) <= MAX_LENGTH_MM for v in value):
            raise self.err(where, f"must be at most {MAX_LENGTH_MM:g} mm (100 m) in magnitude, "
                           f"got {value!r}: no arm is that long (a unit mistake?)")
        return tuple(float(v) for v in value)

    def names(self, value, where: str, n: int | None = None,
              at_least: int | None = None) -> tuple[str, ...]:
        if not isinstance(value, list) or not all(isinstance(v, str) and v for v in value):
            raise self.err(where, f"must be a list of names, got {value!r}")
        if n is not None and len(value) != n:
            raise self.err(where, f"must list {n} names, got {len(value)}")
        if at_least is not None and len(value) < at_least:
            raise self.err(where, f"must list at least {at_least} names, got {len(value)}")
        if len(set(value)) != len(value):
            raise self.err(where, f"repeats a name: {value!r}")
        return tuple(value)


def _flag(ctx: ParseContext, value, where: str) -> bool:
    if not isinstance(value, bool):
        raise ctx.err(where, f"must be true or false, got {value!r}")
    return value


def axis_vector(axis: str) -> np.ndarray:
    """Unit vector (3,) of ``"+x"``, ``"-z"``, ...."""
    v = np.zeros(3)
    v["xyz".index(axis[1])] = -1.0 if axis[0] == "-" else 1.0
    return v


def _axis(ctx: ParseContext, value, where: str) -> str:
    if isinstance(value, str) and value in ("x", "y", "z"):
        value = "+" + value
    return ctx.string(value, where, AXES)


def _cluster(ctx: ParseContext, t: dict, where: str):
    """(names, layout or None) of a ``cluster`` source."""
    names = ctx.names(t["cluster"], f"{where} cluster", at_least=3)
    layout = None
    if "cluster_layout_mm" in t:
        rows = t["cluster_layout_mm"]
        if not isinstance(rows, list) or len(rows) != len(names):
            raise ctx.err(f"{where} cluster_layout_mm", f"must list one [x, y, z] per cluster "
                          f"marker ({len(names)}), got {rows!r}")
        layout = tuple(ctx.numbers(r, f"{where} cluster_layout_mm", 3) for r in rows)
        centred = np.asarray(layout) - np.mean(layout, axis=0)
        if np.linalg.matrix_rank(centred, tol=1e-6 * max(np.abs(centred).max(), 1e-300)) < 2:
            raise ctx.err(f"{where} cluster_layout_mm", "the markers are collinear: a rigid body "
                          "needs 3 markers not on one line")
    return names, layout


def _axes(ctx: ParseContext, t: dict, end: str) -> tuple[str, str]:
    tangent_axis = _axis(ctx, t.get("tangent_axis", "+z"), f"[{end}] tangent_axis")
    x_axis = _axis(ctx, t.get("x_axis", "+x"), f"[{end}] x_axis")
    if tangent_axis[1] == x_axis[1]:
        raise ctx.err(f"[{end}]", f"x_axis {x_axis!r} is parallel to tangent_axis "
                      f"{tangent_axis!r}")
    return tangent_axis, x_axis


def parse_body(ctx: ParseContext, table, end: str) -> BodyConfig:
    """The ``[base]``/``[tip]`` table (also a chain link's end) as a :class:`BodyConfig`."""
    t = ctx.keys(table, _BODY_KEYS, f"[{end}]")
    sources = [k for k in ("rigid_body", "markers", "position_mm", "cluster") if k in t]
    if len(sources) != 1:
        raise ctx.err(f"[{end}]", "needs exactly one source: rigid_body = \"Name\", markers = "
                      "[three markers], cluster = [3 or more markers], or position_mm + tangent "
                      "+ x (a fixed world pose); got " + (", ".join(sources) or "none"))
    src = sources[0]
    offset = ctx.numbers(t.get("offset_mm", [0.0, 0.0, 0.0]), f"[{end}] offset_mm", 3)
    if src != "cluster" and "cluster_layout_mm" in t:
        raise ctx.err(f"[{end}]", "cluster_layout_mm applies to a cluster source only")
    if src == "cluster":
        extra = [k for k in ("tangent", "x") if k in t]
        if extra:
            raise ctx.err(f"[{end}]", f"{', '.join(extra)} do not apply to a cluster source")
        names, layout = _cluster(ctx, t, f"[{end}]")
        tangent_axis, x_axis = _axes(ctx, t, end)
        return BodyConfig(end, "cluster", cluster=names, cluster_layout_mm=layout,
                          marker_type=ctx.string(t.get("marker_type", "Marker"),
                                                 f"[{end}] marker_type", MARKER_TYPES),
                          tangent_axis=tangent_axis, x_axis=x_axis, offset_mm=offset)
    if src == "rigid_body":
        extra = [k for k in ("marker_type", "tangent", "x") if k in t]
        if extra:
            raise ctx.err(f"[{end}]", f"{', '.join(extra)} do not apply to a rigid_body source")
        tangent_axis = _axis(ctx, t.get("tangent_axis", "+z"), f"[{end}] tangent_axis")
        x_axis = _axis(ctx, t.get("x_axis", "+x"), f"[{end}] x_axis")
        if tangent_axis[1] == x_axis[1]:
            raise ctx.err(f"[{end}]", f"x_axis {x_axis!r} is parallel to tangent_axis "
                          f"{tangent_axis!r}")
        return BodyConfig(end, "rigid_body",
                          rigid_body=ctx.string(t["rigid_body"], f"[{end}] rigid_body"),
                          tangent_axis=tangent_axis, x_axis=x_axis, offset_mm=offset)
    if src == "markers":
        extra = [k for k in ("tangent_axis", "x_axis", "tangent", "x") if k in t]
        if extra:
            raise ctx.err(f"[{end}]", f"{', '.join(extra)} do not apply to a markers source (the "
                          "tangent is the triangle normal, x points to the first marker)")
        return BodyConfig(end, "markers", markers=ctx.names(t["markers"], f"[{end}] markers", 3),
                          marker_type=ctx.string(t.get("marker_type", "Marker"),
                                                 f"[{end}] marker_type", MARKER_TYPES),
                          offset_mm=offset)
    extra = [k for k in ("tangent_axis", "x_axis", "offset_mm", "marker_type") if k in t]
    if extra:
        raise ctx.err(f"[{end}]", f"{', '.join(extra)} do not apply to a fixed pose")
    for k in ("tangent", "x"):
        if k not in t:
            raise ctx.err(f"[{end}]", f"a fixed pose (position_mm) also needs {k} = [x, y, z]")
    tangent = ctx.numbers(t["tangent"], f"[{end}] tangent", 3)
    x = ctx.numbers(t["x"], f"[{end}] x", 3)
    tn = np.linalg.norm(tangent)
    if tn == 0 or np.linalg.norm(np.cross(tangent, x)) < 1e-9 * tn * max(np.linalg.norm(x), 1e-300):
        raise ctx.err(f"[{end}]", "tangent must be non-zero and x not parallel to it")
    return BodyConfig(end, "fixed", position_mm=ctx.numbers(t["position_mm"],
                                                            f"[{end}] position_mm", 3),
                      tangent=tangent, x=x)


def parse_level(ctx: ParseContext, table, i: int) -> LevelConfig:
    where = f"[[levels]] #{i + 1}"
    t = ctx.keys(table, _LEVEL_KEYS, where)
    if "name" not in t:
        raise ctx.err(where, "needs a name")
    name = ctx.string(t["name"], f"{where} name")
    where = f"[[levels]] {name!r}"
    if sum(k in t for k in ("markers", "rigid_body", "cluster")) != 1:
        raise ctx.err(where, "needs exactly one of markers = [three tube markers], rigid_body or "
                      "cluster = [3 or more markers]")
    if "cluster_layout_mm" in t and "cluster" not in t:
        raise ctx.err(where, "cluster_layout_mm applies to a cluster level only")
    role = t.get("role", "")
    if role != "":
        ctx.string(role, f"{where} role", ("junction",))
    section = None
    if "section" in t:
        section = t["section"]
        if role != "junction":
            raise ctx.err(f"{where} section", "applies to a level with role = \"junction\" only "
                          "(the section the junction ends)")
        if not isinstance(section, int) or isinstance(section, bool) or section < 1:
            raise ctx.err(f"{where} section", f"must be a positive integer (the section this "
                          f"junction ends), got {section!r}")
    offset = ctx.numbers(t.get("offset_mm", [0.0, 0.0, 0.0]), f"{where} offset_mm", 3)
    if "markers" in t:
        if "offset_mm" in t:
            raise ctx.err(where, "offset_mm applies to a rigid_body level only")
        return LevelConfig(name, markers=ctx.names(t["markers"], f"{where} markers", 3),
                           marker_type=ctx.string(t.get("marker_type", "Marker"),
                                                  f"{where} marker_type", MARKER_TYPES),
                           role=role, section=section)
    if "cluster" in t:
        names, layout = _cluster(ctx, t, where)
        return LevelConfig(name, cluster=names, cluster_layout_mm=layout,
                           marker_type=ctx.string(t.get("marker_type", "Marker"),
                                                  f"{where} marker_type", MARKER_TYPES),
                           offset_mm=offset, role=role, section=section)
    if "marker_type" in t:
        raise ctx.err(where, "marker_type applies to a markers or cluster level only")
    return LevelConfig(name, rigid_body=ctx.string(t["rigid_body"], f"{where} rigid_body"),
                       offset_mm=offset, role=role, section=section)


def resolve_junctions(ctx: ParseContext, levels: tuple[LevelConfig, ...],
                      sections: int) -> tuple[LevelConfig, ...]:
    """Check the junction levels' ``section`` (1 .. sections - 1, one level each, base -> tip).

    With 2 sections a junction without ``section`` ends section 1; with more, it must say.
    """
    out, seen = [], {}
    for lv in levels:
        if lv.role != "junction":
            out.append(lv)
            continue
        where = f"[[levels]] {lv.name!r}"
        if sections < 2:
            raise ctx.err(where, f"role = \"junction\" needs an arm of 2 or more sections "
                          f"([robot] sections = {sections}: there is no section end to track)")
        k = lv.section
        if k is None:
            if sections > 2:
                raise ctx.err(where, f"a junction of a {sections}-section arm needs section = k "
                              f"(1 .. {sections - 1}: the section it ends)")
            k = 1
            lv = replace(lv, section=1)
        if k > sections - 1:
            raise ctx.err(f"{where} section", f"must be 1 .. {sections - 1} (the section this "
                          f"junction ends; the tip ends section {sections}), got {k}")
        if k in seen:
            raise ctx.err("[[levels]]", f"at most one junction level per section end: "
                          f"{seen[k]!r} and {lv.name!r} both end section {k}")
        if seen and k < max(seen):
            raise ctx.err(where, f"levels are ordered base -> tip, but this junction (section "
                          f"{k}) comes after the junction of section {max(seen)}")
        seen[k] = lv.name
        out.append(lv)
    return tuple(out)


def _pick(ctx: ParseContext, r: dict, names: tuple[str, str]):
    """(key, value) of the one synonym of ``names`` that ``r`` has, or (names[0], None)."""
    given = [k for k in names if k in r]
    if len(given) > 1:
        raise ctx.err("[robot]", f"{given[0]} and {given[1]} are synonyms: give one of them")
    return (given[0], r[given[0]]) if given else (names[0], None)


def _is_nested(value) -> bool:
    return isinstance(value, list) and bool(value) and all(isinstance(v, list) for v in value)


#: The largest length a config accepts in any ``*_mm`` key (100 m); section lengths, radii,
#: offsets and layouts beyond it are config errors (docs/config.md).
MAX_LENGTH_MM = 1e5


def _section_radii(ctx: ParseContext, key: str, value, lengths: tuple[float, ...]):
    """(tube_radius_mm, section_radii_mm) of the [base, tip] or per-section form."""
    where = f"[robot] {key}"
    n = len(lengths)
    if not _is_nested(value):
        radius = ctx.numbers(value, where, 2, positive=True)
        pairs = linear_section_radii(radius, lengths)
        _radii_fit(ctx, where, pairs, lengths)
        return radius, pairs
    if len(value) != n:
        raise ctx.err(where, f"the per-section form needs one [base, tip] per section ({n}), "
                      f"got {len(value)}")
    pairs = tuple(ctx.numbers(v, f"{where} (section {k + 1})", 2, positive=True)
                  for k, v in enumerate(value))
    _radii_fit(ctx, where, pairs, lengths)
    return (pairs[0][0], pairs[-1][1]), pairs


def _radii_fit(ctx: ParseContext, where: str, pairs, lengths: tuple[float, ...]) -> None:
    """An actuator offset larger than its section's length is no arm (a unit or key mistake)."""
    for k, (pair, length) in enumerate(zip(pairs, lengths, strict=True)):
        if max(pair) > length:
            raise ctx.err(where, f"section {k + 1}'s radius {max(pair):g} mm is larger than "
                          f"its length {length:g} mm (section_lengths_mm)")


def _section_angles(ctx: ParseContext, key: str, value, n: int) -> tuple[tuple[float, ...], ...]:
    """One angle tuple per section, from one list for all or one list per section."""
    where = f"[robot] {key}"
    if not _is_nested(value):
        lists = [(where, ctx.numbers(value, where))] * n
    else:
        if len(value) != n:
            raise ctx.err(where, f"the per-section form needs one list of angles per section "
                          f"({n}), got {len(value)}")
        lists = [(f"{where} (section {k + 1})", ctx.numbers(v, f"{where} (section {k + 1})"))
                 for k, v in enumerate(value)]
    for w, angles in lists:
        if len(angles) < 3:
            raise ctx.err(w, f"needs at least 3 angles, got {len(angles)}")
        wrapped = np.round(np.mod(angles, 360.0), 9)
        if len(set(wrapped.tolist())) != len(angles):
            raise ctx.err(w, f"repeats an angle (modulo 360): {list(angles)!r}")
    return tuple(a for _, a in lists)


def _length_bounds(ctx: ParseContext, value, n: int) -> tuple[tuple[float, float], ...]:
    where = "[robot] actuator_length_bounds_mm"
    if not _is_nested(value) or len(value) != n:
        raise ctx.err(where, f"must list one [min, max] per section ({n}), got {value!r}")
    out = []
    for k, v in enumerate(value):
        lo, hi = ctx.numbers(v, f"{where} (section {k + 1})", 2, positive=True)
        if lo >= hi:
            raise ctx.err(f"{where} (section {k + 1})", f"needs min < max, got [{lo}, {hi}]")
        out.append((lo, hi))
    return tuple(out)


def parse_robot(ctx: ParseContext, table) -> RobotConfig:
    """The ``[robot]`` table as a :class:`RobotConfig` (both radius/angle forms, synonyms)."""
    r = ctx.keys(table, _ROBOT_KEYS, "[robot]")
    radius_key, radius = _pick(ctx, r, ("tube_radius_mm", "actuator_radius_mm"))
    angles_key, angles = _pick(ctx, r, ("tube_angles_deg", "actuator_angles_deg"))
    for need in ("sections", "section_lengths_mm"):
        if need not in r:
            raise ctx.err("[robot]", f"{need} is required")
    if radius is None:
        raise ctx.err("[robot]", "tube_radius_mm (or its synonym actuator_radius_mm) is required")
    sections = r["sections"]
    if not isinstance(sections, int) or isinstance(sections, bool) or sections < 1:
        raise ctx.err("[robot] sections", f"must be a positive integer, got {sections!r}")
    lengths = ctx.numbers(r["section_lengths_mm"], "[robot] section_lengths_mm", sections,
                          positive=True)
    tube_radius, section_radii = _section_radii(ctx, radius_key, radius, lengths)
    section_angles = _section_angles(ctx, angles_key, [90.0, 210.0, 330.0] if angles is None
                                     else angles, sections)
    bounds = r.get("actuator_length_bounds_mm")
    return RobotConfig(
        name=ctx.string(r.get("name", "robot"), "[robot] name"),
        sections=sections,
        section_lengths_mm=lengths,
        tube_radius_mm=tube_radius,
        tube_angles_deg=section_angles[0],
        section_radii_mm=section_radii,
        section_angles_deg=section_angles,
        actuator=ctx.string(r.get("actuator", "tube"), "[robot] actuator", ACTUATORS),
        actuator_length_bounds_mm=None if bounds is None else _length_bounds(ctx, bounds,
                                                                             sections),
    )


def parse_lengths(ctx: ParseContext, table, robot: RobotConfig, root: Path) -> LengthsConfig:
    """``[lengths]``: ``columns`` (any layout) or the CBHA's ``total``/``section1``."""
    t = ctx.keys(table, _LENGTHS_KEYS, "[lengths]")
    if "file" not in t:
        raise ctx.err("[lengths]", "file is required")
    file = Path(ctx.string(t["file"], "[lengths] file")).expanduser()
    if not file.is_absolute():
        file = root / file
    frame_column = ctx.string(t.get("frame_column", "frame"), "[lengths] frame_column")
    counts = robot.n_actuators
    old = [k for k in ("total", "section1") if k in t]
    if "columns" in t and old:
        raise ctx.err("[lengths]", f"columns replaces {' and '.join(old)}: give one form")
    if "columns" not in t and robot.is_cbha_layout:
        if "total" not in t:
            raise ctx.err("[lengths]", "total is required (or columns = [all six names, "
                          "l1..l3 then L1..L3])")
        total = ctx.names(t["total"], "[lengths] total", 3)
        section1 = ctx.names(t["section1"], "[lengths] section1", 3) if "section1" in t else None
        return LengthsConfig(file=file, total=total, section1=section1,
                             frame_column=frame_column,
                             columns=None if section1 is None else section1 + total)
    if old:
        raise ctx.err(f"[lengths] {old[0]}", f"total/section1 name the 2 x 3 tube columns of "
                      f"the CBHA layout; this robot has {robot.sections} sections of "
                      f"{'/'.join(map(str, counts))} actuators: use columns = [L1_1, ...] (or "
                      f"leave it out when the file uses those names)")
    documented = tuple(c for sec in robot.length_columns for c in sec)
    columns = (documented if "columns" not in t else
               ctx.names(t["columns"], "[lengths] columns", len(documented)))
    first, last = columns[:counts[0]], columns[len(columns) - counts[-1]:]
    return LengthsConfig(file=file, total=last, section1=first if robot.sections > 1 else None,
                         frame_column=frame_column, columns=columns)


def config_from_dict(data: dict, path: Path | str | None = None) -> Config:
    """Validate a parsed TOML document. ``path`` (the file) anchors relative paths."""
    path = Path(path).resolve() if path is not None else None
    ctx = ParseContext(path)
    root = path.parent if path else Path.cwd()
    ctx.keys(data, _SECTIONS, "top level")
    for need in ("robot", "base", "tip"):
        if need not in data:
            raise ctx.err(f"[{need}]", "section is required")

    c = ctx.keys(data.get("capture", {}), _CAPTURE_KEYS, "[capture]")
    rot = c.get("rotation_type", "auto")
    if isinstance(rot, str) and rot.upper() in EULER_ORDERS:
        rot = rot.upper()
    capture = CaptureConfig(
        length_units=ctx.string(c.get("length_units", "auto"), "[capture] length_units",
                                LENGTH_UNITS),
        up_axis=ctx.string(c.get("up_axis", "y"), "[capture] up_axis", UP_AXES),
        rotation_type=ctx.string(rot, "[capture] rotation_type",
                                 ("auto", "Quaternion", *EULER_ORDERS)),
        force_length_units=_flag(ctx, c.get("force_length_units", False),
                                 "[capture] force_length_units"),
    )

    robot = parse_robot(ctx, data["robot"])

    base = parse_body(ctx, data["base"], "base")
    tip = parse_body(ctx, data["tip"], "tip")

    raw_levels = data.get("levels", [])
    if not isinstance(raw_levels, list):
        raise ctx.err("[[levels]]", "must be an array of tables ([[levels]])")
    levels = tuple(parse_level(ctx, t, i) for i, t in enumerate(raw_levels))
    names = [lv.name for lv in levels]
    if len(set(names)) != len(names):
        raise ctx.err("[[levels]]", f"level names must be unique, got {names}")
    levels = resolve_junctions(ctx, levels, robot.sections)

    lengths = None
    if "lengths" in data:
        lengths = parse_lengths(ctx, data["lengths"], robot, root)

    reference = None
    if "reference" in data:
        t = ctx.keys(data["reference"], _REFERENCE_KEYS, "[reference]")
        if ("frame" in t) == ("frames" in t):
            raise ctx.err("[reference]", "needs exactly one of frame = N or frames = [first, last]")
        if "frame" in t:
            f = t["frame"]
            if not isinstance(f, int) or isinstance(f, bool):
                raise ctx.err("[reference] frame", f"must be an integer frame number, got {f!r}")
            first = last = f
        else:
            fr = t["frames"]
            if (not isinstance(fr, list) or len(fr) != 2
                    or not all(isinstance(v, int) and not isinstance(v, bool) for v in fr)
                    or fr[0] > fr[1]):
                raise ctx.err("[reference] frames", f"must be [first, last] frame numbers with "
                              f"first <= last, got {fr!r}")
            first, last = fr
        est = t.get("estimate", ["base", "tip"])
        if not isinstance(est, list) or not est or not all(e in ("base", "tip") for e in est):
            raise ctx.err("[reference] estimate", f"must list 'base' and/or 'tip', got {est!r}")
        for e in est:
            body = base if e == "base" else tip
            if body.source not in ("rigid_body", "cluster"):
                raise ctx.err("[reference] estimate", f"{e!r}: offsets are estimated for a "
                              f"cluster or a rigid_body source only ([{e}] uses {body.source})")
        reference = ReferenceConfig(first, last, tuple(dict.fromkeys(est)))

    t = ctx.keys(data.get("take", {}), _TAKE_KEYS, "[take]")
    mass = t.get("mass_g")
    if mass is not None and (not isinstance(mass, (int, float)) or isinstance(mass, bool)
                             or not np.isfinite(mass) or mass < 0):
        raise ctx.err("[take] mass_g", f"must be a number >= 0 (grams), got {mass!r}")
    take = TakeConfig(mass_g=None if mass is None else float(mass))
    simulator = data.get("simulator")
    if simulator is not None and not isinstance(simulator, dict):
        raise ctx.err("[simulator]", "must be a table")

    return Config(path=path, capture=capture, robot=robot, base=base, tip=tip, levels=levels,
                  lengths=lengths, reference=reference, take=take,
                  simulator=dict(simulator) if simulator is not None else None)


def load_config(path) -> Config:
    """Read and validate a TOML config file.

    Raises
    ------
    ConfigError
        For a missing file, TOML syntax errors (with line and column), unknown keys (listing the
        valid ones) and invalid values.
    """
    path = Path(path)
    return config_from_dict(read_toml(path, "config"), path)


def read_toml(path: Path, what: str = "config") -> dict:
    """Parse a TOML file (UTF-8, BOM allowed); ``ConfigError`` naming the file on any failure."""
    path = Path(path)
    try:
        text = path.read_bytes().decode("utf-8-sig")
    except FileNotFoundError:
        raise ConfigError(f"{path}: {what} file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: cannot read the {what}: {exc}") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path.name}: invalid TOML: {exc}") from None
