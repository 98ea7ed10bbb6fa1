"""``Interval`` at its edges, against 50-digit mpmath values and closed forms.

``test_enclosures.py`` fuzzes random boxes; the boxes here are the ones a
fuzzer rarely draws and a plausible one-line bug gets wrong (issue 16):
divisors with 0 at an end (``+0.0`` and ``-0.0``), ``[0, 0]``, divisors
reaching within ``1e-300`` or one subnormal of 0; ``tan`` over a pole
``pi/2 + k pi`` for small and huge ``k``, at an end, just avoided and far
away; every method on degenerate boxes ``[a, a]`` from subnormal to
``1e300``.  Soundness is checked by containment of the mpmath value, and
the shape of the result (a half-line, the whole line, a tight enclosure) is
checked too, so that a mutant which is merely sound but wrong in kind (an
unbounded result where a finite one is documented) fails.

The terminal set's log-volume is checked against the closed form of an
ellipsoid's volume, computed independently in mpmath.
"""

from __future__ import annotations

import math

import mpmath as mp
import numpy as np
import pytest

from certificates.interval_arithmetic import HALF_PI_UP, PI_UP, Interval
from certificates.terminal import terminal_set_log_volume
from tests.certificates.test_enclosures import contains, mp_pow, real_value

DPS = 50
INF = math.inf
TINY = 5e-324  # the smallest subnormal
#: Documented widening: LIBM_STEPS = 10 float steps on each side of a libm
#: result that is itself within 4 ulps (8 steps); a point's enclosure lies
#: within this many float steps of the true value on each side.
MAX_STEPS = 20


def _mp(x) -> mp.mpf:
    return mp.mpf(float(x))


def _ordinal(x: float) -> int:
    """Position of a double on the number line (consecutive doubles differ by 1; -0.0 == 0.0)."""
    b = int(np.array(x, dtype=np.float64).view(np.int64))
    return b if b >= 0 else -(b & 0x7FFFFFFFFFFFFFFF)


def _steps_between(a: float, b: float) -> int:
    return abs(_ordinal(a) - _ordinal(b))


def _one(iv: Interval) -> tuple[float, float]:
    return float(np.asarray(iv.lo).ravel()[0]), float(np.asarray(iv.hi).ravel()[0])


# --------------------------------------------------------------------------- division at 0

NUMERATORS = [
    (1.0, 2.0), (-2.0, -1.0), (-1.0, 2.0), (0.0, 1.0), (-1.0, 0.0), (0.0, 0.0),
    (3.0, 3.0), (-3.0, -3.0), (1e300, 1e300), (TINY, 1.0), (-1e300, -TINY),
]
#: Divisors with 0 at an end or inside (``-0.0`` and ``+0.0`` alike).
ZERO_DIVISORS = [
    (0.0, 4.0), (-0.0, 4.0), (0.0, 1e-300), (0.0, TINY), (-4.0, 0.0), (-4.0, -0.0),
    (-1e-300, 0.0), (-TINY, -0.0), (-1.0, 1.0), (-TINY, TINY), (-1e300, 1e-300),
    (0.0, 0.0), (-0.0, 0.0), (-0.0, -0.0),
]


def _divisor_samples(lo: float, hi: float) -> list[float]:
    """Nonzero points of ``[lo, hi]``: the ends, points 1e-300 and one subnormal from 0, the midpoint."""
    pts = [lo, hi, 0.5 * lo + 0.5 * hi, 1e-300, -1e-300, TINY, -TINY, 1e-150, -1e-150]
    return [y for y in pts if lo <= y <= hi and y != 0.0]


def _numerator_samples(lo: float, hi: float) -> list[float]:
    pts = [lo, hi, 0.5 * lo + 0.5 * hi, 0.0]
    return [x for x in pts if lo <= x <= hi]


@pytest.mark.parametrize("num", NUMERATORS, ids=str)
@pytest.mark.parametrize("den", ZERO_DIVISORS, ids=str)
def test_division_by_a_divisor_reaching_zero_contains_every_quotient(num, den):
    """Every real ``x / y`` (``y != 0`` in the divisor, even ``y = 5e-324``) lies in the enclosure."""
    with np.errstate(all="ignore"):
        lo, hi = _one(Interval(*num) / Interval(*den))
    assert lo <= hi
    for x in _numerator_samples(*num):
        for y in _divisor_samples(*den):
            with mp.workdps(DPS):
                v = _mp(x) / _mp(y)
            assert contains(lo, hi, v), f"{x!r}/{y!r} = {v} not in [{lo!r}, {hi!r}]"


def _q(x: float, y: float) -> float:
    with mp.workdps(DPS):
        return _mp(x) / _mp(y)


@pytest.mark.parametrize("zero", [0.0, -0.0], ids=["+0", "-0"])
def test_division_zero_at_the_lower_end_is_a_half_line(zero):
    """``[a, b] / [0, d]`` with ``d > 0``: the quotients of ``1/y in [1/d, inf)``, a half-line."""
    for (a, b), d, end in [((1.0, 2.0), 4.0, 0.25), ((-2.0, -1.0), 4.0, -0.25), ((3.0, 3.0), 1e-300, 3e300)]:
        lo, hi = _one(Interval(a, b) / Interval(zero, d))
        if a > 0:  # [a/d, inf)
            assert hi == INF and contains(lo, INF, _q(a, d)) and lo >= end * (1 - 1e-14)
        else:  # (-inf, b/d]
            assert lo == -INF and contains(-INF, hi, _q(b, d)) and hi <= end * (1 - 1e-14)
    lo, hi = _one(Interval(0.0, 1.0) / Interval(zero, 4.0))  # [0, inf): 0/y = 0 included
    assert hi == INF and lo <= 0.0 and lo >= -1e-300
    lo, hi = _one(Interval(-1.0, 2.0) / Interval(zero, 4.0))  # both signs: the whole line
    assert (lo, hi) == (-INF, INF)


