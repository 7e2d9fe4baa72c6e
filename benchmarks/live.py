"""Latency of ``phshape live`` per frame, by replay rate (issue 24), and memory over a long run.

Run: ``OPENBLAS_NUM_THREADS=1 python benchmarks/live.py [--rates 120,360,720] [--seconds 10]
[--family quintic-ph] [--long 0]``.

The bundled ``data/cbha_trajectory`` (300 frames) is tiled to ``rate * seconds`` frames with
time ``frame / rate`` and replayed at that rate (speed 1) through the whole per-frame pipeline of
``phshape live``: poses, the curve (``quintic-ph``: min-energy), backbone samples, level errors,
the shape row and one JSON datagram per frame sent to a UDP receiver on 127.0.0.1 (a thread that
drains it). A replay never drops a frame (a late consumer makes the next block longer);
``late`` counts the frames whose latency exceeded ``--max-age-ms`` (50 ms), the ones a NatNet
source would have dropped as stale. Latency is receipt (the moment a frame fell due) to its
datagram's send. ``--long S`` adds one run of S seconds at the first rate and prints the
resident memory every tenth of it (flat is the goal). Prints markdown tables, with the load
average: the machine may be shared, and the CPU time per frame (``time.process_time``) is the
number that does not depend on what else runs.
"""

from __future__ import annotations

import argparse
import os
import resource
import socket
import threading
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from phshape.live.blocks import BlockProcessor, quiet_pose_log
from phshape.live.publish import UdpPublisher
from phshape.live.replay import ReplaySource
from phshape.live.session import LiveRun
from phshape.pipeline.common import CurveOptions, load_config_for

ROOT = Path(__file__).resolve().parents[1]
TAKE = ROOT / "data" / "cbha_trajectory" / "take.csv"


def rss_mb() -> float:
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


class Drain(threading.Thread):
    """A UDP receiver on 127.0.0.1 that reads and counts datagrams until stopped."""

    def __init__(self) -> None:
        super().__init__(daemon=True)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.1)
        self.port = self.sock.getsockname()[1]
        self.n = 0
        self.stop = threading.Event()

    def run(self) -> None:
        while not self.stop.is_set():
            try:
                self.sock.recv(65536)
                self.n += 1
            except OSError:
                pass


def tiled_source(cfg, rate: float, seconds: float) -> ReplaySource:
    src = ReplaySource(TAKE, cfg, 1.0)
    cap = src.capture
    n = int(round(rate * seconds))
    rows = np.arange(n) % cap.n_frames
    frame = np.arange(n, dtype=np.int64)
    t = frame / rate
    src.capture = replace(cap, frame=frame, time=t, data=cap.data[rows])
    src.time = t
    src.due = t.copy()
    src.lengths = None
    return src


def run(cfg, family: str, rate: float, seconds: float, max_age_s: float, rss_every: float = 0):
    src = tiled_source(cfg, rate, seconds)
    drain = Drain()
    drain.start()
    pub = UdpPublisher(f"udp://127.0.0.1:{drain.port}")
    proc = BlockProcessor(replace(cfg, lengths=None), family, CurveOptions())
    warm = ReplaySource(TAKE, cfg, 0.0, max_block=1).blocks()
    with quiet_pose_log():
        for _ in range(5):                  # first calls (lazy imports, caches) not timed
            proc.process(next(warm))
    lr = LiveRun(src, proc, publisher=pub)
    late = 0
    rss = [rss_mb()]
    next_rss = time.monotonic() + rss_every if rss_every else None
    cpu0, t0 = time.process_time(), time.perf_counter()
    for _bs, lat in lr.blocks():
        late += int(np.sum(lat > max_age_s))
        if next_rss is not None and time.monotonic() >= next_rss:
            rss.append(rss_mb())
            next_rss += rss_every
    wall, cpu = time.perf_counter() - t0, time.process_time() - cpu0
    rss.append(rss_mb())
    pub.close()
    drain.stop.set()
    drain.join(2)
    s = lr.summary()
    lat = s["latency"]["receipt_to_publish"]
    return {"rate": rate, "frames": s["frames_out"], "received": drain.n, "late": late,
            "p50": lat["p50_ms"], "p99": lat["p99_ms"], "max": lat["max_ms"],
            "cpu_pct": 100 * cpu / wall, "cpu_ms": 1e3 * cpu / max(s["frames_out"], 1),
            "rss": rss}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rates", default="120,360,720")
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--family", default="quintic-ph")
    ap.add_argument("--max-age-ms", type=float, default=50.0)
    ap.add_argument("--long", type=float, default=0.0, help="seconds of a memory run (0: none)")
    a = ap.parse_args()
    cfg = load_config_for(None, TAKE)
    rates = [float(r) for r in a.rates.split(",")]
    print(f"load average before: {' '.join(f'{x:.2f}' for x in os.getloadavg())} "
          f"({os.cpu_count()} cores); family {a.family}; {a.seconds:g} s per rate\n")
    print(f"| rate (Hz) | frames | datagrams received | late (> {a.max_age_ms:g} ms) | p50 (ms) | p99 (ms) | "
          "max (ms) | CPU (% of one core) | CPU per frame (ms) |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rates:
        x = run(cfg, a.family, r, a.seconds, a.max_age_ms / 1e3)
        print(f"| {r:g} | {x['frames']} | {x['received']} | {x['late']} | {x['p50']} | "
              f"{x['p99']} | {x['max']} | {x['cpu_pct']:.0f} | {x['cpu_ms']:.3f} |", flush=True)
    print(f"\nload average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    if a.long > 0:
        x = run(cfg, a.family, rates[0], a.long, a.max_age_ms / 1e3, rss_every=a.long / 10)
        print(f"\nmemory over {a.long:g} s at {rates[0]:g} Hz ({x['frames']} frames, p99 "
              f"{x['p99']} ms): resident MB " + ", ".join(f"{v:.1f}" for v in x["rss"])
              + f"; peak {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.1f} MB")


if __name__ == "__main__":
    main()
