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
import functools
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
import typer.main

from phshape.errors import PhshapeError, UsageError
from phshape.version import __version__


class ExitStatus(enum.IntEnum):
    """Process exit codes (httpie style)."""

    SUCCESS = 0
    ERROR = 1
    USAGE = 2
    BAD_INPUT = 3
    PARTIAL = 4



#: Every command, in the order of ``--help``: its module ``phshape/cli/<module>.py`` and the first
#: paragraph of its help (``tests/cli/test_startup.py`` checks both against the module). The
#: modules are imported only when their command runs (or shows its help): ``phshape --help`` and
#: ``--version`` import none of them, nor the pipeline (issue 22 item 9: 2.4 s -> about 0.3 s).
COMMANDS: dict[str, tuple[str, str]] = {
    "curve": ("curve", "Fit one curve family to a pose (Hermite data) and print its shape "
              "measures."),
    "inspect": ("inspect", "Show what is in a take: format, version, frames, gaps, rates, units, "
                "rigid bodies, markers."),
    "init": ("init", "Draft a config.toml for a new robot from one of its takes."),
    "convert": ("convert", "Convert a take to the phshape Parquet schema (lossless; see "
                "docs/parquet.md)."),
    "simulate": ("simulate", "Simulate a take of the config's arm (a CBHA, or N sections of M "
                 "tubes or tendons)."),
    "reconstruct": ("reconstruct", "Reconstruct the backbone of every frame of one or more takes "
                    "with one curve family."),
    "compare-curves": ("compare", "Compare curve families by the distance of the tracked levels "
                       "to each curve."),
    "calibrate": ("calibrate", "Fit the junction-point calibration of the quintic PH shape "
                  "(thesis section 3.8)."),
    "ik": ("kinematics", "Inverse kinematics: tube lengths from each frame's tip pose, against "
           "the potentiometers."),
    "fk": ("kinematics", "Forward kinematics: tip positions from the measured tube lengths, "
           "against the tracked tip."),
    "calibrate-fk": ("calibrate_fk", "Fit the length-bias calibration of PH-FKM on takes with "
                     "tracked tips and potentiometers."),
    "load-model": ("load_model", "Fit the loaded-manipulation model of thesis section 4.3 "
                   "(eq. 4.7, Fig. 4.10)."),
    "chain": ("chain", "Reconstruct a chain of soft links, one quintic PH curve per link (C1 or "
              "C0 joints)."),
    "live": ("live", "The arm's shape at the mocap rate, from Motive (NatNet) or a replayed "
             "take."),
    "train-hybrid": ("hybrid", "Train the hybrid model of Lakhal 2016 (thesis §2.4.3) on "
                     "simulated takes."),
}


def load_commands(module: str) -> dict:
    """The click commands a command module registers (importing it: a module that fails to
    import is an error, never a command skipped)."""
    sub = typer.Typer()
    importlib.import_module(f"{__name__}.{module}").register(sub)
    out = {}
    for info in sub.registered_commands:
        if info.cls in (None, typer.core.TyperCommand):
            info.cls = PlainHelpCommand
        out[info.name] = typer.main.get_command_from_info(
            info, pretty_exceptions_short=True, rich_markup_mode=None)
    return out


def _short_help(text: str, limit: int) -> str:
    """The first sentence of ``text``, cut at a word with "..." to fit ``limit`` characters."""
    words = text.split()
    out: list[str] = []
    length = 0
    for i, w in enumerate(words):
        extra = len(w) + (1 if out else 0)
        last = i == len(words) - 1 or w.endswith(".")
        if length + extra > limit - (0 if last else 3):
            return " ".join(out) + "..."
        out.append(w)
        length += extra
        if w.endswith("."):
            break
    return " ".join(out)


class LazyGroup(typer.core.TyperGroup):
    """The root command: lists :data:`COMMANDS` from the table, imports a command's module when
    the command is looked up."""

    def list_commands(self, ctx: typer.Context) -> list[str]:
        return list(COMMANDS)

    def get_command(self, ctx: typer.Context, cmd_name: str):
        if cmd_name not in self.commands and cmd_name in COMMANDS:
            self.commands.update(load_commands(COMMANDS[cmd_name][0]))
        return self.commands.get(cmd_name)

    def format_commands(self, ctx: typer.Context, formatter) -> None:
        width = formatter.width - 6 - max(len(n) for n in COMMANDS)
        rows = [(name, _short_help(text, width)) for name, (_m, text) in COMMANDS.items()]
        with formatter.section("Commands"):
            formatter.write_dl(rows)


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


