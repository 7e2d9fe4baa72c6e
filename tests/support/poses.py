"""CBHA-like poses for the curve tests (the same generator as benchmarks/curves.py)."""

from __future__ import annotations

import numpy as np


def cbha_poses(n: int, seed: int = 0, *, chord_scaled: bool = False):
    """Base at the origin with tangent +z; tip 120-220 mm away, its direction within about 45
    degrees and its tangent within 60 degrees of +z. ``chord_scaled``: both tangents scaled to
    the chord |Pf - Ps| (else unit tangents)."""
    rng = np.random.default_rng(seed)
    ang = np.arccos(rng.uniform(np.cos(np.pi / 3), 1.0, n))
    az = rng.uniform(0, 2 * np.pi, n)
    tt = np.stack([np.sin(ang) * np.cos(az), np.sin(ang) * np.sin(az), np.cos(ang)], axis=1)
    d = 0.5 * (tt + [0, 0, 1]) + 0.2 * rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    tip = d * rng.uniform(120, 220, n)[:, None]
    base_t = np.tile([0.0, 0.0, 1.0], (n, 1))
    if not chord_scaled:
        return np.zeros((n, 3)), base_t, tip, tt
    chord = np.linalg.norm(tip, axis=1, keepdims=True)
    return np.zeros((n, 3)), base_t * chord, tip, tt * chord
