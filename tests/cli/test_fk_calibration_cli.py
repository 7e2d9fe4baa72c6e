"""`phshape calibrate-fk` and `phshape fk --length-calibration` (the ``*-cal`` PH-FKM methods)."""

from __future__ import annotations

import json
import re

import numpy as np
import pandas as pd
import pytest
from support.takes import DATA, cut_take
from typer.testing import CliRunner

import phshape
from phshape.cli import app
from phshape.errors import InputError, ModelFileError
from phshape.io.models import read_length_calibration, write_length_calibration
from phshape.io.outputs import file_sha256
from phshape.pipeline.fk_calibration import FKCalibration, load_length_calibration

runner = CliRunner()


@pytest.fixture(scope="module")
def workspace_cal(tmp_path_factory):
    """calibrate-fk on the whole bundled workspace take (668 postures): the model folder."""
    out = tmp_path_factory.mktemp("fkcal") / "cal"
    res = runner.invoke(app, ["calibrate-fk", str(DATA / "cbha_workspace"), "--out", str(out),
                              "--quiet"])
    assert res.exit_code == 0, res.output
    return out


@pytest.fixture(scope="module")
def traj60(tmp_path_factory):
    return cut_take(DATA / "cbha_trajectory", tmp_path_factory.mktemp("t60") / "traj60", 60)


def _tips(out):
    tips = pd.read_parquet(out / "tips.parquet")
    return {m: g.set_index("frame") for m, g in tips.groupby("method")}


@pytest.mark.slow
def test_workspace_calibration_lowers_the_ph6_error_on_the_trajectory(workspace_cal, traj60,
                                                                      tmp_path):
    out = tmp_path / "fk"
    res = runner.invoke(app, ["fk", str(traj60), "--methods", "ph6,ph6-cal,arc",
                              "--length-calibration", str(workspace_cal / "length_bias.json"),
                              "--out", str(out), "--quiet"])
    assert res.exit_code == 0, res.output
    by = _tips(out)
    tracked = by["tracked"][["x", "y", "z"]]
    err = {m: np.linalg.norm((by[m][["x", "y", "z"]] - tracked).to_numpy(), axis=1)
           for m in ("ph6", "ph6-cal", "arc")}
    summary = pd.read_csv(out / "summary.csv").set_index("method")
    for m, e in err.items():
        assert summary.loc[m, "mean_err_mm"] == pytest.approx(np.nanmean(e), rel=1e-9)
    # the calibration fitted on another take: ph6 from ~15 mm to ~1.5 mm on these 60 frames
    # (on the whole take 15.6 -> 1.50 mm, the arc FKM 1.93 mm; on these frames arc is 1.45 mm)
    assert np.nanmean(err["ph6-cal"]) < 0.2 * np.nanmean(err["ph6"])
    assert np.nanmean(err["ph6-cal"]) < 2.0
    # bias_applied: true on every frame of ph6-cal (inside the workspace's range), null elsewhere
    assert by["ph6-cal"].bias_applied.astype(bool).all()
    for m in ("ph6", "arc", "tracked"):
        assert by[m].bias_applied.isna().all(), m
    report = (out / "report.md").read_text()
    assert "Length-bias calibration" in report and "| ph6-cal | 60 | 0 |" in report
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["options"]["length_calibration"] == str(workspace_cal / "length_bias.json")


