"""``phshape calibrate-fk``: fit the PH-FKM length-bias calibration (issue 16)."""

from __future__ import annotations

from pathlib import Path

import typer

from phshape.cli import new_run, run_command
from phshape.cli._common import (
    TAKES_HELP,
    ConfigOpt,
    OverwriteOpt,
    QuietOpt,
    StrictOpt,
    TracebackOpt,
    epilog,
    guard_out,
    progress_bar,
    report_paths,
)


def calibrate_fk(
    takes: list[str] = typer.Argument(..., metavar="TAKE...", help=TAKES_HELP + (
        " Calibration takes: a tracked tip and the six potentiometer lengths (a [lengths] "
        "table with total and section1 columns), covering the postures FK will see.")),
    config: Path = ConfigOpt,
    out: Path = typer.Option(..., "--out", "-o", metavar="DIR", help=(
        "Model folder: length_bias.json, lambda_search.csv, report.md/.html, manifest.json. "
        "Refused when it is an input or holds one, and when not empty unless --overwrite and "
        "phshape wrote it.")),
    overwrite: bool = OverwriteOpt,
    quiet: bool = QuietOpt,
    strict: bool = StrictOpt,
    traceback: bool = TracebackOpt,
) -> None:
    """Fit the length-bias calibration of PH-FKM on takes with tracked tips and potentiometers.

    At the tracked tip, the min-energy PH backbone's six tube lengths differ from the measured
    ones by a smooth pose-dependent bias; a ridge regression in the measured lengths and the
    tip direction (penalty by 5-fold cross-validation) predicts it. Writes OUT/length_bias.json
    (strict JSON: the robot, the takes, the cross-validation table, the features' range, the
    model) and report.md/.html. Apply it with `phshape fk --methods ph6-cal
    --length-calibration OUT/length_bias.json` (also ph6-traj-cal, ph-cal, ph-traj-cal). It
    holds only inside the calibration takes' range of postures.
    """
    from phshape.pipeline.fk_calibration import calibrate_fk as run

    guard_out(out, takes, config, overwrite=overwrite, traceback=traceback)
    with progress_bar(quiet, "calibrate-fk") as prog:
        res = run_command(run, takes, config, out, overwrite=overwrite, progress=prog,
                          run=new_run(strict=strict), traceback=traceback)
    report_paths(out, quiet, res.headline)


def register(app: typer.Typer) -> None:
    """Add this module's command(s) to ``app``."""
    app.command("calibrate-fk", epilog=epilog(
        "phshape calibrate-fk data/cbha_workspace --out results/fkcal"))(calibrate_fk)
