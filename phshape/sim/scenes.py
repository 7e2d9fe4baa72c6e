"""Input scenes: sequences of the actuator inputs, ``(n_frames, sum_k M_k)``.

For the CBHA the six tube pressures (bar); for an N-section arm every section's M_k inputs, section
1's first (tube pressures in bar or tendon tensions in N, within the given range):
:func:`make_section_inputs`. With two sections of the same angles the sequences are the CBHA's.

- :func:`trajectory`: a smooth path (like the thesis's 102- and 50-point trajectories). Per
  section ``k`` the pressures are ``p_i = c_k(t) + a_k(t) cos(psi_i - theta_k(t))`` with
  ``0 <= c - a`` and ``c + a <= p_max``, so they stay in range without clipping. The section bends
  away from ``theta_k`` by an amount ~``a_k`` (a tendon section bends toward it);
  ``theta_2 - theta_1`` sweeps between 0 (both sections bend the same way, a C-shape) and pi
  (opposite ways, an S-shape); every further section adds its own such sweep to the previous one.
- :func:`workspace`: the thesis's ``4^6`` pressure grid (0, 0.5, 1, 1.5 bar per tube), or a seeded
  subsample of it kept in grid (sweep) order; for more inputs (``4^12`` for 3 x 4) a seeded
  sample of distinct grid points in grid order, drawn without listing the grid.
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
    """Smooth pressure path of the two CBHA sections; see the module docstring."""
    psi = np.asarray(tube_angles, dtype=float)
    return section_trajectory(n_frames, [psi, psi], pressure_range, seed)


def section_trajectory(n_frames: int, section_angles, value_range, seed: int = 0) -> np.ndarray:
    """Smooth input path of ``len(section_angles)`` sections; see the module docstring."""
    rng = np.random.default_rng(seed)
    lo, hi = value_range
    span = hi - lo
    t = np.linspace(0.0, 1.0, n_frames)
    theta1 = rng.uniform(0, 2 * np.pi) + 2 * np.pi * rng.uniform(0.8, 1.6) * t \
        + 0.8 * (_smooth01(t, rng) - 0.5)
    thetas = [theta1]
    for _ in range(1, len(section_angles)):
        thetas.append(thetas[-1] + np.pi * _smooth01(t, rng, max_cycles=2.0))
    out = []
    for theta, psi in zip(thetas, section_angles, strict=True):
        psi = np.asarray(psi, dtype=float)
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


def grid_sample(n_frames: int, n_inputs: int, value_range, seed: int = 0,
                levels: int = 4) -> np.ndarray:
    """``levels^n_inputs`` grid points in grid order: all if few enough, else a seeded sample.

    Up to ``2^20`` points the grid is listed (:func:`workspace`'s result); beyond, distinct
    grid indices are drawn at random and decoded, without listing the grid.
    """
    size = levels ** n_inputs
    if size <= 2 ** 20:
        lo, hi = value_range
        values = np.linspace(lo, hi, levels)
        grid = np.array(list(itertools.product(values, repeat=n_inputs)))
        if n_frames >= grid.shape[0]:
            return grid
        rng = np.random.default_rng(seed)
        return grid[np.sort(rng.choice(grid.shape[0], size=n_frames, replace=False))]
    rng = np.random.default_rng(seed)
    picked: set[int] = set()
    while len(picked) < n_frames:
        picked.update(int(v) for v in rng.integers(0, size, size=n_frames - len(picked)))
    idx = np.array(sorted(picked), dtype=np.int64)
    digits = (idx[:, None] // levels ** np.arange(n_inputs - 1, -1, -1)[None]) % levels
    lo, hi = value_range
    return np.linspace(lo, hi, levels)[digits]


def make_section_inputs(mode: str, n_frames: int, section_angles, value_range,
                        seed: int = 0) -> np.ndarray:
    """Inputs of an N-section arm (``section_angles``: one array per section, rad).

    Two sections with the same angles give exactly :func:`make_inputs`'s (CBHA) sequences.
    """
    n_inputs = sum(len(a) for a in section_angles)
    if mode == "trajectory":
        return section_trajectory(n_frames, section_angles, value_range, seed)
    if mode == "workspace":
        return grid_sample(n_frames, n_inputs, value_range, seed)
    if mode == "random":
        lo, hi = value_range
        return np.random.default_rng(seed).uniform(lo, hi, size=(n_frames, n_inputs))
    raise ValueError(f"unknown mode {mode!r}; valid modes are {', '.join(MODES)}")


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
