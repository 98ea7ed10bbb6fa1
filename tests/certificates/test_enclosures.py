"""Enclosure fuzzing: every interval path against 50-digit mpmath values.

For every operator and function the expression whitelist admits, and for
every activation of the feature network, random boxes (negative bases,
zero-crossing boxes, 0 or a pole at an end, points, magnitudes from 1e-300 to
1e150) are enclosed by the code under test, and the enclosure must contain
the value of the same formula evaluated independently with mpmath at 50
digits at sample points of the box (ends, midpoint, random points), wherever
that value is real.  The three interval paths are tested:
``Interval`` methods directly, ``StateFunction.interval`` (config expressions)
and ``interval_eval`` (sympy).  Then targeted regressions for the bugs of
issue #10 and the classification of discontinuous and partial functions.

A folded constant exponent (``x**(1/3)``, ``x**(pi/4)``) is, by definition of
the expression language, the double that numpy computes for it (here: Python
float arithmetic, ``1/3``, ``math.pi/4``); mpmath raises the base to that
double.  In sympy expressions ``Rational(1, 3)`` and ``pi/4`` are exact.
"""

from __future__ import annotations

import math

import mpmath as mp
import numpy as np
import pytest
import sympy as sp
from hypothesis import HealthCheck, given, settings, strategies as st

from certificates.interval import propagate_box
from certificates.interval_arithmetic import HALF_PI_UP, PI_UP, Interval
from certificates.symbolic_interval import discontinuity_problems, interval_eval
from controller.network import ACTIVATIONS, LEAKY_SLOPE
from deepmpc_verify.expressions import (
    FUNCTION_CLASSES,
    FUNCTIONS,
    Const,
    expression_problems,
    parse,
    state_function,
)

DPS = 50
SETTINGS = settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])

# --------------------------------------------------------------------------- mpmath reference


def real_value(fn, *xs, finite: bool = True):
    """``fn`` at the doubles ``xs`` in 50-digit mpmath; ``None`` where it is not real and finite (``finite=False``:
    where it is not real; infinite values are kept and an overflow is not caught)."""
    errors = (ZeroDivisionError, ValueError, OverflowError) if finite else (ZeroDivisionError, ValueError)
    with mp.workdps(DPS):
        try:
            v = fn(*[mp.mpf(float(x)) for x in xs])
        except errors:
            return None
        if v is None:
            return None
        if isinstance(v, mp.mpc):
            if v.imag != 0:
                return None
            v = v.real
        v = mp.mpf(v)
        if mp.isnan(v) or (finite and not mp.isfinite(v)):
            return None
        return v


def contains(lo, hi, v) -> bool:
    with mp.workdps(DPS):
        return mp.mpf(float(lo)) <= v <= mp.mpf(float(hi))


def mp_sign(v):
    return mp.mpf(0) if v == 0 else mp.mpf(1 if v > 0 else -1)


def mp_pow(x, p):
    """Real ``x ** p`` for a real exponent: integer powers of any base, others of ``x >= 0``."""
    if p == int(p):
        if x == 0 and p < 0:
            return None
        return x ** int(p)
    if x < 0:
        return None
    if x == 0:
        return mp.mpf(0) if p > 0 else None
    return mp.power(x, p)


def mp_varpow(x, y):
    """``x ** y`` with a variable exponent: ``exp(y log x)``, ``x > 0`` only."""
    return mp.exp(y * mp.log(x)) if x > 0 else None


def mp_atan2(y, x):
    if x == 0 and y == 0:
        return None  # undefined at the origin (numpy says 0; the enclosure is [-pi, pi] there anyway)
    return mp.atan2(y, x)


def mp_heaviside(x):
    return mp.mpf(0) if x < 0 else (mp.mpf(1) if x > 0 else mp.mpf(0.5))


# --------------------------------------------------------------------------- boxes

SPECIALS = [
    0.0, -0.0, 1.0, -1.0, 0.5, -0.5, 2.0,
    math.pi / 2, -math.pi / 2, math.pi, -math.pi, 3 * math.pi / 2, 2 * math.pi, 5 * math.pi / 2,
    math.nextafter(math.pi / 2, math.inf), 70.68583470577035, 70.68583470577036,
    1e-300, -1e-300, 5e-324, 1e150, -1e150, 709.78, -745.0, 1e8 * math.pi,
]

_width = st.one_of(st.just(0.0), st.floats(0.0, 1e-12), st.floats(0.0, 1.0), st.floats(0.0, 8.0))


