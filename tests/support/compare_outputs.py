"""Two compare-curves / reconstruct run folders compared file by file (the chunked-run tests)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq

#: Lines of report.md that differ between two runs: timings (µs per posture, seconds), the
#: curve rows of the table with the time column, the date and the command line.
TIMED = ("µs", " s (", "| hermite |", "| bezier |", "| cubic-ph |", "| quintic-ph |", "| arc |",
         "- date:", "- command line:")

RTOL = 1e-13


def same_frame(a: pd.DataFrame, b: pd.DataFrame, what: str) -> None:
    assert list(a.columns) == list(b.columns), what
    assert list(a.dtypes) == list(b.dtypes), what
    for col in a.columns:
        if pd.api.types.is_float_dtype(a[col]):
            np.testing.assert_allclose(b[col].to_numpy(), a[col].to_numpy(), rtol=RTOL, atol=0,
                                       equal_nan=True, err_msg=f"{what}: {col}")
        else:
            assert a[col].tolist() == b[col].tolist(), f"{what}: {col}"


def same_table(a: Path, b: Path) -> None:
    assert pq.read_schema(a).equals(pq.read_schema(b), check_metadata=True), a.name
    same_frame(pd.read_parquet(a), pd.read_parquet(b), a.name)


def same_csv(a: Path, b: Path, drop: tuple = ()) -> None:
    same_frame(pd.read_csv(a).drop(columns=list(drop)), pd.read_csv(b).drop(columns=list(drop)),
               a.name)


def report_lines(folder: Path) -> list[str]:
    return [ln for ln in (folder / "report.md").read_text().splitlines()
            if not any(t in ln for t in TIMED)]


def same_compare_outputs(one: Path, many: Path) -> None:
    """compare-curves outputs alike: tables, LaTeX, figures (bytes), report, manifest counts."""
    man = json.loads((many / "manifest.json").read_text())
    ref = json.loads((one / "manifest.json").read_text())
    assert man["frames"] == ref["frames"]
    assert man.get("postures") == ref.get("postures")
    for name in ("errors.parquet", "truth_errors.parquet"):
        if (one / name).exists() or (many / name).exists():
            same_table(one / name, many / name)
    for name in ("errors.csv", "summary_levels.csv", "paired.csv"):
        same_csv(one / name, many / name)
    same_csv(one / "summary.csv", many / "summary.csv", drop=("time_per_posture_us",))
    for name in ("summary_levels.tex", "paired.tex"):  # 3 significant digits
        assert (one / name).read_text() == (many / name).read_text(), name
    # figures drawn from the same numbers and the same chosen postures: the same bytes
    pngs = sorted((one / "figures").glob("*.png"))
    assert pngs
    for png in pngs:
        assert png.read_bytes() == (many / "figures" / png.name).read_bytes(), png.name
    assert report_lines(one) == report_lines(many)
    assert not (one / ".phshape-scratch").exists() and not (many / ".phshape-scratch").exists()


def same_reconstruct_outputs(one: Path, many: Path) -> None:
    """reconstruct outputs alike: tables, figures (bytes; the shapes figure reads its backbones
    back from backbone.parquet) and report."""
    for name in ("shapes.parquet", "backbone.parquet", "errors.parquet", "truth_errors.parquet"):
        same_table(one / name, many / name)
    same_csv(one / "errors.csv", many / "errors.csv")
    same_csv(one / "summary.csv", many / "summary.csv", drop=("time_per_posture_us",))
    for fig in sorted((one / "figures").glob("*.*")):
        assert fig.read_bytes() == (many / "figures" / fig.name).read_bytes(), fig.name
    assert report_lines(one) == report_lines(many)
