"""Benchmark: peak memory and wall time of long takes against the number of frames (issue 16).

The take is the bundled workspace take (668 simulated frames) tiled with new frame numbers up to
N frames (as benchmarks/compare.py does). Each command runs in a fresh process; its peak resident
memory is read from ``getrusage(RUSAGE_CHILDREN)`` of a one-command wrapper process, so runs do not
see each other's peaks.

Usage: python benchmarks/memory.py [--frames 5000 20000] [--commands compare ik]
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from compare import build_take  # noqa: E402  (the benchmarks share the take builder)

ROOT = Path(__file__).resolve().parents[1]

COMMANDS = {
    "compare": ["compare-curves", "{take}", "--out", "{out}", "--quiet"],
    "ik": ["ik", "{take}", "--methods", "ph,pcc-nr", "--out", "{out}", "--quiet"],
}

WRAPPER = """
import json, resource, subprocess, sys, time
t0 = time.perf_counter()
rc = subprocess.run(sys.argv[1:], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE).returncode
wall = time.perf_counter() - t0
peak_kb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
print(json.dumps({"rc": rc, "wall_s": wall, "peak_mb": peak_kb / 1024}))
"""


def measure(argv: list[str]) -> dict:
    out = subprocess.run([sys.executable, "-c", WRAPPER, sys.executable, "-m", "phshape", *argv],
                         capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, nargs="+", default=[5_000, 20_000])
    ap.add_argument("--commands", nargs="+", default=list(COMMANDS), choices=list(COMMANDS))
    args = ap.parse_args()
    work = Path(tempfile.mkdtemp(prefix="phshape-mem-"))
    rows = []
    try:
        for n in args.frames:
            take = build_take(ROOT / "data" / "cbha_workspace", work / f"take{n}", n)
            for name in args.commands:
                out = work / f"out-{name}-{n}"
                argv = [a.format(take=take, out=out) for a in COMMANDS[name]]
                r = measure(argv)
                rows.append((name, n, r))
                shutil.rmtree(out, ignore_errors=True)
            shutil.rmtree(take, ignore_errors=True)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    print("| command | frames | exit | wall (s) | ms / frame | peak memory (MB) | KB / frame |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    for name, n, r in rows:
        print(f"| {name} | {n} | {r['rc']} | {r['wall_s']:.1f} | {1000 * r['wall_s'] / n:.2f} | "
              f"{r['peak_mb']:.0f} | {1024 * r['peak_mb'] / n:.1f} |")


if __name__ == "__main__":
    main()