@st.composite
def interval_ends(draw):
    kind = draw(st.sampled_from(["moderate", "point", "special_end", "tiny", "huge", "cross0", "zero_end"]))
    if kind == "moderate":
        c, w = draw(st.floats(-10.0, 10.0)), draw(_width)
        lo, hi = c, c + w
    elif kind == "point":
        lo = hi = draw(st.one_of(st.floats(-10.0, 10.0), st.floats(-1e150, 1e150), st.sampled_from(SPECIALS)))
    elif kind == "special_end":
        s, w = draw(st.sampled_from(SPECIALS)), draw(_width)
        lo, hi = (s, s + w) if draw(st.booleans()) else (s - w, s)
    elif kind == "tiny":
        lo, hi = draw(st.floats(-1e-290, 1e-290)), draw(st.floats(-1e-290, 1e-290))
    elif kind == "huge":
        sign = draw(st.sampled_from([-1.0, 1.0]))
        lo, hi = sign * draw(st.floats(1e140, 1e150)), sign * draw(st.floats(1e140, 1e150))
    elif kind == "cross0":
        lo, hi = -draw(st.floats(1e-300, 8.0)), draw(st.floats(1e-300, 8.0))
    else:  # zero_end
        w = draw(st.one_of(st.floats(1e-300, 1e-290), st.floats(0.0, 8.0)))
        zero = draw(st.sampled_from([0.0, -0.0]))
        lo, hi = (zero, w) if draw(st.booleans()) else (-w, zero)
    return (min(lo, hi), max(lo, hi))


def samples(lo: float, hi: float, fractions) -> list[float]:
    """Ends, midpoint and points at the given fractions of ``[lo, hi]``."""
    pts = [lo, hi, min(max(0.5 * lo + 0.5 * hi, lo), hi)]
    for t in fractions:
        pts.append(min(max(lo + t * (hi - lo), lo), hi))
    return pts


_boxes = st.lists(interval_ends(), min_size=1, max_size=5)
_fractions = st.lists(st.floats(0.0, 1.0), min_size=2, max_size=2)


def _ends(boxes):
    return np.array([b[0] for b in boxes]), np.array([b[1] for b in boxes])


def _check_unary(iv: Interval, boxes, fractions, fn, what):
    lo_out = np.broadcast_to(iv.lo, (len(boxes),))
    hi_out = np.broadcast_to(iv.hi, (len(boxes),))
    for k, (lo, hi) in enumerate(boxes):
        assert lo_out[k] <= hi_out[k] or not np.isfinite(lo_out[k] - hi_out[k]), (what, lo, hi)
        for x in samples(lo, hi, fractions):
            v = real_value(fn, x)
            if v is not None:
                assert contains(lo_out[k], hi_out[k], v), f"{what} on [{lo!r}, {hi!r}] at {x!r}: {v} not in [{lo_out[k]!r}, {hi_out[k]!r}]"


def _check_binary(iv: Interval, boxes_a, boxes_b, fractions, fn, what):
    n = len(boxes_a)
    lo_out = np.broadcast_to(iv.lo, (n,))
    hi_out = np.broadcast_to(iv.hi, (n,))
    for k in range(n):
        (alo, ahi), (blo, bhi) = boxes_a[k], boxes_b[k]
        pa, pb = samples(alo, ahi, fractions), samples(blo, bhi, fractions[::-1])
        pts = [(x, y) for x in (alo, ahi) for y in (blo, bhi)] + list(zip(pa[2:], pb[2:]))
        for x, y in pts:
            v = real_value(fn, x, y)
            if v is not None:
                assert contains(lo_out[k], hi_out[k], v), (
                    f"{what} on a [{alo!r}, {ahi!r}], b [{blo!r}, {bhi!r}] at {(x, y)}: {v} not in [{lo_out[k]!r}, {hi_out[k]!r}]"
                )


# --------------------------------------------------------------------------- path 1: Interval methods

THIRD, PI4 = 1 / 3, math.pi / 4

UNARY_METHODS = {
    "neg": (lambda iv: -iv, lambda x: -x),
    "exp": (Interval.exp, mp.exp),
    "log": (Interval.log, lambda x: mp.log(x) if x > 0 else None),
    "sqrt": (Interval.f_sqrt, lambda x: mp.sqrt(x) if x >= 0 else None),
    "tanh": (Interval.f_tanh, mp.tanh),
    "sinh": (Interval.f_sinh, mp.sinh),
    "cosh": (Interval.f_cosh, mp.cosh),
    "atan": (Interval.f_atan, mp.atan),
    "asin": (Interval.f_asin, lambda x: mp.asin(x) if -1 <= x <= 1 else None),
    "acos": (Interval.f_acos, lambda x: mp.acos(x) if -1 <= x <= 1 else None),
    "sin": (Interval.f_sin, mp.sin),
    "cos": (Interval.f_cos, mp.cos),
    "tan": (Interval.f_tan, mp.tan),
    "abs": (Interval.f_abs, abs),
    "sign": (Interval.f_sign, mp_sign),
    "heaviside": (Interval.f_heaviside, mp_heaviside),
}
for _p in (0, 1, 2, 3, 4, 5, -1, -2, -3, -4, 0.5, THIRD, PI4, -0.5, 2.5, -1.5):
    UNARY_METHODS[f"power({_p!r})"] = (lambda iv, p=_p: iv.power(p), lambda x, p=_p: mp_pow(x, mp.mpf(p)))
