"""`phshape fk --methods ph-traj` on a take it was not developed on: the same simulated path
driven in 1 s instead of 2.5 s (accelerations about 6x larger than the bundled trajectory's).
A fixed prior scale (2000 mm/s^2) smoothed this take flat (16.4 mm against 6.0 mm for `ph`);
the evidence rule (kinematics/trajectory_prior) chooses the scale from the lengths alone."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from phshape.cli import app
from phshape.kinematics.ph_forward import DEFAULT_ACCEL_MM_S2
from phshape.kinematics.trajectory_prior import ACCEL_GRID

pytestmark = pytest.mark.slow  # a simulation and two PH-FKM runs (about 10 s)

runner = CliRunner()


@pytest.fixture(scope="module")
def fast_take(tmp_path_factory):
    root = tmp_path_factory.mktemp("fast")
    res = runner.invoke(app, ["simulate", "--config", "configs/cbha.toml", "--out",
                              str(root / "sim"), "--frames", "120", "--seed", "7", "--quiet"])
    assert res.exit_code == 0, res.output
    return root / "sim" / "take.csv"


def test_the_prior_scale_follows_the_take_and_the_trajectory_beats_the_per_frame_solve(
        fast_take, tmp_path):
    out = tmp_path / "fk"
    res = runner.invoke(app, ["fk", str(fast_take), "--methods", "ph,ph-traj,arc", "--out",
                              str(out), "--quiet"])
    assert res.exit_code == 0, res.output
    mean = pd.read_csv(out / "summary.csv").set_index("method").mean_err_mm
    assert mean["ph-traj"] < 0.7 * mean["ph"], dict(mean)
    assert mean["ph-traj"] < 4.0, dict(mean)
    tips = pd.read_parquet(out / "tips.parquet")
    err = tips[tips.method == "ph-traj"].err_mm.to_numpy()
    assert np.nanmax(err) < 10.0  # no frame dragged off by the prior
    chosen = json.loads((out / "manifest.json").read_text())["options"][
        "trajectory_accel_mm_s2"]["ph-traj"]
    assert chosen in ACCEL_GRID and chosen >= 4 * DEFAULT_ACCEL_MM_S2
    assert f"ph-traj: {chosen:.0f} mm/s^2" in (out / "report.md").read_text()
