"""certificates.tightening: the proven support of Z, piece by piece, against exact Fractions (issue 16).

The end-to-end tests of ``test_tightening.py`` compare ``support_upper`` with
an mpmath reference, but every proven step rounds outward, so a piece that is
wrong by an ulp, or wrong for one kind of set, hides under the slack of the
others.  Here each piece is checked alone, on inputs that make it decide:
asymmetric boxes with bounds other than +-1, intervals of either sign and
touching 0, the exact fallback, and the last rounding of each support.
"""

from __future__ import annotations

import itertools
import math
from fractions import Fraction

import numpy as np
import pytest

import certificates.tightening as T
from certificates.tightening import Ball, BoxSet, MatchedBox, minimal_rpi_outer
from certificates.verified import Dyadic
from tests.conftest import largest_float_below, smallest_float_above

Q = Fraction


def _ulps_above(u: float, q: Fraction, n: int) -> bool:
    """``q <= u``, and ``u`` is at most ``n`` floats above the smallest float ``>= q``."""
    if Q(u) < q:
        return False
    for _ in range(n):
        u = math.nextafter(u, -math.inf)
        if Q(u) < q:
            return True
    return Q(u) < q


# ---------------------------------------------------------------------------- interval products


ENDS = [-3.0, -1.5, -0.1, 0.0, 0.1, 0.7, 2.5]


@pytest.mark.parametrize("x", [(a, b) for a, b in itertools.combinations_with_replacement(ENDS, 2)])
def test_interval_product_encloses_the_corners_and_is_tight(x):
    xl, xh = x
    for yl, yh in [(-2.0, -0.3), (-0.3, 0.0), (0.0, 0.3), (-0.7, 1.9), (1.1, 1.1), (0.1, 3.0)]:
        lo, hi = T._interval_mul(np.array([xl]), np.array([xh]), np.array([yl]), np.array([yh]))
        corners = [Q(a) * Q(b) for a in (xl, xh) for b in (yl, yh)]
        assert Q(float(lo[0])) <= min(corners) and max(corners) <= Q(float(hi[0]))
        # one ulp outward of the correctly rounded extreme: at most two floats from the exact one
        assert _ulps_above(-float(lo[0]), -min(corners), 2) and _ulps_above(float(hi[0]), max(corners), 2)


@pytest.mark.filterwarnings("ignore:invalid value encountered in multiply:RuntimeWarning")
def test_interval_product_with_an_infinite_end():
    """0 * inf is NaN in IEEE: it must not shrink the enclosure ([0, 1] * [1, inf] = [0, inf])."""
    lo, hi = T._interval_mul(np.array([0.0]), np.array([1.0]), np.array([1.0]), np.array([math.inf]))
    assert lo[0] <= 0.0 and hi[0] == math.inf


def test_rows_times_encloses_the_exact_product():
    rng = np.random.default_rng(5)
    for _ in range(20):
        k, d = 3, 3
        c = rng.standard_normal((k, d))
        w = np.abs(rng.standard_normal((k, d))) * 1e-3
        A = rng.standard_normal((d, d))
        Aw = np.abs(rng.standard_normal((d, d))) * 1e-3
        lo, hi = T._rows_times(c - w, c + w, A - Aw, A + Aw)
        for corner in itertools.product((0, 1), repeat=2):  # the centre and the extreme corners of r and A
            R = c - w if corner[0] else c + w
            M = A - Aw if corner[1] else A + Aw
            for i in range(k):
                for j in range(d):
                    exact = sum((Q(R[i, t]) * Q(M[t, j]) for t in range(d)), Q(0))
                    assert Q(float(lo[i, j])) <= exact <= Q(float(hi[i, j]))
        # a point row times a point matrix: 2 d roundings outward, each within an ulp of sum |c_t A_tj|
        lo, hi = T._rows_times(c, c, A, A)
        for i in range(k):
            for j in range(d):
                exact = sum((Q(c[i, t]) * Q(A[t, j]) for t in range(d)), Q(0))
                slack = 4 * d * Q(2.0**-52) * sum((abs(Q(c[i, t]) * Q(A[t, j])) for t in range(d)), Q(0))
                assert exact - slack <= Q(float(lo[i, j])) <= exact <= Q(float(hi[i, j])) <= exact + slack


# ---------------------------------------------------------------------------- support of W


def _exact_box_support(lo, hi, c) -> Fraction:
    return sum((max(Q(v) * Q(float(h)), Q(v) * Q(float(lw))) for v, lw, h in zip(c, lo, hi)), Q(0))


def _exact_matched_support(B, r, c) -> Fraction:
    return sum((Q(float(r[j])) * abs(sum((Q(c[t]) * Q(B[t, j]) for t in range(len(c))), Q(0))) for j in range(B.shape[1])),
               Q(0))


