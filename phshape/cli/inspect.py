"""``phshape inspect TAKE [--json]``: what is in a take, before writing a config."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

from phshape.cli import run_command
from phshape.cli._common import StrictOpt, TracebackOpt, epilog
from phshape.pipeline.inspect import inspect_take

_UNIT_NAMES = {"m": "metres", "cm": "centimetres", "mm": "millimetres"}
_FORMAT_NAMES = {"motive-csv": "Motive CSV", "c3d": "C3D", "parquet": "phshape Parquet"}


def _plural(kind: str, n: int) -> str:
    word = kind.lower()
    if n == 1:
        return word
    return word[:-1] + "ies" if word.endswith("body") else word + "s"


def _rate(value) -> str:
    return "unknown" if value is None else f"{value:g} Hz"


def _pct(fraction: float) -> str:
    if fraction == 0:
        return "0 %"
    if fraction == 1:
        return "100 % (never tracked)"
    return f"{100 * fraction:.1f} %"


def format_report(info: dict, *, show_unlabeled: bool = False) -> str:
    """The human-readable report: aligned key/value lines, then one table row per entity.

    Unlabeled markers (Motive starts a new one at every re-acquisition, so there can be
    thousands) are summarised in one line unless ``show_unlabeled``.
    """
    gaps = info["frame_gaps"]
    if gaps:
        shown = ", ".join(f"{g['after']}->{g['next']}" for g in gaps[:5])
        more = f" (+{len(gaps) - 5} more)" if len(gaps) > 5 else ""
        gap_text = f"{len(gaps)} ({info['missing_frames_in_gaps']} frames missing: {shown}{more})"
    else:
        gap_text = "none (contiguous)"
    if info["length_units"]:
        src = {"file": "from the file", "override": "from the command line"}.get(
            info["length_units_source"] or "", "")
        units = f"{_UNIT_NAMES[info['length_units']]} ({info['length_units']}) {src}".rstrip()
    else:
        units = ("not in the file: set [capture] length_units = \"m\", \"cm\" or \"mm\" in the "
                 "config (or --length-units)")
    rot = info["rotation_type"] or "none (no rotation columns)"
    if info["rotation_type"] and info["rotation_type"] != "Quaternion":
        rot += " Euler, degrees, intrinsic"
    if info["rotation_type_assumed"]:
        rot += " (not in the file; Motive's default assumed)"
    expected = info.get("expected_frames")
    frames = f"{info['n_frames']} (first {info['first_frame']}, last {info['last_frame']})"
    if expected is not None and expected != info["n_frames"]:
        frames += f"; the header says {expected} exported"
    rows = [
        ("File", info["file"]),
        ("Format", _FORMAT_NAMES.get(info.get("format", ""), info.get("format", ""))),
    ]
    if info["format_version"]:
        rows.append(("Format version", info["format_version"]))
    rows += [
        ("Take name", info["take_name"] or "-"),
        ("Frames", frames),
        ("Frame gaps", gap_text),
    ]
    if info["duplicate_frames"]:
        rows.append(("Duplicate frames", ", ".join(map(str, info["duplicate_frames"][:10]))))
    rows += [
        ("Capture rate", _rate(info["capture_frame_rate"])),
        ("Export rate", _rate(info["export_frame_rate"])),
        ("Length units", units),
        ("Rotation type", rot),
        ("Coordinate space", info["coordinate_space"] or "not in the file"),
    ]
    if info["has_timecode"]:
        rows.append(("TimeCode", "yes"))
    analog = info.get("analog_channels") or 0
    if analog:
        rate = info.get("analog_rate")
        rows.append(("Analog channels", f"{analog}" + (f" at {rate:g} Hz" if rate else "")
                     + " (not read: phshape uses the markers)"))
    reach = info.get("reach")
    if reach:
        verdict = "plausible" if reach["plausible"] else (
            f"NOT plausible (outside a factor {reach['allowed_factor']:g}): check the units")
        rows.append(("Base to tip", f"median {reach['median_base_tip_mm']:.1f} mm over "
                     f"{reach['frames_with_pose']} frames; configured arm "
                     f"{reach['configured_length_mm']:.1f} mm; {verdict}"))
    for w in info.get("warnings", []):
        rows.append(("Warning", w))
    width = max(len(k) for k, _ in rows)
    lines = [f"{k:<{width}}  {v}" for k, v in rows]
    entities = info["rigid_bodies"] + info["markers"] + info["other_entities"]
    unlabeled = [e for e in entities if e.get("unlabeled")]
    if not show_unlabeled:
        entities = [e for e in entities if not e.get("unlabeled")]
    lines.append("")
    if not entities and not unlabeled:
        lines.append("No rigid bodies or markers.")
        return "\n".join(lines)
    header = ("Type", "Name", "Columns", "Missing")
    table = [(e["type"], e["name"], str(e["n_columns"]), _pct(e["missing_fraction"]))
             for e in entities]
    widths = [max(len(r[i]) for r in [header, *table]) for i in range(4)]
    fmt = f"{{:<{widths[0]}}}  {{:<{widths[1]}}}  {{:>{widths[2]}}}  {{}}"
    if table:
        lines.append(fmt.format(*header))
        lines.append(fmt.format(*("-" * w for w in widths[:3]), "-" * len(header[3])))
        lines += [fmt.format(*r) for r in table]
    counts: dict[str, int] = {}
    for e in entities:
        if not e.get("unlabeled"):
            counts[e["type"]] = counts.get(e["type"], 0) + 1
    summary = [f"{n} {_plural(t, n)}" for t, n in counts.items()]
    if unlabeled:
        never = sum(e["missing_fraction"] == 1.0 for e in unlabeled)
        mean = sum(1 - e["missing_fraction"] for e in unlabeled) / len(unlabeled)
        summary.append(f"{len(unlabeled)} unlabeled marker{'s' if len(unlabeled) != 1 else ''} "
                       f"(tracked {100 * mean:.1f} % of frames on average, {never} never"
                       + ("" if show_unlabeled else "; --all lists them") + ")")
    lines.append("")
    lines.append(", ".join(summary))
    return "\n".join(lines)


def _inspect(path: Path, as_json: bool, length_units: str | None, show_all: bool,
             config: Path | None) -> None:
    info = inspect_take(path, length_units, config)
    if as_json:
        typer.echo(json.dumps(info, indent=2, ensure_ascii=False))
    else:
        typer.echo(format_report(info, show_unlabeled=show_all))


def inspect_cmd(
    take: Annotated[Path, typer.Argument(help="Motive CSV export, C3D file or phshape Parquet file, or a take folder "
                                         "(its take.csv / take.c3d / take.parquet).",
                                         metavar="TAKE")],
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
    length_units: Annotated[str | None, typer.Option(
        "--length-units", metavar="UNIT",
        help="Unit of the file when it does not say (m, cm, mm).")] = None,
    config: Annotated[Path | None, typer.Option(
        "--config", "-c", metavar="FILE", exists=True, dir_okay=False,
        help="Read the take as the commands do with this config and print the median "
             "base-to-tip distance against the configured arm length.")] = None,
    show_all: Annotated[bool, typer.Option(
        "--all", help="List every unlabeled marker too.")] = False,
    strict: bool = StrictOpt,
    traceback: bool = TracebackOpt,
) -> None:
    """Show what is in a take: format, version, frames, gaps, rates, units, rigid bodies, markers."""
    run_command(_inspect, take, as_json, length_units, show_all, config, traceback=traceback,
                strict=strict, quiet=as_json)


def register(app: typer.Typer) -> None:
    app.command("inspect", epilog=epilog(
        "phshape inspect data/cbha_trajectory/take.csv --config data/cbha_trajectory/config.toml"
    ))(inspect_cmd)
