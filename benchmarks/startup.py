"""Start-up time of the command line (issue 22 item 9: goal <= 0.5 s for --help and --version).

Run: ``python benchmarks/startup.py [--repeat 15]``. Starts ``python -m phshape ARGS`` as a fresh
subprocess ``--repeat`` times per case and prints a markdown table of the median and minimum wall
time and the median CPU time (user + system of the child), with ``import phshape`` and a bare
``python -c pass`` as references. A command's own ``--help`` imports that command's module (and
the pipeline it needs), so it is shown too.
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CASES = [
    ("python -c pass", [sys.executable, "-c", "pass"]),
    ("import phshape", [sys.executable, "-c", "import phshape"]),
    ("phshape --version", [sys.executable, "-m", "phshape", "--version"]),
    ("phshape --help", [sys.executable, "-m", "phshape", "--help"]),
    ("phshape compare-curves --help", [sys.executable, "-m", "phshape", "compare-curves",
                                       "--help"]),
]


def measure(cmd: list[str], repeat: int, env: dict) -> tuple[float, float, float]:
    walls, cpus = [], []
    for _ in range(repeat):
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        # from ROOT: `python -m` puts the current folder first on sys.path
        subprocess.run(cmd, env=env, cwd=ROOT, stdout=subprocess.DEVNULL,
                       stderr=subprocess.DEVNULL, check=True)
        walls.append(time.perf_counter() - t0)
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpus.append(after.ru_utime - before.ru_utime + after.ru_stime - before.ru_stime)
    return statistics.median(walls), min(walls), statistics.median(cpus)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=15)
    args = ap.parse_args()
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    print(f"{args.repeat} runs each, {os.cpu_count()} cores, Python {sys.version.split()[0]}\n")
    print("| command | median wall (s) | min wall (s) | median CPU (s) |")
    print("|---|---:|---:|---:|")
    for label, cmd in CASES:
        med, low, cpu = measure(cmd, args.repeat, env)
        print(f"| `{label}` | {med:.3f} | {low:.3f} | {cpu:.3f} |")


if __name__ == "__main__":
    main()
