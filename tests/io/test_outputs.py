"""Atomic run folders and files: replaced whole, never half-written, readable like open()."""

from __future__ import annotations

import os
import stat

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from phshape.errors import InputError
from phshape.io.outputs import (
    atomic_dir,
    atomic_write_text,
    read_table,
    table_writer,
    write_table,
)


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


def _blocks():
    rng = np.random.default_rng(3)
    for k in (5, 0, 7, 3):
        yield {"frame": np.arange(k, dtype=np.int64), "curve": np.full(k, "quintic-ph"),
               "status": np.where(rng.random(k) < 0.5, "ok", "no-solution"),
               "d": np.where(rng.random(k) < 0.2, np.nan, rng.random(k) * 1e3)}


def test_table_writer_equals_one_write(tmp_path):
    """Blocks written as row groups / CSV lines give the one-write table: schema, dtypes, bits."""
    blocks = list(_blocks())
    whole = {c: np.concatenate([b[c] for b in blocks]) for c in blocks[0]}
    write_table(whole, parquet=tmp_path / "one.parquet", csv=tmp_path / "one.csv")
    with table_writer(parquet=tmp_path / "many.parquet", csv=tmp_path / "many.csv") as tw:
        for b in blocks:
            tw.write(b)
    assert (tmp_path / "one.csv").read_bytes() == (tmp_path / "many.csv").read_bytes()
    one, many = pq.read_table(tmp_path / "one.parquet"), pq.read_table(tmp_path / "many.parquet")
    assert one.schema.equals(many.schema, check_metadata=True)
    assert one.equals(many)
    assert pq.ParquetFile(tmp_path / "many.parquet").metadata.num_row_groups == len(blocks)


def test_table_writer_types_a_column_that_starts_all_null(tmp_path):
    """A nullable bool column None in the first block (tips.parquet's bias_applied) is written
    as the one write of all blocks writes it: schema (pandas metadata included) and values."""
    blocks = [{"x": np.arange(3.0), "b": np.full(3, None, dtype=object)},
              {"x": np.arange(4.0), "b": np.array([True, False, None, True], dtype=object)}]
    whole = {c: np.concatenate([b[c] for b in blocks]) for c in blocks[0]}
    write_table(whole, parquet=tmp_path / "one.parquet")
    with table_writer(parquet=tmp_path / "many.parquet", types={"b": pa.bool_()}) as tw:
        for b in blocks:
            tw.write(b)
    one, many = pq.read_table(tmp_path / "one.parquet"), pq.read_table(tmp_path / "many.parquet")
    assert one.schema.equals(many.schema, check_metadata=True)
    assert one.equals(many)
    assert many.column("b").to_pylist() == [None] * 3 + [True, False, None, True]


def test_table_writer_leaves_nothing_on_error(tmp_path):
    with pytest.raises(RuntimeError), table_writer(parquet=tmp_path / "t.parquet",
                                                  csv=tmp_path / "t.csv") as tw:
        tw.write(next(_blocks()))
        raise RuntimeError("stop")
    assert list(tmp_path.iterdir()) == []


def test_read_table_reads_only_the_columns_asked_for_that_exist(tmp_path):
    cols = {"frame": np.arange(4), "a": np.arange(4.0), "b": np.ones(4), "c": np.zeros(4)}
    write_table(cols, parquet=tmp_path / "t.parquet", csv=tmp_path / "t.csv")
    for name in ("t.parquet", "t.csv"):
        df = read_table(tmp_path / name, columns=("c", "frame", "missing"))
        assert list(df.columns) == ["frame", "c"], name   # the table's order
        np.testing.assert_array_equal(df["c"], cols["c"])
        assert list(read_table(tmp_path / name).columns) == list(cols)
