"""A frame counts once, in frame order (issue 22 item 5, reader level): Motive CSV and Parquet.

Duplicate frame numbers keep their first row, rows out of order are sorted, each with one
warning (through ``export_warnings``, the path of the cut-export warning); frame numbers beyond
2^53 (int64 would wrap) and header frame rates of 0, NaN or a negative number are errors naming
the file, line and column.
"""

from __future__ import annotations

import numpy as np
import pytest
from support.motive_text import V124, write

from phshape.errors import CaptureFormatError
from phshape.io import iter_blocks, motive, read_take, read_take_parquet, write_take_parquet
from phshape.io.motive import export_warnings
from phshape.take.capture import frame_order

HEAD = V124[: V124.index("Frame,Time (Seconds)")] + "Frame,Time (Seconds),TimeCode,X,Y,Z\n"


def _rows(n: int) -> tuple[list[str], np.ndarray]:
    rng = np.random.default_rng(4)
    values = rng.normal(scale=40.0, size=(n, 3))
    lines = [f"{i},{i / 100:.6f},15:26:46:{i % 100:02d}.00," + ",".join(repr(float(v))
                                                                   for v in values[i])
             for i in range(n)]
    return lines, values


def _text(lines: list[str], exported: int) -> str:
    head = HEAD.replace("Total Exported Frames,3", f"Total Exported Frames,{exported}")
    return head + "\n".join(lines) + "\n"


def test_frame_order_oracle():
    rows, dup, moved = frame_order(np.array([5, 3, 3, 9, 5, 1]))
    assert rows.tolist() == [5, 1, 0, 3] and dup == 2 and moved           # first of each kept
    assert frame_order(np.array([1, 2, 7])) == (None, 0, False)
    rows, dup, moved = frame_order(np.array([1, 1, 2]))
    assert rows.tolist() == [0, 2] and dup == 1 and not moved


@pytest.mark.parametrize("block", [None, 1024])
def test_repeated_rows_count_once(tmp_path, monkeypatch, block):
    """300 frames whose first 100 rows are written twice (header: 400 exported): 300 postures."""
    if block:
        monkeypatch.setattr(motive, "_BLOCK", block)
    lines, values = _rows(300)
    bad = lines[:100] + lines[:100] + lines[100:]
    cap = read_take(write(tmp_path, _text(bad, 400)))
    assert cap.n_frames == 300
    np.testing.assert_array_equal(cap.frame, np.arange(300))
    np.testing.assert_array_equal(cap.data, values)
    _, warns = export_warnings(cap)
    assert warns == [f"{cap.source}: frame numbers are not strictly increasing: 100 rows repeat "
                     "an earlier frame number and are dropped (the first row of each frame is "
                     "kept)"]                       # 400 rows read, as the header says: no "cut"


def test_the_first_row_of_a_frame_wins(tmp_path):
    lines, values = _rows(5)
    other = "2,0.020000,15:26:46:02.00,1.0,2.0,3.0"
    cap = read_take(write(tmp_path, _text(lines[:3] + [other] + lines[3:], 5)))
    np.testing.assert_array_equal(cap.data, values)            # the later row 2 is dropped


@pytest.mark.parametrize("block", [None, 1024])
def test_shuffled_rows_are_sorted_without_gaps(tmp_path, monkeypatch, block):
    if block:
        monkeypatch.setattr(motive, "_BLOCK", block)
    lines, values = _rows(300)
    perm = np.random.default_rng(2).permutation(300)
    cap = read_take(write(tmp_path, _text([lines[i] for i in perm], 300)))
    np.testing.assert_array_equal(cap.frame, np.arange(300))
    np.testing.assert_array_equal(cap.data, values)
    np.testing.assert_allclose(cap.time, np.arange(300) / 100, rtol=0, atol=1e-12)
    assert list(cap.timecode) == [f"15:26:46:{i % 100:02d}.00" for i in range(300)]
    _, warns = export_warnings(cap)
    assert cap.frame_gaps() == []
    assert warns == [f"{cap.source}: frame numbers are not strictly increasing: rows out of "
                     "frame order are sorted by frame number"]


def test_a_streamed_take_out_of_order_is_read_whole_and_sorted(tmp_path, monkeypatch):
    """Blocks already handed on cannot be sorted: iter_blocks pre-scans the frame numbers and
    yields such a take as one block, sorted, with the warning."""
    monkeypatch.setattr(motive, "_BLOCK", 1024)       # many blocks, the disorder in a late one
    lines, values = _rows(400)
    lines[350], lines[360] = lines[360], lines[350]
    blocks = iter_blocks(write(tmp_path, _text(lines, 400)), [("Marker", "A:m1")])
    got = list(blocks)
    assert len(got) == 1
    np.testing.assert_array_equal(got[0].frame, np.arange(400))
    np.testing.assert_array_equal(got[0].data, values)
    np.testing.assert_array_equal(blocks.capture.frame, np.arange(400))
    assert any("not strictly increasing" in w for w in blocks.capture.extra["reader_warnings"])


