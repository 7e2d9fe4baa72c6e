"""``phshape ik`` in chunks of frames (issue 16): the outputs equal a one-chunk run, file by file.

Every method that runs in chunks solves each frame on its own (ph, pcc-nr with the straight
start). Equal means: the same rows, columns, dtypes, strings, statuses and iteration counts, and
the same floats except in their last bits: a frame's round-off depends on the batch it is solved
in (seen: ph's lengths differ by <= 1e-13 relative), and pcc-nr's damped Newton, which stops once
a step moves less than ``step_tol`` = 1e-7 mm, carries such a difference into its last step
(seen: <= 1.2e-8 mm). So floats agree to 1e-13 relative or to ATOL_MM = 1e-7 mm (pcc-nr's
step tolerance), which is 5 orders below the 0.2 mm potentiometer noise. ``fk``'s ph6 (least
squares over six lengths) stops where no step lowers the residual, its noise floor: its rows may
differ by more (seen: <= 1.3e-6 mm), so they are held to ATOL_PH6_MM = 1e-5 mm.
"""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest
from support.chunking import ATOL_MM, BATCH, run_quiet, same_frame
from support.takes import DATA, ROOT, cut_take
from typer.testing import CliRunner

from phshape.cli import app
from phshape.pipeline import common, measures
from phshape.pipeline import fk as fk_use_case
from phshape.plot import compare as pc
from phshape.plot import kinematics as pk

runner = CliRunner()
#: Lines of report.md that hold timings (the method rows of the error table) or the run's date.
TIMED = ("µs", " s (", "| ph |", "| pcc-nr |", "| arc |", "| ph6 |", "| ph-traj |", "- date:",
         "- command line:")
#: Chunks rounded to this many frames (production: 1024), so that a short take is several chunks.
METHODS = "ph,pcc-nr"
ATOL_PH6_MM = 1e-5


def _report_lines(path) -> list[str]:
    return [ln for ln in path.read_text().splitlines() if not any(t in ln for t in TIMED)]


