"""Atomic run folders and files: replaced whole, never half-written, readable like open()."""

from __future__ import annotations

import os
import stat

import pytest

from phshape.errors import InputError
from phshape.io.outputs import atomic_dir, atomic_write_text, write_table


@pytest.fixture
def umask022():
    old = os.umask(0o022)
    yield
    os.umask(old)


def test_outputs_get_the_mode_a_plain_open_would_give(tmp_path, umask022):
    out = tmp_path / "run"
    with atomic_dir(out) as tmp:
        atomic_write_text(tmp / "report.md", "x")
        write_table({"a": [1, 2]}, parquet=tmp / "t.parquet", csv=tmp / "t.csv")
    assert stat.S_IMODE(out.stat().st_mode) == 0o755
    for name in ("report.md", "t.parquet", "t.csv"):
        assert stat.S_IMODE((out / name).stat().st_mode) == 0o644, name


def test_failure_keeps_the_previous_output(tmp_path):
    out = tmp_path / "run"
    with atomic_dir(out) as tmp:
        atomic_write_text(tmp / "a.txt", "first")
        atomic_write_text(tmp / "manifest.json", '{"phshape_version": "test"}')
    with pytest.raises(RuntimeError), atomic_dir(out, overwrite=True) as tmp:
        atomic_write_text(tmp / "a.txt", "second")
        raise RuntimeError("crash")
    assert (out / "a.txt").read_text() == "first"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]
    with pytest.raises(InputError, match="--overwrite"), atomic_dir(out):
        pass
