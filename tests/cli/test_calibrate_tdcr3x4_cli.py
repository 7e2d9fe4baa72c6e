"""`phshape calibrate` on the bundled three-section, four-tendon take (data/tdcr3x4_trajectory,
simulated by rod statics; two tracked junctions), thesis and least-squares methods."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from support.takes import DATA, ROOT
from typer.testing import CliRunner

from phshape.cli import app

# End-to-end runs of the command (seconds each): part of the full suite, not the fast subset.
pytestmark = pytest.mark.slow

runner = CliRunner()
TAKE = DATA / "tdcr3x4_trajectory"
CONFIG = ROOT / "configs" / "tdcr3x4.toml"
FAST = ["--hidden", "5", "--max-epochs", "40", "--quiet"]
LEVELS = ["mid1", "junction1", "mid2", "junction2", "mid3"]


def _calibrate(*args) -> None:
    res = runner.invoke(app, ["calibrate", *map(str, args), *FAST])
    assert res.exit_code == 0, res.output


def _means(out: Path, set_name: str) -> pd.Series:
    ev = pd.read_csv(out / "evaluation.csv")
    return ev[ev.set == set_name].set_index(["level", "model"])["mean_mm"]


def test_calibrate_the_bundled_take_with_the_robot_config(tmp_path):
    out = tmp_path / "thesis"
    _calibrate(TAKE, "--config", CONFIG, "--out", out)
    cal = json.loads((out / "calibration.json").read_text())
    assert cal["config"]["junction_levels"] == [[1, "junction1"], [2, "junction2"]]
    assert not cal["config"]["section1_lengths"]  # configs/tdcr3x4.toml has no [lengths] table
    info = cal["info"]["junctions"]
    # section 1 ends near h = 0.37 (P2), section 2 near h = 0.70 (P3) on every frame tracked
    assert info["junction1"]["moved_p2"] == info["junction1"]["status_counts"]["0"] > 130
    assert info["junction2"]["moved_p3"] == info["junction2"]["status_counts"]["0"] > 130
    m = _means(out, "training")
    for level in ("junction1", "junction2"):
        assert m[level, "quintic-ph"] > 3.0
        assert m[level, "runtime-thesis"] < 0.3 * m[level, "quintic-ph"], level
        assert m[level, "exact-thesis"] < 1e-9

    ls = tmp_path / "ls"
    _calibrate(TAKE, "--config", CONFIG, "--method", "least-squares", "--out", ls)
    assert json.loads((ls / "calibration.json").read_text())["method"] == "least-squares"
    m = _means(ls, "training")
    assert (np.mean([m[lv, "runtime-least-squares"] for lv in LEVELS])
            < 0.5 * np.mean([m[lv, "quintic-ph"] for lv in LEVELS]))


def _split(dst: Path) -> tuple[Path, Path]:
    """Even data rows for training, odd rows held out (frames interleaved in the trajectory)."""
    lines = (TAKE / "take.csv").read_bytes().decode("utf-8").splitlines(keepends=True)
    end = next(i for i, ln in enumerate(lines) if ln.startswith("Frame,")) + 1
    out = []
    for name, rows in (("even", lines[end::2]), ("odd", lines[end + 1::2])):
        d = dst / name
        d.mkdir(parents=True)
        (d / "take.csv").write_bytes("".join(lines[:end] + rows).encode("utf-8"))
        for f in ("config.toml", "lengths.csv"):
            shutil.copy(TAKE / f, d / f)
        out.append(d)
    return out[0], out[1]


def test_held_out_frames_with_the_tendon_lengths(tmp_path):
    train, hold = _split(tmp_path)
    out = tmp_path / "model"
    _calibrate(train, "--holdout", hold, "--out", out)  # the take's own config: [lengths]
    cal = json.loads((out / "calibration.json").read_text())
    assert cal["config"]["length_inputs"] == [f"L{k}_{a}" for k in (1, 2) for a in (1, 2, 3, 4)]
    m = _means(out, "holdout")
    for level in ("junction1", "junction2"):
        assert m[level, "runtime-thesis"] < 0.3 * m[level, "quintic-ph"], level
        assert m[level, "runtime-least-squares"] < 0.3 * m[level, "quintic-ph"], level
    for model in ("runtime-thesis", "runtime-least-squares"):
        assert (np.mean([m[lv, model] for lv in LEVELS])
                < 0.5 * np.mean([m[lv, "quintic-ph"] for lv in LEVELS])), model
