"""The README's Quickstart is what CI and new users run: check it and run its main job."""

from __future__ import annotations

import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest
from support.takes import cut_take

ROOT = Path(__file__).resolve().parents[2]


def quickstart_lines() -> list[str]:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    m = re.search(r"## Quickstart\s*\n+```(?:bash|sh)?\n(.*?)```", text, re.S)
    assert m, "README.md has no Quickstart code block"
    return [ln for ln in m.group(1).splitlines() if ln.strip()]


def test_quickstart_has_exactly_two_lines():
    assert len(quickstart_lines()) == 2


def test_ci_runs_the_readme_test_line_verbatim():
    ci = (ROOT / ".ci" / "run").read_text(encoding="utf-8")
    assert quickstart_lines()[1] in ci.splitlines()


def _phshape_commands(line: str) -> list[list[str]]:
    """The `phshape ...` commands of a shell line joined with &&."""
    cmds = []
    for part in line.split("&&"):
        argv = shlex.split(part.strip())
        if argv and argv[0] == "phshape":
            cmds.append(argv)
    return cmds


def _localise(args: list[str], tmp_path: Path, substitute: dict | None = None) -> list[str]:
    """Run from a temp cwd: --out goes under ``tmp_path``, other repo paths become absolute.

    The --out value is never resolved against the repo: after a user has run the Quickstart,
    `results/...` exists there, and the test must not write into (or read from) it.
    """
    out = []
    for i, a in enumerate(args):
        if i > 0 and args[i - 1] == "--out":
            out.append(str(tmp_path / a))
        elif substitute and a in substitute:
            out.append(substitute[a])
        elif a.startswith("results/"):
            out.append(a)  # an earlier line's output (under tmp_path, the cwd), never the repo's
        elif not a.startswith("-") and (ROOT / a).exists():
            out.append(str(ROOT / a))
        else:
            out.append(a)
    return out


@pytest.mark.slow
def test_quickstart_main_job_runs_and_writes_a_report(tmp_path):
    cmds = _phshape_commands(quickstart_lines()[0])
    assert cmds, "the first Quickstart line must run phshape"
    for argv in cmds:
        fixed = _localise(argv[1:], tmp_path)
        proc = subprocess.run([sys.executable, "-m", "phshape", *fixed], cwd=tmp_path,
                              capture_output=True, text=True, timeout=600)
        assert proc.returncode == 0, proc.stderr
    if "--out" in cmds[-1]:
        out = tmp_path / cmds[-1][cmds[-1].index("--out") + 1]
        assert (out / "report.md").exists() and (out / "report.html").exists()
        assert (out / "summary.csv").exists()
        assert list((out / "figures").glob("*.png"))


def documented_commands() -> list[str]:
    """`phshape ...` lines of the README's bash blocks other than the Quickstart."""
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    blocks = re.findall(r"```bash\n(.*?)```", text, re.S)
    quick = set(quickstart_lines())
    return [ln.strip() for b in blocks for ln in b.splitlines()
            if ln.strip().startswith("phshape ") and ln.strip() not in quick]


@pytest.mark.slow
def test_readme_examples_run_on_a_cut_of_the_bundled_take(tmp_path):
    """Every other documented command runs (on 12 frames, so the suite stays fast)."""
    cmds = documented_commands()
    assert cmds, "README documents no further commands"
    small = cut_take(ROOT / "data" / "cbha_trajectory", tmp_path / "cbha12", 12)
    for line in cmds:
        argv = _localise(shlex.split(line)[1:], tmp_path, {"data/cbha_trajectory": str(small)})
        proc = subprocess.run([sys.executable, "-m", "phshape", *argv], cwd=tmp_path,
                              capture_output=True, text=True, timeout=600)
        assert proc.returncode == 0, f"{line}\n{proc.stderr}"
