"""certificates.constants: the small proven pieces of c3, each against an exact value (issue 16).

``c3``'s sound and empirical sides share the input box and the gradient map,
so a wrong box moves both and no comparison of the two can see it; a
certificate check that accepts a lemma's premise it should reject, or a norm
rounded the wrong way, hides under the slack of an SDP.  Each piece here is
checked alone against Fractions.
"""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np
import pytest

import certificates.constants as C
from certificates.verified import Dyadic
from tests.conftest import smallest_float_above

Q = Fraction


def test_input_box_is_u_max_plus_ua_max_then_u_prime():
    """|v_0 + u^a| <= u_max with |u^a| <= u^a_max gives |v_0| <= u_max + u^a_max; later inputs lie in U'."""
    u_max, ua_max, u_prime = np.array([1.1, 6.0]), np.array([0.2, 0.7]), np.array([0.9, 5.3])
    b = C._input_box(u_max, ua_max, u_prime, 3)
    assert b.shape == (6,)
    for j in range(2):
        assert smallest_float_above(b[j], Q(u_max[j]) + Q(ua_max[j]))
    assert list(b[2:]) == [0.9, 5.3, 0.9, 5.3]
    assert list(C._input_box(np.array([2.0]), np.array([0.5]), np.array([1.5]), 1)) == [2.5]


@pytest.mark.parametrize("v", [[3e-5, 4e-5], [3.0 * 2**40, -4.0 * 2**40], [0.1, 0.2, 0.3], [5e-324], [0.0, 0.0]])
def test_norm_up_is_the_smallest_float_above_the_norm(v):
    u = C._norm_up(Dyadic.of(np.array(v).reshape(-1, 1)))
    sq = sum((Q(x) ** 2 for x in v), Q(0))
    assert isinstance(u, Fraction) and Q(u) ** 2 >= sq
    if sq:
        below = Q(math.nextafter(float(u), -math.inf))
        assert below < 0 or below**2 < sq


@pytest.mark.parametrize("diag2, a0", [([1.0, 0.0], 1.0), ([1.0, -2.0], 1.0), ([1.0, math.inf], 1.0),
                                       ([1.0, math.nan], 1.0), ([1.0, 1.0], -1.0), ([1.0, 1.0], math.inf)])
def test_shor_certificate_rejects_a_non_positive_or_infinite_multiplier(diag2, a0):
    """The lemma needs D2 > 0 finite and a0 >= 0 finite; with L = 0 the matrix test alone would pass."""
    L = np.zeros((2, 4))
    assert not C.shor_certificate_holds(L, 2, np.eye(2), a0, diag2)


def test_shor_certificate_against_the_matrix_it_stands_for():
    """blkdiag(a0 P, diag(D2)) - L^T L >= 0, decided by hand on small cases."""
    P = np.eye(1)
    # L = [l1, l2] (1 x 2): a0 - l1^2 >= 0, D2 - l2^2 >= 0 and (a0 - l1^2)(D2 - l2^2) >= (l1 l2)^2
    for l1, l2, a0, d2, holds in [(0.5, 0.5, 1.0, 1.0, True), (1.0, 1.0, 1.0, 1.0, False), (1.0, 0.0, 1.0, 1.0, True),
                                  (0.75, 0.5, 1.0, 1.0, True), (0.75, 0.75, 1.0, 1.0, False), (0.5, 1.0, 1.0, 2.0, True),
                                  (0.5, 1.0, 0.25, 2.0, False), (0.0, 0.0, 0.0, 1.0, True)]:
        L = np.array([[l1, l2]])
        exact = (Q(a0) - Q(l1) ** 2 >= 0 and Q(d2) - Q(l2) ** 2 >= 0
                 and (Q(a0) - Q(l1) ** 2) * (Q(d2) - Q(l2) ** 2) >= (Q(l1) * Q(l2)) ** 2)
        assert exact == holds
        assert C.shor_certificate_holds(L, 1, P, a0, [d2]) == holds, (l1, l2, a0, d2)


# One state, one disturbance channel, one input: max |G (y + E v) + H u| over 4 y^2 <= 1, |v| <= 1/2, |u| <= 1/4
# is 2 (1/2 + 1/2) + 3 / 4 = 11/4. Both bounds are tight here (rank-one L: the Shor relaxation is exact, and the
# triangle inequality holds with equality in one dimension).
G1, E1, H1, P1, R1, B1 = np.array([[2.0]]), np.array([[1.0]]), np.array([[3.0]]), np.array([[4.0]]), [0.5], [0.25]


# max |G (y + E v) + H u| over 4 y^2 <= level, |v| <= 1/2, |u| <= 1/4 with G = 2, E = 1, H = 3: sqrt(level) + 1 + 3/4,
# times the scale of G and H.  Levels 1/4 and 4 (not only 1, where level and 1/level agree); a small scale makes
# the multipliers and G^T G small, so a bound that clamps them at 1 shows.
LEVELS = [(0.25, Q(9, 4)), (1.0, Q(11, 4)), (4.0, Q(15, 4))]


