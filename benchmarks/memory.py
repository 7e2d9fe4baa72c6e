"""Benchmark: peak memory and wall time of long takes against the number of frames (issue 16).

The take is the bundled workspace take (668 simulated frames) tiled with new frame numbers up to
N frames (as benchmarks/compare.py does). Each command runs in a fresh process; its peak resident
memory is read from ``getrusage(RUSAGE_CHILDREN)`` of a one-command wrapper process, so runs do not
see each other's peaks. ``read`` is the reader alone: the take, its lengths table and the poses
(``phshape inspect``-like, through :func:`phshape.pipeline.common.load_take`).

``--before REV`` also runs every command with git revision REV (exported with ``git archive`` to a
temporary folder and put first on ``PYTHONPATH``), alternating before/after per row, so both
tables come from the same machine load. ``--only before`` runs REV alone.

``--after REV`` measures a revision instead of the tree as it is (so the tree may change meanwhile).

Usage: python benchmarks/memory.py [--frames 5000 20000 100000 200000]
       [--commands compare reconstruct read ik fk] [--before 761c247] [--after REV]
       [--only before|after]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from compare import build_take  # noqa: E402  (the benchmarks share the take builder)

ROOT = Path(__file__).resolve().parents[1]

READ = ("import sys; from pathlib import Path; from phshape.pipeline.common import "
        "load_config_for, load_take; p = Path(sys.argv[1]) / 'take.csv'; "
        "load_take(p, load_config_for(None, p))")

COMMANDS = {
    "compare": ["-m", "phshape", "compare-curves", "{take}", "--out", "{out}", "--quiet"],
    "reconstruct": ["-m", "phshape", "reconstruct", "{take}", "--out", "{out}", "--quiet"],
    "read": ["-c", READ, "{take}"],
    "ik": ["-m", "phshape", "ik", "{take}", "--methods", "ph,pcc-nr", "--out", "{out}", "--quiet"],
    "fk": ["-m", "phshape", "fk", "{take}", "--methods", "ph,arc", "--out", "{out}", "--quiet"],
}

WRAPPER = """
import json, resource, subprocess, sys, time
t0 = time.perf_counter()
rc = subprocess.run(sys.argv[1:], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE).returncode
wall = time.perf_counter() - t0
peak_kb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
print(json.dumps({"rc": rc, "wall_s": wall, "peak_mb": peak_kb / 1024}))
"""


def measure(argv: list[str], tree: Path | None = None) -> dict:
    env = dict(os.environ)
    if tree is not None:
        env["PYTHONPATH"] = str(tree)
    out = subprocess.run([sys.executable, "-c", WRAPPER, sys.executable, *argv],
                         capture_output=True, text=True, check=True, env=env,
                         cwd=tree or ROOT)
    return json.loads(out.stdout.strip().splitlines()[-1])


def export(rev: str, tree: Path) -> Path:
    """The files of git revision ``rev`` in ``tree`` (``git archive``)."""
    tree.mkdir()
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", rev], check=True,
                             capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", str(tree)], input=archive, check=True)
    return tree


def table(title: str, rows: list) -> str:
    lines = [f"### {title}\n", "| command | frames | exit | wall (s) | ms / frame | peak memory (MB) "
             "| KB / frame |", "|---|---:|---:|---:|---:|---:|---:|"]
    for name, n, r in rows:
        lines.append(f"| {name} | {n} | {r['rc']} | {r['wall_s']:.1f} | "
                     f"{1000 * r['wall_s'] / n:.2f} | {r['peak_mb']:.0f} | "
                     f"{1024 * r['peak_mb'] / n:.1f} |")
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, nargs="+", default=[5_000, 20_000])
    ap.add_argument("--commands", nargs="+", default=["compare", "reconstruct"],
                    choices=list(COMMANDS))
    ap.add_argument("--before", default=None, help="git revision to measure as well")
    ap.add_argument("--after", default=None,
                    help="git revision measured as 'after' (default: this tree as it is)")
    ap.add_argument("--only", choices=["before", "after"], default=None)
    args = ap.parse_args()
    work = Path(tempfile.mkdtemp(prefix="phshape-mem-"))
    trees: dict[str, Path | None] = {}
    if args.before:
        trees["before"] = export(args.before, work / "before")
    trees["after"] = export(args.after, work / "after") if args.after else None
    if args.only:
        trees = {args.only: trees[args.only]}
    rows: dict[str, list] = {k: [] for k in trees}
    try:
        for n in args.frames:
            take = build_take(ROOT / "data" / "cbha_workspace", work / f"take{n}", n)
            for name in args.commands:
                for label, tree in trees.items():
                    out = work / f"out-{name}-{n}-{label}"
                    argv = [a.format(take=take, out=out) for a in COMMANDS[name]]
                    r = measure(argv, tree)
                    rows[label].append((name, n, r))
                    print(f"{label} {name} {n}: {json.dumps(r)}", file=sys.stderr, flush=True)
                    shutil.rmtree(out, ignore_errors=True)
            shutil.rmtree(take, ignore_errors=True)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    for label in rows:
        title = (f"before ({args.before})" if label == "before" else
                 f"after ({args.after or 'this tree'})")
        print(table(title, rows[label]))


if __name__ == "__main__":
    main()
