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


@dataclass(frozen=True)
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
    def column_index(self, type: str, name: str, property: str, axis: str) -> int:
        """Index of one column; raises InputError listing what exists for that entity."""
        for i, key in enumerate(self.columns):
            if (key.type, key.name, key.property, key.axis) == (type, name, property, axis):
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

    def quality(self, type: str, name: str) -> np.ndarray | None:
        """The entity's quality column (Mean Marker Error in mm, or Marker Quality), if any."""
        for i, key in enumerate(self.columns):
            if key.entity == (type, name) and key.axis == "":
                values = self.data[:, i]
                if "Error" in key.property:
                    return values * self.mm_per_unit
                return values
        return None


def continuous_quaternions(q: np.ndarray) -> np.ndarray:
    """Renormalise (n, 4) quaternions and flip signs so consecutive tracked frames agree.

    NaN rows (untracked frames) stay NaN and are skipped when comparing signs.
    """
    q = np.array(q, dtype=float)
    norm = np.linalg.norm(q, axis=1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        q = q / norm
    ok = np.flatnonzero(np.all(np.isfinite(q), axis=1))
    if ok.size > 1:
        dots = np.einsum("ij,ij->i", q[ok[1:]], q[ok[:-1]])
        flips = np.concatenate([[0], np.cumsum(dots < 0)]) % 2
        q[ok[flips == 1]] *= -1.0
    return q
