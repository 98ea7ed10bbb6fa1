"""Outward-rounded interval enclosures of sympy expressions over boxes.

:func:`interval_eval` evaluates a sympy expression on many boxes at once
(:class:`~certificates.interval_arithmetic.Interval` arrays); every operation
rounds outward, so the true range of the expression over each box lies in
its enclosure wherever the expression is real.  The assumptions are those of
:mod:`certificates.interval_arithmetic`: IEEE binary64 with round to nearest,
numpy's elementary functions within ``LIBM_ULPS`` = 4 ulps.  Numbers enter
exactly when they are doubles and are otherwise bracketed by the neighbouring
doubles (rationals, floats of higher precision, ``pi``, ``E``, ...).

:func:`discontinuity_problems` proves on a grid of cells that expressions are
continuous on a box (no jump of ``sign``, ``Heaviside``, ``atan2``,
``floor``, ..., no pole, no argument outside a domain); sympy differentiates
``atan2`` and friends as smooth functions, so a Lipschitz bound from interval
Jacobians is only sound once that is proven.

Used by the nonlinear certificates (:mod:`certificates.nonlinear`,
:mod:`certificates.nonlinear_design`, :mod:`certificates.nonlinear_constants`).
"""

from __future__ import annotations

import math
from fractions import Fraction
from typing import Callable, Mapping, Sequence

import numpy as np
import sympy as sp

from .interval_arithmetic import Interval, check_box, grid_cells
from .rounding import float_down, float_up

__all__ = ["interval_eval", "interval_matrix", "discontinuity_problems"]

def _widen_pair(lo: float, hi: float, steps: int) -> Interval:
    for _ in range(steps):
        lo, hi = math.nextafter(lo, -math.inf), math.nextafter(hi, math.inf)
    return Interval(lo, hi)


def _finite_bracket(lo: float, hi: float) -> Interval:
    """``[lo, hi]`` around a finite number: an infinite end on the wrong side becomes the largest double."""
    big = float(np.finfo(float).max)
    return Interval(min(lo, big), max(hi, -big))


def _number(e: sp.Expr) -> Interval:
    """Enclosure of a sympy number: exact when it is a double, else the neighbouring doubles.

    Integers, rationals and floats (binary mpf numbers) have exact rational
    values, bracketed by :func:`certificates.rounding.float_down` /
    :func:`~certificates.rounding.float_up` (a value beyond the largest
    double gets an infinite end and the largest double as the other).  Number
    symbols (``pi``, ``E``, ``GoldenRatio``, ...) are evaluated by sympy to 40
    digits (error-controlled), bracketed with a relative margin of 1e-30 and
    widened by one more step, so that the double nearest to them (what numpy's
    ``math.pi``, ``math.e`` are) lies strictly inside as well.
    """
    if e.is_Integer or e.is_Rational or e.is_Float:
        q = sp.Rational(e)  # exact value (a Float is a binary mpf)
        exact = Fraction(int(q.p), int(q.q))
        return _finite_bracket(float_down(exact), float_up(exact))
    if e.is_NumberSymbol:  # pi, E, GoldenRatio, ...
        q = sp.Rational(e.evalf(40))
        exact = Fraction(int(q.p), int(q.q))
        margin = abs(exact) * Fraction(1, 10**30)
        # one more step each way: the nearest double (numpy's math.pi) lies strictly inside too
        lo, hi = float_down(exact - margin), float_up(exact + margin)
        return _widen_pair(lo, hi, 1)
    raise ValueError(f"interval_eval: unsupported number {e!r}")


def _check_domain(arg: Interval, ok_below: float, name: str, e) -> None:
    if np.any(np.asarray(arg.hi) < ok_below):
        raise ValueError(
            f"interval_eval: {name} is not real on part of the box (argument < {ok_below:g}) in {e}"
        )


