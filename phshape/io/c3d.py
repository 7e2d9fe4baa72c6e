"""C3D, the motion-capture interchange format (Vicon, Qualisys, Optotrak, Motive): read and write.

Reading is phshape's own (:func:`scan_c3d`, :func:`read_points`; C3D User Guide, c3d.org): the
header and the whole parameter section are parsed and checked byte by byte, so a corrupt file is
an error naming the file and the byte (ezc3d 1.7 dies with a segmentation fault on some of them,
and refuses valid files that store ``POINT:FRAMES`` as a float), then the point block is read with
numpy (Intel, DEC and MIPS processor formats, integer storage scaled by ``POINT:SCALE``, float
storage). Writing goes through `ezc3d <https://github.com/pyomeca/ezc3d>`_. This module maps a
file to a :class:`~phshape.take.capture.Capture`:

* every POINT is a ``Marker`` entity with ``Position`` X/Y/Z columns, named by ``POINT:LABELS``
  (then ``LABELS2``, ``LABELS3``, ... for files with more than 255 points) exactly as written, so
  ``Subject:marker`` prefixes stay part of the name; an empty label becomes ``Point<k>`` and a
  repeated one ``<label>#<k>`` (with a warning). Points that ``POINT:ANGLES``, ``FORCES``,
  ``MOMENTS``, ``POWERS`` or ``SCALARS`` list (model outputs, not markers) are kept as
  ``Model Output`` entities, outside the length unit;
* frame numbers are the file's own: the header's first frame (1-based, as C3D counts; the
  ``TRIAL:ACTUAL_START_FIELD`` parameter when the 16-bit header field is saturated) onward;
  ``time = (frame - first_frame) / rate`` in seconds. The frame count is ``POINT:FRAMES`` (or
  ``POINT:LONG_FRAMES``, or the ``TRIAL`` start/end fields), bounded by what the data section
  holds, over the header's last-frame word (an NDI Optotrak export says 1149 there and holds
  29 frames); where they disagree the capture's ``extra["warnings"]`` says so, and these
  warnings reach ``--strict``, manifests and ``inspect --json``;
* names (labels, units, manufacturer) are decoded as UTF-8, else Latin-1;
* the length unit comes from ``POINT:UNITS`` (``mm``, ``cm``, ``m``, case and spaces ignored).
  A per-point ``UNITS`` list (one entry per point, as some systems write) that mixes units is
  converted to millimetres;
* a sample is missing (NaN) when its residual word is negative or a coordinate is not finite,
  and also when it is stored as exactly (0, 0, 0): some writers (BTK-based tools, some
  exporters) store gaps as zeros with a valid residual, so the zeros are the only sign of a gap
  there. A real marker never sits at exactly the origin to
  the last bit; the count is kept in ``extra["zero_samples_as_missing"]`` and ``inspect`` says so;
* analog channels are not read as data; their count and rate are recorded in ``extra``
  (``analog_channels``, ``analog_rate``) so that ``phshape inspect`` can say they are there.

The writer (:func:`write_c3d`) writes markers only, float storage, through a temporary sibling
file (:mod:`phshape.io.atomic`).
"""

from __future__ import annotations

import logging
import struct
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import ezc3d
import numpy as np

from phshape.errors import CaptureFormatError
from phshape.io.atomic import atomic_path
from phshape.take.capture import MM_PER_UNIT, MOTIVE_UNIT_NAMES, Capture, ColumnKey

log = logging.getLogger(__name__)

#: Byte 2 of every C3D file (the header's key word, ``0x50``).
C3D_KEY = 0x50
_UNIT_ALIASES = {"mm": "mm", "millimeters": "mm", "millimetres": "mm", "cm": "cm",
                 "centimeters": "cm", "centimetres": "cm", "m": "m", "meters": "m", "metres": "m"}
_MODEL_OUTPUT_GROUPS = ("ANGLES", "FORCES", "MOMENTS", "POWERS", "SCALARS", "REACTIONS")
_UNIT_CODES = {v: k for k, v in MOTIVE_UNIT_NAMES.items()}


def is_c3d_header(head: bytes) -> bool:
    """True if ``head`` (the file's first bytes) starts like a C3D file (byte 2 is 0x50)."""
    return len(head) >= 2 and head[1] == C3D_KEY and head[0] >= 1


