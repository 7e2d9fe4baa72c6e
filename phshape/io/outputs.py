"""Run folders and tables on disk: atomic output, manifests, Parquet/CSV tables.

A run writes into a temporary sibling folder (``.DIR.tmp-XXXX``) and renames it to ``DIR`` only
when everything succeeded, so an interrupted run never leaves a half-written report that looks
complete. A non-empty ``DIR`` is refused unless ``overwrite=True`` and phshape wrote it (its
``manifest.json`` says so); a ``DIR`` that is or holds one of the run's inputs is always refused.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
from collections.abc import Iterator, Mapping
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from phshape.errors import InputError
from phshape.io.atomic import (  # noqa: F401 - the run-folder API re-exports the file writers
    atomic_path,
    atomic_write_bytes,
    atomic_write_text,
    file_sha256,
    publish_mode,
)

#: The file that marks a folder as written by phshape (``--overwrite`` replaces only those).
MANIFEST = "manifest.json"


def written_by_phshape(folder: Path) -> bool:
    """True when ``folder/manifest.json`` is a phshape manifest (JSON with ``phshape_version``)."""
    try:
        data = json.loads((Path(folder) / MANIFEST).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return False
    return isinstance(data, dict) and "phshape_version" in data


def _listing(folder: Path, limit: int = 4) -> str:
    names = sorted(p.name + ("/" if p.is_dir() else "") for p in folder.iterdir())
    more = f", ... ({len(names)} entries)" if len(names) > limit else ""
    return ", ".join(names[:limit]) + more


def _is_within(inner: Path, outer: Path) -> bool:
    return inner == outer or outer in inner.parents


def check_not_input(out: Path, inputs) -> None:
    """Refuse an output folder that is an input or holds one (at any depth)."""
    ro = Path(os.path.abspath(out)).resolve()
    for p in inputs:
        if p is None:
            continue
        rp = Path(os.path.abspath(p)).resolve()
        if rp == ro:
            raise InputError(f"--out {out}: is the input {p}; choose another output folder.")
        if ro in rp.parents:
            raise InputError(f"--out {out}: holds the input {p}; phshape never replaces its "
                             "inputs, choose another output folder.")


def check_output_dir(out: Path, overwrite: bool) -> None:
    """Refuse a file in place of ``out``, the current folder, and a non-empty folder.

    ``overwrite`` allows replacing a non-empty folder only when phshape wrote it (its
    ``manifest.json`` says so); anything else is refused with what is in it.
    """
    out = Path(out)
    ab = Path(os.path.abspath(out))
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out}: exists and is not a folder.")
    if _is_within(Path.cwd().resolve(), ab.resolve() if ab.exists() else ab):
        raise InputError(f"--out {out}: is the current folder (or holds it); name a new folder, "
                         "e.g. --out results.")
    if not out.is_dir() or not any(out.iterdir()):
        return
    if not overwrite:
        raise InputError(f"--out {out}: folder is not empty ({_listing(out)}); pass --overwrite "
                         "to replace an earlier phshape run, or choose another folder.")
    if not written_by_phshape(out):
        raise InputError(f"--out {out}: holds files phshape did not write ({_listing(out)}; no "
                         "phshape manifest.json); refusing to replace it even with --overwrite.")


@contextlib.contextmanager
def atomic_dir(out: Path, overwrite: bool = False, inputs=()) -> Iterator[Path]:
    """Yield a temporary folder that replaces ``out`` on success and is removed on failure.

    ``inputs``: paths the run reads; ``out`` may be none of them nor a folder holding one. No
    ``.tmp-*`` or ``.old-*`` folder survives any exit (success, error, Ctrl-C).
    """
    out = Path(out)
    check_not_input(out, inputs)
    check_output_dir(out, overwrite)
    parent = Path(os.path.abspath(out)).parent
    parent.mkdir(parents=True, exist_ok=True)
    name = Path(os.path.abspath(out)).name
    tmp = Path(tempfile.mkdtemp(prefix=f".{name}.tmp-", dir=parent))
    try:
        publish_mode(tmp, is_dir=True)
        yield tmp
        _publish(tmp, Path(os.path.abspath(out)))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _publish(tmp: Path, out: Path) -> None:
    """Move ``tmp`` to ``out``, replacing an existing ``out`` (checked before) in two renames."""
    if not out.exists():
        os.replace(tmp, out)
        return
    trash = Path(tempfile.mkdtemp(prefix=f".{out.name}.old-", dir=out.parent))
    try:
        os.replace(out, trash / out.name)
        try:
            os.replace(tmp, out)
        except BaseException:
            os.replace(trash / out.name, out)  # put the old run back
            raise
    finally:
        shutil.rmtree(trash, ignore_errors=True)


def write_json(path: Path, obj) -> None:
    atomic_write_text(path, json.dumps(obj, indent=2, default=_json_default) + "\n")


def _json_default(value):
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


def frame_table(columns: Mapping[str, np.ndarray]) -> pd.DataFrame:
    """Build a DataFrame from equal-length columns (keeps the given order)."""
    return pd.DataFrame({k: np.asarray(v) for k, v in columns.items()})


def write_table(columns: Mapping[str, np.ndarray] | pd.DataFrame, parquet: Path | None = None,
                csv: Path | None = None) -> pd.DataFrame:
    """Write a table as Parquet and/or CSV (atomically each) and return it."""
    df = columns if isinstance(columns, pd.DataFrame) else frame_table(columns)
    if parquet is not None:
        parquet = Path(parquet)
        parquet.parent.mkdir(parents=True, exist_ok=True)
        with atomic_path(parquet) as tmp:
            df.to_parquet(tmp, index=False)
    if csv is not None:
        atomic_write_text(Path(csv), df.to_csv(index=False))
    return df


class TableWriter:
    """One table written block by block as Parquet row groups and/or CSV lines (issue 16).

    The file equals what :func:`write_table` writes for the concatenated blocks: the same
    columns, dtypes and values (the Parquet schema is the first block's, later blocks are cast to
    it; the CSV has one header line). Use it through :func:`table_writer`, which publishes the
    files atomically when the block succeeds and removes them on error, so at most one block of
    rows is in memory.
    """

    def __init__(self, parquet: Path | None, csv: Path | None,
                 types: Mapping[str, pa.DataType] | None = None) -> None:
        self._pq_path, self._csv_path = parquet, csv
        self._types = dict(types or {})
        self._writer: pq.ParquetWriter | None = None
        self._csv = None
        self.rows = 0

    def write(self, columns: Mapping[str, np.ndarray] | pd.DataFrame) -> None:
        """Append a block of rows (equal-length columns, the same names every time)."""
        df = columns if isinstance(columns, pd.DataFrame) else frame_table(columns)
        if self._pq_path is not None:
            table = pa.Table.from_pandas(df, preserve_index=False)
            if self._writer is None:
                schema = table.schema
                for name, typ in self._types.items():
                    # a first block with only nulls (None) in a column would fix its type to null
                    i = schema.get_field_index(name)
                    if i >= 0:
                        schema = schema.set(i, schema.field(i).with_type(typ))
                if schema != table.schema:   # converted again: the pandas metadata follows
                    table = pa.Table.from_pandas(df, schema=schema, preserve_index=False)
                    schema = table.schema
                self._writer = pq.ParquetWriter(self._pq_path, schema)
            elif table.schema != self._writer.schema:
                table = table.cast(self._writer.schema)
            self._writer.write_table(table)
        if self._csv_path is not None:
            if self._csv is None:
                self._csv = open(self._csv_path, "w", encoding="utf-8", newline="")  # noqa: SIM115
                df.to_csv(self._csv, index=False)
            else:
                df.to_csv(self._csv, index=False, header=False)
        self.rows += len(df)

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()
            self._writer = None
        if self._csv is not None:
            self._csv.flush()
            os.fsync(self._csv.fileno())
            self._csv.close()
            self._csv = None


@contextlib.contextmanager
def table_writer(parquet: Path | None = None, csv: Path | None = None,
                 types: Mapping[str, pa.DataType] | None = None) -> Iterator[TableWriter]:
    """A :class:`TableWriter` whose files appear (atomically each) when the block succeeds.

    A table that received no block is written as :func:`write_table` would write an empty
    table only if the caller writes one; callers always write at least one block. ``types``
    gives the Parquet type of columns whose first block may hold only nulls (e.g. a nullable
    bool column that is None for the first method's rows).
    """
    with contextlib.ExitStack() as stack:
        tmp_pq = stack.enter_context(atomic_path(Path(parquet))) if parquet is not None else None
        tmp_csv = stack.enter_context(atomic_path(Path(csv))) if csv is not None else None
        writer = TableWriter(tmp_pq, tmp_csv, types)
        try:
            yield writer
        finally:
            writer.close()


def read_parquet_rows(path: Path, rows: np.ndarray, columns: list[str]) -> dict[str, np.ndarray]:
    """``columns`` at the (sorted) row numbers ``rows`` of a Parquet file, one row group at a time."""
    pf = pq.ParquetFile(path)
    rows = np.asarray(rows, dtype=np.int64)
    out: dict[str, list] = {c: [] for c in columns}
    start = 0
    for g in range(pf.metadata.num_row_groups):
        k = pf.metadata.row_group(g).num_rows
        sel = rows[(rows >= start) & (rows < start + k)] - start
        if sel.size:
            t = pf.read_row_group(g, columns=columns)
            for c in columns:
                out[c].append(t.column(c).to_numpy()[sel])
        start += k
    return {c: np.concatenate(v) if v else np.empty(0) for c, v in out.items()}


def read_table(path: Path, columns=None) -> pd.DataFrame:
    """Read a Parquet or CSV table written by phshape (or a user's table).

    ``columns``: read only those of them the table has (in the table's order); None: all.
    """
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: no such file.")
    with open(path, "rb") as fh:
        magic = fh.read(4)
    wanted = None if columns is None else set(columns)
    if magic == b"PAR1":
        if wanted is None:
            return pd.read_parquet(path)
        return pd.read_parquet(path, columns=[c for c in pq.read_schema(path).names
                                              if c in wanted])
    return pd.read_csv(path, usecols=None if wanted is None else (lambda c: c in wanted))