@pytest.mark.parametrize("zero", [0.0, -0.0], ids=["+0", "-0"])
def test_division_zero_at_the_upper_end_is_a_half_line(zero):
    """``[a, b] / [c, 0]`` with ``c < 0``: ``1/y in (-inf, 1/c]``; with ``+0.0`` as the end too.

    IEEE gives ``1 / +0.0 = +inf``: a division treating an end ``+0.0`` like
    a nonzero end returns the hull ``[-0.5, inf]`` of the four end quotients
    for ``[1, 2] / [-4, 0]``, which misses every true quotient below ``-0.5``
    (``x / y -> -inf`` as ``y -> 0-``).
    """
    for (a, b), c in [((1.0, 2.0), -4.0), ((-2.0, -1.0), -4.0), ((3.0, 3.0), -1e-300)]:
        lo, hi = _one(Interval(a, b) / Interval(c, zero))
        if a > 0:  # (-inf, a/c]
            assert lo == -INF and contains(-INF, hi, _q(a, c)) and hi <= float(_q(a, c)) * (1 - 1e-14)
        else:  # [b/c, inf)
            assert hi == INF and contains(lo, INF, _q(b, c)) and lo >= float(_q(b, c)) * (1 - 1e-14)
    lo, hi = _one(Interval(-1.0, 0.0) / Interval(-4.0, zero))  # [0, inf)
    assert hi == INF and -1e-300 <= lo <= 0.0
    lo, hi = _one(Interval(-1.0, 2.0) / Interval(-4.0, zero))
    assert (lo, hi) == (-INF, INF)


@pytest.mark.parametrize("den", [(0.0, 0.0), (-0.0, 0.0), (-0.0, -0.0), (-1.0, 1.0), (-TINY, TINY), (-1e300, 1e-300)], ids=str)
@pytest.mark.parametrize("num", [(1.0, 2.0), (-2.0, -1.0), (0.0, 0.0), (-1.0, 2.0)], ids=str)
def test_division_by_a_divisor_with_zero_inside_or_equal_to_zero_is_the_whole_line(num, den):
    """``0`` inside the divisor (or the divisor ``[0, 0]``): ``[-inf, inf]`` as documented."""
    with np.errstate(all="ignore"):
        assert _one(Interval(*num) / Interval(*den)) == (-INF, INF)


def test_division_near_zero_and_at_huge_magnitudes_is_sound_and_tight():
    """Divisors close to but not containing 0, and quotients that overflow or underflow."""
    cases = [
        ((1.0, 1.0), (TINY, TINY)),  # 2.0e323: overflows, the upper end is inf
        ((1.0, 2.0), (TINY, 1e-300)),
        ((-1.0, 2.0), (1e-300, 1.0)),
        ((1e300, 1e300), (1e-300, 1e-300)),
        ((1e-300, 1e-300), (1e300, 1e300)),  # 1e-600: underflows to 0
        ((TINY, TINY), (2.0, 2.0)),  # half a subnormal
        ((-3.0, 5.0), (-2.0, -1e-300)),
    ]
    for num, den in cases:
        lo, hi = _one(Interval(*num) / Interval(*den))
        vals = [_q(x, y) for x in num for y in den]
        for v in vals:
            assert contains(lo, hi, v), (num, den, v, lo, hi)
        if all(mp.isfinite(v) and abs(v) < 1e308 for v in vals):
            assert math.isfinite(lo) and math.isfinite(hi)
            assert _steps_between(lo, float(min(vals))) <= 4 and _steps_between(hi, float(max(vals))) <= 4


# --------------------------------------------------------------------------- tan at its poles


def _pole(k: int) -> mp.mpf:
    with mp.workdps(DPS):
        return mp.pi / 2 + k * mp.pi


def _doubles_around(c: mp.mpf) -> tuple[float, float]:
    """The two consecutive doubles with ``below < c < above``."""
    a = float(c)
    below = a if _mp(a) < c else math.nextafter(a, -INF)
    above = a if _mp(a) > c else math.nextafter(a, INF)
    assert _mp(below) < c < _mp(above)
    return below, above


POLE_KS = [0, 1, -1, -3, 7, 1000, -1000, 10**6, 10**9]


@pytest.mark.parametrize("k", POLE_KS)
def test_tan_is_unbounded_on_a_box_containing_a_pole(k):
    below, above = _doubles_around(_pole(k))
    for lo, hi in [(below, above), (below - 0.1, above + 0.1), (below - 0.5, below + 1.0), (above - 1.5, above)]:
        assert _one(Interval(lo, hi).f_tan()) == (-INF, INF), (k, lo, hi)
        assert bool(Interval(lo, hi).tan_may_have_pole())


