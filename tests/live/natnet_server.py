"""A fake Motive NatNet server for the tests: a thread on 127.0.0.1 that speaks NatNet 3.1 or 4.1.

It answers NAT_CONNECT with NAT_SERVERINFO and NAT_REQUEST_MODELDEF with NAT_MODELDEF, and, once
a client connected, sends the frames of a take (rigid bodies and marker sets, metres, float32) to
the client over unicast, to 127.0.0.1 only. The packets are built here from the documented layout
(the NatNet SDK's PacketClient.cpp / NatNetClient.py), independently of phshape's decoder.
Every loop is bounded in count and time; every socket has a timeout.
"""

from __future__ import annotations

import socket
import struct
import threading
import time
from dataclasses import dataclass, field

import numpy as np

LOCALHOST = "127.0.0.1"


def _cstr(s: str) -> bytes:
    return s.encode() + b"\0"


def _pkt(mid: int, payload: bytes) -> bytes:
    return struct.pack("<HH", mid, len(payload)) + payload


@dataclass
class Body:
    id: int
    name: str


@dataclass
class TakeFrames:
    """What the server streams: per frame the rigid bodies and marker sets (metres)."""

    frame: np.ndarray                     # (n,)
    time: np.ndarray                      # (n,) s
    bodies: list                          # Body
    body_pose: dict                       # name -> (n, 7) x y z qx qy qz qw, NaN untracked
    marker_sets: dict                     # set name -> list of marker names
    markers: dict                         # "SET:MARKER" -> (n, 3)


def take_frames(path, cfg) -> TakeFrames:
    """The config's bodies and markers of a take, in metres."""
    from phshape.pipeline.common import read_capture
    from phshape.take.poses import config_entities, prepare_capture

    cap = prepare_capture(read_capture(path, cfg, entities=config_entities(cfg)), cfg)
    mm = cap.mm_per_unit
    bodies, pose, sets, markers = [], {}, {}, {}
    for typ, name in sorted(config_entities(cfg)):
        if typ == "Rigid Body":
            bodies.append(Body(len(bodies) + 1, name))
            pose[name] = np.concatenate([cap.position(typ, name) / 1000.0,
                                         cap.quaternion(typ, name)], axis=1)
        else:
            s, _, m = name.partition(":")
            sets.setdefault(s, []).append(m)
            markers[name] = cap.position(typ, name) / 1000.0
    assert mm > 0
    return TakeFrames(np.asarray(cap.frame), np.asarray(cap.time, float), bodies, pose, sets,
                      markers)


def server_info(version, clock_hz=10_000_000, data_port=1511) -> bytes:
    return (b"Motive".ljust(256, b"\0") + bytes([3, 1, 0, 0]) + bytes(version)
            + struct.pack("<QHB", clock_hz, data_port, 0) + bytes([0, 0, 0, 0]))


def model_def(tf: TakeFrames, version, rename: dict | None = None, extra_types=False) -> bytes:
    v41 = tuple(version[:2]) >= (4, 1)
    v4 = version[0] >= 4
    descs = []
    for s, names in tf.marker_sets.items():
        descs.append((0, _cstr(s) + struct.pack("<i", len(names)) + b"".join(map(_cstr, names))))
    for b in tf.bodies:
        name = (rename or {}).get(b.name, b.name)
        d = _cstr(name) + struct.pack("<ii3f", b.id, -1, 0, 0, 0) + struct.pack("<i", 3)
        d += struct.pack("<9f", *np.zeros(9)) + struct.pack("<3i", 0, 0, 0)
        if v4:
            d += b"".join(_cstr(f"Marker{i + 1}") for i in range(3))
        descs.append((1, d))
    if extra_types and v41:    # a camera description (type 5): skipped by its size
        descs.append((5, _cstr("Cam1") + struct.pack("<7f", 0, 0, 0, 0, 0, 0, 1)))
    out = struct.pack("<i", len(descs))
    for kind, d in descs:
        out += struct.pack("<i", kind) + (struct.pack("<i", len(d)) if v41 else b"") + d
    return out


def _section(count: int, body: bytes, v41: bool) -> bytes:
    return struct.pack("<i", count) + (struct.pack("<i", len(body)) if v41 else b"") + body


