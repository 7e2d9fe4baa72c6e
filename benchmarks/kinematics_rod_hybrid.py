"""Benchmark: time per sample of the rod and hybrid comparators (thesis Table 4.2).

Runs on the first N frames of the bundled trajectory's simulator truth (base-frame tip poses,
junctions and tube lengths), in-process, and prints one row per method and direction: frames,
wall time, ms per sample and the mean |error| against the truth. The hybrid model is trained
first on the bundled workspace (its training time is printed too). The thesis quotes 50 ms per
sample for its FEM model and 12.08 ms for the hybrid model (another machine).

Usage: OPENBLAS_NUM_THREADS=1 python benchmarks/kinematics_rod_hybrid.py [--frames 100]
"""

from __future__ import annotations

import argparse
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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=100)
    args = ap.parse_args()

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
    print(f"{'method':<28}{'frames':>7}{'wall s':>9}{'ms/sample':>11}{'mean err mm':>13}")
    for name, k, dt, ms, e in rows:
        print(f"{name:<28}{k:>7}{dt:>9.2f}{ms:>11.3f}{e:>13.4f}")


if __name__ == "__main__":
    main()
