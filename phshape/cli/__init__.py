"""Command-line interface (typer). The only package that imports typer.

Each command lives in its own module ``phshape/cli/<name>.py``: the command is a module-level
function and ``register(app)`` adds it; the module list below is the single place commands are
wired in, and a module that fails to import fails loudly. Errors are mapped to exit codes in one
place (:func:`run_command`): 0 success, 1 internal error, 2 usage, 3 bad input or nothing could
be done (also what the operating system refuses), 4 partial (some takes failed; see
``failed_takes`` in manifest.json), 130 interrupted.
"""

from __future__ import annotations

import enum
import importlib
import logging
import os
import signal
import sys
import traceback as tb
from collections.abc import Callable
from typing import Any

import typer
import typer.core

from phshape.errors import PhshapeError
from phshape.pipeline.common import run_log
from phshape.version import __version__


class ExitStatus(enum.IntEnum):
    """Process exit codes (httpie style)."""

    SUCCESS = 0
    ERROR = 1
    USAGE = 2
    BAD_INPUT = 3
    PARTIAL = 4



def _exit_partial(*_args: Any, **_kwargs: Any) -> None:
    """After a command returned: exit 4 when some of its takes failed (see run_command)."""
    if _pending_exit:
        code = max(_pending_exit)
        _pending_exit.clear()
        raise typer.Exit(code)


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
    rich_markup_mode=None,
    result_callback=_exit_partial,
    context_settings={"help_option_names": ["-h", "--help"], "max_content_width": 100},
)

#: Exit code the command run last asks for once it has printed its summary (4 = partial).
_pending_exit: list[int] = []


def _version_callback(value: bool) -> None:
    if value:
        typer.echo(f"phshape {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    ctx: typer.Context,
    version: bool = typer.Option(
        False, "--version", callback=_version_callback, is_eager=True,
        help="Print the version and exit.",
    ),
    verbose: bool = typer.Option(False, "--verbose", "-v", help="Log progress details to stderr."),
) -> None:
    _pending_exit.clear()
    _command[0] = ctx.invoked_subcommand or ""
    logging.basicConfig(
        level=logging.INFO if verbose else logging.WARNING,
        format="phshape: %(levelname)s: %(message)s",
    )


def fail(message: str, code: ExitStatus = ExitStatus.BAD_INPUT) -> None:
    """Print a one-line error to stderr and exit with ``code``."""
    typer.echo(f"phshape: error: {message}", err=True)
    raise typer.Exit(int(code))


def _os_message(exc: OSError) -> str:
    where = exc.filename if exc.filename is not None else ""
    what = exc.strerror or str(exc)
    return f"{where}: {what}" if where else what


#: The command being run (set by the root callback; recorded in run manifests).
_command: list[str] = [""]


def _command_name() -> str:
    return _command[0]


def run_command(func: Callable[..., Any], *args: Any, traceback: bool = False,
                strict: bool = False, quiet: bool = False, **kwargs: Any) -> Any:
    """Call a pipeline function and map every error class to one line and an exit code.

    phshape errors and what the operating system refuses (permissions, missing folders, a full
    disk) exit 3, anything else exits 1 ("internal error"); ``traceback`` shows the Python
    traceback for all of them. Warnings collected by the run are printed once, on stderr; a run
    where some takes failed prints them and exits 4 after the command's summary.
    """
    with run_log(_command_name(), strict=strict) as rl:
        try:
            result = func(*args, **kwargs)
        except KeyboardInterrupt as exc:
            if traceback:
                raise
            what = "terminated" if isinstance(exc, Terminated) else "interrupted"
            typer.echo(f"phshape: {what}; partial outputs were not kept", err=True)
            raise typer.Exit(143 if isinstance(exc, Terminated) else 130) from None
        except (typer.Exit, typer.Abort, typer.TyperException):
            raise
        except PhshapeError as exc:
            if traceback:
                raise
            fail(str(exc), ExitStatus.BAD_INPUT)
        except OSError as exc:
            if traceback:
                raise
            fail(_os_message(exc), ExitStatus.BAD_INPUT)
        except Exception as exc:  # noqa: BLE001 - the one place internal errors become a line
            if traceback:
                raise
            last = tb.extract_tb(exc.__traceback__)[-1]
            fail(f"internal error {type(exc).__name__}: {exc} (at {last.filename}:{last.lineno});"
                 " rerun with --traceback and report it", ExitStatus.ERROR)
    if not quiet:
        for note in rl.notes:
            typer.echo(f"phshape: note: {note}", err=True)
        for w in rl.warnings[:20]:
            typer.echo(f"phshape: warning: {w}", err=True)
        if len(rl.warnings) > 20:
            typer.echo(f"phshape: warning: ... and {len(rl.warnings) - 20} more (manifest.json)",
                       err=True)
    for f in rl.failed:
        typer.echo(f"phshape: error: {f.message}", err=True)
    if rl.failed:
        typer.echo(f"phshape: {rl.n_takes - len(rl.failed)} of {rl.n_takes} takes written; "
                   "the failed ones are listed in manifest.json (failed_takes)", err=True)
        _pending_exit.append(int(ExitStatus.PARTIAL))
    return result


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
    "calibrate_fk",
    "load_model",
    "chain",
    "hybrid",
    "live",
]

class PlainHelpCommand(typer.core.TyperCommand):
    """Classic help: ``TAKE...`` in the usage line (no ``{take}``), ``--out DIR`` (no ``<path>``).

    An option without a metavar shows its name in capitals (``--curves CURVES``); a flag shows
    nothing after its name.
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        for p in self.params:
            if isinstance(p, typer.core.TyperArgument):
                label = (p.metavar or p.name.upper()).rstrip(".")
                usage = label + ("..." if p.nargs != 1 else "")
                usage = usage if p.required else f"[{usage}]"
                p.display_type_rich = lambda ctx, **_k: ""
                p.get_usage_pieces = lambda ctx, _u=usage: [_u]
            elif isinstance(p, typer.core.TyperOption) and not p.is_flag:
                label = p.metavar or (p.name or "value").upper()
                p.display_type_rich = lambda ctx, _l=label, **_k: _l


for _name in _COMMAND_MODULES:
    # Every listed module must import: a broken command module is an error, never skipped.
    importlib.import_module(f"{__name__}.{_name}").register(app)
for _info in app.registered_commands:
    if _info.cls in (None, typer.core.TyperCommand):
        _info.cls = PlainHelpCommand


class Terminated(KeyboardInterrupt):
    """SIGTERM (a batch scheduler's time limit, ``kill``): unwinds like Ctrl-C, so the run's
    temporary output folder is removed instead of left beside ``--out``."""


def _on_sigterm(signum, frame) -> None:
    if os.getpid() != _MAIN_PID[0]:   # a worker process: die as the signal says
        signal.signal(signum, signal.SIG_DFL)
        os.kill(os.getpid(), signum)
        return
    raise Terminated


_MAIN_PID = [0]


def main() -> None:
    """Console-script entry point."""
    _MAIN_PID[0] = os.getpid()
    signal.signal(signal.SIGTERM, _on_sigterm)
    try:
        app()
    except PhshapeError as exc:  # pragma: no cover - commands normally map errors themselves
        typer.echo(f"phshape: error: {exc}", err=True)
        sys.exit(int(ExitStatus.BAD_INPUT))