BOX = BoxSet([-0.3, -2.5], [0.7, 0.4])  # asymmetric, bounds other than +-1: h(c) != h(-c)
MATCHED = MatchedBox(np.array([[0.5, -1.0], [2.0, 0.25]]), [0.3, 1.7])
ROWS = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0], [0.6, -1.3], [-2.2, 0.9]])


#: W, its exact support, and how many floats above it the proven bound may be: on point rows, on interval rows
#: (None: only above; the matched box's interval bound takes |y| per channel over the interval, not the corners).
SETS = {
    "box": (BOX, lambda c: _exact_box_support(BOX.lo, BOX.hi, c), 6, 8),
    "matched": (MATCHED, lambda c: _exact_matched_support(MATCHED.B, MATCHED.radius, c), 12, None),
}


@pytest.mark.parametrize("name", list(SETS))
def test_support_on_point_rows_is_the_exact_support(name):
    W, exact, ulps, _ = SETS[name]
    up = T._hw_upper_interval(W, ROWS, ROWS)
    for c, u in zip(ROWS, up):
        ref = exact(c)
        assert _ulps_above(float(u), ref, ulps)
        assert T._hw_exact_upper(W, Dyadic.of(c.reshape(1, -1))) == ref


@pytest.mark.parametrize("name", list(SETS))
def test_support_on_interval_rows_covers_every_row_in_the_interval(name):
    W, exact, _, ulps = SETS[name]
    rl, rh = ROWS - 0.05, ROWS + 0.05
    up = T._hw_upper_interval(W, rl, rh)
    for lo_row, hi_row, u in zip(rl, rh, up):
        # h_W is convex in c: its maximum over the box of rows is at a corner
        best = max(exact(np.where(np.array(bits), hi_row, lo_row)) for bits in itertools.product((0, 1), repeat=2))
        assert Q(float(u)) >= best and (ulps is None or _ulps_above(float(u), best, ulps))


def test_ball_support_on_point_and_interval_rows():
    ball = Ball(0.7, 2)
    up = T._hw_upper_interval(ball, ROWS, ROWS)
    for c, u in zip(ROWS, up):
        sq = sum((Q(v) ** 2 for v in c), Q(0))
        assert Q(float(u)) ** 2 >= Q(0.7) ** 2 * sq  # u >= 0.7 |c|
        assert float(u) <= 0.7 * math.hypot(*c) * (1 + 1e-14)
    rl, rh = ROWS - 0.05, ROWS + 0.05
    up = T._hw_upper_interval(ball, rl, rh)
    for lo_row, hi_row, u in zip(rl, rh, up):
        far = np.maximum(np.abs(lo_row), np.abs(hi_row))
        assert Q(float(u)) ** 2 >= Q(0.7) ** 2 * sum((Q(v) ** 2 for v in far), Q(0))


# ---------------------------------------------------------------------------- support of Z


def _reference_fs(A_K: np.ndarray, W, a: np.ndarray, s: int) -> Fraction:
    """sum_{i<s} h_W((A_K^i)^T a) exactly (W a box or a matched box; A_K at its exact float values)."""
    row = [Q(v) for v in a]
    total = Q(0)
    for _ in range(s):
        c = np.array(row, dtype=object)
        total += (_exact_box_support(W.lo, W.hi, c) if isinstance(W, BoxSet) else _exact_matched_support(W.B, W.radius, c))
        row = [sum((row[t] * Q(A_K[t, j]) for t in range(len(row))), Q(0)) for j in range(len(row))]
    return total


def test_fs_support_upper_takes_the_exact_sum_when_the_intervals_wrap():
    """A rotation of spectral radius 0.95 with |A_K| of spectral radius 1.3: the intervals widen, the exact path
    decides, and it must use the support of the asymmetric box (h(c) for +c and -c differ)."""
    A_K = 0.95 * np.array([[0.5, -math.sqrt(3) / 2], [math.sqrt(3) / 2, 0.5]])
    s = 60
    dirs = np.array([[1.0, 0.0], [-1.0, 0.0], [0.3, -0.8]])
    fs = T._fs_support_upper(Dyadic.of(A_K), BOX, dirs, s)
    for a, u in zip(dirs, fs):
        ref = _reference_fs(A_K, BOX, a, s)
        assert Q(float(u)) >= ref and (Q(float(u)) - ref) <= ref * Q(1, 10**9)


def test_fs_support_upper_when_the_interval_rows_overflow():
    """A_K = 0.9 [[10, 101], [-1, -10]] (A_K^2 = -0.81 I: the rows shrink) has |A_K| of spectral radius about 18,
    so the interval rows overflow after about 250 of the 400 terms. The bound must still cover every term (a sum
    stopped at the overflow would miss the last 150, small but positive): it is the exact sum, rounded up."""
    A_K = 0.9 * np.array([[10.0, 101.0], [-1.0, -10.0]])
    s = 400
    dirs = np.array([[1.0, 0.0], [0.0, -1.0]])
    fs = T._fs_support_upper(Dyadic.of(A_K), BOX, dirs, s)
    for a, u in zip(dirs, fs):
        ref = _reference_fs(A_K, BOX, a, s)
        assert smallest_float_above(float(u), ref)


