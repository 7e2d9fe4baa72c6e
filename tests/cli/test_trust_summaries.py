"""Issue 22 item 8: summaries say what happened (every level, the model they describe)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from support.takes import DATA, cut_take
from typer.testing import CliRunner

from phshape.cli import app
from phshape.pipeline.calibrate import PH_SHAPE, RUNTIME_THESIS, calibrate_headline
from phshape.pipeline.measures import headline

runner = CliRunner()
LS = "corrected (run-time model, least squares)"


def _ev() -> dict:
    """Per-frame distances (2 frames x 3 levels) of the PH shape and two corrections."""
    rows = {PH_SHAPE: np.array([[1.0, 2.0, 0.5], [1.2, 3.0, 0.7]]),
            RUNTIME_THESIS: np.array([[0.9, 0.4, 2.0], [1.1, 0.6, 2.2]]),
            LS: np.array([[0.8, 0.7, 0.9], [1.0, 0.8, 1.1]])}
    return {"levels": ["mid1", "junction", "mid2"], "rows": rows, "n": 2,
            "junctions": [(1, "junction")]}


@pytest.mark.parametrize("method", ["thesis", "least-squares"])
def test_calibrate_headline_gives_every_level_of_the_default_model(method):
    text = calibrate_headline(2, method, Path("cal"), [("hold", _ev())])
    if method == "thesis":
        assert "run-time model, thesis rule" in text
        want = ["mid1 1.10 mm -> 1.00 mm", "junction 2.50 mm -> 0.50 mm", "mid2 0.60 mm -> 2.10 mm"]
    else:
        assert "run-time model, least squares" in text
        want = ["mid1 1.10 mm -> 0.90 mm", "junction 2.50 mm -> 0.75 mm", "mid2 0.60 mm -> 1.00 mm"]
    for w in want:
        assert w in text, text


@pytest.mark.slow
def test_calibrate_least_squares_headline_matches_its_evaluation_table(tmp_path):
    train = cut_take(DATA / "cbha_workspace", tmp_path / "ws", 120)
    hold = cut_take(DATA / "cbha_trajectory", tmp_path / "tr", 40)
    out = tmp_path / "cal"
    res = runner.invoke(app, ["calibrate", str(train), "--holdout", str(hold), "--method",
                              "least-squares", "--hidden", "3", "--max-epochs", "20", "--out",
                              str(out)])
    assert res.exit_code == 0, res.output
    ev = pd.read_csv(out / "evaluation.csv")
    ev = ev[ev.set == "holdout"].set_index(["model", "level"])["mean_mm"]
    for level in ("mid1", "junction", "mid2"):
        before, after = ev["quintic-ph", level], ev["runtime-least-squares", level]
        assert f"{level} {before:.2f} mm -> {after:.2f} mm" in res.stdout, res.stdout


def _rows(spec: dict) -> list[dict]:
    """Summary rows: curve -> (best_count, mean over the common postures)."""
    return [{"curve": c, "n_common": 24, "n_postures": 24, "best_count": w,
             "mean_common_mm": m} for c, (w, m) in spec.items()]


def test_compare_headline_names_the_lowest_mean_when_the_winner_has_not():
    rows = _rows({"hermite": (6, 8.02), "cubic-ph": (10, 8.48), "arc": (8, 9.10)})
    text = headline(rows, groups=[{"hermite"}, {"cubic-ph"}, {"arc"}])
    assert text.startswith("cubic-ph is closest in 10 of 24 postures (41.7 %), mean 8.48 mm")
    assert "the lowest mean is hermite's, 8.02 mm (closest in 6)" in text
    assert "vs 8.02 mm for hermite" not in text


def test_compare_headline_keeps_its_wording_when_the_winner_has_the_lowest_mean():
    rows = _rows({"hermite": (6, 8.52), "cubic-ph": (10, 8.48), "arc": (8, 9.10)})
    text = headline(rows, groups=[{"hermite"}, {"cubic-ph"}, {"arc"}])
    assert text == ("cubic-ph is closest in 10 of 24 postures (41.7 %), mean 8.48 mm vs 8.52 mm "
                    "for hermite (means over the 24 postures where every curve exists).")