@pytest.mark.slow
def test_length_bias_json_round_trips_and_records_the_fit(workspace_cal, tmp_path):
    path = workspace_cal / "length_bias.json"
    doc = json.loads(path.read_text())
    assert doc["schema"] == "phshape.fk-length-calibration" and doc["version"] == 1
    assert doc["robot"]["name"] == "CBHA" and doc["robot"]["section_lengths_mm"] == [140.0, 120.0]
    assert doc["curve_options"] == {"selection": "min-energy", "energy": "bending",
                                    "tangent_scale": "chord"}
    (take,) = doc["takes"]
    assert take["name"] == "cbha_workspace" and take["postures"] == 668
    assert take["sha256"] == file_sha256(DATA / "cbha_workspace" / "take.csv")
    # the lambda table: every penalty, the chosen one the smallest held-out error, as the model
    search = doc["lambda_search"]
    assert [r["ridge"] for r in search] == [1e-3, 1e-2, 1e-1, 1.0, 10.0, 100.0]
    best = min(search, key=lambda r: r["cv_mean_abs_mm"])
    assert [r["chosen"] for r in search].count(True) == 1 and best["chosen"]
    assert doc["model"]["ridge"] == best["ridge"]
    assert doc["model"]["cv_error_mm"] == pytest.approx(best["cv_mean_abs_mm"], rel=1e-12)
    assert best["cv_mean_abs_mm"] < doc["model"]["raw_error_mm"]
    rng = doc["feature_range"]
    lo, hi = np.array(rng["min"]), np.array(rng["max"])
    assert np.all(lo < hi)
    np.testing.assert_allclose(rng["applied_lower"], lo - 0.1 * (hi - lo), atol=1e-9)
    np.testing.assert_allclose(rng["applied_upper"], hi + 0.1 * (hi - lo), atol=1e-9)
    # the mean total length stays within the workspace's potentiometer range
    lengths = pd.read_csv(DATA / "cbha_workspace" / "lengths.csv")
    mean_total = lengths[["L1", "L2", "L3"]].mean(axis=1)
    k = rng["features"].index("mean(L)")
    assert mean_total.min() - 1e-6 <= lo[k] and hi[k] <= mean_total.max() + 1e-6
    # read -> write -> read: the same bytes and the same model
    cal = load_length_calibration(path)
    again = tmp_path / "again.json"
    write_length_calibration(again, cal.to_dict())
    assert again.read_text() == path.read_text()
    back = FKCalibration.from_dict(read_length_calibration(again), str(again))
    for field in ("mean", "scale", "coef", "lower", "upper"):
        np.testing.assert_array_equal(getattr(back.bias, field), getattr(cal.bias, field))
    report = (workspace_cal / "report.md").read_text()
    for text in ("holds only inside the calibration range", "5-fold cross-validation",
                 "Calibration range", "mean abs e before (mm)", "| cbha_workspace | 668 |"):
        assert text in report, text
    assert json.loads((workspace_cal / "manifest.json").read_text())["command"] == "calibrate-fk"


@pytest.mark.slow
def test_frames_outside_the_calibration_range_keep_their_raw_lengths(tmp_path):
    """Calibrated on the trajectory's first 140 frames; its frames 146-149 leave that range."""
    cal_take = cut_take(DATA / "cbha_trajectory", tmp_path / "t140", 140)
    run_take = cut_take(DATA / "cbha_trajectory", tmp_path / "t150", 150)
    cal = tmp_path / "cal"
    res = runner.invoke(app, ["calibrate-fk", str(cal_take), "--out", str(cal), "--quiet"])
    assert res.exit_code == 0, res.output
    out = tmp_path / "fk"
    res = runner.invoke(app, ["fk", str(run_take), "--methods", "ph6,ph6-cal",
                              "--length-calibration", str(cal / "length_bias.json"),
                              "--out", str(out), "--quiet"])
    assert res.exit_code == 0, res.output
    by = _tips(out)
    applied = by["ph6-cal"].bias_applied.astype(bool)
    outside = applied.index[~applied.to_numpy()]
    assert 0 < len(outside) < 20 and applied.iloc[:140].all()
    # outside the range ph6-cal solves with the raw lengths: the ph6 tip
    np.testing.assert_allclose(by["ph6-cal"].loc[outside, ["x", "y", "z"]].to_numpy(),
                               by["ph6"].loc[outside, ["x", "y", "z"]].to_numpy(), atol=1e-6)
    inside = applied.index[applied.to_numpy()]
    moved = np.linalg.norm(by["ph6-cal"].loc[inside, ["x", "y", "z"]].to_numpy()
                           - by["ph6"].loc[inside, ["x", "y", "z"]].to_numpy(), axis=1)
    assert np.all(moved > 0.1)
    report = (out / "report.md").read_text()
    assert f"| ph6-cal | {len(inside)} | {len(outside)} |" in report
    assert "outside the length calibration's range" in res.output


def test_cal_method_needs_the_option(traj60, tmp_path):
    out = tmp_path / "fk"
    res = runner.invoke(app, ["fk", str(traj60), "--methods", "ph6-cal", "--out", str(out)])
    assert res.exit_code == 3, res.output
    lines = [ln for ln in res.output.splitlines() if ln.startswith("phshape: error")]
    assert len(lines) == 1 and "--length-calibration" in lines[0] and "calibrate-fk" in lines[0]
    assert not out.exists()


