"""A tip path drawn from the white-noise-acceleration prior of the trajectory PH-FKM, with random
well-conditioned length Jacobians and per-frame exact solutions of noisy lengths (residual 0
there): the oracle of tests/kinematics/test_trajectory_prior*.py."""

from __future__ import annotations

import numpy as np


def wna_problem(n, accel, noise, seed, dt=1 / 120, start_mm=0.5):
    """``(jac, f0, p0, time, p)``: the path ``p`` (n, 3) has accelerations N(0, accel^2) per axis
    (mm/s^2); ``p0 = p + J^-1 noise`` are the per-frame solutions of lengths with noise
    N(0, noise^2), ``f0`` their residuals (zero)."""
    rng = np.random.default_rng(seed)
    time = np.arange(n) * dt
    # a_f ~ N(0, accel^2) per axis: integrate twice (the operator's second difference inverts it)
    a = rng.normal(0.0, accel, (n - 2, 3))
    p = np.zeros((n, 3))
    p[1] = rng.normal(0.0, 1.0, 3) * start_mm
    for f in range(n - 2):
        p[f + 2] = 2 * p[f + 1] - p[f] + a[f] * dt**2
    jac = rng.normal(0.0, 1.0, (n, 3, 3)) + 2 * np.eye(3)
    p0 = p + np.linalg.solve(jac, rng.normal(0.0, noise, (n, 3))[..., None])[..., 0]
    return jac, np.zeros((n, 3)), p0, time, p
