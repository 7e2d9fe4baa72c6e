"""The live tests' oracle: `phshape reconstruct` on the same take, and the table comparison
(importable as ``support.live``: a test module cannot import another folder's conftest)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

#: The recordings must equal `phshape reconstruct` to this (mm; issue 24).
ATOL_MM = 1e-9


def reconstruct_dir(take: Path, out: Path, family: str = "quintic-ph", **opts) -> Path:
    """`phshape reconstruct` (the batch command's use case) on ``take`` into ``out``."""
    from phshape.pipeline.common import CurveOptions
    from phshape.pipeline.reconstruct import reconstruct
    from phshape.pipeline.run import Run

    run = Run("reconstruct")
    with run.scope():
        reconstruct([take], None, family, CurveOptions(**opts), out, run=run)
    return out


def same_tables(batch: Path, live: Path, frames=None) -> int:
    """shapes.parquet and backbone.parquet of two folders: the same columns, rows and text,
    numbers within ATOL_MM (on ``frames`` of ``batch`` only, if given). Returns the rows compared."""
    n = 0
    for name in ("shapes", "backbone"):
        a = pd.read_parquet(batch / f"{name}.parquet")
        b = pd.read_parquet(live / f"{name}.parquet")
        if frames is not None:
            a = a[a["frame"].isin(frames)].reset_index(drop=True)
        assert list(a.columns) == list(b.columns), name
        assert len(a) == len(b), (name, len(a), len(b))
        for c in a.columns:
            x, y = a[c].to_numpy(), b[c].to_numpy()
            if x.dtype.kind == "f":
                assert np.array_equal(np.isnan(x), np.isnan(y)), (name, c)
                fin = np.isfinite(x)
                np.testing.assert_allclose(y[fin], x[fin], rtol=0, atol=ATOL_MM, err_msg=c)
            else:
                assert (x == y).all(), (name, c)
        n += len(a)
    return n
