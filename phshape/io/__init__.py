"""Reading and writing takes and tables (the only package that imports pandas/pyarrow/ezc3d).

API
---
read_take(path, length_units=None) -> Capture
    A take read whole. ``iter_blocks(path, entities)`` delivers it block by block instead
    (a Motive CSV in blocks of rows; C3D and Parquet as one block).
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
from phshape.io.motive import MotiveBlocks, read_motive_csv
from phshape.io.parquet import PARQUET_MAGIC, read_take_parquet, write_take_parquet
from phshape.io.tables import read_lengths_table
from phshape.take.capture import Capture

__all__ = [
    "read_take",
    "iter_blocks",
    "WholeTake",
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


def _checked(path) -> tuple[Path, str]:
    path = Path(path)
    if not path.is_file():
        raise CaptureFormatError("no such file" if not path.exists() else "not a file",
                                 path=path)
    return path, detect_format(path)


def read_take(path, length_units: str | None = None, *, entities=None) -> Capture:
    """Read a take from a Motive CSV export, a C3D file or a phshape Parquet file (by content).

    Parameters
    ----------
    path : str or Path
    length_units : {"m", "cm", "mm", "auto"} or None
        Overrides the file's length unit, or supplies it when the file does not say.
    entities
        For a Motive CSV: keep only these (type, name) entities' columns. The other formats are
        read whole.

    Raises
    ------
    CaptureFormatError
        Naming the file, and the line and column where it applies.
    """
    path, kind = _checked(path)
    if kind == "parquet":
        return read_take_parquet(path, length_units)
    if kind == "c3d":
        return read_c3d(path, length_units)
    return read_motive_csv(path, length_units, entities=entities)


class WholeTake:
    """A take read whole and delivered as one block, with :class:`~phshape.io.motive.MotiveBlocks`'
    interface (``template`` None, ``streamed`` False; ``rows_hint`` and ``capture`` set when
    the block is read)."""

    template = None
    streamed = False

    def __init__(self, path, length_units: str | None = None, entities=None) -> None:
        self.path, self.length_units, self.entities = Path(path), length_units, entities
        self.rows_hint: int | None = None
        self.capture: Capture | None = None

    def __iter__(self):
        cap = read_take(self.path, self.length_units, entities=self.entities)
        self.rows_hint, self.capture = cap.n_frames, cap
        yield cap


def iter_blocks(path, entities=None, length_units: str | None = None):
    """A take's rows block by block: ``for block in iter_blocks(path, entities): ...``.

    Each block is a :class:`Capture` of consecutive rows in file order. A Motive CSV is read in
    blocks of rows (:class:`~phshape.io.motive.MotiveBlocks`, only the ``entities``' columns);
    a C3D or Parquet take is read whole and is one block (:class:`WholeTake`). After the last
    block, ``.capture`` is the whole take's capture (without data columns when
    ``.streamed``). The same interface is what a live source of blocks offers.
    """
    path, kind = _checked(path)
    if kind == "motive-csv":
        return MotiveBlocks(path, entities, length_units)
    return WholeTake(path, length_units, entities)
