"""``phshape curve``: one pose (or a batch file of poses) through one curve family."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Annotated

import numpy as np
import typer

from phshape.cli import ExitStatus, fail, run_command
from phshape.curves import CURVE_FAMILIES, get_family
from phshape.curves.quintic_ph import ENERGIES, SELECTIONS
from phshape.errors import InputError

_VECTORS = ("base", "base_tangent", "tip", "tip_tangent")
_COLUMNS = [f"{v}_{c}" for v in _VECTORS for c in "xyz"]


def _parse_vector(text: str, option: str) -> np.ndarray:
    parts = [p.strip() for p in text.split(",")]
    try:
        vals = [float(p) for p in parts]
    except ValueError:
        raise InputError(f"{option} must be three comma-separated numbers, got {text!r}.") from None
    if len(vals) != 3:
        raise InputError(f"{option} must be three comma-separated numbers, got {text!r}.")
    if not all(math.isfinite(v) for v in vals):
        raise InputError(f"{option} contains NaN or infinite values, got {text!r}.")
    return np.array(vals)


def _options_for(family, selection, energy, min_length, max_length):
    if family == "quintic-ph":
        return {"selection": selection, "energy": energy, "min_length": min_length,
                "max_length": max_length}
    return {}


def build_curves(family, base, base_tangent, tip, tip_tangent, *, tangent_scale="raw",
                 length=None, selection="min-energy", energy="bending", min_length=None,
                 max_length=None):
    """Build the curves of one family for Hermite data (n_frames, 3); returns the curve object."""
    cls = get_family(family)
    return cls.from_hermite(base, base_tangent, tip, tip_tangent, tangent_scale=tangent_scale,
                            length=length,
                            **_options_for(family, selection, energy, min_length, max_length))


def _num(x):
    x = float(x)
    return x if math.isfinite(x) else None


def summarise(curve, selection) -> list[dict]:
    """One JSON-ready dict per frame with the fields of issue 2."""
    with np.errstate(invalid="ignore", divide="ignore"):
        lengths = curve.length()
        eb = curve.bending_energy()
        et = curve.total_energy()
    rows = []
    for i in range(curve.n_frames):
        row = {
            "family": curve.family,
            "selection": selection if curve.family == "quintic-ph" else None,
            "status": str(curve.status[i]),
            "reason": str(curve.reason[i]),
            "control_points": [[_num(v) for v in p] for p in curve.control_points[i]],
            "length": _num(lengths[i]),
            "bending_energy": _num(eb[i]),
            "total_energy": _num(et[i]),
        }
        if curve.family == "quintic-ph":
            row["phi0"] = _num(curve.phi0[i])
            row["phi2"] = _num(curve.phi2[i])
        if curve.family == "arc":
            row["weights"] = [_num(v) for v in curve.weights[i]]
            row["tip_tangent_miss_rad"] = _num(curve.tip_tangent_miss_rad[i])
        if curve.family == "cubic-ph":
            row["n_solutions"] = int(curve.n_solutions[i])
        rows.append(row)
    return rows


def _single(args) -> dict:
    vecs = [_parse_vector(args[k], "--" + k.replace("_", "-")) for k in _VECTORS]
    curve = build_curves(args["family"], *vecs, tangent_scale=args["tangent_scale"],
                         length=args["length"], selection=args["selection"],
                         energy=args["energy"], min_length=args["min_length"],
                         max_length=args["max_length"])
    if curve.status[0] == "invalid-input":
        msg = curve.reason[0]
        for k in _VECTORS:  # name the CLI option, not the Python argument
            msg = msg.replace(f"`{k}`", f"--{k.replace('_', '-')}")
        raise InputError(msg.replace("tangent_scale=", "--tangent-scale ").replace("`length`",
                                                                                  "--length"))
    return summarise(curve, args["selection"])[0]


def _read_batch(path: Path):
    import pandas as pd

    if not path.exists():
        raise InputError(f"{path}: no such file (--batch).")
    try:
        reader = pd.read_parquet if path.suffix.lower() == ".parquet" else pd.read_csv
        df = reader(path)
    except Exception as exc:  # noqa: BLE001 - any reader failure is a bad input file
        raise InputError(f"{path}: cannot be read as a poses table ({exc}).") from None
    missing = [c for c in _COLUMNS if c not in df.columns]
    if missing:
        raise InputError(f"{path}: missing columns {', '.join(missing)} (--batch).")
    values = df[_COLUMNS].apply(pd.to_numeric, errors="coerce").to_numpy(dtype=float)
    return df, values.reshape(-1, 4, 3)


def _batch(args):
    import pandas as pd

    path = Path(args["batch"])
    df, vals = _read_batch(path)
    length = None
    if args["tangent_scale"] == "length":
        if "length" in df.columns:
            length = pd.to_numeric(df["length"], errors="coerce").to_numpy(dtype=float)
        elif args["length"] is not None:
            length = args["length"]
        else:
            raise InputError("--length or a `length` column is required with "
                             "--tangent-scale length.")
    curve = build_curves(args["family"], vals[:, 0], vals[:, 1], vals[:, 2], vals[:, 3],
                         tangent_scale=args["tangent_scale"], length=length,
                         selection=args["selection"], energy=args["energy"],
                         min_length=args["min_length"], max_length=args["max_length"])
    rows = summarise(curve, args["selection"])
    out = pd.DataFrame(rows)
    out.insert(0, "pose", np.arange(len(rows)))
    out["control_points"] = [json.dumps(r["control_points"]) for r in rows]
    if "weights" in out.columns:
        out["weights"] = [json.dumps(r["weights"]) for r in rows]
    target = Path(args["out"])
    tmp = target.with_name(target.name + ".tmp")
    out.to_parquet(tmp, index=False)
    tmp.replace(target)  # written whole or not at all
    return curve, target


def register(app: typer.Typer) -> None:
    """Add the ``curve`` command to ``app``."""
    families = list(CURVE_FAMILIES)

    @app.command("curve")
    def curve_cmd(
        family: str = typer.Option("quintic-ph", "--family",
                                   help=f"Curve family: {', '.join(families)}."),
        selection: str = typer.Option("min-energy", "--selection",
                                      help=f"quintic-ph free angles: {', '.join(SELECTIONS)}."),
        base: str = typer.Option("0,0,0", "--base", help="Base point x,y,z (mm)."),
        base_tangent: str = typer.Option("0,0,1", "--base-tangent", help="Base tangent x,y,z."),
        tip: str | None = typer.Option(None, "--tip", help="Tip point x,y,z (mm)."),
        tip_tangent: str | None = typer.Option(None, "--tip-tangent", help="Tip tangent x,y,z."),
        tangent_scale: str = typer.Option("raw", "--tangent-scale",
                                          help="raw | chord | length (tangent magnitudes)."),
        length: float | None = typer.Option(None, "--length",
                                            help="Backbone length (mm) for --tangent-scale length."),
        energy: str = typer.Option("bending", "--energy",
                                   help=f"Energy minimised: {', '.join(ENERGIES)}."),
        min_length: float | None = typer.Option(None, "--min-length", help="Minimum arc length."),
        max_length: float | None = typer.Option(None, "--max-length", help="Maximum arc length."),
        as_json: bool = typer.Option(False, "--json", help="Print one JSON object."),
        batch: Annotated[Path | None, typer.Option(
            "--batch", help="POSES.csv|.parquet with base_x..tip_tangent_z.")] = None,
        out: Annotated[Path | None, typer.Option(
            "--out", help="RESULTS.parquet for --batch.")] = None,
        traceback: bool = typer.Option(False, "--traceback", help="Show tracebacks."),
    ) -> None:
        """Fit one curve family to a pose (Hermite data) and print its shape measures.

        Example: phshape curve --family quintic-ph --base 0,0,0 --base-tangent 1,0,1
        --tip 1,1,1 --tip-tangent 0,1,1 --json
        """
        if family not in CURVE_FAMILIES:
            fail(f"--family: unknown curve family {family!r}; valid: {', '.join(families)}.")
        if selection not in SELECTIONS:
            fail(f"--selection must be one of {', '.join(SELECTIONS)}, got {selection!r}.")
        if energy not in ENERGIES:
            fail(f"--energy must be one of {', '.join(ENERGIES)}, got {energy!r}.")
        if tangent_scale not in ("raw", "chord", "length"):
            fail(f"--tangent-scale must be raw, chord or length, got {tangent_scale!r}.")
        if tangent_scale == "length" and length is None and batch is None:
            fail("--length is required with --tangent-scale length.")
        for name, val in (("--length", length), ("--min-length", min_length),
                          ("--max-length", max_length)):
            if val is not None and not math.isfinite(val):
                fail(f"{name} must be a finite number, got {val}.")
        args = dict(family=family, selection=selection, base=base, base_tangent=base_tangent,
                    tip=tip, tip_tangent=tip_tangent, tangent_scale=tangent_scale, length=length,
                    energy=energy, min_length=min_length, max_length=max_length, batch=batch,
                    out=out)
        if batch is not None:
            if out is None:
                fail("--out RESULTS.parquet is required with --batch.")
            curve, target = run_command(_batch, args, traceback=traceback)
            n_ok = int(np.sum(curve.status == "ok"))
            summary = {"poses": curve.n_frames, "ok": n_ok, "failed": curve.n_frames - n_ok,
                       "out": str(target)}
            if as_json:
                typer.echo(json.dumps(summary))
            else:
                typer.echo(f"{family}: {n_ok}/{curve.n_frames} poses ok -> {target}")
                for i in np.flatnonzero(curve.status != "ok")[:20]:
                    typer.echo(f"  pose {i}: {curve.status[i]}: {curve.reason[i]}", err=True)
            return
        if tip is None or tip_tangent is None:
            fail("--tip and --tip-tangent are required (or use --batch).", ExitStatus.USAGE)
        res = run_command(_single, args, traceback=traceback)
        if as_json:
            typer.echo(json.dumps(res))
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
