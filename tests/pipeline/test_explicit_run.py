"""The run is passed explicitly (issue 23): the manifest's and the report's warnings come from the
run a use case is given, never from a "current run" or a provider installed at import time."""

from __future__ import annotations

import json

import pytest
from support.takes import DATA, cut_take
from typer.testing import CliRunner

from phshape.cli import app
from phshape.io.report import Report
from phshape.pipeline.common import make_manifest
from phshape.pipeline.fk_calibration import calibrate_fk
from phshape.pipeline.run import Run

#: Frames of the bundled trajectory: the length-bias fit needs 132 postures with a pose.
N = 140


@pytest.fixture(scope="module")
def take(tmp_path_factory):
    """Two frames without a tip pose: a warning the run must record."""
    return cut_take(DATA / "cbha_trajectory", tmp_path_factory.mktemp("t") / "traj", N,
                    blank_tip_rows=(3, 4))


def test_a_report_shows_the_warnings_it_is_given_after_the_headline():
    rep = Report("t")
    rep.paragraph("headline")
    rep.paragraph("body")
    other = Report("u")
    other.paragraph("headline")
    assert "Warnings" not in rep.to_markdown()
    rep.warnings(["first", "second"])
    md = rep.to_markdown()
    assert "headline\n\n## Warnings\n\n- first\n- second\n\nbody" in md
    assert "<p>headline</p>\n<h2>Warnings</h2>\n<ul><li>first</li><li>second</li></ul>\n<p>body</p>" \
        in rep.to_html()
    assert "Warnings" not in other.to_markdown()     # nothing shared between reports
    rep.warnings([])
    assert "Warnings" not in rep.to_markdown()


def test_make_manifest_lists_the_warnings_it_is_given():
    m = make_manifest("x", None, [], {}, {}, {}, warnings=("a", "b"))
    assert m["warnings"] == ["a", "b"]
    with pytest.raises(TypeError):
        make_manifest("x", None, [], {}, {}, {})  # the warnings are not optional


def test_a_use_case_writes_the_warnings_of_the_run_it_is_given(take, tmp_path):
    """Inside another run's scope, calibrate-fk with its own run lists that run's warnings (the
    take's missing poses) and none of the enclosing run's."""
    outer, inner = Run("outer"), Run("calibrate-fk")
    with outer.scope():
        outer.warn("a warning of the outer run")
        with inner.scope():
            calibrate_fk([take], None, tmp_path / "cal", run=inner)
    manifest = json.loads((tmp_path / "cal" / "manifest.json").read_text())
    assert any("2 of 140 frames have no base/tip pose" in w for w in manifest["warnings"])
    assert "a warning of the outer run" not in manifest["warnings"]
    report = (tmp_path / "cal" / "report.md").read_text()
    assert "## Warnings" in report and "2 of 140 frames have no base/tip pose" in report
    assert "outer run" not in report
    assert outer.warnings == ["a warning of the outer run"]
    assert manifest["warnings"] == inner.warnings


def test_strict_refuses_a_warning_of_a_run_without_takes_before_publishing(take, tmp_path):
    """calibrate-fk reads its takes outside any take scope: under --strict the take's warning is
    the error (exit 3) and the run folder is not published (it was, with exit 3, before)."""
    res = CliRunner().invoke(app, ["calibrate-fk", str(take), "--out", str(tmp_path / "o"),
                                   "--strict", "--quiet"])
    assert res.exit_code == 3, res.output
    assert "no base/tip pose" in res.output and "--strict" in res.output
    assert not (tmp_path / "o").exists()
    # without --strict the same run is written, the warning in its manifest
    res = CliRunner().invoke(app, ["calibrate-fk", str(take), "--out", str(tmp_path / "p"),
                                   "--quiet"])
    assert res.exit_code == 0, res.output
    manifest = json.loads((tmp_path / "p" / "manifest.json").read_text())
    assert any("no base/tip pose" in w for w in manifest["warnings"])