@pytest.mark.parametrize("kind", ["box", "ball"])
@pytest.mark.parametrize("scale", [1.0, 1e-2])
@pytest.mark.parametrize("level, maximum", LEVELS)
def test_triangle_bound_of_a_one_dimensional_gradient_map_is_exact(kind, scale, level, maximum):
    G, H = G1 * scale, H1 * scale
    L = np.hstack([G, G @ E1, H])
    bound, info = C.gradient_norm_bound_triangle(L, 1, P1, level, E1, R1, kind, B1)
    assert info["triangle"] == "proven part by part"
    exact = maximum * Q(scale)
    assert exact * (1 - Q(1, 10**15)) <= Q(bound) <= exact * (1 + Q(1, 10**14))


@pytest.mark.parametrize("kind", ["box", "ball"])
@pytest.mark.parametrize("scale", [1.0, 1e-2])
@pytest.mark.parametrize("level, maximum", LEVELS)
def test_sdp_bound_of_a_one_dimensional_gradient_map_is_the_maximum(kind, scale, level, maximum):
    """The Shor relaxation is exact in one dimension: the proven bound is the maximum."""
    bound, info = C.gradient_norm_bound_sdp(G1 * scale, H1 * scale, P1, level, E1, R1, kind, B1)
    assert info["exact"] is True
    exact = maximum * Q(scale)
    assert exact * (1 - Q(1, 10**15)) <= Q(bound) <= exact * (1 + Q(1, 10**6))


# ---------------------------------------------------------------------------- the empirical side: witnesses


def _vertex_norms(g, H, b):
    import itertools

    return [float(np.linalg.norm(g + H @ (np.array(s) * b))) for s in itertools.product((-1.0, 1.0), repeat=b.size)]


@pytest.mark.parametrize("seed", range(6))
def test_greedy_input_vertex_is_attained_and_on_small_boxes_the_maximum(seed):
    """A witness of max |g + H u| over |u| <= b: the norm at a vertex of the box (attained), at most the maximum;
    with two inputs the flips reach the maximum."""
    rng = np.random.default_rng(seed)
    g, H, b = rng.standard_normal(3), rng.standard_normal((3, 2)), rng.uniform(0.2, 2.0, 2)
    if seed == 0:
        g = np.zeros(3)  # H^T g = 0: the start is the vertex b, not a point inside
    w, u = C._max_over_box_greedy(g, H, b)
    assert np.array_equal(np.abs(u), b)  # a vertex
    assert w == pytest.approx(float(np.linalg.norm(g + H @ u)), rel=1e-12)  # attained there
    assert w == pytest.approx(max(_vertex_norms(g, H, b)), rel=1e-12)


def test_greedy_input_vertex_improves_on_its_start():
    """g = (0.1, -1), H = [[1, 0.5], [0, 2]], b = (1, 1): the start sign(H^T g) = (1, -1) is not the maximum, a flip
    is (the search must run its sweeps and keep the better vertex)."""
    g, H, b = np.array([0.1, -1.0]), np.array([[1.0, 0.5], [0.0, 2.0]]), np.array([1.0, 1.0])
    start = np.sign(H.T @ g) * b
    assert float(np.linalg.norm(g + H @ start)) < max(_vertex_norms(g, H, b))  # the start is not the maximum
    w, u = C._max_over_box_greedy(g, H, b)
    assert w == pytest.approx(max(_vertex_norms(g, H, b)), rel=1e-12)
    assert w == pytest.approx(float(np.linalg.norm(g + H @ u)), rel=1e-12) and not np.array_equal(u, start)


def test_level_set_points_lie_on_the_boundary_and_the_inner_points_are_the_documented_scales():
    A, B = np.array([[1.0, 0.05], [0.0, 1.0]]), np.array([[0.0], [0.05]])
    Q, R, Qf, N = np.eye(2), np.eye(1), 20.0 * np.eye(2), 10
    reg = C._Regulator(A, B, Q, R, Qf, N, np.array([1.0]), np.array([0.8]))
    P = Q  # V_m(x) >= x^T Q x: {x^T Q x <= level} contains the level set
    level = 0.05
    boundary, inner = C.level_set_points(reg, P, level, 12, np.random.default_rng(0))
    assert boundary.shape == (12, 2)
    angles = np.mod(np.arctan2(boundary[:, 1], boundary[:, 0]), 2 * np.pi)
    assert np.allclose(angles, np.arange(12) * np.pi / 6)  # 12 equally spaced rays in 2-D
    for y in boundary:
        assert reg.value(y) <= level and reg.value(y * (1 + 1e-5)) > level  # on the boundary (24 bisections)
    assert np.array_equal(inner, np.vstack([boundary * s for s in (0.05, 0.25, 0.5, 0.75)]))


