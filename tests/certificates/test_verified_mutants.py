"""certificates.verified: tests that kill the survivors of a mutation pass (issue 16, docs/MUTATION.md).

Every expected number is computed independently of the module: exact
Fractions, sympy exact matrices, or mpmath at 50 digits.  Adversarial inputs:
true values that are exactly floats, entries below the float range, rank
deficiency, ill-conditioning, forced fallbacks.
"""

from __future__ import annotations

import math
import sys
from fractions import Fraction

import mpmath as mp
import numpy as np
import pytest
import sympy

import certificates.verified as V
from certificates.verified import (
    Dyadic,
    ProofFailed,
    generalized_max_upper,
    inverse_form_upper,
    lambda_max_upper,
    lambda_max_upper_dyadic,
    lambda_min_lower,
    lambda_min_lower_dyadic,
    level_in_box,
    level_in_ellipsoid,
    level_in_slab,
)
from tests.conftest import largest_float_below as _is_largest_float_below
from tests.conftest import mp_matrix as _mp
from tests.conftest import smallest_float_above as _is_smallest_float_above

mp.mp.dps = 50


def _next_up(x: float) -> float:
    return math.nextafter(x, math.inf)


def _next_down(x: float) -> float:
    return math.nextafter(x, -math.inf)


def _sympy(M) -> sympy.Matrix:
    M = np.asarray(M, dtype=object)
    return sympy.Matrix(M.shape[0], M.shape[1], lambda i, j: sympy.Rational(Fraction(M[i, j])))


def _frac(q: sympy.Rational) -> Fraction:
    q = sympy.Rational(q)
    return Fraction(int(q.p), int(q.q))


def _spd(rng, d, cond) -> np.ndarray:
    Qm, _ = np.linalg.qr(rng.standard_normal((d, d)))
    P = Qm @ np.diag(np.geomspace(1.0, cond, d)) @ Qm.T
    return 0.5 * (P + P.T)


def _mp_generalized_max(Pa, Pb):
    """lambda_max(Pb^-1/2 Pa Pb^-1/2) at 50 digits from the exact entries."""
    L = mp.cholesky(_mp(Pb))
    Li = mp.inverse(L)
    E, _ = mp.eigsy(Li * _mp(Pa) * Li.T)
    return max(E[i] for i in range(E.rows))


# ---------------------------------------------------------------------------- input checks (line 52)


def test_non_square_input_is_rejected_as_non_square():
    M = np.array([[1.0, 2.0, 3.0], [2.0, 1.0, 0.0]])  # the 2x2 part is symmetric
    for f in (lambda_max_upper, lambda_min_lower):
        with pytest.raises(ValueError, match="expected a square matrix"):
            f(M)


# ---------------------------------------------------------------------------- entries below the float range (80, 94)


def test_eigenvalue_bounds_of_matrices_below_the_float_range():
    """``[[1e-400]]`` rounds to the zero matrix in floats: the safe side must still be proven, not ProofFailed."""
    tiny = Fraction(1, 10**400)
    u = lambda_max_upper(np.array([[tiny]], dtype=object))
    assert Fraction(u) >= tiny and 0.0 < u <= 1e-300
    low = lambda_min_lower(np.array([[-tiny]], dtype=object))
    assert Fraction(low) <= -tiny and -1e-300 <= low < 0.0
    # both sides of the same matrix, and a 2x2 with an exact zero eigenvalue
    M = np.array([[tiny, tiny], [tiny, tiny]], dtype=object)  # eigenvalues 0 and 2e-400
    u, low = lambda_max_upper(M), lambda_min_lower(M)
    assert Fraction(u) >= 2 * tiny and u <= 1e-300
    assert low <= 0.0 and low >= -1e-300


# ---------------------------------------------------------------------------- level_in_slab: largest proven float (144)