@pytest.mark.slow
def test_calibration_for_another_robot_or_curve_options_is_refused(workspace_cal, traj60,
                                                                   tmp_path):
    other = cut_take(DATA / "cbha_trajectory", tmp_path / "other", 20)
    cfg = other / "config.toml"
    text = cfg.read_text()
    assert "section_lengths_mm = [140.0, 120.0]" in text
    cfg.write_text(text.replace("section_lengths_mm = [140.0, 120.0]",
                                "section_lengths_mm = [150.0, 120.0]"))
    model = str(workspace_cal / "length_bias.json")
    res = runner.invoke(app, ["fk", str(other), "--methods", "ph6-cal", "--length-calibration",
                              model, "--out", str(tmp_path / "a")])
    assert res.exit_code == 3, res.output
    assert "another configuration" in res.output and "section_lengths_mm" in res.output
    assert not (tmp_path / "a").exists()
    res = runner.invoke(app, ["fk", str(traj60), "--methods", "ph6-cal", "--energy", "total",
                              "--length-calibration", model, "--out", str(tmp_path / "b")])
    assert res.exit_code == 3, res.output
    assert "--energy: calibration bending, run total" in res.output


@pytest.mark.slow
def test_bad_calibration_files_are_one_line_errors(workspace_cal, traj60, tmp_path):
    good = json.loads((workspace_cal / "length_bias.json").read_text())
    cases = {
        "truncated.json": (workspace_cal / "length_bias.json").read_text()[:200],
        "other.json": json.dumps({"schema": "phshape.hybrid-model", "version": 1}),
        "nan.json": (workspace_cal / "length_bias.json").read_text().replace(
            str(good["model"]["ridge"]), "NaN", 1),
        "extra.json": json.dumps({**good, "comment": "x"}),
        "coef.json": json.dumps({**good, "model": {**good["model"],
                                                   "coef": good["model"]["coef"][:-1]}}),
        "range.json": json.dumps({**good, "feature_range": {**good["feature_range"],
                                                            "applied_lower": [0.0] * 10}}),
    }
    for name, text in cases.items():
        path = tmp_path / name
        path.write_text(text)
        with pytest.raises(ModelFileError, match=re.escape(str(path))):
            load_length_calibration(path)
    res = runner.invoke(app, ["fk", str(traj60), "--methods", "ph6-cal", "--length-calibration",
                              str(tmp_path / "truncated.json"), "--out", str(tmp_path / "o")])
    assert res.exit_code == 3, res.output
    errors = [ln for ln in res.output.splitlines() if ln.startswith("phshape: error")]
    assert len(errors) == 1 and "line" in errors[0] and "column" in errors[0]


def test_calibrate_fk_refuses_too_few_postures_and_foreign_folders(traj60, tmp_path):
    out = tmp_path / "cal"
    res = runner.invoke(app, ["calibrate-fk", str(traj60), "--out", str(out)])
    assert res.exit_code == 3, res.output
    assert "at least 132 postures" in res.output and not out.exists()
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("a user's file")
    res = runner.invoke(app, ["calibrate-fk", str(traj60), "--out", str(mine), "--overwrite"])
    assert res.exit_code == 3, res.output
    assert (mine / "notes.txt").read_text() == "a user's file"


@pytest.mark.slow
def test_python_api_fk_takes_the_length_calibration(workspace_cal, traj60, tmp_path):
    cal = workspace_cal / "length_bias.json"
    got = phshape.fk(traj60, methods="ph6-cal", length_calibration=cal)
    out = tmp_path / "fk"
    res = runner.invoke(app, ["fk", str(traj60), "--methods", "ph6-cal", "--length-calibration",
                              str(cal), "--out", str(out), "--quiet"])
    assert res.exit_code == 0, res.output
    want = pd.read_parquet(out / "tips.parquet")
    cols = ["frame", "method", "x", "y", "z", "bias_applied"]
    pd.testing.assert_frame_equal(got.table[cols].reset_index(drop=True),
                                  want[cols].reset_index(drop=True))
    with pytest.raises(InputError, match="--length-calibration"):
        phshape.fk(traj60, methods="ph6-cal")
