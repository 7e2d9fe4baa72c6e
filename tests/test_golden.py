"""Golden outputs: the tables the main commands write on a cut of the bundled take are unchanged.

This protects refactors: a change that moves code must not move numbers. The stored tables are
in tests/golden/; timing columns are left out, and a solver's diagnostics (`iterations`)
are checked for presence only. New columns may appear (they are added
contracts); stored columns must keep their names, dtypes' kind and values (strings and integers
exactly, floats to rtol 1e-9 / atol 1e-6 mm, which is far below anything a user reads and above
floating-point reordering). A deliberate change of results regenerates the files with
``PHSHAPE_REGEN_GOLDEN=1 python -m pytest tests/test_golden.py`` and says why in its commit.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from support.takes import DATA, cut_take
from typer.testing import CliRunner

from phshape.cli import app

GOLDEN = Path(__file__).with_name("golden")
TIMING = ("time_us", "time_per_posture_us", "time_per_sample_us")
# a solver's diagnostics are not results: its iteration count depends on the BLAS and on
# scipy's release (ik's `iterations` went 8 -> 11 in one frame with scipy 1.17.1); whether it
# converged, and the lengths it found, are compared
DIAGNOSTIC = ("iterations",)
REGEN = os.environ.get("PHSHAPE_REGEN_GOLDEN") == "1"

# (name, command args after the take, {output file: golden file})
RUNS = [
    ("compare", ["compare-curves", "{take}", "--out", "{out}"],
     ["summary.csv", "summary_levels.csv", "errors.csv"]),
    ("reconstruct", ["reconstruct", "{take}", "--out", "{out}"], ["shapes.parquet"]),
    ("reconstruct_cc", ["reconstruct", "{take}", "--curve", "quintic-ph", "--selection", "cc",
                        "--out", "{out}"], ["shapes.parquet"]),
    ("ik", ["ik", "{take}", "--methods", "ph,pcc-nr", "--out", "{out}"],
     ["lengths.parquet", "summary.csv"]),
    ("fk", ["fk", "{take}", "--methods", "ph,arc", "--out", "{out}"],
     ["tips.parquet", "summary.csv"]),
]


@pytest.fixture(scope="module")
def take(tmp_path_factory) -> Path:
    return cut_take(DATA / "cbha_trajectory", tmp_path_factory.mktemp("golden") / "traj40", 40)


def _read(path: Path, tmp: Path) -> pd.DataFrame:
    """The table as the golden CSV would store it (a CSV round trip, so both sides read alike)."""
    df = pd.read_parquet(path) if path.suffix == ".parquet" else pd.read_csv(path)
    df = df[[c for c in df.columns if c not in TIMING]]
    csv = tmp / f"{path.stem}.golden.csv"
    df.to_csv(csv, index=False, float_format="%.17g")
    return pd.read_csv(csv)


def _golden_name(run: str, file: str) -> Path:
    return GOLDEN / f"{run}__{Path(file).stem}.csv"


@pytest.mark.slow
@pytest.mark.parametrize(("run", "args", "files"), RUNS, ids=[r[0] for r in RUNS])
def test_outputs_match_the_golden_tables(run, args, files, take, tmp_path):
    out = tmp_path / run
    argv = [a.format(take=take, out=out) for a in args] + ["--quiet"]
    result = CliRunner().invoke(app, argv)
    assert result.exit_code == 0, result.output
    for file in files:
        got = _read(out / file, tmp_path)
        ref_path = _golden_name(run, file)
        if REGEN:
            GOLDEN.mkdir(exist_ok=True)
            (tmp_path / f"{Path(file).stem}.golden.csv").replace(ref_path)
            continue
        ref = pd.read_csv(ref_path)
        missing = [c for c in ref.columns if c not in got.columns]
        assert not missing, f"{run}/{file}: columns gone: {missing}"
        assert len(got) == len(ref), f"{run}/{file}: {len(got)} rows, golden {len(ref)}"
        for col in ref.columns:
            if col in DIAGNOSTIC:       # present (a contract), its value not compared
                continue
            a, b = ref[col], got[col]
            if pd.api.types.is_float_dtype(a) or pd.api.types.is_float_dtype(b):
                np.testing.assert_allclose(b.to_numpy(float), a.to_numpy(float), rtol=1e-9,
                                           atol=1e-6, equal_nan=True,
                                           err_msg=f"{run}/{file}: column {col}")
            else:
                assert a.astype(str).tolist() == b.astype(str).tolist(), (
                    f"{run}/{file}: column {col} differs")


def test_golden_tables_are_stored():
    """The golden folder holds every table the runs compare (so the slow test cannot pass empty)."""
    expected = {_golden_name(run, f).name for run, _, files in RUNS for f in files}
    stored = {p.name for p in GOLDEN.glob("*.csv")}
    assert expected <= stored, f"missing golden tables: {sorted(expected - stored)}"