#: Key of the invocation's click context (``ctx.meta``, shared by the root and the command):
#: the exit code the command asks for once it has printed its summary (4 = partial).
_EXIT_META = "phshape.exit_code"


def _current_context():
    """The click context being invoked (typer >= 0.20 vendors click as ``typer._click``), None
    outside a command. Per-invocation state lives in its ``meta``, never in this module."""
    try:
        from typer._click.globals import get_current_context
    except ImportError:  # pragma: no cover - a typer that uses the click package
        from click import get_current_context
    return get_current_context(silent=True)


def _exit_partial(*_args: Any, **_kwargs: Any) -> None:
    """After a command returned: exit 4 when some of its takes failed (see run_command)."""
    ctx = _current_context()
    code = ctx.meta.get(_EXIT_META) if ctx is not None else None
    if code:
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
    cls=LazyGroup,
    result_callback=_exit_partial,
    context_settings={"help_option_names": ["-h", "--help"], "max_content_width": 100},
)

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


def _command_name() -> str:
    """The command being run (recorded in run manifests): the click context's name."""
    ctx = _current_context()
    return (ctx.info_name or "") if ctx is not None and ctx.parent is not None else ""


def new_run(*, strict: bool = False, jobs: int = 1, progress=None, scheduler: str | None = None):
    """The :class:`~phshape.pipeline.run.Run` of the command being run (its name, ``--strict``,
    ``--jobs``, ``--scheduler``, the progress bar), to pass to :func:`run_command`."""
    from phshape.pipeline.run import Run, no_progress

    return Run(command=_command_name(), strict=strict, jobs=jobs, scheduler=scheduler,
               progress=progress or no_progress)


def run_command(func: Callable[..., Any], *args: Any, traceback: bool = False,
                strict: bool = False, quiet: bool = False, run: Any = None,
                **kwargs: Any) -> Any:
    """Call a pipeline function and map every error class to one line and an exit code.

    ``run`` (:func:`new_run`): the run the use case works in, passed to it as ``run=``; without
    one the call still gets a run scope of its own (``strict``), for its warnings. phshape
    errors and what the operating system refuses (permissions, missing folders, a full disk)
    exit 3, anything else exits 1 ("internal error"); ``traceback`` shows the Python traceback
    for all of them. Warnings collected by the run are printed once, on stderr; a run where some
    takes failed prints them and exits 4 after the command's summary.
    """
    rl = run if run is not None else new_run(strict=strict)
    if run is not None:
        kwargs["run"] = run
    try:
        with rl.scope():
            result = func(*args, **kwargs)
    except KeyboardInterrupt as exc:
        if traceback:
            raise
        what = "terminated" if isinstance(exc, Terminated) else "interrupted"
        typer.echo(f"phshape: {what}; partial outputs were not kept", err=True)
        raise typer.Exit(143 if isinstance(exc, Terminated) else 130) from None
    except (typer.Exit, typer.Abort, typer.TyperException):
        raise
    except UsageError as exc:
        if traceback:
            raise
        fail(str(exc), ExitStatus.USAGE)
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
        ctx = _current_context()
        if ctx is not None:
            ctx.meta[_EXIT_META] = max(ctx.meta.get(_EXIT_META, 0), int(ExitStatus.PARTIAL))
    return result


class Terminated(KeyboardInterrupt):
    """SIGTERM (a batch scheduler's time limit, ``kill``): unwinds like Ctrl-C, so the run's
    temporary output folder is removed instead of left beside ``--out``."""


def _on_sigterm(main_pid: int, signum, frame) -> None:
    if os.getpid() != main_pid:   # a worker process: die as the signal says
        signal.signal(signum, signal.SIG_DFL)
        os.kill(os.getpid(), signum)
        return
    raise Terminated


def main() -> None:
    """Console-script entry point."""
    signal.signal(signal.SIGTERM, functools.partial(_on_sigterm, os.getpid()))
    try:
        app()
    except PhshapeError as exc:  # pragma: no cover - commands normally map errors themselves
        typer.echo(f"phshape: error: {exc}", err=True)
        sys.exit(int(ExitStatus.BAD_INPUT))
