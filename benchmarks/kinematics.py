"""Kinematics speed benchmark (issue 7): PH-IKM on 6,314 CBHA-like frames, PH-FKM and PCC-NR.

Run ``python benchmarks/kinematics.py [--frames 6314] [--fk-frames 300] [--seq-frames 200]``;
prints a markdown table. The frames are a smooth synthetic CBHA trajectory: six tube lengths
moving on sinusoids (±25 mm per section) through the two-section PCC model, giving tip positions
and tangents in the base frame; the thesis's target is 0.27 ms per sample for PH-IKM (NR: 233 ms).
"""

from __future__ import annotations

import argparse
import time
import warnings

import numpy as np

from phshape.kinematics import (
    RobotGeometry,
    pcc_fk,
    pcc_ik_nr,
    ph_fk,
    ph_ik,
    straight_q,
    tube_lengths,
)


def trajectory(n: int, robot: RobotGeometry):
    t = np.linspace(0.0, 1.0, n)[:, None]
    freq = np.array([3.0, 5.0, 7.0, 4.0, 6.0, 9.0])
    phase = np.array([0.0, 2.1, 4.2, 1.0, 3.1, 5.2])
    q = straight_q(robot) + 25.0 * np.sin(2 * np.pi * freq * t + phase)
    tip, rot, _ = pcc_fk(q, robot)
    return q, tip, rot[:, :, 2]


def timed(fn, repeat=1):
    best, out = np.inf, None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=6314)
    ap.add_argument("--fk-frames", type=int, default=300)
    ap.add_argument("--seq-frames", type=int, default=200)
    args = ap.parse_args()
    robot = RobotGeometry()
    n = args.frames
    q, tip, tangent = trajectory(n, robot)
    base = np.zeros((n, 3))
    bt = np.tile([0.0, 0.0, 1.0], (n, 1))
    rows = []

    from phshape.curves import get_family

    wall, curve = timed(lambda: get_family("quintic-ph").from_hermite(
        base, bt, tip, tangent, tangent_scale="chord"), repeat=2)
    rows.append(("quintic PH min-energy curves (curve core)", n, wall, "", ""))
    wall, _ = timed(lambda: tube_lengths(curve, robot.radius_base, robot.radius_tip,
                                         robot.angles), repeat=3)
    rows.append(("tube_lengths L1..L3 (32 nodes, closed-form RMF)", n, wall, "", ""))
    wall, ik = timed(lambda: ph_ik(base, bt, tip, tangent, robot), repeat=2)
    rows.append(("**PH-IKM** (`ph_ik`: curve + L + junction + l)", n, wall,
                 f"{ik.success.mean():.1%} ok", "target <= 1 s wall"))

    wall, ikc = timed(lambda: ph_ik(base, bt, tip, tangent, robot, selection="cc"), repeat=2)
    dev = np.nanmax(np.abs(ikc.total - ik.total))
    rows.append(("PH-IKM, closed-form `cc` angle selection", n, wall,
                 f"max abs(L_cc - L_min-energy) {dev:.2f} mm", "not the thesis's choice"))

    m = min(args.fk_frames, n)
    sel = np.linspace(0, n - 1, m).astype(int)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        wall, fk = timed(lambda: ph_fk(ik.total[sel], tangent[sel], robot))
    err = np.nanmax(np.linalg.norm(fk.tip - tip[sel], axis=1))
    rows.append(("**PH-FKM** (`ph_fk`, CC initial guess)", m, wall,
                 f"{fk.converged.mean():.1%} conv., max tip err {err:.1e} mm",
                 f"median {np.median(fk.iterations):.0f} iterations"))

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        wall, nr = timed(lambda: pcc_ik_nr(tip, robot=robot))
    rows.append(("**PCC-NR** position (`pcc_ik_nr`, straight start)", n, wall,
                 f"{nr.converged.mean():.1%} conv., max err {np.nanmax(nr.position_error):.1e} mm",
                 f"median {np.median(nr.iterations):.0f} iterations"))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        wall, nr = timed(lambda: pcc_ik_nr(tip, tangent, robot=robot))
    rows.append(("**PCC-NR** position + tangent", n, wall, f"{nr.converged.mean():.1%} conv.",
                 f"median {np.median(nr.iterations):.0f} iterations"))
    k = min(args.seq_frames, n)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        wall, nr = timed(lambda: pcc_ik_nr(tip[:k], robot=robot, warm_start="sequential"))
    rows.append(("PCC-NR position, sequential warm start (per-frame loop)", k, wall,
                 f"{nr.converged.mean():.1%} conv.",
                 f"median {np.median(nr.iterations):.0f} iterations"))
    wall, _ = timed(lambda: pcc_fk(q, robot), repeat=3)
    rows.append(("arc FKM (`pcc_fk`)", n, wall, "", ""))

    print("| step | frames | wall (s) | per sample (us) | result | note |")
    print("|---|---:|---:|---:|---|---|")
    for name, frames, w, res, note in rows:
        print(f"| {name} | {frames} | {w:.3f} | {1e6 * w / frames:.1f} | {res} | {note} |")


if __name__ == "__main__":
    main()
