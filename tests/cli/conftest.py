"""Fixtures: small takes cut from the bundled data."""

from __future__ import annotations

from pathlib import Path

import pytest
from support.chunking import long_take as make_long_take
from support.chunking import use_small_batches
from support.takes import DATA, cut_take


@pytest.fixture(scope="session")
def small_take(tmp_path_factory) -> Path:
    """40 frames of the bundled trajectory (take.csv, lengths.csv, config.toml)."""
    return cut_take(DATA / "cbha_trajectory", tmp_path_factory.mktemp("small") / "traj40", 40)


@pytest.fixture(scope="session")
def gappy_take(tmp_path_factory) -> Path:
    """30 frames with the tip rigid body blank in rows 3, 4 and 10."""
    return cut_take(DATA / "cbha_trajectory", tmp_path_factory.mktemp("gappy") / "gappy", 30,
                    blank_tip_rows=(3, 4, 10))


@pytest.fixture(scope="session")
def long_take(tmp_path_factory) -> Path:
    """The chunked-run tests' take: 460 workspace frames, four chunks of BATCH (support.chunking)."""
    return make_long_take(tmp_path_factory.mktemp("long") / "long")


@pytest.fixture()
def small_batches(monkeypatch):
    """Curves and chunks in batches of support.chunking.BATCH frames."""
    use_small_batches(monkeypatch)
