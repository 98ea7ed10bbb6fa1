"""Terminal ingredients (Assumption as:stability), each against an independent
computation: python-control's dlqr, sympy exact matrices, dense sampling of
the ellipsoid boundary, and a brute-force family of (gain, Lyapunov cost)
candidates for the volume comparison."""

from __future__ import annotations

import json
import math

import dataclasses
import numpy as np
import pytest
import scipy.linalg as sla

import certificates.terminal as terminal_module
from certificates.terminal import (
    TerminalIngredients,
    alpha_inclusion_exact,
    assess_terminal,
    assumption1_verdict,
    check_decrease,
    dare_terminal,
    lmi_terminal,
    terminal_alpha,
    terminal_set_log_volume,
)

control = pytest.importorskip("control")
sympy = pytest.importorskip("sympy")

A_P = np.array([[1.0, 0.05], [0.0, 1.0]])
B_P = np.array([[0.0], [0.05]])
Q_P = np.eye(2)
R_P = np.eye(1)
U_P = 0.2854


def _random_plant(seed, d, m=2):
    rng = np.random.default_rng(seed)
    while True:
        A = rng.standard_normal((d, d))
        A *= 1.15 / max(abs(np.linalg.eigvals(A)))  # open-loop unstable
        B = rng.standard_normal((d, m))
        if np.linalg.matrix_rank(control.ctrb(A, B)) == d:
            break
    L = rng.standard_normal((d, d))
    Q = L @ L.T + 0.1 * np.eye(d)
    M = rng.standard_normal((m, m))
    R = M @ M.T + 0.5 * np.eye(m)
    u = rng.uniform(0.2, 2.0, size=m)
    return A, B, (Q + Q.T) / 2, (R + R.T) / 2, u


def _boundary(Q_f, alpha, n=200_000, seed=0):
    """Points on {x^T Q_f x = alpha}: dense angles in 2-D, random in higher d."""
    d = Q_f.shape[0]
    if d == 2:
        t = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
        Z = np.stack([np.cos(t), np.sin(t)])
    else:
        Z = np.random.default_rng(seed).standard_normal((d, n))
        Z /= np.linalg.norm(Z, axis=0)
    L = np.linalg.cholesky(Q_f)  # Q_f = L L^T, x = sqrt(alpha) L^{-T} z
    return math.sqrt(alpha) * sla.solve_triangular(L.T, Z, lower=False)


def _input_ratio(K, u, X):
    return (np.abs(K @ X) / np.asarray(u, dtype=float).reshape(-1, 1)).max()


def _sympy_decrease_nsd(A, B, Q, R, K, Q_f):
    """Independent exact check: sympy Rational matrices, sympy's own test."""
    def rat(M):
        M = np.atleast_2d(np.asarray(M, dtype=float))
        return sympy.Matrix(M.shape[0], M.shape[1], [sympy.Rational(float(v)) for v in M.flat])
    Ar, Br, Qr, Rr, Kr, Qfr = map(rat, (A, B, Q, R, K, Q_f))
    Qr, Rr, Qfr = (Qr + Qr.T) / 2, (Rr + Rr.T) / 2, (Qfr + Qfr.T) / 2
    Acl = Ar + Br * Kr
    D = Acl.T * Qfr * Acl - Qfr + Qr + Kr.T * Rr * Kr
    return bool((-D).is_positive_semidefinite), bool(Qfr.is_positive_definite)


# ---------------------------------------------------------------------------
# DARE
# ---------------------------------------------------------------------------


def _check_against_dlqr(A, B, Q, R, u):
    inflation = 1e-6
    ti = dare_terminal(A, B, Q, R, u, inflation=inflation)
    K_ctrl, S, _ = control.dlqr(A, B, Q, R)  # u = -K_ctrl x
    np.testing.assert_allclose(ti.K, -np.asarray(K_ctrl), rtol=1e-8, atol=1e-8)
    np.testing.assert_allclose(ti.Q_f / (1 + inflation), S, rtol=1e-8, atol=1e-8)
    assert ti.details["backoff"]["chosen"]["form"] == "as solved"
    assert ti.exact and ti.alpha_exact
    assert assumption1_verdict(ti)["verdict"] == "certified"
    # decrease matrix = -inflation (Q + K^T R K) up to rounding
    lam_expected = -inflation * np.linalg.eigvalsh(Q + ti.K.T @ R @ ti.K).min()
    assert ti.decrease_margin == pytest.approx(lam_expected, rel=1e-4)
    return ti


