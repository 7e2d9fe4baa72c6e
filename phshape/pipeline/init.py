"""``phshape init``: draft a config for a new robot from one take (issue 22, item 10).

:func:`draft_config` reads a take (Motive CSV, C3D or phshape Parquet) and guesses what a user
would otherwise write by hand from docs/config.md:

- **Ends.** The candidates are the rigid bodies, else the marker clusters of 4 or more markers,
  else the groups of three markers (markers are grouped by their name: ``Subject:stem_t1`` ->
  ``stem``; measured markers of a rigid body, ``Body:Marker1``, belong to that body). The base is
  the candidate that moves least (median distance from its median position), the tip the one
  farthest from the base (median distance).
- **Levels.** Every other group of 3 or more markers (and every other rigid body), ordered by its
  median distance from the base. A group within 10 % of the arm's chord of an end rides with
  that end (the tube markers at the base or the tip); it is not a level, but its three markers
  give the end's backbone point and tangent (see below).
- **Sections and junctions.** A level whose name says ``junction`` (or ``joint``) ends a section;
  else the lengths table's columns (``L{k}_{a}``) give the number of sections and the junctions
  are the levels nearest to the section ends by median arc position (a guess).
- **Tangent axes.** The body axis (signed) nearest to the direction, in the body's frame, from
  the end towards its neighbour along the arm (base -> first level, last level -> tip; the
  other end when there are no levels): mean over frames.
- **Offsets and cluster layouts.** A rigid body with a group of three markers riding with it:
  the markers' centroid in the body frame is the backbone point (kept as ``offset_mm`` when it is
  1 mm or more from the pivot; closer than that, the pivot is taken as the backbone point). A
  marker cluster with such a group gets a ``cluster_layout_mm`` whose origin is that centroid,
  whose +z is the group's triangle normal (oriented along the arm) and whose +x puts the group's
  first marker at the first actuator angle; without one the cluster keeps the world's axes at its
  first full frame and ``offset_mm`` stays to confirm.
- **Section lengths.** The median, over frames, of the polyline base -> levels -> tip, summed per
  section (a chord: a little shorter than the arc).
- **Units.** The file's, else from the size of the chord (a guess).

What a take cannot say (actuator radii and angles, tube or tendon, the payload, the lengths
table's meaning, a junction's section index) is written with the value a user must confirm and
listed in :attr:`Draft.confirm`. The text is checked by loading it with
:func:`phshape.take.config.config_from_dict` and by the plausibility check of ``phshape inspect
--config`` (median base-to-tip distance against the drafted arm).

:func:`write_draft` publishes the text atomically and never replaces a file that ``init`` did not
write (its first line carries the SHA-256 of the rest, so an edited draft is refused too).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import os
import re
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10 (pyproject installs tomli there)
    import tomli as tomllib

from phshape.errors import InputError
from phshape.geometry.rigid import fit_cluster, layout_from_frames
from phshape.io import detect_format, read_take
from phshape.io.atomic import publish_mode
from phshape.pipeline.common import (
    PLAUSIBLE_FACTOR,
    reach_check,
    read_capture,
    read_lengths,
    resolve_takes,
)
from phshape.take.capture import MM_PER_UNIT, Capture
from phshape.take.config import config_from_dict
from phshape.take.poses import compute_poses, quat_to_matrix
from phshape.version import __version__

__all__ = ["Draft", "HEADER_PREFIX", "draft_config", "default_out", "is_own_draft",
           "write_draft"]

#: First line of every draft: ``# phshape init draft sha256=<hex of the rest of the file>``.
HEADER_PREFIX = "# phshape init draft sha256="

#: A group of markers whose centroid is within this share of the base-tip chord of an end rides
#: with that end (tube markers at the base or the tip), rather than tracking a level.
ATTACHED_SHARE = 0.10

#: An offset of the backbone point from a rigid body's pivot below this (mm) is not kept: the
#: pivot is taken as the backbone point (the centroid's noise and marker placement are of that
#: order).
MIN_OFFSET_MM = 1.0

_JUNCTION = re.compile(r"junction|joint", re.IGNORECASE)
_SEPARATED = re.compile(r"^(?P<stem>.+?)[_\-\s]+[A-Za-z]{0,2}\d+$")
_NUMBERED = re.compile(r"^(?P<stem>.*?\D)\d+$")
_TABLE_COLUMN = re.compile(r"^L(\d+)_(\d+)$")
_CBHA_COLUMNS = ("l1", "l2", "l3", "L1", "L2", "L3")
_AXES = ("+x", "-x", "+y", "-y", "+z", "-z")


@dataclass(frozen=True)
class Draft:
    """A drafted config and what the user must still confirm.

    Attributes
    ----------
    text : str
        The TOML, header line included (loadable by :func:`phshape.take.config.load_config`).
    confirm : tuple of str
        What the take could not say, one sentence each.
    reach : dict
        The plausibility check (as ``phshape inspect --json --config`` reports it): median
        base-to-tip distance, the drafted arm length, the unit, frames with a pose, the allowed
        factor, plausible.
    take : Path
        The take file read.
    roles : dict
        ``base``, ``tip`` (entity names), ``levels`` (base -> tip) and ``junctions`` (level
        names, section 1 first), as drafted.
    """

    text: str
    confirm: tuple[str, ...]
    reach: dict
    take: Path
    roles: dict = field(default_factory=dict)


@dataclass
class _Candidate:
    """Something that tracks a point of the arm: a rigid body or a group of markers."""

    name: str
    kind: str                          # "rigid_body" | "cluster" (4+ markers) | "markers" (3)
    members: tuple[str, ...] = ()
    point: np.ndarray | None = None    # (n, 3) mm, NaN where not tracked
    rotation: np.ndarray | None = None  # (n, 3, 3) body -> world (rigid bodies)
    measured: np.ndarray | None = None  # (n, k, 3) member markers (groups)

    @property
    def rank(self) -> int:
        return {"rigid_body": 0, "cluster": 1, "markers": 2}[self.kind]


# ---------------------------------------------------------------------------------------------
# Small helpers
# ---------------------------------------------------------------------------------------------
def _unit(v: np.ndarray) -> np.ndarray:
    with np.errstate(invalid="ignore", divide="ignore"):
        return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _nanmedian(values: np.ndarray) -> float:
    values = np.asarray(values, float)
    values = values[np.isfinite(values)]
    return float(np.median(values)) if values.size else float("nan")


def _median_distance(a: np.ndarray, b: np.ndarray) -> float:
    return _nanmedian(np.linalg.norm(a - b, axis=-1))


def _motion(p: np.ndarray) -> float:
    ok = np.all(np.isfinite(p), axis=1)
    if not ok.any():
        return float("inf")
    centre = np.median(p[ok], axis=0)
    return float(np.median(np.linalg.norm(p[ok] - centre, axis=1)))


def _nearest_axis(v: np.ndarray) -> tuple[str, float]:
    """The signed axis nearest to the unit vector ``v`` (3,) and the angle to it (degrees)."""
    i = int(np.argmax(np.abs(v)))
    axis = ("+" if v[i] >= 0 else "-") + "xyz"[i]
    return axis, float(np.degrees(np.arccos(np.clip(abs(v[i]), -1.0, 1.0))))


def _sureness(angle_deg: float) -> str:
    return "sure" if angle_deg < 15 else "likely" if angle_deg < 35 else "a guess"


def _num(v: float, digits: int = 1) -> str:
    r = round(float(v), digits)
    if r == 0:
        r = 0.0                                   # no "-0.0"
    return repr(r) if "." in repr(r) or "e" in repr(r) else f"{r}.0"


def _vec(values, digits: int = 1) -> str:
    return "[" + ", ".join(_num(v, digits) for v in values) + "]"


def _str(s: str) -> str:
    return json.dumps(s, ensure_ascii=False)      # a JSON string is a TOML basic string


def _names(names) -> str:
    return "[" + ", ".join(_str(n) for n in names) + "]"


def _first_finite(points: list[np.ndarray], default: np.ndarray) -> np.ndarray:
    out = default.copy()
    for p in reversed(points):
        ok = np.all(np.isfinite(p), axis=1)
        out[ok] = p[ok]
    return out


# ---------------------------------------------------------------------------------------------
# What the take holds
# ---------------------------------------------------------------------------------------------
def _stem(label: str) -> str:
    for rx in (_SEPARATED, _NUMBERED):
        m = rx.match(label)
        if m:
            return m.group("stem")
    return label


def _marker_groups(cap: Capture, bodies: set[str]) -> list[tuple[str, tuple[str, ...]]]:
    """(name, members) of the measured markers grouped by subject and stem, in file order.

    Markers named ``Body:...`` after a rigid body of the take are that body's own markers, and
    unlabeled markers belong to nothing: both are left out.
    """
    groups: dict[tuple[str, str], list[str]] = {}
    for name in cap.names("Marker"):
        subject, _, label = name.rpartition(":")
        if subject in bodies or name.lower().startswith("unlabeled") or \
                label.lower().startswith("unlabeled"):
            continue
        groups.setdefault((subject, _stem(label)), []).append(name)
    per_subject: dict[str, int] = {}
    for subject, _ in groups:
        per_subject[subject] = per_subject.get(subject, 0) + 1
    out = []
    for (subject, stem), members in groups.items():
        name = subject if subject and per_subject[subject] == 1 else stem
        out.append((name, tuple(members)))
    return out


def _candidates(cap: Capture) -> tuple[list[_Candidate], list[str]]:
    """The rigid bodies and marker groups of the take; and the markers left ungrouped."""
    out: list[_Candidate] = []
    bodies = cap.names("Rigid Body")
    for b in bodies:
        rot = quat_to_matrix(cap.quaternion("Rigid Body", b))
        out.append(_Candidate(b, "rigid_body", point=cap.position("Rigid Body", b),
                              rotation=rot))
    lone: list[str] = []
    used = {c.name for c in out}
    for name, members in _marker_groups(cap, set(bodies)):
        if len(members) < 3:
            lone += members
            continue
        measured = np.stack([cap.position("Marker", m) for m in members], axis=1)
        label = name
        k = 2
        while label in used:
            label = f"{name}_{k}"
            k += 1
        used.add(label)
        out.append(_Candidate(label, "cluster" if len(members) > 3 else "markers", members,
                              point=measured.mean(axis=1), measured=measured))
    return out, lone


def _lengths_table(folder: Path) -> tuple[Path, list[str]] | None:
    """The lengths table beside the take and its column names, if there is one."""
    for nm in ("lengths.csv", "lengths.parquet"):
        p = folder / nm
        if not p.is_file():
            continue
        try:
            with open(p, "rb") as fh:
                head = fh.read(4)
            if head == b"PAR1":
                import pyarrow.parquet as pq

                cols = list(pq.read_schema(p).names)
            else:
                with open(p, encoding="utf-8-sig") as fh:
                    cols = [c.strip() for c in fh.readline().split(",")]
        except (OSError, UnicodeDecodeError, ValueError):
            return None
        return p, cols
    return None


def _table_layout(cols: list[str]) -> tuple[int, tuple[int, ...], bool] | None:
    """(sections, actuators per section, cbha names) the lengths table's columns imply."""
    if "frame" not in cols:
        return None
    if all(c in cols for c in _CBHA_COLUMNS):
        return 2, (3, 3), True
    found: dict[int, set[int]] = {}
    for c in cols:
        m = _TABLE_COLUMN.match(c)
        if m:
            found.setdefault(int(m.group(1)), set()).add(int(m.group(2)))
    if not found:
        return None
    n = max(found)
    counts = []
    for k in range(1, n + 1):
        a = found.get(k, set())
        if not a or a != set(range(1, max(a) + 1)) or max(a) < 3:
            return None
        counts.append(max(a))
    return n, tuple(counts), False


