"""One warning path (issue 22 item 5): every warning reaches the manifest, the report, stderr
(once) and --strict, whether the library logs it, raises it with warnings.warn, or the run
records it."""

from __future__ import annotations

import json
import logging
import re
import shutil
import warnings
from pathlib import Path

import pytest
from support.takes import DATA, cut_take
from typer.testing import CliRunner

from phshape.cli import app
from phshape.errors import DataWarning, InputError
from phshape.pipeline.run import Run, collect, note_warning

runner = CliRunner()
N = 24


def _take(dst: Path, **kw) -> Path:
    """N frames of the bundled trajectory, the header's frame counts saying N (no warning)."""
    take = cut_take(DATA / "cbha_trajectory", dst, N, **kw)
    text = (take / "take.csv").read_text(encoding="utf-8")
    text = text.replace("Total Frames in Take,300,Total Exported Frames,300",
                        f"Total Frames in Take,{N},Total Exported Frames,{N}", 1)
    (take / "take.csv").write_text(text, encoding="utf-8")
    return take


def _rows(take: Path) -> tuple[list[str], list[str]]:
    lines = (take / "take.csv").read_text(encoding="utf-8").splitlines(keepends=True)
    k = next(i for i, ln in enumerate(lines) if ln.startswith("Frame,")) + 1
    return lines[:k], lines[k:]


def _write_rows(take: Path, header: list[str], rows: list[str]) -> None:
    (take / "take.csv").write_text("".join(header + rows), encoding="utf-8")


def _repeated_frame(take: Path) -> None:
    header, rows = _rows(take)
    _write_rows(take, header, rows[:10] + [rows[9]] + rows[10:-1])


def _time_off(take: Path) -> None:
    header, rows = _rows(take)
    cells = rows[5].split(",")
    cells[1] = f"{float(cells[1]) + 0.5:.6f}"
    rows[5] = ",".join(cells)
    _write_rows(take, header, rows)


def _short_lengths(take: Path) -> None:
    lines = (take / "lengths.csv").read_text().splitlines(keepends=True)
    (take / "lengths.csv").write_text("".join(lines[:N - 5]))


CASES = {
    "frame numbers not increasing": (dict(), _repeated_frame, r"frame numbers"),
    "frames without a base/tip pose": (dict(blank_tip_rows=(3, 4)), None,
                                       r"2 of \d+ frames have no base/tip pose"),
    "lengths-table mismatch": (dict(), _short_lengths, r"frames have no row in the lengths table"),
    "Time differs from Frame/Rate": (dict(), _time_off,
                                     r"Time \(Seconds\) differs from Frame / Export Frame Rate"),
}


@pytest.fixture(scope="module", params=list(CASES))
def case(request, tmp_path_factory):
    kw, edit, pattern = CASES[request.param]
    take = _take(tmp_path_factory.mktemp("warn") / "take", **kw)
    if edit is not None:
        edit(take)
    return take, pattern


def _compare(take: Path, out: Path, *extra: str):
    return runner.invoke(app, ["compare-curves", str(take), "--curves", "hermite", "--out",
                               str(out), "--quiet", *extra])


def test_the_warning_reaches_manifest_report_and_stderr_once(case, tmp_path):
    take, pattern = case
    res = _compare(take, tmp_path / "out")
    assert res.exit_code == 0, res.output
    manifest = json.loads((tmp_path / "out" / "manifest.json").read_text())
    assert any(re.search(pattern, w) for w in manifest["warnings"]), manifest["warnings"]
    lines = [ln for ln in res.stderr.splitlines() if re.search(pattern, ln)]
    assert len(lines) == 1 and lines[0].startswith("phshape: warning: "), res.stderr
    report = (tmp_path / "out" / "report.md").read_text()
    assert "## Warnings" in report and re.search(pattern, report)


def test_strict_makes_the_warning_an_error(case, tmp_path):
    take, pattern = case
    res = _compare(take, tmp_path / "out", "--strict")
    assert res.exit_code == 3, res.output
    assert re.search(pattern, res.stderr) and "--strict" in res.stderr
    assert not (tmp_path / "out").exists()


def test_a_clean_take_has_no_warning(tmp_path):
    take = _take(tmp_path / "take")
    res = _compare(take, tmp_path / "out", "--strict")
    assert res.exit_code == 0, res.stderr
    assert json.loads((tmp_path / "out" / "manifest.json").read_text())["warnings"] == []


