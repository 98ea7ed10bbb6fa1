"""The refutations are decided exactly: Schur stability, and the minimal RPI set leaving a region or a box.

Independent references used here:

- eigenvalues by mpmath at 50 digits (the floats of a matrix are exact mpf values at that precision),
  and closed forms where the eigenvalues are known (exactly 1, exactly on the unit circle, 1 - 2^-78);
- the discrete Lyapunov equation ``A^T P A - P = -I`` solved by sympy in rationals (the module uses the
  Schur-Cohn recursion on the characteristic polynomial);
- partial sums ``sum_{i<s} h_W((A^i)^T c)`` evaluated by mpmath at 50 digits (rows ``c A^i`` in mpf,
  absolute values, square roots), and by hand for series with a closed form;
- numpy's float eigenvalues and float partial sums, which the old refutations used: the cases below are
  chosen so that they are wrong, and the tests check that the exact decisions are right where they are.
"""

from __future__ import annotations

import types
from fractions import Fraction

import mpmath as mp
import numpy as np
import pytest
import sympy
from scipy.linalg import solve_discrete_are

from certificates.certificate import _tightening_condition, _tube_refutation
from certificates.conditions import INCONCLUSIVE, REFUTED
from certificates.direct import (
    LinearRegion,
    _contraction,
    _exact_row_bounds,
    _fs_support_float,
    _refutation,
    direct_invariance,
    linear_region,
    unconstrained_law,
)
from certificates.exact import exact_schur_stable, minimal_rpi_support_exceeds
from certificates.tightening import Ball, MatchedBox, exact_closed_loop, minimal_rpi_outer, tighten_box
from certificates.verified import Dyadic

mp.mp.dps = 50
RNG = np.random.default_rng(20260611)

WING_A = np.array([[1.0, 0.05], [0.0, 1.0]])
WING_B = np.array([[0.0], [0.05]])
WING_X = (np.array([-np.pi / 6, -np.pi / 3]), np.array([np.pi / 6, np.pi / 3]))
U_MAX = np.pi / 4


# --------------------------------------------------------------------------
# Independent references
# --------------------------------------------------------------------------


def _mpf(q) -> mp.mpf:
    q = Fraction(q)
    return mp.mpf(q.numerator) / q.denominator


def _mp_matrix(A) -> mp.matrix:
    A = A.to_fractions() if hasattr(A, "to_fractions") else np.asarray(A, dtype=object)
    return mp.matrix([[_mpf(v) for v in row] for row in A])


def _mp_spectral_radius(A) -> mp.mpf:
    M = _mp_matrix(A)
    if M.rows == 1:
        return abs(M[0, 0])
    return max(abs(ev) for ev in mp.eig(M)[0])


def _lyapunov_stable(A) -> bool:
    """Stable iff ``A^T P A - P = -I`` has a positive definite solution (sympy, exact rationals)."""
    A = A.to_fractions() if hasattr(A, "to_fractions") else np.asarray(A, dtype=object)
    d = A.shape[0]
    S = sympy.Matrix(d, d, lambda i, j: sympy.Rational(Fraction(A[i, j]).numerator, Fraction(A[i, j]).denominator))
    syms = sympy.symbols(f"p0:{d * (d + 1) // 2}")
    P = sympy.zeros(d, d)
    k = 0
    for i in range(d):
        for j in range(i, d):
            P[i, j] = P[j, i] = syms[k]
            k += 1
    eqs = list(S.T * P * S - P + sympy.eye(d))
    sol = sympy.solve(eqs, syms, dict=True)
    if len(sol) != 1 or any(s not in sol[0] for s in syms):
        return False  # singular (eigenvalues with lambda_i lambda_j = 1): not stable
    Ps = P.subs(sol[0])
    return all(Ps[:k, :k].det() > 0 for k in range(1, d + 1))


