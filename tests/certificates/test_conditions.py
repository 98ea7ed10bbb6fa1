"""The verdict logic (certificates/conditions.py) on hand-made constants: every branch, exact values.

A condition ``lhs < rhs`` (``<=`` when not strict) is certified when it holds with the sound sides, refuted
when it fails with the empirical sides, inconclusive otherwise, naming what decides it.
"""

from __future__ import annotations

import math
from fractions import Fraction

import pytest

from certificates.conditions import (CERTIFIED, INCONCLUSIVE, REFUTED, Condition, _display, combine,
                                     deciding_constants, judge)
from certificates.constants import Constant
from certificates.rounding import Bracket


def _lt(strict=True):
    return Condition("t", "a < b", lhs=lambda v: v["a"], rhs=lambda v: v["b"], uses=("a", "b"), strict=strict)


def _consts(a_sound, a_emp, b_sound, b_emp):
    return {"a": Constant(a_sound, a_emp, None, "t"), "b": Constant(b_sound, b_emp, None, "t", role="lower")}


# --------------------------------------------------------------------------- holds


@pytest.mark.parametrize("strict", [True, False])
def test_holds_on_point_brackets_strict_and_not(strict):
    c = _lt(strict)
    one, two = Bracket.of(1.0), Bracket.of(2.0)
    assert c.holds(one, two) is True and c.holds(two, one) is False
    assert c.holds(one, one) is (False if strict else True)  # 1 < 1 fails, 1 <= 1 holds


def test_holds_is_undecided_on_overlapping_brackets_and_unknowns():
    c = _lt()
    a, b = Bracket(Fraction(1), Fraction(3)), Bracket(Fraction(2), Fraction(4))
    assert c.holds(a, b) is None and c.holds(b, a) is None
    assert c.holds(None, Bracket.of(1.0)) is None and c.holds(Bracket.of(1.0), None) is None
    # Touching brackets: [1, 2] < [2, 3] is not sure (2 < 2 fails), [1, 2] <= [2, 3] is.
    lo, hi = Bracket(Fraction(1), Fraction(2)), Bracket(Fraction(2), Fraction(3))
    assert _lt(True).holds(lo, hi) is None and _lt(False).holds(lo, hi) is True
    # [2, 3] < [1, 2] surely fails (every a >= every b); [2, 3] <= [1, 2] is undecided (2 <= 2 may hold).
    assert _lt(True).holds(hi, lo) is False and _lt(False).holds(hi, lo) is None
    # Nothing lies below -inf, whatever the left side (even unknown).
    minus_inf = Bracket(-math.inf, -math.inf)
    assert c.holds(None, minus_inf) is False and c.holds(Bracket.of(-1e300), minus_inf) is False


# --------------------------------------------------------------------------- judge


def test_certified_with_the_sound_sides_and_its_margin_rounded_down():
    r = judge(_lt(), _consts(1.0, 0.5, 1.1, 1.5))
    assert r["verdict"] == CERTIFIED and r["evaluated_with"] == "sound sides"
    assert r["lhs"] == 1.0 and r["rhs"] == 1.1
    # margin = 1.1 - 1.0 exactly (both binary values), rounded down to a float.
    exact = Fraction(1.1) - Fraction(1.0)
    assert Fraction(r["margin"]) <= exact and math.nextafter(r["margin"], math.inf) > exact
    assert r["sound"]["holds"] is True and r["empirical"]["holds"] is True
    assert r["empirical"]["margin"] == pytest.approx(1.0)
    assert "decided_by" not in r and "defect" not in r and r["uses"] == ["a", "b"]


def test_refuted_when_even_the_empirical_sides_fail():
    r = judge(_lt(), _consts(3.0, 2.5, 1.0, 2.0))
    assert r["verdict"] == REFUTED and r["evaluated_with"] == "empirical sides"
    assert r["lhs"] == 2.5 and r["rhs"] == 2.0 and r["margin"] == pytest.approx(-0.5)
    assert r["sound"]["holds"] is False and "decided_by" not in r


def test_inconclusive_names_the_constant_that_alone_would_certify():
    # Sound: 2 < 1.5 fails; empirical: 1 < 3 holds. Moving a alone: 1 < 1.5 holds; b alone: 2 < 3 holds.
    r = judge(_lt(), _consts(2.0, 1.0, 1.5, 3.0))
    assert r["verdict"] == INCONCLUSIVE and r["evaluated_with"] == "sound sides"
    assert r["lhs"] == 2.0 and r["rhs"] == 1.5 and r["margin"] == -0.5
    assert r["decided_by"] == ["a", "b"]
    # Only a alone: b's empirical side (1.6) does not lift the right side above 2.
    r = judge(_lt(), _consts(2.0, 1.0, 1.5, 1.6))
    assert r["verdict"] == INCONCLUSIVE and r["decided_by"] == ["a"]


def test_inconclusive_without_a_single_decider_names_unknowns_then_the_widest_gap():
    # a + b < 1: sound 0.9 + 0.8, empirical 0.3 + 0.4; neither alone suffices (0.3 + 0.8, 0.9 + 0.4 >= 1).
    cond = Condition("t", "a + b < 1", lhs=lambda v: v["a"] + v["b"], rhs=lambda v: 1, uses=("a", "b"))
    consts = {"a": Constant(0.9, 0.3, None, "t"), "b": Constant(0.8, 0.4, None, "t")}
    assert judge(cond, consts)["verdict"] == INCONCLUSIVE
    assert deciding_constants(cond, consts) == ["a"]  # the widest gap: 3 against 2
    # A constant without an empirical side counts as gap 1 (ties go to the later name): b with no witness
    # and a with sound = empirical tie at 1, so b; against a gap of 1.5, the 1.5.
    tie = {"a": Constant(0.9, 0.9, None, "t"), "b": Constant(0.8, None, None, "t")}
    assert judge(cond, tie)["verdict"] == INCONCLUSIVE and deciding_constants(cond, tie) == ["b"]
    wide = {"a": Constant(0.9, 0.6, None, "t"), "b": Constant(0.8, None, None, "t")}
    assert deciding_constants(cond, wide) == ["a"]
    consts["a"] = Constant(None, 0.4, None, "t")
    r = judge(cond, consts)
    assert r["verdict"] == INCONCLUSIVE and r["lhs"] is None and r["margin"] is None and r["decided_by"] == ["a"]


