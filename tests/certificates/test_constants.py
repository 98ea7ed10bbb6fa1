"""Constants and verdicts: every sound side on the right side of its empirical side, verdict logic."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from certificates.conditions import Condition, judge
from certificates.constants import Constant, gradient_norm_bound_sdp
from certificates.value_function import gradient_map


def test_sdp_gradient_bound_dominates_brute_force():
    """max over all input-box vertices and a dense ellipse boundary (N = 3: 8 vertices) <= SDP bound."""
    A = np.array([[1.0, 0.1], [0.0, 1.0]])
    B = np.array([[0.0], [0.1]])
    Q, Qf = np.eye(2), 10 * np.eye(2)
    N = 3
    G, H = gradient_map(A, B, Q, Qf, N)
    P = np.array([[2.0, 0.5], [0.5, 1.0]])
    level = 0.7
    E = B
    r = np.array([0.3])
    b = np.array([1.0, 0.5, 0.5])
    bound, info = gradient_norm_bound_sdp(G, H, P, level, E, r, "box", b)
    assert info["exact"]
    L = np.linalg.cholesky(np.linalg.inv(P) * level)
    th = np.linspace(0, 2 * np.pi, 2000, endpoint=False)
    ys = (L @ np.vstack([np.cos(th), np.sin(th)])).T
    brute = 0.0
    for signs in itertools.product([-1, 1], repeat=3):
        u = np.array(signs) * b
        for sv in (-1, 1):
            w = E @ (sv * r)
            brute = max(brute, np.max(np.linalg.norm((ys + w) @ G.T + H @ u, axis=1)))
    assert bound >= brute
    assert bound <= 1.05 * brute


def _consts(**kw):
    return {k: Constant(sound=v[0], empirical=v[1], paper=None, method="test", role=v[2] if len(v) > 2 else "upper")
            for k, v in kw.items()}


def test_judge_three_verdicts_and_the_deciding_constant():
    cond = Condition("t", "a < b c", lhs=lambda v: v["a"], rhs=lambda v: v["b"] * v["c"], uses=("a", "b", "c"))
    assert judge(cond, _consts(a=(1.0, 0.9), b=(2.0, 2.1, "lower"), c=(1.0, 1.0, "lower")))["verdict"] == "certified"
    r = judge(cond, _consts(a=(5.0, 4.0), b=(2.0, 2.1, "lower"), c=(1.0, 1.0, "lower")))
    assert r["verdict"] == "refuted" and r["lhs"] == 4.0 and r["rhs"] == pytest.approx(2.1)
    r = judge(cond, _consts(a=(3.0, 1.5), b=(2.0, 2.1, "lower"), c=(1.0, 1.0, "lower")))
    assert r["verdict"] == "inconclusive" and r["decided_by"] == ["a"]
    assert r["sound"]["margin"] == pytest.approx(-1.0) and r["empirical"]["margin"] == pytest.approx(0.6)


def test_unknown_constant_is_inconclusive_unless_impossible():
    cond = Condition("t", "beta < r", lhs=lambda v: v["beta"], rhs=lambda v: v["r"], uses=("beta", "r"))
    r = judge(cond, _consts(beta=(None, None), r=(1.0, 1.0)))
    assert r["verdict"] == "inconclusive" and r["decided_by"] == ["beta"]
    assert judge(cond, _consts(beta=(None, None), r=(-math.inf, -math.inf)))["verdict"] == "refuted"


def test_gap_direction():
    assert Constant(2.0, 1.0, None, "", "upper").gap() == 2.0
    assert Constant(1.0, 2.0, None, "", "lower").gap() == 2.0


# ---------------------------------------------------------------------------- issue #10: proven sound sides
#
# References: mpmath (50 digits) gradient maps and eigenvalues from the exact
# binary values, brute force over the vertices of the input box and W and
# dense ellipse boundaries, Fraction arithmetic for the formulas.

from fractions import Fraction  # noqa: E402
from types import SimpleNamespace  # noqa: E402

import mpmath as mp  # noqa: E402
import scipy.linalg as sla  # noqa: E402

from certificates.constants import (  # noqa: E402
    _exact_L,
    gradient_norm_bound_triangle,
    shor_certificate_holds,
    value_constants,
)
from certificates.exact import exact_psd, rational_matmul  # noqa: E402
from certificates.rounding import float_up  # noqa: E402
from certificates.tightening import Ball, MatchedBox  # noqa: E402
from certificates.value_function import exact_feedback_value, exact_gradient_map, riccati_lower_bound  # noqa: E402
from tests.conftest import mp_gradient_map as _mp_gradient_map, mp_matrix as _m, random_stabilisable  # noqa: E402

mp.mp.dps = 50



def _ellipse_points(P, level, n, rng):
    """Points on the boundary of {y^T P y <= level}: an angle grid in 2-D, random directions otherwise."""
    d = P.shape[0]
    if d == 2:
        th = np.linspace(0, 2 * np.pi, n, endpoint=False)
        dirs = np.column_stack([np.cos(th), np.sin(th)])
    else:
        dirs = rng.standard_normal((n, d))
    q = np.einsum("ki,ij,kj->k", dirs, P, dirs)
    return dirs * np.sqrt(level / q)[:, None]


def _brute_force(Gm, Hm, ys, wpts, b) -> mp.mpf:
    """max |G (y + w) + H u| over the given y, w and every vertex of the input box.

    The search runs in floats on the mpmath G, H (rounded); the best 5 points
    are then re-evaluated in mpmath, so the returned value is a true value of
    |G (y + w) + H u| at a point of the set (a lower bound of the maximum).
    """
    Gf = np.array(Gm.tolist(), dtype=float)
    Hf = np.array(Hm.tolist(), dtype=float)
    U = np.array(list(itertools.product((-1.0, 1.0), repeat=len(b)))) * b
    vals = []
    for iw, w in enumerate(wpts):
        base = (ys + w) @ Gf.T  # (ny, d)
        for iu, u in enumerate(U):
            nrm = np.linalg.norm(base + Hf @ u, axis=1)
            iy = int(np.argmax(nrm))
            vals.append((float(nrm[iy]), iy, iw, iu))
    vals.sort(reverse=True)
    best = mp.mpf(0)
    for _, iy, iw, iu in vals[:5]:
        v = Gm * (_m(ys[iy].reshape(-1, 1)) + _m(wpts[iw].reshape(-1, 1))) + Hm * _m(U[iu].reshape(-1, 1))
        best = max(best, mp.sqrt(sum(v[i] ** 2 for i in range(v.rows))))
    return best


def _cases_c3():
    rng = np.random.default_rng(3)
    A = np.array([[1.0, 0.05], [0.0, 1.0]])
    B = np.array([[0.0], [0.05]])
    out = [("paper_box", A, B, np.eye(2), 3, "box", np.array([0.3])),
           ("paper_ball", A, B, np.eye(2), 3, "ball", np.array([0.02]))]
    A3, B3 = random_stabilisable(rng, 3, 2)
    out.append(("random_d3_m2_box", A3, B3, np.diag([1.0, 0.5, 2.0]), 2, "box", np.array([0.2, 0.1])))
    A4, B4 = random_stabilisable(rng, 4, 1)
    out.append(("random_d4_m1_ball", A4, B4, np.diag([1.0, 1e-6, 3.0, 1.0]), 3, "ball", np.array([0.05])))
    return out


C3_CASES = _cases_c3()


@pytest.mark.parametrize("name,A,B,Q,N,w_kind,r", C3_CASES, ids=[c[0] for c in C3_CASES])
def test_c3_bound_on_exact_gradient_map_dominates_mpmath_brute_force(name, A, B, Q, N, w_kind, r):
    d, m = B.shape
    R = np.eye(m)
    P = sla.solve_discrete_are(A, B, Q, R)
    Qf = 0.5 * ((1 + 1e-6) * P + (1 + 1e-6) * P.T)
    G, H = exact_gradient_map(A, B, Q, Qf, N)
    Gm, Hm = _mp_gradient_map(A, B, Q, Qf, N)
    P_ell = riccati_lower_bound(A, B, Q, R, Qf, N).P
    level = 0.3
    E = B if w_kind == "box" else np.eye(d)
    b = np.concatenate([np.full(m, 1.2), np.full((N - 1) * m, 0.8)])
    bound, info = gradient_norm_bound_sdp(G, H, P_ell, level, E, r, w_kind, b)
    assert info["exact"], info
    rng = np.random.default_rng(0)
    ys = _ellipse_points(P_ell, level, 720 if d == 2 else 400, rng)
    if w_kind == "box":
        wpts = (np.array(list(itertools.product((-1.0, 1.0), repeat=r.size))) * r) @ E.T
    else:
        wd = rng.standard_normal((24, d)) if d > 2 else np.column_stack([np.cos(np.arange(24) / 24 * 2 * np.pi), np.sin(np.arange(24) / 24 * 2 * np.pi)])
        wpts = r[0] * wd / np.linalg.norm(wd, axis=1, keepdims=True)
    brute = _brute_force(Gm, Hm, ys, wpts, b)
    assert mp.mpf(bound) >= brute
    assert bound <= 1.1 * float(brute)
    tri, tinfo = gradient_norm_bound_triangle(_exact_L(G, H, E), d, P_ell, level, E, r, w_kind, b)
    assert tri is not None and tri >= bound * (1 - 1e-12), tinfo


def test_shor_reduced_check_agrees_with_the_full_exact_check():
    """The Schur-reduced test accepts and rejects exactly where exact_psd(D - L^T L) does."""
    rng = np.random.default_rng(4)
    L = rng.standard_normal((2, 7))
    P = np.array([[2.0, 0.3], [0.3, 1.0]])
    LtL = rational_matmul(L.T, L)
    diag2 = np.full(5, 30.0)
    for a0 in (40.0, 20.0, 5.0, 1.0, 0.1):
        D = np.zeros((7, 7), dtype=object)
        D[:, :] = Fraction(0)
        for i in range(2):
            for j in range(2):
                D[i, j] = Fraction(a0) * Fraction(P[i, j])
        for j in range(5):
            D[2 + j, 2 + j] = Fraction(diag2[j])
        full = exact_psd(D - LtL).holds
        reduced = shor_certificate_holds(L, 2, P, a0, diag2)
        assert reduced <= full  # sound: never accepts what the full test rejects
        # t_j = float_up(1/D2_j) is exact for D2_j = 30 only up to rounding: agree away from the boundary
        if exact_psd(D - LtL - np.eye(7, dtype=object) * Fraction(1, 10**9)).holds:
            assert reduced
    assert not shor_certificate_holds(L, 2, P, 10.0, np.r_[diag2[:4], 0.0])  # a zero multiplier: refused


# ---- value_constants on the paper plant and on random plants


def _ingredients(A, B, Q, R, u_max, ua_max, radius, disturbance="matched"):
    d, m = B.shape
    P = sla.solve_discrete_are(A, B, Q, R)
    K = -np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
    Qf = (1 + 1e-6) * P
    Qf = 0.5 * (Qf + Qf.T)
    u_prime = u_max - ua_max
    alpha = float(min(u_prime[i] ** 2 / float(K[i] @ np.linalg.solve(Qf, K[i])) for i in range(m)))
    W = MatchedBox(B, radius) if disturbance == "matched" else Ball(float(np.linalg.norm(B, 2) * np.linalg.norm(radius)), d)
    # exact / alpha_exact: what the terminal code proves for these DARE ingredients (test_terminal.py).
    return SimpleNamespace(terminal=SimpleNamespace(K=K, Q_f=Qf, alpha=alpha, exact=True, alpha_exact=True), u_prime=u_prime,
                           bounds=SimpleNamespace(ua_max_i=ua_max), W=W)


def _value_cases():
    A = np.array([[1.0, 0.05], [0.0, 1.0]])
    B = np.array([[0.0], [0.05]])
    out = [("paper", A, B, np.eye(2), np.eye(1), 20, np.array([np.pi / 4]), np.array([0.5]), np.array([0.6]),
            np.array([np.pi / 6, np.pi / 3]), "matched")]
    rng = np.random.default_rng(21)
    A3, B3 = random_stabilisable(rng, 3, 2)
    out.append(("random_d3_m2", A3, B3, np.diag([1.0, 2.0, 0.5]), np.diag([1.0, 0.5]), 6, np.array([1.0, 1.5]),
                np.array([0.1, 0.2]), np.array([0.05, 0.05]), np.array([2.0, 1.0, 3.0]), "ball"))
    return out


VALUE_CASES = _value_cases()


@pytest.mark.parametrize("name,A,B,Q,R,N,u_max,ua_max,radius,x_max,dist", VALUE_CASES, ids=[c[0] for c in VALUE_CASES])
def test_value_constants_sound_sides_against_independent_computations(name, A, B, Q, R, N, u_max, ua_max, radius, x_max, dist):
    ing = _ingredients(A, B, Q, R, u_max, ua_max, radius, dist)
    w = float(np.linalg.norm(B, 2) * np.linalg.norm(radius)) * 1.01
    vc = value_constants(A, B, Q, R, N, u_max, ing, -x_max, x_max, (w, w / 1.01, w), n_dirs=24)
    k = vc.constants
    term = ing.terminal
    P_ell = vc.matrices["P_ell"]
    assert np.array_equal(vc.matrices["P_ric"], P_ell)
    # c against mpmath: E(c) in X and in {x^T Q_f x <= alpha}
    Pi = mp.inverse(_m(P_ell))
    c_X = min(mp.mpf(x_max[j]) ** 2 / Pi[j, j] for j in range(len(x_max)))
    E, _ = mp.eig(Pi * _m(term.Q_f))
    c_K = mp.mpf(term.alpha) / max(mp.re(e) for e in E)
    c_ref = min(c_X, c_K)
    assert mp.mpf(k["c"].sound) <= c_ref and (c_ref - mp.mpf(k["c"].sound)) / c_ref < 1e-12
    assert k["c"].sound <= k["c"].empirical
    # c1 = lambda_min(Q), proven
    assert k["c1"].sound == pytest.approx(float(np.min(np.diag(Q))), rel=1e-15) and k["c1"].sound <= np.min(np.diag(Q))
    # c2 against mpmath eigenvalues of the exact P_K (mpmath recursion)
    AK = _m(A) + _m(B) * _m(term.K)
    S = _m(Q) + _m(term.K).T * _m(R) * _m(term.K)
    PK = _m(term.Q_f)
    for _ in range(N):
        PK = S + AK.T * PK * AK
    EK, _ = mp.eigsy((PK + PK.T) / 2)
    lam = max(EK[i] for i in range(EK.rows))
    assert mp.mpf(k["c2"].sound) >= lam and (mp.mpf(k["c2"].sound) - lam) / lam < 1e-13
    assert k["c2"].sound >= k["c2"].empirical
    assert k["c2"].sound == pytest.approx(float(np.linalg.eigvalsh(exact_feedback_value(A, B, Q, R, term.Q_f, term.K, N).to_float()).max()), rel=1e-12)
    # gamma and c_bar: the exact formula of the sound floats, rounded up (not a float expression)
    c1, c2, c3 = (Fraction(k[n].sound) for n in ("c1", "c2", "c3"))
    assert k["gamma"].sound == float_up(1 - c1 / c2) and Fraction(k["gamma"].sound) >= 1 - c1 / c2
    assert k["c_bar"].sound == float_up(c2 * c3 * Fraction(w) / c1)
    # c3 proven and above its witness; c3_hat on the smaller level is no larger
    assert k["c3"].details["exact"] and k["c3"].sound >= k["c3"].empirical
    assert k["c3_hat"].sound <= k["c3"].sound * (1 + 1e-12)
    assert k["c3_hat"].details["c_hat_sound"] == min(k["c"].sound, k["c_bar"].sound)
    # the lower bound of V_m that carries all of it
    assert k["c"].details["P_ell"]["proven"] and k["c"].details["P_ell"]["relative_gap_to_float_riccati"] < 1e-10


def test_c2_without_assumption1_is_the_zero_input_cost():
    """Unproven terminal ingredients: u = K x need not be admissible, only the zero input is (always)."""
    name, A, B, Q, R, N, u_max, ua_max, radius, x_max, dist = VALUE_CASES[0]
    ing = _ingredients(A, B, Q, R, u_max, ua_max, radius, dist)
    ing.terminal.exact = False
    w = float(np.linalg.norm(B, 2) * np.linalg.norm(radius))
    k = value_constants(A, B, Q, R, N, u_max, ing, -x_max, x_max, (w, w, w), n_dirs=8).constants
    M = _m(ing.terminal.Q_f)
    for _ in range(N):
        M = _m(Q) + _m(A).T * M * _m(A)
    E, _ = mp.eigsy((M + M.T) / 2)
    lam = max(E[i] for i in range(E.rows))
    assert mp.mpf(k["c2"].sound) >= lam and (mp.mpf(k["c2"].sound) - lam) / lam < 1e-13
    assert "not proven" in k["c2"].method


def test_c3_falls_back_to_the_proven_triangle_bound(monkeypatch):
    """Without a proven SDP certificate the sound side is the part-by-part triangle bound (still above brute force)."""
    import certificates.constants as cm

    name, A, B, Q, N, w_kind, r = C3_CASES[0]
    R = np.eye(1)
    P = sla.solve_discrete_are(A, B, Q, R)
    Qf = 0.5 * ((1 + 1e-6) * P + (1 + 1e-6) * P.T)
    G, H = exact_gradient_map(A, B, Q, Qf, N)
    P_ell = riccati_lower_bound(A, B, Q, R, Qf, N).P
    b = np.concatenate([np.full(1, 1.2), np.full(N - 1, 0.8)])
    proven, _ = gradient_norm_bound_sdp(G, H, P_ell, 0.3, B, r, w_kind, b)
    monkeypatch.setattr(cm, "shor_certificate_holds", lambda *a, **k: False)
    bound, info = cm.gradient_norm_bound_sdp(G, H, P_ell, 0.3, B, r, w_kind, b)
    assert not info["exact"] and info["fallback"].startswith("triangle") and info["triangle"] == "proven part by part"
    assert bound >= proven
    Gm, Hm = _mp_gradient_map(A, B, Q, Qf, N)
    ys = _ellipse_points(P_ell, 0.3, 360, np.random.default_rng(1))
    wpts = (np.array([[-1.0], [1.0]]) * r) @ B.T
    assert mp.mpf(bound) >= _brute_force(Gm, Hm, ys, wpts, b)