for _p in (3.0, 2.0, -2.0, 0.5):
    UNARY_METHODS[f"real_power({_p!r})"] = (
        lambda iv, p=_p: iv.real_power(p),
        lambda x, p=_p: (mp.power(x, p) if x > 0 else (mp.mpf(0) if x == 0 and p > 0 else None)),
    )

BINARY_METHODS = {
    "+": (lambda a, b: a + b, lambda x, y: x + y),
    "-": (lambda a, b: a - b, lambda x, y: x - y),
    "*": (lambda a, b: a * b, lambda x, y: x * y),
    "/": (lambda a, b: a / b, lambda x, y: x / y),
    "min": (Interval.f_min, min),
    "max": (Interval.f_max, max),
    "atan2": (Interval.f_atan2, mp_atan2),
    "pow": (Interval.f_pow, mp_varpow),
}


@pytest.mark.parametrize("name", sorted(UNARY_METHODS))
@SETTINGS
@given(boxes=_boxes, fractions=_fractions)
def test_interval_unary_methods(name, boxes, fractions):
    method, fn = UNARY_METHODS[name]
    lo, hi = _ends(boxes)
    with np.errstate(all="ignore"):
        iv = method(Interval(lo, hi))
    _check_unary(iv, boxes, fractions, fn, name)


@pytest.mark.parametrize("name", sorted(BINARY_METHODS))
@SETTINGS
@given(boxes_a=_boxes, boxes_b=_boxes, fractions=_fractions)
def test_interval_binary_methods(name, boxes_a, boxes_b, fractions):
    method, fn = BINARY_METHODS[name]
    n = min(len(boxes_a), len(boxes_b))
    boxes_a, boxes_b = boxes_a[:n], boxes_b[:n]
    (alo, ahi), (blo, bhi) = _ends(boxes_a), _ends(boxes_b)
    with np.errstate(all="ignore"):
        iv = method(Interval(alo, ahi), Interval(blo, bhi))
    _check_binary(iv, boxes_a, boxes_b, fractions, fn, name)


# --------------------------------------------------------------------------- path 2: config expressions

_F1 = {
    "sin": mp.sin, "cos": mp.cos, "tan": mp.tan, "exp": mp.exp,
    "log": lambda x: mp.log(x) if x > 0 else None,
    "sqrt": lambda x: mp.sqrt(x) if x >= 0 else None,
    "abs": abs, "tanh": mp.tanh, "sinh": mp.sinh, "cosh": mp.cosh, "atan": mp.atan,
    "asin": lambda x: mp.asin(x) if -1 <= x <= 1 else None,
    "acos": lambda x: mp.acos(x) if -1 <= x <= 1 else None,
    "sign": mp_sign,
}
_F2 = {"min": min, "max": max, "atan2": mp_atan2}

EXPRESSIONS = {
    "a + b": lambda a, b: a + b,
    "a - b": lambda a, b: a - b,
    "a * b": lambda a, b: a * b,
    "a / b": lambda a, b: a / b,
    "a**3": lambda a, b: a**3,
    "a**2": lambda a, b: a**2,
    "a**0": lambda a, b: mp.mpf(1),
    "a**-3": lambda a, b: a**-3 if a != 0 else None,
    "a**(-2)": lambda a, b: a**-2 if a != 0 else None,
    "a**(1+2)": lambda a, b: a**3,
    "(a-1)**(1+2)": lambda a, b: (a - 1) ** 3,
    "a**(1/3)": lambda a, b: mp_pow(a, mp.mpf(THIRD)),
    "a**0.5": lambda a, b: mp_pow(a, mp.mpf(0.5)),
    "a**(pi/4)": lambda a, b: mp_pow(a, mp.mpf(PI4)),
    "a**(-1/3)": lambda a, b: mp_pow(a, mp.mpf(-1 / 3)),
    "a**b": mp_varpow,
    "2**a": lambda a, b: mp.power(2, a),
    "pi*a - e": lambda a, b: mp.pi * a - mp.e,
    "0.004*(a - 1)**(1+2)": lambda a, b: mp.mpf(0.004) * (a - 1) ** 3,
    "b + 0.01*(atan2(b, -1 - a**2) - pi)": lambda a, b: b + mp.mpf(0.01) * (mp.atan2(b, -1 - a**2) - mp.pi),
}
for _name in FUNCTIONS:
    if FUNCTIONS[_name] == 1:
        EXPRESSIONS[f"{_name}(a)"] = lambda a, b, f=_F1[_name]: f(a)
    else:
        EXPRESSIONS[f"{_name}(a, b)"] = lambda a, b, f=_F2[_name]: f(a, b)


