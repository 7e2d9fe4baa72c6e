"""Issue 22 item 8: summaries say what happened (every level, the model they describe)."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from support.takes import DATA, cut_take
from typer.testing import CliRunner

from phshape.cli import app
from phshape.pipeline.calibrate import PH_SHAPE, RUNTIME_THESIS, calibrate_headline
from phshape.pipeline.measures import headline

runner = CliRunner()
LS = "corrected (run-time model, least squares)"


def _ev() -> dict:
    """Per-frame distances (2 frames x 3 levels) of the PH shape and two corrections."""
    rows = {PH_SHAPE: np.array([[1.0, 2.0, 0.5], [1.2, 3.0, 0.7]]),
            RUNTIME_THESIS: np.array([[0.9, 0.4, 2.0], [1.1, 0.6, 2.2]]),
            LS: np.array([[0.8, 0.7, 0.9], [1.0, 0.8, 1.1]])}
    return {"levels": ["mid1", "junction", "mid2"], "rows": rows, "n": 2,
            "junctions": [(1, "junction")]}


@pytest.mark.parametrize("method", ["thesis", "least-squares"])
def test_calibrate_headline_gives_every_level_of_the_default_model(method):
    text = calibrate_headline(2, method, Path("cal"), [("hold", _ev())])
    if method == "thesis":
        assert "run-time model, thesis rule" in text
        want = ["mid1 1.10 mm -> 1.00 mm", "junction 2.50 mm -> 0.50 mm", "mid2 0.60 mm -> 2.10 mm"]
    else:
        assert "run-time model, least squares" in text
        want = ["mid1 1.10 mm -> 0.90 mm", "junction 2.50 mm -> 0.75 mm", "mid2 0.60 mm -> 1.00 mm"]
    for w in want:
        assert w in text, text


@pytest.mark.slow
def test_calibrate_least_squares_headline_matches_its_evaluation_table(tmp_path):
    train = cut_take(DATA / "cbha_workspace", tmp_path / "ws", 120)
    hold = cut_take(DATA / "cbha_trajectory", tmp_path / "tr", 40)
    out = tmp_path / "cal"
    res = runner.invoke(app, ["calibrate", str(train), "--holdout", str(hold), "--method",
                              "least-squares", "--hidden", "3", "--max-epochs", "20", "--out",
                              str(out)])
    assert res.exit_code == 0, res.output
    ev = pd.read_csv(out / "evaluation.csv")
    ev = ev[ev.set == "holdout"].set_index(["model", "level"])["mean_mm"]
    for level in ("mid1", "junction", "mid2"):
        before, after = ev["quintic-ph", level], ev["runtime-least-squares", level]
        assert f"{level} {before:.2f} mm -> {after:.2f} mm" in res.stdout, res.stdout


def _rows(spec: dict) -> list[dict]:
    """Summary rows: curve -> (best_count, mean over the common postures)."""
    return [{"curve": c, "n_common": 24, "n_postures": 24, "best_count": w,
             "mean_common_mm": m} for c, (w, m) in spec.items()]


def test_compare_headline_names_the_lowest_mean_when_the_winner_has_not():
    rows = _rows({"hermite": (6, 8.02), "cubic-ph": (10, 8.48), "arc": (8, 9.10)})
    text = headline(rows, groups=[{"hermite"}, {"cubic-ph"}, {"arc"}])
    assert text.startswith("cubic-ph is closest in 10 of 24 postures (41.7 %), mean 8.48 mm")
    assert "the lowest mean is hermite's, 8.02 mm (closest in 6)" in text
    assert "vs 8.02 mm for hermite" not in text


def test_compare_headline_keeps_its_wording_when_the_winner_has_the_lowest_mean():
    rows = _rows({"hermite": (6, 8.52), "cubic-ph": (10, 8.48), "arc": (8, 9.10)})
    text = headline(rows, groups=[{"hermite"}, {"cubic-ph"}, {"arc"}])
    assert text == ("cubic-ph is closest in 10 of 24 postures (41.7 %), mean 8.48 mm vs 8.52 mm "
                    "for hermite (means over the 24 postures where every curve exists).")


# ---- curve: one exit code for a pose without a curve; unknown names are usage errors (2) ------
NO_CURVE = ["curve", "--base", "0,0,0", "--base-tangent", "0,0,1", "--tip", "20,0,150",
            "--tip-tangent", "0.3,0,1", "--max-length", "10"]


@pytest.mark.parametrize("mode", ["text", "json", "batch"])
def test_curve_without_a_solution_exits_4_in_every_mode(mode, tmp_path):
    args = list(NO_CURVE)
    if mode == "json":
        args.append("--json")
    if mode == "batch":
        cols = [f"{v}_{c}" for v in ("base", "base_tangent", "tip", "tip_tangent") for c in "xyz"]
        poses = tmp_path / "poses.csv"
        pd.DataFrame([[0, 0, 0, 0, 0, 1, 20, 0, 150, 0.3, 0, 1],
                      [0, 0, 0, 0, 0, 1, 0, 1, 9, 0, 0, 1]], columns=cols).to_csv(poses, index=False)
        args = ["curve", "--batch", str(poses), "--out", str(tmp_path / "r.parquet"),
                "--max-length", "10"]
    res = runner.invoke(app, args)
    assert res.exit_code == 4, res.output
    if mode == "json":
        assert '"status": "no-solution"' in res.stdout
    if mode == "batch":
        table = pd.read_parquet(tmp_path / "r.parquet")
        assert list(table["status"]) == ["no-solution", "ok"]


@pytest.mark.parametrize("args", [
    ["curve", "--family", "septic", *NO_CURVE[1:9]],
    ["curve", "--selection", "nope", *NO_CURVE[1:9]],
    ["curve", "--energy", "nope", *NO_CURVE[1:9]],
    ["curve", "--tangent-scale", "nope", *NO_CURVE[1:9]],
])
def test_curve_unknown_names_are_usage_errors(args):
    res = runner.invoke(app, args)
    assert res.exit_code == 2, res.output
    assert "nope" in res.stderr or "septic" in res.stderr
    assert "Traceback" not in res.output


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> Path:
    return cut_take(DATA / "cbha_trajectory", tmp_path_factory.mktemp("tiny") / "t", 5)


@pytest.mark.parametrize("args", [
    ["compare-curves", "{take}", "--curves", "hermite,septic"],
    ["reconstruct", "{take}", "--curve", "septic"],
    ["ik", "{take}", "--methods", "ph,septic"],
    ["fk", "{take}", "--methods", "septic"],
    ["calibrate", "{take}", "--method", "septic"],
])
def test_unknown_family_or_method_names_exit_2(args, tiny, tmp_path):
    out = tmp_path / "out"
    res = runner.invoke(app, [a.format(take=tiny) for a in args] + ["--out", str(out)])
    assert res.exit_code == 2, res.output
    assert "septic" in res.stderr and not out.exists()


# ---- what messages cite is in the project's docs ---------------------------------------------
ROOT = Path(__file__).resolve().parents[2]


def _sections(doc: Path) -> set[str]:
    """Section numbers of a markdown file's headings (``## 4. ...``, ``### 4.2 ...``)."""
    out = set()
    for line in doc.read_text(encoding="utf-8").splitlines():
        m = re.match(r"#{2,4} (\d+(?:\.\d+)*)\.? ", line)
        if m:
            out.add(m.group(1))
    return out