def test_slab_level_is_the_exact_level_when_that_is_a_float():
    """P = I + K J + s u u^T (u = (1,-1,1,-1) orthogonal to the ones vector), a = u, b = 1.

    Exactly: P u = (1 + 4 s) u, so a^T P^-1 a = 4 / (1 + 4 s) and the exact
    level is c* = (1 + 4 s) / 4.  s (below half an ulp of the entries, so the
    floats of P are I + K J) is chosen to make c* a float just below the
    float candidate (about 4 ulps below it): the docstring promises the largest
    proven float, and c* itself is provable (the Schur matrix is singular PSD).
    """
    n, K = 4, 1000.0
    u = np.array([1.0, -1.0, 1.0, -1.0])
    Pf = np.eye(n) + K * np.ones((n, n))
    # the float candidate on this machine, moved by about 4.5 ulps: the target exact level
    c0 = 1.0 / float(u @ np.linalg.solve(Pf, u))
    target = float(Fraction(c0) * (1 - Fraction(1e-15)))
    target = _next_down(target) if Fraction(target) > Fraction(c0) * (1 - Fraction(1e-15)) else target
    s = (n * Fraction(target) - 1) / n
    P = np.empty((n, n), dtype=object)
    for i in range(n):
        for j in range(n):
            P[i, j] = Fraction(Pf[i, j]) + s * Fraction(u[i] * u[j])
    assert np.array_equal(np.array([[float(x) for x in r] for r in P]), Pf)  # the floats are unchanged
    S = _sympy(P)
    a = sympy.Matrix([int(x) for x in u])
    exact = _frac(1 / (a.T * S.inv() * a)[0])  # b^2 / (a^T P^-1 a), b = 1
    assert exact == Fraction(target) and Fraction(target) < Fraction(c0)
    c = level_in_slab(P, u, 1.0)
    assert c == target  # the exact level, a float: nothing larger is valid, nothing smaller is the largest


# ---------------------------------------------------------------------------- level_in_box: degenerate boxes (154)


def test_degenerate_box_gives_zero_before_looking_at_P():
    """"(lo < 0 < hi), else 0": a box with 0 on its boundary or outside gives 0, whatever P is."""
    indefinite = np.diag([1.0, -1.0])
    assert level_in_box(indefinite, [0.0, -1.0], [1.0, 1.0]) == 0.0
    assert level_in_box(indefinite, [0.5, -1.0], [1.0, 1.0]) == 0.0
    assert level_in_box(indefinite, [-1.0, -1.0], [1.0, 0.0]) == 0.0
    assert level_in_box(indefinite, [-1.0, -1.0], [1.0, -0.5]) == 0.0
    # a proper box with small faces: exact value min_j b_j^2 / (P^-1)_jj = 0.25 * 2 = 0.5 for P = 2 I
    c = level_in_box(2.0 * np.eye(2), [-0.5, -0.75], [0.9, 0.5])
    assert c == 0.5


# ---------------------------------------------------------------------------- level_in_ellipsoid: alpha <= 0 (175)


@pytest.mark.parametrize("alpha", [0.0, -0.0, -1.0, -math.inf, math.nan])
def test_ellipsoid_level_is_zero_for_non_positive_alpha(alpha):
    got = level_in_ellipsoid(np.eye(2), np.eye(2), alpha)
    assert got == 0.0 and not math.copysign(1.0, got) < 0


def test_ellipsoid_level_for_positive_alpha_is_exact_when_a_float():
    # {x^T (2I) x <= c} inside {x^T (4I) x <= 3}: exactly c = 3 * 2 / 4 = 1.5
    c = level_in_ellipsoid(2.0 * np.eye(3), 4.0 * np.eye(3), 3.0)
    assert c <= 1.5 and c >= 1.5 * (1 - 1e-14)
    assert level_in_ellipsoid(np.eye(2), np.eye(2), math.inf) == math.inf


# ---------------------------------------------------------------------------- Dyadic parts and canonical form (224, 230, 297, 400)


class _Duck:
    def __init__(self, p, q):
        self.p, self.q = p, q


