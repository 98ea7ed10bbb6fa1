"""Directed rounding (certificates.rounding) against exact rationals and mpmath at 60 digits."""

from __future__ import annotations

import math
import sys
from fractions import Fraction

import mpmath
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from certificates.rounding import Bracket, float_down, float_up, sqrt_down, sqrt_up

rationals = st.fractions(min_value=Fraction(-10**40), max_value=Fraction(10**40), max_denominator=10**30)
nonneg = st.fractions(min_value=Fraction(0), max_value=Fraction(10**40), max_denominator=10**30)


@settings(max_examples=300, deadline=None)
@given(rationals)
def test_float_up_and_down_are_the_nearest_floats_on_each_side(q):
    up, down = float_up(q), float_down(q)
    assert Fraction(up) >= q >= Fraction(down)
    # Nearest: the next float inward is on the wrong side (or q itself is a float).
    assert Fraction(math.nextafter(up, -math.inf)) < q or Fraction(up) == q
    assert Fraction(math.nextafter(down, math.inf)) > q or Fraction(down) == q


@settings(max_examples=300, deadline=None)
@given(nonneg)
def test_sqrt_brackets_contain_the_60_digit_root(q):
    mpmath.mp.dps = 60
    root = mpmath.sqrt(mpmath.mpf(q.numerator) / q.denominator)
    assert mpmath.mpf(sqrt_down(q)) <= root <= mpmath.mpf(sqrt_up(q))
    # Tight: within 4 ulps of each other.
    assert sqrt_up(q) <= sqrt_down(q) * (1 + 1e-15) + 1e-300


def test_rounding_of_values_that_are_not_floats():
    third = Fraction(1, 3)
    assert Fraction(float_up(third)) > third > Fraction(float_down(third))
    assert math.nextafter(float_down(third), math.inf) == float_up(third)
    # 0.1 as a decimal is not a float: the float 0.1 is above it, its predecessor below.
    assert float_up(Fraction(1, 10)) == 0.1 and Fraction(0.1) > Fraction(1, 10)
    assert float_down(Fraction(1, 10)) == math.nextafter(0.1, 0.0)
    assert Fraction(float_up(0.1)) == Fraction(0.1)  # a float is its own bound
    assert float_up(Fraction(10**400)) == math.inf and float_down(Fraction(-10**400)) == -math.inf
    assert float_down(Fraction(10**400)) == sys.float_info.max and float_up(Fraction(-10**400)) == -sys.float_info.max
    assert sqrt_up(2) ** 2 >= 2 and sqrt_down(2) ** 2 <= 2


@settings(max_examples=200, deadline=None)
@given(rationals, rationals, rationals, nonneg.filter(lambda v: v > 0))
def test_bracket_arithmetic_is_exact_on_points(a, b, c, d):
    x = (Bracket.of(a) + b) * c - Bracket.of(b) / d
    exact = (a + b) * c - b / d
    assert x.lo == x.hi == exact


@settings(max_examples=200, deadline=None)
@given(rationals, rationals, rationals, rationals)
def test_bracket_products_enclose_every_product(a, b, c, d):
    x, y = Bracket(min(a, b), max(a, b)), Bracket(min(c, d), max(c, d))
    p = x * y
    for u in (a, b, (a + b) / 2):
        for v in (c, d, (c + d) / 2):
            assert p.lo <= u * v <= p.hi


def test_bracket_decisions_and_edge_cases():
    assert Bracket.of(1).surely_below(Bracket.of(Fraction(3, 2)))
    assert not Bracket(1, 2).surely_below(Bracket(Fraction(3, 2), 3))
    assert (Bracket(-1, 2) ** 2).lo == 0 and (Bracket(-1, 2) ** 2).hi == 4
    assert (Bracket.of(1) / Bracket(-1, 1)).lo == -math.inf
    assert (Bracket.of(2).sqrt() * Bracket.of(2).sqrt()).lo <= 2 <= (Bracket.of(2).sqrt() * Bracket.of(2).sqrt()).hi
    assert (Bracket.of(0) * Bracket.of(math.inf)).hi == 0  # 0 * inf = 0 for intervals
    with pytest.raises(ValueError):
        Bracket(2, 1)
    with pytest.raises(ValueError):
        Bracket(-1, 1).sqrt()


def test_bracket_display_values():
    assert Bracket.of(-math.inf).midpoint_float() == -math.inf
    assert Bracket(1, math.inf).midpoint_float() == 1.0
    assert math.isnan(Bracket(-math.inf, math.inf).midpoint_float())
    assert Bracket(Fraction(1, 3), Fraction(1, 3)).midpoint_float() == 1 / 3
    assert Bracket(Fraction(1, 3), Fraction(1, 3)).upper_float() >= Fraction(1, 3) >= Bracket(Fraction(1, 3), 1).lower_float()
