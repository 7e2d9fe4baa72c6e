"""``phshape calibrate``."""

from __future__ import annotations

from pathlib import Path

import typer

from phshape.cli import new_run, run_command
from phshape.cli._common import (
    TAKES_HELP,
    ConfigOpt,
    DpiOpt,
    EnergyOpt,
    FigureFormatOpt,
    OverwriteOpt,
    QuietOpt,
    SelectionOpt,
    StrictOpt,
    TangentOpt,
    TracebackOpt,
    check_choice,
    curve_options,
    epilog,
    figure_options,
    guard_out,
    progress_bar,
    report_paths,
)


def calibrate(
    takes: list[str] = typer.Argument(..., metavar="TAKE...", help=TAKES_HELP + " Used for training."),
    config: Path = ConfigOpt,
    out: Path = typer.Option(..., "--out", "-o", help="Model folder: calibration.json, report, figures."),
    method: str = typer.Option("thesis", "--method", help=(
        "thesis: move P2 (h <= 0.5) or P3 so the curve passes through the tracked junction "
        "(eqs. 3.114-3.118); least-squares: move P2 and P3 to fit every tracked level. Both "
        "run-time models are fitted; this chooses the default applied.")),
    holdout: list[str] = typer.Option([], "--holdout", help=(
        "Take(s) not used for training, for the before/after table (thesis Table 3.5). "
        "Repeat the option for several.")),
    hidden: int = typer.Option(None, "--hidden", min=1, metavar="N", help=(
        "Neurons in each network's hidden layer (the thesis's: 10). Default: chosen among "
        "5, 10, 20, 40 by validation error.")),
    seed: int = typer.Option(0, "--seed", help="Seed of the 70/15/15 split and the initial weights."),
    max_epochs: int = typer.Option(1000, "--max-epochs", min=1, metavar="N", help=(
        "Levenberg-Marquardt epoch limit of every network (validation early stopping usually "
        "ends training sooner).")),
    use_lengths: bool = typer.Option(None, "--use-lengths/--no-lengths", help=(
        "Give the run-time models the actuator lengths to the junctions: the section-1 "
        "potentiometer lengths of the CBHA, the columns Lk_a (actuator a of section k) of every "
        "section but the last for an N-section arm (default: when the config has a [lengths] table).")),
    selection: str = SelectionOpt,
    energy: str = EnergyOpt,
    tangent_scale: str = TangentOpt,
    overwrite: bool = OverwriteOpt,
    quiet: bool = QuietOpt,
    strict: bool = StrictOpt,
    figure_format: str = FigureFormatOpt,
    dpi: int = DpiOpt,
    traceback: bool = TracebackOpt,
) -> None:
    """Fit the junction-point calibration of the quintic PH shape (thesis section 3.8).

    With several tracked junctions (an N-section arm, `section = k` on each junction level)
    the thesis rule is applied per junction and the least-squares variant fits every level;
    see docs/calibration.md.

    Writes OUT/calibration.json (networks, scaling, training hashes, MSE per set, the config
    it expects; JSON, never a pickle), report.md/.html with learning curves and, with
    --holdout, the before/after table of Table 3.5. Apply it with `phshape reconstruct
    --calibration` or `phshape compare-curves --calibration` (adds quintic-ph-cal).
    """
    from phshape.pipeline.calibrate import calibrate as run

    check_choice(method, "--method", ["thesis", "least-squares"])
    opts = curve_options(selection, energy, tangent_scale, 50)
    guard_out(out, [*takes, *holdout], config, overwrite=overwrite, traceback=traceback)
    figs = figure_options(figure_format, dpi)
    with progress_bar(quiet, "calibrate") as prog:
        res = run_command(run, takes, config, out, method=method, holdout=holdout,
                          hidden=hidden, seed=seed, use_lengths=use_lengths, opts=opts,
                          max_epochs=max_epochs,
                          overwrite=overwrite, progress=prog, figures=figs,
                          run=new_run(strict=strict), traceback=traceback)
    report_paths(out, quiet, res.headline)


def register(app: typer.Typer) -> None:
    """Add this module's command(s) to ``app``."""
    app.command("calibrate", epilog=epilog(
        "phshape calibrate data/cbha_workspace --holdout data/cbha_trajectory --out results/calibration"))(calibrate)
