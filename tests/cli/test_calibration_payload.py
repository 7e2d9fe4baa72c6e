"""A junction calibration applied to a take with another tip payload is warned about."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from support.takes import cut_take
from typer.testing import CliRunner

from phshape.cli import app
from phshape.pipeline.calibrate import payload_warning

DATA = Path(__file__).resolve().parents[2] / "data"
runner = CliRunner()


def test_payload_warning_only_outside_the_training_payloads():
    takes = [{"name": "a", "sha256": "0" * 64, "mass_g": 0.0},
             {"name": "b", "sha256": "1" * 64, "mass_g": 100.0}]
    assert payload_warning(takes, 50.0) is None and payload_warning(takes, None) is None
    assert "0-100 g" in payload_warning(takes, 300.0) and "300 g" in payload_warning(takes, 300.0)
    assert payload_warning([{"name": "a", "sha256": "0" * 64}], 300.0) is None  # older file


@pytest.mark.slow
def test_a_0g_calibration_on_a_300g_take_warns(tmp_path):
    train = cut_take(DATA / "cbha_workspace", tmp_path / "ws", 120)          # [take] mass_g = 0.0
    model = tmp_path / "model"
    res = runner.invoke(app, ["calibrate", str(train), "--out", str(model), "--hidden", "5",
                              "--max-epochs", "20", "--quiet"])
    assert res.exit_code == 0, res.output
    doc = json.loads((model / "calibration.json").read_text())
    assert [t["mass_g"] for t in doc["training_takes"]] == [0.0]
    loaded = cut_take(DATA / "cbha_loaded" / "mass_300g", tmp_path / "m300", 20)
    for take, warned in ((loaded, True), (cut_take(DATA / "cbha_loaded" / "mass_0g",
                                                tmp_path / "m0", 20), False)):
        out = tmp_path / f"cc_{take.name}"
        res = runner.invoke(app, ["compare-curves", str(take), "--curves", "quintic-ph",
                                  "--calibration", str(model / "calibration.json"), "--out",
                                  str(out), "--quiet"])
        assert res.exit_code == 0, res.output
        w = json.loads((out / "manifest.json").read_text())["warnings"]
        assert any("0 g tip payload" in x and "300 g" in x for x in w) == warned, w
