"""Side tables joined to a take on the frame number (potentiometer tube lengths).

API
---
read_lengths_table(path, frame_column, columns) -> (frame, values)
write_lengths_csv(path, frame, values, columns, decimals=3)
    ``frame,<columns>`` with fixed decimals (what ``phshape simulate`` writes as lengths.csv).

pandas is imported when a table is read, not with this module: :mod:`phshape.take.poses` still
imports it (a pending layering violation), and the learn/take parts must stay free of pandas.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from phshape.errors import CaptureFormatError
from phshape.io.atomic import atomic_write_text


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
    import pandas as pd  # measured: keeps pandas out of `import phshape.take` (see above)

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


def write_lengths_csv(path, frame, values, columns: Sequence[str], *, decimals: int = 3) -> Path:
    """Write ``frame,<columns>`` rows (LF line ends, ``decimals`` fixed decimals), atomically.

    Parameters
    ----------
    frame : array_like of int, shape (n_rows,)
    values : array_like, shape (n_rows, len(columns)); NaN is written as an empty cell.
    """
    frame = np.asarray(frame, dtype=np.int64)
    values = np.asarray(values, dtype=float)
    if values.shape != (frame.size, len(columns)):
        raise ValueError(f"`values` must have shape ({frame.size}, {len(columns)}), "
                         f"got {values.shape}.")
    cells = np.char.mod(f"%.{decimals}f", np.nan_to_num(values, nan=0.0)).astype(object)
    cells[np.isnan(values)] = ""
    rows = ["frame," + ",".join(columns)]
    rows += [f"{f}," + ",".join(r) for f, r in zip(frame.tolist(), cells, strict=True)]
    return atomic_write_text(path, "\n".join(rows) + "\n")
