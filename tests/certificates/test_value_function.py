"""Quadratic bounds of V_m and the gradient map, against simulation and the DARE."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg as sla

from certificates.value_function import feedback_value, gradient_map, reference_input_value, riccati_value
from controller.governor import Reference
from controller.tracking_mpc import TrackingMPC
from tests.conftest import mp_gradient_map as _mp_gradient_map, mp_matrix as _m, random_stabilisable


def _cost(A, B, Q, R, Qf, x, U):
    """V(x, u) by simulating the prediction (independent of the condensed matrices)."""
    total, xi = 0.0, np.array(x, float)
    for u in U:
        total += xi @ Q @ xi + u @ R @ u
        xi = A @ xi + B @ u
    return total + xi @ Qf @ xi


@pytest.fixture
def plant():
    rng = np.random.default_rng(7)
    A, B = random_stabilisable(rng, 3, 2)
    Q = np.diag([1.0, 2.0, 0.5])
    R = np.diag([1.0, 0.3])
    P = sla.solve_discrete_are(A, B, Q, R)
    K = -np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
    return A, B, Q, R, P, K


def test_riccati_value_is_the_dare_fixed_point(plant):
    A, B, Q, R, P, _ = plant
    assert np.allclose(riccati_value(A, B, Q, R, P, 7), P, rtol=1e-9, atol=1e-9)
    # From a zero terminal cost it converges to the DARE solution.
    assert np.allclose(riccati_value(A, B, Q, R, np.zeros((3, 3)), 400), P, rtol=1e-6)


def test_feedback_and_zero_input_costs_match_simulation(plant):
    A, B, Q, R, P, K = plant
    rng = np.random.default_rng(1)
    N = 6
    PK = feedback_value(A, B, Q, R, 2 * P, K, N)
    M = reference_input_value(A, Q, 2 * P, N)
    for _ in range(5):
        x = rng.standard_normal(3)
        U, xi = [], x.copy()
        for _ in range(N):
            U.append(K @ xi)
            xi = A @ xi + B @ U[-1]
        assert x @ PK @ x == pytest.approx(_cost(A, B, Q, R, 2 * P, x, U), rel=1e-10)
        assert x @ M @ x == pytest.approx(_cost(A, B, Q, R, 2 * P, x, [np.zeros(2)] * N), rel=1e-10)


def test_gradient_map_matches_finite_differences(plant):
    A, B, Q, R, P, _ = plant
    rng = np.random.default_rng(2)
    N = 5
    G, H = gradient_map(A, B, Q, P, N)
    for _ in range(5):
        x = rng.standard_normal(3)
        U = rng.standard_normal((N, 2))
        h = 1e-6
        fd = np.array([(_cost(A, B, Q, R, P, x + h * e, U) - _cost(A, B, Q, R, P, x - h * e, U)) / (2 * h) for e in np.eye(3)])
        assert np.allclose(G @ x + H @ U.reshape(-1), fd, rtol=1e-6, atol=1e-6)


def test_constrained_value_between_riccati_and_feedback(paper_plant):
    """x^T P_ric x <= V_m(x) everywhere, and V_m(x) <= x^T P_K x where u = K x is admissible."""
    A, B = paper_plant
    Q, R = np.eye(2), np.eye(1)
    P = sla.solve_discrete_are(A, B, Q, R)
    K = -np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
    Qf = (1 + 1e-6) * P
    N, u_prime = 20, np.array([0.2854])
    mpc = TrackingMPC(A, B, Q, R, Qf, N, [np.pi / 4], u_prime, Reference.zero(2, 1))
    P_ric = riccati_value(A, B, Q, R, Qf, N)
    P_K = feedback_value(A, B, Q, R, Qf, K, N)
    alpha = u_prime[0] ** 2 / float((K @ np.linalg.solve(Qf, K.T))[0, 0])
    rng = np.random.default_rng(3)
    for _ in range(300):
        x = rng.uniform(-1, 1, 2) * rng.choice([0.05, 0.3, 1.0])
        V = mpc.solve(0, x, np.array([rng.uniform(-0.5, 0.5)])).value
        assert V >= x @ P_ric @ x * (1 - 1e-9)
        if x @ Qf @ x <= alpha:
            assert V <= x @ P_K @ x * (1 + 1e-9)


# ---------------------------------------------------------------------------- proven versions (issue #10)
#
# References: mpmath at 50 digits from the exact binary values of the inputs
# (Riccati recursion, feedback cost, condensed gradient map), independent of
# the exact dyadic code under test.

import mpmath as mp  # noqa: E402

from certificates import value_function as vf  # noqa: E402
from certificates.value_function import (  # noqa: E402
    exact_feedback_value,
    exact_gradient_map,
    exact_reference_input_value,
    riccati_lower_bound,
)
from certificates.verified import lambda_max_upper_dyadic  # noqa: E402

mp.mp.dps = 50


def _msym(M) -> mp.matrix:
    X = _m(M)
    return (X + X.T) / 2


def _mp_riccati(A, B, Q, R, Qf, N) -> mp.matrix:
    A_, B_, Q_, R_ = _m(A), _m(B), _msym(Q), _msym(R)
    P = _msym(Qf)
    for _ in range(N):
        S = R_ + B_.T * P * B_
        P = Q_ + A_.T * P * A_ - A_.T * P * B_ * mp.inverse(S) * B_.T * P * A_
        P = (P + P.T) / 2
    return P


def _mp_feedback(A, B, Q, R, Qf, K, N) -> mp.matrix:
    AK = _m(A) + _m(B) * _m(K)
    S = _msym(Q) + _m(K).T * _msym(R) * _m(K)
    P = _msym(Qf)
    for _ in range(N):
        P = S + AK.T * P * AK
    return P



def _mp_min_eig(M: mp.matrix):
    E, _ = mp.eigsy((M + M.T) / 2)
    return min(E[i] for i in range(E.rows))


def _mp_max_eig(M: mp.matrix):
    E, _ = mp.eigsy((M + M.T) / 2)
    return max(E[i] for i in range(E.rows))


def _mp_max_abs(M: mp.matrix):
    return max(abs(M[i, j]) for i in range(M.rows) for j in range(M.cols))


def _design(A, B, Q, R, scale=1.0 + 1e-6):
    P = sla.solve_discrete_are(A, B, Q, R)
    K = -np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
    Qf = scale * P
    return 0.5 * (Qf + Qf.T), K


def _plants():
    """The paper plant, random stabilisable plants (d in 2..4, m in 1..2) and adversarial ones."""
    out = []
    A = np.array([[1.0, 0.05], [0.0, 1.0]])
    B = np.array([[0.0], [0.05]])
    out.append(("paper", A, B, np.eye(2), np.eye(1), 20))
    rng = np.random.default_rng(11)
    for d, m in ((2, 1), (3, 1), (3, 2), (4, 2)):
        A, B = random_stabilisable(rng, d, m)
        out.append((f"random_d{d}_m{m}", A, B, np.diag(rng.uniform(0.2, 3.0, d)), np.diag(rng.uniform(0.2, 3.0, m)), 12))
    A, B = random_stabilisable(rng, 3, 1)
    out.append(("nearly_singular_Q", A, B, np.diag([1.0, 1e-9, 1e-12]), np.eye(1), 15))
    A, B = random_stabilisable(rng, 3, 2)
    T = np.diag([1.0, 1e3, 1e-3])  # badly scaled coordinates
    out.append(("ill_conditioned", T @ A @ np.linalg.inv(T), T @ B, np.diag([1e-4, 1.0, 1e4]), np.diag([1e-3, 1e2]), 10))
    return out


PLANTS = _plants()


@pytest.mark.parametrize("name,A,B,Q,R,N", PLANTS, ids=[p[0] for p in PLANTS])
def test_proven_riccati_lower_bound_against_mpmath(name, A, B, Q, R, N):
    """P_0 <= P_ric (mpmath, 50 digits) and close to it; the relative gap is ~1e-13."""
    Qf, _ = _design(A, B, Q, R)
    low = riccati_lower_bound(A, B, Q, R, Qf, N)
    assert low.proven and low.method.startswith("backward Riccati")
    assert np.array_equal(low.P, low.P.T)
    P_mp = _mp_riccati(A, B, Q, R, Qf, N)
    gap = P_mp - _m(low.P)
    assert _mp_min_eig(gap) >= 0  # P_0 <= P_ric exactly (to 50 digits)
    rel = _mp_max_eig(gap) / _mp_max_eig(P_mp)
    assert rel < 1e-10, f"relative gap {float(rel):.3g}"


def test_proven_lower_bound_holds_for_random_inputs(paper_plant):
    """x^T P_0 x <= V(x, u) for random x and input sequences u (V in mpmath)."""
    A, B = paper_plant
    Q, R = np.eye(2), np.eye(1)
    Qf, _ = _design(A, B, Q, R)
    N = 8
    P0 = _m(riccati_lower_bound(A, B, Q, R, Qf, N).P)
    rng = np.random.default_rng(5)
    A_, B_, Q_, R_, Qf_ = _m(A), _m(B), _m(Q), _m(R), _m(Qf)
    for _ in range(20):
        x = _m(rng.standard_normal((2, 1)))
        U = rng.standard_normal((N, 1)) * rng.choice([1e-3, 1.0, 10.0])
        V, xi = mp.mpf(0), x
        for u in U:
            u_ = _m(u.reshape(1, 1))
            V += (xi.T * Q_ * xi)[0, 0] + (u_.T * R_ * u_)[0, 0]
            xi = A_ * xi + B_ * u_
        V += (xi.T * Qf_ * xi)[0, 0]
        assert (x.T * P0 * x)[0, 0] <= V


def test_riccati_lower_bound_falls_back_to_Q(paper_plant, monkeypatch):
    """When no stage can be proven, V >= x^T Q x is the proven fallback (and it is labelled so)."""
    A, B = paper_plant
    Q, R = np.eye(2), np.eye(1)
    Qf, _ = _design(A, B, Q, R)
    monkeypatch.setattr(vf, "_SHIFTS", ())
    low = riccati_lower_bound(A, B, Q, R, Qf, 5)
    assert low.proven and low.method.startswith("fallback") and np.array_equal(low.P, Q)


@pytest.mark.parametrize("name,A,B,Q,R,N", PLANTS, ids=[p[0] for p in PLANTS])
def test_exact_feedback_value_and_c2_against_mpmath(name, A, B, Q, R, N):
    """The exact P_K equals the mpmath recursion; lambda_max_upper of it bounds the mpmath eigenvalue tightly."""
    Qf, K = _design(A, B, Q, R)
    PK = exact_feedback_value(A, B, Q, R, Qf, K, N)
    ref = _mp_feedback(A, B, Q, R, Qf, K, N)
    F = PK.to_fractions()
    diff = max(abs(mp.mpf(F[i, j].numerator) / F[i, j].denominator - ref[i, j]) for i in range(ref.rows) for j in range(ref.cols))
    assert diff <= mp.mpf(10) ** -40 * _mp_max_abs(ref)
    lam = _mp_max_eig(ref)
    c2 = lambda_max_upper_dyadic(PK)
    assert mp.mpf(c2) >= lam and (mp.mpf(c2) - lam) / lam < 1e-13
    # the float recursion agrees (it is what the plots use)
    np.testing.assert_allclose(PK.to_float(), feedback_value(A, B, Q, R, Qf, K, N), rtol=1e-8, atol=1e-10 * np.abs(PK.to_float()).max())


def test_exact_zero_input_cost_against_mpmath(paper_plant):
    A, B = paper_plant
    Q, R = np.eye(2), np.eye(1)
    Qf, _ = _design(A, B, Q, R)
    M = exact_reference_input_value(A, Q, Qf, 20)
    ref = _mp_feedback(A, B, Q, R, Qf, np.zeros((1, 2)), 20)
    assert mp.mpf(lambda_max_upper_dyadic(M)) >= _mp_max_eig(ref)
    np.testing.assert_allclose(M.to_float(), reference_input_value(A, Q, Qf, 20), rtol=1e-12)


@pytest.mark.parametrize("name,A,B,Q,R,N", PLANTS, ids=[p[0] for p in PLANTS])
def test_exact_gradient_map_against_mpmath_condensation(name, A, B, Q, R, N):
    Qf, _ = _design(A, B, Q, R)
    G, H = exact_gradient_map(A, B, Q, Qf, N)
    Gm, Hm = _mp_gradient_map(A, B, Q, Qf, N)
    for X, Xm in ((G, Gm), (H, Hm)):
        F = X.to_fractions()
        diff = max(abs(mp.mpf(F[i, j].numerator) / F[i, j].denominator - Xm[i, j]) for i in range(Xm.rows) for j in range(Xm.cols))
        assert diff <= mp.mpf(10) ** -40 * _mp_max_abs(Xm)
    Gf, Hf = gradient_map(A, B, Q, Qf, N)
    np.testing.assert_allclose(G.to_float(), Gf, rtol=1e-6, atol=1e-9 * np.abs(Gf).max())
    np.testing.assert_allclose(H.to_float(), Hf, rtol=1e-6, atol=1e-9 * np.abs(Hf).max())
