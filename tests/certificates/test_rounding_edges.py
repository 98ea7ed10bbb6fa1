"""Edge cases of certificates.rounding, checked against exact rationals.

Written for the mutation survivors listed in docs/MUTATION.md: ``add_up``,
``mul_up``, ``vector_norm_up``, the ``Bracket`` methods, and the tightness of
``sqrt_up``/``sqrt_down`` on exact squares.  Every expected value is computed
independently, with :class:`fractions.Fraction`, :func:`math.nextafter` or
mpmath at 50 digits: a result must be on the safe side *and* the nearest
float on that side.
"""

from __future__ import annotations

import math
import sys
from fractions import Fraction

import mpmath
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from certificates.rounding import (Bracket, add_up, float_down, float_up, mul_up, sqrt_down, sqrt_up,
                                   vector_norm_up)

TINY = 5e-324  # the smallest subnormal
BIG = sys.float_info.max
finite = st.floats(allow_nan=False, allow_infinity=False)


def is_smallest_float_at_or_above(f: float, q: Fraction) -> bool:
    """``f`` is the smallest float ``>= q`` (``inf`` if ``q`` is above every float)."""
    if f == math.inf:
        return q > Fraction(BIG)
    below = math.nextafter(f, -math.inf)
    return Fraction(f) >= q and (below == -math.inf or Fraction(below) < q)


def is_largest_float_at_or_below(f: float, q: Fraction) -> bool:
    if f == -math.inf:
        return q < -Fraction(BIG)
    above = math.nextafter(f, math.inf)
    return Fraction(f) <= q and (above == math.inf or Fraction(above) > q)


# ---------------------------------------------------------------- float_up / float_down on non-finite floats

def test_non_finite_floats_are_their_own_bounds():
    assert float_up(math.inf) == math.inf and float_up(-math.inf) == -math.inf
    assert float_down(math.inf) == math.inf and float_down(-math.inf) == -math.inf
    assert math.isnan(float_up(math.nan)) and math.isnan(float_down(math.nan))


# ---------------------------------------------------------------- add_up

@pytest.mark.parametrize("terms", [
    (1, 2), (0.5, 0.25), (1.0, -1.0), (0, 0), (0.0, -0.0), (), (7,),
    (TINY, TINY), (-TINY, TINY), (BIG, -BIG), (2.0 ** 1000, 2.0 ** 1000),
])
def test_add_up_is_exact_on_representable_sums(terms):
    exact = sum((Fraction(t) for t in terms), Fraction(0))
    assert Fraction(add_up(*terms)) == exact


@pytest.mark.parametrize("terms", [
    (1.0, 2.0 ** -60), (-1.0, -(2.0 ** -60)), (-1.0, 2.0 ** -60), (0.1, 0.2), (1e16, 1.0),
    (Fraction(1, 3),), (TINY, Fraction(1, 10 ** 400)), (-TINY, Fraction(1, 10 ** 400)),
    (Fraction(-1, 10 ** 400),), (BIG, BIG), (-BIG, -BIG), (BIG, 2.0 ** 970), (-BIG, -(2.0 ** 970)),
])
def test_add_up_is_the_smallest_float_above_an_inexact_sum(terms):
    exact = sum((Fraction(t) for t in terms), Fraction(0))
    assert is_smallest_float_at_or_above(add_up(*terms), exact)


def test_add_up_hand_values():
    assert add_up(1.0, 2.0 ** -60) == math.nextafter(1.0, math.inf)
    assert add_up(-1.0, -(2.0 ** -60)) == -1.0
    assert add_up(-1.0, 2.0 ** -60) == math.nextafter(-1.0, math.inf)
    assert add_up(TINY, Fraction(1, 10 ** 400)) == 2 * TINY
    assert add_up(-TINY, Fraction(1, 10 ** 400)) == 0.0
    assert add_up(BIG, BIG) == math.inf and add_up(-BIG, -BIG) == -BIG
    assert add_up(1, 2) == 3.0 and add_up() == 0.0


@settings(max_examples=200, deadline=None)
@given(st.lists(finite, min_size=0, max_size=4))
def test_add_up_of_floats_is_the_nearest_float_above(xs):
    exact = sum((Fraction(x) for x in xs), Fraction(0))
    assert is_smallest_float_at_or_above(add_up(*xs), exact)


# ---------------------------------------------------------------- mul_up

