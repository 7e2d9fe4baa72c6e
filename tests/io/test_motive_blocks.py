"""The Motive reader parses the data block in blocks: a take many blocks long reads as written."""

from __future__ import annotations

import numpy as np
import pytest
from support.motive_text import V124, write

from phshape.errors import CaptureFormatError
from phshape.io import motive, read_take

HEAD = V124[: V124.index("Frame,Time (Seconds)")] + "Frame,Time (Seconds),TimeCode,X,Y,Z\n"


def _take(n: int, pad_every: int = 0) -> tuple[str, np.ndarray, list[str]]:
    """A V124-layout take of ``n`` rows with random values (exact repr text), some cells empty."""
    rng = np.random.default_rng(7)
    values = rng.normal(scale=40.0, size=(n, 3))
    values[rng.random(n) < 0.1] = np.nan
    codes = [f"15:26:{i // 100 % 60:02d}:{i % 100:02d}.00" for i in range(n)]
    lines = []
    for i in range(n):
        cells = ["" if np.isnan(v) else repr(float(v)) for v in values[i]]
        lines.append(f"{i},{i / 100:.6f},{codes[i]}," + ",".join(cells))
        if pad_every and i % pad_every == pad_every - 1:
            lines.append(",,,,,")   # comma-padded blank line: skipped
            lines.append("")        # empty line: skipped
    return HEAD + "\n".join(lines) + "\n", values, codes


@pytest.mark.parametrize("pad_every", [0, 7, 1])
def test_many_blocks_read_exactly(tmp_path, monkeypatch, pad_every):
    monkeypatch.setattr(motive, "_BLOCK", 1024)      # about 25 rows per block
    text, values, codes = _take(2000, pad_every)
    cap = read_take(write(tmp_path, text))
    assert cap.extra["engine"] == "pyarrow"
    np.testing.assert_array_equal(cap.frame, np.arange(2000))
    np.testing.assert_array_equal(cap.data, values)          # exact, NaN where empty
    assert list(cap.timecode) == codes
    assert cap.data.flags["C_CONTIGUOUS"]


def test_bad_cell_in_a_late_block_names_its_line_and_column(tmp_path, monkeypatch):
    monkeypatch.setattr(motive, "_BLOCK", 1024)
    text, _, _ = _take(500)
    lines = text.split("\n")
    first = lines.index(next(s for s in lines if s.startswith("0,")))
    lines[first + 400] = lines[first + 400].rsplit(",", 1)[0] + ",1.5x"
    with pytest.raises(CaptureFormatError) as err:
        read_take(write(tmp_path, "\n".join(lines)))
    assert err.value.line == first + 401 and err.value.column == 6