# ---------------------------------------------------------------------------------------------
# Guesses
# ---------------------------------------------------------------------------------------------
def _ends(cands: list[_Candidate]) -> tuple[_Candidate, _Candidate, str, str]:
    """Base (moves least) and tip (farthest from the base) among the best-ranked candidates."""
    pool: list[_Candidate] = []
    for rank in range(3):
        pool += [c for c in cands if c.rank == rank]
        if len(pool) >= 2:
            break
    if len(pool) < 2:
        n_rb = sum(c.kind == "rigid_body" for c in cands)
        raise InputError(f"the take holds {n_rb} rigid bod{'y' if n_rb == 1 else 'ies'} and "
                         f"{len(cands) - n_rb} groups of 3 or more markers: phshape init needs "
                         "two (a base and a tip) to draft a config (markers are grouped by "
                         "name: Arm:base_t1, Arm:base_t2, ... make the group 'base'; unlabeled "
                         "markers and a rigid body's own markers are not used).")
    motion = {c.name: _motion(c.point) for c in pool}
    order = sorted(pool, key=lambda c: motion[c.name])
    base = order[0]
    second = motion[order[1].name]
    sure = "sure" if motion[base.name] < 0.25 * second or motion[base.name] < 1.0 else "a guess"
    base_how = (f"the {_kind(base)} that moves least: median {motion[base.name]:.2f} mm from "
                f"its median position (next: {order[1].name!r}, {second:.1f} mm); {sure}")
    dist = {c.name: _median_distance(c.point, base.point) for c in pool if c is not base}
    tip = max((c for c in pool if c is not base), key=lambda c: dist[c.name])
    others = sorted((d for nm, d in dist.items() if nm != tip.name), reverse=True)
    tip_sure = "sure" if not others or others[0] < 0.8 * dist[tip.name] else "a guess"
    tip_how = (f"the {_kind(tip)} farthest from the base: median {dist[tip.name]:.1f} mm"
               + (f" (next: {others[0]:.1f} mm)" if others else "") + f"; {tip_sure}")
    return base, tip, base_how, tip_how


