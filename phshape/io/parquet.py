"""The phshape Parquet form of a take (schema version 1).

Motive has no Parquet export, so phshape defines one. A file is one flat table, one row per
exported frame, in file order:

==================  ========  ==============================================================
column              type      meaning
==================  ========  ==============================================================
``frame``           int64     Motive frame number as exported (not re-indexed)
``time``            float64   ``Time (Seconds)`` as written in the CSV
``timecode``        string    optional: the 1.24+ ``TimeCode`` column
``Type|Name|Property|Axis``  float64  one column per Motive data column, in CSV order, raw in
                              the file's length unit (degrees for Euler angles); NaN where the
                              CSV cell was empty. Quality columns have an empty axis
                              (``Rigid Body|Tip|Mean Marker Error|``).
==================  ========  ==============================================================

The flat names are for people and other tools. The authoritative column identity is the JSON
list in the key/value metadata ``phshape.columns``: one ``[type, name, property, axis, id,
parent]`` entry per data column, in table order (so a ``|`` inside a Motive name cannot make a
column ambiguous). Key/value metadata (all values UTF-8 text):

=========================  =====================================================================
key                        value
=========================  =====================================================================
``phshape.schema``         ``"phshape.capture"``
``phshape.schema_version`` ``"1"`` (readers refuse a newer major version)
``phshape.columns``        JSON list of ``[type, name, property, axis, id, parent]``
``phshape.motive``         JSON list of ``[key, value]`` pairs: the Motive line-1 metadata, in order
``phshape.length_units``   ``"m"``, ``"cm"``, ``"mm"`` or ``""`` (unknown): the unit of the data
``phshape.rotation_type``  ``"Quaternion"`` or an Euler order such as ``"XYZ"``
``phshape.source``         file name the take was converted from
``phshape.extra``          JSON object of reader facts (e.g. ``rotation_type_assumed``)
=========================  =====================================================================

Values are stored as float64 with NaN (not Parquet nulls), so CSV -> Parquet -> memory is
bit-exact. Writes are atomic (temporary sibling file, then rename).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from phshape.errors import CaptureFormatError
from phshape.io.atomic import atomic_path
from phshape.take.capture import (
    MAX_FRAME_NUMBER,
    MM_PER_UNIT,
    Capture,
    ColumnKey,
    frame_order,
    frame_order_warning,
)

SCHEMA = "phshape.capture"
SCHEMA_VERSION = "1"
PARQUET_MAGIC = b"PAR1"


def flat_name(key: ColumnKey) -> str:
    """The flat column name ``Type|Name|Property|Axis`` of a data column."""
    return f"{key.type}|{key.name}|{key.property}|{key.axis}"


def write_take_parquet(capture: Capture, path, *, compression: str = "snappy") -> Path:
    """Write ``capture`` as a phshape Parquet file, atomically.

    Parameters
    ----------
    capture : Capture
    path : str or Path
        Output file; its folder must exist. An existing file is replaced.
    compression : str
        Parquet codec (``snappy``, the default, decodes fastest; ``zstd`` is smaller; ``none``).

    Returns
    -------
    Path
        The written path.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    path = Path(path)
    arrays = [pa.array(np.asarray(capture.frame, dtype=np.int64)),
              pa.array(np.asarray(capture.time, dtype=np.float64))]
    names = ["frame", "time"]
    if capture.timecode is not None:
        arrays.append(pa.array([str(x) for x in capture.timecode], type=pa.string()))
        names.append("timecode")
    data = np.asarray(capture.data, dtype=np.float64)
    for j, key in enumerate(capture.columns):
        arrays.append(pa.array(np.ascontiguousarray(data[:, j])))
        names.append(flat_name(key))
    if len(set(names)) != len(names):
        # ColumnKey identity is unique; a flat-name clash only comes from '|' inside names.
        seen: set[str] = set()
        for k, nm in enumerate(names):
            if nm in seen:
                names[k] = f"{nm}#{k}"
            seen.add(names[k])
    meta = {
        "phshape.schema": SCHEMA,
        "phshape.schema_version": SCHEMA_VERSION,
        "phshape.columns": json.dumps(
            [[k.type, k.name, k.property, k.axis, k.id, k.parent] for k in capture.columns],
            ensure_ascii=False,
        ),
        "phshape.motive": json.dumps([[k, str(v)] for k, v in capture.metadata.items()],
                                     ensure_ascii=False),
        "phshape.length_units": capture.length_units or "",
        "phshape.rotation_type": capture.rotation_type,
        "phshape.source": Path(capture.source).name,
        "phshape.extra": json.dumps(
            {k: v for k, v in capture.extra.items() if isinstance(v, (str, int, float, bool))
             or v is None}
        ),
    }
    table = pa.Table.from_arrays(arrays, names=names).replace_schema_metadata(
        {k.encode(): v.encode("utf-8") for k, v in meta.items()}
    )
    with atomic_path(path) as tmp:
        # Dictionary encoding only for the text column: float columns decode faster plain.
        pq.write_table(table, tmp, compression=None if compression == "none" else compression,
                       use_dictionary=["timecode"] if capture.timecode is not None else False)
    return path


def _data_matrix(table, first: int, n_cols: int, n_rows: int) -> np.ndarray:
    """The data columns as one float64 (n_rows, n_cols) array (column-major; NaN for nulls)."""
    import pyarrow as pa

    sub = table.select(list(range(first, first + n_cols)))
    if n_cols and n_rows and all(f.type == pa.float64() for f in sub.schema):
        batches = sub.combine_chunks().to_batches()
        if len(batches) == 1:
            try:  # one C++ copy into a column-major tensor
                return np.asarray(batches[0].to_tensor(null_to_nan=True, row_major=False))
            except (pa.ArrowInvalid, pa.ArrowNotImplementedError, TypeError):
                pass
    data = np.empty((n_rows, n_cols), dtype=np.float64, order="F")
    for j in range(n_cols):
        data[:, j] = sub.column(j).to_numpy(zero_copy_only=False).astype(np.float64, copy=False)
    return data


