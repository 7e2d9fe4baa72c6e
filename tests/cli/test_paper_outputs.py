"""Paper outputs (issue 14) and compare-curves statistics (issue 12 item 7), end to end."""

from __future__ import annotations

import hashlib
import re
import zlib

import numpy as np
import pandas as pd
import pytest
from PIL import Image
from support.takes import DATA, cut_take
from support.truth import TRAJ, cut_take_with_truth
from typer.testing import CliRunner

from phshape.cli import app

runner = CliRunner()
N = 40


def run(*args):
    return runner.invoke(app, [str(a) for a in args])


@pytest.fixture(scope="module")
def truth_take(tmp_path_factory):
    return cut_take_with_truth(TRAJ, tmp_path_factory.mktemp("truth") / "traj_truth", N)


@pytest.fixture(scope="module")
def compared(truth_take, tmp_path_factory):
    out = tmp_path_factory.mktemp("cmp") / "out"
    res = run("compare-curves", truth_take, "--out", out, "--quiet",
              "--figure-format", "png,svg,pdf", "--dpi", "80", "--animate")
    assert res.exit_code == 0, res.output
    return out


@pytest.mark.slow
def test_summary_keeps_its_columns_and_adds_the_fair_statistics(compared):
    s = pd.read_csv(compared / "summary.csv")
    old = ["curve", "n_postures", "min_mm", "max_mm", "mean_mm", "best_count", "best_pct",
           "time_per_posture_us", "n_no_solution"]
    new = ["n_common", "mean_common_mm", "median_mm", "std_mm", "p95_mm", "truth_mean_mm",
           "truth_max_mm"]
    assert list(s.columns[:len(old)]) == old
    assert set(new) <= set(s.columns)
    assert s["best_pct"].sum() == pytest.approx(100.0)
    assert s["best_count"].sum() == pytest.approx(s["n_common"].iloc[0])
    # hermite and bezier are the same cubic: they split their wins exactly
    by = s.set_index("curve")
    assert by.loc["hermite", "best_count"] == by.loc["bezier", "best_count"]
    # an independent recomputation of the common-posture mean from errors.csv
    e = pd.read_csv(compared / "errors.csv")
    pm = e.groupby(["curve", "frame"])["distance_mm"].mean().unstack(0)
    common = pm.dropna()
    assert len(common) == by["n_common"].iloc[0]
    for c in by.index:
        assert by.loc[c, "mean_common_mm"] == pytest.approx(common[c].mean())
        assert by.loc[c, "median_mm"] == pytest.approx(pm[c].dropna().median())


@pytest.mark.slow
def test_paired_csv_and_the_headline(compared):
    p = pd.read_csv(compared / "paired.csv")
    assert list(p.columns) == ["curve_a", "curve_b", "n", "mean_diff_mm", "median_diff_mm",
                               "wins_a", "wins_b", "ties", "wilcoxon_p"]
    hb = p[(p.curve_a == "hermite") & (p.curve_b == "bezier")].iloc[0]
    assert hb["ties"] == hb["n"] and hb["wilcoxon_p"] == 1.0
    assert ((p.wins_a + p.wins_b + p.ties) == p.n).all()
    md = (compared / "report.md").read_text()
    first = md.split("\n\n")[1]
    assert first.startswith("**") and "closest" in first
    # never "hermite ... vs ... for bezier" or the reverse
    assert not re.search(r"^\*\*(hermite|bezier) is closest.*for (hermite|bezier)", first)
    assert "Paired comparison" in md and "Wilcoxon" in md
    assert "common postures" in md and "share a posture equally" in md


@pytest.mark.slow
def test_truth_errors_match_an_independent_dense_sampling(truth_take, compared, tmp_path):
    te = pd.read_parquet(compared / "truth_errors.parquet")
    assert {"frame", "curve", "mean_mm", "max_mm"} <= set(te.columns)
    assert len(te) == N * 5
    # oracle: a dense backbone written by reconstruct (curve evaluation only, no closest-point
    # search) and point-to-segment distances of every true sample
    out = tmp_path / "rec"
    res = run("reconstruct", truth_take, "--curve", "hermite", "--samples", "4001", "--out", out,
              "--quiet")
    assert res.exit_code == 0, res.output
    bb = pd.read_parquet(out / "backbone.parquet")
    truth = pd.read_parquet(truth_take / "truth.parquet")
    mine = te[te.curve == "hermite"].set_index("frame")
    rec = pd.read_parquet(out / "truth_errors.parquet").set_index("frame")
    for f in sorted(bb.frame.unique())[::7]:
        poly = bb[bb.frame == f][["x", "y", "z"]].to_numpy()
        q = truth[truth.frame == f][["x", "y", "z"]].to_numpy(float)
        a, b = poly[:-1], poly[1:]
        ab = b - a
        t = np.clip(np.einsum("qsk,sk->qs", q[:, None] - a[None], ab) / (ab * ab).sum(1), 0, 1)
        d = np.linalg.norm(q[:, None] - (a[None] + t[..., None] * ab[None]), axis=2).min(1)
        assert mine.loc[f, "mean_mm"] == pytest.approx(d.mean(), abs=1e-3)
        assert mine.loc[f, "max_mm"] == pytest.approx(d.max(), abs=1e-3)
        assert rec.loc[f, "mean_mm"] == pytest.approx(d.mean(), abs=1e-3)
    s = pd.read_csv(compared / "summary.csv").set_index("curve")
    assert s.loc["hermite", "truth_mean_mm"] == pytest.approx(mine["mean_mm"].mean())