def _real_power(base: Interval, p: float, exact: bool, e) -> Interval:
    """``base ** p`` as a real power (base >= 0), ``p`` a double; ``exact``: ``p`` is the exponent itself.

    Otherwise the true exponent lies within one ulp of ``p``: ``x ** r`` is
    monotone in ``r`` for fixed ``x >= 0``, so the hull of the powers at the
    two neighbouring doubles encloses it.
    """
    _check_domain(base, 0.0, "a non-integer power", e)
    if p == 0.5 and exact:
        return base.f_sqrt()
    if exact:
        return base.real_power(p)
    a = base.real_power(math.nextafter(p, -math.inf))
    b = base.real_power(math.nextafter(p, math.inf))
    return Interval(np.minimum(a.lo, b.lo), np.maximum(a.hi, b.hi))


def _pow(e: sp.Pow, ev) -> Interval:
    """Powers: integer exponents exactly (negative bases too), others as real powers or ``exp(y log x)``.

    * Integer (also a Float or a number that sympy proves integer): an
      integer power, with a pole at 0 for a negative one.
    * Rational, Float: a real power, defined for a base >= 0 (sympy's
      principal branch is not real for a negative base); the exponent is
      bracketed when it is not a double.
    * Another real number (``pi``, ``sqrt(2)``, ...): a real power with the
      exponent bracketed by its enclosure; refused (``ValueError``) when that
      enclosure contains an integer, sympy cannot decide and the base may be
      negative.
    * Symbolic: ``exp(y log x)``, defined for a base > 0.
    """
    base, ex = e.args
    if ex.is_Integer:
        return ev(base).power(float(int(ex)))
    if ex.is_Rational or ex.is_Float:
        q = sp.Rational(ex)
        exact_q = Fraction(int(q.p), int(q.q))
        p = float(exact_q) if abs(exact_q) < Fraction(2) ** 1000 else math.copysign(math.inf, exact_q)
        if not math.isfinite(p):
            raise ValueError(f"interval_eval: exponent too large for a double in {e}")
        exact = Fraction(p) == exact_q
        if exact_q.denominator == 1:
            if not exact:
                raise ValueError(f"interval_eval: integer exponent too large for a double in {e}")
            return ev(base).power(p)
        return _real_power(ev(base), p, exact, e)
    if ex.is_number and not ex.has(sp.I):
        b = ev(base)
        if ex.is_integer:
            n = int(round(ex.evalf(60)))  # an integer (sympy proves it): nearest to 60 digits
            if abs(n) >= 2**53:
                raise ValueError(f"interval_eval: integer exponent too large for a double in {e}")
            return b.power(float(n))
        r = ev(ex)  # e.g. x ** pi: bracket the exponent by its enclosure
        lo_p, hi_p = float(np.min(r.lo)), float(np.max(r.hi))
        if ex.is_integer is None and math.floor(hi_p) >= lo_p and np.any(np.asarray(b.lo) < 0.0):
            raise ValueError(f"interval_eval: cannot decide whether the exponent of {e} is an integer")
        a = _real_power(b, lo_p, False, e)
        c = _real_power(b, hi_p, False, e)
        return Interval(np.minimum(a.lo, c.lo), np.maximum(a.hi, c.hi))
    # Symbolic exponent: b ** y = exp(y log b), b > 0.
    b = ev(base)
    _check_domain(b, 0.0, "a power with a symbolic exponent", e)
    return b.f_pow(ev(ex))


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


def _atan2(e, ev):
    y, x = e.args
    return ev(y).f_atan2(ev(x))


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
    sp.atan2: _atan2,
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
    ``sin cos tan exp log sqrt tanh sinh cosh atan asin acos atan2 Abs sign
    Min Max Heaviside``.  Anything else raises ``ValueError`` naming it.

    Sound: for every point of every cell, the value of ``expr`` lies in the
    returned interval (if ``expr`` is real there), assuming IEEE binary64,
    round to nearest and numpy's elementary functions within 4 ulps (see
    :mod:`certificates.interval_arithmetic`).  ``atan2`` is enclosed by
    ``[-pi, pi]`` (rounded outward) on boxes that meet its branch cut
    ``{y = 0, x <= 0}``; its jump there is not visible to sympy's derivative:
    see :func:`discontinuity_problems`.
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


# --------------------------------------------------------------------------- continuity

