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


@pytest.mark.parametrize("kind", ["box", "ball"])
def test_triangle_bound_of_a_one_dimensional_gradient_map_is_exact(kind):
    L = np.hstack([G1, G1 @ E1, H1])
    bound, info = C.gradient_norm_bound_triangle(L, 1, P1, 1.0, E1, R1, kind, B1)
    assert info["triangle"] == "proven part by part"
    assert Q(11, 4) <= Q(bound) <= Q(11, 4) * (1 + Q(1, 10**14))


@pytest.mark.parametrize("kind", ["box", "ball"])
def test_sdp_bound_of_a_one_dimensional_gradient_map_is_the_maximum(kind):
    bound, info = C.gradient_norm_bound_sdp(G1, H1, P1, 1.0, E1, R1, kind, B1)
    assert info["exact"] is True
    assert Q(11, 4) <= Q(bound) <= Q(11, 4) * (1 + Q(1, 10**5))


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
    w = C._max_over_box_greedy(g, H, b)
    norms = _vertex_norms(g, H, b)
    assert min(abs(w - v) for v in norms) <= 1e-12 * max(1.0, w)
    assert w == pytest.approx(max(norms), rel=1e-12)


def test_greedy_input_vertex_improves_on_its_start():
    """g = (0.1, -1), H = [[1, 0.5], [0, 2]], b = (1, 1): the start sign(H^T g) = (1, -1) is not the maximum, a flip
    is (the search must run its sweeps and keep the better vertex)."""
    g, H, b = np.array([0.1, -1.0]), np.array([[1.0, 0.5], [0.0, 2.0]]), np.array([1.0, 1.0])
    start = np.sign(H.T @ g) * b
    assert float(np.linalg.norm(g + H @ start)) < max(_vertex_norms(g, H, b))  # the start is not the maximum
    assert C._max_over_box_greedy(g, H, b) == pytest.approx(max(_vertex_norms(g, H, b)), rel=1e-12)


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
