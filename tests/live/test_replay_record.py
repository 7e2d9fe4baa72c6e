"""`phshape live --replay ... --record DIR` gives reconstruct's numbers (issue 24, section 2)."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from support.live import reconstruct_dir, same_tables
from support.takes import DATA
from typer.testing import CliRunner

import phshape.live as live
from phshape.cli import app
from phshape.errors import InputError
from phshape.live.replay import ReplaySource, parse_speed
from phshape.live.stats import LatencyStats
from phshape.pipeline.common import load_config_for


@pytest.mark.parametrize("block", [pytest.param(1, marks=pytest.mark.slow), 64])
def test_replay_record_equals_reconstruct(gappy40, batch40, tmp_path, block):
    """Frame by frame (blocks of 1, as a live source) and in blocks of what is due: the
    recording's shapes.parquet and backbone.parquet equal reconstruct's to 1e-9 mm, the frames
    without a pose included; reconstruct reads the recorded folder back to the same tables."""
    batch = batch40
    cfg = load_config_for(None, gappy40 / "take.csv")
    src = ReplaySource(gappy40 / "take.csv", cfg, 0.0, max_block=block)
    shapes = list(live.stream(src, cfg, record=tmp_path / "rec"))
    assert [s.frame for s in shapes] == list(range(40))
    assert [s.status for s in shapes].count("no-pose") == 3
    assert shapes[3].reason == "tip rigid body 'Tip' not tracked"
    assert same_tables(batch, tmp_path / "rec") > 40
    man = json.loads((tmp_path / "rec" / "manifest.json").read_text())
    assert man["complete"] and man["frames_recorded"] == 40 and man["command"] == "live"
    assert not (tmp_path / "rec" / "parts").exists()
    if block == 1:
        same_tables(batch, reconstruct_dir(tmp_path / "rec", tmp_path / "again"))
    else:   # the recording is a Parquet take folder: replayed, the same tables again
        list(live.stream(str(tmp_path / "rec"), speed=0, record=tmp_path / "rec2"))
        same_tables(batch, tmp_path / "rec2")


def test_stream_yields_reconstruct_shapes(gappy40, batch40):
    """phshape.live.stream yields each frame's backbone, shape row and level errors as
    reconstruct writes them (replaying the take folder at 20x its rate)."""
    batch = batch40
    err = pd.read_parquet(batch / "errors.parquet")
    bb = pd.read_parquet(batch / "backbone.parquet")
    sh = pd.read_parquet(batch / "shapes.parquet")
    n = 0
    for s in live.stream(str(gappy40), speed=20):
        row = sh[sh["frame"] == s.frame].iloc[0]
        assert s.status == row["status"]
        if s.ok:
            want = bb[bb["frame"] == s.frame][["x", "y", "z"]].to_numpy()
            np.testing.assert_allclose(s.backbone, want, rtol=0, atol=1e-9)
            assert s.shape["length_mm"] == pytest.approx(row["length_mm"], abs=1e-9)
            e = err[err["frame"] == s.frame].set_index("level")["distance_mm"]
            assert set(s.level_errors) == set(e.index) == {"mid1", "junction", "mid2"}
            for name, d in s.level_errors.items():
                assert d == pytest.approx(e[name], abs=1e-9, nan_ok=True), name
        else:
            assert np.isnan(s.backbone).all()
        assert 0 <= s.latency_s < 5
        n += 1
    assert n == 40


def _cli(*args):
    return CliRunner().invoke(app, [str(a) for a in args])


@pytest.mark.slow
def test_cli_replay_record(gappy40, tmp_path):
    """The command: a replay as fast as possible, recorded; the summary line and exit 0."""
    out = tmp_path / "rec"
    r = _cli("live", "--replay", gappy40, "--speed", "max", "--record", out, "--curve", "cubic-ph")
    assert r.exit_code == 0, r.output
    assert "40 frames published of 40 received (0 dropped" in r.stdout
    assert "p99" in r.stdout
    same_tables(reconstruct_dir(gappy40, tmp_path / "batch", "cubic-ph"), out)
    man = json.loads((out / "manifest.json").read_text())
    lat = man["latency"]["receipt_to_publish"]
    assert lat["n"] == 40 and 0 < lat["p50_ms"] <= lat["p99_ms"] <= lat["max_ms"]


@pytest.mark.parametrize("args, words", [
    ([], "give one of --source"),
    (["--replay", "X", "--source", "natnet://127.0.0.1"], "give one of"),
    (["--source", "udp://127.0.0.1:1"], "expected natnet://"),
    (["--source", "natnet://239.255.42.99"], "multicast"),
])
def test_cli_refuses_bad_sources(args, words):
    r = _cli("live", *args, "--config", DATA / "cbha_trajectory" / "config.toml")
    assert r.exit_code == 3, (r.exit_code, r.output)
    assert words in r.output


def test_speed_parsing():
    assert parse_speed("max") == 0 and parse_speed("0") == 0 and parse_speed("2.5") == 2.5
    for bad in ("-1", "fast", "nan"):
        with pytest.raises(InputError, match="--speed"):
            parse_speed(bad)


def test_latency_quantiles_match_exact_order_statistics():
    """The constant-memory histogram's p50/p99/max against numpy's exact values (0.5 % bins)."""
    rng = np.random.default_rng(3)
    v = np.concatenate([rng.lognormal(np.log(4e-4), 0.5, 20000), [0.2]])
    st = LatencyStats()
    for chunk in np.array_split(v, 37):
        st.add(chunk)
    assert st.n == v.size and st.max == v.max()
    for q in (0.5, 0.99):
        exact = np.quantile(v, q, method="inverted_cdf")
        assert st.quantile(q) == pytest.approx(exact, rel=0.005)


def test_a_config_that_needs_the_whole_take_is_refused(gappy40, tmp_path):
    """[reference] offsets are estimated over a whole take: a stream has none, so live says
    what to put in the config instead (exit 3), before any frame."""
    text = (gappy40 / "config.toml").read_text()
    (tmp_path / "ref.toml").write_text(text + "\n[reference]\nframes = [0, 5]\n")
    (tmp_path / "lengths.csv").write_bytes((gappy40 / "lengths.csv").read_bytes())
    r = _cli("live", "--replay", gappy40, "--config", tmp_path / "ref.toml", "--speed", "0")
    assert r.exit_code == 3, r.output
    assert "[reference]" in r.output and "offset_mm" in r.output