@pytest.mark.parametrize("factors", [
    (3, 5), (0.5, 0.25), (-3, 5), (-3, -5), (0, 7), (0.0, -2.0), (), (7,), (1.5,),
    (TINY, 1.0), (2.0 ** 600, 2.0 ** 400), (2.0 ** -600, 2.0 ** -400), (TINY, 2.0 ** 10),
])
def test_mul_up_is_exact_on_representable_products(factors):
    exact = Fraction(1)
    for f in factors:
        exact *= Fraction(f)
    assert Fraction(mul_up(*factors)) == exact


@pytest.mark.parametrize("factors", [
    (0.1, 3), (-0.1, 3), (1 / 3, 3.0), (Fraction(1, 3), 1), (Fraction(-1, 3), 1),
    (TINY, 0.5), (-TINY, 0.5), (TINY, TINY), (-TINY, TINY), (1e308, 10), (-1e308, 10),
    (1.0 + 2.0 ** -52, 1.0 + 2.0 ** -52), (-(1.0 + 2.0 ** -52), 1.0 + 2.0 ** -52),
])
def test_mul_up_is_the_smallest_float_above_an_inexact_product(factors):
    exact = Fraction(1)
    for f in factors:
        exact *= Fraction(f)
    assert is_smallest_float_at_or_above(mul_up(*factors), exact)


def test_mul_up_hand_values():
    assert mul_up(3, 5) == 15.0 and mul_up() == 1.0 and mul_up(2.5) == 2.5
    assert mul_up(TINY, 0.5) == TINY and mul_up(-TINY, 0.5) == 0.0
    assert mul_up(1e308, 10) == math.inf and mul_up(-1e308, 10) == -BIG
    assert mul_up(Fraction(1, 3), 1) == float_up(Fraction(1, 3)) == math.nextafter(float_down(Fraction(1, 3)), 1.0)


@settings(max_examples=200, deadline=None)
@given(st.lists(finite, min_size=1, max_size=3))
def test_mul_up_of_floats_is_the_nearest_float_above(xs):
    exact = Fraction(1)
    for x in xs:
        exact *= Fraction(x)
    assert is_smallest_float_at_or_above(mul_up(*xs), exact)


# ---------------------------------------------------------------- vector_norm_up

def _smallest_float_whose_square_is_at_least(q: Fraction) -> float:
    """Found from mpmath at 50 digits, then settled exactly."""
    mpmath.mp.dps = 50
    f = float(mpmath.sqrt(mpmath.mpf(q.numerator) / q.denominator))
    while Fraction(f) ** 2 < q:
        f = math.nextafter(f, math.inf)
    while f > 0 and Fraction(math.nextafter(f, -math.inf)) ** 2 >= q:
        f = math.nextafter(f, -math.inf)
    return f


def _largest_float_whose_square_is_at_most(q: Fraction) -> float:
    mpmath.mp.dps = 50
    f = float(mpmath.sqrt(mpmath.mpf(q.numerator) / q.denominator))
    while Fraction(f) ** 2 > q:
        f = math.nextafter(f, -math.inf)
    while Fraction(math.nextafter(f, math.inf)) ** 2 <= q:
        f = math.nextafter(f, math.inf)
    return f


@pytest.mark.parametrize("v, expected", [
    ([3.0, 4.0], 5.0), ([-3.0, 4.0], 5.0), ([0.0, 0.0], 0.0), ([], 0.0), ([-7.0], 7.0),
    ([1.0, 2.0, 2.0], 3.0), ([3e100, 4e100], None), ([1.0, 1.0], None), ([0.1, 0.2, 0.3], None),
    ([2.0 ** 500, 2.0 ** 500], None), ([3e-100, 4e-100], None), ([2.0 ** -500, -(2.0 ** -500)], None),
])
def test_vector_norm_up_is_the_smallest_float_above_the_norm(v, expected):
    sq = sum((Fraction(x) ** 2 for x in v), Fraction(0))
    got = vector_norm_up(v)
    assert Fraction(got) ** 2 >= sq
    if expected is not None:
        assert got == expected
    # every float of v is a float, but the sum of squares need not be: allow the one-ulp slack of sqrt_up
    tight = _smallest_float_whose_square_is_at_least(sq)
    assert got in (tight, math.nextafter(tight, math.inf))
    if Fraction(float(sq)) == sq:
        assert got == tight


def test_vector_norm_up_hand_values():
    r2 = vector_norm_up([1.0, 1.0])
    assert r2 == math.sqrt(2.0) and Fraction(r2) ** 2 > 2 > Fraction(math.nextafter(r2, 0.0)) ** 2
    assert vector_norm_up([2.0 ** 500, 2.0 ** 500]) == 2.0 ** 500 * r2
    assert vector_norm_up([3, 4]) == 5.0 and vector_norm_up((1, 0, 0)) == 1.0


