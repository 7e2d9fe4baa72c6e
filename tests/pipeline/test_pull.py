"""The pull pipeline (issue 23): readers yield blocks, poses are computed per block, pieces are
re-cut from the pose blocks, and a use case loops over the pieces. Nothing calls back up."""

from __future__ import annotations

import inspect

import numpy as np
import pytest
from support.chunking import BATCH, use_small_batches
from support.motive_text import V124, write
from support.takes import DATA, cut_take

from phshape.errors import CaptureFormatError
from phshape.io import WholeTake, iter_blocks, motive, read_take, write_take_parquet
from phshape.io.motive import MotiveBlocks
from phshape.pipeline.common import load_take, read_lengths
from phshape.pipeline.measures import frame_chunks
from phshape.pipeline.takestream import TakeSource, iter_pieces
from phshape.take import poses as poses_mod
from phshape.take.config import load_config
from phshape.take.poses import compute_poses, config_entities

HEAD = V124[: V124.index("Frame,Time (Seconds)")] + "Frame,Time (Seconds),TimeCode,X,Y,Z\n"


def _text(n: int, ragged_at: int | None = None) -> tuple[str, np.ndarray]:
    rng = np.random.default_rng(11)
    values = rng.normal(scale=40.0, size=(n, 3))
    lines = []
    for i in range(n):
        lines.append(f"{i},{i / 100:.6f},15:26:00:{i % 100:02d}.00," +
                     ",".join(repr(float(v)) for v in values[i]))
        if i == ragged_at:
            lines.append(",,")   # a ragged padding line: the fast engine gives up, the exact one skips it
    return HEAD + "\n".join(lines) + "\n", values


def _joined(blocks) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    parts = list(blocks)
    return (np.concatenate([b.frame for b in parts]), np.concatenate([b.time for b in parts]),
            np.concatenate([b.data for b in parts]), len(parts))


def test_motive_blocks_are_the_take_read_whole(tmp_path, monkeypatch):
    monkeypatch.setattr(motive, "_BLOCK", 1024)
    path = write(tmp_path, _text(800)[0])
    whole = read_take(path)
    blocks = iter_blocks(path)
    assert isinstance(blocks, MotiveBlocks) and blocks.streamed and blocks.capture is None
    frame, time, data, count = _joined(blocks)
    assert count > 10
    np.testing.assert_array_equal(frame, whole.frame)
    np.testing.assert_array_equal(time, whole.time)
    np.testing.assert_array_equal(data, whole.data)
    cap = blocks.capture
    assert cap.extra["streamed"] and cap.data.shape == (800, 0)
    assert blocks.rows_hint >= 800
    np.testing.assert_array_equal(cap.frame, whole.frame)
    assert list(cap.timecode) == list(whole.timecode)


def test_a_late_block_the_fast_engine_rejects_resumes_without_losing_or_repeating_rows(
        tmp_path, monkeypatch):
    monkeypatch.setattr(motive, "_BLOCK", 1024)
    text, values = _text(800, ragged_at=600)
    path = write(tmp_path, text)
    blocks = iter_blocks(path)
    frame, _, data, count = _joined(blocks)
    assert count >= 2                      # rows went out before the exact pass took over
    np.testing.assert_array_equal(frame, np.arange(800))
    np.testing.assert_array_equal(data, values)
    assert blocks.capture.extra["engine"] == "python"


def test_a_bad_cell_in_a_late_block_stops_the_blocks_naming_line_and_column(tmp_path,
                                                                             monkeypatch):
    monkeypatch.setattr(motive, "_BLOCK", 1024)
    text, _ = _text(500)
    lines = text.split("\n")
    first = lines.index(next(s for s in lines if s.startswith("0,")))
    lines[first + 400] = lines[first + 400].rsplit(",", 1)[0] + ",1.5x"
    got = []
    with pytest.raises(CaptureFormatError) as err:
        for b in iter_blocks(write(tmp_path, "\n".join(lines))):
            got.append(b.n_frames)
    assert err.value.line == first + 401 and err.value.column == 6
    assert 0 < sum(got) <= 400            # the rows before it were delivered, not the bad one


