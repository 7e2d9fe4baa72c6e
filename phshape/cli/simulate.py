"""``phshape simulate``: physically grounded sample takes of a CBHA (rod-mechanics simulator)."""

from __future__ import annotations

import sys
from pathlib import Path

import typer

from phshape.cli import ExitStatus, fail, run_command


def register(app: typer.Typer) -> None:
    """Add the ``simulate`` command to ``app``."""
    from phshape.sim.scenes import DEFAULT_FRAMES, MODES

    defaults = ", ".join(f"{m} {n}" for m, n in DEFAULT_FRAMES.items())

    @app.command("simulate")
    def simulate(
        config: Path = typer.Option(..., "--config", "-c", help="Robot config (configs/cbha.toml format)."),
        out: Path = typer.Option(..., "--out", "-o", help="Output folder (created; must be empty)."),
        mode: str = typer.Option("trajectory", "--mode", help=f"Inputs: {' | '.join(MODES)}."),
        scene: str = typer.Option("arm", "--scene", help=(
            "arm (one CBHA) | chain (thesis 5.4: two CBHA arms holding a rope; trajectory "
            "mode, default 100 frames; writes chain.toml for `phshape chain`).")),
        frames: int | None = typer.Option(None, "--frames", "-n", min=1,
                                          help=f"Number of frames (default: {defaults})."),
        mass_g: float = typer.Option(0.0, "--mass-g", min=0.0, help="Tip payload, g."),
        seed: int = typer.Option(0, "--seed", help="Seed of the inputs, noise and occlusions."),
        noise_mm: float = typer.Option(0.3, "--noise-mm", min=0.0,
                                       help="Marker noise, standard deviation per axis, mm."),
        occlusion: float = typer.Option(0.0, "--occlusion", min=0.0, max=0.9,
                                        help="Expected fraction of missing marker samples (gaps of 2-8 frames)."),
        sim_config: Path | None = typer.Option(None, "--sim-config",
                                               help="TOML with a [simulator] table overriding the mechanics (e.g. configs/cbha_sim.toml)."),
        overwrite: bool = typer.Option(False, "--overwrite", help="Replace a non-empty output folder."),
        traceback: bool = typer.Option(False, "--traceback", help="Show the full traceback on errors."),
        quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bar and no summary line."),
    ) -> None:
        """Simulate a CBHA take: Motive CSV, potentiometer lengths, dense truth and a config.

        Shapes are static equilibria of a two-section Kirchhoff rod (clamped base, payload at the
        free tip, gravity, tapered stiffness, pressure-driven extension and intrinsic curvature);
        no curve model is used to make them. Writes take.csv, lengths.csv, truth.parquet,
        truth_frames.parquet and config.toml to OUT.
        """
        from phshape.errors import InputError
        from phshape.kinematics.actuation import SimulatorSettings
        from phshape.sim.output import write_take
        from phshape.sim.take import simulate_take

        if mode not in MODES:
            fail(f"--mode must be one of {', '.join(MODES)}, got {mode!r}", ExitStatus.USAGE)
        if scene not in ("arm", "chain"):
            fail(f"--scene must be arm or chain, got {scene!r}", ExitStatus.USAGE)
        if scene == "chain":
            _simulate_chain(config, out, mode, frames, mass_g, seed, noise_mm, occlusion,
                            sim_config, overwrite, traceback, quiet)
            return

        def work():
            settings = SimulatorSettings.from_toml(config, sim_config)
            if out.exists() and (not out.is_dir() or any(out.iterdir())) and not overwrite:
                raise InputError(f"{out}: output folder exists and is not empty (use --overwrite)")
            n = frames if frames is not None else DEFAULT_FRAMES[mode]
            if sys.stderr.isatty() and not quiet:
                with typer.progressbar(length=n, label="solving equilibria", file=sys.stderr) as bar:
                    state = {"done": 0}

                    def progress(done: int, total: int) -> None:
                        bar.update(done - state["done"])
                        state["done"] = done

                    take = simulate_take(settings, mode, n, mass_g=mass_g, seed=seed,
                                         noise_mm=noise_mm, occlusion=occlusion, progress=progress)
            else:
                take = simulate_take(settings, mode, n, mass_g=mass_g, seed=seed,
                                     noise_mm=noise_mm, occlusion=occlusion)
            write_take(take, out, overwrite=overwrite)
            return take

        take = run_command(work, traceback=traceback)
        bad = int((~take.eq.success).sum())
        if not quiet:
            typer.echo(f"wrote {out} ({take.n_frames} frames, mode {mode}, payload {mass_g:g} g"
                       + (f", {bad} frames did not converge" if bad else "") + ")")
        if bad:
            raise typer.Exit(int(ExitStatus.PARTIAL))


def _simulate_chain(config, out, mode, frames, mass_g, seed, noise_mm, occlusion, sim_config,
                    overwrite, traceback, quiet=False) -> None:
    """``phshape simulate --scene chain``: the two-arm-rope closed loop (phshape.sim.chain)."""
    from phshape.kinematics.actuation import SimulatorSettings
    from phshape.sim.chain import simulate_chain, write_chain_take

    if mode != "trajectory":
        fail("--scene chain supports --mode trajectory only.", ExitStatus.USAGE)
    if mass_g:
        fail("--scene chain has no payload (the rope is the load); drop --mass-g.", ExitStatus.USAGE)

    def work():
        from phshape.io.outputs import check_output_dir

        settings = SimulatorSettings.from_toml(config, sim_config)
        check_output_dir(out, overwrite)
        take = simulate_chain(settings, frames or 100, seed=seed, noise_mm=noise_mm,
                              occlusion=occlusion)
        write_chain_take(take, out, overwrite=overwrite)
        return take

    take = run_command(work, traceback=traceback)
    bad = int((~take.success).sum())
    if not quiet:
        typer.echo(f"wrote {out} ({take.n_frames} frames, scene chain: two arms and a rope"
                   + (f", {bad} frames did not converge" if bad else "") + ")")
    if bad:
        raise typer.Exit(int(ExitStatus.PARTIAL))