def _mp_partial_sums(A, c, n, B=None, radius=None, ball=None):
    """``[sum_{i<s} h_W((A^i)^T c) for s = 1..n]`` in mpmath (box ``{B v : |v_j| <= radius_j}`` or ball)."""
    M = _mp_matrix(A)
    row = mp.matrix([[_mpf(v) for v in c]])
    Bm = None if B is None else _mp_matrix(_frac_matrix(B))
    out, tot = [], mp.mpf(0)
    for _ in range(n):
        if ball is not None:
            tot += _mpf(ball) * mp.sqrt(sum(row[0, k] ** 2 for k in range(row.cols)))
        else:
            y = row * Bm
            tot += sum(_mpf(r) * abs(y[0, j]) for j, r in enumerate(radius))
        out.append(tot)
        row = row * M
    return out


def _frac_matrix(M) -> np.ndarray:
    return np.vectorize(Fraction, otypes=[object])(np.asarray(M, float))


# --------------------------------------------------------------------------
# 1. Schur stability
# --------------------------------------------------------------------------


def test_schur_stability_of_random_matrices_against_mpmath_eigenvalues():
    checked = 0
    for _ in range(120):
        d = int(RNG.integers(1, 7))
        A = RNG.standard_normal((d, d))
        A = A * (RNG.uniform(0.95, 1.05) / np.max(np.abs(np.linalg.eigvals(A))))
        rho = _mp_spectral_radius(A)
        if abs(rho - 1) < mp.mpf(10) ** -40:
            continue  # cannot happen for random floats; mpmath could not decide it
        assert exact_schur_stable(A) is bool(rho < 1), (A, rho)
        checked += 1
    assert checked >= 100
    # Larger and exact closed loops (Dyadic, long entries), as the direct route passes them.
    for d in (8, 10):
        A, B = RNG.standard_normal((d, d)), RNG.standard_normal((d, 2))
        A *= 0.999 / np.max(np.abs(np.linalg.eigvals(A)))
        for scale in (1e-3, 1e-1):
            A0 = Dyadic.of(exact_closed_loop(A, B, RNG.standard_normal((2, d)) * scale))
            rho = _mp_spectral_radius(A0)
            assert exact_schur_stable(A0) is bool(rho < 1)


def test_schur_stability_agrees_with_the_exact_lyapunov_equation():
    for _ in range(25):
        d = int(RNG.integers(1, 4))
        A = RNG.standard_normal((d, d))
        A *= RNG.uniform(0.8, 1.2) / np.max(np.abs(np.linalg.eigvals(A)))
        assert exact_schur_stable(A) is _lyapunov_stable(A)
    for A in ([[1.0, 0.05], [0.0, 0.5]], [[0.0, -1.0], [1.0, 0.0]], [[0.5, 0.0], [0.0, -0.999]]):
        assert exact_schur_stable(A) is _lyapunov_stable(A)


def test_an_eigenvalue_exactly_one_is_not_stable():
    for A in (np.eye(3), np.array([[1.0, 0.05], [0.0, 0.5]]), np.array([[0.5, 0.5], [0.5, 0.5]]),
              np.array([[0.0, 1.0], [-0.5, 1.5]])):  # companion of (z - 1)(z - 0.5)
        assert abs(_mp_spectral_radius(A) - 1) < mp.mpf(10) ** -45
        assert exact_schur_stable(A) is False
    assert exact_schur_stable(np.array([[-1.0]])) is False and exact_schur_stable([[Fraction(-1) + Fraction(1, 2**80)]])
    assert exact_schur_stable(np.zeros((0, 0))) is True and exact_schur_stable([[0.0]]) is True


