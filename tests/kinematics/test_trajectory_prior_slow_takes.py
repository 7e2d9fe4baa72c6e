"""The evidence rule is not cut off on slow or long takes (kinematics/trajectory_prior).

Found on a fresh take: `phshape simulate --frames 4000 --seed 90` (the bundled path driven about
13 times slower) chose 250 mm/s^2, the lowest value of the grid, where the evidence was still
rising; with the grid extended downwards it chooses 62.5 mm/s^2 (tip error 1.85 -> 1.80 mm).
Oracle: a path drawn from the white-noise-acceleration prior itself with a known small scale, and
the rule's time-scaling symmetry (the same frames played 8x slower choose 12 grid steps less).
"""

from __future__ import annotations

import numpy as np
import pytest
from support.wna_process import wna_problem

from phshape.kinematics.trajectory_prior import ACCEL_GRID, choose_accel


def _problem(n, accel, noise, seed, dt=1 / 120):
    return wna_problem(n, accel, noise, seed, dt, start_mm=0.01)[:4]


@pytest.mark.parametrize("accel", [30.0, 120.0])
def test_a_slow_process_is_recovered_inside_the_grid(accel):
    jac, f0, p0, time = _problem(3000, accel, 0.2, seed=int(accel))
    choice = choose_accel(jac, f0, p0, time, 0.2)
    assert not choice.at_edge, choice.accel_mm_s2
    assert accel / 2 <= choice.accel_mm_s2 <= 2 * accel, choice.accel_mm_s2


def test_the_same_frames_played_eight_times_slower_choose_twelve_grid_steps_less():
    jac, f0, p0, time = _problem(400, 4000.0, 0.2, seed=5)
    fast = choose_accel(jac, f0, p0, time, 0.2)
    slow = choose_accel(jac, f0, p0, time * 8, 0.2)
    k = int(np.argmax(fast.log_evidence))
    assert fast.accel_mm_s2 == ACCEL_GRID[k] and 4000.0 / 2 <= fast.accel_mm_s2 <= 2 * 4000.0
    assert slow.accel_mm_s2 == ACCEL_GRID[k - 12]
