"""Reader for OptiTrack Motive CSV exports (Format Version 1.2 / 1.21 to 1.25).

The header block is parsed with :mod:`csv` and found by content, not by line numbers:

* line 1 is ``Format Version,<v>,key,value,...`` (trailing empty pairs ignored);
* blank lines (truly empty or all commas) are skipped;
* the descriptor rows ``Type``, ``Name``, ``ID`` and, in 1.25, ``Parent`` are identified by their
  column-1 label where present (1.23+) and otherwise by position (1.21/1.22);
* the row just above the axis row is the property row (``Rotation``, ``Position``,
  ``Mean Marker Error``, ...); the axis row starts with ``Frame``; a ``TimeCode`` column may follow
  ``Time (Seconds)`` (1.24+).

Each data column is identified by (Type, Name, property, axis) (:class:`phshape.take.capture.ColumnKey`).
The data block is parsed by a streaming ``pyarrow.csv`` reader with explicit column names and
types, block by block into preallocated arrays (the fast path never holds the file whole); empty cells and
``NaN``/``NAN`` become NaN (never 0). Lines whose cells are all empty are padding and skipped; a row
with a frame number but no data is a frame in which nothing was tracked and is kept. If the fast
engine rejects the data, a line-by-line pass finds the first bad cell and reports its line and
column. Files that are not Motive take exports are rejected with a message saying what they look
like and what to do.

A frame counts once, in frame order: a row repeating an earlier frame number is dropped (the first
row of each frame is kept) and rows out of order are sorted, with one warning in
``extra["reader_warnings"]`` (:func:`export_warnings` lists them first, so they reach ``--strict``,
manifests and ``inspect --json`` like the cut-export warning); a take streamed block by block
whose rows turn out not to increase is read again whole, sorted. Frame numbers must be integers
below 2^53 in magnitude, frame rates in line 1 positive. Lines are decoded as UTF-8, else Latin-1.
"""

from __future__ import annotations

import codecs
import csv
import io
import logging
import re
from dataclasses import replace
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.csv as pacsv

from phshape.errors import CaptureFormatError
from phshape.io.motive_writer import write_motive_csv  # noqa: F401 - the one writer, re-exported
from phshape.take.capture import (
    MAX_FRAME_NUMBER,
    MM_PER_UNIT,
    MOTIVE_UNIT_NAMES,
    Capture,
    ColumnKey,
    frame_order,
    frame_order_warning,
)

log = logging.getLogger(__name__)

#: Format versions this reader was written and tested for.
SUPPORTED_VERSIONS = ("1.2", "1.21", "1.22", "1.23", "1.24", "1.25")
_DESCRIPTOR_LABELS = ("Type", "Name", "ID", "Parent")
_NULLS = ["", "NaN", "NAN", "nan", "-nan", "-NaN"]
_MAX_HEADER_LINES = 64
_EULER_ORDERS = {"XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX"}

_REEXPORT = (
    "export the take from Motive (File > Export Tracking Data, CSV) with the header "
    "information enabled"
)


def _name(path) -> str:
    """The path as the user gave it (never a bare basename: several takes are often take.csv)."""
    return str(path)


def _header_int(meta: dict[str, str], key: str) -> int | None:
    text = meta.get(key, "").strip()
    try:
        value = int(float(text))
    except ValueError:
        return None
    return value if value >= 0 else None


def export_warnings(capture: Capture) -> tuple[int | None, list[str]]:
    """The header's exported frame count and what does not add up about the rows read.

    Motive writes ``Total Exported Frames`` in line 1; fewer rows means a cut (or truncated)
    export, more means a file edited by hand. Frame-number gaps mean dropped rows. The reader's
    own warnings (``extra["reader_warnings"]``: rows repeated or out of order, a C3D header
    that disagrees with its parameters) come first. Returns
    ``(expected_frames or None, warnings)``, each warning one line naming the file.
    """
    src = capture.source
    expected = _header_int(capture.metadata, "Total Exported Frames")
    out: list[str] = list(capture.extra.get("reader_warnings") or ())
    n = int(capture.extra.get("rows_read", capture.n_frames))
    if expected is not None and expected != n:
        what = ("cut or truncated export? export the take again from Motive" if n < expected
                else "rows added after export?")
        out.append(f"{src}: the header says {expected} exported frames but {n} rows were read "
                   f"({what})")
    gaps = capture.frame_gaps()
    if gaps:
        missing = sum(int(b - a - 1) for a, b in gaps)
        shown = ", ".join(f"{a}->{b}" for a, b in gaps[:3]) + (" ..." if len(gaps) > 3 else "")
        out.append(f"{src}: {len(gaps)} frame-number gap{'s' if len(gaps) != 1 else ''} "
                   f"({missing} frames missing: {shown})")
    return expected, out