def test_eigenvalues_1_plus_and_minus_2_to_the_minus_60_that_floats_cannot_tell_apart():
    S = np.array([[Fraction(3), Fraction(1)], [Fraction(2), Fraction(1)]], dtype=object)  # det 1
    Si = np.array([[Fraction(1), Fraction(-1)], [Fraction(-2), Fraction(3)]], dtype=object)  # S D S^-1: no entry near 0
    eps = Fraction(1, 2**60)
    mats = {}
    for lam, stable in ((1 - eps, True), (1 + eps, False)):
        D = np.array([[lam, Fraction(0)], [Fraction(0), Fraction(1, 2)]], dtype=object)
        A = S.dot(D).dot(Si)
        assert (_mp_spectral_radius(A) < 1) is stable
        assert exact_schur_stable(A) is stable
        mats[stable] = A
    # Rounded to floats the two matrices are the same: no float computation can tell them apart.
    assert np.array_equal(np.asarray(mats[True], float), np.asarray(mats[False], float))
    # Float entries: [[1, 2^-60], [2^-60, 1]] has eigenvalues 1 +- 2^-60 (not stable).
    t = 2.0**-60
    assert exact_schur_stable(np.array([[1.0, t], [t, 1.0]])) is False
    assert exact_schur_stable(np.array([[1.0 - 2.0**-52, t], [t, 1.0 - 2.0**-52]])) is True  # 1 - 2^-52 + 2^-60 < 1


def test_complex_pairs_on_and_near_the_unit_circle():
    third = Fraction(3, 5), Fraction(4, 5)
    rot = np.array([[third[0], -third[1]], [third[1], third[0]]], dtype=object)  # |lambda| = 1 exactly
    assert exact_schur_stable(rot) is False
    assert exact_schur_stable(rot * Fraction(2**60 - 1, 2**60)) is True
    # +-i and exp(+-i pi/3), exact floats, and a 4x4 hiding a unit-circle pair behind an integer similarity.
    assert exact_schur_stable(np.array([[1.0, -2.0], [1.0, -1.0]])) is False
    assert exact_schur_stable(np.array([[1.0, -1.0], [1.0, 0.0]])) is False
    T = np.array([[1, 2, 0, 1], [0, 1, 1, 0], [0, 0, 1, 3], [0, 0, 0, 1]], dtype=object)
    Ti = np.array(sympy.Matrix(T.tolist()).inv().tolist(), dtype=object)
    Ti = np.vectorize(lambda v: Fraction(int(v.p), int(v.q)), otypes=[object])(Ti)
    for inner, stable in ((Fraction(1), False), (Fraction(2**50 - 1, 2**50), True)):
        D = np.zeros((4, 4), dtype=object) + Fraction(0)
        D[:2, :2] = rot * inner
        D[2:, 2:] = np.array([[Fraction(1, 2), Fraction(-1, 3)], [Fraction(1, 3), Fraction(1, 2)]], dtype=object)
        A = T.dot(D).dot(Ti)
        assert exact_schur_stable(A) is stable
        rho = _mp_spectral_radius(A)  # 1 exactly (mpmath: to 1e-40), or 1 - 2^-50
        assert (abs(rho - 1) < mp.mpf(10) ** -40) if not stable else (rho < 1 - mp.mpf(2) ** -51)
    # Companions of z^2 - z + det: |lambda|^2 = det exactly.
    for det, stable in ((1.0, False), (1.0 - 2.0**-52, True), (1.0 + 2.0**-52, False)):
        assert exact_schur_stable(np.array([[0.0, -det], [1.0, 1.0]])) is stable


