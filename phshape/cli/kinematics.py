"""``phshape ik`` and ``phshape fk``."""

from __future__ import annotations

from pathlib import Path

import typer

from phshape.cli import new_run, run_command
from phshape.cli._common import (
    ChunkFramesOpt,
    ConfigOpt,
    DpiOpt,
    EnergyOpt,
    FigureFormatOpt,
    JobsOpt,
    OutOpt,
    OverwriteOpt,
    QuietOpt,
    SchedulerOpt,
    SelectionOpt,
    StrictOpt,
    TakesArg,
    TangentOpt,
    TracebackOpt,
    check_choice,
    curve_options,
    epilog,
    figure_options,
    guard_out,
    progress_bar,
    report_paths,
)
from phshape.pipeline.common import FK_METHODS, IK_METHODS

LengthsOpt = typer.Option(None, "--lengths", exists=True, dir_okay=False, help=(
    "Potentiometer table (CSV/Parquet: frame, L1..L3, l1..l3 in mm) instead of the config's "
    "[lengths] table."))


HybridModelOpt = typer.Option(None, "--hybrid-model", exists=True, dir_okay=False, help=(
    "hybrid: the model file (JSON) written by `phshape train-hybrid TAKE... --out DIR` "
    "(DIR/hybrid_model.json). Needed with --methods hybrid."))
LengthCalibrationOpt = typer.Option(None, "--length-calibration", exists=True, dir_okay=False,
                                    metavar="FILE", help=(
    "ph6-cal, ph6-traj-cal, ph-cal, ph-traj-cal: the length_bias.json written by `phshape "
    "calibrate-fk TAKE... --out DIR` (made for this robot; holds only inside its takes' range of "
    "postures)."))
RodSolverOpt = typer.Option(30, "--rod-max-iter", min=1, help=(
    "rod: maximum Levenberg-Marquardt iterations over the six inputs per frame."))


def ik(
    takes: list[str] = TakesArg,
    config: Path = ConfigOpt,
    lengths: Path = LengthsOpt,
    methods: str = typer.Option(None, "--methods", help=(
        f"Comma-separated IK methods: {', '.join(IK_METHODS)} (default ph,pcc-nr; an "
        "N-section robot supports ph and pcc-nr).")),
    out: Path = OutOpt,
    selection: str = SelectionOpt,
    energy: str = EnergyOpt,
    tangent_scale: str = TangentOpt,
    pcc_tangent: bool = typer.Option(False, "--pcc-tangent", help=(
        "pcc-nr: solve for the tip direction too (default: position only, as the thesis).")),
    pcc_start: str = typer.Option("straight", "--pcc-start", help=(
        "pcc-nr initial guess: straight (every frame from the straight pose) or sequential "
        "(from the previous frame's solution).")),
    rod_target: str = typer.Option("pose", "--rod-target", help=(
        "rod: what the equilibrium tip must match: position, pose (position + direction, "
        "default) or full (+ the tip body's x axis; ill-conditioned on noisy data).")),
    rod_start: str = typer.Option("trajectory", "--rod-start", help=(
        "rod initial guess: trajectory (every 8th frame from the constant-curvature "
        "predictor, the frames between from their solved neighbours) or predictor.")),
    rod_max_iter: int = RodSolverOpt,
    rod_junction: bool = typer.Option(True, "--rod-junction/--no-rod-junction", help=(
        "rod: also match the tracked junction point where it is tracked (as PH-IKM uses "
        "it); without it a pose target leaves the split of the bending between the "
        "sections to the warm start.")),
    hybrid_model: Path = HybridModelOpt,
    chunk_frames: int = ChunkFramesOpt,
    jobs: int = JobsOpt,
    scheduler: str = SchedulerOpt,
    overwrite: bool = OverwriteOpt,
    quiet: bool = QuietOpt,
    strict: bool = StrictOpt,
    figure_format: str = FigureFormatOpt,
    dpi: int = DpiOpt,
    traceback: bool = TracebackOpt,
) -> None:
    """Inverse kinematics: tube lengths from each frame's tip pose, against the potentiometers.

    Writes lengths.parquet (frame, method, L1..L3, l1..l3, status, time_us), summary.csv
    (method, tube, min/max/mean error, time per sample: thesis Tables 4.1 and 4.2), figures
    of every length over the take (Figs. 4.7-4.9) and report.md/.html. For an N-section robot
    the length columns are Lk_a, e.g. L2_3 (actuator 3 of section 2, base to the end of section 2);
    pcc-nr keeps them inside [robot] actuator_length_bounds_mm (status `bounded` where the pose
    needs lengths outside). --chunk-frames N solves N frames with a pose at a time (CBHA layout;
    rod and --pcc-start sequential follow the trajectory and solve the whole take).
    """
    from phshape.pipeline.kinematics import ik as run

    check_choice(pcc_start, "--pcc-start", ["straight", "sequential"])
    check_choice(rod_target, "--rod-target", ["position", "pose", "full"])
    check_choice(rod_start, "--rod-start", ["trajectory", "predictor"])
    opts = curve_options(selection, energy, tangent_scale, 50)
    pcc = {"use_tangent": pcc_tangent, "warm_start": pcc_start}
    rod = {"target": rod_target, "warm_start": rod_start, "max_iter": rod_max_iter,
           "use_junction": rod_junction}
    guard_out(out, takes, config, [lengths, hybrid_model], overwrite=overwrite, traceback=traceback)
    figs = figure_options(figure_format, dpi)
    with progress_bar(quiet, "ik") as prog:
        res = run_command(run, takes, config, methods, opts, out, overwrite=overwrite,
                          run=new_run(strict=strict, jobs=jobs, progress=prog, scheduler=scheduler),
                          lengths_file=lengths, pcc_options=pcc, rod_options=rod,
                          hybrid_model=hybrid_model, chunk_frames=chunk_frames,
                          figures=figs, traceback=traceback)
    report_paths(out, quiet, res.headline)