# ---- the formulas of gamma and c_bar, alone


def test_gamma_and_c_bar_formulas_and_when_they_are_not_defined():
    assert C.gamma_of(0.25, 0.5) == 0.5 and C.gamma_of(0.5, 0.25) == -1.0
    for c1, c2 in [(None, 1.0), (0.5, None), (0.5, 0.0), (0.5, -1.0), (0.5, math.nan)]:
        assert C.gamma_of(c1, c2) is None and C.gamma_upper(c1, c2) is None
    for c1, c2 in [(0.1, 0.3), (0.05, 0.43), (1e-3, 7.0), (0.0, 0.2), (2.0, 3.0)]:  # c2 below and above 1
        assert smallest_float_above(C.gamma_upper(c1, c2), 1 - Q(c1) / Q(c2))
    assert C.gamma_upper(0.1, math.inf) is None and C.gamma_upper(math.inf, 1.0) is None
    assert C.c_bar_of(0.5, 2.0, 3.0, 0.1) == pytest.approx(1.2, rel=1e-15)
    assert C.c_bar_of(0.05, 0.4, 1.1, 0.02) == pytest.approx(0.176, rel=1e-15)  # c1 < 1 is fine
    for args in [(0.0, 2.0, 3.0, 0.1), (-0.5, 2.0, 3.0, 0.1), (None, 2.0, 3.0, 0.1), (0.5, None, 3.0, 0.1),
                 (0.5, 2.0, None, 0.1), (0.5, 2.0, 3.0, None)]:
        assert C.c_bar_of(*args) is None and C.c_bar_upper(*args) is None
    for args in [(0.5, 2.0, 3.0, 0.1), (0.05, 0.43, 1.12, 0.02), (3.0, 1e3, 7.0, 1e-4)]:
        c1, c2, c3, w = (Q(v) for v in args)
        assert smallest_float_above(C.c_bar_upper(*args), c2 * c3 * w / c1)
    for args in [(0.5, math.inf, 3.0, 0.1), (0.5, 2.0, math.inf, 0.1), (0.5, 2.0, 3.0, math.inf), (math.inf, 2.0, 3.0, 0.1)]:
        assert C.c_bar_upper(*args) is None


@pytest.mark.parametrize("role", ["upper", "lower"])
def test_gap_at_zero(role):
    """gap = sound/empirical (upper) or empirical/sound (lower); a zero denominator gives 1 when both are 0, else inf."""
    assert C.Constant(0.0, 0.0, None, "", role).gap() == 1.0
    assert C.Constant(*((1.0, 0.0) if role == "upper" else (0.0, 1.0)), None, "", role).gap() == math.inf
    assert C.Constant(*((3.0, 2.0) if role == "upper" else (2.0, 3.0)), None, "", role).gap() == 1.5
    assert C.Constant(None, 2.0, None, "", role).gap() is None and C.Constant(2.0, None, None, "", role).gap() is None


# ---- the points of W' and the empirical gradient norm


def test_w_points_are_the_vertices_of_a_box_and_points_of_a_sphere():
    E, r = np.array([[1.0, 0.5], [0.0, 2.0], [1.0, 1.0]]), np.array([0.1, 0.3])
    got = C._w_points(E, r, "box", np.random.default_rng(0))
    want = [E @ np.array([s0 * 0.1, s1 * 0.3]) for s0 in (-1, 1) for s1 in (-1, 1)]
    assert got.shape == (4, 3)
    assert sorted(map(tuple, np.round(got, 14))) == sorted(map(tuple, np.round(want, 14)))
    for d in (2, 3):
        pts = C._w_points(np.eye(d), np.array([0.25]), "ball", np.random.default_rng(1))
        assert pts.shape[1] == d and len(pts) >= 16 and np.allclose(np.linalg.norm(pts, axis=1), 0.25, rtol=1e-14)
        assert np.linalg.matrix_rank(pts) == d  # not all on one line
    none = C._w_points(np.eye(2), np.array([math.inf]), "ball", np.random.default_rng(1))
    assert len(none) and not np.any(none)  # no finite radius: w = 0 only, a point of every W'


