"""Corrupt and quirky C3D files: a clear error naming the byte, or what the file holds, never a
crash inside ezc3d (issue 22, items 3 and 4).

Every corrupt case is built from a file the project's own writer (or the byte-level test writer
``support.c3d_bytes``) makes, by changing the byte that holds one field of the C3D parameter
section (C3D User Guide: records of signed name length, group id, name, a 16-bit next-record
offset, then data type, dimensions, data and description). The fuzz tests read hundreds of
corrupt copies in child processes (``support.c3d_fuzz``), so a segfault is a failed test.
"""

from __future__ import annotations

import json
import re
import struct
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from support.c3d_bytes import write_int_c3d
from support.c3d_fuzz import mutants, read_in_children

from phshape.errors import CaptureFormatError
from phshape.io import read_c3d, read_take, write_c3d

VICON = Path(__file__).parent / "data" / "ezc3d_Vicon.c3d"
LABELS = [f"CBHA:m{i}" for i in range(25)]


def _take(tmp_path: Path, name: str = "take.c3d", n: int = 60, **kw) -> Path:
    rng = np.random.default_rng(3)
    pts = rng.uniform(-300, 300, (n, len(LABELS), 3))
    return write_c3d(tmp_path / name, LABELS, pts, frame_rate=120.0, **kw)


def _record(data: bytes, name: bytes) -> int:
    """Byte offset of a parameter record (its name-length byte), found by its name."""
    at = data.index(name)
    assert data[at - 2] == len(name)
    return at - 2


def _corrupt(path: Path, at: int, value: int) -> Path:
    buf = bytearray(path.read_bytes())
    buf[at] = value
    bad = path.with_name("bad.c3d")
    bad.write_bytes(bytes(buf))
    return bad


@pytest.mark.parametrize(("what", "where", "value", "message"), [
    ("dims", lambda d, r: r + 2 + 7 + 2 + 1, 142, r"parameter CORNERS has 142 dimensions"),
    ("dtype", lambda d, r: r + 2 + 7 + 2, 17, r"parameter CORNERS has data type 17"),
    ("offset", lambda d, r: r + 2 + 7 + 1, 0x7F, r"CORNERS.s next-record offset \d+ points outside"),
    ("group", lambda d, r: r + 1, 99, r"parameter CORNERS belongs to group 99, which the section does not"),
])
def test_a_corrupt_parameter_record_is_an_error_naming_the_byte(tmp_path, what, where, value,
                                                                  message):
    path = _take(tmp_path)
    data = path.read_bytes()
    rec = _record(data, b"CORNERS")
    at = where(data, rec)
    bad = _corrupt(path, at, value)
    with pytest.raises(CaptureFormatError, match=rf"^{re.escape(str(bad))}: parameter section, byte \d+: "
                       + message) as err:
        read_c3d(bad)
    shown = int(str(err.value).split("byte ")[1].split(":")[0])
    assert rec <= shown <= at + 1                        # the byte is the record's, not elsewhere


def test_processor_type_and_header_fields_are_checked(tmp_path):
    path = _take(tmp_path)
    data = path.read_bytes()
    start = (data[0] - 1) * 512
    with pytest.raises(CaptureFormatError, match=rf"byte {start + 3}: processor type 99"):
        read_c3d(_corrupt(path, start + 3, 99))
    for rate, text in ((0.0, "0"), (float("nan"), "nan"), (-120.0, "-120")):
        buf = bytearray(data)
        struct.pack_into("<f", buf, 20, rate)
        bad = tmp_path / "rate.c3d"
        bad.write_bytes(bytes(buf))
        with pytest.raises(CaptureFormatError, match=rf"rate\.c3d: header: the frame rate is "
                           rf"{text} Hz"):
            read_c3d(bad)
    with pytest.raises(CaptureFormatError, match=r"header, byte 0: the parameter section starts "
                       r"at block 1"):
        read_c3d(_corrupt(path, 0, 1))


def test_a_cut_parameter_section_is_a_truncated_file(tmp_path):
    path = _take(tmp_path)
    cut = tmp_path / "cut.c3d"
    cut.write_bytes(path.read_bytes()[:700])
    with pytest.raises(CaptureFormatError, match=r"cut\.c3d: truncated C3D file: 700 bytes"):
        read_c3d(cut)