#: At most this many cells in the grid of :func:`discontinuity_problems` (64 x 64 in 2-D).
MAX_CHECK_CELLS = 4096

#: Continuous wherever their arguments are (no domain to check).
_CONTINUOUS = (sp.Add, sp.Mul, sp.sin, sp.cos, sp.exp, sp.tanh, sp.sinh, sp.cosh, sp.atan, sp.Abs, sp.Min, sp.Max)


def _flatten(exprs) -> list[sp.Basic]:
    if isinstance(exprs, sp.MatrixBase):
        return [sp.sympify(v) for v in exprs]
    if isinstance(exprs, (list, tuple)):
        out: list[sp.Basic] = []
        for v in exprs:
            out.extend(_flatten(v))
        return out
    return [sp.sympify(exprs)]


def _default_cells(d: int) -> int:
    k = 1
    while (k + 1) ** d <= MAX_CHECK_CELLS:
        k += 1
    return k


def _pow_problem(e: sp.Pow, ev) -> str | None:
    base, ex = e.args
    b = ev(base)
    if ex.is_Integer or (ex.is_number and ex.is_integer):
        if ex.is_negative and np.any((b.lo <= 0.0) & (b.hi >= 0.0)):
            return f"{e}: a negative power has a pole at 0, and the base may be 0 on X"
        return None
    if ex.is_number and not ex.has(sp.I):
        r = ev(ex)
        lo_p, hi_p = float(np.min(r.lo)), float(np.max(r.hi))
        if ex.is_integer is None and math.floor(hi_p) >= lo_p:
            if np.any(b.lo <= 0.0):
                return f"{e}: cannot decide whether the exponent is an integer, and the base may be <= 0 on X"
            return None
        if hi_p > 0 and np.any(b.lo < 0.0):
            return f"{e}: a non-integer power needs a base >= 0, and the base may be < 0 on X"
        if lo_p < 0 and np.any(b.lo <= 0.0):
            return f"{e}: a negative non-integer power needs a base > 0, and the base may be <= 0 on X"
        return None
    if np.any(b.lo <= 0.0):
        return f"{e}: a symbolic exponent means exp(y log x), defined for a base > 0, and the base may be <= 0 on X"
    return None


_ANALYSED = _CONTINUOUS + (
    sp.Pow, sp.sign, sp.Heaviside, sp.atan2, sp.floor, sp.ceiling, sp.frac, sp.log, sp.asin, sp.acos, sp.tan,
)


def _analysed(e: sp.Basic) -> bool:
    return isinstance(e, _ANALYSED) and not (isinstance(e, sp.log) and len(e.args) != 1)


def _node_problem(e: sp.Basic, ev) -> str | None:
    """Why ``e`` may fail to be continuous (and real) on the cells; ``None`` when proven."""
    if e.is_Symbol:
        return None
    if e.is_Number or e.is_NumberSymbol:
        if e in (sp.nan, sp.zoo, sp.oo, sp.S.NegativeInfinity):
            return f"{e}: a non-finite constant"
        return None
    if isinstance(e, _CONTINUOUS):
        return None
    if isinstance(e, sp.Pow):
        return _pow_problem(e, ev)
    if isinstance(e, (sp.sign, sp.Heaviside)):
        a = ev(e.args[0])
        if np.any((a.lo <= 0.0) & (a.hi >= 0.0)):
            return f"{e}: jumps at 0, and its argument may be 0 on X"
        return None
    if isinstance(e, sp.atan2):
        y, x = (ev(a) for a in e.args)
        if np.any(y.atan2_may_meet_cut(x)):
            return f"{e}: its branch cut (y = 0, x <= 0) may meet X, where it jumps by 2 pi"
        return None
    if isinstance(e, (sp.floor, sp.ceiling, sp.frac)):
        a = ev(e.args[0])
        # continuous on a cell when no integer lies in its argument's enclosure
        with np.errstate(invalid="ignore"):
            hit = ~(np.isfinite(a.lo) & np.isfinite(a.hi)) | (np.ceil(a.lo) <= a.hi)
        if np.any(hit):
            return f"{e}: jumps at the integers, and its argument may reach one on X"
        return None
    if isinstance(e, sp.log):
        if len(e.args) != 1:
            return f"{e}: log with a base is not analysed"
        if np.any(ev(e.args[0]).lo <= 0.0):
            return f"{e}: the argument may be <= 0 on X"
        return None
    if isinstance(e, (sp.asin, sp.acos)):
        a = ev(e.args[0])
        if np.any((a.lo < -1.0) | (a.hi > 1.0)):
            return f"{e}: the argument may leave [-1, 1] on X"
        return None
    if isinstance(e, sp.tan):
        if np.any(ev(e.args[0]).tan_may_have_pole()):
            return f"{e}: the argument may reach a pole pi/2 + k pi on X"
        return None
    if isinstance(e, sp.Piecewise):
        return f"{e}: a Piecewise expression may be discontinuous (not analysed)"
    name = getattr(e.func, "__name__", type(e).__name__)
    return f"{e}: {name} is not known to be continuous (not analysed)"