def test_every_whitelisted_function_is_fuzzed():
    assert set(_F1) | set(_F2) == set(FUNCTIONS)


@pytest.mark.parametrize("text", sorted(EXPRESSIONS))
@SETTINGS
@given(boxes_a=_boxes, boxes_b=_boxes, fractions=_fractions)
def test_state_function_interval(text, boxes_a, boxes_b, fractions):
    f = state_function(text, ["a", "b"])
    n = min(len(boxes_a), len(boxes_b))
    boxes_a, boxes_b = boxes_a[:n], boxes_b[:n]
    (alo, ahi), (blo, bhi) = _ends(boxes_a), _ends(boxes_b)
    iv = f.interval(np.stack([alo, blo], axis=1), np.stack([ahi, bhi], axis=1))
    _check_binary(iv, boxes_a, boxes_b, fractions, EXPRESSIONS[text], text)


# --------------------------------------------------------------------------- path 3: sympy

x, y = sp.symbols("x y")

SYMPY_EXPRESSIONS = {
    "x + y": (x + y, lambda a, b: a + b),
    "x - y": (x - y, lambda a, b: a - b),
    "x*y": (x * y, lambda a, b: a * b),
    "x/y": (x / y, lambda a, b: a / b),
    "x**3": (x**3, lambda a, b: a**3),
    "x**-3": (x**-3, lambda a, b: a**-3 if a != 0 else None),
    "x**-2": (x**-2, lambda a, b: a**-2 if a != 0 else None),
    "(x - 1)**3": ((x - 1) ** 3, lambda a, b: (a - 1) ** 3),
    "x**(1/3)": (x ** sp.Rational(1, 3), lambda a, b: mp_pow(a, mp.mpf(1) / 3)),
    "x**(-3/2)": (x ** sp.Rational(-3, 2), lambda a, b: mp_pow(a, mp.mpf(-3) / 2)),
    "x**Float(0.5)": (x ** sp.Float(0.5), lambda a, b: mp_pow(a, mp.mpf(0.5))),
    "x**Float(2.5)": (x ** sp.Float(2.5), lambda a, b: mp_pow(a, mp.mpf(2.5))),
    "x**Float(3.0)": (x ** sp.Float(3.0), lambda a, b: a**3),
    "x**0.1 (30 digits)": (x ** sp.Float("0.1", 30), lambda a, b: mp_pow(a, mp.mpf("0.1"))),
    "x**(pi/4)": (x ** (sp.pi / 4), lambda a, b: mp_pow(a, mp.pi / 4)),
    "x**y": (x**y, mp_varpow),
    "2**x": (2**x, lambda a, b: mp.power(2, a)),
    "sqrt(x)": (sp.sqrt(x), lambda a, b: mp.sqrt(a) if a >= 0 else None),
    "1e400*x": (sp.Float("1e400") * x, lambda a, b: mp.mpf("1e400") * a),
    "x/3 + pi*E*y": (x / 3 + sp.pi * sp.E * y, lambda a, b: a / 3 + mp.pi * mp.e * b),
    "Heaviside(x)": (sp.Heaviside(x), lambda a, b: mp_heaviside(a)),
    "atan2(y, x)": (sp.atan2(y, x), lambda a, b: mp_atan2(b, a)),
    "Min(x, y)": (sp.Min(x, y), min),
    "Max(x, y)": (sp.Max(x, y), max),
    "Abs(x)": (sp.Abs(x), lambda a, b: abs(a)),
    "sign(x)": (sp.sign(x), lambda a, b: mp_sign(a)),
}
for _name, _sf in [
    ("sin", sp.sin), ("cos", sp.cos), ("tan", sp.tan), ("exp", sp.exp), ("log", sp.log), ("tanh", sp.tanh),
    ("sinh", sp.sinh), ("cosh", sp.cosh), ("atan", sp.atan), ("asin", sp.asin), ("acos", sp.acos),
]:
    SYMPY_EXPRESSIONS[f"{_name}(x)"] = (_sf(x), lambda a, b, f=_F1[_name]: f(a))


@pytest.mark.parametrize("name", sorted(SYMPY_EXPRESSIONS))
@SETTINGS
@given(boxes_a=_boxes, boxes_b=_boxes, fractions=_fractions)
def test_interval_eval(name, boxes_a, boxes_b, fractions):
    expr, fn = SYMPY_EXPRESSIONS[name]
    n = min(len(boxes_a), len(boxes_b))
    boxes_a, boxes_b = boxes_a[:n], boxes_b[:n]
    (alo, ahi), (blo, bhi) = _ends(boxes_a), _ends(boxes_b)
    try:
        iv = interval_eval(expr, {x: Interval(alo, ahi), y: Interval(blo, bhi)})
    except ValueError as exc:
        # refused on purpose: a cell wholly outside the domain
        assert "not real" in str(exc), exc
        return
    _check_binary(iv, boxes_a, boxes_b, fractions, fn, name)


