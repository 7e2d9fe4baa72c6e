"""`phshape calibrate` end to end on a four-section, four-tendon take (three tracked junctions,
one more than the quintic's two free points can pass through), made from constant-curvature arcs
(tests/support/arm_take.py: not phshape's simulator, not a quintic)."""

from __future__ import annotations

import json

import pandas as pd
import pytest
from support.arm_take import write_arm_take
from typer.testing import CliRunner

from phshape.cli import app

pytestmark = pytest.mark.slow  # one calibration run (about 10 s)

runner = CliRunner()
FAST = ["--hidden", "5", "--max-epochs", "40", "--quiet"]
JUNCTIONS = ("junction1", "junction2", "junction3")


@pytest.fixture(scope="module")
def four(tmp_path_factory):
    root = tmp_path_factory.mktemp("four")
    train = write_arm_take(root / "train", 150, seed=1, sections=4)
    hold = write_arm_take(root / "hold", 80, seed=2, sections=4)
    out = root / "model"
    res = runner.invoke(app, ["calibrate", str(train / "take.csv"), "--holdout",
                              str(hold / "take.csv"), "--out", str(out), *FAST])
    assert res.exit_code == 0, res.output
    return out


def test_every_junction_and_the_interior_sections_lengths_are_recorded(four):
    cal = json.loads((four / "calibration.json").read_text())
    assert cal["config"]["junction_levels"] == [[k, f"junction{k}"] for k in (1, 2, 3)]
    # the tendon lengths of every section but the last (docs/calibration.md)
    assert cal["config"]["length_inputs"] == [f"L{k}_{a}" for k in (1, 2, 3)
                                              for a in (1, 2, 3, 4)]
    # tip position and tangent and 12 lengths in; (h, miss vector) of three junctions out
    assert cal["networks"]["runtime"]["layer_sizes"] == [18, 5, 12]


def test_the_third_junction_is_fitted_by_least_squares_only(four):
    cal = json.loads((four / "calibration.json").read_text())
    info = cal["info"]["junctions"]
    # junction1 lies before h = 0.5 (P2), junction2 and junction3 after it: both claim P3 and
    # junction2, nearer the middle, has the larger weight
    assert info["junction1"]["moved_p2"] == 150 and info["junction2"]["moved_p3"] == 150
    assert info["junction3"]["moved_p2"] == 0 and info["junction3"]["moved_p3"] == 0
    ev = pd.read_csv(four / "evaluation.csv")
    hold = ev[ev.set == "holdout"].set_index(["level", "model"])["mean_mm"]
    assert hold["junction1", "exact-thesis"] < 1e-9 and hold["junction2", "exact-thesis"] < 1e-9
    assert hold["junction3", "exact-thesis"] > 0.1  # not passed through: the rule has no point left
    for level in JUNCTIONS:
        before = hold[level, "quintic-ph"]
        assert before > 2.0, level  # the PH shape misses the arcs' junctions by millimetres
        assert hold[level, "runtime-least-squares"] < 0.5 * before, level
        assert hold[level, "runtime-thesis"] < before, level
    report = (four / "report.md").read_text()
    assert "`junction3` (end of section 3) was passed through exactly in 0 of 150 frames" in report
    assert "its point taken by a junction with a larger weight" in report
