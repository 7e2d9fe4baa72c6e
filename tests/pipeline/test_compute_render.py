"""Compute, then render (issue 23): a use case's compute step writes nothing but its scratch;
rendering the computed take gives the command's files."""

from __future__ import annotations

from pathlib import Path

import pandas as pd
import pytest
from support.takes import DATA, cut_take
from typer.testing import CliRunner

from phshape.cli import app
from phshape.pipeline import reconstruct, reconstruct_report
from phshape.pipeline.common import CurveOptions


def _files(folder: Path) -> set[str]:
    return {str(p.relative_to(folder)) for p in folder.rglob("*") if p.is_file()}


@pytest.mark.slow   # two reconstruct runs with their figures
def test_reconstruct_computes_into_its_scratch_only_and_renders_the_commands_tables(tmp_path):
    take = cut_take(DATA / "cbha_trajectory", tmp_path / "t", 50)
    before = _files(tmp_path)
    scratch = tmp_path / "scratch"
    res = reconstruct.compute_take(take / "take.csv", "t", None, "hermite", CurveOptions(),
                                   scratch)
    assert _files(tmp_path) - before == {f"scratch/{f}" for f in _files(scratch)}
    assert res.counts["total"] == 50 and res.n_frames == 50 and res.summary
    out = tmp_path / "out"
    out.mkdir()
    reconstruct_report.write_take(res, out)
    assert {"shapes.parquet", "backbone.parquet", "errors.parquet", "summary.csv",
            "manifest.json", "report.md"} <= _files(out)
    ref = tmp_path / "ref"
    cli = CliRunner().invoke(app, ["reconstruct", str(take), "--curve", "hermite", "--out",
                                   str(ref), "--quiet"])
    assert cli.exit_code == 0, cli.output
    for name in ("shapes.parquet", "errors.parquet"):
        pd.testing.assert_frame_equal(pd.read_parquet(out / name), pd.read_parquet(ref / name))
    got, want = pd.read_csv(out / "summary.csv"), pd.read_csv(ref / "summary.csv")
    pd.testing.assert_frame_equal(got.drop(columns="time_per_posture_us"),
                                  want.drop(columns="time_per_posture_us"))
