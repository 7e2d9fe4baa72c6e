"""load-model warns when its fit cannot say how the pose varies with the mass."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from support.takes import cut_take
from typer.testing import CliRunner

from phshape.cli import app
from phshape.pipeline.load_model import fit_warnings

DATA = Path(__file__).resolve().parents[2] / "data" / "cbha_loaded"


def _row(mass, model, baseline):
    return {"set": "holdout", "mass_g": mass, "tip_mean_mm": model,
            "baseline_tip_mean_mm": baseline}


def test_fit_warnings_name_two_masses_and_a_holdout_worse_than_the_free_load_pose():
    assert fit_warnings([0.0, 100.0, 300.0], [_row(200.0, 0.5, 10.0)]) == []
    two = fit_warnings([0.0, 300.0], [_row(150.0, 28.2, 14.8)])
    assert len(two) == 2
    assert "2 masses only (0, 300 g)" in two[0]
    assert "held-out 150 g" in two[1] and "28.20 mm" in two[1] and "14.80 mm" in two[1]
    assert fit_warnings([0.0, 100.0, 300.0], [_row(200.0, float("nan"), 10.0)])  # NaN: warned


@pytest.mark.slow
def test_load_model_on_0_and_300g_warns(tmp_path):
    takes = [cut_take(DATA / f"mass_{m}g", tmp_path / f"mass_{m}g", 30) for m in (0, 150, 300)]
    out = tmp_path / "model"
    res = CliRunner().invoke(app,
                             ["load-model", *map(str, takes), "--out", str(out),
                              "--holdout-mass", "150", "--hidden", "5,5", "--max-epochs", "30",
                              "--quiet"])
    assert res.exit_code == 0, res.output
    warned = json.loads((out / "manifest.json").read_text())["warnings"]
    assert any("2 masses only" in w for w in warned), warned
    assert "2 masses only" in (out / "report.md").read_text()
