"""Directed rounding: the last arithmetic of a sound bound rounds the safe way.

A sound side may be reported as a float only if the float is on the safe
side of the exact value it stands for.  The helpers here take exact
rationals (:class:`fractions.Fraction`; every float is one, exactly) and
return the nearest float on the requested side, checked exactly:

* :func:`float_up` / :func:`float_down`: the smallest float ``>= q`` / the
  largest float ``<= q``;
* :func:`sqrt_up` / :func:`sqrt_down`: floats bracketing ``sqrt(q)``, each
  checked by squaring in exact arithmetic;
* :class:`Bracket`: closed intervals with exact rational ends, for
  evaluating a formula of sound constants (``c1 c / (c2 c3)``, ``gamma^2``,
  ...) so that the verdict compares exact bounds, never rounded floats.

Exact arithmetic on a handful of numbers costs microseconds; it is used for
scalars only.  Vectorised sound bounds use outward-rounded intervals
(:mod:`certificates.interval_arithmetic`).
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass
from fractions import Fraction
from numbers import Rational
from typing import Union

__all__ = ["frac", "float_up", "float_down", "sqrt_up", "sqrt_down", "add_up", "mul_up", "vector_norm_up", "Bracket",
           "ExactNumber"]

ExactNumber = Union[int, float, Fraction]


def frac(x: ExactNumber) -> Fraction:
    """The exact rational value of a finite int, float or Fraction."""
    if isinstance(x, Fraction):
        return x
    if isinstance(x, bool):
        raise TypeError("booleans are not numbers here")
    if isinstance(x, Rational):
        return Fraction(int(x.numerator), int(x.denominator))
    x = float(x)
    if not math.isfinite(x):
        raise ValueError(f"{x!r} has no exact rational value")
    return Fraction(x)


def _nearest(q: Fraction) -> float:
    try:
        return float(q)
    except OverflowError:
        return math.inf if q > 0 else -math.inf


def float_up(q: ExactNumber) -> float:
    """The smallest float ``>= q`` (``inf`` stays ``inf``)."""
    if isinstance(q, float) and not math.isfinite(q):
        return q
    q = frac(q)
    f = _nearest(q)
    if f == -math.inf:
        return -sys.float_info.max  # q is finite: the most negative float is above it
    if math.isfinite(f) and Fraction(f) < q:
        f = math.nextafter(f, math.inf)
    return f


def float_down(q: ExactNumber) -> float:
    """The largest float ``<= q`` (``-inf`` stays ``-inf``)."""
    if isinstance(q, float) and not math.isfinite(q):
        return q
    q = frac(q)
    f = _nearest(q)
    if f == math.inf:
        return sys.float_info.max  # q is finite: the largest float is below it
    if math.isfinite(f) and Fraction(f) > q:
        f = math.nextafter(f, -math.inf)
    return f


def _sqrt_guess(q: Fraction) -> float:
    """A float within a few ulps of ``sqrt(q)``, ``q > 0`` any size: ``q`` is scaled by an even power of two
    into ``[1/4, 4)`` first, so nothing overflows or underflows on the way (``inf`` when the root does)."""
    k = (q.numerator.bit_length() - q.denominator.bit_length()) // 2
    s = q / Fraction(4) ** k if k >= 0 else q * Fraction(4) ** -k
    try:
        return math.ldexp(math.sqrt(float(s)), k)
    except OverflowError:
        return math.inf


def sqrt_up(q: ExactNumber) -> float:
    """The smallest float ``>= sqrt(q)``, checked exactly (``q >= 0``)."""
    if isinstance(q, float) and q == math.inf:
        return math.inf
    q = frac(q)
    if q < 0:
        raise ValueError("sqrt of a negative number")
    if q == 0:
        return 0.0
    f = _sqrt_guess(q)
    while math.isfinite(f) and f > 0 and Fraction(math.nextafter(f, -math.inf)) ** 2 >= q:
        f = math.nextafter(f, -math.inf)
    while math.isfinite(f) and Fraction(f) ** 2 < q:
        f = math.nextafter(f, math.inf)
    return f


def sqrt_down(q: ExactNumber) -> float:
    """The largest float ``<= sqrt(q)``, checked exactly (``q >= 0``)."""
    if isinstance(q, float) and q == math.inf:
        return math.inf
    q = frac(q)
    if q < 0:
        raise ValueError("sqrt of a negative number")
    if q == 0:
        return 0.0
    f = min(_sqrt_guess(q), sys.float_info.max)
    while f < sys.float_info.max and Fraction(math.nextafter(f, math.inf)) ** 2 <= q:
        f = math.nextafter(f, math.inf)
    while f > 0 and Fraction(f) ** 2 > q:
        f = math.nextafter(f, -math.inf)
    return f


def add_up(*terms: ExactNumber) -> float:
    """``sum(terms)`` of the exact values, rounded up."""
    return float_up(sum((frac(t) for t in terms), Fraction(0)))


def mul_up(*factors: ExactNumber) -> float:
    """``prod(factors)`` of the exact values, rounded up."""
    out = Fraction(1)
    for f in factors:
        out *= frac(f)
    return float_up(out)


def vector_norm_up(v) -> float:
    """``|v|_2`` of a vector of floats: the exact sum of squares, its square root rounded up."""
    return sqrt_up(sum((frac(float(x)) ** 2 for x in v), Fraction(0)))


def _ext(x) -> Fraction | float:
    """An exact end: a Fraction, or +-inf."""
    if isinstance(x, float) and math.isinf(x):
        return x
    return frac(x)




@dataclass(frozen=True)
class Bracket:
    """A closed interval ``[lo, hi]`` with exact ends (Fractions or +-inf).

    Arithmetic is exact on the ends (no rounding at all), except
    :meth:`sqrt`, which brackets with floats checked exactly.  A bracket of
    a formula evaluated on point brackets of sound constants contains the
    formula's exact value; comparisons of brackets (:meth:`surely_below`)
    are then decisions about exact numbers.
    """

    lo: Fraction | float
    hi: Fraction | float

    def __post_init__(self) -> None:
        lo, hi = _ext(self.lo), _ext(self.hi)
        if lo > hi:
            raise ValueError(f"empty bracket [{lo}, {hi}]")
        object.__setattr__(self, "lo", lo)
        object.__setattr__(self, "hi", hi)

    @classmethod
    def of(cls, x) -> "Bracket":
        """A point bracket of a number, or ``x`` itself if it is a bracket."""
        if isinstance(x, Bracket):
            return x
        return cls(x, x)

    # -- arithmetic
    def __add__(self, o):
        o = Bracket.of(o)
        return Bracket(self.lo + o.lo, self.hi + o.hi)

    __radd__ = __add__

    def __neg__(self):
        return Bracket(-self.hi, -self.lo)

    def __sub__(self, o):
        return self + (-Bracket.of(o))

    def __rsub__(self, o):
        return Bracket.of(o) - self

    def __mul__(self, o):
        o = Bracket.of(o)
        prods = []
        for a in (self.lo, self.hi):
            for b in (o.lo, o.hi):
                prods.append(0 if (a == 0 or b == 0) else a * b)  # 0 * inf = 0 for intervals
        return Bracket(min(prods), max(prods))

    __rmul__ = __mul__

    def __truediv__(self, o):
        o = Bracket.of(o)
        if o.lo <= 0 <= o.hi:
            return Bracket(-math.inf, math.inf)
        inv = Bracket(1 / o.hi if o.hi not in (math.inf, -math.inf) else 0,
                      1 / o.lo if o.lo not in (math.inf, -math.inf) else 0)
        return self * inv

    def __rtruediv__(self, o):
        return Bracket.of(o) / self

    def __pow__(self, n: int):
        if not isinstance(n, int) or n < 0:
            raise ValueError("Bracket powers take non-negative integers")
        out = Bracket.of(1)
        for _ in range(n):
            out = out * self
        if n > 0 and n % 2 == 0 and self.lo < 0 < self.hi:
            out = Bracket(0, out.hi)
        return out

    def sqrt(self) -> "Bracket":
        if self.lo < 0:
            raise ValueError("sqrt of a bracket reaching below 0")
        return Bracket(sqrt_down(self.lo), sqrt_up(self.hi))

    # -- decisions
    def surely_below(self, o) -> bool:
        """Every point of ``self`` is ``< `` every point of ``o``."""
        return bool(self.hi < Bracket.of(o).lo)

    def surely_at_most(self, o) -> bool:
        return bool(self.hi <= Bracket.of(o).lo)

    def midpoint_float(self) -> float:
        """A float inside the bracket, for display (the nearest to its midpoint)."""
        if self.lo == self.hi:
            return float(self.lo)
        if math.isinf(self.lo) and math.isinf(self.hi):
            return math.nan  # the whole line
        if math.isinf(self.lo) or math.isinf(self.hi):
            return float(self.hi if math.isinf(self.lo) else self.lo)  # the finite end
        return float((self.lo + self.hi) / 2)

    def upper_float(self) -> float:
        return float_up(self.hi) if not isinstance(self.hi, float) else self.hi

    def lower_float(self) -> float:
        return float_down(self.lo) if not isinstance(self.lo, float) else self.lo
