"""OptiTrack NatNet 3.x / 4.x over unicast UDP: the packets, decoded with ``struct``, and a source.

Why not a client from the package index: the ones there (``natnet``, ``new-natnet-client``,
``motioncapture``) either crash on packets of newer servers (Motive 3.3 / NatNet 4.2) or hand
frames over through a blocking queue that adds hundreds of milliseconds when the consumer lags.
The layout is small and documented in the NatNet SDK (PacketClient.cpp, NatNetClient.py); this
module decodes what ``phshape live`` needs, version by version, and skips the rest by its size
where the protocol gives one (4.1 and later).

Packets (little-endian): ``uint16 message id, uint16 payload bytes, payload``.

- NAT_CONNECT (0, client -> command port 1510): ``char name[256], uint8 app version[4],
  uint8 NatNet version[4]`` (the version the client asks for).
- NAT_SERVERINFO (1): ``char name[256], uint8 app version[4], uint8 NatNet version[4],
  uint64 high-resolution clock frequency, uint16 data port, uint8 is multicast,
  uint8 multicast group[4]``: the NatNet version sets the layout of everything else.
- NAT_REQUEST_MODELDEF (4) -> NAT_MODELDEF (5): ``int32 count``, then per description ``int32
  type`` (0 marker set, 1 rigid body, 2 skeleton, 3 force plate, 4 device, 5 camera, 6 asset),
  with 4.1+ an ``int32 size in bytes``, then the description. Marker set: ``name\\0, int32 n,
  n names\\0``. Rigid body: ``name\\0, int32 id, int32 parent id, float32 offset[3], int32 n,
  float32 marker positions[n][3], int32 marker required labels[n]``, with 4.0+ ``n names\\0``.
  Skeleton: ``name\\0, int32 id, int32 n``, n rigid-body descriptions.
- NAT_FRAMEOFDATA (7): ``int32 frame number``; marker sets ``int32 count`` (4.1+: ``int32
  bytes``), per set ``name\\0, int32 n, float32 xyz[n]``; legacy other markers ``int32 n``
  (4.1+ bytes), ``float32 xyz[n]``; rigid bodies ``int32 n`` (4.1+ bytes), per body ``int32 id,
  float32 x, y, z, float32 qx, qy, qz, qw, float32 mean marker error, int16 params`` (bit 0:
  tracking valid); skeletons ``int32 n`` (4.1+ bytes), per skeleton ``int32 id, int32 n``, n
  rigid bodies; 4.1+ assets ``int32 n, int32 bytes``, per asset ``int32 id, int32 n`` rigid
  bodies (as above), ``int32 m`` markers of 26 bytes; labelled markers ``int32 n`` (4.1+ bytes),
  per marker ``int32 id (model id << 16 | marker id), float32 x, y, z, float32 size, int16
  params (bit 0: occluded), float32 residual``; force plates and devices ``int32 n`` (4.1+
  bytes), per item ``int32 id, int32 channels``, per channel ``int32 k, float32 values[k]``;
  suffix ``int32 timecode, int32 timecode sub, float64 timestamp (s), uint64 mid-exposure,
  uint64 data received, uint64 transmit (high-resolution clock ticks)``, 4.1+ ``uint32
  precision seconds, uint32 precision fraction``, then ``int16 params`` (bit 0 recording, bit
  1 tracked models changed).

Positions are metres (Motive's streaming unit), quaternions ``(x, y, z, w)``.
"""

from __future__ import annotations

import contextlib
import ipaddress
import logging
import select
import socket
import struct
import threading
import time
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass, field
from urllib.parse import parse_qs, urlsplit

import numpy as np

from phshape.errors import InputError
from phshape.live.blocks import Block
from phshape.live.stats import Counters
from phshape.take.capture import MM_PER_UNIT, Capture, ColumnKey
from phshape.take.poses import config_entities

log = logging.getLogger(__name__)

NAT_CONNECT = 0
NAT_SERVERINFO = 1
NAT_REQUEST = 2
NAT_RESPONSE = 3
NAT_REQUEST_MODELDEF = 4
NAT_MODELDEF = 5
NAT_REQUEST_FRAMEOFDATA = 6
NAT_FRAMEOFDATA = 7
NAT_MESSAGESTRING = 8
NAT_DISCONNECT = 9
NAT_KEEPALIVE = 10
NAT_UNRECOGNIZED_REQUEST = 100

