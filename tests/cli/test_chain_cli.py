"""`phshape chain` end to end on the shipped two-arm-rope take (typer CliRunner)."""

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from phshape.cli import app

# End-to-end runs of the command (seconds each): part of the full suite, not the fast subset.
pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[2]
TAKE = ROOT / "data" / "two_arm_rope"
RUNNER = CliRunner()


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("chain") / "run"
    res = RUNNER.invoke(app, ["chain", str(TAKE), "--config", str(TAKE / "chain.toml"),
                              "--out", str(out), "--quiet"])
    assert res.exit_code == 0, res.output
    return out


def test_outputs_written(run):
    for name in ("shapes.parquet", "backbone.parquet", "errors.parquet", "errors.csv",
                 "summary.csv", "report.md", "report.html", "manifest.json",
                 "figures/chain_3d.png", "figures/errors.png"):
        assert (run / name).is_file(), name
    assert not list(run.parent.glob(".run.tmp-*"))


def test_per_link_errors_are_finite_and_plausible(run):
    summary = pd.read_csv(run / "summary.csv").set_index("link")
    assert list(summary.index) == ["arm1", "rope", "arm2"]
    assert np.all(np.isfinite(summary["mean_mm"])) and np.all(summary["n"] > 100)
    print(summary)
    # arms: ~1 mm (simulated 0.3 mm marker noise); the rope is harder (thesis: 2.8 / 8 / 3.1 mm)
    assert summary.loc["arm1", "mean_mm"] < 3.0 and summary.loc["arm2", "mean_mm"] < 3.0
    assert 3.0 < summary.loc["rope", "mean_mm"] < 40.0
    assert summary.loc["rope", "mean_mm"] > summary.loc["arm1", "mean_mm"]
    errors = pd.read_csv(run / "errors.csv")
    assert set(errors.columns) == {"frame", "link", "level", "distance_mm"}
    per = errors.groupby("link")["distance_mm"].mean()
    assert per["rope"] == pytest.approx(summary.loc["rope", "mean_mm"])


def test_shapes_share_the_joint_points(run):
    shapes = pd.read_parquet(run / "shapes.parquet")
    assert set(shapes["link"]) == {"arm1", "rope", "arm2"}
    arm1 = shapes[shapes.link == "arm1"].set_index("frame")
    rope = shapes[shapes.link == "rope"].set_index("frame")
    ok = (arm1.status == "ok") & (rope.status == "ok")
    assert ok.sum() >= 80
    gap = np.hypot.reduce(np.stack([arm1.loc[ok, f"p5_{a}"] - rope.loc[ok, f"p0_{a}"]
                                    for a in "xyz"]), axis=0)
    assert np.max(gap) < 1e-9
    bb = pd.read_parquet(run / "backbone.parquet")
    assert list(bb.columns) == ["frame", "link", "h", "x", "y", "z"]


def test_refuses_non_empty_out_and_bad_config(run, tmp_path):
    res = RUNNER.invoke(app, ["chain", str(TAKE), "--out", str(run), "--quiet"])
    assert res.exit_code == 3 and "not empty" in res.output
    bad = tmp_path / "bad.toml"
    bad.write_text((TAKE / "chain.toml").read_text() + "\n[extra]\nx = 1\n")
    res = RUNNER.invoke(app, ["chain", str(TAKE), "--config", str(bad), "--out",
                              str(tmp_path / "o")])
    assert res.exit_code == 3 and "valid keys" in res.output
    assert not (tmp_path / "o").exists()


def test_c1_joints_do_not_fit_a_rope_clipped_at_an_angle(run, tmp_path):
    # The rope leaves the tips at 120 deg from the arms' tangents: sharing the arms' tangents (C1)
    # instead of the rope's own (C0) must make the rope's error much larger; the arms are unchanged.
    cfg = tmp_path / "c1.toml"
    cfg.write_text((TAKE / "chain.toml").read_text().replace('continuity = "C0"',
                                                            'continuity = "C1"'))
    out = tmp_path / "c1"
    res = RUNNER.invoke(app, ["chain", str(TAKE / "take.csv"), "--config", str(cfg), "--out",
                              str(out), "--quiet"])
    assert res.exit_code == 0, res.output
    c0 = pd.read_csv(run / "summary.csv").set_index("link")
    c1 = pd.read_csv(out / "summary.csv").set_index("link")
    assert c1.loc["rope", "mean_mm"] > 3 * c0.loc["rope", "mean_mm"]
    assert c1.loc["arm1", "mean_mm"] == pytest.approx(c0.loc["arm1", "mean_mm"])
