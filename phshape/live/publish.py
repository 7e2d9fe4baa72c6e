"""``--publish udp://HOST:PORT``: one JSON datagram per frame (schema ``phshape.live`` 1).

The schema (docs/live.md has the full table)::

    {"schema": "phshape.live", "version": 1, "frame": 1234, "time": 10.28,
     "status": "ok", "reason": "", "family": "quintic-ph",
     "tip": {"position_mm": [x, y, z], "tangent": [x, y, z]},
     "backbone_mm": [[x, y, z], ...],        # N points, h = 0 .. 1 evenly, base frame
     "curve": {"control_points_mm": [[x, y, z], ...], "length_mm": L, "phi0": a, "phi2": b},
     "levels": {"mid1": {"point_mm": [x, y, z], "error_mm": d}, ...},
     "latency_ms": 0.41, "system_latency_ms": 3.1}

Numbers that do not exist (no pose, an untracked level) are ``null``; numbers are rounded to
:data:`DECIMALS` decimals (1e-6 mm). A datagram is at most
:data:`MAX_DATAGRAM` bytes: ``--publish-points`` (default 20) keeps it well under a
1500-byte Ethernet frame for the CBHA's 3 levels and a quintic.
"""

from __future__ import annotations

import json
import math
import socket
from urllib.parse import urlsplit

import numpy as np

from phshape.errors import InputError

SCHEMA = "phshape.live"
SCHEMA_VERSION = 1
MAX_DATAGRAM = 65000


def parse_udp(url: str) -> tuple[str, int]:
    """``udp://HOST:PORT`` -> (host, port); an InputError otherwise."""
    u = urlsplit(str(url))
    if u.scheme != "udp" or not u.hostname or u.port is None:
        raise InputError(f"--publish {url}: expected udp://HOST:PORT (e.g. udp://127.0.0.1:9870).")
    return u.hostname, int(u.port)


#: Decimals of the numbers in a datagram (mm, rad, s): 1e-6 mm keeps a datagram small.
DECIMALS = 6


def _num(x) -> float | None:
    x = float(x)
    return round(x, DECIMALS) if math.isfinite(x) else None


def _vec(v) -> list | None:
    v = np.asarray(v, float)
    if not np.all(np.isfinite(v)):
        return None
    return [round(float(a), DECIMALS) for a in v.ravel()]


def frame_message(shapes, i: int, family: str, points: int, latency_s: float) -> dict:
    """The schema's dict of frame ``i`` of a :class:`~phshape.live.blocks.BlockShapes`."""
    cols = shapes.shapes
    bb = shapes.backbone[i]
    if points and bb.shape[0] > points:
        pick = np.round(np.linspace(0, bb.shape[0] - 1, points)).astype(int)
        bb = bb[pick]
    ok = bool(np.all(np.isfinite(bb)))
    cps = sorted({int(k[1:].split("_")[0]) for k in cols if k[:1] == "p" and k[1:2].isdigit()})
    control = [[_num(cols[f"p{j}_{a}"][i]) for a in "xyz"] for j in cps]
    curve = {"control_points_mm": control if ok else None,
             "length_mm": _num(cols["length_mm"][i]),
             "bending_energy": _num(cols["bending_energy"][i])}
    for extra in ("phi0", "phi2"):
        if extra in cols:
            curve[extra] = _num(cols[extra][i])
    levels = {}
    for j, name in enumerate(shapes.level_names):
        levels[name] = {"point_mm": _vec(shapes.level_points[i, j]),
                        "error_mm": _num(shapes.level_errors[i, j])}
    sl = shapes.system_latency[i]
    return {"schema": SCHEMA, "version": SCHEMA_VERSION, "frame": int(shapes.frame[i]),
            "time": _num(shapes.time[i]), "status": str(shapes.status[i]),
            "reason": str(shapes.reason[i]), "family": family,
            "tip": {"position_mm": _vec(shapes.tip[i]), "tangent": _vec(shapes.tip_tangent[i])},
            "backbone_mm": [_vec(p) for p in bb] if ok else None,
            "curve": curve, "levels": levels, "latency_ms": _num(1e3 * latency_s),
            "system_latency_ms": _num(1e3 * sl)}


def encode(msg: dict) -> bytes:
    return json.dumps(msg, separators=(",", ":"), allow_nan=False).encode("utf-8")


class UdpPublisher:
    """Sends each frame's message to ``udp://HOST:PORT`` (never blocks: a full socket buffer
    drops the datagram and counts it)."""

    def __init__(self, url: str, points: int = 20) -> None:
        self.host, self.port = parse_udp(url)
        self.points = int(points)
        try:
            info = socket.getaddrinfo(self.host, self.port, socket.AF_INET, socket.SOCK_DGRAM)
        except OSError as exc:
            raise InputError(f"--publish {url}: {exc}") from None
        self.addr = info[0][4]
        if info[0][4][0].split(".")[0].isdigit() and 224 <= int(info[0][4][0].split(".")[0]) <= 239:
            raise InputError(f"--publish {url}: a multicast address; phshape publishes to one "
                             "unicast address.")
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setblocking(False)
        self.sent = 0
        self.failed = 0

    def send(self, payload: bytes) -> None:
        try:
            self.sock.sendto(payload, self.addr)
            self.sent += 1
        except OSError:      # buffer full, no route, a port without listener (ICMP)
            self.failed += 1

    def close(self) -> None:
        self.sock.close()