def test_empirical_gradient_norm_is_attained_at_its_witness():
    rng = np.random.default_rng(4)
    G, H, b = rng.standard_normal((2, 2)) * 0.1, rng.standard_normal((2, 3)) * 0.1, np.array([0.5, 0.2, 0.2])
    ys, wpts = rng.standard_normal((5, 2)), np.array([[0.0, 0.01], [0.0, -0.01]])
    val, wit = C._empirical_gradient_norm(G, H, b, ys, wpts)
    assert 0 < val < 1  # a start above 0 would be reported as attained
    x, w, u = (np.array(wit[k]) for k in ("x", "w", "u"))
    assert any(np.array_equal(x, y) for y in ys) and any(np.array_equal(w, p) for p in wpts)
    assert np.array_equal(np.abs(u), b) and val == pytest.approx(float(np.linalg.norm(G @ (x + w) + H @ u)), rel=1e-14)
    best = max(C._max_over_box_greedy(G @ (y + p), H, b)[0] for y in ys for p in wpts)
    assert val == best
    assert C._empirical_gradient_norm(np.zeros((2, 2)), np.zeros((2, 3)), b, ys, wpts) == (0.0, None)


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_min_value_on_faces_of_an_unstable_scalar_plant(sign):
    """x+ = 3 x + u, V = x^2 + u^2 + x+^2 (N = 1), |u| <= 1, X = [-2, 1] (and its mirror): on x = 1, u = -1 gives
    1 + 1 + 4 = 6 (and x+ = 2 leaves X, which must not matter: X constrains x_0 only); on x = -2, 4 + 1 + 25 = 30."""
    one = np.eye(1)
    lo, hi = sorted([sign * -2.0, sign * 1.0])
    val, arg = C._min_value_on_faces(3 * one, one, one, one, one, 1, np.array([lo]), np.array([hi]),
                                     np.array([1.0]), np.array([0.5]))
    assert val == pytest.approx(6.0, rel=1e-7) and arg == pytest.approx([sign], abs=1e-9)


# ---- value_constants: each empirical value is attained at the witness it reports
#
# A plant with c1 < 1 and c2 < 1 (so no test of "<= 1" for "<= 0" can pass by accident), three different
# values of w' (sound, empirical, paper), and two disturbance levels: c_bar below c (c3_hat on a smaller level)
# and above it (c3_hat = c3).  The references are an independent cvxpy QP of V_m and the rollout gradient.

PLANT = dict(A=np.array([[0.9, 0.2], [0.0, 0.8]]), B=np.array([[0.0], [0.1]]), Q=np.diag([0.05, 0.08]),
             R=np.array([[0.05]]), N=3, u_max=np.array([1.0]), ua_max=np.array([0.2]), x_max=np.array([1.5, 2.0]))
W_SMALL, W_LARGE = (0.02, 0.015, 0.025), (2.0, 1.5, 2.5)


@pytest.fixture(scope="module")
def runs():
    from tests.certificates.test_constants import _ingredients

    p = PLANT
    ing = _ingredients(p["A"], p["B"], p["Q"], p["R"], p["u_max"], p["ua_max"], np.array([0.1]))
    out = {w: C.value_constants(p["A"], p["B"], p["Q"], p["R"], p["N"], p["u_max"], ing, -p["x_max"], p["x_max"], w,
                                n_dirs=16) for w in (W_SMALL, W_LARGE)}
    out["default_dirs"] = C.value_constants(p["A"], p["B"], p["Q"], p["R"], p["N"], p["u_max"], ing, -p["x_max"],
                                            p["x_max"], W_SMALL)
    out["ing"] = ing
    return out


def _V(x, first_box, Q_f):
    """V_m(x) and its inputs by cvxpy (CLARABEL): sum |x_i|_Q^2 + |u_i|_R^2 + |x_N|_Qf^2, |u_0| <= first_box,
    |u_i| <= u' later; no state constraints."""
    import cvxpy as cp

    p = PLANT
    A, B, N = p["A"], p["B"], p["N"]
    u = cp.Variable((N, 1))
    xs, cost = [np.asarray(x, float)], 0
    for i in range(N):
        cost += cp.quad_form(xs[i], p["Q"]) + cp.quad_form(u[i], p["R"])
        xs.append(A @ xs[i] + B @ u[i])
    cost += cp.quad_form(xs[N], Q_f)
    u_prime = p["u_max"] - p["ua_max"]
    prob = cp.Problem(cp.Minimize(cost), [cp.abs(u[0]) <= first_box, cp.abs(u[1:]) <= u_prime[0]])
    prob.solve(solver=cp.CLARABEL, tol_gap_abs=1e-12, tol_gap_rel=1e-12, tol_feas=1e-12)
    return float(prob.value), np.asarray(u.value)


def _rollout_gradient(x, u, Q_f):
    """grad_x of sum |x_i|_Q^2 + |x_N|_Qf^2 for the fixed inputs u: 2 sum_i (A^i)^T Qbar_i x_i."""
    p = PLANT
    A, B, N = p["A"], p["B"], p["N"]
    g, xi, Ai = np.zeros(2), np.asarray(x, float), np.eye(2)
    for i in range(N + 1):
        g += 2 * Ai.T @ (Q_f if i == N else p["Q"]) @ xi
        if i < N:
            xi, Ai = A @ xi + B @ u[i:i + 1], A @ Ai
    return g


