"""Tests for certificates.tightening, each against an independent computation.

Independent references used here:

- PUBLISHED: Rakovic, Kerrigan, Kouramas, Mayne, "Invariant approximations of
  the minimal robust positively invariant set", IEEE TAC 50(3), 2005,
  example of their eq. (15) (see ``test_published_rakovic2005_example``);
- CLOSED FORM: the scalar system ``e+ = a e + w``, ``|w| <= w_max``, whose
  minimal RPI set is ``[-w_max/(1-|a|), w_max/(1-|a|)]``;
- long truncated sums ``sum_{i<2000} h_W((A_K^i)^T a)`` written out in this
  file, Monte-Carlo and worst-case simulations of ``e+ = A_K e + w``, and
  exact rational arithmetic (fractions.Fraction) for published numbers.
"""

from __future__ import annotations

import json
from fractions import Fraction

import numpy as np
import pytest
from scipy.linalg import solve_discrete_are, solve_discrete_lyapunov

from certificates.polytope import Box
from certificates.tightening import (
    Ball,
    BoxSet,
    MatchedBox,
    minimal_rpi_outer,
    tighten_box,
    tighten_inputs,
    verify_rpi,
)

# --------------------------------------------------------------------------
# Systems and independent helpers
# --------------------------------------------------------------------------


def _double_integrator_dare() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The project's linear prior: dt = 0.05 double integrator, LQR K (Q = I, R = 1)."""
    A = np.array([[1.0, 0.05], [0.0, 1.0]])
    B = np.array([[0.0], [0.05]])
    P = solve_discrete_are(A, B, np.eye(2), np.eye(1))
    K = -np.linalg.solve(np.eye(1) + B.T @ P @ B, B.T @ P @ A)
    return A, B, K


def _rkkm05_system() -> tuple[np.ndarray, BoxSet]:
    A = np.array([[1.0, 1.0], [0.0, 1.0]])
    B = np.array([[1.0], [1.0]])
    K = -np.array([[1.17, 1.03]])
    return A + B @ K, BoxSet([-1.0, -1.0], [1.0, 1.0])


def _h_w_reference(W: object, C: np.ndarray) -> np.ndarray:
    """Support of W along the rows of C, written out independently of the module."""
    if isinstance(W, MatchedBox):
        # h(c) = max over v-box corners of c^T B v
        m = W.B.shape[1]
        corners = np.array(np.meshgrid(*[[-1.0, 1.0]] * m)).reshape(m, -1).T * W.radius
        return np.max(C @ (W.B @ corners.T), axis=1)
    if isinstance(W, Ball):
        return W.radius * np.sqrt(np.sum(C**2, axis=1))
    if isinstance(W, Box):
        return np.sum(np.where(C > 0, C * W.hi, C * W.lo), axis=1)
    raise TypeError(type(W))


def _truncated_support(A_K: np.ndarray, W: object, D: np.ndarray, n_terms: int = 2000) -> np.ndarray:
    """``sum_{i < n_terms} h_W((A_K^i)^T a)`` for the rows a of D (lower bound of h_{F_inf})."""
    total = np.zeros(len(D))
    rows = D.copy()  # rows a^T A_K^i
    for _ in range(n_terms):
        total += _h_w_reference(W, rows)
        rows = rows @ A_K
    return total


def _sample_w(W: object, rng: np.random.Generator, n: int) -> np.ndarray:
    """Random points of W, about half of them vertices (or boundary points of a ball)."""
    if isinstance(W, MatchedBox):
        m = W.B.shape[1]
        v = rng.uniform(-1.0, 1.0, (n, m))
        at_vertex = rng.random(n) < 0.5
        v[at_vertex] = np.sign(v[at_vertex])
        return (v * W.radius) @ W.B.T
    if isinstance(W, Ball):
        g = rng.standard_normal((n, W.d))
        g /= np.linalg.norm(g, axis=1, keepdims=True)
        r = np.where(rng.random(n) < 0.5, 1.0, rng.random(n) ** (1.0 / W.d))
        return W.radius * r[:, None] * g
    if isinstance(W, Box):
        u = rng.random((n, W.dim))
        at_vertex = rng.random(n) < 0.5
        u[at_vertex] = np.round(u[at_vertex])
        return W.lo + u * (W.hi - W.lo)
    raise TypeError(type(W))


