"""Speed of the CBHA rod-equilibrium solver (goal: >= 20 equilibrium shapes per second).

Run: ``python benchmarks/simulate.py [--frames N]``. Prints one row per (mode, payload): the
wall time of :func:`phshape.sim.take.solve_shapes` (batched shooting, chunks of 64 frames),
shapes per second and Newton iterations; then the same for one frame at a time (no batching,
each frame warm-started from the previous one along the trajectory).
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if importlib.util.find_spec("phshape") is None:  # run from a checkout without `pip install -e .`
    sys.path.insert(0, str(ROOT))

from phshape.kinematics.actuation import SimulatorSettings  # noqa: E402
from phshape.kinematics.rod_statics import solve_equilibrium  # noqa: E402
from phshape.sim import scenes  # noqa: E402
from phshape.sim.take import solve_shapes  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=300)
    args = ap.parse_args()
    s = SimulatorSettings.from_toml(ROOT / "configs" / "cbha.toml")
    print(f"CPUs: {os.cpu_count()}, frames per run: {args.frames}")
    print(f"{'mode':<11} {'payload g':>9} {'frames':>6} {'seconds':>8} {'shapes/s':>9} "
          f"{'iters':>6} {'converged':>9}")
    for mode in scenes.MODES:
        p = scenes.make_inputs(mode, args.frames, s.tube_angles, s.pressure_range_bar, seed=1)
        for mass in (0.0, 350.0):
            t0 = time.perf_counter()
            eq = solve_shapes(s, p, mass)
            dt = time.perf_counter() - t0
            print(f"{mode:<11} {mass:>9.0f} {len(p):>6} {dt:>8.2f} {len(p) / dt:>9.1f} "
                  f"{eq.n_iter.mean():>6.2f} {eq.success.mean():>9.1%}")
    # One frame per solve, warm-started from the previous frame (no batching).
    n = min(60, args.frames)
    p = scenes.make_inputs("trajectory", n, s.tube_angles, s.pressure_range_bar, seed=1)
    stretch, bstar, stiff = s.rod_inputs(p)
    g = s.gravity_base
    t0 = time.perf_counter()
    m0, iters = None, []
    for i in range(n):
        eq = solve_equilibrium(s.rod, stretch[i:i + 1], bstar[i:i + 1], stiffening=stiff[i:i + 1],
                               tip_force=0.35 * g, gravity=g, m0_guess=m0,
                               step_mm=s.sample_step_mm)
        m0 = eq.base_moment
        iters.append(eq.n_iter[0])
    dt = time.perf_counter() - t0
    print(f"{'1-by-1 warm':<11} {350:>9.0f} {n:>6} {dt:>8.2f} {n / dt:>9.1f} "
          f"{np.mean(iters):>6.2f} {'':>9}")


if __name__ == "__main__":
    main()
