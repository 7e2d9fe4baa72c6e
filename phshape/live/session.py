"""A live run: source -> blocks -> shapes -> publish / record / view, with latency measured.

:func:`open_source` makes a source from ``natnet://HOST[:PORT]`` or a take path; :class:`LiveRun`
runs it through a :class:`~phshape.live.blocks.BlockProcessor`; :func:`stream` is the Python API
(``for shape in phshape.stream(source, cfg, family=...)``), :func:`run_live` the CLI's use case.

Latency: a frame's latency is the time from its receipt (a replay: the moment it fell due) to its
publication (after its datagram was sent, or its result computed when nothing is published).
Sources that receive from the network (NatNet) keep the latest frames in a small ring that the
receiver never waits on; a frame older than ``max_age_s`` when its turn comes is dropped and
counted (``dropped_stale``), like one the ring overwrote (``dropped_overflow``).
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from phshape.errors import InputError
from phshape.io.outputs import file_sha256
from phshape.live.blocks import (
    Block,
    BlockProcessor,
    BlockShapes,
    check_streamable,
    quiet_pose_log,
    rows_of,
)
from phshape.live.publish import UdpPublisher, encode, frame_message
from phshape.live.record import Recorder
from phshape.live.replay import ReplaySource, parse_speed
from phshape.live.stats import Counters, LatencyStats
from phshape.pipeline.common import (
    CurveOptions,
    config_dict,
    load_config_for,
    resolve_takes,
)
from phshape.take.config import load_config


@dataclass(frozen=True)
class LiveShape:
    """One frame's result, as :func:`stream` yields it (mm, base frame)."""

    frame: int
    time: float
    status: str                 # "ok", "no-pose", or the curve's status
    reason: str                 # why not ok ("" when ok)
    tip: np.ndarray             # (3,)
    tip_tangent: np.ndarray     # (3,)
    h: np.ndarray               # (N,)
    backbone: np.ndarray        # (N, 3), NaN without a curve
    level_errors: dict          # level name -> distance to the curve (mm), NaN if untracked
    level_points: dict          # level name -> (3,) tracked point
    shape: dict                 # the frame's shapes.parquet row (reconstruct's columns)
    latency_s: float            # receipt -> result (s)
    system_latency_s: float     # NatNet: the server's exposure -> transmit time (s), else NaN

    @property
    def ok(self) -> bool:
        return self.status == "ok"


def frames_of(bs: BlockShapes, latency: np.ndarray) -> Iterator[LiveShape]:
    for i in range(bs.n):
        yield LiveShape(
            frame=int(bs.frame[i]), time=float(bs.time[i]), status=str(bs.status[i]),
            reason=str(bs.reason[i]), tip=bs.tip[i].copy(), tip_tangent=bs.tip_tangent[i].copy(),
            h=bs.h, backbone=bs.backbone[i].copy(),
            level_errors={n: float(bs.level_errors[i, j]) for j, n in enumerate(bs.level_names)},
            level_points={n: bs.level_points[i, j].copy() for j, n in enumerate(bs.level_names)},
            shape={k: (v[i].item() if hasattr(v[i], "item") else v[i]) for k, v in bs.shapes.items()},
            latency_s=float(latency[i]), system_latency_s=float(bs.system_latency[i]))


def is_natnet(source) -> bool:
    return isinstance(source, str) and source.lower().startswith("natnet://")


def resolve_config(source, config):
    """The run's Config: ``config`` (a path or a Config), else the replayed take's config.toml."""
    if config is not None and not isinstance(config, (str, Path)):
        return config
    if is_natnet(source):
        if config is None:
            raise InputError(f"{source}: a NatNet source needs --config (the robot's config).")
        return load_config(Path(config))
    path = resolve_takes([source])
    if len(path) != 1:
        raise InputError(f"--replay {source}: expected one take, got {len(path)}.")
    return load_config_for(config, path[0])


def open_source(source, cfg, *, speed: float = 1.0, **natnet_kw):
    """A source object: ``natnet://HOST[:PORT]``, a take path (replay), or a source object."""
    if hasattr(source, "blocks"):
        return source
    if is_natnet(source):
        from phshape.live.natnet import NatNetSource

        return NatNetSource(source, cfg, **natnet_kw)
    path = resolve_takes([source])
    return ReplaySource(path[0], cfg, parse_speed(speed))


