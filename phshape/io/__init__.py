"""Reading and writing takes and tables (the only package that imports pandas/pyarrow).

API
---
read_take(path, length_units=None) -> Capture
    A Motive CSV export or a phshape Parquet file, detected by content (Parquet magic bytes).
write_take_parquet(capture, path)
    The phshape Parquet schema (see :mod:`phshape.io.parquet`), written atomically.
read_motive_csv, read_take_parquet
    The two readers behind ``read_take``.
read_lengths_table(path, frame_column, columns)
    Potentiometer lengths table (CSV or Parquet) -> frame numbers and values.
"""

from __future__ import annotations

from pathlib import Path

from phshape.errors import CaptureFormatError
from phshape.io.motive import read_motive_csv
from phshape.io.parquet import PARQUET_MAGIC, read_take_parquet, write_take_parquet
from phshape.io.tables import read_lengths_table
from phshape.take.capture import Capture

__all__ = [
    "read_take",
    "read_motive_csv",
    "read_take_parquet",
    "write_take_parquet",
    "read_lengths_table",
    "is_parquet",
]


def is_parquet(path) -> bool:
    """True if the file starts with the Parquet magic bytes."""
    with open(path, "rb") as fh:
        return fh.read(4) == PARQUET_MAGIC


def read_take(path, length_units: str | None = None) -> Capture:
    """Read a take from a Motive CSV export or a phshape Parquet file (detected by content).

    Parameters
    ----------
    path : str or Path
    length_units : {"m", "cm", "mm", "auto"} or None
        Overrides the file's length unit, or supplies it when the file does not say.

    Raises
    ------
    CaptureFormatError
        Naming the file, and the line and column where it applies.
    """
    path = Path(path)
    if not path.is_file():
        raise CaptureFormatError("no such file" if not path.exists() else "not a file",
                                 path=path)
    try:
        if is_parquet(path):
            return read_take_parquet(path, length_units)
        raw = path.read_bytes()
    except OSError as exc:
        raise CaptureFormatError(f"cannot read the file: {exc.strerror}", path=path) from None
    return read_motive_csv(path, length_units, raw=raw)