@pytest.mark.slow
def test_ik_in_chunks_equals_one_chunk(long_take, tmp_path, small_batches):
    one, many = tmp_path / "one", tmp_path / "many"
    run_quiet("ik", long_take, "--methods", METHODS, "--out", one)
    run_quiet("ik", long_take, "--methods", METHODS, "--out", many, "--chunk-frames", 100)
    ref = json.loads((one / "manifest.json").read_text())
    man = json.loads((many / "manifest.json").read_text())
    assert ref["options"]["chunk_frames"] == measures.DEFAULT_CHUNK_FRAMES
    assert man["options"]["chunk_frames"] == BATCH
    assert man["frames"]["with_pose"] > 3 * BATCH  # four chunks
    assert man["frames"] == ref["frames"]
    a, b = one / "lengths.parquet", many / "lengths.parquet"
    assert pq.read_schema(a).equals(pq.read_schema(b), check_metadata=True)
    ta, tb = pd.read_parquet(a), pd.read_parquet(b)
    assert ta["time_us"].isna().tolist() == tb["time_us"].isna().tolist()  # a timing: NaN alike
    same_frame(ta.drop(columns=["time_us"]), tb.drop(columns=["time_us"]), "lengths.parquet")
    # method-major row groups, one per chunk of frames and row kind (the methods, the measurement)
    n_chunks = -(-man["frames"]["with_pose"] // BATCH)
    assert pq.ParquetFile(b).metadata.num_row_groups == 3 * n_chunks
    assert pq.ParquetFile(a).metadata.num_row_groups == 3
    assert list(dict.fromkeys(tb["method"])) == ["ph", "pcc-nr", "measured"]
    for name in ("summary.csv",):
        same_frame(pd.read_csv(one / name).drop(columns=["time_per_sample_us"]),
                    pd.read_csv(many / name).drop(columns=["time_per_sample_us"]), name)
    for png in sorted((one / "figures").glob("*.png")):
        assert png.read_bytes() == (many / "figures" / png.name).read_bytes(), png.name
    assert _report_lines(one / "report.md") == _report_lines(many / "report.md")


@pytest.mark.slow
def test_fk_in_chunks_equals_one_chunk(long_take, tmp_path, small_batches):
    """ph and arc run chunk by chunk, ph-traj on the whole take: every table alike."""
    one, many = tmp_path / "one", tmp_path / "many"
    meth = "ph,arc,ph6,ph-traj"
    run_quiet("fk", long_take, "--methods", meth, "--out", one)
    run_quiet("fk", long_take, "--methods", meth, "--out", many, "--chunk-frames", 100)
    assert json.loads((one / "manifest.json").read_text())["options"]["chunk_frames"] \
        == measures.DEFAULT_CHUNK_FRAMES
    man = json.loads((many / "manifest.json").read_text())
    assert man["options"]["chunk_frames"] == BATCH and man["frames"]["with_input"] > 3 * BATCH
    a, b = one / "tips.parquet", many / "tips.parquet"
    assert pq.read_schema(a).equals(pq.read_schema(b), check_metadata=True)
    ta, tb = pd.read_parquet(a), pd.read_parquet(b)
    assert ta["time_us"].isna().tolist() == tb["time_us"].isna().tolist()
    assert ta["method"].tolist() == tb["method"].tolist()
    sa = pd.read_csv(one / "summary.csv").drop(columns=["time_per_sample_us"])
    sb = pd.read_csv(many / "summary.csv").drop(columns=["time_per_sample_us"])
    for m in [*meth.split(","), "tracked"]:
        tol = ATOL_PH6_MM if m == "ph6" else ATOL_MM
        same_frame(ta[ta.method == m].drop(columns=["time_us"]).reset_index(drop=True),
                    tb[tb.method == m].drop(columns=["time_us"]).reset_index(drop=True),
                    f"tips.parquet {m}", tol)
        if m != "tracked":
            same_frame(sa[sa.method == m], sb[sb.method == m], f"summary {m}", tol)
    assert _report_lines(one / "report.md") == _report_lines(many / "report.md")


@pytest.fixture()
def tdcr_take(tmp_path, monkeypatch):
    """120 frames of the bundled three-section take, in chunks of 32 frames with a pose."""
    monkeypatch.setattr(common, "CHUNK_FRAMES", 32)
    monkeypatch.setattr(measures, "CHUNK_FRAMES", 32)
    return cut_take(DATA / "tdcr3x4_trajectory", tmp_path / "tdcr", 120)


@pytest.mark.slow
@pytest.mark.parametrize(("kind", "methods", "table"), [("ik", "ph,pcc-nr", "lengths.parquet"),
                                                        ("fk", "arc", "tips.parquet")])
def test_n_section_ik_and_fk_in_chunks_equal_one_chunk(tdcr_take, tmp_path, kind, methods,
                                                       table):
    one, many = tmp_path / "one", tmp_path / "many"
    args = (kind, tdcr_take, "--config", ROOT / "configs" / "tdcr3x4.toml", "--lengths",
            tdcr_take / "lengths.csv", "--methods", methods)
    run_quiet(*args, "--out", one)
    run_quiet(*args, "--out", many, "--chunk-frames", 20)
    man = json.loads((many / "manifest.json").read_text())
    assert man["options"]["chunk_frames"] == 32
    n_in = man["frames"]["with_pose" if kind == "ik" else "with_input"]
    assert n_in > 3 * 32  # four chunks
    a, b = one / table, many / table
    assert pq.read_schema(a).equals(pq.read_schema(b), check_metadata=True)
    ta, tb = pd.read_parquet(a), pd.read_parquet(b)
    assert ta["time_us"].isna().tolist() == tb["time_us"].isna().tolist()
    same_frame(ta.drop(columns=["time_us"]), tb.drop(columns=["time_us"]), table)
    rows = [*methods.split(","), "measured" if kind == "ik" else "tracked"]
    assert list(dict.fromkeys(tb["method"])) == rows
    groups = pq.ParquetFile(b).metadata.num_row_groups
    assert groups == (len(rows) * -(-n_in // 32) if kind == "ik" else len(rows))
    for name in ("summary.csv", "summary_truth.csv"):
        if (one / name).exists():
            same_frame(pd.read_csv(one / name).drop(columns=["time_per_sample_us"]),
                       pd.read_csv(many / name).drop(columns=["time_per_sample_us"]), name)
    assert _report_lines(one / "report.md") == _report_lines(many / "report.md")


def test_bad_chunk_frames_is_a_usage_error(long_take, tmp_path):
    res = runner.invoke(app, ["ik", str(long_take), "--out", str(tmp_path / "o"),
                              "--chunk-frames", "0", "--quiet"])
    assert res.exit_code == 2, res.output
    assert not (tmp_path / "o").exists()


def test_long_length_lines_are_drawn_from_their_envelope(monkeypatch, tmp_path):
    """Above LINE_POINTS frames each line keeps every bin's min and max, from a few points."""
    figs = []
    monkeypatch.setattr(pk, "save", lambda fig, path, options=None: figs.append(fig) or path)
    rng = np.random.default_rng(3)
    n = pc.LINE_POINTS + 5_001
    t = np.arange(n) / 120.0
    meas = 300 + np.cumsum(rng.normal(0, 0.1, (n, 6)), axis=0)
    meas[n // 3, 0] = 400.0                     # a spike the envelope must keep
    est = {"ph": meas + rng.normal(0, 1, (n, 6))}
    est["ph"][1000:1200, 0] = np.nan            # a gap the drawn line must keep
    pk.lengths_over_take(tmp_path / "x.png", t, est, meas, [0, 1, 2], "L")
    ax = figs[0].axes[0]
    lines = {ln.get_label(): ln for ln in ax.lines}
    for label, y in (("ph", est["ph"][:, 0]), ("measured", meas[:, 0])):
        drawn = np.asarray(lines[label].get_ydata(), dtype=float)
        assert drawn.size <= 3 * pc.LINE_BINS + 3
        assert np.nanmax(drawn) == np.nanmax(y) and np.nanmin(drawn) == np.nanmin(y)
    assert np.isnan(np.asarray(lines["ph"].get_ydata(), dtype=float)).any()
    # short takes: every point
    figs.clear()
    pk.lengths_over_take(tmp_path / "x.png", t[:500], {"ph": est["ph"][:500]}, meas[:500],
                         [0, 1, 2], "L")
    assert len(figs[0].axes[0].lines[0].get_ydata()) == 500


def test_fk_figures_of_a_long_take_draw_evenly_spread_frames(long_take, tmp_path, monkeypatch):
    """Above FIGURE_FRAMES frames the fk figures get that many frames, first and last kept."""
    drawn = {}
    monkeypatch.setattr(fk_use_case, "FIGURE_FRAMES", 50)
    real = pk.fk_errors
    monkeypatch.setattr(pk, "fk_errors", lambda path, t, ref, tips, **kw: drawn.update(
        t=t, ref=ref, tips=tips) or real(path, t, ref, tips, **kw))
    run_quiet("fk", long_take, "--methods", "arc", "--out", tmp_path / "o")
    tips = pd.read_parquet(tmp_path / "o" / "tips.parquet").query("method == 'arc'")
    n = len(tips)
    assert n == 460 and drawn["t"].size == 50 and drawn["tips"]["arc"].shape == (50, 3)
    assert drawn["t"][0] == 0.0 and drawn["t"][-1] == pytest.approx((n - 1) / 120.0)
    rows = np.round(drawn["t"] * 120.0).astype(int)
    np.testing.assert_array_equal(drawn["tips"]["arc"], tips[["x", "y", "z"]].to_numpy()[rows])
