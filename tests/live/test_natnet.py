"""NatNet 3.1 and 4.1 from a fake Motive on 127.0.0.1: decoding, the numbers, faults, fuzz."""

from __future__ import annotations

import contextlib
import re

import numpy as np
import pytest
from natnet_server import FakeNatNet, frame_payload, model_def, take_frames
from support.live import reconstruct_dir, same_tables
from support.takes import DATA

import phshape.live as live
from phshape.live.natnet import Malformed, decode_frame, decode_modeldef, split_packet
from phshape.pipeline.common import load_config_for

VERSIONS = [(3, 1, 0, 0), (4, 1, 0, 0)]


@pytest.fixture(scope="module")
def cfg():
    return load_config_for(None, DATA / "cbha_trajectory" / "take.csv")


@pytest.fixture(scope="module")
def tf(cfg):
    return take_frames(DATA / "cbha_trajectory" / "take.csv", cfg)


def _url(srv, data=0):
    return f"natnet://127.0.0.1:{srv.port}?data={data}"


@pytest.mark.parametrize("version", VERSIONS, ids=["3.1", "4.1"])
def test_decode_what_the_server_encodes(tf, version):
    """The decoder reads back the frame, bodies, marker sets, labelled markers and timestamp."""
    i = 7
    fd = decode_frame(frame_payload(tf, i, version, 123456, 10_000_000), version)
    md = decode_modeldef(model_def(tf, version, extra_types=True), version)
    assert md.rigid_bodies == {1: "Base", 2: "Tip"}
    assert md.marker_sets == tf.marker_sets
    assert fd.frame == tf.frame[i] and fd.timestamp == tf.time[i]
    names = {md.rigid_bodies[b[0]]: b for b in fd.rigid_bodies}
    for name in ("Base", "Tip"):
        want = tf.body_pose[name][i]
        np.testing.assert_allclose(names[name][1], want[:3], rtol=1e-6)
        np.testing.assert_allclose(names[name][2], want[3:], rtol=1e-6)
        assert names[name][4] is True
    for m in ("mid1_t1", "mid2_t3"):
        got = fd.marker_sets["CBHA"][md.marker_sets["CBHA"].index(m)]
        np.testing.assert_allclose(got, np.nan_to_num(tf.markers[f"CBHA:{m}"][i]), rtol=1e-6)
    assert len(fd.labeled_markers) == len(tf.markers)
    assert (fd.transmit - fd.mid_exposure) == 30_000


@pytest.mark.slow
@pytest.mark.parametrize("version", VERSIONS, ids=["3.1", "4.1"])
def test_natnet_record_equals_reconstruct_of_the_recording(tf, cfg, version, tmp_path):
    """Frames from the fake server (frames to the client's command socket) recorded: the
    recording is a take that reconstruct reads to the live run's own tables (1e-9 mm), the
    positions are the server's float32 metres, capture-to-publish includes Motive's 3 ms."""
    with FakeNatNet(tf, version=version, rate_hz=240, frames=40) as srv:
        shapes = list(live.stream(_url(srv), cfg, record=tmp_path / "rec", idle_end_s=1.5,
                                  max_age_s=0, ring=500))      # a ring that never overflows
    assert [s.frame for s in shapes] == list(tf.frame[:40])
    assert sum(s.ok for s in shapes) >= 0.8 * len(shapes)
    assert {s.system_latency_s for s in shapes} == {0.003}
    batch = reconstruct_dir(tmp_path / "rec", tmp_path / "batch")
    assert same_tables(batch, tmp_path / "rec") >= len(shapes)
    import json

    man = json.loads((tmp_path / "rec" / "manifest.json").read_text())
    c = man["counters"]
    assert c["frames_out"] == len(shapes) and c["frames_in"] >= len(shapes)
    assert c["frames_in"] == c["frames_out"] + c["dropped"]
    assert man["latency"]["capture_to_publish"]["p50_ms"] > 3.0


@pytest.mark.slow
def test_data_port_and_faults(tf, cfg):
    """Frames to a data port; the server goes silent (reconnected), renames the tip body mid-
    stream (the model re-read: that frame's status names it), leaves the tip out of a few
    frames, and sends truncated packets (counted, skipped)."""
    import socket

    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    src_kw = {"silence_s": 0.3, "idle_end_s": 1.5, "backoff_s": 0.05, "ring": 1000}
    with FakeNatNet(tf, version=(4, 1, 0, 0), rate_hz=200, send_to=port, frames=200,
                    pause_after=40, pause_s=0.8, rename_after=150, garbage_every=10,
                    drop_body_at=(60, 61, 62)) as srv:
        from phshape.live.session import _build, _close

        run = _build(_url(srv, port), cfg, "cubic-ph", None, None, None, 1, None, None, False,
                     20, 0.0, None, None, src_kw)
        got = {}
        for bs, _ in run.blocks():
            for i in range(bs.n):
                got[int(bs.frame[i])] = (bs.status[i], bs.reason[i])
        summary = _close(run)
    assert summary["reconnects"] >= 1 and srv.connects >= 2
    assert summary["malformed_packets"] >= 5
    assert summary["model_changes"] >= 1 and srv.modeldef_requests >= 3
    renamed = [f for f, (st, r) in got.items() if f >= tf.frame[160]]
    assert renamed and all(got[f] == ("no-pose", "rigid body 'Tip' not in the frame")
                           for f in renamed)
    gone = [got[tf.frame[k]] for k in (60, 61, 62) if tf.frame[k] in got]
    assert all(g == ("no-pose", "rigid body 'Tip' not in the frame") for g in gone)
    assert sum(st == "ok" for st, _ in got.values()) >= 20


