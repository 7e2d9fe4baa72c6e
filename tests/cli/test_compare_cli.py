"""End-to-end checks of `phshape compare-curves` and `phshape reconstruct`."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from phshape.cli import app

runner = CliRunner()


def run(*args):
    return runner.invoke(app, [str(a) for a in args])


@pytest.fixture(scope="module")
def compared(small_take, tmp_path_factory):
    out = tmp_path_factory.mktemp("cmp") / "out"
    res = run("compare-curves", small_take, "--config", small_take / "config.toml", "--out", out,
              "--quiet")
    assert res.exit_code == 0, res.output
    return out


@pytest.mark.slow
def test_compare_writes_the_contract_files(compared):
    for name in ("errors.parquet", "errors.csv", "summary.csv", "summary_levels.csv",
                 "report.md", "report.html", "manifest.json"):
        assert (compared / name).exists(), name
    summary = pd.read_csv(compared / "summary.csv")
    assert list(summary.columns[:8]) == ["curve", "n_postures", "min_mm", "max_mm", "mean_mm",
                                         "best_count", "best_pct", "time_per_posture_us"]
    assert summary["curve"].tolist() == ["hermite", "bezier", "cubic-ph", "quintic-ph", "arc"]
    levels = pd.read_csv(compared / "summary_levels.csv")
    assert list(levels.columns) == ["curve", "level", "n", "mean_mm", "max_mm"]
    errors = pd.read_parquet(compared / "errors.parquet")
    assert list(errors.columns[:4]) == ["frame", "curve", "level", "distance_mm"]
    # every frame x curve x level is listed, none dropped
    assert len(errors) == 40 * 5 * 3
    assert len(pd.read_csv(compared / "errors.csv")) == len(errors)


def test_summary_agrees_with_an_independent_recomputation_from_errors(compared):
    errors = pd.read_parquet(compared / "errors.parquet")
    summary = pd.read_csv(compared / "summary.csv").set_index("curve")
    per_posture = errors.groupby(["curve", "frame"])["distance_mm"].mean().unstack("curve")
    for curve in summary.index:
        col = per_posture[curve].dropna()
        assert summary.loc[curve, "n_postures"] == len(col)
        assert summary.loc[curve, "mean_mm"] == pytest.approx(col.mean(), rel=1e-5)
        assert summary.loc[curve, "max_mm"] == pytest.approx(col.max(), rel=1e-5)
    common = per_posture.dropna()
    best = common.min(axis=1)
    for curve in summary.index:
        wins = int((common[curve] <= best + 1e-9).sum())
        assert summary.loc[curve, "best_count"] == wins
    # hermite and bezier are the same cubic: identical distances
    assert np.allclose(per_posture["hermite"], per_posture["bezier"], equal_nan=True)


def test_distances_are_true_closest_point_distances(compared, small_take):
    """Each reported distance is within 1e-4 mm of a dense-sampling oracle, and never above it."""
    from phshape.curves import get_family
    from phshape.io import read_take
    from phshape.pipeline.common import read_lengths
    from phshape.take.config import load_config
    from phshape.take.poses import compute_poses

    cfg = load_config(small_take / "config.toml")
    poses = compute_poses(read_take(small_take / "take.csv"), cfg, read_lengths(cfg))
    errors = pd.read_parquet(compared / "errors.parquet")
    q = errors[(errors.curve == "quintic-ph") & (errors.status == "ok")]
    curve = get_family("quintic-ph").from_hermite(poses.base, poses.base_tangent, poses.tip,
                                                  poses.tip_tangent, tangent_scale="chord")
    h = np.linspace(0, 1, 200001)
    for frame in (0, 17, 39):
        row = int(np.flatnonzero(poses.frame == frame)[0])
        dense = curve.take([row]).evaluate(h)[0]
        for level in poses.level_names:
            rec = q[(q.frame == frame) & (q.level == level)]
            if rec.empty:
                continue
            d_oracle = np.min(np.linalg.norm(dense - poses.levels[level][row], axis=1))
            d = float(rec.distance_mm.iloc[0])
            assert d <= d_oracle + 1e-9
            assert d == pytest.approx(d_oracle, abs=1e-4)


def test_report_states_the_headline_first(compared):
    md = (compared / "report.md").read_text()
    first_para = md.split("\n\n")[1]
    assert " is closest in " in first_para and " of " in first_para
    html = (compared / "report.html").read_text()
    assert html.count("data:image/png;base64,") >= 4  # figures embedded, self-contained
    manifest = json.loads((compared / "manifest.json").read_text())
    assert manifest["frames"]["total"] == 40
    assert len(manifest["inputs"][0]["sha256"]) == 64


@pytest.mark.slow
def test_missing_tip_frames_are_reported_and_the_rest_goes_on(gappy_take, tmp_path):
    out = tmp_path / "gappy"
    res = run("compare-curves", gappy_take, "--config", gappy_take / "config.toml", "--out", out,
              "--quiet", "--curves", "hermite,quintic-ph")
    assert res.exit_code == 0, res.output
    errors = pd.read_parquet(out / "errors.parquet")
    bad = errors[errors.frame.isin([3, 4, 10])]
    assert (bad.status == "no-pose").all() and bad.distance_mm.isna().all()
    good = errors[~errors.frame.isin([3, 4, 10])]
    assert good.distance_mm.notna().mean() > 0.9
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["frames"]["with_pose"] == 27
    assert sum(manifest["frames"]["no_pose_reasons"].values()) == 3
    assert "without a pose" in (out / "report.md").read_text()


def test_bad_inputs_exit_3_with_one_line(small_take, tmp_path):
    res = run("compare-curves", small_take, "--config", small_take / "config.toml",
              "--out", tmp_path / "x", "--curves", "hermite,spline")
    assert res.exit_code == 2  # an unknown name is a usage error
    assert "spline" in res.output and "Traceback" not in res.output
    res = run("compare-curves", tmp_path / "nope.csv", "--config", small_take / "config.toml",
              "--out", tmp_path / "y")
    assert res.exit_code == 3 and "nope.csv" in res.output
    full = tmp_path / "full"
    full.mkdir()
    (full / "keep.txt").write_text("user data")
    res = run("compare-curves", small_take, "--config", small_take / "config.toml", "--out", full)
    assert res.exit_code == 3 and "--overwrite" in res.output
    assert (full / "keep.txt").read_text() == "user data"


@pytest.mark.slow
def test_several_takes_get_folders_and_a_combined_summary(small_take, gappy_take, tmp_path):
    out = tmp_path / "multi"
    res = run("compare-curves", small_take, gappy_take, "--out", out, "--quiet",
              "--curves", "hermite,quintic-ph", "--jobs", "2")
    assert res.exit_code == 0, res.output
    assert (out / "traj40" / "summary.csv").exists() and (out / "gappy" / "summary.csv").exists()
    combined = pd.read_csv(out / "summary.csv").set_index("curve")
    a = pd.read_csv(out / "traj40" / "summary.csv").set_index("curve")
    b = pd.read_csv(out / "gappy" / "summary.csv").set_index("curve")
    assert (combined.n_postures == a.n_postures + b.n_postures).all()


@pytest.mark.slow
def test_reconstruct_writes_shapes_and_backbones(small_take, tmp_path):
    out = tmp_path / "rec"
    res = run("reconstruct", small_take, "--config", small_take / "config.toml", "--curve",
              "quintic-ph", "--out", out, "--samples", "21", "--quiet")
    assert res.exit_code == 0, res.output
    shapes = pd.read_parquet(out / "shapes.parquet")
    for col in ("frame", "time", "status", "family", "length_mm", "bending_energy",
                "total_energy", "p0_x", "p5_z", "phi0", "phi2"):
        assert col in shapes.columns, col
    assert len(shapes) == 40 and (shapes.status == "ok").all()
    bb = pd.read_parquet(out / "backbone.parquet")
    assert list(bb.columns) == ["frame", "h", "x", "y", "z"]
    assert len(bb) == 40 * 21
    # the backbone ends at the tip control point p5 (interpolation)
    last = bb[bb.h == 1.0].set_index("frame")
    s = shapes.set_index("frame")
    assert np.allclose(last[["x", "y", "z"]].to_numpy(), s[["p5_x", "p5_y", "p5_z"]].to_numpy())
    # length from the PH closed form is at least the chord
    chord = np.linalg.norm(s[["p5_x", "p5_y", "p5_z"]].to_numpy(), axis=1)
    assert (s.length_mm >= chord - 1e-9).all()
    for fig in ("shapes_3d.png", "workspace.png", "length_energy.png"):
        assert (out / "figures" / fig).stat().st_size > 10_000


@pytest.mark.slow
def test_an_interrupted_run_leaves_no_output(small_take, tmp_path, monkeypatch):
    import phshape.pipeline.reconstruct as rec
    import phshape.pipeline.reconstruct_report as rec_report

    def boom(*a, **k):
        raise RuntimeError("simulated crash while writing")

    monkeypatch.setattr(rec_report, "_write_report", boom)
    out = tmp_path / "crash"
    with pytest.raises(RuntimeError):
        rec.reconstruct([small_take], small_take / "config.toml", "quintic-ph",
                        rec.CurveOptions(), out)
    assert not out.exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".crash")]
