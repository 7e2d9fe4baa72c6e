"""`phshape live --help` follows the house rules of every command's help (tests/cli/test_trust.py)."""

from __future__ import annotations

import re

from typer.testing import CliRunner

from phshape.cli import app


def test_live_help_reads_well():
    res = CliRunner().invoke(app, ["live", "--help"], terminal_width=100)
    assert res.exit_code == 0
    text = res.stdout
    assert "<bool>" not in text and "{" not in text and "}" not in text
    assert not re.search(r"<[a-z\[\] ]+>", text)
    for bracket in ("[]", "()", "<>", "``"):
        assert bracket not in text, bracket
    section = ""
    for line in text.splitlines():
        if line and not line.startswith(" "):
            section = line.strip()
        prose = line.strip()
        if section in ("Arguments:", "Options:") and re.match(r"^  \S", line):
            prose = re.sub(r"^\S.*?\s{2,}", "", prose, count=1)
        prose = prose.replace("  [", " [")
        assert "  " not in prose, line
    tail = text.rstrip().splitlines()
    assert any(ln.strip() == "Example:" for ln in tail[-8:])
    assert "Exit codes:" in text.rsplit("Example:", 1)[1]
    assert text.rsplit("Example:", 1)[1].strip().splitlines()[0].startswith("phshape live ")


def test_status_line(capsys):
    """The terminal's status line: rates, frames, drops, latency quantiles, on one line."""
    from phshape.cli.live import _status_line

    _status_line({"in_per_s": 359.7, "out_per_s": 359.7, "frames_out": 1234, "dropped": 2,
                  "malformed": 1, "p50_ms": 0.412, "p99_ms": None})
    err = capsys.readouterr().err
    assert err.startswith("\r") and "\n" not in err
    assert "in  359.7/s" in err and "frames 1234" in err and "dropped 2" in err
    assert "p50 0.41 ms p99 - ms" in err
