"""`phshape curve` end to end (typer CliRunner): JSON output, exit codes, batch files."""

import json

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from phshape.cli import app

RUNNER = CliRunner()
POSE = ["--base", "0,0,0", "--base-tangent", "1,0,1", "--tip", "1,1,1", "--tip-tangent", "0,1,1"]


def _run(*args):
    return RUNNER.invoke(app, ["curve", *args])


def test_issue_example_json():
    # PH_MATH §8 states its cases with the tangents as given: ask for raw explicitly
    res = _run("--family", "quintic-ph", "--selection", "min-energy", *POSE, "--json",
               "--tangent-scale", "raw")
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    for key in ("family", "selection", "status", "control_points", "length", "bending_energy",
                "total_energy", "phi0", "phi2"):
        assert key in out
    assert out["status"] == "ok"
    assert len(out["control_points"]) == 6
    # PH_MATH §8 case 1, MIN-ERMF row
    assert out["bending_energy"] == pytest.approx(1.26222841, abs=1e-7)
    assert out["control_points"][2] == pytest.approx([0.53604542, 0.12402952, 0.39744746],
                                                     abs=1e-6)


def test_default_tangent_scale_is_chord_as_every_command():
    default = json.loads(_run(*POSE, "--json").stdout)
    chord = json.loads(_run(*POSE, "--json", "--tangent-scale", "chord").stdout)
    raw = json.loads(_run(*POSE, "--json", "--tangent-scale", "raw").stdout)
    assert default["control_points"] == chord["control_points"]
    assert default["control_points"] != raw["control_points"]


@pytest.mark.parametrize("family", ["hermite", "bezier", "cubic-ph", "arc"])
def test_other_families_human_summary(family):
    res = _run("--family", family, *POSE)
    assert res.exit_code == 0, res.output
    assert family in res.stdout and "length" in res.stdout


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--base", "0,0,0", "--base-tangent", "0,0,0", "--tip", "1,1,1", "--tip-tangent",
          "0,1,1"], "--base-tangent"),
        (["--base", "0,nan,0", "--base-tangent", "1,0,1", "--tip", "1,1,1", "--tip-tangent",
          "0,1,1"], "--base"),
        (["--base", "1,1,1", "--base-tangent", "0,0,1", "--tip", "1,1,1", "--tip-tangent",
          "0,0,3"], "--tip"),
        (["--tip", "1,1", "--tip-tangent", "0,1,1"], "--tip"),
        ([*POSE, "--tangent-scale", "length"], "--length"),
    ],
)
def test_bad_input_exit_3_one_line(args, needle):
    res = _run(*args)
    assert res.exit_code == 3, res.output
    err = res.stderr.strip()
    assert len(err.splitlines()) == 1 and needle in err
    assert "Traceback" not in res.output


def test_batch_csv_to_parquet(tmp_path):
    cols = [f"{v}_{c}" for v in ("base", "base_tangent", "tip", "tip_tangent") for c in "xyz"]
    rows = [
        [0, 0, 0, 0, 0, 1, 20, 0, 150, 0.3, 0, 1],
        [0, 0, 0, 0, 0, 0, 20, 0, 150, 0.3, 0, 1],  # zero base tangent: reported, not fatal
        [0, 0, 0, 0, 0, 1, 0, 30, 160, 0, 0.4, 1],
    ]
    poses = tmp_path / "poses.csv"
    pd.DataFrame(rows, columns=cols).to_csv(poses, index=False)
    out = tmp_path / "res.parquet"
    res = _run("--batch", str(poses), "--out", str(out), "--tangent-scale", "chord", "--json")
    assert res.exit_code == 4, res.output  # a pose without a curve: partial (written all the same)
    summary = json.loads(res.stdout)
    assert summary == {"poses": 3, "ok": 2, "failed": 1, "out": str(out)}
    table = pd.read_parquet(out)
    assert list(table["status"]) == ["ok", "invalid-input", "ok"]
    assert "base_tangent" in table["reason"][1]
    cp = np.array(json.loads(table["control_points"][0]))
    assert cp.shape == (6, 3)
    np.testing.assert_allclose(cp[-1], [20, 0, 150])
    assert np.isfinite(table["phi0"][0]) and np.isnan(table["length"][1])


def test_batch_missing_columns_exit_3(tmp_path):
    poses = tmp_path / "poses.csv"
    pd.DataFrame({"base_x": [0.0]}).to_csv(poses, index=False)
    res = _run("--batch", str(poses), "--out", str(tmp_path / "o.parquet"))
    assert res.exit_code == 3
    assert "missing columns" in res.stderr
