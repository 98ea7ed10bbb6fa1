"""Outward-rounded interval enclosures of sympy expressions over boxes.

:func:`interval_eval` evaluates a sympy expression on many boxes at once
(:class:`~certificates.interval_arithmetic.Interval` arrays); every operation
rounds outward, so the true range of the expression over each box lies in
its enclosure wherever the expression is real.  Used by the nonlinear
certificates (:mod:`certificates.nonlinear`, :mod:`certificates.nonlinear_design`,
:mod:`certificates.nonlinear_constants`).
"""

from __future__ import annotations

import math
from fractions import Fraction
from typing import Callable, Mapping, Sequence

import numpy as np
import sympy as sp

from .interval_arithmetic import Interval

__all__ = ["interval_eval", "interval_matrix"]

def _widen(v: float, ulps: int) -> Interval:
    lo = hi = v
    for _ in range(ulps):
        lo, hi = math.nextafter(lo, -math.inf), math.nextafter(hi, math.inf)
    return Interval(lo, hi)


def _number(e: sp.Expr) -> Interval:
    """Enclosure of a sympy number (exact when the double is exact)."""
    if e.is_Integer or e.is_Rational or e.is_Float:
        exact = sp.Rational(e)  # exact value (a Float is a binary mpf)
        try:
            v = float(e)
        except OverflowError:
            v = math.inf if exact > 0 else -math.inf
        if math.isinf(v):
            return Interval(-math.inf, v) if v < 0 else Interval(v, math.inf)
        if Fraction(v) == Fraction(int(exact.p), int(exact.q)):
            return Interval(v, v)
        return _widen(v, 1)  # float() rounds to nearest: within one ulp
    if e.is_NumberSymbol:  # pi, E, GoldenRatio, ...
        return _widen(float(e), 2)
    raise ValueError(f"interval_eval: unsupported number {e!r}")


def _check_domain(arg: Interval, ok_below: float, name: str, e) -> None:
    if np.any(np.asarray(arg.hi) < ok_below):
        raise ValueError(
            f"interval_eval: {name} is not real on part of the box (argument < {ok_below:g}) in {e}"
        )


def _real_power(base: Interval, p: float, exact: bool, e) -> Interval:
    """``base ** p`` for a non-integer real exponent (base >= 0)."""
    _check_domain(base, 0.0, "a non-integer power", e)
    if p == 0.5 and exact:
        return base.f_sqrt()
    if p == -0.5 and exact:
        return Interval.point(1.0) / base.f_sqrt()
    if exact:
        return base.power(p)
    # x ** r is monotone in r for fixed x >= 0: bracket the true exponent.
    a = base.power(math.nextafter(p, -math.inf))
    b = base.power(math.nextafter(p, math.inf))
    return Interval(np.minimum(a.lo, b.lo), np.maximum(a.hi, b.hi))


def _pow(e: sp.Pow, ev) -> Interval:
    base, ex = e.args
    if ex.is_Integer:
        return ev(base).power(int(ex))
    if ex.is_Rational or ex.is_Float:
        p = float(ex)
        exact = Fraction(p) == Fraction(int(sp.Rational(ex).p), int(sp.Rational(ex).q))
        if exact and p.is_integer():
            return ev(base).power(int(p))
        return _real_power(ev(base), p, exact, e)
    if ex.is_number and not ex.has(sp.I):
        r = ev(ex)  # e.g. x ** pi: bracket the exponent by its enclosure
        b = ev(base)
        lo_p, hi_p = float(np.min(r.lo)), float(np.max(r.hi))
        a = _real_power(b, lo_p, False, e)
        c = _real_power(b, hi_p, False, e)
        return Interval(np.minimum(a.lo, c.lo), np.maximum(a.hi, c.hi))
    # Symbolic exponent: b ** y = exp(y log b), b > 0.
    b = ev(base)
    _check_domain(b, 0.0, "a power with a symbolic exponent", e)
    return (ev(ex) * b.log()).exp()


def _unary(method: str, domain: tuple[float, float] | None = None):
    def run(e, ev):
        if len(e.args) != 1:
            raise ValueError(f"interval_eval: {type(e).__name__} with {len(e.args)} arguments in {e}")
        arg = ev(e.args[0])
        if domain is not None:
            lo_d, hi_d = domain
            if np.any(np.asarray(arg.hi) < lo_d) or np.any(np.asarray(arg.lo) > hi_d):
                raise ValueError(f"interval_eval: {type(e).__name__} is not real on part of the box in {e}")
        return getattr(arg, method)()

    return run


def _log(e, ev):
    if len(e.args) != 1:
        raise ValueError(f"interval_eval: log with a base argument in {e}")
    arg = ev(e.args[0])
    _check_domain(arg, 0.0, "log", e)
    return arg.log()


def _fold(method: str):
    def run(e, ev):
        vals = [ev(a) for a in e.args]
        out = vals[0]
        for v in vals[1:]:
            out = getattr(out, method)(v)
        return out

    return run