@pytest.mark.parametrize("k", [0, 1, -3, 1000, 10**6])
def test_tan_with_a_pole_at_an_end_of_the_box(k):
    """The double nearest a pole as an end: unbounded if the pole is inside, else containing the huge value."""
    below, above = _doubles_around(_pole(k))
    # the pole lies between ``below`` and ``above``: a box with an end past it contains it
    assert _one(Interval(below - 1.0, above).f_tan()) == (-INF, INF)
    assert _one(Interval(below, above + 1.0).f_tan()) == (-INF, INF)
    # a box ending at ``below`` does not contain the pole; tan(below) is huge and must be enclosed
    lo, hi = _one(Interval(below - 1.0, below).f_tan())
    with mp.workdps(DPS):
        t_end, t_start = mp.tan(_mp(below)), mp.tan(_mp(below - 1.0))
    assert t_end > 1e9
    assert contains(lo, hi, t_end) and contains(lo, hi, t_start)
    lo, hi = _one(Interval(above, above + 1.0).f_tan())
    with mp.workdps(DPS):
        assert contains(lo, hi, mp.tan(_mp(above))) and contains(lo, hi, mp.tan(_mp(above + 1.0)))


def test_tan_at_the_double_nearest_half_pi():
    """``math.pi / 2`` is below pi/2: tan there is ~1.6e16 (enclosed); ``HALF_PI_UP`` is past the pole."""
    with mp.workdps(DPS):
        t = mp.tan(_mp(math.pi / 2))
    assert 1.6e16 < t < 1.7e16
    for box in [(0.0, math.pi / 2), (math.pi / 2, math.pi / 2), (1.0, math.pi / 2)]:
        lo, hi = _one(Interval(*box).f_tan())
        assert contains(lo, hi, t)
    assert _one(Interval(0.0, HALF_PI_UP).f_tan()) == (-INF, INF)
    assert _one(Interval(math.pi / 2, HALF_PI_UP).f_tan()) == (-INF, INF)
    assert _one(Interval(-HALF_PI_UP, 0.0).f_tan()) == (-INF, INF)


@pytest.mark.parametrize("k", [0, 1, -3, 1000, 10**6])
def test_tan_just_avoiding_a_pole_is_finite_and_tight(k):
    """A box a millionth (relative) clear of the poles: finite, within a few steps of tan at its ends."""
    c = _pole(k)
    gap = 1e-6 * max(1.0, abs(float(c)))
    for lo_end, hi_end in [(float(c - mp.pi) + gap, float(c) - gap), (float(c) + gap, float(c) + 1.0)]:
        lo, hi = _one(Interval(lo_end, hi_end).f_tan())
        assert math.isfinite(lo) and math.isfinite(hi), (k, lo_end, hi_end)
        with mp.workdps(DPS):
            ta, tb = mp.tan(_mp(lo_end)), mp.tan(_mp(hi_end))
        assert contains(lo, hi, ta) and contains(lo, hi, tb)
        assert _steps_between(lo, float(ta)) <= MAX_STEPS and _steps_between(hi, float(tb)) <= MAX_STEPS


def test_tan_pole_test_resolves_the_documented_margin():
    """The pole test widens phases by ``4 eps (|a| + 1)`` (module docstring): a box 1.5e-14 clear of pi/2 is finite."""
    for lo_end, hi_end in [(1.0, math.pi / 2 - 1.5e-14), (math.pi / 2 + 1.5e-14, 2.0), (-2.0, -math.pi / 2 - 1.5e-14)]:
        lo, hi = _one(Interval(lo_end, hi_end).f_tan())
        assert math.isfinite(lo) and math.isfinite(hi), (lo_end, hi_end)
        with mp.workdps(DPS):
            assert contains(lo, hi, mp.tan(_mp(lo_end))) and contains(lo, hi, mp.tan(_mp(hi_end)))


def test_tan_far_from_a_pole_is_tight():
    for lo_end, hi_end in [(-1.0, 1.0), (0.1, 0.2), (-TINY, TINY), (1e-300, 1e-300), (1000 * math.pi - 1, 1000 * math.pi + 1)]:
        lo, hi = _one(Interval(lo_end, hi_end).f_tan())
        with mp.workdps(DPS):
            ta, tb = mp.tan(_mp(lo_end)), mp.tan(_mp(hi_end))
        assert contains(lo, hi, ta) and contains(lo, hi, tb)
        assert _steps_between(lo, float(ta)) <= MAX_STEPS and _steps_between(hi, float(tb)) <= MAX_STEPS


# --------------------------------------------------------------------------- degenerate boxes [a, a]


def _mp_real_pow(x, p):
    if x < 0 or (x == 0 and p <= 0):
        return None
    return mp.mpf(0) if x == 0 else mp.power(x, mp.mpf(p))


def _dom(lo, hi, fn):
    return lambda x: fn(x) if lo <= x <= hi else None


UNARY = {
    "exp": (Interval.exp, mp.exp),
    "log": (Interval.log, lambda x: mp.log(x) if x > 0 else None),
    "sqrt": (Interval.f_sqrt, lambda x: mp.sqrt(x) if x >= 0 else None),
    "sin": (Interval.f_sin, mp.sin),
    "cos": (Interval.f_cos, mp.cos),
    "tan": (Interval.f_tan, mp.tan),
    "atan": (Interval.f_atan, mp.atan),
    "asin": (Interval.f_asin, _dom(-1, 1, mp.asin)),
    "acos": (Interval.f_acos, _dom(-1, 1, mp.acos)),
    "sinh": (Interval.f_sinh, mp.sinh),
    "cosh": (Interval.f_cosh, mp.cosh),
    "tanh": (Interval.f_tanh, mp.tanh),
    "abs": (Interval.f_abs, abs),
    "neg": (lambda iv: -iv, lambda x: -x),
    "sign": (Interval.f_sign, lambda x: mp.mpf(0) if x == 0 else mp.mpf(1 if x > 0 else -1)),
    "heaviside": (Interval.f_heaviside, lambda x: mp.mpf(0) if x < 0 else (mp.mpf(1) if x > 0 else mp.mpf(0.5))),
}
for _p in (0, 1, 2, 3, 4, 5, 10, -1, -2, -3, -10, 0.5, 1 / 3, 2.5, -0.5, -1.5):
    UNARY[f"power({_p!r})"] = (lambda iv, p=_p: iv.power(p), lambda x, p=_p: mp_pow(x, mp.mpf(p)))
