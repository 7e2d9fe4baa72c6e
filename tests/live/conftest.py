"""Fixtures of the live tests: small takes cut from the bundled trajectory, the reconstruct oracle."""

from __future__ import annotations

from pathlib import Path

import pytest
from support.live import reconstruct_dir
from support.takes import DATA, cut_take


@pytest.fixture(scope="session")
def gappy40(tmp_path_factory) -> Path:
    """40 frames of the trajectory, the tip rigid body blank in rows 3, 4 and 10 (no pose)."""
    return cut_take(DATA / "cbha_trajectory", tmp_path_factory.mktemp("live") / "gappy40", 40,
                    blank_tip_rows=(3, 4, 10))


@pytest.fixture(scope="session")
def batch40(gappy40, tmp_path_factory) -> Path:
    """reconstruct's outputs on gappy40 with quintic-ph (min-energy): the oracle of the live tests."""
    return reconstruct_dir(gappy40, tmp_path_factory.mktemp("batch") / "q")


