"""Tests for certificates.direct (the direct invariance route), against independent computations.

Independent references used here:

- the finite-horizon Riccati recursion from ``Q_f`` and scipy's DARE, written out in this file
  (the module condenses the QP and solves with a Cholesky factor);
- the box QP of ``e:MPC`` solved by the project's ``TrackingMPC`` (DAQP);
- the exact minimiser of the condensed QP in rational arithmetic (an elimination written here);
- the condensed ``H L + F_x`` in floats (the module uses a costate recursion);
- dense and adversarial sampling (vertices of S, vertices of W_d, LP extreme points) and
  closed-loop simulations, also through the MPC itself;
- the LP optimum by vertex enumeration in mpmath at 50 digits.
"""

from __future__ import annotations

import itertools
import json
from fractions import Fraction

import mpmath as mp
import numpy as np
import pytest
from scipy.linalg import solve_discrete_are
from scipy.optimize import linprog

from certificates.conditions import CERTIFIED, INCONCLUSIVE, REFUTED
from certificates.direct import (
    PREMISES,
    direct_invariance,
    gradient_residual,
    law_error_bound,
    linear_region,
    nonlinear_not_covered,
    prove_S,
    proven_max,
    unconstrained_law,
)
from certificates.tightening import MatchedBox, minimal_rpi_outer
from certificates.verified import Dyadic
from controller.governor import Reference
from controller.tracking_mpc import TrackingMPC
from tests.conftest import exact_solve, random_stabilisable

# --------------------------------------------------------------------------
# Plants and independent helpers
# --------------------------------------------------------------------------

WING_A = np.array([[1.0, 0.05], [0.0, 1.0]])
WING_B = np.array([[0.0], [0.05]])
WING_X = (np.array([-np.pi / 6, -np.pi / 3]), np.array([np.pi / 6, np.pi / 3]))
U_MAX = np.pi / 4


def _dare(A, B, Q, R):
    P = solve_discrete_are(A, B, Q, R)
    return P, -np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)


def _riccati_law(A, B, Q, R, Q_f, N):
    """``L`` (N m, d) of the open-loop optimum: ``u_j = K_j x_j``, ``K_j`` from the backward recursion."""
    P, gains = Q_f, []
    for _ in range(N):
        K = -np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
        P = Q + A.T @ P @ (A + B @ K)
        gains.append(K)
    gains.reverse()  # gains[j] = K_j
    Phi, rows = np.eye(A.shape[0]), []
    for K in gains:
        rows.append(K @ Phi)
        Phi = (A + B @ K) @ Phi
    return np.vstack(rows)


def _condensed_float(A, B, Q, R, Q_f, N):
    """``H``, ``F_x`` by summing over the prediction ``x_i = A^i x + sum_j A^{i-1-j} B u_j``."""
    d, m = B.shape
    H = np.zeros((N * m, N * m))
    F = np.zeros((N * m, d))
    pw = [np.linalg.matrix_power(A, k) for k in range(N + 1)]
    for i in range(1, N + 1):
        Qi = Q_f if i == N else Q
        for j in range(i):
            Gj = pw[i - 1 - j] @ B
            F[j * m:(j + 1) * m] += 2 * Gj.T @ Qi @ pw[i]
            for k in range(i):
                H[j * m:(j + 1) * m, k * m:(k + 1) * m] += 2 * Gj.T @ Qi @ pw[i - 1 - k] @ B
    H += 2 * np.kron(np.eye(N), R)
    return H, F


def _fr(M):
    return [[Fraction(float(v)) for v in row] for row in np.atleast_2d(M)]


def _fmat(X, Y):
    return [[sum((X[i][t] * Y[t][j] for t in range(len(Y))), Fraction(0)) for j in range(len(Y[0]))]
            for i in range(len(X))]