@dataclass
class LiveRun:
    """Runs a source through a processor to the sinks; counts and times every frame."""

    source: object
    processor: BlockProcessor
    recorder: Recorder | None = None
    publisher: UdpPublisher | None = None
    viewer: object = None
    max_age_s: float = 0.05
    on_status: Callable[[dict], None] | None = None
    status_every_s: float = 0.5
    latency: LatencyStats = field(default_factory=LatencyStats)
    capture_latency: LatencyStats = field(default_factory=LatencyStats)
    counters: Counters = field(default_factory=Counters)
    clock: Callable[[], float] = time.perf_counter

    def __post_init__(self) -> None:
        self.started = self.clock()
        self._last_status = self.started
        self._window = [self.started, 0, 0]      # start, in, out of the status window
        self.interrupted = False

    def _drop_stale(self, block: Block) -> Block | None:
        if not getattr(self.source, "drops", False) or self.max_age_s <= 0:
            return block
        age = self.clock() - np.asarray(block.received, float)
        keep = age <= self.max_age_s
        if keep.all():
            return block
        self.counters.dropped_stale += int((~keep).sum())
        if not keep.any():
            return None
        idx = np.flatnonzero(keep)
        lo, hi = int(idx[0]), int(idx[-1]) + 1      # the stale ones are the oldest
        return Block(rows_of(block.capture, lo, hi), block.time[lo:hi], block.received[lo:hi],
                     None if block.system_latency is None else block.system_latency[lo:hi],
                     None if block.missing is None else block.missing[lo:hi])

    def blocks(self) -> Iterator[tuple[BlockShapes, np.ndarray]]:
        """``(shapes, latency)`` per processed block, until the source ends or is stopped."""
        with quiet_pose_log():
            try:
                for block in self.source.blocks():
                    if block is None:         # a source waiting for frames: the status goes on
                        self._status(self.clock())
                        continue
                    block = self._drop_stale(block)
                    if block is None:
                        continue
                    bs = self.processor.process(block)
                    self._publish(bs)
                    done = self.clock()
                    lat = done - bs.received
                    self.latency.add(lat)
                    self.capture_latency.add(lat + bs.system_latency)
                    self.counters.frames_out += bs.n
                    for s in bs.status:
                        self.counters.status[s] = self.counters.status.get(s, 0) + 1
                    if self.recorder is not None:
                        self.recorder.add(block.capture, bs, self.all_counters(), self.summary_latency())
                    if self.viewer is not None:
                        self.viewer.update(bs, lat, self.status())
                    self._status(done)
                    yield bs, lat
            except KeyboardInterrupt:
                self.interrupted = True
            finally:
                with contextlib.suppress(Exception):
                    self.source.close()

    def _publish(self, bs: BlockShapes) -> None:
        if self.publisher is None:
            return
        fam = self.processor.family
        for i in range(bs.n):
            lat = self.clock() - bs.received[i]
            self.publisher.send(encode(frame_message(bs, i, fam, self.publisher.points, lat)))

    def all_counters(self) -> Counters:
        c = self.counters
        src = getattr(self.source, "counters", None)
        if src is not None:
            c.frames_in = src.frames_in
            c.dropped_overflow = src.dropped_overflow
            c.malformed = src.malformed
            c.reconnects = src.reconnects
            c.model_changes = src.model_changes
        return c

    def summary_latency(self) -> dict:
        out = {"receipt_to_publish": self.latency.summary_ms()}
        if self.capture_latency.n:
            out["capture_to_publish"] = self.capture_latency.summary_ms()
        return out

    def status(self) -> dict:
        now = self.clock()
        c = self.all_counters()
        start, fin, fout = self._window
        dt = max(now - start, 1e-9)
        return {"elapsed_s": now - self.started, "in_per_s": (c.frames_in - fin) / dt,
                "out_per_s": (c.frames_out - fout) / dt, "frames_in": c.frames_in,
                "frames_out": c.frames_out, "dropped": c.dropped, "malformed": c.malformed,
                "p50_ms": self.latency.summary_ms()["p50_ms"],
                "p99_ms": self.latency.summary_ms()["p99_ms"]}

    def _status(self, now: float) -> None:
        if self.on_status is None or now - self._last_status < self.status_every_s:
            return
        self.on_status(self.status())
        c = self.counters
        self._window = [now, c.frames_in, c.frames_out]
        self._last_status = now

    def summary(self) -> dict:
        c = self.all_counters()
        return {"source": getattr(self.source, "kind", "custom"), "family": self.processor.family,
                "selection": self.processor.selection, "seconds": self.clock() - self.started,
                "interrupted": self.interrupted, **c.as_dict(),
                "latency": self.summary_latency()}


def _build(source, config, family, opts, calibration, load, speed, record, publish, overwrite,
           publish_points, max_age_s, on_status, viewer, natnet_kw, flush=(360, 1.0)):
    cfg = resolve_config(source, config)
    check_streamable(cfg)            # before a take is read or a server contacted
    src = open_source(source, cfg, speed=speed, **(natnet_kw or {}))
    try:
        return _assemble_run(src, source, config, cfg, family, opts, calibration, load, speed,
                             record, publish, overwrite, publish_points, max_age_s, on_status,
                             viewer, flush)
    except BaseException:
        with contextlib.suppress(Exception):
            src.close()
        raise


