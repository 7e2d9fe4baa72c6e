"""The evidence rule for the trajectory PH-FKM's acceleration scale (kinematics/trajectory_prior).

Oracles: the Gaussian marginal likelihood written directly, N(y; 0, J Q^-1 J^T + noise^2 I) with
a proper prior (dense linear algebra, no posterior mode, no banded Cholesky); a process drawn
from the prior itself with a known scale; and the time-scaling symmetry of the rule.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg
from support.wna_process import wna_problem

from phshape.kinematics.trajectory_prior import (
    ACCEL_GRID,
    acceleration_operator,
    choose_accel,
    log_evidence,
)


def _problem(n, accel, noise, seed, dt=1 / 120):
    return wna_problem(n, accel, noise, seed, dt)


def test_the_operator_is_the_second_derivative_of_a_quadratic_path():
    t = np.cumsum(np.r_[0.0, np.random.default_rng(1).uniform(0.005, 0.02, 19)])
    p = np.stack([3 * t**2 + 2 * t, -0.5 * t**2, 7 + 0 * t], axis=1)
    a = (acceleration_operator(t) @ p.ravel()).reshape(-1, 3)
    assert np.allclose(a, [[6.0, -1.0, 0.0]] * 18, atol=1e-9)


def test_log_evidence_equals_the_marginal_likelihood_written_directly():
    n, noise = 10, 0.2
    jac, f0, p0, time, _ = _problem(n, 2000.0, noise, seed=3)
    scales = np.array([500.0, 2000.0, 8000.0, 32000.0])
    ours = log_evidence(jac, f0, p0, time, noise, scales)
    # dense oracle, no posterior mode and no banded Cholesky: y = J p0 (the linearised data),
    # p = N c + B u with N the null space of A (paths linear in time, flat prior on c) and B its
    # orthonormal complement (u ~ N(0, (B^T A^T A B / a^2)^-1)); c and u integrated out exactly
    acc = acceleration_operator(time).toarray()
    null = scipy.linalg.null_space(acc)
    comp = scipy.linalg.orth(acc.T)
    assert null.shape[1] == 6 and comp.shape[1] == 3 * (n - 2)
    jd = scipy.linalg.block_diag(*jac)
    y = jd @ p0.ravel()
    ref = []
    for a in scales:
        prec_u = comp.T @ acc.T @ acc @ comp / a**2
        cov = jd @ comp @ np.linalg.solve(prec_u, comp.T @ jd.T) + noise**2 * np.eye(3 * n)
        ci_y = np.linalg.solve(cov, y)
        jn = jd @ null
        m = jn.T @ np.linalg.solve(cov, jn)
        quad = y @ ci_y - (jn.T @ ci_y) @ np.linalg.solve(m, jn.T @ ci_y)
        # |Q|_+^(1/2) of the prior is det(prec_u)^(1/2): it is inside N(u); the flat c adds |m|
        ref.append(-0.5 * quad - 0.5 * np.linalg.slogdet(cov)[1] - 0.5 * np.linalg.slogdet(m)[1])
    ref = np.array(ref)
    # both are defined up to one constant (2 pi, the flat prior's scale): compare differences
    assert np.allclose(ours - ours[0], ref - ref[0], rtol=1e-9, atol=1e-8)


@pytest.mark.parametrize("accel", [1000.0, 8000.0, 64000.0])
def test_the_rule_recovers_the_scale_of_a_process_drawn_from_the_prior(accel):
    jac, f0, p0, time, _ = _problem(3000, accel, 0.2, seed=int(accel))
    choice = choose_accel(jac, f0, p0, time, 0.2)
    assert not choice.at_edge
    assert accel / 2 <= choice.accel_mm_s2 <= 2 * accel, choice.accel_mm_s2


def test_the_same_frames_played_twice_as_fast_choose_four_times_the_scale():
    jac, f0, p0, time, _ = _problem(400, 4000.0, 0.2, seed=5)
    slow = choose_accel(jac, f0, p0, time, 0.2)
    fast = choose_accel(jac, f0, p0, time / 2, 0.2)
    k = int(np.argmax(slow.log_evidence))
    assert slow.accel_mm_s2 == ACCEL_GRID[k]
    assert fast.accel_mm_s2 == ACCEL_GRID[k + 4]
    assert np.allclose(fast.log_evidence[4:] - fast.log_evidence[4],
                       slow.log_evidence[:-4] - slow.log_evidence[0], atol=1e-6)
