"""``phshape chain``: shapes of a multi-link chain (thesis chapter 5)."""

from __future__ import annotations

from pathlib import Path

import typer

from phshape.cli import new_run, run_command
from phshape.cli._common import (
    DpiOpt,
    EnergyOpt,
    FigureFormatOpt,
    OutOpt,
    OverwriteOpt,
    QuietOpt,
    SamplesOpt,
    StrictOpt,
    TracebackOpt,
    check_choice,
    epilog,
    figure_options,
    guard_out,
    progress_bar,
    report_paths,
)
from phshape.pipeline.curve import ENERGIES, SELECTIONS, TANGENT_SCALES


def chain(
    take: str = typer.Argument(..., help="Take file (Motive CSV or phshape Parquet) or a "
                                         "folder holding a take.csv."),
    config: Path = typer.Option(None, "--config", "-c", exists=True, dir_okay=False, help=(
        "Chain config (TOML, see docs/chain.md). Default: the chain.toml beside the take.")),
    out: Path = OutOpt,
    tangent_scale: str = typer.Option(None, "--tangent-scale", help=(
        "Tangent magnitudes of every link: chord (|Pf-Ps|), length (the link's length_mm) "
        "or raw. Default: each link's tangent_scale in the config, else chord.")),
    selection: str = typer.Option("min-energy", "--selection", help=(
        "Quintic PH free angles: min-energy (default), cc or zero.")),
    energy: str = EnergyOpt,
    samples: int = SamplesOpt,
    overwrite: bool = OverwriteOpt,
    quiet: bool = QuietOpt,
    strict: bool = StrictOpt,
    figure_format: str = FigureFormatOpt,
    dpi: int = DpiOpt,
    traceback: bool = TracebackOpt,
) -> None:
    """Reconstruct a chain of soft links, one quintic PH curve per link (C1 or C0 joints).

    Writes shapes.parquet, backbone.parquet, errors.parquet/.csv, summary.csv (mean and max
    marker distance per link), figures/, report.md, report.html and manifest.json to OUT.
    """
    from phshape.pipeline.chain import ChainOptions
    from phshape.pipeline.chain import chain as run

    check_choice(tangent_scale, "--tangent-scale", TANGENT_SCALES)
    check_choice(selection, "--selection", SELECTIONS)
    check_choice(energy, "--energy", ENERGIES)
    opts = ChainOptions(tangent_scale=tangent_scale, selection=selection, energy=energy,
                        samples=samples)
    guard_out(out, [take], None, [config], overwrite=overwrite, traceback=traceback)
    figs = figure_options(figure_format, dpi)
    with progress_bar(quiet, "chain") as prog:
        res = run_command(run, take, config, out, opts, overwrite=overwrite, progress=prog,
                          figures=figs, run=new_run(strict=strict), traceback=traceback)
    report_paths(out, quiet, res.headline)


def register(app: typer.Typer) -> None:
    """Add the ``chain`` command to ``app``."""
    app.command("chain", epilog=epilog(
        "phshape chain data/two_arm_rope --config data/two_arm_rope/chain.toml --out results/chain"))(chain)