def test_c1_and_c2_are_attained_at_their_witnesses_and_bound_the_boundary_samples(runs):
    Q_f = runs["ing"].terminal.Q_f
    for w in (W_SMALL, W_LARGE):
        vc = runs[w]
        k = vc.constants
        x1 = np.array(k["c1"].details["witness"]["x"])
        V1, u1 = _V(x1, PLANT["u_max"], Q_f)
        stage = x1 @ PLANT["Q"] @ x1 + PLANT["R"][0, 0] * u1[0, 0] ** 2
        assert k["c1"].empirical == pytest.approx(stage / (x1 @ x1), rel=1e-6)
        x2 = np.array(k["c2"].details["witness"]["x"])
        assert k["c2"].empirical == pytest.approx(_V(x2, PLANT["u_max"], Q_f)[0] / (x2 @ x2), rel=1e-7)
        assert k["c1"].empirical < 1 and k["c2"].sound < 1
        for x in vc.samples["X_c"]:  # the extremes over the samples include the boundary ones
            V, u = _V(x, PLANT["u_max"], Q_f)
            assert V / (x @ x) <= k["c2"].empirical * (1 + 1e-7)
            assert (x @ PLANT["Q"] @ x + PLANT["R"][0, 0] * u[0, 0] ** 2) / (x @ x) >= k["c1"].empirical * (1 - 1e-6)
        assert k["c1"].paper == 0.05 and k["c1"].sound == 0.05  # lambda_min(Q)


@pytest.mark.parametrize("name", ["c3", "c3_hat"])
def test_c3_is_attained_at_its_witness(runs, name):
    """|grad_x V(x + w, u)| at the witness (a boundary point, a vertex of W' = B [-0.1, 0.1], a vertex of the input
    box (u_max + u^a_max, u', u'))."""
    Q_f = runs["ing"].terminal.Q_f
    for w_prime in (W_SMALL, W_LARGE):
        k = runs[w_prime].constants
        wit = k[name].details["witness"]
        x, w, u = (np.array(wit[key]) for key in ("x", "w", "u"))
        assert w == pytest.approx([0.0, 0.01], abs=1e-17) or w == pytest.approx([0.0, -0.01], abs=1e-17)
        assert np.abs(u) == pytest.approx([1.2, 0.8, 0.8], rel=1e-15)
        assert k[name].empirical == pytest.approx(float(np.linalg.norm(_rollout_gradient(x + w, u, Q_f))), rel=1e-12)
        assert k[name].empirical <= k[name].sound
        level = k["c3_hat"].details["c_hat_sound"] if name == "c3_hat" else k["c"].sound
        V, _ = _V(x, PLANT["u_max"], Q_f)
        assert V == pytest.approx(level, rel=1e-5)  # x is on the boundary of X_level(0)


def test_c3_hat_is_taken_on_the_smaller_level_only_when_c_bar_is_below_c(runs):
    small, large = runs[W_SMALL].constants, runs[W_LARGE].constants
    assert small["c_bar"].sound < small["c"].sound
    assert small["c3_hat"].details["c_hat_sound"] == small["c_bar"].sound and "same_as" not in small["c3_hat"].details
    assert small["c3_hat"].sound < 0.9 * small["c3"].sound  # on the smaller level: a smaller constant
    assert small["c3_hat"].empirical < small["c3"].empirical
    assert large["c_bar"].sound > large["c"].sound
    assert large["c3_hat"].details["c_hat_sound"] == large["c"].sound and "same_as" in large["c3_hat"].details
    assert (large["c3_hat"].sound, large["c3_hat"].empirical) == (large["c3"].sound, large["c3"].empirical)


def test_gamma_and_c_bar_sides_use_their_own_constants(runs):
    """Each side of gamma and c_bar from the same side of c1, c2, c3 and w' (sound, empirical, paper differ)."""
    import mpmath as mp

    p = PLANT
    L = mp.sqrt(max(mp.eigsy(mp.matrix(p["A"].T @ p["A"]))[0]))
    lam_Qf = max(np.linalg.eigvalsh(runs["ing"].terminal.Q_f))
    N, lam_Q = p["N"], 0.08
    for w in (W_SMALL, W_LARGE):
        k = runs[w].constants
        c2_paper = L**N * lam_Qf + lam_Q * (1 - L**N) / (1 - L)  # the paper's sum, in closed form
        corrected = L ** (2 * N) * lam_Qf + lam_Q * (1 - L ** (2 * N)) / (1 - L**2)
        assert k["c2"].paper == pytest.approx(float(c2_paper), rel=1e-12)
        assert k["c2"].details["corrected_formula"] == pytest.approx(float(corrected), rel=1e-12)
        assert k["gamma"].empirical == pytest.approx(1 - k["c1"].empirical / k["c2"].empirical, rel=1e-15)
        assert k["gamma"].paper == pytest.approx(1 - 0.05 / k["c2"].paper, rel=1e-15)
        assert smallest_float_above(k["gamma"].sound, 1 - Q(k["c1"].sound) / Q(k["c2"].sound))
        e = k["c2"].empirical * k["c3"].empirical * w[1] / k["c1"].empirical
        assert k["c_bar"].empirical == pytest.approx(e, rel=1e-14)
        assert k["c_bar"].paper == pytest.approx(k["c2"].paper * k["c3"].sound * w[2] / 0.05, rel=1e-14)
        assert smallest_float_above(k["c_bar"].sound, Q(k["c2"].sound) * Q(k["c3"].sound) * Q(w[0]) / Q(k["c1"].sound))


