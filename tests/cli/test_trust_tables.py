"""Issue 22 item 7: every lengths table belongs to its take."""

from __future__ import annotations

import csv
import shutil
from pathlib import Path

import numpy as np
import pytest
from support.takes import DATA, cut_take
from typer.testing import CliRunner

from phshape.cli import app
from phshape.errors import InputError
from phshape.pipeline.common import LENGTHS_MISS_SHARE, check_lengths_cover, load_config_for
from phshape.take.poses import LengthsRows

runner = CliRunner()


@pytest.fixture(scope="module")
def two_takes(tmp_path_factory) -> tuple[Path, Path]:
    """20 frames of the trajectory and of the workspace, each with its config and lengths."""
    root = tmp_path_factory.mktemp("tables")
    return (cut_take(DATA / "cbha_trajectory", root / "traj", 20),
            cut_take(DATA / "cbha_workspace", root / "ws", 20))


def _fk_arc(take: Path, out: Path, *extra: str) -> dict:
    res = runner.invoke(app, ["fk", str(take), "--methods", "arc", "--out", str(out), "--quiet",
                              *extra])
    assert res.exit_code == 0, res.output
    with open(out / "summary.csv", newline="") as fh:
        return {r["method"]: float(r["mean_err_mm"]) for r in csv.DictReader(fh)}


def test_a_config_of_another_folder_joins_the_lengths_beside_the_take(two_takes, tmp_path):
    traj, ws = two_takes
    own = _fk_arc(traj, tmp_path / "own")
    foreign = _fk_arc(traj, tmp_path / "foreign", "--config", str(ws / "config.toml"))
    # the two tables differ (different takes): the workspace's would give another error
    a = np.loadtxt(traj / "lengths.csv", delimiter=",", skiprows=1)
    b = np.loadtxt(ws / "lengths.csv", delimiter=",", skiprows=1)
    assert np.max(np.abs(a[:20, 1:] - b[:20, 1:])) > 10.0
    assert foreign["arc"] == pytest.approx(own["arc"], rel=1e-12)


def test_one_config_for_several_takes_gives_each_its_own_table(two_takes):
    traj, ws = two_takes
    for take in (traj, ws):
        cfg = load_config_for(ws / "config.toml", take / "take.csv")
        assert cfg.lengths.file == take / "lengths.csv"


def test_a_foreign_config_without_a_table_beside_the_take_stops(two_takes, tmp_path):
    traj, ws = two_takes
    alone = tmp_path / "alone"
    alone.mkdir()
    shutil.copy(traj / "take.csv", alone / "take.csv")
    for cmd in ("fk", "ik"):
        res = runner.invoke(app, [cmd, str(alone), "--config", str(ws / "config.toml"), "--out",
                                  str(tmp_path / f"out-{cmd}"), "--quiet"])
        assert res.exit_code == 3, res.output
        assert str(alone / "take.csv") in res.stderr and str(ws / "lengths.csv") in res.stderr
        assert "no lengths.csv" in res.stderr and "--lengths FILE" in res.stderr
        assert not (tmp_path / f"out-{cmd}").exists()


def _table_without(src: Path, dst: Path, keep: int) -> Path:
    """The header and the first ``keep`` rows of the lengths table ``src``."""
    lines = src.read_text().splitlines()
    dst.write_text("\n".join(lines[: 1 + keep]) + "\n")
    return dst


def test_the_share_of_posed_frames_a_table_may_miss():
    table = LengthsRows(np.arange(100), np.ones((100, 6)), 3, "t.csv")
    frames = np.arange(200)
    posed = np.zeros(200, bool)
    posed[:105] = True                       # 5 of 105 posed frames without a row: allowed
    check_lengths_cover(Path("x.csv"), table, frames, posed)
    posed[:106] = True                       # 6 of 106 (5.7 %): not this take's table
    with pytest.raises(InputError, match=r"x.csv: the lengths table t.csv has no row for 6 of "
                       r"the take's 106 frames with a pose \(5.7 %; at most 5 % may miss\): the "
                       r"table \(100 rows, frames 0..99\) does not belong to this take "
                       r"\(frames 0..105\)"):
        check_lengths_cover(Path("x.csv"), table, frames, posed)
    # frames without a pose do not count
    check_lengths_cover(Path("x.csv"), table, frames, frames < 100)


@pytest.mark.slow
def test_a_table_missing_more_than_the_share_of_posed_frames_stops_with_the_numbers(two_takes,
                                                                                    tmp_path):
    traj, _ = two_takes
    assert LENGTHS_MISS_SHARE == 0.05
    half = _table_without(traj / "lengths.csv", tmp_path / "half.csv", 10)
    res = runner.invoke(app, ["fk", str(traj), "--lengths", str(half), "--methods", "arc",
                              "--out", str(tmp_path / "o"), "--quiet"])
    assert res.exit_code == 3, res.output
    assert "has no row for 10 of the take's 20 frames with a pose (50.0 %; at most 5 %" in res.stderr
    assert str(half) in res.stderr and "frames 0..9" in res.stderr
    # one frame of 20 (5 %) is within the share: the run goes on
    one = _table_without(traj / "lengths.csv", tmp_path / "one.csv", 19)
    res = runner.invoke(app, ["fk", str(traj), "--lengths", str(one), "--methods", "arc",
                              "--out", str(tmp_path / "o1"), "--quiet"])
    assert res.exit_code == 0, res.output
