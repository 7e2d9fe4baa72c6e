"""Kinematics speed benchmark (issue 7): PH-IKM on 6,314 CBHA-like frames, PH-FKM and PCC-NR.

Run ``OPENBLAS_NUM_THREADS=1 python benchmarks/kinematics.py [--frames 6314] [--fk-frames 300]
[--seq-frames 200] [--before REV] [--repeat 3] [--stages]``; prints a markdown table.
``--stages`` prints instead the PH-FKM's per-stage CPU times (``ph``, ``ph6``, ``ph-traj``,
``ph6-traj`` on the ``--fk-frames`` frames, best of ``--repeat`` runs): the start (descent to
the CC basin's minimum), the trial tips (tracked angles and lengths), the analytic Jacobians,
the global angle search (``ph_ik``: the final check), the trajectory smoother's sparse solves,
and the rest. ``--before REV``
exports the git revision REV to a temporary folder and runs *its* copy of this script there
first, then this tree's, one after the other in one run (each in its own process, one BLAS
thread), and prints both tables: before and after on the same machine load. The last column
(this script's rows only) is the CPU time per sample, the best of the repeats (the PH-FKM rows
take the best of three calls; the wall times on a shared machine are noisier). The frames are a smooth synthetic CBHA trajectory: six tube lengths
moving on sinusoids (±25 mm per section) through the two-section PCC model, giving tip positions
and tangents in the base frame; the thesis's target is 0.27 ms per sample for PH-IKM (NR: 233 ms).
"""

from __future__ import annotations

import argparse
import inspect
import os
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

