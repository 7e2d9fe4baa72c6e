"""The bundled simulated takes regenerate from the commands in data/README.md, run by bash."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from support.content import assert_same_folder, assert_same_parquet, assert_same_text

ROOT = Path(__file__).resolve().parents[2]
README = (ROOT / "data" / "README.md").read_text(encoding="utf-8")


def row(folder: str) -> str:
    line = next(x for x in README.splitlines() if x.startswith(f"| `{folder}"))
    return re.findall(r"`([^`]*phshape simulate[^`]*)`", line)[0]


def run(script: str) -> None:
    script = script.replace("phshape simulate", f"{sys.executable} -m phshape simulate")
    res = subprocess.run(["bash", "-c", script], cwd=ROOT, capture_output=True, text=True)
    assert res.returncode == 0, res.stderr


@pytest.mark.slow
def test_cbha_trajectory_regenerates(tmp_path):
    cmd = row("cbha_trajectory/")
    run(cmd.replace("--out data/cbha_trajectory", f"--out {tmp_path / 't'}") + " --quiet")
    # truth_frames.parquet: an earlier build, equal to ~1e-11 mm only (data/README.md), which
    # the value comparison's 1e-9 tolerance admits
    ref = ROOT / "data" / "cbha_trajectory"
    for name in ("take.csv", "lengths.csv", "config.toml"):
        assert_same_text(tmp_path / "t" / name, ref / name)
    for name in ("truth.parquet", "truth_frames.parquet"):
        assert_same_parquet(tmp_path / "t" / name, ref / name)


@pytest.mark.slow
def test_cbha_loaded_regenerates_with_independent_noise(tmp_path):
    loop = row("cbha_loaded/")
    masses, body = re.fullmatch(r"for m in ([\d ]+); do (.*); done", loop).groups()
    assert masses.split() == ["0", "50", "100", "150", "200", "250", "300", "350"]
    body = body.replace("--out data/cbha_loaded/mass_${m}g", f"--out {tmp_path}/mass_${{m}}g")
    run(f"m=200; {body} --quiet")
    ref = ROOT / "data" / "cbha_loaded" / "mass_200g"
    assert_same_folder(tmp_path / "mass_200g", ref)


def potentiometer_noise(folder: Path) -> np.ndarray:
    cols = ["L1", "L2", "L3", "l1", "l2", "l3"]
    measured = pd.read_csv(folder / "lengths.csv")[cols].to_numpy()
    true = pd.read_parquet(folder / "truth_frames.parquet")[cols].to_numpy()
    return (measured - true).ravel()


def test_cbha_loaded_folders_have_independent_noise():
    """Same pressure inputs in every folder, but not the same noise realisation (issue 16)."""
    root = ROOT / "data" / "cbha_loaded"
    folders = sorted(root.glob("mass_*g"))
    assert len(folders) == 8
    inputs = [pd.read_parquet(f / "truth_frames.parquet")[[f"p{i}" for i in range(1, 7)]]
              for f in folders]
    assert all(x.equals(inputs[0]) for x in inputs)
    noise = np.array([potentiometer_noise(f) for f in folders])
    assert np.allclose(noise.std(axis=1), 0.2, rtol=0.15)          # the documented 0.2 mm
    corr = np.corrcoef(noise)[np.triu_indices(len(folders), 1)]
    assert np.abs(corr).max() < 0.2                                 # 600 samples each


@pytest.mark.slow
def test_tdcr3x4_trajectory_regenerates(tmp_path):
    section = README.split("## `tdcr3x4_trajectory/`", 1)[1]
    cmd = re.search(r"```\n(phshape simulate [^\n]*)\n```", section).group(1)
    assert "--sections 3 --actuators 4" in cmd
    run(cmd.replace("--out data/tdcr3x4_trajectory", f"--out {tmp_path / 't'}") + " --quiet")
    ref = ROOT / "data" / "tdcr3x4_trajectory"
    assert_same_folder(tmp_path / "t", ref)