def test_rakovic_support_upper_rounds_the_division_by_one_minus_alpha_up(monkeypatch):
    """fs exactly 1 and alpha = 0.3: h_Z(a) = 1/0.7 exactly, not a float; the bound is the smallest float above."""
    Z = minimal_rpi_outer(np.array([[0.5]]), BoxSet([-1.0], [1.0]), eps=1e-3)
    assert Z.method == "rakovic2005"
    monkeypatch.setattr(T, "_fs_support_upper", lambda A, W, dirs, s: np.ones(len(dirs)))
    Z = T.RPISet(**{**Z.__dict__, "alpha": 0.3})
    u = Z.support_upper(np.array([1.0]))
    exact = 1 / (1 - Q(0.3))
    assert smallest_float_above(u, exact)


def test_ellipsoidal_support_upper_rounds_the_tail_up(monkeypatch):
    """fs = 1, rho = 0.1, a^T P^-1 a = 2 (P = I/2, a = e_1): h_Z = 1 + 0.1 sqrt(2), rounded up."""
    Z = minimal_rpi_outer(np.array([[0.5, 0.0], [0.0, 0.5]]), Ball(0.1, 2), eps=1e-3)
    assert Z.method == "ellipsoidal_tail"
    monkeypatch.setattr(T, "_fs_support_upper", lambda A, W, dirs, s: np.ones(len(dirs)))
    Z = T.RPISet(**{**Z.__dict__, "rho": 0.1, "P": np.eye(2) * 0.5})
    u = Z.support_upper(np.array([1.0, 0.0]))
    # u >= 1 + 0.1 sqrt(2)  <=>  (u - 1) / 0.1 >= sqrt(2)  <=>  ((u - 1) / 0.1)^2 >= 2 (u > 1)
    assert Q(u) > 1 and ((Q(u) - 1) / Q(0.1)) ** 2 >= 2
    assert float(u) <= (1 + 0.1 * math.sqrt(2)) * (1 + 1e-15)


def test_summary_half_widths_of_an_asymmetric_set_are_per_direction():
    """With an asymmetric box W, h_Z(e_i) != h_Z(-e_i): the summary keeps them apart, each proven."""
    A_K = np.array([[0.5, 0.1], [0.0, 0.4]])
    Z = minimal_rpi_outer(A_K, BOX, eps=1e-4)
    d = Z.to_dict()
    eye = np.eye(2)
    for i in range(2):
        assert d["h_Z_plus_e_upper"][i] == Z.support_upper(eye[i])
        assert d["h_Z_minus_e_upper"][i] == Z.support_upper(-eye[i])
        assert d["h_Z_plus_e_upper"][i] != d["h_Z_minus_e_upper"][i]
        assert d["h_Z_plus_e"][i] == pytest.approx(Z.support(eye[i]), rel=1e-14)
        assert d["h_Z_minus_e"][i] == pytest.approx(Z.support(-eye[i]), rel=1e-14)
        assert d["h_Z_plus_e"][i] <= d["h_Z_plus_e_upper"][i] and d["h_Z_minus_e"][i] <= d["h_Z_minus_e_upper"][i]


# ---------------------------------------------------------------------------- tightened boxes


@pytest.mark.parametrize("a, b, up, down", [
    (1.0, math.inf, math.inf, -math.inf), (-math.inf, 1.0, -math.inf, -math.inf), (math.inf, -2.0, math.inf, math.inf),
    (0.1, 0.2, None, None)])
def test_directed_sum_and_difference(a, b, up, down):
    if up is None:  # finite: the exact sum (difference) rounded up (down)
        s, t = T._sum_up(a, b), T._diff_down(a, b)
        assert smallest_float_above(s, Q(a) + Q(b))
        assert largest_float_below(t, Q(a) - Q(b))
    else:
        assert T._sum_up(a, b) == up and T._diff_down(a, b) == down


def test_proven_support_of_a_box_tube_is_the_exact_support_rounded_up():
    """Rows whose products with the bounds are not floats: the bound is the smallest float above the exact support."""
    tube = T.Box([-0.3, -0.7], [0.5, 0.1])
    D = np.array([[0.1, 0.7], [-0.3, 0.9], [1.0 / 3.0, -0.2]])
    h, why = T._proven_support(tube, D)
    assert why is None
    for row, u in zip(D, h):
        exact = _exact_box_support(tube.lo, tube.hi, row)
        assert smallest_float_above(u, exact)


class _HalfProven:
    """A tube whose proven support fails (NaN) on directions with a negative entry."""

    dim = 2

    def support(self, D):
        return np.full(len(np.atleast_2d(D)), 0.1)

    def support_upper(self, D):
        D = np.atleast_2d(D)
        return np.where(np.any(D < 0, axis=1), np.nan, 0.1)


