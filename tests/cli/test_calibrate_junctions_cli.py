"""`phshape calibrate` with several tracked junctions, end to end, on a three-section take whose
shapes are chains of constant-curvature arcs (tests/support/arm_take.py: not phshape's simulator,
not a quintic), then applied by compare-curves and reconstruct."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from support.arm_take import write_arm_take
from typer.testing import CliRunner

from phshape.cli import app
from phshape.pipeline.calibrate import load_calibration_for_apply
from phshape.pipeline.common import CurveOptions, build_curves, load_config_for, load_take

# End-to-end runs of the command (seconds each): part of the full suite, not the fast subset.
pytestmark = pytest.mark.slow

runner = CliRunner()
FAST = ["--hidden", "5", "--max-epochs", "40", "--quiet"]


@pytest.fixture(scope="module")
def arcs(tmp_path_factory):
    root = tmp_path_factory.mktemp("arcs")
    train = write_arm_take(root / "train", 200, seed=1)
    hold = write_arm_take(root / "hold", 100, seed=2)
    out = root / "model"
    res = runner.invoke(app, ["calibrate", str(train / "take.csv"), "--holdout",
                              str(hold / "take.csv"), "--out", str(out), *FAST])
    assert res.exit_code == 0, res.output
    return train, hold, out


def test_the_file_records_both_junctions(arcs):
    _, _, out = arcs
    cal = json.loads((out / "calibration.json").read_text())
    assert cal["config"]["junction_levels"] == [[1, "junction1"], [2, "junction2"]]
    assert cal["config"]["length_inputs"] == [f"L{k}_{a}" for k in (1, 2) for a in (1, 2, 3, 4)]
    info = cal["info"]["junctions"]
    assert info["junction1"]["moved_p2"] > 0.9 * 200 and info["junction2"]["moved_p3"] > 0.9 * 200
    assert cal["networks"]["runtime"]["layer_sizes"] == [14, 5, 8]


def test_held_out_error_at_each_junction_is_lower_than_uncalibrated(arcs):
    _, _, out = arcs
    ev = pd.read_csv(out / "evaluation.csv")
    hold = ev[ev.set == "holdout"].set_index(["level", "model"])["mean_mm"]
    sections = ev[ev.set == "holdout"].dropna(subset=["junction_section"])
    assert dict(zip(sections.level, sections.junction_section.astype(int))) == {
        "junction1": 1, "junction2": 2}
    for level in ("junction1", "junction2"):
        before = hold[level, "quintic-ph"]
        assert before > 2.0  # the PH shape misses the arcs' junctions by millimetres
        assert hold[level, "runtime-thesis"] < 0.3 * before, level
        assert hold[level, "runtime-least-squares"] < before, level
        assert hold[level, "exact-thesis"] < 1e-9
    levels = ["mid1", "junction1", "mid2", "junction2", "mid3"]
    for model in ("runtime-thesis", "runtime-least-squares"):
        assert np.mean([hold[lv, model] for lv in levels]) < 0.5 * np.mean(
            [hold[lv, "quintic-ph"] for lv in levels]), model
    report = (out / "report.md").read_text()
    assert "junction1 (junction, end of section 1)" in report and "all junctions" in report
    assert "`junction2` (end of section 2) was passed through exactly" in report


def test_compare_curves_applies_it_and_other_junctions_are_refused(arcs, tmp_path):
    _, hold, out = arcs
    cal = out / "calibration.json"
    res = runner.invoke(app, ["compare-curves", str(hold / "take.csv"), "--curves", "quintic-ph",
                              "--calibration", str(cal), "--out", str(tmp_path / "cmp"),
                              "--quiet"])
    assert res.exit_code == 0, res.output
    lv = pd.read_csv(tmp_path / "cmp" / "summary_levels.csv").set_index(["curve", "level"])
    for level in ("junction1", "junction2"):
        assert lv.mean_mm["quintic-ph-cal", level] < 0.3 * lv.mean_mm["quintic-ph", level]
    # the same take with junction2 no longer a junction: a clear error, nothing written
    text = (hold / "config.toml").read_text()
    other = tmp_path / "one_junction"
    other.mkdir()
    for f in ("take.csv", "lengths.csv"):
        (other / f).write_bytes((hold / f).read_bytes())
    (other / "config.toml").write_text(text.replace(
        'rigid_body = "junction2"\nrole = "junction"\nsection = 2\n', 'rigid_body = "junction2"\n'))
    res = runner.invoke(app, ["reconstruct", str(other / "take.csv"), "--calibration", str(cal),
                              "--out", str(tmp_path / "rec")])
    assert res.exit_code == 3
    assert ("junctions: calibration ['junction1 (section 1)', 'junction2 (section 2)'], "
            "run ['junction1 (section 1)']") in " ".join(res.output.split())
    assert not (tmp_path / "rec").exists()


def test_least_squares_method_and_thesis_mode_on_several_junctions(arcs, tmp_path):
    train, hold, _ = arcs
    out = tmp_path / "ls"
    res = runner.invoke(app, ["calibrate", str(train / "take.csv"), "--method", "least-squares",
                              "--no-lengths", "--out", str(out), *FAST])
    assert res.exit_code == 0, res.output
    cal = json.loads((out / "calibration.json").read_text())
    assert cal["method"] == "least-squares" and "length_inputs" not in cal["config"]
    assert cal["networks"]["runtime"]["layer_sizes"][0] == 6
    assert cal["networks"]["nn1"]["layer_sizes"][0] == 5  # [P2, h_1, h_2]
    res = runner.invoke(app, ["reconstruct", str(hold / "take.csv"), "--calibration",
                              str(out / "calibration.json"), "--out", str(tmp_path / "rec"),
                              "--quiet"])
    assert res.exit_code == 0, res.output
    shapes = pd.read_parquet(tmp_path / "rec" / "shapes.parquet")
    assert (shapes.family == "quintic-ph-cal").all() and (shapes.status == "ok").all()


def test_thesis_mode_applies_nn1_nn2_with_every_tracked_junction(arcs):
    _, hold, out = arcs
    applied = load_calibration_for_apply(out / "calibration.json", "thesis")
    cfg = load_config_for(None, hold / "take.csv")
    take = load_take(hold / "take.csv", cfg)
    ph = build_curves("quintic-ph", take, cfg, CurveOptions())
    fc = build_curves("quintic-ph-cal", take, cfg, CurveOptions(), applied)
    assert (fc.status == "ok").all()
    moved = np.abs(np.asarray(fc.curve.control_points) - np.asarray(ph.curve.control_points))
    assert np.all(moved[:, [0, 1, 4, 5]] == 0) and np.all(moved[:, 2:4].max(axis=(1, 2)) > 0)
