"""``phshape ik`` and ``phshape fk``."""

from __future__ import annotations

from pathlib import Path

import typer

from phshape.cli import run_command
from phshape.cli._common import (
    TAKES_HELP, ConfigOpt, EnergyOpt, JobsOpt, OutOpt, OverwriteOpt, QuietOpt, SelectionOpt,
    TangentOpt, TracebackOpt, check_choice, curve_options, progress_bar, report_paths,
)

LengthsOpt = typer.Option(None, "--lengths", exists=True, dir_okay=False, help=(
    "Potentiometer table (CSV/Parquet: frame, L1..L3, l1..l3 in mm) instead of the config's "
    "[lengths] table."))


def register(app: typer.Typer) -> None:
    from phshape.kinematics import FK_METHODS, IK_METHODS

    @app.command("ik")
    def ik(
        takes: list[str] = typer.Argument(..., help=TAKES_HELP),
        config: Path = ConfigOpt,
        lengths: Path = LengthsOpt,
        methods: str = typer.Option("ph,pcc-nr", "--methods", help=(
            f"Comma-separated IK methods: {', '.join(IK_METHODS)}.")),
        out: Path = OutOpt,
        selection: str = SelectionOpt,
        energy: str = EnergyOpt,
        tangent_scale: str = TangentOpt,
        pcc_tangent: bool = typer.Option(False, "--pcc-tangent", help=(
            "pcc-nr: solve for the tip direction too (default: position only, as the thesis).")),
        pcc_start: str = typer.Option("straight", "--pcc-start", help=(
            "pcc-nr initial guess: straight (every frame from the straight pose) or sequential "
            "(from the previous frame's solution).")),
        jobs: int = JobsOpt,
        overwrite: bool = OverwriteOpt,
        quiet: bool = QuietOpt,
        traceback: bool = TracebackOpt,
    ) -> None:
        """Inverse kinematics: tube lengths from each frame's tip pose, against the potentiometers.

        Writes lengths.parquet (frame, method, L1..L3, l1..l3, status, time_us), summary.csv
        (method, tube, min/max/mean error, time per sample: thesis Tables 4.1 and 4.2), figures
        of every length over the take (Figs. 4.7-4.9) and report.md/.html.
        """
        from phshape.pipeline.kinematics import ik as run

        check_choice(pcc_start, "--pcc-start", ["straight", "sequential"])
        opts = curve_options(selection, energy, tangent_scale, 50)
        pcc = {"use_tangent": pcc_tangent, "warm_start": pcc_start}
        with progress_bar(quiet, "ik") as prog:
            res = run_command(run, takes, config, methods, opts, out, jobs=jobs, overwrite=overwrite,
                              lengths_file=lengths, pcc_options=pcc, progress=prog,
                              traceback=traceback)
        report_paths(out, quiet, res.headline)

    @app.command("fk")
    def fk(
        takes: list[str] = typer.Argument(..., help=TAKES_HELP),
        config: Path = ConfigOpt,
        lengths: Path = LengthsOpt,
        methods: str = typer.Option("ph,arc", "--methods", help=(
            f"Comma-separated FK methods: {', '.join(FK_METHODS)}.")),
        out: Path = OutOpt,
        selection: str = SelectionOpt,
        energy: str = EnergyOpt,
        tangent_scale: str = TangentOpt,
        jobs: int = JobsOpt,
        overwrite: bool = OverwriteOpt,
        quiet: bool = QuietOpt,
        traceback: bool = TracebackOpt,
    ) -> None:
        """Forward kinematics: tip positions from the measured tube lengths, against the tracked tip.

        `ph` imposes the tracked tip direction (PH-FKM cannot be solved without it); `arc` uses the
        six lengths. Writes tips.parquet, summary.csv (method, mean/std/max error, time per
        sample: thesis Table 4.3), the trajectory figure (Fig. 4.14) and report.md/.html.
        """
        from phshape.pipeline.kinematics import fk as run

        opts = curve_options(selection, energy, tangent_scale, 50)
        with progress_bar(quiet, "fk") as prog:
            res = run_command(run, takes, config, methods, opts, out, jobs=jobs, overwrite=overwrite,
                              lengths_file=lengths, progress=prog, traceback=traceback)
        report_paths(out, quiet, res.headline)