def test_dare_paper_plant_matches_python_control():
    ti = _check_against_dlqr(A_P, B_P, Q_P, R_P, U_P)
    assert ti.method == "dare" and ti.K.shape == (1, 2) and ti.Q_f.shape == (2, 2)
    assert _sympy_decrease_nsd(A_P, B_P, Q_P, R_P, ti.K, ti.Q_f) == (True, True)


@pytest.mark.parametrize("seed,d", [(0, 2), (1, 3), (2, 3), (3, 4), (4, 4)])
def test_dare_random_plants_m2_match_python_control(seed, d):
    A, B, Q, R, u = _random_plant(seed, d)
    ti = _check_against_dlqr(A, B, Q, R, u)
    assert ti.K.shape == (2, d)
    assert _sympy_decrease_nsd(A, B, Q, R, ti.K, ti.Q_f) == (True, True)


def test_dare_singular_Q_and_singular_P_back_off():
    # PSD-singular Q on the paper plant: still certified as solved
    ti = _check_against_dlqr(A_P, B_P, np.diag([1.0, 0.0]), R_P, U_P)
    # a stable mode that neither Q nor the input sees: P is singular, so
    # (1+eps)P is not > 0; the Lyapunov bump makes Q_f > 0
    A = np.array([[0.5, 0.0], [0.0, 1.1]])
    B = np.array([[0.0], [1.0]])
    Q = np.diag([0.0, 1.0])
    ti = dare_terminal(A, B, Q, R_P, 1.0)
    assert ti.details["backoff"]["chosen"]["form"].startswith("Q_f + eps")
    assert ti.exact and ti.alpha_exact
    assert np.linalg.eigvalsh(ti.Q_f).min() > 0
    assert _sympy_decrease_nsd(A, B, Q, R_P, ti.K, ti.Q_f) == (True, True)


def test_dare_zero_inflation_is_backed_off_and_labelled(monkeypatch):
    # Whether the float DARE solution itself passes the exact check depends on the LAPACK at hand
    # (it does with numpy 2.4 / scipy 1.17): whatever is chosen must hold exactly.
    ti = dare_terminal(A_P, B_P, Q_P, R_P, U_P, inflation=0.0)
    chosen = ti.details["backoff"]["chosen"]
    assert ti.exact and _sympy_decrease_nsd(A_P, B_P, Q_P, R_P, ti.K, ti.Q_f)[0]
    assert ti.details["backoff"]["tried"][0]["eps"] == 0.0
    # A solution a little too small (the decrease fails by about 1e-9) must be backed off, and say so.
    true_dare = terminal_module.sla.solve_discrete_are
    monkeypatch.setattr(terminal_module.sla, "solve_discrete_are", lambda *a: true_dare(*a) * (1 - 1e-9))
    ti = dare_terminal(A_P, B_P, Q_P, R_P, U_P, inflation=0.0)
    tried, chosen = ti.details["backoff"]["tried"], ti.details["backoff"]["chosen"]
    assert tried[0]["eps"] == 0.0 and not tried[0]["decrease_holds"]
    assert ti.exact and chosen["eps"] > 0 and chosen["decrease_holds"]
    assert _sympy_decrease_nsd(A_P, B_P, Q_P, R_P, ti.K, ti.Q_f)[0]