def test_dyadic_of_sympy_rationals_and_duck_types():
    D = Dyadic.of(np.array([sympy.Rational(3, 8), sympy.Rational(-5, 2)], dtype=object))
    assert list(D.to_fractions()) == [Fraction(3, 8), Fraction(-5, 2)]
    assert list(D.m) == [3, -20] and D.e == -3
    with pytest.raises(ValueError, match="not a dyadic"):
        Dyadic.of(np.array([sympy.Rational(1, 3)], dtype=object))
    D = Dyadic.of(np.array([sympy.Integer(3), sympy.Integer(-12)], dtype=object))  # q == 1
    assert list(D.to_fractions()) == [Fraction(3), Fraction(-12)] and D.e == 0
    # only integer p and positive integer q are read as a rational p / q
    for bad in (_Duck(1.5, 2), _Duck(3, 2.0), _Duck(1, 0), _Duck(1, -2), _Duck(None, 4)):
        with pytest.raises(TypeError, match="cannot take"):
            Dyadic.of(np.array([bad], dtype=object))


def test_dyadic_canonical_form():
    """The value m 2^e with the common power of two taken out of m (at least one odd entry); 0 has e = 0."""
    D = Dyadic.of(np.array([12.0, 20.0, -8.0]))
    assert list(D.m) == [3, 5, -2] and D.e == 2
    D = Dyadic.of(np.array([[3.0, 0.5]]))
    assert D.m.tolist() == [[6, 1]] and D.e == -1
    D = Dyadic.of(np.array([1.0]))
    assert D.m.tolist() == [1] and D.e == 0
    Z = Dyadic.of(np.zeros((2, 2)))
    assert Z.e == 0 and Z.m.tolist() == [[0, 0], [0, 0]] and Z.max_bits() == 0
    # products are normalised too: (6 * 10) = 60 = 15 * 2^2
    assert (Dyadic.of(np.array([[6.0]])) @ Dyadic.of(np.array([[10.0]]))).m.tolist() == [[15]]
    assert (Dyadic.of(np.array([[6.0]])) @ Dyadic.of(np.array([[10.0]]))).e == 2
    E = Dyadic.of(np.zeros((0, 0)))
    assert E.shape == (0, 0) and E.max_bits() == 0
    assert Dyadic.of(np.array([-5.0, 3.0])).max_bits() == 3


# ---------------------------------------------------------------------------- generalized_max_upper: tightening (461, 477, 484, 486, 442)


@pytest.mark.parametrize("d,seed,cond,scale", [(3, 4, 1e4, 1.0), (4, 5, 1e9, 1.0), (3, 12, 1e9, 2.0**-30),
                                               (2, 13, 1e8, 2.0**40), (4, 14, 1e6, 2.0**-20)])
def test_generalized_max_upper_is_tight_to_1e14_relative(d, seed, cond, scale):
    """The bisection between the exact Rayleigh quotient (a lower bound) and the proven u stops at 1e-14 relative."""
    rng = np.random.default_rng(seed)
    Pa, Pb = scale * _spd(rng, d, 50.0), _spd(rng, d, cond)
    u = generalized_max_upper(Pa, Pb)
    lam = _mp_generalized_max(Pa, Pb)
    assert mp.mpf(u) >= lam
    assert (mp.mpf(u) - lam) <= mp.mpf(1e-14) * mp.mpf(u)


def test_generalized_max_upper_with_a_float_eigenvalue_zero_but_positive_exact_value():
    """Pa = -[[1,1],[1,1]] (+) 0 + 2^-60 e1 e1^T: floats give lambda_max exactly 0, the exact value is positive."""
    t = Fraction(1, 2**60)
    Pa = np.array([[Fraction(-1) + t, Fraction(-1), Fraction(0)],
                   [Fraction(-1), Fraction(-1), Fraction(0)],
                   [Fraction(0), Fraction(0), Fraction(0)]], dtype=object)
    Pb = np.eye(3)
    # exact: eigenvalues of [[-1+t, -1], [-1, -1]] and 0; the largest is 0 (the 1x1 block), and of the 2x2 block
    # the larger root of x^2 - (t-2) x - t = 0, which is positive
    tr, det = t - 2, (t - 1) * (-1) - 1
    disc = tr * tr - 4 * det
    root = (mp.mpf(tr.numerator) / tr.denominator + mp.sqrt(mp.mpf(disc.numerator) / disc.denominator)) / 2
    assert root > 0
    u = generalized_max_upper(Pa, Pb)
    # sound; the float step (1e-15 of |Pa|, 2000 times the value) is bisected only 40 times here: 2e-9 relative
    assert mp.mpf(u) >= root and mp.mpf(u) - root <= mp.mpf(1e-8) * root