def _labels(layout: C3DLayout, n_points: int, warns: list[str], file: str) -> list[str]:
    labels: list[str] = []
    for key in ["LABELS", *(f"LABELS{i}" for i in range(2, 100))]:
        more = layout.value("POINT", key)
        if more is None:
            break
        labels += [s.strip() for s in _strings(more)]
    labels = labels[:n_points]
    labels += [""] * (n_points - len(labels))
    out, seen = [], {}
    for i, label in enumerate(labels):
        name = label or f"Point{i + 1}"
        if name in seen:
            seen[name] += 1
            new = f"{name}#{seen[name]}"
            warns.append(f"{file}: POINT {i + 1} repeats the label {name!r}; it is named {new!r}")
            name = new
        else:
            seen[name] = 1
        out.append(name)
    return out


def _unit_code(path, text: str) -> str:
    code = _UNIT_ALIASES.get(str(text).strip().lower())
    if code is None:
        raise CaptureFormatError(
            f"POINT:UNITS {text!r} is not a length unit phshape knows (mm, cm, m)", path=path)
    return code


def _point_units(path, layout: C3DLayout, n_points: int, is_marker: np.ndarray):
    """(unit of the data, per-point mm factors or None, the file's unit text)."""
    units = _strings(layout.value("POINT", "UNITS"))
    if not any(u.strip() for u in units):
        return None, None, None
    if len(units) == 1 or n_points == 0:
        return _unit_code(path, units[0]), None, units[0].strip()
    if len(units) != n_points:
        raise CaptureFormatError(
            f"POINT:UNITS has {len(units)} entries for {n_points} points (expected 1 or one per "
            "point)", path=path)
    codes = [_unit_code(path, u) if m else "mm" for u, m in zip(units, is_marker)]
    marker_codes = {c for c, m in zip(codes, is_marker) if m}
    if len(marker_codes) <= 1:
        return (marker_codes.pop() if marker_codes else "mm"), None, ",".join(units)
    factors = np.array([MM_PER_UNIT[c] for c in codes])
    return "mm", factors, ",".join(units)


#: Processor types of the parameter section's byte 4 and their word order (DEC: little-endian
#: integers, VAX floats).
_PROCESSORS = {84: "<", 85: "<", 86: ">"}
_DATA_TYPES = {-1: 1, 1: 1, 2: 2, 4: 4}


def decode_name(raw: bytes) -> str:
    """Text of a C3D name or string: UTF-8, else Latin-1 (every byte is a Latin-1 character).

    Writers store labels in their platform's code page; a Latin-1 byte (``é`` = 0xE9) is not
    UTF-8, and passing it on undecoded makes ``inspect --json`` print invalid UTF-8. NUL padding
    and trailing spaces are dropped.
    """
    raw = raw.split(b"\x00", 1)[0]
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        text = raw.decode("latin-1")
    return text.rstrip()


def _floats(raw: bytes, order: str, processor: int) -> np.ndarray:
    """4-byte floats in the file's processor format (DEC/VAX F-floats: words swapped, x 4)."""
    if processor == 85:
        b = np.frombuffer(raw, dtype=np.uint8).reshape(-1, 4)[:, [2, 3, 0, 1]]
        return np.frombuffer(b.tobytes(), dtype="<f4").astype(float) / 4.0
    return np.frombuffer(raw, dtype=f"{order}f4").astype(float)


@dataclass(frozen=True)
class C3DLayout:
    """What a C3D file's header and parameter section say, parsed and checked byte by byte.

    ``params`` maps ``(GROUP, NAME)`` (upper case) to a list of numbers, a string (1-D char
    data) or a list of strings (2-D char data); ``param_at`` gives the byte offset of each
    parameter's record (for messages). ``n_frames`` is the frame count phshape reads (see
    :func:`scan_c3d`), ``header_frames`` the header's own count.
    """

    processor: int
    order: str
    n_points: int
    analog_per_frame: int
    header_first: int
    header_last: int
    scale: float
    data_start: int
    frame_rate: float
    section_start: int
    section_end: int
    params: dict
    param_at: dict
    frame_bytes: int
    capacity: int
    n_frames: int
    first_frame: int
    warnings: tuple = ()

    @property
    def header_frames(self) -> int:
        return self.header_last - self.header_first + 1

    def value(self, group: str, name: str, default=None):
        return self.params.get((group, name), default)


