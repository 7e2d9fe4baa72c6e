"""Fixtures: small takes cut from the bundled data."""

from __future__ import annotations

from pathlib import Path

import pytest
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