# --------------------------------------------------------------------------- IBP of the activations

MP_ACTIVATIONS = {
    "relu": lambda v: max(v, mp.mpf(0)),
    "tanh": mp.tanh,
    "sigmoid": lambda v: 1 / (1 + mp.exp(-v)),
    "softplus": lambda v: mp.log1p(mp.exp(v)),
    "elu": lambda v: v if v > 0 else mp.expm1(v),
    "leaky_relu": lambda v: v if v > 0 else mp.mpf(LEAKY_SLOPE) * v,
    "identity": lambda v: v,
}


def test_every_activation_is_fuzzed():
    assert set(MP_ACTIVATIONS) == set(ACTIVATIONS)


def mp_network(weights, acts, point):
    with mp.workdps(DPS):
        z = [mp.mpf(float(v)) for v in point]
        for (W, b), act in zip(weights, acts):
            f = MP_ACTIVATIONS[act]
            z = [f(mp.fsum(mp.mpf(float(W[i, j])) * z[j] for j in range(len(z))) + mp.mpf(float(b[i])))
                 for i in range(W.shape[0])]
        return z


def _check_network(weights, acts, boxes_lo, boxes_hi, rng):
    zl, zh = propagate_box(weights, acts, boxes_lo, boxes_hi)
    for k in range(boxes_lo.shape[0]):
        lo, hi = boxes_lo[k], boxes_hi[k]
        pts = [lo, hi, 0.5 * lo + 0.5 * hi] + [np.clip(lo + rng.random(lo.size) * (hi - lo), lo, hi) for _ in range(2)]
        for p in pts:
            z = mp_network(weights, acts, p)
            for i, v in enumerate(z):
                assert contains(zl[k, i], zh[k, i], v), (acts, lo, hi, p, i, v, zl[k, i], zh[k, i])


_ibp_box = st.tuples(interval_ends(), interval_ends())


@pytest.mark.parametrize("act", sorted(ACTIVATIONS))
@SETTINGS
@given(boxes=st.lists(_ibp_box, min_size=1, max_size=4), seed=st.integers(0, 2**32 - 1),
       scale=st.sampled_from([1e-3, 1.0, 5.0]))
def test_ibp_one_layer(act, boxes, seed, scale):
    rng = np.random.default_rng(seed)
    W, b = scale * rng.normal(size=(3, 2)), scale * rng.normal(size=3)
    lo = np.array([[bx[0][0], bx[1][0]] for bx in boxes])
    hi = np.array([[bx[0][1], bx[1][1]] for bx in boxes])
    with np.errstate(all="ignore"):
        _check_network(((W, b),), (act,), lo, hi, rng)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(acts=st.lists(st.sampled_from(sorted(ACTIVATIONS)), min_size=2, max_size=3), seed=st.integers(0, 2**32 - 1),
       centre=st.tuples(st.floats(-5, 5), st.floats(-5, 5)), width=st.tuples(_width, _width))
def test_ibp_small_network(acts, seed, centre, width):
    rng = np.random.default_rng(seed)
    sizes = [2] + [int(rng.integers(2, 5)) for _ in acts]
    weights = tuple((2.0 * rng.normal(size=(m, n)), rng.normal(size=m)) for n, m in zip(sizes[:-1], sizes[1:]))
    lo = np.array([centre])
    hi = lo + np.array([width])
    with np.errstate(all="ignore"):
        _check_network(weights, tuple(acts), lo, hi, rng)


# --------------------------------------------------------------------------- regressions (issue #10)


def _mp(v):
    with mp.workdps(DPS):
        return mp.mpf(float(v))


def test_folded_integer_exponent_on_negative_bases():
    """(x-1)**(1+2) on [-pi/6, pi/6] was about [-1e-323, 1e-323]; true range [-3.54, -0.108]."""
    f = state_function("(x-1)**(1+2)", ["x"])
    assert f.node.b == Const(3.0)  # folded: numpy, interval, sympy and casadi see the same 3
    lo, hi = -math.pi / 6, math.pi / 6
    iv = f.interval(np.array([lo]), np.array([hi]))
    with mp.workdps(DPS):
        assert _mp(iv.lo) <= (mp.mpf(lo) - 1) ** 3 and _mp(iv.hi) >= (mp.mpf(hi) - 1) ** 3
    assert -3.54 < iv.lo < -3.53 and -0.109 < iv.hi < -0.108


