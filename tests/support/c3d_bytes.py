"""C3D files byte by byte, independently of ezc3d and of phshape.io.c3d (test oracle).

Follows the C3D file format reference (c3d.org, "The C3D File Format User Guide"): a 512-byte
header of 16-bit words, a parameter section of groups and parameters, then frame-interleaved
point data (x, y, z, residual word per point) followed by the frame's analog samples. Only the
Intel processor format (parameter byte 4 == 84) is handled, which is what the samples use.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field

import numpy as np

INTEL = 84


@dataclass
class RawC3D:
    """What the bytes say: header words, parameters, and the points with their residual words."""

    n_points: int
    analog_per_frame: int
    first_frame: int
    last_frame: int
    scale: float
    data_start: int
    frame_rate: float
    params: dict = field(default_factory=dict)          # (GROUP, NAME) -> value
    xyz: np.ndarray | None = None                       # (n_frames, n_points, 3), scaled
    residual_word: np.ndarray | None = None             # (n_frames, n_points), raw 4th word

    @property
    def n_frames(self) -> int:
        return self.last_frame - self.first_frame + 1

    @property
    def invalid(self) -> np.ndarray:
        """Samples marked missing: negative residual word or a non-finite coordinate."""
        return (self.residual_word < 0) | ~np.all(np.isfinite(self.xyz), axis=2)


def _param_value(buf: bytes, pos: int, dtype: int, dims: tuple[int, ...]):
    n = int(np.prod(dims)) if dims else 1
    size = abs(dtype) * n
    raw = buf[pos:pos + size]
    if dtype == -1:
        if len(dims) <= 1:
            return raw.decode("latin-1").rstrip()
        width = dims[0]
        if width == 0:
            return [""] * int(np.prod(dims[1:]))
        return [raw[i * width:(i + 1) * width].decode("latin-1").rstrip()
                for i in range(n // width)]
    fmt = {1: "b", 2: "h", 4: "f"}[dtype]
    values = list(struct.unpack(f"<{n}{fmt}", raw))
    return values


def parse(data: bytes, *, read_points: bool = True) -> RawC3D:
    """Parse header, parameters and (optionally) the point block of an Intel C3D file."""
    param_block, key = data[0], data[1]
    if key != 0x50:
        raise ValueError("not a C3D file (byte 2 is not 0x50)")
    words = struct.unpack("<12h", data[2:26])
    n_points, analog, first, last = words[0], words[1], words[2], words[3]
    scale = struct.unpack("<f", data[12:16])[0]
    data_start = struct.unpack("<h", data[16:18])[0]
    rate = struct.unpack("<f", data[20:24])[0]
    raw = RawC3D(n_points, analog, first, last, scale, data_start, rate)

    base = (param_block - 1) * 512
    if data[base + 3] != INTEL:
        raise ValueError("only the Intel processor format is handled by this oracle")
    pos = base + 4
    groups: dict[int, str] = {}
    pending = []
    while True:
        nchars = struct.unpack("<b", data[pos:pos + 1])[0]
        if nchars == 0:
            break
        gid = struct.unpack("<b", data[pos + 1:pos + 2])[0]
        name = data[pos + 2:pos + 2 + abs(nchars)].decode("latin-1").upper()
        off_pos = pos + 2 + abs(nchars)
        offset = struct.unpack("<h", data[off_pos:off_pos + 2])[0]
        body = off_pos + 2
        if gid < 0:
            groups[-gid] = name
        else:
            dtype = struct.unpack("<b", data[body:body + 1])[0]
            ndims = data[body + 1]
            dims = tuple(data[body + 2:body + 2 + ndims])
            pending.append((gid, name, _param_value(data, body + 2 + ndims, dtype, dims)))
        if offset == 0:
            break
        pos = off_pos + offset
    for gid, name, value in pending:
        raw.params[(groups.get(gid, f"#{gid}"), name)] = value

    if read_points:
        n = raw.n_frames
        floats = scale < 0
        word = 4 if floats else 2
        per_frame = (4 * n_points + analog) * word
        start = (data_start - 1) * 512
        block = np.frombuffer(data, dtype="<f4" if floats else "<i2", count=n * per_frame // word,
                              offset=start).reshape(n, -1)
        pts = block[:, :4 * n_points].reshape(n, n_points, 4).astype(float)
        raw.xyz = pts[..., :3] * (1.0 if floats else abs(scale))
        raw.residual_word = pts[..., 3]
    return raw


# ---- a tiny writer for integer-storage files (what ezc3d's writer cannot make) ---------------

def _param(gid: int, name: str, dtype: int, dims: tuple[int, ...], payload: bytes) -> bytes:
    body = struct.pack("<bB", dtype, len(dims)) + bytes(dims) + payload + b"\x00"
    return struct.pack("<bb", len(name), gid) + name.encode() + struct.pack("<h", len(body) + 2) \
        + body


def _group(gid: int, name: str) -> bytes:
    body = b"\x00"
    return struct.pack("<bb", len(name), -gid) + name.encode() + struct.pack("<h", len(body) + 2) \
        + body


def _chars(values: list[str]) -> tuple[tuple[int, ...], bytes]:
    width = max(len(v) for v in values)
    return (width, len(values)), b"".join(v.ljust(width).encode() for v in values)


def write_int_c3d(labels: list[str], xyz_units: np.ndarray, *, scale: float, rate: float,
                  first_frame: int, units, invalid: np.ndarray | None = None,
                  frames_param: str = "int16", header_last: int | None = None) -> bytes:
    """An Intel, integer-storage C3D file (POINT:SCALE > 0) with no analog data.

    ``frames_param`` says how the frame count is stored in the parameters, as different
    writers do: ``int16`` (POINT:FRAMES), ``float`` (POINT:FRAMES as a float), ``long``
    (POINT:LONG_FRAMES, a float), ``trial`` (TRIAL:ACTUAL_START_FIELD/END_FIELD, two 16-bit
    words each) or ``none``; ``header_last`` overrides the header's last-frame word.

    ``xyz_units`` (n_frames, n_points, 3) are in the file's units and must be multiples of
    ``scale``; ``units`` is one string or a list with one entry per point (POINT:UNITS);
    ``invalid`` marks samples written with residual word -1.
    """
    n, k, _ = xyz_units.shape
    ints = np.round(xyz_units / scale).astype("<i2")
    resid = np.zeros((n, k), dtype="<i2")
    resid[:, :] = 1  # residual 1 * scale, camera mask 0
    if invalid is not None:
        resid[invalid] = -1
        ints[invalid] = 0
    lab_dims, lab_bytes = _chars(labels)
    if isinstance(units, str):
        unit_dims, unit_bytes = (len(units),), units.encode()
    else:
        unit_dims, unit_bytes = _chars(list(units))
    params_wo_start = [
        _group(1, "POINT"),
        _param(1, "USED", 2, (), struct.pack("<h", k)),
        _param(1, "SCALE", 4, (), struct.pack("<f", scale)),
        _param(1, "RATE", 4, (), struct.pack("<f", rate)),
        *{"int16": [_param(1, "FRAMES", 2, (), struct.pack("<h", n))],
          "float": [_param(1, "FRAMES", 4, (), struct.pack("<f", n))],
          "long": [_param(1, "LONG_FRAMES", 4, (), struct.pack("<f", n))],
          "trial": [_group(3, "TRIAL"),
                    _param(3, "ACTUAL_START_FIELD", 2, (2,), struct.pack(
                        "<HH", first_frame & 0xFFFF, first_frame >> 16)),
                    _param(3, "ACTUAL_END_FIELD", 2, (2,), struct.pack(
                        "<HH", (first_frame + n - 1) & 0xFFFF, (first_frame + n - 1) >> 16))],
          "none": []}[frames_param],
        _param(1, "LABELS", -1, lab_dims, lab_bytes),
        _param(1, "UNITS", -1, unit_dims, unit_bytes),
        _group(2, "ANALOG"),
        _param(2, "USED", 2, (), struct.pack("<h", 0)),
        _param(2, "RATE", 4, (), struct.pack("<f", rate)),
    ]
    # DATA_START goes last so its value can be computed from the section's size.
    section = b"".join(params_wo_start)
    start_param_len = len(_param(1, "DATA_START", 2, (), struct.pack("<h", 0)))
    n_blocks = (4 + len(section) + start_param_len + 2 + 511) // 512
    data_start = 2 + n_blocks
    section += _param(1, "DATA_START", 2, (), struct.pack("<h", data_start))
    section += struct.pack("<bb", 0, 0)  # end of parameters
    params = struct.pack("<BBBB", 1, 80, n_blocks, INTEL) + section
    params = params.ljust(512 * n_blocks, b"\x00")

    header = bytearray(512)
    header[0], header[1] = 2, 0x50
    last = first_frame + n - 1 if header_last is None else header_last
    struct.pack_into("<hhHHh", header, 2, k, 0, first_frame, last, 0)
    struct.pack_into("<f", header, 12, scale)
    struct.pack_into("<hh", header, 16, data_start, 0)
    struct.pack_into("<f", header, 20, rate)
    frames = np.concatenate([ints, resid[..., None]], axis=2).reshape(n, -1).astype("<i2")
    body = frames.tobytes()
    body = body.ljust(((len(body) + 511) // 512) * 512, b"\x00")
    return bytes(header) + params + body


# ---- the same file in another processor format ---------------------------------------------

def _float_bytes(raw: bytes, processor: int) -> bytes:
    v = np.frombuffer(raw, dtype="<f4")
    if processor == 86:                                   # MIPS: big-endian IEEE
        return v.astype(">f4").tobytes()
    # DEC (VAX F-float): the IEEE bytes of 4 * v with the two 16-bit words swapped (C3D User
    # Guide: DEC floats are 4 x the IEEE value, high word first)
    c = np.frombuffer((v * np.float32(4)).astype("<f4").tobytes(), np.uint8).reshape(-1, 4)
    return c[:, [2, 3, 0, 1]].tobytes()


def _int_bytes(raw: bytes, processor: int) -> bytes:
    v = np.frombuffer(raw, dtype="<i2")
    return v.astype(">i2").tobytes() if processor == 86 else raw


def to_processor(data: bytes, processor: int) -> bytes:
    """An Intel C3D file (float storage, header words and parameters) rewritten for the DEC (85)
    or MIPS (86) processor format: every int16 word and float the readers use is re-encoded."""
    buf = bytearray(data)
    buf[2:12] = _int_bytes(bytes(buf[2:12]), processor)
    buf[12:16] = _float_bytes(bytes(buf[12:16]), processor)
    buf[16:20] = _int_bytes(bytes(buf[16:20]), processor)
    buf[20:24] = _float_bytes(bytes(buf[20:24]), processor)
    base = (data[0] - 1) * 512
    assert data[base + 3] == INTEL
    buf[base + 3] = processor
    pos = base + 4
    while True:
        nchars, gid = struct.unpack("<bb", data[pos:pos + 2])
        if nchars == 0:
            break
        off_pos = pos + 2 + abs(nchars)
        offset = struct.unpack("<h", data[off_pos:off_pos + 2])[0]
        buf[off_pos:off_pos + 2] = _int_bytes(data[off_pos:off_pos + 2], processor)
        if gid > 0:
            body = off_pos + 2
            dtype, ndims = struct.unpack("<bB", data[body:body + 2])
            dims = tuple(data[body + 2:body + 2 + ndims])
            at = body + 2 + ndims
            size = abs(dtype) * (int(np.prod(dims)) if dims else 1)
            if dtype == 2:
                buf[at:at + size] = _int_bytes(data[at:at + size], processor)
            elif dtype == 4:
                buf[at:at + size] = _float_bytes(data[at:at + size], processor)
        if offset == 0:
            break
        pos = off_pos + offset
    raw = parse(data, read_points=False)
    assert raw.scale < 0, "float storage only"
    start = (raw.data_start - 1) * 512
    n = raw.n_frames * (4 * raw.n_points + raw.analog_per_frame) * 4
    buf[start:start + n] = _float_bytes(data[start:start + n], processor)
    return bytes(buf)
