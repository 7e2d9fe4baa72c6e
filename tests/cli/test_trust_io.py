"""Issue 22 items 3-6 through the commands: a corrupt C3D is exit 3 (never a signal), the readers'
warnings reach ``--strict``, the manifest and ``inspect --json``, and a frame counts once.

The corrupt-file runs go through ``python -m phshape`` in a child process, so that a segfault is a
failed test and not a crash of pytest.
"""

from __future__ import annotations

import json
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from support.takes import DATA, cut_take
from typer.testing import CliRunner

from phshape.cli import app

CBHA = DATA.parent / "configs" / "cbha.toml"
FAST = ["--curves", "hermite,arc", "--quiet"]
runner = CliRunner()


def _phshape(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "phshape", *map(str, args)], capture_output=True,
                          text=True, timeout=300, cwd=cwd)


@pytest.fixture(scope="module")
def c3d_take(tmp_path_factory) -> Path:
    """``phshape simulate --format c3d -n 60`` (the issue's take)."""
    out = tmp_path_factory.mktemp("c3d") / "sim"
    res = runner.invoke(app, ["simulate", "--config", str(CBHA), "--out", str(out), "--format",
                              "c3d", "-n", "60"])
    assert res.exit_code == 0, res.output
    return out


def _corrupt_folder(c3d_take: Path, tmp_path: Path) -> tuple[Path, bytes]:
    folder = tmp_path / "bad"
    folder.mkdir()
    data = bytearray((c3d_take / "take.c3d").read_bytes())
    data[1290] = 142                                   # the issue's byte
    (folder / "take.c3d").write_bytes(bytes(data))
    for name in ("config.toml", "lengths.csv"):
        (folder / name).write_bytes((c3d_take / name).read_bytes())
    return folder, bytes(data)


BYTE_1290 = "take.c3d: parameter section, byte 1290: parameter CORNERS has 142 dimensions"


def test_the_issue_corrupt_c3d_is_exit_3_in_process(c3d_take, tmp_path):
    folder, data = _corrupt_folder(c3d_take, tmp_path)
    for args in (["inspect", str(folder / "take.c3d"), "--json"],
                 ["compare-curves", str(folder), "--out", str(tmp_path / "o"), *FAST]):
        res = runner.invoke(app, args)
        assert res.exit_code == 3 and BYTE_1290 in res.stderr, (args, res.output)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad"]      # no output, no temp folder
    assert (folder / "take.c3d").read_bytes() == data                 # the input is untouched


@pytest.mark.slow
def test_the_issue_corrupt_c3d_is_exit_3_for_every_command(c3d_take, tmp_path):
    """As a user runs them: ``python -m phshape`` (a segfault would be exit -11 here)."""
    folder, data = _corrupt_folder(c3d_take, tmp_path)
    for args in (["inspect", "take.c3d"], ["inspect", "take.c3d", "--json"],
                 ["compare-curves", ".", "--out", "../o", *FAST]):
        res = _phshape(*args, cwd=folder)
        assert res.returncode == 3, (args, res.returncode, res.stderr)
        assert BYTE_1290 in res.stderr and "Traceback" not in res.stderr, res.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad"]      # no output, no temp folder
    assert (folder / "take.c3d").read_bytes() == data                 # the input is untouched


@pytest.fixture(scope="module")
def ndi_take(c3d_take, tmp_path_factory) -> Path:
    """The simulated C3D take with the NDI header quirk: last-frame word 1149, 60 frames."""
    folder = tmp_path_factory.mktemp("ndi") / "ndi"
    folder.mkdir()
    data = bytearray((c3d_take / "take.c3d").read_bytes())
    struct.pack_into("<H", data, 8, 1149)
    (folder / "take.c3d").write_bytes(bytes(data))
    for name in ("config.toml", "lengths.csv"):
        (folder / name).write_bytes((c3d_take / name).read_bytes())
    return folder


QUIRK = ("{path}: the header's first/last frame words say 1149 frames, POINT:FRAMES says 60; "
         "reading POINT:FRAMES")


def test_inspect_reads_the_ndi_quirk_and_lists_its_warning(ndi_take):
    res = runner.invoke(app, ["inspect", str(ndi_take / "take.c3d"), "--json"])
    assert res.exit_code == 0, res.output
    info = json.loads(res.stdout)
    assert info["n_frames"] == 60 and info["last_frame"] == 60
    assert info["warnings"] == [QUIRK.format(path=ndi_take / "take.c3d")]


@pytest.mark.slow
def test_the_ndi_quirk_warning_reaches_strict_and_the_manifest(ndi_take, tmp_path):
    res = runner.invoke(app, ["compare-curves", str(ndi_take), "--out", str(tmp_path / "o"),
                              *FAST])
    assert res.exit_code == 0, res.output
    manifest = json.loads((tmp_path / "o" / "manifest.json").read_text())
    assert QUIRK.format(path=ndi_take / "take.c3d") in manifest["warnings"]
    res = runner.invoke(app, ["compare-curves", str(ndi_take), "--out", str(tmp_path / "s"),
                              "--strict", *FAST])
    assert res.exit_code == 3 and QUIRK.format(path=ndi_take / "take.c3d") in res.stderr and "--strict" in res.stderr
    assert not (tmp_path / "s").exists()