def _circle(n: int) -> np.ndarray:
    t = 2 * np.pi * np.arange(n) / n
    return np.column_stack([np.cos(t), np.sin(t)])


def _cases() -> list[tuple[str, np.ndarray, object, float]]:
    A, B, K = _double_integrator_dare()
    A_K = A + B @ K
    A_rk, W_rk = _rkkm05_system()
    return [
        ("matched_box_double_integrator", A_K, MatchedBox(B, [0.94]), 1e-3),
        ("ball_double_integrator", A_K, Ball(0.01, 2), 1e-3),
        ("box_rkkm05", A_rk, W_rk, 1e-4),
    ]


CASES = _cases()
CASE_IDS = [c[0] for c in CASES]


# --------------------------------------------------------------------------
# Published example
# --------------------------------------------------------------------------


def test_published_rakovic2005_example() -> None:
    """Rakovic, Kerrigan, Kouramas, Mayne, IEEE TAC 50(3):406-410, 2005, eq. (15).

    PUBLISHED data: ``x+ = [[1, 1], [0, 1]] x + [1; 1] u + w``,
    ``u = -[1.17, 1.03] x``, ``W = {|w|_inf <= 1}``, accuracy
    ``eps = 5e-5``; the paper's result is ``s = 10`` and
    ``alpha ~ 1.9e-5``.

    Where these numbers come from: the paper itself was not accessible
    here. The data (A, B, K, W) and "alpha ~ 1.9e-5 like in [RKKM05]" at
    ``s = 10`` are from the Polyhedra.jl example "Minimal Robust Positively
    Invariant Set" (JuliaPolyhedra/Polyhedra.jl, examples/), whose test pins
    ``alpha_o(10) ~ 1.91907e-5``; ``eps = 5e-5`` is the threshold "as in the
    paper" of the Python/MATLAB reproduction in WestlifeX/Solo_walking
    (LMPC_walking/second_order/rmpc/mrpi). That ``s = 10`` is the smallest
    ``s`` for this eps is re-derived below in exact decimal rationals (not
    by the module), as is ``alpha(10) = 191907e-10`` exactly.
    """
    A_K, W = _rkkm05_system()
    Z = minimal_rpi_outer(A_K, W, eps=5e-5)
    assert Z.method == "rakovic2005"
    assert Z.s == 10
    assert Z.alpha == pytest.approx(1.91907e-5, rel=1e-8)
    assert Z.alpha >= 1.91907e-5  # rounded up, never down

    # Exact decimal-rational re-derivation of alpha(s) and M(s) for s = 9, 10.
    Aq = [[Fraction("-0.17"), Fraction("-0.03")], [Fraction("-1.17"), Fraction("-0.03")]]

    def mul(X, Y):
        return [[sum(X[i][k] * Y[k][j] for k in range(2)) for j in range(2)] for i in range(2)]

    powers = [[[Fraction(1), Fraction(0)], [Fraction(0), Fraction(1)]]]
    for _ in range(10):
        powers.append(mul(powers[-1], Aq))
    # W the unit box: h_W(c) = |c|_1; (A^s)^T (+-e_j) has entries +-row j of A^s.
    alpha = {s: max(abs(powers[s][j][0]) + abs(powers[s][j][1]) for j in range(2)) for s in (9, 10)}
    M = {s: max(sum(abs(powers[i][j][0]) + abs(powers[i][j][1]) for i in range(s)) for j in range(2))
         for s in (9, 10)}
    eps = Fraction(5, 100000)
    assert alpha[10] == Fraction(191907, 10**10)
    assert alpha[10] / (1 - alpha[10]) * M[10] <= eps  # s = 10 is admissible
    assert alpha[9] / (1 - alpha[9]) * M[9] > eps  # and s = 9 is not

    check = verify_rpi(Z, A_K, W, n_directions=720)
    assert check.condition_holds and check.exact
    assert check.sampled_min_margin >= -1e-12


def test_rakovic_exact_vertices_match_support() -> None:
    """Z of the published example as a polygon: its vertex maxima equal h_Z."""
    A_K, W = _rkkm05_system()
    Z = minimal_rpi_outer(A_K, W, eps=5e-5)
    V = Z.vertices_2d()
    D = _circle(500)
    np.testing.assert_allclose((D @ V.T).max(axis=1), Z.support(D), atol=1e-12)