def test_a_cut_data_section_reads_the_whole_frames_it_holds_with_a_warning(tmp_path):
    path = _take(tmp_path)
    full = read_c3d(path)
    data = path.read_bytes()
    start = (struct.unpack("<H", data[16:18])[0] - 1) * 512
    frame_bytes = 4 * len(LABELS) * 4
    cut = tmp_path / "cut.c3d"
    cut.write_bytes(data[:start + 20 * frame_bytes + 7])       # 20 whole frames and a bit
    cap = read_c3d(cut)
    assert cap.n_frames == 20
    np.testing.assert_array_equal(cap.data, full.data[:20])
    assert any("60 frames announced, the file holds data for 20" in w
               for w in cap.extra["reader_warnings"])


def test_the_ndi_quirk_header_word_loses_to_point_frames(tmp_path):
    """An NDI Optotrak export: 54 markers, 29 frames at 30 Hz, POINT:FRAMES = 29, header 1149."""
    rng = np.random.default_rng(8)
    labels = [f"M{i:02d}" for i in range(54)]
    pts = rng.uniform(-500, 500, (29, 54, 3))
    path = write_c3d(tmp_path / "ndi.c3d", labels, pts, frame_rate=30.0, header_last_frame=1149)
    assert struct.unpack("<H", path.read_bytes()[8:10])[0] == 1149     # the quirk is there
    cap = read_take(path)
    assert cap.n_frames == 29 and cap.export_frame_rate == 30.0
    assert cap.frame.tolist() == list(range(1, 30))
    np.testing.assert_allclose(cap.data.reshape(29, 54, 3), pts, rtol=0, atol=1e-4)  # float32
    assert cap.extra["reader_warnings"] == [
        f"{path}: the header's first/last frame words say 1149 frames, POINT:FRAMES says 29; "
        "reading POINT:FRAMES"]
    assert path.read_bytes()[8:10] == struct.pack("<H", 1149)           # the file is untouched


@pytest.mark.parametrize("frames_param", ["float", "long", "trial"])
def test_the_frame_count_of_other_writers_wins_over_the_header_word(tmp_path, frames_param):
    rng = np.random.default_rng(9)
    xyz = np.round(rng.uniform(-100, 100, (12, 3, 3)) * 10) / 10
    path = tmp_path / f"{frames_param}.c3d"
    path.write_bytes(write_int_c3d(["a", "b", "c"], xyz, scale=0.1, rate=50.0, first_frame=1,
                                   units="mm", frames_param=frames_param, header_last=900))
    cap = read_c3d(path)
    assert cap.n_frames == 12
    # the scale is a float32 (0.1 is stored as 0.10000000149): 1.5e-8 relative
    np.testing.assert_allclose(cap.data.reshape(12, 3, 3), xyz, rtol=2e-8, atol=0)
    assert len(cap.extra["reader_warnings"]) == 1 and "say 900 frames" in cap.extra["reader_warnings"][0]


def test_a_latin1_label_is_decoded(tmp_path):
    path = write_c3d(tmp_path / "lat.c3d", ["mark_e", "other"], np.ones((3, 2, 3)),
                     frame_rate=100.0)
    data = path.read_bytes()
    assert data.count(b"mark_e") == 1
    path.write_bytes(data.replace(b"mark_e", b"mark\xe9e"))      # a Latin-1 e-acute
    cap = read_c3d(path)
    assert cap.names("Marker") == ["mark\u00e9e", "other"]


def _fuzz(paths: list[Path]) -> Counter:
    results = read_in_children(paths)
    assert set(results) == {str(p) for p in paths}
    bad = {p: r for p, r in results.items() if r[0] not in ("ok", "error")}
    assert not bad, "\n".join(f"{p}: {s}\n{w}" for p, (s, w) in list(bad.items())[:5])
    for status, what in results.values():
        if status == "error":
            assert what.split(":")[0] in results  # the file named first, as given
    return Counter(s for s, _ in results.values())


def test_fuzz_small(tmp_path):
    """A few corrupt copies: no signal, no traceback (the slow test reads hundreds)."""
    (tmp_path / "src").mkdir()
    sim = _take(tmp_path / "src", n=30)
    paths = mutants(sim, tmp_path / "sim", 40, seed=1, cuts=5)
    paths += mutants(VICON, tmp_path / "vicon", 6, seed=2, cuts=2)
    # the case: a dimension count of 142 (ezc3d 1.7.2 segfaults on it)
    rec = _record(sim.read_bytes(), b"CORNERS")
    paths.append(_corrupt(sim, rec + 2 + 7 + 2 + 1, 142))
    counts = _fuzz(paths)
    assert counts["error"] > 0 and counts["ok"] > 0      # both outcomes are exercised