def test_dare_back_off_takes_the_smallest_step_that_works(monkeypatch):
    """A solution 1e-10 too small: Q_f as solved fails, (1 + 1e-9) Q_f (the first documented step) holds; the tool
    must not move the design further than that."""
    true_dare = terminal_module.sla.solve_discrete_are
    monkeypatch.setattr(terminal_module.sla, "solve_discrete_are", lambda *a: true_dare(*a) * (1 - 1e-10))
    ti = dare_terminal(A_P, B_P, Q_P, R_P, U_P, inflation=0.0)
    tried, chosen = ti.details["backoff"]["tried"], ti.details["backoff"]["chosen"]
    assert [t["eps"] for t in tried] == [0.0, 1e-9] and not tried[0]["decrease_holds"]
    assert chosen["eps"] == 1e-9 and chosen["form"] == "(1+eps) Q_f" and ti.exact
    assert _sympy_decrease_nsd(A_P, B_P, Q_P, R_P, ti.K, ti.Q_f)[0]


# ---------------------------------------------------------------------------
# alpha
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("seed", [None, 5, 6, 7])
def test_alpha_is_tight_on_the_boundary(seed):
    if seed is None:
        A, B, Q, R, u = A_P, B_P, Q_P, R_P, U_P
    else:
        A, B, Q, R, u = _random_plant(seed, 2)
    ti = dare_terminal(A, B, Q, R, u)
    X = _boundary(ti.Q_f, ti.alpha)
    np.testing.assert_allclose(np.einsum("ij,ik,kj->j", X, ti.Q_f, X), ti.alpha, rtol=1e-10)
    r = _input_ratio(ti.K, np.broadcast_to(u, (ti.K.shape[0],)), X)
    assert r <= 1.0
    assert r >= 1.0 - 1e-6
    # against the exact largest level min_i u_i^2 / (K_i Q_f^-1 K_i^T) (sympy, rationals): proven below it, and the
    # documented first shrink 1e-9 is enough, so within 2e-9 of it
    Qf = sympy.Matrix([[sympy.Rational(v) for v in row] for row in ti.Q_f])
    uu = np.broadcast_to(u, (ti.K.shape[0],))
    best = min(sympy.Rational(float(uu[i])) ** 2
               / (sympy.Matrix([[sympy.Rational(v) for v in ti.K[i]]]) * Qf.inv() * sympy.Matrix([sympy.Rational(v) for v in ti.K[i]]))[0]
               for i in range(ti.K.shape[0]))
    assert ti.alpha_exact and sympy.Rational(ti.alpha) <= best
    assert sympy.Rational(ti.alpha) >= best * (1 - sympy.Rational(2, 10**9))


def test_alpha_higher_dimension_sampled_and_maximiser():
    A, B, Q, R, u = _random_plant(3, 4)
    ti = dare_terminal(A, B, Q, R, u)
    X = _boundary(ti.Q_f, ti.alpha, n=50_000)
    assert _input_ratio(ti.K, u, X) <= 1.0
    # the maximiser of K_i x on the ellipsoid, from the Lagrange condition
    Qinv = np.linalg.inv(ti.Q_f)
    best = 0.0
    for i in range(ti.K.shape[0]):
        k = ti.K[i]
        x = Qinv @ k * math.sqrt(ti.alpha / (k @ Qinv @ k))
        best = max(best, abs(k @ x) / u[i])
    assert 1.0 - 1e-6 <= best <= 1.0


def test_alpha_exact_check_detects_tiny_excess():
    A, B, Q, R, u = _random_plant(8, 3)
    ti = dare_terminal(A, B, Q, R, u)
    a = terminal_alpha(ti.K, ti.Q_f, u)
    assert alpha_inclusion_exact(ti.K, ti.Q_f, u, a)
    assert not alpha_inclusion_exact(ti.K, ti.Q_f, u, a * (1 + 3e-9))
    # independent: u_i^2 - alpha K_i Q_f^{-1} K_i^T in sympy exact arithmetic
    rat = lambda M: sympy.Matrix(np.atleast_2d(M).tolist()).applyfunc(sympy.Rational)  # noqa: E731
    Qf_inv = rat(ti.Q_f).inv()
    for i in range(2):
        k = rat(ti.K[i])
        slack = sympy.Rational(float(u[i])) ** 2 - sympy.Rational(a) * (k * Qf_inv * k.T)[0, 0]
        assert slack >= 0
    slack_min = min(
        sympy.Rational(float(u[i])) ** 2
        - sympy.Rational(a * (1 + 3e-9)) * (rat(ti.K[i]) * Qf_inv * rat(ti.K[i]).T)[0, 0]
        for i in range(2)
    )
    assert slack_min < 0