# --------------------------------------------------------------------------
# Closed-form scalar case
# --------------------------------------------------------------------------


@pytest.mark.parametrize("a", [0.5, -0.8, 0.0])
@pytest.mark.parametrize("kind", ["box", "matched", "ball"])
def test_scalar_closed_form(a: float, kind: str) -> None:
    """CLOSED FORM (not published): e+ = a e + w, |w| <= 0.3 has mRPI [-0.3/(1-|a|), 0.3/(1-|a|)]."""
    w_max, eps = 0.3, 1e-4
    W = {"box": BoxSet([-w_max], [w_max]), "matched": MatchedBox(np.array([[1.0]]), [w_max]),
         "ball": Ball(w_max, 1)}[kind]
    Z = minimal_rpi_outer(np.array([[a]]), W, eps=eps)
    assert Z.method == ("rakovic2005" if kind == "box" else "ellipsoidal_tail")
    exact = w_max / (1 - abs(a))
    for direction in (1.0, -1.0):
        h = Z.support(np.array([direction]))
        assert exact - 1e-12 <= h <= exact + eps + 1e-12
    check = verify_rpi(Z, np.array([[a]]), W)
    assert check.condition_holds and check.exact


# --------------------------------------------------------------------------
# Outer approximation and invariance
# --------------------------------------------------------------------------


@pytest.mark.parametrize("name,A_K,W,eps", CASES, ids=CASE_IDS)
def test_support_against_long_truncated_sum(name: str, A_K: np.ndarray, W: object, eps: float) -> None:
    """F_2000 subset F_inf subset Z subset F_inf (+) eps B_inf, seen through support functions."""
    Z = minimal_rpi_outer(A_K, W, eps=eps)
    D = np.vstack([np.eye(2), -np.eye(2), _circle(360)])
    h_z = Z.support(D)
    h_trunc = _truncated_support(A_K, W, D, 2000)
    # the tail beyond 2000 terms is below 1e-30 for these A_K (spectral radius <= 0.96)
    assert np.all(h_z >= h_trunc - 1e-12)
    assert np.all(h_z <= h_trunc + eps * np.abs(D).sum(axis=1) + 1e-12)


@pytest.mark.parametrize("name,A_K,W,eps", CASES, ids=CASE_IDS)
def test_verify_rpi_condition_and_sampled_directions(name: str, A_K: np.ndarray, W: object,
                                                    eps: float) -> None:
    Z = minimal_rpi_outer(A_K, W, eps=eps)
    check = verify_rpi(Z, A_K, W, n_directions=1440)
    assert check.method == Z.method
    assert check.condition_holds
    assert check.exact
    assert check.condition_margin >= 0
    assert check.sampled_min_margin >= -1e-12
    assert check.n_directions == 1440
    json.dumps(check.to_dict())


@pytest.mark.parametrize("name,A_K,W,eps", CASES, ids=CASE_IDS)
def test_monte_carlo_error_never_leaves_z(name: str, A_K: np.ndarray, W: object, eps: float) -> None:
    """e+ = A_K e + w from e = 0 with random (half vertex) w, plus worst-case sequences."""
    rng = np.random.default_rng(42)
    Z = minimal_rpi_outer(A_K, W, eps=eps)
    D = _circle(128)
    h_z = Z.support(D)
    e = np.zeros((200, 2))
    worst = np.full(len(D), -np.inf)
    for _ in range(1200):
        e = e @ A_K.T + _sample_w(W, rng, len(e))
        worst = np.maximum(worst, (e @ D.T).max(axis=0))
    assert np.all(worst <= h_z + 1e-12)
    # Worst case along each direction a: w_t maximising a^T A_K^(N-1-t) w_t drives
    # a^T e_N to sum_{j<N} h_W((A_K^j)^T a), the boundary of F_N.
    N = 400
    for a, h in zip(D[::8], h_z[::8]):
        e = np.zeros(2)
        for t in range(N):
            c = a @ np.linalg.matrix_power(A_K, N - 1 - t)
            if isinstance(W, MatchedBox):
                w = W.B @ (np.sign(c @ W.B) * W.radius)
            elif isinstance(W, Ball):
                w = W.radius * c / max(np.linalg.norm(c), 1e-300)
            else:
                w = np.where(c > 0, W.hi, W.lo)
            e = A_K @ e + w
        assert a @ e <= h + 1e-12
        assert a @ e >= h - eps * np.abs(a).sum() - 1e-9  # and Z is not much larger


