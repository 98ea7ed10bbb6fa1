"""Vectorised interval arithmetic with outward rounding.

Used for sound enclosures of functions over boxes: the uncertainty bound of
``bound: auto``, the expressions of a config (``deepmpc_verify.expressions``)
and the sympy expressions of the nonlinear certificates
(``certificates.symbolic_interval``).

What the enclosures assume
--------------------------
* IEEE 754 binary64 arithmetic with round-to-nearest (numpy's default; no
  flush-to-zero).  ``+ - * /`` and ``sqrt`` are then correctly rounded (within
  half an ulp); every such result is widened by :data:`ARITH_STEPS` float
  steps (``nextafter``) on each side.
* numpy's elementary functions (``exp log sin cos tan sinh cosh tanh arctan
  arcsin arccos arctan2 power``) are *not* correctly rounded: glibc is within
  1-2 ulps for these, numpy's SIMD paths (SVML on AVX-512) claim at most
  4 ulps.  Every transcendental result is widened by :data:`LIBM_STEPS` =
  ``2 * LIBM_ULPS + 2`` float steps on each side with :data:`LIBM_ULPS` = 4:
  an error of ``N`` ulps of the true value is at most ``2 N`` float steps of
  the computed one (the spacing halves below a power of two), plus a margin.
* Constants: ``math.pi`` is the double nearest pi and lies below it, so
  ``nextafter(math.pi, inf)`` (:data:`PI_UP`) is above pi; the same holds for
  pi/2 (:data:`HALF_PI_UP`).
* Period tests (extrema of ``cos``/``sin``, poles of ``tan``) are computed in
  floats and then widened by a relative margin of ``4 eps`` (plus ``4 eps``
  absolute), which covers the error of ``x / math.pi``: a test may report an
  extremum or a pole that is not there (the enclosure is then wider than
  needed), never miss one.

An enclosure is sound *where the function is real*: for every point of the
box at which the function has a real value, that value lies in the returned
interval.  Outside its domain (``log`` of ``x <= 0``, ``sqrt`` of ``x < 0``,
a non-integer power of ``x < 0``, ...) the function has no value; a cell
that lies wholly outside the domain gets ``[-inf, inf]``.  Poles give an
infinite end.  Whether a domain is respected is proven separately
(``deepmpc_verify.expressions.expression_problems``,
``certificates.symbolic_interval.discontinuity_problems``).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "Interval",
    "grid_cells",
    "cell_counts",
    "LIBM_ULPS",
    "LIBM_STEPS",
    "ARITH_STEPS",
    "PI_UP",
    "HALF_PI_UP",
]

#: Assumed accuracy of numpy's elementary functions (ulps of the true value).
LIBM_ULPS = 4
#: Float steps by which a transcendental result is widened on each side.
LIBM_STEPS = 2 * LIBM_ULPS + 2
#: Float steps by which a correctly rounded result (``+ - * / sqrt``) is widened.
ARITH_STEPS = 2

_EPS = float(np.finfo(float).eps)
#: A double above pi (``math.pi`` is below it).
PI_UP = math.nextafter(math.pi, math.inf)
#: A double above pi/2 (``math.pi / 2`` is exact and below pi/2).
HALF_PI_UP = math.nextafter(math.pi / 2, math.inf)


def _steps(x, n: int, toward: float):
    for _ in range(n):
        x = np.nextafter(x, toward)
    return x


def _down(x, n: int = ARITH_STEPS):
    return _steps(x, n, -np.inf)


def _up(x, n: int = ARITH_STEPS):
    return _steps(x, n, np.inf)


def _may_hit(tlo, thi, shift: float, period: float):
    """Where ``[tlo, thi]`` (a phase in units of pi) may contain ``shift + period k``.

    ``tlo``/``thi`` are ``lo / math.pi`` and ``hi / math.pi`` computed in
    floats (relative error below ``1.1 eps``); the reduced ends are widened by
    ``4 eps (|a| + 1)``, which covers that error, the rounding of the
    subtraction and the margin's own rounding, so a point that is there is
    never missed.  Non-finite ends count as a hit.
    """
    with np.errstate(invalid="ignore", over="ignore"):
        a = (tlo - shift) / period
        b = (thi - shift) / period
        a = a - 4.0 * _EPS * (np.abs(a) + 1.0)
        b = b + 4.0 * _EPS * (np.abs(b) + 1.0)
        return ~(np.isfinite(a) & np.isfinite(b)) | (np.ceil(a) <= b)


def _phase(lo, hi):
    with np.errstate(invalid="ignore", over="ignore"):
        return lo / math.pi, hi / math.pi


def _as_interval(o) -> "Interval":
    return o if isinstance(o, Interval) else Interval.point(o)


class Interval:
    """Vectorised closed intervals ``[lo, hi]`` with outward rounding.

    ``lo`` and ``hi`` are numpy arrays of any common broadcastable shape (one
    entry per box).  Every operation returns an interval that contains the
    exact range of the operation over the operand intervals, under the
    assumptions of the module docstring (IEEE binary64, round to nearest,
    elementary functions within :data:`LIBM_ULPS` ulps).  Arithmetic results
    are widened by :data:`ARITH_STEPS` float steps, transcendental ones by
    :data:`LIBM_STEPS`; NaN ends become ``-inf`` / ``inf``.
    """

    __slots__ = ("lo", "hi")

    def __init__(self, lo, hi) -> None:
        self.lo = np.asarray(lo, dtype=float)
        self.hi = np.asarray(hi, dtype=float)

    @classmethod
    def point(cls, v: float) -> "Interval":
        """The degenerate interval ``[v, v]`` (exact: ``v`` is a double)."""
        return cls(v, v)

    def __repr__(self) -> str:
        return f"Interval({self.lo!r}, {self.hi!r})"

    # ------------------------------------------------------------ rounding

    @staticmethod
    def _finite_ends(lo, hi):
        lo = np.where(np.isnan(lo), -np.inf, lo)
        hi = np.where(np.isnan(hi), np.inf, hi)
        return lo, hi

    def _out(self, lo, hi) -> "Interval":
        """Widen a correctly rounded result by :data:`ARITH_STEPS` steps."""
        lo, hi = self._finite_ends(lo, hi)
        return Interval(_down(lo), _up(hi))

    @staticmethod
    def _out_libm(lo, hi) -> "Interval":
        """Widen an elementary-function result by :data:`LIBM_STEPS` steps."""
        lo, hi = Interval._finite_ends(lo, hi)
        return Interval(_down(lo, LIBM_STEPS), _up(hi, LIBM_STEPS))

    def _ends(self):
        return np.broadcast_arrays(self.lo, self.hi)

    # ------------------------------------------------------------ arithmetic

    def __neg__(self):
        return Interval(-self.hi, -self.lo)

    def __add__(self, o):
        o = _as_interval(o)
        with np.errstate(invalid="ignore", over="ignore"):
            return self._out(self.lo + o.lo, self.hi + o.hi)

    def __sub__(self, o):
        o = _as_interval(o)
        with np.errstate(invalid="ignore", over="ignore"):
            return self._out(self.lo - o.hi, self.hi - o.lo)

    def __mul__(self, o):
        o = _as_interval(o)
        with np.errstate(invalid="ignore", over="ignore"):
            c = np.stack(np.broadcast_arrays(self.lo * o.lo, self.lo * o.hi, self.hi * o.lo, self.hi * o.hi))
        # 0 * inf: an infinite end stands for "unbounded", and 0 times any real is 0.
        c = np.where(np.isnan(c), 0.0, c)
        return self._out(c.min(axis=0), c.max(axis=0))

    def __truediv__(self, o):
        """``self / o`` over the real quotients (a zero denominator is not a value).

        ``0`` not in ``o``: the hull of the four end quotients.  ``0`` an end
        of ``o``: ``self * [1/o.hi, inf]`` (or ``[-inf, 1/o.lo]``), the
        pole included.  ``0`` inside ``o`` (or ``o = [0, 0]``): ``[-inf, inf]``.
        """
        o = _as_interval(o)
        a_lo, a_hi, b_lo, b_hi = np.broadcast_arrays(self.lo, self.hi, o.lo, o.hi)
        with np.errstate(all="ignore"):
            q = np.stack([a_lo / b_lo, a_lo / b_hi, a_hi / b_lo, a_hi / b_hi])
            qlo = np.where(np.isnan(q), -np.inf, q).min(axis=0)
            qhi = np.where(np.isnan(q), np.inf, q).max(axis=0)
            direct = self._out(qlo, qhi)
            ones = np.ones_like(b_lo)
            # 0 = b_lo < b_hi: 1/b in [1/b_hi, inf];  b_lo < b_hi = 0: 1/b in [-inf, 1/b_lo]
            right = Interval(a_lo, a_hi) * Interval(_down(ones / b_hi), np.full_like(b_lo, np.inf))
            left = Interval(a_lo, a_hi) * Interval(np.full_like(b_lo, -np.inf), _up(ones / b_lo))
        lo_zero = (b_lo == 0.0) & (b_hi > 0.0)
        hi_zero = (b_hi == 0.0) & (b_lo < 0.0)
        straddle = (b_lo <= 0.0) & (b_hi >= 0.0) & ~lo_zero & ~hi_zero
        lo = np.where(lo_zero, right.lo, np.where(hi_zero, left.lo, direct.lo))
        hi = np.where(lo_zero, right.hi, np.where(hi_zero, left.hi, direct.hi))
        return Interval(np.where(straddle, -np.inf, lo), np.where(straddle, np.inf, hi))

    # ------------------------------------------------------------ powers

    def power(self, p: float) -> "Interval":
        """``x ** p`` for a constant exponent (a double).

        An integer-valued ``p`` is an integer power, defined (and exact in
        sign) for negative bases too; a negative integer power has a pole at
        0, and an end of the result is infinite when the base interval
        contains 0.  Any other ``p`` is a real power (:meth:`real_power`),
        defined for ``x >= 0`` only.
        """
        p = float(p)
        if math.isfinite(p) and p.is_integer():
            return self._int_power(p)
        return self.real_power(p)

    def _int_power(self, p: float) -> "Interval":
        lo, hi = self._ends()
        if p == 0.0:
            return Interval(np.ones_like(lo), np.ones_like(hi))  # x**0 = 1 (numpy: 0**0 = 1)
        if p == 1.0:
            return Interval(lo.copy(), hi.copy())
        odd = math.fmod(abs(p), 2.0) == 1.0
        alo, ahi = np.abs(lo), np.abs(hi)
        contains0 = (lo <= 0.0) & (hi >= 0.0)
        amin = np.where(contains0, 0.0, np.minimum(alo, ahi))
        amax = np.maximum(alo, ahi)
        with np.errstate(all="ignore"):
            if p > 0:
                if odd:  # increasing
                    r = self._out_libm(np.copysign(alo**p, lo), np.copysign(ahi**p, hi))
                    return r
                r = self._out_libm(amin**p, amax**p)  # even: a function of |x|, increasing in it
                return Interval(np.maximum(r.lo, 0.0), r.hi)
            if odd:  # decreasing on each side of the pole at 0
                r = self._out_libm(np.copysign(ahi**p, hi), np.copysign(alo**p, lo))
                rlo = np.where(hi == 0.0, -np.inf, r.lo)  # x -> 0-: -inf
                rhi = np.where(lo == 0.0, np.inf, r.hi)  # x -> 0+: +inf
                inner = (lo < 0.0) & (hi > 0.0)
                return Interval(np.where(inner, -np.inf, rlo), np.where(inner, np.inf, rhi))
            r = self._out_libm(amax**p, amin**p)  # even: decreasing in |x|; amin = 0 gives inf
            return Interval(np.maximum(r.lo, 0.0), np.where(contains0, np.inf, r.hi))

    def real_power(self, p: float) -> "Interval":
        """``x ** p`` as a real power (even for an integer-valued ``p``): ``x >= 0`` only.

        Increasing in ``x`` for ``p > 0``, decreasing for ``p < 0`` (``0 ** p =
        inf``).  The negative part of the base is not in the domain; a cell
        with ``hi < 0`` gets ``[-inf, inf]``.
        """
        p = float(p)
        lo, hi = self._ends()
        none = hi < 0.0
        b_lo = np.maximum(lo, 0.0)
        b_hi = np.maximum(hi, 0.0)
        with np.errstate(all="ignore"):
            if p == 0.0:
                r = Interval(np.ones_like(lo), np.ones_like(hi))
            elif p > 0.0:
                r = self._out_libm(b_lo**p, b_hi**p)
                r = Interval(np.maximum(r.lo, 0.0), r.hi)
            else:
                r = self._out_libm(b_hi**p, b_lo**p)
                r = Interval(np.maximum(r.lo, 0.0), r.hi)
        return Interval(np.where(none, -np.inf, r.lo), np.where(none, np.inf, r.hi))

    def f_pow(self, y: "Interval") -> "Interval":
        """``x ** y`` with a variable exponent: ``exp(y log x)``, defined for ``x > 0`` only."""
        return (_as_interval(y) * self.log()).exp()

    # ------------------------------------------------------------ monotone functions

    def _increasing(self, fn, dom_lo=-np.inf, dom_hi=np.inf, open_lo=False) -> "Interval":
        """Image under an increasing elementary function on ``[dom_lo, dom_hi]``."""
        lo, hi = self._ends()
        none = (hi < dom_lo) | (lo > dom_hi) | ((hi == dom_lo) & open_lo)
        with np.errstate(all="ignore"):
            r = self._out_libm(fn(np.clip(lo, dom_lo, dom_hi)), fn(np.clip(hi, dom_lo, dom_hi)))
        return Interval(np.where(none, -np.inf, r.lo), np.where(none, np.inf, r.hi))

    def _decreasing(self, fn, dom_lo=-np.inf, dom_hi=np.inf) -> "Interval":
        """Image under a decreasing elementary function: ``[fn(hi), fn(lo)]``, rounded outward."""
        lo, hi = self._ends()
        none = (hi < dom_lo) | (lo > dom_hi)
        with np.errstate(all="ignore"):
            r = self._out_libm(fn(np.clip(hi, dom_lo, dom_hi)), fn(np.clip(lo, dom_lo, dom_hi)))
        return Interval(np.where(none, -np.inf, r.lo), np.where(none, np.inf, r.hi))

    def _clamp(self, a: float, b: float) -> "Interval":
        """Intersect with ``[a, b]``, a range the function is known to lie in."""
        return Interval(np.maximum(self.lo, a), np.minimum(self.hi, b))

    def exp(self):
        """``exp``: increasing; ``> 0``."""
        return self._increasing(np.exp)._clamp(0.0, np.inf)

    def log(self):
        """``log``: increasing on ``x > 0`` (``log 0 = -inf``)."""
        return self._increasing(np.log, 0.0, open_lo=True)

    f_exp = exp
    f_log = log

    def f_sqrt(self):
        """``sqrt``: increasing on ``x >= 0``."""
        return self._increasing(np.sqrt, 0.0)._clamp(0.0, np.inf)

    def f_tanh(self):
        """``tanh``: increasing, in ``[-1, 1]``."""
        return self._increasing(np.tanh)._clamp(-1.0, 1.0)

    def f_sinh(self):
        """``sinh``: increasing."""
        return self._increasing(np.sinh)

    def f_atan(self):
        """``atan``: increasing, in ``[-pi/2, pi/2]`` (bounded by :data:`HALF_PI_UP`)."""
        return self._increasing(np.arctan)._clamp(-HALF_PI_UP, HALF_PI_UP)

    def f_asin(self):
        """``asin``: increasing on ``[-1, 1]``."""
        return self._increasing(np.arcsin, -1.0, 1.0)._clamp(-HALF_PI_UP, HALF_PI_UP)

    def f_acos(self):
        """``acos``: *decreasing* on ``[-1, 1]``: ``[acos(hi), acos(lo)]`` rounded outward."""
        return self._decreasing(np.arccos, -1.0, 1.0)._clamp(0.0, PI_UP)

    def f_cosh(self):
        """``cosh``: even, increasing in ``|x|``; ``>= 1``."""
        return self.f_abs()._increasing(np.cosh)._clamp(1.0, np.inf)

    # ------------------------------------------------------------ exact piecewise functions

    def f_sign(self):
        """``sign``: non-decreasing, exact."""
        return Interval(np.sign(self.lo), np.sign(self.hi))

    def f_abs(self):
        """``|x|``: exact."""
        lo, hi = self._ends()
        contains0 = (lo <= 0) & (hi >= 0)
        a, b = np.abs(lo), np.abs(hi)
        return Interval(np.where(contains0, 0.0, np.minimum(a, b)), np.maximum(a, b))

    def f_min(self, o):
        """``min(x, y)``: exact."""
        o = _as_interval(o)
        return Interval(np.minimum(self.lo, o.lo), np.minimum(self.hi, o.hi))

    def f_max(self, o):
        """``max(x, y)``: exact."""
        o = _as_interval(o)
        return Interval(np.maximum(self.lo, o.lo), np.maximum(self.hi, o.hi))

    def f_heaviside(self, h0: float = 0.5) -> "Interval":
        """Range of the step ``H(x)`` (0 for x < 0, ``h0`` at 0, 1 for x > 0).

        Exact (no rounding involved): the hull of the values the interval
        reaches among ``{0, h0, 1}``.
        """
        lo, hi = self._ends()
        neg, zero, pos = lo < 0.0, (lo <= 0.0) & (hi >= 0.0), hi > 0.0
        inf = np.inf
        rlo = np.minimum(np.minimum(np.where(neg, 0.0, inf), np.where(zero, h0, inf)), np.where(pos, 1.0, inf))
        rhi = np.maximum(np.maximum(np.where(neg, 0.0, -inf), np.where(zero, h0, -inf)), np.where(pos, 1.0, -inf))
        return Interval(rlo, rhi)

    # ------------------------------------------------------------ periodic functions

    def _periodic(self, fn, max_shift: float, min_shift: float) -> "Interval":
        """``cos``-like: monotone between extrema at ``pi (shift + 2 k)``."""
        lo, hi = self._ends()
        tlo, thi = _phase(lo, hi)
        has_max = _may_hit(tlo, thi, max_shift, 2.0)
        has_min = _may_hit(tlo, thi, min_shift, 2.0)
        with np.errstate(all="ignore"):
            a, b = fn(lo), fn(hi)
            r = self._out_libm(np.minimum(a, b), np.maximum(a, b))
        rlo = np.where(has_min, -1.0, np.maximum(r.lo, -1.0))
        rhi = np.where(has_max, 1.0, np.minimum(r.hi, 1.0))
        return Interval(rlo, rhi)

    def f_cos(self):
        """``cos``: maxima at ``2 k pi``, minima at ``(2 k + 1) pi`` (detected conservatively)."""
        return self._periodic(np.cos, 0.0, 1.0)

    def f_sin(self):
        """``sin``: maxima at ``pi/2 + 2 k pi``, minima at ``-pi/2 + 2 k pi``."""
        return self._periodic(np.sin, 0.5, -0.5)

    def tan_may_have_pole(self) -> np.ndarray:
        """Where ``[lo, hi]`` may contain a pole ``pi/2 + k pi`` of ``tan`` (conservative)."""
        lo, hi = self._ends()
        tlo, thi = _phase(lo, hi)
        return _may_hit(tlo, thi, 0.5, 1.0)

    def f_tan(self):
        """``tan``: increasing between its poles; ``[-inf, inf]`` where a pole may be inside or at an end."""
        pole = self.tan_may_have_pole()
        r = self._increasing(np.tan)
        return Interval(np.where(pole, -np.inf, r.lo), np.where(pole, np.inf, r.hi))

    def f_atan2(self, o):
        """``atan2(y, x)`` with ``self = y`` and ``o = x``: the angle in ``[-pi, pi]``.

        Where the box meets the branch cut ``{y = 0, x <= 0}`` (the origin
        included) the enclosure is ``[-pi, pi]`` rounded outward.  Elsewhere
        the angle is continuous on the box and its extremes, the supporting
        rays from the origin, are at corners: the hull of the four corner
        values, widened by :data:`LIBM_STEPS`.
        """
        o = _as_interval(o)
        ylo, yhi, xlo, xhi = np.broadcast_arrays(self.lo, self.hi, o.lo, o.hi)
        cut = (ylo <= 0.0) & (yhi >= 0.0) & (xlo <= 0.0)
        with np.errstate(all="ignore"):
            c = np.stack([np.arctan2(ylo, xlo), np.arctan2(ylo, xhi), np.arctan2(yhi, xlo), np.arctan2(yhi, xhi)])
            r = self._out_libm(c.min(axis=0), c.max(axis=0))
        rlo = np.where(cut, -PI_UP, np.maximum(r.lo, -PI_UP))
        rhi = np.where(cut, PI_UP, np.minimum(r.hi, PI_UP))
        return Interval(rlo, rhi)

    def atan2_may_meet_cut(self, o) -> np.ndarray:
        """Where the box ``y in self, x in o`` may meet the branch cut ``{y = 0, x <= 0}``."""
        o = _as_interval(o)
        ylo, yhi, xlo = np.broadcast_arrays(self.lo, self.hi, o.lo)
        return ~((ylo > 0.0) | (yhi < 0.0) | (xlo > 0.0))


def check_box(lo, hi, d: int, what: str = "entries") -> tuple[np.ndarray, np.ndarray]:
    """``lo``, ``hi`` as flat float arrays of ``d`` entries, finite, ``lo <= hi``; ValueError otherwise."""
    lo = np.asarray(lo, dtype=float).ravel()
    hi = np.asarray(hi, dtype=float).ravel()
    if lo.shape != (d,) or hi.shape != (d,):
        raise ValueError(f"lo and hi need {d} {what}, got {lo.size} and {hi.size}")
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))) or np.any(lo > hi):
        raise ValueError("need a finite box with lo <= hi")
    return lo, hi


def cell_counts(cells_per_dim, d: int) -> tuple[int, ...]:
    """Cells per axis from an int (every axis) or one count per axis; each at least 1."""
    if np.isscalar(cells_per_dim):
        counts = (int(cells_per_dim),) * d
    else:
        counts = tuple(int(c) for c in cells_per_dim)
        if len(counts) != d:
            raise ValueError(f"cells_per_dim has {len(counts)} entries for d = {d}")
    if min(counts, default=1) < 1:
        raise ValueError("cells_per_dim must be >= 1")
    return counts


def grid_cells(lo, hi, cells_per_dim) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper corners ``(n_cells, d)`` of a regular grid on ``[lo, hi]``.

    Cells are in C order (the last axis varies fastest); neighbouring cells
    share their faces exactly and the outer faces are ``lo`` and ``hi``
    exactly, so the cells cover the box.
    """
    lo = np.asarray(lo, dtype=float).ravel()
    hi = np.asarray(hi, dtype=float).ravel()
    counts = cell_counts(cells_per_dim, lo.size)
    edges = []
    for a, b, k in zip(lo, hi, counts):
        e = np.linspace(a, b, k + 1)
        e[0], e[-1] = a, b
        edges.append(e)
    lows = np.meshgrid(*[e[:-1] for e in edges], indexing="ij")
    highs = np.meshgrid(*[e[1:] for e in edges], indexing="ij")
    return (
        np.stack([g.ravel() for g in lows], axis=1),
        np.stack([g.ravel() for g in highs], axis=1),
    )