class _Bytes:
    """Bounds-checked reads of the file's first bytes, every failure naming its byte offset."""

    def __init__(self, name: str, buf: bytes, size: int) -> None:
        self.name, self.buf, self.size = name, buf, size

    def fail(self, at: int, what: str):
        return CaptureFormatError(f"parameter section, byte {at}: {what}", path=self.name)

    def take(self, at: int, n: int, limit: int, what: str) -> bytes:
        if at < 0 or at + n > limit:
            if limit >= len(self.buf) and at + n > self.size:
                raise CaptureFormatError(
                    f"truncated C3D file: {self.size} bytes; {what} at byte {at} needs {n} "
                    f"byte{'s' if n != 1 else ''} more than the file holds", path=self.name)
            raise self.fail(at, f"{what} ({n} bytes) runs past the end of the parameter "
                                f"section (byte {limit})")
        return self.buf[at:at + n]


def _record_value(rd: _Bytes, at: int, limit: int, dtype: int, dims: tuple, order: str,
                  processor: int):
    n = int(np.prod(dims, dtype=np.int64)) if dims else 1
    raw = rd.take(at, _DATA_TYPES[dtype] * n, limit, "the parameter's data")
    if dtype == -1:
        if len(dims) <= 1:
            return decode_name(raw)
        width = dims[0]
        count = n // width if width else int(np.prod(dims[1:], dtype=np.int64))
        return [decode_name(raw[i * width:(i + 1) * width]) for i in range(count)]
    if dtype == 1:
        return [int(v) for v in np.frombuffer(raw, dtype=np.int8)]
    if dtype == 2:
        return [int(v) for v in np.frombuffer(raw, dtype=f"{order}i2")]
    return [float(v) for v in _floats(raw, order, processor)]


def _parse_parameters(rd: _Bytes, start: int, end: int, order: str, processor: int):
    """Every group and parameter record of the section ``[start, end)``; raises on the first
    record that does not fit (signed name lengths, next-record offsets, data types, dims)."""
    groups: dict[int, str] = {}
    pending = []
    pos = start + 4
    while pos < end:
        nchars, gid = struct.unpack("bb", rd.take(pos, 2, end, "a record's name length and id"))
        if nchars == 0 or gid == 0:
            break                                   # the end of the records (zero padding)
        name_raw = rd.take(pos + 2, abs(nchars), end, "a record's name")
        name = decode_name(name_raw).upper()
        if len(name) > 24 or not name.isprintable():    # shown in messages: keep it short
            name = repr(name[:24])
        if not name:
            raise rd.fail(pos + 2, "a record with an empty name")
        off_at = pos + 2 + abs(nchars)
        offset = struct.unpack(f"{order}h", rd.take(off_at, 2, end, f"{name}'s next-record "
                                                   "offset"))[0]
        if offset < 0 or (offset > 0 and off_at + offset > end):
            raise rd.fail(off_at, f"{name}'s next-record offset {offset} points outside the "
                                  f"parameter section (bytes {start}-{end})")
        if 0 < offset < 2:
            raise rd.fail(off_at, f"{name}'s next-record offset {offset} is too small")
        limit = off_at + offset if offset else end
        body = off_at + 2
        if gid < 0:
            desc_n = rd.take(body, 1, limit, f"group {name}'s description length")[0]
            rd.take(body + 1, desc_n, limit, f"group {name}'s description")
            if -gid in groups and groups[-gid] != name:
                raise rd.fail(pos, f"group id {-gid} is used by both {groups[-gid]} and {name}")
            groups[-gid] = name
        else:
            dtype, ndims = struct.unpack("bB", rd.take(body, 2, limit, f"parameter {name}'s "
                                                       "data type"))
            if dtype not in _DATA_TYPES:
                raise rd.fail(body, f"parameter {name} has data type {dtype} (C3D has -1, 1, 2 "
                                    "and 4)")
            if ndims > 7:
                raise rd.fail(body + 1, f"parameter {name} has {ndims} dimensions (at most 7)")
            dims = tuple(rd.take(body + 2, ndims, limit, f"parameter {name}'s dimensions"))
            at = body + 2 + ndims
            value = _record_value(rd, at, limit, dtype, dims, order, processor)
            size = _DATA_TYPES[dtype] * (int(np.prod(dims, dtype=np.int64)) if dims else 1)
            desc_n = rd.take(at + size, 1, limit, f"parameter {name}'s description length")[0]
            rd.take(at + size + 1, desc_n, limit, f"parameter {name}'s description")
            pending.append((gid, name, value, pos))
        if offset == 0:
            break
        pos = off_at + offset
    params, where = {}, {}
    for gid, name, value, at in pending:
        group = groups.get(gid)
        if group is None:
            raise rd.fail(at, f"parameter {name} belongs to group {gid}, which the section does "
                              "not define")
        params[(group, name)] = value
        where[(group, name)] = at
    return params, where