# ---------------------------------------------------------------- sqrt_up / sqrt_down

@pytest.mark.parametrize("r", [2, 3, 0.5, 1.5, 12345, 2.0 ** 500, 2.0 ** -500, 2.0 ** -537, 3 * 2.0 ** -520])
def test_sqrt_of_an_exact_square_is_exact(r):
    q = Fraction(r) ** 2
    assert sqrt_up(q) == sqrt_down(q) == r
    if Fraction(float(q)) == q:
        assert sqrt_up(float(q)) == sqrt_down(float(q)) == r


# Fixed with this test: sqrt_up/sqrt_down started from sqrt(float_up(q)), inf or 0 outside the float range.
@pytest.mark.parametrize("r", [1e200, 2.0 ** 600, TINY, 5 * TINY, 2.0 ** -600])
def test_sqrt_of_an_exact_square_outside_the_float_range_is_exact(r):
    q = Fraction(r) ** 2
    assert sqrt_up(q) == r and sqrt_down(q) == r


def test_sqrt_of_rationals_outside_the_float_range_is_sound_and_finite_when_it_can_be():
    huge, tiny = Fraction(10 ** 400), Fraction(TINY) ** 2
    d = sqrt_down(huge)
    assert math.isfinite(d) and 0 < Fraction(d) ** 2 <= huge
    assert Fraction(sqrt_up(huge)) ** 2 >= huge if math.isfinite(sqrt_up(huge)) else True
    d = sqrt_down(tiny)
    assert 0 <= d <= TINY and Fraction(d) ** 2 <= tiny
    u = sqrt_up(tiny)
    assert u > 0 and Fraction(u) ** 2 >= tiny


def test_sqrt_of_four_is_two_on_both_sides():
    for q in (4, 4.0, Fraction(4)):
        assert sqrt_up(q) == 2.0 and sqrt_down(q) == 2.0
    assert sqrt_up(0) == sqrt_down(0) == 0.0 and sqrt_up(1.0) == sqrt_down(1.0) == 1.0


def test_sqrt_of_infinity_is_infinity():
    assert sqrt_up(math.inf) == math.inf and sqrt_down(math.inf) == math.inf


@pytest.mark.parametrize("q", [2.0, 3.0, 0.1, 1e-300, TINY, 2 * TINY, 7e307, BIG, 1.0 + 2.0 ** -52, 4.0 - 2.0 ** -50])
def test_sqrt_of_a_float_is_the_tightest_float_on_each_side(q):
    qf = Fraction(q)
    assert sqrt_up(q) == _smallest_float_whose_square_is_at_least(qf)
    assert sqrt_down(q) == _largest_float_whose_square_is_at_most(qf)


@settings(max_examples=200, deadline=None)
@given(st.fractions(min_value=0, max_value=10 ** 40, max_denominator=10 ** 30))
def test_sqrt_of_a_rational_is_within_one_ulp_of_the_tightest(q):
    up, down = sqrt_up(q), sqrt_down(q)
    t_up, t_down = _smallest_float_whose_square_is_at_least(q), _largest_float_whose_square_is_at_most(q)
    assert up in (t_up, math.nextafter(t_up, math.inf))
    assert down in (t_down, math.nextafter(t_down, -math.inf))


# ---------------------------------------------------------------- Bracket: construction

def test_bracket_ends_are_exact_fractions():
    b = Bracket(0.5, 1.0)
    assert type(b.lo) is Fraction and type(b.hi) is Fraction
    c = Bracket.of(0.1) + 0.2
    assert c.lo == c.hi == Fraction(0.1) + Fraction(0.2) != Fraction(0.1 + 0.2)
    inf = Bracket(-math.inf, math.inf)
    assert inf.lo == -math.inf and inf.hi == math.inf


# ---------------------------------------------------------------- Bracket: arithmetic against Fractions

fr = st.fractions(min_value=-100, max_value=100, max_denominator=1000)


def brackets(draw_a, draw_b):
    return Bracket(min(draw_a, draw_b), max(draw_a, draw_b))