def _exact_law(A, B, Q, R, Q_f, N):
    """``L* = -H^{-1} F_x`` in exact rationals (exact condensation, Gauss-Jordan elimination)."""
    d, m = B.shape
    Aq, Bq, Qq, Rq, Qfq = (_fr(M) for M in (A, B, Q, R, Q_f))
    eye = [[Fraction(int(i == j)) for j in range(d)] for i in range(d)]
    pw = [eye]
    for _ in range(N):
        pw.append(_fmat(Aq, pw[-1]))
    n = N * m
    H = [[Fraction(0)] * n for _ in range(n)]
    F = [[Fraction(0)] * d for _ in range(n)]
    for i in range(1, N + 1):
        Qi = Qfq if i == N else Qq
        for j in range(i):
            GjT = [list(r) for r in zip(*_fmat(pw[i - 1 - j], Bq))]
            Fx = _fmat(_fmat(GjT, Qi), pw[i])
            for a in range(m):
                for b in range(d):
                    F[j * m + a][b] += 2 * Fx[a][b]
            for k in range(i):
                Hb = _fmat(_fmat(GjT, Qi), _fmat(pw[i - 1 - k], Bq))
                for a in range(m):
                    for b in range(m):
                        H[j * m + a][k * m + b] += 2 * Hb[a][b]
    for j in range(N):
        for a in range(m):
            for b in range(m):
                H[j * m + a][j * m + b] += 2 * Rq[a][b]
    return exact_solve(H, [[-v for v in row] for row in F])