def test_float_eigenvalues_misjudge_a_nearly_defective_pair_that_the_exact_test_gets_right():
    """``[[l, 1], [delta, l]]``, ``l = 1 - 2^-27``: eigenvalues ``l +- sqrt(delta)``.

    ``delta = 2^-54`` puts one at 1 exactly (not stable), ``delta = 2^-54 - 2^-104`` at
    ``1 - 2^-78`` (stable): the float eigenvalues (error about ``2^-26`` here) cannot be right on both.
    """
    lam = 1.0 - 2.0**-27
    truth, floats = {}, {}
    for delta, stable in ((2.0**-54, False), (2.0**-54 - 2.0**-104, True)):
        A = np.array([[lam, 1.0], [delta, lam]])
        rho = _mp_spectral_radius(A)  # 1 exactly, or 1 - 2^-78 = 1 - 3.3e-24
        assert abs(rho - 1) < mp.mpf(10) ** -23
        assert (rho < 1 - mp.mpf(10) ** -24) if stable else (abs(rho - 1) < mp.mpf(10) ** -40)
        assert exact_schur_stable(A) is stable
        truth[delta], floats[delta] = stable, bool(np.max(np.abs(np.linalg.eigvals(A))) < 1.0)
    assert floats != truth  # the old float test is wrong on at least one of them
    # The route's _contraction reports both: the exact decision and the float spectral radius.
    A = np.array([[lam, 1.0], [2.0**-54 - 2.0**-104, lam]])
    out = _contraction(Dyadic.of(A), A)
    assert out["schur_stable"] is True and "Schur-Cohn" in out["schur_stable_method"]
    assert out["spectral_radius"] == pytest.approx(1.0, abs=1e-6)


def test_unstable_route_is_refuted_by_the_exact_decision():
    A, B = np.array([[1.1, 0.0], [0.0, 0.5]]), np.array([[0.0], [1.0]])
    route = direct_invariance(A, B, np.eye(2), np.eye(1), np.eye(2), 5, [1.0], [0.9], [0.1], [0.0],
                              [-1.0, -1.0], [1.0, 1.0])
    assert route.verdict == REFUTED and "Schur" in route.reason and "proven exactly" in route.reason
    assert route.details["contraction"]["schur_stable"] is False


# --------------------------------------------------------------------------
# 2. Exact partial sums of the support of the minimal RPI set
# --------------------------------------------------------------------------


def test_partial_sums_decide_against_mpmath_at_the_first_term_above_the_bound():
    for trial in range(24):
        d, m = int(RNG.integers(1, 4)), int(RNG.integers(1, 3))
        A = RNG.standard_normal((d, d))
        A *= RNG.uniform(0.5, 0.95) / np.max(np.abs(np.linalg.eigvals(A)))
        c = RNG.standard_normal(d)
        ball = trial % 3 == 0
        if ball:
            B, radius = None, float(RNG.uniform(0.1, 1))
        else:
            B, radius = RNG.standard_normal((d, m)), RNG.uniform(0.1, 1, m)
        sums = (_mp_partial_sums(A, c, 40, ball=radius) if ball else _mp_partial_sums(A, c, 40, B=B, radius=radius))
        k = int(RNG.integers(1, 30))
        if not sums[k] - sums[k - 1] > mp.mpf(10) ** -30 * sums[k]:
            continue
        bound = Fraction(mp.nstr((sums[k - 1] + sums[k]) / 2, 45))  # between S_k and S_{k+1}
        res = minimal_rpi_support_exceeds(A, c, bound, radius=radius, B=B, max_terms=40)
        tol = mp.mpf(2) ** (-55 if ball else -100)  # a ball's square roots are cut to 64 bits
        assert res.exceeds and res.terms == k + 1 and res.stopped is None
        assert _mpf(res.lower) <= sums[k] <= _mpf(res.lower) * (1 + tol)
        # The same bound with one term less is not exceeded.
        res = minimal_rpi_support_exceeds(A, c, bound, radius=radius, B=B, max_terms=k)
        assert not res.exceeds and res.terms == k and res.stopped == "max_terms"
        assert _mpf(res.lower) <= sums[k - 1] <= _mpf(res.lower) * (1 + tol)


