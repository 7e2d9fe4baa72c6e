"""Shared pieces of the chunked-run tests (compare-curves, reconstruct, ik, fk)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
from typer.testing import CliRunner

from phshape.cli import app
from phshape.pipeline import common, measures
from support.takes import DATA, tile_take

#: Curve batch and chunk size of the tests: a 460-frame take is four chunks.
BATCH = 128


def long_take(folder: Path) -> Path:
    """460 frames of the workspace take with its truth; every 97th frame has no tip pose."""
    return tile_take(DATA / "cbha_workspace", folder, 460, blank_tip_every=97)


def run_quiet(*args) -> None:
    """Run a phshape command (arguments str()-ed) with --quiet; it must succeed."""
    res = CliRunner().invoke(app, [str(a) for a in args] + ["--quiet"])
    assert res.exit_code == 0, res.output


def use_small_batches(monkeypatch) -> None:
    """Curves built in batches of BATCH frames, chunks rounded to BATCH: both runs alike."""
    monkeypatch.setattr(common, "CHUNK_FRAMES", BATCH)
    monkeypatch.setattr(measures, "CHUNK_FRAMES", BATCH)


#: Floats of a chunked run agree with a one-chunk run to RTOL relative or ATOL_MM (mm): a frame's
#: round-off depends on the batch it is solved in (see tests/cli/test_chunked_kinematics.py).
RTOL = 1e-13
ATOL_MM = 1e-7


def same_frame(a: pd.DataFrame, b: pd.DataFrame, what: str, atol: float = ATOL_MM) -> None:
    """Two tables alike: columns, dtypes, exact non-floats, floats to RTOL / ``atol``."""
    assert list(a.columns) == list(b.columns), what
    assert list(a.dtypes) == list(b.dtypes), what
    for col in a.columns:
        if pd.api.types.is_float_dtype(a[col]):
            np.testing.assert_allclose(b[col].to_numpy(), a[col].to_numpy(), rtol=RTOL,
                                       atol=atol, equal_nan=True, err_msg=f"{what}: {col}")
        else:
            assert a[col].tolist() == b[col].tolist(), f"{what}: {col}"