def _split(text: str) -> list[str]:
    return next(csv.reader([text]), [])


def _iter_lines(raw: bytes, start: int = 0):
    """Yield (line_number, byte_offset_after_line, text) for physical lines from ``start``."""
    pos = start
    lineno = 0
    n = len(raw)
    while pos < n:
        nl = raw.find(b"\n", pos)
        end = n if nl < 0 else nl + 1
        line = raw[pos: end if nl < 0 else nl]
        if line.endswith(b"\r"):
            line = line[:-1]
        lineno += 1
        try:
            text = line.decode("utf-8")
        except UnicodeDecodeError:     # a Windows code-page export: every byte is Latin-1
            text = line.decode("latin-1")
        yield lineno, end, text
        pos = end


def _is_blank(cells: list[str]) -> bool:
    return all(c.strip() == "" for c in cells)


def _looks_numeric(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _reject_first_line(path, text: str, cells: list[str], raw: bytes) -> None:
    """Raise a CaptureFormatError explaining what a non-Motive-take file looks like."""
    name = _name(path)
    first = cells[0].strip() if cells else ""
    low = text.lower()
    if "format version;" in low or (";" in text and "format version" in low):
        raise CaptureFormatError(
            "this file uses ';' as the separator (a spreadsheet re-save in a decimal-comma "
            "locale); phshape reads Motive's own CSV, with ',' between cells and '.' as the "
            "decimal point: use the original export, or " + _REEXPORT + ".",
            path=name, line=1,
        )
    if "format version\t" in low:
        raise CaptureFormatError(
            "this file is tab-separated (a spreadsheet re-save); use the original "
            "comma-separated Motive export.",
            path=name, line=1,
        )
    head = raw[:4096].decode("utf-8", errors="replace").lower()
    if first.lower() in ("comment", "info") or "info,version" in head.replace(" ", ""):
        raise CaptureFormatError(
            "this is a legacy 'OptiTrack Export Data' file (format 1.1, typed 'comment/info/"
            "frame' records); phshape reads Motive CSV format 1.21-1.25: " + _REEXPORT
            + " in Motive 1.7 or later.",
            path=name, line=1,
        )
    if first in ("Frame", "Type", "Name") or (len(cells) > 1 and cells[1].strip() in _DESCRIPTOR_LABELS) \
            or _looks_numeric(first):
        raise CaptureFormatError(
            "the file has no Motive header (line 1 is not 'Format Version,...'): it was exported "
            "with the header switched off, so its columns cannot be identified; "
            + _REEXPORT + ".",
            path=name, line=1,
        )
    if "datadescription" in name.lower().replace("_", "").replace(" ", "") or "description" in first.lower():
        raise CaptureFormatError(
            "this is a Motive DataDescriptions CSV (asset and camera descriptions), not a take "
            "export; pass the take's own CSV (the file without the _DataDescriptions suffix).",
            path=name, line=1,
        )
    raise CaptureFormatError(
        f"not a Motive take export: line 1 starts with {first[:40]!r}, not 'Format Version'. "
        "It may be a device CSV (force plate, NI-DAQ) or a DataDescriptions CSV written beside "
        "the take; pass the take's CSV, or " + _REEXPORT + ".",
        path=name, line=1,
    )


def _check_version(path, version: str) -> str | None:
    """None for a supported version, a warning for a newer 1.x one; raises for the others."""
    name = _name(path)
    if not re.fullmatch(r"\d+(\.\d+)?", version):
        raise CaptureFormatError(f"unreadable Format Version {version!r}", path=name, line=1,
                                 column=2)
    major, _, minor = version.partition(".")
    if version in ("1.1", "1.0", "1", "1.10"):
        raise CaptureFormatError(
            f"Format Version {version} is the legacy OptiTrack export; phshape reads Motive CSV "
            "format 1.21-1.25: " + _REEXPORT + ".",
            path=name, line=1, column=2,
        )
    if version in SUPPORTED_VERSIONS:
        return None
    if int(major) == 1 and minor and float("0." + minor) > 0.25:
        return f"{name}: Format Version {version} is newer than 1.25; reading it as 1.25"
    raise CaptureFormatError(
        f"unsupported Format Version {version}; phshape reads Motive CSV format 1.21-1.25.",
        path=name, line=1, column=2,
    )


def _check_rates(path, cells: list[str]) -> None:
    """A frame rate in line 1 that is a number must be a positive, finite one."""
    for i in range(0, len(cells) - 1, 2):
        key = cells[i].strip()
        if key not in ("Capture Frame Rate", "Export Frame Rate"):
            continue
        text = cells[i + 1].strip()
        try:
            value = float(text)
        except ValueError:
            continue                    # not a number: read as unknown (None)
        if not (np.isfinite(value) and value > 0):
            raise CaptureFormatError(f"{key} is {text!r}; a frame rate must be a positive "
                                     "number of Hz", path=_name(path), line=1, column=i + 2)


def parse_metadata(cells: list[str]) -> dict[str, str]:
    """Line-1 ``key,value,...`` pairs; empty trailing pairs are dropped, values kept as text."""
    meta: dict[str, str] = {}
    for i in range(0, len(cells), 2):
        key = cells[i].strip()
        value = cells[i + 1].strip() if i + 1 < len(cells) else ""
        if key and key not in meta:
            meta[key] = value
    return meta


class _Header:
    """Parsed header block."""

    def __init__(self) -> None:
        self.metadata: dict[str, str] = {}
        self.columns: list[ColumnKey] = []
        self.data_start = 2
        self.has_timecode = False
        self.offset = 0          # byte offset of the first data line
        self.n_lines = 0         # physical lines before the data
        self.n_cells = 0         # expected cells per data row
        self.warnings: list[str] = []   # what the header says that is read anyway


def read_header(path, raw: bytes) -> _Header:
    """Parse the header block of a Motive CSV held in ``raw`` (bytes)."""
    name = _name(path)
    start = len(codecs.BOM_UTF8) if raw.startswith(codecs.BOM_UTF8) else 0
    if b"\x00" in raw[:4096]:
        raise CaptureFormatError(
            "binary file, not a CSV (a Motive .tak take or another binary format?); "
            + _REEXPORT + ".",
            path=name,
        )
    lines = _iter_lines(raw, start)
    try:
        lineno, end, text = next(lines)
    except StopIteration:
        raise CaptureFormatError("the file is empty", path=name) from None
    cells = _split(text)
    if not cells or cells[0].strip() != "Format Version":
        _reject_first_line(path, text, cells, raw)
    if len(cells) < 2:
        raise CaptureFormatError("line 1 has no Format Version value", path=name, line=1)
    head = _Header()
    head.metadata = parse_metadata(cells)
    newer = _check_version(path, head.metadata.get("Format Version", ""))
    head.warnings = [] if newer is None else [newer]
    _check_rates(path, cells)

    rows: list[tuple[int, list[str]]] = []
    axis_row: list[str] | None = None
    axis_line = 0
    for lineno, end, text in lines:
        if lineno > _MAX_HEADER_LINES:
            break
        cells = _split(text)
        if _is_blank(cells):
            continue
        if cells[0].strip() == "Frame":
            axis_row, axis_line, head.offset, head.n_lines = cells, lineno, end, lineno
            break
        if _looks_numeric(cells[0].strip()):
            break
        rows.append((lineno, cells))
    if axis_row is None:
        raise CaptureFormatError(
            "no 'Frame,Time,...' axis row found in the header; the header block is incomplete "
            "or was switched off at export; " + _REEXPORT + ".",
            path=name,
        )
    if len(axis_row) < 2 or not axis_row[1].strip().startswith("Time"):
        raise CaptureFormatError(
            f"expected 'Time' or 'Time (Seconds)' after 'Frame', got {axis_row[1] if len(axis_row) > 1 else ''!r}",
            path=name, line=axis_line, column=2,
        )
    head.has_timecode = len(axis_row) > 2 and axis_row[2].strip() == "TimeCode"
    ds = head.data_start = 3 if head.has_timecode else 2
    if not rows:
        raise CaptureFormatError("no descriptor rows (Type, Name, ...) above the axis row",
                                 path=name, line=axis_line)
    prop_line, prop_row = rows[-1]
    desc = rows[:-1]
    labels = [(r[1].strip() if len(r) > 1 else "") for _, r in desc]
    by_label: dict[str, tuple[int, list[str]]] = {}
    if desc and all(lab in _DESCRIPTOR_LABELS for lab in labels):
        for (ln, r), lab in zip(desc, labels, strict=True):
            by_label[lab] = (ln, r)
    elif desc and not any(lab in _DESCRIPTOR_LABELS for lab in labels):
        if len(desc) > len(_DESCRIPTOR_LABELS):
            raise CaptureFormatError(
                f"{len(desc)} descriptor rows above the property row; expected Type, Name, ID "
                "and optionally Parent", path=name, line=desc[0][0],
            )
        for (ln, r), lab in zip(desc, _DESCRIPTOR_LABELS, strict=False):
            by_label[lab] = (ln, r)
    else:
        bad = next(ln for (ln, _), lab in zip(desc, labels, strict=True)
                   if lab not in _DESCRIPTOR_LABELS) if desc else prop_line
        raise CaptureFormatError(
            "the descriptor rows are mixed (some labelled Type/Name/ID/Parent, some not)",
            path=name, line=bad, column=2,
        )
    for need in ("Type", "Name"):
        if need not in by_label:
            raise CaptureFormatError(f"the header has no {need} row", path=name, line=prop_line)
    type_line, type_row = by_label["Type"]
    last = max((j for j, c in enumerate(type_row) if c.strip()), default=-1)
    n = last + 1 - ds
    if n <= 0:
        raise CaptureFormatError("the header lists no data columns", path=name, line=type_line)

    def cell(row: list[str], j: int) -> str:
        return row[j].strip() if j < len(row) else ""

    def row_of(label: str) -> list[str]:
        return by_label[label][1] if label in by_label else []

    seen: dict[tuple[str, str, str, str], int] = {}
    for j in range(ds, ds + n):
        typ = cell(type_row, j)
        if not typ:
            raise CaptureFormatError("empty Type cell inside the data columns",
                                     path=name, line=type_line, column=j + 1)
        nm = cell(row_of("Name"), j)
        prop = cell(prop_row, j)
        if not prop:
            raise CaptureFormatError(f"empty property cell for {typ} {nm!r}",
                                     path=name, line=prop_line, column=j + 1)
        key = ColumnKey(typ, nm, prop, cell(axis_row, j), cell(row_of("ID"), j),
                        cell(row_of("Parent"), j))
        ident = (key.type, key.name, key.property, key.axis)
        if ident in seen:
            raise CaptureFormatError(
                f"columns {seen[ident] + 1} and {j + 1} are both {typ} {nm!r} {prop} "
                f"{key.axis or '(no axis)'}; a column must be unique by (Type, Name, property, axis)",
                path=name, line=axis_line, column=j + 1,
            )
        seen[ident] = j
        head.columns.append(key)
    head.n_cells = ds + n
    return head


def _parse_python(path, raw: bytes, head: _Header):
    """Slow, exact pass over the data lines; raises on the first bad cell (line, column)."""
    name = _name(path)
    ncells = head.n_cells
    frames: list[float] = []
    times: list[float] = []
    codes: list[str] = []
    values: list[list[float]] = []
    for k, _, text in _iter_lines(raw, head.offset):
        lineno = head.n_lines + k
        cells = next(csv.reader([text]), [])
        if _is_blank(cells):
            continue
        if len(cells) > ncells:
            extra = cells[ncells:]
            if not _is_blank(extra):
                raise CaptureFormatError(
                    f"{len(cells)} cells, but the header describes {ncells} columns",
                    path=name, line=lineno, column=ncells + 1,
                )
            cells = cells[:ncells]
        if len(cells) < ncells:
            raise CaptureFormatError(
                f"{len(cells)} cells, but the header describes {ncells} columns (is the file "
                "truncated? export the take again from Motive)",
                path=name, line=lineno, column=len(cells) + 1,
            )
        row = []
        for j, c in enumerate(cells):
            if head.has_timecode and j == 2:
                continue
            c = c.strip()
            if c in _NULLS:
                if j == 0:
                    raise CaptureFormatError("the Frame cell is empty", path=name, line=lineno,
                                             column=1)
                if j == 1:
                    raise CaptureFormatError("the Time cell is empty", path=name, line=lineno,
                                             column=2)
                row.append(np.nan)
                continue
            try:
                row.append(float(c))
            except ValueError:
                hint = ""
                if re.fullmatch(r"-?\d+,\d+", c) or ";" in c:
                    hint = " (decimal commas or ';' separators: a spreadsheet re-save?)"
                raise CaptureFormatError(f"expected a number, got {c!r}{hint}",
                                         path=name, line=lineno, column=j + 1) from None
        if not abs(row[0]) < MAX_FRAME_NUMBER:
            raise CaptureFormatError(
                f"frame number {cells[0].strip()!r} is beyond the frame numbers phshape reads "
                f"(|frame| < 2^53 = {MAX_FRAME_NUMBER}; larger ones are not exact in a float64 "
                "cell and wrap in int64)",
                path=name, line=lineno, column=1)
        if row[0] != int(row[0]):
            raise CaptureFormatError(f"frame number {cells[0]!r} is not an integer",
                                     path=name, line=lineno, column=1)
        frames.append(row[0])
        times.append(row[1])
        values.append(row[2:])
        if head.has_timecode:
            codes.append(cells[2].strip())
    n = len(head.columns)
    data = np.array(values, dtype=np.float64).reshape(len(values), n)
    frame = np.array(frames, dtype=np.int64)
    time = np.array(times, dtype=np.float64)
    timecode = np.array(codes, dtype=object) if head.has_timecode else None
    return frame, time, timecode, data


_BLOCK = 1 << 20            # bytes per parsed block: the streaming parser holds several (measured:
#                             about 40 MB per MB of block on a 131-column take, whatever its length)
#: The parser's allocator. The C library's: Arrow's default (mimalloc) keeps the pages of every
#: parsing thread for the whole run even after release_unused (measured: 115 MB more resident
#: after reading 100,000 frames of a 131-column take), while malloc hands large blocks back.
_POOL = pa.system_memory_pool()


def _count_lines(fh, offset: int) -> int:
    """Upper bound on the data rows from ``offset``: newlines, plus an unterminated last line."""
    fh.seek(offset)
    count, last = 0, b"\n"
    while chunk := fh.read(_BLOCK):
        count += chunk.count(b"\n")
        last = chunk[-1:]
    return count + (last != b"\n")


def _scan_rows(fh, offset: int) -> tuple[int, bool]:
    """:func:`_count_lines`, and whether the rows' first fields (the frame numbers) increase
    strictly: a take streamed block by block cannot be sorted or stripped of a repeated frame
    after its first blocks went on, so :class:`MotiveBlocks` streams only such a take and reads
    any other whole (sorted, each frame once, with a warning). A first field that is not a
    number answers False: the whole read then names the cell."""
    fh.seek(offset)
    count, last, tail = 0, b"\n", b""
    prev, ordered = -np.inf, True
    while chunk := fh.read(_BLOCK):
        count += chunk.count(b"\n")
        last = chunk[-1:]
        if ordered:
            lines = (tail + chunk).split(b"\n")
            tail = lines.pop()
            ordered, prev = _increasing(lines, prev)
    if ordered and tail.strip():
        ordered, prev = _increasing([tail], prev)
    return count + (last != b"\n"), ordered


def _increasing(lines: list[bytes], prev: float) -> tuple[bool, float]:
    heads = [ln.split(b",", 1)[0].strip() for ln in lines]
    heads = [h for h in heads if h]
    if not heads:
        return True, prev
    try:
        f = np.array(heads).astype(np.float64)
    except ValueError:
        return False, prev
    ok = bool(f[0] > prev and np.all(np.diff(f) > 0)) and np.isfinite(f[-1])
    return ok, float(f[-1])


class _SlowPass(Exception):
    """The fast engine cannot read the data block: the exact line-by-line pass must."""


def _arrow_blocks(fh, head: _Header, keep: list[int]):
    """The data block parsed by a streaming ``pyarrow.csv`` reader, one parsed block at a time:
    ``(frame, time, values of the columns keep, timecodes or None)``.

    Every column is converted (a bad cell anywhere raises :class:`_SlowPass`, so the slow pass
    names it), as does a row whose time is missing or whose frame is not an integer. No
    whole-file bytes, no Arrow table beside the numpy arrays of one block.
    """
    n = len(head.columns)
    names = ["frame", "time"] + (["timecode"] if head.has_timecode else []) + [
        f"c{j}" for j in range(n)
    ]
    types = {nm: pa.float64() for nm in names}
    if head.has_timecode:
        types["timecode"] = pa.string()
    fh.seek(head.offset)
    try:
        reader = pacsv.open_csv(
            fh,
            read_options=pacsv.ReadOptions(column_names=names, use_threads=False,
                                           block_size=_BLOCK),
            parse_options=pacsv.ParseOptions(delimiter=",", quote_char='"',
                                             ignore_empty_lines=True),
            convert_options=pacsv.ConvertOptions(
                column_types=types, null_values=_NULLS, strings_can_be_null=True,
                quoted_strings_can_be_null=True, include_columns=names,
            ),
            memory_pool=_POOL,
        )
        try:
            for batch in reader:
                block = _batch_rows(batch, head, keep)
                if block is None:
                    raise _SlowPass
                fr, tm = block[0], block[1]
                if np.isnan(tm).any() or np.any(fr != np.round(fr)):
                    raise _SlowPass
                yield block
        finally:
            reader.close()
            batch = reader = None  # noqa: F841 - drops the last block before the pages go back
    except (pa.ArrowInvalid, pa.ArrowTypeError):
        raise _SlowPass from None
    finally:
        # the parsed blocks' pages stay with Arrow's allocator unless handed back
        _POOL.release_unused()


def _parse_arrow(fh, head: _Header, keep: list[int]):
    """The whole data block by :func:`_arrow_blocks`, into preallocated arrays (one row per
    line at most); None if the slow pass is needed."""
    rows = _count_lines(fh, head.offset)
    frame_f = np.empty(rows, dtype=np.float64)
    time = np.empty(rows, dtype=np.float64)
    data = np.empty((rows, len(keep)), dtype=np.float64)
    codes: list = []
    pos = 0
    try:
        for fr, tm, values, tc in _arrow_blocks(fh, head, keep):
            k = fr.shape[0]
            if pos + k > rows:
                return None   # more rows than lines cannot happen with a well-formed reader
            frame_f[pos:pos + k] = fr
            time[pos:pos + k] = tm
            data[pos:pos + k] = values
            if tc is not None:
                codes.append(tc)
            pos += k
    except _SlowPass:
        return None
    if pos < rows:   # blank lines were skipped: keep only the rows read
        frame_f, time, data = frame_f[:pos], time[:pos], data[:pos]
        if pos < 0.9 * rows:
            data = data.copy()
    return frame_f.astype(np.int64), time, _timecodes(head, codes), data


def _timecodes(head: _Header, codes: list):
    if not head.has_timecode:
        return None
    timecode = np.array([c for block in codes for c in block], dtype=object)
    timecode[timecode == None] = ""  # noqa: E711 - elementwise comparison
    return timecode


def _batch_rows(batch, head: _Header, keep: list[int]):
    """One parsed block as (frame, time, values of the columns ``keep``, timecodes or None).

    Comma-padded blank lines (no frame, no time, no value) are rows with nothing in them and are
    dropped; a row without a frame number but with anything else needs the slow pass (None).
    """
    def col(nm: str) -> np.ndarray:
        return batch.column(nm).to_numpy(zero_copy_only=False).astype(np.float64, copy=False)

    k = batch.num_rows
    fr = col("frame")
    tm = col("time")
    if np.any(np.abs(fr) >= MAX_FRAME_NUMBER):
        return None                     # the slow pass names the line of the frame number
    bad = np.isnan(fr)
    values = np.empty((k, len(keep)), dtype=np.float64)
    for i, j in enumerate(keep):
        values[:, i] = col(f"c{j}")
    tc = batch.column("timecode") if head.has_timecode else None
    if not bad.any():
        return fr, tm, values, (None if tc is None else tc.to_pylist())
    padding = bad & np.isnan(tm)
    padding &= np.all(np.isnan(values), axis=1)
    kept = set(keep)
    for j in range(len(head.columns)):   # the columns not kept must be empty too
        if j not in kept:
            padding &= np.isnan(col(f"c{j}"))
    if tc is not None:
        padding &= np.asarray(tc.is_null())
    if not np.array_equal(padding, bad):
        return None
    ok = ~padding
    codes = None if tc is None else [c for c, y in zip(tc.to_pylist(), ok, strict=True) if y]
    return fr[ok], tm[ok], values[ok], codes


def _rotation_type(path, meta: dict[str, str], columns: list[ColumnKey]) -> tuple[str, bool]:
    """(rotation type, assumed?) from ``Rotation Type`` or, if absent, from the columns."""
    value = meta.get("Rotation Type", "").strip()
    if value:
        if value.lower() == "quaternion":
            return "Quaternion", False
        order = value.upper()
        if order in _EULER_ORDERS:
            return order, False
        raise CaptureFormatError(
            f"unknown Rotation Type {value!r} (expected Quaternion or an Euler order such as XYZ)",
            path=_name(path), line=1,
        )
    rot_axes = {k.axis for k in columns if k.property == "Rotation"}
    if "W" in rot_axes or not rot_axes:
        return "Quaternion", bool(rot_axes)
    # Motive's default since 1.6: relative (intrinsic) XYZ, in degrees.
    return "XYZ", True


def _header_bytes(fh) -> bytes:
    """The file's first bytes, enough to hold every header line :func:`read_header` looks at."""
    out = fh.read(1 << 16)
    while (out.count(b"\n") <= _MAX_HEADER_LINES and b"\x00" not in out[:4096]
           and (more := fh.read(len(out)))):
        out += more
    return out


def _units(path, meta: dict[str, str], length_units: str | None):
    """(unit, where it came from, the file's unit) from ``Length Units`` and the override."""
    name = _name(path)
    units_file = meta.get("Length Units", "").strip()
    file_units = None
    if units_file:
        lookup = {k.lower(): v for k, v in MOTIVE_UNIT_NAMES.items()}
        file_units = lookup.get(units_file.lower())
        if file_units is None:
            raise CaptureFormatError(
                f"unknown Length Units {units_file!r} (expected Meters, Centimeters or "
                "Millimeters)", path=name, line=1,
            )
    units = file_units
    source = "file" if file_units else None
    if length_units not in (None, "", "auto"):
        if length_units not in MM_PER_UNIT:
            raise CaptureFormatError(
                f"length unit must be one of m, cm, mm, got {length_units!r}", path=name)
        units, source = length_units, "override"
    return units, source, file_units


def _kept_columns(columns: list[ColumnKey], entities) -> list[int] | None:
    """The columns of ``entities`` ((type, name) pairs); None (all) if one is not in the take.

    A missing entity keeps every column, so the error naming it (and what the take has) is
    the one a whole read gives.
    """
    if entities is None:
        return None
    wanted = set(entities)
    if not wanted <= {k.entity for k in columns}:
        return None
    return [j for j, k in enumerate(columns) if k.entity in wanted]


def read_motive_csv(path, length_units: str | None = None, *, raw: bytes | None = None,
                    entities=None) -> Capture:
    """Read a Motive CSV export whole (:func:`iter_blocks` reads it block by block).

    Parameters
    ----------
    path : str or Path
        The CSV file.
    length_units : {"m", "cm", "mm"} or None
        Overrides (or supplies, when the file has no ``Length Units``) the file's length unit.
        None or ``"auto"`` uses the file's.
    raw : bytes, optional
        The file's content if already read.
    entities : iterable of (type, name), optional
        Keep only these entities' columns (every cell is still checked). All columns if one of
        them is not in the take.

    Returns
    -------
    Capture

    Raises
    ------
    CaptureFormatError
        With the file name, line and column of the problem.
    """
    path = Path(path)
    try:
        with (open(path, "rb") if raw is None else io.BytesIO(raw)) as fh:
            head = read_header(path, _header_bytes(fh))
            keep = _kept_columns(head.columns, entities)
            if keep is None:
                keep = list(range(len(head.columns)))
            parsed = _parse_arrow(fh, head, keep)
            engine = "pyarrow"
            if parsed is None:
                # Only for files the fast engine rejects: exact line/column errors, ragged
                # padding lines.
                parsed = _slow_pass(path, fh, head, keep)
                engine = "python"
    except OSError as exc:
        raise CaptureFormatError(f"cannot read the file: {exc.strerror}", path=path) from None
    return _capture(path, head, keep, parsed, engine, length_units, streamed=False)


def _slow_pass(path, fh, head: _Header, keep: list[int]):
    fh.seek(0)
    parsed = _parse_python(path, fh.read(), head)
    if len(keep) < len(head.columns):
        parsed = parsed[:3] + (parsed[3][:, keep],)
    return parsed


def _capture(path: Path, head: _Header, keep: list[int], parsed, engine: str, length_units,
             streamed: bool) -> Capture:
    """The take's :class:`Capture` from its parsed rows; a streamed take's has no data columns."""
    name = _name(path)
    frame, time, timecode, data = parsed
    meta = head.metadata
    units, source, file_units = _units(path, meta, length_units)
    if source == "override" and file_units and file_units != units:
        log.info("%s: file says %s; using %s as requested", name,
                 meta.get("Length Units", "").strip(), units)
    rotation_type, assumed = _rotation_type(path, meta, head.columns)
    reader_warnings = list(head.warnings)
    if meta.get("Coordinate Space", "").lower() == "local":
        reader_warnings.append(f"{name}: Coordinate Space is Local: bone positions are relative "
                               "to their parents, not the world")
    rows, n_dup, moved = frame_order(frame)
    if rows is not None:
        reader_warnings.append(frame_order_warning(name, n_dup, moved))
        n_read = frame.shape[0]
        if streamed:        # MotiveBlocks streams only takes whose frames increase strictly
            raise RuntimeError(f"{name}: a streamed take's frames are out of order")
        frame, time, data = frame[rows], time[rows], data[rows]
        timecode = None if timecode is None else timecode[rows]
    extra = {
        "reader": "motive-csv",
        "engine": engine,
        "has_timecode": head.has_timecode,
        "header_lines": head.n_lines,
        "rotation_type_assumed": assumed,
        "length_units_source": source,
        "file_length_units": file_units,
        "streamed": streamed,
        "reader_warnings": reader_warnings,
    }
    if rows is not None:
        extra["rows_read"] = n_read
    columns = tuple(head.columns[j] for j in keep)
    if streamed:
        columns, data = (), np.zeros((frame.shape[0], 0))
    cap = Capture(
        source=str(path), metadata=meta, frame=frame, time=time, columns=columns,
        data=data, length_units=units, rotation_type=rotation_type, timecode=timecode,
        extra=extra,
    )
    extra["expected_frames"], extra["warnings"] = export_warnings(cap)
    return cap


class MotiveBlocks:
    """A Motive CSV take delivered block by block (:func:`iter_blocks`).

    Iterating yields :class:`Capture` blocks of consecutive rows in file order (the columns of
    ``entities``; ``frame``, ``time`` and ``data`` only), one parsed block of about
    :data:`_BLOCK` bytes each, and at least one (empty for a take without rows). Attributes:

    ``template``
        A capture of the header with no rows (units, rotation type, columns: every column when
        ``entities`` is None), or None when the
        take cannot be streamed (an entity is not in the take, or the header's units or rotation
        type are an error): iterating then reads the take whole and yields it as one block
        (the reader's error, if any, is raised then, as :func:`read_motive_csv` raises it).
    ``rows_hint``
        Set when iteration starts: the most rows the take can have (its data lines).
    ``capture``
        Set when iteration ends: the whole take's capture (frames, times, timecodes, header,
        ``extra``); without data columns when streamed (``extra["streamed"]`` True).
    """

    def __init__(self, path, entities=None, length_units: str | None = None) -> None:
        self.path = Path(path)
        self.entities, self.length_units = entities, length_units
        self.rows_hint: int | None = None
        self.capture: Capture | None = None
        try:
            with open(self.path, "rb") as fh:
                self._head = read_header(self.path, _header_bytes(fh))
        except OSError as exc:
            raise CaptureFormatError(f"cannot read the file: {exc.strerror}",
                                     path=self.path) from None
        self._keep = (list(range(len(self._head.columns))) if entities is None else
                      _kept_columns(self._head.columns, entities))
        self.template = (None if self._keep is None else
                         _stream_template(self.path, self._head, self._keep, length_units))

    @property
    def streamed(self) -> bool:
        """The blocks are pieces of the take (else one block: the whole take)."""
        return self.template is not None

    def __iter__(self):
        if self.template is None:
            cap = read_motive_csv(self.path, self.length_units, entities=self.entities)
            self.rows_hint = cap.n_frames
            self.capture = cap
            yield cap
            return
        head, keep, template = self._head, self._keep, self.template
        with open(self.path, "rb") as fh:
            rows, ordered = _scan_rows(fh, head.offset)
        if not ordered:                 # repeated or out-of-order frames: read whole, sorted
            cap = read_motive_csv(self.path, self.length_units, entities=self.entities)
            self.rows_hint = cap.n_frames
            self.capture = cap
            yield cap
            return
        try:
            with open(self.path, "rb") as fh:
                self.rows_hint = rows
                frame_f = np.empty(rows, dtype=np.float64)
                time = np.empty(rows, dtype=np.float64)
                codes: list = []
                pos = 0
                engine = "pyarrow"
                try:
                    for fr, tm, values, tc in _arrow_blocks(fh, head, keep):
                        k = fr.shape[0]
                        if pos + k > rows:
                            raise _SlowPass
                        frame_f[pos:pos + k] = fr
                        time[pos:pos + k] = tm
                        if tc is not None:
                            codes.append(tc)
                        if k:
                            yield replace(template, frame=fr.astype(np.int64), time=tm,
                                          data=values, timecode=None)
                        pos += k
                    parsed = (frame_f[:pos].astype(np.int64), time[:pos].copy(),
                              _timecodes(head, codes), None)
                except _SlowPass:
                    # the exact pass names a bad cell; when it reads the take (ragged padding
                    # lines), the rows after those already delivered follow as one block
                    frame, tm, timecode, data = _slow_pass(self.path, fh, head, keep)
                    if not (np.array_equal(frame[:pos], frame_f[:pos])
                            and np.array_equal(tm[:pos], time[:pos], equal_nan=True)):
                        raise CaptureFormatError(
                            f"the fast and the exact parser disagree on the first {pos} rows; "
                            "read the take whole (report this file)", path=self.path) from None
                    engine = "python"
                    if frame.size > pos:
                        yield replace(template, frame=frame[pos:], time=tm[pos:],
                                      data=data[pos:], timecode=None)
                    parsed = (frame, tm, timecode, None)
                    pos = frame.size
        except OSError as exc:
            raise CaptureFormatError(f"cannot read the file: {exc.strerror}",
                                     path=self.path) from None
        if pos == 0:
            yield replace(template, frame=np.zeros(0, np.int64), time=np.zeros(0),
                          data=np.zeros((0, len(keep))), timecode=None)
        self.capture = _capture(self.path, head, keep, parsed, engine, self.length_units,
                                streamed=True)


def iter_blocks(path, entities=None, length_units: str | None = None) -> MotiveBlocks:
    """The rows of a Motive CSV take, block by block: ``for block in iter_blocks(path, entities)``.

    Returns a :class:`MotiveBlocks` (an iterable of :class:`Capture` blocks whose ``capture``
    is the whole take's once the last block is read). Memory does not grow with the take but
    by its frame numbers, times and timecodes.
    """
    return MotiveBlocks(path, entities, length_units)


def _stream_template(path, head: _Header, keep: list[int], length_units) -> Capture | None:
    """A capture of the header with no rows for the blocks; None not to stream (a header whose
    units or rotation type are an error: raised after the rows are read, as a whole read does).
    """
    try:
        units, _, _ = _units(path, head.metadata, length_units)
        rotation_type, _ = _rotation_type(path, head.metadata, head.columns)
    except CaptureFormatError:
        return None
    return Capture(
        source=str(path), metadata=head.metadata, frame=np.zeros(0, np.int64), time=np.zeros(0),
        columns=tuple(head.columns[j] for j in keep), data=np.zeros((0, len(keep))),
        length_units=units, rotation_type=rotation_type,
    )