def test_partial_sums_by_hand_strictness_zero_terms_and_the_work_cap():
    half = np.array([[0.5]])
    # 1 + 1/2 + 1/4 + ...: a sum equal to the bound does not exceed it.
    res = minimal_rpi_support_exceeds(half, [1.0], Fraction(3, 2), radius=[1.0], B=[[1.0]], max_terms=10)
    assert res.exceeds and res.terms == 3 and res.lower == Fraction(7, 4)
    res = minimal_rpi_support_exceeds(half, [1.0], 2, radius=[1.0], B=[[1.0]], max_terms=200)
    assert not res.exceeds and res.terms == 200 and 2 - res.lower < Fraction(1, 2**120)
    # A ball: |(3, 4)| = 5 exactly, A = 0.
    zero = np.zeros((2, 2))
    assert not minimal_rpi_support_exceeds(zero, [3.0, 4.0], 5, radius=1.0, max_terms=5).exceeds
    assert minimal_rpi_support_exceeds(zero, [3.0, 4.0], Fraction(4999, 1000), radius=1.0, max_terms=5).exceeds
    # A negative bound is exceeded by the empty sum; a capped sum says so.
    assert minimal_rpi_support_exceeds(half, [1.0], -1, radius=[1.0], B=[[1.0]], max_terms=5).terms == 0
    res = minimal_rpi_support_exceeds(np.array([[0.999]]), [1.0], 999, radius=[1.0], B=[[1.0]], max_terms=10**6,
                                      max_work=10**6)
    assert not res.exceeds and res.stopped == "max_work" and res.work > 10**6


def _nonnormal(t: float, theta: float) -> np.ndarray:
    """``T R T^-1`` (``R`` a rotation by ``theta`` scaled by 1/2, ``T = [[1, t], [0, 1]]``): float rows of
    ``c A^i`` cancel badly, so float partial sums are off by about ``1e-6`` relative."""
    T = np.array([[1.0, t], [0.0, 1.0]])
    R = 0.5 * np.array([[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]])
    return T @ R @ np.linalg.inv(T)


def _float_wrong_cases():
    """(A, c, float sum, mpmath limit): the float sum above the true support by > 1e-8 relative, and below it by
    less than 1e-9 (None when no member of the family does that on this platform's BLAS)."""
    B = np.array([[0.0], [1.0]])
    W = MatchedBox(B, [0.25])
    over = under = None
    for t in (3e5, 3e4, 1e5, 1e4):
        for theta in (1.0, 2.0, 2.5, 3.0):
            A = _nonnormal(t, theta)
            for c in ([1.0, 1.0], [1.0, -1.0], [1.0, 3.0]):
                c = np.array(c)
                h, _ = _fs_support_float(A, W, _region(c, Fraction(1)).F)  # as _refutation sums them (same BLAS)
                limit = _mp_partial_sums(A, c, 90, B=B, radius=[0.25])[-1]  # the tail after 90 terms: below 1e-20
                rel = (mp.mpf(float(h[-1])) - limit) / limit
                if rel > 1e-8 and over is None:
                    over = (A, c, float(h[-1]), limit)
                if -1e-9 < rel < -1e-13 and under is None:
                    under = (A, c, float(h[-1]), limit)
            if over is not None and under is not None:
                return B, W, over, under
    assert over is not None
    return B, W, over, under


def _region(c: np.ndarray, bound: Fraction) -> LinearRegion:
    """X = [-1e12, 1e12]^2 (never binding) and one row ``c x <= bound``."""
    F = np.vstack([np.eye(2), -np.eye(2), c[None, :]])
    b = np.array([1e12] * 4 + [float(bound)])
    return LinearRegion(F=F, b=b, b0=b.copy(), labels=["x0+", "x1+", "x0-", "x1-", "row"], n_law_rows=1)


