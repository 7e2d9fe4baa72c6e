"""``phshape load-model``: learn the loaded tip pose from the free-load pose and the mass."""

from __future__ import annotations

from pathlib import Path

import typer

from phshape.cli import ExitStatus, fail, new_run, run_command
from phshape.cli._common import (
    TAKES_HELP,
    ConfigOpt,
    DpiOpt,
    FigureFormatOpt,
    OutOpt,
    OverwriteOpt,
    QuietOpt,
    StrictOpt,
    TracebackOpt,
    epilog,
    figure_options,
    guard_out,
    progress_bar,
    report_paths,
)


def _numbers(text: str | None, name: str, kind=float) -> tuple | None:
    if text is None:
        return None
    try:
        vals = tuple(kind(v) for v in text.replace(" ", "").split(",") if v != "")
    except ValueError:
        fail(f"{name}: expected comma-separated numbers, got {text!r}.", ExitStatus.USAGE)
    if not vals:
        fail(f"{name}: expected at least one number, got {text!r}.", ExitStatus.USAGE)
    return vals


def load_model(
    takes: list[str] = typer.Argument(..., metavar="TAKE...", help=TAKES_HELP + " One take per payload mass, "
                                      "all recordings of the same inputs; one at 0 g."),
    config: Path = ConfigOpt,
    out: Path = OutOpt,
    hidden: str = typer.Option("auto", "--hidden", metavar="SIZES", help=(
        "Hidden layer sizes, e.g. 11,11 (the thesis's); auto (default): chosen among "
        "5-5, 11-11, 20-20 by validation error.")),
    seed: int = typer.Option(0, "--seed", help="Seeds the 70/15/15 split and the initial "
                             "weights (same seed, same model)."),
    holdout_mass: list[float] = typer.Option(
        None, "--holdout-mass", min=0.0,
        help="Leave the take of this mass (g) out of the fit and report the errors on it "
             "(repeatable)."),
    masses: str = typer.Option(
        None, "--masses",
        help="Payload mass (g) of each take, comma-separated, in the order of the takes. "
             "Default: `mass_g` of the take table of the config.toml beside each take (what "
             "`phshape simulate --mass-g` writes), else of --config."),
    max_epochs: int = typer.Option(1000, "--max-epochs", min=1,
                                   help="Upper bound on training epochs (MATLAB default 1000)."),
    restarts: int = typer.Option(1, "--restarts", min=1,
                                 help="Independent initial weights; the best validation MSE wins."),
    overwrite: bool = OverwriteOpt,
    quiet: bool = QuietOpt,
    strict: bool = StrictOpt,
    figure_format: str = FigureFormatOpt,
    dpi: int = DpiOpt,
    traceback: bool = TracebackOpt,
) -> None:
    """Fit the loaded-manipulation model of thesis section 4.3 (eq. 4.7, Fig. 4.10).

    A feed-forward network maps the free-load tip pose (position, unit direction) and the
    payload mass to the loaded tip pose. Training pairs: frame f of the 0 g take with frame f
    of the take at mass M (paired by frame number; every take must list the same frames).
    70/15/15 random split, Levenberg-Marquardt with validation early stopping. The report
    gives the MSE per set and the tip position (mm) and direction (deg) errors on the test
    set against the free-load pose used unchanged; --holdout-mass M leaves the M take out of
    the fit and reports the same errors on it.

    Writes OUT/load_model.json (JSON, no pickle), pairs.parquet, errors.csv,
    learning_curve.csv, figures/, report.md, report.html and manifest.json. Use the model
    with `phshape reconstruct FREE_TAKE --load-model OUT/load_model.json --mass-g M`.
    """
    from phshape.pipeline.load_model import LoadModelOptions, train_load_model

    hid = None if hidden.strip().lower() == "auto" else _numbers(hidden, "--hidden", int)
    if hid is not None and any(h < 1 for h in hid):
        fail(f"--hidden: sizes must be positive, got {hidden!r}.", ExitStatus.USAGE)
    opts = LoadModelOptions(hidden=hid, seed=seed, holdout_masses=tuple(holdout_mass or ()),
                            masses=_numbers(masses, "--masses"), max_epochs=max_epochs,
                            n_init=restarts)
    guard_out(out, takes, config, overwrite=overwrite, traceback=traceback)
    figs = figure_options(figure_format, dpi)
    with progress_bar(quiet, "load-model") as prog:
        res = run_command(train_load_model, takes, config, out, opts, overwrite=overwrite,
                          progress=prog, figures=figs, run=new_run(strict=strict),
                          traceback=traceback)
    report_paths(out, quiet, res.headline)


def register(app: typer.Typer) -> None:
    """Add this module's command(s) to ``app``."""
    app.command("load-model", epilog=epilog(
        "phshape load-model 'data/cbha_loaded/mass_*g' --out results/load_model"))(load_model)
