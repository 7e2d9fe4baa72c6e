"""The one Motive CSV writer: a :class:`~phshape.take.capture.Capture` as OptiTrack Motive exports it.

:func:`write_motive_csv` writes any capture (format versions 1.21 to 1.25, for tests and
benchmarks); :func:`motive_capture` builds the capture of a Motive 1.23 export from blocks of
columns per asset (:class:`MotiveEntity`), which is how the simulator's takes are made.

Byte layout of a 1.23 export (OPTITRACK.md section 1.1), CRLF line ends as Motive on Windows writes them:

1. ``Format Version,1.23,Take Name,...,Take Notes,,Capture Frame Rate,120.000000,...,
   Rotation Type,Quaternion,Length Units,Meters,Coordinate Space,Global``
2. an empty line
3. ``,Type,<type per column>`` (``Rigid Body``, ``Rigid Body Marker``, ``Marker``)
4. ``,Name,<name per column>``
5. ``,ID,<ID per column>`` (a rigid body and all its rigid-body markers share one ID)
6. ``,,<property per column>`` (``Rotation``, ``Position``, ``Mean Marker Error``,
   ``Marker Quality``)
7. ``Frame,Time (Seconds),<axis per column>`` (``X,Y,Z,W`` for quaternions, empty for quality)
8. data rows: ``frame,time`` with 6 decimals, values with 6 decimals, **empty cells** for missing
   samples (NaN in the arrays).

Values are written as given: the caller converts to the file's length unit (metres for
``Length Units,Meters``; Mean Marker Error is in the same unit). The file is written to a
temporary sibling and renamed (:mod:`phshape.io.atomic`), so an interrupted write never
leaves a truncated take.
"""

from __future__ import annotations

import csv
import datetime as _dt
import io
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from phshape.io.atomic import atomic_write_text
from phshape.take.capture import Capture, ColumnKey

RIGID_BODY_COLUMNS = (("Rotation", "X"), ("Rotation", "Y"), ("Rotation", "Z"), ("Rotation", "W"),
                      ("Position", "X"), ("Position", "Y"), ("Position", "Z"),
                      ("Mean Marker Error", ""))
RIGID_BODY_MARKER_COLUMNS = (("Position", "X"), ("Position", "Y"), ("Position", "Z"),
                             ("Marker Quality", ""))
MARKER_COLUMNS = (("Position", "X"), ("Position", "Y"), ("Position", "Z"))
LENGTH_UNIT_NAMES = {"m": "Meters", "cm": "Centimeters", "mm": "Millimeters"}


@dataclass(frozen=True)
class MotiveEntity:
    """One asset's block of columns.

    Attributes
    ----------
    type : str
        ``Rigid Body``, ``Rigid Body Marker`` or ``Marker``.
    name : str
    id : str
    columns : tuple of (property, axis)
    values : ndarray, shape (n_frames, n_columns)
        NaN marks a missing sample (written as an empty cell).
    """

    type: str
    name: str
    id: str
    columns: tuple
    values: np.ndarray


def motive_start_time(when: _dt.datetime) -> str:
    """Motive's ``Capture Start Time`` format: ``2020-08-03 11.05.00.387 AM``."""
    return when.strftime("%Y-%m-%d %I.%M.%S.") + f"{when.microsecond // 1000:03d} " + \
        when.strftime("%p")


def _format(values: np.ndarray, float_format: str) -> np.ndarray:
    """Cells of a float array: ``float_format`` per value, an empty string for NaN."""
    text = np.char.mod(float_format, np.nan_to_num(values, nan=0.0)).astype(object)
    text[np.isnan(values)] = ""
    return text