def test_negative_literal_exponent():
    """x**(-1) on [-2, -1] was [1.8e308, inf] (-1 parses as Neg(Const(1)))."""
    iv = state_function("x**(-1)", ["x"]).interval(np.array([-2.0]), np.array([-1.0]))
    assert iv.lo <= -1.0 and iv.hi >= -0.5
    assert iv.lo > -1.001 and iv.hi < -0.499


def test_end_to_end_uncertainty_is_not_shrunk():
    """h = 0.004 (roll_angle - 1)**(1+2) looked 30x smaller than it is."""
    h = state_function("0.004*(roll_angle - 1)**(1+2)", ["roll_angle", "roll_rate"])
    lo, hi = np.array([-math.pi / 6, -math.pi / 3]), np.array([math.pi / 6, math.pi / 3])
    iv = h.interval(lo, hi)
    grid = np.stack(np.meshgrid(np.linspace(lo[0], hi[0], 201), np.linspace(lo[1], hi[1], 5)), -1).reshape(-1, 2)
    sup = float(np.max(np.abs(h(grid))))
    bound = max(abs(float(iv.lo)), abs(float(iv.hi)))
    assert sup <= bound <= 1.001 * sup
    assert sup > 0.014  # 0.004 * 3.54


def test_folded_exponents_agree_across_backends():
    import casadi as ca

    for text, expected in [("(x-1)**(1+2)", 3.0), ("x**(-1)", -1.0), ("x**(1/3)", 1 / 3), ("x**(pi/4)", math.pi / 4),
                           ("x**(2*sin(0.5))", 2 * float(np.sin(0.5)))]:
        node = parse(text, ["x"])
        assert node.b == Const(expected), text
        xs = sp.Symbol("x")
        assert float(node.to_sympy({"x": xs}).args[1]) == expected
        xc = ca.SX.sym("x")
        fn = ca.Function("f", [xc], [node.to_casadi({"x": xc})])
        assert float(fn(2.0)) == pytest.approx(float(node.evaluate({"x": 2.0})), rel=1e-15)
    with pytest.raises(ValueError, match="exponent"):
        parse("x**(1/0)", ["x"])


def test_variable_exponent_is_exp_y_log_x():
    f = state_function("x**y", ["x", "y"])
    iv = f.interval(np.array([[0.5, 1.0]]), np.array([[2.0, 3.0]]))
    assert iv.lo[0] <= 0.125 and iv.hi[0] >= 8.0


def test_acos_rounds_outward():
    """Over [0, 0.5] the upper end was below acos(0) = pi/2 (inward rounding of a decreasing function)."""
    iv = Interval(0.0, 0.5).f_acos()
    with mp.workdps(DPS):
        assert _mp(iv.hi) >= mp.pi / 2 and _mp(iv.lo) <= mp.acos(mp.mpf(0.5))
    iv = Interval(-1.0, -1.0).f_acos()
    with mp.workdps(DPS):
        assert _mp(iv.hi) >= mp.pi
    # asin(1) = pi/2 > math.pi/2, and the clamps of atan/asin use a double above pi/2
    with mp.workdps(400):
        for iv, true in ((Interval(1.0, 1.0).f_asin(), mp.pi / 2), (Interval(1e300, 1e300).f_atan(), mp.atan(mp.mpf(1e300)))):
            assert true <= mp.mpf(float(iv.hi)) <= HALF_PI_UP


def test_atan2_encloses_pi():
    """[-math.pi, math.pi] is inward: math.pi < pi."""
    iv = Interval(-1.0, 1.0).f_atan2(Interval(-1.0, -0.5))
    with mp.workdps(DPS):
        assert _mp(iv.hi) >= mp.pi and _mp(iv.lo) <= -mp.pi
    assert iv.hi == PI_UP
    # away from the cut: tight, from the corners
    iv = Interval(-1.0, 1.0).f_atan2(Interval(1.0, 2.0))
    assert iv.hi == pytest.approx(math.pi / 4, rel=1e-14) and iv.lo == pytest.approx(-math.pi / 4, rel=1e-14)


def test_tan_pole_near_70_7_is_detected():
    """[70.68583470577035, 70.68583470577036] contains 22.5 pi; the float test missed it (finite, lo > hi)."""
    with mp.workdps(DPS):
        assert mp.mpf(70.68583470577035) < 45 * mp.pi / 2 < mp.mpf(70.68583470577036)
    iv = Interval(70.68583470577035, 70.68583470577036).f_tan()
    assert iv.lo == -np.inf and iv.hi == np.inf
    # a pole at an end of the box
    iv = Interval(0.0, math.nextafter(math.pi / 2, math.inf)).f_tan()
    assert iv.hi == np.inf
    iv = Interval(0.0, math.pi / 2).f_tan()  # the double below pi/2: tan is finite there; either way sound
    assert iv.hi >= 1.6e16