def test_old_float_refutation_is_wrong_both_ways_on_a_nonnormal_closed_loop_the_exact_one_is_right():
    B, W, over, under = _float_wrong_cases()
    # (a) The float sum overshoots: a bound 1e-8 above the true support, which the float sum "exceeds" by more
    #     than the old margin 1e-9. The old code refuted; the exact sums never pass the bound (not refuted).
    A, c, h, limit = over
    bound = Fraction(mp.nstr(limit * (1 + mp.mpf(10) ** -8 / 2), 40))
    assert h > float(bound) * (1 + 1e-9)  # the old refutation
    region = _region(c, bound)
    out, refuted, undecided = _refutation(Dyadic.of(A), W, [Fraction(0.25)], region, [Fraction(1e12)] * 4 + [bound])
    assert refuted is None and undecided and "not refuted" in undecided
    tried = out["exact"]["rows_tried"]
    assert tried[0]["row"] == "row" and not tried[0]["exceeds"] and _mpf(bound) > limit
    # (b) The float sum undershoots by less than 1e-9: a bound between them. The old code did not refute (float
    #     sum below the bound); the rows within 1e-9 are tried exactly, and the exact sum exceeds the bound, at
    #     the term mpmath says.
    if under is None:
        pytest.skip("no member of the family has a float sum just below the true one on this BLAS")
    A, c, h, limit = under
    bound = Fraction(mp.nstr((mp.mpf(h) + limit) / 2, 40))
    assert not h > float(bound)
    region = _region(c, bound)
    out, refuted, undecided = _refutation(Dyadic.of(A), W, [Fraction(0.25)], region, [Fraction(1e12)] * 4 + [bound])
    assert refuted and "every RPI set contains it" in refuted and undecided is None
    s = out["exact"]["rows_tried"][0]["terms"]
    sums = _mp_partial_sums(A, c, s, B=B, radius=[0.25])
    assert sums[s - 1] > _mpf(bound) >= sums[s - 2]


def _wing(total: float):
    Q, R = np.eye(2), np.eye(1)
    P = solve_discrete_are(WING_A, WING_B, Q, R)
    ua = hs = total / 2
    return direct_invariance(WING_A, WING_B, Q, R, P, 20, [U_MAX], [U_MAX - ua], [ua], [hs], *WING_X,
                             max_iterations=1)


def test_wing_rock_within_the_old_margin_of_the_frontier_is_refuted_exactly_and_mpmath_agrees():
    """Just past the frontier (0.4264093569673...) the float margin is about -4e-10: the old code (relative
    1e-9) did not refute; the exact partial sum is above the bound, at the term mpmath says."""
    total = 0.42640935710
    route = _wing(total)
    ref = route.details["refutation"]
    assert -1e-9 < ref["margin_empirical"] < 0  # old: inconclusive
    assert route.verdict == REFUTED and "every RPI set contains it" in route.reason
    tried = ref["exact"]["rows_tried"][-1]
    assert tried["exceeds"] and tried["row"] == "+u_0[0] (row 0 of L)"
    # mpmath at 50 digits: the exact A_0 = A + B K_0, the row K_0, W_0 = {B v : |v| <= ua + h} exactly.
    A0 = exact_closed_loop(WING_A, WING_B, route.K_0)
    c = route.K_0[0]
    radius = [Fraction(total / 2) + Fraction(total / 2)]
    bound = Fraction(U_MAX) - Fraction(total / 2)
    assert tried["bound_exact"] == f"{bound.numerator}/{bound.denominator}"
    s = tried["terms"]
    sums = _mp_partial_sums(A0, c, s, B=WING_B, radius=radius)
    assert sums[s - 1] > _mpf(bound) >= sums[s - 2]
    assert _mpf(tried["lower_bound"]) <= sums[s - 1]
    # Just below the frontier (float margin +2e-10, inside the 1e-9 the rows are tried within): tried exactly,
    # not exceeded within the caps, no refutation and nothing undecided (no float sum was above its bound).
    below = _wing(0.4264093569)
    assert 0 < below.details["refutation"]["margin_empirical"] < 1e-9 and below.verdict == INCONCLUSIVE
    assert not any(t["exceeds"] for t in below.details["refutation"]["exact"]["rows_tried"])
    assert "not refuted" not in below.reason
    # Further below: no row is tried at all.
    below = _wing(0.42640935)
    assert below.verdict == INCONCLUSIVE and below.details["refutation"]["exact"] is None


def test_far_from_the_frontier_the_exact_refutation_needs_few_terms():
    route = _wing(0.6)
    tried = route.details["refutation"]["exact"]["rows_tried"]
    assert route.verdict == REFUTED and len(tried) == 1 and tried[0]["terms"] < 50
    assert route.details["timings_s"]["refutation"] < 0.5


