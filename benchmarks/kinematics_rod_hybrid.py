"""Benchmark: time per sample of the rod and hybrid comparators (thesis Table 4.2).

Runs on the first N frames of the bundled trajectory's simulator truth (base-frame tip poses,
junctions and tube lengths), in-process, and prints one row per method and direction: frames,
wall time, ms per sample and the mean |error| against the truth. The hybrid model is trained
first on the bundled workspace (its training time is printed too). The thesis quotes 50 ms per
sample for its FEM model and 12.08 ms for the hybrid model (another machine).

Usage: OPENBLAS_NUM_THREADS=1 python benchmarks/kinematics_rod_hybrid.py [--frames 100]
[--before REV] [--repeat 1]. ``--before REV`` exports the git revision REV to a temporary
folder and runs *its* copy of this script there first, then this tree's (each in its own
process, one BLAS thread), ``--repeat`` rounds alternating, and prints one markdown table with
the best ms/sample of each side per method. Each run trains the hybrid model once (minutes).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.spatial.transform import Rotation

from phshape.kinematics.hybrid import hybrid_fk, hybrid_ik
from phshape.kinematics.rod import rod_fk, rod_ik, settings_for
from phshape.kinematics.tubes import RobotGeometry
from phshape.pipeline.hybrid import MODEL_FILE, load_hybrid, train_hybrid

ROOT = Path(__file__).resolve().parents[1]
HEAD = "| method | frames | wall (s) | ms/sample | mean err (mm) |"


def run_tree(tree: Path, argv: list[str]) -> str:
    """Output of ``tree``'s copy of this script, run with ``tree`` first on the import path."""
    env = {**os.environ, "PYTHONPATH": str(tree), "OPENBLAS_NUM_THREADS": "1"}
    out = subprocess.run([sys.executable, str(tree / "benchmarks" / "kinematics_rod_hybrid.py"),
                          *argv], env=env, check=True, capture_output=True, text=True, cwd=tree)
    return out.stdout


def parse_rows(text: str) -> dict[str, tuple[float, float]]:
    """Method -> (ms/sample, mean error) from this script's markdown table or the plain
    fixed-width table of older copies (method name in the first 28 characters)."""
    rows = {}
    for line in text.splitlines():
        if line.startswith("|"):
            cells = [c.strip() for c in line.strip().strip("|").split("|")]
        elif len(line) > 28 and not line.startswith(("method", "train")):
            cells = [line[:28].strip(), *line[28:].split()]
        else:
            continue
        try:
            rows[cells[0]] = (float(cells[3]), float(cells[4]))
        except (IndexError, ValueError):
            continue
    return rows


def compare(rev: str, argv: list[str], rounds: int) -> None:
    """Before (git revision ``rev``) and after (this tree), alternating, in one run."""
    best: dict[str, dict[str, tuple[float, float]]] = {"before": {}, "after": {}}
    with tempfile.TemporaryDirectory() as tmp:
        archive = subprocess.run(["git", "-C", str(ROOT), "archive", rev], check=True,
                                 capture_output=True).stdout
        subprocess.run(["tar", "-x", "-C", tmp], input=archive, check=True)
        for _ in range(rounds):
            for label, tree in (("before", Path(tmp)), ("after", ROOT)):
                for name, row in parse_rows(run_tree(tree, argv)).items():
                    if name not in best[label] or row[0] < best[label][name][0]:
                        best[label][name] = row
    print(f"best of {rounds} run(s) per row; before = {rev}, after = this tree\n")
    print("| method | before ms/sample | after ms/sample | speed-up | before err (mm) "
          "| after err (mm) |")
    print("|---|---:|---:|---:|---:|---:|")
    for name, (ms, err) in best["after"].items():
        b = best["before"].get(name)
        bms, berr = (f"{b[0]:.3f}", f"{b[1]:.4f}") if b else ("-", "-")
        speed = f"{b[0] / ms:.1f}x" if b and ms > 0 else "-"
        print(f"| {name} | {bms} | {ms:.3f} | {speed} | {berr} | {err:.4f} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--before", default=None, help="git revision to benchmark first")
    ap.add_argument("--repeat", type=int, default=1,
                    help="with --before: rounds (before, after alternating); best per row")
    args = ap.parse_args()
    if args.before:
        compare(args.before, ["--frames", str(args.frames)], max(1, args.repeat))
        return

    tf = pd.read_parquet(ROOT / "data" / "cbha_trajectory" / "truth_frames.parquet")
    tf = tf.iloc[: args.frames]
    n = len(tf)
    rot = Rotation.from_quat(tf[["tip_qx", "tip_qy", "tip_qz", "tip_qw"]].to_numpy()).as_matrix()
    tip = tf[["tip_x", "tip_y", "tip_z"]].to_numpy()
    junction = tf[["junction_x", "junction_y", "junction_z"]].to_numpy()
    lengths = tf[["L1", "L2", "L3", "l1", "l2", "l3"]].to_numpy()
    base, bt = np.zeros((n, 3)), np.tile([0.0, 0.0, 1.0], (n, 1))
    robot = RobotGeometry()
    settings = settings_for(robot)
    rows = []

    def run(name, fn, err):
        t0 = time.perf_counter()
        r = fn()
        dt = time.perf_counter() - t0
        rows.append((name, n, dt, 1e3 * dt / n, err(r)))

    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        train_hybrid([ROOT / "data" / "cbha_workspace"], None, Path(tmp) / "m")
        print(f"train-hybrid on the workspace: {time.perf_counter() - t0:.1f} s")
        model = load_hybrid(Path(tmp) / "m" / MODEL_FILE)
    ik_err = lambda r: float(np.abs(np.c_[r.total, r.section1] - lengths).mean())  # noqa: E731
    fk_err = lambda r: float(np.linalg.norm(r.tip - tip, axis=1).mean())  # noqa: E731
    run("rod IK (pose + junction)", lambda: rod_ik(base, bt, tip, rot[:, :, 2], settings=settings,
                                                   junction=junction), ik_err)
    run("rod FK", lambda: rod_fk(lengths[:, :3], lengths[:, 3:], settings=settings), fk_err)
    run("hybrid IK", lambda: hybrid_ik(base, bt, tip, robot, model=model), ik_err)
    run("hybrid FK", lambda: hybrid_fk(lengths[:, :3], lengths[:, 3:], robot, model=model), fk_err)
    print(HEAD)
    print("|---|---:|---:|---:|---:|")
    for name, k, dt, ms, e in rows:
        print(f"| {name} | {k} | {dt:.2f} | {ms:.3f} | {e:.4f} |")


if __name__ == "__main__":
    main()
