"""The tripwire: every sound side must lie on the safe side of its own empirical side.

A constant's ``empirical`` side is a witness: a value the system was seen
to reach (sampling, local ascent, simulation).  For an upper bound (``role =
"upper"``) the sound side must be at least every witness, for a lower
bound at most.  A sound side that a witness beats is not sound: a bug, or a
broken assumption (a stated ``uncertainty.bound`` that the tool's own
samples of ``h`` exceed).  Either way it is a **defect**: nothing that uses
the constant may be certified, the report shows it first, and ``certify``
exits 1.

Witnesses are floats computed with rounding (a sampled norm, a QP value
accurate to about 1e-9), so a witness may exceed an exactly tight sound
side by its own rounding error: a breach is an excess of more than
:data:`RTOL` relative (plus a tiny absolute floor).
"""

from __future__ import annotations

import math
from typing import Mapping

__all__ = ["RTOL", "breach", "breaches", "bound_breaches"]

#: Relative excess of a witness over a sound side that counts as a breach.
RTOL = 1e-9
#: Absolute floor of the tolerance (for constants that are exactly 0).
ATOL = 1e-300


def breach(sound: float | None, empirical: float | None, role: str) -> float | None:
    """The excess of the witness over the sound side (> 0), or None if there is no breach."""
    if sound is None or empirical is None:
        return None
    s, e = float(sound), float(empirical)
    if math.isnan(s) or math.isnan(e):
        return None
    # Relative to the finite magnitudes: an infinite side must not make the tolerance infinite (an upper
    # bound of -inf is beaten by every finite witness). An infinite sound side on its safe side gives an
    # excess of -inf or NaN (inf - inf): never a breach.
    tol = RTOL * max((abs(v) for v in (s, e) if math.isfinite(v)), default=0.0) + ATOL
    excess = (e - s) if role == "upper" else (s - e)
    return excess if excess > tol else None


def breaches(constants: Mapping[str, object]) -> dict[str, dict]:
    """``{name: {sound, empirical, role, excess}}`` for every constant whose witness beats it.

    ``constants`` maps names to objects with ``sound``, ``empirical`` and
    ``role`` (:class:`certificates.constants.Constant`).
    """
    out = {}
    for name, k in constants.items():
        role = getattr(k, "role", "upper")
        if role not in ("upper", "lower"):
            continue
        excess = breach(k.sound, k.empirical, role)
        if excess is not None:
            out[name] = {"sound": k.sound, "empirical": k.empirical, "role": role, "excess": excess}
    return out


def bound_breaches(name: str, sound, empirical, witness=()) -> dict[str, dict]:
    """Breaches of a vector of upper bounds (e.g. ``sup |h_i|`` per input), with their witnesses."""
    out = {}
    wit = {w.get("input"): w for w in witness} if witness else {}
    for i, (s, e) in enumerate(zip(sound, empirical)):
        excess = breach(s, e, "upper")
        if excess is not None:
            entry = {"sound": float(s), "empirical": float(e), "role": "upper", "excess": excess}
            if i in wit:
                entry["witness"] = wit[i]
            out[f"{name}[{i}]"] = entry
    return out
