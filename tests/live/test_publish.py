"""--publish udp://: one datagram per frame in the documented schema; the docs' subscriber runs."""

from __future__ import annotations

import json
import re
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import phshape.live as live
from phshape.errors import InputError
from phshape.live.publish import parse_udp

DOC = Path(__file__).resolve().parents[2] / "docs" / "live.md"


def _free_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def subscriber_code() -> str:
    text = DOC.read_text(encoding="utf-8")
    m = re.search(r"<!-- subscriber example[^>]*-->\s*```python\n(.*?)```", text, re.S)
    assert m, "docs/live.md has no subscriber example block"
    return m.group(1)


def test_datagrams_follow_the_schema(gappy40, batch40):
    """Every frame's datagram: schema, frame, status, tip, N backbone points and level errors
    equal to reconstruct's tables (to the schema's 1e-6 mm); under 1500 bytes for the CBHA."""
    port = _free_port()
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", port))
    rx.settimeout(5.0)
    rx.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
    try:
        shapes = list(live.stream(str(gappy40), speed=0, publish=f"udp://127.0.0.1:{port}",
                                  publish_points=11))
        msgs = [rx.recv(65536) for _ in shapes]
    finally:
        rx.close()
    assert max(len(m) for m in msgs) < 1500
    bb = pd.read_parquet(batch40 / "backbone.parquet")
    err = pd.read_parquet(batch40 / "errors.parquet")
    for raw, s in zip(msgs, shapes):
        m = json.loads(raw)
        assert (m["schema"], m["version"], m["frame"], m["status"]) == ("phshape.live", 1, s.frame,
                                                                       s.status)
        assert m["family"] == "quintic-ph" and m["latency_ms"] >= 0
        if s.status != "ok":
            assert m["backbone_mm"] is None and m["tip"]["position_mm"] is None
            continue
        got = np.array(m["backbone_mm"])
        assert got.shape == (11, 3)       # 11 of the 50 samples: h = 0, 0.1, ..., 1 (index 4.9 k)
        want = bb[bb["frame"] == s.frame][["x", "y", "z"]].to_numpy()
        np.testing.assert_allclose(got, want[np.round(np.linspace(0, 49, 11)).astype(int)],
                                   rtol=0, atol=1e-6)
        np.testing.assert_allclose(m["tip"]["position_mm"], s.tip, rtol=0, atol=1e-6)
        assert len(m["curve"]["control_points_mm"]) == 6
        e = err[err["frame"] == s.frame].set_index("level")["distance_mm"]
        for name, lv in m["levels"].items():
            if np.isnan(e[name]):
                assert lv["error_mm"] is None and lv["point_mm"] is None
            else:
                assert lv["error_mm"] == pytest.approx(e[name], abs=1e-6)


def test_docs_subscriber_example_receives_the_frames(gappy40, tmp_path):
    """The subscriber in docs/live.md, run as written, prints each frame that live publishes."""
    port = _free_port()
    script = tmp_path / "subscriber.py"
    script.write_text(subscriber_code(), encoding="utf-8")
    proc = subprocess.Popen([sys.executable, str(script), str(port), "40"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "listening"
        shapes = list(live.stream(str(gappy40), speed=10, publish=f"udp://127.0.0.1:{port}"))
        out, errs = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=5)
    assert proc.returncode == 0, errs
    lines = out.strip().splitlines()
    assert len(lines) == 40
    assert [int(ln.split()[0]) for ln in lines] == [s.frame for s in shapes]
    assert [ln.split()[1] for ln in lines] == [s.status for s in shapes]


def test_publish_url_is_checked():
    assert parse_udp("udp://127.0.0.1:9870") == ("127.0.0.1", 9870)
    for bad in ("tcp://127.0.0.1:1", "udp://127.0.0.1", "127.0.0.1:9"):
        with pytest.raises(InputError, match="udp://HOST:PORT"):
            parse_udp(bad)
