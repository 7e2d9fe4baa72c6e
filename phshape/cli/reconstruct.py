"""``phshape reconstruct``."""

from __future__ import annotations

from pathlib import Path

import typer

from phshape.cli import run_command
from phshape.cli._common import (
    TAKES_HELP, ConfigOpt, EnergyOpt, JobsOpt, OutOpt, OverwriteOpt, QuietOpt, SamplesOpt,
    SelectionOpt, TangentOpt, TracebackOpt, curve_options, load_calibration, progress_bar,
    report_paths,
)


def register(app: typer.Typer) -> None:
    from phshape.curves import CURVE_FAMILIES

    families = ", ".join(CURVE_FAMILIES)

    @app.command("reconstruct")
    def reconstruct(
        takes: list[str] = typer.Argument(..., help=TAKES_HELP),
        config: Path = ConfigOpt,
        curve: str = typer.Option("quintic-ph", "--curve", help=f"Curve family: {families}."),
        out: Path = OutOpt,
        selection: str = SelectionOpt,
        energy: str = EnergyOpt,
        tangent_scale: str = TangentOpt,
        samples: int = SamplesOpt,
        min_length: float = typer.Option(None, "--min-length", help="quintic-ph: lower bound on the backbone length (mm), thesis eq. 3.107."),
        max_length: float = typer.Option(None, "--max-length", help="quintic-ph: upper bound on the backbone length (mm)."),
        calibration: Path = typer.Option(None, "--calibration", exists=True, dir_okay=False,
                                         help="calibration.json from `phshape calibrate`: reconstruct the calibrated quintic PH shape."),
        jobs: int = JobsOpt,
        overwrite: bool = OverwriteOpt,
        quiet: bool = QuietOpt,
        traceback: bool = TracebackOpt,
    ) -> None:
        """Reconstruct the backbone of every frame of one or more takes with one curve family.

        Writes shapes.parquet (one row per frame), backbone.parquet (N samples per frame),
        figures/, report.md, report.html and manifest.json (per take under OUT/<take>/ when
        several takes are given).
        """
        from phshape.pipeline.reconstruct import reconstruct as run

        opts = curve_options(selection, energy, tangent_scale, samples, min_length, max_length)
        cal = load_calibration(calibration)
        family = "quintic-ph-cal" if cal is not None else curve
        if cal is not None and curve != "quintic-ph":
            from phshape.cli import fail
            fail("--calibration applies to --curve quintic-ph only.")
        with progress_bar(quiet, "reconstruct") as prog:
            res = run_command(run, takes, config, family, opts, out, jobs=jobs,
                              overwrite=overwrite, calibration=cal, progress=prog,
                              traceback=traceback)
        report_paths(out, quiet, res.headline)