def test_outer_polytope_contains_z_and_is_tight_on_its_directions() -> None:
    name, A_K, W, eps = CASES[0]
    Z = minimal_rpi_outer(A_K, W, eps=eps)
    poly = Z.outer_polytope()
    assert poly.A.shape == (4 + 64, 2)
    # points of Z: F_s points from random w sequences plus a tail-ellipsoid point
    rng = np.random.default_rng(3)
    pts = np.zeros((300, 2))
    for i in range(Z.s):
        pts += _sample_w(W, rng, 300) @ np.linalg.matrix_power(A_K, i).T
    assert np.all(poly.contains(pts, tol=1e-12))
    np.testing.assert_allclose(poly.support(poly.A[:8]), Z.support(poly.A[:8]), rtol=1e-7, atol=1e-9)
    V = Z.vertices_2d(n_directions=64)
    assert len(V) >= 3 and np.all(poly.contains(V, tol=1e-9))
    poly3 = minimal_rpi_outer(np.diag([0.5, 0.2, -0.3]), Ball(1.0, 3), eps=1e-3).outer_polytope()
    assert poly3.A.shape == (6 + 12, 3)


def test_method_choice_and_errors() -> None:
    A, B, K = _double_integrator_dare()
    A_K = A + B @ K
    W = MatchedBox(B, [0.94])
    assert W.is_degenerate
    assert minimal_rpi_outer(A_K, W).method == "ellipsoidal_tail"
    with pytest.raises(ValueError, match="interior"):
        minimal_rpi_outer(A_K, W, method="rakovic2005")
    # the published box also works with the ellipsoidal tail
    A_rk, W_rk = _rkkm05_system()
    Ze = minimal_rpi_outer(A_rk, W_rk, eps=1e-4, method="ellipsoidal_tail")
    Zr = minimal_rpi_outer(A_rk, W_rk, eps=1e-4)
    D = _circle(90)
    assert np.max(np.abs(Ze.support(D) - Zr.support(D))) <= 2e-4 * np.sqrt(2)
    with pytest.raises(ValueError, match=r"spectral radius 1 >= 1"):
        minimal_rpi_outer(A, W)  # open-loop double integrator: eigenvalue 1
    with pytest.raises(ValueError, match="spectral radius 1.2"):
        minimal_rpi_outer(np.array([[1.2, 0.0], [0.0, 0.1]]), Ball(1.0, 2))
    with pytest.raises(ValueError, match="s_max"):
        minimal_rpi_outer(A_K, W, eps=1e-3, s_max=5)
    with pytest.raises(ValueError, match="dimension"):
        minimal_rpi_outer(A_K, Ball(1.0, 3))


def test_scaled_lyapunov_for_slow_nearly_defective_dynamics() -> None:
    """A_K with a double eigenvalue 0.99 and strong coupling: the plain Lyapunov P
    contracts only at a rate near 1, the scaled one (A_K / r) does better; Z stays sound."""
    A_K = np.array([[0.99, 0.5], [0.0, 0.99]])
    W = Ball(1e-4, 2)
    eps = 1e-2
    Z = minimal_rpi_outer(A_K, W, eps=eps, s_max=20000)
    P0 = solve_discrete_lyapunov(A_K.T, np.eye(2))
    lam0 = np.sqrt(np.max(np.real(np.linalg.eigvals(np.linalg.solve(P0, A_K.T @ P0 @ A_K)))))
    assert Z.lam is not None and 0.99 < Z.lam < lam0 < 1
    check = verify_rpi(Z, A_K, W, n_directions=360)
    assert check.condition_holds and check.exact and check.sampled_min_margin >= -1e-12
    D = _circle(90)
    h_trunc = _truncated_support(A_K, W, D, 4000)
    h_z = Z.support(D)
    assert np.all(h_z >= h_trunc - 1e-12)
    assert np.all(h_z <= h_trunc + eps * np.abs(D).sum(axis=1) + 1e-12)