def test_c_details_the_float_levels_the_faces_and_the_timings(runs):
    for key in (W_SMALL, W_LARGE, "default_dirs"):
        vc = runs[key]
        c = vc.constants["c"]
        d = c.details
        P = vc.matrices["P_ell"]
        Pi = np.linalg.inv(P)
        assert d["c_X_float"] == pytest.approx(min(1.5**2 / Pi[0, 0], 2.0**2 / Pi[1, 1]), rel=1e-12)
        assert d["c_X"] <= d["c_X_float"] * (1 + 1e-12)
        gap = np.max(np.abs(vc.matrices["P_ric_float"] - P)) / np.max(np.abs(vc.matrices["P_ric_float"]))
        assert d["P_ell"]["relative_gap_to_float_riccati"] == pytest.approx(gap, rel=1e-9, abs=1e-300)
        # the face witness: on a face of X, V there (first input in the wide box) is the minimum reported
        x = np.array(d["argmin_on_faces"])
        assert np.all(np.abs(x) <= PLANT["x_max"] * (1 + 1e-9))
        assert np.any(np.isclose(np.abs(x), PLANT["x_max"], rtol=1e-9))
        V, _ = _V(x, PLANT["u_max"] + PLANT["ua_max"], runs["ing"].terminal.Q_f)
        assert d["min_V_on_faces"] == pytest.approx(V, rel=1e-6)
        assert c.empirical == min(d["alpha"], d["min_V_on_faces"]) and c.sound <= c.empirical
        t = vc.timings
        assert all(0 <= v <= t["total_s"] for n, v in t.items() if n.endswith("_s"))
    assert runs["default_dirs"].samples["X_c"].shape == (256, 2)  # the documented default in 2-D


def test_directions_in_higher_dimensions_are_unit_and_include_every_signed_axis():
    D = C._directions(3, 10, np.random.default_rng(0))
    assert D.shape == (16, 3) and np.allclose(np.linalg.norm(D, axis=1), 1.0, rtol=1e-15)
    for row in np.vstack([np.eye(3), -np.eye(3)]):
        assert any(np.array_equal(row, r) for r in D)


def test_mpc_solves_counts_every_solve(monkeypatch):
    """timings["mpc_solves"] is the number of MPC solves value_constants made (a count kept beside the solver)."""
    from controller.tracking_mpc import TrackingMPC
    from tests.certificates.test_constants import _ingredients

    calls = []
    solve = TrackingMPC.solve
    monkeypatch.setattr(TrackingMPC, "solve", lambda self, *a, **k: calls.append(1) or solve(self, *a, **k))
    p = PLANT
    ing = _ingredients(p["A"], p["B"], p["Q"], p["R"], p["u_max"], p["ua_max"], np.array([0.1]))
    vc = C.value_constants(p["A"], p["B"], p["Q"], p["R"], p["N"], p["u_max"], ing, -p["x_max"], p["x_max"], W_SMALL,
                           n_dirs=8)
    assert vc.timings["mpc_solves"] == len(calls) > 8


def test_level_set_points_keep_a_ray_point_that_is_already_inside():
    """P = 4 x (a lower bound of V_m) draws E(level) inside the level set: every ray's point on E(level) is kept
    as it is (V there is at most level, no bisection)."""
    A, B = np.array([[1.0, 0.05], [0.0, 1.0]]), np.array([[0.0], [0.05]])
    Q, R, Qf, N = np.eye(2), np.eye(1), 20.0 * np.eye(2), 10
    reg = C._Regulator(A, B, Q, R, Qf, N, np.array([1.0]), np.array([0.8]))
    P, level = 4.0 * C.riccati_value(A, B, Q, R, Qf, N), 0.05
    boundary, _ = C.level_set_points(reg, P, level, 8, np.random.default_rng(0))
    for y in boundary:
        assert float(y @ P @ y) == pytest.approx(level, rel=1e-12)  # on E(level): the ray's point itself
        assert reg.value(y) <= level