def _kind(c: _Candidate) -> str:
    return {"rigid_body": "rigid body", "cluster": "marker cluster",
            "markers": "group of three markers"}[c.kind]


@dataclass
class _EndGuess:
    lines: list[str]
    confirm: list[str]


def _group_frame(m: np.ndarray, toward: np.ndarray):
    """Centroid, unit triangle normal oriented along ``toward`` and unit direction to the first
    marker of a three-marker group ``m`` (n, 3, 3)."""
    c = m.mean(axis=1)
    nrm = _unit(np.cross(m[:, 1] - m[:, 0], m[:, 2] - m[:, 0]))
    flip = np.einsum("ni,ni->n", nrm, toward) < 0
    nrm[flip] *= -1.0
    return c, nrm, _unit(m[:, 0] - c)


def _rigid_end(end: str, c: _Candidate, toward: np.ndarray,
               companion: _Candidate | None) -> _EndGuess:
    rot = c.rotation
    local = _unit(np.einsum("nji,nj->ni", rot, toward))
    ok = np.all(np.isfinite(local), axis=1)
    if not ok.any():
        raise InputError(f"rigid body {c.name!r} ({end}) is never tracked with its neighbour.")
    mean = _unit(local[ok].mean(axis=0))
    axis, angle = _nearest_axis(mean)
    lines = [f"rigid_body = {_str(c.name)}",
             f"tangent_axis = {_str(axis)}  # body axis nearest to the direction along the arm "
             f"({angle:.0f} deg from it, mean of {int(ok.sum())} frames); {_sureness(angle)}"]
    confirm = []
    if _sureness(angle) != "sure":
        confirm.append(f"[{end}] tangent_axis = {axis!r}: the body axis along the backbone is "
                       f"{angle:.0f} deg from the direction along the arm")
    x_axis = "+y" if axis[1] == "x" else "+x"
    x_how = ("the body's own x, the config's default" if x_axis == "+x" else
             "the body's y: its x is the tangent")
    offset = np.zeros(3)
    off_how = "the pivot taken as the backbone point"
    if companion is not None:
        cen = companion.measured.mean(axis=1)
        d_local = np.einsum("nji,nj->ni", rot, cen - c.point)
        keep = np.all(np.isfinite(d_local), axis=1)
        if keep.any():
            est = np.median(d_local[keep], axis=0)
            if np.linalg.norm(est) >= MIN_OFFSET_MM:
                offset = est
                off_how = (f"the centroid of {', '.join(companion.members)} in the body frame "
                           "(median)")
            else:
                off_how = (f"the centroid of {', '.join(companion.members)} is "
                           f"{np.linalg.norm(est):.2f} mm from the pivot: the pivot is the "
                           "backbone point")
    else:
        confirm.append(f"[{end}] offset_mm: the backbone point relative to the rigid body's "
                       "pivot (no markers ride with it to tell; or use [reference])")
    lines.append(f"x_axis = {_str(x_axis)}        # {x_how}; confirm")
    lines.append(f"offset_mm = {_vec(offset)}  # {off_how}")
    confirm.append(f"[{end}] x_axis = {x_axis!r} ({x_how})")
    return _EndGuess(lines, confirm)


