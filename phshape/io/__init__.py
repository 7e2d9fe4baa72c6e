"""Reading and writing takes and tables (the only package that imports pandas/pyarrow/ezc3d).

API
---
read_take(path, length_units=None) -> Capture
    A Motive CSV export, a C3D file or a phshape Parquet file, detected by content (Parquet magic
    bytes ``PAR1``; C3D: byte 2 is ``0x50``; anything else is read as Motive CSV).
detect_format(path) -> str
    ``"parquet"``, ``"c3d"`` or ``"motive-csv"`` (what ``phshape inspect --json`` reports).
write_take_parquet(capture, path)
    The phshape Parquet schema (see :mod:`phshape.io.parquet`), written atomically.
write_c3d(path, labels, points, frame_rate=..., first_frame=1, length_units="mm")
    Markers as a C3D file (see :mod:`phshape.io.c3d`).
read_motive_csv, read_take_parquet, read_c3d
    The three readers behind ``read_take``.
read_lengths_table(path, frame_column, columns)
    Potentiometer lengths table (CSV or Parquet) -> frame numbers and values.
"""

from __future__ import annotations

from pathlib import Path

from phshape.errors import CaptureFormatError
from phshape.io.c3d import is_c3d_header, read_c3d, write_c3d
from phshape.io.motive import read_motive_csv
from phshape.io.parquet import PARQUET_MAGIC, read_take_parquet, write_take_parquet
from phshape.io.tables import read_lengths_table
from phshape.take.capture import Capture

__all__ = [
    "read_take",
    "detect_format",
    "read_motive_csv",
    "read_take_parquet",
    "read_c3d",
    "write_take_parquet",
    "write_c3d",
    "read_lengths_table",
    "is_parquet",
]


def _format_of(head: bytes) -> str:
    if head[:4] == PARQUET_MAGIC:
        return "parquet"
    if is_c3d_header(head):
        return "c3d"
    return "motive-csv"


def is_parquet(path) -> bool:
    """True if the file starts with the Parquet magic bytes."""
    with open(path, "rb") as fh:
        return fh.read(4) == PARQUET_MAGIC


def detect_format(path) -> str:
    """The take format of a file by its first bytes: ``parquet``, ``c3d`` or ``motive-csv``."""
    path = Path(path)
    try:
        with open(path, "rb") as fh:
            return _format_of(fh.read(4))
    except OSError as exc:
        raise CaptureFormatError(f"cannot read the file: {exc.strerror}", path=path) from None


def read_take(path, length_units: str | None = None, *, entities=None, sink=None) -> Capture:
    """Read a take from a Motive CSV export, a C3D file or a phshape Parquet file (by content).

    Parameters
    ----------
    path : str or Path
    length_units : {"m", "cm", "mm", "auto"} or None
        Overrides the file's length unit, or supplies it when the file does not say.
    entities, sink
        For a Motive CSV: keep only these (type, name) entities' columns, and hand the rows to
        ``sink`` block by block (see :func:`phshape.io.motive.read_motive_csv`). The other
        formats are read whole (``extra["streamed"]`` is then absent).

    Raises
    ------
    CaptureFormatError
        Naming the file, and the line and column where it applies.
    """
    path = Path(path)
    if not path.is_file():
        raise CaptureFormatError("no such file" if not path.exists() else "not a file",
                                 path=path)
    kind = detect_format(path)
    if kind == "parquet":
        return read_take_parquet(path, length_units)
    if kind == "c3d":
        return read_c3d(path, length_units)
    return read_motive_csv(path, length_units, entities=entities, sink=sink)
