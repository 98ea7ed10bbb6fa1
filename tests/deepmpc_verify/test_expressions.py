"""The safe expression parser: what it accepts, what it refuses, and its interval extension."""

from __future__ import annotations

import math
import pickle

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from deepmpc_verify.expressions import Bin, Const, ExpressionError, Neg, evaluate_number, parse, state_function

#: A guard against hangs (huge arithmetic, reading a file whole), not a speed target: speed is measured in
#: benchmarks/, and a shared machine can be slow.
HANG_S = 30.0


@pytest.mark.parametrize("text,value", [
    ("pi/6", math.pi / 6), ("0.1523/5", 0.1523 / 5), ("-2**2", -4.0), ("sqrt(2)*cos(0)", math.sqrt(2)),
    ("e", math.e), ("max(1, -3) + min(2, 5)", 3.0), ("atan2(1, 1)", math.pi / 4), (3, 3.0), ("1e-3", 1e-3),
])
def test_numbers(text, value):
    assert evaluate_number(text) == pytest.approx(value, rel=1e-15)


@pytest.mark.parametrize("text", [
    "__import__('os').system('true')", "open('/etc/passwd')", "x.real", "(1).__class__", "a[0]", "[1, 2]",
    "lambda: 1", "'text'", "f'{1}'", "[i for i in range(3)]", "1 if 1 else 0", "eval('1')", "exec('1')",
    "getattr(1, 'x')", "sin(x=1)", "sin(*[1])", "__builtins__", "_secret", "True", "None", "1 < 2",
    "1 and 2", "not 1", "1 // 2", "5 % 2", "1 @ 2", "{1: 2}", "(1, 2)", "sin(1, 2)", "pi(1)", "", "   ",
    "9**9**9", "1/0", "log(-1)", "x" * 3000, "(" * 500 + "1" + ")" * 500,
])
def test_refusals(text):
    with pytest.raises(ExpressionError):
        evaluate_number(text)


def test_state_functions_vectorise_and_pickle():
    f = state_function("0.2*sin(roll_angle) + roll_rate**2", ["roll_angle", "roll_rate"])
    x = np.array([[0.3, 0.1], [-0.2, 0.5]])
    expected = 0.2 * np.sin(x[:, 0]) + x[:, 1] ** 2
    assert np.allclose(f(x), expected)
    assert f(x[0]) == pytest.approx(expected[0])
    assert pickle.loads(pickle.dumps(f))(x[1]) == pytest.approx(expected[1])
    with pytest.raises(ExpressionError, match="unknown name"):
        state_function("roll_angel", ["roll_angle"])


def test_sympy_is_built_node_by_node():
    import sympy as sp

    a, b = sp.symbols("a b")
    f = state_function("a**2*exp(-b) + abs(a)", ["a", "b"])
    expr = f.to_sympy({"a": a, "b": b})
    assert sp.simplify(expr - (a**2 * sp.exp(-b) + sp.Abs(a))) == 0


@settings(max_examples=60, deadline=None)
@given(
    st.sampled_from(["sin(a)*b", "a**3 - 2*a*b", "exp(a)/(2 + cos(b))", "tanh(a) + abs(b)*a", "sqrt(a*a + 1) - b**2", "max(a, b) - min(a, 2*b)"]),
    st.floats(-3, 3), st.floats(0.01, 2), st.floats(-3, 3), st.floats(0.01, 2),
)
def test_interval_enclosure_contains_samples(text, a0, wa, b0, wb):
    """Sound: the interval over a box contains the function at points sampled in the box."""
    f = state_function(text, ["a", "b"])
    lo, hi = np.array([a0, b0]), np.array([a0 + wa, b0 + wb])
    iv = f.interval(lo, hi)
    pts = np.random.default_rng(0).uniform(lo, hi, size=(500, 2))
    pts = np.vstack([pts, lo, hi, [lo[0], hi[1]], [hi[0], lo[1]]])
    vals = f(pts)
    assert np.all(vals >= iv.lo) and np.all(vals <= iv.hi)