def test_an_unevaluable_side_is_unknown_not_an_error():
    cond = Condition("t", "sqrt(a) < 1", lhs=lambda v: v["a"].sqrt(), rhs=lambda v: 1, uses=("a",))
    r = judge(cond, {"a": Constant(-1.0, 0.25, None, "t")})  # sqrt of a bracket below 0: ValueError
    assert r["sound"]["lhs"] is None and r["sound"]["holds"] is None and r["sound"]["margin"] is None
    assert r["verdict"] == INCONCLUSIVE and r["decided_by"] == ["a"]  # empirical sqrt(1/4) < 1 would certify
    # Division by a bracket containing 0 is the whole line: shown as +inf on the upper side, undecided.
    cond = Condition("t", "1/a < 1", lhs=lambda v: 1 / v["a"], rhs=lambda v: 1, uses=("a",))
    r = judge(cond, {"a": Constant(0.0, 2.0, None, "t", role="lower")})
    assert r["sound"]["lhs"] == math.inf and r["sound"]["holds"] is None and r["verdict"] == INCONCLUSIVE
    nan = judge(_lt(), _consts(float("nan"), 0.5, 1.0, 1.0))
    assert nan["sound"]["lhs"] is None and nan["verdict"] == INCONCLUSIVE


def test_an_infinite_side_gives_an_infinite_margin_not_an_error():
    r = judge(_lt(), _consts(1.0, 0.5, math.inf, 2.0))
    assert r["verdict"] == CERTIFIED and r["margin"] == math.inf
    r = judge(_lt(), _consts(math.inf, 0.5, 1.0, 2.0))
    assert r["verdict"] == INCONCLUSIVE and r["margin"] == -math.inf and r["lhs"] == math.inf


def test_a_missing_witness_leaves_the_empirical_side_unknown():
    r = judge(_lt(), _consts(2.0, None, 1.5, 3.0))
    assert r["empirical"]["lhs"] is None and r["empirical"]["margin"] is None and r["empirical"]["holds"] is None
    assert r["verdict"] == INCONCLUSIVE
    r = judge(_lt(), _consts(2.0, 1.0, 1.5, None))
    assert r["empirical"]["rhs"] is None and r["empirical"]["margin"] is None and r["verdict"] == INCONCLUSIVE


def test_a_breached_constant_certifies_nothing_and_is_named():
    consts = _consts(1.0, 0.5, 1.5, 2.0)
    r = judge(_lt(), consts, breached={"b", "zzz"})
    assert r["verdict"] == INCONCLUSIVE and r["defect"] == ["b"] and r["decided_by"] == ["b"]
    assert "b is beaten by a witness" in r["reason"]
    assert judge(_lt(), consts, breached={"zzz"})["verdict"] == CERTIFIED


def test_display_rounds_the_sound_sides_outward_and_shows_the_nearest_float_in_the_middle():
    tenth = Bracket.of(1.0) / Bracket.of(10.0)  # exactly 1/10, between two floats
    up, down, mid = _display(tenth, "upper"), _display(tenth, "lower"), _display(tenth, "mid")
    assert Fraction(down) < Fraction(1, 10) < Fraction(up) and up == math.nextafter(down, 2.0)
    assert mid == 0.1 == up  # the nearest double to 1/10 lies above it
    third = Bracket.of(1.0) / Bracket.of(3.0)
    assert _display(third, "mid") == 1 / 3 == _display(third, "lower")  # ... and to 1/3 below it
    assert _display(None, "upper") is None


# --------------------------------------------------------------------------- combine


def _part(verdict, lhs=1.0, decided_by=None):
    p = {"verdict": verdict, "lhs": lhs, "rhs": 2.0, "margin": 1.0}
    if decided_by is not None:
        p["decided_by"] = decided_by
    return p


def test_combine_is_a_conjunction_headed_by_the_first_part_that_decides():
    all_ok = combine("n", "both", {"x": _part(CERTIFIED, 1.0), "y": _part(CERTIFIED, 2.0)})
    assert all_ok["verdict"] == CERTIFIED and all_ok["headline"] == "x" and all_ok["lhs"] == 1.0
    assert "decided_by" not in all_ok
    one_bad = combine("n", "both", {"x": _part(CERTIFIED), "y": _part(INCONCLUSIVE, 3.0, ["q"]),
                                    "z": _part(REFUTED, 4.0)})
    assert one_bad["verdict"] == REFUTED and one_bad["headline"] == "z" and one_bad["lhs"] == 4.0
    undecided = combine("n", "both", {"x": _part(CERTIFIED), "y": _part(INCONCLUSIVE, 3.0, ["q", "c"]),
                                      "z": _part(INCONCLUSIVE, 5.0, ["a", "q"])})
    assert undecided["verdict"] == INCONCLUSIVE and undecided["headline"] == "y" and undecided["lhs"] == 3.0
    assert undecided["decided_by"] == ["a", "c", "q"]
    assert undecided["sub_conditions"]["x"]["verdict"] == CERTIFIED and undecided["condition"] == "both"
