"""Figure formats and dpi travel as an explicit FigureOptions (issue 23), never as hidden state."""

from __future__ import annotations

import json

import pytest
from PIL import Image
from support.takes import DATA, cut_take
from typer.testing import CliRunner

import phshape.plot as pp
from phshape.cli import app
from phshape.pipeline.common import CurveOptions
from phshape.pipeline.kinematics import fk


@pytest.fixture(scope="module")
def take(tmp_path_factory):
    return cut_take(DATA / "cbha_trajectory", tmp_path_factory.mktemp("t") / "traj", 30)


def _png_dpi(path) -> float:
    with Image.open(path) as im:
        return float(im.info["dpi"][0])


def test_save_uses_the_options_it_is_given_and_png_200_dpi_without(tmp_path):
    fig = pp.new_figure(2, 2)
    fig.add_subplot(1, 1, 1).plot([0, 1], [0, 1])
    assert pp.save(fig, tmp_path / "a.png") == tmp_path / "a.png"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.png"]
    assert _png_dpi(tmp_path / "a.png") == pytest.approx(200, abs=0.5)
    # the embedded file is the first of png, svg, pdf that is written
    assert pp.save(fig, tmp_path / "b.png", pp.FigureOptions(("pdf", "svg"))) == tmp_path / "b.svg"
    assert {p.name for p in tmp_path.iterdir()} == {"a.png", "b.svg", "b.pdf"}
    pp.save(fig, tmp_path / "c.png", pp.FigureOptions(("png",), dpi=50))
    assert _png_dpi(tmp_path / "c.png") == pytest.approx(50, abs=0.5)


def test_a_use_case_draws_in_the_formats_it_is_passed(take, tmp_path):
    """No enclosing context: the use case's ``figures=`` reaches every figure, and the next call
    without it is back to PNG at 200 dpi."""
    out = tmp_path / "svg"
    fk([take], None, "arc", CurveOptions(), out, figures=pp.FigureOptions(("svg",), dpi=60))
    assert sorted(p.name for p in (out / "figures").iterdir()) == [
        "fk_errors.svg", "fk_trajectory.svg"]
    out2 = tmp_path / "default"
    fk([take], None, "arc", CurveOptions(), out2)
    assert sorted(p.name for p in (out2 / "figures").iterdir()) == [
        "fk_errors.png", "fk_trajectory.png"]
    assert _png_dpi(out2 / "figures" / "fk_errors.png") == pytest.approx(200, abs=0.5)


def test_the_cli_passes_figure_format_and_dpi_to_the_use_case(take, tmp_path):
    out = tmp_path / "o"
    res = CliRunner().invoke(app, ["ik", str(take), "--methods", "pcc-nr", "--out", str(out),
                                   "--figure-format", "pdf,png", "--dpi", "40", "--quiet"])
    assert res.exit_code == 0, res.output
    figs = {p.name for p in (out / "figures").iterdir()}
    assert {"ik_errors.pdf", "ik_errors.png", "lengths_L.pdf", "lengths_L.png"} <= figs
    assert not any(n.endswith(".svg") for n in figs)
    assert _png_dpi(out / "figures" / "ik_errors.png") == pytest.approx(40, abs=0.5)
    assert json.loads((out / "manifest.json").read_text())["command"] == "ik"
