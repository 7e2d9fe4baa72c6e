"""End-to-end: `phshape load-model` and `phshape reconstruct --load-model` on the bundled takes."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from phshape.cli import app

# End-to-end runs of the command (seconds each): part of the full suite, not the fast subset.
pytestmark = pytest.mark.slow

runner = CliRunner()
DATA = Path(__file__).resolve().parents[2] / "data" / "cbha_loaded"
MASSES = (0, 100, 200, 300)
N_FRAMES = 30


def run(*args):
    return runner.invoke(app, [str(a) for a in args])


def _cut(src: Path, dst: Path, n_frames: int) -> Path:
    """Copy a take folder keeping its first ``n_frames`` data rows (as tests/cli/conftest.py)."""
    dst.mkdir(parents=True, exist_ok=True)
    lines = (src / "take.csv").read_bytes().decode("utf-8").splitlines(keepends=True)
    end = next(i for i, ln in enumerate(lines) if ln.startswith("Frame,")) + 1
    (dst / "take.csv").write_bytes("".join(lines[:end + n_frames]).encode("utf-8"))
    shutil.copy(src / "config.toml", dst / "config.toml")
    shutil.copy(src / "lengths.csv", dst / "lengths.csv")
    return dst


@pytest.fixture(scope="module")
def loaded_takes(tmp_path_factory):
    root = tmp_path_factory.mktemp("loaded")
    return {m: _cut(DATA / f"mass_{m}g", root / f"mass_{m}g", N_FRAMES) for m in MASSES}


@pytest.fixture(scope="module")
def model_dir(loaded_takes, tmp_path_factory):
    out = tmp_path_factory.mktemp("lm") / "model"
    res = run("load-model", *loaded_takes.values(), "--out", out, "--holdout-mass", 200,
              "--max-epochs", 150, "--hidden", "11,11", "--quiet")
    assert res.exit_code == 0, res.output
    return out


def test_default_load_model_size_is_chosen_by_validation(loaded_takes, tmp_path):
    out = tmp_path / "auto"
    res = run("load-model", *loaded_takes.values(), "--out", out, "--holdout-mass", 200,
              "--max-epochs", 60, "--quiet")
    assert res.exit_code == 0, res.output
    search = pd.read_csv(out / "size_search.csv")
    model = json.loads((out / "load_model.json").read_text())
    n_res = model["fit"]["n_samples"]["train"] * 6
    # the candidates 5-5, 11-11, 20-20 (106, 292 and 706 weights) these pairs can determine
    expected = [h for h, w in (("5-5", 106), ("11-11", 292), ("20-20", 706)) if w <= n_res]
    assert list(search.hidden) == expected and len(expected) >= 2
    assert (search.n_params <= n_res).all()
    chosen = search[search.chosen].iloc[0]
    ok = search[search.mse_val <= search.mse_val.min() * 1.02]
    assert chosen.hidden == ok.sort_values("n_params").hidden.iloc[0]
    assert "-".join(map(str, model["network"]["layer_sizes"][1:-1])) == chosen.hidden
    assert model["fit"]["size_search"]["chosen"] == [int(h) for h in chosen.hidden.split("-")]
    lc = pd.read_csv(out / "learning_vs_postures.csv")
    assert "11-11" in set(lc.hidden) and (out / "figures" / "learning_vs_postures.png").exists()
    assert pd.read_csv(out / "learning_curve.csv").columns.tolist() == ["epoch", "train_mse",
                                                                       "val_mse"]


def test_load_model_writes_the_model_and_the_fit_report(model_dir, loaded_takes):
    for name in ("load_model.json", "pairs.parquet", "errors.csv", "learning_curve.csv",
                 "report.md", "report.html", "manifest.json", "figures/learning_curve.png",
                 "figures/predicted_vs_tracked.png", "figures/predicted_vs_tracked_holdout.png",
                 "figures/error_by_mass.png"):
        assert (model_dir / name).exists(), name
    d = json.loads((model_dir / "load_model.json").read_text())
    assert d["schema"] == "phshape.load_model" and d["version"] == 1
    assert d["training"]["masses_g"] == [0.0, 100.0, 300.0]
    assert d["training"]["holdout_masses_g"] == [200.0]
    hashes = {t["mass_g"]: t["sha256"] for t in d["training"]["takes"]}
    import hashlib
    assert hashes[100.0] == hashlib.sha256((loaded_takes[100] / "take.csv").read_bytes()).hexdigest()
    assert d["network"]["layer_sizes"] == [7, 11, 11, 6]
    assert set(d["fit"]["mse"]) == {"train", "val", "test"}
    assert d["config"]["robot"]["section_lengths_mm"] == [140.0, 120.0]
    pairs = pd.read_parquet(model_dir / "pairs.parquet")
    assert len(pairs) == N_FRAMES * len(MASSES)
    assert pairs["set"].value_counts().to_dict() == {"train": 62, "val": 14, "test": 14,
                                                     "holdout": 30}
    md = (model_dir / "report.md").read_text()
    assert "Held-out 200 g" in md and "Mean squared error per set" in md


def test_held_out_mass_beats_the_free_load_pose_end_to_end(model_dir):
    errors = pd.read_csv(model_dir / "errors.csv")
    hold = errors[errors["set"] == "holdout"].iloc[0]
    test = errors[(errors["set"] == "test") & (errors["mass_g"] == "all")].iloc[0]
    print(f"CLI held-out 200 g: model {hold.tip_mean_mm:.3f} mm, free-load pose "
          f"{hold.baseline_tip_mean_mm:.3f} mm; test set {test.tip_mean_mm:.3f} vs "
          f"{test.baseline_tip_mean_mm:.3f} mm")
    assert hold["n"] == N_FRAMES
    assert hold["tip_mean_mm"] < 0.1 * hold["baseline_tip_mean_mm"]
    assert hold["dir_mean_deg"] < 0.2 * hold["baseline_dir_mean_deg"]
    assert test["tip_mean_mm"] < 0.1 * test["baseline_tip_mean_mm"]
    # the table agrees with the per-pair file
    pairs = pd.read_parquet(model_dir / "pairs.parquet")
    h = pairs[pairs["set"] == "holdout"]
    assert hold["tip_mean_mm"] == pytest.approx(h["tip_error_mm"].mean(), rel=1e-5)
    recomputed = np.linalg.norm(h[["pred_tip_x", "pred_tip_y", "pred_tip_z"]].to_numpy()
                                - h[["tracked_tip_x", "tracked_tip_y", "tracked_tip_z"]].to_numpy(),
                                axis=1)
    np.testing.assert_allclose(recomputed, h["tip_error_mm"], rtol=1e-9)


def test_reconstruct_from_the_predicted_pose_compares_with_the_tracked_take(
        model_dir, loaded_takes, tmp_path):
    out = tmp_path / "rec"
    res = run("reconstruct", loaded_takes[0], "--load-model", model_dir / "load_model.json",
              "--compare-take", loaded_takes[200], "--out", out, "--quiet")
    assert res.exit_code == 0, res.output
    for name in ("shapes.parquet", "backbone.parquet", "load_pose.parquet", "report.md",
                 "report.html", "manifest.json", "figures/loaded_shapes.png",
                 "figures/tip_error.png"):
        assert (out / name).exists(), name
    lp = pd.read_parquet(out / "load_pose.parquet")
    assert len(lp) == N_FRAMES and (lp["mass_g"] == 200.0).all()  # mass from the compare take
    assert lp["tip_error_mm"].mean() < 0.1 * lp["free_tip_error_mm"].mean()
    # the shapes are built from the predicted pose: the backbone ends at the predicted tip
    bb = pd.read_parquet(out / "backbone.parquet")
    ends = bb[bb["h"] == 1.0].set_index("frame")[["x", "y", "z"]]
    pred = lp.set_index("frame")[["pred_tip_x", "pred_tip_y", "pred_tip_z"]].loc[ends.index]
    np.testing.assert_allclose(ends.to_numpy(), pred.to_numpy(), atol=1e-3)
    # both shapes are scored against the loaded take's markers
    for col in ("dist_pred_mean_mm", "dist_tracked_mean_mm", "dist_free_mean_mm"):
        assert lp[col].notna().all()
    assert lp["dist_pred_mean_mm"].mean() < lp["dist_free_mean_mm"].mean()
    md = (out / "report.md").read_text()
    assert "Loaded manipulation (load model, thesis 4.3)" in md
    assert "tip position error, predicted pose (mm)" in md
    assert "In sample" not in md  # 200 g was held out of the fit
    man = json.loads((out / "manifest.json").read_text())
    assert man["options"]["load_model"]["mass_g"] == 200.0
    assert len(man["inputs"]) == 3


def test_reconstruct_says_when_the_compared_take_was_a_training_take(model_dir, loaded_takes,
                                                                     tmp_path):
    out = tmp_path / "rec300"
    res = run("reconstruct", loaded_takes[0], "--load-model", model_dir / "load_model.json",
              "--compare-take", loaded_takes[300], "--out", out, "--quiet")
    assert res.exit_code == 0, res.output
    md = (out / "report.md").read_text()
    assert "In sample: `mass_300g` is one of the takes the load model was fitted on" in md


def test_reconstruct_with_mass_only_and_without_load_model_unchanged(model_dir, loaded_takes,
                                                                     tmp_path):
    res = run("reconstruct", loaded_takes[0], "--load-model", model_dir, "--mass-g", 150,
              "--out", tmp_path / "a", "--quiet")
    assert res.exit_code == 0, res.output
    lp = pd.read_parquet(tmp_path / "a" / "load_pose.parquet")
    assert "tip_error_mm" not in lp.columns and (lp["mass_g"] == 150.0).all()
    moved = np.linalg.norm(lp[["pred_tip_x", "pred_tip_y", "pred_tip_z"]].to_numpy()
                           - lp[["free_tip_x", "free_tip_y", "free_tip_z"]].to_numpy(), axis=1)
    assert moved.mean() > 5.0  # 150 g bends the arm: the prediction is not the free pose
    plain = run("reconstruct", loaded_takes[0], "--out", tmp_path / "b", "--quiet")
    assert plain.exit_code == 0, plain.output
    assert not (tmp_path / "b" / "load_pose.parquet").exists()
    assert "Loaded manipulation" not in (tmp_path / "b" / "report.md").read_text()


@pytest.mark.parametrize(("args", "message"), [
    (("--mass-g", 100), "declares a 200 g payload"),        # a loaded take as TAKE
])
def test_reconstruct_refuses_a_loaded_take_as_input(model_dir, loaded_takes, tmp_path, args,
                                                    message):
    res = run("reconstruct", loaded_takes[200], "--load-model", model_dir, *args,
              "--out", tmp_path / "x")
    assert res.exit_code == 3
    assert message in res.output


def test_reconstruct_refuses_bad_model_files_and_inconsistent_masses(model_dir, loaded_takes,
                                                                     tmp_path):
    bad = tmp_path / "load_model.json"
    bad.write_text("{not json", encoding="utf-8")
    res = run("reconstruct", loaded_takes[0], "--load-model", bad, "--mass-g", 100,
              "--out", tmp_path / "o1")
    assert res.exit_code == 3 and "not valid JSON" in res.output
    d = json.loads((model_dir / "load_model.json").read_text())
    d["config"]["robot"]["sections"] = 3
    bad.write_text(json.dumps(d), encoding="utf-8")
    res = run("reconstruct", loaded_takes[0], "--load-model", bad, "--mass-g", 100,
              "--out", tmp_path / "o2")
    assert res.exit_code == 3 and "trained on poses computed with another config" in res.output
    res = run("reconstruct", loaded_takes[0], "--load-model", model_dir, "--mass-g", 100,
              "--compare-take", loaded_takes[200], "--out", tmp_path / "o3")
    assert res.exit_code == 3 and "--compare-take config declares 200 g" in res.output
    res = run("reconstruct", loaded_takes[0], "--load-model", model_dir, "--out", tmp_path / "o4")
    assert res.exit_code == 3 and "needs --mass-g" in res.output
    res = run("reconstruct", loaded_takes[0], "--mass-g", 100, "--out", tmp_path / "o5")
    assert res.exit_code == 3 and "apply with --load-model only" in res.output
    assert not any((tmp_path / f"o{i}").exists() for i in range(1, 6))


def test_load_model_refuses_missing_free_load_and_mismatched_frames(loaded_takes, tmp_path):
    res = run("load-model", loaded_takes[100], loaded_takes[300], "--out", tmp_path / "a")
    assert res.exit_code == 3 and "no free-load take" in res.output
    short = _cut(DATA / "mass_300g", tmp_path / "short300", N_FRAMES - 5)
    res = run("load-model", loaded_takes[0], short, "--out", tmp_path / "b")
    assert res.exit_code == 3 and "does not list the frames" in res.output
    res = run("load-model", loaded_takes[0], loaded_takes[100], "--holdout-mass", 250,
              "--out", tmp_path / "c")
    assert res.exit_code == 3 and "no take carries 250 g" in res.output
    res = run("load-model", loaded_takes[0], loaded_takes[100], "--masses", "0,0",
              "--out", tmp_path / "d")
    assert res.exit_code == 3 and "both carry 0 g" in res.output
    assert not any((tmp_path / s).exists() for s in "abcd")


def test_an_extrapolated_mass_is_a_run_warning(model_dir, loaded_takes, tmp_path):
    """Listed in manifest.json and the report, as every other warning (was a log line only)."""
    res = run("reconstruct", loaded_takes[0], "--load-model", model_dir / "load_model.json",
              "--mass-g", 500, "--quiet", "--out", tmp_path / "a")
    assert res.exit_code == 0, res.output
    warned = json.loads((tmp_path / "a" / "manifest.json").read_text())["warnings"]
    assert any("--mass-g 500 is outside" in w for w in warned), warned
