"""``truth.parquet``: a reference backbone per frame (a user format as well as the simulator's).

A take may have a ``truth.parquet`` beside it (in the take's folder): the true (or otherwise
trusted, e.g. a shape sensor's) backbone of every frame, one row per (frame, sample), in the
**base frame** of the take (origin at the base backbone point, z along the base tangent), in mm:

========  =======  ==============================================================
column    type     meaning
========  =======  ==============================================================
``frame`` integer  the take's frame number (the Motive ``Frame`` column)
``h``     float    position along the backbone, 0 at the base and 1 at the tip
``x``     float    mm, base frame
``y``     float    mm, base frame
``z``     float    mm, base frame
========  =======  ==============================================================

Other columns (``s``, ``section``, ...) are allowed and ignored. Within a frame the rows are
ordered by ``h``; frames may have different numbers of samples; frames of the take without truth
are simply not measured. Reading refuses missing columns and non-finite values with the file,
row and column named.

The simulator writes its truth tables with :func:`write_parquet_with_metadata` (the simulator's
settings as JSON under the Parquet schema key ``phshape``); :func:`read_parquet_metadata` reads
that JSON back.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from phshape.errors import InputError
from phshape.io.atomic import atomic_path

TRUTH_COLUMNS = ("frame", "h", "x", "y", "z")
TRUTH_FILE = "truth.parquet"


@dataclass(frozen=True)
class TruthBackbones:
    """Dense reference backbones: ``points[i]`` are the samples of frame ``frames[i]``.

    ``h`` (n, k) and ``points`` (n, k, 3) are padded with NaN where a frame has fewer than k
    samples.
    """

    path: Path
    frames: np.ndarray   # (n,) int64, sorted
    h: np.ndarray        # (n, k)
    points: np.ndarray   # (n, k, 3) mm, base frame

    def aligned(self, take_frames: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(points, has)`` on the take's frames: (n_take, k, 3) NaN where a frame has no truth."""
        take_frames = np.asarray(take_frames, dtype=np.int64)
        pos = np.searchsorted(self.frames, take_frames)
        pos = np.clip(pos, 0, max(self.frames.size - 1, 0))
        has = self.frames.size > 0
        has = (self.frames[pos] == take_frames) if has else np.zeros(take_frames.size, bool)
        out = np.full((take_frames.size, self.points.shape[1], 3), np.nan)
        out[has] = self.points[pos[has]]
        return out, has


def truth_path_for(take_path: Path) -> Path | None:
    """The ``truth.parquet`` beside a take file (in its folder), or None."""
    p = Path(take_path)
    folder = p if p.is_dir() else p.parent
    cand = folder / TRUTH_FILE
    return cand if cand.is_file() else None


def read_truth(path: Path) -> TruthBackbones:
    """Read and check a ``truth.parquet`` (see the module docstring for the schema)."""
    path = Path(path)
    try:
        names = pq.read_schema(path).names
    except (OSError, ValueError) as exc:
        raise InputError(f"{path}: not a readable Parquet file ({exc}).") from None
    missing = [c for c in TRUTH_COLUMNS if c not in names]
    if missing:
        raise InputError(f"{path}: missing column(s) {', '.join(missing)}; a truth table needs "
                         f"{', '.join(TRUTH_COLUMNS)} (mm, base frame).")
    try:   # only the columns used: a dense truth is about 50 rows per frame
        table = pq.read_table(path, columns=list(TRUTH_COLUMNS))
    except (OSError, ValueError) as exc:
        raise InputError(f"{path}: not a readable Parquet file ({exc}).") from None
    cols = {c: table.column(c).to_numpy(zero_copy_only=False) for c in TRUTH_COLUMNS}
    table = None  # noqa: F841 - the Arrow columns go before the arrays below are built
    try:
        frame = np.asarray(cols["frame"], dtype=np.float64)
        vals = {c: np.asarray(cols[c], dtype=np.float64) for c in ("h", "x", "y", "z")}
    except (TypeError, ValueError):
        raise InputError(f"{path}: columns {', '.join(TRUTH_COLUMNS)} must be numeric.") from None
    for c, v in (("frame", frame), *vals.items()):
        bad = np.flatnonzero(~np.isfinite(v))
        if bad.size:
            raise InputError(f"{path}: row {int(bad[0])}, column {c}: not a finite number.")
    if np.any(frame != np.round(frame)):
        row = int(np.flatnonzero(frame != np.round(frame))[0])
        raise InputError(f"{path}: row {row}, column frame: not an integer frame number.")
    frame = frame.astype(np.int64)
    if frame.size == 0:
        raise InputError(f"{path}: no rows.")
    order = np.lexsort((vals["h"], frame))
    frame = frame[order]
    xyz = np.stack([vals["x"], vals["y"], vals["z"]], axis=1)[order]
    h = vals["h"][order]
    frames, start, counts = np.unique(frame, return_index=True, return_counts=True)
    k = int(counts.max())
    idx = np.arange(frame.size) - np.repeat(start, counts)
    row = np.repeat(np.arange(frames.size), counts)
    hh = np.full((frames.size, k), np.nan)
    pts = np.full((frames.size, k, 3), np.nan)
    hh[row, idx] = h
    pts[row, idx] = xyz
    return TruthBackbones(path=path, frames=frames, h=hh, points=pts)


def write_parquet_with_metadata(df: pd.DataFrame, path, metadata: dict, *,
                                compression: str = "zstd") -> Path:
    """Write ``df`` as Parquet with ``metadata`` (JSON) under the schema key ``phshape``."""
    table = pa.Table.from_pandas(df, preserve_index=False)
    md = dict(table.schema.metadata or {})
    md[b"phshape"] = json.dumps(metadata).encode()
    with atomic_path(path) as tmp:
        pq.write_table(table.replace_schema_metadata(md), tmp, compression=compression)
    return Path(path)


def read_parquet_metadata(path) -> dict:
    """The ``phshape`` JSON metadata of a Parquet file (``{}`` when it has none)."""
    md = pq.read_schema(path).metadata or {}
    raw = md.get(b"phshape")
    return json.loads(raw) if raw else {}