@settings(max_examples=100, deadline=None)
@given(fr, fr, fr, fr)
def test_bracket_sums_and_differences_are_the_exact_range(a, b, c, d):
    x, y = brackets(a, b), brackets(c, d)
    s, t = x + y, x - y
    assert (s.lo, s.hi) == (x.lo + y.lo, x.hi + y.hi)
    assert (t.lo, t.hi) == (x.lo - y.hi, x.hi - y.lo)
    n = -x
    assert (n.lo, n.hi) == (-x.hi, -x.lo)
    r = c - x  # __rsub__
    assert (r.lo, r.hi) == (c - x.hi, c - x.lo)
    r2 = c + x  # __radd__
    assert (r2.lo, r2.hi) == (c + x.lo, c + x.hi)


@settings(max_examples=100, deadline=None)
@given(fr, fr, fr, fr)
def test_bracket_products_and_quotients_are_the_exact_range(a, b, c, d):
    x, y = brackets(a, b), brackets(c, d)
    corners = [u * v for u in (x.lo, x.hi) for v in (y.lo, y.hi)]
    p = x * y
    assert (p.lo, p.hi) == (min(corners), max(corners))
    rp = c * x  # __rmul__
    assert (rp.lo, rp.hi) == (min(c * x.lo, c * x.hi), max(c * x.lo, c * x.hi))
    q = x / y
    if y.lo <= 0 <= y.hi:
        assert (q.lo, q.hi) == (-math.inf, math.inf)
    else:
        qs = [u / v for u in (x.lo, x.hi) for v in (y.lo, y.hi)]
        assert (q.lo, q.hi) == (min(qs), max(qs))
    if not (x.lo <= 0 <= x.hi):
        rq = c / x  # __rtruediv__
        assert (rq.lo, rq.hi) == (min(c / x.lo, c / x.hi), max(c / x.lo, c / x.hi))


def test_bracket_reflected_operations_by_hand():
    assert (1 - Bracket(2, 3)) == Bracket(-2, -1)
    assert (1 / Bracket(2, 4)) == Bracket(Fraction(1, 4), Fraction(1, 2))
    assert (Fraction(-1) / Bracket(2, 4)) == Bracket(Fraction(-1, 2), Fraction(-1, 4))
    assert (2 * Bracket(-1, 3)) == Bracket(-2, 6) and (2 + Bracket(-1, 3)) == Bracket(1, 5)


def test_division_by_a_bracket_with_zero_at_an_end_is_the_whole_line():
    whole = Bracket(-math.inf, math.inf)
    for den in (Bracket(0, 1), Bracket(-1, 0), Bracket.of(0), Bracket(0, math.inf), Bracket(-math.inf, 0)):
        assert Bracket.of(1) / den == whole
        assert Bracket(2, 3) / den == whole


def test_division_by_an_unbounded_bracket_uses_one_over_infinity_equal_zero():
    assert Bracket.of(1) / Bracket(1, math.inf) == Bracket(0, 1)
    assert Bracket.of(1) / Bracket(-math.inf, -1) == Bracket(-1, 0)
    assert Bracket(2, 3) / Bracket(4, math.inf) == Bracket(0, Fraction(3, 4))
    assert Bracket(-3, -2) / Bracket(-math.inf, -4) == Bracket(0, Fraction(3, 4))
    assert Bracket.of(1) / Bracket.of(math.inf) == Bracket(0, 0)
    assert Bracket.of(1) / Bracket.of(-math.inf) == Bracket(0, 0)


# ---------------------------------------------------------------- Bracket: powers

@pytest.mark.parametrize("lo, hi", [(1, 2), (Fraction(1, 2), 2), (-3, -1), (-1, 2), (-2, 1), (0, 2), (-2, 0), (0, 0),
                                    (Fraction(-1, 3), Fraction(1, 7))])
@pytest.mark.parametrize("n", [1, 2, 3, 4])
def test_bracket_powers_enclose_every_power(lo, hi, n):
    p = Bracket(lo, hi) ** n
    lo, hi = Fraction(lo), Fraction(hi)
    pts = [lo, hi, (lo + hi) / 2, lo + (hi - lo) / 3] + ([Fraction(0)] if lo <= 0 <= hi else [])
    vals = [t ** n for t in pts]
    assert p.lo <= min(vals) and max(vals) <= p.hi
    # ends reached: a monotone power of a bracket on one side of 0 is exact
    if lo >= 0 or (n % 2 == 1 and hi <= 0):
        assert (p.lo, p.hi) == (min(lo ** n, hi ** n), max(lo ** n, hi ** n))
    if n % 2 == 0:
        assert p.lo >= 0 and p.hi == max(lo ** n, hi ** n)