def test_interval_of_cos_is_tight_on_a_peak():
    f = state_function("cos(a)", ["a"])
    iv = f.interval(np.array([-0.5]), np.array([0.5]))
    assert iv.hi == pytest.approx(1.0) and iv.lo == pytest.approx(math.cos(0.5), abs=1e-12)


@pytest.mark.parametrize("text,value", [
    ("x**2", 2.0), ("x**-1", -1.0), ("x**(-1)", -1.0), ("x**(1+2)", 3.0), ("x**(1/3)", 1 / 3),
    ("x**(pi/4)", math.pi / 4), ("x**-(2*3)", -6.0), ("x**sqrt(4)", 2.0), ("2**3**2", 9.0),
])
def test_constant_exponents_are_folded(text, value):
    node = parse(text, ["x"])
    assert isinstance(node, Bin) and node.op == "**" and node.b == Const(value)


def test_variable_exponents_are_kept():
    node = parse("x**(y + 1)", ["x", "y"])
    assert isinstance(node.b, Bin) and node.constant_exponent() is None


@pytest.mark.parametrize("text", ["x**(1/0)", "x**log(-1)", "x**(10**400)"])
def test_non_finite_exponents_are_refused(text):
    with pytest.raises(ExpressionError, match="exponent"):
        parse(text, ["x"])


def test_unfolded_constant_exponent_built_by_hand():
    """A tree built without the parser (as config.py does) still gets an integer power."""
    node = Bin("**", Bin("-", parse("x", ["x"]), Const(1.0)), Bin("+", Const(1.0), Const(2.0)))
    assert node.constant_exponent() == 3.0
    f = state_function("x", ["x"]).__class__(node, ("x",))
    iv = f.interval(np.array([-0.5]), np.array([0.5]))
    assert iv.lo <= -3.375 and -0.125 <= iv.hi < 0


@pytest.mark.parametrize("text", [
    "-1 - x**2", "atan2(y, -1 - x**2)", "(x - 1)**3", "-x**2", "(-x)**2", "x - (y - 1)", "x / (y * 2)",
    "x / y * 2", "x**(y**2)", "2**(-1)", "max(x, -y) + 0.001*sin(pi*x)", "x**(1/3)",
])
def test_text_round_trips(text):
    node = parse(text, ["x", "y"])
    again = parse(node.to_text(), ["x", "y"])
    assert again == node, (node.to_text(), again, node)


def test_text_of_the_branch_cut_example():
    assert parse("atan2(roll_rate, -1 - roll_angle**2)", ["roll_angle", "roll_rate"]).to_text() == (
        "atan2(roll_rate, -1 - roll_angle**2)"
    )
    assert isinstance(parse("-1", []), Neg)


# --------------------------------------------------------------------------- issue 12: numbers, names, text


@pytest.mark.parametrize("text,message", [
    ("1" * 1000, "an integer of 1000 digits is out of range"),
    ("7" * 400 + "/4", "an integer of 400 digits is out of range"),
    ("2*" + "9" * 310, "an integer of 310 digits is out of range"),
    ("1e9999", "a number literal is out of range"),
    ("-1e400 + 1", "a number literal is out of range"),
    ("10**10**10", "does not evaluate to a finite number"),
    ("9**9**9**9", "does not evaluate to a finite number"),
    ("(10**308)*10", "does not evaluate to a finite number"),
    ("2**(2**(2**(2**(2**9))))", "does not evaluate to a finite number"),
    ("1" * 1999, "digits is out of range"),
    ("1" * 2001, "longer than 2000 characters"),
])
def test_numbers_out_of_range_are_refused_fast(text, message):
    """Literals become floats (a huge one is refused when parsed); no integer arithmetic ever runs."""
    import time

    t0 = time.perf_counter()
    with pytest.raises(ExpressionError, match=message.replace("*", r"\*")) as exc:
        evaluate_number(text)
    assert time.perf_counter() - t0 < HANG_S
    assert "\n" not in str(exc.value)


@pytest.mark.parametrize("text", ["x**(10**400)", "1" * 400 + "*x", "x + 1e999"])
def test_out_of_range_in_state_functions(text):
    with pytest.raises(ExpressionError):
        parse(text, ["x"])