def _x_from_first_marker(first_local: np.ndarray, z: np.ndarray,
                         first_angle: float) -> np.ndarray | None:
    """The x axis that puts the direction ``first_local`` (n, 3) at ``first_angle`` degrees
    around ``z`` (the convention of ``tube_angles_deg``: angles in the x-y plane from x)."""
    u = first_local.mean(axis=0)
    u = u - np.dot(u, z) * z
    if not np.linalg.norm(u) > 1e-9:
        return None
    u = u / np.linalg.norm(u)
    a = math.radians(first_angle)
    return math.cos(a) * u - math.sin(a) * np.cross(z, u)


def _cluster_end(end: str, c: _Candidate, toward: np.ndarray, companion: _Candidate | None,
                 first_angle: float) -> _EndGuess:
    measured = c.measured
    try:
        layout0 = layout_from_frames(measured)
    except ValueError:
        raise InputError(f"marker cluster {c.name!r} ({end}): no frame has all its markers, so "
                         "no layout can be drafted.") from None
    fit = fit_cluster(layout0, measured)
    rot, pos = fit.rotation, fit.position
    members = _names(c.members)
    if companion is not None:
        cen, nrm, first = _group_frame(companion.measured, toward)
        c_l = np.einsum("nji,nj->ni", rot, cen - pos)
        n_l = np.einsum("nji,nj->ni", rot, nrm)
        f_l = np.einsum("nji,nj->ni", rot, first)
        ok = np.all(np.isfinite(c_l) & np.isfinite(n_l) & np.isfinite(f_l), axis=1)
        if ok.sum() >= 1:
            origin = np.median(c_l[ok], axis=0)
            z = _unit(n_l[ok].mean(axis=0))
            x = _x_from_first_marker(f_l[ok], z, first_angle)
            if x is not None:
                x = _unit(x - np.dot(x, z) * z)
                y = np.cross(z, x)
                q = np.stack([x, y, z], axis=1)
                layout = (layout0 - origin) @ q
                spread = float(np.degrees(np.arccos(np.clip(
                    np.einsum("ni,i->n", n_l[ok], z), -1, 1))).mean())
                rows = ", ".join(_vec(r, 2) for r in layout)
                lines = [f"cluster = {members}",
                         f"# the layout's origin is the centroid of {', '.join(companion.members)}"
                         f" (the backbone point), +z their triangle normal along the arm (mean "
                         f"of {int(ok.sum())} frames, {spread:.1f} deg spread), +x puts "
                         f"{companion.members[0]!r} at {first_angle:g} deg (the first actuator "
                         "angle); likely",
                         f"cluster_layout_mm = [{rows}]",
                         'tangent_axis = "+z"',
                         'x_axis = "+x"',
                         "offset_mm = [0.0, 0.0, 0.0]"]
                return _EndGuess(lines, [
                    f"[{end}] cluster_layout_mm: drafted from the markers "
                    f"{', '.join(companion.members)} (their centroid is taken as the backbone "
                    f"point, and x so that {companion.members[0]!r} is at {first_angle:g} deg); "
                    "a CAD layout is better if you have one"])
    local = _unit(np.einsum("nji,nj->ni", rot, toward))
    ok = np.all(np.isfinite(local), axis=1)
    if not ok.any():
        raise InputError(f"marker cluster {c.name!r} ({end}) is never tracked with its "
                         "neighbour.")
    axis, angle = _nearest_axis(_unit(local[ok].mean(axis=0)))
    x_axis = "+y" if axis[1] == "x" else "+x"
    lines = [f"cluster = {members}",
             "# no cluster_layout_mm: the body frame is the world's axes at the first frame "
             "with every cluster marker, its origin their centroid",
             f"tangent_axis = {_str(axis)}  # axis nearest to the direction along the arm "
             f"({angle:.0f} deg from it); {_sureness(angle)}",
             f"x_axis = {_str(x_axis)}        # confirm",
             "offset_mm = [0.0, 0.0, 0.0]  # the markers' centroid; confirm: the backbone point "
             "relative to it"]
    return _EndGuess(lines, [
        f"[{end}] offset_mm: the backbone point relative to the centroid of {members}",
        f"[{end}] tangent_axis = {axis!r} ({angle:.0f} deg from the direction along the arm) "
        f"and x_axis = {x_axis!r}; a cluster_layout_mm from a CAD drawing is better"])


