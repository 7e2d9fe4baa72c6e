"""C3D, the motion-capture interchange format (Vicon, Qualisys, Optotrak, Motive): read and write.

Reading and writing go through `ezc3d <https://github.com/pyomeca/ezc3d>`_ (maintained, wheels for
every platform, handles Intel/DEC/MIPS processor formats, integer and float storage and the
``POINT:SCALE`` factor). This module maps a file to a :class:`~phshape.take.capture.Capture`:

* every POINT is a ``Marker`` entity with ``Position`` X/Y/Z columns, named by ``POINT:LABELS``
  (then ``LABELS2``, ``LABELS3``, ... for files with more than 255 points) exactly as written, so
  ``Subject:marker`` prefixes stay part of the name; an empty label becomes ``Point<k>`` and a
  repeated one ``<label>#<k>`` (with a warning). Points that ``POINT:ANGLES``, ``FORCES``,
  ``MOMENTS``, ``POWERS`` or ``SCALARS`` list (model outputs, not markers) are kept as
  ``Model Output`` entities, outside the length unit;
* frame numbers are the file's own: the header's first frame (1-based, as C3D counts; the
  ``TRIAL:ACTUAL_START_FIELD`` parameter when the 16-bit header field is saturated) onward;
  ``time = (frame - first_frame) / rate`` in seconds;
* the length unit comes from ``POINT:UNITS`` (``mm``, ``cm``, ``m``, case and spaces ignored).
  A per-point ``UNITS`` list (one entry per point, as some systems write) that mixes units is
  converted to millimetres;
* a sample is missing (NaN) when its residual is negative or a coordinate is NaN (ezc3d already
  returns NaN coordinates for negative residuals; both are checked), and also when it is stored
  as exactly (0, 0, 0): some writers (BTK-based tools, some exporters) store gaps as zeros, and
  ezc3d's residual decoding of float-stored DEC/MIPS files is unreliable (ezc3d issue #386), so
  the zeros are the only sign of a gap there. A real marker never sits at exactly the origin to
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


def _value(params: dict, group: str, name: str, default=None):
    try:
        return params[group][name]["value"]
    except (KeyError, TypeError):
        return default


def _labels(params: dict, n_points: int) -> list[str]:
    labels: list[str] = []
    for key in ["LABELS", *(f"LABELS{i}" for i in range(2, 100))]:
        more = _value(params, "POINT", key)
        if more is None:
            break
        labels += [str(s).strip() for s in more]
    labels = labels[:n_points]
    labels += [""] * (n_points - len(labels))
    out, seen = [], {}
    for i, label in enumerate(labels):
        name = label or f"Point{i + 1}"
        if name in seen:
            seen[name] += 1
            new = f"{name}#{seen[name]}"
            log.warning("POINT %d repeats the label %r; it is named %r", i + 1, name, new)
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


def _point_units(path, params: dict, n_points: int, is_marker: np.ndarray):
    """(unit of the data, per-point mm factors or None, the file's unit text)."""
    units = _value(params, "POINT", "UNITS")
    if units is None or len(units) == 0 or not any(str(u).strip() for u in units):
        return None, None, None
    units = [str(u) for u in units]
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


def _first_frame(params: dict, header_first0: int) -> int:
    first = int(header_first0) + 1  # ezc3d reports the header's 1-based field minus one
    start = _value(params, "TRIAL", "ACTUAL_START_FIELD")
    if first >= 65535 and start is not None and len(start) >= 2:
        # The header field is 16 bits; long takes record the true frame in two 16-bit words.
        first = int(start[0]) + 65536 * int(start[1])
    return first


def check_c3d_size(path, head: bytes, size: int) -> None:
    """Refuse a file shorter than its header says (ezc3d would crash or read past the end).

    ``head`` is the file's first bytes (the header block and the parameter section's first 4
    bytes), ``size`` the file's length in bytes. Word order follows the processor type in the
    parameter section (84 Intel and 85 DEC: little-endian; 86 MIPS: big-endian); a header that
    does not parse is left to ezc3d.
    """
    if len(head) < 512:
        raise CaptureFormatError(f"truncated C3D file: {size} bytes, shorter than its 512-byte "
                                 "header", path=Path(path).name)
    param_block = head[0]
    proc_at = (param_block - 1) * 512 + 3
    if len(head) <= proc_at:
        raise CaptureFormatError(f"truncated C3D file: {size} bytes, no parameter section at "
                                 f"block {param_block}", path=Path(path).name)
    order = {84: "<", 85: "<", 86: ">"}.get(head[proc_at])
    if order is None:
        return
    n_points, analog, first, last = struct.unpack(f"{order}4H", head[2:10])
    data_start = struct.unpack(f"{order}H", head[16:18])[0]
    # A DEC float is not decoded here: assuming 2-byte words keeps the size a lower bound.
    scale = 1.0 if head[proc_at] == 85 else struct.unpack(f"{order}f", head[12:16])[0]
    if not (np.isfinite(scale) and 0 < data_start < 65535 and first <= last + 1):
        return
    n_frames = last - first + 1
    word = 4 if scale < 0 else 2
    need = (data_start - 1) * 512 + n_frames * (4 * n_points + analog) * word
    if size < need:
        raise CaptureFormatError(
            f"truncated C3D file: its header announces {n_frames} frames of {n_points} points "
            f"(at least {need} bytes), the file has {size} bytes", path=Path(path).name)


def read_c3d(path, length_units: str | None = None) -> Capture:
    """Read a C3D file's markers into a :class:`Capture` (see the module docstring).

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
    name = path.name
    try:
        size = path.stat().st_size
        with open(path, "rb") as fh:
            head = fh.read(512)
            if head[:1] and head[0] > 1:
                head += fh.read((head[0] - 1) * 512 + 4 - len(head))
            else:
                head += fh.read(4)
    except OSError as exc:
        raise CaptureFormatError(f"cannot read the file: {exc.strerror}", path=name) from None
    check_c3d_size(path, head, size)
    try:
        c3d = ezc3d.c3d(str(path))
    except (RuntimeError, OSError, ValueError, IndexError) as exc:
        raise CaptureFormatError(f"not a readable C3D file ({exc})", path=name) from None
    params = c3d["parameters"]
    header = c3d["header"]["points"]
    points = np.asarray(c3d["data"]["points"], dtype=float)      # (4, n_points, n_frames)
    residuals = np.asarray(c3d["data"]["meta_points"]["residuals"], dtype=float)
    n_points, n_frames = points.shape[1], points.shape[2]
    labels = _labels(params, n_points)
    outputs = set()
    for group in _MODEL_OUTPUT_GROUPS:
        outputs.update(str(s).strip() for s in (_value(params, "POINT", group) or ()))
    is_marker = np.array([lab not in outputs for lab in labels], dtype=bool)

    units, factors, unit_text = _point_units(name, params, n_points, is_marker)
    xyz = np.transpose(points[:3], (2, 1, 0)).copy()              # (n_frames, n_points, 3)
    if residuals.size:
        bad = np.transpose(residuals[0], (1, 0)) < 0
        xyz[bad] = np.nan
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

    rate = float(header["frame_rate"])
    first = _first_frame(params, header["first_frame"])
    frame = np.arange(first, first + n_frames, dtype=np.int64)
    time = (frame - first) / rate if rate > 0 else np.full(n_frames, np.nan)
    columns = []
    for label, marker in zip(labels, is_marker):
        kind, prop = ("Marker", "Position") if marker else ("Model Output", "Value")
        columns += [ColumnKey(kind, label, prop, axis) for axis in "XYZ"]
    data = xyz.reshape(n_frames, 3 * n_points)

    maker = " ".join(str(v[0]) for v in (_value(params, "MANUFACTURER", k) for k in
                                         ("COMPANY", "SOFTWARE", "VERSION_LABEL")) if v)
    rate_text = f"{rate:g}"
    metadata = {"Capture Frame Rate": rate_text, "Export Frame Rate": rate_text,
                "Coordinate Space": "Global"}
    if units and source == "file":
        metadata["Length Units"] = _UNIT_CODES[units]
    if maker:
        metadata["Manufacturer"] = maker
    analog = c3d["header"]["analogs"]
    n_analog = int(analog["size"])
    extra = {
        "reader": "c3d",
        "length_units_source": source,
        "file_length_units": unit_text,
        "rotation_type_assumed": False,
        "analog_channels": n_analog,
        "analog_rate": float(analog["frame_rate"]) if n_analog else None,
        "model_outputs": int((~is_marker).sum()),
        "zero_samples_as_missing": n_zero,
        "first_frame": first,
    }
    return Capture(source=str(path), metadata=metadata, frame=frame, time=time,
                   columns=tuple(columns), data=data, length_units=units,
                   rotation_type="Quaternion", extra=extra)


def write_c3d(path, labels: Sequence[str], points, *, frame_rate: float, first_frame: int = 1,
              length_units: str = "mm") -> Path:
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
    return path


__all__ = ["C3D_KEY", "is_c3d_header", "read_c3d", "write_c3d"]
