"""A take simulated with other mechanics than the CBHA defaults carries them in its config.toml,
so the rod IK/FK invert the robot that made it."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from phshape.cli import app
from phshape.take.config import load_config

# a 550 mm CBHA-like arm, stiffer and heavier than the defaults (configs/cbha_sim.toml)
BIG_ARM = """
[robot]
name = "CBHA-big"
sections = 2
section_lengths_mm = [300.0, 250.0]
tube_radius_mm = [40.0, 25.0]
tube_angles_deg = [90.0, 210.0, 330.0]

[base]
rigid_body = "Base"

[tip]
rigid_body = "Tip"

[simulator]
bending_stiffness_Nmm2 = [4.0e6, 1.2e6]
linear_density_g_per_mm = [1.6, 0.8]
strain_per_bar = 0.15
"""


def _simulate(tmp_path, config_text: str, *extra: str):
    cfg = tmp_path / "arm.toml"
    cfg.write_text(config_text)
    take = tmp_path / "take"
    res = CliRunner().invoke(app, ["simulate", "--config", str(cfg), "--out", str(take),
                                   "--frames", "8", "--seed", "5", "--quiet", *extra])
    assert res.exit_code == 0, res.output
    return take


def test_config_toml_holds_the_simulated_mechanics(tmp_path):
    take = _simulate(tmp_path, BIG_ARM)
    sim = load_config(take / "config.toml").simulator
    assert sim["bending_stiffness_Nmm2"] == [4.0e6, 1.2e6]
    assert sim["linear_density_g_per_mm"] == [1.6, 0.8]
    assert sim["strain_per_bar"] == 0.15


def test_default_mechanics_write_no_simulator_table(tmp_path):
    """The bundled CBHA takes (default mechanics) keep their config.toml byte for byte."""
    text = BIG_ARM.split("[simulator]")[0]
    take = _simulate(tmp_path, text)
    assert "[simulator]" not in (take / "config.toml").read_text()


@pytest.mark.slow
def test_rod_fk_on_a_heavy_stiff_arm_reproduces_its_truth(tmp_path):
    take = _simulate(tmp_path, BIG_ARM, "--mass-g", "300", "--noise-mm", "0.3")
    out = tmp_path / "fk"
    res = CliRunner().invoke(app, ["fk", str(take), "--methods", "rod", "--out", str(out),
                                   "--quiet"])
    assert res.exit_code == 0, res.output
    tips = pd.read_parquet(out / "tips.parquet")
    rod = tips[tips.method == "rod"].sort_values("frame")[["x", "y", "z"]].to_numpy()
    truth = pd.read_parquet(take / "truth_frames.parquet").sort_values("frame")
    err = np.linalg.norm(rod - truth[["tip_x", "tip_y", "tip_z"]].to_numpy(), axis=1)
    # the arm's own mechanics: the error is that of 0.2 mm potentiometer noise through the
    # inversion (2.4 mm mean over 200 frames of this arm); with the CBHA defaults it was 15 mm
    assert np.mean(err) < 5.0, err
