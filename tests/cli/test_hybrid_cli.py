"""`phshape train-hybrid`, and the full ik/fk comparison with the rod and hybrid comparators."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pandas as pd
import pytest
from typer.testing import CliRunner

from phshape.cli import app

# End-to-end runs of the command (seconds each): part of the full suite, not the fast subset.
pytestmark = pytest.mark.slow

runner = CliRunner()
DATA = Path(__file__).resolve().parents[2] / "data"


def _cut(src: Path, dst: Path, n: int, *, truth: bool = True) -> Path:
    """First ``n`` frames of a simulated take, with its simulator truth."""
    dst.mkdir(parents=True, exist_ok=True)
    lines = (src / "take.csv").read_bytes().decode("utf-8").splitlines(keepends=True)
    head = next(i for i, ln in enumerate(lines) if ln.startswith("Frame,")) + 1
    (dst / "take.csv").write_bytes("".join(lines[:head + n]).encode("utf-8"))
    for f in ("config.toml", "lengths.csv"):
        shutil.copy(src / f, dst / f)
    if truth:
        tf = pd.read_parquet(src / "truth_frames.parquet").iloc[:n]
        tf.to_parquet(dst / "truth_frames.parquet")
        tb = pd.read_parquet(src / "truth.parquet")
        tb[tb.frame.isin(tf.frame)].to_parquet(dst / "truth.parquet")
    return dst


@pytest.fixture(scope="module")
def model(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("hybrid")
    ws = _cut(DATA / "cbha_workspace", root / "ws", 120)
    out = root / "model"
    res = runner.invoke(app, ["train-hybrid", str(ws), "--out", str(out), "--hidden", "4",
                              "--max-epochs", "20", "--quiet"])
    assert res.exit_code == 0, res.output
    return out


def test_train_hybrid_writes_a_json_model(model):
    d = json.loads((model / "hybrid_model.json").read_text())
    assert d["schema"] == "phshape.hybrid-model" and d["modules_per_section"] == [8, 8]
    assert d["training"]["n_frames"] == 120
    assert d["training"]["chain_fit"]["max_abs_length_error_mm"] < 2.5
    tr = pd.read_csv(model / "training.csv")
    assert list(tr.network) == ["junction", "ik_section1", "ik_section2", "fk_section1",
                                "fk_section2"]
    assert (model / "report.md").exists() and (model / "manifest.json").exists()
    assert "## Provenance" in (model / "report.md").read_text()


def test_train_hybrid_needs_simulated_takes(tmp_path):
    take = _cut(DATA / "cbha_trajectory", tmp_path / "real", 30, truth=False)
    res = runner.invoke(app, ["train-hybrid", str(take), "--out", str(tmp_path / "m")])
    assert res.exit_code == 3 and "phshape simulate" in res.output
    res = runner.invoke(app, ["train-hybrid", str(take), "--out", str(tmp_path / "m"),
                              "--modules", "8"])
    assert res.exit_code != 0 and "--modules" in res.output


@pytest.fixture(scope="module")
def traj(tmp_path_factory) -> Path:
    return _cut(DATA / "cbha_trajectory", tmp_path_factory.mktemp("traj") / "traj", 12)


def test_full_comparison_tables_4_1_to_4_3(model, traj, tmp_path):
    mfile = model / "hybrid_model.json"
    out = tmp_path / "ik"
    res = runner.invoke(app, ["ik", str(traj), "--methods", "ph,pcc-nr,hybrid,rod",
                              "--hybrid-model", str(mfile), "--out", str(out), "--quiet"])
    assert res.exit_code == 0, res.output
    summary = pd.read_csv(out / "summary.csv")
    # the take tracks the junction: both hybrid variants are reported (issue 16)
    assert list(dict.fromkeys(summary.method)) == ["ph", "pcc-nr", "hybrid", "rod", "hybrid-lj"]
    assert len(summary) == 5 * 6 and summary.time_per_sample_us.gt(0).all()
    assert summary.mean_err_mm.notna().all()
    # rod is the model that made the take: a consistency check, sub-millimetre here
    rod = summary[summary.method == "rod"]
    assert rod.mean_err_mm.max() < 1.0
    truth = pd.read_csv(out / "summary_truth.csv")
    assert set(truth.method) == {"ph", "pcc-nr", "hybrid", "rod", "hybrid-lj"}
    lengths = pd.read_parquet(out / "lengths.parquet")
    assert set(lengths.method) == {"ph", "pcc-nr", "hybrid", "rod", "hybrid-lj", "measured"}
    src = lengths.set_index("method").junction_source
    assert set(src["hybrid"]) <= {"tracked", "learned"} and "tracked" in set(src["hybrid"])
    assert set(src["hybrid-lj"]) == {"learned"}
    report = (out / "report.md").read_text()
    for text in ("Table 4.1", "Table 4.2", "another robot",
                 "rod (phshape's rod-statics model, not the thesis's FEM (Bieze 2018))",
                 "consistency check", "| rod (thesis: FEM) | 3.6400", "| hybrid | 1.3250"):
        assert text in report, text

    out = tmp_path / "fk"
    res = runner.invoke(app, ["fk", str(traj), "--methods", "ph,arc,hybrid,rod",
                              "--hybrid-model", str(mfile), "--out", str(out), "--quiet"])
    assert res.exit_code == 0, res.output
    summary = pd.read_csv(out / "summary.csv")
    assert list(summary.method) == ["ph", "arc", "hybrid", "rod"]
    assert summary.mean_err_mm.notna().all() and summary.time_per_sample_us.gt(0).all()
    assert summary.set_index("method").mean_err_mm["rod"] < 5.0
    report = (out / "report.md").read_text()
    for text in ("Table 4.3", "another robot", "| hybrid | 4.5558", "| arc | 11.7686",
                 "not the thesis's FEM (Bieze 2018)", "consistency check"):
        assert text in report, text


@pytest.mark.slow
def test_train_hybrid_sizes_networks_by_validation(tmp_path):
    ws = _cut(DATA / "cbha_workspace", tmp_path / "ws", 60)
    out = tmp_path / "m"
    res = runner.invoke(app, ["train-hybrid", str(ws), "--out", str(out), "--max-epochs", "5",
                              "--quiet"])
    assert res.exit_code == 0, res.output
    search = pd.read_csv(out / "hidden_search.csv")
    assert set(search.hidden) == {5, 10, 20, 40}
    for net, rows in search.groupby("network"):
        chosen = rows[rows.chosen]
        assert len(chosen) == 1 and chosen.mse_val.iloc[0] == rows.mse_val.min(), net
    d = json.loads((out / "hybrid_model.json").read_text())
    assert d["training"]["hidden_search"] == [5, 10, 20, 40]
    assert "validation" in (out / "report.md").read_text()


def test_hybrid_needs_a_model_file(traj, tmp_path):
    res = runner.invoke(app, ["ik", str(traj), "--methods", "hybrid", "--out", str(tmp_path / "a")])
    assert res.exit_code == 3 and "train-hybrid" in res.output
    bad = tmp_path / "bad.json"
    bad.write_text('{"schema": "phshape.hybrid-model"')
    res = runner.invoke(app, ["fk", str(traj), "--methods", "hybrid", "--hybrid-model", str(bad),
                              "--out", str(tmp_path / "b")])
    assert res.exit_code == 3, res.output
    help_text = runner.invoke(app, ["ik", "--help"]).output
    assert "train-hybrid" in help_text