def test_alpha_zero_rows_and_infinite():
    Q_f = np.eye(2)
    K = np.array([[0.0, 0.0], [1.0, 2.0]])
    a = terminal_alpha(K, Q_f, [0.1, 3.0])
    assert a == pytest.approx(9.0 / 5.0 * (1 - 1e-9), rel=1e-15)
    assert alpha_inclusion_exact(K, Q_f, [0.1, 3.0], a)
    K0 = np.zeros((2, 2))
    assert terminal_alpha(K0, Q_f, 1.0) == math.inf
    assert alpha_inclusion_exact(K0, Q_f, 1.0, math.inf)
    assert not alpha_inclusion_exact(K, Q_f, [0.1, 3.0], math.inf)
    ti = TerminalIngredients("given", K0, Q_f, math.inf, -1.0, True, True, {})
    d = ti.to_dict()
    assert d["alpha"] is None
    json.dumps(d, allow_nan=False)


def test_alpha_rejects_non_pd_Q_f():
    with pytest.raises(ValueError):
        terminal_alpha(np.ones((1, 2)), np.diag([1.0, 0.0]), 1.0)
    assert not alpha_inclusion_exact(np.ones((1, 2)), np.diag([1.0, 0.0]), 1.0, 0.5)


# ---------------------------------------------------------------------------
# LMI
# ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def lmi_paper():
    return lmi_terminal(A_P, B_P, Q_P, R_P, U_P)


def test_lmi_paper_plant_exact_decrease(lmi_paper):
    ti = lmi_paper
    assert ti.method == "lmi" and ti.details["status"] == "optimal"
    assert ti.exact and ti.alpha_exact and ti.decrease_margin <= 0
    assert _sympy_decrease_nsd(A_P, B_P, Q_P, R_P, ti.K, ti.Q_f) == (True, True)
    v = assumption1_verdict(ti)
    assert v["verdict"] == "certified" and v["rhs"] == 0.0
    assert v["margin"] == pytest.approx(-v["lhs"]) and v["margin"] >= 0
    assert ti.details["timings"]["solve_s"] > 0
    assert "timings" not in ti.to_dict()["details"]
    json.dumps(ti.to_dict(), allow_nan=False)


def test_lmi_input_constraint_on_dense_boundary(lmi_paper):
    ti = lmi_paper
    X = _boundary(ti.Q_f, ti.alpha)
    assert _input_ratio(ti.K, [U_P], X) <= 1.0


@pytest.mark.parametrize("seed,d", [(1, 3), (3, 4)])
def test_lmi_random_plants(seed, d):
    A, B, Q, R, u = _random_plant(seed, d)
    ti = lmi_terminal(A, B, Q, R, u)
    assert ti.exact and ti.alpha_exact
    assert _sympy_decrease_nsd(A, B, Q, R, ti.K, ti.Q_f) == (True, True)
    X = _boundary(ti.Q_f, ti.alpha, n=50_000)
    assert _input_ratio(ti.K, u, X) <= 1.0


def test_lmi_singular_Q():
    Q = np.diag([1.0, 0.0])
    ti = lmi_terminal(A_P, B_P, Q, R_P, U_P)
    assert ti.exact and ti.alpha_exact
    assert _sympy_decrease_nsd(A_P, B_P, Q, R_P, ti.K, ti.Q_f) == (True, True)


