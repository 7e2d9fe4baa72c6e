"""`phshape ik` / `phshape fk` on N-section robots (L{k}_{a} tables), end to end.

The take is synthetic (tests/support/pcc_take.py): the constant-curvature arm with known arcs,
so the arc FKM must return the tracked tip to the CSV's rounding, and PCC-NR must reach it.
"""

from __future__ import annotations

import shutil

import numpy as np
import pandas as pd
import pytest
from support.pcc_take import random_arcs, write_arm_take
from support.takes import DATA, ROOT, cut_take
from typer.testing import CliRunner

from phshape.cli import app
from phshape.kinematics import ArmGeometry, arc_fk_sections, pcc_fk_sections

runner = CliRunner()
ANG = tuple(tuple(np.deg2rad(np.array([0.0, 90.0, 180.0, 270.0]) + 30.0 * k)) for k in range(3))
BOUNDS = ((95.0, 105.0), (180.0, 200.0), (255.0, 285.0))


def _arm(bounds=BOUNDS):
    return ArmGeometry((100.0, 90.0, 80.0), ((9.0, 9.0), (8.0, 8.0), (7.0, 7.0)), ANG,
                       length_bounds=bounds, actuator="tendon")


@pytest.fixture(scope="module")
def arm_take(tmp_path_factory):
    arm = _arm()
    arcs = random_arcs(arm, 24, seed=3, bend=0.3, stretch=1.5)
    path = write_arm_take(tmp_path_factory.mktemp("arm") / "tdcr", arm, arcs)
    return path, arm, arcs


def _run(*args):
    return runner.invoke(app, [*map(str, args), "--quiet"])


@pytest.mark.slow
def test_ik_writes_every_actuator_length_and_respects_the_bounds(arm_take, tmp_path):
    path, arm, _ = arm_take
    out = tmp_path / "ik"
    res = _run("ik", path, "--config", path.parent / "config.toml", "--out", out)
    assert res.exit_code == 0, res.output
    table = pd.read_parquet(out / "lengths.parquet")
    cols = [f"L{k}_{a}" for k in (1, 2, 3) for a in (1, 2, 3, 4)]
    assert list(table.columns[:2 + len(cols)]) == ["frame", "method", *cols]
    for extra in ("status", "time_us", "junction1_source", "junction2_source", "iterations",
                  "converged", "at_bound"):
        assert extra in table.columns, extra
    assert set(table.method) == {"ph", "pcc-nr", "measured"}
    ph = table[table.method == "ph"]
    assert (ph.junction1_source == "tracked").all() and (ph.junction2_source == "tracked").all()
    pcc = table[table.method == "pcc-nr"]
    assert (pcc.status == "ok").all()
    lo = np.repeat([b[0] for b in BOUNDS], 4)
    hi = np.repeat([b[1] for b in BOUNDS], 4)
    vals = pcc[cols].to_numpy()
    assert np.all(vals >= lo) and np.all(vals <= hi)
    summary = pd.read_csv(out / "summary.csv")
    meas = table[table.method == "measured"].set_index("frame")
    for method in ("ph", "pcc-nr"):
        est = table[table.method == method].set_index("frame")
        for col in ("L1_1", "L3_4"):
            row = summary[(summary.method == method) & (summary.tube == col)].iloc[0]
            assert row.mean_err_mm == pytest.approx((est[col] - meas[col]).abs().mean(), rel=1e-9)
    # the PH backbone is not the arcs: errors of a few mm at most, not zero
    ph_rows = summary[summary.method == "ph"]
    assert (ph_rows.max_err_mm < 6.0).all() and (ph_rows.mean_err_mm > 0.01).any()
    for k in (1, 2, 3):
        assert (out / "figures" / f"lengths_section{k}.png").exists()
    assert "L{k}_{a}" in (out / "report.md").read_text()


@pytest.mark.slow
def test_pcc_nr_reaches_the_tracked_tip(arm_take, tmp_path):
    path, arm, arcs = arm_take
    out = tmp_path / "ikp"
    res = _run("ik", path, "--config", path.parent / "config.toml", "--out", out,
               "--methods", "pcc-nr")
    assert res.exit_code == 0, res.output
    table = pd.read_parquet(out / "lengths.parquet")
    est = table[table.method == "pcc-nr"].sort_values("frame")[list(arm.columns)].to_numpy()
    tip = pcc_fk_sections(arcs, arm)[0]
    np.testing.assert_allclose(arc_fk_sections(est, arm).tip, tip, atol=1e-5)


@pytest.mark.slow
def test_fk_arc_returns_the_tracked_tip_and_reads_renamed_columns(arm_take, tmp_path):
    path, arm, arcs = arm_take
    out = tmp_path / "fk"
    res = _run("fk", path, "--config", path.parent / "config.toml", "--out", out)
    assert res.exit_code == 0, res.output  # default for an N-section robot: arc
    summary = pd.read_csv(out / "summary.csv")
    assert summary.method.tolist() == ["arc"]
    assert summary.max_err_mm.iloc[0] < 1e-5  # noise-free lengths: CSV rounding only
    tips = pd.read_parquet(out / "tips.parquet")
    for col in ("residual_mm", "res_section1", "res_section2", "res_section3"):
        assert col in tips.columns
    assert tips[tips.method == "arc"].residual_mm.max() < 1e-6
    # the same take with the file's own column names listed in [lengths] columns, and noise
    names = [f"tendon{i}" for i in range(12)]
    folder = tmp_path / "renamed"
    p2 = write_arm_take(folder, arm, arcs, noise_mm=0.2, seed=1, lengths_names=names,
                        file_columns=names)
    out2 = tmp_path / "fk2"
    res = _run("fk", p2, "--config", folder / "config.toml", "--out", out2, "--methods", "arc")
    assert res.exit_code == 0, res.output
    tips2 = pd.read_parquet(out2 / "tips.parquet")
    arc = tips2[tips2.method == "arc"]
    assert (arc.residual_mm > 0).all()  # 4 tendons per section: noise leaves a residual
    assert 0.01 < arc.err_mm.mean() < 10.0


