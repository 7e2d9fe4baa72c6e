"""Issue 22 item 9: `chain` counts frames (the curves link by link, then the measures) rather
than three stages. The bundled take also runs at all: on main it stopped with an internal
error (the position bound of take.poses read ``cfg.robot``, which a chain config has not)."""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from phshape.pipeline.chain import CURVES_STAGE, MEASURES_STAGE, ChainOptions, chain

TAKE = Path(__file__).resolve().parents[2] / "data" / "two_arm_rope"


class Recorder:
    def __init__(self) -> None:
        self.calls: dict[str, list[tuple[int, int]]] = {}

    def __call__(self, stage: str, done: int, total: int) -> None:
        self.calls.setdefault(stage, []).append((done, total))


def test_chain_counts_frames_link_by_link(tmp_path):
    rec = Recorder()
    res = chain(TAKE, TAKE / "chain.toml", tmp_path / "out", ChainOptions(), progress=rec)
    n = res.counts["total"]
    links = len(pd.read_parquet(tmp_path / "out" / "shapes.parquet")) // n
    assert n > 50 and links == 3                 # two arms and the rope
    steps = [(i * n, links * n) for i in range(links + 1)]
    assert rec.calls[CURVES_STAGE] == steps
    assert rec.calls[MEASURES_STAGE] == steps
    assert not {"measure", "curves", "figures"} & set(rec.calls)