def test_a_tightening_with_one_side_of_the_tube_unproven_is_not_proven():
    xt = T.tighten_box([-1.0, -1.0], [1.0, 1.0], _HalfProven())
    assert not xt.proven and not xt.feasible and "NaN" in xt.reason
    ut = T.tighten_inputs([1.0, 2.0], np.array([[1.0, 0.0], [0.0, 1.0]]), _HalfProven())
    assert not ut.proven and not ut.feasible


def test_input_tightening_with_two_inputs_per_input_and_per_face():
    """U' = {|u_1| <= 1, |u_2| <= 2}, K Z for a box Z: each face moves by the support of Z along +-K_i."""
    tube = T.Box([-0.3, -0.7], [0.5, 0.1])
    K = np.array([[1.0, 0.5], [-0.25, 2.0]])
    ut = T.tighten_inputs([1.0, 2.0], K, tube)
    assert ut.proven and ut.feasible
    for i, u in enumerate((1.0, 2.0)):
        assert Q(float(ut.hi[i])) <= Q(u) - _exact_box_support(tube.lo, tube.hi, K[i])
        assert Q(float(ut.lo[i])) >= -Q(u) + _exact_box_support(tube.lo, tube.hi, -K[i])
        assert float(ut.hi[i]) == pytest.approx(u - float(_exact_box_support(tube.lo, tube.hi, K[i])), abs=1e-15)
    assert ut.u_max.shape == (2,)


# ---------------------------------------------------------------------------- the sets W and Z themselves


def test_matched_box_radius_broadcast_support_and_degeneracy():
    W = MatchedBox(np.array([[1.0, 2.0]]), 0.5)  # one state, two disturbance channels, one radius for both
    assert list(W.radius) == [0.5, 0.5]
    assert W.support(np.array([1.0])) == 1.5 and isinstance(W.support(np.array([1.0])), float)
    assert list(W.support(np.array([[1.0], [-2.0]]))) == [1.5, 3.0]
    assert not MatchedBox(np.eye(2), [0.5, 0.25]).is_degenerate  # radii below 1 still span R^2
    assert MatchedBox(np.eye(2), [0.5, 0.0]).is_degenerate  # a zero radius: a segment
    assert MatchedBox(np.array([[1.0], [2.0]]), [0.3]).is_degenerate  # one channel in R^2


def test_rakovic_polygon_is_the_set_whose_support_is_h_Z():
    """vertices_2d of a rakovic2005 Z is Z itself: its support equals Z.support in every direction."""
    Z = minimal_rpi_outer(np.array([[0.5, 0.1], [0.0, 0.4]]), BOX, eps=1e-4)
    assert Z.method == "rakovic2005"
    V = Z.vertices_2d()
    assert V.ndim == 2 and V.shape[1] == 2 and len(V) >= 4
    theta = np.linspace(0.0, 2 * np.pi, 37)
    D = np.column_stack([np.cos(theta), np.sin(theta)])
    assert np.allclose((V @ D.T).max(axis=0), Z.support(D), rtol=1e-9, atol=1e-12)


def test_outer_directions_are_the_documented_ones():
    D2 = T._outer_directions(2, 8)
    assert np.allclose(D2[:4], np.vstack([np.eye(2), -np.eye(2)]))
    angles = np.mod(np.arctan2(D2[4:, 1], D2[4:, 0]), 2 * np.pi)
    assert np.allclose(angles, np.arange(8) * np.pi / 4)
    D3 = T._outer_directions(3, 5)
    assert D3.shape == (6 + 12 + 5, 3) and np.allclose(np.linalg.norm(D3, axis=1), 1.0)
    pairs = {tuple(np.round(r * math.sqrt(2.0), 12)) for r in D3[6:18]}  # the 12 rows +-(e_i +- e_j)/sqrt(2)
    assert pairs == {tuple(si * np.eye(3)[i] + sj * np.eye(3)[j]) for i, j in itertools.combinations(range(3), 2)
                     for si in (1.0, -1.0) for sj in (1.0, -1.0)}
    assert np.array_equal(T._outer_directions(1, 5), [[1.0], [-1.0]])  # one dimension: the two axis directions only
    assert np.allclose(T._check_directions(1, 10, 0), [[1.0], [-1.0]])
    C2 = T._check_directions(2, 12, 0)  # 2-D: an equally spaced angle grid
    assert C2.shape == (12, 2) and np.allclose(np.mod(np.arctan2(C2[:, 1], C2[:, 0]), 2 * np.pi), np.arange(12) * np.pi / 6)
    D = T._check_directions(3, 4, 0)
    assert np.allclose(D[:6], np.vstack([np.eye(3), -np.eye(3)])) and np.allclose(np.linalg.norm(D, axis=1), 1.0)


class _DuckBall:
    """A ball that is not a :class:`Ball` (no exact tail test for it): verify_rpi falls back to floats."""

    def __init__(self, radius: float, dim: int) -> None:
        self._b = Ball(radius, dim)
        self.dim = dim

    def support(self, a):
        return self._b.support(a)

    def max_norm_after(self, M, P):
        return self._b.max_norm_after(M, P)