for _p in (2.0, 3.0, 0.5, -2.0, -0.5):
    UNARY[f"real_power({_p!r})"] = (lambda iv, p=_p: iv.real_power(p), lambda x, p=_p: _mp_real_pow(x, p))

POINTS = [
    0.0, -0.0, TINY, -TINY, 1e-300, -1e-300, 1e-150, 0.5, -0.5, 1.0, -1.0, 2.0, -2.0,
    math.pi / 2, -math.pi / 2, math.pi, 3.0, 10.0, -10.0, 100.0, 709.0, 710.0, -745.0, -746.0,
    1e15, 1e300, -1e300,
]


@pytest.mark.parametrize("name", sorted(UNARY))
def test_degenerate_boxes_every_unary_method(name):
    """``f([a, a])`` contains ``f(a)`` (mpmath) and, where finite, lies within a few float steps of it."""
    method, fn = UNARY[name]
    xs = np.array(POINTS)
    with np.errstate(all="ignore"):
        iv = method(Interval(xs, xs))
    lo_all = np.broadcast_to(iv.lo, xs.shape)
    hi_all = np.broadcast_to(iv.hi, xs.shape)
    for x, lo, hi in zip(POINTS, lo_all, hi_all):
        v = real_value(fn, x, finite=False)
        if v is None:
            continue
        assert contains(lo, hi, v), f"{name}({x!r}) = {v} not in [{lo!r}, {hi!r}]"
        vf = float(v)
        if name in ("sin", "cos", "tan") and (abs(x) > 1e8 or (name == "tan" and abs(x) == math.pi / 2)):
            continue  # past the float resolution of the period test, or next to a pole: conservative is allowed
        if math.isfinite(vf) and abs(vf) < 1e307:
            assert math.isfinite(lo) and math.isfinite(hi), (name, x, lo, hi)
            assert _steps_between(lo, vf) <= MAX_STEPS and _steps_between(hi, vf) <= MAX_STEPS, (name, x, lo, hi, vf)


def _mp_atan2(y, x):
    return None if (x == 0 and y == 0) else mp.atan2(y, x)


BINARY = {
    "+": (lambda a, b: a + b, lambda x, y: x + y),
    "-": (lambda a, b: a - b, lambda x, y: x - y),
    "*": (lambda a, b: a * b, lambda x, y: x * y),
    "/": (lambda a, b: a / b, lambda x, y: None if y == 0 else x / y),
    "min": (Interval.f_min, min),
    "max": (Interval.f_max, max),
    "atan2": (Interval.f_atan2, _mp_atan2),
    "pow": (Interval.f_pow, lambda x, y: mp.exp(y * mp.log(x)) if x > 0 else None),
}
PAIR_POINTS = [0.0, TINY, -TINY, 1e-300, -1e-300, 0.5, -1.0, 2.0, 3.0, -7.0, 1e150, 1e300, -1e300]


@pytest.mark.parametrize("name", sorted(BINARY))
def test_degenerate_boxes_every_binary_method(name):
    method, fn = BINARY[name]
    pairs = [(x, y) for x in PAIR_POINTS for y in PAIR_POINTS]
    xs, ys = np.array([p[0] for p in pairs]), np.array([p[1] for p in pairs])
    with np.errstate(all="ignore"):
        iv = method(Interval(xs, xs), Interval(ys, ys))
    lo_all = np.broadcast_to(iv.lo, xs.shape)
    hi_all = np.broadcast_to(iv.hi, xs.shape)
    for (x, y), lo, hi in zip(pairs, lo_all, hi_all):
        v = real_value(fn, x, y, finite=False)
        if v is None:
            continue
        assert contains(lo, hi, v), f"{name}({x!r}, {y!r}) = {v} not in [{lo!r}, {hi!r}]"
        vf = float(v)
        # atan2 on the branch cut is [-pi, pi] by design; elsewhere a point is enclosed tightly
        on_cut = name == "atan2" and x == 0.0 and y <= 0.0
        if math.isfinite(vf) and abs(vf) < 1e307 and abs(vf) > 1e-290 and not on_cut:
            assert math.isfinite(lo) and math.isfinite(hi), (name, x, y, lo, hi)
            if name == "pow":  # exp(y log x): the error of log x is amplified by |y log x|
                tol = 64 * 2.2e-16 * (1 + abs(y * math.log(x))) * abs(vf)
                assert abs(lo - vf) <= tol and abs(hi - vf) <= tol, (x, y, lo, hi, vf)
            else:
                assert _steps_between(lo, vf) <= MAX_STEPS and _steps_between(hi, vf) <= MAX_STEPS, (name, x, y, lo, hi, vf)


