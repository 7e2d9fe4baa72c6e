"""Takes processed in chunks (issue 16): the outputs equal a one-chunk run, file by file.

Equal means: the same columns, dtypes, strings and integers, and the same floats except that a
closest-point distance may differ in its last bits (relative 1e-13 allowed; about 1e-16 seen):
``closest_point`` iterates until every point of its call has converged, so a converged point's
last bits depend on the slowest point of its chunk. Everything else is bit-identical.
"""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest
from support.chunking import BATCH, run_quiet

from phshape.pipeline import measures
from phshape.pipeline.measures import chunk_size, frame_chunks

#: Lines of report.md that differ between two runs: timings (µs per posture, seconds), the
#: curve rows of the table with the time column, the date and the command line.
TIMED = ("µs", " s (", "| hermite |", "| bezier |", "| cubic-ph |", "| quintic-ph |", "| arc |",
         "- date:", "- command line:")


RTOL = 1e-13


def _same_frame(a: pd.DataFrame, b: pd.DataFrame, what: str) -> None:
    assert list(a.columns) == list(b.columns), what
    assert list(a.dtypes) == list(b.dtypes), what
    for col in a.columns:
        if pd.api.types.is_float_dtype(a[col]):
            np.testing.assert_allclose(b[col].to_numpy(), a[col].to_numpy(), rtol=RTOL, atol=0,
                                       equal_nan=True, err_msg=f"{what}: {col}")
        else:
            assert a[col].tolist() == b[col].tolist(), f"{what}: {col}"


def _same_table(a, b) -> None:
    assert pq.read_schema(a).equals(pq.read_schema(b), check_metadata=True), a.name
    _same_frame(pd.read_parquet(a), pd.read_parquet(b), a.name)


def _same_csv(a, b, drop: tuple = ()) -> None:
    _same_frame(pd.read_csv(a).drop(columns=list(drop)), pd.read_csv(b).drop(columns=list(drop)),
                a.name)


def test_chunk_size_and_cuts():
    assert chunk_size(None) == 8192 and chunk_size(1) == 1024 and chunk_size(2048) == 2048
    valid = np.ones(3000, bool)
    valid[[0, 1, 1500]] = False
    chunks = frame_chunks(valid, 1024)
    assert [c.start for c in chunks] == [0, 1026, 2051] and chunks[-1].stop == 3000
    # every chunk but the last holds exactly 1024 frames with a pose; no row is lost or repeated
    assert [int(valid[c].sum()) for c in chunks] == [1024, 1024, 2997 - 2048]
    assert frame_chunks(np.zeros(5, bool), 1024) == [slice(0, 5)]
    assert frame_chunks(valid, None) == [slice(0, 3000)]


@pytest.mark.slow
def test_compare_curves_in_chunks_equals_one_chunk(long_take, tmp_path, small_batches):
    one, many = tmp_path / "one", tmp_path / "many"
    run_quiet("compare-curves", long_take, "--out", one)
    run_quiet("compare-curves", long_take, "--out", many, "--chunk-frames", 100)
    man = json.loads((many / "manifest.json").read_text())
    ref = json.loads((one / "manifest.json").read_text())
    assert ref["options"]["chunk_frames"] == measures.DEFAULT_CHUNK_FRAMES  # one chunk
    assert man["options"]["chunk_frames"] == BATCH
    assert man["frames"]["with_pose"] > 3 * BATCH  # four chunks
    assert man["frames"] == ref["frames"]
    for name in ("errors.parquet", "truth_errors.parquet"):
        _same_table(one / name, many / name)
    for name in ("errors.csv", "summary_levels.csv", "paired.csv"):
        _same_csv(one / name, many / name)
    _same_csv(one / "summary.csv", many / "summary.csv", drop=("time_per_posture_us",))
    for name in ("summary_levels.tex", "paired.tex"):  # 3 significant digits
        assert (one / name).read_text() == (many / name).read_text(), name
    # figures drawn from the same numbers and the same chosen postures: the same bytes
    for png in sorted((one / "figures").glob("*.png")):
        assert png.read_bytes() == (many / "figures" / png.name).read_bytes(), png.name
    keep = [ln for ln in (one / "report.md").read_text().splitlines() if not any(t in ln for t in TIMED)]
    got = [ln for ln in (many / "report.md").read_text().splitlines() if not any(t in ln for t in TIMED)]
    assert keep == got


@pytest.mark.slow
def test_reconstruct_in_chunks_equals_one_chunk(long_take, tmp_path, small_batches):
    one, many = tmp_path / "one", tmp_path / "many"
    run_quiet("reconstruct", long_take, "--out", one)
    run_quiet("reconstruct", long_take, "--out", many, "--chunk-frames", 100)
    assert json.loads((many / "manifest.json").read_text())["options"]["chunk_frames"] == BATCH
    for name in ("shapes.parquet", "backbone.parquet", "errors.parquet", "truth_errors.parquet"):
        _same_table(one / name, many / name)
    _same_csv(one / "errors.csv", many / "errors.csv")
    _same_csv(one / "summary.csv", many / "summary.csv", drop=("time_per_posture_us",))
    # the shapes figure reads its 12 backbones back from backbone.parquet
    for fig in sorted((one / "figures").glob("*.*")):
        assert fig.read_bytes() == (many / "figures" / fig.name).read_bytes(), fig.name
    keep = [ln for ln in (one / "report.md").read_text().splitlines() if not any(t in ln for t in TIMED)]
    got = [ln for ln in (many / "report.md").read_text().splitlines() if not any(t in ln for t in TIMED)]
    assert keep == got
