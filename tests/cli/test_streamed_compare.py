"""compare-curves and reconstruct on a take read block by block (issue 16): outputs equal a one-chunk run.

The take streams: the reader hands blocks of rows (``motive._BLOCK`` bytes) to the poses, the
poses go piece by piece through the curves, the per-frame numbers to a frame store, and the
whole-take statistics come from that store. Blocks smaller and larger than the chunks, a block
boundary inside a run of frames without a pose, the exact order statistics taken by radix
selection (``streaming.WINDOW`` made small) and takes whose best or worst posture is their last
frame all give the one-chunk run's files.
"""

from __future__ import annotations

import json
import shutil

import pytest
from support.chunking import BATCH, run_quiet
from support.compare_outputs import (
    same_compare_outputs,
    same_reconstruct_outputs,
)
from support.takes import cut_take

from phshape.io import motive
from phshape.pipeline import streaming

#: Rows 200-259 of the gap take have no tip pose (with every 97th frame of the long take).
GAP = tuple(range(200, 260))


@pytest.fixture(scope="module")
def gap_take(long_take, tmp_path_factory):
    dst = cut_take(long_take, tmp_path_factory.mktemp("gap") / "gap", 460, blank_tip_rows=GAP)
    shutil.copy(long_take / "truth.parquet", dst / "truth.parquet")
    return dst


def _streamed(take, out, monkeypatch, block_bytes: int | None):
    """A run with chunks of BATCH frames, reader blocks of ``block_bytes`` (None: default) and
    order statistics / ranks in windows of 64 values (the radix path)."""
    with monkeypatch.context() as mp:
        if block_bytes is not None:
            mp.setattr(motive, "_BLOCK", block_bytes)
        mp.setattr(streaming, "WINDOW", 64)
        run_quiet("compare-curves", take, "--out", out, "--chunk-frames", 100)
    return json.loads((out / "manifest.json").read_text())


@pytest.mark.slow
@pytest.mark.parametrize("block_bytes", [2048, None], ids=["blocks<chunks", "blocks>chunks"])
def test_streamed_take_equals_one_chunk(gap_take, tmp_path, monkeypatch, small_batches,
                                        block_bytes):
    line = len((gap_take / "take.csv").read_bytes().splitlines()[-1])
    if block_bytes is not None:   # several blocks in the run of 60 frames without a pose
        assert 60 * line > 4 * block_bytes
    one, many = tmp_path / "one", tmp_path / "many"
    run_quiet("compare-curves", gap_take, "--out", one)
    man = _streamed(gap_take, many, monkeypatch, block_bytes)
    assert man["stream"]["streamed"] and man["stream"]["pieces"] >= 4
    assert json.loads((one / "manifest.json").read_text())["stream"]["pieces"] == 1
    assert man["options"]["chunk_frames"] == BATCH
    assert man["frames"]["with_pose"] == 460 - len(GAP) - sum(
        1 for f in range(460) if f % 97 == 96 and f not in GAP)
    same_compare_outputs(one, many)


@pytest.mark.slow
@pytest.mark.parametrize("which", ["best", "worst"])
def test_best_or_worst_posture_in_the_last_block(gap_take, tmp_path, monkeypatch, small_batches,
                                                which):
    ref = tmp_path / "ref"
    run_quiet("compare-curves", gap_take, "--out", ref)
    frame = json.loads((ref / "manifest.json").read_text())["postures"][which]
    assert frame > BATCH + 10           # past the first chunk: the cut take has two or more
    # the first frame + 1 rows: that posture is still the take's best (worst), and its last
    take = cut_take(gap_take, tmp_path / "cut", frame + 1,
                    blank_tip_rows=tuple(r for r in GAP if r <= frame))
    shutil.copy(gap_take / "truth.parquet", take / "truth.parquet")
    one, many = tmp_path / "one", tmp_path / "many"
    run_quiet("compare-curves", take, "--out", one)
    man = _streamed(take, many, monkeypatch, 2048)
    assert man["postures"][which] == frame == man["frames"]["total"] - 1
    assert man["stream"]["pieces"] >= 2
    same_compare_outputs(one, many)


@pytest.mark.slow
def test_streamed_reconstruct_equals_one_chunk(gap_take, tmp_path, monkeypatch, small_batches):
    one, many = tmp_path / "one", tmp_path / "many"
    run_quiet("reconstruct", gap_take, "--out", one)
    with monkeypatch.context() as mp:
        mp.setattr(motive, "_BLOCK", 2048)
        mp.setattr(streaming, "WINDOW", 64)
        run_quiet("reconstruct", gap_take, "--out", many, "--chunk-frames", 100)
    man = json.loads((many / "manifest.json").read_text())
    assert man["stream"]["streamed"] and man["stream"]["pieces"] >= 4
    assert man["frames"] == json.loads((one / "manifest.json").read_text())["frames"]
    same_reconstruct_outputs(one, many)
    assert not (many / ".phshape-scratch").exists()
