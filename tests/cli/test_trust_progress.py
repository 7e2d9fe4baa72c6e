"""Issue 22 item 9: progress in frames (one-take runs and --animate included)."""

from __future__ import annotations

from pathlib import Path

import pytest
from support.takes import DATA, cut_take

from phshape.pipeline import common
from phshape.pipeline.common import CurveOptions
from phshape.pipeline.compare import compare_curves
from phshape.pipeline.kinematics import FK_STAGE, IK_STAGE, fk, ik
from phshape.pipeline.reconstruct import reconstruct
from phshape.pipeline.run import Run
from phshape.plot.animation import PROGRESS_STAGE

N = 12


@pytest.fixture(scope="module")
def take(tmp_path_factory) -> Path:
    return cut_take(DATA / "cbha_trajectory", tmp_path_factory.mktemp("prog") / "t", N)


class Recorder:
    def __init__(self) -> None:
        self.calls: dict[str, list[tuple[int, int]]] = {}

    def __call__(self, stage: str, done: int, total: int) -> None:
        self.calls.setdefault(stage, []).append((done, total))

    def counts_frames(self, stage: str, total: int) -> None:
        """The stage went from 0 up to ``total`` frames, never back."""
        calls = self.calls[stage]
        assert calls[0][0] == 0 and calls[-1] == (total, total), calls
        done = [d for d, _ in calls]
        assert done == sorted(done) and {t for _, t in calls} == {total}


def test_a_one_take_fk_run_counts_its_frames(take, tmp_path):
    rec = Recorder()
    fk([take], None, "arc", CurveOptions(), tmp_path / "out", run=Run("fk", progress=rec))
    rec.counts_frames(FK_STAGE, N)
    assert "takes" not in rec.calls              # no "takes 0/1" bar on a one-take run


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["ik", "fk"])
def test_a_one_take_ik_fk_run_counts_the_frames_of_every_method(take, tmp_path, kind):
    rec = Recorder()
    use_case, stage = (ik, IK_STAGE) if kind == "ik" else (fk, FK_STAGE)
    methods = "ph,pcc-nr" if kind == "ik" else "ph,arc"
    use_case([take], None, methods, CurveOptions(), tmp_path / "out",
             run=Run(kind, progress=rec))
    rec.counts_frames(stage, 2 * N)
    assert [d for d, _ in rec.calls[stage]] == [0, N, 2 * N]   # after each method
    assert "takes" not in rec.calls


@pytest.mark.slow
def test_curves_and_the_animation_count_frames(take, tmp_path, monkeypatch):
    monkeypatch.setattr(common, "CHUNK_FRAMES", 5)
    rec = Recorder()
    compare_curves([take], None, "hermite", CurveOptions(), tmp_path / "out",
                   run=Run("compare-curves", progress=rec), animate=True)
    rec.counts_frames("curves: hermite (frames)", N)
    assert [d for d, _ in rec.calls["curves: hermite (frames)"]] == [0, 5, 10, 12]
    assert rec.calls[PROGRESS_STAGE] == [(i, N) for i in range(1, N + 1)]
    assert "takes" not in rec.calls


@pytest.mark.slow
def test_reconstruct_animation_counts_gif_frames(take, tmp_path):
    rec = Recorder()
    reconstruct([take], None, "hermite", CurveOptions(), tmp_path / "out",
                run=Run("reconstruct", progress=rec), animate=True)
    assert rec.calls[PROGRESS_STAGE] == [(i, N) for i in range(1, N + 1)]
    assert "takes" not in rec.calls


@pytest.mark.slow
def test_a_batch_still_counts_its_takes(take, tmp_path):
    rec = Recorder()
    other = cut_take(DATA / "cbha_trajectory", tmp_path / "u", 6)
    ik([take, other], None, "ph", CurveOptions(), tmp_path / "out", run=Run("ik", progress=rec))
    assert rec.calls["takes"][-1] == (2, 2)
    assert rec.calls[IK_STAGE][-1] == (6, 6)