def test_cos_sin_extrema_tests_are_conservative():
    """An interval holding 2 k pi (resp. pi/2 + 2 k pi) only between two doubles reaches 1."""
    for k in [1, 7, 1000, 10**6, 10**12]:
        with mp.workdps(DPS):
            c = 2 * k * mp.pi
            s = c + mp.pi / 2
        for centre, method in ((c, Interval.f_cos), (s, Interval.f_sin)):
            a = float(centre)
            lo, hi = math.nextafter(a, -math.inf), math.nextafter(a, math.inf)
            assert _mp(lo) < centre < _mp(hi)
            assert method(Interval(lo, hi)).hi == 1.0


def test_pi_and_e_enclosures():
    for text, ref in [("pi", mp.pi), ("e", mp.e)]:
        iv = parse(text).interval({})
        with mp.workdps(DPS):
            assert _mp(iv.lo) < ref < _mp(iv.hi)
        assert iv.lo < float(parse(text).evaluate({})) < iv.hi
    iv = interval_eval(sp.pi, {})
    with mp.workdps(DPS):
        assert _mp(iv.lo) < mp.pi < _mp(iv.hi)
    assert float(iv.hi) == math.nextafter(PI_UP, math.inf) or float(iv.hi) == PI_UP


def test_sympy_numbers_beyond_the_largest_double():
    """float(Rational(10**400)) is inf: the enclosure was [inf, inf], which misses 10**400."""
    iv = interval_eval(sp.Rational(10**400), {})
    assert float(iv.lo) == np.finfo(float).max and float(iv.hi) == np.inf
    iv = interval_eval(-sp.Float("1e400"), {})
    assert float(iv.lo) == -np.inf and float(iv.hi) == -np.finfo(float).max
    iv = interval_eval(sp.Rational(1, 10**400), {})
    assert float(iv.lo) == 0.0 and 0.0 < float(iv.hi) <= 5e-324


def test_sympy_integer_exponent_on_negative_bases():
    iv = interval_eval((x - 1) ** 3, {x: Interval(-math.pi / 6, math.pi / 6)})
    assert -3.54 < iv.lo < -3.53 and -0.109 < iv.hi < -0.108
    iv = interval_eval(x ** sp.Float(3.0), {x: Interval(-2.0, -1.0)})
    assert iv.lo <= -8.0 and iv.hi >= -1.0 and iv.hi < 0
    iv = interval_eval(x ** (sp.log(8) / sp.log(2)), {x: Interval(1.0, 2.0)})
    assert iv.lo <= 1.0 and iv.hi >= 8.0
    with pytest.raises(ValueError, match="integer"):
        interval_eval(x ** (sp.log(8) / sp.log(2)), {x: Interval(-1.0, 2.0)})


def test_division_with_zero_at_an_end():
    iv = Interval(1.0, 2.0) / Interval(0.0, 4.0)
    assert iv.lo <= 0.25 and iv.lo > 0.24 and iv.hi == np.inf
    iv = Interval(1.0, 2.0) / Interval(-4.0, -0.0)
    assert iv.lo == -np.inf and iv.hi >= -0.25 and iv.hi < -0.24
    iv = Interval(1.0, 2.0) / Interval(-1.0, 1.0)
    assert iv.lo == -np.inf and iv.hi == np.inf


def test_negative_powers_include_the_pole():
    for p in (-1, -2, -3):
        iv = Interval(-1.0, 1.0).power(p)
        assert iv.hi == np.inf
        iv = Interval(0.0, 2.0).power(p)
        assert iv.hi == np.inf and iv.lo <= 2.0**p
    iv = Interval(-2.0, 0.0).power(-1)
    assert iv.lo == -np.inf and iv.hi >= -0.5


# --------------------------------------------------------------------------- classification


def test_function_classes_cover_the_whitelist():
    assert set(FUNCTION_CLASSES) == set(FUNCTIONS) | {"/", "**"}
    assert FUNCTION_CLASSES["atan2"] == FUNCTION_CLASSES["sign"] == "discontinuous"
    assert {FUNCTION_CLASSES[n] for n in ("abs", "min", "max")} == {"lipschitz"}
    assert {FUNCTION_CLASSES[n] for n in ("log", "sqrt", "asin", "acos", "tan", "/", "**")} == {"domain"}
    assert {FUNCTION_CLASSES[n] for n in ("sin", "cos", "exp", "tanh", "sinh", "cosh", "atan")} == {"smooth"}


NAMES = ["x1", "x2"]


def _problems(text, lo, hi, need_continuous=True):
    return expression_problems(parse(text, NAMES), NAMES, lo, hi, need_continuous)