@pytest.mark.parametrize("u", [0.05, U_P, 1.0, 100.0])
def test_lmi_volume_at_least_dare_volume_with_reported_alpha(u):
    # with alpha recomputed for the returned Q_f (see the module docstring):
    # alpha_P < 1 -> the DARE set is feasible for the LMI; alpha_P >= 1 ->
    # the LMI optimum is S = P^{-1} and the reported sets coincide
    dare = dare_terminal(A_P, B_P, Q_P, R_P, u)
    lmi = lmi_terminal(A_P, B_P, Q_P, R_P, u)
    v_dare = terminal_set_log_volume(dare.Q_f, dare.alpha)
    v_lmi = terminal_set_log_volume(lmi.Q_f, lmi.alpha)
    assert v_lmi >= v_dare - 1e-5


def test_lmi_set_at_alpha_one_is_not_always_larger_than_dare_set():
    # the LMI's own set {x^T S^{-1} x <= 1} is smaller than the DARE set when
    # alpha_P > 1: "LMI volume >= DARE volume" fails for it in general
    u = 1.0
    dare = dare_terminal(A_P, B_P, Q_P, R_P, u)
    lmi = lmi_terminal(A_P, B_P, Q_P, R_P, u)
    assert dare.alpha > 1.0
    assert 0.5 * lmi.details["log_det_S"] < terminal_set_log_volume(dare.Q_f, dare.alpha) - 1.0


def test_lmi_beats_brute_force_family():
    """The LMI's own log-volume (alpha = 1) against many feasible points of
    its family built without any SDP: a stabilising gain K (LQR gain plus
    random perturbations), its Lyapunov cost P_K (decrease with equality),
    scaled by c = max(1, 1/alpha(P_K)) so the input bound holds at level 1."""
    rng = np.random.default_rng(0)
    for A, B, Q, R, u in [(A_P, B_P, Q_P, R_P, U_P), (A_P, B_P, Q_P, R_P, 0.05),
                          _random_plant(1, 3)]:
        lmi = lmi_terminal(A, B, Q, R, u)
        v_lmi = 0.5 * lmi.details["log_det_S"]
        K0 = -np.asarray(control.dlqr(A, B, Q, R)[0])
        u_vec = np.broadcast_to(np.asarray(u, dtype=float), (B.shape[1],))
        best = -math.inf
        for j in range(300):
            K = K0 if j == 0 else K0 * (1 + 0.3 * rng.standard_normal(K0.shape))
            Acl = A + B @ K
            if max(abs(np.linalg.eigvals(Acl))) >= 0.999:
                continue
            P_K = sla.solve_discrete_lyapunov(Acl.T, Q + K.T @ R @ K)
            P_K = (P_K + P_K.T) / 2
            g = np.einsum("ij,ji->i", K, np.linalg.solve(P_K, K.T))
            alpha_K = (u_vec**2 / g).min()
            c = max(1.0, 1.0 / alpha_K)
            v = -0.5 * np.linalg.slogdet(c * P_K)[1]
            best = max(best, v)
        assert v_lmi >= best - 1e-6, (v_lmi, best)


# ---------------------------------------------------------------------------
# verdicts, given ingredients, validation
# ---------------------------------------------------------------------------


def test_verdicts_for_given_ingredients():
    P = sla.solve_discrete_are(A_P, B_P, Q_P, R_P)
    K = -np.asarray(control.dlqr(A_P, B_P, Q_P, R_P)[0])
    bad = assess_terminal(A_P, B_P, Q_P, R_P, K, 0.9 * P, U_P)  # D = 0.1 (Q + K^T R K)
    assert not bad.exact
    v = assumption1_verdict(bad)
    assert v["verdict"] == "refuted" and v["lhs"] > 1e-3 and v["margin"] < 0
    good = assess_terminal(A_P, B_P, Q_P, R_P, K, 1.01 * P, U_P)
    assert assumption1_verdict(good)["verdict"] == "certified"
    edge = TerminalIngredients("given", K, P, 1.0, 1e-12, False, True, {})
    assert assumption1_verdict(edge)["verdict"] == "inconclusive"
    # the documented float threshold 1e-9 between "not proven" and "clearly violated"
    for margin, verdict in [(5e-10, "inconclusive"), (1e-9, "inconclusive"), (2e-9, "refuted"), (5e-9, "refuted")]:
        v = assumption1_verdict(TerminalIngredients("given", K, P, 1.0, margin, False, True, {}))
        assert v["verdict"] == verdict and v["lhs"] == margin and v["margin"] == -margin
    no_alpha = TerminalIngredients("given", K, P, 1.0, -1e-3, True, False, {})
    assert assumption1_verdict(no_alpha)["verdict"] == "inconclusive"


