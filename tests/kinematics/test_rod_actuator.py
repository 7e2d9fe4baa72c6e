"""The rod IK/FK model tube pressures: a tendon arm (even with the CBHA's 2 x 3 layout) is refused."""

from __future__ import annotations

import numpy as np
import pytest
from typer.testing import CliRunner

from phshape.cli import app
from phshape.errors import InputError
from phshape.kinematics.rod import rod_fk, settings_for

TENDON_2X3 = """
[robot]
name = "TDCR-2x3"
sections = 2
section_lengths_mm = [120.0, 100.0]
actuator = "tendon"
tube_radius_mm = [10.0, 8.0]
tube_angles_deg = [90.0, 210.0, 330.0]

[simulator]
tension_range_N = [0.0, 5.0]
bending_stiffness_Nmm2 = [1.0e4, 6.0e3]
torsion_ratio = 0.77
linear_density_g_per_mm = [0.06, 0.04]
"""
ROBOT = {"sections": 2, "section_lengths_mm": [120.0, 100.0], "actuator": "tendon",
         "tube_radius_mm": [10.0, 8.0], "tube_angles_deg": [90.0, 210.0, 330.0]}


def test_settings_for_keeps_the_actuator_and_reads_the_tendon_keys():
    s = settings_for(ROBOT, {"tension_range_N": [0.0, 5.0]})
    assert s.actuator == "tendon" and s.tension_range_N == (0.0, 5.0)
    assert settings_for(dict(ROBOT, actuator="tube")).actuator == "tube"


def test_rod_fk_refuses_a_tendon_arm():
    total = np.full((2, 3), 220.0)
    section1 = np.full((2, 3), 120.0)
    with pytest.raises(InputError, match="tendons"):
        rod_fk(total, section1, ROBOT)


@pytest.mark.slow
def test_cli_rod_methods_refuse_a_simulated_tendon_take(tmp_path):
    cfg = tmp_path / "tendon.toml"
    cfg.write_text(TENDON_2X3)
    take = tmp_path / "take"
    runner = CliRunner()
    res = runner.invoke(app, ["simulate", "--config", str(cfg), "--out", str(take), "--frames",
                              "6", "--seed", "3", "--quiet"])
    assert res.exit_code == 0, res.output
    for cmd, other in (("fk", "arc"), ("ik", "ph")):
        out = tmp_path / cmd
        res = runner.invoke(app, [cmd, str(take), "--methods", f"{other},rod", "--out", str(out),
                                  "--quiet"])
        assert res.exit_code == 3, res.output
        assert "tendons" in res.output and f"the rod {cmd.upper()}" in res.output
        assert not out.exists()
        # the methods that fit a tendon arm still run on it
        res = runner.invoke(app, [cmd, str(take), "--methods", other, "--out", str(out),
                                  "--quiet"])
        assert res.exit_code == 0, res.output