def test_an_overflowing_constant_in_a_state_function_is_a_problem_on_X():
    from deepmpc_verify.expressions import expression_problems

    node = parse("10**10**10*x", ["x"])  # parsed (10**1e10 is not an exponent), never a finite value
    assert "infinite on X" in expression_problems(node, ["x"], [0.5], [1.0], need_continuous=False)[0]


@pytest.mark.parametrize("text,char", [
    ("\uff58**2", "\uff58"),  # fullwidth x: Python would read it as x (NFKC)
    ("sin(\u03c0)", "\u03c0"),
    ("x\u00a0+ 1", "\u00a0"),
    ("x + \u2028 1", "\u2028"),
])
def test_non_ascii_text_is_refused(text, char):
    with pytest.raises(ExpressionError, match="only ASCII characters") as exc:
        parse(text, ["x"])
    assert repr(char) in str(exc.value)


@pytest.mark.parametrize("name", ["x\n", "\nx", "x ", "x\t", "x\x00", "x-y", "1x", "_x", "", "lambda", "None", "True",
                                  "\uff58", 3, None])
def test_variable_names_must_be_whole_identifiers(name):
    """fullmatch: ``^...$`` would accept "x\\n" ($ matches before a final newline)."""
    with pytest.raises(ExpressionError, match="not a valid variable name") as exc:
        parse("1", ["y", name])
    assert "\n" not in str(exc.value)


def test_identifier_rule():
    from deepmpc_verify.expressions import is_identifier

    assert all(is_identifier(n) for n in ("x", "roll_angle", "x1", "A_b2", "match", "case", "type"))
    assert not any(is_identifier(n) for n in ("x\n", "x\r", "x\u2028", "if", "else", "x.y", "x y"))


def test_echoed_expression_text_stays_one_line():
    for text in ["sin(x\n", "x +\n", "x\x1b[31m", "1 +\r 2 +"]:
        with pytest.raises(ExpressionError) as exc:
            evaluate_number(text)
        assert str(exc.value).isprintable(), str(exc.value)


@pytest.mark.parametrize("text,lo,hi,bad", [
    ("1e13*x", [0.0], [1.0], True),
    ("1e11*x", [0.0], [1.0], False),
    ("exp(x)", [0.0], [28.0], True),   # e^28 = 1.4e12
    ("exp(x)", [0.0], [27.0], False),  # e^27 = 5.3e11
    ("-1e12 - x", [0.0], [1.0], True),
    ("x", [-1.0], [1.0], False),
])
def test_the_magnitude_bound_on_X(text, lo, hi, bad):
    from deepmpc_verify.expressions import expression_problems

    node = parse(text, ["x"])
    problems = expression_problems(node, ["x"], lo, hi, need_continuous=False, max_magnitude=1e12)
    assert bool(problems) == bad, problems
    if bad:
        assert "may exceed 1e+12 in magnitude on X" in problems[0]
    assert expression_problems(node, ["x"], lo, hi, need_continuous=False) == []  # no bound asked: finite is enough


@pytest.mark.parametrize("text,fragment", [
    ("asin(2)", "may leave [-1, 1]"), ("acos(-3)", "may leave [-1, 1]"), ("sqrt(-1)", "may be < 0"),
    ("log(0)", "may be <= 0"), ("x**-1", "pole at 0"), ("1/y", "denominator y may be 0"), ("log(x)", "may be <= 0"),
    ("y**0.5", "base may be < 0"), ("(-1)**0.5", "base may be < 0"), ("tan(pi/2)", "pole"),
    ("exp(1000*x)", "infinite on X"),
])
def test_h_that_is_not_real_or_singular_on_X_is_a_problem(text, fragment):
    """What config.py refuses at validation for h (NaN everywhere, a pole or a log of 0 inside X)."""
    from deepmpc_verify.expressions import expression_problems

    problems = expression_problems(parse(text, ["x", "y"]), ["x", "y"], [-1.0, -1.0], [1.0, 1.0], need_continuous=False)
    assert problems and fragment in problems[0], problems