def test_generalized_max_upper_exact_float_value():
    # Pa = diag(3, 1), Pb = diag(2, 1): exactly lambda_max = max(3/2, 1) = 1.5
    u = generalized_max_upper(np.diag([3.0, 1.0]), np.diag([2.0, 1.0]))
    assert 1.5 <= u <= 1.5 * (1 + 1e-14)
    # negative definite Pa: lambda_max = -1/4 exactly (Pa = -I, Pb = 4 I)
    u = generalized_max_upper(-np.eye(3), 4.0 * np.eye(3))
    assert -0.25 <= u <= -0.25 + 0.25e-14


# ---------------------------------------------------------------------------- _exact_inverse_form and its fallback (503-510, 550)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_exact_inverse_form_equals_sympy(seed):
    rng = np.random.default_rng(seed)
    for d in (1, 2, 3, 4):
        P = _spd(rng, d, 100.0)
        a = rng.standard_normal(d)
        S, av = _sympy(P), _sympy(a.reshape(-1, 1))
        ref = _frac((av.T * S.inv() * av)[0])
        assert V._exact_inverse_form(Dyadic.of(P), Dyadic.of(a)) == ref


def test_exact_inverse_form_needs_a_row_swap_and_every_row():
    # nonsingular, zero leading entry: the first pivot is found in row 2
    P = np.array([[0.0, 1.0, 2.0], [1.0, 3.0, 1.0], [2.0, 1.0, 5.0]])
    a = np.array([1.0, -2.0, 3.0])
    ref = _frac((_sympy(a.reshape(1, -1)) * _sympy(P).inv() * _sympy(a.reshape(-1, 1)))[0])
    assert V._exact_inverse_form(Dyadic.of(P), Dyadic.of(a)) == ref
    # a dense 5x5 with a zero in the last component of a
    rng = np.random.default_rng(9)
    P = _spd(rng, 5, 30.0)
    a = np.array([0.5, -1.25, 2.0, 3.0, 0.0])
    ref = _frac((_sympy(a.reshape(1, -1)) * _sympy(P).inv() * _sympy(a.reshape(-1, 1)))[0])
    assert V._exact_inverse_form(Dyadic.of(P), Dyadic.of(a)) == ref


def test_inverse_form_upper_falls_back_to_the_exact_value_rounded_up(monkeypatch):
    """cond(P) ~ 1e17: the float candidate is off; the result is the smallest float >= a^T P^-1 a (exact, sympy)."""
    P = np.array([[3.0, 1.0], [1.0, 1 / 3 + 2.0**-52]])
    a = np.array([1.0, 3.0])
    ref = _frac((_sympy(a.reshape(1, -1)) * _sympy(P).inv() * _sympy(a.reshape(-1, 1)))[0])
    assert ref.denominator != 1 and Fraction(float(ref)) != ref  # not a float: rounding up matters
    calls = []
    real = V._exact_inverse_form
    monkeypatch.setattr(V, "_exact_inverse_form", lambda P_, a_: calls.append(1) or real(P_, a_))
    t = inverse_form_upper(P, a)
    assert calls == [1]
    assert _is_smallest_float_above(t, ref)


