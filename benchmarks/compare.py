"""Benchmark: `phshape compare-curves` with all five families on a 10,000-frame take.

The take is the bundled workspace take (668 simulated frames) repeated with new frame numbers
until it has N frames (default 10,000), written as a Motive CSV with its lengths table and config.
Wall time is measured around the whole command in a fresh process: reading, poses, curves,
closest-point distances, tables, figures and reports. Target (issue 5): <= 30 s on 2 cores.

Usage: python benchmarks/compare.py [--frames 10000] [--keep DIR]
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def build_take(src: Path, dst: Path, n_frames: int) -> Path:
    dst.mkdir(parents=True, exist_ok=True)
    lines = (src / "take.csv").read_text(encoding="utf-8").splitlines()
    k = next(i for i, ln in enumerate(lines) if ln.startswith("Frame,")) + 1
    header, rows = lines[:k], lines[k:]
    out_rows = []
    lrows = (src / "lengths.csv").read_text().splitlines()
    lhead, lbody = lrows[0], lrows[1:]
    out_l = [lhead]
    for f in range(n_frames):
        cells = rows[f % len(rows)].split(",", 2)
        out_rows.append(f"{f},{f / 120.0:.6f},{cells[2]}")
        lc = lbody[f % len(lbody)].split(",", 1)
        out_l.append(f"{f},{lc[1]}")
    (dst / "take.csv").write_text("\r\n".join(header + out_rows) + "\r\n", encoding="utf-8")
    (dst / "lengths.csv").write_text("\n".join(out_l) + "\n")
    shutil.copy(src / "config.toml", dst / "config.toml")
    return dst


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=10_000)
    ap.add_argument("--keep", type=Path, default=None)
    args = ap.parse_args()
    work = Path(tempfile.mkdtemp(prefix="phshape-bench-"))
    take = build_take(ROOT / "data" / "cbha_workspace", work / "big", args.frames)
    out = work / "out"
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "phshape", "compare-curves", str(take),
                           "--out", str(out), "--quiet"], capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        print(proc.stderr)
        raise SystemExit(proc.returncode)
    man = json.loads((out / "manifest.json").read_text())
    t = man["timings_s"]
    print(f"compare-curves, {args.frames} frames, curves {', '.join(man['options']['curves'])}\n")
    print("| stage | seconds |")
    print("|---|---:|")
    print(f"| read take + poses | {t['read']:.2f} |")
    print(f"| curves + closest-point distances | {t['curves_and_distances']:.2f} |")
    print(f"| tables, figures, report | {t['total'] - t['read'] - t['curves_and_distances']:.2f} |")
    print(f"| **wall, whole command (target <= 30 s)** | **{wall:.2f}** |")
    print("\n| curve | construction µs / posture |")
    print("|---|---:|")
    for c, us in t["time_per_posture_us"].items():
        print(f"| {c} | {us:.1f} |")
    if args.keep:
        shutil.copytree(out, args.keep, dirs_exist_ok=True)
    shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