def test_the_run_routes_raised_logged_and_recorded_warnings_through_warn():
    run = Run()
    with run.scope(), run.take():
        logging.getLogger("phshape.io.motive").warning("logged %d", 1)
        note_warning("recorded")
        warnings.warn("raised", RuntimeWarning, stacklevel=1)
        warnings.warn("raised", RuntimeWarning, stacklevel=1)
        assert run.current_warnings() == ["logged 1", "recorded",
                                          "RuntimeWarning: raised (2 times)"]
    assert run.warnings == ["logged 1", "recorded", "RuntimeWarning: raised (2 times)"]
    strict = Run(strict=True)
    with pytest.raises(InputError, match="logged 2 .--strict"), strict.scope(), strict.take():
        logging.getLogger("phshape.take.poses").warning("logged 2")


def test_collect_takes_warnings_from_the_innermost_block_only():
    with collect() as outer:
        with collect() as inner:
            logging.getLogger("phshape").warning("inner")
            warnings.warn("inner", DataWarning, stacklevel=1)
        logging.getLogger("phshape").warning("outer")
    assert inner.messages() == ["inner"]
    assert outer.messages() == ["outer"]


@pytest.mark.slow
def test_a_warning_in_a_worker_process_comes_back_as_data(tmp_path):
    src = _take(tmp_path / "a", blank_tip_rows=(2,))
    shutil.copytree(src, tmp_path / "b")
    res = runner.invoke(app, ["compare-curves", str(tmp_path / "a"), str(tmp_path / "b"),
                              "--curves", "hermite", "--out", str(tmp_path / "out"), "--quiet",
                              "--jobs", "2"])
    assert res.exit_code == 0, res.output
    manifest = json.loads((tmp_path / "out" / "a" / "manifest.json").read_text())
    assert any("1 of 24 frames have no base/tip pose" in w for w in manifest["warnings"])
    res = runner.invoke(app, ["compare-curves", str(tmp_path / "a"), str(tmp_path / "b"),
                              "--curves", "hermite", "--out", str(tmp_path / "out2"), "--quiet",
                              "--jobs", "2", "--strict"])
    assert res.exit_code == 3 and "base/tip pose" in res.stderr


def test_inspect_json_lists_the_readers_warnings(tmp_path):
    take = _take(tmp_path / "take")
    _repeated_frame(take)
    _time_off(take)
    res = runner.invoke(app, ["inspect", str(take / "take.csv"), "--json"])
    assert res.exit_code == 0, res.output
    found = json.loads(res.stdout)["warnings"]
    assert any("frame numbers" in w for w in found), found
    res = runner.invoke(app, ["inspect", str(take / "take.csv"), "--json", "--config",
                              str(take / "config.toml")])
    found = json.loads(res.stdout)["warnings"]
    assert any("Time (Seconds) differs" in w for w in found), found


def test_a_run_wide_warning_is_in_the_manifest_written_before_the_run_ends(tmp_path):
    run = Run(command="test")
    with run.scope(), run.folder(tmp_path / "out"):
        note_warning("a run-wide note")
        logging.getLogger("phshape.pipeline").warning("a run-wide log line")
    data = json.loads((tmp_path / "out" / "manifest.json").read_text())
    assert data["warnings"] == ["a run-wide log line", "a run-wide note"]
    assert run.warnings == ["a run-wide log line", "a run-wide note"]


def test_inspect_strict_fails_on_the_readers_warnings(tmp_path):
    take = _take(tmp_path / "take")
    _repeated_frame(take)
    assert runner.invoke(app, ["inspect", str(take / "take.csv"), "--json"]).exit_code == 0
    res = runner.invoke(app, ["inspect", str(take / "take.csv"), "--json", "--strict"])
    assert res.exit_code == 3 and "frame numbers" in res.stderr


def test_the_api_returns_the_runs_warnings_and_prints_nothing(tmp_path, capsys):
    import phshape

    take = _take(tmp_path / "take", blank_tip_rows=(3,))
    cmp = phshape.compare_curves(take, curves="hermite")
    assert any("1 of 24 frames have no base/tip pose" in w for w in cmp.warnings), cmp.warnings
    assert capsys.readouterr().err == ""
