"""Write a take as OptiTrack Motive 1.23 exports it (CSV, Format Version 1.23).

Byte layout (OPTITRACK.md section 1.1), CRLF line ends as Motive on Windows writes them:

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
temporary sibling and renamed, so an interrupted write never leaves a truncated take.
"""

from __future__ import annotations

import datetime as _dt
import os
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from phshape.io.atomic import publish_mode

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


def _format(values: np.ndarray, decimals: int) -> np.ndarray:
    text = np.char.mod(f"%.{decimals}f", np.nan_to_num(values, nan=0.0)).astype(object)
    text[np.isnan(values)] = ""
    return text


def write_motive_csv(
    path,
    frame: Sequence[int],
    entities: Sequence[MotiveEntity],
    *,
    frame_rate: float = 120.0,
    take_name: str = "Take",
    take_notes: str = "",
    start_time: _dt.datetime | None = None,
    length_units: str = "m",
    total_frames_in_take: int | None = None,
    decimals: int = 6,
) -> Path:
    """Write a Motive 1.23 CSV export (quaternion rotations, global coordinates).

    Parameters
    ----------
    path : path-like
    frame : array_like of int, shape (n_frames,)
        Exported frame numbers; ``Time (Seconds) = frame / frame_rate``.
    entities : sequence of MotiveEntity
        In file order (Motive lists rigid bodies, then rigid-body markers, then markers).
    length_units : {"m", "cm", "mm"}
        Recorded in ``Length Units``; the values must already be in this unit.

    Returns
    -------
    Path
        The written file.
    """
    path = Path(path)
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
    meta = [
        "Format Version", "1.23", "Take Name", take_name, "Take Notes", take_notes,
        "Capture Frame Rate", rate, "Export Frame Rate", rate,
        "Capture Start Time", motive_start_time(start_time),
        "Total Frames in Take", str(total_frames_in_take if total_frames_in_take is not None else n),
        "Total Exported Frames", str(n),
        "Rotation Type", "Quaternion", "Length Units", LENGTH_UNIT_NAMES[length_units],
        "Coordinate Space", "Global",
    ]
    types, names, ids, props, axes = [], [], [], [], []
    for ent in entities:
        for prop, axis in ent.columns:
            types.append(ent.type)
            names.append(ent.name)
            ids.append(ent.id)
            props.append(prop)
            axes.append(axis)
    for cell in (*meta, *names, *ids):
        if any(ch in cell for ch in ',"\r\n'):
            raise ValueError(f"cell {cell!r} contains a comma, quote or line break")
    lines = [
        ",".join(meta), "",
        ",".join(["", "Type", *types]),
        ",".join(["", "Name", *names]),
        ",".join(["", "ID", *ids]),
        ",".join(["", "", *props]),
        ",".join(["Frame", "Time (Seconds)", *axes]),
    ]
    data = np.concatenate([e.values for e in entities], axis=1) if entities else np.zeros((n, 0))
    cells = _format(np.asarray(data, dtype=float), decimals)
    time = np.char.mod("%.6f", frame / frame_rate)
    lines.extend(f"{f},{t}," + ",".join(row) if row.size else f"{f},{t}"
                 for f, t, row in zip(frame.tolist(), time.tolist(), cells, strict=True))
    text = "\r\n".join(lines) + "\r\n"
    return atomic_write_text(path, text)


def atomic_write_text(path, text: str) -> Path:
    """Write ``text`` to a temporary file next to ``path`` and rename it into place."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    publish_mode(tmp)
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="") as fh:
            fh.write(text)
        os.chmod(tmp, 0o644)  # mkstemp makes it private; the result is an ordinary file
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path