def test_exact_row_bounds_are_the_numbers_b0_rounds_up():
    Q, R = np.eye(2), np.eye(1)
    P = solve_discrete_are(WING_A, WING_B, Q, R)
    L = unconstrained_law(WING_A, WING_B, Q, R, P, 20)
    ua, up = 0.1, U_MAX - 0.3
    region = linear_region(L, 1, [U_MAX], [up], [ua], 1e-14, *WING_X)
    bounds = _exact_row_bounds(region, [U_MAX], [up], [ua])
    first, later = Fraction(U_MAX) - Fraction(ua), Fraction(up)
    for k, (bq, b0, label) in enumerate(zip(bounds, region.b0, region.labels)):
        if k < 4:
            assert bq == Fraction(float(b0))
        else:
            assert bq == (first if "u_0[" in label else later) and Fraction(float(b0)) >= bq
    assert any(Fraction(float(b0)) > bq for bq, b0 in zip(bounds, region.b0))  # the rounding up is gone


# --------------------------------------------------------------------------
# 3. The tube: X (-) F_s or U' (-) K F_s empty, exactly
# --------------------------------------------------------------------------


def _wing_tube(W_kind: str, r: float):
    Q, R = np.eye(2), np.eye(1)
    P = solve_discrete_are(WING_A, WING_B, Q, R)
    K = -np.linalg.solve(R + WING_B.T @ P @ WING_B, WING_B.T @ P @ WING_A)
    A_K = exact_closed_loop(WING_A, WING_B, K)
    W = MatchedBox(WING_B, [r]) if W_kind == "box" else Ball(r, 2)
    Z = minimal_rpi_outer(A_K, W, eps=1e-3)
    return K, A_K, W, Z


def _old_tube_surely_short(x_widths, eps):
    return bool(np.any(np.asarray(x_widths, float) < -2 * eps * (1 + 1e-6) - 1e-12))


@pytest.mark.parametrize("W_kind", ["box", "ball"])
def test_a_box_just_narrower_than_the_minimal_rpi_set_refutes_the_tube_exactly(W_kind):
    K, A_K, W, Z = _wing_tube(W_kind, 0.05)
    ball = W.radius if W_kind == "ball" else None
    sums = (_mp_partial_sums(A_K, [1.0, 0.0], 2000, ball=ball) if ball else
            _mp_partial_sums(A_K, [1.0, 0.0], 2000, B=WING_B, radius=[0.05]))
    h = sums[-1]  # h_{F_inf}(e_0) to about 1e-30
    half = float(h * (1 - mp.mpf(10) ** -7))  # X a little narrower than F_inf along x[0]
    x_min, x_max = np.array([-half, -10.0]), np.array([half, 10.0])
    widths = tighten_box(x_min, x_max, Z).margins
    assert not _old_tube_surely_short(widths, Z.eps)  # the old rule: inconclusive
    out = _tube_refutation(Z, K, x_min, x_max, [100.0], ["roll", "rate"], ["aileron"])
    assert out["refuted"] and out["direction"] == "e_0" and out["face"].startswith("roll")
    s = out["terms"]
    assert 2 * sums[s - 1] > 2 * mp.mpf(half) >= 2 * sums[s - 2]  # the first s with 2 h_{F_s} > width
    assert _mpf(out["lower_bound"]) <= 2 * sums[s - 1] and out["width"] == 2 * half
    # A box a little wider than F_inf (but narrower than Z): not refuted.
    wide = float(h * (1 + mp.mpf(10) ** -7))
    out = _tube_refutation(Z, K, np.array([-wide, -10.0]), np.array([wide, 10.0]), [100.0])
    assert not out["refuted"] and out["faces_tried"] == []