def test_arithmetic_overflow_and_underflow_at_points():
    """``1e300 * 1e300`` overflows (upper end inf), ``1e-300 * 1e-300`` underflows (ends straddle 0 by steps)."""
    lo, hi = _one(Interval(1e300, 1e300) * Interval(1e300, 1e300))
    assert hi == INF and lo >= 1e308 and contains(lo, hi, _mp(1e300) ** 2)
    lo, hi = _one(Interval(1e-300, 1e-300) * Interval(1e-300, 1e-300))
    assert contains(lo, hi, _mp(1e-300) ** 2) and -1e-322 < lo <= 0.0 < hi < 1e-322
    lo, hi = _one(Interval(TINY, TINY) * Interval(0.5, 0.5))  # half the smallest subnormal
    assert contains(lo, hi, _mp(TINY) / 2) and lo <= 0.0 and hi >= TINY
    lo, hi = _one(Interval(1e308, 1e308) + Interval(1e308, 1e308))
    assert hi == INF and contains(lo, hi, _mp(2e308))
    lo, hi = _one(Interval(-1e308, -1e308) - Interval(1e308, 1e308))
    assert lo == -INF and contains(lo, hi, -_mp(2e308))


def test_periodic_extrema_at_the_ends_of_a_box():
    """A box ending exactly at the double nearest an extremum reaches it; one ending before a peak does not."""
    with mp.workdps(DPS):
        for k in [0, 1, -3, 1000]:
            top = float(2 * k * mp.pi + mp.pi / 2)  # sin maximum
            lo, hi = _one(Interval(top - 1.0, top).f_sin())
            assert contains(lo, hi, mp.sin(_mp(top))) and contains(lo, hi, mp.sin(_mp(top - 1.0)))
            assert hi >= float(mp.sin(_mp(top)))
        lo, hi = _one(Interval(0.0, 0.0).f_cos())
        assert hi == 1.0 and lo >= 1.0 - 1e-14
        lo, hi = _one(Interval(math.pi, PI_UP).f_cos())  # pi lies between the two doubles
        assert lo == -1.0
        lo, hi = _one(Interval(0.5, 1.0).f_sin())  # no extremum: tight, not clamped to 1
        assert hi < 0.85 and lo > 0.47


# --------------------------------------------------------------------------- terminal-set volume


def _unit_ball_log_volume(d: int) -> mp.mpf:
    """``log V_d``, ``V_d = pi^(d/2) / Gamma(d/2 + 1)``."""
    return mp.log(mp.power(mp.pi, mp.mpf(d) / 2) / mp.gamma(mp.mpf(d) / 2 + 1))


def _log_ellipsoid_volume(Q, alpha) -> mp.mpf:
    """``log vol{x^T Q x <= alpha} = log V_d + d/2 log alpha - 1/2 log det Q`` (mpmath determinant)."""
    d = Q.shape[0]
    det = mp.det(mp.matrix([[mp.mpf(float(q)) for q in row] for row in Q]))
    return _unit_ball_log_volume(d) + mp.mpf(d) / 2 * mp.log(mp.mpf(float(alpha))) - mp.log(det) / 2


def test_terminal_volume_closed_forms_in_one_and_two_dimensions():
    """1-D: ``{q x^2 <= alpha}`` has length ``2 sqrt(alpha / q)``; 2-D: an ellipse has area ``pi alpha / sqrt(det Q)``."""
    with mp.workdps(DPS):
        q, alpha = 3.0, 0.7
        length = 2 * mp.sqrt(mp.mpf(alpha) / q)
        assert terminal_set_log_volume(np.array([[q]]), alpha) == pytest.approx(float(mp.log(length / 2)), rel=1e-13, abs=1e-13)
        Q = np.array([[2.0, 0.3], [0.3, 0.5]])
        alpha = 4.5
        area = mp.pi * alpha / mp.sqrt(mp.mpf(2.0) * 0.5 - mp.mpf(0.3) ** 2)
        assert terminal_set_log_volume(Q, alpha) == pytest.approx(float(mp.log(area / mp.pi)), rel=1e-13, abs=1e-13)


@pytest.mark.parametrize("d", [1, 2, 3, 4, 5])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_terminal_volume_against_the_ellipsoid_closed_form(d, seed):
    """``terminal_set_log_volume`` is ``log(vol / V_d)`` on random ``Q_f > 0`` and ``alpha`` (not 1)."""
    rng = np.random.default_rng(100 * d + seed)
    M = rng.standard_normal((d, d))
    Q = M @ M.T + 0.1 * np.eye(d)
    alpha = float(rng.choice([0.01, 0.3, 2.5, 40.0]) * rng.uniform(0.5, 2.0))
    with mp.workdps(DPS):
        want = _log_ellipsoid_volume(Q, alpha) - _unit_ball_log_volume(d)
        got = terminal_set_log_volume(Q, alpha)
        assert got == pytest.approx(float(want), rel=1e-10, abs=1e-10)
        # and the volume itself, the quantity a reader compares between designs
        vol = math.exp(got) * float(mp.exp(_unit_ball_log_volume(d)))
        assert vol == pytest.approx(float(mp.exp(_log_ellipsoid_volume(Q, alpha))), rel=1e-9)


def test_terminal_volume_of_a_degenerate_set():
    assert terminal_set_log_volume(np.eye(2), math.inf) == math.inf
    assert terminal_set_log_volume(np.diag([1.0, -1.0]), 1.0) == math.inf


# --------------------------------------------------------------------------- range clamps


