"""``--replay TAKE``: a take phshape reads (Motive CSV, C3D, Parquet) streamed at its own rate.

The take is read once (only the columns the config uses); its frames then fall due at
``(time - first time) / speed`` seconds after the start. Each block is every frame already due
(at most :data:`MAX_BLOCK`): a replay never drops a frame, a slow consumer makes the next block
longer and the frames' latency (from the moment each fell due) shows it. ``speed=0`` replays
as fast as the consumer goes, in blocks of :data:`MAX_BLOCK` frames.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from phshape.errors import InputError
from phshape.live.blocks import Block, rows_of
from phshape.live.stats import Counters
from phshape.pipeline.common import read_capture, read_lengths
from phshape.take.poses import config_entities, frame_time

#: Frames per block at most (and per block with ``speed=0``).
MAX_BLOCK = 64

#: The longest single sleep while waiting for the next frame (s): a stop request is seen soon.
MAX_SLEEP_S = 0.05


def parse_speed(text) -> float:
    """``--speed``: a factor > 0, or ``0``/``max`` for as fast as possible."""
    s = str(text).strip().lower()
    if s in ("max", "0", "0.0"):
        return 0.0
    try:
        v = float(s)
    except ValueError:
        raise InputError(f"--speed {text}: expected a number > 0, 0 or max.") from None
    if not np.isfinite(v) or v < 0:
        raise InputError(f"--speed {text}: expected a number > 0, 0 or max.")
    return v


class ReplaySource:
    """The frames of a take as blocks, at ``speed`` times its own rate (0: as fast as possible)."""

    kind = "replay"

    def __init__(self, path, cfg, speed: float = 1.0, *, max_block: int = MAX_BLOCK,
                 clock=time.perf_counter, sleep=time.sleep) -> None:
        self.path = Path(path)
        self.cfg = cfg
        self.speed = float(speed)
        self.max_block = max(int(max_block), 1)
        self.clock, self.sleep = clock, sleep
        self.capture = read_capture(self.path, cfg, entities=config_entities(cfg))
        self.lengths = read_lengths(cfg)
        self.time, _ = frame_time(self.capture)
        t = np.asarray(self.capture.time, float)
        rel = t - (t[0] if t.size else 0.0)
        rel = np.where(np.isfinite(rel), rel, 0.0)
        self.due = np.maximum.accumulate(np.maximum(rel, 0.0)) if rel.size else rel
        self.counters = Counters()
        self.stopped = False
        self.header = rows_of(self.capture, 0, 0)
        self.system_latency_known = False

    def stop(self) -> None:
        self.stopped = True

    def blocks(self) -> Iterator[Block]:
        cap, n = self.capture, self.capture.n_frames
        t0 = self.clock()
        i = 0
        while i < n and not self.stopped:
            if self.speed == 0:
                j = min(i + self.max_block, n)
                rec = np.full(j - i, self.clock())
            else:
                now = (self.clock() - t0) * self.speed
                if self.due[i] > now:
                    self.sleep(min((self.due[i] - now) / self.speed, MAX_SLEEP_S))
                    continue
                j = min(int(np.searchsorted(self.due, now, side="right")), i + self.max_block)
                j = max(j, i + 1)
                rec = t0 + self.due[i:j] / self.speed
            self.counters.frames_in += j - i
            yield Block(rows_of(cap, i, j), self.time[i:j], rec)
            i = j

    def close(self) -> None:
        return None