def test_a_streamed_take_in_order_streams_in_blocks(tmp_path, monkeypatch):
    monkeypatch.setattr(motive, "_BLOCK", 1024)
    lines, values = _rows(400)
    blocks = iter_blocks(write(tmp_path, _text(lines, 400)), [("Marker", "A:m1")])
    got = list(blocks)
    assert len(got) > 1 and blocks.streamed
    np.testing.assert_array_equal(np.concatenate([b.frame for b in got]), np.arange(400))
    np.testing.assert_array_equal(np.concatenate([b.data for b in got]), values)


@pytest.mark.parametrize("text", ["9223372036854775808", "1e300", "-9007199254740993", "inf"])
@pytest.mark.parametrize("at", [2, 250])
def test_a_frame_number_beyond_int64_is_an_error_naming_line_and_column(tmp_path, monkeypatch,
                                                                        text, at):
    monkeypatch.setattr(motive, "_BLOCK", 1024)
    lines, _ = _rows(300)
    lines[at] = text + lines[at][lines[at].index(","):]
    path = write(tmp_path, _text(lines, 300))
    with pytest.raises(CaptureFormatError, match=r"beyond the frame numbers phshape reads") as e:
        read_take(path)
    assert e.value.line == HEAD.count("\n") + at + 1 and e.value.column == 1
    assert str(e.value).startswith(path)


@pytest.mark.parametrize("rate", ["0", "NaN", "-120", "0.000000", "inf"])
@pytest.mark.parametrize("key", ["Export Frame Rate", "Capture Frame Rate"])
def test_a_frame_rate_that_is_not_positive_is_an_error(tmp_path, rate, key):
    lines, _ = _rows(3)
    text = _text(lines, 3).replace(f"{key},100", f"{key},{rate}", 1)
    assert f"{key},{rate}," in text
    with pytest.raises(CaptureFormatError, match=rf"{key} is '{rate}'") as e:
        read_take(write(tmp_path, text))
    cells = text.split("\n", 1)[0].split(",")
    assert e.value.line == 1 and cells[e.value.column - 1] == rate


def test_parquet_rows_in_order_and_frames_checked(tmp_path):
    lines, values = _rows(50)
    cap = read_take(write(tmp_path, _text(lines, 50)))
    perm = np.random.default_rng(5).permutation(50)
    perm = np.concatenate([perm, perm[:7]])                       # shuffled, 7 repeated
    from dataclasses import replace
    shuffled = replace(cap, frame=cap.frame[perm], time=cap.time[perm], data=cap.data[perm],
                       timecode=cap.timecode[perm])
    back = read_take_parquet(write_take_parquet(shuffled, tmp_path / "t.parquet"))
    np.testing.assert_array_equal(back.frame, np.arange(50))
    np.testing.assert_array_equal(back.data, values)
    _, warns = export_warnings(back)
    assert warns[0].endswith("frame numbers are not strictly increasing: 7 rows repeat an "
                             "earlier frame number and are dropped (the first row of each frame "
                             "is kept); rows out of frame order are sorted by frame number")
    huge = replace(cap, frame=np.where(np.arange(50) == 9, np.iinfo(np.int64).max, cap.frame))
    with pytest.raises(CaptureFormatError, match=r"t2\.parquet: frame number 9223372036854775807 "
                       r"\(row 10\) is beyond"):
        read_take_parquet(write_take_parquet(huge, tmp_path / "t2.parquet"))


def test_header_facts_read_anyway_are_warnings(tmp_path):
    """A newer 1.x format version and a Local coordinate space go where the other warnings go."""
    lines, _ = _rows(3)
    text = _text(lines, 3).replace("Format Version,1.24", "Format Version,1.27").replace(
        "Coordinate Space,Global", "Coordinate Space,Local")
    cap = read_take(write(tmp_path, text))
    _, warns = export_warnings(cap)
    assert warns == [f"{cap.source}: Format Version 1.27 is newer than 1.25; reading it as 1.25",
                     f"{cap.source}: Coordinate Space is Local: bone positions are relative to "
                     "their parents, not the world"]


def test_a_parquet_frame_rate_that_is_not_positive_is_an_error(tmp_path):
    from dataclasses import replace
    lines, _ = _rows(3)
    cap = read_take(write(tmp_path, _text(lines, 3)))
    bad = replace(cap, metadata={**cap.metadata, "Export Frame Rate": "nan"})
    with pytest.raises(CaptureFormatError, match=r"r\.parquet: phshape\.motive: Export Frame "
                       r"Rate is 'nan'"):
        read_take_parquet(write_take_parquet(bad, tmp_path / "r.parquet"))


def test_a_latin1_name_in_a_motive_header_is_decoded(tmp_path):
    lines, _ = _rows(3)
    raw = _text(lines, 3).encode("utf-8").replace(b"A:m1", b"A:m\xe91")     # Latin-1 e-acute
    path = tmp_path / "lat.csv"
    path.write_bytes(raw)
    assert read_take(path).names("Marker") == ["A:m\u00e91"]