DEFAULT_COMMAND_PORT = 1510
DEFAULT_DATA_PORT = 1511
#: The NatNet version phshape asks for in NAT_CONNECT.
CLIENT_VERSION = (4, 1, 0, 0)

_H = struct.Struct("<HH")
_I = struct.Struct("<i")
_RB = struct.Struct("<i3f4ffh")          # 38 bytes
_LM = struct.Struct("<i3ffhf")           # 26 bytes
_SUFFIX3 = struct.Struct("<iidQQQ")      # then int16 params
_SUFFIX41 = struct.Struct("<iidQQQII")


class Malformed(Exception):
    """A packet that does not follow the layout (counted and skipped, never raised to users)."""


@dataclass(frozen=True)
class ServerInfo:
    name: str
    app_version: tuple
    natnet_version: tuple
    clock_hz: int
    data_port: int
    multicast: bool


@dataclass
class ModelDef:
    """IDs to names: rigid bodies (id -> name) and marker sets (name -> marker names)."""

    rigid_bodies: dict = field(default_factory=dict)
    marker_sets: dict = field(default_factory=dict)

    def key(self) -> tuple:
        return (tuple(sorted(self.rigid_bodies.items())),
                tuple(sorted((k, tuple(v)) for k, v in self.marker_sets.items())))


@dataclass
class FrameData:
    frame: int
    marker_sets: dict                  # name -> (n, 3) float64 m
    rigid_bodies: list                 # (id, (3,) pos m, (4,) quat xyzw, error, valid)
    labeled_markers: list              # (model id, marker id, (3,) pos, size, occluded, residual)
    timestamp: float
    mid_exposure: int
    received: int
    transmit: int
    models_changed: bool
    recording: bool


class _Reader:
    __slots__ = ("buf", "pos", "end")

    def __init__(self, buf: bytes, pos: int = 0, end: int | None = None) -> None:
        self.buf, self.pos = buf, pos
        self.end = len(buf) if end is None else end

    def take(self, n: int) -> int:
        p = self.pos
        if n < 0 or p + n > self.end:
            raise Malformed(f"truncated at byte {p} (needs {n} more, has {self.end - p})")
        self.pos = p + n
        return p

    def unpack(self, st: struct.Struct):
        return st.unpack_from(self.buf, self.take(st.size))

    def i32(self) -> int:
        return _I.unpack_from(self.buf, self.take(4))[0]

    def count(self, item_bytes: int = 1) -> int:
        n = self.i32()
        if n < 0 or n * max(item_bytes, 1) > self.end - self.pos:
            raise Malformed(f"count {n} at byte {self.pos - 4} exceeds the packet")
        return n

    def cstr(self) -> str:
        z = self.buf.find(b"\0", self.pos, self.end)
        if z < 0:
            raise Malformed(f"unterminated string at byte {self.pos}")
        s = self.buf[self.pos:z].decode("utf-8", "replace")
        self.pos = z + 1
        return s

    def floats(self, n: int) -> np.ndarray:
        p = self.take(4 * n)
        with np.errstate(invalid="ignore"):     # a signalling NaN on the wire stays a NaN
            return np.frombuffer(self.buf, "<f4", n, p).astype(float)


def _v41(version) -> bool:
    return tuple(version[:2]) >= (4, 1)


def check_version(version) -> None:
    if tuple(version[:1]) < (3,):
        raise InputError(f"NatNet {'.'.join(map(str, version))}: phshape decodes NatNet 3.0 and "
                         "later (Motive 2.x and 3.x); update Motive.")


def split_packet(data: bytes) -> tuple[int, bytes]:
    """``(message id, payload)``; Malformed when the header's size disagrees with the packet."""
    if len(data) < 4:
        raise Malformed(f"{len(data)} bytes: shorter than the 4-byte header")
    mid, size = _H.unpack_from(data, 0)
    if size > len(data) - 4:
        raise Malformed(f"header says {size} payload bytes, the packet has {len(data) - 4}")
    return mid, data[4:4 + size]


def decode_server_info(payload: bytes) -> ServerInfo:
    r = _Reader(payload)
    name = payload[r.take(256):256].split(b"\0", 1)[0].decode("utf-8", "replace")
    app = tuple(payload[r.take(4):r.pos])
    nat = tuple(payload[r.take(4):r.pos])
    clock_hz, port, mc = 0, DEFAULT_DATA_PORT, False
    if r.end - r.pos >= 11:
        clock_hz, port, mc = struct.unpack_from("<QHB", payload, r.take(11))
    return ServerInfo(name, app, nat, int(clock_hz), int(port), bool(mc))