@pytest.mark.slow
def test_no_truth_means_no_truth_outputs(tmp_path):
    take = cut_take(DATA / "cbha_trajectory", tmp_path / "plain", 20)
    out = tmp_path / "o"
    assert run("compare-curves", take, "--out", out, "--quiet").exit_code == 0
    assert not (out / "truth_errors.parquet").exists()
    assert "truth_mean_mm" not in pd.read_csv(out / "summary.csv").columns
    assert "ground truth" not in (out / "report.md").read_text()
    assert not (out / "figures" / "truth_error_vs_h.png").exists()


@pytest.mark.parametrize("kind", ["shifted", "metres"])
def test_truth_in_another_frame_or_unit_is_refused(tmp_path, kind):
    take = cut_take_with_truth(TRAJ, tmp_path / kind, 10,
                               **({"shift_mm": 80.0} if kind == "shifted" else {"scale": 1e-3}))
    res = run("compare-curves", take, "--out", tmp_path / "o", "--quiet")
    assert res.exit_code == 3, res.output
    assert "truth.parquet" in res.output and "base frame" in res.output
    assert "Traceback" not in res.output and not (tmp_path / "o").exists()


@pytest.mark.slow
def test_tex_tables_and_the_provenance_block(compared, truth_take):
    tex = (compared / "summary.tex").read_text()
    assert r"\toprule" in tex and r"\midrule" in tex and r"\bottomrule" in tex
    assert "median" in tex and "p95" in tex and "hermite" in tex
    assert (compared / "paired.tex").exists()
    md = (compared / "report.md").read_text()
    prov = md[md.index("## Provenance"):]
    sha = hashlib.sha256((truth_take / "take.csv").read_bytes()).hexdigest()
    assert sha in prov and "command line" in prov and "compare-curves" in prov
    assert md.index("## Method") < md.index("## Provenance")
    assert "Farouki" in md and "thesis" in md


@pytest.mark.slow
def test_vector_figures_keep_text_as_text(compared):
    svg = (compared / "figures" / "error_per_posture.svg").read_text()
    assert "marker distance per posture" in svg and "<image" not in svg
    pdf = (compared / "figures" / "error_per_posture.pdf").read_bytes()
    streams = re.findall(rb"stream\r?\n(.*?)\r?\nendstream", pdf, re.S)
    content = b"".join(zlib.decompress(s) for s in streams if s[:1] == b"x")
    assert b"BT" in content and (b"Tj" in content or b"TJ" in content)
    assert b"/Subtype /Image" not in pdf
    assert (compared / "figures" / "error_per_posture.png").exists()


@pytest.mark.slow
def test_animation_gif_has_the_promised_frames_and_size(compared):
    gif = compared / "figures" / "animation.gif"
    assert gif.stat().st_size < 5_000_000
    with Image.open(gif) as im:
        assert im.n_frames == N
    assert "figures/animation.gif" in (compared / "report.md").read_text()
    assert "image/gif" in (compared / "report.html").read_text()


def test_bad_figure_format_is_exit_3(truth_take, tmp_path):
    res = run("compare-curves", truth_take, "--out", tmp_path / "o", "--figure-format", "png,jpg")
    assert res.exit_code == 3 and "jpg" in res.output and not (tmp_path / "o").exists()


@pytest.mark.slow
def test_reconstruct_measures_its_curve_like_compare_curves(truth_take, tmp_path):
    out = tmp_path / "r"
    assert run("reconstruct", truth_take, "--out", out, "--quiet").exit_code == 0
    s = pd.read_csv(out / "summary.csv")
    assert s.curve.tolist() == ["quintic-ph"]
    assert {"mean_mm", "median_mm", "std_mm", "p95_mm", "n_common", "truth_mean_mm"} <= set(s.columns)
    e = pd.read_csv(out / "errors.csv")
    assert list(e.columns) == ["frame", "curve", "level", "distance_mm", "status"]
    assert s.mean_mm.iloc[0] == pytest.approx(
        e.groupby("frame")["distance_mm"].mean().dropna().mean())
    assert (out / "summary.tex").exists() and (out / "truth_errors.parquet").exists()
    md = (out / "report.md").read_text()
    assert md.split("\n\n")[1].startswith("**") and "## Provenance" in md


@pytest.mark.slow
def test_several_takes_write_a_combined_index(truth_take, tmp_path):
    other = cut_take(DATA / "cbha_trajectory", tmp_path / "other", 15)
    for cmd in ("compare-curves", "reconstruct"):
        out = tmp_path / cmd
        res = run(cmd, truth_take, other, "--out", out, "--quiet")
        assert res.exit_code == 0, res.output
        idx = (out / "index.html").read_text()
        assert "traj_truth/report.html" in idx and "other/report.html" in idx
        assert (out / "report.md").exists() and (out / "summary.csv").exists()
