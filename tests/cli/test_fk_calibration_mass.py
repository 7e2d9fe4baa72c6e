"""fk warns when a length calibration is applied to a take with another tip payload."""

from __future__ import annotations

import json

import pytest
from support.takes import DATA
from typer.testing import CliRunner

from phshape.cli import app
from phshape.pipeline.fk_calibration import load_length_calibration

runner = CliRunner()
LOADED = DATA / "cbha_loaded"


@pytest.fixture(scope="module")
def cal_0g(tmp_path_factory):
    """calibrate-fk on the bundled workspace take (668 postures, `[take] mass_g = 0.0`)."""
    out = tmp_path_factory.mktemp("fkcal0") / "cal"
    res = runner.invoke(app, ["calibrate-fk", str(DATA / "cbha_workspace"), "--out", str(out),
                              "--quiet"])
    assert res.exit_code == 0, res.output
    return out / "length_bias.json"


def _warnings(cal, take, out) -> list[str]:
    res = runner.invoke(app, ["fk", str(take), "--methods", "ph6-cal", "--length-calibration",
                              str(cal), "--out", str(out), "--quiet"])
    assert res.exit_code == 0, res.output
    return json.loads((out / "manifest.json").read_text())["warnings"]


def test_the_calibration_records_its_takes_payloads(cal_0g):
    cal = load_length_calibration(cal_0g)
    assert cal.masses_g == [0.0]
    assert cal.mass_warning(0.0) is None and cal.mass_warning(None) is None
    assert "300 g" in cal.mass_warning(300.0)


@pytest.mark.slow
def test_a_0g_calibration_on_a_300g_take_warns(cal_0g, tmp_path):
    warned = _warnings(cal_0g, LOADED / "mass_300g", tmp_path / "fk300")
    assert any("0 g tip payload" in w and "300 g" in w for w in warned), warned
    report = (tmp_path / "fk300" / "report.md").read_text()
    assert "this take carries 300 g" in report
    # the same payload: no such warning
    same = _warnings(cal_0g, LOADED / "mass_0g", tmp_path / "fk0")
    assert not any("payload" in w for w in same), same