def test_range_clamps_are_the_tightest_doubles():
    """Bounded functions end at the nearest double outside their true range, not a libm widening past it."""
    with mp.workdps(DPS):
        assert _mp(math.nextafter(HALF_PI_UP, -INF)) < mp.pi / 2 < _mp(HALF_PI_UP)
        assert _mp(math.nextafter(PI_UP, -INF)) < mp.pi < _mp(PI_UP)
    assert _one(Interval(1e300, INF).f_atan())[1] == HALF_PI_UP
    assert _one(Interval(-INF, -1e300).f_atan())[0] == -HALF_PI_UP
    assert _one(Interval(1.0, 1.0).f_asin())[1] == HALF_PI_UP
    assert _one(Interval(-1.0, -1.0).f_asin())[0] == -HALF_PI_UP
    assert _one(Interval(-1.0, -1.0).f_acos())[1] == PI_UP
    assert _one(Interval(1.0, 1.0).f_acos())[0] == 0.0
    assert _one(Interval(-INF, INF).f_tanh()) == (-1.0, 1.0)
    assert _one(Interval(0.0, 0.0).f_cosh())[0] == 1.0
    assert _one(Interval(-INF, -1e300).exp())[0] == 0.0
    assert _one(Interval(0.0, 0.0).f_sqrt())[0] == 0.0
    assert _one(Interval(0.0, 10.0).f_sin()) == (-1.0, 1.0)
    assert _one(Interval(-10.0, 10.0).f_cos()) == (-1.0, 1.0)


# --------------------------------------------------------------------------- unbounded boxes


def test_zero_times_an_unbounded_end_is_zero():
    """An infinite end stands for "unbounded": ``0 * x`` is 0 for every real ``x``, so ``[0, 0] * [-inf, inf]`` is ~[0, 0]."""
    lo, hi = _one(Interval(0.0, 0.0) * Interval(-INF, INF))
    assert -1e-300 < lo <= 0.0 <= hi < 1e-300
    lo, hi = _one(Interval(0.0, 1.0) * Interval(2.0, INF))
    assert -1e-300 < lo <= 0.0 and hi == INF
    lo, hi = _one(Interval(-INF, 0.0) * Interval(0.0, 0.0))
    assert -1e-300 < lo <= 0.0 <= hi < 1e-300


@pytest.mark.parametrize("a,b", [((1.0, INF), (1.0, INF)), ((-INF, -1.0), (1.0, INF)), ((-INF, INF), (2.0, 3.0)),
                                 ((2.0, 3.0), (1.0, INF)), ((-INF, 2.0), (-INF, -1.0)), ((0.0, 0.0), (1.0, INF))], ids=str)
def test_arithmetic_on_unbounded_boxes_contains_large_samples(a, b):
    def pts(lo, hi):
        cands = [lo, hi, 0.0, 1.0, -1.0, 2.5, -2.5, 1e300, -1e300, 1e-300, -1e-300]
        return [x for x in cands if lo <= x <= hi and math.isfinite(x)]
    A, B = Interval(*a), Interval(*b)
    for name, op, ref in [("+", A + B, lambda x, y: x + y), ("-", A - B, lambda x, y: x - y),
                          ("*", A * B, lambda x, y: x * y), ("/", A / B, lambda x, y: x / y)]:
        lo, hi = _one(op)
        for x in pts(*a):
            for y in pts(*b):
                if name == "/" and y == 0:
                    continue
                with mp.workdps(DPS):
                    v = ref(_mp(x), _mp(y))
                assert contains(lo, hi, v), (name, a, b, x, y, lo, hi)


# --------------------------------------------------------------------------- boxes outside the domain


def test_boxes_wholly_outside_the_domain_get_the_documented_range():
    """No real value on the box: ``[-inf, inf]``, then the function's known range (module docstring)."""
    assert _one(Interval(-2.0, -1.0).log()) == (-INF, INF)
    assert _one(Interval(-TINY, -TINY).log()) == (-INF, INF)
    assert _one(Interval(-2.0, -0.0).log()) == (-INF, INF)  # log 0 is not a value (open end)
    assert _one(Interval(-2.0, -1.0).f_sqrt()) == (0.0, INF)
    assert _one(Interval(2.0, 3.0).f_asin()) == (-HALF_PI_UP, HALF_PI_UP)
    assert _one(Interval(-3.0, -2.0).f_asin()) == (-HALF_PI_UP, HALF_PI_UP)
    assert _one(Interval(2.0, 3.0).f_acos()) == (0.0, PI_UP)
    assert _one(Interval(-3.0, -1.5).f_acos()) == (0.0, PI_UP)
    assert _one(Interval(-3.0, -2.0).real_power(0.5)) == (-INF, INF)
    # partly inside: the part inside is enclosed, from the domain's end
    lo, hi = _one(Interval(-1.0, 4.0).f_sqrt())
    assert lo == 0.0 and 2.0 <= hi <= 2.0 + 1e-14
    lo, hi = _one(Interval(0.5, 3.0).f_asin())
    with mp.workdps(DPS):
        assert contains(lo, hi, mp.asin(_mp(0.5))) and hi == HALF_PI_UP and lo > 0.52
    lo, hi = _one(Interval(-3.0, 0.5).f_acos())
    with mp.workdps(DPS):
        assert contains(lo, hi, mp.acos(_mp(0.5))) and hi == PI_UP and lo > 1.04


def test_sin_cos_stay_in_minus_one_one_next_to_an_extremum_outside_the_box():
    """A box ending 1e-8 short of an extremum: libm gives a value within steps of +-1, widened past it, clamped back."""
    for k in [0, 1, -3]:
        with mp.workdps(DPS):
            pi_k = (2 * k + 1) * mp.pi  # a minimum of cos
            top = 2 * k * mp.pi + mp.pi / 2  # a maximum of sin
        lo, hi = _one(Interval(float(pi_k) - 0.5, float(pi_k) - 1e-8).f_cos())
        assert -1.0 <= lo < -1.0 + 1e-15 and contains(lo, hi, mp.cos(_mp(float(pi_k) - 1e-8)))
        assert not bool(Interval(float(pi_k) - 0.5, float(pi_k) - 1e-8).tan_may_have_pole())
        lo, hi = _one(Interval(float(top) - 0.5, float(top) - 1e-8).f_sin())
        assert 1.0 - 1e-15 < hi <= 1.0 and contains(lo, hi, mp.sin(_mp(float(top) - 1e-8)))
        lo, hi = _one(Interval(float(top) + 1e-8, float(top) + 0.5).f_cos())  # cos near -sin'(top) = 0: no clamp needed
        with mp.workdps(DPS):
            assert contains(lo, hi, mp.cos(_mp(float(top) + 1e-8))) and contains(lo, hi, mp.cos(_mp(float(top) + 0.5)))