def _rows(folder: Path):
    lines = (folder / "take.csv").read_text().splitlines(keepends=True)
    k = next(i for i, ln in enumerate(lines) if ln.startswith("Frame,")) + 1
    return lines[:k], lines[k:]


def _write(folder: Path, head, rows, exported: int) -> None:
    head = [head[0].replace("Total Exported Frames,300", f"Total Exported Frames,{exported}"),
            *head[1:]]
    (folder / "take.csv").write_text("".join(head + rows))


@pytest.fixture()
def repeated(tmp_path) -> Path:
    """40 frames whose first 10 rows are written twice; the header says 50 exported."""
    folder = cut_take(DATA / "cbha_trajectory", tmp_path / "rep", 40)
    head, rows = _rows(folder)
    _write(folder, head, rows[:10] + rows, 50)
    return folder


REPEAT = ("frame numbers are not strictly increasing: 10 rows repeat an earlier frame number and "
          "are dropped (the first row of each frame is kept)")


def test_inspect_counts_a_repeated_frame_once(repeated):
    info = json.loads(runner.invoke(app, ["inspect", str(repeated / "take.csv"), "--json"]).stdout)
    assert info["n_frames"] == 40 and info["duplicate_frames"] == []
    assert info["warnings"] == [f"{repeated / 'take.csv'}: {REPEAT}"]


@pytest.mark.slow
def test_repeated_rows_report_each_posture_once_and_strict_fails(repeated, tmp_path):
    res = runner.invoke(app, ["compare-curves", str(repeated), "--out", str(tmp_path / "o"),
                              "--curves", "hermite,arc"])
    assert res.exit_code == 0, res.output
    assert "in 40 of 40 postures" in res.stdout
    manifest = json.loads((tmp_path / "o" / "manifest.json").read_text())
    assert any(REPEAT in w for w in manifest["warnings"])
    res = runner.invoke(app, ["compare-curves", str(repeated), "--out", str(tmp_path / "s"),
                              "--strict", *FAST])
    assert res.exit_code == 3 and REPEAT in res.stderr


def test_shuffled_rows_have_no_frame_gaps(tmp_path):
    folder = cut_take(DATA / "cbha_trajectory", tmp_path / "shuf", 60)
    head, rows = _rows(folder)
    perm = np.random.default_rng(1).permutation(len(rows))
    _write(folder, head, [rows[i] for i in perm], 60)
    info = json.loads(runner.invoke(app, ["inspect", str(folder / "take.csv"), "--json"]).stdout)
    assert info["n_frames"] == 60 and info["frame_gaps"] == []
    assert (info["first_frame"], info["last_frame"]) == (0, 59)
    assert info["warnings"] == [f"{folder / 'take.csv'}: frame numbers are not strictly "
                                "increasing: rows out of frame order are sorted by frame number"]


# ---- the poses' warnings (phshape.take.poses.take_warning, caught by the run) -------------


@pytest.fixture()
def gappy(tmp_path) -> Path:
    folder = cut_take(DATA / "cbha_trajectory", tmp_path / "gap", 30, blank_tip_rows=(3, 4, 10))
    head, rows = _rows(folder)
    _write(folder, head, rows, 30)
    return folder


NO_POSE = "3 of 30 frames have no base/tip pose"


def test_frames_without_a_pose_fail_strict(gappy, tmp_path):
    res = runner.invoke(app, ["compare-curves", str(gappy), "--out", str(tmp_path / "s"),
                              "--strict", *FAST])
    assert res.exit_code == 3 and NO_POSE in res.stderr


@pytest.mark.slow
def test_frames_without_a_pose_are_in_the_manifest(gappy, tmp_path):
    res = runner.invoke(app, ["compare-curves", str(gappy), "--out", str(tmp_path / "o"), *FAST])
    assert res.exit_code == 0, res.output
    manifest = json.loads((tmp_path / "o" / "manifest.json").read_text())
    assert any(NO_POSE in w for w in manifest["warnings"])


def test_frames_without_a_pose_are_in_inspect_json(gappy):
    res = runner.invoke(app, ["inspect", str(gappy / "take.csv"), "--json", "--config",
                              str(gappy / "config.toml")])
    assert res.exit_code == 0, res.output
    assert any(NO_POSE in w for w in json.loads(res.stdout)["warnings"])


def _time_off(folder: Path) -> None:
    """Row 5's Time (Seconds) 20 ms off frame / rate (Motive rounds to 1 us; tolerance 1.5 ms)."""
    head, rows = _rows(folder)
    cells = rows[5].split(",")
    cells[1] = f"{float(cells[1]) + 0.02:.6f}"
    rows[5] = ",".join(cells)
    _write(folder, head, rows, len(rows))


def test_time_that_differs_from_frame_over_rate_fails_strict(tmp_path):
    folder = cut_take(DATA / "cbha_trajectory", tmp_path / "t", 30)
    _time_off(folder)
    res = runner.invoke(app, ["inspect", str(folder / "take.csv"), "--json", "--config",
                              str(folder / "config.toml")])
    assert res.exit_code == 0, res.output
    assert any("Time (Seconds) differs from Frame / Export Frame Rate" in w
               for w in json.loads(res.stdout)["warnings"])
    res = runner.invoke(app, ["compare-curves", str(folder), "--out", str(tmp_path / "s"),
                              "--strict", *FAST])
    assert res.exit_code == 3 and "differs from Frame / Export Frame Rate" in res.stderr