def _rigid_body_desc(r: _Reader, version, out: ModelDef | None) -> None:
    name = r.cstr()
    rid = r.i32()
    r.i32()                                     # parent id
    r.take(12)                                  # offset
    n = r.count(16)
    r.take(12 * n)
    r.take(4 * n)
    if tuple(version[:1]) >= (4,):
        for _ in range(n):
            r.cstr()
    if out is not None:
        out.rigid_bodies[rid] = name


def decode_modeldef(payload: bytes, version) -> ModelDef:
    r = _Reader(payload)
    md = ModelDef()
    n = r.count(4)
    sized = _v41(version)
    for _ in range(n):
        kind = r.i32()
        end = None
        if sized:
            size = r.count(1)
            end = r.pos + size
        if kind == 0:
            name = r.cstr()
            k = r.count(1)
            md.marker_sets[name] = [r.cstr() for _ in range(k)]
        elif kind == 1:
            _rigid_body_desc(r, version, md)
        elif kind == 2:
            r.cstr()
            r.i32()
            for _ in range(r.count(16)):
                _rigid_body_desc(r, version, None)
        elif end is None:
            # 3.x/4.0 give no size: a description phshape does not read ends the list (what
            # precedes it, marker sets and rigid bodies first in Motive's order, is kept)
            break
        if end is not None:
            if r.pos > end:
                raise Malformed(f"description of type {kind} overruns its size")
            r.pos = end
    return md


def _section(r: _Reader, sized: bool, item_bytes: int = 1) -> int:
    n = r.count(item_bytes)
    if sized:
        r.count(1)                              # bytes of the section (checked against the packet)
    return n


def _rigid_bodies(r: _Reader, n: int) -> list:
    out = []
    for _ in range(n):
        rid, x, y, z, qx, qy, qz, qw, err, params = r.unpack(_RB)
        out.append((rid, np.array([x, y, z]), np.array([qx, qy, qz, qw]), err,
                    bool(params & 0x01)))
    return out


def _channels(r: _Reader, sized: bool) -> None:
    for _ in range(_section(r, sized, 8)):
        r.i32()
        for _ in range(r.count(4)):
            r.take(4 * r.count(4))


def decode_frame(payload: bytes, version) -> FrameData:
    """A NAT_FRAMEOFDATA payload of NatNet ``version`` (3.0 .. 4.x)."""
    r = _Reader(payload)
    sized = _v41(version)
    frame = r.i32()
    sets = {}
    for _ in range(_section(r, sized, 5)):
        name = r.cstr()
        k = r.count(12)
        sets[name] = r.floats(3 * k).reshape(k, 3)
    r.take(12 * _section(r, sized, 12))          # legacy other markers
    bodies = _rigid_bodies(r, _section(r, sized, _RB.size))
    for _ in range(_section(r, sized, 8)):       # skeletons
        r.i32()
        _rigid_bodies(r, r.count(_RB.size))
    if sized:                                    # assets
        for _ in range(_section(r, True, 12)):
            r.i32()
            _rigid_bodies(r, r.count(_RB.size))
            r.take(26 * r.count(26))
    labeled = []
    for _ in range(_section(r, sized, _LM.size)):
        mid, x, y, z, size, params, resid = r.unpack(_LM)
        labeled.append((mid >> 16, mid & 0xFFFF, np.array([x, y, z]), size,
                        bool(params & 0x01), resid))
    _channels(r, sized)                          # force plates
    _channels(r, sized)                          # devices
    if sized:
        tc, tcs, ts, mid_e, rec, tx, _ps, _pf = r.unpack(_SUFFIX41)
    else:
        tc, tcs, ts, mid_e, rec, tx = r.unpack(_SUFFIX3)
    params = struct.unpack_from("<h", payload, r.take(2))[0]
    return FrameData(int(frame), sets, bodies, labeled, float(ts), int(mid_e), int(rec), int(tx),
                     bool(params & 0x02), bool(params & 0x01))


def connect_payload(version=CLIENT_VERSION) -> bytes:
    return b"phshape".ljust(256, b"\0") + bytes([0, 0, 0, 0]) + bytes(version)


