"""--record survives SIGKILL (every flushed frame kept) and SIGTERM (the run ends normally)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest
from support.live import reconstruct_dir, same_tables
from support.takes import DATA

import phshape.live as live


def _start(out, *extra):
    return subprocess.Popen([sys.executable, "-m", "phshape", "live", "--replay",
                             str(DATA / "cbha_trajectory"), "--speed", "0.5", "--record",
                             str(out), "--flush-frames", "25", "--quiet", *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _wait_parts(out, proc, k: int, timeout: float = 90.0) -> None:
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        assert proc.poll() is None, proc.stderr.read()
        try:
            if len(json.loads((out / "manifest.json").read_text())["parts"]) >= k:
                return
        except (OSError, ValueError, KeyError):
            pass
        time.sleep(0.05)
    raise AssertionError("no flush in time")


@pytest.mark.slow
def test_sigkill_keeps_every_flushed_frame(tmp_path):
    """A real SIGKILL mid-run: the complete parts assemble into tables equal to reconstruct's
    rows of the same frames (1e-9 mm), the take folder included."""
    out = tmp_path / "rec"
    proc = _start(out)
    try:
        _wait_parts(out, proc, 2)
        os.kill(proc.pid, signal.SIGKILL)
        proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate(timeout=10)
    assert proc.returncode == -signal.SIGKILL
    before = json.loads((out / "manifest.json").read_text())
    assert before["complete"] is False and before["frames_recorded"] >= 50
    man = live.assemble(out)
    assert man["complete"] and man["frames_recorded"] == before["frames_recorded"]
    n = man["frames_recorded"]
    batch = reconstruct_dir(DATA / "cbha_trajectory", tmp_path / "batch")
    assert same_tables(batch, out, frames=range(n)) > n
    again = reconstruct_dir(out, tmp_path / "again")
    same_tables(again, out)


@pytest.mark.slow
def test_sigterm_ends_the_run_normally(tmp_path):
    out = tmp_path / "rec"
    proc = _start(out)
    try:
        _wait_parts(out, proc, 1)
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate(timeout=10)
    assert proc.returncode == 0, err
    man = json.loads((out / "manifest.json").read_text())
    assert man["complete"] and man["frames_recorded"] >= 25 and not (out / "parts").exists()
    assert man["counters"]["frames_out"] == man["frames_recorded"]
    from typer.testing import CliRunner

    from phshape.cli import app

    res = CliRunner().invoke(app, ["compare-curves", str(out), "--curves", "cubic-ph,arc",
                                   "--out", str(tmp_path / "cmp"), "--quiet"])
    assert res.exit_code == 0, res.output           # compare-curves reads a recording too
    assert (tmp_path / "cmp" / "summary.csv").exists()