def test_min_value_on_faces_with_later_inputs_bounded():
    """N = 2, x+ = 3 x + u, |u_0| <= 1, |u_1| <= 1/2, X = [-2, 1]: the bound on u_1 is active (alone, u_1 would be
    -1.5 x_1); the face x = 1 against a second method (scipy's bounded minimiser on the two inputs)."""
    from scipy.optimize import minimize

    one = np.eye(1)

    def cost(u):
        x1 = 3.0 + u[0]
        x2 = 3.0 * x1 + u[1]
        return 1.0 + u[0] ** 2 + x1**2 + u[1] ** 2 + x2**2

    ref = minimize(cost, np.zeros(2), bounds=[(-1.0, 1.0), (-0.5, 0.5)], method="L-BFGS-B", options={"ftol": 1e-15})
    val, arg = C._min_value_on_faces(3 * one, one, one, one, one, 2, np.array([-2.0]), np.array([1.0]),
                                     np.array([1.0]), np.array([0.5]))
    assert abs(ref.x[1]) == pytest.approx(0.5) and val == pytest.approx(ref.fun, rel=1e-7)
    assert arg == pytest.approx([1.0], abs=1e-9)


def test_default_number_of_directions_in_three_dimensions():
    """96 d random directions plus the 2 d signed axes (documented in value_constants)."""
    from tests.certificates.test_constants import _ingredients

    A, B = np.diag([0.9, 0.8, 0.7]), np.array([[0.1], [0.0], [0.1]]) + np.array([[0.0], [0.1], [0.0]])
    Q, R, u_max, ua_max = 0.1 * np.eye(3), np.eye(1), np.array([1.0]), np.array([0.1])
    ing = _ingredients(A, B, Q, R, u_max, ua_max, np.array([0.05]))
    x_max = np.array([2.0, 2.0, 2.0])
    vc = C.value_constants(A, B, Q, R, 2, u_max, ing, -x_max, x_max, (0.01, 0.01, 0.01))
    assert vc.samples["X_c"].shape == (96 * 3 + 6, 3)


# ---- value_constants: the other branches (no W, no sound w', a singular Q, unproven pieces, other boxes X)


def _run(monkeypatch=None, *, Q=None, W="matched", w_prime=W_SMALL, x_max=None, x_min=None, n_dirs=16):
    from tests.certificates.test_constants import _ingredients

    p = PLANT
    Q = p["Q"] if Q is None else Q
    ing = _ingredients(p["A"], p["B"], Q, p["R"], p["u_max"], p["ua_max"], np.array([0.1]))
    if W is None:
        ing.W = None
    x_max = p["x_max"] if x_max is None else np.asarray(x_max, float)
    x_min = -x_max if x_min is None else np.asarray(x_min, float)
    t0 = __import__("time").perf_counter()
    vc = C.value_constants(p["A"], p["B"], Q, p["R"], p["N"], p["u_max"], ing, x_min, x_max, w_prime, n_dirs=n_dirs)
    return vc, __import__("time").perf_counter() - t0, ing


def test_without_W_the_disturbance_is_the_ball_of_the_sound_w_prime():
    vc, _, _ = _run(W=None, w_prime=(0.02, 0.015, 0.025))
    c3 = vc.constants["c3"]
    assert c3.details["exact"] and np.linalg.norm(c3.details["witness"]["w"]) == pytest.approx(0.02, rel=1e-14)
    vc, _, _ = _run(W=None, w_prime=(None, 0.015, 0.025))  # no sound w': no sound c3, the witness takes w = 0
    c3 = vc.constants["c3"]
    assert c3.sound is None and "disturbance" in c3.details["not_proven"] and not any(c3.details["witness"]["w"])
    assert vc.constants["c_bar"].sound is None and vc.constants["c_bar"].empirical is not None


@pytest.mark.parametrize("Q", [np.diag([0.05, 0.0]), np.outer([0.25, 0.625], [0.25, 0.625])])
def test_a_singular_Q_gives_c1_zero_and_no_c_bar(Q):
    """A PSD, not PD, Q: lambda_min(Q) = 0, proven (for the rank-one Q the float eigenvalue is -7e-18 and the proven
    lower bound is negative, so c1 = 0 comes from the exact PSD test); gamma = 1 exactly; c_bar needs c1 > 0."""
    vc, _, _ = _run(Q=Q)
    k = vc.constants
    assert k["c1"].sound == 0.0 and k["gamma"].sound == 1.0
    assert k["c_bar"].sound is None and k["c3_hat"].details["c_hat_sound"] == k["c"].sound