# --------------------------------------------------------------------------- atan2 at its branch cut


@pytest.mark.parametrize("y", [(-1.0, 0.0), (-1.0, -0.0), (0.0, 1.0), (-0.0, 1.0), (-1.0, 1.0), (0.0, 0.0), (-TINY, -TINY)], ids=str)
@pytest.mark.parametrize("x", [(-1.0, 1.0), (-2.0, -1.0), (-1.0, 0.0), (0.0, 1.0), (-1e300, -1e-300)], ids=str)
def test_atan2_boxes_touching_the_branch_cut(y, x):
    """Boxes with ``y = 0`` (either zero) as an end and ``x <= 0`` in them, where angles approach ``-pi`` or ``pi``."""
    lo, hi = _one(Interval(*y).f_atan2(Interval(*x)))
    ys = [v for v in [y[0], y[1], -1e-300, 1e-300, -TINY, TINY, 0.5 * (y[0] + y[1])] if y[0] <= v <= y[1]]
    xs = [v for v in [x[0], x[1], -1e-300, 1e-300, 0.5 * (x[0] + x[1])] if x[0] <= v <= x[1]]
    for yy in ys:
        for xx in xs:
            if yy == 0.0 and xx == 0.0:
                continue
            with mp.workdps(DPS):
                v = mp.atan2(_mp(yy), _mp(xx))  # y = 0, x < 0: pi (the reals have no signed zero)
                if yy == 0.0 and xx < 0:
                    # the box meets the cut: [-pi, pi] as documented (below the cut the angles tend to -pi)
                    assert contains(lo, hi, mp.pi) and contains(lo, hi, -mp.pi), (y, x, lo, hi)
                assert contains(lo, hi, v), (y, x, yy, xx, v, lo, hi)


@pytest.mark.parametrize("y,x,meets", [
    ((0.0, 1.0), (-1.0, 1.0), True), ((-1.0, 0.0), (-1.0, 1.0), True), ((-0.0, -0.0), (-2.0, -1.0), True),
    ((-1.0, 1.0), (0.0, 1.0), True), ((-1.0, 1.0), (TINY, 1.0), False), ((TINY, 1.0), (-1.0, 1.0), False),
    ((-1.0, -TINY), (-1.0, 1.0), False), ((-1.0, 1.0), (-3.0, -2.0), True),
], ids=str)
def test_atan2_may_meet_cut_includes_boxes_touching_it(y, x, meets):
    """The cut ``{y = 0, x <= 0}`` is closed: a box touching it with an end (``y = 0`` or ``x = 0``) meets it."""
    assert bool(Interval(*y).atan2_may_meet_cut(Interval(*x))) is meets
    lo, hi = _one(Interval(*y).f_atan2(Interval(*x)))
    if meets:
        assert (lo, hi) == (-PI_UP, PI_UP)


# --------------------------------------------------------------------------- boxes and grids


def test_check_box_rejects_bad_boxes():
    from certificates.interval_arithmetic import check_box

    lo, hi = check_box([0, -1], [[1.0], [2.0]], 2)
    assert lo.tolist() == [0.0, -1.0] and hi.tolist() == [1.0, 2.0]
    lo, hi = check_box([1.0, -0.0], [1.0, 0.0], 2)  # degenerate boxes are boxes: lo <= hi
    assert lo.tolist() == hi.tolist() == [1.0, 0.0]
    for bad_lo, bad_hi in [([0.0, 0.0], [1.0]), ([0.0], [1.0, 1.0]), ([0.0, 0.0, 0.0], [1.0, 1.0, 1.0]),
                           ([0.0, math.nan], [1.0, 1.0]), ([0.0, 0.0], [1.0, INF]), ([-INF, 0.0], [1.0, 1.0]),
                           ([0.0, 2.0], [1.0, 1.0])]:
        with pytest.raises(ValueError):
            check_box(bad_lo, bad_hi, 2)


def test_cell_counts_and_grid_cells_cover_the_box():
    from certificates.interval_arithmetic import cell_counts, grid_cells

    assert cell_counts(1, 3) == (1, 1, 1) and cell_counts(4, 2) == (4, 4) and cell_counts([1, 3], 2) == (1, 3)
    for bad, d in [(0, 2), ([1, 0], 2), ([2, 2, 2], 2), ([2], 2)]:
        with pytest.raises(ValueError):
            cell_counts(bad, d)
    lo, hi = [0.1, -1.0], [0.7, 3.0]  # 0.1 + 3 * 0.2 is not 0.7 in floats: the outer faces are set exactly
    clo, chi = grid_cells(lo, hi, [3, 2])
    assert clo.shape == chi.shape == (6, 2)
    assert clo[:, 0].min() == 0.1 and chi[:, 0].max() == 0.7 and clo[:, 1].min() == -1.0 and chi[:, 1].max() == 3.0
    assert clo[:2].tolist() == [[0.1, -1.0], [0.1, 1.0]]  # C order: the last axis varies fastest
    # neighbours share faces exactly, so the union is the box
    xs = sorted(set(clo[:, 0]) | set(chi[:, 0]))
    assert len(xs) == 4 and all(v in set(clo[:, 0]) for v in xs[:-1]) and all(v in set(chi[:, 0]) for v in xs[1:])
    one_lo, one_hi = grid_cells([2.0], [2.0], 1)  # a degenerate box, one cell
    assert one_lo.tolist() == [[2.0]] and one_hi.tolist() == [[2.0]]


