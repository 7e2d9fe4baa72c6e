"""Run folders and tables on disk: atomic output, manifests, Parquet/CSV tables.

A run writes into a temporary sibling folder (``.DIR.tmp-XXXX``) and renames it to ``DIR`` only
when everything succeeded, so an interrupted run never leaves a half-written report that looks
complete. A non-empty ``DIR`` is refused unless ``overwrite=True``.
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

from phshape.errors import InputError
from phshape.io.atomic import (  # noqa: F401 - the run-folder API re-exports the file writers
    atomic_path,
    atomic_write_bytes,
    atomic_write_text,
    file_sha256,
    publish_mode,
)


def check_output_dir(out: Path, overwrite: bool) -> None:
    """Refuse a non-empty output folder unless ``overwrite``; refuse a file in its place."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out}: exists and is not a folder.")
    if out.is_dir() and any(out.iterdir()) and not overwrite:
        raise InputError(
            f"--out {out}: folder is not empty; pass --overwrite to replace it."
        )


@contextlib.contextmanager
def atomic_dir(out: Path, overwrite: bool = False) -> Iterator[Path]:
    """Yield a temporary folder that replaces ``out`` on success and is removed on failure."""
    out = Path(out)
    check_output_dir(out, overwrite)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=out.parent))
    publish_mode(tmp, is_dir=True)
    try:
        yield tmp
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if out.exists():
        trash = Path(tempfile.mkdtemp(prefix=f".{out.name}.old-", dir=out.parent))
        os.replace(out, trash / out.name)
        os.replace(tmp, out)
        shutil.rmtree(trash, ignore_errors=True)
    else:
        os.replace(tmp, out)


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
        with atomic_path(parquet) as tmp:
            df.to_parquet(tmp, index=False)
    if csv is not None:
        atomic_write_text(Path(csv), df.to_csv(index=False))
    return df


def read_table(path: Path) -> pd.DataFrame:
    """Read a Parquet or CSV table written by phshape (or a user's table)."""
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: no such file.")
    with open(path, "rb") as fh:
        magic = fh.read(4)
    if magic == b"PAR1":
        return pd.read_parquet(path)
    return pd.read_csv(path)
