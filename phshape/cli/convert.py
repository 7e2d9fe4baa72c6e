"""``phshape convert TAKE OUT.parquet``: a Motive CSV (or Parquet) take to phshape Parquet."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from phshape.cli import ExitStatus, fail, run_command


def _convert(take: Path, out: Path, length_units: str | None, overwrite: bool) -> None:
    from phshape.io import read_take, write_take_parquet

    if out.suffix.lower() != ".parquet":
        fail(f"{out}: the output must be a .parquet file", ExitStatus.USAGE)
    if out.exists() and not overwrite:
        fail(f"{out} exists; pass --overwrite to replace it")
    if not out.parent.is_dir():
        fail(f"{out.parent}: output folder does not exist")
    if out.exists() and take.exists() and out.resolve() == take.resolve():
        fail(f"{out}: the output would replace the input")
    cap = read_take(take, length_units=length_units)
    write_take_parquet(cap, out)
    units = cap.length_units or "unknown units"
    typer.echo(f"wrote {out} ({cap.n_frames} frames, {len(cap.columns)} data columns, {units})")


def register(app: typer.Typer) -> None:
    @app.command("convert")
    def convert_cmd(
        take: Annotated[Path, typer.Argument(help="Motive CSV export (or phshape Parquet).")],
        out: Annotated[Path, typer.Argument(help="Output .parquet file.")],
        length_units: Annotated[str | None, typer.Option(
            "--length-units",
            help="Record this unit (m, cm, mm) when the file does not say, or override it.",
        )] = None,
        overwrite: Annotated[bool, typer.Option(
            "--overwrite", help="Replace an existing OUT.")] = False,
        traceback: Annotated[bool, typer.Option(
            "--traceback", help="Show the full traceback.")] = False,
    ) -> None:
        """Convert a take to the phshape Parquet schema (lossless; see docs/parquet.md)."""
        run_command(_convert, take, out, length_units, overwrite, traceback=traceback)