@pytest.mark.parametrize("kind, method, what", [("fk", "ph", "the ph FK"),
                                                 ("fk", "rod", "the rod FK"),
                                                 ("ik", "hybrid", "the hybrid IK")])
def test_cbha_only_methods_refuse_an_n_section_robot(arm_take, tmp_path, kind, method, what):
    path, _, _ = arm_take
    res = _run(kind, path, "--config", path.parent / "config.toml", "--out", tmp_path / "o",
               "--methods", method)
    assert res.exit_code == 3
    assert f"{what} models the CBHA layout only" in res.output
    assert "3 sections x 4 actuators" in res.output
    assert not (tmp_path / "o").exists()


@pytest.mark.slow
def test_ik_flags_poses_that_need_lengths_outside_the_bounds(tmp_path):
    arm = _arm(((98.0, 102.0), (186.0, 194.0), (264.0, 276.0)))
    arcs = random_arcs(arm, 12, seed=5, bend=0.9, stretch=1.0)
    path = write_arm_take(tmp_path / "bent", arm, arcs)
    out = tmp_path / "ik"
    res = _run("ik", path, "--config", path.parent / "config.toml", "--out", out,
               "--methods", "pcc-nr")
    assert res.exit_code == 0, res.output
    pcc = pd.read_parquet(out / "lengths.parquet").query("method == 'pcc-nr'")
    assert (pcc.status == "bounded").sum() >= 1
    assert set(pcc.status) <= {"ok", "bounded"}
    assert pcc[pcc.status == "bounded"].at_bound.all()
    lo = np.repeat([98.0, 186.0, 264.0], 4)
    hi = np.repeat([102.0, 194.0, 276.0], 4)
    vals = pcc[list(arm.columns)].to_numpy()
    assert np.all(vals >= lo) and np.all(vals <= hi)
    assert "closest feasible pose" in (out / "report.md").read_text()


# --------------------------------------------------------------------------------------------
# the bundled three-section, four-tendon take (simulated by rod statics: not the PCC model)
# --------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def tdcr_take(tmp_path_factory):
    """40 frames of data/tdcr3x4_trajectory with its truth_frames.parquet."""
    dst = cut_take(DATA / "tdcr3x4_trajectory", tmp_path_factory.mktemp("tdcr") / "tdcr40", 40)
    shutil.copy(DATA / "tdcr3x4_trajectory" / "truth_frames.parquet", dst)
    return dst


@pytest.mark.slow
def test_ik_and_fk_on_the_bundled_tdcr_take_against_the_simulator_truth(tdcr_take, tmp_path):
    config = ROOT / "configs" / "tdcr3x4.toml"  # the robot; its [robot] bounds apply
    lengths = tdcr_take / "lengths.csv"
    out = tmp_path / "ik"
    res = _run("ik", tdcr_take, "--config", config, "--lengths", lengths,
               "--methods", "ph,pcc-nr", "--out", out)
    assert res.exit_code == 0, res.output
    cols = [f"L{k}_{a}" for k in (1, 2, 3) for a in (1, 2, 3, 4)]
    table = pd.read_parquet(out / "lengths.parquet")
    assert set(cols) <= set(table.columns) and "L1" not in table.columns
    pcc = table[table.method == "pcc-nr"]
    assert (pcc.status == "ok").all()
    lo = np.repeat([85.0, 160.0, 230.0], 4)
    hi = np.repeat([115.0, 220.0, 310.0], 4)
    assert np.all(pcc[cols].to_numpy() >= lo) and np.all(pcc[cols].to_numpy() <= hi)
    truth = pd.read_csv(out / "summary_truth.csv")
    assert sorted(set(truth.tube)) == sorted(cols)
    mean = truth.groupby("method").mean_err_mm.mean()
    # measured on the full take: ph 4.2 mm, pcc-nr 1.7 mm mean |error| against the truth
    assert 0.1 < mean["pcc-nr"] < 5.0 and 0.1 < mean["ph"] < 10.0
    out = tmp_path / "fk"
    res = _run("fk", tdcr_take, "--config", config, "--lengths", lengths, "--methods", "arc",
               "--out", out)
    assert res.exit_code == 0, res.output
    fk = pd.read_csv(out / "summary_truth.csv")
    assert fk.method.tolist() == ["arc"] and 0.1 < fk.mean_err_mm.iloc[0] < 5.0  # 1.6 mm (all)
    tips = pd.read_parquet(out / "tips.parquet").query("method == 'arc'")
    # 0.1 mm encoder noise on 4 tendons per section: a least-squares residual of that order
    assert 0.01 < tips.residual_mm.median() < 0.5
