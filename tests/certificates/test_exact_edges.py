"""Edge cases of certificates.exact, against independent exact computations.

Written for the mutation survivors listed in docs/MUTATION.md:
``rational_symmetric_part`` checked entry by entry against
``(Fraction(M[i, j]) + Fraction(M[j, i])) / 2``, matrix products with an empty
or one-row factor against a triple loop over Fractions, and the ``min_pivot``
that :func:`exact_psd` reports, against LDL^T pivots computed by hand.
"""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np
import pytest

from certificates.exact import exact_nsd, exact_psd, rational_matmul, rational_symmetric_part, to_rational

RNG = np.random.default_rng(20261219)


def ref_matmul(A, B):
    A, B = np.asarray(A), np.asarray(B)
    n, k = A.shape
    k2, p = B.shape
    assert k == k2
    out = np.empty((n, p), dtype=object)
    for i in range(n):
        for j in range(p):
            out[i, j] = sum((Fraction(A[i, t]) * Fraction(B[t, j]) for t in range(k)), Fraction(0))
    return out


def same(X, Y):
    X, Y = np.asarray(X), np.asarray(Y)
    return X.shape == Y.shape and all(X[idx] == Y[idx] and type(X[idx]) is Fraction for idx in np.ndindex(X.shape))


# ---------------------------------------------------------------------------
# rational_symmetric_part
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("n", [1, 2, 3, 5])
def test_symmetric_part_is_half_the_sum_exactly(n):
    for M in (RNG.standard_normal((n, n)), RNG.integers(-9, 10, (n, n)), RNG.standard_normal((n, n)) * 1e-300):
        S = rational_symmetric_part(M)
        ref = np.empty((n, n), dtype=object)
        for i in range(n):
            for j in range(n):
                ref[i, j] = (Fraction(M[i, j]) + Fraction(M[j, i])) / 2
        assert same(S, ref)


def test_symmetric_part_by_hand():
    M = np.array([[1, 2], [4, 3]])
    assert same(rational_symmetric_part(M), np.array([[Fraction(1), Fraction(3)], [Fraction(3), Fraction(3)]], dtype=object))
    # the diagonal is kept, a skew matrix has symmetric part 0, a symmetric one is its own
    K = np.array([[0.0, 0.1], [-0.1, 0.0]])
    assert all(v == 0 for v in rational_symmetric_part(K).ravel())
    Sy = np.array([[0.1, 0.2], [0.2, 0.3]])
    assert same(rational_symmetric_part(Sy), to_rational(Sy))
    # 0.1 + 0.2 in floats is not 0.3; the exact half-sum is (Fraction(0.1) + Fraction(0.2)) / 2
    N = np.array([[0.0, 0.1], [0.2, 0.0]])
    assert rational_symmetric_part(N)[0, 1] == (Fraction(0.1) + Fraction(0.2)) / 2 != Fraction((0.1 + 0.2) / 2)
    # its quadratic form is that of M
    x = [Fraction(3), Fraction(-7)]
    S = rational_symmetric_part(M)
    assert sum(x[i] * S[i, j] * x[j] for i in range(2) for j in range(2)) == \
        sum(x[i] * int(M[i, j]) * x[j] for i in range(2) for j in range(2))


@pytest.mark.parametrize("shape", [(1, 3), (3, 1), (2, 3), (3, 2), (3,), (2, 2, 2), (1, 2)])
def test_symmetric_part_rejects_non_square(shape):
    with pytest.raises(ValueError):
        rational_symmetric_part(np.ones(shape))


def test_symmetric_part_of_an_empty_matrix():
    assert rational_symmetric_part(np.zeros((0, 0))).shape == (0, 0)


# ---------------------------------------------------------------------------
# rational_matmul: empty and one-row factors
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("n, k, p", [(0, 3, 2), (0, 1, 4), (2, 0, 3), (3, 0, 1), (0, 0, 0), (2, 1, 3), (1, 1, 1),
                                     (1, 3, 1), (3, 1, 1), (1, 1, 3), (2, 3, 4)])
def test_matmul_shapes_and_values(n, k, p):
    A = RNG.standard_normal((n, k))
    B = RNG.standard_normal((k, p))
    C = rational_matmul(A, B)
    assert C.shape == (n, p)
    assert same(C, ref_matmul(A, B))


def test_matmul_by_hand():
    # an outer product (one-row right factor)
    C = rational_matmul(np.array([[1], [2]]), np.array([[3, 4, 5]]))
    assert same(C, np.array([[3, 4, 5], [6, 8, 10]], dtype=object) * Fraction(1))
    # an empty inner dimension gives a zero matrix of the right shape
    Z = rational_matmul(np.zeros((2, 0)), np.zeros((0, 3)))
    assert Z.shape == (2, 3) and all(v == 0 and type(v) is Fraction for v in Z.ravel())
    assert rational_matmul(np.zeros((0, 3)), np.ones((3, 2))).shape == (0, 2)
    with pytest.raises(ValueError):
        rational_matmul(np.zeros((0, 3)), np.ones((2, 2)))
    with pytest.raises(ValueError):
        rational_matmul(np.ones((2, 1)), np.ones((2, 3)))


# ---------------------------------------------------------------------------
# exact_psd: decisions and min_pivot on matrices with hand-computed pivots
# ---------------------------------------------------------------------------

EPS = 2.0 ** -53

