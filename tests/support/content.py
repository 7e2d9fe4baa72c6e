"""Folders compared by what they hold, never by the bytes another library writes.

A Parquet file carries its writer's version (``created_by``) and a C3D file its writer's
layout choices, and a float printed by a library may change with its release; so the tests
that check that a command still writes what an earlier commit wrote compare *values*:

- Parquet: the same column names, and every column equal (numbers to ``rtol``/``atol``, NaN
  where NaN; strings and booleans exactly), and the ``phshape`` schema metadata equal as JSON;
- C3D: the marker labels, the rate, the first frame and the points (to the tolerance), read
  with phshape's own reader;
- ``manifest.json``: the command and the ``simulation`` block as JSON (version and file list
  left out: they describe the run, not the result);
- other text (Motive CSV, ``lengths.csv``, ``config.toml``): line by line and field by field,
  a field that parses as a number compared as a number (to the tolerance), any other field
  exactly.

The default tolerance, 1e-9 relative and 1e-9 absolute (mm, bar, N mm), is far below anything
a table shows and above the last-bit differences a newer BLAS or libm can make.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

RTOL = 1e-9
ATOL = 1e-9


def _close(a: float, b: float, rtol: float, atol: float) -> bool:
    if math.isnan(a) or math.isnan(b):
        return math.isnan(a) and math.isnan(b)
    return abs(a - b) <= atol + rtol * abs(b)


def _number(s: str) -> float | None:
    try:
        return float(s)
    except ValueError:
        return None


def assert_same_text(got: Path, ref: Path, rtol: float = RTOL, atol: float = ATOL) -> None:
    a = got.read_text(encoding="utf-8").splitlines()
    b = ref.read_text(encoding="utf-8").splitlines()
    assert len(a) == len(b), f"{got.name}: {len(a)} lines, reference {len(b)}"
    for i, (la, lb) in enumerate(zip(a, b), start=1):
        fa, fb = la.split(","), lb.split(",")
        assert len(fa) == len(fb), f"{got.name}, line {i}: {len(fa)} fields, reference {len(fb)}"
        for j, (x, y) in enumerate(zip(fa, fb), start=1):
            nx, ny = _number(x), _number(y)
            if nx is not None and ny is not None:
                assert _close(nx, ny, rtol, atol), f"{got.name}, line {i}, field {j}: {x} vs {y}"
            else:
                assert x == y, f"{got.name}, line {i}, field {j}: {x!r} vs {y!r}"


def assert_same_parquet(got: Path, ref: Path, rtol: float = RTOL, atol: float = ATOL) -> None:
    a, b = pq.read_table(got), pq.read_table(ref)
    assert a.column_names == b.column_names, f"{got.name}: columns {a.column_names}"
    assert a.num_rows == b.num_rows, f"{got.name}: {a.num_rows} rows, reference {b.num_rows}"
    ma, mb = a.schema.metadata or {}, b.schema.metadata or {}
    if b"phshape" in mb:
        assert b"phshape" in ma, f"{got.name}: no phshape metadata"
        assert json.loads(ma[b"phshape"]) == json.loads(mb[b"phshape"]), f"{got.name}: metadata"
    for name in b.column_names:
        x = a.column(name).to_numpy(zero_copy_only=False)
        y = b.column(name).to_numpy(zero_copy_only=False)
        if x.dtype.kind in "fiu" and y.dtype.kind in "fiu":
            np.testing.assert_allclose(x.astype(float), y.astype(float), rtol=rtol, atol=atol,
                                       equal_nan=True, err_msg=f"{got.name}: column {name}")
        else:
            assert x.tolist() == y.tolist(), f"{got.name}: column {name}"


def assert_same_c3d(got: Path, ref: Path, rtol: float = RTOL, atol: float = ATOL) -> None:
    from phshape.io import read_take

    a, b = read_take(got), read_take(ref)
    np.testing.assert_array_equal(a.frame, b.frame, err_msg=f"{got.name}: frames")
    np.testing.assert_allclose(a.time, b.time, rtol=rtol, atol=atol, err_msg=f"{got.name}: time")
    assert a.columns == b.columns, f"{got.name}: labels"
    assert a.length_units == b.length_units, f"{got.name}: units"
    np.testing.assert_allclose(a.data, b.data, rtol=rtol, atol=atol, equal_nan=True,
                               err_msg=f"{got.name}: points")


def assert_same_manifest(got: Path, ref: Path) -> None:
    a, b = json.loads(got.read_text()), json.loads(ref.read_text())
    for key in ("command", "simulation"):
        assert a.get(key) == b.get(key), f"{got.name}: {key}"


def assert_same_folder(got: Path, ref: Path, rtol: float = RTOL, atol: float = ATOL) -> None:
    """Every file of ``ref`` is in ``got`` with the same content (see the module docstring)."""
    got, ref = Path(got), Path(ref)
    names = sorted(p.name for p in ref.iterdir())
    missing = [n for n in names if not (got / n).exists()]
    assert not missing, f"{got}: missing {missing}"
    for n in names:
        g, r = got / n, ref / n
        if n == "manifest.json":
            assert_same_manifest(g, r)
        elif r.suffix == ".parquet":
            assert_same_parquet(g, r, rtol, atol)
        elif r.suffix == ".c3d":
            assert_same_c3d(g, r, rtol, atol)
        else:
            assert_same_text(g, r, rtol, atol)