def test_inverse_form_upper_float_candidate_path_for_well_conditioned_P(monkeypatch):
    """Docstring: the exact fallback is for ill-conditioned P only; with two refinement steps the float candidate
    is proven up to cond(P) = 1e11 (the comment in inverse_form_upper)."""
    monkeypatch.setattr(V, "_exact_inverse_form", lambda P_, a_: pytest.fail("exact fallback used"))
    rng = np.random.default_rng(21)
    for d, cond in ((1, 1.0), (2, 10.0), (3, 1e3), (4, 1e6), (4, 1e11), (3, 1e11)):
        P = _spd(rng, d, cond)
        a = rng.standard_normal(d)
        ref = (_mp(a.reshape(1, -1)) * mp.inverse(_mp(P)) * _mp(a.reshape(-1, 1)))[0, 0]
        t = inverse_form_upper(P, a)
        assert mp.mpf(t) >= ref and (mp.mpf(t) - ref) <= mp.mpf(1.01e-13) * ref  # "moved up by at most 1e-13"


# ---------------------------------------------------------------------------- *_dyadic: the rounding radius on the right side (601, 607)


def test_dyadic_eigenvalue_bounds_with_the_rounding_on_the_unsafe_side():
    """diag(1 + 2^-60, 1/2): the float matrix diag(1, 1/2) has lambda_max 1 exactly, the exact one is 1 + 2^-60."""
    t = Fraction(1, 2**60)
    M = Dyadic.of(np.array([[1 + t, 0], [0, Fraction(1, 2)]], dtype=object))
    u = lambda_max_upper_dyadic(M)
    assert u == _next_up(1.0)  # the smallest float >= 1 + 2^-60
    assert _is_smallest_float_above(u, 1 + t)
    # diag(1 - 2^-60, 2): lambda_min exactly 1 - 2^-60, its float matrix has lambda_min 1
    M = Dyadic.of(np.array([[1 - t, 0], [0, Fraction(2)]], dtype=object))
    low = lambda_min_lower_dyadic(M)
    assert _is_largest_float_below(low, 1 - t) and low == _next_down(1.0)
    # negative definite, 3x3, the rounding error on the largest entry
    M = Dyadic.of(np.array([[-1 + t, 0, 0], [0, -3, 0], [0, 0, -2 - 2 * t]], dtype=object))
    u, low = lambda_max_upper_dyadic(M), lambda_min_lower_dyadic(M)
    assert _is_smallest_float_above(u, -1 + t)
    assert Fraction(low) <= -3 and low >= _next_down(-3.0)  # r = sqrt(5) 2^-60 > 0: one ulp below -3


# ---------------------------------------------------------------------------- lambda_max_upper: the first step rounds up (82)


def _float_up_exact(q: Fraction) -> float:
    f = float(q)
    return _next_up(f) if Fraction(f) < q else f


def test_lambda_max_upper_returns_the_exact_value_when_it_is_a_float_one_step_up():
    """M = K J + (c - n K) I + t I (n = 16, K = 1 + k/1024, c = K): exactly lambda_max = c + t (eigenvector ones).

    ``t`` (below half an ulp of the diagonal, so the floats of M are
    ``K J + (c - n K) I``) puts ``lambda_max = T`` where the float eigenvalue of
    this LAPACK misses it by about 1e-15 |M|: ``T`` = the smallest float
    >= ``lam + 1e-15 |M|``.  ``T`` itself is provable (``T I - M`` is PSD and
    singular) and is the tightest bound there is; the next step (1e-12) is 1000
    times looser.
    """
    n = 16
    for k in range(1, 1024):
        K = 1.0 + k / 1024.0
        c = K
        F = K * np.ones((n, n)) + (c - n * K) * np.eye(n)  # every entry exact (K has 11 bits)
        lam = float(np.linalg.eigvalsh(0.5 * (F + F.T)).max())
        scale = max(abs(lam), float(np.abs(F).max()))
        x = Fraction(lam) + Fraction(1e-15 * scale)
        T = _float_up_exact(x)
        t = Fraction(T) - Fraction(c)
        half_ulp = Fraction(math.ulp(float(abs(F[0, 0])))) * Fraction(49, 100)
        if Fraction(T) > Fraction(lam) and abs(t) < half_ulp and Fraction(T) != x:
            break
    else:
        pytest.skip("no K found where this LAPACK's float eigenvalue misses by about 1e-15 |M|")
    M = np.empty((n, n), dtype=object)
    for i in range(n):
        for j in range(n):
            M[i, j] = Fraction(F[i, j]) + (t if i == j else 0)
    assert np.array_equal(np.array([[float(v) for v in r] for r in M]), F)  # the floats are F
    assert all(sum(M[i, j] for j in range(n)) == Fraction(T) for i in range(n))  # M 1 = T 1
    with mp.workdps(50):
        E, _ = mp.eigsy(_mp(M))  # the rest: T - n K
        assert abs(max(E[i] for i in range(n)) - mp.mpf(T)) <= mp.mpf(10) ** -40
    u = lambda_max_upper(M)
    assert Fraction(u) >= Fraction(T)
    assert u - T <= 1e-14 * scale  # here u == T exactly


