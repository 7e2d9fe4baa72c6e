"""Start-up (issue 22 item 9) and the notebook face (issue 23): ``phshape --help`` imports no
command module and no pipeline, ``dir(phshape)`` lists the API without importing it. The times
are measured in benchmarks/startup.py, not here."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from typer.testing import CliRunner

import phshape
from phshape.cli import COMMANDS, app, load_commands

ROOT = Path(__file__).resolve().parents[2]
HEAVY = ("pandas", "scipy", "matplotlib", "pyarrow", "rich")


def _modules_after(code: str) -> list[str]:
    probe = code + "\nimport sys, json; print(json.dumps(sorted(sys.modules)))"
    res = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                         check=True)
    return json.loads(res.stdout.strip().splitlines()[-1])


def test_the_command_table_is_what_the_modules_register():
    modules = {p.stem for p in (ROOT / "phshape" / "cli").glob("*.py")} - {"__init__", "_common"}
    assert {m for m, _h in COMMANDS.values()} == modules
    for module in sorted(modules):
        found = load_commands(module)
        listed = {n for n, (m, _h) in COMMANDS.items() if m == module}
        assert set(found) == listed, module
        for name in listed:
            assert found[name].help.split("\n\n")[0] == COMMANDS[name][1], name


def test_help_and_version_import_no_command_module_and_no_pipeline():
    for argv in (["--help"], ["--version"]):
        code = f"from phshape.cli import app\ntry:\n    app({argv!r})\nexcept SystemExit:\n    pass"
        mods = _modules_after(code)
        ours = [m for m in mods if m.startswith("phshape.")]
        assert set(ours) <= {"phshape.cli", "phshape.errors", "phshape.version"}, ours
        assert not [m for m in mods if m.split(".")[0] in HEAVY], argv


def test_help_lists_every_command_in_order():
    res = CliRunner().invoke(app, ["--help"])
    assert res.exit_code == 0
    listed = [ln.split()[0] for ln in res.stdout.split("Commands:")[1].splitlines() if ln.strip()]
    assert listed == list(COMMANDS)


def test_dir_lists_the_api_and_import_phshape_stays_cheap():
    names = dir(phshape)
    for name in ("compare_curves", "compute_poses", "fk", "ik", "load_config", "plot_backbones",
                 "read_take", "reconstruct", "__version__"):
        assert name in names
    mods = _modules_after("import phshape\nassert 'ik' in dir(phshape)")
    assert "phshape.api" not in mods and not [m for m in mods if m.split(".")[0] in HEAVY]
