"""``phshape curve``: one pose (or a batch file of poses) through one curve family."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Annotated

import typer

from phshape.cli import ExitStatus, fail, run_command
from phshape.cli._common import TracebackOpt, epilog
from phshape.pipeline.curve import (
    ENERGIES,
    FAMILIES,
    SELECTIONS,
    TANGENT_SCALES,
    CurveRequest,
    curve_batch,
    curve_single,
)


def curve_cmd(
    family: str = typer.Option("quintic-ph", "--family", metavar="NAME",
                               help=f"Curve family: {', '.join(FAMILIES)}."),
    selection: str = typer.Option("min-energy", "--selection", metavar="NAME",
                                  help=f"quintic-ph free angles: {', '.join(SELECTIONS)}."),
    base: str = typer.Option("0,0,0", "--base", metavar="X,Y,Z", help="Base point (mm)."),
    base_tangent: str = typer.Option("0,0,1", "--base-tangent", metavar="X,Y,Z",
                                     help="Base tangent."),
    tip: str | None = typer.Option(None, "--tip", metavar="X,Y,Z", help="Tip point (mm)."),
    tip_tangent: str | None = typer.Option(None, "--tip-tangent", metavar="X,Y,Z",
                                           help="Tip tangent."),
    tangent_scale: str = typer.Option(
        "chord", "--tangent-scale", metavar="NAME",
        help=f"Tangent magnitudes, {', '.join(TANGENT_SCALES)}: chord scales both to |tip-base| "
             "(as every command), length to --length, raw keeps them as given."),
    length: float | None = typer.Option(None, "--length", metavar="MM",
                                        help="Backbone length (mm) for --tangent-scale length."),
    energy: str = typer.Option("bending", "--energy", metavar="NAME",
                               help=f"Energy minimised: {', '.join(ENERGIES)}."),
    min_length: float | None = typer.Option(None, "--min-length", metavar="MM",
                                            help="Minimum arc length (mm)."),
    max_length: float | None = typer.Option(None, "--max-length", metavar="MM",
                                            help="Maximum arc length (mm)."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object."),
    batch: Annotated[Path | None, typer.Option(
        "--batch", metavar="POSES", help="POSES.csv or .parquet with base_x..tip_tangent_z.")] = None,
    out: Annotated[Path | None, typer.Option(
        "--out", metavar="FILE", help="RESULTS.parquet for --batch (its folder is created).")] = None,
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace an existing --out file."),
    traceback: bool = TracebackOpt,
) -> None:
    """Fit one curve family to a pose (Hermite data) and print its shape measures.

    A pose without a curve (no solution) exits 4, in text, --json and --batch alike; the
    result (its status and reason) is printed or written all the same.
    """
    if family not in FAMILIES:
        fail(f"--family: unknown curve family {family!r}; valid: {', '.join(FAMILIES)}.",
             ExitStatus.USAGE)
    if selection not in SELECTIONS:
        fail(f"--selection must be one of {', '.join(SELECTIONS)}, got {selection!r}.",
             ExitStatus.USAGE)
    if energy not in ENERGIES:
        fail(f"--energy must be one of {', '.join(ENERGIES)}, got {energy!r}.", ExitStatus.USAGE)
    if tangent_scale not in TANGENT_SCALES:
        fail(f"--tangent-scale must be raw, chord or length, got {tangent_scale!r}.",
             ExitStatus.USAGE)
    if tangent_scale == "length" and length is None and batch is None:
        fail("--length is required with --tangent-scale length.")
    for name, val in (("--length", length), ("--min-length", min_length),
                      ("--max-length", max_length)):
        if val is not None and not math.isfinite(val):
            fail(f"{name} must be a finite number, got {val}.")
    req = CurveRequest(family=family, selection=selection, energy=energy,
                       tangent_scale=tangent_scale, length=length, min_length=min_length,
                       max_length=max_length)
    if batch is not None:
        if out is None:
            fail("--out RESULTS.parquet is required with --batch.")
        res = run_command(curve_batch, req, batch, out, overwrite, traceback=traceback)
        curve, target, n_ok = res.curve, res.out, res.n_ok
        summary = {"poses": curve.n_frames, "ok": n_ok, "failed": curve.n_frames - n_ok,
                   "out": str(target)}
        if as_json:
            typer.echo(json.dumps(summary))
        else:
            typer.echo(f"{family}: {n_ok}/{curve.n_frames} poses ok -> {target}")
            bad = [i for i, st in enumerate(curve.status) if st != "ok"]
            for i in bad[:20]:
                typer.echo(f"  pose {i}: {curve.status[i]}: {curve.reason[i]}", err=True)
        if n_ok < curve.n_frames:  # the table is written; some poses have no curve
            raise typer.Exit(int(ExitStatus.PARTIAL))
        return
    if tip is None or tip_tangent is None:
        fail("--tip and --tip-tangent are required (or use --batch).", ExitStatus.USAGE)
    vectors = {"base": base, "base_tangent": base_tangent, "tip": tip,
               "tip_tangent": tip_tangent}
    res = run_command(curve_single, req, vectors, traceback=traceback)
    if as_json:
        typer.echo(json.dumps(res))
        if res["status"] != "ok":
            raise typer.Exit(int(ExitStatus.PARTIAL))
        return
    lines = [f"family     {res['family']}" + (f" ({res['selection']})"
                                               if res["selection"] else ""),
             f"status     {res['status']}" + (f": {res['reason']}" if res["reason"] else "")]
    if res["status"] == "ok":
        lines.append(f"length     {res['length']:.6g} mm")
        lines.append(f"bending    {res['bending_energy']:.6g} 1/mm")
        lines.append(f"total      {res['total_energy']:.6g} 1/mm")
        if "phi0" in res:
            lines.append(f"phi0, phi2 {res['phi0']:.6f}, {res['phi2']:.6f} rad "
                         "(standard frame)")
        if "tip_tangent_miss_rad" in res:
            lines.append(f"tip miss   {math.degrees(res['tip_tangent_miss_rad']):.3f} deg")
        lines.append("control points (mm):")
        lines += ["  " + ", ".join(f"{v:.6g}" for v in p) for p in res["control_points"]]
    typer.echo("\n".join(lines))
    if res["status"] != "ok":
        raise typer.Exit(int(ExitStatus.PARTIAL))


def register(app: typer.Typer) -> None:
    """Add the ``curve`` command to ``app``."""
    app.command("curve", epilog=epilog(
        "phshape curve --family quintic-ph --base 0,0,0 --base-tangent 0,0,1 --tip 60,0,240 "
        "--tip-tangent 1,0,1 --json"))(curve_cmd)