def test_matched_box_support_and_max_norm() -> None:
    rng = np.random.default_rng(8)
    B = rng.standard_normal((3, 2))
    W = MatchedBox(B, [0.5, 2.0])
    C = rng.standard_normal((50, 3))
    # LP-free reference: the support of B (v-box) is the max over its 4 vertex images
    corners = np.array([[sx * 0.5, sy * 2.0] for sx in (-1, 1) for sy in (-1, 1)]) @ B.T
    np.testing.assert_allclose(W.support(C), (C @ corners.T).max(axis=1), atol=1e-12)
    M = rng.standard_normal((3, 3))
    L = rng.standard_normal((3, 3))
    P = L @ L.T + np.eye(3)
    # dense grid of the v-box: a lower bound that reaches the corners
    g = np.linspace(-1, 1, 41)
    V = np.array([[a * 0.5, b * 2.0] for a in g for b in g]) @ B.T @ M.T
    grid_max = np.sqrt(np.max(np.einsum("ki,ij,kj->k", V, P, V)))
    assert W.max_norm_after(M, P) == pytest.approx(grid_max, rel=1e-12)
    ball = Ball(0.7, 3)
    dirs = rng.standard_normal((20000, 3))
    dirs = 0.7 * dirs / np.linalg.norm(dirs, axis=1, keepdims=True) @ M.T
    sampled = np.sqrt(np.max(np.einsum("ki,ij,kj->k", dirs, P, dirs)))
    assert sampled <= ball.max_norm_after(M, P) <= sampled * 1.01


def test_tighten_box_with_a_box_tube() -> None:
    tube = Box([-0.5, -0.2], [0.5, 0.3])  # h(e_i) = hi_i, h(-e_i) = -lo_i
    ok = tighten_box([-2.0, -1.0], [2.0, 1.0], tube, names=["roll", "roll_rate"])
    assert ok.feasible and ok.reason is None
    np.testing.assert_allclose(ok.lo, [-1.5, -0.8])
    np.testing.assert_allclose(ok.hi, [1.5, 0.7])
    np.testing.assert_allclose(ok.margins, [3.0, 1.5])
    np.testing.assert_allclose(ok.polytope.vertices()[0], [-1.5, -0.8])
    bad = tighten_box([-2.0, -0.1], [2.0, 0.1], tube, names=["roll", "roll_rate"])
    assert not bad.feasible
    assert bad.reason == ("x_max[1] - h_Z(e_1) = -0.2 < x_min[1] + h_Z(-e_1) = 0.1: "
                          "the tube is wider than X by 0.3 along roll_rate")
    np.testing.assert_allclose(bad.margins, [3.0, -0.3])
    json.dumps(bad.to_dict())


def test_tighten_box_infeasible_with_big_disturbance() -> None:
    A, B, K = _double_integrator_dare()
    A_K = A + B @ K
    Z = minimal_rpi_outer(A_K, MatchedBox(B, [5.0]), eps=1e-3)
    h_ref = _truncated_support(A_K, MatchedBox(B, [5.0]), np.eye(2), 2000)  # the tube's half-widths
    x_max = np.array([10.0, 1.0])
    res = tighten_box(-x_max, x_max, Z, names=["roll", "roll_rate"])
    assert not res.feasible
    assert h_ref[1] > 1.0  # the tube alone is wider than X along roll_rate
    assert "along roll_rate" in res.reason and "along roll " not in res.reason
    assert f"by {2 * Z.support(np.array([0.0, 1.0])) - 2.0:.3g} along roll_rate" in res.reason
    assert res.margins[0] == pytest.approx(20.0 - 2 * h_ref[0], abs=2e-3)
    assert res.margins[1] == pytest.approx(2.0 - 2 * h_ref[1], abs=2e-3)
    d = res.to_dict()
    assert d["feasible"] is False and isinstance(d["lo"][0], float)
    json.dumps(d)