def test_check_decrease_on_exact_riccati_solution_is_not_claimed():
    # Q_f = P: D = 0 up to rounding; whatever the exact check says, its float
    # margin is at rounding level, so the verdict is never "refuted"
    P = sla.solve_discrete_are(A_P, B_P, Q_P, R_P)
    P = (P + P.T) / 2
    K = -np.asarray(control.dlqr(A_P, B_P, Q_P, R_P)[0])
    dec, qf, lam = check_decrease(A_P, B_P, Q_P, R_P, K, P)
    assert qf.holds and abs(lam) < 1e-9
    ti = assess_terminal(A_P, B_P, Q_P, R_P, K, P, U_P)
    assert assumption1_verdict(ti)["verdict"] in ("certified", "inconclusive")
    assert ti.exact == dec.holds


def test_deterministic_and_json_ready():
    a = dare_terminal(A_P, B_P, Q_P, R_P, U_P).to_dict()
    b = dare_terminal(A_P, B_P, Q_P, R_P, U_P).to_dict()
    assert a == b
    s = json.dumps(a, allow_nan=False)
    assert isinstance(json.loads(s)["K"][0][0], float)


def test_frozen_and_read_only():
    ti = dare_terminal(A_P, B_P, Q_P, R_P, U_P)
    with pytest.raises(dataclasses.FrozenInstanceError):
        ti.alpha = 2.0
    with pytest.raises(ValueError):
        ti.K[0, 0] = 0.0


@pytest.mark.parametrize("kw", [
    {"u_prime": 0.0}, {"u_prime": -0.1}, {"u_prime": math.inf}, {"u_prime": math.nan}, {"u_prime": [0.1, 0.2]},
    {"R": -np.eye(1)}, {"Q": -np.eye(2)}, {"A": np.array([[1.0, math.nan], [0.0, 1.0]])}, {"A": np.ones((2, 3))},
    {"B": np.zeros((3, 1))}, {"Q": np.eye(3)},
])
def test_bad_input_raises_value_error(kw):
    args = {"A": A_P, "B": B_P, "Q": Q_P, "R": R_P, "u_prime": U_P}
    args.update(kw)
    name = next(iter(kw))
    with pytest.raises(ValueError, match=name):
        dare_terminal(**args)
    with pytest.raises(ValueError, match=name):
        lmi_terminal(**args)
    if name == "u_prime":
        with pytest.raises(ValueError, match="u_prime"):
            terminal_alpha(np.array([[1.0, 2.0]]), np.eye(2), kw["u_prime"])


def test_a_one_dimensional_B_is_one_input():
    """B given as a vector of d entries is the single input's column."""
    flat, col = dare_terminal(A_P, B_P.ravel(), Q_P, R_P, U_P), dare_terminal(A_P, B_P, Q_P, R_P, U_P)
    assert flat.K.shape == (1, 2) and np.array_equal(flat.K, col.K) and np.array_equal(flat.Q_f, col.Q_f)
    assert flat.alpha == col.alpha and flat.exact


@pytest.mark.parametrize("Q, ok", [
    (np.diag([1.0, -5e-13]), True), (np.diag([1.0, -5e-12]), False),  # rounding noise of 1e-12 |Q| is allowed
    (np.diag([1000.0, -5e-10]), True), (np.diag([1000.0, -5e-9]), False),  # relative to the largest eigenvalue
    (np.diag([1e-3, -5e-13]), True), (np.diag([1e-3, -1.5e-12]), False),  # and at least 1e-12 absolute
])
def test_q_psd_tolerance_is_relative_to_the_largest_eigenvalue(Q, ok):
    args = (A_P, np.array([[0.0, 0.1], [0.05, 0.0]]), Q, np.eye(2), 0.3)
    if ok:
        terminal_module._validate(*args)
    else:
        with pytest.raises(ValueError, match="Q must be positive semidefinite"):
            terminal_module._validate(*args)