def test_verify_rpi_margins_decide_for_a_set_without_an_exact_test():
    A_K = np.array([[0.5, 0.0], [0.2, 0.4]])
    Z = minimal_rpi_outer(A_K, Ball(0.1, 2), eps=1e-3)
    assert Z.method == "ellipsoidal_tail"
    W = _DuckBall(0.1, 2)
    good = T.verify_rpi(Z, A_K, W, n_directions=72)
    assert good.condition_holds and not good.exact and good.condition_margin >= 0 and good.sampled_min_margin >= 0
    # the sampled margin is min_a h_Z(a) - h_Z(A_K^T a) - h_W(a) over the grid
    D = T._check_directions(2, 72, 0)
    ref = np.min(Z.support(D) - Z.support(D @ A_K) - W.support(D))
    assert good.sampled_min_margin == pytest.approx(ref, rel=1e-12, abs=1e-15)
    import dataclasses

    bad = T.verify_rpi(dataclasses.replace(Z, rho=Z.rho * 1e-3), A_K, W, n_directions=72)
    assert not bad.condition_holds and bad.condition_margin < 0 and bad.sampled_min_margin < 0


def test_box_corners_up_to_twelve_inputs():
    corners = T._box_corners(np.full(12, 0.5))
    assert corners.shape == (4096, 12) and np.all(np.abs(corners) == 0.5) and len(np.unique(corners, axis=0)) == 4096
    with pytest.raises(ValueError, match="2\\^13"):
        T._box_corners(np.ones(13))


# ---------------------------------------------------------------------------- validation and the small pieces