def test_every_cited_section_of_a_project_doc_exists():
    cites = []
    for py in sorted((ROOT / "phshape").rglob("*.py")):
        text = py.read_text(encoding="utf-8")
        assert "PH_MATH" not in text, f"{py}: cites PH_MATH, a document users do not have"
        for doc, secs in re.findall(r"docs/(\w+\.md) ((?:§[\d.]*\d(?:, )?)+)", text):
            cites += [(py, doc, s) for s in re.findall(r"§([\d.]*\d)", secs)]
    assert len(cites) > 30
    for py, doc, sec in cites:
        assert (ROOT / "docs" / doc).is_file(), f"{py}: cites docs/{doc}, which does not exist"
        assert sec in _sections(ROOT / "docs" / doc), f"{py}: docs/{doc} has no section {sec}"


def test_the_cubic_ph_reason_cites_the_doc_that_has_it():
    res = runner.invoke(app, ["curve", "--family", "cubic-ph", "--base", "0,0,0",
                              "--base-tangent", "0,0,1", "--tip", "0,100,0", "--tip-tangent",
                              "0,0,-1", "--json"])
    assert res.exit_code == 4, res.output
    reason = json.loads(res.stdout)["reason"]
    assert "docs/ph_math.md §4.2" in reason
    assert "4.2" in _sections(ROOT / "docs" / "ph_math.md")
