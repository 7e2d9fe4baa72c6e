"""The library layers below io/plot/cli must not pull in pandas, matplotlib or typer."""

import subprocess
import sys

import pytest

HEAVY = ("pandas", "matplotlib", "typer")


@pytest.mark.parametrize(
    "module",
    ["phshape.curves", "phshape.geometry", "phshape.kinematics", "phshape.capture"],
)
def test_core_layers_do_not_import_heavy_packages(module):
    code = (
        f"import sys, {module}\n"
        f"bad = [m for m in {HEAVY!r} if m in sys.modules]\n"
        "print(','.join(bad))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "", f"{module} imports {out.stdout.strip()}"
