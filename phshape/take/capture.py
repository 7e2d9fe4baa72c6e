"""The in-memory take: what a Motive export holds, independent of the file format.

A :class:`Capture` keeps every data column of the file exactly as read (``data``, in the file's
length unit, NaN for an empty cell) with its full identity (:class:`ColumnKey`), plus the line-1
metadata. Accessors return per-frame arrays in millimetres; they need the length unit, which comes
from the file or from the config (:meth:`Capture.with_length_units`).

Shapes: ``frame`` and ``time`` ``(n_frames,)``; positions ``(n_frames, 3)`` in mm; quaternions
``(n_frames, 4)`` scalar-last (x, y, z, w) as Motive and scipy store them.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from functools import cached_property

import numpy as np

from phshape.errors import InputError

#: Millimetres per unit, for the unit codes used in configs and in Motive's ``Length Units``.
MM_PER_UNIT = {"m": 1000.0, "cm": 10.0, "mm": 1.0}
MOTIVE_UNIT_NAMES = {"Meters": "m", "Centimeters": "cm", "Millimeters": "mm"}


@dataclass(frozen=True)
class ColumnKey:
    """Identity of one data column: (type, name, property, axis), plus ID and parent."""

    type: str
    name: str
    property: str
    axis: str
    id: str = ""
    parent: str = ""

    @property
    def entity(self) -> tuple[str, str]:
        """The (type, name) pair that groups an entity's columns."""
        return (self.type, self.name)


