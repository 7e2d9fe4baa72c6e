"""Input scenes: sequences of the six tube pressures, ``(n_frames, 6)`` in bar.

- :func:`trajectory`: a smooth path (like the thesis's 102- and 50-point trajectories). Per
  section ``k`` the pressures are ``p_i = c_k(t) + a_k(t) cos(psi_i - theta_k(t))`` with
  ``0 <= c - a`` and ``c + a <= p_max``, so they stay in range without clipping. The section bends
  away from ``theta_k`` by an amount ~``a_k``; ``theta_2 - theta_1`` sweeps between 0 (both
  sections bend the same way, a C-shape) and pi (opposite ways, an S-shape).
- :func:`workspace`: the thesis's ``4^6`` pressure grid (0, 0.5, 1, 1.5 bar per tube), or a seeded
  subsample of it kept in grid (sweep) order.
- :func:`random`: independent uniform pressures.
"""

from __future__ import annotations

import itertools

import numpy as np

MODES = ("trajectory", "workspace", "random")
DEFAULT_FRAMES = {"trajectory": 300, "workspace": 668, "random": 100}


def _smooth01(t, rng, n_terms: int = 3, max_cycles: float = 2.5):
    """A smooth random function of ``t`` in [0, 1] with values in [0, 1]."""
    f = np.zeros_like(t)
    for _ in range(n_terms):
        cyc = rng.uniform(0.4, max_cycles)
        f += rng.uniform(0.5, 1.0) * np.sin(2 * np.pi * cyc * t + rng.uniform(0, 2 * np.pi))
    lo, hi = f.min(), f.max()
    return (f - lo) / (hi - lo) if hi > lo else np.full_like(t, 0.5)


def trajectory(n_frames: int, tube_angles, pressure_range, seed: int = 0) -> np.ndarray:
    """Smooth pressure path; see the module docstring."""
    rng = np.random.default_rng(seed)
    lo, hi = pressure_range
    span = hi - lo
    t = np.linspace(0.0, 1.0, n_frames)
    psi = np.asarray(tube_angles, dtype=float)
    theta1 = rng.uniform(0, 2 * np.pi) + 2 * np.pi * rng.uniform(0.8, 1.6) * t \
        + 0.8 * (_smooth01(t, rng) - 0.5)
    rel = np.pi * _smooth01(t, rng, max_cycles=2.0)
    thetas = [theta1, theta1 + rel]
    out = []
    for theta in thetas:
        a = 0.5 * span * (0.25 + 0.75 * _smooth01(t, rng))
        c = lo + a + (span - 2 * a) * _smooth01(t, rng)
        out.append(c[:, None] + a[:, None] * np.cos(psi[None, :] - theta[:, None]))
    return np.clip(np.concatenate(out, axis=1), lo, hi)


def workspace(n_frames: int, n_tubes: int, pressure_range, seed: int = 0, levels: int = 4) -> np.ndarray:
    """``levels^(2 n_tubes)`` grid (thesis: 4^6 = 4096 postures), or a sorted subsample of it."""
    lo, hi = pressure_range
    values = np.linspace(lo, hi, levels)
    grid = np.array(list(itertools.product(values, repeat=2 * n_tubes)))
    if n_frames >= grid.shape[0]:
        return grid
    rng = np.random.default_rng(seed)
    pick = np.sort(rng.choice(grid.shape[0], size=n_frames, replace=False))
    return grid[pick]


def random(n_frames: int, n_tubes: int, pressure_range, seed: int = 0) -> np.ndarray:
    """Independent uniform pressures in the range."""
    lo, hi = pressure_range
    return np.random.default_rng(seed).uniform(lo, hi, size=(n_frames, 2 * n_tubes))


def make_inputs(mode: str, n_frames: int, tube_angles, pressure_range, seed: int = 0) -> np.ndarray:
    """Dispatch on ``mode`` (one of :data:`MODES`)."""
    if mode == "trajectory":
        return trajectory(n_frames, tube_angles, pressure_range, seed)
    if mode == "workspace":
        return workspace(n_frames, len(tube_angles), pressure_range, seed)
    if mode == "random":
        return random(n_frames, len(tube_angles), pressure_range, seed)
    raise ValueError(f"unknown mode {mode!r}; valid modes are {', '.join(MODES)}")
