"""``phshape compare-curves``."""

from __future__ import annotations

from pathlib import Path

import typer

from phshape.cli import new_run, run_command
from phshape.cli._common import (
    AnimateOpt,
    ChunkFramesOpt,
    ConfigOpt,
    DpiOpt,
    EnergyOpt,
    FigureFormatOpt,
    JobsOpt,
    OutOpt,
    OverwriteOpt,
    QuietOpt,
    SamplesOpt,
    SchedulerOpt,
    SelectionOpt,
    StrictOpt,
    TakesArg,
    TangentOpt,
    TracebackOpt,
    curve_options,
    epilog,
    figure_options,
    guard_out,
    load_calibration,
    progress_bar,
    report_paths,
)


def compare_curves(
    takes: list[str] = TakesArg,
    config: Path = ConfigOpt,
    curves: str = typer.Option(None, "--curves", help=(
        "Comma-separated curves to compare (default: hermite,bezier,cubic-ph,quintic-ph,arc; "
        "quintic-ph-cal is added by --calibration).")),
    out: Path = OutOpt,
    selection: str = SelectionOpt,
    energy: str = EnergyOpt,
    tangent_scale: str = TangentOpt,
    samples: int = SamplesOpt,
    calibration: Path = typer.Option(None, "--calibration", exists=True, dir_okay=False,
                                     help="calibration.json: adds the curve quintic-ph-cal."),
    jobs: int = JobsOpt,
    scheduler: str = SchedulerOpt,
    chunk_frames: int = ChunkFramesOpt,
    overwrite: bool = OverwriteOpt,
    quiet: bool = QuietOpt,
    strict: bool = StrictOpt,
    figure_format: str = FigureFormatOpt,
    dpi: int = DpiOpt,
    animate: bool = AnimateOpt,
    traceback: bool = TracebackOpt,
) -> None:
    """Compare curve families by the distance of the tracked levels to each curve.

    The thesis's chapter 3 for your robot: errors.parquet/.csv (frame, curve, level,
    distance_mm), summary.csv (Table 3.3 with best counts and Table 3.4 time per posture),
    summary_levels.csv, figures/ and report.md/.html with the headline first.
    """
    from phshape.pipeline.compare import compare_curves as run

    opts = curve_options(selection, energy, tangent_scale, samples)
    cal = load_calibration(calibration)
    guard_out(out, takes, config, [calibration], overwrite=overwrite, traceback=traceback)
    figs = figure_options(figure_format, dpi)
    with progress_bar(quiet, "compare-curves") as prog:
        res = run_command(run, takes, config, curves, opts, out,
                          run=new_run(strict=strict, jobs=jobs, progress=prog, scheduler=scheduler),
                          overwrite=overwrite, calibration=cal,
                          traceback=traceback, figures=figs, animate=animate,
                          chunk_frames=chunk_frames)
    report_paths(out, quiet, res.headline)


def register(app: typer.Typer) -> None:
    """Add this module's command(s) to ``app``."""
    app.command("compare-curves", epilog=epilog(
        "phshape compare-curves data/cbha_trajectory --out results/compare"))(compare_curves)
