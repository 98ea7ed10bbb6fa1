"""The tripwire: a sound side beaten by its own witness is a defect, and nothing that uses it is certified."""

from __future__ import annotations

import math

import pytest

from certificates.certificate import DEPENDS, _propagate
from certificates.conditions import Condition, judge
from certificates.constants import Constant
from certificates.tripwire import RTOL, bound_breaches, breach, breaches


def test_breach_direction_and_tolerance():
    assert breach(1.0, 1.0 + 10 * RTOL, "upper") == pytest.approx(10 * RTOL)
    assert breach(1.0, 1.0 + 0.5 * RTOL, "upper") is None  # witness rounding
    assert breach(1.0, 0.5, "upper") is None
    assert breach(1.0, 0.5, "lower") == pytest.approx(0.5)
    assert breach(1.0, 2.0, "lower") is None
    assert breach(None, 2.0, "upper") is None and breach(1.0, None, "upper") is None
    assert breach(math.inf, 1e300, "upper") is None  # an infinite upper bound is never beaten
    assert breach(0.0, 1e-200, "upper") is not None  # 0 is beaten by any positive witness


def test_the_tolerance_is_1e_9_relative_plus_1e_300():
    """Literal values (not the module's constants): 2e-9 relative is a breach, 0.9e-9 is not; at 0 the floor
    1e-300 decides; infinite sound sides are beaten only from their unsafe side."""
    assert breach(4.0, 4.0 * (1 + 2e-9), "upper") == pytest.approx(8e-9, rel=1e-6)
    assert breach(4.0, 4.0 * (1 + 0.9e-9), "upper") is None
    assert breach(4.0, 4.0 * (1 - 2e-9), "lower") == pytest.approx(8e-9, rel=1e-6)
    assert breach(4.0, 4.0 * (1 - 0.9e-9), "lower") is None
    assert breach(0.0, 5e-300, "upper") == 5e-300 and breach(0.0, 5e-301, "upper") is None
    assert breach(0.0, -5e-300, "lower") == 5e-300 and breach(0.0, -5e-301, "lower") is None
    # -inf as an upper bound (or +inf as a lower one) is beaten by every finite witness.
    assert breach(-math.inf, 0.0, "upper") == math.inf and breach(math.inf, 0.0, "lower") == math.inf
    assert breach(-math.inf, -1e300, "lower") is None and breach(math.inf, math.inf, "upper") is None
    # The floor and the relative part add: 1e-9 e + 1e-300 >= e for e = 1.0000000005e-300; an excess equal to
    # the tolerance (e = 1.000000001e-300, where the float sum is exactly e) is no breach, one double more is.
    assert breach(0.0, 1.0000000005e-300, "upper") is None
    e = 1.000000001e-300
    assert 1e-9 * e + 1e-300 == e and breach(0.0, e, "upper") is None
    assert breach(0.0, math.nextafter(e, 1.0), "upper") is not None
    # An infinite witness beats every finite sound side on its side (the tolerance stays finite).
    assert breach(1e300, math.inf, "upper") == math.inf and breach(-1e300, -math.inf, "lower") == math.inf
    assert breach(math.nan, 1.0, "upper") is None and breach(1.0, math.nan, "lower") is None


def test_breaches_and_bound_breaches_report_the_witness():
    consts = {"a": Constant(1.0, 2.0, None, "t"), "b": Constant(1.0, 0.5, None, "t"),
              "c": Constant(1.0, 0.5, None, "t", role="lower")}
    out = breaches(consts)
    assert set(out) == {"a", "c"} and out["a"]["excess"] == pytest.approx(1.0)
    wit = ({"input": 1, "x": [0.1, 0.2], "value": 0.3},)
    hb = bound_breaches("h_bound", [1.0, 0.2], [0.5, 0.3], wit)
    assert set(hb) == {"h_bound[1]"} and hb["h_bound[1]"]["witness"]["x"] == [0.1, 0.2]


def test_a_breach_propagates_to_what_rests_on_it():
    assert _propagate({"h_bound[0]"}, DEPENDS) >= {"h_bound", "w_prime_max", "c3", "c3_hat", "c_bar"}
    assert _propagate({"c1"}, DEPENDS) >= {"c1", "gamma", "c_bar", "c3_hat"}
    assert "c1" not in _propagate({"c3"}, DEPENDS)


def test_nothing_that_uses_a_breached_constant_is_certified():
    cond = Condition("t", "a < b", lhs=lambda v: v["a"], rhs=lambda v: v["b"], uses=("a", "b"))
    consts = {"a": Constant(1.0, 0.5, None, "t"), "b": Constant(2.0, 2.5, None, "t", role="lower")}
    assert judge(cond, consts)["verdict"] == "certified"
    r = judge(cond, consts, breached={"a"})
    assert r["verdict"] == "inconclusive" and r["defect"] == ["a"] and r["decided_by"] == ["a"]
    # A refutation by the empirical sides stays valid (the witnesses are real values).
    consts["a"] = Constant(1.0, 3.0, None, "t")
    assert judge(cond, consts, breached={"a"})["verdict"] == "refuted"


def test_conditions_are_decided_exactly_not_in_rounded_floats():
    """0.1 + 0.2 < 0.30000000000000004 holds in floats (== in fact) but is decided exactly."""
    cond = Condition("t", "a + b < c", lhs=lambda v: v["a"] + v["b"], rhs=lambda v: v["c"], uses=("a", "b", "c"))
    consts = {"a": Constant(0.1, 0.1, None, "t"), "b": Constant(0.2, 0.2, None, "t"),
              "c": Constant(0.30000000000000004, 0.30000000000000004, None, "t", role="lower")}
    # Exactly: 0.1 + 0.2 (binary values) = 0.3000000000000000166..., below c = 0.3000000000000000444...
    assert judge(cond, consts)["verdict"] == "certified"
    consts["c"] = Constant(0.3, 0.3, None, "t", role="lower")
    # Exactly 0.3 (binary) = 0.29999999999999998889... is below the sum: refuted, though float 0.1 + 0.2 > 0.3 too.
    assert judge(cond, consts)["verdict"] == "refuted"
    # A product that rounds down in floats: 3 * (1/3 rounded) < 1 exactly, although 3 * (1/3) == 1.0 in floats.
    cond = Condition("t", "3 a < 1", lhs=lambda v: 3 * v["a"], rhs=lambda v: 1, uses=("a",))
    assert 3 * (1 / 3) == 1.0
    assert judge(cond, {"a": Constant(1 / 3, 1 / 3, None, "t")})["verdict"] == "certified"
    cond = Condition("t", "1 < 3 a", lhs=lambda v: 1, rhs=lambda v: 3 * v["a"], uses=("a",))
    assert judge(cond, {"a": Constant(1 / 3, 1 / 3, None, "t", role="lower")})["verdict"] == "refuted"