def _int_param(params: dict, group: str, name: str) -> int | None:
    """A count stored as int16 (read unsigned: writers store up to 65535) or as a float."""
    value = params.get((group, name))
    if not isinstance(value, list) or not value:
        return None
    v = value[0]
    if isinstance(v, float):
        return int(v) if np.isfinite(v) and 0 <= v < 2**31 and v == int(v) else None
    return int(v) & 0xFFFF


def _field(params: dict, name: str) -> int | None:
    """``TRIAL:ACTUAL_START_FIELD``/``END_FIELD``: a 32-bit number in two 16-bit words."""
    value = params.get(("TRIAL", name))
    if not isinstance(value, list) or len(value) < 2:
        return None
    if all(isinstance(v, int) for v in value[:2]):
        return (int(value[0]) & 0xFFFF) + 65536 * (int(value[1]) & 0xFFFF)
    return None


def scan_c3d(path, buf: bytes, size: int) -> C3DLayout:
    """Parse and check a C3D file's header and whole parameter section (before ezc3d reads it).

    ``buf`` is the file's first bytes up to the end of the parameter section (or all of them),
    ``size`` the file's length. Everything ezc3d would trust is checked: the 512-byte header,
    the parameter section's start block, its block count and processor type (84 Intel,
    85 DEC, 86 MIPS), each group and parameter record (signed name length, next-record offset
    inside the section, data type -1/1/2/4, at most 7 dimensions, data inside the record), the
    data start block and the header's counts against ``POINT:USED``.

    The frame count read is the one the data section can hold: ``POINT:FRAMES`` (an int16,
    read unsigned, or a float), else ``POINT:LONG_FRAMES``, else the ``TRIAL:ACTUAL_START_FIELD``
    / ``ACTUAL_END_FIELD`` pair, else the header's first/last frame words; a file holding fewer
    frames than that is read to its last whole frame. Where they disagree a warning says so
    (``warnings``).

    Raises
    ------
    CaptureFormatError
        Naming the file and, for the parameter section, the byte offset of what is wrong.
    """
    name = str(path)
    rd = _Bytes(name, buf, size)
    if size < 512 or len(buf) < 512:
        raise CaptureFormatError(f"truncated C3D file: {size} bytes, shorter than its 512-byte "
                                 "header", path=name)
    if buf[1] != C3D_KEY:
        raise CaptureFormatError(f"header, byte 1: {buf[1]} is not the C3D key 80 (0x50): not a "
                                 "C3D file", path=name)
    param_block = buf[0]
    if param_block < 2:
        raise CaptureFormatError(f"header, byte 0: the parameter section starts at block "
                                 f"{param_block} (block 1 is the header)", path=name)
    start = (param_block - 1) * 512
    if size < start + 4:
        raise CaptureFormatError(f"truncated C3D file: {size} bytes, no parameter section at "
                                 f"block {param_block}", path=name)
    n_blocks, processor = buf[start + 2], buf[start + 3]
    if processor not in _PROCESSORS:
        raise rd.fail(start + 3, f"processor type {processor} (C3D has 84 Intel, 85 DEC, "
                                 "86 MIPS)")
    if n_blocks < 1:
        raise rd.fail(start + 2, "the parameter section has 0 blocks")
    end = start + 512 * n_blocks
    if end > size:
        raise CaptureFormatError(f"truncated C3D file: {size} bytes, its parameter section "
                                 f"({n_blocks} blocks from block {param_block}) ends at byte "
                                 f"{end}", path=name)
    order = _PROCESSORS[processor]
    n_points, analog, first, last = struct.unpack(f"{order}4H", buf[2:10])
    data_start = struct.unpack(f"{order}H", buf[16:18])[0]
    scale, rate = _floats(buf[12:16] + buf[20:24], order, processor)
    # Records may run past the declared block count up to the data (some writers count short).
    limit = max(end, min((data_start - 1) * 512, size, len(buf)))
    params, where = _parse_parameters(rd, start, limit, order, processor)

    def header_fail(what: str):
        return CaptureFormatError(f"header: {what}", path=name)

    if not np.isfinite(scale) or scale == 0:
        raise header_fail(f"the scale factor is {scale:g} (a finite, non-zero number expected)")
    if not (np.isfinite(rate) and rate > 0):
        raise header_fail(f"the frame rate is {rate:g} Hz (a positive number expected)")
    used = _int_param(params, "POINT", "USED")
    if used is not None and used != n_points:
        raise header_fail(f"{n_points} points, but POINT:USED says {used}")
    if analog and n_points == 0 and analog > 65535:
        raise header_fail(f"{analog} analog samples per frame")
    data_offset = (data_start - 1) * 512
    if data_start < 2 or data_offset < end:
        raise header_fail(f"the data start at block {data_start} overlaps the header or the "
                          f"parameter section (blocks 1-{end // 512})")
    word = 4 if scale < 0 else 2
    frame_bytes = (4 * n_points + analog) * word
    capacity = max(size - data_offset, 0) // frame_bytes if frame_bytes else 0
    warns: list[str] = []
    header_frames = last - first + 1 if last >= first else 0
    param_frames, which = None, ""
    for label, value in (
            ("POINT:FRAMES", _int_param(params, "POINT", "FRAMES")),
            ("POINT:LONG_FRAMES", _int_param(params, "POINT", "LONG_FRAMES")),
    ):
        if value is not None and not (label == "POINT:FRAMES" and value == 65535):
            param_frames, which = value, label
            break
    f0, f1 = _field(params, "ACTUAL_START_FIELD"), _field(params, "ACTUAL_END_FIELD")
    if param_frames is None and f0 is not None and f1 is not None and f1 >= f0:
        param_frames, which = f1 - f0 + 1, "TRIAL:ACTUAL_START_FIELD/END_FIELD"
    n_frames = header_frames if param_frames is None else param_frames
    if param_frames is not None and param_frames != header_frames and last < 65535:
        warns.append(f"{name}: the header's first/last frame words say {header_frames} frames, "
                     f"{which} says {param_frames}; reading {which}")
    if frame_bytes and n_frames > capacity:
        warns.append(f"{name}: {n_frames} frames announced, the file holds data for "
                     f"{capacity} (a cut or truncated file?); reading {capacity}")
        n_frames = capacity
    if not frame_bytes:
        n_frames = 0 if n_points == 0 else n_frames
    first_frame = first if first > 0 else 1
    if first >= 65535 and f0 is not None:
        first_frame = f0        # the 16-bit header field is saturated on long takes
    return C3DLayout(processor=processor, order=order, n_points=n_points,
                     analog_per_frame=analog, header_first=first, header_last=last, scale=scale,
                     data_start=data_start, frame_rate=float(rate), section_start=start,
                     section_end=end, params=params, param_at=where, frame_bytes=frame_bytes,
                     capacity=capacity, n_frames=int(n_frames), first_frame=int(first_frame),
                     warnings=tuple(warns))


