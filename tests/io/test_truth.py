"""read_truth: the truth.parquet columns it needs, others ignored, missing ones named."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from phshape.errors import InputError
from phshape.io.truth import read_truth


def _write(path, **extra):
    rows = {"frame": [3, 3, 3, 1, 1], "h": [1.0, 0.0, 0.5, 0.0, 1.0],
            "x": [1.0, 2.0, 3.0, 4.0, 5.0], "y": [0.0] * 5, "z": [9.0, 8.0, 7.0, 6.0, 5.0],
            **extra}
    pd.DataFrame(rows).to_parquet(path, index=False)
    return path


def test_truth_backbones_per_frame_ordered_by_h(tmp_path):
    t = read_truth(_write(tmp_path / "truth.parquet", s=["a"] * 5, section=[1, 2, 1, 1, 2]))
    np.testing.assert_array_equal(t.frames, [1, 3])
    np.testing.assert_array_equal(t.h, [[0.0, 1.0, np.nan], [0.0, 0.5, 1.0]])
    np.testing.assert_array_equal(t.points[1, :, 0], [2.0, 3.0, 1.0])
    np.testing.assert_array_equal(t.points[0, :2, 2], [6.0, 5.0])


def test_missing_columns_are_named(tmp_path):
    path = tmp_path / "truth.parquet"
    pd.DataFrame({"frame": [1], "h": [0.0], "x": [0.0]}).to_parquet(path, index=False)
    with pytest.raises(InputError, match=r"missing column\(s\) y, z; a truth table needs frame"):
        read_truth(path)


def test_not_parquet(tmp_path):
    path = tmp_path / "truth.parquet"
    path.write_text("frame,h,x,y,z\n1,0,0,0,0\n")
    with pytest.raises(InputError, match="not a readable Parquet file"):
        read_truth(path)