def test_eigenvalue_bounds_when_the_float_eigenvalue_is_exactly_zero_but_the_exact_one_is_not():
    """M = [[1 - t, 1, 0], [1, 1, 0], [0, 0, 0]], t = 2^-60: floats give eigenvalues 0, 0, 2 exactly.

    Exactly: the 2x2 block has determinant -t, so lambda_min = ((2 - t) - sqrt((2 - t)^2 + 4 t)) / 2 < 0.
    The step must be relative to the size of M (1), not to its smallest entry (0).
    """
    t = Fraction(1, 2**60)
    M = np.array([[1 - t, Fraction(1), Fraction(0)], [Fraction(1), Fraction(1), Fraction(0)],
                  [Fraction(0), Fraction(0), Fraction(0)]], dtype=object)
    tr = mp.mpf(2) - mp.mpf(1) / 2**60
    lmin = (tr - mp.sqrt(tr * tr + mp.mpf(4) / 2**60)) / 2
    assert lmin < 0
    low = lambda_min_lower(M)
    assert mp.mpf(low) <= lmin and low >= -1e-14
    u = lambda_max_upper(-M)  # lambda_max(-M) = -lmin > 0
    assert mp.mpf(u) >= -lmin and u <= 1e-14


# ---------------------------------------------------------------------------- bug: level_in_ellipsoid returned inf unproven


@pytest.mark.parametrize("P,S", [
    (np.eye(1), np.array([[Fraction(1, 10**400)]], dtype=object)),  # S > 0 exactly, 0 in floats
    (1e300 * np.eye(2), np.diag([0.0, 5e-324])),  # P^-1/2 S P^-1/2 underflows to 0 in floats
])
def test_ellipsoid_level_is_finite_when_S_is_positive_below_the_float_range(P, S):
    """Exactly c* = alpha / lambda_max(P^-1 S) is 1e400 resp. 2e623: finite, above every float.

    The level must be finite (inf would claim the whole space is inside {x^T S x <= alpha});
    the largest valid float is the largest finite float.  (Before the fix: inf, unproven.)
    """
    c = level_in_ellipsoid(P, S, 1.0)
    assert c == sys.float_info.max
    # exact check of alpha P - c S >= 0 on the diagonal matrices
    Pq = [Fraction(float(P[i, i])) for i in range(P.shape[0])]
    Sq = [Fraction(S[i, i]) if isinstance(S[i, i], Fraction) else Fraction(float(S[i, i])) for i in range(P.shape[0])]
    assert all(p - Fraction(c) * q >= 0 for p, q in zip(Pq, Sq))


def test_ellipsoid_level_is_inf_only_for_S_negative_semidefinite():
    assert level_in_ellipsoid(np.eye(2), -np.eye(2), 1.0) == math.inf
    assert level_in_ellipsoid(np.eye(2), np.zeros((2, 2)), 1.0) == math.inf
    assert level_in_ellipsoid(np.eye(2), np.diag([-1.0, 0.0]), 1.0) == math.inf
    # S with a positive eigenvalue 2^-52 / 2 (approximately) that floats resolve: finite, within 1e-12
    e = 2.0**-52
    S = np.array([[-1 + e, -1.0], [-1.0, -1.0]])
    c = level_in_ellipsoid(np.eye(2), S, 1.0)
    E, _ = mp.eigsy(_mp(S))
    ref = 1 / max(E[i] for i in range(2))
    assert mp.mpf(c) <= ref and (ref - mp.mpf(c)) / ref < 1e-12