def motive_capture(
    frame: Sequence[int],
    entities: Sequence[MotiveEntity],
    *,
    frame_rate: float = 120.0,
    take_name: str = "Take",
    take_notes: str = "",
    start_time: _dt.datetime | None = None,
    length_units: str = "m",
    total_frames_in_take: int | None = None,
) -> Capture:
    """A :class:`Capture` holding ``entities`` with the line-1 metadata Motive 1.23 writes.

    Parameters
    ----------
    frame : array_like of int, shape (n_frames,)
        Exported frame numbers; ``Time (Seconds) = frame / frame_rate``.
    entities : sequence of MotiveEntity
        In file order (Motive lists rigid bodies, then rigid-body markers, then markers).
    length_units : {"m", "cm", "mm"}
        Recorded in ``Length Units``; the values must already be in this unit.

    Raises
    ------
    ValueError
        On a shape mismatch, an unknown unit, or a name/ID/metadata cell with a comma, quote or
        line break (Motive never writes one; a quoted cell would not be a Motive export).
    """
    frame = np.asarray(frame, dtype=np.int64)
    n = frame.size
    if length_units not in LENGTH_UNIT_NAMES:
        raise ValueError(f"`length_units` must be one of {sorted(LENGTH_UNIT_NAMES)}, got {length_units!r}.")
    for ent in entities:
        if ent.values.shape != (n, len(ent.columns)):
            raise ValueError(f"entity {ent.type} {ent.name!r}: values must have shape "
                             f"({n}, {len(ent.columns)}), got {ent.values.shape}.")
    if start_time is None:
        start_time = _dt.datetime(2026, 1, 1, 12, 0, 0)
    rate = f"{frame_rate:.6f}"
    meta = {
        "Format Version": "1.23", "Take Name": take_name, "Take Notes": take_notes,
        "Capture Frame Rate": rate, "Export Frame Rate": rate,
        "Capture Start Time": motive_start_time(start_time),
        "Total Frames in Take": str(total_frames_in_take if total_frames_in_take is not None else n),
        "Total Exported Frames": str(n),
        "Rotation Type": "Quaternion", "Length Units": LENGTH_UNIT_NAMES[length_units],
        "Coordinate Space": "Global",
    }
    columns = [ColumnKey(ent.type, ent.name, prop, axis, ent.id)
               for ent in entities for prop, axis in ent.columns]
    for cell in (*meta.values(), *(e.name for e in entities), *(e.id for e in entities)):
        if any(ch in cell for ch in ',"\r\n'):
            raise ValueError(f"cell {cell!r} contains a comma, quote or line break")
    data = np.concatenate([np.asarray(e.values, dtype=float) for e in entities], axis=1) \
        if entities else np.zeros((n, 0))
    return Capture(source="", metadata=meta, frame=frame, time=frame / frame_rate,
                   columns=tuple(columns), data=data, length_units=length_units)


def write_motive_csv(capture: Capture, path, *, format_version: str | None = None,
                     float_format: str = "%.6f", line_end: str = "\n") -> Path:
    """Write ``capture`` as a Motive CSV export, atomically (the one Motive CSV writer).

    The header follows ``format_version`` (default: the capture's own, else 1.23): unlabelled
    descriptor rows for 1.21/1.22, ``Type``/``Name``/``ID`` labels from 1.23, a ``Parent`` row in
    1.25, and the ``TimeCode`` column when ``capture.timecode`` is set. NaN is written as an empty
    cell, times and values with ``float_format``. ``line_end="\r\n"`` gives the CRLF line ends
    Motive writes on Windows (the simulator's takes).

    Returns
    -------
    Path
        The written file.
    """
    path = Path(path)
    version = format_version or capture.format_version or "1.23"
    meta = {"Format Version": version,
            **{k: v for k, v in capture.metadata.items() if k != "Format Version"}}
    line1 = ",".join(f"{k},{v}" for k, v in meta.items())
    tc = capture.timecode is not None
    lead = ["", ""] + ([""] if tc else [])
    labelled = version not in ("1.2", "1.21", "1.22")
    rows = []
    specs = [("Type", "type"), ("Name", "name"), ("ID", "id")]
    if version == "1.25":
        specs.append(("Parent", "parent"))
    for label, attr in specs:
        first = ["", label] + ([""] if tc else []) if labelled else list(lead)
        rows.append(first + [getattr(k, attr) for k in capture.columns])
    rows.append(list(lead) + [k.property for k in capture.columns])
    time_label = "Time (Seconds)" if version not in ("1.2", "1.21") else "Time"
    rows.append(["Frame", time_label] + (["TimeCode"] if tc else []) + [k.axis for k in capture.columns])
    buf = io.StringIO()
    buf.write(line1 + line_end + line_end)
    csv.writer(buf, lineterminator=line_end).writerows(rows)
    columns = [np.asarray(capture.frame, dtype=np.int64).astype(str).astype(object),
               _format(np.asarray(capture.time, dtype=float), float_format)]
    if tc:
        columns.append(np.asarray([str(v) for v in capture.timecode], dtype=object))
    values = _format(np.asarray(capture.data, dtype=float), float_format)
    if capture.n_frames:
        cells = np.column_stack([*columns, values]) if values.size else np.column_stack(columns)
        buf.write(line_end.join(",".join(row) for row in cells.tolist()) + line_end)
    return atomic_write_text(path, buf.getvalue())


__all__ = ["LENGTH_UNIT_NAMES", "MARKER_COLUMNS", "RIGID_BODY_COLUMNS",
           "RIGID_BODY_MARKER_COLUMNS", "MotiveEntity", "motive_capture", "motive_start_time",
           "write_motive_csv"]