def _markers_end(end: str, c: _Candidate) -> _EndGuess:
    return _EndGuess([f"markers = {_names(c.members)}  # three markers around the backbone: "
                      "the centroid is the point, the triangle normal the tangent"], [])


# ---------------------------------------------------------------------------------------------
# The use case
# ---------------------------------------------------------------------------------------------
def default_out(take: Path) -> Path:
    """Where ``phshape init`` writes by default: ``config.toml`` beside the take file (the
    config every command reads when no ``--config`` is given)."""
    path = _take_file(Path(take))
    return path.parent / "config.toml"


def _take_file(path: Path) -> Path:
    if path.is_dir():
        found = resolve_takes([path])
        if len(found) > 1:
            raise InputError(f"{path}: the folder holds {len(found)} takes "
                             f"({', '.join(p.name for p in found[:5])}"
                             f"{', ...' if len(found) > 5 else ''}); give one file.")
        return found[0]
    return path


def _units(cap: Capture, length_units: str | None, raw_chord: float) -> tuple[str, str, bool]:
    """(config value, comment, sure) of ``[capture] length_units``."""
    fmt = detect_format(Path(cap.source))
    said = "POINT:UNITS" if fmt == "c3d" else "the file's Length Units"
    if length_units:
        return length_units, f"as given on the command line (--length-units); {said} " \
            f"{'says ' + cap.length_units if cap.length_units else 'is absent'}", True
    if cap.length_units:
        return "auto", f"{said} says {cap.length_units}", True
    # An arm is some 50 mm to 3 m long: guess the unit from the chord's size in file units.
    guess = "m" if raw_chord < 5 else "cm" if raw_chord < 50 else "mm"
    return guess, (f"the file does not say: a median base-tip distance of {raw_chord:.3g} file "
                   f"units reads as {raw_chord * MM_PER_UNIT[guess]:.0f} mm in {guess}; a guess"), \
        False