def test_dyadic_to_float_of_entries_beyond_the_float_range():
    D = Dyadic.of(np.array([-(2**1100), 2**1100, 3], dtype=object))
    F = D.to_float()
    assert F[0] == -math.inf and F[1] == math.inf and F[2] == 3.0
    lo, hi = D.float_bounds()
    assert lo[0] == -math.inf and hi[0] == -np.finfo(float).max and lo[1] == np.finfo(float).max and hi[1] == math.inf


@pytest.mark.parametrize("j", [4, 6, 10, 17])
def test_inverse_form_upper_moves_the_candidate_by_at_most_1e13(j):
    """P = [[1, -1 + 2^-30], [-1 + 2^-30, 1]], a = alpha (1, 1) + beta (1, -1), alpha = 1 + j/64, beta = 2^7 (1 + j/97).

    The float dot product a^T y cancels (|a_i y_i| ~ 2^7 a^T P^-1 a), so the float
    candidate is off by ~1e-14 relative, below or above: the docstring bounds
    the move by 1e-13 relative, and the exact value is sympy's.
    """
    eps = 2.0**-30
    P = np.array([[1.0, -1 + eps], [-1 + eps, 1.0]])
    al, be = 1.0 + j / 64, 2.0**7 * (1 + j / 97)
    a = np.array([al + be, al - be])
    ref = _frac((_sympy(a.reshape(1, -1)) * _sympy(P).inv() * _sympy(a.reshape(-1, 1)))[0])
    t = inverse_form_upper(P, a)
    assert Fraction(t) >= ref
    assert Fraction(t) - ref <= Fraction(101, 100) * Fraction(1, 10**13) * ref


# ---------------------------------------------------------------------------- the full pass of 2026-12-20


def test_empty_matrices_give_the_extremes_of_an_empty_spectrum():
    empty = np.zeros((0, 0))
    assert lambda_max_upper(empty) == -math.inf
    assert lambda_min_lower(empty) == math.inf
    assert V.norm2_upper(np.zeros((0, 3))) == 0.0


@pytest.mark.parametrize("M, norm", [([[3.0]], 3.0), ([[0.5]], 0.5), ([[-0.25]], 0.25), ([[0.0, -0.125]], 0.125),
                                     ([[0.0]], 0.0)])
def test_norm2_upper_of_matrices_whose_norm_is_a_float_is_that_float(M, norm):
    assert V.norm2_upper(np.array(M)) == norm


def test_norm2_upper_keeps_rational_entries_exact():
    """1 + 10^-30 is not a float: rounded to 1.0 first, the bound 1.0 would be below the exact norm."""
    q = Fraction(1) + Fraction(1, 10**30)
    s = V.norm2_upper(np.array([[q]], dtype=object))
    assert q <= Fraction(s) <= q * (1 + Fraction(1, 10**14))
    M = np.array([[Fraction(1, 3), Fraction(0)], [Fraction(0), Fraction(-2, 7)]], dtype=object)
    s = V.norm2_upper(M)
    assert Fraction(1, 3) <= Fraction(s) <= Fraction(1, 3) * (1 + Fraction(1, 10**14))


def _slab_level(P, a, b) -> Fraction:
    """b^2 / (a^T P^-1 a) in sympy's exact arithmetic."""
    Ps, As = _sympy(P), _sympy(np.reshape(a, (-1, 1)))
    return Fraction(float(b)) ** 2 / _frac((As.T * Ps.inv() * As)[0])


@pytest.mark.parametrize("seed", range(4))
def test_slab_level_is_the_exact_level_rounded_down(seed):
    rng = np.random.default_rng(seed)
    d = 1 + seed % 3
    P = _spd(rng, d, 10.0 ** (seed + 1))
    a = rng.standard_normal(d)
    b = float(rng.uniform(0.1, 3.0))
    assert _is_largest_float_below(level_in_slab(P, a, b), _slab_level(P, a, b))