from phshape.curves import get_family
from phshape.kinematics import (
    RobotGeometry,
    pcc_fk,
    pcc_ik_fit,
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


CPU: list[float] = []  # CPU time of every timed() call, in row order (one call per row)


def timed(fn, repeat=1):
    """Best wall time of ``repeat`` calls and the last result; the best CPU time goes to CPU."""
    best, cpu, out = np.inf, np.inf, None
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        best = min(best, time.perf_counter() - t0)
        cpu = min(cpu, time.process_time() - c0)
    CPU.append(cpu)
    return best, out


ROOT = Path(__file__).resolve().parents[1]


def run_tree(tree: Path, argv: list[str], script: Path | None = None) -> str:
    """Output of ``tree``'s copy of this script (or of ``script``), run with ``tree`` first on
    the import path."""
    env = {**os.environ, "PYTHONPATH": str(tree), "OPENBLAS_NUM_THREADS": "1"}
    script = tree / "benchmarks" / "kinematics.py" if script is None else script
    out = subprocess.run([sys.executable, str(script), *argv],
                         env=env, check=True, capture_output=True, text=True, cwd=tree)
    return out.stdout


def compare_stages(rev: str, argv: list[str]) -> None:
    """``--stages`` of this script on git revision ``rev``'s package, then on this tree's."""
    with tempfile.TemporaryDirectory() as tmp:
        archive = subprocess.run(["git", "-C", str(ROOT), "archive", rev], check=True,
                                 capture_output=True).stdout
        subprocess.run(["tar", "-x", "-C", tmp], input=archive, check=True)
        before = run_tree(Path(tmp), argv, Path(__file__).resolve())
    after = run_tree(ROOT, argv, Path(__file__).resolve())
    print(f"### before ({rev})\n\n{before}\n### after (this tree)\n\n{after}")


def best_rows(outputs: list[str]) -> list[str]:
    """Per table row (step name), the row of the run with the smallest wall time."""
    best: dict[str, tuple[float, str]] = {}
    for text in outputs:
        for line in text.splitlines():
            cells = [c.strip() for c in line.strip().strip("|").split("|")]
            if len(cells) < 4 or cells[0] in ("step", "---"):
                continue
            try:
                wall = float(cells[2])
            except ValueError:
                continue
            if cells[0] not in best or wall < best[cells[0]][0]:
                best[cells[0]] = (wall, line)
    return [line for _, line in best.values()]


def compare(rev: str, argv: list[str], rounds: int) -> None:
    """Before (git revision ``rev``) and after (this tree), alternating, in one run."""
    head = ["| step | frames | wall (s) | per sample (us) | result | note |",
            "|---|---:|---:|---:|---|---|"]
    wide = ["| step | frames | wall (s) | per sample (us) | result | note | CPU per sample (us) |",
            "|---|---:|---:|---:|---|---|---:|"]
    with tempfile.TemporaryDirectory() as tmp:
        archive = subprocess.run(["git", "-C", str(ROOT), "archive", rev], check=True,
                                 capture_output=True).stdout
        subprocess.run(["tar", "-x", "-C", tmp], input=archive, check=True)
        runs: dict[str, list[str]] = {"before": [], "after": []}
        for _ in range(rounds):
            runs["before"].append(run_tree(Path(tmp), argv))
            runs["after"].append(run_tree(ROOT, argv))
    for label, name in (("before", f"before ({rev})"), ("after", "after (this tree)")):
        print(f"### {name}: best of {rounds} runs per row\n")
        rows = best_rows(runs[label])
        cols = wide if rows and rows[0].count("|") == wide[0].count("|") else head
        print("\n".join(cols + rows) + "\n")


# --------------------------------------------------------------------------------------------
# Per-stage timers of the PH-FKM (--stages)
# --------------------------------------------------------------------------------------------

# the stages are methods of the PH-FKM's internal length model (benchmark instrumentation only)
STAGES = {"descend": "start (descent from the CC angles)", "angles": "trial tips (tracked)",
          "jacobian": "analytic Jacobians", "evaluate": "global angle search (`ph_ik`)"}


def stage_times(fn, n_frames: int, repeat: int):
    """CPU time (us per sample) and evaluations per sample of each stage of ``fn()``, and the
    total; the best of ``repeat`` runs (by total)."""
    # instrumentation, --stages only
    from phshape.kinematics import ph_forward_model  # noqa: PLC0415

    model = ph_forward_model.LengthModel
    acc: dict[str, list[float]] = {}
    # an older revision may not have every stage (then it is part of "rest")
    originals = {name: getattr(model, name) for name in STAGES if hasattr(model, name)}

    def timed_method(name, method):
        def run(self, idx, *args, **kwargs):
            depth[0] += 1
            t0 = time.process_time()
            try:
                return method(self, idx, *args, **kwargs)
            finally:
                depth[0] -= 1
                if depth[0] == 0:  # nested stages count once, in the outer one
                    acc[name][0] += time.process_time() - t0
                    acc[name][1] += len(idx)
        return run

    depth = [0]
    best = None
    try:
        for name, method in originals.items():
            setattr(model, name, timed_method(name, method))
        for _ in range(repeat):
            acc.clear()
            acc.update({name: [0.0, 0] for name in originals})
            t0 = time.process_time()
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                fn()
            total = time.process_time() - t0
            if best is None or total < best[0]:
                best = (total, {k: tuple(v) for k, v in acc.items()})
    finally:
        for name, method in originals.items():
            setattr(model, name, method)
    total, parts = best
    rows = [(STAGES[k], 1e6 * t / n_frames, c / n_frames) for k, (t, c) in parts.items()]
    rest = total - sum(t for t, _ in parts.values())
    rows.append(("rest (steps, line search, smoother, SVD, setup)", 1e6 * rest / n_frames, None))
    return 1e6 * total / n_frames, rows


def ph_forward_file() -> str:
    from phshape.kinematics import ph_forward  # noqa: PLC0415 (instrumentation, --stages only)

    return ph_forward.__file__


def print_stages(args) -> None:
    robot = RobotGeometry()
    n = args.frames
    _, tip, tangent = trajectory(n, robot)
    m = min(args.fk_frames, n)
    sel = np.linspace(0, n - 1, m).astype(int)
    base = np.zeros((m, 3))
    bt = np.tile([0.0, 0.0, 1.0], (m, 1))
    ik = ph_ik(base, bt, tip[sel], tangent[sel], robot)
    total, s1, tg = ik.total, ik.section1, tangent[sel]
    t_s = sel / 120.0
    runs = {
        "ph": lambda: ph_fk(total, tg, robot, section1=s1),
        "ph6": lambda: ph_fk(total, tg, robot, section1=s1, lengths="six"),
        "ph-traj": lambda: ph_fk(total, tg, robot, section1=s1, trajectory=True, time=t_s),
        "ph6-traj": lambda: ph_fk(total, tg, robot, section1=s1, lengths="six",
                                  trajectory=True, time=t_s),
    }
    print(f"`phshape` from {Path(ph_forward_file()).parents[2]}\n")
    print(f"PH-FKM stages, {m} frames of the benchmark trajectory (exact lengths, arc-FKM start),"
          f" CPU time, best of {args.repeat} runs\n")
    print("| method | stage | per sample (us CPU) | evaluations per sample | us per evaluation |")
    print("|---|---|---:|---:|---:|")
    for label, fn in runs.items():
        tot, rows = stage_times(fn, m, max(1, args.repeat))
        for name, us, per in rows:
            each = "" if not per else f"{us / per:.1f}"
            cnt = "" if per is None else f"{per:.2f}"
            print(f"| {label} | {name} | {us:.1f} | {cnt} | {each} |")
        print(f"| {label} | **total** | **{tot:.1f}** | | |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=6314)
    ap.add_argument("--fk-frames", type=int, default=300)
    ap.add_argument("--seq-frames", type=int, default=200)
    ap.add_argument("--repeat", type=int, default=3,
                    help="with --before: rounds (before, after alternating); best per row")
    ap.add_argument("--before", default=None, help="git revision to benchmark first")
    ap.add_argument("--stages", action="store_true", help="PH-FKM per-stage CPU times only")
    args = ap.parse_args()
    if args.stages and args.before:
        compare_stages(args.before, ["--stages", "--frames", str(args.frames), "--fk-frames",
                                     str(args.fk_frames), "--repeat", str(args.repeat)])
        return
    if args.stages:
        print_stages(args)
        return
    if args.before:
        argv = ["--frames", str(args.frames), "--fk-frames", str(args.fk_frames),
                "--seq-frames", str(args.seq_frames)]
        compare(args.before, argv, max(1, args.repeat))
        return
    rep = 3  # PH-FKM rows: best of three calls
    robot = RobotGeometry()
    n = args.frames
    q, tip, tangent = trajectory(n, robot)
    base = np.zeros((n, 3))
    bt = np.tile([0.0, 0.0, 1.0], (n, 1))
    rows = []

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
        wall, fk = timed(lambda: ph_fk(ik.total[sel], tangent[sel], robot), repeat=rep)
    err = np.nanmax(np.linalg.norm(fk.tip - tip[sel], axis=1))
    rows.append(("**PH-FKM** (`ph_fk`, CC initial guess)", m, wall,
                 f"{fk.converged.mean():.1%} conv., max tip err {err:.1e} mm",
                 f"median {np.median(fk.iterations):.0f} iterations"))
    if "section1" in inspect.signature(ph_fk).parameters:
        s1 = ik.section1[sel]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            wall, fk = timed(lambda: ph_fk(ik.total[sel], tangent[sel], robot, section1=s1),
                             repeat=rep)
        err = np.nanmax(np.linalg.norm(fk.tip - tip[sel], axis=1))
        rows.append(("**PH-FKM** `ph` (arc-FKM initial guess from l1..l3)", m, wall,
                     f"{fk.converged.mean():.1%} conv., max tip err {err:.1e} mm",
                     f"median {np.median(fk.iterations):.0f} iterations"))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            wall, fk = timed(lambda: ph_fk(ik.total[sel], tangent[sel], robot, section1=s1,
                                           lengths="six"), repeat=rep)
        rows.append(("PH-FKM `ph6` (six lengths, least squares)", m, wall,
                     f"median cond_sv_min {np.nanmedian(fk.cond_sv_min):.3f} mm/mm",
                     f"median {np.median(fk.iterations):.0f} iterations"))
        if "trajectory" in inspect.signature(ph_fk).parameters:
            t_s = sel / 120.0  # the frames as a 120 Hz time series (for the prior's weight)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                wall, fk = timed(lambda: ph_fk(ik.total[sel], tangent[sel], robot, section1=s1,
                                               trajectory=True, time=t_s), repeat=rep)
            err = np.nanmean(np.linalg.norm(fk.tip - tip[sel], axis=1))
            rows.append(("PH-FKM `ph-traj` (trajectory prior, exact lengths)", m, wall,
                         f"mean tip err {err:.1e} mm", "per-frame solve + 3 joint steps"))
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                wall, fk = timed(lambda: ph_fk(ik.total[sel], tangent[sel], robot, section1=s1,
                                               lengths="six", trajectory=True, time=t_s),
                                 repeat=rep)
            err = np.nanmean(np.linalg.norm(fk.tip - tip[sel], axis=1))
            rows.append(("PH-FKM `ph6-traj` (six lengths, trajectory prior, exact lengths)", m,
                         wall, f"mean tip err {err:.1e} mm", "per-frame solve + 3 joint steps"))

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
    junction = pcc_fk(q, robot)[2]
    wall, fit = timed(lambda: pcc_ik_fit(tip, tangent, junction[:, None, :], arm=robot))
    six = np.concatenate([fit.lengths[:, :3], fit.lengths[:, 3:] - fit.lengths[:, :3]], axis=1)
    rows.append(("**PCC-NR fit** tip + tangent + junction (`pcc_ik_fit`, issue 25)", n, wall,
                 f"{fit.converged.mean():.1%} conv., max abs q err {np.nanmax(np.abs(six - q)):.1e}"
                 " mm", f"median {np.median(fit.iterations):.0f} iterations"))
    k = min(args.seq_frames, n)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        wall, nr = timed(lambda: pcc_ik_nr(tip[:k], robot=robot, warm_start="sequential"))
    rows.append(("PCC-NR position, sequential warm start (per-frame loop)", k, wall,
                 f"{nr.converged.mean():.1%} conv.",
                 f"median {np.median(nr.iterations):.0f} iterations"))
    wall, _ = timed(lambda: pcc_fk(q, robot), repeat=3)
    rows.append(("arc FKM (`pcc_fk`)", n, wall, "", ""))

    print("| step | frames | wall (s) | per sample (us) | result | note | CPU per sample (us) |")
    print("|---|---:|---:|---:|---|---|---:|")
    for (name, frames, w, res, note), cpu in zip(rows, CPU, strict=True):
        print(f"| {name} | {frames} | {w:.3f} | {1e6 * w / frames:.1f} | {res} | {note} "
              f"| {1e6 * cpu / frames:.1f} |")


if __name__ == "__main__":
    main()