def packet(mid: int, payload: bytes = b"") -> bytes:
    return _H.pack(mid, len(payload)) + payload


# ---------------------------------------------------------------------------------------------
# The source
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class NatNetAddress:
    host: str
    command_port: int = DEFAULT_COMMAND_PORT
    data_port: int = DEFAULT_DATA_PORT
    local: str = ""


def parse_natnet(url: str) -> NatNetAddress:
    """``natnet://HOST[:PORT][?data=PORT&local=IP]``; a multicast HOST is refused."""
    u = urlsplit(str(url))
    if u.scheme.lower() != "natnet" or not u.hostname:
        raise InputError(f"--source {url}: expected natnet://HOST[:PORT].")
    try:
        port = u.port or DEFAULT_COMMAND_PORT
        q = parse_qs(u.query)
        data = int(q.get("data", [DEFAULT_DATA_PORT])[0])
    except ValueError:
        raise InputError(f"--source {url}: a port is not a number.") from None
    local = q.get("local", [""])[0]
    try:
        if ipaddress.ip_address(socket.gethostbyname(u.hostname)).is_multicast:
            raise InputError(f"--source {url}: a multicast group; phshape connects to Motive "
                             "over unicast (Motive: Streaming > Transmission Type Unicast).")
    except OSError as exc:
        raise InputError(f"--source {url}: {exc}") from None
    return NatNetAddress(u.hostname, port, data, local)


_UNIT_NAMES = {"m": "Meters", "cm": "Centimeters", "mm": "Millimeters"}

_RB_COLS = (("Rotation", "X"), ("Rotation", "Y"), ("Rotation", "Z"), ("Rotation", "W"),
            ("Position", "X"), ("Position", "Y"), ("Position", "Z"), ("Mean Marker Error", ""))


