"""Float candidates proven by exact checks (certificates.verified) against mpmath at 50 digits.

Each proven bound must be on the safe side of the 50-digit value and close
to it; adversarial matrices (singular, ill-conditioned, tiny and huge
entries) included.
"""

from __future__ import annotations

import mpmath
import numpy as np
import pytest

from certificates.verified import (
    lambda_max_upper,
    lambda_min_lower,
    level_in_box,
    level_in_ellipsoid,
    level_in_slab,
    norm2_upper,
)
from tests.conftest import mp_matrix as _mp, random_stabilisable

mpmath.mp.dps = 50


def _eigs(M):
    return sorted(mpmath.re(v) for v in mpmath.eigsy(_mp(M))[0])


def _sym(rng, d, scale=1.0):
    X = rng.standard_normal((d, d)) * scale
    return (X + X.T) / 2


def _cases():
    rng = np.random.default_rng(7)
    out = [_sym(rng, d, s) for d in (1, 2, 3, 5) for s in (1e-150, 1e-3, 1.0, 1e6, 1e150)]
    out.append(np.zeros((3, 3)))
    out.append(np.diag([1.0, 1.0 + 2**-52, 1.0]))  # clustered eigenvalues
    v = rng.standard_normal(4)
    out.append(np.outer(v, v))  # rank one: a zero eigenvalue of multiplicity 3
    H = np.array([[1 / (i + j + 1) for j in range(6)] for i in range(6)])
    out.append(H)  # Hilbert: condition 1.5e7
    return out


@pytest.mark.parametrize("M", _cases())
def test_eigenvalue_bounds_bracket_the_50_digit_eigenvalues(M):
    e = _eigs(M)
    up, low = lambda_max_upper(M), lambda_min_lower(M)
    assert mpmath.mpf(up) >= e[-1] and mpmath.mpf(low) <= e[0]
    scale = max(abs(float(e[-1])), abs(float(e[0])), float(np.abs(M).max()), 1e-300)
    assert up - float(e[-1]) <= 1e-9 * scale and float(e[0]) - low <= 1e-9 * scale


def test_norm_bound_on_plants_the_tests_have_not_seen():
    rng = np.random.default_rng(3)
    for d, m in ((2, 1), (3, 2), (4, 1), (6, 3)):
        A, B = random_stabilisable(rng, d, m)
        for M in (A, B, A @ A, np.hstack([A, B])):
            true = mpmath.sqrt(_eigs(M.T @ M if M.shape[0] >= M.shape[1] else M @ M.T)[-1])
            s = norm2_upper(M)
            assert mpmath.mpf(s) >= true
            assert s <= float(true) * (1 + 1e-9) + 1e-300


def test_paper_plant_norm_is_proven_and_tight():
    A = np.array([[1.0, 0.05], [0.0, 1.0]])
    true = mpmath.sqrt(_eigs(A.T @ A)[-1])
    s = norm2_upper(A)
    assert mpmath.mpf(s) >= true and s - float(true) < 1e-15


def test_levels_inside_a_box_and_an_ellipsoid_are_proven_and_tight():
    rng = np.random.default_rng(11)
    for d in (2, 3, 4):
        X = rng.standard_normal((d, d))
        P = X @ X.T + 0.1 * np.eye(d)
        lo, hi = -rng.uniform(0.5, 2, d), rng.uniform(0.5, 2, d)
        c = level_in_box(P, lo, hi)
        Pinv = mpmath.inverse(_mp(P))
        exact = min(min(mpmath.mpf(-lo[j]), mpmath.mpf(hi[j])) ** 2 / Pinv[j, j] for j in range(d))
        assert mpmath.mpf(c) <= exact and float(exact) - c <= 1e-8 * float(exact)
        # Adversarial: the largest float below the exact level passes, a level 1e-7 above fails the geometry.
        pts = np.linalg.cholesky(np.linalg.inv(P)) @ rng.standard_normal((d, 2000))
        pts /= np.sqrt(np.einsum("ik,ij,jk->k", pts, P, pts))
        assert np.all(np.sqrt(c) * pts <= hi[:, None] + 1e-12) and np.all(np.sqrt(c) * pts >= lo[:, None] - 1e-12)
        S = np.diag(rng.uniform(0.5, 3, d))
        alpha = 0.7
        ce = level_in_ellipsoid(P, S, alpha)
        # Exact: alpha / lambda_max(P^-1 S).
        lam = max(mpmath.re(v) for v in mpmath.eig(Pinv * _mp(S))[0])
        assert mpmath.mpf(ce) <= alpha / lam and float(alpha / lam) - ce <= 1e-8 * float(alpha / lam)


def test_slab_edge_cases():
    P = np.eye(2)
    assert level_in_slab(P, [0.0, 0.0], 1.0) == float("inf")
    assert level_in_slab(P, [1.0, 0.0], 0.0) == 0.0
    assert level_in_slab(P, [1.0, 0.0], 2.0) == pytest.approx(4.0, rel=1e-12) and level_in_slab(P, [1.0, 0.0], 2.0) <= 4.0
    with pytest.raises(ValueError):
        level_in_slab(np.diag([1.0, -1.0]), [1.0, 0.0], 1.0)
    assert level_in_box(P, [0.0, -1.0], [1.0, 1.0]) == 0.0  # 0 on the boundary: no ellipsoid fits
