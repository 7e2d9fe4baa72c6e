"""A C3D take through the whole pipeline: simulate --format c3d, inspect, compare-curves,
calibrate, ik and fk; checked against the Motive CSV take of the same simulation.

The two takes hold the same noisy markers; the CSV stores metres with 6 decimals (1 um) and the
simulator's own rigid-body fit, the C3D stores float32 mm and its ends are re-fitted from the
plate-marker clusters by the config's ``cluster`` source. So every result agrees to a few um.
"""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from support.takes import DATA
from typer.testing import CliRunner

from phshape.cli import app

CBHA = DATA.parent / "configs" / "cbha.toml"
runner = CliRunner()


def run(*args):
    quiet = [] if args[0] == "inspect" else ["--quiet"]
    res = runner.invoke(app, [*map(str, args), *quiet])
    assert res.exit_code == 0, res.output
    return res


@pytest.fixture(scope="module")
def takes(tmp_path_factory):
    root = tmp_path_factory.mktemp("c3d")
    for fmt in ("c3d", "csv"):
        run("simulate", "--config", CBHA, "--out", root / fmt, "--mode", "random", "--frames",
            "32", "--seed", "5", "--occlusion", "0.02", "--format", fmt)
    return root / "c3d", root / "csv"


def test_simulate_writes_a_c3d_folder(takes):
    c3d, _ = takes
    assert sorted(p.name for p in c3d.iterdir()) == [
        "config.toml", "lengths.csv", "manifest.json", "take.c3d", "truth.parquet", "truth_frames.parquet"]
    assert c3d.joinpath("take.c3d").read_bytes()[1] == 0x50
    lengths = pd.read_csv(c3d / "lengths.csv")
    assert lengths["frame"].tolist() == list(range(1, 33))   # C3D frames count from 1


def test_inspect_says_c3d(takes):
    c3d, csv = takes
    info = json.loads(run("inspect", c3d / "take.c3d", "--json").stdout)
    assert info["format"] == "c3d" and info["first_frame"] == 1 and info["n_frames"] == 32
    assert info["length_units"] == "mm" and info["rigid_bodies"] == []
    ref = json.loads(run("inspect", csv / "take.csv", "--json").stdout)
    assert ref["format"] == "motive-csv"
    assert set(info) == set(ref)                              # the same fields for every format
    markers = {m["name"]: m["missing_fraction"] for m in info["markers"]}
    measured = {m["name"]: m["missing_fraction"] for m in ref["markers"] if m["type"] == "Marker"}
    assert markers == measured                                # same occlusions, same markers
    text = run("inspect", c3d / "take.c3d").stdout
    assert "C3D" in text


@pytest.mark.slow
def test_compare_curves_agrees_with_the_csv_take(takes, tmp_path):
    c3d, csv = takes
    for t in takes:
        run("compare-curves", t, "--out", tmp_path / t.name, "--curves", "hermite,quintic-ph,arc")
    a = pd.read_csv(tmp_path / "c3d" / "summary.csv").set_index("curve")
    b = pd.read_csv(tmp_path / "csv" / "summary.csv").set_index("curve")
    assert (a["n_postures"] == b["n_postures"]).all() and a["n_postures"].min() > 0
    np.testing.assert_allclose(a["mean_mm"], b["mean_mm"], atol=5e-3)
    ea = pd.read_parquet(tmp_path / "c3d" / "errors.parquet")
    assert ea["frame"].min() == 1


@pytest.mark.slow
def test_calibrate_ik_fk_run_on_the_c3d_take(takes, tmp_path):
    c3d, csv = takes
    run("calibrate", c3d, "--out", tmp_path / "model")
    cal = json.loads((tmp_path / "model" / "calibration.json").read_text())
    assert cal["training_takes"][0]["name"]
    for cmd, extra in (("ik", ()), ("fk", ("--methods", "ph,arc"))):
        for t in takes:
            run(cmd, t, "--out", tmp_path / f"{cmd}_{t.name}", *extra)
        a = pd.read_csv(tmp_path / f"{cmd}_c3d" / "summary.csv")
        b = pd.read_csv(tmp_path / f"{cmd}_csv" / "summary.csv")
        col = "mean_err_mm"
        assert np.isfinite(a[col]).all()
        np.testing.assert_allclose(a[col], b[col], atol=5e-3)


def test_convert_c3d_to_parquet_is_lossless(takes, tmp_path):
    c3d, _ = takes
    out = tmp_path / "take.parquet"
    res = runner.invoke(app, ["convert", str(c3d / "take.c3d"), str(out)])
    assert res.exit_code == 0, res.output
    a = json.loads(run("inspect", c3d / "take.c3d", "--json").stdout)
    b = json.loads(run("inspect", out, "--json").stdout)
    assert (a.pop("format"), b.pop("format")) == ("c3d", "parquet")
    a.pop("file"), b.pop("file")
    assert a == b