def test_bracket_powers_by_hand():
    assert Bracket(1, 2) ** 2 == Bracket(1, 4)
    assert Bracket(Fraction(1, 2), 2) ** 2 == Bracket(Fraction(1, 4), 4)
    assert Bracket(-1, 2) ** 2 == Bracket(0, 4) and Bracket(-2, 1) ** 4 == Bracket(0, 16)
    cube = Bracket(-1, 2) ** 3
    assert cube.lo <= -1 and cube.hi == 8  # odd powers keep the sign: (-1)^3 = -1 is inside
    assert Bracket(-3, -1) ** 2 == Bracket(1, 9) and Bracket(-3, -1) ** 3 == Bracket(-27, -1)
    assert Bracket(2, 3) ** 1 == Bracket(2, 3)


@pytest.mark.parametrize("lo, hi", [(2, 3), (0, 2), (-2, 0), (0, 0), (-3, -1)])
def test_zeroth_power_is_one(lo, hi):
    assert Bracket(lo, hi) ** 0 == Bracket(1, 1)


# Fixed with this test: the even-power clamp to [0, hi] applied to n = 0 as well.
def test_zeroth_power_of_a_bracket_straddling_zero_is_one():
    assert Bracket(-1, 2) ** 0 == Bracket(1, 1)


@pytest.mark.parametrize("n", [-1, -2, 2.0, 0.5, "2"])
def test_bracket_powers_reject_non_natural_exponents(n):
    with pytest.raises(ValueError):
        Bracket(1, 2) ** n


# ---------------------------------------------------------------- Bracket: sqrt

def test_bracket_sqrt_of_brackets_touching_or_below_one():
    assert Bracket(0, 4).sqrt() == Bracket(0, 2)
    assert Bracket(Fraction(1, 4), 4).sqrt() == Bracket(Fraction(1, 2), 2)
    assert Bracket.of(0).sqrt() == Bracket(0, 0)
    r = Bracket(Fraction(1, 2), 2).sqrt()
    assert r.lo == sqrt_down(Fraction(1, 2)) and r.hi == sqrt_up(2)
    assert Fraction(r.lo) ** 2 <= Fraction(1, 2) and Fraction(r.hi) ** 2 >= 2
    with pytest.raises(ValueError):
        Bracket(Fraction(-1, 10 ** 30), 1).sqrt()


# ---------------------------------------------------------------- Bracket: decisions at equality

def test_surely_below_and_surely_at_most_at_equality():
    assert not Bracket(1, 2).surely_below(Bracket(2, 3))
    assert Bracket(1, 2).surely_at_most(Bracket(2, 3))
    assert Bracket(1, 2).surely_below(Bracket(Fraction(2) + Fraction(1, 10 ** 30), 3))
    assert not Bracket(1, 2).surely_at_most(Bracket(Fraction(2) - Fraction(1, 10 ** 30), 3))
    assert not Bracket.of(1).surely_below(1) and Bracket.of(1).surely_at_most(1)
    assert Bracket.of(1).surely_at_most(Bracket(1, math.inf)) and not Bracket(1, math.inf).surely_at_most(5)


# ---------------------------------------------------------------- Bracket: display floats

def test_midpoint_float_is_the_nearest_float_to_the_midpoint():
    assert Bracket(1, 3).midpoint_float() == 2.0
    assert Bracket(-4, 2).midpoint_float() == -1.0
    assert Bracket(0, 1).midpoint_float() == 0.5
    m = Bracket(Fraction(1, 3), Fraction(2, 3)).midpoint_float()
    assert m == 0.5
    m = Bracket(Fraction(1, 10), Fraction(3, 10)).midpoint_float()
    assert m == float(Fraction(1, 5)) == 0.2
    assert type(Bracket(1, 3).midpoint_float()) is float


def test_upper_and_lower_floats_of_exact_ends_are_directed():
    b = Bracket(Fraction(1, 3), Fraction(2, 3))
    up, low = b.upper_float(), b.lower_float()
    assert type(up) is float and type(low) is float
    assert up == float_up(Fraction(2, 3)) and is_smallest_float_at_or_above(up, Fraction(2, 3))
    assert low == float_down(Fraction(1, 3)) and is_largest_float_at_or_below(low, Fraction(1, 3))
    e = Bracket(0.5, 2.0)
    assert e.upper_float() == 2.0 and e.lower_float() == 0.5 and type(e.upper_float()) is float
    h = Bracket(-math.inf, math.inf)
    assert h.upper_float() == math.inf and h.lower_float() == -math.inf
    big = Bracket(-Fraction(10 ** 400), Fraction(10 ** 400))
    assert big.upper_float() == math.inf and big.lower_float() == -math.inf
