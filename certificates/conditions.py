"""Verdicts on the paper's conditions (DESIGN section 2).

A condition ``lhs < rhs`` is a function of constants, each with a sound and
an empirical side. It is

- ``certified`` when it holds with every constant at its sound side;
- ``refuted`` when it fails even with every constant at its empirical side
  (then no constants valid for the system can satisfy it);
- ``inconclusive`` otherwise, and the verdict names the constant(s) whose
  gap decides it: those that, moved alone to their empirical side, would
  certify it.

Both sides are decided in exact arithmetic: the constants are floats (exact
rationals), the formula is evaluated on :class:`~certificates.rounding.Bracket`
point intervals (exact except square roots, which are bracketed), and a
condition holds on a side only if the whole bracket of ``lhs`` lies below
the whole bracket of ``rhs``.  No rounding of the formula can turn a
failing condition into a certified one.

A constant whose sound side is beaten by its own empirical side (the
tripwire of :mod:`certificates.certificate`) is *breached*: nothing that
uses it is certified (``judge(..., breached=...)``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

from .constants import Constant
from .rounding import Bracket, float_down

CERTIFIED, INCONCLUSIVE, REFUTED = "certified", "inconclusive", "refuted"


@dataclass
class Condition:
    """``lhs(constants) < rhs(constants)`` (or ``<=`` when ``strict`` is False)."""

    name: str
    text: str
    lhs: Callable[[dict[str, float | None]], float | None]
    rhs: Callable[[dict[str, float | None]], float | None]
    uses: tuple[str, ...]
    strict: bool = True

    def holds(self, lhs: Bracket | None, rhs: Bracket | None) -> bool | None:
        """True if ``lhs < rhs`` surely, False if it surely fails, None if undecided."""
        if rhs is not None and rhs.hi == -math.inf:
            return False  # nothing lies below -inf
        if lhs is None or rhs is None:
            return None
        if (lhs.surely_below(rhs) if self.strict else lhs.surely_at_most(rhs)):
            return True
        if (rhs.surely_at_most(lhs) if self.strict else rhs.surely_below(lhs)):
            return False
        return None


def _bracket(v) -> Bracket | None:
    if v is None:
        return None
    if isinstance(v, Bracket):
        return v
    v = float(v)
    return None if math.isnan(v) else Bracket.of(v)


def _values(constants: dict[str, Constant], side: str, override: dict[str, str] | None = None) -> dict[str, Bracket | None]:
    out = {}
    for k, c in constants.items():
        s = (override or {}).get(k, side)
        out[k] = _bracket(c.side(s))
    return out


def _safe(fn, vals) -> Bracket | None:
    try:
        v = fn(vals)
    except (TypeError, ValueError, ZeroDivisionError, ArithmeticError):
        return None
    return _bracket(v)


def _display(b: Bracket | None, how: str) -> float | None:
    """A float for the table: the safe end on the sound side, the middle on the empirical side."""
    if b is None:
        return None
    if how == "upper":
        return b.upper_float()
    if how == "lower":
        return b.lower_float()
    return b.midpoint_float()


def judge(cond: Condition, constants: dict[str, Constant], breached: frozenset[str] | set[str] = frozenset()) -> dict:
    """The verdict of one condition with both evaluations and, if inconclusive, what decides it.

    ``breached`` names constants whose sound side failed the tripwire: a
    condition that uses one cannot be certified.
    """
    ev = {}
    for side in ("sound", "empirical"):
        vals = _values(constants, side)
        lhs, rhs = _safe(cond.lhs, vals), _safe(cond.rhs, vals)
        if side == "sound":
            shown_lhs, shown_rhs = _display(lhs, "upper"), _display(rhs, "lower")
            margin = None if (lhs is None or rhs is None) else float_down(rhs.lo - lhs.hi) if (
                math.isfinite(rhs.lo) and math.isfinite(lhs.hi)) else float(rhs.lo - lhs.hi)
        else:
            shown_lhs, shown_rhs = _display(lhs, "mid"), _display(rhs, "mid")
            margin = None if (shown_lhs is None or shown_rhs is None) else shown_rhs - shown_lhs
        ev[side] = {"lhs": shown_lhs, "rhs": shown_rhs, "margin": margin, "holds": cond.holds(lhs, rhs)}
    defect = sorted(k for k in cond.uses if k in breached)
    if ev["sound"]["holds"] and not defect:
        verdict, shown = CERTIFIED, ev["sound"]
    elif ev["empirical"]["holds"] is False:
        verdict, shown = REFUTED, ev["empirical"]
    else:
        verdict, shown = INCONCLUSIVE, ev["sound"]
    out = {
        "verdict": verdict,
        "condition": cond.text,
        "lhs": shown["lhs"],
        "rhs": shown["rhs"],
        "margin": shown["margin"],
        "evaluated_with": "sound sides" if shown is ev["sound"] else "empirical sides",
        "sound": ev["sound"],
        "empirical": ev["empirical"],
        "uses": list(cond.uses),
    }
    if defect:
        out["defect"] = defect
        out["reason"] = ("the sound side of " + ", ".join(defect) + " is beaten by a witness, or rests on one "
                         "that is (tripwire): nothing that uses it is certified")
    if verdict == INCONCLUSIVE:
        out["decided_by"] = defect or deciding_constants(cond, constants)
    return out


def deciding_constants(cond: Condition, constants: dict[str, Constant]) -> list[str]:
    """Constants that alone, moved to their empirical side, would certify the condition.

    If none does alone, the used constants with an unknown or the widest
    sound/empirical gap.
    """
    single = []
    for k in cond.uses:
        vals = _values(constants, "sound", {k: "empirical"})
        if cond.holds(_safe(cond.lhs, vals), _safe(cond.rhs, vals)):
            single.append(k)
    if single:
        return single
    unknown = [k for k in cond.uses if constants[k].sound is None]
    if unknown:
        return unknown
    gaps = [(constants[k].gap() or 1.0, k) for k in cond.uses]
    return [max(gaps)[1]] if gaps else []


def combine(name: str, text: str, parts: dict[str, dict]) -> dict:
    """A conjunction: certified if all parts are, refuted if one is, else inconclusive."""
    verdicts = [p["verdict"] for p in parts.values()]
    if all(v == CERTIFIED for v in verdicts):
        verdict = CERTIFIED
    elif any(v == REFUTED for v in verdicts):
        verdict = REFUTED
    else:
        verdict = INCONCLUSIVE
    # The headline numbers are those of the first part that fails (or the first part).
    key = next((k for k, p in parts.items() if p["verdict"] == verdict), next(iter(parts)))
    head = parts[key]
    out = {"verdict": verdict, "condition": text, "lhs": head.get("lhs"), "rhs": head.get("rhs"),
           "margin": head.get("margin"), "headline": key, "sub_conditions": parts}
    if verdict == INCONCLUSIVE:
        out["decided_by"] = sorted({c for p in parts.values() if p["verdict"] == INCONCLUSIVE for c in p.get("decided_by", [])})
    return out