def test_atan2_branch_cut_is_flagged():
    probs = _problems("x2 + 0.01*(atan2(x2, -1 - x1**2) - pi)", [-1.0, -1.0], [1.0, 1.0])
    assert len(probs) == 1 and "branch cut" in probs[0] and "atan2(x2, -1 - x1**2)" in probs[0]
    assert _problems("atan2(x2, 2 + x1**2)", [-1.0, -1.0], [1.0, 1.0]) == []
    assert _problems("atan2(x2, -1 - x1**2)", [-1.0, 0.5], [1.0, 1.0]) == []  # y > 0 on the box
    # not a domain problem: fine for h
    assert _problems("atan2(x2, -1 - x1**2)", [-1.0, -1.0], [1.0, 1.0], need_continuous=False) == []


def test_sign_is_flagged_for_f_and_g_only():
    probs = _problems("sign(x1)", [-1.0, -1.0], [1.0, 1.0])
    assert len(probs) == 1 and "sign" in probs[0] and "continuous" in probs[0]
    assert _problems("sign(x1)", [-1.0, -1.0], [1.0, 1.0], need_continuous=False) == []
    assert _problems("sign(x1)", [0.5, -1.0], [1.0, 1.0]) == []


@pytest.mark.parametrize("text,lo,hi,word", [
    ("log(x1)", [-0.5, 0.0], [1.0, 1.0], "<= 0"),
    ("log(x1 - 1)", [0.0, 0.0], [3.0, 1.0], "<= 0"),
    ("x1**0.5", [-0.5, 0.0], [1.0, 1.0], ">= 0"),
    ("sqrt(x1)", [-0.5, 0.0], [1.0, 1.0], "< 0"),
    ("1/x1", [-1.0, 0.0], [1.0, 1.0], "denominator"),
    ("x2/(x1 - 0.5)", [0.0, 0.0], [1.0, 1.0], "denominator"),
    ("x1**-2", [-1.0, 0.0], [1.0, 1.0], "pole"),
    ("tan(x1)", [1.0, 0.0], [2.0, 1.0], "pole"),
    ("asin(2*x1)", [0.0, 0.0], [1.0, 1.0], "[-1, 1]"),
    ("x1**x2", [-1.0, 0.0], [1.0, 1.0], "> 0"),
])
def test_domain_problems_are_flagged(text, lo, hi, word):
    for need in (True, False):
        probs = _problems(text, lo, hi, need)
        assert len(probs) == 1 and word in probs[0] and "may" in probs[0], probs


@pytest.mark.parametrize("text", [
    "log(1 + x1**2)", "sqrt(x1**2 + x2**2 + 0.1)", "1/(2 + cos(x2))", "x1**-2 + x2", "tan(x1)", "asin(x1/2)",
    "(x1 + 2)**x2", "x1**3 - 2*x1*x2", "abs(x1) + max(x1, x2) - min(x2, 0)", "exp(x1)*tanh(x2)",
])
def test_proven_expressions(text):
    # box [0.5, 1] x [-1, 1]: x1 > 0 and |x1| < pi/2
    assert _problems(text, [0.5, -1.0], [1.0, 1.0]) == []


def test_overflow_is_flagged():
    probs = _problems("exp(1000*x1)", [0.0, 0.0], [1.0, 1.0])
    assert len(probs) == 1 and "infinite" in probs[0]


def test_discontinuity_problems_sympy():
    x1, x2 = sp.symbols("x1 x2")
    f = [x1 + sp.Rational(1, 20) * x2, x2 + sp.Rational(1, 100) * (sp.atan2(x2, -1 - x1**2) - sp.pi)]
    probs = discontinuity_problems(f, [x1, x2], [-1.0, -1.0], [1.0, 1.0])
    assert len(probs) == 1 and "branch cut" in probs[0]
    ok = [sp.atan2(x2, 2 + x1**2), sp.Max(x1, x2) + sp.Abs(x2), sp.sqrt(1 + x1**2), sp.sign(x1 + 3),
          sp.Heaviside(x1 - 2), sp.floor(x1 / 4 + sp.Rational(1, 2)), 1 / (2 + sp.cos(x2)), x1**-2 + 1]
    assert discontinuity_problems(ok, [x1, x2], [0.5, -1.0], [1.0, 1.0]) == []
    bad = sp.Matrix([[sp.sign(x1), sp.Heaviside(x2), sp.floor(x1), sp.ceiling(x2), sp.frac(x1)],
                     [sp.Piecewise((x1, x1 > 0), (0, True)), sp.gamma(x1 + 3), 1 / x1, sp.log(x1), sp.tan(2 * x1)]])
    probs = discontinuity_problems(bad, [x1, x2], [-1.0, -1.0], [1.0, 1.0])
    assert len(probs) == 10, probs
    assert any("not analysed" in p and "Piecewise" in p for p in probs)
    assert any("gamma" in p and "not analysed" in p for p in probs)