def fk(
    takes: list[str] = TakesArg,
    config: Path = ConfigOpt,
    lengths: Path = LengthsOpt,
    methods: str = typer.Option(None, "--methods", help=(
        f"Comma-separated FK methods: {', '.join(FK_METHODS)} (default ph,arc for the CBHA "
        "layout; arc, the one FK method for other layouts, otherwise).")),
    out: Path = OutOpt,
    selection: str = SelectionOpt,
    energy: str = EnergyOpt,
    tangent_scale: str = TangentOpt,
    rod_max_iter: int = RodSolverOpt,
    hybrid_model: Path = HybridModelOpt,
    length_calibration: Path = LengthCalibrationOpt,
    length_noise_mm: float = typer.Option(
        None, "--length-noise-mm", metavar="MM", help=(
            "The -traj methods: standard deviation of the length (potentiometer) noise, mm, "
            "which weights the lengths against the smoothness prior. Default: the config's "
            "[simulator] potentiometer_noise_mm (a simulated take states its own), else 0.2 "
            "(the CBHA's potentiometers). The report says which was used.")),
    chunk_frames: int = ChunkFramesOpt,
    jobs: int = JobsOpt,
    scheduler: str = SchedulerOpt,
    overwrite: bool = OverwriteOpt,
    quiet: bool = QuietOpt,
    strict: bool = StrictOpt,
    figure_format: str = FigureFormatOpt,
    dpi: int = DpiOpt,
    traceback: bool = TracebackOpt,
) -> None:
    """Forward kinematics: tip positions from the measured tube lengths, against the tracked tip.

    `ph` imposes the tracked tip direction (PH-FKM cannot be solved without it); `arc`, `rod`
    (phshape's rod-statics model, not FEM) and `hybrid` (needs --hybrid-model) use the six
    lengths; the `*-cal` PH-FKM methods add a length-bias calibration (needs
    --length-calibration, from `phshape calibrate-fk`). Writes tips.parquet, summary.csv (method,
    mean/std/max error, time per sample: thesis Table 4.3), the trajectory figure (Fig. 4.14) and
    report.md/.html. An N-section robot reads its Lk_a columns (L1_1 .. L3_4 for 3 sections of 4)
    and runs the arc FKM (least squares where a section has 4 actuators: residual_mm in
    tips.parquet). --chunk-frames N solves N frames at a time (CBHA layout; rod and the -traj
    methods need the whole trajectory and solve the whole take).
    """
    from phshape.pipeline.kinematics import fk as run

    opts = curve_options(selection, energy, tangent_scale, 50)
    guard_out(out, takes, config, [lengths, hybrid_model, length_calibration], overwrite=overwrite,
              traceback=traceback)
    figs = figure_options(figure_format, dpi)
    with progress_bar(quiet, "fk") as prog:
        res = run_command(run, takes, config, methods, opts, out, overwrite=overwrite,
                          run=new_run(strict=strict, jobs=jobs, progress=prog, scheduler=scheduler),
                          lengths_file=lengths, rod_options={"max_iter": rod_max_iter},
                          hybrid_model=hybrid_model, length_calibration=length_calibration,
                          chunk_frames=chunk_frames, length_noise_mm=length_noise_mm,
                          figures=figs, traceback=traceback)
    report_paths(out, quiet, res.headline)


def register(app: typer.Typer) -> None:
    """Add this module's command(s) to ``app``."""
    app.command("ik", epilog=epilog(
        "phshape ik data/cbha_trajectory --methods ph,pcc-nr --out results/ik"))(ik)
    app.command("fk", epilog=epilog(
        "phshape fk data/cbha_trajectory --methods ph,arc --out results/fk"))(fk)
