"""The posture figure's panels each say the error in mm, the largest-loss one also the winner's."""

from __future__ import annotations

import re

from typer.testing import CliRunner

import phshape.pipeline.compare as compare_pipeline
from phshape.cli import app

runner = CliRunner()


def test_every_posture_panel_title_gives_its_errors(small_take, tmp_path, monkeypatch):
    seen = {}
    draw = compare_pipeline.pc.best_worst_postures

    def spy(path, frames, titles, *args, **kwargs):
        seen["titles"] = list(titles)
        return draw(path, frames, titles, *args, **kwargs)

    monkeypatch.setattr(compare_pipeline.pc, "best_worst_postures", spy)
    res = runner.invoke(app, ["compare-curves", str(small_take), "--curves",
                              "hermite,quintic-ph,arc", "--out", str(tmp_path / "o"), "--quiet"])
    assert res.exit_code == 0, res.stderr
    titles = seen["titles"]
    assert len(titles) == 3, titles  # quintic-ph loses somewhere on these 40 frames
    assert all(re.search(r"\(\d[\d.e+-]* mm", t) for t in titles), titles
    loser = re.search(r"not closest: frame \d+ \(([\d.e+-]+) mm; (\S+) ([\d.e+-]+) mm\)", titles[2])
    assert loser and loser.group(2) in ("hermite", "arc"), titles[2]
    assert float(loser.group(3)) < float(loser.group(1))
