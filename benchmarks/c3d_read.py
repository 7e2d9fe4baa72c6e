"""CPU time of reading a C3D file: phshape's reader (checked parse + numpy) against ezc3d.

Run: ``python benchmarks/c3d_read.py [--repeat 5]``. Reads the real Vicon export of the tests
(``tests/io/data/ezc3d_Vicon.c3d``: 51 points, 580 frames, 38 analog channels at 2 kHz) and a
simulated-size take (25 markers, 60 frames, written by ``write_c3d``) with
:func:`phshape.io.read_c3d` and with ``ezc3d.c3d`` (which the reader used before issue 22: it
segfaults on some corrupt files). Prints a markdown table of the best of ``--repeat`` runs
(``time.process_time``).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import ezc3d
import numpy as np

from phshape.io import read_c3d, write_c3d

ROOT = Path(__file__).resolve().parents[1]


def best(fn, repeat: int) -> float:
    out = []
    for _ in range(repeat):
        t = time.process_time()
        fn()
        out.append(time.process_time() - t)
    return min(out)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        small = write_c3d(Path(tmp) / "sim.c3d", [f"m{i}" for i in range(25)],
                          np.random.default_rng(0).normal(size=(60, 25, 3)), frame_rate=120.0)
        files = [("Vicon (51 points, 580 frames, analog)", ROOT / "tests/io/data/ezc3d_Vicon.c3d"),
                 ("simulated (25 markers, 60 frames)", small)]
        print("| file | phshape read_c3d (ms) | ezc3d.c3d (ms) |")
        print("|---|---|---|")
        for label, path in files:
            ours = best(lambda p=path: read_c3d(p), args.repeat)
            theirs = best(lambda p=path: ezc3d.c3d(str(p)), args.repeat)
            print(f"| {label} | {1e3 * ours:.1f} | {1e3 * theirs:.1f} |")


if __name__ == "__main__":
    main()
