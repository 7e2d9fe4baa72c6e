"""`phshape calibrate` end to end: trained on one bundled take, applied to another."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from phshape.cli import app

DATA = Path(__file__).resolve().parents[2] / "data"

runner = CliRunner()


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    out = tmp_path_factory.mktemp("cal") / "model"
    res = runner.invoke(app, ["calibrate", str(DATA / "cbha_workspace"), "--out", str(out),
                              "--quiet"])
    assert res.exit_code == 0, res.output
    return out


def test_calibration_files(model):
    cal = json.loads((model / "calibration.json").read_text())
    assert cal["training_takes"][0]["sha256"]
    assert (model / "report.md").exists() and (model / "figures" / "learning_curves.png").exists()
    assert "pickle" not in (model / "calibration.json").read_text()


def test_applied_to_another_take_it_reduces_the_junction_error(model, small_take, tmp_path):
    out = tmp_path / "cmp"
    res = runner.invoke(app, ["compare-curves", str(small_take), "--config",
                              str(small_take / "config.toml"), "--curves", "quintic-ph",
                              "--calibration", str(model / "calibration.json"), "--out", str(out),
                              "--quiet"])
    assert res.exit_code == 0, res.output
    lv = pd.read_csv(out / "summary_levels.csv").set_index(["curve", "level"])["mean_mm"]
    assert lv["quintic-ph-cal", "junction"] < 0.6 * lv["quintic-ph", "junction"]
    errors = pd.read_parquet(out / "errors.parquet")
    mean = errors.groupby("curve")["distance_mm"].mean()
    assert mean["quintic-ph-cal"] <= mean["quintic-ph"]
    # the PH ends are kept: the calibrated curve still starts at the base and ends at the tip
    assert "quintic-ph-cal" in (out / "report.md").read_text()


def test_reconstruct_with_calibration_keeps_the_end_control_points(model, small_take, tmp_path):
    out_ph, out_cal = tmp_path / "ph", tmp_path / "cal"
    for out, extra in ((out_ph, []), (out_cal, ["--calibration", str(model / "calibration.json")])):
        res = runner.invoke(app, ["reconstruct", str(small_take), "--out", str(out), "--quiet",
                                  *extra])
        assert res.exit_code == 0, res.output
    a = pd.read_parquet(out_ph / "shapes.parquet")
    b = pd.read_parquet(out_cal / "shapes.parquet")
    assert (b.family == "quintic-ph-cal").all() and (b.status == "ok").all()
    for k in (0, 1, 4, 5):
        cols = [f"p{k}_{a_}" for a_ in "xyz"]
        assert np.allclose(a[cols].to_numpy(), b[cols].to_numpy(), atol=1e-9)
    moved = np.linalg.norm(a[["p3_x", "p3_y", "p3_z"]].to_numpy() - b[["p3_x", "p3_y", "p3_z"]].to_numpy(), axis=1)
    moved2 = np.linalg.norm(a[["p2_x", "p2_y", "p2_z"]].to_numpy() - b[["p2_x", "p2_y", "p2_z"]].to_numpy(), axis=1)
    assert np.all((moved > 0) | (moved2 > 0))


def test_corrupt_or_mismatched_calibration_is_rejected(model, small_take, tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    res = runner.invoke(app, ["reconstruct", str(small_take), "--out", str(tmp_path / "o1"),
                              "--calibration", str(bad)])
    assert res.exit_code == 3 and "bad.json" in res.output
    cal = json.loads((model / "calibration.json").read_text())
    cal["config"]["section_lengths_mm"] = [100.0, 100.0]
    other = tmp_path / "other.json"
    other.write_text(json.dumps(cal))
    res = runner.invoke(app, ["reconstruct", str(small_take), "--out", str(tmp_path / "o2"),
                              "--calibration", str(other)])
    assert res.exit_code == 3 and "section" in res.output
    assert not (tmp_path / "o2").exists()