def test_an_input_face_refutes_the_tube_and_the_condition_reads_the_stored_refutation():
    K, A_K, W, Z = _wing_tube("box", 0.05)
    sums = _mp_partial_sums(A_K, K[0], 2000, B=WING_B, radius=[0.05])
    u_prime = float(sums[-1] * (1 - mp.mpf(10) ** -6))
    out = _tube_refutation(Z, K, np.array([-10.0, -10.0]), np.array([10.0, 10.0]), [u_prime])
    assert out["refuted"] and out["direction"] == "K_0^T" and out["width"] == 2 * u_prime
    assert 2 * sums[out["terms"] - 1] > 2 * mp.mpf(u_prime)
    # _tightening_condition only reads sets.tightening.refutation (and only for rpi).
    tube = {"margins": [-1.0, 1.0], "proven": True, "face_names": ["a", "b"]}
    sets = {"tightening": {"method": "rpi", "feasible": False, "reason": "short", "x": tube,
                           "u": {"margins": [1.0, 1.0], "proven": True, "face_names": ["c", "d"]},
                           "refutation": out},
            "Z": {"eps": 1e-3, "rpi_verification": {"condition_holds": True}}}
    cond = _tightening_condition(sets, np.array([2.0, 2.0]), np.array([1.0]))
    assert cond["verdict"] == REFUTED and cond["refutation"]["refuted"] and cond["reason"] == "short"
    sets["tightening"]["refutation"] = {**out, "refuted": False}
    assert _tightening_condition(sets, np.array([2.0, 2.0]), np.array([1.0]))["verdict"] == INCONCLUSIVE
    sets["tightening"]["refutation"] = out
    sets["tightening"]["method"] = "lipschitz"  # a Lipschitz tube is not minimal: never refuted this way
    assert _tightening_condition(sets, np.array([2.0, 2.0]), np.array([1.0]))["verdict"] == INCONCLUSIVE
    # Without a stored refutation (a proof saved before it existed) a short tube is inconclusive.
    sets["tightening"]["method"] = "rpi"
    del sets["tightening"]["refutation"]
    assert _tightening_condition(sets, np.array([2.0, 2.0]), np.array([1.0]))["verdict"] == INCONCLUSIVE


def test_tube_refutation_skips_sets_without_an_exact_support():
    Z = types.SimpleNamespace(W=object(), A_K_exact=Dyadic.of(np.eye(2) * 0.5))
    out = _tube_refutation(Z, np.zeros((1, 2)), [-1.0, -1.0], [1.0, 1.0], [1.0])
    assert not out["refuted"] and "no exact support" in out["reason"]
    Z = types.SimpleNamespace(W=MatchedBox(WING_B, [0.1]), A_K_exact=Dyadic.of(WING_A))  # eigenvalue 1
    out = _tube_refutation(Z, np.zeros((1, 2)), [-1.0, -1.0], [1.0, 1.0], [1.0])
    assert not out["refuted"] and "not Schur stable" in out["reason"]


def test_the_papers_tube_is_refuted_in_the_prove_stage_against_mpmath():
    from deepmpc_verify.build import make_plan
    from deepmpc_verify.config import load_config
    from deepmpc_verify.pipeline import prove
    from tests.conftest import EXAMPLES

    plan = make_plan(load_config(EXAMPLES / "wing-rock.yaml"))
    cert = prove(plan).data
    ref = cert["sets"]["tightening"]["refutation"]
    assert cert["conditions"]["tightening"]["verdict"] == REFUTED and ref["refuted"]
    assert cert["conditions"]["tightening"]["refutation"] == ref
    ing = plan.ingredients[cert["controller"]]
    K, Z = ing.terminal.K, ing.Z
    c = np.eye(2)[int(ref["direction"][2:])] if ref["direction"].startswith("e_") else K[int(ref["direction"][2])]
    sums = _mp_partial_sums(Z.A_K_exact, c, ref["terms"], B=Z.W.B, radius=Z.W.radius)
    assert 2 * sums[-1] > _mpf(ref["width"]) and _mpf(ref["lower_bound"]) <= 2 * sums[-1]
