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

Q = Fraction


def _smallest_float_above(u: float, q: Fraction) -> bool:
    return Q(u) >= q and Q(math.nextafter(u, -math.inf)) < q


def test_input_box_is_u_max_plus_ua_max_then_u_prime():
    """|v_0 + u^a| <= u_max with |u^a| <= u^a_max gives |v_0| <= u_max + u^a_max; later inputs lie in U'."""
    u_max, ua_max, u_prime = np.array([1.1, 6.0]), np.array([0.2, 0.7]), np.array([0.9, 5.3])
    b = C._input_box(u_max, ua_max, u_prime, 3)
    assert b.shape == (6,)
    for j in range(2):
        assert _smallest_float_above(b[j], Q(u_max[j]) + Q(ua_max[j]))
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
