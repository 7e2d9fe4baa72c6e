"""live with --calibration and --load-model --mass-g gives reconstruct's numbers too."""

from __future__ import annotations

import pytest
from support.live import same_tables
from support.takes import DATA, cut_take
from typer.testing import CliRunner

from phshape.cli import app


def _run(*args):
    res = CliRunner().invoke(app, [str(a) for a in args])
    assert res.exit_code == 0, res.output
    return res


@pytest.mark.slow
def test_calibration_and_load_model_as_reconstruct(tmp_path):
    take = cut_take(DATA / "cbha_trajectory", tmp_path / "t30", 30, blank_tip_rows=(4,))
    _run("calibrate", DATA / "cbha_workspace", "--out", tmp_path / "cal", "--hidden", "6",
         "--quiet")
    cal = tmp_path / "cal" / "calibration.json"
    _run("reconstruct", take, "--calibration", cal, "--out", tmp_path / "rc", "--quiet")
    _run("live", "--replay", take, "--speed", "0", "--calibration", cal, "--record",
         tmp_path / "lc", "--quiet")
    assert same_tables(tmp_path / "rc", tmp_path / "lc") > 30

    loaded = {m: cut_take(DATA / "cbha_loaded" / f"mass_{m}g", tmp_path / f"m{m}", 30)
              for m in (0, 100, 200, 300)}
    _run("load-model", *loaded.values(), "--out", tmp_path / "lm", "--holdout-mass", 200,
         "--max-epochs", 60, "--hidden", "6", "--quiet")
    model = tmp_path / "lm" / "load_model.json"
    _run("reconstruct", loaded[0], "--load-model", model, "--mass-g", 150, "--out",
         tmp_path / "rl", "--quiet")
    _run("live", "--replay", loaded[0], "--speed", "0", "--load-model", model, "--mass-g", 150,
         "--record", tmp_path / "ll", "--quiet")
    assert same_tables(tmp_path / "rl", tmp_path / "ll") > 30