def _region(L, m, u_max, u_prime, ua_max, eps_L, lo, hi):
    """``C = O' ∩ X`` as rows ``F x <= b``, written out from a law computed in this file."""
    d = L.shape[1]
    rows, bounds = [np.eye(d), -np.eye(d)], [hi, -lo]
    bnd = np.array([(u_max[i] - ua_max[i]) if j == 0 else u_prime[i] for j in range(len(L) // m)
                    for i in range(m)]) - eps_L
    rows += [L, -L]
    bounds += [bnd, bnd]
    return np.vstack(rows), np.concatenate(bounds)


def _lp_extreme_points(F, g, n, rng):
    """Maximisers of random linear functions over ``{F x <= g}`` (vertices, for any d)."""
    pts = []
    for _ in range(n):
        c = rng.standard_normal(F.shape[1])
        res = linprog(-c, A_ub=F, b_ub=g, bounds=[(None, None)] * F.shape[1], method="highs")
        assert res.status == 0
        pts.append(res.x)
    return np.array(pts)


def _samples_in(F, g, lo, hi, n, rng):
    """Uniform samples of ``{F x <= g}`` by rejection from the box."""
    out = []
    while len(out) < n:
        X = rng.uniform(lo, hi, size=(4000, len(lo)))
        out.extend(X[np.all(X @ F.T <= g, axis=1)])
    return np.array(out[:n])


def _sample_Z(A_0, W, n_terms, n, rng):
    """Points of ``F_s = sum_{i<s} A_0^i W`` (inside every RPI set), the w's at vertices of W."""
    V = W.vertices()
    x = np.zeros((n, A_0.shape[0]))
    for _ in range(n_terms):
        x = x @ A_0.T + V[rng.integers(len(V), size=n)]
    return x


def _wing(total, Q_f=None, N=20):
    ua = hs = total / 2
    Q, R = np.eye(2), np.eye(1)
    if Q_f is None:
        Q_f, _ = _dare(WING_A, WING_B, Q, R)
    return direct_invariance(WING_A, WING_B, Q, R, Q_f, N, [U_MAX], [U_MAX - ua], [ua], [hs], *WING_X)


@pytest.fixture(scope="module")
def wing_routes():
    return {t: _wing(t) for t in (0.01, 0.02, 0.05, 0.1, 0.2, 0.3, 0.6)}


@pytest.fixture(scope="module")
def plant3():
    """A 3-state, 2-input plant used nowhere else (seeded), with its route."""
    rng = np.random.default_rng(20240611)
    A, B = random_stabilisable(rng, 3, 2)
    Q, R = np.diag([1.0, 2.0, 0.5]), np.array([[1.0, 0.2], [0.2, 2.0]])
    Q_f, _ = _dare(A, B, Q, R)
    lo, hi = -np.array([1.0, 1.5, 2.0]), np.array([1.2, 1.5, 1.0])
    u_max, ua, hs = np.array([1.0, 0.8]), np.array([0.14, 0.07]), np.array([0.07, 0.14])
    route = direct_invariance(A, B, Q, R, Q_f, 15, u_max, u_max - ua, ua, hs, lo, hi)
    return {"A": A, "B": B, "Q": Q, "R": R, "Q_f": Q_f, "N": 15, "lo": lo, "hi": hi, "u_max": u_max, "ua": ua,
            "hs": hs, "route": route}


def _W_d(route, B):
    return MatchedBox(B, np.asarray(route.details["disturbance"]["W_d_radius"]))


# --------------------------------------------------------------------------
# (1) The law
# --------------------------------------------------------------------------


def test_K0_is_the_finite_horizon_riccati_gain_and_the_dare_gain_when_Q_f_is_P():
    Q, R = np.eye(2), np.eye(1)
    P, K_dare = _dare(WING_A, WING_B, Q, R)
    for Q_f, N in ((Q, 5), (np.diag([3.0, 0.5]), 12), (P, 20)):
        L = unconstrained_law(WING_A, WING_B, Q, R, Q_f, N)
        ref = _riccati_law(WING_A, WING_B, Q, R, Q_f, N)
        np.testing.assert_allclose(L, ref, rtol=1e-10, atol=1e-12)
    route = _wing(0.02)
    np.testing.assert_allclose(route.K_0, K_dare, rtol=1e-10)
    np.testing.assert_allclose(route.A_0, WING_A + WING_B @ K_dare, rtol=1e-10, atol=1e-14)


def test_K0_of_a_multi_input_plant_is_the_riccati_gain(plant3):
    p = plant3
    ref = _riccati_law(p["A"], p["B"], p["Q"], p["R"], p["Q"], 7)
    L = unconstrained_law(p["A"], p["B"], p["Q"], p["R"], p["Q"], 7)
    np.testing.assert_allclose(L, ref, rtol=1e-9, atol=1e-12)
    _, K = _dare(p["A"], p["B"], p["Q"], p["R"])
    np.testing.assert_allclose(p["route"].K_0, K, rtol=1e-9, atol=1e-12)


def test_costate_residual_equals_the_condensed_gradient_residual():
    rng = np.random.default_rng(3)
    A, B = random_stabilisable(rng, 3, 2)
    Q, R, Q_f, N = np.eye(3), np.diag([1.0, 3.0]), np.diag([2.0, 1.0, 4.0]), 6
    L = rng.standard_normal((N * 2, 3))
    H, F = _condensed_float(A, B, Q, R, Q_f, N)
    G = np.vstack([g.to_float() for g in gradient_residual(A, B, Q, R, Q_f, L)])
    np.testing.assert_allclose(G, H @ L + F, rtol=1e-10, atol=1e-10 * np.max(np.abs(H @ L)))


def test_eps_L_bounds_the_error_of_a_float_law_against_the_exact_minimiser():
    Q, R, Q_f, N = np.eye(2), np.array([[2.0]]), np.diag([1.5, 1.0]), 3
    lo, hi = WING_X
    L_star = _exact_law(WING_A, WING_B, Q, R, Q_f, N)
    corners = [np.array([a, b]) for a in (lo[0], hi[0]) for b in (lo[1], hi[1])]
    L0 = unconstrained_law(WING_A, WING_B, Q, R, Q_f, N)
    rng = np.random.default_rng(0)
    for L, tiny in ((L0, True), (L0 + 1e-7 * rng.standard_normal(L0.shape), False)):
        bound = law_error_bound(WING_A, WING_B, Q, R, Q_f, L, lo, hi)
        worst = Fraction(0)
        for x in corners:  # |(L* - L) x|_2 is convex: its maximum over X is at a corner
            xq = [Fraction(float(v)) for v in x]
            err = [sum(((L_star[r][t] - Fraction(float(L[r, t]))) * xq[t] for t in range(2)), Fraction(0))
                   for r in range(N)]
            worst = max(worst, sum((e * e for e in err), Fraction(0)))
        assert Fraction(bound.eps_L) ** 2 >= worst
        assert bound.lambda_min_R_lower <= 2.0 and bound.lambda_min_H_lower <= 4.0
        if tiny:
            assert bound.eps_L < 1e-13
        else:
            assert bound.eps_L < 1e4 * float(worst) ** 0.5


def test_law_error_is_not_proven_for_an_indefinite_terminal_weight():
    bound = law_error_bound(WING_A, WING_B, np.eye(2), np.eye(1), -np.eye(2), np.zeros((3, 2)), *WING_X)
    assert bound.eps_L is None and "Q_f" in bound.reason


# --------------------------------------------------------------------------
# (2) The MPC's QP is the linear law on O'
# --------------------------------------------------------------------------


def test_tracking_mpc_returns_K0_x_unconstrained_on_O_prime(wing_routes):
    route = wing_routes[0.3]
    ua, N = 0.15, 20
    Q, R = np.eye(2), np.eye(1)
    P, _ = _dare(WING_A, WING_B, Q, R)
    L = _riccati_law(WING_A, WING_B, Q, R, P, N)
    eps_L = route.details["law"]["eps_L"]
    F, g = _region(L, 1, [U_MAX], [U_MAX - ua], [ua], eps_L, *WING_X)
    rng = np.random.default_rng(1)
    xs = _samples_in(F, g, *WING_X, 150, rng)
    xs = np.vstack([xs, _lp_extreme_points(F, g, 10, rng) * (1 - 1e-9)])
    mpc = TrackingMPC(WING_A, WING_B, Q, R, P, N, [U_MAX], [U_MAX - ua], Reference.zero(2, 1))
    for k, x in enumerate(xs):
        u_a = np.array([ua if k % 3 == 0 else -ua if k % 3 == 1 else rng.uniform(-ua, ua)])
        sol = mpc.solve(1, x, u_a)
        np.testing.assert_allclose(sol.u[0], route.K_0 @ x, atol=1e-9)
        np.testing.assert_allclose(sol.u.reshape(-1), L @ x, atol=1e-9)
        assert np.max(np.abs(sol.lam)) <= 1e-9
    # The module's C is the same region (its rows that X does not imply).
    Cm = np.asarray(route.details["region"]["A"]), np.asarray(route.details["region"]["b"])
    assert np.all(xs @ Cm[0].T <= Cm[1] + 1e-9)
    outside = _samples_in(Cm[0], Cm[1] + 0.05, *WING_X, 300, rng)
    np.testing.assert_array_equal(np.all(outside @ F.T <= g, axis=1), np.all(outside @ Cm[0].T <= Cm[1], axis=1))


# --------------------------------------------------------------------------
# (3), (4) Invariance and inclusions on samples
# --------------------------------------------------------------------------


def _check_invariance(route, B, lo, hi, rng, n_random=300, n_extreme=40):
    S = route.S
    pts = [_samples_in(S.A, S.b, lo, hi, n_random, rng), _lp_extreme_points(S.A, S.b, n_extreme, rng)]
    if S.dim == 2:
        pts.append(S.vertices())
    X = np.vstack(pts)
    W = _W_d(route, B).vertices()
    nxt = (X @ route.A_0.T)[:, None, :] + W[None, :, :]
    nxt = nxt.reshape(-1, S.dim)
    worst = np.max(nxt @ S.A.T - S.b)
    assert worst <= 1e-9, worst
    return X


def _check_inclusions(route, B, F_C, g_C, lo, hi, X_S, rng):
    assert np.all(X_S @ F_C.T <= g_C + 1e-9), np.max(X_S @ F_C.T - g_C)
    z = _sample_Z(route.A_0, _W_d(route, B), 400, 300, rng)
    assert np.all(route.contains_S(z, 1e-12))
    outer = route.Z.outer_polytope()
    assert np.all(outer.contains(z, 1e-9))


@pytest.mark.parametrize("total", [0.1, 0.3])
def test_wing_rock_S_is_invariant_for_every_vertex_of_W_d(wing_routes, total):
    route = wing_routes[total]
    assert route.verdict == CERTIFIED
    rng = np.random.default_rng(int(total * 100))
    X_S = _check_invariance(route, WING_B, *WING_X, rng)
    ua = total / 2
    L = _riccati_law(WING_A, WING_B, np.eye(2), np.eye(1), _dare(WING_A, WING_B, np.eye(2), np.eye(1))[0], 20)
    F_C, g_C = _region(L, 1, [U_MAX], [U_MAX - ua], [ua], route.details["law"]["eps_L"], *WING_X)
    _check_inclusions(route, WING_B, F_C, g_C, *WING_X, X_S, rng)


def test_three_state_plant_is_certified_and_S_is_invariant(plant3):
    p, route = plant3, plant3["route"]
    assert route.verdict == CERTIFIED, route.reason
    rng = np.random.default_rng(5)
    X_S = _check_invariance(route, p["B"], p["lo"], p["hi"], rng)
    L = _riccati_law(p["A"], p["B"], p["Q"], p["R"], p["Q_f"], p["N"])
    F_C, g_C = _region(L, 2, p["u_max"], p["u_max"] - p["ua"], p["ua"], route.details["law"]["eps_L"],
                       p["lo"], p["hi"])
    _check_inclusions(route, p["B"], F_C, g_C, p["lo"], p["hi"], X_S, rng)
    assert route.details["maximal_rpi"]["converged"] and route.details["maximal_rpi"]["iterations"] > 2
    assert "vertices" not in route.to_dict()["S"]


def test_margin_is_the_relative_slack_of_Z_in_every_row_of_C(wing_routes, plant3):
    """Against all rows of ``C`` (also those X implies, which the module drops) and the float support of Z."""
    cases = [(wing_routes[t], _riccati_law(WING_A, WING_B, np.eye(2), np.eye(1),
                                           _dare(WING_A, WING_B, np.eye(2), np.eye(1))[0], 20),
              1, [U_MAX], [U_MAX - t / 2], [t / 2], *WING_X) for t in (0.05, 0.3)]
    p = plant3
    cases.append((p["route"], _riccati_law(p["A"], p["B"], p["Q"], p["R"], p["Q_f"], p["N"]), 2, p["u_max"],
                  p["u_max"] - p["ua"], p["ua"], p["lo"], p["hi"]))
    for route, L, m, u_max, u_prime, ua, lo, hi in cases:
        F, g = _region(L, m, u_max, u_prime, ua, route.details["law"]["eps_L"], lo, hi)
        ref = float(np.min((g - route.Z.support(F)) / g))
        assert route.margin <= ref + 1e-12
        assert route.margin == pytest.approx(ref, abs=1e-9)


def test_the_proofs_reject_a_set_that_is_not_invariant_or_not_inside_C(wing_routes):
    route, ua = wing_routes[0.3], 0.15
    law = route.details["law"]
    L = unconstrained_law(WING_A, WING_B, np.eye(2), np.eye(1), _dare(WING_A, WING_B, np.eye(2), np.eye(1))[0], 20)
    region = linear_region(L, 1, [U_MAX], [U_MAX - ua], [ua], law["eps_L"], *WING_X)
    A0 = Dyadic.of(route.A_0)  # the nearest floats: exact enough, the slack is 1e-8
    W = _W_d(route, WING_B)
    ok, why = prove_S(route.S, A0, W, route.Z, region, *WING_X)
    assert why is None and ok["invariance"]["holds"] and ok["S_in_C"]["holds"] and ok["Z_in_S"]["holds"]
    bigger = MatchedBox(WING_B, W.radius * 1.001)
    res, why = prove_S(route.S, A0, bigger, route.Z, region, *WING_X)
    assert not res["invariance"]["holds"] and "not proven invariant" in why
    tighter = linear_region(L, 1, [U_MAX - 1e-4], [U_MAX - ua - 1e-4], [ua], law["eps_L"], *WING_X)
    res, why = prove_S(route.S, A0, W, route.Z, tighter, *WING_X)
    assert not res["S_in_C"]["holds"] and "inside C" in why
    Z3 = minimal_rpi_outer(A0.to_fractions(), MatchedBox(WING_B, W.radius * 3), eps=1e-3)
    res, why = prove_S(route.S, A0, W, Z3, region, *WING_X)
    assert not res["Z_in_S"]["holds"] and "Z is not proven inside S" in why


# --------------------------------------------------------------------------
# (5) The paper-like plant: verdicts and the margin
# --------------------------------------------------------------------------


def test_wing_rock_certified_for_small_and_refuted_for_large_disturbances(wing_routes):
    small, large = wing_routes[0.02], wing_routes[0.6]
    assert small.verdict == CERTIFIED and small.reason is None and small.margin > 0
    assert large.verdict == REFUTED and large.S is None
    assert "every RPI set contains it" in large.reason
    assert large.margin is not None and large.margin < 0
    assert large.details["refutation"]["margin_empirical"] < 0
    # The empirical margin (float minimal RPI set, no eps_L) is an upper bound of the proven one.
    for route in wing_routes.values():
        assert route.margin <= route.details["refutation"]["margin_empirical"] + 1e-12


def test_margin_decreases_as_the_disturbance_grows(wing_routes):
    totals = sorted(wing_routes)
    margins = [wing_routes[t].margin for t in totals]
    assert all(a > b for a, b in itertools.pairwise(margins)), margins
    # Nearly linear in the disturbance while the box X binds (Z scales with W).
    h = [wing_routes[t].details["Z"]["h_Z_plus_e_upper"][0] for t in (0.1, 0.2)]
    assert h[1] == pytest.approx(2 * h[0], rel=0.02)


def test_a_capped_maximal_rpi_iteration_is_inconclusive_with_the_margin():
    Q, R = np.eye(2), np.eye(1)
    P, _ = _dare(WING_A, WING_B, Q, R)
    route = direct_invariance(WING_A, WING_B, Q, R, P, 20, [U_MAX], [U_MAX - 0.21], [0.21], [0.21], *WING_X,
                              max_iterations=3)
    assert route.verdict == INCONCLUSIVE and route.S is None
    assert route.reason == "maximal RPI iteration did not converge in 3 steps"
    assert 0 < route.margin < 0.05 and route.Z is not None


def test_unstable_closed_loop_is_refuted_without_a_margin():
    A, B = np.array([[1.1, 0.0], [0.0, 0.5]]), np.array([[0.0], [1.0]])  # the first mode is not controllable
    route = direct_invariance(A, B, np.eye(2), np.eye(1), np.eye(2), 5, [1.0], [0.9], [0.1], [0.0],
                              [-1.0, -1.0], [1.0, 1.0])
    assert route.verdict == REFUTED and route.margin is None and "Schur" in route.reason
    assert route.details["contraction"]["spectral_radius"] == pytest.approx(1.1)


# --------------------------------------------------------------------------
# (7) Closed loop
# --------------------------------------------------------------------------


def _dist_outside(P, x):
    return float(np.max(np.maximum(x @ P.A.T - P.b, 0.0)))


def test_closed_loop_stays_in_S_and_converges_to_Z(wing_routes):
    route = wing_routes[0.2]
    r = route.details["disturbance"]["W_d_radius"][0]
    rng = np.random.default_rng(7)
    starts = np.vstack([route.S.vertices(), _samples_in(route.S.A, route.S.b, *WING_X, 20, rng)])
    outer = route.Z.outer_polytope()
    for k, x0 in enumerate(starts):
        x, d0 = x0.copy(), _dist_outside(outer, x0[None, :])
        for t in range(200):
            v = r * (np.sign(rng.standard_normal()) if k % 2 else rng.uniform(-1, 1))
            x = WING_A @ x + WING_B @ (route.K_0 @ x + np.array([v]))
            assert route.contains_S(x[None, :], 1e-9)[0], (k, t)
        d_end = _dist_outside(outer, x[None, :])
        assert d_end <= max(1e-3 * d0, 1e-12), (k, d0, d_end)


def test_closed_loop_through_the_mpc_stays_in_S(wing_routes):
    """The true loop: the MPC's QP with u^a on the first input's bounds and a bounded h."""
    route, ua, hs = wing_routes[0.3], 0.15, 0.15
    P, _ = _dare(WING_A, WING_B, np.eye(2), np.eye(1))
    mpc = TrackingMPC(WING_A, WING_B, np.eye(2), np.eye(1), P, 20, [U_MAX], [U_MAX - ua], Reference.zero(2, 1))
    rng = np.random.default_rng(8)
    for x0 in route.S.vertices()[::2] * (1 - 1e-9):
        x = x0.copy()
        for t in range(60):
            u_a = np.array([ua * np.sign(np.sin(0.3 * t))])
            u = mpc.solve(t, x, u_a).u[0] + u_a
            x = WING_A @ x + WING_B @ (u + np.array([hs * rng.choice([-1.0, 1.0])]))
            assert route.contains_S(x[None, :], 1e-7)[0], t


# --------------------------------------------------------------------------
# (8) The duality bound
# --------------------------------------------------------------------------


def _mp_lp_max(F, g, c):
    """``max c.x`` over a bounded polygon by vertex enumeration in mpmath (50 digits)."""
    mp.mp.dps = 50
    Fm = [[mp.mpf(float(v)) for v in row] for row in F]
    gm = [mp.mpf(float(v)) for v in g]
    cm = [c[0] if isinstance(c[0], mp.mpf) else mp.mpf(Fraction(c[0]).numerator) / Fraction(c[0]).denominator,
          mp.mpf(Fraction(c[1]).numerator) / Fraction(c[1]).denominator]
    best = None
    for i in range(len(F)):
        for j in range(i + 1, len(F)):
            det = Fm[i][0] * Fm[j][1] - Fm[i][1] * Fm[j][0]
            if abs(det) < mp.mpf(10) ** -30:
                continue
            x = [(gm[i] * Fm[j][1] - gm[j] * Fm[i][1]) / det, (Fm[i][0] * gm[j] - Fm[j][0] * gm[i]) / det]
            if all(Fm[k][0] * x[0] + Fm[k][1] * x[1] <= gm[k] + mp.mpf(10) ** -40 for k in range(len(F))):
                val = cm[0] * x[0] + cm[1] * x[1]
                best = val if best is None or val > best else best
    return best


def test_proven_max_bounds_the_lp_optimum_tightly_against_mpmath(wing_routes):
    S = wing_routes[0.3].S
    lo, hi = WING_X
    rng = np.random.default_rng(9)
    for _ in range(6):
        c = [Fraction(float(v)) for v in rng.standard_normal(2)]
        bound, value = proven_max(S.A, S.b, c, lo, hi)
        true = _mp_lp_max(S.A, S.b, c)
        b_mp = mp.mpf(bound.numerator) / bound.denominator
        assert b_mp >= true
        assert b_mp - true <= 1e-12 * (1 + abs(true))
        assert abs(value - float(true)) <= 1e-8
    # An exact objective (not a float) is bounded too: a row of S times the exact A_0.
    c = [Fraction(1, 3), Fraction(-2, 7)]
    bound, _ = proven_max(S.A, S.b, c, lo, hi)
    assert mp.mpf(bound.numerator) / bound.denominator >= _mp_lp_max(S.A, S.b, [mp.mpf(1) / 3, Fraction(-2, 7)])


# --------------------------------------------------------------------------
# Reports
# --------------------------------------------------------------------------


def test_to_dict_is_json_ready_and_states_its_premises(wing_routes):
    route = wing_routes[0.1]
    out = json.loads(json.dumps(route.to_dict(), allow_nan=False))
    assert out["verdict"] == CERTIFIED and out["margin"] == pytest.approx(route.margin)
    assert {"A", "b", "support_plus_e", "support_minus_e", "vertices"} <= set(out["S"])
    assert {"A", "b", "vertices", "h_Z_plus_e_upper"} <= set(out["Z"])
    for proven, lp in zip(out["S"]["support_plus_e_upper"], out["S"]["support_plus_e"]):
        assert lp <= proven <= lp + 1e-9
    assert out["premises"] == PREMISES
    text = " ".join(out["premises"])
    for phrase in ("t >= N_g", "linear prior", "ua_max", "h_sup", "solved exactly", "x_t in S"):
        assert phrase in text
    assert "timings_s" in out["details"] and "timings_s" not in route.to_dict(timings=False)["details"]
    assert out["details"]["proofs"]["invariance"]["min_slack"] > 0


def test_nonlinear_prior_is_not_covered():
    route = nonlinear_not_covered("nonlinear prior: the MPC law is not linear")
    assert route.verdict == INCONCLUSIVE and route.margin is None and route.S is None and route.Z is None
    assert not np.any(route.contains_S(np.zeros((3, 2))))
    out = json.loads(json.dumps(route.to_dict(), allow_nan=False))
    assert out["reason"].startswith("nonlinear prior") and out["S"] is None
