"""Options and helpers shared by the commands: each shared option is declared once, here.

Choice lists come from the registries through :mod:`phshape.pipeline.curve` (never retyped).
Every command's help ends with :func:`epilog`: one runnable example and the exit codes.
"""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Iterator, Sequence
from pathlib import Path

import typer

from phshape.cli import ExitStatus, fail, run_command
from phshape.pipeline.common import CurveOptions, guard_output
from phshape.pipeline.curve import ENERGIES, SELECTIONS, TANGENT_SCALES

EXIT_CODES = ("Exit codes: 0 done; 1 internal error; 2 usage; 3 bad input, nothing written (also "
              "what the operating system refused); 4 partial: some takes failed (manifest.json "
              "failed_takes); 130 interrupted.")


def epilog(example: str) -> str:
    """The end of every command's help: one runnable example (kept on one line) and exit codes."""
    return f"\b\nExample:\n  {example}\n\n{EXIT_CODES}"


def _or_list(values: Sequence[str]) -> str:
    values = list(values)
    return ", ".join(values[:-1]) + " or " + values[-1] if len(values) > 1 else values[0]


TAKES_HELP = ("Take files (Motive CSV, C3D or phshape Parquet), folders holding a take, or glob "
              "patterns matching either (quote them; ** recurses).")
TakesArg = typer.Argument(..., help=TAKES_HELP, metavar="TAKE...", show_default=False)

ConfigOpt = typer.Option(None, "--config", "-c", metavar="FILE", help=(
    "Robot/take config (TOML, see configs/cbha.toml). Default: the config.toml beside each take."),
    exists=True, dir_okay=False)
OutOpt = typer.Option(..., "--out", "-o", metavar="DIR", help=(
    "Output folder. Refused when it is an input or holds one, and when not empty unless "
    "--overwrite and phshape wrote it."))
JobsOpt = typer.Option(1, "--jobs", "-j", min=1, metavar="N", help=(
    "Worker processes: one take per process, or one take's curve chunks over N processes."))
SchedulerOpt = typer.Option(None, "--scheduler", metavar="ADDRESS", help=(
    "Run the takes (or one take's curve chunks) on a Dask cluster, e.g. tcp://host:8786 (pip "
    "install 'phshape[cluster]'; docs/cluster.md); the outputs equal --jobs 1."))
ChunkFramesOpt = typer.Option(None, "--chunk-frames", min=1, metavar="N", help=(
    "Frames with a pose processed at a time (default 8192, rounded up to a multiple of 1024): "
    "memory stays bounded on takes of any length; the outputs are the same for every N."))
OverwriteOpt = typer.Option(False, "--overwrite", help=(
    "Replace the output folder of an earlier phshape run (never a folder phshape did not write)."))
QuietOpt = typer.Option(False, "--quiet", "-q", help="No progress bar and no summary on stdout.")
TracebackOpt = typer.Option(False, "--traceback", help=(
    "Show the Python traceback of any error instead of the one-line message."))
StrictOpt = typer.Option(False, "--strict", help=(
    "Treat warnings (cut export, frame gaps, library warnings) as errors: exit 3."))
TangentOpt = typer.Option("chord", "--tangent-scale", metavar="NAME", help=(
    f"Tangent magnitudes, {_or_list(TANGENT_SCALES)}: chord is |Pf-Ps|, length the "
    "potentiometer mean (else the config's nominal length), raw the tangents as given."))
SelectionOpt = typer.Option(None, "--selection", metavar="NAME", help=(
    f"quintic-ph free angles, {_or_list(SELECTIONS)}: min-energy is the global minimum of the "
    "energy (default), cc the Farouki et al. 2008 closed form, zero all angles zero in standard "
    "form."))
EnergyOpt = typer.Option("bending", "--energy", metavar="NAME", help=(
    f"Energy minimised by min-energy, {_or_list(ENERGIES)}: bending is the integral of "
    "curvature squared, total adds torsion squared (thesis eq. 3.109)."))
SamplesOpt = typer.Option(50, "--samples", min=2, metavar="N",
                          help="Backbone samples per frame in the outputs.")
FigureFormatOpt = typer.Option("png", "--figure-format", metavar="LIST", help=(
    "Figure files: png, svg, pdf or a comma-separated subset (e.g. png,pdf). SVG and PDF are "
    "vector files with the text kept as text."))
DpiOpt = typer.Option(200, "--dpi", min=20, max=1200, metavar="N", help="Resolution of the PNG figures (dots per inch).")
AnimateOpt = typer.Option(False, "--animate", help=(
    "Also write figures/animation.gif: the backbone(s) and tracked points over the take (at "
    "most 300 frames, frame number and time on each), embedded in the report."))


@contextlib.contextmanager
def progress_bar(quiet: bool, label: str) -> Iterator:
    """Progress with an ETA per stage: a rich bar on a terminal, a no-op callback otherwise."""
    if quiet or not sys.stderr.isatty():
        yield lambda stage, done, total: None
        return
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    with Progress(TextColumn(f"[bold]{label}[/] {{task.description}}"), BarColumn(),
                  MofNCompleteColumn(), TimeElapsedColumn(), TextColumn("ETA"),
                  TimeRemainingColumn(), transient=True) as prog:
        tasks: dict = {}

        def update(stage: str, done: int, total: int) -> None:
            if stage not in tasks:
                tasks[stage] = prog.add_task(stage, total=total)
            prog.update(tasks[stage], completed=done, total=total)

        yield update


def check_choice(value: str | None, name: str, valid: Sequence[str]) -> None:
    if value is not None and value not in valid:
        fail(f"{name}: {value!r} is not one of {', '.join(valid)}.", ExitStatus.USAGE)


def curve_options(selection, energy, tangent_scale, samples, min_length=None, max_length=None):
    check_choice(selection, "--selection", SELECTIONS)
    check_choice(energy, "--energy", ENERGIES)
    check_choice(tangent_scale, "--tangent-scale", TANGENT_SCALES)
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


def guard_out(out: Path, takes, config=None, files=(), *, overwrite: bool,
              traceback: bool = False) -> None:
    """Before anything is written: refuse an --out that is (or holds) an input, or is not ours."""
    run_command(guard_output, out, takes, config, list(files), overwrite, traceback=traceback,
                quiet=True)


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
