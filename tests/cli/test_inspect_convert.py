"""`phshape inspect` and `phshape convert` end to end (typer CliRunner)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from support.motive_text import V125
from typer.testing import CliRunner

from phshape.cli import app
from phshape.io import read_take

DATA = Path(__file__).parents[1] / "io" / "data"
CMU = DATA / "cmuphyscomp_hmv-s16_sample_optitrack_take.csv"
RBM = DATA / "phausamann_rigid-body-motion_optitrack.csv"
runner = CliRunner()


def test_inspect_json_keys_and_values():
    result = runner.invoke(app, ["inspect", str(CMU), "--json"])
    assert result.exit_code == 0, result.output
    info = json.loads(result.stdout)
    for key in ("format_version", "n_frames", "first_frame", "last_frame", "frame_rate",
                "length_units", "rotation_type", "rigid_bodies", "markers"):
        assert key in info
    assert info["format_version"] == "1.21"
    assert (info["n_frames"], info["first_frame"], info["last_frame"]) == (250, 0, 249)
    assert info["frame_rate"] == 120.0 and info["length_units"] == "m"
    assert info["rotation_type"] == "Quaternion"
    assert [rb["name"] for rb in info["rigid_bodies"]] == ["Rigid Body 1"]
    missing = {m["name"]: m["missing_fraction"] for m in info["markers"]}
    assert missing["Unlabeled:105"] == 1.0 and missing["Rigid Body 1:Marker1"] == 0.0
    kinds = {m["name"]: m["type"] for m in info["markers"]}
    assert kinds["Rigid Body 1_1"] == "Rigid Body Marker"


def test_inspect_human_table_for_122():
    result = runner.invoke(app, ["inspect", str(RBM)])
    assert result.exit_code == 0, result.output
    out = result.stdout
    assert "Format version    1.22" in out
    assert "Frames            227 (first 0, last 226)" in out
    assert "Capture rate      240 Hz" in out and "Export rate       60 Hz" in out
    assert "not in the file" in out  # no Length Units: the user is told, nothing guessed
    assert "XYZ Euler" in out
    row = next(line for line in out.splitlines() if "RigidBody 02:Marker5" in line)
    assert row.split() == ["Marker", "RigidBody", "02:Marker5", "3", "0", "%"]
    # Unlabeled fragments are summarised unless --all.
    assert "Unlabeled 30390" not in out
    assert "2 rigid bodies, 8 markers, 3 unlabeled markers (tracked 63.0 % of frames" in out
    full = runner.invoke(app, ["inspect", str(RBM), "--all"]).stdout
    row = next(line for line in full.splitlines() if "Unlabeled 30390" in line)
    assert row.split() == ["Marker", "Unlabeled", "30390", "3", "76.2", "%"]


def test_inspect_reports_gaps_and_override(tmp_path):
    p = tmp_path / "v125.csv"
    p.write_text(V125)
    result = runner.invoke(app, ["inspect", str(p), "--json", "--length-units", "cm"])
    info = json.loads(result.stdout)
    assert info["frame_gaps"] == [{"after": 72211, "next": 75773, "missing": 3561}]
    assert info["length_units"] == "cm" and info["length_units_source"] == "override"
    human = runner.invoke(app, ["inspect", str(p)]).stdout
    assert "1 (3561 frames missing: 72211->75773)" in human


@pytest.mark.parametrize("content", ["comment,x\ninfo,version,1.1\n", "a;b\n", ""])
def test_bad_input_exits_3_with_one_line(tmp_path, content):
    p = tmp_path / "bad.csv"
    p.write_text(content)
    result = runner.invoke(app, ["inspect", str(p)])
    assert result.exit_code == 3
    err = result.stderr.strip()
    assert err.startswith("phshape: error: ") and "bad.csv" in err and "\n" not in err


def test_convert_writes_lossless_parquet(tmp_path):
    out = tmp_path / "take.parquet"
    result = runner.invoke(app, ["convert", str(CMU), str(out)])
    assert result.exit_code == 0, result.output
    assert "250 frames" in result.stdout
    a, b = read_take(CMU), read_take(out)
    assert a.columns == b.columns
    assert np.array_equal(a.data.view(np.uint64), b.data.view(np.uint64))
    # inspect accepts the Parquet form and says the same thing.
    j_csv = json.loads(runner.invoke(app, ["inspect", str(CMU), "--json"]).stdout)
    j_pq = json.loads(runner.invoke(app, ["inspect", str(out), "--json"]).stdout)
    j_csv.pop("file"), j_pq.pop("file")
    assert (j_csv.pop("format"), j_pq.pop("format")) == ("motive-csv", "parquet")
    assert j_csv == j_pq


def test_convert_refuses_existing_output_and_bad_suffix(tmp_path):
    out = tmp_path / "take.parquet"
    out.write_bytes(b"keep")
    result = runner.invoke(app, ["convert", str(RBM), str(out)])
    assert result.exit_code == 3 and "--overwrite" in result.stderr
    assert out.read_bytes() == b"keep"
    # --overwrite replaces only a phshape take Parquet, never a file phshape did not write
    result = runner.invoke(app, ["convert", str(RBM), str(out), "--overwrite"])
    assert result.exit_code == 3 and "not a phshape take Parquet" in result.stderr
    assert out.read_bytes() == b"keep"
    ours = tmp_path / "ours.parquet"
    assert runner.invoke(app, ["convert", str(RBM), str(ours), "--length-units", "m"]).exit_code == 0
    result = runner.invoke(app, ["convert", str(RBM), str(ours), "--overwrite",
                                 "--length-units", "cm"])
    assert result.exit_code == 0
    assert read_take(ours).length_units == "cm"
    result = runner.invoke(app, ["convert", str(RBM), str(tmp_path / "x.csv")])
    assert result.exit_code == 2


def test_convert_bad_input_leaves_nothing(tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("Format Version,1.23\n\n,Type,Marker\n,Name,a\n,,Position\nFrame,Time,X\n0,0,abc\n")
    out = tmp_path / "o.parquet"
    result = runner.invoke(app, ["convert", str(bad), str(out)])
    assert result.exit_code == 3
    assert "bad.csv, line 7, column 3: expected a number, got 'abc'" in result.stderr
    assert not out.exists()


def test_inspect_takes_a_take_folder_like_the_other_commands(tmp_path):
    folder = tmp_path / "take1"
    folder.mkdir()
    (folder / "take.csv").write_bytes(CMU.read_bytes())
    by_folder = runner.invoke(app, ["inspect", str(folder), "--json"])
    by_file = runner.invoke(app, ["inspect", str(folder / "take.csv"), "--json"])
    assert by_folder.exit_code == 0, by_folder.output
    assert json.loads(by_folder.stdout) == json.loads(by_file.stdout)
    two = tmp_path / "two"
    two.mkdir()
    for name in ("a.csv", "b.csv"):
        (two / name).write_bytes(CMU.read_bytes())
    result = runner.invoke(app, ["inspect", str(two)])
    assert result.exit_code == 3
    assert "holds 2 takes" in result.output and "a.csv" in result.output
