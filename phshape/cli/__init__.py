"""Command-line interface (typer). The only package that imports typer.

Each command lives in its own module ``phshape/cli/<name>.py`` exposing ``register(app)``; the
module list below is the single place commands are wired in. Exceptions are mapped to exit codes
in one place (:func:`run_command`): 0 success, 1 internal error, 2 usage, 3 bad input/config,
4 partial result under ``--strict``.
"""

from __future__ import annotations

import enum
import importlib
import importlib.util
import logging
import sys
from collections.abc import Callable
from typing import Any

import typer

from phshape.errors import PhshapeError
from phshape.version import __version__


class ExitStatus(enum.IntEnum):
    """Process exit codes (httpie style)."""

    SUCCESS = 0
    ERROR = 1
    USAGE = 2
    BAD_INPUT = 3
    PARTIAL = 4


app = typer.Typer(
    name="phshape",
    help=(
        "Backbone shapes and kinematics of soft continuum arms from OptiTrack Motive takes, "
        "with Pythagorean-hodograph (PH) curves.\n\n"
        "Typical session: `phshape inspect take.csv` to see what is in a take, write a config "
        "(see configs/cbha.toml), then `phshape compare-curves take.csv --config robot.toml "
        "--out results/`."
    ),
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    context_settings={"help_option_names": ["-h", "--help"]},
)


def _version_callback(value: bool) -> None:
    if value:
        typer.echo(f"phshape {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: bool = typer.Option(
        False, "--version", callback=_version_callback, is_eager=True,
        help="Print the version and exit.",
    ),
    verbose: bool = typer.Option(False, "--verbose", "-v", help="Log progress details to stderr."),
) -> None:
    logging.basicConfig(
        level=logging.INFO if verbose else logging.WARNING,
        format="phshape: %(levelname)s: %(message)s",
    )


def fail(message: str, code: ExitStatus = ExitStatus.BAD_INPUT) -> None:
    """Print a one-line error to stderr and exit with ``code``."""
    typer.echo(f"phshape: error: {message}", err=True)
    raise typer.Exit(int(code))


def run_command(func: Callable[..., Any], *args: Any, traceback: bool = False, **kwargs: Any) -> Any:
    """Call a pipeline function, mapping phshape errors to exit code 3 with a one-line message."""
    try:
        return func(*args, **kwargs)
    except PhshapeError as exc:
        if traceback:
            raise
        fail(str(exc), ExitStatus.BAD_INPUT)
    except KeyboardInterrupt:
        typer.echo("phshape: interrupted; partial outputs were not kept", err=True)
        raise typer.Exit(130) from None


# Command modules, in the order they appear in --help.
_COMMAND_MODULES = [
    "curve",
    "inspect",
    "convert",
    "simulate",
    "reconstruct",
    "compare",
    "calibrate",
    "kinematics",
    "load_model",
    "chain",
    "hybrid",
]

for _name in _COMMAND_MODULES:
    _modname = f"{__name__}.{_name}"
    # Modules not written yet are skipped; an existing module that fails to import raises.
    if importlib.util.find_spec(_modname) is not None:
        importlib.import_module(_modname).register(app)


def main() -> None:
    """Console-script entry point."""
    try:
        app()
    except PhshapeError as exc:  # pragma: no cover - commands normally map errors themselves
        typer.echo(f"phshape: error: {exc}", err=True)
        sys.exit(int(ExitStatus.BAD_INPUT))