def test_tighten_inputs_with_a_box_tube_and_rpi_set() -> None:
    tube = Box([-0.5, -0.2], [0.5, 0.4])
    K = np.array([[-1.0, -2.0]])
    # h_Z(K^T) = max over corners of K z: -1*(-0.5) + -2*(-0.2) = 0.9; h_Z(-K^T) = 0.5 + 0.8 = 1.3
    res = tighten_inputs([2.0], K, tube, names=["aileron"])
    assert res.feasible
    np.testing.assert_allclose(res.hi, [2.0 - 0.9])
    np.testing.assert_allclose(res.lo, [-2.0 + 1.3])
    np.testing.assert_allclose(res.u_max, [0.7])
    np.testing.assert_allclose(res.margins, [1.1, 0.7])
    bad = tighten_inputs([1.0], K, tube, names=["aileron"])
    assert not bad.feasible
    assert bad.reason == ("-u_prime[0] + h_Z(-K_0^T) = 0.3 >= 0: the tube K Z needs 1.3 of the 1 "
                          "that U' leaves along -aileron (short by 0.3)")
    assert "+aileron" not in bad.reason  # the upper face still has 0.1 left
    # with the RPI set of the matched double integrator the input tube exceeds U'
    A, B, Kd = _double_integrator_dare()
    Z = minimal_rpi_outer(A + B @ Kd, MatchedBox(B, [0.94]), eps=1e-3)
    h_ref = _truncated_support(A + B @ Kd, MatchedBox(B, [0.94]), Kd, 2000)[0]
    res = tighten_inputs([0.285], Kd, Z)
    assert not res.feasible
    assert res.hi[0] == pytest.approx(0.285 - h_ref, abs=1e-3 * np.abs(Kd).sum() + 1e-9)
    assert f"needs {Z.support(Kd[0]):.3g} of the 0.285" in res.reason
    json.dumps(res.to_dict())


# --------------------------------------------------------------------------
# Issue #10: proven RPI sets, proven support values, sound tightening
# --------------------------------------------------------------------------
#
# References: exact Fractions (powers of A_K by iterated rational_matmul, the
# support of W in closed form) and mpmath at 50 digits (the ellipsoidal tail
# rho sqrt(a^T P^-1 a), P-norms of the vertex images).

import dataclasses  # noqa: E402
import itertools  # noqa: E402

import mpmath as mp  # noqa: E402

from certificates.exact import rational_matmul, to_rational  # noqa: E402
from certificates.rounding import float_down  # noqa: E402
from certificates.tightening import exact_closed_loop  # noqa: E402

mp.mp.dps = 50


def _mpf(q) -> mp.mpf:
    q = Fraction(q)
    return mp.mpf(q.numerator) / q.denominator


def _exact_hw(W: object, c: np.ndarray) -> mp.mpf:
    """h_W(c) for an exact row c (Fractions), in mpmath (exact for polytopes up to 50 digits)."""
    if isinstance(W, MatchedBox):
        Bq = to_rational(W.B)
        return sum((_mpf(Fraction(float(W.radius[j]))) * abs(_mpf(sum((c[t] * Bq[t, j] for t in range(len(c))), Fraction(0))))
                    for j in range(Bq.shape[1])), mp.mpf(0))
    if isinstance(W, Ball):
        return mp.mpf(W.radius) * mp.sqrt(_mpf(sum((v * v for v in c), Fraction(0))))
    return sum((_mpf(max(v * Fraction(float(h)), v * Fraction(float(lo)))) for v, lo, h in zip(c, W.lo, W.hi)), mp.mpf(0))


def _reference_support(Z, A_K_exact: np.ndarray, W: object, a: np.ndarray) -> mp.mpf:
    """h_Z(a) from Z's parameters with exact F_s (iterated rational products) and an mpmath tail."""
    row = to_rational(a.reshape(1, -1))
    fs = mp.mpf(0)
    for _ in range(Z.s):
        fs += _exact_hw(W, row[0])
        row = rational_matmul(row, A_K_exact)
    if Z.method == "rakovic2005":
        return fs / (1 - _mpf(Fraction(Z.alpha)))
    P = mp.matrix([[mp.mpf(float(v)) for v in r] for r in Z.P])
    am = mp.matrix([[mp.mpf(float(v))] for v in a])
    return fs + mp.mpf(Z.rho) * mp.sqrt((am.T * mp.inverse(P) * am)[0, 0])