def _read_layout(path: Path) -> C3DLayout:
    """:func:`scan_c3d` of the file's header, parameter section and any blocks up to the data."""
    name = str(path)
    try:
        size = path.stat().st_size
        with open(path, "rb") as fh:
            head = fh.read(512)
            if len(head) == 512 and head[0] >= 2:
                head += fh.read((head[0] - 1) * 512 + 4 - len(head))
                if len(head) == (head[0] - 1) * 512 + 4:
                    order = _PROCESSORS.get(head[-1], "<")
                    data_start = struct.unpack(f"{order}H", head[16:18])[0]
                    want = max(len(head) - 4 + 512 * head[-2], (data_start - 1) * 512)
                    head += fh.read(max(want - len(head), 0))
    except OSError as exc:
        raise CaptureFormatError(f"cannot read the file: {exc.strerror}", path=name) from None
    return scan_c3d(path, head, size)


def _strings(value) -> list[str]:
    if value is None:
        return []
    if isinstance(value, str):
        return [value]
    return [str(v) for v in value]


def read_points(path: Path, layout: C3DLayout) -> tuple[np.ndarray, np.ndarray]:
    """Positions ``(n_frames, n_points, 3)`` (in the file's unit) and the missing mask
    ``(n_frames, n_points)`` of the ``layout.n_frames`` frames the file holds.

    Frames are interleaved: ``4 * n_points`` words (x, y, z, residual word) then the frame's
    analog samples. Integer storage (``scale > 0``) holds int16 multiples of ``scale``; float
    storage holds the coordinates themselves. A negative residual word marks a missing sample
    (C3D User Guide), as does a non-finite coordinate.
    """
    n, k = layout.n_frames, layout.n_points
    if n == 0 or k == 0:
        return np.zeros((n, k, 3)), np.zeros((n, k), dtype=bool)
    floats = layout.scale < 0
    word = 4 if floats else 2
    per_frame = layout.frame_bytes // word
    offset = (layout.data_start - 1) * 512
    try:
        with open(path, "rb") as fh:
            fh.seek(offset)
            raw = fh.read(n * layout.frame_bytes)
    except OSError as exc:
        raise CaptureFormatError(f"cannot read the file: {exc.strerror}", path=path.name) from None
    if len(raw) < n * layout.frame_bytes:   # the file changed since it was scanned
        raise CaptureFormatError(f"truncated C3D file: the data of {n} frames ends past its "
                                 "end", path=path.name)
    if floats:
        block = _floats(raw, layout.order, layout.processor).reshape(n, per_frame)
    else:
        block = np.frombuffer(raw, dtype=f"{layout.order}i2").reshape(n, per_frame)
    pts = block[:, :4 * k].reshape(n, k, 4).astype(float)
    xyz = pts[..., :3] if floats else pts[..., :3] * abs(layout.scale)
    missing = (pts[..., 3] < 0) | ~np.all(np.isfinite(xyz), axis=2)
    xyz[missing] = np.nan
    return xyz, missing


