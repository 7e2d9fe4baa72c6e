"""Issue 22 item 6: a take in which nothing can be computed is an error, not a success."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from support.takes import DATA, cut_take
from typer.testing import CliRunner

from phshape.cli import app

runner = CliRunner()
COMMANDS = ["compare-curves", "reconstruct", "calibrate", "ik", "fk"]


def _blank_body(dst: Path, body: str, value: str, n: int = 12) -> Path:
    """A cut of the bundled trajectory whose rigid body ``body`` reads ``value`` in every row."""
    cut_take(DATA / "cbha_trajectory", dst, n)
    lines = (dst / "take.csv").read_text(encoding="utf-8").splitlines()
    k = next(i for i, ln in enumerate(lines) if ln.startswith("Frame,")) + 1
    types, names = lines[2].split(","), lines[3].split(",")
    cols = [i for i, (t, nm) in enumerate(zip(types, names)) if t == "Rigid Body" and nm == body]
    assert len(cols) == 8
    for r in range(k, len(lines)):
        cells = lines[r].split(",")
        for c in cols:
            cells[c] = value
        lines[r] = ",".join(cells)
    (dst / "take.csv").write_text("\r\n".join(lines) + "\r\n", encoding="utf-8")
    return dst


@pytest.fixture(scope="module")
def empty_takes(tmp_path_factory) -> dict:
    root = tmp_path_factory.mktemp("nothing")
    return {"no-frames": cut_take(DATA / "cbha_trajectory", root / "zero", 0),
            "base-nan": _blank_body(root / "basenan", "Base", ""),
            "tip-inf": _blank_body(root / "tipinf", "Tip", "inf"),
            "ok": cut_take(DATA / "cbha_trajectory", root / "ok", 12)}


@pytest.mark.parametrize("command", COMMANDS)
@pytest.mark.parametrize("kind", ["no-frames", "base-nan", "tip-inf"])
def test_a_take_with_nothing_to_compute_exits_3_naming_it(empty_takes, tmp_path, command, kind):
    take = empty_takes[kind]
    out = tmp_path / "out"
    res = runner.invoke(app, [command, str(take), "--out", str(out), "--quiet"])
    assert res.exit_code == 3, res.output
    err = [ln for ln in res.stderr.splitlines() if "error" in ln]
    assert len(err) == 1 and str(take / "take.csv") in err[0]
    if kind == "no-frames":
        assert "no frames" in err[0] and "0 data rows" in err[0]
    else:
        body = "base" if kind == "base-nan" else "tip"
        assert "no frame has both a base and a tip pose (12 frames read;" in err[0]
        assert f"{body} rigid body" in err[0] and "in 12)" in err[0]
    assert not out.exists()


def test_in_a_batch_the_empty_take_fails_and_the_others_go_on(empty_takes, tmp_path):
    out = tmp_path / "out"
    res = runner.invoke(app, ["fk", str(empty_takes["base-nan"]), str(empty_takes["ok"]),
                              "--out", str(out), "--methods", "arc", "--quiet"])
    assert res.exit_code == 4, res.output
    manifest = json.loads((out / "manifest.json").read_text())
    failed = manifest["failed_takes"]
    assert len(failed) == 1 and "no frame has both a base and a tip pose" in failed[0]["message"]
    assert (out / "ok" / "summary.csv").is_file() and not (out / "basenan").exists()
