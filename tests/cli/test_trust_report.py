"""Issue 22 item 9: reports show paths as given and a collapsed resolved config; config errors
name the config as given."""

from __future__ import annotations

import json
import os
import re
from pathlib import Path

import pytest
from support.takes import DATA, cut_take
from typer.testing import CliRunner

from phshape.cli import app

runner = CliRunner()
ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture()
def here(tmp_path, monkeypatch) -> Path:
    """A working folder holding ``take/`` (12 frames, config and lengths beside it)."""
    cut_take(DATA / "cbha_trajectory", tmp_path / "take", 12)
    monkeypatch.chdir(tmp_path)
    return tmp_path


@pytest.fixture(scope="module")
def compared(tmp_path_factory) -> Path:
    """``compare-curves take --out run`` run from the folder holding ``take/`` (relative paths)."""
    root = tmp_path_factory.mktemp("rel")
    cut_take(DATA / "cbha_trajectory", root / "take", 12)
    cwd = os.getcwd()
    os.chdir(root)
    try:
        res = runner.invoke(app, ["compare-curves", "take", "--out", "run", "--curves", "hermite",
                                  "--quiet"])
    finally:
        os.chdir(cwd)
    assert res.exit_code == 0, res.output
    return root


def _absolute_paths(text: str, here: Path) -> list[str]:
    return [p for p in (str(here), str(ROOT), str(Path.home()) + "/") if p in text]


def _check_paths(here: Path) -> None:
    for name in ("report.md", "report.html", "manifest.json"):
        text = (here / "run" / name).read_text(encoding="utf-8")
        assert not _absolute_paths(text, here), (name, _absolute_paths(text, here))
    manifest = json.loads((here / "run" / "manifest.json").read_text())
    assert manifest["config"]["path"] == str(Path("take") / "config.toml")
    assert manifest["config"]["resolved"]["lengths"]["file"] == str(Path("take") / "lengths.csv")


def test_compare_report_and_manifest_show_paths_as_given(compared):
    _check_paths(compared)


@pytest.mark.slow
def test_fk_report_and_manifest_show_paths_as_given(here):
    res = runner.invoke(app, ["fk", "take", "--out", "run", "--methods", "arc", "--quiet"])
    assert res.exit_code == 0, res.output
    _check_paths(here)


def test_the_resolved_config_is_collapsed(compared):
    here = compared
    manifest = json.loads((here / "run" / "manifest.json").read_text())
    resolved = json.dumps(manifest["config"]["resolved"], indent=1, sort_keys=True)
    html = (here / "run" / "report.html").read_text(encoding="utf-8")
    m = re.search(r"<details><summary>Resolved config \(JSON\), SHA-256 [0-9a-f]{12}</summary>"
                  r"<pre>(.*?)</pre></details>", html, re.S)
    assert m and json.loads(m.group(1).replace("&quot;", '"')) == json.loads(resolved)
    assert html.count('"section_lengths_mm"') + html.count("&quot;section_lengths_mm&quot;") == 1
    md = (here / "run" / "report.md").read_text(encoding="utf-8")
    prov = md[md.index("## Provenance"):]
    assert re.search(r"resolved config SHA-256 `[0-9a-f]{64}`", prov)
    # the config is the last thing in the file, in one fenced JSON block
    assert md.rstrip().endswith("```")
    block = md[md.rindex("```json"):]
    assert json.loads(block[len("```json"):].rstrip().removesuffix("```")) == json.loads(resolved)
    assert md.count("```json") == 1


def test_a_config_error_names_the_config_as_given(here):
    bad = here / "cfg" / "robot.toml"
    bad.parent.mkdir()
    bad.write_text((here / "take" / "config.toml").read_text().replace(
        "sections = 2", 'sections = "two"'))
    for cmd in (["compare-curves", "--curves", "hermite"], ["ik"], ["inspect"]):
        args = [cmd[0], "take", "--config", "cfg/robot.toml", *cmd[1:]]
        if cmd[0] != "inspect":
            args += ["--out", "run", "--quiet"]
        res = runner.invoke(app, args)
        assert res.exit_code == 3, res.output
        lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
        assert lines == ["phshape: error: cfg/robot.toml: [robot] sections: must be a positive "
                         "integer, got 'two'"], lines