def frame_payload(tf: TakeFrames, i: int, version, stamp: int, clock_hz: int,
                  models_changed=False, id_map: dict | None = None, labeled=True,
                  drop_body: str | None = None) -> bytes:
    v41 = tuple(version[:2]) >= (4, 1)
    out = struct.pack("<i", int(tf.frame[i]))
    ms = b""
    for s, names in tf.marker_sets.items():
        pts = np.stack([tf.markers[f"{s}:{m}"][i] for m in names])
        pts = np.where(np.isfinite(pts), pts, 0.0)          # an untracked marker: zeros
        ms += _cstr(s) + struct.pack("<i", len(names)) + pts.astype("<f4").tobytes()
    out += _section(len(tf.marker_sets), ms, v41)
    out += _section(0, b"", v41)                               # legacy other markers
    rb = b""
    nb = 0
    for b in tf.bodies:
        if b.name == drop_body:
            continue
        p = tf.body_pose[b.name][i]
        ok = bool(np.all(np.isfinite(p)))
        p = np.where(np.isfinite(p), p, 0.0)
        rid = (id_map or {}).get(b.id, b.id)
        rb += struct.pack("<i3f4ffh", rid, *p[:3], *p[3:], 0.0002, 1 if ok else 0)
        nb += 1
    out += _section(nb, rb, v41)
    out += _section(0, b"", v41)                               # skeletons
    if v41:
        out += _section(0, b"", True)                          # assets
    lm = b""
    nl = 0
    if labeled:
        for k, (_name, pts) in enumerate(tf.markers.items()):
            p = pts[i]
            occ = not np.all(np.isfinite(p))
            p = np.where(np.isfinite(p), p, 0.0)
            lm += struct.pack("<i3ffhf", (1 << 16) | (k + 1), *p, 0.014, 1 if occ else 0, 0.0001)
            nl += 1
    out += _section(nl, lm, v41)
    out += _section(0, b"", v41)                               # force plates
    out += _section(0, b"", v41)                               # devices
    exposure = stamp
    transmit = stamp + clock_hz * 3 // 1000                     # 3 ms in Motive
    out += struct.pack("<iidQQQ", 0, 0, float(tf.time[i]), exposure, exposure + 1000, transmit)
    if v41:
        out += struct.pack("<II", int(tf.time[i]), 0)
    out += struct.pack("<h", 0x02 if models_changed else 0)
    return out


@dataclass
class FakeNatNet:
    """The server thread. ``send_to``: "command" (frames to the address NAT_CONNECT came from)
    or an int (the client's data port on 127.0.0.1)."""

    tf: TakeFrames
    version: tuple = (4, 1, 0, 0)
    rate_hz: float = 240.0
    send_to: object = "command"
    frames: int | None = None                 # frames to send (default: the take's)
    pause_after: int | None = None            # go silent after this many frames ...
    pause_s: float = 0.0                      # ... for this long (the client reconnects)
    rename_after: int | None = None           # change the model description after this many
    garbage_every: int | None = None          # a malformed packet every N frames
    drop_body_at: tuple = ()                  # frame indices where the Tip is left out
    max_seconds: float = 20.0
    clock_hz: int = 10_000_000
    sent: int = 0
    garbage_sent: int = 0
    connects: int = 0
    modeldef_requests: int = 0
    log: list = field(default_factory=list)

    def __post_init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((LOCALHOST, 0))
        self.sock.settimeout(0.02)
        self.port = self.sock.getsockname()[1]
        self._stop = threading.Event()
        self._client = None
        self._renamed = False
        self.thread = threading.Thread(target=self._run, daemon=True)

    def start(self) -> FakeNatNet:
        self.thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self.thread.join(timeout=3.0)
        self.sock.close()

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()

    def _send(self, data: bytes, addr) -> None:
        assert addr[0] == LOCALHOST, addr          # unicast to this machine only
        self.sock.sendto(data, addr)

    def _model(self) -> bytes:
        rename = {self.tf.bodies[-1].name: "Renamed"} if self._renamed else None
        return model_def(self.tf, self.version, rename, extra_types=True)

    def _handle(self, data: bytes, addr) -> None:
        mid, size = struct.unpack_from("<HH", data)
        if mid == 0:
            self.connects += 1
            self._client = addr
            self._send(_pkt(1, server_info(self.version, self.clock_hz)), addr)
        elif mid == 4:
            self.modeldef_requests += 1
            self._send(_pkt(5, self._model()), addr)

    def _run(self) -> None:
        n = len(self.tf.frame) if self.frames is None else self.frames
        t_end = time.monotonic() + self.max_seconds
        period = 1.0 / self.rate_hz
        next_t = time.monotonic()
        i = 0
        paused_until = 0.0
        while not self._stop.is_set() and time.monotonic() < t_end and i < n:
            wait = next_t - time.monotonic() if self._client is not None else 0.02
            self.sock.settimeout(min(0.02, max(1e-4, wait)))
            try:
                data, addr = self.sock.recvfrom(65536)
                self._handle(data, addr)
            except TimeoutError:
                pass
            except OSError:
                pass
            now = time.monotonic()
            if self._client is None or now < next_t or now < paused_until:
                continue
            dest = self._client if self.send_to == "command" else (LOCALHOST, int(self.send_to))
            k = i % len(self.tf.frame)
            changed = False
            if self.rename_after is not None and i == self.rename_after:
                self._renamed = changed = True
            stamp = int(self.tf.time[k] * self.clock_hz) + 1
            payload = frame_payload(self.tf, k, self.version, stamp, self.clock_hz,
                                    models_changed=changed,
                                    drop_body=self.tf.bodies[-1].name if i in self.drop_body_at
                                    else None)
            self._send(_pkt(7, payload), dest)
            if self.garbage_every and i % self.garbage_every == 0:
                cut = payload[: (i * 7919) % max(len(payload) - 1, 1)]
                self._send(_pkt(7, cut), dest)      # a consistent header, a truncated frame
                self.garbage_sent += 1
            i += 1
            self.sent = i
            next_t = max(next_t + period, now - period)
            if self.pause_after is not None and i == self.pause_after:
                paused_until = now + self.pause_s
                self._client = None       # a restarted server forgets its clients