def draft_config(take, *, length_units: str | None = None, out: Path | None = None) -> Draft:
    """Draft a config for ``take`` (a take file, or a folder holding one).

    Parameters
    ----------
    take : str or Path
    length_units : {"m", "cm", "mm"} or None
        The file's unit when it does not say (as ``--length-units``).
    out : Path or None
        Where the config will be written (relative paths in it, the lengths table, are relative
        to its folder); default :func:`default_out`.

    Returns
    -------
    Draft

    Raises
    ------
    InputError
        The take cannot be read, or holds no base and tip to draft from.
    """
    path = _take_file(Path(take))
    out = Path(out) if out is not None else path.parent / "config.toml"
    cap = read_take(path, length_units=length_units)
    if cap.n_frames == 0:
        raise InputError(f"{path}: the take has no frames: nothing to draft a config from.")
    file_units = cap.length_units
    raw = cap.with_length_units(file_units or "mm")
    cands, lone = _candidates(raw)
    base, tip, base_how, tip_how = _ends(cands)
    raw_chord = _median_distance(tip.point, base.point) / MM_PER_UNIT[file_units or "mm"]
    units_value, units_how, units_sure = _units(cap, length_units, raw_chord)
    scale = 1.0 if file_units else MM_PER_UNIT[units_value] / MM_PER_UNIT["mm"]
    if scale != 1.0:
        for c in cands:
            c.point = c.point * scale
            if c.measured is not None:
                c.measured = c.measured * scale
    chord = _median_distance(tip.point, base.point)

    # levels and the groups riding with an end
    companions: dict[str, _Candidate] = {}
    levels: list[tuple[float, _Candidate]] = []
    for c in cands:
        if c is base or c is tip:
            continue
        d_b, d_t = _median_distance(c.point, base.point), _median_distance(c.point, tip.point)
        near = "base" if d_b <= d_t else "tip"
        if min(d_b, d_t) < ATTACHED_SHARE * chord:
            if c.kind == "markers" and near not in companions:
                companions[near] = c
            continue
        levels.append((d_b, c))
    levels.sort(key=lambda t: t[0])
    level_c = [c for _, c in levels]

    confirm: list[str] = []
    table = _lengths_table(path.parent)
    if table is not None and out.parent.resolve() != path.parent.resolve():
        confirm.append(f"[lengths]: {table[0].name} is beside the take, but this config is "
                       "written elsewhere, so it names no lengths table (a take's table is the "
                       "one beside it; add [lengths] if this config is for that take only)")
        table = None
    layout = _table_layout(table[1]) if table else None

    # sections and junctions
    named = [i for i, c in enumerate(level_c) if _JUNCTION.search(c.name)]
    junction_how = "its name says so"
    if named:
        sections = len(named) + 1
        sections_how = f"one more than the junction levels ({len(named)})"
        if layout and layout[0] != sections:
            confirm.append(f"[robot] sections = {sections} from the junction levels, but the "
                           f"lengths table's columns say {layout[0]}")
    elif layout and layout[0] > 1 and len(level_c) >= layout[0] - 1:
        sections = layout[0]
        sections_how = "the lengths table's columns"
        named = _junctions_by_position(base, tip, level_c, sections)
        junction_how = "the level nearest to the section end by median arc position; a guess"
    else:
        sections = 1
        sections_how = "no level is named junction and no lengths table says otherwise"
        named = []
    if sections > 1 and named:
        confirm.append("[[levels]] role/section: which levels end which section ("
                       + ", ".join(f"{level_c[j].name!r} ends section {k + 1}"
                                   for k, j in enumerate(named)) + f"; {junction_how})")
    else:
        confirm.append(f"[robot] sections = {sections} ({sections_how})")

    # section lengths: median chord of each segment of base -> levels -> tip
    pts = [base.point, *[c.point for c in level_c], tip.point]
    seg = [_median_distance(pts[i + 1], pts[i]) for i in range(len(pts) - 1)]
    ends_at = [j + 1 for j in named] + [len(pts) - 1]
    lengths, start = [], 0
    for e in ends_at:
        lengths.append(float(np.nansum(seg[start:e])))
        start = e
    if not all(v > 0 for v in lengths):
        raise InputError(f"{path}: the drafted section lengths are not positive ({lengths}); "
                         "the take's base and tip do not move apart.")

    # actuators: counts from the table, radii from the tube markers, angles evenly spaced
    if layout and layout[0] == sections:
        n_act, cbha = layout[1], layout[2]
        act_how = "the lengths table's columns"
    else:
        n_act, cbha = (3,) * sections, False
        act_how = "3 per section (no lengths table says otherwise)"
    angle_lists = [_even_angles(m) for m in n_act]
    ring = [c for c in [companions.get("base"), *level_c, companions.get("tip")]
            if c is not None and c.kind == "markers"]
    if ring:
        r_base = _nanmedian(np.linalg.norm(ring[0].measured - ring[0].point[:, None], axis=2))
        r_tip = _nanmedian(np.linalg.norm(ring[-1].measured - ring[-1].point[:, None], axis=2))
        radius, radius_how = (r_base, r_tip), (
            f"the distance of the markers {ring[0].name!r} and {ring[-1].name!r} from their "
            "centroid (markers on the actuators sit a little farther out than their axes)")
    else:
        radius, radius_how = (10.0, 10.0), "a placeholder"
    first_angles = (angle_lists[0][0], angle_lists[-1][0])

    # the ends
    lv_pts = [c.point for c in level_c]
    toward_base = _first_finite(lv_pts, tip.point) - base.point
    toward_tip = tip.point - _first_finite(lv_pts[::-1], base.point)
    end_guess = {}
    for end, c, toward, a in (("base", base, toward_base, first_angles[0]),
                              ("tip", tip, toward_tip, first_angles[1])):
        comp = companions.get(end)
        if c.kind == "rigid_body":
            end_guess[end] = _rigid_end(end, c, toward, comp)
        elif c.kind == "cluster":
            end_guess[end] = _cluster_end(end, c, toward, comp, a)
        else:
            end_guess[end] = _markers_end(end, c)

    # the text
    n_frames = cap.n_frames
    fmt = detect_format(path)
    up_axis, up_how = _up_axis(base, toward_base)
    lines = [
        f"# Drafted by `phshape init` {__version__} from {path.name} ({n_frames} frames). "
        "Format: docs/config.md.",
        "# Every guessed value says how it was guessed and how sure; phshape init prints what "
        "to confirm.",
        "# Once you edit this file, `phshape init --overwrite` will not replace it.",
        "",
        "[capture]",
        f"length_units = {_str(units_value)}  # {units_how}",
        f"up_axis = {_str(up_axis)}  # {up_how}; informational, for figures",
    ]
    if fmt != "c3d" and any(k.property == "Rotation" for k in cap.columns):
        rot_how = "the file's Rotation Type" if not cap.extra.get("rotation_type_assumed") \
            else "Motive's XYZ (the file has Euler columns but no Rotation Type)"
        lines.append(f'rotation_type = "auto"  # {rot_how}: {cap.rotation_type}')
    subject = next((m.rpartition(":")[0] for c in level_c for m in c.members
                    if m.rpartition(":")[0]), "") or cap.take_name or path.parent.name or "robot"
    lines += [
        "",
        "[robot]",
        f"name = {_str(subject)}  # a label for reports",
        f"sections = {sections}  # {sections_how}",
        f"section_lengths_mm = {_vec(lengths)}  # median chord of base -> levels -> tip per "
        "section (an arc is a little longer); likely",
        'actuator = "tube"  # CONFIRM: "tube" (bellows) or "tendon"; the take cannot say',
        f"tube_radius_mm = {_vec(radius)}  # CONFIRM: [base, tip] actuator offset from the "
        f"backbone; guessed from {radius_how}",
        ("tube_angles_deg = " + (_vec(angle_lists[0], 1) if len(set(map(tuple, angle_lists))) == 1
                                 else "[" + ", ".join(_vec(a, 1) for a in angle_lists) + "]")
         + f"  # CONFIRM: actuator angles around the backbone from x ({act_how}, evenly spaced)"),
    ]
    confirm.append(f"[robot] actuator, tube_radius_mm {_vec(radius)} and tube_angles_deg "
                   "(the take cannot say; evenly spaced angles and radii from the marker rings "
                   "are placeholders)")
    for end, how in (("base", base_how), ("tip", tip_how)):
        lines += ["", f"[{end}]", f"# {how}", *end_guess[end].lines]
        confirm += end_guess[end].confirm
    for i, c in enumerate(level_c):
        d = levels[i][0]
        lines += ["", "[[levels]]", f"name = {_str(c.name)}  # median {d:.1f} mm from the base"]
        if c.kind == "rigid_body":
            lines.append(f"rigid_body = {_str(c.name)}")
            confirm.append(f"[[levels]] {c.name!r}: offset_mm of the backbone point from the "
                           "rigid body's pivot (0 drafted)")
        elif c.kind == "cluster":
            lines.append(f"cluster = {_names(c.members)}")
            confirm.append(f"[[levels]] {c.name!r}: a cluster's point is the markers' centroid "
                           "at the first full frame unless you give cluster_layout_mm/offset_mm")
        else:
            lines.append(f"markers = {_names(c.members)}")
        if i in named:
            k = named.index(i) + 1
            lines.append('role = "junction"')
            lines.append(f"section = {k}  # CONFIRM: the section this junction ends "
                         f"({junction_how})")
    if table is not None:
        rel = table[0].name
        if layout and layout[0] == sections and layout[1] == n_act:
            lines += ["", "[lengths]",
                      f"file = {_str(rel)}  # beside the take; CONFIRM: actuator lengths in mm, "
                      "base to the end of each section"]
            if cbha:
                lines += ['total = ["L1", "L2", "L3"]', 'section1 = ["l1", "l2", "l3"]']
            confirm.append(f"[lengths] {rel}: its columns read as actuator lengths in mm "
                           "(docs/config.md, [lengths])")
        else:
            lines += ["", f"# [lengths]: {rel} is beside the take, but its columns "
                      f"({', '.join(table[1][:8])}) are not the documented names for this arm; "
                      "see docs/config.md",
                      "# [lengths]", f"# file = {_str(rel)}", "# columns = [...]"]
            confirm.append(f"[lengths]: {rel} is beside the take but its columns are not "
                           "L{k}_{a}: name them with columns = [...]")
    lines += ["", "# [take]", "# mass_g = 0.0  # CONFIRM: the tip payload in grams, if any"]
    confirm.append("[take] mass_g: the payload at the tip (left out)")
    subjects = sorted({m.rpartition(":")[0] for c in cands for m in c.members
                       if m.rpartition(":")[0]} - {base.name, tip.name})
    if len(subjects) > 1:
        confirm.append(f"the markers belong to {len(subjects)} subjects ({', '.join(subjects[:6])}"
                       "): phshape init drafts one arm; a chain of arms is described in "
                       "docs/chain.md")
    if lone:
        confirm.append(f"{len(lone)} markers belong to no group of 3 or more and are not used: "
                       + ", ".join(lone[:8]) + (", ..." if len(lone) > 8 else ""))
    if not units_sure:
        confirm.insert(0, f"[capture] length_units = {units_value!r}: {units_how}")

    body = "\n".join(lines) + "\n"
    text = f"{HEADER_PREFIX}{hashlib.sha256(body.encode('utf-8')).hexdigest()}\n{body}"
    cfg = config_from_dict(tomllib.loads(text), out)
    reach = _plausibility(path, cfg)
    roles = {"base": base.name, "tip": tip.name, "levels": [c.name for c in level_c],
             "junctions": [level_c[j].name for j in named]}
    return Draft(text, tuple(confirm), reach, path, roles)


