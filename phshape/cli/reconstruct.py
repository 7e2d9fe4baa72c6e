"""``phshape reconstruct``."""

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
from phshape.pipeline.curve import FAMILIES

families = ", ".join(FAMILIES)

def reconstruct(
    takes: list[str] = TakesArg,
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
    # --- load model (thesis 4.3) ---------------------------------------------------------
    load_model: Path = typer.Option(
        None, "--load-model", exists=True,
        help="load_model.json from `phshape load-model` (or its folder). TAKE is then the "
             "free-load take: the model predicts the tip pose under --mass-g and the shapes "
             "are built from the base pose and that predicted tip pose."),
    mass_g: float = typer.Option(
        None, "--mass-g", min=0.0,
        help="With --load-model: payload mass (g). Default: `mass_g` of the take table of "
             "the --compare-take config."),
    compare_take: Path = typer.Option(
        None, "--compare-take", exists=True,
        help="With --load-model: the tracked loaded take of the same inputs (frames matched "
             "by number); the report compares the shapes from the predicted and the tracked "
             "loaded pose (thesis Fig. 4.13): tip error (mm, deg) and the marker distances "
             "of both to its tracked levels."),
    # --- end load model -----------------------------------------------------------------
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
    """Reconstruct the backbone of every frame of one or more takes with one curve family.

    Writes shapes.parquet (one row per frame), backbone.parquet (N samples per frame),
    figures/, report.md, report.html and manifest.json (per take under OUT/TAKE_NAME/ when
    several takes are given).

    Loaded manipulation (--load-model FILE --mass-g M): each TAKE must be a free-load take
    (its config may not declare a payload); its tip pose is replaced by the load model's
    prediction for M g and the shapes are built from it. load_pose.parquet lists the free-load
    and predicted poses. Without --compare-take no tracked levels are used (the free-load
    markers are not on the loaded arm); with --compare-take LOADED (one TAKE only) the
    loaded take's tracked pose and levels are compared with the prediction.
    """
    from phshape.pipeline.reconstruct import reconstruct as run

    opts = curve_options(selection, energy, tangent_scale, samples, min_length, max_length)
    cal = load_calibration(calibration)
    family = "quintic-ph-cal" if cal is not None else curve
    if cal is not None and curve != "quintic-ph":
        from phshape.cli import fail
        fail("--calibration applies to --curve quintic-ph only.")
    # --- load model -----------------------------------------------------------------------
    load = None
    if load_model is None and (mass_g is not None or compare_take is not None):
        from phshape.cli import fail
        fail("--mass-g and --compare-take apply with --load-model only.")
    if load_model is not None:
        from phshape.pipeline.load_model import LoadOptions, ensure_model_path, read_load_model

        model_path = run_command(ensure_model_path, load_model, traceback=traceback, strict=strict)
        load = LoadOptions(model=run_command(read_load_model, model_path, traceback=traceback, strict=strict),
                           model_path=model_path, mass_g=mass_g, compare_take=compare_take)
    # --- end load model -------------------------------------------------------------------
    guard_out(out, takes, config, [calibration, load_model, compare_take], overwrite=overwrite, traceback=traceback)
    figs = figure_options(figure_format, dpi)
    with progress_bar(quiet, "reconstruct") as prog:
        res = run_command(run, takes, config, family, opts, out,
                          run=new_run(strict=strict, jobs=jobs, progress=prog, scheduler=scheduler),
                          overwrite=overwrite, calibration=cal,
                          traceback=traceback, load=load, figures=figs, animate=animate,
                          chunk_frames=chunk_frames)
    report_paths(out, quiet, res.headline)


def register(app: typer.Typer) -> None:
    """Add this module's command(s) to ``app``."""
    app.command("reconstruct", epilog=epilog(
        "phshape reconstruct data/cbha_trajectory --curve quintic-ph --out results/shapes"))(reconstruct)