# (matrix, PSD?, PD?, min_pivot for strict=False, min_pivot for strict=True)
CASES = {
    # pivots 4, 3 - 2*2/4 = 2
    "pd2": ([[4, 2], [2, 3]], True, True, 2.0, 2.0),
    # pivots 2, 3/2, 4/3
    "tridiag": ([[2, 1, 0], [1, 2, 1], [0, 1, 2]], True, True, float(Fraction(4, 3)), float(Fraction(4, 3))),
    # pivots 1, 1 - 4 = -3: indefinite after a positive pivot
    "indef": ([[1, 2], [2, 1]], False, False, -3.0, -3.0),
    # pivots 5, 1 - 4/5 ... : [[5, 2], [2, 1 - 1]] -> 5, -4/5
    "indef_late": ([[5, 2, 0], [2, 0, 0], [0, 0, 7]], False, False, float(Fraction(-4, 5)), float(Fraction(-4, 5))),
    # pivots 4, 0 (its row is then 0), 9: PSD and singular
    "psd_singular_mid": ([[4, 2, 0], [2, 1, 0], [0, 0, 9]], True, False, 0.0, 0.0),
    # pivots 3, 0: PSD and singular at the end
    "psd_singular_end": ([[3, 3], [3, 3]], True, False, 0.0, 0.0),
    # pivots 1, (1 - 2^-53) - 1 = -2^-53: indefinite by one unit in the last place
    "indef_tiny": ([[1.0, 1.0], [1.0, 1.0 - EPS]], False, False, -EPS, -EPS),
    # pivots 1, (1 + 2^-52) - 1 = 2^-52: positive definite by one unit in the last place
    "pd_tiny": ([[1.0, 1.0], [1.0, 1.0 + 2 * EPS]], True, True, 2 * EPS, 2 * EPS),
    # a zero pivot with a nonzero rest of its row: indefinite
    "zero_pivot_coupled": ([[0, 1], [1, 0]], False, False, 0.0, 0.0),
    # pivots 2, 0, then the zero pivot's row is not 0
    "zero_pivot_late": ([[2, 2, 1], [2, 2, 0], [1, 0, 5]], False, False, 0.0, 0.0),
    "zero": ([[0, 0], [0, 0]], True, False, 0.0, 0.0),
    "one": ([[7]], True, True, 7.0, 7.0),
    "neg_one": ([[-7]], False, False, -7.0, -7.0),
}


@pytest.mark.parametrize("name", sorted(CASES))
def test_decisions_and_min_pivot_on_hand_computed_pivots(name):
    M, psd, pd, piv, piv_strict = CASES[name]
    c = exact_psd(np.array(M, dtype=object if isinstance(M[0][0], int) else float))
    assert c.holds is psd and c.exact is True
    assert c.min_pivot == piv
    s = exact_psd(np.array(M, dtype=object if isinstance(M[0][0], int) else float), strict=True)
    assert s.holds is pd
    assert s.min_pivot == piv_strict


def test_min_pivot_is_the_smallest_pivot_met_not_the_last():
    # pivots 1, 100 - 1 = 99, 4 - 1 - 0 = 3 ... checked by hand: [[1,1,1],[1,100,1],[1,1,4]]
    # S after k=0: [[99, 0], [0, 3]] -> pivots 1, 99, 3
    c = exact_psd(np.array([[1, 1, 1], [1, 100, 1], [1, 1, 4]]))
    assert c.holds and c.min_pivot == 1.0
    c = exact_psd(np.array([[9, 0, 0], [0, 2, 0], [0, 0, 5]]))
    assert c.holds and c.min_pivot == 2.0
    c = exact_psd(np.array([[9, 0, 0], [0, 0, 0], [0, 0, 5]]))
    assert c.holds and c.min_pivot == 0.0


def test_min_pivot_of_huge_pivots_is_infinite_with_the_sign():
    big = 10 ** 400
    c = exact_psd(np.array([[-big]], dtype=object))
    assert not c.holds and c.min_pivot == -math.inf
    c = exact_psd(np.array([[1, 0], [0, -big]], dtype=object))
    assert not c.holds and c.min_pivot == -math.inf
    c = exact_psd(np.array([[big]], dtype=object))
    assert c.holds and c.min_pivot == math.inf
    c = exact_nsd(np.array([[big]], dtype=object))
    assert not c.holds and c.min_pivot == -math.inf


def test_empty_matrix_is_psd_with_infinite_min_pivot():
    for strict in (False, True):
        c = exact_psd(np.zeros((0, 0)), strict=strict)
        assert c.holds and c.min_pivot == math.inf


def test_exact_nsd_reports_the_pivots_of_minus_m():
    c = exact_nsd(np.array([[-4, -2], [-2, -3]]))
    assert c.holds and c.min_pivot == 2.0
    c = exact_nsd(np.array([[1, 0], [0, -1]]))
    assert not c.holds and c.min_pivot == -1.0


# ---------------------------------------------------------------------------
# conversion: what is rejected
# ---------------------------------------------------------------------------


class _FakeRational:
    def __init__(self, p, q):
        self.p, self.q = p, q


def test_duck_typed_rationals_need_integer_parts_and_a_nonzero_denominator():
    assert to_rational(np.array([_FakeRational(3, 4)], dtype=object))[0] == Fraction(3, 4)
    for p, q in ((1, 0), (1.5, 2), (1, 2.0), (None, 2), (1, None)):
        with pytest.raises(TypeError):
            to_rational(np.array([_FakeRational(p, q)], dtype=object))


@pytest.mark.parametrize("arr", [np.array(["1", "2"]), np.array([True, False]), np.array([b"1"]),
                                 np.array(["2026-12-19"], dtype="datetime64[D]")])
def test_to_rational_rejects_non_numeric_arrays(arr):
    with pytest.raises(TypeError):
        to_rational(arr)
