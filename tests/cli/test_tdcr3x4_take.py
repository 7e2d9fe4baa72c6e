"""The bundled three-section, four-tendon take (data/tdcr3x4_trajectory) through inspect and
compare-curves, with configs/tdcr3x4.toml and with the folder's own config.toml."""

from __future__ import annotations

import json

import pandas as pd
import pytest
from support.takes import DATA, cut_take
from typer.testing import CliRunner

from phshape.cli import app
from phshape.take.config import load_config

TAKE = DATA / "tdcr3x4_trajectory"
CONFIG = DATA.parent / "configs" / "tdcr3x4.toml"
LEVELS = ["mid1", "junction1", "mid2", "junction2", "mid3"]
runner = CliRunner()


def run(*args):
    res = runner.invoke(app, [*map(str, args)])
    assert res.exit_code == 0, res.output
    return res


def test_bundled_take_files_and_config():
    assert sorted(p.name for p in TAKE.iterdir()) == [
        "config.toml", "lengths.csv", "take.csv", "truth.parquet", "truth_frames.parquet"]
    robot = load_config(CONFIG).robot
    assert load_config(TAKE / "config.toml").robot == robot
    lengths = pd.read_csv(TAKE / "lengths.csv")
    assert len(lengths) == 150 and list(lengths.columns[1:]) == [
        f"L{k}_{a}" for k in (1, 2, 3) for a in (1, 2, 3, 4)]
    for k, (lo, hi) in enumerate(robot.actuator_length_bounds_mm, start=1):
        block = lengths[[f"L{k}_{a}" for a in (1, 2, 3, 4)]].to_numpy()
        assert lo <= block.min() and block.max() <= hi


def test_inspect_with_the_robot_config():
    info = json.loads(run("inspect", TAKE / "take.csv", "--config", CONFIG, "--json").stdout)
    assert info["n_frames"] == 150 and info["format"] == "motive-csv"
    assert info["reach"]["plausible"] and info["reach"]["configured_length_mm"] == 270.0
    names = {m["name"] for m in info["markers"]}
    for level in ["base", *LEVELS, "tip"]:
        assert {f"Arm:{level}_m{i}" for i in (1, 2, 3)} <= names
    assert [b["name"] for b in info["rigid_bodies"]] == ["Base", "Tip"]


@pytest.fixture(scope="module")
def compared(tmp_path_factory):
    """compare-curves on 30 frames of the take, with the robot config and the folder's own."""
    root = tmp_path_factory.mktemp("tdcr")
    cut = cut_take(TAKE, root / "cut30", 30)
    run("compare-curves", cut, "--config", CONFIG, "--out", root / "robot", "--quiet",
        "--curves", "quintic-ph,arc")
    run("compare-curves", cut, "--out", root / "own", "--quiet", "--curves", "quintic-ph,arc")
    return root / "robot", root / "own"


@pytest.mark.slow
def test_compare_curves_measures_every_level(compared):
    robot, _ = compared
    levels = pd.read_csv(robot / "summary_levels.csv")
    assert sorted(levels["level"].unique()) == sorted(LEVELS)
    summary = pd.read_csv(robot / "summary.csv").set_index("curve")
    assert summary.loc["quintic-ph", "n_postures"] == 30
    assert 0.3 < summary.loc["quintic-ph", "mean_mm"] < 15.0
    errors = pd.read_csv(robot / "errors.csv")
    assert set(errors["frame"]) == set(range(30))


@pytest.mark.slow
def test_compare_curves_same_with_the_folder_config(compared):
    robot, own = compared
    pd.testing.assert_frame_equal(pd.read_csv(robot / "errors.csv"),
                                  pd.read_csv(own / "errors.csv"))


@pytest.mark.slow
def test_compare_curves_on_the_whole_bundled_take(tmp_path):
    out = tmp_path / "all"
    run("compare-curves", TAKE, "--config", CONFIG, "--out", out, "--quiet")
    summary = pd.read_csv(out / "summary.csv").set_index("curve")
    assert list(summary.index) == ["hermite", "bezier", "cubic-ph", "quintic-ph", "arc"]
    assert summary.loc["quintic-ph", "n_postures"] == 150
    # a 270 mm arm bent up to 147 deg: PH quintics through the tracked ends stay within mm
    assert 0.3 < summary.loc["quintic-ph", "mean_mm"] < 15.0
    assert summary.loc["quintic-ph", "n_truth"] == 150       # truth.parquet beside the take
    levels = pd.read_csv(out / "summary_levels.csv")
    assert sorted(levels["level"].unique()) == sorted(LEVELS)
    quintic = levels[levels["curve"] == "quintic-ph"]        # exists in every posture
    assert quintic["n"].min() >= 0.85 * 150                   # 1 % of marker samples occluded
    assert "truth_errors.parquet" in {p.name for p in out.iterdir()}