@pytest.mark.slow
def test_fuzz_hundreds_of_corrupt_copies(tmp_path):
    (tmp_path / "src").mkdir()
    sim = _take(tmp_path / "src")
    paths = mutants(sim, tmp_path / "sim", 400, seed=11, cuts=40)
    paths += mutants(VICON, tmp_path / "vicon", 120, seed=12, cuts=20)
    counts = _fuzz(paths)
    assert counts["error"] >= 20 and counts["ok"] >= 100     # both outcomes exercised


def test_the_fuzz_harness_sees_a_death_by_signal(tmp_path):
    """The harness records a child killed by a signal and reads on after it."""
    ok = _take(tmp_path, "ok.c3d", n=5)
    kill = tmp_path / "kill.c3d"
    kill.write_text("x")
    import support.c3d_fuzz as fuzz
    child = fuzz._CHILD
    try:
        fuzz._CHILD = "import os, signal\n" + child.replace(
            "    try:\n", "    if path.endswith('kill.c3d'): os.kill(os.getpid(), "
            "signal.SIGSEGV)\n    try:\n", 1)
        res = fuzz.read_in_children([kill, ok])
    finally:
        fuzz._CHILD = child
    assert res[str(kill)][0] == "signal 11"
    assert res[str(ok)] == ("ok", "5 frames")


def test_inspect_json_names_are_valid_utf8(tmp_path):
    from typer.testing import CliRunner

    from phshape.cli import app
    path = write_c3d(tmp_path / "lat.c3d", ["mark_e"], np.ones((3, 1, 3)), frame_rate=100.0)
    path.write_bytes(path.read_bytes().replace(b"mark_e", b"mark\xe9e"))
    res = CliRunner().invoke(app, ["inspect", str(path), "--json"])
    assert res.exit_code == 0, res.output
    raw = res.stdout_bytes
    info = json.loads(raw.decode("utf-8"))                         # strict UTF-8
    assert [m["name"] for m in info["markers"]] == ["mark\u00e9e"]


def test_a_repeated_label_is_renamed_with_a_warning(tmp_path):
    from phshape.io.motive import export_warnings
    path = write_c3d(tmp_path / "rep.c3d", ["a", "b", "a"], np.ones((2, 3, 3)), frame_rate=50.0)
    cap = read_c3d(path)
    assert cap.names("Marker") == ["a", "b", "a#2"]
    assert export_warnings(cap)[1] == [f"{path}: POINT 3 repeats the label 'a'; it is named 'a#2'"]


def test_a_short_parameter_block_count_reads_up_to_the_data(tmp_path):
    """Byte 3 of the section counts fewer blocks than the records use: read up to the data."""
    path = _take(tmp_path)
    data = path.read_bytes()
    start = (data[0] - 1) * 512
    assert data[start + 2] == 2 and struct.unpack("<H", data[16:18])[0] == 4
    short = _corrupt(path, start + 2, 1)
    np.testing.assert_array_equal(read_c3d(short).data, read_c3d(path).data)
    assert read_c3d(short).names("Marker") == LABELS


@pytest.mark.parametrize("processor", [85, 86])
def test_dec_and_mips_files_read_as_the_intel_one(tmp_path, processor):
    """The same take in the DEC and MIPS processor formats (test writer ``to_processor``)."""
    from support.c3d_bytes import to_processor
    rng = np.random.default_rng(4)
    pts = rng.uniform(-300, 300, (20, 4, 3))
    pts[3, 1] = np.nan                                         # a missing sample
    path = write_c3d(tmp_path / "intel.c3d", ["a", "b", "c", "d"], pts, frame_rate=200.0,
                     first_frame=7)
    other = tmp_path / f"p{processor}.c3d"
    other.write_bytes(to_processor(path.read_bytes(), processor))
    want, got = read_c3d(path), read_c3d(other)
    np.testing.assert_array_equal(got.data, want.data)
    assert np.isnan(got.data[3, 3:6]).all() and np.isfinite(got.data[4]).all()
    assert got.frame.tolist() == list(range(7, 27)) and got.export_frame_rate == 200.0
    assert got.names("Marker") == ["a", "b", "c", "d"] and got.length_units == "mm"
    if processor == 85:        # ezc3d decodes DEC files itself (it has no MIPS support)
        import ezc3d
        oracle = np.transpose(np.asarray(ezc3d.c3d(str(other))["data"]["points"])[:3], (2, 1, 0))
        np.testing.assert_array_equal(got.data.reshape(20, 4, 3), oracle)
