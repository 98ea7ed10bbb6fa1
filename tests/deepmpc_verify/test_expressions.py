"""The safe expression parser: what it accepts, what it refuses, and its interval extension."""

from __future__ import annotations

import math
import pickle

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from deepmpc_verify.expressions import Bin, Const, ExpressionError, Neg, evaluate_number, parse, state_function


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