def _frames(column, name: str) -> np.ndarray:
    """The ``frame`` column as int64: integers within +-2^53, no nulls (never a wrap)."""
    import pyarrow as pa

    if column.null_count:
        raise CaptureFormatError("the frame column has empty cells", path=name)
    typ = column.type
    if not (pa.types.is_integer(typ) or pa.types.is_floating(typ)):
        raise CaptureFormatError(f"the frame column has type {typ}, not int64", path=name)
    values = column.to_numpy(zero_copy_only=False)
    big = np.flatnonzero(~(np.abs(values.astype(np.float64)) < MAX_FRAME_NUMBER))
    if big.size:
        raise CaptureFormatError(
            f"frame number {values[big[0]]} (row {big[0] + 1}) is beyond the frame numbers "
            f"phshape reads (|frame| < 2^53)", path=name)
    if values.dtype.kind == "f" and np.any(values != np.round(values)):
        raise CaptureFormatError("the frame column holds numbers that are not integers",
                                 path=name)
    return values.astype(np.int64, copy=False)


def is_take_parquet(path) -> bool:
    """True when ``path`` is a Parquet file with phshape's take schema (what ``convert`` writes)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        meta = pq.read_schema(path).metadata or {}
    except (pa.ArrowInvalid, OSError):
        return False
    return meta.get(b"phshape.schema") == SCHEMA.encode()


def read_take_parquet(path, length_units: str | None = None) -> Capture:
    """Read a phshape Parquet take (see the module docstring for the schema).

    ``length_units`` overrides the stored unit, as for CSV.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    path = Path(path)
    name = path.name
    try:
        table = pq.read_table(path, memory_map=True)
    except (pa.ArrowInvalid, OSError) as exc:
        raise CaptureFormatError(f"not a readable Parquet file: {exc}", path=name) from None
    raw_meta = {k.decode(): v.decode("utf-8") for k, v in (table.schema.metadata or {}).items()}
    if raw_meta.get("phshape.schema") != SCHEMA:
        raise CaptureFormatError(
            "a Parquet file without phshape metadata (phshape.schema); write takes with "
            "`phshape convert TAKE.csv OUT.parquet`.", path=name,
        )
    version = raw_meta.get("phshape.schema_version", "")
    if version.split(".")[0] != SCHEMA_VERSION:
        raise CaptureFormatError(
            f"phshape Parquet schema version {version!r}; this phshape reads version "
            f"{SCHEMA_VERSION}.", path=name,
        )
    try:
        cols = json.loads(raw_meta["phshape.columns"])
        motive = json.loads(raw_meta.get("phshape.motive", "[]"))
        extra = json.loads(raw_meta.get("phshape.extra", "{}"))
    except (KeyError, json.JSONDecodeError) as exc:
        raise CaptureFormatError(f"corrupt phshape metadata: {exc}", path=name) from None
    keys = tuple(ColumnKey(*map(str, c)) for c in cols)
    names = table.column_names
    if names[:2] != ["frame", "time"]:
        raise CaptureFormatError("the first columns must be 'frame' and 'time'", path=name)
    has_tc = len(names) > 2 and names[2] == "timecode"
    first = 3 if has_tc else 2
    if len(names) - first != len(keys):
        raise CaptureFormatError(
            f"{len(names) - first} data columns but {len(keys)} entries in phshape.columns",
            path=name,
        )
    for key, nm in zip(keys, names[first:], strict=True):
        if nm.split("#")[0] != flat_name(key):
            raise CaptureFormatError(
                f"column {nm!r} does not match its phshape.columns entry {flat_name(key)!r}",
                path=name,
            )
    n = table.num_rows
    data = _data_matrix(table, first, len(keys), n)
    units = raw_meta.get("phshape.length_units") or None
    if length_units not in (None, "", "auto"):
        if length_units not in MM_PER_UNIT:
            raise CaptureFormatError(f"length unit must be one of m, cm, mm, got {length_units!r}",
                                     path=name)
        units = length_units
        extra["length_units_source"] = "override"
    timecode = None
    if has_tc:
        timecode = np.array(table.column(2).to_pylist(), dtype=object)
    extra["reader"] = "phshape-parquet"
    for key, value in motive:
        if str(key) in ("Capture Frame Rate", "Export Frame Rate"):
            try:
                rate = float(value)
            except (TypeError, ValueError):
                continue
            if not (np.isfinite(rate) and rate > 0):
                raise CaptureFormatError(f"phshape.motive: {key} is {value!r}; a frame rate must "
                                         "be a positive number of Hz", path=name)
    frame = _frames(table.column(0), name)
    time = table.column(1).to_numpy(zero_copy_only=False).astype(np.float64, copy=False)
    rows, n_dup, moved = frame_order(frame)
    extra["reader_warnings"] = []
    if rows is not None:
        extra["reader_warnings"] = [frame_order_warning(name, n_dup, moved)]
        extra["rows_read"] = int(frame.shape[0])
        frame, time, data = frame[rows], time[rows], data[rows]
        timecode = None if timecode is None else timecode[rows]
    return Capture(
        source=str(path),
        metadata={str(k): str(v) for k, v in motive},
        frame=frame, time=time,
        columns=keys, data=data, length_units=units,
        rotation_type=raw_meta.get("phshape.rotation_type", "Quaternion"),
        timecode=timecode, extra=extra,
    )