def test_without_a_proven_lower_bound_of_V_no_level_and_no_c3(monkeypatch):
    """riccati_lower_bound fails: no outer ellipsoid, so no sound c (and no sound c3); the samples are taken at the
    float level min(c_X, c_K) of the float Riccati matrix."""
    def fail(*a, **k):
        raise C.ProofFailed("stage 2 not proven")

    monkeypatch.setattr(C, "riccati_lower_bound", fail)
    vc, _, ing = _run()
    k, d = vc.constants, vc.constants["c"].details
    assert k["c"].sound is None and d["not_proven"] == "no proven quadratic lower bound of V_m: stage 2 not proven"
    assert k["c3"].sound is None and "no proven level" in k["c3"].details["not_proven"]
    level = min(d["c_X_float"], d["c_K_float"])
    assert d["c_K_float"] < d["c_X_float"] or d["c_X_float"] < d["c_K_float"]  # the min decides
    for x in vc.samples["X_c"]:
        V, _ = _V(x, PLANT["u_max"], ing.terminal.Q_f)
        assert V <= level * (1 + 1e-6) and V >= level * (1 - 1e-5)


def test_with_a_proven_lower_bound_but_no_proven_level_no_c3(monkeypatch):
    def fail(*a, **k):
        raise C.ProofFailed("face 1 not proven")

    monkeypatch.setattr(C, "level_in_box", fail)
    vc, _, _ = _run()
    k = vc.constants
    assert k["c"].sound is None and k["c"].details["not_proven"] == "face 1 not proven"
    assert vc.matrices["P_ell"] is not None
    assert k["c3"].sound is None and "no proven level" in k["c3"].details["not_proven"] and k["c3"].empirical > 0


def test_a_box_with_the_origin_on_a_face_has_level_0():
    """E(c) inside X with 0 on a face of X: only c = 0 (the config refuses such an X; the function does not fail)."""
    vc, _, _ = _run(x_min=[0.0, -2.0], x_max=[1.5, 2.0])
    c = vc.constants["c"]
    assert c.sound == 0.0 and c.details["c_X_float"] == 0.0 and c.details["c_X"] == 0.0
    assert vc.constants["c1"].empirical is None and vc.constants["c1"].details["witness"]["x"] is None


@pytest.mark.parametrize("x_min, x_max", [([-0.8, -0.5], [0.9, 0.7]), ([-100.0, -3.0], [100.0, 3.0])])
def test_c_on_other_boxes_and_the_face_minimum_with_the_first_input_in_its_wide_box(x_min, x_max):
    """A box with faces below 1 (and asymmetric) and a wide one, where V's minimum over the faces of X (on
    x_2 = +-3) needs the first input at its bound u_max + u^a_max = 1.2 (the adaptive input may take up to u^a_max
    of u_max)."""
    vc, wall, ing = _run(x_min=x_min, x_max=x_max)
    c, d = vc.constants["c"], vc.constants["c"].details
    Pi = np.linalg.inv(vc.matrices["P_ell"])
    faces = [lim**2 / Pi[j, j] for j in range(2) for lim in (x_min[j], x_max[j])]
    assert d["c_X_float"] == pytest.approx(min(faces), rel=1e-12) and d["c_X"] <= d["c_X_float"] * (1 + 1e-12)
    assert d["c_K"] <= d["c_K_float"] * (1 + 1e-9) and d["c_K_float"] == pytest.approx(d["c_K"], rel=1e-9)
    x = np.array(d["argmin_on_faces"])
    V, u = _V(x, PLANT["u_max"] + PLANT["ua_max"], ing.terminal.Q_f)
    assert d["min_V_on_faces"] == pytest.approx(V, rel=1e-6)
    if x_max[0] > 1:
        assert abs(u[0, 0]) == pytest.approx(1.2, rel=1e-6)  # the wide first box is active
        assert _V(x, PLANT["u_max"], ing.terminal.Q_f)[0] > V * (1 + 1e-3)  # a narrower box would not do
    assert vc.timings["total_s"] <= wall


def test_c_hat_empirical_and_the_plotted_c_bar_level_set(runs):
    for w in (W_SMALL, W_LARGE):
        vc = runs[w]
        k = vc.constants
        assert k["c3_hat"].details["c_hat_empirical"] == min(k["c"].empirical, k["c_bar"].empirical)
        pts = vc.samples["X_c_bar"]  # plotted in 2-D: points of the boundary of {V_m <= c_bar}
        assert len(pts) >= 16
        level = k["c_bar"].sound
        Vs = [_V(x, PLANT["u_max"], runs["ing"].terminal.Q_f)[0] for x in pts[:8]]
        assert all(v <= level * (1 + 1e-6) for v in Vs) and max(Vs) >= level * (1 - 1e-5)


def test_ratio_witness_without_a_point_away_from_the_origin():
    pts = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 2.0]])
    vals = np.array([5.0, 3.0, 4.0])  # ratios 3 and 1 (the origin is left out)
    assert C._ratio_witness(vals, pts, np.argmin) == (1.0, {"x": [0.0, 2.0]})
    assert C._ratio_witness(vals, pts, np.argmax) == (3.0, {"x": [1.0, 0.0]})
    val, wit = C._ratio_witness(np.zeros(2), np.zeros((2, 2)), np.argmin)
    assert val is None and wit["x"] is None and "level is 0" in wit["reason"]
