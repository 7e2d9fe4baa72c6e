"""Issue 22 item 9: the network trainings report networks done (calibrate, load-model,
train-hybrid), and the fitted calibration is the same with and without the callback
(also tests/learn/test_calibration.py, without the files)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from support.takes import DATA, cut_take

from phshape.pipeline.calibrate import calibrate, read_calibration
from phshape.pipeline.hybrid import train_hybrid
from phshape.pipeline.load_model import LoadModelOptions, train_load_model
from phshape.pipeline.sizing import FIT_STAGE


class Recorder:
    def __init__(self) -> None:
        self.calls: dict[str, list[tuple[int, int]]] = {}

    def __call__(self, stage: str, done: int, total: int) -> None:
        self.calls.setdefault(stage, []).append((done, total))

    def advances_to_its_total(self, stage: str) -> list[int]:
        """From 0, never back, never past the total (which never shrinks), ending at it."""
        calls = self.calls[stage]
        done = [d for d, _ in calls]
        totals = [t for _, t in calls]
        assert done[0] == 0 and calls[-1][0] == calls[-1][1], calls
        assert done == sorted(done) and totals == sorted(totals), calls
        assert all(d <= t for d, t in calls), calls
        assert len(set(done)) > 2, calls          # more than "0 of 1, 1 of 1"
        return done


@pytest.mark.slow
def test_calibrate_counts_networks_and_the_fit_is_unchanged(tmp_path):
    take = cut_take(DATA / "cbha_workspace", tmp_path / "t", 60)
    rec = Recorder()
    kw = {"hidden": 10, "max_epochs": 15, "learning": True}
    calibrate([take], None, tmp_path / "a", progress=rec, **kw)
    done = rec.advances_to_its_total(FIT_STAGE)
    # 3 or 4 networks at a fixed size, then the learning curve's 3 shares (1 reused)
    assert done[-1] in (6, 7)
    assert "fit" not in rec.calls
    # with and without the callback: the same calibration, bit for bit
    calibrate([take], None, tmp_path / "b", **kw)
    a = read_calibration(tmp_path / "a" / "calibration.json")
    b = read_calibration(tmp_path / "b" / "calibration.json")
    for name in ("nn1", "nn2", "runtime", "runtime_least_squares"):
        assert np.array_equal(getattr(a, name).params(), getattr(b, name).params()), name


def test_load_model_counts_networks(tmp_path):
    takes = [cut_take(DATA / "cbha_loaded" / f"mass_{m}g", tmp_path / f"m{m}", 30)
             for m in (0, 100, 300)]
    rec = Recorder()
    train_load_model(takes, None, tmp_path / "out",
                     LoadModelOptions(hidden=(5, 5), max_epochs=10), progress=rec)
    done = rec.advances_to_its_total(FIT_STAGE)
    # the 5-5 fit, then learning curves of 5-5 (3 shares, 1 reused) and of the thesis's 11-11
    assert done[-1] == 1 + 3 + 3
    assert "fit" not in rec.calls


def _with_truth(src: Path, dst: Path, n: int) -> Path:
    """First ``n`` frames of a simulated take, with its simulator truth."""
    cut_take(src, dst, n)
    tf = pd.read_parquet(src / "truth_frames.parquet").iloc[:n]
    tf.to_parquet(dst / "truth_frames.parquet")
    tb = pd.read_parquet(src / "truth.parquet")
    tb[tb.frame.isin(tf.frame)].to_parquet(dst / "truth.parquet")
    return dst


def test_train_hybrid_counts_networks(tmp_path):
    ws = _with_truth(DATA / "cbha_workspace", tmp_path / "ws", 60)
    rec = Recorder()
    train_hybrid([ws], None, tmp_path / "out", hidden=(3,), max_epochs=5, progress=rec)
    done = rec.advances_to_its_total(FIT_STAGE)
    assert done == list(range(6))               # five networks, one after the other
    assert "train" not in rec.calls
