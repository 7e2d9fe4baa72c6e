"""Takes processed in chunks (issue 16): the outputs equal a one-chunk run, file by file.

Equal means: the same columns, dtypes, strings and integers, and the same floats except that a
closest-point distance may differ in its last bits (relative 1e-13 allowed; about 1e-16 seen):
``closest_point`` iterates until every point of its call has converged, so a converged point's
last bits depend on the slowest point of its chunk. Everything else is bit-identical.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from support.chunking import BATCH, run_quiet
from support.compare_outputs import (
    same_compare_outputs,
    same_reconstruct_outputs,
)

from phshape.pipeline import measures
from phshape.pipeline.measures import chunk_size, frame_chunks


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
    same_compare_outputs(one, many)


@pytest.mark.slow
def test_reconstruct_in_chunks_equals_one_chunk(long_take, tmp_path, small_batches):
    one, many = tmp_path / "one", tmp_path / "many"
    run_quiet("reconstruct", long_take, "--out", one)
    run_quiet("reconstruct", long_take, "--out", many, "--chunk-frames", 100)
    assert json.loads((many / "manifest.json").read_text())["options"]["chunk_frames"] == BATCH
    same_reconstruct_outputs(one, many)
