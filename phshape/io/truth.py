"""Ground-truth tables on disk: Parquet with the simulator's settings as ``phshape`` metadata.

API
---
write_parquet_with_metadata(df, path, metadata, compression="zstd")
    A DataFrame as Parquet (atomically) with ``metadata`` as JSON under the schema key
    ``phshape`` (what ``phshape simulate`` writes as truth.parquet / truth_frames.parquet).
read_parquet_metadata(path) -> dict
    That JSON back (``{}`` when the file has none).
"""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from phshape.io.atomic import atomic_path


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


__all__ = ["read_parquet_metadata", "write_parquet_with_metadata"]