def _proof_cases():
    A, B, K = _double_integrator_dare()
    A_rk, W_rk = _rkkm05_system()
    rot = 0.95 * np.array([[0.5, -np.sqrt(3) / 2], [np.sqrt(3) / 2, 0.5]])  # |A_K| has spectral radius 1.3: wide intervals
    rng = np.random.default_rng(31)
    A3, B3 = _random_closed_loop(rng, 3, 2)
    return [
        ("matched_exact_A_K", exact_closed_loop(A, B, K), MatchedBox(B, [0.94]), 1e-3),
        ("ball_float_A_K", A + B @ K, Ball(0.01, 2), 1e-3),
        ("box_rkkm05", A_rk, W_rk, 1e-4),
        ("rotation_ball", rot, Ball(0.01, 2), 1e-3),
        ("random_d3_m2_matched", A3, MatchedBox(B3, [0.1, 0.3]), 1e-3),
    ]


def _random_closed_loop(rng, d, m):
    from tests.conftest import random_stabilisable

    A, B = random_stabilisable(rng, d, m)
    P = solve_discrete_are(A, B, np.eye(d), np.eye(m))
    K = -np.linalg.solve(np.eye(m) + B.T @ P @ B, B.T @ P @ A)
    return exact_closed_loop(A, B, K), B


PROOF_CASES = _proof_cases()
PROOF_IDS = [c[0] for c in PROOF_CASES]


def _as_fractions(A_K) -> np.ndarray:
    return A_K if np.asarray(A_K).dtype == object else to_rational(A_K)


@pytest.mark.parametrize("name,A_K,W,eps", PROOF_CASES, ids=PROOF_IDS)
def test_rpi_parameters_are_proven_and_verified_exactly(name, A_K, W, eps):
    Z = minimal_rpi_outer(A_K, W, eps=eps)
    check = verify_rpi(Z, A_K, W, n_directions=90)
    assert check.condition_holds and check.exact
    assert np.array_equal(Z.A_K_exact.to_fractions(), _as_fractions(A_K))


@pytest.mark.parametrize("name,A_K,W,eps", PROOF_CASES, ids=PROOF_IDS)
def test_rpi_exact_check_rejects_a_too_small_parameter(name, A_K, W, eps):
    """The exact check accepts the real rho (alpha, lam) and rejects it made smaller by one part in 1e12."""
    Z = minimal_rpi_outer(A_K, W, eps=eps)
    assert verify_rpi(Z, A_K, W, n_directions=8).condition_holds
    if Z.method == "rakovic2005":
        bad = [dataclasses.replace(Z, alpha=Z.alpha * (1 - 1e-12))]
    else:
        bad = [dataclasses.replace(Z, rho=Z.rho * (1 - 1e-12))]
        # lam below the true contraction of P (the float value, not rounded up) fails the Lyapunov part
        Pf, Af = np.asarray(Z.P), np.asarray(Z.A_K)
        Li = np.linalg.inv(np.linalg.cholesky(Pf))
        lam_true = float(np.sqrt(np.max(np.linalg.eigvalsh(Li @ Af.T @ Pf @ Af @ Li.T))))
        bad.append(dataclasses.replace(Z, lam=lam_true * (1 - 1e-9)))
    for Zb in bad:
        chk = verify_rpi(Zb, A_K, W, n_directions=8)
        assert not chk.condition_holds and chk.exact


@pytest.mark.parametrize("name,A_K,W,eps", PROOF_CASES, ids=PROOF_IDS)
def test_support_upper_against_exact_fractions_and_mpmath(name, A_K, W, eps):
    Z = minimal_rpi_outer(A_K, W, eps=eps)
    d = Z.dim
    D = np.vstack([np.eye(d), -np.eye(d), np.random.default_rng(0).standard_normal((2, d))])
    up = Z.support_upper(D)
    Aq = _as_fractions(A_K)
    for a, u in zip(D, up):
        ref = _reference_support(Z, Aq, W, a)
        assert mp.mpf(u) >= ref
        assert (mp.mpf(u) - ref) / ref < 1e-11
    assert np.all(up >= Z.support(D) * (1 - 1e-12))
    assert isinstance(Z.support_upper(D[0]), float)


