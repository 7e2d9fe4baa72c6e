"""fk's report tells model bias (residual far above the stated noise) from noise amplification."""

from __future__ import annotations

import pandas as pd
from support.takes import DATA, cut_take
from typer.testing import CliRunner

from phshape.cli import app


def test_the_report_names_ph6s_model_bias_and_not_phs(tmp_path):
    take = cut_take(DATA / "cbha_trajectory", tmp_path / "take", 30)
    out = tmp_path / "fk"
    res = CliRunner().invoke(app, ["fk", str(take), "--methods", "ph,ph6", "--out", str(out),
                                   "--quiet"])
    assert res.exit_code == 0, res.output
    tips = pd.read_parquet(out / "tips.parquet")
    med = tips.groupby("method").residual_mm.median()
    # ph solves three lengths exactly; ph6's six lengths leave a residual far above 0.2 mm
    assert med["ph"] < 1e-6 and med["ph6"] > 0.4
    report = (out / "report.md").read_text()
    assert "`ph6`: the median residual" in report and "model bias" in report
    assert "`ph`: the median residual" not in report
