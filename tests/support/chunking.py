"""Shared pieces of the chunked-run tests (compare-curves, reconstruct, ik, fk)."""

from __future__ import annotations

from pathlib import Path

from phshape.pipeline import common, measures
from support.takes import DATA, tile_take

#: Curve batch and chunk size of the tests: a 460-frame take is four chunks.
BATCH = 128


def long_take(folder: Path) -> Path:
    """460 frames of the workspace take with its truth; every 97th frame has no tip pose."""
    return tile_take(DATA / "cbha_workspace", folder, 460, blank_tip_every=97)


def use_small_batches(monkeypatch) -> None:
    """Curves built in batches of BATCH frames, chunks rounded to BATCH: both runs alike."""
    monkeypatch.setattr(common, "CHUNK_FRAMES", BATCH)
    monkeypatch.setattr(measures, "CHUNK_FRAMES", BATCH)