def read_c3d(path, length_units: str | None = None) -> Capture:
    """Read a C3D file's markers into a :class:`Capture` (see the module docstring).

    The header and the whole parameter section are parsed and checked first
    (:func:`scan_c3d`), so that a corrupt file is an error naming the byte, never a crash
    inside ezc3d; ezc3d then reads the point data.

    Parameters
    ----------
    path : str or Path
    length_units : {"m", "cm", "mm", "auto"} or None
        Overrides the file's ``POINT:UNITS`` (or supplies it when the file has none).

    Raises
    ------
    CaptureFormatError
        If the file cannot be parsed, or a unit is unknown (naming the file).
    """
    path = Path(path)
    name = str(path)
    layout = _read_layout(path)
    xyz, _ = read_points(path, layout)
    n_points, n_frames = layout.n_points, layout.n_frames
    warns = list(layout.warnings)
    labels = _labels(layout, n_points, warns, name)
    outputs = set()
    for group in _MODEL_OUTPUT_GROUPS:
        outputs.update(s.strip() for s in _strings(layout.value("POINT", group)))
    is_marker = np.array([lab not in outputs for lab in labels], dtype=bool)

    units, factors, unit_text = _point_units(name, layout, n_points, is_marker)
    zeros = np.all(xyz == 0.0, axis=2) & is_marker[None, :]
    n_zero = int(zeros.sum())
    if n_zero:
        xyz[zeros] = np.nan
        log.info("%s: %d marker samples stored as (0, 0, 0) are read as missing", name, n_zero)
    if factors is not None:
        xyz *= factors[None, :, None]
    source = "file" if units else None
    if length_units not in (None, "", "auto"):
        if length_units not in MM_PER_UNIT:
            raise CaptureFormatError(
                f"length unit must be one of m, cm, mm, got {length_units!r}", path=name)
        if units and units != length_units:
            log.info("%s: POINT:UNITS says %s; using %s as requested", name, unit_text,
                     length_units)
        units, source = length_units, "override"

    rate = layout.frame_rate
    first = layout.first_frame
    frame = np.arange(first, first + n_frames, dtype=np.int64)
    time = (frame - first) / rate
    columns = []
    for label, marker in zip(labels, is_marker):
        kind, prop = ("Marker", "Position") if marker else ("Model Output", "Value")
        columns += [ColumnKey(kind, label, prop, axis) for axis in "XYZ"]
    data = xyz.reshape(n_frames, 3 * n_points)

    maker = " ".join(v[0].strip() for v in (_strings(layout.value("MANUFACTURER", k)) for k in
                                            ("COMPANY", "SOFTWARE", "VERSION_LABEL"))
                     if v and v[0].strip())
    rate_text = f"{rate:g}"
    metadata = {"Capture Frame Rate": rate_text, "Export Frame Rate": rate_text,
                "Coordinate Space": "Global"}
    if units and source == "file":
        metadata["Length Units"] = _UNIT_CODES[units]
    if maker:
        metadata["Manufacturer"] = maker
    n_analog = _int_param(layout.params, "ANALOG", "USED") or 0
    analog_rate = None
    if n_analog:
        per_frame = layout.analog_per_frame / n_analog
        analog_rate = float(rate * per_frame) if per_frame else None
    extra = {
        "reader": "c3d",
        "length_units_source": source,
        "file_length_units": unit_text,
        "rotation_type_assumed": False,
        "analog_channels": n_analog,
        "analog_rate": analog_rate,
        "model_outputs": int((~is_marker).sum()),
        "zero_samples_as_missing": n_zero,
        "first_frame": first,
        "reader_warnings": warns,
    }
    return Capture(source=str(path), metadata=metadata, frame=frame, time=time,
                   columns=tuple(columns), data=data, length_units=units,
                   rotation_type="Quaternion", extra=extra)