@dataclass(frozen=True, eq=False)
class Capture:
    """A take read from a Motive CSV export or a phshape Parquet file.

    Attributes
    ----------
    source : str
        Path of the file read (for messages).
    metadata : dict
        Line-1 key/value pairs exactly as written (``Format Version``, ``Take Name``, ...).
    frame : ndarray, shape (n_frames,), int64
        Motive frame numbers as exported (not re-indexed).
    time : ndarray, shape (n_frames,)
        ``Time (Seconds)`` as written in the file.
    columns : tuple of ColumnKey, length n_columns
    data : ndarray, shape (n_frames, n_columns)
        Raw values in the file's unit (degrees for Euler angles); NaN where the cell was empty.
    length_units : {"m", "cm", "mm"} or None
        From ``Length Units`` in the file, or set from the config; None if unknown.
    rotation_type : str
        ``Quaternion`` or an Euler order such as ``XYZ``.
    timecode : ndarray of str or None
        The optional 1.24+ TimeCode column.
    """

    source: str
    metadata: dict
    frame: np.ndarray
    time: np.ndarray
    columns: tuple
    data: np.ndarray
    length_units: str | None
    rotation_type: str = "Quaternion"
    timecode: np.ndarray | None = None
    extra: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        frame = np.asarray(self.frame)
        data = np.asarray(self.data)
        if frame.ndim != 1:
            raise InputError(f"`frame` must have shape (n_frames,), got {frame.shape}.")
        if data.ndim != 2 or data.shape != (frame.shape[0], len(self.columns)):
            raise InputError(
                f"`data` must have shape ({frame.shape[0]}, {len(self.columns)}), got {data.shape}."
            )
        if np.shape(self.time) != frame.shape:
            raise InputError(f"`time` must have shape {frame.shape}, got {np.shape(self.time)}.")
        if self.length_units is not None and self.length_units not in MM_PER_UNIT:
            raise InputError(f"length unit must be one of m, cm, mm; got {self.length_units!r}")

    # ---- basic facts -------------------------------------------------------------------
    @property
    def n_frames(self) -> int:
        return int(self.frame.shape[0])

    @property
    def format_version(self) -> str:
        return str(self.metadata.get("Format Version", ""))

    @property
    def take_name(self) -> str:
        return str(self.metadata.get("Take Name", ""))

    @property
    def export_frame_rate(self) -> float | None:
        value = self.metadata.get("Export Frame Rate")
        try:
            return float(value) if value not in (None, "") else None
        except ValueError:
            return None

    @property
    def capture_frame_rate(self) -> float | None:
        value = self.metadata.get("Capture Frame Rate")
        try:
            return float(value) if value not in (None, "") else None
        except ValueError:
            return None

    @property
    def capture_start_time(self):
        """``Capture Start Time`` as a :class:`datetime.datetime`, or None if absent/unparsable.

        Motive writes ``2020-08-03 11.05.00.387 AM`` (dotted time) with a localised or missing
        AM/PM marker (``P.M.``, ``下午``, ``""``); the raw text stays in ``metadata``.
        """
        import datetime as dt
        import re

        text = str(self.metadata.get("Capture Start Time", "")).strip()
        m = re.fullmatch(r"(\d{4})-(\d{2})-(\d{2})[ T](\d{1,2})[.:](\d{2})[.:](\d{2})"
                         r"(?:[.:](\d{1,6}))?\s*(.*)", text)
        if not m:
            return None
        year, month, day, hour, minute, sec = (int(v) for v in m.groups()[:6])
        micro = int((m.group(7) or "0").ljust(6, "0"))
        marker = m.group(8).replace(".", "").replace(" ", "").upper()
        if marker in ("PM", "下午", "오후") and hour < 12:
            hour += 12
        elif marker in ("AM", "上午", "오전") and hour == 12:
            hour = 0
        elif marker not in ("", "AM", "PM", "上午", "下午", "오전", "오후"):
            return None
        try:
            return dt.datetime(year, month, day, hour, minute, sec, micro)
        except ValueError:
            return None

    def entities(self, type: str | None = None) -> list[tuple[str, str]]:
        """The (type, name) entities in column order, optionally of one type."""
        seen: dict[tuple[str, str], None] = {}
        for key in self.columns:
            if type is None or key.type == type:
                seen.setdefault(key.entity, None)
        return list(seen)

    def names(self, type: str) -> list[str]:
        """Names of the entities of one type (``Rigid Body``, ``Marker``, ...)."""
        return [name for _, name in self.entities(type)]

    # ---- units -------------------------------------------------------------------------
    def with_length_units(self, units: str) -> Capture:
        """A copy whose length unit is ``units`` (``m``, ``cm`` or ``mm``)."""
        if units not in MM_PER_UNIT:
            raise InputError(f"length unit must be one of m, cm, mm; got {units!r}")
        return replace(self, length_units=units)

    @property
    def mm_per_unit(self) -> float:
        if self.length_units is None:
            raise InputError(
                f"{self.source}: the file does not say its length unit (no 'Length Units' in "
                "line 1); set [capture] length_units = \"m\", \"cm\" or \"mm\" in the config."
            )
        return MM_PER_UNIT[self.length_units]

    # ---- column access -----------------------------------------------------------------
    @cached_property
    def _index(self) -> dict[tuple[str, str, str, str], int]:
        index: dict[tuple[str, str, str, str], int] = {}
        for i, key in enumerate(self.columns):
            index.setdefault((key.type, key.name, key.property, key.axis), i)
        return index

    def column_index(self, type: str, name: str, property: str, axis: str) -> int:
        """Index of one column; raises InputError listing what exists for that entity."""
        i = self._index.get((type, name, property, axis))
        if i is not None:
            return i
        have = sorted({f"{k.property}/{k.axis}" for k in self.columns if k.entity == (type, name)})
        if not have:
            known = ", ".join(self.names(type)) or "none"
            raise InputError(
                f"{self.source}: no {type} named {name!r} (the take has: {known})."
            )
        raise InputError(
            f"{self.source}: {type} {name!r} has no column {property}/{axis} (it has {have})."
        )

    def has_entity(self, type: str, name: str) -> bool:
        return any(k.entity == (type, name) for k in self.columns)

    def position(self, type: str, name: str) -> np.ndarray:
        """Position ``(n_frames, 3)`` in mm of a marker, rigid body (pivot) or bone."""
        idx = [self.column_index(type, name, "Position", a) for a in "XYZ"]
        return self.data[:, idx] * self.mm_per_unit

    def quaternion(self, type: str, name: str) -> np.ndarray:
        """Orientation ``(n_frames, 4)`` (x, y, z, w) of a rigid body or bone.

        Euler columns are converted (degrees, intrinsic, in the order of ``rotation_type``).
        Quaternions are renormalised and made sign-continuous over tracked frames.
        """
        from scipy.spatial.transform import Rotation

        n = self.n_frames
        if not self.has_entity(type, name):
            known = ", ".join(self.names(type)) or "none"
            raise InputError(f"{self.source}: no {type} named {name!r} (the take has: {known}).")
        if self.rotation_type.lower() == "quaternion" or any(
            k.entity == (type, name) and k.property == "Rotation" and k.axis == "W"
            for k in self.columns
        ):
            idx = [self.column_index(type, name, "Rotation", a) for a in "XYZW"]
            q = np.array(self.data[:, idx], dtype=float)
        else:
            order = self.rotation_type.upper()
            if sorted(order) != ["X", "Y", "Z"]:
                raise InputError(f"{self.source}: unknown rotation type {self.rotation_type!r}")
            # Columns are labelled by axis; the order string says how they compose.
            angles = np.stack(
                [self.data[:, self.column_index(type, name, "Rotation", a)] for a in order], axis=1
            )
            q = np.full((n, 4), np.nan)
            ok = np.all(np.isfinite(angles), axis=1)
            if ok.any():
                q[ok] = Rotation.from_euler(order, angles[ok], degrees=True).as_quat()
        return continuous_quaternions(q)

    def entity_columns(self, type: str, name: str) -> list[int]:
        """Indices of every column of one entity, in file order."""
        return [i for i, key in enumerate(self.columns) if key.entity == (type, name)]

    def entity_missing(self, type: str, name: str) -> np.ndarray:
        """Per-frame mask ``(n_frames,)``: True where any position/rotation cell is empty.

        Quality columns (empty axis) are not considered. Raises InputError if the entity is
        not in the take.
        """
        idx = [
            i for i in self.entity_columns(type, name)
            if self.columns[i].axis != "" and self.columns[i].property in ("Position", "Rotation")
        ]
        if not idx:
            idx = self.entity_columns(type, name)
        if not idx:
            known = ", ".join(self.names(type)) or "none"
            raise InputError(f"{self.source}: no {type} named {name!r} (the take has: {known}).")
        return np.any(np.isnan(self.data[:, idx]), axis=1)

    def missing_fraction(self, type: str, name: str) -> float:
        """Fraction of frames in which the entity is not tracked (0.0 for an empty take)."""
        if self.n_frames == 0:
            return 0.0
        return float(np.mean(self.entity_missing(type, name)))

    def frame_gaps(self) -> list[tuple[int, int]]:
        """Pairs ``(frame, next_frame)`` of consecutive rows whose frame numbers jump by > 1."""
        frame = np.asarray(self.frame)
        if frame.size < 2:
            return []
        jump = np.flatnonzero(np.diff(frame) > 1)
        return [(int(frame[i]), int(frame[i + 1])) for i in jump]

    def duplicate_frames(self) -> np.ndarray:
        """Frame numbers that occur more than once (sorted)."""
        values, counts = np.unique(np.asarray(self.frame), return_counts=True)
        return values[counts > 1]

    def describe(self) -> dict:
        """A JSON-ready summary of the take (what ``phshape inspect`` prints).

        Keys: ``file``, ``format_version``, ``take_name``, ``n_frames``, ``first_frame``,
        ``last_frame``, ``frame_gaps`` (list of ``{after, next, missing}``), ``duplicate_frames``,
        ``capture_frame_rate``, ``export_frame_rate``, ``frame_rate`` (the export rate: the rate
        of the rows), ``length_units`` (``m``/``cm``/``mm`` or None), ``length_units_source``,
        ``rotation_type``, ``rotation_type_assumed``, ``coordinate_space``,
        ``capture_start_time``, ``has_timecode``, ``rigid_bodies``, ``markers`` (both measured
        ``Marker`` and fitted ``Rigid Body Marker``, each with ``type``), ``other_entities``.
        Each entity is ``{type, name, n_columns, missing_fraction}``.
        """
        import os

        frame = np.asarray(self.frame)
        gaps = [{"after": a, "next": b, "missing": b - a - 1} for a, b in self.frame_gaps()]
        has_rotation = any(k.property == "Rotation" for k in self.columns)
        entities = []
        for typ, name in self.entities():
            entities.append({
                "type": typ, "name": name, "n_columns": len(self.entity_columns(typ, name)),
                "missing_fraction": round(self.missing_fraction(typ, name), 6),
                "unlabeled": typ == "Marker" and name.lower().startswith("unlabeled"),
            })
        return {
            "file": os.path.basename(self.source),
            "format_version": self.format_version,
            "take_name": self.take_name,
            "n_frames": self.n_frames,
            "first_frame": int(frame[0]) if frame.size else None,
            "last_frame": int(frame[-1]) if frame.size else None,
            "frame_gaps": gaps,
            "missing_frames_in_gaps": int(sum(g["missing"] for g in gaps)),
            "duplicate_frames": [int(f) for f in self.duplicate_frames()],
            "capture_frame_rate": self.capture_frame_rate,
            "export_frame_rate": self.export_frame_rate,
            "frame_rate": self.export_frame_rate,
            "length_units": self.length_units,
            "length_units_source": self.extra.get("length_units_source"),
            "rotation_type": self.rotation_type if has_rotation else None,
            "rotation_type_assumed": bool(self.extra.get("rotation_type_assumed", False)),
            "coordinate_space": self.metadata.get("Coordinate Space") or None,
            "capture_start_time": self.metadata.get("Capture Start Time") or None,
            "has_timecode": self.timecode is not None,
            "rigid_bodies": [e for e in entities if e["type"] == "Rigid Body"],
            "markers": [e for e in entities if e["type"] in ("Marker", "Rigid Body Marker")],
            "other_entities": [e for e in entities
                               if e["type"] not in ("Rigid Body", "Marker", "Rigid Body Marker")],
        }

    def quality(self, type: str, name: str) -> np.ndarray | None:
        """The entity's quality column (Mean Marker Error in mm, or Marker Quality), if any."""
        for i, key in enumerate(self.columns):
            if key.entity == (type, name) and key.axis == "":
                values = self.data[:, i]
                if "Error" in key.property:
                    return values * self.mm_per_unit
                return values
        return None


