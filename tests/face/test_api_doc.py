"""docs/api.md: every Python block runs, in order, in one namespace, from the repository root."""

from __future__ import annotations

import os
import re
from pathlib import Path

import matplotlib
import numpy as np
import pytest

from phshape.errors import InputError

ROOT = Path(__file__).resolve().parents[2]
DOC = ROOT / "docs" / "api.md"


def blocks() -> list[str]:
    return re.findall(r"```python\n(.*?)```", DOC.read_text(encoding="utf-8"), re.S)


@pytest.mark.slow
def test_every_code_block_of_docs_api_runs(tmp_path):
    matplotlib.use("Agg")
    code = blocks()
    assert len(code) >= 4
    ns: dict = {}
    cwd = os.getcwd()
    os.chdir(ROOT)
    try:
        for i, block in enumerate(code):
            exec(compile(block, f"docs/api.md block {i + 1}", "exec"), ns)  # noqa: S102
    finally:
        os.chdir(cwd)
    # What the example claims, checked against the objects it made.
    assert ns["backbones"].shape == (300, 50, 3)
    assert ns["lengths"].shape == (300,)
    ok = ns["shapes"].ok
    np.testing.assert_allclose(ns["backbones"][ok, 0], 0.0, atol=1e-9)   # Ps at the base origin
    assert list(ns["table"].columns[:6]) == ["frame", "time", "status", "reason", "family",
                                              "selection"]
    assert set(ns["cmp"].summary["curve"]) == {"hermite", "bezier", "cubic-ph", "quintic-ph", "arc"}
    assert {"L1", "l3"} <= set(ns["ik"].table.columns)
    assert {"ph", "arc"} <= set(ns["fk"].table["method"])
    assert Path("/tmp/phshape-api-backbones.png").stat().st_size > 10_000


def test_api_is_lazy_and_complete():
    """`phshape.X` resolves every name of __all__; an unknown name is an AttributeError."""
    import phshape

    for name in phshape.__all__:
        assert getattr(phshape, name) is not None
    with pytest.raises(AttributeError):
        phshape.no_such_function  # noqa: B018


def test_shapes_sample_matches_the_curve_object():
    """Shapes.sample scatters the curve object's points to the take's rows (NaN elsewhere)."""
    import phshape

    take = phshape.read_take(ROOT / "data" / "cbha_trajectory" / "take.csv")
    cfg = phshape.load_config(ROOT / "data" / "cbha_trajectory" / "config.toml")
    poses = phshape.compute_poses(take, cfg)
    shapes = phshape.reconstruct(poses, cfg, family="hermite")
    pts = shapes.sample(7)
    direct = np.asarray(shapes.curve.evaluate(np.linspace(0, 1, 7)))
    np.testing.assert_array_equal(pts[shapes.index], direct)
    assert np.isnan(pts[~shapes.ok]).all()
    tip = pts[shapes.ok, -1]
    np.testing.assert_allclose(tip, poses.tip[shapes.ok], atol=1e-9)
    with pytest.raises(InputError):
        shapes.sample(1)


@pytest.mark.slow
def test_the_readme_python_example_runs():
    """README.md's Python API example is documented code too: it runs."""
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    code = re.findall(r"```python\n(.*?)```", text, re.S)
    assert code, "README.md has no Python example"
    cwd = os.getcwd()
    os.chdir(ROOT)
    try:
        ns: dict = {}
        for block in code:
            exec(compile(block, "README.md", "exec"), ns)  # noqa: S102
    finally:
        os.chdir(cwd)
    assert ns["shapes"].sample(5).shape == (300, 5, 3)
