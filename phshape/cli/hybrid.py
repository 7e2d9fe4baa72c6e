"""``phshape train-hybrid``: train the hybrid vertebra-chain model (thesis §2.4.3)."""

from __future__ import annotations

from pathlib import Path

import typer

from phshape.cli import new_run, run_command
from phshape.cli._common import (
    TAKES_HELP,
    ConfigOpt,
    OverwriteOpt,
    QuietOpt,
    StrictOpt,
    TracebackOpt,
    epilog,
    guard_out,
    progress_bar,
    report_paths,
)


def train_hybrid(
    takes: list[str] = typer.Argument(..., metavar="TAKE...", help=TAKES_HELP + (
        " Simulated takes (truth.parquet and truth_frames.parquet beside them), e.g. "
        "data/cbha_workspace.")),
    config: Path = ConfigOpt,
    out: Path = typer.Option(..., "--out", "-o", help=(
        "Model folder: hybrid_model.json, training.csv, report.md/.html, manifest.json.")),
    modules: str = typer.Option("8,8", "--modules", help=(
        "Vertebra modules per section, 'M1,M2' (default 8,8: the CBHA's 16 inter-vertebra "
        "modules, thesis §4.2.1).")),
    hidden: int = typer.Option(None, "--hidden", min=1, help=(
        "Neurons in each network's hidden layer; default: chosen per network by the "
        "validation error among 5, 10, 20, 40.")),
    seed: int = typer.Option(0, "--seed", help="Seed of the 70/15/15 split and the initial weights."),
    max_epochs: int = typer.Option(300, "--max-epochs", min=1, help="Levenberg-Marquardt epoch limit."),
    overwrite: bool = OverwriteOpt,
    quiet: bool = QuietOpt,
    strict: bool = StrictOpt,
    traceback: bool = TracebackOpt,
) -> None:
    """Train the hybrid model of Lakhal 2016 (thesis §2.4.3) on simulated takes.

    The arm is a chain of 3UPS-1UP vertebra modules (eq. 2.10); the module parameters
    (Z_k, theta_k, psi_k) are fitted to the simulator's true backbones and five networks are
    trained: tip -> junction, junction / tip -> each section's modules (IK, Fig. 2.22) and
    section tube lengths -> each section's modules (FK, Fig. 2.21). Use the model with
    `phshape ik/fk --methods hybrid --hybrid-model OUT/hybrid_model.json`. See docs/hybrid.md.
    """
    from phshape.cli import ExitStatus, fail
    from phshape.pipeline.hybrid import train_hybrid as run

    try:
        mods = tuple(int(v) for v in modules.split(","))
    except ValueError:
        mods = ()
    if len(mods) != 2 or min(mods) < 1:
        fail(f"--modules: expected two positive counts 'M1,M2', got {modules!r}.",
             ExitStatus.BAD_INPUT)
    guard_out(out, takes, config, overwrite=overwrite, traceback=traceback)
    with progress_bar(quiet, "train-hybrid") as prog:
        res = run_command(run, takes, config, out, modules=mods,
                          hidden=None if hidden is None else (hidden,), seed=seed,
                          max_epochs=max_epochs, overwrite=overwrite, progress=prog,
                          run=new_run(strict=strict), traceback=traceback)
    report_paths(out, quiet, res.headline)


def register(app: typer.Typer) -> None:
    """Add this module's command(s) to ``app``."""
    app.command("train-hybrid", epilog=epilog(
        "phshape train-hybrid data/cbha_workspace --out results/hybrid"))(train_hybrid)
