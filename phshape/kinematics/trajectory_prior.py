"""The smoothness prior of the trajectory PH-FKM and the rule that sets its weight (issue 16).

Why
---
The ``-traj`` PH-FKM methods solve all frames of a take at once: the tips minimise

    sum_f |r_f(p_f)|^2 / noise^2  +  sum_f |a_f|^2 / accel^2,

``r_f`` the length residuals of frame ``f``, ``a_f`` the finite-difference tip acceleration
(:func:`acceleration_operator`), ``noise`` the potentiometer noise (mm) and ``accel`` the tip
acceleration scale (mm/s^2) of a white-noise-acceleration prior. A fixed ``accel`` suits one speed
of motion only: 2000 mm/s^2 (0.2 g) gives 3.2 mm on the bundled 2.5 s trajectory, but the same
path driven in 1 s (accelerations 6x larger) is smoothed flat, 16.4 mm, worse than no prior
(6.0 mm; measured on ``phshape simulate --frames 120 --seed 7``).

The rule
--------
``accel`` is chosen per take by **type-II maximum likelihood** (the evidence, as for smoothing
splines and Kalman smoothers): on the problem linearised at the per-frame solutions ``p0``
(``r ~ f0 + J dp``), the Gaussian model has the log evidence, up to a constant that does not
depend on ``accel``,

    log Z(accel) = -1/2 [chi2(p_hat) + |A p_hat|^2 / accel^2] - 1/2 log det H
                   - rank(A) log accel,

``p_hat`` the posterior mode, ``H = J^T J / noise^2 + A^T A / accel^2`` its precision and
``A`` the acceleration operator (its null space, the trajectories linear in time, is not
penalised; ``rank(A) = 3 (n - 2)``). ``H`` is banded (bandwidth 8), so each value costs one
banded Cholesky factorisation. ``accel`` is the best of the grid ``ACCEL_GRID`` (3.9 mm/s^2 to
about 2.9e6 mm/s^2, factor sqrt 2 apart). The grid reaches that low for slow or long takes: the
bundled path driven 13 times slower (``phshape simulate --frames 4000 --seed 90``) wants
62.5 mm/s^2; a grid starting at 250 mm/s^2 cut the rule off there (1.85 mm mean tip error against
1.80 mm at the evidence's maximum). Only ``noise`` is stated (the CBHA's potentiometers,
0.2 mm); nothing is fitted to a tracked tip. The rule is equivariant in time: the same frames
played twice as fast choose exactly four grid steps (a factor 4) more.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.linalg import cho_solve_banded, cholesky_banded

__all__ = ["ACCEL_GRID", "AccelChoice", "acceleration_operator", "choose_accel", "log_evidence"]

#: Tip acceleration scales (mm/s^2) the evidence rule chooses from: 250 / 64 to 250 * 2^13.5.
ACCEL_GRID = 250.0 * 2.0 ** (np.arange(-12, 28) / 2.0)
_BANDS = 8  # upper bandwidth of H: three coordinates, frames f-2 .. f+2


def acceleration_operator(time: np.ndarray) -> sp.csr_matrix:
    """Sparse ``A`` (3 (n-2), 3 n) with ``(A p)_f`` the tip acceleration (mm/s^2) at frame f.

    Non-uniform steps: ``a_f = 2 ((p_{f+1} - p_f)/dt2 - (p_f - p_{f-1})/dt1) / (dt1 + dt2)``;
    ``p`` is the (n, 3) tip array raveled (x, y, z per frame).
    """
    n = time.size
    dt1, dt2 = np.diff(time)[:-1], np.diff(time)[1:]
    c_prev = 2.0 / (dt1 * (dt1 + dt2))
    c_next = 2.0 / (dt2 * (dt1 + dt2))
    c_mid = -(c_prev + c_next)
    rows = np.repeat(np.arange(n - 2), 3)
    cols = (np.arange(n - 2)[:, None] + np.arange(3)[None, :]).ravel()
    vals = np.stack([c_prev, c_mid, c_next], axis=1).ravel()
    a1 = sp.csr_matrix((vals, (rows, cols)), shape=(n - 2, n))
    return sp.kron(a1, sp.identity(3), format="csr")


@dataclass(frozen=True)
class AccelChoice:
    """The evidence rule's choice for one take."""

    accel_mm_s2: float       # the chosen scale
    grid: np.ndarray         # ACCEL_GRID
    log_evidence: np.ndarray  # log Z on the grid (up to one constant)

    @property
    def at_edge(self) -> bool:
        """The maximum lies at an end of the grid (the take may want a scale outside it)."""
        k = int(np.argmax(self.log_evidence))
        return k in (0, self.grid.size - 1)


def _banded(h: sp.spmatrix) -> np.ndarray:
    """Upper banded storage of the symmetric matrix ``h`` for ``cholesky_banded``."""
    h = h.tocsr()
    ab = np.zeros((_BANDS + 1, h.shape[0]))
    for k in range(_BANDS + 1):
        ab[_BANDS - k, k:] = h.diagonal(k)
    return ab


def log_evidence(jac, f0, p0, time, noise_mm: float, accel_mm_s2) -> np.ndarray:
    """``log Z`` of the module docstring for each scale in ``accel_mm_s2``.

    Parameters
    ----------
    jac : ndarray, shape (n, m, 3)
        Length Jacobian of each frame at ``p0`` (mm/mm).
    f0 : ndarray, shape (n, m)
        Model minus measured lengths at ``p0`` (mm).
    p0 : ndarray, shape (n, 3)
        Per-frame tips (mm), in time order.
    time : ndarray, shape (n,)
        Seconds, strictly increasing; ``n >= 3``.
    noise_mm : float
    accel_mm_s2 : float or array_like
    """
    acc = acceleration_operator(np.asarray(time, dtype=float))
    g = (acc.T @ acc).tocsr()
    jtj = np.einsum("kmi,kmj->kij", jac, jac) / noise_mm**2
    jtf = (np.einsum("kmi,km->ki", jac, f0) / noise_mm**2).ravel()
    blocks = sp.block_diag(list(jtj), format="csr")
    p = np.asarray(p0, dtype=float).ravel()
    gp = g @ p
    rank = acc.shape[0]
    out = []
    for a in np.atleast_1d(np.asarray(accel_mm_s2, dtype=float)):
        w2 = 1.0 / a**2
        c = cholesky_banded(_banded(blocks + w2 * g), lower=False)
        dp = cho_solve_banded((c, False), -(jtf + w2 * gp))
        r = f0 + np.einsum("kmi,ki->km", jac, dp.reshape(-1, 3))
        ph = p + dp
        chi2 = float(np.sum(r**2)) / noise_mm**2
        penalty = w2 * float(ph @ (g @ ph))
        logdet = 2.0 * float(np.sum(np.log(c[_BANDS])))
        out.append(-0.5 * (chi2 + penalty) - 0.5 * logdet - rank * np.log(a))
    return np.asarray(out)


def choose_accel(jac, f0, p0, time, noise_mm: float) -> AccelChoice:
    """The scale of ``ACCEL_GRID`` with the largest evidence (module docstring)."""
    ev = log_evidence(jac, f0, p0, time, noise_mm, ACCEL_GRID)
    ev = np.where(np.isfinite(ev), ev, -np.inf)
    return AccelChoice(float(ACCEL_GRID[int(np.argmax(ev))]), ACCEL_GRID, ev)