class NatNetSource:
    """Frames from Motive: a receiver thread decodes into a small ring; :meth:`blocks` yields the
    oldest waiting frame as a one-frame block.

    The receiver never waits on the consumer: a full ring drops its oldest frame (counted).
    A server silent for ``silence_s`` is reconnected with exponential backoff (``backoff_s`` up
    to ``max_backoff_s``); a frame that says the models changed, or names a rigid body the
    model description does not have, makes the description be requested again.
    """

    kind = "natnet"
    drops = True

    def __init__(self, url: str, cfg, *, ring: int = 4, silence_s: float = 2.0,
                 backoff_s: float = 0.1, max_backoff_s: float = 2.0, reply_timeout_s: float = 0.5,
                 keepalive_s: float = 1.0, idle_end_s: float | None = None) -> None:
        self.addr = parse_natnet(url)
        self.url = url
        self.cfg = cfg
        self.lengths = None
        self.counters = Counters()
        self.silence_s, self.backoff_s, self.max_backoff_s = silence_s, backoff_s, max_backoff_s
        self.reply_timeout_s, self.keepalive_s = reply_timeout_s, keepalive_s
        self.idle_end_s = idle_end_s
        self.server: ServerInfo | None = None
        self.model = ModelDef()
        self._ring: deque = deque()
        self._ring_max = max(int(ring), 1)
        self._cv = threading.Condition()
        self._stop = threading.Event()
        self._error: BaseException | None = None
        self._columns, self._slots, self._missing_names = self._layout(cfg)
        # NatNet streams metres; the rows are in the config's unit when it names one (so a
        # recording reads back with the same config), else in metres
        units = cfg.capture.length_units
        self.units = units if units in MM_PER_UNIT else "m"
        self._scale = 1000.0 / MM_PER_UNIT[self.units]
        self._meta = {"Format Version": "1.23", "Take Name": "phshape live",
                      "Capture Frame Rate": "", "Export Frame Rate": "",
                      "Rotation Type": "Quaternion", "Length Units": _UNIT_NAMES[self.units],
                      "Coordinate Space": "Global"}
        self.path = None
        self._thread = threading.Thread(target=self._run, name="phshape-natnet", daemon=True)
        self._thread.start()

    # ---- layout of the rows handed to the poses -------------------------------------------
    @staticmethod
    def _layout(cfg):
        cols, slots, names = [], [], []
        for typ, name in sorted(config_entities(cfg)):
            if typ == "Rigid Body":
                start = len(cols)
                cols += [ColumnKey("Rigid Body", name, p, a) for p, a in _RB_COLS]
                slots.append(("rb", name, start))
            elif typ == "Marker":
                start = len(cols)
                cols += [ColumnKey("Marker", name, "Position", a) for a in "XYZ"]
                slots.append(("mk", name, start))
            else:
                raise InputError(f"{getattr(cfg, 'path', 'config')}: {typ} {name!r}: a NatNet "
                                 "source gives rigid bodies and marker-set markers; use a rigid "
                                 "body or the markers' names (SET:MARKER) in the config.")
            names.append(name)
        return tuple(cols), slots, names

    def _row(self, fd: FrameData) -> tuple[np.ndarray, str]:
        row = np.full(len(self._columns), np.nan)
        by_id = {b[0]: b for b in fd.rigid_bodies}
        missing = []
        names = self.model.rigid_bodies
        rb_by_name = {names[i]: b for i, b in by_id.items() if i in names}
        for kind, name, start in self._slots:
            if kind == "rb":
                b = rb_by_name.get(name)
                if b is None:      # (untracked: the poses' reason says "... not tracked")
                    missing.append(f"rigid body {name!r} not in the frame")
                elif b[4]:
                    row[start:start + 4] = b[2]
                    row[start + 4:start + 7] = b[1] * self._scale
                    row[start + 7] = b[3] * self._scale
            else:
                ms, _, mk = name.partition(":")
                pos = None
                if ms in fd.marker_sets and ms in self.model.marker_sets:
                    try:
                        j = self.model.marker_sets[ms].index(mk)
                    except ValueError:
                        j = -1
                    if 0 <= j < len(fd.marker_sets[ms]):
                        pos = fd.marker_sets[ms][j]
                if pos is not None and np.all(np.isfinite(pos)) and np.any(pos):
                    row[start:start + 3] = pos * self._scale     # (0, 0, 0): an untracked marker-set marker
        return row, "; ".join(missing)

    # ---- receiver thread ---------------------------------------------------------------------
    def _sockets(self):
        local = self.addr.local or ("127.0.0.1" if self.addr.host in ("127.0.0.1", "localhost")
                                    else "")
        cmd = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        cmd.bind((local, 0))
        data = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        data.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            data.bind((local, self.addr.data_port))
        except OSError as exc:
            cmd.close()
            data.close()
            raise InputError(f"{self.url}: cannot listen on data port {self.addr.data_port} "
                             f"({exc.strerror}); set ?data=PORT to Motive's data port.") from None
        for s in (cmd, data):
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
            s.settimeout(self.reply_timeout_s)
        return cmd, data

    def _request(self, cmd, mid: int, want: int, payload: bytes = b"") -> bytes | None:
        """Send a request on the command socket; the reply's payload, or None on timeout.
        Frames arriving meanwhile (on the command socket) are handled."""
        server = (self.addr.host, self.addr.command_port)
        cmd.sendto(packet(mid, payload), server)
        deadline = time.monotonic() + self.reply_timeout_s
        while not self._stop.is_set():
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            cmd.settimeout(left)
            try:
                data, _ = cmd.recvfrom(65536)
            except TimeoutError:
                return None
            except OSError:          # ICMP port unreachable: the server is not there (yet)
                time.sleep(min(left, 0.05))
                continue
            try:
                got, body = split_packet(data)
            except Malformed:
                self.counters.malformed += 1
                continue
            if got == want:
                return body
            if got == NAT_FRAMEOFDATA and self.server is not None:
                self._frame(body)
        return None

    def _handshake(self, cmd) -> bool:
        body = self._request(cmd, NAT_CONNECT, NAT_SERVERINFO, connect_payload())
        if body is None:
            return False
        try:
            info = decode_server_info(body)
        except Malformed:
            self.counters.malformed += 1
            return False
        check_version(info.natnet_version)
        self.server = info
        return self._read_model(cmd)

    def _read_model(self, cmd) -> bool:
        body = self._request(cmd, NAT_REQUEST_MODELDEF, NAT_MODELDEF)
        if body is None:
            return False
        try:
            md = decode_modeldef(body, self.server.natnet_version)
        except Malformed:
            self.counters.malformed += 1
            return False
        if (self.model.rigid_bodies or self.model.marker_sets) and md.key() != self.model.key():
            self.counters.model_changes += 1
        self.model = md
        self._want_model = False
        return True

    def _frame(self, payload: bytes) -> None:
        now = time.perf_counter()
        try:
            fd = decode_frame(payload, self.server.natnet_version)
        except Malformed:
            self.counters.malformed += 1
            return
        self._last_frame = time.monotonic()
        if fd.models_changed or any(b[0] not in self.model.rigid_bodies for b in fd.rigid_bodies):
            self._want_model = True
        row, missing = self._row(fd)
        hz = self.server.clock_hz
        sl = ((fd.transmit - fd.mid_exposure) / hz if hz > 0 and fd.mid_exposure > 0
              and fd.transmit >= fd.mid_exposure else np.nan)
        self.counters.frames_in += 1
        with self._cv:
            if len(self._ring) >= self._ring_max:
                self._ring.popleft()
                self.counters.dropped_overflow += 1
            self._ring.append((fd.frame, fd.timestamp, now, sl, row, missing))
            self._cv.notify()

    def _run(self) -> None:
        try:
            self._serve()
        except BaseException as exc:   # noqa: BLE001 - handed to the consumer's thread
            self._error = exc
        finally:
            with self._cv:
                self._cv.notify_all()

    def _serve(self) -> None:
        cmd, data = self._sockets()
        try:
            backoff = self.backoff_s
            first, warned = True, False
            while not self._stop.is_set():
                if not self._handshake(cmd):
                    if not warned:
                        warned = True
                        log.warning("%s: no reply from the NatNet server (is Motive streaming, "
                                    "unicast, to this computer?); retrying", self.url)
                    self._stop.wait(backoff)
                    backoff = min(2 * backoff, self.max_backoff_s)
                    continue
                if not first:
                    self.counters.reconnects += 1
                first = False
                backoff = self.backoff_s
                self._last_frame = time.monotonic()
                self._listen(cmd, data)
        finally:
            cmd.close()
            data.close()

    def _listen(self, cmd, data) -> None:
        """Frames until the server falls silent for silence_s (then: reconnect)."""
        last_keep = time.monotonic()
        server = (self.addr.host, self.addr.command_port)
        while not self._stop.is_set():
            ready, _, _ = select.select([cmd, data], [], [], 0.1)
            for s in ready:
                try:
                    pkt, _ = s.recvfrom(65536)
                except OSError:
                    continue
                try:
                    mid, body = split_packet(pkt)
                except Malformed:
                    self.counters.malformed += 1
                    continue
                if mid == NAT_FRAMEOFDATA:
                    self._frame(body)
                elif mid == NAT_MODELDEF:
                    self._model_reply(body)
            now = time.monotonic()
            if getattr(self, "_want_model", False):
                self._want_model = False
                cmd.sendto(packet(NAT_REQUEST_MODELDEF), server)
            if now - last_keep >= self.keepalive_s:
                last_keep = now
                with contextlib.suppress(OSError):
                    cmd.sendto(packet(NAT_KEEPALIVE), server)
            if now - self._last_frame > self.silence_s:
                return

    def _model_reply(self, body: bytes) -> None:
        try:
            md = decode_modeldef(body, self.server.natnet_version)
        except Malformed:
            self.counters.malformed += 1
            return
        if md.key() != self.model.key():
            self.counters.model_changes += 1
        self.model = md

    # ---- consumer ----------------------------------------------------------------------------
    def blocks(self) -> Iterator[Block | None]:
        """One-frame blocks; ``None`` every half second while no frame comes (the run's status
        line goes on)."""
        idle_since = time.monotonic()
        beat = idle_since
        while not self._stop.is_set():
            with self._cv:
                if not self._ring:
                    self._cv.wait(0.05)
                item = self._ring.popleft() if self._ring else None
            if item is None:
                if self._error is not None:
                    err, self._error = self._error, None
                    raise err
                if not self._thread.is_alive():
                    return
                now = time.monotonic()
                if self.idle_end_s is not None and now - idle_since > self.idle_end_s:
                    return
                if now - beat >= 0.5:
                    beat = now
                    yield None
                continue
            idle_since = time.monotonic()
            frame, ts, rec, sl, row, missing = item
            cap = Capture(self.url, self._meta, np.array([frame], np.int64),
                          np.array([ts]), self._columns, row[None, :], self.units)
            yield Block(cap, np.array([ts]), np.array([rec]), np.array([sl]),
                        np.array([missing], dtype=object))

    def stop(self) -> None:
        self._stop.set()
        with self._cv:
            self._cv.notify_all()

    def close(self) -> None:
        self.stop()
        self._thread.join(timeout=2.0)
