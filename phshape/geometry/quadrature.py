"""Gauss-Legendre quadrature on [0, 1] (cached nodes and weights)."""

from __future__ import annotations

from functools import lru_cache

import numpy as np

__all__ = ["gauss_legendre"]


@lru_cache(maxsize=32)
def _gl(n: int) -> tuple[np.ndarray, np.ndarray]:
    x, w = np.polynomial.legendre.leggauss(n)
    t = 0.5 * (x + 1.0)
    w = 0.5 * w
    t.setflags(write=False)
    w.setflags(write=False)
    return t, w


def gauss_legendre(n: int = 64) -> tuple[np.ndarray, np.ndarray]:
    """Nodes and weights of the ``n``-point Gauss-Legendre rule on [0, 1].

    Returns
    -------
    t, w : ndarray, shape (n,)
        Read-only; ``sum(w * f(t))`` integrates polynomials of degree ``2n - 1`` exactly.
    """
    return _gl(int(n))
