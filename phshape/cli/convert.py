"""``phshape convert TAKE OUT.parquet``: a Motive CSV (or Parquet) take to phshape Parquet."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from phshape.cli import ExitStatus, fail, run_command
from phshape.cli._common import TracebackOpt, epilog
from phshape.pipeline.convert import convert_take


def convert_cmd(
    take: Annotated[Path, typer.Argument(help="Motive CSV export (or phshape Parquet).",
                                         metavar="TAKE")],
    out: Annotated[Path, typer.Argument(help="Output .parquet file (its folder is created).",
                                        metavar="OUT")],
    length_units: Annotated[str | None, typer.Option(
        "--length-units", metavar="UNIT",
        help="Record this unit (m, cm, mm) when the file does not say, or override it.",
    )] = None,
    overwrite: Annotated[bool, typer.Option(
        "--overwrite", help="Replace an existing OUT that phshape wrote (a phshape take Parquet).")] = False,
    traceback: bool = TracebackOpt,
) -> None:
    """Convert a take to the phshape Parquet schema (lossless; see docs/parquet.md)."""
    if out.suffix.lower() != ".parquet":
        fail(f"{out}: the output must be a .parquet file.", ExitStatus.USAGE)
    res = run_command(convert_take, take, out, length_units, overwrite, traceback=traceback)
    units = res.length_units or "unknown units"
    typer.echo(f"wrote {res.out} ({res.n_frames} frames, {res.n_columns} data columns, {units})")


def register(app: typer.Typer) -> None:
    app.command("convert", epilog=epilog(
        "phshape convert data/cbha_trajectory/take.csv results/take.parquet"))(convert_cmd)