def test_slab_levels_beyond_and_below_the_float_range():
    # a = 1e-200: the level 1e400 is beyond the floats (the float a^T P^-1 a underflows to 0)
    assert level_in_slab([[1.0]], [1e-200], 1.0) == np.finfo(float).max
    # P = 1e-320 (subnormal): a^T P^-1 a = 1e320 overflows in floats; the exact level is P itself
    assert level_in_slab([[1e-320]], [1.0], 1.0) == 1e-320
    # b = 1e-200: the level b^2 is below the floats, and {x = 0} is in the slab
    assert level_in_slab([[1.0]], [1.0], 1e-200) == 0.0
    assert level_in_box([[1.0, 0.0], [0.0, 1.0]], [-1e-200, -1.0], [1.0, 1.0]) == 0.0


def test_ellipsoid_level_below_the_float_range_is_zero():
    """alpha / lambda_max = 1e-300 / 1e300 = 1e-600: the largest float level is 0."""
    assert level_in_ellipsoid([[1.0]], [[1e300]], 1e-300) == 0.0
    c = level_in_ellipsoid([[1.0]], [[1e300]], 1e-10)  # about 1e-310, a subnormal (spacing 2^-1074)
    exact = Fraction(1e-10) / Fraction(1e300)
    assert 0 < Fraction(c) <= exact and exact - Fraction(c) < 2 * Fraction(2) ** -1074


def test_dyadic_reflected_subtraction_and_powers():
    M = np.array([[0.5, -2.0], [3.0, 0.25]])
    D = Dyadic.of(M)
    R = (1.5 - D).to_fractions()
    assert all(R[i, j] == Fraction(1.5) - Fraction(M[i, j]) for i in range(2) for j in range(2))
    assert np.array_equal(D.power(0).to_fractions(), np.eye(2, dtype=int).astype(object))
    P3 = sympy.Matrix(_sympy(M)) ** 3
    assert all(D.power(3).to_fractions()[i, j] == _frac(P3[i, j]) for i in range(2) for j in range(2))
    with pytest.raises(ValueError, match="negative"):
        D.power(-1)


@pytest.mark.parametrize("m, psd, pd", [(-1.0, False, False), (0.0, True, False), (2.0, True, True)])
def test_rounded_psd_test_of_one_by_one_matrices(m, psd, pd):
    assert V.dyadic_psd_rounded(np.array([[m]])) is psd
    assert V.dyadic_psd_rounded(np.array([[m]]), strict=True) is pd


def test_rounded_psd_test_of_long_entries_beyond_the_float_range():
    """Entries of 1101 bits above 1.8e308: no finite rounding radius, so the full exact test decides."""
    big = 2**1100 + 1
    F, r = V.rounding_radius(np.array([[big]], dtype=object))
    assert F[0, 0] == math.inf and r == math.inf
    assert V.dyadic_psd_rounded(np.array([[big]], dtype=object), strict=True)
    assert not V.dyadic_psd_rounded(np.array([[-big]], dtype=object))
    assert not V.dyadic_psd_rounded(np.array([[big, 0], [0, -1]], dtype=object))
    assert V.dyadic_psd_rounded(np.array([[big, big // 2], [big // 2, big]], dtype=object), strict=True)


def test_ellipsoid_level_of_alpha_zero_is_zero_even_when_the_candidate_underflows():
    """S = 1e-400 below the floats, P = 1e300: the candidate alpha / lambda would be the largest float."""
    S = np.array([[Fraction(1, 10**400)]], dtype=object)
    assert level_in_ellipsoid([[1e300]], S, 0.0) == 0.0


def test_ellipsoid_level_needs_lambda_min_of_P_proven_positive(monkeypatch):
    """A lower bound 0 of lambda_min(P) proves nothing: ProofFailed, not a division by zero."""
    monkeypatch.setattr(V, "lambda_min_lower", lambda R: 0.0)
    S = np.array([[Fraction(1, 10**400)]], dtype=object)
    with pytest.raises(ProofFailed, match="positive definite"):
        level_in_ellipsoid([[1.0]], S, 1.0)
