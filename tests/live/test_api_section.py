"""The live section of docs/api.md runs as written and says what it prints."""

from __future__ import annotations

import contextlib
import io
import os
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_api_live_section_runs():
    text = (ROOT / "docs" / "api.md").read_text(encoding="utf-8")
    section = text[text.index("## Live shapes"):]
    code = re.search(r"```python\n(.*?)```", section, re.S).group(1)
    out = io.StringIO()
    cwd = os.getcwd()
    os.chdir(ROOT)
    try:
        with contextlib.redirect_stdout(out):
            ns: dict = {}
            exec(compile(code, "docs/api.md live block", "exec"), ns)  # noqa: S102
    finally:
        os.chdir(cwd)
    assert ns["shape"].frame == 99 and ns["ok"] >= 95
    words = out.getvalue().split()
    assert words[:2] == [str(ns["ok"]), "99"]
    assert "['junction', 'mid1', 'mid2']" in out.getvalue() and 100 < float(words[2]) < 400
