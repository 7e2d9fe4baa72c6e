"""phshape.compare_curves computes in memory (issue 23): no file is written, and its tables are
the ones ``phshape compare-curves`` writes."""

from __future__ import annotations

import builtins
import os
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from support.takes import DATA, cut_take
from typer.testing import CliRunner

import phshape.api as api
from phshape.cli import app


@pytest.fixture(scope="module")
def take(tmp_path_factory):
    return cut_take(DATA / "cbha_trajectory", tmp_path_factory.mktemp("api") / "t", 60)


def _tree(folder: Path) -> dict:
    return {str(p.relative_to(folder)): p.stat().st_mtime_ns
            for p in sorted(folder.rglob("*"))}


def test_compare_curves_writes_no_file(take, tmp_path, monkeypatch):
    work = tmp_path / "cwd"
    work.mkdir()
    monkeypatch.chdir(work)
    monkeypatch.setenv("TMPDIR", str(work))
    monkeypatch.setattr("tempfile.tempdir", None)
    writes = []
    real_open = builtins.open

    def guarded_open(file, mode="r", *a, **k):
        if any(c in mode for c in "wax+"):
            writes.append(str(file))
        return real_open(file, mode, *a, **k)

    def refuse(name):
        def f(*a, **k):
            writes.append(f"{name}{a[:1]}")
            raise AssertionError(f"{name} called by the API")
        return f

    monkeypatch.setattr(builtins, "open", guarded_open)
    for name in ("replace", "rename", "mkdir", "makedirs"):
        monkeypatch.setattr(os, name, refuse(f"os.{name}"))
    before_take, before_work = _tree(take), _tree(work)
    cmp = api.compare_curves(take, curves="hermite,arc,quintic-ph")
    assert not writes
    assert _tree(take) == before_take and _tree(work) == before_work == {}
    assert list(cmp.summary["curve"]) == ["hermite", "arc", "quintic-ph"]
    assert cmp.result.store.folder is None and cmp.result.n_frames == 60


def test_the_api_tables_are_the_ones_the_command_writes(take, tmp_path):
    cmp = api.compare_curves(take, curves="hermite,arc,quintic-ph")
    out = tmp_path / "o"
    res = CliRunner().invoke(app, ["compare-curves", str(take), "--curves",
                                   "hermite,arc,quintic-ph", "--out", str(out), "--quiet"])
    assert res.exit_code == 0, res.output
    want = {"errors": pd.read_parquet(out / "errors.parquet"),
            "summary": pd.read_csv(out / "summary.csv"),
            "summary_levels": pd.read_csv(out / "summary_levels.csv"),
            "paired": pd.read_csv(out / "paired.csv")}
    for name, ref in want.items():
        got = getattr(cmp, name)
        assert list(got.columns) == list(ref.columns), name
        assert len(got) == len(ref), name
        for col in ref.columns:
            if col == "time_per_posture_us":      # wall time of the curve builds
                assert np.all(np.isfinite(got[col])), name
                continue
            a, b = got[col].to_numpy(), ref[col].to_numpy()
            if ref[col].dtype.kind in "fi" and got[col].dtype.kind in "fi":
                # the CSV files hold the floats' repr: equal values
                np.testing.assert_allclose(a.astype(float), b.astype(float), rtol=1e-15,
                                           atol=0, equal_nan=True, err_msg=f"{name}.{col}")
            else:
                assert [str(x) for x in a] == [str(x) for x in b], f"{name}.{col}"
    assert cmp.headline in (out / "report.md").read_text()
