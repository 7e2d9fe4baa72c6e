"""Side tables joined to a take on the frame number (potentiometer tube lengths)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from phshape.errors import CaptureFormatError


def read_lengths_table(path, frame_column: str, columns) -> tuple[np.ndarray, np.ndarray]:
    """Read a CSV or Parquet table with a frame column.

    Parameters
    ----------
    path : str or Path
    frame_column : str
        Name of the integer frame-number column.
    columns : sequence of str
        Value columns to return, in this order.

    Returns
    -------
    frame : ndarray, shape (n_rows,), int64
    values : ndarray, shape (n_rows, len(columns)), float64; NaN for empty cells.
    """
    import pandas as pd

    path = Path(path)
    name = path.name
    if not path.is_file():
        raise CaptureFormatError("lengths table not found", path=path)
    with open(path, "rb") as fh:
        magic = fh.read(4)
    try:
        if magic == b"PAR1":
            df = pd.read_parquet(path)
        else:
            df = pd.read_csv(path, encoding="utf-8-sig", skip_blank_lines=True)
    except (ValueError, OSError) as exc:
        raise CaptureFormatError(f"cannot read the lengths table: {exc}", path=name) from None
    df.columns = [str(c).strip() for c in df.columns]
    wanted = [frame_column, *columns]
    missing = [c for c in wanted if c not in df.columns]
    if missing:
        raise CaptureFormatError(
            f"lengths table has no column(s) {', '.join(missing)} (it has {', '.join(df.columns)})",
            path=name,
        )
    out = []
    for c in wanted:
        values = pd.to_numeric(df[c], errors="coerce")
        bad = values.isna() & df[c].notna()
        if bad.any():
            row = int(np.flatnonzero(bad.to_numpy())[0])
            raise CaptureFormatError(
                f"column {c!r}: expected a number, got {df[c].iloc[row]!r}",
                path=name, line=row + 2 if magic != b"PAR1" else None,
                column=list(df.columns).index(c) + 1,
            )
        out.append(values.to_numpy(dtype=np.float64, na_value=np.nan))
    frame = out[0]
    if np.isnan(frame).any() or np.any(frame != np.round(frame)):
        raise CaptureFormatError(f"column {frame_column!r} must hold integer frame numbers",
                                 path=name)
    frame = frame.astype(np.int64)
    if np.unique(frame).size != frame.size:
        raise CaptureFormatError(f"column {frame_column!r} repeats frame numbers", path=name)
    return frame, np.stack(out[1:], axis=1) if columns else np.empty((frame.size, 0))