@pytest.mark.parametrize("R", [np.zeros((2, 2)), np.diag([1.0, -1.0]), np.diag([1.0, 0.0])])
def test_r_must_be_positive_definite(R):
    with pytest.raises(ValueError, match="R must be positive definite"):
        terminal_module._validate(A_P, np.array([[0.0, 0.1], [0.05, 0.0]]), Q_P, R, 0.3)


@pytest.mark.parametrize("shrink, ok", [(0.0, True), (0.5, True), (1.0, False), (-1e-9, False), (math.nan, False)])
def test_alpha_shrink_must_lie_in_0_1(shrink, ok):
    K, Q_f = np.array([[1.0, 2.0]]), np.eye(2)
    if ok:  # u^2 / (K Q_f^-1 K^T) = 0.09 / 5, times (1 - shrink)
        assert terminal_alpha(K, Q_f, 0.3, shrink=shrink) == pytest.approx(0.09 / 5 * (1 - shrink), rel=1e-15)
    else:
        with pytest.raises(ValueError, match="shrink"):
            terminal_alpha(K, Q_f, 0.3, shrink=shrink)


@pytest.mark.parametrize("alpha", [0.0, -1.0, math.nan])
def test_alpha_inclusion_is_false_for_a_non_positive_or_nan_level(alpha):
    assert alpha_inclusion_exact(np.array([[1.0, 2.0]]), np.eye(2), 0.3, alpha) is False


@pytest.mark.parametrize("inflation", [-1e-6, math.inf, math.nan])
def test_dare_inflation_must_be_finite_and_nonnegative(inflation):
    with pytest.raises(ValueError, match="inflation"):
        dare_terminal(A_P, B_P, Q_P, R_P, U_P, inflation=inflation)


def test_dare_details_default_inflation_spectral_radius_and_log_volume():
    """Documented: Q_f = (1 + 1e-6) P by default; the closed loop's spectral radius; log vol X_f / vol(ball) =
    d/2 log alpha - 1/2 log det Q_f (mpmath); no volume without a positive definite Q_f."""
    import mpmath as mp

    ti = dare_terminal(A_P, B_P, Q_P, R_P, U_P)
    P = sla.solve_discrete_are(A_P, B_P, Q_P, R_P)
    assert ti.details["inflation"] == 1e-6 and ti.details["backoff"]["chosen"]["eps"] == 0.0
    np.testing.assert_allclose(ti.Q_f, (1 + 1e-6) * P, rtol=1e-12)
    eig = np.linalg.eigvals(A_P + B_P @ ti.K)
    assert ti.details["closed_loop_spectral_radius"] == pytest.approx(max(abs(eig)), rel=1e-12)
    assert max(abs(eig)) < 1
    with mp.workdps(30):
        ref = mp.mpf(2) / 2 * mp.log(mp.mpf(ti.alpha)) - mp.log(mp.det(mp.matrix(ti.Q_f.tolist()))) / 2  # d = 2
    assert ti.details["log_volume"] == pytest.approx(float(ref), rel=1e-12)
    bad = assess_terminal(A_P, B_P, Q_P, R_P, ti.K, -np.eye(2), U_P)
    assert not bad.exact and bad.details["log_volume"] is None


@pytest.mark.parametrize("u", [0.05, U_P, 2.0])
def test_lmi_set_at_level_one_meets_the_input_bound(u):
    """The LMI enforces K_i S K_i^T <= u_i^2 on {x^T S^-1 x <= 1}, so the largest admissible level of Q_f = S^-1
    (backed off upwards) is at least 1. With u' = 0.05 the input bound is what limits S (the level is 1 within
    1e-3; with 0.2854 the decrease condition limits it first, 1 % below the input bound)."""
    ti = lmi_terminal(A_P, B_P, Q_P, R_P, u)
    assert ti.alpha_exact and ti.alpha >= 1 - 1e-8
    if u == 0.05:
        assert ti.alpha <= 1.001
    eig = np.linalg.eigvals(A_P + B_P @ ti.K)
    assert ti.details["closed_loop_spectral_radius"] == pytest.approx(max(abs(eig)), rel=1e-12)
    assert 0.0 <= ti.details["timings"]["solve_s"] < 60.0


