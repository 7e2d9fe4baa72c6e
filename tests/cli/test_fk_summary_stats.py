"""fk's summary.csv statistics recomputed from tips.parquet (std with ddof 1, as compare-curves)."""

from __future__ import annotations

import numpy as np
import pandas as pd
from support.takes import DATA, cut_take
from typer.testing import CliRunner

from phshape.cli import app


def test_fk_summary_std_is_the_sample_std_of_the_tip_errors(tmp_path):
    take = cut_take(DATA / "cbha_trajectory", tmp_path / "take", 12)
    out = tmp_path / "fk"
    res = CliRunner().invoke(app, ["fk", str(take), "--methods", "arc", "--out", str(out),
                                   "--quiet"])
    assert res.exit_code == 0, res.output
    tips = pd.read_parquet(out / "tips.parquet")
    err = tips.loc[tips.method == "arc", "err_mm"].dropna().to_numpy()
    assert err.size == 12
    row = pd.read_csv(out / "summary.csv").set_index("method").loc["arc"]
    # 12 frames: ddof 1 and ddof 0 differ by sqrt(12 / 11) = 4.4 %, far above the rtol
    np.testing.assert_allclose(row.std_err_mm, np.std(err, ddof=1), rtol=1e-9)
    np.testing.assert_allclose(row.mean_err_mm, err.mean(), rtol=1e-9)
    np.testing.assert_allclose(row.max_err_mm, err.max(), rtol=1e-9)