def _add(e, ev):
    vals = [ev(a) for a in e.args]
    out = vals[0]
    for v in vals[1:]:
        out = out + v
    return out


def _mul(e, ev):
    vals = [ev(a) for a in e.args]
    out = vals[0]
    for v in vals[1:]:
        out = out * v
    return out


def _heaviside(e, ev):
    arg = ev(e.args[0])
    h0 = e.args[1] if len(e.args) > 1 else sp.Rational(1, 2)
    if not (h0.is_real and h0.is_number) or h0 is sp.nan:
        raise ValueError(f"interval_eval: Heaviside with value {h0} at 0 in {e}")
    return arg.f_heaviside(float(h0))


_HANDLERS: dict[type, Callable] = {
    sp.Add: _add,
    sp.Mul: _mul,
    sp.Pow: _pow,
    sp.sin: _unary("f_sin"),
    sp.cos: _unary("f_cos"),
    sp.tan: _unary("f_tan"),
    sp.exp: _unary("exp"),
    sp.log: _log,
    sp.tanh: _unary("f_tanh"),
    sp.sinh: _unary("f_sinh"),
    sp.cosh: _unary("f_cosh"),
    sp.atan: _unary("f_atan"),
    sp.asin: _unary("f_asin", (-1.0, 1.0)),
    sp.acos: _unary("f_acos", (-1.0, 1.0)),
    sp.Abs: _unary("f_abs"),
    sp.sign: _unary("f_sign"),
    sp.Min: _fold("f_min"),
    sp.Max: _fold("f_max"),
    sp.Heaviside: _heaviside,
}


class _Evaluator:
    """Recursive evaluation with a memo shared by the entries of a matrix."""

    def __init__(self, env: Mapping[sp.Symbol, Interval]) -> None:
        for k, v in env.items():
            if not isinstance(v, Interval):
                raise TypeError(f"interval_eval: env[{k}] is {type(v).__name__}, not Interval")
        self.env = env
        self.memo: dict[sp.Basic, Interval] = {}

    def __call__(self, e: sp.Basic) -> Interval:
        hit = self.memo.get(e)
        if hit is None:
            hit = self._eval(e)
            self.memo[e] = hit
        return hit

    def _eval(self, e: sp.Basic) -> Interval:
        if e.is_Symbol:
            try:
                return self.env[e]
            except KeyError:
                raise ValueError(f"interval_eval: no interval for symbol {e}") from None
        if e.is_Number or e.is_NumberSymbol:
            if e in (sp.nan, sp.zoo, sp.oo, sp.S.NegativeInfinity):
                raise ValueError(f"interval_eval: non-finite constant {e}")
            return _number(e)
        handler = _HANDLERS.get(e.func)
        if handler is None:
            name = getattr(e.func, "__name__", type(e).__name__)
            raise ValueError(f"interval_eval: unsupported function or expression {name!r} in {e}")
        return handler(e, self)


def interval_eval(expr, env: Mapping[sp.Symbol, Interval]) -> Interval:
    """Outward-rounded enclosure of ``expr`` over the boxes of ``env``.

    ``env`` maps each free symbol of ``expr`` to an :class:`Interval` (numpy
    arrays of any common broadcastable shape: one entry per cell); the result
    broadcasts with them (a constant gives a 0-d interval).  Supported: Add,
    Mul, Pow (integer exponents exactly; rational/real exponents on ``x >= 0``
    with the exponent bracketed when it is not a double; symbolic exponents as
    ``exp(y log x)``), numbers, ``pi``, ``E`` and the other number symbols,
    ``sin cos tan exp log sqrt tanh sinh cosh atan asin acos Abs sign Min Max
    Heaviside``.  Anything else raises ``ValueError`` naming it.

    Sound: for every point of every cell, the value of ``expr`` lies in the
    returned interval (if ``expr`` is real there).
    """
    expr = sp.sympify(expr)
    with np.errstate(all="ignore"):
        return _Evaluator(env)(expr)


def interval_matrix(
    mat: Sequence[Sequence[sp.Expr]], syms: Sequence[sp.Symbol], clo: np.ndarray, chi: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Enclosures of the entries of ``mat`` over cells: ``(n, r, c)`` arrays."""
    n = clo.shape[0]
    env = {s: Interval(clo[:, k], chi[:, k]) for k, s in enumerate(syms)}
    ev = _Evaluator(env)
    r, c = len(mat), len(mat[0]) if len(mat) else 0
    lo = np.empty((n, r, c))
    hi = np.empty((n, r, c))
    with np.errstate(all="ignore"):
        for i, row in enumerate(mat):
            for j, e in enumerate(row):
                iv = ev(e)
                lo[:, i, j] = np.broadcast_to(iv.lo, (n,))
                hi[:, i, j] = np.broadcast_to(iv.hi, (n,))
    return lo, hi
