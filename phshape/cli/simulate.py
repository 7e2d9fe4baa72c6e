"""``phshape simulate``: physically grounded sample takes of a CBHA (rod-mechanics simulator)."""

from __future__ import annotations

import sys
from pathlib import Path

import typer

from phshape.cli import ExitStatus, fail, run_command
from phshape.cli._common import OverwriteOpt, QuietOpt, TracebackOpt, epilog
from phshape.pipeline.simulate import (
    DEFAULT_FRAMES,
    MODES,
    SCENES,
    TAKE_FORMATS,
    SimulateOptions,
    simulate,
)


def simulate_cmd(
    config: Path = typer.Option(..., "--config", "-c", help="Robot config (configs/cbha.toml format)."),
    out: Path = typer.Option(..., "--out", "-o", help="Output folder (created; must be empty)."),
    mode: str = typer.Option("trajectory", "--mode", help=f"Inputs: {' | '.join(MODES)}."),
    scene: str = typer.Option("arm", "--scene", help=(
        "arm (one CBHA) | chain (thesis 5.4: two CBHA arms holding a rope; trajectory "
        "mode, default 100 frames; writes chain.toml for `phshape chain`).")),
    frames: int | None = typer.Option(None, "--frames", "-n", min=1, help=(
        "Number of frames (default: " + ", ".join(f"{m} {n}" for m, n in DEFAULT_FRAMES.items())
        + ").")),
    mass_g: float = typer.Option(0.0, "--mass-g", min=0.0, help="Tip payload, g."),
    seed: int = typer.Option(0, "--seed", help="Seed of the inputs (and of the noise unless --noise-seed)."),
    noise_seed: int | None = typer.Option(None, "--noise-seed", help=(
        "Seed of the marker noise, occlusions and potentiometer noise (default: --seed). Same "
        "--seed with different --noise-seed: same inputs, independent noise.")),
    noise_mm: float = typer.Option(0.3, "--noise-mm", min=0.0,
                                   help="Marker noise, standard deviation per axis, mm."),
    occlusion: float = typer.Option(0.0, "--occlusion", min=0.0, max=0.9,
                                    help="Expected fraction of missing marker samples (gaps of 2-8 frames)."),
    take_format: str = typer.Option("csv", "--format", help=(
        "Take file: csv (Motive 1.23 export take.csv) | c3d (take.c3d: markers only, mm, frames "
        "from 1; config.toml reads the ends as marker clusters).")),
    sections: int | None = typer.Option(None, "--sections", min=1, help=(
        "Number of sections of the simulated arm (default: the config's). Another number splits "
        "the arm's length equally; config.toml then describes the simulated robot.")),
    actuators: int | None = typer.Option(None, "--actuators", min=3, help=(
        "Actuators per section, 3 or 4 (any >= 3; default: the config's): equally spaced from "
        "section 1's first angle (tendons rotated per section).")),
    sim_config: Path | None = typer.Option(None, "--sim-config",
                                           help="TOML with a [simulator] table overriding the mechanics (e.g. configs/cbha_sim.toml)."),
    overwrite: bool = OverwriteOpt,
    traceback: bool = TracebackOpt,
    quiet: bool = QuietOpt,
) -> None:
    """Simulate a take of the config's arm (a CBHA, or N sections of M tubes or tendons).

    Shapes are static equilibria of a multi-section Kirchhoff rod (clamped base, payload at the
    free tip, gravity, tapered stiffness; pressure-driven extension and intrinsic curvature, or
    tendon moments); no curve model is used to make them. Writes take.csv (or take.c3d),
    lengths.csv (L1..L3, l1..l3 for the CBHA; else L1_1 .. LN_M, actuator a of section k
    as column Lk_a), truth.parquet, truth_frames.parquet and config.toml to OUT.
    """
    if mode not in MODES:
        fail(f"--mode must be one of {', '.join(MODES)}, got {mode!r}", ExitStatus.USAGE)
    if scene not in SCENES:
        fail(f"--scene must be one of {', '.join(SCENES)}, got {scene!r}", ExitStatus.USAGE)
    if take_format not in TAKE_FORMATS:
        fail(f"--format must be one of {', '.join(TAKE_FORMATS)}, got {take_format!r}",
             ExitStatus.USAGE)
    if scene == "chain":
        if mode != "trajectory":
            fail("--scene chain supports --mode trajectory only.", ExitStatus.USAGE)
        if mass_g:
            fail("--scene chain has no payload (the rope is the load); drop --mass-g.",
                 ExitStatus.USAGE)
        if take_format != "csv":
            fail("--scene chain writes Motive CSV only (its arms are rigid bodies).",
                 ExitStatus.USAGE)
        if noise_seed is not None:
            fail("--scene chain does not take --noise-seed.", ExitStatus.USAGE)
        if sections is not None or actuators is not None:
            fail("--scene chain simulates two CBHA arms; --sections and --actuators apply to "
                 "--scene arm.", ExitStatus.USAGE)
    opts = SimulateOptions(config=config, out=out, mode=mode, scene=scene, frames=frames,
                           mass_g=mass_g, seed=seed, noise_seed=noise_seed, noise_mm=noise_mm,
                           occlusion=occlusion, sim_config=sim_config, overwrite=overwrite,
                           take_format=take_format, sections=sections, actuators=actuators)

    def work():
        n = frames if frames is not None else DEFAULT_FRAMES[mode]
        if sys.stderr.isatty() and not quiet and scene == "arm":
            with typer.progressbar(length=n, label="solving equilibria", file=sys.stderr) as bar:
                state = {"done": 0}

                def progress(done: int, total: int) -> None:
                    bar.update(done - state["done"])
                    state["done"] = done

                return simulate(opts, progress)
        return simulate(opts)

    res = run_command(work, traceback=traceback)
    if not quiet:
        what = (f"mode {mode}, payload {mass_g:g} g" if res.scene == "arm"
                else "scene chain: two arms and a rope")
        typer.echo(f"wrote {res.out} ({res.n_frames} frames, {what}"
                   + (f", {res.n_failed} frames did not converge" if res.n_failed else "") + ")")
    if res.n_failed:
        raise typer.Exit(int(ExitStatus.PARTIAL))


def register(app: typer.Typer) -> None:
    """Add the ``simulate`` command to ``app``."""
    app.command("simulate", epilog=epilog(
        "phshape simulate --config configs/cbha.toml --out results/sim --frames 50 --seed 1"
    ))(simulate_cmd)
