"""--scheduler: compare-curves on a Dask cluster (LocalCluster on 127.0.0.1) gives the outputs
of --jobs 1, for several takes (one task per take) and for one take (its curve chunks as tasks).
Without Dask the message says how to install it."""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

import pytest
from support.compare_outputs import same_csv, same_table
from typer.testing import CliRunner

from phshape.cli import app

runner = CliRunner()


def _compare(takes: list[Path], out: Path, *extra: str):
    return runner.invoke(app, ["compare-curves", *map(str, takes), "--curves",
                               "hermite,cubic-ph,quintic-ph", "--out", str(out), "--quiet",
                               *extra])


def _same_values(one: Path, other: Path) -> None:
    """The tables with values compared at rtol 1e-13 (support.compare_outputs)."""
    same_table(one / "errors.parquet", other / "errors.parquet")
    for name in ("errors.csv", "summary_levels.csv", "paired.csv"):
        same_csv(one / name, other / name)
    same_csv(one / "summary.csv", other / "summary.csv", drop=("time_per_posture_us",))
    a = json.loads((one / "manifest.json").read_text())
    b = json.loads((other / "manifest.json").read_text())
    assert a["frames"] == b["frames"]


def test_without_dask_the_message_says_how_to_install_it(small_take, tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "dask.distributed", None)
    res = _compare([small_take], tmp_path / "out", "--scheduler", "tcp://127.0.0.1:9")
    assert res.exit_code == 3, res.output
    assert "pip install 'phshape[cluster]'" in res.stderr
    assert not (tmp_path / "out").exists()


@pytest.fixture(scope="module")
def cluster():
    distributed = pytest.importorskip("dask.distributed", reason="the cluster extra: pip "
                                      "install 'phshape[cluster]'")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  host="127.0.0.1", dashboard_address=None) as lc:
        yield lc.scheduler_address


@pytest.mark.slow
def test_a_bad_scheduler_address_is_one_line(small_take, tmp_path):
    pytest.importorskip("dask.distributed", reason="the cluster extra")
    res = _compare([small_take], tmp_path / "out", "--scheduler", "tcp://127.0.0.1:9")
    assert res.exit_code == 3 and "cannot connect to the Dask scheduler" in res.stderr


@pytest.mark.slow
def test_takes_on_a_dask_cluster_equal_jobs_1(small_take, gappy_take, tmp_path, cluster):
    takes = [small_take, gappy_take]
    assert _compare(takes, tmp_path / "one").exit_code == 0
    res = _compare(takes, tmp_path / "dask", "--scheduler", cluster)
    assert res.exit_code == 0, res.output
    for name in ("traj40", "gappy"):
        _same_values(tmp_path / "one" / name, tmp_path / "dask" / name)
    same_csv(tmp_path / "one" / "summary.csv", tmp_path / "dask" / "summary.csv",
             drop=("time_per_posture_us",))
    # the warnings came back from the workers as data (the gappy take's missing tips)
    man = json.loads((tmp_path / "dask" / "gappy" / "manifest.json").read_text())
    assert any("have no base/tip pose" in w for w in man["warnings"])


@pytest.mark.slow
def test_one_takes_chunks_on_a_dask_cluster_equal_jobs_1(long_take, small_batches, tmp_path,
                                                         cluster):
    assert _compare([long_take], tmp_path / "one").exit_code == 0
    res = _compare([long_take], tmp_path / "dask", "--scheduler", cluster)
    assert res.exit_code == 0, res.output
    _same_values(tmp_path / "one", tmp_path / "dask")
    shutil.rmtree(tmp_path / "one")