def discontinuity_problems(
    exprs,
    symbols: Sequence[sp.Symbol],
    lo,
    hi,
    cells_per_dim: int | Sequence[int] | None = None,
) -> list[str]:
    """What is not proven about the continuity of ``exprs`` on the box ``X = [lo, hi]``; empty = proven.

    ``exprs`` is one sympy expression, a (nested) list of them or a Matrix,
    in ``symbols`` (the order of ``lo`` and ``hi``).  On a regular grid of
    cells of ``X`` (:func:`~certificates.interval_arithmetic.grid_cells`; by
    default the largest equal count per axis with at most
    :data:`MAX_CHECK_CELLS` cells) every sub-expression is enclosed with
    :func:`interval_eval`, and on every cell:

    * ``sign(a)``, ``Heaviside(a)``: the enclosure of ``a`` excludes 0;
    * ``atan2(y, x)``: that of ``y`` excludes 0 or that of ``x`` is > 0 (the
      branch cut ``{y = 0, x <= 0}`` is not met);
    * ``floor``, ``ceiling``, ``frac``: the argument's enclosure holds no
      integer;
    * no pole or domain edge: no negative integer power of a base that may be
      0, no non-integer power of a base that may be < 0 (<= 0 for a negative
      exponent), no symbolic exponent of a base that may be <= 0, ``log``
      arguments > 0, ``asin``/``acos`` arguments in ``[-1, 1]``, no ``tan``
      pole.

    Add, Mul, sin, cos, exp, tanh, sinh, cosh, atan, Abs, Min and Max are
    continuous.  ``Piecewise`` and every other function are reported as not
    analysed (unproven), as is a sub-expression that cannot be enclosed.
    Continuity on each closed cell gives continuity on ``X``.  Enclosures
    overestimate, so a problem reads "may".

    Returns
    -------
    One message per offending sub-expression, in the order met.
    """
    symbols = list(symbols)
    lo, hi = check_box(lo, hi, len(symbols), "entries (one per symbol)")
    counts = _default_cells(len(symbols)) if cells_per_dim is None else cells_per_dim
    if symbols:
        clo, chi = grid_cells(lo, hi, counts)
    else:
        clo, chi = np.zeros((1, 0)), np.zeros((1, 0))
    ev = _Evaluator({s: Interval(clo[:, k], chi[:, k]) for k, s in enumerate(symbols)})
    problems: dict[str, None] = {}
    seen: set[sp.Basic] = set()
    with np.errstate(all="ignore"):
        for expr in _flatten(exprs):
            free = expr.free_symbols - set(symbols)
            if free:
                problems.setdefault(f"{expr}: symbols without a box: {sorted(map(str, free))}", None)
                continue
            stack = [expr]
            while stack:
                e = stack.pop()
                if e in seen:
                    continue
                seen.add(e)
                try:
                    msg = _node_problem(e, ev)
                except ValueError as exc:
                    msg = f"{e}: could not be enclosed ({exc})"
                if msg is not None:
                    problems.setdefault(msg, None)
                if _analysed(e):  # the inside of an unanalysed function is not looked at
                    stack.extend(reversed(e.args))
    return list(problems)