@pytest.mark.parametrize("K, Q_f", [(np.zeros((1, 2)), np.eye(3)), (np.zeros((1, 2)), np.array([[1.0, math.nan], [0.0, 1.0]])),
                                    (np.array([[math.inf, 0.0]]), np.eye(2)), (np.zeros((2, 2)), np.eye(2))])
def test_assess_terminal_refuses_malformed_ingredients(K, Q_f):
    with pytest.raises(ValueError, match="K must be|Q_f must be"):
        assess_terminal(A_P, B_P, Q_P, R_P, K, Q_f, U_P)


@pytest.mark.parametrize("short", [1e-7, 1e-5])
def test_dare_back_off_reports_the_step_it_took(monkeypatch, short):
    """A solution too small by `short`: the steps below it fail, the first that covers it holds, and it is the one
    reported (the last tried)."""
    true_dare = terminal_module.sla.solve_discrete_are
    monkeypatch.setattr(terminal_module.sla, "solve_discrete_are", lambda *a: true_dare(*a) * (1 - short))
    ti = dare_terminal(A_P, B_P, Q_P, R_P, U_P, inflation=0.0)
    tried, chosen = ti.details["backoff"]["tried"], ti.details["backoff"]["chosen"]
    assert chosen is tried[-1] and chosen["decrease_holds"] and ti.exact
    assert all(not t["decrease_holds"] for t in tried[:-1])
    assert short < chosen["eps"] <= 100 * short  # the first documented step above the shortfall (1e-6 or 1e-4)
    assert [t["eps"] for t in tried[1:]] == sorted(t["eps"] for t in tried[1:])


def test_dare_lyapunov_back_off_grows_until_the_decrease_holds(monkeypatch):
    """Singular P (a stable mode unseen by Q and the input) 1e-6 too small: (1 + eps) P is never > 0, so the
    Lyapunov bump runs; its first steps make Q_f > 0 but do not yet cover the shortfall, and must not be taken."""
    A = np.array([[0.5, 0.0], [0.0, 1.1]])
    B = np.array([[0.0], [1.0]])
    Q = np.diag([0.0, 1.0])
    true_dare = terminal_module.sla.solve_discrete_are
    monkeypatch.setattr(terminal_module.sla, "solve_discrete_are", lambda *a: true_dare(*a) * (1 - 1e-6))
    ti = dare_terminal(A, B, Q, R_P, 1.0, inflation=0.0)
    tried, chosen = ti.details["backoff"]["tried"], ti.details["backoff"]["chosen"]
    lyap = [t for t in tried if t["form"].startswith("Q_f + eps")]
    assert chosen is tried[-1] and chosen["form"].startswith("Q_f + eps") and ti.exact and ti.alpha_exact
    assert len(lyap) >= 2 and lyap[0]["Q_f_pd"] and not lyap[0]["decrease_holds"]
    assert _sympy_decrease_nsd(A, B, Q, R_P, ti.K, ti.Q_f) == (True, True)


@pytest.mark.parametrize("design", [dare_terminal, lmi_terminal])
def test_closed_loop_spectral_radius_is_the_largest_modulus(design):
    """A plant whose closed-loop eigenvalues differ in modulus (the paper's are a conjugate pair)."""
    A, B, Q, R, u = _random_plant(5, 2)
    ti = design(A, B, Q, R, u)
    moduli = np.abs(np.linalg.eigvals(A + B @ ti.K))
    assert moduli.max() > moduli.min() * (1 + 1e-3)
    assert ti.details["closed_loop_spectral_radius"] == pytest.approx(moduli.max(), rel=1e-12)