@pytest.mark.parametrize("make, match", [
    (lambda: MatchedBox(np.eye(2), [0.5, -0.1]), "nonnegative"),
    (lambda: MatchedBox(np.eye(2), [0.5, math.inf]), "finite"),
    (lambda: MatchedBox(np.eye(2), [0.5, 0.2, 0.1]), "3 entries"),
    (lambda: Ball(-0.1, 2), "nonnegative"),
    (lambda: Ball(math.inf, 2), "finite"),
    (lambda: Ball(math.nan, 2), "finite"),
    (lambda: Ball(0.5, 0), "d must be"),
    (lambda: BoxSet([-1.0, 0.0], [1.0, 0.0]), "full-dimensional"),
    (lambda: BoxSet([-1.0, 0.5], [1.0, 0.25]), "lo"),
])
def test_disturbance_sets_refuse_what_they_cannot_stand_for(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_zero_disturbances_are_sets():
    """A zero radius is the set {0}, not an error (a nominal design)."""
    assert Ball(0.0, 2).support(np.array([3.0, 4.0])) == 0.0
    assert MatchedBox(np.eye(2), [0.0, 0.0]).support(np.array([1.0, -1.0])) == 0.0
    assert Ball(0.5, 1).dim == 1


def test_ball_support_of_one_direction_is_a_float():
    b = Ball(0.5, 2)
    assert b.support(np.array([3.0, 4.0])) == 2.5 and isinstance(b.support(np.array([3.0, 4.0])), float)
    assert list(b.support(np.array([[3.0, 4.0], [0.0, -2.0]]))) == [2.5, 1.0]


def test_ball_max_norm_after_upper_is_above_the_exact_norm():
    """radius |P^{1/2} M|_2 against mpmath on random inputs where the last product is not a float: rounding it down
    falls below the exact value in about half of them."""
    import mpmath as mp

    rng = np.random.default_rng(0)
    with mp.workdps(50):
        for _ in range(40):
            r, p = float(rng.uniform(0.01, 3.0)), float(rng.uniform(0.5, 5.0))
            M = np.array([[1.0, float(rng.uniform(-0.5, 0.5))], [0.0, 1.0]])
            P = np.diag([p, 0.3])
            exact = _max_p_norm(Ball(r, 2), M, P)
            got = Ball(r, 2).max_norm_after_upper(M, P)
            assert mp.mpf(got) >= exact and (mp.mpf(got) - exact) / exact < 1e-14


def test_origin_interior_needs_every_offset_positive():
    assert T._origin_interior(BoxSet([-1.0, -0.5], [1.0, 0.5]))
    assert not T._origin_interior(BoxSet([0.0, -0.5], [1.0, 0.5]))  # 0 on a face
    assert not T._origin_interior(BoxSet([0.1, -0.5], [1.0, 0.5]))
    assert not T._origin_interior(Ball(0.5, 2))  # no H-form


class _FixedSupport:
    """A tube with a given proven support in every direction."""

    dim = 2

    def __init__(self, h: float) -> None:
        self.h = h

    def support(self, D):
        return np.full(len(np.atleast_2d(D)), self.h)

    support_upper = support


@pytest.mark.parametrize("margin, feasible", [(5e-12, True), (2e-12, True), (5e-13, False), (0.0, False)])
def test_feasibility_threshold_of_the_tightened_sets_is_1e_12(margin, feasible):
    """Documented: X_r and U_r are feasible iff every margin exceeds 1e-12."""
    h = 1.0 - margin / 2  # X = [-1, 1]^2: width 2 - 2 h = margin (exact here, the values are floats near 1)
    xt = T.tighten_box([-1.0, -1.0], [1.0, 1.0], _FixedSupport(h))
    assert xt.proven and xt.feasible is feasible
    ut = T.tighten_inputs([h + margin, h + margin], np.eye(2), _FixedSupport(h))
    assert ut.proven and ut.feasible is feasible


def _h_box_exact(lo, hi, c) -> Fraction:
    return sum((max(ci * Q(h), ci * Q(low)) for ci, low, h in zip(c, lo, hi)), Q(0))


def _rakovic_criterion(A_K: np.ndarray, W: BoxSet, s: int) -> tuple[Fraction, Fraction]:
    """alpha(s) = max_j h_W((A_K^s)^T f_j) / g_j and M(s) = max_j h_{F_s}(+-e_j), exactly (Rakovic et al. 2005)."""
    d = A_K.shape[0]
    A = [[Q(v) for v in row] for row in A_K]

    def times(row):  # row^T A_K, exactly
        return [sum((row[t] * A[t][j] for t in range(d)), Q(0)) for j in range(d)]

    F, g = W.hrep()
    M = Q(0)
    for e in np.vstack([np.eye(d), -np.eye(d)]):
        row, acc = [Q(v) for v in e], Q(0)
        for _ in range(s):
            acc += _h_box_exact(W.lo, W.hi, row)
            row = times(row)
        M = max(M, acc)
    alpha = Q(0)
    for f, gj in zip(F, g):
        row = [Q(v) for v in f]
        for _ in range(s):
            row = times(row)
        alpha = max(alpha, _h_box_exact(W.lo, W.hi, row) / Q(gj))
    return alpha, M


@pytest.mark.parametrize("A_K, W", [
    (np.array([[0.6, 0.3], [-0.1, 0.5]]), BOX),
    (np.array([[0.2, 0.9], [-0.5, 0.3]]), BoxSet([-0.1, -0.05], [0.4, 0.2])),
    (np.array([[0.5, 0.1, 0.0], [0.0, 0.4, 0.2], [0.1, 0.0, 0.6]]), BoxSet([-1.0, -0.2, -0.5], [0.3, 0.6, 2.0])),
    (0.9 * np.eye(2), BoxSet([-1.0, -1.0], [1.0, 1.0])),  # slow: with eps = 5, alpha = 0.9^7 at the stop, not small
])
@pytest.mark.parametrize("eps", [1e-2, 1e-4, 1e-6, 5.0])
def test_rakovic_s_is_the_smallest_that_meets_the_eps_criterion(A_K, W, eps):
    """Z = F_s / (1 - alpha) is within eps of F_inf in every coordinate when alpha(s)/(1 - alpha(s)) M(s) <= eps,
    with M(s) over both signs of every axis (W is asymmetric) and alpha over the faces of W (offsets other than 1);
    s is the smallest such."""
    Z = minimal_rpi_outer(A_K, W, eps=eps)
    assert Z.method == "rakovic2005"
    alpha, M = _rakovic_criterion(A_K, W, Z.s)
    assert alpha < 1 and alpha / (1 - alpha) * M <= Q(eps) * (1 + Q(1, 10**9))
    assert Q(Z.alpha) >= alpha and smallest_float_above(Z.alpha, alpha)
    a_prev, M_prev = _rakovic_criterion(A_K, W, Z.s - 1)
    assert a_prev >= 1 or a_prev / (1 - a_prev) * M_prev > Q(eps) * (1 - Q(1, 10**9))


def test_fs_support_upper_of_one_term_is_the_support_of_W():
    """s = 1: F_1 = W, so the bound is h_W(a) itself (a few roundings above it); s = 0 is the set {0}."""
    dirs = np.array([[1.0, 0.0], [0.3, -0.7], [-1.0 / 3.0, 0.2]])
    A = Dyadic.of(np.array([[0.5, 0.1], [0.0, 0.4]]))
    for W, exact in [(BOX, lambda c: _exact_box_support(BOX.lo, BOX.hi, c)),
                     (MatchedBox(np.array([[1.0, 0.5, 0.0], [0.25, 1.0, 2.0]]), [0.1, 0.3, 0.05]),
                      lambda c: _exact_matched_support(np.array([[1.0, 0.5, 0.0], [0.25, 1.0, 2.0]]), [0.1, 0.3, 0.05], c))]:
        one = T._fs_support_upper(A, W, dirs, 1)
        for a, u in zip(dirs, one):
            h = exact(np.array([Q(v) for v in a], dtype=object))
            assert h <= Q(float(u)) <= h * (1 + Q(1, 10**14))
    assert list(T._fs_support_upper(A, BOX, dirs, 0)) == [0.0, 0.0, 0.0]


@pytest.mark.parametrize("B", [np.array([[1.0, 0.5, 0.0], [0.25, 1.0, 2.0]]), np.array([[1.0], [0.5], [-2.0]])])
def test_exact_support_of_a_matched_box_with_more_or_fewer_channels_than_states(B):
    r = [0.1, 0.3, 0.05][: B.shape[1]]
    W = MatchedBox(B, r)
    for c in ([0.3, -0.7, 0.2][: B.shape[0]], [-1.0 / 3.0, 0.2, 1.0][: B.shape[0]]):
        row = Dyadic.of(np.array([c]))
        assert T._hw_exact_upper(W, row) == _exact_matched_support(B, r, np.array([Q(v) for v in c], dtype=object))


@pytest.mark.parametrize("make, match", [
    (lambda: T.tighten_box([-1.0, 0.5], [1.0, 0.5], _FixedSupport(0.1)), "x_min < x_max"),
    (lambda: T.tighten_box([-1.0, -1.0, -1.0], [1.0, 1.0], _FixedSupport(0.1)), "x_min < x_max"),
    (lambda: T.tighten_inputs([1.0, 0.0], np.eye(2), _FixedSupport(0.1)), "u_prime must be positive"),
    (lambda: minimal_rpi_outer(np.array([[0.5, 0.1], [0.0, 0.4]]), BOX, eps=0.0), "eps must be positive"),
])
def test_tightening_refuses_degenerate_boxes_and_parameters(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_default_accuracy_and_check_directions():
    """Documented defaults: eps = 1e-3 for Z and 3600 check directions for verify_rpi (2-D: the angle grid)."""
    A_K = np.array([[0.5, 0.1], [0.0, 0.4]])
    Z = minimal_rpi_outer(A_K, BOX)
    assert Z.eps == 1e-3
    v = T.verify_rpi(Z, A_K, BOX)
    assert v.n_directions == 3600 and v.condition_holds and v.exact and v.sampled_min_margin >= -1e-12


@pytest.mark.parametrize("method, W", [("rakovic2005", BOX), ("ellipsoidal_tail", MatchedBox(np.array([[0.0], [1.0]]), [0.3])),
                                       ("ellipsoidal_tail", Ball(0.2, 2))])
def test_s_max_is_the_largest_number_of_terms_tried(method, W):
    A_K = np.array([[0.6, 0.3], [-0.1, 0.5]])
    Z = minimal_rpi_outer(A_K, W, eps=1e-4, method=method)
    assert Z.s >= 2
    assert minimal_rpi_outer(A_K, W, eps=1e-4, method=method, s_max=Z.s).s == Z.s
    with pytest.raises(ValueError, match="raise s_max or eps") as exc:
        minimal_rpi_outer(A_K, W, eps=1e-4, method=method, s_max=Z.s - 1)
    if method == "ellipsoidal_tail":  # the message quotes the tail's half-width rho c at s_max = s - 1
        P = np.asarray(Z.P)
        r = float(_max_p_norm(W, np.linalg.matrix_power(A_K, Z.s - 1), P))
        c = math.sqrt(float(np.max(np.diag(np.linalg.inv(P)))))
        assert f"tail half-width {r / (1 - Z.lam) * c:.3g} > eps" in str(exc.value)


def _max_p_norm_vertices(V: np.ndarray, M: np.ndarray, P: np.ndarray):
    """max_k |P^{1/2} M v_k| in mpmath (50 digits) from the exact floats."""
    import mpmath as mp

    with mp.workdps(50):
        Pm, Mm = mp.matrix(P.tolist()), mp.matrix(M.tolist())
        best = mp.mpf(0)
        for v in V:
            y = Mm * mp.matrix(v.tolist())
            best = max(best, (y.T * Pm * y)[0])
        return mp.sqrt(best)


def _max_p_norm(W, M: np.ndarray, P: np.ndarray):
    """max_{w in W} |P^{1/2} M w| in mpmath (50 digits): radius sqrt(lambda_max(M^T P M)) for a ball, else over the
    vertices."""
    import mpmath as mp

    if not isinstance(W, Ball):
        return _max_p_norm_vertices(np.asarray(W.vertices()), M, P)
    with mp.workdps(50):
        G = mp.matrix(M.T.tolist()) * mp.matrix(P.tolist()) * mp.matrix(M.tolist())
        return mp.mpf(W.radius) * mp.sqrt(max(mp.eigsy(G)[0]))


@pytest.mark.parametrize("W", [MatchedBox(np.array([[0.0], [1.0]]), [0.3]), BoxSet([-0.1, -0.3], [0.2, 0.1])])
@pytest.mark.parametrize("eps", [1e-2, 1e-4])
def test_ellipsoidal_tail_s_rho_and_the_eps_criterion(W, eps):
    """rho >= r_s / (1 - lam) with r_s >= max_w |P^{1/2} A_K^s w| (mpmath over the vertices); the tail's half-width
    rho max_j |P^{-1/2} e_j| meets eps; one term fewer would not (in floats)."""
    import mpmath as mp

    A_K = np.array([[0.6, 0.3], [-0.1, 0.5]])
    Z = minimal_rpi_outer(A_K, W, eps=eps, method="ellipsoidal_tail")
    P = np.asarray(Z.P)
    V = np.asarray(W.vertices())
    true_r = _max_p_norm_vertices(V, np.linalg.matrix_power(A_K, Z.s), P)
    assert mp.mpf(Z.r_s) >= true_r and (mp.mpf(Z.r_s) - true_r) <= 1e-12 * true_r
    assert smallest_float_above(Z.rho, Q(Z.r_s) / (1 - Q(Z.lam)))
    c = math.sqrt(float(np.max(np.diag(np.linalg.inv(P)))))
    assert Z.rho * c <= eps * (1 + 1e-9)
    prev = float(_max_p_norm_vertices(V, np.linalg.matrix_power(A_K, Z.s - 1), P)) / (1 - Z.lam)
    assert prev * c > eps * (1 - 1e-9)


class _DuckBox:
    """An H-polytope W that is not a :class:`Box`: verify_rpi's Rakovic check runs in floats (LPs)."""

    def __init__(self, box: BoxSet) -> None:
        self._b, self.dim = box, box.dim

    def hrep(self):
        return self._b.hrep()

    def support(self, a):
        return self._b.support(a)


def test_verify_rpi_margins_against_exact_values():
    """Rakovic: margin alpha - max_j h_W((A^s)^T f_j)/g_j (exact, and by LPs for an H-polytope that is not a Box); a
    too-small alpha fails both. Ellipsoidal: margin (1 - lam) rho - max_w |A^s w|_P (vertices; a ball)."""
    import dataclasses

    import mpmath as mp

    A_K = np.array([[0.6, 0.3], [-0.1, 0.5]])
    Z = minimal_rpi_outer(A_K, BOX, eps=1e-4)
    alpha, _ = _rakovic_criterion(A_K, BOX, Z.s)
    for W, exact in [(BOX, True), (_DuckBox(BOX), False)]:
        v = T.verify_rpi(Z, A_K, W, n_directions=64)
        assert v.condition_holds and v.exact is exact
        assert v.condition_margin == pytest.approx(float(Q(Z.alpha) - alpha), abs=1e-12)
        small = dataclasses.replace(Z, alpha=float(alpha) * 0.9)
        assert not T.verify_rpi(small, A_K, W, n_directions=64).condition_holds
    for W in (MatchedBox(np.array([[0.0], [1.0]]), [0.3]), Ball(0.2, 2)):
        Z = minimal_rpi_outer(A_K, W, eps=1e-4, method="ellipsoidal_tail")
        true_r = _max_p_norm(W, np.linalg.matrix_power(A_K, Z.s), np.asarray(Z.P))
        v = T.verify_rpi(Z, A_K, W, n_directions=64)
        assert v.condition_holds and v.exact
        target = (1 - mp.mpf(Z.lam)) * mp.mpf(Z.rho)
        assert v.condition_margin == pytest.approx(float(target - true_r), abs=1e-12) and v.condition_margin >= 0
        small = dataclasses.replace(Z, rho=Z.rho * 0.5)
        vs = T.verify_rpi(small, A_K, W, n_directions=64)
        assert not vs.condition_holds and vs.condition_margin < 0


class _TwoSided:
    """A tube with support 0.5 along directions with a positive sum and 1 - 2.5e-13 along the others."""

    dim = 2

    def support(self, D):
        D = np.atleast_2d(D)
        return np.where(D.sum(axis=1) > 0, 0.5, 1.0 - 2.5e-13)

    support_upper = support


def test_the_lower_face_of_U_r_has_its_own_threshold():
    """U' = [-1, 1]: the upper face keeps 0.5, the lower one 2.5e-13 < 1e-12: not feasible (each face decides)."""
    ut = T.tighten_inputs([1.0, 1.0], np.eye(2), _TwoSided())
    assert ut.proven and not ut.feasible and "-u_prime[0]" in ut.reason and "u_prime[0] - h_Z" not in ut.reason


@pytest.mark.parametrize("lam, holds", [(0.4, False), (0.5, False), (0.5000001, True), (0.6, True)])
def test_contraction_proof_decides_lam_squared_P_minus_A_T_P_A(lam, holds):
    """A_K = [[0.5, 0], [0, 0.25]], P = I: lam^2 P - A_K^T P A_K > 0 exactly iff lam > 0.5 (the test the certificate's
    lam rests on, alone: the float pre-screen around it would hide a vacuous exact test)."""
    A = Dyadic.of(np.diag([0.5, 0.25]))
    assert T._contraction_holds(A, np.eye(2), lam) is holds
    assert T._contraction_holds(A, -np.eye(2), 0.6) is False  # P must be positive definite
