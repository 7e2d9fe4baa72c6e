"""``phshape init TAKE [--out FILE]``: draft a config for a new robot from one take."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from phshape.cli import run_command
from phshape.cli._common import StrictOpt, TracebackOpt, epilog


def _init(take: Path, out: str | None, overwrite: bool, length_units: str | None,
          quiet: bool) -> None:
    from phshape.pipeline.init import default_out, draft_config, write_draft

    to_stdout = out == "-"
    target = None if to_stdout else (Path(out) if out else default_out(take))
    draft = draft_config(take, length_units=length_units, out=target)
    if to_stdout:
        typer.echo(draft.text, nl=False)
    else:
        write_draft(target, draft.text, overwrite=overwrite)
    if quiet:
        return
    say = (lambda s: typer.echo(s, err=True)) if to_stdout else typer.echo
    r = draft.roles
    if not to_stdout:
        say(f"wrote {target}")
    say(f"base {r['base']!r}, tip {r['tip']!r}, levels: "
        + (", ".join(r["levels"]) or "none")
        + (f" (junctions: {', '.join(r['junctions'])})" if r["junctions"] else ""))
    reach = draft.reach
    verdict = "plausible" if reach["plausible"] else (
        f"NOT plausible (outside a factor {reach['allowed_factor']:g}): check the units")
    say(f"plausibility (phshape inspect --config): median base to tip "
        f"{reach['median_base_tip_mm']:.1f} mm over {reach['frames_with_pose']} frames; drafted "
        f"arm {reach['configured_length_mm']:.1f} mm; {verdict}")
    say("confirm before use (each is marked in the file):")
    for item in draft.confirm:
        say(f"  - {item}")


def init_cmd(
    take: Annotated[Path, typer.Argument(
        help="Motive CSV export, C3D file or phshape Parquet file, or a take folder (its "
             "take.csv / take.c3d / take.parquet).", metavar="TAKE")],
    out: Annotated[str | None, typer.Option(
        "--out", "-o", metavar="FILE",
        help="Where to write the config. Default: config.toml beside the take (the config "
             "every command reads when no --config is given). '-' prints it to stdout (the "
             "summary then goes to stderr). An existing file is never replaced unless "
             "--overwrite and phshape init wrote it, unedited.")] = None,
    overwrite: Annotated[bool, typer.Option(
        "--overwrite",
        help="Replace a draft phshape init wrote earlier and nobody edited since (recognised "
             "by its first line, which holds the checksum of the rest); never any other "
             "file.")] = False,
    length_units: Annotated[str | None, typer.Option(
        "--length-units", metavar="UNIT",
        help="Unit of the file when it does not say (m, cm, mm).")] = None,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No summary.")] = False,
    strict: bool = StrictOpt,
    traceback: bool = TracebackOpt,
) -> None:
    """Draft a config.toml for a new robot from one of its takes.

    The ends, levels, axes, section lengths and units, each guess
    commented with how it was made and how sure. Writes config.toml beside the take (what every
    command reads without --config), runs the plausibility check of inspect --config and lists
    what to confirm. See docs/init.md."""
    run_command(_init, take, out, overwrite, length_units, quiet, traceback=traceback,
                strict=strict)


def register(app: typer.Typer) -> None:
    app.command("init", epilog=epilog(
        "phshape init data/cbha_trajectory/take.csv --out -"
    ))(init_cmd)