# --------------------------------------------------------------------------- a libm that errs as far as assumed

def _erring_libm(true_fn, ulps: int):
    """A stand-in for a numpy elementary function that is off by ``ulps`` ulps of the true value (the module's
    assumption allows 4): the double nearest ``f(x) + ulps * ulp(f(x))``, from a 50-digit mpmath ``f``."""

    def fn(x):
        x = np.asarray(x, dtype=float)
        out = np.empty(x.shape)
        with mp.workdps(50):
            for i, xi in np.ndenumerate(x):
                t = true_fn(mp.mpf(float(xi)))
                out[i] = float(t + ulps * mp.mpf(math.ulp(float(t))))
        return out

    return fn


# (numpy name, Interval method, mpmath function, points whose value lies just above a power of two, where
# 4 ulps of the true value are 8 float steps below it)
LIBM_CASES = [
    ("exp", "exp", mp.exp, [math.nextafter(math.log(2.0), 1.0), math.nextafter(math.log(0.25), 1.0), 1e-300]),
    ("log", "log", mp.log, [math.nextafter(math.exp(2.0), 9.0), math.nextafter(math.exp(0.5), 9.0), 1e300]),
    ("tanh", "f_tanh", mp.tanh, [math.nextafter(math.atanh(0.5), 1.0), math.nextafter(math.atanh(0.25), 1.0)]),
    ("arctan", "f_atan", mp.atan, [math.nextafter(math.tan(0.5), 1.0), 1.0]),
]


@pytest.mark.parametrize("np_name, method, true_fn, points", LIBM_CASES, ids=[c[0] for c in LIBM_CASES])
@pytest.mark.parametrize("ulps", [-4, 4])
def test_enclosures_hold_when_libm_errs_by_the_assumed_4_ulps(monkeypatch, np_name, method, true_fn, points, ulps):
    """The outward widening (``LIBM_STEPS`` float steps) covers an elementary function off by ``LIBM_ULPS`` = 4
    ulps of the true value in either direction, also next to a power of two, where those 4 ulps are 8 float steps
    of the value below it: every enclosure of a point or a small box contains the true range."""
    with mp.workdps(50):
        truth = [true_fn(mp.mpf(p)) for p in points]
        monkeypatch.setattr(np, np_name, _erring_libm(true_fn, ulps))
        for p, t in zip(points, truth):
            for lo, hi in ((p, p), (math.nextafter(p, -math.inf), p), (p, math.nextafter(p, math.inf))):
                r = getattr(Interval(lo, hi), method)()
                lo_t, hi_t = true_fn(mp.mpf(lo)), true_fn(mp.mpf(hi))
                assert mp.mpf(float(r.lo)) <= min(lo_t, hi_t) and max(lo_t, hi_t) <= mp.mpf(float(r.hi)), (p, lo, hi)



def test_power_one_is_the_identity_and_a_fractional_power_of_a_negative_box_has_no_real_value():
    """``x ** 1`` returns the box itself (no widening); ``x ** 0.5`` is a real power, defined for ``x >= 0``
    only: a box below 0 gets the whole line, a box from 0 encloses the root."""
    lo, hi = 0.1, 3.7
    r = Interval(lo, hi).power(1)
    assert float(r.lo) == lo and float(r.hi) == hi
    r = Interval(-4.0, -1.0).power(0.5)
    assert float(r.lo) == -math.inf and float(r.hi) == math.inf
    r = Interval(0.0, 4.0).power(0.5)
    assert float(r.lo) <= 0.0 and 2.0 <= float(r.hi) < 2.0 * (1 + 1e-14)  # sqrt(4) = 2, widened a few steps


def test_an_odd_negative_power_of_a_box_touching_zero_is_one_sided():
    """``1/x`` on ``[0, 2]`` is ``[1/2, inf]`` and on ``[-2, 0]`` ``[-inf, -1/2]`` (a box touching the pole
    from one side), only a box with 0 inside gets the whole line."""
    r = Interval(0.0, 2.0).power(-1)
    assert contains(r.lo, r.hi, mp.mpf(0.5)) and 0.49 < float(r.lo) <= 0.5 and float(r.hi) == math.inf
    r = Interval(-2.0, 0.0).power(-3)
    assert float(r.lo) == -math.inf and -0.125 <= float(r.hi) < -0.124
    r = Interval(-2.0, 2.0).power(-1)
    assert float(r.lo) == -math.inf and float(r.hi) == math.inf


def test_real_power_zero_is_one_and_one_is_the_identity_range():
    r = Interval(2.0, 3.0).real_power(0.0)
    assert float(r.lo) == 1.0 and float(r.hi) == 1.0  # x ** 0 = 1 exactly
    r = Interval(2.0, 3.0).real_power(1.0)
    assert float(r.lo) <= 2.0 and 3.0 <= float(r.hi) < 3.0 * (1 + 1e-14)


def test_cell_counts_of_no_axis_is_empty():
    from certificates.interval_arithmetic import cell_counts

    assert cell_counts(3, 0) == () and cell_counts([], 0) == ()