def _junctions_by_position(base, tip, level_c, sections: int) -> list[int]:
    """The level nearest to each section end k / sections by median arc position."""
    pts = [base.point, *[c.point for c in level_c], tip.point]
    seg = np.array([_median_distance(pts[i + 1], pts[i]) for i in range(len(pts) - 1)])
    s = np.cumsum(seg)[:-1] / seg.sum()
    out: list[int] = []
    for k in range(1, sections):
        free = [i for i in range(len(level_c)) if i not in out and (not out or i > out[-1])]
        if not free:
            break
        out.append(min(free, key=lambda i: abs(s[i] - k / sections)))
    return out


def _even_angles(m: int) -> list[float]:
    start = 90.0 if m == 3 else 0.0               # 3 actuators: the config's default angles
    return [(start + 360.0 * a / m) % 360.0 for a in range(m)]


def _up_axis(base: _Candidate, toward: np.ndarray) -> tuple[str, str]:
    d = _unit(np.nanmean(_unit(toward), axis=0))
    if not np.all(np.isfinite(d)):
        return "y", "Motive's default"
    i = int(np.argmax(np.abs(d)))
    if i == 0:
        return "y", "the arm runs along world x: Motive's default Y-up kept; a guess"
    return "yz"[i - 1], (f"the arm leaves the base along world {'yz'[i - 1]}: a guess (an arm "
                         "usually stands up or hangs down)")


