"""fk steers to the method right for the data (issue 25 §3): uncalibrated PH-FKM that loses to
the arc FKM on a take says so, with the numbers, in the headline."""

from __future__ import annotations

import math

from support.takes import DATA, cut_take
from typer.testing import CliRunner

from phshape.cli import app
from phshape.pipeline.fk import method_advice


def row(method, mean):
    return {"method": method, "mean_err_mm": mean}


def test_advice_when_uncalibrated_ph_loses_to_arc():
    text = method_advice([row("ph", 6.28), row("ph6", 9.6), row("arc", 1.93)])
    assert "use `arc` here (1.93 mm vs 6.28 mm for `ph`)" in text
    assert "calibrate-fk" in text


def test_no_advice_when_ph_wins_or_arc_is_absent_or_only_calibrated_methods_ran():
    assert method_advice([row("ph", 1.0), row("arc", 1.9)]) == ""
    assert method_advice([row("ph", 6.0), row("rod", 1.0)]) == ""
    assert method_advice([row("ph6-cal", 3.0), row("arc", 1.9)]) == ""
    assert method_advice([row("ph", math.nan), row("arc", 1.9)]) == ""


def test_fk_headline_on_the_bundled_trajectory_steers_to_arc(tmp_path):
    take = cut_take(DATA / "cbha_trajectory", tmp_path / "t", 12)
    res = CliRunner().invoke(app, ["fk", str(take), "--methods", "ph,arc", "--out",
                                   str(tmp_path / "o"), "--quiet"])
    assert res.exit_code == 0, res.output
    report = (tmp_path / "o" / "report.md").read_text(encoding="utf-8")
    assert "Without a calibration take use `arc` here" in report
