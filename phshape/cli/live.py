"""``phshape live``."""

from __future__ import annotations

import sys
from pathlib import Path

import typer

from phshape.cli import fail, run_command
from phshape.cli._common import (
    ConfigOpt,
    EnergyOpt,
    OverwriteOpt,
    QuietOpt,
    SamplesOpt,
    SelectionOpt,
    StrictOpt,
    TangentOpt,
    TracebackOpt,
    curve_options,
    epilog,
    load_calibration,
)
from phshape.pipeline.curve import FAMILIES


def _ms(v) -> str:
    return "-" if v is None else f"{v:.3g} ms"


def _status_line(st: dict) -> None:
    def ms(v):
        return "-" if v is None else f"{v:.2f}"
    line = (f"in {st['in_per_s']:6.1f}/s  out {st['out_per_s']:6.1f}/s  frames {st['frames_out']}"
            f"  dropped {st['dropped']}  malformed {st['malformed']}  latency p50 "
            f"{ms(st['p50_ms'])} ms p99 {ms(st['p99_ms'])} ms")
    sys.stderr.write("\r" + line[:150].ljust(100))
    sys.stderr.flush()


def live(
    source: str = typer.Option(None, "--source", metavar="URL", help=(
        "natnet://HOST[:PORT] (OptiTrack Motive, unicast; PORT is the command port, default "
        "1510; ?data=PORT sets the local data port, default 1511). See docs/live.md.")),
    replay: Path = typer.Option(None, "--replay", metavar="TAKE", help=(
        "Replay a take (Motive CSV, C3D, Parquet, or a folder holding one) at its own rate.")),
    speed: str = typer.Option("1", "--speed", metavar="X", help=(
        "--replay: X times the take's rate; 0 or max: as fast as possible.")),
    config: Path = ConfigOpt,
    curve: str = typer.Option("quintic-ph", "--curve", help=f"Curve family: {', '.join(FAMILIES)}."),
    selection: str = SelectionOpt,
    energy: str = EnergyOpt,
    tangent_scale: str = TangentOpt,
    samples: int = SamplesOpt,
    min_length: float = typer.Option(None, "--min-length", help="quintic-ph: lower bound on the backbone length (mm)."),
    max_length: float = typer.Option(None, "--max-length", help="quintic-ph: upper bound on the backbone length (mm)."),
    calibration: Path = typer.Option(None, "--calibration", exists=True, dir_okay=False, help=(
        "calibration.json from `phshape calibrate`: the calibrated quintic PH shape.")),
    load_model: Path = typer.Option(None, "--load-model", exists=True, help=(
        "load_model.json from `phshape load-model`: shapes from the predicted loaded tip pose "
        "for --mass-g.")),
    mass_g: float = typer.Option(None, "--mass-g", min=0.0, help="With --load-model: payload mass (g)."),
    record: Path = typer.Option(None, "--record", metavar="DIR", help=(
        "Record a take folder (take.parquet, config.toml, shapes.parquet, backbone.parquet, "
        "manifest.json), flushed every second: a killed run keeps every flushed frame.")),
    assemble: Path = typer.Option(None, "--assemble", metavar="DIR", help=(
        "Only join the flushed parts of a killed --record DIR into its tables, and exit.")),
    flush_frames: int = typer.Option(360, "--flush-frames", min=1, metavar="N", help=(
        "--record: flush a part every N frames ...")),
    flush_seconds: float = typer.Option(1.0, "--flush-seconds", min=0.0, metavar="S", help=(
        "... or every S seconds, whichever comes first.")),
    publish: str = typer.Option(None, "--publish", metavar="URL", help=(
        "udp://HOST:PORT: one JSON datagram per frame (schema phshape.live 1, docs/live.md).")),
    publish_points: int = typer.Option(20, "--publish-points", min=2, metavar="N", help=(
        "Backbone points per datagram.")),
    view: bool = typer.Option(False, "--view", help=(
        "Serve a live 3D view on http://127.0.0.1:PORT (--view-port).")),
    view_port: int = typer.Option(8765, "--view-port", min=0, max=65535, metavar="PORT",
                                  help="Port of --view (0: any free port)."),
    duration: float = typer.Option(None, "--duration", min=0.0, metavar="S", help=(
        "Stop after S seconds (default: at the take's end, or Ctrl-C).")),
    max_frames: int = typer.Option(None, "--max-frames", min=1, metavar="N", help="Stop after N frames."),
    max_age_ms: float = typer.Option(50.0, "--max-age-ms", min=0.0, metavar="MS", help=(
        "NatNet: a frame older than this when its turn comes is dropped (counted); 0: never.")),
    overwrite: bool = OverwriteOpt,
    quiet: bool = QuietOpt,
    strict: bool = StrictOpt,
    traceback: bool = TracebackOpt,
) -> None:
    """The arm's shape at the mocap rate, from Motive (NatNet) or a replayed take.

    Per frame: pose -> curve (as `phshape reconstruct`, same numbers) -> the outputs:
    --publish (UDP datagrams), --record (a take folder that reconstruct and compare-curves
    read), --view (a page in the browser). A status line on the terminal shows frames in/out
    per second, dropped frames and the latency (receipt to publication) p50/p99; the summary at
    the end gives p50, p99 and max. Ctrl-C or SIGTERM end the run normally.
    """
    from phshape.live import assemble as do_assemble
    from phshape.live import run_live

    if assemble is not None:
        man = run_command(do_assemble, assemble, traceback=traceback, strict=strict)
        if not quiet:
            typer.echo(f"{assemble}: {man['frames_recorded']} frames assembled "
                       f"(take.parquet, shapes.parquet, backbone.parquet)")
        return
    if (source is None) == (replay is None):
        fail("give one of --source natnet://HOST[:PORT] and --replay TAKE.")
    if source is not None and not source.lower().startswith("natnet://"):
        fail(f"--source {source}: expected natnet://HOST[:PORT].")
    opts = curve_options(selection, energy, tangent_scale, samples, min_length, max_length)
    cal = load_calibration(calibration)
    family = "quintic-ph-cal" if cal is not None else curve
    if cal is not None and curve != "quintic-ph":
        fail("--calibration applies to --curve quintic-ph only.")
    if load_model is None and mass_g is not None:
        fail("--mass-g applies with --load-model only.")
    load = None
    if load_model is not None:
        from phshape.pipeline.load_model import LoadOptions, ensure_model_path, read_load_model

        model_path = run_command(ensure_model_path, load_model, traceback=traceback, strict=strict)
        load = LoadOptions(model=run_command(read_load_model, model_path, traceback=traceback,
                                             strict=strict),
                           model_path=model_path, mass_g=mass_g, compare_take=None)
    show = None if quiet or not sys.stderr.isatty() else _status_line
    viewer = None
    if view:
        from phshape.live.view import LiveView

        viewer = run_command(LiveView, view_port, traceback=traceback)
        typer.echo(f"live view: {viewer.url}", err=True)
    src = source if source is not None else str(replay)
    summary = run_command(
        run_live, src, config, family, opts=opts, calibration=cal, load=load, speed=speed,
        record=record, publish=publish, overwrite=overwrite, publish_points=publish_points,
        max_age_s=max_age_ms / 1e3, on_status=show, view=viewer,
        duration_s=duration, max_frames=max_frames, flush_frames=flush_frames,
        flush_seconds=flush_seconds, traceback=traceback, strict=strict)
    if show is not None:
        sys.stderr.write("\n")
    if quiet:
        return
    lat = summary["latency"]["receipt_to_publish"]
    typer.echo(f"{summary['frames_out']} frames published of {summary['frames_in']} received "
               f"({summary['dropped']} dropped, {summary['malformed_packets']} malformed packets) "
               f"with {family} in {summary['seconds']:.2f} s; latency p50 {_ms(lat['p50_ms'])}, "
               f"p99 {_ms(lat['p99_ms'])}, max {_ms(lat['max_ms'])}")
    cap = summary["latency"].get("capture_to_publish")
    if cap:
        typer.echo(f"capture-to-publish: p50 {_ms(cap['p50_ms'])}, p99 {_ms(cap['p99_ms'])}, "
                   f"max {_ms(cap['max_ms'])}")
    if record is not None:
        typer.echo(f"recorded: {record} (take.parquet, shapes.parquet, backbone.parquet)")


def register(app: typer.Typer) -> None:
    """Add this module's command(s) to ``app``."""
    app.command("live", epilog=epilog(
        "phshape live --replay data/cbha_trajectory --speed 3 --record results/live"))(live)
