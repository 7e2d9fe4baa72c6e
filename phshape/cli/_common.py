"""Options and helpers shared by the capture-based commands."""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Iterator
from pathlib import Path

import typer

from phshape.cli import ExitStatus, fail, run_command

TAKES_HELP = ("Take files (Motive CSV, C3D or phshape Parquet), folders holding a take.csv (or take.c3d), or glob "
              "patterns (quote them).")

ConfigOpt = typer.Option(None, "--config", "-c", help=(
    "Robot/take config (TOML, see configs/cbha.toml). Default: the config.toml beside each take."),
    exists=True, dir_okay=False)
OutOpt = typer.Option(..., "--out", "-o", help="Output folder (refused if not empty, unless --overwrite).")
JobsOpt = typer.Option(1, "--jobs", "-j", min=1, help="Worker processes (one take per process).")
OverwriteOpt = typer.Option(False, "--overwrite", help="Replace a non-empty output folder.")
QuietOpt = typer.Option(False, "--quiet", "-q", help="No progress bar and no summary on stdout.")
TracebackOpt = typer.Option(False, "--traceback", help="Show the Python traceback on errors.")
TangentOpt = typer.Option("chord", "--tangent-scale", help=(
    "Tangent magnitudes: chord (|Pf-Ps|), length (potentiometer mean, else the config's nominal "
    "length) or raw (as given, unit)."))
SelectionOpt = typer.Option(None, "--selection", help=(
    "quintic-ph free angles: min-energy (default; global minimum of the energy), cc (Farouki et al. "
    "2008 closed form) or zero (all angles zero in standard form)."))
EnergyOpt = typer.Option("bending", "--energy", help=(
    "Energy minimised by min-energy: bending (∫κ² ds) or total (∫(κ²+τ²) ds, thesis eq. 3.109)."))
SamplesOpt = typer.Option(50, "--samples", min=2, help="Backbone samples per frame in the outputs.")
FigureFormatOpt = typer.Option("png", "--figure-format", help=(
    "Figure files: png, svg, pdf or a comma-separated subset (e.g. png,pdf). SVG and PDF are "
    "vector files with the text kept as text."))
DpiOpt = typer.Option(200, "--dpi", min=20, max=1200, help="Resolution of the PNG figures (dots per inch).")
AnimateOpt = typer.Option(False, "--animate", help=(
    "Also write figures/animation.gif: the backbone(s) and tracked points over the take (at "
    "most 300 frames, frame number and time on each), embedded in the report."))


@contextlib.contextmanager
def progress_bar(quiet: bool, label: str) -> Iterator:
    """A rich progress bar on a terminal; a no-op callback otherwise."""
    if quiet or not sys.stderr.isatty():
        yield lambda stage, done, total: None
        return
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    with Progress(TextColumn(f"[bold]{label}[/] {{task.description}}"), BarColumn(),
                  MofNCompleteColumn(), TimeElapsedColumn(), transient=True) as prog:
        tasks: dict = {}

        def update(stage: str, done: int, total: int) -> None:
            if stage not in tasks:
                tasks[stage] = prog.add_task(stage, total=total)
            prog.update(tasks[stage], completed=done, total=total)

        yield update


def check_choice(value: str | None, name: str, valid: list[str]) -> None:
    if value is not None and value not in valid:
        fail(f"{name}: {value!r} is not one of {', '.join(valid)}.", ExitStatus.BAD_INPUT)


def curve_options(selection, energy, tangent_scale, samples, min_length=None, max_length=None):
    from phshape.pipeline.common import CurveOptions

    check_choice(selection, "--selection", ["min-energy", "cc", "zero"])
    check_choice(energy, "--energy", ["bending", "total"])
    check_choice(tangent_scale, "--tangent-scale", ["chord", "length", "raw"])
    return CurveOptions(selection=selection, energy=energy, tangent_scale=tangent_scale,
                        samples=samples, min_length=min_length, max_length=max_length)


def figure_options(figure_format: str, dpi: int):
    """--figure-format and --dpi as a FigureOptions (exit 3 on a bad format)."""
    from phshape.errors import InputError
    from phshape.pipeline.figures import FigureOptions, parse_formats

    try:
        return FigureOptions(parse_formats(figure_format), dpi)
    except InputError as exc:
        fail(str(exc), ExitStatus.BAD_INPUT)


@contextlib.contextmanager
def drawing(figure_format: str, dpi: int) -> Iterator:
    """Every figure saved inside the block uses --figure-format and --dpi."""
    from phshape.pipeline.figures import figure_output

    with figure_output(figure_options(figure_format, dpi)) as opts:
        yield opts


def load_calibration(path: Path | None):
    if path is None:
        return None
    from phshape.pipeline.calibrate import load_calibration_for_apply

    return run_command(load_calibration_for_apply, path)


def report_paths(out: Path, quiet: bool, headline: str) -> None:
    if quiet:
        return
    typer.echo(headline)
    rep = Path(out) / "report.html"
    if rep.exists():
        typer.echo(f"report: {Path(out) / 'report.md'} (and report.html)")