def _assemble_run(src, source, config, cfg, family, opts, calibration, load, speed, record,
                  publish, overwrite, publish_points, max_age_s, on_status, viewer, flush):
    lengths = getattr(src, "lengths", None)
    cfg_path = config if isinstance(config, (str, Path)) else getattr(cfg, "path", None)
    proc = BlockProcessor(cfg, family, opts or CurveOptions(), calibration, lengths, load,
                          cfg_path, name=Path(str(getattr(src, "path", "live"))).stem)
    rec = None
    if record is not None:
        inputs = [p for p in (getattr(src, "path", None), getattr(cfg, "path", None)) if p]
        info = {"source": str(getattr(src, "url", None) or getattr(src, "path", None) or source),
                "family": family,
                "options": {"curve": family, **{k: v for k, v in
                                                vars(opts or CurveOptions()).items()},
                            "speed": speed if not is_natnet(source) else None},
                "config": {"path": str(getattr(cfg, "path", "")), "resolved": config_dict(cfg)},
                "inputs": [{"path": str(p), "sha256": file_sha256(p)} for p in inputs
                           if Path(p).is_file()]}
        rec = Recorder(record, cfg, inputs=inputs, overwrite=overwrite, info=info,
                       flush_frames=flush[0], flush_seconds=flush[1])
    pub = UdpPublisher(publish, publish_points) if publish is not None else None
    return LiveRun(src, proc, rec, pub, viewer, max_age_s, on_status)


def stream(source, config=None, family: str = "quintic-ph", *, opts: CurveOptions | None = None,
           calibration=None, load=None, speed: float | str = 1.0, record=None, publish=None,
           overwrite: bool = False, publish_points: int = 20, max_age_s: float = 0.05,
           flush_frames: int = 360, flush_seconds: float = 1.0,
           **natnet_kw) -> Iterator[LiveShape]:
    """The arm's shape frame by frame from a running capture or a replayed take.

    ``source``: ``"natnet://HOST[:PORT]"`` (OptiTrack Motive), a take path (replayed at
    ``speed`` times its rate; ``0``/``"max"`` as fast as possible) or a source object.
    ``config``: a config path or :class:`~phshape.take.config.Config` (default for a replay:
    the take's config.toml). ``family``, ``opts`` (:class:`~phshape.pipeline.common.CurveOptions`),
    ``calibration`` and ``load`` as in ``phshape reconstruct``. ``record``: a folder
    (``--record``, flushed every ``flush_frames`` frames or ``flush_seconds`` s); ``publish``:
    ``"udp://HOST:PORT"``; other keywords go to the NatNet source
    (:class:`phshape.live.natnet.NatNetSource`: ``ring``, ``silence_s``, ``idle_end_s``...). Yields :class:`LiveShape`; the values
    equal ``phshape reconstruct``'s on the same take. Stop by leaving the loop.
    """
    run = _build(source, config, family, opts, calibration, load, speed, record, publish,
                 overwrite, publish_points, max_age_s, None, None, natnet_kw,
                 (flush_frames, flush_seconds))
    try:
        for bs, lat in run.blocks():
            yield from frames_of(bs, lat)
    finally:
        _close(run)


def _close(run: LiveRun) -> dict:
    with contextlib.suppress(Exception):     # a loop left early: the receiver stops now
        run.source.close()
    summary = run.summary()
    if run.publisher is not None:
        run.publisher.close()
    if run.viewer is not None:
        with contextlib.suppress(Exception):
            run.viewer.close()
    if run.recorder is not None:
        run.recorder.finish(run.all_counters(), run.summary_latency())
    return summary


def run_live(source, config=None, family: str = "quintic-ph", *, opts=None, calibration=None,
             load=None, speed=1.0, record=None, publish=None, overwrite=False,
             publish_points=20, max_age_s=0.05, on_status=None, view=None, duration_s=None,
             max_frames=None, natnet_kw=None, flush_frames=360, flush_seconds=1.0) -> dict:
    """``phshape live``: run until the source ends, ``duration_s``, ``max_frames`` or Ctrl-C /
    SIGTERM (both end the run normally: the recording is finished). ``view``: a port or a
    :class:`~phshape.live.view.LiveView` (closed at the end). Returns the run summary."""
    viewer = view
    if isinstance(view, int):
        from phshape.live.view import LiveView

        viewer = LiveView(port=view)
    try:
        run = _build(source, config, family, opts, calibration, load, speed, record, publish,
                     overwrite, publish_points, max_age_s, on_status, viewer, natnet_kw,
                     (flush_frames, flush_seconds))
    except BaseException:
        if viewer is not None:
            viewer.close()
        raise
    if viewer is not None:
        viewer.scale_mm = float(np.sum(run.processor.cfg.robot.section_lengths_mm))
    t0 = time.monotonic()
    try:
        for _bs, _lat in run.blocks():
            if duration_s is not None and time.monotonic() - t0 >= duration_s:
                break
            if max_frames is not None and run.counters.frames_out >= max_frames:
                break
    except KeyboardInterrupt:
        run.interrupted = True
    summary = _close(run)
    if record is not None:
        summary["record"] = str(record)
    if viewer is not None:
        summary["view"] = viewer.url
    return summary