def _plausibility(path: Path, cfg) -> dict:
    """What ``phshape inspect --config`` adds: the median base-to-tip distance vs the arm."""
    cap = read_capture(path, cfg)
    poses = compute_poses(cap, cfg, read_lengths(cfg))
    rc = reach_check(poses, cfg, cap.length_units)
    return {"median_base_tip_mm": rc.median_mm, "configured_length_mm": rc.configured_mm,
            "length_units": rc.units, "frames_with_pose": rc.n_frames,
            "allowed_factor": PLAUSIBLE_FACTOR, "plausible": rc.plausible}


# ---------------------------------------------------------------------------------------------
# Writing
# ---------------------------------------------------------------------------------------------
def is_own_draft(path: Path) -> bool:
    """True when ``path`` is a draft ``phshape init`` wrote and nobody edited since: its first
    line is the header and the SHA-256 in it is that of the rest of the file."""
    try:
        data = Path(path).read_bytes()
    except OSError:
        return False
    head, sep, rest = data.partition(b"\n")
    prefix = HEADER_PREFIX.encode()
    if not sep or not head.startswith(prefix):
        return False
    return head[len(prefix):].strip().decode("ascii", "replace") == \
        hashlib.sha256(rest).hexdigest()


def write_draft(path: Path, text: str, *, overwrite: bool = False) -> Path:
    """Write ``text`` to ``path`` atomically, never over a file ``phshape init`` did not write.

    An existing ``path`` is replaced only with ``overwrite`` and when :func:`is_own_draft`
    (an unedited draft); anything else is refused and left as it was. Without ``overwrite``
    the file is published with a no-replace step (a hard link), so a file that appears at
    ``path`` meanwhile is not replaced either.

    Raises
    ------
    InputError
        ``path`` exists and may not be replaced (or appeared meanwhile).
    """
    path = Path(path)
    if path.is_dir():
        raise InputError(f"{path}: is a folder; give a file name (e.g. {path / 'config.toml'}).")
    if path.exists() or path.is_symlink():
        _refuse_unless_own(path, overwrite)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    tmp = Path(name)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(text.encode("utf-8"))
            fh.flush()
            os.fsync(fh.fileno())
        publish_mode(tmp)
        if overwrite and (path.exists() or path.is_symlink()):
            _refuse_unless_own(path, overwrite)     # checked again just before replacing
            os.replace(tmp, path)
        else:
            _publish_new(tmp, path)
    finally:
        with contextlib.suppress(OSError):
            tmp.unlink()
    return path


def _refuse_unless_own(path: Path, overwrite: bool) -> None:
    if not overwrite:
        raise InputError(f"{path}: exists; nothing written. Give another --out (or --out - to "
                         "print the draft), or --overwrite to replace a draft phshape init "
                         "wrote.")
    if path.is_symlink() or not path.is_file() or not is_own_draft(path):
        why = ("it was edited since phshape init wrote it (its checksum differs)"
               if _has_header(path) else "phshape init did not write it")
        raise InputError(f"{path}: not replaced: {why}; nothing written. Move it away or give "
                         "another --out.")


def _has_header(path: Path) -> bool:
    try:
        with open(path, "rb") as fh:
            return fh.readline().startswith(HEADER_PREFIX.encode())
    except OSError:
        return False


def _publish_new(tmp: Path, path: Path) -> None:
    """Rename ``tmp`` onto ``path`` only if ``path`` does not exist (no-replace)."""
    try:
        os.link(tmp, path)
    except FileExistsError:
        raise InputError(f"{path}: appeared while the draft was written; nothing replaced. "
                         "Give another --out.") from None
    except OSError:
        # a file system without hard links: claim the name exclusively, then replace our claim
        try:
            os.close(os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666))
        except FileExistsError:
            raise InputError(f"{path}: appeared while the draft was written; nothing "
                             "replaced. Give another --out.") from None
        os.replace(tmp, path)