def write_c3d(path, labels: Sequence[str], points, *, frame_rate: float, first_frame: int = 1,
              length_units: str = "mm", header_last_frame: int | None = None) -> Path:
    """Write markers as a C3D file (float storage), atomically.

    Parameters
    ----------
    path : path-like
    labels : sequence of str, length n_points
        ``POINT:LABELS`` (``Subject:marker`` names are fine).
    points : array_like, shape (n_frames, n_points, 3)
        Positions in ``length_units``; NaN marks a missing sample (written with residual -1).
    frame_rate : float
        ``POINT:RATE``, Hz.
    first_frame : int
        The header's first frame (1-based, as C3D counts).
    length_units : {"mm", "cm", "m"}
    header_last_frame : int, optional
        The header's last-frame word when it must disagree with ``POINT:FRAMES`` and the data
        (default: the last frame written). Some real exports (an NDI Optotrak one: 29 frames,
        header word 1149) carry such a word; this writes that quirk so readers can be tested.

    Returns
    -------
    Path
    """
    path = Path(path)
    pts = np.asarray(points, dtype=float)
    labels = [str(s) for s in labels]
    if pts.ndim != 3 or pts.shape[1:] != (len(labels), 3):
        raise ValueError(f"`points` must have shape (n_frames, {len(labels)}, 3), "
                         f"got {pts.shape}.")
    if length_units not in MM_PER_UNIT:
        raise ValueError(f"`length_units` must be one of mm, cm, m, got {length_units!r}.")
    if first_frame < 1:
        raise ValueError(f"`first_frame` must be >= 1, got {first_frame}.")
    missing = ~np.all(np.isfinite(pts), axis=2)                    # (n_frames, n_points)
    c3d = ezc3d.c3d()
    c3d["parameters"]["POINT"]["RATE"]["value"] = [float(frame_rate)]
    c3d["parameters"]["POINT"]["LABELS"]["value"] = tuple(labels)
    c3d["parameters"]["POINT"]["UNITS"]["value"] = [length_units]
    data = np.ones((4, len(labels), pts.shape[0]))
    data[:3] = np.transpose(np.where(missing[..., None], np.nan, pts), (2, 1, 0))
    c3d["data"]["points"] = data
    c3d["data"]["meta_points"]["residuals"] = np.where(missing.T, -1.0, 0.0)[None]
    c3d["header"]["points"]["first_frame"] = int(first_frame) - 1
    with atomic_path(path, suffix=".c3d") as tmp:
        c3d.write(str(tmp))
        if header_last_frame is not None:
            if not 0 <= int(header_last_frame) <= 65535:
                raise ValueError(f"`header_last_frame` must fit 16 bits, got {header_last_frame}.")
            with open(tmp, "r+b") as fh:                    # ezc3d writes Intel files
                fh.seek(8)
                fh.write(struct.pack("<H", int(header_last_frame)))
    return path


__all__ = ["C3D_KEY", "is_c3d_header", "read_c3d", "write_c3d"]
