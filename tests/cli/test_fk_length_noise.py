"""The potentiometer noise of the -traj FK methods is stated, not the CBHA's 0.2 mm hard-coded."""

from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest
from support.takes import DATA, cut_take
from typer.testing import CliRunner

from phshape.cli import app
from phshape.errors import InputError
from phshape.pipeline.kinematics import length_noise

runner = CliRunner()


def test_the_noise_comes_from_the_option_then_the_simulator_table_then_the_default():
    cfg = SimpleNamespace(simulator={"potentiometer_noise_mm": 0.5})
    assert length_noise(cfg).mm == 0.5 and "[simulator]" in length_noise(cfg).source
    assert length_noise(cfg, 0.1).mm == 0.1
    assert length_noise(SimpleNamespace(simulator=None)).mm == 0.2
    with pytest.raises(InputError, match="--length-noise-mm"):
        length_noise(cfg, 0.0)


def _fk(take, out, *extra):
    res = runner.invoke(app, ["fk", str(take), "--methods", "ph-traj", "--out", str(out),
                              "--quiet", *extra])
    assert res.exit_code == 0, res.output
    tips = pd.read_parquet(out / "tips.parquet")
    return tips[tips.method == "ph-traj"][["x", "y", "z"]].to_numpy()


def test_fk_length_noise_option_is_used_and_reported(tmp_path):
    take = cut_take(DATA / "cbha_trajectory", tmp_path / "take", 30)
    default = _fk(take, tmp_path / "a")
    stated = _fk(take, tmp_path / "b", "--length-noise-mm", "0.6")
    report = (tmp_path / "b" / "report.md").read_text()
    assert "potentiometer noise (0.6 mm, stated: --length-noise-mm)" in report
    params = json.loads((tmp_path / "b" / "manifest.json").read_text())
    assert "0.6" in json.dumps(params)
    assert "0.2 mm, stated: the CBHA's" in (tmp_path / "a" / "report.md").read_text()
    # the weight of the lengths against the prior changed, so did the trajectory
    assert np.nanmax(np.abs(default - stated)) > 1e-3
