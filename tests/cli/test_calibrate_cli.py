"""`phshape calibrate` end to end: trained on one bundled take, applied to another."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from support.takes import cut_take
from typer.testing import CliRunner

from phshape.cli import app

# End-to-end runs of the command (seconds each): part of the full suite, not the fast subset.
pytestmark = pytest.mark.slow

DATA = Path(__file__).resolve().parents[2] / "data"

runner = CliRunner()


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    out = tmp_path_factory.mktemp("cal") / "model"
    res = runner.invoke(app, ["calibrate", str(DATA / "cbha_workspace"), "--out", str(out),
                              "--hidden", "10", "--quiet"])
    assert res.exit_code == 0, res.output
    return out


def test_calibration_files(model):
    cal = json.loads((model / "calibration.json").read_text())
    assert cal["training_takes"][0]["sha256"]
    assert (model / "report.md").exists() and (model / "figures" / "learning_curves.png").exists()
    assert "pickle" not in (model / "calibration.json").read_text()
    # the CBHA (one junction, section 1, l1..l3 inputs) keeps the file it always had
    assert sorted(cal["config"]) == ["junction_level", "levels", "robot", "section1_lengths",
                                     "section_lengths_mm"]
    assert cal["networks"]["runtime"]["layer_sizes"] == [9, 10, 4]
    assert cal["networks"]["nn1"]["layer_sizes"] == [4, 10, 3]
    ev = pd.read_csv(model / "evaluation.csv")
    assert set(ev.level) == {"mid1", "junction", "mid2"}
    assert ev.loc[ev.level == "junction", "junction_section"].eq(1).all()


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


@pytest.fixture(scope="module")
def sized(tmp_path_factory):
    """Default `calibrate` (hidden size chosen by validation) on 150 workspace postures."""
    root = tmp_path_factory.mktemp("sized")
    take = cut_take(DATA / "cbha_workspace", root / "ws150", 150)
    out = root / "model"
    res = runner.invoke(app, ["calibrate", str(take), "--out", str(out), "--quiet"])
    assert res.exit_code == 0, res.output
    return out


def test_default_chooses_the_hidden_size_by_validation(sized):
    search = pd.read_csv(sized / "size_search.csv", dtype={"hidden": str})
    assert set(search.network) >= {"runtime", "runtime_least_squares"}
    cal = json.loads((sized / "calibration.json").read_text())
    for net, rows in search.groupby("network"):
        # the candidates 5, 10, 20, 40 that the training residuals can determine, in order
        n_res = cal["info"]["n_samples"][net]["train"] * cal["networks"][net]["layer_sizes"][-1]
        admissible = [h for h, w in zip(("5", "10", "20", "40"), rows.n_params) if w <= n_res]
        if admissible:
            assert list(rows.hidden[:len(admissible)]) == admissible
            assert (rows.n_params <= n_res).all()
        else:  # too few samples for any candidate (nn1/nn2 on few postures): the smallest
            assert list(rows.hidden) == ["5"]
        if net.startswith("runtime"):
            assert len(admissible) >= 2
        assert rows.chosen.sum() == 1
        chosen = rows[rows.chosen].iloc[0]
        # the stated rule: the smallest size within 2 % of the best validation MSE
        ok = rows[rows.mse_val <= rows.mse_val.min() * 1.02]
        assert chosen.hidden == ok.sort_values("n_params").hidden.iloc[0]
        # and the network stored is the chosen one
        assert cal["networks"][net]["layer_sizes"][1] == int(chosen.hidden)
    assert cal["info"]["hidden"] == "validation"
    manifest = json.loads((sized / "manifest.json").read_text())
    assert manifest["options"]["hidden"] == "validation"


def test_learning_curve_against_training_postures(sized):
    lc = pd.read_csv(sized / "learning_vs_postures.csv")
    assert set(lc.network) == {"runtime"}
    for _, rows in lc.groupby("hidden"):
        assert rows.n_train.is_monotonic_increasing and rows.n_train.nunique() == 3
    assert "10" in set(lc.hidden.astype(str))  # the thesis size is always shown
    assert (sized / "figures" / "learning_vs_postures.png").stat().st_size > 10_000
    report = (sized / "report.md").read_text()
    assert "Network size: chosen by validation error" in report
    assert "training postures" in report


def test_fixed_hidden_size_is_the_thesis_option(model):
    cal = json.loads((model / "calibration.json").read_text())
    assert all(cal["networks"][n]["layer_sizes"][1] == 10 for n in cal["networks"]
               if cal["networks"][n] is not None)
    assert cal["info"]["hidden"] == [10]
    assert not (model / "size_search.csv").exists()