def test_parquet_and_c3d_takes_are_one_block_through_the_same_interface(tmp_path):
    src = read_take(DATA / "cbha_trajectory" / "take.csv")
    path = tmp_path / "take.parquet"
    write_take_parquet(src, path)
    blocks = iter_blocks(path)
    assert isinstance(blocks, WholeTake) and not blocks.streamed and blocks.template is None
    got = list(blocks)
    assert len(got) == 1 and blocks.capture is got[0] and blocks.rows_hint == src.n_frames
    np.testing.assert_array_equal(got[0].frame, src.frame)


def test_the_poses_of_a_take_streamed_in_blocks_are_the_whole_takes(tmp_path, monkeypatch):
    folder = cut_take(DATA / "cbha_trajectory", tmp_path / "t", 300)
    monkeypatch.setattr(motive, "_BLOCK", 50_000)    # about 40 rows a block
    cfg = load_config(folder / "config.toml")
    source = TakeSource(folder / "take.csv", "t", cfg)
    parts = list(source)
    assert source.streamed and len(parts) > 3
    want = compute_poses(read_take(folder / "take.csv"), cfg, read_lengths(cfg))
    for name in ("frame", "time_file", "tip", "tip_tangent", "valid", "world_to_base"):
        np.testing.assert_array_equal(np.concatenate([getattr(p, name) for p in parts]),
                                      getattr(want, name), err_msg=name)
    # a streamed take's time is the file's; the time rule is applied over the whole take
    np.testing.assert_array_equal(np.concatenate([p.time for p in parts]), want.time_file)
    assert source.capture.n_frames == 300 and source.capture.data.shape == (300, 0)


def test_pieces_of_a_streamed_take_are_its_frame_chunks(tmp_path, monkeypatch):
    folder = cut_take(DATA / "cbha_trajectory", tmp_path / "t", 300)
    monkeypatch.setattr(motive, "_BLOCK", 50_000)
    use_small_batches(monkeypatch)          # chunks of BATCH frames with a pose
    cfg = load_config(folder / "config.toml")
    take = load_take(folder / "take.csv", cfg)
    pieces = list(iter_pieces(TakeSource(folder / "take.csv", "t", cfg), folder / "take.csv",
                              "t", cfg, BATCH, exact=True))
    want = frame_chunks(take.poses.valid, BATCH)
    assert len(want) > 2
    assert [slice(p.start, p.start + len(p.take.poses.frame)) for p in pieces] == want
    for p, rows in zip(pieces, want, strict=True):
        np.testing.assert_array_equal(p.take.level_points, take.level_points[rows])


def test_nothing_below_the_pipeline_takes_a_consumer_or_a_sink():
    # the blocks are pulled: readers and poses have no callback parameter
    import phshape.io as io_pkg
    for fn in (io_pkg.read_take, motive.read_motive_csv, poses_mod.PoseStream.__init__,
               poses_mod.block_poses, poses_mod.iter_block_poses):
        params = inspect.signature(fn).parameters
        assert not {"sink", "consumer", "callback"} & set(params), fn.__qualname__
    assert config_entities  # the entities the blocks keep come from the config


@pytest.mark.parametrize("command", [["compare-curves", "--curves", "hermite,arc"],
                                     ["reconstruct", "--curve", "hermite"]])
def test_a_unit_mistake_stops_a_streamed_take_before_its_first_block_goes_on(
        tmp_path, monkeypatch, command):
    from typer.testing import CliRunner

    from phshape.cli import app
    from phshape.pipeline import takestream

    folder = cut_take(DATA / "cbha_trajectory", tmp_path / "t", 120)
    lines = (folder / "take.csv").read_text().splitlines(keepends=True)
    assert "Length Units,Meters" in lines[0]
    lines[0] = lines[0].replace("Length Units,Meters", "Length Units,Millimeters")
    (folder / "take.csv").write_text("".join(lines))
    monkeypatch.setattr(takestream, "EARLY_REACH_FRAMES", 10)
    passed = []
    real = takestream.recut

    def watched(blocks, *a, **k):
        def seen():
            for b in blocks:
                passed.append(len(b.frame))
                yield b
        return real(seen(), *a, **k)

    monkeypatch.setattr(takestream, "recut", watched)
    res = CliRunner().invoke(app, [command[0], str(folder), *command[1:], "--quiet", "--out",
                                   str(tmp_path / "o")])
    assert res.exit_code == 3, res.output
    assert "frames with a pose" in res.stderr and "not read further" in res.stderr
    assert "1000x too small" in res.stderr
    assert not passed and not (tmp_path / "o").exists()