def test_max_norm_after_upper_against_mpmath():
    rng = np.random.default_rng(8)
    B = rng.standard_normal((3, 2))
    M = rng.standard_normal((3, 3))
    L = rng.standard_normal((3, 3))
    P = L @ L.T + np.eye(3)
    P = 0.5 * (P + P.T)
    Pm = mp.matrix(P.tolist())
    Mm = mp.matrix(M.tolist())
    W = MatchedBox(B, [0.5, 2.0])
    ref = max(mp.sqrt((x.T * Pm * x)[0, 0]) for x in (Mm * mp.matrix(v.reshape(-1, 1).tolist())
                                                       for v in (np.array(c) * W.radius @ B.T for c in itertools.product((-1.0, 1.0), repeat=2))))
    up = W.max_norm_after_upper(M, P)
    assert mp.mpf(up) >= ref and (mp.mpf(up) - ref) / ref < 1e-15
    ball = Ball(0.7, 3)
    E, _ = mp.eigsy(Mm.T * Pm * Mm)
    ref_b = mp.mpf(0.7) * mp.sqrt(max(E[i] for i in range(3)))
    up_b = ball.max_norm_after_upper(M, P)
    assert mp.mpf(up_b) >= ref_b and (mp.mpf(up_b) - ref_b) / ref_b < 1e-14
    box = BoxSet([-1.0, -0.5, -0.2], [1.0, 0.5, 0.3])
    assert box.max_norm_after_upper(M, P) >= box.max_norm_after(M, P)


def test_tightening_is_proven_and_rounded_the_safe_way():
    """X_r (+) Z subset X and U_r (+) K Z subset U' with the exact support of Z (mpmath reference)."""
    A, B, K = _double_integrator_dare()
    AKq = exact_closed_loop(A, B, K)
    W = MatchedBox(B, [0.05])
    Z = minimal_rpi_outer(AKq, W, eps=1e-4)
    x_max = np.array([np.pi / 6, np.pi / 3])
    xt = tighten_box(-x_max, x_max, Z)
    assert xt.feasible and xt.proven and xt.to_dict()["proven"]
    for i in range(2):
        e = np.eye(2)[i]
        assert _mpf(Fraction(xt.hi[i])) + _reference_support(Z, AKq, W, e) <= mp.mpf(x_max[i])
        assert _mpf(Fraction(xt.lo[i])) - _reference_support(Z, AKq, W, -e) >= -mp.mpf(x_max[i])
        assert xt.hi[i] == float_down(Fraction(x_max[i]) - Fraction(Z.support_upper(e)))
        assert xt.lo[i] == -float_down(Fraction(x_max[i]) - Fraction(Z.support_upper(-e)))
    ut = tighten_inputs([0.5], K, Z)
    assert ut.feasible and ut.proven
    assert _mpf(Fraction(ut.hi[0])) + _reference_support(Z, AKq, W, K[0]) <= mp.mpf(0.5)
    assert _mpf(Fraction(ut.lo[0])) - _reference_support(Z, AKq, W, -K[0]) >= -mp.mpf(0.5)
    assert ut.u_max[0] == min(ut.hi[0], -ut.lo[0])


def test_tightening_with_an_unproven_tube_is_not_feasible():
    class FloatOnlyTube:
        dim = 2

        def support(self, a):
            return 0.1 * np.linalg.norm(np.atleast_2d(a), axis=1)

    res = tighten_box([-1.0, -1.0], [1.0, 1.0], FloatOnlyTube())
    assert not res.feasible and not res.proven and "no proven support bound" in res.reason
    np.testing.assert_allclose(res.hi, [0.9, 0.9])
    resu = tighten_inputs([1.0], np.array([[1.0, 0.0]]), FloatOnlyTube())
    assert not resu.feasible and not resu.proven


def test_tightening_with_an_unbounded_proven_support_is_infeasible_not_an_error():
    class Unbounded:
        dim = 2

        def support(self, a):
            return np.full(len(np.atleast_2d(a)), np.inf)

        support_upper = support

    res = tighten_box([-1.0, -1.0], [1.0, 1.0], Unbounded())
    assert not res.feasible and res.proven and np.all(res.hi == -np.inf)
    assert not tighten_inputs([1.0], np.array([[1.0, 0.0]]), Unbounded()).feasible


def test_rpi_summary_reports_proven_half_widths():
    A, B, K = _double_integrator_dare()
    Z = minimal_rpi_outer(A + B @ K, MatchedBox(B, [0.94]), eps=1e-3)
    d = Z.to_dict()
    json.dumps(d)
    assert all(u >= f for u, f in zip(d["h_Z_plus_e_upper"], d["h_Z_plus_e"]))
    assert all(u >= f for u, f in zip(d["h_Z_minus_e_upper"], d["h_Z_minus_e"]))