#: Frame numbers a reader accepts are below this in magnitude: every integer below 2**53 is
#: exact in the float64 a CSV cell is parsed as (2**53 + 1 reads as 2**53) and fits int64 (a
#: larger one would be rounded, or wrap to -2**63).
MAX_FRAME_NUMBER = 2**53


def frame_order(frame) -> tuple[np.ndarray | None, int, bool]:
    """The rows that put a take's frames in strictly increasing order, the first row of each kept.

    Returns ``(rows, n_duplicates, reordered)``: ``rows`` indexes the rows to keep, in
    increasing frame order (None when the frames already increase strictly), ``n_duplicates``
    the rows dropped because an earlier row has their frame number, ``reordered`` whether the
    kept rows were out of frame order in the file.
    """
    frame = np.asarray(frame)
    if frame.size < 2 or bool(np.all(np.diff(frame) > 0)):
        return None, 0, False
    order = np.argsort(frame, kind="stable")          # equal frames keep their file order
    f = frame[order]
    first = np.concatenate([[True], f[1:] != f[:-1]])
    rows = order[first]
    return rows, int(frame.size - rows.size), bool(np.any(np.diff(rows) < 0))


def frame_order_warning(source: str, n_duplicates: int, reordered: bool) -> str:
    """The one-line warning for what :func:`frame_order` found (``source`` names the file)."""
    what = []
    if n_duplicates:
        what.append(f"{n_duplicates} row{'s' if n_duplicates != 1 else ''} repeat an earlier "
                    "frame number and are dropped (the first row of each frame is kept)")
    if reordered:
        what.append("rows out of frame order are sorted by frame number")
    return f"{source}: frame numbers are not strictly increasing: {'; '.join(what)}"


def continuous_quaternions(q: np.ndarray) -> np.ndarray:
    """Renormalise (n, 4) quaternions and flip signs so consecutive tracked frames agree.

    NaN rows (untracked frames) stay NaN and are skipped when comparing signs.
    """
    q = np.array(q, dtype=float)
    norm = np.linalg.norm(q, axis=1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        q = q / norm
    q[~np.all(np.isfinite(q), axis=1)] = np.nan  # zero-norm rows are not orientations
    ok = np.flatnonzero(np.all(np.isfinite(q), axis=1))
    if ok.size > 1:
        dots = np.einsum("ij,ij->i", q[ok[1:]], q[ok[:-1]])
        flips = np.concatenate([[0], np.cumsum(dots < 0)]) % 2
        q[ok[flips == 1]] *= -1.0
    return q