@pytest.mark.parametrize("version", VERSIONS, ids=["3.1", "4.1"])
def test_fuzz_malformed_packets_never_crash(tf, version):
    """Truncations, bit flips and random bytes: a FrameData or Malformed, nothing else."""
    rng = np.random.default_rng(24)
    good = [frame_payload(tf, i, version, 1, 10_000_000) for i in range(5)]
    decoded = 0
    for k in range(1500):
        p = bytearray(good[k % 5])
        kind = k % 3
        if kind == 0:
            p = p[: rng.integers(0, len(p))]
        elif kind == 1:
            for _ in range(int(rng.integers(1, 6))):
                p[int(rng.integers(0, len(p)))] ^= 1 << int(rng.integers(0, 8))
        else:
            p = bytearray(rng.integers(0, 256, int(rng.integers(0, 300)), dtype=np.uint8))
        try:
            decode_frame(bytes(p), version)
            decoded += 1
        except Malformed:
            pass
        with contextlib.suppress(Malformed):
            split_packet(bytes(p))
    assert 0 < decoded < 1500


def test_keep_latest_receiver_never_waits(tf, cfg):
    """A consumer ten times slower than the stream: the ring (size 1) keeps the latest frame,
    every frame is counted as received, the others as dropped; the frames processed are recent."""
    import time

    with FakeNatNet(tf, version=(4, 1, 0, 0), rate_hz=300, frames=150) as srv:
        from phshape.live.session import _build, _close

        run = _build(_url(srv), cfg, "cubic-ph", None, None, None, 1, None, None, False, 20, 0.0,
                     None, None, {"ring": 1, "idle_end_s": 1.0})
        n = 0
        for _ in run.blocks():
            n += 1
            time.sleep(0.03)
        summary = _close(run)
    assert summary["frames_in"] == srv.sent == 150
    assert summary["frames_out"] == n < 60
    assert summary["dropped_overflow"] == 150 - n


def test_natnet_rows_in_the_configs_unit(tf, cfg, tmp_path):
    """NatNet streams metres; a config that says mm gets rows in mm (the recording is a take in
    mm that reads back with that config) and the same shapes as an "auto" config."""
    from dataclasses import replace

    from phshape.io import read_take_parquet

    cfg_mm = replace(cfg, capture=replace(cfg.capture, length_units="mm"))
    got = {}
    for name, c in (("auto", cfg), ("mm", cfg_mm)):
        with FakeNatNet(tf, version=(4, 1, 0, 0), rate_hz=400, frames=20) as srv:
            got[name] = list(live.stream(_url(srv), c, record=tmp_path / name, idle_end_s=1.0,
                                         max_age_s=0, ring=100, family="cubic-ph"))
    assert [s.frame for s in got["mm"]] == [s.frame for s in got["auto"]] == list(tf.frame[:20])
    for a, b in zip(got["auto"], got["mm"]):
        np.testing.assert_allclose(b.backbone, a.backbone, rtol=0, atol=1e-9)
    assert read_take_parquet(tmp_path / "mm" / "take.parquet").length_units == "mm"
    assert read_take_parquet(tmp_path / "auto" / "take.parquet").length_units == "m"


def test_cli_natnet_source(tf, tmp_path):
    """`phshape live --source natnet://...` (the command, in process) against the fake server:
    frames received and published, the summary with capture-to-publish latency, exit 0."""
    from typer.testing import CliRunner

    from phshape.cli import app

    with FakeNatNet(tf, version=(3, 1, 0, 0), rate_hz=120, frames=60) as srv:
        res = CliRunner().invoke(app, ["live", "--source", _url(srv), "--config",
                                       str(DATA / "cbha_trajectory" / "config.toml"),
                                       "--curve", "arc", "--max-frames", "10",
                                       "--max-age-ms", "0"])
    assert res.exit_code == 0, res.output
    assert re.search(r"^10 frames published of \d+ received", res.stdout, re.M), res.stdout
    assert "capture-to-publish: p50" in res.stdout
