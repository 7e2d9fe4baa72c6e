"""`phshape ik` and `phshape fk` end to end on a cut of the bundled trajectory."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from phshape.cli import app

runner = CliRunner()


@pytest.mark.slow
def test_ik_outputs_and_summary_recomputed_from_lengths(small_take, tmp_path):
    out = tmp_path / "ik"
    res = runner.invoke(app, ["ik", str(small_take), "--out", str(out), "--quiet"])
    assert res.exit_code == 0, res.output
    lengths = pd.read_parquet(out / "lengths.parquet")
    for col in ("frame", "method", "L1", "L2", "L3", "l1", "l2", "l3", "status", "time_us"):
        assert col in lengths.columns, col
    assert set(lengths.method) == {"ph", "pcc-nr", "measured"}
    summary = pd.read_csv(out / "summary.csv")
    assert list(summary.columns) == ["method", "tube", "min_err_mm", "max_err_mm",
                                     "mean_err_mm", "time_per_sample_us"]
    meas = lengths[lengths.method == "measured"].set_index("frame")
    for method in ("ph", "pcc-nr"):
        est = lengths[lengths.method == method].set_index("frame")
        for tube in ("L1", "l3"):
            err = (est[tube] - meas[tube]).abs().dropna()
            row = summary[(summary.method == method) & (summary.tube == tube)].iloc[0]
            assert row.mean_err_mm == pytest.approx(err.mean(), rel=1e-6)
            assert row.max_err_mm == pytest.approx(err.max(), rel=1e-6)
    # PH lengths follow the measured ones closely on this simulated arm (a few mm at most)
    ph = summary[(summary.method == "ph") & summary.tube.str.startswith("L")]
    assert (ph.max_err_mm < 10).all()
    js = lengths[lengths.method == "ph"].junction_source
    assert set(js) <= {"tracked", "nominal"} and (js == "tracked").any()
    assert (out / "figures" / "lengths_L.png").exists()
    assert "Table 4.1" in (out / "report.md").read_text()


@pytest.mark.slow
def test_fk_outputs(small_take, tmp_path):
    out = tmp_path / "fk"
    res = runner.invoke(app, ["fk", str(small_take), "--out", str(out), "--quiet"])
    assert res.exit_code == 0, res.output
    summary = pd.read_csv(out / "summary.csv")
    assert list(summary.columns) == ["method", "mean_err_mm", "std_err_mm", "max_err_mm",
                                     "time_per_sample_us"]
    assert summary.method.tolist() == ["ph", "arc"]
    tips = pd.read_parquet(out / "tips.parquet")
    tracked = tips[tips.method == "tracked"].set_index("frame")[["x", "y", "z"]]
    for method in ("ph", "arc"):
        est = tips[tips.method == method].set_index("frame")[["x", "y", "z"]]
        err = np.linalg.norm((est - tracked).to_numpy(), axis=1)
        row = summary[summary.method == method].iloc[0]
        assert row.mean_err_mm == pytest.approx(np.nanmean(err), rel=1e-6)
        assert row.mean_err_mm < 30.0
    assert "needs the tip direction" in (out / "report.md").read_text()


@pytest.mark.slow
def test_fk_ph_variants_report_conditioning(small_take, gappy_take, tmp_path):
    out = tmp_path / "fk6"
    res = runner.invoke(app, ["fk", str(small_take), "--out", str(out), "--quiet",
                              "--methods", "ph,ph6,ph6-traj,arc"])
    assert res.exit_code == 0, res.output
    tips = pd.read_parquet(out / "tips.parquet")
    for col in ("cond_sv_min", "residual_mm", "res_L1", "res_l3"):
        assert col in tips.columns, col
    by = {m: g for m, g in tips.groupby("method")}
    assert by["arc"].cond_sv_min.isna().all() and by["tracked"].cond_sv_min.isna().all()
    # ph: three lengths with the direction imposed: ill-conditioned; ph6 sees the bend split
    assert by["ph"].cond_sv_min.median() < 0.1 < by["ph6"].cond_sv_min.median()
    assert by["ph"].res_l1.isna().all() and by["ph6"].res_l1.notna().all()
    # ph solves its 3 x 3 system: residual at the angle-search noise floor
    assert by["ph"].residual_mm.max() < 1e-5
    np.testing.assert_allclose(by["ph6"].residual_mm,
                               by["ph6"][[f"res_{t}" for t in ("L1", "L2", "L3", "l1", "l2",
                                                               "l3")]].abs().max(axis=1))
    report = (out / "report.md").read_text()
    assert "PH-FKM conditioning" in report and "white-noise-acceleration" in report
    # a take with blank tip rows: the trajectory variant uses the frames' own times
    res = runner.invoke(app, ["fk", str(gappy_take), "--out", str(tmp_path / "gap"), "--quiet",
                              "--methods", "ph-traj"])
    assert res.exit_code == 0, res.output
    gap = pd.read_parquet(tmp_path / "gap" / "tips.parquet")
    assert gap[gap.method == "ph-traj"].x.notna().sum() == 27


@pytest.mark.slow
def test_fk_from_lengths_only_gives_tips_where_the_tip_is_not_tracked(gappy_take, tmp_path):
    # FK is what a lab uses when the tip is occluded: the arc FKM needs the lengths only; the
    # PH-FKM imposes the tracked tip direction and has no input there
    res = runner.invoke(app, ["fk", str(gappy_take), "--out", str(tmp_path / "fk"), "--quiet",
                              "--methods", "ph,arc"])
    assert res.exit_code == 0, res.output
    tips = pd.read_parquet(tmp_path / "fk" / "tips.parquet")
    by = {m: g.set_index("frame") for m, g in tips.groupby("method")}
    blank = by["tracked"].index[by["tracked"].status == "missing"]
    assert len(blank) == 3
    assert (by["arc"].loc[blank, "status"] == "ok").all()
    assert by["arc"].loc[blank, ["x", "y", "z"]].notna().all().all()
    assert by["arc"].loc[blank, "err_mm"].isna().all()  # no tracked tip to compare with
    assert (by["ph"].loc[blank, "status"] == "no-input").all()
    # the tracked rows carry no error where the tip is missing (was 0.0: a plausible number)
    assert by["tracked"].loc[blank, "err_mm"].isna().all()
    assert (by["tracked"].drop(blank).err_mm == 0).all()
    summary = pd.read_csv(tmp_path / "fk" / "summary.csv").set_index("method")
    assert np.isfinite(summary.loc["arc", "mean_err_mm"])


@pytest.mark.slow
def test_unknown_method_and_missing_lengths(small_take, tmp_path):
    res = runner.invoke(app, ["ik", str(small_take), "--out", str(tmp_path / "a"), "--methods", "ph,fem"])
    assert res.exit_code == 2 and "fem" in res.output  # an unknown name is a usage error
    cfg = (small_take / "config.toml").read_text().split("[lengths]")[0]
    bare = tmp_path / "bare.toml"
    bare.write_text(cfg)
    res = runner.invoke(app, ["fk", str(small_take / "take.csv"), "--config", str(bare),
                              "--out", str(tmp_path / "b")])
    assert res.exit_code == 3 and "lengths" in res.output
    # --lengths supplies the table instead
    res = runner.invoke(app, ["fk", str(small_take / "take.csv"), "--config", str(bare),
                              "--lengths", str(small_take / "lengths.csv"), "--methods", "arc",
                              "--out", str(tmp_path / "c"), "--quiet"])
    assert res.exit_code == 0, res.output
